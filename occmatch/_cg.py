"""Preconditioned conjugate gradients for the Newton systems of both solvers' polish.

The semi-dual's Hessian in one side's potentials is ``diag(r) - W`` (``r`` that side's
marginal, ``W = P diag(1/c) P^T`` with ``c`` the other side's), applied without forming
it: the bounded path's polish applies ``W`` blockwise (one pass a product), the dense
path's beyond :data:`occmatch._state.NEWTON_MAX_SIDE` rows by two products with its
kernel. Works on numpy arrays and torch tensors alike.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PRECOND_FLOOR", "cg"]

#: A diagonal preconditioner, the Hessian's diagonal ``r_i - W_ii``, is at least this
#: times ``r_i`` (the diagonal is a difference of nearly equal numbers).
PRECOND_FLOOR = 1e-3


def cg(product, r, grad, precond, target, max_passes):
    """Preconditioned conjugate gradients for ``(diag(r) - M) x = grad``, residual smoothed.

    ``product(p)`` gives ``M p`` (one pass), ``precond`` the positive diagonal of the
    preconditioner or a function applying its inverse. The iterates are smoothed
    so that the residual's L2 norm never grows (minimal residual smoothing: each
    smoothed iterate is the point of least residual on the segment from the last
    one to the new CG iterate); CG's own residual can grow for a while on an
    ill-conditioned Hessian. Stops when the smoothed residual's L2 norm is at most
    ``target``, after ``max_passes`` products, or at a direction of no curvature
    (the null vector of the semi-dual's Hessian, or rounding). Returns ``(y,
    residual norm, passes)``.
    """
    inverse = precond if callable(precond) else (lambda v: v / precond)
    x = grad * 0.0
    res = grad
    y, s = x, res
    s_norm = float((s * s).sum()) ** 0.5
    z = inverse(res)
    p = z
    rz = float((res * z).sum())
    passes = 0
    while passes < max_passes and s_norm > target:
        Ap = r * p - product(p)
        passes += 1
        pAp = float((p * Ap).sum())
        if not (pAp > 0.0 and np.isfinite(pAp)):
            break
        alpha = rz / pAp
        x = x + alpha * p
        res = res - alpha * Ap
        u = res - s
        uu = float((u * u).sum())
        if uu > 0.0:
            theta = -float((s * u).sum()) / uu
            y = y + theta * (x - y)
            s = s + theta * u
            s_norm = float((s * s).sum()) ** 0.5
        z = inverse(res)
        rz_new = float((res * z).sum())
        p = z + (rz_new / rz) * p
        rz = rz_new
    return y, s_norm, passes
