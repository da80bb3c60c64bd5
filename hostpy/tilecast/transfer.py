"""TransferFunction: an RGBA table over (density, gradient magnitude), and the block
discrimination table D of Wang & JaJa section 3.2 that empty-space skipping is built on."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import TransferFunctionError

TRANSPARENT, SEMI_TRANSPARENT, DIFFUSE = 0, 1, 2
# Bin indices of block bounds are widened by this many bins so that float32 rounding in the kernel
# (which bins a sample with (d - lo) * scale) can never land a sample outside the box the host classified.
_BIN_GUARD = 1e-3


def _check_range(name, rng):
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError):
        raise TransferFunctionError(f"{name} must be two numbers (lo, hi), got {rng!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo >= hi:
        raise TransferFunctionError(f"{name} needs finite lo < hi, got ({lo}, {hi})")
    return lo, hi


class TransferFunction:
    """RGBA table of shape (Nd, Ng, 4) in [0, 1]; bin i of the density axis covers
    [lo + i*w, lo + (i+1)*w) with w = (hi - lo)/Nd, values outside the range clamp to the end bins."""

    def __init__(self, table, density_range, gradient_range, name="tf"):
        table = np.asarray(table, dtype=np.float64)
        if table.ndim == 2 and table.shape[1] == 4:  # a 1-D table: no gradient dependence
            table = table[:, None, :]
        if table.ndim != 3 or table.shape[2] != 4 or table.shape[0] < 1 or table.shape[1] < 1:
            raise TransferFunctionError(
                f"{name}: table must have shape (Nd, Ng, 4) (or (Nd, 4) for 1-D), got {table.shape}")
        if not np.isfinite(table).all() or table.min() < 0 or table.max() > 1:
            raise TransferFunctionError(
                f"{name}: table values must lie in [0, 1]; found range [{np.nanmin(table)}, {np.nanmax(table)}]"
                + ("" if np.isfinite(table).all() else " and non-finite entries"))
        self.table = table.astype(np.float32)
        self.density_range = _check_range(f"{name}: density_range", density_range)
        self.gradient_range = _check_range(f"{name}: gradient_range", gradient_range)
        self.name = name

    @classmethod
    def from_table(cls, rgba, density_range, gradient_range, name="tf"):
        return cls(rgba, density_range, gradient_range, name=name)

    @classmethod
    def from_json(cls, path):
        """JSON file: {"density_range": [lo, hi], "gradient_range": [lo, hi], and one of
        "table": nested (Nd, Ng, 4) list, "table_file": path of a .npy table (relative to the JSON),
        "points": [[density, r, g, b, a], ...] piecewise-linear 1-D over density,
        optional "gradient_ramp": [g0, g1] multiplying opacity by a 0->1 ramp over gradient}."""
        path = Path(path)
        try:
            spec = json.loads(path.read_text())
        except OSError as e:
            raise TransferFunctionError(f"{path}: cannot read transfer function file ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise TransferFunctionError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
        if not isinstance(spec, dict):
            raise TransferFunctionError(f"{path}: top level must be a JSON object")
        for field in ("density_range", "gradient_range"):
            if field not in spec:
                raise TransferFunctionError(f"{path}: missing field '{field}'")
        name = str(path)
        if "table" in spec:
            table = np.asarray(spec["table"], dtype=np.float64)
        elif "table_file" in spec:
            tpath = path.parent / spec["table_file"]
            try:
                table = np.load(tpath)
            except (OSError, ValueError) as e:
                raise TransferFunctionError(f"{path}: cannot load table_file {tpath}: {e}") from None
        elif "points" in spec:
            table = piecewise_table(spec["points"], spec["density_range"], spec.get("bins", 256), name)
            if "gradient_ramp" in spec:
                table = gradient_ramp(table, spec["gradient_range"], spec["gradient_ramp"],
                                      spec.get("gradient_bins", 64), name)
        else:
            raise TransferFunctionError(f"{path}: needs one of the fields 'table', 'table_file' or 'points'")
        return cls(table, spec["density_range"], spec["gradient_range"], name=name)

    @property
    def shape(self):
        return self.table.shape[:2]

    # --- what rendering asks of the TF, precomputed once per (TF, step) ---
    def classified_table(self, step):
        """(Nd, Ng, 4) float32: rgb premultiplied by the opacity-corrected alpha
        a = 1 - (1 - a_tf)^step, so the kernel composites with two multiply-adds."""
        alpha = 1.0 - np.power(1.0 - self.table[..., 3].astype(np.float64), step)
        out = np.empty(self.table.shape, np.float32)
        out[..., :3] = self.table[..., :3] * alpha[..., None]
        out[..., 3] = alpha
        return out

    def discrimination_table(self, epsilon=0.0):
        """D padded with a leading zero row and column: Dp[i+1, j+1] = #{(k, l): k <= i, l <= j,
        opacity(k, l) > epsilon}, so the four look-ups of a box need no bounds tests."""
        visible = (self.table[..., 3] > epsilon).astype(np.int64)
        d = np.zeros((visible.shape[0] + 1, visible.shape[1] + 1), np.int64)
        d[1:, 1:] = visible.cumsum(0).cumsum(1)
        return d

    def density_bins(self, values, guard=0.0):
        return _bins(values, self.density_range, self.table.shape[0], guard)

    def gradient_bins(self, values, guard=0.0):
        return _bins(values, self.gradient_range, self.table.shape[1], guard)

    def classify(self, dmin, dmax, gmin, gmax, dtable=None, epsilon=0.0):
        """Class of each block from its (density, gradient) min/max box by four look-ups of D:
        TRANSPARENT (no bin in the box has opacity > eps), DIFFUSE (every bin does), else SEMI_TRANSPARENT."""
        if dtable is None:
            dtable = self.discrimination_table(epsilon)
        v0 = self.density_bins(dmin, -_BIN_GUARD)
        v1 = self.density_bins(dmax, _BIN_GUARD)
        g0 = self.gradient_bins(gmin, -_BIN_GUARD)
        g1 = self.gradient_bins(gmax, _BIN_GUARD)
        delta = dtable[v1 + 1, g1 + 1] - dtable[v0, g1 + 1] - dtable[v1 + 1, g0] + dtable[v0, g0]
        pairs = (v1 - v0 + 1) * (g1 - g0 + 1)
        cls = np.full(np.shape(delta), SEMI_TRANSPARENT, np.uint8)
        cls[delta == 0] = TRANSPARENT
        cls[delta == pairs] = DIFFUSE
        return cls


def _bins(values, rng, n, guard):
    lo, hi = rng
    x = (np.asarray(values, np.float64) - lo) * (n / (hi - lo)) + guard
    return np.clip(np.floor(x), 0, n - 1).astype(np.int64)


def piecewise_table(points, density_range, bins=256, name="tf"):
    """(bins, 1, 4) table from control points [[density, r, g, b, a], ...] sampled at bin centres."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 5 or len(pts) < 1:
        raise TransferFunctionError(f"{name}: 'points' must be a list of [density, r, g, b, a], got shape {pts.shape}")
    pts = pts[np.argsort(pts[:, 0], kind="stable")]
    lo, hi = _check_range(f"{name}: density_range", density_range)
    centres = lo + (np.arange(int(bins)) + 0.5) * (hi - lo) / int(bins)
    table = np.stack([np.interp(centres, pts[:, 0], pts[:, c]) for c in range(1, 5)], axis=-1)
    return table[:, None, :]


