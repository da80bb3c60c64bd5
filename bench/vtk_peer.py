"""A peer in the same run: VTK's CPU ray caster `vtkFixedPointVolumeRayCastMapper`, rendered
off-screen (VTK's EGL window on Mesa's llvmpipe, no display), with the same volume, views, image
size, sample distance and transfer function as tilecast, timed in the same process.

    python -m tilecast.bench.vtk_peer --dataset bonsai --size 512,1024 --threads 2 --out DIR

VTK is an optional extra (`pip install vtk`; the 9.x wheels carry EGL and OSMesa off-screen
windows; EGL needs the system's libEGL with Mesa: Debian `libegl1 libegl-mesa0 libgl1-mesa-dri`).

What makes the comparison fair (each point mirrors a line of README.md's conventions):

- Geometry: vtkImageData of dimensions (nx, ny, nz), spacing (sx, sy, sz), origin 0, scalars
  data[z, y, x] in C order (x fastest), so voxel (x, y, z) sits at (x*sx, y*sy, z*sz) in both.
  VTK's camera gets tilecast's eye, target, true up and vertical view angle, the window tilecast's
  width and height; VTK casts one ray through each pixel centre (image sample distance 1, its
  minimum and maximum pinned to 1, auto-adjust off). VTK's image is bottom-up and is flipped.
- Sampling: sample distance 0.5 x smallest spacing (tilecast's step 0.5), trilinear
  interpolation, no shading, ScalarOpacityUnitDistance = smallest spacing, so VTK's opacity
  correction exponent (SampleDistance / UnitDistance) equals tilecast's step. tilecast samples
  at multiples of the step from the eye, VTK from the ray's entry into the box (a sub-step shift);
  rays stop at opacity 0.99 (tilecast) / about 0.992 (VTK).
- Transfer function (`separable_tf`): VTK's per-sample opacity is
  corrected_scalar_opacity(d) x gradient_opacity(g) -- the gradient factor multiplies *after* the
  opacity correction (vtkFixedPointVolumeRayCastCompositeGOHelper) -- with colour(d). tilecast's
  table is built so that its own correction 1-(1-a)^step lands on exactly that product:
  a_tc(d, g) = 1 - (1 - c(d) * go(g))^(1/step), c(d) = 1 - (1 - a_s(d))^step. The table's bins are
  VTK's table entries: one density bin per integer value for integer data, and 256 gradient bins
  matching VTK's 8-bit gradient magnitudes. VTK's fixed-point trilinear interpolation adds 0x7fff
  before its final shift, i.e. takes the *ceiling* of the interpolated value as table index, so
  tilecast's bin i covers (value i-1, value i] (with nearest-centred bins instead, VTK's images
  came out 3 % brighter and the mean |difference| doubled).
- Gradient units: VTK's gradient magnitude is per *average* voxel spacing (central differences
  divided by spacing/avg spacing), quantized to 8 bits over [0, range/4] and clamped there; tilecast's
  is per world unit (README). `gradient_points` are given in tilecast's units and multiplied by the
  average spacing for VTK; tilecast's gradient bins are VTK's 256 levels, its last bin takes what VTK
  clamps. Remaining differences are at the volume border (VTK's one-sided differences are half of
  tilecast's, and VTK's 1-component path also halves z differences at its thread slab seams) and
  the 8-bit quantization. To keep these second-order, the default gradient opacity is a gentle
  ramp (0.35 at |grad| = 0 rising linearly to 1 at the 90th percentile of |grad|, `ramp_points`);
  `gradient="none"` makes it constant 1 (exact in both; VTK then takes its faster no-gradient
  path, so report which one a ratio used).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tilecast.atomic import atomic_write
from tilecast.options import MAX_K

from .run import MAX_SIZE, MAX_THREADS, distance, integer, integers, view_angles

DIFF_GAIN = 4.0          # |difference| panel of save_side_by_side is shown x4 (clipped)
VTK_MAX_TABLE = 4096     # tilecast density bins at most (VTK uses up to 32768 for wide ranges)
CEIL_GUARD = 1e-3        # bins shifted by this fraction so that exact table values (constant regions) hit their own bin


# --------------------------------------------------------------------------- VTK import

def _vtk():
    """The VTK classes used here (imported lazily; EGL chosen as the off-screen window unless the
    caller set VTK_DEFAULT_OPENGL_WINDOW, e.g. to vtkOSOpenGLRenderWindow for OSMesa)."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    from vtkmodules.vtkCommonCore import vtkMultiThreader, vtkVersion
    from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
    from vtkmodules.vtkRenderingCore import (vtkColorTransferFunction, vtkRenderer, vtkRenderWindow, vtkVolume,
                                             vtkVolumeProperty, vtkWindowToImageFilter)
    from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL render window)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401  (the ray-cast image display helper)
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    return dict(vtkMultiThreader=vtkMultiThreader, vtkVersion=vtkVersion, vtkImageData=vtkImageData,
                vtkPiecewiseFunction=vtkPiecewiseFunction, vtkColorTransferFunction=vtkColorTransferFunction,
                vtkRenderer=vtkRenderer, vtkRenderWindow=vtkRenderWindow, vtkVolume=vtkVolume,
                vtkVolumeProperty=vtkVolumeProperty, vtkWindowToImageFilter=vtkWindowToImageFilter,
                vtkFixedPointVolumeRayCastMapper=vtkFixedPointVolumeRayCastMapper,
                numpy_to_vtk=numpy_to_vtk, vtk_to_numpy=vtk_to_numpy)


