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
        const float delta = fp->delta, inv_delta = 1.0f / fp->delta, ert = fp->ert;
        uint comp_k = 0, trav_k = 0, comp_b = 0, trav_b = 0;
        const int2 range = tasks[task];
        for (int f = range.x; f < range.y; ++f) {
            const int ft = fine_tiles[f];
            const int px = (ft % fp->fine_x) * FINE + lid % FINE;
            const int py = (ft / fp->fine_x) * FINE + lid / FINE;
            if (px < fp->width && py < fp->height) {     // (no continue: every work-item meets the barrier below)
                Ray r;
                int i_next, i_last;
                pixel_ray(&r, px, py, fp, &i_next, &i_last);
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
