"""Procedural volumes with known structure, for tests, benchmarks and demos: every one is
deterministic (seeded), of any size, and returned as a Volume."""
from __future__ import annotations

import math

import numpy as np

from .volume import Volume


def smooth_noise(rng, shape, sigma):
    """Gaussian-filtered white noise (periodic FFT convolution, sigma in voxels), scaled to [0, 1]."""
    noise = rng.standard_normal(shape)
    freqs = np.meshgrid(*[np.fft.fftfreq(n) for n in shape], indexing="ij")
    k2 = sum(f * f for f in freqs)
    field = np.fft.ifftn(np.fft.fftn(noise) * np.exp(-2.0 * (math.pi * sigma) ** 2 * k2)).real
    field -= field.min()
    return field / field.max()


def marschner_lobb(n=41, f_m=6.0, alpha=0.25, name=None):
    """The Marschner-Lobb test signal on [-1, 1]^3 (float32 in [0, 1]): thin concentric ripples that
    show sampling and reconstruction artifacts."""
    z, y, x = np.meshgrid(*[np.linspace(-1.0, 1.0, n)] * 3, indexing="ij")
    rho_r = np.cos(2 * math.pi * f_m * np.cos(math.pi * np.sqrt(x * x + y * y) / 2))
    field = (1.0 - np.sin(math.pi * z / 2) + alpha * (1.0 + rho_r)) / (2.0 * (1.0 + alpha))
    return Volume(field.astype(np.float32), name=name or f"marschner_lobb{n}")


def spherical_shell(n=40, radius=None, width=None, noise=3.0, seed=0, name=None):
    """uint8 Gaussian shell around the centre (radius and width in voxels) over faint smooth noise."""
    radius = 0.3 * n if radius is None else radius
    width = 0.075 * n if width is None else width
    c = (n - 1) / 2.0
    z, y, x = np.meshgrid(*[np.arange(n, dtype=np.float64) - c] * 3, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    field = 220.0 * np.exp(-(((r - radius) / width) ** 2))
    if noise:
        field += noise * smooth_noise(np.random.default_rng(seed), (n, n, n), 1.5)
    return Volume(np.clip(np.rint(field), 0, 255).astype(np.uint8), name=name or f"shell{n}")


def nested_shells(n=256, shells=3, seed=0, name=None):
    """uint8 nested noisy spherical shells filling a ball, zero outside: a paper-sized synthetic scene
    of any n^3 with background to skip, semi-transparent boundaries and occlusion."""
    rng = np.random.default_rng(seed)
    ax = (np.arange(n, dtype=np.float32) - (n - 1) / 2) / (n / 2)
    r = np.sqrt(ax[:, None, None] ** 2 + ax[None, :, None] ** 2 + ax[None, None, :] ** 2)
    field = 0.5 + 0.5 * np.cos(r * 2 * shells * np.pi)
    field *= r < 0.95
    field += 0.05 * rng.random(field.shape, dtype=np.float32) * (r < 0.95)
    return Volume(np.clip(field * 255, 0, 255).astype(np.uint8), name=name or f"shells{n}")
