"""Tests of the memory-bounded path (``occmatch.bounded``, ``occmatch._online``).

The bounded path must solve the dense path's problem to the same stopping rule:
its values, marginals and potentials (up to the potentials' one free constant)
equal the dense ones to the solver's tolerance, on the shared random problems,
with blocks that do not divide the sides (``MAX_BLOCK_ENTRIES`` lowered to a
prime: both the one-pass iteration over full rows and the two-pass iteration
with log-sum-exps carried across column blocks) and with zero-weight points.
Memory is measured with tracemalloc on the numpy path.
"""

from __future__ import annotations

import contextlib
import time
import tracemalloc
import warnings
from unittest import mock

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import occmatch
from occmatch import SampleCost, _online, _progress, bounded, sinkhorn
from occmatch.costs import cosine_cost, cost_matrix, sqeuclidean_cost
from occmatch.validation import check_memory, check_progress
from tests.strategies import planted_problems, problems, random_weights, sample_pairs, seeds

#: Far below any test problem's dense size: forces the bounded path.
SMALL = "100kB"


@contextlib.contextmanager
def small_blocks(entries: int = 37):
    """Blocks of at most 37 (or ``entries``, a prime) entries: no block size divides a side.

    Calls given a ``memory`` also take the bounded path whatever their size: a
    small problem's dense solve fits any budget its bounded solve fits (the bounded
    path's vectors outweigh a 40 x 40 cost matrix), so no budget alone would send
    the small random problems there. Calls without ``memory`` stay dense.
    """
    with (
        mock.patch.object(_online, "MAX_BLOCK_ENTRIES", entries),
        mock.patch.object(_online, "MIN_BLOCK_ENTRIES", 1),
        bounded_path(),
    ):
        yield


@contextlib.contextmanager
def bounded_path():
    """Calls given a ``memory`` take the bounded path whatever their size."""
    uses_bounded = bounded.uses_bounded
    with mock.patch.object(
        bounded,
        "uses_bounded",
        lambda shapes, memory: memory is not None or uses_bounded(shapes, memory),
    ):
        yield


def _same_potentials(f_d, g_d, f_b, g_b, a, b, atol):
    """The two solutions' potentials agree up to one constant: (f + c, g - c)."""
    pos_a = a > 0
    c = float(np.mean(f_b[pos_a] - f_d[pos_a]))
    np.testing.assert_allclose(f_b - c, f_d, atol=atol)
    np.testing.assert_allclose(g_b + c, g_d, atol=atol)


def _quiet_solve(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", occmatch.ConvergenceWarning)
        return sinkhorn(*args, **kwargs)


# --------------------------------------------------------------------------- agreement


@given(problem=planted_problems())
def test_blocked_solves_planted_problems(problem):
    """The bounded path finds the known plan of a planted problem, with odd blocks."""
    with small_blocks():
        res = sinkhorn(
            problem.a, problem.b, problem.C, reg=problem.reg, memory=SMALL, plan=True, tol=1e-10
        )
        assert res.converged and res.error <= 1e-10
        np.testing.assert_allclose(res.plan, problem.plan, atol=1e-8)
        assert abs(float(res.value) - problem.value) <= 1e-7 * max(1.0, float(problem.C.max()))
        assert abs(float(res.objective) - problem.objective) <= 1e-7 * max(1.0, problem.C.max())
        np.testing.assert_allclose(res.plan.sum(axis=1), problem.a, atol=2e-10)
        np.testing.assert_allclose(res.plan.sum(axis=0), problem.b, atol=2e-10)


@given(problem=problems())
def test_blocked_equals_dense(problem):
    """Values, objectives, marginals and potentials of both paths agree."""
    with small_blocks():
        kw = dict(reg=problem.reg, max_iter=20_000, tol=1e-9)
        dense = _quiet_solve(problem.a, problem.b, problem.C, **kw)
        blocked = _quiet_solve(problem.a, problem.b, problem.C, memory=SMALL, plan=True, **kw)
        if not (dense.converged and blocked.converged):
            return  # a slowly converging draw: nothing to compare at the tolerance
        scale = max(1.0, float(problem.C.max()))
        assert abs(float(blocked.value) - float(dense.value)) <= 1e-6 * scale
        assert abs(float(blocked.objective) - float(dense.objective)) <= 1e-6 * scale
        np.testing.assert_allclose(blocked.plan, dense.plan, atol=1e-6)
        assert np.linalg.norm(blocked.plan.sum(axis=1) - problem.a) <= 1e-9
        assert np.linalg.norm(blocked.plan.sum(axis=0) - problem.b) <= 1e-9
        # Potentials only where the plan pins them (positive weights; zero-weight
        # points hold soft c-transforms on both paths).
        pos = (problem.a > 0)[:, None] & (problem.b > 0)[None, :]
        fg_d = (dense.f[:, None] + dense.g[None, :])[pos]
        fg_b = (blocked.f[:, None] + blocked.g[None, :])[pos]
        np.testing.assert_allclose(fg_b, fg_d, atol=1e-5 * scale)


@given(pair=sample_pairs(), cost=st.sampled_from(["cosine", "sqeuclidean", "euclidean"]))
def test_samples_blocked_equals_dense(pair, cost):
    """sinkhorn_distance and the SampleCost solve, blocked and dense, on samples."""
    with small_blocks():
        x, y, a, b = pair
        scale = float(cost_matrix(cost, x, y).max()) or 1.0
        reg = 0.1 * scale
        kw = dict(cost=cost, reg=reg, expert_weights=a, learner_weights=b)
        dense = occmatch.sinkhorn_distance(x, y, **kw)
        blocked = occmatch.sinkhorn_distance(x, y, memory=SMALL, **kw)
        assert abs(float(blocked) - float(dense)) <= 1e-7 * scale
        res_d = sinkhorn(a, b, cost_matrix(cost, x, y), reg=reg)
        res_b = sinkhorn(a, b, SampleCost(x, y, cost), reg=reg, memory=SMALL)
        on_bounded = bounded.uses_bounded([(len(x), len(y))], check_memory(SMALL))
        assert res_b.converged and (res_b.plan is None) == on_bounded
        assert abs(float(res_b.value) - float(res_d.value)) <= 1e-7 * scale
        wa = np.full(len(x), 1 / len(x)) if a is None else a
        wb = np.full(len(y), 1 / len(y)) if b is None else b
        _same_potentials(res_d.f, res_d.g, res_b.f, res_b.g, wa, wb, atol=1e-5 * scale)


def test_zero_weight_potentials_are_c_transforms():
    """Zero-weight points get the soft c-transform of the other side, as on the dense path."""
    with small_blocks():
        rng = np.random.default_rng(3)
        x, y = rng.normal(size=(23, 4)), rng.normal(size=(31, 4))
        a = rng.random(23)
        a[[0, 5, 22]] = 0
        a /= a.sum()
        b = rng.random(31)
        b[[3, 30]] = 0
        b /= b.sum()
        C = cosine_cost(x, y)
        dense = sinkhorn(a, b, C, reg=0.05)
        blocked = sinkhorn(a, b, C, reg=0.05, memory=SMALL)
        _same_potentials(dense.f, dense.g, blocked.f, blocked.g, a, b, atol=1e-6)
        assert abs(float(dense.value) - float(blocked.value)) <= 1e-8


def test_divergence_blocked():
    """The debiased divergence from three bounded solves equals the dense one."""
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(40, 5)), rng.normal(size=(33, 5)) + 0.5
    d = occmatch.sinkhorn_divergence(x, y, reg=0.2)
    db = occmatch.sinkhorn_divergence(x, y, reg=0.2, memory="80kB")
    assert abs(float(d) - float(db)) <= 1e-7
    assert abs(float(occmatch.sinkhorn_divergence(x, x, reg=0.1, memory="80kB"))) <= 1e-8


