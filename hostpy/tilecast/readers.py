"""Volume formats read through each format's own library (docs/formats.md): NIfTI (nibabel), DICOM
series (pydicom), TIFF stacks (tifffile), MetaImage (SimpleITK), Zarr / OME-Zarr (zarr), HDF5
(h5py) and VTK .vti (vtk). Each library is an optional extra; a missing one is named in the error.

A reader returns a Read: the voxels as data[z, y, x] (an array, or for Zarr and HDF5 a slab source
that preprocessing reads a slab of z slices at a time, slabs.py), the spacing (sz, sy, sx) and what
the file was. io.load makes the Volume; every failure is a VolumeFileError naming the file.
"""
from __future__ import annotations

import importlib
import math
import re
import reprlib
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import VolumeFileError
from .io import MMAP_THRESHOLD, SUPPORTED_SUFFIXES as OWN_SUFFIXES, OrientationWarning, check_file
from .slabs import SlabView, cast, rows_per_slab
from .volume import SUPPORTED_DTYPES, check_spacing


@dataclass
class Read:
    data: object                    # data[z, y, x]: an ndarray or a slab source
    spacing: tuple                  # (sz, sy, sx)
    format: str
    reader: str
    orientation: str
    name: str
    cacheable: bool = True          # False: the files' identity does not cover all the voxels' files


# suffix -> (reader function name, library, extra); folders are told apart by their contents (_folder).
SUFFIXES = {
    ".nii": ("nifti", "nibabel", "nifti"), ".nii.gz": ("nifti", "nibabel", "nifti"),
    ".tif": ("tiff", "tifffile", "tiff"), ".tiff": ("tiff", "tifffile", "tiff"),
    ".mha": ("metaimage", "SimpleITK", "metaimage"), ".mhd": ("metaimage", "SimpleITK", "metaimage"),
    ".h5": ("hdf5", "h5py", "hdf5"), ".hdf5": ("hdf5", "h5py", "hdf5"), ".hdf": ("hdf5", "h5py", "hdf5"),
    ".zarr": ("zarr", "zarr", "zarr"), ".vti": ("vti", "vtk", "vtk"), ".dcm": ("dicom", "pydicom", "dicom"),
}
_HDF5_PATH = re.compile(r"^(?P<file>.+\.(?:h5|hdf5|hdf)):(?P<dataset>/.*)$", re.IGNORECASE)
_TIFF_SUFFIXES = (".tif", ".tiff")
# Files a DICOM folder often holds beside its slices; any other file that is not DICOM is an error.
_NOT_SLICES = (".txt", ".json", ".xml", ".md", ".html", ".pdf", ".jpg", ".jpeg", ".png", ".csv", ".ini")


def suffix_of(path):
    lower = Path(path).name.lower()
    return next((s for s in sorted(SUFFIXES, key=len, reverse=True) if lower.endswith(s)), None)


def find(path):
    """(reader, target path, dataset) for a path a reader here handles, else None (io's own formats)."""
    m = _HDF5_PATH.match(str(path))
    if m and not Path(path).exists():
        return "hdf5", Path(m["file"]), m["dataset"]
    if Path(path).is_dir() and not Path(path).name.lower().endswith(OWN_SUFFIXES):
        return _folder(Path(path)), Path(path), None
    s = suffix_of(path)
    return (SUFFIXES[s][0], Path(path), None) if s else None


def read(path, mmap=None, series=None, level=None):
    """The Read of a path that find() accepted."""
    kind, target, dataset = find(path)
    if series is not None and kind != "dicom":
        raise VolumeFileError(f"{path}: --series applies to DICOM folders only")
    if level is not None and kind != "zarr":
        raise VolumeFileError(f"{path}: --level applies to OME-Zarr stores only")
    fn = globals()[f"_read_{kind}"]
    return fn(target, mmap=mmap, series=series, level=level, dataset=dataset)


