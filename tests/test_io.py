"""Tests for tilecast.io: round trips for every format and dtype, the shared real datasets, and one test
per user error, checking that the message names the file / field / value at fault."""
import builtins
import gzip
import hashlib
import json
import os
import re
import socket
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import tilecast as tc
from tilecast import io as tio
from tilecast.errors import TilecastError, VolumeDataError, VolumeFileError
from tilecast.cli import main as cli_main
from tilecast.io import load, load_raw

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
DTYPES = ["uint8", "uint16", "int16", "float32"]
NRRD_TYPE = {"uint8": "unsigned char", "uint16": "ushort", "int16": "short", "float32": "float"}


def sample(dtype, shape=(3, 4, 5)):
    """Distinct values that use the high byte too, so byte-order mistakes show."""
    a = np.arange(np.prod(shape)).reshape(shape)
    if dtype == "float32":
        return (a * 1.5 - 7).astype(np.float32)
    if dtype == "int16":
        return (a * 517 - 9000).astype(np.int16)
    if dtype == "uint16":
        return (a * 1031).astype(np.uint16)
    return a.astype(np.uint8)


def write_sidecar(folder, name, shape, dtype, **extra):
    meta = {"name": name, "shape_zyx": list(shape), "dtype": dtype, **extra}
    path = folder / f"{name}.json"
    path.write_text(json.dumps(meta))
    return path


def write_raw(path, arr, byte_order="little"):
    data = arr.astype(arr.dtype.newbyteorder("<" if byte_order == "little" else ">")).tobytes()
    if path.name.endswith(".gz"):
        data = gzip.compress(data)
    path.write_bytes(data)
    return path


def nrrd_header(arr, encoding="raw", endian="little", extra=()):
    nz, ny, nx = arr.shape
    lines = ["NRRD0004", "# a comment", f"type: {NRRD_TYPE[arr.dtype.name]}", "dimension: 3",
             f"sizes: {nx} {ny} {nz}", f"encoding: {encoding}", f"endian: {endian}", "note:=free text: here",
             *extra]
    return "\n".join(lines) + "\n"


def nrrd_payload(arr, encoding="raw", endian="little"):
    data = arr.astype(arr.dtype.newbyteorder("<" if endian == "little" else ">")).tobytes()
    return gzip.compress(data) if encoding == "gzip" else data


def expect(exc, *parts):
    """pytest.raises whose match requires each part (escaped) in order."""
    return pytest.raises(exc, match=".*".join(re.escape(str(p)) for p in parts))


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("mmap", [False, True])
@pytest.mark.parametrize("dtype", DTYPES)
def test_npy_round_trip(tmp_path, dtype, mmap):
    arr = sample(dtype)
    np.save(tmp_path / "v.npy", arr)
    vol = load(tmp_path / "v.npy", mmap=mmap)
    assert vol.dtype == arr.dtype and np.array_equal(vol.data, arr)
    assert vol.spacing == (1.0, 1.0, 1.0) and vol.name == "v" and vol.source == str(tmp_path / "v.npy")


