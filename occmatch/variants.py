r"""Occupancy weights beyond the paper's: termination-aware and discounted.

The paper's metric weights the :math:`L` samples of a learner episode
:math:`1/L` each, whatever :math:`L` is: an episode that ends after 150 of 1000
steps because the agent fell is compared as if falling were not an outcome. Two
options of every distance change the weights of a sample set; without them the
weights are the paper's, and the computation is the same, bit for bit.

**Termination-aware (``horizon=T``).** An episode that *terminated* after
:math:`L < T` steps spends the remaining :math:`(T - L)/T` of its occupancy in
an absorbing state :math:`\bot`: its samples weigh :math:`1/T` each and one extra
point :math:`\bot` gets the rest. A truncated episode (cut by a time limit) and an
episode of length :math:`T` get no absorbing mass. For a set of :math:`N`
episodes of lengths :math:`L_i`, with :math:`T_i = T` for a terminated episode
with :math:`L_i < T` and :math:`T_i = L_i` otherwise,

.. math::

    w_{i,t} = \frac{1}{\sum_k T_k}, \qquad
    m_\bot = \frac{\sum_k (T_k - L_k)}{\sum_k T_k},

so that with no terminations every sample weighs :math:`1/\sum_k L_k` (the
paper's pooled weights) and a single episode's samples :math:`1/L`. The
transport problem gains a row (expert side) and/or a column (learner side) for
the absorbing points that carry mass: the cost between an absorbing point and
every real sample of the other side is ``absorbing_cost`` (by default the
cost's maximum: 2 for cosine costs, the largest entry of the cost matrix
otherwise), and the cost between the two absorbing points is 0. The plan's
marginals include the absorbing masses.

**Discounted (``discount=gamma``).** The occupancy measure of the theory,
:math:`\rho(s, a) = \sum_t \gamma^t \Pr(s_t = s, a_t = a) / \sum_t \gamma^t`:
sample :math:`t` of an episode weighs :math:`\gamma^t`, normalised. With both
options, :math:`Z_n = \sum_{t < n} \gamma^t` replaces the lengths:

.. math::

    w_{i,t} = \frac{\gamma^t}{\sum_k Z_{T_k}}, \qquad
    m_\bot = \frac{\sum_k (Z_{T_k} - Z_{L_k})}{\sum_k Z_{T_k}}.

``discount=1`` gives the uniform weights.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from occmatch._arrays import as_samples, is_episode_like, is_tensor
from occmatch._typing import Samples, Terminated
from occmatch.validation import check_pair

__all__ = ["OccupancyWeights", "occupancy_weights"]


@dataclass(frozen=True, eq=False)
class OccupancyWeights:
    """The weights of a sample set under a horizon and a discount.

    Attributes
    ----------
    weights : numpy.ndarray of float64, shape (n,)
        One weight per sample, in the order of :func:`occmatch.as_samples`
        (episodes one after another); they sum to ``1 - absorbing``.
    absorbing : float
        The mass of the absorbing point, in [0, 1).
    lengths : numpy.ndarray of int64, shape (N,)
        The length :math:`L_i` of each episode.
    terminated : numpy.ndarray of bool, shape (N,)
        Whether each episode terminated (as read or given).
    """

    weights: np.ndarray
    absorbing: float
    lengths: np.ndarray
    terminated: np.ndarray


def check_horizon(horizon: Any) -> int | None:
    """Return ``horizon`` as a positive int, or None."""
    if horizon is None:
        return None
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise TypeError(f"horizon must be a positive integer or None, got {horizon!r}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    return int(horizon)


def _real_or_none(value: Any, name: str, what: str) -> float | None:
    """``value`` as a float, or None; a TypeError naming ``name`` and ``what`` else."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {what} or None, got {value!r}")
    return float(value)


def check_discount(discount: Any) -> float | None:
    """Return ``discount`` as a float in (0, 1], or None."""
    discount = _real_or_none(discount, "discount", "a number in (0, 1]")
    if discount is not None and not 0.0 < discount <= 1.0:
        raise ValueError(f"discount must lie in (0, 1], got {discount}")
    return discount


