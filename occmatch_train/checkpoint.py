"""Atomic checkpoints that load without unpickling arbitrary objects.

A checkpoint is a plain nested dict of tensors, numbers, strings, lists and dicts (state
dicts, normaliser statistics, RNG state, config JSON). :func:`save_checkpoint` writes it
to a temporary file in the target directory, flushes it to disk and renames it over the
target with :func:`os.replace`, so a reader never sees a half-written file and a kill
during writing leaves the previous checkpoint intact; a kill leaves at most the
temporary file (``.<name>.<random>.tmp``), which :func:`remove_stale_temporaries`
deletes. :func:`load_checkpoint` uses ``torch.load(weights_only=True)``.

The checks below turn a checkpoint that does not fit the code reading it into one
ValueError naming the file and the field, instead of a KeyError or a RuntimeError from
inside torch: :func:`require_keys`, :func:`require_number`,
:func:`load_state_dict_checked`, :func:`restore_rng` and :func:`parse_config`.
:data:`EXPERT_FORMAT` is the format of the expert files that runs and ``export-expert``
write.
"""

from __future__ import annotations

import errno
import io
import math
import os
import pickle
import re
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import torch

__all__ = [
    "EXPERT_FORMAT",
    "WriteError",
    "atomic_write_bytes",
    "load_checkpoint",
    "load_state_dict_checked",
    "parse_config",
    "remove_stale_temporaries",
    "require_keys",
    "require_number",
    "restore_rng",
    "save_checkpoint",
]


#: The ``format`` of an expert file (a policy and its frozen normaliser): written by a run
#: (``policy.pt``, its snapshots) and by ``export-expert``
#: (:mod:`occmatch_train.expert_files`, which reads it).
EXPERT_FORMAT = "occmatch_train.expert/1"


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates files readable only by the owner; give them the usual permissions.
_UMASK = _current_umask()


class WriteError(OSError, ValueError):
    """A file could not be written: a full disk, a read-only or missing directory.

    An :class:`OSError` (``errno``, ``strerror`` and ``filename``, the target, are
    those of the failure) and a :class:`ValueError`, so that the command line reports it
    as one line with exit status 2. Its message names the target file and the cause.
    """

    def __init__(self, code: int | None, cause: str, filename: str, message: str):
        super().__init__(code, cause, filename)
        self.message = message

    def __str__(self) -> str:
        return self.message

    def __reduce__(self):  # (pickled by Ray, for instance)
        return (type(self), (self.errno, self.strerror, self.filename, self.message))


#: The errors of a device without room for the file.
NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def _write_error(path: Path, exc: OSError) -> WriteError:
    """The :class:`WriteError` of a failed write of ``path``."""
    cause = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
    if exc.errno in NO_SPACE:
        cause += " (the disk is full)"
    return WriteError(exc.errno, exc.strerror or cause, str(path),
                      f"cannot write {str(path)!r}: {cause}")  # fmt: skip