def test_dense_when_it_fits():
    """The default budget keeps small problems on the dense path, bit for bit."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(50, 4)), rng.normal(size=(70, 4))
    C = cosine_cost(x, y)
    assert not bounded.uses_bounded([(50, 70)], None)
    assert bounded.uses_bounded([(50, 70)], 50 * 70 * 32 - 1)
    ref = sinkhorn(None, None, C, reg=0.01)
    for memory in (None, "1GB", 50 * 70 * 32):
        res = sinkhorn(None, None, C, reg=0.01, memory=memory)
        assert res.value == ref.value and np.array_equal(res.plan, ref.plan)
        assert np.array_equal(res.f, ref.f)
    assert sinkhorn(None, None, C, reg=0.01, plan=False).plan is None
    d = occmatch.sinkhorn_distance(x, y)
    assert occmatch.sinkhorn_distance(x, y, memory="1GB") == d
    assert 2**20 <= occmatch.default_memory() <= _online.DEFAULT_MEMORY_CAP


def test_warm_start_and_eps_scaling():
    """Warm starts from the potentials of a similar problem cut the iterations."""
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(300, 6)), rng.normal(size=(280, 6)) + 0.2
    cold = sinkhorn(None, None, SampleCost(x, y), reg=0.02, memory="2MB")
    y2 = y + 0.01 * rng.normal(size=y.shape)
    warm = sinkhorn(None, None, SampleCost(x, y2), reg=0.02, memory="2MB", init_f=cold.f)
    ref = sinkhorn(None, None, cosine_cost(x, y2), reg=0.02)
    assert warm.converged and warm.n_iter < cold.n_iter
    assert abs(float(warm.value) - float(ref.value)) <= 1e-8
    scaled = sinkhorn(None, None, SampleCost(x, y), reg=0.02, memory="2MB", eps_scaling=True)
    assert scaled.converged and abs(float(scaled.value) - float(cold.value)) <= 1e-8


# --------------------------------------------------------------------------- Newton-CG polish


@contextlib.contextmanager
def polish_spy():
    """Record each polish of a solve: True where it met the stopping rule, False where
    it went back to Sinkhorn."""
    outcomes = []
    polish = _online._polish

    def spy(*args, **kwargs):
        out = polish(*args, **kwargs)
        outcomes.append(out.result is not None)
        return out

    with mock.patch.object(_online, "_polish", spy):
        yield outcomes


def _gaussian_problem(n, m, weighted, seed=7, d=14):
    """Expert N(0, I) against learner N(0.5, I) in d dimensions, uniform or random weights."""
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d)) + 0.5
    a = random_weights(rng, n) if weighted else np.full(n, 1 / n)
    b = random_weights(rng, m) if weighted else np.full(m, 1 / m)
    return x, y, a, b


@pytest.mark.parametrize(
    ("reg", "n", "m"),
    [(0.01, 300, 500), (0.01, 500, 300), (0.001, 100, 160), (0.001, 160, 100)],
)
@pytest.mark.parametrize("weighted", [False, True], ids=["uniform", "weighted"])
def test_polish_equals_dense(backend, reg, n, m, weighted):
    """The polished bounded solve has the dense solver's value and potentials.

    Both sides as the Newton side (n < m: the rows, n > m: the columns), uniform and
    unequal weights, numpy and torch; the polish must have met the stopping rule.
    """
    x, y, a, b = _gaussian_problem(n, m, weighted)
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=reg, tol=1e-12)
    assert ref.converged
    # One block per pass (these sizes would fit the dense path of any budget that
    # holds one block).
    with bounded_path(), polish_spy() as outcomes:
        res = sinkhorn(
            backend(a), backend(b), SampleCost(backend(x), backend(y)), reg=reg, memory="8MB"
        )
    assert outcomes and outcomes[-1], "the polish did not finish the solve"
    assert backend.is_native(res.f) and res.converged and res.error <= 1e-9
    assert abs(float(res.value) - float(ref.value)) <= 1e-9 * float(ref.value)
    assert abs(float(res.objective) - float(ref.objective)) <= 1e-9 * float(ref.objective)
    f, g = backend.numpy(res.f), backend.numpy(res.g)
    # A marginal error e moves the potentials by about eps H^-1 e, which grows as reg
    # falls (measured: 1e-9 at reg 0.01, 1e-7 at 0.001).
    _same_potentials(ref.f, ref.g, f, g, a, b, atol={0.01: 1e-8, 0.001: 5e-7}[reg])


def test_polish_cuts_passes():
    """On a square problem at reg 0.01, Sinkhorn alone needs over three times the passes."""
    x, y, a, b = _gaussian_problem(150, 150, False, seed=0)
    runs = {}
    for polish in (False, True):
        ops = _online.Ops(x)
        src = _online.SamplesCost(x, y, cosine_cost, "cosine", ops)
        runs[polish] = _online.solve(
            src,
            a,
            b,
            0.01,
            max_iter=20_000,
            tol=1e-9,
            eps_scaling=None,
            memory=10**7,
            polish=polish,
        )
    plain, polished = runs[False], runs[True]
    assert plain.converged and polished.converged
    assert polished.n_iter < plain.n_iter / 3
    assert abs(polished.value - plain.value) <= 1e-9 * plain.value


@pytest.mark.parametrize(("avx512", "torch_route"), [(True, False), (False, True)])
def test_the_default_route_is_numpys_where_its_exp_runs_avx512(avx512, torch_route):
    # (None: by the CPU; numpy's exp dispatch read from numpy.lib.introspect)
    with (
        mock.patch.object(_online, "_TORCH_KERNELS", None),
        mock.patch.object(_online, "numpy_exp_avx512", lambda: avx512),
    ):
        assert (_online.Ops(np.zeros(3))._tfrom is not None) is torch_route
    assert isinstance(_online.numpy_exp_avx512(), bool)


@pytest.mark.parametrize("cost", ["cosine", "sqeuclidean"])
def test_numpy_kernels_route_equals_torch_route(cost):
    """numpy blocks multiplied and exponentiated by torch's kernels or by numpy's give
    the same solve: the same passes, and values and potentials to 1e-12 relative."""
    x, y, a, b = _gaussian_problem(300, 200, True, seed=3)
    runs = {}
    for route in (True, False):
        with mock.patch.object(_online, "_TORCH_KERNELS", route):
            ops = _online.Ops(x)
            assert (ops._tfrom is None) == (route is False)
            A, B = np.random.default_rng(0).normal(size=(2, 37, 16))
            product = ops.matmul_t(A, B[:29])
            assert isinstance(product, np.ndarray) and product.shape == (37, 29)
            np.testing.assert_allclose(product, A @ B[:29].T, rtol=0, atol=1e-13)
            fn = {"cosine": cosine_cost, "sqeuclidean": sqeuclidean_cost}[cost]
            src = _online.SamplesCost(x, y, fn, cost, ops)
            runs[route] = _online.solve(
                src, a, b, 0.05, max_iter=20_000, tol=1e-9, eps_scaling=None, memory=10**7
            )
    fast, plain = runs[True], runs[False]
    assert fast.converged and plain.converged
    assert fast.n_iter == plain.n_iter
    assert abs(fast.value - plain.value) <= 1e-12 * abs(plain.value)
    scale = float(np.abs(plain.f).max() + np.abs(plain.g).max())
    np.testing.assert_allclose(fast.f, plain.f, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(fast.g, plain.g, rtol=0, atol=1e-12 * scale)


def test_cpu_blocks_stay_in_cache_but_hold_whole_rows():
    """On the CPU a solve's blocks are at most _CPU_BLOCK_ENTRIES entries unless one row
    of the larger side is longer, so that the one-pass iteration keeps whole rows."""
    seen = []
    tiles_for = _online.tiles_for

    def spy(n, m, entries):
        seen.append(entries)
        return tiles_for(n, m, entries)

    x, y, a, b = _gaussian_problem(40, 30, False, seed=0)
    for cap in (64, 16):
        seen.clear()
        ops = _online.Ops(x)
        src = _online.SamplesCost(x, y, cosine_cost, "cosine", ops)
        with (
            mock.patch.object(_online, "_CPU_BLOCK_ENTRIES", cap),
            mock.patch.object(_online, "tiles_for", spy),
        ):
            res = _online.solve(
                src, a, b, 0.1, max_iter=20_000, tol=1e-9, eps_scaling=None, memory=10**7
            )
        assert res.converged
        assert set(seen) == {max(cap, 40)}


def test_polish_ends_slow_scaling_stages():
    """Squared distances at reg 0.05 (spread / reg about 2500: epsilon-scaling, and
    stages where Sinkhorn crawls): the polish also ends stages before the last, in
    fewer passes in all, to the same value within the tolerance."""
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(200, 14)), rng.normal(size=(150, 14)) + 0.5
    a, b = np.full(200, 1 / 200), np.full(150, 1 / 150)
    runs, stage_polishes = {}, {}
    polish = _online._polish
    for on in (False, True):
        regs = []

        def spy(src, la, lb, f, g, eps, *args, regs=regs):
            regs.append(eps)
            return polish(src, la, lb, f, g, eps, *args)

        ops = _online.Ops(x)
        src = _online.SamplesCost(x, y, sqeuclidean_cost, "sqeuclidean", ops)
        with (
            mock.patch.object(_online, "_POLISH_STAGES", on),
            mock.patch.object(_online, "_polish", spy),
        ):
            runs[on] = _online.solve(
                src, a, b, 0.05, max_iter=100_000, tol=1e-9, eps_scaling=None, memory=10**7
            )
        stage_polishes[on] = sum(eps > 0.05 for eps in regs)
    assert runs[False].converged and runs[True].converged
    assert stage_polishes[False] == 0 < stage_polishes[True]
    assert runs[True].n_iter < 0.8 * runs[False].n_iter
    assert abs(runs[True].value - runs[False].value) <= 1e-9 * runs[False].value


@given(problem=problems(), scale=st.sampled_from([0.02, 0.1]))
def test_polish_plan_meets_tolerance(problem, scale):
    """Whatever the polish does (finish, or give back to Sinkhorn), the returned plan's
    marginals are within tol. The polish is forced in early (after four iterations
    of the final stage), at a small reg, with blocks that do not divide the sides."""
    reg = scale * max(float(problem.C.max()), 1e-12)
    with (
        small_blocks(),
        mock.patch.object(_online, "_POLISH_START", np.inf),
        mock.patch.object(_online, "_POLISH_UNLESS", -1.0),
        polish_spy() as outcomes,
    ):
        res = _quiet_solve(
            problem.a, problem.b, problem.C, reg=reg, memory=SMALL, plan=True, tol=1e-9
        )
    if not res.converged:
        assert res.n_iter >= 100_000
        return
    assert np.linalg.norm(res.plan.sum(axis=1) - problem.a) <= 1e-9
    assert np.linalg.norm(res.plan.sum(axis=0) - problem.b) <= 1e-9
    assert res.error <= 1e-9
    if outcomes and outcomes[-1]:
        # the polish finished: its potentials give the plan (c-transforms off the support)
        P = (
            problem.a[:, None]
            * problem.b[None, :]
            * np.exp((res.f[:, None] + res.g[None, :] - problem.C) / reg)
        )
        np.testing.assert_allclose(P, res.plan, atol=1e-12)


def test_a_budget_ending_after_a_relaxed_update_returns_a_plan_of_mass_one():
    # before: max_iter 9 to 44 here (over-relaxed updates, no polish yet) returned
    # plans whose total mass was off by up to 0.15 and values up to 9% off; now a
    # plain column update ends such a solve: the plan's columns are b, its mass one,
    # and only the tiny budgets (max_iter 12 at most) are more than 5% off
    C = np.random.default_rng(1).random((40, 300)) * 2
    assert bounded.uses_bounded([C.shape], 300_000)
    reference = float(sinkhorn(None, None, C, reg=0.002, eps_scaling=False).value)
    far = []
    for max_iter in range(2, 50):
        with pytest.warns(occmatch.ConvergenceWarning, match="approximate"):
            res = sinkhorn(
                None, None, C, reg=0.002, max_iter=max_iter, eps_scaling=False,
                memory=300_000, plan=True,
            )  # fmt: skip
        assert res.plan.sum() == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(res.plan.sum(axis=0), 1 / 300, atol=1e-14)
        if abs(float(res.value) - reference) > 0.05 * reference:
            far.append(max_iter)
    assert far == list(range(2, 13))


# --------------------------------------------------------------------------- memory


@pytest.mark.slow
def test_memory_stays_under_budget():
    """A problem whose dense solve needs 128 MB runs within a 15 MB budget."""
    rng = np.random.default_rng(0)
    n = 2000
    x, y = rng.normal(size=(n, 14)), rng.normal(size=(n, 14)) + 0.3
    budget = 15 * 10**6
    assert _online.dense_bytes([(n, n)]) > 8 * budget
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        d = occmatch.sinkhorn_distance(x, y, reg=0.1, memory=budget)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= budget
    ref = occmatch.sinkhorn_distance(x, y, reg=0.1)
    assert abs(float(d) - float(ref)) <= 1e-8


def test_dense_plan_over_budget_raises_before_work():
    """A requested plan that cannot fit is refused at once, allocating nothing large."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5000, 8)), rng.normal(size=(6000, 8))
    tracemalloc.start()
    try:
        start = time.perf_counter()
        with pytest.raises(ValueError, match="requested dense plan"):
            sinkhorn(None, None, SampleCost(x, y), reg=0.01, memory="50MB", plan=True)
        elapsed = time.perf_counter() - start
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10**6 and elapsed < 1.0
    with pytest.raises(ValueError, match="too small"):
        occmatch.sinkhorn_distance(x, y, memory="100kB")


