r"""Entropic optimal transport solver (Sinkhorn), single and batched.

The problem solved, for weights :math:`a \in \Delta^n`, :math:`b \in \Delta^m`, a
cost :math:`C \in \mathbb{R}^{n \times m}` and regularisation :math:`\varepsilon`:

.. math::

    P^\star = \arg\min_{P 1 = a,\ P^\top 1 = b} \langle P, C \rangle
              + \varepsilon\, \mathrm{KL}(P \,\|\, a b^\top),

whose solution is :math:`P^\star_{ij} = a_i b_j \exp((f_i + g_j - C_{ij})/\varepsilon)`.
This is the plan of POT's ``ot.sinkhorn`` with ``reg = eps`` (kernel
:math:`\exp(-C/\varepsilon)`); the KL form only shifts the objective by a constant.

The iteration is Sinkhorn-Knopp on a stabilised kernel (scalings absorbed into
log-domain potentials, Schmitzer 2019), so it is exact in float64 at any
``reg``; with epsilon-scaling (a geometric schedule of ``reg`` from the cost's
scale down to the target, each stage warm-starting the next) and adaptive
over-relaxation (Thibault et al. 2021) it needs far fewer iterations than plain
Sinkhorn at small ``reg``. Convergence is declared when the L2 norms of both
marginal errors of the returned plan are at most ``tol`` (POT checks one
marginal with the same norm, so this stop rule is at least as tight).

A batch of problems of different sizes is solved together, padded; a problem
leaves the batch as soon as it has converged, so the batch runs at the speed of
its problems, not of its slowest one. A solve can be warm-started from the row
potentials of an earlier, similar one (``init_f``); this changes only the
iteration count.

This module holds the public functions and their results; the solver itself is
split by concern: :mod:`occmatch._batching` groups problems into padded chunks,
:mod:`occmatch._iteration` iterates a chunk (the Sinkhorn update, epsilon-scaling,
over-relaxation, absorption, recording and compaction, with the iteration state),
:mod:`occmatch._newton` polishes with Newton steps, and :mod:`occmatch._kernels`
holds the kernel operations.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from occmatch import _batching
from occmatch._arrays import backend_of, from_float64, is_tensor, to_float64
from occmatch._iteration import EpsilonScalingError
from occmatch._schedule import Outcome
from occmatch._typing import Array, ArrayLike, ProgressOption, Scalar, Weights
from occmatch.validation import (
    check_bool,
    check_cost_matrix,
    check_int,
    check_memory,
    check_progress,
    check_reg,
    check_reg_scale,
    check_sequence,
    check_tol,
    check_vector,
    check_weights,
)

if TYPE_CHECKING:
    from occmatch.bounded import SampleCost

__all__ = [
    "ConvergenceWarning",
    "EpsilonScalingError",
    "SinkhornBatchResult",
    "SinkhornResult",
    "sinkhorn",
    "sinkhorn_batch",
]


class ConvergenceWarning(UserWarning):
    """Sinkhorn stopped at ``max_iter`` before its marginal error reached ``tol``."""


@dataclass(frozen=True)
class SinkhornResult:
    """The outcome of one Sinkhorn solve. Arrays have the cost matrix's type.

    Attributes
    ----------
    value : scalar (numpy scalar or 0-d tensor)
        The transport cost :math:`\\langle P, C \\rangle` of the entropic plan:
        the paper's "Sinkhorn distance". With a torch cost that requires
        gradients, its gradient flows through ``C`` with ``P`` held fixed.
    objective : scalar
        The regularised objective
        :math:`\\langle P, C \\rangle + \\varepsilon \\mathrm{KL}(P \\| a b^\\top)`,
        whose gradient with respect to ``C`` is exactly ``P`` (envelope theorem).
    plan : array, shape (n, m), or None
        The entropic transport plan :math:`P`; rows follow ``a`` (first argument,
        the expert), columns follow ``b`` (the learner). None where
        :func:`sinkhorn` was asked for no plan (``plan=False``, or the bounded path
        with ``plan=None``).
    f : array, shape (n,)
        Dual potential of the rows: :math:`P_{ij} = a_i b_j e^{(f_i+g_j-C_{ij})/\\varepsilon}`.
        Zero-weight rows get the c-transform value.
    g : array, shape (m,)
        Dual potential of the columns.
    n_iter : int
        Iterations run, all epsilon-scaling stages included: on the dense path
        Sinkhorn iterations (a Newton-polish step counts as one); on the
        memory-bounded path passes over the cost's blocks (a Sinkhorn iteration, a
        Newton-CG Hessian-vector product or evaluation, each one pass).
    converged : bool
        Whether ``error <= tol`` was reached within ``max_iter``.
    error : float
        The larger of the L2 norms of the plan's two marginal errors,
        :math:`\\max(\\|P 1 - a\\|_2, \\|P^\\top 1 - b\\|_2)`.
    reg : float or None
        The regularisation the result belongs to: the requested ``reg``, except
        where ``allow_coarser=True`` let :func:`sinkhorn` return a solve whose
        ``max_iter`` ran out during epsilon-scaling; it is then the larger ``reg``
        of the stage the budget ran out in (and ``converged`` is False). None for
        results built by hand.
    """

    value: Scalar
    objective: Scalar
    plan: Array | None
    f: Array
    g: Array
    n_iter: int
    converged: bool
    error: float
    reg: float | None = None


@dataclass(frozen=True)
class SinkhornBatchResult:
    """The outcome of a batched Sinkhorn solve over ``B`` problems.

    Indexing a batch result, ``result[k]``, gives problem ``k`` as a
    :class:`SinkhornResult`.

    Attributes
    ----------
    values : array, shape (B,)
        :math:`\\langle P_k, C_k \\rangle` for each problem (the Sinkhorn distances).
    objectives : array, shape (B,)
        The regularised objectives (see :class:`SinkhornResult`).
    plans : tuple of B arrays, shapes (n_k, m_k)
    f : tuple of B arrays, shapes (n_k,)
    g : tuple of B arrays, shapes (m_k,)
    n_iter : numpy.ndarray of int, shape (B,)
    converged : numpy.ndarray of bool, shape (B,)
    errors : numpy.ndarray of float, shape (B,)
        Marginal errors as in :class:`SinkhornResult`.
    regs : numpy.ndarray of float, shape (B,), or None
        The regularisation each result belongs to, as ``reg`` of
        :class:`SinkhornResult` (larger than the requested one only for problems
        returned under ``allow_coarser=True``). None for results built by hand.
    """

    values: Array
    objectives: Array
    plans: tuple
    f: tuple
    g: tuple
    n_iter: np.ndarray
    converged: np.ndarray
    errors: np.ndarray
    regs: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.plans)

    def __getitem__(self, k: int) -> SinkhornResult:
        return SinkhornResult(
            value=self.values[k],
            objective=self.objectives[k],
            plan=self.plans[k],
            f=self.f[k],
            g=self.g[k],
            n_iter=int(self.n_iter[k]),
            converged=bool(self.converged[k]),
            error=float(self.errors[k]),
            reg=None if self.regs is None else float(self.regs[k]),
        )


#: What limits a stalled bounded solve, and what to change (the warnings of every path).
STALLED_PRECISION = (
    "float32 blocks: about 5e-8 times the cost's spread over reg, relative to the weights' L2 norm"
)
STALLED_ADVICE = "loosen tol, increase reg, or give float64 samples for float64 blocks"


def _solver_options(reg, max_iter, tol, eps_scaling, overrelax) -> tuple:
    """The solver's options, checked: ``(reg, max_iter, tol, eps_scaling, overrelax)``."""
    reg = check_reg(reg)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_tol(tol)
    eps_scaling = check_bool(eps_scaling, "eps_scaling", allow_none=True)
    overrelax = check_bool(overrelax, "overrelax")
    return reg, max_iter, tol, eps_scaling, overrelax


