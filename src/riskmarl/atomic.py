"""Atomic writes: a file is written beside its target and renamed over it, so a reader sees
the old file or the new one, never half of one, and with the mode the user's umask gives."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0o022)  # the only way to read it is to set it
    os.umask(mask)
    return mask


# mkstemp makes its file 0600; the file it becomes gets the mode a plain open() would give
FILE_MODE = 0o666 & ~_umask()
TEMP_GLOB = ".*.tmp"  # what atomic_write leaves behind when the process is killed mid-write


def atomic_write(path: Path, write) -> None:
    """Write ``path`` through ``write(binary file)`` into a temp file beside it, then rename:
    a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_temp_files(folder: Path) -> None:
    """Delete the temp files that a killed :func:`atomic_write` left in ``folder``."""
    for tmp in Path(folder).glob(TEMP_GLOB):
        tmp.unlink(missing_ok=True)
