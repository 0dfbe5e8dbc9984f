"""The statistics of the sweep report's tables: intervals over seeds and episodes, tests.

The values of the sweep report (:mod:`occmatch_train.sweep_report`) are means over
training seeds of each seed's mean over its test episodes. Two sources of variation
make them uncertain: which seeds were trained and which episodes were drawn. Here:

- :func:`hierarchical_bootstrap` / :func:`hierarchical_interval`: the two-level
  bootstrap of such a mean of means (resample the seeds with replacement, then each
  drawn seed's episodes with replacement) and its percentile interval;
- :func:`paired_comparisons`: paired two-sided sign-flip permutation tests of the mean
  per-episode difference between methods, and of each method against a reference (the
  expert), with Holm's correction (:func:`holm`) over the comparisons made together;
- :func:`kendall_tau_b` and :func:`rank_correlation`: Kendall's tau-b between two
  orders of items (the methods), with an interval from the same two-level bootstrap.

Everything random is drawn from a seed (or a given ``numpy.random.Generator``).
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from occmatch.compare import paired_difference_test

__all__ = [
    "Interval",
    "PairedComparison",
    "RankCorrelation",
    "hierarchical_bootstrap",
    "hierarchical_interval",
    "holm",
    "kendall_tau_b",
    "paired_comparisons",
    "rank_correlation",
]


def _rng(rng: Any) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (bool, str, bytes)) or not isinstance(rng, (numbers.Integral, Sequence)):
        raise TypeError(f"rng must be a seed (int) or a numpy Generator, got {rng!r}")
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"rng must be a non-negative seed, got {rng!r}: {exc}") from None


def _count(x: Any, name: str, minimum: int) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {x!r}")
    if x < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {x}")
    return int(x)


def _level(x: Any, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a number in (0, 1), got {x!r}")
    if not 0.0 < float(x) < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {x}")
    return float(x)


def _values(x: Any, name: str, ndim: tuple[int, ...] = (1,)) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must hold numbers, got {type(x).__name__}") from None
    if a.ndim not in ndim or a.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty array of {ndim} dimensions, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _groups(groups: Any) -> list[np.ndarray]:
    """``groups`` as a list of 2-D float arrays ``(n_episodes, n_quantities)``."""
    if isinstance(groups, (str, bytes, np.ndarray)) or not isinstance(groups, Sequence):
        raise TypeError(f"groups must be a list of per-seed arrays, got {type(groups).__name__}")
    if not groups:
        raise ValueError("groups must hold at least one seed")
    out = [_values(g, f"groups[{k}]", (1, 2)) for k, g in enumerate(groups)]
    out = [g[:, None] if g.ndim == 1 else g for g in out]
    if len({g.shape[1] for g in out}) > 1:
        raise ValueError(
            "every seed of groups must have the same number of quantities (columns), got "
            f"{sorted({g.shape[1] for g in out})}"
        )
    return out


def hierarchical_bootstrap(groups: Any, *, n_boot: int = 2000, rng: Any = 0) -> np.ndarray:
    """Replicates of a mean over seeds of per-seed means, by a two-level bootstrap.

    Each replicate draws ``S`` seeds with replacement out of the ``S`` given, then,
    for each drawn seed (independently where a seed is drawn twice), its episodes with
    replacement, and averages: the mean over the drawn seeds of the mean of each one's
    drawn episodes.

    Parameters
    ----------
    groups : list of array_like, each shape (n_episodes_s,) or (n_episodes_s, q)
        One entry per seed: its per-episode values (finite), or rows of ``q``
        quantities of one episode that are resampled together. A seed with one value
        (its mean alone) contributes that value to every replicate it is drawn into.
    n_boot : int, default 2000
        The number of replicates, at least 1.
    rng : int or numpy.random.Generator, default 0

    Returns
    -------
    numpy.ndarray of float64, shape (n_boot,) or (n_boot, q)
        The replicates of the mean of means; 2-D when the groups are.

    Raises
    ------
    TypeError, ValueError
        Groups that are not a non-empty list of non-empty finite arrays of one width,
        or an invalid ``n_boot`` or ``rng``.
    """
    flat = all(np.ndim(g) == 1 for g in groups) if isinstance(groups, Sequence) else False
    arrays = _groups(groups)
    n_boot = _count(n_boot, "n_boot", 1)
    gen = _rng(rng)
    s, q = len(arrays), arrays[0].shape[1]
    drawn = gen.integers(0, s, size=(n_boot, s))
    means = np.empty((n_boot, s, q))
    for k, x in enumerate(arrays):
        where = drawn == k
        count = int(where.sum())
        if count:
            episodes = gen.integers(0, len(x), size=(count, len(x)))
            means[where] = x[episodes].mean(axis=1)
    out = means.mean(axis=1)
    return out[:, 0] if flat else out


@dataclass(frozen=True)
class Interval:
    """A mean over seeds of per-seed means and its two-level bootstrap interval.

    Attributes
    ----------
    mean : float
        The mean over seeds of each seed's mean over its values.
    low, high : float or None
        The percentile interval of :func:`hierarchical_bootstrap`'s replicates at
        level ``confidence``; None when there is a single value in all (nothing to
        resample).
    confidence : float
    seeds : int
        The number of seeds.
    values : int
        The number of values over all seeds.
    """

    mean: float
    low: float | None
    high: float | None
    confidence: float
    seeds: int
    values: int


def hierarchical_interval(
    groups: Any, *, n_boot: int = 2000, confidence: float = 0.95, rng: Any = 0
) -> Interval:
    """The mean over seeds of per-seed means, with a two-level bootstrap interval.

    Parameters
    ----------
    groups : list of array_like, each shape (n_episodes_s,)
        One entry per seed: its per-episode values (or its mean alone).
    n_boot : int, default 2000
    confidence : float, default 0.95
    rng : int or numpy.random.Generator, default 0

    Returns
    -------
    Interval
        ``mean`` (the mean of the seeds' means), ``low`` and ``high`` (the percentile
        interval; with one seed, that of its episodes alone; None with a single value),
        ``confidence``, ``seeds``, ``values``.

    Raises
    ------
    TypeError, ValueError
        As :func:`hierarchical_bootstrap`, groups that are not 1-D, or an invalid
        ``confidence``.

    Examples
    --------
    >>> iv = hierarchical_interval([[1.0, 2.0, 3.0], [2.0, 3.0, 4.0]], rng=0)
    >>> iv.mean, iv.seeds, iv.values, iv.low <= 2.5 <= iv.high
    (2.5, 2, 6, True)
    """
    arrays = _groups(groups)
    if any(a.shape[1] != 1 for a in arrays):
        raise ValueError("hierarchical_interval takes one value per episode (1-D groups)")
    confidence = _level(confidence, "confidence")
    n_boot = _count(n_boot, "n_boot", 1)
    gen = _rng(rng)
    mean = float(np.mean([a.mean() for a in arrays]))
    total = sum(len(a) for a in arrays)
    if total == 1:
        return Interval(mean, None, None, confidence, 1, 1)
    reps = hierarchical_bootstrap([a[:, 0] for a in arrays], n_boot=n_boot, rng=gen)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(reps, [tail, 1.0 - tail])
    return Interval(mean, float(low), float(high), confidence, len(arrays), total)


def holm(p_values: Any) -> np.ndarray:
    """Holm's step-down adjustment of p-values (family-wise error control).

    The ``i``-th smallest of ``m`` p-values is multiplied by ``m - i`` (``i`` from 0),
    then made non-decreasing in that order and capped at 1; rejecting where the
    adjusted value is at most ``alpha`` is Holm's procedure at level ``alpha``.

    Parameters
    ----------
    p_values : array_like, shape (m,)
        Numbers in [0, 1].

    Returns
    -------
    numpy.ndarray of float64, shape (m,)
        The adjusted p-values, in the order given.

    Raises
    ------
    TypeError, ValueError
        Non-numeric values, a shape other than (m,), or values outside [0, 1].

    Examples
    --------
    >>> holm([0.01, 0.04, 0.03]).round(2).tolist()
    [0.03, 0.06, 0.06]
    """
    try:
        p = np.asarray(p_values, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"p_values must be numbers, got {type(p_values).__name__}") from None
    if p.ndim != 1:
        raise ValueError(f"p_values must have shape (m,), got {p.shape}")
    if p.size and not ((p >= 0.0) & (p <= 1.0)).all():
        raise ValueError("p_values must lie in [0, 1]")
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adjusted
    return out


@dataclass(frozen=True)
class PairedComparison:
    """One paired test of :func:`paired_comparisons`.

    Attributes
    ----------
    a, b : str
        The two compared (``b`` is the reference's name in a comparison with it).
    pairs : int
        The number of paired values: (seed, episode index) pairs.
    difference : float
        Mean over the pairs of ``a``'s value minus ``b``'s.
    p_value : float
        Two-sided sign-flip permutation p-value of ``difference``.
    p_holm : float
        ``p_value`` after Holm's adjustment over every comparison of the call.
    distinguishable : bool
        ``p_holm <= alpha``.
    """

    a: str
    b: str
    pairs: int
    difference: float
    p_value: float
    p_holm: float
    distinguishable: bool


def _seeds(name: str, per_seed: Any) -> dict:
    if not isinstance(per_seed, Mapping):
        raise TypeError(
            f"samples[{name!r}] must map seeds to per-episode values, got {type(per_seed).__name__}"
        )
    return {s: _values(v, f"samples[{name!r}][{s!r}]") for s, v in per_seed.items()}


def paired_comparisons(
    samples: Mapping[str, Mapping[Any, Any]],
    *,
    reference: Any = None,
    reference_name: str = "expert",
    alpha: float = 0.05,
    n_perm: int = 2000,
    rng: Any = 0,
) -> list[PairedComparison]:
    """Paired tests of every pair of methods and of each method against a reference.

    Between two methods, values are paired by (seed, episode index): episode ``k`` of
    seed ``s`` of one method with episode ``k`` of seed ``s`` of the other (the seeds
    both have, the episodes both have). Against the reference, which has one set of
    episodes, by episode index: the mean over the method's seeds of their episode ``k``
    with the reference's episode ``k`` (the episodes that the reference and at least
    one seed have), so that each of the reference's episodes enters one pair; pairing
    it with every seed's episode ``k`` separately would count its episodes once per
    seed and make the test too narrow. Each comparison is a two-sided paired
    sign-flip permutation test of the mean difference
    (:func:`occmatch.compare.paired_difference_test`, ``n_perm`` random sign
    patterns), and Holm's correction (:func:`holm`) runs over all of them at level
    ``alpha``. Treating the pairs as independent ignores that the episodes of one seed
    share its policy: the test resolves differences between these trained policies,
    not between the methods' distributions over seeds.

    Parameters
    ----------
    samples : mapping of str to mapping
        Method name -> seed -> per-episode values (1-D, finite).
    reference : array_like, shape (n_episodes,), optional
        The reference's per-episode values (the expert's); without it, only the
        methods are compared.
    reference_name : str, default "expert"
    alpha : float, default 0.05
    n_perm : int, default 2000
    rng : int or numpy.random.Generator, default 0

    Returns
    -------
    list of PairedComparison
        First each method against the reference (in the order of ``samples``), then
        each pair of methods ``(a, b)`` with ``a`` before ``b`` in ``samples``; a
        comparison without a single pair is left out.

    Raises
    ------
    TypeError, ValueError
        Malformed samples or reference, or an invalid ``alpha``, ``n_perm`` or ``rng``.
    """
    if not isinstance(samples, Mapping):
        raise TypeError(f"samples must be a mapping, got {type(samples).__name__}")
    data = {str(name): _seeds(name, per_seed) for name, per_seed in samples.items()}
    ref = None if reference is None else _values(reference, "reference")
    alpha = _level(alpha, "alpha")
    n_perm = _count(n_perm, "n_perm", 1)
    gen = _rng(rng)
    planned: list[tuple[str, str, np.ndarray, np.ndarray]] = []
    if ref is not None:
        for name, per_seed in data.items():
            if not per_seed:
                continue
            n = min(len(ref), max(len(v) for v in per_seed.values()))
            stacked = np.full((len(per_seed), n), np.nan)
            for row, v in zip(stacked, per_seed.values(), strict=True):
                row[: min(n, len(v))] = v[:n]
            planned.append((name, reference_name, np.nanmean(stacked, axis=0), ref[:n]))
    for (na, sa), (nb, sb) in itertools.combinations(data.items(), 2):
        common = [s for s in sa if s in sb]
        a = [sa[s][: min(len(sa[s]), len(sb[s]))] for s in common]
        b = [sb[s][: len(v)] for s, v in zip(common, a, strict=True)]
        if a:
            planned.append((na, nb, np.concatenate(a), np.concatenate(b)))
    if not planned:
        return []
    p_values = []
    for (_, _, a, b), child in zip(planned, gen.spawn(len(planned)), strict=True):
        _, p, _ = paired_difference_test(a, b, n_boot=1, n_perm=n_perm, confidence=0.95,
                                         rng=child)  # fmt: skip
        p_values.append(p)
    adjusted = holm(p_values)
    return [
        PairedComparison(
            na, nb, len(a), float((a - b).mean()), float(p), float(q), bool(q <= alpha)
        )
        for (na, nb, a, b), p, q in zip(planned, p_values, adjusted, strict=True)
    ]


def kendall_tau_b(x: Any, y: Any) -> np.ndarray | float:
    """Kendall's tau-b of two sequences, along the last axis.

    ``(concordant - discordant) / sqrt(pairs untied in x * pairs untied in y)`` over all
    pairs of positions.

    Parameters
    ----------
    x, y : array_like, same shape (..., n)
        Finite numbers.

    Returns
    -------
    float or numpy.ndarray of float64, shape (...)
        Tau-b in [-1, 1]; NaN where one sequence is constant (or n < 2). A float for
        1-D input.

    Raises
    ------
    ValueError
        Shapes that differ, or non-finite values.

    Examples
    --------
    >>> kendall_tau_b([1, 2, 3], [1, 3, 2])
    0.3333333333333333
    """
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.shape != b.shape or a.ndim == 0:
        raise ValueError(f"x and y must have one shape (..., n), got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("x and y must be finite")
    i, j = np.triu_indices(a.shape[-1], k=1)
    sx = np.sign(a[..., i] - a[..., j])
    sy = np.sign(b[..., i] - b[..., j])
    den = np.sqrt((sx * sx).sum(axis=-1) * (sy * sy).sum(axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(den > 0, (sx * sy).sum(axis=-1) / np.where(den > 0, den, 1.0), np.nan)
    return float(tau) if np.ndim(tau) == 0 else tau


@dataclass(frozen=True)
class RankCorrelation:
    """Kendall's tau-b between two orders of items, with a bootstrap interval.

    Attributes
    ----------
    tau : float or None
        Tau-b of the items' means of the first quantity against their means of the
        second; None where undefined (an order of ties only).
    low, high : float or None
        The percentile interval of tau over the bootstrap replicates in which it is
        defined; None when none is.
    confidence : float
    items : int
        The number of items ranked.
    defined : int
        The number of replicates in which tau is defined.
    """

    tau: float | None
    low: float | None
    high: float | None
    confidence: float
    items: int
    defined: int


def rank_correlation(
    items: Any, *, n_boot: int = 2000, confidence: float = 0.95, rng: Any = 0
) -> RankCorrelation:
    """Kendall's tau-b between two quantities' orders of items, with its interval.

    Each item (a method) has seeds, each with rows ``(x, y)`` of its episodes. The
    items are ordered by their mean over seeds of per-seed means of ``x`` and of ``y``,
    and tau-b is taken between the two orders. The interval resamples every item
    independently by :func:`hierarchical_bootstrap` (seeds, then episodes, the two
    columns of an episode together) and takes the percentile interval of tau over the
    replicates where it is defined.

    Parameters
    ----------
    items : list of list of array_like, each shape (n_episodes, 2)
        Per item, per seed: rows ``(x, y)``; a seed with one row (its means) is
        resampled as one value.
    n_boot : int, default 2000
    confidence : float, default 0.95
    rng : int or numpy.random.Generator, default 0

    Returns
    -------
    RankCorrelation
        ``tau``, ``low``, ``high``, ``confidence``, ``items``, ``defined``.

    Raises
    ------
    TypeError, ValueError
        Fewer than two items, rows that are not pairs, or as
        :func:`hierarchical_bootstrap`.
    """
    if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
        raise TypeError(f"items must be a list of items, got {type(items).__name__}")
    if len(items) < 2:
        raise ValueError(f"items must hold at least two items, got {len(items)}")
    groups = [_groups(seeds) for seeds in items]
    if any(g.shape[1] != 2 for seeds in groups for g in seeds):
        raise ValueError("every row of items must be a pair (x, y)")
    confidence = _level(confidence, "confidence")
    gen = _rng(rng)
    means = np.array([np.mean([g.mean(axis=0) for g in seeds], axis=0) for seeds in groups])
    tau = kendall_tau_b(means[:, 0], means[:, 1])
    reps = np.stack(
        [hierarchical_bootstrap(seeds, n_boot=n_boot, rng=child)
         for seeds, child in zip(groups, gen.spawn(len(groups)), strict=True)],
        axis=-2,
    )  # fmt: skip
    taus = kendall_tau_b(reps[..., 0], reps[..., 1])
    taus = taus[np.isfinite(taus)]
    low = high = None
    if taus.size:
        tail = (1.0 - confidence) / 2.0
        low, high = (float(v) for v in np.quantile(taus, [tail, 1.0 - tail]))
    return RankCorrelation(
        None if not np.isfinite(tau) else float(tau), low, high, confidence, len(groups),
        int(taus.size),
    )  # fmt: skip
