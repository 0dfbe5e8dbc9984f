r"""Sinkhorn distances between sample sets: the metric-user tier.

Each function reads as the pipeline *validate -> cost matrix -> solve -> value*.
Samples come first (expert, then learner), options are keyword-only, and the
result keeps the input's array type, dtype and device. Plans are
(n_expert, n_learner), following the argument order.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from occmatch import bounded
from occmatch._arrays import backend_of, is_tensor
from occmatch._typing import (
    Array,
    ArrayLike,
    CostLike,
    ProgressOption,
    Samples,
    Scalar,
    Terminated,
    Weights,
)
from occmatch.costs import cost_matrix, cost_range
from occmatch.solver import (
    STALLED_ADVICE,
    STALLED_PRECISION,
    ConvergenceWarning,
    SinkhornBatchResult,
    sinkhorn,
    sinkhorn_batch,
    solve_batch,
)
from occmatch.validation import (
    check_bool,
    check_cost_matrix,
    check_memory,
    check_pair,
    check_progress,
    check_reg,
    check_reg_scale,
    check_sample_weights,
    check_sequence,
)
from occmatch.variants import (
    augment,
    check_absorbing_cost,
    default_absorbing_cost,
    variant_problem,
    variant_sides,
    variants_on,
)

__all__ = [
    "sinkhorn_distance",
    "sinkhorn_distances",
    "sinkhorn_divergence",
    "sinkhorn_rewards",
    "transport_rewards",
]


def _check_pair_weights(
    x: Array, y: Array, expert_weights: Weights, learner_weights: Weights, k: int | None = None
) -> None:
    """Validate the weights under the caller's names (the solver calls them a and b)."""
    suffix = "" if k is None else f"[{k}]"
    check_sample_weights(expert_weights, x, f"expert_weights{suffix}")
    check_sample_weights(learner_weights, y, f"learner_weights{suffix}")


