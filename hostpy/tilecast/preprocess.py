"""Preprocessing (Wang & JaJa section 3.1): bricked subcubes, per-vertex gradient magnitude,
a min/max (density, gradient) octree inside each subcube, a BONO tree over the subcube grid,
and the 2-D histogram. Background subcubes get no brick and no octree.

Subcube s along an axis covers cells [s*B, min((s+1)*B, n-1)); its brick holds the (B+1)^3 vertices
of those cells (the shared faces are duplicated), so a sample never needs a neighbouring brick and
the value at a point does not depend on which block the ray is walking.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import zipfile
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import RenderOptionError

INDEX_FORMAT = 4          # bump when the layout of a cached index changes
HIST_BINS = (256, 256)    # (density, gradient) bins of the 2-D histogram
MINMAX = 4                # dmin, dmax, gmin, gmax per node


def gradient_magnitude(data, spacing):
    """Per-vertex |grad| by central differences (one-sided at the border), data units per world unit."""
    gz, gy, gx = np.gradient(data.astype(np.float32, copy=False), *[np.float32(s) for s in spacing])
    out = gx * gx
    out += gy * gy
    out += gz * gz
    np.sqrt(out, out=out)
    return out


def _window3_stride2(a, axis, op):
    """op over windows of 3 samples at stride 2 along axis (length 2L+1 -> L): the vertex span of 2 cells."""
    n = (a.shape[axis] - 1) // 2
    sl = lambda start: tuple(slice(start, start + 2 * n, 2) if ax == axis else slice(None) for ax in range(a.ndim))
    return op(op(a[sl(0)], a[sl(1)]), a[sl(2)])


def _pair_reduce(a, op, fill):
    """Combine aligned 2x2x2 groups of a level into the next coarser level (odd sizes padded with fill)."""
    pad = [(0, s % 2) for s in a.shape]
    if any(p[1] for p in pad):
        a = np.pad(a, pad, constant_values=fill)
    z, y, x = a.shape
    return op.reduce(op.reduce(op.reduce(a.reshape(z // 2, 2, y // 2, 2, x // 2, 2), axis=5), axis=3), axis=1)


def _float16_outward(lo, hi):
    """(..., 2) float16 bounds with lo rounded down and hi rounded up (never tighter than the input)."""
    with np.errstate(over="ignore", invalid="ignore"):   # beyond 65504 becomes inf: still outward
        lo16, hi16 = lo.astype(np.float16), hi.astype(np.float16)
        lo16 = np.where(lo16.astype(np.float32) > lo, np.nextafter(lo16, np.float16(-np.inf)), lo16)
        hi16 = np.where(hi16.astype(np.float32) < hi, np.nextafter(hi16, np.float16(np.inf)), hi16)
    return np.stack([lo16, hi16], axis=-1).astype(np.float16)


def _minmax_levels(leaf_mm, levels):
    """Starting at leaf min/max (.., 4) go up `levels` pair-reductions; returns list finest first."""
    out = [leaf_mm]
    cur = leaf_mm
    for _ in range(levels):
        parts = [
            _pair_reduce(cur[..., 0], np.minimum, np.inf),
            _pair_reduce(cur[..., 1], np.maximum, -np.inf),
            _pair_reduce(cur[..., 2], np.minimum, np.inf),
            _pair_reduce(cur[..., 3], np.maximum, -np.inf),
        ]
        cur = np.stack(parts, axis=-1)
        out.append(cur)
    return out


class VolumeIndex:
    """Everything preprocessing produces for one (volume, subcube size, background).

    bono_levels[l]: (Gz_l, Gy_l, Gx_l, 4) float32 min/max per node at depth l (0 = root, depth = subcube level);
    nodes are the power-of-two aligned cells of a virtual full octree clipped to the subcube grid,
    so the tree only branches where the grid needs it (BONO) and needs no child pointers.
    brick_of: (Gz, Gy, Gx) int32 brick id per subcube, -1 for background subcubes.
    brick_subcube: (nb,) int32 linear subcube id of each brick.
    brick_density / brick_gradient: (nb, B+1, B+1, B+1) vertex data of each non-background subcube.
    octree_density[j]: (nb, 8**j, 2) density min/max of the subcube octree nodes at depth j (j=0 root ...
    leaves of 2^3 cells) in the data's own type (exact); octree_gradient[j]: (nb, 8**j, 2) gradient
    min/max as float16 rounded outward (min down, max up), so a classification from them is never less
    cautious than one from the exact values. Node order z-major within the subcube: ((lz*h + ly)*h + lx)
    with h = 2**j. `octree[j]` gives both as float32 (nb, 8**j, 4).
    """

    def __init__(self, **arrays):
        self.__dict__.update(arrays)

    # -- derived, cheap --
    @property
    def grid(self):
        return tuple(int(v) for v in self.brick_of.shape)

    @property
    def depth(self):
        return len(self.bono_levels) - 1

    @property
    def n_bricks(self):
        return int(self.brick_subcube.shape[0])

    @property
    def leaves_per_subcube(self):
        return self.octree_density[-1].shape[1]

    @property
    def octree(self):
        return [np.concatenate([d.astype(np.float32), g.astype(np.float32)], axis=-1)
                for d, g in zip(self.octree_density, self.octree_gradient)]

    @property
    def histogram_edges(self):
        return (np.linspace(self.hist_density_range[0], self.hist_density_range[1], self.histogram.shape[0] + 1),
                np.linspace(self.hist_gradient_range[0], self.hist_gradient_range[1], self.histogram.shape[1] + 1))

    def sizes(self):
        """Bytes of each part, the paper's Table I columns: the BONO tree (min/max per node plus the
        subcube -> brick map) and the subcube octrees; the bricked vertex data is reported apart."""
        bono = sum(int(np.prod(l.shape[:3])) for l in self.bono_levels) * MINMAX * 4 + self.brick_of.nbytes
        octree = (sum(o.nbytes for o in self.octree_density) + sum(o.nbytes for o in self.octree_gradient)
                  + self.brick_subcube.nbytes)
        bricks = self.brick_density.nbytes + self.brick_gradient.nbytes
        return {"bono_bytes": bono, "octree_bytes": octree, "brick_bytes": bricks,
                "data_bytes": int(self.data_nbytes),
                "bono_share": bono / self.data_nbytes, "octree_share": octree / self.data_nbytes,
                "brick_share": bricks / self.data_nbytes}

    def box_of_level(self, level, coords_zyx):
        """Cell-space boxes (lo, hi) in x,y,z order of nodes at `level` (one level, or one per node)
        given (N, 3) z,y,x node coords."""
        span = np.left_shift(1, self.depth - np.asarray(level, np.int64)) * self.subcube
        span = span[:, None] if span.ndim else span
        nmax = np.array(self.shape[::-1]) - 1                      # last vertex per x,y,z
        c = np.asarray(coords_zyx)[:, ::-1].astype(np.int64)
        lo = c * span
        hi = np.minimum((c + 1) * span, nmax)
        return lo, hi

    _ARRAYS = ("brick_of", "brick_subcube", "brick_density", "brick_gradient", "histogram")

    def save(self, path, key):
        arrays = {name: getattr(self, name) for name in self._ARRAYS}
        for i, lvl in enumerate(self.bono_levels):
            arrays[f"bono_{i}"] = lvl
        for j, (d, g) in enumerate(zip(self.octree_density, self.octree_gradient)):
            arrays[f"octree_d_{j}"], arrays[f"octree_g_{j}"] = d, g
        meta = {name: getattr(self, name) for name in self._META}
        meta["dtype"] = str(self.dtype)
        meta["key"] = key
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: np.savez(f, **arrays))

    _META = ("subcube", "shape", "spacing", "background", "dtype", "data_nbytes", "gradient_max",
             "value_range", "hist_density_range", "hist_gradient_range", "preprocess_seconds")

    @classmethod
    def load(cls, path, key):
        """The cached index at path if it is complete, consistent and was built for `key`; None otherwise
        (any damage to the file counts as a stale cache, never as an error)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"]).decode())
                if not isinstance(meta, dict) or meta.get("key") != key or not all(f in meta for f in cls._META):
                    return None
                arrays = {name: z[name] for name in cls._ARRAYS}
                nb = sum(1 for f in z.files if f.startswith("bono_"))
                no = sum(1 for f in z.files if f.startswith("octree_d_"))
                arrays["bono_levels"] = [z[f"bono_{i}"] for i in range(nb)]
                arrays["octree_density"] = [z[f"octree_d_{j}"] for j in range(no)]
                arrays["octree_gradient"] = [z[f"octree_g_{j}"] for j in range(no)]
            meta = {f: meta[f] for f in cls._META}
            meta["shape"] = tuple(int(v) for v in meta["shape"])
            meta["spacing"] = tuple(float(v) for v in meta["spacing"])
            meta["dtype"] = np.dtype(meta["dtype"])
            idx = cls(**arrays, **meta)
            nbricks = idx.brick_subcube.shape[0]
            side = idx.subcube + 1
            consistent = (idx.brick_density.shape == (nbricks, side, side, side)
                          and idx.brick_gradient.shape == idx.brick_density.shape
                          and idx.brick_density.dtype == idx.dtype
                          and idx.brick_of.shape == tuple(-(-(n - 1) // idx.subcube) for n in idx.shape)
                          and idx.brick_of.max(initial=-1) < nbricks
                          and len(idx.octree_density) == int(np.log2(idx.subcube)) and len(idx.bono_levels) >= 1
                          and len(idx.octree_gradient) == len(idx.octree_density)
                          and all(d.shape == (nbricks, 8 ** j, 2) and d.dtype == idx.dtype
                                  and g.shape == d.shape and g.dtype == np.float16
                                  for j, (d, g) in enumerate(zip(idx.octree_density, idx.octree_gradient)))
                          and idx.bono_levels[-1].shape[:3] == idx.brick_of.shape
                          and idx.bono_levels[0].shape[:3] == (1, 1, 1))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile, EOFError,
                UnicodeDecodeError):
            return None
        return idx if consistent else None


def cache_key(volume, subcube):
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(volume.data).view(np.uint8).reshape(-1))
    return json.dumps({"format": INDEX_FORMAT, "sha256": h.hexdigest(), "shape": list(volume.shape),
                       "dtype": str(volume.dtype), "spacing": list(volume.spacing),
                       "background": volume.background, "subcube": subcube}, sort_keys=True)


