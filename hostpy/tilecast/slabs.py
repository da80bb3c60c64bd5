"""Reading a volume a few z slices at a time. For a memory-mapped file the pages of each slab are
handed back to the kernel once the slab is copied out, so a pass over a volume larger than memory
keeps one slab resident, not the whole file (mapped pages that were read count as resident memory
until released)."""
from __future__ import annotations

import mmap

import numpy as np

SLAB_BYTES = 64 << 20       # input bytes per slab for the passes that only read (checks, hashing)


def rows_per_slab(data, nbytes=SLAB_BYTES):
    """z slices per slab so that a slab holds about nbytes of input."""
    per_row = max(int(np.prod(data.shape[1:])) * data.dtype.itemsize, 1)
    return max(1, int(nbytes // per_row))


def read_rows(data, z0, z1):
    """data[z0:z1]; for mapped data an in-memory copy, with the mapped pages released."""
    mapping = getattr(data, "_mmap", None)
    if mapping is None or not data.flags.c_contiguous:
        return data[z0:z1]
    rows = data[z0:z1]
    out = np.array(rows)
    _release(mapping, rows)
    return out


def slabs(data, nbytes=SLAB_BYTES):
    """(z0, slab) over the whole volume."""
    step = rows_per_slab(data, nbytes)
    for z0 in range(0, data.shape[0], step):
        yield z0, read_rows(data, z0, z0 + step)


def _release(mapping, rows):
    base = np.frombuffer(mapping, np.uint8).ctypes.data
    start = rows.ctypes.data - base
    first = start - start % mmap.PAGESIZE
    try:
        mapping.madvise(mmap.MADV_DONTNEED, first, start + rows.nbytes - first)
    except (AttributeError, OSError, ValueError):
        pass    # no madvise here: the pages stay until the mapping goes, which costs memory, not results
