"""Distributed rendering (tilecast.distributed) per frame: render, compositing and transfer time,
bytes sent and memory per rank, 1 rank against N ranks, in interleaved rounds.

    python -m tilecast.bench.mpi [--datasets bonsai,rmi] [--rmi PATH.json] [--sizes 512,1024]
                                 [--ranks 1,2] [--rounds 3] [--out docs/bench/mpi]

Each round starts one `mpiexec -n N python -m tilecast.bench.mpi --worker ...` per rank count in
turn (so the ratios compare runs of the same minute), and each worker renders every size and view
once untimed, then once timed. A rank's PoCL gets cores / N threads (POCL_MAX_PTHREAD_COUNT), so
N ranks share the machine's cores as one rank does. Bricks' indexes are cached in the bench's own
cache folder (the first round builds them; its preprocessing time is reported apart), a temporary
one removed at the end unless TILECAST_BENCH_MPI_CACHE names one to keep. `--model` (which needs the
rmi dataset) adds the node model of docs/distributed.md; `--skip-runs --model` recomputes it from
OUT.json and a kept cache. Memory per
rank is the peak resident set (VmHWM) at the end of the worker; bonsai's gzip file is decompressed
to a .raw first, so that every rank maps the file and reads only its brick.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tilecast.options import LANE_CHOICES, MAX_K

from .run import MAX_SIZE, MAX_THREADS, integer, integers

VIEWS = (("far", 45.0, 102.0), ("close", 45.0, 102.0), ("far", 75.0, 12.0))


def _status_bytes(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    return None


def worker(spec):
    """Under mpiexec: render spec's sizes and views, write rank 0's records to spec["out"]."""
    from mpi4py import MPI
    import tilecast as tc
    from tilecast.distributed import DistributedRenderer
    comm = MPI.COMM_WORLD
    base_rss = _status_bytes("VmRSS")            # Python, numpy, pyopencl, mpi4py: before any brick
    t = time.perf_counter()
    dr = DistributedRenderer(spec["volume"], comm=comm, k=spec["k"], lanes=spec["lanes"])
    setup = time.perf_counter() - t
    tf = dr.default_transfer_function()
    records = []
    for size in spec["sizes"]:
        for distance, zen, azi in VIEWS:
            cam = tc.Camera.paper_view(dr.extent_xyz, zen, azi, distance, size, size)
            dr.render(tf, cam)                               # untimed: kernel build, first touch
            comm.Barrier()
            frame = dr.render(tf, cam)
            if frame is not None:
                s = frame.stats
                records.append({"size": size, "distance": distance, "view": [zen, azi],
                                "frame_seconds": s["frame_seconds"], "render_seconds": s["render_seconds"],
                                "composite_seconds": s["composite_seconds"], "transfer_seconds": s["transfer_seconds"],
                                "compositions": s["compositions"], "order": s["visibility_order"],
                                "ranks": [{k: r[k] for k in ("render_seconds", "phase1_seconds", "phase2_seconds",
                                                             "composite_seconds", "transfer_seconds",
                                                             "gather_seconds", "bytes_sent", "compositions")}
                                          for r in s["ranks"]]})
    mem = comm.gather({"rank": dr.rank, "base_rss_bytes": base_rss, "peak_rss_bytes": _status_bytes("VmHWM"), "rss_bytes": _status_bytes("VmRSS"),
                       "brick_zyx": None if dr.brick.empty else [list(dr.brick.data_lo), list(dr.brick.data_hi)],
                       "read_seconds": dr.timings["read_seconds"], "index_seconds": dr.timings["index_seconds"],
                       "from_cache": bool(dr.renderer.index.from_cache) if dr.renderer else None}, root=0)
    if dr.rank == 0:
        Path(spec["out"]).write_text(json.dumps({"ranks": dr.size, "setup_seconds": setup, "memory": mem,
                                                 "frames": records, "shape_zyx": list(dr.shape)}))


def _run(n, spec, env, timeout=3000):
    mpiexec = Path(sys.executable).parent / "mpiexec"
    cmd = [str(mpiexec if mpiexec.exists() else "mpiexec"), "--oversubscribe", "-n", str(n), sys.executable, "-m",
           "tilecast.bench.mpi", "--worker", json.dumps(spec)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise SystemExit(f"mpiexec -n {n} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return json.loads(Path(spec["out"]).read_text())


def _volume_file(name, rmi, folder):
    if name == "rmi":
        return str(rmi)
    from tilecast.bench.datasets import data_dir, load_dataset
    vol = load_dataset(name, data_dir())
    raw, path = folder / f"{name}.raw", folder / f"{name}.json"
    if not path.exists():
        np.asarray(vol.data).tofile(raw)
        path.write_text(json.dumps({"shape_zyx": list(vol.shape), "dtype": str(vol.dtype),
                                    "spacing_zyx": list(vol.spacing), "data_file": raw.name}))
    return str(path)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.mpi", description=__doc__.split("\n\n")[0])
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--datasets", default="bonsai,rmi")
    p.add_argument("--rmi", default="/tmp/rmi/rmi_1024x1024x1024.json",
                   help="the RMI-like volume (python -m tilecast.bench.rmi --shape 1024,1024,1024 --out DIR)")
    p.add_argument("--sizes", type=integers(1, MAX_SIZE), default=[512, 1024])
    p.add_argument("--ranks", type=integers(1, MAX_THREADS), default=[1, 2])
    p.add_argument("--rounds", type=integer(1), default=3)
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=8)
    p.add_argument("--out", default="docs/bench/mpi")
    p.add_argument("--model", action="store_true",
                   help="after the runs, (re)compute the model from OUT.json and the RMI bricks' 1-rank cache")
    p.add_argument("--skip-runs", action="store_true", help="with --model: take the runs from OUT.json")
    args = p.parse_args(argv)
    if args.worker:
        return worker(json.loads(args.worker))
    if args.skip_runs:
        result = json.loads(Path(args.out).with_suffix(".json").read_text())
        return _write_model(result, args)

    cores = os.cpu_count() or 1
    folder = Path(tempfile.mkdtemp(prefix="tilecast-bench-mpi-"))      # removed at the end
    cache = Path(os.environ.get("TILECAST_BENCH_MPI_CACHE", folder / "cache"))
    ranks, sizes = args.ranks, args.sizes
    result = {"command": "python -m tilecast.bench.mpi " + " ".join(argv if argv is not None else sys.argv[1:]),
              "cpu": _cpu(), "cores": cores, "rounds": args.rounds, "k": args.k, "lanes": args.lanes,
              "datasets": {}}
    for name in args.datasets.split(","):
        path = _volume_file(name, args.rmi, folder)
        runs = {n: [] for n in ranks}
        for rnd in range(args.rounds + 1):                   # round 0 builds and caches the bricks' indexes
            for n in (ranks if rnd % 2 else ranks[::-1]):
                env = dict(os.environ, TILECAST_CACHE_DIR=str(cache / f"{name}-n{n}"), TILECAST_PROBE="0",
                           OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                           POCL_MAX_PTHREAD_COUNT=str(max(1, cores // n)))
                spec = {"volume": path, "sizes": sizes, "k": args.k, "lanes": args.lanes,
                        "out": str(folder / f"{name}-n{n}-r{rnd}.json")}
                t = time.perf_counter()
                rec = _run(n, spec, env)
                rec["wall_seconds"] = time.perf_counter() - t
                runs[n].append(rec)
                print(f"{name} n={n} round {rnd}: {rec['wall_seconds']:.1f} s", file=sys.stderr, flush=True)
        result["datasets"][name] = {"volume": path, "shape_zyx": runs[ranks[0]][0]["shape_zyx"],
                                    "runs": {str(n): r for n, r in runs.items()}}
    result["cache"] = str(cache)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    out.with_suffix(".md").write_text(report(result))
    print(report(result))
    try:
        if args.model:
            _write_model(result, args)
    finally:
        import shutil                        # the volume copies, and the caches unless kept elsewhere
        shutil.rmtree(folder, ignore_errors=True)


def _write_model(result, args):
    cache = Path(result.get("cache", os.environ.get("TILECAST_BENCH_MPI_CACHE", ""))) / "rmi-n1"
    result["model_inputs"] = inputs = model_inputs(result, result["datasets"]["rmi"]["volume"], cache)
    result["model"] = rows = model(inputs)
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    text = report(result) + "\n" + model_report(inputs, rows)
    out.with_suffix(".md").write_text(text)
    print(model_report(inputs, rows))


def _cpu():
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _median(values):
    return statistics.median(values) if values else float("nan")


def report(result):
    """Markdown: per dataset, size and view, medians over the timed rounds of each rank count."""
    lines = ["# Distributed rendering: 1 rank against N ranks", "",
             f"`{result['command']}` on {result['cpu']} ({result['cores']} cores), k = {result['k']}, "
             f"lanes {result['lanes']}, {result['rounds']} interleaved rounds (medians; round 0, which builds the "
             f"bricks' indexes, left out). Times in ms per frame; render = the slowest rank's brick (Phase I + II), "
             f"compositing = the slowest rank's `over` work, transfer = its time in MPI send/receive (waiting "
             f"included) plus the gather; ratio = frame time of 1 rank / N ranks per round, median.", "",
             "| dataset | size | view | ranks | frame | render | compositing | transfer | MB sent / rank (max) | "
             "compositions | ratio 1/N |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    mem_lines = ["", "Memory: the peak resident set of each rank (VmHWM, MiB) and, in brackets, its growth over the "
                 "process before the brick was read (imports, MPI): the brick, its index, the PoCL runtime and "
                 "the frame buffers.", "",
                 "| dataset | ranks | peak memory per rank, MiB (growth) | brick vertices (z, y, x) | read + index s (round 0) |",
                 "|---|---|---|---|---|"]
    for name, d in result["datasets"].items():
        runs = {int(n): r for n, r in d["runs"].items()}
        base = min(runs)
        for n, rs in sorted(runs.items()):
            first = rs[0]
            mem = first["memory"] if len(rs) < 2 else rs[-1]["memory"]
            shapes = ["-" if m["brick_zyx"] is None else "×".join(str(b - a) for a, b in zip(*m["brick_zyx"]))
                      for m in mem]
            peaks = ", ".join(f"{m['peak_rss_bytes'] / 2**20:.0f} ({(m['peak_rss_bytes'] - m['base_rss_bytes']) / 2**20:.0f})"
                              for m in mem)
            mem_lines.append(f"| {name} | {n} | {peaks} | "
                             f"{', '.join(shapes)} | {max(m['read_seconds'] + m['index_seconds'] for m in first['memory']):.1f} |")
        n_frames = len(runs[base][0]["frames"])
        for i in range(n_frames):
            f0 = runs[base][0]["frames"][i]
            for n, rs in sorted(runs.items()):
                timed = [r["frames"][i] for r in rs[1:]] or [rs[0]["frames"][i]]
                ratio = [b["frames"][i]["frame_seconds"] / r["frames"][i]["frame_seconds"]
                         for b, r in zip(runs[base][1:], rs[1:])]
                med = lambda key: _median([t[key] for t in timed]) * 1e3
                sent = max(max(r["bytes_sent"] for r in t["ranks"]) for t in timed) / 1e6
                lines.append(f"| {name} | {f0['size']}² | {f0['distance']} {f0['view'][0]:g}/{f0['view'][1]:g} | {n} | "
                             f"{med('frame_seconds'):.0f} | {med('render_seconds'):.0f} | {med('composite_seconds'):.1f} | "
                             f"{med('transfer_seconds'):.1f} | {sent:.2f} | {timed[0]['compositions']} | "
                             f"{_median(ratio):.2f} |")
    return "\n".join(lines + mem_lines) + "\n"


# ------------------------------------------------------------------ the model (docs/distributed.md)

# tilecast's own frame times for the 7.5 GiB RMI-like volume at 1024² on one machine (2-vCPU Xeon,
# docs/bench/large-rmi_1920x2048x2048.json), and the paper's on one 8-core machine.
T1_TILECAST_2CORES = {"far": 1.25, "close": 2.81}
T1_PAPER_8CORES = {"far": 1 / 1.26, "close": 1 / 0.98}
NODE_CORES = 8
# Assumed interconnect (EDR InfiniBand class), not measured here.
NET_BYTES_PER_S, NET_LATENCY_S = 10e9, 2e-6
BYTES_PER_PIXEL = 16                      # float32 RGBA partial images
KD_BRICKS_PER_AXIS = {8: (2, 2, 2), 16: (2, 2, 4), 64: (4, 4, 4)}


def model_inputs(result, rmi_path, cache_dir, nodes=(8, 16, 64)):
    """What the model takes from the measurements: early termination's extra work at 2 ranks and
    its bound (the compositions without termination), the structural load imbalance of kd bricks
    (non-constant subcubes per brick, max / mean, from the 1-rank index) and `over`'s cost per pixel."""
    import tilecast as tc
    from tilecast.distributed import decompose
    os.environ["TILECAST_CACHE_DIR"] = str(cache_dir)
    vol = tc.load(rmi_path)
    idx = tc.build_index(vol)
    busy = idx.brick_of >= 0
    imbalance = {}
    for n in (2,) + tuple(nodes):
        bricks, _ = decompose(vol.shape, n)
        work = np.array([busy[tuple(slice(a // idx.subcube, -(-h // idx.subcube))
                                    for a, h in zip(b.lo, b.hi))].sum() for b in bricks], np.float64)
        imbalance[n] = float(work.max() / work.mean())
    runs = result["datasets"]["rmi"]["runs"]
    one, two = runs["1"][1:], runs["2"][1:]
    views = []
    for i, f in enumerate(one[0]["frames"]):
        if f["size"] != 512:
            continue
        extra = _median([b["frames"][i]["compositions"] / a["frames"][i]["compositions"] for a, b in zip(one, two)])
        cam = tc.Camera.paper_view(vol, f["view"][0], f["view"][1], f["distance"], f["size"], f["size"])
        counts = {}
        for ert in (0.99, 1.0):
            r = tc.Renderer(vol, k=result["k"], lanes=result["lanes"], ert=ert)
            counts[ert] = r.render(tc.default_transfer_function(r.index), cam).stats["compositions"]
        views.append({"distance": f["distance"], "view": f["view"], "ert_extra_2": extra,
                      "no_ert": counts[1.0] / counts[0.99]})
    per_px = []
    for name in result["datasets"]:
        for rec in result["datasets"][name]["runs"]["2"][1:]:
            for f in rec["frames"]:
                r0, r1 = f["ranks"]
                for me, other in ((r0, r1), (r1, r0)):
                    if other["bytes_sent"] > (1 << 18):
                        per_px.append(me["composite_seconds"] / (other["bytes_sent"] / BYTES_PER_PIXEL))
    return {"imbalance": imbalance, "ert": views, "over_seconds_per_pixel": _median(per_px)}


def model(inputs, size=1024, nodes=(8, 16, 64)):
    """Rows (base, distance, nodes, render s, compositing s, fps) of the written model."""
    rows = []
    pixels = size * size
    for base, t1s in (("tilecast", {d: t * 2 / NODE_CORES for d, t in T1_TILECAST_2CORES.items()}),
                      ("paper", T1_PAPER_8CORES)):
        for distance, t1 in t1s.items():
            ert = [v for v in inputs["ert"] if v["distance"] == distance]
            for n in nodes:
                crossings = sum(b - 1 for b in KD_BRICKS_PER_AXIS[n])
                f_ert = _median([1 + (v["no_ert"] - 1) * (1 - (1 - (v["ert_extra_2"] - 1) / (v["no_ert"] - 1))
                                                          ** crossings) for v in ert])
                render = t1 * f_ert * inputs["imbalance"][n] / n
                share = 1 - 1 / n
                comp = (pixels * share * inputs["over_seconds_per_pixel"]
                        + pixels * share * BYTES_PER_PIXEL / NET_BYTES_PER_S + np.log2(n) * NET_LATENCY_S
                        + pixels * share * BYTES_PER_PIXEL / NET_BYTES_PER_S)          # swap rounds + gather
                rows.append({"base": base, "distance": distance, "nodes": n, "t1": t1, "f_ert": f_ert,
                             "imbalance": inputs["imbalance"][n], "render_seconds": render,
                             "composite_seconds": comp, "fps": 1 / (render + comp)})
    return rows


def model_report(inputs, rows):
    lines = ["## Model: the 7.5 GiB RMI-like volume at 1024² on 8, 16 and 64 nodes of 8 cores", "",
             f"`over` costs {inputs['over_seconds_per_pixel'] * 1e9:.0f} ns per pixel here (numpy); structural "
             "imbalance of the kd bricks (non-constant subcubes per brick, max / mean, RMI-like 1024³): "
             + ", ".join(f"{n} bricks {v:.2f}" for n, v in inputs["imbalance"].items()) + ". Early termination "
             "at 2 ranks (summed compositions / 1 rank) and without it (ert = 1 / ert = 0.99), 512²: "
             + "; ".join(f"{v['distance']} {v['view'][0]:g}/{v['view'][1]:g}: {v['ert_extra_2']:.2f}, {v['no_ert']:.2f}"
                         for v in inputs["ert"]) + ".", "",
             "| base (one node, whole volume) | view | nodes | T1 s | ERT factor | imbalance | render s | "
             "compositing + gather s | fps |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['base']} | {r['distance']} | {r['nodes']} | {r['t1']:.3f} | {r['f_ert']:.2f} | "
                     f"{r['imbalance']:.2f} | {r['render_seconds']:.3f} | {r['composite_seconds']:.3f} | {r['fps']:.1f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
