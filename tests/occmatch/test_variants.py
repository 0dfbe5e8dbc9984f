"""Termination-aware and discounted occupancy weights (occmatch.variants)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

import occmatch
from occmatch.costs import cost_matrix
from tests.strategies import seeds


def _episode(rng, length, d=4, terminated=False):
    flags = np.zeros(length, dtype=bool)
    flags[-1] = terminated
    obs = rng.normal(size=(length + 1, d - 1))
    return {"observations": obs, "actions": rng.normal(size=(length, 1)), "terminations": flags}


@given(seed=seeds(), length=st.integers(1, 60), n=st.integers(1, 30))
def test_without_terminations_every_distance_is_the_papers_bit_for_bit(seed, length, n):
    rng = np.random.default_rng(seed)
    x, ep = rng.normal(size=(n, 4)), _episode(rng, length)
    y = occmatch.as_samples(ep, "ep")
    for horizon in (max(length, n), max(length, n) + 7):
        assert occmatch.sinkhorn_distance(x, ep, horizon=horizon) == occmatch.sinkhorn_distance(
            x, y
        )
        assert occmatch.wasserstein_distance(x, ep, horizon=horizon) == (
            occmatch.wasserstein_distance(x, y)
        )
    assert occmatch.sinkhorn_distance(x, y, discount=1.0) == occmatch.sinkhorn_distance(x, y)


@given(seed=seeds(), length=st.integers(1, 40), extra=st.integers(0, 60))
def test_absorbing_mass_is_the_remaining_fraction_and_the_plan_carries_it(seed, length, extra):
    rng = np.random.default_rng(seed)
    horizon = length + extra
    ep = _episode(rng, length, terminated=True)
    w = occmatch.occupancy_weights(ep, horizon=horizon)
    assert w.absorbing == pytest.approx((horizon - length) / horizon, abs=1e-15)
    assert np.allclose(w.weights, 1.0 / horizon)
    assert w.weights.sum() + w.absorbing == pytest.approx(1.0)
    # The plan of the augmented problem has the absorbing mass as its last column's marginal.
    n_x = min(7, horizon)  # the expert side is a whole episode too: at most the horizon
    x = rng.normal(size=(n_x, 4))
    y = occmatch.as_samples(ep, "ep")
    C = cost_matrix("cosine", x, y)
    from occmatch.variants import augment

    Ca, a, b = augment(C, None, 0.0, np.array(w.weights), w.absorbing, 2.0)
    if w.absorbing == 0.0:
        assert Ca.shape == C.shape
        return
    res = occmatch.sinkhorn(a, b, Ca, reg=0.05)
    assert res.plan.sum(axis=0)[-1] == pytest.approx(w.absorbing, abs=1e-8)
    assert np.allclose(res.plan.sum(axis=1), 1 / n_x, atol=1e-8)
    d = occmatch.sinkhorn_distance(x, ep, horizon=horizon, reg=0.05)
    assert float(d) == pytest.approx(float(res.value), rel=1e-9)
    # At least the absorbing mass times its cost (real samples cost >= 0).
    assert float(d) >= 2.0 * w.absorbing - 1e-8


def test_truncated_and_full_length_episodes_get_no_absorbing_mass():
    rng = np.random.default_rng(0)
    trunc = _episode(rng, 30)
    trunc["truncations"] = np.r_[np.zeros(29, bool), True]
    assert occmatch.occupancy_weights(trunc, horizon=100).absorbing == 0.0
    full = _episode(rng, 100, terminated=True)
    assert occmatch.occupancy_weights(full, horizon=100).absorbing == 0.0
    with pytest.raises(ValueError, match="more than horizon"):
        occmatch.occupancy_weights(full, horizon=99)


def test_pooled_episodes_weights_follow_the_formula():
    rng = np.random.default_rng(1)
    eps = [_episode(rng, 10, terminated=True), _episode(rng, 30, terminated=False)]
    w = occmatch.occupancy_weights(eps, horizon=50)
    # T_1 = 50 (terminated), T_2 = 30: every sample 1/80, absorbing 40/80.
    assert np.allclose(w.weights, 1 / 80) and w.absorbing == pytest.approx(0.5)
    assert list(w.terminated) == [True, False]
    w2 = occmatch.occupancy_weights(eps, horizon=50, terminated=[False, False])
    assert w2.absorbing == 0.0 and np.allclose(w2.weights, 1 / 40)


@given(seed=seeds(), length=st.integers(1, 50), gamma=st.floats(0.5, 0.999))
def test_discounted_weights_are_normalised_powers(seed, length, gamma):
    ep = _episode(np.random.default_rng(seed), length)
    w = occmatch.occupancy_weights(ep, discount=gamma).weights
    expected = gamma ** np.arange(length)
    assert np.allclose(w, expected / expected.sum(), rtol=1e-10)
    assert np.allclose(occmatch.occupancy_weights(ep, discount=1.0).weights, 1 / length)


def test_explicit_absorbing_cost_and_both_sides_absorbing():
    rng = np.random.default_rng(2)
    a, b = _episode(rng, 20, terminated=True), _episode(rng, 20, terminated=True)
    # Both sides fall at the same time: absorbing points meet at cost 0.
    d_both = occmatch.sinkhorn_distance(a, b, horizon=100, reg=0.05)
    d_one = occmatch.sinkhorn_distance(a, b, horizon=100, reg=0.05, expert_terminated=False)
    assert float(d_both) < 0.5 < float(d_one)
    d_half = occmatch.sinkhorn_distance(
        a, b, horizon=100, reg=0.05, expert_terminated=False, absorbing_cost=1.0
    )
    assert float(d_half) < float(d_one)
    assert float(occmatch.sinkhorn_divergence(a, a, horizon=100, reg=0.05)) == pytest.approx(
        0.0, abs=1e-8
    )
    v = occmatch.mmd(a, b, horizon=100, unbiased=False, expert_terminated=False)
    assert float(v) >= 0.8**2 - 1e-9


def test_torch_inputs_keep_gradients():
    rng = np.random.default_rng(3)
    x = torch.tensor(rng.normal(size=(10, 4)), requires_grad=True)
    y = torch.tensor(rng.normal(size=(30, 4)))
    d = occmatch.sinkhorn_distance(x, y, horizon=100, learner_terminated=True, reg=0.05)
    d.backward()
    assert isinstance(d, torch.Tensor) and x.grad is not None
    ds = occmatch.sinkhorn_distances([x.detach()], [y], discount=0.9, reg=0.05)
    assert ds.shape == (1,)


def test_option_errors():
    x = np.ones((3, 2))
    with pytest.raises(ValueError, match="horizon only"):
        occmatch.sinkhorn_distance(x, x, learner_terminated=True)
    with pytest.raises(TypeError, match="horizon"):
        occmatch.sinkhorn_distance(x, x, horizon=2.5)
    with pytest.raises(ValueError, match="discount"):
        occmatch.sinkhorn_distance(x, x, discount=0.0)
    with pytest.raises(ValueError, match="not both"):
        occmatch.sinkhorn_distance(x, x, horizon=5, expert_weights=np.ones(3) / 3)
    with pytest.raises(ValueError, match="unbiased=False"):
        occmatch.mmd(x, x, horizon=5)
    with pytest.raises(ValueError, match="absorbing_cost"):
        occmatch.sinkhorn_distance(x, x, horizon=5, absorbing_cost=-1.0)


def test_evaluate_with_horizon_and_no_terminations_is_the_paper_protocol():
    rng = np.random.default_rng(4)
    experts = [rng.normal(size=(200, 4)) for _ in range(3)]
    eps = [rng.normal(size=(n, 4)) for n in (50, 80, 120)]
    a = occmatch.evaluate(experts, eps, subsample_every=20, bootstrap=0, reg=0.05)
    b = occmatch.evaluate(experts, eps, subsample_every=20, bootstrap=0, reg=0.05, horizon=200)
    assert np.array_equal(a.per_episode, b.per_episode) and a.pooled == b.pooled
    c = occmatch.evaluate(
        experts,
        eps,
        subsample_every=20,
        bootstrap=0,
        reg=0.05,
        horizon=200,
        learner_terminated=[True, False, False],
    )
    assert c.per_episode[0] > a.per_episode[0] + 0.5
    assert c.per_episode[1:] == pytest.approx(a.per_episode[1:])


def test_a_cost_that_declares_its_range_sets_the_absorbing_cost():
    # without a declared range the absorbing point costs the matrix's largest entry;
    # a cost's value_range replaces it, as an explicit absorbing_cost would
    rng = np.random.default_rng(5)
    a, b = _episode(rng, 20, terminated=True), _episode(rng, 30, terminated=False)

    def capped(x, y):
        return np.minimum(cost_matrix("sqeuclidean", x, y), 3.0)

    kw = dict(horizon=100, reg=0.05)
    x, y = occmatch.as_samples(a, "a"), occmatch.as_samples(b, "b")
    top = float(capped(x, y).max())
    undeclared = occmatch.sinkhorn_distance(a, b, cost=capped, **kw)
    assert float(undeclared) == float(
        occmatch.sinkhorn_distance(a, b, cost=capped, absorbing_cost=top, **kw)
    )
    capped.value_range = 7.0
    declared = occmatch.sinkhorn_distance(a, b, cost=capped, **kw)
    explicit = occmatch.sinkhorn_distance(a, b, cost=capped, absorbing_cost=7.0, **kw)
    assert float(declared) == float(explicit) > float(undeclared)
    w = occmatch.wasserstein_distance(a, b, cost=capped, horizon=100)
    assert float(w) == float(
        occmatch.wasserstein_distance(a, b, cost=capped, horizon=100, absorbing_cost=7.0)
    )
