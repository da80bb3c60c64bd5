#pragma once
// Provides: the Ray (eye, direction, what the integrators accumulate, the counters of the current
// phase) and the global sample grid: sample i sits at t = (i + jitter) * delta, jitter a per-pixel
// hash in [0, 1) when built with JITTER (else 0); ceil/floor to sample indices, clamped; the ray's
// interval inside a box (ray_box); the ray through a pixel (pixel_ray).
#include "layout.h"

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
    float cr, cg, cb, ca;    // accumulated colour (premultiplied) and opacity (what the pixel gets)
    float tr;                // transmittance 1 - opacity while front-to-back modes accumulate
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

// The ray through the centre of pixel (px, py), in voxel coordinates (t stays world distance), with
// nothing accumulated yet, and its samples [*i_first, *i_last] inside the crop box and the clipping
// planes (none when *i_last < *i_first).
inline void pixel_ray(Ray* r, int px, int py, __constant FrameParams* fp, int* i_first, int* i_last)
{
    const float ox = fp->eye[0], oy = fp->eye[1], oz = fp->eye[2];
    float u = (2.0f * ((float)px + 0.5f) / (float)fp->width - 1.0f) * fp->tan_x;
    float v = (1.0f - 2.0f * ((float)py + 0.5f) / (float)fp->height) * fp->tan_y;
    float wx = fp->forward[0] + u * fp->right[0] + v * fp->up[0];
    float wy = fp->forward[1] + u * fp->right[1] + v * fp->up[1];
    float wz = fp->forward[2] + u * fp->right[2] + v * fp->up[2];
    float inv_len = 1.0f / sqrt(wx * wx + wy * wy + wz * wz);
    float dx = wx * inv_len * fp->inv_spacing[0];
    float dy = wy * inv_len * fp->inv_spacing[1];
    float dz = wz * inv_len * fp->inv_spacing[2];
    r->ox = ox; r->oy = oy; r->oz = oz;
    r->dx = dx; r->dy = dy; r->dz = dz;
    r->ix = safe_inverse(dx); r->iy = safe_inverse(dy); r->iz = safe_inverse(dz);
    r->cr = 0.0f; r->cg = 0.0f; r->cb = 0.0f; r->ca = 0.0f; r->tr = 1.0f;
    r->comp = 0; r->trav = 0;
    r->jit = JITTER ? pixel_jitter(px, py, fp->jitter_seed) : 0.0f;
    r->lx = -wx * inv_len; r->ly = -wy * inv_len; r->lz = -wz * inv_len;
    r->best_d = BLEND == 1 ? -INFINITY : INFINITY;
    r->best_g = 0.0f;

    // The sampled box by slabs: the volume box [0, size-1], cut by the crop box (box_lo/hi).
    const float2 box = ray_box(r, fp->box_lo[0], fp->box_lo[1], fp->box_lo[2], fp->box_hi[0], fp->box_hi[1],
                               fp->box_hi[2]);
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
    const float inv_delta = 1.0f / fp->delta;
    *i_first = ceil_clamped(t0 * inv_delta - JIT(r), 0, SAMPLE_LIMIT);
    *i_last = t1 >= t0 ? floor_clamped(t1 * inv_delta - JIT(r), -1, SAMPLE_LIMIT) : -1;
    r->first_i = *i_first;
    r->prev_i = *i_first - 2;      // nothing known yet
    r->prev_d = 0.0f;
    r->prev_g = 0.0f;
}
