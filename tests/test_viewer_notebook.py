"""The notebook side of the viewer without a browser or kernel: Frame._repr_png_ is the PNG that
save() writes, and tc.show()'s widget answers the viewer's protocol over its comm with the frames
the Renderer makes."""
from __future__ import annotations

import time

import numpy as np
import pytest

import tilecast as tc
from tilecast import procedural

from conftest import device_spec
from test_viewer import BOX_TF, png_pixels


def test_frame_repr_png_is_the_saved_png(tmp_path):
    r = tc.Renderer(procedural.spherical_shell(24), device=device_spec(), cache=False)
    frame = r.render(tc.default_transfer_function(r.index), tc.Camera.paper_view(r.volume, width=40, height=30))
    blob = frame._repr_png_()
    assert blob.startswith(b"\x89PNG\r\n\x1a\n")
    frame.save(tmp_path / "f.png")
    assert np.array_equal(png_pixels(blob), png_pixels((tmp_path / "f.png").read_bytes()))
    assert png_pixels(blob).shape == (30, 40, 3) and png_pixels(blob).any()


def test_show_widget_answers_the_protocol():
    pytest.importorskip("anywidget", reason="tc.show needs the 'notebook' extra (anywidget)")
    simplejpeg = pytest.importorskip("simplejpeg", reason="tc.show needs the 'view' extra (simplejpeg)")
    vol = procedural.spherical_shell(32)
    w = tc.show(vol, size=64, device=device_spec(), cache=False)
    sent = []
    w.send = lambda content, buffers=None: sent.append((content, buffers))
    try:
        assert "export default" in w._esm and w.size == 64
        camera = {"width": 64, "height": 64, "zenith": 60.0}

        def wait_for(kind):
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                hit = [m for m in sent if m[0].get("kind") == kind or m[0].get("type") == kind]
                if hit:
                    return hit[-1]
                time.sleep(0.02)
            raise AssertionError(f"no {kind!r} message; got {[m[0] for m in sent]}")

        w._on_message(w, {"type": "hello"}, [])
        hello = wait_for("hello")[0]
        assert hello["volume"]["shape_zyx"] == [32, 32, 32]
        (hist, buffers) = wait_for("histogram")
        assert len(buffers[0]) == hist["width"] * hist["height"]
        w._on_message(w, {"type": "tf", "id": 1, "spec": BOX_TF}, [])
        w._on_message(w, {"type": "render", "id": 2, "camera": camera}, [])
        w._on_message(w, {"type": "png", "id": 3, "camera": camera}, [])
        header, (jpeg,) = wait_for("frame")
        _, (png,) = wait_for("png")
        w._on_message(w, {"type": "render", "id": 4, "camera": {"zenith": float("nan")}}, [])
        w._on_message(w, ["not", "a", "dict"], [])
        wait_for("error")
        errors = [m[0]["message"] for m in sent if m[0].get("type") == "error"]
    finally:
        w.close()
    assert not w.engine._thread.is_alive()          # the widget's own render thread ended with it
    r = tc.Renderer(vol, device=device_spec(), cache=False)
    want = r.render(tc.TransferFunction.from_spec(BOX_TF), tc.Camera.paper_view(vol, 60.0, 102.0, "far", 64, 64))
    assert np.array_equal(png_pixels(png), want.to_uint8())
    assert header["id"] == 2 and simplejpeg.decode_jpeg(jpeg).shape == (64, 64, 3)
    assert any("not a JSON number" in e for e in errors) and any("unknown message type" in e for e in errors)
