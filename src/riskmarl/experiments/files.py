"""Atomic files: pytrees as plain ``.npz`` (no pickle), JSON and CSV via temp file + rename
(:mod:`riskmarl.atomic`); and the checks that an output path the user gave can be written,
made before any work."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from riskmarl.atomic import FILE_MODE, atomic_write
from riskmarl.errors import CheckpointError, UsageError


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()))


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text.encode()))


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    atomic_write(path, lambda f: np.savez(f, **arrays))


def save_pytree(path: Path, tree: Any, meta: dict) -> None:
    """Every leaf as ``leaf_00000``.. in order, plus ``meta`` as a JSON string."""
    leaves = jax.tree_util.tree_leaves(tree)
    arrays = {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays["meta"] = np.array(json.dumps(meta))
    write_npz(path, arrays)


def read_meta(path: Path) -> dict:
    """The ``meta`` of a file written by :func:`save_pytree`, without loading its arrays."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt ({type(e).__name__}: {e})") from None


def load_pytree(path: Path, template: Any) -> tuple[Any, dict]:
    """Restore a pytree saved by :func:`save_pytree` into the structure of ``template``
    (arrays or ShapeDtypeStructs), checking every shape and dtype."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            leaves_t, treedef = jax.tree_util.tree_flatten(template)
            names = sorted(k for k in data.files if k.startswith("leaf_"))
            if len(names) != len(leaves_t):
                raise CheckpointError(
                    f"checkpoint {path} holds {len(names)} arrays, this configuration needs {len(leaves_t)}"
                )
            leaves = []
            for name, t in zip(names, leaves_t):
                x = data[name]
                if x.shape != tuple(t.shape) or x.dtype != np.dtype(t.dtype):
                    raise CheckpointError(
                        f"checkpoint {path}: array {name} is {x.dtype}{list(x.shape)}, "
                        f"this configuration needs {np.dtype(t.dtype)}{list(t.shape)}"
                    )
                leaves.append(x)
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt ({type(e).__name__}: {e})") from None
    return jax.tree_util.tree_unflatten(treedef, leaves), meta


# ---------------------------------------------------------------------- output paths
def check_output_file(path: Path, option: str = "--out") -> None:
    """Before the work: ``path``, a file to create, is new, and its folder exists and is writable."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise UsageError(f"{path} exists; choose another {option}")
    folder = _nearest_existing(path.parent)
    if folder.is_dir() and folder != path.parent:
        raise UsageError(f"{option} {path}: the folder {path.parent} does not exist")
    _probe(folder, path, option)


def check_output_dir(path: Path, option: str = "--out") -> None:
    """Before the work: the folder ``path`` is writable, or can be made (with its missing parents)."""
    _probe(_nearest_existing(Path(path)), path, option)


def _nearest_existing(path: Path) -> Path:
    return next(p for p in (path, *path.parents) if p.exists())


def _probe(folder: Path, path: Path, option: str) -> None:
    """Raise UsageError unless a file can be created in the existing ``folder``."""
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: {folder} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".riskmarl-probe.", suffix=".tmp")
    except OSError as e:
        raise UsageError(f"{option} {path}: cannot write in {folder} ({e.strerror})") from None
    os.close(fd)
    os.unlink(tmp)


# ---------------------------------------------------------------------- a folder in use
@contextlib.contextmanager
def folder_lock(folder: Path, name: str):
    """Hold ``folder/name`` locked (fcntl.flock) for the block, so that a second riskmarl given
    the same folder is refused (UsageError naming the holder's pid) instead of both writing it.
    The OS releases a flock when its process dies, so a killed run leaves no stale lock; the
    file itself goes when the block ends. A folder the lock had to make, and left empty, goes too
    (a refused run leaves nothing behind)."""
    folder = Path(folder)
    made = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    try:
        fd = _take_lock(path)
    except BaseException:
        _remove_if_made_empty(folder, made)
        raise
    try:
        yield
    finally:
        path.unlink(missing_ok=True)  # while still held: no one else can have it now
        os.close(fd)
        _remove_if_made_empty(folder, made)


def _take_lock(path: Path) -> int:
    """The open, flocked, lock file with this process's pid in it; UsageError if a live process holds it."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, FILE_MODE)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise UsageError(f"{path.parent} is in use by a running riskmarl (pid {pid})") from None
        try:  # the holder may have removed the file between our open and flock: lock the one now there
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def _remove_if_made_empty(folder: Path, made: bool) -> None:
    if made:
        with contextlib.suppress(OSError):  # not empty: the run wrote there
            folder.rmdir()
