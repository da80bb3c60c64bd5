"""Per-TF classification time (what every TF edit and every warm start pays before Phase I), for
volumes given on the command line, with their automatic TF:

    python -m tilecast.bench.classify VOL.json [VOL.json ...] [--repeats 3] [--out DIR]

Beside Classification it times the per-leaf pass as it was before 3dd1cce (TransferFunction.classify
of every finest octree node of every brick, in float), interleaved in one process, and checks that
both give the same leaf masks. Writes classify.json and classify.md to --out (default: print only)."""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

import tilecast as tc
from tilecast.atomic import atomic_write
from tilecast.classification import Classification
from tilecast.transfer import TRANSPARENT
from tilecast.variants import cpu_info

from .run import integer


def direct_leaf_masks(index, tf):
    """Leaf bits of every brick by TransferFunction.classify on octree_nodes (the former pass)."""
    dtable, depth = tf.discrimination_table(0.0), len(index.octree_density) - 1
    bits = np.left_shift(np.uint64(1), np.arange(8 ** depth, dtype=np.uint64))
    out = [np.zeros(0, np.uint64)]
    for start in range(0, index.n_bricks, 1 << 16):
        leaves = index.octree_nodes(depth, start, start + (1 << 16))
        cls = tf.classify(leaves[..., 0], leaves[..., 1], leaves[..., 2], leaves[..., 3], dtable)
        out.append(((cls != TRANSPARENT).astype(np.uint64) * bits).sum(axis=1, dtype=np.uint64))
    return np.concatenate(out)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.classify", description=__doc__.split("\n\n")[0])
    p.add_argument("volumes", nargs="+")
    p.add_argument("--repeats", type=integer(1), default=3)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rows = []
    for path in args.volumes:
        vol = tc.load(path)
        index = tc.preprocess.build_index(vol)
        tf = tc.default_transfer_function(index)
        now, before = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            cls = Classification(index, tf)
            now.append(time.perf_counter() - t)
            t = time.perf_counter()
            masks = direct_leaf_masks(index, tf)
            before.append(time.perf_counter() - t)
        rows.append({"volume": vol.name, "bricks": index.n_bricks, "classification_s": statistics.median(now),
                     "former_leaf_pass_s": statistics.median(before),
                     "masks_equal": bool(np.array_equal(cls.subcube_mask[index.brick_subcube], masks))})
    cpu = cpu_info()
    isa = "AVX-512" if cpu.get("avx512f") else "AVX2" if cpu.get("avx2") else "no AVX2"
    md = [f"Classification per TF (automatic TF), medians of {args.repeats}, interleaved; CPU: {cpu.get('model')} "
          f"(family {cpu.get('family')} model {cpu.get('model_number')}, {isa}, {cpu.get('cpus')} CPUs)", "",
          "| volume | bricks | Classification s | former leaf pass alone s | leaf masks equal |", "|---|---|---|---|---|"]
    md += [f"| {r['volume']} | {r['bricks']} | {r['classification_s']:.2f} | {r['former_leaf_pass_s']:.2f} | "
           f"{r['masks_equal']} |" for r in rows]
    print("\n".join(md))
    if args.out:
        out = Path(args.out)
        atomic_write(out / "classify.json", lambda f: f.write(json.dumps({"cpu": cpu, "rows": rows}, indent=1).encode()))
        atomic_write(out / "classify.md", lambda f: f.write(("\n".join(md) + "\n").encode()))
    return 0 if all(r["masks_equal"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
