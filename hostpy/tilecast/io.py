"""Reading volumes from disk: .npy, raw voxels with a JSON sidecar, and NRRD (.nrrd / .nhdr); the
other formats through their own libraries in tilecast.readers, dispatched from load.

NRRD keeps its own parser rather than pynrrd (which the tests use to write NRRD files): pynrrd reads
the whole data into memory (no memory map, so no out-of-core NRRD), decompresses gzip data without a
bound, and reads one detached data file, not NRRD's 'data file' name patterns and LIST.

Every failure a user can cause with a bad file comes out as VolumeFileError naming the file and the
problem, so the CLI can print one line and exit 2 instead of a traceback from numpy, gzip or json.
"""
from __future__ import annotations

import contextlib
import gzip
import json
import math
import os
import re
import stat
import threading
import warnings
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import VolumeDataError, VolumeFileError
from .volume import MAX_AXIS, Volume, check_spacing

SUPPORTED_SUFFIXES = (".npy", ".json", ".raw", ".raw.gz", ".nrrd", ".nhdr")
DTYPE_NAMES = ("uint8", "uint16", "int16", "float32")  # what Volume accepts
_BYTE_ORDERS = {"little": "<", "big": ">"}
_GZIP_MAGIC = b"\x1f\x8b"
_GZIP_MAX_RATIO = 1032      # deflate's limit (zlib FAQ): more declared bytes than this cannot be in the file
_CHUNK = 1 << 22
MAX_SIDECAR_BYTES = 1 << 20  # a sidecar is a few fields; anything bigger is likely the voxels themselves
_NOT_REGULAR = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))

# NRRD spells each type several ways; these are all the spellings of the four types Volume supports.
_NRRD_TYPES = {
    **dict.fromkeys(("uchar", "unsigned char", "uint8", "uint8_t"), "uint8"),
    **dict.fromkeys(("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"), "uint16"),
    **dict.fromkeys(("short", "short int", "signed short", "signed short int", "int16", "int16_t"), "int16"),
    "float": "float32",
}


class OrientationWarning(UserWarning):
    """The file's axes are oblique to its world axes: the volume is rendered in voxel space."""


# Uncompressed volumes at least this large are memory-mapped unless told otherwise: preprocessing
# reads them a slab at a time and releases the pages, so they never need to fit in memory.
MMAP_THRESHOLD = 256 << 20


def load(path, background=None, mmap=None, cache=True, series=None, level=None, range_pass=True) -> Volume:
    """Load a volume, choosing the reader by file suffix or, for a folder, by what it holds.

    Besides .npy, raw + JSON sidecar and NRRD (read here), tilecast.readers reads NIfTI, DICOM
    series (a folder; series: its SeriesInstanceUID when the folder holds several), TIFF stacks,
    MetaImage, Zarr / OME-Zarr (level: the multiscale level, default 0 = finest), HDF5
    ("FILE.h5:/dataset") and VTK .vti through each format's library (docs/formats.md).

    mmap=True maps uncompressed voxel data read-only instead of reading it, False reads it, None
    (the default) maps data of MMAP_THRESHOLD bytes or more. Gzip data cannot be mapped and is always
    read; big-endian data is copied when Volume converts it to native order.

    cache: when the index cache (preprocess.default_cache_dir) remembers the value range of exactly
    these files (path, size, mtime, ctime, inode, device unchanged), the volume takes it instead of
    a pass over the data; cache=False always passes over the data. range_pass=False makes no pass
    and leaves the range unknown (Volume's range_pass): the volume can only hand out parts of itself.
    """
    previous = getattr(_opened, "cache", False), getattr(_opened, "range_pass", True)
    _opened.cache, _opened.range_pass = bool(cache), bool(range_pass)
    try:
        with _identities_read() as identities:
            volume = _load(Path(path), background, mmap, series, level)
        # What the voxels came from, as stat saw each file before it was read: the index cache keys a
        # file-backed volume on this instead of hashing all its data again (preprocess.cache_key).
        volume.file_identity = tuple(dict.fromkeys(identities))
    finally:
        _opened.cache, _opened.range_pass = previous
    return volume


_opened = threading.local()    # files.append(identity) of each file check_file passes in a recording