def test_check_memory_and_progress_options():
    assert check_memory(None) is None
    assert check_memory(123) == 123
    assert check_memory("1GB") == 10**9
    assert check_memory("1.5 GiB") == int(1.5 * 2**30)
    assert check_memory("512mb") == 512 * 10**6
    assert check_memory("2e3") == 2000
    for bad in ("lots", "1 XB", 0, -5, float("inf"), "0GB"):
        with pytest.raises(ValueError, match="memory"):
            check_memory(bad)
    for bad in (True, [1], b"1GB"):
        with pytest.raises(TypeError, match="memory"):
            check_memory(bad)
    with pytest.raises(TypeError, match="memory"):
        occmatch.sinkhorn_distance(np.ones((2, 2)), np.ones((2, 2)), memory=True)
    assert check_progress(False) is False and check_progress(print) is print
    with pytest.raises(TypeError, match="progress"):
        check_progress("yes")


def test_progress_reports(monkeypatch):
    monkeypatch.setattr(_progress, "PROGRESS_AFTER", 0.0)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(60, 4)), rng.normal(size=(50, 4))
    reports = []
    occmatch.sinkhorn_distance(x, y, reg=0.05, memory="80kB", progress=reports.append)
    assert reports and reports[-1].done and not reports[0].done
    assert all(isinstance(r, occmatch.Progress) and r.n == 60 and r.m == 50 for r in reports)
    assert [r.n_iter for r in reports] == sorted(r.n_iter for r in reports)


