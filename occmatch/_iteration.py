r"""The Sinkhorn iteration of one chunk of padded problems, with its state.

:func:`solve_chunk` solves a chunk, ``B`` problems padded to one shape
``(n, m)``, iterating all of them together; :class:`occmatch._state.State` holds
the arrays of one epsilon stage, one row per problem still being iterated. The basic update is
Sinkhorn-Knopp on a stabilised kernel ``K = exp((F + G - C) / eps)``
(:mod:`occmatch._kernels`), with the plan ``P = diag(u) K diag(v)``::

    v = b / (K^T u)      # columns exact
    u = a / (K v)        # rows exact

Around it: epsilon-scaling, adaptive over-relaxation, absorption of the scalings
into the potentials, the Newton polish (:mod:`occmatch._newton`), recording of
the problems that finished and compaction of the chunk (see :func:`solve_chunk`).
"""

from __future__ import annotations

import numpy as np

from occmatch import _kernels as kern
from occmatch import _newton as newton
from occmatch._schedule import (
    ADAPT_FIRST,
    STAGE_ITERS,
    Outcome,
    converged,
    eps_schedule,
    final_stop,
    relaxation,
    run_stages,
    stage_over,
)
from occmatch._state import State, workspace

#: A relaxed problem whose marginal error grows by this factor in one iteration
#: returns to plain updates.
_OMEGA_RESET_GROWTH = 2.0
#: A padding cost for costs stacked into one array (:func:`_kernels.stabilised_kernels`
#: with ``masked=False``): far above any real cost, finite so that 0 * it is 0. The
#: solver itself pads kernels with zeros and keeps the costs unpadded.
PAD_COST = 1e300
#: Over-relaxation is first adapted at this iteration of the final stage where the
#: Newton polish is on, then every 10 (:func:`occmatch._schedule.relaxation`): earlier
#: than without it, ``ADAPT_FIRST`` (the polish ends the relaxed phase within some 15
#: iterations, so relaxing sooner pays: 5-10% fewer iterations on 50 x 1000 batches at
#: reg 0.01; a long relaxed phase wants the longer first window: square problems of
#: 2000 and 4000 points took 10% more iterations at 4).
_ADAPT_FIRST_NEWTON = 4
#: Chunks of more than one problem of at most this many padded entries each build
#: their first kernels together (:func:`_kernels.initial_kernels`): per-problem
#: Python overhead dominates there.
_BATCHED_START_ENTRIES = 2**14
#: A chunk is compacted once 1 / _COMPACT_SHARE of its live problems have finished.
_COMPACT_SHARE = 4


class EpsilonScalingError(ValueError):
    """``max_iter`` ran out during epsilon-scaling, before the requested ``reg``.

    The iterate is then the solution (or an approximation) of a problem at a larger
    regularisation than asked, whose value can be far from the requested one's.
    Raised by every solve unless the caller of :func:`occmatch.sinkhorn` or
    :func:`occmatch.sinkhorn_batch` passed ``allow_coarser=True``.

    Attributes
    ----------
    reg : float
        The requested regularisation.
    reached : float
        The regularisation of the stage the budget ran out in (the largest among the
        problems, for a batch).
    max_iter : int
    """

    def __init__(self, reg: float, reached: float, max_iter: int, n_bad: int, n_total: int):
        which = "" if n_total == 1 else f" for {n_bad} of {n_total} problem(s)"
        super().__init__(
            f"max_iter={max_iter} ran out during epsilon-scaling{which}, at reg {reached:.3g}, "
            f"before the schedule reached the requested reg={reg:g}: the result would be "
            f"that of a problem at reg {reached:.3g}, not reg={reg:g}. Raise max_iter (each "
            f"stage before the last takes up to {STAGE_ITERS} iterations); on cost matrices, "
            "occmatch.sinkhorn and occmatch.sinkhorn_batch also take eps_scaling=False "
            "(every iteration at reg) or allow_coarser=True (the coarser result, its reg "
            "attribute saying which reg it belongs to)"
        )
        self.reg = reg
        self.reached = reached
        self.max_iter = max_iter