@contextlib.contextmanager
def _identities_read():
    """The file_identity of every file check_file passes inside the block; an enclosing recording
    gets them too."""
    enclosing = getattr(_opened, "files", None)
    _opened.files = identities = []
    try:
        yield identities
    finally:
        _opened.files = enclosing
        if enclosing is not None:
            enclosing.extend(identities)


@contextlib.contextmanager
def files_read():
    """A list that collects the resolved path of every file check_file passes inside the block (a
    volume's files through load, a TF's JSON and table file through TransferFunction.from_json):
    what an output must not overwrite."""
    paths = []
    with _identities_read() as identities:
        try:
            yield paths
        finally:
            paths.extend(dict.fromkeys(identity[0] for identity in identities))


def file_identity(path, st):
    """(resolved path, size, mtime_ns, ctime_ns, inode, device): any write to the file, or setting its
    mtime back, changes the ctime, so a changed identity is what says the content may have changed."""
    return (os.path.realpath(path), int(st.st_size), int(st.st_mtime_ns), int(st.st_ctime_ns),
            int(st.st_ino), int(st.st_dev))


# What io.load says of the formats it reads itself (Volume.format; the readers' own: readers.Read).
_AS_STORED = "voxel space as stored: data[z, y, x], x fastest"
_OWN_FORMATS = {"npy": ("NumPy .npy", "numpy"), "raw": ("raw voxels + JSON sidecar", "tilecast.io"),
                "nrrd": ("NRRD", "tilecast.io (own NRRD parser)")}


def _load(path, background, mmap, series=None, level=None):
    from . import readers
    if readers.find(path) is not None:
        got = readers.read(path, mmap=mmap, series=series, level=level)
        if not got.cacheable:       # the files checked do not cover all the voxels: no identity, no range
            _opened.cache = False
        volume = _volume(got.data, got.spacing, background, got.name, path)
        volume.format = {"format": got.format, "reader": got.reader, "orientation": got.orientation}
        if not got.cacheable:
            _opened.files.clear()
        return volume
    if series is not None or level is not None:
        raise VolumeFileError(f"{path}: --series applies to DICOM folders and --level to OME-Zarr stores only")
    volume = _load_own(path, background, mmap)
    kind = "npy" if path.name.lower().endswith(".npy") else "nrrd" if path.name.lower().endswith((".nrrd", ".nhdr")) else "raw"
    volume.format = {"format": _OWN_FORMATS[kind][0], "reader": _OWN_FORMATS[kind][1], "orientation": _AS_STORED}
    return volume


def _load_own(path, background, mmap):
    lower = path.name.lower()
    # Check the file before the suffix so that a typo in the name reports "not found", which is the
    # more likely mistake than an unsupported format.
    check_file(path, "volume file")
    if lower.endswith(".npy"):
        return _volume(_load_npy(path, mmap), (1.0, 1.0, 1.0), background, path.stem, path)
    if lower.endswith(".json"):
        return _load_sidecar(path, None, background, mmap, path)
    if lower.endswith((".raw", ".raw.gz")):
        stem = path.name[: -len(".raw.gz")] if lower.endswith(".raw.gz") else path.name[: -len(".raw")]
        sidecar = path.with_name(stem + ".json")
        if not sidecar.exists():
            raise VolumeFileError(
                f"{path}: raw voxel file has no JSON sidecar; expected {sidecar} with shape_zyx and dtype "
                "(or call tilecast.io.load_raw with the shape and dtype)")
        return _load_sidecar(sidecar, path, background, mmap, path)
    if lower.endswith((".nrrd", ".nhdr")):
        return _load_nrrd(path, background, mmap)
    suffix = "".join(path.suffixes) or "(none)"
    from .readers import SUFFIXES
    raise VolumeFileError(f"{path}: unsupported volume file suffix {suffix!r}; supported: "
                          + ", ".join(SUPPORTED_SUFFIXES + tuple(SUFFIXES)) + ", or a DICOM, TIFF or Zarr folder")


