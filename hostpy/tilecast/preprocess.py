"""Preprocessing (Wang & JaJa section 3.1): bricked subcubes, per-vertex gradient magnitude,
a min/max (density, gradient) octree inside each subcube, a BONO tree over the subcube grid,
and the 2-D histogram. Constant subcubes (the paper's background subcubes, of any value) get no
brick and no octree.

The volume is read in slabs of subcube layers (with the one-row halo its central differences need),
so a memory-mapped volume, or a Zarr / HDF5 array (any slab source, slabs.py), larger than memory
is preprocessed in about the memory of what is kept.

Subcube s along an axis covers cells [s*B, min((s+1)*B, n-1)); its brick holds the (B+1)^3 vertices
of those cells (the shared faces are duplicated), so a sample never needs a neighbouring brick and
the value at a point does not depend on which block the ray is walking.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import OutputFileError, RenderOptionError, VolumeDataError
from .options import DEFAULT_SUBCUBE, SUBCUBE_SIZES
from .slabs import read_rows, rows, rows_per_slab
from .volume import check_subcube_count, subcube_grid

INDEX_FORMAT = 7          # bump when the layout of a cached index changes
GRADIENT_STEPS = 65535    # gradient magnitudes are kept as uint16 multiples of the index's gradient_unit
GRADIENT_BOUND_MAX = 1e38  # world gradients (and value differences) stay finite in the kernel's float32
HIST_BINS = (256, 256)    # (density, gradient) bins of the 2-D histogram
MINMAX = 4                # dmin, dmax, gmin, gmax per node


def gradient_magnitude(data, spacing, scale=1.0):
    """Per-vertex |grad| * scale by central differences (one-sided at the border), data units per
    world unit. One axis at a time (x, y, then z, the order of the sum), so a slab needs three
    float32 copies of itself at most, not five. scale, a power of two (exact), keeps the squares of
    large differences inside float32."""
    f = data.astype(np.float32, copy=False)
    out = None
    for axis in (2, 1, 0):
        part = np.gradient(f, np.float32(spacing[axis]), axis=axis)
        if scale != 1.0:
            part *= np.float32(scale)
        part *= part
        if out is None:
            out = part
        else:
            out += part
            del part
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
    Gradient magnitudes are quantised once, to uint16 steps of gradient_unit (at most half a step,
    about 1e-5 of the largest possible gradient, from the exact value); everything in the index and
    every sample the kernel takes uses the quantised field, so classification and sampling agree.
    brick_of: (Gz, Gy, Gx) int32 brick id per subcube, -1 for constant subcubes (every vertex of
    one density, zero gradient), whose density the BONO leaf holds.
    brick_subcube: (nb,) int32 linear subcube id of each brick.
    brick_density: (nb, B+1, B+1, B+1) vertex densities in the data's type; brick_gradient: the same
    in uint16 gradient steps.
    octree_density[j]: (nb, 8**j, 2) density min/max of the subcube octree nodes at depth j (j=0 root ...
    leaves of 2^3 cells) in the data's own type; octree_gradient[j]: (nb, 8**j, 2) gradient min/max in
    uint16 steps. Node order z-major within the subcube: ((lz*h + ly)*h + lx) with h = 2**j.
    `octree[j]` gives both as float32 (nb, 8**j, 4), gradients in world units.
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
        return [self.octree_nodes(j) for j in range(len(self.octree_density))]

    def octree_nodes(self, depth, start=0, stop=None):
        """(n, 8**depth, 4) float32 min/max of bricks start..stop at one octree depth, gradient in world units."""
        d = self.octree_density[depth][start:stop].astype(np.float32)
        g = self.octree_gradient[depth][start:stop].astype(np.float32) * np.float32(self.gradient_unit)
        return np.concatenate([d, g], axis=-1)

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

    def brick_ids_valid(self):
        """Every brick id the kernel reads through brick_of names a brick or is -1 (constant subcube)."""
        nb = self.n_bricks
        return bool(self.brick_of.max(initial=-1) < nb and self.brick_of.min(initial=-1) >= -1
                    and self.brick_density.shape[0] == nb and self.brick_gradient.shape[0] == nb)

    _ARRAYS = ("brick_of", "brick_subcube", "brick_density", "brick_gradient", "histogram")

    def save(self, path, key, progress=None):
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

        def write(f):
            # np.savez's layout (one .npy per array in an uncompressed zip), an array at a time so
            # that a large index can report progress while gigabytes of bricks go to disk. Each
            # member starts on an ALIGN boundary (padding in its local header's extra field) and
            # .npy pads its header to 64 bytes, so every array's data is 64-byte aligned in the file
            # and load() can map it in place.
            items = list(arrays.items())
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
                for name, arr in (progress(items, "writing index cache", len(items)) if progress else items):
                    info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                    info.compress_type = zipfile.ZIP_STORED
                    # local header: 30 bytes, the name, our extra record (4 + pad), zip64's (20)
                    unpadded = f.tell() + 30 + len(info.filename.encode()) + 4 + 20
                    info.extra = struct.pack("<HH", _PAD_EXTRA_ID, -unpadded % ALIGN) + bytes(-unpadded % ALIGN)
                    with z.open(info, "w", force_zip64=True) as out:
                        np.lib.format.write_array(out, np.ascontiguousarray(arr), allow_pickle=False)
        atomic_write(path, write)

    _META = ("subcube", "shape", "spacing", "background", "dtype", "data_nbytes", "gradient_max", "gradient_unit",
             "value_range", "hist_density_range", "hist_gradient_range", "preprocess_seconds")

    @classmethod
    def load(cls, path, key, mapped=True):
        """The cached index at path if it is complete, consistent and was built for `key`; None otherwise
        (any damage to the file counts as a stale cache, never as an error).

        mapped: arrays of MAP_BYTES or more (the bricks and the larger octree levels) are mapped from
        the file copy-on-write instead of read, so only the pages a view touches are read and the
        zip CRCs of those arrays are not checked; their damage check is the zip directory, the .npy
        headers, the shapes and dtypes against the meta, and brick_ids_valid over brick_of, which is
        always read and CRC-checked like every smaller array. mapped=False reads and checks all."""
        try:
            with open(path, "rb") as fh, zipfile.ZipFile(fh) as z:
                members = {info.filename[:-4]: info for info in z.infolist() if info.filename.endswith(".npy")}

                def get(name):
                    info = members[name]
                    if mapped and info.file_size >= MAP_BYTES and name != "brick_of":
                        arr = _map_member(path, fh, info)
                        if arr is not None:
                            return arr
                    with z.open(info) as f:
                        return np.lib.format.read_array(f, allow_pickle=False)
                meta = json.loads(bytes(get("meta")).decode())
                if not isinstance(meta, dict) or meta.get("key") != key or not all(f in meta for f in cls._META):
                    return None
                arrays = {name: get(name) for name in cls._ARRAYS}
                nb = sum(1 for f in members if f.startswith("bono_"))
                no = sum(1 for f in members if f.startswith("octree_d_"))
                arrays["bono_levels"] = [get(f"bono_{i}") for i in range(nb)]
                arrays["octree_density"] = [get(f"octree_d_{j}") for j in range(no)]
                arrays["octree_gradient"] = [get(f"octree_g_{j}") for j in range(no)]
            meta = {f: meta[f] for f in cls._META}
            meta["shape"] = tuple(int(v) for v in meta["shape"])
            meta["spacing"] = tuple(float(v) for v in meta["spacing"])
            meta["dtype"] = np.dtype(meta["dtype"])
            idx = cls(**arrays, **meta)
            nbricks = idx.brick_subcube.shape[0]
            side = idx.subcube + 1
            consistent = (idx.brick_density.shape == (nbricks, side, side, side)
                          and idx.brick_gradient.shape == idx.brick_density.shape
                          and idx.brick_gradient.dtype == np.uint16
                          and idx.brick_density.dtype == idx.dtype
                          and idx.brick_of.shape == tuple(-(-(n - 1) // idx.subcube) for n in idx.shape)
                          and idx.brick_ids_valid()
                          and len(idx.octree_density) == int(np.log2(idx.subcube)) and len(idx.bono_levels) >= 1
                          and len(idx.octree_gradient) == len(idx.octree_density)
                          and all(d.shape == (nbricks, 8 ** j, 2) and d.dtype == idx.dtype
                                  and g.shape == d.shape and g.dtype == np.uint16
                                  for j, (d, g) in enumerate(zip(idx.octree_density, idx.octree_gradient)))
                          and idx.bono_levels[-1].shape[:3] == idx.brick_of.shape
                          and idx.bono_levels[0].shape[:3] == (1, 1, 1))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile, EOFError,
                UnicodeDecodeError):
            return None
        return idx if consistent else None


ALIGN = 64                # cache members' data start on this boundary (so do their arrays: .npy aligns to 64)
MAP_BYTES = 256 << 10     # cached arrays at least this big are memory-mapped, not read (VolumeIndex.load)
_PAD_EXTRA_ID = 0xD935    # the zip extra field id zipalign uses for padding


def _map_member(path, fh, info):
    """A copy-on-write map of the .npy array stored (uncompressed) as zip member `info`, or None when
    it cannot be mapped in place (compressed, Fortran order, unaligned); damage raises ValueError."""
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    fh.seek(info.header_offset)
    local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise ValueError("bad local header")
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    start = info.header_offset + 30 + name_len + extra_len
    fh.seek(start)
    version = np.lib.format.read_magic(fh)
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read_header(fh)
    if fortran or dtype.hasobject:
        return None
    offset = fh.tell()
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if offset - start + nbytes != info.file_size or offset + nbytes > os.fstat(fh.fileno()).st_size:
        raise ValueError("member size does not match its array")
    if nbytes == 0 or offset % dtype.alignment:
        return None
    return np.memmap(path, dtype=dtype, mode="c", offset=offset, shape=shape).view(np.ndarray)


def content_digest(data, progress=None):
    """Hex SHA-256 over the SHA-256 of each slab of SLAB_BYTES (in z order) of the voxels' bytes:
    slabs are hashed side by side, one thread per core (hashlib releases the GIL), and the pages of
    a memory-mapped volume are released behind the pass. SHA-256 because it is the fastest of
    hashlib's digests on CPUs with SHA extensions (1.4 GB/s a core here, BLAKE2b 0.75)."""
    step = rows_per_slab(data)
    starts = range(0, data.shape[0], step)

    def one(z0):
        with rows(data, z0, z0 + step) as r:
            return hashlib.sha256(np.ascontiguousarray(r).reshape(-1).view(np.uint8)).digest()

    workers = min(PREPROCESS_THREADS, len(starts))
    with ThreadPoolExecutor(workers) as pool:
        parts = pool.map(one, starts)
        h = hashlib.sha256()
        for d in (progress(parts, "hashing", len(starts)) if progress else parts):
            h.update(d)
    return h.hexdigest()