def vtk_available():
    """True when the vtk package (with its rendering and volume modules) imports."""
    try:
        _vtk()
    except Exception:  # ImportError, or a wheel whose native libraries do not load
        return False
    return True


def vtk_version():
    return _vtk()["vtkVersion"].GetVTKVersion()


# --------------------------------------------------------------------------- transfer function

def _table_axes(volume):
    """VTK's scalar table: n entries at values lo + i*(hi-lo)/(n-1) (integers for integer data with a
    range under 32768), indexed by the *ceiling* of the interpolated value (its fixed-point
    interpolation adds 0x7fff before the final shift). Returns (sample values, tilecast
    density_range) with bin i covering (value i-1, value i], so tilecast's floor look-up is VTK's ceil."""
    lo, hi = volume.value_range
    if hi <= lo:
        hi = lo + 1.0
    if volume.dtype.kind in "iu" and hi - lo <= 32767:
        n = int(round(hi - lo)) + 1
    else:
        n = 32768
    n = min(n, VTK_MAX_TABLE)
    values = np.linspace(lo, hi, n)
    w = (hi - lo) / (n - 1)
    return values, (lo - w + CEIL_GUARD * w, hi + CEIL_GUARD * w)


def _gradient_axis(volume):
    """VTK's 256 gradient levels in tilecast's units (data per world unit): level i is
    i * (range/4)/255 per average spacing, indexed (like densities) by the ceiling of the
    interpolated level. Returns (level values, tilecast gradient_range), bin i = (level i-1, level i]."""
    lo, hi = volume.value_range
    rng = (hi - lo) if hi > lo else 1.0
    avg = float(np.mean(volume.spacing))
    q = 0.25 * rng / 255.0 / avg
    return np.arange(256) * q, (-q + CEIL_GUARD * q, 255 * q + CEIL_GUARD * q)


def _interp(points, x):
    pts = np.asarray(points, np.float64)
    pts = pts[np.argsort(pts[:, 0], kind="stable")]
    return np.stack([np.interp(x, pts[:, 0], pts[:, c]) for c in range(1, pts.shape[1])], axis=-1)


@dataclass
class SeparableTF:
    """One transfer function for both renderers.

    scalar_points [(density, opacity)], gradient_points [(|grad| in data units per world unit,
    factor)] or None for a constant 1, color_points [(density, r, g, b)]: piecewise linear, as VTK
    reads them. `tilecast` is the equivalent tilecast TransferFunction (see the module docstring)."""
    scalar_points: list
    gradient_points: list | None
    color_points: list
    tilecast: object
    step: float = 0.5
    avg_spacing: float = 1.0
    notes: dict = field(default_factory=dict)

    def vtk_functions(self):
        """(vtkColorTransferFunction, scalar vtkPiecewiseFunction, gradient vtkPiecewiseFunction or
        None) built from the same points (gradient abscissae converted to VTK's units)."""
        return vtk_functions(self.scalar_points, self.gradient_points, self.color_points, self.avg_spacing)