def _need(module, path, extra):
    """Import a format's library, or say which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        lib = {"SimpleITK": "SimpleITK"}.get(module, module.split(".")[0])
        raise VolumeFileError(f'reading {path} needs {lib}: pip install "tilecast[{extra}]"') from None


def _version(mod):
    return f"{mod.__name__.split('.')[0]} {getattr(mod, '__version__', '') or ''}".strip()


def _folder(path):
    """Which reader a folder is for: Zarr (its metadata files), else TIFF slices or DICOM files."""
    names = [p.name for p in path.iterdir()]
    if any(n in (".zarray", ".zgroup", "zarr.json") for n in names) or path.name.lower().endswith(".zarr"):
        return "zarr"
    files = [p for p in path.iterdir() if p.is_file() and not p.name.startswith(".")
             and p.suffix.lower() not in _NOT_SLICES]
    if files and all(p.name.lower().endswith(_TIFF_SUFFIXES) for p in files):
        return "tiff"
    if not files:
        raise VolumeFileError(f"{path}: folder holds no files (expected a DICOM series, TIFF slices or a Zarr store)")
    return "dicom"


def _check_folder(path, role):
    if not path.exists():
        raise VolumeFileError(f"{path}: {role} not found")
    if not path.is_dir():
        raise VolumeFileError(f"{path}: {role} is not a folder")


# ---------------------------------------------------------------- values and orientation

def fit_dtype(arr, where):
    """arr in a dtype Volume takes: supported ones unchanged; other integers in the smallest of uint8,
    uint16, int16 that holds their values, else float32; float16 / float64 as float32."""
    arr = np.asarray(arr)
    dt = arr.dtype
    if dt in SUPPORTED_DTYPES and dt.isnative:
        return arr
    if dt in SUPPORTED_DTYPES:
        return arr.astype(dt.newbyteorder("="))
    if dt.kind == "b":
        return arr.astype(np.uint8)
    if dt.kind in "ui":
        lo, hi = (int(arr.min()), int(arr.max())) if arr.size else (0, 0)
        for t in (np.uint8, np.uint16, np.int16):
            if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max:
                return arr.astype(t)
        return arr.astype(np.float32)
    if dt.kind == "f":
        big = float(np.nanmax(np.abs(arr), initial=0.0)) if arr.size else 0.0
        if big > np.finfo(np.float32).max:
            raise VolumeFileError(f"{where}: values reach {big:g}, beyond float32; rescale the data")
        return arr.astype(np.float32)
    raise VolumeFileError(f"{where}: voxel type {dt} is not supported (supported: integers and real floats)")


def fit_source_dtype(src, where):
    """A slab source in a dtype Volume takes, converted a slab at a time, decided from the dtype alone
    (no pass over the data): int8 as int16, wider integers and other floats as float32."""
    dt = np.dtype(src.dtype)
    if dt.newbyteorder("=") in SUPPORTED_DTYPES:
        return cast(src, dt.newbyteorder("="))
    if dt.kind == "b":
        return cast(src, np.uint8)
    if dt == np.int8:
        return cast(src, np.int16)
    if dt.kind in "uif":
        return cast(src, np.float32)
    raise VolumeFileError(f"{where}: voxel type {dt} is not supported (supported: integers and real floats)")


def rescale(raw, slope, inter, where):
    """raw * slope + intercept (NIfTI scl_*, DICOM Rescale*); slope and inter are scalars or one per
    z slice. Integers stay integers (uint8, uint16 or int16) when slope and intercept are whole and
    the values fit; otherwise float32, computed in float64 a slab at a time."""
    slope = np.broadcast_to(np.asarray(slope, np.float64), (raw.shape[0],))
    inter = np.broadcast_to(np.asarray(inter, np.float64), (raw.shape[0],))
    if not (np.isfinite(slope).all() and np.isfinite(inter).all()) or (slope == 0).any():
        raise VolumeFileError(f"{where}: unusable rescale slope {slope[0]:g} / intercept {inter[0]:g}")
    if (slope == 1).all() and (inter == 0).all():
        return fit_dtype(raw, where)
    if raw.dtype.kind in "uib" and (slope == np.round(slope)).all() and (inter == np.round(inter)).all():
        zmin = raw.reshape(raw.shape[0], -1).min(axis=1).astype(np.float64)
        zmax = raw.reshape(raw.shape[0], -1).max(axis=1).astype(np.float64)
        ends = np.concatenate([zmin * slope + inter, zmax * slope + inter])
        lo, hi = ends.min(), ends.max()
        for t in (np.uint8, np.uint16, np.int16):
            if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max:
                s, i = slope.astype(np.int64)[:, None, None], inter.astype(np.int64)[:, None, None]
                return (raw.astype(np.int64) * s + i).astype(t)
    out = np.empty(raw.shape, np.float32)
    step = rows_per_slab(out)
    for z0 in range(0, raw.shape[0], step):
        z1 = z0 + step
        out[z0:z1] = raw[z0:z1].astype(np.float64) * slope[z0:z1, None, None] + inter[z0:z1, None, None]
    return out


_ALIGNED = 1e-6      # |cos| of an axis to its world axis at least 1 - this: not oblique


def orient(data, spacing_xyz, directions, world, where):
    """data[z, y, x] with the file's voxel axes x, y, z pointing along directions[:, 0..2] (unit
    columns in world coordinates named by `world`, e.g. "RAS" or "LPS"): when every axis lies along a
    world axis, transposed and flipped so that x, y, z run along world +1st, +2nd, +3rd axis; an
    oblique volume stays in voxel space, with an OrientationWarning. Returns (data, spacing_zyx, text)."""
    d = np.asarray(directions, np.float64)
    d = d / np.linalg.norm(d, axis=0)
    target = np.abs(d).argmax(axis=0)                          # world axis of each voxel axis x, y, z
    cos = np.abs(d[target, [0, 1, 2]])
    if (cos < 1 - _ALIGNED).any() or len(set(target.tolist())) != 3:
        angle = math.degrees(math.acos(min(1.0, float(cos.min()))))
        warnings.warn(f"{where}: the volume's axes are oblique to {world} (up to {angle:.2g} degrees); "
                      "rendering it in voxel space", OrientationWarning, stacklevel=3)
        return data, tuple(spacing_xyz[::-1]), f"voxel space (oblique to {world} by up to {angle:.2g} degrees)"
    flips = d[target, [0, 1, 2]] < 0
    codes = _axis_codes(d, target, world)
    # voxel axis a (x=0, y=1, z=2) is array axis 2 - a; the new array axis for world axis w is 2 - w
    order = [2 - int(np.flatnonzero(target == w)[0]) for w in (2, 1, 0)]
    out = data
    for a in range(3):
        if flips[a]:
            out = _flip(out, 2 - a)
    out = _transpose(out, order)
    spacing_zyx = tuple(float(spacing_xyz[int(np.flatnonzero(target == w)[0])]) for w in (2, 1, 0))
    same = codes == world
    text = f"{world}+" + ("" if same else f" (file axes {codes}, reoriented)")
    return out, spacing_zyx, text


def _axis_codes(d, target, world):
    opposite = {"R": "L", "L": "R", "A": "P", "P": "A", "S": "I", "I": "S"}
    return "".join(world[t] if d[t, a] > 0 else opposite.get(world[t], "-" + world[t]) for a, t in enumerate(target))


def _flip(data, axis):
    if isinstance(data, np.ndarray):
        return np.flip(data, axis)
    if axis == 0:
        nz = data.shape[0]
        return SlabView(data.shape, data.dtype, lambda z0, z1: np.flip(np.asarray(data[nz - z1:nz - z0]), 0))
    return SlabView(data.shape, data.dtype, lambda z0, z1: np.flip(np.asarray(data[z0:z1]), axis))


def _transpose(data, order):
    if list(order) == [0, 1, 2]:
        return data
    if isinstance(data, np.ndarray):
        return data.transpose(order)
    # A slab source read across z would read the whole file per slab; the chunked readers do not
    # reorient (Zarr and HDF5 have no world axes), so this stays unreachable for them.
    return np.asarray(data).transpose(order)


# ---------------------------------------------------------------- NIfTI

def _read_nifti(path, mmap=None, **_):
    nib = _need("nibabel", path, "nifti")
    size = check_file(path, "NIfTI file")
    use_map = (size >= MMAP_THRESHOLD) if mmap is None else bool(mmap)
    try:
        img = nib.load(str(path), mmap=use_map)
        shape = img.shape
        proxy = img.dataobj
    except Exception as e:         # nibabel raises ImageFileError, ValueError, EOFError, zlib errors...
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({type(e).__name__}: {e})") from None
    if len(shape) > 3 and any(n != 1 for n in shape[3:]):
        raise VolumeFileError(f"{path}: NIfTI data has shape {tuple(shape)}; tilecast renders one 3-D volume "
                              "(no time series or vector images)")
    if len(shape) < 3:
        raise VolumeFileError(f"{path}: NIfTI data has shape {tuple(shape)}, not a 3-D volume")
    try:
        raw = np.asanyarray(proxy.get_unscaled() if hasattr(proxy, "get_unscaled") else proxy)
    except Exception as e:
        raise VolumeFileError(f"{path}: corrupt or truncated NIfTI data ({type(e).__name__}: {e})") from None
    raw = raw.reshape(shape[:3], order="A")
    slope, inter = getattr(proxy, "slope", 1.0), getattr(proxy, "inter", 0.0)
    # NIfTI's first axis (i) is the fastest in the file: data[z, y, x] is the transpose.
    data = raw.T
    if not (float(slope) == 1.0 and float(inter) == 0.0) or data.dtype not in SUPPORTED_DTYPES:
        data = rescale(np.ascontiguousarray(data), slope, inter, path)
    zooms = [float(z) for z in img.header.get_zooms()[:3]]
    spacing_xyz = check_spacing(zooms, path, "NIfTI pixdim (voxel sizes)", VolumeFileError)
    affine = img.affine
    # World directions of i, j, k (RAS+); the zooms, not the affine's column lengths, give the spacing.
    data, spacing, text = orient(data, spacing_xyz, affine[:3, :3], "RAS", path)
    kind = "NIfTI-2" if type(img).__name__.startswith("Nifti2") else "NIfTI-1"
    name = path.name[: -len(suffix_of(path))]
    return Read(data, spacing, kind, _version(nib), text, name)


# ---------------------------------------------------------------- DICOM

def _read_dicom(path, series=None, **_):
    pydicom = _need("pydicom", path, "dicom")
    if path.is_file():
        raise VolumeFileError(f"{path}: a single DICOM file; give the folder that holds the series' slices")
    _check_folder(path, "DICOM folder")
    from pydicom.errors import InvalidDicomError
    heads = []
    for p in sorted(path.iterdir()):
        if p.name.startswith(".") or p.name.upper() == "DICOMDIR" or p.suffix.lower() in _NOT_SLICES:
            continue
        if p.is_dir():
            continue
        check_file(p, "DICOM file")
        try:
            ds = pydicom.dcmread(str(p), stop_before_pixels=True)
        except InvalidDicomError:
            raise VolumeFileError(f"{p}: not a DICOM file (no DICM preamble) in DICOM folder {path}") from None
        except Exception as e:
            raise VolumeFileError(f"{p}: corrupt DICOM file ({type(e).__name__}: {e})") from None
        if "Rows" not in ds:
            # A complete non-image object (a report, a presentation state) beside the slices is left
            # out; anything else without Rows is a damaged slice.
            sop = ds.get("SOPClassUID")
            if sop is not None and "Image Storage" not in getattr(sop, "name", ""):
                continue
            raise VolumeFileError(f"{p}: DICOM file without image data (no Rows/Columns): truncated or corrupt?")
        heads.append((p, ds))
    if not heads:
        raise VolumeFileError(f"{path}: no DICOM image files in the folder")
    by_series = {}
    for p, ds in heads:
        by_series.setdefault(str(ds.get("SeriesInstanceUID", "")), []).append((p, ds))
    if series is not None:
        if series not in by_series:
            raise VolumeFileError(f"{path}: no series {series!r} in the folder; it holds " + _series_list(by_series))
        heads = by_series[series]
    elif len(by_series) > 1:
        raise VolumeFileError(f"{path}: the folder holds {len(by_series)} DICOM series; choose one with "
                              "--series UID (load(..., series=UID)): " + _series_list(by_series))
    uid = next(iter(by_series)) if series is None else series
    if len(heads) < 2:
        raise VolumeFileError(f"{path}: series {uid} has {len(heads)} slice; a volume needs at least 2")

    def field(p, ds, key, count):
        value = ds.get(key)
        try:
            out = [float(v) for v in value] if value is not None else []
        except (TypeError, ValueError):
            out = []
        if len(out) != count or not all(map(math.isfinite, out)):
            raise VolumeFileError(f"{p}: DICOM field {key} must be {count} numbers, got {value!r}")
        return np.array(out)

    iop = [field(p, ds, "ImageOrientationPatient", 6) for p, ds in heads]
    ipp = np.array([field(p, ds, "ImagePositionPatient", 3) for p, ds in heads])
    ps = [field(p, ds, "PixelSpacing", 2) for p, ds in heads]
    (p0, ds0), o0, s0 = heads[0], iop[0], ps[0]
    for (p, ds), o, s in zip(heads, iop, ps):
        if np.abs(o - o0).max() > 1e-4:
            raise VolumeFileError(f"{p}: slices are not parallel: ImageOrientationPatient {o.tolist()} differs from "
                                  f"{o0.tolist()} in {p0.name}")
        if np.abs(s - s0).max() > 1e-6 * max(1.0, s0.max()):
            raise VolumeFileError(f"{p}: mixed pixel spacing: PixelSpacing {s.tolist()} differs from {s0.tolist()} "
                                  f"in {p0.name}")
        if (ds.get("Rows"), ds.get("Columns")) != (ds0.get("Rows"), ds0.get("Columns")):
            raise VolumeFileError(f"{p}: slice of {ds.get('Rows')}x{ds.get('Columns')} pixels, but {p0.name} has "
                                  f"{ds0.get('Rows')}x{ds0.get('Columns')}")
        if int(ds.get("SamplesPerPixel", 1)) != 1:
            raise VolumeFileError(f"{p}: SamplesPerPixel {ds.get('SamplesPerPixel')}; tilecast reads grey images only")
    row, col = o0[:3], o0[3:]
    normal = np.cross(row, col)
    if not np.isclose(np.linalg.norm(normal), 1.0, atol=1e-3):
        raise VolumeFileError(f"{p0}: DICOM ImageOrientationPatient {o0.tolist()} is not two orthogonal unit vectors")
    along = ipp @ normal
    order = np.argsort(along, kind="stable")
    along, ipp = along[order], ipp[order]
    heads = [heads[i] for i in order]
    gaps = np.diff(along)
    step = float(np.median(gaps))
    if gaps.min() <= 1e-6 * max(1.0, abs(step)):
        i = int(gaps.argmin())
        raise VolumeFileError(f"{heads[i + 1][0]}: two slices at the same position {along[i]:g} along the slice "
                              f"normal (also {heads[i][0].name})")
    bad = np.abs(gaps - step) > 1e-3 * step + 1e-4
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise VolumeFileError(f"{path}: slices are not evenly spaced (a missing slice?): positions jump by "
                              f"{gaps[i]:g} between {heads[i][0].name} and {heads[i + 1][0].name}, the other steps are "
                              f"{step:g} (ImagePositionPatient along the slice normal)")
    drift = (ipp[-1] - ipp[0]) / max(along[-1] - along[0], 1e-30)
    rows, cols = int(ds0.Rows), int(ds0.Columns)
    spacing_xyz = check_spacing([s0[1], s0[0], step], path, "DICOM PixelSpacing and slice positions", VolumeFileError)
    # Every check passed: now read the pixels, one file at a time into one array.
    raw = None
    slopes, inters = np.ones(len(heads)), np.zeros(len(heads))
    for z, (p, _) in enumerate(heads):
        try:
            ds = pydicom.dcmread(str(p))
            px = ds.pixel_array
        except Exception as e:
            raise VolumeFileError(f"{p}: cannot decode DICOM pixel data ({type(e).__name__}: {e})") from None
        if px.shape != (rows, cols):
            raise VolumeFileError(f"{p}: pixel data of shape {px.shape}, but its Rows, Columns say {(rows, cols)}")
        if raw is None:
            raw = np.empty((len(heads), rows, cols), px.dtype)
        raw[z] = px
        slopes[z] = float(ds.get("RescaleSlope", 1) or 1)
        inters[z] = float(ds.get("RescaleIntercept", 0) or 0)
    data = rescale(raw, slopes, inters, path)
    directions = np.stack([row, col, normal], axis=1)
    if np.abs(drift - normal).max() > 1e-3:
        # positions step sideways (a gantry tilt): the grid is sheared, not just rotated
        angle = math.degrees(math.acos(min(1.0, float(abs(drift @ normal) / np.linalg.norm(drift)))))
        warnings.warn(f"{path}: slice positions are sheared against the slice normal by {angle:.2g} degrees "
                      "(gantry tilt); rendering in voxel space", OrientationWarning, stacklevel=2)
        text = f"voxel space (slices sheared by {angle:.2g} degrees)"
        spacing = tuple(spacing_xyz[::-1])
    else:
        data, spacing, text = orient(data, spacing_xyz, directions, "LPS", path)
    return Read(data, spacing, f"DICOM series {uid}, {len(heads)} slices", _version(pydicom), text, path.name)


def _series_list(by_series):
    items = []
    for uid, files in by_series.items():
        desc = str(files[0][1].get("SeriesDescription", "") or "")
        items.append(f"{uid or '(no SeriesInstanceUID)'}" + (f" '{desc}'" if desc else "") + f" ({len(files)} files)")
    return ", ".join(items)


# ---------------------------------------------------------------- TIFF

def _read_tiff(path, **_):
    tifffile = _need("tifffile", path, "tiff")
    if path.is_dir():
        return _read_tiff_folder(path, tifffile)
    check_file(path, "TIFF file")
    try:
        with tifffile.TiffFile(str(path)) as tif:
            data = tif.asarray()
            spacing_xyz = _tiff_spacing(tif, path)
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable TIFF file ({type(e).__name__}: {e})") from None
    data = np.squeeze(data) if data.ndim > 3 else data
    if data.ndim != 3:
        raise VolumeFileError(f"{path}: TIFF image data has shape {data.shape}; expected pages of one channel "
                              "(z, y, x)")
    name = path.name[: -len(suffix_of(path))]
    return Read(fit_dtype(data, path), tuple(spacing_xyz[::-1]), "TIFF stack, multi-page", _version(tifffile),
                "image stack: x = columns, y = rows (top first), z = pages in file order", name)


def _tiff_spacing(tif, where):
    """(sx, sy, sz): OME PhysicalSize*, else the resolution tags and ImageJ's 'spacing', else 1."""
    sx = sy = sz = 1.0
    if tif.is_ome and tif.ome_metadata:
        from tifffile import xml2dict
        image = xml2dict(tif.ome_metadata)["OME"]["Image"]
        pixels = (image[0] if isinstance(image, list) else image)["Pixels"]
        sizes = [float(pixels.get(f"PhysicalSize{a}", 1.0)) for a in "XYZ"]
        return check_spacing(sizes, where, "OME PhysicalSizeX/Y/Z", VolumeFileError)
    page = tif.pages[0]
    tags = page.tags
    unit = tags.get("ResolutionUnit")
    if "XResolution" in tags and "YResolution" in tags and (unit is None or int(unit.value) != 1 or tif.is_imagej):
        xr, yr = tags["XResolution"].value, tags["YResolution"].value
        sx, sy = xr[1] / xr[0], yr[1] / yr[0]
    if tif.is_imagej and tif.imagej_metadata and "spacing" in tif.imagej_metadata:
        sz = float(tif.imagej_metadata["spacing"])
    return check_spacing([sx, sy, sz], where, "TIFF resolution / spacing", VolumeFileError)


