"""Hostile input found by a fuzzing pass over the CLI (2026-12-18): outputs that would overwrite an
input or each other, output names the file system cannot hold, a non-finite background, constant
volumes of huge values, shading weights float32 cannot hold, volumes too large for the kernels'
indices, and frames too large for the memory. Each gets `tilecast: error:` and exit 2 before the
expensive work, or renders right; never a traceback, a hang or NaN pixels with exit 0."""
from __future__ import annotations

import json

import numpy as np
import pytest

import tilecast as tc
from conftest import run_cli
from tilecast.errors import VolumeDataError


def _volume(tmp_path, name="v", value=None, dtype=np.uint8, shape=(12, 13, 14)):
    """A raw + JSON sidecar volume: noise, or every voxel `value`."""
    rng = np.random.default_rng(5)
    data = (np.full(shape, value, dtype) if value is not None
            else rng.integers(0, 255, size=shape).astype(dtype))
    data.tofile(tmp_path / f"{name}.raw")
    (tmp_path / f"{name}.json").write_text(json.dumps({"shape_zyx": list(shape), "dtype": np.dtype(dtype).name,
                                                       "data_file": f"{name}.raw"}))
    return tmp_path / f"{name}.json"


# -- outputs apart from the inputs and from each other ------------------------------------------------

def test_output_over_the_input_volume_is_refused(tmp_path, capsys):
    vol = tmp_path / "vol.npy"
    np.save(vol, np.random.default_rng(1).integers(0, 255, (10, 11, 12)).astype(np.uint8))
    before = vol.read_bytes()
    code, cap = run_cli(["render", vol, "--size", "8", "-o", vol, "--no-cache"], capsys)
    assert code == 2 and "is also the input" in cap.err and "vol.npy" in cap.err
    assert vol.read_bytes() == before


@pytest.mark.parametrize("which", ["sidecar", "data", "link"])
def test_stats_or_image_over_a_volume_file_is_refused(which, tmp_path, capsys):
    """--stats onto the sidecar, -o onto the data file (renamed .npy so the suffix passes), or onto a
    link to the sidecar: found through the files the volume was read from."""
    vol = _volume(tmp_path)
    if which == "data":
        (tmp_path / "v.raw").rename(tmp_path / "v.npy")
        vol.write_text(json.dumps({"shape_zyx": [12, 13, 14], "dtype": "uint8", "data_file": "v.npy"}))
        argv = ["-o", tmp_path / "v.npy"]
    elif which == "sidecar":
        argv = ["-o", tmp_path / "o.npy", "--stats", vol]
    else:
        (tmp_path / "link.json").symlink_to(vol)
        argv = ["-o", tmp_path / "o.npy", "--stats", tmp_path / "link.json"]
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file() and not p.is_symlink()}
    code, cap = run_cli(["render", vol, "--size", "8", "--no-cache", *argv], capsys)
    assert code == 2 and "is also the input" in cap.err, cap.err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file() and not p.is_symlink()} == before


def test_output_over_the_tf_table_file_and_two_outputs_in_one_place(tmp_path, capsys):
    vol = _volume(tmp_path)
    table = np.zeros((4, 4), np.float32)
    table[:, 3] = 0.1
    np.save(tmp_path / "t.npy", table)
    (tmp_path / "tf.json").write_text(json.dumps({"density_range": [0, 255], "gradient_range": [0, 100],
                                                   "table_file": "t.npy"}))
    code, cap = run_cli(["render", vol, "--tf", tmp_path / "tf.json", "-o", tmp_path / "t.npy"], capsys)
    assert code == 2 and "is also the input" in cap.err and "t.npy" in cap.err
    assert np.array_equal(np.load(tmp_path / "t.npy"), table)
    code, cap = run_cli(["render", vol, "-o", tmp_path / "o.png", "--stats", tmp_path / "o.png"], capsys)
    assert code == 2 and "another output" in cap.err and not (tmp_path / "o.png").exists()
    code, cap = run_cli(["histogram", vol, "--tf", tmp_path / "tf.json", "-o", tmp_path / "tf.json"], capsys)
    assert code == 2 and "tf.json" in cap.err


def test_output_names_the_file_system_cannot_hold(tmp_path, capsys):
    vol = _volume(tmp_path)
    for name in ("a" * 300 + ".png", "b" * 250 + ".png"):     # too long itself; too long with the temporary's additions
        code, cap = run_cli(["render", vol, "--size", "8", "-o", tmp_path / name], capsys)
        assert code == 2 and "tilecast: error:" in cap.err and "Traceback" not in cap.err, cap.err
    code, cap = run_cli(["render", vol, "--size", "8", "-o", f"{tmp_path / 'x.png'}/"], capsys)
    assert code == 2 and "names a folder" in cap.err and not (tmp_path / "x.png").exists()


# -- values ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_background_is_refused(value, tmp_path, capsys):
    vol = _volume(tmp_path)
    for cmd in (["render", vol, "--size", "8", "-o", tmp_path / "o.png"], ["info", vol]):
        code, cap = run_cli([*cmd, f"--background={value}"], capsys)
        assert code == 2 and "background must be a finite number" in cap.err, cap.err
    with pytest.raises(VolumeDataError, match="background"):
        tc.Volume(np.zeros((2, 2, 2), np.uint8), background=float(value))


