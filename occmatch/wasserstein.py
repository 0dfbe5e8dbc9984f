r"""Exact optimal transport cost between sample sets (no entropic regularisation).

The pipeline is the same as for :func:`occmatch.sinkhorn_distance`
(validate -> cost matrix -> solve -> value), with POT's network simplex as the
solver: the value is the minimum of :math:`\langle P, C \rangle` over all
transport plans, the reference that Sinkhorn distances approach as ``reg -> 0``.
POT is imported when a distance is computed, not when occmatch is imported.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np

from occmatch._arrays import from_float64, is_tensor, to_float64
from occmatch._typing import CostLike, Samples, Scalar, Terminated, Weights
from occmatch.costs import cost_matrix, cost_range
from occmatch.solver import ConvergenceWarning
from occmatch.validation import check_int, check_pair, check_sample_weights
from occmatch.variants import augment, default_absorbing_cost, variant_problem, variants_on

__all__ = ["wasserstein_distance"]

#: Network simplex status codes of POT's ``emd_c``.
_INFEASIBLE, _OPTIMAL, _UNBOUNDED, _MAX_ITER_REACHED = 0, 1, 2, 3


def numpy_only_pot() -> None:
    """Keep POT from loading array backends that a numpy-only process never uses.

    POT imports torch, JAX, CuPy and TensorFlow at its own import when they are
    installed (seconds each; JAX alone about 3.5 s). The command-line entry points
    pass numpy arrays only, so they call this before POT is first imported: each
    backend whose module the process has not already imported is switched off
    through POT's ``POT_BACKEND_DISABLE_*`` environment variables (an explicit
    setting of one is kept). Library calls never do this: a user's own POT may
    need those backends.

    Returns
    -------
    None
    """
    if "ot" in sys.modules:
        return
    for module, key in (
        ("torch", "PYTORCH"),
        ("jax", "JAX"),
        ("cupy", "CUPY"),
        ("tensorflow", "TENSORFLOW"),
    ):
        if module not in sys.modules:
            os.environ.setdefault(f"POT_BACKEND_DISABLE_{key}", "1")


def _exact_plan(a: np.ndarray, b: np.ndarray, C: np.ndarray, max_iter: int) -> np.ndarray:
    """Solve the exact problem on float64 numpy data; returns the plan (n, m)."""
    import ot

    with warnings.catch_warnings():
        # POT reports its status as a plain UserWarning; it is re-raised below as
        # occmatch's own warning or error, naming occmatch's argument.
        warnings.simplefilter("ignore", UserWarning)
        plan, log = ot.emd(a, b, np.ascontiguousarray(C), numItermax=max_iter, log=True)
    code = log["result_code"]
    if code == _MAX_ITER_REACHED:
        error = max(
            float(np.linalg.norm(plan.sum(axis=1) - a)),
            float(np.linalg.norm(plan.sum(axis=0) - b)),
        )
        warnings.warn(
            f"the network simplex stopped at max_iter={max_iter} before reaching the "
            f"optimal plan; the plan misses its marginals (error {error:.3g}), so the "
            "returned cost is neither exact nor a bound. Raise max_iter.",
            ConvergenceWarning,
            stacklevel=3,
        )
    elif code != _OPTIMAL:
        raise ValueError(f"the exact transport problem could not be solved: {log['warning']}")
    return plan


def wasserstein_distance(
    expert: Samples,
    learner: Samples,
    *,
    cost: CostLike = "cosine",
    expert_weights: Weights = None,
    learner_weights: Weights = None,
    max_iter: int = 1_000_000,
    horizon: int | None = None,
    discount: float | None = None,
    expert_terminated: Terminated = None,
    learner_terminated: Terminated = None,
    absorbing_cost: float | None = None,
) -> Scalar:
    r"""Exact optimal transport cost between expert and learner samples.

    .. math::

        W(x, y) = \min_{P \in U(a, b)} \langle P, C \rangle
        = \min_{P \in U(a, b)} \sum_{i,j} P_{ij}\, c(x_i, y_j),
        \qquad U(a, b) = \{P \ge 0 : P 1 = a,\ P^\top 1 = b\},

    solved exactly by the network simplex (POT's ``ot.emd``) in float64. This is
    the limit of :func:`occmatch.sinkhorn_distance` as ``reg -> 0``; since the
    entropic plan is itself a transport plan, ``W`` never exceeds the Sinkhorn
    distance with the same cost and weights. With the ``"euclidean"`` cost it is
    the 1-Wasserstein distance; with ``"sqeuclidean"`` it is the squared
    2-Wasserstein distance. The optimal plan has shape (n_expert, n_learner).

    Parameters
    ----------
    expert, learner : samples, (n, d) and (m, d)
        In any form :func:`occmatch.sinkhorn_distance` takes, of one array type and
        feature dimension.
    cost : str or callable, default "cosine"
        As in :func:`occmatch.sinkhorn_distance`.
    expert_weights, learner_weights : None or array_like, shapes (n,) and (m,)
        Sample weights (nonnegative, summing to 1); None means uniform.
    max_iter : int, default 1000000
        Cap on network simplex iterations (POT's ``numItermax``).
    horizon, discount, expert_terminated, learner_terminated, absorbing_cost
        The occupancy variants, as in :func:`occmatch.sinkhorn_distance`
        (termination-aware with absorbing points, discounted); all None is the
        plain distance.

    Returns
    -------
    distance : numpy scalar or 0-d torch.Tensor
        :math:`\langle P^\star, C \rangle` for an optimal plan :math:`P^\star`, in
        the cost matrix's dtype (and device). With torch inputs the gradient flows
        through the cost (inputs and any learned embedding) with :math:`P^\star`
        held fixed: it is the gradient of :math:`W` wherever the optimal plan is
        unique, and a subgradient (of the cost-matrix map) elsewhere.

    Warns
    -----
    ConvergenceWarning
        When ``max_iter`` is reached before optimality. The network simplex's
        intermediate plan does not yet satisfy the marginals, so the value returned
        then is not meaningful (neither exact nor a bound).

    Raises
    ------
    ValueError
        Invalid samples, weights or ``max_iter`` (see :func:`occmatch.sinkhorn_distance`).
    TypeError
        Non-numeric data, or numpy and torch mixed.

    Examples
    --------
    Two points on each side, matched crosswise at Euclidean distance 1:

    >>> import numpy as np
    >>> x = np.array([[0.0, 0.0], [1.0, 0.0]])
    >>> y = np.array([[1.0, 1.0], [0.0, 1.0]])
    >>> float(wasserstein_distance(x, y, cost="euclidean"))
    1.0
    >>> rng = np.random.default_rng(0)
    >>> expert, learner = rng.normal(size=(50, 14)), rng.normal(size=(200, 14))
    >>> w = wasserstein_distance(expert, learner)
    >>> from occmatch import sinkhorn_distance
    >>> bool(w <= sinkhorn_distance(expert, learner))
    True
    """

    max_iter = check_int(max_iter, "max_iter", 1)
    if variants_on(horizon, discount, expert_terminated, learner_terminated, absorbing_cost):
        x, a, alpha, y, b, beta, absorbing_cost = variant_problem(
            expert, learner, expert_weights, learner_weights, horizon, discount,
            expert_terminated, learner_terminated, absorbing_cost,
        )  # fmt: skip
        C = cost_matrix(cost, x, y)
        if absorbing_cost is None:
            absorbing_cost = default_absorbing_cost(cost_range(cost), [C])
        a = np.full(x.shape[0], (1 - alpha) / x.shape[0]) if a is None else a
        b = np.full(y.shape[0], (1 - beta) / y.shape[0]) if b is None else b
        C, a, b = augment(C, a, alpha, b, beta, absorbing_cost)
        a, b = to_float64(a), to_float64(b)
    else:
        x, y = check_pair(expert, learner)
        C = cost_matrix(cost, x, y)
        a = check_sample_weights(expert_weights, x, "expert_weights")
        b = check_sample_weights(learner_weights, y, "learner_weights")
    C64 = to_float64(C)
    plan = _exact_plan(a, b, C64, max_iter)
    if is_tensor(C) and C.requires_grad:
        return (from_float64(plan, C) * C).sum()
    value = from_float64(np.asarray(np.sum(plan * C64)), C)
    return value if is_tensor(C) else value[()]
