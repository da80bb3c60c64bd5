// Phase II of Wang & JaJa: persistent work-groups (one per compute unit) take tasks, ranges of
// Z-ordered fine tiles, from an atomic counter; each work-item casts the ray of one pixel of the
// fine tile (walk.h: through its list tile's block list, front to back, then, if the list was full
// and the ray is not yet opaque, on through the subcube grid, leaping subcubes that cannot
// contribute), integrated by the integrator of the build's mode (integrate_*.h).
// Compile-time: SUBCUBE, LOG2_SUBCUBE, DENSITY_T, GRAD_T, FINE (fine tile side in pixels), LOG2_TILE
// (log2 of the list tile side in pixels: 1 for the paper's 2x2 tiles); the mode: BLEND (0 composite,
// 1 maximum, 2 minimum intensity), SHADING (0/1), JITTER (0/1), PREINT (0/1: pre-integrated
// segments); LANES (1, 8 or 16 samples of a ray per step, simd.h).
#ifndef BLEND
#define BLEND 0
#endif
#ifndef PREINT
#define PREINT 0
#endif
#include "layout.h"
#if BLEND != 0
#include "integrate_mip.h"
#elif PREINT
#include "integrate_preint.h"
#else
#include "integrate_composite.h"
#endif
#include "walk.h"

#define GROUP_SIZE (FINE * FINE)
#ifndef LOG2_TILE
#define LOG2_TILE 1
#endif

// The CPU's time-stamp counter where there is one: each group's busy span, to tell how evenly the
// task queue spread the time (the work per group also differs when the cores run at different speeds).
#if defined(__x86_64__) || defined(__i386__)
#define CYCLE_COUNTER() ((ulong)__builtin_readcyclecounter())
#else
#define CYCLE_COUNTER() 0UL
#endif

