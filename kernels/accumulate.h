#pragma once
// Provides: the colour accumulator of the front-to-back integrators (composite, pre-integrated): Acc,
// kept in registers during a walk (acc_load from the Ray, acc_flush back), blend_entry, which
// composites one RGBA entry (premultiplied, opacity-corrected) under what the ray holds, and
// ACC_OPAQUE, early termination. The accumulator keeps the transmittance T = 1 - opacity: a sample
// is then one multiply on the serial chain (T *= 1 - a) where opacity needed a subtract and a
// multiply-add (A += (1 - A) a); acc_opacity gives the pixel its opacity at the end.
#include "simd.h"
#include "ray.h"

typedef struct {
    float cr, cg, cb, tr;
    uint comp, trav;
} Acc;

// The ray is opaque enough to stop: opacity 1 - T at least ert.
#define ACC_OPAQUE(tr, ert) ((tr) <= 1.0f - (ert))

// (Filled through a pointer: inlining a helper that returned the struct made clang emit an intrinsic
// that Oclgrind lacks.)
LANE_HELPER void acc_load(Ray* r, Acc* a)
{
    a->cr = r->cr;
    a->cg = r->cg;
    a->cb = r->cb;
    a->tr = r->tr;
    a->comp = 0;
    a->trav = 0;
}

// Hands the colour back to the Ray and adds the counts to its own.
LANE_HELPER void acc_flush(Ray* r, Acc* a)
{
    r->cr = a->cr;
    r->cg = a->cg;
    r->cb = a->cb;
    r->tr = a->tr;
    r->comp += a->comp;
    r->trav += a->trav;
}

// C += T c, T *= 1 - a for entry e = (c, a), counted as a composition.
LANE_HELPER void blend_entry(Acc* acc, __global const float* e)
{
    const float w = acc->tr;
    acc->cr += w * e[0];
    acc->cg += w * e[1];
    acc->cb += w * e[2];
    acc->tr = w * (1.0f - e[3]);
    acc->comp++;
}

// The pixel's opacity once the walk is over.
LANE_HELPER void acc_opacity(Ray* r)
{
    r->ca = 1.0f - r->tr;
}
