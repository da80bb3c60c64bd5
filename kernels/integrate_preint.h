#pragma once
// Provides: the pre-integrated integrator (PREINT): each segment between consecutive samples
// composites the TF integrated over its density interval (table per gradient bin of the segment's
// mean gradient); a segment into or out of a leapt stretch still counts, so skipping stays exact.
#include "sample.h"
#include "accumulate.h"

#define INTEGRATE_LISTS 1    // the tile lists apply (within k), then the grid beyond k
#define INTEGRATE_RUN_ON 1   // leaps exactly the subcubes whose leaf mask is 0: steps may run on

// Density and gradient at sample i wherever it lies (the sample just outside a leapt stretch): the
// subcube holding it, then its cell in that subcube's brick.
inline void value_at(Ray* r, int i, float delta, __constant FrameParams* fp, VOLUME_PARAMS, float* d, float* g)
{
    int sx, sy, sz;
    sample_subcube(r, i, delta, fp, &sx, &sy, &sz);
    const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
    const int brick = brick_of[sub];
    if (brick < 0) {
        *d = SUBCUBE_MIN(sub);
        *g = 0.0f;
        return;
    }
    const LaneCells c = lane_cells(r, lane_box(subcube_box(sx, sy, sz)), i, delta);   // lane 0: sample i
    const size_t o = (size_t)brick * BRICK_VERTS + LANE0(c.o);
    const float fx = LANE0(c.fx), fy = LANE0(c.fy), fz = LANE0(c.fz);
    *d = density_in_cell(brick_density + o, fx, fy, fz);
    *g = gradient_in_cell(brick_gradient + o, fx, fy, fz, fp);
}

// Composites the segment from the known previous sample to sample i with value (d, g), fetching
// sample i-1 first when the walk skipped it. Returns 1 once the ray is opaque.
inline int pi_sample(Ray* r, Acc* acc, int i, float d, float g, float delta, float ert, SCENE_PARAMS)
{
    if (r->prev_i != i - 1 && i > r->first_i) {
        value_at(r, i - 1, delta, fp, VOLUME_ARGS, &r->prev_d, &r->prev_g);
        r->prev_i = i - 1;
    }
    int has_segment = r->prev_i == i - 1;
    float df = r->prev_d, gm = 0.5f * (r->prev_g + g);
    r->prev_i = i;
    r->prev_d = d;
    r->prev_g = g;
    if (!has_segment)
        return 0;
    float nd1 = (float)(fp->nd - 1), ng1 = (float)(fp->ng - 1);
    float xf = (df - fp->density_lo) * fp->density_scale;
    float xb = (d - fp->density_lo) * fp->density_scale;
    float xg = (gm - fp->gradient_lo) * fp->gradient_scale;
    xf = xf < 0.0f ? 0.0f : (xf > nd1 ? nd1 : xf);
    xb = xb < 0.0f ? 0.0f : (xb > nd1 ? nd1 : xb);
    xg = xg < 0.0f ? 0.0f : (xg > ng1 ? ng1 : xg);
    blend_entry(acc, table + ((((int)xg) * fp->nd + (int)xf) * fp->nd + (int)xb) * 4);
    return ACC_OPAQUE(acc->tr, ert);
}

// Before the walk leaps from sample i on: the segment into the leapt stretch still counts.
inline int pi_leave(Ray* r, Acc* acc, int i, int i_last, float delta, float ert, SCENE_PARAMS)
{
    if (r->prev_i != i - 1 || i > i_last || i <= r->first_i)
        return 0;
    float d, g;
    value_at(r, i, delta, fp, VOLUME_ARGS, &d, &g);
    return pi_sample(r, acc, i, d, g, delta, ert, SCENE_ARGS);
}

// A subcube whose leaf mask is 0 is one traversal step, after the segment into it.
LANE_HELPER int integrate_leaps(Ray* r, Acc* acc, int sub, ulong mask, int i, int ib, float delta, float ert,
                                SCENE_PARAMS, int* opaque)
{
    if (mask != 0UL)
        return 0;
    if (pi_leave(r, acc, i, ib, delta, ert, SCENE_ARGS))
        *opaque = 1;
    else
        acc->trav++;
    return 1;
}

LANE_HELPER int integrate_constant(Ray* r, Acc* acc, float value, int ia, int ib, float delta, float ert,
                                   SCENE_PARAMS)
{
    for (int i = ia; i <= ib; ++i)
        if (pi_sample(r, acc, i, value, 0.0f, delta, ert, SCENE_ARGS))
            return 1;
    return 0;
}

// One step: the values of LANES samples in the lanes (every sample of a visible subcube: a segment may
// cross leaves), then their segments in order.
LANE_HELPER int integrate_step(Ray* r, Acc* acc, LaneCells c, laneI last, uint in_range, laneU mask_lo,
                               laneU mask_hi, __global const DENSITY_T* D0, __global const GRAD_T* G0,
                               int gather_safe, float delta, float ert, SCENE_PARAMS)
{
    LaneFloats d, g;
    d.v = lane_density(D0, c, gather_safe);
    g.v = lane_gradient(G0, c, fp);
    const int i = LANE0(c.i);
    for (int n = 0; n < LANES; ++n)
        if (((in_range >> n) & 1u) && pi_sample(r, acc, i + n, d.a[n], g.a[n], delta, ert, SCENE_ARGS))
            return 1;
    return 0;
}

// Before a list block that starts past the samples seen so far: the segment out of them.
LANE_HELPER int integrate_gap(Ray* r, int ia, int i_last, float delta, float ert, SCENE_PARAMS)
{
    if (ia <= r->prev_i + 1)
        return 0;
    Acc acc;
    acc_load(r, &acc);
    const int opaque = pi_leave(r, &acc, r->prev_i + 1, i_last, delta, ert, SCENE_ARGS);
    acc_flush(r, &acc);
    return opaque;
}

// A list that is not full ends the ray's visible part: close its last segment.
LANE_HELPER int integrate_list_end(Ray* r, int i_last, float delta, float ert, SCENE_PARAMS)
{
    Acc acc;
    acc_load(r, &acc);
    const int opaque = pi_leave(r, &acc, r->prev_i + 1, i_last, delta, ert, SCENE_ARGS);
    acc_flush(r, &acc);
    return opaque;
}

LANE_HELPER void integrate_finish(Ray* r, SCENE_PARAMS) { acc_opacity(r); }