def cache_key(volume, subcube, progress=None, digest=None):
    """The JSON key of volume's index: the voxels' content digest (content_digest, or `digest` when
    the caller knows it) and everything else the index depends on."""
    if digest is None:
        digest = content_digest(volume.data, progress)
    return json.dumps({"format": INDEX_FORMAT, "sha256_slabs": digest, "shape": list(volume.shape),
                       "dtype": str(volume.dtype), "spacing": list(volume.spacing),
                       "background": volume.background, "subcube": subcube}, sort_keys=True)


def default_cache_dir():
    return Path(os.environ.get("TILECAST_CACHE_DIR") or Path.home() / ".cache" / "tilecast")


def _identity_path(folder, identity, shape, dtype):
    """Where the content digest (and value range) of a file-backed volume is remembered for its files'
    identity (io.file_identity of each file load read), or None for a volume not loaded from files."""
    if not identity:
        return None, None
    record = {"format": INDEX_FORMAT, "files": [list(f) for f in identity], "shape": list(shape),
              "dtype": str(np.dtype(dtype))}
    # Named by the files' paths alone, so a touched file's record replaces its old one (the whole
    # identity is inside and must match).
    where = {"format": INDEX_FORMAT, "paths": [f[0] for f in identity], "shape": list(shape), "dtype": record["dtype"]}
    name = hashlib.sha256(json.dumps(where, sort_keys=True).encode()).hexdigest()[:24]
    return Path(folder) / f"ident-{name}.json", record


