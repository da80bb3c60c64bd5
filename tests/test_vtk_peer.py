"""The VTK peer of the benchmark (bench/vtk_peer.py) sees the same scene as tilecast: a small,
deliberately asymmetric volume rendered by both at 64² agrees to within a tolerance that a wrong
orientation, up vector, field of view or a one-pixel shift of the VTK image would exceed.

Skipped when vtk is not installed (`pip install vtk`).

Tolerances, measured on 32³ blobs at 64² (three views): the matched setups give a mean |diff|
over covered pixels of 0.0085-0.0093 and a 99th percentile of 0.027-0.031 (7-8 levels of 255:
VTK's entry-point sampling vs tilecast's global grid, its halved border gradients, fixed-point
rounding); a vertical or horizontal flip, transpose, reversed up vector, a 10 % larger field of
view or a one-pixel shift give at least 0.021 and 0.094. Thresholds 0.015 and 0.06 sit between,
and the test checks the flip exceeds them, so a test that passes also proves it can fail.
"""
from __future__ import annotations

import numpy as np
import pytest

vtk = pytest.importorskip("vtk", exc_type=ImportError)  # also a wheel whose native libraries fail to load

import tilecast as tc  # noqa: E402
from conftest import device_spec  # noqa: E402
from tilecast.bench import vtk_peer as vp  # noqa: E402

SIZE = 64
MEAN_COVERED_TOL = 0.015
P99_TOL = 0.06


def blobs(n=32):
    """A soft ball with three small bright blobs of different densities (so colours) off its centre
    along +x, +y and +z: no mirror or rotation of the image maps it onto itself."""
    ax = (np.arange(n) - (n - 1) / 2) / (n / 2)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    f = 90 * np.exp(-((x ** 2 + y ** 2 + z ** 2) / 0.35) ** 2)
    for (cx, cy, cz), v in (((0.55, 0, 0), 160), ((0, 0.55, 0.1), 210), ((0.1, -0.2, 0.6), 250)):
        f = np.maximum(f, v * np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / 0.015))
    return tc.Volume(np.clip(f, 0, 255).astype(np.uint8), name="blobs32")


@pytest.fixture(scope="module")
def scene():
    vol = blobs()
    renderer = tc.Renderer(vol, k=70, cache=False, device=device_spec())
    stf = vp.separable_tf(vol, gradient="ramp", index=renderer.index, step=renderer.step)
    return vol, renderer, stf


def test_separable_tf_matches_vtk_model(scene):
    """tilecast's table, after its own opacity correction, is VTK's corrected scalar opacity times
    the gradient factor, sampled where VTK samples its tables."""
    vol, renderer, stf = scene
    t = stf.tilecast
    corrected = t.classified_table(renderer.step)[..., 3]
    dvals = np.linspace(*vol.value_range, t.shape[0])
    a_s = np.interp(dvals, *np.asarray(stf.scalar_points).T)
    c = np.where(a_s > 1e-4, 1 - (1 - a_s) ** renderer.step, a_s)
    gvals = np.arange(t.shape[1]) * (0.25 * (vol.value_range[1] - vol.value_range[0]) / 255 / np.mean(vol.spacing))
    go = np.interp(gvals, *np.asarray(stf.gradient_points).T)
    np.testing.assert_allclose(corrected, c[:, None] * go[None, :], atol=2e-6)
    # each tilecast bin is (value i-1, value i]: VTK's ceil of the interpolated value
    assert t.density_bins([dvals[3]])[0] == 3 and t.density_bins([dvals[3] - 0.5])[0] == 3
    assert t.gradient_bins([gvals[7]])[0] == 7 and t.gradient_bins([gvals[7] - 0.4 * gvals[1]])[0] == 7


@pytest.mark.parametrize("view", [(45, 102), (15, 12), (75, 102)])
def test_images_agree(scene, view):
    vol, renderer, stf = scene
    cam = tc.Camera.paper_view(vol, zenith=view[0], azimuth=view[1], distance="far", width=SIZE, height=SIZE)
    img_tc = renderer.render(stf.tilecast, cam).rgba[..., :3]
    img_vtk, seconds = vp.render_vtk(vol, cam, stf.scalar_points, stf.gradient_points, stf.color_points, threads=2)
    assert img_vtk.shape == (SIZE, SIZE, 3) and len(seconds) == 1 and seconds[0] > 0
    d = vp.image_difference(img_tc, img_vtk)
    assert d["covered_share"] > 0.1, "the volume should cover a good part of the image"
    assert d["mean_abs_covered"] < MEAN_COVERED_TOL, d
    assert d["p99_abs"] < P99_TOL, d
    flipped = vp.image_difference(img_tc, img_vtk[::-1])
    assert flipped["mean_abs_covered"] > MEAN_COVERED_TOL and flipped["p99_abs"] > P99_TOL, flipped


def test_compare_and_side_by_side(scene, tmp_path):
    vol, renderer, stf = scene
    res = vp.compare(vol, [(45, 102)], SIZE, repeats=1, threads=2, renderer=renderer, stf=stf, image_dir=tmp_path)
    (rec,) = res["views"]
    assert rec["tilecast_seconds"] > 0 and rec["vtk_seconds"] > 0
    assert rec["fps_ratio"] == pytest.approx(rec["vtk_seconds"] / rec["tilecast_seconds"])
    assert rec["diff"]["mean_abs_covered"] < MEAN_COVERED_TOL
    from PIL import Image
    with Image.open(rec["png"]) as im:
        assert im.size[0] == 3 * SIZE and im.size[1] > SIZE
    assert not list(tmp_path.glob(".*.tmp"))
    assert "fps ratio" in vp.markdown_table([res])
