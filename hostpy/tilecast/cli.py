"""The `tilecast` command: render, info, histogram, selftest."""
from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from .atomic import atomic_write, check_output_path
from .errors import OutputFileError, RenderOptionError, TilecastError
from .options import BLEND_NAMES, DEFAULT_SUBCUBE, DEFAULT_TILE, LANE_CHOICES, LANES_CPU, MAX_K, SUBCUBE_SIZES, TILE_SIZES


def _view(text):
    try:
        zen, azi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--view wants ZENITH,AZIMUTH in degrees, got {text!r}") from None
    if not (np.isfinite(zen) and np.isfinite(azi)):
        raise argparse.ArgumentTypeError(f"--view wants finite angles, got {text!r}")
    return zen, azi


def _numbers(flag, names):
    """An argparse type: len(names) comma-separated numbers (the clip.Region checks the values)."""
    def parse(text):
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) != len(names):
            raise argparse.ArgumentTypeError(f"{flag} wants {','.join(names)} ({len(names)} numbers), got {text!r}")
        return values
    return parse


def _size(text):
    try:
        parts = [int(v) for v in text.lower().split("x")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size wants N or WxH, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"--size wants N or WxH, got {text!r}")
    return tuple(parts)


def _or(choices):
    return ", ".join(map(str, choices[:-1])) + " or " + str(choices[-1])


def _load(args):
    from .io import load
    # The remembered value range is the cache's too: --no-cache and --verify-cache pass over the data.
    return load(args.volume, background=args.background, cache=not (args.no_cache or args.verify_cache),
                series=getattr(args, "series", None), level=getattr(args, "level", None))


def _progress(args):
    from .progress import progress_bar
    return progress_bar(quiet=args.quiet)


def _tf_for(args, index):
    """--tf FILE, else the automatic TF of --auto-tf (default: boundary emphasis)."""
    from .transfer import TransferFunction, auto_transfer_function
    if args.tf:
        return TransferFunction.from_json(args.tf)
    return auto_transfer_function(index, getattr(args, "auto_tf", None) or "boundary")


def _shading_arg(text):
    """--shading: absent (off), bare (defaults), or KEY=V,... over ambient, diffuse, specular, shininess."""
    if text is None:
        return None
    if text == "on":
        return True
    out = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise RenderOptionError(f"--shading wants KEY=VALUE pairs (ambient, diffuse, specular, shininess), "
                                    f"got {part!r}") from None
        if not sep:
            raise RenderOptionError(f"--shading wants KEY=VALUE pairs, got {part!r}")
    return out


def render_checks(args):
    """What `render` checks before it reads the volume (also on every rank under MPI): the output
    paths, save options, --tf against --auto-tf, the TF file, --crop / --clip; --no-probe applied.
    Returns (output path, bits, background, TF or None, Region)."""
    from .clip import Region
    from .frame import check_save_options
    from .io import files_read
    from .transfer import TransferFunction
    check_output_path(args.output)
    out = Path(args.output)
    bits = 16 if args.bits16 else 8
    _, background = check_save_options(out, args.background_color, args.alpha, bits)
    if args.tf and args.auto_tf:
        raise RenderOptionError("--tf and --auto-tf exclude each other")
    if args.stats:
        check_output_path(args.stats)
    with files_read() as tf_files:
        tf = TransferFunction.from_json(args.tf) if args.tf else None
    check_outputs_apart([args.output, args.stats], [args.volume, *tf_files])
    if args.no_probe:
        from .variants import ENV_PROBE
        os.environ[ENV_PROBE] = "0"
    region = Region(args.crop, [(c[:3], c[3:]) for c in args.clip or ()])
    return out, bits, background, tf, region


