r"""The evaluation protocol of Sinkhorn Imitation Learning, seeded.

The paper's Table 1 metric compares each learner test episode (all its steps,
uniform weights) with one uniformly random expert trajectory (50 points, the
expert's 1000 steps taken every 20th from a random offset) by the fixed-cosine
Sinkhorn distance at ``reg=0.01``, and reports the mean and standard deviation
over the episodes. Here that protocol is three small functions,
:func:`subsample`, :func:`pair_episodes` and :func:`evaluate`, with every random
choice drawn from a seed. :func:`evaluate` adds what the reference code does not
offer: the average over all expert trajectories, one distance between the
pooled data sets, and a bootstrap confidence interval of the mean.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from occmatch import bounded
from occmatch._arrays import as_samples, backend_of, is_tensor, read_only, to_float64
from occmatch._typing import Array, CostLike, ProgressOption, Samples, Seed, Terminated
from occmatch.sinkhorn import solve_pairs, warn_metric_unconverged
from occmatch.validation import (
    check_confidence,
    check_int,
    check_memory,
    check_progress,
    check_reg,
    check_tol,
)
from occmatch.variants import (
    check_absorbing_cost,
    check_discount,
    check_horizon,
    episode_occupancy,
    occupancy_weights,
    variants_on,
)

__all__ = ["Evaluation", "evaluate", "pair_episodes", "subsample"]


def _generator(rng: Any, name: str) -> np.random.Generator:
    """Return a numpy Generator from a Generator or a nonnegative int seed."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        if rng < 0:
            raise ValueError(f"{name} must be a nonnegative seed, got {rng}")
        return np.random.default_rng(int(rng))
    raise TypeError(f"{name} must be an int seed or a numpy.random.Generator, got {rng!r}")


def subsample(
    episode: Samples, *, every: int = 20, offset: int | None = None, rng: Seed | None = None
) -> Array:
    r"""Every ``every``-th step of an episode, starting at ``offset``.

    Returns the rows ``offset, offset + every, offset + 2 every, ...`` of the
    episode's samples: a 1000-step episode with ``every=20`` gives 50 points, as
    the paper's expert demonstrations. Without ``offset``, it is drawn uniformly
    from ``[0, every)`` (from ``[0, n)`` for an episode of ``n < every`` steps, so
    that a sample remains) with ``rng``.

    Parameters
    ----------
    episode : array_like (n, d), tuple (observations, actions), mapping, or list of episodes
        The steps, read by :func:`occmatch.as_samples` (an (observations,
        actions) tuple becomes ``[observation, action]`` rows).
    every : int, default 20
        The step between kept rows, at least 1.
    offset : int, optional
        The first kept row, in ``[0, every)`` and below ``n``.
    rng : int or numpy.random.Generator, optional
        Seed or generator of the random offset; required when ``offset`` is None,
        and not allowed with it.

    Returns
    -------
    samples : numpy.ndarray or torch.Tensor, shape (ceil((n - offset) / every), d)
        Of the episode's array type and dtype (a view where no conversion was needed).

    Raises
    ------
    ValueError
        ``every < 1``, ``offset`` outside ``[0, every)`` or not below ``n``, both or
        neither of ``offset`` and ``rng``, or invalid samples.
    TypeError
        ``every``, ``offset`` or ``rng`` of the wrong type.

    Examples
    --------
    >>> import numpy as np
    >>> steps = np.arange(20.0).reshape(10, 2)
    >>> subsample(steps, every=4, offset=1)
    array([[ 2.,  3.],
           [10., 11.],
           [18., 19.]])
    >>> subsample(steps, every=5, rng=0).shape  # a random offset in [0, 5)
    (2, 2)
    """
    every = check_int(every, "every", 1)
    samples = as_samples(episode, "episode")
    n = samples.shape[0]
    if offset is None:
        if rng is None:
            raise ValueError(
                "subsample needs offset (a fixed first row) or rng (a seed or "
                "numpy.random.Generator for a random one); got neither"
            )
        offset = int(_generator(rng, "rng").integers(min(every, n)))
    else:
        if rng is not None:
            raise ValueError("give offset or rng, not both: rng only draws a missing offset")
        offset = check_int(offset, "offset", 0)
        if offset >= every:
            raise ValueError(f"offset must lie in [0, every) = [0, {every}), got {offset}")
        if offset >= n:
            raise ValueError(
                f"offset {offset} leaves no sample of an episode of shape {tuple(samples.shape)}"
            )
    return samples[offset::every]


