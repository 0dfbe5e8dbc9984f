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
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from occmatch import _kernels as kern
from occmatch._arrays import backend_of, from_float64, is_tensor, to_float64
from occmatch.validation import (
    check_cost_matrix,
    check_int,
    check_reg,
    check_sequence,
    check_tol,
    check_vector,
    check_weights,
)

__all__ = [
    "ConvergenceWarning",
    "SinkhornBatchResult",
    "SinkhornResult",
    "sinkhorn",
    "sinkhorn_batch",
]

#: Scalings whose log exceeds this are absorbed into the potentials.
_ABSORB_LOG = 50.0
_ABSORB_HI, _ABSORB_LO = float(np.exp(_ABSORB_LOG)), float(np.exp(-_ABSORB_LOG))
#: Bytes of one chunk of the batched solver: its padded kernel and cost (8 bytes each).
_CHUNK_BYTES = 64 * 2**20
#: A chunk that already holds this many padded kernel entries is closed before a
#: problem whose own kernel is smaller than the chunk's by more than _PAD_RATIO:
#: below it, one more chunk's per-iteration Python overhead costs more than the
#: padding saved.
_CHUNK_MIN_ENTRIES = 2**18
_PAD_RATIO = 1.3
#: Epsilon-scaling is on by default when the cost's range exceeds this many regs.
_AUTO_SCALING_RATIO = 1000.0
#: Newton polishing starts when the marginal error falls below this (times 1/sqrt(n)).
_NEWTON_START = 3e-2
#: Newton polishing is used while the smaller side has at most this many points
#: (its Hessian costs n^2 m, about n Sinkhorn iterations).
_NEWTON_MAX_SIDE = 1024
#: Relative decrease of the semi-dual within which a Newton step that lowered the
#: gradient norm still counts as an improvement (J is flat to rounding there).
_FLAT_J = 1e-10
#: A reused (chord) Hessian is kept while each step shrinks the error by this factor.
_CHORD_GAIN = 0.05
#: Levenberg-Marquardt damping after a first failed Newton step, and the give-up level.
_LAM_MIN = 1e-4
_LAM_MAX = 1e4
#: A Newton step after which a column potential moved by more than this many
#: reg has starved that column (the truncated kernel then misjudges the step).
_NEWTON_STARVED = 30.0
#: An epsilon-scaling stage ends at this marginal error (or after _STAGE_ITERS).
_STAGE_TOL = 1e-5
_STAGE_ITERS = 300
#: Plain iterations after Newton gave up.
_NEWTON_COOLDOWN = 10
#: Cap of the over-relaxation parameter.
_OMEGA_MAX = 1.9
#: Cost on a chunk's padding: far above any real cost, finite so that 0 * it is 0.
_PAD_COST = 1e300
_ADAPT_FIRST = 6
#: A chunk is compacted once 1 / _COMPACT_SHARE of its live problems have finished.
_COMPACT_SHARE = 4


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
    plan : array, shape (n, m)
        The entropic transport plan :math:`P`; rows follow ``a`` (first argument,
        the expert), columns follow ``b`` (the learner).
    f : array, shape (n,)
        Dual potential of the rows: :math:`P_{ij} = a_i b_j e^{(f_i+g_j-C_{ij})/\\varepsilon}`.
        Zero-weight rows get the c-transform value.
    g : array, shape (m,)
        Dual potential of the columns.
    n_iter : int
        Sinkhorn iterations run (all epsilon-scaling stages included).
    converged : bool
        Whether ``error <= tol`` was reached within ``max_iter``.
    error : float
        The larger of the L2 norms of the plan's two marginal errors,
        :math:`\\max(\\|P 1 - a\\|_2, \\|P^\\top 1 - b\\|_2)`.
    """

    value: Any
    objective: Any
    plan: Any
    f: Any
    g: Any
    n_iter: int
    converged: bool
    error: float


@dataclass(frozen=True)
class SinkhornBatchResult:
    """The outcome of a batched Sinkhorn solve over ``B`` problems.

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

    Indexing a batch result, ``result[k]``, gives problem ``k`` as a
    :class:`SinkhornResult`.
    """

    values: Any
    objectives: Any
    plans: tuple
    f: tuple
    g: tuple
    n_iter: np.ndarray
    converged: np.ndarray
    errors: np.ndarray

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
        )


class _Solved:
    """Float64 numpy outcome of one problem (internal)."""

    __slots__ = ("converged", "error", "f", "g", "n_iter", "objective", "plan", "value")


def _solve(
    costs: list[np.ndarray],
    a_list: list[np.ndarray],
    b_list: list[np.ndarray],
    reg: float,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool,
    init_f: list[np.ndarray | None] | None = None,
) -> list[_Solved]:
    """Solve float64 problems, chunked by padded size; returns one _Solved each.

    Problems are taken largest first; a chunk ends at the memory bound or, once it
    holds enough work to amortise its overhead, before a problem that padding to the
    chunk's shape would inflate by more than ``_PAD_RATIO``.

    Problems with more rows than columns are solved transposed, so that the
    Newton polish always works on the smaller side.

    ``init_f`` holds, per problem, None or row potentials to start from (in the
    convention of the returned ``f``), converted here to the solver's internal
    potentials ``f + reg log a`` on the problem's own side: ("rows", F0) or, for a
    transposed problem, ("cols", G0).
    """
    init: list[tuple[str, np.ndarray] | None] = [None] * len(costs)
    if init_f is not None:
        for k, f0 in enumerate(init_f):
            if f0 is not None:
                a_k = a_list[k]
                with np.errstate(divide="ignore"):
                    x = np.where(a_k > 0, f0 + reg * np.log(a_k), 0.0)
                side = "cols" if costs[k].shape[0] > costs[k].shape[1] else "rows"
                init[k] = (side, x)
    flip = [c.shape[0] > c.shape[1] for c in costs]
    costs = [c.T if t else c for c, t in zip(costs, flip, strict=True)]
    a_list, b_list = (
        [b if t else a for a, b, t in zip(a_list, b_list, flip, strict=True)],
        [a if t else b for a, b, t in zip(a_list, b_list, flip, strict=True)],
    )
    order = sorted(range(len(costs)), key=lambda k: costs[k].size, reverse=True)
    out: list[_Solved | None] = [None] * len(costs)
    start = 0
    while start < len(order):
        n_max, m_max = costs[order[start]].shape
        stop = start + 1
        while stop < len(order):
            n_k, m_k = costs[order[stop]].shape
            n_new, m_new = max(n_max, n_k), max(m_max, m_k)
            if (stop - start + 1) * n_new * m_new * 16 > _CHUNK_BYTES:
                break
            if (
                n_new * m_new > _PAD_RATIO * n_k * m_k
                and (stop - start) * n_max * m_max >= _CHUNK_MIN_ENTRIES
            ):
                break
            n_max, m_max, stop = n_new, m_new, stop + 1
        idx = order[start:stop]
        solved = _solve_chunk(
            [costs[k] for k in idx],
            [a_list[k] for k in idx],
            [b_list[k] for k in idx],
            reg,
            max_iter,
            tol,
            eps_scaling,
            overrelax,
            [init[k] for k in idx],
        )
        for k, s in zip(idx, solved, strict=True):
            if flip[k]:
                s.plan, s.f, s.g = s.plan.T, s.g, s.f
            out[k] = s
        start = stop
    return out  # type: ignore[return-value]


def _eps_schedule(
    costs: list[np.ndarray], reg: float, eps_scaling: bool | None, warm: bool = False
) -> list[float]:
    spread = max(float(c.max() - c.min()) for c in costs)
    if eps_scaling is None:
        # A warm start replaces the annealing.
        eps_scaling = not warm and spread > _AUTO_SCALING_RATIO * reg
    if not eps_scaling:
        return [reg]
    schedule = [reg]
    while schedule[-1] * 4.0 < spread:
        schedule.append(schedule[-1] * 4.0)
    return schedule[::-1]


def _warm_potentials(Cm, row_ok, col_ok, F, G, init) -> None:
    """Replace the initial potentials of warm-started problems, in place.

    :func:`_kernels.initial_potentials` from the given row (or, for a transposed
    problem, column) potentials: hard c-transforms, so that the kernel has a 1 in
    every row and column however stale the given potentials are.
    """
    for side, axis in (("rows", 1), ("cols", 2)):
        sel = [k for k, x in enumerate(init) if x is not None and x[0] == side]
        if not sel:
            continue
        whole = len(sel) == len(init)  # the whole chunk: no copy
        Cs, r_ok, c_ok = (Cm, row_ok, col_ok) if whole else (Cm[sel], row_ok[sel], col_ok[sel])
        X = np.zeros((len(sel), Cs.shape[axis]))
        for i, k in enumerate(sel):
            X[i, : len(init[k][1])] = init[k][1]
        start = {"F0": X} if side == "rows" else {"G0": X}
        F[sel], G[sel] = kern.initial_potentials(Cs, r_ok, c_ok, **start)


def _solve_chunk(
    costs: list[np.ndarray],
    a_list: list[np.ndarray],
    b_list: list[np.ndarray],
    reg: float,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool,
    init: list[tuple[str, np.ndarray] | None],
) -> list[_Solved]:
    B = len(costs)
    sizes = np.array([c.shape for c in costs])
    n, m = sizes.max(axis=0)
    a = np.zeros((B, n))
    b = np.zeros((B, m))
    for k, (ak, bk) in enumerate(zip(a_list, b_list, strict=True)):
        a[k, : ak.shape[0]], b[k, : bk.shape[0]] = ak, bk
    row_ok, col_ok = a > 0, b > 0
    # Whether any weight is zero on a problem's own points (not only on padding).
    zero_weights = any(
        (ak <= 0).any() or (bk <= 0).any() for ak, bk in zip(a_list, b_list, strict=True)
    )
    if B == 1:
        C = costs[0][None]  # a view: no padding, no copy of a large cost
    else:
        # Padding costs _PAD_COST: the kernel underflows to exactly 0 there and the
        # potentials' minima ignore it, with no masks; plans are 0 there, so values too.
        C = np.full((B, n, m), _PAD_COST)
        for k, c in enumerate(costs):
            C[k, : c.shape[0], : c.shape[1]] = c
    # Without zero weights the padding needs no masks (far above any real cost).
    masked = zero_weights or max(float(c.max()) for c in costs) > 1e-3 * _PAD_COST
    # Off the problems' points the minima must ignore the cost: padding is far above
    # it already; zero-weight points are masked to inf.
    Cm = np.where(row_ok[:, :, None] & col_ok[:, None, :], C, np.inf) if masked else C
    warm = [x is not None for x in init]
    if all(warm):
        F, G = np.zeros((B, n)), np.zeros((B, m))
    else:
        F, G = kern.initial_potentials(Cm, row_ok, col_ok)
    if any(warm):
        _warm_potentials(Cm, row_ok, col_ok, F, G, init)
    schedule = _eps_schedule(costs, reg, eps_scaling, warm=all(warm))
    newton_ok = n <= _NEWTON_MAX_SIDE
    out: list[_Solved | None] = [None] * B
    n_iter = 0  # iterations so far, all stages (every live problem takes every one)

    for stage, eps_s in enumerate(schedule):
        final = stage == len(schedule) - 1
        st = _State(C, a, b, row_ok, col_ok, F, G, np.arange(B), eps_s, masked, sizes)
        budget = max_iter if final else max(1, min(max_iter, _STAGE_ITERS))
        it_stage = 0
        while True:
            # Column sums K^T u, floored at _TINY (padding: exactly _TINY, as K is 0 there).
            st.KTu = np.maximum(kern.kernel_t_times(st.K, st.u), kern._TINY)
            # Marginal errors of the current plan u K v (Kv is from v, unchanged).
            cols = st.v * st.KTu
            err = np.maximum(_norms(st.u * st.Kv - st.a), _norms(cols - st.b))
            if final:
                # Converged, or out of iterations (recorded as unconverged).
                done = err <= tol if n_iter < max_iter else np.ones(len(err), dtype=bool)
                done &= ~st.recorded
                if done.any():
                    _record(done, st, out, n_iter, sizes, tol)
                if st.recorded.any():
                    if st.recorded.all():
                        break
                    if st.recorded.sum() * _COMPACT_SHARE >= len(st.alive) or it_stage % 16 == 0:
                        keep = st.compact(sizes)
                        err, cols = err[keep], cols[keep, : st.v.shape[1]]
            else:
                if (err <= max(tol, _STAGE_TOL)).all() or it_stage >= budget or n_iter >= max_iter:
                    # Carry the scalings into the potentials for the next stage.
                    st.absorb(np.ones(len(st.alive), dtype=bool))
                    a, b, row_ok, col_ok, F, G = (st.a, st.b, st.row_ok, st.col_ok, st.F, st.G)
                    break
            st.history.append(err)

            any_newton = False
            if newton_ok:
                # Newton mode: entered on a small error, with plain column updates.
                entry = err <= _NEWTON_START / np.sqrt(n)
                if st.cooling:
                    entry &= st.cooldown == 0
                    st.cooldown = np.maximum(st.cooldown - 1, 0)
                    st.cooling = bool(st.cooldown.any())
                st.newton |= entry
                any_newton = bool(st.newton.any())
                if any_newton:
                    # Only the Newton schedule reads it (steps' acceptance).
                    st.J = _semi_dual(st)
            omega = np.where(st.newton, 1.0, st.omega) if any_newton else st.omega
            plain = bool((omega == 1.0).all())
            # b_fill is b on the problem's columns and _TINY elsewhere, where the update
            # is then _TINY / _TINY = 1: padding and zero-weight columns stay at one.
            if plain:
                st.v = st.b_fill / st.KTu
            else:
                st.v = _relaxed(st.v, st.b_fill / np.maximum(cols, kern._TINY), omega)
            st.Kv = kern.kernel_times(st.K, st.v)
            u_new = st.a_fill / np.maximum(st.Kv, kern._TINY)
            if any_newton:
                # With the columns exact, the plan's error is the row error g (a is 0,
                # u is 1 and K v is 0 off the problems' rows).
                g = _norms(st.a - st.u * st.Kv)
                finished = st.newton & (g <= tol) & ~st.recorded & final
                if finished.any():
                    _record(finished, st, out, n_iter, sizes, tol)
                polish = _newton_schedule(st, u_new, g)
                if polish.any():
                    sel = slice(None) if polish.all() else polish
                    u_new[sel] = _newton_step(st, sel)
            st.u = u_new if plain else _relaxed(st.u, u_new / st.u, omega)
            n_iter += 1
            it_stage += 1
            if overrelax and it_stage == _ADAPT_FIRST:
                st.omega = _adapt_omega(st.omega, st.history[1], st.history[-1], it_stage - 2)
            elif overrelax and len(st.history) > 10 and it_stage % 10 == 0:
                st.omega = _adapt_omega(st.omega, st.history[-11], st.history[-1], 10)
            st.absorb_if_large()
    return out  # type: ignore[return-value]


class _State:
    """The arrays of one epsilon stage of a chunk, compacted as problems finish."""

    def __init__(self, C, a, b, row_ok, col_ok, F, G, alive, eps_s, masked, sizes):
        self.C, self.a, self.b = C, a, b
        self.masked = masked  # kernels need masks (zero weights), not just padding
        self.row_ok, self.col_ok, self.F, self.G = row_ok, col_ok, F, G
        self.alive = alive
        B = len(alive)
        self.eps = np.full(B, eps_s)
        self._build_kernel()
        # Problems with kernel entries truncated to zero are rebuilt from the cost on
        # absorption (so that entries can come back as the potentials move); the
        # others are rescaled. Padding is below the floor by construction.
        n, m = C.shape[1:]
        padding = n * m - sizes[alive].prod(axis=1)
        self.truncated = masked | (self._low > padding)
        self.u = np.ones_like(F)
        self.v = np.ones_like(G)
        self.Kv = kern.kernel_times(self.K, self.v)
        self.KTu = None
        self.a_fill = np.where(row_ok, a, kern._TINY)
        self.b_fill = np.where(col_ok, b, kern._TINY)
        self.b_log_b = np.einsum("bj,bj->b", b, np.log(self.b_fill))  # sum_j b_j log b_j
        self.omega = np.ones(B)
        self.history: list[np.ndarray] = []
        self.recorded = np.zeros(B, dtype=bool)
        self.cooldown = np.zeros(B, dtype=np.int64)  # iterations before Newton again
        self.cooling = False  # whether any cooldown is positive
        self.newton = np.zeros(B, dtype=bool)  # in Newton mode
        self.polished = np.zeros(B, dtype=bool)  # took a Newton step last iteration
        self.lam = np.zeros(B)  # Levenberg-Marquardt damping of the Newton steps
        self.saved_f = np.zeros_like(F)  # row potentials where the last step started
        self.saved_g = np.zeros_like(G)  # column potentials there
        self.J = np.full(B, -np.inf)  # semi-dual objective at this iteration
        self.saved_J = np.full(B, -np.inf)  # semi-dual objective where the step started
        self.polish_err = np.full(B, np.inf)  # semi-dual gradient norm at the last step
        self.fresh = np.zeros(B, dtype=bool)  # that step formed a new Hessian
        self.has_hessian = np.zeros(B, dtype=bool)  # hess holds a usable Hessian
        self.hess = np.zeros((B, F.shape[1], F.shape[1]))
        self.hess_r = np.ones_like(F)

    def absorb(self, which: np.ndarray) -> None:
        """Carry the scalings of the selected problems into their potentials and kernels.

        ``exp((F + eps log u + G + eps log v - C) / eps) = u_i K_ij v_j``: the kernel is
        rescaled in place rather than rebuilt from the cost (two products instead of an
        exponential, and no rounding of ``(F + G - C) / eps`` in the exponent).
        """
        eps = self.eps[which, None]
        self.F[which] += eps * np.log(self.u[which])
        self.G[which] += eps * np.log(self.v[which])
        for j in np.flatnonzero(which):
            if self.truncated[j]:
                k = slice(j, j + 1)
                self.K[k] = kern.stabilised_kernels(
                    self.C[k],
                    self.F[k],
                    self.G[k],
                    self.eps[k],
                    self.row_ok[k],
                    self.col_ok[k],
                    masked=self.masked,
                )[0]
            elif kern.rescale_kernel(self.K[j], self.u[j], self.v[j]):
                self.truncated[j] = True
            self.Kv[j] = self.K[j].sum(axis=1)  # K v with v = 1
        self.u[which], self.v[which] = 1.0, 1.0

    def _build_kernel(self) -> None:
        self.K, self._low = kern.stabilised_kernels(
            self.C, self.F, self.G, self.eps, self.row_ok, self.col_ok, masked=self.masked
        )

    def absorb_if_large(self) -> None:
        # |log x| > _ABSORB_LOG, without taking logs of the whole batch.
        hi, lo = _ABSORB_HI, _ABSORB_LO
        u, v = self.u, self.v
        if u.max() <= hi and u.min() >= lo and v.max() <= hi and v.min() >= lo:
            return
        big = (self.u.max(axis=1) > hi) | (self.u.min(axis=1) < lo)
        big |= (self.v.max(axis=1) > hi) | (self.v.min(axis=1) < lo)
        if big.any():
            self.absorb(big)

    def compact(self, sizes: np.ndarray) -> np.ndarray:
        """Drop the recorded problems and crop the padding; returns the kept mask."""
        keep = ~self.recorded
        self.alive = self.alive[keep]
        n, m = sizes[self.alive].max(axis=0)
        self.K = self.K[keep, :n, :m]
        self.C = self.C[keep, :n, :m]
        for name in ("a", "a_fill", "row_ok", "F", "u", "Kv"):
            setattr(self, name, getattr(self, name)[keep, :n])
        for name in ("b", "b_fill", "col_ok", "G", "v", "KTu"):
            setattr(self, name, getattr(self, name)[keep, :m])
        for name in ("eps", "omega", "recorded", "cooldown", "newton", "polish_err", "b_log_b"):
            setattr(self, name, getattr(self, name)[keep])
        for name in ("truncated",):
            setattr(self, name, getattr(self, name)[keep])
        for name in ("fresh", "has_hessian", "polished", "lam", "J", "saved_J"):
            setattr(self, name, getattr(self, name)[keep])
        self.saved_f, self.saved_g = self.saved_f[keep, :n], self.saved_g[keep, :m]
        self.hess, self.hess_r = self.hess[keep, :n, :n], self.hess_r[keep, :n]
        self.history = [h[keep] for h in self.history[-11:]]
        return keep


def _semi_dual(st: _State) -> np.ndarray:
    """Semi-dual objective (B,) at the current row scalings, columns made exact.

    ``J = sum_i a_i (F_i + eps log u_i) + sum_j b_j (G_j + eps log(b_j / (K^T u)_j))``,
    concave in the row potentials and maximised by the optimal plan. Uses
    ``st.KTu``, the column sums of the current iteration.
    """
    # a, b are 0 off the problems' points, where u, v are 1, F, G are 0 and K^T u is
    # floored at _TINY: every term there is exactly 0.
    rows = np.einsum("bi,bi->b", st.a, st.F + st.eps[:, None] * np.log(st.u))
    cols = np.einsum("bj,bj->b", st.b, st.G)
    cols += st.eps * (st.b_log_b - np.einsum("bj,bj->b", st.b, np.log(st.KTu)))
    return rows + cols


def _newton_schedule(st: _State, u_new: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Decide which problems in Newton mode take a Newton step now.

    Called after a plain column update, when ``g = ||a - u (K v)||`` is the
    gradient norm of the semi-dual in the row potentials. This is a
    Levenberg-Marquardt-damped Newton method on a concave objective: a step is
    kept only if it raised the semi-dual (or, within rounding of the optimum,
    lowered ``g``); otherwise the potentials go back to where it started and
    the damping ``lam`` grows tenfold (a fresh Hessian is formed first when the
    failed step reused an old one). Each kept step divides ``lam`` by ten. The
    Hessian is reused (a chord method) while each step shrinks ``g`` by
    ``_CHORD_GAIN``. A problem whose damping exceeds ``_LAM_MAX`` leaves Newton
    mode for ``_NEWTON_COOLDOWN`` plain iterations. ``u_new`` (the plain row
    update) is corrected in place for the problems whose potentials were restored.
    """
    g = g.copy()
    stepped = st.newton & st.polished
    if stepped.any():
        _judge_steps(st, stepped, u_new, g)
    st.newton &= ~st.recorded
    live = st.newton
    if live.any():
        eps = st.eps[live, None]
        with np.errstate(divide="ignore"):
            st.saved_f[live] = st.F[live] + eps * np.log(st.u[live])
            st.saved_g[live] = st.G[live] + eps * np.log(st.v[live])
        st.saved_J[live] = st.J[live]
    st.polish_err = np.where(live, g, np.inf)
    st.fresh = live & ~st.has_hessian
    st.polished = live.copy()
    st.omega[live] = 1.0  # relaxation ends with Newton
    return live