def check_absorbing_cost(c: Any) -> float | None:
    """Return ``absorbing_cost`` as a nonnegative finite float, or None."""
    c = _real_or_none(c, "absorbing_cost", "a nonnegative number")
    if c is not None and not (np.isfinite(c) and c >= 0.0):
        raise ValueError(f"absorbing_cost must be nonnegative and finite, got {c}")
    return c


def _flag(x: Any) -> Any:
    """The step flags of an episode mapping or object (Minari's ``terminations``)."""
    if isinstance(x, Mapping):
        return x.get("terminations")
    if not isinstance(x, (np.ndarray, tuple)) and not is_tensor(x):
        return getattr(x, "terminations", None)
    return None


def _episodes(x: Any) -> list:
    """The episodes of a sample set: a list of episodes, or the one episode given."""
    if isinstance(x, list) and x and all(is_episode_like(e) for e in x):
        return list(x)
    return [x]


def _read_terminated(episodes: list, terminated: Any, name: str) -> np.ndarray:
    n = len(episodes)
    if terminated is None:
        flags = []
        for e in episodes:
            t = _flag(e)
            if t is None:
                flags.append(False)
                continue
            t = np.asarray(t.detach().cpu() if is_tensor(t) else t)
            flags.append(bool(t.any()) if t.size else False)
        return np.array(flags, dtype=bool)
    if isinstance(terminated, (bool, np.bool_)):
        return np.full(n, bool(terminated))
    if isinstance(terminated, (Sequence, np.ndarray)) and not isinstance(terminated, str):
        arr = np.asarray(terminated)
        if arr.shape != (n,) or arr.dtype != np.bool_:
            raise ValueError(
                f"{name}_terminated must be a bool or {n} bools (one per episode), got "
                f"{arr.shape} of dtype {arr.dtype}"
            )
        return arr.astype(bool)
    raise TypeError(
        f"{name}_terminated must be None (read from the episodes' terminations), a bool "
        f"or a list of bools, got {terminated!r}"
    )


def _z(n: np.ndarray | int, gamma: float | None) -> np.ndarray:
    """:math:`Z_n = \\sum_{t<n} \\gamma^t` (``n`` itself for no discount)."""
    n = np.asarray(n, dtype=np.float64)
    if gamma is None or gamma == 1.0:
        return n
    return -np.expm1(n * np.log(gamma)) / -np.expm1(np.log(gamma))