def _warn_unconverged(
    n_bad: int,
    n_total: int,
    max_iter: int,
    tol: float,
    worst: float,
    *,
    batch: bool,
    stacklevel: int = 3,
    stalled: bool = False,
) -> None:
    """Warn that some problem stopped at ``max_iter``, saying where the result says so.

    ``stalled`` (a single bounded solve): it stopped before ``max_iter`` because its
    marginal error no longer fell, the precision its blocks resolve being above ``tol``.
    """
    if stalled and not batch:
        warnings.warn(
            f"Sinkhorn stopped early: its marginal error, {worst:.3g}, no longer fell "
            f"towards tol={tol:g}, which is the precision its blocks resolve "
            f"({STALLED_PRECISION}); the value, plan and potentials are approximate (the "
            "last iterate's). The SinkhornResult holds converged=False and that marginal "
            f"error in error; {STALLED_ADVICE}.",
            ConvergenceWarning,
            stacklevel=stacklevel,
        )
        return
    if batch:
        what = (
            f"Sinkhorn did not converge for {n_bad} of {n_total} problem(s) within "
            f"max_iter={max_iter}: their worst marginal error, {worst:.3g}, is above "
            f"tol={tol:g}, and their values, plans and potentials are approximate (the "
            "last iterate's, each plan with one marginal exact and total mass one). "
            "The SinkhornBatchResult holds a flag per problem in "
            "converged (False for these) and each problem's marginal error in errors "
            "(result[k] gives problem k with converged and error)"
        )
    else:
        what = (
            f"Sinkhorn did not converge within max_iter={max_iter}: the marginal error "
            f"reached, {worst:.3g}, is above tol={tol:g}, and the value, plan and "
            "potentials are approximate (the last iterate's, its plan with one marginal "
            "exact and total mass one). The SinkhornResult holds converged=False and "
            "that marginal error in error"
        )
    warnings.warn(
        f"{what}; raise max_iter, loosen tol or increase reg.",
        ConvergenceWarning,
        stacklevel=stacklevel,
    )