def _judge_steps(st: _State, stepped: np.ndarray, u_new: np.ndarray, g: np.ndarray) -> None:
    """Keep or undo the Newton steps of the ``stepped`` problems (see _newton_schedule).

    Updates the damping and Hessian flags in place; for undone steps restores the
    scalings, the plain row update ``u_new`` and the gradient norm ``g``.
    """
    # (saved_J is -inf for problems that took no step: no rounding there.)
    rounding = np.where(np.isfinite(st.saved_J), 1e-13 * (np.abs(st.saved_J) + st.eps), 0.0)
    # The semi-dual is evaluated on the truncated kernel, which overrates it when
    # a step starves columns (their scalings then explode): such a step is worse.
    # Off the problems' columns v = 1 and G = saved_g = 0: nothing moved there.
    moved = np.log(st.v) + (st.G - st.saved_g) / st.eps[:, None]
    starved = (np.abs(moved) > _NEWTON_STARVED).any(axis=1)
    # A lower gradient norm only vouches for a step that did not lower J beyond
    # what evaluating J can resolve near the optimum (_FLAT_J): accepting steps that
    # lower J because g fell lets the iteration cycle and, with the truncated
    # kernel, leave the basin.
    flat = st.J >= st.saved_J - _FLAT_J * (np.abs(st.saved_J) + st.eps)
    # A step that left J within rounding must lower g to count: on a singular
    # Hessian (separated clusters) the undamped step can be empty, and keeping it
    # would repeat it forever; refusing it raises the damping, which moves on.
    keep = (st.J > st.saved_J + rounding) | ((g < st.polish_err) & flat)
    worse = stepped & (~keep | starved)
    if worse.any():
        j = np.flatnonzero(worse)
        eps = st.eps[j, None]
        st.u[j] = np.where(st.row_ok[j], np.exp((st.saved_f[j] - st.F[j]) / eps), 1.0)
        st.v[j] = np.where(st.col_ok[j], np.exp((st.saved_g[j] - st.G[j]) / eps), 1.0)
        st.Kv[j] = kern.kernel_times(st.K[j], st.v[j])
        u_new[j] = np.where(st.row_ok[j], st.a[j] / np.maximum(st.Kv[j], kern._TINY), 1.0)
        g[j], st.J[j] = st.polish_err[j], st.saved_J[j]
        st.lam[j] = np.where(st.fresh[j], np.maximum(10.0 * st.lam[j], _LAM_MIN), st.lam[j])
        st.has_hessian[j] = False
        gave_up = worse & (st.lam > _LAM_MAX)
        st.newton &= ~gave_up
        st.cooldown[gave_up] = _NEWTON_COOLDOWN
        st.cooling = st.cooling or bool(gave_up.any())
        st.lam[gave_up] = 0.0
    better = stepped & ~worse
    st.lam[better] = np.where(st.lam[better] > _LAM_MIN, 0.1 * st.lam[better], 0.0)
    st.has_hessian &= ~(better & (g > _CHORD_GAIN * st.polish_err))


