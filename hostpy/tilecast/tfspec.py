"""Transfer function specifications: the JSON format that `tilecast render --tf` reads (documented in
README.md, section "Transfer functions"; examples in examples/*.json), turned into the (Nd, Ng, 4)
RGBA table of a TransferFunction.

A specification is a JSON object with `density_range`, `gradient_range` and exactly one kind:

- `table`: nested (Nd, Ng, 4) (or (Nd, 4)) list;  `table_file`: a .npy of that shape;
- 1-D over density: `points` ([[d, r, g, b, a], ...]) or `opacity` ([[d, a], ...]) with `color`
  ([[d, r, g, b], ...]) or `colormap` (a matplotlib name), optionally times `gradient_ramp`;
- 2-D: `widgets`, a list of box / triangle / gaussian widgets in (density, gradient magnitude),
  blended by `blend` ("max", the default, or "sum", clamped at 1).

Every table bin takes the value of the specification at the bin's centre. Errors raise
TransferFunctionError naming the file and the field (`widgets[2].opacity`, `color[1][3]`) and value.
"""
from __future__ import annotations

import math
import reprlib
from pathlib import Path

import numpy as np

from .errors import TransferFunctionError
from .io import check_file, read_json

DEFAULT_BINS = (256, 64)           # (density, gradient) bins of a table built from points or widgets
MAX_BINS = 4096                    # per axis
MAX_CELLS = 1 << 22                # Nd * Ng
ANNOTATIONS = ("name", "description", "comment")
WIDGET_TYPES = ("box", "triangle", "gaussian")
BLENDS = ("max", "sum")

_COMMON = {"density_range", "gradient_range", *ANNOTATIONS}
_KIND_FIELDS = {
    "table": {"table"},
    "table_file": {"table_file"},
    "points": {"points", "gradient_ramp", "bins", "gradient_bins"},
    "opacity": {"opacity", "color", "colormap", "colormap_range", "gradient_ramp", "bins", "gradient_bins"},
    "widgets": {"widgets", "blend", "bins"},
}
_WIDGET_FIELDS = {
    "box": {"type", "density", "gradient", "opacity", "soft", "color", "colormap", "colormap_range", *ANNOTATIONS},
    "triangle": {"type", "density", "width", "gradient_max", "gradient_min", "opacity", "profile", "color",
                 "colormap", "colormap_range", *ANNOTATIONS},
    "gaussian": {"type", "center", "width", "cutoff", "opacity", "color", "colormap", "colormap_range",
                 *ANNOTATIONS},
}


class _Where:
    """The file (or name) a specification came from, for error messages."""

    def __init__(self, name):
        self.name = str(name)

    def error(self, field, msg):
        return TransferFunctionError(f"{self.name}: {field}: {msg}" if field else f"{self.name}: {msg}")


# ------------------------------------------------------------------------------------ field checks

def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _finite(v):
    """v as a finite float, or None: not a number, NaN or infinite, or an integer beyond float64 (JSON
    numbers have any number of digits)."""
    if not _is_number(v):
        return None
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _shown(v):
    """v for a message: a 400-digit integer shortened so the message stays one readable line."""
    if isinstance(v, (float, np.floating)):
        return f"{float(v):g}"
    return reprlib.repr(v) if isinstance(v, int) else repr(v)


