"""Hostile input that reaches past the readers: sampling the kernel can't resolve, unusable cache
folders, outputs that can't be written, stale per-TF and on-disk caches, interrupts, and values
whose gradients overflow float32. Each case gets a clear `tilecast: error:` (exit 2) or the right
image; never a hang, a traceback or a silently wrong result. (The readers' own cases are in
test_io.py and test_tf_formats.py; option values in test_cli.py.)"""
from __future__ import annotations

import errno
import json
import os
import pwd
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tilecast import reference
import tilecast as tc
from conftest import device_spec, run_cli
from tilecast.options import MAX_SAMPLE_INDEX

NEGHIP = Path(__file__).resolve().parents[2] / "shared" / "data" / "neghip.json"


def _noise_volume(path, shape=(20, 21, 22), seed=3):
    rng = np.random.default_rng(seed)
    np.save(path, rng.integers(0, 255, size=shape, dtype=np.uint8))
    return path


def _ramp_tf(opacity=0.05):
    d = np.linspace(0.0, 1.0, 256)
    rgba = np.stack([d, d ** 2, 1 - d, np.full(256, opacity)], axis=-1)[:, None, :]
    return tc.TransferFunction.from_table(rgba, density_range=(0, 255), gradient_range=(0, 1e9))


# -- sampling the kernel can resolve ----------------------------------------------------------------

@pytest.mark.parametrize("opts", [["--step", "1e-5"], ["--step", "1e-7"], ["--distance", "1e7"]])
def test_unresolvable_sampling_is_refused_before_preprocessing(opts, tmp_path, capsys, monkeypatch):
    """These ran for minutes on one pixel or exited 0 with an all-black image; now refused up front."""
    import tilecast.preprocess as pre
    monkeypatch.setattr(pre, "_build", lambda *a, **k: pytest.fail("preprocessed before refusing"))
    vol = _noise_volume(tmp_path / "v.npy", (66, 66, 66))
    code, cap = run_cli(["render", vol, "--size", "1", "-o", tmp_path / "o.npy", "--no-cache", *opts], capsys)
    assert code == 2 and "samples along a ray" in cap.err and "step" in cap.err
    assert not (tmp_path / "o.npy").exists()


def test_sampling_just_inside_the_bound_matches_the_reference():
    """A far eye at 0.95 of the resolvable reach still gives the reference image, up to float32
    positions: at 5e5 voxels from the eye a sample sits within ~0.03 voxels of the exact point, which
    moves a few nearest-bin TF look-ups (max 0.025 measured, mean 4e-4). A bound set too loose shows
    here as a hang or a black or scrambled image (samples that merge or stop advancing)."""
    rng = np.random.default_rng(5)
    data = np.zeros((24, 24, 24), np.uint8)
    data[4:20, 4:20, 4:20] = rng.integers(30, 255, size=(16, 16, 16), dtype=np.uint8)
    vol = tc.Volume(data)
    tf = _ramp_tf()
    ext = vol.extent_xyz
    radius = np.linalg.norm(ext) / 2
    dist = 0.95 * MAX_SAMPLE_INDEX * 0.5 - 2 * radius
    fov = float(np.degrees(2 * np.arctan(radius / dist)))
    direction = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    cam = tc.Camera(ext / 2 + dist * direction, ext / 2, fov=fov, width=12, height=12)
    frame = tc.Renderer(vol, cache=False, device=device_spec(), ert=1.0).render(tf, cam)
    ref = reference.reference_render(data, vol.spacing, tf.table, tf.density_range, tf.gradient_range,
                                     cam.eye, cam.target, cam.up, fov, 12, 12, step=0.5, ert=1.0)
    assert ref[..., 3].max() > 0.5
    err = np.abs(frame.rgba - ref)
    assert err.max() < 0.05 and err.mean() < 2e-3


# -- the per-TF cache follows the TF's content ------------------------------------------------------

def test_tf_edited_in_place_renders_the_new_table():
    vol = tc.Volume(np.random.default_rng(2).integers(0, 255, size=(16, 17, 18), dtype=np.uint8))
    tf = _ramp_tf(0.2)
    cam = tc.Camera.paper_view(vol, width=16, height=16)
    r = tc.Renderer(vol, cache=False, device=device_spec())
    first = r.render(tf, cam).rgba
    tf.table[..., 3] = 0.0                          # every bin transparent: the image must go black
    second = r.render(tf, cam).rgba
    assert first.max() > 0 and second.max() == 0.0


@pytest.mark.parametrize("k", [-1, 65537, 2.5, "7", True])
def test_k_changed_between_frames_is_checked_like_the_argument(k):
    r = tc.Renderer(tc.Volume(np.zeros((8, 8, 8), np.uint8)), k=3, cache=False, device=device_spec())
    with pytest.raises(tc.RenderOptionError, match="k must be an integer in"):
        r.k = k
    assert r.k == 3                                 # a refused value leaves the last good one