def check_schedule(regs: list[float], reg: float, max_iter: int, allow_coarser: bool) -> None:
    """Raise :class:`EpsilonScalingError` where a solve stopped before reaching ``reg``.

    Parameters
    ----------
    regs : list of float
        The ``reg`` of each outcome (:class:`occmatch._schedule.Outcome`).
    reg : float
        The requested regularisation.
    max_iter : int
    allow_coarser : bool
        Accept coarser outcomes (nothing is raised).

    Returns
    -------
    None
    """
    coarse = [r for r in regs if r > reg]
    if coarse and not allow_coarser:
        raise EpsilonScalingError(reg, max(coarse), max_iter, len(coarse), len(regs))


def solve_chunk(
    problems: tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]],
    settings: tuple[float, int, float, bool | None, bool],
    init: list[tuple[str, np.ndarray] | None],
    plans: bool = True,
) -> list[Outcome]:
    r"""Solve a chunk of entropic OT problems together, padded to one shape.

    Each problem ``k`` is :math:`\min_P \langle P, C_k\rangle + \mathrm{reg}\,
    \mathrm{KL}(P \| a_k b_k^\top)` over plans with marginals ``a_k``, ``b_k``;
    its solution is ``P_ij = exp((F_i + G_j - C_ij) / reg) u_i v_j`` with the
    potentials ``F``, ``G`` and scalings ``u``, ``v`` the iteration finds.

    Parameters
    ----------
    problems : tuple (costs, a_list, b_list)
        Lists of B float64 arrays, shapes (n_k, m_k), (n_k,), (m_k,): the problems,
        with ``n_k <= m_k`` (the caller transposes tall ones, so that the Newton
        polish works on the smaller side).
    settings : tuple (reg, max_iter, tol, eps_scaling, overrelax)
        As in :func:`occmatch.sinkhorn`.
    init : list of B entries, None or ``(side, X)``
        Warm starts: ``X`` are the internal row (``side == "rows"``) or column
        (``"cols"``) potentials ``f + reg log a`` to start from; None starts cold.
    plans : bool
        Whether to form the plans; without them (``plan`` None) the values and
        marginals come from the kernel products, with no ``(n, m)`` array per
        problem.

    Returns
    -------
    list of B :class:`occmatch._schedule.Outcome`
        Plan, value, objective, potentials, iteration count, error and convergence
        of each problem, in the order given.

    Notes
    -----
    The stages of the solve:

    1. *Padding.* The kernels are padded to ``(B, n, m)`` with zeros and the
       weights with zeros, so that the batched products, marginals and errors
       ignore the padding; the costs stay unpadded (each problem's kernel is built,
       and its plan and value computed, from its own cost, one problem at a time,
       in cache). The rows and columns of zero-weight points are masked to 0.
    2. *Initial potentials*: hard c-transforms (:func:`_kernels.initial_potentials`),
       from zero potentials or, for a warm start, from the given ones; either way
       the kernel has a 1 in every row and column. They leave the gap
       ``C - F - G`` in the problem's block of the kernel array, which becomes its
       kernel in place (:func:`_kernels.gap_kernel`); for a chunk of small problems
       all at once (:func:`_kernels.initial_kernels`, the same arithmetic).
    3. *Epsilon-scaling.* With ``eps_scaling`` (by default, when the cost's range
       exceeds 1000 ``reg`` and the chunk is not all warm-started), ``reg`` is
       annealed from the cost's range down by factors of 4; each stage but the
       last runs to a marginal error of ``STAGE_TOL`` or ``STAGE_ITERS``
       iterations, and its scalings are absorbed into the potentials that start
       the next stage.
    4. *Iteration* (:func:`_run_stage`): the Sinkhorn update above, over-relaxed
       (``x <- x (x_new / x)^omega``) with ``omega`` adapted per problem from its
       observed convergence rate (:func:`occmatch._schedule.adapt_omega`) when ``overrelax``.
    5. *Newton polish* (:mod:`occmatch._newton`): once a problem's error is small
       and the chunk's smaller side has at most ``NEWTON_MAX_SIDE`` points, its row
       update becomes a damped Newton step on the semi-dual.
    6. *Absorption*: scalings whose log leaves ``[-ABSORB_LOG, ABSORB_LOG]`` are
       carried into the potentials, and the kernel is rescaled (or rebuilt from the
       cost where entries were truncated), so that ``u`` and ``v`` stay near one.
    7. *Stopping rule*: a problem finishes in the final stage when the L2 norms of
       both marginal errors of its plan ``u K v`` are at most ``tol``, or, in Newton
       mode, when the row error after an exact column update is (its outcome is
       then recorded from the plan it has: :func:`_record`); every problem left at
       ``max_iter`` iterations is recorded unconverged.
    8. *Compaction*: once a quarter of the live problems have finished (or every
       16 iterations while some have), the finished ones are dropped from every
       per-problem array of the state and the padding is cropped to the largest
       live problem (:meth:`State.compact`).
    """
    costs, a_list, b_list = problems
    reg, max_iter, tol, eps_scaling, overrelax = settings
    B = len(costs)
    sizes = np.array([c.shape for c in costs])
    n, m = sizes.max(axis=0)
    a, b = _pad_weights(a_list, b_list, n, m)
    row_ok, col_ok = a > 0, b > 0
    warm = [x is not None for x in init]
    schedule = eps_schedule(reg, lambda: _spread(costs), eps_scaling, all(warm))
    # The kernels of the first stage from hard c-transforms (the gap C - F - G in
    # each problem's block of K becomes its kernel in place; padding is 0).
    K = np.empty((B, n, m))
    if B > 1 and n * m <= _BATCHED_START_ENTRIES:
        # Small problems: all of them at once, in blocks that stay in cache.
        F, G, low = kern.initial_kernels(K, costs, row_ok, col_ok, init, schedule[0])
    else:
        F, G, low = _initial_kernels(K, costs, row_ok, col_ok, init, schedule[0])
    out: list[Outcome | None] = [None] * B
    st: State | None = None  # the last stage's: the next one starts from its potentials
    n_iter = 0  # iterations so far, all stages (every live problem takes every one)

    def run_stage(index: int, eps_s: float, final: bool, budget: int) -> int:
        nonlocal st, n_iter, low
        if st is None:
            K_s, a_s, b_s, rows, cols, F_s, G_s = K, a, b, row_ok, col_ok, F, G
        else:  # (the last stage's scalings are absorbed into its potentials)
            pb = st.problem
            K_s, a_s, b_s, rows, cols = pb.K, pb.a, pb.b, pb.row_ok, pb.col_ok
            F_s, G_s = st.duals.F, st.duals.G
        if index:
            # Kernels of this stage's epsilon from the last stage's potentials.
            low = _stage_kernels(K_s, costs, F_s, G_s, eps_s, rows, cols)
        st = State.start(costs, sizes, K_s, low, a_s, b_s, rows, cols, F_s, G_s, eps_s, plans)
        n_iter = _run_stage(st, final, budget, n_iter, max_iter, tol, reg, overrelax, out, sizes)
        return n_iter

    def cut_short(eps_s: float) -> None:
        # The outcome is this stage's, at its larger eps, every live problem unconverged.
        st.duals.KTu = kern.kernel_t_times(st.problem.K, st.duals.u)
        st.duals.KTu += kern.TINY
        live = st.problem.alive.copy()
        _finish_unconverged(st, np.ones(len(live), dtype=bool))
        # (recorded at the stage's eps, larger than reg: not converged, see converged)
        _record(np.ones(len(live), dtype=bool), st, out, n_iter, sizes, tol, reg)

    run_stages(schedule, max_iter, run_stage, cut_short)
    return out  # type: ignore[return-value]


