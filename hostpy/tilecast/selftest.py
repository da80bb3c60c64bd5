"""`tilecast selftest`: qualify an OpenCL device with tilecast's own kernel, without the repository.

Small procedural scenes (every voxel type, anisotropic spacing, views from outside and inside) are
rendered on the device in every kernel variant (each LANES value) and rendering mode (compositing,
shading, jittered starts, MIP, MinIP, pre-integration) and compared with tilecast.reference, the
float64 numpy ray caster that imports nothing of the renderer, within the tolerances of the tests
(docs/testing.md). Beside the images it checks what a driver can get wrong that images might hide:

* layout: the host/device struct layouts (kernels/layout_probe.cl's sizeof and field offsets
  against the numpy dtypes of tilecast.layouts);
* tasks: every task of every frame taken exactly once through the atomic counter (each task has an
  owning work-group, and the work-groups' task counts add up to the number of tasks);
* compute units: images bit-identical with 1 and with all compute units (a subprocess with
  POCL_MAX_PTHREAD_COUNT=1; PoCL only, skipped elsewhere);
* k-invariance: k = 0 (image order) and k = 70 (Phase I lists) give bit-identical images.

run() returns the report (a JSON-able dict); main() is the command line. Each result row has
check, variant, worst (error), tolerance and status ('pass', 'FAIL' or 'skip').
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import reference

SEED = 20240611
SIZE = 32                        # pixels per image side
STEP = 0.5
TOL = {1.0: 1e-3, 0.99: 0.011}   # kernel vs reference, max abs error per channel (docs/testing.md)
SHADED_MAX = 0.02                # shading: the few pixels whose sample met a cell face (normal jumps)
PREINT_MAX = 0.01                # pre-integration at ert 1, likewise
FACE_TOL = 1e-5                  # a sample this close to a box face (relative) may be taken or not
ALTERNATIVE_SHARE, ALTERNATIVE_MIN_PIXELS = 0.01, 2
SHADING = {"ambient": 0.25, "diffuse": 0.6, "specular": 0.3, "shininess": 12.0}
CHILD_ENV = "POCL_MAX_PTHREAD_COUNT"
CHECKS = ("layout", "image", "k", "cu")     # image also gives the tasks row (from the same frames)


# --------------------------------------------------------------------------- scenes

def _smooth(rng, shape, sigma):
    from .procedural import smooth_noise
    return smooth_noise(rng, shape, sigma)


def _shell():
    from .procedural import spherical_shell
    return spherical_shell(24, radius=7.0, width=2.0, noise=3.0, seed=SEED, name="shell-uint8")


def _ml():
    from .procedural import marschner_lobb
    return marschner_lobb(21, name="ml-float32")


def _noise16():
    from .volume import Volume
    field = _smooth(np.random.default_rng(SEED + 1), (14, 16, 18), 2.0)
    return Volume(np.rint(1000 + 60000 * field).astype(np.uint16), name="noise-uint16")


def _aniso():
    from .volume import Volume
    shape, spacing = (10, 16, 20), (2.5, 1.0, 0.75)
    z, y, x = np.meshgrid(*[np.arange(n) * s for n, s in zip(shape, spacing)], indexing="ij")
    ext = [(n - 1) * s for n, s in zip(shape, spacing)]

    def blob(cz, cy, cx, r):
        return np.exp(-((z - cz * ext[0]) ** 2 + (y - cy * ext[1]) ** 2 + (x - cx * ext[2]) ** 2) / (r * r))

    field = 3000.0 * blob(0.5, 0.4, 0.35, 5.0) - 1000.0 * blob(0.45, 0.6, 0.7, 4.0)
    field += 40.0 * _smooth(np.random.default_rng(SEED + 2), shape, 1.5)
    return Volume(np.rint(field).astype(np.int16), spacing=spacing, name="aniso-int16")


VOLUMES = {"shell": _shell, "ml": _ml, "noise16": _noise16, "aniso": _aniso}


def _ranges(vol):
    g = reference.gradient_magnitude(vol.data, vol.spacing)
    lo, hi = vol.value_range
    return (lo, hi if hi > lo else lo + 1.0), (0.0, float(g.max()) if g.max() > 0 else 1.0)


def _colours(x):
    return np.stack([0.60 + 0.16 * x, 0.40 + 0.05 * np.sin(math.pi * x), 0.58 - 0.16 * x], axis=-1)


def transfer_function(vol, name):
    """Smooth tables (adjacent bins differ by < 1e-3, so float32 vs float64 binning stays within
    the tightest tolerance): '1d' an opacity ramp over density, 'band' a gradient-magnitude tent."""
    from .transfer import TransferFunction
    d_range, g_range = _ranges(vol)
    nd = 256
    x = (np.arange(nd) + 0.5) / nd
    if name == "1d":
        table = np.empty((nd, 1, 4))
        table[:, 0, :3] = _colours(x)
        table[:, 0, 3] = np.interp(x, [0.0, 0.1, 0.75, 1.0], [0.0, 0.0, 0.15, 0.2])
    else:
        ng = 64
        g = (np.arange(ng) + 0.5) / ng
        band = np.interp(g, [0.0, 0.02, 0.40, 0.78, 1.0], [0.0, 0.0, 1.0, 0.0, 0.0])
        table = np.empty((nd, ng, 4))
        table[..., :3] = _colours(x)[:, None, :]
        table[..., 1] += 0.15 * g[None, :]
        table[..., 3] = 0.022 * np.interp(x, [0.0, 1.0], [0.4, 1.0])[:, None] * band[None, :]
    return TransferFunction.from_table(np.clip(table, 0.0, 1.0), d_range, g_range, name=name)


def camera(vol, view, size=SIZE):
    from .camera import Camera
    if view == "inside":
        ext = vol.extent_xyz
        centre = ext / 2.0
        return Camera(centre + np.array([0.06, -0.04, 0.05]) * ext, centre + np.array([0.45, 0.30, -0.20]) * ext,
                      (0.0, 0.0, 1.0), 60.0, size, size)
    zen, azi, dist = {"far": (45, 102, "far"), "close": (15, 12, "close"), "low": (75, 12, "far")}[view]
    return Camera.paper_view(vol, zenith=zen, azimuth=azi, distance=dist, width=size, height=size)


# --------------------------------------------------------------------------- the cases

def image_cases(quick, lanes_choices):
    """(volume, view, tf, options) per image; options: ert, lanes, blend, shading, jitter, preint."""
    cases = []
    lanes = list(lanes_choices)

    def add(vol, view, tf="1d", **opt):
        cases.append((vol, view, tf, {"ert": 1.0, "lanes": None, **opt}))

    vols = list(VOLUMES)
    if quick:
        for i, v in enumerate(vols):                       # every voxel type, every LANES value
            add(v, "far", "1d" if i % 2 == 0 else "band", lanes=lanes[i % len(lanes)])
        add("aniso", "inside", "band")
        add("shell", "close", "1d", ert=0.99)
        add("ml", "far", blend="mip")
        add("noise16", "far", blend="minip")
        add("shell", "far", shading=True)
        add("aniso", "far", "band", jitter=7)
        add("shell", "far", preint=True)
        return cases
    for v in vols:
        for view in ("far", "close", "low", "inside"):
            for tf in ("1d", "band"):
                for ert in (1.0, 0.99):
                    add(v, view, tf, ert=ert)
        for ln in lanes:
            add(v, "far", "band", lanes=ln)
            add(v, "inside", "1d", lanes=ln)
        for blend in ("mip", "minip"):
            add(v, "far", blend=blend)
            add(v, "inside", blend=blend)
        for ert in (1.0, 0.99):
            add(v, "far", shading=True, ert=ert)
        add(v, "close", shading=True, lanes=lanes[0])
        add(v, "far", "band", jitter=7)
        add(v, "inside", "band", jitter=11, lanes=lanes[-1])
        add(v, "far", preint=True)
        add(v, "close", preint=True, ert=0.99)
    modes = [{"blend": "mip"}, {"blend": "minip"}, {"shading": True}, {"jitter": 5}, {"preint": True}]
    for li, ln in enumerate(lanes):                        # every mode with every LANES value
        for mi, mode in enumerate(modes):
            add(vols[(li + mi) % len(vols)], ("far", "inside")[(li + mi) % 2], lanes=ln, **mode)
    return cases


# Scenes for the compute-unit and k checks: (volume, view, tf, k)
CU_SCENES = [("shell", "close", "1d", 5), ("aniso", "inside", "band", 70)]
CU_SCENES_FULL = CU_SCENES + [("noise16", "far", "band", 0), ("ml", "low", "1d", 70)]
K_SCENES = [("shell", "close", "1d"), ("aniso", "inside", "band")]
K_SCENES_FULL = K_SCENES + [("noise16", "far", "band"), ("ml", "low", "1d")]


def _variant(vol, view, tf, opt, lanes):
    mode = (opt.get("blend") if opt.get("blend") in ("mip", "minip") else "shading" if opt.get("shading")
            else "jitter" if opt.get("jitter") is not None else "preint" if opt.get("preint") else "composite")
    return f"{mode} lanes={lanes} {vol}/{view}/{tf} ert={opt['ert']:g}"


# --------------------------------------------------------------------------- comparisons

def _reference(vol, tf, cam, opt, box_tol=None):
    saved = reference.BOX_TOL_REL
    try:
        if box_tol is not None:
            reference.BOX_TOL_REL = float(box_tol)
        preint = reference.preintegrated_table(tf.table, STEP) if opt.get("preint") else None
        return reference.reference_render(
            vol.data, vol.spacing, tf.table, tf.density_range, tf.gradient_range, cam.eye, cam.target, cam.up,
            cam.fov, cam.width, cam.height, step=STEP, ert=opt["ert"], jitter_seed=opt.get("jitter"),
            blend=opt.get("blend") or "composite", shading=SHADING if opt.get("shading") else None, preint=preint)
    finally:
        reference.BOX_TOL_REL = saved


def _pixel_error(img, ref):
    return np.abs(np.asarray(img, np.float64) - ref).max(axis=-1)


def compare_image(img, ref, tol, alternatives=None, cap=None):
    """(passed, worst, note): every pixel within tol of ref (or of an alternative face reading, for
    at most 1 % of the pixels, at least 2); cap given (shading, pre-integration): tol for 99.5 % of
    the pixels and cap for all. alternatives: a callable giving the face readings (only if needed)."""
    img = np.asarray(img, np.float64)
    if not np.isfinite(img).all():
        return False, math.inf, "non-finite pixels"
    err = _pixel_error(img, ref)
    strict_ok = (err.max() <= tol) if cap is None else (np.quantile(err, 0.995) <= tol and err.max() <= cap)
    if strict_ok:
        return True, float(err.max()), ""
    if alternatives is not None and cap is None:
        alts = alternatives()
        best = err
        for alt in alts:
            best = np.minimum(best, _pixel_error(img, alt))
        needed = int(((err > tol) & (best <= tol)).sum())
        bound = max(int(ALTERNATIVE_SHARE * err.size), ALTERNATIVE_MIN_PIXELS)
        if best.max() <= tol and needed <= bound:
            return True, float(best.max()), f"{needed} pixel(s) took a face reading"
        if best.max() <= tol:
            return False, float(best.max()), f"{needed} pixels match only a face reading (at most {bound} may)"
        err = best
    row, col = np.unravel_index(int(np.argmax(err)), err.shape)
    over = int((err > (tol if cap is None else cap)).sum())
    return False, float(err.max()), (f"worst at pixel (row {row}, col {col}); {over} of {err.size} pixels over "
                                     f"{tol if cap is None else cap:g}")


# --------------------------------------------------------------------------- device checks

def probe_plan(kernel_dir):
    """What layout_probe.cl writes, in order: ('sizeof', T) or ('offset', T, field)."""
    import re
    src = (Path(kernel_dir) / "layout_probe.cl").read_text()
    body = src[src.index("__kernel"):]
    return [("sizeof", m.group(1)) if m.group(1) else ("offset", m.group(2), m.group(3))
            for m in re.finditer(r"out\[i\+\+\]\s*=\s*(?:\(int\)sizeof\((\w+)\)|OFF\((\w+),\s*(\w+)\))", body)]


def run_layout_probe(rt):
    """(plan, values, overrun): what layout_probe.cl wrote on rt's device, item by item of
    probe_plan, and whether it wrote past the end of that plan."""
    from . import clrt
    plan = probe_plan(rt.kernel_dir)
    extra = 16
    out = np.full(len(plan) + extra, -7, np.int32)
    buf = clrt.cl.Buffer(rt.ctx, clrt.mf.READ_WRITE | clrt.mf.COPY_HOST_PTR, hostbuf=out)
    rt.kernel("layout_probe.cl", "layout_probe", {})(rt.queue, (1,), None, buf)
    rt.read(buf, out)
    rt.finish()
    return plan, out[:len(plan)], not (out[len(plan):] == -7).all()


def layout_rows(rt):
    """One row per struct: the probe's sizeof and offsets against the numpy dtype."""
    from .layouts import DTYPES
    plan, values, overrun = run_layout_probe(rt)
    rows = []
    for struct, dt in DTYPES.items():
        bad, seen = [], set()
        for item, v in zip(plan, values):
            if item[1] != struct:
                continue
            if item[0] == "sizeof":
                seen.add("sizeof")
                if v != dt.itemsize:
                    bad.append(f"sizeof {int(v)} != {dt.itemsize}")
            else:
                seen.add(item[2])
                want = dt.fields[item[2]][1] if item[2] in dt.fields else None
                if v != want:
                    bad.append(f"{item[2]} at {int(v)}, host {want}")
        missing = ({"sizeof"} | set(dt.names)) - seen
        if missing:
            bad.append(f"not probed: {', '.join(sorted(missing))}")
        if overrun:
            bad.append("the probe wrote more values than its source lists")
        rows.append(_row("layout", struct, len(bad), 0, not bad, "; ".join(bad[:4])))
    return rows