def load_raw(path, shape_zyx, dtype, spacing=(1.0, 1.0, 1.0), byte_order="little", background=None,
             mmap=None, name=None) -> Volume:
    """Load header-less C-order voxels (x fastest); gzip-compressed if the name ends in .gz."""
    path = Path(path)
    where = f"{path} (load_raw)"
    shape = _check_shape(shape_zyx, where)
    try:
        dtype_name = np.dtype(dtype).name
    except TypeError:
        dtype_name = str(dtype)
    dtype = _voxel_dtype(dtype_name, byte_order, where)
    spacing = check_spacing(spacing, where, "spacing", VolumeFileError)
    data = _read_voxels([path], shape, dtype, _is_gz(path), mmap)
    return _volume(data, spacing, background, name or path.name.split(".")[0], path)


# ---------------------------------------------------------------- helpers shared by all formats

def _volume(data, spacing, background, name, source):
    # Volume compares dtypes including byte order, so convert first (this copies a big-endian memmap
    # into memory). Volume itself rejects bad dims, dtypes, NaNs and spacings; its messages name the
    # volume, so add the file.
    if isinstance(data, np.ndarray) and not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    known = None
    files = getattr(_opened, "files", None)
    if files and getattr(_opened, "cache", False) and len(data.shape) == 3:
        from .preprocess import known_value_range
        known = known_value_range(tuple(dict.fromkeys(files)), data.shape, data.dtype)
    try:
        return Volume(data, spacing=spacing, background=background, name=name, source=str(source),
                      known_range=known, range_pass=getattr(_opened, "range_pass", True))
    except VolumeDataError as e:
        raise VolumeDataError(f"{source}: {e}") from None


def check_file(path, role, named_by=None, error=VolumeFileError):
    """Fail early with the file's name rather than deep inside numpy or gzip; returns the size.

    Anything but a regular file (through symlinks) is refused before it is opened: opening a FIFO
    blocks until some writer comes, and a device or socket never ends. Every file tilecast reads
    (volumes, sidecars, data files, transfer functions and their tables) passes here first."""
    where = f" (named by {named_by})" if named_by else ""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: {role} not found{where}") from None
    except (OSError, ValueError) as e:  # ValueError: a NUL byte in the name
        raise error(f"{path}: cannot access {role}{where}: {getattr(e, 'strerror', None) or e}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = next((k for is_kind, k in _NOT_REGULAR if is_kind(st.st_mode)), "of an unknown kind")
        raise error(f"{path}: {role} is {kind}, not a regular file{where}")
    try:
        with open(path, "rb"):
            pass
    except PermissionError:
        raise error(f"{path}: permission denied reading {role}{where}") from None
    except OSError as e:
        raise error(f"{path}: cannot open {role}{where}: {e.strerror or e}") from None
    if st.st_size == 0:
        raise error(f"{path}: {role} is empty (0 bytes){where}")
    files = getattr(_opened, "files", None)
    if files is not None:
        files.append(file_identity(path, st))
    return st.st_size


def read_json(path, role, error=VolumeFileError, max_bytes=None):
    """The parsed JSON of a sidecar or transfer function file, with `error` naming the file for
    everything that can go wrong: not a regular file, too big, not UTF-8, invalid or too deeply nested."""
    check_file(path, role, error=error)
    try:
        with open(path, "rb") as f:
            raw = f.read() if max_bytes is None else f.read(max_bytes + 1)
    except OSError as e:
        raise error(f"{path}: read failed ({e.strerror or e})") from None
    if max_bytes is not None and len(raw) > max_bytes:
        raise error(f"{path}: {role} is larger than {max_bytes} bytes; is it the voxel data?")
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise error(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON for tilecast: nested too deeply") from None
    except ValueError as e:  # an integer of more digits than Python converts (sys.int_info)
        raise error(f"{path}: not valid JSON for tilecast: {e}") from None


def _is_gz(path):
    return path.name.lower().endswith(".gz")


def _check_shape(value, where, field="field 'shape_zyx'", axes="[nz, ny, nx]"):
    """Three voxel counts in 1..MAX_AXIS, in the order the file gives them (`axes`)."""
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in value)):
        raise VolumeFileError(f"{where}: {field} must be 3 integers {axes}, got {value!r}")
    if not all(0 < n <= MAX_AXIS for n in value):
        raise VolumeFileError(f"{where}: {field} must be positive and at most {MAX_AXIS} "
                              f"(voxels per axis), got {[int(n) for n in value]}")
    return tuple(int(n) for n in value)


