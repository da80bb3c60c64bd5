"""The measurement protocol of Wang & JaJa section 4: six viewpoints (zenith 15, 45, 75 x
azimuth 12, 102), far and close, square screens; warm-up frames excluded, medians over repeats."""
from __future__ import annotations

import statistics
import time

from tilecast.camera import PAPER_AZIMUTHS, PAPER_ZENITHS, Camera
from tilecast.errors import RenderOptionError

VIEWS = [(z, a) for z in PAPER_ZENITHS for a in PAPER_AZIMUTHS]


def summarize(values):
    values = list(values)
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def measure_view(renderer, tf, volume, view, distance, size, repeats=3, warmup=1):
    """One (view, distance, size) at renderer.k: timings over repeats, counters of the last frame."""
    if int(repeats) < 1:        # the medians and the last frame's counters need one timed frame
        raise RenderOptionError(f"repeats must be at least 1, got {repeats!r}")
    cam = Camera.paper_view(volume, zenith=view[0], azimuth=view[1], distance=distance, width=size, height=size)
    for _ in range(warmup):
        renderer.render(tf, cam)
    frames = []
    for _ in range(repeats):
        t = time.perf_counter()
        f = renderer.render(tf, cam)
        frames.append((time.perf_counter() - t, f.stats))
    stats = frames[-1][1]
    return {
        "view": list(view), "distance": distance, "size": size, "k": renderer.k,
        "frame_seconds": summarize(s for s, _ in frames),
        "phase1_seconds": summarize(st["phase1_seconds"] for _, st in frames),
        "phase2_seconds": summarize(st["phase2_seconds"] for _, st in frames),
        "counters": {key: stats[key] for key in (
            "compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond", "compositions",
            "traversal_steps", "esl_efficiency", "beyond_k_share", "tasks", "list_entries")},
        "per_group": stats["per_group"],
        "group_busy_shares": stats["group_busy_shares"],
    }


def measure_views(renderer, tf, volume, distance, size, k, repeats=3, warmup=1, views=VIEWS):
    renderer.k = k
    return [measure_view(renderer, tf, volume, v, distance, size, repeats, warmup) for v in views]


def mean_over_views(records, path):
    """Mean over views of a nested field, e.g. ('phase2_seconds', 'median')."""
    vals = []
    for r in records:
        v = r
        for p in path:
            v = v[p]
        vals.append(v)
    return sum(vals) / len(vals)
