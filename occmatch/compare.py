r"""Comparisons with confidence: two learners under one pairing, and runs over seeds.

:func:`compare` scores two learners against the same expert trajectories and
reports the difference of their metrics with a paired bootstrap interval and a
permutation p-value. :func:`aggregate` summarises one metric over training runs
(seeds) the way Agarwal et al. (2021, "Deep reinforcement learning at the edge
of the statistical precipice") recommend: the mean, the interquartile mean and
stratified bootstrap intervals. Everything random is drawn from a seed.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from occmatch._arrays import read_only
from occmatch._typing import Samples
from occmatch.protocol import evaluate, pair_episodes
from occmatch.validation import check_confidence, check_int

__all__ = ["Aggregate", "Comparison", "aggregate", "compare"]


@dataclass(frozen=True, eq=False)
class Comparison:
    r"""The outcome of :func:`compare`: Python floats and read-only numpy arrays.

    Attributes
    ----------
    difference : float
        ``mean_a - mean_b``: positive when learner A is farther from the expert
        than learner B (the metrics are distances: smaller is better).
    mean_a, mean_b : float
        The metric of each learner: the mean over its episodes of each episode's
        distance to its paired expert trajectory.
    per_episode_a : numpy.ndarray of float64, shape (N_a,)
    per_episode_b : numpy.ndarray of float64, shape (N_b,)
        The per-episode distances.
    pairing : numpy.ndarray of int64, shape (max(N_a, N_b),)
        The expert trajectory index of episode ``i`` of both learners (learner A's
        episode ``i`` and learner B's episode ``i`` meet the same trajectory).
    paired : bool
        True when ``N_a == N_b``: the bootstrap resamples episode indices jointly and
        the permutation test swaps the two learners within each index. False: the
        two sets are resampled independently and the permutation test shuffles
        the pooled episodes between the learners.
    ci : tuple (float, float)
        Percentile bootstrap interval of ``difference`` at level ``confidence``.
    confidence : float
    p_value : float
        Two-sided permutation p-value of ``difference`` (the null: the two
        learners' per-episode distances are exchangeable), computed as
        :math:`(1 + \#\{|d^\ast| \ge |d|\}) / (1 + R)` over ``R`` permutations.
    significant : bool
        ``p_value < alpha``.
    alpha : float
        The level of the test.
    n_boot, n_perm : int
        The numbers of bootstrap resamples and permutations.
    """

    difference: float
    mean_a: float
    mean_b: float
    per_episode_a: np.ndarray
    per_episode_b: np.ndarray
    pairing: np.ndarray
    paired: bool
    ci: tuple[float, float]
    confidence: float
    p_value: float
    significant: bool
    alpha: float
    n_boot: int
    n_perm: int


def _interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    q = 1.0 - confidence
    low, high = np.quantile(values, [q / 2.0, 1.0 - q / 2.0])
    return float(low), float(high)


def _alpha(alpha: Any) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
        raise TypeError(f"alpha must be a number in (0, 1), got {alpha!r}")
    if not 0.0 < float(alpha) < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    return float(alpha)


def paired_difference_test(
    a: np.ndarray,
    b: np.ndarray,
    *,
    n_boot: int,
    n_perm: int,
    confidence: float,
    rng: np.random.Generator,
) -> tuple[tuple[float, float], float, bool]:
    """Bootstrap interval and permutation p-value of ``mean(a) - mean(b)``.

    Returns
    -------
    ci : tuple (float, float)
    p_value : float
    paired : bool
        Whether ``a`` and ``b`` were treated as pairs (equal lengths).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = a.mean() - b.mean()
    boot_rng, perm_rng = rng.spawn(2)
    paired = a.shape == b.shape
    if paired:
        diff = a - b
        idx = boot_rng.integers(0, len(diff), size=(n_boot, len(diff)))
        boots = diff[idx].mean(axis=1)
        signs = perm_rng.choice(np.array([-1.0, 1.0]), size=(n_perm, len(diff)))
        perms = (signs * diff).mean(axis=1)
    else:
        ia = boot_rng.integers(0, len(a), size=(n_boot, len(a)))
        ib = boot_rng.integers(0, len(b), size=(n_boot, len(b)))
        boots = a[ia].mean(axis=1) - b[ib].mean(axis=1)
        pooled = np.concatenate([a, b])
        perms = np.empty(n_perm)
        for r in range(n_perm):
            p = perm_rng.permutation(pooled)
            perms[r] = p[: len(a)].mean() - p[len(a) :].mean()
    # Rounding must not separate a permuted statistic equal to the observed one.
    tol = 1e-12 * max(1.0, abs(d))
    p_value = (1.0 + np.count_nonzero(np.abs(perms) >= abs(d) - tol)) / (1.0 + n_perm)
    return _interval(boots, confidence), float(p_value), paired


def compare(
    expert_trajectories: Sequence[Samples],
    learner_a: Sequence[Samples],
    learner_b: Sequence[Samples],
    *,
    seed: int = 0,
    n_boot: int = 2000,
    n_perm: int = 2000,
    confidence: float = 0.95,
    alpha: float = 0.01,
    **metric: object,
) -> Comparison:
    r"""The difference of two learners' metrics, with an interval and a p-value.

    Both learners are scored by :func:`occmatch.evaluate` with the same options
    (``**metric``: ``cost``, ``reg``, ``subsample_every``, ``horizon``,
    ``discount``, ``absorbing_cost``, ``max_iter``, ``tol``) and the same
    *pairing*: one expert trajectory index :math:`\pi_i` is drawn from ``seed``
    for each episode index :math:`i < \max(N_a, N_b)`, and episode :math:`i` of
    either learner is compared with trajectory :math:`\pi_i` (with subsampling,
    every trajectory is subsampled once, identically for both). The statistic is

    .. math:: \Delta = \frac{1}{N_a} \sum_i d^a_i - \frac{1}{N_b} \sum_i d^b_i .

    With equal episode counts the episodes are pairs :math:`(d^a_i, d^b_i)`
    sharing their expert trajectory: the interval is a percentile bootstrap of
    the mean of :math:`d^a_i - d^b_i` over resampled indices, and the p-value
    that of a sign-flip permutation test (swapping the learners within a pair).
    With unequal counts, the bootstrap resamples each learner's episodes
    independently and the permutation test shuffles the pooled episodes.

    Parameters
    ----------
    expert_trajectories : list of K sample sets
        As in :func:`occmatch.evaluate`.
    learner_a, learner_b : lists of N_a and N_b sample sets
        The episodes of the two learners.
    seed : int, default 0
        Seeds the pairing, the subsampling, the bootstrap and the permutations.
    n_boot : int, default 2000
        Bootstrap resamples, at least 1.
    n_perm : int, default 2000
        Permutations, at least 1.
    confidence : float, default 0.95
        The level of the interval.
    alpha : float, default 0.01
        The level of the test: ``significant`` is ``p_value < alpha``.
    **metric
        Options of :func:`occmatch.evaluate` (not ``seed``, ``pairing``,
        ``bootstrap`` or ``confidence``).

    Returns
    -------
    Comparison
        ``difference``, ``mean_a``, ``mean_b``, ``per_episode_a`` (N_a,),
        ``per_episode_b`` (N_b,), ``pairing`` (max(N_a, N_b),), ``paired``, ``ci``,
        ``confidence``, ``p_value``, ``significant``, ``alpha``, ``n_boot``,
        ``n_perm``.

    Raises
    ------
    ValueError, TypeError
        As :func:`occmatch.evaluate`, and for invalid ``n_boot``, ``n_perm``,
        ``confidence``, ``alpha`` or an option :func:`compare` sets itself.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> experts = [rng.normal(size=(20, 3)) for _ in range(4)]
    >>> near = [rng.normal(size=(30, 3)) for _ in range(8)]
    >>> far = [rng.normal(size=(30, 3)) + 2.0 for _ in range(8)]
    >>> c = compare(experts, far, near, seed=0, reg=0.1)
    >>> c.difference > 0, c.paired, c.ci[0] > 0
    (True, True, True)
    """
    seed = check_int(seed, "seed", 0)
    n_boot = check_int(n_boot, "n_boot", 1)
    n_perm = check_int(n_perm, "n_perm", 1)
    confidence = check_confidence(confidence)
    alpha = _alpha(alpha)
    for key in ("seed", "pairing", "bootstrap", "confidence", "all_trajectories", "pooled"):
        if key in metric:
            raise ValueError(f"compare sets {key} itself; it is not an option of the metric here")
    for name, xs in (("learner_a", learner_a), ("learner_b", learner_b)):
        if not isinstance(xs, (list, tuple)) or not xs:
            raise TypeError(f"{name} must be a non-empty list of episodes, got {type(xs).__name__}")
    if not isinstance(expert_trajectories, (list, tuple)) or not expert_trajectories:
        raise TypeError("expert_trajectories must be a non-empty list of sample sets")
    pair_seq, test_seq = np.random.SeedSequence(seed).spawn(2)
    n_a, n_b = len(learner_a), len(learner_b)
    pairing = pair_episodes(
        max(n_a, n_b), len(expert_trajectories), rng=np.random.default_rng(pair_seq)
    )
    common = dict(seed=seed, all_trajectories=False, pooled=False, bootstrap=0, **metric)
    ev_a = evaluate(expert_trajectories, list(learner_a), pairing=pairing[:n_a], **common)
    ev_b = evaluate(expert_trajectories, list(learner_b), pairing=pairing[:n_b], **common)
    a, b = np.array(ev_a.per_episode), np.array(ev_b.per_episode)
    ci, p_value, paired = paired_difference_test(
        a,
        b,
        n_boot=n_boot,
        n_perm=n_perm,
        confidence=confidence,
        rng=np.random.default_rng(test_seq),
    )
    return Comparison(
        difference=float(a.mean() - b.mean()),
        mean_a=float(a.mean()),
        mean_b=float(b.mean()),
        per_episode_a=read_only(a),
        per_episode_b=read_only(b),
        pairing=read_only(pairing),
        paired=paired,
        ci=ci,
        confidence=confidence,
        p_value=p_value,
        significant=bool(p_value < alpha),
        alpha=alpha,
        n_boot=n_boot,
        n_perm=n_perm,
    )


@dataclass(frozen=True, eq=False)
class Aggregate:
    """The outcome of :func:`aggregate`.

    Attributes
    ----------
    mean : float
        Mean over all runs (and tasks).
    iqm : float
        Interquartile mean: the mean of the middle 50% of all values (25% trimmed
        at each end, the ends weighted fractionally when the count is not a
        multiple of 4, so that it is defined for any number of runs).
    mean_ci, iqm_ci : tuple (float, float)
        Stratified percentile bootstrap intervals: runs resampled with
        replacement within each task (column), independently across tasks.
    confidence : float
    n_runs : int
    n_tasks : int
    values : numpy.ndarray of float64, shape (n_runs, n_tasks)
        The values aggregated (read-only).
    """

    mean: float
    iqm: float
    mean_ci: tuple[float, float]
    iqm_ci: tuple[float, float]
    confidence: float
    n_runs: int
    n_tasks: int
    values: np.ndarray


def interquartile_mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean of the middle half of ``values`` along ``axis`` (fractional end weights).

    Returns
    -------
    numpy.ndarray
        ``values`` reduced over ``axis``.
    """
    x = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    n = x.shape[axis]
    # Weight of each order statistic: the overlap of [i, i + 1) with [n/4, 3n/4).
    edges = np.arange(n + 1, dtype=np.float64)
    w = np.clip(np.minimum(edges[1:], 0.75 * n) - np.maximum(edges[:-1], 0.25 * n), 0.0, None)
    w = w / w.sum()
    shape = [1] * x.ndim
    shape[axis] = n
    return (x * w.reshape(shape)).sum(axis=axis)


def aggregate(
    values_per_run: npt.ArrayLike,
    *,
    seed: int = 0,
    n_boot: int = 2000,
    confidence: float = 0.95,
) -> Aggregate:
    """Mean, interquartile mean and stratified bootstrap intervals over runs.

    Parameters
    ----------
    values_per_run : array_like, shape (n_runs,) or (n_runs, n_tasks)
        One value per training run (seed), or per run and task (environment,
        number of expert trajectories, ...): a task is a stratum of the
        bootstrap. Finite numbers.
    seed : int, default 0
        Seeds the bootstrap.
    n_boot : int, default 2000
    confidence : float, default 0.95

    Returns
    -------
    Aggregate
        ``mean``, ``iqm``, ``mean_ci``, ``iqm_ci``, ``confidence``, ``n_runs``,
        ``n_tasks``, ``values`` (n_runs, n_tasks).

    Raises
    ------
    ValueError
        No runs, more than 2 dimensions, or non-finite values.
    TypeError
        Non-numeric values or options of the wrong type.

    Examples
    --------
    >>> agg = aggregate([0.10, 0.12, 0.11, 0.30, 0.09])
    >>> round(agg.mean, 3), round(agg.iqm, 4), agg.n_runs
    (0.144, 0.11, 5)
    >>> agg.iqm_ci[0] <= agg.iqm <= agg.iqm_ci[1]
    True
    """
    seed = check_int(seed, "seed", 0)
    n_boot = check_int(n_boot, "n_boot", 1)
    confidence = check_confidence(confidence)
    try:
        x = np.asarray(values_per_run, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(
            f"values_per_run must be numbers of shape (n_runs,) or (n_runs, n_tasks), "
            f"got {type(values_per_run).__name__}"
        ) from None
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ValueError(
            f"values_per_run must have shape (n_runs,) or (n_runs, n_tasks) with at least "
            f"one run, got shape {np.shape(values_per_run)}"
        )
    if not np.isfinite(x).all():
        raise ValueError("values_per_run contains NaN or inf")
    n_runs, n_tasks = x.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_runs, size=(n_boot, n_runs, n_tasks))
    boots = np.take_along_axis(x[None], idx, axis=1).reshape(n_boot, -1)
    return Aggregate(
        mean=float(x.mean()),
        iqm=float(interquartile_mean(x.ravel())),
        mean_ci=_interval(boots.mean(axis=1), confidence),
        iqm_ci=_interval(interquartile_mean(boots, axis=1), confidence),
        confidence=confidence,
        n_runs=n_runs,
        n_tasks=n_tasks,
        values=read_only(x.copy()),
    )