def _warn_coarser(regs: list[float], reg: float, max_iter: int, stacklevel: int = 3) -> None:
    """Warn that ``allow_coarser`` let results of a larger ``reg`` through."""
    coarse = [r for r in regs if r > reg]
    if coarse:
        warnings.warn(
            f"max_iter={max_iter} ran out during epsilon-scaling for {len(coarse)} of "
            f"{len(regs)} problem(s): their results belong to reg up to {max(coarse):.3g}, "
            f"not the requested reg={reg:g} (their reg attribute says which; converged is "
            "False). Raise max_iter or pass eps_scaling=False for results at reg.",
            ConvergenceWarning,
            stacklevel=stacklevel,
        )


def _finish(solved: Outcome, like: Any, C_orig: Any) -> SinkhornResult:
    plan = None if solved.plan is None else from_float64(solved.plan, like)
    if is_tensor(C_orig) and C_orig.requires_grad:
        # Envelope theorem: d objective / dC = P; value = <P, C> with P fixed.
        value = (plan.detach() * C_orig).sum()
        objective = value + (solved.objective - solved.value)
    else:
        value = from_float64(np.asarray(solved.value), like)
        objective = from_float64(np.asarray(solved.objective), like)
        if not is_tensor(like):
            value, objective = value[()], objective[()]
    return SinkhornResult(
        value=value,
        objective=objective,
        plan=plan,
        f=from_float64(solved.f, like),
        g=from_float64(solved.g, like),
        n_iter=solved.n_iter,
        converged=solved.converged,
        error=solved.error,
        reg=solved.reg,
    )


