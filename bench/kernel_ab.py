"""Two or more versions of the kernels in one run: the same frames rendered by each, interleaved
view by view and the order reversed every other round, so that the machine's drift hits all of them
alike. Prints, per version, the median Phase II seconds per view, cycles per step (the frame's
compositions and traversal steps) and the median and range of its paired per-round ratio to the
first version, and whether its images and counters equal the first version's.

    python -m tilecast.bench.kernel_ab KERNELS_A KERNELS_B [...] --dataset bonsai --size 512 \\
        --distance far --rounds 5 [--threads 1] [--json out.json]
    python -m tilecast.bench.kernel_ab tree:/tmp/e64 kernels --size 1024    # against an old checkout

A version is a kernels folder (a full kernels/ tree: render.cl and its headers), rendered in this
process, or ``tree:DIR``, a whole checkout (its own hostpy/ and kernels/, e.g. a ``git worktree``
of an older commit, whose host code may not match today's kernels), rendered in a worker process
run on that checkout's code, which answers one round at a time. --threads sets
POCL_MAX_PTHREAD_COUNT (1 gives steadier ratios on a shared machine). Cycles per step take the
CPU clock from /proc/cpuinfo (or --ghz) times the threads.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tilecast.options import LANE_CHOICES, MAX_K

from .run import MAX_SIZE, MAX_THREADS, integer, number

COUNTER_KEYS = ("compositions_k", "traversal_k", "compositions_beyond", "traversal_beyond")

# Run by a tree: version on that checkout's code; only API that older checkouts have too.
_WORKER = r"""
import json, sys
import numpy as np
tree, cfg = sys.argv[1], json.loads(sys.argv[2])
sys.path[:0] = [tree + "/hostpy", tree]
import tilecast as tc
from bench.datasets import load_dataset
vol = load_dataset(cfg["dataset"], cfg["data"])
cams = [tc.Camera.paper_view(vol, zenith=z, azimuth=az, distance=cfg["distance"], width=cfg["size"],
                             height=cfg["size"]) for z, az in cfg["views"]]
r = tc.Renderer(vol, k=cfg["k"], device=cfg["device"], **({"lanes": cfg["lanes"]} if cfg["lanes"] else {}))
tf = tc.auto_transfer_function(r.index, "boundary")
r.render(tf, cams[0])
print(json.dumps({"ready": True, "lanes": getattr(r, "lanes", None)}), flush=True)
for line in sys.stdin:
    frames = [r.render(tf, c) for c in cams]
    out = {"seconds": sum(f.stats["phase2_seconds"] for f in frames)}
    if line.strip():            # a file to keep the images and counters in
        np.save(line.strip(), np.stack([f.rgba for f in frames]))
        out["counters"] = [{k: int(f.stats[k]) for k in %r} for f in frames]
    print(json.dumps(out), flush=True)
""" % (COUNTER_KEYS,)


class _Local:
    """A kernels folder rendered in this process."""

    def __init__(self, kernels, volume, cameras, k, device, tf, lanes=None):
        import tilecast as tc
        from tilecast.clrt import Runtime
        self.r = tc.Renderer(volume, k=k, device=Runtime(device, kernels=kernels), lanes=lanes)
        self.cameras, self.tf = cameras, tf
        self.lanes = self.r.lanes

    def round(self, keep):
        frames = [self.r.render(self.tf(self.r), c) for c in self.cameras]
        secs = sum(f.stats["phase2_seconds"] for f in frames)
        if not keep:
            return secs, None
        return secs, ([f.rgba for f in frames], [{k: int(f.stats[k]) for k in COUNTER_KEYS} for f in frames])


class _Tree:
    """A checkout rendered by a worker process on its own code."""

    def __init__(self, tree, cfg, tmp):
        env = dict(os.environ, PYTHONPATH="")
        self.p = subprocess.Popen([sys.executable, "-c", _WORKER, str(Path(tree).resolve()), json.dumps(cfg)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        self.tmp = tmp
        self.lanes = self._answer().get("lanes")

    def _answer(self):
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError("the tree: worker stopped (its error is above)")
        return json.loads(line)

    def round(self, keep):
        path = os.path.join(self.tmp, f"w{id(self)}.npy") if keep else ""
        self.p.stdin.write(path + "\n")
        self.p.stdin.flush()
        a = self._answer()
        if not keep:
            return a["seconds"], None
        import numpy as np
        return a["seconds"], (list(np.load(path)), a["counters"])

    def close(self):
        self.p.stdin.close()
        self.p.wait()


def cpu_ghz():
    """The first CPU's clock from /proc/cpuinfo, GHz (None if not there)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("cpu MHz"):
                    return float(line.split(":")[1]) / 1000.0
    except (OSError, ValueError):
        pass
    return None


