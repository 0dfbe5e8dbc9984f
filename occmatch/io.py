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
opened read-only and never modified.
"""

from __future__ import annotations

import itertools
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DataError", "EpisodeFile", "read_episodes"]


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


def _fail(path: Any, field: str | None, msg: str) -> DataError:
    where = f"{path}" if field is None else f"{path}: field {field!r}"
    return DataError(f"{where}: {msg}")


def _numeric(a: Any, path: Any, field: str, ndim: tuple) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
        raise _fail(path, field, f"must be numeric, got dtype {a.dtype}")
    if np.issubdtype(a.dtype, np.complexfloating):
        raise _fail(path, field, f"must be real, got dtype {a.dtype}")
    if a.ndim not in ndim:
        want = " or ".join(f"{n}-D" for n in ndim)
        raise _fail(path, field, f"must be {want}, got shape {a.shape}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))[0]) if a.ndim else 0
        raise _fail(path, field, f"holds {int(bad.sum())} NaN or inf value(s), first in row {row}")
    return a


def _flags(a: Any, n: int, path: Any, field: str) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (n,):
        raise _fail(path, field, f"must have shape ({n},) (one flag per action), got {a.shape}")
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
    elif len(obs) != n_steps:
        raise _fail(
            path,
            "observations",
            f"has {len(obs)} rows; with {n_steps} actions in {n_eps} episode(s) it needs "
            f"{n_steps} (one per step) or {n_steps + n_eps} (with each episode's final "
            "next-observation)",
        )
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


def _plain(a: Any, path: Any, field: str) -> EpisodeFile:
    x = _numeric(a, path, field, (2,))
    if x.shape[0] == 0:
        raise _fail(path, field, f"holds no sample (shape {x.shape}): an episode of length 0")
    if x.shape[1] == 0:
        raise _fail(path, field, f"has no feature (shape {x.shape})")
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


def read_episodes(path: Any) -> EpisodeFile:
    """Read the episodes of a data file (see the module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
        An ``.npz`` or ``.npy`` file, or a Minari dataset directory.

    Returns
    -------
    EpisodeFile

    Raises
    ------
    DataError
        A missing or unreadable file, a missing field, wrong shapes, NaN or inf,
        an episode of length 0, or inconsistent episode boundaries; the message
        names the file and the field.
    """
    path = Path(path)
    if path.is_dir():
        return _minari(path)
    if not path.exists():
        raise _fail(path, None, "does not exist")
    try:
        loaded = np.load(path, allow_pickle=False, mmap_mode=None)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise _fail(path, None, f"is not a readable .npz or .npy file ({exc})") from None
    if isinstance(loaded, np.ndarray):
        return _plain(loaded, path, "array")
    try:
        with loaded as data:
            keys = set(data.files)
            if "actions" in keys:
                return _split({k: data[k] for k in keys}, path)
            if len(keys) == 1:
                (key,) = keys
                return _plain(data[key], path, key)
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        if isinstance(exc, DataError):
            raise
        raise _fail(path, None, f"could not be read ({exc})") from None
    raise _fail(
        path,
        "actions",
        f"is missing: an .npz needs Minari's fields (observations, actions, ...) or "
        f"exactly one (n, d) array; it holds {sorted(keys)}",
    )