def task_problems(stats):
    """How many tasks of a frame were not taken exactly once (0 when all were)."""
    n = int(stats["tasks"])
    owner = np.asarray(stats["task_owner"][:n])
    groups = int(stats["work_groups"])
    untaken = int(((owner < 0) | (owner >= groups)).sum())
    taken = int(sum(stats["per_group"]["tasks"]))
    return untaken + abs(taken - n)


def _row(check, variant, worst, tolerance, passed, note="", status=None):
    if isinstance(worst, float) and not math.isfinite(worst):     # JSON has no inf / nan
        worst, passed, note = None, False, note or "non-finite pixels"
    return {"check": check, "variant": variant, "worst": worst, "tolerance": tolerance,
            "status": status or ("pass" if passed else "FAIL"), "note": note}


# --------------------------------------------------------------------------- running

class _Scenes:
    """Volumes, TFs and Renderers built once per run (one Renderer per volume and option set)."""

    def __init__(self, rt, default_lanes):
        self.rt, self.default_lanes = rt, default_lanes
        self.vols, self.tfs, self.renderers = {}, {}, {}

    def volume(self, name):
        if name not in self.vols:
            self.vols[name] = VOLUMES[name]()
        return self.vols[name]

    def tf(self, vol_name, name):
        key = (vol_name, name)
        if key not in self.tfs:
            self.tfs[key] = transfer_function(self.volume(vol_name), name)
        return self.tfs[key]

    def renderer(self, vol_name, k=70, ert=1.0, lanes=None, blend="composite", shading=False, jitter=None,
                 preint=False):
        from .render import Renderer
        lanes = lanes or self.default_lanes
        key = (vol_name, blend, bool(shading), jitter, bool(preint))
        if key not in self.renderers:
            self.renderers[key] = Renderer(self.volume(vol_name), k=k, ert=ert, step=STEP, cache=False,
                                           device=self.rt, blend=blend, shading=SHADING if shading else None,
                                           jitter=jitter, preintegrated=preint, lanes=lanes)
        r = self.renderers[key]
        r.k, r.ert, r.lanes = k, ert, lanes
        return r

    def render(self, vol_name, view, tf_name, k=70, **opt):
        r = self.renderer(vol_name, k=k, **opt)
        vol = self.volume(vol_name)
        return r.render(self.tf(vol_name, tf_name), camera(vol, view))


