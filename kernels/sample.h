#pragma once
// Provides: sampling a lane of samples, the one definition every mode uses: each lane's cell and
// position in a subcube box (lane_cells; the box may be the whole volume), the leaf-mask test
// (leaf_hits), a cell's corner pairs from a brick (gathers on x86), trilinear density and gradient
// magnitude, and the TF index (tf_index, tf_entry). Plain operators instead of fmin/clamp/floor: on
// PoCL's CPU device those builtins are not inlined.
#include "layout.h"
#include "simd.h"
#include "ray.h"

// The volume as the kernels see it: bricks of vertex densities (DENSITY_T) and gradient magnitudes
// (GRAD_T steps of fp->gradient_unit) for the subcubes that vary, brick ids per subcube (< 0: constant
// subcube), and per-subcube value ranges: the finest BONO level as the index holds it, SUBCUBE_RANGE_STRIDE
// floats per subcube of which the first two are the density min and max (a constant subcube's value
// is its min), bound in place so that no copy of it is made.
#define VOLUME_PARAMS __global const DENSITY_T* brick_density, __global const GRAD_T* brick_gradient, \
                      __global const int* brick_of, __global const float* subcube_range
#define VOLUME_ARGS brick_density, brick_gradient, brick_of, subcube_range
#define SUBCUBE_MIN(sub) subcube_range[SUBCUBE_RANGE_STRIDE * (sub)]
#define SUBCUBE_MAX(sub) subcube_range[SUBCUBE_RANGE_STRIDE * (sub) + 1]
// What a walk and its integrator read: the frame, the volume, the TF's leaf masks per subcube and its table.
#define SCENE_PARAMS __constant FrameParams* fp, VOLUME_PARAMS, __global const ulong* subcube_mask, \
                     __global const float* table
#define SCENE_ARGS fp, VOLUME_ARGS, subcube_mask, table

#define BRICK_SIDE (SUBCUBE + 1)
#define BRICK_VERTS (BRICK_SIDE * BRICK_SIDE * BRICK_SIDE)
#define HALF_SUBCUBE (SUBCUBE / 2)

// The lower corner of subcube (sx, sy, sz), voxel coordinates. A subcube cut by the volume's far
// faces has fewer cells, but its brick is padded to the full side by edge replication (preprocess;
// tests/test_index.py pins it), so a sample there reads the edge values exactly: no box needs its
// cell counts.
typedef struct {
    float lx, ly, lz;
} SubcubeBox;

inline SubcubeBox subcube_box(int sx, int sy, int sz)
{
    SubcubeBox b;
    b.lx = (float)(sx * SUBCUBE);
    b.ly = (float)(sy * SUBCUBE);
    b.lz = (float)(sz * SUBCUBE);
    return b;
}

// The subcube (x, y, z) holding sample i: its position clamped into the volume, then into the grid.
LANE_HELPER void sample_subcube(Ray* r, int i, float delta, __constant FrameParams* fp, int* x, int* y, int* z)
{
    const float mx = (float)(fp->size[0] - 1), my = (float)(fp->size[1] - 1), mz = (float)(fp->size[2] - 1);
    float t = ((float)i + JIT(r)) * delta;
    float px = r->ox + t * r->dx, py = r->oy + t * r->dy, pz = r->oz + t * r->dz;
    px = px < 0.0f ? 0.0f : (px > mx ? mx : px);
    py = py < 0.0f ? 0.0f : (py > my ? my : py);
    pz = pz < 0.0f ? 0.0f : (pz > mz ? mz : pz);
    const int cx = (int)px >> LOG2_SUBCUBE, cy = (int)py >> LOG2_SUBCUBE, cz = (int)pz >> LOG2_SUBCUBE;
    *x = cx > fp->grid[0] - 1 ? fp->grid[0] - 1 : cx;
    *y = cy > fp->grid[1] - 1 ? fp->grid[1] - 1 : cy;
    *z = cz > fp->grid[2] - 1 ? fp->grid[2] - 1 : cz;
}

// The box of each lane (a step may run from one subcube into the next ones).
typedef struct {
    laneF lx, ly, lz;
} LaneBoxes;

LANE_HELPER LaneBoxes lane_box(SubcubeBox a)
{
    LaneBoxes l;
    l.lx = (laneF)a.lx;
    l.ly = (laneF)a.ly;
    l.lz = (laneF)a.lz;
    return l;
}

// Lanes from `first` on in box b.
LANE_HELPER void lane_boxes_from(LaneBoxes* l, SubcubeBox b, int first)
{
    const laneI in_b = LANE_IDS >= first;
    l->lx = in_b ? (laneF)b.lx : l->lx;
    l->ly = in_b ? (laneF)b.ly : l->ly;
    l->lz = in_b ? (laneF)b.lz : l->lz;
}

