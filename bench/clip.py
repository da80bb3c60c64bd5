"""Frame time with a crop box or clipping plane against the full frame (issue 19): the cost should
follow the kept volume, since Phase I leaves out the blocks outside and every ray's samples are cut
to the kept region before marching.

    python -m tilecast.bench.clip VOL.json [--size 512] [--rounds 5] [--view 45,102] [--distance far]
        [--out DIR]

Regions, as shares of the volume's extent: full; a crop to one octant (the upper one on x, y, z:
[1/2, 1] each); a thin slab crop z in [0.45, 0.55]; one plane through the centre keeping x >= 1/2.
The same renderer renders all of them, interleaved round by round; medians of --rounds. Writes
clip.json and clip.md to --out (default: print only)."""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

import tilecast as tc
from tilecast.atomic import atomic_write
from tilecast.variants import cpu_info

from .run import MAX_SIZE, distance, integer, view_angles


def regions(ext):
    e = np.asarray(ext, np.float64)
    return {
        "full": (None, (), 1.0),
        "octant": ([(e[0] / 2, e[0]), (e[1] / 2, e[1]), (e[2] / 2, e[2])], (), 1 / 8),
        "slab z 0.45-0.55": ([(0, e[0]), (0, e[1]), (0.45 * e[2], 0.55 * e[2])], (), 0.1),
        "plane x >= 1/2": (None, [(e / 2, (1.0, 0.0, 0.0))], 0.5),
    }


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.clip", description=__doc__.split("\n\n")[0])
    p.add_argument("volume")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=512)
    p.add_argument("--rounds", type=integer(1), default=5)
    p.add_argument("--view", type=view_angles, default=(45.0, 102.0))
    p.add_argument("--distance", type=distance, default="far")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    vol = tc.load(args.volume)
    r = tc.Renderer(vol)
    tf = tc.default_transfer_function(r.index)
    zen, azi = args.view
    cam = tc.Camera.paper_view(vol, zenith=zen, azimuth=azi, distance=args.distance, width=args.size,
                               height=args.size)
    regs = regions(vol.extent_xyz)
    r.render(tf, cam)                          # warm: kernel build, classification
    times = {name: {"phase1": [], "phase2": [], "total": []} for name in regs}
    stats = {}
    for rnd in range(args.rounds):
        names = list(regs) if rnd % 2 == 0 else list(regs)[::-1]
        for name in names:
            crop, clip, _ = regs[name]
            t = time.perf_counter()
            f = r.render(tf, cam, crop=crop, clip=clip)
            times[name]["total"].append(time.perf_counter() - t)
            times[name]["phase1"].append(f.stats["phase1_seconds"])
            times[name]["phase2"].append(f.stats["phase2_seconds"])
            stats[name] = f.stats
    full = {k: statistics.median(v) for k, v in times["full"].items()}
    rows = []
    for name, (crop, clip, share) in regs.items():
        med = {k: statistics.median(v) for k, v in times[name].items()}
        s = stats[name]
        rows.append({"region": name, "crop": crop, "clip": [[*map(float, q), *n] for q, n in clip],
                     "kept_volume_share": share, "phase1_s": med["phase1"], "phase2_s": med["phase2"],
                     "frame_s": med["total"], "frame_vs_full": med["total"] / full["total"],
                     "phase2_vs_full": med["phase2"] / full["phase2"],
                     "compositions": s["compositions"], "traversal_steps": s["traversal_steps"],
                     "list_entries": s["list_entries"],
                     "compositions_vs_full": s["compositions"] / max(stats["full"]["compositions"], 1)})
    cpu = cpu_info()
    isa = "AVX-512" if cpu.get("avx512f") else "AVX2" if cpu.get("avx2") else "no AVX2"
    md = [f"Crop box and clipping planes against the full frame: {vol.name} {'x'.join(map(str, vol.shape[::-1]))}, "
          f"{args.size}x{args.size}, view {zen:g},{azi:g} {args.distance}, k = {r.k}, automatic TF; medians of "
          f"{args.rounds} interleaved rounds; CPU: {cpu.get('model')} ({isa}, {cpu.get('cpus')} CPUs, "
          f"{r.work_groups} compute units). Frame = Renderer.render wall time (Phase I + Phase II + transfers).",
          "", f"`python -m tilecast.bench.clip {args.volume} --size {args.size} --rounds {args.rounds}`", "",
          "| region | kept volume | frame ms | vs full | Phase I ms | Phase II ms | Phase II vs full | "
          "compositions vs full | list entries |", "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {w['region']} | {w['kept_volume_share']:.3g} | {w['frame_s'] * 1e3:.1f} | {w['frame_vs_full']:.2f} | "
           f"{w['phase1_s'] * 1e3:.1f} | {w['phase2_s'] * 1e3:.1f} | {w['phase2_vs_full']:.2f} | "
           f"{w['compositions_vs_full']:.2f} | {w['list_entries']} |" for w in rows]
    print("\n".join(md))
    if args.out:
        out = Path(args.out)
        doc = {"cpu": cpu, "volume": vol.name, "size": args.size, "view": [zen, azi], "distance": args.distance,
               "k": r.k, "rounds": args.rounds, "rows": rows}
        atomic_write(out / "clip.json", lambda f: f.write(json.dumps(doc, indent=1).encode()))
        atomic_write(out / "clip.md", lambda f: f.write(("\n".join(md) + "\n").encode()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
