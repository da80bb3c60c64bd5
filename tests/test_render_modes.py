"""Blend modes (maximum / minimum intensity projection), headlight shading and jittered ray starts
against the numpy reference, and what each must leave unchanged."""
import numpy as np
import pytest

from tilecast import reference
import scenes
import tilecast as tc
from conftest import assert_images_close, device_spec

VIEWS = ["z45_a102_far", "z15_a12_close", "z75_a102_far"]
VOLUMES = ["shell", "aniso", "ml41", "neghip", "tooth"]


def _volume(name):
    vol = scenes.volume(name)
    if vol is None:
        pytest.skip(f"volume {name!r} not available")
    return vol


def _reference(vol, tf, cam, **kw):
    return reference.reference_render(vol.data, vol.spacing, tf.table, tf.density_range, tf.gradient_range,
                                      cam.eye, cam.target, cam.up, cam.fov, cam.width, cam.height, **kw)


@pytest.mark.parametrize("blend", ["mip", "minip"])
@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("name", VOLUMES)
def test_intensity_projection_matches_reference(name, view, blend):
    vol = _volume(name)
    tf = scenes.transfer_function(vol, "1d")
    cam = scenes.camera(vol, view, 40, 40)
    r = tc.Renderer(vol, k=70, blend=blend, cache=False, device=device_spec())
    frame = r.render(tf, cam)
    ref = _reference(vol, tf, cam, blend=blend)
    assert_images_close(frame.rgba, ref, 1e-3, f"{name}-{view}-{blend}")
    assert frame.stats["compositions"] > 0


@pytest.mark.parametrize("blend", ["mip", "minip"])
def test_projection_steps_all_count_beyond_k(blend):
    """Projections take no lists, so, as with k = 0, every step is beyond k; they used to be added
    to both counters, doubling the totals (beyond-k share 0.5)."""
    vol = _volume("shell")
    cam = scenes.camera(vol, "z45_a102_far", 24, 24)
    s = tc.Renderer(vol, blend=blend, cache=False, device=device_spec()).render(
        scenes.transfer_function(vol, "1d"), cam).stats
    assert s["compositions_k"] == 0 and s["traversal_k"] == 0 and s["compositions_beyond"] > 0
    assert s["compositions"] == s["compositions_beyond"] and s["traversal_steps"] == s["traversal_beyond"]


def test_projection_skips_subcubes_but_not_pixels():
    vol = _volume("sparse")
    tf = scenes.transfer_function(vol, "1d")
    cam = scenes.camera(vol, "z45_a102_far", 40, 40)
    frame = tc.Renderer(vol, blend="mip", cache=False, device=device_spec()).render(tf, cam)
    assert frame.stats["traversal_steps"] > 0            # subcubes that cannot raise the maximum
    assert_images_close(frame.rgba, _reference(vol, tf, cam, blend="mip"), 1e-3, "sparse-mip")


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("name", ["shell", "aniso", "neghip", "ml41"])
@pytest.mark.parametrize("ert", [1.0, 0.99])
def test_shading_matches_reference(name, view, ert):
    vol = _volume(name)
    tf = scenes.transfer_function(vol, "1d")
    cam = scenes.camera(vol, view, 40, 40)
    shading = {"ambient": 0.25, "diffuse": 0.6, "specular": 0.3, "shininess": 12.0}
    r = tc.Renderer(vol, k=70, ert=ert, shading=shading, cache=False, device=device_spec())
    img = r.render(tf, cam).rgba
    ref = _reference(vol, tf, cam, ert=ert, shading=shading)
    # The normal is the gradient of the trilinear reconstruction, which jumps across cell faces: a
    # sample within float32 rounding of a face may take either cell's normal. So: the unshaded
    # tolerance for all but 0.5 % of pixels, and a bound on the few that met such a sample.
    err = np.abs(img - ref).max(axis=2)
    tol = 1e-3 if ert == 1.0 else 0.011
    assert np.quantile(err, 0.995) <= tol, f"{name}-{view}: 99.5th percentile error {np.quantile(err, 0.995):.3g}"
    assert_images_close(img, ref, 0.02, f"{name}-{view}-shaded-{ert}")
    assert np.abs(img[..., 3] - ref[..., 3]).max() <= tol       # shading never changes opacity


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("name", ["shell", "aniso", "neghip", "odd"])
def test_jitter_matches_reference_and_keeps_k_invariance(name, view):
    vol = _volume(name)
    tf = scenes.transfer_function(vol, "gradient_band")
    cam = scenes.camera(vol, view, 40, 40)
    img = tc.Renderer(vol, k=70, ert=1.0, jitter=7, cache=False, device=device_spec()).render(tf, cam).rgba
    assert_images_close(img, _reference(vol, tf, cam, ert=1.0, jitter_seed=7), 1e-3, f"{name}-{view}-jitter")
    img0 = tc.Renderer(vol, k=0, ert=1.0, jitter=7, cache=False, device=device_spec()).render(tf, cam).rgba
    assert np.abs(img0 - img).max() <= 1e-4