// Samples i .. i + LANES - 1: each lane's cell in its box (x, y, z), the cell's first vertex in a
// brick of that box (o), and the position in the cell (fx, fy, fz).
typedef struct {
    laneI i, x, y, z, o;
    laneF fx, fy, fz;
} LaneCells;

// The samples lie in their boxes up to rounding: clamping to the subcube keeps every read inside
// the brick.
LANE_HELPER LaneCells lane_cells(Ray* r, LaneBoxes box, int i, float delta)
{
    const float side = (float)SUBCUBE;
    LaneCells c;
    c.i = i + LANE_IDS;
    laneF t = (TO_LANEF(c.i) + JIT(r)) * delta;
    laneF qx = r->ox + t * r->dx - box.lx, qy = r->oy + t * r->dy - box.ly, qz = r->oz + t * r->dz - box.lz;
    qx = qx < 0.0f ? 0.0f : (qx > side ? side : qx);
    qy = qy < 0.0f ? 0.0f : (qy > side ? side : qy);
    qz = qz < 0.0f ? 0.0f : (qz > side ? side : qz);
    c.x = TO_LANEI(qx);
    c.y = TO_LANEI(qy);
    c.z = TO_LANEI(qz);
    c.x = c.x > SUBCUBE - 1 ? SUBCUBE - 1 : c.x;
    c.y = c.y > SUBCUBE - 1 ? SUBCUBE - 1 : c.y;
    c.z = c.z > SUBCUBE - 1 ? SUBCUBE - 1 : c.z;
    c.fx = qx - TO_LANEF(c.x);
    c.fy = qy - TO_LANEF(c.y);
    c.fz = qz - TO_LANEF(c.z);
    c.o = (c.z * BRICK_SIDE + c.y) * BRICK_SIDE + c.x;
    return c;
}

// The lanes whose cell lies in a visible 2x2x2-cell leaf, as bits. mask_lo/hi: the low and high
// words of each lane's subcube leaf mask.
LANE_HELPER uint leaf_hits(LaneCells c, laneU mask_lo, laneU mask_hi)
{
    const laneI leaf = ((c.z >> 1) * HALF_SUBCUBE + (c.y >> 1)) * HALF_SUBCUBE + (c.x >> 1);
    const laneI hit = LANE_BIT64(mask_lo, mask_hi, leaf);
    return LANE_BITS(hit);
}

// A cell corner pair (x, x+1) for each lane.
typedef struct {
    laneF lo, hi;
} CornerPairs;

// A dword read at a one-byte density reaches two bytes past the pair, off the end of the buffers in
// the last brick; density_pairs reads elements there.
#define GATHER_SAFE(brick, fp) (sizeof(DENSITY_T) > 1 || (brick) != (fp)->last_brick)

// The two unsigned 16-bit halves of each lane's dword, low first: a pair of 16-bit values.
LANE_HELPER CornerPairs unsigned_halves(laneI g)
{
    CornerPairs p;
    p.lo = TO_LANEF(g & 0xffff);
    p.hi = TO_LANEF((g >> 16) & 0xffff);
    return p;
}

// Densities at vertex offsets o + row and o + row + 1 of a brick: one dword gather per pair where
// there are gathers and gather_safe, element reads otherwise.
LANE_HELPER CornerPairs density_pairs(__global const DENSITY_T* D, laneI o, int row, int gather_safe)
{
    CornerPairs p;
    if (LANE_GATHERS && gather_safe) {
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
                p = unsigned_halves(g);
            }
        } else {
            laneI g = GATHER_DWORDS(D, o + row);
            p.lo = TO_LANEF(g & 0xff);
            p.hi = TO_LANEF((g >> 8) & 0xff);
        }
        return p;
    }
    p.lo = LANE_READS(D, o, row);
    p.hi = LANE_READS(D, o, row + 1);
    return p;
}

// Gradient steps at vertex offsets o + row and o + row + 1 (ushort: a dword covers the pair exactly).
LANE_HELPER CornerPairs gradient_pairs(__global const GRAD_T* G, laneI o, int row)
{
    CornerPairs p;
    if (LANE_GATHERS)
        return unsigned_halves(GATHER_DWORDS(G, (o + row) * 2));
    p.lo = LANE_READS(G, o, row);
    p.hi = LANE_READS(G, o, row + 1);
    return p;
}

