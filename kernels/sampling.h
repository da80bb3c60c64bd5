#pragma once
// Provides: marching a ray's samples through one subcube (leaf-mask test, trilinear density and
// gradient from the subcube's brick, TF look-up, optional headlight shading, compositing), the
// same for maximum/minimum intensity projection, and grid walks over subcubes that leap the ones
// that cannot contribute. Plain operators instead of fmin/clamp/floor: on PoCL's CPU device those
// builtins are not inlined.
// Build options: BLEND (0 composite, 1 maximum, 2 minimum intensity), SHADING (0/1), JITTER (0/1),
// PREINT (0/1: composite pre-integrated segments between consecutive samples), LANES (1, or 8 or
// 16: march that many consecutive samples of a ray at once in vector lanes, for CPU devices).
#include "layout.h"

#ifndef BLEND
#define BLEND 0
#endif
#ifndef SHADING
#define SHADING 0
#endif
#ifndef JITTER
#define JITTER 0
#endif
#ifndef PREINT
#define PREINT 0
#endif
#ifndef LANES
#define LANES 1
#endif

// Sample i of a ray sits at t = (i + jitter) * delta; jitter is 0 unless built with JITTER.
#if JITTER
#define JIT(r) ((r)->jit)
#else
#define JIT(r) 0.0f
#endif

// The volume as the kernels see it: bricks of vertex densities (DENSITY_T) and gradient magnitudes
// (GRAD_T steps of fp->gradient_unit) for the subcubes that vary, brick ids per subcube (< 0: constant
// subcube), and per-subcube density min/max (a constant subcube's value is its min).
#define VOLUME_PARAMS __global const DENSITY_T* brick_density, __global const GRAD_T* brick_gradient, \
                      __global const int* brick_of, __global const float* subcube_range
#define VOLUME_ARGS brick_density, brick_gradient, brick_of, subcube_range

#define BRICK_SIDE (SUBCUBE + 1)
#define BRICK_VERTS (BRICK_SIDE * BRICK_SIDE * BRICK_SIDE)
#define HALF_SUBCUBE (SUBCUBE / 2)
#define SAMPLE_LIMIT (1 << 30)

// ceil/floor of x, clamped to [lo, hi] first so the int conversion is always defined.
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

typedef struct {
    float ox, oy, oz;        // eye, voxel coordinates
    float dx, dy, dz;        // direction per unit of t (world distance), voxel coordinates
    float ix, iy, iz;        // 1 / direction, finite
    float cr, cg, cb, ca;    // accumulated colour (premultiplied) and opacity
    uint comp, trav;         // compositing and traversal steps of the current phase
    float jit;               // ray start offset in [0, 1) samples (JITTER)
    float lx, ly, lz;        // towards the eye, world coordinates (SHADING headlight)
    float best_d, best_g;    // extreme density so far and its gradient (BLEND 1, 2)
    int first_i;             // first sample of the ray (PREINT: no segment ends there)
    int prev_i;              // last sample whose value is known, and its value (PREINT)
    float prev_d, prev_g;
} Ray;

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

inline float lerp3(float v000, float v001, float v010, float v011,
                   float v100, float v101, float v110, float v111, float fx, float fy, float fz)
{
    float a = v000 + fx * (v001 - v000);
    float b = v010 + fx * (v011 - v010);
    float c = v100 + fx * (v101 - v100);
    float d = v110 + fx * (v111 - v110);
    float e = a + fy * (b - a);
    float f = c + fy * (d - c);
    return e + fz * (f - e);
}

// Gradient magnitude in world units at (fx, fy, fz) of the cell whose first vertex is G[0]: the
// bricks hold it in steps of fp->gradient_unit.
inline float gradient_in_cell(__global const GRAD_T* G, float fx, float fy, float fz, __constant FrameParams* fp)
{
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    return lerp3(G[0], G[1], G[Y], G[Y + 1], G[Z], G[Z + 1], G[Z + Y], G[Z + Y + 1], fx, fy, fz) * fp->gradient_unit;
}

inline void composite_entry(Ray* r, __global const float* e)
{
    float w = 1.0f - r->ca;
    r->cr += w * e[0];
    r->cg += w * e[1];
    r->cb += w * e[2];
    r->ca += w * e[3];
}

inline __global const float* tf_entry(float d, float g, __constant FrameParams* fp, __global const float* table)
{
    float xd = (d - fp->density_lo) * fp->density_scale;
    float xg = (g - fp->gradient_lo) * fp->gradient_scale;
    float nd1 = (float)(fp->nd - 1), ng1 = (float)(fp->ng - 1);
    xd = xd < 0.0f ? 0.0f : (xd > nd1 ? nd1 : xd);
    xg = xg < 0.0f ? 0.0f : (xg > ng1 ? ng1 : xg);
    return table + (((int)xd) * fp->ng + (int)xg) * 4;
}

// The cells of subcube (sx, sy, sz) inside the volume (a subcube at a far face may be partial).
typedef struct {
    float lx, ly, lz;        // lower corner, voxel coordinates
    int nx, ny, nz;          // cells per axis
} SubcubeBox;

inline SubcubeBox subcube_box(int sx, int sy, int sz, __constant FrameParams* fp)
{
    SubcubeBox b;
    b.lx = (float)(sx * SUBCUBE);
    b.ly = (float)(sy * SUBCUBE);
    b.lz = (float)(sz * SUBCUBE);
    b.nx = (fp->size[0] - 1 - sx * SUBCUBE) < SUBCUBE ? fp->size[0] - 1 - sx * SUBCUBE : SUBCUBE;
    b.ny = (fp->size[1] - 1 - sy * SUBCUBE) < SUBCUBE ? fp->size[1] - 1 - sy * SUBCUBE : SUBCUBE;
    b.nz = (fp->size[2] - 1 - sz * SUBCUBE) < SUBCUBE ? fp->size[2] - 1 - sz * SUBCUBE : SUBCUBE;
    return b;
}

