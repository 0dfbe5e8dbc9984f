r"""The memory-bounded ("online") Sinkhorn solver: the cost in blocks, never whole.

The dense solver (:mod:`occmatch.solver`) holds the cost, its kernel and the plan,
three ``(n, m)`` float64 matrices: 32,000 x 32,000 samples would need about 26 GB.
This module solves the same problem,

.. math::

    \min_{P 1 = a,\ P^\top 1 = b} \langle P, C \rangle
        + \varepsilon\, \mathrm{KL}(P \,\|\, a b^\top),
    \qquad P_{ij} = a_i b_j e^{(f_i + g_j - C_{ij})/\varepsilon},

keeping only vectors of length ``n`` and ``m`` and one block of the cost at a time.
Each half-iteration is a soft c-transform in the log domain,

.. math::

    f_i \leftarrow -\varepsilon \log \sum_j \exp\big(\log b_j + (g_j - C_{ij})/\varepsilon\big),

computed block by block with a running maximum and sum, so that the log-sum-exp is
exact (no kernel entry under- or overflows at any ``reg``) while the blocks are
recomputed on the fly. For the cosine and squared Euclidean costs a block of the
exponent is one matrix product of factors computed once (the unit rows of the
samples, or the centred samples and their squared norms) with the column offset
``log b_j + g_j / eps`` folded in as one more column; other costs (Euclidean, a
callable, a given cost matrix) produce each block of ``C`` and add the offset.

Around the update: epsilon-scaling (``reg`` annealed by factors of 4 from the
cost's spread, each stage warm-starting the next), warm starts from row potentials
(``init_f``), adaptive over-relaxation of the final stage (the rule of the dense
solver), and the dense solver's stopping rule: both marginals of the returned
plan within ``tol`` in L2 norm, measured on that plan in a final pass that also
gives the value, the objective and, on request, the plan itself.

Arrays: numpy float64, or torch on the inputs' device. The potentials and every
reduction are float64; the blocks are float64 too except on CUDA, where float32
samples give float32 blocks (float64 samples: float64 blocks). A float32 block
resolves the exponent ``(g_j - C_ij)/eps`` to about ``1e-7 / eps``, so the marginal
error of a float32 solve stops near ``_FLOAT32_TOL`` times the weights' L2 norm;
the stopping rule then uses that floor when it exceeds ``tol``.
"""

from __future__ import annotations

import abc
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from occmatch._iteration import _adapt_omega

#: Bytes per entry of a dense solve of one problem: the cost, the stabilised
#: kernel and its exponent, the plan (float64) and a mask (measured: 6.5 GB for a
#: 16,000 x 16,000 solve, 25 bytes per entry).
DENSE_BYTES_PER_ENTRY = 32
#: The default memory budget: 4 GiB, or a quarter of the physical memory if less.
DEFAULT_MEMORY_CAP = 4 * 2**30
#: Largest block of the bounded path, in entries (32 MB of float64).
MAX_BLOCK_ENTRIES = 2**22
#: Smallest block the bounded path accepts, in entries.
MIN_BLOCK_ENTRIES = 2**10
#: Block-sized buffers alive at once in the bounded path (the block, the cost block
#: and the plan block of the final pass).
_BLOCK_BUFFERS = 4
#: Vectors of length n + m the bounded path holds (potentials, weights, logs,
#: offsets, sums, over-relaxation state), beside the samples' factors.
_VECTORS = 24
#: An epsilon-scaling stage before the last ends at this marginal error ...
_STAGE_TOL = 1e-5
#: ... or after this many iterations.
_STAGE_ITERS = 300
#: Epsilon-scaling is on by default when the cost's spread exceeds this many regs.
_AUTO_SCALING_RATIO = 1000.0
#: A float32 solve's marginal error floor, relative to the weights' L2 norm.
_FLOAT32_TOL = 1e-5
#: Stand-in for log 0 (zero weights) in a block: exp of it, shifted, is exactly 0.
_LOG_ZERO = -1e30
#: Over-relaxation is first adapted at this iteration of the final stage, then every 10.
_ADAPT_FIRST = 6
#: Seconds before the first progress report, and between reports.
_PROGRESS_AFTER = 2.0


