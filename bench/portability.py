"""Phase II per OpenCL CPU runtime and vector-lanes variant, in one process, interleaved, and what
the variant probe (tilecast.variants) chooses on each runtime against the best variant measured.

    python -m tilecast.bench.portability --dataset bonsai --size 512 --distance far --rounds 5 \\
        [--runtimes pocl,intel] [--kernels DIR] [--out docs/bench/portability]

Runtimes: ``pocl`` (PoCL's wheel, tilecast's default device), ``pocl-debian`` (Debian's
pocl-opencl-icd), ``intel`` (Intel's OpenCL CPU runtime from PyPI, registered in this process
through clrt.register_icd before the first platform query). Every (runtime, lanes) renderer
renders the same views; a round renders all of them in turn, the order reversed every other round,
so the machine's drift hits all alike; per pair the median over rounds of the summed Phase II
seconds, divided by the views. The first round's images are compared with the first pair's (all
must be bit-identical). Then the probe runs afresh on each runtime (force=True), and its choice is
set against the best measured variant. Writes OUT.json and OUT.md.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from tilecast.options import LANE_CHOICES, MAX_K

from .protocol import VIEWS
from .run import MAX_SIZE, choice_list, integer

RUNTIMES = {"pocl": None, "pocl-debian": "+debian", "intel": "Intel(R) OpenCL"}
TARGET = 1.25          # the bound: the probe's choice within 1.25x of the best variant


def measure(runtimes, volume, cameras, rounds, lanes_choices, kernels=None, k=70):
    import numpy as np
    import tilecast as tc
    from tilecast import clrt, variants

    rts = {name: clrt.Runtime(RUNTIMES[name], kernels=kernels) for name in runtimes}
    pairs = [(name, lanes) for name in runtimes for lanes in lanes_choices]
    renderers = {pair: tc.Renderer(volume, k=k, device=rts[pair[0]], lanes=pair[1]) for pair in pairs}
    tf = tc.default_transfer_function(renderers[pairs[0]].index)
    warm = {}
    for pair in pairs:
        t = time.perf_counter()
        renderers[pair].render(tf, cameras[0])
        warm[pair] = time.perf_counter() - t
    seconds = {pair: [] for pair in pairs}
    images = {}
    for rnd in range(rounds):
        for pair in (pairs if rnd % 2 == 0 else pairs[::-1]):
            total = 0.0
            for i, cam in enumerate(cameras):
                f = renderers[pair].render(tf, cam)
                total += f.stats["phase2_seconds"]
                if rnd == 0:
                    images[pair, i] = f.rgba.copy()
            seconds[pair].append(total)
        print(f"round {rnd + 1}/{rounds}: " + ", ".join(f"{n} L{l} {seconds[n, l][-1] / len(cameras):.3f}"
                                                      for n, l in pairs), flush=True)
    base = pairs[0]
    identical = {f"{n} lanes {l}": all(np.array_equal(images[(n, l), i], images[base, i]) for i in range(len(cameras)))
                 for n, l in pairs}
    probes = {}
    for name in runtimes:
        rec = variants.choose(rts[name], force=True)
        probes[name] = {key: rec[key] for key in ("lanes", "table", "rounds", "seconds", "created")}
    rows = []
    for name in runtimes:
        med = {l: statistics.median(seconds[name, l]) / len(cameras) for l in lanes_choices}
        best = min(med.values())
        for l in lanes_choices:
            rows.append({"runtime": name, "lanes": l, "phase2_seconds_per_view": med[l],
                         "per_round": [s / len(cameras) for s in seconds[name, l]], "ratio_to_best": med[l] / best,
                         "warmup_seconds": warm[name, l], "probe_choice": probes[name]["lanes"] == l})
    return {"runtimes": {name: rts[name].describe() for name in runtimes}, "rows": rows, "probes": probes,
            "bit_identical_to_first": identical, "rounds": rounds, "views": len(cameras), "k": k,
            "kernels": str(rts[runtimes[0]].kernel_dir), "kernel_hash": variants.kernel_hash(rts[runtimes[0]].kernel_dir),
            "cpu": variants.cpu_info(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}


def verdicts(result):
    """Per runtime: the probe's choice, the best measured lanes, their ratio, within TARGET?"""
    out = {}
    for name in result["runtimes"]:
        rows = [r for r in result["rows"] if r["runtime"] == name]
        best = min(rows, key=lambda r: r["phase2_seconds_per_view"])
        chosen = next(r for r in rows if r["lanes"] == result["probes"][name]["lanes"])
        out[name] = {"probe_lanes": chosen["lanes"], "best_lanes": best["lanes"], "ratio": chosen["ratio_to_best"],
                     "within_target": chosen["ratio_to_best"] <= TARGET}
    return out


