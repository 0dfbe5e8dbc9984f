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

The final stage ends with a Newton-CG polish (:func:`_polish`) once its marginal
error is at most ``_POLISH_START`` (3e-2) times the weights' L2 norm, unless
Sinkhorn's rate over its last three iterations says it would be done within
``_POLISH_UNLESS`` (20) more. The polish is an inexact Newton method on the
semi-dual of the smaller side (say the rows, ``f``; the other side's potentials
are its exact soft c-transform ``g(f)``),

.. math::

    J(f) = \langle a, f \rangle + \langle b, g(f) \rangle, \qquad
    \nabla J = a - r, \qquad
    -\nabla^2 J = \tfrac{1}{\varepsilon}\big(\mathrm{diag}(r) - P\,
        \mathrm{diag}(1/b)\, P^\top\big),

with ``r`` the row marginal of the plan of ``(f, g(f))``. The passes of the polish
run over blocks of whole rows of the larger side (whole columns of ``P``), in
which ``E_ji = P_ij / b_j`` sums to one over ``i``, so that one pass gives ``g(f)``
(a running maximum per row), ``r``, the Hessian's diagonal and ``J``, and one pass
gives a Hessian-vector product ``sum_j P_:j (P_:j . v) / b_j``. Conjugate
gradients, preconditioned by the Hessian's diagonal and residual-smoothed, solve
each Newton system to the Eisenstat-Walker forcing term; a backtracking line
search on ``J`` (Armijo, or, within ``J``'s rounding, a smaller gradient; its
first trial moves no potential by more than ``_STEP_MAX`` eps) keeps each step an
ascent, and a step that fails sends the solve back to Sinkhorn for
``_POLISH_COOLDOWN`` iterations. The stopping rule is unchanged: the final pass
measures both marginals of the returned plan. An epsilon-scaling stage before the
last ends with the same polish, to the stage's tolerance ``STAGE_TOL``
(:mod:`occmatch._schedule`), under the same two conditions (Sinkhorn slows down most
in the late stages of costs whose spread is thousands of ``reg``).

At small ``reg`` the Hessian is ill-conditioned and conjugate gradients take
hundreds of products a step. Where the smaller side has at most
``_DIRECT_MAX_SIDE`` (1024) points, the first step whose conjugate gradients took
more than ``max(4, N / 32)`` products switches the polish, for the rest of the
solve, to the dense path's method (:mod:`occmatch._newton`): each evaluation pass
also forms the Hessian ``P diag(1/b) P^T`` (one Gram product a block, ``N^2``
float64 counted against the budget, the blocks beside it made smaller), as a
Laplacian (its diagonal the sum of the off-diagonal weights, the constant null
vector coupled out), and each step is its exact Newton step, from a Cholesky
factorisation. Where only a float32 Hessian fits, its factor (the diagonal raised
by ``_PRECOND_DAMPING``) preconditions the conjugate gradients instead.

Work is counted in passes over the blocks (``n_iter``): a one-pass Sinkhorn
iteration is one, the two-pass iteration two, each polish evaluation, line-search
trial and Hessian-vector product one, and so are the first c-transform, the final
pass and the c-transforms of zero-weight points.