def default_memory() -> int:
    """The default memory budget in bytes: 4 GiB, or a quarter of the physical memory."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return DEFAULT_MEMORY_CAP
    return int(min(DEFAULT_MEMORY_CAP, total // 4))


def dense_bytes(shapes: list[tuple[int, int]]) -> int:
    """Bytes a dense solve of problems of these shapes needs (an estimate from above)."""
    return DENSE_BYTES_PER_ENTRY * sum(int(n) * int(m) for n, m in shapes)


def budget(memory: int | None) -> int:
    """The budget in bytes: ``memory`` as given (already checked), else the default."""
    return default_memory() if memory is None else int(memory)


def _format_bytes(x: float) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if x >= size:
            return f"{x / size:.3g} {unit}"
    return f"{int(x)} bytes"


# --------------------------------------------------------------------------- arrays


class _Ops:
    """The few array operations of the bounded path, for numpy or torch.

    ``vec`` is the dtype of vectors (float64), ``blk`` that of blocks; ``device`` is
    torch's device (None for numpy).
    """

    def __init__(self, like: Any, block_dtype: str = "float64") -> None:
        torch = sys.modules.get("torch")
        self.torch = torch is not None and isinstance(like, torch.Tensor)
        if self.torch:
            self.tm = torch
            self.device = like.device
            self.vec = torch.float64
            self.blk = torch.float32 if block_dtype == "float32" else torch.float64
        else:
            self.device = None
            self.vec = np.float64
            self.blk = np.float32 if block_dtype == "float32" else np.float64
        self.itemsize = 4 if block_dtype == "float32" else 8

    def asvec(self, x: Any) -> Any:
        if self.torch:
            return self.tm.as_tensor(x, dtype=self.vec, device=self.device)
        return np.asarray(x, dtype=np.float64)

    def asblk(self, x: Any) -> Any:
        if self.torch:
            return x.detach().to(device=self.device, dtype=self.blk)
        return np.asarray(x, dtype=self.blk)

    def full(self, n: int, value: float) -> Any:
        if self.torch:
            return self.tm.full((n,), value, dtype=self.vec, device=self.device)
        return np.full(n, value)

    def empty_plan(self, n: int, m: int) -> Any:
        if self.torch:
            return self.tm.empty((n, m), dtype=self.vec, device=self.device)
        return np.empty((n, m))

    def log(self, x: Any) -> Any:
        if self.torch:
            return self.tm.log(x)
        with np.errstate(divide="ignore"):
            return np.log(x)

    def exp(self, x: Any) -> Any:
        return self.tm.exp(x) if self.torch else np.exp(x)

    def norm(self, x: Any) -> float:
        return float(self.tm.linalg.vector_norm(x)) if self.torch else float(np.linalg.norm(x))

    def columns(self, *cols: Any) -> Any:
        """Stack (k_i,)- or (n, k_i)-shaped pieces into an (n, sum k_i) block-dtype matrix."""
        if self.torch:
            parts = [c[:, None] if c.ndim == 1 else c for c in cols]
            return self.tm.cat([p.to(self.blk) for p in parts], dim=1).contiguous()
        parts = [c[:, None] if c.ndim == 1 else c for c in cols]
        return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=self.blk)

    def matmul_t(self, A: Any, B: Any) -> Any:
        """``A @ B.T`` (a fresh block)."""
        return A @ B.T

    def rowmax(self, Z: Any) -> Any:
        if self.torch:
            return Z.amax(dim=1).to(self.vec)
        return Z.max(axis=1).astype(np.float64, copy=False)

    def shifted_exp_rowsum(self, Z: Any, shift: Any) -> Any:
        """``sum_j exp(Z_ij - shift_i)`` in float64, overwriting ``Z``."""
        if self.torch:
            Z.sub_(shift.to(self.blk)[:, None])
            Z.exp_()
            return Z.sum(dim=1, dtype=self.vec)
        np.subtract(Z, shift.astype(self.blk, copy=False)[:, None], out=Z)
        np.exp(Z, out=Z)
        return Z.sum(axis=1, dtype=np.float64)

    def exp_rowsum(self, Z: Any) -> Any:
        """``sum_j exp(Z_ij)`` in float64, overwriting ``Z`` with ``exp(Z)``."""
        if self.torch:
            Z.exp_()
            return Z.sum(dim=1, dtype=self.vec)
        np.exp(Z, out=Z)
        return Z.sum(axis=1, dtype=np.float64)

    def weighted_colsum(self, w: Any, E: Any) -> Any:
        """``w @ E`` in float64 (``w`` float64, ``E`` a block)."""
        if self.torch:
            return (w.to(E.dtype) @ E).to(self.vec) if E.dtype != self.vec else w @ E
        return w.astype(E.dtype, copy=False) @ E

    def maximum(self, x: Any, y: Any) -> Any:
        return self.tm.maximum(x, y) if self.torch else np.maximum(x, y)

    def where(self, c: Any, x: Any, y: Any) -> Any:
        if self.torch:
            return self.tm.where(c, x, self.tm.as_tensor(y, dtype=self.vec, device=self.device))
        return np.where(c, x, y)

    def isfinite(self, x: Any) -> Any:
        return self.tm.isfinite(x) if self.torch else np.isfinite(x)

    def to_numpy(self, x: Any) -> np.ndarray:
        if self.torch:
            return x.detach().to("cpu", dtype=self.tm.float64).numpy()
        return np.asarray(x, dtype=np.float64)


# --------------------------------------------------------------------------- costs in blocks


class BlockCost(abc.ABC):
    """A cost given in blocks: the exponent blocks of the updates and cost blocks.

    Subclasses set ``n``, ``m`` and ``factor_bytes`` and provide :meth:`block`
    (the cost block ``C[i0:i1, j0:j1]``, in the block dtype); product costs also
    :meth:`factors`, for which :meth:`exponent` is one matrix product.
    """

    n: int
    m: int
    factor_bytes: int = 0
    spread: float

    def __init__(self, ops: _Ops) -> None:
        self.ops = ops

    @abc.abstractmethod
    def block(self, i0: int, i1: int, j0: int, j1: int) -> Any:
        """The cost block ``C[i0:i1, j0:j1]``."""

    def factors(self, side: int) -> tuple[Any, Any, Any, Any] | None:
        """``(A, B, ra, rb)`` with ``-C = A B^T + ra 1^T + 1 rb^T`` (side 1: ``C^T``), or None."""
        return None

    def prepare(self, side: int, offset: Any, inv_eps: float) -> Any:
        """Per-update data: for side 0 the exponent ``-C_ij/eps + offset_j`` (side 1: of ``C^T``).

        Returns ``(exponent(i0, i1, j0, j1) -> block, row_constant or None, shift)``:
        the block of the exponent without its row constant (added after the log-sum-exp)
        and minus ``shift`` (a float, added back).
        """
        ops = self.ops
        fac = self.factors(side)
        finite = ops.isfinite(offset)
        shift = float(offset[finite].max())
        off = ops.where(finite, offset - shift, _LOG_ZERO)
        if fac is not None:
            A, B, ra, rb = fac
            Aa = ops.columns(A, ops.full(A.shape[0], 1.0))
            Ba = ops.columns(B * inv_eps, off + ops.asvec(rb) * inv_eps)

            def exponent(i0, i1, j0, j1):
                return ops.matmul_t(Aa[i0:i1], Ba[j0:j1])

            row_const = None if ra is None else ops.asvec(ra) * inv_eps
            return exponent, row_const, shift
        off_b = off.to(ops.blk) if ops.torch else off.astype(ops.blk)

        def exponent(i0, i1, j0, j1):
            C = self.block(i0, i1, j0, j1) if side == 0 else self.block(j0, j1, i0, i1).T
            Z = off_b[None, j0:j1] - C * inv_eps
            return Z

        return exponent, None, shift

    def plan_exponent(self, ha: Any, hb: Any, inv_eps: float) -> Callable[[int, int], Any]:
        """Row blocks of ``Z_ij = ha_i + hb_j - C_ij / eps`` over all columns.

        With ``ha = f / eps`` and ``hb = g / eps + log b``, ``exp(Z_ij) = P_ij / a_i``.
        Zero weights (``hb = -inf``) must already be replaced by ``_LOG_ZERO``.
        """
        ops = self.ops
        fac = self.factors(0)
        if fac is not None:
            A, B, ra, rb = fac
            ra_ = ha if ra is None else ha + ops.asvec(ra) * inv_eps
            rb_ = hb if rb is None else hb + ops.asvec(rb) * inv_eps
            Aa = ops.columns(A, ops.full(A.shape[0], 1.0), ra_)
            Ba = ops.columns(B * inv_eps, rb_, ops.full(B.shape[0], 1.0))
            return lambda i0, i1: ops.matmul_t(Aa[i0:i1], Ba)
        ha_b, hb_b = ops.asblk(ha), ops.asblk(hb)

        def exponent(i0, i1):
            Z = self.block(i0, i1, 0, self.m) * (-inv_eps)
            Z += ha_b[i0:i1, None]
            Z += hb_b[None, :]
            return Z

        return exponent


class MatrixCost(BlockCost):
    """Blocks of a given cost matrix ``C`` (n, m)."""

    def __init__(self, C: Any, ops: _Ops) -> None:
        super().__init__(ops)
        self.C = C
        self.n, self.m = C.shape
        self.spread = float(C.max() - C.min())

    def block(self, i0, i1, j0, j1):
        return self.ops.asblk(self.C[i0:i1, j0:j1])


class SamplesCost(BlockCost):
    """Blocks of ``cost(x, y)`` for a built-in cost name or a pairwise callable.

    Cost blocks are the cost function applied to blocks of samples (the same entries
    as the dense cost matrix); the cosine and squared Euclidean costs also give
    factors of the exponent, computed once.
    """

    def __init__(self, x: Any, y: Any, cost: Any, name: str | None, ops: _Ops) -> None:
        super().__init__(ops)
        self.x, self.y, self.cost, self.name = x, y, cost, name
        self.n, self.m = x.shape[0], y.shape[0]
        d = x.shape[1]
        self._fac = None
        if name == "cosine":
            from occmatch.costs import _unit_rows

            U, V = ops.asblk(_unit_rows(ops.asvec(x))), ops.asblk(_unit_rows(ops.asvec(y)))
            self._fac = (U, V, -1.0)
            self.spread = 2.0
        elif name == "sqeuclidean" and ops.itemsize == 8:
            xv, yv = ops.asvec(x), ops.asvec(y)
            c = yv.mean(0) if ops.torch else yv.mean(axis=0)
            xc, yc = xv - c[None, :], yv - c[None, :]
            self._fac = (xc, yc, None)
            self._sq = ((xc * xc).sum(1), (yc * yc).sum(1))
            self.spread = float(
                ((xc * xc).sum(1).max() ** 0.5 + (yc * yc).sum(1).max() ** 0.5) ** 2
            )
        else:
            self.spread = None
        self.factor_bytes = 2 * (self.n + self.m) * (d + 2) * ops.itemsize

    def block(self, i0, i1, j0, j1):
        ops = self.ops
        if self.name == "cosine":
            U, V, _ = self._fac
            T = ops.matmul_t(U[i0:i1], V[j0:j1])
            if ops.torch:
                return (1.0 - T).clamp_(0.0, 2.0)
            C = np.subtract(1.0, T, out=T)
            return np.clip(C, 0.0, 2.0, out=C)
        return ops.asblk(self.cost(self.x[i0:i1], self.y[j0:j1]))

    def factors(self, side):
        if self._fac is None:
            return None
        ops = self.ops
        if self.name == "cosine":
            U, V, _ = self._fac
            A, B = (U, V) if side == 0 else (V, U)
            n_b = B.shape[0]
            return A, B, None, ops.full(n_b, -1.0)
        xc, yc, _ = self._fac
        sx, sy = self._sq
        A, B, ra, rb = (xc, yc, sx, sy) if side == 0 else (yc, xc, sy, sx)
        return 2.0 * A, B, -ra, -rb


def spread_of(src: BlockCost, tiles: tuple[int, int]) -> float:
    """The cost's spread ``max C - min C`` (a pass over the blocks where not known)."""
    if src.spread is not None:
        return src.spread
    lo, hi = np.inf, -np.inf
    bi, bj = tiles
    for i0 in range(0, src.n, bi):
        for j0 in range(0, src.m, bj):
            C = src.block(i0, min(i0 + bi, src.n), j0, min(j0 + bj, src.m))
            lo, hi = min(lo, float(C.min())), max(hi, float(C.max()))
    src.spread = hi - lo
    return src.spread