def vtk_functions(scalar_points, gradient_points, color_points, avg_spacing=1.0):
    v = _vtk()
    ctf = v["vtkColorTransferFunction"]()
    ctf.SetColorSpaceToRGB()
    for d, r, g, b in color_points:
        ctf.AddRGBPoint(float(d), float(r), float(g), float(b))
    sof = v["vtkPiecewiseFunction"]()
    for d, a in scalar_points:
        sof.AddPoint(float(d), float(a))
    gof = None
    if gradient_points is not None:
        gof = v["vtkPiecewiseFunction"]()
        for g, a in gradient_points:
            gof.AddPoint(float(g) * avg_spacing, float(a))
    return ctf, sof, gof


def tilecast_table(volume, scalar_points, gradient_points, color_points, step=0.5):
    """The tilecast TransferFunction whose composited per-sample opacity and colour equal VTK's for
    these points: tables sampled where VTK samples them, gradient factor applied after correction."""
    import tilecast as tc
    dvals, drange = _table_axes(volume)
    gvals, grange = _gradient_axis(volume)
    a_s = np.clip(_interp(scalar_points, dvals)[:, 0], 0.0, 1.0)
    # VTK corrects only opacities above 1e-4 (UpdateColorTable); the rest stay as given.
    corr = np.where(a_s > 1e-4, 1.0 - np.power(1.0 - a_s, step), a_s)
    go = np.ones_like(gvals) if gradient_points is None else np.clip(_interp(gradient_points, gvals)[:, 0], 0.0, 1.0)
    eff = np.clip(corr[:, None] * go[None, :], 0.0, 1.0)
    alpha = 1.0 - np.power(1.0 - eff, 1.0 / step)
    rgb = np.clip(_interp(color_points, dvals), 0.0, 1.0)
    table = np.empty((len(dvals), len(gvals), 4))
    table[..., :3] = rgb[:, None, :]
    table[..., 3] = np.clip(alpha, 0.0, 1.0)
    return tc.TransferFunction.from_table(table, density_range=drange, gradient_range=grange, name="vtk-separable")


def ramp_points(index):
    """Separable TF points from a volume index's 2-D histogram (density x gradient magnitude), fixed
    here so that the comparison does not move when tilecast's default TF does (this is the ramp TF
    that was tilecast's default when the peer was written): opacity 0 up to the 2nd percentile of
    the non-background densities (or just above a dominant peak), then 0.04 + 0.5 x^1.5 up to the
    99.9th; gradient factor 0.35 at |grad| = 0 rising linearly to 1 at the 90th percentile of |grad|;
    colour dark red -> orange -> near white with density. Returns (scalar_points, gradient_points
    in data units per world unit, color_points, g90)."""
    from tilecast.autotf import ramp_parameters
    lo_d, hi_d, g90, d_edges, g_edges = ramp_parameters(index)
    dc = np.linspace(d_edges[0], d_edges[-1], 257)
    x = np.clip((dc - lo_d) / (hi_d - lo_d), 0.0, 1.0)
    op = np.where(dc > lo_d, 0.04 + 0.5 * x ** 1.5, 0.0)
    scalar_points = [(float(d), float(a)) for d, a in zip(dc, op)]
    color_points = [(float(d), float(0.55 + 0.45 * t), float(0.15 + 0.8 * t ** 1.2), float(0.08 + 0.8 * t ** 2.5))
                    for d, t in zip(dc, x)]
    gradient_points = [(0.0, 0.35), (g90, 1.0)]
    return scalar_points, gradient_points, color_points, g90


