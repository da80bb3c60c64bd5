"""Cost of each rendering mode relative to the plain one, measured in one run with the renders
interleaved (so machine noise hits all alike): `python -m tilecast.bench.modes [--dataset bonsai]`.
Phase II medians; the ratio is mode / plain for the same view, TF and screen."""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from tilecast.atomic import atomic_write

from .protocol import VIEWS
from .run import MAX_SIZE, distance, integer

MODES = {
    "plain": {},
    "mip": {"blend": "mip"},
    "minip": {"blend": "minip"},
    "shading": {"shading": True},
    "jitter": {"jitter": 1},
    "preintegrated": {"preintegrated": True},
}


def main(argv=None):
    import tilecast as tc
    from .datasets import data_dir, load_dataset
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.modes", description=__doc__)
    p.add_argument("--dataset", default="bonsai")
    p.add_argument("--data", default=None)
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=512)
    p.add_argument("--distance", type=distance, default="far")
    p.add_argument("--views", type=integer(1, len(VIEWS)), default=2, help="how many of the six paper views")
    p.add_argument("--repeats", type=integer(1), default=3)
    p.add_argument("--out", default="bench/results")
    args = p.parse_args(argv)
    folder = data_dir(args.data)
    if folder is None:
        print("no data folder: give --data", file=sys.stderr)
        return 2
    vol = load_dataset(args.dataset, folder)
    renderers = {name: tc.Renderer(vol, **kw) for name, kw in MODES.items()}
    tf = tc.default_transfer_function(renderers["plain"].index)
    grey = tc.grey_ramp_transfer_function(renderers["plain"].index)
    times = {name: [] for name in MODES}
    for view in VIEWS[:args.views]:
        cam = tc.Camera.paper_view(vol, view[0], view[1], args.distance, args.size, args.size)
        per_view = {name: [] for name in MODES}
        for name, r in renderers.items():                      # warm-up: builds and first launches
            r.render(grey if r.blend != "composite" else tf, cam)
        for _ in range(args.repeats):
            for name, r in renderers.items():
                per_view[name].append(r.render(grey if r.blend != "composite" else tf, cam).stats["phase2_seconds"])
        for name in MODES:
            times[name].append(statistics.median(per_view[name]))
    result = {"dataset": args.dataset, "size": args.size, "distance": args.distance,
              "views": VIEWS[:args.views], "repeats": args.repeats,
              "device": renderers["plain"].rt.describe(), "phase2_seconds": times,
              "ratio_to_plain": {name: statistics.mean(t / p for t, p in zip(times[name], times["plain"]))
                                 for name in MODES}}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "modes.json", lambda f: f.write(json.dumps(result, indent=1).encode()))
    print("| mode | Phase II s (mean over views of medians) | ratio to plain |\n|---|---|---|")
    for name in MODES:
        print(f"| {name} | {statistics.mean(times[name]):.3f} | {result['ratio_to_plain'][name]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
