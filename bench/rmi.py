"""An RMI-like mixing-layer volume of any size (the paper's largest data set is a Richtmyer-Meshkov
instability, 2048 x 2048 x 1920 bytes): a heavy fluid over a light one, their interface perturbed by
random modes that have grown into rounded bubbles (light fluid rising) and narrow spikes (heavy fluid
falling), and small-scale mixing inside the layer.

    python -m tilecast.bench.rmi --shape 1920,2048,2048 --out DIR [--seed 0]

writes DIR/rmi_<nz>x<ny>x<nx>.raw (uint8, x fastest) and its JSON sidecar, one z slice at a time, so
generating the 7.5 GB case needs memory for a few slices only. Deterministic for a given seed.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from .run import integer, shape_zyx


def _modes(rng, n, kmin, kmax):
    """n random 2-D wave vectors with |k| in [kmin, kmax] (radians per unit length), phases, weights ~ 1/|k|."""
    k = rng.uniform(kmin, kmax, n)
    theta = rng.uniform(0, 2 * math.pi, n)
    return np.stack([k * np.cos(theta), k * np.sin(theta)], 1), rng.uniform(0, 2 * math.pi, n), 1.0 / k


class MixingLayer:
    """Density in [0, 1] at integer voxel positions of a (nz, ny, nx) grid, one z slice at a time."""

    def __init__(self, shape, seed=0, amplitude=0.12, width=0.02, modes=24, turbulence=8):
        self.nz, self.ny, self.nx = shape
        rng = np.random.default_rng(seed)
        # Coordinates in units of the x extent, so the structure scales with the grid.
        self.scale = 1.0 / max(self.nx - 1, 1)
        y = np.arange(self.ny) * self.scale
        x = np.arange(self.nx) * self.scale
        wv, phase, w = _modes(rng, modes, 2 * math.pi * 2, 2 * math.pi * 12)
        h = np.zeros((self.ny, self.nx))
        for (kx, ky), p, a in zip(wv, phase, w):
            h += a * np.cos(kx * x[None, :] + ky * y[:, None] + p)
        h /= np.abs(h).max()
        # Nonlinear growth: positive excursions become broad bubbles, negative ones narrow spikes.
        self.height = np.where(h > 0, amplitude * np.sqrt(np.maximum(h, 0)), -1.6 * amplitude * h * h) \
            + 0.5 * (self.nz - 1) * self.scale
        self.width = width
        turb = list(zip(*_modes(rng, turbulence, 2 * math.pi * 20, 2 * math.pi * 60)))
        turb_kz = rng.uniform(2 * math.pi * 20, 2 * math.pi * 60, turbulence)
        # cos(a + kz z) = cos a cos kz z - sin a sin kz z: the (y, x) phases are tabulated once, so a
        # slice costs a few multiply-adds per mode instead of a cosine (0.8 s -> 0.1 s per 2048^2 slice).
        norm = 0.6 / sum(a for _, _, a in turb)
        self.turb_cos = np.empty((turbulence, self.ny, self.nx), np.float32)
        self.turb_sin = np.empty_like(self.turb_cos)
        for m, ((kx, ky), p, _) in enumerate(turb):
            phase_yx = kx * x[None, :] + ky * y[:, None] + p
            self.turb_cos[m], self.turb_sin[m] = np.cos(phase_yx), np.sin(phase_yx)
        self.turb_weight = np.array([a for _, _, a in turb]) * norm
        self.turb_kz = turb_kz

    def slice(self, z):
        zc = z * self.scale
        # Signed distance (in z) to the interface, blurred by mixing: 1 heavy (above), 0 light.
        d = ((zc - self.height) / self.width).astype(np.float32)
        noise = np.zeros_like(d)
        for m in range(len(self.turb_kz)):
            noise += np.float32(self.turb_weight[m] * math.cos(self.turb_kz[m] * zc)) * self.turb_cos[m]
            noise -= np.float32(self.turb_weight[m] * math.sin(self.turb_kz[m] * zc)) * self.turb_sin[m]
        mixing = np.exp(-0.5 * d * d)                     # turbulence lives inside the layer
        rho = 0.5 * (1 + np.tanh(d + 2.5 * noise * mixing))
        return rho

    def slice_uint8(self, z):
        # Light fluid 40, heavy 200: both are non-background, as in the simulation.
        return np.clip(np.rint(40 + 160 * self.slice(z)), 0, 255).astype(np.uint8)


def write_volume(shape, out_dir, seed=0, name=None):
    """Write NAME.raw and NAME.json into out_dir (temporary names, renamed when complete)."""
    nz, ny, nx = shape
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = name or f"rmi_{nz}x{ny}x{nx}"
    field = MixingLayer(shape, seed=seed)
    raw, meta = out_dir / f"{name}.raw", out_dir / f"{name}.json"
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix="." + raw.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            for z in range(nz):
                f.write(field.slice_uint8(z).tobytes())
        os.replace(tmp, raw)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    spec = {"name": name, "shape_zyx": [nz, ny, nx], "dtype": "uint8", "spacing_zyx": [1.0, 1.0, 1.0],
            "data_file": raw.name, "description": f"RMI-like mixing layer (tilecast.bench.rmi, seed {seed})"}
    from tilecast.atomic import atomic_write
    atomic_write(meta, lambda f: f.write(json.dumps(spec, indent=1).encode()))
    return meta


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.rmi", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shape", type=shape_zyx(2), default=(256, 256, 256),
                   help="nz,ny,nx (the paper's case: 1920,2048,2048)")
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=integer(0), default=0)
    args = p.parse_args(argv)
    print(write_volume(args.shape, args.out, args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
