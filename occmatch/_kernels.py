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
TINY = 1e-300
#: Scalings whose log exceeds this are absorbed into the potentials (and a Newton
#: step moves a log-scaling by at most this).
ABSORB_LOG = 50.0


def gap_kernel(T: np.ndarray, eps: float) -> int:
    """Turn ``T = C - F - G`` (n, m) into the kernel ``exp(-T / eps)``, in place.

    Entries whose exponent is below ``-_EXP_FLOOR`` (``inf`` included: masked or
    padded entries) become exactly 0; returns how many did. Where the largest gap
    is within the floor (every entry, as for a cosine cost at reg 0.01), that one
    reduction is the whole check.
    """
    # Only an infinite or padding-sized gap over a tiny eps overflows: its product
    # is -inf, below the floor like any entry under -_EXP_FLOOR, and its kernel
    # entry is exactly 0. Real entries cannot overflow: F + G - C is of the order
    # of the cost (and at most a few eps above 0), and the public functions refuse
    # a reg below 1e-12 of the cost's magnitude.
    n_low = 0
    if T.size and not T.max() <= _EXP_FLOOR * eps:
        with np.errstate(over="ignore"):
            np.multiply(T, -1.0 / eps, out=T)
        low = T < -_EXP_FLOOR
        n_low = int(np.count_nonzero(low))
        T[low] = -np.inf
    else:
        np.multiply(T, -1.0 / eps, out=T)
    np.exp(T, out=T)
    return n_low


def stabilised_kernel(
    out: np.ndarray,
    C: np.ndarray,
    F: np.ndarray,
    G: np.ndarray,
    eps: float,
    row_ok: np.ndarray,
    col_ok: np.ndarray,
) -> int:
    """Write one problem's kernel ``exp((F_i + G_j - C_ij) / eps)`` into ``out`` (n, m).

    ``C`` (n, m) is the problem's cost, ``F`` (n,) and ``G`` (m,) its potentials;
    the rows and columns of zero-weight points (``row_ok``/``col_ok`` False) are
    exactly 0. Returns how many entries fell below the floor, masked ones included.
    """
    np.subtract(C, F[:, None], out=out)
    out -= G[None, :]
    if not row_ok.all():
        out[~row_ok] = np.inf
    if not col_ok.all():
        out[:, ~col_ok] = np.inf
    return gap_kernel(out, eps)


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

    The batched form of :func:`stabilised_kernel`: ``C`` (B, n, m) holds each
    problem's cost, ``F`` (B, n) and ``G`` (B, m) its potentials, ``eps`` (B,) its
    regularisation. Padding and the rows and columns of zero-weight points
    (``row_ok``/``col_ok`` False) are exactly 0: by masking, or, with
    ``masked=False``, because the cost there is so large (a padding cost such as
    ``1e300``, with ``F``, ``G`` 0 there) that the exponent is below the floor.
    Also returns how many entries of each problem fell below the floor (B,),
    padding included.
    """
    K = np.empty(C.shape)
    n_low = np.zeros(len(C), dtype=np.int64)
    for k in range(len(C)):
        if masked:
            n_low[k] = stabilised_kernel(K[k], C[k], F[k], G[k], eps[k], row_ok[k], col_ok[k])
        else:
            np.subtract(C[k], F[k][:, None], out=K[k])
            K[k] -= G[k][None, :]
            n_low[k] = gap_kernel(K[k], eps[k])
    return K, n_low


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
    """Return one problem's plan ``u_i K_ij v_j`` (n, m), with no temporary beyond the result."""
    P = K * u[:, None]
    P *= v[None, :]
    return P


