"""Kernel operations of the Sinkhorn solver, kept in one place.

The solver works on a batch of padded problems: kernels of shape (B, n, m),
zero on padding and on the rows and columns of zero-weight points, built from
each problem's cost ``C`` and absorbed potentials ``F`` (n,) and ``G`` (m,) in
cost units. The stabilised kernel is

    K_ij = exp((F_i + G_j - C_ij) / eps),

so that the plan is ``u_i K_ij v_j`` with scalings ``u`` and ``v`` that stay near
one; whenever they drift too far they are absorbed into ``F`` and ``G`` and the
kernel is rebuilt. Entries whose exponent is below ``-_EXP_FLOOR`` are set to
exactly zero: they are below float64's normal range, where arithmetic on
denormals is slow and contributes nothing (relative 1e-304).

Everything here is numpy float64. A GPU or blocked (memory-bounded) backend
replaces these functions, not the solver loop.
"""

from __future__ import annotations

import numpy as np

_EXP_FLOOR = 700.0
_FLOOR = float(np.exp(-_EXP_FLOOR))
#: A column or row sum below this is treated as zero (guards divisions).
_TINY = 1e-300
#: Scalings whose log exceeds this are absorbed into the potentials (and a Newton
#: step moves a log-scaling by at most this).
ABSORB_LOG = 50.0


def stabilised_kernels(
    C: np.ndarray,
    F: np.ndarray,
    G: np.ndarray,
    eps: np.ndarray,
    row_ok: np.ndarray,
    col_ok: np.ndarray,
    *,
    masked: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Return padded problems' kernels ``exp((F_i + G_j - C_ij) / eps)`` (B, n, m).

    ``C`` (B, n, m) holds each problem's cost, ``F`` (B, n) and ``G`` (B, m) its
    potentials, ``eps`` (B,) its regularisation. Padding and the rows and columns of
    zero-weight points (``row_ok``/``col_ok`` False) are exactly 0: by masking, or,
    with ``masked=False``, because the cost there is so large (the solver pads with
    ``1e300``, and ``F``, ``G`` are 0 there) that the exponent is below the floor.
    Also returns how many entries of each problem fell below the floor (B,), padding
    included.
    """
    z = F[:, :, None] + G[:, None, :]
    z -= C
    # Only the padding cost (1e300) over a tiny eps overflows: F = G = 0 there, so
    # the product is -inf, below the floor like any entry under -_EXP_FLOOR, and its
    # kernel entry is exactly 0. Real entries cannot overflow: F + G - C is of the
    # order of the cost (and at most a few eps above 0), and the public functions
    # refuse a reg below 1e-12 of the cost's magnitude.
    with np.errstate(over="ignore"):
        z *= (1.0 / eps)[:, None, None]
    low = z < -_EXP_FLOOR
    z[low] = -np.inf
    n_low = low.sum(axis=(1, 2))
    if masked and not row_ok.all():
        z[~row_ok] = -np.inf
    if masked and not col_ok.all():
        z[np.broadcast_to(~col_ok[:, None, :], z.shape)] = -np.inf
    np.exp(z, out=z)
    return z, n_low


def rescale_kernel(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> bool:
    """Absorb scalings into one problem's kernel in place: ``K_ij <- u_i K_ij v_j``.

    ``K`` (n, m), ``u`` (n,), ``v`` (m,) positive (1 on padding). Entries that fall
    below ``exp(-_EXP_FLOOR)`` become exactly zero, as in :func:`stabilised_kernels`;
    returns whether any nonzero entry did (a rescaled kernel cannot bring it back).
    """
    K *= u[:, None]
    K *= v[None, :]
    if u.min() * v.min() >= 1.0:
        return False
    low = K < _FLOOR
    if not low.any():
        return False
    dropped = bool(K[low].any())
    K[low] = 0.0
    return dropped


def kernel_times(K: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``K @ v`` for a batch: (B, n, m), (B, m) -> (B, n)."""
    return np.matmul(K, v[:, :, None])[:, :, 0]


def kernel_t_times(K: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Return ``K^T @ u`` for a batch: (B, n, m), (B, n) -> (B, m)."""
    return np.matmul(u[:, None, :], K)[:, 0, :]


def plan_from_scalings(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return the plans ``u_i K_ij v_j`` (B, n, m), with no temporary beyond the result."""
    P = K * u[:, :, None]
    P *= v[:, None, :]
    return P


def initial_potentials(
    Cm: np.ndarray,
    row_ok: np.ndarray,
    col_ok: np.ndarray,
    *,
    F0: np.ndarray | None = None,
    G0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Potentials with ``F_i + G_j <= C_ij`` and equality in every row and column.

    ``Cm`` (B, n, m) holds the problems' costs, with every entry off their
    positive-weight points (``row_ok`` (B, n), ``col_ok`` (B, m)) far above the real
    ones (``inf``, or the solver's padding cost), so that minima ignore it. From
    column potentials ``G0`` (B, m; default 0): ``F_i = min_j (C_ij - G0_j)``, then
    ``G_j = min_i (C_ij - F_i)``; from row potentials ``F0`` (B, n) the same the
    other way round. Both are 0 off the problems' points. The kernel built from them
    has entries in (0, 1] with a 1 in every row and column, so no row or column
    underflows to zero however large the costs are or however poor the start.
    """
    if F0 is not None:
        buf = Cm - F0[:, :, None]
        G = np.where(col_ok, buf.min(axis=1), 0.0)
        F = np.where(row_ok, np.subtract(Cm, G[:, None, :], out=buf).min(axis=2), 0.0)
        return F, G
    F = np.where(row_ok, (Cm if G0 is None else Cm - G0[:, None, :]).min(axis=2), 0.0)
    G = np.where(col_ok, (Cm - F[:, :, None]).min(axis=1), 0.0)
    return F, G
