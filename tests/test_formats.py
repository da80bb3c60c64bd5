"""tilecast.readers: every format written here by its own library's writer (nibabel, pydicom,
tifffile, SimpleITK, zarr, h5py, pynrrd, vtk), with anisotropic spacing and an asymmetric phantom
(no symmetry hides an axis swap or a flip), compared with the same array from .npy: identical data,
spacing and rendered image. Then out-of-core preprocessing of a Zarr / HDF5 volume within the
memory bound of a mapped raw file, and bad input: one clear error, nothing written."""
import json
import os
import sys

import numpy as np
import pytest

import tilecast as tc
from tilecast.cli import main as cli_main
from tilecast.io import OrientationWarning

SPACING = (2.0, 0.75, 0.5)             # (sz, sy, sx): exact in binary, TIFF rationals and DICOM strings
SHAPE = (10, 13, 17)                    # (nz, ny, nx): all different


def phantom(dtype=np.int16):
    """CT-like values: a ramp along x and y (different slopes), a box in one corner and a ball off
    centre, so any flip or axis swap changes the data."""
    z, y, x = np.indices(SHAPE)
    v = -1000 + 40 * x + 11 * y + 3 * z
    v = np.where((z >= 1) & (z < 4) & (y >= 2) & (y < 6) & (x >= 11) & (x < 15), 2500, v)
    v = np.where((z - 6) ** 2 + (y - 8) ** 2 + (x - 5) ** 2 <= 9, 1800, v)
    if np.dtype(dtype) == np.uint16:
        v = v + 1000
    return v.astype(dtype)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The phantom's volume and rendered image, loaded from .npy."""
    folder = tmp_path_factory.mktemp("ref")
    images = {}

    def image(dtype=np.int16):
        key = np.dtype(dtype).name
        if key not in images:
            np.save(folder / f"p_{key}.npy", phantom(dtype))
            vol = tc.Volume(tc.load(folder / f"p_{key}.npy").data, SPACING)
            images[key] = render(vol)
        return images[key]
    return image


def render(vol):
    renderer = tc.Renderer(vol, cache=False)
    cam = tc.Camera.paper_view(vol, zenith=45, azimuth=102, distance="far", width=48, height=48)
    return renderer.render(tc.default_transfer_function(renderer.index), cam).rgba


def check_same(vol, reference, dtype=np.int16, spacing=SPACING, data=None):
    want = phantom(dtype) if data is None else data
    got = np.asarray(vol.data)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert np.array_equal(got, want)
    assert vol.spacing == tuple(spacing)
    if data is None:
        assert np.array_equal(render(vol), reference(dtype))
    for key in ("format", "reader", "orientation"):
        assert vol.format[key]


# ------------------------------------------------------------------ writers of each format

def write_nifti(path, arr, spacing=SPACING, affine=None, slope=None, inter=None):
    nib = pytest.importorskip("nibabel")
    sz, sy, sx = spacing
    img = nib.Nifti1Image(arr.T, np.diag([sx, sy, sz, 1.0]) if affine is None else affine, dtype=arr.dtype)
    if slope is not None:
        img.header.set_slope_inter(slope, inter)
    img.header.set_zooms((sx, sy, sz))
    nib.save(img, str(path))
    return path


def write_dicom(folder, arr, spacing=SPACING, slope=1, inter=-1024, series_uid=None, iop=(1, 0, 0, 0, 1, 0),
                positions=None, pixel_spacing=None, order=None):
    """One CT slice per file, named in a shuffled order (so only the positions give the order), with
    a SliceThickness that is wrong on purpose: the spacing must come from the positions."""
    pydicom = pytest.importorskip("pydicom")
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid
    folder.mkdir(parents=True, exist_ok=True)
    sz, sy, sx = spacing
    nz, ny, nx = arr.shape
    raw = ((arr.astype(np.float64) - inter) / slope).astype(np.int16)
    series_uid = series_uid or generate_uid()
    study = generate_uid()
    names = np.random.default_rng(5).permutation(nz) if order is None else order
    for z in range(nz):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        path = folder / f"IM{names[z]:04d}_{series_uid[-6:]}"
        ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID, ds.SOPInstanceUID = CTImageStorage, meta.MediaStorageSOPInstanceUID
        ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.Modality = study, series_uid, "CT"
        ds.SeriesDescription = "phantom"
        ds.Rows, ds.Columns = ny, nx
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.PixelSpacing = list(pixel_spacing[z]) if pixel_spacing is not None else [sy, sx]
        ds.SliceThickness = 9.0
        ds.ImageOrientationPatient = list(iop[z] if isinstance(iop[0], (list, tuple)) else iop)
        ds.ImagePositionPatient = list(positions[z]) if positions is not None else [-20.0, 30.0, 5.0 + z * sz]
        ds.RescaleSlope, ds.RescaleIntercept = slope, inter
        ds.InstanceNumber = int(names[z]) + 1
        ds.PixelData = raw[z].astype("<i2").tobytes()
        ds.save_as(str(path), enforce_file_format=True)
    return folder


