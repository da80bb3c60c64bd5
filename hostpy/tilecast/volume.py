"""Volume: a scalar field data[z, y, x] on a rectilinear grid with spacing (sz, sy, sx)."""
from __future__ import annotations

import math

import numpy as np

from .errors import VolumeDataError
from .options import SUBCUBE_SIZES
from .slabs import cast, is_slab_source, slabs

SUPPORTED_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.int16), np.dtype(np.float32))
MAX_AXIS = np.iinfo(np.int32).max   # the kernels hold vertices per axis in int32
MAX_SUBCUBES = np.iinfo(np.int32).max   # and a subcube's linear id and its brick id in int32
# World sizes the camera and the kernels' float32 frame handle: on a 16^3 volume, spacing 1e-14 (a box
# of 1.5e-13) made the camera refuse the view and 1e18 (1.5e19) lost samples; 1e7 * MAX_AXIS is 2e16.
SPACING_BOUNDS = (1e-10, 1e7)
# The ray step is a fraction of the smallest spacing, so samples per ray grow with max / min spacing;
# real anisotropy (thick CT slices, light-sheet z steps) stays far below this.
MAX_SPACING_RATIO = 1e4


def subcube_grid(shape, subcube):
    """Subcubes per axis of `subcube` cells per side that cover a volume of `shape` vertices."""
    return tuple(-(-(int(n) - 1) // subcube) for n in shape)


def subcube_count(shape, subcube):
    return math.prod(subcube_grid(shape, subcube))


def check_subcube_count(shape, subcube, name):
    """VolumeDataError unless the kernels can index the volume's subcubes (checked before any pass
    over the data: the range pass alone over such a volume runs for hours)."""
    n = subcube_count(shape, subcube)
    if n > MAX_SUBCUBES:
        raise VolumeDataError(f"{name}: shape_zyx {tuple(shape)} makes {n} subcubes of {subcube}^3 cells, more than "
                              f"the {MAX_SUBCUBES} the kernels can index")


class Volume:
    """Voxel (x, y, z) sits at world point (x*sx, y*sy, z*sz); the volume is the box
    [0, (nx-1)sx] x [0, (ny-1)sy] x [0, (nz-1)sz].

    `background` is the value of empty space (air, vacuum), which the automatic transfer functions
    leave out of their statistics; it defaults to the data's minimum. (Constant subcubes of any value
    get no brick: preprocess.py.)
    """

    def __init__(self, data, spacing=(1.0, 1.0, 1.0), background=None, name="volume", source=None,
                 known_range=None, range_pass=True):
        """data: a 3-D array, or a slab source (slabs.py) for a volume that is read a slab of z
        slices at a time and never held in memory as a whole. range_pass=False leaves the value
        range unknown (None) instead of reading all the data: such a volume only hands out parts of
        itself (distributed.py reads one brick of it) and cannot be indexed or rendered."""
        # An array stays what it is (a memmap one, so that passes can release its pages); any other
        # slab source (slabs.py: a zarr or HDF5 array) is kept as it is and read a slab at a time.
        if not isinstance(data, np.ndarray):
            data = data if is_slab_source(data) and len(getattr(data, "shape", ())) == 3 else np.asarray(data)
        if len(data.shape) != 3:
            raise VolumeDataError(f"{name}: volume data must be 3-D (z, y, x), got shape {tuple(data.shape)}")
        if np.dtype(data.dtype) not in SUPPORTED_DTYPES:
            raise VolumeDataError(
                f"{name}: unsupported voxel dtype {data.dtype}; use one of "
                + ", ".join(str(d) for d in SUPPORTED_DTYPES))
        if min(data.shape) < 2:
            raise VolumeDataError(f"{name}: every axis needs at least 2 voxels, got shape_zyx {data.shape}")
        if max(data.shape) > MAX_AXIS:
            raise VolumeDataError(f"{name}: every axis may hold at most {MAX_AXIS} voxels, got shape_zyx {data.shape}")
        check_subcube_count(data.shape, max(SUBCUBE_SIZES), name)
        if not np.dtype(data.dtype).isnative:
            native = np.dtype(data.dtype).newbyteorder("=")
            data = data.astype(native) if isinstance(data, np.ndarray) else cast(data, native)
        spacing = check_spacing(spacing, name)
        if background is not None:
            try:
                background = float(background)
            except (TypeError, ValueError):
                raise VolumeDataError(f"{name}: background must be a number, got {background!r}") from None
            if not np.isfinite(background):
                raise VolumeDataError(f"{name}: background must be a finite number, got {background!r}")
        # known_range: (min, max) the caller vouches for (io.load's remembered range of an unchanged
        # file, checked finite when it was recorded), so the data is not read here.
        if known_range is not None:
            lo, hi = float(known_range[0]), float(known_range[1])
        elif range_pass:
            lo, hi = _checked_range(data, name)
        else:
            lo = hi = None
        self.data = data
        self.spacing = spacing
        self.name = name
        self.source = source
        # Set by io.load: the stat identity of the files the voxels came from (None for an array),
        # and what the file was: {"format", "reader", "orientation"} (readers.py; None for an array).
        self.file_identity = None
        self.format = None
        self.value_range = None if lo is None else (lo, hi)
        self.background = (None if lo is None else float(lo)) if background is None else background

    @property
    def shape(self):
        return self.data.shape

    @property
    def dtype(self):
        return np.dtype(self.data.dtype)

    @property
    def nbytes(self):
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize

    @property
    def extent_xyz(self):
        """World size of the box along x, y, z."""
        nz, ny, nx = self.data.shape
        sz, sy, sx = self.spacing
        return np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz])

    def __repr__(self):
        return (f"Volume({self.name!r}, shape_zyx={tuple(self.shape)}, dtype={self.dtype}, "
                f"spacing_zyx={self.spacing}, range={self.value_range})")


def check_spacing(spacing, where, field="spacing_zyx", error=VolumeDataError):
    """Voxel spacing as three floats, or `error` naming `where`, the field and the value: positive,
    finite, within SPACING_BOUNDS and at most MAX_SPACING_RATIO apart. One number stands for all three
    axes. The checks do not depend on the axis order, so readers pass values as their files list them."""
    try:
        s = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer beyond float64
        raise error(f"{where}: {field} must be one or three positive numbers, got {spacing!r}") from None
    shown = [float(v) for v in s]
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise error(f"{where}: {field} must be three positive finite numbers, got {shown}")
    lo, hi = SPACING_BOUNDS
    if s.min() < lo or s.max() > hi:
        raise error(f"{where}: {field} {shown} lies outside [{lo:g}, {hi:g}]; rescale it (other units)")
    if s.max() / s.min() > MAX_SPACING_RATIO:
        raise error(f"{where}: {field} {shown}: largest / smallest spacing is {s.max() / s.min():.3g}, "
                    f"above {MAX_SPACING_RATIO:g}")
    return tuple(shown)


def _checked_range(data, name):
    """(min, max) of the voxels, refusing NaN and infinities, a slab at a time (a mapped volume or
    a slab source larger than memory never becomes resident as a whole)."""
    lo, hi = np.inf, -np.inf
    for z0, slab in slabs(data):
        if slab.dtype.kind == "f":
            finite = np.isfinite(slab)
            if not finite.all():
                bad = np.argwhere(~finite)[0] + (z0, 0, 0)
                raise VolumeDataError(
                    f"{name}: float volume holds NaN or infinite values (first at z,y,x = "
                    f"{tuple(int(b) for b in bad)}); replace them before rendering")
        lo, hi = min(lo, float(slab.min())), max(hi, float(slab.max()))
    return lo, hi