def gradient_ramp(table, gradient_range, ramp, gbins=64, name="tf"):
    """Multiply the opacity of a 1-D table by a 0 -> 1 linear ramp over gradient magnitude [g0, g1]."""
    g0, g1 = _check_range(f"{name}: gradient_ramp", ramp)
    lo, hi = _check_range(f"{name}: gradient_range", gradient_range)
    centres = lo + (np.arange(int(gbins)) + 0.5) * (hi - lo) / int(gbins)
    w = np.clip((centres - g0) / (g1 - g0), 0.0, 1.0)
    out = np.repeat(table[:, :1, :], int(gbins), axis=1).copy()
    out[..., 3] *= w[None, :]
    return out


def default_transfer_function(index, name="default"):
    """A TF that shows a volume's structure without tuning: opacity rises over the densities that
    are not background (between robust percentiles of the non-background histogram) and is
    boosted on high gradient magnitude (boundaries); colour runs from a dark red through orange to
    near white with density, a bone/flesh ramp that reads on CT, MRI and simulations alike."""
    hist = index.histogram.astype(np.float64)           # (density bins, gradient bins)
    d_edges, g_edges = index.histogram_edges
    d_centres = 0.5 * (d_edges[:-1] + d_edges[1:])
    g_centres = 0.5 * (g_edges[:-1] + g_edges[1:])
    dens_hist = hist.sum(1)
    bg_bin = min(max(int(np.floor((index.background - d_edges[0]) / (d_edges[1] - d_edges[0]))), 0), len(dens_hist) - 1)
    # The background and the dominant peak (air, empty space) are what a viewer wants to see through.
    fg = dens_hist.copy()
    fg[bg_bin] = 0
    peak = int(np.argmax(fg))
    if fg.sum() == 0:
        fg = dens_hist.copy()
    cdf = np.cumsum(fg) / max(fg.sum(), 1)
    lo_d = d_centres[min(np.searchsorted(cdf, 0.02), len(cdf) - 1)]
    hi_d = d_centres[min(np.searchsorted(cdf, 0.999), len(cdf) - 1)]
    if fg[peak] > 0.25 * fg.sum():  # a big soft-tissue or air peak: start the ramp just above it
        lo_d = max(lo_d, d_centres[peak] + 0.5 * (d_edges[1] - d_edges[0]))
    if hi_d <= lo_d:
        lo_d, hi_d = d_edges[0], d_edges[-1]
    gcdf = np.cumsum(hist.sum(0)) / max(hist.sum(), 1)
    g90 = max(g_centres[min(np.searchsorted(gcdf, 0.90), len(gcdf) - 1)], g_edges[1])
    nd, ng = 256, 64
    d_range = (float(d_edges[0]), float(d_edges[-1]))
    g_range = (float(g_edges[0]), float(g_edges[-1]))
    dc = d_range[0] + (np.arange(nd) + 0.5) * (d_range[1] - d_range[0]) / nd
    gc = g_range[0] + (np.arange(ng) + 0.5) * (g_range[1] - g_range[0]) / ng
    x = np.clip((dc - lo_d) / (hi_d - lo_d), 0.0, 1.0)
    opacity_d = np.where(dc > lo_d, 0.04 + 0.5 * x ** 1.5, 0.0)
    boost = 0.35 + 0.65 * np.clip(gc / g90, 0.0, 1.0)
    table = np.empty((nd, ng, 4))
    table[..., 3] = np.clip(opacity_d[:, None] * boost[None, :], 0, 1)
    table[..., 0] = (0.55 + 0.45 * x)[:, None]
    table[..., 1] = (0.15 + 0.8 * x ** 1.2)[:, None]
    table[..., 2] = (0.08 + 0.8 * x ** 2.5)[:, None]
    return TransferFunction(table, d_range, g_range, name=name)
