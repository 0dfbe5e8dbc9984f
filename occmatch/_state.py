"""The iteration state of one epsilon stage of a chunk of padded problems.

:class:`State` holds, for the problems of a chunk still being iterated (one row
each), the problem (its kernel, weights and masks), the potentials and scalings,
the schedule's progress (over-relaxation, error history, what is recorded) and the
Newton polish's diagnostics; :meth:`State.compact` drops the finished problems from
all of them. The iteration itself is :mod:`occmatch._iteration`; the Newton polish,
which reads and writes the same state, is :mod:`occmatch._newton`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from occmatch import _kernels as kern

#: The Newton polish forms its Hessian while the smaller side has at most this many
#: points (it costs n^2 m, about n Sinkhorn iterations); beyond, it solves by conjugate
#: gradients and the state holds no Hessian (occmatch._newton).
NEWTON_MAX_SIDE = 1024

__all__ = [
    "ABSORB_HI",
    "ABSORB_LO",
    "Duals",
    "Polish",
    "Problem",
    "StageProgress",
    "State",
    "workspace",
]

#: Scalings outside [ABSORB_LO, ABSORB_HI] are absorbed into the potentials.
ABSORB_HI, ABSORB_LO = float(np.exp(kern.ABSORB_LOG)), float(np.exp(-kern.ABSORB_LOG))


def workspace(buffer: np.ndarray, n: int, m: int) -> np.ndarray:
    """A contiguous ``(n, m)`` view of the front of a flat buffer.

    Elementwise operations on contiguous arrays run several times faster than on a
    problem's block of the padded kernel array (rows strided by the padded width).
    """
    return buffer[: n * m].reshape(n, m)


# Metadata of the per-problem fields of State: the axes after the problem axis,
# which compaction crops to the live problems' shape (n, m).
_PER_PROBLEM = {"axes": ""}  # one value per problem, (B,)
_PER_ROW = {"axes": "n"}  # (B, n)
_PER_COLUMN = {"axes": "m"}  # (B, m)
_PER_ENTRY = {"axes": "nm"}  # (B, n, m)
_PER_ROW_PAIR = {"axes": "nn"}  # (B, n, n)
_HISTORY = {"axes": "history"}  # a list of (B,) arrays, one per past iteration


@dataclass(eq=False)
class Problem:
    """The problems of the chunk still live: their costs, kernels, weights, masks and
    the stage's regularisation."""

    costs: list  # the chunk's costs, (n_k, m_k) each (not padded, indexed by alive)
    sizes: np.ndarray  # their shapes (B, 2)
    alive: np.ndarray = field(metadata=_PER_PROBLEM)  # indices of the live problems in the chunk
    K: np.ndarray = field(metadata=_PER_ENTRY)  # stabilised kernels exp((F + G - C) / eps)
    a: np.ndarray = field(metadata=_PER_ROW)  # row weights, 0 on padding
    b: np.ndarray = field(metadata=_PER_COLUMN)  # column weights, 0 on padding
    row_ok: np.ndarray = field(metadata=_PER_ROW)  # rows of positive weight
    col_ok: np.ndarray = field(metadata=_PER_COLUMN)  # columns of positive weight
    a_fill: np.ndarray = field(metadata=_PER_ROW)  # a, and TINY off the problem's rows
    b_fill: np.ndarray = field(metadata=_PER_COLUMN)  # b, and TINY off the problem's columns
    inv_sqrt_b: np.ndarray = field(metadata=_PER_COLUMN)  # 1 / sqrt(b), 0 off the columns
    b_log_b: np.ndarray = field(metadata=_PER_PROBLEM)  # sum_j b_j log b_j
    eps: np.ndarray = field(metadata=_PER_PROBLEM)  # regularisation of the stage
    # Kernels with entries truncated to zero are rebuilt from the cost on
    # absorption (so that entries can come back as the potentials move); the others
    # are rescaled.
    truncated: np.ndarray = field(metadata=_PER_PROBLEM)
    plans: bool = True  # record the plans (else values and marginals from K v, K^T u)
    scratch: np.ndarray | None = None  # one problem's (n, m) workspace, made on first use


@dataclass(eq=False)
class Duals:
    """The potentials absorbed so far, the scalings on top of them and the kernel products."""

    F: np.ndarray = field(metadata=_PER_ROW)  # absorbed row potentials (cost units)
    G: np.ndarray = field(metadata=_PER_COLUMN)  # absorbed column potentials
    u: np.ndarray = field(metadata=_PER_ROW)  # row scalings
    v: np.ndarray = field(metadata=_PER_COLUMN)  # column scalings
    Kv: np.ndarray = field(metadata=_PER_ROW)  # K v
    KTu: np.ndarray | None = field(metadata=_PER_COLUMN)  # K^T u, floored (set each iteration)


