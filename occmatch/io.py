"""Reading episode data files for ``python -m occmatch score``.

Three kinds of input, each read into a list of episode mappings with Minari's
field names (``observations``, ``actions``, ``terminations``, ``truncations``,
one row per step):

**An ``.npz`` file in Minari's field layout** (the layout of the trainer's
demonstration files, ``occmatch_train.demos``), all episodes concatenated:

=================== ====================== ==========================================
key                 shape                  meaning
=================== ====================== ==========================================
``observations``    (S + N, obs_dim) or    with the final next-observation of each
                    (S, obs_dim)           episode (Minari's convention: episode
                                           ``i`` has ``L_i + 1`` rows) or without;
                                           told apart by the row count
``actions``         (S, act_dim) or (S,)   one row per step
``terminations``    (S,) bool, optional    true on a terminal transition
``truncations``     (S,) bool, optional    true on a time-limit cut
``episode_lengths`` (N,) int, optional     ``L_i``, summing to ``S``
``episode_starts``  (N,) int, optional     offset of episode ``i`` in ``actions``
                                           (0, then the cumulative lengths)
``obs_mean``,       (obs_dim,), optional   the expert's observation statistics,
``obs_std``,        (), optional           used for state normalisation when the
``obs_clip``                               file is the expert's
=================== ====================== ==========================================

Without ``episode_lengths`` and ``episode_starts`` the file is one episode.
Without ``terminations`` no episode terminated (its termination-aware score then
equals the paper's). Other keys (``rewards``, ``format``, ``metadata``) are ignored.

**A plain array** (``.npy``, or an ``.npz`` holding one array and no
``actions``) of shape ``(n, d)``: one episode of already-featurised samples (no
state normalisation, no termination).

**A Minari dataset directory** (the dataset's directory or its ``data``
directory), read with the optional ``minari`` package (``pip install
'occmatch[minari]'``).

Every problem is a :class:`DataError` naming the file and the field; files are
opened read-only and never modified. Only regular files are opened (a FIFO or a
device is refused, never waited on), and every array's header is checked before
any array is read: its shape and dtype against the other fields, against the
file given as ``like`` (the expert's feature widths), and its size against the
bytes that hold it (an ``.npy`` file, a stored ``.npz`` member) or, for
compressed members, against ``max_bytes`` (by default 1 GiB in all, raised on the
command line with ``--max-decompressed-mb``), so a small file cannot ask for an
arbitrary allocation.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from occmatch._npz import DEFAULT_MAX_BYTES, ArchiveError, open_arrays

#: The checked archive reader under :func:`read_episodes`, for readers of other
#: layouts (the trainer's demonstration and expert-set files):
#: :func:`open_arrays`, its :class:`ArchiveError` and its default ``max_bytes``.
__all__ = [
    "DEFAULT_MAX_BYTES",
    "ArchiveError",
    "DataError",
    "EpisodeFile",
    "open_arrays",
    "read_episodes",
]


class DataError(ValueError):
    """A data file that cannot be scored; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class EpisodeFile:
    """The episodes of one file.

    Attributes
    ----------
    path : str
    episodes : list of dict
        Each with ``observations`` (L, obs_dim) float64 (None for plain arrays),
        ``actions`` (L, act_dim) float64 (for plain arrays: the samples (L, d)),
        ``terminations`` (L,) bool and ``truncations`` (L,) bool.
    plain : bool
        Whether the file is a plain sample array (no state/action split).
    obs_mean, obs_std : numpy.ndarray (obs_dim,) or None
        Observation statistics stored in the file.
    obs_clip : float or None
    """

    path: str
    episodes: list
    plain: bool
    obs_mean: np.ndarray | None = None
    obs_std: np.ndarray | None = None
    obs_clip: float | None = None

    @property
    def lengths(self) -> np.ndarray:
        """Episode lengths, shape (N,), int64."""
        return np.array([len(e["terminations"]) for e in self.episodes], dtype=np.int64)

    @property
    def widths(self) -> dict:
        """Feature columns per field.

        Returns
        -------
        dict
            ``{"array": d}`` for a plain file, else ``{"observations": obs_dim,
            "actions": act_dim}``.
        """
        e = self.episodes[0]
        if self.plain:
            return {"array": e["actions"].shape[1]}
        return {"observations": e["observations"].shape[1], "actions": e["actions"].shape[1]}


