"""Property tests of the Sinkhorn solver tier: ``sinkhorn`` and ``sinkhorn_batch``.

The problems come from the shared strategies of ``tests/strategies.py``; the
example counts from the hypothesis profile (``tests/conftest.py``). Some tests
know the answer in closed form:

- a *planted* problem (:func:`tests.strategies.planted_problems`) starts from a
  positive plan ``P`` and potentials ``f, g`` and builds
  ``C_ij = f_i + g_j - reg log(P_ij / (a_i b_j))`` with ``a, b`` the marginals
  of ``P``; the optimality conditions of entropic OT then hold at ``P``, so
  ``P`` is the unique solution for ``(a, b, C, reg)``;
- a *separable* cost ``C_ij = p_i + q_j`` makes every feasible plan cost the
  same, so the entropic plan is the independent coupling ``a b^T``;
- one point on a side leaves a single feasible plan.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import ot
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from occmatch import (
    ConvergenceWarning,
    SinkhornBatchResult,
    SinkhornResult,
    _batching,
    _iteration,
    _newton,
    bounded,
    cosine_cost,
    sinkhorn,
    sinkhorn_batch,
)
from tests.strategies import (
    MAX_SIDE,
    Problem,
    planted_problems,
    problems,
    random_weights,
    seeds,
    sides,
)

TOL = 1e-9


def _marginal_errors(plan: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return max(np.linalg.norm(plan.sum(axis=1) - a), np.linalg.norm(plan.sum(axis=0) - b))


def _entropic_objective(plan: np.ndarray, a: np.ndarray, b: np.ndarray, C: np.ndarray, reg):
    """<P, C> + reg KL(P | a b^T), computed from the plan (0 log 0 = 0)."""
    ab = np.outer(a, b)
    pos = plan > 0
    return float((plan * C).sum() + reg * (plan[pos] * np.log(plan[pos] / ab[pos])).sum())


def _solve(p: Problem, backend=None, **kw) -> SinkhornResult:
    if backend is None:
        return sinkhorn(p.a, p.b, p.C, reg=p.reg, **kw)
    return sinkhorn(backend(p.a), backend(p.b), backend(p.C), reg=p.reg, **kw)


# --------------------------------------------------------------------------- known answers


@settings(deadline=None)
@given(p=planted_problems())
def test_planted_problem_returns_its_plan_value_objective_and_potentials(backend, p):
    res = _solve(p, backend)
    assert backend.is_native(res.plan) and backend.is_native(res.value)
    assert res.converged and res.error <= TOL
    plan = backend.numpy(res.plan)
    np.testing.assert_allclose(plan, p.plan, rtol=0, atol=1e-7)
    np.testing.assert_allclose(float(res.value), p.value, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(float(res.objective), p.objective, rtol=1e-7, atol=1e-9)
    # The potentials are unique up to f + c, g - c on the support.
    fg = backend.numpy(res.f)[:, None] + backend.numpy(res.g)[None, :]
    support = np.outer(p.a > 0, p.b > 0)
    offset = (fg - p.fg)[support]
    assert np.ptp(offset) <= 1e-6
    assert abs(offset.mean()) <= 1e-6


@settings(deadline=None)
@given(n_m=sides(), seed=seeds(), reg=st.floats(1e-3, 10.0))
def test_separable_cost_gives_the_independent_coupling(n_m, seed, reg):
    n, m = n_m
    rng = np.random.default_rng(seed)
    a, b = random_weights(rng, n, 0.2), random_weights(rng, m, 0.2)
    p, q = rng.uniform(0, 1, n), rng.uniform(0, 1, m)
    C = p[:, None] + q[None, :]
    res = sinkhorn(a, b, C, reg=reg)
    assert res.converged
    np.testing.assert_allclose(res.plan, np.outer(a, b), rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.value, a @ p + b @ q, rtol=1e-9)
    np.testing.assert_allclose(res.objective, a @ p + b @ q, rtol=1e-9)  # KL(ab^T | ab^T) = 0


@settings(deadline=None)
@given(m=st.integers(1, MAX_SIDE), seed=seeds(), reg=st.floats(1e-3, 1.0))
def test_one_point_on_a_side_has_a_single_feasible_plan(backend, m, seed, reg):
    rng = np.random.default_rng(seed)
    b = random_weights(rng, m, 0.2)
    c = rng.uniform(0, 5, m)
    row = sinkhorn(None, backend(b), backend(c[None, :]), reg=reg)
    col = sinkhorn(backend(b), None, backend(c[:, None]), reg=reg)
    np.testing.assert_allclose(backend.numpy(row.plan), b[None, :], atol=1e-12)
    np.testing.assert_allclose(backend.numpy(col.plan), b[:, None], atol=1e-12)
    for res in (row, col):
        np.testing.assert_allclose(float(res.value), b @ c, rtol=1e-12)
        np.testing.assert_allclose(float(res.objective), b @ c, rtol=1e-12)
    one = sinkhorn(None, None, backend(c[:1, None]), reg=reg)
    assert float(one.value) == pytest.approx(c[0], rel=1e-12)
    assert backend.numpy(one.plan).tolist() == [[1.0]]


# --------------------------------------------------------------------------- marginals, value


@settings(deadline=None)
@given(p=problems())
def test_plan_marginals_equal_the_weights(backend, p):
    res = _solve(p, backend)
    plan = backend.numpy(res.plan)
    assert res.converged and res.error <= TOL
    assert np.isfinite(plan).all() and (plan >= 0).all()
    assert _marginal_errors(plan, p.a, p.b) <= 2 * TOL
    np.testing.assert_allclose(plan.sum(axis=1), p.a, rtol=0, atol=2 * TOL)
    np.testing.assert_allclose(plan.sum(axis=0), p.b, rtol=0, atol=2 * TOL)
    # Zero-weight points receive exactly nothing.
    assert (plan[p.a == 0] == 0).all() and (plan[:, p.b == 0] == 0).all()


@settings(deadline=None)
@given(p=problems())
def test_value_and_objective_match_the_plan(p):
    res = _solve(p)
    value = float((res.plan * p.C).sum())
    assert res.value >= 0  # nonnegative costs
    assert res.value == pytest.approx(value, rel=1e-12, abs=1e-15)
    # The plan is (to the tolerance) a probability matrix, so <P, C> is an average of C.
    slack = 4 * TOL * np.sqrt(p.C.size) * p.C.max()
    assert p.C.min() - slack <= res.value <= p.C.max() + slack
    # The dual objective equals the primal one, <P, C> + reg KL(P | a b^T) >= <P, C>.
    primal = _entropic_objective(res.plan, p.a, p.b, p.C, p.reg)
    assert res.objective == pytest.approx(primal, rel=1e-7, abs=1e-7 * p.reg)
    assert res.objective >= res.value - 1e-7 * p.reg


@settings(deadline=None)
@given(p=problems())
def test_potentials_reproduce_the_plan_and_zero_weights_get_the_c_transform(p):
    res = _solve(p)
    rows, cols = p.a > 0, p.b > 0
    gibbs = np.outer(p.a, p.b) * np.exp((res.f[:, None] + res.g[None, :] - p.C) / p.reg)
    sub = np.ix_(rows, cols)
    np.testing.assert_allclose(res.plan[sub], gibbs[sub], rtol=1e-8, atol=1e-14)
    # f_i = -reg log sum_j b_j exp((g_j - C_ij) / reg) where a_i = 0 (and likewise for g).
    for i in np.flatnonzero(~rows):
        z = (res.g[cols] - p.C[i, cols]) / p.reg + np.log(p.b[cols])
        assert res.f[i] == pytest.approx(-p.reg * np.logaddexp.reduce(z), rel=1e-9, abs=1e-9)
    for j in np.flatnonzero(~cols):
        z = (res.f[rows] - p.C[rows, j]) / p.reg + np.log(p.a[rows])
        assert res.g[j] == pytest.approx(-p.reg * np.logaddexp.reduce(z), rel=1e-9, abs=1e-9)


@settings(deadline=None)
@given(p=problems())
def test_value_lies_within_the_entropic_bias_of_exact_ot(p):
    """0 <= <P, C> - OT_0 <= reg KL(P | a b^T) <= reg min(H(a), H(b))."""
    res = _solve(p)
    exact = ot.emd2(p.a, p.b, p.C)
    entropy = min(-(w[w > 0] * np.log(w[w > 0])).sum() for w in (p.a, p.b))
    slack = 4 * TOL * np.sqrt(p.C.size) * p.C.max() + 1e-12
    assert res.value >= exact - slack
    assert res.value <= exact + p.reg * entropy + slack
    assert res.objective <= exact + p.reg * entropy + slack


# --------------------------------------------------------------------------- invariances


@settings(deadline=None)
@given(p=problems())
def test_swapping_the_sides_transposes_the_plan(backend, p):
    res = _solve(p, backend)
    swapped = sinkhorn(backend(p.b), backend(p.a), backend(p.C.T.copy()), reg=p.reg)
    np.testing.assert_allclose(backend.numpy(swapped.plan), backend.numpy(res.plan).T, atol=1e-8)
    assert float(swapped.value) == pytest.approx(float(res.value), rel=1e-7, abs=1e-10)
    assert float(swapped.objective) == pytest.approx(float(res.objective), rel=1e-7, abs=1e-10)


@settings(deadline=None)
@given(p=problems(), seed=seeds())
def test_permuting_samples_permutes_the_plan(p, seed):
    rng = np.random.default_rng(seed)
    pi, pj = rng.permutation(len(p.a)), rng.permutation(len(p.b))
    res = _solve(p)
    perm = sinkhorn(p.a[pi], p.b[pj], p.C[np.ix_(pi, pj)], reg=p.reg)
    np.testing.assert_allclose(perm.plan, res.plan[np.ix_(pi, pj)], atol=1e-8)
    assert perm.value == pytest.approx(res.value, rel=1e-7, abs=1e-10)


@settings(deadline=None)
@given(p=problems(), s=st.sampled_from([1e-3, 0.37, 5.0, 1e3]))
def test_scaling_cost_and_reg_together_scales_the_value(p, s):
    res = _solve(p)
    scaled = sinkhorn(p.a, p.b, s * p.C, reg=s * p.reg)
    np.testing.assert_allclose(scaled.plan, res.plan, atol=1e-8)
    assert scaled.value == pytest.approx(s * res.value, rel=1e-7, abs=1e-10 * s)
    assert scaled.objective == pytest.approx(s * res.objective, rel=1e-7, abs=1e-10 * s)


@settings(deadline=None)
@given(p=problems(), shift=st.floats(-5.0, 5.0))
def test_adding_a_constant_to_the_cost_keeps_the_plan(p, shift):
    res = _solve(p)
    moved = sinkhorn(p.a, p.b, p.C + shift, reg=p.reg)
    np.testing.assert_allclose(moved.plan, res.plan, atol=1e-8)
    assert moved.value == pytest.approx(res.value + shift, rel=1e-7, abs=1e-9)


@settings(deadline=None)
@given(p=problems(), eps_scaling=st.booleans(), overrelax=st.booleans())
def test_acceleration_options_change_only_the_iteration_count(p, eps_scaling, overrelax):
    res = _solve(p)
    other = _solve(p, eps_scaling=eps_scaling, overrelax=overrelax)
    assert other.converged and other.error <= TOL
    np.testing.assert_allclose(other.plan, res.plan, atol=1e-8)
    assert other.value == pytest.approx(res.value, rel=1e-7, abs=1e-10)


@settings(deadline=None)
@given(p=problems(), noise=st.sampled_from([0.0, 0.1, 10.0]), seed=st.integers(0, 2**16))
def test_a_warm_start_changes_only_the_iteration_count(p, noise, seed):
    # From the solution's own potentials (noise 0), a perturbed copy, or a poor
    # guess far off (noise 10 times the cost scale), the solution is the same.
    res = _solve(p)
    rng = np.random.default_rng(seed)
    f0 = res.f + noise * p.C.max() * rng.normal(size=res.f.shape)
    warm = _solve(p, init_f=f0)
    assert warm.converged and warm.error <= TOL
    np.testing.assert_allclose(warm.plan, res.plan, atol=1e-8)
    assert warm.value == pytest.approx(res.value, rel=1e-7, abs=1e-10)


def test_batch_warm_start_from_an_earlier_solve_cuts_iterations():
    # Learner episodes of different lengths against one expert trajectory, then new
    # episodes of the same policy: the mean potentials of the first solve start the
    # second, which converges to the same plans in fewer iterations.
    rng = np.random.default_rng(11)
    expert = rng.normal(size=(50, 6))
    center = rng.normal(size=6)
    first = [rng.normal(size=(int(m), 6)) + center for m in (300, 120, 40, 500)]
    second = [rng.normal(size=(int(m), 6)) + center for m in (280, 30, 450, 200)]
    res = sinkhorn_batch([cosine_cost(expert, y) for y in first], reg=0.01)
    f0 = np.mean([f - f.mean() for f in res.f], axis=0)
    costs = [cosine_cost(expert, y) for y in second]
    cold = sinkhorn_batch(costs, reg=0.01)
    warm = sinkhorn_batch(costs, reg=0.01, init_f=[f0, None, f0, f0])
    assert warm.converged.all() and (warm.errors <= TOL).all()
    for k in range(4):
        np.testing.assert_allclose(warm.plans[k], cold.plans[k], atol=1e-8)
    np.testing.assert_allclose(warm.values, cold.values, rtol=1e-7)
    assert warm.n_iter[1] == cold.n_iter[1]  # the cold-started problem is unchanged
    assert warm.n_iter[[0, 2, 3]].sum() < cold.n_iter[[0, 2, 3]].sum()


def test_warm_start_arguments_are_checked():
    C = np.random.default_rng(0).random((4, 6))
    with pytest.raises(ValueError, match=r"init_f must have shape \(4,\)"):
        sinkhorn(None, None, C, reg=0.1, init_f=np.zeros(6))
    with pytest.raises(ValueError, match="init_f contains non-finite"):
        sinkhorn(None, None, C, reg=0.1, init_f=np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(TypeError, match="init_f must be a numeric vector"):
        sinkhorn(None, None, C, reg=0.1, init_f="zeros")
    with pytest.raises(ValueError, match=r"one entry per cost matrix \(2\), got 1"):
        sinkhorn_batch([C, C], reg=0.1, init_f=[None])
    with pytest.raises(ValueError, match=r"init_f\[1\] must have shape"):
        sinkhorn_batch([C, C], reg=0.1, init_f=[None, np.zeros(3)])
    res = sinkhorn(None, None, torch.from_numpy(C), reg=0.1)
    warm = sinkhorn(None, None, torch.from_numpy(C), reg=0.1, init_f=res.f)  # a tensor
    # (numpy's comparison: the first torch.testing.assert_close imports for seconds)
    assert isinstance(warm.plan, torch.Tensor)
    np.testing.assert_allclose(warm.plan.numpy(), res.plan.numpy(), rtol=0, atol=1e-8)


# --------------------------------------------------------------------------- references


@settings(deadline=None)
@given(p=problems(zeros=False))
def test_agrees_with_pot_log_domain_sinkhorn(p):
    res = _solve(p)
    kw = dict(method="sinkhorn_log", numItermax=100_000, stopThr=1e-10)
    ref_value = ot.sinkhorn2(p.a, p.b, p.C, p.reg, **kw)
    ref_plan = ot.sinkhorn(p.a, p.b, p.C, p.reg, **kw)
    assert res.value == pytest.approx(float(ref_value), rel=1e-6, abs=1e-12)
    np.testing.assert_allclose(res.plan, ref_plan, rtol=0, atol=1e-7)


@settings(deadline=None)
@given(p=problems())
def test_numpy_and_torch_backends_agree(p):
    ref = _solve(p)
    res = sinkhorn(torch.from_numpy(p.a), torch.from_numpy(p.b), torch.from_numpy(p.C), reg=p.reg)
    assert isinstance(res.plan, torch.Tensor) and isinstance(res.value, torch.Tensor)
    np.testing.assert_allclose(res.plan.numpy(), ref.plan, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.f.numpy(), ref.f, rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.g.numpy(), ref.g, rtol=0, atol=1e-10)
    assert float(res.value) == pytest.approx(float(ref.value), rel=1e-12, abs=1e-15)
    assert float(res.objective) == pytest.approx(float(ref.objective), rel=1e-12, abs=1e-15)
    assert (res.n_iter, res.converged) == (ref.n_iter, ref.converged)


# --------------------------------------------------------------------------- batches


@settings(deadline=None)
@given(ps=st.lists(problems(), min_size=1, max_size=5), reg=st.floats(0.05, 1.0))
def test_batch_equals_single_solves(backend, ps, reg):
    # Rectangular problems both ways round (n > m ones are solved transposed inside).
    costs = [p.C / max(p.C.max(), 1e-12) for p in ps]
    batch = sinkhorn_batch(
        [backend(c) for c in costs],
        reg=reg,
        a=[backend(p.a) for p in ps],
        b=[backend(p.b) for p in ps],
    )
    assert isinstance(batch, SinkhornBatchResult) and len(batch) == len(ps)
    assert tuple(batch.values.shape) == (len(ps),) and backend.is_native(batch.values)
    assert batch.converged.all() and (batch.errors <= TOL).all()
    for k, (p, c) in enumerate(zip(ps, costs, strict=True)):
        single = sinkhorn(p.a, p.b, c, reg=reg)
        item = batch[k]
        assert isinstance(item, SinkhornResult)
        plan = backend.numpy(batch.plans[k])
        assert plan.shape == c.shape
        np.testing.assert_allclose(plan, single.plan, rtol=0, atol=1e-8)
        np.testing.assert_allclose(backend.numpy(item.plan), plan)
        assert float(batch.values[k]) == pytest.approx(single.value, rel=1e-7, abs=1e-10)
        assert float(batch.objectives[k]) == pytest.approx(single.objective, rel=1e-7, abs=1e-10)
        assert float(item.value) == float(batch.values[k])
        assert batch.f[k].shape == (c.shape[0],) and batch.g[k].shape == (c.shape[1],)
        # Potentials agree up to the constant they are defined up to.
        support = np.ix_(p.a > 0, p.b > 0)
        fg = backend.numpy(batch.f[k])[:, None] + backend.numpy(batch.g[k])[None, :]
        fg1 = single.f[:, None] + single.g[None, :]
        np.testing.assert_allclose(fg[support], fg1[support], rtol=0, atol=1e-7)
        assert _marginal_errors(plan, p.a, p.b) <= 2 * TOL


def test_batch_mixes_tall_wide_and_tiny_problems():
    rng = np.random.default_rng(7)
    shapes = [(40, 3), (3, 40), (1, 1), (1, 17), (23, 1), (12, 12), (31, 29)]
    costs = [rng.random(s) for s in shapes]
    batch = sinkhorn_batch(costs, reg=0.1)
    for k, c in enumerate(costs):
        single = sinkhorn(None, None, c, reg=0.1)
        assert batch.plans[k].shape == c.shape
        np.testing.assert_allclose(batch.plans[k], single.plan, atol=1e-8)
        assert batch.values[k] == pytest.approx(single.value, rel=1e-7)
        n, m = c.shape
        np.testing.assert_allclose(batch.plans[k].sum(axis=1), np.full(n, 1 / n), atol=2 * TOL)
        np.testing.assert_allclose(batch.plans[k].sum(axis=0), np.full(m, 1 / m), atol=2 * TOL)


def test_batch_splits_unequal_sizes_into_chunks_and_matches_singles(monkeypatch):
    # Lower the thresholds so that small problems exercise the size split: the long
    # problems share a chunk, the short ones are not padded to their length.
    monkeypatch.setattr(_batching, "_CHUNK_MIN_ENTRIES", 200)
    rng = np.random.default_rng(3)
    shapes = [(10, 60), (10, 57), (10, 55), (10, 20), (10, 18), (10, 8), (10, 7), (60, 10)]
    costs = [rng.random(s) for s in shapes]
    chunks = []
    real = _iteration.solve_chunk

    def spy(problems, *args):
        chunks.append(sorted(c.shape for c in problems[0]))
        return real(problems, *args)

    monkeypatch.setattr(_iteration, "solve_chunk", spy)
    batch = sinkhorn_batch(costs, reg=0.05)
    # Largest first, (60, 10) solved transposed: 57 and 55 columns pad to 60 within
    # the ratio, 20 would not (and the chunk holds 2,400 >= 200 entries), and so on.
    assert chunks == [
        [(10, 55), (10, 57), (10, 60), (10, 60)],
        [(10, 18), (10, 20)],
        [(7, 10), (8, 10)],  # solved transposed too
    ]
    for k, c in enumerate(costs):
        single = sinkhorn(None, None, c, reg=0.05)
        np.testing.assert_allclose(batch.plans[k], single.plan, atol=1e-8)
        assert batch.values[k] == pytest.approx(single.value, rel=1e-7)


@pytest.fixture(scope="module")
def newton_cycle() -> tuple[np.ndarray, float]:
    """The cost of tests/occmatch/data/newton_cycle.npz and POT's value for it (once)."""
    data = np.load(Path(__file__).parent / "data" / "newton_cycle.npz")
    C = cosine_cost(data["expert"].astype(np.float64), data["learner"].astype(np.float64))
    a, b = np.full(50, 1 / 50), np.full(1000, 1 / 1000)
    # Costs lie in [0, 2], so the kernel exp(-C / 0.01) stays within float64's range and
    # POT's plain Sinkhorn matches its log-domain one (to 1e-16 here) ten times faster.
    ref = ot.sinkhorn(a, b, C, 0.01, method="sinkhorn", stopThr=1e-11, numItermax=200_000)
    return C, float((ref * C).sum())


