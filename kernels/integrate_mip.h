#pragma once
// Provides: the intensity-projection integrator (BLEND 1 maximum, 2 minimum): the first extreme
// density along the ray and its gradient, shown with their TF entry; subcubes whose density range
// cannot beat the extreme so far are leapt; no lists, no early termination (hooks: see walk.h).
#include "sample.h"

#define INTEGRATE_LISTS 0    // every sample counts: the whole ray through the subcube grid
#define INTEGRATE_RUN_ON 0   // a leap depends on the extreme so far: one subcube per step

#define BEATS(a, b) (BLEND == 1 ? (a) > (b) : (a) < (b))

typedef struct {
    float best_d, best_g;
    uint comp, trav;
} Acc;

LANE_HELPER void acc_load(Ray* r, Acc* a)
{
    a->best_d = r->best_d;
    a->best_g = r->best_g;
    a->comp = 0;
    a->trav = 0;
}

LANE_HELPER void acc_flush(Ray* r, Acc* a)
{
    r->best_d = a->best_d;
    r->best_g = a->best_g;
    r->comp += a->comp;
    r->trav += a->trav;
}

// A subcube whose density range cannot beat the extreme so far is one traversal step.
LANE_HELPER int integrate_leaps(Ray* r, Acc* acc, int sub, ulong mask, int i, int ib, float delta, float ert,
                                SCENE_PARAMS, int* opaque)
{
    const float lo = SUBCUBE_MIN(sub), hi = SUBCUBE_MAX(sub);
    if (!(BLEND == 1 ? hi <= acc->best_d : lo >= acc->best_d))
        return 0;
    acc->trav++;
    return 1;
}

LANE_HELPER int integrate_constant(Ray* r, Acc* acc, float value, int ia, int ib, float delta, float ert,
                                   SCENE_PARAMS)
{
    if (BEATS(value, acc->best_d)) {
        acc->best_d = value;
        acc->best_g = 0.0f;
    }
    acc->comp += ib - ia + 1;
    return 0;
}

// One step of LANES samples: the one-sample loop keeps the first sample that beats the extreme so
// far; per step that is the first lane holding the step's extreme, when it beats the extreme so
// far, so the result is the same.
LANE_HELPER int integrate_step(Ray* r, Acc* acc, LaneCells c, laneI last, uint in_range, laneU mask_lo,
                               laneU mask_hi, __global const DENSITY_T* D0, __global const GRAD_T* G0,
                               int gather_safe, float delta, float ert, SCENE_PARAMS)
{
    laneF d = lane_density(D0, c, gather_safe);
    d = c.i <= last ? d : (BLEND == 1 ? -INFINITY : INFINITY);
    acc->comp += LANE_COUNT(in_range);
    const float extreme = BLEND == 1 ? lane_max(d) : lane_min(d);
    if (BEATS(extreme, acc->best_d)) {
        acc->best_d = extreme;
        const int n = LANE_FIRST(LANE_BITS(d == extreme));
        LaneInts o;
        LaneFloats fx, fy, fz;
        o.v = c.o;
        fx.v = c.fx;
        fy.v = c.fy;
        fz.v = c.fz;
        acc->best_g = gradient_in_cell(G0 + o.a[n], fx.a[n], fy.a[n], fz.a[n], fp);
    }
    return 0;
}

LANE_HELPER int integrate_gap(Ray* r, int ia, int i_last, float delta, float ert, SCENE_PARAMS) { return 0; }
LANE_HELPER int integrate_list_end(Ray* r, int i_last, float delta, float ert, SCENE_PARAMS) { return 0; }

// The ray's colour: the TF entry of the extreme, if any sample was seen.
LANE_HELPER void integrate_finish(Ray* r, SCENE_PARAMS)
{
    if (BLEND == 1 ? r->best_d > -INFINITY : r->best_d < INFINITY) {
        __global const float* e = tf_entry(r->best_d, r->best_g, fp, table);
        r->cr = e[0];
        r->cg = e[1];
        r->cb = e[2];
        r->ca = e[3];
    }
}
