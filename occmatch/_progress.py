"""Progress reports of a long solve: the :class:`Progress` record and its reporter.

A leaf module (it imports nothing of occmatch), so that the type aliases of
:mod:`occmatch._typing` can name :class:`Progress` without an import circle.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["PROGRESS_AFTER", "Progress", "Reporter", "print_progress"]

#: Seconds before the first progress report, and between reports.
PROGRESS_AFTER = 2.0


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
        Passes over the blocks so far (all stages; see :mod:`occmatch.bounded`).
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


class Reporter:
    """Reports a solve's progress after ``PROGRESS_AFTER`` seconds, then every as many.

    ``progress`` False: nothing; True: a line on ``sys.stderr``; a callable: called
    with a :class:`Progress`.
    """

    def __init__(self, progress: bool | Callable[[Progress], Any] | None, n: int, m: int) -> None:
        self.sink: Callable[[Progress], None] | None
        if progress is True:
            self.sink = print_progress
        elif progress is False or progress is None:
            self.sink = None
        else:
            self.sink = progress
        self.n, self.m = n, m
        self.start = time.perf_counter()
        self.next = self.start + PROGRESS_AFTER
        self.last: tuple = (1, 1, 0.0)
        self.reported = False

    def __call__(self, stage: int, n_stages: int, eps: float, n_iter: int, err: float) -> None:
        """Report where the solve is (stage from 0), if the time for a report has come."""
        if self.sink is None:
            return
        self.last = (stage + 1, n_stages, eps)
        now = time.perf_counter()
        if now >= self.next:
            self.next = now + PROGRESS_AFTER
            self.reported = True
            self.sink(Progress(self.n, self.m, *self.last, n_iter, err, now - self.start, False))

    def done(self, n_iter: int, err: float) -> None:
        """The final report, made only where an earlier one was."""
        if self.sink is not None and self.reported:
            elapsed = time.perf_counter() - self.start
            self.sink(Progress(self.n, self.m, *self.last, n_iter, err, elapsed, True))


def print_progress(p: Progress) -> None:
    """Write the report ``p`` as one line on ``sys.stderr``."""
    state = "done" if p.done else f"stage {p.stage}/{p.n_stages} (reg {p.reg:.3g})"
    print(
        f"occmatch sinkhorn {p.n} x {p.m}: {state}, pass {p.n_iter}, "
        f"marginal error {p.error:.2e}, {p.elapsed:.0f} s",
        file=sys.stderr,
        flush=True,
    )