def _voxel_dtype(dtype_name, byte_order, where, order_field="byte_order"):
    if dtype_name not in DTYPE_NAMES:
        raise VolumeFileError(f"{where}: unknown dtype {dtype_name!r} in field 'dtype'; supported: "
                              + ", ".join(DTYPE_NAMES))
    if byte_order not in _BYTE_ORDERS:
        raise VolumeFileError(f"{where}: field '{order_field}' must be 'little' or 'big', got {byte_order!r}")
    return np.dtype(dtype_name).newbyteorder(_BYTE_ORDERS[byte_order])


def _load_npy(path, mmap):
    # Check the magic ourselves: for anything else np.load guesses "pickle" and its message misleads.
    head = _peek(path, 0, 6)
    if head != b"\x93NUMPY":
        hint = " (it looks like an .npz archive)" if head.startswith(b"PK") else ""
        raise VolumeFileError(f"{path}: not a .npy file: it does not start with the .npy magic \\x93NUMPY{hint}")
    try:
        if mmap is None:
            mmap = path.stat().st_size >= MMAP_THRESHOLD
        data = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except Exception as e:  # a damaged header makes numpy raise SyntaxError, TokenError, TypeError, ...
        raise VolumeFileError(f"{path}: not a readable .npy array ({type(e).__name__}: {e})") from None
    return data


def _read_voxels(paths, shape, dtype, gzipped, mmap=False, offset=0, skip=0, named_by=None):
    """Read C-order voxels stored back to back in `paths` (NRRD may split them over several files).

    paths: a sequence, walked twice (check every file, then read), so NRRD's name patterns can pass
    a lazy one. offset: where the data starts in the first file (after an attached NRRD header).
    skip: NRRD 'byte skip' at the start of each file's data; -1 means the data is the file's last bytes.
    Never reads more than the declared size plus one byte, however big a file or gzip stream is.
    """
    need = math.prod(shape) * dtype.itemsize
    label = str(paths[0]) if len(paths) == 1 else f"{paths[0]} .. {paths[-1]} ({len(paths)} files)"
    have = 0  # bytes of data after each file's start (compressed ones for gzip)
    for i, p in enumerate(paths):
        size, start = check_file(p, "data file", named_by), offset if i == 0 else 0
        head = _peek(p, start)
        if gzipped and head != _GZIP_MAGIC:
            raise VolumeFileError(f"{p}: should be gzip-compressed but does not start with the gzip "
                                  f"magic bytes 1f 8b (starts with {head.hex(' ') or 'nothing'})")
        if not gzipped and start + max(skip, 0) > size:
            raise VolumeFileError(f"{p}: byte skip {skip} goes past the end of its {size - start} bytes of data")
        have += size - start - (0 if gzipped else max(skip, 0))
    if gzipped and need + max(skip, 0) * len(paths) > _GZIP_MAX_RATIO * have:
        raise VolumeFileError(f"{label}: {have} bytes of gzip data cannot hold the {need} bytes that shape_zyx "
                              f"{shape} of {dtype.name} needs (gzip expands at most {_GZIP_MAX_RATIO}x)")

    def data_start(i):
        """Where file i's bytes start: its compressed stream for gzip, else its voxels (the last
        `need` bytes of the single file for skip -1)."""
        if skip == -1:
            return offset + have - need
        return (offset if i == 0 else 0) + (0 if gzipped else skip)

    if not gzipped:
        # Uncompressed sizes are known up front, so check them before reading anything.
        if skip == -1 and have < need:
            raise VolumeFileError(f"{label}: holds {have} bytes of voxel data, expected at least {need} "
                                  f"bytes for shape_zyx {shape} of {dtype.name}")
        if skip != -1 and have != need:
            raise _size_error(label, "holds", have, need, shape, dtype, _peek(paths[0], data_start(0)))
        if mmap is None:
            mmap = need >= MMAP_THRESHOLD
        if mmap and len(paths) == 1:
            try:
                return np.memmap(paths[0], dtype=dtype, mode="r", offset=data_start(0), shape=shape)
            except (OSError, ValueError) as e:
                raise VolumeFileError(f"{paths[0]}: cannot memory-map voxel data ({e})") from None

    # Read into one preallocated array: no second copy of a large volume, and the result is writable.
    out = np.empty(shape, dtype)
    buf = out.reshape(-1).view(np.uint8)
    pos = 0
    verb = "decompresses to" if gzipped else "holds"
    for i, p in enumerate(paths):
        try:
            with open(p, "rb") as f:
                f.seek(data_start(i))
                stream = gzip.GzipFile(fileobj=f, mode="rb") if gzipped else f
                if gzipped:
                    _discard(stream, skip)  # NRRD byte skip counts decompressed bytes
                n, more = _fill(stream, buf[pos:])
        except (EOFError, zlib.error, OSError) as e:
            problem = "corrupt or truncated gzip data" if gzipped else "read failed"
            raise VolumeFileError(f"{p}: {problem} ({e})") from None
        pos += n
        if more:
            raise VolumeFileError(f"{label}: {verb} more than the {need} bytes of voxel data that shape_zyx "
                                  f"{shape} of {dtype.name} needs")
    if pos != need:
        raise _size_error(label, verb, pos, need, shape, dtype, b"")
    return out