def _natural(p):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def _read_tiff_folder(path, tifffile):
    files = sorted((p for p in path.iterdir() if p.name.lower().endswith(_TIFF_SUFFIXES)
                    and not p.name.startswith(".")), key=_natural)
    if len(files) < 2:
        raise VolumeFileError(f"{path}: a folder of TIFF slices needs at least 2 .tif files, found {len(files)}")
    shapes = {}
    for p in files:
        check_file(p, "TIFF slice")
        try:
            with tifffile.TiffFile(str(p)) as tif:
                page = tif.pages[0]
                shapes[p] = (tuple(page.shape), len(tif.pages), page.dtype)
                if p is files[0]:
                    spacing_xyz = _tiff_spacing(tif, p)
        except Exception as e:
            raise VolumeFileError(f"{p}: not a readable TIFF file ({type(e).__name__}: {e})") from None
    first = shapes[files[0]]
    for p in files:
        shape, pages, dtype = shapes[p]
        if pages != 1 or len(shape) != 2:
            raise VolumeFileError(f"{p}: a TIFF slice must be one 2-D grey page, got {pages} page(s) of {shape}")
        if shape != first[0] or dtype != first[2]:
            raise VolumeFileError(f"{p}: slice of {shape[1]}x{shape[0]} pixels ({dtype}), but {files[0].name} is "
                                  f"{first[0][1]}x{first[0][0]} ({first[2]}); all slices must match")
    data = np.empty((len(files),) + first[0], first[2])
    for z, p in enumerate(files):
        try:
            data[z] = tifffile.imread(str(p))
        except Exception as e:
            raise VolumeFileError(f"{p}: not a readable TIFF file ({type(e).__name__}: {e})") from None
    return Read(fit_dtype(data, path), tuple(spacing_xyz[::-1]), f"TIFF slices, {len(files)} files",
                _version(tifffile), "image stack: x = columns, y = rows (top first), z = files in natural name order",
                path.name)