def initial_potentials(
    C: np.ndarray,
    row_ok: np.ndarray,
    col_ok: np.ndarray,
    out: np.ndarray,
    *,
    F0: np.ndarray | None = None,
    G0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One problem's potentials with ``F_i + G_j <= C_ij``, equality in every row and column.

    ``C`` (n, m) is the problem's cost, ``row_ok`` (n,) and ``col_ok`` (m,) its
    positive-weight points (the minima ignore the others). From column potentials
    ``G0`` (m,; default 0): ``F_i = min_j (C_ij - G0_j)``, then
    ``G_j = min_i (C_ij - F_i)``; from row potentials ``F0`` (n,) the same the other
    way round. Both are 0 off the problem's points. The kernel built from them has
    entries in (0, 1] with a 1 in every row and column, so no row or column
    underflows to zero however large the costs are or however poor the start.

    ``out`` (n, m) is the workspace: it is left holding the gap ``C - F - G``
    (``inf`` off the problem's points), from which :func:`gap_kernel` makes the
    kernel.
    """
    mask = not (row_ok.all() and col_ok.all())
    if mask:
        Cm = np.where(row_ok[:, None] & col_ok[None, :], C, np.inf)
    else:
        Cm = C
    if F0 is not None:
        np.subtract(Cm, F0[:, None], out=out)
        G = np.where(col_ok, out.min(axis=0), 0.0)
        np.subtract(Cm, G[None, :], out=out)
        F = np.where(row_ok, out.min(axis=1), 0.0)
        out -= F[:, None]
    else:
        if G0 is not None:
            np.subtract(Cm, G0[None, :], out=out)
        F = np.where(row_ok, (Cm if G0 is None else out).min(axis=1), 0.0)
        np.subtract(Cm, F[:, None], out=out)
        G = np.where(col_ok, out.min(axis=0), 0.0)
        out -= G[None, :]
    return F, G


def initial_kernels(
    K: np.ndarray,
    costs: list[np.ndarray],
    row_ok: np.ndarray,
    col_ok: np.ndarray,
    init: list,
    eps: float,
    block_entries: int = 2**18,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first kernels of a chunk of small problems, all together, in ``K`` (B, n, m).

    The batched form of :func:`initial_potentials` then :func:`gap_kernel` per problem,
    with the same arithmetic: the costs are copied into ``K`` padded with ``inf``
    (``inf`` also on the entries of zero-weight points), the hard c-transforms are
    taken over blocks of problems of about ``block_entries`` entries (which stay in
    cache), and the gaps become kernels in place, 0 on padding. ``init`` holds per
    problem None or ``(side, X)`` as :func:`occmatch._iteration.solve_chunk` takes
    it. Returns the potentials ``F`` (B, n) and ``G`` (B, m), 0 off the problems'
    points, and the number of each problem's own entries below the floor (B,).
    """
    B, n, m = K.shape
    sizes = np.array([c.shape for c in costs]).reshape(B, 2)
    K.fill(np.inf)
    for k, c in enumerate(costs):
        K[k, : c.shape[0], : c.shape[1]] = c
    partial = (row_ok.sum(axis=1) < sizes[:, 0]) | (col_ok.sum(axis=1) < sizes[:, 1])
    for k in np.flatnonzero(partial):
        K[k][~(row_ok[k][:, None] & col_ok[k][None, :])] = np.inf
    F, G = np.zeros((B, n)), np.zeros((B, m))
    from_rows = np.array([x is not None and x[0] == "rows" for x in init], dtype=bool)
    X_rows, X_cols = np.zeros((B, n)), np.zeros((B, m))
    for k, x in enumerate(init):
        if x is not None:
            (X_rows if x[0] == "rows" else X_cols)[k, : len(x[1])] = x[1]
    warm_cols = np.array([x is not None and x[0] != "rows" for x in init], dtype=bool)
    step = max(1, block_entries // max(1, n * m))
    for lo in range(0, B, step):
        hi = min(B, lo + step)
        for rows_mode in (False, True):
            idx = np.flatnonzero(from_rows[lo:hi] == rows_mode) + lo
            if not idx.size:
                continue
            whole = idx.size == hi - lo
            T = K[lo:hi] if whole else K[idx]
            r_ok, c_ok = row_ok[idx], col_ok[idx]
            if rows_mode:
                tmp = T - X_rows[idx][:, :, None]
                g = np.where(c_ok, tmp.min(axis=1), 0.0)
                T -= g[:, None, :]
                f = np.where(r_ok, T.min(axis=2), 0.0)
                T -= f[:, :, None]
            else:
                if warm_cols[idx].any():
                    tmp = T - X_cols[idx][:, None, :]
                    f = np.where(r_ok, tmp.min(axis=2), 0.0)
                else:
                    f = np.where(r_ok, T.min(axis=2), 0.0)
                T -= f[:, :, None]
                g = np.where(c_ok, T.min(axis=1), 0.0)
                T -= g[:, None, :]
            F[idx], G[idx] = f, g
            if not whole:
                K[idx] = T
    with np.errstate(over="ignore"):
        np.multiply(K, -1.0 / eps, out=K)
    low_mask = K < -_EXP_FLOOR
    K[low_mask] = -np.inf
    np.exp(K, out=K)
    # (padding is below the floor: inf in the gap)
    low = np.count_nonzero(low_mask.reshape(B, -1), axis=1) - (n * m - sizes.prod(axis=1))
    return F, G, low
