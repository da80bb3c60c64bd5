"""Frame: one rendered image and the counters of the frame that made it, and the image files it
writes (8- or 16-bit PNG, RGB over a background colour or RGBA, or the float image as .npy)."""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import RenderOptionError

FORMATS = ("png", "npy")


def parse_colour(text, option="--background-color"):
    """'R,G,B' with components in [0, 1], or '#rrggbb' -> (r, g, b) floats; RenderOptionError naming
    `option` otherwise."""
    s = str(text).strip()
    want = f"{option} wants R,G,B with components in [0, 1] or #rrggbb, got {text!r}"
    if s.startswith("#"):
        h = s[1:]
        if len(h) != 6 or any(c not in "0123456789abcdefABCDEF" for c in h):
            raise RenderOptionError(want)
        return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
    parts = s.split(",")
    if len(parts) != 3:
        raise RenderOptionError(want)
    try:
        rgb = tuple(float(p) for p in parts)
    except ValueError:
        raise RenderOptionError(want) from None
    if not all(np.isfinite(v) and 0.0 <= v <= 1.0 for v in rgb):
        raise RenderOptionError(want)
    return rgb


def check_background(background, option="background"):
    """None, an (r, g, b) sequence in [0, 1], or a string parse_colour accepts -> None or 3 floats."""
    if background is None:
        return None
    if isinstance(background, str):
        return parse_colour(background, option)
    try:
        rgb = tuple(float(v) for v in background)
    except (TypeError, ValueError):
        raise RenderOptionError(f"{option} must be (r, g, b) in [0, 1], got {background!r}") from None
    if len(rgb) != 3 or not all(np.isfinite(v) and 0.0 <= v <= 1.0 for v in rgb):
        raise RenderOptionError(f"{option} must be (r, g, b) in [0, 1], got {background!r}")
    return rgb


def output_format(path, fmt=None):
    """'png' or 'npy' from `fmt` or the suffix of `path`; RenderOptionError for anything else."""
    fmt = (fmt or Path(path).suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise RenderOptionError(f"output {path} must be a .png or .npy file")
    return fmt


def check_save_options(path, background=None, alpha=False, bits=8, fmt=None):
    """Validate what Frame.save would be asked (before any rendering): returns (format, background)."""
    fmt = output_format(path, fmt)
    bg = check_background(background, "--background-color")
    if bits not in (8, 16):
        raise RenderOptionError(f"--16bit: PNG bit depth must be 8 or 16, got {bits!r}")
    if fmt == "npy" and (bg is not None or alpha or bits != 8):
        opt = "--background-color" if bg is not None else ("--alpha" if alpha else "--16bit")
        raise RenderOptionError(f"{opt} does not apply to .npy output {path} (it holds the float (C, A) image "
                                "as rendered)")
    if alpha and bg is not None:
        raise RenderOptionError("--alpha and --background-color exclude each other (an RGBA PNG keeps the "
                                "transparency for whatever it is later composited over)")
    return fmt, bg


# zlib level of every PNG written: on rendered frames 4 encodes about 3x faster than 6 for 2 % more bytes.
PNG_COMPRESS_LEVEL = 4


def png_bytes(pixels):
    """A PNG file (bytes) of an (H, W, 3 or 4) uint8 or uint16 array: colour type RGB or RGBA, bit
    depth 8 or 16 (big-endian samples, as PNG wants), no filtering, zlib level PNG_COMPRESS_LEVEL."""
    a = np.asarray(pixels)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"png_bytes wants (H, W, 3|4) uint8 or uint16, got {a.shape} {a.dtype}")
    h, w, c = a.shape
    depth = 8 * a.dtype.itemsize
    rows = np.ascontiguousarray(a.astype(a.dtype.newbyteorder(">"))).reshape(h, w * c).view(np.uint8)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, depth, 6 if c == 4 else 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw.tobytes(), PNG_COMPRESS_LEVEL))
            + chunk(b"IEND", b""))


def quantise(x, bits=8):
    """[0, 1] floats -> uint8 / uint16 by round(clip(x) * (2^bits - 1))."""
    top = (1 << bits) - 1
    q = np.floor(np.clip(np.asarray(x, np.float64), 0.0, 1.0) * top + 0.5)
    return q.astype(np.uint8 if bits == 8 else np.uint16)


class Frame:
    """A rendered image: rgba (H, W, 4) float32 holding (C, A), colour C premultiplied by the
    accumulated opacity A (i.e. the image over black), and counters."""

    def __init__(self, rgba, stats):
        self.rgba, self.stats = rgba, stats

    def composite(self, background=None):
        """(H, W, 3) float64: C + (1 - A) * background (black when None), computed in float64."""
        c = self.rgba[..., :3].astype(np.float64)
        if background is None:
            return c
        bg = np.asarray(check_background(background), np.float64)
        return c + (1.0 - self.rgba[..., 3:4].astype(np.float64)) * bg

    def straight_rgba(self):
        """(H, W, 4) float64: colour un-premultiplied (C / A, 0 where A = 0, clipped to [0, 1]) and A,
        the convention of RGBA PNG (a viewer computes colour * A + (1 - A) * background)."""
        c = self.rgba[..., :3].astype(np.float64)
        a = self.rgba[..., 3:4].astype(np.float64)
        out = np.empty(self.rgba.shape, np.float64)
        out[..., :3] = np.clip(np.divide(c, a, out=np.zeros_like(c), where=a > 0), 0.0, 1.0)
        out[..., 3:] = np.clip(a, 0.0, 1.0)
        return out

    def to_uint8(self, background=None):
        return quantise(self.composite(background), 8)

    def pixels(self, background=None, alpha=False, bits=8):
        """The integer pixels save() writes: (H, W, 3) colour over `background` or (H, W, 4) straight RGBA."""
        if alpha:
            if background is not None:
                raise RenderOptionError("alpha and background exclude each other")
            return quantise(self.straight_rgba(), bits)
        return quantise(self.composite(background), bits)

    def to_png(self, background=None):
        """The 8-bit RGB PNG that save() writes (over `background`, black by default), as bytes."""
        import io
        from PIL import Image
        buf = io.BytesIO()
        Image.fromarray(self.pixels(check_background(background)), "RGB").save(
            buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
        return buf.getvalue()

    def _repr_png_(self):
        """Jupyter and IPython show a Frame as its image (over black)."""
        return self.to_png()

    def save(self, path, background=None, alpha=False, bits=8, format=None):
        """Write the image; the format follows `format` or the suffix of `path`:
        .png: 8-bit (bits=8) or 16-bit (bits=16) PNG, RGB of C + (1 - A) * background (black by
              default) or, with alpha=True, RGBA with straight (un-premultiplied) colour C / A;
        .npy: the float32 (H, W, 4) array frame.rgba as it is (premultiplied C, A).
        Written to a temporary name beside path and renamed: a failure leaves no partial file."""
        fmt, bg = check_save_options(path, background, alpha, bits, format)
        if fmt == "npy":
            data = np.ascontiguousarray(self.rgba, dtype=np.float32)
            atomic_write(path, lambda f: np.save(f, data, allow_pickle=False))
            return
        px = self.pixels(bg, alpha, bits)
        if bits == 8:
            from PIL import Image
            img = Image.fromarray(px, "RGBA" if alpha else "RGB")
            atomic_write(path, lambda f: img.save(f, format="PNG", compress_level=PNG_COMPRESS_LEVEL))
        else:                                   # Pillow writes no 16-bit colour PNG: our own encoder
            blob = png_bytes(px)
            atomic_write(path, lambda f: f.write(blob))
