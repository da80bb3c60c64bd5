"""The 2-D histogram (density x gradient magnitude, log scale) with a transfer function overlaid:
what `tilecast histogram` draws and the gallery shows beside each render."""
from __future__ import annotations

import numpy as np


def tf_on_histogram_grid(index, tf):
    """The TF's RGBA at the histogram's bin centres, by the renderer's nearest-bin look-up (values
    beyond the TF's ranges clamp to its end bins): (Ng_hist, Nd_hist, 4), gradient first for imshow."""
    d_edges, g_edges = index.histogram_edges
    d = 0.5 * (d_edges[:-1] + d_edges[1:])
    g = 0.5 * (g_edges[:-1] + g_edges[1:])
    return tf.lookup(d[None, :], g[:, None]).astype(np.float64)


def histogram_figure(index, tf=None, title="", size=(6.4, 5.0), dpi=120, colorbar=True):
    """A matplotlib Figure: log 2-D histogram in grey; with `tf`, its colour laid over with strength
    sqrt(opacity / max opacity) (so faint opacities show) and opacity contours at 0+ (the outline of
    everything visible, dashed) and 25 / 50 / 75 % of the maximum opacity."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    (d0, d1), (g0, g1) = index.hist_density_range, index.hist_gradient_range
    fig, ax = plt.subplots(figsize=size, dpi=dpi)
    hist = index.histogram.T.astype(float)
    extent = (d0, d1, g0, g1)
    im = ax.imshow(np.where(hist > 0, hist, np.nan), origin="lower", aspect="auto", extent=extent,
                   norm=LogNorm(vmin=1, vmax=max(hist.max(), 1)), cmap="gray" if tf is not None else "magma",
                   interpolation="nearest")
    ax.set_facecolor("black")
    ax.set_xlabel("density")
    ax.set_ylabel("gradient magnitude (data units / world unit)")
    if tf is not None:
        rgba = tf_on_histogram_grid(index, tf)
        a = rgba[..., 3]
        amax = float(a.max())
        over = np.zeros(rgba.shape)
        over[..., :3] = rgba[..., :3]
        if amax > 0:
            over[..., 3] = 0.8 * np.sqrt(a / amax)
        ax.imshow(over, origin="lower", aspect="auto", extent=extent, interpolation="nearest")
        if amax > 0:
            d_edges, g_edges = index.histogram_edges
            dc = 0.5 * (d_edges[:-1] + d_edges[1:])
            gc = 0.5 * (g_edges[:-1] + g_edges[1:])
            levels = [1e-6 * amax, 0.25 * amax, 0.5 * amax, 0.75 * amax]
            ax.contour(dc, gc, a, levels=levels, colors=["#00e5ff"] * 4, linewidths=[0.6, 0.6, 0.9, 1.2],
                       linestyles=["dashed", "solid", "solid", "solid"])
        ax.text(0.01, 0.99, f"TF {tf.name}: max opacity {amax:.3g}\ncontours 0+, 25/50/75 % of max",
                transform=ax.transAxes, va="top", ha="left", fontsize=7, color="white")
    if title:
        ax.set_title(title)
    if colorbar:
        fig.colorbar(im, ax=ax, label="vertices per bin")
    fig.tight_layout()
    return fig