@dataclass(eq=False)
class StageProgress:
    """Where the stage is: the over-relaxation, the error history, what is recorded."""

    omega: np.ndarray = field(metadata=_PER_PROBLEM)  # over-relaxation
    history: list = field(metadata=_HISTORY)  # marginal errors of past iterations
    recorded: np.ndarray = field(metadata=_PER_PROBLEM)  # finished and stored in the output


@dataclass(eq=False)
class Polish:
    """The Newton polish's state and diagnostics (:mod:`occmatch._newton`)."""

    cooldown: np.ndarray = field(metadata=_PER_PROBLEM)  # iterations before Newton again
    newton: np.ndarray = field(metadata=_PER_PROBLEM)  # in Newton mode
    polished: np.ndarray = field(metadata=_PER_PROBLEM)  # took a Newton step last iteration
    lam: np.ndarray = field(
        metadata=_PER_PROBLEM
    )  # Levenberg-Marquardt damping of the Newton steps
    saved_f: np.ndarray = field(metadata=_PER_ROW)  # row potentials where the last step started
    saved_g: np.ndarray = field(metadata=_PER_COLUMN)  # column potentials there
    J: np.ndarray = field(metadata=_PER_PROBLEM)  # semi-dual objective at this iteration
    saved_J: np.ndarray = field(metadata=_PER_PROBLEM)  # semi-dual objective where the step started
    polish_err: np.ndarray = field(
        metadata=_PER_PROBLEM
    )  # semi-dual gradient norm at the last step
    fresh: np.ndarray = field(metadata=_PER_PROBLEM)  # that step formed a new Hessian
    has_hessian: np.ndarray = field(metadata=_PER_PROBLEM)  # hess holds a usable Hessian
    hess: np.ndarray = field(metadata=_PER_ROW_PAIR)  # semi-dual Hessians (see _newton.hessian)
    hess_r: np.ndarray = field(metadata=_PER_ROW)  # their damping scale, the row marginals
    cooling: bool = False  # whether any cooldown is positive