def render_cu_scenes(rt, default_lanes, scenes_list):
    """{scene id: rgba} and the work-group count, for the compute-unit comparison."""
    sc = _Scenes(rt, default_lanes)
    images, groups = {}, None
    for vol, view, tf, k in scenes_list:
        frame = sc.render(vol, view, tf, k=k, ert=0.99)
        images[f"{vol}-{view}-{tf}-k{k}"] = frame.rgba.copy()
        groups = frame.stats["work_groups"]
    return images, groups


def _child(out_dir, device, kernels, full):
    """The one-compute-unit side of the compute-unit check (run in a subprocess)."""
    from . import clrt
    from .variants import fixed_lanes
    rt = clrt.Runtime(device, kernels=kernels)
    images, groups = render_cu_scenes(rt, fixed_lanes(rt), CU_SCENES_FULL if full else CU_SCENES)
    out = Path(out_dir)
    np.savez(out / "images.npz", **images)
    (out / "info.json").write_text(json.dumps({"work_groups": groups, "device": rt.describe()}))
    return 0


def _cu_rows(rt, default_lanes, device, kernels, quick):
    scenes_list = CU_SCENES if quick else CU_SCENES_FULL
    if "Portable Computing Language" not in rt.device.platform.name:
        return [_row("compute units", "1 vs all", None, 0, True,
                     f"needs PoCL ({CHILD_ENV}); this device's platform is {rt.device.platform.name}",
                     status="skip")]
    mine, groups = render_cu_scenes(rt, default_lanes, scenes_list)
    with tempfile.TemporaryDirectory(prefix="tilecast-selftest-") as tmp:
        env = dict(os.environ, **{CHILD_ENV: "1"})
        cmd = [sys.executable, "-m", "tilecast.selftest", "--child", tmp]
        if device:
            cmd += ["--device", str(device)]
        if kernels:
            cmd += ["--kernels", str(kernels)]
        if not quick:
            cmd.append("--full")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        if proc.returncode != 0:
            return [_row("compute units", "1 vs all", None, 0, False,
                         f"the 1-compute-unit render failed (rc {proc.returncode}): {proc.stderr[-500:].strip()}")]
        info = json.loads((Path(tmp) / "info.json").read_text())
        with np.load(Path(tmp) / "images.npz") as z:
            theirs = {k: z[k] for k in z.files}
    rows = []
    if info["work_groups"] != 1:
        rows.append(_row("compute units", "1 vs all", None, 0, False,
                         f"{CHILD_ENV}=1 gave {info['work_groups']} work-groups: nothing compared"))
    for sid, img in mine.items():
        other = theirs.get(sid)
        same = other is not None and other.shape == img.shape and np.array_equal(other, img)
        worst = None if other is None or other.shape != img.shape else float(np.abs(other - img).max())
        rows.append(_row("compute units", f"1 vs {groups}: {sid}", worst, 0, same,
                         "" if same else "images not bit-identical"))
    return rows