def _known(path, record):
    """(digest, value range) stored at path for exactly this identity record; (None, None) when
    missing, foreign or damaged. The range is None unless it is two finite numbers in order (whole
    and inside the type for integer data)."""
    try:
        with open(path, "rb") as f:
            stored = json.loads(f.read(1 << 20).decode())
        digest = stored.pop("sha256_slabs")
        value_range = stored.pop("value_range", None)
        if not (stored == record and isinstance(digest, str) and len(digest) == 64 and int(digest, 16) >= 0):
            return None, None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
        return None, None
    try:
        lo, hi = (float(v) for v in value_range)
        dtype = np.dtype(record["dtype"])
        ok = np.isfinite(lo) and np.isfinite(hi) and lo <= hi
        if dtype.kind in "ui":
            info = np.iinfo(dtype)
            ok = ok and lo == int(lo) and hi == int(hi) and info.min <= lo and hi <= info.max
        elif ok:
            ok = bool(np.isfinite(np.float32(lo)) and np.isfinite(np.float32(hi)))
        return digest, ((lo, hi) if ok else None)
    except (TypeError, ValueError, OverflowError):
        return digest, None


def known_value_range(identity, shape, dtype, cache_dir=None):
    """The (min, max) remembered for a file-backed volume of this identity, shape and dtype, or None:
    io.load passes it to Volume instead of a pass over the data (the voxels were checked finite when
    it was recorded). An unusable cache dir is None."""
    path, record = _identity_path(cache_dir or default_cache_dir(), identity, shape, dtype)
    return None if path is None else _known(path, record)[1]


