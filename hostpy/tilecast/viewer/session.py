"""The viewer's message protocol, the same over the page's websocket and a notebook widget's comm.

Client -> server: JSON objects with a `type`:
  hello                                   -> text {type: "hello", ...Engine.info()} + binary "histogram"
  render {id, camera, options, region, coarse} -> binary "frame" (JPEG), superseding any render waiting
  tf {id, spec}                           -> binary "overlay" (the TF over the histogram, RGBA)
  preset {id, name}                       -> text {type: "preset", name, spec}
  png {id, camera, options, region}       -> binary "png" (the full frame as `tilecast render` writes it)
Server -> client, also: text {type: "error", id, request, message} for anything refused; the session
goes on. A binary message is a 4-byte big-endian header length, the header (JSON, with `kind`, `id`)
and the payload. Fields are checked in viewer.state before any work is queued."""
from __future__ import annotations

import itertools
import json
import logging
import struct
import time

from ..errors import TilecastError
from . import state
from .engine import JPEG_QUALITY, frame_stats, jpeg_bytes, overlay_image, png_of, preview_pixels

log = logging.getLogger("tilecast.viewer")
MAX_MESSAGE = 8 << 20            # bytes of one client message (a 256 x 64 table TF is about 1 MB)
TYPES = ("hello", "render", "tf", "preset", "png")
_ids = itertools.count(1)


def pack(header, payload=b""):
    """header (JSON) and payload as one binary message: 4-byte length, header, payload."""
    h = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">I", len(h)) + h + bytes(payload)


def _no_constants(name):
    raise ValueError(f"{name} is not a JSON number")


def parse_message(text):
    """A client message (str or bytes) -> dict with a known `type`, or TilecastError saying why not."""
    if isinstance(text, (bytes, bytearray)):
        if len(text) > MAX_MESSAGE:
            raise TilecastError(f"message of {len(text)} bytes exceeds {MAX_MESSAGE}")
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError:
            raise TilecastError("message is not UTF-8 JSON text") from None
    if len(text) > MAX_MESSAGE:
        raise TilecastError(f"message of {len(text)} characters exceeds {MAX_MESSAGE}")
    try:
        msg = json.loads(text, parse_constant=_no_constants)
    except (ValueError, RecursionError) as e:
        raise TilecastError(f"message is not valid JSON: {str(e)[:200]}") from None
    if not isinstance(msg, dict):
        raise TilecastError(f"message must be a JSON object, got {type(msg).__name__}")
    if msg.get("type") not in TYPES:
        raise TilecastError(f"unknown message type {str(msg.get('type'))[:80]!r} (known: {', '.join(TYPES)})")
    mid = msg.get("id")
    if mid is not None and (isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid < 2 ** 53):
        raise TilecastError(f"id must be a non-negative integer, got {str(mid)[:80]}")
    return msg