def _quietly(solve: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run a solver call with its own ConvergenceWarning silenced.

    The metric functions warn themselves (:func:`warn_metric_unconverged`), saying where
    their caller can find the convergence information.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return solve(*args, **kwargs)


#: Where a metric function's caller finds the convergence information.
_INSPECT = (
    "{func} returns no convergence flag: to inspect a solve, call "
    "occmatch.sinkhorn(expert_weights, learner_weights, C, reg=reg) on its cost "
    "matrix C = occmatch.costs.cost_matrix(cost, expert, learner), whose result "
    "holds converged and error (occmatch.evaluate reports Evaluation.converged "
    "and Evaluation.max_marginal_error)."
)


#: Where a caller of the bounded path finds the convergence information.
_INSPECT_BOUNDED = (
    "To inspect a bounded solve, call occmatch.sinkhorn(expert_weights, "
    "learner_weights, occmatch.SampleCost(expert, learner, cost), reg=reg, "
    "memory=memory), whose result holds converged and error."
)


def warn_metric_unconverged(
    converged: ArrayLike,
    errors: ArrayLike,
    max_iter: int,
    tol: float,
    where: str,
    stacklevel: int = 3,
    stalled: ArrayLike | None = None,
) -> None:
    """Warn (ConvergenceWarning) when some solve of a metric function stopped at
    ``max_iter`` or stalled; return None.

    ``where`` says where the caller finds the convergence information; ``stalled``
    (bounded solves) flags the solves that stopped before ``max_iter``
    because their marginal error no longer fell: the precision their blocks
    resolve is above ``tol`` (see :mod:`occmatch._online`).
    """
    converged = np.atleast_1d(np.asarray(converged, dtype=bool))
    errors = np.atleast_1d(np.asarray(errors, dtype=np.float64))
    n_bad = int((~converged).sum())
    if not n_bad:
        return
    if stalled is not None:
        stalled = np.atleast_1d(np.asarray(stalled, dtype=bool)) & ~converged
        n_stalled = int(stalled.sum())
        if n_stalled:
            rest = n_bad - n_stalled
            also = f"; {rest} more reached max_iter={max_iter}" if rest else ""
            warnings.warn(
                f"Sinkhorn stopped early for {n_stalled} of {converged.size} problem(s), "
                f"its marginal error (worst {errors[stalled].max():.3g}) no longer falling "
                f"towards tol={tol:g}: that is the precision its blocks resolve "
                f"({STALLED_PRECISION}){also}. Their values are approximate (the last "
                f"iterate's); {STALLED_ADVICE}. {where}",
                ConvergenceWarning,
                stacklevel=stacklevel,
            )
            return
    warnings.warn(
        f"Sinkhorn did not converge for {n_bad} of {converged.size} problem(s) within "
        f"max_iter={max_iter} (worst marginal error {errors.max():.3g} > tol={tol:g}): "
        "their values are approximate (the last iterate's, its plan of total mass one); "
        f"raise max_iter, loosen tol or increase reg. {where}",
        ConvergenceWarning,
        stacklevel=stacklevel,
    )


def _weights_per_pair(weights: Any, n_pairs: int, name: str) -> list:
    if weights is None:
        return [None] * n_pairs
    weights = check_sequence(weights, name)
    if len(weights) != n_pairs:
        raise ValueError(
            f"{name} must hold one weight vector per pair ({n_pairs}), got {len(weights)}"
        )
    return weights


def _scalar_like(value: float, x: Array) -> Scalar:
    """A float as a numpy scalar or 0-d tensor of ``x``'s dtype and device."""
    if is_tensor(x):
        return sys.modules["torch"].as_tensor(value, dtype=x.dtype, device=x.device)
    return np.asarray(value, dtype=x.dtype)[()]


_NO_BOUNDED_VARIANTS = (
    "the memory-bounded path does not take the horizon and discount options (their "
    "absorbing points extend the cost matrix): give a memory budget that the dense "
    "solve fits, at least {need} bytes"
)


def sinkhorn_distance(
    expert: Samples,
    learner: Samples,
    *,
    cost: CostLike = "cosine",
    reg: float = 0.01,
    expert_weights: Weights = None,
    learner_weights: Weights = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Terminated = None,
    learner_terminated: Terminated = None,
    absorbing_cost: float | None = None,
    memory: int | str | None = None,
    progress: ProgressOption = False,
) -> Scalar:
    r"""Sinkhorn distance between expert and learner samples (the paper's metric).

    .. math::

        W_\varepsilon(x, y) = \langle P_\varepsilon, C \rangle
        = \sum_{i,j} P_{ij}\, c(x_i, y_j),

    the transport cost of the entropic plan :math:`P_\varepsilon` (see
    :func:`occmatch.sinkhorn`): not the regularised objective and not debiased
    (use :func:`sinkhorn_divergence` for that). The defaults reproduce the
    metric of Sinkhorn Imitation Learning: cosine cost, ``reg=0.01`` in POT's
    convention (kernel :math:`e^{-C/0.01}`), uniform weights, marginal error
    at most 1e-9.

    Parameters
    ----------
    expert : array_like (n, d), tuple (observations, actions), mapping, or list of episodes
        Expert samples (see :func:`occmatch.as_samples` for the accepted forms).
    learner : same forms, (m, d)
        Learner samples, of the same array type and feature dimension.
    cost : str or callable, default "cosine"
        ``"cosine"``, ``"sqeuclidean"``, ``"euclidean"``, or ``cost(x, y) -> (n, m)``
        such as :class:`occmatch.LearnedCosineCost`.
    reg : float, default 0.01
        Entropic regularisation (POT's convention).
    expert_weights, learner_weights : None or array_like, shapes (n,) and (m,)
        Sample weights (nonnegative, summing to 1); None means uniform.
    max_iter : int, default 100000
        Cap on the iterations of all epsilon-scaling stages together (see Raises
        and Warns for what happens when it is reached).
    tol : float, default 1e-9
        Stop when both marginal errors are at most ``tol`` (L2 norm).
    horizon : int, optional
        Termination-aware occupancy (see :mod:`occmatch.variants`): an episode
        that terminated after :math:`L < T` = ``horizon`` steps weighs its samples
        :math:`1/T` and puts :math:`(T - L)/T` on an absorbing point, which the
        plan transports at ``absorbing_cost``. None (default): the paper's weights.
    discount : float in (0, 1], optional
        Discounted occupancy: sample :math:`t` of an episode weighs
        :math:`\gamma^t`, normalised. None (default): uniform weights.
    expert_terminated, learner_terminated : None, bool or list of bools
        Whether each episode of that side terminated (with ``horizon`` only).
        None reads Minari's ``terminations`` of episode mappings or objects
        (arrays and tuples have none: not terminated).
    absorbing_cost : float, optional
        With ``horizon``: the cost between an absorbing point and every real
        sample of the other side (0 between the two absorbing points). None: the
        cost's maximum, 2 for cosine costs, the largest cost entry otherwise.
    memory : None, int or str, optional
        Memory budget in bytes, or a string such as ``"1GB"`` or ``"512MiB"``
        (:func:`occmatch.validation.check_memory`). A problem whose dense solve
        needs at most the budget (32 bytes per entry of the ``(n, m)`` cost) is
        solved densely, exactly as without this option; a larger one on the
        memory-bounded path (:mod:`occmatch.bounded`): the cost in blocks that
        fit the budget, never the whole matrix, the same stopping rule, the same
        value to the tolerance. None: :func:`occmatch.bounded.default_memory`
        (4 GiB, or a quarter of the physical memory where less). The bounded path
        takes no ``horizon`` or ``discount`` and computes no gradient; on CUDA it
        runs on the GPU, in float32 blocks for float32 samples (float64 samples:
        float64), where the marginal tolerance is at least ``max(1e-5, 5e-8
        spread / reg)`` times the weights' L2 norm (``spread`` the cost's range:
        2 for cosine costs), the precision float32 blocks reach. Elsewhere its
        blocks are float64, float32 samples included (their float64 cost; the
        dense path's float32 cost matrix differs by its rounding, so that the two
        values agree to about 1e-7 relative).
    progress : bool or callable, default False
        On the bounded path, report progress after 2 s and every 2 s: True
        prints a line to ``sys.stderr``, a callable receives an
        :class:`occmatch.bounded.Progress`. The dense path reports nothing.

    Returns
    -------
    distance : numpy scalar or 0-d torch.Tensor
        :math:`\langle P, C\rangle`, in the input's dtype (and device). With torch
        inputs on the dense path the gradient flows through the cost (inputs and
        any learned embedding) with the plan held fixed; the bounded path refuses
        inputs that require a gradient.

    Warns
    -----
    ConvergenceWarning
        When ``max_iter`` is reached at the requested ``reg`` before ``tol``, or,
        on the bounded path, when the marginal error stopped falling above ``tol``
        at the precision its blocks resolve (it stops there, before ``max_iter``).
        No flag is returned: the warning says how to inspect the solve
        (:func:`occmatch.sinkhorn` on the cost matrix, whose result holds
        ``converged`` and ``error``).

    Raises
    ------
    EpsilonScalingError
        (a ValueError) When ``max_iter`` runs out during epsilon-scaling, before
        the schedule reaches ``reg``: the value would be that of a larger ``reg``.
        This function and the other metric functions (:func:`sinkhorn_distances`,
        :func:`sinkhorn_divergence`, :func:`sinkhorn_rewards`) always raise then;
        :func:`occmatch.sinkhorn` with ``allow_coarser=True`` returns such a solve,
        labelled with its ``reg``.
    ValueError
        Invalid samples or weights (see :func:`occmatch.as_samples`), a cost of the
        wrong shape or with NaN or inf entries (an overflowing cost included), a
        non-positive ``reg``, or a ``reg`` below 1e-12 times the cost's largest
        magnitude (float64 cannot resolve the plan there; see
        :func:`occmatch.validation.check_reg_scale`).
    TypeError
        Non-numeric or complex samples or costs, numpy and torch mixed (weights of
        another array type than the samples included).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> expert, learner = rng.normal(size=(50, 14)), rng.normal(size=(200, 14))
    >>> d = sinkhorn_distance(expert, learner)
    >>> bool(0.0 <= d <= 2.0)
    True
    >>> float(sinkhorn_distance(expert, expert)) < 1e-3
    True
    """
    reg = check_reg(reg)
    memory = check_memory(memory)
    progress = check_progress(progress)
    if variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost):
        x, a, alpha, y, b, beta, absorbing_cost = variant_problem(
            expert, learner, expert_weights, learner_weights, horizon, discount,
            expert_terminated, learner_terminated, absorbing_cost,
        )  # fmt: skip
        shape = (x.shape[0] + 1, y.shape[0] + 1)
        if memory is not None and bounded.uses_bounded([shape], memory):
            need = bounded.dense_bytes([shape])
            raise ValueError(_NO_BOUNDED_VARIANTS.format(need=need))
        C = cost_matrix(cost, x, y)
        if absorbing_cost is None:
            absorbing_cost = default_absorbing_cost(cost_range(cost), [C])
        C, expert_weights, learner_weights = augment(C, a, alpha, b, beta, absorbing_cost)
    else:
        x, y = check_pair(expert, learner)
        _check_pair_weights(x, y, expert_weights, learner_weights)
        if bounded.uses_bounded([(x.shape[0], y.shape[0])], memory):
            res = bounded.solve_samples(
                x, y, expert_weights, learner_weights, cost, reg, max_iter, tol, memory, progress
            )
            warn_metric_unconverged(
                res.converged, res.error, max_iter, res.tol, _INSPECT_BOUNDED, stalled=res.stalled
            )
            return _scalar_like(res.value, x)
        C = cost_matrix(cost, x, y)
    check_reg_scale(reg, [C])
    res = _quietly(
        sinkhorn,
        expert_weights,
        learner_weights,
        C,
        reg=reg,
        max_iter=max_iter,
        tol=tol,
        plan=False,
    )
    warn_metric_unconverged(
        res.converged, res.error, max_iter, tol, _INSPECT.format(func="sinkhorn_distance")
    )
    return res.value


