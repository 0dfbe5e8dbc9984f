"""Input validation of the public API (one test per kind of bad input, each checking
the exception type and that the message names the argument) and the sample adapter
(tuples, mappings, Minari-style episodes, lists of episodes)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given

from occmatch import (
    as_samples,
    sinkhorn,
    sinkhorn_batch,
    sinkhorn_distance,
    sinkhorn_distances,
    sinkhorn_divergence,
    sinkhorn_rewards,
)
from tests.strategies import episodes

RNG = np.random.default_rng(0)
X = RNG.normal(size=(5, 3))
Y = RNG.normal(size=(6, 3))
C = RNG.random((5, 6))

# Every metric-tier function takes (expert, learner, **options).
METRICS = {
    "distance": sinkhorn_distance,
    "divergence": sinkhorn_divergence,
    "rewards": sinkhorn_rewards,
    "distances": lambda x, y, **kw: sinkhorn_distances([x], [y], **_listed(kw)),
}


def _listed(kw: dict) -> dict:
    return {k: [v] if k.endswith("_weights") else v for k, v in kw.items()}


@pytest.fixture(params=sorted(METRICS))
def metric(request):
    return METRICS[request.param]


# --------------------------------------------------------------------------- bad samples


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_samples(metric, backend, bad):
    x = X.copy()
    x[2, 1] = bad
    with pytest.raises(ValueError, match=r"expert.*non-finite.*row 2"):
        metric(backend(x), backend(Y))
    with pytest.raises(ValueError, match=r"learner.*non-finite.*row 2"):
        metric(backend(Y), backend(x))


def test_non_finite_cost_matrix(backend):
    c = C.copy()
    c[0, 0] = np.nan
    with pytest.raises(ValueError, match="C contains non-finite"):
        sinkhorn(None, None, backend(c), reg=0.1)
    with pytest.raises(ValueError, match=r"costs\[1\] contains non-finite"):
        sinkhorn_batch([backend(C), backend(c)], reg=0.1)


def test_empty_sets(metric, backend):
    with pytest.raises(ValueError, match="expert holds no samples"):
        metric(backend(np.empty((0, 3))), backend(Y))
    with pytest.raises(ValueError, match="learner holds no samples"):
        metric(backend(X), backend(np.empty((0, 3))))
    with pytest.raises(ValueError, match="expert holds no samples"):
        metric([], backend(Y))
    with pytest.raises(ValueError, match="expert has no features"):
        metric(backend(X[:, :0]), backend(Y[:, :0]))
    with pytest.raises(ValueError, match="learner has no features"):
        metric(backend(X), backend(Y[:, :0]))


def test_empty_cost_matrix(backend):
    with pytest.raises(ValueError, match="C is empty"):
        sinkhorn(None, None, backend(np.empty((0, 4))), reg=0.1)
    with pytest.raises(ValueError, match="costs is empty"):
        sinkhorn_batch([], reg=0.1)


def test_one_dimensional_samples(metric, backend):
    with pytest.raises(ValueError, match=r"expert must be 2-D.*1-D"):
        metric(backend(X[0]), backend(Y))
    with pytest.raises(ValueError, match=r"learner must be 2-D.*1-D"):
        metric(backend(X), backend(Y[0]))
    with pytest.raises(ValueError, match="C must be a 2-D matrix"):
        sinkhorn(None, None, backend(C[0]), reg=0.1)


def test_three_dimensional_samples(metric, backend):
    with pytest.raises(ValueError, match=r"expert must be 2-D.*\(1, 5, 3\)"):
        metric(backend(X[None]), backend(Y))
    with pytest.raises(ValueError, match=r"learner must be 2-D.*\(2, 3, 3\)"):
        metric(backend(X), backend(Y.reshape(2, 3, 3)))
    with pytest.raises(ValueError, match="C must be a 2-D matrix"):
        sinkhorn(None, None, backend(C[None]), reg=0.1)


def test_mismatched_feature_dimensions(metric, backend):
    with pytest.raises(ValueError, match=r"expert and learner .* same feature dimension"):
        metric(backend(X), backend(Y[:, :2]))


def test_non_numeric_samples(metric):
    with pytest.raises(TypeError, match="expert must be a numeric array"):
        metric(np.array([["a", "b"]]), Y[:, :2])
    with pytest.raises(TypeError, match="learner must hold real numbers"):
        metric(X, Y.astype(np.complex128))


def test_mixed_numpy_and_torch_samples(metric):
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        metric(X, torch.from_numpy(Y))
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        metric(torch.from_numpy(X), Y)


def test_mixed_numpy_and_torch_solver_inputs():
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        sinkhorn(np.full(5, 0.2), None, torch.from_numpy(C), reg=0.1)
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        sinkhorn_batch([C, torch.from_numpy(C)], reg=0.1)
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        as_samples((torch.from_numpy(X), Y[:5]), "expert")


# --------------------------------------------------------------------------- bad weights


def test_negative_weights(metric):
    w = np.array([0.5, -0.1, 0.2, 0.2, 0.2])
    with pytest.raises(ValueError, match=r"expert_weights.* nonnegative.*\[1\]"):
        metric(X, Y, expert_weights=w)
    with pytest.raises(ValueError, match=r"learner_weights.* nonnegative"):
        metric(X, Y, learner_weights=np.append(w, 0.0))
    with pytest.raises(ValueError, match=r"a must be nonnegative"):
        sinkhorn(w, None, C, reg=0.1)


def test_weights_not_summing_to_one(metric):
    with pytest.raises(ValueError, match=r"expert_weights.* must sum to 1"):
        metric(X, Y, expert_weights=np.full(5, 0.3))
    with pytest.raises(ValueError, match=r"learner_weights.* must sum to 1"):
        metric(X, Y, learner_weights=np.full(6, 1.0))
    with pytest.raises(ValueError, match="b must sum to 1"):
        sinkhorn(None, np.full(6, 0.1), C, reg=0.1)


def test_weights_off_by_more_than_the_tolerance_are_rejected_and_rounding_is_renormalised():
    w = np.full(5, 0.2)
    w[0] += 1e-4  # sums to 1.0001: beyond the relative 1e-6 allowed
    with pytest.raises(ValueError, match="expert_weights must sum to 1"):
        sinkhorn_distance(X, Y, expert_weights=w)
    with pytest.raises(ValueError, match="a must sum to 1"):
        sinkhorn(w, None, C, reg=0.1)
    # Rounding-level drift (1e-9) is accepted and renormalised: the plan's rows sum to w / sum(w).
    w = np.full(5, 0.2)
    w[0] += 1e-9
    res = sinkhorn(w, None, C, reg=0.1)
    np.testing.assert_allclose(res.plan.sum(axis=1), w / w.sum(), rtol=0, atol=2e-9)
    assert res.plan.sum() == pytest.approx(1.0, abs=1e-9)


def test_weights_of_the_wrong_length(metric):
    with pytest.raises(ValueError, match=r"expert_weights.* must have shape \(5,\)"):
        metric(X, Y, expert_weights=np.full(4, 0.25))
    with pytest.raises(ValueError, match=r"learner_weights.* must have shape \(6,\)"):
        metric(X, Y, learner_weights=np.full(5, 0.2))
    with pytest.raises(ValueError, match=r"a must have shape \(5,\)"):
        sinkhorn(np.full(6, 1 / 6), None, C, reg=0.1)
    with pytest.raises(ValueError, match=r"a\[0\] must have shape \(5,\)"):
        sinkhorn_batch([C], a=[np.full(6, 1 / 6)], reg=0.1)


def test_non_finite_weights(metric):
    with pytest.raises(ValueError, match=r"expert_weights.* non-finite"):
        metric(X, Y, expert_weights=np.array([np.nan, 0.25, 0.25, 0.25, 0.25]))


def test_weight_lists_of_the_batched_api():
    with pytest.raises(ValueError, match="expert_weights must hold one weight vector per pair"):
        sinkhorn_distances([X, X], [Y, Y], expert_weights=[None])
    with pytest.raises(TypeError, match="learner_weights must be a list"):
        sinkhorn_distances([X], [Y], learner_weights=np.full(6, 1 / 6))
    with pytest.raises(ValueError, match=r"a and b must hold one weight vector per cost matrix"):
        sinkhorn_batch([C, C], a=[None], reg=0.1)


# --------------------------------------------------------------------------- bad options


@pytest.mark.parametrize("reg", [0.0, -0.1, np.nan, np.inf])
def test_reg_not_positive_finite(metric, reg):
    with pytest.raises(ValueError, match="reg must be a positive finite number"):
        metric(X, Y, reg=reg)
    with pytest.raises(ValueError, match="reg must be a positive finite number"):
        sinkhorn(None, None, C, reg=reg)


@pytest.mark.parametrize("reg", ["0.1", None, True, [0.1], 1j])
def test_reg_not_a_number(metric, reg):
    with pytest.raises(TypeError, match="reg must be a positive real number"):
        metric(X, Y, reg=reg)
    with pytest.raises(TypeError, match="reg must be a positive real number"):
        sinkhorn_batch([C], reg=reg)


def test_unknown_cost_name(metric):
    with pytest.raises(ValueError, match=r"unknown cost 'cityblock'.*cosine"):
        metric(X, Y, cost="cityblock")


def test_cost_callable_returning_the_wrong_shape(metric):
    with pytest.raises(ValueError, match=r"cost must return a matrix of shape"):
        metric(X, Y, cost=lambda x, y: np.zeros((len(y), len(x))))


def test_cost_callable_returning_the_wrong_type(metric):
    with pytest.raises(TypeError, match="cost must return a numpy array"):
        metric(X, Y, cost=lambda x, y: torch.zeros(len(x), len(y)))
    with pytest.raises(TypeError, match="cost must return a torch tensor"):
        metric(torch.from_numpy(X), torch.from_numpy(Y), cost=lambda x, y: (x @ y.T).numpy())
    with pytest.raises(TypeError, match="cost must be a string or a callable"):
        metric(X, Y, cost=0.5)


@pytest.mark.parametrize("max_iter", [0, -3])
def test_max_iter_below_one(metric, max_iter):
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        metric(X, Y, max_iter=max_iter)


@pytest.mark.parametrize("max_iter", [2.5, "10", True])
def test_max_iter_not_an_integer(max_iter):
    with pytest.raises(TypeError, match="max_iter must be an integer"):
        sinkhorn(None, None, C, reg=0.1, max_iter=max_iter)


@pytest.mark.parametrize("tol", [0.0, -1e-9, np.nan, np.inf])
def test_tol_not_positive(metric, tol):
    with pytest.raises(ValueError, match="tol must be a positive finite number"):
        metric(X, Y, tol=tol)


def test_tol_not_a_number():
    with pytest.raises(TypeError, match="tol must be a positive number"):
        sinkhorn(None, None, C, reg=0.1, tol="1e-9")


def test_batched_api_reports_the_pair_and_its_lengths():
    with pytest.raises(ValueError, match="pair 1: learner must be 2-D"):
        sinkhorn_distances([X, X], [Y, Y[0]])
    with pytest.raises(ValueError, match="2 experts and 1 learners"):
        sinkhorn_distances([X, X], [Y])
    with pytest.raises(TypeError, match="experts must be a list"):
        sinkhorn_distances(X, [Y])
    with pytest.raises(ValueError, match="experts is empty"):
        sinkhorn_distances([], [])


def test_a_zero_vector_under_the_cosine_cost_is_finite(backend):
    x = X.copy()
    x[0] = 0.0
    d = sinkhorn_distance(backend(x), backend(Y))
    assert np.isfinite(float(d)) and 0.0 <= float(d) <= 2.0
    r = sinkhorn_rewards(backend(x), backend(np.zeros((4, 3))), shaped=True)
    assert np.isfinite(backend.numpy(r)).all()


# --------------------------------------------------------------------------- the adapter


@given(ep=episodes(), other=episodes())
def test_episode_forms_give_the_distance_of_the_pooled_array(ep, other):
    obs, act, pooled = ep
    d = pooled.shape[1]
    rng = np.random.default_rng(len(pooled))
    learner = rng.normal(size=(7, d))
    ref = sinkhorn_distance(pooled, learner, reg=0.1)
    forms = {
        "tuples": [(o[:-1], a) for o, a in zip(obs, act, strict=True)],
        "minari tuples": [(o, a) for o, a in zip(obs, act, strict=True)],
        "mappings": [{"observations": o, "actions": a} for o, a in zip(obs, act, strict=True)],
        "episode objects": [
            SimpleNamespace(observations=o, actions=a, id=k)
            for k, (o, a) in enumerate(zip(obs, act, strict=True))
        ],
        "arrays": [np.hstack([o[:-1], a]) for o, a in zip(obs, act, strict=True)],
    }
    for form, expert in forms.items():
        samples = as_samples(expert, "expert")
        np.testing.assert_array_equal(samples, pooled, err_msg=form)
        assert sinkhorn_distance(expert, learner, reg=0.1) == pytest.approx(ref, rel=1e-12), form
    # One episode on its own, and on the learner side too.
    single = (obs[0], act[0])
    np.testing.assert_array_equal(as_samples(single, "x"), np.hstack([obs[0][:-1], act[0]]))
    if other[2].shape[1] == d:
        assert sinkhorn_distance(pooled, other[2], reg=0.1) == pytest.approx(
            sinkhorn_distance(
                pooled, [(o, a) for o, a in zip(other[0], other[1], strict=True)], reg=0.1
            ),
            rel=1e-12,
        )


def test_adapter_on_torch_episodes_keeps_torch_and_gradients():
    obs = torch.randn(6, 2, dtype=torch.float64, requires_grad=True)
    act = torch.randn(5, 1, dtype=torch.float64)
    samples = as_samples({"observations": obs, "actions": act}, "expert")
    assert isinstance(samples, torch.Tensor) and samples.shape == (5, 3)
    torch.testing.assert_close(samples, torch.cat([obs[:5], act], dim=1))
    d = sinkhorn_distance([(obs, act)], torch.randn(4, 3, dtype=torch.float64))
    d.backward()
    assert obs.grad is not None and torch.all(obs.grad[5] == 0)  # the dropped final row


def test_adapter_casts_integers_and_reads_one_dimensional_fields():
    obs, act = np.arange(8), np.arange(7) * 2  # 1-D: one feature per step
    samples = as_samples((obs, act), "expert")
    assert samples.dtype == np.float64
    np.testing.assert_array_equal(samples, np.stack([obs[:7], act], axis=1).astype(float))
    assert as_samples([[1, 2], [3, 4]], "x").dtype == np.float64


def test_adapter_rejects_malformed_episodes():
    with pytest.raises(ValueError, match=r"expert: observations and actions .* got 6 and 3"):
        as_samples((np.zeros((6, 2)), np.zeros((3, 1))), "expert")
    with pytest.raises(ValueError, match=r"expert\[1\]: a mapping needs the keys"):
        as_samples([{"observations": X, "actions": X}, {"observations": X}], "expert")
    with pytest.raises(ValueError, match="expert: a tuple is read as"):
        as_samples((X, X, X), "expert")
    with pytest.raises(ValueError, match="expert: episodes have different feature dimensions"):
        as_samples([X, Y[:, :2]], "expert")


# ------------------------------------------------------------------ one rule for all metrics

WEIGHTED = {
    **METRICS,
    "wasserstein": lambda x, y, **kw: __import__("occmatch").wasserstein_distance(x, y, **kw),
}


@pytest.mark.parametrize("name", sorted(WEIGHTED))
def test_weights_of_another_array_type_than_the_samples_are_rejected_everywhere(name):
    metric = WEIGHTED[name]
    xt, yt = torch.from_numpy(X), torch.from_numpy(Y)
    w_np, w_t = np.full(5, 0.2), torch.full((5,), 0.2, dtype=torch.float64)
    with pytest.raises(TypeError, match=r"expert_weights.* must be a torch tensor"):
        metric(xt, yt, expert_weights=w_np)
    with pytest.raises(TypeError, match=r"expert_weights.* must be a numpy array"):
        metric(X, Y, expert_weights=w_t)
    with pytest.raises(TypeError, match=r"learner_weights.* must be a torch tensor"):
        metric(xt, yt, learner_weights=list(np.full(6, 1 / 6)))
    # Weights of the samples' own type are accepted (lists with numpy samples).
    metric(xt, yt, expert_weights=w_t)
    metric(X, Y, expert_weights=list(w_np))


@pytest.mark.parametrize("bad", ["yes", 1, None, np.array([True])])
def test_shaped_must_be_a_bool(bad):
    from occmatch import transport_rewards

    with pytest.raises(TypeError, match="shaped must be a bool"):
        sinkhorn_rewards(X, Y, shaped=bad)
    with pytest.raises(TypeError, match="shaped must be a bool"):
        transport_rewards(np.full((2, 2), 0.25), np.ones((2, 2)), shaped=bad)
    assert sinkhorn_rewards(X, Y, shaped=np.bool_(True)).shape == (6,)


def test_transport_rewards_accepts_lists_and_rejects_non_numeric_data():
    from occmatch import transport_rewards

    np.testing.assert_allclose(
        transport_rewards([[0.25, 0.25], [0.25, 0.25]], [[1, 2], [1, 2]]), [-0.5, -1.0]
    )
    with pytest.raises(TypeError, match="C must be a numeric matrix"):
        transport_rewards([[0.5, 0.5]], [["a", "b"]])
    with pytest.raises(TypeError, match="plan must hold real numbers"):
        transport_rewards(np.ones((1, 2)) * 1j, np.ones((1, 2)))
    with pytest.raises(ValueError, match="plan and C must be matrices of the same shape"):
        transport_rewards(np.ones((1, 2)), np.ones((2, 1)))
    with pytest.raises(ValueError, match="C contains non-finite"):
        transport_rewards(np.ones((1, 2)), np.array([[1.0, np.nan]]))
    with pytest.raises(TypeError, match="mix numpy arrays and torch tensors"):
        transport_rewards(torch.ones(1, 2), np.ones((1, 2)))


# --------------------------------------------------------------------------- reg against the cost


def test_reg_far_below_the_cost_resolution_is_refused_up_front(metric):
    # A cost of magnitude 1e30 at reg=0.01 used to run all 100000 iterations and
    # return NaN: float64 resolves such a cost only to about 1e14.
    with pytest.raises(ValueError, match=r"reg=0.01 is too small for a cost of largest magnitude"):
        metric(X, Y, cost=lambda a, b: 1e30 * cdist_sq(a, b), reg=0.01)
    # Scaled together, the same problem is fine.
    metric(X, Y, cost=lambda a, b: 1e30 * cdist_sq(a, b), reg=1e28)


def cdist_sq(a, b):
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)


def test_divergence_at_a_huge_reg_is_refused_not_garbage():
    # reg=1e300 used to return -1.2e285.
    with pytest.raises(ValueError, match=r"reg=1e\+300 is too large"):
        sinkhorn_divergence(X, Y, cost="sqeuclidean", reg=1e300)
    # Below the bound the divergence approaches its reg -> inf limit, half the
    # energy distance with cost C: <a, C b> - <a, C a>/2 - <b, C b>/2.
    Cxy, Cxx, Cyy = cdist_sq(X, Y), cdist_sq(X, X), cdist_sq(Y, Y)
    limit = Cxy.mean() - Cxx.mean() / 2 - Cyy.mean() / 2
    got = float(sinkhorn_divergence(X, Y, cost="sqeuclidean", reg=1e5))
    assert got == pytest.approx(limit, rel=1e-3)
    # A cost of zeros accepts any reg.
    zero = lambda a, b: np.zeros((a.shape[0], b.shape[0]))  # noqa: E731
    assert float(sinkhorn_divergence(X, Y, cost=zero, reg=1e300)) == 0.0


# --------------------------------------------------------------------------- convergence warnings


def test_metric_convergence_warning_says_where_to_look(metric):
    from occmatch import ConvergenceWarning

    # (reg 0.01: no epsilon-scaling, so max_iter runs out at the requested reg)
    with pytest.warns(ConvergenceWarning, match=r"returns no convergence flag.*occmatch.sinkhorn"):
        metric(X, Y, reg=1e-2, max_iter=2)


def test_solver_convergence_warning_points_at_the_result():
    # It used to say only "flagged converged=False": it names the attributes to
    # read and the max_iter and tol of the solve.
    from occmatch import ConvergenceWarning

    with pytest.warns(ConvergenceWarning) as record:
        res = sinkhorn(None, None, C, reg=1e-3, max_iter=2, tol=1e-7)
    (message,) = [str(w.message) for w in record]
    assert "max_iter=2" in message and "tol=1e-07" in message
    assert "SinkhornResult holds converged=False and that marginal error in error" in message
    assert f"{res.error:.3g}" in message
    assert not res.converged and res.error > 1e-7


def test_batch_convergence_warning_points_at_the_result_attributes():
    from occmatch import ConvergenceWarning

    with pytest.warns(ConvergenceWarning) as record:
        res = sinkhorn_batch([C, C.T, C[:2]], reg=1e-3, max_iter=2, tol=1e-7)
    (message,) = [str(w.message) for w in record]
    assert f"{int((~res.converged).sum())} of 3 problem(s)" in message
    assert "max_iter=2" in message and "tol=1e-07" in message
    assert "SinkhornBatchResult holds a flag per problem in converged" in message
    assert "marginal error in errors" in message
    assert f"{res.errors.max():.3g}" in message
    # The attributes named exist and say what the message says.
    assert not res.converged.all() and res.errors[~res.converged].min() > 1e-7


# --------------------------------------------------------------------------- solver options


SOLVERS = {
    "sinkhorn": lambda **kw: sinkhorn(None, None, C, reg=0.1, **kw),
    "sinkhorn_batch": lambda **kw: sinkhorn_batch([C, C[:3]], reg=0.1, **kw),
}


@pytest.mark.parametrize("solver", sorted(SOLVERS))
@pytest.mark.parametrize("option", ["eps_scaling", "overrelax"])
@pytest.mark.parametrize("bad", ["yes", "False", 1, 0, 1.0, np.array([True]), [True]])
def test_solver_boolean_options_must_be_bools(solver, option, bad):
    # 'yes' used to be read as True.
    with pytest.raises(TypeError, match=rf"{option} must be a bool \(True or False\)"):
        SOLVERS[solver](**{option: bad})


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_solver_boolean_options_accept_bools_numpy_bools_and_documented_none(solver):
    solve = SOLVERS[solver]
    with pytest.raises(TypeError, match=r"overrelax must be a bool \(True or False\), got None"):
        solve(overrelax=None)  # None is documented for eps_scaling only
    plain = solve(eps_scaling=False, overrelax=False)
    for eps_scaling in (None, True, np.bool_(False), np.bool_(True)):
        for overrelax in (True, np.bool_(False)):
            res = solve(eps_scaling=eps_scaling, overrelax=overrelax)
            got = res.plan if solver == "sinkhorn" else res.plans[0]
            want = plain.plan if solver == "sinkhorn" else plain.plans[0]
            np.testing.assert_allclose(got, want, atol=1e-8)


# --------------------------------------------------------------------------- reg at the solver


def test_solver_refuses_a_reg_far_below_the_cost_resolution_up_front():
    # A cost of range 1e30 at reg=0.01 used to run all max_iter iterations and
    # return NaN.
    huge = 1e30 * C
    with pytest.raises(ValueError, match=r"reg=0.01 is too small for C, a cost of largest magni"):
        sinkhorn(None, None, huge, reg=0.01)
    with pytest.raises(ValueError, match=r"reg=0.01 is too small for C, a cost"):
        sinkhorn(None, None, torch.from_numpy(huge), reg=0.01)
    # The batch names the entry of the largest magnitude.
    with pytest.raises(ValueError, match=r"reg=0.01 is too small for costs\[1\], a cost"):
        sinkhorn_batch([C, huge, C[:2]], reg=0.01)
    # Scaled together, the same problem is fine and has the plan of the unscaled one.
    scaled = sinkhorn(None, None, huge, reg=1e28)
    np.testing.assert_allclose(scaled.plan, sinkhorn(None, None, C, reg=0.01).plan, atol=1e-9)
    batch = sinkhorn_batch([C, huge], reg=1e28)
    assert np.isfinite(batch.values).all() and batch.converged.all()


@pytest.mark.parametrize("cost", [np.zeros((2, 3)), np.array([[0.0, 1e-300], [1e-300, 0.0]])])
def test_solver_refuses_a_reg_whose_reciprocal_overflows(cost):
    # reg=1e-320 (subnormal) on a zero or tiny cost used to give NaN after max_iter.
    for reg in (1e-320, 1e-309):
        with pytest.raises(ValueError, match=rf"reg={reg:g} is too small: below the smallest"):
            sinkhorn(None, None, cost, reg=reg)
        with pytest.raises(ValueError, match=rf"reg={reg:g} is too small"):
            sinkhorn_batch([cost], reg=reg)
    res = sinkhorn(None, None, cost, reg=1e-300)
    assert np.isfinite(res.value) and np.isfinite(res.plan).all() and res.converged


def test_divergence_of_a_point_with_itself_is_zero_at_any_accepted_reg():
    # The cosine cost of a point with itself can round to about 1e-16: measured
    # against that, reg=1 was "above 1e6 of the cost's magnitude" and refused. Which
    # points round above zero depends on numpy's arithmetic: take the first of a
    # seeded draw that does.
    from occmatch import LearnedCosineCost, cosine_cost

    draws = np.random.default_rng(0).normal(size=(200, 1, 2))
    x = next(p for p in draws if cosine_cost(p, p)[0, 0] > 0)
    assert cosine_cost(x, x)[0, 0] < 1e-15
    for reg in (1e-3, 0.05, 1.0, 1e3, 2e6):
        # Zero up to the rounding of the reg * KL terms (relative to reg).
        assert abs(float(sinkhorn_divergence(x, x, reg=reg))) <= 1e-14 * max(1.0, reg)
        same = sinkhorn_divergence(np.repeat(x, 3, axis=0), x, reg=reg)
        assert abs(float(same)) <= 1e-14 * max(1.0, reg)
    # Cosine costs are measured against their range [0, 2]: reg=1e300 is still refused.
    with pytest.raises(ValueError, match=r"reg=1e\+300 is too large for a cost of range 2"):
        sinkhorn_divergence(x, x, reg=1e300)
    # A learned cosine cost too (computed in float32 here, the dtype of an
    # embedding without parameters: a point's cost with itself is 6e-8).
    learned = LearnedCosineCost(torch.nn.Identity())
    xt = torch.tensor([[0.12573022, -0.13210486, 0.64042265]], dtype=torch.float64)
    assert 0 < float(learned(xt, xt)) < 1e-6
    assert abs(float(sinkhorn_divergence(xt, xt, cost=learned, reg=1.0))) <= 1e-6
    with pytest.raises(ValueError, match=r"reg=1e\+300 is too large for a cost of range 2"):
        sinkhorn_divergence(xt, xt, cost=learned, reg=1e300)