def pair_episodes(n_learner: int, n_expert: int, *, rng: Seed) -> np.ndarray:
    """One uniformly random expert trajectory for each learner episode.

    Parameters
    ----------
    n_learner : int
        Number of learner episodes, at least 1.
    n_expert : int
        Number of expert trajectories, at least 1.
    rng : int or numpy.random.Generator
        Seed or generator of the draw (with replacement: experts may repeat).

    Returns
    -------
    pairing : numpy.ndarray of int64, shape (n_learner,)
        ``pairing[i]`` in ``[0, n_expert)`` is the expert index of episode ``i``.

    Examples
    --------
    >>> p = pair_episodes(5, 3, rng=0)
    >>> p.shape, bool(((0 <= p) & (p < 3)).all())
    ((5,), True)
    """
    n_learner = check_int(n_learner, "n_learner", 1)
    n_expert = check_int(n_expert, "n_expert", 1)
    return _generator(rng, "rng").integers(0, n_expert, size=n_learner, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Evaluation:
    r"""The outcome of :func:`evaluate`: Python floats and read-only numpy arrays.

    Attributes
    ----------
    per_episode : numpy.ndarray of float64, shape (n_learner,)
        Sinkhorn distance of each learner episode to its paired expert trajectory
        (the paper's Table 1 protocol).
    mean : float
        Mean of ``per_episode``.
    std : float
        Population standard deviation of ``per_episode`` (``ddof=0``, as the
        reference code's ``np.std``).
    pairing : numpy.ndarray of int64, shape (n_learner,)
        The expert trajectory index of each learner episode.
    all_trajectories : float or None
        Mean over episodes of each episode's mean distance to *all* expert
        trajectories (None when not computed).
    pooled : float or None
        One Sinkhorn distance between all expert samples pooled and all learner
        samples pooled, each sample weighted equally (None when not computed).
    ci : tuple (float, float) or None
        Percentile bootstrap confidence interval ``(low, high)`` of ``mean``
        (None when ``bootstrap=0``).
    confidence : float
        The level of ``ci``.
    distances : numpy.ndarray of float64, shape (n_learner, n_expert), or None
        Every episode's distance to every expert trajectory, when
        ``all_trajectories`` was computed.
    converged : bool
        Whether every Sinkhorn solve behind this evaluation (each episode against
        its expert trajectories, and the pooled pair) reached ``tol`` within
        ``max_iter``. When False the distances are those of plans that miss their
        marginals, and :func:`evaluate` has issued a ``ConvergenceWarning``.
    max_marginal_error : float
        The worst marginal error over those solves,
        :math:`\max_k \max(\|P_k 1 - a_k\|_2, \|P_k^\top 1 - b_k\|_2)`; at most
        ``tol`` exactly when ``converged``.
    """

    per_episode: np.ndarray
    mean: float
    std: float
    pairing: np.ndarray
    all_trajectories: float | None
    pooled: float | None
    ci: tuple[float, float] | None
    confidence: float
    distances: np.ndarray | None
    converged: bool
    max_marginal_error: float


def _sample_sets(xs: Any, name: str, what: str) -> list:
    if isinstance(xs, (np.ndarray, Mapping, str)) or is_tensor(xs):
        raise TypeError(
            f"{name} must be a list with one {what} per entry, got {type(xs).__name__} "
            "(for a 3-D array use list(array))"
        )
    if not isinstance(xs, (list, tuple)):
        raise TypeError(f"{name} must be a list with one {what} per entry, got {type(xs).__name__}")
    if len(xs) == 0:
        raise ValueError(f"{name} is empty: give at least one {what}")
    return [as_samples(x, f"{name}[{i}]") for i, x in enumerate(xs)]


def _check_dims(experts: list, learners: list) -> None:
    backend_of(*experts, *learners)
    d = experts[0].shape[1]
    for name, sets in (("expert_trajectories", experts), ("learner_episodes", learners)):
        for i, s in enumerate(sets):
            if s.shape[1] != d:
                raise ValueError(
                    f"{name}[{i}] has shape {tuple(s.shape)}, but expert_trajectories[0] "
                    f"has {d} features (shape {tuple(experts[0].shape)}); all sample "
                    "sets must have the same feature dimension"
                )


def _concat_rows(sets: list) -> Any:
    if is_tensor(sets[0]):
        torch = sys.modules["torch"]
        return torch.cat([s.to(sets[0].dtype) for s in sets], dim=0)
    return np.concatenate(sets, axis=0)


def _check_flag(x: Any, name: str) -> bool:
    if not isinstance(x, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {x!r}")
    return bool(x)


def _bootstrap_ci(
    values: np.ndarray, n_boot: int, confidence: float, rng: np.random.Generator
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values``."""
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    means = values[idx].mean(axis=1)
    alpha = 1.0 - confidence
    low, high = np.quantile(means, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(low), float(high)


def _check_pairing(pairing: Any, n_learner: int, n_expert: int) -> np.ndarray:
    arr = np.asarray(pairing)
    if arr.shape != (n_learner,) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"pairing must hold one integer expert index per learner episode, shape "
            f"({n_learner},), got shape {arr.shape} of dtype {arr.dtype}"
        )
    if ((arr < 0) | (arr >= n_expert)).any():
        raise ValueError(
            f"pairing must lie in [0, {n_expert}), got values {arr.min()}..{arr.max()}"
        )
    return arr.astype(np.int64)


def _uniform_or(w: np.ndarray, alpha: float) -> np.ndarray | None:
    """None for uniform weights without absorbing mass (the paper's solve, bit for bit)."""
    if alpha == 0.0 and np.allclose(w, w[0], rtol=1e-13, atol=0.0):
        return None
    return w


def _occupancies(raw, sets, terminated, name, horizon, discount, every, rng):
    """Per-set and pooled (samples, weights, absorbing mass) under the variant options.

    Each entry of ``raw`` is one episode; with ``every`` its rows are subsampled
    from a random offset drawn from ``rng`` (as :func:`subsample` draws it).
    """
    if terminated is not None:
        terminated = np.asarray(terminated)
        if terminated.shape != (len(sets),) or terminated.dtype != np.bool_:
            raise ValueError(
                f"the terminated flags of {name} must be {len(sets)} bools, got shape "
                f"{terminated.shape} of dtype {terminated.dtype}"
            )
    per, lengths, flags, times = [], [], [], []
    for i, (x, samples) in enumerate(zip(raw, sets, strict=True)):
        n = samples.shape[0]
        if terminated is None:
            flag = (
                bool(occupancy_weights(x, name=f"{name}[{i}]").terminated.any())
                if (horizon is not None)
                else False
            )
        else:
            flag = bool(terminated[i])
        t = np.arange(n)
        if every is not None:
            offset = int(rng.integers(min(every, n)))
            t, samples = t[offset::every], samples[offset::every]
        w, alpha = episode_occupancy(
            [n], [flag], horizon=horizon, discount=discount, times=[t], name=f"{name}[{i}]"
        )
        per.append((samples, _uniform_or(w, alpha), alpha))
        lengths.append(n)
        flags.append(flag)
        times.append(t)
    w, alpha = episode_occupancy(
        lengths, flags, horizon=horizon, discount=discount, times=times, name=name
    )
    pooled = (_concat_rows([p[0] for p in per]), _uniform_or(w, alpha), alpha)
    return per, pooled


def evaluate(
    expert_trajectories: Sequence[Samples],
    learner_episodes: Sequence[Samples],
    *,
    cost: CostLike = "cosine",
    reg: float = 0.01,
    seed: int = 0,
    subsample_every: int | None = None,
    all_trajectories: bool = True,
    pooled: bool = True,
    bootstrap: int = 1000,
    confidence: float = 0.95,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Terminated = None,
    learner_terminated: Terminated = None,
    absorbing_cost: float | None = None,
    pairing: npt.ArrayLike | None = None,
    memory: int | str | None = None,
    progress: ProgressOption = False,
) -> Evaluation:
    r"""Sinkhorn metric of learner episodes against expert trajectories.

    The paper's protocol: each learner episode :math:`y^{(i)}` (all its steps,
    weights :math:`1/L_i`) is paired with one uniformly random expert trajectory
    :math:`x^{(\pi_i)}` (weights :math:`1/50` for 50 points) and scored by

    .. math:: d_i = W_\varepsilon\big(x^{(\pi_i)}, y^{(i)}\big) = \langle P_i, C_i \rangle,

    the transport cost of the entropic plan (:func:`occmatch.sinkhorn_distance`,
    no entropy term, no debiasing); the report is the mean and standard
    deviation of :math:`d_1, \dots, d_N`. Optionally also:

    - ``all_trajectories``: :math:`\frac1N \sum_i \frac1K \sum_k
      W_\varepsilon(x^{(k)}, y^{(i)})`, the same metric without the pairing's
      randomness;
    - ``pooled``: :math:`W_\varepsilon(\bigcup_k x^{(k)}, \bigcup_i y^{(i)})`, one
      distance between the whole data sets (every sample weighted equally, so a
      longer episode counts more), on the full data (every expert and learner
      sample). Its plan has :math:`\sum_k |x^{(k)}| \times \sum_i |y^{(i)}|`
      entries (32,000 x 50,000 for 32 full trajectories and 50 full episodes):
      when its dense solve does not fit ``memory`` it is solved on the
      memory-bounded path (:mod:`occmatch.bounded`), in blocks, apart from the
      other pairs;
    - ``ci``: a percentile bootstrap interval of the mean over episodes.

    All distances are computed in one batched call of
    :func:`occmatch.sinkhorn_distances`. The expert trajectories are used as
    given (the paper's data are already subsampled) unless ``subsample_every``
    is set; learner episodes are never subsampled, as in the paper.

    Parameters
    ----------
    expert_trajectories : list of K sample sets
        Each an array (n_k, d), an (observations, actions) tuple, a mapping or an
        episode object (see :func:`occmatch.as_samples`).
    learner_episodes : list of N sample sets
        Of the same forms, array type and feature dimension.
    cost : str or callable, default "cosine"
        The ground cost (see :func:`occmatch.sinkhorn_distance`).
    reg : float, default 0.01
        Entropic regularisation (POT's convention), the paper's value by default.
    seed : int, default 0
        Seeds the pairing, the subsampling offsets and the bootstrap (three
        independent streams spawned from it, so turning one on or off leaves the
        others unchanged).
    subsample_every : int, optional
        Subsample each expert trajectory every this many steps, from its own
        random offset (see :func:`subsample`).
    all_trajectories : bool, default True
        Also compute every episode against every expert trajectory.
    pooled : bool, default True
        Also compute the pooled distance.
    bootstrap : int, default 1000
        Number of bootstrap resamples of the episodes; 0 for no interval.
    confidence : float, default 0.95
        Level of the interval, in (0, 1).
    max_iter : int, default 100000
    tol : float, default 1e-9
        As in :func:`occmatch.sinkhorn_distance`, for every solve.
    horizon, discount, absorbing_cost : optional
        The occupancy variants of :func:`occmatch.sinkhorn_distance`
        (:mod:`occmatch.variants`), applied to every expert trajectory and learner
        episode, each one episode (an expert trajectory's weights and absorbing
        mass come from its full length; with ``subsample_every`` the kept rows
        take the weights of their time steps, rescaled to the trajectory's mass),
        and to the pooled sets (each episode's share :math:`Z_{T_i} / \sum_k Z_{T_k}`).
        Give full-length expert episodes with ``subsample_every`` when
        ``discount`` is set: rows of a pre-subsampled trajectory are read as
        consecutive steps.
    expert_terminated, learner_terminated : None or list of bools
        Whether each expert trajectory / learner episode terminated (with
        ``horizon``); None reads Minari's ``terminations`` of episode mappings or
        objects.
    pairing : None or array_like of int, shape (N,)
        The expert trajectory index of each learner episode; None draws it from
        ``seed`` (:func:`pair_episodes`).
    memory : None, int or str, optional
        Memory budget of the pooled solve, in bytes or a string such as ``"1GB"``
        (see :func:`occmatch.sinkhorn_distance`): a pooled pair whose dense solve
        fits it is solved with the other pairs, exactly as without this option; a
        larger one on the bounded path (not with ``horizon`` or ``discount``,
        which raise ValueError there). None: 4 GiB, or a quarter of the physical
        memory where less.
    progress : bool or callable, default False
        Progress reports of a bounded pooled solve (see
        :func:`occmatch.sinkhorn_distance`).

    Returns
    -------
    Evaluation
        ``per_episode`` (N,), ``mean``, ``std``, ``pairing`` (N,),
        ``all_trajectories``, ``pooled``, ``ci``, ``confidence``, ``distances``
        (N, K), ``converged`` (bool) and ``max_marginal_error`` (float): Python
        scalars and read-only float64 / int64 numpy arrays, whatever the inputs'
        array type (no gradient).

    Raises
    ------
    EpsilonScalingError
        (a ValueError) When ``max_iter`` runs out during epsilon-scaling in some
        solve, before the schedule reaches ``reg`` (see
        :func:`occmatch.sinkhorn_distance`).
    ValueError
        Empty lists, mismatched feature dimensions, invalid samples or options.
    TypeError
        Options of the wrong type, lists given as arrays, or numpy and torch mixed.

    Warns
    -----
    ConvergenceWarning
        When some solve reaches ``max_iter`` before ``tol``; the result then has
        ``converged=False`` and ``max_marginal_error > tol``.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> experts = [rng.normal(size=(50, 4)) for _ in range(3)]
    >>> episodes = [rng.normal(size=(n, 4)) for n in (80, 100, 120, 90)]
    >>> ev = evaluate(experts, episodes, seed=0)
    >>> ev.per_episode.shape, ev.pairing.shape, ev.distances.shape
    ((4,), (4,), (4, 3))
    >>> bool(np.isclose(ev.mean, ev.per_episode.mean()))
    True
    >>> bool(ev.ci[0] <= ev.mean <= ev.ci[1])
    True
    >>> ev.converged, ev.max_marginal_error <= 1e-9
    (True, True)
    """
    reg, seed, all_trajectories, pooled, n_boot, confidence, max_iter, tol, subsample_every = (
        _check_options(
            reg, seed, all_trajectories, pooled, bootstrap, confidence, max_iter, tol,
            subsample_every,
        )
    )  # fmt: skip
    variants, horizon, discount, absorbing_cost = _check_variant_options(
        horizon, discount, expert_terminated, learner_terminated, absorbing_cost
    )
    experts = _sample_sets(expert_trajectories, "expert_trajectories", "expert trajectory")
    learners = _sample_sets(learner_episodes, "learner_episodes", "learner episode")
    _check_dims(experts, learners)
    sub_seq, pair_seq, boot_seq = np.random.SeedSequence(seed).spawn(3)
    experts, learners, occ = _solved_sets(
        (expert_trajectories, experts, expert_terminated),
        (learner_episodes, learners, learner_terminated),
        variants, horizon, discount, subsample_every, np.random.default_rng(sub_seq),
    )  # fmt: skip
    n_learner, n_expert = len(learners), len(experts)
    if pairing is None:
        pairing = pair_episodes(n_learner, n_expert, rng=np.random.default_rng(pair_seq))
    else:
        pairing = _check_pairing(pairing, n_learner, n_expert)

    e_index, l_index = _pair_indices(pairing, n_learner, n_expert, all_trajectories)
    pair_experts = [experts[k] for k in e_index]
    pair_learners = [learners[i] for i in l_index]
    memory = check_memory(memory)
    progress = check_progress(progress)
    bounded_pool = None
    if pooled:
        pool, on_bounded = _pooled_pair(experts, learners, variants, memory)
        if on_bounded:
            bounded_pool = pool
        else:
            pair_experts.append(pool[0])
            pair_learners.append(pool[1])
    e_weights, l_weights, absorbing = _pair_weights(occ, e_index, l_index, pooled, absorbing_cost)
    values, converged, errors, stalled = _solve_all(
        pair_experts, pair_learners, bounded_pool, is_tensor(experts[0]),
        cost=cost, reg=reg, expert_weights=e_weights, learner_weights=l_weights,
        max_iter=max_iter, tol=tol, absorbing=absorbing, memory=memory, progress=progress,
    )  # fmt: skip
    warn_metric_unconverged(
        converged,
        errors,
        max_iter,
        tol,
        "The Evaluation returned records this: see its converged and max_marginal_error.",
        stalled=stalled,
    )
    return _evaluation(
        values, converged, errors, pairing, n_expert, all_trajectories, pooled, n_boot,
        confidence, boot_seq,
    )  # fmt: skip


def _check_options(
    reg, seed, all_trajectories, pooled, bootstrap, confidence, max_iter, tol, subsample_every
):
    """The checked numeric and flag options of :func:`evaluate`, in its order of checks.

    Returns
    -------
    tuple
        ``(reg, seed, all_trajectories, pooled, n_boot, confidence, max_iter, tol,
        subsample_every)``: floats, ints and bools (``n_boot`` 0 for no interval,
        ``subsample_every`` None when not given).
    """
    reg = check_reg(reg)
    seed = check_int(seed, "seed", 0)
    all_trajectories = _check_flag(all_trajectories, "all_trajectories")
    pooled = _check_flag(pooled, "pooled")
    n_boot = 0 if bootstrap is None else check_int(bootstrap, "bootstrap", 0)
    confidence = check_confidence(confidence)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_tol(tol)
    if subsample_every is not None:
        subsample_every = check_int(subsample_every, "subsample_every", 1)
    return reg, seed, all_trajectories, pooled, n_boot, confidence, max_iter, tol, subsample_every


def _check_variant_options(
    horizon, discount, expert_terminated, learner_terminated, absorbing_cost
):
    """The checked occupancy-variant options of :func:`evaluate`.

    Returns
    -------
    tuple
        ``(variants, horizon, discount, absorbing_cost)``: whether ``horizon`` or
        ``discount`` is set, and the three options checked (None where not given).
    """
    variants = variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost)
    horizon, discount = check_horizon(horizon), check_discount(discount)
    absorbing_cost = check_absorbing_cost(absorbing_cost)
    return variants, horizon, discount, absorbing_cost


def _solved_sets(expert_side, learner_side, variants, horizon, discount, every, rng):
    """The sample sets that enter the solves, subsampled and weighted as the options say.

    ``expert_side`` and ``learner_side`` are ``(raw, sets, terminated)``: the sets as
    given, as :func:`_sample_sets` read them, and their terminated flags. Only the
    expert sets are subsampled (every ``every`` rows, offsets drawn from ``rng``).

    Returns
    -------
    experts, learners : list of arrays
        The K expert sets, each (n_k, d) (or fewer rows when subsampled), and the N
        learner sets, each (L_i, d).
    occupancies : tuple or None
        ``(e_occ, e_pool, l_occ, l_pool)`` of :func:`_occupancies` for both sides
        with ``horizon`` or ``discount``; None without.
    """
    e_raw, experts, e_terminated = expert_side
    l_raw, learners, l_terminated = learner_side
    if variants:
        e_occ, e_pool = _occupancies(
            e_raw,
            experts,
            e_terminated,
            "expert_trajectories",
            horizon,
            discount,
            every,
            rng,
        )
        l_occ, l_pool = _occupancies(
            l_raw,
            learners,
            l_terminated,
            "learner_episodes",
            horizon,
            discount,
            None,
            rng,
        )
        experts, learners = [o[0] for o in e_occ], [o[0] for o in l_occ]
        return experts, learners, (e_occ, e_pool, l_occ, l_pool)
    if every is not None:
        experts = [subsample(e, every=every, rng=rng) for e in experts]
    return experts, learners, None


def _pair_indices(
    pairing: np.ndarray, n_learner: int, n_expert: int, all_trajectories: bool
) -> tuple[list[int], list[int]]:
    """The expert and learner index of each solved pair but the pooled one.

    Returns
    -------
    e_index, l_index : list of int
        Of length ``n_learner * n_expert`` (learner-major: every expert for each
        episode) with ``all_trajectories``, else ``n_learner`` (the pairing).
    """
    if all_trajectories:
        e_index = [k for _ in range(n_learner) for k in range(n_expert)]
        l_index = [i for i in range(n_learner) for _ in range(n_expert)]
    else:
        e_index, l_index = [int(k) for k in pairing], list(range(n_learner))
    return e_index, l_index


def _pooled_pair(experts: list, learners: list, variants: bool, memory: int | None):
    """The pooled pair and whether its dense solve exceeds ``memory``.

    Returns
    -------
    pool : tuple (pool_x, pool_y)
        All expert samples, shape (sum_k n_k, d), and all learner samples, shape
        (sum_i L_i, d); detached from autograd when they go to the bounded path.
    on_bounded : bool
        Whether the pair is solved on the memory-bounded path.

    Raises
    ------
    ValueError
        When it does not fit ``memory`` with ``horizon`` or ``discount``.
    """
    pool_x, pool_y = _concat_rows(experts), _concat_rows(learners)
    shape = (pool_x.shape[0] + variants, pool_y.shape[0] + variants)
    if bounded.uses_bounded([shape], memory):
        if variants:
            raise ValueError(
                "the pooled distance's dense solve does not fit memory, and the "
                "memory-bounded path does not take horizon or discount: give "
                f"memory of at least {bounded.dense_bytes([shape])} bytes, "
                "or pooled=False"
            )
        return tuple(p.detach() if is_tensor(p) else p for p in (pool_x, pool_y)), True
    return (pool_x, pool_y), False


def _pair_weights(occ, e_index: list, l_index: list, pooled: bool, absorbing_cost):
    """The weights and absorbing masses of the batched pairs under the variant options.

    Returns
    -------
    e_weights, l_weights : list or None
        One weight vector (or None for uniform weights) per batched pair, the pooled
        one last when ``pooled``; None without ``horizon`` and ``discount``
        (``occ`` None).
    absorbing : tuple or None
        ``(alphas, betas, absorbing_cost)`` of :func:`occmatch.sinkhorn.solve_pairs`,
        None without the variants.
    """
    if occ is None:
        return None, None, None
    e_occ, e_pool, l_occ, l_pool = occ
    e_sides = [e_occ[k] for k in e_index] + ([e_pool] if pooled else [])
    l_sides = [l_occ[i] for i in l_index] + ([l_pool] if pooled else [])
    e_weights, l_weights = [o[1] for o in e_sides], [o[1] for o in l_sides]
    absorbing = ([o[2] for o in e_sides], [o[2] for o in l_sides], absorbing_cost)
    return e_weights, l_weights, absorbing


def _solve_all(
    pair_experts, pair_learners, bounded_pool, torch_inputs, *, memory, progress, **solve
):
    """Every solve of :func:`evaluate`: the batched pairs, then a bounded pooled pair.

    ``solve`` holds the keyword arguments of :func:`occmatch.sinkhorn.solve_pairs`
    (``cost``, ``reg``, ``max_iter`` and ``tol`` are also those of the bounded solve).

    Returns
    -------
    values : numpy.ndarray of float64, shape (B,)
        The distance of each pair, the bounded pooled one last where there is one.
    converged, errors, stalled : numpy.ndarray, shape (B,)
        Each solve's convergence flag, marginal error and stall flag (False for the
        batched solves).
    """
    no_grad = sys.modules["torch"].no_grad() if torch_inputs else contextlib.nullcontext()
    with no_grad:
        res = solve_pairs(pair_experts, pair_learners, **solve)
    values = np.array(to_float64(res.values), dtype=np.float64)
    converged, errors = np.asarray(res.converged), np.asarray(res.errors)
    stalled = np.zeros(converged.shape, dtype=bool)
    if bounded_pool is not None:
        cost, reg, max_iter, tol = (solve[k] for k in ("cost", "reg", "max_iter", "tol"))
        pool = bounded.solve_samples(
            *bounded_pool, None, None, cost, reg, max_iter, tol, memory, progress
        )
        values = np.append(values, pool.value)
        converged = np.append(converged, pool.converged)
        errors = np.append(errors, pool.error)
        stalled = np.append(stalled, pool.stalled)
    return values, converged, errors, stalled


def _evaluation(
    values,
    converged,
    errors,
    pairing,
    n_expert,
    all_trajectories,
    pooled,
    n_boot,
    confidence,
    boot_seq,
) -> Evaluation:
    """The :class:`Evaluation` of the solves' results.

    ``values`` (B,) lists the pairs' distances in solve order: the N x K pairs
    learner-major with ``all_trajectories`` (else the N paired ones), then the
    pooled pair when ``pooled``; the bootstrap draws from ``boot_seq``.

    Returns
    -------
    Evaluation
        With read-only arrays: ``per_episode`` (N,), ``pairing`` (N,) and
        ``distances`` (N, K) or None.
    """
    n_learner = len(pairing)
    pooled_value = float(values[-1]) if pooled else None
    distances = None
    if all_trajectories:
        distances = values[: n_learner * n_expert].reshape(n_learner, n_expert)
        per_episode = distances[np.arange(n_learner), pairing].copy()
        all_value = float(distances.mean(axis=1).mean())
        distances = read_only(distances.copy())
    else:
        per_episode = values[:n_learner].copy()
        all_value = None
    ci = None
    if n_boot:
        ci = _bootstrap_ci(per_episode, n_boot, confidence, np.random.default_rng(boot_seq))
    return Evaluation(
        per_episode=read_only(per_episode),
        mean=float(per_episode.mean()),
        std=float(per_episode.std()),
        pairing=read_only(pairing),
        all_trajectories=all_value,
        pooled=pooled_value,
        ci=ci,
        confidence=confidence,
        distances=distances,
        converged=bool(converged.all()),
        max_marginal_error=float(errors.max()),
    )