def _hessian(K, u, v, Kv, b, row_ok, col_ok) -> tuple[np.ndarray, np.ndarray]:
    """Hessian of the semi-dual in the row potentials and its diagonal scale.

    With the columns exact (``v = b / K^T u``), the row marginals are
    ``r = u * (K v)`` and the Hessian, in units of ``1/eps``, is
    ``M = diag(r) - P diag(1/b) P^T`` (symmetric positive semi-definite), whose
    null vector 1 is removed by adding a rank-one coupling of the rows (the
    Newton right-hand side sums to zero, so the step is unchanged).

    Returns
    -------
    M : (B, n, n)
    r : (B, n)
        The row marginals, the scale of the Levenberg-Marquardt damping.
    """
    r = u * Kv
    # Q = P diag(b)^-1/2. The Gram product must be float64: at small reg the
    # diagonal of M is a small difference of nearly equal numbers.
    s = np.where(col_ok, v / np.sqrt(np.where(col_ok, b, 1.0)), 0.0)
    Q = K * s[:, None, :]
    M = np.matmul(Q, np.swapaxes(Q, 1, 2))
    M *= -(u[:, :, None] * u[:, None, :])
    idx = np.arange(M.shape[1])
    r_ok = np.where(row_ok, r, 1.0)
    M[:, idx, idx] += r_ok
    M += (np.where(row_ok, r, 0.0).mean(axis=1))[:, None, None] * (
        row_ok[:, :, None] & row_ok[:, None, :]
    )
    return M, r_ok