def test_variants_and_grad_refused_on_bounded_path():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(60, 4)), rng.normal(size=(50, 4))
    with pytest.raises(ValueError, match="horizon and discount"):
        occmatch.sinkhorn_distance(x, y, horizon=100, memory="80kB")
    xt = torch.tensor(x, requires_grad=True)
    with pytest.raises(ValueError, match="gradient"):
        occmatch.sinkhorn_distance(xt, torch.tensor(y), memory="80kB")


# --------------------------------------------------------------------------- evaluate, MMD


def test_evaluate_pooled_bounded():
    rng = np.random.default_rng(0)
    experts = [rng.normal(size=(50, 4)) for _ in range(3)]
    episodes = [rng.normal(size=(n, 4)) + 0.2 for n in (80, 100, 120)]
    dense = occmatch.evaluate(experts, episodes, seed=0, bootstrap=0)
    blocked = occmatch.evaluate(experts, episodes, seed=0, bootstrap=0, memory="300kB")
    assert abs(blocked.pooled - dense.pooled) <= 1e-8
    np.testing.assert_allclose(blocked.per_episode, dense.per_episode, atol=1e-9)
    assert blocked.converged and blocked.max_marginal_error <= 1e-9


@pytest.mark.parametrize("kernel", ["rbf", "laplacian", "callable"])
@pytest.mark.parametrize("unbiased", [True, False])
def test_mmd_blocked_equals_dense(kernel, unbiased):
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(300, 5)), rng.normal(size=(250, 5)) + 0.3
    if kernel == "callable":

        def kernel(p, q):
            return np.exp(-occmatch.sqeuclidean_cost(p, q))

    dense = occmatch.mmd(x, y, kernel=kernel, unbiased=unbiased)
    blocked = occmatch.mmd(x, y, kernel=kernel, unbiased=unbiased, memory="200kB")
    assert abs(float(blocked) - float(dense)) <= 1e-14
    assert isinstance(blocked, np.float64)