Arrays: numpy float64, or torch on the inputs' device. The potentials and every
reduction are float64; the blocks are float64 too except on CUDA, where float32
samples give float32 blocks (float64 samples: float64 blocks). float32 samples in
float64 blocks are solved with the float64 cost of the samples (the squared
Euclidean factors and cost blocks alike; the dense path rounds its cost matrix to
float32, which moves the value by up to about 5e-8 relative). A float32 block
resolves the exponent ``(f_i + g_j - C_ij)/eps`` to about ``6e-8 spread / eps``, so
the marginal error of a float32 solve stops near :func:`precision_floor`,
``max(1e-5, 5e-8 spread / reg)`` times the weights' L2 norm; the stopping rule then
uses that floor when it exceeds ``tol`` (measured, 381 x 251 points, cosine:
converged at reg 1e-2, 1e-3 and 1e-4 in 51, 149 and 308 passes, the values 2e-7,
8e-7 and 3e-5 relative from float64's).

No solve runs to ``max_iter`` at a floor of rounding: where its marginal error is
within ``_STALL_NOISE`` times the blocks' noise (``_NOISE`` times spread / reg
times the weights' norm: float64 blocks reach it only at reg of about 1e-7 of the
spread) and its best has not halved in ``_STALL_WINDOW`` final-stage iterations,
or where its final pass has missed the stopping rule ``_STALL_CHECKS`` times
without halving while the iteration met it, it stops: unconverged, with
``stalled`` set (the metric functions say so in their warning).
"""

from __future__ import annotations

import abc
import functools
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occmatch import _schedule as sched
from occmatch._cg import PRECOND_FLOOR, cg
from occmatch._progress import Reporter
from occmatch._typing import ArrayLike, ProgressOption
from occmatch.costs import normalized_rows

#: Bytes per entry of a dense solve of one problem: the cost, the stabilised
#: kernel and its exponent, the plan (float64) and a mask (measured: 6.5 GB for a
#: 16,000 x 16,000 solve, 25 bytes per entry).
DENSE_BYTES_PER_ENTRY = 32
#: The default memory budget: 4 GiB, or a quarter of the physical memory if less.
DEFAULT_MEMORY_CAP = 4 * 2**30
#: Largest block of the bounded path, in entries (32 MB of float64).
MAX_BLOCK_ENTRIES = 2**22
#: On the CPU a solve's blocks are at most this many entries (2 MB of float64, in
#: cache: about 10% faster a pass than 32 MB blocks), or one row of the larger side.
_CPU_BLOCK_ENTRIES = 2**18
#: Smallest block the bounded path accepts, in entries.
MIN_BLOCK_ENTRIES = 2**10
#: Block-sized buffers alive at once in the bounded path (the block, the cost block
#: and the plan block of the final pass).
BLOCK_BUFFERS = 4
#: Vectors of length n + m the bounded path holds (potentials, weights, logs,
#: offsets, sums, over-relaxation state; the Newton-CG polish's gradient, step,
#: trial point and conjugate-gradient vectors), beside the samples' factors.
_VECTORS = 32
#: A float32 solve's marginal error floor, relative to the weights' L2 norm ...
_FLOAT32_TOL = 1e-5
#: ... or this times the cost's spread over reg where more: the exponent
#: ``(f_i + g_j - C_ij) / eps`` of a float32 block has an absolute rounding of about
#: 6e-8 spread / eps, and each plan entry the same relative one (measured, 381 x 251
#: Gaussian points, cosine cost: the marginal error's floor 2e-6, 6e-5 and 6e-4 of
#: the weights' norm at reg 1e-2, 1e-3 and 1e-4).
_FLOAT32_RESOLUTION = 5e-8
#: The blocks' rounding of the exponent, per unit of spread / reg, by item size
#: (float64: 1.1e-16, about a unit roundoff; float32: ``_FLOAT32_RESOLUTION``): the
#: noise of a marginal error recomputed from the blocks, relative to the weights'
#: norm. (The dense path computes its kernel once, so that its iterations see one
#: fixed rounding and reach any tol; the blocks are recomputed at every pass.)
_NOISE = {8: 1.1e-16, 4: _FLOAT32_RESOLUTION}
#: A solve whose marginal error is within this many times the noise stops
#: (unconverged) when the best marginal error of a window of this many final-stage
#: iterations is not below this times the best before it ...
_STALL_NOISE = 100.0
_STALL_WINDOW = 200
_STALL_GAIN = 0.5
#: ... and a polish there returns to Sinkhorn after this many Newton steps that did
#: not halve its best gradient norm.
_POLISH_STALL = 10
#: Any solve stops (unconverged) when its final pass has missed the stopping rule
#: this many times since its error last halved, the iteration meeting it each time.
_STALL_CHECKS = 8
#: Stand-in for log 0 (zero weights) in a block: exp of it, shifted, is exactly 0.
_LOG_ZERO = -1e30
#: The Newton-CG polish of the final stage is on (a switch for comparisons).
_POLISH = True
#: ... and ends an epsilon-scaling stage before the last where Sinkhorn is slow.
_POLISH_STAGES = True
#: It starts once the marginal error is at most this times the weights' L2 norm ...
_POLISH_START = 3e-2
#: ... unless Sinkhorn, at its rate of the last three iterations, would need at most
#: this many more iterations (passes) to reach the tolerance.
_POLISH_UNLESS = 20
#: A float32 Hessian, a preconditioner, has its diagonal raised by this share: at
#: small reg an all but disconnected plan leaves the Laplacian near-null directions
#: beside the constant one (eigenvalues 1e-15 of the largest), which float32's
#: Cholesky factorisation cannot resolve; conjugate gradients take those few.
_PRECOND_DAMPING = 1e-5
#: Conjugate-gradient products (passes) per Newton step at most.
_CG_MAX = 300
#: Conjugate gradients need not go below this times the tolerance.
_CG_TARGET = 0.1
#: The polish goes back to Sinkhorn after its final pass missed the stopping rule
#: this many times (each miss halves the semi-dual's target).
_POLISH_MISSES = 4
#: After a failed polish step, Sinkhorn iterations before the next try (times the
#: failures so far), and the tries at most.
_POLISH_COOLDOWN = 20
_POLISH_TRIES = 3
#: The forcing term (Eisenstat-Walker's first choice) is at most this, and this at
#: the first step.
_ETA_MAX = 0.5
#: Line search: Armijo's constant, trials at most, the semi-dual's relative rounding
#: (by the blocks' item size: float32 blocks resolve the exponent to about 1e-7).
_ARMIJO = 1e-4
#: Its first trial moves no potential by more than this many eps (the dense path's
#: bound on a Newton step, :data:`occmatch._kernels.ABSORB_LOG`).
_STEP_MAX = 50.0
_LINE_SEARCH = 6
_J_ROUNDING = {8: 1e-13, 4: 1e-6}
#: The polish may form the semi-dual's Hessian and take exact Newton steps (as the
#: dense path does) where the smaller side has at most this many points and the
#: Hessian fits the budget beside the blocks: the steps then need no conjugate
#: gradients, which take hundreds of passes a step at small ``reg``, where the
#: Hessian is ill-conditioned.
_DIRECT_MAX_SIDE = 1024
#: The formed Hessian is used where it fits (None: from the first Newton step whose
#: conjugate gradients took more than ``max(_DIRECT_MIN_CG, N / _GRAM_PASSES)``
#: products, to the end of the solve; True: from the first polish; False: never,
#: a switch for comparisons). A pass that forms it costs about N / 100 plain ones
#: (measured, N = 1000 on one core, 14 dimensions: 95 ms against 9 ms).
_DIRECT: bool | None = None
_DIRECT_MIN_CG = 4
_GRAM_PASSES = 32
#: The formed Hessian's item sizes, in order of preference: float64 (exact Newton
#: steps), float32 (a Cholesky preconditioner, half the memory).
_HESSIAN_ITEMSIZES = (8, 4)
#: Exponentials and matrix products of numpy blocks through torch's kernels (True),
#: numpy's (False), or by the CPU (None, the default): numpy's where its float64 exp
#: runs AVX-512 code (:func:`numpy_exp_avx512`), else torch's where torch imports.
#: Measured on one core, n = m = 32,000, d = 14, cosine: on a CPU with AVX-512 (numpy
#: 2.4's exp dispatching to X86_V4, OpenBLAS) one pass of the solver's products and
#: exponentials took 2.32 s with numpy's kernels against 4.66 s with torch's, and the
#: solve 64.3 s against 122.0 s; on an earlier machine without it, where numpy's float64
#: exp was scalar, torch's took 8.81 s against 14.02 s. Both routes round to about 1 ulp
#: an entry, so results agree far within ``tol``. The arrays stay numpy's: torch only
#: views them (``torch.from_numpy``) and writes its products into fresh ones.
_TORCH_KERNELS: bool | None = None


@functools.cache
def numpy_exp_avx512() -> bool:
    """Whether numpy's float64 ``exp`` runs its AVX-512 loop (``X86_V4``) on this CPU.

    Asked once a process (about 5 ms, at the first bounded solve, not at import).

    Returns
    -------
    bool
        From :func:`numpy.lib.introspect.opt_func_info` (numpy 2); False where numpy
        cannot say.
    """
    try:
        from numpy.lib.introspect import opt_func_info

        info = opt_func_info(func_name="^exp$", signature="float64")
        return any(v.get("current") == "X86_V4" for v in info.get("exp", {}).values())
    except Exception:  # (an older numpy, or another layout of its answer)
        return False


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


class Ops:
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
        self._tfrom = None if self.torch else _torch_from_numpy()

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

    def exp_(self, Z: Any) -> Any:
        """``exp(Z)``, overwriting the block ``Z``."""
        if self.torch:
            return Z.exp_()
        if self._tfrom is not None:
            self._tfrom(Z).exp_()
            return Z
        return np.exp(Z, out=Z)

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
        """``A @ B.T`` (a fresh block; ``A`` and ``B`` C-contiguous rows of the factors)."""
        if self._tfrom is not None:
            out = np.empty((A.shape[0], B.shape[0]), dtype=A.dtype)
            t = self._tfrom
            sys.modules["torch"].mm(t(A), t(B).T, out=t(out))
            return out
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
        self.exp_(Z)
        return Z.sum(axis=1, dtype=np.float64)

    def exp_rowsum(self, Z: Any) -> Any:
        """``sum_j exp(Z_ij)`` in float64, overwriting ``Z`` with ``exp(Z)``."""
        if self.torch:
            Z.exp_()
            return Z.sum(dim=1, dtype=self.vec)
        self.exp_(Z)
        return Z.sum(axis=1, dtype=np.float64)

    def weighted_colsum(self, w: Any, E: Any) -> Any:
        """``w @ E`` in float64 (``w`` float64, ``E`` a block)."""
        if self.torch:
            return (w.to(E.dtype) @ E).to(self.vec) if E.dtype != self.vec else w @ E
        return w.astype(E.dtype, copy=False) @ E

    def matvec(self, E: Any, p: Any) -> Any:
        """``E @ p`` in float64 (``p`` float64, ``E`` a block)."""
        if self.torch:
            return (E @ p.to(E.dtype)).to(self.vec) if E.dtype != self.vec else E @ p
        return E @ p.astype(E.dtype, copy=False)

    def square_(self, E: Any) -> Any:
        """``E * E``, overwriting ``E``."""
        if self.torch:
            return E.mul_(E)
        return np.multiply(E, E, out=E)

    def scale_rows_(self, Z: Any, w: Any) -> Any:
        """``w_i Z_ij`` (``w`` float64), overwriting the block ``Z``."""
        if self.torch:
            return Z.mul_(w.to(Z.dtype)[:, None])
        return np.multiply(Z, w.astype(Z.dtype, copy=False)[:, None], out=Z)

    def hessian_buffer(self, n: int, itemsize: int = 8) -> Any:
        """A zeroed ``(n, n)`` float64 (or float32) buffer for a formed Hessian.

        numpy's is Fortran-ordered, so that BLAS and LAPACK work on it in place.
        """
        if self.torch:
            dtype = self.tm.float64 if itemsize == 8 else self.tm.float32
            return self.tm.zeros((n, n), dtype=dtype, device=self.device)
        return np.zeros((n, n), dtype=np.float64 if itemsize == 8 else np.float32, order="F")

    def zero_(self, W: Any) -> None:
        if self.torch:
            W.zero_()
        else:
            W.fill(0.0)

    @property
    def gram_full(self) -> bool:
        """Whether :meth:`gram_add_` fills all of ``W`` (else its upper triangle only)."""
        return self.torch or self._tfrom is not None

    def gram_add_(self, W: Any, Q: Any) -> None:
        """``W += Q^T Q`` in ``W``'s dtype, in place (see :attr:`gram_full`).

        numpy blocks go through torch's product where its kernels are on (mixing
        in numpy's BLAS threads between torch's kernels contends for the cores:
        measured 13 ms a call against 0.3 ms alone), else BLAS's ``syrk``.
        """
        if self.torch:
            Q = Q.to(W.dtype)
            W.addmm_(Q.T, Q)
            return
        Q = np.asarray(Q, dtype=W.dtype)
        if self._tfrom is not None:
            # W is Fortran-ordered: its transpose is a C-ordered view of the same
            # symmetric matrix.
            tQ = self._tfrom(Q)
            self._tfrom(W.T).addmm_(tQ.T, tQ)
            return
        from scipy.linalg.blas import dsyrk, ssyrk

        syrk = dsyrk if W.dtype == np.float64 else ssyrk
        syrk(1.0, Q.T, beta=1.0, c=W, trans=0, overwrite_c=1)

    def dot(self, x: Any, y: Any) -> float:
        """``sum_i x_i y_i`` of two float64 vectors, as a float."""
        return float((x * y).sum())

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


def _torch_from_numpy() -> Callable[[np.ndarray], Any] | None:
    """``torch.from_numpy`` where :data:`_TORCH_KERNELS` asks for torch's kernels and torch
    imports, else None (numpy's kernels)."""
    if _TORCH_KERNELS is False or (_TORCH_KERNELS is None and numpy_exp_avx512()):
        return None
    try:
        import torch
    except ImportError:
        return None
    return torch.from_numpy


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

    def __init__(self, ops: Ops) -> None:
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

    def __init__(self, C: Any, ops: Ops) -> None:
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

    def __init__(self, x: Any, y: Any, cost: Any, name: str | None, ops: Ops) -> None:
        super().__init__(ops)
        self.x, self.y, self.cost, self.name = x, y, cost, name
        self.n, self.m = x.shape[0], y.shape[0]
        d = x.shape[1]
        self._fac = None
        if name == "cosine":
            U, V = (
                ops.asblk(normalized_rows(ops.asvec(x))),
                ops.asblk(normalized_rows(ops.asvec(y))),
            )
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
        x, y = self.x[i0:i1], self.y[j0:j1]
        if self._fac is not None:
            # The squared Euclidean factors are float64 whatever the samples' dtype:
            # the cost blocks (final pass, polish line search) must be the same
            # problem's, the float64 cost of the samples. Of float32 samples, the
            # float32 cost function's blocks differ by its rounding (1e-7 of the
            # cost), which moves the measured marginals by about 1e-7 spread / reg:
            # far above tol, so that the final pass never met it and the solve ran
            # to max_iter.
            x, y = ops.asvec(x), ops.asvec(y)
        return ops.asblk(self.cost(x, y))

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
    entries = min(MAX_BLOCK_ENTRIES, free // (BLOCK_BUFFERS * max(itemsize, 8)))
    if entries < min(MIN_BLOCK_ENTRIES, n * m):
        need = fixed + BLOCK_BUFFERS * 8 * min(MIN_BLOCK_ENTRIES, n * m)
        what = " and the requested dense plan" if plan else ""
        raise ValueError(
            f"memory={memory} bytes ({_format_bytes(memory)}) is too small for the bounded "
            f"path of a {n} x {m} problem: its vectors, factors{what} need "
            f"{_format_bytes(fixed)}, and blocks at least "
            f"{_format_bytes(BLOCK_BUFFERS * 8 * min(MIN_BLOCK_ENTRIES, n * m))}; "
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
            ops.exp_(P)
            if torch:
                value += float(P.reshape(-1) @ C.reshape(-1))
            else:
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


def precision_floor(itemsize: int, spread: float, reg: float, w_norm: float) -> float:
    """The marginal error a solve in blocks of ``itemsize`` bytes can reach.

    0 for float64 blocks; for float32 blocks ``w_norm`` (the weights' largest L2
    norm) times ``max(_FLOAT32_TOL, _FLOAT32_RESOLUTION * spread / reg)``.
    """
    if itemsize != 4:
        return 0.0
    return w_norm * max(_FLOAT32_TOL, _FLOAT32_RESOLUTION * spread / reg)


def _final_stalled(misses: list) -> bool:
    """Whether the final pass's misses stopped shrinking: the last ``_STALL_CHECKS``
    of them none below half the best before them."""
    if len(misses) <= _STALL_CHECKS:
        return False
    return min(misses[-_STALL_CHECKS:]) > 0.5 * min(misses[:-_STALL_CHECKS])


def _direct_tiles(src: BlockCost, memory: int, want_plan: bool) -> tuple[dict, int] | None:
    """Tiles (by side) of polish passes beside a formed Hessian, and its item size.

    The Hessian is ``(N, N)``, ``N`` the smaller side, float64 where it fits the
    budget beside the vectors, factors and blocks, else float32 (a preconditioner);
    numpy factors it in place, torch keeps its Cholesky factor beside it. The
    passes need whole rows of the larger side. None where neither fits.
    """
    n, m = src.n, src.m
    N = min(n, m)
    if _DIRECT is False or N > _DIRECT_MAX_SIDE:
        return None
    ops = src.ops
    for itemsize in _HESSIAN_ITEMSIZES:
        hessian_bytes = itemsize * N * N * (2 if ops.torch else 1)
        try:
            entries = block_entries_for(
                n, m, src.factor_bytes + hessian_bytes, memory, ops.itemsize, want_plan
            )
        except ValueError:
            continue
        if ops.device is None or ops.device.type == "cpu":
            entries = min(entries, max(_CPU_BLOCK_ENTRIES, n, m))
        if entries >= N:
            return {0: tiles_for(n, m, entries), 1: tiles_for(m, n, entries)}, itemsize
    return None


def _sinkhorn_left(history: list, tol: float) -> float:
    """Iterations Sinkhorn would still need to reach ``tol`` at its rate of the last three."""
    if len(history) < 4:
        return 0.0
    err, then = float(history[-1][0]), float(history[-4][0])
    if not (0.0 < err < then):
        return np.inf
    return float(np.log(tol / err) / np.log(err / then) * 3.0)


# --------------------------------------------------------------------------- Newton-CG polish


class _SemiDual:
    r"""The semi-dual of one side, in passes over blocks of full rows of the other side.

    The Newton side ``s`` (0: the rows, potentials ``f``; 1: the columns, ``g``)
    has ``N`` points, potentials ``h``, log weights ``la``; the other side has ``O``
    points, log weights ``lb`` and potentials ``k(h)``, the exact soft c-transform
    of ``h``. A pass runs over blocks of whole rows of the other side, i.e. blocks
    ``E[J, :]`` of

    .. math::

        E_{ji} = \exp\big(\log a_i + (h_i + k_j - C_{ij})/\varepsilon\big)
               = P_{ij} / b_j, \qquad \textstyle\sum_i E_{ji} = 1,

    so that every column sum, row sum and product below is a sum of exact plan
    entries (no entry exceeds 1, none under- or overflows at any ``reg``).
    """

    def __init__(self, src: BlockCost, s: int, la: Any, lb: Any, eps: float, tiles) -> None:
        ops = src.ops
        self.src, self.s, self.eps, self.ops = src, s, eps, ops
        self.N, self.O = (src.n, src.m) if s == 0 else (src.m, src.n)
        self.la, self.lb = la, lb
        self.pos_a, self.pos_b = la > -np.inf, lb > -np.inf
        self.a, self.b = ops.exp(la), ops.exp(lb)
        self.bi = tiles[1 - s][0]
        #: The formed Hessian's buffer (N, N) where the polish forms it (None: CG).
        self.W: Any = None

    def evaluate(self, h: Any) -> tuple[Any, Any, Any, float]:
        """One pass at ``h`` (N,): ``(k, r, d, J)``.

        ``k`` (O,) is the exact c-transform of ``h`` (a running maximum per row of
        ``E``), ``r`` (N,) the Newton side's marginal of the plan ``(h, k)`` (the
        other side's marginal is exact), ``d`` (N,) the sums ``sum_j P_ij^2 / b_j``
        and ``J = <a, h> + <b, k>`` the semi-dual. Where :attr:`W` holds a buffer,
        the same pass forms ``W = P diag(1/b) P^T = sum_j b_j E_j: E_j:^T`` in it
        (numpy: its upper triangle, the lower one left 0; torch: all of it), and
        ``d`` is None (the formed Hessian gives its diagonal).
        """
        ops, eps = self.ops, self.eps
        exponent, row_const, shift = self.src.prepare(1 - self.s, h / eps + self.la, 1.0 / eps)
        k = ops.full(self.O, 0.0)
        r = ops.full(self.N, 0.0)
        W = self.W
        d = None if W is not None else ops.full(self.N, 0.0)
        if W is not None:
            ops.zero_(W)
            sqrt_b = self.b**0.5
        for i0 in range(0, self.O, self.bi):
            i1 = min(i0 + self.bi, self.O)
            Z = exponent(i0, i1, 0, self.N)
            mz = ops.rowmax(Z)
            S = ops.shifted_exp_rowsum(Z, mz)
            lse = mz + ops.log(S) + shift
            if row_const is not None:
                lse = lse + row_const[i0:i1]
            k[i0:i1] = -eps * lse
            if W is None:
                w = self.b[i0:i1] / S
                r += ops.weighted_colsum(w, Z)
                d += ops.weighted_colsum(w / S, ops.square_(Z))
            else:
                # Q_ji = sqrt(b_j) E_ji: r = sqrt(b) Q, W = Q^T Q
                Q = ops.scale_rows_(Z, sqrt_b[i0:i1] / S)
                r += ops.weighted_colsum(sqrt_b[i0:i1], Q)
                ops.gram_add_(W, Q)
        J = self.value(h, k)
        return k, r, d, J

    def value(self, h: Any, k: Any) -> float:
        ops = self.ops
        return ops.dot(self.a, ops.where(self.pos_a, h, 0.0)) + ops.dot(
            self.b, ops.where(self.pos_b, k, 0.0)
        )

    def hessian_times(self, h: Any, k: Any) -> Callable[[Any], Any]:
        """``p -> sum_j P_ij (sum_l P_lj p_l) / b_j`` at ``(h, k)``: one pass per product.

        With the Newton side's marginal ``r``, ``r * p`` minus this is ``eps`` times
        the semi-dual's Hessian (negated) applied to ``p``.
        """
        ops, eps = self.ops, self.eps
        exponent, row_const, shift = self.src.prepare(1 - self.s, h / eps + self.la, 1.0 / eps)
        # exp(Z_ji - t_j) = E_ji: the row constants and the c-transform folded in.
        t = -(k / eps + shift)
        if row_const is not None:
            t = t - row_const

        def product(p: Any) -> Any:
            q = ops.full(self.N, 0.0)
            for i0 in range(0, self.O, self.bi):
                i1 = min(i0 + self.bi, self.O)
                Z = exponent(i0, i1, 0, self.N)
                ops.shifted_exp_rowsum(Z, t[i0:i1])
                q += ops.weighted_colsum(self.b[i0:i1] * ops.matvec(Z, p), Z)
            return q

        return product

    def factorize(self, r: Any) -> Callable[[Any], Any] | None:
        """The solver ``v -> x`` of ``(diag(r) - W) x = v`` from the formed Hessian.

        As on the dense path (:func:`occmatch._newton.hessian`), the matrix is the
        Laplacian of the weights ``W``: its diagonal is the sum of each row's
        off-diagonal weights (positive terms only; ``r_i - W_ii`` is a difference of
        nearly equal numbers at small ``reg``), its null vector 1 removed by a
        rank-one coupling of the positive-weight points (a right-hand side summing
        to zero, as the gradient does, keeps its solution), and zero-weight points
        are decoupled. A Cholesky factorisation overwrites :attr:`W` (numpy: in
        place). The solver works in ``W``'s dtype and returns float64. Returns None
        where the matrix is not numerically positive definite.
        """
        ops, W, pos = self.ops, self.W, self.pos_a
        n = self.N
        if ops.torch:
            torch = ops.tm
            diag = W.diagonal().clone()
            off = W.sum(dim=1) - diag
            keep = pos.to(W.dtype)
            coupling = float((r * pos).sum()) / max(float(pos.sum()), 1.0)
            W.neg_().add_(coupling)
            W.mul_(keep[:, None]).mul_(keep[None, :])
            damp = 1.0 + (_PRECOND_DAMPING if W.dtype == torch.float32 else 0.0)
            W.diagonal().copy_(torch.where(pos, off * damp + coupling, torch.ones_like(off)))
            L, info = torch.linalg.cholesky_ex(W)
            if int(info) != 0 or not bool(torch.isfinite(L).all()):
                return None

            def solve_torch(v: Any) -> Any:
                x = torch.cholesky_solve(v.to(L.dtype)[:, None], L)[:, 0].to(ops.vec)
                return torch.where(pos, x, torch.zeros_like(x))

            return solve_torch
        from scipy.linalg import LinAlgError, cho_factor, cho_solve

        idx = np.arange(n)
        diag = W[idx, idx].copy()
        if ops.gram_full:
            off = W.sum(axis=1) - diag
        else:
            # Upper triangle filled, lower 0: a full row sum is the row's plus the
            # column's sum, less the diagonal counted twice.
            off = W.sum(axis=1) + W.sum(axis=0) - 2.0 * diag
        coupling = float(r[pos].mean()) if bool(pos.any()) else 1.0
        np.negative(W, out=W)
        W += W.dtype.type(coupling)
        if not bool(pos.all()):
            W[~pos, :] = 0.0
            W[:, ~pos] = 0.0
        damp = 1.0 + (_PRECOND_DAMPING if W.dtype == np.float32 else 0.0)
        W[idx, idx] = np.where(pos, off * damp + coupling, 1.0)
        try:
            factor = cho_factor(W, lower=False, overwrite_a=True, check_finite=False)
        except LinAlgError:
            return None
        if not bool(np.isfinite(W[idx, idx]).all()):
            return None

        def solve_numpy(v: Any) -> Any:
            x = cho_solve(factor, v.astype(W.dtype, copy=False), check_finite=False)
            return np.where(pos, x.astype(np.float64, copy=False), 0.0)

        return solve_numpy


@dataclass
class _Polished:
    """Outcome of :func:`_polish` (internal): the potentials, passes, and the final
    pass's result when the stopping rule was met (None: back to Sinkhorn)."""

    f: Any
    g: Any
    passes: int
    result: tuple | None
    steps: int
    formed: bool = False  # it formed the Hessian (from the start or on slow CG)


@dataclass
class _PolishState:
    """The iterate of :func:`_polish` (internal): the Newton side's potentials ``h``,
    the results of the pass at them, the forcing term and the loop's counters."""

    sd: _SemiDual
    tiles: dict  # the passes' tiles (by side): the direct ones once the Hessian is formed
    h: Any
    k: Any = None
    r: Any = None
    dsq: Any = None
    J: float = 0.0
    grad: Any = None
    err: float = 0.0
    passes: int = 0
    eta: float = 0.0
    tol_local: float = 0.0
    steps: int = 0
    misses: int = 0
    since_best: int = 0
    best: float = 0.0
    exact: bool = False  # each step is the exact Newton step (a float64 Hessian)
    formed: bool = False  # the Hessian was formed (from the start or on slow CG)

    def evaluate(self, h: Any) -> tuple:
        """One pass at ``h``.

        Returns
        -------
        tuple
            ``(k, r, dsq, J, grad, err)``: :meth:`_SemiDual.evaluate`'s results, the
            semi-dual's gradient ``a - r`` (0 at zero-weight points) and its L2 norm.
        """
        sd = self.sd
        k, r, dsq, J = sd.evaluate(h)
        grad = sd.ops.where(sd.pos_a, sd.a - r, 0.0)
        return k, r, dsq, J, grad, sd.ops.norm(grad)

    def take(self, evaluated: tuple) -> None:
        """Make ``evaluated`` (an :meth:`evaluate` result) the current pass's."""
        self.k, self.r, self.dsq, self.J, self.grad, self.err = evaluated

    def potentials(self) -> tuple[Any, Any]:
        """The current potentials.

        Returns
        -------
        tuple
            ``(f, g)``: the rows' and the columns' potentials.
        """
        return (self.h, self.k) if self.sd.s == 0 else (self.k, self.h)

    def form(self, direct: tuple[dict, int]) -> None:
        """Form the Hessian from the next pass on, on the tiles of ``direct``.

        float64: exact Newton steps; float32: the preconditioner of conjugate gradients.
        """
        sd = self.sd
        self.tiles, itemsize = direct
        sd.bi = self.tiles[1 - sd.s][0]
        sd.W = sd.ops.hessian_buffer(sd.N, itemsize)
        self.exact = itemsize == 8
        self.formed = True

    def outcome(self, result: tuple | None) -> _Polished:
        """The polish's outcome at the current potentials.

        Returns
        -------
        _Polished
            The potentials, passes, steps and ``result`` (None: back to Sinkhorn).
        """
        f, g = self.potentials()
        return _Polished(f, g, self.passes, result, self.steps, self.formed)


def _polish(
    src, la, lb, f, g, eps, tiles, stop_tol, max_passes, want_plan, tick, direct=None,
    direct_after=0.0, noise=0.0,
) -> _Polished:  # fmt: skip
    """Newton-CG on the semi-dual of the smaller side from ``(f, g)``, to the stopping rule.

    Each Newton step: the gradient ``a - r`` and the semi-dual from one pass at the
    current potentials, a step from :func:`_cg` to the forcing term's accuracy, and
    a backtracking line search on the semi-dual (one pass per trial; the accepted
    trial's pass is the next step's first). Returns when the final pass meets the
    stopping rule, when ``max_passes`` passes are spent (both with the final pass's
    result), or when a step fails (with None: the caller goes back to Sinkhorn from
    the returned potentials, whose other side is the exact c-transform), or when
    the final pass has missed the stopping rule ``_POLISH_MISSES`` times, or once
    where the semi-dual's gradient was below ``_CG_TARGET`` tol (also None: the
    semi-dual's passes then resolve another rounding than the final pass measures),
    or after ``_POLISH_STALL`` steps that did not halve its best gradient norm
    within ``_STALL_NOISE`` times ``noise``, the blocks' rounding (also None).
    ``tick(passes, error)`` is called after each step.

    ``direct``, where given, is ``(tiles, itemsize)``: the tiles (by side) of
    passes that leave room for an ``(N, N)`` Hessian of that item size. Each
    evaluation then also forms the Hessian (:meth:`_SemiDual.evaluate`), and each
    step is its exact Newton step (float64: a Cholesky solve,
    :meth:`_SemiDual.factorize`), as on the dense path, or conjugate gradients
    preconditioned by its Cholesky factor (float32, where only that fits); the
    passes, the final one included, run on those tiles. A Hessian that is not
    numerically positive definite sends the rest of the polish to conjugate
    gradients preconditioned by the diagonal. With ``direct_after`` > 0 the
    polish starts with diagonally preconditioned conjugate gradients and forms
    the Hessian from the first step whose conjugate gradients took more products
    than that (the result's ``formed`` says whether it did).

    The steps: :func:`_polish_final` (the final pass), :func:`_polish_direction`
    (the Newton direction), :func:`_polish_line_search`, :func:`_polish_advance`
    (the accepted step and the next forcing term) and :func:`_polish_stalled`.
    """
    s = 0 if src.n <= src.m else 1
    laN, lbO = (la, lb) if s == 0 else (lb, la)
    ps = _PolishState(_SemiDual(src, s, laN, lbO, eps, tiles), tiles, f if s == 0 else g)
    if direct is not None and direct_after <= 0.0:
        ps.form(direct)
    ps.take(ps.evaluate(ps.h))
    ps.passes = 1
    ps.eta = _ETA_MAX
    ps.tol_local = stop_tol
    ps.best = ps.err
    while True:
        if ps.err <= ps.tol_local or ps.passes >= max_passes:
            done = _polish_final(ps, src, la, lb, eps, stop_tol, max_passes, want_plan)
            if done is not None:
                return done
        x, lin_res = _polish_direction(ps, stop_tol, max_passes, direct, direct_after)
        step = _polish_line_search(ps, x)
        if step is None:
            return ps.outcome(None)
        _polish_advance(ps, *step, lin_res)
        tick(ps.passes, ps.err)
        if _polish_stalled(ps, noise):
            # Held above tol by the blocks' rounding: back to Sinkhorn (whose own
            # window then stops the solve).
            return ps.outcome(None)


def _polish_final(ps, src, la, lb, eps, stop_tol, max_passes, want_plan) -> _Polished | None:
    """The final pass of the polish at its current potentials.

    Run where the semi-dual's gradient met the local tolerance or the passes are
    spent; where the final pass misses the stopping rule, the local tolerance is
    lowered.

    Returns
    -------
    _Polished or None
        The polish's outcome where it ends (with the final pass's result where that
        met the stopping rule or the passes are spent, else with None: back to
        Sinkhorn); None where the polish goes on.
    """
    f, g = ps.potentials()
    result = _final_pass(src, la, lb, f, g, eps, ps.tiles[0], want_plan)
    ps.passes += 1
    if result[3] <= stop_tol or ps.passes >= max_passes:
        return ps.outcome(result)
    ps.misses += 1
    if ps.misses >= _POLISH_MISSES or ps.err <= _CG_TARGET * stop_tol:
        # Missed though the semi-dual's gradient is far below tol (or again
        # and again): the final pass measures another rounding than the
        # semi-dual's passes resolve, and more steps cannot close the gap.
        return ps.outcome(None)
    # The final pass measured more than the semi-dual's pass (rounding of
    # its other side): aim lower.
    ps.tol_local = 0.5 * min(ps.tol_local, ps.err)
    return None


def _polish_direction(ps, stop_tol, max_passes, direct, direct_after) -> tuple[Any, float]:
    """The Newton direction at the current potentials.

    From the formed Hessian (an exact solve, or the preconditioner of conjugate
    gradients), else from conjugate gradients preconditioned by the Hessian's
    diagonal; slow conjugate gradients form the Hessian from the next pass on.

    Returns
    -------
    tuple
        ``(x, lin_res)``: the direction (the step is ``eps x``) and the linear
        system's residual norm (0 for an exact solve).
    """
    sd = ps.sd
    ops = sd.ops
    x = precond = None
    if sd.W is not None:
        solver = sd.factorize(ps.r)
        if solver is None:
            # Not positive definite to rounding: conjugate gradients from here,
            # on the diagonal of one more (plain) pass.
            sd.W = None
            ps.take(ps.evaluate(ps.h))
            ps.passes += 1
        elif ps.exact:
            x, lin_res = solver(ps.grad), 0.0
            if not bool(ops.isfinite(x).all()):
                x = None
                sd.W = None
                ps.take(ps.evaluate(ps.h))
                ps.passes += 1
        else:
            precond = solver
    if x is not None:
        return x, lin_res
    if precond is None:
        # The Hessian's diagonal r_i - sum_j P_ij^2 / b_j (times 1 / eps).
        precond = ops.where(sd.pos_a, ops.maximum(ps.r - ps.dsq, PRECOND_FLOOR * ps.r), 1.0)
    target = max(ps.eta * ps.err, _CG_TARGET * stop_tol)
    cg_max = min(_CG_MAX, max(1, max_passes - ps.passes - 1))
    product = sd.hessian_times(ps.h, ps.k)
    x, lin_res, cg_passes = cg(product, ps.r, ps.grad, precond, target, cg_max)
    ps.passes += cg_passes
    if direct is not None and not ps.formed and cg_passes > direct_after:
        # Slow conjugate gradients: the Hessian from the next pass on (the
        # line search's trials form it).
        ps.form(direct)
    return x, lin_res


def _polish_line_search(ps, x) -> tuple[float, Any, tuple] | None:
    """Backtracking line search on the semi-dual along the step ``d = eps x``.

    One pass per trial; a trial is accepted on Armijo's condition, or where it
    keeps the semi-dual within its rounding and lowers the gradient norm.

    Returns
    -------
    tuple or None
        ``(t, d, trial)``: the accepted step length, the step and the accepted
        trial's pass (:meth:`_PolishState.evaluate` at ``h + t d``); None where
        ``d`` is no ascent direction or no trial was accepted.
    """
    sd = ps.sd
    ops, eps = sd.ops, sd.eps
    h, J, err = ps.h, ps.J, ps.err
    d = eps * x
    slope = ops.dot(ps.grad, d)
    if not (slope > 0.0 and np.isfinite(slope)):
        return None
    rounding = _J_ROUNDING[ops.itemsize] * (
        ops.dot(sd.a, ops.where(sd.pos_a, abs(h), 0.0))
        + ops.dot(sd.b, ops.where(sd.pos_b, abs(ps.k), 0.0))
        + eps
    )
    # A step that moves a potential by more than _STEP_MAX eps leaves the
    # region where the semi-dual is near its quadratic model (at small reg,
    # an all but disconnected plan gives the Hessian a near-null direction
    # along which the full step is millions of eps): it starts shorter, as
    # the dense path bounds its Newton steps.
    longest = float(abs(x).max())
    t = 1.0 if longest <= _STEP_MAX else _STEP_MAX / longest
    for _ in range(_LINE_SEARCH):
        trial = ps.evaluate(h + t * d)
        ps.passes += 1
        J_t, err_t = trial[3], trial[5]
        if J_t >= J + _ARMIJO * t * slope or (J_t >= J - rounding and err_t < err):
            return t, d, trial
        # the maximum of the quadratic through J, its slope and J_t
        curv = t * slope - (J_t - J)
        t_new = 0.5 * slope * t * t / curv if curv > 0 else 0.5 * t
        t = min(max(t_new, 0.1 * t), 0.5 * t)
    return None


def _polish_advance(ps, t, d, trial, lin_res) -> None:
    """Take the accepted step ``t d`` (its pass ``trial``) and set the next forcing term.

    Returns
    -------
    None
        ``ps`` holds the new potentials, their pass and the forcing term.
    """
    ps.steps += 1
    err_prev = ps.err
    ps.h = ps.h + t * d
    ps.take(trial)
    # Eisenstat-Walker's first choice: how far the linear model missed the new
    # gradient (solve no better than the model predicts), safeguarded, capped.
    eta_new = abs(ps.err - lin_res) / err_prev
    floor = ps.eta ** ((1.0 + 5.0**0.5) / 2.0)
    if floor > 0.1:
        eta_new = max(eta_new, floor)
    ps.eta = min(eta_new, _ETA_MAX)


def _polish_stalled(ps, noise) -> bool:
    """Whether the polish stalled: ``_POLISH_STALL`` steps without halving its best
    gradient norm, within ``_STALL_NOISE`` times ``noise``.

    Returns
    -------
    bool
        True where the polish should go back to Sinkhorn (``ps``'s best updated).
    """
    if ps.err < 0.5 * ps.best:
        ps.best, ps.since_best = ps.err, 0
        return False
    ps.since_best += 1
    return ps.since_best >= _POLISH_STALL and ps.err <= _STALL_NOISE * noise


# --------------------------------------------------------------------------- the solve


@dataclass
class _Run:
    """The state of one blockwise solve across its stages (internal, see :func:`solve`).

    The problem (``src``, the log weights and their positive entries, the tiles), the
    schedule and stopping rule, the potentials and passes so far, the polish's
    settings and failures, and the final stage's stall and stopping-rule records.
    """

    src: BlockCost
    la: Any
    lb: Any
    pos_a: Any
    pos_b: Any
    tiles: dict
    schedule: list
    stop_tol: float
    max_iter: int
    want_plan: bool
    overrelax: bool
    report: Reporter
    f: Any
    g: Any
    n_iter: int  # passes over the blocks (each computes every block's exponent)
    polish: bool
    # The formed Hessian's tiles where it fits; used from the first polish whose
    # conjugate gradients took more products than a pass forming it costs.
    direct: tuple | None
    direct_after: float
    polish_start: float
    polish_fails: int = 0
    cooldown: int = 0  # final-stage iterations before the polish may run again
    result: tuple | None = None  # the final pass's result where it ends the solve
    stalled: bool = False
    # The final pass's misses of the stopping rule (see _final_stalled), and the
    # final stage's best marginal error before and within the current window.
    misses: list = field(default_factory=list)
    best_before: float = np.inf
    best_window: float = np.inf


@dataclass
class _Stage:
    """One stage of the schedule (internal): its ``eps`` and its iteration's state."""

    index: int
    eps: float
    final: bool
    noise: float  # the rounding of a marginal error recomputed from the stage's blocks
    omega: np.ndarray
    history: list
    it_stage: int = 0
    cooldown: int = 0  # the iteration from which a stage's polish may run again


def _solve_tiles(src: BlockCost, memory: int, want_plan: bool) -> dict:
    """The tiles (by side) of the passes within ``memory``.

    Returns
    -------
    dict
        Side (0: rows, 1: columns) -> ``(block rows, block columns)``.
    """
    ops = src.ops
    n, m = src.n, src.m
    entries = block_entries_for(n, m, src.factor_bytes, memory, ops.itemsize, want_plan)
    if ops.device is None or ops.device.type == "cpu":
        entries = min(entries, max(_CPU_BLOCK_ENTRIES, n, m))
    return {0: tiles_for(n, m, entries), 1: tiles_for(m, n, entries)}


def solve(
    src: BlockCost,
    a: np.ndarray,
    b: np.ndarray,
    reg: float,
    *,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool = True,
    init_f: ArrayLike | None = None,
    memory: int,
    want_plan: bool = False,
    progress: ProgressOption = False,
    polish: bool | None = None,
) -> sched.Outcome:
    """Solve one entropic OT problem on the blocks of ``src``; see the module notes.

    ``a`` (n,) and ``b`` (m,) are float64 weight vectors (numpy, checked), ``init_f``
    None or row potentials (n,) in the result's convention. ``polish`` turns the
    Newton-CG polish of the final stage on or off (None: ``_POLISH``, on).
    ``max_iter`` caps the passes: the solve stops at the first check after
    ``max_iter`` passes (the iteration in progress and the final pass may add a few).

    The steps: :func:`occmatch._schedule.run_stages` over the schedule, with
    :func:`_run_stage` for each stage and :func:`_cut_short` where the passes end it
    early, and :func:`_solved` for the result.
    """
    ops = src.ops
    n, m = src.n, src.m
    tiles = _solve_tiles(src, memory, want_plan)
    la, lb = ops.log(ops.asvec(a)), ops.log(ops.asvec(b))
    pos_a, pos_b = la > -np.inf, lb > -np.inf
    report = Reporter(progress, n, m)
    w_norm = max(float(np.linalg.norm(a)), float(np.linalg.norm(b)))

    warm = init_f is not None
    spread_pass = src.spread is None
    spread = spread_of(src, tiles[0])
    stop_tol = max(tol, precision_floor(ops.itemsize, spread, reg, w_norm))
    schedule = sched.eps_schedule(reg, lambda: spread, eps_scaling, warm)

    f = ops.asvec(init_f) if warm else ops.full(n, 0.0)
    n_iter = 1 + spread_pass
    g = _lse_pass(src, 1, f / schedule[0] + la, schedule[0], tiles[1])
    if polish is None:
        polish = _POLISH
    # The polish needs blocks of whole rows of the larger side.
    polish = polish and tiles[0 if n > m else 1][1] == min(n, m)
    run = _Run(
        src=src,
        la=la,
        lb=lb,
        pos_a=pos_a,
        pos_b=pos_b,
        tiles=tiles,
        schedule=schedule,
        stop_tol=stop_tol,
        max_iter=max_iter,
        want_plan=want_plan,
        overrelax=overrelax,
        report=report,
        f=f,
        g=g,
        n_iter=n_iter,
        polish=polish,
        direct=_direct_tiles(src, memory, want_plan) if polish else None,
        direct_after=0.0 if _DIRECT else max(_DIRECT_MIN_CG, min(n, m) / _GRAM_PASSES),
        polish_start=_POLISH_START * w_norm,
    )

    def run_stage(index: int, eps: float, final: bool, budget: int) -> int:
        # (budget: the stage's end is stage_over's, at STAGE_ITERS or the solve's passes)
        noise = _NOISE[ops.itemsize] * spread / eps * w_norm
        _run_stage(run, _Stage(index, eps, final, noise, np.ones(1), []))
        return run.n_iter

    eps = sched.run_stages(schedule, max_iter, run_stage, lambda eps: _cut_short(run, eps))
    return _solved(run, eps, reg)


def _run_stage(run: _Run, st: _Stage) -> None:
    """Iterate one stage of the schedule until it ends (its tolerance, its polish, or
    the passes), updating ``run`` in place."""
    while True:
        w = float(st.omega[0])
        err = _sinkhorn_iteration(run, st, w)
        st.it_stage += 1
        st.history.append(np.array([err]))
        run.report(st.index, len(run.schedule), st.eps, run.n_iter, err)
        done = _final_stage_step(run, st, err, w) if st.final else _stage_step(run, st, err)
        if done:
            return


def _cut_short(run: _Run, eps: float) -> None:
    """The budget ran out before the schedule reached reg: the outcome is this stage's,
    at its larger ``eps`` (``run.result`` its final pass; the later stages would get
    one iteration each)."""
    run.result = _final_pass(
        run.src, run.la, run.lb, run.f, run.g, eps, run.tiles[0], run.want_plan
    )
    run.n_iter += 1


def _sinkhorn_iteration(run: _Run, st: _Stage, w: float) -> float:
    """One Sinkhorn iteration at the stage's eps, over-relaxed by ``w``.

    One fused pass where the blocks hold whole rows (from the stage's second
    iteration on, where it succeeds), else two passes (rows, then columns).

    Returns
    -------
    float
        The marginal error (the larger of the rows' and the columns' L2 errors)
        of the plan before each side's update; ``run``'s potentials and passes
        updated.
    """
    src, tiles, eps = run.src, run.tiles, st.eps
    ops = src.ops
    la, lb, pos_a, pos_b = run.la, run.lb, run.pos_a, run.pos_b
    f, g = run.f, run.g
    fused = None
    if st.it_stage > 0 and tiles[0][1] == src.m:
        fused = _fused_iteration(src, f, g, la, lb, pos_b, eps, w, tiles[0][0])
        run.n_iter += 1
    if fused is not None:
        f, rows, cols = fused
        err_r = ops.norm(rows - ops.exp(la))
        err_c = ops.norm(cols - ops.exp(lb))
        with np.errstate(divide="ignore", invalid="ignore"):
            g_new = g - eps * (ops.log(cols) - lb)
        g_new = ops.where(pos_b, g_new, g)
        g = g_new if w == 1.0 else g + w * (g_new - g)
    else:
        f_new = _lse_pass(src, 0, g / eps + lb, eps, tiles[0])
        # Row sums of the current plan: a_i exp((f_i - f_new_i) / eps).
        rows = ops.where(pos_a, ops.exp(la + (f - f_new) / eps), 0.0)
        err_r = ops.norm(rows - ops.exp(la))
        f = f_new if w == 1.0 else f + w * (f_new - f)
        g_new = _lse_pass(src, 1, f / eps + la, eps, tiles[1])
        cols = ops.where(pos_b, ops.exp(lb + (g - g_new) / eps), 0.0)
        err_c = ops.norm(cols - ops.exp(lb))
        g = g_new if w == 1.0 else g + w * (g_new - g)
        run.n_iter += 2
    run.f, run.g = f, g
    return max(err_r, err_c)


def _run_polish(run: _Run, st: _Stage, tol: float, want_plan: bool) -> _Polished:
    """The Newton-CG polish from the current potentials, to ``tol``.

    Returns
    -------
    _Polished
        The polish's outcome; ``run``'s potentials, passes and ``direct_after``
        updated from it.
    """
    out = _polish(
        run.src, run.la, run.lb, run.f, run.g, st.eps, run.tiles, tol, run.max_iter - run.n_iter,
        want_plan,
        lambda p, e, n0=run.n_iter, i=st.index, ep=st.eps: run.report(
            i, len(run.schedule), ep, n0 + p, e
        ),
        run.direct, run.direct_after, st.noise,
    )  # fmt: skip
    run.f, run.g, run.n_iter = out.f, out.g, run.n_iter + out.passes
    if out.formed:
        run.direct_after = 0.0
    return out


def _stage_step(run: _Run, st: _Stage, err: float) -> bool:
    """The end of an iteration of a stage before the last: its tolerance, its polish.

    Returns
    -------
    bool
        True where the stage ends (its tolerance met by the iteration or a polish,
        out of iterations or passes).
    """
    n_iter, max_iter = run.n_iter, run.max_iter
    if sched.stage_over(err, run.stop_tol, st.it_stage, sched.STAGE_ITERS, n_iter, max_iter):
        return True
    stage_tol = max(run.stop_tol, sched.STAGE_TOL)
    if (
        run.polish
        and _POLISH_STAGES
        and st.it_stage >= st.cooldown
        and err <= run.polish_start
        and _sinkhorn_left(st.history, stage_tol) > _POLISH_UNLESS
    ):
        if _run_polish(run, st, stage_tol, False).result is not None:
            return True
        st.cooldown = st.it_stage + _POLISH_COOLDOWN
        st.omega, st.history = np.ones(1), []
    return False


def _final_stage_step(run: _Run, st: _Stage, err: float, w: float) -> bool:
    """The end of an iteration of the final stage: the polish, the stall check, the
    stopping rule and the over-relaxation's update.

    Returns
    -------
    bool
        True where the solve ends (``run.result`` then holds its final pass's result).
    """
    run.cooldown = max(run.cooldown - 1, 0)
    if (
        run.polish
        and not run.cooldown
        and run.stop_tol < err <= run.polish_start
        and run.n_iter < run.max_iter
        and _sinkhorn_left(st.history, run.stop_tol) > _POLISH_UNLESS
    ):
        out = _run_polish(run, st, run.stop_tol, run.want_plan)
        if out.result is not None:
            run.result = out.result
            return True
        # A failed step: Sinkhorn from the polish's potentials, its columns
        # exact; the polish again after _POLISH_COOLDOWN more iterations.
        run.polish_fails += 1
        run.cooldown = _POLISH_COOLDOWN * run.polish_fails
        run.polish = run.polish_fails < _POLISH_TRIES
        st.omega, st.history, st.it_stage = np.ones(1), [], 1
        return False
    _update_stalled(run, st, err)
    if _stopping_rule(run, st, err, w):
        return True
    if run.overrelax:
        st.omega = sched.relaxation(st.omega, st.history, st.it_stage)
    return False


def _update_stalled(run: _Run, st: _Stage, err: float) -> None:
    """The stall check, at the end of each window of final-stage iterations.

    A solve held above the tolerance by its blocks' rounding: no new best marginal
    error for a window of iterations, near the noise.

    Returns
    -------
    None
        ``run.stalled`` and the window's best errors updated.
    """
    run.best_window = min(run.best_window, err)
    if st.it_stage % _STALL_WINDOW == 0:
        run.stalled = (
            run.stop_tol < err <= _STALL_NOISE * st.noise
            and run.best_window > _STALL_GAIN * run.best_before
        )
        run.best_before, run.best_window = min(run.best_before, run.best_window), np.inf


def _stopping_rule(run: _Run, st: _Stage, err: float, w: float) -> bool:
    """The stopping rule of the final stage, on the plan returned.

    Where the iteration met the tolerance, is out of passes or stalled, the final
    pass measures both marginals; its misses are recorded for :func:`_final_stalled`.

    Returns
    -------
    bool
        True where the solve ends (``run.result`` holds the final pass's result).
    """
    stop_tol, max_iter = run.stop_tol, run.max_iter
    if (run.n_iter >= max_iter or run.stalled) and err > stop_tol and w != 1.0:
        # Out of passes after an over-relaxed update, whose plan has neither
        # marginal exact: a plain column update (one pass) makes the returned
        # plan's column marginal b and its mass one.
        run.g = _lse_pass(run.src, 1, run.f / st.eps + run.la, st.eps, run.tiles[1])
        run.n_iter += 1
    if not sched.final_stop(err, stop_tol, run.n_iter, max_iter, run.stalled):
        return False
    run.result = _final_pass(
        run.src, run.la, run.lb, run.f, run.g, st.eps, run.tiles[0], run.want_plan
    )
    run.n_iter += 1
    if sched.final_stop(run.result[3], stop_tol, run.n_iter, max_iter, run.stalled):
        return True
    run.misses.append(run.result[3])
    if _final_stalled(run.misses):
        # The iteration keeps meeting tol, the plan measured does not:
        # the rounding of the iteration's blocks is above tol.
        run.stalled = True
        return True
    run.result = None
    return False


def _solved(run: _Run, eps: float, reg: float) -> sched.Outcome:
    """The solve's result from its last stage (at ``eps``) and final pass.

    Zero-weight points (no mass in the plan, so nothing changes): their potentials
    are the soft c-transforms of the other side's, as on the dense path.

    Returns
    -------
    Outcome
        The value, objective, plan, potentials, passes and convergence.
    """
    src, tiles, pos_a, pos_b = run.src, run.tiles, run.pos_a, run.pos_b
    ops = src.ops
    f, g, n_iter, stop_tol = run.f, run.g, run.n_iter, run.stop_tol
    value, objective, plan, error = run.result
    if not bool(pos_a.all()):
        f_ct = _lse_pass(src, 0, g / eps + run.lb, eps, tiles[0])
        f = ops.where(pos_a, f, 0.0) + ops.where(pos_a, 0.0, f_ct)
        n_iter += 1
    if not bool(pos_b.all()):
        g_ct = _lse_pass(src, 1, f / eps + run.la, eps, tiles[1])
        g = ops.where(pos_b, g, 0.0) + ops.where(pos_b, 0.0, g_ct)
        n_iter += 1
    run.report.done(n_iter, error)
    return sched.Outcome(
        value=value,
        objective=objective,
        plan=plan,
        f=f,
        g=g,
        n_iter=n_iter,
        error=error,
        tol=stop_tol,
        reg=float(eps),
        converged=sched.converged(error, stop_tol, eps, reg),
        stalled=run.stalled and error > stop_tol,
    )