// Cell (inside the subcube) and position in the cell of sample i, which lies in the subcube's box up
// to rounding: clamping keeps every read inside the brick.
inline void cell_of_sample(Ray* r, SubcubeBox b, int i, float delta, int* cx, int* cy, int* cz,
                           float* fx, float* fy, float* fz)
{
    float t = ((float)i + JIT(r)) * delta;
    float qx = r->ox + t * r->dx - b.lx, qy = r->oy + t * r->dy - b.ly, qz = r->oz + t * r->dz - b.lz;
    float fnx = (float)b.nx, fny = (float)b.ny, fnz = (float)b.nz;
    qx = qx < 0.0f ? 0.0f : (qx > fnx ? fnx : qx);
    qy = qy < 0.0f ? 0.0f : (qy > fny ? fny : qy);
    qz = qz < 0.0f ? 0.0f : (qz > fnz ? fnz : qz);
    int x = (int)qx, y = (int)qy, z = (int)qz;
    x = x > b.nx - 1 ? b.nx - 1 : x;
    y = y > b.ny - 1 ? b.ny - 1 : y;
    z = z > b.nz - 1 ? b.nz - 1 : z;
    *cx = x;
    *cy = y;
    *cz = z;
    *fx = qx - (float)x;
    *fy = qy - (float)y;
    *fz = qz - (float)z;
}

// The subcube holding sample i (clamped into the grid) and the last sample, at most ib, before the
// ray leaves its box through the nearest far face.
inline int subcube_of_sample(Ray* r, int i, int ib, float delta, float inv_delta, __constant FrameParams* fp,
                             int* sx, int* sy, int* sz)
{
    const float mx = (float)(fp->size[0] - 1), my = (float)(fp->size[1] - 1), mz = (float)(fp->size[2] - 1);
    float t = ((float)i + JIT(r)) * delta;
    float px = r->ox + t * r->dx, py = r->oy + t * r->dy, pz = r->oz + t * r->dz;
    px = px < 0.0f ? 0.0f : (px > mx ? mx : px);
    py = py < 0.0f ? 0.0f : (py > my ? my : py);
    pz = pz < 0.0f ? 0.0f : (pz > mz ? mz : pz);
    int x = (int)px >> LOG2_SUBCUBE, y = (int)py >> LOG2_SUBCUBE, z = (int)pz >> LOG2_SUBCUBE;
    x = x > fp->grid[0] - 1 ? fp->grid[0] - 1 : x;
    y = y > fp->grid[1] - 1 ? fp->grid[1] - 1 : y;
    z = z > fp->grid[2] - 1 ? fp->grid[2] - 1 : z;
    float hx = (float)((r->ix > 0.0f ? x + 1 : x) * SUBCUBE);
    float hy = (float)((r->iy > 0.0f ? y + 1 : y) * SUBCUBE);
    float hz = (float)((r->iz > 0.0f ? z + 1 : z) * SUBCUBE);
    float tx = (hx - r->ox) * r->ix, ty = (hy - r->oy) * r->iy, tz = (hz - r->oz) * r->iz;
    float te = tx < ty ? tx : ty;
    te = te < tz ? te : tz;
    *sx = x;
    *sy = y;
    *sz = z;
    return floor_clamped(te * inv_delta - JIT(r), i, ib);
}

#if PREINT
// Density and gradient at sample i wherever it lies (the pre-integrated walks need the sample just
// outside a skipped stretch).
inline void value_at(Ray* r, int i, float delta, __constant FrameParams* fp,
                     VOLUME_PARAMS, float* d, float* g)
{
    float t = ((float)i + JIT(r)) * delta;
    float mx = (float)(fp->size[0] - 1), my = (float)(fp->size[1] - 1), mz = (float)(fp->size[2] - 1);
    float px = r->ox + t * r->dx, py = r->oy + t * r->dy, pz = r->oz + t * r->dz;
    px = px < 0.0f ? 0.0f : (px > mx ? mx : px);
    py = py < 0.0f ? 0.0f : (py > my ? my : py);
    pz = pz < 0.0f ? 0.0f : (pz > mz ? mz : pz);
    int cx = (int)px, cy = (int)py, cz = (int)pz;
    cx = cx > fp->size[0] - 2 ? fp->size[0] - 2 : cx;
    cy = cy > fp->size[1] - 2 ? fp->size[1] - 2 : cy;
    cz = cz > fp->size[2] - 2 ? fp->size[2] - 2 : cz;
    int sx = cx >> LOG2_SUBCUBE, sy = cy >> LOG2_SUBCUBE, sz = cz >> LOG2_SUBCUBE;
    const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
    int brick = brick_of[sub];
    if (brick < 0) {
        *d = subcube_range[2 * sub];
        *g = 0.0f;
        return;
    }
    float fx = px - (float)cx, fy = py - (float)cy, fz = pz - (float)cz;
    size_t o = (size_t)brick * BRICK_VERTS + (((cz & (SUBCUBE - 1)) * BRICK_SIDE + (cy & (SUBCUBE - 1))) * BRICK_SIDE
                                   + (cx & (SUBCUBE - 1)));
    __global const DENSITY_T* D = brick_density + o;
    __global const GRAD_T* G = brick_gradient + o;
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    *d = lerp3((float)D[0], (float)D[1], (float)D[Y], (float)D[Y + 1],
               (float)D[Z], (float)D[Z + 1], (float)D[Z + Y], (float)D[Z + Y + 1], fx, fy, fz);
    *g = gradient_in_cell(G, fx, fy, fz, fp);
}

// Composites the segment from the known previous sample to sample i with value (d, g), fetching
// sample i-1 first when the walk skipped it. Returns 1 once the ray is opaque.
inline int pi_sample(Ray* r, int i, float d, float g, float delta, float ert, __constant FrameParams* fp,
                     VOLUME_PARAMS, __global const float* table)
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
    composite_entry(r, table + ((((int)xg) * fp->nd + (int)xf) * fp->nd + (int)xb) * 4);
    r->comp++;
    return r->ca >= ert;
}

// Before the walk skips from sample i on: the segment into the skipped stretch still counts.
inline int pi_leave(Ray* r, int i, int i_last, float delta, float ert, __constant FrameParams* fp,
                    VOLUME_PARAMS, __global const float* table)
{
    if (r->prev_i != i - 1 || i > i_last || i <= r->first_i)
        return 0;
    float d, g;
    value_at(r, i, delta, fp, VOLUME_ARGS, &d, &g);
    return pi_sample(r, i, d, g, delta, ert, fp, VOLUME_ARGS, table);
}
#endif