def _newton_step(st: _State, sel: Any) -> np.ndarray:
    """New row scalings ``u exp((M + lam diag(r))^-1 (a - r))`` of the selected problems."""
    need = st.fresh[sel]
    if need.any():
        which = np.flatnonzero(sel)[need] if not isinstance(sel, slice) else np.flatnonzero(need)
        st.hess[which], st.hess_r[which] = _hessian(
            st.K[which],
            st.u[which],
            st.v[which],
            st.Kv[which],
            st.b[which],
            st.row_ok[which],
            st.col_ok[which],
        )
        st.has_hessian[which] = True
    u, row_ok = st.u[sel], st.row_ok[sel]
    rhs = np.where(row_ok, st.a[sel] - u * st.Kv[sel], 0.0)
    A = st.hess[sel].copy()
    idx = np.arange(A.shape[1])
    A[:, idx, idx] += st.lam[sel, None] * st.hess_r[sel]
    try:
        d = np.linalg.solve(A, rhs[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        # Separated clusters make M block-diagonal with one null direction per
        # block; the least-squares solution takes no step along them.
        d = np.stack(
            [np.linalg.lstsq(Ak, rk, rcond=1e-12)[0] for Ak, rk in zip(A, rhs, strict=True)]
        )
    # A near-singular system may give non-finite steps: no step (then more damping).
    d[~np.isfinite(d)] = 0.0
    np.clip(d, -_ABSORB_LOG, _ABSORB_LOG, out=d)
    return np.where(row_ok, u * np.exp(d), 1.0)


def _relaxed(x: np.ndarray, ratio: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Over-relaxed update ``x^(1-w) x_new^w = x (x_new / x)^w`` from ``ratio = x_new / x``.

    Plain Sinkhorn where ``w == 1``; a ratio of one (padding) leaves ``x`` unchanged.
    """
    return x * ratio ** omega[:, None]


def _norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of every row of ``x`` (B, k) -> (B,)."""
    return np.sqrt(np.einsum("bk,bk->b", x, x))


def _adapt_omega(
    omega: np.ndarray, err_then: np.ndarray, err_now: np.ndarray, window: int
) -> np.ndarray:
    """Adapt the over-relaxation of each problem from its last 10 iterations.

    The observed linear rate ``rho`` of the marginal error under relaxation ``w``
    gives, through Young's relation for two-block SOR,
    ``theta = (rho + w - 1)^2 / (rho w^2)``, the rate of plain Sinkhorn; the
    optimal relaxation for it is ``2 / (1 + sqrt(1 - theta))``. ``w`` only grows
    this way (capped at 1.9); an error that grew over the window halves ``w - 1``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (err_now / err_then) ** (1.0 / window)
    omega = omega.copy()
    grew = ~(rho < 1.0)
    omega[grew] = 1.0 + 0.5 * (omega[grew] - 1.0)
    ok = ~grew & (rho > 0.0)
    r, w = rho[ok], omega[ok]
    theta = np.clip((r + w - 1.0) ** 2 / (r * w * w), 0.0, 1.0 - 1e-9)
    omega[ok] = np.minimum(np.maximum(w, 2.0 / (1.0 + np.sqrt(1.0 - theta))), _OMEGA_MAX)
    return omega


def _record(finished, st: _State, out, n_iter, sizes, tol) -> None:
    """Store the outcome of the problems that just finished (in place of st).

    Plans, values, marginals and potentials are computed for all of them at once on
    the padded arrays; the reported error is measured on the stored plan itself.
    """
    J = np.flatnonzero(finished)
    # One problem: a slice, so that the kernel and cost are views, not copies.
    sel = slice(J[0], J[0] + 1) if len(J) == 1 else J
    P = kern.plan_from_scalings(st.K[sel], st.u[sel], st.v[sel])
    values = np.einsum("bij,bij->b", P, st.C[sel])
    rows, cols = P.sum(axis=2), P.sum(axis=1)
    eps = st.eps[J, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = st.F[J] + eps * np.log(st.u[J]) - eps * np.log(st.a[J])
        g = st.G[J] + eps * np.log(st.v[J]) - eps * np.log(st.b[J])
    ok_r, ok_c = st.row_ok[J], st.col_ok[J]
    with np.errstate(invalid="ignore"):  # 0 * -inf on padding and zero weights
        dual = np.where(ok_r, rows * f, 0.0).sum(axis=1)
        dual += np.where(ok_c, cols * g, 0.0).sum(axis=1)
    objectives = dual + eps[:, 0] * (1.0 - P.sum(axis=(1, 2)))
    errors = np.maximum(
        np.linalg.norm(rows - st.a[J], axis=1), np.linalg.norm(cols - st.b[J], axis=1)
    )
    for i, j in enumerate(J):
        k = st.alive[j]
        n_k, m_k = sizes[k]
        s = _Solved()
        # A copy unless it is the whole array: a view would keep the batch alive.
        whole = len(J) == 1 and P.shape[1:] == (n_k, m_k)
        s.plan = P[i] if whole else P[i, :n_k, :m_k].copy()
        fi, gi = f[i, :n_k].copy(), g[i, :m_k].copy()
        # Zero-weight points: report the soft c-transform of the other potential.
        r_ok, c_ok = ok_r[i, :n_k], ok_c[i, :m_k]
        if not (r_ok.all() and c_ok.all()):
            Cj, ej = st.C[j, :n_k, :m_k], float(eps[i, 0])
            aj, bj = st.a[j, :n_k], st.b[j, :m_k]
            if not r_ok.all():
                fi[~r_ok] = _ctransform(Cj[~r_ok], gi, bj, ej)
            if not c_ok.all():
                gi[~c_ok] = _ctransform(Cj[:, ~c_ok].T, fi, aj, ej)
        s.value, s.objective = float(values[i]), float(objectives[i])
        s.f, s.g = fi, gi
        s.n_iter = int(n_iter)
        s.error = float(errors[i])
        s.converged = s.error <= tol
        out[k] = s
    st.recorded[J] = True


def _ctransform(C_rows: np.ndarray, g: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    """Soft c-transform ``-eps log sum_j b_j exp((g_j - C_ij)/eps)`` over ``b > 0``."""
    ok = b > 0
    z = (g[ok][None, :] - C_rows[:, ok]) / eps + np.log(b[ok])[None, :]
    zmax = z.max(axis=1, keepdims=True)
    return -eps * (zmax[:, 0] + np.log(np.exp(z - zmax).sum(axis=1)))


def _warn_unconverged(n_bad: int, n_total: int, max_iter: int, tol: float, worst: float) -> None:
    warnings.warn(
        f"Sinkhorn did not converge for {n_bad} of {n_total} problem(s) within "
        f"max_iter={max_iter} (marginal error {worst:.3g} > tol={tol:g}); raise max_iter, "
        "loosen tol or increase reg. The results are flagged converged=False.",
        ConvergenceWarning,
        stacklevel=3,
    )


def _finish(solved: _Solved, like: Any, C_orig: Any) -> SinkhornResult:
    plan = from_float64(solved.plan, like)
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
    )


def sinkhorn(
    a: Any,
    b: Any,
    C: Any,
    *,
    reg: float,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    eps_scaling: bool | None = None,
    overrelax: bool = True,
    init_f: Any = None,
) -> SinkhornResult:
    r"""Solve one entropic optimal transport problem on a cost matrix.

    Parameters
    ----------
    a : None or array_like, shape (n,)
        Weights of the rows (the expert samples); nonnegative, summing to 1.
        None means uniform.
    b : None or array_like, shape (m,)
        Weights of the columns (the learner samples). None means uniform.
    C : numpy.ndarray or torch.Tensor, shape (n, m)
        Cost matrix. Computation runs in float64 on the CPU whatever its dtype;
        the result is returned in ``C``'s type, dtype and device.
    reg : float
        Entropic regularisation :math:`\varepsilon > 0` in POT's convention
        (kernel :math:`\exp(-C/\varepsilon)`).
    max_iter : int, default 100000
        Cap on Sinkhorn iterations (all epsilon-scaling stages together).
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

    Returns
    -------
    SinkhornResult
        ``value`` (:math:`\langle P, C\rangle`), ``objective``, ``plan`` (n, m),
        potentials ``f`` (n,) and ``g`` (m,), ``n_iter``, ``converged``, ``error``.
        With a torch ``C`` that requires grad, ``value`` and ``objective`` carry the
        envelope gradient (``P`` held fixed).

    Warns
    -----
    ConvergenceWarning
        When ``max_iter`` is reached before ``tol``; ``converged`` is then False.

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
    backend_of(a, b, C)
    reg = check_reg(reg)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_tol(tol)
    C = check_cost_matrix(C, "C")
    C64 = to_float64(C)
    n, m = C64.shape
    a64 = check_weights(a, n, "a")
    b64 = check_weights(b, m, "b")
    f0 = None if init_f is None else check_vector(init_f, n, "init_f")
    (solved,) = _solve([C64], [a64], [b64], reg, max_iter, tol, eps_scaling, overrelax, [f0])
    if not solved.converged:
        _warn_unconverged(1, 1, max_iter, tol, solved.error)
    return _finish(solved, C, C)


def sinkhorn_batch(
    costs: Any,
    *,
    reg: float,
    a: Any = None,
    b: Any = None,
    max_iter: int = 100_000,
    tol: float = 1e-9,
    eps_scaling: bool | None = None,
    overrelax: bool = True,
    init_f: Any = None,
) -> SinkhornBatchResult:
    r"""Solve many entropic optimal transport problems of different sizes at once.

    The problems are padded into a few dense chunks and iterated together; each
    problem leaves its chunk as soon as it has converged. The result for every
    problem equals that of :func:`sinkhorn` on it alone (to the tolerance).

    Parameters
    ----------
    costs : sequence of B arrays, shapes (n_k, m_k)
        Cost matrices, all numpy or all torch.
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

    Returns
    -------
    SinkhornBatchResult
        ``values`` (B,), ``objectives`` (B,), ``plans`` (B arrays (n_k, m_k)),
        ``f``, ``g``, ``n_iter`` (B,), ``converged`` (B,), ``errors`` (B,).
        ``values`` and ``objectives`` are numpy arrays of the first cost's dtype,
        or torch tensors (carrying the envelope gradient where the costs do).

    Warns
    -----
    ConvergenceWarning
        When some problem reaches ``max_iter`` before ``tol``.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> costs = [rng.random((3, 5)), rng.random((4, 2))]
    >>> res = sinkhorn_batch(costs, reg=0.1)
    >>> res.values.shape, [p.shape for p in res.plans], bool(res.converged.all())
    ((2,), [(3, 5), (4, 2)], True)
    """
    costs = check_sequence(costs, "costs")
    backend_of(*costs)
    reg = check_reg(reg)
    max_iter = check_int(max_iter, "max_iter", 1)
    tol = check_tol(tol)
    B = len(costs)
    a_seq = [None] * B if a is None else check_sequence(a, "a")
    b_seq = [None] * B if b is None else check_sequence(b, "b")
    if len(a_seq) != B or len(b_seq) != B:
        raise ValueError(
            f"a and b must hold one weight vector per cost matrix ({B}), "
            f"got {len(a_seq)} and {len(b_seq)}"
        )
    costs = [check_cost_matrix(c, f"costs[{k}]") for k, c in enumerate(costs)]
    C64 = [to_float64(c) for c in costs]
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
    solved = _solve(C64, a64, b64, reg, max_iter, tol, eps_scaling, overrelax, f0)
    n_bad = sum(not s.converged for s in solved)
    if n_bad:
        _warn_unconverged(n_bad, B, max_iter, tol, max(s.error for s in solved))
    results = [_finish(s, c, c) for s, c in zip(solved, costs, strict=True)]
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
    )
