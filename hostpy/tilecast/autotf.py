"""Automatic transfer functions from a volume's 2-D histogram (density x gradient magnitude).

"boundary" (the default of `tilecast render`): boundary emphasis after Kindlmann & Durkin
(*Semi-automatic generation of transfer functions for direct volume rendering*, 1998). Along a
blurred boundary between two materials the gradient magnitude, as a function of density, rises
from the noise level inside each material to a maximum at the boundary's middle: the arches of the
2-D histogram. The mean gradient magnitude g(v) at each density v traces those arches, so
  * densities whose g(v) is high relative to the strongest boundary's are boundary densities and
    get opacity, growing with (g(v) / g_ref)^2 -- the middle of a boundary, where g(v) peaks, most;
    for one Gaussian-blurred step whose peak mean gradient is g_ref, g(v)/g_ref = exp(-x^2 / 2 sigma^2)
    at distance x from the boundary's centre, so this is Kindlmann-Durkin's Gaussian boundary emphasis
    function of position (width sigma / sqrt 2) written without the second derivative;
  * densities whose g(v) is below 15 % of g_ref are material interiors (air, soft tissue, the
    plateaus between arches) and stay transparent, which removes the fog of noisy homogeneous regions;
  * within a density column, samples well below g(v) (homogeneous regions that happen to have a
    boundary's density) are faded out: opacity rises from 0 at g = g(v)/2 to full at g >= g(v);
  * denser boundaries are made more opaque (factor 0.3 ... 1 over the volume's foreground densities)
    so that outer, softer surfaces stay translucent over what is inside them.
Colour runs with density from a dark red through orange to near white (reads on CT, MRI and
simulations alike). Everything is a fixed function of the histogram: deterministic.

"ramp": the earlier default, opacity rising with density above the dominant (air / soft tissue)
peak and boosted by gradient magnitude.
"""
from __future__ import annotations

import numpy as np

from .errors import TransferFunctionError
from .transfer import TransferFunction

METHODS = ("boundary", "ramp")
AUTO_BINS = (256, 64)


