"""Table V of Wang & JaJa: frames per second on 1..p compute units, and scalability
fps(p) / (p * fps(1)).

PoCL fixes its compute-unit count (and its thread pool) when it first enumerates platforms, from
POCL_MAX_PTHREAD_COUNT, so every thread count runs in its own process:

    python -m tilecast.bench.scaling --dataset bonsai --sizes 512 --distances far,close --threads 1,2

runs `python -m tilecast.bench.scaling --worker ...` once per thread count with that variable set;
the worker refuses to measure unless the device reports exactly that many compute units.

Besides wall time, each frame's process CPU time (user + system of all threads, os.times) is
recorded, and, from /proc/stat, the machine's stolen time (hypervisor) and the CPU time of other
processes over the measurement, and from /proc/pressure/cpu the share of wall time in which some
runnable task waited for a CPU (PSI 'some'; near 0 on a quiet machine): on a shared 2-vCPU guest the wall-time scalability alone cannot
tell a poor parallel algorithm from a busy host. `cpu_efficiency` = CPU seconds per frame at 1
thread / CPU seconds per frame at p threads is the steal-free counterpart (1.0 = no work inflation);
Phase II scalability leaves out Phase I, which runs on one host thread (numpy).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ENV_VAR = "POCL_MAX_PTHREAD_COUNT"


# ---------------------------------------------------------------------------------------------
# Machine-level accounting (Linux /proc); None elsewhere.

def proc_stat():
    """Aggregate CPU times of the machine from /proc/stat, in seconds: busy (user..softirq, no
    guest double count), idle (idle + iowait), steal. None where unavailable."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    v = [int(x) for x in fields[1:]] + [0] * 10
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = v[:8]
    return {"busy": (user + nice + system + irq + softirq) / hz, "idle": (idle + iowait) / hz, "steal": steal / hz}


def cpu_pressure_seconds():
    """Machine-wide PSI 'some' CPU stall time so far (seconds some runnable task waited for a CPU);
    None without /proc/pressure (Linux >= 4.20 with PSI)."""
    try:
        with open("/proc/pressure/cpu") as f:
            for line in f:
                if line.startswith("some"):
                    return int(line.rsplit("total=", 1)[1]) / 1e6
    except (OSError, ValueError, IndexError):
        pass
    return None


def cpu_seconds():
    """Process CPU time (user + system, all threads) so far."""
    t = os.times()
    return t.user + t.system


class Meter:
    """Wall, process CPU, machine busy, steal between start() and stop()."""

    def start(self):
        self.t0, self.c0, self.s0, self.p0 = time.perf_counter(), cpu_seconds(), proc_stat(), cpu_pressure_seconds()
        return self

    def stop(self):
        wall, cpu = time.perf_counter() - self.t0, cpu_seconds() - self.c0
        out = {"wall_seconds": wall, "cpu_seconds": cpu, "utilization": cpu / wall if wall > 0 else 0.0}
        s1 = proc_stat()
        if self.s0 and s1:
            busy = s1["busy"] - self.s0["busy"]
            out["steal_seconds"] = s1["steal"] - self.s0["steal"]
            # /proc/stat ticks at 1/HZ: small negative values are rounding, not time.
            out["other_busy_seconds"] = max(busy - cpu, 0.0)
            out["machine_idle_seconds"] = s1["idle"] - self.s0["idle"]
        p1 = cpu_pressure_seconds()
        if self.p0 is not None and p1 is not None:
            out["cpu_pressure_seconds"] = p1 - self.p0
        return out


def _median(values):
    from statistics import median
    return median(values)


def _summary(values):
    values = list(values)
    return {"median": _median(values), "min": min(values), "max": max(values), "n": len(values)}


# ---------------------------------------------------------------------------------------------
# Subprocess plumbing (also used by bench/dense.py)