# --------------------------------------------------------------------------- blocks


def tiles_for(n: int, m: int, block_entries: int) -> tuple[int, int]:
    """Block shape ``(rows, cols)`` of at most ``block_entries`` entries for an (n, m) pass."""
    bj = min(m, block_entries)
    bi = max(1, min(n, block_entries // bj))
    return bi, bj


def block_entries_for(
    n: int, m: int, factor_bytes: int, memory: int, itemsize: int, plan: bool
) -> int:
    """Entries per block under a memory budget; raises ValueError when none fits."""
    fixed = factor_bytes + _VECTORS * (n + m) * 8 + (8 * n * m if plan else 0)
    free = memory - fixed
    entries = min(MAX_BLOCK_ENTRIES, free // (_BLOCK_BUFFERS * max(itemsize, 8)))
    if entries < min(MIN_BLOCK_ENTRIES, n * m):
        need = fixed + _BLOCK_BUFFERS * 8 * min(MIN_BLOCK_ENTRIES, n * m)
        what = " and the requested dense plan" if plan else ""
        raise ValueError(
            f"memory={memory} bytes ({_format_bytes(memory)}) is too small for the bounded "
            f"path of a {n} x {m} problem: its vectors, factors{what} need "
            f"{_format_bytes(fixed)}, and blocks at least "
            f"{_format_bytes(_BLOCK_BUFFERS * 8 * min(MIN_BLOCK_ENTRIES, n * m))}; "
            f"give memory of at least {need} bytes"
        )
    return int(max(1, min(entries, n * m)))


def _lse_pass(src: BlockCost, side: int, offset: Any, eps: float, tiles: tuple[int, int]) -> Any:
    """``-eps * log sum_j exp(offset_j - C_ij / eps)`` for every row (side 1: of ``C^T``).

    A soft c-transform, block by block, with the running maximum and sum of each row's
    log-sum-exp carried across column blocks.
    """
    ops = src.ops
    n_rows, n_cols = (src.n, src.m) if side == 0 else (src.m, src.n)
    exponent, row_const, shift = src.prepare(side, offset, 1.0 / eps)
    bi, bj = tiles
    out = ops.full(n_rows, 0.0)
    for i0 in range(0, n_rows, bi):
        i1 = min(i0 + bi, n_rows)
        M = None
        for j0 in range(0, n_cols, bj):
            j1 = min(j0 + bj, n_cols)
            Z = exponent(i0, i1, j0, j1)
            mz = ops.rowmax(Z)
            if M is None:
                S = ops.shifted_exp_rowsum(Z, mz)
                M = mz
            else:
                M_new = ops.maximum(M, mz)
                S = S * ops.exp(M - M_new) + ops.shifted_exp_rowsum(Z, M_new)
                M = M_new
        lse = M + ops.log(S) + shift
        if row_const is not None:
            lse = lse + row_const[i0:i1]
        out[i0:i1] = -eps * lse
    return out


def _fused_iteration(src, f, g, la, lb, pos_b, eps, omega, bi):
    """One Sinkhorn iteration (rows, then columns) in one pass over row blocks.

    Each block of ``E_ij = exp((f_i + g_j - C_ij)/eps) b_j = P_ij / a_i`` (full rows)
    gives the row sums ``s_i`` of the current plan, hence the row update ``f_i - eps
    log s_i`` (over-relaxed by ``omega``: ``f_i - omega eps log s_i``), and then the
    columns of the plan with the updated rows, ``sum_i a_i s_i^-omega E_ij``, hence the
    column update: one exponential per entry and iteration. Returns ``(f, rows, cols)``
    (the new row potentials, the row marginal of ``(f, g)`` and the column marginal
    of ``(f_new, g)``), or None when some sum left float64's range (a stale start:
    the caller takes the exact two-pass iteration instead).
    """
    ops = src.ops
    n, m = src.n, src.m
    hb = ops.where(pos_b, g / eps + lb, _LOG_ZERO)
    exponent = src.plan_exponent(f / eps, hb, 1.0 / eps)
    log_s = ops.full(n, 0.0)
    cols = ops.full(m, 0.0)
    a = ops.exp(la)
    for i0 in range(0, n, bi):
        i1 = min(i0 + bi, n)
        E = exponent(i0, i1)
        s = ops.exp_rowsum(E)
        if not (bool(ops.isfinite(s).all()) and bool((s > 0).all())):
            return None
        ls = ops.log(s)
        log_s[i0:i1] = ls
        cols += ops.weighted_colsum(a[i0:i1] * ops.exp(-omega * ls), E)
    if not (bool(ops.isfinite(cols).all()) and bool((cols[pos_b] > 0).all())):
        return None
    return f - omega * eps * log_s, a * ops.exp(log_s), cols


@dataclass
class OnlineSolved:
    """Outcome of a bounded solve: float64 vectors in the inputs' array type (internal)."""

    value: float
    objective: float
    plan: Any
    f: Any
    g: Any
    n_iter: int
    converged: bool
    error: float
    tol: float


def _final_pass(src, la, lb, f, g, eps, tiles, want_plan):
    """Marginals, value, objective and (optionally) plan of ``(f, g)``; c-transforms too.

    One sweep over the blocks computes ``log P_ij = log a_i + log b_j + (f_i + g_j -
    C_ij)/eps``, its row and column sums (running log-sum-exp), ``<P, C>`` and,
    without the weights, the soft c-transforms of ``g`` (rows) and ``f`` (columns).
    """
    ops = src.ops
    n, m = src.n, src.m
    bi, bj = tiles
    torch = ops.tm if ops.torch else None
    plan = ops.empty_plan(n, m) if want_plan else None
    ha = f / eps + ops.where(ops.isfinite(la), la, _LOG_ZERO)
    hb = g / eps + ops.where(ops.isfinite(lb), lb, _LOG_ZERO)
    rows = ops.full(n, 0.0)
    cols = ops.full(m, 0.0)
    value = 0.0
    for i0 in range(0, n, bi):
        i1 = min(i0 + bi, n)
        for j0 in range(0, m, bj):
            j1 = min(j0 + bj, m)
            C = ops.asvec(src.block(i0, i1, j0, j1))
            P = C * (-1.0 / eps)
            P += ha[i0:i1, None]
            P += hb[None, j0:j1]
            if torch:
                P.exp_()
                value += float(P.reshape(-1) @ C.reshape(-1))
            else:
                np.exp(P, out=P)
                value += float(np.einsum("ij,ij->", P, C))
            rows[i0:i1] += P.sum(1)
            cols[j0:j1] += P.sum(0)
            if want_plan:
                plan[i0:i1, j0:j1] = P
    a, b = ops.exp(la), ops.exp(lb)
    error = max(ops.norm(rows - a), ops.norm(cols - b))
    pos_a, pos_b = la > -np.inf, lb > -np.inf
    dual = float((rows * ops.where(pos_a, f, 0.0)).sum() + (cols * ops.where(pos_b, g, 0.0)).sum())
    total = float(rows.sum())
    objective = dual + eps * (1.0 - total)
    return value, objective, plan, error


def _relax(omega: np.ndarray, history: list, it_stage: int, overrelax: bool) -> np.ndarray:
    """The over-relaxation of the final stage, adapted as on the dense path."""
    if overrelax and it_stage == _ADAPT_FIRST:
        return _adapt_omega(omega, history[1], history[-1], it_stage - 2)
    if overrelax and len(history) > 10 and it_stage % 10 == 0:
        return _adapt_omega(omega, history[-11], history[-1], 10)
    return omega


def solve(
    src: BlockCost,
    a: Any,
    b: Any,
    reg: float,
    *,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool = True,
    init_f: Any = None,
    memory: int,
    want_plan: bool = False,
    progress: Any = False,
) -> OnlineSolved:
    """Solve one entropic OT problem on the blocks of ``src``; see the module notes.

    ``a`` (n,) and ``b`` (m,) are float64 weight vectors (numpy, checked), ``init_f``
    None or row potentials (n,) in the result's convention.
    """
    ops = src.ops
    n, m = src.n, src.m
    entries = block_entries_for(n, m, src.factor_bytes, memory, ops.itemsize, want_plan)
    tiles = {0: tiles_for(n, m, entries), 1: tiles_for(m, n, entries)}
    la, lb = ops.log(ops.asvec(a)), ops.log(ops.asvec(b))
    pos_a, pos_b = la > -np.inf, lb > -np.inf
    floor = 0.0
    if ops.itemsize == 4:
        floor = _FLOAT32_TOL * max(float(np.linalg.norm(a)), float(np.linalg.norm(b)))
    stop_tol = max(tol, floor)
    report = _Progress(progress, n, m)

    warm = init_f is not None
    spread = spread_of(src, tiles[0])
    if eps_scaling is None:
        eps_scaling = not warm and spread > _AUTO_SCALING_RATIO * reg
    schedule = [reg]
    if eps_scaling:
        while schedule[-1] * 4.0 < spread:
            schedule.append(schedule[-1] * 4.0)
    schedule = schedule[::-1]

    f = ops.asvec(init_f) if warm else ops.full(n, 0.0)
    n_iter = 0
    g = _lse_pass(src, 1, f / schedule[0] + la, schedule[0], tiles[1])
    result = None
    for stage, eps in enumerate(schedule):
        final = stage == len(schedule) - 1
        omega = np.ones(1)
        history: list[np.ndarray] = []
        it_stage = 0
        while True:
            w = float(omega[0])
            fused = None
            if it_stage > 0 and tiles[0][1] == m:
                fused = _fused_iteration(src, f, g, la, lb, pos_b, eps, w, tiles[0][0])
            if fused is not None:
                f, rows, cols = fused
                err_r = ops.norm(rows - ops.exp(la))
                err_c = ops.norm(cols - ops.exp(lb))
                with np.errstate(divide="ignore"):
                    g_new = g - eps * (ops.log(cols) - lb)
                g_new = ops.where(pos_b, g_new, g)
                g = g_new if w == 1.0 else g + w * (g_new - g)
                n_iter += 1
                it_stage += 1
                err = max(err_r, err_c)
                history.append(np.array([err]))
                report(stage, len(schedule), eps, n_iter, err)
                if final:
                    if err <= stop_tol or n_iter >= max_iter:
                        result = _final_pass(src, la, lb, f, g, eps, tiles[0], want_plan)
                        if result[3] <= stop_tol or n_iter >= max_iter:
                            break
                        result = None
                    omega = _relax(omega, history, it_stage, overrelax)
                elif (
                    err <= max(stop_tol, _STAGE_TOL)
                    or it_stage >= _STAGE_ITERS
                    or n_iter >= max_iter
                ):
                    break
                continue
            f_new = _lse_pass(src, 0, g / eps + lb, eps, tiles[0])
            # Row sums of the current plan: a_i exp((f_i - f_new_i) / eps).
            rows = ops.where(pos_a, ops.exp(la + (f - f_new) / eps), 0.0)
            err_r = ops.norm(rows - ops.exp(la))
            f = f_new if w == 1.0 else f + w * (f_new - f)
            g_new = _lse_pass(src, 1, f / eps + la, eps, tiles[1])
            cols = ops.where(pos_b, ops.exp(lb + (g - g_new) / eps), 0.0)
            err_c = ops.norm(cols - ops.exp(lb))
            g = g_new if w == 1.0 else g + w * (g_new - g)
            n_iter += 1
            it_stage += 1
            err = max(err_r, err_c)
            history.append(np.array([err]))
            report(stage, len(schedule), eps, n_iter, err)
            if final:
                if err <= stop_tol or n_iter >= max_iter:
                    # The stopping rule, on the plan returned: both marginals measured.
                    result = _final_pass(src, la, lb, f, g, eps, tiles[0], want_plan)
                    if result[3] <= stop_tol or n_iter >= max_iter:
                        break
                    result = None
                omega = _relax(omega, history, it_stage, overrelax)
            elif err <= max(stop_tol, _STAGE_TOL) or it_stage >= _STAGE_ITERS or n_iter >= max_iter:
                break
    value, objective, plan, error = result
    # Zero-weight points (no mass in the plan, so nothing above changes): their
    # potentials are the soft c-transforms of the other side's, as on the dense path.
    if not bool(pos_a.all()):
        f_ct = _lse_pass(src, 0, g / eps + lb, eps, tiles[0])
        f = ops.where(pos_a, f, 0.0) + ops.where(pos_a, 0.0, f_ct)
    if not bool(pos_b.all()):
        g_ct = _lse_pass(src, 1, f / eps + la, eps, tiles[1])
        g = ops.where(pos_b, g, 0.0) + ops.where(pos_b, 0.0, g_ct)
    report.done(n_iter, error)
    return OnlineSolved(
        value=value,
        objective=objective,
        plan=plan,
        f=f,
        g=g,
        n_iter=n_iter,
        converged=error <= stop_tol,
        error=error,
        tol=stop_tol,
    )


# --------------------------------------------------------------------------- progress


@dataclass(frozen=True)
class Progress:
    """A progress report of a bounded solve.

    Attributes
    ----------
    n, m : int
        The problem's shape.
    stage, n_stages : int
        The epsilon-scaling stage (from 1) and the number of stages.
    reg : float
        The stage's regularisation (the target ``reg`` in the last stage).
    n_iter : int
        Iterations so far (all stages).
    error : float
        The last iteration's marginal error (L2 norm).
    elapsed : float
        Seconds since the solve started.
    done : bool
        Whether this is the final report.
    """

    n: int
    m: int
    stage: int
    n_stages: int
    reg: float
    n_iter: int
    error: float
    elapsed: float
    done: bool


class _Progress:
    """Reports a solve's progress after ``_PROGRESS_AFTER`` seconds, then every as many.

    ``progress`` False: nothing; True: a line on ``sys.stderr``; a callable: called
    with a :class:`Progress`.
    """

    def __init__(self, progress: Any, n: int, m: int) -> None:
        self.sink: Callable[[Progress], None] | None
        if progress is True:
            self.sink = _print_progress
        elif progress is False or progress is None:
            self.sink = None
        else:
            self.sink = progress
        self.n, self.m = n, m
        self.start = time.perf_counter()
        self.next = self.start + _PROGRESS_AFTER
        self.last: tuple = (1, 1, 0.0)
        self.reported = False

    def __call__(self, stage: int, n_stages: int, eps: float, n_iter: int, err: float) -> None:
        if self.sink is None:
            return
        self.last = (stage + 1, n_stages, eps)
        now = time.perf_counter()
        if now >= self.next:
            self.next = now + _PROGRESS_AFTER
            self.reported = True
            self.sink(Progress(self.n, self.m, *self.last, n_iter, err, now - self.start, False))

    def done(self, n_iter: int, err: float) -> None:
        if self.sink is not None and self.reported:
            elapsed = time.perf_counter() - self.start
            self.sink(Progress(self.n, self.m, *self.last, n_iter, err, elapsed, True))


def _print_progress(p: Progress) -> None:
    state = "done" if p.done else f"stage {p.stage}/{p.n_stages} (reg {p.reg:.3g})"
    print(
        f"occmatch sinkhorn {p.n} x {p.m}: {state}, iteration {p.n_iter}, "
        f"marginal error {p.error:.2e}, {p.elapsed:.0f} s",
        file=sys.stderr,
        flush=True,
    )
