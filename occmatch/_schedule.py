"""The epsilon-scaling schedule and the over-relaxation rule that every solver shares.

Both solvers, the dense batched iteration (:mod:`occmatch._iteration`) and the
bounded-memory one (:mod:`occmatch._online`), anneal the regularisation by the same
schedule, end a stage by the same rule and adapt the over-relaxation the same way;
this module is where those rules and their constants are written, and the solvers
supply only their kernel operations around them.

- :func:`run_stages`: the stage loop itself, each solver supplying the iteration of one
  stage and what its outcome is when the solve's budget ends the schedule early;
- :func:`eps_schedule`: the stages' regularisations, from the cost's range down to
  ``reg`` by factors of 4 (by default when the range exceeds ``AUTO_SCALING_RATIO``
  times ``reg`` and the solve is cold);
- :func:`stage_over`: a stage before the last ends at a marginal error of
  ``max(tol, STAGE_TOL)``, after ``STAGE_ITERS`` iterations or at the solve's
  ``max_iter``;
- :func:`adapt_omega` and :func:`relaxation`: the over-relaxation of the final
  stage, first adapted at iteration ``ADAPT_FIRST`` (or the caller's earlier one),
  then every 10 iterations, from the observed rate of the marginal error;
- :func:`final_stop`: the stopping rule of the final stage (the tolerance met, the
  iterations spent, or the solve stalled at its precision);
- :class:`Outcome` and :func:`converged`: the convergence record both solvers return
  for a problem, and when it counts as converged (its error at most the tolerance, at
  the requested ``reg``).

The warm start's rule is :func:`eps_schedule`'s: a warm solve skips epsilon-scaling
unless asked for it. What a solver starts from (hard c-transforms of the given row
potentials on the dense path, one column log-sum-exp pass on the bounded one) is a
kernel operation, and stays with the solver.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ADAPT_FIRST",
    "ADAPT_WINDOW",
    "AUTO_SCALING_RATIO",
    "OMEGA_MAX",
    "STAGE_ITERS",
    "STAGE_TOL",
    "Outcome",
    "adapt_omega",
    "converged",
    "eps_schedule",
    "final_stop",
    "relaxation",
    "run_stages",
    "stage_over",
]

#: Epsilon-scaling is on by default when the cost's range exceeds this many regs.
AUTO_SCALING_RATIO = 1000.0
#: A stage before the last ends at this marginal error (or after STAGE_ITERS).
STAGE_TOL = 1e-5
STAGE_ITERS = 300
#: Cap of the over-relaxation parameter.
OMEGA_MAX = 1.9
#: The over-relaxation is first adapted at this iteration of the final stage ...
ADAPT_FIRST = 6
#: ... then every ADAPT_WINDOW iterations, from the error's rate over that window.
ADAPT_WINDOW = 10


def eps_schedule(
    reg: float, spread: Callable[[], float], eps_scaling: bool | None, warm: bool
) -> list[float]:
    """The regularisations of the epsilon-scaling stages, the target ``reg`` last.

    Parameters
    ----------
    reg : float
        The target regularisation.
    spread : callable () -> float
        The range of the costs (largest entry less smallest), called only where the
        schedule needs it.
    eps_scaling : bool or None
        True: scale; False: one stage at ``reg``; None: scale when cold (``warm``
        False: a warm start replaces the annealing) and the range exceeds
        ``AUTO_SCALING_RATIO * reg``.
    warm : bool
        Whether the solve starts from given potentials.

    Returns
    -------
    list of float
        Decreasing by factors of 4 from the first power-of-4 multiple of ``reg`` at
        least the range, down to ``[..., 4 reg, reg]``; ``[reg]`` without scaling.
    """
    if eps_scaling is False or (eps_scaling is None and warm):
        return [reg]
    width = spread()
    if eps_scaling is None:
        eps_scaling = width > AUTO_SCALING_RATIO * reg
    if not eps_scaling:
        return [reg]
    schedule = [reg]
    while schedule[-1] * 4.0 < width:
        schedule.append(schedule[-1] * 4.0)
    return schedule[::-1]


def stage_over(err, tol: float, it_stage: int, budget: int, n_iter: int, max_iter: int) -> bool:
    """Whether a stage before the last is over.

    Parameters
    ----------
    err : float or numpy.ndarray
        The marginal error now: one problem's, or one per problem of a batch (the
        stage is over when every problem's is small enough).
    tol, it_stage, budget, n_iter, max_iter
        The solve's tolerance, the stage's iterations so far and its budget
        (``STAGE_ITERS`` or less), the solve's iterations so far and its limit.

    Returns
    -------
    bool
        True at an error of at most ``max(tol, STAGE_TOL)``, or once the stage or the
        solve is out of iterations.
    """
    small = bool(np.all(err <= max(tol, STAGE_TOL)))
    return small or it_stage >= budget or n_iter >= max_iter


def final_stop(err, tol: float, n_iter: int, max_iter: int, stalled: bool = False):
    """The stopping rule of the final stage, for one problem or each of a batch.

    Parameters
    ----------
    err : float or numpy.ndarray
        The marginal error now (the larger of the rows' and the columns' L2 errors):
        one problem's, or one per problem of a batch.
    tol : float
        The solve's tolerance (on the bounded path at least its precision floor).
    n_iter, max_iter : int
        The solve's iterations (or passes) so far and its limit.
    stalled : bool, default False
        Whether the solve is held above ``tol`` by its rounding (the bounded path's
        stall check; the dense float64 path never stalls).

    Returns
    -------
    bool or numpy.ndarray of bool (like ``err``)
        True where the problem stops: its error at most ``tol``, or the solve out of
        iterations, or stalled. What is returned then is recorded by
        :class:`Outcome`, converged or not (:func:`converged`).
    """
    return (err <= tol) | (n_iter >= max_iter) | stalled


def converged(error: float, tol: float, eps: float, reg: float) -> bool:
    """Whether an outcome counts as converged: error at most ``tol``, at ``reg`` itself.

    Returns
    -------
    bool
        ``error <= tol`` and ``eps == reg``: an outcome of a larger ``eps``, where the
        budget cut the schedule short (:func:`run_stages`), is not converged whatever
        its error.
    """
    return bool(error <= tol) and eps == reg


@dataclass(slots=True)
class Outcome:
    """The convergence record of one solved problem, on either solver's path.

    Attributes
    ----------
    value : float
        The transport cost ``<P, C>`` of the plan returned.
    objective : float
        The regularised objective (the dual value at the potentials returned).
    plan : array or None
        The plan (n, m), or None where it was not formed.
    f, g : arrays, shapes (n,) and (m,)
        The potentials, in the result's convention.
    n_iter : int
        Iterations (dense path) or passes over the blocks (bounded path), all stages.
    error : float
        The marginal error of the plan returned (the larger L2 error of the two).
    tol : float
        The tolerance the error was judged by.
    reg : float
        The regularisation the outcome belongs to: the requested one, or the larger
        one of the stage where the budget cut the schedule short.
    converged : bool
        :func:`converged` of ``error``, ``tol``, ``reg`` and the requested reg.
    stalled : bool, default False
        Stopped before the iteration limit, its error held above ``tol`` by rounding.
    """

    value: float
    objective: float
    plan: Any
    f: Any
    g: Any
    n_iter: int
    error: float
    tol: float
    reg: float
    converged: bool
    stalled: bool = False


def adapt_omega(
    omega: np.ndarray, err_then: np.ndarray, err_now: np.ndarray, window: int
) -> np.ndarray:
    """Adapt the over-relaxation of each problem from its error over ``window`` iterations.

    The observed linear rate ``rho`` of the marginal error under relaxation ``w``
    gives, through Young's relation for two-block SOR,
    ``theta = (rho + w - 1)^2 / (rho w^2)``, the rate of plain Sinkhorn; the
    optimal relaxation for it is ``2 / (1 + sqrt(1 - theta))``. ``w`` only grows
    this way (capped at ``OMEGA_MAX``); an error that grew over the window halves
    ``w - 1``.

    Returns
    -------
    numpy.ndarray, shape (B,)
        The new relaxations (a copy; ``omega`` is not changed).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (err_now / err_then) ** (1.0 / window)
    omega = omega.copy()
    grew = ~(rho < 1.0)
    omega[grew] = 1.0 + 0.5 * (omega[grew] - 1.0)
    ok = ~grew & (rho > 0.0)
    r, w = rho[ok], omega[ok]
    theta = np.clip((r + w - 1.0) ** 2 / (r * w * w), 0.0, 1.0 - 1e-9)
    omega[ok] = np.minimum(np.maximum(w, 2.0 / (1.0 + np.sqrt(1.0 - theta))), OMEGA_MAX)
    return omega