// The trilinear formula, written once for every width (T: laneF, or float for one sample): the
// corners v<z><y><x> of a cell, the position (fx, fy, fz) in it.
#define TRILINEAR(T, out, v000, v001, v010, v011, v100, v101, v110, v111, fx, fy, fz) do { \
        T a_ = (v000) + (fx) * ((v001) - (v000)); \
        T b_ = (v010) + (fx) * ((v011) - (v010)); \
        T c_ = (v100) + (fx) * ((v101) - (v100)); \
        T d_ = (v110) + (fx) * ((v111) - (v110)); \
        T e_ = a_ + (fy) * (b_ - a_); \
        T f_ = c_ + (fy) * (d_ - c_); \
        (out) = e_ + (fz) * (f_ - e_); \
    } while (0)

// Each lane's trilinear interpolation from the four corner pairs of its cell: rows y, y+1 at z (r00,
// r10) and at z+1 (r01, r11).
LANE_HELPER laneF trilinear(CornerPairs r00, CornerPairs r10, CornerPairs r01, CornerPairs r11,
                            laneF fx, laneF fy, laneF fz)
{
    laneF v;
    TRILINEAR(laneF, v, r00.lo, r00.hi, r10.lo, r10.hi, r01.lo, r01.hi, r11.lo, r11.hi, fx, fy, fz);
    return v;
}

// Row offsets of a cell's corner pairs in a brick: (y, z), (y+1, z), (y, z+1), (y+1, z+1).
#define ROW_Y BRICK_SIDE
#define ROW_Z (BRICK_SIDE * BRICK_SIDE)

// Trilinear density of each lane's sample.
LANE_HELPER laneF lane_density(__global const DENSITY_T* D0, LaneCells c, int gather_safe)
{
    return trilinear(density_pairs(D0, c.o, 0, gather_safe), density_pairs(D0, c.o, ROW_Y, gather_safe),
                     density_pairs(D0, c.o, ROW_Z, gather_safe), density_pairs(D0, c.o, ROW_Z + ROW_Y, gather_safe),
                     c.fx, c.fy, c.fz);
}

// Gradient magnitude of each lane's sample, world units.
LANE_HELPER laneF lane_gradient(__global const GRAD_T* G0, LaneCells c, __constant FrameParams* fp)
{
    return trilinear(gradient_pairs(G0, c.o, 0), gradient_pairs(G0, c.o, ROW_Y), gradient_pairs(G0, c.o, ROW_Z),
                     gradient_pairs(G0, c.o, ROW_Z + ROW_Y), c.fx, c.fy, c.fz) * fp->gradient_unit;
}

// One sample (one lane's, or a sample anywhere): density and gradient magnitude (world units) at
// (fx, fy, fz) in the cell whose first vertex is D[0] / G[0], from element reads.
inline float density_in_cell(__global const DENSITY_T* D, float fx, float fy, float fz)
{
    float v;
    TRILINEAR(float, v, (float)D[0], (float)D[1], (float)D[ROW_Y], (float)D[ROW_Y + 1], (float)D[ROW_Z],
              (float)D[ROW_Z + 1], (float)D[ROW_Z + ROW_Y], (float)D[ROW_Z + ROW_Y + 1], fx, fy, fz);
    return v;
}

inline float gradient_in_cell(__global const GRAD_T* G, float fx, float fy, float fz, __constant FrameParams* fp)
{
    float v;
    TRILINEAR(float, v, (float)G[0], (float)G[1], (float)G[ROW_Y], (float)G[ROW_Y + 1], (float)G[ROW_Z],
              (float)G[ROW_Z + 1], (float)G[ROW_Z + ROW_Y], (float)G[ROW_Z + ROW_Y + 1], fx, fy, fz);
    return v * fp->gradient_unit;
}

// Each lane's TF table entry (offset in floats) for density d and gradient magnitude g: nearest bin,
// values outside the ranges clamped to the end bins.
LANE_HELPER laneI tf_index(laneF d, laneF g, __constant FrameParams* fp)
{
    const float nd1 = (float)(fp->nd - 1), ng1 = (float)(fp->ng - 1);
    laneF xd = (d - fp->density_lo) * fp->density_scale;
    laneF xg = (g - fp->gradient_lo) * fp->gradient_scale;
    xd = xd < 0.0f ? 0.0f : (xd > nd1 ? nd1 : xd);
    xg = xg < 0.0f ? 0.0f : (xg > ng1 ? ng1 : xg);
    return (TO_LANEI(xd) * fp->ng + TO_LANEI(xg)) * 4;
}

// The TF entry (RGBA) of one value.
inline __global const float* tf_entry(float d, float g, __constant FrameParams* fp, __global const float* table)
{
    return table + LANE0(tf_index((laneF)d, (laneF)g, fp));
}