@dataclass(eq=False)
class State:
    """The arrays of one epsilon stage of a chunk, compacted as problems finish.

    Four parts, by what they hold: :class:`Problem`, :class:`Duals`,
    :class:`StageProgress` and :class:`Polish`. Every per-problem field of them (its
    metadata names its axes, ``_PER_ROW`` and so on) has the live problems on its
    first axis; :meth:`compact` drops the finished ones from all of them.
    """

    problem: Problem
    duals: Duals
    stage: StageProgress
    polish: Polish

    def workspace(self, n: int, m: int) -> np.ndarray:
        """A contiguous ``(n, m)`` scratch array for one problem at a time (not zeroed)."""
        if self.problem.scratch is None:
            self.problem.scratch = np.empty(self.problem.K.shape[1] * self.problem.K.shape[2])
        return workspace(self.problem.scratch, n, m)

    @classmethod
    def start(cls, costs, sizes, K, low, a, b, row_ok, col_ok, F, G, eps_s, plans) -> State:
        """The state at the start of a stage: the stage's kernels ``K``, scalings one.

        ``low`` (B,) counts each problem's kernel entries below the floor (on its
        own entries, masked ones included).
        """
        B = len(costs)
        b_fill = np.where(col_ok, b, kern.TINY)
        # Entries of zero-weight rows and columns are masked to 0 and never come back.
        masked = sizes.prod(axis=1) - row_ok.sum(axis=1) * col_ok.sum(axis=1)
        problem = Problem(
            costs=costs,
            sizes=sizes,
            alive=np.arange(B),
            K=K,
            a=a,
            b=b,
            row_ok=row_ok,
            col_ok=col_ok,
            a_fill=np.where(row_ok, a, kern.TINY),
            b_fill=b_fill,
            inv_sqrt_b=np.where(col_ok, 1.0 / np.sqrt(b_fill), 0.0),
            b_log_b=np.einsum("bj,bj->b", b, np.log(b_fill)),
            eps=np.full(B, eps_s),
            truncated=low > masked,
            plans=plans,
        )
        duals = Duals(
            F=F,
            G=G,
            u=np.ones_like(F),
            v=np.ones_like(G),
            Kv=kern.kernel_times(K, np.ones_like(G)),
            KTu=None,
        )
        stage = StageProgress(omega=np.ones(B), history=[], recorded=np.zeros(B, dtype=bool))
        polish = Polish(
            cooldown=np.zeros(B, dtype=np.int64),
            newton=np.zeros(B, dtype=bool),
            polished=np.zeros(B, dtype=bool),
            lam=np.zeros(B),
            saved_f=np.zeros_like(F),
            saved_g=np.zeros_like(G),
            J=np.full(B, -np.inf),
            saved_J=np.full(B, -np.inf),
            polish_err=np.full(B, np.inf),
            fresh=np.zeros(B, dtype=bool),
            has_hessian=np.zeros(B, dtype=bool),
            # (beyond NEWTON_MAX_SIDE rows no Hessian is formed: conjugate gradients)
            hess=np.zeros((B, *(2 * (F.shape[1] if F.shape[1] <= NEWTON_MAX_SIDE else 0,)))),
            hess_r=np.ones_like(F),
        )
        return cls(problem, duals, stage, polish)

    def absorb(self, which: np.ndarray) -> None:
        """Carry the scalings of the selected problems into their potentials and kernels.

        ``exp((F + eps log u + G + eps log v - C) / eps) = u_i K_ij v_j``: the kernel is
        rescaled in place rather than rebuilt from the cost (two products instead of an
        exponential, and no rounding of ``(F + G - C) / eps`` in the exponent).
        """
        eps = self.problem.eps[which, None]
        self.duals.F[which] += eps * np.log(self.duals.u[which])
        self.duals.G[which] += eps * np.log(self.duals.v[which])
        for j in np.flatnonzero(which):
            if self.problem.truncated[j]:
                k = self.problem.alive[j]
                n_k, m_k = self.problem.sizes[k]
                kern.stabilised_kernel(
                    self.problem.K[j, :n_k, :m_k],
                    self.problem.costs[k],
                    self.duals.F[j, :n_k],
                    self.duals.G[j, :m_k],
                    self.problem.eps[j],
                    self.problem.row_ok[j, :n_k],
                    self.problem.col_ok[j, :m_k],
                )
            elif kern.rescale_kernel(self.problem.K[j], self.duals.u[j], self.duals.v[j]):
                self.problem.truncated[j] = True
            self.duals.Kv[j] = self.problem.K[j].sum(axis=1)  # K v with v = 1
        self.duals.u[which], self.duals.v[which] = 1.0, 1.0

    def absorb_if_large(self) -> None:
        """Absorb the problems whose scalings left ``[ABSORB_LO, ABSORB_HI]``."""
        # |log x| > ABSORB_LOG, without taking logs of the whole batch.
        hi, lo = ABSORB_HI, ABSORB_LO
        u, v = self.duals.u, self.duals.v
        if u.max() <= hi and u.min() >= lo and v.max() <= hi and v.min() >= lo:
            return
        big = (self.duals.u.max(axis=1) > hi) | (self.duals.u.min(axis=1) < lo)
        big |= (self.duals.v.max(axis=1) > hi) | (self.duals.v.min(axis=1) < lo)
        if big.any():
            self.absorb(big)

    def compact(self, sizes: np.ndarray) -> np.ndarray:
        """Drop the recorded problems and crop the padding; returns the kept order.

        The live problems move to the front of the batch: those beyond its new
        length fill the slots of recorded ones, so that only their kernels are
        copied, within the kernel array itself (the kernel becomes a view of its
        front, cropped to the largest live problem's shape ``(n, m)``). Every other
        per-problem field is indexed by the returned order (the live problems'
        positions before compaction) and cropped to ``(n, m)``; the history keeps
        its last 11 entries (all that the over-relaxation reads).
        """
        keep = ~self.stage.recorded
        k = int(keep.sum())
        order = np.arange(k)
        holes = np.flatnonzero(~keep[:k])
        fillers = np.flatnonzero(keep[k:]) + k
        order[holes] = fillers
        n, m = sizes[self.problem.alive[order]].max(axis=0)
        for h, f in zip(holes, fillers, strict=True):
            self.problem.K[h, :n, :m] = self.problem.K[f, :n, :m]
        self.problem.K = self.problem.K[:k, :n, :m]
        crop = {
            "": (),
            "n": (slice(n),),
            "m": (slice(m),),
            "nn": (slice(n), slice(n)),
        }
        for part in (self.problem, self.duals, self.stage, self.polish):
            for f in fields(part):
                axes = f.metadata.get("axes")
                x = getattr(part, f.name)
                if axes is None or x is None or axes == "nm":
                    continue
                if axes == "history":
                    setattr(part, f.name, [h[order] for h in x[-11:]])
                else:
                    setattr(part, f.name, x[(order, *crop[axes])])
        return order
