"""Tests for tilecast.io: round trips for every format and dtype, the shared real datasets, and one test
per user error, checking that the message names the file / field / value at fault."""
import builtins
import gzip
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

import tilecast as tc
from tilecast import io as tio
from tilecast.errors import TilecastError, VolumeDataError, VolumeFileError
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
    with expect(VolumeFileError, "v.raw.gz", "decompresses to 100 bytes", "expected 8 bytes"):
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
    (tmp_path / "v.tiff").write_bytes(b"x")
    with expect(VolumeFileError, "v.tiff", "'.tiff'", ".npy", ".nrrd"):
        load(tmp_path / "v.tiff")


# ---------------------------------------------------------------- errors: JSON sidecar

@pytest.mark.parametrize("suffix", [".raw", ".raw.gz"])
def test_raw_without_sidecar(tmp_path, suffix):
    write_raw(tmp_path / f"lonely{suffix}", np.zeros(8, np.uint8))
    with expect(VolumeFileError, f"lonely{suffix}", tmp_path / "lonely.json"):
        load(tmp_path / f"lonely{suffix}")


def test_json_does_not_parse(tmp_path):
    (tmp_path / "v.json").write_text('{\n  "shape_zyx": [2, 2, 2],\n  "dtype": "uint8",,\n}')
    with expect(VolumeFileError, "v.json", "invalid JSON at line 3"):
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
    ("sizes: 5 4", "'sizes'"), ("sizes: 5 0 3", "'5 0 3'"), ("endian: middle", "'middle'"),
    ("line skip: 2", "line skip 2"), ("byte skip: -3", "byte skip -3"), ("spacings: 1 x 1", "'spacings'"),
    ("space directions: (1,0,0) none none", "'space directions'"),
])
def test_nrrd_bad_field_value(tmp_path, bad, match):
    arr = sample("uint8")
    key = bad.split(":")[0]
    lines = [line for line in nrrd_header(arr).splitlines() if not line.startswith(key + ":")] + [bad]
    (tmp_path / "v.nrrd").write_bytes(("\n".join(lines) + "\n\n").encode() + nrrd_payload(arr))
    with expect(VolumeFileError, "v.nrrd", match):
        load(tmp_path / "v.nrrd")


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