def _initial_kernels(K, costs, row_ok, col_ok, init, eps):
    """The first kernels one problem at a time (its cost, gap and kernel stay in cache).

    Hard c-transforms leave the gap ``C - F - G`` in the problem's block of ``K``,
    which becomes its kernel in place; padding is 0. Returns ``F``, ``G`` and the
    number of each problem's entries below the floor.
    """
    B, n, m = K.shape
    F, G = np.zeros((B, n)), np.zeros((B, m))
    low = np.zeros(B, dtype=np.int64)
    buffer = np.empty(n * m)
    for k, c in enumerate(costs):
        n_k, m_k = c.shape
        # A padded problem's block is strided: compute it in a contiguous workspace.
        padded = (n_k, m_k) != (n, m)
        K_k = workspace(buffer, n_k, m_k) if padded else K[k]
        x = init[k]
        start = {} if x is None else {"F0" if x[0] == "rows" else "G0": x[1]}
        F[k, :n_k], G[k, :m_k] = kern.initial_potentials(
            c, row_ok[k, :n_k], col_ok[k, :m_k], K_k, **start
        )
        low[k] = kern.gap_kernel(K_k, eps)
        if padded:
            K[k, :n_k, :m_k] = K_k
            K[k, n_k:] = 0.0
            K[k, :n_k, m_k:] = 0.0
    return F, G, low


