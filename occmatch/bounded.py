r"""Whole-dataset distances in bounded memory.

The dense path of :func:`occmatch.sinkhorn_distance` and its relatives holds
``(n, m)`` matrices (cost, kernel, plan: about 32 bytes per entry while solving);
the bounded path keeps vectors and one block of the cost at a time
(:mod:`occmatch._online`), so that 32,000 x 50,000 samples fit in a few hundred
megabytes. Which path a call takes follows one rule:

- ``memory=None`` (the default): the budget is 4 GiB, or a quarter of the
  physical memory where that is less;
- a call whose dense solve fits the budget (32 bytes per entry of its cost
  matrices: ``n m`` for a distance, ``n m + n^2 + m^2`` for the divergence) takes
  the dense path, unchanged; a larger one takes the bounded path, with blocks
  sized to fit the budget.

Both paths solve the same problem to the same stopping rule (both marginals within
``tol``), so their values agree to the solver's tolerance. :class:`SampleCost`
hands a cost given by samples to :func:`occmatch.sinkhorn`, which then needs no
cost matrix.

The bounded path ends its final stage with a Newton-CG polish (an inexact Newton
method on the semi-dual of the smaller side, its Hessian applied blockwise, never
formed), and counts its work in passes over the blocks: there, a result's
``n_iter`` (and a :class:`Progress` report's) is the number of passes, and
``max_iter`` caps them (:mod:`occmatch._online` has the details).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from occmatch import _iteration, _online
from occmatch._arrays import is_tensor
from occmatch._progress import Progress
from occmatch._schedule import Outcome
from occmatch._typing import Array, ArrayLike, CostLike
from occmatch.costs import COSTS, LearnedCosineCost, cost_matrix, cost_range, resolve_cost
from occmatch.validation import check_pair, check_reg_scale, check_weights

__all__ = ["Progress", "SampleCost", "default_memory"]


def default_memory() -> int:
    """The default memory budget in bytes: 4 GiB, or a quarter of the physical memory.

    Returns
    -------
    int
        Bytes; calls whose dense solve needs at most this stay on the dense path.
    """
    return _online.default_memory()


@dataclass(frozen=True, init=False)
class SampleCost:
    r"""A cost matrix given by its samples, :math:`C_{ij} = c(x_i, y_j)`, never formed whole.

    Pass it to :func:`occmatch.sinkhorn` in place of a cost matrix: a problem whose
    dense solve fits the memory budget builds :meth:`matrix` and is solved as
    before; a larger one is solved in blocks.

    Parameters
    ----------
    x : array_like (n, d), tuple (observations, actions), mapping, or list of episodes
        Row samples (the expert), read by :func:`occmatch.as_samples`.
    y : same forms, (m, d)
        Column samples (the learner), of the same array type and feature dimension.
    cost : str or callable, default "cosine"
        As in :func:`occmatch.sinkhorn_distance`. A callable must be pairwise (its
        value at ``(x[I], y[J])`` is the block ``C[I, J]``), as every cost is.

    Attributes
    ----------
    x, y : arrays (n, d) and (m, d)
    cost : str or callable
    shape : tuple (n, m)

    Examples
    --------
    >>> import numpy as np
    >>> from occmatch import sinkhorn
    >>> rng = np.random.default_rng(0)
    >>> x, y = rng.normal(size=(60, 3)), rng.normal(size=(80, 3))
    >>> res = sinkhorn(None, None, SampleCost(x, y), reg=0.05, memory="100kB")
    >>> res.plan is None, res.converged, res.f.shape
    (True, True, (60,))
    """

    x: Array
    y: Array
    cost: CostLike

    def __init__(self, x: ArrayLike, y: ArrayLike, cost: CostLike = "cosine") -> None:
        resolve_cost(cost)
        x, y = check_pair(x, y)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "cost", cost)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.x.shape[0]), int(self.y.shape[0]))

    def matrix(self) -> Array:
        """The dense cost matrix, shape (n, m), as :func:`occmatch.costs.cost_matrix` gives it."""
        return cost_matrix(self.cost, self.x, self.y)


def dense_bytes(shapes: list[tuple[int, int]]) -> int:
    """The memory a dense solve of problems of these shapes needs.

    Returns
    -------
    int
        Bytes: 32 per entry of their cost matrices, ``sum(n m)``.
    """
    return _online.dense_bytes(shapes)


def uses_bounded(shapes: list[tuple[int, int]], memory: int | None) -> bool:
    """Whether problems of these shapes take the bounded path under ``memory``.

    Returns
    -------
    bool
        True where their dense solve (:func:`dense_bytes`) exceeds the budget
        ``memory`` (None: :func:`default_memory`).
    """
    return _online.dense_bytes(shapes) > _online.budget(memory)


def block_dtype(x: Any) -> str:
    """Blocks' dtype: float32 for non-float64 CUDA tensors, float64 otherwise."""
    if is_tensor(x) and x.device.type != "cpu" and x.dtype != sys.modules["torch"].float64:
        return "float32"
    return "float64"


