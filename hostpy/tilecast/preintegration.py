"""Pre-integrated classification (Engel, Kraus & Ertl 2001) for the density axis.

A ray segment between consecutive samples with densities d_f and d_b (linear in between) and
length `step` (in smallest voxel spacings) gets the opacity and colour of the TF integrated over
[d_f, d_b] instead of the TF at one point. The gradient axis is approximated by the segment's mean
gradient magnitude: one (Nd x Nd) table per gradient bin of the TF.

With the TF's per-unit-length opacity alpha_k of density bin k, its extinction is
tau_k = -ln(1 - alpha_k); over bins f..b (inclusive, in either order) the segment sees the mean
extinction m = mean(tau_f..tau_b) and gets alpha = 1 - exp(-step * m) and colour
sum(tau_k c_k) / sum(tau_k), premultiplied by alpha (self-attenuation inside a segment is
neglected, as in Engel et al.'s fast variant). For f == b this is exactly post-classification:
1 - (1 - alpha_f)^step.
"""
from __future__ import annotations

import numpy as np

_ALPHA_MAX = 1.0 - 1e-7   # keeps tau finite for fully opaque bins


def preintegrated_table(tf, step):
    """(Ng, Nd, Nd, 4) float32: [g, front bin, back bin] -> (r*a, g*a, b*a, a)."""
    table = tf.table.astype(np.float64)                       # (Nd, Ng, 4)
    nd, ng = table.shape[:2]
    tau = -np.log1p(-np.minimum(table[..., 3], _ALPHA_MAX))   # (Nd, Ng)
    tau_c = tau[..., None] * table[..., :3]                   # (Nd, Ng, 3)
    # Inclusive prefix sums with a leading zero: sum over bins lo..hi = P[hi + 1] - P[lo].
    p_tau = np.concatenate([np.zeros((1, ng)), np.cumsum(tau, axis=0)], axis=0)
    p_tc = np.concatenate([np.zeros((1, ng, 3)), np.cumsum(tau_c, axis=0)], axis=0)
    f = np.arange(nd)[:, None]
    b = np.arange(nd)[None, :]
    lo, hi = np.minimum(f, b), np.maximum(f, b)
    count = (hi - lo + 1).astype(np.float64)                  # (Nd, Nd)
    out = np.empty((ng, nd, nd, 4), np.float32)
    for g in range(ng):                                       # one small 2-D table per gradient bin
        s_tau = p_tau[hi + 1, g] - p_tau[lo, g]               # (Nd, Nd)
        s_tc = p_tc[hi + 1, g] - p_tc[lo, g]                  # (Nd, Nd, 3)
        alpha = -np.expm1(-step * s_tau / count)
        with np.errstate(invalid="ignore", divide="ignore"):
            colour = np.where(s_tau[..., None] > 0, s_tc / s_tau[..., None], 0.0)
        out[g, ..., :3] = colour * alpha[..., None]
        out[g, ..., 3] = alpha
    return out