def sinkhorn_distances(
    experts: Sequence[Samples],
    learners: Sequence[Samples],
    *,
    cost: CostLike = "cosine",
    reg: float = 0.01,
    expert_weights: Sequence[Weights] | None = None,
    learner_weights: Sequence[Weights] | None = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Sequence[Terminated] | None = None,
    learner_terminated: Sequence[Terminated] | None = None,
    absorbing_cost: float | None = None,
) -> Array:
    r"""Sinkhorn distances of many (expert, learner) pairs in one batched solve.

    Pair ``k`` compares ``experts[k]`` with ``learners[k]``; sizes may differ
    between pairs. The pairs are solved together (see :func:`occmatch.sinkhorn_batch`),
    each leaving the batch once converged, and each value equals
    :func:`sinkhorn_distance` on that pair alone (to the tolerance).

    Parameters
    ----------
    experts : list of B sample sets
        Each as accepted by :func:`sinkhorn_distance` (an array, an
        (observations, actions) tuple, ...). The same set may appear in several pairs.
    learners : list of B sample sets
    cost, reg, max_iter, tol
        As in :func:`sinkhorn_distance`.
    expert_weights, learner_weights : None or list of B weight vectors
        Per-pair weights; None (or None entries) means uniform.
    horizon, discount, absorbing_cost
        As in :func:`sinkhorn_distance`, for every pair (the default absorbing
        cost of a cost of unknown range is the largest entry over all pairs).
    expert_terminated, learner_terminated : None or list of B entries
        Per pair, as in :func:`sinkhorn_distance` (each None, a bool or a list of bools).

    Returns
    -------
    distances : numpy.ndarray or torch.Tensor, shape (B,)
        :math:`\langle P_k, C_k \rangle` for each pair, in the inputs' dtype; with
        torch the gradient flows through the costs with the plans held fixed.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> experts = [rng.normal(size=(50, 4)) for _ in range(3)]
    >>> learners = [rng.normal(size=(n, 4)) for n in (10, 100, 1000)]
    >>> sinkhorn_distances(experts, learners).shape
    (3,)
    """
    absorbing = None
    if variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost):
        absorbing_cost = check_absorbing_cost(absorbing_cost)
        experts = check_sequence(experts, "experts")
        learners = check_sequence(learners, "learners")
        if len(experts) != len(learners):
            raise ValueError(
                f"experts and learners must pair up one to one, got {len(experts)} experts "
                f"and {len(learners)} learners"
            )
        e_terms = _weights_per_pair(expert_terminated, len(experts), "expert_terminated")
        l_terms = _weights_per_pair(learner_terminated, len(learners), "learner_terminated")
        sides = [
            variant_sides(
                e,
                l,
                expert_weights,
                learner_weights,
                horizon,
                discount,
                et,
                lt,
                (f"experts[{k}]", f"learners[{k}]"),
            )
            for k, (e, l, et, lt) in enumerate(
                zip(experts, learners, e_terms, l_terms, strict=True)
            )
        ]
        experts, expert_weights, alphas, learners, learner_weights, betas = (
            [s[i] for s in sides] for i in range(6)
        )
        absorbing = (alphas, betas, absorbing_cost)
    res = solve_pairs(
        experts,
        learners,
        cost=cost,
        reg=reg,
        expert_weights=expert_weights,
        learner_weights=learner_weights,
        max_iter=max_iter,
        tol=tol,
        absorbing=absorbing,
    )
    warn_metric_unconverged(
        res.converged, res.errors, max_iter, tol, _INSPECT.format(func="sinkhorn_distances")
    )
    return res.values