def _error_note(e):
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"[:300]


def _image_row(sc, vol_name, view, tf_name, opt, lanes, variant):
    """Render one image case and compare it with the reference: (row, frame)."""
    vol = sc.volume(vol_name)
    tf = sc.tf(vol_name, tf_name)
    cam = camera(vol, view)
    frame = sc.render(vol_name, view, tf_name, ert=opt["ert"], lanes=lanes,
                      blend=opt.get("blend") or "composite", shading=bool(opt.get("shading")),
                      jitter=opt.get("jitter"), preint=bool(opt.get("preint")))
    ref = _reference(vol, tf, cam, opt)
    tol = TOL[opt["ert"]]
    cap = None
    if opt.get("shading"):
        cap = SHADED_MAX
    elif opt.get("preint"):
        cap = PREINT_MAX if opt["ert"] == 1.0 else 0.02
    passed, worst, note = compare_image(frame.rgba, ref, tol,
                                        lambda: [_reference(vol, tf, cam, opt, +FACE_TOL),
                                                 _reference(vol, tf, cam, opt, -FACE_TOL)], cap)
    if opt.get("shading") and passed:      # shading never changes opacity
        a_err = float(np.abs(frame.rgba[..., 3] - ref[..., 3]).max())
        passed, note = a_err <= tol, ("" if a_err <= tol else f"opacity off by {a_err:.3g}")
    tol_text = f"{tol:g}" if cap is None else f"{tol:g} (99.5%), {cap:g}"
    return _row("image", variant, worst, tol_text, passed, note), frame


