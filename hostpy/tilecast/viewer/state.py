"""What a client may ask the viewer for, checked field by field: the orbit camera, the renderer
options and the transfer function specification. Every check raises a tilecast.errors class naming
the field and value; the ranges are those of Camera, Renderer and tfspec (which check again), plus
the viewer's own cap on the image side. Also the `tilecast render` command line of a view."""
from __future__ import annotations

import math
import shlex

import numpy as np

from ..camera import Camera
from ..errors import CameraError, RenderOptionError, TransferFunctionError
from ..options import BLEND_NAMES

MAX_SIDE = 4096                    # image side the viewer renders at most (a frame is sent whole)
MIN_SIDE = 8
OPTION_DEFAULTS = {"k": 70, "step": 0.5, "ert": 0.99, "blend": "composite", "shading": False,
                   "jitter": None, "preintegrated": False}
CAMERA_FIELDS = ("zenith", "azimuth", "distance", "target", "fov", "width", "height")


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(where, v, error):
    if not _is_number(v) or not math.isfinite(v):
        raise error(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _side(where, v):
    if isinstance(v, bool) or not isinstance(v, int) or not MIN_SIDE <= v <= MAX_SIDE:
        raise CameraError(f"{where} must be an integer in [{MIN_SIDE}, {MAX_SIDE}], got {v!r}")
    return v


def _fields(where, obj, allowed, error):
    if not isinstance(obj, dict):
        raise error(f"{where} must be an object, got {type(obj).__name__}")
    extra = sorted(set(obj) - set(allowed))
    if extra:
        raise error(f"{where}: unknown field {extra[0]!r} (fields: {', '.join(allowed)})")
    return obj


def parse_camera(obj, volume):
    """{zenith, azimuth, distance, target, fov, width, height} -> (Camera, the checked fields)."""
    obj = _fields("camera", obj, CAMERA_FIELDS, CameraError)
    c = {"zenith": 45.0, "azimuth": 102.0, "distance": "far", "target": None, "fov": 30.0,
         "width": 512, "height": 512}
    for key in ("zenith", "azimuth", "fov"):
        if key in obj:
            c[key] = _finite(f"camera.{key}", obj[key], CameraError)
    if "distance" in obj:
        d = obj["distance"]
        c["distance"] = d if d in ("far", "close") else _finite("camera.distance", d, CameraError)
    if obj.get("target") is not None:
        t = obj["target"]
        if not isinstance(t, list) or len(t) != 3:
            raise CameraError(f"camera.target must be three numbers [x, y, z], got {t!r}")
        c["target"] = [_finite(f"camera.target[{i}]", v, CameraError) for i, v in enumerate(t)]
        if np.array_equal(c["target"], np.asarray(volume.extent_xyz, np.float64) / 2):
            c["target"] = None              # the box centre: paper_view's own camera, no --target
    for key in ("width", "height"):
        if key in obj:
            c[key] = _side(f"camera.{key}", obj[key])
    cam = Camera.paper_view(volume, c["zenith"], c["azimuth"], c["distance"], c["width"], c["height"], c["fov"],
                            c["target"])
    return cam, c


def parse_options(obj):
    """{k, step, ert, blend, shading, jitter, preintegrated} -> the Renderer keyword arguments; the
    ranges and the combinations are the Renderer's to check (it raises RenderOptionError)."""
    obj = _fields("options", obj, tuple(OPTION_DEFAULTS), RenderOptionError)
    o = dict(OPTION_DEFAULTS)
    if "k" in obj:
        if isinstance(obj["k"], bool) or not isinstance(obj["k"], int):
            raise RenderOptionError(f"options.k must be an integer, got {obj['k']!r}")
        o["k"] = obj["k"]
    for key in ("step", "ert"):
        if key in obj:
            o[key] = _finite(f"options.{key}", obj[key], RenderOptionError)
    if "blend" in obj:
        if obj["blend"] not in BLEND_NAMES:
            raise RenderOptionError(f"options.blend must be one of {', '.join(BLEND_NAMES)}, got {obj['blend']!r}")
        o["blend"] = obj["blend"]
    for key in ("shading", "preintegrated"):
        if key in obj:
            if not isinstance(obj[key], bool):
                raise RenderOptionError(f"options.{key} must be true or false, got {obj[key]!r}")
            o[key] = obj[key]
    if obj.get("jitter") is not None:
        j = obj["jitter"]
        if isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < 2 ** 31:
            raise RenderOptionError(f"options.jitter must be null or an integer seed in [0, 2^31), got {j!r}")
        o["jitter"] = j
    return o


def parse_region(obj):
    """{crop: [x0, x1, y0, y1, z0, z1] or null, clip: [[px, py, pz, nx, ny, nz], ...]} -> (clip.Region,
    the checked fields); the box and plane rules are the Region's (it raises RenderOptionError)."""
    from ..clip import Region
    obj = _fields("region", {} if obj is None else obj, ("crop", "clip"), RenderOptionError)

    def numbers(where, v, n):
        if not isinstance(v, list) or len(v) != n:
            raise RenderOptionError(f"{where} must be {n} numbers, got {str(v)[:80]}")
        return [_finite(f"{where}[{i}]", x, RenderOptionError) for i, x in enumerate(v)]

    crop = None if obj.get("crop") is None else numbers("region.crop", obj["crop"], 6)
    planes = obj.get("clip") or []
    if not isinstance(planes, list):
        raise RenderOptionError(f"region.clip must be a list of planes [px, py, pz, nx, ny, nz], got {str(planes)[:80]}")
    clip = [numbers(f"region.clip[{j}]", p, 6) for j, p in enumerate(planes[:7])]
    return Region(crop, [(c[:3], c[3:]) for c in clip]), {"crop": crop, "clip": clip}


def renderer_kwargs(options):
    """Renderer keyword arguments of checked options (shading on means the default parameters)."""
    o = dict(options)
    o["shading"] = True if o["shading"] else None
    return o


def check_spec(spec):
    """A TF specification a client sent: a JSON object that names no file (`table_file` would let the
    page read files beside the server; the viewer reads no file but the volume)."""
    if not isinstance(spec, dict):
        raise TransferFunctionError(f"tf must be a JSON object (the format of tilecast render --tf), "
                                    f"got {type(spec).__name__}")
    if "table_file" in spec:
        raise TransferFunctionError("tf: 'table_file' names a file, which the viewer does not read; "
                                    "load the table into a 'table' field instead")
    return spec


def _num(v):
    """A number as the shortest text that reads back as the same float (an integer without '.0')."""
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def command_line(volume_arg, camera, options, region=None, tf_file="tilecast-tf.json", output="view.png", extra=()):
    """The `tilecast render` command that renders this view (camera fields as parse_camera returns
    them, options as parse_options, region as parse_region): the same Camera, Renderer options,
    region and image, pixel for pixel, once the TF is saved as `tf_file`."""
    c, o = camera, options
    args = ["tilecast", "render", str(volume_arg), *extra, "--tf", tf_file,
            "--view", f"{_num(c['zenith'])},{_num(c['azimuth'])}",
            "--distance", c["distance"] if isinstance(c["distance"], str) else _num(c["distance"]),
            "--size", f"{c['width']}x{c['height']}"]
    if c["fov"] != 30.0:
        args += ["--fov", _num(c["fov"])]
    if c["target"] is not None:
        args += ["--target", ",".join(_num(v) for v in c["target"])]
    for key, flag in (("k", "--k"), ("step", "--step"), ("ert", "--ert")):
        if o[key] != OPTION_DEFAULTS[key]:
            args += [flag, _num(o[key])]
    if o["blend"] != "composite":
        args += ["--blend", o["blend"]]
    if o["shading"]:
        args.append("--shading")
    if o["jitter"] is not None:
        args += ["--jitter", str(o["jitter"])]
    if o["preintegrated"]:
        args.append("--preintegrated")
    region = region or {}
    if region.get("crop") is not None:
        args += ["--crop", ",".join(map(_num, region["crop"]))]
    for plane in region.get("clip") or ():
        args += ["--clip", ",".join(map(_num, plane))]
    return shlex.join([*args, "-o", output])
