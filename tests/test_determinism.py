"""Determinism: the same inputs give bit-identical images whatever the number of compute units and
whatever order the work-groups take the tasks in.

* test_compute_units_bit_identical: one subprocess per PoCL thread count (POCL_MAX_PTHREAD_COUNT =
  1, 2, 3, 4; the device then reports that many compute units, tilecast launches that many
  persistent work-groups and cuts the geometric task sequence for them) renders the same scenes and
  writes the images as .npy into tmp_path; all must be np.array_equal.
* test_repeated_renders_bit_identical: in this process, renders of the same frame repeated (with as
  many work-groups as the device has; the atomic task counter hands tasks out in whatever order the
  threads come) are bit-identical; the task owners are recorded to show the order did vary.
* test_k0_vs_k70: k = 0 (image order through the subcube grid only) against k = 70 (the tile
  lists) and k = 5 (lists, then the beyond-k continuation): bit-identical is expected; anything up
  to 1e-4 (the tolerance of test_images.test_k_does_not_change_pixels) is accepted, and the actual
  largest difference goes to the terminal summary.

Run as a script (`python tests/test_determinism.py OUT_DIR`), this module renders the fixed scenes
into OUT_DIR/<scene>.npy plus OUT_DIR/info.json (device, work-groups, task owners); that is what the
subprocesses do.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

THREAD_COUNTS = (1, 2, 3, 4)
K_TOL = 1e-4

# (scene id, volume, TF, view, k, ert, width, height): odd image sizes (partial fine tiles) and k = 5
# (lists and the beyond-k walk both run); the view inside the volume as well.
SCENES = [
    ("shell-1d-close-k5", "shell", "1d", "z45_a102_close", 5, 0.99, 61, 47),
    ("aniso-band-inside-k70", "aniso", "gradient_band", "inside", 70, 1.0, 40, 56),
    ("odd-1d-far-k0", "odd", "1d", "z75_a12_far", 0, 0.99, 48, 33),
]


def render_scenes(device=None):
    """{scene id: rgba}, and info (device description, work-groups, task owners per scene)."""
    import scenes
    import tilecast as tc

    renderers, images, owners = {}, {}, {}
    for sid, vol_name, tf_name, view, k, ert, w, h in SCENES:
        if vol_name not in renderers:
            renderers[vol_name] = tc.Renderer(scenes.volume(vol_name), k=k, ert=ert, step=0.5, cache=False,
                                              device=device)
        r = renderers[vol_name]
        r.k, r.ert = k, ert
        tf = scenes.transfer_function(r.volume, tf_name)
        frame = r.render(tf, scenes.camera(r.volume, view, w, h))
        images[sid] = frame.rgba.copy()
        owners[sid] = frame.stats["task_owner"]
    any_r = next(iter(renderers.values()))
    info = {"device": any_r.rt.describe(), "work_groups": any_r.work_groups, "task_owner": owners}
    return images, info


def _main(out_dir):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    images, info = render_scenes(os.environ.get("PYOPENCL_TEST") or None)
    for sid, img in images.items():
        np.save(out / f"{sid}.npy", img)
    (out / "info.json").write_text(json.dumps(info))
    return 0


# --------------------------------------------------------------------------- tests

def _render_in_subprocess(threads, out_dir, tmp_path):
    env = dict(os.environ)
    env["POCL_MAX_PTHREAD_COUNT"] = str(threads)
    env["TILECAST_CACHE_DIR"] = str(tmp_path / "cache")
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), str(out_dir)],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, (f"render with POCL_MAX_PTHREAD_COUNT={threads} failed (rc {proc.returncode}):\n"
                                  f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    info = json.loads((out_dir / "info.json").read_text())
    images = {sid: np.load(out_dir / f"{sid}.npy") for sid, *_ in SCENES}
    return images, info


def _first_difference(a, b):
    diff = a != b
    where = tuple(int(x) for x in np.argwhere(diff)[0])
    return (f"{int(diff.sum())} of {diff.size} values differ, largest by {float(np.abs(a - b).max()):.3g}; "
            f"first at (row, col, channel) {where}: {a[where]!r} vs {b[where]!r}")


def test_compute_units_bit_identical(tmp_path):
    from conftest import record_count

    runs = {}
    for n in THREAD_COUNTS:
        runs[n] = _render_in_subprocess(n, tmp_path / f"threads{n}", tmp_path)
    for n, (_, info) in runs.items():
        if "pocl" in json.dumps(info["device"]).lower():
            assert info["work_groups"] == n, (
                f"POCL_MAX_PTHREAD_COUNT={n} gave {info['work_groups']} work-groups on {info['device']}: "
                "the thread-count variable did not reach the device, so this test would compare nothing")
    base_n = THREAD_COUNTS[0]
    base, _ = runs[base_n]
    for n in THREAD_COUNTS[1:]:
        images, info = runs[n]
        for sid, *_ in SCENES:
            assert images[sid].shape == base[sid].shape and images[sid].dtype == np.float32
            assert np.isfinite(images[sid]).all(), f"{sid}: non-finite pixels with {n} compute units"
            assert np.array_equal(images[sid], base[sid]), (
                f"{sid}: {n} compute units vs {base_n}: images not bit-identical: "
                f"{_first_difference(images[sid], base[sid])}")
            if len(set(info["task_owner"][sid])) > 1:
                record_count("determinism: scenes whose tasks were spread over several work-groups",
                             f"{sid}@{n}cu")
    assert any(base[sid].any() for sid, *_ in SCENES), "every determinism scene is black: it tests nothing"


@pytest.fixture(scope="module")
def direct_renders():
    """The scenes rendered 4 times in this process (fresh Renderers the first time, reused after)."""
    import scenes
    import tilecast as tc
    from conftest import device_spec

    renderers = {}
    runs = []
    for rep in range(4):
        images, owners = {}, {}
        for sid, vol_name, tf_name, view, k, ert, w, h in SCENES:
            if vol_name not in renderers:
                renderers[vol_name] = tc.Renderer(scenes.volume(vol_name), k=k, ert=ert, step=0.5,
                                                  cache=False, device=device_spec())
            r = renderers[vol_name]
            r.k, r.ert = k, ert
            frame = r.render(scenes.transfer_function(r.volume, tf_name), scenes.camera(r.volume, view, w, h))
            images[sid], owners[sid] = frame.rgba.copy(), tuple(frame.stats["task_owner"])
        runs.append((images, owners))
    return renderers, runs


def test_repeated_renders_bit_identical(direct_renders):
    from conftest import record_count

    _, runs = direct_renders
    base, base_owners = runs[0]
    for rep, (images, owners) in enumerate(runs[1:], 1):
        for sid, *_ in SCENES:
            assert np.array_equal(images[sid], base[sid]), (
                f"{sid}: repeat {rep} differs from the first render: {_first_difference(images[sid], base[sid])}")
            if owners[sid] != base_owners[sid]:
                record_count("determinism: repeats whose task order (task -> work-group) differed", f"{sid}#{rep}")


def test_k0_vs_k70(direct_renders):
    import scenes
    from conftest import record_error

    renderers, _ = direct_renders
    worst_any = 0.0
    for sid, vol_name, tf_name, view, _, ert, w, h in SCENES:
        r = renderers[vol_name]
        tf = scenes.transfer_function(r.volume, tf_name)
        cam = scenes.camera(r.volume, view, w, h)
        r.ert = ert
        imgs = {}
        for k in (0, 5, 70):
            r.k = k
            imgs[k] = r.render(tf, cam).rgba.copy()
        for k in (5, 70):
            diff = float(np.abs(imgs[k].astype(np.float64) - imgs[0]).max())
            worst_any = max(worst_any, diff)
            record_error(f"determinism: k={k} vs k=0 (0 = bit-identical; tol {K_TOL:g})", diff, sid)
            assert diff <= K_TOL, f"{sid}: k={k} vs k=0 differ by {diff:.3g} > {K_TOL:g}"


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1]))


def test_block_sizes_give_the_same_image(direct_renders):
    """Phase I's block granularity (block_size: subcubes, or BONO nodes of 2, 4, ... subcubes that
    the kernel walks as a grid) moves work between the phases but must not change the image."""
    import scenes
    from conftest import record_error
    import tilecast as tc
    from tilecast.errors import RenderOptionError

    renderers, _ = direct_renders
    n_coarse = 0
    for sid, vol_name, tf_name, view, k, ert, w, h in SCENES:
        base = renderers[vol_name]
        idx = base.index
        tf = scenes.transfer_function(base.volume, tf_name)
        cam = scenes.camera(base.volume, view, w, h)
        ref = None
        for levels in range(idx.depth + 1):
            r = tc.Renderer(base.volume, k=max(k, 5), ert=ert, step=0.5, cache=False, device=base.rt,
                            block_size=idx.subcube << levels)
            frame = r.render(tf, cam)
            assert frame.stats["block_size"] == idx.subcube << levels
            if ref is None:
                ref = frame.rgba.copy()
                continue
            n_coarse += frame.stats["list_entries"] > 0
            diff = float(np.abs(frame.rgba.astype(np.float64) - ref).max())
            record_error(f"determinism: coarser Phase I blocks vs subcubes (tol {K_TOL:g})", diff,
                         f"{sid}@{idx.subcube << levels}")
            assert diff <= K_TOL, f"{sid}: block_size {idx.subcube << levels} differs by {diff:.3g}"
        for bad in (idx.subcube + 1, idx.subcube * 3, idx.subcube << (idx.depth + 1), 0):
            with pytest.raises(RenderOptionError, match="block_size"):
                tc.Renderer(base.volume, cache=False, device=base.rt, block_size=bad)
    assert n_coarse > 0                                  # lists of coarse blocks were walked


def test_tile_sizes_give_the_same_image(direct_renders):
    """Larger list tiles (one list shared by 4x4 or 8x8 pixels instead of the paper's 2x2) move
    blocks that a ray misses onto its list, where the box test skips them: the image is the same."""
    import scenes
    import tilecast as tc
    from conftest import record_error
    from tilecast.errors import RenderOptionError

    renderers, _ = direct_renders
    for sid, vol_name, tf_name, view, k, ert, w, h in SCENES:
        base = renderers[vol_name]
        tf = scenes.transfer_function(base.volume, tf_name)
        cam = scenes.camera(base.volume, view, w, h)
        frames = {}
        for tile in (2, 4, 8):
            r = tc.Renderer(base.volume, k=max(k, 3), ert=ert, step=0.5, cache=False, device=base.rt, tile_size=tile)
            frames[tile] = r.render(tf, cam)
            assert frames[tile].stats["tile_size"] == tile
        assert frames[2].stats["compositions"] > 0
        for tile in (4, 8):
            assert frames[tile].stats["tiles"] < frames[2].stats["tiles"]          # fewer, shared lists
            diff = float(np.abs(frames[tile].rgba.astype(np.float64) - frames[2].rgba).max())
            record_error(f"determinism: list tiles of 4, 8 pixels vs 2 (tol {K_TOL:g})", diff, f"{sid}@{tile}")
            assert diff <= K_TOL, f"{sid}: tile_size {tile} differs by {diff:.3g}"
    for bad in (1, 3, 16, True, 2.0, None):
        with pytest.raises(RenderOptionError, match="tile_size"):
            tc.Renderer(base.volume, cache=False, device=base.rt, tile_size=bad)


LANE_CASES = [  # (volume, subcube, TF, view, k, options): every density type, both subcube sizes, inside views
    ("shell", 4, "1d", "z45_a102_close", 5, {}),
    ("aniso", 8, "gradient_band", "inside", 70, {}),
    ("odd", 4, "1d", "z75_a12_far", 0, {"jitter": 7}),
    ("random16", 8, "gradient_band", "z15_a102_far", 70, {}),
    ("ml41", 8, "1d", "z45_a12_close", 70, {"jitter": 3}),
    ("headsq", 4, "gradient_band", "z45_a102_close", 70, {}),
    ("tooth", 8, "1d", "z75_a12_far", 5, {}),
    ("bonsai4", 8, "gradient_band", "inside", 70, {}),
    ("aniso", 4, "1d", "z45_a12_close", 5, {"shading": True}),
    ("ml41", 8, "gradient_band", "inside", 70, {"shading": {"specular": 0.6, "shininess": 7.0}}),
    ("tooth", 8, "1d", "z15_a102_close", 70, {"shading": True, "jitter": 11}),
    ("headsq", 8, "gradient_band", "z45_a102_close", 0, {"blend": "mip"}),
    ("odd", 4, "1d", "inside", 0, {"blend": "minip", "jitter": 5}),
    ("bonsai4", 8, "1d", "z75_a12_far", 0, {"blend": "mip"}),
    ("ml41", 4, "1d", "z45_a102_close", 5, {"preintegrated": True}),
    ("tooth", 8, "gradient_band", "inside", 70, {"preintegrated": True, "jitter": 2}),
]


@pytest.mark.parametrize("vol_name,subcube,tf_name,view,k,options", LANE_CASES,
                         ids=[f"{c[0]}-B{c[1]}-{'-'.join(c[5]) or 'plain'}" for c in LANE_CASES])
def test_vector_lanes_give_the_same_image(vol_name, subcube, tf_name, view, k, options):
    """lanes=8 and 16 (8 or 16 samples per step in vector lanes, AVX2 / AVX-512 gathers on x86) do per
    sample the arithmetic of lanes=1 and composite (or pick the first extreme) in the same order:
    images and counters must be equal."""
    import scenes
    import tilecast as tc
    from conftest import device_spec

    vol = scenes.volume(vol_name)
    if vol is None:
        pytest.skip(f"volume {vol_name!r} not available")
    frames = []
    for lanes in (1, 8, 16):
        r = tc.Renderer(vol, k=k, subcube=subcube, ert=0.99, step=0.5, cache=False, device=device_spec(),
                        lanes=lanes, **options)
        assert r.lanes == lanes
        tf = scenes.transfer_function(vol, tf_name)
        frames.append(r.render(tf, scenes.camera(vol, view, 53, 47)))
    one = frames[0]
    assert one.stats["compositions"] > 0
    for lanes, other in zip((8, 16), frames[1:]):
        for key in ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond"):
            assert one.stats[key] == other.stats[key], (lanes, key)
        assert np.array_equal(one.rgba, other.rgba), (lanes, float(np.abs(one.rgba - other.rgba).max()))


@pytest.mark.parametrize("blend", ["composite", "mip", "minip"])
def test_vector_lanes_on_bonsai(blend, tmp_path_factory):
    """The same on a real volume at full size (bonsai 256^3, automatic TF, a far and a close view):
    its rays cross many subcubes and BONO nodes, so the steps that run on into the next subcubes, and
    for projections the leaps between them, are exercised far more than in the small scenes."""
    import scenes
    import tilecast as tc
    from conftest import device_spec
    from tilecast.transfer import auto_transfer_function

    path = scenes.DATA_DIR / "bonsai.json"
    if not path.exists():
        pytest.skip("bonsai is not in ../shared/data")
    vol = tc.load(path)
    cache = tmp_path_factory.getbasetemp() / "bonsai-index"
    one, *vectors = (tc.Renderer(vol, k=70, device=device_spec(), cache_dir=cache, lanes=lanes, blend=blend)
                     for lanes in (1, 8, 16))
    tf = auto_transfer_function(one.index, "boundary")
    for zenith, azimuth, distance in ((15, 12, "far"), (75, 102, "close")):
        cam = tc.Camera.paper_view(vol, zenith=zenith, azimuth=azimuth, distance=distance, width=96, height=80)
        a = one.render(tf, cam)
        assert a.stats["compositions"] > 0
        for r in vectors:
            b = r.render(tf, cam)
            for key in ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond"):
                assert a.stats[key] == b.stats[key], (r.lanes, distance, key)
            assert np.array_equal(a.rgba, b.rgba), (r.lanes, float(np.abs(a.rgba - b.rgba).max()))


def test_lanes_option(monkeypatch):
    import scenes
    import tilecast as tc
    from conftest import device_spec
    from tilecast import variants
    from tilecast.errors import RenderOptionError
    from tilecast.options import LANE_CHOICES

    vol = scenes.volume("shell")
    r = tc.Renderer(vol, cache=False, device=device_spec())
    assert r.lanes in LANE_CHOICES                   # the probed choice: timing decides which one
    monkeypatch.setenv(variants.ENV_PROBE, "0")
    assert tc.Renderer(vol, cache=False, device=r.rt).lanes == (8 if r.rt.is_cpu else 1)
    for bad in (0, 2, 4, 32, True, "8", 8.0):
        with pytest.raises(RenderOptionError, match="lanes"):
            tc.Renderer(vol, cache=False, device=r.rt, lanes=bad)


MODE_K_CASES = [  # (volume, subcube, TF, view, options): the composite variants and pre-integration
    ("aniso", 4, "1d", "z45_a12_close", {"shading": True}),
    ("tooth", 8, "gradient_band", "z15_a102_close", {"shading": {"specular": 0.6, "shininess": 7.0}, "jitter": 4}),
    ("ml41", 8, "1d", "inside", {"jitter": 3}),
    ("ml41", 4, "1d", "z45_a102_close", {"preintegrated": True}),
    ("headsq", 8, "gradient_band", "z75_a12_far", {"preintegrated": True, "jitter": 2}),
]


@pytest.mark.parametrize("vol_name,subcube,tf_name,view,options", MODE_K_CASES,
                         ids=[f"{c[0]}-B{c[1]}-{'-'.join(c[4])}" for c in MODE_K_CASES])
def test_modes_k_invariant(vol_name, subcube, tf_name, view, options):
    """Every composite variant walks the same samples whether they come from the tile lists (k = 70),
    the lists and then the subcube grid (k = 5) or the grid alone (k = 0): the walker is one for all
    of them, so k moves work between its phases, never a pixel (bit-identical is expected; up to
    K_TOL accepted, the largest difference reported)."""
    import scenes
    import tilecast as tc
    from conftest import device_spec, record_error

    vol = scenes.volume(vol_name)
    if vol is None:
        pytest.skip(f"volume {vol_name!r} not available")
    tf = scenes.transfer_function(vol, tf_name)
    cam = scenes.camera(vol, view, 45, 38)
    r = tc.Renderer(vol, k=0, subcube=subcube, ert=0.99, step=0.5, cache=False, device=device_spec(), **options)
    frames = {}
    for k in (0, 5, 70):
        r.k = k
        frames[k] = r.render(tf, cam)
    assert frames[0].stats["compositions"] > 0 and frames[70].stats["compositions_k"] > 0
    for k in (5, 70):
        diff = float(np.abs(frames[k].rgba.astype(np.float64) - frames[0].rgba).max())
        record_error(f"determinism: modes, k={k} vs k=0 (0 = bit-identical; tol {K_TOL:g})", diff,
                     f"{vol_name}-{'-'.join(options)}")
        assert diff <= K_TOL, f"{vol_name} {options}: k={k} vs k=0 differ by {diff:.3g}"


def test_first_launch_is_kept_out_of_phase2():
    """A kernel's first launch on a runtime goes first with no tasks (the runtime builds its
    work-group function then), reported as kernel_setup_seconds; the frame that follows, and every
    later frame, renders as if nothing had run before it, and only the first pays the set-up."""
    import scenes
    import tilecast as tc
    from conftest import device_spec
    from tilecast import clrt

    rt = clrt.Runtime(device_spec())
    vol = scenes.volume("shell")
    tf = scenes.transfer_function(vol, "1d")
    cam = scenes.camera(vol, "z45_a102_close", 61, 47)
    first = tc.Renderer(vol, k=5, cache=False, device=rt).render(tf, cam)
    again = tc.Renderer(vol, k=5, cache=False, device=rt).render(tf, cam)
    assert first.stats["kernel_setup_seconds"] > 0.0
    assert again.stats["kernel_setup_seconds"] == 0.0
    assert np.array_equal(first.rgba, again.rgba), _first_difference(first.rgba, again.rgba)
    for key in ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond", "tasks"):
        assert first.stats[key] == again.stats[key], key
    other = tc.Renderer(vol, k=5, cache=False, device=rt, shading=True).render(tf, cam)
    assert other.stats["kernel_setup_seconds"] > 0.0        # another option set: another kernel