def _fail(path: Any, field: str | None, msg: str) -> DataError:
    where = f"{path}" if field is None else f"{path}: field {field!r}"
    return DataError(f"{where}: {msg}")


def _kind(shape: tuple, dtype: np.dtype, path: Any, field: str, ndim: tuple) -> None:
    """Check a field's dtype (real numbers or booleans) and number of dimensions."""
    if dtype.kind not in "biufc":
        raise _fail(path, field, f"must be numeric, got dtype {dtype}")
    if np.issubdtype(dtype, np.complexfloating):
        raise _fail(path, field, f"must be real, got dtype {dtype}")
    if len(shape) not in ndim:
        want = " or ".join(f"{n}-D" for n in ndim)
        raise _fail(path, field, f"must be {want}, got shape {shape}")


def _numeric(a: Any, path: Any, field: str, ndim: tuple) -> np.ndarray:
    a = np.asarray(a)
    _kind(a.shape, a.dtype, path, field, ndim)
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))[0]) if a.ndim else 0
        raise _fail(path, field, f"holds {int(bad.sum())} NaN or inf value(s), first in row {row}")
    return a


def _flags_shape(shape: tuple, n: int, path: Any, field: str) -> None:
    if shape != (n,):
        raise _fail(path, field, f"must have shape ({n},) (one flag per action), got {shape}")


def _obs_rows(rows: int, n_steps: int, n_eps: int, path: Any) -> None:
    if rows not in (n_steps, n_steps + n_eps):
        raise _fail(
            path,
            "observations",
            f"has {rows} rows; with {n_steps} actions in {n_eps} episode(s) it needs "
            f"{n_steps} (one per step) or {n_steps + n_eps} (with each episode's final "
            "next-observation)",
        )


def _flags(a: Any, n: int, path: Any, field: str) -> np.ndarray:
    a = np.asarray(a)
    _flags_shape(a.shape, n, path, field)
    if a.dtype != np.bool_:
        if not np.issubdtype(a.dtype, np.number) or not np.isin(a, (0, 1)).all():
            raise _fail(path, field, f"must hold booleans (or 0/1), got dtype {a.dtype}")
    return a.astype(bool)


def _lengths(data: Any, n_steps: int, path: Any) -> np.ndarray:
    lengths = starts = None
    if "episode_lengths" in data:
        lengths = _integers(data["episode_lengths"], path, "episode_lengths")
    if "episode_starts" in data:
        starts = _integers(data["episode_starts"], path, "episode_starts")
    if lengths is None and starts is None:
        return np.array([n_steps], dtype=np.int64)
    if starts is not None:
        if len(starts) == 0 or starts[0] != 0 or (np.diff(starts) < 0).any():
            raise _fail(
                path, "episode_starts", "must start at 0 and not decrease (offsets in actions)"
            )
        from_starts = np.diff(np.append(starts, n_steps))
        if lengths is not None and not np.array_equal(lengths, from_starts):
            raise _fail(
                path,
                "episode_starts",
                "disagrees with episode_lengths (starts must be 0 and the cumulative lengths)",
            )
        lengths = from_starts
    if len(lengths) == 0:
        raise _fail(path, "episode_lengths", "holds no episode")
    if (lengths <= 0).any():
        i = int(np.flatnonzero(lengths <= 0)[0])
        raise _fail(path, "episode_lengths", f"episode {i} has length {lengths[i]} (must be >= 1)")
    if lengths.sum() != n_steps:
        raise _fail(
            path,
            "episode_lengths",
            f"sums to {int(lengths.sum())}, but actions has {n_steps} rows",
        )
    return lengths