def test_mmd_blocked_weighted_and_torch():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(300, 5)), rng.normal(size=(250, 5)) + 0.3
    ex, ey = [x[:100], x[100:]], [y[:120], y[120:]]
    dense = occmatch.mmd(ex, ey, unbiased=False, horizon=200)
    blocked = occmatch.mmd(ex, ey, unbiased=False, horizon=200, memory="200kB")
    assert abs(float(blocked) - float(dense)) <= 1e-14
    t = occmatch.mmd(torch.from_numpy(x), torch.from_numpy(y), memory="200kB")
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    assert abs(float(t) - float(occmatch.mmd(x, y))) <= 1e-14


# --------------------------------------------------------------------------- torch


@given(seed=seeds(), cost=st.sampled_from(["cosine", "sqeuclidean", "euclidean"]))
def test_torch_cpu_equals_numpy(seed, cost):
    with small_blocks(97):
        rng = np.random.default_rng(seed)
        x, y = rng.normal(size=(29, 3)), rng.normal(size=(34, 3)) + 0.3
        reg = 0.1 * float(cost_matrix(cost, x, y).max())
        res_n = sinkhorn(None, None, SampleCost(x, y, cost), reg=reg, memory=SMALL)
        xt, yt = torch.from_numpy(x), torch.from_numpy(y)
        res_t = sinkhorn(None, None, SampleCost(xt, yt, cost), reg=reg, memory=SMALL)
        assert isinstance(res_t.value, torch.Tensor) and res_t.f.dtype == torch.float64
        assert abs(float(res_t.value) - float(res_n.value)) <= 1e-12
        np.testing.assert_allclose(res_t.f.numpy(), res_n.f, atol=1e-10)
        np.testing.assert_allclose(res_t.g.numpy(), res_n.g, atol=1e-10)
    # float32 samples keep their dtype, on the bounded path too (forced here: the
    # problem fits SMALL). Its blocks there are float64, the cost blocks of the
    # squared Euclidean cost those of the float64 samples, like its factors (see
    # test_float32_samples_converge_and_equal_dense).
    d_t = occmatch.sinkhorn_distance(xt.float(), yt.float(), cost=cost, reg=reg, memory=SMALL)
    assert d_t.dtype == torch.float32
    with small_blocks(97):
        d_b = occmatch.sinkhorn_distance(xt.float(), yt.float(), cost=cost, reg=reg, memory=SMALL)
    assert d_b.dtype == torch.float32
    assert abs(float(d_b) - float(d_t)) <= 1e-6 * max(1.0, abs(float(d_t)))


def test_float32_blocks_keep_reg_001_correct():
    """float32 blocks (the CUDA default), run on the CPU: stable at reg 0.01, accurate."""
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(400, 14)), rng.normal(size=(350, 14)) + 0.5
    ref = sinkhorn(None, None, cosine_cost(x, y), reg=0.01)
    xt, yt = torch.from_numpy(x).float(), torch.from_numpy(y).float()
    ops = _online.Ops(xt, "float32")
    src = _online.SamplesCost(xt, yt, cosine_cost, "cosine", ops)
    a, b = np.full(400, 1 / 400), np.full(350, 1 / 350)
    res = _online.solve(src, a, b, 0.01, max_iter=20_000, tol=1e-9, eps_scaling=None, memory=10**8)
    assert res.converged and np.isfinite(res.value)
    assert res.tol == pytest.approx(_online._FLOAT32_TOL * np.linalg.norm(b))
    assert abs(res.value - float(ref.value)) <= 1e-4