# -- the on-disk index cache ------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["render", "info", "histogram"])
def test_cache_dir_with_an_overlong_name_only_costs_time(command, tmp_path, capsys, monkeypatch):
    """ENAMETOOLONG from the cache lookup was a traceback; an unusable cache must only cost time."""
    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / ("c" * 300)))
    vol = _noise_volume(tmp_path / "v.npy")
    out = ["-o", tmp_path / "o.png"] if command != "info" else []
    code, cap = run_cli([command, vol, *out, *(["--size", "8"] if command == "render" else [])], capsys)
    assert code == 0, cap.err


def _unprivileged(argv, env):
    """Run argv as user nobody (root's override of permissions would hide the case), or as the
    current user when that is not root; None where neither can be arranged."""
    if os.geteuid() != 0:
        return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    setpriv = shutil.which("setpriv")
    try:
        pwd.getpwnam("nobody")
    except KeyError:
        return None
    if not setpriv:
        return None
    return subprocess.run([setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups", *argv], env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def open_folder():
    """A folder anyone may read and write (pytest's tmp_path is private to root)."""
    folder = Path(tempfile.mkdtemp(prefix="tilecast-hostile-"))
    folder.chmod(0o777)
    yield folder
    for p in folder.rglob("*"):
        p.chmod(0o777) if p.is_dir() else None
    shutil.rmtree(folder, ignore_errors=True)


def _folder_with_mode(parent, name, mode):
    folder = parent / name
    folder.mkdir()
    folder.chmod(mode)
    return folder


def _tilecast_unprivileged(folder, cache, *args):
    """`tilecast ARGS` as an unprivileged user, on a volume in `folder`, with `cache` as cache dir."""
    vol = _noise_volume(folder / "v.npy")
    vol.chmod(0o644)
    env = dict(os.environ, TILECAST_CACHE_DIR=str(cache), HOME=str(folder))
    return _unprivileged([sys.executable, "-m", "tilecast", *args[:1], str(vol), *map(str, args[1:])], env)


def test_unsearchable_cache_dir_only_costs_time(open_folder):
    cache = _folder_with_mode(open_folder, "cache", 0o000)
    proc = _tilecast_unprivileged(open_folder, cache, "info")
    if proc is None:
        pytest.skip("running as root without setpriv/nobody: root's override hides an unsearchable folder")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "v.npy" in proc.stdout


def test_output_into_a_read_only_folder_is_refused_before_rendering(open_folder):
    out_dir = _folder_with_mode(open_folder, "ro", 0o555)
    proc = _tilecast_unprivileged(open_folder, open_folder / "cache", "render", "-o", out_dir / "o.png")
    if proc is None:
        pytest.skip("running as root without setpriv/nobody: root may write a read-only folder")
    assert proc.returncode == 2, proc.stderr
    assert "tilecast: error:" in proc.stderr and str(out_dir) in proc.stderr and "Traceback" not in proc.stderr
    assert not (open_folder / "cache").exists()           # refused before the volume was even indexed


def _cached_index(cache):
    files = sorted(Path(cache).glob("index-*.npz"))
    assert len(files) == 1
    return files[0]


def test_cache_with_bad_brick_ids_is_rebuilt(tmp_path):
    """A cache file whose zip checksums are fine but whose brick ids point nowhere used to fail
    every run with exit 2; it is a stale cache like any other damage, rebuilt once."""
    vol = tc.Volume(np.random.default_rng(4).integers(0, 255, size=(20, 21, 22), dtype=np.uint8))
    tc.preprocess.build_index(vol, cache_dir=tmp_path)
    path = _cached_index(tmp_path)
    with np.load(path) as z:
        arrays = {name: z[name] for name in z.files}
    arrays["brick_of"] = arrays["brick_of"].copy()
    arrays["brick_of"].flat[0] = -7
    np.savez(path, **arrays)
    idx = tc.preprocess.build_index(vol, cache_dir=tmp_path)
    assert not getattr(idx, "from_cache", False) and idx.brick_of.min() >= -1
    assert tc.preprocess.build_index(vol, cache_dir=tmp_path).from_cache


def test_killed_cache_writes_are_cleaned_up(tmp_path):
    stale, fresh = tmp_path / ".index-aaaa.npz123.tmp", tmp_path / ".index-bbbb.npz456.tmp"
    stale.write_bytes(b"x" * 100)
    fresh.write_bytes(b"y" * 100)
    two_hours_ago = time.time() - 7200
    os.utime(stale, (two_hours_ago, two_hours_ago))
    vol = tc.Volume(np.random.default_rng(6).integers(0, 255, size=(10, 11, 12), dtype=np.uint8))
    tc.preprocess.build_index(vol, cache_dir=tmp_path)
    assert not stale.exists() and fresh.exists()          # a write in progress elsewhere is left alone


# -- outputs ----------------------------------------------------------------------------------------

def test_output_naming_a_directory_is_refused_before_rendering(tmp_path, capsys, monkeypatch):
    import tilecast.preprocess as pre
    monkeypatch.setattr(pre, "_build", lambda *a, **k: pytest.fail("preprocessed before refusing"))
    (tmp_path / "o.png").mkdir()
    code, cap = run_cli(["render", _noise_volume(tmp_path / "v.npy"), "-o", tmp_path / "o.png", "--no-cache"], capsys)
    assert code == 2 and "is a directory" in cap.err


def test_output_that_is_a_fifo_is_refused(tmp_path, capsys):
    os.mkfifo(tmp_path / "o.png")
    code, cap = run_cli(["render", _noise_volume(tmp_path / "v.npy"), "-o", tmp_path / "o.png", "--no-cache"], capsys)
    assert code == 2 and "FIFO" in cap.err


def test_read_only_output_file_is_refused(tmp_path, capsys):
    out = tmp_path / "o.png"
    out.write_bytes(b"keep me")
    out.chmod(0o444)
    code, cap = run_cli(["render", _noise_volume(tmp_path / "v.npy"), "-o", out, "--no-cache"], capsys)
    assert code == 2 and "read-only" in cap.err and out.read_bytes() == b"keep me"


def test_output_through_a_symlink_replaces_its_target(tmp_path, capsys):
    target = tmp_path / "real.npy"
    target.write_bytes(b"old")
    (tmp_path / "link.npy").symlink_to(target)
    code, cap = run_cli(["render", _noise_volume(tmp_path / "v.npy"), "-o", tmp_path / "link.npy", "--size", "8",
                         "--no-cache"], capsys)
    assert code == 0, cap.err
    assert (tmp_path / "link.npy").is_symlink() and np.load(target).shape == (8, 8, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.npy", "real.npy", "v.npy"]


def test_full_disk_is_an_error_naming_the_file(tmp_path, capsys, monkeypatch):
    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    vol = _noise_volume(tmp_path / "v.npy")
    monkeypatch.setattr(np, "save", no_space)
    code, cap = run_cli(["render", vol, "-o", tmp_path / "o.npy", "--size", "8", "--no-cache"], capsys)
    assert code == 2 and "o.npy" in cap.err and "No space left" in cap.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.npy"]     # no temporary file left


# -- interrupts -------------------------------------------------------------------------------------

def _interrupt(argv, delay, env=None):
    proc = subprocess.Popen([sys.executable, "-m", "tilecast", *map(str, argv)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    return proc.returncode, err, time.monotonic() - sent


def test_ctrl_c_during_a_long_render_stops_it(tmp_path):
    """A render of minutes (4096^2 pixels at step 0.01) ends within seconds of Ctrl-C, with one
    line and status 130, and leaves no file behind."""
    vol = _noise_volume(tmp_path / "v.npy", (40, 40, 40))
    code, err, took = _interrupt(["render", vol, "-o", tmp_path / "o.png", "--size", "4096", "--step", "0.01",
                                  "--no-cache", "--ert", "1"], delay=8)
    assert code == 130 and took < 15, err
    assert "interrupted" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.npy"]


def test_ctrl_c_during_preprocessing_is_one_line(tmp_path):
    """Interrupted while the index is built and cached: one line, status 130, no temporary file."""
    vol = tmp_path / "v.npy"
    np.save(vol, np.random.default_rng(1).integers(0, 255, size=(40, 40, 40), dtype=np.uint8))
    script = ("import sys, tilecast.preprocess as p\n"
              "def stop(*a, **k):\n    raise KeyboardInterrupt\n"
              "p._build = stop\n"
              "from tilecast.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    cache = tmp_path / "cache"
    env = dict(os.environ, TILECAST_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-c", script, "info", str(vol)], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 130 and proc.stderr.strip() == "tilecast: interrupted"
    assert not cache.exists() or not any(cache.iterdir())


# -- values whose gradients overflow float32 ---------------------------------------------------------

def test_large_float_values_keep_their_gradients():
    """Differences of 1e20 square past float32's range: the gradients once saturated at the top step."""
    rng = np.random.default_rng(8)
    data = (rng.random((12, 13, 14)) * 1e20).astype(np.float32)
    idx = tc.preprocess.build_index(tc.Volume(data), cache=False)
    exact = reference.gradient_magnitude(data.astype(np.float64), (1.0, 1.0, 1.0))
    inside = idx.brick_gradient.astype(np.float64) * idx.gradient_unit
    assert inside.max() < 65535 * idx.gradient_unit                       # nothing saturated
    assert abs(inside.max() - exact.max()) <= idx.gradient_unit


def test_values_whose_gradients_leave_float32_are_refused(tmp_path, capsys):
    np.save(tmp_path / "big.npy", np.array([-3e38, 3e38] * 500, np.float32).reshape(10, 10, 10))
    code, cap = run_cli(["info", tmp_path / "big.npy", "--no-cache"], capsys)
    assert code == 2 and "float32" in cap.err and "3e+38" in cap.err