def _smooth(a, sigma):
    """Gaussian smoothing along the last axis with edge-value padding (no SciPy needed)."""
    r = int(np.ceil(3 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    a = np.asarray(a, np.float64)
    padded = np.concatenate([np.repeat(a[..., :1], r, -1), a, np.repeat(a[..., -1:], r, -1)], -1)
    return np.convolve(padded, k, mode="valid")


def _centres(lo, hi, n):
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n


def _bone_colour(x):
    """(N, 3): dark red -> orange -> near white over x in [0, 1]."""
    return np.stack([0.6 + 0.4 * x, 0.2 + 0.75 * x ** 1.2, 0.1 + 0.8 * x ** 2.5], axis=-1)


def _foreground(index):
    """Histogram without the exact background voxels (the bin of `background` at gradient 0), its
    bin centres, and the foreground density span [lo_d, hi_d] (2 % and 99.9 % of its densities)."""
    hist = index.histogram.astype(np.float64).copy()
    d_edges, g_edges = index.histogram_edges
    nd = hist.shape[0]
    bg_bin = int(np.clip(np.floor((index.background - d_edges[0]) / (d_edges[1] - d_edges[0])), 0, nd - 1))
    hist[bg_bin, 0] = 0.0
    d_c = 0.5 * (d_edges[:-1] + d_edges[1:])
    g_c = 0.5 * (g_edges[:-1] + g_edges[1:])
    dens = hist.sum(1)
    if dens.sum() > 0:
        cdf = np.cumsum(dens) / dens.sum()
        lo_d = d_c[min(np.searchsorted(cdf, 0.02), nd - 1)]
        hi_d = d_c[min(np.searchsorted(cdf, 0.999), nd - 1)]
    else:
        lo_d = hi_d = 0.0
    if hi_d <= lo_d:
        lo_d, hi_d = float(d_edges[0]), float(d_edges[-1])
    return hist, d_edges, g_edges, d_c, g_c, lo_d, hi_d


def boundary_transfer_function(index, bins=AUTO_BINS, max_opacity=0.6, power=2.0, ref_quantile=0.995,
                               name="auto:boundary"):
    """Kindlmann-Durkin-style boundary emphasis (module docstring). g_ref, the strongest boundary's
    mean gradient, is the `ref_quantile` of g(v) over the foreground vertices (so a few sparse, noisy
    density bins cannot set it; None: the maximum over all populated bins); opacity is
    max_opacity * (g(v) / g_ref)^power * gate * density factor * in-column fade."""
    hist, d_edges, g_edges, d_c, g_c, lo_d, hi_d = _foreground(index)
    total = hist.sum()
    if total <= 0 or not (hist.sum(0)[1:] > 0).any():
        return ramp_transfer_function(index, bins=bins, name=name)    # a constant volume: nothing to emphasise
    # Mean gradient magnitude per density bin g(v): numerator and denominator smoothed along density
    # (quantised data leave empty bins), and sparse columns shrunk to the global mean (prior count m0).
    count = _smooth(hist.sum(1), 2.0)
    gsum = _smooth((hist * g_c[None, :]).sum(1), 2.0)
    m0 = max(20.0, 1e-4 * total)
    g_all = gsum.sum() / count.sum()
    g_mean = (gsum + m0 * g_all) / (count + m0)
    present = count > 1e-5 * total
    if ref_quantile is None:
        g_ref = float(_smooth(g_mean, 3.0)[present].max())
    else:
        gs = _smooth(g_mean, 3.0)
        order = np.argsort(gs, kind="stable")
        cw = np.cumsum(hist.sum(1)[order]) / total
        g_ref = float(gs[order][min(np.searchsorted(cw, ref_quantile), len(cw) - 1)])
    r = np.clip(g_mean / g_ref, 0.0, 1.0)
    weight = r ** power * np.clip((r - 0.15) / 0.15, 0.0, 1.0)

    nd, ng = bins
    d_range = (float(d_edges[0]), float(d_edges[-1]))
    gcdf = np.cumsum(hist.sum(0)) / total
    g995 = float(g_c[min(np.searchsorted(gcdf, 0.995), len(g_c) - 1)])
    g_range = (0.0, max(g995, float(g_edges[1])))
    tdc, tgc = _centres(*d_range, nd), _centres(*g_range, ng)
    w = np.interp(tdc, d_c, weight)
    gm = np.interp(tdc, d_c, g_mean)
    s = np.clip((tgc[None, :] - 0.5 * gm[:, None]) / (0.5 * gm[:, None]), 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    x = np.clip((tdc - lo_d) / (hi_d - lo_d), 0.0, 1.0)
    density_factor = 0.3 + 0.7 * x ** 1.5
    table = np.empty((nd, ng, 4))
    table[..., 3] = np.clip(max_opacity * (w * density_factor)[:, None] * s, 0.0, 1.0)
    table[..., :3] = _bone_colour(x)[:, None, :]
    if not (table[..., 3] > 0).any():                                  # nothing looks like a boundary
        return ramp_transfer_function(index, bins=bins, name=name)
    return TransferFunction(table, d_range, g_range, name=name)


def ramp_parameters(index):
    """What the ramp TF reads off the 2-D histogram: (lo_d, hi_d, g90, d_edges, g_edges), the robust
    range of non-background densities (starting just above a dominant air / soft-tissue peak) and
    the 90th percentile of gradient magnitude. bench/vtk_peer.py builds its separable TF from it."""
    hist = index.histogram.astype(np.float64)
    d_edges, g_edges = index.histogram_edges
    d_centres = 0.5 * (d_edges[:-1] + d_edges[1:])
    g_centres = 0.5 * (g_edges[:-1] + g_edges[1:])
    dens_hist = hist.sum(1)
    bg_bin = min(max(int(np.floor((index.background - d_edges[0]) / (d_edges[1] - d_edges[0]))), 0),
                 len(dens_hist) - 1)
    fg = dens_hist.copy()
    fg[bg_bin] = 0
    peak = int(np.argmax(fg))
    if fg.sum() == 0:
        fg = dens_hist.copy()
    cdf = np.cumsum(fg) / max(fg.sum(), 1)
    lo_d = d_centres[min(np.searchsorted(cdf, 0.02), len(cdf) - 1)]
    hi_d = d_centres[min(np.searchsorted(cdf, 0.999), len(cdf) - 1)]
    if fg[peak] > 0.25 * fg.sum():
        lo_d = max(lo_d, d_centres[peak] + 0.5 * (d_edges[1] - d_edges[0]))
    if hi_d <= lo_d:
        lo_d, hi_d = d_edges[0], d_edges[-1]
    gcdf = np.cumsum(hist.sum(0)) / max(hist.sum(), 1)
    g90 = max(g_centres[min(np.searchsorted(gcdf, 0.90), len(gcdf) - 1)], g_edges[1])
    return lo_d, hi_d, float(g90), d_edges, g_edges


def ramp_transfer_function(index, bins=AUTO_BINS, name="auto:ramp"):
    """The earlier default (kept as it was): opacity rises over the densities that are not
    background (between robust percentiles of the non-background histogram, from just above a
    dominant air / soft-tissue peak) and is boosted on high gradient magnitude."""
    lo_d, hi_d, g90, d_edges, g_edges = ramp_parameters(index)
    nd, ng = bins
    d_range = (float(d_edges[0]), float(d_edges[-1]))
    g_range = (float(g_edges[0]), float(g_edges[-1]))
    dc, gc = _centres(*d_range, nd), _centres(*g_range, ng)
    x = np.clip((dc - lo_d) / (hi_d - lo_d), 0.0, 1.0)
    opacity_d = np.where(dc > lo_d, 0.04 + 0.5 * x ** 1.5, 0.0)
    boost = 0.35 + 0.65 * np.clip(gc / g90, 0.0, 1.0)
    table = np.empty((nd, ng, 4))
    table[..., 3] = np.clip(opacity_d[:, None] * boost[None, :], 0, 1)
    table[..., 0] = (0.55 + 0.45 * x)[:, None]
    table[..., 1] = (0.15 + 0.8 * x ** 1.2)[:, None]
    table[..., 2] = (0.08 + 0.8 * x ** 2.5)[:, None]
    return TransferFunction(table, d_range, g_range, name=name)


def auto_transfer_function(index, method="boundary", bins=AUTO_BINS):
    """A transfer function derived from `index`'s 2-D histogram by `method` ("boundary" or "ramp")."""
    if method == "boundary":
        return boundary_transfer_function(index, bins=bins)
    if method == "ramp":
        return ramp_transfer_function(index, bins=bins)
    raise TransferFunctionError(f"unknown automatic transfer function method {method!r} "
                                f"(known: {', '.join(METHODS)})")