#if LANES > 1
// LANES (8 or 16) consecutive samples of one ray in vector lanes. PoCL does not vectorise the
// per-ray loops across work-items (they diverge), so the SIMD is explicit and along the ray instead.
// laneF/laneI/laneU: one float/int/uint per lane; 16 lanes take a zmm register where built for
// AVX-512, two ymm halves where only for AVX2.
#if LANES == 16
typedef float16 laneF;
typedef int16 laneI;
typedef uint16 laneU;
#define AS_LANEF(v) as_float16(v)
#define LANE_IDS ((int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
#elif LANES == 8
typedef float8 laneF;
typedef int8 laneI;
typedef uint8 laneU;
#define AS_LANEF(v) as_float8(v)
#define LANE_IDS ((int8)(0, 1, 2, 3, 4, 5, 6, 7))
#else
#error "LANES must be 1, 8 or 16"
#endif
#define ALL_LANES ((1u << LANES) - 1u)

#if defined(__clang__)
#define TO_LANEF(v) __builtin_convertvector((v), laneF)
#define TO_LANEI(v) __builtin_convertvector((v), laneI)
#define TO_LANEU(v) __builtin_convertvector((v), laneU)
#elif LANES == 16
#define TO_LANEF(v) convert_float16(v)
#define TO_LANEI(v) convert_int16_rtz(v)
#define TO_LANEU(v) convert_uint16(v)
#else
#define TO_LANEF(v) convert_float8(v)
#define TO_LANEI(v) convert_int8_rtz(v)
#define TO_LANEU(v) convert_uint8(v)
#endif
// sqrt(laneF) is an out-of-line library call on PoCL.
#if defined(__clang__) && defined(__AVX2__) && LANES == 16
#define SQRT_LANES(v) ((float16)(__builtin_ia32_sqrtps256((v).lo), __builtin_ia32_sqrtps256((v).hi)))
#elif defined(__clang__) && defined(__AVX2__)
#define SQRT_LANES(v) __builtin_ia32_sqrtps256(v)
#else
#define SQRT_LANES(v) sqrt(v)
#endif

// A cell corner pair (x, x+1) for each lane.
typedef struct {
    laneF lo, hi;
} CornerPairs;

// PoCL left density_pairs out of line (a struct of two laneF through memory per call): inlining the
// lane helpers measured 0.77x the Phase II time of bonsai 1024^2 far. Only for x86: forced inlining
// at -O0 emits an LLVM intrinsic that Oclgrind's interpreter lacks.
#if defined(__AVX2__)
#define LANE_HELPER __attribute__((always_inline)) inline
#else
#define LANE_HELPER inline
#endif

#if defined(__AVX2__)
// One gather of a dword per lane at byte offsets `off` from p loads both corners of a pair for
// every lane: half the loads of element reads, and no per-lane inserts. x86 reads unaligned
// dwords; the host builds LANES > 1 only for CPU devices.
#define GATHER8(p, off) __builtin_ia32_gatherd_d256((int8)0, (const int*)(ulong)(p), (off), (int8)(-1), 1)
#if LANES == 16 && defined(__AVX512F__)
#define GATHER_DWORDS(p, off) __builtin_ia32_gathersiv16si((int16)0, (const int*)(ulong)(p), (off), (ushort)0xffff, 1)
#elif LANES == 16
#define GATHER_DWORDS(p, off) ((int16)(GATHER8(p, (off).lo), GATHER8(p, (off).hi)))
#else
#define GATHER_DWORDS(p, off) GATHER8(p, off)
#endif
#endif

// Lane masks as bits (lane n -> bit n), the number of bits set and the lowest one: x86 instructions
// where built for AVX2, bit arithmetic elsewhere (Oclgrind lacks the LLVM intrinsics that
// __builtin_popcount and __builtin_ctz become).
#if defined(__AVX2__)
#define BITS8(m) ((uint)__builtin_ia32_movmskps256(as_float8(m)))
#define POPCOUNT(b) ((uint)__builtin_popcount(b))
#define CTZ(b) __builtin_ctz(b)
#else
#define BITS8(m) ((uint)(((m).s0 & 1) | ((m).s1 & 2) | ((m).s2 & 4) | ((m).s3 & 8) | ((m).s4 & 16) | \
                         ((m).s5 & 32) | ((m).s6 & 64) | ((m).s7 & 128)))
inline uint popcount16(uint b)
{
    b = b - ((b >> 1) & 0x5555u);
    b = (b & 0x3333u) + ((b >> 2) & 0x3333u);
    b = (b + (b >> 4)) & 0x0f0fu;
    return (b + (b >> 8)) & 0x1fu;
}
#define POPCOUNT(b) popcount16(b)
#define CTZ(b) ((int)popcount16(((b) & (0u - (b))) - 1u))
#endif

#define READS8(P, o, k) (float8)((float)P[o.s0 + (k)], (float)P[o.s1 + (k)], (float)P[o.s2 + (k)], \
    (float)P[o.s3 + (k)], (float)P[o.s4 + (k)], (float)P[o.s5 + (k)], (float)P[o.s6 + (k)], (float)P[o.s7 + (k)])
#if LANES == 16
#define LANE_BITS(m) (BITS8((m).lo) | (BITS8((m).hi) << 8))
#define LANE_READS(P, o, k) ((float16)(READS8(P, (o).lo, k), READS8(P, (o).hi, k)))
#else
#define LANE_BITS(m) BITS8(m)
#define LANE_READS(P, o, k) READS8(P, o, k)
#endif

// Densities at vertex offsets o + row and o + row + 1 of a brick; element reads unless gather_safe
// (GATHER_SAFE below).
LANE_HELPER CornerPairs density_pairs(__global const DENSITY_T* D, laneI o, int row, int gather_safe)
{
    CornerPairs p;
#if defined(__AVX2__)
    if (gather_safe) {
        const DENSITY_T minus_one = (DENSITY_T)-1;
        if (sizeof(DENSITY_T) == 4) {    // float
            p.lo = AS_LANEF(GATHER_DWORDS(D, (o + row) * 4));
            p.hi = AS_LANEF(GATHER_DWORDS(D, (o + row + 1) * 4));
        } else if (sizeof(DENSITY_T) == 2) {
            laneI g = GATHER_DWORDS(D, (o + row) * 2);
            if (minus_one < (DENSITY_T)0) {   // short: sign-extend each half
                p.lo = TO_LANEF((g << 16) >> 16);
                p.hi = TO_LANEF(g >> 16);
            } else {
                p.lo = TO_LANEF(g & 0xffff);
                p.hi = TO_LANEF((g >> 16) & 0xffff);
            }
        } else {
            laneI g = GATHER_DWORDS(D, o + row);
            p.lo = TO_LANEF(g & 0xff);
            p.hi = TO_LANEF((g >> 8) & 0xff);
        }
        return p;
    }
#endif
    p.lo = LANE_READS(D, o, row);
    p.hi = LANE_READS(D, o, row + 1);
    return p;
}

