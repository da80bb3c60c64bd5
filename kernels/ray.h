#pragma once
// Provides: the Ray (eye, direction, what the integrators accumulate, the counters of the current
// phase) and the global sample grid: sample i sits at t = (i + jitter) * delta, jitter a per-pixel
// hash in [0, 1) when built with JITTER (else 0); ceil/floor to sample indices, clamped; the ray's
// interval inside a box (ray_box).

#ifndef JITTER
#define JITTER 0
#endif
#if JITTER
#define JIT(r) ((r)->jit)
#else
#define JIT(r) 0.0f
#endif
#define SAMPLE_LIMIT (1 << 30)

typedef struct {
    float ox, oy, oz;        // eye, voxel coordinates
    float dx, dy, dz;        // direction per unit of t (world distance), voxel coordinates
    float ix, iy, iz;        // 1 / direction, finite
    float cr, cg, cb, ca;    // accumulated colour (premultiplied) and opacity
    uint comp, trav;         // compositing and traversal steps of the current phase
    uint comp_k, trav_k;     // those of the list phase (within k), once it is over
    float jit;               // ray start offset in [0, 1) samples (JITTER)
    float lx, ly, lz;        // towards the eye, world coordinates (SHADING headlight)
    float best_d, best_g;    // extreme density so far and its gradient (BLEND 1, 2)
    int first_i;             // first sample of the ray (PREINT: no segment ends there)
    int prev_i;              // last sample whose value is known, and its value (PREINT)
    float prev_d, prev_g;
} Ray;

// ceil/floor of x, clamped to [lo, hi] first so the int conversion is always defined. Plain
// operators instead of fmin/clamp/floor: on PoCL's CPU device those builtins are not inlined.
inline int ceil_clamped(float x, int lo, int hi)
{
    x = x < (float)lo ? (float)lo : (x > (float)hi ? (float)hi : x);
    int i = (int)x;
    return i + ((float)i < x ? 1 : 0);
}
inline int floor_clamped(float x, int lo, int hi)
{
    x = x < (float)lo ? (float)lo : (x > (float)hi ? (float)hi : x);
    int i = (int)x;
    return i - ((float)i > x ? 1 : 0);
}

// The ray's interval (t0, t1) inside the box [lo, hi] (voxel coordinates) by slabs; empty when
// t1 < t0. Plain operators, as above.
inline float2 ray_box(const Ray* r, float lx, float ly, float lz, float hx, float hy, float hz)
{
    float a0 = (lx - r->ox) * r->ix, a1 = (hx - r->ox) * r->ix;
    float b0 = (ly - r->oy) * r->iy, b1 = (hy - r->oy) * r->iy;
    float c0 = (lz - r->oz) * r->iz, c1 = (hz - r->oz) * r->iz;
    float t0 = a0 < a1 ? a0 : a1, t1 = a0 < a1 ? a1 : a0;
    float s0 = b0 < b1 ? b0 : b1, s1 = b0 < b1 ? b1 : b0;
    t0 = t0 > s0 ? t0 : s0;
    t1 = t1 < s1 ? t1 : s1;
    s0 = c0 < c1 ? c0 : c1;
    s1 = c0 < c1 ? c1 : c0;
    t0 = t0 > s0 ? t0 : s0;
    t1 = t1 < s1 ? t1 : s1;
    return (float2)(t0, t1);
}

inline float safe_inverse(float d) { return 1.0f / (d < 0.0f ? (d > -1e-20f ? -1e-20f : d) : (d < 1e-20f ? 1e-20f : d)); }

// Per-pixel offset in [0, 1): an integer hash, so jittered images are reproducible.
inline float pixel_jitter(int px, int py, int seed)
{
    uint h = ((uint)px * 0x8da6b343u) ^ ((uint)py * 0xd8163841u) ^ ((uint)seed * 0xcb1ab31fu);
    h ^= h >> 16;
    h *= 0x7feb352du;
    h ^= h >> 15;
    h *= 0x846ca68bu;
    h ^= h >> 16;
    return (float)(h >> 8) * (1.0f / 16777216.0f);
}