# ---------------------------------------------------------------- MetaImage

def _read_metaimage(path, **_):
    sitk = _need("SimpleITK", path, "metaimage")
    check_file(path, "MetaImage file")
    cacheable = True
    if path.name.lower().endswith(".mhd"):
        cacheable = _mhd_data_file(path, sitk)
    try:
        img = sitk.ReadImage(str(path))
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable MetaImage file ({type(e).__name__}: "
                              f"{str(e).strip().splitlines()[-1] if str(e).strip() else e})") from None
    if img.GetDimension() != 3 or img.GetNumberOfComponentsPerPixel() != 1:
        raise VolumeFileError(f"{path}: MetaImage of {img.GetDimension()} dimensions and "
                              f"{img.GetNumberOfComponentsPerPixel()} components; expected one 3-D scalar image")
    data = fit_dtype(sitk.GetArrayFromImage(img), path)        # already (z, y, x)
    spacing_xyz = check_spacing(list(img.GetSpacing()), path, "MetaImage ElementSpacing", VolumeFileError)
    directions = np.array(img.GetDirection(), np.float64).reshape(3, 3)   # columns: x, y, z in LPS
    data, spacing, text = orient(data, spacing_xyz, directions, "LPS", path)
    return Read(data, spacing, "MetaImage", f"SimpleITK {sitk.Version_VersionString()}", text,
                path.name[: -len(suffix_of(path))], cacheable=cacheable)


