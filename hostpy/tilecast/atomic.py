"""Writing files so that a failure never leaves a partial one: a temporary name beside the target,
renamed into place once complete.

What an output name may be: a new file in a writable folder, or an existing regular file we may
write (it is replaced). A symbolic link is followed: the file it points to is replaced and the link
stays. A directory, a device node, a FIFO or a socket is refused, and so is a read-only file."""
from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

from .errors import OutputFileError

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


# What atomic_write's temporary name adds to the output's: a leading ".", mkstemp's 8 random
# characters and ".tmp".
_TEMP_NAME_EXTRA = 13


def check_output_path(path):
    """The path to write for output `path` (a link resolved to its target), or OutputFileError
    naming what is wrong; checked before any expensive work."""
    text = os.fspath(path)
    # pathlib drops a trailing "/" or "/.": "x.png/" would otherwise write the file x.png.
    if not text or text.endswith((os.sep, os.sep + ".")) or text in (".", ".."):
        raise OutputFileError(f"output {text!r} names a folder, not a file")
    path = Path(text)
    try:
        target = Path(os.path.realpath(path)) if path.is_symlink() else path
        parent = target.parent if str(target.parent) else Path(".")
        parent_is_dir = parent.is_dir()
        st = os.stat(target) if os.path.lexists(target) else None
        name_max = os.pathconf(parent, "PC_NAME_MAX") if parent_is_dir else None
    except OSError as e:
        raise OutputFileError(f"cannot check output {path}: {e.strerror}") from None
    if name_max is not None and len(os.fsencode(target.name)) + _TEMP_NAME_EXTRA > name_max:
        raise OutputFileError(f"output name {target.name[:40]}... is {len(os.fsencode(target.name))} bytes long; "
                              f"at most {name_max - _TEMP_NAME_EXTRA} fit in {parent}")
    if not parent_is_dir:
        raise OutputFileError(f"output folder {parent} of {path.name} does not exist")
    if st is not None:
        kind = next((what for test, what in _KINDS if test(st.st_mode)), None)
        if kind:
            raise OutputFileError(f"output {path} is {kind}, not a regular file")
        # The write bits, not only access(): root may write anything, but a file made read-only was meant to stay.
        if not st.st_mode & 0o222 or not os.access(target, os.W_OK):
            raise OutputFileError(f"output {path} exists and is read-only (mode {stat.S_IMODE(st.st_mode):04o}); "
                                  f"remove it or choose another name")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputFileError(f"cannot write into folder {parent} (permission denied)")
    return target


def atomic_write(path, write):
    """Call write(binary file object) on a temporary file beside path, then rename it to path.
    Any failure of the file system (a full disk, a folder made read-only meanwhile) is an
    OutputFileError naming the file; the temporary file is removed whatever happened."""
    target = check_output_path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix="." + target.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            write(f)
        # mkstemp makes the file private (0600); give it the mode open() would have: 0666 & ~umask.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
        tmp = None
    except OSError as e:
        raise OutputFileError(f"could not write {path}: {e.strerror or e}") from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
