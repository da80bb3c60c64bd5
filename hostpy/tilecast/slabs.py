"""Reading a volume a few z slices at a time.

Volume data is either a numpy array (a np.memmap included) or any *slab source*: an object with
`shape` (nz, ny, nx), `dtype` and `__getitem__` that, given a slice of z, returns those z slices
as an array (zarr and h5py arrays, a nibabel proxy behind a SlabView). Every pass over the data
(the value range, the content hash, preprocessing) reads it through read_rows / rows, one slab at a
time, so a volume larger than memory never becomes resident as a whole.

For a memory-mapped file the pages of each slab are handed back to the kernel once the slab is used
(mapped pages that were read count as resident memory until released).
"""
from __future__ import annotations

import mmap
from contextlib import contextmanager

import numpy as np

SLAB_BYTES = 64 << 20       # input bytes per slab for the passes that only read (checks, hashing)


def is_slab_source(data):
    """Whether data follows the slab-source protocol (a numpy array does, trivially)."""
    return (hasattr(data, "shape") and hasattr(data, "dtype") and hasattr(data, "__getitem__")
            and not isinstance(data, (str, bytes)))


class SlabView:
    """A slab source made of a shape, a dtype and read(z0, z1) -> data[z0:z1] as an ndarray: what a
    reader passes when the file's own array needs a transpose, a cast or a scaling per slab."""

    def __init__(self, shape, dtype, read, describe=""):
        self.shape, self.dtype, self._read, self.describe = tuple(int(n) for n in shape), np.dtype(dtype), read, describe

    @property
    def ndim(self):
        return len(self.shape)

    @property
    def nbytes(self):
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize

    def __getitem__(self, key):
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise TypeError("a SlabView is read a slab of z slices at a time: data[z0:z1]")
        z0, z1, _ = key.indices(self.shape[0])
        return self._read(z0, max(z0, z1))

    def __array__(self, dtype=None, copy=None):
        a = self[:]
        return a if dtype is None else a.astype(dtype, copy=False)

    def __repr__(self):
        return f"SlabView(shape={self.shape}, dtype={self.dtype}{', ' + self.describe if self.describe else ''})"


def cast(data, dtype):
    """data as a slab source of `dtype`, converted a slab at a time (a big-endian or int8 dataset)."""
    dtype = np.dtype(dtype)
    if np.dtype(data.dtype) == dtype:
        return data
    return SlabView(data.shape, dtype, lambda z0, z1: np.asarray(data[z0:z1]).astype(dtype),
                    f"cast from {np.dtype(data.dtype)}")


def rows_per_slab(data, nbytes=None):
    """z slices per slab so that a slab holds about nbytes (default SLAB_BYTES) of input."""
    nbytes = SLAB_BYTES if nbytes is None else nbytes
    per_row = max(int(np.prod(data.shape[1:])) * np.dtype(data.dtype).itemsize, 1)
    return max(1, int(nbytes // per_row))


@contextmanager
def rows(data, z0, z1):
    """data[z0:z1] as an ndarray for the duration of the block (for an array, a view); a mapped
    file's pages are released afterwards, so the block must not keep it."""
    got = data[z0:z1]
    out = np.asarray(got)
    want = (max(0, min(z1, data.shape[0]) - z0),) + tuple(data.shape[1:])
    if out.shape != want or out.dtype != np.dtype(data.dtype):
        from .errors import VolumeDataError
        raise VolumeDataError(f"volume data of shape {tuple(data.shape)} and dtype {np.dtype(data.dtype)} gave "
                              f"z slices {z0}:{z1} of shape {out.shape} and dtype {out.dtype}")
    try:
        yield out
    finally:
        mapping = _mapping(out)
        if mapping is not None:
            _release(mapping, out)


def read_rows(data, z0, z1):
    """data[z0:z1] as an ndarray; for mapped data an in-memory copy, with the mapped pages released."""
    with rows(data, z0, z1) as r:
        return np.array(r) if _mapping(r) is not None else r


def slabs(data, nbytes=None):
    """(z0, slab) over the whole volume."""
    step = rows_per_slab(data, nbytes)
    for z0 in range(0, data.shape[0], step):
        yield z0, read_rows(data, z0, z0 + step)


def _mapping(rows):
    """The mmap a contiguous array's memory belongs to (found through ndarray.base), else None."""
    if not isinstance(rows, np.ndarray) or not rows.flags.c_contiguous:
        return None
    base = rows.base
    while base is not None and not isinstance(base, mmap.mmap):
        base = getattr(base, "base", None)
    return base


def _release(mapping, rows):
    base = np.frombuffer(mapping, np.uint8).ctypes.data
    start = rows.ctypes.data - base
    first = start - start % mmap.PAGESIZE
    try:
        mapping.madvise(mmap.MADV_DONTNEED, first, start + rows.nbytes - first)
    except (AttributeError, OSError, ValueError):
        pass    # no madvise here: the pages stay until the mapping goes, which costs memory, not results