def _peek(path, start, n=2):
    try:
        with open(path, "rb") as f:
            f.seek(start)
            return f.read(n)
    except OSError as e:
        raise VolumeFileError(f"{path}: read failed ({e.strerror or e})") from None


def _fill(stream, buf):
    """Fill buf from the stream; returns (bytes put in buf, whether the stream holds more). Reads at most
    one byte beyond buf, so a small file cannot expand into a huge read (a gzip bomb)."""
    n = 0
    while n < len(buf):
        got = stream.readinto(buf[n:n + _CHUNK])
        if not got:
            return n, False
        n += got
    return n, bool(stream.read(1))


def _discard(stream, n):
    while n > 0 and (chunk := stream.read(min(n, _CHUNK))):
        n -= len(chunk)


def _size_error(label, verb, have, need, shape, dtype, head):
    hint = " (the data looks gzip-compressed: name the file .gz)" if head == _GZIP_MAGIC else ""
    return VolumeFileError(f"{label}: {verb} {have} bytes of voxel data, expected {need} bytes for "
                           f"shape_zyx {shape} of {dtype.name}{hint}")


# ---------------------------------------------------------------- raw + JSON sidecar

_REQUIRED = object()


def _json_field(meta, key, kind, where, default=_REQUIRED):
    if key not in meta:
        if default is _REQUIRED:
            raise VolumeFileError(f"{where}: missing required field '{key}'")
        return default
    value = meta[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        kind_name = {str: "string", list: "list"}[kind]
        raise VolumeFileError(f"{where}: field '{key}' must be a {kind_name}, got {value!r}")
    return value


def _load_sidecar(json_path, data_path, background, mmap, source):
    """Load raw voxels described by a JSON sidecar; data_path overrides the sidecar's data file."""
    meta = read_json(json_path, "JSON sidecar", max_bytes=MAX_SIDECAR_BYTES)
    if not isinstance(meta, dict):
        raise VolumeFileError(f"{json_path}: top level must be a JSON object, got {type(meta).__name__}")

    shape = _check_shape(_json_field(meta, "shape_zyx", list, json_path), json_path)
    dtype_name = _json_field(meta, "dtype", str, json_path)
    byte_order = _json_field(meta, "byte_order", str, json_path, "little")
    dtype = _voxel_dtype(dtype_name, byte_order, json_path)
    spacing = _json_field(meta, "spacing_zyx", list, json_path, [1.0, 1.0, 1.0])
    if len(spacing) != 3 or not all(isinstance(s, (int, float)) and not isinstance(s, bool) for s in spacing):
        raise VolumeFileError(f"{json_path}: field 'spacing_zyx' must be 3 numbers [sz, sy, sx], got {spacing!r}")
    spacing = check_spacing(spacing, json_path, "field 'spacing_zyx'", VolumeFileError)
    name = _json_field(meta, "name", str, json_path, json_path.stem)

    named_by = None
    if data_path is None:
        data_file = _json_field(meta, "data_file", str, json_path, None)
        if data_file is not None:
            if not data_file.strip():
                raise VolumeFileError(f"{json_path}: field 'data_file' is empty; name the data file or leave the "
                                      f"field out (then NAME.raw.gz or NAME.raw beside the sidecar is read)")
            data_path, named_by = json_path.parent / data_file, f"field 'data_file' in {json_path}"
        else:
            candidates = [json_path.with_suffix(".raw.gz"), json_path.with_suffix(".raw")]
            # lexists: a broken link or a link loop is named by check_file, not reported as missing
            data_path = next((c for c in candidates if os.path.lexists(c)), None)
            if data_path is None:
                raise VolumeFileError(f"{json_path}: data file not found: looked for {candidates[0]} and "
                                      f"{candidates[1]} (or set field 'data_file')")
    data = _read_voxels([data_path], shape, dtype, _is_gz(data_path), mmap, named_by=named_by)
    return _volume(data, spacing, background, name, source)


# ---------------------------------------------------------------- NRRD

def _read_nrrd_header(path):
    """Return (fields, offset); field names lower-case without spaces, since NRRD readers accept both
    'byte skip' and 'byteskip'. offset: where attached data starts, or for 'data file: LIST' where
    the file names start (they are read later, no more than the sizes call for)."""
    fields = {}
    try:
        with open(path, "rb") as f:
            magic = f.readline(64)
            if not magic.startswith(b"NRRD000"):
                raise VolumeFileError(f"{path}: not a NRRD file: first line must be NRRD000x, got {magic[:16]!r}")
            lineno = 1
            while True:
                raw = f.readline(1 << 16)
                lineno += 1
                if not raw or raw in (b"\n", b"\r\n"):  # blank line: attached data follows
                    break
                if not raw.endswith(b"\n") and len(raw) == 1 << 16:
                    raise VolumeFileError(f"{path}: NRRD header line {lineno} is too long (binary data?)")
                line = raw.decode("latin-1").rstrip("\r\n")
                field_at, keyval_at = line.find(": "), line.find(":=")
                if line.startswith("#") or (keyval_at != -1 and (field_at == -1 or keyval_at < field_at)):
                    continue  # comments and free-form key:=value metadata
                if field_at == -1:
                    raise VolumeFileError(f"{path}: malformed NRRD header line {lineno}: {line[:60]!r}")
                key, value = line[:field_at].strip().lower().replace(" ", ""), line[field_at + 2:].strip()
                fields[key] = value
                if key == "datafile" and value.split()[:1] == ["LIST"]:
                    break  # the rest of the header names the data files, one a line
            return fields, f.tell()
    except OSError as e:
        raise VolumeFileError(f"{path}: read failed ({e.strerror or e})") from None


def _nrrd_numbers(fields, key, label, path, kind, count=3):
    value = _nrrd_required(fields, key, label, path)
    try:
        numbers = [kind(v) for v in value.split()]
    except ValueError:
        numbers = []
    if len(numbers) != count:
        what = "integer" if kind is int else "number"
        raise VolumeFileError(f"{path}: NRRD field '{label}' must be {count} {what}{'s' * (count > 1)}, "
                              f"got {value!r}")
    return numbers


def _nrrd_required(fields, key, label, path):
    if key not in fields:
        raise VolumeFileError(f"{path}: NRRD header lacks required field '{label}'")
    return fields[key]


# The world spaces the NRRD format defines (its `space` field); tilecast renders voxel space as
# stored, so the field only has to be one of them.
NRRD_SPACES = ("right-anterior-superior", "ras", "left-anterior-superior", "las", "left-posterior-superior", "lps",
               "right-anterior-superior-time", "rast", "left-anterior-superior-time", "last",
               "left-posterior-superior-time", "lpst", "scanner-xyz", "scanner-xyz-time", "3d-right-handed",
               "3d-left-handed", "3d-right-handed-time", "3d-left-handed-time")


def _nrrd_spacing_xyz(fields, path):
    if "space" in fields and fields["space"].strip().lower() not in NRRD_SPACES:
        raise VolumeFileError(f"{path}: NRRD field 'space' is {fields['space'].strip()!r}, not one of NRRD's spaces "
                              f"(RAS, LAS, LPS, scanner-xyz, 3D-right-handed, ...)")
    if "spacedirections" in fields:
        value = fields["spacedirections"]
        vectors = re.findall(r"\(([^)]*)\)", value)
        try:
            norms = [math.hypot(*(float(c) for c in v.split(","))) for v in vectors]
        except ValueError:
            norms = []
        if len(norms) != 3:
            raise VolumeFileError(f"{path}: NRRD field 'space directions' must be 3 vectors, got {value!r}")
        spacing = check_spacing(norms, path, "NRRD field 'space directions' (vector lengths)", VolumeFileError)
        # NRRD volumes stay as stored (axis-aligned directions are not reoriented), but an oblique
        # one is said to be rendered in voxel space (docs/formats.md).
        if any(max(abs(float(c)) for c in v.split(",")) < (1 - 1e-6) * n for v, n in zip(vectors, norms)):
            warnings.warn(f"{path}: NRRD 'space directions' are oblique to the world axes; rendering in voxel "
                          "space", OrientationWarning, stacklevel=2)
        return spacing
    if "spacings" in fields:
        # NaN means "spacing not known" in NRRD: all three unknown is unit spacing (as with no field),
        # but unit spacing beside real ones would stretch that axis by a guess, so that is refused.
        values = _nrrd_numbers(fields, "spacings", "spacings", path, float)
        if all(math.isnan(s) for s in values):
            return [1.0, 1.0, 1.0]
        if any(math.isnan(s) for s in values):
            raise VolumeFileError(f"{path}: NRRD field 'spacings' {values} is NaN (unknown) on some axes only; "
                                  "give all three spacings")
        return check_spacing(values, path, "NRRD field 'spacings'", VolumeFileError)
    return [1.0, 1.0, 1.0]


# One printf integer conversion (NRRD's name patterns), at most 3 digits of width: "%0999999999d"
# would make a gigabyte of one name.
_NRRD_NAME_FORMAT = re.compile(r"(?:[^%]|%%)*%[-+ #0]*\d{0,3}(?:\.\d{0,3})?[diouxX](?:[^%]|%%)*")


class _NamePattern(Sequence):
    """The files of 'data file: FORMAT MIN MAX STEP', formatted when asked for, not all up front."""

    def __init__(self, folder, fmt, numbers):
        self.folder, self.fmt, self.numbers = folder, fmt, numbers

    def __len__(self):
        return len(self.numbers)

    def __getitem__(self, i):
        return self.folder / (self.fmt % self.numbers[i])


def _nrrd_data_files(header, value, list_at, sizes_xyz):
    """The detached data file(s): one name, 'FORMAT MIN MAX STEP [SUBDIM]', or 'LIST [SUBDIM]' with one
    name a line after the header (from list_at). Each file holds SUBDIM axes (default: all but the
    slowest), so the number of files must be the product of the other sizes: that bounds what a short
    header can ask for, and names are made only as they are checked and read."""
    parts = value.split()
    is_list = list_at is not None
    if not is_list and not ("%" in value and len(parts) in (4, 5)):
        return [header.parent / value]
    what = f"NRRD 'data file' {value!r}"
    extra = parts[1:] if is_list else parts[4:]
    try:
        subdim = int(extra[0]) if extra else len(sizes_xyz) - 1
    except ValueError:
        subdim = None
    if len(extra) > 1 or subdim not in range(1, len(sizes_xyz) + 1):
        raise VolumeFileError(f"{header}: {what}: the number of axes per file must be 1 to {len(sizes_xyz)}")
    expected = math.prod(sizes_xyz[subdim:])
    need = (f"field 'sizes' {' '.join(map(str, sizes_xyz))} with {subdim} axes per file needs "
            f"{expected} file{'s' * (expected != 1)}")
    if is_list:
        names = _nrrd_list_names(header, list_at, expected + 1)
        if len(names) != expected:
            count = len(names) if len(names) <= expected else f"more than {expected}"
            raise VolumeFileError(f"{header}: {what} names {count} files, but {need}")
        return [header.parent / n for n in names]
    fmt = parts[0]
    try:
        lo, hi, step = (int(n) for n in parts[1:4])
    except ValueError:
        raise VolumeFileError(f"{header}: {what}: MIN MAX STEP must be integers") from None
    if not _NRRD_NAME_FORMAT.fullmatch(fmt):
        raise VolumeFileError(f"{header}: {what}: the name format must hold one integer conversion "
                              "such as %03d (at most 3 digits of width)")
    if step == 0 or (hi - lo) * step < 0:
        raise VolumeFileError(f"{header}: {what} names no files (STEP {step} does not lead from {lo} to {hi})")
    count = abs(hi - lo) // abs(step) + 1  # arithmetic, not len(range): that overflows past 2**63
    if count != expected:
        raise VolumeFileError(f"{header}: {what} names {count} files, but {need}")
    return _NamePattern(header.parent, fmt, range(lo, hi + (1 if step > 0 else -1), step))


def _nrrd_list_names(header, at, limit):
    """Up to `limit` names from the lines after 'data file: LIST' (to a blank line or the end)."""
    names = []
    try:
        with open(header, "rb") as f:
            f.seek(at)
            while len(names) < limit:
                raw = f.readline(1 << 16)
                if not raw or raw in (b"\n", b"\r\n"):
                    break
                if name := raw.decode("latin-1").strip():
                    names.append(name)
    except OSError as e:
        raise VolumeFileError(f"{header}: read failed ({e.strerror or e})") from None
    return names


def _load_nrrd(path, background, mmap):
    fields, offset = _read_nrrd_header(path)
    type_name = _nrrd_required(fields, "type", "type", path)
    dtype_name = _NRRD_TYPES.get(type_name.lower())
    if dtype_name is None:
        raise VolumeFileError(f"{path}: NRRD type {type_name!r} is not supported; supported: unsigned char, "
                              "unsigned short, short, float")
    dimension = _nrrd_numbers(fields, "dimension", "dimension", path, int, 1)[0]
    if dimension != 3:
        raise VolumeFileError(f"{path}: NRRD dimension must be 3, got {dimension}")
    sizes_xyz = _check_shape(_nrrd_numbers(fields, "sizes", "sizes", path, int), path, "NRRD field 'sizes'", "[nx, ny, nz]")
    shape = sizes_xyz[::-1]
    encoding = _nrrd_required(fields, "encoding", "encoding", path).lower()
    if encoding not in ("raw", "gzip", "gz"):
        raise VolumeFileError(f"{path}: NRRD encoding {encoding!r} is not supported; supported: raw, gzip")
    gzipped = encoding != "raw"
    endian = fields.get("endian", "little").lower()
    if np.dtype(dtype_name).itemsize > 1 and "endian" not in fields:
        raise VolumeFileError(f"{path}: NRRD header lacks required field 'endian' (type {type_name!r} has "
                              "more than one byte)")
    dtype = _voxel_dtype(dtype_name, endian, path, order_field="endian")
    sx, sy, sz = _nrrd_spacing_xyz(fields, path)

    skip = _nrrd_numbers(fields, "byteskip", "byte skip", path, int, 1)[0] if "byteskip" in fields else 0
    if skip < -1 or (skip == -1 and gzipped):
        raise VolumeFileError(f"{path}: NRRD byte skip {skip} is not supported with encoding {encoding!r}")
    line_skip = _nrrd_numbers(fields, "lineskip", "line skip", path, int, 1)[0] if "lineskip" in fields else 0
    if line_skip != 0:
        raise VolumeFileError(f"{path}: NRRD line skip {line_skip} is not supported (only 0)")

    if "datafile" in fields:
        is_list = fields["datafile"].split()[:1] == ["LIST"]
        data_paths = _nrrd_data_files(path, fields["datafile"], offset if is_list else None, sizes_xyz)
        offset = 0
        if skip == -1 and len(data_paths) > 1:
            raise VolumeFileError(f"{path}: NRRD byte skip -1 needs a single data file")
    elif path.name.lower().endswith(".nhdr"):
        raise VolumeFileError(f"{path}: detached NRRD header lacks required field 'data file'")
    else:
        data_paths = [path]
    data = _read_voxels(data_paths, shape, dtype, gzipped, mmap, offset, skip,
                        named_by=f"'data file' in {path}" if "datafile" in fields else None)
    return _volume(data, (sz, sy, sx), background, path.name.split(".")[0], path)