# numpy's OpenBLAS starts one worker thread per CPU at import and lets it spin after every BLAS call
# (Phase I's camera projection is a matrix-vector product): about 0.06 CPU s per 512² frame on a
# second CPU, free at 1 compute unit and taken from a PoCL thread at 2. Workers run with one BLAS
# thread unless the caller's environment says otherwise.
BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_env(threads, extra_env=None):
    env = dict(os.environ)
    for key, value in BLAS_ENV.items():
        env.setdefault(key, value)
    env[ENV_VAR] = str(int(threads))
    env.update(extra_env or {})
    return env


def run_worker(module, args, threads, timeout=None, extra_env=None):
    """Run `python -m module --worker <args>` with POCL_MAX_PTHREAD_COUNT=threads (and one BLAS
    thread, see BLAS_ENV); returns the JSON the worker wrote to a temporary --result file. Raises
    RuntimeError with its stderr on failure."""
    import tempfile
    env = worker_env(threads, extra_env)
    fd, result = tempfile.mkstemp(prefix="tilecast-worker-", suffix=".json")
    os.close(fd)
    try:
        cmd = [sys.executable, "-m", module, "--worker", "--result", result] + [str(a) for a in args]
        proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed with status {proc.returncode} "
                               f"({ENV_VAR}={threads}):\n{proc.stderr[-4000:]}")
        if proc.stderr.strip():
            sys.stderr.write(proc.stderr)
        with open(result) as f:
            return json.load(f)
    finally:
        Path(result).unlink(missing_ok=True)


def worker_runtime(device, threads):
    """The Runtime a worker measures on, after checking that PoCL took the thread count."""
    import tilecast as tc
    if os.environ.get(ENV_VAR) != str(threads):
        raise SystemExit(f"worker: {ENV_VAR} is {os.environ.get(ENV_VAR)!r}, expected {threads} "
                         "(it must be set before the process enumerates OpenCL platforms)")
    rt = tc.clrt.Runtime(device)
    if rt.compute_units != threads:
        raise SystemExit(f"worker: device {rt.describe()} reports {rt.compute_units} compute units with "
                         f"{ENV_VAR}={threads}; this OpenCL driver does not honour the variable")
    return rt


def write_result(path, obj):
    from tilecast.atomic import atomic_write
    atomic_write(path, lambda f: f.write(json.dumps(obj, indent=1).encode()))


# ---------------------------------------------------------------------------------------------
# Worker: one thread count, every (size, distance), the six paper views

def load_volume(dataset, data=None):
    from . import datasets
    if datasets.is_generated_name(dataset):
        gen = getattr(datasets, "generated", None) or getattr(datasets, "generated_sphere_shells")
        return gen(int(dataset[6:]))
    folder = datasets.data_dir(data)
    if folder is None:
        raise SystemExit(f"no data folder for {dataset!r} (give --data or set TILECAST_DATA)")
    return datasets.load_dataset(dataset, folder)


def measure_frames(renderer, tf, cam, repeats, warmup):
    """Frames of one camera: wall, process CPU and machine accounting per frame, counters of the last."""
    for _ in range(warmup):
        renderer.render(tf, cam)
    frames = []
    for _ in range(repeats):
        m = Meter().start()
        f = renderer.render(tf, cam)
        rec = m.stop()
        rec["phase1_seconds"], rec["phase2_seconds"] = f.stats["phase1_seconds"], f.stats["phase2_seconds"]
        frames.append((rec, f.stats))
    return frames


