"""The dense-throughput probe: tilecast's Phase II kernel on a small, cache-resident volume with a
transfer function that composites every sample, giving compositions per second per compute unit:
the ceiling that real renders are measured against (their compositions + traversal steps per second
per compute unit, divided by this).

The volume is n^3 uint8 noise in [1, 255] with background 0 (so no subcube is left out as
background and none is transparent); the TF gives every bin the same small opacity (0.002 before
the step correction), ert = 1.0, so no ray terminates early; k = 0, so every ray walks the subcube
grid and every sample inside the box is one composition (traversal_steps stays 0). The camera is the
paper's close view at zenith 45, azimuth 102, so the box covers most of the screen.

    python -m tilecast.bench.dense                       # 64^3, 512^2, device default, current threads
    python -m tilecast.bench.dense --threads 1,2 --device 'PoCL 3.0'   # one worker process per count
    python -m tilecast.bench.dense --compare 'PoCL 3.0;PoCL 3.1' --rounds 8 --threads 2
        # two OpenCL builds in one process, frames interleaved: the dense probe and bonsai's six
        # far views at 512² per round; medians and paired per-round ratios to the first build
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

from .run import GENERATED_RANGE, MAX_SIZE, MAX_THREADS, integer, integers, number
from .scaling import Meter, run_worker, worker_runtime, write_result

DEFAULTS = {"n": 64, "size": 512, "alpha": 0.002, "repeats": 5, "warmup": 1, "zenith": 45.0, "azimuth": 102.0,
            "distance": "close"}


def dense_volume(n, seed=0):
    import numpy as np
    import tilecast as tc
    rng = np.random.default_rng(seed)
    data = rng.integers(1, 256, size=(n, n, n), dtype=np.uint8)
    return tc.Volume(data, background=0.0, name=f"dense{n}")


def dense_tf(alpha):
    import numpy as np
    import tilecast as tc
    table = np.empty((16, 4, 4))
    table[..., :3] = 0.8
    table[..., 3] = alpha
    return tc.TransferFunction.from_table(table, density_range=(0, 256), gradient_range=(0, 256), name="dense")


def probe(device=None, n=64, size=512, alpha=0.002, repeats=5, warmup=1, zenith=45.0, azimuth=102.0,
          distance="close", runtime=None):
    """Measure in this process (its compute units as they are). Returns a JSON-able dict."""
    import tilecast as tc
    from tilecast.camera import Camera
    rt = runtime if runtime is not None else tc.clrt.default_runtime(device)
    vol = dense_volume(n)
    renderer = tc.Renderer(vol, k=0, ert=1.0, device=rt, cache=True)
    tf = dense_tf(alpha)
    cam = Camera.paper_view(vol, zenith=zenith, azimuth=azimuth, distance=distance, width=size, height=size)
    for _ in range(warmup):
        renderer.render(tf, cam)
    frames = []
    for _ in range(repeats):
        m = Meter().start()
        f = renderer.render(tf, cam)
        acc = m.stop()
        frames.append((acc, f.stats, f.rgba))
    cu = rt.compute_units
    st = frames[-1][1]
    comp, trav = st["compositions"], st["traversal_steps"]
    p2 = [s["phase2_seconds"] for _, s, _ in frames]
    cpu = [a["cpu_seconds"] for a, _, _ in frames]
    wall = [a["wall_seconds"] for a, _, _ in frames]
    alpha_max = float(frames[-1][2][..., 3].max())
    hit = float((frames[-1][2][..., 3] > 0).mean())
    med = statistics.median
    out = {
        "device": rt.describe(), "compute_units": cu, "n": n, "size": size, "alpha": alpha, "repeats": repeats,
        "warmup": warmup, "view": [zenith, azimuth], "distance": distance,
        "brick_bytes": int(renderer.index.brick_density.nbytes + renderer.index.brick_gradient.nbytes),
        "compositions": comp, "traversal_steps": trav, "max_opacity": alpha_max, "pixels_hit": hit,
        "phase2_seconds": {"median": med(p2), "min": min(p2), "max": max(p2)},
        "frame_seconds": {"median": med(wall), "min": min(wall), "max": max(wall)},
        "cpu_seconds": {"median": med(cpu), "min": min(cpu), "max": max(cpu)},
        # The ceiling: compositions per Phase II wall second per compute unit (median frame).
        "compositions_per_second_per_core": comp / med(p2) / cu,
        "best_compositions_per_second_per_core": comp / min(p2) / cu,
        # Steal-free: per process CPU second over the whole render call (Phase I is tiny at k = 0).
        "compositions_per_cpu_second": comp / med(cpu),
        "loadavg": list(os.getloadavg()),
    }
    if "steal_seconds" in frames[0][0]:
        out["steal_seconds"] = med(a["steal_seconds"] for a, _, _ in frames)
        out["other_busy_seconds"] = med(a["other_busy_seconds"] for a, _, _ in frames)
    if "cpu_pressure_seconds" in frames[0][0]:
        out["cpu_pressure_share"] = med(a["cpu_pressure_seconds"] / a["wall_seconds"] for a, _, _ in frames)
    return out


def run_dense(threads=None, device=None, verbose=True, **kw):
    """threads None: probe in this process; else one worker process per thread count."""
    if not threads:
        r = probe(device=device, **kw)
        if verbose:
            print(summary_line(r), flush=True)
        return [r]
    out = []
    for n in threads:
        args = ["--threads", n] + (["--device", device] if device else [])
        for key, v in kw.items():
            args += [f"--{key}", v]
        r = run_worker("tilecast.bench.dense", args, n)
        if verbose:
            print(summary_line(r), flush=True)
        out.append(r)
    return out


def summary_line(r):
    return (f"dense {r['n']}³ {r['size']}² on {r['device']['platform_version'].split('  ')[0]}, {r['compute_units']} CU: "
            f"{r['compositions'] / 1e6:.1f} M compositions, Phase II {r['phase2_seconds']['median']:.3f} s -> "
            f"{r['compositions_per_second_per_core'] / 1e6:.1f} M/s per core "
            f"({r['compositions_per_cpu_second'] / 1e6:.1f} M per CPU second; traversal {r['traversal_steps']}, "
            f"max opacity {r['max_opacity']:.3f})")


def ceiling_ratio(view_records, ceiling, compute_units):
    """Real-render throughput over the ceiling, for bench/protocol.py records: (compositions +
    traversal steps) per Phase II second per compute unit, mean over views, / ceiling."""
    rates = [(v["counters"]["compositions"] + v["counters"]["traversal_steps"]) / v["phase2_seconds"]["median"]
             / compute_units for v in view_records]
    return sum(rates) / len(rates) / ceiling


def compare(devices, rounds=5, dataset="bonsai", render_size=512, distance="far", k=70, data=None, **kw):
    """Paired comparison of OpenCL builds in one process: every round renders, on each device in turn
    (order alternating), one dense-probe frame and the six paper views of `dataset` (None: dense
    only). One warm-up round. Per round and device: dense compositions per second per core (Phase II
    wall and per process CPU second), the dataset's fps (6 / summed frame seconds) and CPU seconds
    per frame, and the other processes' CPU seconds; medians over rounds and the median of per-round
    ratios to the first device (paired, so that drifting load from other jobs cancels)."""
    import tilecast as tc
    from tilecast.camera import Camera
    from .protocol import VIEWS
    from .scaling import load_volume
    kw = {**DEFAULTS, **kw}
    rts = [tc.clrt.Runtime(d) for d in devices]
    dvol, dtf = dense_volume(kw["n"]), dense_tf(kw["alpha"])
    dcam = Camera.paper_view(dvol, zenith=kw["zenith"], azimuth=kw["azimuth"], distance=kw["distance"],
                             width=kw["size"], height=kw["size"])
    dense_r = [tc.Renderer(dvol, k=0, ert=1.0, device=rt) for rt in rts]
    if dataset:
        vol = load_volume(dataset, data)
        real_r = [tc.Renderer(vol, k=k, device=rt) for rt in rts]
        tf = tc.default_transfer_function(real_r[0].index)
        cams = [Camera.paper_view(vol, zenith=z, azimuth=a, distance=distance, width=render_size, height=render_size)
                for z, a in VIEWS]
    per = [[] for _ in rts]
    for rnd in range(rounds + 1):
        order = list(range(len(rts))) if rnd % 2 == 0 else list(range(len(rts)))[::-1]
        for i in order:
            m = Meter().start()
            f = dense_r[i].render(dtf, dcam)
            acc = m.stop()
            cu = rts[i].compute_units
            rec = {"dense_per_core": f.stats["compositions"] / f.stats["phase2_seconds"] / cu,
                   "dense_per_cpu_second": f.stats["compositions"] / acc["cpu_seconds"],
                   "dense_other_busy": acc.get("other_busy_seconds", 0.0) / acc["wall_seconds"],
                   "dense_pressure": acc.get("cpu_pressure_seconds", 0.0) / acc["wall_seconds"]}
            if dataset:
                m = Meter().start()
                p2 = 0.0
                for cam in cams:
                    p2 += real_r[i].render(tf, cam).stats["phase2_seconds"]
                acc = m.stop()
                rec.update({"fps": len(cams) / acc["wall_seconds"], "cpu_seconds_per_frame": acc["cpu_seconds"] / len(cams),
                            "phase2_seconds_per_frame": p2 / len(cams),
                            "render_other_busy": acc.get("other_busy_seconds", 0.0) / acc["wall_seconds"],
                            "render_pressure": acc.get("cpu_pressure_seconds", 0.0) / acc["wall_seconds"]})
            if rnd:  # round 0 is the warm-up
                per[i].append(rec)
    med = statistics.median
    out = {"devices": [rt.describe() for rt in rts], "rounds": rounds, "dataset": dataset, "render_size": render_size,
           "distance": distance, "k": k, "dense": {key: kw[key] for key in ("n", "size", "alpha")},
           "loadavg": list(os.getloadavg()), "results": []}
    for i, rt in enumerate(rts):
        keys = per[i][0].keys()
        res = {"device": rt.describe(), "median": {key: med(r[key] for r in per[i]) for key in keys},
               "best": {"dense_per_core": max(r["dense_per_core"] for r in per[i])}}
        if dataset:
            res["best"]["fps"] = max(r["fps"] for r in per[i])
        res["ratio_to_first"] = {key: med(a[key] / b[key] for a, b in zip(per[i], per[0]))
                                 for key in keys if "other" not in key and "pressure" not in key}
        res["rounds"] = per[i]
        out["results"].append(res)
    return out


def compare_lines(c):
    lines = []
    for r in c["results"]:
        m, q = r["median"], r["ratio_to_first"]
        line = (f"{r['device']['platform_version'].split('  ')[0]} ({r['device']['compute_units']} CU): dense "
                f"{m['dense_per_core'] / 1e6:.1f} M/s per core (best {r['best']['dense_per_core'] / 1e6:.1f}), "
                f"{m['dense_per_cpu_second'] / 1e6:.1f} M per CPU s")
        if c["dataset"]:
            line += (f"; {c['dataset']} {c['render_size']}² {c['distance']} {m['fps']:.2f} fps (best {r['best']['fps']:.2f}), "
                     f"{m['cpu_seconds_per_frame']:.3f} CPU s/frame")
            if "phase2_seconds_per_frame" in m:
                line += f", Phase II {m['phase2_seconds_per_frame']:.3f} s/frame"
        line += "; ratios to first: " + ", ".join(f"{k} {v:.3f}" for k, v in q.items())
        line += f"; others' CPU s per wall s {m['dense_other_busy']:.2f}, CPU pressure {m['dense_pressure']:.0%}"
        lines.append(line)
    return lines


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.dense", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=integers(1, MAX_THREADS), default=None,
                   help="comma list of compute-unit counts, one worker process each")
    p.add_argument("--device", default=None)
    p.add_argument("--n", type=integer(*GENERATED_RANGE), default=DEFAULTS["n"],
                   help="volume side (default 64: fits in cache)")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=DEFAULTS["size"])
    p.add_argument("--alpha", type=number(0, 1, above=True), default=DEFAULTS["alpha"])
    p.add_argument("--repeats", type=integer(1), default=DEFAULTS["repeats"])
    p.add_argument("--warmup", type=integer(0), default=DEFAULTS["warmup"])
    p.add_argument("--compare", default=None,
                   help="';'-separated device specs to compare in one process, frames interleaved, e.g. 'PoCL 3.0;PoCL 3.1'")
    p.add_argument("--rounds", type=integer(1), default=5, help="rounds of --compare")
    p.add_argument("--dataset", default="bonsai", help="dataset --compare renders too (six far views; 'none' to skip)")
    p.add_argument("--render-size", type=integer(1, MAX_SIZE), default=512)
    p.add_argument("--out", default=None, help="write the JSON here")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    kw = {"n": args.n, "size": args.size, "alpha": args.alpha, "repeats": args.repeats, "warmup": args.warmup}
    if args.compare:
        devices = [d for d in args.compare.split(";") if d]
        ckw = dict(rounds=args.rounds, dataset=None if args.dataset == "none" else args.dataset,
                   render_size=args.render_size, **kw)
        if args.worker:
            (n,) = args.threads
            for d in devices:
                worker_runtime(d, n)  # checks the compute units of each
            write_result(args.result, compare(devices, **ckw))
            return 0
        res = []
        for n in (args.threads or [None]):
            if n is None:
                c = compare(devices, **ckw)
            else:
                wargs = ["--threads", n, "--compare", args.compare, "--rounds", args.rounds, "--dataset", args.dataset,
                         "--render-size", args.render_size] + sum(([f"--{key}", v] for key, v in kw.items()), [])
                c = run_worker("tilecast.bench.dense", wargs, n)
            print("\n".join(compare_lines(c)), flush=True)
            res.append(c)
    elif args.worker:
        (n,) = args.threads
        rt = worker_runtime(args.device, n)
        write_result(args.result, probe(runtime=rt, **kw))
        return 0
    else:
        res = run_dense(args.threads, args.device, **kw)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_result(out, res)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
