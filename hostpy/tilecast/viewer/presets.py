"""Transfer function presets for the viewer, each a specification in the JSON format of
`tilecast render --tf` derived from the volume's index: the two automatic TFs as tables, and
editable widget and point sets placed from the 2-D histogram."""
from __future__ import annotations

import numpy as np

from ..transfer import auto_transfer_function

NAMES = ("boundary", "ramp", "triangles", "gaussians", "grey ramp")


def table_spec(tf, name):
    """A 'table' specification holding tf.table exactly: each float32 written as the shortest
    decimal that reads back as it (so the JSON is compact and from_spec rebuilds the same table)."""
    table = tf.table.astype(str).astype(np.float64)
    return {"name": name, "density_range": list(tf.density_range), "gradient_range": list(tf.gradient_range),
            "table": table.tolist()}


def _ranges(index):
    (d0, d1), (g0, g1) = index.hist_density_range, index.hist_gradient_range
    return [float(d0), float(d1)], [float(g0), float(max(g1, g0 + 1e-6))]


def _round(v, digits=4):
    return float(np.round(float(v), digits))


def _peaks(profile, count, floor):
    """Indices of up to `count` local maxima of a 1-D profile above `floor`, highest first, at least
    a sixteenth of the profile apart (one boundary's two flanks are one peak)."""
    p = np.asarray(profile, np.float64)
    left = np.concatenate([[-np.inf], p[:-1]])
    right = np.concatenate([p[1:], [-np.inf]])
    cand = np.flatnonzero((p >= left) & (p > right) & (p > floor))
    cand = cand[np.argsort(-p[cand], kind="stable")]
    chosen = []
    for i in cand[:64]:                 # a few dozen candidates at most: a short loop over peaks
        if all(abs(int(i) - j) >= max(4, p.size // 16) for j in chosen):
            chosen.append(int(i))
        if len(chosen) == count:
            break
    return chosen


def _colour(index, d):
    """The automatic TF's colour ramp (dark red -> orange -> near white) at density d."""
    (d0, d1), _ = _ranges(index)
    x = min(max((d - d0) / (d1 - d0), 0.0), 1.0)
    return [_round(0.6 + 0.4 * x, 3), _round(0.2 + 0.75 * x ** 1.2, 3), _round(0.1 + 0.8 * x ** 2.5, 3)]


def triangles(index):
    """Boundary triangles (apex at gradient 0) at the densities where the automatic TF is most
    opaque: Kniss et al.'s widget for the arches of the histogram."""
    auto = auto_transfer_function(index, "boundary")
    drange, grange = _ranges(index)
    a = auto.table[..., 3].max(axis=1)
    (t0, t1) = auto.density_range
    centres = t0 + (np.arange(a.size) + 0.5) * (t1 - t0) / a.size
    peaks = _peaks(a, 3, 0.25 * a.max()) if a.max() > 0 else []
    span = drange[1] - drange[0]
    if not peaks:
        peaks_d = [drange[0] + 0.6 * span]
    else:
        peaks_d = [float(centres[i]) for i in peaks]
    widgets = [{"type": "triangle", "density": _round(d), "width": _round(0.12 * span),
                "gradient_max": _round(grange[1]), "opacity": 0.5, "color": _colour(index, d)} for d in peaks_d]
    return {"name": "triangles", "density_range": drange, "gradient_range": grange, "widgets": widgets}


def gaussians(index):
    """Gaussian widgets on the densest non-background peaks of the 2-D histogram."""
    drange, grange = _ranges(index)
    hist = np.log1p(index.histogram.astype(np.float64))
    hist[0, 0] = 0.0                     # the background bin (lowest density, no gradient)
    nd, ng = hist.shape
    # 2-D local maxima over a 5x5 neighbourhood, found by shifting (no loop over bins).
    padded = np.pad(hist, 2, constant_values=-1.0)
    neighbours = np.max([padded[2 + dy:2 + dy + nd, 2 + dx:2 + dx + ng] for dy in range(-2, 3) for dx in range(-2, 3)
                         if dy or dx], axis=0)
    peak = (hist > neighbours) & (hist > 0.5 * hist.max())
    order = np.argsort(-hist[peak], kind="stable")[:3]
    di, gi = np.nonzero(peak)
    dw, gw = (drange[1] - drange[0]) / nd, (grange[1] - grange[0]) / ng
    widgets = [{"type": "gaussian", "center": [_round(drange[0] + (di[i] + 0.5) * dw), _round(grange[0] + (gi[i] + 0.5) * gw)],
                "width": [_round(6 * dw), _round(12 * gw)], "opacity": 0.4,
                "color": _colour(index, drange[0] + (di[i] + 0.5) * dw)} for i in order]
    if not widgets:
        c = [_round(0.5 * sum(drange)), _round(0.5 * sum(grange))]
        widgets = [{"type": "gaussian", "center": c, "width": [_round(0.1 * (drange[1] - drange[0])),
                                                               _round(0.2 * (grange[1] - grange[0]))], "opacity": 0.4}]
    return {"name": "gaussians", "density_range": drange, "gradient_range": grange, "widgets": widgets}


def grey_ramp(index):
    """1-D points: grey and opacity rising linearly over the density range (the projections' picture)."""
    drange, grange = _ranges(index)
    return {"name": "grey ramp", "density_range": drange, "gradient_range": grange,
            "points": [[drange[0], 0.0, 0.0, 0.0, 0.0], [drange[1], 1.0, 1.0, 1.0, 1.0]]}


def preset(index, name):
    """The specification of preset `name` (one of NAMES) for this index; KeyError for another."""
    if name in ("boundary", "ramp"):
        return table_spec(auto_transfer_function(index, name), name)
    return {"triangles": triangles, "gaussians": gaussians, "grey ramp": grey_ramp}[name](index)