@pytest.mark.parametrize("value", [1e16, 1e20, -5e5])
def test_constant_volume_of_large_values_renders(value, tmp_path, capsys):
    """The histogram span around a constant value was value +- 0.5, which is no span at 1e16 (float64
    ulp 2): the automatic TF divided by zero. Now the span stays one in float32, and both the
    automatic TF and MIP's grey ramp render, with finite pixels."""
    from tilecast.preprocess import histogram_density_range
    lo, hi = histogram_density_range((value, value))
    assert np.float32(lo) < np.float32(value) < np.float32(hi)
    vol = _volume(tmp_path, value=value, dtype=np.float32)
    for extra in ([], ["--blend", "mip"]):
        code, cap = run_cli(["render", vol, "--size", "16", "-o", tmp_path / "o.npy", "--no-cache", *extra], capsys)
        assert code == 0, cap.err
        assert np.isfinite(np.load(tmp_path / "o.npy")).all()


def test_shading_values_beyond_float32_are_refused(tmp_path, capsys):
    """shininess 1e300 is infinite in the kernels' float32 and gave NaN pixels with exit 0."""
    vol = _volume(tmp_path)
    for bad in ("shininess=1e300", "specular=1e7", "ambient=-1", "shininess=0"):
        code, cap = run_cli(["render", vol, "--size", "8", "-o", tmp_path / "o.npy", "--shading", bad], capsys)
        assert code == 2 and "must be a number in" in cap.err, (bad, cap.err)
    code, cap = run_cli(["render", vol, "--size", "16", "-o", tmp_path / "o.npy", "--shading", "shininess=1e6",
                         "--no-cache"], capsys)
    assert code == 0, cap.err
    assert np.isfinite(np.load(tmp_path / "o.npy")).all()


# -- sizes -----------------------------------------------------------------------------------------

class _UnreadableSlabs:
    """A slab source of a given shape whose voxels must never be read."""
    dtype = np.dtype(np.uint8)

    def __init__(self, shape):
        self.shape = shape

    def __getitem__(self, key):
        pytest.fail("the voxels were read before the size was refused")


def test_volume_too_large_for_the_kernels_indices_is_refused_unread():
    """A 60000 x 70000 x 80000 Zarr array (no chunks written) ran its range pass for hours."""
    with pytest.raises(VolumeDataError, match="subcubes"):
        tc.Volume(_UnreadableSlabs((60000, 70000, 80000)))
    from tilecast.volume import MAX_SUBCUBES, subcube_count
    assert subcube_count((9, 17, 33), 8) == 1 * 2 * 4
    assert subcube_count((60000, 70000, 80000), 8) > MAX_SUBCUBES


def test_frame_larger_than_the_memory_is_refused_before_rendering(tmp_path, capsys, monkeypatch):
    """--size 16384 is within the pixel limit but needs about 28 GiB as a PNG (measured 40 + 49 bytes
    per pixel): refused from the memory available, counting the PNG's copies only for a PNG."""
    import tilecast.render as render
    monkeypatch.setattr(render, "available_memory_bytes", lambda: 80 * 2**20)
    vol = _volume(tmp_path)
    code, cap = run_cli(["render", vol, "--size", "1024", "-o", tmp_path / "o.png"], capsys)
    assert code == 2 and "with its PNG" in cap.err and not (tmp_path / "o.png").exists()
    code, cap = run_cli(["render", vol, "--size", "1024", "-o", tmp_path / "o.npy", "--no-cache"], capsys)
    assert code == 0, cap.err
    code, cap = run_cli(["render", vol, "--size", "2048", "-o", tmp_path / "o.npy"], capsys)
    assert code == 2 and "needs about" in cap.err


# -- options the camera and the clipping planes take -----------------------------------------------

def test_zero_step_and_non_finite_view_are_named(tmp_path, capsys):
    """--step 0 reported 'inf samples from the eye' after numpy's divide warning; --view inf gave
    numpy warnings and a NaN eye."""
    vol = _volume(tmp_path)
    code, cap = run_cli(["render", vol, "--size", "8", "-o", tmp_path / "o.npy", "--step", "0"], capsys)
    assert code == 2 and "step must be a positive number" in cap.err and "warning" not in cap.err, cap.err
    with pytest.raises(SystemExit) as e:
        run_cli(["render", vol, "--size", "8", "-o", tmp_path / "o.npy", "--view", "inf,0"], capsys)
    assert e.value.code == 2 and "finite angles" in capsys.readouterr().err


@pytest.mark.parametrize("scale", [1e300, 1e-320])
def test_clip_normal_of_any_magnitude_is_its_direction(scale, tmp_path, capsys):
    """A plane's normal (1e300, 1e300, 1e300) overflowed in its length and silently kept the whole
    volume; a subnormal one was called zero. Both now cut as (1, 1, 1) does, pixel for pixel."""
    from tilecast.clip import Region
    (point, normal), = Region(None, [((4, 4, 4), (scale, scale, scale))]).planes
    assert np.allclose(normal, np.full(3, 3 ** -0.5), rtol=0, atol=1e-15)
    vol = _volume(tmp_path)
    images = []
    for n in (f"{scale:g},{scale:g},{scale:g}", "1,1,1"):
        code, cap = run_cli(["render", vol, "--size", "16", "-o", tmp_path / "o.npy", "--no-cache",
                             f"--clip=4,4,4,{n}"], capsys)
        assert code == 0, cap.err
        images.append(np.load(tmp_path / "o.npy"))
    assert np.array_equal(images[0], images[1])
    code, cap = run_cli(["render", vol, "--size", "16", "-o", tmp_path / "full.npy", "--no-cache"], capsys)
    assert not np.array_equal(np.load(tmp_path / "full.npy"), images[1])      # the plane does cut


def test_empty_device_name_is_refused(tmp_path, capsys):
    """--device '' silently took the default device (a slip, such as an unset shell variable)."""
    vol = _volume(tmp_path)
    for name in ("", "  "):
        code, cap = run_cli(["render", vol, "--size", "8", "-o", tmp_path / "o.npy", "--device", name], capsys)
        assert code == 2 and "is empty" in cap.err, cap.err
    assert not (tmp_path / "o.npy").exists()