def episode_occupancy(
    lengths: np.ndarray,
    terminated: np.ndarray,
    *,
    horizon: int | None,
    discount: float | None,
    times: list | None = None,
    name: str = "samples",
) -> tuple[np.ndarray, float]:
    """Weights and absorbing mass of episodes of given lengths (the module's formulas).

    ``times[i]``, when given, are the time steps of the rows kept from episode ``i``
    (a subsample): their weights are :math:`\\gamma^t` rescaled to the episode's
    share :math:`Z_{L_i} / \\sum_k Z_{T_k}`.

    Returns
    -------
    weights : numpy.ndarray of float64, shape (sum of rows,)
    absorbing : float
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if horizon is not None and (lengths > horizon).any():
        i = int(np.flatnonzero(lengths > horizon)[0])
        raise ValueError(f"{name}: episode {i} has {lengths[i]} steps, more than horizon={horizon}")
    terminated = np.asarray(terminated, dtype=bool)
    if horizon is None:
        full = lengths
    else:
        full = np.where(terminated & (lengths < horizon), horizon, lengths)
    z_full, z_len = _z(full, discount), _z(lengths, discount)
    total = z_full.sum()
    parts = []
    for i, length in enumerate(lengths):
        t = np.arange(length) if times is None else np.asarray(times[i])
        w = np.ones(len(t)) if discount in (None, 1.0) else np.exp(t * np.log(discount))
        parts.append(w * (z_len[i] / w.sum() / total))
    absorbing = float((z_full - z_len).sum() / total)
    return np.concatenate(parts), absorbing


def occupancy_weights(
    x: Samples,
    *,
    horizon: int | None = None,
    discount: float | None = None,
    terminated: Terminated = None,
    name: str = "samples",
) -> OccupancyWeights:
    r"""The termination-aware and discounted weights of a sample set.

    Parameters
    ----------
    x : array_like (n, d), tuple, mapping, episode object, or list of episodes
        As :func:`occmatch.as_samples` reads it; a list of episodes is one set
        of :math:`N` episodes, anything else one episode.
    horizon : int, optional
        The horizon :math:`T`; None means no absorbing mass.
    discount : float in (0, 1], optional
        The discount :math:`\gamma`; None means uniform weights.
    terminated : None, bool or sequence of N bools
        Whether each episode terminated. None reads it from the episodes:
        an episode terminated when its ``terminations`` (Minari's field, a
        mapping key or an attribute) holds a true flag; arrays and tuples have
        no flags and did not terminate.
    name : str
        The argument's name in error messages.

    Returns
    -------
    OccupancyWeights
        ``weights`` (n,) summing to ``1 - absorbing``, ``absorbing``,
        ``lengths`` (N,) and ``terminated`` (N,) (see the module docstring for
        the formulas).

    Raises
    ------
    ValueError
        An episode longer than ``horizon``, invalid samples or options.
    TypeError
        Options of the wrong type.

    Examples
    --------
    A 150-step episode that fell, under a 1000-step horizon:

    >>> import numpy as np
    >>> ep = {"observations": np.ones((151, 3)), "actions": np.ones((150, 1)),
    ...       "terminations": np.r_[np.zeros(149, bool), True]}
    >>> w = occupancy_weights(ep, horizon=1000)
    >>> w.weights.shape, float(w.weights[0]), round(w.absorbing, 6)
    ((150,), 0.001, 0.85)
    >>> float(occupancy_weights(ep).absorbing)  # no horizon: the paper's 1/L
    0.0
    """
    horizon = check_horizon(horizon)
    discount = check_discount(discount)
    episodes = _episodes(x)
    lengths = np.array(
        [as_samples(e, f"{name}[{i}]").shape[0] for i, e in enumerate(episodes)], dtype=np.int64
    )
    flags = _read_terminated(episodes, terminated, name)
    weights, absorbing = episode_occupancy(
        lengths, flags, horizon=horizon, discount=discount, name=name
    )
    for arr in (weights, lengths, flags):
        arr.setflags(write=False)
    return OccupancyWeights(weights, absorbing, lengths, flags)


def side(
    x: Any,
    *,
    horizon: int | None,
    discount: float | None,
    terminated: Any,
    name: str,
) -> tuple[Any, np.ndarray, float]:
    """Samples, weights and absorbing mass of one side of a distance.

    Returns
    -------
    samples : array (n, d)
    weights : numpy.ndarray of float64, shape (n,), or None for uniform weights
    absorbing : float
    """
    occ = occupancy_weights(x, horizon=horizon, discount=discount, terminated=terminated, name=name)
    if occ.absorbing == 0.0 and discount in (None, 1.0):
        # Uniform weights: None, so that the solve is the paper's, bit for bit.
        return as_samples(x, name), None, 0.0
    return as_samples(x, name), np.array(occ.weights), occ.absorbing


def augment(C: Any, a: np.ndarray, alpha: float, b: np.ndarray, beta: float, c_abs: float) -> tuple:
    """The cost matrix and marginals with the absorbing points that carry mass.

    A row of cost ``c_abs`` is appended when ``alpha > 0`` (the expert side's
    absorbing point) and a column when ``beta > 0``; the entry between the two
    absorbing points is 0.

    Returns
    -------
    C : array, shape (n + [alpha > 0], m + [beta > 0]), of ``C``'s type and dtype
    a, b : weight vectors of those lengths, numpy float64 (torch float64 for torch C),
        or None (uniform, no absorbing point) where given as None
    """
    n, m = C.shape
    if alpha > 0.0:
        a = np.append(np.full(n, (1.0 - alpha) / n) if a is None else a, alpha)
    if beta > 0.0:
        b = np.append(np.full(m, (1.0 - beta) / m) if b is None else b, beta)
    if is_tensor(C):
        import sys

        torch = sys.modules["torch"]
        if alpha > 0.0:
            C = torch.cat([C, torch.full((1, C.shape[1]), c_abs, dtype=C.dtype, device=C.device)])
        if beta > 0.0:
            col = torch.full((C.shape[0], 1), c_abs, dtype=C.dtype, device=C.device)
            if alpha > 0.0:
                col[-1, 0] = 0.0
            C = torch.cat([C, col], dim=1)

        def tensor(w):
            return None if w is None else torch.as_tensor(w, dtype=torch.float64)

        return C, tensor(a), tensor(b)
    if alpha > 0.0:
        C = np.concatenate([C, np.full((1, C.shape[1]), c_abs, dtype=C.dtype)])
    if beta > 0.0:
        col = np.full((C.shape[0], 1), c_abs, dtype=C.dtype)
        if alpha > 0.0:
            col[-1, 0] = 0.0
        C = np.concatenate([C, col], axis=1)
    return C, a, b


def default_absorbing_cost(cost_range: float | None, costs: list) -> float:
    """The cost's maximum: its known range (2 for cosine) or the largest entry of ``costs``."""
    if cost_range is not None:
        return float(cost_range)
    top = 0.0
    for C in costs:
        top = max(top, float(C.detach().max()) if is_tensor(C) else float(np.max(C)))
    return top


def variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost) -> bool:
    """Whether any variant option of a distance is set.

    Returns
    -------
    bool
        True when ``horizon`` or ``discount`` is given; False when every option is None
        (the paper's weights, computed as without the options, bit for bit).

    Raises
    ------
    ValueError
        A termination flag or ``absorbing_cost`` given without ``horizon``.
    """
    if horizon is None and (
        expert_terminated is not None
        or learner_terminated is not None
        or absorbing_cost is not None
    ):
        raise ValueError(
            "expert_terminated, learner_terminated and absorbing_cost apply with a "
            "horizon only: give horizon=T (the episodes' time limit)"
        )
    return horizon is not None or discount is not None


def variant_sides(
    expert, learner, expert_weights, learner_weights, horizon, discount, e_term, l_term, names
):
    """Samples, weights and absorbing masses of both sides under the variant options.

    Returns
    -------
    tuple
        ``(x, a, alpha, y, b, beta)``: the expert's samples (n, d), weights ((n,) float64
        or None for uniform) and absorbing mass (float), then the learner's (m, d), (m,)
        or None, and float, as :func:`side` gives them (``names`` names the two sides in
        errors).

    Raises
    ------
    ValueError
        Sample weights given beside ``horizon`` or ``discount``, or a bad option.
    """
    if expert_weights is not None or learner_weights is not None:
        raise ValueError(
            "horizon and discount set the sample weights themselves: give them or "
            "expert_weights / learner_weights, not both"
        )
    horizon, discount = check_horizon(horizon), check_discount(discount)
    x, a, alpha = side(expert, horizon=horizon, discount=discount, terminated=e_term, name=names[0])
    y, b, beta = side(learner, horizon=horizon, discount=discount, terminated=l_term, name=names[1])
    return x, a, alpha, y, b, beta


def variant_problem(
    expert, learner, expert_weights, learner_weights, horizon, discount,
    expert_terminated, learner_terminated, absorbing_cost,
):  # fmt: skip
    """The checked sides of a termination-aware or discounted distance of one pair.

    Returns
    -------
    tuple
        ``(x, a, alpha, y, b, beta, absorbing_cost)``: :func:`variant_sides` with the
        pair checked by :func:`~occmatch.validation.check_pair` and the absorbing cost
        by :func:`check_absorbing_cost`.
    """
    absorbing_cost = check_absorbing_cost(absorbing_cost)
    x, a, alpha, y, b, beta = variant_sides(
        expert, learner, expert_weights, learner_weights, horizon, discount,
        expert_terminated, learner_terminated, ("expert", "learner"),
    )  # fmt: skip
    x, y = check_pair(x, y)
    return x, a, alpha, y, b, beta, absorbing_cost