def run(device=None, quick=False, kernels=None, on_start=None, on_row=None, checks=None):
    """Run every check on `device` (a name substring or 'P:D'; None: tilecast's default); returns the
    report dict. kernels: build from this kernels folder instead of the installed one (to show the
    checks catch a broken kernel). on_start(report) is called once the device is open, on_row(row)
    with each row as it completes. checks: a subset of CHECKS to run (default all)."""
    from . import clrt
    from .options import LANE_CHOICES
    from .variants import cpu_info, fixed_lanes

    t0 = time.perf_counter()
    rt = clrt.Runtime(device, kernels=kernels)
    lanes0 = fixed_lanes(rt)
    report = {"device": rt.describe(), "cpu": cpu_info(), "quick": bool(quick), "kernels": str(rt.kernel_dir),
              "rows": []}
    if on_start:
        on_start(report)

    def add(rows):
        for row in rows:
            report["rows"].append(row)
            if on_row:
                on_row(row)

    checks = CHECKS if checks is None else tuple(checks)
    unknown = set(checks) - set(CHECKS)
    if unknown:
        raise ValueError(f"unknown checks {sorted(unknown)}; known: {', '.join(CHECKS)}")
    if "layout" in checks:
        try:
            add(layout_rows(rt))
        except Exception as e:
            add([_row("layout", "layout_probe", None, 0, False, _error_note(e))])
    sc = _Scenes(rt, lanes0)
    task_frames, task_bad, first_bad = 0, 0, ""
    for vol_name, view, tf_name, opt in image_cases(quick, LANE_CHOICES) if "image" in checks else ():
        lanes = opt["lanes"] or lanes0
        variant = _variant(vol_name, view, tf_name, opt, lanes)
        try:
            row, frame = _image_row(sc, vol_name, view, tf_name, opt, lanes, variant)
        except Exception as e:          # a build or launch the device refused: that variant fails
            add([_row("image", variant, None, "-", False, _error_note(e))])
            continue
        add([row])
        bad = task_problems(frame.stats)
        task_frames += 1
        if bad and not task_bad:
            first_bad = f"first in {variant}"
        task_bad += bad
    if task_frames:
        add([_row("tasks", f"taken exactly once, {task_frames} frames", task_bad, 0, task_bad == 0, first_bad)])

    for vol_name, view, tf_name in (K_SCENES if quick else K_SCENES_FULL) if "k" in checks else ():
        try:
            imgs = {k: sc.render(vol_name, view, tf_name, k=k, ert=0.99).rgba.copy() for k in (0, 70)}
        except Exception as e:
            add([_row("k-invariance", f"k=0 vs 70: {vol_name}/{view}/{tf_name}", None, 0, False, _error_note(e))])
            continue
        worst = float(np.abs(imgs[0].astype(np.float64) - imgs[70]).max())
        same = np.array_equal(imgs[0], imgs[70])
        add([_row("k-invariance", f"k=0 vs 70: {vol_name}/{view}/{tf_name}", worst, 0, same,
                  "" if same else "images not bit-identical")])

    if "cu" in checks:
        try:
            add(_cu_rows(rt, lanes0, device, kernels, quick))
        except Exception as e:
            add([_row("compute units", "1 vs all", None, 0, False, _error_note(e))])
    report["seconds"] = round(time.perf_counter() - t0, 2)
    report["failed"] = [f"{r['check']}: {r['variant']}" for r in report["rows"] if r["status"] == "FAIL"]
    report["passed"] = not report["failed"]
    return report