def sinkhorn(
    a: Weights,
    b: Weights,
    C: Array | SampleCost,
    *,
    reg: float,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    eps_scaling: bool | None = None,
    overrelax: bool = True,
    init_f: ArrayLike | None = None,
    memory: int | str | None = None,
    plan: bool | None = None,
    progress: ProgressOption = False,
    allow_coarser: bool = False,
) -> SinkhornResult:
    r"""Solve one entropic optimal transport problem on a cost matrix.

    Parameters
    ----------
    a : None or array_like, shape (n,)
        Weights of the rows (the expert samples); nonnegative, summing to 1.
        None means uniform.
    b : None or array_like, shape (m,)
        Weights of the columns (the learner samples). None means uniform.
    C : numpy.ndarray, torch.Tensor or occmatch.SampleCost, shape (n, m)
        Cost matrix, or a :class:`occmatch.SampleCost` (samples and a cost
        function, the matrix never formed unless the dense path is taken). The
        dense path computes in float64 on the CPU whatever the dtype; the result
        is returned in ``C``'s (the samples') type, dtype and device, except that
        integer and boolean costs give float64 results.
    reg : float
        Entropic regularisation :math:`\varepsilon > 0` in POT's convention
        (kernel :math:`\exp(-C/\varepsilon)`).
    max_iter : int, default 100000
        Cap on Sinkhorn iterations (all epsilon-scaling stages together). Where it
        runs out before the epsilon-scaling schedule reaches ``reg``, the iterate
        belongs to a larger ``reg``: :class:`EpsilonScalingError` is raised (see
        ``allow_coarser``). Where it runs out in the final stage, at ``reg``, before
        ``tol``: a :class:`ConvergenceWarning` and ``converged`` False; the result is
        then the last iterate, approximate, its plan with one marginal exact and
        total mass one (a last Newton step is kept only if it improved the
        semi-dual, and the solve ends on a plain update of one side).
    tol : float, default 1e-9
        Stop when both marginal errors of the plan are at most ``tol`` in L2 norm.
    eps_scaling : bool or None, default None
        Anneal ``reg`` geometrically (factor 4) from the cost's range down to the
        target, each stage warm-starting the next. None turns it on when the
        cost's range exceeds 1000 ``reg``. Changes only the iteration count.
    overrelax : bool, default True
        Adaptive over-relaxation of the final stage. Changes only the iteration
        count. (Damped Newton steps on the smaller side's potentials, once the
        error is small, run either way while that side has at most 1024 points.)
    init_f : None or array_like, shape (n,), optional
        Row potentials to start from (a warm start), in the convention of the
        result's ``f``: typically the ``f`` of an earlier, similar problem. The
        column potentials start at the c-transform of ``f``, and the row potentials
        at the c-transform of those (hard minima, so that a poor guess cannot
        underflow the kernel). Changes only the iteration count; with ``eps_scaling``
        None it also turns the annealing off.
    memory : None, int or str, optional
        Memory budget in bytes or a string such as ``"1GB"``. A problem whose
        dense solve needs at most the budget (32 bytes per entry of ``C``; for a
        :class:`occmatch.SampleCost` the matrix is built first) takes the dense
        path, exactly as without this option; a larger one the memory-bounded
        path (:mod:`occmatch.bounded`): blocks of the cost recomputed (or sliced
        from ``C``) on the fly, log-domain updates, epsilon-scaling, warm starts
        and over-relaxation, the same stopping rule. None: 4 GiB, or a quarter of
        the physical memory where less. The bounded path computes no gradient
        (inputs that require one raise ValueError), and its potentials are
        those of the dense path up to one constant (``f + c``, ``g - c``).
    plan : bool or None, default None
        Whether the result holds the dense plan. None: on the dense path only;
        True: on either path (on the bounded path its ``8 n m`` bytes count
        against the budget, and a plan that does not fit raises ValueError
        before any work); False: never (``plan`` is None).
    progress : bool or callable, default False
        On the bounded path, report progress after 2 s and every 2 s (True: a
        line on ``sys.stderr``; a callable receives an
        :class:`occmatch.bounded.Progress`).
    allow_coarser : bool, default False
        Where ``max_iter`` runs out during epsilon-scaling, return the solve of the
        stage it ran out in (at that stage's larger regularisation, given in the
        result's ``reg``; ``converged`` False, with a :class:`ConvergenceWarning`)
        instead of raising :class:`EpsilonScalingError`.

    Returns
    -------
    SinkhornResult
        ``value`` (:math:`\langle P, C\rangle`), ``objective``, ``plan`` (n, m) or
        None (see ``plan``), potentials ``f`` (n,) and ``g`` (m,), ``n_iter``,
        ``converged``, ``error``, ``reg`` (the requested one, or the larger one
        reached under ``allow_coarser``). With a torch ``C`` that requires grad,
        ``value`` and ``objective`` carry the envelope gradient (``P`` held fixed).

    Warns
    -----
    ConvergenceWarning
        When ``max_iter`` is reached before ``tol``; ``converged`` is then False.
        Also when ``allow_coarser`` returns a result of a larger ``reg``.

    Raises
    ------
    EpsilonScalingError
        (a ValueError) When ``max_iter`` runs out before the epsilon-scaling
        schedule reaches ``reg`` and ``allow_coarser`` is False; the message names
        ``max_iter``, the ``reg`` reached and what to change.
    TypeError
        A complex, string or object cost matrix, an ``eps_scaling`` that is not a
        bool or None or an ``overrelax`` that is not a bool (numpy bools are
        accepted; truthy stand-ins such as ``'yes'`` or 1 are not), or other
        invalid argument types.
    ValueError
        A cost that is not a finite non-empty 2-D matrix, invalid weights, ``reg``,
        ``max_iter``, ``tol`` or ``init_f``, or a ``reg`` below 1e-12 times the
        cost's largest magnitude (float64 cannot resolve the plan there, and the
        iteration would run to ``max_iter``; see
        :func:`occmatch.validation.check_reg_scale`).

    Examples
    --------
    >>> import numpy as np
    >>> C = np.array([[0.0, 1.0], [1.0, 0.0]])
    >>> res = sinkhorn(None, None, C, reg=0.01)
    >>> res.plan.round(6)
    array([[0.5, 0. ],
           [0. , 0.5]])
    >>> float(res.value) < 1e-12, res.converged
    (True, True)
    """
    from occmatch import bounded

    sample_cost = isinstance(C, bounded.SampleCost)
    backend_of(a, b, C.x if sample_cost else C)
    reg, max_iter, tol, eps_scaling, overrelax = _solver_options(
        reg, max_iter, tol, eps_scaling, overrelax
    )
    memory = check_memory(memory)
    plan = check_bool(plan, "plan", allow_none=True)
    progress = check_progress(progress)
    allow_coarser = check_bool(allow_coarser, "allow_coarser")
    if not sample_cost:
        C = check_cost_matrix(C, "C")
    if bounded.uses_bounded([tuple(C.shape)], memory):
        return _bounded(
            a, b, C, reg, max_iter, tol, eps_scaling, overrelax, init_f, memory, plan, progress,
            allow_coarser,
        )  # fmt: skip
    if sample_cost:
        C = check_cost_matrix(C.matrix(), "C")
    C64 = to_float64(C)
    check_reg_scale(reg, [C64], name="C")
    n, m = C64.shape
    a64 = check_weights(a, n, "a")
    b64 = check_weights(b, m, "b")
    f0 = None if init_f is None else check_vector(init_f, n, "init_f")
    (solved,) = _batching.solve(
        [C64], [a64], [b64], reg, max_iter, tol, eps_scaling, overrelax, [f0],
        plans=plan is not False or _needs_plan(C), allow_coarser=allow_coarser,
    )  # fmt: skip
    if solved.reg > reg:
        _warn_coarser([solved.reg], reg, max_iter)
    elif not solved.converged:
        _warn_unconverged(1, 1, max_iter, tol, solved.error, batch=False)
    res = _finish(solved, C, C)
    if plan is False:
        res = dataclasses.replace(res, plan=None)
    return res