# ------------------------------------------------------------------ each format against .npy

@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_nifti(tmp_path, reference, suffix):
    vol = tc.load(write_nifti(tmp_path / f"p{suffix}", phantom()))
    check_same(vol, reference)
    assert vol.format["orientation"] == "RAS+" and "nibabel" in vol.format["reader"]


def test_nifti_scaling_slope_and_intercept(tmp_path, reference):
    """scl_slope / scl_inter applied: whole ones keep int16, a fractional slope gives float32."""
    want = phantom()
    raw = ((want.astype(np.int64) + 1024) // 2).astype(np.int16)
    want = (raw.astype(np.int64) * 2 - 1024).astype(np.int16)          # what the file holds exactly
    check_same(tc.load(write_nifti(tmp_path / "s.nii.gz", raw, slope=2.0, inter=-1024.0)), reference, data=want)
    vol = tc.load(write_nifti(tmp_path / "f.nii.gz", raw, slope=0.25, inter=3.5))
    check_same(vol, reference, data=(raw.astype(np.float64) * 0.25 + 3.5).astype(np.float32))


def test_nifti_flipped_and_permuted_axes_become_ras(tmp_path):
    """An axis-aligned affine that runs i to the left and j, k swapped is reoriented to RAS+: the
    expected array is the phantom flipped in x with y and z exchanged (closed form)."""
    want = phantom()
    sz, sy, sx = SPACING
    # file voxel (i, j, k) -> world: i along -x (L), j along +z (S), k along +y (A)
    affine = np.array([[-sx, 0, 0, 0], [0, 0, sz, 0], [0, sy, 0, 0], [0, 0, 0, 1.0]])
    stored = np.ascontiguousarray(np.flip(want, 2).transpose(1, 0, 2))   # (k=y, j=z, i) as data[k, j, i]
    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(stored.T, affine, dtype=np.int16)
    img.header.set_zooms((sx, sz, sy))
    nib.save(img, str(tmp_path / "o.nii"))
    vol = tc.load(tmp_path / "o.nii")
    assert np.array_equal(np.asarray(vol.data), want) and vol.spacing == SPACING
    assert vol.format["orientation"].startswith("RAS+ (file axes LSA")


def test_nifti_oblique_affine_warns_and_stays_in_voxel_space(tmp_path):
    sz, sy, sx = SPACING
    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    affine = np.diag([sx, sy, sz, 1.0])
    affine[:2, :2] = np.array([[c, -s], [s, c]]) @ np.diag([sx, sy])
    with pytest.warns(OrientationWarning, match="oblique to RAS"):
        vol = tc.load(write_nifti(tmp_path / "ob.nii.gz", phantom(), affine=affine))
    assert np.array_equal(np.asarray(vol.data), phantom()) and vol.spacing == SPACING
    assert vol.format["orientation"].startswith("voxel space")


def test_dicom_series(tmp_path, reference):
    vol = tc.load(write_dicom(tmp_path / "ct", phantom()))
    check_same(vol, reference)
    assert vol.format["orientation"] == "LPS+" and "pydicom" in vol.format["reader"]


def test_dicom_fractional_rescale_gives_float32_and_descending_positions(tmp_path, reference):
    """Slices listed head first (positions descending along the normal) still come out in order."""
    want = phantom()
    sz = SPACING[0]
    positions = [[0.0, 0.0, 100.0 + z * sz] for z in range(SHAPE[0])]
    raw = ((want.astype(np.float64) + 1024) / 0.5).astype(np.int16)
    vol = tc.load(write_dicom(tmp_path / "ct", want, slope=0.5, inter=-1024, positions=positions,
                              order=np.arange(SHAPE[0])[::-1]))
    check_same(vol, reference, data=(raw.astype(np.float64) * 0.5 - 1024).astype(np.float32))


def test_dicom_choose_series(tmp_path, reference):
    write_dicom(tmp_path / "ct", phantom(), series_uid="1.2.3.4")
    write_dicom(tmp_path / "ct", phantom()[:, :, ::-1].copy(), series_uid="1.2.3.5")
    check_same(tc.load(tmp_path / "ct", series="1.2.3.4"), reference)
    vol = tc.load(tmp_path / "ct", series="1.2.3.5")
    assert np.array_equal(np.asarray(vol.data), phantom()[:, :, ::-1])


def test_dicom_coronal_series_becomes_lps(tmp_path):
    """Rows along +x (L), columns along -z (I), so the normal is +y (P): reoriented to LPS+ the
    array is the stored one with y flipped (I to S) and exchanged with z (closed form)."""
    stored = phantom()
    sz, sy, sx = SPACING
    positions = [[0.0, 10.0 + z * sz, 50.0] for z in range(SHAPE[0])]
    vol = tc.load(write_dicom(tmp_path / "cor", stored, iop=(1, 0, 0, 0, 0, -1), positions=positions))
    assert np.array_equal(np.asarray(vol.data), np.flip(stored, 1).transpose(1, 0, 2))
    assert vol.spacing == (sy, sz, sx) and vol.format["orientation"] == "LPS+ (file axes LIP, reoriented)"


def test_dicom_oblique_series_warns_and_stays_in_voxel_space(tmp_path):
    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    normal = np.cross([c, s, 0], [-s, c, 0])
    positions = [list(z * SPACING[0] * normal) for z in range(SHAPE[0])]
    with pytest.warns(OrientationWarning, match="oblique to LPS"):
        vol = tc.load(write_dicom(tmp_path / "ob", phantom(), iop=(c, s, 0, -s, c, 0), positions=positions))
    assert np.array_equal(np.asarray(vol.data), phantom()) and vol.spacing == SPACING


def test_tiff_multipage_ome(tmp_path, reference):
    tifffile = pytest.importorskip("tifffile")
    sz, sy, sx = SPACING
    tifffile.imwrite(tmp_path / "p.ome.tif", phantom(), photometric="minisblack",
                     metadata={"axes": "ZYX", "PhysicalSizeX": sx, "PhysicalSizeY": sy, "PhysicalSizeZ": sz})
    check_same(tc.load(tmp_path / "p.ome.tif"), reference)


def test_tiff_multipage_imagej(tmp_path, reference):
    tifffile = pytest.importorskip("tifffile")
    sz, sy, sx = SPACING
    tifffile.imwrite(tmp_path / "p.tif", phantom(np.uint16), imagej=True, resolution=(1 / sx, 1 / sy),
                     metadata={"spacing": sz, "unit": "um", "axes": "ZYX"})
    check_same(tc.load(tmp_path / "p.tif"), reference, np.uint16)


def test_tiff_folder_of_slices(tmp_path, reference):
    """Slices in natural name order (9 before 10), each an ImageJ TIFF with the stack's spacing."""
    tifffile = pytest.importorskip("tifffile")
    sz, sy, sx = SPACING
    (tmp_path / "stack").mkdir()
    for z, sl in enumerate(phantom(np.uint16)):
        tifffile.imwrite(tmp_path / "stack" / f"slice_{z + 1}.tif", sl, imagej=True, resolution=(1 / sx, 1 / sy),
                         metadata={"spacing": sz, "unit": "um"})
    check_same(tc.load(tmp_path / "stack"), reference, np.uint16)


@pytest.mark.parametrize("suffix", [".mha", ".mhd"])
def test_metaimage(tmp_path, reference, suffix):
    sitk = pytest.importorskip("SimpleITK")
    img = sitk.GetImageFromArray(phantom())
    img.SetSpacing(SPACING[::-1])
    sitk.WriteImage(img, str(tmp_path / f"p{suffix}"))
    vol = tc.load(tmp_path / f"p{suffix}")
    check_same(vol, reference)
    assert vol.format["orientation"] == "LPS+"


def _ome_zarr(path, arr, zarr_format):
    zarr = pytest.importorskip("zarr")
    g = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    levels = [arr, arr[::2, ::2, ::2]]
    for i, a in enumerate(levels):
        z = g.create_array(str(i), shape=a.shape, dtype=a.dtype, chunks=(3, 7, 17))
        z[:] = a
    sz, sy, sx = SPACING
    ms = [{"version": "0.4", "axes": [{"name": n, "type": "space", "unit": "micrometer"} for n in "zyx"],
           "datasets": [{"path": str(i), "coordinateTransformations": [
               {"type": "scale", "scale": [sz * 2 ** i, sy * 2 ** i, sx * 2 ** i]}]} for i in range(2)]}]
    if zarr_format == 2:
        g.attrs["multiscales"] = ms
    else:
        ms[0].pop("version")
        g.attrs["ome"] = {"version": "0.5", "multiscales": ms}
    return path


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_ome_zarr_levels(tmp_path, reference, zarr_format):
    path = _ome_zarr(tmp_path / "p.zarr", phantom(), zarr_format)
    vol = tc.load(path)
    assert not isinstance(vol.data, np.ndarray)            # read a slab at a time, never whole
    check_same(vol, reference)
    coarse = tc.load(path, level=1)
    assert np.array_equal(np.asarray(coarse.data), phantom()[::2, ::2, ::2])
    assert coarse.spacing == tuple(2 * s for s in SPACING)


def test_plain_zarr_array(tmp_path):
    zarr = pytest.importorskip("zarr")
    a = zarr.create_array(store=str(tmp_path / "a.zarr"), shape=SHAPE, dtype="int16", chunks=(4, 13, 17))
    a[:] = phantom()
    vol = tc.load(tmp_path / "a.zarr")
    assert np.array_equal(np.asarray(vol.data), phantom()) and vol.spacing == (1.0, 1.0, 1.0)


def test_hdf5_dataset(tmp_path, reference):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "p.h5", "w") as f:
        d = f.create_dataset("scans/ct", data=phantom().astype(">i2"), chunks=(3, 13, 17), compression="gzip")
        d.attrs["element_size_um"] = SPACING
        f.create_dataset("scans/label", data=np.zeros((4, 4), np.uint8))
    vol = tc.load(f"{tmp_path / 'p.h5'}:/scans/ct")
    assert not isinstance(vol.data, np.ndarray)
    check_same(vol, reference)
    check_same(tc.load(tmp_path / "p.h5"), reference)         # the only 3-D dataset in the file