def _mhd_data_file(path, sitk):
    """check_file the data file an .mhd header names (so the cache's identity covers it); False when
    it names a list or pattern of files, which the identity then does not cover. An uncompressed data
    file shorter than the header's image is refused here: ITK would say 'No such file or directory'."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16).decode("latin-1")
    except OSError as e:
        raise VolumeFileError(f"{path}: read failed ({e.strerror or e})") from None
    m = re.search(r"^\s*ElementDataFile\s*=\s*(.+?)\s*$", head, re.MULTILINE)
    if not m:
        raise VolumeFileError(f"{path}: MetaImage header lacks ElementDataFile")
    name = m[1]
    if name.upper() == "LOCAL":
        return True
    if name.upper().startswith("LIST") or "%" in name or len(name.split()) > 1:
        return False
    data = path.parent / name
    check_file(data, "MetaImage data file", named_by=f"ElementDataFile in {path}")
    if not re.search(r"^\s*CompressedData\s*=\s*True\s*$", head, re.MULTILINE | re.IGNORECASE):
        info = sitk.ImageFileReader()
        info.SetFileName(str(path))
        try:
            info.ReadImageInformation()              # the header only; a bad one is reported by ReadImage
        except Exception:
            return True
        pixel = sitk.Image([1] * info.GetDimension(), info.GetPixelID()).GetSizeOfPixelComponent()
        need = math.prod(info.GetSize()) * pixel * info.GetNumberOfComponents()
        if (have := data.stat().st_size) < need:
            raise VolumeFileError(f"{data}: MetaImage data file holds {have} bytes, fewer than the {need} that "
                                  f"DimSize {' x '.join(map(str, info.GetSize()))} of "
                                  f"{sitk.GetPixelIDValueAsString(info.GetPixelID())} in {path} needs (truncated?)")
    return True


# ---------------------------------------------------------------- Zarr / OME-Zarr

def _read_zarr(path, level=None, **_):
    zarr = _need("zarr", path, "zarr")
    _check_folder(path, "Zarr store")
    try:
        node = zarr.open(store=str(path), mode="r")
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable Zarr store ({type(e).__name__}: {e})") from None
    spacing_zyx = (1.0, 1.0, 1.0)
    axes = None
    what = "Zarr array"
    if not hasattr(node, "shape"):           # a group: OME-Zarr multiscales, or its only 3-D array
        attrs = dict(node.attrs)
        ome = attrs.get("ome") or {}
        if not isinstance(ome, dict):
            raise VolumeFileError(f"{path}: OME-Zarr attribute 'ome' must be an object, got {reprlib.repr(ome)}")
        ms = ome.get("multiscales") or attrs.get("multiscales")
        if ms:
            node, axes, scale, n_levels, level = _ome_level(path, node, ms, level)
            what = f"OME-Zarr level {level} of {n_levels}"
            spacing_zyx = scale
        else:
            arrays = [(k, a) for k, a in node.arrays() if len(a.shape) == 3]
            if len(arrays) != 1:
                names = ", ".join(k for k, _ in node.arrays()) or "none"
                raise VolumeFileError(f"{path}: Zarr group without OME multiscales metadata holds {len(arrays)} "
                                      f"3-D arrays (arrays: {names}); name one: {path}/NAME")
            what = f"Zarr array {arrays[0][0]!r}"
            node = arrays[0][1]
    elif level is not None:
        raise VolumeFileError(f"{path}: --level {level} needs an OME-Zarr multiscales group; this is one array")
    data = _zyx_source(node, axes, path)
    src = fit_source_dtype(data, path)
    spacing = check_spacing(spacing_zyx, path, "OME-Zarr coordinateTransformations scale", VolumeFileError)
    return Read(src, spacing, what, _version(zarr), "array axes as stored: data[z, y, x], x fastest",
                path.name[:-5] if path.name.lower().endswith(".zarr") else path.name, cacheable=False)


def _ome_list(path, field, value, of=dict):
    """An OME-Zarr metadata field that must be a list (of `of`), or VolumeFileError naming it."""
    if not isinstance(value, list) or not all(isinstance(v, of) for v in value):
        raise VolumeFileError(f"{path}: OME-Zarr {field} must be a list of {'objects' if of is dict else 'numbers'}, "
                              f"got {reprlib.repr(value)}")
    return value


def _ome_level(path, group, multiscales, level):
    m = _ome_list(path, "multiscales", multiscales)[0]
    datasets = _ome_list(path, "multiscales[0].datasets", m.get("datasets") or [])
    if not datasets:
        raise VolumeFileError(f"{path}: OME-Zarr multiscales lists no datasets")
    level = 0 if level is None else int(level)
    if not 0 <= level < len(datasets):
        raise VolumeFileError(f"{path}: --level {level}: the OME-Zarr multiscales has levels 0 to {len(datasets) - 1}")
    axes = [a.get("name") if isinstance(a, dict) else str(a)
            for a in _ome_list(path, "multiscales[0].axes", m.get("axes", []), (dict, str))] or None
    ds = datasets[level]
    try:
        arr = group[ds["path"]]
    except Exception as e:
        raise VolumeFileError(f"{path}: OME-Zarr level {level} path {ds.get('path')!r} cannot be opened "
                              f"({type(e).__name__}: {e})") from None
    if axes is None:
        axes = ["t", "c", "z", "y", "x"][-len(arr.shape):]
    if len(axes) != len(arr.shape):
        raise VolumeFileError(f"{path}: OME-Zarr axes {axes} do not match level {level}'s shape {arr.shape}")
    scale = np.ones(len(axes))
    for where, owner in ((f"multiscales[0].datasets[{level}]", ds), ("multiscales[0]", m)):
        field = f"{where}.coordinateTransformations"
        for i, t in enumerate(_ome_list(path, field, owner.get("coordinateTransformations", []))):
            if t.get("type") == "scale":
                s = _ome_list(path, f"{field}[{i}].scale", t.get("scale"), (int, float))
                if len(s) != len(axes) or any(isinstance(v, bool) for v in s):
                    raise VolumeFileError(f"{path}: OME-Zarr {field}[{i}].scale must be {len(axes)} numbers "
                                          f"(one per axis {axes}), got {reprlib.repr(s)}")
                scale = scale * np.asarray(s, np.float64)
    pick = [axes.index(a) if a in axes else None for a in "zyx"]
    if None in pick:
        raise VolumeFileError(f"{path}: OME-Zarr axes {axes} lack one of z, y, x")
    return arr, axes, tuple(float(scale[i]) for i in pick), len(datasets), level


def _guarded(read, where):
    """read(z0, z1) with the library's failures (a corrupt chunk, a truncated file) as VolumeFileError."""
    def run(z0, z1):
        try:
            return np.asarray(read(z0, z1))
        except VolumeFileError:
            raise
        except Exception as e:
            raise VolumeFileError(f"{where}: cannot read z slices {z0}:{z1} ({type(e).__name__}: {e})") from None
    return run