def _bounded(
    a, b, C, reg, max_iter, tol, eps_scaling, overrelax, init_f, memory, plan, progress,
    allow_coarser,
):  # fmt: skip
    """:func:`sinkhorn` on the memory-bounded path (arguments checked but C, a, b)."""
    from occmatch import _online, bounded

    sample_cost = isinstance(C, bounded.SampleCost)
    like = C.x if sample_cost else C
    bounded.refuse_grad(like, a, b)
    n, m = C.shape
    want_plan = plan is True
    # Before any work: the blocks, vectors and any requested plan must fit.
    bounded.check_budget(n, m, like, C.cost if sample_cost else None, memory, want_plan)
    a64 = check_weights(a, n, "a")
    b64 = check_weights(b, m, "b")
    f0 = None if init_f is None else check_vector(init_f, n, "init_f")

    def make(ops):
        if sample_cost:
            src = bounded.source(C.x, C.y, C.cost, ops)
        else:
            src = _online.MatrixCost(C, ops)
        check_reg_scale(reg, [np.array([[bounded.magnitude(src, memory)]])], name="C")
        return src

    solved = bounded.solve_source(
        make,
        like,
        a64,
        b64,
        reg,
        max_iter=max_iter,
        tol=tol,
        memory=memory,
        eps_scaling=eps_scaling,
        overrelax=overrelax,
        init_f=f0,
        want_plan=want_plan,
        progress=progress,
        allow_coarser=allow_coarser,
    )
    if solved.reg > reg:
        _warn_coarser([solved.reg], reg, max_iter, stacklevel=4)
    elif not solved.converged:
        _warn_unconverged(
            1, 1, max_iter, solved.tol, solved.error, batch=False, stalled=solved.stalled
        )
    dtype = like.dtype if hasattr(like, "dtype") and _is_floating(like) else np.float64

    def out(x):
        if x is None:
            return None
        if is_tensor(like):
            return x.to(dtype=dtype, device=like.device)
        return np.asarray(x, dtype=dtype)

    def scalar(v):
        if is_tensor(like):
            return __import__("torch").as_tensor(v, dtype=dtype, device=like.device)
        return np.asarray(v, dtype=dtype)[()]

    return SinkhornResult(
        value=scalar(solved.value),
        objective=scalar(solved.objective),
        plan=out(solved.plan),
        f=out(solved.f),
        g=out(solved.g),
        n_iter=solved.n_iter,
        converged=solved.converged,
        error=solved.error,
        reg=solved.reg,
    )