def test_nrrd_written_by_pynrrd_read_by_tilecast(tmp_path, reference):
    """The hand-written NRRD parser (kept: see io.py) against pynrrd's writer."""
    nrrd = pytest.importorskip("nrrd")
    sz, sy, sx = SPACING
    for encoding in ("raw", "gzip"):
        path = tmp_path / f"p_{encoding}.nrrd"
        nrrd.write(str(path), phantom(), {"encoding": encoding, "space dimension": 3,
                                          "space directions": np.diag([sx, sy, sz])}, index_order="C")
        check_same(tc.load(path), reference)


def test_nrrd_oblique_space_directions_warn(tmp_path):
    nrrd = pytest.importorskip("nrrd")
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    directions = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]]) * np.array(SPACING[::-1])[:, None]
    nrrd.write(str(tmp_path / "ob.nrrd"), phantom(), {"space dimension": 3, "space directions": directions},
               index_order="C")
    with pytest.warns(OrientationWarning, match="oblique"):
        vol = tc.load(tmp_path / "ob.nrrd")
    assert np.array_equal(np.asarray(vol.data), phantom()) and np.allclose(vol.spacing, SPACING)


def write_vti(path, spacing_xyz, direction=None):
    pytest.importorskip("vtk", reason="vtk is not installed (pip install 'tilecast[vtk]'); .vti untested")
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
    img = vtkImageData()
    img.SetDimensions(SHAPE[2], SHAPE[1], SHAPE[0])
    img.SetSpacing(spacing_xyz)
    if direction is not None:
        img.SetDirectionMatrix(direction)
    img.GetPointData().SetScalars(numpy_to_vtk(phantom().reshape(-1), deep=True))
    w = vtkXMLImageDataWriter()
    w.SetFileName(str(path))
    w.SetInputData(img)
    assert w.Write() == 1
    return path