def _zyx_source(arr, axes, path):
    """The array's z, y, x axes as a slab source; other axes (t, c) must have one entry."""
    shape = tuple(int(n) for n in arr.shape)
    dtype = np.dtype(str(arr.dtype)) if not isinstance(arr.dtype, np.dtype) else arr.dtype
    if axes is None:
        if len(shape) != 3:
            raise VolumeFileError(f"{path}: Zarr array of shape {shape}, not a 3-D volume")
        return SlabView(shape, dtype, _guarded(lambda z0, z1: arr[z0:z1], path), "zarr")
    zi, yi, xi = (axes.index(a) for a in "zyx")
    if zi > yi or yi > xi:
        raise VolumeFileError(f"{path}: OME-Zarr axes {axes}: z, y, x must come in that order")
    for i, a in enumerate(axes):
        if i not in (zi, yi, xi) and shape[i] != 1:
            raise VolumeFileError(f"{path}: OME-Zarr axis {a!r} has {shape[i]} entries; tilecast renders one "
                                  "channel at one time point")

    def read(z0, z1):
        key = tuple(slice(z0, z1) if i == zi else slice(None) if i in (yi, xi) else 0 for i in range(len(shape)))
        return np.asarray(arr[key])
    return SlabView((shape[zi], shape[yi], shape[xi]), dtype, _guarded(read, path), "zarr")