def solve_pairs(
    experts: Sequence[Samples],
    learners: Sequence[Samples],
    *,
    cost: CostLike,
    reg: float,
    expert_weights: Sequence[Weights] | None,
    learner_weights: Sequence[Weights] | None,
    max_iter: int,
    tol: float,
    absorbing: tuple[list[float], list[float], float | None] | None = None,
) -> SinkhornBatchResult:
    """The batched solve behind :func:`sinkhorn_distances`, without its warning.

    ``absorbing``, when given, is ``(alphas, betas, absorbing_cost)``: the
    absorbing masses of each pair's sides (the weights given are then those of
    the real samples, summing to ``1 - alpha`` and ``1 - beta``) and the cost of
    the absorbing points (None for the cost's maximum).

    Returns
    -------
    SinkhornBatchResult
        The solves of the B pairs (for callers that report convergence themselves,
        such as :func:`occmatch.evaluate`).
    """
    reg = check_reg(reg)
    experts = check_sequence(experts, "experts")
    learners = check_sequence(learners, "learners")
    if len(experts) != len(learners):
        raise ValueError(
            f"experts and learners must pair up one to one, got {len(experts)} experts "
            f"and {len(learners)} learners"
        )
    expert_weights = _weights_per_pair(expert_weights, len(experts), "expert_weights")
    learner_weights = _weights_per_pair(learner_weights, len(learners), "learner_weights")
    costs = []
    for k, (e, l) in enumerate(zip(experts, learners, strict=True)):
        try:
            x, y = check_pair(e, l)
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"pair {k}: {exc}") from None
        if absorbing is None:
            _check_pair_weights(x, y, expert_weights[k], learner_weights[k], k)
        costs.append(cost_matrix(cost, x, y))
    backend_of(*costs)
    if absorbing is not None:
        alphas, betas, c_abs = absorbing
        if c_abs is None:
            c_abs = default_absorbing_cost(cost_range(cost), costs)
        for k in range(len(costs)):
            costs[k], expert_weights[k], learner_weights[k] = augment(
                costs[k], expert_weights[k], alphas[k], learner_weights[k], betas[k], c_abs
            )
    check_reg_scale(reg, costs)
    # Values only: no plan is formed (a cost carrying autograd still gets one).
    return _quietly(
        solve_batch,
        costs,
        reg=reg,
        a=expert_weights,
        b=learner_weights,
        max_iter=max_iter,
        tol=tol,
        eps_scaling=None,
        overrelax=True,
        init_f=None,
        plans=False,
        checked=True,
    )


