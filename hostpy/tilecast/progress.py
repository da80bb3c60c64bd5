"""Progress bars for the steps that take seconds or more on large volumes (hashing the data,
preprocessing its slabs, writing the index cache, classifying millions of octree leaves for a new
transfer function): tqdm on stderr, only when stderr is a terminal and not asked to be quiet."""
from __future__ import annotations

import sys


def progress_bar(quiet=False, stream=None):
    """A callable (iterable, description, total=None) -> iterable for build_index's `progress`, or
    None when no bar should be drawn."""
    stream = stream or sys.stderr
    if quiet or not (hasattr(stream, "isatty") and stream.isatty()):
        return None
    from tqdm import tqdm

    def wrap(iterable, description, total=None):
        return tqdm(iterable, desc=description, total=total, file=stream, leave=False, unit="step",
                    dynamic_ncols=True)
    return wrap
