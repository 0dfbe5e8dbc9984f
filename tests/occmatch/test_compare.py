"""occmatch.compare and occmatch.aggregate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import occmatch
from occmatch.compare import interquartile_mean, paired_difference_test


def test_compare_detects_a_shift_and_is_frozen():
    rng = np.random.default_rng(0)
    experts = [rng.normal(size=(20, 3)) for _ in range(4)]
    near = [rng.normal(size=(30, 3)) for _ in range(10)]
    far = [rng.normal(size=(30, 3)) + 1.0 for _ in range(10)]
    c = occmatch.compare(experts, far, near, seed=0, reg=0.1, n_boot=500, n_perm=500)
    assert c.paired and c.significant and c.ci[0] > 0 and c.p_value < 0.01
    assert c.difference == pytest.approx(c.mean_a - c.mean_b)
    assert c.pairing.shape == (10,) and not c.per_episode_a.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.difference = 0.0
    # Unequal counts: unpaired resampling, the shared pairing on the common indices.
    u = occmatch.compare(experts, far[:6], near, seed=0, reg=0.1, n_boot=200, n_perm=200)
    assert not u.paired and u.pairing.shape == (10,)
    assert u.per_episode_a == pytest.approx(c.per_episode_a[:6])


def test_interval_covers_zero_for_identically_distributed_inputs_at_the_stated_rate():
    # Seeded: 200 null problems of 50 pairs each; a 95% interval misses 0 about 5% of the time
    # and the permutation test at 0.05 rejects about 5% of the time.
    rng = np.random.default_rng(12345)
    misses = rejections = 0
    trials = 200
    for t in range(trials):
        a, b = rng.normal(size=50), rng.normal(size=50)
        ci, p, paired = paired_difference_test(
            a, b, n_boot=1000, n_perm=1000, confidence=0.95, rng=np.random.default_rng(t)
        )
        misses += not (ci[0] <= 0 <= ci[1])
        rejections += p < 0.05
        assert paired
    assert misses / trials < 0.10 and rejections / trials < 0.10


def test_compare_option_errors():
    x = [np.ones((3, 2))]
    with pytest.raises(ValueError, match="sets pairing"):
        occmatch.compare(x, x, x, pairing=[0])
    with pytest.raises(ValueError, match="alpha"):
        occmatch.compare(x, x, x, alpha=1.5)
    with pytest.raises(TypeError, match="learner_a"):
        occmatch.compare(x, np.ones((3, 2)), x)


def test_aggregate_mean_iqm_and_stratified_intervals():
    values = np.arange(1.0, 9.0)
    agg = occmatch.aggregate(values, seed=0, n_boot=500)
    assert agg.mean == pytest.approx(4.5)
    assert agg.iqm == pytest.approx(np.mean([3, 4, 5, 6]))
    assert agg.mean_ci[0] <= agg.mean <= agg.mean_ci[1]
    assert agg.iqm_ci[0] <= agg.iqm <= agg.iqm_ci[1]
    two = occmatch.aggregate(np.c_[values, values + 10], n_boot=200)
    assert two.n_tasks == 2 and two.n_runs == 8
    assert interquartile_mean(np.array([1.0, 2.0, 3.0])) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="NaN"):
        occmatch.aggregate([1.0, np.nan])
    with pytest.raises(ValueError, match="shape"):
        occmatch.aggregate([])