def _is_floating(x: Any) -> bool:
    if is_tensor(x):
        return x.dtype.is_floating_point
    return np.issubdtype(x.dtype, np.floating)


def sinkhorn_batch(
    costs: Sequence[Array],
    *,
    reg: float,
    a: Sequence[Weights] | None = None,
    b: Sequence[Weights] | None = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    eps_scaling: bool | None = None,
    overrelax: bool = True,
    init_f: Sequence[ArrayLike | None] | None = None,
    allow_coarser: bool = False,
) -> SinkhornBatchResult:
    r"""Solve many entropic optimal transport problems of different sizes at once.

    The problems are padded into a few dense chunks and iterated together; each
    problem leaves its chunk as soon as it has converged. The result for every
    problem equals that of :func:`sinkhorn` on it alone (to the tolerance).

    Parameters
    ----------
    costs : sequence of B arrays, shapes (n_k, m_k)
        Cost matrices, all numpy or all torch; real-valued (integer and boolean
        costs give float64 results).
    reg : float
        Entropic regularisation :math:`\varepsilon > 0` (POT's convention).
    a : None or sequence of B weight vectors (n_k,), optional
        Row weights per problem (None entries, or None altogether, mean uniform).
    b : None or sequence of B weight vectors (m_k,), optional
        Column weights per problem.
    max_iter, tol, eps_scaling, overrelax
        As in :func:`sinkhorn`, applied to each problem.
    init_f : None or sequence of B entries, each None or a vector (n_k,), optional
        Row potentials to start each problem from, as ``init_f`` of :func:`sinkhorn`
        (None entries start cold). With ``eps_scaling`` None, annealing stays off
        for a chunk whose problems are all warm-started.
    allow_coarser : bool, default False
        As in :func:`sinkhorn`: return the problems whose ``max_iter`` ran out
        during epsilon-scaling at the larger ``reg`` reached (in ``regs``) instead
        of raising :class:`EpsilonScalingError`.

    Returns
    -------
    SinkhornBatchResult
        ``values`` (B,), ``objectives`` (B,), ``plans`` (B arrays (n_k, m_k)),
        ``f``, ``g``, ``n_iter`` (B,), ``converged`` (B,), ``errors`` (B,),
        ``regs`` (B,).
        ``values`` and ``objectives`` are numpy arrays of the first cost's dtype,
        or torch tensors (carrying the envelope gradient where the costs do).

    Warns
    -----
    ConvergenceWarning
        When some problem reaches ``max_iter`` before ``tol``; its entries of
        ``converged`` are then False. Also when ``allow_coarser`` returns results
        of a larger ``reg``.

    Raises
    ------
    EpsilonScalingError
        (a ValueError) When ``max_iter`` runs out before the epsilon-scaling
        schedule of some problem reaches ``reg`` and ``allow_coarser`` is False.
    TypeError, ValueError
        As :func:`sinkhorn`, for any of the problems (the message names the
        entry, such as ``costs[k]``, where it concerns one); ``reg`` is checked
        against the largest magnitude over all the costs.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> costs = [rng.random((3, 5)), rng.random((4, 2))]
    >>> res = sinkhorn_batch(costs, reg=0.1)
    >>> res.values.shape, [p.shape for p in res.plans], bool(res.converged.all())
    ((2,), [(3, 5), (4, 2)], True)
    """
    return solve_batch(
        costs,
        reg=reg,
        a=a,
        b=b,
        max_iter=max_iter,
        tol=tol,
        eps_scaling=eps_scaling,
        overrelax=overrelax,
        init_f=init_f,
        plans=True,
        allow_coarser=check_bool(allow_coarser, "allow_coarser"),
    )