@pytest.mark.parametrize("byte_order", ["little", "big"])
@pytest.mark.parametrize("suffix", [".raw", ".raw.gz"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_json_sidecar_round_trip(tmp_path, dtype, suffix, byte_order):
    arr = sample(dtype)
    write_raw(tmp_path / f"vol{suffix}", arr, byte_order)
    side = write_sidecar(tmp_path, "vol", arr.shape, dtype, spacing_zyx=[2.0, 0.5, 1.25], byte_order=byte_order)
    for path in (side, tmp_path / f"vol{suffix}"):  # via the sidecar, and via the raw file directly
        vol = load(path)
        assert vol.dtype == np.dtype(dtype) and vol.dtype.isnative
        assert np.array_equal(vol.data, arr)
        assert vol.spacing == (2.0, 0.5, 1.25) and vol.name == "vol" and vol.source == str(path)


def test_json_prefers_raw_gz_then_falls_back_to_raw(tmp_path):
    arr = sample("uint8")
    side = write_sidecar(tmp_path, "v", arr.shape, "uint8")
    write_raw(tmp_path / "v.raw", arr)
    assert np.array_equal(load(side).data, arr)
    write_raw(tmp_path / "v.raw.gz", arr[::-1])
    assert np.array_equal(load(side).data, arr[::-1])


def test_json_data_file_field(tmp_path):
    arr = sample("int16")
    (tmp_path / "sub").mkdir()
    write_raw(tmp_path / "sub" / "voxels.bin", arr)
    side = write_sidecar(tmp_path, "v", arr.shape, "int16", data_file="sub/voxels.bin")
    assert np.array_equal(load(side).data, arr)


@pytest.mark.parametrize("dtype", DTYPES)
def test_mmap_raw_is_mapped_read_only(tmp_path, dtype):
    arr = sample(dtype)
    write_raw(tmp_path / "v.raw", arr)
    side = write_sidecar(tmp_path, "v", arr.shape, dtype)
    vol = load(side, mmap=True)
    assert np.array_equal(vol.data, arr)
    assert isinstance(vol.data, np.memmap) or isinstance(vol.data.base, np.memmap)
    assert not vol.data.flags.writeable
    assert load(side).data.flags.writeable  # read without mmap: a private, writable copy


@pytest.mark.parametrize("mmap", [False, True])
@pytest.mark.parametrize("suffix", [".raw", ".raw.gz"])
def test_load_raw(tmp_path, suffix, mmap):
    arr = sample("uint16")
    write_raw(tmp_path / f"x{suffix}", arr, "big")
    vol = load_raw(tmp_path / f"x{suffix}", arr.shape, "uint16", spacing=(1, 2, 3), byte_order="big", mmap=mmap)
    assert np.array_equal(vol.data, arr) and vol.spacing == (1.0, 2.0, 3.0) and vol.name == "x"
    assert np.array_equal(load_raw(tmp_path / f"x{suffix}", arr.shape, np.uint16, byte_order="big").data, arr)


@pytest.mark.parametrize("mmap", [False, True])
@pytest.mark.parametrize("endian", ["little", "big"])
@pytest.mark.parametrize("encoding", ["raw", "gzip"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_nrrd_attached_round_trip(tmp_path, dtype, encoding, endian, mmap):
    arr = sample(dtype)
    header = nrrd_header(arr, encoding, endian, ["spacings: 0.5 2 3"])
    path = tmp_path / "v.nrrd"
    path.write_bytes(header.encode() + b"\n" + nrrd_payload(arr, encoding, endian))
    vol = load(path, mmap=mmap)
    assert np.array_equal(vol.data, arr) and vol.dtype == np.dtype(dtype)
    assert vol.spacing == (3.0, 2.0, 0.5)  # NRRD lists x y z


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_nhdr_detached_round_trip(tmp_path, dtype, encoding):
    arr = sample(dtype)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "v.dat").write_bytes(nrrd_payload(arr, encoding, "big"))
    extra = ["space directions: (0,0,2) (0,3,4) (1,0,0)", "data file: ./d/v.dat"]
    (tmp_path / "v.nhdr").write_text(nrrd_header(arr, encoding, "big", extra))
    with pytest.warns(tio.OrientationWarning, match="oblique"):     # (0,3,4) lies along no axis
        vol = load(tmp_path / "v.nhdr")
    assert np.array_equal(vol.data, arr)
    assert vol.spacing == (1.0, 5.0, 2.0)  # norms of the x, y, z direction vectors, reversed


def test_nrrd_byte_skip_minus_one_takes_last_bytes(tmp_path):
    arr = sample("uint16")
    (tmp_path / "v.raw").write_bytes(b"some header junk" + nrrd_payload(arr))
    (tmp_path / "v.nhdr").write_text(nrrd_header(arr, extra=["byte skip: -1", "data file: v.raw"]))
    assert np.array_equal(load(tmp_path / "v.nhdr").data, arr)
    assert np.array_equal(load(tmp_path / "v.nhdr", mmap=True).data, arr)


def test_nrrd_multi_file_pattern_and_list(tmp_path):
    arr = sample("int16")
    for z in range(arr.shape[0]):
        (tmp_path / f"s.{z + 1}").write_bytes(nrrd_payload(arr[z]))
    (tmp_path / "p.nhdr").write_text(nrrd_header(arr, extra=[f"data file: s.%d 1 {arr.shape[0]} 1 2"]))
    assert np.array_equal(load(tmp_path / "p.nhdr").data, arr)
    files = [f"s.{z + 1}" for z in range(arr.shape[0])]
    (tmp_path / "l.nhdr").write_text(nrrd_header(arr, extra=["data file: LIST", *files]))
    assert np.array_equal(load(tmp_path / "l.nhdr").data, arr)


# ---------------------------------------------------------------- the shared real datasets

def shared(*parts):
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data set {path} is absent")
    return path


def test_neghip_json():
    side = shared("neghip.json")
    meta = json.loads(side.read_text())
    vol = load(side)
    assert vol.shape == tuple(meta["shape_zyx"]) == (66, 66, 66) and vol.dtype == np.uint8
    assert vol.value_range == tuple(meta["value_range"]) and vol.name == "neghip"
    assert hashlib.sha256(vol.data.tobytes()).hexdigest() == meta["raw_sha256"]


def test_tooth_nhdr_matches_json_sidecar():
    side, header = shared("tooth.json"), shared("orig", "tooth", "tooth.nhdr")
    meta = json.loads(side.read_text())
    from_json, from_nrrd = load(side), load(header)  # the original is big-endian, the .raw.gz little
    assert from_nrrd.shape == (161, 94, 103) and from_nrrd.dtype == np.uint16 and from_nrrd.dtype.isnative
    assert np.array_equal(from_json.data, from_nrrd.data)
    assert from_nrrd.spacing == from_json.spacing == (1.0, 1.0, 1.0)
    assert hashlib.sha256(from_json.data.astype("<u2").tobytes()).hexdigest() == meta["raw_sha256"]
    assert np.array_equal(load(shared("tooth.raw.gz")).data, from_json.data)  # sidecar found next to it


def test_headsq_multi_file_nhdr_matches_json_sidecar():
    side, header = shared("headsq.json"), shared("orig", "headsq", "quarter.nhdr")
    from_json, from_nrrd = load(side), load(header)
    assert np.array_equal(from_json.data, from_nrrd.data)
    assert from_nrrd.spacing == from_json.spacing == (1.5, 3.2, 3.2)


# ---------------------------------------------------------------- errors: files

def test_missing_file(tmp_path):
    with expect(VolumeFileError, tmp_path / "nope.npy", "not found"):
        load(tmp_path / "nope.npy")


def test_directory_instead_of_file(tmp_path):
    (tmp_path / "vol.nrrd").mkdir()
    with expect(VolumeFileError, "vol.nrrd", "is a directory"):
        load(tmp_path / "vol.nrrd")


def test_unreadable_file(tmp_path, monkeypatch):
    path = tmp_path / "v.npy"
    np.save(path, sample("uint8"))
    path.chmod(0)
    real_open = builtins.open

    def deny(file, *args, **kwargs):  # root ignores chmod, so also refuse the open itself
        if Path(file) == path:
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", deny)
    with expect(VolumeFileError, "v.npy", "permission denied"):
        load(path)


@pytest.mark.parametrize("name", ["e.npy", "e.json", "e.nrrd", "e.raw"])
def test_empty_file(tmp_path, name):
    write_sidecar(tmp_path, "side", (2, 2, 2), "uint8")
    (tmp_path / name).write_bytes(b"")
    if name == "e.raw":
        write_sidecar(tmp_path, "e", (2, 2, 2), "uint8")
    with expect(VolumeFileError, name, "empty"):
        load(tmp_path / name)


def test_empty_data_file_named_by_sidecar(tmp_path):
    (tmp_path / "v.raw").write_bytes(b"")
    with expect(VolumeFileError, "v.raw", "empty"):
        load(write_sidecar(tmp_path, "v", (2, 2, 2), "uint8"))


@pytest.mark.parametrize("suffix", [".raw", ".raw.gz"])
def test_size_mismatch_reports_expected_and_actual(tmp_path, suffix):
    write_raw(tmp_path / f"v{suffix}", np.zeros(10, np.uint8))
    side = write_sidecar(tmp_path, "v", (2, 4, 4), "uint16")
    with expect(VolumeFileError, f"v{suffix}", "10 bytes", "expected 64 bytes", "(2, 4, 4)", "uint16"):
        load(side)


def test_size_mismatch_too_big_gz(tmp_path):
    write_raw(tmp_path / "v.raw.gz", np.zeros(100, np.uint8))
    with expect(VolumeFileError, "v.raw.gz", "decompresses to more than the 8 bytes"):
        load(write_sidecar(tmp_path, "v", (2, 2, 2), "uint8"))


def test_size_mismatch_hints_at_gzip(tmp_path):
    (tmp_path / "v.raw").write_bytes(gzip.compress(bytes(1000)))
    with expect(VolumeFileError, "v.raw", "looks gzip-compressed"):
        load(write_sidecar(tmp_path, "v", (10, 10, 10), "uint8"))


def test_truncated_gzip(tmp_path):
    blob = gzip.compress(np.random.default_rng(0).integers(0, 255, 4000, dtype=np.uint8).tobytes())
    (tmp_path / "v.raw.gz").write_bytes(blob[: len(blob) // 2])
    with expect(VolumeFileError, "v.raw.gz", "corrupt or truncated gzip"):
        load(write_sidecar(tmp_path, "v", (10, 20, 20), "uint8"))


def test_corrupt_gzip(tmp_path):
    blob = bytearray(gzip.compress(bytes(range(256)) * 4))
    blob[-6] ^= 0xFF  # break the CRC
    (tmp_path / "v.raw.gz").write_bytes(bytes(blob))
    with expect(VolumeFileError, "v.raw.gz", "corrupt or truncated gzip"):
        load(write_sidecar(tmp_path, "v", (4, 16, 16), "uint8"))


def test_gz_name_without_gzip_magic(tmp_path):
    (tmp_path / "v.raw.gz").write_bytes(bytes(8))
    with expect(VolumeFileError, "v.raw.gz", "gzip", "1f 8b"):
        load(write_sidecar(tmp_path, "v", (2, 2, 2), "uint8"))


def test_bad_npy(tmp_path):
    (tmp_path / "junk.npy").write_bytes(b"this is not numpy")
    with expect(VolumeFileError, "junk.npy", "not a .npy file"):
        load(tmp_path / "junk.npy")
    np.savez(tmp_path / "arch.npz", a=sample("uint8"))
    (tmp_path / "arch.npz").rename(tmp_path / "arch.npy")
    with expect(VolumeFileError, "arch.npy", ".npz archive"):
        load(tmp_path / "arch.npy")
    np.save(tmp_path / "cut.npy", sample("float32"))
    (tmp_path / "cut.npy").write_bytes((tmp_path / "cut.npy").read_bytes()[:-10])
    for mmap in (False, True):
        with expect(VolumeFileError, "cut.npy"):
            load(tmp_path / "cut.npy", mmap=mmap)


def test_unsupported_suffix(tmp_path):
    (tmp_path / "v.png").write_bytes(b"x")
    with expect(VolumeFileError, "v.png", "'.png'", ".npy", ".nrrd", ".nii.gz", ".zarr"):
        load(tmp_path / "v.png")


# ---------------------------------------------------------------- errors: JSON sidecar

@pytest.mark.parametrize("suffix", [".raw", ".raw.gz"])
def test_raw_without_sidecar(tmp_path, suffix):
    write_raw(tmp_path / f"lonely{suffix}", np.zeros(8, np.uint8))
    with expect(VolumeFileError, f"lonely{suffix}", tmp_path / "lonely.json"):
        load(tmp_path / f"lonely{suffix}")


def test_json_does_not_parse(tmp_path):
    (tmp_path / "v.json").write_text('{\n  "shape_zyx": [2, 2, 2],\n  "dtype": "uint8",,\n}')
    with expect(VolumeFileError, "v.json", "not valid JSON at line 3"):
        load(tmp_path / "v.json")


def test_json_not_an_object(tmp_path):
    (tmp_path / "v.json").write_text("[2, 2, 2]")
    with expect(VolumeFileError, "v.json", "JSON object"):
        load(tmp_path / "v.json")


@pytest.mark.parametrize("field", ["shape_zyx", "dtype"])
def test_json_missing_field(tmp_path, field):
    meta = {"shape_zyx": [2, 2, 2], "dtype": "uint8"}
    del meta[field]
    (tmp_path / "v.json").write_text(json.dumps(meta))
    with expect(VolumeFileError, "v.json", f"missing required field '{field}'"):
        load(tmp_path / "v.json")


@pytest.mark.parametrize("field, value", [
    ("shape_zyx", "2x2x2"), ("shape_zyx", [2, 2]), ("shape_zyx", [2, 2.5, 2]), ("shape_zyx", [2, True, 2]),
    ("dtype", 8), ("spacing_zyx", 1.0), ("spacing_zyx", [1, "a", 1]), ("name", 7), ("byte_order", "middle"),
    ("data_file", ["a.raw"]),
])
def test_json_wrong_typed_field(tmp_path, field, value):
    write_raw(tmp_path / "v.raw", np.zeros(8, np.uint8))
    meta = {"shape_zyx": [2, 2, 2], "dtype": "uint8", field: value}
    (tmp_path / "v.json").write_text(json.dumps(meta))
    with expect(VolumeFileError, "v.json", f"'{field}'"):
        load(tmp_path / "v.json")


def test_json_unknown_dtype(tmp_path):
    write_sidecar(tmp_path, "v", (2, 2, 2), "float64")
    with expect(VolumeFileError, "v.json", "'float64'", "uint8"):
        load(tmp_path / "v.json")


def test_json_non_positive_shape(tmp_path):
    write_sidecar(tmp_path, "v", (4, 0, -1), "uint8")
    with expect(VolumeFileError, "v.json", "shape_zyx", "[4, 0, -1]"):
        load(tmp_path / "v.json")


def test_json_data_file_missing(tmp_path):
    side = write_sidecar(tmp_path, "v", (2, 2, 2), "uint8")
    with expect(VolumeFileError, "v.json", "v.raw.gz", "v.raw"):
        load(side)
    side = write_sidecar(tmp_path, "w", (2, 2, 2), "uint8", data_file="gone.bin")
    with expect(VolumeFileError, "gone.bin", "not found", "data_file"):
        load(side)


def test_load_raw_bad_arguments(tmp_path):
    write_raw(tmp_path / "x.raw", np.zeros(8, np.uint8))
    with expect(VolumeFileError, "x.raw", "'complex64'"):
        load_raw(tmp_path / "x.raw", (2, 2, 2), "complex64")
    with expect(VolumeFileError, "x.raw", "shape_zyx", "[2, 0, 2]"):
        load_raw(tmp_path / "x.raw", (2, 0, 2), "uint8")
    with expect(VolumeFileError, "x.raw", "'weird'"):
        load_raw(tmp_path / "x.raw", (2, 2, 2), "uint8", byte_order="weird")
    with expect(VolumeFileError, "x.raw", "holds 8 bytes", "expected 16 bytes"):
        load_raw(tmp_path / "x.raw", (2, 2, 2), "int16")


# ---------------------------------------------------------------- errors: NRRD

@pytest.mark.parametrize("field", ["type", "dimension", "sizes", "encoding", "endian"])
def test_nrrd_missing_required_field(tmp_path, field):
    arr = sample("uint16")
    header = "".join(line + "\n" for line in nrrd_header(arr).splitlines() if not line.startswith(field + ":"))
    (tmp_path / "v.nrrd").write_bytes(header.encode() + b"\n" + nrrd_payload(arr))
    with expect(VolumeFileError, "v.nrrd", f"'{field}'"):
        load(tmp_path / "v.nrrd")


@pytest.mark.parametrize("encoding", ["bzip2", "ascii", "hex"])
def test_nrrd_unsupported_encoding(tmp_path, encoding):
    arr = sample("uint8")
    (tmp_path / "v.nrrd").write_bytes(nrrd_header(arr, encoding).encode() + b"\n" + nrrd_payload(arr))
    with expect(VolumeFileError, "v.nrrd", f"'{encoding}'", "raw, gzip"):
        load(tmp_path / "v.nrrd")


@pytest.mark.parametrize("bad, match", [
    ("type: double", "'double'"), ("dimension: 2", "dimension must be 3, got 2"),
    ("sizes: 5 4", "'sizes'"), ("sizes: 5 0 3", "'sizes' must be positive and at most 2147483647 (voxels per axis), got [5, 0, 3]"), ("endian: middle", "'middle'"),
    ("line skip: 2", "line skip 2"), ("byte skip: -3", "byte skip -3"), ("spacings: 1 x 1", "'spacings'"),
    ("space directions: (1,0,0) none none", "'space directions'"),
    ("space: mars", "'space' is 'mars', not one of NRRD's spaces"),
])
def test_nrrd_bad_field_value(tmp_path, bad, match):
    arr = sample("uint8")
    key = bad.split(":")[0]
    lines = [line for line in nrrd_header(arr).splitlines() if not line.startswith(key + ":")] + [bad]
    (tmp_path / "v.nrrd").write_bytes(("\n".join(lines) + "\n\n").encode() + nrrd_payload(arr))
    with expect(VolumeFileError, "v.nrrd", match):
        load(tmp_path / "v.nrrd")


@pytest.mark.parametrize("space", ["left-posterior-superior", "RAS", "scanner-xyz", "3D-right-handed"])
def test_nrrd_spaces_of_the_format_are_read(tmp_path, space):
    arr = sample("uint8")
    (tmp_path / "v.nrrd").write_bytes(nrrd_header(arr, extra=[f"space: {space}"]).encode() + b"\n" + nrrd_payload(arr))
    assert np.array_equal(np.asarray(load(tmp_path / "v.nrrd").data), arr)


def test_nrrd_not_a_nrrd(tmp_path):
    (tmp_path / "v.nrrd").write_bytes(b"P5 junk\n")
    with expect(VolumeFileError, "v.nrrd", "not a NRRD file"):
        load(tmp_path / "v.nrrd")


def test_nrrd_malformed_line(tmp_path):
    (tmp_path / "v.nhdr").write_text("NRRD0004\ntype uchar\n")
    with expect(VolumeFileError, "v.nhdr", "line 2", "type uchar"):
        load(tmp_path / "v.nhdr")


def test_nhdr_without_data_file(tmp_path):
    (tmp_path / "v.nhdr").write_text(nrrd_header(sample("uint8")))
    with expect(VolumeFileError, "v.nhdr", "'data file'"):
        load(tmp_path / "v.nhdr")


def test_nhdr_detached_data_file_missing(tmp_path):
    (tmp_path / "v.nhdr").write_text(nrrd_header(sample("uint8"), extra=["data file: missing.raw"]))
    with expect(VolumeFileError, tmp_path / "missing.raw", "not found", "v.nhdr"):
        load(tmp_path / "v.nhdr")


def test_nrrd_attached_data_truncated(tmp_path):
    arr = sample("float32")
    (tmp_path / "v.nrrd").write_bytes(nrrd_header(arr).encode() + b"\n" + nrrd_payload(arr)[:-4])
    with expect(VolumeFileError, "v.nrrd", "holds 236 bytes", "expected 240 bytes"):
        load(tmp_path / "v.nrrd")


# ---------------------------------------------------------------- errors: the voxel data itself

def test_nan_float_volume(tmp_path):
    arr = sample("float32")
    arr[1, 2, 3] = np.nan
    write_raw(tmp_path / "v.raw", arr)
    with expect(VolumeDataError, "v.json", "NaN", "(1, 2, 3)"):
        load(write_sidecar(tmp_path, "v", arr.shape, "float32"))
    np.save(tmp_path / "n.npy", arr)
    with expect(VolumeDataError, "n.npy", "NaN"):
        load(tmp_path / "n.npy")


@pytest.mark.parametrize("bad", [np.inf, -np.inf])
def test_infinite_float_volume(bad):
    arr = sample("float32")
    arr[0, 1, 2] = bad
    with expect(VolumeDataError, "infinite", "(0, 1, 2)"):
        tc.Volume(arr)


def test_nan_found_in_a_later_slab_of_a_mapped_volume(tmp_path, monkeypatch):
    """The finite check runs a slab at a time over mapped data; the position is the volume's."""
    import tilecast.slabs as slabs
    monkeypatch.setattr(slabs, "SLAB_BYTES", 1)          # one z slice per slab
    arr = sample("float32")
    arr[-1, 0, 1] = np.nan
    np.save(tmp_path / "n.npy", arr)
    with expect(VolumeDataError, "n.npy", "NaN", f"({arr.shape[0] - 1}, 0, 1)"):
        load(tmp_path / "n.npy", mmap=True)


def test_large_files_are_mapped_by_default(tmp_path, monkeypatch):
    monkeypatch.setattr(tio, "MMAP_THRESHOLD", 1)
    arr = sample("uint16")
    write_raw(tmp_path / "v.raw", arr)
    vol = load(write_sidecar(tmp_path, "v", arr.shape, "uint16"))
    assert isinstance(vol.data, np.memmap) and np.array_equal(vol.data, arr)
    assert not isinstance(load(tmp_path / "v.json", mmap=False).data, np.memmap)
    monkeypatch.setattr(tio, "MMAP_THRESHOLD", arr.nbytes + 1)
    assert not isinstance(load(tmp_path / "v.json").data, np.memmap)


@pytest.mark.parametrize("spacing", [(0, 1, 1), (1, -2, 1), (1, 1, np.nan), (1, 1, np.inf), (1, 2)])
def test_bad_spacing_in_the_python_api(spacing):
    with expect(VolumeDataError, "spacing_zyx"):
        tc.Volume(np.zeros((3, 3, 3), np.uint8), spacing=spacing)


@pytest.mark.parametrize("shape", [(1, 4, 4), (4, 4, 1)])
def test_axis_below_two_voxels(tmp_path, shape):
    arr = np.zeros(shape, np.uint8)
    write_raw(tmp_path / "v.raw", arr)
    with expect(VolumeDataError, "v.json", "at least 2 voxels"):
        load(write_sidecar(tmp_path, "v", shape, "uint8"))
    np.save(tmp_path / "n.npy", arr)
    with expect(VolumeDataError, "n.npy", "at least 2 voxels"):
        load(tmp_path / "n.npy")


def test_npy_wrong_ndim_or_dtype(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((4, 4), np.uint8))
    with expect(VolumeDataError, "3-D"):
        load(tmp_path / "flat.npy")
    np.save(tmp_path / "f64.npy", np.zeros((2, 2, 2)))
    with expect(VolumeDataError, "float64"):
        load(tmp_path / "f64.npy")


def test_errors_are_tilecast_errors():
    # The CLI relies on this to turn every bad-input failure into one line and exit code 2.
    assert issubclass(VolumeFileError, TilecastError) and issubclass(VolumeDataError, TilecastError)
    assert set(tio.DTYPE_NAMES) == set(NRRD_TYPE)


# ---------------------------------------------------------------- hostile input (issue 15)

def within(seconds, fn, *args, unblock=(), **kwargs):
    """fn(*args, **kwargs) on a thread: returns what it returns, raises what it raises, and fails the
    test instead of hanging the suite if it still runs after `seconds`. Opening a FIFO blocks until
    a writer comes, so the FIFOs in `unblock` are then opened for writing and closed: the thread ends."""
    box = {}

    def run():
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as e:  # handed to the test below
            box["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        for fifo in unblock:
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        thread.join(5)
        pytest.fail(f"{getattr(fn, '__name__', fn)} still ran after {seconds} s (blocked on a FIFO?)")
    if "error" in box:
        raise box["error"]
    return box["value"]


def cli_error(argv, capsys, seconds=60, unblock=()):
    """The stderr of `tilecast ARGV`, which must exit 2 with one 'tilecast: error:' line."""
    code = within(seconds, cli_main, [str(a) for a in argv], unblock=unblock)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("tilecast: error: ") and "Traceback" not in err, err
    return err


def write_nhdr(folder, arr, *extra, name="v.nhdr", encoding="raw"):
    path = folder / name
    path.write_text(nrrd_header(arr, encoding, extra=extra))
    return path


# -- 1. NRRD multi-file headers: the number of files comes from the sizes, names are made lazily

def test_nrrd_pattern_naming_more_files_than_the_sizes_is_refused_at_once(tmp_path, capsys):
    arr = sample("uint8")                                      # sizes 5 4 3: 3 files of one slice each
    # The header asked for 1e8 names (6 GB); 1e6 shows the same, and costs a regression 0.3 GB.
    header = write_nhdr(tmp_path, arr, "data file: slice%03d.raw 0 1000000 1 2")
    tracemalloc.start()
    try:
        with expect(VolumeFileError, "v.nhdr", "'data file'", "names 1000001 files", "'sizes' 5 4 3",
                    "needs 3 files"):
            load(header)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20, peak                                # no list of names
    assert "names 1000001 files" in cli_error(["info", header, "--no-cache"], capsys)


def test_nrrd_pattern_names_are_made_as_they_are_checked(tmp_path):
    """Sizes that do call for a million files: the first missing one stops it, before any list."""
    (tmp_path / "v.nhdr").write_text("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 1000000\n"
                                     "encoding: raw\ndata file: s%06d.raw 0 999999 1\n")
    (tmp_path / "s000000.raw").write_bytes(bytes(4))
    tracemalloc.start()
    try:
        with expect(VolumeFileError, "s000001.raw", "not found", "'data file' in", "v.nhdr"):
            load(tmp_path / "v.nhdr")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20, peak


def test_nrrd_list_must_name_as_many_files_as_the_sizes_need(tmp_path):
    arr = sample("uint8")                                      # 60 bytes: 3 slices of 20
    for i in (0, 1):                                           # the right total in the wrong 2 files
        (tmp_path / f"p{i}").write_bytes(arr.reshape(-1)[30 * i:30 * i + 30].tobytes())
    with expect(VolumeFileError, "v.nhdr", "names 2 files", "needs 3 files"):
        load(write_nhdr(tmp_path, arr, "data file: LIST", "p0", "p1"))
    with expect(VolumeFileError, "v.nhdr", "names more than 3 files", "needs 3 files"):
        load(write_nhdr(tmp_path, arr, "data file: LIST", *["p0"] * 5000))


def test_nrrd_subdim_sets_how_much_each_file_holds(tmp_path):
    arr = sample("int16")                                      # shape (3, 4, 5)
    rows = arr.reshape(-1, arr.shape[2])
    for i, row in enumerate(rows):                             # subdim 1: one row of x a file
        (tmp_path / f"r{i}").write_bytes(nrrd_payload(row))
    assert np.array_equal(load(write_nhdr(tmp_path, arr, f"data file: r%d 0 {len(rows) - 1} 1 1")).data, arr)
    (tmp_path / "all").write_bytes(nrrd_payload(arr))          # subdim 3: one file holds everything
    assert np.array_equal(load(write_nhdr(tmp_path, arr, "data file: LIST 3", "all")).data, arr)
    with expect(VolumeFileError, "v.nhdr", "names 12 files", "3 axes per file needs 1 file"):
        load(write_nhdr(tmp_path, arr, f"data file: r%d 0 {len(rows) - 1} 1 3"))
    with expect(VolumeFileError, "v.nhdr", "axes per file must be 1 to 3"):
        load(write_nhdr(tmp_path, arr, "data file: r%d 0 11 1 4"))


@pytest.mark.parametrize("pattern, needle", [
    ("s%099999d 1 3 1", "one integer conversion"),             # a 100 kB name, three times
    ("s%s 1 3 1", "one integer conversion"), ("s%d%d 1 3 1", "one integer conversion"),
    ("s%d 1 3 0", "names no files"), ("s%d 3 1 1", "names no files"), ("s%d 1 x 1", "must be integers"),
])
def test_nrrd_bad_name_patterns(tmp_path, pattern, needle):
    with expect(VolumeFileError, "v.nhdr", "'data file'", needle):
        load(write_nhdr(tmp_path, sample("uint8"), f"data file: {pattern}"))


# -- 2. FIFOs, devices and sockets are refused before anything opens them

def _fifo(path):
    os.mkfifo(path)
    return path


def _device(path):
    path.symlink_to(os.devnull)                                # a character device, through a symlink
    return path


def _socket(path):
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(path))
    sock.close()                                               # the socket file stays
    return path


NON_REGULAR = {"fifo": (_fifo, "is a FIFO, not a regular file"),
               "device": (_device, "is a character device, not a regular file"),
               "socket": (_socket, "is a socket, not a regular file")}


def _volume_cases(tmp_path, make):
    """(the file to load, the non-regular file made with `make`) for every path the readers open."""
    arr = sample("uint8")
    cases = {}
    for name in ("v.npy", "v.json", "v.nrrd", "v.nhdr"):       # the volume file itself
        cases[name] = (make(tmp_path / name),) * 2
    folder = tmp_path / "side"
    folder.mkdir()
    cases["sidecar data_file"] = (write_sidecar(folder, "a", arr.shape, "uint8", data_file="a.bin"),
                                  make(folder / "a.bin"))
    cases["raw next to its sidecar"] = (write_sidecar(folder, "b", arr.shape, "uint8"), make(folder / "b.raw"))
    cases["sidecar of a raw"] = (write_raw(folder / "c.raw", arr), make(folder / "c.json"))
    cases["nrrd data file"] = (write_nhdr(folder, arr, "data file: d.raw", name="d.nhdr"), make(folder / "d.raw"))
    (folder / "e0").write_bytes(nrrd_payload(arr[0]))
    cases["nrrd multi-file"] = (write_nhdr(folder, arr, "data file: e%d 0 2 1", name="e.nhdr"), make(folder / "e1"))
    cases["nrrd list"] = (write_nhdr(folder, arr, "data file: LIST", "e0", "e0", "f", name="f.nhdr"),
                          make(folder / "f"))
    return cases


@pytest.mark.parametrize("kind", sorted(NON_REGULAR))
def test_non_regular_files_are_refused_not_opened(tmp_path, kind):
    make, needle = NON_REGULAR[kind]
    for case, (path, bad) in _volume_cases(tmp_path, make).items():
        with expect(VolumeFileError, bad, needle):
            within(10, load, path, unblock=[bad])
    with expect(VolumeFileError, needle):
        within(10, load_raw, make(tmp_path / "w.raw"), (3, 4, 5), "uint8", unblock=[tmp_path / "w.raw"])


def test_fifo_volume_through_the_cli(tmp_path, capsys):
    fifo = _fifo(tmp_path / "v.json")
    err = cli_error(["info", fifo, "--no-cache"], capsys, seconds=10, unblock=[fifo])
    assert f"{fifo}: volume file is a FIFO, not a regular file" in err


def test_symlinks_to_regular_files_still_work(tmp_path):
    arr = sample("uint16")
    write_raw(tmp_path / "real.raw", arr)
    (tmp_path / "link.raw").symlink_to(tmp_path / "real.raw")
    side = write_sidecar(tmp_path, "v", arr.shape, "uint16", data_file="link.raw")
    (tmp_path / "w.json").symlink_to(side)
    assert np.array_equal(load(tmp_path / "w.json").data, arr)


# -- 3. numbers that used to escape validation

@pytest.mark.parametrize("shape, shown", [([10**30, 2, 2], str(10**30)), ([2, 2**31, 2], str(2**31))])
def test_huge_shape_in_a_sidecar(tmp_path, shape, shown):
    write_raw(tmp_path / "v.raw.gz", np.zeros(8, np.uint8))    # gzip: no size to check it against first
    with expect(VolumeFileError, "v.json", "'shape_zyx'", "at most 2147483647", shown):
        load(write_sidecar(tmp_path, "v", shape, "uint8"))


def test_huge_sizes_in_a_nrrd(tmp_path, capsys):
    arr = sample("uint8")
    lines = [ln for ln in nrrd_header(arr, "gzip").splitlines() if not ln.startswith("sizes")]
    path = tmp_path / "v.nrrd"
    path.write_bytes(("\n".join(lines + ["sizes: 99999999999999999999 2 2"]) + "\n\n").encode()
                     + nrrd_payload(arr, "gzip"))
    with expect(VolumeFileError, "v.nrrd", "NRRD field 'sizes'", "99999999999999999999"):
        load(path)
    assert "99999999999999999999" in cli_error(["info", path, "--no-cache"], capsys)


BAD_SPACINGS = [([1e308] * 3, "outside [1e-10, 1e+07]"), ([1e-300, 1, 1], "outside [1e-10, 1e+07]"),
                ([1, 1, 1e5], "largest / smallest spacing is 1e+05"), ([10**400, 1, 1], "positive numbers"),
                ([1, 0, 1], "positive finite"), ([1, 1, float("nan")], "positive finite")]


@pytest.mark.parametrize("spacing, needle", BAD_SPACINGS)
def test_bad_spacing_in_a_sidecar_is_refused_at_load(tmp_path, spacing, needle):
    write_raw(tmp_path / "v.raw", sample("uint8"))
    with expect(VolumeFileError, "v.json", "'spacing_zyx'", needle):
        load(write_sidecar(tmp_path, "v", (3, 4, 5), "uint8", spacing_zyx=spacing))


@pytest.mark.parametrize("field", ["spacings", "space directions"])
@pytest.mark.parametrize("spacing, needle", BAD_SPACINGS[:3] + [([1, 1e-300, 1], "outside"), ([1.0, 0.0, 1.0], "positive")])
def test_bad_spacing_in_a_nrrd_is_refused_at_load(tmp_path, field, spacing, needle):
    arr = sample("uint8")
    sx, sy, sz = spacing[::-1]
    value = f"{sx!r} {sy!r} {sz!r}" if field == "spacings" else f"({sx!r},0,0) (0,{sy!r},0) (0,0,{sz!r})"
    (tmp_path / "v.raw").write_bytes(nrrd_payload(arr))
    with expect(VolumeFileError, "v.nhdr", f"NRRD field '{field}'", needle):
        load(write_nhdr(tmp_path, arr, f"{field}: {value}", "data file: v.raw"))


@pytest.mark.parametrize("spacing, needle", BAD_SPACINGS)
def test_bad_spacing_in_the_python_api_is_refused_the_same_way(spacing, needle):
    with expect(VolumeDataError, "vol", "spacing_zyx", needle):
        tc.Volume(sample("uint8"), spacing=spacing, name="vol")


@pytest.mark.parametrize("spacing", [(1e-10,) * 3, (1e7,) * 3, (1.0, 1.0, 1e4), (2e-10, 1e-10, 5e-7)])
def test_spacing_at_the_bounds_is_accepted(tmp_path, spacing):
    assert tc.Volume(sample("uint8"), spacing=spacing).spacing == spacing
    write_raw(tmp_path / "x.raw", sample("uint8"))
    assert load_raw(tmp_path / "x.raw", (3, 4, 5), "uint8", spacing=spacing).spacing == spacing


def test_bad_spacing_through_load_raw_and_the_cli(tmp_path, capsys):
    write_raw(tmp_path / "x.raw", sample("uint8"))
    with expect(VolumeFileError, "x.raw", "spacing", "outside"):
        load_raw(tmp_path / "x.raw", (3, 4, 5), "uint8", spacing=(1e308, 1, 1))
    write_raw(tmp_path / "v.raw", sample("uint8"))
    side = write_sidecar(tmp_path, "v", (3, 4, 5), "uint8", spacing_zyx=[1e308] * 3)
    err = cli_error(["info", side, "--no-cache"], capsys)
    assert "'spacing_zyx' [1e+308, 1e+308, 1e+308] lies outside" in err
    side.write_text(json.dumps({"shape_zyx": [3, 4, 5], "dtype": "uint8", "spacing_zyx": [1e-300, 1, 1]}))
    assert "1e-300" in cli_error(["info", side, "--no-cache"], capsys)


# -- 4. JSON the parser cannot take

@pytest.mark.parametrize("text, needle", [
    ("[" * 100000, "nested too deeply"),
    ('{"shape_zyx": [' + "1" * 5000 + ', 2, 2], "dtype": "uint8"}', "digits"),
])
def test_json_sidecar_the_parser_cannot_take(tmp_path, capsys, text, needle):
    (tmp_path / "v.json").write_text(text)
    with expect(VolumeFileError, "v.json", "not valid JSON", needle):
        load(tmp_path / "v.json")
    assert needle in cli_error(["info", tmp_path / "v.json", "--no-cache"], capsys)


def test_json_sidecar_too_big(tmp_path):
    write_raw(tmp_path / "v.raw", np.zeros(8, np.uint8))
    side = write_sidecar(tmp_path, "v", (2, 2, 2), "uint8")
    side.write_text(side.read_text() + " " * tio.MAX_SIDECAR_BYTES)
    with expect(VolumeFileError, "v.json", f"larger than {tio.MAX_SIDECAR_BYTES} bytes"):
        load(side)


# -- 5. sizes that would make the readers read (or allocate) far more than the files hold

def test_gzip_bomb_reads_at_most_one_byte_past_the_declared_size(tmp_path, monkeypatch, capsys):
    (tmp_path / "v.raw.gz").write_bytes(gzip.compress(bytes(64 << 20)))   # 64 MiB of zeros in 64 kB
    side = write_sidecar(tmp_path, "v", (2, 2, 2), "uint8")
    asked = []
    real_read = gzip.GzipFile.read
    monkeypatch.setattr(gzip.GzipFile, "read", lambda self, n=-1: asked.append(n) or real_read(self, n))
    with expect(VolumeFileError, "v.raw.gz", "decompresses to more than the 8 bytes"):
        load(side)
    assert min(asked) > 0 and sum(asked) == 8 + 1, asked       # the 8 bytes, then one to see there are more
    assert "more than the 8 bytes" in cli_error(["info", side, "--no-cache"], capsys)


@pytest.mark.parametrize("where", ["sidecar", "nrrd", "nrrd byte skip"])
def test_gzip_too_small_for_the_declared_size_is_refused_before_reading(tmp_path, where):
    arr = sample("uint8")
    if where == "sidecar":
        write_raw(tmp_path / "v.raw.gz", arr)
        path = write_sidecar(tmp_path, "v", (2000, 2000, 2000), "uint8")
    else:
        sizes, skip = ("2000 2000 2000", 0) if where == "nrrd" else ("5 4 3", 10**12)
        lines = [ln for ln in nrrd_header(arr, "gzip").splitlines() if not ln.startswith("sizes")]
        path = tmp_path / "v.nrrd"
        path.write_bytes(("\n".join(lines + [f"sizes: {sizes}", f"byte skip: {skip}"]) + "\n\n").encode()
                         + nrrd_payload(arr, "gzip"))
    data = "v.raw.gz" if where == "sidecar" else "v.nrrd"
    with expect(VolumeFileError, data, "bytes of gzip data cannot hold", "gzip expands at most 1032x"):
        load(path)


def test_nrrd_byte_skip_past_the_end_of_the_data(tmp_path):
    arr = sample("uint8")
    (tmp_path / "v.raw").write_bytes(nrrd_payload(arr))
    with expect(VolumeFileError, "v.raw", "byte skip 1000 goes past the end of its 60 bytes"):
        load(write_nhdr(tmp_path, arr, "byte skip: 1000", "data file: v.raw"))


# ---------------------------------------------------------------- slab sources (out of core)

def test_volume_takes_a_slab_source(monkeypatch):
    """A slab source is read a few z slices at a time, never whole, and gives the array's range,
    content digest and index."""
    import tilecast.slabs as slabs
    from tilecast.preprocess import _build, content_digest
    monkeypatch.setattr(slabs, "SLAB_BYTES", 1)          # one z slice per slab for the passes that read
    arr = sample("int16", shape=(17, 12, 10))
    reads = []

    def read(z0, z1):
        reads.append(z1 - z0)
        return arr[z0:z1].copy()
    src = slabs.SlabView(arr.shape, arr.dtype, read)
    vol = tc.Volume(src, spacing=(2.0, 1.0, 0.5))
    assert vol.data is src and vol.nbytes == arr.nbytes
    assert vol.value_range == (float(arr.min()), float(arr.max())) and max(reads) == 1
    assert content_digest(src) == content_digest(arr)
    reads.clear()
    whole, sliced = _build(tc.Volume(arr, (2.0, 1.0, 0.5)), 4), _build(vol, 4, slab_budget=1)
    assert max(reads) < arr.shape[0]
    for name in ("brick_of", "brick_density", "brick_gradient", "histogram"):
        assert np.array_equal(getattr(whole, name), getattr(sliced, name)), name


def test_slab_source_that_breaks_the_protocol():
    import tilecast.slabs as slabs
    arr = sample("uint8")
    src = slabs.SlabView(arr.shape, arr.dtype, lambda z0, z1: arr[z0:z1, :2])
    with expect(VolumeDataError, "z slices 0:", "shape (3, 2, 5)"):
        tc.Volume(src)


def test_mapped_pages_are_found_through_base(tmp_path):
    """slabs releases a memmap's pages through ndarray.base, for views of it too (a NIfTI transpose)."""
    import mmap as mmap_module
    import tilecast.slabs as slabs
    np.save(tmp_path / "m.npy", np.asfortranarray(sample("uint16")))
    mapped = np.load(tmp_path / "m.npy", mmap_mode="r")
    assert isinstance(slabs._mapping(np.asarray(mapped.T[0:2])), mmap_module.mmap)
    assert slabs._mapping(np.asarray(sample("uint16"))[0:2]) is None
    assert np.array_equal(slabs.read_rows(mapped.T, 1, 3), sample("uint16").T[1:3])


def test_load_without_the_range_pass_reads_no_voxel_and_cannot_be_indexed(tmp_path):
    """range_pass=False (distributed.py's bricks): the range stays unknown, even for data holding
    NaN, and build_index refuses such a volume rather than index a guessed range."""
    data = np.zeros((4, 5, 6), np.float32)
    data[1, 2, 3] = np.nan
    np.save(tmp_path / "nan.npy", data)
    with pytest.raises(tc.VolumeDataError, match="NaN"):
        tc.load(tmp_path / "nan.npy", cache=False)
    vol = tc.load(tmp_path / "nan.npy", cache=False, range_pass=False)
    assert vol.value_range is None and vol.background is None and vol.shape == (4, 5, 6)
    with pytest.raises(tc.VolumeDataError, match="range_pass=False"):
        tc.build_index(vol, cache=False)


def test_sidecar_empty_data_file_field_is_named(tmp_path):
    """data_file "" was read as the folder '.': 'data file is a directory'."""
    arr = sample("uint8")
    write_raw(tmp_path / "v.raw", arr)
    path = write_sidecar(tmp_path, "v", arr.shape, "uint8", data_file="")
    with expect(VolumeFileError, "v.json", "field 'data_file' is empty"):
        load(path)


def test_sidecar_default_data_file_that_is_a_link_loop_is_named(tmp_path):
    """NAME.raw a link to itself was reported as 'data file not found'."""
    arr = sample("uint8")
    path = write_sidecar(tmp_path, "v", arr.shape, "uint8")
    (tmp_path / "v.raw").symlink_to(tmp_path / "v.raw")
    with expect(VolumeFileError, "v.raw", "symbolic links"):
        load(path)
