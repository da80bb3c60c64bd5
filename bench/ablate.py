"""Where Phase II's time goes: the kernels against copies with one part taken out, in one paired
kernel_ab run. Each ablation is an edit of a copy of the installed kernels; its image is wrong on
purpose, and only its time says something: 1 - its paired ratio is the share of Phase II the part
took (on a scene where early termination is rare, so that the steps stay the same).

    python -m tilecast.bench.ablate --size 512 --distance far --rounds 5 [--json out.json]

  no-gathers      each corner-pair gather reads lane 0's dword for every lane (one load, no gather)
  no-compositing  the composite step ends after the TF index: no table reads, no colour sums
  walk-only       the composite step ends after the leaf-mask test: what is left is the traversal
                  (lists, subcube grid, run-on bookkeeping), the lane cells and the leaf test

Fails (exit 2) if the kernels no longer hold the text an edit replaces.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from tilecast.options import LANE_CHOICES

from .kernel_ab import add_scene_arguments, check_json_path, write_json

_GATHER = "#define GATHER8(p, off) __builtin_ia32_gatherd_d256((int8)0, (const int*)(ulong)(p), (off), (int8)(-1), 1)"
_BROADCAST = "#define GATHER8(p, off) ((int8)(*(const __global int*)((const __global char*)(p) + (off).s0)))"
_STEP_END = "// The list walk's hooks"


def _end_step_at(anchor, live_value):
    """An edit that ends integrate_step at `anchor`, counting the lanes as the step would; lane 0 of
    live_value goes into the colour so that the compiler keeps the work that computes it."""
    def edit(text):
        a, b = text.index(anchor), text.index(_STEP_END)
        return text[:a] + (f"    acc->cr += (float)LANE0({live_value}) * 1e-9f;\n"
                           "    acc->comp += LANE_COUNT(live);\n"
                           "    acc->trav += LANE_COUNT(in_range & ~live);\n"
                           "    return 0;\n}\n\n") + text[b:]
    return edit


# name: (file, the text that must be there, the edit)
ABLATIONS = {
    "no-gathers": ("simd.h", _GATHER, lambda t: t.replace(_GATHER, _BROADCAST)),
    "no-compositing": ("integrate_composite.h", "    if (!SHADING && live == ALL_LANES) {",
                       _end_step_at("    if (!SHADING && live == ALL_LANES) {", "entry.v")),
    "walk-only": ("integrate_composite.h", "    // The corner pairs stay for shading",
                  _end_step_at("    // The corner pairs stay for shading", "c.o")),
}


class AblationError(Exception):
    pass


def make_ablations(kernels, out_dir, names=tuple(ABLATIONS)):
    """Copies of the kernels folder under out_dir, one per ablation; returns {name: folder}."""
    folders = {}
    for name in names:
        file, anchor, edit = ABLATIONS[name]
        folder = Path(out_dir) / name
        shutil.copytree(kernels, folder)
        path = folder / file
        text = path.read_text()
        if anchor not in text or _STEP_END not in (folder / "integrate_composite.h").read_text():
            raise AblationError(f"ablation {name}: {file} no longer holds {anchor.strip()!r}; update bench/ablate.py")
        path.write_text(edit(text))
        folders[name] = folder
    return folders


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.ablate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_arguments(p)
    p.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=8,
                   help="lanes for every version (default 8: the gathers are x86 vector code)")
    p.add_argument("--json", help="write the result here as well")
    a = p.parse_args(argv)
    check_json_path(p, a.json)
    if a.threads:
        os.environ["POCL_MAX_PTHREAD_COUNT"] = str(a.threads)
    from tilecast.clrt import kernel_dir
    from tilecast.errors import TilecastError

    from .kernel_ab import compare, load_scene
    with tempfile.TemporaryDirectory() as tmp:
        try:
            folders = make_ablations(kernel_dir(), tmp)
            vol, cams, _ = load_scene(a, p)
            res = compare([kernel_dir(), *folders.values()], vol, cams, a.rounds, k=a.k,
                          threads=a.threads or os.cpu_count(), lanes=a.lanes)
        except (AblationError, TilecastError) as e:
            print(f"ablate: {e}", file=sys.stderr)
            return 2
    for v, name in zip(res["versions"], ("kernels", *folders)):
        v["kernels"] = name
    res.update(dataset=a.dataset, size=a.size, distance=a.distance)
    print(f"{a.dataset} {a.size}² {a.distance}, {a.rounds} rounds, lanes {a.lanes}")
    print("| version | s / view | cycles / step | paired ratio [min, max] | share of the part taken out |")
    print("|---|---|---|---|---|")
    for v in res["versions"]:
        cyc = f"{v['cycles_per_step']:.1f}" if v["cycles_per_step"] else "-"
        share = "-" if v["kernels"] == "kernels" else f"{1 - v['ratio_median']:.0%}"
        print(f"| {v['kernels']} | {v['phase2_seconds_per_view']:.4f} | {cyc} | {v['ratio_median']:.3f} "
              f"[{v['ratio_min']:.3f}, {v['ratio_max']:.3f}] | {share} |")
    return write_json(a.json, res, "ablate")


if __name__ == "__main__":
    sys.exit(main())