def worker(args):
    import tilecast as tc
    from tilecast.camera import Camera
    from .protocol import VIEWS
    rt = worker_runtime(args.device, args.threads)
    vol = load_volume(args.dataset, args.data)
    renderer = tc.Renderer(vol, k=args.k, device=rt, cache=True)
    tf = tc.default_transfer_function(renderer.index)
    runs = []
    for size in args.sizes:
        for dist in args.distances:
            views = []
            for view in VIEWS:
                cam = Camera.paper_view(vol, zenith=view[0], azimuth=view[1], distance=dist, width=size, height=size)
                frames = measure_frames(renderer, tf, cam, args.repeats, args.warmup)
                st = frames[-1][1]
                rec = {"view": list(view)}
                for key in ("wall_seconds", "cpu_seconds", "utilization", "phase1_seconds", "phase2_seconds",
                            "steal_seconds", "other_busy_seconds", "cpu_pressure_seconds"):
                    if key in frames[0][0]:
                        rec[key] = _summary(fr[key] for fr, _ in frames)
                rec["counters"] = {k: st[k] for k in ("compositions", "traversal_steps", "beyond_k_share", "tasks")}
                rec["per_group_tasks"] = st["per_group"]["tasks"]
                views.append(rec)
            mean = lambda key: sum(v[key]["median"] for v in views) / len(views)
            run = {"size": size, "distance": dist, "views": views,
                   "frame_seconds": mean("wall_seconds"), "cpu_seconds_per_frame": mean("cpu_seconds"),
                   "phase1_seconds": mean("phase1_seconds"), "phase2_seconds": mean("phase2_seconds"),
                   "fps": 1.0 / mean("wall_seconds"),
                   "utilization": mean("cpu_seconds") / mean("wall_seconds")}
            if "steal_seconds" in views[0]:
                run["steal_seconds_per_frame"] = mean("steal_seconds")
                run["other_busy_seconds_per_frame"] = mean("other_busy_seconds")
            if "cpu_pressure_seconds" in views[0]:
                run["cpu_pressure_share"] = mean("cpu_pressure_seconds") / mean("wall_seconds")
            runs.append(run)
    return {"threads": args.threads, "device": rt.describe(), "dataset": vol.name, "k": args.k,
            "env": {key: os.environ.get(key) for key in (ENV_VAR, *BLAS_ENV)},
            "repeats": args.repeats, "warmup": args.warmup, "loadavg": list(os.getloadavg()), "runs": runs}


# ---------------------------------------------------------------------------------------------
# Driver

def scalability(per_threads):
    """Rows of Table V's last line for every (size, distance) and thread count p above the smallest
    (normally 1): fps(p) / (p fps(1)) from the merged (median) fps, the median of the per-round
    (paired) ratios, and the CPU-time counterpart cpu_efficiency."""
    by_n = {r["threads"]: {(x["size"], x["distance"]): x for x in r["runs"]} for r in per_threads}
    ns = sorted(by_n)
    base, top = ns[0], ns[-1]
    rows = []
    for key, b in by_n[base].items():
        for n in ns[1:]:
            if key not in by_n[n]:
                continue
            t = by_n[n][key]
            paired = [fp * base / (n * fb) for fp, fb in zip(t["fps_rounds"], b["fps_rounds"])]
            rows.append({"size": key[0], "distance": key[1], "threads": n, "base_threads": base,
                         "fps_base": b["fps"], "fps": t["fps"],
                         "speedup": t["fps"] / b["fps"],
                         "scalability": t["fps"] * base / (n * b["fps"]),
                         "scalability_paired": _median(paired), "scalability_rounds": paired,
                         "cpu_efficiency": b["cpu_seconds_per_frame"] / t["cpu_seconds_per_frame"],
                         # Phase II alone (the parallel part; Phase I runs on one host thread)
                         "phase2_scalability": b["phase2_seconds"] * base / (n * t["phase2_seconds"]),
                         "phase1_share": t["phase1_seconds"] / t["frame_seconds"],
                         "top": n == top})
    return rows


_MERGED = ("fps", "frame_seconds", "cpu_seconds_per_frame", "phase1_seconds", "phase2_seconds", "utilization",
           "steal_seconds_per_frame", "other_busy_seconds_per_frame", "cpu_pressure_share")