# --------------------------------------------------------------------------- printing

def _fmt_worst(v):
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return "inf" if v == math.inf else f"{v:.3g}"


def header_lines(report):
    d, c = report["device"], report["cpu"]
    return [f"device  {d['device']} ({d['platform']}, {d['compute_units']} compute units)",
            f"driver  {d['driver']}; {d['platform_version']}",
            f"cpu     {c.get('model')} ({c.get('cpus')} CPUs, avx2 {c.get('avx2')}, avx512f {c.get('avx512f')})",
            "",
            f"{'check':<14} {'variant':<52} {'worst':>9} {'tolerance':>17}  pass"]


def row_line(row):
    line = (f"{row['check']:<14} {row['variant']:<52} {_fmt_worst(row['worst']):>9} "
            f"{str(row['tolerance']):>17}  {row['status']}")
    return line + (f"  ({row['note']})" if row["note"] and row["status"] != "pass" else "")


def summary_line(report):
    n = len(report["rows"])
    if report["passed"]:
        return f"selftest passed: {n} checks in {report['seconds']:.1f} s"
    return (f"selftest FAILED: {len(report['failed'])} of {n} checks ({', '.join(report['failed'][:5])}"
            f"{', ...' if len(report['failed']) > 5 else ''}) in {report['seconds']:.1f} s")