// Gradient steps at vertex offsets o + row and o + row + 1 (ushort: a dword covers the pair exactly).
LANE_HELPER CornerPairs gradient_pairs(__global const GRAD_T* G, laneI o, int row)
{
    CornerPairs p;
#if defined(__AVX2__)
    laneI g = GATHER_DWORDS(G, (o + row) * 2);
    p.lo = TO_LANEF(g & 0xffff);
    p.hi = TO_LANEF((g >> 16) & 0xffff);
#else
    p.lo = LANE_READS(G, o, row);
    p.hi = LANE_READS(G, o, row + 1);
#endif
    return p;
}

// Trilinear interpolation from the four corner pairs (rows y, y+1 at z and z+1) of each lane's cell.
LANE_HELPER laneF lerp3_lanes(CornerPairs r00, CornerPairs r10, CornerPairs r01, CornerPairs r11,
                          laneF fx, laneF fy, laneF fz)
{
    laneF a = r00.lo + fx * (r00.hi - r00.lo);
    laneF b = r10.lo + fx * (r10.hi - r10.lo);
    laneF c = r01.lo + fx * (r01.hi - r01.lo);
    laneF d = r11.lo + fx * (r11.hi - r11.lo);
    laneF e = a + fy * (b - a);
    laneF f = c + fy * (d - c);
    return e + fz * (f - e);
}

// cell_of_sample for samples i..i+7: each lane's cell in the subcube, its first vertex in the brick
// (o) and the position in the cell.
typedef struct {
    laneI i, x, y, z, o;
    laneF fx, fy, fz;
} LaneCells;

// The subcube box of each lane (a step may run from one subcube into the next ones).
typedef struct {
    laneF lx, ly, lz;
    laneI nx, ny, nz;
} LaneBoxes;


// Lanes from `first` on in box b.
LANE_HELPER void lane_boxes_from(LaneBoxes* l, SubcubeBox b, int first)
{
    const laneI in_b = LANE_IDS >= first;
    l->lx = in_b ? (laneF)b.lx : l->lx;
    l->ly = in_b ? (laneF)b.ly : l->ly;
    l->lz = in_b ? (laneF)b.lz : l->lz;
    l->nx = in_b ? (laneI)b.nx : l->nx;
    l->ny = in_b ? (laneI)b.ny : l->ny;
    l->nz = in_b ? (laneI)b.nz : l->nz;
}

LANE_HELPER LaneBoxes lane_box(SubcubeBox a)
{
    LaneBoxes l;
    l.lx = (laneF)a.lx;
    l.ly = (laneF)a.ly;
    l.lz = (laneF)a.lz;
    l.nx = (laneI)a.nx;
    l.ny = (laneI)a.ny;
    l.nz = (laneI)a.nz;
    return l;
}

LANE_HELPER LaneCells lane_cells(Ray* r, LaneBoxes box, int i, float delta)
{
    const laneF fnx = TO_LANEF(box.nx), fny = TO_LANEF(box.ny), fnz = TO_LANEF(box.nz);
    LaneCells c;
    c.i = i + LANE_IDS;
    laneF t = (TO_LANEF(c.i) + JIT(r)) * delta;
    laneF qx = r->ox + t * r->dx - box.lx, qy = r->oy + t * r->dy - box.ly, qz = r->oz + t * r->dz - box.lz;
    qx = qx < 0.0f ? 0.0f : (qx > fnx ? fnx : qx);
    qy = qy < 0.0f ? 0.0f : (qy > fny ? fny : qy);
    qz = qz < 0.0f ? 0.0f : (qz > fnz ? fnz : qz);
    c.x = TO_LANEI(qx);
    c.y = TO_LANEI(qy);
    c.z = TO_LANEI(qz);
    c.x = c.x > box.nx - 1 ? box.nx - 1 : c.x;
    c.y = c.y > box.ny - 1 ? box.ny - 1 : c.y;
    c.z = c.z > box.nz - 1 ? box.nz - 1 : c.z;
    c.fx = qx - TO_LANEF(c.x);
    c.fy = qy - TO_LANEF(c.y);
    c.fz = qz - TO_LANEF(c.z);
    c.o = (c.z * BRICK_SIDE + c.y) * BRICK_SIDE + c.x;
    return c;
}

// A dword read at a one-byte density reaches two bytes past the pair, off the end of the buffers in
// the last brick; density_pairs reads elements there.
#define GATHER_SAFE(brick, fp) (sizeof(DENSITY_T) > 1 || (brick) != (fp)->last_brick)

// Trilinear density of each lane's sample.
LANE_HELPER laneF lane_density(__global const DENSITY_T* D0, LaneCells c, int gather_safe)
{
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    return lerp3_lanes(density_pairs(D0, c.o, 0, gather_safe), density_pairs(D0, c.o, Y, gather_safe),
                       density_pairs(D0, c.o, Z, gather_safe), density_pairs(D0, c.o, Z + Y, gather_safe),
                       c.fx, c.fy, c.fz);
}

// Gradient magnitude of each lane's sample, world units (gradient_in_cell per lane).
LANE_HELPER laneF lane_gradient(__global const GRAD_T* G0, LaneCells c, __constant FrameParams* fp)
{
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    return lerp3_lanes(gradient_pairs(G0, c.o, 0), gradient_pairs(G0, c.o, Y), gradient_pairs(G0, c.o, Z),
                       gradient_pairs(G0, c.o, Z + Y), c.fx, c.fy, c.fz) * fp->gradient_unit;
}

// A ray's colour, opacity and counters while it marches in the lanes (registers, not the Ray).
typedef struct {
    float cr, cg, cb, ca;
    uint comp, trav;
} LaneAcc;

