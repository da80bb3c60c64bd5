"""Phase II work distribution (Wang & JaJa section 3.4): fine screen tiles in Z-order, weighted by
the blocks on their lists, cut into a geometrically shrinking task sequence."""
from __future__ import annotations

import functools

import numpy as np


def _spread_bits(v):
    v = v.astype(np.uint64)
    out = np.zeros_like(v)
    for b in range(32):
        out |= ((v >> np.uint64(b)) & np.uint64(1)) << np.uint64(2 * b)
    return out


@functools.lru_cache(maxsize=8)
def zorder_tiles(fine_x, fine_y):
    """Linear ids (fy * fine_x + fx) of all fine tiles, sorted by Morton code of (fx, fy); read-only,
    kept per screen size (0.6 ms of a 512^2 frame's Phase I otherwise)."""
    fy, fx = np.divmod(np.arange(fine_x * fine_y, dtype=np.int64), fine_x)
    code = _spread_bits(fx) | (_spread_bits(fy) << np.uint64(1))
    order = np.argsort(code, kind="stable").astype(np.int32)
    order.flags.writeable = False
    return order


def geometric_tasks(weights, p):
    """Task ranges [first, last) over the Z-ordered weights: the first p tasks take W/2 in p equal
    parts, the next p take W/4, and so on; once a part would be lighter than the mean tile the rest
    are single tiles."""
    weights = np.asarray(weights, dtype=np.float64)
    n = weights.size
    if n == 0:
        return np.zeros((0, 2), np.int32)
    cum = np.cumsum(weights)
    total = cum[-1]
    mean = total / n
    targets = []
    r = 0
    while True:
        part = total * 0.5 ** (r + 1) / p
        if part < mean or r > 60:
            break
        start = total * (1 - 0.5 ** r)
        targets.append(start + part * np.arange(1, p + 1))
        r += 1
    cuts = np.searchsorted(cum, np.concatenate(targets) if targets else np.zeros(0), side="left") + 1
    cuts = cuts[cuts < n]
    tail_start = cuts[-1] if cuts.size else 0
    bounds = np.unique(np.concatenate([[0], cuts, np.arange(tail_start, n + 1)]))
    return np.stack([bounds[:-1], bounds[1:]], axis=1).astype(np.int32)
