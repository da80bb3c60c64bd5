"""Instructions the render kernel executes for one frame, counted by valgrind's callgrind: a figure
that does not move with the machine's load, for A/B of kernel changes on a shared machine where
paired timings swing by ±10 %. Each version renders the same frame in a worker process under
valgrind, once to build the kernel, then again with callgrind's instrumentation on and one thread,
counting only inside PoCL's work-group function of the render kernel.

    python -m tilecast.bench.instructions KERNELS [KERNELS ...] --size 256 --distance far \\
        [--view 45,12] [--lanes 8] [--k 70] [--json out.json]

Instructions are not time: a gather counts as one. Use them beside kernel_ab's paired times.
Needs valgrind (Debian: apt-get install valgrind) and PoCL's CPU device.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tilecast.options import LANE_CHOICES, MAX_K

from .kernel_ab import COUNTER_KEYS, check_json_path, write_json
from .run import MAX_SIZE, integer, view_angles

# PoCL's name for the function that runs one work-group of the kernel `render`.
WORKGROUP_FUNCTION = "_pocl_kernel_render_workgroup"

_WORKER = r"""
import json, sys
cfg = json.loads(sys.argv[1])
import tilecast as tc
from tilecast.bench.datasets import load_dataset
from tilecast.clrt import Runtime
vol = load_dataset(cfg["dataset"], cfg["data"])
cam = tc.Camera.paper_view(vol, zenith=cfg["view"][0], azimuth=cfg["view"][1], distance=cfg["distance"],
                           width=cfg["size"], height=cfg["size"])
r = tc.Renderer(vol, k=cfg["k"], lanes=cfg["lanes"], device=Runtime(None, kernels=cfg["kernels"]))
tf = tc.auto_transfer_function(r.index, "boundary")
r.render(tf, cam)                 # builds the kernel, not counted
print("ready", flush=True)
sys.stdin.readline()              # the parent has turned callgrind's instrumentation on
f = r.render(tf, cam)
print(json.dumps({"steps": sum(int(f.stats[k]) for k in %r)}), flush=True)
""" % (COUNTER_KEYS,)


class InstructionsError(Exception):
    pass


def count(kernels, cfg):
    """Instructions and steps of one frame of cfg's scene with the kernels folder `kernels`: the
    worker runs under callgrind with instrumentation off (start-up at a fraction of the cost), renders
    once, and the frame after that is counted."""
    cfg = dict(cfg, kernels=str(kernels))
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT="1")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--toggle-collect={WORKGROUP_FUNCTION}",
               f"--callgrind-out-file={out}", sys.executable, "-c", _WORKER, json.dumps(cfg)]
        with subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) as w:
            if w.stdout.readline().strip() != "ready":
                w.kill()
                raise InstructionsError(f"the worker for {kernels} failed: {w.stderr.read().strip()[-2000:]}")
            subprocess.run(["callgrind_control", "--instr=on", str(w.pid)], check=True, capture_output=True)
            w.stdin.write("\n")
            w.stdin.flush()
            result, err = w.communicate()
        if w.returncode != 0:
            raise InstructionsError(f"the worker for {kernels} failed: {err.strip()[-2000:]}")
        steps = json.loads(result.strip().splitlines()[-1])["steps"]
        match = re.search(r"^(?:summary|totals):\s*(\d+)", out.read_text(), re.M)
    instructions = int(match.group(1)) if match else 0
    if instructions == 0:
        raise InstructionsError(f"no instructions counted in {WORKGROUP_FUNCTION}: is the device PoCL's CPU device?")
    return {"kernels": str(kernels), "instructions": instructions, "steps": steps,
            "instructions_per_step": instructions / steps if steps else None}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.instructions", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kernels", nargs="+", help="kernels folders; the first is the baseline")
    p.add_argument("--dataset", default="bonsai", help="a dataset of --data (default bonsai)")
    p.add_argument("--data", help="folder of NAME.json volumes (default as tilecast bench)")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=256)
    p.add_argument("--distance", choices=("far", "close"), default="far")
    p.add_argument("--view", type=view_angles, default=(45.0, 12.0), help="zenith,azimuth (default 45,12)")
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=8)
    p.add_argument("--json", help="write the result here as well")
    a = p.parse_args(argv)
    check_json_path(p, a.json)
    for v in a.kernels:
        if not (Path(v) / "render.cl").is_file():
            p.error(f"no render.cl in {v}")
    if shutil.which("valgrind") is None or shutil.which("callgrind_control") is None:
        p.error("valgrind is not installed (Debian: apt-get install valgrind)")
    from .datasets import data_dir
    folder = data_dir(a.data)
    if folder is None:
        p.error("no dataset folder: give --data or set TILECAST_DATA")
    cfg = {"dataset": a.dataset, "data": str(folder), "size": a.size, "distance": a.distance,
           "view": list(a.view), "k": a.k, "lanes": a.lanes}
    try:
        versions = [count(Path(v).resolve(), cfg) for v in a.kernels]
    except InstructionsError as e:
        print(f"instructions: {e}", file=sys.stderr)
        return 2
    base = versions[0]["instructions"]
    print(f"{a.dataset} {a.size}² {a.distance}, view {a.view[0]:g},{a.view[1]:g}, k {a.k}, lanes {a.lanes}")
    print("| kernels | instructions | steps | per step | ratio |")
    print("|---|---|---|---|---|")
    for v in versions:
        per = f"{v['instructions_per_step']:.1f}" if v["instructions_per_step"] else "-"
        print(f"| {v['kernels']} | {v['instructions'] / 1e6:.1f} M | {v['steps'] / 1e6:.2f} M | {per} | "
              f"{v['instructions'] / base:.3f} |")
    return write_json(a.json, dict(cfg, versions=versions), "instructions")


if __name__ == "__main__":
    sys.exit(main())
