"""`tilecast bench`: the paper's Tables I-IV and VI (and a k sweep) on any OpenCL device.
Writes one JSON file with every raw measurement and a Markdown report with the tables; both say
what ran: device, platform, driver, CPU model and ISA, and the kernel variant (probed per device,
tilecast.variants) with the probe's table. `tilecast bench --compare A.json B.json` prints two runs
side by side."""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from tilecast.atomic import atomic_write
from tilecast.camera import MAX_PIXELS
from tilecast.errors import OutputFileError, RenderOptionError, TilecastError, VolumeFileError
from tilecast.io import check_file
from tilecast.options import LANE_CHOICES, MAX_K

from .datasets import PAPER_DATASETS, data_dir, generated, is_generated_name, load_dataset
from .protocol import VIEWS, mean_over_views, measure_views
from . import tables


# Bounds of the numeric options, checked while parsing (before the device probe or any volume):
# a screen side within the camera's pixel limit, a generated n^3 volume whose float32 build stays
# a few GiB, and a compute-unit count PoCL can start threads for.
MAX_SIZE = int(MAX_PIXELS ** 0.5)
GENERATED_RANGE = (2, 1024)
MAX_THREADS = 1024
QUICK_SETS = ("datasets", "sizes", "distances", "repeats")     # what --quick fixes (bonsai, 512, far, 1)


def integer(lo, hi=None):
    """An argparse type: one integer in [lo, hi] (argparse's message names the option)."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            want = f"an integer from {lo} to {hi}" if hi is not None else f"an integer >= {lo}"
            raise argparse.ArgumentTypeError(f"wants {want}, got {text!r}")
        return value
    return parse


def integers(lo, hi=None, empty=False):
    """An argparse type: a comma list of integers in [lo, hi] (empty allowed only if `empty`)."""
    one = integer(lo, hi)

    def parse(text):
        parts = [t for t in text.split(",") if t.strip()]
        if not parts and not empty:
            raise argparse.ArgumentTypeError(f"wants a comma list of integers, got {text!r}")
        try:
            return [one(t) for t in parts]
        except argparse.ArgumentTypeError as e:
            raise argparse.ArgumentTypeError(f"{e} in {text!r}" if len(parts) > 1 else str(e)) from None
    return parse


def number(lo, hi=None, above=False):
    """An argparse type: one finite number in [lo, hi] (`above`: lo itself excluded)."""
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        low_ok = value > lo if above else value >= lo           # False for NaN
        if not low_ok or value == float("inf") or (hi is not None and value > hi):
            low = f"above {lo:g}" if above else f"at least {lo:g}"
            want = f"a number {low}" + (f" and at most {hi:g}" if hi is not None else "")
            raise argparse.ArgumentTypeError(f"wants {want}, got {text!r}")
        return value
    return parse


def choice_list(choices):
    """An argparse type: a comma list of integers, each one of `choices`."""
    def parse(text):
        try:
            value = [int(t) for t in text.split(",")]
        except ValueError:
            value = []
        if not value or any(v not in choices for v in value):
            raise argparse.ArgumentTypeError(
                f"wants a comma list of {', '.join(map(str, choices))}, got {text!r}")
        return value
    return parse


def shape_zyx(lo, hi=None):
    """An argparse type: 'nz,ny,nx', three integers in [lo, hi], as a tuple."""
    many = integers(lo, hi)

    def parse(text):
        value = many(text)
        if len(value) != 3:
            raise argparse.ArgumentTypeError(f"wants three integers nz,ny,nx, got {text!r}")
        return tuple(value)
    return parse


def view_angles(text):
    """An argparse type: 'ZENITH,AZIMUTH' in degrees (Camera.paper_view's), two finite numbers."""
    try:
        value = tuple(float(t) for t in text.split(","))
    except ValueError:
        value = ()
    if len(value) != 2 or not all(abs(v) < float("inf") for v in value):
        raise argparse.ArgumentTypeError(f"wants ZENITH,AZIMUTH, two finite numbers of degrees, got {text!r}")
    return value


def distance(text):
    """An argparse type: 'far', 'close' or a positive finite distance (Camera.paper_view's)."""
    try:
        ok = text in ("far", "close") or 0 < float(text) < float("inf")
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"wants far, close or a positive number, got {text!r}")
    return text


def distance_list(text):
    """An argparse type: a comma list of distance()s."""
    parts = text.split(",")
    for t in parts:
        try:
            distance(t)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"wants a comma list of far, close or positive numbers, got {t!r} in {text!r}") from None
    return parts