def _number(w, field, v, lo=None, hi=None, lo_open=False):
    if (f := _finite(v)) is None:
        raise w.error(field, f"must be a finite number, got {_shown(v)}")
    v = f
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise w.error(field, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise w.error(field, f"must be <= {hi:g}, got {v:g}")
    return v


def _unit(w, field, v):
    if (f := _finite(v)) is None:
        raise w.error(field, f"must be a number in [0, 1], got {_shown(v)}")
    if not 0.0 <= f <= 1.0:
        raise w.error(field, f"value {f:g} outside [0, 1]")
    return f


def _list(w, field, v, n=None, min_len=None):
    if not isinstance(v, (list, tuple)):
        raise w.error(field, f"must be a list, got {type(v).__name__} {v!r}")
    if n is not None and len(v) != n:
        raise w.error(field, f"must have {n} entries, got {len(v)}")
    if min_len is not None and len(v) < min_len:
        raise w.error(field, f"needs at least {min_len} entries, got {len(v)}")
    return list(v)


def _interval(w, field, v):
    """[lo, hi] with finite lo < hi."""
    a, b = (_number(w, f"{field}[{i}]", x) for i, x in enumerate(_list(w, field, v, 2)))
    if not a < b:
        raise w.error(field, f"needs lo < hi, got [{a:g}, {b:g}]")
    if not np.isfinite(b - a):          # [-1e308, 1e308]: the ramp divided by inf, all transparent
        raise w.error(field, f"needs a span hi - lo that float64 holds, got [{a:g}, {b:g}]")
    return a, b


def _range(w, field, v):
    """density_range / gradient_range, with the message the CLI tests expect ("needs finite lo < hi")."""
    try:
        a, b = v
        if isinstance(v, str) or not (_is_number(a) and _is_number(b)):
            raise TypeError
    except (TypeError, ValueError):
        raise w.error(field, f"must be two numbers [lo, hi], got {v!r}") from None
    lo, hi = _finite(a), _finite(b)
    if lo is None or hi is None or lo >= hi:
        raise w.error(field, f"needs finite lo < hi, got ({_shown(a)}, {_shown(b)})")
    # The kernels take lo and bins / (hi - lo) in float32: both ends must be float32 numbers it tells
    # apart (1e308 overflowed, [0, 1e-300] had no span).
    with np.errstate(over="ignore", under="ignore"):
        lo32, hi32 = np.float32(lo), np.float32(hi)
    if not (np.isfinite(lo32) and np.isfinite(hi32) and lo32 < hi32 and np.isfinite(np.float32(1.0) / (hi32 - lo32))):
        raise w.error(field, f"needs finite lo < hi that float32 holds and tells apart (|value| below 3.4e38, "
                             f"a span above about 1e-38), got ({_shown(a)}, {_shown(b)})")
    return lo, hi


def _rgb(w, field, v):
    return tuple(_unit(w, f"{field}[{i}]", x) for i, x in enumerate(_list(w, field, v, 3)))


def _positive_int(w, field, v):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (
            isinstance(v, float) and v.is_integer()):
        raise w.error(field, f"must be a positive integer, got {v!r}")
    v = int(v)
    if not 1 <= v <= MAX_BINS:
        raise w.error(field, f"must lie in [1, {MAX_BINS}], got {v}")
    return v


def _bins(w, spec, nd_default, ng_default):
    nd, ng = nd_default, ng_default
    if "bins" in spec:
        b = spec["bins"]
        if isinstance(b, (list, tuple)):
            b = _list(w, "bins", b, 2)
            nd, ng = _positive_int(w, "bins[0]", b[0]), _positive_int(w, "bins[1]", b[1])
        else:                                   # a single number: density bins (the older form)
            nd = _positive_int(w, "bins", b)
    if "gradient_bins" in spec:
        ng = _positive_int(w, "gradient_bins", spec["gradient_bins"])
    if nd * ng > MAX_CELLS:
        raise w.error("bins", f"{nd} x {ng} bins exceed {MAX_CELLS} table cells")
    return nd, ng


def _control_points(w, field, v, width, unit_from=1):
    """[[d, v1, ...], ...] with `width` numbers per point, d finite and the rest in [0, 1]; sorted by d
    (stable, so equal densities make a step)."""
    pts = _list(w, field, v, min_len=1)
    out = np.empty((len(pts), width))
    for i, p in enumerate(pts):
        p = _list(w, f"{field}[{i}]", p, width)
        out[i, 0] = _number(w, f"{field}[{i}][0]", p[0])
        for j in range(unit_from, width):
            out[i, j] = _unit(w, f"{field}[{i}][{j}]", p[j])
    return out[np.argsort(out[:, 0], kind="stable")]


def bin_centres(rng, n):
    lo, hi = rng
    return lo + (np.arange(int(n)) + 0.5) * ((hi - lo) / int(n))


# ----------------------------------------------------------------------------------------- colour

def colormap_rgb(name, x, w=None, field="colormap"):
    """matplotlib colormap `name` at x in [0, 1] (clipped): (..., 3) float64 (matplotlib's own lookup)."""
    w = w or _Where("tf")
    if not isinstance(name, str):
        raise w.error(field, f"must be a colormap name (string), got {name!r}")
    import matplotlib
    try:
        cmap = matplotlib.colormaps[name]
    except KeyError:
        known = ", ".join(n for n in ("viridis", "magma", "inferno", "plasma", "cividis", "bone", "gray",
                                      "hot", "coolwarm", "turbo") if n in matplotlib.colormaps)
        raise w.error(field, f"unknown colormap {name!r} (matplotlib names, e.g. {known}; '_r' reverses)") from None
    return np.asarray(cmap(np.clip(np.asarray(x, np.float64), 0.0, 1.0)), np.float64)[..., :3]


def _colour(w, field, spec, d_centres, density_range):
    """Colour of a widget or 1-D spec over density: a constant 'color' [r, g, b] -> (3,), or a
    'colormap' over 'colormap_range' (default: the TF's density range) -> (Nd, 1, 3); white if neither."""
    if "color" in spec and "colormap" in spec:
        raise w.error(field, "give either 'color' or 'colormap', not both")
    if "colormap" in spec:
        name = f"{field}.colormap" if field else "colormap"
        rname = f"{field}.colormap_range" if field else "colormap_range"
        lo, hi = _interval(w, rname, spec["colormap_range"]) if "colormap_range" in spec else density_range
        return colormap_rgb(spec["colormap"], (d_centres - lo) / (hi - lo), w, name)[:, None, :]
    if "colormap_range" in spec:
        raise w.error(f"{field}.colormap_range" if field else "colormap_range", "needs a 'colormap'")
    if "color" in spec:
        return np.asarray(_rgb(w, f"{field}.color" if field else "color", spec["color"]))
    return np.ones(3)


# ---------------------------------------------------------------------------------------- widgets

def _soft(w, field, v):
    if isinstance(v, (list, tuple)):
        v = _list(w, field, v, 2)
        return _unit(w, f"{field}[0]", v[0]), _unit(w, f"{field}[1]", v[1])
    s = _unit(w, field, v)
    return s, s


def _edge_ramp(x, lo, hi, soft):
    """1 inside [lo, hi] at least soft * half-width from both ends, rising linearly from 0 at the ends;
    0 outside."""
    inside = (x >= lo) & (x <= hi)
    if soft <= 0:
        return inside.astype(np.float64)
    dist = np.minimum(x - lo, hi - x)
    return np.where(inside, np.clip(dist / (soft * 0.5 * (hi - lo)), 0.0, 1.0), 0.0)


def _box(w, f, spec, D, G):
    d0, d1 = _interval(w, f"{f}.density", _required(w, f, spec, "density"))
    sd, sg = _soft(w, f"{f}.soft", spec.get("soft", 0.0))
    a = _unit(w, f"{f}.opacity", _required(w, f, spec, "opacity"))
    rd = _edge_ramp(D, d0, d1, sd)
    if "gradient" in spec:
        g0, g1 = _interval(w, f"{f}.gradient", spec["gradient"])
        rg = _edge_ramp(G, g0, g1, sg)
    else:
        rg = np.ones_like(G)
    return a * rd * rg


def _triangle(w, f, spec, D, G, gradient_range):
    db = _number(w, f"{f}.density", _required(w, f, spec, "density"))
    width = _number(w, f"{f}.width", _required(w, f, spec, "width"), lo=0.0, lo_open=True)
    gmax = _number(w, f"{f}.gradient_max", spec.get("gradient_max", gradient_range[1]), lo=0.0, lo_open=True)
    gmin = _number(w, f"{f}.gradient_min", spec.get("gradient_min", 0.0), lo=0.0)
    if gmin >= gmax:
        raise w.error(f"{f}.gradient_min", f"must be below gradient_max {gmax:g}, got {gmin:g}")
    a = _unit(w, f"{f}.opacity", _required(w, f, spec, "opacity"))
    profile = spec.get("profile", "tent")
    if profile not in ("tent", "flat"):
        raise w.error(f"{f}.profile", f"must be 'tent' or 'flat', got {profile!r}")
    hw = 0.5 * width * np.clip(G, 0.0, None) / gmax            # half-width at gradient G, 0 at the apex
    off = np.abs(D - db)
    inside = (G >= gmin) & (G <= gmax) & (off < hw)
    value = a * (1.0 - off / np.where(hw > 0, hw, 1.0)) if profile == "tent" else np.full(np.broadcast(D, G).shape, a)
    return np.where(inside, value, 0.0)


def _gaussian(w, f, spec, D, G):
    c = _list(w, f"{f}.center", _required(w, f, spec, "center"), 2)
    dc, gc = _number(w, f"{f}.center[0]", c[0]), _number(w, f"{f}.center[1]", c[1])
    s = _list(w, f"{f}.width", _required(w, f, spec, "width"), 2)
    sd = _number(w, f"{f}.width[0]", s[0], lo=0.0, lo_open=True)
    sg = _number(w, f"{f}.width[1]", s[1], lo=0.0, lo_open=True)
    cutoff = _number(w, f"{f}.cutoff", spec.get("cutoff", 3.0), lo=0.0, lo_open=True)
    a = _unit(w, f"{f}.opacity", _required(w, f, spec, "opacity"))
    r2 = ((D - dc) / sd) ** 2 + ((G - gc) / sg) ** 2
    return np.where(r2 <= cutoff * cutoff, a * np.exp(-0.5 * r2), 0.0)


def _required(w, f, spec, key):
    if key not in spec:
        raise w.error(f, f"missing field '{key}'")
    return spec[key]


def widget_table(widgets, density_range, gradient_range, bins=DEFAULT_BINS, blend="max", name="tf"):
    """(Nd, Ng, 4) table of a list of widget dicts (the JSON 'widgets' entries) blended by `blend`."""
    w = name if isinstance(name, _Where) else _Where(name)
    widgets = _list(w, "widgets", widgets, min_len=1)
    if blend not in BLENDS:
        raise w.error("blend", f"must be one of {', '.join(map(repr, BLENDS))}, got {blend!r}")
    nd, ng = bins
    dcen, gcen = bin_centres(density_range, nd), bin_centres(gradient_range, ng)
    D, G = dcen[:, None], gcen[None, :]
    alpha_sum = np.zeros((nd, ng))
    alpha_max = np.zeros((nd, ng))
    colour_sum = np.zeros((nd, ng, 3))
    for i, spec in enumerate(widgets):
        f = f"widgets[{i}]"
        if not isinstance(spec, dict):
            raise w.error(f, f"must be an object with a 'type', got {spec!r}")
        kind = spec.get("type")
        if kind not in WIDGET_TYPES:
            raise w.error(f"{f}.type", f"unknown widget type {kind!r} (known: {', '.join(WIDGET_TYPES)})")
        extra = sorted(set(spec) - _WIDGET_FIELDS[kind])
        if extra:
            raise w.error(f, f"unknown field '{extra[0]}' for a {kind} widget "
                             f"(fields: {', '.join(sorted(_WIDGET_FIELDS[kind] - set(ANNOTATIONS)))})")
        if kind == "box":
            a = _box(w, f, spec, D, G)
        elif kind == "triangle":
            a = _triangle(w, f, spec, D, G, gradient_range)
        else:
            a = _gaussian(w, f, spec, D, G)
        a = np.broadcast_to(a, (nd, ng))
        rgb = _colour(w, f, spec, dcen, density_range)
        alpha_sum += a
        alpha_max = np.maximum(alpha_max, a)
        colour_sum += a[..., None] * rgb
    table = np.zeros((nd, ng, 4))
    seen = alpha_sum > 0
    table[seen, :3] = np.clip(colour_sum[seen] / alpha_sum[seen, None], 0.0, 1.0)
    table[..., 3] = alpha_max if blend == "max" else np.minimum(alpha_sum, 1.0)
    return table


# ------------------------------------------------------------------------------------------ 1-D

def one_d_table(spec, density_range, gradient_range, w):
    """Table of a 1-D specification ('points', or 'opacity' with 'color' / 'colormap'), optionally
    times 'gradient_ramp'; (Nd, 1, 4) unless gradient bins are asked for or a ramp needs them."""
    ramp = "gradient_ramp" in spec
    if "colormap_range" in spec and "colormap" not in spec:
        raise w.error("colormap_range", "needs a 'colormap'")
    nd, ng = _bins(w, spec, DEFAULT_BINS[0], DEFAULT_BINS[1] if ramp else 1)
    dcen = bin_centres(density_range, nd)
    if "points" in spec:
        pts = _control_points(w, "points", spec["points"], 5)
        rgba = np.stack([np.interp(dcen, pts[:, 0], pts[:, c]) for c in range(1, 5)], axis=-1)
    else:
        if "opacity" not in spec:
            raise w.error("", "a 1-D transfer function needs 'opacity' points [[density, a], ...]")
        if "color" in spec and "colormap" in spec:
            raise w.error("colormap", "give either 'color' points or a 'colormap', not both")
        op = _control_points(w, "opacity", spec["opacity"], 2)
        rgba = np.empty((nd, 4))
        rgba[:, 3] = np.interp(dcen, op[:, 0], op[:, 1])
        if "color" in spec:
            col = _control_points(w, "color", spec["color"], 4)
            for c in range(3):
                rgba[:, c] = np.interp(dcen, col[:, 0], col[:, c + 1])
        else:
            rgba[:, :3] = np.broadcast_to(_colour(w, "", spec, dcen, density_range), (nd, 1, 3))[:, 0]
    table = np.repeat(rgba[:, None, :], ng, axis=1)
    if ramp:
        g0, g1 = _interval(w, "gradient_ramp", spec["gradient_ramp"])
        gcen = bin_centres(gradient_range, ng)
        table[..., 3] *= np.clip((gcen - g0) / (g1 - g0), 0.0, 1.0)[None, :]
    return table


# ------------------------------------------------------------------------------------------- all

_IS_BOOL = np.frompyfunc(lambda v: isinstance(v, (bool, np.bool_)), 1, 1)


def _table_array(w, field, arr):
    if not isinstance(arr, np.ndarray):      # JSON: true/false would read as 1/0
        try:
            entries = np.asarray(arr, dtype=object)
        except ValueError:                   # ragged: the conversion below names it
            entries = np.zeros(0, object)
        booleans = _IS_BOOL(entries).astype(bool) if entries.size else np.zeros(0, bool)
        if booleans.any():
            bad = tuple(int(i) for i in np.argwhere(booleans)[0])
            raise w.error(field, f"table entries must be numbers; entry {bad} is {entries[bad]!r}")
    elif arr.dtype.kind == "b":
        raise w.error(field, "table must hold numbers, not booleans")
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise w.error(field, "must be a nested list of numbers of shape (Nd, Ng, 4) or (Nd, 4)") from None
    if a.ndim == 2 and a.shape[1] == 4:
        a = a[:, None, :]
    if a.ndim != 3 or a.shape[2] != 4 or a.shape[0] < 1 or a.shape[1] < 1:
        raise w.error(field, f"table must have shape (Nd, Ng, 4) (or (Nd, 4) for 1-D), got {a.shape}")
    if not np.isfinite(a).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise w.error(field, f"non-finite entry at {bad}")
    if a.min() < 0 or a.max() > 1:
        bad = tuple(int(i) for i in np.argwhere((a < 0) | (a > 1))[0])
        raise w.error(field, f"table values must lie in [0, 1]; entry {bad} is {a[bad]:g}")
    return a


def kind_of(spec, w):
    kinds = [k for k in ("table", "table_file", "points", "widgets") if k in spec]
    if any(k in spec for k in ("opacity", "color", "colormap")) and "widgets" not in spec:
        kinds.append("opacity")
    if not kinds:
        raise w.error("", "needs one of the fields 'table', 'table_file', 'points', 'opacity' (with 'color' "
                          "or 'colormap') or 'widgets'")
    if len(kinds) > 1:
        names = ["opacity/color/colormap" if k == "opacity" else k for k in kinds]
        raise w.error("", f"give only one kind of transfer function, found {' and '.join(map(repr, names))}")
    return kinds[0]


def build_table(spec, name="tf", base_dir="."):
    """(table, density_range, gradient_range) of a specification dict; `name` (the file) heads every
    error message, `base_dir` resolves 'table_file'."""
    w = _Where(name)
    if not isinstance(spec, dict):
        raise w.error("", "top level must be a JSON object")
    for field in ("density_range", "gradient_range"):
        if field not in spec:
            raise w.error("", f"missing field '{field}'")
    drange = _range(w, "density_range", spec["density_range"])
    grange = _range(w, "gradient_range", spec["gradient_range"])
    if grange[1] <= 0:          # every sample's magnitude would clamp into the last gradient bin
        raise w.error("gradient_range", f"gradient magnitudes are never negative: needs hi > 0, got "
                                        f"[{grange[0]:g}, {grange[1]:g}]")
    for field in ANNOTATIONS:
        if field in spec and not isinstance(spec[field], str):
            raise w.error(field, f"must be a string, got {spec[field]!r}")
    kind = kind_of(spec, w)
    extra = sorted(set(spec) - _COMMON - _KIND_FIELDS[kind])
    if extra:
        allowed = ", ".join(sorted(_KIND_FIELDS[kind]))
        raise w.error(extra[0], f"unknown field (or one that does not go with '{kind}'; this kind takes {allowed})")
    if kind == "table":
        table = _table_array(w, "table", spec["table"])
    elif kind == "table_file":
        tf_name = spec["table_file"]
        if not isinstance(tf_name, str):
            raise w.error("table_file", f"must be a path (string), got {tf_name!r}")
        tpath = Path(base_dir) / tf_name
        check_file(tpath, "table file", f"field 'table_file' in {w.name}", TransferFunctionError)
        try:  # mapped, so that a header claiming a huge shape costs nothing before the check below
            raw = np.load(tpath, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as e:
            raise w.error("table_file", f"cannot load {tpath}: {e}") from None
        if not isinstance(raw, np.ndarray) or raw.dtype.kind not in "fiub":
            raise w.error("table_file", f"{tpath} must hold a numeric array")
        if raw.size > 4 * MAX_CELLS:
            raise w.error("table_file", f"{tpath} holds {raw.size} entries, more than {MAX_CELLS} cells of RGBA")
        table = _table_array(w, f"table_file {tpath}", raw)
    elif kind == "widgets":
        table = widget_table(spec["widgets"], drange, grange, _bins(w, spec, *DEFAULT_BINS),
                             spec.get("blend", "max"), w)
    else:
        table = one_d_table(spec, drange, grange, w)
    return table, drange, grange


def read_spec(path):
    """The JSON object of a TF file, with TransferFunctionError for unreadable or invalid JSON."""
    return read_json(Path(path), "transfer function file", TransferFunctionError)
