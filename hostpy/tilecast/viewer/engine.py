"""The viewer's render worker: one thread that owns the Renderer (index and device buffers made once;
a TF edit redoes only classification and Phase I/II), fed through latest-wins slots: each client
has one slot per kind of request, and a newer request replaces the one waiting there, so a fast
drag never queues up old frames. Clients are served in turn. Idle, the thread sleeps on a
condition variable (no polling)."""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict

import numpy as np

from ..errors import TilecastError
from ..histplot import tf_on_histogram_grid
from ..render import Renderer
from ..transfer import TransferFunction
from . import presets
from .state import OPTION_DEFAULTS, renderer_kwargs

log = logging.getLogger("tilecast.viewer")

KIND_ORDER = ("preset", "tf", "render", "png")   # within one client: a TF before the frame that needs it
COARSE_SECONDS = 0.035       # render budget of a coarse frame (the 50 ms target less transport and decode)
MAX_COARSE_FACTOR = 16.0
COARSE_MIN_SIDE = 96         # pixels: below this, fixed per-frame costs dominate and the preview says little
JPEG_QUALITY = {False: 90, True: 75}
RENDERERS_KEPT = 2           # option sets whose Renderer stays (two clients with different options)


def jpeg_bytes(pixels, quality):
    """JPEG of (H, W, 3) RGB or (H, W, 4) RGBX uint8 pixels (the fourth channel is not encoded), 4:2:0
    chroma as web JPEGs are: 1024² full frames 4 ms sooner on screen than 4:4:4 (the PNG is exact)."""
    import simplejpeg
    pixels = np.ascontiguousarray(pixels)
    return simplejpeg.encode_jpeg(pixels, quality=quality, colorspace="RGBX" if pixels.shape[2] == 4 else "RGB",
                                  colorsubsampling="420")


def preview_pixels(frame):
    """uint8 RGBX over black for the JPEG preview (X: the opacity, not encoded), in float32 over
    the whole contiguous RGBA: 5 ms for 1024² where the RGB slice took 11 ms and Frame.to_uint8's
    float64 path 44 ms (2-vCPU EPYC); they differ from to_uint8 by at most one level, below JPEG's
    loss. Colour of a premultiplied frame is >= 0, so only the top is clamped."""
    c = np.multiply(frame.rgba, np.float32(255.0))
    c += np.float32(0.5)
    np.minimum(c, np.float32(255.0), out=c)
    return c.astype(np.uint8)


def png_of(frame):
    """The 8-bit RGB PNG `tilecast render -o x.png` writes for this frame, as bytes."""
    return frame.to_png()


def histogram_image(index):
    """The log 2-D histogram as uint8 grey, (Ng, Nd) with gradient rising along rows (row 0 = lowest)."""
    h = np.log1p(index.histogram.astype(np.float64)).T
    top = h.max()
    return np.zeros(h.shape, np.uint8) if top <= 0 else np.floor(h / top * 255 + 0.5).astype(np.uint8)


def overlay_image(index, tf):
    """RGBA uint8 (Ng, Nd, 4) of the TF at the histogram's bins, laid over as `tilecast histogram`
    does (colour with strength sqrt(opacity / max opacity)), lighter so that the histogram shows
    through, and the maximum opacity."""
    rgba = tf_on_histogram_grid(index, tf)
    a = rgba[..., 3]
    amax = float(a.max())
    out = np.zeros(rgba.shape, np.uint8)
    out[..., :3] = np.floor(np.clip(rgba[..., :3], 0, 1) * 255 + 0.5)
    if amax > 0:
        out[..., 3] = np.floor(0.6 * np.sqrt(a / amax) * 255 + 0.5)
    return out, amax


def frame_stats(stats):
    """The readout's share of Frame.stats (JSON-ready; per-task lists left out)."""
    keys = ("compositions", "traversal_steps", "esl_efficiency", "beyond_k_share", "tasks", "lanes", "block_size",
            "tile_size", "k", "work_groups")
    out = {key: stats[key] for key in keys if key in stats}
    out.update(phase1_ms=stats["phase1_seconds"] * 1e3, phase2_ms=stats["phase2_seconds"] * 1e3,
               classify_ms=stats["classify_seconds"] * 1e3)
    return out