def _integers(a: Any, path: Any, field: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise _fail(path, field, f"must be 1-D, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.int64)
    if np.issubdtype(a.dtype, np.floating) and np.isfinite(a).all() and (a == np.round(a)).all():
        return a.astype(np.int64)
    raise _fail(path, field, f"must hold whole numbers, got dtype {a.dtype}")


def _split(data: Any, path: Any) -> EpisodeFile:
    if "observations" not in data:
        raise _fail(path, "observations", "is missing (Minari's field layout needs it)")
    act = _numeric(data["actions"], path, "actions", (1, 2))
    if act.ndim == 1:
        act = act[:, None]
    obs = _numeric(data["observations"], path, "observations", (1, 2))
    if obs.ndim == 1:
        obs = obs[:, None]
    n_steps = len(act)
    if n_steps == 0:
        raise _fail(path, "actions", "holds no step (an episode of length 0)")
    lengths = _lengths(data, n_steps, path)
    n_eps = len(lengths)
    if len(obs) == n_steps + n_eps:
        keep = np.ones(len(obs), dtype=bool)
        keep[np.cumsum(lengths) + np.arange(n_eps)] = False  # each final next-observation
        obs = obs[keep]
    else:
        _obs_rows(len(obs), n_steps, n_eps, path)
    term = np.zeros(n_steps, bool)
    trunc = np.zeros(n_steps, bool)
    if "terminations" in data:
        term = _flags(data["terminations"], n_steps, path, "terminations")
    if "truncations" in data:
        trunc = _flags(data["truncations"], n_steps, path, "truncations")
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    episodes = [
        {
            "observations": obs[a:b],
            "actions": act[a:b],
            "terminations": term[a:b],
            "truncations": trunc[a:b],
        }
        for a, b in itertools.pairwise(bounds)
    ]
    stats: dict = {}
    if "obs_mean" in data and "obs_std" in data:
        d = obs.shape[1]
        mean = _numeric(data["obs_mean"], path, "obs_mean", (1,))
        std = _numeric(data["obs_std"], path, "obs_std", (1,))
        for name, v in (("obs_mean", mean), ("obs_std", std)):
            if v.shape != (d,):
                raise _fail(
                    path, name, f"must have shape ({d},) like the observations, got {v.shape}"
                )
        if (std <= 0).any():
            raise _fail(path, "obs_std", "must be positive")
        stats = {"obs_mean": mean, "obs_std": std}
        if "obs_clip" in data:
            clip = _numeric(data["obs_clip"], path, "obs_clip", (0,))
            if clip <= 0:
                raise _fail(path, "obs_clip", f"must be positive, got {float(clip)}")
            stats["obs_clip"] = float(clip)
    return EpisodeFile(str(path), episodes, False, **stats)


def _plain_shape(shape: tuple, dtype: np.dtype, path: Any, field: str) -> None:
    _kind(shape, dtype, path, field, (2,))
    if shape[0] == 0:
        raise _fail(path, field, f"holds no sample (shape {shape}): an episode of length 0")
    if shape[1] == 0:
        raise _fail(path, field, f"has no feature (shape {shape})")


def _plain(a: Any, path: Any, field: str) -> EpisodeFile:
    x = np.asarray(a)
    _plain_shape(x.shape, x.dtype, path, field)
    x = _numeric(x, path, field, (2,))
    n = len(x)
    ep = {
        "observations": None,
        "actions": x,
        "terminations": np.zeros(n, bool),
        "truncations": np.zeros(n, bool),
    }
    return EpisodeFile(str(path), [ep], True)


def _minari(path: Path) -> EpisodeFile:
    try:
        from minari import MinariDataset
    except ImportError:
        raise _fail(
            path,
            None,
            "is a directory: reading a Minari dataset needs the optional extra "
            "(pip install 'occmatch[minari]')",
        ) from None
    data_dir = path / "data" if (path / "data").is_dir() else path
    try:
        dataset = MinariDataset(data_dir)
        episodes = list(dataset.iterate_episodes())
    except Exception as exc:  # any failure of the reader is a bad dataset
        raise _fail(path, None, f"could not be read as a Minari dataset: {exc}") from None
    if not episodes:
        raise _fail(path, None, "the Minari dataset holds no episode")
    out = []
    for i, e in enumerate(episodes):
        obs = np.asarray(e.observations)
        act = np.asarray(e.actions)
        data = {
            "observations": obs,
            "actions": act,
            "terminations": np.asarray(e.terminations),
            "truncations": np.asarray(e.truncations),
        }
        try:
            (ep,) = _split(data, f"{path} (episode {i})").episodes
        except DataError:
            raise
        out.append(ep)
    return EpisodeFile(str(path), out, False)


#: The fields of Minari's layout that are read; other members are not opened.
_FIELDS = (
    "observations",
    "actions",
    "terminations",
    "truncations",
    "episode_lengths",
    "episode_starts",
    "obs_mean",
    "obs_std",
    "obs_clip",
)


def _layout(headers: dict, path: Any) -> dict:
    """Check the fields of Minari's layout from their headers; return the widths."""
    if "observations" not in headers:
        raise _fail(path, "observations", "is missing (Minari's field layout needs it)")
    act, obs = headers["actions"], headers["observations"]
    _kind(act.shape, act.dtype, path, "actions", (1, 2))
    _kind(obs.shape, obs.dtype, path, "observations", (1, 2))
    n_steps = act.shape[0]
    if n_steps == 0:
        raise _fail(path, "actions", "holds no step (an episode of length 0)")
    n_eps = 1
    for field in ("episode_starts", "episode_lengths"):
        if field in headers:
            h = headers[field]
            _kind(h.shape, h.dtype, path, field, (1,))
            n_eps = h.shape[0]
    _obs_rows(obs.shape[0], n_steps, n_eps, path)
    for field in ("terminations", "truncations"):
        if field in headers:
            _flags_shape(headers[field].shape, n_steps, path, field)
    return {
        "observations": obs.shape[1] if len(obs.shape) == 2 else 1,
        "actions": act.shape[1] if len(act.shape) == 2 else 1,
    }


def _check_like(path: Any, plain: bool, widths: dict, like: EpisodeFile | None) -> None:
    """The file at ``path`` must have the form and feature widths of ``like``."""
    if like is None:
        return
    if like.plain != plain:
        kind = "a plain (n, d) array" if plain else "episodes with observations and actions"
        raise DataError(
            f"{path}: holds {kind}, unlike the expert file {like.path}; give both in the same form"
        )
    for field, want in like.widths.items():
        if widths[field] != want:
            raise DataError(
                f"{path}: field {field!r} has {widths[field]} columns, but the expert file "
                f"{like.path} has {want}"
            )


def read_episodes(
    path: str | os.PathLike[str],
    *,
    like: EpisodeFile | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> EpisodeFile:
    """Read the episodes of a data file (see the module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
        An ``.npz`` or ``.npy`` file, or a Minari dataset directory.
    like : EpisodeFile, optional
        A file already read (the expert's) whose form (plain array or Minari's
        fields) and feature widths (:attr:`EpisodeFile.widths`) this one must
        have; for ``.npz`` and ``.npy`` files checked from the headers, before any
        array is read.
    max_bytes : int
        The most bytes that the compressed ``.npz`` members read may declare
        together (default 1 GiB); uncompressed arrays are bounded by the file's size.

    Returns
    -------
    EpisodeFile
        The file's episodes.

    Raises
    ------
    DataError
        A missing or unreadable file, one that is not a regular file or not an
        ``.npz`` / ``.npy`` archive, an array declaring more bytes than the file
        holds or than ``max_bytes``, a missing field, wrong shapes, NaN or inf, an
        episode of length 0, inconsistent episode boundaries, or a form or width
        unlike ``like``'s; the message names the file and the field.
    TypeError, ValueError
        If ``max_bytes`` is not a positive integer.
    """
    path = Path(path)
    if path.is_dir():
        out = _minari(path)
        _check_like(path, out.plain, out.widths, like)
        return out
    hint = "max_bytes, or --max-decompressed-mb of python -m occmatch score"
    try:
        with open_arrays(path, (), max_bytes=max_bytes, raise_with=hint) as arrays:
            keys = arrays.names
            if arrays.is_npy or ("actions" not in keys and len(keys) == 1):
                (key,) = keys
                arrays.check(keys)
                h = arrays.headers[key]
                label = "array" if arrays.is_npy else key
                _plain_shape(h.shape, h.dtype, path, label)
                _check_like(path, True, {"array": h.shape[1]}, like)
                return _plain(arrays.read(key), path, label)
            if "actions" not in keys:
                raise _fail(
                    path,
                    "actions",
                    "is missing: an .npz needs Minari's fields (observations, actions, ...) "
                    f"or exactly one (n, d) array; it holds {sorted(keys)}",
                )
            arrays.check(_FIELDS)
            widths = _layout(arrays.headers, path)
            _check_like(path, False, widths, like)
            return _split({k: arrays.read(k) for k in arrays.headers}, path)
    except ArchiveError as exc:
        raise _fail(path, exc.field, exc.reason) from None