def refuse_grad(*xs: Any) -> None:
    """The bounded path computes no gradient: refuse inputs that ask for one."""
    if any(is_tensor(x) and x.requires_grad for x in xs):
        raise ValueError(
            "the memory-bounded path computes no gradient, and these inputs require "
            "one: detach them (x.detach()) or raise memory so that the dense path, "
            "which carries the envelope gradient, is taken"
        )


def source(x: Any, y: Any, cost: Any, ops: Any) -> _online.BlockCost:
    """The blocks of ``cost(x, y)`` for the bounded solver."""
    if isinstance(cost, LearnedCosineCost):
        return _online.SamplesCost(
            cost.unit_features(x, "x"), cost.unit_features(y, "y"), COSTS["cosine"], "cosine", ops
        )
    name = cost if isinstance(cost, str) else None
    fn = resolve_cost(cost)
    if name is None:
        for builtin, f in COSTS.items():
            if fn is f:
                name = builtin
    return _online.SamplesCost(x, y, fn, name, ops)


def _no_grad(x: Any) -> Any:
    if is_tensor(x):
        return sys.modules["torch"].no_grad()
    import contextlib

    return contextlib.nullcontext()


def solve_source(
    make_source: Any,
    like: Any,
    a: np.ndarray,
    b: np.ndarray,
    reg: float,
    *,
    max_iter: int,
    tol: float,
    memory: int | None,
    eps_scaling: bool | None = None,
    overrelax: bool = True,
    init_f: Any = None,
    want_plan: bool = False,
    progress: Any = False,
    allow_coarser: bool = False,
) -> Outcome:
    """Run the bounded solver on ``make_source(ops)``, under no gradient.

    Raises :class:`occmatch.EpsilonScalingError` where ``max_iter`` ran out before
    the epsilon-scaling schedule reached ``reg``, unless ``allow_coarser`` (the
    outcome's ``reg`` then says which regularisation it belongs to).
    """
    ops = _online.Ops(like, block_dtype(like))
    with _no_grad(like):
        src = make_source(ops)
        solved = _online.solve(
            src,
            a,
            b,
            reg,
            max_iter=max_iter,
            tol=tol,
            eps_scaling=eps_scaling,
            overrelax=overrelax,
            init_f=init_f,
            memory=_online.budget(memory),
            want_plan=want_plan,
            progress=progress,
        )
    _iteration.check_schedule([solved.reg], reg, max_iter, allow_coarser)
    return solved