def _needs_plan(C: Any) -> bool:
    """Whether a result's value needs the plan: a cost carrying autograd (see _finish)."""
    return is_tensor(C) and bool(C.requires_grad)


def _checked_costs(costs: list, checked: bool) -> tuple[list, list[np.ndarray], list | None]:
    """The costs of a batch checked by :func:`check_cost_matrix`, their float64 copies
    and their largest magnitudes.

    The finiteness of each cost is read from the largest and smallest entries of its
    float64 copy (NaN and inf propagate to them; the same two reductions give its
    magnitude for :func:`check_reg_scale`), where a torch pass per small matrix costs
    more than the solve of it; a cost that holds NaN or inf is refused with
    :func:`check_cost_matrix`'s message, one that overflows float64 with its own.
    ``checked``: the caller has checked them already (no magnitudes, None).
    """
    out, C64, magnitudes = [], [], []
    for k, c in enumerate(costs):
        name = f"costs[{k}]"
        c = check_cost_matrix(c, name, finite=True)
        c64 = to_float64(c)
        if not checked:
            hi, lo = float(c64.max()), float(c64.min())
            if not (math.isfinite(hi) and math.isfinite(lo)):
                check_cost_matrix(c, name)
                raise ValueError(f"{name} overflows float64 (entries beyond its range)")
            magnitudes.append(max(hi, -lo))
        out.append(c)
        C64.append(c64)
    return out, C64, None if checked else magnitudes


def _tensors_alike(costs: list) -> bool:
    """Whether the costs are tensors of one dtype and device, none carrying autograd."""
    if not is_tensor(costs[0]):
        return False
    dtype, device = costs[0].dtype, costs[0].device
    return all(c.dtype == dtype and c.device == device and not c.requires_grad for c in costs)


def _tensor_batch_result(solved: list[Outcome], like: Any, plans: bool) -> SinkhornBatchResult:
    """The batch result in ``like``'s dtype and device, converted once per field.

    Each field's float64 arrays are concatenated, converted to one tensor and sliced
    into views (one tensor per problem, as :func:`_finish` gives, without a
    conversion per problem and field).

    Returns
    -------
    SinkhornBatchResult
        Values and objectives (B,) tensors, plans (n_k, m_k) and potentials (n_k,),
        (m_k,) tensor views, in ``like``'s dtype and device.
    """
    torch = __import__("torch")

    def tensor(x: np.ndarray) -> Any:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)

    def split(arrays: list[np.ndarray]) -> tuple:
        # Views by slicing the one converted tensor (torch.split costs about ten times
        # as much per piece: 6.5 ms against 0.7 ms for 500 problems).
        flat = tensor(np.concatenate([x.reshape(-1) for x in arrays]))
        ends = np.cumsum([x.size for x in arrays]).tolist()
        starts = [0, *ends[:-1]]
        return tuple(flat[i:j].view(x.shape) for i, j, x in zip(starts, ends, arrays, strict=True))

    return SinkhornBatchResult(
        values=tensor(np.array([s.value for s in solved])),
        objectives=tensor(np.array([s.objective for s in solved])),
        plans=split([s.plan for s in solved]) if plans else (None,) * len(solved),
        f=split([s.f for s in solved]),
        g=split([s.g for s in solved]),
        n_iter=np.array([s.n_iter for s in solved], dtype=np.int64),
        converged=np.array([s.converged for s in solved], dtype=bool),
        errors=np.array([s.error for s in solved]),
        regs=np.array([s.reg for s in solved]),
    )


