"""Occupancy samples: the expert point sets, the learner's sample rows and their pairing.

Training and evaluation build their point sets here, the same way:

- :func:`demo_pools`: a demonstrations file's training pool (its first half) and
  held-out pool (the rest); :func:`training_trajectories`: the seeded draw of a run's
  demonstrations from the training pool;
- :func:`subsample_steps` and :func:`expert_trajectories`: demonstrations as subsampled
  ``[normalised state, action]`` rows, each from its own seeded random offset;
  :func:`training_expert_set` is the expert data of a run of any method, and
  :func:`heldout_expert_set` the evaluation's;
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
from occmatch.io import ArchiveError, open_arrays

from .checkpoint import atomic_write_bytes
from .demos import Demonstrations
from .rollout import EpisodeBatch

__all__ = [
    "EXPERT_SET_FILE",
    "ExpertSet",
    "demo_pools",
    "expert_steps_of",
    "expert_trajectories",
    "heldout_expert_set",
    "iteration_pairing",
    "learner_samples",
    "load_expert_set",
    "make_expert_set",
    "save_expert_set",
    "subsample_steps",
    "training_expert_set",
    "training_trajectories",
]

#: The file a run directory keeps its expert point set in.
EXPERT_SET_FILE = "expert_set.npz"


def demo_pools(n_episodes: int) -> tuple[range, range]:
    """The training pool and the held-out pool of a demonstrations file.

    The first half of the file's episodes (``n_episodes // 2``) is the training pool,
    from which every method draws its demonstrations; the rest is the held-out pool,
    against which :mod:`~occmatch_train.evaluation` scores by default. The bundled
    32-episode files split into trajectories 0-15 and 16-31.

    Parameters
    ----------
    n_episodes : int
        Episodes in the file, at least 2.

    Returns
    -------
    train, heldout : range
        Disjoint episode indices, ``range(0, n_episodes // 2)`` and
        ``range(n_episodes // 2, n_episodes)``.

    Raises
    ------
    ValueError
        If ``n_episodes < 2`` (no episode would be left to hold out).
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)):
        raise TypeError(f"n_episodes must be an int, got {n_episodes!r}")
    if n_episodes < 2:
        raise ValueError(
            f"a demonstrations file needs at least 2 episodes to split into a training and "
            f"a held-out pool, got {n_episodes}"
        )
    half = int(n_episodes) // 2
    return range(0, half), range(half, int(n_episodes))


def training_trajectories(n_episodes: int, n: int, *, seed: int = 0) -> list[int]:
    """The ``n`` demonstrations a run trains on: a seeded draw from the training pool.

    Every method of the same ``seed`` draws the same trajectories, so a row of a
    comparison trains on the same data; a trajectory of the held-out pool is never drawn.

    Parameters
    ----------
    n_episodes : int
        Episodes in the demonstrations file.
    n : int
        Number of trajectories, ``1 <= n <= n_episodes // 2``.
    seed : int, default 0

    Returns
    -------
    list of int
        ``n`` distinct indices of :func:`demo_pools`' training pool, ascending.

    Raises
    ------
    ValueError
        If ``n`` is outside ``[1, n_episodes // 2]``.
    """
    train, heldout = demo_pools(n_episodes)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"trajectories must be an int, got {n!r}")
    if not 1 <= n <= len(train):
        raise ValueError(
            f"trajectories={n} but the training pool holds {len(train)} demonstrations "
            f"(episodes 0-{len(train) - 1} of {n_episodes}; episodes {heldout.start}-"
            f"{heldout.stop - 1} are held out for evaluation): ask for at most {len(train)}, "
            "or write more with the demos command"
        )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 24]))
    return sorted(int(i) for i in rng.choice(len(train), size=int(n), replace=False))