def solve_samples(x, y, a, b, cost, reg, max_iter, tol, memory, progress) -> Outcome:
    """One problem of samples on the bounded path: the entry of the metric functions.

    Parameters
    ----------
    x, y : arrays (n, d), (m, d)
        Checked samples of one array type.
    a, b : arrays (n,), (m,) or None
        Their weights (None: uniform), checked here.
    cost, reg, max_iter, tol, memory, progress
        As in :func:`occmatch.sinkhorn_distance`.

    Returns
    -------
    occmatch._schedule.Outcome
        The solve: value, objective, potentials (n,), (m,), passes, error and
        convergence, without a plan.

    Raises
    ------
    ValueError
        Inputs that require a gradient, weights that are wrong, a budget the solve
        cannot fit, or a ``reg`` too small for the cost's magnitude.
    """
    refuse_grad(x, y, a, b)
    a64 = check_weights(a, x.shape[0], "expert_weights")
    b64 = check_weights(b, y.shape[0], "learner_weights")
    check_budget(x.shape[0], y.shape[0], x, cost, memory, False)

    def make(ops):
        src = source(x, y, cost, ops)
        check_reg_scale(reg, [np.array([[magnitude(src, memory)]])])
        return src

    return solve_source(
        make, x, a64, b64, reg, max_iter=max_iter, tol=tol, memory=memory, progress=progress
    )


def divergence_solves(x, y, a, b, cost, reg, max_iter, tol, memory, progress) -> list[Outcome]:
    """The three bounded solves of the debiased divergence: x-y, x-x and y-y.

    Parameters as :func:`solve_samples`'s; ``reg`` is checked against the largest
    magnitude of the three costs so far, as the debiased divergence wants it.

    Returns
    -------
    list of three occmatch.Outcome
        The solves of ``(x, y)``, ``(x, x)`` and ``(y, y)``, in that order.

    Raises
    ------
    ValueError
        As :func:`solve_samples`.
    """
    refuse_grad(x, y, a, b)
    n, m = x.shape[0], y.shape[0]
    for p, q in ((n, m), (n, n), (m, m)):
        check_budget(p, q, x, cost, memory, False)
    a64 = check_weights(a, n, "expert_weights")
    b64 = check_weights(b, m, "learner_weights")
    scale_checked = []
    results = []
    pairs = ((x, y), (x, x), (y, y))
    weights = ((a64, b64), (a64, a64), (b64, b64))
    for (p, q), (wp, wq) in zip(pairs, weights, strict=True):

        def make(ops, p=p, q=q):
            src = source(p, q, cost, ops)
            scale_checked.append(magnitude(src, memory))
            check_reg_scale(
                reg,
                [np.array([[max(scale_checked)]])],
                debiased=True,
                cost_range=cost_range(cost),
            )
            return src

        results.append(
            solve_source(
                make, x, wp, wq, reg, max_iter=max_iter, tol=tol, memory=memory, progress=progress
            )
        )
    return results


def check_budget(n: int, m: int, like: Any, cost: Any, memory: int | None, want_plan: bool) -> None:
    """Refuse, before any work, a problem whose bounded solve cannot fit ``memory``.

    Raises ValueError naming the bytes needed (a requested dense plan included).
    """
    d = 0 if cost is None else int(like.shape[1]) + 2
    itemsize = 4 if block_dtype(like) == "float32" else 8
    factor_bytes = 2 * (n + m) * d * itemsize
    _online.block_entries_for(n, m, factor_bytes, _online.budget(memory), itemsize, want_plan)


def magnitude(src: _online.BlockCost, memory: int | None) -> float:
    """The cost's largest magnitude (2 for cosine; else one pass over the blocks)."""
    if getattr(src, "name", None) == "cosine":
        return 2.0
    entries = _online.block_entries_for(
        src.n, src.m, src.factor_bytes, _online.budget(memory), src.ops.itemsize, False
    )
    bi, bj = _online.tiles_for(src.n, src.m, entries)
    largest = 0.0
    lo, hi = np.inf, -np.inf
    for i0 in range(0, src.n, bi):
        for j0 in range(0, src.m, bj):
            C = src.block(i0, min(i0 + bi, src.n), j0, min(j0 + bj, src.m))
            c_lo, c_hi = float(C.min()), float(C.max())
            if not (np.isfinite(c_lo) and np.isfinite(c_hi)):
                raise ValueError(
                    "the cost has NaN or inf entries (in the block of rows "
                    f"{i0}:{min(i0 + bi, src.n)}, columns {j0}:{min(j0 + bj, src.m)})"
                )
            lo, hi = min(lo, c_lo), max(hi, c_hi)
    largest = max(abs(lo), abs(hi))
    src.spread = hi - lo
    return largest