cuda = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.is_available() is False)"
)


@cuda
def test_cuda_float32_default_and_float64_on_request():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(3000, 14)), rng.normal(size=(2500, 14)) + 0.5
    ref = occmatch.sinkhorn_distance(x, y, reg=0.01)
    xg, yg = torch.from_numpy(x).cuda(), torch.from_numpy(y).cuda()
    d64 = occmatch.sinkhorn_distance(xg, yg, reg=0.01, memory="20MB")
    assert d64.device.type == "cuda" and d64.dtype == torch.float64
    assert abs(float(d64) - float(ref)) <= 1e-8
    d32 = occmatch.sinkhorn_distance(xg.float(), yg.float(), reg=0.01, memory="20MB")
    assert d32.device.type == "cuda" and d32.dtype == torch.float32
    assert abs(float(d32) - float(ref)) <= 1e-4


@cuda
def test_cuda_sample_cost_potentials():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(1000, 6)), rng.normal(size=(900, 6))
    res = sinkhorn(
        None,
        None,
        SampleCost(torch.from_numpy(x).cuda(), torch.from_numpy(y).cuda()),
        reg=0.05,
        memory="2MB",
    )
    ref = sinkhorn(None, None, cosine_cost(x, y), reg=0.05)
    assert res.f.device.type == "cuda" and res.converged
    assert abs(float(res.value) - float(ref.value)) <= 1e-8


# --------------------------------------------------------------------------- no cliffs


def _samples32(n=381, m=251, d=14, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, d)).astype(np.float32)
    y = (rng.normal(size=(m, d)) + 0.3).astype(np.float32)
    return x, y


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
def test_float32_samples_converge_and_equal_dense():
    """float32 samples, squared Euclidean cost, 381 x 251 points under 1 MB (the
    bounded path). Before, the iteration took its exponent from float64 factors and
    the final pass the blocks of the float32 cost function, whose rounding (1e-7 of
    the cost) moved the measured marginals far above tol: the stopping rule was
    never met, and the solve ran to max_iter (100,000 passes, 159-229 s, against
    0.3 s dense). Both now use the float64 cost of the samples: converged in a few
    hundred passes, equal to the dense value (of the float32 cost matrix) to the
    result's float32 rounding."""
    x, y = _samples32()
    assert bounded.uses_bounded([(381, 251)], check_memory("1MB"))
    res = sinkhorn(None, None, SampleCost(x, y, "sqeuclidean"), reg=0.01, memory="1MB")
    assert res.converged and res.error <= 1e-9 and res.n_iter < 2_000
    assert res.value.dtype == np.float32 and res.f.dtype == np.float32
    dense = float(occmatch.sinkhorn_distance(x, y, cost="sqeuclidean"))
    assert abs(float(res.value) - dense) <= 1e-6 * dense
    # torch on the CPU: float64 blocks too
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    d_t = occmatch.sinkhorn_distance(xt, yt, cost="sqeuclidean", memory="1MB")
    assert d_t.dtype == torch.float32 and abs(float(d_t) - dense) <= 1e-6 * dense
    # the divergence (three bounded solves; before: 129 s at 381 x 251)
    x, y = _samples32(200, 150, 6, seed=1)
    assert bounded.uses_bounded([(200, 150), (200, 200), (150, 150)], check_memory("500kB"))
    dense = float(occmatch.sinkhorn_divergence(x, y, cost="sqeuclidean"))
    blocked = occmatch.sinkhorn_divergence(x, y, cost="sqeuclidean", memory="500kB")
    assert blocked.dtype == np.float32 and abs(float(blocked) - dense) <= 1e-6 * abs(dense)


