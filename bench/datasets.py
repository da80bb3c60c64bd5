"""Benchmark datasets: the paper-like real volumes of ../shared/data when present, and generated
ones of any size. Each comes with a fixed transfer function: the automatic one that
`tilecast render` uses (derived from the volume's 2-D histogram, deterministic)."""
from __future__ import annotations

import os
from pathlib import Path


PAPER_DATASETS = ("bonsai", "engine", "embryo", "lidc2_chest_ct", "mr_head", "tooth")


def data_dir(explicit=None):
    """--data, else $TILECAST_DATA, else ../shared/data beside the source checkout; None if absent.
    A given --data is taken as it is (its datasets are checked by name), never passed over."""
    if explicit:
        return Path(explicit)
    for cand in (os.environ.get("TILECAST_DATA"), Path(__file__).resolve().parents[1].parent / "shared" / "data"):
        if cand and (Path(cand) / "bonsai.json").exists():
            return Path(cand)
    return None


def load_dataset(name, folder):
    import tilecast as tc
    return tc.load(Path(folder) / f"{name}.json")


def is_generated_name(name):
    """shellsN names a generated N^3 volume (bench.scaling's --dataset, Table V's workers)."""
    return name.startswith("shells") and name[6:].isdigit()


def generated(n):
    """A generated n^3 volume (nested noisy shells, tilecast.procedural) for paper-like sizes."""
    from tilecast.procedural import nested_shells
    return nested_shells(n)