def cli(args):
    """`tilecast selftest` (cli.py's subcommand): returns the exit code, 0 if every check passed."""
    from .atomic import atomic_write, check_output_path
    if args.json:
        check_output_path(args.json)

    def start(report):
        print("tilecast selftest" + (" --quick" if args.quick else ""))
        print("\n".join(header_lines(report)), flush=True)

    report = run(args.device, quick=args.quick, kernels=getattr(args, "kernels", None), on_start=start,
                 on_row=lambda row: print(row_line(row), flush=True))
    print(summary_line(report))
    if args.json:
        atomic_write(args.json, lambda f: f.write(json.dumps(report, indent=1, allow_nan=False).encode()))
    return 0 if report["passed"] else 1


def add_arguments(p):
    """The options of `tilecast selftest` (and of python -m tilecast.selftest)."""
    import argparse
    p.add_argument("--device", default=None, help="OpenCL device: substring of its name or P:D (default: PoCL CPU)")
    p.add_argument("--quick", action="store_true", help="fewer scenes and variants (about a minute on 2 cores)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the results to this JSON file")
    p.add_argument("--kernels", default=None, help=argparse.SUPPRESS)     # a kernels folder to test instead


def main(argv=None):
    """python -m tilecast.selftest: the same as `tilecast selftest`, plus the hidden --child mode (the
    one-compute-unit side of the compute-unit check)."""
    import argparse
    from .errors import TilecastError
    p = argparse.ArgumentParser(prog="python -m tilecast.selftest", description=__doc__.split("\n")[0])
    add_arguments(p)
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--full", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    try:
        if args.child:
            return _child(args.child, args.device, args.kernels, args.full)
        return cli(args)
    except TilecastError as e:
        print(f"tilecast: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