def _float32_blocks(x, y, cost="cosine"):
    """A float32-block source on the CPU (the CUDA default for float32 samples)."""
    xt, yt = torch.from_numpy(x).float(), torch.from_numpy(y).float()
    ops = _online.Ops(xt, "float32")
    fn = {"cosine": cosine_cost, "sqeuclidean": sqeuclidean_cost}[cost]
    return _online.SamplesCost(xt, yt, fn, cost, ops)


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
@pytest.mark.parametrize("reg", [1e-3, 1e-4])
def test_float32_blocks_stop_at_their_precision(reg):
    """float32 blocks resolve the exponent ``(f_i + g_j - C_ij) / eps`` to about 6e-8
    spread / reg: at reg 1e-3 and 1e-4 (cosine, spread 2) the marginal error's floor
    lies far above the old one, 1e-5 of the weights' norm, and the solve ran to
    max_iter. The floor is now ``max(1e-5, 5e-8 spread / reg)`` of the norm, met in a
    few hundred passes, the value within 1e-4 of float64's."""
    x, y, a, b = _gaussian_problem(381, 251, False, seed=0)
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=reg)
    res = _online.solve(
        _float32_blocks(x, y), a, b, reg, max_iter=100_000, tol=1e-9, eps_scaling=None,
        memory=10**8,
    )  # fmt: skip
    assert res.converged and not res.stalled and res.n_iter < 2_000
    w_norm = max(np.linalg.norm(a), np.linalg.norm(b))
    assert res.tol == pytest.approx(_online._FLOAT32_RESOLUTION * 2.0 / reg * w_norm)
    assert res.tol == pytest.approx(_online.precision_floor(4, 2.0, reg, w_norm))
    assert _online.precision_floor(8, 2.0, reg, w_norm) == 0.0
    assert abs(res.value - float(ref.value)) <= 1e-4 * float(ref.value)


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
def test_float32_blocks_that_stall_stop_and_warn(monkeypatch):
    """Where the floor underestimates what float32 blocks reach (here the old floor,
    1e-5 of the weights' norm, at reg 1e-3), the solve stops once its marginal error
    no longer falls (its best not halved over 200 final-stage iterations):
    unconverged and flagged, after under a thousand passes instead of 100,000; the
    metric functions warn that it stalled, and return a finite value."""
    monkeypatch.setattr(_online, "_FLOAT32_RESOLUTION", 0.0)
    x, y, a, b = _gaussian_problem(200, 150, False, seed=0)
    res = _online.solve(
        _float32_blocks(x, y), a, b, 1e-3, max_iter=100_000, tol=1e-9, eps_scaling=None,
        memory=10**8,
    )  # fmt: skip
    assert res.stalled and not res.converged and res.n_iter < 2_000
    assert np.isfinite(res.value) and res.error > res.tol
    # The public path with float32 blocks on the CPU (as on CUDA).
    monkeypatch.setattr(bounded, "block_dtype", lambda x: "float32")
    xt, yt = torch.from_numpy(x).float(), torch.from_numpy(y).float()
    with pytest.warns(occmatch.ConvergenceWarning, match="stopped early for 1 of 1"):
        d = occmatch.sinkhorn_distance(xt, yt, reg=1e-3, memory="500kB")
    assert d.dtype == torch.float32 and bool(torch.isfinite(d))
    ref = float(sinkhorn(a, b, cosine_cost(x, y), reg=1e-3).value)
    assert abs(float(d) - ref) <= 1e-3 * ref
    # occmatch.sinkhorn on the bounded path and the pooled solve of occmatch.evaluate say
    # "stopped early", not max_iter; the divergence's warning points at its caller.
    with pytest.warns(occmatch.ConvergenceWarning, match="stopped early: its marginal") as w:
        r = occmatch.sinkhorn(None, None, bounded.SampleCost(xt, yt), reg=1e-3, memory="500kB")
    assert not r.converged and "max_iter" not in str(w[0].message)
    with pytest.warns(occmatch.ConvergenceWarning, match="stopped early for 1 of") as w:
        ev = occmatch.evaluate([xt[:50], xt[50:]], [yt], reg=1e-3, memory="500kB", bootstrap=0)
    assert not ev.converged
    with pytest.warns(occmatch.ConvergenceWarning) as w:
        occmatch.sinkhorn_divergence(xt, yt, reg=1e-3, memory="500kB")
    assert w[0].filename == __file__


class _SkewedCost(_online.SamplesCost):
    """Cosine factors for the iteration, cost blocks off by 1e-7: the final pass then
    measures another problem than the one iterated (the float32 bug, in float64)."""

    def block(self, i0, i1, j0, j1):
        C = super().block(i0, i1, j0, j1)
        i, j = np.arange(i0, i1)[:, None], np.arange(j0, j1)[None, :]
        return C + 1e-7 * np.cos(i + 2.0 * j)


def test_a_final_pass_that_keeps_missing_stops_the_solve():
    """Where the iteration meets tol and the final pass keeps measuring more (the
    rounding of the iteration's blocks above tol), the solve stops unconverged after
    a few final passes that no longer improve, instead of running to max_iter."""
    x, y, a, b = _gaussian_problem(120, 90, False, seed=1)
    ops = _online.Ops(x)
    src = _SkewedCost(x, y, cosine_cost, "cosine", ops)
    res = _online.solve(src, a, b, 0.01, max_iter=100_000, tol=1e-9, eps_scaling=None, memory=10**7)
    assert res.stalled and not res.converged and res.n_iter < 1_000
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=0.01)
    assert abs(res.value - float(ref.value)) <= 1e-5


@contextlib.contextmanager
def hessian_spy():
    """Record the dtype of each Hessian the polish factorises."""
    dtypes = []
    factorize = _online._SemiDual.factorize

    def spy(self, r):
        dtypes.append(str(self.W.dtype).rsplit(".", 1)[-1])
        return factorize(self, r)

    with mock.patch.object(_online._SemiDual, "factorize", spy):
        yield dtypes


@pytest.mark.parametrize("route", ["numpy", "numpy-blas", "torch"])
def test_tiny_reg_forms_the_hessian_and_equals_dense(route):
    """reg 1e-6 with the cosine cost (spread / reg 2e6: 11 epsilon-scaling stages).
    Before, the polish's conjugate gradients took hundreds of products a Newton step
    in the late stages, where the Hessian is ill-conditioned (381 x 251 points at
    reg 1e-8: over 120 s, against 0.5 s dense); now, as the dense path does, the
    polish forms the semi-dual's Hessian (the smaller side has at most 1024 points)
    once conjugate gradients slow down, and takes exact Newton steps: a few hundred
    passes, the dense value. numpy blocks through torch's products or BLAS's syrk,
    and torch tensors."""
    x, y, a, b = _gaussian_problem(120, 90, True, seed=2)
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=1e-6)
    assert ref.converged
    kernels = False if route == "numpy-blas" else True
    as_ = torch.from_numpy if route == "torch" else np.asarray
    with (
        bounded_path(),
        hessian_spy() as dtypes,
        mock.patch.object(_online, "_TORCH_KERNELS", kernels),
    ):
        res = sinkhorn(as_(a), as_(b), SampleCost(as_(x), as_(y)), reg=1e-6, memory="400kB")
    assert dtypes and set(dtypes) == {"float64"}
    assert res.converged and res.error <= 1e-9 and res.n_iter < 1_000
    assert abs(float(res.value) - float(ref.value)) <= 1e-10