def separable_tf(volume, gradient="ramp", index=None, step=0.5):
    """The comparison TF for `volume` (see ramp_points), for both renderers (a SeparableTF).
    gradient="ramp" keeps its gentle gradient factor (0.35 -> 1 up to the 90th percentile of |grad|,
    wide enough that VTK's 8-bit gradient levels and border differences matter little);
    "none" makes it constant 1 (exact in both)."""
    import tilecast as tc
    if gradient not in ("ramp", "none"):
        raise ValueError(f"gradient must be 'ramp' or 'none', got {gradient!r}")
    if index is None:
        index = tc.build_index(volume)
    scalar_points, gradient_points, color_points, g90 = ramp_points(index)
    if gradient == "none":
        gradient_points = None
    tf = tilecast_table(volume, scalar_points, gradient_points, color_points, step)
    gvals, _ = _gradient_axis(volume)
    notes = {"gradient": gradient, "gradient_factor": "none" if gradient_points is None else "0.35 -> 1 over [0, g90]",
             "g90_world": g90, "vtk_gradient_clamp_world": float(gvals[-1]),
             "density_bins": tf.shape[0], "gradient_bins": tf.shape[1]}
    return SeparableTF(scalar_points, gradient_points, color_points, tf, step, float(np.mean(volume.spacing)), notes)


# --------------------------------------------------------------------------- the VTK renderer

class VtkPeer:
    """One off-screen VTK scene for a volume and TF, kept across views so that VTK's per-volume
    work (gradients, tables, space-leaping grid) is done once, in the first (warm-up) frame."""

    def __init__(self, volume, scalar_points, gradient_points, color_points, threads=None, width=512, height=512):
        v = self._v = _vtk()
        if threads:
            v["vtkMultiThreader"].SetGlobalMaximumNumberOfThreads(int(threads))
        self.volume = volume
        nz, ny, nx = volume.shape
        sz, sy, sx = volume.spacing
        img = v["vtkImageData"]()
        img.SetDimensions(nx, ny, nz)
        img.SetSpacing(sx, sy, sz)
        img.SetOrigin(0.0, 0.0, 0.0)
        self._data = np.ascontiguousarray(volume.data).reshape(-1)  # x fastest; kept alive for VTK
        arr = v["numpy_to_vtk"](self._data, deep=0)
        arr.SetName("density")
        img.GetPointData().SetScalars(arr)
        self.image_data = img

        avg = float(np.mean(volume.spacing))
        ctf, sof, gof = vtk_functions(scalar_points, gradient_points, color_points, avg)
        prop = v["vtkVolumeProperty"]()
        prop.SetColor(ctf)
        prop.SetScalarOpacity(sof)
        if gof is not None:
            prop.SetGradientOpacity(gof)
        prop.SetInterpolationTypeToLinear()
        prop.ShadeOff()
        prop.SetScalarOpacityUnitDistance(min(volume.spacing))
        self.property = prop

        m = v["vtkFixedPointVolumeRayCastMapper"]()
        m.SetInputData(img)
        m.SetBlendModeToComposite()
        step = 0.5 * min(volume.spacing)
        m.AutoAdjustSampleDistancesOff()
        m.LockSampleDistanceToInputSpacingOff()
        m.SetSampleDistance(step)
        m.SetInteractiveSampleDistance(step)
        m.SetImageSampleDistance(1.0)
        m.SetMinimumImageSampleDistance(1.0)
        m.SetMaximumImageSampleDistance(1.0)
        m.IntermixIntersectingGeometryOff()
        if threads:
            m.SetNumberOfThreads(int(threads))
        self.mapper = m

        vol = v["vtkVolume"]()
        vol.SetMapper(m)
        vol.SetProperty(prop)
        ren = v["vtkRenderer"]()
        ren.SetBackground(0.0, 0.0, 0.0)
        ren.AddVolume(vol)
        win = v["vtkRenderWindow"]()
        win.SetOffScreenRendering(1)
        win.SetMultiSamples(0)
        win.AddRenderer(ren)
        win.SetSize(int(width), int(height))
        self.renderer, self.window, self.vtk_volume = ren, win, vol
        grab = v["vtkWindowToImageFilter"]()
        grab.SetInput(win)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()
        grab.ShouldRerenderOff()
        self._grab = grab

    @property
    def threads(self):
        return self.mapper.GetNumberOfThreads()

    def window_class(self):
        return type(self.window).__name__

    def gl_renderer(self):
        """'OpenGL renderer string' of the window (e.g. llvmpipe), after a first render."""
        for line in self.window.ReportCapabilities().splitlines():
            if "renderer string" in line:
                return line.split(":", 1)[1].strip()
        return None

    def set_camera(self, camera):
        w, h = camera.width, camera.height
        if tuple(self.window.GetSize()) != (w, h):
            self.window.SetSize(w, h)
        cam = self.renderer.GetActiveCamera()
        cam.SetPosition(*map(float, camera.eye))
        cam.SetFocalPoint(*map(float, camera.target))
        cam.SetViewUp(*map(float, camera.true_up))
        cam.UseHorizontalViewAngleOff()
        cam.SetViewAngle(float(camera.fov))
        cam.ParallelProjectionOff()
        # Clipping planes around the box (depths of its corners along the view axis), never cutting it.
        ext = self.volume.extent_xyz
        corners = np.array([[x, y, z] for x in (0, ext[0]) for y in (0, ext[1]) for z in (0, ext[2])])
        depth = (corners - camera.eye) @ camera.forward
        far = float(depth.max()) * 1.01 + 1e-6
        near = max(float(depth.min()) * 0.99, far * 1e-3)
        cam.SetClippingRange(near, far)

    def frame(self):
        """Render one frame from the current camera: (wall seconds, process CPU seconds, VTK's TimeToDraw)."""
        c0, t0 = os.times(), time.perf_counter()
        self.window.Render()
        self.window.WaitForCompletion()
        t1, c1 = time.perf_counter(), os.times()
        return t1 - t0, (c1.user - c0.user) + (c1.system - c0.system), self.mapper.GetTimeToDraw()

    def image(self):
        """The last frame as rgb float (H, W, 3) in [0, 1], top row first."""
        self._grab.Modified()
        self._grab.Update()
        out = self._grab.GetOutput()
        w, h = out.GetDimensions()[:2]
        rgb = self._v["vtk_to_numpy"](out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1, :, :3]
        return rgb.astype(np.float32) / 255.0

    def render(self, camera, repeats=1, warmup=1):
        """(rgb float (H, W, 3) in [0, 1], top row first; wall seconds per timed frame; CPU seconds
        per timed frame; VTK's own TimeToDraw per timed frame), warm-up frames excluded."""
        self.set_camera(camera)
        for _ in range(warmup):
            self.frame()
        wall, cpu, draw = zip(*[self.frame() for _ in range(max(1, repeats))])
        return self.image(), list(wall), list(cpu), list(draw)

    def close(self):
        self.window.Finalize()


