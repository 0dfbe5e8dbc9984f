"""Atomic checkpoints that load without unpickling arbitrary objects.

A checkpoint is a plain nested dict of tensors, numbers, strings, lists and dicts (state
dicts, normaliser statistics, RNG state, config JSON). :func:`save_checkpoint` writes it
to a temporary file in the target directory, flushes it to disk and renames it over the
target with :func:`os.replace`, so a reader never sees a half-written file and a kill
during writing leaves the previous checkpoint intact. :func:`load_checkpoint` uses
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

__all__ = ["atomic_write_bytes", "load_checkpoint", "save_checkpoint"]


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates files readable only by the owner; give them the usual permissions.
_UMASK = _current_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, os.replace).

    Returns
    -------
    pathlib.Path
        The written path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Save a checkpoint dict atomically with :func:`torch.save`.

    Parameters
    ----------
    path : path-like
    payload : dict
        Tensors, numbers, strings, bools, None, and lists/tuples/dicts of them.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    if not isinstance(payload, dict):
        raise TypeError(f"payload must be a dict, got {type(payload).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`.

    Returns
    -------
    dict
        The payload. Only tensors and plain containers are accepted (weights_only).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is not a loadable checkpoint dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} is corrupt or unsafe: {exc}") from exc
    if not isinstance(payload, dict):
        raise ValueError(f"checkpoint {str(path)!r} does not hold a dict")
    return payload
