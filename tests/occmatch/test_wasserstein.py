"""Exact optimal transport cost: wasserstein_distance."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import ot
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

import occmatch
from occmatch import (
    ConvergenceWarning,
    LearnedCosineCost,
    sinkhorn_distance,
    wasserstein_distance,
)
from occmatch.costs import COSTS
from tests.strategies import cost_names, seeds


@pytest.fixture(params=["numpy", "torch"])
def array_of(request):
    """Convert float64 numpy data to the backend under test."""
    if request.param == "numpy":
        return lambda a: np.asarray(a)
    return lambda a: torch.as_tensor(a)


def _value(x) -> float:
    return float(x.detach()) if isinstance(x, torch.Tensor) else float(x)


@given(
    n=st.integers(1, 9),
    d=st.integers(1, 4),
    seed=seeds(),
    cost=cost_names(),
    ties=st.booleans(),
)
def test_uniform_equal_sizes_equal_the_assignment_cost(n, d, seed, cost, ties):
    # With n points on each side and uniform weights, an optimal plan is a
    # permutation (Birkhoff), so W is the optimal assignment's mean cost, ties or not.
    rng = np.random.default_rng(seed)
    if ties:
        x, y = rng.integers(-2, 3, (n, d)).astype(float), rng.integers(-2, 3, (n, d)).astype(float)
    else:
        x, y = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    C = COSTS[cost](x, y)
    rows, cols = linear_sum_assignment(C)
    expected = C[rows, cols].mean()
    assert np.isclose(wasserstein_distance(x, y, cost=cost), expected, rtol=1e-12, atol=1e-12)


@given(
    n=st.integers(1, 12),
    m=st.integers(1, 12),
    seed=seeds(),
    cost=cost_names(),
)
def test_weighted_matches_pot_emd2(n, m, seed, cost):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    a = rng.random(n) * (rng.random(n) > 0.2)  # some zero weights
    b = rng.random(m)
    a[0] += 0.1
    a, b = a / a.sum(), b / b.sum()
    expected = ot.emd2(a, b, COSTS[cost](x, y))
    w = wasserstein_distance(x, y, cost=cost, expert_weights=a, learner_weights=b)
    assert np.isclose(w, expected, rtol=1e-10, atol=1e-12)


@given(n=st.integers(5, 30), m=st.integers(5, 40), seed=seeds())
def test_bounds_the_sinkhorn_distance_which_approaches_it(n, m, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 6)), rng.normal(size=(m, 6))
    w = float(wasserstein_distance(x, y))
    # The entropic plan is a transport plan (to the marginal tolerance), so its
    # cost is at least the exact optimum, and the gap <P_eps, C> - W is at most
    # eps * log(n m) for uniform weights (the entropy of the independent plan).
    for reg in (0.1, 0.01):
        s = float(sinkhorn_distance(x, y, reg=reg))
        assert w - 1e-8 <= s <= w + reg * np.log(n * m)


def test_sinkhorn_at_small_reg_is_close_on_a_paper_sized_problem():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(50, 14)), rng.normal(size=(300, 14))
    w = float(wasserstein_distance(x, y))
    s = float(sinkhorn_distance(x, y, reg=1e-3))
    assert 0.0 <= s - w < 1e-3 * w


def test_one_point_per_side_is_the_cost(array_of):
    x, y = array_of(np.array([[1.0, 2.0, 0.5]])), array_of(np.array([[-1.0, 0.5, 2.0]]))
    for name, fn in COSTS.items():
        assert np.isclose(_value(wasserstein_distance(x, y, cost=name)), _value(fn(x, y)[0, 0]))


@given(n=st.integers(1, 10), m=st.integers(1, 10), seed=seeds())
def test_symmetric_and_permutation_invariant(n, m, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    w = wasserstein_distance(x, y, cost="euclidean")
    assert np.isclose(w, wasserstein_distance(y, x, cost="euclidean"), rtol=1e-12)
    px, py = rng.permutation(n), rng.permutation(m)
    assert np.isclose(w, wasserstein_distance(x[px], y[py], cost="euclidean"), rtol=1e-12)
    assert w >= 0.0
    assert np.isclose(wasserstein_distance(x, x, cost="sqeuclidean"), 0.0, atol=1e-12)


def test_result_keeps_the_array_type_and_dtype():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=(7, 3))
    for dtype in (np.float32, np.float64):
        w = wasserstein_distance(x.astype(dtype), y.astype(dtype))
        assert isinstance(w, dtype) and np.ndim(w) == 0
    for dtype in (torch.float32, torch.float64):
        w = wasserstein_distance(torch.tensor(x, dtype=dtype), torch.tensor(y, dtype=dtype))
        assert isinstance(w, torch.Tensor) and w.shape == () and w.dtype == dtype
        assert not w.requires_grad
    w64 = wasserstein_distance(x, y)
    w32 = wasserstein_distance(torch.tensor(x, dtype=torch.float32), torch.tensor(y))
    assert np.isclose(float(w32), w64, rtol=1e-6)


def test_accepts_observation_action_pairs_like_the_other_distances():
    rng = np.random.default_rng(1)
    obs, act = rng.normal(size=(8, 3)), rng.normal(size=(8, 2))
    ref = rng.normal(size=(6, 5))
    assert np.isclose(
        wasserstein_distance(ref, (obs, act)),
        wasserstein_distance(ref, np.concatenate([obs, act], axis=1)),
    )


def test_torch_gradient_matches_finite_differences_of_the_exact_cost():
    # Generic data: the optimal plan is unique, so W is differentiable and its
    # gradient is that of <P*, C(x)> with P* fixed.
    rng = np.random.default_rng(7)
    x0, y = rng.normal(size=(6, 3)), rng.normal(size=(8, 3))
    for cost in ("sqeuclidean", "cosine"):
        x = torch.tensor(x0, requires_grad=True)
        w = wasserstein_distance(x, torch.tensor(y), cost=cost)
        (grad,) = torch.autograd.grad(w, x)
        h = 1e-6
        fd = np.zeros_like(x0)
        for idx in np.ndindex(*x0.shape):
            xp, xm = x0.copy(), x0.copy()
            xp[idx] += h
            xm[idx] -= h
            fd[idx] = (
                wasserstein_distance(xp, y, cost=cost) - wasserstein_distance(xm, y, cost=cost)
            ) / (2 * h)
        assert np.allclose(grad.numpy(), fd, rtol=1e-5, atol=1e-8)
        assert np.abs(fd).max() > 1e-3  # the check is not vacuous


def test_gradient_reaches_a_learned_cost():
    torch.manual_seed(0)
    cost = LearnedCosineCost(torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh()))
    x, y = torch.randn(10, 4), torch.randn(12, 4)
    w = wasserstein_distance(x, y, cost=cost)
    w.backward()
    grads = [p.grad for p in cost.embedding.parameters()]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0.0


def test_iteration_cap_warns():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(40, 3)), rng.normal(size=(60, 3))
    with pytest.warns(ConvergenceWarning, match="max_iter=3"):
        wasserstein_distance(x, y, max_iter=3)


def test_bad_inputs_raise_clear_errors():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(4, 3)), rng.normal(size=(5, 3))
    with pytest.raises(TypeError, match="mix numpy"):
        wasserstein_distance(x, torch.tensor(y))
    with pytest.raises(ValueError, match="same feature dimension"):
        wasserstein_distance(x, rng.normal(size=(5, 2)))
    with pytest.raises(ValueError, match=r"expert_weights must have shape \(4,\)"):
        wasserstein_distance(x, y, expert_weights=np.ones(3) / 3)
    with pytest.raises(ValueError, match="learner_weights must sum to 1"):
        wasserstein_distance(x, y, learner_weights=np.ones(5))
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        wasserstein_distance(x, y, max_iter=0)
    with pytest.raises(TypeError, match="max_iter must be an integer"):
        wasserstein_distance(x, y, max_iter=1.5)
    with pytest.raises(ValueError, match="unknown cost"):
        wasserstein_distance(x, y, cost="manhattan")
    with pytest.raises(ValueError, match="non-finite"):
        wasserstein_distance(np.full((2, 3), np.nan), y)


def test_import_occmatch_imports_neither_torch_nor_pot():
    code = (
        "import sys, occmatch; "
        "assert 'torch' not in sys.modules and 'ot' not in sys.modules, "
        "sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'ot'))[:3]; "
        "print(len(occmatch.__all__))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == len(occmatch.__all__)