@pytest.mark.parametrize("overrelax", [True, False])
def test_newton_steps_that_lower_the_semi_dual_are_not_kept(overrelax, newton_cycle):
    # A 50-point expert trajectory against a 1000-step learner episode (cosine cost
    # on [normalised state, action], reg 0.01) on which accepting Newton steps that
    # lowered the semi-dual, because they lowered the gradient norm, made the
    # iteration cycle and then settle on a plan of mass 446 (marginal error 434).
    C, ref_value = newton_cycle
    res = sinkhorn(None, None, C, reg=0.01, overrelax=overrelax)
    assert res.converged and res.error <= TOL
    assert float(res.value) == pytest.approx(ref_value, rel=1e-7)


def test_padding_at_a_tiny_reg_gives_zero_kernel_entries_without_a_warning():
    # The padding cost (1e300) over a tiny reg overflows float64 to -inf, whose
    # kernel entry is exactly 0: this used to emit "overflow encountered in
    # multiply" (a RuntimeWarning) from the kernel computation.
    from occmatch import _kernels

    C = np.full((2, 3, 4), _iteration.PAD_COST)
    C[0, :2, :3] = [[0.0, 1.0, 0.5], [1.0, 0.0, 0.25]]
    C[1] = 0.5
    row_ok = np.ones((2, 3), dtype=bool)
    col_ok = np.ones((2, 4), dtype=bool)
    row_ok[0, 2] = col_ok[0, 3] = False
    zeros = np.zeros((2, 3)), np.zeros((2, 4))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for masked in (True, False):
            K, n_low = _kernels.stabilised_kernels(
                C, *zeros, np.array([1e-10, 1e-10]), row_ok, col_ok, masked=masked
            )
            assert np.isfinite(K).all()
            assert (K[0, 2] == 0).all() and (K[0, :, 3] == 0).all()
            np.testing.assert_array_equal(K[0, :2, :3], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
            assert n_low.tolist() == [10, 12]
        # And through the public batch, whose chunk pads the smaller problem.
        small = np.array([[0.0, 1.0], [1.0, 0.0]])
        res = sinkhorn_batch([small, 0.5 * _hard_problem(4, 5)], reg=1e-10)
    assert res.converged.all() and np.isfinite(res.values).all()
    np.testing.assert_allclose(res.plans[0], np.eye(2) / 2, atol=1e-12)


# --------------------------------------------------------------------------- gradients


@settings(deadline=None)
@given(p=problems())
def test_objective_gradient_is_the_plan(p):
    C = torch.tensor(p.C, requires_grad=True)
    res = sinkhorn(torch.from_numpy(p.a), torch.from_numpy(p.b), C, reg=p.reg)
    assert res.objective.requires_grad and not res.plan.requires_grad
    res.objective.backward()
    np.testing.assert_allclose(C.grad.numpy(), res.plan.numpy(), rtol=0, atol=1e-15)
    # value = <P, C> with the plan held fixed has the same gradient.
    C2 = torch.tensor(p.C, requires_grad=True)
    res2 = sinkhorn(torch.from_numpy(p.a), torch.from_numpy(p.b), C2, reg=p.reg)
    res2.value.backward()
    np.testing.assert_allclose(C2.grad.numpy(), res2.plan.numpy(), rtol=0, atol=1e-15)
    assert res2.value.item() == pytest.approx(float((res2.plan * C2.detach()).sum()), rel=1e-12)


@settings(deadline=None)
@given(p=problems(zeros=False), seed=seeds())
def test_objective_matches_finite_differences_along_a_random_direction(p, seed):
    """d/dh objective(C + h D) at 0 equals <P, D> (the envelope theorem)."""
    D = np.random.default_rng(seed).normal(size=p.C.shape)
    tight = 1e-12
    res = sinkhorn(p.a, p.b, p.C, reg=p.reg, tol=tight)
    h = 1e-5 * max(p.C.max(), p.reg)
    up = sinkhorn(p.a, p.b, p.C + h * D, reg=p.reg, tol=tight).objective
    down = sinkhorn(p.a, p.b, p.C - h * D, reg=p.reg, tol=tight).objective
    fd = (up - down) / (2 * h)
    exact = float((res.plan * D).sum())
    assert fd == pytest.approx(exact, rel=1e-5, abs=1e-6 * np.abs(D).max())


# --------------------------------------------------------------------------- dtypes, devices


@settings(deadline=None)
@given(p=problems())
def test_float32_numpy_gives_float32_results_matching_float64(p):
    C32 = p.C.astype(np.float32)
    res = sinkhorn(p.a, p.b, C32, reg=p.reg)
    for x in (res.value, res.objective, res.plan, res.f, res.g):
        assert x.dtype == np.float32
    ref = sinkhorn(p.a, p.b, C32.astype(np.float64), reg=p.reg)
    np.testing.assert_allclose(res.plan, ref.plan, rtol=1e-6, atol=1e-9)
    assert float(res.value) == pytest.approx(ref.value, rel=1e-6, abs=1e-9)
    # And the float32 cost's own rounding moves the value by no more than float32 precision.
    assert float(res.value) == pytest.approx(_solve(p).value, rel=1e-5, abs=1e-7 * p.C.max())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_torch_dtype_and_device_are_preserved(dtype):
    rng = np.random.default_rng(3)
    C = torch.tensor(rng.random((6, 9)), dtype=dtype)
    res = sinkhorn(None, None, C, reg=0.1)
    for x in (res.value, res.objective, res.plan, res.f, res.g):
        assert isinstance(x, torch.Tensor)
        assert x.dtype == dtype and x.device == C.device
    assert res.value.shape == () and res.plan.shape == (6, 9)
    assert res.f.shape == (6,) and res.g.shape == (9,)
    ref = sinkhorn(None, None, C.double().numpy(), reg=0.1)
    tol = 1e-6 if dtype == torch.float32 else 1e-14
    np.testing.assert_allclose(res.plan.double().numpy(), ref.plan, rtol=tol, atol=1e-12)
    batch = sinkhorn_batch([C, C[:4].T], reg=0.1)
    assert batch.values.dtype == dtype and batch.plans[1].dtype == dtype
    Cg = C.clone().requires_grad_(True)
    resg = sinkhorn(None, None, Cg, reg=0.1)
    assert resg.value.dtype == dtype and resg.objective.dtype == dtype


def test_numpy_scalars_and_plain_lists():
    res = sinkhorn(None, None, np.array([[0.0, 1.0], [1.0, 0.0]]), reg=0.05)
    assert isinstance(res.value, np.floating) and np.ndim(res.value) == 0
    listed = sinkhorn([0.5, 0.5], [0.5, 0.5], [[0.0, 1.0], [1.0, 0.0]], reg=0.05)
    assert isinstance(listed.plan, np.ndarray) and listed.plan.dtype == np.float64
    np.testing.assert_allclose(listed.plan, res.plan)


def _hamming(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Integer cost: the number of differing coordinates."""
    return (x[:, None] != y[None]).sum(-1)


def test_integer_and_boolean_costs_give_float64_results():
    rng = np.random.default_rng(4)
    x, y = rng.integers(0, 2, (30, 8)), rng.integers(0, 2, (40, 8))
    C = _hamming(x, y)
    assert C.dtype.kind == "i"
    res = sinkhorn(None, None, C, reg=0.5)
    ref = sinkhorn(None, None, C.astype(np.float64), reg=0.5)
    for r in (res.value, res.objective, res.plan, res.f, res.g):
        assert r.dtype == np.float64
    assert res.value == ref.value and res.value > 0
    np.testing.assert_array_equal(res.plan, ref.plan)
    # Unsigned integers and booleans (a 0/1 mismatch cost) promote the same way.
    Cu = C.astype(np.uint8)
    assert sinkhorn(None, None, Cu, reg=0.5).value == ref.value
    Cb = x[:, None, 0] != y[None, :, 0]
    resb = sinkhorn(None, None, Cb, reg=0.1)
    refb = sinkhorn(None, None, Cb.astype(np.float64), reg=0.1)
    assert resb.plan.dtype == np.float64 and resb.value == refb.value
    assert resb.value.dtype == np.float64 and not isinstance(resb.value, np.bool_)
    # A batch of integer costs, and plain lists of integers.
    batch = sinkhorn_batch([C, C[:5].T], reg=0.5)
    assert batch.values.dtype == np.float64 and batch.plans[1].dtype == np.float64
    assert batch.values[0] == ref.value
    listed = sinkhorn(None, None, C.tolist(), reg=0.5)
    assert listed.plan.dtype == np.float64 and listed.value == ref.value


@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.bool])
def test_integer_and_boolean_tensor_costs_give_float64_tensors(dtype):
    rng = np.random.default_rng(5)
    x, y = rng.integers(0, 2, (12, 5)), rng.integers(0, 2, (9, 5))
    C = _hamming(x, y) if dtype != torch.bool else x[:, None, 0] != y[None, :, 0]
    res = sinkhorn(None, None, torch.from_numpy(C).to(dtype), reg=0.3)
    ref = sinkhorn(None, None, C.astype(np.float64), reg=0.3)
    for r in (res.value, res.objective, res.plan, res.f, res.g):
        assert isinstance(r, torch.Tensor) and r.dtype == torch.float64
    assert float(res.value) == float(ref.value)
    batch = sinkhorn_batch([torch.from_numpy(C).to(dtype)], reg=0.3)
    assert batch.values.dtype == torch.float64


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.ones((3, 4), dtype=complex), "must hold real numbers, got dtype complex128"),
        (torch.ones((3, 4), dtype=torch.complex64), "must hold real numbers"),
        (np.array([["a", "b"], ["c", "d"]]), "must be a numeric matrix, got dtype <U1"),
        (np.ones((3, 4), dtype=object), "must be a numeric matrix, got dtype object"),
        ([[0.0, 1.0], [1.0]], "could not be read as an array"),
        (np.array(["2020-01-01"], dtype="datetime64[D]").reshape(1, 1), "must be a numeric matrix"),
    ],
)
def test_non_real_cost_matrices_are_rejected(bad, match):
    with pytest.raises(TypeError, match=rf"^C {match}"):
        sinkhorn(None, None, bad, reg=0.1)
    ok = np.ones((2, 2)) if not isinstance(bad, torch.Tensor) else torch.ones((2, 2))
    with pytest.raises(TypeError, match=rf"^costs\[1\] {match}"):
        sinkhorn_batch([ok, bad], reg=0.1)


# --------------------------------------------------------------------------- convergence flag


def _hard_problem(n=20, m=30, seed=0):
    return np.random.default_rng(seed).random((n, m))


def test_max_iter_reached_warns_and_flags_the_result():
    C = _hard_problem()
    with pytest.warns(ConvergenceWarning, match="max_iter=3"):
        res = sinkhorn(None, None, C, reg=0.05, max_iter=3)
    assert res.converged is False
    assert res.n_iter <= 3
    assert res.error > TOL
    n, m = C.shape
    assert res.error == pytest.approx(
        _marginal_errors(res.plan, np.full(n, 1 / n), np.full(m, 1 / m)), rel=1e-6
    )
    assert np.isfinite(res.plan).all()


def test_batch_flags_only_the_unconverged_problems():
    easy = np.array([[0.0, 1.0], [1.0, 0.0]]) * 1e-6  # separable to rounding: one iteration
    with pytest.warns(ConvergenceWarning, match="1 of 2"):
        batch = sinkhorn_batch([_hard_problem(), easy], reg=0.05, max_iter=3)
    assert batch.converged.tolist() == [False, True]
    assert batch.errors[0] > TOL and batch.errors[1] <= TOL


def _readme_example():
    rng = np.random.default_rng(0)
    return rng.normal(size=(50, 14)), rng.normal(size=(1000, 14))


#: The converged value of the README's example at reg 1e-4 (sinkhorn_distance).
_README_VALUE = 0.43335780


@pytest.mark.parametrize("memory", [None, 600_000], ids=["dense", "bounded"])
def test_a_budget_ending_in_the_epsilon_schedule_is_an_error(memory):
    # before: sinkhorn_distance(reg=1e-4, max_iter=50) returned 4.2e-10 with a warning,
    # the later stages of the schedule having had no iteration at all
    from occmatch import EpsilonScalingError, sinkhorn_distance

    x, y = _readme_example()
    with pytest.raises(EpsilonScalingError, match=r"max_iter=50 ran out during epsilon") as e:
        sinkhorn_distance(x, y, reg=1e-4, max_iter=50, memory=memory)
    assert "requested reg=0.0001" in str(e.value) and "allow_coarser=True" in str(e.value)
    assert e.value.reached > 1e-4 and e.value.max_iter == 50
    assert isinstance(e.value, ValueError)
    C = cosine_cost(x, y)
    with pytest.raises(EpsilonScalingError):
        sinkhorn(None, None, C, reg=1e-4, max_iter=50, memory=memory)
    with pytest.warns(ConvergenceWarning, match="belong to reg up to"):
        res = sinkhorn(None, None, C, reg=1e-4, max_iter=50, memory=memory, allow_coarser=True)
    assert res.reg == e.value.reached and res.converged is False
    assert float(res.value) == pytest.approx(_README_VALUE, rel=0.05)
    assert sinkhorn(None, None, C, reg=1e-4, memory=memory).reg == 1e-4


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
def test_no_budget_returns_another_problems_value_without_an_error():
    # every max_iter that ends inside the schedule (52 iterations here) raises; the
    # first that reaches reg = 1e-4 returns a value within 5% of the converged one
    from occmatch import EpsilonScalingError

    C = cosine_cost(*_readme_example())
    first = None
    for max_iter in range(1, 60):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                res = sinkhorn(None, None, C, reg=1e-4, max_iter=max_iter)
        except EpsilonScalingError as exc:
            assert first is None and exc.reached > 1e-4
            continue
        first = first or res
        assert res.reg == 1e-4
    assert first is not None and float(first.value) == pytest.approx(_README_VALUE, rel=0.05)


def _sweep_max_iter(C, max_iters, reg=1e-4, **kw):
    """``{max_iter: (result or None where EpsilonScalingError, warning messages)}``."""
    from occmatch import EpsilonScalingError

    out = {}
    for max_iter in max_iters:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            try:
                res = sinkhorn(None, None, C, reg=reg, max_iter=max_iter, **kw)
            except EpsilonScalingError:
                res = None
        out[max_iter] = res, [str(w.message) for w in caught]
    return out


def _check_sweep(outcomes, reference, *, allow_far=()):
    """Every returned value within 5% of ``reference`` (but ``allow_far``), each
    unconverged one warned as approximate with a finite plan of total mass one;
    returns the max_iters whose value was more than 5% off."""
    far = []
    for max_iter, (res, messages) in outcomes.items():
        if res is None:
            continue
        value = float(res.value)
        assert np.isfinite(value), max_iter
        if res.plan is not None:
            assert np.isfinite(res.plan).all() and res.plan.sum() == pytest.approx(1, abs=1e-12)
        if not res.converged:
            assert any("approximate" in m for m in messages), (max_iter, messages)
        if abs(value - reference) > 0.05 * abs(reference):
            far.append(max_iter)
    assert set(far) <= set(allow_far), far
    return far


@pytest.mark.slow  # (over 8 s beside a training: the full suite runs it)
def test_an_unconverged_solve_at_reg_returns_its_best_iterate():
    # before: max_iter 55, 60 and 67 returned 2.4e5, 2.28 and 3e20 (plans of total mass
    # 5e5, 5.3 and 7e20): the Newton step of the last iteration, never judged, was
    # recorded with the column scalings of the step before it. Now the step is judged
    # and a plain column update ends the solve: every max_iter that reaches reg (53
    # on) is within 0.02% of the converged value
    C = cosine_cost(*_readme_example())
    outcomes = _sweep_max_iter(C, range(1, 131))
    assert [k for k, (res, _) in outcomes.items() if res is None] == list(range(1, 53))
    assert not outcomes[55][0].converged and not outcomes[67][0].converged
    _check_sweep(outcomes, _README_VALUE)
    # the same without plans (values and marginals from the kernel products)
    outcomes = _sweep_max_iter(C, range(53, 75), plan=False)
    _check_sweep(outcomes, _README_VALUE)
    # and the metric, as the issue called it
    from occmatch import sinkhorn_distance

    for max_iter in (55, 60, 67):
        with pytest.warns(ConvergenceWarning, match="values are approximate"):
            d = sinkhorn_distance(*_readme_example(), reg=1e-4, max_iter=max_iter)
        assert float(d) == pytest.approx(_README_VALUE, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("memory", [None, 1_500_000], ids=["dense", "bounded"])
def test_every_budget_returns_a_value_near_the_converged_one_or_an_error(memory):
    # max_iter 1 to 400 on the README's example: an EpsilonScalingError below the
    # final stage (52 iterations dense, 108 passes bounded), within 5% after
    x, y = _readme_example()
    outcomes = _sweep_max_iter(bounded.SampleCost(x, y), range(1, 401), memory=memory)
    assert sum(res is None for res, _ in outcomes.values()) == (52 if memory is None else 108)
    _check_sweep(outcomes, _README_VALUE)


def test_a_tiny_budget_at_reg_returns_a_plan_of_mass_one_and_says_approximate():
    # without epsilon-scaling a few iterations at reg cannot reach 5% of the
    # converged value: the result is then finite, its plan of mass one, its warning
    # says approximate (the first 21 max_iters here: 5-7% off)
    C = _tiny_budget_problem()
    reference = float(sinkhorn(None, None, C, reg=0.002, eps_scaling=False).value)
    outcomes = _sweep_max_iter(C, range(1, 61), reg=0.002, eps_scaling=False)
    far = _check_sweep(outcomes, reference, allow_far=range(1, 25))
    assert far == list(range(1, len(far) + 1))


def _tiny_budget_problem():
    return np.random.default_rng(1).random((40, 300)) * 2


def test_a_coarser_solve_is_its_stages_best_iterate():
    # before: allow_coarser=True at max_iter 25 and 41 returned 63.7 and 4996 (the
    # stage's unjudged Newton step); now the coarser problem's value, near 0.433
    C = cosine_cost(*_readme_example())
    for max_iter in (13, 25, 29, 41, 45):
        with pytest.warns(ConvergenceWarning, match="belong to reg"):
            res = sinkhorn(None, None, C, reg=1e-4, max_iter=max_iter, allow_coarser=True)
        assert res.reg > 1e-4 and res.plan.sum() == pytest.approx(1, abs=1e-12)
        assert float(res.value) == pytest.approx(_README_VALUE, rel=0.05)


def test_a_batch_labels_each_coarser_problem():
    from occmatch import EpsilonScalingError

    C = cosine_cost(*_readme_example())
    with pytest.raises(EpsilonScalingError, match="for 2 of 2 problem"):
        sinkhorn_batch([C, C[:, :500]], reg=1e-4, max_iter=50)
    with pytest.warns(ConvergenceWarning, match="2 of 2 problem"):
        res = sinkhorn_batch([C, C[:, :500]], reg=1e-4, max_iter=50, allow_coarser=True)
    assert (res.regs > 1e-4).all() and not res.converged.any() and res[1].reg == res.regs[1]
    with pytest.raises(TypeError, match="allow_coarser"):
        sinkhorn_batch([C], reg=1e-4, allow_coarser="yes")


def test_a_converged_solve_emits_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = sinkhorn(None, None, _hard_problem(), reg=0.05)
    assert res.converged and res.n_iter >= 1


@settings(deadline=None)
@given(n=st.integers(1, MAX_SIDE), seed=seeds())
def test_small_reg_approaches_the_exact_assignment(n, seed):
    """Equal-size uniform sets, costs in [0, 1], reg 1e-3: the entropic value lies
    between the optimal assignment and the assignment plus the bias reg log(n)."""
    C = np.random.default_rng(seed).random((n, n))
    res = sinkhorn(None, None, C, reg=1e-3)
    assert res.converged and res.error <= TOL
    rows, cols = linear_sum_assignment(C)
    exact = C[rows, cols].mean()
    slack = 4 * TOL * n
    assert exact - slack <= res.value <= exact + 1e-3 * np.log(n) + slack


def _count_newton_steps(monkeypatch) -> list:
    """Record the number of problems of every Newton step the solver takes."""
    steps = []
    real = _newton.newton_step

    def spy(st, sel):
        u = real(st, sel)
        steps.append(len(u))
        return u

    monkeypatch.setattr(_newton, "newton_step", spy)
    return steps


def _clustered_problem(n: int, m: int, seed: int = 11):
    """Squared distances between a few clusters and one blob, weights with zeros."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 2)) + rng.integers(0, 3, (n, 1))  # a few clusters
    y = rng.normal(size=(m, 2)) * 0.7
    C = ((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=2)
    C /= C.max()
    return random_weights(rng, n, 0.1), random_weights(rng, m, 0.1), C


def _check_against_pot(a, b, C, reg, res, method):
    assert res.converged and _marginal_errors(res.plan, a, b) <= 2 * TOL
    rows, cols = a > 0, b > 0
    sub = np.ix_(rows, cols)
    ref = ot.sinkhorn(
        a[rows], b[cols], C[sub], reg, method=method, numItermax=100_000, stopThr=1e-10
    )
    np.testing.assert_allclose(res.plan[sub], ref, rtol=0, atol=1e-8)
    assert res.value == pytest.approx(float((ref * C[sub]).sum()), rel=1e-6)


@pytest.mark.parametrize(("reg", "polished"), [(0.05, False), (0.01, True)])
def test_newton_waits_for_problems_that_plain_iterations_finish_soon(reg, polished, monkeypatch):
    """A problem enters Newton mode only if plain iterations, at its last rate, would
    need more than NEWTON_MIN_REMAINING more: the clustered problem converges in a few
    plain iterations at reg 0.05 and needs the polish at reg 0.01; both converge to
    the same plan as with Newton entered on the error alone."""
    steps = _count_newton_steps(monkeypatch)
    a, b, C = _clustered_problem(300, 270)
    res = sinkhorn(a, b, C, reg=reg)
    assert bool(steps) is polished
    monkeypatch.setattr(_newton, "NEWTON_MIN_REMAINING", 0.0)
    eager = sinkhorn(a, b, C, reg=reg)
    assert res.converged and eager.converged
    assert _marginal_errors(res.plan, a, b) <= 2 * TOL
    np.testing.assert_allclose(res.plan, eager.plan, rtol=0, atol=1e-8)


@pytest.mark.parametrize("reg", [0.05, 0.01])
def test_newton_polished_problems_match_pot(reg, monkeypatch):
    """Clustered problems with zero weights (300 x 270, below the Newton size limit):
    the polished iteration, single and batched, agrees with POT. (Entry on the error
    alone: at reg 0.05 plain iterations would finish this one soon, and no Newton step
    would be taken.)"""
    monkeypatch.setattr(_newton, "NEWTON_MIN_REMAINING", 0.0)
    steps = _count_newton_steps(monkeypatch)
    a, b, C = _clustered_problem(300, 270)
    res = sinkhorn(a, b, C, reg=reg)
    assert steps, "the solve should have taken Newton steps"
    _check_against_pot(a, b, C, reg, res, method="sinkhorn_log")
    batch = sinkhorn_batch([C, C.T], reg=reg, a=[a, b], b=[b, a])
    np.testing.assert_allclose(batch.plans[0], res.plan, atol=1e-9)
    np.testing.assert_allclose(batch.plans[1], res.plan.T, atol=1e-9)


@pytest.fixture(scope="module")
def above_newton_size():
    """A clustered problem whose smaller side exceeds the Newton size limit."""
    n = _newton.NEWTON_MAX_SIDE + 16
    return _clustered_problem(n, n + 40, seed=5)


def _count_cg_steps(monkeypatch) -> list:
    """Record the number of problems of every conjugate-gradient Newton step."""
    steps = []
    real = _newton.newton_cg_step

    def spy(st, which, tol):
        u = real(st, which, tol)
        steps.append(len(u))
        return u

    monkeypatch.setattr(_newton, "newton_cg_step", spy)
    return steps


@pytest.mark.parametrize("overrelax", [True, False])
def test_above_the_newton_size_the_polish_takes_conjugate_gradients_and_matches_pot(
    overrelax, above_newton_size, monkeypatch
):
    """Both sides above the size limit of a formed Hessian: no Hessian is formed, the
    Newton steps solve by conjugate gradients, over-relaxed or not, single and batched
    (with a problem solved transposed), and the plan is POT's."""
    formed, cg_steps = _count_newton_steps(monkeypatch), _count_cg_steps(monkeypatch)
    a, b, C = above_newton_size
    reg = 0.01  # the kernel stays above float64's range: POT's plain Sinkhorn is exact
    res = sinkhorn(a, b, C, reg=reg, overrelax=overrelax)
    assert formed == [] and cg_steps and set(cg_steps) == {1}
    _check_against_pot(a, b, C, reg, res, method="sinkhorn")
    batch = sinkhorn_batch([C, C.T], reg=reg, a=[a, b], b=[b, a], overrelax=overrelax)
    assert formed == [] and 2 in cg_steps
    np.testing.assert_allclose(batch.plans[0], res.plan, atol=1e-9)
    np.testing.assert_allclose(batch.plans[1], res.plan.T, atol=1e-9)


@pytest.mark.slow
def test_conjugate_gradient_steps_cut_the_iterations_above_the_newton_size(monkeypatch):
    """Trajectory-like data (noisy copies of one curve, shifted along it) at reg 0.01,
    where plain iterations are slow: with the polish's entry made impossible they need
    more than ten times the iterations, for the same plan."""
    rng = np.random.default_rng(0)
    k = np.arange(1, 15)
    x = np.sin(np.outer(rng.uniform(0, 2 * np.pi, 1100), k)) + 0.1 * rng.normal(size=(1100, 14))
    y = np.sin(np.outer(rng.uniform(0, 2 * np.pi, 1120), k) + 0.4)
    y += 0.1 * rng.normal(size=y.shape)
    C = cosine_cost(x, y)
    polished = sinkhorn(None, None, C, reg=0.01)
    monkeypatch.setattr(_newton, "NEWTON_START", 0.0)
    plain = sinkhorn(None, None, C, reg=0.01)
    assert polished.converged and plain.converged
    assert polished.n_iter * 10 < plain.n_iter, (polished.n_iter, plain.n_iter)
    np.testing.assert_allclose(polished.plan, plain.plan, rtol=0, atol=2e-9)
    assert polished.value == pytest.approx(plain.value, rel=1e-8)


def test_the_state_holds_no_hessian_above_the_newton_size():
    from occmatch._state import State

    for n, side in ((_newton.NEWTON_MAX_SIDE, _newton.NEWTON_MAX_SIDE), (1100, 0)):
        C = np.zeros((1, n, n + 3))
        F, G = np.zeros((1, n)), np.zeros((1, n + 3))
        ok_r, ok_c = np.ones((1, n), bool), np.ones((1, n + 3), bool)
        st = State.start([C[0]], np.array([[n, n + 3]]), C, np.zeros(1), F + 1 / n,
                         G + 1 / (n + 3), ok_r, ok_c, F, G, 0.1, False)  # fmt: skip
        assert st.polish.hess.shape == (1, side, side)


def test_a_poor_warm_start_does_not_make_over_relaxation_diverge():
    """A SIL fixed-cost pair of the absorbing form (50 expert points against an episode
    of 386 steps and its absorbing point, weights 1/1000 and 0.614), warm-started from
    another episode's potentials: over-relaxation, adapted while the error was still
    0.6, made the error grow to NaN within max_iter. A problem whose error grows returns
    to plain updates, and the solve converges as the cold one does."""
    data = np.load(Path(__file__).parent / "data" / "warm-start-divergence.npz")
    C, b, f0, reg = data["cost"].astype(np.float64), data["b"], data["init_f"], float(data["reg"])
    warm = sinkhorn_batch([C], reg=reg, b=[b], init_f=[f0], max_iter=2000)
    cold = sinkhorn_batch([C], reg=reg, b=[b], max_iter=2000)
    assert warm.converged.all() and cold.converged.all()
    assert np.isfinite(warm.plans[0]).all() and warm.n_iter[0] < 200
    np.testing.assert_allclose(warm.plans[0], cold.plans[0], rtol=0, atol=1e-8)