def default_cache_dir():
    return Path(os.environ.get("TILECAST_CACHE_DIR") or Path.home() / ".cache" / "tilecast")


# 8^3-cell subcubes by default (the paper used 4^3 except for its largest volume): on bonsai,
# 2 cores, 512^2-1024^2 far and close, k = 0-70, they made Phase I 2-4x and Phase II 1.1-1.5x faster
# than 4^3 (fewer blocks to list, longer runs per brick) and the bricks smaller ((9/8)^3 vs (5/4)^3).
DEFAULT_SUBCUBE = 8


def build_index(volume, subcube=DEFAULT_SUBCUBE, cache=True, cache_dir=None):
    """The index for volume, from the on-disk cache when a valid one exists."""
    if subcube not in (4, 8):
        raise RenderOptionError(f"subcube size must be 4 or 8 cells (a power of two), got {subcube!r}")
    if not cache:
        return _build(volume, subcube)
    key = cache_key(volume, subcube)
    digest = hashlib.sha256(key.encode()).hexdigest()[:24]
    path = Path(cache_dir or default_cache_dir()) / f"index-{digest}.npz"
    idx = VolumeIndex.load(path, key) if path.exists() else None
    if idx is not None:
        idx.from_cache = True
        return idx
    idx = _build(volume, subcube)
    try:
        idx.save(path, key)
    except OSError:
        pass  # an unwritable cache only costs time, never a render
    return idx