// (Filled through a pointer: inlining a helper that returned the struct made clang emit an intrinsic
// that Oclgrind lacks.)
LANE_HELPER void lane_acc_load(Ray* r, LaneAcc* a)
{
    a->cr = r->cr;
    a->cg = r->cg;
    a->cb = r->cb;
    a->ca = r->ca;
    a->comp = 0;
    a->trav = 0;
}

// Hands the colour back to the Ray and adds the counts to its own.
LANE_HELPER void lane_acc_flush(Ray* r, LaneAcc* a)
{
    r->cr = a->cr;
    r->cg = a->cg;
    r->cb = a->cb;
    r->ca = a->ca;
    r->comp += a->comp;
    r->trav += a->trav;
    a->comp = 0;
    a->trav = 0;
}

// One step of LANES samples c.i (lanes whose bit is in in_range), with the same arithmetic per
// sample as march_subcube's one-sample loop and compositing in sample order, so the image and the
// counters are the same. mask_lo/hi: the leaf mask words of each lane's subcube. D0/G0: the brick the
// offsets c.o count from. Returns 1 once the ray is opaque.
LANE_HELPER int composite_step(Ray* r, LaneAcc* acc, LaneCells c, laneU mask_lo, laneU mask_hi, uint in_range,
                               __global const DENSITY_T* D0, __global const GRAD_T* G0, int gather_safe,
                               float ert, __constant FrameParams* fp, __global const float* table)
{
    const laneI x = c.x, y = c.y, z = c.z;
    const laneF fx = c.fx, fy = c.fy, fz = c.fz;
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    const float nd1 = (float)(fp->nd - 1), ng1 = (float)(fp->ng - 1);
    // Leaf-mask test; lanes out of range never composite.
    laneI leaf = ((z >> 1) * HALF_SUBCUBE + (y >> 1)) * HALF_SUBCUBE + (x >> 1);
    laneU word = leaf < 32 ? mask_lo : mask_hi;
    laneI hit = ((word >> TO_LANEU(leaf & 31)) & 1u) != 0u;
    const uint live = LANE_BITS(hit) & in_range;
    if (!live) {
        acc->trav += POPCOUNT(in_range);
        return 0;
    }
    // The corner pairs stay for shading, which differentiates the same trilinear reconstruction.
    const CornerPairs c00 = density_pairs(D0, c.o, 0, gather_safe), c10 = density_pairs(D0, c.o, Y, gather_safe);
    const CornerPairs c01 = density_pairs(D0, c.o, Z, gather_safe), c11 = density_pairs(D0, c.o, Z + Y, gather_safe);
    laneF d = lerp3_lanes(c00, c10, c01, c11, fx, fy, fz);
    laneF g = lane_gradient(G0, c, fp);
    // tf_entry, per lane
    laneF xd = (d - fp->density_lo) * fp->density_scale;
    laneF xg = (g - fp->gradient_lo) * fp->gradient_scale;
    xd = xd < 0.0f ? 0.0f : (xd > nd1 ? nd1 : xd);
    xg = xg < 0.0f ? 0.0f : (xg > ng1 ? ng1 : xg);
    const laneI entry = (TO_LANEI(xd) * fp->ng + TO_LANEI(xg)) * 4;
#if SHADING
    // march_subcube's headlight shading, per lane (v000 = c00.lo, v001 = c00.hi, v010 = c10.lo, ...).
    laneF ax = c00.hi - c00.lo, bx = c10.hi - c10.lo, cx_ = c01.hi - c01.lo, dx_ = c11.hi - c11.lo;
    laneF ex = ax + fy * (bx - ax), gx_ = ex + fz * ((cx_ + fy * (dx_ - cx_)) - ex);
    laneF ay = c10.lo - c00.lo, by = c10.hi - c00.hi, cy_ = c11.lo - c01.lo, dy_ = c11.hi - c01.hi;
    laneF ey = ay + fx * (by - ay), gy_ = ey + fz * ((cy_ + fx * (dy_ - cy_)) - ey);
    laneF az = c01.lo - c00.lo, bz = c01.hi - c00.hi, cz_ = c11.lo - c10.lo, dz_ = c11.hi - c10.hi;
    laneF ez = az + fx * (bz - az), gz_ = ez + fy * ((cz_ + fx * (dz_ - cz_)) - ez);
    gx_ /= fp->spacing[0];
    gy_ /= fp->spacing[1];
    gz_ /= fp->spacing[2];
    laneF gg = gx_ * gx_ + gy_ * gy_ + gz_ * gz_;
    laneF ndl = (gx_ * r->lx + gy_ * r->ly + gz_ * r->lz) / SQRT_LANES(gg);
    ndl = ndl < 0.0f ? -ndl : ndl;
    ndl = gg > 1e-20f ? ndl : 1.0f;
    const float n_ = fp->shininess;
    union { laneF v; float a[LANES]; } lit_lane, spec_lane;
    lit_lane.v = fp->ambient + fp->diffuse * ndl;
    spec_lane.v = fp->specular * (ndl / (n_ - n_ * ndl + ndl));
#define SHADE(n) \
        float spec = spec_lane.a[n] * e[3]; \
        acc->cr += w * (e[0] * lit_lane.a[n] + spec); \
        acc->cg += w * (e[1] * lit_lane.a[n] + spec); \
        acc->cb += w * (e[2] * lit_lane.a[n] + spec);
#else
#define SHADE(n) \
        acc->cr += w * e[0]; \
        acc->cg += w * e[1]; \
        acc->cb += w * e[2];
#endif
    // Front to back over the live lanes, in lane order (the opacity of each sample weighs the
    // next). Lanes in range that miss the leaf mask are traversal steps, up to the lane where the
    // ray turns opaque; lanes after it are not counted, as in the one-sample loop. Walking the set
    // bits instead of testing every lane measured 0.95x the Phase II time (bonsai 512^2 far).
    union { laneI v; int a[LANES]; } entry_lane;
    entry_lane.v = entry;
    uint todo = live, counted = in_range;
    while (todo) {
        const int n = CTZ(todo);
        todo &= todo - 1;
        __global const float* e = table + entry_lane.a[n];
        float w = 1.0f - acc->ca;
        SHADE(n)
        acc->ca += w * e[3];
        acc->comp++;
        if (acc->ca >= ert) {
            counted &= (2u << n) - 1u;
            acc->trav += POPCOUNT(counted & ~live);
            return 1;
        }
    }
    acc->trav += POPCOUNT(counted & ~live);
#undef SHADE
    return 0;
}