def sinkhorn_divergence(
    expert: Samples,
    learner: Samples,
    *,
    cost: CostLike = "cosine",
    reg: float = 0.01,
    expert_weights: Weights = None,
    learner_weights: Weights = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Terminated = None,
    learner_terminated: Terminated = None,
    absorbing_cost: float | None = None,
    memory: int | str | None = None,
    progress: ProgressOption = False,
) -> Scalar:
    r"""Debiased Sinkhorn divergence (Genevay et al. 2018; Feydy et al. 2019).

    .. math::

        S_\varepsilon(x, y) = \mathrm{OT}_\varepsilon(x, y)
            - \tfrac12 \mathrm{OT}_\varepsilon(x, x) - \tfrac12 \mathrm{OT}_\varepsilon(y, y),

    where :math:`\mathrm{OT}_\varepsilon = \langle P, C\rangle + \varepsilon
    \mathrm{KL}(P \| a b^\top)` is the regularised objective. It is 0 for a set
    against itself, and nonnegative for costs whose Gibbs kernel is positive
    definite (such as ``"sqeuclidean"`` and ``"euclidean"``).

    Parameters
    ----------
    expert, learner, cost, reg, expert_weights, learner_weights, max_iter, tol
        As in :func:`sinkhorn_distance`.
    horizon, discount, expert_terminated, learner_terminated, absorbing_cost
        As in :func:`sinkhorn_distance`; each of the three problems includes its
        sides' absorbing points.
    memory, progress
        As in :func:`sinkhorn_distance`. The dense solve of the three problems
        needs 32 bytes per entry of their costs, :math:`nm + n^2 + m^2` entries;
        above the budget each of the three is solved on the bounded path in turn.

    Returns
    -------
    divergence : numpy scalar or 0-d torch.Tensor
        :math:`S_\varepsilon`, in the input's dtype (with the envelope gradient for
        torch on the dense path; the bounded path refuses inputs that require one).

    Raises
    ------
    ValueError
        As :func:`sinkhorn_distance`, and a ``reg`` above 1e6 times the costs'
        magnitude, where the divergence's entropic terms cancel to rounding (the
        magnitude of cosine costs is their range, 2, so that the divergence of a
        set with itself, whose costs are 0 up to rounding, is 0 at any ``reg`` up
        to 2e6).
    TypeError
        As :func:`sinkhorn_distance`.

    Warns
    -----
    ConvergenceWarning
        As :func:`sinkhorn_distance`.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.random.default_rng(0).normal(size=(30, 3))
    >>> abs(float(sinkhorn_divergence(x, x, cost="sqeuclidean", reg=0.1))) < 1e-8
    True
    """
    reg = check_reg(reg)
    memory = check_memory(memory)
    progress = check_progress(progress)
    if variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost):
        x, a, alpha, y, b, beta, absorbing_cost = variant_problem(
            expert, learner, expert_weights, learner_weights, horizon, discount,
            expert_terminated, learner_terminated, absorbing_cost,
        )  # fmt: skip
        shapes = [(x.shape[0] + 1, y.shape[0] + 1), (x.shape[0] + 1,) * 2, (y.shape[0] + 1,) * 2]
        if memory is not None and bounded.uses_bounded(shapes, memory):
            need = bounded.dense_bytes(shapes)
            raise ValueError(_NO_BOUNDED_VARIANTS.format(need=need))
        costs = [cost_matrix(cost, x, y), cost_matrix(cost, x, x), cost_matrix(cost, y, y)]
        if absorbing_cost is None:
            absorbing_cost = default_absorbing_cost(cost_range(cost), costs[:1])
        costs[0], expert_weights, learner_weights = augment(
            costs[0], a, alpha, b, beta, absorbing_cost
        )
        costs[1], a_xx, _ = augment(costs[1], a, alpha, a, alpha, absorbing_cost)
        costs[2], b_yy, _ = augment(costs[2], b, beta, b, beta, absorbing_cost)
    else:
        x, y = check_pair(expert, learner)
        _check_pair_weights(x, y, expert_weights, learner_weights)
        n, m = x.shape[0], y.shape[0]
        if bounded.uses_bounded([(n, m), (n, n), (m, m)], memory):
            return _bounded_divergence(
                x, y, expert_weights, learner_weights, cost, reg, max_iter, tol, memory, progress
            )
        costs = [cost_matrix(cost, x, y), cost_matrix(cost, x, x), cost_matrix(cost, y, y)]
        a_xx, b_yy = expert_weights, learner_weights
    check_reg_scale(reg, costs, debiased=True, cost_range=cost_range(cost))
    res = _quietly(
        sinkhorn_batch,
        costs,
        reg=reg,
        a=[expert_weights, a_xx, b_yy],
        b=[learner_weights, a_xx, b_yy],
        max_iter=max_iter,
        tol=tol,
    )
    warn_metric_unconverged(
        res.converged, res.errors, max_iter, tol, _INSPECT.format(func="sinkhorn_divergence")
    )
    o = res.objectives
    return o[0] - 0.5 * o[1] - 0.5 * o[2]


