"""Writing files so that a failure never leaves a partial one: a temporary name beside the target,
renamed into place once complete."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import RenderOptionError


def check_output_path(path):
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise RenderOptionError(f"output folder {parent} of {path.name} does not exist")
    return path


def atomic_write(path, write):
    """Call write(binary file object) on a temporary file beside path, then rename it to path."""
    path = check_output_path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        # mkstemp makes the file private (0600); give it the mode open() would have: 0666 & ~umask.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