def cmd_render(args):
    from .distributed import launched_size
    if launched_size() > 1:             # started by mpiexec: each rank renders its brick (distributed.py)
        from .distributed import cmd_render as distributed_render
        return distributed_render(args)
    from .camera import Camera
    from .io import files_read
    from .render import Renderer, check_frame_memory, check_sample_reach

    out, bits, background, tf, region = render_checks(args)
    # (k clamped: a k out of range gets the Renderer's own error)
    check_frame_memory(args.size[0], args.size[1], min(max(args.k, 0), MAX_K), png=out.suffix.lower() == ".png")
    with files_read() as volume_files:
        vol = _load(args)
    check_outputs_apart([args.output, args.stats], volume_files)
    width, height = args.size
    zen, azi = args.view
    cam = Camera.paper_view(vol, zenith=zen, azimuth=azi, distance=args.distance, width=width, height=height,
                            fov=args.fov, target=args.target)
    check_sample_reach(vol.shape, vol.spacing, cam, args.step)    # before preprocessing, which may take minutes
    renderer = Renderer(vol, k=args.k, subcube=args.subcube, step=args.step, ert=args.ert,
                        device=args.device, cache=not args.no_cache, verify_cache=args.verify_cache, blend=args.blend, progress=_progress(args),
                        block_size=args.block_size, lanes=args.lanes, tile_size=args.tile_size,
                        shading=_shading_arg(args.shading), jitter=args.jitter, preintegrated=args.preintegrated)
    if tf is None:
        if args.blend != "composite" and not args.auto_tf:
            from .transfer import grey_ramp_transfer_function
            tf = grey_ramp_transfer_function(renderer.index)
        else:
            tf = _tf_for(args, renderer.index)
    frame = renderer.render(tf, cam, crop=region)
    if args.stats:
        stats = dict(frame.stats, volume=str(args.volume), width=width, height=height, view=[zen, azi],
                     distance=args.distance, device=renderer.rt.describe(),
                     preprocess_seconds=renderer.index.preprocess_seconds, from_cache=bool(renderer.index.from_cache),
                     index=renderer.index.sizes())
        atomic_write(args.stats, lambda f: f.write(json.dumps(stats, indent=1).encode()))
    frame.save(out, background=background, alpha=args.alpha, bits=bits)
    s = frame.stats
    print(f"{out}: {width}x{height}, Phase I {s['phase1_seconds'] * 1e3:.1f} ms, Phase II "
          f"{s['phase2_seconds'] * 1e3:.1f} ms, {s['compositions']} compositions, ESL {s['esl_efficiency']:.1%}")


def cmd_info(args):
    from .preprocess import build_index
    vol = _load(args)
    idx = build_index(vol, subcube=args.subcube, cache=not args.no_cache, progress=_progress(args),
                      verify=args.verify_cache)
    sizes = idx.sizes()
    info = {
        "file": str(args.volume), **(vol.format or {}), "shape_zyx": list(vol.shape), "dtype": str(vol.dtype),
        "spacing_zyx": list(vol.spacing), "value_range": list(vol.value_range), "background": vol.background,
        "gradient_max": idx.gradient_max, "subcube": idx.subcube, "subcube_grid_zyx": list(idx.grid),
        "bono_depth": idx.depth, "bricks": idx.n_bricks, "background_subcubes": int(np.prod(idx.grid)) - idx.n_bricks,
        **sizes, "preprocess_seconds": idx.preprocess_seconds, "from_cache": bool(idx.from_cache),
    }
    if args.json:
        print(json.dumps(info, indent=1))
        return
    mb = lambda b: f"{b / 1e6:.2f} MB"
    fmt = vol.format or {}
    print(f"{info['file']}\n  format {fmt.get('format')} (read by {fmt.get('reader')}), orientation "
          f"{fmt.get('orientation')}\n  shape_zyx {tuple(vol.shape)}  dtype {vol.dtype}  spacing_zyx {vol.spacing}\n"
          f"  values [{vol.value_range[0]:g}, {vol.value_range[1]:g}]  background {vol.background:g}  "
          f"max |grad| {idx.gradient_max:.4g}\n"
          f"  subcubes {idx.subcube}^3 cells, grid {idx.grid}, {idx.n_bricks} indexed, "
          f"{info['background_subcubes']} background; BONO depth {idx.depth}\n"
          f"  index: BONO {mb(sizes['bono_bytes'])} ({sizes['bono_share']:.1%} of data), subcube octrees "
          f"{mb(sizes['octree_bytes'])} ({sizes['octree_share']:.1%}), bricked vertex data "
          f"{mb(sizes['brick_bytes'])} ({sizes['brick_share']:.1%})\n"
          f"  preprocessing {idx.preprocess_seconds:.2f} s" + (" (index loaded from cache)" if idx.from_cache else ""))


def check_outputs_apart(outputs, inputs):
    """OutputFileError where an output (None: not asked for) would overwrite an input file or another
    output: compared after resolving links (and by inode where both exist)."""
    outputs = [o for o in outputs if o]
    seen = []
    for o in outputs:
        for other, role in [(i, "input") for i in inputs if i] + [(p, "output") for p in seen]:
            if _same_file(o, other):
                raise OutputFileError(f"output {o} is also {'the' if role == 'input' else 'another'} {role} "
                                      f"{other}; choose another name")
        seen.append(o)