// march_subcube's loop for a brick, LANES samples per step.
inline int march_brick_lanes(Ray* r, SubcubeBox box, ulong mask, __global const DENSITY_T* D0,
                             __global const GRAD_T* G0, int gather_safe, int ia, int ib, float delta,
                             float ert, __constant FrameParams* fp, __global const float* table)
{
    LaneAcc acc;
    lane_acc_load(r, &acc);
    const laneU mask_lo = (laneU)(uint)mask, mask_hi = (laneU)(uint)(mask >> 32);
    const LaneBoxes boxes = lane_box(box);
    int opaque = 0;
    for (int i = ia; i <= ib && !opaque; i += LANES) {
        const LaneCells c = lane_cells(r, boxes, i, delta);
        opaque = composite_step(r, &acc, c, mask_lo, mask_hi, LANE_BITS(c.i <= ib), D0, G0, gather_safe, ert, fp,
                                table);
    }
    lane_acc_flush(r, &acc);
    return opaque;
}

// project_subcube's loop for a brick, LANES samples per step. The sequential loop keeps the first
// sample that beats the extreme so far; per step that is the first lane holding the step's extreme,
// when it beats the extreme so far, so the result is the same.
inline void project_brick_lanes(Ray* r, SubcubeBox box, __global const DENSITY_T* D0, __global const GRAD_T* G0,
                                int gather_safe, int ia, int ib, float delta, __constant FrameParams* fp)
{
    const float none = BLEND == 1 ? -INFINITY : INFINITY;
    const LaneBoxes boxes = lane_box(box);
    for (int i = ia; i <= ib; i += LANES) {
        const LaneCells c = lane_cells(r, boxes, i, delta);
        laneF d = lane_density(D0, c, gather_safe);
        d = c.i <= ib ? d : none;
        r->comp += ib - i + 1 < LANES ? ib - i + 1 : LANES;
#if LANES == 16
        float8 h8 = BLEND == 1 ? (d.lo > d.hi ? d.lo : d.hi) : (d.lo < d.hi ? d.lo : d.hi);
#else
        float8 h8 = d;
#endif
        float4 h = BLEND == 1 ? (h8.lo > h8.hi ? h8.lo : h8.hi) : (h8.lo < h8.hi ? h8.lo : h8.hi);
        float2 q = BLEND == 1 ? (h.lo > h.hi ? h.lo : h.hi) : (h.lo < h.hi ? h.lo : h.hi);
        float extreme = BLEND == 1 ? (q.x > q.y ? q.x : q.y) : (q.x < q.y ? q.x : q.y);
        if (BLEND == 1 ? extreme > r->best_d : extreme < r->best_d) {
            r->best_d = extreme;
#define FIRST_EXTREME(s) \
            if (d.s == extreme) { \
                r->best_g = gradient_in_cell(G0 + c.o.s, c.fx.s, c.fy.s, c.fz.s, fp); \
                continue; \
            }
            FIRST_EXTREME(s0) FIRST_EXTREME(s1) FIRST_EXTREME(s2) FIRST_EXTREME(s3)
            FIRST_EXTREME(s4) FIRST_EXTREME(s5) FIRST_EXTREME(s6) FIRST_EXTREME(s7)
#if LANES == 16
            FIRST_EXTREME(s8) FIRST_EXTREME(s9) FIRST_EXTREME(sa) FIRST_EXTREME(sb)
            FIRST_EXTREME(sc) FIRST_EXTREME(sd) FIRST_EXTREME(se) FIRST_EXTREME(sf)
#endif
#undef FIRST_EXTREME
        }
    }
}
#endif

