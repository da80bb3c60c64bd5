#pragma once
// Provides: the one traversal of a ray (cast_ray): its tile's block list front to back (within k),
// then, if the list was full, the subcube grid beyond its last block; subcubes the integrator says
// cannot contribute are leapt, and the stretches inside bricks go to the integrator in lane steps.
// Include after one integrate_*.h, which provides the hooks:
//   INTEGRATE_LISTS   1: the tile lists apply, then the grid beyond k; 0: the whole ray through the grid
//   INTEGRATE_RUN_ON  1: a stretch's last step runs on into the next subcubes that have bricks (the
//                     integrator must leap exactly the subcubes whose leaf mask is 0)
//   Acc, acc_load, acc_flush            what the integrator accumulates, in registers during a walk
//   integrate_leaps(sub, mask, i, ib)   1 if the subcube is leapt (and *opaque if the ray turned opaque)
//   integrate_constant(value, ia, ib)   samples ia..ib of a constant subcube; 1 once opaque
//   integrate_step(c, last, in_range, mask_lo, mask_hi, D0, G0, gather_safe)
//                                       the lanes of c in range (c.i <= last) in a brick; 1 once opaque
//   integrate_gap(ia, i_last), integrate_list_end(i_last), integrate_finish()
//                                       before a list block, after a list that is not full, at the end
#include "sample.h"

// A walk's place in the subcube grid: the subcube (x, y, z) and the ray's t at its three far faces.
typedef struct {
    int x, y, z;
    float tx, ty, tz;
} GridCursor;

// The ray's t at the far face of subcube column c along one axis (inverse direction inv, origin o).
#define FAR_FACE_T(c, inv, o) (((float)(((inv) > 0.0f ? (c) + 1 : (c)) * SUBCUBE) - (o)) * (inv))

// The last sample before the ray leaves g's subcube, clamped to [lo, ib].
LANE_HELPER int cursor_last_sample(Ray* r, GridCursor* g, int lo, int ib, float inv_delta)
{
    float te = g->tx < g->ty ? g->tx : g->ty;
    te = te < g->tz ? te : g->tz;
    return floor_clamped(te * inv_delta - JIT(r), lo, ib);
}

// The subcube holding sample i (its position clamped into the grid), and its last sample, at least
// i and at most ib.
// (Forced inline, as march_subcube: called once per walk and where a step leaves the grid, PoCL kept
// it out of line with its outputs in memory.)
LANE_HELPER int cursor_locate(Ray* r, GridCursor* g, int i, int ib, float delta, float inv_delta,
                              __constant FrameParams* fp)
{
    sample_subcube(r, i, delta, fp, &g->x, &g->y, &g->z);
    g->tx = FAR_FACE_T(g->x, r->ix, r->ox);
    g->ty = FAR_FACE_T(g->y, r->iy, r->oy);
    g->tz = FAR_FACE_T(g->z, r->iz, r->oz);
    return cursor_last_sample(r, g, i, ib, inv_delta);
}

// The next subcube along the ray that holds samples from i on (a 3-D DDA step across the nearest far
// face, again while a subcube holds no sample), and its last sample (at most ib). Where the step
// would leave the grid, the sample's position decides, as at the start of a walk.
LANE_HELPER int cursor_step(Ray* r, GridCursor* g, int i, int ib, float delta, float inv_delta,
                            __constant FrameParams* fp)
{
    for (;;) {
        if (g->tx <= g->ty && g->tx <= g->tz) {
            g->x += r->ix > 0.0f ? 1 : -1;
            if (g->x < 0 || g->x >= fp->grid[0])
                return cursor_locate(r, g, i, ib, delta, inv_delta, fp);
            g->tx = FAR_FACE_T(g->x, r->ix, r->ox);
        } else if (g->ty <= g->tz) {
            g->y += r->iy > 0.0f ? 1 : -1;
            if (g->y < 0 || g->y >= fp->grid[1])
                return cursor_locate(r, g, i, ib, delta, inv_delta, fp);
            g->ty = FAR_FACE_T(g->y, r->iy, r->oy);
        } else {
            g->z += r->iz > 0.0f ? 1 : -1;
            if (g->z < 0 || g->z >= fp->grid[2])
                return cursor_locate(r, g, i, ib, delta, inv_delta, fp);
            g->tz = FAR_FACE_T(g->z, r->iz, r->oz);
        }
        const int ie = cursor_last_sample(r, g, i - 1, ib, inv_delta);
        if (ie >= i)
            return ie;
    }
}