def solve_batch(
    costs: Any,
    *,
    reg: float,
    a: Any,
    b: Any,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool,
    init_f: Any,
    plans: bool,
    checked: bool = False,
    allow_coarser: bool = False,
) -> SinkhornBatchResult:
    """:func:`sinkhorn_batch` with the options of the metric functions (package-internal).

    Returns
    -------
    SinkhornBatchResult
        As :func:`sinkhorn_batch`'s; without ``plans`` its ``plans`` are None.

    Notes
    -----
    The values, objectives, potentials and errors are those of the solve with
    plans; a cost carrying autograd still gets its plan, from which its value is
    formed (and dropped then). ``checked`` says that the costs have passed
    :func:`occmatch.costs.cost_matrix` and :func:`check_reg_scale` for this
    ``reg`` already (their finiteness and magnitude are not checked again).
    """
    costs = check_sequence(costs, "costs")
    backend_of(*costs)
    reg, max_iter, tol, eps_scaling, overrelax = _solver_options(
        reg, max_iter, tol, eps_scaling, overrelax
    )
    B = len(costs)
    a_seq = [None] * B if a is None else check_sequence(a, "a")
    b_seq = [None] * B if b is None else check_sequence(b, "b")
    if len(a_seq) != B or len(b_seq) != B:
        raise ValueError(
            f"a and b must hold one weight vector per cost matrix ({B}), "
            f"got {len(a_seq)} and {len(b_seq)}"
        )
    costs, C64, magnitudes = _checked_costs(costs, checked)
    if not checked:
        check_reg_scale(reg, C64, name="costs", magnitudes=magnitudes)
    a64 = [
        check_weights(w, c.shape[0], f"a[{k}]")
        for k, (w, c) in enumerate(zip(a_seq, C64, strict=True))
    ]
    b64 = [
        check_weights(w, c.shape[1], f"b[{k}]")
        for k, (w, c) in enumerate(zip(b_seq, C64, strict=True))
    ]
    if init_f is None:
        f0 = None
    else:
        f_seq = check_sequence(init_f, "init_f")
        if len(f_seq) != B:
            raise ValueError(f"init_f must hold one entry per cost matrix ({B}), got {len(f_seq)}")
        f0 = [
            None if f is None else check_vector(f, c.shape[0], f"init_f[{k}]")
            for k, (f, c) in enumerate(zip(f_seq, C64, strict=True))
        ]
    keep_plans = plans or any(_needs_plan(c) for c in costs)
    solved = _batching.solve(
        C64, a64, b64, reg, max_iter, tol, eps_scaling, overrelax, f0, plans=keep_plans,
        allow_coarser=allow_coarser,
    )  # fmt: skip
    _warn_coarser([s.reg for s in solved], reg, max_iter, stacklevel=4)
    n_bad = sum(not s.converged and s.reg <= reg for s in solved)
    if n_bad:
        worst = max(s.error for s in solved if not s.converged and s.reg <= reg)
        # (the caller of sinkhorn_batch, one frame further up)
        _warn_unconverged(n_bad, B, max_iter, tol, worst, batch=True, stacklevel=4)
    if _tensors_alike(costs):
        return _tensor_batch_result(solved, costs[0], plans)
    results = [_finish(s, c, c) for s, c in zip(solved, costs, strict=True)]
    if not plans:
        results = [dataclasses.replace(r, plan=None) for r in results]
    if is_tensor(costs[0]):
        torch = __import__("torch")
        values = torch.stack([r.value for r in results])
        objectives = torch.stack([r.objective for r in results])
    else:
        values = np.array([r.value for r in results], dtype=costs[0].dtype)
        objectives = np.array([r.objective for r in results], dtype=costs[0].dtype)
    return SinkhornBatchResult(
        values=values,
        objectives=objectives,
        plans=tuple(r.plan for r in results),
        f=tuple(r.f for r in results),
        g=tuple(r.g for r in results),
        n_iter=np.array([r.n_iter for r in results], dtype=np.int64),
        converged=np.array([r.converged for r in results], dtype=bool),
        errors=np.array([r.error for r in results]),
        regs=np.array([s.reg for s in solved]),
    )