__kernel __attribute__((reqd_work_group_size(GROUP_SIZE, 1, 1)))
void render(__constant FrameParams* fp,
            __global const DENSITY_T* brick_density,
            __global const GRAD_T* brick_gradient,
            __global const int* brick_of,
            __global const ulong* subcube_mask,
            __global const float* subcube_range,
            __global const float* table,
            __global const int* tile_offsets,
            __global const int* tile_blocks,
            __global const Block* blocks,
            __global const int* fine_tiles,
            __global const int2* tasks,
            __global volatile int* task_counter,
            __global int* task_owner,
            __global float* image,
            __global ulong* counters)
{
    const int lid = get_local_id(0);
    const int group = get_group_id(0);
    __local int current_task;
    // Totals live across the task loop's barriers, where PoCL keeps private values in per-work-item
    // memory arrays: the ray loops count in task-local variables and add them here once per task.
    ulong total_comp_k = 0, total_trav_k = 0, total_comp_b = 0, total_trav_b = 0, tasks_taken = 0;
    const ulong clock_start = lid == 0 ? CYCLE_COUNTER() : 0UL;

    for (;;) {
        if (lid == 0)
            current_task = atomic_inc(task_counter);
        barrier(CLK_LOCAL_MEM_FENCE);
        const int task = current_task;
        barrier(CLK_LOCAL_MEM_FENCE);
        if (task >= fp->n_tasks)
            break;
        if (lid == 0) {
            task_owner[task] = group;
            tasks_taken++;
        }
        const float ox = fp->eye[0], oy = fp->eye[1], oz = fp->eye[2];
        const float delta = fp->delta, inv_delta = 1.0f / fp->delta, ert = fp->ert;
        uint comp_k = 0, trav_k = 0, comp_b = 0, trav_b = 0;
        const int2 range = tasks[task];
        for (int f = range.x; f < range.y; ++f) {
            const int ft = fine_tiles[f];
            const int px = (ft % fp->fine_x) * FINE + lid % FINE;
            const int py = (ft / fp->fine_x) * FINE + lid / FINE;
            if (px < fp->width && py < fp->height) {     // (no continue: every work-item meets the barrier below)
                // Ray through the pixel centre, in voxel coordinates; t stays world distance.
                float u = (2.0f * ((float)px + 0.5f) / (float)fp->width - 1.0f) * fp->tan_x;
                float v = (1.0f - 2.0f * ((float)py + 0.5f) / (float)fp->height) * fp->tan_y;
                float wx = fp->forward[0] + u * fp->right[0] + v * fp->up[0];
                float wy = fp->forward[1] + u * fp->right[1] + v * fp->up[1];
                float wz = fp->forward[2] + u * fp->right[2] + v * fp->up[2];
                float inv_len = 1.0f / sqrt(wx * wx + wy * wy + wz * wz);
                float dx = wx * inv_len * fp->inv_spacing[0];
                float dy = wy * inv_len * fp->inv_spacing[1];
                float dz = wz * inv_len * fp->inv_spacing[2];
                Ray r;
                r.ox = ox; r.oy = oy; r.oz = oz;
                r.dx = dx; r.dy = dy; r.dz = dz;
                r.ix = safe_inverse(dx); r.iy = safe_inverse(dy); r.iz = safe_inverse(dz);
                r.cr = 0.0f; r.cg = 0.0f; r.cb = 0.0f; r.ca = 0.0f;
                r.comp = 0; r.trav = 0;
                r.jit = JITTER ? pixel_jitter(px, py, fp->jitter_seed) : 0.0f;
                r.lx = -wx * inv_len; r.ly = -wy * inv_len; r.lz = -wz * inv_len;
                r.best_d = BLEND == 1 ? -INFINITY : INFINITY;
                r.best_g = 0.0f;

                // The sampled box by slabs: the volume box [0, size-1], cut by the crop box (box_lo/hi).
                const float2 box = ray_box(&r, fp->box_lo[0], fp->box_lo[1], fp->box_lo[2],
                                           fp->box_hi[0], fp->box_hi[1], fp->box_hi[2]);
                float t0 = box.x, t1 = box.y;
                // Clipping planes: f(t) = a.(o + t d) + d0 >= 0 keeps t on one side of -f(0) / (a.d).
                for (int j = 0; j < fp->n_planes; ++j) {
                    __constant const float* pl = fp->planes + 4 * j;
                    const float f0 = pl[0] * ox + pl[1] * oy + pl[2] * oz + pl[3];
                    const float fd = pl[0] * dx + pl[1] * dy + pl[2] * dz;
                    if (fd > 0.0f) {
                        const float tc = -f0 / fd;
                        t0 = t0 > tc ? t0 : tc;
                    } else if (fd < 0.0f) {
                        const float tc = -f0 / fd;
                        t1 = t1 < tc ? t1 : tc;
                    } else if (f0 < 0.0f) {
                        t1 = -1.0f;     // parallel to the plane, on the removed side
                    }
                }
                t0 = t0 > 0.0f ? t0 : 0.0f;
                int i_next = ceil_clamped(t0 * inv_delta - JIT(&r), 0, SAMPLE_LIMIT);
                int i_last = t1 >= t0 ? floor_clamped(t1 * inv_delta - JIT(&r), -1, SAMPLE_LIMIT) : -1;
                r.first_i = i_next;
                r.prev_i = i_next - 2;      // nothing known yet
                r.prev_d = 0.0f;
                r.prev_g = 0.0f;
                // Within k (the tile's list), then beyond k through the subcube grid.
                const int tile = (py >> LOG2_TILE) * fp->tiles_x + (px >> LOG2_TILE);
                cast_ray(&r, i_next, i_last, tile, tile_offsets, tile_blocks, blocks, delta, inv_delta, ert,
                         SCENE_ARGS);
                comp_k += r.comp_k;
                trav_k += r.trav_k;
                comp_b += r.comp;
                trav_b += r.trav;
                float cr = r.cr, cg = r.cg, cb = r.cb, ca = r.ca;
                __global float* out = image + ((size_t)py * fp->width + px) * 4;
                out[0] = cr;
                out[1] = cg;
                out[2] = cb;
                out[3] = ca;
            }
            // One fine tile at a time: PoCL runs a group's work-items one after another between barriers,
            // so without this one a work-item cast its pixel of every fine tile of the task before the
            // next work-item began, and neighbouring rays found their bricks evicted from the caches.
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        total_comp_k += comp_k;
        total_trav_k += trav_k;
        total_comp_b += comp_b;
        total_trav_b += trav_b;
    }
    __global ulong* c = counters + ((size_t)group * GROUP_SIZE + lid) * N_COUNTERS;
    c[COUNTER_COMPOSITIONS_K] = total_comp_k;
    c[COUNTER_TRAVERSAL_K] = total_trav_k;
    c[COUNTER_COMPOSITIONS_BEYOND] = total_comp_b;
    c[COUNTER_TRAVERSAL_BEYOND] = total_trav_b;
    c[COUNTER_TASKS] = tasks_taken;
    c[COUNTER_CLOCK_START] = clock_start;
    c[COUNTER_CLOCK_END] = lid == 0 ? CYCLE_COUNTER() : 0UL;
}