def test_reg_1e8_converges_or_stops_at_the_noise():
    """At reg 1e-8 (cosine: spread / reg 2e8) a float64 block resolves the exponent
    to about 2e-8 of each plan entry, so that the marginal error recomputed from the
    blocks is noisy at about 1e-9, tol itself: the solve converges (381 x 251
    points: 465 passes) or stops once the error no longer falls, unconverged and
    warned, within a few hundred passes; its value is the dense one to 1e-8 either
    way. (The dense path forms its kernel once, so that its iterations see one
    rounding and reach tol.)"""
    x, y, a, b = _gaussian_problem(120, 90, False, seed=2)
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=1e-8)
    with bounded_path(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", occmatch.ConvergenceWarning)
        res = sinkhorn(None, None, SampleCost(x, y), reg=1e-8, memory="400kB")
    assert res.n_iter < 2_000
    assert res.converged == (not caught)
    assert res.converged or res.error <= 1e-8
    assert abs(float(res.value) - float(ref.value)) <= 1e-8


@pytest.mark.parametrize("backend_name", ["numpy", "torch"])
def test_float32_hessian_preconditions_where_float64_does_not_fit(backend_name):
    """Where only a float32 Hessian fits the budget, its Cholesky factor (the diagonal
    raised by 1e-5 of itself) preconditions the conjugate gradients: the same value."""
    x, y, a, b = _gaussian_problem(150, 110, False, seed=4)
    ref = sinkhorn(a, b, cosine_cost(x, y), reg=1e-4)
    as_ = torch.from_numpy if backend_name == "torch" else np.asarray
    with (
        bounded_path(),
        hessian_spy() as dtypes,
        mock.patch.object(_online, "_HESSIAN_ITEMSIZES", (4,)),
        mock.patch.object(_online, "_DIRECT", True),
    ):
        res = sinkhorn(None, None, SampleCost(as_(x), as_(y)), reg=1e-4, memory="600kB")
    assert dtypes and set(dtypes) == {"float32"}
    assert res.converged and res.error <= 1e-9
    assert abs(float(res.value) - float(ref.value)) <= 1e-8


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
def test_formed_hessian_stays_under_budget():
    """The formed Hessian counts against the budget: the blocks beside it shrink."""
    x, y, _, _ = _gaussian_problem(200, 150, False, seed=5)
    budget = 600_000
    assert bounded.uses_bounded([(200, 150)], budget)
    import scipy.linalg  # noqa: F401  (imported before tracing: its modules are no data)

    with hessian_spy() as dtypes:
        tracemalloc.start()
        try:
            tracemalloc.reset_peak()
            d = occmatch.sinkhorn_distance(x, y, reg=1e-4, memory=budget)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert dtypes and peak <= budget
    ref = occmatch.sinkhorn_distance(x, y, reg=1e-4)
    assert abs(float(d) - float(ref)) <= 1e-8


@settings(max_examples=30, deadline=None)
@given(
    pair=sample_pairs(max_n=30),
    cost=st.sampled_from(["cosine", "sqeuclidean", "euclidean"]),
    log_reg=st.floats(-8.0, 0.0),
    dtype=st.sampled_from(["float64", "float32", "float32 blocks"]),
)
def test_fuzz_bounded_agrees_with_dense_or_warns(pair, cost, log_reg, dtype):
    """Random small problems, float32 samples and float32 blocks included, at reg
    from 1e-8 to 1 times the cost's largest entry: the bounded solve (odd blocks)
    agrees with the dense one to the tolerance or warns (or, where max_iter ran out
    during epsilon-scaling, raises EpsilonScalingError); never NaN, never a hang
    (max_iter caps every solve)."""
    x, y, a, b = pair
    scale = float(cost_matrix(cost, x, y).max())
    if scale == 0.0:
        return
    reg = scale * 10.0**log_reg
    kw = dict(reg=reg, max_iter=5_000)
    xs, ys = x, y
    patches = [small_blocks(97)]
    if dtype == "float32":
        xs, ys = x.astype(np.float32), y.astype(np.float32)
    elif dtype == "float32 blocks":
        xs, ys = torch.from_numpy(x).float(), torch.from_numpy(y).float()
        a = None if a is None else torch.from_numpy(a)
        b = None if b is None else torch.from_numpy(b)
        patches.append(mock.patch.object(bounded, "block_dtype", lambda x: "float32"))
    outcomes = {}
    for path in ("dense", "bounded"):
        with contextlib.ExitStack() as stack:
            if path == "bounded":
                for p in patches:
                    stack.enter_context(p)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", occmatch.ConvergenceWarning)
                try:
                    res = sinkhorn(
                        a, b, SampleCost(xs, ys, cost), memory=SMALL if path == "bounded" else None,
                        **kw,
                    )  # fmt: skip
                except occmatch.EpsilonScalingError:
                    outcomes[path] = None
                    continue
        warned = any(issubclass(w.category, occmatch.ConvergenceWarning) for w in caught)
        assert warned == (not res.converged)
        value = float(res.value)
        assert np.isfinite(value) and np.isfinite(res.error)
        assert np.isfinite(np.asarray(res.f, dtype=np.float64)).all()
        outcomes[path] = (value, res.converged, res.error)
    dense, blocked = outcomes["dense"], outcomes["bounded"]
    if dense is None or blocked is None or not (dense[1] and blocked[1]):
        return  # one of them warned or raised: nothing to compare at the tolerance
    # Both meet their stopping rule: the values agree to the marginals' precision
    # (float32 blocks stop at theirs, up to 5e-8 spread / reg of the weights' norm:
    # a few percent of the mass at the smallest regs), and the dtype's.
    accuracy = {"float64": 1e-6, "float32": 1e-5, "float32 blocks": 1e-3}[dtype]
    mass = 4.0 * np.sqrt(max(len(x), len(y))) * max(dense[2], blocked[2])
    assert abs(blocked[0] - dense[0]) <= (accuracy + mass) * scale