def _remember(path, record, digest, value_range):
    try:
        text = json.dumps(dict(record, sha256_slabs=digest, value_range=[float(v) for v in value_range]),
                          sort_keys=True).encode()
        atomic_write(path, lambda f: f.write(text))
    except (OSError, OutputFileError):
        pass  # an unusable cache dir only costs time


def histogram_density_range(value_range):
    """The 2-D histogram's density span: the value range, or around a constant volume's value half a
    unit each way, and more for large values (2^-16 of the value) so that the span stays a span in
    float32, the kernels' type."""
    vmin, vmax = (float(v) for v in value_range)
    if vmax <= vmin:
        pad = max(0.5, abs(vmin) * 2.0 ** -16)
        vmin, vmax = vmin - pad, vmax + pad
    return vmin, vmax


def build_index(volume, subcube=DEFAULT_SUBCUBE, cache=True, cache_dir=None, progress=None, verify=False):
    """The index for volume, from the on-disk cache when a valid one exists.

    A volume from io.load is known by its files' identity (path, size, mtime, ctime, inode, device):
    when the cache remembers the content digest for that identity the data is not read at all; a
    changed identity (any write, a touch, an mtime set back) hashes the data once and remembers the
    new identity. verify=True hashes the data whatever the identity says and reads the cached index
    whole, checking every zip CRC, instead of mapping it. An array volume is hashed on every call.

    progress: None or a callable (iterable, description, total) -> iterable that reports on long
    loops (the CLI passes progress.progress_bar())."""
    if volume.value_range is None:
        raise VolumeDataError(f"{volume.name}: opened without its value range (range_pass=False), so it "
                              "cannot be indexed; load it with the range pass")
    if subcube not in SUBCUBE_SIZES:
        raise RenderOptionError(f"subcube size must be one of {', '.join(map(str, SUBCUBE_SIZES))} cells, "
                                f"got {subcube!r}")
    check_subcube_count(volume.shape, subcube, volume.name)
    if not cache:
        return _build(volume, subcube, progress)
    folder = Path(cache_dir or default_cache_dir())
    ident_path, record = _identity_path(folder, getattr(volume, "file_identity", None), volume.shape, volume.dtype)
    digest, value_range = (None, None) if ident_path is None or verify else _known(ident_path, record)
    hashed = digest is None
    if hashed:
        digest = content_digest(volume.data, progress)
    key = cache_key(volume, subcube, digest=digest)
    name = hashlib.sha256(key.encode()).hexdigest()[:24]
    path = folder / f"index-{name}.npz"
    idx = VolumeIndex.load(path, key, mapped=not verify)
    if idx is not None:
        idx.cache_path = path       # beside it: the last slow classification (classification.classify)
    if idx is None:
        idx = _build(volume, subcube, progress)
        try:
            remove_stale_temporaries(folder)
            idx.save(path, key, progress)
            idx.cache_path = path
        except (OSError, OutputFileError):
            pass  # an unusable cache (unsearchable, read-only, full, a name too long) only costs time
    else:
        idx.from_cache = True
    if ident_path is not None and (hashed or value_range != tuple(volume.value_range)):
        _remember(ident_path, record, digest, volume.value_range)
    return idx