def _build(volume, B):
    t_start = time.perf_counter()
    data = volume.data
    nz, ny, nx = data.shape
    grid = tuple(-(-(n - 1) // B) for n in data.shape)              # subcubes per axis (z, y, x)
    grad = gradient_magnitude(data, volume.spacing)

    # Vertex arrays padded by edge replication to grid*B + 1 per axis: replicas repeat vertices of the
    # same brick, so min/max and interpolation inside the real volume are unchanged.
    pad = [(0, g * B + 1 - n) for g, n in zip(grid, data.shape)]
    dens_p = np.pad(data, pad, mode="edge")
    grad_p = np.pad(grad, pad, mode="edge")
    del grad

    # Leaf nodes: 2x2x2 cells = 3x3x3 vertices at stride 2 (separable min/max filters).
    d32 = dens_p.astype(np.float32, copy=False)
    leaf = []
    for arr, op in ((d32, np.minimum), (d32, np.maximum), (grad_p, np.minimum), (grad_p, np.maximum)):
        r = arr
        for axis in (0, 1, 2):
            r = _window3_stride2(r, axis, op)
        leaf.append(r)
    leaf_mm = np.stack(leaf, axis=-1)                                  # (Gz*B/2, Gy*B/2, Gx*B/2, 4)
    del leaf, d32
    levels_in_subcube = int(np.log2(B)) - 1                             # 4 -> 1, 8 -> 2
    sub_levels = _minmax_levels(leaf_mm, levels_in_subcube)             # finest first, last = subcubes
    sub_mm = sub_levels[-1]

    bg = volume.background
    is_background = (sub_mm[..., 0] == bg) & (sub_mm[..., 1] == bg) & (sub_mm[..., 3] == 0)
    brick_subcube = np.flatnonzero(~is_background.reshape(-1)).astype(np.int32)
    brick_of = np.full(grid, -1, np.int32)
    brick_of.reshape(-1)[brick_subcube] = np.arange(brick_subcube.size, dtype=np.int32)

    # Bricks with their shared faces: a strided window view, copied only for non-background subcubes.
    zyx = np.unravel_index(brick_subcube, grid)
    win = (B + 1,) * 3
    dens_w = np.lib.stride_tricks.sliding_window_view(dens_p, win)[::B, ::B, ::B]
    grad_w = np.lib.stride_tricks.sliding_window_view(grad_p, win)[::B, ::B, ::B]
    brick_density = np.ascontiguousarray(dens_w[zyx])
    brick_gradient = np.ascontiguousarray(grad_w[zyx], dtype=np.float32)
    del dens_w, grad_w

    # Subcube octrees: node min/max per brick at each depth, z-major order inside the subcube.
    octree_density, octree_gradient = [], []
    for depth, lvl in enumerate(reversed(sub_levels)):
        h = 1 << depth
        g = lvl.reshape(grid[0], h, grid[1], h, grid[2], h, MINMAX).transpose(0, 2, 4, 1, 3, 5, 6)
        nodes = g.reshape(-1, h ** 3, MINMAX)[brick_subcube]
        octree_density.append(np.ascontiguousarray(nodes[..., :2]).astype(data.dtype))
        octree_gradient.append(_float16_outward(nodes[..., 2], nodes[..., 3]))

    # BONO tree over the subcube grid; background subcubes enter as their implicit (bg, bg, 0, 0).
    depth = int(np.ceil(np.log2(max(grid)))) if max(grid) > 1 else 0
    bono = _minmax_levels(sub_mm.astype(np.float32), 0)
    cur = sub_mm
    for _ in range(depth):
        cur = _minmax_levels(cur, 1)[-1]
        bono.append(cur)
    bono_levels = [np.ascontiguousarray(l, dtype=np.float32) for l in reversed(bono)]
    assert bono_levels[0].shape[:3] == (1, 1, 1)

    # 2-D histogram over all vertices (density x gradient magnitude).
    vmin, vmax = volume.value_range
    if vmax <= vmin:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    gmax = float(sub_mm[..., 3].max())
    ghi = gmax if gmax > 0 else 1.0
    real = (slice(0, nz), slice(0, ny), slice(0, nx))
    hist, _, _ = np.histogram2d(dens_p[real].reshape(-1).astype(np.float32), grad_p[real].reshape(-1),
                                bins=HIST_BINS, range=[[vmin, vmax], [0.0, ghi]])
    seconds = time.perf_counter() - t_start
    return VolumeIndex(
        subcube=B, shape=tuple(data.shape), spacing=tuple(volume.spacing), background=float(bg),
        dtype=np.dtype(data.dtype), data_nbytes=int(data.nbytes), gradient_max=gmax,
        value_range=tuple(volume.value_range), hist_density_range=(float(vmin), float(vmax)),
        hist_gradient_range=(0.0, float(ghi)), preprocess_seconds=seconds,
        brick_of=brick_of, brick_subcube=brick_subcube, brick_density=brick_density,
        brick_gradient=brick_gradient, octree_density=octree_density, octree_gradient=octree_gradient,
        bono_levels=bono_levels,
        histogram=hist.astype(np.int64), from_cache=False)
