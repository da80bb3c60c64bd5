"""Large volumes (issue 4, the paper's RMI case): preprocessing time, peak resident memory, index
size and render times at the paper's six far and close views, for one volume file.

    python -m tilecast.bench.large VOLUME.json [--size 1024] [--repeats 2] [--out DIR]

Run it once per volume in a fresh process: peak memory is the process's ru_maxrss, which only grows,
and it is reported after each stage (load, preprocessing, first frame, all frames) as a multiple of
the voxel data's size. The volume is memory-mapped (tilecast.io.load maps uncompressed data of
256 MiB or more) and the index is built without the on-disk cache, so the figure is the build's.
Make the volumes with `python -m tilecast.bench.rmi --shape 1024,1024,1024 --out DIR` and
`--shape 1920,2048,2048`.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import tilecast as tc
from tilecast.atomic import atomic_write
from tilecast.bench.protocol import VIEWS, measure_views, mean_over_views
from tilecast.bench.run import MAX_SIZE, integer
from tilecast.options import MAX_K
from tilecast.render import Renderer
from tilecast.transfer import auto_transfer_function


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024      # Linux reports KiB


def run(path, size=1024, repeats=2, k=70, distances=("far", "close"), views=VIEWS, progress=None):
    record = {"volume": str(path), "size": size, "repeats": repeats, "k": k}
    t = time.perf_counter()
    vol = tc.load(path)
    record.update(load_seconds=time.perf_counter() - t, shape_zyx=list(vol.shape), dtype=str(vol.dtype),
                  data_bytes=int(vol.data.nbytes), mapped=hasattr(vol.data, "_mmap"))
    stages = {"load": peak_rss_bytes()}
    t = time.perf_counter()
    renderer = Renderer(vol, k=k, cache=False, progress=progress)
    record["preprocess_seconds"] = time.perf_counter() - t
    stages["preprocess"] = peak_rss_bytes()
    idx = renderer.index
    record["index"] = idx.sizes() | {"bricks": idx.n_bricks, "subcubes": int(idx.brick_of.size),
                                     "constant_subcubes": int((idx.brick_of < 0).sum())}
    tf = auto_transfer_function(idx, "boundary")
    renderer._kernel()
    record["views"] = {}
    for distance in distances:
        recs = measure_views(renderer, tf, vol, distance, size, k, repeats=repeats, warmup=1, views=views)
        stages[f"render_{distance}"] = peak_rss_bytes()
        record["views"][distance] = {
            "frame_seconds": mean_over_views(recs, ("frame_seconds", "median")),
            "phase1_seconds": mean_over_views(recs, ("phase1_seconds", "median")),
            "phase2_seconds": mean_over_views(recs, ("phase2_seconds", "median")),
            "per_view": recs}
    record["peak_rss_bytes"] = stages
    record["peak_rss_over_data"] = {s: b / record["data_bytes"] for s, b in stages.items()}
    return record


def table(records):
    rows = ["| volume | data | preprocessing | peak memory (× data) | index: BONO + octrees | bricks "
            "| constant subcubes | far 1024² s/frame (fps) | close 1024² s/frame (fps) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        ix = r["index"]
        peak = max(r["peak_rss_bytes"].values())
        cells = [Path(r["volume"]).stem, f"{'×'.join(str(v) for v in r['shape_zyx'][::-1])} {r['dtype']}, "
                 f"{r['data_bytes'] / 2**30:.2f} GiB", f"{r['preprocess_seconds']:.0f} s",
                 f"{peak / 2**30:.2f} GiB ({peak / r['data_bytes']:.2f}×)",
                 f"{(ix['bono_bytes'] + ix['octree_bytes']) / 2**20:.0f} MiB "
                 f"({ix['bono_share'] + ix['octree_share']:.1%})",
                 f"{ix['brick_bytes'] / 2**30:.2f} GiB ({ix['brick_share']:.2f}×)",
                 f"{ix['constant_subcubes'] / ix['subcubes']:.1%}"]
        for d in ("far", "close"):
            v = r["views"].get(d)
            cells.append("–" if v is None else f"{v['frame_seconds']:.2f} ({1 / v['frame_seconds']:.2f})")
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.large", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("volume")
    p.add_argument("--size", type=integer(1, MAX_SIZE), default=1024)
    p.add_argument("--repeats", type=integer(1), default=2)
    p.add_argument("--k", type=integer(0, MAX_K), default=70)
    p.add_argument("--out", default=".", help="folder for large-<name>.json and .md")
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    from tilecast.progress import progress_bar
    rec = run(args.volume, size=args.size, repeats=args.repeats, k=args.k, progress=progress_bar(args.quiet))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(args.volume).stem
    atomic_write(out / f"large-{name}.json", lambda f: f.write(json.dumps(rec, indent=1).encode()))
    md = table([rec])
    atomic_write(out / f"large-{name}.md", lambda f: f.write((md + "\n").encode()))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