def markdown(result, command=""):
    cpu = result["cpu"]
    isa = ", ".join(f for f in ("avx2", "avx512f") if cpu.get(f)) or "no AVX2"
    lines = [f"# Phase II per OpenCL runtime and lanes variant ({result['started']})", "",
             f"CPU: {cpu.get('model')} (family {cpu.get('family')} model {cpu.get('model_number')}; {isa}; "
             f"{cpu.get('cpus')} logical CPUs). Kernels: {result['kernels']} (sources {result['kernel_hash']}). "
             f"{result['views']} views, k = {result['k']}, {result['rounds']} interleaved rounds (order reversed "
             "every other round), medians over rounds of Phase II seconds per view. The machine is shared: "
             "single ratios are noisy.", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += ["| runtime | platform | driver | lanes | Phase II s / view | vs runtime's best | vs PoCL's best | "
              "probe's choice |", "|" + "---|" * 8]
    pocl_best = min((r["phase2_seconds_per_view"] for r in result["rows"] if r["runtime"] == "pocl"), default=None)
    for r in result["rows"]:
        d = result["runtimes"][r["runtime"]]
        vs_pocl = f"{r['phase2_seconds_per_view'] / pocl_best:.2f}×" if pocl_best else ""
        lines.append(f"| {r['runtime']} | {d['platform_version'].split('  ')[0]} | {d['driver']} | {r['lanes']} | "
                     f"{r['phase2_seconds_per_view']:.4f} | {r['ratio_to_best']:.2f}× | {vs_pocl} | "
                     f"{'chosen' if r['probe_choice'] else ''} |")
    lines += ["", "Images: " + ", ".join(f"{k} {'bit-identical' if v else 'DIFFERENT'}"
                                          for k, v in result["bit_identical_to_first"].items())
              + " (each against the first row's, view by view).", ""]
    for name, v in verdicts(result).items():
        p = result["probes"][name]
        table = ", ".join(f"lanes {row['lanes']} {row['phase2_seconds_median']:.4f} s" for row in p["table"])
        lines.append(f"- {name}: the probe ({p['rounds']} rounds, {p['seconds']:.1f} s; {table}) chose lanes "
                     f"{v['probe_lanes']}, the best here is lanes {v['best_lanes']}: {v['ratio']:.2f}× the best, "
                     f"{'within' if v['within_target'] else 'NOT within'} {TARGET}×.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.portability", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="bonsai")
    p.add_argument("--data", help="folder of NAME.json volumes (default as tilecast bench)")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=512)
    p.add_argument("--distance", choices=("far", "close"), default="far")
    p.add_argument("--views", type=integer(1, len(VIEWS)), default=6, help="the first N of the six paper views")
    p.add_argument("--rounds", type=integer(1), default=5)
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--runtimes", default="pocl,intel", help=f"comma list of {', '.join(RUNTIMES)}")
    p.add_argument("--lanes", type=choice_list(LANE_CHOICES), default=[1, 8, 16])
    p.add_argument("--kernels", help="kernels folder (default: the installed kernels)")
    p.add_argument("--out", default="bench/results/portability", help="writes OUT.json and OUT.md")
    a = p.parse_args(argv)
    runtimes = [r for r in a.runtimes.split(",") if r]
    unknown = set(runtimes) - set(RUNTIMES)
    if unknown or not runtimes:
        p.error(f"unknown runtimes {sorted(unknown)}; known: {', '.join(RUNTIMES)}")
    from tilecast import clrt
    from tilecast.errors import TilecastError
    try:
        if "intel" in runtimes:
            clrt.register_icd("intel")                   # before anything lists platforms
        import tilecast as tc
        from .datasets import data_dir, load_dataset
        folder = data_dir(a.data)
        if folder is None:
            p.error("no dataset folder: give --data or set TILECAST_DATA")
        vol = load_dataset(a.dataset, folder)
        cams = [tc.Camera.paper_view(vol, zenith=z, azimuth=az, distance=a.distance, width=a.size, height=a.size)
                for z, az in VIEWS[:a.views]]
        res = measure(runtimes, vol, cams, a.rounds, a.lanes, kernels=a.kernels, k=a.k)
    except TilecastError as e:
        print(f"portability: {e}", file=sys.stderr)
        return 2
    res.update(dataset=a.dataset, size=a.size, distance=a.distance)
    command = "python -m tilecast.bench.portability " + " ".join(sys.argv[1:] if argv is None else argv)
    res["command"] = command
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from tilecast.atomic import atomic_write
    atomic_write(out.with_suffix(".json"), lambda f: f.write(json.dumps(res, indent=1).encode()))
    md = markdown(res, command)
    atomic_write(out.with_suffix(".md"), lambda f: f.write(md.encode()))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
