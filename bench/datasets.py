"""Benchmark datasets: the paper-like real volumes of ../shared/data when present, and generated
ones of any size. Each comes with a fixed transfer function: the automatic one that
`tilecast render` uses (derived from the volume's 2-D histogram, deterministic)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

PAPER_DATASETS = ("bonsai", "engine", "embryo", "lidc2_chest_ct", "mr_head", "tooth")


def data_dir(explicit=None):
    """--data, else $TILECAST_DATA, else ../shared/data beside the source checkout; None if absent."""
    for cand in (explicit, os.environ.get("TILECAST_DATA"), Path(__file__).resolve().parents[1].parent / "shared" / "data"):
        if cand and (Path(cand) / "bonsai.json").exists():
            return Path(cand)
    return None


def load_dataset(name, folder):
    import tilecast as tc
    return tc.load(Path(folder) / f"{name}.json")


def generated_sphere_shells(n, seed=0):
    """A paper-sized synthetic volume: nested noisy spherical shells (uint8), any size n^3."""
    import tilecast as tc
    rng = np.random.default_rng(seed)
    ax = (np.arange(n, dtype=np.float32) - (n - 1) / 2) / (n / 2)
    r = np.sqrt(ax[:, None, None] ** 2 + ax[None, :, None] ** 2 + ax[None, None, :] ** 2)
    field = 0.5 + 0.5 * np.cos(r * 6 * np.pi)
    field *= r < 0.95
    field += 0.05 * rng.random(field.shape, dtype=np.float32)
    data = np.clip(field * 255, 0, 255).astype(np.uint8)
    return tc.Volume(data, name=f"shells{n}")