// Samples ia..ib of the ray, all inside subcube (sx, sy, sz) up to rounding. Returns 1 once the
// ray is opaque (A >= ert).
inline int march_subcube(Ray* r, int sx, int sy, int sz, int ia, int ib, float delta, float ert,
                         __constant FrameParams* fp,
                         VOLUME_PARAMS, __global const ulong* subcube_mask,
                         __global const float* table)
{
    const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
    const ulong mask = subcube_mask[sub];
    const int brick = brick_of[sub];
    if (brick < 0) {
        // A constant subcube the TF shows: every sample is (its value, 0).
        const float value = subcube_range[2 * sub];
#if PREINT
        for (int i = ia; i <= ib; ++i)
            if (pi_sample(r, i, value, 0.0f, delta, ert, fp, VOLUME_ARGS, table))
                return 1;
#else
        __global const float* e = tf_entry(value, 0.0f, fp, table);
        for (int i = ia; i <= ib; ++i) {
            composite_entry(r, e);
            r->comp++;
            if (r->ca >= ert)
                return 1;
        }
#endif
        return 0;
    }
    const SubcubeBox box = subcube_box(sx, sy, sz, fp);
    __global const DENSITY_T* D0 = brick_density + (size_t)brick * BRICK_VERTS;
    __global const GRAD_T* G0 = brick_gradient + (size_t)brick * BRICK_VERTS;
#if LANES > 1 && !PREINT
    return march_brick_lanes(r, box, mask, D0, G0, GATHER_SAFE(brick, fp), ia, ib, delta, ert, fp, table);
#elif LANES > 1
    // Densities and gradients of LANES samples per step in the lanes; each segment then composites
    // in order through pi_sample, as the one-sample loop below does.
    {
        const LaneBoxes boxes = lane_box(box);
        const int gather_safe = GATHER_SAFE(brick, fp);
        for (int i = ia; i <= ib; i += LANES) {
            const LaneCells c = lane_cells(r, boxes, i, delta);
            const laneF d = lane_density(D0, c, gather_safe), g = lane_gradient(G0, c, fp);
#define SEGMENT_LANE(n, s) \
            if (i + n <= ib && pi_sample(r, i + n, d.s, g.s, delta, ert, fp, VOLUME_ARGS, table)) \
                return 1;
            SEGMENT_LANE(0, s0) SEGMENT_LANE(1, s1) SEGMENT_LANE(2, s2) SEGMENT_LANE(3, s3)
            SEGMENT_LANE(4, s4) SEGMENT_LANE(5, s5) SEGMENT_LANE(6, s6) SEGMENT_LANE(7, s7)
#if LANES == 16
            SEGMENT_LANE(8, s8) SEGMENT_LANE(9, s9) SEGMENT_LANE(10, sa) SEGMENT_LANE(11, sb)
            SEGMENT_LANE(12, sc) SEGMENT_LANE(13, sd) SEGMENT_LANE(14, se) SEGMENT_LANE(15, sf)
#endif
#undef SEGMENT_LANE
        }
        return 0;
    }
#endif
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    for (int i = ia; i <= ib; ++i) {
        int cx, cy, cz;
        float fx, fy, fz;
        cell_of_sample(r, box, i, delta, &cx, &cy, &cz, &fx, &fy, &fz);
#if !PREINT
        // (Pre-integration evaluates every sample of a visible subcube: a segment may cross leaves.)
        int leaf = ((cz >> 1) * HALF_SUBCUBE + (cy >> 1)) * HALF_SUBCUBE + (cx >> 1);
        if (!((mask >> leaf) & 1UL)) {
            r->trav++;
            continue;
        }
#endif
        int o = (cz * BRICK_SIDE + cy) * BRICK_SIDE + cx;
        __global const DENSITY_T* D = D0 + o;
        __global const GRAD_T* G = G0 + o;
        float v000 = (float)D[0], v001 = (float)D[1], v010 = (float)D[Y], v011 = (float)D[Y + 1];
        float v100 = (float)D[Z], v101 = (float)D[Z + 1], v110 = (float)D[Z + Y], v111 = (float)D[Z + Y + 1];
        float d = lerp3(v000, v001, v010, v011, v100, v101, v110, v111, fx, fy, fz);
        float g = gradient_in_cell(G, fx, fy, fz, fp);
#if PREINT
        if (pi_sample(r, i, d, g, delta, ert, fp, VOLUME_ARGS, table))
            return 1;
        continue;
#endif
        __global const float* e = tf_entry(d, g, fp, table);
#if SHADING
        // Normal: the exact gradient of the trilinear reconstruction in this cell (it reuses the
        // corners already loaded), in world units; two-sided Blinn-Phong with a headlight (H = L).
        float ax = v001 - v000, bx = v011 - v010, cx_ = v101 - v100, dx_ = v111 - v110;
        float ex = ax + fy * (bx - ax), gx_ = ex + fz * ((cx_ + fy * (dx_ - cx_)) - ex);
        float ay = v010 - v000, by = v011 - v001, cy_ = v110 - v100, dy_ = v111 - v101;
        float ey = ay + fx * (by - ay), gy_ = ey + fz * ((cy_ + fx * (dy_ - cy_)) - ey);
        float az = v100 - v000, bz = v101 - v001, cz_ = v110 - v010, dz_ = v111 - v011;
        float ez = az + fx * (bz - az), gz_ = ez + fy * ((cz_ + fx * (dz_ - cz_)) - ez);
        gx_ /= fp->spacing[0];
        gy_ /= fp->spacing[1];
        gz_ /= fp->spacing[2];
        float gg = gx_ * gx_ + gy_ * gy_ + gz_ * gz_;
        float ndl = 1.0f;
        if (gg > 1e-20f) {
            ndl = (gx_ * r->lx + gy_ * r->ly + gz_ * r->lz) / sqrt(gg);
            ndl = ndl < 0.0f ? -ndl : ndl;
        }
        float lit = fp->ambient + fp->diffuse * ndl;
        // Specular ndl^n by Schlick's rational approximation x / (n - n x + x): pow() is a library
        // call on PoCL's CPU device and made shading cost 5x the plain render.
        float n = fp->shininess;
        float spec = fp->specular * (ndl / (n - n * ndl + ndl)) * e[3];
        float w = 1.0f - r->ca;
        r->cr += w * (e[0] * lit + spec);
        r->cg += w * (e[1] * lit + spec);
        r->cb += w * (e[2] * lit + spec);
        r->ca += w * e[3];
#else
        composite_entry(r, e);
#endif
        r->comp++;
        if (r->ca >= ert)
            return 1;
    }
    return 0;
}

#if LANES > 1 && !PREINT
// How far apart (in bricks) the bricks of one step may be: the gathers take 32-bit byte offsets
// from the step's first brick.
#define STEP_BRICK_REACH ((int)(0x7fffffff / (BRICK_VERTS * 4)) - 1)

