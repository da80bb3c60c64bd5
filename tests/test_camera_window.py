"""Camera.window: a window of an image casts the rays of those pixels of the full image (what a
sort-last rank renders over its brick's screen footprint, distributed.py)."""
import numpy as np
import pytest

import tilecast as tc
from conftest import device_spec
from tilecast.procedural import marschner_lobb

WINDOWS = [(5, 3, 17, 11), (39, 29, 1, 1), (0, 0, 40, 1), (12, 0, 28, 30), (0, 7, 9, 23)]


@pytest.fixture(scope="module")
def scene():
    vol = tc.Volume(marschner_lobb(33).data, spacing=(1.0, 0.8, 1.2))
    r = tc.Renderer(vol, k=5, ert=1.0, cache=False, device=device_spec())
    tf = tc.auto_transfer_function(r.index)
    cam = tc.Camera.paper_view(vol, zenith=75, azimuth=12, distance="close", width=40, height=30)
    return r, tf, cam, r.render(tf, cam).rgba


@pytest.mark.parametrize("window", WINDOWS)
def test_a_window_renders_its_pixels_of_the_full_image(scene, window):
    r, tf, cam, full = scene
    x0, y0, w, h = window
    win = cam.window(x0, y0, w, h)
    assert (win.width, win.height) == (w, h)
    image = r.render(tf, win).rgba
    # the same rays to float32 rounding of their directions: far below one 8-bit level
    assert np.abs(image - full[y0:y0 + h, x0:x0 + w]).max() < 2e-4, window
    assert image.max() > 0 or full[y0:y0 + h, x0:x0 + w].max() == 0


def test_the_whole_image_as_a_window_is_the_image_bit_for_bit(scene):
    r, tf, cam, full = scene
    assert np.array_equal(r.render(tf, cam.window(0, 0, 40, 30)).rgba, full)


def test_window_projection_and_rays_are_the_full_image_shifted(scene):
    _, _, cam, _ = scene
    win = cam.window(5, 3, 17, 11).window(2, 1, 6, 4)         # a window of a window
    assert win.offset == (7, 4)
    pts = np.random.default_rng(1).uniform(0, 30, size=(50, 3))
    i, j, z = cam.project(pts)
    wi, wj, wz = win.project(pts)
    assert np.allclose(wi, i - 7) and np.allclose(wj, j - 4) and np.array_equal(wz, z)
    full_rays = cam.pixel_rays().reshape(30, 40, 3)
    assert np.allclose(win.pixel_rays().reshape(4, 6, 3), full_rays[4:8, 7:13], atol=1e-12)


@pytest.mark.parametrize("window", [(-1, 0, 5, 5), (0, 0, 41, 30), (36, 0, 5, 5), (0, 0, 0, 3), ("a", 0, 1, 1)])
def test_windows_outside_the_image_are_refused(scene, window):
    _, _, cam, _ = scene
    with pytest.raises(tc.CameraError, match="window"):
        cam.window(*window)