def parse_args(argv):
    p = argparse.ArgumentParser(prog="tilecast bench", description=__doc__)
    p.add_argument("--quick", action="store_true",
                   help="bonsai only, 512², far, k in {0, --k}, 1 repeat (a few minutes); a fixed case, so it "
                        "refuses --datasets, --sizes, --distances and --repeats")
    p.add_argument("--datasets", default=None, help="comma list of ../shared/data names (default: the paper's six)")
    p.add_argument("--generated", type=integers(*GENERATED_RANGE, empty=True), default=[],
                   help="comma list of sizes n for generated n^3 volumes")
    p.add_argument("--data", default=None, help="folder of NAME.json + NAME.raw.gz volumes")
    p.add_argument("--sizes", type=integers(1, MAX_SIZE), default=None,
                   help="comma list of square screen sizes (default 512,1024)")
    p.add_argument("--distances", type=distance_list, default=None, help="comma list of far, close or distances "
                   "(default far,close)")
    p.add_argument("--k", type=integer(0, MAX_K), default=70, help="k of Tables II, IV, VI (default 70)")
    p.add_argument("--sweep", type=integers(0, MAX_K, empty=True), default=[],
                   help="comma list of k for the k sweep, e.g. 0,10,20,...,100")
    p.add_argument("--repeats", type=integer(1), default=None, help="frames per view (default 3)")
    p.add_argument("--device", default=None)
    p.add_argument("--scaling", type=integers(1, MAX_THREADS, empty=True), default=[],
                   help="Table V: comma list of compute-unit counts, e.g. 1,2 "
                   "(each in its own process, POCL_MAX_PTHREAD_COUNT=n)")
    p.add_argument("--scaling-dataset", default=None, help="dataset of Table V (default: the first one)")
    p.add_argument("--scaling-rounds", type=integer(1), default=1,
                   help="repeat the Table V sweep, order alternating")
    p.add_argument("--dense", action="store_true", help="the dense-throughput ceiling (bench/dense.py)")
    p.add_argument("--plots", action="store_true", help="PNG plots of the k sweep and Table V (bench/plots.py)")
    p.add_argument("--out", default="bench/results", help="output folder (JSON + Markdown)")
    p.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=None,
                   help="samples per vector step in the kernel (default: the variant probed for the device, "
                        "tilecast.variants; TILECAST_PROBE=0: 8 on CPU devices, 1 elsewhere)")
    p.add_argument("--reprobe", action="store_true", help="probe the device's variant again (not the cached choice)")
    p.add_argument("--compare", nargs=2, metavar=("A.json", "B.json"), default=None,
                   help="print two bench runs side by side (same cases) instead of measuring")
    p.add_argument("--tile-size", type=int, choices=(2, 4, 8), default=2,
                   help="pixels per list tile side (default 2, the paper's)")
    p.add_argument("--tile-peer", type=int, choices=(4, 8), default=None,
                   help="also time this list tile size at k, as a ratio against --tile-size in the same run")
    p.add_argument("--lanes-peer", type=int, nargs="?", const=1, choices=LANE_CHOICES, default=None,
                   help="also time this many samples per step at k (alone: 1, one sample per step), as a ratio "
                        "in the same run")
    p.add_argument("--vtk-peer", action="store_true",
                   help="also time VTK's vtkFixedPointVolumeRayCastMapper on the same views (pip install vtk)")
    args = p.parse_args(argv)
    given = [f"--{key}" for key in QUICK_SETS if getattr(args, key) is not None]
    if args.quick and given:
        p.error(f"--quick is the fixed case bonsai, 512², far, 1 repeat: it cannot take {', '.join(given)} "
                "(leave out --quick to choose them)")
    defaults = (("bonsai", [512], ["far"], 1) if args.quick
                else (",".join(PAPER_DATASETS), [512, 1024], ["far", "close"], 3))
    for key, value in zip(QUICK_SETS, defaults):
        if getattr(args, key) is None:
            setattr(args, key, value)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"--out {args.out!r} exists and is not a folder")
    return args


def main(argv=None):
    """tilecast bench: bad input (a device that is not there, unreadable --compare files) is
    `tilecast bench: error: ...` and exit 2, as for the other commands."""
    try:
        return _run(argv)
    except TilecastError as e:
        print(f"tilecast bench: error: {e}", file=sys.stderr)
        return 2