class Session:
    """One client's state (its transfer function) and its requests to the shared Engine. `send`
    takes (header dict, payload bytes or None) and may be called from the render thread; a
    transport that has gone away makes it a no-op."""

    def __init__(self, engine, send):
        self.engine, self._send = engine, send
        self.key = next(_ids)
        self.tf, self.spec = None, None
        self.closed = False

    def send(self, header, payload=None):
        if not self.closed:
            try:
                self._send(header, payload)
            except Exception:               # the transport went away mid-send: nothing to tell
                log.debug("send failed", exc_info=True)

    def error(self, message, request=None, mid=None):
        self.send({"type": "error", "id": mid, "request": request, "message": str(message)})

    def close(self):
        self.closed = True
        self.engine.drop(self.key)

    def receive(self, data):
        """Handle one message (text, bytes or an already decoded dict); errors are replied, not raised."""
        request = mid = None
        try:
            # The widget's comm hands over decoded JSON: encoded again, it meets the same checks.
            msg = parse_message(json.dumps(data) if isinstance(data, dict) else data)
            request, mid = msg["type"], msg.get("id")
            getattr(self, "_on_" + request)(msg)
        except TilecastError as e:
            self.error(e, request, mid)
        except (TypeError, ValueError, OverflowError) as e:
            self.error(f"bad message: {e}", request, mid)

    # ------------------------------------------------------------------ handlers (caller's thread)
    def _on_hello(self, msg):
        self.send({"type": "hello", **self.engine.info()})
        h = self.engine.histogram
        self.send({"kind": "histogram", "id": msg.get("id"), "width": h.shape[1], "height": h.shape[0]}, h.tobytes())

    def _view(self, msg):
        allowed = {"type", "id", "camera", "options", "region", "coarse"}
        extra = sorted(set(msg) - allowed)
        if extra:
            raise TilecastError(f"{msg['type']}: unknown field {extra[0][:80]!r}")
        cam, cfields = state.parse_camera(msg.get("camera", {}), self.engine.volume)
        options = state.parse_options(msg.get("options", {}))
        region = state.parse_region(msg.get("region"))
        coarse = msg.get("coarse", False)
        if not isinstance(coarse, bool):
            raise TilecastError(f"coarse must be true or false, got {coarse!r}")
        return {"camera": cam, "fields": cfields, "options": options, "region": region, "coarse": coarse}

    def _on_render(self, msg):
        view = self._view(msg)
        mid = msg.get("id")
        self.engine.submit(self.key, "render", lambda: self._guard("render", mid, self._render, mid, view))

    def _on_png(self, msg):
        view = self._view(msg)
        mid = msg.get("id")
        self.engine.submit(self.key, "png", lambda: self._guard("png", mid, self._png, mid, view))

    def _on_tf(self, msg):
        spec = state.check_spec(msg.get("spec"))
        mid = msg.get("id")
        self.engine.submit(self.key, "tf", lambda: self._guard("tf", mid, self._tf, mid, spec))

    def _on_preset(self, msg):
        name = msg.get("name")
        mid = msg.get("id")
        self.engine.submit(self.key, "preset", lambda: self._guard("preset", mid, self._preset, mid, name))

    # ------------------------------------------------------------------ jobs (render thread)
    def _guard(self, request, mid, fn, *args):
        if self.closed:
            return
        try:
            fn(*args)
        except TilecastError as e:
            self.error(e, request, mid)
        except MemoryError:
            self.error("out of memory (ask for a smaller image)", request, mid)

    def _current_tf(self, options):
        return self.tf if self.tf is not None else self.engine.default_tf(options)

    def _render(self, mid, view):
        cam, options, coarse = view["camera"], view["options"], view["coarse"]
        region, rfields = view["region"]
        frame, seconds = self.engine.render(self._current_tf(options), cam, options, coarse, region)
        if self.closed:
            return
        t = time.perf_counter()
        h, w = frame.rgba.shape[:2]
        jpeg = jpeg_bytes(preview_pixels(frame), JPEG_QUALITY[coarse])
        header = {"kind": "frame", "id": mid, "coarse": coarse, "width": w, "height": h,
                  "stats": dict(frame_stats(frame.stats), render_ms=seconds * 1e3,
                                encode_ms=(time.perf_counter() - t) * 1e3),
                  "camera": dict(view["fields"], eye=cam.eye.tolist(), up=cam.true_up.tolist()), "options": options,
                  "region": rfields,
                  "command": state.command_line(self.engine.volume_arg, view["fields"], options, rfields,
                                                extra=self.engine.cli_extra)}
        self.send(header, jpeg)

    def _png(self, mid, view):
        cam, options = view["camera"], view["options"]
        frame, _ = self.engine.render(self._current_tf(options), cam, options, region=view["region"][0])
        self.send({"kind": "png", "id": mid, "width": cam.width, "height": cam.height}, png_of(frame))

    def _tf(self, mid, spec):
        tf = self.engine.transfer_function(spec)
        self.tf, self.spec = tf, spec
        over, amax = overlay_image(self.engine.index, tf)
        self.send({"kind": "overlay", "id": mid, "width": over.shape[1], "height": over.shape[0],
                   "max_opacity": amax, "bins": list(tf.shape)}, over.tobytes())

    def _preset(self, mid, name):
        self.send({"type": "preset", "id": mid, "name": name, "spec": self.engine.preset(name)})