def _same_file(a, b):
    a, b = str(a), str(b)
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def cmd_histogram(args):
    from .histplot import histogram_figure
    from .io import files_read
    from .preprocess import build_index

    check_output_path(args.output)
    out = Path(args.output)
    if out.suffix.lower() != ".png":
        raise RenderOptionError(f"output {out} must be a .png file")
    if args.tf and args.no_tf:
        raise RenderOptionError("--tf and --no-tf exclude each other")
    if args.no_tf and args.auto_tf:
        raise RenderOptionError("--auto-tf and --no-tf exclude each other")
    if args.tf and args.auto_tf:
        raise RenderOptionError("--tf and --auto-tf exclude each other")
    if args.tf:                                       # a bad TF fails before the volume is read
        from .transfer import TransferFunction
        TransferFunction.from_json(args.tf)
    with files_read() as volume_files:
        vol = _load(args)
    check_outputs_apart([args.output], [args.tf, *volume_files])
    idx = build_index(vol, subcube=args.subcube, cache=not args.no_cache, progress=_progress(args),
                      verify=args.verify_cache)
    tf = None if args.no_tf else _tf_for(args, idx)
    fig = histogram_figure(idx, tf, title=f"{vol.name}: vertices per bin (log)")
    import matplotlib.pyplot as plt
    atomic_write(out, lambda f: fig.savefig(f, format="png"))
    plt.close(fig)
    print(f"{out}: 2-D histogram {idx.histogram.shape[0]}x{idx.histogram.shape[1]} bins"
          + ("" if tf is None else f", transfer function {tf.name} overlaid"))


def cmd_view(args):
    from .viewer.cli import main as view_main
    return view_main(args, lambda: _load(args), _progress(args))


def cmd_selftest(args):
    from .selftest import cli
    return cli(args)


