"""Batching of the Sinkhorn solver: problems grouped into padded chunks.

:func:`solve` takes float64 problems of any sizes, transposes the tall ones (so
that the Newton polish works on the smaller side), converts warm starts to the
solver's internal potentials, groups the problems into chunks of similar padded
shape (:func:`chunks`) and solves each chunk with
:func:`occmatch._iteration.solve_chunk`.
"""

from __future__ import annotations

import numpy as np

from occmatch import _iteration
from occmatch._schedule import Outcome

#: Bytes of one chunk of the batched solver: its padded kernel and cost (8 bytes each).
_CHUNK_BYTES = 64 * 2**20
#: A chunk that already holds this many padded kernel entries is closed before a
#: problem whose own kernel is smaller than the chunk's by more than _PAD_RATIO:
#: below it, one more chunk's per-iteration Python overhead costs more than the
#: padding saved.
_CHUNK_MIN_ENTRIES = 2**18
_PAD_RATIO = 1.3


def chunks(shapes: list[tuple[int, int]]) -> list[list[int]]:
    """Group problems of the given shapes into chunks; returns their indices.

    Problems are taken largest first; a chunk ends at the memory bound
    (``_CHUNK_BYTES``) or, once it holds enough work to amortise its overhead
    (``_CHUNK_MIN_ENTRIES``), before a problem that padding to the chunk's shape
    would inflate by more than ``_PAD_RATIO``.
    """
    order = sorted(range(len(shapes)), key=lambda k: shapes[k][0] * shapes[k][1], reverse=True)
    groups = []
    start = 0
    while start < len(order):
        n_max, m_max = shapes[order[start]]
        stop = start + 1
        while stop < len(order):
            n_k, m_k = shapes[order[stop]]
            n_new, m_new = max(n_max, n_k), max(m_max, m_k)
            if (stop - start + 1) * n_new * m_new * 16 > _CHUNK_BYTES:
                break
            if (
                n_new * m_new > _PAD_RATIO * n_k * m_k
                and (stop - start) * n_max * m_max >= _CHUNK_MIN_ENTRIES
            ):
                break
            n_max, m_max, stop = n_new, m_new, stop + 1
        groups.append(order[start:stop])
        start = stop
    return groups


def solve(
    costs: list[np.ndarray],
    a_list: list[np.ndarray],
    b_list: list[np.ndarray],
    reg: float,
    max_iter: int,
    tol: float,
    eps_scaling: bool | None,
    overrelax: bool,
    init_f: list[np.ndarray | None] | None = None,
    plans: bool = True,
    allow_coarser: bool = False,
) -> list[Outcome]:
    """Solve float64 problems, chunked by padded size; returns one Outcome each.

    Problems with more rows than columns are solved transposed, so that the
    Newton polish always works on the smaller side.

    ``init_f`` holds, per problem, None or row potentials to start from (in the
    convention of the returned ``f``), converted here to the solver's internal
    potentials ``f + reg log a`` on the problem's own side: ("rows", F0) or, for a
    transposed problem, ("cols", G0).

    Without ``plans`` the returned plans are None (values, objectives, potentials
    and errors as with them; see :func:`occmatch._iteration.solve_chunk`).

    Raises :class:`occmatch._iteration.EpsilonScalingError` where ``max_iter`` ran
    out before the epsilon-scaling schedule reached ``reg``, unless ``allow_coarser``
    (each outcome's ``reg`` then says which regularisation it belongs to).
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
    out: list[Outcome | None] = [None] * len(costs)
    for idx in chunks([c.shape for c in costs]):
        problems = ([costs[k] for k in idx], [a_list[k] for k in idx], [b_list[k] for k in idx])
        settings = (reg, max_iter, tol, eps_scaling, overrelax)
        solved = _iteration.solve_chunk(problems, settings, [init[k] for k in idx], plans)
        for k, s in zip(idx, solved, strict=True):
            if flip[k]:
                s.plan, s.f, s.g = None if s.plan is None else s.plan.T, s.g, s.f
            out[k] = s
    _iteration.check_schedule([s.reg for s in out], reg, max_iter, allow_coarser)
    return out  # type: ignore[return-value]
