"""Structs shared by host and kernels: each numpy dtype here has its C twin in kernels/layout.h,
and tests/test_layouts.py checks field offsets and sizes on the device."""
import numpy as np

# One entry of a tile's block list: a box of cells [lo, hi] in voxel coordinates (x, y, z).
BLOCK_DTYPE = np.dtype([
    ("lo", np.int32, 3),
    ("hi", np.int32, 3),
    ("kind", np.int32),      # BLOCK_SUBCUBE or BLOCK_DIFFUSE_NODE
    ("weight", np.int32),     # expected ray work through it (classification.block_weight)
], align=True)

BLOCK_SUBCUBE, BLOCK_DIFFUSE_NODE = 0, 1

# Everything a frame's rays need that is the same for all of them.
FRAME_DTYPE = np.dtype([
    ("eye", np.float32, 3),          # in voxel coordinates
    ("inv_spacing", np.float32, 3),  # 1/sx, 1/sy, 1/sz: world direction -> voxel direction
    ("forward", np.float32, 3),
    ("right", np.float32, 3),
    ("up", np.float32, 3),
    ("tan_x", np.float32),
    ("tan_y", np.float32),
    ("delta", np.float32),           # sample spacing along the ray, world units
    ("ert", np.float32),
    ("density_lo", np.float32),
    ("density_scale", np.float32),   # bins per density unit
    ("gradient_lo", np.float32),
    ("gradient_scale", np.float32),
    ("gradient_unit", np.float32),   # world gradient magnitude per brick gradient step
    ("width", np.int32),
    ("height", np.int32),
    ("tiles_x", np.int32),           # 2x2 list tiles per row
    ("fine_x", np.int32),            # fine (task) tiles per row
    ("n_fine", np.int32),
    ("n_tasks", np.int32),
    ("k", np.int32),
    ("nd", np.int32),
    ("ng", np.int32),
    ("size", np.int32, 3),           # vertices per axis x, y, z
    ("grid", np.int32, 3),           # subcubes per axis x, y, z
    ("spacing", np.float32, 3),      # sx, sy, sz: voxel gradients -> world gradients for shading
    ("ambient", np.float32),         # Blinn-Phong headlight weights (used when built with SHADING)
    ("diffuse", np.float32),
    ("specular", np.float32),
    ("shininess", np.float32),
    ("jitter_seed", np.int32),       # per-pixel ray start offsets (used when built with JITTER)
    ("last_brick", np.int32),        # n_bricks - 1: the one brick LANES 8 must not read past
], align=True)

# Per-work-item counters written at the end of Phase II (summed per work-group on the host), then
# the per-group ones that work-item 0 writes: tasks taken, and the device's cycle counter when the
# group started and when it found the task list empty (0 where the device has none).
COUNTER_FIELDS = ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond")
GROUP_COUNTER_FIELDS = ("tasks", "clock_start", "clock_end")
N_COUNTERS = len(COUNTER_FIELDS) + len(GROUP_COUNTER_FIELDS)