def relaxation(
    omega: np.ndarray, history: list, it_stage: int, adapt_first: int = ADAPT_FIRST
) -> np.ndarray:
    """The over-relaxation after iteration ``it_stage`` of the final stage.

    Parameters
    ----------
    omega : numpy.ndarray, shape (B,)
        The relaxations now.
    history : list of numpy.ndarray, each (B,)
        The marginal errors of the stage's past iterations, oldest first.
    it_stage : int
        The stage's iterations so far.
    adapt_first : int
        The iteration of the first adaptation (``ADAPT_FIRST`` unless the caller's
        polish ends the relaxed phase sooner).

    Returns
    -------
    numpy.ndarray, shape (B,)
        Adapted (:func:`adapt_omega`) at ``adapt_first`` over the iterations since the
        second, and every ``ADAPT_WINDOW`` iterations after over the last window;
        ``omega`` itself otherwise.
    """
    if it_stage == adapt_first:
        return adapt_omega(omega, history[1], history[-1], it_stage - 2)
    if len(history) > ADAPT_WINDOW and it_stage % ADAPT_WINDOW == 0:
        return adapt_omega(omega, history[-ADAPT_WINDOW - 1], history[-1], ADAPT_WINDOW)
    return omega


def run_stages(
    schedule: list[float],
    max_iter: int,
    run_stage: Callable[[int, float, bool, int], int],
    cut_short: Callable[[float], None],
) -> float:
    """Run the stages of ``schedule`` in order: the stage loop of both solvers.

    Parameters
    ----------
    schedule : list of float
        The stages' regularisations (:func:`eps_schedule`), the target last.
    max_iter : int
        The solve's iteration budget, all stages together.
    run_stage : callable (index, eps, final, budget) -> int
        Iterates one stage (``index`` from 0; ``final`` for the last; ``budget`` its
        iterations: ``max_iter`` for the last, ``min(max_iter, STAGE_ITERS)`` before)
        until it ends, and returns the solve's iterations so far.
    cut_short : callable (eps) -> None
        Called where a stage before the last leaves no iteration for the next: the
        outcome is then that stage's, at its larger ``eps``.

    Returns
    -------
    float
        The regularisation of the last stage run: ``schedule[-1]``, or the stage's
        where the budget cut the schedule short.
    """
    for index, eps in enumerate(schedule):
        final = index == len(schedule) - 1
        budget = max_iter if final else max(1, min(max_iter, STAGE_ITERS))
        n_iter = run_stage(index, eps, final, budget)
        if not final and n_iter >= max_iter:
            cut_short(eps)
            return eps
    return schedule[-1]