def subsample_steps(
    demos: Demonstrations, indices, *, every: int = 20, seed: int = 0
) -> list[np.ndarray]:
    """The steps kept of each demonstration: every ``every``-th from a seeded offset.

    Trajectory ``indices[k]`` keeps the steps ``o_k, o_k + every, ...`` with ``o_k``
    drawn uniformly from ``[0, min(every, T_k))`` by a generator seeded by ``seed``, in
    the order of ``indices`` (:func:`occmatch.subsample`'s draw). Every method's expert
    data are these steps: SIL's point sets, BC's pairs and the discriminators'
    transitions hold the same samples.

    Parameters
    ----------
    demos : Demonstrations
    indices : sequence of int
        Episode indices of ``demos``.
    every : int, default 20
        1 keeps every step.
    seed : int, default 0

    Returns
    -------
    list of numpy.ndarray
        One int64 array of step indices per trajectory, of length
        ``ceil((T_k - o_k) / every)``.
    """
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a positive int, got {every!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 20]))
    out = []
    for i in indices:
        length = demos.episode(int(i)).length
        offset = int(rng.integers(min(int(every), length)))
        out.append(np.arange(offset, length, int(every), dtype=np.int64))
    return out


def _indices(demos: Demonstrations, n) -> list[int]:
    if isinstance(n, (int, np.integer)) and not isinstance(n, bool):
        if not 1 <= n <= demos.n_episodes:
            raise ValueError(f"n must lie in [1, {demos.n_episodes}] for these demos, got {n}")
        return list(range(int(n)))
    if isinstance(n, (str, bytes)) or not hasattr(n, "__iter__"):
        raise TypeError(f"n must be an int or a sequence of episode indices, got {n!r}")
    idx = [int(i) for i in n]
    if not idx or min(idx) < 0 or max(idx) >= demos.n_episodes or len(set(idx)) != len(idx):
        raise ValueError(
            f"episode indices must be distinct and lie in [0, {demos.n_episodes}), got {idx}"
        )
    return idx


def expert_trajectories(
    demos: Demonstrations, n, *, every: int = 20, seed: int = 0
) -> list[np.ndarray]:
    """Demonstrations as subsampled ``[normalised state, action]`` points.

    Each trajectory keeps the steps of :func:`subsample_steps`: a 1000-step
    demonstration with ``every=20`` gives 50 points.

    Parameters
    ----------
    demos : Demonstrations
    n : int or sequence of int
        The first ``n`` demonstrations (``1 <= n <= demos.n_episodes``), or the episode
        indices to take, in order.
    every : int, default 20
    seed : int, default 0

    Returns
    -------
    list of numpy.ndarray
        One float32 array of shape ``(ceil((T_k - offset_k) / every), obs_dim + act_dim)``
        per trajectory.

    Raises
    ------
    ValueError
        If ``n`` is outside ``[1, demos.n_episodes]`` or an index is out of range.
    TypeError
        If ``demos`` is not a Demonstrations or ``n`` neither an int nor a sequence.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"demos must be a Demonstrations, got {type(demos).__name__}")
    idx = _indices(demos, n)
    out = []
    for i, steps in zip(idx, subsample_steps(demos, idx, every=every, seed=seed), strict=True):
        full = np.concatenate(
            [demos.normalized_observations(i), demos.episode(i).actions.astype(np.float32)], axis=1
        )
        out.append(np.ascontiguousarray(full[steps]))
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
        ``demos`` (file name), ``trajectories`` (count), ``indices`` (episodes of the
        file), ``pool`` (``"training"``, ``"held-out"`` or ``"all"``), ``subsample_every``,
        ``subsample_seed`` and ``points`` (total rows). Sets written before the pools
        existed lack ``indices`` and ``pool``: they are the file's first ``trajectories``.
    """

    trajectories: list
    spec: dict


def make_expert_set(
    demos: Demonstrations, path, n, *, every: int = 20, seed: int = 0, pool: str = "all"
) -> ExpertSet:
    """:func:`expert_trajectories` with its description.

    Parameters
    ----------
    demos : Demonstrations
    path : path-like
        The demonstrations file (recorded by name).
    n : int or sequence of int
        As for :func:`expert_trajectories`.
    every, seed : int
        As for :func:`expert_trajectories`.
    pool : {"all", "training", "held-out"}, default "all"
        Which pool of :func:`demo_pools` the indices come from (recorded).

    Returns
    -------
    ExpertSet
        ``spec`` holds ``demos``, ``trajectories`` (count), ``indices`` (episode indices
        in the file), ``pool``, ``subsample_every``, ``subsample_seed`` and ``points``.
    """
    if isinstance(n, int) and not isinstance(n, bool) and n > demos.n_episodes:
        raise ValueError(
            f"trajectories={n} but {str(path)!r} holds only {demos.n_episodes} demonstrations"
        )
    idx = _indices(demos, n)
    trajectories = expert_trajectories(demos, idx, every=every, seed=seed)
    spec = {
        "demos": Path(path).name,
        "trajectories": len(idx),
        "indices": idx,
        "pool": str(pool),
        "subsample_every": int(every),
        "subsample_seed": int(seed),
        "points": int(sum(len(t) for t in trajectories)),
    }
    return ExpertSet(trajectories, spec)


