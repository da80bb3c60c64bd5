"""Two or more versions of the kernels folder in one process: the same frames rendered by each,
interleaved view by view and the order reversed every other round, so that the machine's drift
hits all of them alike. Prints, per version, the median Phase II seconds per view and the median and
range of its paired per-round ratio to the first version, and whether its images and counters equal
the first version's.

    python -m tilecast.bench.kernel_ab KERNELS_A KERNELS_B [...] --dataset bonsai --size 512 \\
        --distance far --rounds 5 [--threads 1] [--json out.json]

--threads sets POCL_MAX_PTHREAD_COUNT for this process (1 gives steadier ratios on a shared
machine). Each folder holds a full kernels/ tree (render.cl and its headers).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys


def compare(kernel_dirs, volume, cameras, rounds, tf=None, k=70, device=None):
    """Paired rounds over kernel_dirs (the first is the baseline); tf None: the volume's automatic
    TF, as tilecast bench uses. Returns a JSON-able dict."""
    import numpy as np
    import tilecast as tc
    from tilecast.clrt import Runtime

    renderers = [tc.Renderer(volume, k=k, device=Runtime(device, kernels=d)) for d in kernel_dirs]
    if tf is None:
        tf = tc.auto_transfer_function(renderers[0].index, "boundary")
    for r in renderers:
        r.render(tf, cameras[0])                       # build and warm up
    seconds = [[0.0] * len(renderers) for _ in range(rounds)]
    first = [None] * len(renderers)                    # round 0: counters and images per view
    for rnd in range(rounds):
        order = range(len(renderers)) if rnd % 2 == 0 else reversed(range(len(renderers)))
        for j in order:
            frames = []
            for cam in cameras:
                f = renderers[j].render(tf, cam)
                seconds[rnd][j] += f.stats["phase2_seconds"]
                if rnd == 0:
                    frames.append(f)
            if rnd == 0:
                first[j] = frames
    keys = ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond")
    out = []
    for j, d in enumerate(kernel_dirs):
        ratios = [seconds[r][j] / seconds[r][0] for r in range(rounds)]
        same_counts = all(a.stats[key] == b.stats[key] for a, b in zip(first[j], first[0]) for key in keys)
        max_diff = max(float(np.abs(a.rgba - b.rgba).max()) for a, b in zip(first[j], first[0]))
        out.append({"kernels": str(d), "phase2_seconds_per_view": statistics.median(s[j] for s in seconds) / len(cameras),
                    "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
                    "counters_equal": same_counts, "max_abs_image_difference": max_diff})
    return {"rounds": rounds, "views": len(cameras), "k": k, "versions": out}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.kernel_ab", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kernels", nargs="+", help="kernels folders; the first is the baseline")
    p.add_argument("--dataset", default="bonsai", help="a dataset of --data (default bonsai)")
    p.add_argument("--data", help="folder of NAME.json volumes (default as tilecast bench)")
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--distance", choices=("far", "close"), default="far")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--k", type=int, default=70)
    p.add_argument("--threads", type=int, help="POCL_MAX_PTHREAD_COUNT for this process")
    p.add_argument("--device")
    p.add_argument("--json", help="write the result here as well")
    a = p.parse_args(argv)
    if len(a.kernels) < 2:
        p.error("give at least two kernels folders")
    if a.rounds < 1:
        p.error(f"--rounds must be at least 1, got {a.rounds}")
    if a.threads:
        os.environ["POCL_MAX_PTHREAD_COUNT"] = str(a.threads)   # before the first platform query
    import tilecast as tc
    from tilecast.errors import TilecastError
    from .datasets import data_dir, load_dataset
    from .protocol import VIEWS
    folder = data_dir(a.data)
    if folder is None:
        p.error("no dataset folder: give --data or set TILECAST_DATA")
    try:
        vol = load_dataset(a.dataset, folder)
        cams = [tc.Camera.paper_view(vol, zenith=z, azimuth=az, distance=a.distance, width=a.size, height=a.size)
                for z, az in VIEWS]
        res = compare(a.kernels, vol, cams, a.rounds, k=a.k, device=a.device)
    except TilecastError as e:
        print(f"kernel_ab: {e}", file=sys.stderr)
        return 2
    res.update(dataset=a.dataset, size=a.size, distance=a.distance)
    for v in res["versions"]:
        print(f"{v['kernels']}: Phase II {v['phase2_seconds_per_view']:.4f} s/view, paired ratio "
              f"{v['ratio_median']:.3f} [{v['ratio_min']:.3f}, {v['ratio_max']:.3f}], counters equal "
              f"{v['counters_equal']}, max |image difference| {v['max_abs_image_difference']:.2e}")
    if a.json:
        tmp = a.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(res, f, indent=1)
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
