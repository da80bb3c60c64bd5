#pragma once
// Provides: locating a point in the bricked subcube grid, the per-sample leaf-mask test, trilinear
// density/gradient from a brick, and front-to-back compositing through the classified TF table.
// Plain operators instead of fmin/clamp/floor: on PoCL's CPU device those builtins are not inlined.
#include "layout.h"

#define BRICK_SIDE (SUBCUBE + 1)
#define BRICK_VERTS (BRICK_SIDE * BRICK_SIDE * BRICK_SIDE)
#define HALF_SUBCUBE (SUBCUBE / 2)

typedef struct {
    int sub;                 // linear subcube id
    int vertex;              // offset of the cell's lower corner inside its brick
    int leaf;                // 2x2x2-cell leaf inside the subcube: bit of the subcube mask
    float fx, fy, fz;        // position inside the cell
    int sx, sy, sz;          // subcube coordinates
} Location;

inline int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }

inline Location locate(float px, float py, float pz, __constant FrameParams* fp)
{
    Location L;
    float mx = (float)(fp->size[0] - 1), my = (float)(fp->size[1] - 1), mz = (float)(fp->size[2] - 1);
    px = px < 0.0f ? 0.0f : (px > mx ? mx : px);
    py = py < 0.0f ? 0.0f : (py > my ? my : py);
    pz = pz < 0.0f ? 0.0f : (pz > mz ? mz : pz);
    int cx = (int)px, cy = (int)py, cz = (int)pz;
    cx = cx > fp->size[0] - 2 ? fp->size[0] - 2 : cx;
    cy = cy > fp->size[1] - 2 ? fp->size[1] - 2 : cy;
    cz = cz > fp->size[2] - 2 ? fp->size[2] - 2 : cz;
    L.fx = px - (float)cx;
    L.fy = py - (float)cy;
    L.fz = pz - (float)cz;
    L.sx = cx >> LOG2_SUBCUBE;
    L.sy = cy >> LOG2_SUBCUBE;
    L.sz = cz >> LOG2_SUBCUBE;
    int lx = cx & (SUBCUBE - 1), ly = cy & (SUBCUBE - 1), lz = cz & (SUBCUBE - 1);
    L.sub = (L.sz * fp->grid[1] + L.sy) * fp->grid[0] + L.sx;
    L.vertex = (lz * BRICK_SIDE + ly) * BRICK_SIDE + lx;
    L.leaf = ((lz >> 1) * HALF_SUBCUBE + (ly >> 1)) * HALF_SUBCUBE + (lx >> 1);
    return L;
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

// Interpolates at L (known to be in a visible leaf) and composites; the TF table is premultiplied
// and opacity-corrected on the host.
inline void composite(Location L, __constant FrameParams* fp,
                      __global const DENSITY_T* brick_density, __global const float* brick_gradient,
                      __global const int* brick_of, __global const float* table,
                      float* cr, float* cg, float* cb, float* ca)
{
    int brick = brick_of[L.sub];
    float d, g;
    if (brick < 0) {
        d = fp->background;
        g = 0.0f;
    } else {
        int o = brick * BRICK_VERTS + L.vertex;
        __global const DENSITY_T* D = brick_density + o;
        __global const float* G = brick_gradient + o;
        const int Y = BRICK_SIDE, Z = BRICK_SIDE * BRICK_SIDE;
        d = lerp3((float)D[0], (float)D[1], (float)D[Y], (float)D[Y + 1],
                  (float)D[Z], (float)D[Z + 1], (float)D[Z + Y], (float)D[Z + Y + 1], L.fx, L.fy, L.fz);
        g = lerp3(G[0], G[1], G[Y], G[Y + 1], G[Z], G[Z + 1], G[Z + Y], G[Z + Y + 1], L.fx, L.fy, L.fz);
    }
    float xd = (d - fp->density_lo) * fp->density_scale;
    float xg = (g - fp->gradient_lo) * fp->gradient_scale;
    float nd1 = (float)(fp->nd - 1), ng1 = (float)(fp->ng - 1);
    xd = xd < 0.0f ? 0.0f : (xd > nd1 ? nd1 : xd);
    xg = xg < 0.0f ? 0.0f : (xg > ng1 ? ng1 : xg);
    __global const float* e = table + (((int)xd) * fp->ng + (int)xg) * 4;
    float w = 1.0f - *ca;
    *cr += w * e[0];
    *cg += w * e[1];
    *cb += w * e[2];
    *ca += w * e[3];
}