STALE_TEMPORARY_SECONDS = 3600   # a write in progress touches its file far more often than this


def remove_stale_temporaries(folder):
    """Delete the temporary files of cache writes that were killed before their rename (untouched
    for an hour: a live write keeps its file's mtime fresh)."""
    now = time.time()
    for tmp in (*folder.glob(".index-*.tmp"), *folder.glob(".ident-*.tmp"), *folder.glob(".classes-*.tmp")):
        try:
            if now - tmp.stat().st_mtime > STALE_TEMPORARY_SECONDS:
                tmp.unlink()
        except OSError:
            pass


# Temporaries of one slab of subcube layers, in bytes per vertex: the float32 gradient and its
# parts, the padded density and quantised gradient, the leaf min/max filters.
_SLAB_BYTES_PER_VERTEX = 40
SLAB_BUDGET = 256 << 20     # bytes of temporaries per slab (at least one subcube layer)
PREPROCESS_THREADS = os.cpu_count() or 1


def _gradient_unit(volume):
    """World gradient magnitude per uint16 step: a central or one-sided difference along an axis is
    at most (max - min) / spacing, so this bound is never exceeded and needs no pass over the data."""
    lo, hi = volume.value_range
    bound = (float(hi) - float(lo)) * float(np.sqrt(sum(1.0 / s ** 2 for s in volume.spacing)))
    if not bound <= GRADIENT_BOUND_MAX:
        raise VolumeDataError(
            f"{getattr(volume, 'name', 'volume')}: values span [{lo:g}, {hi:g}] with spacing {tuple(volume.spacing)}, "
            f"so gradient magnitudes reach {bound:.3g}, beyond what float32 holds ({GRADIENT_BOUND_MAX:g}); "
            f"rescale the data (or the spacing)")
    return np.float32(bound / GRADIENT_STEPS) if bound > 0 else np.float32(1.0)


def _gradient_scale(unit):
    """1, or the power of two that brings the largest gradient near 1 when its square would overflow
    float32 (gradient_magnitude squares each axis' difference quotient)."""
    bound = float(unit) * GRADIENT_STEPS
    return 1.0 if bound < 2.0 ** 60 else 2.0 ** -int(np.ceil(np.log2(bound)))


def _density_bins(values, edges, lut=None, lo=0):
    """np.histogram's bin of each value over `edges` (right edge closed), by look-up table for
    integer data or by one multiply and an exact correction against the edges for floats."""
    n = len(edges) - 1
    if lut is not None:
        return lut[values.astype(np.int32) - lo]
    v = values.astype(np.float64)
    i = np.clip(np.floor((v - edges[0]) * (n / (edges[-1] - edges[0]))).astype(np.int64), 0, n - 1)
    i -= v < edges[i]
    i += (v >= edges[np.minimum(i + 1, n)]) & (i < n - 1)
    return np.clip(i, 0, n - 1)


def _histogram_bins(edges, values):
    i = np.searchsorted(edges, values, side="right") - 1
    return np.clip(i, 0, len(edges) - 2)


def _add_counts(total, counts):
    """total + counts over gradient steps, total widened (at least doubling) when counts is wider."""
    width = counts.shape[1]
    if width > total.shape[1]:
        wider = min(max(width, 2 * total.shape[1]), GRADIENT_STEPS + 1)
        total = np.pad(total, ((0, 0), (0, wider - total.shape[1])))
    total[:, :width] += counts
    return total