# ---------------------------------------------------------------- HDF5

def _read_hdf5(path, dataset=None, **_):
    h5py = _need("h5py", path, "hdf5")
    check_file(path, "HDF5 file")
    try:
        f = h5py.File(str(path), "r")
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable HDF5 file ({type(e).__name__}: {e})") from None
    if dataset is None:
        found = []
        f.visititems(lambda name, obj: found.append("/" + name) if isinstance(obj, h5py.Dataset) else None)
        three = [n for n in found if len(f[n].shape) == 3]
        if len(three) != 1:
            f.close()
            raise VolumeFileError(f"{path}: holds {len(three)} 3-D datasets ({', '.join(three) or 'none'}); "
                                  f"name one as {path}:/DATASET")
        dataset = three[0]
    where = f"{path}:{dataset}"
    obj = f.get(dataset)
    if obj is None:
        f.close()
        raise VolumeFileError(f"{where}: no such dataset in the HDF5 file")
    if not isinstance(obj, h5py.Dataset):
        f.close()
        raise VolumeFileError(f"{where}: is an HDF5 group, not a dataset")
    if len(obj.shape) != 3:
        shape = obj.shape
        f.close()
        raise VolumeFileError(f"{where}: HDF5 dataset of shape {shape}, not a 3-D volume (z, y, x)")
    spacing = (1.0, 1.0, 1.0)
    if "element_size_um" in obj.attrs:
        # ravel: [[z, y, x]] is accepted; check_spacing does the float conversion and names bad values
        spacing = check_spacing(np.ravel(obj.attrs["element_size_um"]).tolist(), where,
                                "attribute 'element_size_um'", VolumeFileError)
    src = SlabView(obj.shape, obj.dtype, _guarded(lambda z0, z1: obj[z0:z1], where), "h5py")
    src.file = f        # keeps the file open as long as the volume
    return Read(fit_source_dtype(src, where), spacing, f"HDF5 dataset {dataset}", _version(h5py),
                "dataset axes as stored: data[z, y, x], x fastest", Path(dataset).name or path.stem)