def render_vtk(volume, camera, scalar_points, gradient_points, color_points, threads=None, repeats=1, warmup=1):
    """Render `volume` from `camera` with vtkFixedPointVolumeRayCastMapper off-screen.
    Returns (rgb float image (H, W, 3), list of wall seconds per timed frame, warm-up excluded)."""
    peer = VtkPeer(volume, scalar_points, gradient_points, color_points, threads, camera.width, camera.height)
    try:
        rgb, wall, _, _ = peer.render(camera, repeats=repeats, warmup=warmup)
    finally:
        peer.close()
    return rgb, wall


# --------------------------------------------------------------------------- comparison

def image_difference(img_a, img_b):
    """Stats of |a - b| on [0, 1] RGB images (tilecast quantized to 8 bits like VTK's framebuffer):
    mean over all pixels and channels, 99th percentile and max of the per-pixel max over channels,
    and the mean over pixels that either image covers (non-black)."""
    a = np.round(np.clip(np.asarray(img_a, np.float64)[..., :3], 0, 1) * 255) / 255
    b = np.clip(np.asarray(img_b, np.float64)[..., :3], 0, 1)
    d = np.abs(a - b)
    dpix = d.max(axis=-1)
    covered = (a.max(-1) > 1 / 255) | (b.max(-1) > 1 / 255)
    return {"mean_abs": float(d.mean()), "p99_abs": float(np.percentile(dpix, 99)), "max_abs": float(dpix.max()),
            "mean_abs_covered": float(d[covered].mean()) if covered.any() else 0.0,
            "covered_share": float(covered.mean()),
            "mean_tilecast": float(a.mean()), "mean_vtk": float(b.mean())}


