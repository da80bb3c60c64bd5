"""Volume: a scalar field data[z, y, x] on a rectilinear grid with spacing (sz, sy, sx)."""
from __future__ import annotations

import numpy as np

from .errors import VolumeDataError
from .slabs import slabs

SUPPORTED_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.int16), np.dtype(np.float32))


class Volume:
    """Voxel (x, y, z) sits at world point (x*sx, y*sy, z*sz); the volume is the box
    [0, (nx-1)sx] x [0, (ny-1)sy] x [0, (nz-1)sz].

    `background` is the value of empty space (air, vacuum), which the automatic transfer functions
    leave out of their statistics; it defaults to the data's minimum. (Constant subcubes of any value
    get no brick: preprocess.py.)
    """

    def __init__(self, data, spacing=(1.0, 1.0, 1.0), background=None, name="volume", source=None):
        # A memmap stays one, so that passes over it can release its pages (slabs.read_rows).
        data = data if isinstance(data, np.memmap) else np.asarray(data)
        if data.ndim != 3:
            raise VolumeDataError(f"{name}: volume data must be 3-D (z, y, x), got shape {data.shape}")
        if data.dtype not in SUPPORTED_DTYPES:
            raise VolumeDataError(
                f"{name}: unsupported voxel dtype {data.dtype}; use one of "
                + ", ".join(str(d) for d in SUPPORTED_DTYPES))
        if not data.dtype.isnative:
            data = data.astype(data.dtype.newbyteorder("="))
        if min(data.shape) < 2:
            raise VolumeDataError(f"{name}: every axis needs at least 2 voxels, got shape_zyx {data.shape}")
        try:
            spacing = tuple(float(s) for s in np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,)))
        except (TypeError, ValueError):
            raise VolumeDataError(f"{name}: spacing_zyx must be one or three positive numbers, got {spacing!r}") from None
        if not all(np.isfinite(s) and s > 0 for s in spacing):
            raise VolumeDataError(f"{name}: spacing_zyx must be three positive finite numbers, got {spacing}")
        lo, hi = _checked_range(data, name)
        self.data = data
        self.spacing = spacing
        self.name = name
        self.source = source
        self.value_range = (lo, hi)
        self.background = float(lo) if background is None else float(background)

    @property
    def shape(self):
        return self.data.shape

    @property
    def dtype(self):
        return self.data.dtype

    @property
    def extent_xyz(self):
        """World size of the box along x, y, z."""
        nz, ny, nx = self.data.shape
        sz, sy, sx = self.spacing
        return np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz])

    def __repr__(self):
        return (f"Volume({self.name!r}, shape_zyx={self.shape}, dtype={self.dtype}, "
                f"spacing_zyx={self.spacing}, range={self.value_range})")


def _checked_range(data, name):
    """(min, max) of the voxels, refusing NaN and infinities, a slab at a time (a mapped volume
    larger than memory never becomes resident as a whole)."""
    lo, hi = np.inf, -np.inf
    for z0, slab in slabs(data):
        if data.dtype.kind == "f":
            finite = np.isfinite(slab)
            if not finite.all():
                bad = np.argwhere(~finite)[0] + (z0, 0, 0)
                raise VolumeDataError(
                    f"{name}: float volume holds NaN or infinite values (first at z,y,x = "
                    f"{tuple(int(b) for b in bad)}); replace them before rendering")
        lo, hi = min(lo, float(slab.min())), max(hi, float(slab.max()))
    return lo, hi
