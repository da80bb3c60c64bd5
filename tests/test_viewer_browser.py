"""The page of `tilecast view` in a real browser: Debian's chromium and chromium-driver, headless,
driven by selenium (.ci/run installs them; without them these tests skip, saying so). A small
volume and 128² frames keep them quick. Drag -> the image and the camera readout change; a widget
placed on a histogram peak -> the image changes; the saved TF and the downloaded PNG -> `tilecast
render` with that TF and the page's command line writes the same pixels."""
from __future__ import annotations

import json
import shlex
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp", reason="tilecast view needs the 'view' extra (aiohttp)")
pytest.importorskip("simplejpeg", reason="tilecast view needs the 'view' extra (simplejpeg)")
pytest.importorskip("selenium.webdriver", reason="the browser tests need selenium (the 'test' extra)")

from tilecast.viewer.headless import displayed_frames, wait  # noqa: E402
from test_viewer import png_pixels, viewer, volume_file  # noqa: E402,F401 (the server's fixtures)

SIZE = 128


@pytest.fixture(scope="module")
def downloads(tmp_path_factory):
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="module")
def browser(downloads):
    from tilecast.viewer.headless import chrome, find_chromium
    if find_chromium() is None:
        pytest.skip("the browser tests need Debian's chromium and chromium-driver (apt-get install chromium "
                    "chromium-driver; .ci/run does it where apt-get can): not installed here")
    d = chrome(downloads=downloads)
    yield d
    d.quit()


def frames(d):
    return [(f["id"], f["coarse"]) for f in displayed_frames(d)]


def full_frame_after(d, last_id, what="a full frame"):
    return wait(lambda: [i for i, coarse in frames(d) if not coarse and i > last_id], what=what)[-1]


def last_id(d):
    f = frames(d)
    return f[-1][0] if f else 0


def canvas_pixels(d, role="frame"):
    data = d.execute_script(f"""const c = document.querySelector('[data-role={role}]');
        return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data);""")
    return np.asarray(data, np.uint8)