def _pad_weights(
    a_list: list[np.ndarray], b_list: list[np.ndarray], n: int, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """The weights of a chunk padded to ``(B, n)`` and ``(B, m)`` with zeros."""
    B = len(a_list)
    a = np.zeros((B, n))
    b = np.zeros((B, m))
    for k, (ak, bk) in enumerate(zip(a_list, b_list, strict=True)):
        a[k, : ak.shape[0]], b[k, : bk.shape[0]] = ak, bk
    return a, b


def _stage_kernels(K, costs, F, G, eps, row_ok, col_ok) -> np.ndarray:
    """Rebuild every problem's kernel from its cost at ``eps``, in place; returns n_low."""
    low = np.zeros(len(costs), dtype=np.int64)
    for k, c in enumerate(costs):
        n_k, m_k = c.shape
        low[k] = kern.stabilised_kernel(
            K[k, :n_k, :m_k], c, F[k, :n_k], G[k, :m_k], eps, row_ok[k, :n_k], col_ok[k, :m_k]
        )
    return low


def _spread(costs: list[np.ndarray]) -> float:
    """The largest range (largest entry less smallest) of the chunk's costs."""
    return max(float(c.max() - c.min()) for c in costs)


def _run_stage(
    st: State,
    final: bool,
    budget: int,
    n_iter: int,
    max_iter: int,
    tol: float,
    reg: float,
    overrelax: bool,
    out: list,
    sizes: np.ndarray,
) -> int:
    """Iterate one epsilon stage; returns the iteration count of the solve so far.

    The final stage records each problem into ``out`` as it finishes and compacts
    ``st``; an earlier stage ends, its scalings absorbed into the potentials, once
    every problem's error is at most ``max(tol, STAGE_TOL)`` or after ``budget``
    iterations.
    """
    n = st.problem.a.shape[1]  # the chunk's rows: Newton's entry threshold and size limit
    # (the polish forms its Hessian up to NEWTON_MAX_SIDE rows, conjugate gradients beyond)
    adapt_first = _ADAPT_FIRST_NEWTON if n <= newton.NEWTON_MAX_SIDE else ADAPT_FIRST
    it_stage = 0
    while True:
        # Column sums K^T u, floored by adding TINY (padding: exactly TINY, as K is 0
        # there; any column sum above 1e-284 is unchanged, and none is 0).
        st.duals.KTu = kern.kernel_t_times(st.problem.K, st.duals.u)
        st.duals.KTu += kern.TINY
        # Marginal errors of the current plan u K v (Kv is from v, unchanged).
        err = np.maximum(
            _norms(st.duals.u * st.duals.Kv - st.problem.a),
            _norms(st.duals.v * st.duals.KTu - st.problem.b),
        )
        if final:
            # Converged, or out of iterations (recorded as unconverged).
            done = final_stop(err, tol, n_iter, max_iter)
            if n_iter >= max_iter:
                late = (err > tol) & ~st.stage.recorded
                if late.any():
                    _finish_unconverged(st, late)
            done &= ~st.stage.recorded
            if done.any():
                _record(done, st, out, n_iter, sizes, tol, reg)
            if st.stage.recorded.any():
                if st.stage.recorded.all():
                    return n_iter
                if (
                    st.stage.recorded.sum() * _COMPACT_SHARE >= len(st.problem.alive)
                    or it_stage % 16 == 0
                ):
                    err = err[st.compact(sizes)]
        elif stage_over(err, tol, it_stage, budget, n_iter, max_iter):
            # Carry the scalings into the potentials for the next stage.
            st.absorb(np.ones(len(st.problem.alive), dtype=bool))
            return n_iter
        if overrelax and st.stage.history:
            # Over-relaxation adapted before the asymptotic regime (a poor warm start,
            # say) can diverge: a problem whose error grew by _OMEGA_RESET_GROWTH in one
            # iteration goes back to plain updates (a later adaptation may raise it).
            grew = (err > _OMEGA_RESET_GROWTH * st.stage.history[-1]) & (st.stage.omega > 1.0)
            if grew.any():
                st.stage.omega = np.where(grew, 1.0, st.stage.omega)
        st.stage.history.append(err)

        # Newton mode: entered on a small error, with plain column updates.
        any_newton = newton.enter(st, err, n, tol)
        omega = np.where(st.polish.newton, 1.0, st.stage.omega) if any_newton else st.stage.omega
        plain = bool((omega == 1.0).all())
        # The Sinkhorn update, columns then rows (over-relaxed where omega > 1).
        # b_fill is b on the problem's columns and TINY elsewhere, where the update
        # is then TINY / TINY = 1: padding and zero-weight columns stay at one.
        if plain:
            st.duals.v = st.problem.b_fill / st.duals.KTu
        else:
            # v_new / v, 1 on padding (where b_fill = K^T u = TINY and v = 1)
            ratio = np.divide(st.problem.b_fill, st.duals.KTu)
            ratio /= st.duals.v
            st.duals.v = _relaxed(st.duals.v, ratio, omega)
        st.duals.Kv = kern.kernel_times(st.problem.K, st.duals.v)
        u_new = st.problem.a_fill / np.maximum(st.duals.Kv, kern.TINY)
        if any_newton:
            # With the columns exact, the plan's error is the row error g (a is 0,
            # u is 1 and K v is 0 off the problems' rows).
            g = _norms(st.problem.a - st.duals.u * st.duals.Kv)
            finished = st.polish.newton & (g <= tol) & ~st.stage.recorded & final
            if finished.any():
                _record(finished, st, out, n_iter, sizes, tol, reg)
            newton.polish(st, u_new, g, tol)
        st.duals.u = u_new if plain else _relaxed(st.duals.u, u_new / st.duals.u, omega)
        n_iter += 1
        it_stage += 1
        if overrelax:
            st.stage.omega = relaxation(st.stage.omega, st.stage.history, it_stage, adapt_first)
        st.absorb_if_large()


def _finish_unconverged(st: State, late: np.ndarray) -> None:
    """Turn the last iterate of the ``late`` problems, out of iterations, into their best.

    The problems are recorded next, from ``u``, ``K`` and ``v``, whatever the last
    iteration left there: a Newton step (:mod:`occmatch._newton`) not yet judged, or
    an over-relaxed update, whose plan ``u K v`` can be far from both marginals
    (values of 1e20 were returned for a cosine cost at reg 1e-4, whose converged
    value is 0.43). Here, as the next iteration would, a pending Newton step is kept
    only if it raised the semi-dual (else the potentials go back to where it
    started: :func:`_newton.judge_steps`), and every late problem then takes a plain
    column update, ``v = b / K^T u``: its plan's column marginal is ``b`` (to
    rounding) and its total mass one. Works in place on ``st`` (``v``, ``Kv``,
    ``KTu`` and, for undone steps, ``u``), one problem at a time (no copy of the
    kernels).

    Parameters
    ----------
    st : State
        The final stage's state at the top of an iteration (``st.duals.KTu`` is ``K^T u``
        of the current ``u``, floored).
    late : numpy.ndarray of bool, shape (len(st.problem.alive),)
        The unrecorded problems whose marginal error is above the tolerance.

    Returns
    -------
    None
    """
    js = np.flatnonzero(late).tolist()
    stepped = late & st.polish.newton & st.polish.polished
    if stepped.any():
        # What the next iteration would do before judging: the column update (the
        # semi-dual's columns are exact), then the row error g and J.
        for j in js:
            _column_update(st, j)
        idx = np.flatnonzero(stepped)
        st.polish.J[idx] = newton.semi_dual(st, idx)
        g = _norms(st.problem.a - st.duals.u * st.duals.Kv)
        undone = newton.judge_steps(st, stepped, np.ones_like(st.duals.u), g)
        for j in np.flatnonzero(undone).tolist():
            # The restored scalings are those of the step's start, after its column
            # update: K^T u again, so that the columns are exact to rounding.
            st.duals.KTu[j : j + 1] = kern.kernel_t_times(
                st.problem.K[j : j + 1], st.duals.u[j : j + 1]
            )
            st.duals.KTu[j] += kern.TINY
            _column_update(st, j)
    else:
        for j in js:
            _column_update(st, j)


def _column_update(st: State, j: int) -> None:
    """The plain column update ``v = b / K^T u`` of live problem ``j``, and ``K v``."""
    st.duals.v[j] = st.problem.b_fill[j] / st.duals.KTu[j]
    st.duals.Kv[j : j + 1] = kern.kernel_times(st.problem.K[j : j + 1], st.duals.v[j : j + 1])


def _relaxed(x: np.ndarray, ratio: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Over-relaxed update ``x^(1-w) x_new^w = x (x_new / x)^w`` from ``ratio = x_new / x``.

    Plain Sinkhorn where ``w == 1``; a ratio of one (padding) leaves ``x`` unchanged.
    ``ratio`` is overwritten.
    """
    np.power(ratio, omega[:, None], out=ratio)
    ratio *= x
    return ratio


def _norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of every row of ``x`` (B, k) -> (B,)."""
    return np.sqrt(np.einsum("bk,bk->b", x, x))


def _record(finished, st: State, out, n_iter, sizes, tol, reg) -> None:
    """Store the outcome of the problems that just finished (in place of st).

    Each problem's plan is formed from its block of the kernel, with its marginals,
    mass and value ``<P, C>``; the potentials, objectives and errors of the finished
    problems are then computed together, on their padded rows (the weights are 0
    and the scalings 1 on padding). The reported error is measured on the
    stored plan itself. Without plans (``st.problem.plans`` False) the marginals are
    ``u * (K v)`` and ``v * (K^T u)``, from the products of this iteration (``st.duals.Kv``
    and ``st.duals.KTu`` are those of the current scalings whenever a problem finishes),
    and the value ``u^T (K * C) v``: one pass over the kernel, no plan. Each outcome is
    an :class:`occmatch._schedule.Outcome`, converged by :func:`occmatch._schedule.converged`
    against the requested ``reg``.
    """
    J = np.flatnonzero(finished)
    ks = st.problem.alive[J]
    u, v, a, b = st.duals.u[J], st.duals.v[J], st.problem.a[J], st.problem.b[J]
    r_ok, c_ok = st.problem.row_ok[J], st.problem.col_ok[J]
    eps = st.problem.eps[J][:, None]
    own = sizes[ks]
    # (Python ints and floats in the per-problem loops: numpy scalars index slower)
    problems = list(zip(J.tolist(), ks.tolist(), own.tolist(), strict=True))
    values, mass = [0.0] * len(J), [0.0] * len(J)
    plans: list = [None] * len(J)
    if st.problem.plans:
        rows, cols = np.zeros_like(u), np.zeros_like(v)
        for i, (j, k, (n_k, m_k)) in enumerate(problems):
            P = kern.plan_from_scalings(st.problem.K[j, :n_k, :m_k], u[i, :n_k], v[i, :m_k])
            rows[i, :n_k], cols[i, :m_k] = P.sum(axis=1), P.sum(axis=0)
            values[i], mass[i] = float(np.einsum("ij,ij->", P, st.problem.costs[k])), float(P.sum())
            plans[i] = P
    else:
        rows = u * st.duals.Kv[J]
        # (K^T u is floored at TINY: 0 off the problems' columns, as b is)
        cols = np.where(b > 0, v * st.duals.KTu[J], 0.0)
        for i, (j, k, (n_k, m_k)) in enumerate(problems):
            KC = np.multiply(
                st.problem.K[j, :n_k, :m_k], st.problem.costs[k], out=st.workspace(n_k, m_k)
            )
            values[i] = float((KC @ v[i, :m_k]) @ u[i, :n_k])
            mass[i] = float(rows[i, :n_k].sum())
    mass = np.array(mass)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = st.duals.F[J] + eps * np.log(u) - eps * np.log(a)
        g = st.duals.G[J] + eps * np.log(v) - eps * np.log(b)
    with np.errstate(invalid="ignore"):  # 0 * -inf on zero weights
        dual = np.where(r_ok, rows * f, 0.0).sum(axis=1) + np.where(c_ok, cols * g, 0.0).sum(axis=1)
    objectives = dual + eps[:, 0] * (1.0 - mass)
    errors = np.maximum(_norms(rows - a), _norms(cols - b))
    # Problems with zero-weight points of their own (not padding).
    n_ok, m_ok = r_ok.sum(axis=1), c_ok.sum(axis=1)
    partial = (n_ok < own[:, 0]) | (m_ok < own[:, 1])
    objectives, errors = objectives.tolist(), errors.tolist()
    for i, ((_, k, (n_k, m_k)), part) in enumerate(zip(problems, partial.tolist(), strict=True)):
        f_k, g_k = f[i, :n_k], g[i, :m_k]
        # Zero-weight points: report the soft c-transform of the other potential.
        if part:
            C = st.problem.costs[k]
            ro, co = r_ok[i, :n_k], c_ok[i, :m_k]
            if not ro.all():
                f_k[~ro] = _ctransform(C[~ro], g_k, b[i, :m_k], float(eps[i, 0]))
            if not co.all():
                g_k[~co] = _ctransform(C[:, ~co].T, f_k, a[i, :n_k], float(eps[i, 0]))
        eps_k = float(eps[i, 0])
        out[k] = Outcome(
            value=values[i],
            objective=objectives[i],
            plan=plans[i],
            f=f_k,
            g=g_k,
            n_iter=int(n_iter),
            error=errors[i],
            tol=tol,
            reg=eps_k,
            converged=converged(errors[i], tol, eps_k, reg),
        )
    st.stage.recorded[J] = True


def _ctransform(C_rows: np.ndarray, g: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    """Soft c-transform ``-eps log sum_j b_j exp((g_j - C_ij)/eps)`` over ``b > 0``."""
    ok = b > 0
    z = (g[ok][None, :] - C_rows[:, ok]) / eps + np.log(b[ok])[None, :]
    zmax = z.max(axis=1, keepdims=True)
    return -eps * (zmax[:, 0] + np.log(np.exp(z - zmax).sum(axis=1)))