def side_by_side(img_tilecast, img_vtk, gain=DIFF_GAIN, labels=True):
    """uint8 (H + header, 3W, 3): tilecast | VTK | |difference| x gain."""
    a = np.clip(np.asarray(img_tilecast, np.float64)[..., :3], 0, 1)
    b = np.clip(np.asarray(img_vtk, np.float64)[..., :3], 0, 1)
    d = np.clip(np.abs(a - b) * gain, 0, 1)
    row = np.concatenate([a, b, d], axis=1)
    out = (row * 255 + 0.5).astype(np.uint8)
    if not labels:
        return out
    from PIL import Image, ImageDraw
    h, w = a.shape[:2]
    head = max(14, h // 32)
    canvas = Image.new("RGB", (3 * w, h + head), (40, 40, 40))
    canvas.paste(Image.fromarray(out, "RGB"), (0, head))
    draw = ImageDraw.Draw(canvas)
    for i, text in enumerate(("tilecast", "VTK", f"|difference| x{gain:g}")):
        draw.text((i * w + 4, 1), text, fill=(230, 230, 230))
    return np.asarray(canvas)


def save_side_by_side(path, img_tilecast, img_vtk, gain=DIFF_GAIN):
    """PNG of tilecast | VTK | |difference| x gain (written to a temporary name, then renamed)."""
    from PIL import Image
    pic = Image.fromarray(side_by_side(img_tilecast, img_vtk, gain), "RGB")
    atomic_write(path, lambda f: pic.save(f, format="PNG"))
    return Path(path)


def _median(xs):
    return float(statistics.median(xs))


def compare(volume, views, size, repeats=3, threads=None, distance="far", gradient="ramp", renderer=None,
            stf=None, k=70, image_dir=None, warmup=1, log=None):
    """Render each (zenith, azimuth) view at size x size with tilecast (tc.Renderer(volume, k=70)) and
    VTK, same TF (separable_tf), frames alternating between the two; warm-up frames (one of each per
    view) excluded, medians over repeats.

    Returns a JSON-ready dict: per view the median wall and CPU seconds of both, VTK's own TimeToDraw,
    the fps ratio tilecast/VTK (= VTK seconds / tilecast seconds), image difference stats, and the
    side-by-side PNG when image_dir is given; plus summaries over the views."""
    import tilecast as tc
    if renderer is None:
        renderer = tc.Renderer(volume, k=k)
    else:
        renderer.k = k
    for attr, want in (("blend", "composite"), ("shading", None), ("jitter", None)):
        if getattr(renderer, attr, want) != want:
            raise ValueError(f"the VTK comparison needs renderer.{attr} = {want!r}, got {getattr(renderer, attr)!r}")
    if stf is None:
        stf = separable_tf(volume, gradient=gradient, index=renderer.index, step=renderer.step)
    if abs(stf.step - renderer.step) > 1e-12:
        raise ValueError(f"TF built for step {stf.step} but the renderer samples at step {renderer.step}")
    peer = VtkPeer(volume, stf.scalar_points, stf.gradient_points, stf.color_points, threads, size, size)
    records = []
    try:
        for view in views:
            cam = tc.Camera.paper_view(volume, zenith=view[0], azimuth=view[1], distance=distance, width=size, height=size)
            peer.set_camera(cam)
            for _ in range(warmup):
                renderer.render(stf.tilecast, cam)
                peer.frame()
            # Frames alternate between the two renderers so that both see the same background load.
            tc_wall, tc_cpu, v_wall, v_cpu, v_draw = [], [], [], [], []
            for _ in range(max(1, repeats)):
                c0, t0 = os.times(), time.perf_counter()
                frame = renderer.render(stf.tilecast, cam)
                t1, c1 = time.perf_counter(), os.times()
                tc_wall.append(t1 - t0)
                tc_cpu.append((c1.user - c0.user) + (c1.system - c0.system))
                w, c, d = peer.frame()
                v_wall.append(w)
                v_cpu.append(c)
                v_draw.append(d)
            img_tc = frame.rgba[..., :3]
            img_vtk = peer.image()
            rec = {"view": list(view), "distance": distance, "size": size,
                   "tilecast_seconds": _median(tc_wall), "tilecast_cpu_seconds": _median(tc_cpu),
                   "tilecast_phase2_seconds": frame.stats["phase2_seconds"],
                   "vtk_seconds": _median(v_wall), "vtk_cpu_seconds": _median(v_cpu),
                   "vtk_time_to_draw": _median(v_draw),
                   "tilecast_all": tc_wall, "vtk_all": v_wall}
            rec["fps_ratio"] = rec["vtk_seconds"] / rec["tilecast_seconds"]
            rec["cpu_ratio"] = rec["vtk_cpu_seconds"] / max(rec["tilecast_cpu_seconds"], 1e-9)
            rec["diff"] = image_difference(img_tc, img_vtk)
            if image_dir is not None:
                g = stf.notes.get("gradient", "tf")
                p = Path(image_dir) / f"vtk_peer-{volume.name}-{size}-{distance}-{g}-z{view[0]:g}a{view[1]:g}.png"
                rec["png"] = str(save_side_by_side(p, img_tc, img_vtk))
            records.append(rec)
            if log:
                log(f"{volume.name} {size}² view {view[0]:g},{view[1]:g}: tilecast {rec['tilecast_seconds']:.3f} s, "
                    f"VTK {rec['vtk_seconds']:.3f} s, ratio {rec['fps_ratio']:.2f}, mean|Δ| {rec['diff']['mean_abs']:.4f}")
        gl = peer.gl_renderer()
        window = peer.window_class()
        vthreads = peer.threads
    finally:
        peer.close()
    tc_mean = float(np.mean([r["tilecast_seconds"] for r in records]))
    vtk_mean = float(np.mean([r["vtk_seconds"] for r in records]))
    return {
        "dataset": volume.name, "shape_zyx": list(volume.shape), "spacing_zyx": list(volume.spacing),
        "size": size, "distance": distance, "repeats": repeats, "warmup": warmup, "k": renderer.k,
        "step": renderer.step, "ert": renderer.ert,
        "tilecast_compute_units": renderer.work_groups, "vtk_threads": vthreads,
        "vtk": {"version": vtk_version(), "window": window, "gl_renderer": gl,
                "sample_distance": 0.5 * min(volume.spacing), "scalar_opacity_unit_distance": min(volume.spacing),
                "image_sample_distance": 1.0, "auto_adjust": False, "interpolation": "linear", "shade": False},
        "tf": dict(stf.notes),
        "views": records,
        "summary": {"tilecast_mean_seconds": tc_mean, "vtk_mean_seconds": vtk_mean,
                    "tilecast_fps": 1.0 / tc_mean, "vtk_fps": 1.0 / vtk_mean,
                    "fps_ratio_of_means": vtk_mean / tc_mean,
                    "fps_ratio_geomean": float(np.exp(np.mean([np.log(r["fps_ratio"]) for r in records]))),
                    "tilecast_mean_cpu_seconds": float(np.mean([r["tilecast_cpu_seconds"] for r in records])),
                    "vtk_mean_cpu_seconds": float(np.mean([r["vtk_cpu_seconds"] for r in records])),
                    "mean_abs_diff": float(np.mean([r["diff"]["mean_abs"] for r in records])),
                    "p99_abs_diff_max": float(max(r["diff"]["p99_abs"] for r in records))},
    }


def markdown_table(results):
    """One row per (size, view) and a mean row per size, from a list of compare() dicts."""
    head = ["dataset", "size", "view (zenith, azimuth)", "TF gradient", "tilecast s", "VTK s", "fps ratio tilecast/VTK",
            "tilecast CPU s", "VTK CPU s", "mean abs diff", "p99 abs diff"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for res in results:
        g = res["tf"].get("gradient", "?")
        for r in res["views"]:
            lines.append(f"| {res['dataset']} | {res['size']}² | {r['view'][0]:g}, {r['view'][1]:g} | {g} | "
                         f"{r['tilecast_seconds']:.3f} | {r['vtk_seconds']:.3f} | {r['fps_ratio']:.2f} | "
                         f"{r['tilecast_cpu_seconds']:.2f} | {r['vtk_cpu_seconds']:.2f} | "
                         f"{r['diff']['mean_abs']:.4f} | {r['diff']['p99_abs']:.3f} |")
        s = res["summary"]
        lines.append(f"| **{res['dataset']}** | **{res['size']}²** | **mean of {len(res['views'])}** | {g} | "
                     f"**{s['tilecast_mean_seconds']:.3f}** | **{s['vtk_mean_seconds']:.3f}** | "
                     f"**{s['fps_ratio_of_means']:.2f}** | {s['tilecast_mean_cpu_seconds']:.2f} | "
                     f"{s['vtk_mean_cpu_seconds']:.2f} | {s['mean_abs_diff']:.4f} | {s['p99_abs_diff_max']:.3f} (max) |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command line

def _parse_views(text):
    """An argparse type: 'paper' (or 'all'), or 'z,a;z,a;...' of bench.run.view_angles."""
    from .protocol import VIEWS
    if text in ("paper", "all"):
        return list(VIEWS)
    return [view_angles(part) for part in text.split(";")]


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.vtk_peer", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="bonsai", help="name in the data folder (NAME.json)")
    p.add_argument("--data", default=None, help="folder of NAME.json + NAME.raw.gz volumes")
    p.add_argument("--size", type=integers(1, MAX_SIZE), default=[512], help="comma list of square image sizes")
    p.add_argument("--views", type=_parse_views, default="paper", help="'paper' (the six views) or 'z,a;z,a;...'")
    p.add_argument("--distance", type=distance, default="far")
    p.add_argument("--repeats", type=integer(1), default=3)
    p.add_argument("--threads", type=integer(1, MAX_THREADS), default=None,
                   help="threads for both: VTK's mapper and PoCL (POCL_MAX_PTHREAD_COUNT, unless already set)")
    p.add_argument("--gradient", default="ramp", choices=("ramp", "none", "both"))
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--tile-size", type=int, choices=(2, 4, 8), default=2,
                   help="tilecast's list tile side in pixels (default 2, the paper's)")
    p.add_argument("--out", default="bench/results")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if not vtk_available():
        print("tilecast: error: vtk is not installed (pip install vtk)", file=sys.stderr)
        return 2
    if args.threads:
        os.environ.setdefault("POCL_MAX_PTHREAD_COUNT", str(args.threads))  # before the first OpenCL call
    import tilecast as tc
    from .datasets import data_dir, load_dataset
    folder = data_dir(args.data)
    if folder is None:
        print("tilecast: error: no data folder (give --data or set TILECAST_DATA)", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load_start, started = list(os.getloadavg()), time.strftime("%Y-%m-%d %H:%M:%S")
    vol = load_dataset(args.dataset, folder)
    rt = tc.clrt.default_runtime(None)
    renderer = tc.Renderer(vol, k=args.k, device=rt, tile_size=args.tile_size)
    views = args.views
    results = []
    grads = ["ramp", "none"] if args.gradient == "both" else [args.gradient]
    for size in args.size:
        for g in grads:
            stf = separable_tf(vol, gradient=g, index=renderer.index, step=renderer.step)
            res = compare(vol, views, size, repeats=args.repeats, threads=args.threads, distance=args.distance,
                          renderer=renderer, stf=stf, k=args.k, image_dir=out, log=print)
            results.append(res)
    env = {"device": rt.describe(), "python": sys.version.split()[0], "cpus": os.cpu_count(),
           "load_average_start": load_start, "load_average_end": list(os.getloadavg()), "started": started,
           "argv": list(sys.argv[1:] if argv is None else argv)}
    stem = f"vtk_peer-{vol.name}"
    doc = {"env": env, "results": results}
    atomic_write(out / f"{stem}.json", lambda f: f.write(json.dumps(doc, indent=1).encode()))
    table = markdown_table(results)
    md = (f"# tilecast vs VTK vtkFixedPointVolumeRayCastMapper\n\n{env['device']['device']}, "
          f"tilecast {results[0]['tilecast_compute_units']} compute units, VTK {results[0]['vtk_threads']} threads "
          f"(VTK {results[0]['vtk']['version']}, {results[0]['vtk']['window']}, {results[0]['vtk']['gl_renderer']}). "
          f"Wall seconds per frame, medians of {args.repeats} after a warm-up frame (CPU: process user+system "
          f"seconds per frame, both threads); load average {load_start[0]:.2f} at the start, {env['load_average_end'][0]:.2f} "
          "at the end. fps ratio = VTK seconds / tilecast seconds (above 1: tilecast faster). Image differences "
          "on [0, 1] RGB, tilecast rounded to 8 bits.\n\n" + table + "\n")
    atomic_write(out / f"{stem}.md", lambda f: f.write(md.encode()))
    print(table)
    print(f"wrote {out / (stem + '.json')}, {out / (stem + '.md')} and the side-by-side PNGs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
