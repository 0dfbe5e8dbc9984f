"""The schedule every solver shares: its stages, their end, the stage loop, the relaxation."""

from __future__ import annotations

import numpy as np

from occmatch import _schedule as sched


def test_the_schedule_anneals_by_four_from_the_spread_when_cold_and_wide():
    calls = []

    def spread():
        calls.append(1)
        return 100.0

    assert sched.eps_schedule(0.01, spread, None, warm=False) == [
        0.01 * 4**k for k in range(6, -1, -1)
    ]
    assert sched.eps_schedule(0.01, spread, None, warm=True) == [0.01]  # warm: no annealing
    assert sched.eps_schedule(0.01, spread, False, warm=False) == [0.01]
    assert len(calls) == 1  # the spread is read only where the schedule needs it
    assert sched.eps_schedule(0.5, lambda: 100.0, None, warm=False) == [0.5]  # 200 regs wide
    assert sched.eps_schedule(0.5, lambda: 100.0, True, warm=True) == [32.0, 8.0, 2.0, 0.5]


def test_a_stage_before_the_last_ends_at_its_tolerance_or_its_budget():
    assert sched.stage_over(1e-6, 1e-9, 3, 300, 3, 1000)  # below STAGE_TOL
    assert not sched.stage_over(1e-4, 1e-9, 3, 300, 3, 1000)
    assert sched.stage_over(np.array([1e-6, 1e-6]), 1e-9, 3, 300, 3, 1000)
    assert not sched.stage_over(np.array([1e-6, 1e-3]), 1e-9, 3, 300, 3, 1000)  # every one
    assert sched.stage_over(1e-3, 1e-9, 300, 300, 300, 1000)  # the stage's budget
    assert sched.stage_over(1e-3, 1e-9, 5, 300, 1000, 1000)  # the solve's
    assert sched.stage_over(1e-4, 1e-3, 3, 300, 3, 1000)  # a tol above STAGE_TOL


def test_the_stage_loop_runs_every_stage_with_its_budget():
    seen = []

    def run_stage(index, eps, final, budget):
        seen.append((index, eps, final, budget))
        return 10 * (index + 1)

    eps = sched.run_stages([4.0, 1.0, 0.25], 1000, run_stage, lambda e: seen.append("cut"))
    assert eps == 0.25
    assert seen == [(0, 4.0, False, 300), (1, 1.0, False, 300), (2, 0.25, True, 1000)]


def test_a_budget_spent_before_the_last_stage_cuts_the_schedule_there():
    seen = []

    def run_stage(index, eps, final, budget):
        seen.append((index, budget))
        return 40 * (index + 1)  # 40 iterations a stage

    eps = sched.run_stages([4.0, 1.0, 0.25], 50, run_stage, lambda e: seen.append(("cut", e)))
    assert eps == 1.0
    assert seen == [(0, 50), (1, 50), ("cut", 1.0)]


def test_the_relaxation_adapts_at_the_first_iteration_then_every_window():
    omega = np.ones(2)
    falling = [np.array([0.5**k, 0.9**k]) for k in range(12)]
    assert sched.relaxation(omega, falling[:5], 5) is omega  # before the first adaptation
    first = sched.relaxation(omega, falling[:7], sched.ADAPT_FIRST)
    assert (first > 1.0).all() and (first <= sched.OMEGA_MAX).all()
    assert sched.relaxation(first, falling[:12], 11) is first  # between windows
    again = sched.relaxation(first, falling[:12], 20)
    assert again.shape == (2,) and (again >= first).all()
    grew = sched.adapt_omega(np.array([1.8]), np.array([1.0]), np.array([2.0]), 10)
    assert grew[0] == 1.4  # an error that grew halves omega - 1


def test_the_final_stage_stops_at_tol_at_the_budget_or_on_a_stall():
    err = np.array([1e-10, 1e-9, 2e-9])
    assert sched.final_stop(err, 1e-9, 10, 100).tolist() == [True, True, False]
    assert sched.final_stop(err, 1e-9, 100, 100).tolist() == [True, True, True]
    assert sched.final_stop(err, 1e-9, 10, 100, stalled=True).tolist() == [True] * 3
    assert not sched.final_stop(2e-9, 1e-9, 99, 100)
    assert sched.final_stop(1e-9, 1e-9, 99, 100)


def test_an_outcome_is_converged_only_at_its_tolerance_and_the_requested_reg():
    assert sched.converged(1e-9, 1e-9, 0.01, 0.01)
    assert not sched.converged(2e-9, 1e-9, 0.01, 0.01)
    assert not sched.converged(1e-12, 1e-9, 0.04, 0.01)  # a schedule cut short
    assert sched.converged(np.float64(0.0), 1e-9, 0.01, 0.01) is True


def test_both_paths_return_the_same_record_with_the_same_convergence():
    import occmatch
    from occmatch import _batching, _online, bounded

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(40, 3)), rng.normal(size=(50, 3))
    C = occmatch.costs.cost_matrix("cosine", x, y)
    a, b = np.full(40, 1 / 40), np.full(50, 1 / 50)
    for max_iter, done in ((10_000, True), (3, False)):
        (dense,) = _batching.solve([C], [a], [b], 0.05, max_iter, 1e-9, False, True, [None])
        blocked = bounded.solve_source(
            lambda ops: _online.MatrixCost(C, ops), C, a, b, 0.05,
            max_iter=max_iter, tol=1e-9, memory=2**20, eps_scaling=False,
        )  # fmt: skip
        for out in (dense, blocked):
            assert isinstance(out, sched.Outcome)
            assert out.converged is done and out.reg == 0.05 and out.tol == 1e-9
            assert out.converged == (out.error <= 1e-9)
        if done:
            assert abs(dense.value - blocked.value) <= 1e-9