// walk_subcubes with LANES-sample steps that run on into the next subcubes: a subcube's last, partial
// step takes the first samples of the next ones while they have bricks too, instead of leaving
// lanes idle (a ray crosses a subcube in about 10 samples). Each sample keeps its own subcube's
// brick, box and leaf mask, so the samples, the image and the counters equal walk_subcubes'.
inline int walk_subcubes_lanes(Ray* r, int ia, int ib, float delta, float inv_delta, float ert,
                               __constant FrameParams* fp, VOLUME_PARAMS, __global const ulong* subcube_mask,
                               __global const float* table)
{
    LaneAcc acc;
    lane_acc_load(r, &acc);
    int opaque = 0;
    int i = ia;
    // A subcube that the last step ran into and did not finish, and its last sample.
    int known = 0, ksx = 0, ksy = 0, ksz = 0, kie = 0;
    while (i <= ib && !opaque) {
        int sx = ksx, sy = ksy, sz = ksz, ie = kie;
        if (!known)
            ie = subcube_of_sample(r, i, ib, delta, inv_delta, fp, &sx, &sy, &sz);
        known = 0;
        const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
        const ulong mask = subcube_mask[sub];
        const int brick = mask != 0UL ? brick_of[sub] : -1;
        if (brick < 0) {
            // Leapt (mask 0), or a constant subcube, which march_subcube composites through the Ray.
            if (mask == 0UL) {
                acc.trav++;
            } else {
                lane_acc_flush(r, &acc);
                opaque = march_subcube(r, sx, sy, sz, i, ie, delta, ert, fp, VOLUME_ARGS, subcube_mask, table);
                lane_acc_load(r, &acc);
            }
            i = ie + 1;
            continue;
        }
        __global const DENSITY_T* D0 = brick_density + (size_t)brick * BRICK_VERTS;
        __global const GRAD_T* G0 = brick_gradient + (size_t)brick * BRICK_VERTS;
        LaneBoxes boxes = lane_box(subcube_box(sx, sy, sz, fp));
        laneU lo = (laneU)(uint)mask, hi = (laneU)(uint)(mask >> 32);
        int gather_safe = GATHER_SAFE(brick, fp);
        for (; ie - i >= LANES - 1 && !opaque; i += LANES)
            opaque = composite_step(r, &acc, lane_cells(r, boxes, i, delta), lo, hi, ALL_LANES, D0, G0, gather_safe, ert,
                                    fp, table);
        if (opaque || i > ie)
            continue;
        // The last step here: its n samples, then those of the next subcubes while they have bricks.
        laneI offset = 0, last = (laneI)ie;
        int n = ie - i + 1, next = ie + 1;
        while (n < LANES && next <= ib) {
            int tx, ty, tz;
            const int te = subcube_of_sample(r, next, ib, delta, inv_delta, fp, &tx, &ty, &tz);
            const int sub2 = (tz * fp->grid[1] + ty) * fp->grid[0] + tx;
            const ulong mask2 = subcube_mask[sub2];
            const int brick2 = mask2 != 0UL ? brick_of[sub2] : -1;
            // The walk goes on in this subcube unless the step takes all of it.
            known = 1;
            ksx = tx;
            ksy = ty;
            ksz = tz;
            kie = te;
            // (Plain comparisons: abs() is an out-of-line call on PoCL, once per subcube crossed here.)
            if (brick2 < 0 || brick2 - brick > STEP_BRICK_REACH || brick - brick2 > STEP_BRICK_REACH)
                break;
            const laneI in_next = LANE_IDS >= n;
            lane_boxes_from(&boxes, subcube_box(tx, ty, tz, fp), n);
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
        opaque = composite_step(r, &acc, c, lo, hi, LANE_BITS(c.i <= last), D0, G0, gather_safe, ert, fp, table);
        i = i + LANES < next ? i + LANES : next;
    }
    lane_acc_flush(r, &acc);
    return opaque;
}
#endif

// Samples ia..ib through the subcube grid: transparent subcubes (mask 0) cost one traversal step
// each and are leapt over; the others are marched. Returns 1 once the ray is opaque.
inline int walk_subcubes(Ray* r, int ia, int ib, float delta, float inv_delta, float ert,
                         __constant FrameParams* fp,
                         VOLUME_PARAMS, __global const ulong* subcube_mask,
                         __global const float* table)
{
#if LANES > 1 && !PREINT
    return walk_subcubes_lanes(r, ia, ib, delta, inv_delta, ert, fp, VOLUME_ARGS, subcube_mask, table);
#endif
    int i = ia;
    while (i <= ib) {
        int sx, sy, sz;
        int ie = subcube_of_sample(r, i, ib, delta, inv_delta, fp, &sx, &sy, &sz);
        const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
        if (subcube_mask[sub] == 0UL) {
#if PREINT
            if (pi_leave(r, i, ib, delta, ert, fp, VOLUME_ARGS, table))
                return 1;
#endif
            r->trav++;
        } else if (march_subcube(r, sx, sy, sz, i, ie, delta, ert, fp, VOLUME_ARGS, subcube_mask, table)) {
            return 1;
        }
        i = ie + 1;
    }
    return 0;
}

// Maximum (BLEND 1) or minimum (BLEND 2) intensity projection over samples ia..ib inside subcube
// (sx, sy, sz): keeps the first extreme density along the ray and its gradient.
inline void project_subcube(Ray* r, int sx, int sy, int sz, int ia, int ib, float delta,
                            __constant FrameParams* fp,
                            VOLUME_PARAMS)
{
    const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
    const int brick = brick_of[sub];
    if (brick < 0) {
        float d = subcube_range[2 * sub];
        if (BLEND == 1 ? d > r->best_d : d < r->best_d) {
            r->best_d = d;
            r->best_g = 0.0f;
        }
        r->comp += ib - ia + 1;
        return;
    }
    const SubcubeBox box = subcube_box(sx, sy, sz, fp);
    __global const DENSITY_T* D0 = brick_density + (size_t)brick * BRICK_VERTS;
    __global const GRAD_T* G0 = brick_gradient + (size_t)brick * BRICK_VERTS;
#if LANES > 1
    project_brick_lanes(r, box, D0, G0, GATHER_SAFE(brick, fp), ia, ib, delta, fp);
    return;
#endif
    const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
    for (int i = ia; i <= ib; ++i) {
        int cx, cy, cz;
        float fx, fy, fz;
        cell_of_sample(r, box, i, delta, &cx, &cy, &cz, &fx, &fy, &fz);
        __global const DENSITY_T* D = D0 + (cz * BRICK_SIDE + cy) * BRICK_SIDE + cx;
        float d = lerp3((float)D[0], (float)D[1], (float)D[Y], (float)D[Y + 1],
                        (float)D[Z], (float)D[Z + 1], (float)D[Z + Y], (float)D[Z + Y + 1], fx, fy, fz);
        r->comp++;
        if (BLEND == 1 ? d > r->best_d : d < r->best_d) {
            __global const GRAD_T* G = G0 + (cz * BRICK_SIDE + cy) * BRICK_SIDE + cx;
            r->best_d = d;
            r->best_g = gradient_in_cell(G, fx, fy, fz, fp);
        }
    }
}

// Intensity projection over samples ia..ib through the subcube grid, leaping every subcube whose
// density range cannot beat the extreme found so far.
inline void project_walk(Ray* r, int ia, int ib, float delta, float inv_delta, __constant FrameParams* fp,
                         VOLUME_PARAMS)
{
    int i = ia;
    while (i <= ib) {
        int sx, sy, sz;
        int ie = subcube_of_sample(r, i, ib, delta, inv_delta, fp, &sx, &sy, &sz);
        const int sub = (sz * fp->grid[1] + sy) * fp->grid[0] + sx;
        float lo = subcube_range[2 * sub], hi = subcube_range[2 * sub + 1];
        if (BLEND == 1 ? hi <= r->best_d : lo >= r->best_d)
            r->trav++;
        else
            project_subcube(r, sx, sy, sz, i, ie, delta, fp, VOLUME_ARGS);
        i = ie + 1;
    }
}