// Samples ia..ib, all inside subcube (sx, sy, sz) up to rounding (a list block): no leap test (the
// list holds it because the TF shows it). Returns 1 once the ray is opaque.
LANE_HELPER int march_subcube(Ray* r, int sx, int sy, int sz, int ia, int ib, float delta, float ert, SCENE_PARAMS)
{
    const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
    const ulong mask = subcube_mask[sub];
    const int brick = brick_of[sub];
    Acc acc;
    acc_load(r, &acc);
    int opaque = 0;
    if (brick < 0) {
        opaque = integrate_constant(r, &acc, SUBCUBE_MIN(sub), ia, ib, delta, ert, SCENE_ARGS);
    } else {
        __global const DENSITY_T* D0 = brick_density + (size_t)brick * BRICK_VERTS;
        __global const GRAD_T* G0 = brick_gradient + (size_t)brick * BRICK_VERTS;
        const LaneBoxes boxes = lane_box(subcube_box(sx, sy, sz));
        const laneU lo = (laneU)(uint)mask, hi = (laneU)(uint)(mask >> 32);
        const int gather_safe = GATHER_SAFE(brick, fp);
        for (int i = ia; i <= ib && !opaque; i += LANES) {
            const LaneCells c = lane_cells(r, boxes, i, delta);
            opaque = integrate_step(r, &acc, c, (laneI)ib, LANE_BITS(c.i <= ib), lo, hi, D0, G0, gather_safe,
                                    delta, ert, SCENE_ARGS);
        }
    }
    acc_flush(r, &acc);
    return opaque;
}

// How far apart (in bricks) the bricks of one step may be: the gathers take 32-bit byte offsets
// from the step's first brick.
#define STEP_BRICK_REACH ((int)(0x7fffffff / (BRICK_VERTS * 4)) - 1)

// Samples ia..ib through the subcube grid: leapt subcubes cost one traversal step each, the others
// are marched in LANES-sample steps. With INTEGRATE_RUN_ON a subcube's last, partial step takes the
// first samples of the next subcubes while they have bricks too, instead of leaving lanes idle (a ray
// crosses a subcube in about 10 samples); each sample keeps its own subcube's brick, box and leaf
// mask, so the samples, the image and the counters are those of one subcube at a time. Returns 1
// once the ray is opaque.
inline int walk_grid(Ray* r, int ia, int ib, float delta, float inv_delta, float ert, SCENE_PARAMS)
{
    Acc acc;
    acc_load(r, &acc);
    int opaque = 0;
    int i = ia;
    // The cursor's subcube holds sample i on to ie: found from the position at the start, then
    // stepped to. known: the last step ran into the cursor's subcube and did not finish it.
    GridCursor g;
    int ie = cursor_locate(r, &g, i, ib, delta, inv_delta, fp), known = 1;
    while (i <= ib && !opaque) {
        if (!known)
            ie = cursor_step(r, &g, i, ib, delta, inv_delta, fp);
        known = 0;
        const int sx = g.x, sy = g.y, sz = g.z;
        const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
        const ulong mask = subcube_mask[sub];
        if (integrate_leaps(r, &acc, sub, mask, i, ib, delta, ert, SCENE_ARGS, &opaque)) {
            i = ie + 1;
            continue;
        }
        const int brick = brick_of[sub];
        if (brick < 0) {
            opaque = integrate_constant(r, &acc, SUBCUBE_MIN(sub), i, ie, delta, ert, SCENE_ARGS);
            i = ie + 1;
            continue;
        }
        __global const DENSITY_T* D0 = brick_density + (size_t)brick * BRICK_VERTS;
        __global const GRAD_T* G0 = brick_gradient + (size_t)brick * BRICK_VERTS;
        LaneBoxes boxes = lane_box(subcube_box(sx, sy, sz));
        laneU lo = (laneU)(uint)mask, hi = (laneU)(uint)(mask >> 32);
        int gather_safe = GATHER_SAFE(brick, fp);
        for (; ie - i >= LANES - 1 && !opaque; i += LANES)
            opaque = integrate_step(r, &acc, lane_cells(r, boxes, i, delta), (laneI)ie, ALL_LANES, lo, hi, D0, G0,
                                    gather_safe, delta, ert, SCENE_ARGS);
        if (opaque || i > ie)
            continue;
        // The last step here: its n samples, then those of the next subcubes while they have bricks.
        laneI offset = 0, last = (laneI)ie;
        int n = ie - i + 1, next = ie + 1;
        while (INTEGRATE_RUN_ON && n < LANES && next <= ib) {
            const int te = cursor_step(r, &g, next, ib, delta, inv_delta, fp);
            const int tx = g.x, ty = g.y, tz = g.z;
            const int sub2 = (tz * fp->grid[1] + ty) * fp->grid[0] + tx;
            const ulong mask2 = subcube_mask[sub2];
            const int brick2 = mask2 != 0UL ? brick_of[sub2] : -1;
            // The walk goes on in this subcube unless the step takes all of it.
            known = 1;
            ie = te;
            // (Plain comparisons: abs() is an out-of-line call on PoCL, once per subcube crossed here.)
            if (brick2 < 0 || brick2 - brick > STEP_BRICK_REACH || brick - brick2 > STEP_BRICK_REACH)
                break;
            const laneI in_next = LANE_IDS >= n;
            lane_boxes_from(&boxes, subcube_box(tx, ty, tz), n);
            offset = in_next ? (laneI)((brick2 - brick) * BRICK_VERTS) : offset;
            lo = in_next ? (laneU)(uint)mask2 : lo;
            hi = in_next ? (laneU)(uint)(mask2 >> 32) : hi;
            last = in_next ? (laneI)te : last;
            gather_safe = gather_safe && GATHER_SAFE(brick2, fp);
            n += te - next + 1;
            known = n > LANES;
            next = te + 1;
        }
        LaneCells c = lane_cells(r, boxes, i, delta);
        c.o += offset;
        opaque = integrate_step(r, &acc, c, last, LANE_BITS(c.i <= last), lo, hi, D0, G0, gather_safe, delta, ert,
                                SCENE_ARGS);
        i = i + LANES < next ? i + LANES : next;
    }
    acc_flush(r, &acc);
    return opaque;
}