def open_page(d, server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select
    d.get(server.url)
    full_frame_after(d, 0, "the first frame")
    wait(lambda: "table" in d.find_element(By.CSS_SELECTOR, "[data-role=tf-kind]").text, what="the automatic TF")
    before = last_id(d)
    Select(d.find_element(By.CSS_SELECTOR, "[data-role=size]")).select_by_value(str(SIZE))
    full_frame_after(d, before, f"a {SIZE}² frame")
    return d


def test_page_loads_and_drag_orbits(browser, viewer):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    d = open_page(browser, viewer)
    assert d.execute_script("return document.querySelector('[data-role=frame]').width") == SIZE
    camera_before = d.find_element(By.CSS_SELECTOR, "[data-role=camera]").text
    image_before = canvas_pixels(d)
    assert "zenith 45.0° azimuth 102.0°" in camera_before and image_before.reshape(-1, 4)[:, :3].any()
    before = last_id(d)
    canvas = d.find_element(By.CSS_SELECTOR, "[data-role=frame]")
    ActionChains(d).move_to_element(canvas).click_and_hold().move_by_offset(40, 10).move_by_offset(40, 15) \
        .release().perform()
    full_frame_after(d, before, "the frame after the drag")
    assert any(coarse for i, coarse in frames(d) if i > before), "no coarse preview while dragging"
    camera_after = d.find_element(By.CSS_SELECTOR, "[data-role=camera]").text
    assert camera_after != camera_before and "azimuth 102.0°" not in camera_after
    assert not np.array_equal(canvas_pixels(d), image_before)


def _peak(index):
    """(density, gradient) at the centre of the densest histogram bin off the background."""
    h = index.histogram.astype(np.float64).copy()
    h[0, 0] = 0
    di, gi = np.unravel_index(int(np.argmax(h)), h.shape)
    (d0, d1), (g0, g1) = index.hist_density_range, index.hist_gradient_range
    return d0 + (di + 0.5) * (d1 - d0) / h.shape[0], g0 + (gi + 0.5) * (g1 - g0) / h.shape[1]


def _place_gaussian_on_peak(d, server):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    density, gradient = _peak(server.engine.index)
    (d0, d1), (g0, g1) = server.engine.index.hist_density_range, server.engine.index.hist_gradient_range
    hist = d.find_element(By.CSS_SELECTOR, "[data-role=histogram]")
    w, h = hist.size["width"], hist.size["height"]
    x = (density - d0) / (d1 - d0) * w - w / 2          # offsets from the element's centre
    y = h / 2 - (gradient - g0) / (g1 - g0) * h
    before = last_id(d)
    d.find_element(By.CSS_SELECTOR, "[data-role=add-gaussian]").click()
    ActionChains(d).move_to_element_with_offset(hist, int(round(x)), int(round(y))).click().perform()
    full_frame_after(d, before, "the frame after placing a widget")
    spec = json.loads(d.execute_script("return window.tilecast.tfJSON()"))
    return spec, density, (d1 - d0)


def test_widget_on_a_histogram_peak_changes_the_image(browser, viewer):
    from selenium.webdriver.common.by import By
    d = open_page(browser, viewer)
    image_before = canvas_pixels(d)
    hist_before = canvas_pixels(d, "histogram")
    spec, density, span = _place_gaussian_on_peak(d, viewer)
    assert [w["type"] for w in spec["widgets"]] == ["gaussian"]
    assert abs(spec["widgets"][0]["center"][0] - density) < 0.02 * span
    assert "widgets" in d.find_element(By.CSS_SELECTOR, "[data-role=tf-kind]").text
    wait(lambda: not np.array_equal(canvas_pixels(d, "histogram"), hist_before), what="the histogram overlay")
    assert not np.array_equal(canvas_pixels(d), image_before)


def test_saved_tf_and_png_equal_tilecast_render(browser, viewer, downloads, tmp_path):
    """Save TF and download PNG; the page's command line, run with the saved TF, writes the same
    pixels, and the saved JSON is the TF the page holds."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from tilecast.cli import main
    d = open_page(browser, viewer)
    spec, _, _ = _place_gaussian_on_peak(d, viewer)
    canvas = d.find_element(By.CSS_SELECTOR, "[data-role=frame]")
    before = last_id(d)
    ActionChains(d).move_to_element(canvas).click_and_hold().move_by_offset(-30, 20).release().perform()
    full_frame_after(d, before, "the frame after the drag")
    for name in ("tilecast-tf.json", "tilecast-view.png"):
        (downloads / name).unlink(missing_ok=True)
    d.find_element(By.CSS_SELECTOR, "[data-role=save-tf]").click()
    d.find_element(By.CSS_SELECTOR, "[data-role=download-png]").click()
    tf_path = wait(lambda: (downloads / "tilecast-tf.json").exists() and downloads / "tilecast-tf.json",
                   what="the saved TF")
    png_path = wait(lambda: (downloads / "tilecast-view.png").exists() and downloads / "tilecast-view.png",
                    what="the downloaded PNG")
    time.sleep(0.3)                               # the browser renames a finished download into place
    assert json.loads(tf_path.read_text()) == spec
    command = d.find_element(By.CSS_SELECTOR, "[data-role=command]").text
    argv = shlex.split(command)
    assert argv[:3] == ["tilecast", "render", str(viewer.engine.volume_arg)], command
    argv[argv.index("--tf") + 1] = str(tf_path)
    out = tmp_path / "render.png"
    argv[-1] = str(out)
    assert main(argv[1:]) == 0
    rendered = png_pixels(out.read_bytes())
    assert rendered.shape == (SIZE, SIZE, 3) and rendered.any()
    assert np.array_equal(png_pixels(png_path.read_bytes()), rendered)


def test_load_tf_file_and_a_refused_one(browser, viewer, tmp_path):
    """`load TF` reads a --tf JSON file into the page (the frame changes); a file the server refuses
    leaves an error naming the field and the TF it had."""
    from selenium.webdriver.common.by import By
    from test_viewer import BOX_TF
    d = open_page(browser, viewer)
    image_before = canvas_pixels(d)
    good, bad = tmp_path / "box.json", tmp_path / "bad.json"
    good.write_text(json.dumps(BOX_TF))
    bad.write_text(json.dumps({**BOX_TF, "widgets": [{"type": "box", "density": [10, 5], "opacity": 0.5}]}))
    before = last_id(d)
    d.find_element(By.CSS_SELECTOR, "[data-role=tf-file]").send_keys(str(good))
    full_frame_after(d, before, "the frame of the loaded TF")
    assert json.loads(d.execute_script("return window.tilecast.tfJSON()")) == BOX_TF
    wait(lambda: not np.array_equal(canvas_pixels(d), image_before), what="the loaded TF's image")
    d.find_element(By.CSS_SELECTOR, "[data-role=tf-file]").send_keys(str(bad))
    status = d.find_element(By.CSS_SELECTOR, "[data-role=status]")
    wait(lambda: "widgets[0].density" in status.text, what="the error naming the field")
    wait(lambda: json.loads(d.execute_script("return window.tilecast.tfJSON()")) == BOX_TF, what="the TF restored")


def test_clip_plane_control(browser, viewer):
    """The clip-plane checkbox cuts the volume open: the frame changes and the command line gets
    the plane (its pixels against `tilecast render`: test_viewer.py's "cut open" case)."""
    from selenium.webdriver.common.by import By
    d = open_page(browser, viewer)
    image_before = canvas_pixels(d)
    before = last_id(d)
    d.find_element(By.CSS_SELECTOR, "[data-role=plane]").click()
    full_frame_after(d, before, "the clipped frame")
    wait(lambda: "--clip" in d.find_element(By.CSS_SELECTOR, "[data-role=command]").text, what="--clip")
    command = d.find_element(By.CSS_SELECTOR, "[data-role=command]").text
    centre = viewer.engine.volume.extent_xyz / 2
    assert f"--clip {centre[0]:g},{centre[1]:g},{centre[2]:g},1,0,0" in command, command
    assert not np.array_equal(canvas_pixels(d), image_before)


WIDGET_JS = """const done = arguments[arguments.length - 1];
const token = new URLSearchParams(location.search).get("token");
import(`/static/viewer.js?token=${token}`).then((mod) => {
  // anywidget's model, bridged to a websocket of the same server: msg:custom hands (content, DataViews).
  const ws = new WebSocket(`ws://${location.host}/ws?token=${token}`);
  ws.binaryType = "arraybuffer";
  const handlers = [];
  const model = { get: (key) => (key === "size" ? 96 : undefined), send: (m) => ws.send(JSON.stringify(m)),
                  on: (event, cb) => { if (event === "msg:custom") handlers.push(cb); } };
  ws.onmessage = (e) => {
    if (typeof e.data === "string") { handlers.forEach((cb) => cb(JSON.parse(e.data), [])); return; }
    const [header, payload] = mod.decodeBinary(e.data);
    handlers.forEach((cb) => cb(header, [new DataView(payload.buffer, payload.byteOffset, payload.byteLength)]));
  };
  ws.onopen = () => {
    const el = document.createElement("div");
    el.id = "widget";
    document.body.append(el);
    mod.default.render({ model, el });
    done(true);
  };
}).catch((err) => done(String(err)));"""


def test_widget_front_end_renders_through_a_model(browser, viewer):
    """viewer.js's anywidget entry (its default export) mounts the same page on a model's
    send / msg:custom and shows frames: the front end tc.show uses, run without Jupyter."""
    d = browser
    d.get(viewer.url)
    full_frame_after(d, 0, "the page's first frame")
    d.set_script_timeout(60)
    assert d.execute_async_script(WIDGET_JS) is True
    frames = wait(lambda: d.execute_script(
        "const w = document.querySelector('#widget'); return w && w.tilecast ? w.tilecast.latencies : []"),
        what="a frame in the widget")
    assert frames[-1]["width"] == 96 and not frames[-1]["coarse"]
    pixels = np.asarray(d.execute_script("""const c = document.querySelector('#widget [data-role=frame]');
        return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data);"""), np.uint8)
    assert pixels.size == 96 * 96 * 4 and pixels.reshape(-1, 4)[:, :3].any()


def test_resize_recolour_and_delete_widgets(browser, viewer):
    """The editing gestures on a placed gaussian: drag its handle (both widths grow), recolour and
    change its opacity through the inputs, then add a box, select it and delete it with the Delete key;
    each edit is in the TF the page holds and brings a new frame."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    d = open_page(browser, viewer)
    spec, _, _ = _place_gaussian_on_peak(d, viewer)
    g = spec["widgets"][0]
    (d0, d1), (g0, g1) = viewer.engine.index.hist_density_range, viewer.engine.index.hist_gradient_range
    hist = d.find_element(By.CSS_SELECTOR, "[data-role=histogram]")
    w, h = hist.size["width"], hist.size["height"]
    offset = lambda dens, grad: (int(round((dens - d0) / (d1 - d0) * w - w / 2)),
                                 int(round(h / 2 - (grad - g0) / (g1 - g0) * h)))
    spec_now = lambda: json.loads(d.execute_script("return window.tilecast.tfJSON()"))

    before = last_id(d)
    hx, hy = offset(g["center"][0] + g["width"][0], g["center"][1] + g["width"][1])
    ActionChains(d).move_to_element_with_offset(hist, hx, hy).click_and_hold().move_by_offset(15, -10) \
        .release().perform()
    full_frame_after(d, before, "the frame after resizing")
    resized = spec_now()["widgets"][0]
    assert resized["width"][0] > g["width"][0] and resized["width"][1] > g["width"][1], (g, resized)
    assert resized["center"] == g["center"]

    before = last_id(d)
    d.execute_script("""const c = document.querySelector('[data-role=colour]'); c.value = '#00ff00';
        c.dispatchEvent(new Event('input'));
        const o = document.querySelector('[data-role=opacity]'); o.value = '0.9';
        o.dispatchEvent(new Event('input')); o.dispatchEvent(new Event('change'));""")
    full_frame_after(d, before, "the frame after recolouring")
    recoloured = spec_now()["widgets"][0]
    assert recoloured["color"] == [0, 1, 0] and recoloured["opacity"] == 0.9

    before = last_id(d)
    d.find_element(By.CSS_SELECTOR, "[data-role=add-box]").click()
    bx, by = offset(d0 + 0.85 * (d1 - d0), g0 + 0.8 * (g1 - g0))
    ActionChains(d).move_to_element_with_offset(hist, bx, by).click().perform()
    full_frame_after(d, before, "the frame with the box")
    assert [x["type"] for x in spec_now()["widgets"]] == ["gaussian", "box"]
    ActionChains(d).move_to_element_with_offset(hist, bx, by).click().perform()     # select it
    before = last_id(d)
    hist.send_keys(Keys.DELETE)
    full_frame_after(d, before, "the frame after deleting")
    assert [x["type"] for x in spec_now()["widgets"]] == ["gaussian"]
