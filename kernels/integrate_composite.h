#pragma once
// Provides: the composite integrator (the paper's mode, BLEND 0): front-to-back compositing of
// post-classified samples with early termination, headlight-shaded when built with SHADING; the
// hooks that walk.h calls (leap test, constant subcube, lane step in a brick; see walk.h).
#include "sample.h"
#include "shade.h"
#include "accumulate.h"

#define INTEGRATE_LISTS 1    // the tile lists apply (within k), then the grid beyond k
#define INTEGRATE_RUN_ON 1   // leaps exactly the subcubes whose leaf mask is 0: steps may run on

// A subcube no visible leaf of which the ray can meet is one traversal step.
LANE_HELPER int integrate_leaps(Ray* r, Acc* acc, int sub, ulong mask, int i, int ib, float delta, float ert,
                                SCENE_PARAMS, int* opaque)
{
    if (mask != 0UL)
        return 0;
    acc->trav++;
    return 1;
}

// Samples ia..ib of a constant subcube the TF shows: every sample is (its value, 0).
LANE_HELPER int integrate_constant(Ray* r, Acc* acc, float value, int ia, int ib, float delta, float ert,
                                   SCENE_PARAMS)
{
    __global const float* e = tf_entry(value, 0.0f, fp, table);
    for (int i = ia; i <= ib; ++i) {
        blend_entry(acc, e);
        if (ACC_OPAQUE(acc->tr, ert))
            return 1;
    }
    return 0;
}

// One step of LANES samples c.i in a brick (the lanes whose bit is in in_range): the leaf-mask test,
// density, gradient, TF entry and shading in the lanes, then compositing in sample order, so early
// termination and the counters are those of one sample at a time. Returns 1 once the ray is opaque.
LANE_HELPER int integrate_step(Ray* r, Acc* acc, LaneCells c, laneI last, uint in_range, laneU mask_lo,
                               laneU mask_hi, __global const DENSITY_T* D0, __global const GRAD_T* G0,
                               int gather_safe, float delta, float ert, SCENE_PARAMS)
{
    // Lanes out of range never composite.
    const uint live = leaf_hits(c, mask_lo, mask_hi) & in_range;
    if (!live) {
        acc->trav += LANE_COUNT(in_range);
        return 0;
    }
    // The corner pairs stay for shading, which differentiates the same trilinear reconstruction.
    const CornerPairs c00 = density_pairs(D0, c.o, 0, gather_safe), c10 = density_pairs(D0, c.o, ROW_Y, gather_safe);
    const CornerPairs c01 = density_pairs(D0, c.o, ROW_Z, gather_safe);
    const CornerPairs c11 = density_pairs(D0, c.o, ROW_Z + ROW_Y, gather_safe);
    const laneF d = trilinear(c00, c10, c01, c11, c.fx, c.fy, c.fz);
    LaneInts entry;
    entry.v = tf_index(d, lane_gradient(G0, c, fp), fp);
    LaneFloats lit, spec;
    if (SHADING)
        headlight(r, c00, c10, c01, c11, c.fx, c.fy, c.fz, fp, &lit.v, &spec.v);
    // Front to back over the live lanes, in lane order (the opacity of each sample weighs the
    // next). Lanes in range that miss the leaf mask are traversal steps, up to the lane where the
    // ray turns opaque; lanes after it are not counted, as in the one-sample loop. Walking the set
    // bits instead of testing every lane measured 0.95x the Phase II time (bonsai 512^2 far).
    if (!SHADING && live == ALL_LANES) {
        // Every lane composites: straight-line, without a branch per lane, and one termination test
        // at the end. The transmittance chain runs first, alone (the colours only need its weights),
        // then the colours. Transmittance never increases, so if the last lane leaves the ray short
        // of ert no earlier one reached it; if it does not, the loop below does the step lane by lane.
        LaneFloats w;
        float tr = acc->tr;
#pragma unroll
        for (int n = 0; n < LANES; ++n) {
            w.a[n] = tr;
            tr = tr * (1.0f - table[entry.a[n] + 3]);
        }
        if (!ACC_OPAQUE(tr, ert)) {
#pragma unroll
            for (int n = 0; n < LANES; ++n) {
                __global const float* e = table + entry.a[n];
                acc->cr += w.a[n] * e[0];
                acc->cg += w.a[n] * e[1];
                acc->cb += w.a[n] * e[2];
            }
            acc->tr = tr;
            acc->comp += LANES;
            return 0;
        }
    }
    uint todo = live, counted = in_range;
    while (todo) {
        const int n = LANE_FIRST(todo);
        todo &= todo - 1;
        __global const float* e = table + entry.a[n];
        if (SHADING) {
            const float w = acc->tr, s = spec.a[n] * e[3];
            acc->cr += w * (e[0] * lit.a[n] + s);
            acc->cg += w * (e[1] * lit.a[n] + s);
            acc->cb += w * (e[2] * lit.a[n] + s);
            acc->tr = w * (1.0f - e[3]);
            acc->comp++;
        } else {
            blend_entry(acc, e);
        }
        if (ACC_OPAQUE(acc->tr, ert)) {
            counted &= (2u << n) - 1u;
            acc->trav += LANE_COUNT(counted & ~live);
            return 1;
        }
    }
    acc->trav += LANE_COUNT(counted & ~live);
    return 0;
}

// The list walk's hooks: nothing to do before a block or where a list ends; the opacity at the end.
LANE_HELPER int integrate_gap(Ray* r, int ia, int i_last, float delta, float ert, SCENE_PARAMS) { return 0; }
LANE_HELPER int integrate_list_end(Ray* r, int i_last, float delta, float ert, SCENE_PARAMS) { return 0; }
LANE_HELPER void integrate_finish(Ray* r, SCENE_PARAMS) { acc_opacity(r); }