def build_parser():
    p = argparse.ArgumentParser(prog="tilecast", description="Direct volume rendering on CPUs through OpenCL.")
    sub = p.add_subparsers(dest="command", required=True)

    def volume_args(sp):
        sp.add_argument("volume", help=".json sidecar (+ .raw/.raw.gz), .raw/.raw.gz, .npy, .nrrd, .nhdr, .nii(.gz), "
                                       ".tif(f), .mha/.mhd, .zarr, FILE.h5[:/DATASET], .vti, or a DICOM or TIFF "
                                       "folder (docs/formats.md)")
        sp.add_argument("--series", default=None, metavar="UID",
                        help="the DICOM series to read when the folder holds several (SeriesInstanceUID)")
        sp.add_argument("--level", type=int, default=None,
                        help="OME-Zarr multiscale level (default 0, the finest)")
        sp.add_argument("--background", type=float, default=None,
                        help="value of empty space, left out of the automatic TF's statistics (default: the minimum)")
        sp.add_argument("--subcube", type=int, default=DEFAULT_SUBCUBE,
                        help=f"subcube size in cells, {_or(SUBCUBE_SIZES)} (default {DEFAULT_SUBCUBE})")
        sp.add_argument("--no-cache", action="store_true", help="do not read or write the index cache")
        sp.add_argument("--verify-cache", action="store_true",
                        help="hash the data and check every cached array, even when the file is unchanged")
        sp.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bars (they are drawn only when stderr is a terminal)")

    r = sub.add_parser("render", help="render an image")
    volume_args(r)
    r.add_argument("-o", "--output", required=True,
                   help="output .png (8-bit RGB unless --alpha / --16bit) or .npy (the float32 (H, W, 4) "
                        "premultiplied image)")
    r.add_argument("--tf", help="transfer function JSON (default: derived from the 2-D histogram)")
    r.add_argument("--auto-tf", choices=("boundary", "ramp"), default=None,
                   help="method of the automatic TF used without --tf (default boundary)")
    r.add_argument("--background-color", default=None, metavar="R,G,B",
                   help="composite over this colour, R,G,B in [0, 1] or #rrggbb (default black)")
    r.add_argument("--alpha", action="store_true",
                   help="write an RGBA PNG (straight, un-premultiplied colour) instead of RGB over a background")
    r.add_argument("--16bit", dest="bits16", action="store_true", help="write a 16-bit PNG")
    r.add_argument("--view", type=_view, default=(45.0, 102.0), help="ZENITH,AZIMUTH in degrees (default 45,102)")
    r.add_argument("--distance", default="far", help="far, close or a distance in world units (default far)")
    r.add_argument("--size", type=_size, default=(512, 512), help="N or WxH pixels (default 512)")
    r.add_argument("--fov", type=float, default=30.0, help="vertical field of view in degrees (default 30)")
    r.add_argument("--target", type=_numbers("--target", ("x", "y", "z")), default=None, metavar="X,Y,Z",
                   help="look at this point (world coordinates) instead of the box centre; the eye moves with "
                        "it (a pan, as in tilecast view)")
    r.add_argument("--k", type=int, default=70, help="Phase I list length bound; 0 = image order (default 70)")
    r.add_argument("--block-size", type=int, default=None,
                   help="side in cells of the smallest block Phase I lists: the subcube size times a power "
                        "of two (default: chosen per transfer function; the image is the same)")
    r.add_argument("--tile-size", type=int, choices=TILE_SIZES, default=DEFAULT_TILE,
                   help=f"pixels per side of the screen tiles that get one Phase I block list: {_or(TILE_SIZES)} "
                        f"(default {DEFAULT_TILE}, the paper's; larger: less Phase I work, the same image)")
    r.add_argument("--lanes", type=int, choices=LANE_CHOICES, default=None,
                   help=f"samples of a ray per vector step: {_or(LANE_CHOICES)} (default: the fastest for the "
                        "device, probed once and cached; the image is the same)")
    r.add_argument("--no-probe", action="store_true",
                   help=f"without --lanes, take the fixed default ({LANES_CPU} on CPU devices, 1 elsewhere) "
                        "instead of probing the device (as TILECAST_PROBE=0)")
    r.add_argument("--crop", type=_numbers("--crop", ("x0", "x1", "y0", "y1", "z0", "z1")), default=None,
                   metavar="X0,X1,Y0,Y1,Z0,Z1", help="render only the samples inside this box (world coordinates)")
    r.add_argument("--clip", type=_numbers("--clip", ("px", "py", "pz", "nx", "ny", "nz")), action="append",
                   metavar="PX,PY,PZ,NX,NY,NZ", help="clipping plane through point P keeping the side normal N "
                   "points to, (p - P).N >= 0; repeatable, at most 6")
    r.add_argument("--step", type=float, default=0.5, help="sample step in smallest voxel spacings (default 0.5)")
    r.add_argument("--ert", type=float, default=0.99, help="early ray termination opacity (default 0.99)")
    r.add_argument("--device", default=None, help="OpenCL device: substring of its name or P:D (default: PoCL CPU)")
    r.add_argument("--stats", help="write frame counters and timings to this JSON file")
    r.add_argument("--blend", choices=BLEND_NAMES, default=BLEND_NAMES[0],
                   help="compositing (default), maximum or minimum intensity projection "
                        "(projections default to a grey ramp TF)")
    r.add_argument("--shading", nargs="?", const="on", default=None, metavar="KEY=V,...",
                   help="Blinn-Phong headlight shading; optional ambient=,diffuse=,specular=,shininess=")
    r.add_argument("--jitter", type=int, default=None, metavar="SEED",
                   help="offset ray starts per pixel by a seeded hash (removes wood-grain at coarse steps)")
    r.add_argument("--preintegrated", action="store_true",
                   help="pre-integrated classification (fewer artifacts at coarse --step)")
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("info", help="volume and index facts")
    volume_args(i)
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=cmd_info)

    h = sub.add_parser("histogram", help="2-D histogram (density x gradient magnitude), log scale, with a TF overlaid")
    volume_args(h)
    h.add_argument("-o", "--output", required=True, help="output PNG")
    h.add_argument("--tf", help="transfer function JSON to overlay (default: the automatic TF that "
                                "`tilecast render` would use)")
    h.add_argument("--auto-tf", choices=("boundary", "ramp"), default=None,
                   help="overlay this automatic TF instead (default boundary)")
    h.add_argument("--no-tf", action="store_true", help="the histogram alone, no TF overlay")
    h.set_defaults(func=cmd_histogram)

    v = sub.add_parser("view", help="interactive viewer in the browser: orbit, 2-D TF editing over the histogram")
    volume_args(v)
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=int, default=8765, help="port (default 8765; 0: any free port)")
    v.add_argument("--open", action="store_true", help="open the page in the default web browser")
    v.add_argument("--device", default=None, help="OpenCL device, as for render")
    v.set_defaults(func=cmd_view)

    st = sub.add_parser("selftest", help="qualify an OpenCL device: small scenes in every kernel variant against "
                                         "the float64 reference, struct layouts, task counter, determinism")
    from .selftest import add_arguments
    add_arguments(st)
    st.set_defaults(func=cmd_selftest)

    sub.add_parser("bench", help="the paper's benchmark tables (tilecast bench --help)", add_help=False)
    return p


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bench"]:  # its own argument parser lives with the benchmark
        from .bench.run import main as bench_main
        return bench_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            # A reader's warning (an oblique volume rendered in voxel space) as one line, like errors.
            warnings.showwarning = lambda message, *_, **__: print(f"tilecast: warning: {message}", file=sys.stderr)
            code = args.func(args)
    except TilecastError as e:
        print(f"tilecast: error: {e}", file=sys.stderr)
        return 2
    except MemoryError:
        print("tilecast: error: out of memory (try a smaller --size or volume)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Outputs and cache files are written under temporary names, already removed on the way up.
        # A kernel may still run on the device threads: leave at once rather than wait for it.
        print("tilecast: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return code or 0


if __name__ == "__main__":
    sys.exit(main())