def test_vti(tmp_path, reference):
    check_same(tc.load(write_vti(tmp_path / "p.vti", SPACING[::-1])), reference)


@pytest.mark.parametrize("spacing, direction, words", [
    ((float("nan"), 1, 1), None, ".vti Spacing must be 3 finite numbers, got 'nan 1 1'"),
    ((1, 1, 1), (float("nan"), 0, 0, 0, 1, 0, 0, 0, 1), ".vti Direction must be 9 finite numbers, got 'nan 0 0"),
], ids=["spacing_nan", "direction_nan"])
def test_vti_nan_spacing_or_direction_is_refused(tmp_path, capsys, spacing, direction, words):
    """VTK itself reads 'nan' as its default (unit spacing, identity) without a word."""
    err = cli_error(capsys, tmp_path, write_vti(tmp_path / "n.vti", spacing, direction))
    assert f"n.vti: {words}" in err, err


def test_info_prints_format_reader_spacing_orientation(tmp_path, capsys):
    path = write_nifti(tmp_path / "p.nii.gz", phantom())
    assert cli_main(["info", str(path), "--json", "-q"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "NIfTI-1" and info["reader"].startswith("nibabel ")
    assert info["orientation"] == "RAS+" and info["spacing_zyx"] == list(SPACING)
    assert cli_main(["info", str(path), "-q"]) == 0
    text = capsys.readouterr().out
    assert "NIfTI-1" in text and "nibabel" in text and "RAS+" in text


def test_cli_prints_oblique_warning_on_stderr(tmp_path, capsys):
    sz, sy, sx = SPACING
    affine = np.array([[sx, 0, 0.3, 0], [0, sy, 0, 0], [-0.3, 0, sz, 0], [0, 0, 0, 1.0]])
    path = write_nifti(tmp_path / "ob.nii.gz", phantom(), affine=affine)
    assert cli_main(["info", str(path), "-q"]) == 0
    err = capsys.readouterr().err
    assert "tilecast: warning:" in err and "oblique" in err and "ob.nii.gz" in err


# ------------------------------------------------------------------ out of core

def test_out_of_core_peak_memory(tmp_path):
    """A 64 MiB volume, 8x the slab budget, preprocessed from a memory-mapped raw file, a Zarr array
    and an HDF5 dataset (bench/out_of_core.py: each in a fresh process, the peak RSS reset after a
    small volume of the same format). The mapped raw file stays within the documented bound
    (docs/large-volumes.md) plus 16 MiB for the allocator, a bound below what a resident volume
    would take; the chunked readers within the mapped file's figure plus 40 MiB for their
    libraries' buffers (HDF5's chunk cache and free lists)."""
    from tilecast.bench.out_of_core import measure
    env = dict(os.environ, TILECAST_CACHE_DIR=str(tmp_path / "cache"))
    got = {}
    for kind, lib in (("raw", "numpy"), ("zarr", "zarr"), ("hdf5", "h5py")):
        pytest.importorskip(lib)
        (tmp_path / kind).mkdir()
        got[kind] = measure(kind, tmp_path / kind, (1024, 256, 256), 8 << 20, env=env)
        assert got[kind]["array"] == (kind == "raw") and got[kind]["peak_reset"]
    raw = got["raw"]
    bound = raw["bound"] + (16 << 20)
    assert bound < raw["data"] + raw["kept"] + raw["largest"]      # a resident volume would not fit
    assert raw["growth"] <= bound, (raw, bound)
    for kind in ("zarr", "hdf5"):
        assert got[kind]["growth"] <= raw["growth"] + (40 << 20), (kind, got[kind], raw)


# ------------------------------------------------------------------ bad input

def cli_error(capsys, tmp_path, path, *extra):
    """tilecast render on a bad input: exit 2, one line naming the problem, nothing written."""
    out = tmp_path / "out.png"
    code = cli_main(["render", str(path), "-o", str(out), "--size", "16", "-q", *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("tilecast: error: ") and "Traceback" not in err
    assert not out.exists()
    return err


def test_missing_library_names_the_extra(tmp_path, capsys, monkeypatch):
    path = write_nifti(tmp_path / "x.nii.gz", phantom())
    monkeypatch.setitem(sys.modules, "nibabel", None)          # import nibabel now raises ImportError
    err = cli_error(capsys, tmp_path, path)
    assert f'reading {path} needs nibabel: pip install "tilecast[nifti]"' in err


@pytest.mark.parametrize("fmt", ["nii.gz", "nii", "tif", "mha", "h5", "zarr", "dicom"])
def test_corrupt_file(tmp_path, capsys, fmt):
    arr = phantom()
    if fmt in ("nii.gz", "nii"):
        path = write_nifti(tmp_path / f"c.{fmt}", arr)
        blob = path.read_bytes()
        path.write_bytes(blob[: len(blob) // 2])               # cut short
        want = "c." + fmt
    elif fmt == "tif":
        tifffile = pytest.importorskip("tifffile")
        path = tmp_path / "c.tif"
        tifffile.imwrite(path, arr, photometric="minisblack")
        blob = bytearray(path.read_bytes())
        blob[4:8] = b"\xff\xff\xff\x7f"                          # first IFD offset past the end
        path.write_bytes(bytes(blob))
        want = "c.tif"
    elif fmt == "mha":
        sitk = pytest.importorskip("SimpleITK")
        path = tmp_path / "c.mha"
        sitk.WriteImage(sitk.GetImageFromArray(arr), str(path))
        blob = path.read_bytes()
        path.write_bytes(blob[: len(blob) - 100])
        want = "c.mha"
    elif fmt == "h5":
        path = tmp_path / "c.h5"
        path.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 200)
        want = "c.h5"
    elif fmt == "zarr":
        path = _ome_zarr(tmp_path / "c.zarr", arr, 2)
        chunk = next(p for p in (path / "0").iterdir() if not p.name.startswith("."))
        chunk.write_bytes(b"garbage")
        want = "c.zarr"
    else:
        path = write_dicom(tmp_path / "ct", arr)
        victim = sorted(path.iterdir())[3]
        victim.write_bytes(victim.read_bytes()[:300])
        want = victim.name
    err = cli_error(capsys, tmp_path, path)
    assert want in err


def test_dicom_two_series_needs_series(tmp_path, capsys):
    write_dicom(tmp_path / "ct", phantom(), series_uid="1.2.3.4")
    write_dicom(tmp_path / "ct", phantom(), series_uid="1.2.3.5")
    err = cli_error(capsys, tmp_path, tmp_path / "ct")
    assert "2 DICOM series" in err and "1.2.3.4" in err and "1.2.3.5" in err and "--series" in err
    assert "no series '9.9'" in cli_error(capsys, tmp_path, tmp_path / "ct", "--series", "9.9")


def test_dicom_missing_slice(tmp_path, capsys):
    folder = write_dicom(tmp_path / "ct", phantom(), order=np.arange(SHAPE[0]))
    (folder / sorted(os.listdir(folder))[4]).unlink()
    err = cli_error(capsys, tmp_path, folder)
    assert "missing slice" in err and "jump by 4" in err and "ImagePositionPatient" in err


def test_dicom_mixed_pixel_spacing(tmp_path, capsys):
    ps = [[SPACING[1], SPACING[2]]] * SHAPE[0]
    ps[6] = [0.8, 0.5]
    err = cli_error(capsys, tmp_path, write_dicom(tmp_path / "ct", phantom(), pixel_spacing=ps))
    assert "mixed pixel spacing" in err and "[0.8, 0.5]" in err


def test_dicom_non_parallel_slices(tmp_path, capsys):
    c, s = np.cos(np.radians(5)), np.sin(np.radians(5))
    iop = [(1, 0, 0, 0, 1, 0)] * SHAPE[0]
    iop[2] = (c, s, 0, -s, c, 0)
    err = cli_error(capsys, tmp_path, write_dicom(tmp_path / "ct", phantom(), iop=iop))
    assert "not parallel" in err and "ImageOrientationPatient" in err


def test_tiff_slices_of_different_sizes(tmp_path, capsys):
    tifffile = pytest.importorskip("tifffile")
    (tmp_path / "stack").mkdir()
    for z, sl in enumerate(phantom(np.uint16)):
        tifffile.imwrite(tmp_path / "stack" / f"s{z:02d}.tif", sl if z != 7 else sl[:, :-1])
    err = cli_error(capsys, tmp_path, tmp_path / "stack")
    assert "s07.tif" in err and "16x13" in err and "17x13" in err


@pytest.mark.parametrize("dataset, words", [("/flat", "shape (13, 17), not a 3-D volume"),
                                            ("/grp", "HDF5 group, not a dataset"),
                                            ("/nope", "no such dataset")])
def test_hdf5_path_that_is_not_a_3d_dataset(tmp_path, capsys, dataset, words):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f.create_dataset("flat", data=phantom()[0])
        f.create_group("grp")
    err = cli_error(capsys, tmp_path, f"{tmp_path / 'p.h5'}:{dataset}")
    assert f"p.h5:{dataset}" in err and words in err


def test_hdf5_without_dataset_and_no_3d_one(tmp_path, capsys):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f.create_dataset("flat", data=phantom()[0])
    assert "holds 0 3-D datasets" in cli_error(capsys, tmp_path, tmp_path / "p.h5")


def test_zarr_level_out_of_range(tmp_path, capsys):
    path = _ome_zarr(tmp_path / "p.zarr", phantom(), 2)
    assert "levels 0 to 1" in cli_error(capsys, tmp_path, path, "--level", "2")


def _ds0(ms):
    return ms[0]["datasets"][0]


@pytest.mark.parametrize("mutate, words", [
    (lambda ms: "x", ["multiscales must be a list", "'x'"]),
    (lambda ms: [dict(ms[0], datasets=5)], ["multiscales[0].datasets must be a list", "5"]),
    (lambda ms: _ds0(ms).update(coordinateTransformations={"a": 1}),
     ["datasets[0].coordinateTransformations must be a list", "{'a': 1}"]),
    (lambda ms: _ds0(ms)["coordinateTransformations"][0].update(scale=[1, 1]),
     ["datasets[0].coordinateTransformations[0].scale must be 3 numbers", "[1, 1]"]),
    (lambda ms: _ds0(ms)["coordinateTransformations"][0].update(scale="abc"),
     ["datasets[0].coordinateTransformations[0].scale must be a list of numbers", "'abc'"]),
    (lambda ms: [dict(ms[0], axes=3)], ["multiscales[0].axes must be a list", "3"]),
], ids=["multiscales_str", "datasets_int", "transforms_dict", "scale_short", "scale_str", "axes_int"])
def test_ome_zarr_malformed_multiscales(tmp_path, capsys, mutate, words):
    zarr = pytest.importorskip("zarr")
    path = _ome_zarr(tmp_path / "p.zarr", phantom(), 2)
    g = zarr.open_group(str(path), mode="a")
    ms = json.loads(json.dumps(g.attrs["multiscales"]))
    changed = mutate(ms)
    g.attrs["multiscales"] = ms if changed is None else changed
    err = cli_error(capsys, tmp_path, path)
    assert "p.zarr: OME-Zarr " in err and all(w in err for w in words), err


@pytest.mark.parametrize("value, shown", [("abc", "['abc']"), ([1.0, 2.0], "[1.0, 2.0]")])
def test_hdf5_bad_element_size_um(tmp_path, capsys, value, shown):
    h5py = pytest.importorskip("h5py")
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f.create_dataset("v", data=phantom()).attrs["element_size_um"] = value
    err = cli_error(capsys, tmp_path, tmp_path / "p.h5")
    assert "p.h5:/v: attribute 'element_size_um'" in err and shown in err, err


def test_nrrd_spacings_nan_on_some_axes_is_refused(tmp_path, capsys):
    """NaN is NRRD's 'unknown': all three unknown reads as unit spacing, one of three is refused."""
    nrrd = pytest.importorskip("nrrd")
    nrrd.write(str(tmp_path / "all.nrrd"), phantom(), {"spacings": [np.nan] * 3}, index_order="C")
    assert tc.load(tmp_path / "all.nrrd").spacing == (1.0, 1.0, 1.0)
    nrrd.write(str(tmp_path / "one.nrrd"), phantom(), {"spacings": [np.nan, 1.0, 1.0]}, index_order="C")
    err = cli_error(capsys, tmp_path, tmp_path / "one.nrrd")
    assert "one.nrrd: NRRD field 'spacings' [nan, 1.0, 1.0]" in err and "some axes only" in err, err


def test_metaimage_short_data_file(tmp_path, capsys):
    sitk = pytest.importorskip("SimpleITK")
    sitk.WriteImage(sitk.GetImageFromArray(phantom()), str(tmp_path / "s.mhd"))
    raw = tmp_path / "s.raw"
    raw.write_bytes(raw.read_bytes()[:-3])
    err = cli_error(capsys, tmp_path, tmp_path / "s.mhd")
    need = phantom().nbytes
    assert f"s.raw: MetaImage data file holds {need - 3} bytes, fewer than the {need}" in err, err
    assert "s.mhd" in err and "No such file" not in err and err.count("\n") == 1, err
