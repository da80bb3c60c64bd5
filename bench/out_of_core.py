"""Out-of-core preprocessing (issue 17): peak resident memory of building the index of a volume
several times the slab budget, read from a memory-mapped raw file, a Zarr array and an HDF5 dataset.

    python -m tilecast.bench.out_of_core [--shape 1024,256,256] [--budget-mib 8] [--repeats 2]
                                         [--dir DIR] [--out docs/bench]

Each measurement runs in a fresh process (`--probe`): it first preprocesses a small volume of the
same format (so the baseline holds the libraries' code and first-use buffers), resets the peak RSS
(VmHWM), then loads the big one and builds its index with one thread, SLAB_BUDGET = --budget-mib
and SLAB_BYTES = 1 MiB. It reports the peak's growth against the bound of docs/large-volumes.md:
what is kept + the largest kept array once more + one slab's temporaries + one slab of input +
three times the (density bin x gradient step) counts, 256 x steps x 8 bytes.
tests/test_formats.py runs the same probe. Writes out-of-core.json and out-of-core.md into --out.
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .run import integer, number, shape_zyx

KINDS = ("raw", "zarr", "hdf5")
READ_BYTES = 1 << 20
CHUNKS = (16, 256, 256)


def phantom(shape):
    """Mostly constant (few bricks are kept) and smooth (few gradient steps), different in every slab."""
    nz, ny, nx = shape
    z, y, x = np.ogrid[:nz, :ny, :nx]
    taper = np.clip((24 - y) / 16.0, 0, 1)
    return np.rint(200 * (x / (nx - 1)) * taper * (0.6 + 0.4 * np.sin(z / 40.0))).astype(np.uint8)


def write(kind, folder, name, arr):
    """arr as a uint8 volume of `kind` in folder; returns what tc.load takes."""
    folder = Path(folder)
    if kind == "raw":
        arr.tofile(folder / f"{name}.raw")
        (folder / f"{name}.json").write_text(json.dumps({"shape_zyx": list(arr.shape), "dtype": "uint8"}))
        return str(folder / f"{name}.json")
    if kind == "zarr":
        import zarr
        z = zarr.create_array(store=str(folder / f"{name}.zarr"), shape=arr.shape, dtype="uint8",
                              chunks=tuple(min(c, n) for c, n in zip(CHUNKS, arr.shape)), overwrite=True)
        z[:] = arr
        return str(folder / f"{name}.zarr")
    import h5py
    with h5py.File(folder / f"{name}.h5", "w") as f:
        f.create_dataset("v", data=arr, chunks=tuple(min(c, n) for c, n in zip(CHUNKS, arr.shape)),
                         compression="gzip", compression_opts=1)
    return f"{folder / f'{name}.h5'}:/v"


def measure(kind, folder, shape, budget, env=None):
    """Write the volume and a small one of `kind`, probe in a fresh process; the probe's record."""
    target = write(kind, folder, "v", phantom(shape))
    warm = write(kind, folder, "warm", phantom((64,) + tuple(shape[1:])))
    out = subprocess.run([sys.executable, "-m", "tilecast.bench.out_of_core", "--probe", target, warm,
                          str(budget)], capture_output=True, text=True, env=env, timeout=1200)
    if out.returncode != 0:
        raise RuntimeError(f"probe of {target} failed:\n{out.stderr}")
    record = json.loads(out.stdout.strip().splitlines()[-1])
    record.update(kind=kind, shape_zyx=list(shape), budget=budget, read=READ_BYTES)
    record["bound"] = (record["kept"] + record["largest"] + budget + READ_BYTES
                       + 3 * 256 * 8 * record["gradient_steps"])
    return record