def compare(versions, volume, cameras, rounds, tf=None, k=70, device=None, worker_cfg=None, threads=None,
            ghz=None, lanes=None):
    """Paired rounds over versions (kernels folders, or 'tree:DIR'; the first is the baseline); tf
    None: the volume's automatic TF, as tilecast bench uses. worker_cfg: what a tree: worker needs to
    load the same scene (dataset, data, size, distance, views). lanes None: each version's own
    choice (the probe's, or an old checkout's default). Returns a JSON-able dict."""
    import numpy as np
    import tilecast as tc

    tfs = []                                        # (index, its automatic TF)

    def tf_of(r):                                   # the automatic TF, once per index
        if tf is not None:
            return tf
        for index, auto in tfs:
            if index is r.index:
                return auto
        tfs.append((r.index, tc.auto_transfer_function(r.index, "boundary")))
        return tfs[-1][1]

    with tempfile.TemporaryDirectory() as tmp:
        runners = []
        try:
            for v in versions:
                v = str(v)
                if v.startswith("tree:"):
                    if worker_cfg is None:
                        raise ValueError("a tree: version needs worker_cfg (the scene by name)")
                    runners.append(_Tree(v[5:], dict(worker_cfg, k=k, device=device, lanes=lanes), tmp))
                else:
                    loc = _Local(v, volume, cameras, k, device, tf_of, lanes)
                    loc.r.render(tf_of(loc.r), cameras[0])          # build and warm up
                    runners.append(loc)
            seconds = [[0.0] * len(runners) for _ in range(rounds)]
            first = [None] * len(runners)                # round 0: images and counters per view
            for rnd in range(rounds):
                order = range(len(runners)) if rnd % 2 == 0 else reversed(range(len(runners)))
                for j in order:
                    seconds[rnd][j], kept = runners[j].round(rnd == 0)
                    if rnd == 0:
                        first[j] = kept
        finally:
            for run in runners:
                if isinstance(run, _Tree):
                    run.close()
    steps = sum(c[key] for c in first[0][1] for key in COUNTER_KEYS) / len(cameras)
    ghz = ghz or cpu_ghz()
    out = []
    for j, v in enumerate(versions):
        ratios = [seconds[r][j] / seconds[r][0] for r in range(rounds)]
        same_counts = first[j][1] == first[0][1]
        max_diff = max(float(np.abs(a - b).max()) for a, b in zip(first[j][0], first[0][0]))
        per_view = statistics.median(s[j] for s in seconds) / len(cameras)
        cycles = per_view * (threads or 1) * ghz * 1e9 / steps if ghz and threads and steps else None
        out.append({"kernels": str(v), "lanes": runners[j].lanes, "phase2_seconds_per_view": per_view,
                    "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
                    "cycles_per_step": cycles, "counters_equal": same_counts, "max_abs_image_difference": max_diff})
    return {"rounds": rounds, "views": len(cameras), "k": k, "steps_per_view": steps, "threads": threads,
            "ghz": ghz, "versions": out}


def check_json_path(p, path):
    """A --json path that cannot be written is an argparse error, before any rendering."""
    from tilecast.atomic import check_output_path
    from tilecast.errors import TilecastError
    if path is not None:
        try:
            check_output_path(path)
        except TilecastError as e:
            p.error(f"argument --json: cannot write {path}: {e}")