def training_expert_set(demos: Demonstrations, path, cfg) -> ExpertSet:
    """The expert data a run of ``cfg`` trains on, whatever its method.

    ``cfg.trajectories`` demonstrations drawn from the training pool by
    :func:`training_trajectories` (seeded by ``cfg.seed``), each subsampled every
    ``cfg.subsample_every`` steps from offsets seeded by ``cfg.seed``. SIL trains on
    these points; BC and the discriminators of GAIL and AIRL train on the state-action
    pairs (and transitions) of the same steps, so every method sees the same samples.

    Parameters
    ----------
    demos : Demonstrations
    path : path-like
        The demonstrations file (recorded by name).
    cfg : ExpertDataConfig
        ``trajectories``, ``subsample_every`` and ``seed``.

    Returns
    -------
    ExpertSet
        With ``spec["pool"] == "training"``.
    """
    idx = training_trajectories(demos.n_episodes, cfg.trajectories, seed=cfg.seed)
    return make_expert_set(
        demos, path, idx, every=cfg.subsample_every, seed=cfg.seed, pool="training"
    )


def heldout_expert_set(demos: Demonstrations, path, *, every: int = 20, seed: int = 0):
    """Every held-out demonstration, subsampled as the paper does: the evaluation's set.

    Parameters
    ----------
    demos : Demonstrations
    path : path-like
    every : int, default 20
    seed : int, default 0
        Seeds the subsampling offsets.

    Returns
    -------
    ExpertSet
        The episodes of :func:`demo_pools`' held-out pool, ``spec["pool"] == "held-out"``.
    """
    _, heldout = demo_pools(demos.n_episodes)
    return make_expert_set(demos, path, list(heldout), every=every, seed=seed, pool="held-out")


def expert_steps_of(expert: ExpertSet, demos: Demonstrations) -> list[np.ndarray]:
    """The step indices behind an expert set's points (for BC's pairs and transitions).

    Returns
    -------
    list of numpy.ndarray
        :func:`subsample_steps` of ``expert.spec``'s indices, every and seed.
    """
    spec = expert.spec
    return subsample_steps(
        demos, spec["indices"], every=spec["subsample_every"], seed=spec["subsample_seed"]
    )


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
    where = f"{str(path)!r} is not a valid expert set"
    try:
        # every header is checked (shapes, dtypes, declared sizes) before any data is read
        with open_arrays(path, ("spec",), raise_with="a smaller expert set") as arrays:
            head = arrays.headers.get("spec")
            if head is None or head.dtype.kind != "U" or head.shape != ():
                raise ValueError(f"{where}: it has no JSON text field 'spec'")
            spec = json.loads(str(arrays.read("spec")))
            count = spec.get("trajectories") if isinstance(spec, dict) else None
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise ValueError(f"{where}: its spec names no trajectory count")
            names = [f"trajectory_{k}" for k in range(count)]
            missing = [n for n in names if n not in arrays.names]
            if missing:
                raise ValueError(f"{where}: it lacks {missing[:3]} of {count} trajectories")
            arrays.check(names)
            heads = [arrays.headers[n] for n in names]
            if any(len(h.shape) != 2 or h.shape[0] == 0 or h.dtype.kind != "f" for h in heads):
                raise ValueError(f"{where}: it holds an empty, non-2-D or non-float trajectory")
            if len({h.shape[1] for h in heads}) != 1:
                raise ValueError(f"{where}: its trajectories differ in their number of columns")
            trajectories = [arrays.read(n) for n in names]
    except ArchiveError as exc:
        raise ValueError(f"{where}: {exc}") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return ExpertSet(trajectories, spec)
