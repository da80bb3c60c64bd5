#pragma once
// Provides: the structs shared with the host, twins of hostpy/tilecast/layouts.py
// (tests/test_layouts.py compares offsets and sizes on the device).

#define BLOCK_SUBCUBE 0
#define BLOCK_DIFFUSE_NODE 1

typedef struct {
    int lo[3];          // cell box [lo, hi] in voxel coordinates, x y z
    int hi[3];
    int kind;
    int weight;
} Block;

typedef struct {
    float eye[3];           // voxel coordinates
    float inv_spacing[3];
    float forward[3];
    float right[3];
    float up[3];
    float tan_x;
    float tan_y;
    float delta;
    float ert;
    float density_lo;
    float density_scale;
    float gradient_lo;
    float gradient_scale;
    float gradient_unit;    // world gradient magnitude per brick gradient step
    int width;
    int height;
    int tiles_x;
    int fine_x;
    int n_fine;
    int n_tasks;
    int k;
    int nd;
    int ng;
    int size[3];
    int grid[3];
    float spacing[3];
    float ambient;
    float diffuse;
    float specular;
    float shininess;
    int jitter_seed;
    int last_brick;         // the brick whose data ends the brick buffers (LANES 8 reads past a pair)
} FrameParams;

// Per work-item: compositions_k, traversal_k, compositions_beyond, traversal_beyond; then, for
// work-item 0 of a group (0 for the others): tasks taken, and the cycle counter when the group
// started and when it found no task left (0 on devices without one).
#define N_COUNTERS 7