class Engine:
    """Renders for any number of clients on one worker thread. submit(client, kind, job) puts a
    zero-argument callable in the client's slot for `kind` (replacing one not yet started); the
    worker runs the jobs, each client's in KIND_ORDER, clients in turn."""

    def __init__(self, volume, volume_arg="VOL", device=None, cache=True, subcube=None, progress=None,
                 cli_extra=()):
        self.volume, self.volume_arg, self.cli_extra = volume, str(volume_arg), tuple(cli_extra)
        base = {"cache": cache, "progress": progress}
        if subcube is not None:
            base["subcube"] = subcube
        first = Renderer(volume, device=device, **base, **renderer_kwargs(OPTION_DEFAULTS))
        self._first = first
        self._renderers = OrderedDict([(self._key(OPTION_DEFAULTS), first)])
        self.index = first.index
        self.histogram = histogram_image(self.index)
        self._tfs = OrderedDict()
        self._presets = {}
        self.coarse_factor = 2.0
        self._cond = threading.Condition()
        self._pending = OrderedDict()      # client -> {kind: job}
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="tilecast-viewer-render", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ slots and the worker
    def submit(self, client, kind, job):
        with self._cond:
            self._pending.setdefault(client, {})[kind] = job
            self._cond.notify()

    def drop(self, client):
        """Forget a client's waiting jobs (it went away); a job already running finishes unseen."""
        with self._cond:
            self._pending.pop(client, None)

    def close(self):
        with self._cond:
            self._stop = True
            self._pending.clear()
            self._cond.notify()
        self._thread.join(timeout=30)

    def _next(self):
        with self._cond:
            while not self._pending and not self._stop:
                self._cond.wait()
            if self._stop:
                return None, None
            client, jobs = next(iter(self._pending.items()))
            kind = next(k for k in KIND_ORDER if k in jobs)
            job = jobs.pop(kind)
            del self._pending[client]
            if jobs:                        # the client's other jobs wait behind the other clients
                self._pending[client] = jobs
            return client, job

    def _run(self):
        while True:
            client, job = self._next()
            if job is None:
                return
            try:
                job()
            except Exception:              # a job reports its own errors; this is a bug, not input
                log.exception("viewer job failed")

    # ------------------------------------------------------------------ what the jobs call (worker thread)
    @staticmethod
    def _key(options):
        return tuple(sorted(options.items()))

    def renderer(self, options):
        """The Renderer of these options (checked by Renderer.with_options), kept for the last few
        sets: each shares the first one's index, device and device buffers."""
        key = self._key(options)
        r = self._renderers.get(key)
        if r is None:
            r = self._first.with_options(**renderer_kwargs(options))
            self._renderers[key] = r
            while len(self._renderers) > RENDERERS_KEPT:
                self._renderers.popitem(last=False)
        self._renderers.move_to_end(key)
        return r

    def transfer_function(self, spec):
        """TransferFunction.from_spec of a checked spec, kept for the last few specs (by JSON text)."""
        import json
        text = json.dumps(spec, sort_keys=True)
        tf = self._tfs.get(text)
        if tf is None:
            tf = TransferFunction.from_spec(spec, name="tf")
            self._tfs[text] = tf
            while len(self._tfs) > 8:
                self._tfs.popitem(last=False)
        self._tfs.move_to_end(text)
        return tf

    def preset(self, name):
        if name not in presets.NAMES:
            raise TilecastError(f"preset: unknown name {name!r} (known: {', '.join(presets.NAMES)})")
        if name not in self._presets:
            self._presets[name] = presets.preset(self.index, name)
        return self._presets[name]

    def coarse_camera(self, camera):
        """The camera of a coarse preview: the same view with 1/f of the pixels per side, f chosen
        from the last coarse frames so that one renders in about COARSE_SECONDS."""
        from ..camera import Camera
        # One factor for both sides keeps the aspect ratio (and so the view) of the full frame.
        f = max(1.0, min(self.coarse_factor, min(camera.width, camera.height) / COARSE_MIN_SIDE))
        w, h = max(1, int(round(camera.width / f))), max(1, int(round(camera.height / f)))
        return Camera(camera.eye, camera.target, camera.up, camera.fov, w, h)

    def _adapt(self, seconds):
        # Pixels cost about linearly: scale the side by sqrt(time / budget), damped, within [2, MAX_COARSE_FACTOR].
        f = self.coarse_factor * math.sqrt(max(seconds, 1e-4) / COARSE_SECONDS) ** 0.5
        self.coarse_factor = min(max(f, 2.0), MAX_COARSE_FACTOR)

    def render(self, tf, camera, options, coarse=False, region=None):
        """(Frame, seconds) of one view (region: a clip.Region or None); a coarse one at fewer pixels
        (coarse_camera)."""
        r = self.renderer(options)
        cam = self.coarse_camera(camera) if coarse else camera
        t = time.perf_counter()
        frame = r.render(tf, cam, crop=region)
        seconds = time.perf_counter() - t
        if coarse:
            self._adapt(seconds)
        return frame, seconds

    def default_tf(self, options):
        """What `tilecast render` takes without --tf: the automatic TF, the grey ramp for projections."""
        from ..transfer import default_transfer_function, grey_ramp_transfer_function
        return (default_transfer_function(self.index) if options["blend"] == "composite"
                else grey_ramp_transfer_function(self.index))

    def info(self):
        """What a client needs to set up: the volume, the histogram's axes, defaults and limits."""
        from .state import MAX_SIDE, MIN_SIDE
        vol, idx = self.volume, self.index
        ext = [float(v) for v in vol.extent_xyz]
        radius = float(np.linalg.norm(ext)) / 2
        return {"volume": {"name": vol.name, "shape_zyx": list(vol.shape), "dtype": str(vol.dtype),
                           "spacing_zyx": [float(s) for s in vol.spacing], "extent_xyz": ext,
                           "centre": [e / 2 for e in ext], "radius": radius},
                "histogram": {"density_range": list(map(float, idx.hist_density_range)),
                              "gradient_range": list(map(float, idx.hist_gradient_range)),
                              "bins": list(idx.histogram.shape)},
                "options": dict(OPTION_DEFAULTS), "presets": list(presets.NAMES),
                "limits": {"min_side": MIN_SIDE, "max_side": MAX_SIDE},
                "device": self._first.rt.describe()}

