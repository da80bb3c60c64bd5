"""Warm start (issue 20): how long a render of a file-backed volume takes to reach its first frame
with the index already cached, and its parts, against a cold start, each in a fresh process.

    python -m tilecast.bench.warm_start [--shape 512,512,512] [--size 256] [--repeats 3] [--dir DIR]
                                        [--out docs/bench]
    python -m tilecast.bench.warm_start --cli VOLUME [VOLUME ...] [--size 512] [--repeats 5]
                                        [--cache-dir DIR] [--name NAME] [--out docs/bench]

Writes a synthetic uint8 raw + JSON volume (a noisy sphere in an empty box; --shape 1920,2048,2048
for the issue's 7.5 GiB case), then runs, `repeats` times each, in a fresh Python process:
- cold: an empty cache dir: load, hash, preprocess, save, first frame;
- warm: the same cache again: load (range from the cache), key (identity record), index (mapped),
  renderer (index + kernel build) and the first frame;
- parts: the warm start's key and index load next to what they cost before (a full content hash, as
  every start did; the index read and CRC-checked whole, as the .npz reader did), and the range pass
  that tc.load(cache=False) makes.
Medians, as JSON and a markdown table (warm-start.json / .md in --out). Timings on a shared 2-core
machine are noisy; the page cache is warm after the first run (the volume and index files are
read from memory, not disk).

With --cli, each VOLUME (any file `tilecast render` reads) is rendered once to fill the cache, then
`repeats` times more as a user would, `tilecast render VOLUME -o PNG --stats JSON` in a fresh
process: wall time, the frame's own Phase I + II (from --stats), what the start adds beyond them,
and the process's peak resident memory (against the volume's bytes). Written as
warm-start-cli[-NAME].json / .md.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .run import MAX_SIZE, integer, shape_zyx

_CHILD = r'''
import json, sys, time
t0 = time.perf_counter()
import tilecast as tc
from tilecast import preprocess as P
from tilecast.transfer import default_transfer_function
src, cache, size, parts = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
out = {"import": time.perf_counter() - t0}
t = time.perf_counter(); vol = tc.load(src); out["load"] = time.perf_counter() - t
if parts:
    t = time.perf_counter()
    ident, record = P._identity_path(cache, vol.file_identity, vol.shape, vol.dtype)
    digest, _ = P._known(ident, record)
    key = P.cache_key(vol, P.DEFAULT_SUBCUBE, digest=digest)
    out["key"] = time.perf_counter() - t
    path = P.Path(cache) / ("index-" + P.hashlib.sha256(key.encode()).hexdigest()[:24] + ".npz")
    t = time.perf_counter(); idx = P.VolumeIndex.load(path, key); out["index_mapped"] = time.perf_counter() - t
    assert idx is not None
    t = time.perf_counter(); P.content_digest(vol.data); out["key_full_hash"] = time.perf_counter() - t
    t = time.perf_counter(); P.VolumeIndex.load(path, key, mapped=False); out["index_read_whole"] = time.perf_counter() - t
    t = time.perf_counter(); tc.load(src, cache=False); out["load_range_pass"] = time.perf_counter() - t
    print(json.dumps(out)); sys.exit()
t = time.perf_counter()
r = tc.Renderer(vol, cache_dir=cache)
out["renderer"] = time.perf_counter() - t
out["from_cache"] = bool(r.index.from_cache)
tf = default_transfer_function(r.index)
cam = tc.Camera.paper_view(vol, width=size, height=size)
t = time.perf_counter(); r.render(tf, cam); out["frame"] = time.perf_counter() - t
out["first_frame_total"] = time.perf_counter() - t0
print(json.dumps(out))
'''


NOTES = """What a warm start does now: `tc.load` takes the value range remembered for the files' identity
(resolved path, size, mtime_ns, ctime_ns, inode, device of the sidecar and the data file) instead
of a min/max/finiteness pass; `build_index` takes the content digest remembered for that identity
instead of hashing the data, and maps the cached index's bricks (and every array of 256 KiB or
more) copy-on-write from the .npz instead of reading and CRC-checking it. A changed identity (a
write, a touch, an mtime set back: the ctime moves) hashes once and rebuilds only if the content
differs; `build_index(verify=True)` hashes and reads the index whole whatever the identity says.
Volumes under 256 MiB are read, not mapped, by `tc.load`, so its warm time here is the read."""


def write_volume(folder, shape, seed=1):
    """A uint8 sphere of noise in a zero box, written a slab at a time (never whole in memory)."""
    folder.mkdir(parents=True, exist_ok=True)
    nz, ny, nx = shape
    raw, meta = folder / "warm.raw", folder / "warm.json"
    if raw.exists() and raw.stat().st_size == nz * ny * nx and meta.exists():
        return meta
    rng = np.random.default_rng(seed)
    y, x = np.ogrid[:ny, :nx]
    with open(raw, "wb") as f:
        for z in range(nz):
            r2 = ((z - nz / 2) / nz) ** 2 + ((y - ny / 2) / ny) ** 2 + ((x - nx / 2) / nx) ** 2
            inside = r2 < 0.16
            sl = np.where(inside, rng.integers(40, 256, (ny, nx)), 0).astype(np.uint8)
            f.write(sl.tobytes())
    meta.write_text(json.dumps({"shape_zyx": list(shape), "dtype": "uint8", "spacing_zyx": [1.0, 1.0, 1.0]}))
    return meta


def child(src, cache, size, parts=False):
    env = dict(os.environ, TILECAST_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(src), str(cache), str(size), "1" if parts else "0"],
                          capture_output=True, text=True, env=env)
    if proc.returncode:
        raise SystemExit(f"child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def medians(runs):
    keys = [k for k in runs[0] if isinstance(runs[0][k], float)]
    return {k: statistics.median(r[k] for r in runs) for k in keys}


def cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def cli_run(volume, png, stats, size, env):
    """One `tilecast render` in a fresh process: wall seconds, peak RSS bytes, its --stats."""
    cmd = [sys.executable, "-m", "tilecast", "render", str(volume), "-o", str(png), "--size", str(size),
           "--stats", str(stats), "--quiet"]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err}")
    return wall, usage.ru_maxrss * 1024, json.loads(Path(stats).read_text())


def cli_main(args):
    """--cli: warm `tilecast render` of existing volumes, as a user runs it (see the module doc)."""
    import tilecast as tc
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)     # a user's Python keeps its .pyc files: so do these runs
    if args.cache_dir:
        env["TILECAST_CACHE_DIR"] = str(args.cache_dir)
    tmp = Path(tempfile.mkdtemp(prefix="tilecast-warm-cli-"))
    rows = []
    for volume in args.cli:
        nbytes = tc.load(volume, cache=False, range_pass=False).nbytes      # no pass over the data
        png, stats = tmp / "frame.png", tmp / "stats.json"
        cli_run(volume, png, stats, args.size, env)                 # fills the caches
        runs = []
        for _ in range(args.repeats):
            wall, rss, st = cli_run(volume, png, stats, args.size, env)
            if not st["from_cache"]:
                raise SystemExit(f"{volume}: the index was not taken from the cache on a warm run")
            frame = st["phase1_seconds"] + st["phase2_seconds"]
            runs.append({"wall": wall, "frame": frame, "beyond_frame": wall - frame,
                         "classify": st.get("classify_seconds", 0.0), "peak_rss": rss})
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        rows.append({"volume": str(volume), "data_bytes": nbytes, "runs": runs, "median": med,
                     "peak_rss_over_data": med["peak_rss"] / nbytes})
    result = {"size": args.size, "repeats": args.repeats, "cpu": cpu_model(), "cores": os.cpu_count(),
              "volumes": rows}
    suffix = f"-{args.name}" if args.name else ""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"warm-start-cli{suffix}.json").write_text(json.dumps(result, indent=1) + "\n")
    md = [f"# Warm `tilecast render`, {args.size}² frame, as a user runs it",
          "",
          f"`python -m tilecast.bench.warm_start --cli ... --size {args.size} --repeats {args.repeats}` on "
          f"{result['cpu']} ({result['cores']} cores): medians of {args.repeats} fresh `tilecast render` "
          "processes after one that fills the caches. *Beyond the frame* is the wall time less the frame's "
          "own Phase I + II; peak RSS is the process's ru_maxrss. Shared machine: timings are noisy.",
          "", "| volume | data MiB | wall s | Phase I + II s | beyond the frame s | of it classification s "
          "| peak RSS MiB (× data) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        m = r["median"]
        md.append(f"| {Path(r['volume']).name} | {r['data_bytes'] / 2**20:.0f} | {m['wall']:.2f} | {m['frame']:.2f} "
                  f"| {m['beyond_frame']:.2f} | {m['classify']:.2f} | {m['peak_rss'] / 2**20:.0f} "
                  f"({r['peak_rss_over_data']:.2f}×) |")
    (out / f"warm-start-cli{suffix}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cli", nargs="+", metavar="VOLUME", help="time warm `tilecast render` of these volumes")
    ap.add_argument("--cache-dir", default=None, help="with --cli: TILECAST_CACHE_DIR for the runs")
    ap.add_argument("--name", default=None, help="with --cli: suffix of the output files")
    ap.add_argument("--shape", type=shape_zyx(2), default=(512, 512, 512),
                    help="z,y,x of the uint8 volume (default 512^3 = 128 MiB)")
    ap.add_argument("--size", type=integer(1, MAX_SIZE), default=256, help="frame width and height")
    ap.add_argument("--repeats", type=integer(1), default=3)
    ap.add_argument("--dir", default=None, help="where the volume is written (default: a temporary folder)")
    ap.add_argument("--out", default="docs/bench", help="folder for warm-start.json and warm-start.md")
    args = ap.parse_args(argv)
    if args.cli:
        return cli_main(args)
    shape = args.shape
    folder = Path(args.dir or tempfile.mkdtemp(prefix="tilecast-warm-"))
    src = write_volume(folder, shape)
    cold_runs, warm_runs, part_runs = [], [], []
    for i in range(args.repeats):
        cache = Path(tempfile.mkdtemp(prefix="cache-", dir=folder))
        cold_runs.append(child(src, cache, args.size))
        assert not cold_runs[-1]["from_cache"]
    for i in range(args.repeats):
        warm_runs.append(child(src, cache, args.size))
        assert warm_runs[-1]["from_cache"]
        part_runs.append(child(src, cache, args.size, parts=True))
    nbytes = int(np.prod(shape))
    result = {"shape_zyx": list(shape), "dtype": "uint8", "data_bytes": nbytes, "size": args.size,
              "repeats": args.repeats, "cpu": cpu_model(), "cores": os.cpu_count(),
              "cold": medians(cold_runs), "warm": medians(warm_runs), "parts": medians(part_runs),
              "index_bytes": sum(p.stat().st_size for p in cache.glob("index-*.npz"))}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "warm-start.json").write_text(json.dumps(result, indent=1) + "\n")
    c, w, p = result["cold"], result["warm"], result["parts"]
    rows = [
        ("cold: first frame, total (fresh process)", c["first_frame_total"]),
        ("cold: tc.load (range pass)", c["load"]),
        ("cold: Renderer (hash, preprocess, save, kernels)", c["renderer"]),
        ("warm: first frame, total (fresh process)", w["first_frame_total"]),
        ("warm: python + tilecast import", w["import"]),
        ("warm: tc.load (range from the cache)", w["load"]),
        ("warm: Renderer (key, mapped index, kernels)", w["renderer"]),
        ("warm: the frame", w["frame"]),
        ("part: key from the identity record", p["key"]),
        ("part: key by full content hash (every start before)", p["key_full_hash"]),
        ("part: index load, mapped", p["index_mapped"]),
        ("part: index load, read and CRC-checked whole (the .npz reader before)", p["index_read_whole"]),
        ("part: tc.load(cache=False), the range pass (every start before)", p["load_range_pass"]),
    ]
    md = [f"# Warm start (issue 20): {'x'.join(map(str, shape))} uint8 ({nbytes / 2**20:.0f} MiB), "
          f"{args.size}² frame",
          "",
          f"`python -m tilecast.bench.warm_start --shape {','.join(map(str, shape))} --size {args.size} "
          f"--repeats {args.repeats}`"
          f" on {result['cpu']} ({result['cores']} cores), medians of {args.repeats} fresh processes each; "
          f"index file {result['index_bytes'] / 2**20:.0f} MiB. Shared machine: timings are noisy. "
          "Page cache warm after the first run (files read from memory, not disk).",
          "", "| stage | seconds |", "|---|---:|"]
    md += [f"| {name} | {secs:.3f} |" for name, secs in rows]
    md += ["", NOTES]
    (out / "warm-start.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