class _Slab:
    """The index parts of subcube layers [s0, s1), computed from vertex rows s0*B .. s1*B; a single
    layer too big for the slab budget is done in `bands` bands of subcube rows along y, each with
    its own one-row halo (the bricks then still come out in subcube order)."""

    def __init__(self, volume, B, grid, s0, s1, unit, dens_edges, dens_lut, bands=1):
        assert bands == 1 or s1 - s0 == 1
        data = volume.data
        nz = data.shape[0]
        v0, v1 = s0 * B, min(s1 * B + 1, nz)
        h0, h1 = max(v0 - 1, 0), min(v1 + 1, nz)            # halo rows for the central differences
        rows = read_rows(data, h0, h1)
        edges = np.unique(np.linspace(0, grid[1], bands + 1).astype(int))
        # Each band's (density bin, gradient step) counts are 256 x steps int64 (10 MB at 5000
        # steps), so they are summed as the bands come rather than all kept to the end.
        self.fine_hist = np.zeros((HIST_BINS[0], 1), np.int64)
        parts = []
        for y0, y1 in zip(edges[:-1], edges[1:]):
            part = _band(volume, B, grid, s0, s1, int(y0), int(y1), rows, h0, unit, dens_edges, dens_lut)
            self.fine_hist = _add_counts(self.fine_hist, part.pop("fine_hist"))
            parts.append(part)
        self.sub_mm = np.concatenate([p["sub_mm"] for p in parts], axis=1)
        for name in ("brick_subcube", "brick_density", "brick_gradient"):
            setattr(self, name, np.concatenate([p[name] for p in parts]))
        self.octree_density = [np.concatenate([p["octree_density"][j] for p in parts])
                               for j in range(len(parts[0]["octree_density"]))]
        self.octree_gradient = [np.concatenate([p["octree_gradient"][j] for p in parts])
                                for j in range(len(parts[0]["octree_gradient"]))]


