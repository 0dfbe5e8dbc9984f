"""The paper's evaluation protocol: subsample, pair_episodes, evaluate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from occmatch import Evaluation, evaluate, pair_episodes, sinkhorn_distance, subsample
from tests.strategies import seeds


def _data(seed=0, n_expert=4, n_learner=5, d=3):
    rng = np.random.default_rng(seed)
    experts = [rng.normal(size=(12, d)) + 0.5 for _ in range(n_expert)]
    learners = [rng.normal(size=(int(rng.integers(8, 20)), d)) for _ in range(n_learner)]
    return experts, learners


# subsample ---------------------------------------------------------------------------


@given(n=st.integers(1, 60), every=st.integers(1, 25), data=st.data())
def test_subsample_picks_every_kth_row_from_the_offset(n, every, data):
    offset = data.draw(st.integers(0, min(every, n) - 1))
    x = np.arange(n * 2, dtype=float).reshape(n, 2)
    rows = []
    t = offset
    while t < n:
        rows.append(t)
        t += every
    got = subsample(x, every=every, offset=offset)
    assert np.array_equal(got, x[rows])
    assert got.shape == (len(rows), 2)


def test_subsample_paper_sizes_and_input_forms():
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(1001, 11)), rng.normal(size=(1000, 3))  # Minari: one more obs
    full = np.concatenate([obs[:1000], act], axis=1)
    got = subsample((obs, act), every=20, offset=7)
    assert got.shape == (50, 14)
    assert np.array_equal(got, full[7::20])
    mapping = subsample({"observations": obs, "actions": act}, every=20, offset=7)
    assert np.array_equal(mapping, got)
    t = subsample(torch.as_tensor(full), every=20, offset=7)
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    assert np.array_equal(t.numpy(), got)
    f32 = subsample(full.astype(np.float32), every=20, offset=7)
    assert f32.dtype == np.float32


def test_subsample_random_offset_is_seeded_and_covers_the_range():
    x = np.arange(100.0)[:, None]
    a = subsample(x, every=10, rng=3)
    assert np.array_equal(a, subsample(x, every=10, rng=3))
    assert np.array_equal(a, subsample(x, every=10, rng=np.random.default_rng(3)))
    offsets = {int(subsample(x, every=10, rng=s)[0, 0]) for s in range(200)}
    assert offsets == set(range(10))
    # One generator drawn repeatedly gives a sequence of offsets, reproducibly.
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    seq1 = [int(subsample(x, every=10, rng=g1)[0, 0]) for _ in range(20)]
    seq2 = [int(subsample(x, every=10, rng=g2)[0, 0]) for _ in range(20)]
    assert seq1 == seq2 and len(set(seq1)) > 1


def test_subsample_short_episode_with_random_offset_keeps_a_sample():
    x = np.arange(3.0)[:, None]
    for seed in range(30):
        got = subsample(x, every=20, rng=seed)
        assert got.shape == (1, 1)


def test_subsample_rejects_bad_arguments():
    x = np.zeros((10, 2))
    with pytest.raises(ValueError, match="every must be >= 1, got 0"):
        subsample(x, every=0, offset=0)
    with pytest.raises(ValueError, match="every must be >= 1, got -3"):
        subsample(x, every=-3, offset=0)
    with pytest.raises(TypeError, match="every must be an integer"):
        subsample(x, every=2.0, offset=0)
    with pytest.raises(ValueError, match=r"offset must lie in \[0, every\) = \[0, 5\), got 5"):
        subsample(x, every=5, offset=5)
    with pytest.raises(ValueError, match="offset must be >= 0"):
        subsample(x, every=5, offset=-1)
    with pytest.raises(ValueError, match=r"offset 12 leaves no sample .* \(10, 2\)"):
        subsample(x, every=20, offset=12)
    with pytest.raises(ValueError, match="needs offset"):
        subsample(x, every=5)
    with pytest.raises(ValueError, match="not both"):
        subsample(x, every=5, offset=1, rng=0)
    with pytest.raises(TypeError, match="rng must be an int seed"):
        subsample(x, every=5, rng="seed")
    with pytest.raises(ValueError, match="rng must be a nonnegative seed"):
        subsample(x, every=5, rng=-1)
    with pytest.raises(ValueError, match="must be 2-D"):
        subsample(np.zeros(10), every=5, offset=0)


# pair_episodes -----------------------------------------------------------------------


@given(n_learner=st.integers(1, 100), n_expert=st.integers(1, 40), seed=seeds())
def test_pair_episodes_is_seeded_and_in_range(n_learner, n_expert, seed):
    p = pair_episodes(n_learner, n_expert, rng=seed)
    assert p.shape == (n_learner,) and p.dtype == np.int64
    assert ((0 <= p) & (p < n_expert)).all()
    assert np.array_equal(p, pair_episodes(n_learner, n_expert, rng=seed))
    assert np.array_equal(p, pair_episodes(n_learner, n_expert, rng=np.random.default_rng(seed)))


def test_pair_episodes_is_uniform():
    p = pair_episodes(20_000, 4, rng=0)
    counts = np.bincount(p, minlength=4)
    assert np.all(np.abs(counts - 5000) < 4 * np.sqrt(20_000 * 0.25 * 0.75))
    assert not np.array_equal(pair_episodes(50, 32, rng=0), pair_episodes(50, 32, rng=1))


def test_pair_episodes_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_learner must be >= 1"):
        pair_episodes(0, 3, rng=0)
    with pytest.raises(ValueError, match="n_expert must be >= 1"):
        pair_episodes(3, 0, rng=0)
    with pytest.raises(TypeError, match="rng must be an int seed"):
        pair_episodes(3, 2, rng=None)


# evaluate ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    experts, learners = _data()
    return experts, learners, evaluate(experts, learners, seed=0)


def test_per_episode_equals_single_sinkhorn_distances(small):
    experts, learners, ev = small
    assert isinstance(ev, Evaluation)
    assert ev.pairing.shape == (len(learners),)
    expected = [sinkhorn_distance(experts[k], y) for k, y in zip(ev.pairing, learners, strict=True)]
    assert np.allclose(ev.per_episode, expected, rtol=1e-7, atol=1e-9)
    assert ((0 <= ev.pairing) & (ev.pairing < len(experts))).all()


def test_mean_std_and_types(small):
    _, _, ev = small
    assert isinstance(ev.mean, float) and isinstance(ev.std, float)
    assert ev.mean == pytest.approx(np.mean(ev.per_episode), rel=1e-12)
    assert ev.std == pytest.approx(np.std(ev.per_episode), rel=1e-12)  # population std
    assert ev.per_episode.dtype == np.float64 and ev.pairing.dtype == np.int64
    assert ev.confidence == 0.95


def test_all_trajectories_and_pooled_equal_brute_force(small):
    experts, learners, ev = small
    brute = np.array([[sinkhorn_distance(e, y) for e in experts] for y in learners])
    assert ev.distances.shape == (len(learners), len(experts))
    assert np.allclose(ev.distances, brute, rtol=1e-7, atol=1e-9)
    assert ev.all_trajectories == pytest.approx(brute.mean(axis=1).mean(), rel=1e-7)
    pooled = sinkhorn_distance(np.concatenate(experts), np.concatenate(learners))
    assert ev.pooled == pytest.approx(float(pooled), rel=1e-7)


def test_bootstrap_interval(small):
    experts, learners, ev = small
    low, high = ev.ci
    assert isinstance(low, float) and low <= ev.mean <= high
    assert ev.per_episode.min() <= low < high <= ev.per_episode.max()
    again = evaluate(experts, learners, seed=0, all_trajectories=False, pooled=False)
    assert again.ci == pytest.approx(
        ev.ci, rel=1e-7
    )  # the bootstrap stream does not depend on the other options
    narrow = evaluate(experts, learners, seed=0, confidence=0.5, pooled=False)
    assert ev.ci[0] <= narrow.ci[0] <= narrow.ci[1] <= ev.ci[1]
    assert narrow.ci[1] - narrow.ci[0] < high - low


def test_options_switch_parts_off_without_changing_the_rest(small):
    experts, learners, ev = small
    lean = evaluate(experts, learners, seed=0, all_trajectories=False, pooled=False, bootstrap=0)
    assert lean.all_trajectories is None and lean.pooled is None and lean.ci is None
    assert lean.distances is None
    assert np.array_equal(lean.pairing, ev.pairing)
    assert np.allclose(lean.per_episode, ev.per_episode, rtol=1e-7, atol=1e-9)


def test_seeds_make_it_reproducible():
    experts, learners = _data(1, n_expert=6, n_learner=8)
    kw = dict(all_trajectories=False, pooled=False)
    a = evaluate(experts, learners, seed=3, **kw)
    b = evaluate(experts, learners, seed=3, **kw)
    c = evaluate(experts, learners, seed=4, **kw)
    assert np.array_equal(a.pairing, b.pairing) and np.array_equal(a.per_episode, b.per_episode)
    assert a.ci == b.ci
    assert not np.array_equal(a.pairing, c.pairing)


def test_result_is_frozen_and_read_only(small):
    _, _, ev = small
    with pytest.raises(dataclasses.FrozenInstanceError):
        ev.mean = 0.0
    with pytest.raises(ValueError, match="read-only"):
        ev.per_episode[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        ev.distances[0, 0] = 0.0


def test_subsample_every_subsamples_each_expert_trajectory():
    experts, learners = _data(2, n_expert=3, n_learner=4)
    kw = dict(all_trajectories=False, pooled=False, bootstrap=0)
    plain = evaluate(experts, learners, seed=0, **kw)
    assert np.allclose(
        evaluate(experts, learners, seed=0, subsample_every=1, **kw).per_episode,
        plain.per_episode,
        rtol=1e-12,
    )
    every = 4
    ev = evaluate(experts, learners, seed=0, subsample_every=every, **kw)
    assert np.array_equal(ev.pairing, plain.pairing)
    for i, k in enumerate(ev.pairing):
        candidates = [
            float(sinkhorn_distance(subsample(experts[k], every=every, offset=o), learners[i]))
            for o in range(every)
        ]
        assert np.min(np.abs(np.array(candidates) - ev.per_episode[i])) < 1e-7
    assert not np.allclose(ev.per_episode, plain.per_episode)


def test_accepts_torch_and_observation_action_pairs():
    experts, learners = _data(3, n_expert=2, n_learner=3, d=4)
    ref = evaluate(experts, learners, seed=0)
    t = evaluate([torch.as_tensor(e) for e in experts], [torch.as_tensor(y) for y in learners])
    assert isinstance(t.mean, float) and isinstance(t.per_episode, np.ndarray)
    assert np.allclose(t.per_episode, ref.per_episode, rtol=1e-9)
    assert t.pooled == pytest.approx(ref.pooled, rel=1e-9)
    pairs = [(e[:, :3], e[:, 3:]) for e in experts]
    dicts = [{"observations": y[:, :3], "actions": y[:, 3:]} for y in learners]
    assert np.allclose(evaluate(pairs, dicts, seed=0).per_episode, ref.per_episode, rtol=1e-12)


def test_evaluate_rejects_bad_inputs():
    experts, learners = _data(4, n_expert=2, n_learner=2)
    with pytest.raises(ValueError, match="expert_trajectories is empty"):
        evaluate([], learners)
    with pytest.raises(ValueError, match="learner_episodes is empty"):
        evaluate(experts, [])
    with pytest.raises(ValueError, match=r"learner_episodes\[1\] has shape \(5, 2\)"):
        evaluate(experts, [learners[0], np.zeros((5, 2))])
    with pytest.raises(ValueError, match=r"expert_trajectories\[1\] has shape"):
        evaluate([experts[0], np.zeros((5, 4))], learners)
    with pytest.raises(TypeError, match=r"must be a list .* list\(array\)"):
        evaluate(np.stack(experts), learners)
    with pytest.raises(TypeError, match="mix numpy"):
        evaluate(experts, [torch.as_tensor(y) for y in learners])
    with pytest.raises(ValueError, match=r"learner_episodes\[0\] contains 1 non-finite"):
        bad = learners[0].copy()
        bad[2, 1] = np.nan
        evaluate(experts, [bad])
    with pytest.raises(ValueError, match="subsample_every must be >= 1"):
        evaluate(experts, learners, subsample_every=0)
    with pytest.raises(ValueError, match="confidence must lie in"):
        evaluate(experts, learners, confidence=1.0)
    with pytest.raises(ValueError, match="bootstrap must be >= 0"):
        evaluate(experts, learners, bootstrap=-1)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        evaluate(experts, learners, seed=-1)
    with pytest.raises(ValueError, match="reg must be a positive"):
        evaluate(experts, learners, reg=0.0)
    with pytest.raises(TypeError, match="pooled must be a bool"):
        evaluate(experts, learners, pooled="yes")


# convergence -------------------------------------------------------------------------


def test_evaluation_reports_convergence(small):
    ev = small[2]
    assert ev.converged is True
    assert isinstance(ev.max_marginal_error, float)
    assert 0.0 <= ev.max_marginal_error <= 1e-9


def test_unconverged_evaluation_is_flagged_and_the_warning_points_at_it():
    from occmatch import ConvergenceWarning

    experts, learners = _data(seed=3)
    with pytest.warns(ConvergenceWarning, match=r"Evaluation.*converged and max_marginal_error"):
        ev = evaluate(experts, learners, reg=1e-2, max_iter=2, bootstrap=0)
    assert ev.converged is False
    assert ev.max_marginal_error > 1e-9
    assert np.isfinite(ev.per_episode).all()
