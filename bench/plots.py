"""PNG plots of the benchmark (matplotlib, Agg): the k sweep of bench/run.py's JSON ('sweep'
entries: frame time, Phase I time and the share of compositions beyond k against k, k* marked) and
Table V's scaling (fps against compute units, with the ideal line p * fps(1)).

    python -m tilecast.bench.plots bench/results/bench.json --scaling bench/results/scaling.json -o bench/results
"""
from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

from tilecast.atomic import atomic_write

from .protocol import mean_over_views


def _pyplot():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    """Render to memory first, then write atomically: a failed plot leaves no partial PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    atomic_write(path, lambda f: f.write(buf.getvalue()))
    return Path(path)


def sweep_series(entry):
    """(k, frame s, Phase I s, Phase II s, beyond-k share) per sweep point of one dataset entry, sorted by k."""
    rows = []
    for s in entry.get("sweep", []):
        v = s["views"]
        rows.append((s["k"], mean_over_views(v, ("frame_seconds", "median")),
                     mean_over_views(v, ("phase1_seconds", "median")),
                     mean_over_views(v, ("phase2_seconds", "median")),
                     mean_over_views(v, ("counters", "beyond_k_share"))))
    return sorted(rows)


def best_k(entry):
    """k* of a sweep: the k of the smallest mean frame time; None without a sweep."""
    rows = sweep_series(entry)
    return min(rows, key=lambda r: r[1])[0] if rows else None


def sweep_plot(entry, path):
    plt = _pyplot()
    rows = sweep_series(entry)
    ks = [r[0] for r in rows]
    kstar = best_k(entry)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(ks, [r[1] for r in rows], "o-", color="C0", label="frame")
    ax.plot(ks, [r[3] for r in rows], "s--", color="C2", label="Phase II", markersize=4)
    ax.plot(ks, [r[2] for r in rows], "^-", color="C1", label="Phase I")
    ax.set_xlabel("k (list length bound)")
    ax.set_ylabel("seconds (mean over views of medians)")
    ax.set_ylim(bottom=0)
    ax2 = ax.twinx()
    ax2.plot(ks, [100 * r[4] for r in rows], "d:", color="C3", label="beyond-k share")
    ax2.set_ylabel("compositions beyond k (%)", color="C3")
    ax2.set_ylim(bottom=0)
    ax2.tick_params(axis="y", colors="C3")
    if kstar is not None:
        ax.axvline(kstar, color="grey", linestyle="-.", linewidth=1)
        ax.annotate(f"k* = {kstar}", xy=(kstar, ax.get_ylim()[1] * 0.95), xytext=(4, 0),
                    textcoords="offset points", va="top", color="grey")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    s0 = entry["sweep"][0]
    ax.set_title(f"k sweep: {entry['name']} {s0['size']}² {s0['distance']}")
    return _save(fig, path)


def scaling_plot(scaling, path):
    """scaling: bench/scaling.py's JSON object."""
    plt = _pyplot()
    per = sorted(scaling["per_threads"], key=lambda r: r["threads"])
    ns = [r["threads"] for r in per]
    keys = [(x["size"], x["distance"]) for x in per[0]["runs"]]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for i, key in enumerate(keys):
        fps = [{(x["size"], x["distance"]): x for x in r["runs"]}[key]["fps"] for r in per]
        ax.plot(ns, fps, "o-", color=f"C{i}", label=f"{key[0]}² {key[1]}")
        ax.plot(ns, [fps[0] * n / ns[0] for n in ns], ":", color=f"C{i}", linewidth=1)
    ax.plot([], [], ":", color="grey", label="ideal p·fps(1)")
    ax.set_xlabel("compute units (POCL_MAX_PTHREAD_COUNT)")
    ax.set_ylabel("frames per second (six paper views)")
    ax.set_xticks(ns)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    ax.set_title(f"scaling: {scaling['dataset']}, k = {scaling['k']}")
    return _save(fig, path)


def write_plots(results=None, scaling=None, out="."):
    """Every plot the inputs allow; returns the paths written."""
    out = Path(out)
    paths = []
    for e in (results or {}).get("datasets", []):
        if e.get("sweep"):
            paths.append(sweep_plot(e, out / f"ksweep_{e['name']}.png"))
    if scaling and len(scaling.get("per_threads", [])) > 0:
        paths.append(scaling_plot(scaling, out / f"scaling_{scaling['dataset']}.png"))
    return paths


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.plots", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bench_json", nargs="?", help="bench/run.py's JSON (for the k sweep)")
    p.add_argument("--scaling", default=None, help="bench/scaling.py's JSON (or a bench JSON with a 'scaling' key)")
    p.add_argument("-o", "--out", default=".")
    args = p.parse_args(argv)
    results = json.loads(Path(args.bench_json).read_text()) if args.bench_json else None
    scaling = json.loads(Path(args.scaling).read_text()) if args.scaling else (results or {}).get("scaling")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    for path in write_plots(results, scaling, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