def test_jitter_is_reproducible_and_seeded():
    vol = _volume("shell")
    tf = scenes.transfer_function(vol, "1d")
    cam = scenes.camera(vol, "z45_a102_far", 40, 40)
    a = tc.Renderer(vol, jitter=1, cache=False, device=device_spec()).render(tf, cam).rgba
    b = tc.Renderer(vol, jitter=1, cache=False, device=device_spec()).render(tf, cam).rgba
    c = tc.Renderer(vol, jitter=2, cache=False, device=device_spec()).render(tf, cam).rgba
    plain = tc.Renderer(vol, cache=False, device=device_spec()).render(tf, cam).rgba
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, plain)


def test_jitter_hash_is_uniform():
    u = reference.pixel_jitter(np.arange(256).repeat(256), np.tile(np.arange(256), 256), 3)
    assert 0 <= u.min() and u.max() < 1
    hist = np.histogram(u, bins=16, range=(0, 1))[0]
    assert hist.min() > 0.9 * hist.mean() and hist.max() < 1.1 * hist.mean()


@pytest.mark.parametrize("kwargs,needle", [
    ({"blend": "average"}, "blend"),
    ({"shading": {"gloss": 1}}, "gloss"),
    ({"shading": {"ambient": -1}}, "ambient"),
    ({"shading": True, "blend": "mip"}, "composite"),
    ({"jitter": -3}, "jitter"),
    ({"jitter": 1.5}, "jitter"),
])
def test_bad_mode_options(kwargs, needle):
    vol = tc.Volume(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(tc.RenderOptionError, match=needle):
        tc.Renderer(vol, cache=False, device=device_spec(), **kwargs)


def test_with_options_renders_as_a_renderer_built_with_them():
    """Renderer.with_options (what the viewer uses to change modes) shares the index and device but
    renders bit for bit what a Renderer constructed with those options renders; it refuses options
    it cannot change and checks the others as the constructor does."""
    vol = tc.Volume(np.random.default_rng(5).integers(0, 255, size=(20, 21, 22), dtype=np.uint8))
    base = tc.Renderer(vol, k=4, cache=False, device=device_spec())
    tf = tc.auto_transfer_function(base.index)
    cam = tc.Camera.paper_view(vol, width=24, height=24)
    for changes in ({"blend": "mip"}, {"shading": True, "step": 0.7}, {"preintegrated": True, "k": 0},
                    {"jitter": 3, "ert": 0.9, "lanes": 1}, {"block_size": 16, "tile_size": 8}):
        derived = base.with_options(**changes)
        assert derived.index is base.index and derived.rt is base.rt
        built = tc.Renderer(vol, **{"k": 4, **changes}, cache=False, device=device_spec())
        assert np.array_equal(derived.render(tf, cam).rgba, built.render(tf, cam).rgba), changes
    assert base.blend == "composite" and base.jitter is None and base.k == 4     # base unchanged
    with pytest.raises(tc.RenderOptionError, match="cannot change 'subcube'"):
        base.with_options(subcube=16)
    with pytest.raises(tc.RenderOptionError, match="shading applies to blend 'composite' only"):
        base.with_options(blend="mip", shading=True)
    with pytest.raises(tc.RenderOptionError, match="block_size"):
        base.with_options(block_size=12)