def probe(target, warm, budget):
    import tilecast as tc
    import tilecast.preprocess as P
    import tilecast.slabs as S
    P.SLAB_BUDGET, S.SLAB_BYTES, P.PREPROCESS_THREADS = budget, READ_BYTES, 1
    P.build_index(tc.load(warm, cache=False, mmap=True), cache=False)
    reset = _reset_peak()
    base = _status("VmHWM") if not reset else _status("VmRSS")
    vol = tc.load(target, cache=False, mmap=True)
    idx = P.build_index(vol, cache=False)
    kept = [idx.brick_density, idx.brick_gradient, *idx.octree_density, *idx.octree_gradient, idx.brick_of,
            idx.brick_subcube, *idx.bono_levels]
    print(json.dumps({"growth": _status("VmHWM") - base, "peak_reset": reset, "kept": sum(a.nbytes for a in kept),
                      "largest": max(a.nbytes for a in kept), "data": vol.nbytes,
                      "array": isinstance(vol.data, np.ndarray), "format": vol.format["format"],
                      "gradient_steps": int(round(idx.gradient_max / idx.gradient_unit)) + 1,
                      "preprocess_seconds": idx.preprocess_seconds}))


def _status(key):
    """Bytes of /proc/self/status's VmHWM (peak) or VmRSS. Not ru_maxrss: that survives exec, so a
    child started by a big parent (pytest) would report the parent's peak."""
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no {key} in /proc/self/status")


def _reset_peak():
    """Reset VmHWM to the current RSS (Linux 4.0+), so the warm-up's own peak does not hide the
    build's; False where that is refused (the baseline is then the peak so far, which understates)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _cpu():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--probe", nargs=3, metavar=("TARGET", "WARM", "BUDGET"), help=argparse.SUPPRESS)
    ap.add_argument("--shape", type=shape_zyx(2), default=(1024, 256, 256))
    ap.add_argument("--budget-mib", type=number(0, above=True), default=8)
    ap.add_argument("--repeats", type=integer(1), default=2)
    ap.add_argument("--dir", default=None)
    ap.add_argument("--out", default="docs/bench")
    a = ap.parse_args(argv)
    if a.probe:
        return probe(a.probe[0], a.probe[1], int(a.probe[2]))
    shape = a.shape
    budget = int(a.budget_mib * (1 << 20))
    records = []
    with tempfile.TemporaryDirectory(dir=a.dir) as tmp:
        for rep in range(a.repeats):            # interleaved: each kind once per round
            for kind in KINDS:
                folder = Path(tmp) / f"{kind}-{rep}"
                folder.mkdir()
                records.append(measure(kind, folder, shape, budget))
                print(f"{kind}: growth {records[-1]['growth'] / 2**20:.1f} MiB, bound "
                      f"{records[-1]['bound'] / 2**20:.1f} MiB", file=sys.stderr)
    result = {"cpu": _cpu(), "shape_zyx": list(shape), "budget": budget, "runs": records}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "out-of-core.json").write_text(json.dumps(result, indent=1))
    mib = lambda b: f"{b / 2**20:.1f}"
    rows = ["| format | data MiB | kept MiB | bound MiB (+ libraries) | peak RSS growth MiB, each run | preprocess s |",
            "|---|---:|---:|---:|---|---:|"]
    for kind in KINDS:
        runs = [r for r in records if r["kind"] == kind]
        rows.append(f"| {runs[0]['format']} ({kind}) | {mib(runs[0]['data'])} | {mib(runs[0]['kept'])} | "
                    f"{mib(runs[0]['bound'])} | {', '.join(mib(r['growth']) for r in runs)} | "
                    f"{np.median([r['preprocess_seconds'] for r in runs]):.1f} |")
    shape_arg = ",".join(map(str, shape))
    (out / "out-of-core.md").write_text(
        f"# Out-of-core preprocessing\n\n`python -m tilecast.bench.out_of_core --shape {shape_arg} "
        f"--budget-mib {a.budget_mib:g} --repeats {a.repeats}` on {result['cpu']}: a uint8 volume of shape "
        f"{list(shape)} preprocessed with a {a.budget_mib:g} MiB slab budget, one thread, each run in a fresh "
        "process; growth of the peak RSS over a baseline taken after a small volume of the same format.\n\n"
        + "\n".join(rows) + "\n")


if __name__ == "__main__":
    sys.exit(main())