# ---------------------------------------------------------------- VTK image data

def _vti_numbers(path, element, name, count):
    """The ImageData attribute `name` as `count` finite floats, None where it is absent."""
    text = element.GetAttribute(name) if element is not None else None
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != count or not all(map(math.isfinite, values)):
        raise VolumeFileError(f"{path}: .vti {name} must be {count} finite numbers, got {text!r}")
    return values


def _read_vti(path, **_):
    _need("vtk", path, "vtk")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader
    from vtkmodules.vtkCommonCore import vtkVersion
    check_file(path, "VTK image file")
    reader = vtkXMLImageDataReader()
    if not reader.CanReadFile(str(path)):
        raise VolumeFileError(f"{path}: not a VTK XML image data (.vti) file")
    reader.SetFileName(str(path))
    reader.Update()
    img = reader.GetOutput()
    scalars = img.GetPointData().GetScalars() if img is not None else None
    if scalars is None:
        raise VolumeFileError(f"{path}: .vti file has no point scalars (is it truncated?)")
    if scalars.GetNumberOfComponents() != 1:
        raise VolumeFileError(f"{path}: .vti scalars have {scalars.GetNumberOfComponents()} components; expected 1")
    nx, ny, nz = img.GetDimensions()
    # VTK reads an unparsable Spacing or Direction ("nan 1 1") as its default, unit spacing or the
    # identity, without a word; the attribute text it parsed is checked here instead.
    element = reader.GetXMLParser().GetRootElement().FindNestedElementWithName("ImageData")
    _vti_numbers(path, element, "Direction", 9)
    spacing = _vti_numbers(path, element, "Spacing", 3)
    data = fit_dtype(vtk_to_numpy(scalars).reshape(nz, ny, nx).copy(), path)
    spacing_xyz = check_spacing(spacing or list(img.GetSpacing()), path, ".vti Spacing", VolumeFileError)
    text = "VTK image axes: data[z, y, x], x fastest"
    if hasattr(img, "GetDirectionMatrix"):
        m = img.GetDirectionMatrix()
        d = np.array([[m.GetElement(i, j) for j in range(3)] for i in range(3)])
        if not np.allclose(d, np.eye(3)):
            data, spacing, text = orient(data, spacing_xyz, d, "XYZ", path)
            return Read(data, spacing, "VTK image data (.vti)", f"vtk {vtkVersion.GetVTKVersion()}", text, path.stem)
    return Read(data, tuple(spacing_xyz[::-1]), "VTK image data (.vti)", f"vtk {vtkVersion.GetVTKVersion()}", text,
                path.stem)