// Samples ia..ib of a stretch of list blocks: one subcube block is marched, anything else walked
// through the grid. Returns 1 once the ray is opaque.
LANE_HELPER int walk_stretch(Ray* r, __global const Block* first, int one_subcube, int ia, int ib, float delta,
                             float inv_delta, float ert, SCENE_PARAMS)
{
    if (one_subcube)
        return march_subcube(r, first->lo[0] >> LOG2_SUBCUBE, first->lo[1] >> LOG2_SUBCUBE,
                             first->lo[2] >> LOG2_SUBCUBE, ia, ib, delta, ert, SCENE_ARGS);
    return walk_grid(r, ia, ib, delta, inv_delta, ert, SCENE_ARGS);
}

// The ray's samples i_next..i_last through the list of `tile` (tile_offsets, tile_blocks, blocks),
// then the grid. Leaves the colour (or the integrator's result) in r, the list phase's counts in
// r->comp_k / r->trav_k and those beyond k in r->comp / r->trav. (Inlined, like the list loop it
// replaced in the kernel: called, it kept the Ray in memory.)
LANE_HELPER void cast_ray(Ray* r, int i_next, int i_last, int tile, __global const int* tile_offsets,
                     __global const int* tile_blocks, __global const Block* blocks, float delta, float inv_delta,
                     float ert, SCENE_PARAMS)
{
    int done = i_next > i_last;
    if (!INTEGRATE_LISTS) {
        if (!done)
            walk_grid(r, i_next, i_last, delta, inv_delta, ert, SCENE_ARGS);
        // Without lists every step is beyond k, as for k = 0: the within-k counts stay 0.
        r->comp_k = 0;
        r->trav_k = 0;
        integrate_finish(r, SCENE_ARGS);
        return;
    }
    // Within k: the tile's list, front to back. Blocks whose samples follow on without a gap are
    // walked as one stretch of the subcube grid (the walk crosses their shared faces as it crosses
    // subcube faces, so the samples and their subcubes are the same), which saves a walk's set-up per
    // block; a stretch of one subcube block is marched without the grid.
    const int e0 = tile_offsets[tile], e1 = tile_offsets[tile + 1];
    int run_a = 0, run_b = -1, run_subcube = 0;
    __global const Block* run_first = blocks;
    // (e == e1 only walks the last stretch: one call site, so that the walk is inlined once.)
    for (int e = e0; e <= e1 && !done; ++e) {
        __global const Block* b = blocks;
        int ia = 0, ib = -1;
        if (e < e1) {
            b = blocks + tile_blocks[e];
            const float2 tb = ray_box(r, (float)b->lo[0], (float)b->lo[1], (float)b->lo[2],
                                      (float)b->hi[0], (float)b->hi[1], (float)b->hi[2]);
            const float tb0 = tb.x, tb1 = tb.y;
            ia = ceil_clamped(tb0 * inv_delta - JIT(r), i_next, SAMPLE_LIMIT);
            ib = floor_clamped(tb1 * inv_delta - JIT(r), -1, i_last);
            if (tb1 < tb0 || ia > ib) {
                r->trav++;
                continue;
            }
            i_next = ib + 1;
            if (run_b >= run_a && ia == run_b + 1) {
                run_b = ib;
                run_subcube = 0;
                continue;
            }
        }
        if (run_b >= run_a)
            done = walk_stretch(r, run_first, run_subcube, run_a, run_b, delta, inv_delta, ert, SCENE_ARGS);
        if (done || e == e1)
            break;
        if (integrate_gap(r, ia, i_last, delta, ert, SCENE_ARGS)) {
            done = 1;
            break;
        }
        run_first = b;
        run_subcube = b->kind == BLOCK_SUBCUBE;
        run_a = ia;
        run_b = ib;
    }
    if (!done && e1 - e0 < fp->k)
        done = integrate_list_end(r, i_last, delta, ert, SCENE_ARGS);
    r->comp_k = r->comp;
    r->trav_k = r->trav;
    r->comp = 0;
    r->trav = 0;
    // Beyond k: only a full list can have missed blocks, all of them behind its last one.
    if (!done && e1 - e0 >= fp->k && i_next <= i_last)
        walk_grid(r, i_next, i_last, delta, inv_delta, ert, SCENE_ARGS);
    integrate_finish(r, SCENE_ARGS);
}