def write_json(path, result, tool):
    """The run's result as JSON at path (none if path is None), written whole or not at all. Returns
    the exit status: 2 with a message naming the file if it cannot be written."""
    from tilecast.atomic import atomic_write
    from tilecast.errors import TilecastError
    if path is None:
        return 0
    try:
        atomic_write(path, lambda f: f.write(json.dumps(result, indent=1).encode()))
    except TilecastError as e:
        print(f"{tool}: {e}", file=sys.stderr)
        return 2
    return 0


def add_scene_arguments(p):
    """The scene options that kernel_ab and ablate share."""
    p.add_argument("--dataset", default="bonsai", help="a dataset of --data (default bonsai)")
    p.add_argument("--data", help="folder of NAME.json volumes (default as tilecast bench)")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=512)
    p.add_argument("--distance", choices=("far", "close"), default="far")
    p.add_argument("--rounds", type=integer(1), default=5)
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--threads", type=integer(1, MAX_THREADS),
                   help="POCL_MAX_PTHREAD_COUNT for this run (default: the CPUs)")


def load_scene(a, p):
    """The volume and the six paper views of parsed scene options a (argparse errors through p),
    and what a tree: worker needs to load the same scene."""
    import tilecast as tc
    from .datasets import data_dir, load_dataset
    from .protocol import VIEWS
    folder = data_dir(a.data)
    if folder is None:
        p.error("no dataset folder: give --data or set TILECAST_DATA")
    vol = load_dataset(a.dataset, folder)
    cams = [tc.Camera.paper_view(vol, zenith=z, azimuth=az, distance=a.distance, width=a.size, height=a.size)
            for z, az in VIEWS]
    cfg = {"dataset": a.dataset, "data": str(folder), "size": a.size, "distance": a.distance,
           "views": [list(v) for v in VIEWS]}
    return vol, cams, cfg


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.kernel_ab", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kernels", nargs="+", help="kernels folders or tree:DIR checkouts; the first is the baseline")
    add_scene_arguments(p)
    p.add_argument("--ghz", type=number(0, above=True),
                   help="CPU clock for cycles per step (default: /proc/cpuinfo)")
    p.add_argument("--device")
    p.add_argument("--lanes", type=int, choices=LANE_CHOICES,
                   help="the same lanes for every version (default: each one's own choice)")
    p.add_argument("--json", help="write the result here as well")
    a = p.parse_args(argv)
    if len(a.kernels) < 2:
        p.error("give at least two kernels folders")
    check_json_path(p, a.json)
    for v in a.kernels:
        folder = Path(v[5:]) / "kernels" if v.startswith("tree:") else Path(v)
        if not (folder / "render.cl").is_file():
            p.error(f"no render.cl in {folder}")
    if a.threads:
        os.environ["POCL_MAX_PTHREAD_COUNT"] = str(a.threads)   # before the first platform query
    from tilecast.errors import TilecastError
    try:
        vol, cams, cfg = load_scene(a, p)
        res = compare(a.kernels, vol, cams, a.rounds, k=a.k, device=a.device, worker_cfg=cfg,
                      threads=a.threads or os.cpu_count(), ghz=a.ghz, lanes=a.lanes)
    except TilecastError as e:
        print(f"kernel_ab: {e}", file=sys.stderr)
        return 2
    res.update(dataset=a.dataset, size=a.size, distance=a.distance)
    for v in res["versions"]:
        cyc = f", {v['cycles_per_step']:.1f} cycles/step" if v["cycles_per_step"] else ""
        print(f"{v['kernels']} (lanes {v['lanes']}): Phase II {v['phase2_seconds_per_view']:.4f} s/view{cyc}, "
              f"paired ratio {v['ratio_median']:.3f} [{v['ratio_min']:.3f}, {v['ratio_max']:.3f}], counters equal "
              f"{v['counters_equal']}, max |image difference| {v['max_abs_image_difference']:.2e}")
    return write_json(a.json, res, "kernel_ab")


if __name__ == "__main__":
    sys.exit(main())