def _band(volume, B, grid, s0, s1, y0, y1, slab_rows, h0, unit, dens_edges, dens_lut):
    """Subcube layers [s0, s1) x subcube rows [y0, y1) from the slab's rows (which start at row h0)."""
    data = volume.data
    nz, ny = data.shape[:2]
    v0, v1 = s0 * B, min(s1 * B + 1, nz)
    yv0, yv1 = y0 * B, min(y1 * B + 1, ny)
    yh0, yh1 = max(yv0 - 1, 0), min(yv1 + 1, ny)
    scale = _gradient_scale(unit)
    grad = gradient_magnitude(slab_rows[:, yh0:yh1], volume.spacing, scale)[v0 - h0:v1 - h0, yv0 - yh0:yv1 - yh0]
    rows = slab_rows[v0 - h0:v1 - h0, yv0:yv1]
    grad /= np.float32(unit * scale)
    np.rint(grad, out=grad)
    q = np.minimum(grad, GRADIENT_STEPS, out=grad).astype(np.uint16)
    del grad
    out = {}

    # 2-D histogram of the vertices this band owns (the shared rows at s1*B and y1*B belong to the
    # next slab or band), as counts per (density bin, gradient step), a few rows at a time.
    own_z = rows.shape[0] if v1 == nz else s1 * B - v0
    own_y = rows.shape[1] if yv1 == ny else y1 * B - yv0
    steps = int(q[:own_z, :own_y].max(initial=0)) + 1
    fine_hist = np.zeros((HIST_BINS[0], steps), np.int64)
    chunk = max(1, (4 << 20) // max(own_y * rows.shape[2], 1))
    lut_lo = int(volume.value_range[0]) if dens_lut is not None else 0
    for r0 in range(0, own_z, chunk):
        r1 = min(r0 + chunk, own_z)
        dbin = _density_bins(rows[r0:r1, :own_y], dens_edges, dens_lut, lut_lo)
        key = dbin.reshape(-1) * steps + q[r0:r1, :own_y].reshape(-1)
        fine_hist += np.bincount(key, minlength=HIST_BINS[0] * steps).reshape(HIST_BINS[0], steps)
    out["fine_hist"] = fine_hist

    # Vertex arrays padded by edge replication to layers*B + 1 rows and grid*B + 1 per axis:
    # replicas repeat vertices of the same brick, so min/max and interpolation are unchanged.
    layers, rows_y = s1 - s0, y1 - y0
    pad = [(0, layers * B + 1 - rows.shape[0]), (0, rows_y * B + 1 - rows.shape[1]),
           (0, grid[2] * B + 1 - rows.shape[2])]
    dens_p = np.pad(rows, pad, mode="edge")
    grad_p = np.pad(q, pad, mode="edge")
    del rows, q

    # Leaf nodes: 2x2x2 cells = 3x3x3 vertices at stride 2 (separable min/max filters).
    leaf = []
    for arr, op in ((dens_p, np.minimum), (dens_p, np.maximum), (grad_p, np.minimum), (grad_p, np.maximum)):
        r = arr
        for axis in (0, 1, 2):
            r = _window3_stride2(r, axis, op)
        leaf.append(r.astype(np.float32))
    leaf_mm = np.stack(leaf, axis=-1)                             # (layers*B/2, rows_y*B/2, Gx*B/2, 4)
    del leaf
    sub_levels = _minmax_levels(leaf_mm, int(np.log2(B)) - 1)      # finest first, last = subcubes
    out["sub_mm"] = sub_mm = sub_levels[-1]                        # gradient still in uint16 steps

    # A constant subcube (every vertex the same density, zero gradient) needs no brick: its samples
    # are its density, which the BONO leaf holds.
    uniform = (sub_mm[..., 0] == sub_mm[..., 1]) & (sub_mm[..., 3] == 0)
    local = np.flatnonzero(~uniform.reshape(-1))
    zl, yl, xl = np.unravel_index(local, (layers, rows_y, grid[2]))
    out["brick_subcube"] = (((s0 + zl) * grid[1] + y0 + yl) * grid[2] + xl).astype(np.int32)
    win = (B + 1,) * 3
    out["brick_density"] = np.ascontiguousarray(
        np.lib.stride_tricks.sliding_window_view(dens_p, win)[::B, ::B, ::B][zl, yl, xl])
    out["brick_gradient"] = np.ascontiguousarray(
        np.lib.stride_tricks.sliding_window_view(grad_p, win)[::B, ::B, ::B][zl, yl, xl])
    del dens_p, grad_p

    # Subcube octrees: node min/max per brick at each depth, z-major order inside the subcube.
    out["octree_density"], out["octree_gradient"] = [], []
    for depth, lvl in enumerate(reversed(sub_levels)):
        h = 1 << depth
        g = lvl.reshape(layers, h, rows_y, h, grid[2], h, MINMAX).transpose(0, 2, 4, 1, 3, 5, 6)
        nodes = g.reshape(-1, h ** 3, MINMAX)[local]
        out["octree_density"].append(nodes[..., :2].astype(volume.dtype))
        out["octree_gradient"].append(nodes[..., 2:].astype(np.uint16))
    return out


class _Growing:
    """An array built by appending slabs' pieces, kept in blocks of _BLOCK_BYTES and joined at the end,
    each block freed as soon as it is copied. Blocks that size come from mmap and go back to the
    system when freed (small pieces would stay in the heap, and resizing zero-fills the new
    capacity), so the peak is the result plus one block, not twice the result."""

    def __init__(self):
        self.blocks, self.fill, self.n = [], 0, 0

    def append(self, piece):
        pos = 0
        while pos < piece.shape[0]:
            if not self.blocks or self.fill == self.blocks[-1].shape[0]:
                rows = max(1, _BLOCK_BYTES // max(piece[0].nbytes, 1))
                self.blocks.append(np.empty((rows,) + piece.shape[1:], piece.dtype))
                self.fill = 0
            block = self.blocks[-1]
            take = min(piece.shape[0] - pos, block.shape[0] - self.fill)
            block[self.fill:self.fill + take] = piece[pos:pos + take]
            self.fill += take
            pos += take
        self.n += piece.shape[0]
        self.template = piece

    def result(self):
        out = np.empty((self.n,) + self.template.shape[1:], self.template.dtype)
        pos = 0
        while self.blocks:
            block = self.blocks.pop(0)
            take = min(block.shape[0], self.n - pos)
            out[pos:pos + take] = block[:take]
            pos += take
            del block
        return out


_BLOCK_BYTES = 64 << 20


def _build(volume, B, progress=None, slab_budget=None):
    t_start = time.perf_counter()
    slab_budget = SLAB_BUDGET if slab_budget is None else slab_budget
    data = volume.data
    nz, ny, nx = data.shape
    grid = subcube_grid(data.shape, B)                               # subcubes per axis (z, y, x)
    unit = _gradient_unit(volume)

    vmin, vmax = histogram_density_range(volume.value_range)
    dens_edges = np.linspace(vmin, vmax, HIST_BINS[0] + 1)
    dens_lut = None
    if volume.dtype.kind in "ui":
        lo, hi = volume.value_range
        dens_lut = _histogram_bins(dens_edges, np.arange(int(lo), int(hi) + 1, dtype=np.float64))

    per_layer = B * (ny + B) * (nx + B) * _SLAB_BYTES_PER_VERTEX
    step = max(1, int(slab_budget // per_layer))
    bands = 1 if step > 1 else min(grid[1], -(-per_layer // max(int(slab_budget), 1)))
    starts = range(0, grid[0], step)
    # Counts per (density bin, gradient step), as wide as the steps seen so far: all 65536 columns
    # are 128 MiB, resident at once under transparent huge pages however few are used.
    fine_hist = np.zeros((HIST_BINS[0], 1), np.int64)
    grown = {name: _Growing() for name in ("brick_subcube", "brick_density", "brick_gradient")}
    levels = int(np.log2(B))
    octree_d, octree_g = [_Growing() for _ in range(levels)], [_Growing() for _ in range(levels)]
    sub_parts = []
    def make_slab(s0):
        return _Slab(volume, B, grid, s0, min(s0 + step, grid[0]), unit, dens_edges, dens_lut, bands)

    # Slabs are independent and numpy releases the GIL in the heavy loops, so one thread per core
    # (each holding one slab's temporaries) builds them side by side; they are appended in order.
    workers = min(PREPROCESS_THREADS, len(starts))
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    made = pool.map(make_slab, starts) if pool else map(make_slab, starts)
    for part in (progress(made, "preprocessing", len(starts)) if progress else made):
        fine_hist = _add_counts(fine_hist, part.fine_hist)
        for name, g in grown.items():
            g.append(getattr(part, name))
        for j in range(levels):
            octree_d[j].append(part.octree_density[j])
            octree_g[j].append(part.octree_gradient[j])
        sub_parts.append(part.sub_mm)
        del part
    brick_subcube, brick_density, brick_gradient = (grown[n].result() for n in
                                                    ("brick_subcube", "brick_density", "brick_gradient"))
    octree_density = [g.result() for g in octree_d]
    octree_gradient = [g.result() for g in octree_g]
    if pool:
        pool.shutdown()
    sub_mm = np.concatenate(sub_parts, axis=0)
    del sub_parts
    brick_of = np.full(grid, -1, np.int32)
    brick_of.reshape(-1)[brick_subcube] = np.arange(brick_subcube.size, dtype=np.int32)

    # The 2-D histogram over all vertices: the fine (density bin, gradient step) counts, each step
    # put in the bin np.histogram2d would give its magnitude.
    used = np.flatnonzero(fine_hist.any(axis=0))
    gmax = float(np.float32(used[-1]) * unit) if used.size else 0.0
    ghi = gmax if gmax > 0 else 1.0
    magnitudes = np.arange(GRADIENT_STEPS + 1, dtype=np.float32) * unit
    gbin = _histogram_bins(np.linspace(0.0, ghi, HIST_BINS[1] + 1), magnitudes.astype(np.float64))
    hist = np.zeros(HIST_BINS, np.int64)
    np.add.at(hist.T, gbin[used], fine_hist[:, used].T)

    # BONO tree over the subcube grid, in world gradient units.
    sub_mm[..., 2:] *= unit
    depth = int(np.ceil(np.log2(max(grid)))) if max(grid) > 1 else 0
    bono = [sub_mm]
    cur = sub_mm
    for _ in range(depth):
        cur = _minmax_levels(cur, 1)[-1]
        bono.append(cur)
    bono_levels = [np.ascontiguousarray(l, dtype=np.float32) for l in reversed(bono)]
    assert bono_levels[0].shape[:3] == (1, 1, 1)

    seconds = time.perf_counter() - t_start
    return VolumeIndex(
        subcube=B, shape=tuple(data.shape), spacing=tuple(volume.spacing), background=float(volume.background),
        dtype=volume.dtype, data_nbytes=volume.nbytes, gradient_max=gmax,
        gradient_unit=float(unit),
        value_range=tuple(volume.value_range), hist_density_range=(float(vmin), float(vmax)),
        hist_gradient_range=(0.0, float(ghi)), preprocess_seconds=seconds,
        brick_of=brick_of, brick_subcube=brick_subcube, brick_density=brick_density,
        brick_gradient=brick_gradient, octree_density=octree_density, octree_gradient=octree_gradient,
        bono_levels=bono_levels,
        histogram=hist, from_cache=False)