def _run(argv):
    import tilecast as tc
    from tilecast import variants
    args = parse_args(argv)
    if args.compare:
        from .compare import compare
        print(compare(*args.compare), end="")
        return 0
    out = Path(args.out)
    if args.data is not None and not Path(args.data).is_dir():
        raise VolumeFileError(f"--data {args.data!r} is not a folder")
    folder = data_dir(args.data)
    names = [n for n in args.datasets.split(",") if n]
    if folder is not None:      # a missing dataset is refused before the device probe
        for name in names:
            check_file(folder / f"{name}.json", "dataset sidecar", named_by="--datasets")
    if not ((folder and names) or args.generated or args.dense or args.scaling):
        raise RenderOptionError(f"nothing to measure: no data folder for --datasets {args.datasets!r} "
                                "(give --data) and no --generated" if names else
                                "nothing to measure: give --datasets or --generated")
    # Table V's dataset: --scaling-dataset, else the first volume measured here
    scaling_name = args.scaling_dataset or (names[0] if folder and names else
                                            f"shells{args.generated[0]}" if args.generated else "bonsai")
    if args.scaling and not is_generated_name(scaling_name):
        if folder is None:
            raise VolumeFileError(f"--scaling-dataset {scaling_name!r}: no data folder (give --data)")
        check_file(folder / f"{scaling_name}.json", "dataset sidecar", named_by="--scaling-dataset")
    rt = tc.clrt.default_runtime(args.device)
    choice = variants.choose(rt, force=args.reprobe)
    env = {"device": rt.describe(), "cpu": variants.cpu_info(), "python": sys.version.split()[0],
           "machine": platform.machine(), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
           "argv": sys.argv[1:] if argv is None else list(argv),
           "variant": {"lanes": args.lanes or choice["lanes"], "tile_size": args.tile_size,
                       "chosen_by": "--lanes" if args.lanes else choice["source"], "probe": choice}}
    print(f"device: {env['device']}\ncpu: {env['cpu']}\n{variants.format_choice(choice)}")
    if args.lanes:
        print(f"lanes {args.lanes} from --lanes")
    volumes = []
    for name in names:
        if folder is None:
            print(f"skipping {name}: no data folder (give --data)")
            continue
        volumes.append(load_dataset(name, folder))
    volumes += [generated(n) for n in args.generated]
    sizes, distances = args.sizes, args.distances
    try:                # only once the options, device and volumes are good: no empty folder on an error
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputFileError(f"--out {str(out)!r}: cannot make the folder: {e.strerror or e}") from None
    results = {"env": env, "datasets": []}
    for vol in volumes:
        renderer = tc.Renderer(vol, k=args.k, device=rt, cache=True, lanes=args.lanes, tile_size=args.tile_size)
        idx = renderer.index
        tf = tc.default_transfer_function(idx)
        entry = {"name": vol.name, "shape_zyx": list(vol.shape), "dtype": str(vol.dtype),
                 "index": idx.sizes(), "preprocess_seconds": idx.preprocess_seconds,
                 "index_from_cache": bool(idx.from_cache), "lanes": renderer.lanes,
                 "tile_size": renderer.tile_size, "runs": []}
        for size in sizes:
            for dist in distances:
                for k in sorted({0, args.k}):
                    t = time.perf_counter()
                    recs = measure_views(renderer, tf, vol, dist, size, k, repeats=args.repeats)
                    entry["runs"].append({"size": size, "distance": dist, "k": k, "views": recs})
                    print(f"{vol.name} {size}² {dist} k={k}: "
                          f"{1 / mean_over_views(recs, ('frame_seconds', 'median')):.2f} fps "
                          f"({time.perf_counter() - t:.0f} s)")
        peers = []
        if args.lanes_peer is not None and renderer.lanes != args.lanes_peer:
            peers.append(("lanes_peer", {"lanes": args.lanes_peer, "tile_size": args.tile_size}))
        if args.tile_peer and args.tile_peer != args.tile_size:
            peers.append(("tile_peer", {"lanes": args.lanes, "tile_size": args.tile_peer}))
        for key, options in peers:
            peer = tc.Renderer(vol, k=args.k, device=rt, cache=True, **options)
            for size in sizes:
                for dist in distances:
                    recs = measure_views(peer, tf, vol, dist, size, args.k, repeats=args.repeats)
                    entry.setdefault(key, []).append({"size": size, "distance": dist, "k": args.k,
                                                      "lanes": peer.lanes, "tile_size": peer.tile_size,
                                                      "views": recs})
                    print(f"{vol.name} {size}² {dist} k={args.k} lanes={peer.lanes} tile={peer.tile_size}: "
                          f"{1 / mean_over_views(recs, ('frame_seconds', 'median')):.2f} fps")
        if args.vtk_peer:
            from . import vtk_peer
            if vtk_peer.vtk_available():
                stf = vtk_peer.separable_tf(vol, index=idx, step=renderer.step)
                entry["vtk_peer"] = [vtk_peer.compare(vol, VIEWS, size, repeats=args.repeats,
                                                      threads=rt.compute_units, distance=dist, renderer=renderer,
                                                      stf=stf, k=args.k, image_dir=out)
                                     for size in sizes for dist in distances]
            else:
                print("skipping the VTK peer: vtk is not installed (pip install vtk)")
        if args.sweep:
            size = sizes[-1]
            for k in args.sweep:
                recs = measure_views(renderer, tf, vol, distances[0], size, k, repeats=args.repeats)
                entry.setdefault("sweep", []).append({"size": size, "distance": distances[0], "k": k, "views": recs})
        results["datasets"].append(entry)
    if args.dense:
        from .dense import run_dense
        results["dense"] = run_dense(None, args.device)      # in this process: same device, same compute units
    if args.scaling:
        from .scaling import run_scaling
        results["scaling"] = run_scaling(scaling_name, args.scaling, sizes, distances,
                                         args.k, args.repeats, device=args.device, data=args.data,
                                         rounds=args.scaling_rounds)
    stem = "quick" if args.quick else "bench"
    atomic_write(out / f"{stem}.json", lambda f: f.write(json.dumps(results, indent=1).encode()))
    report = tables.report(results)
    atomic_write(out / f"{stem}.md", lambda f: f.write(report.encode()))
    if args.plots:
        from .plots import write_plots
        for path in write_plots(results, results.get("scaling"), out):
            print(f"wrote {path}")
    print(report)
    print(f"wrote {out / (stem + '.json')} and {out / (stem + '.md')}")
    return 0