def _bounded_divergence(x, y, a, b, cost, reg, max_iter, tol, memory, progress):
    """The debiased divergence from three bounded solves (x-y, x-x, y-y)."""
    results = bounded.divergence_solves(x, y, a, b, cost, reg, max_iter, tol, memory, progress)
    warn_metric_unconverged(
        [r.converged for r in results],
        [r.error for r in results],
        max_iter,
        max(r.tol for r in results),
        _INSPECT_BOUNDED,
        stacklevel=4,  # (the caller of sinkhorn_divergence)
        stalled=[r.stalled for r in results],
    )
    o = [r.objective for r in results]
    return _scalar_like(o[0] - 0.5 * o[1] - 0.5 * o[2], x)


def transport_rewards(
    plan: ArrayLike, C: ArrayLike, *, shaped: bool = False, check: bool = True
) -> Array:
    r"""Per-learner-sample reward proxy from a plan and its cost matrix.

    The reward of learner sample :math:`j` is minus its transported cost
    (equation 8 of the paper),

    .. math:: r_j = -c_j, \qquad c_j = \sum_i P_{ij} C_{ij},

    so that the rewards sum to minus the Sinkhorn distance. With ``shaped=True``
    it is the paper's shaped form :math:`r_j = 2 (2 b_j - c_j)` where
    :math:`b_j = \sum_i P_{ij}` is the sample's weight (``1/L`` for an episode of
    ``L`` uniform samples, giving :math:`2(2/L - c_j)`); for costs in [0, 2] each
    reward lies in :math:`[0, 4 b_j]` and the rewards sum to :math:`4 - 2 W`.

    Parameters
    ----------
    plan : numpy.ndarray, torch.Tensor or array_like, shape (n_expert, n_learner)
    C : same array type as ``plan``, shape (n_expert, n_learner)
        Both are read as the metric functions read cost matrices (lists
        accepted; integer and boolean data become float64; complex or
        non-numeric data, NaN and inf are refused).
    shaped : bool, default False
        A bool (or numpy bool); anything else raises TypeError.
    check : bool, default True
        False skips every check of ``plan``, ``C`` and ``shaped``: for a caller that
        has them already as floating arrays of one type and shape, finite, and a bool
        (a trainer's inner loop); the rewards are the same.

    Returns
    -------
    rewards : array, shape (n_learner,)
        Of the plan's type and floating dtype; no gradient flows (rewards are
        data for the policy step).

    Raises
    ------
    ValueError
        Matrices that are not 2-D, empty, non-finite, or of different shapes.
    TypeError
        Non-numeric or complex data, numpy and torch mixed, or a non-bool ``shaped``.

    Examples
    --------
    >>> import numpy as np
    >>> P = np.array([[0.25, 0.25], [0.25, 0.25]])
    >>> C = np.array([[1.0, 2.0], [1.0, 2.0]])
    >>> transport_rewards(P, C)
    array([-0.5, -1. ])
    >>> transport_rewards(P, C, shaped=True)
    array([1., 0.])
    """
    if not check:
        return _transport_rewards(plan, C, shaped)
    shaped = check_bool(shaped, "shaped")
    backend_of(plan, C)
    plan = check_cost_matrix(plan, "plan")
    C = check_cost_matrix(C, "C")
    if tuple(plan.shape) != tuple(C.shape):
        raise ValueError(
            f"plan and C must be matrices of the same shape, got {tuple(plan.shape)} "
            f"and {tuple(C.shape)}"
        )
    return _transport_rewards(plan, C, shaped)


