"""Kernel operations of the Sinkhorn solver, kept in one place.

The solver works on a batch of padded problems: costs ``C`` of shape (B, n, m),
a validity mask for each entry, and absorbed potentials ``F`` (B, n) and ``G``
(B, m) in cost units. The stabilised kernel is

    K_ij = exp((F_i + G_j - C_ij) / eps)        (0 outside the mask),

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
#: A column or row sum below this is treated as zero (guards divisions).
_TINY = 1e-300


def stabilised_kernel(
    C: np.ndarray, mask: np.ndarray, F: np.ndarray, G: np.ndarray, eps: np.ndarray
) -> np.ndarray:
    """Return ``exp((F_i + G_j - C_ij) / eps)`` (B, n, m), zero off the mask.

    ``eps`` has shape (B,), one regularisation per problem.
    """
    z = F[:, :, None] + G[:, None, :]
    z -= C
    z /= eps[:, None, None]
    z[~mask] = -np.inf
    z[z < -_EXP_FLOOR] = -np.inf
    np.exp(z, out=z)
    return z


def kernel_times(K: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``K @ v`` for a batch: (B, n, m), (B, m) -> (B, n)."""
    return np.matmul(K, v[:, :, None])[:, :, 0]


def kernel_t_times(K: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Return ``K^T @ u`` for a batch: (B, n, m), (B, n) -> (B, m)."""
    return np.matmul(u[:, None, :], K)[:, 0, :]


def plan_from_scalings(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return the plans ``u_i K_ij v_j`` (B, n, m)."""
    return u[:, :, None] * K * v[:, None, :]


def initial_potentials(C: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Potentials with ``F_i + G_j <= C_ij`` and equality in every row and column.

    ``F_i = min_j C_ij`` and ``G_j = min_i (C_ij - F_i)``: the kernel built from
    them has entries in (0, 1] with a 1 in every valid row and column, so no row
    or column underflows to zero however large the costs are.
    """
    big = np.where(mask, C, np.inf)
    F = big.min(axis=2)
    F[~np.isfinite(F)] = 0.0
    G = (big - F[:, :, None]).min(axis=1)
    G[~np.isfinite(G)] = 0.0
    return F, G