def _atomic_write(path: str | os.PathLike, write: Callable) -> Path:
    """Call ``write(file)`` on a temporary file next to ``path``, fsync, rename over it.

    An OSError on the way (no room, no permission) is raised as a :class:`WriteError`
    naming ``path``, once the temporary file is removed.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _write_error(path, exc) from exc
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise _write_error(path, exc) from exc
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, os.replace).

    The temporary file is ``.<name>.<random>.tmp`` in the same directory; it is removed
    on an exception, but a kill leaves it behind (see :func:`remove_stale_temporaries`).

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    WriteError
        (an OSError and a ValueError) When the file cannot be written; the message
        names ``path`` and the cause (``the disk is full`` for ENOSPC and EDQUOT).
    """
    return _atomic_write(path, lambda f: f.write(data))


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Save a checkpoint dict atomically with :func:`torch.save`.

    The payload is serialised in memory first and then written by
    :func:`atomic_write_bytes` (the same bytes as ``torch.save`` into the file), so that
    a full disk is an OSError with its errno, not a torch RuntimeError about file
    positions.

    Parameters
    ----------
    path : path-like
    payload : dict
        Tensors, numbers, strings, bools, None, and lists/tuples/dicts of them.

    Returns
    -------
    pathlib.Path
        The path, written by :func:`atomic_write_bytes` (whose :class:`WriteError` it
        raises where the file cannot be written).
    """
    if not isinstance(payload, dict):
        raise TypeError(f"payload must be a dict, got {type(payload).__name__}")
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return atomic_write_bytes(path, buffer.getvalue())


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
        If ``path`` is a directory or the file is not a loadable checkpoint dict (empty,
        truncated, text, or holding objects other than tensors and plain containers).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    if not path.is_file():
        what = "a directory" if path.is_dir() else "not a regular file"
        raise ValueError(f"checkpoint {str(path)!r} is {what}")
    if path.stat().st_size == 0:
        raise ValueError(f"checkpoint {str(path)!r} is corrupt: the file is empty")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (
        pickle.UnpicklingError,
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        TypeError,
        AttributeError,
        zipfile.BadZipFile,
    ) as exc:
        # a text file makes the legacy (non-zip) unpickler fail with e.g. KeyError: 101
        reason = f"{type(exc).__name__}: {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"checkpoint {str(path)!r} is corrupt or unsafe: {reason}") from exc
    if not isinstance(payload, dict):
        raise ValueError(f"checkpoint {str(path)!r} does not hold a dict")
    return payload


def _where(path, name: str | None) -> str:
    return f"checkpoint {str(path)!r}" + (f", {name}" if name else "")


def require_keys(
    state, keys: Iterable[str], path: str | os.PathLike, name: str | None = None
) -> None:
    """Check that a checkpoint (or a dict inside it) is a dict holding ``keys``.

    Parameters
    ----------
    state : object
        The loaded checkpoint, or a part of it such as ``state["normalizer"]``.
    keys : iterable of str
        The keys the caller reads.
    path : path-like
        The checkpoint file, for the message.
    name : str, optional
        Which part of the checkpoint ``state`` is (``"normalizer"``), for the message.

    Raises
    ------
    ValueError
        If ``state`` is not a dict, or lacks some of ``keys`` (all missing keys are named).
    """
    if not isinstance(state, Mapping):
        raise ValueError(f"{_where(path, name)} must be a dict, got {type(state).__name__}")
    missing = sorted(set(keys) - set(state))
    if missing:
        raise ValueError(f"{_where(path, name)} lacks keys {missing}")


def require_number(
    state,
    key: str,
    path: str | os.PathLike,
    kind: type = int,
    *,
    minimum: float | None = None,
    name: str | None = None,
) -> int | float:
    """Read a number from a checkpoint dict, refusing strings, bools and NaN.

    Parameters
    ----------
    state : dict
        The loaded checkpoint or a dict inside it.
    key : str
        The key (``"iteration"``, ``"env_steps"``, ``"wall_s"``).
    path : path-like
        The checkpoint file, for the message.
    kind : {int, float}
        ``int`` accepts Python ints only; ``float`` accepts ints and finite floats.
    minimum : float, optional
        The smallest accepted value.
    name : str, optional
        Which part of the checkpoint ``state`` is, for the message.

    Returns
    -------
    int or float
        The value, converted to ``kind``.

    Raises
    ------
    ValueError
        If the key is missing or its value is not a number of that kind (a string such as
        ``"3"`` is refused rather than parsed), or lies below ``minimum``.
    """
    if kind not in (int, float):
        raise TypeError(f"kind must be int or float, got {kind!r}")
    require_keys(state, [key], path, name)
    value = state[key]
    if isinstance(value, torch.Tensor) and value.ndim == 0 and not value.is_complex():
        value = value.item()
    ok = isinstance(value, int) and not isinstance(value, bool)
    if kind is float:
        ok = ok or (isinstance(value, float) and math.isfinite(value))
    if not ok:
        expected = "an integer" if kind is int else "a finite number"
        raise ValueError(
            f"{_where(path, name)}: {key} must be {expected}, got {type(value).__name__} {value!r}"
        )
    if minimum is not None and value < minimum:
        raise ValueError(f"{_where(path, name)}: {key} must be >= {minimum}, got {value!r}")
    return kind(value)


def _shape(t) -> tuple:
    return tuple(t.shape)


def _check_module_state(module: torch.nn.Module, state: Mapping, where: str, strict: bool):
    expected = module.state_dict()
    if strict:
        missing = sorted(set(expected) - set(state))
        unexpected = sorted(set(state) - set(expected))
        if missing or unexpected:
            parts = [f"lacks parameters {missing}"] if missing else []
            parts += [f"has unexpected parameters {unexpected}"] if unexpected else []
            raise ValueError(f"{where} does not fit the network: " + " and ".join(parts))
    for key, value in state.items():
        if key not in expected:
            continue
        if not isinstance(value, torch.Tensor):
            raise ValueError(
                f"{where}: parameter {key!r} must be a tensor, got {type(value).__name__}"
            )
        if _shape(value) != _shape(expected[key]):
            raise ValueError(
                f"{where}: parameter {key!r} has shape {list(value.shape)} but the network "
                f"expects {list(expected[key].shape)}"
            )


def _check_optimizer_state(optimizer: torch.optim.Optimizer, state: Mapping, where: str):
    groups, saved = state.get("param_groups"), state.get("state")
    if not isinstance(groups, list) or not isinstance(saved, Mapping):
        raise ValueError(f"{where} must hold 'state' (a dict) and 'param_groups' (a list)")
    if len(groups) != len(optimizer.param_groups):
        raise ValueError(
            f"{where} has {len(groups)} parameter groups, the optimiser has "
            f"{len(optimizer.param_groups)}"
        )
    if isinstance(optimizer, torch.optim.LBFGS):
        return  # its state holds flattened vectors, not per-parameter tensors
    for i, (group, own) in enumerate(zip(groups, optimizer.param_groups, strict=True)):
        ids = group.get("params") if isinstance(group, Mapping) else None
        if not isinstance(ids, list) or len(ids) != len(own["params"]):
            n = len(ids) if isinstance(ids, list) else "no"
            raise ValueError(
                f"{where}: parameter group {i} has {n} parameters, the optimiser has "
                f"{len(own['params'])}"
            )
        for j, (pid, param) in enumerate(zip(ids, own["params"], strict=True)):
            entry = saved.get(pid, {})
            if not isinstance(entry, Mapping):
                raise ValueError(f"{where}: the state of parameter {j} must be a dict")
            for key, value in entry.items():
                if isinstance(value, torch.Tensor) and value.ndim > 0:
                    if _shape(value) != _shape(param):
                        raise ValueError(
                            f"{where}: {key!r} of parameter {j} in group {i} has shape "
                            f"{list(value.shape)}, the parameter has {list(param.shape)}"
                        )


def load_state_dict_checked(
    module, state, name: str, path: str | os.PathLike, *, strict: bool = True
) -> None:
    """``module.load_state_dict(state)`` with errors naming the file and the parameter.

    For a :class:`torch.nn.Module`, missing, unexpected, non-tensor and wrongly shaped
    parameters are found before loading (torch would raise a RuntimeError listing size
    mismatches). For a :class:`torch.optim.Optimizer`, the number of groups and
    parameters and the shapes of per-parameter tensors (Adam's moments) are checked
    (torch would load them and fail at the next step). Any other object with a
    ``load_state_dict`` (normalisers, reward models) is loaded as is, and the ValueError,
    TypeError, KeyError or RuntimeError it raises is re-raised as a ValueError with the
    file and ``name`` in front.

    Parameters
    ----------
    module : torch.nn.Module, torch.optim.Optimizer or object with load_state_dict
        Built by the caller with the shapes the run's config gives.
    state : object
        The part of the loaded checkpoint meant for ``module`` (``ckpt["policy"]``).
    name : str
        The checkpoint key of ``state`` (``"policy"``), for the message.
    path : path-like
        The checkpoint file, for the message.
    strict : bool
        Passed to :meth:`torch.nn.Module.load_state_dict`; missing and unexpected
        parameters are errors when true.

    Raises
    ------
    ValueError
        If ``state`` is not a dict or does not fit ``module``. ``module`` is unchanged
        when the checks before loading fail.
    """
    where = _where(path, name)
    if not isinstance(state, Mapping):
        raise ValueError(f"{where} must be a dict, got {type(state).__name__}")
    if isinstance(module, torch.nn.Module):
        _check_module_state(module, state, where, strict)
    elif isinstance(module, torch.optim.Optimizer):
        _check_optimizer_state(module, state, where)
    try:
        if isinstance(module, torch.nn.Module):
            module.load_state_dict(state, strict=strict)
        else:
            module.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError, KeyError, IndexError) as exc:
        reason = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
        raise ValueError(f"{where} does not fit: {reason}") from exc


def restore_rng(
    generator: torch.Generator, state, path: str | os.PathLike, name: str = "torch_rng"
) -> None:
    """``generator.set_state(state)`` with a ValueError naming the file when it is bad.

    Parameters
    ----------
    generator : torch.Generator
    state : object
        The saved ``generator.get_state()`` (a uint8 tensor).
    path : path-like
        The checkpoint file, for the message.
    name : str
        The checkpoint key of ``state``, for the message.

    Raises
    ------
    ValueError
        If ``state`` is not a uint8 tensor of the generator's state size, or torch
        rejects it (an invalid Mersenne Twister state). ``generator`` is then unchanged.
    """
    where = _where(path, name)
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
    current = generator.get_state()
    if not isinstance(state, torch.Tensor):
        raise ValueError(f"{where} must be a uint8 tensor, got {type(state).__name__}")
    if state.dtype != torch.uint8 or _shape(state) != _shape(current):
        raise ValueError(
            f"{where} must be a uint8 tensor of shape {list(current.shape)}, got "
            f"{state.dtype} of shape {list(state.shape)}"
        )
    try:
        generator.set_state(state)
    except (RuntimeError, TypeError, ValueError) as exc:
        generator.set_state(current)
        raise ValueError(f"{where} is not a valid generator state: {exc}") from exc


def parse_config(state, path: str | os.PathLike, parse: Callable, key: str = "config"):
    """Parse a checkpoint's config JSON, with errors naming the file.

    Parameters
    ----------
    state : dict
        The loaded checkpoint.
    path : path-like
        The checkpoint file, for the message.
    parse : callable
        ``parse(text) -> config``, e.g. ``functools.partial(config_from_json, SILConfig)``;
        it should raise ValueError naming the field for a value of the wrong type.
    key : str
        The key of the JSON text.

    Returns
    -------
    object
        What ``parse`` returns.

    Raises
    ------
    ValueError
        If ``key`` is missing or not a string, or ``parse`` raises ValueError or TypeError
        (its message follows the file and ``key``).
    """
    require_keys(state, [key], path)
    text = state[key]
    where = _where(path, key)
    if not isinstance(text, str):
        raise ValueError(f"{where} must be a JSON string, got {type(text).__name__}")
    try:
        return parse(text)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: {exc}") from exc


# mkstemp's names: the prefix and suffix of _atomic_write around a random part drawn
# from letters, digits and underscores.
_TEMPORARY = re.compile(r"^\.(?P<target>.+)\.(?P<random>[a-z0-9_]+)\.tmp$")


def remove_stale_temporaries(
    directory: str | os.PathLike, *, recursive: bool = False
) -> list[Path]:
    """Delete the temporary files that interrupted atomic writes left in ``directory``.

    :func:`atomic_write_bytes` and :func:`save_checkpoint` write ``name`` through a
    temporary ``.<name>.<random>.tmp`` next to it (``.checkpoint.pt.k3j_x9ab.tmp``,
    ``.progress.jsonl.q0w8e7r6.tmp``); a kill before the rename leaves it behind. Only
    regular files matching that pattern are removed; symbolic links, directories and
    other files are left alone. Call it when no process is writing into ``directory``
    (at the start of a run), or it may delete a write in progress.

    Parameters
    ----------
    directory : path-like
        A run directory.
    recursive : bool
        Also clean its subdirectories (``snapshots/``).

    Returns
    -------
    list of pathlib.Path
        The removed files, sorted.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"{str(directory)!r} is not a directory")
    candidates = directory.rglob(".*.tmp") if recursive else directory.glob(".*.tmp")
    removed = []
    for p in candidates:
        if not _TEMPORARY.match(p.name) or p.is_symlink() or not p.is_file():
            continue
        try:
            p.unlink()
        except FileNotFoundError:
            continue
        removed.append(p)
    return sorted(removed)
