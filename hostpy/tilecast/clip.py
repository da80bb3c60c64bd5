"""Crop box and clipping planes: the region of world space whose samples a frame keeps.

The kept region is the crop box (world coordinates, faces included) intersected with up to six
half-spaces; plane (point q, normal n) keeps the points p with (p - q)·n >= 0, the side the normal
points to. A clipped image equals the unclipped one with the samples outside made transparent:
samples stay on the global grid t_i = i·Δ, and since the region is convex each ray's kept samples
are one run, found in the kernel's ray setup by cutting the ray's interval [t0, t1] (render.cl).
Phase I leaves out the blocks wholly outside (Region.touches)."""
from __future__ import annotations

import numbers

import numpy as np

from .errors import RenderOptionError

MAX_PLANES = 6
# Phase I keeps a block whose corners reach this close to the region (relative to the volume's
# extent): far more than the kernel's float32 rounding at a cut, far less than a cell.
CULL_TOL_REL = 1e-4


def _floats(name, value, n):
    """value as n finite floats (a flat or nested sequence), or a RenderOptionError naming it."""
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise RenderOptionError(f"{name} must be {n} numbers, got {value!r}") from None
    if isinstance(value, (str, bytes)) or a.size != n:
        raise RenderOptionError(f"{name} must be {n} numbers, got {value!r}")
    if not np.isfinite(a).all():
        raise RenderOptionError(f"{name} must be finite numbers (no NaN or infinity), got {value!r}")
    return a


class Region:
    """A checked crop box (lo, hi: world x, y, z, or None) and planes ((point, unit normal), world)."""

    def __init__(self, crop=None, clip=()):
        self.lo = self.hi = None
        if crop is not None:
            box = _floats("crop", crop, 6).reshape(3, 2)
            for axis, (a, b) in zip("xyz", box):
                if not a < b:
                    raise RenderOptionError(
                        f"crop: the {axis} range must have {axis}0 < {axis}1, got {a:g}, {b:g} "
                        f"({'degenerate' if a == b else 'inverted'} box; crop is x0,x1,y0,y1,z0,z1)")
            self.lo, self.hi = box[:, 0].copy(), box[:, 1].copy()
        if clip is None:
            clip = ()
        if isinstance(clip, (str, bytes, numbers.Number)) or not hasattr(clip, "__len__"):
            raise RenderOptionError(f"clip must be a sequence of (point, normal) planes, got {clip!r}")
        clip = list(clip)
        if len(clip) > MAX_PLANES:
            raise RenderOptionError(f"clip: at most {MAX_PLANES} planes, got {len(clip)}")
        self.planes = []
        for j, plane in enumerate(clip):
            pn = _floats(f"clip plane {j}", plane, 6)
            point, normal = pn[:3], pn[3:]
            # Scaled by its largest component first: the length of (1e300, 1e300, 1e300) overflowed
            # to inf and that of a subnormal normal underflowed to 0.
            largest = float(np.abs(normal).max())
            if not largest > 0:
                raise RenderOptionError(f"clip plane {j}: the normal must not be zero, got {tuple(normal)}")
            normal = normal / largest
            self.planes.append((point, normal / float(np.linalg.norm(normal))))

    @property
    def empty(self):
        """True when nothing is cut (no crop, no planes): the frame renders as without a region."""
        return self.lo is None and not self.planes

    def describe(self):
        return {"crop": None if self.lo is None else [[float(a), float(b)] for a, b in zip(self.lo, self.hi)],
                "clip": [[*map(float, p), *map(float, n)] for p, n in self.planes]}

    def voxel_box(self, spacing_xyz, size_xyz):
        """The volume box [0, size-1] (voxel coordinates) intersected with the crop box, float32."""
        top = np.asarray(size_xyz, np.float64) - 1
        if self.lo is None:
            return np.zeros(3, np.float32), top.astype(np.float32)
        lo = np.maximum(self.lo / spacing_xyz, 0.0)
        hi = np.minimum(self.hi / spacing_xyz, top)
        return lo.astype(np.float32), hi.astype(np.float32)

    def kernel_cuts(self, spacing_xyz, size_xyz):
        """What FrameParams passes the kernel: the sampled box (voxel_box) and the plane rows
        (voxel_planes). A crop box that misses the volume becomes the volume box and one plane that
        keeps nothing (0, 0, 0, -1): the slab test would read an inverted box as its mirror image."""
        lo, hi = self.voxel_box(spacing_xyz, size_xyz)
        if (lo > hi).any():
            return (*Region().voxel_box(spacing_xyz, size_xyz), np.array([[0, 0, 0, -1]], np.float32))
        return lo, hi, self.voxel_planes(spacing_xyz)

    def voxel_planes(self, spacing_xyz):
        """(n_planes, 4) float32 rows (a, b, c, d): a voxel point v is kept where a·vx + b·vy + c·vz + d >= 0.
        With world p = s∘v: (p - q)·n = v·(s∘n) - q·n."""
        rows = np.zeros((len(self.planes), 4), np.float64)
        for j, (q, n) in enumerate(self.planes):
            rows[j, :3] = spacing_xyz * n
            rows[j, 3] = -float(q @ n)
        return rows.astype(np.float32)

    def touches(self, lo_world, hi_world, extent):
        """Per box (rows of lo_world, hi_world: world x, y, z): False where it lies wholly outside the
        region (by more than CULL_TOL_REL of the volume's extent), so no sample in it is kept."""
        tol = CULL_TOL_REL * max(float(np.max(extent)), 1e-300)
        keep = np.ones(lo_world.shape[0], bool)
        if self.lo is not None:
            keep &= ((hi_world >= self.lo - tol) & (lo_world <= self.hi + tol)).all(axis=1)
        for q, n in self.planes:
            # The corner farthest along n: the box's largest (p - q)·n.
            far = np.where(n > 0, hi_world, lo_world)
            keep &= (far - q) @ n >= -tol
        return keep