def merge_rounds(results):
    """One thread count's worker results over rounds -> one record whose runs hold the median of
    each figure over rounds, the per-round fps and CPU pressure, and the views of the round with
    the least CPU pressure (the quietest); the raw rounds are kept under 'rounds'."""
    first = results[0]
    runs = []
    for j, run in enumerate(first["runs"]):
        rs = [r["runs"][j] for r in results]
        merged = {"size": run["size"], "distance": run["distance"]}
        for key in _MERGED:
            if all(key in x for x in rs):
                merged[key] = _median([x[key] for x in rs])
        merged["fps_rounds"] = [x["fps"] for x in rs]
        merged["cpu_seconds_rounds"] = [x["cpu_seconds_per_frame"] for x in rs]
        if all("cpu_pressure_share" in x for x in rs):
            merged["pressure_rounds"] = [x["cpu_pressure_share"] for x in rs]
        quiet = min(rs, key=lambda x: x.get("cpu_pressure_share", 0.0))
        merged["views"] = quiet["views"]
        runs.append(merged)
    out = {key: first[key] for key in ("threads", "device", "dataset", "k", "repeats", "warmup", "env") if key in first}
    out["runs"] = runs
    out["rounds"] = [{"loadavg": r["loadavg"], "runs": [{k: v for k, v in x.items() if k != "views"} for x in r["runs"]]}
                     for r in results]
    return out


