"""Occupancy samples: the expert point sets, the learner's sample rows and their pairing.

Training and evaluation build their point sets here, the same way:

- :func:`expert_trajectories`: the first ``n`` demonstrations as subsampled
  ``[normalised state, action]`` rows, each from its own seeded random offset;
- :func:`learner_samples`: every sample of an :class:`~occmatch_train.rollout.EpisodeBatch`
  as ``[normalised state, action]`` rows, normalised with the expert's statistics;
- :func:`iteration_pairing`: the expert trajectory of each learner episode in one
  training iteration, seeded by ``(seed, iteration)``.

A training run writes the expert set it used to its run directory
(:func:`save_expert_set`: ``expert_set.npz`` holding the points and a JSON
description), so evaluation reads exactly those points (:func:`load_expert_set`)
without importing the training algorithm.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import occmatch

from .checkpoint import atomic_write_bytes
from .demos import Demonstrations
from .rollout import EpisodeBatch

__all__ = [
    "EXPERT_SET_FILE",
    "ExpertSet",
    "expert_trajectories",
    "iteration_pairing",
    "learner_samples",
    "load_expert_set",
    "make_expert_set",
    "save_expert_set",
]

#: The file a run directory keeps its expert point set in.
EXPERT_SET_FILE = "expert_set.npz"


def expert_trajectories(
    demos: Demonstrations, n: int, *, every: int = 20, seed: int = 0
) -> list[np.ndarray]:
    """The first ``n`` demonstrations as subsampled ``[normalised state, action]`` points.

    Each trajectory keeps every ``every``-th step from its own random offset in
    ``[0, every)`` (:func:`occmatch.subsample`), drawn from a generator seeded by
    ``seed``: a 1000-step demonstration with ``every=20`` gives 50 points.

    Parameters
    ----------
    demos : Demonstrations
    n : int
        Number of demonstrations, ``1 <= n <= demos.n_episodes``.
    every : int, default 20
    seed : int, default 0

    Returns
    -------
    list of numpy.ndarray
        ``n`` float32 arrays of shape ``(ceil((T_k - offset_k) / every), obs_dim + act_dim)``.

    Raises
    ------
    ValueError
        If ``n`` is outside ``[1, demos.n_episodes]``.
    TypeError
        If ``demos`` is not a Demonstrations or ``n`` not an int.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be a Demonstrations, got {type(demos).__name__}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"n must be an int, got {n!r}")
    if not 1 <= n <= demos.n_episodes:
        raise ValueError(f"n must lie in [1, {demos.n_episodes}] for these demos, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 20]))
    out = []
    for i in range(int(n)):
        full = np.concatenate(
            [demos.normalized_observations(i), demos.episode(i).actions.astype(np.float32)], axis=1
        )
        out.append(np.ascontiguousarray(occmatch.subsample(full, every=every, rng=rng)))
    return out


def learner_samples(batch: EpisodeBatch, normalizer) -> np.ndarray:
    """``[normalised state, raw action]`` rows of every sample of a batch (not subsampled).

    Parameters
    ----------
    batch : EpisodeBatch
    normalizer : RunningNormalizer
        The expert's frozen normaliser.

    Returns
    -------
    numpy.ndarray, shape (batch.n_steps, obs_dim + act_dim), float32
        Episodes concatenated: ``rows[batch.slices[i]]`` is episode ``i``.
    """
    if not isinstance(batch, EpisodeBatch):
        raise TypeError(f"batch must be an EpisodeBatch, got {type(batch).__name__}")
    obs = normalizer.normalize(batch.obs)
    return np.concatenate([obs, batch.actions.astype(np.float32)], axis=1)


def iteration_pairing(n_learner: int, n_expert: int, *, seed: int, iteration: int) -> np.ndarray:
    """The expert trajectory of each learner episode in one training iteration.

    :func:`occmatch.pair_episodes` with a generator derived from ``(seed, iteration)``,
    so a resumed run pairs exactly as an uninterrupted one.

    Returns
    -------
    numpy.ndarray of int64, shape (n_learner,)
        Entries in ``[0, n_expert)``.
    """
    if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)) or iteration < 0:
        raise ValueError(f"iteration must be a nonnegative int, got {iteration!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a nonnegative int, got {seed!r}")
    rng = np.random.default_rng([int(seed), int(iteration), 1])
    return occmatch.pair_episodes(n_learner, n_expert, rng=rng)


@dataclass(frozen=True)
class ExpertSet:
    """The expert point sets of a run and how they were made.

    Attributes
    ----------
    trajectories : list of numpy.ndarray
        One float32 array ``(n_k, obs_dim + act_dim)`` per expert trajectory.
    spec : dict
        ``demos`` (file name), ``trajectories``, ``subsample_every``, ``subsample_seed``
        and ``points`` (total rows).
    """

    trajectories: list
    spec: dict


def make_expert_set(
    demos: Demonstrations, path, n: int, *, every: int = 20, seed: int = 0
) -> ExpertSet:
    """:func:`expert_trajectories` with its description.

    Parameters
    ----------
    demos : Demonstrations
    path : path-like
        The demonstrations file (recorded by name).
    n, every, seed : int
        As for :func:`expert_trajectories`.

    Returns
    -------
    ExpertSet
    """
    if isinstance(n, int) and n > demos.n_episodes:
        raise ValueError(
            f"trajectories={n} but {str(path)!r} holds only {demos.n_episodes} demonstrations"
        )
    trajectories = expert_trajectories(demos, n, every=every, seed=seed)
    spec = {
        "demos": Path(path).name,
        "trajectories": int(n),
        "subsample_every": int(every),
        "subsample_seed": int(seed),
        "points": int(sum(len(t) for t in trajectories)),
    }
    return ExpertSet(trajectories, spec)


def save_expert_set(run_dir: str | os.PathLike, expert: ExpertSet) -> Path:
    """Write ``expert`` to ``run_dir/expert_set.npz`` atomically.

    The file holds ``trajectory_0 ... trajectory_{K-1}`` and ``spec`` (JSON text).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import io

    buf = io.BytesIO()
    arrays = {f"trajectory_{k}": t for k, t in enumerate(expert.trajectories)}
    np.savez(buf, spec=np.array(json.dumps(expert.spec, sort_keys=True)), **arrays)
    return atomic_write_bytes(Path(run_dir) / EXPERT_SET_FILE, buf.getvalue())


def load_expert_set(run_dir: str | os.PathLike) -> ExpertSet | None:
    """Read the expert set a run trained on.

    Returns
    -------
    ExpertSet or None
        None when ``run_dir`` holds no ``expert_set.npz`` (runs made before it existed).

    Raises
    ------
    ValueError
        If the file exists but is not a valid expert set.
    """
    path = Path(run_dir) / EXPERT_SET_FILE
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            spec = json.loads(str(f["spec"]))
            trajectories = [f[f"trajectory_{k}"] for k in range(int(spec["trajectories"]))]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{str(path)!r} is not a valid expert set: {exc}") from exc
    if any(t.ndim != 2 or t.shape[0] == 0 for t in trajectories):
        raise ValueError(f"{str(path)!r} holds an empty or non-2-D trajectory")
    return ExpertSet(trajectories, spec)
