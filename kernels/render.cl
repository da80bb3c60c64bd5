// Phase II of Wang & JaJa: persistent work-groups (one per compute unit) take tasks, ranges of
// Z-ordered fine tiles, from an atomic counter; each work-item casts the ray of one pixel of the
// fine tile through its list tile's block list, then, if the list was full and the ray is not yet
// opaque, on through the subcube grid, skipping subcubes the TF makes transparent.
// Compile-time: SUBCUBE, LOG2_SUBCUBE, DENSITY_T, GRAD_T, FINE (fine tile side in pixels), LOG2_TILE
// (log2 of the list tile side in pixels: 1 for the paper's 2x2 tiles).
#include "layout.h"
#include "sampling.h"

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

inline float safe_inverse(float d) { return 1.0f / (d < 0.0f ? (d > -1e-20f ? -1e-20f : d) : (d < 1e-20f ? 1e-20f : d)); }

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
        const float mx = (float)(fp->size[0] - 1), my = (float)(fp->size[1] - 1), mz = (float)(fp->size[2] - 1);
        uint comp_k = 0, trav_k = 0, comp_b = 0, trav_b = 0;
        const int2 range = tasks[task];
        for (int f = range.x; f < range.y; ++f) {
            const int ft = fine_tiles[f];
            const int px = (ft % fp->fine_x) * FINE + lid % FINE;
            const int py = (ft / fp->fine_x) * FINE + lid / FINE;
            if (px >= fp->width || py >= fp->height)
                continue;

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

            // Volume box [0, size-1] by slabs.
            float a0 = (0.0f - ox) * r.ix, a1 = (mx - ox) * r.ix;
            float b0 = (0.0f - oy) * r.iy, b1 = (my - oy) * r.iy;
            float c0 = (0.0f - oz) * r.iz, c1 = (mz - oz) * r.iz;
            float t0 = a0 < a1 ? a0 : a1, t1 = a0 < a1 ? a1 : a0;
            float s0 = b0 < b1 ? b0 : b1, s1 = b0 < b1 ? b1 : b0;
            t0 = t0 > s0 ? t0 : s0;
            t1 = t1 < s1 ? t1 : s1;
            s0 = c0 < c1 ? c0 : c1;
            s1 = c0 < c1 ? c1 : c0;
            t0 = t0 > s0 ? t0 : s0;
            t1 = t1 < s1 ? t1 : s1;
            t0 = t0 > 0.0f ? t0 : 0.0f;
            int i_next = ceil_clamped(t0 * inv_delta - JIT(&r), 0, SAMPLE_LIMIT);
            int i_last = t1 >= t0 ? floor_clamped(t1 * inv_delta - JIT(&r), -1, SAMPLE_LIMIT) : -1;
            int done = i_next > i_last;
            r.first_i = i_next;
            r.prev_i = i_next - 2;      // nothing known yet
            r.prev_d = 0.0f;
            r.prev_g = 0.0f;
#if BLEND != 0
            // Intensity projections see every sample: no lists, no early termination.
            if (!done) {
                project_walk(&r, i_next, i_last, delta, inv_delta, fp, VOLUME_ARGS);
                if (BLEND == 1 ? r.best_d > -INFINITY : r.best_d < INFINITY) {
                    __global const float* e = tf_entry(r.best_d, r.best_g, fp, table);
                    r.cr = e[0]; r.cg = e[1]; r.cb = e[2]; r.ca = e[3];
                }
                comp_b += r.comp;
                trav_b += r.trav;
            }
            done = 1;
#endif

            // Within k: the tile's list, front to back.
            const int tile = (py >> LOG2_TILE) * fp->tiles_x + (px >> LOG2_TILE);
            const int e0 = tile_offsets[tile], e1 = tile_offsets[tile + 1];
            for (int e = e0; e < e1 && !done; ++e) {
                __global const Block* b = blocks + tile_blocks[e];
                float p0 = ((float)b->lo[0] - ox) * r.ix, p1 = ((float)b->hi[0] - ox) * r.ix;
                float q0 = ((float)b->lo[1] - oy) * r.iy, q1 = ((float)b->hi[1] - oy) * r.iy;
                float u0 = ((float)b->lo[2] - oz) * r.iz, u1 = ((float)b->hi[2] - oz) * r.iz;
                float tb0 = p0 < p1 ? p0 : p1, tb1 = p0 < p1 ? p1 : p0;
                float w0 = q0 < q1 ? q0 : q1, w1 = q0 < q1 ? q1 : q0;
                tb0 = tb0 > w0 ? tb0 : w0;
                tb1 = tb1 < w1 ? tb1 : w1;
                w0 = u0 < u1 ? u0 : u1;
                w1 = u0 < u1 ? u1 : u0;
                tb0 = tb0 > w0 ? tb0 : w0;
                tb1 = tb1 < w1 ? tb1 : w1;
                int ia = ceil_clamped(tb0 * inv_delta - JIT(&r), i_next, SAMPLE_LIMIT);
                int ib = floor_clamped(tb1 * inv_delta - JIT(&r), -1, i_last);
                if (tb1 < tb0 || ia > ib) {
                    r.trav++;
                    continue;
                }
#if PREINT
                if (ia > r.prev_i + 1 &&
                    pi_leave(&r, r.prev_i + 1, i_last, delta, ert, fp, VOLUME_ARGS, table)) {
                    done = 1;
                    break;
                }
#endif
                if (b->kind == BLOCK_SUBCUBE)
                    done = march_subcube(&r, b->lo[0] >> LOG2_SUBCUBE, b->lo[1] >> LOG2_SUBCUBE,
                                         b->lo[2] >> LOG2_SUBCUBE, ia, ib, delta, ert, fp, VOLUME_ARGS, subcube_mask, table);
                else  // a diffuse node, traversed as a grid of subcubes
                    done = walk_subcubes(&r, ia, ib, delta, inv_delta, ert, fp, VOLUME_ARGS, subcube_mask, table);
                i_next = ib + 1;
            }
#if PREINT
            // A list that is not full ends the ray's visible part: close its last segment.
            if (!done && e1 - e0 < fp->k)
                done = pi_leave(&r, r.prev_i + 1, i_last, delta, ert, fp, VOLUME_ARGS,
                                table);
#endif
            comp_k += r.comp;
            trav_k += r.trav;
            r.comp = 0;
            r.trav = 0;

            // Beyond k: only a full list can have missed blocks, all of them behind its last one.
            if (BLEND == 0 && !done && e1 - e0 >= fp->k && i_next <= i_last) {
                walk_subcubes(&r, i_next, i_last, delta, inv_delta, ert, fp, VOLUME_ARGS, subcube_mask, table);
                comp_b += r.comp;
                trav_b += r.trav;
            }
            float cr = r.cr, cg = r.cg, cb = r.cb, ca = r.ca;
            __global float* out = image + ((size_t)py * fp->width + px) * 4;
            out[0] = cr;
            out[1] = cg;
            out[2] = cb;
            out[3] = ca;
        }
        total_comp_k += comp_k;
        total_trav_k += trav_k;
        total_comp_b += comp_b;
        total_trav_b += trav_b;
    }
    __global ulong* c = counters + ((size_t)group * GROUP_SIZE + lid) * N_COUNTERS;
    c[0] = total_comp_k;
    c[1] = total_trav_k;
    c[2] = total_comp_b;
    c[3] = total_trav_b;
    c[4] = tasks_taken;
    c[5] = clock_start;
    c[6] = lid == 0 ? CYCLE_COUNTER() : 0UL;
}