# --------------------------------------------------------------------------- MMD

#: Bytes per kernel entry of the dense MMD (a distance matrix and its kernel).
DENSE_MMD_BYTES = 16


def mmd_uses_bounded(n: int, m: int, memory: int | None) -> bool:
    """Whether the MMD of ``n`` and ``m`` samples takes the blocked path under ``memory``.

    Returns
    -------
    bool
        True where its dense matrices, ``DENSE_MMD_BYTES (n^2 + m^2 + n m)`` bytes,
        exceed the budget (None: :func:`default_memory`).
    """
    return DENSE_MMD_BYTES * (n * n + m * m + n * m) > _online.budget(memory)


def mmd_trace(k: Any, x: Any, memory: int | None) -> float:
    """The trace of the kernel matrix ``k(x, x)``, from its diagonal blocks.

    Returns
    -------
    float
        The sum of the diagonal of the (n, n) kernel matrix, never formed whole.
    """
    budget = _online.budget(memory)
    side = max(1, int(np.sqrt(max(1, budget // (8 * _online.BLOCK_BUFFERS)))))
    side = min(side, int(np.sqrt(_online.MAX_BLOCK_ENTRIES)))
    total = 0.0
    for i0 in range(0, x.shape[0], side):
        K = k(x[i0 : i0 + side], x[i0 : i0 + side])
        total += float(K.diagonal().sum())
    return total


def mmd_sums(
    k: Any, x: Any, y: Any, wx: Any, wy: Any, memory: int | None, symmetric: bool
) -> tuple[Any, Any]:
    """Blocked ``wx^T K wy`` and the trace of ``K`` (when x is y), for ``K = k(x, y)``.

    ``k(xb, yb)`` gives a block of the kernel matrix; ``wx``, ``wy`` are weight vectors
    of the blocks' array type (float64), or None for all ones. With ``symmetric`` (x
    is y and k is symmetric), only blocks on and above the diagonal are computed.
    Returns float64 scalars of the inputs' array type (0-d), without gradient.
    """
    n, m = x.shape[0], y.shape[0]
    budget = _online.budget(memory)
    fixed = 8 * (n + m) * 4
    entries = min(_online.MAX_BLOCK_ENTRIES, (budget - fixed) // (8 * _online.BLOCK_BUFFERS))
    if entries < min(_online.MIN_BLOCK_ENTRIES, n * m):
        raise ValueError(
            f"memory={budget} bytes is too small for the bounded MMD of {n} x {m} samples; "
            f"give at least {fixed + 8 * _online.BLOCK_BUFFERS * _online.MIN_BLOCK_ENTRIES} bytes"
        )
    side = max(1, int(np.sqrt(entries)))
    bi, bj = (side, side) if symmetric else _online.tiles_for(n, m, int(entries))
    total = 0.0
    trace = 0.0
    with _no_grad(x):
        for i0 in range(0, n, bi):
            i1 = min(i0 + bi, n)
            for j0 in range(i0 if symmetric else 0, m, bj):
                j1 = min(j0 + bj, m)
                K = k(x[i0:i1], y[j0:j1])
                u = K.sum(1) if wy is None else K @ wy[j0:j1]
                s = float(u.sum() if wx is None else wx[i0:i1] @ u)
                if symmetric and j0 != i0:
                    s *= 2.0
                total += s
                if symmetric and j0 == i0:
                    trace += float(K.diagonal().sum())
    return total, trace
