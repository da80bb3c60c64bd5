"""A contact sheet of every dataset in ../shared/data rendered with its automatic transfer function,
so that a person can see at a glance that each one looks right.

    python -m tilecast.bench.gallery --out DIR [--data FOLDER] [--size 384] [--names a,b] [--auto-tf boundary]

Writes DIR/NAME.png (the render, far view 45,102, what `tilecast render` gives without --tf),
DIR/NAME_hist.png (its 2-D histogram with the TF overlaid), DIR/gallery.png (the renders, labelled)
and DIR/histograms.png (the histograms, labelled), and prints per dataset the share of pixels the
volume covers and their mean opacity (a black square covers nothing; a white or foggy box covers
nearly everything)."""
from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path


from tilecast.atomic import atomic_write

from .datasets import data_dir
from .run import integer, view_angles

MAX_SIZE = 512


def _font(size):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:                                    # Pillow < 10.1: the bitmap font, fixed size
        return ImageFont.load_default()


def contact_sheet(cells, cell_size, columns=5, title=""):
    """PIL image: cells [(label lines, PIL image)] in a grid, each image scaled to fit cell_size
    (N for a square, or (W, H))."""
    from PIL import Image, ImageDraw
    cw_img, ch_img = (cell_size, cell_size) if isinstance(cell_size, int) else cell_size
    pad, line = 6, max(12, min(cw_img, ch_img) // 22)
    font, small = _font(line), _font(max(10, line - 3))
    n_lines = max((len(lines) for lines, _ in cells), default=1)
    label_h = pad + line + (n_lines - 1) * (line - 1) + pad
    title_h = (line + 2 * pad) if title else 0
    cols = max(1, min(columns, len(cells)))
    rows = -(-len(cells) // cols)
    cw, ch = cw_img + pad, ch_img + label_h + pad
    sheet = Image.new("RGB", (cols * cw + pad, title_h + rows * ch + pad), (28, 28, 32))
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad, pad), title, fill=(235, 235, 235), font=font)
    for k, (lines, img) in enumerate(cells):
        x = pad + (k % cols) * cw
        y = title_h + pad + (k // cols) * ch
        thumb = img.convert("RGB")
        thumb.thumbnail((cw_img, ch_img))
        top = y + label_h - pad
        sheet.paste((0, 0, 0), (x, top, x + cw_img, top + ch_img))
        sheet.paste(thumb, (x + (cw_img - thumb.width) // 2, top + (ch_img - thumb.height) // 2))
        ty = y
        for j, text in enumerate(lines):
            draw.text((x + 2, ty), text, fill=(255, 255, 255) if j == 0 else (185, 185, 185),
                      font=font if j == 0 else small)
            ty += line if j == 0 else line - 1
    return sheet


def coverage(frame):
    """(share of pixels with opacity > 0.02, their mean opacity)."""
    a = frame.rgba[..., 3]
    seen = a > 0.02
    return float(seen.mean()), float(a[seen].mean()) if seen.any() else 0.0


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.gallery", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--data", default=None, help="folder of NAME.json volumes (default ../shared/data)")
    p.add_argument("--size", type=integer(8, MAX_SIZE), default=384,
                   help=f"render size in pixels, at most {MAX_SIZE} (default 384)")
    p.add_argument("--names", default="", help="comma list of dataset names (default: every NAME.json)")
    p.add_argument("--auto-tf", default="boundary", choices=("boundary", "ramp"), help="automatic TF method")
    p.add_argument("--view", type=view_angles, default=(45.0, 102.0), help="ZENITH,AZIMUTH (default 45,102)")
    p.add_argument("--device", default=None)
    return p.parse_args(argv)


def main(argv=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    import tilecast as tc
    from tilecast.histplot import histogram_figure
    from tilecast.transfer import auto_transfer_function

    args = parse_args(argv)
    folder = data_dir(args.data)
    if folder is None:
        print("gallery: no data folder (give --data or set TILECAST_DATA)", file=sys.stderr)
        return 2
    names = [n for n in args.names.split(",") if n] or sorted(p.stem for p in folder.glob("*.json"))
    zen, azi = args.view
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    renders, hists = [], []
    for name in names:
        t0 = time.perf_counter()
        vol = tc.load(folder / f"{name}.json")
        renderer = tc.Renderer(vol, device=args.device)
        tf = auto_transfer_function(renderer.index, args.auto_tf)
        cam = tc.Camera.paper_view(vol, zenith=zen, azimuth=azi, distance="far", width=args.size, height=args.size)
        frame = renderer.render(tf, cam)
        frame.save(out / f"{name}.png")
        cov, mean_a = coverage(frame)
        fig = histogram_figure(renderer.index, tf, title=f"{name}: vertices per bin (log)", size=(5.2, 4.2), dpi=100)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        atomic_write(out / f"{name}_hist.png", lambda f: f.write(buf.getvalue()))
        shape = "x".join(str(s) for s in vol.shape)
        ms = (frame.stats["phase1_seconds"] + frame.stats["phase2_seconds"]) * 1e3
        lines = [name, f"{shape} {vol.dtype}  {ms:.0f} ms", f"covers {cov:.0%}, mean opacity {mean_a:.2f}"]
        renders.append((lines, Image.open(out / f"{name}.png")))
        hists.append(([name], Image.open(io.BytesIO(buf.getvalue()))))
        print(f"{name}: {shape} {vol.dtype}, covers {cov:.1%} of the image, mean opacity {mean_a:.2f} "
              f"({time.perf_counter() - t0:.1f} s)")
    title = (f"tilecast: automatic TF ({args.auto_tf}), far view {zen:g},{azi:g}, {args.size}x{args.size}, "
             f"{len(names)} datasets from {folder}")
    sheet = contact_sheet(renders, min(args.size, 256), title=title)
    atomic_write(out / "gallery.png", lambda f: sheet.save(f, format="PNG"))
    hsheet = contact_sheet(hists, (390, 315), title="2-D histograms (log, grey) with the automatic TF overlaid")
    atomic_write(out / "histograms.png", lambda f: hsheet.save(f, format="PNG"))
    print(f"{out / 'gallery.png'}, {out / 'histograms.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