def _transport_rewards(plan: Array, C: Array, shaped: bool) -> Array:
    """:func:`transport_rewards` of a plan and cost already checked (finite, same shape)."""
    if is_tensor(plan):
        plan, C = plan.detach(), C.detach().to(plan.dtype)
        transported = (plan * C).sum(dim=0)
        weights = plan.sum(dim=0)
    else:
        transported = np.einsum("ij,ij->j", plan, C)
        weights = plan.sum(axis=0)
    if shaped:
        return 2.0 * (2.0 * weights - transported)
    return -transported


def sinkhorn_rewards(
    expert: Samples,
    learner: Samples,
    *,
    cost: CostLike = "cosine",
    reg: float = 0.01,
    shaped: bool = False,
    expert_weights: Weights = None,
    learner_weights: Weights = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
) -> Array:
    r"""The SIL reward proxy of every learner sample against an expert set.

    Solves the entropic plan between ``expert`` and ``learner`` and returns
    :func:`transport_rewards` of it: :math:`-\sum_i P_{ij} C_{ij}` per learner
    sample, or the shaped :math:`2(2 b_j - c_j)` with ``shaped=True``.

    Parameters
    ----------
    expert, learner, cost, reg, expert_weights, learner_weights, max_iter, tol
        As in :func:`sinkhorn_distance`.
    shaped : bool, default False

    Returns
    -------
    rewards : array, shape (n_learner,)
        In the learner's array type and dtype, without gradient.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> expert, learner = rng.normal(size=(50, 5)), rng.normal(size=(40, 5))
    >>> r = sinkhorn_rewards(expert, learner)
    >>> r.shape, bool(np.isclose(-r.sum(), sinkhorn_distance(expert, learner)))
    ((40,), True)
    """
    reg = check_reg(reg)
    shaped = check_bool(shaped, "shaped")
    x, y = check_pair(expert, learner)
    _check_pair_weights(x, y, expert_weights, learner_weights)
    C = cost_matrix(cost, x, y)
    check_reg_scale(reg, [C])
    res = _quietly(
        sinkhorn, expert_weights, learner_weights, C, reg=reg, max_iter=max_iter, tol=tol
    )
    warn_metric_unconverged(
        res.converged, res.error, max_iter, tol, _INSPECT.format(func="sinkhorn_rewards")
    )
    return transport_rewards(res.plan, C, shaped=shaped)