def run_scaling(dataset, threads, sizes=(512,), distances=("far", "close"), k=70, repeats=3, warmup=1,
                device=None, data=None, rounds=1, verbose=True):
    """Measure every thread count in its own worker process, `rounds` times (thread order
    alternating between rounds, so drifting load from other jobs hits every count alike); returns
    the Table V JSON object."""
    raw = {n: [] for n in threads}
    t0 = time.perf_counter()
    for rnd in range(rounds):
        for n in (threads if rnd % 2 == 0 else threads[::-1]):
            args = ["--dataset", dataset, "--threads", n, "--sizes", ",".join(map(str, sizes)),
                    "--distances", ",".join(distances), "--k", k, "--repeats", repeats, "--warmup", warmup]
            if device:
                args += ["--device", device]
            if data:
                args += ["--data", data]
            r = run_worker("tilecast.bench.scaling", args, n)
            raw[n].append(r)
            if verbose:
                for run in r["runs"]:
                    extra = (f", steal {run['steal_seconds_per_frame']:.3f} s/frame, others {run['other_busy_seconds_per_frame']:.3f} s/frame"
                             if "steal_seconds_per_frame" in run else "")
                    extra += f", CPU pressure {run['cpu_pressure_share']:.0%}" if "cpu_pressure_share" in run else ""
                    print(f"{r['dataset']} {run['size']}² {run['distance']} {n} CU (round {rnd + 1}/{rounds}): "
                          f"{run['fps']:.2f} fps, CPU {run['cpu_seconds_per_frame']:.3f} s/frame "
                          f"(utilization {run['utilization']:.2f}){extra} [{time.perf_counter() - t0:.0f} s]", flush=True)
    per = [merge_rounds(raw[n]) for n in threads]
    return {"dataset": per[0]["dataset"], "k": k, "repeats": repeats, "warmup": warmup, "rounds": rounds,
            "device": per[0]["device"], "cpu_count": os.cpu_count(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"), "threads": list(threads),
            "per_threads": per, "scalability": scalability(per) if len(per) > 1 else []}


def markdown(result):
    """Table V: fps per thread count (rows) and (size, distance) (columns), scalability at the top."""
    cols = [(r["size"], r["distance"]) for r in result["per_threads"][0]["runs"]]
    head = ["compute units"] + [f"{s}² {d}" for s, d in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["per_threads"]:
        by = {(x["size"], x["distance"]): x for x in r["runs"]}
        lines.append("| " + " | ".join([str(r["threads"])] + [f"{by[c]['fps']:.2f}" if c in by else "" for c in cols]) + " |")
    top = {(x["size"], x["distance"]): x for x in result["scalability"] if x["top"]}
    if top:
        lines.append("| scalability | " + " | ".join(f"{top[c]['scalability']:.1%}" if c in top else "" for c in cols) + " |")
        lines.append("| CPU-time efficiency | " + " | ".join(f"{top[c]['cpu_efficiency']:.1%}" if c in top else "" for c in cols) + " |")
        lines.append("| Phase II scalability | " + " | ".join(f"{top[c]['phase2_scalability']:.1%}" if c in top else "" for c in cols) + " |")
        lines.append(f"| Phase I share of the frame at {max(result['threads'])} CU | "
                     + " | ".join(f"{top[c]['phase1_share']:.0%}" if c in top else "" for c in cols) + " |")
        if result.get("rounds", 1) > 1:
            lines.append("| scalability, median of paired rounds | " + " | ".join(
                f"{top[c]['scalability_paired']:.1%}" if c in top else "" for c in cols) + " |")
    by_threads = [{(x["size"], x["distance"]): x for x in r["runs"]} for r in result["per_threads"]]
    lines.append(f"| CPU s / wall s at {'/'.join(str(r['threads']) for r in result['per_threads'])} CU | "
                 + " | ".join("/".join(f"{b[c]['utilization']:.2f}" for b in by_threads if c in b) for c in cols) + " |")
    if all("cpu_pressure_share" in b[c] for b in by_threads for c in cols if c in b):
        lines.append(f"| CPU pressure (PSI some) at {'/'.join(str(r['threads']) for r in result['per_threads'])} CU | "
                     + " | ".join("/".join(f"{b[c]['cpu_pressure_share']:.0%}" for b in by_threads if c in b) for c in cols) + " |")
    d = result["device"]
    rounds = result.get("rounds", 1)
    return (f"Table V: {result['dataset']}, k = {result['k']}, six paper views; fps = 1 / (mean over views of the median "
            f"frame time over {result['repeats']} repeats after {result['warmup']} warm-up)"
            + (f", median over {rounds} rounds" if rounds > 1 else "") + f"; {d['platform_version']}.\n\n"
            + "\n".join(lines) + "\n")


def parse_args(argv):
    from tilecast.options import MAX_K
    from .run import MAX_SIZE, MAX_THREADS, distance_list, integer, integers
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.scaling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="bonsai", help="a ../shared/data name, or shellsN for a generated N^3 volume")
    p.add_argument("--data", default=None)
    p.add_argument("--threads", type=integers(1, MAX_THREADS), default=None,
                   help="comma list of compute-unit counts (default 1..os.cpu_count()); one integer with --worker")
    p.add_argument("--sizes", type=integers(1, MAX_SIZE), default=[512])
    p.add_argument("--distances", type=distance_list, default=["far", "close"])
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--repeats", type=integer(1), default=3)
    p.add_argument("--warmup", type=integer(0), default=1)
    p.add_argument("--rounds", type=integer(1), default=1,
                   help="repeat the whole thread sweep, order alternating (noisy machines)")
    p.add_argument("--device", default=None, help="device spec as tilecast's --device (e.g. 'PoCL 3.1')")
    p.add_argument("--out", default=None, help="write the JSON here (default: print the Markdown only)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.worker:
        (args.threads,) = args.threads
        write_result(args.result, worker(args))
        return 0
    threads = args.threads or list(range(1, (os.cpu_count() or 1) + 1))
    if max(threads) > (os.cpu_count() or 1):
        print(f"note: {max(threads)} threads on {os.cpu_count()} CPUs oversubscribes the machine", file=sys.stderr)
    result = run_scaling(args.dataset, threads, args.sizes, args.distances,
                         args.k, args.repeats, args.warmup, args.device, args.data, rounds=args.rounds)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_result(out, result)
        print(f"wrote {out}")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
