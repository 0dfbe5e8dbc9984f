r"""Newton polish of the Sinkhorn iteration: damped Newton steps on the row potentials.

Once a problem's marginal error is small (``NEWTON_START / sqrt(n)``), the
iteration enters Newton mode for it: after each plain column update (which makes
the column marginals exact), the row potentials take a Newton step on the
semi-dual objective

.. math::

    J(F) = \sum_i a_i F_i + \sum_j b_j \Big(G_j + \varepsilon
           \log \frac{b_j}{(K^\top u)_j}\Big),

concave in the row potentials and maximised by the optimal plan, whose gradient
is ``a - r`` (``r`` the row marginals) and whose Hessian ``M / eps`` is formed by
:func:`hessian`. Steps are Levenberg-Marquardt damped, kept only if they raise
``J`` (:func:`judge_steps`), and the Hessian is reused while it keeps paying off
(a chord method). Newton converges quadratically where Sinkhorn is linear with a
rate close to one at small ``reg``; one Hessian costs about ``n`` Sinkhorn
iterations (``n^2 m``), so it is formed only while the smaller side of a chunk has
at most ``NEWTON_MAX_SIDE`` points. Beyond that the Newton system is solved by
preconditioned conjugate gradients (:func:`occmatch._cg.cg`) on Hessian-vector
products, each two products with the kernel (the cost of one Sinkhorn iteration),
to a forcing tolerance ``min(CG_FORCING, sqrt(g))`` times the gradient norm ``g``
(an inexact Newton method), with the Hessian's diagonal as preconditioner.

The functions here read and update the iteration state
(:class:`occmatch._state.State`) in place; the iteration calls
:func:`enter` once per iteration and :func:`polish` after the column update.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from occmatch import _kernels as kern
from occmatch._cg import PRECOND_FLOOR, cg
from occmatch._state import NEWTON_MAX_SIDE

if TYPE_CHECKING:
    from occmatch._state import State

#: Newton polishing starts when the marginal error falls below this (times 1/sqrt(n)).
NEWTON_START = 3e-2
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
#: Plain iterations after Newton gave up.
_NEWTON_COOLDOWN = 10
#: Newton mode is entered only by a problem that plain iterations, at the rate of its
#: last one, would not finish within this many more (a Hessian costs several of them) ...
NEWTON_MIN_REMAINING = 20.0
#: ... unless that rate is above this: a slow or stalling iteration (one held just above
#: the tolerance by rounding, say) always gets the polish.
NEWTON_FAST_RATE = 0.8
#: Problems whose padded kernel has at most this many entries form their Hessians'
#: Gram products in one batched product (:func:`hessian`).
_BATCHED_GRAM_ENTRIES = 2**14
#: Beyond NEWTON_MAX_SIDE rows: conjugate gradients to at most this times the gradient
#: norm (or its square root, where smaller), ...
CG_FORCING = 0.1
#: ... and at most this many Hessian-vector products a Newton step.
CG_PRODUCTS = 200
#: Step lengths (halved from 1) tried along a conjugate-gradient Newton step at most.
_BACKTRACK_TRIALS = 4


def enter(st: State, err: np.ndarray, n: int, tol: float) -> bool:
    """Put the problems whose marginal error ``err`` is small into Newton mode.

    ``n`` is the chunk's number of rows, ``tol`` the solve's tolerance. A problem
    enters once its error is below ``NEWTON_START / sqrt(n)`` and plain iterations at
    the rate of its last one (``err`` over the previous error, the last entry of
    ``st.stage.history`` before ``err``) would need more than ``NEWTON_MIN_REMAINING`` more
    to reach ``tol``, or its rate is above ``NEWTON_FAST_RATE`` (plain iterations
    that slow may never reach ``tol``); a problem with no previous error waits an
    iteration. Problems cooling down after Newton gave up on them wait out their
    cooldown first. Returns whether any problem is in Newton mode; if so,
    ``st.polish.J`` is set to the semi-dual of this iteration (the step acceptance of
    :func:`schedule` reads it).
    """
    entry = err <= NEWTON_START / np.sqrt(n)
    if entry.any() and not st.polish.newton.all():
        if len(st.stage.history) < 2:
            entry[:] = False
        else:
            rate = err / np.maximum(st.stage.history[-2], np.finfo(float).tiny)
            with np.errstate(divide="ignore", invalid="ignore"):
                # (rate >= 1: no progress, Newton is due; err <= tol: none needed)
                remaining = np.where(
                    rate < 1, np.log(tol / np.maximum(err, tol)) / np.log(rate), np.inf
                )
            entry &= (remaining > NEWTON_MIN_REMAINING) | (rate > NEWTON_FAST_RATE)
    if st.polish.cooling:
        entry &= st.polish.cooldown == 0
        st.polish.cooldown = np.maximum(st.polish.cooldown - 1, 0)
        st.polish.cooling = bool(st.polish.cooldown.any())
    st.polish.newton |= entry
    any_newton = bool(st.polish.newton.any())
    if any_newton:
        # (only problems in Newton mode read their J)
        if st.polish.newton.all():
            st.polish.J = semi_dual(st)
        else:
            idx = np.flatnonzero(st.polish.newton)
            st.polish.J = np.full(len(err), -np.inf)
            st.polish.J[idx] = semi_dual(st, idx)
    return any_newton


def polish(st: State, u_new: np.ndarray, g: np.ndarray, tol: float) -> None:
    """Replace the plain row update ``u_new`` by a Newton step where one is due.

    ``g`` is the row error (the semi-dual's gradient norm) after the column update,
    ``tol`` the solve's tolerance (conjugate gradients need not go below a tenth of it).
    """
    due = schedule(st, u_new, g)
    if due.any():
        sel = slice(None) if due.all() else due
        if st.problem.a.shape[1] > NEWTON_MAX_SIDE:
            u_new[sel] = newton_cg_step(st, np.flatnonzero(due), tol)
        else:
            u_new[sel] = newton_step(st, sel)


def semi_dual(st: State, sel: Any = slice(None)) -> np.ndarray:
    """Semi-dual objective of the problems ``sel`` at the current row scalings, columns exact.

    ``J = sum_i a_i (F_i + eps log u_i) + sum_j b_j (G_j + eps log(b_j / (K^T u)_j))``,
    concave in the row potentials and maximised by the optimal plan. Uses
    ``st.duals.KTu``, the column sums of the current iteration.
    """
    # a, b are 0 off the problems' points, where u, v are 1, F, G are 0 and K^T u is
    # floored at TINY: every term there is exactly 0.
    a, b, eps = st.problem.a[sel], st.problem.b[sel], st.problem.eps[sel]
    rows = np.einsum("bi,bi->b", a, st.duals.F[sel] + eps[:, None] * np.log(st.duals.u[sel]))
    cols = np.einsum("bj,bj->b", b, st.duals.G[sel])
    cols += eps * (st.problem.b_log_b[sel] - np.einsum("bj,bj->b", b, np.log(st.duals.KTu[sel])))
    return rows + cols


def schedule(st: State, u_new: np.ndarray, g: np.ndarray) -> np.ndarray:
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
    stepped = st.polish.newton & st.polish.polished
    if stepped.any():
        judge_steps(st, stepped, u_new, g)
    st.polish.newton &= ~st.stage.recorded
    live = st.polish.newton
    if live.any():
        eps = st.problem.eps[live, None]
        with np.errstate(divide="ignore"):
            st.polish.saved_f[live] = st.duals.F[live] + eps * np.log(st.duals.u[live])
            st.polish.saved_g[live] = st.duals.G[live] + eps * np.log(st.duals.v[live])
        st.polish.saved_J[live] = st.polish.J[live]
    st.polish.polish_err = np.where(live, g, np.inf)
    st.polish.fresh = live & ~st.polish.has_hessian
    st.polish.polished = live.copy()
    st.stage.omega[live] = 1.0  # relaxation ends with Newton
    return live


def judge_steps(st: State, stepped: np.ndarray, u_new: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Keep or undo the Newton steps of the ``stepped`` problems (see schedule).

    Updates the damping and Hessian flags in place; for undone steps restores the
    scalings, the plain row update ``u_new`` and the gradient norm ``g``.

    Returns
    -------
    numpy.ndarray of bool, shape (len(stepped),)
        The problems whose step was undone (their scalings restored).
    """
    # (saved_J is -inf for problems that took no step: no rounding there.)
    rounding = np.where(
        np.isfinite(st.polish.saved_J), 1e-13 * (np.abs(st.polish.saved_J) + st.problem.eps), 0.0
    )
    # The semi-dual is evaluated on the truncated kernel, which overrates it when
    # a step starves columns (their scalings then explode): such a step is worse.
    # Off the problems' columns v = 1 and G = saved_g = 0: nothing moved there.
    js = slice(None) if stepped.all() else np.flatnonzero(stepped)
    moved = (
        np.log(st.duals.v[js]) + (st.duals.G[js] - st.polish.saved_g[js]) / st.problem.eps[js, None]
    )
    starved = np.zeros(len(stepped), dtype=bool)
    starved[js] = (np.abs(moved) > _NEWTON_STARVED).any(axis=1)
    # A lower gradient norm only vouches for a step that did not lower J beyond
    # what evaluating J can resolve near the optimum (_FLAT_J): accepting steps that
    # lower J because g fell lets the iteration cycle and, with the truncated
    # kernel, leave the basin.
    flat = st.polish.J >= st.polish.saved_J - _FLAT_J * (np.abs(st.polish.saved_J) + st.problem.eps)
    # A step that left J within rounding must lower g to count: on a singular
    # Hessian (separated clusters) the undamped step can be empty, and keeping it
    # would repeat it forever; refusing it raises the damping, which moves on.
    keep = (st.polish.J > st.polish.saved_J + rounding) | ((g < st.polish.polish_err) & flat)
    worse = stepped & (~keep | starved)
    if worse.any():
        j = np.flatnonzero(worse)
        eps = st.problem.eps[j, None]
        st.duals.u[j] = np.where(
            st.problem.row_ok[j], np.exp((st.polish.saved_f[j] - st.duals.F[j]) / eps), 1.0
        )
        st.duals.v[j] = np.where(
            st.problem.col_ok[j], np.exp((st.polish.saved_g[j] - st.duals.G[j]) / eps), 1.0
        )
        st.duals.Kv[j] = kern.kernel_times(st.problem.K[j], st.duals.v[j])
        u_new[j] = np.where(
            st.problem.row_ok[j], st.problem.a[j] / np.maximum(st.duals.Kv[j], kern.TINY), 1.0
        )
        g[j], st.polish.J[j] = st.polish.polish_err[j], st.polish.saved_J[j]
        st.polish.lam[j] = np.where(
            st.polish.fresh[j], np.maximum(10.0 * st.polish.lam[j], _LAM_MIN), st.polish.lam[j]
        )
        # a fresh Hessian is kept (only the damping grows); a reused one is dropped
        st.polish.has_hessian[j] = st.polish.fresh[j]
        gave_up = worse & (st.polish.lam > _LAM_MAX)
        st.polish.newton &= ~gave_up
        st.polish.cooldown[gave_up] = _NEWTON_COOLDOWN
        st.polish.cooling = st.polish.cooling or bool(gave_up.any())
        st.polish.lam[gave_up] = 0.0
    better = stepped & ~worse
    st.polish.lam[better] = np.where(
        st.polish.lam[better] > _LAM_MIN, 0.1 * st.polish.lam[better], 0.0
    )
    st.polish.has_hessian &= ~(better & (g > _CHORD_GAIN * st.polish.polish_err))
    return worse


def hessian(st: State, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hessians of the semi-dual in the row potentials of problems ``which``, and their scale.

    With the columns exact (``v = b / K^T u``), the row marginals are
    ``r = u * (K v)`` and the Hessian, in units of ``1/eps``, is
    ``M = diag(r) - P diag(1/b) P^T`` (symmetric positive semi-definite). Its
    rows sum to zero, so ``M`` is the Laplacian of the weights
    ``W = P diag(1/b) P^T``: the diagonal is formed as the sum of the row's
    off-diagonal weights, positive terms only (``r_i - W_ii`` would be a
    difference of nearly equal numbers at small reg, for a row that holds most
    of its columns' mass). The null vector 1 is removed by adding a rank-one
    coupling of the rows (the Newton right-hand side sums to zero, so the step
    is unchanged).

    Each problem's Gram product is formed on its own (a scaled copy of its kernel
    that stays in cache, and a symmetric rank-k product), so that neither the
    selected kernels nor their scaled copies are materialised for the batch;
    except for small problems (padded kernels of at most ``_BATCHED_GRAM_ENTRIES``
    entries), where the per-problem calls cost more than the products: there the
    scaled copies are formed together and multiplied in one batched product.

    Returns
    -------
    M : (k, n, n)
    r : (k, n)
        The row marginals (1 off the problems' rows), the scale of the
        Levenberg-Marquardt damping.
    """
    u, row_ok = st.duals.u[which], st.problem.row_ok[which]
    # Q = K diag(v / sqrt(b)), so that W = diag(u) Q Q^T diag(u); each problem on its
    # own rows and columns (the padding of its kernel is 0).
    s = st.duals.v[which] * st.problem.inv_sqrt_b[which]
    n = u.shape[1]
    if len(which) > 1 and n * st.problem.K.shape[2] <= _BATCHED_GRAM_ENTRIES:
        # Small problems: one batched product on the padded kernels (0 on padding).
        Q = st.problem.K[which]
        Q *= s[:, None, :]
        W = np.matmul(Q, Q.transpose(0, 2, 1))
    else:
        W = np.zeros((len(which), n, n))
        for i, j in enumerate(which):
            n_j, m_j = st.problem.sizes[st.problem.alive[j]]
            Q_j = st.workspace(n_j, m_j)
            np.multiply(st.problem.K[j, :n_j, :m_j], s[i, :m_j], out=Q_j)
            np.matmul(Q_j, Q_j.T, out=W[i, :n_j, :n_j])
    W *= u[:, :, None]
    W *= u[:, None, :]
    idx = np.arange(n)
    W[:, idx, idx] = 0.0
    M = np.negative(W, out=W)
    # The diagonal: minus the row sums of the off-diagonal part (1 on rows off the
    # problem, where M is otherwise 0).
    diag = -M.sum(axis=2)
    M[:, idx, idx] = np.where(row_ok, diag, 1.0)
    r = u * st.duals.Kv[which]
    # (r is 0 off the problems' rows, where K is)
    coupling = r.mean(axis=1)[:, None, None]
    if row_ok.all():
        M += coupling
    else:
        M += coupling * (row_ok[:, :, None] & row_ok[:, None, :])
    return M, np.where(row_ok, r, 1.0)


def newton_step(st: State, sel: Any) -> np.ndarray:
    """New row scalings ``u exp((M + lam diag(r))^-1 (a - r))`` of the selected problems."""
    need = st.polish.fresh[sel]
    if need.any():
        which = np.flatnonzero(sel)[need] if not isinstance(sel, slice) else np.flatnonzero(need)
        st.polish.hess[which], st.polish.hess_r[which] = hessian(st, which)
        st.polish.has_hessian[which] = True
    u, row_ok = st.duals.u[sel], st.problem.row_ok[sel]
    # The gradient a - r, 0 off the problems' rows (a and K v are 0 there, u is 1).
    rhs = st.problem.a[sel] - u * st.duals.Kv[sel]
    A = st.polish.hess[sel]
    lam = st.polish.lam[sel]
    if lam.any():
        A = A.copy()
        idx = np.arange(A.shape[1])
        A[:, idx, idx] += lam[:, None] * st.polish.hess_r[sel]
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
    np.maximum(d, -kern.ABSORB_LOG, out=d)
    np.minimum(d, kern.ABSORB_LOG, out=d)
    return np.where(row_ok, u * np.exp(d), 1.0)


def newton_cg_step(st: State, which: np.ndarray, tol: float) -> np.ndarray:
    """New row scalings of problems ``which`` from an inexact Newton step (no Hessian formed).

    Solves ``(M + lam diag(r)) d = a - r`` (:func:`hessian`'s system) by
    :func:`occmatch._cg.cg`, each product ``W p = u K (v^2 / b) K^T (u p)`` two products
    with the problem's kernel, to ``max(min(CG_FORCING, sqrt(g)) g, tol / 10)`` (``g``
    the gradient norm ``|a - r|`` at the step's start) or ``CG_PRODUCTS`` products; the
    preconditioner is the Hessian's diagonal ``r - u^2 (K o K)(v^2 / b)`` (plus the
    damping and coupling), at least ``PRECOND_FLOOR r``. The step's length is then
    halved until it raises the semi-dual (:func:`_backtrack`).

    Returns
    -------
    numpy.ndarray, shape (len(which), n)
        ``u exp(d)`` on each problem's rows, 1 off them.
    """
    out = np.ones((len(which), st.problem.a.shape[1]))
    for i, j in enumerate(which.tolist()):
        K, ok = st.problem.K[j], st.problem.row_ok[j]
        u, v = st.duals.u[j], st.duals.v[j]
        w = v * v * st.problem.inv_sqrt_b[j] ** 2  # v^2 / b on the columns, 0 off them
        r = u * st.duals.Kv[j]  # the row marginals (0 off the rows)
        coupling = float(r.mean())  # (as hessian's: removes the null vector 1)
        scale = 1.0 + float(st.polish.lam[j])
        diag_r = np.where(ok, scale * r, 1.0)

        def product(p, K=K, u=u, w=w, ok=ok, coupling=coupling):
            Wp = u * (K @ (w * ((u * p) @ K)))
            return Wp - np.where(ok, coupling * float(p[ok].sum()), 0.0)

        w_ii = u * u * np.einsum("ij,ij,j->i", K, K, w)
        precond = np.where(ok, np.maximum(diag_r - w_ii + coupling, PRECOND_FLOOR * r), 1.0)
        rhs = np.where(ok, st.problem.a[j] - r, 0.0)
        g_j = float(np.sqrt(rhs @ rhs))
        target = max(min(CG_FORCING, g_j**0.5) * g_j, 0.1 * tol)
        d, _, _ = cg(product, diag_r, rhs, precond, target, CG_PRODUCTS)
        d[~np.isfinite(d)] = 0.0
        np.clip(d, -kern.ABSORB_LOG, kern.ABSORB_LOG, out=d)
        out[i] = _backtrack(st, j, d)
    return out


def _backtrack(st: State, j: int, d: np.ndarray) -> np.ndarray:
    """The row scalings ``u exp(t d)`` of the first ``t`` in 1, 1/2, ... that raises J.

    The semi-dual's change along the step, in units of ``eps``, is
    ``t a.d - sum_j b_j log((K^T u_t)_j / (K^T u)_j)``: one product with the kernel a
    trial, and one for ``K^T u`` at the step's start (``st.duals.KTu`` is not that for a
    problem whose last step was just undone). Where none of ``_BACKTRACK_TRIALS``
    trials raises it, the last is returned (the step is then judged, and undone, as
    any other).
    """
    K, ok, u = st.problem.K[j], st.problem.row_ok[j], st.duals.u[j]
    a, b = st.problem.a[j], st.problem.b[j]
    cols = b > 0
    log_ktu = np.log((u @ K)[cols] + kern.TINY)
    t = 1.0
    for _ in range(_BACKTRACK_TRIALS):
        u_t = np.where(ok, u * np.exp(t * d), 1.0)
        ktu = (u_t @ K)[cols] + kern.TINY
        if float(a @ (t * d)) > float(b[cols] @ (np.log(ktu) - log_ktu)):
            break
        t *= 0.5
    return u_t
