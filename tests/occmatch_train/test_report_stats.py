"""The report's statistics: two-level bootstrap, paired tests with Holm, Kendall's tau."""

import numpy as np
import pytest
from scipy.stats import kendalltau

from occmatch_train.report_stats import (
    hierarchical_bootstrap,
    hierarchical_interval,
    holm,
    kendall_tau_b,
    paired_comparisons,
    rank_correlation,
)


def test_hierarchical_bootstrap_shapes_and_determinism():
    groups = [[1.0, 2.0, 3.0], [4.0, 5.0], [6.0]]
    reps = hierarchical_bootstrap(groups, n_boot=300, rng=4)
    assert reps.shape == (300,)
    np.testing.assert_array_equal(reps, hierarchical_bootstrap(groups, n_boot=300, rng=4))
    # every replicate is a mean of per-seed means: within the range of the values
    assert reps.min() >= 1.0 and reps.max() <= 6.0
    pairs = [np.column_stack([g, np.multiply(g, -2.0)]) for g in map(np.asarray, groups)]
    joint = hierarchical_bootstrap(pairs, n_boot=300, rng=4)
    assert joint.shape == (300, 2)
    # an episode's two columns are drawn together
    np.testing.assert_allclose(joint[:, 1], -2.0 * joint[:, 0])
    assert np.all(hierarchical_bootstrap([[7.5]], n_boot=10) == 7.5)


def test_the_seed_level_is_resampled_not_only_the_episodes():
    # three seeds far apart with almost no episode noise: the interval spans the seeds'
    # spread, far wider than a bootstrap of the 150 pooled episodes would be
    rng = np.random.default_rng(0)
    groups = [c + rng.normal(0, 0.01, 50) for c in (0.0, 10.0, 20.0)]
    iv = hierarchical_interval(groups, rng=1)
    assert iv.seeds == 3 and iv.values == 150 and abs(iv.mean - 10.0) < 0.01
    assert iv.high - iv.low > 10.0
    # one seed: the interval of its episodes alone, about mean +- 1.96 sd / sqrt(n)
    one = rng.normal(5.0, 2.0, 400)
    iv = hierarchical_interval([one], rng=2)
    half = 1.96 * one.std() / np.sqrt(len(one))
    assert iv.low == pytest.approx(one.mean() - half, abs=0.05)
    assert iv.high == pytest.approx(one.mean() + half, abs=0.05)
    single = hierarchical_interval([[3.0]])
    assert single.mean == 3.0 and single.low is None and single.high is None


@pytest.mark.parametrize(("seeds", "least"), [(3, 0.9), (1, 0.87)])
def test_hierarchical_interval_covers_the_true_mean(seeds, least):
    rng = np.random.default_rng(11)
    covered = 0
    for r in range(200):
        iv = hierarchical_interval([rng.normal(0.0, 1.0, 40) for _ in range(seeds)],
                                   n_boot=400, rng=r)  # fmt: skip
        covered += iv.low <= 0.0 <= iv.high
    assert least <= covered / 200 <= 1.0


def test_hierarchical_input_errors():
    with pytest.raises(ValueError, match="at least one seed"):
        hierarchical_bootstrap([])
    with pytest.raises(TypeError, match="list of per-seed arrays"):
        hierarchical_bootstrap(np.ones((3, 4)))
    with pytest.raises(ValueError, match="NaN"):
        hierarchical_interval([[1.0, np.nan]])
    with pytest.raises(ValueError, match="non-empty"):
        hierarchical_interval([[1.0], []])
    with pytest.raises(ValueError, match="same number of quantities"):
        hierarchical_bootstrap([np.ones((2, 2)), np.ones((2, 3))])
    with pytest.raises(ValueError, match="confidence"):
        hierarchical_interval([[1.0, 2.0]], confidence=1.0)
    with pytest.raises(TypeError, match="n_boot"):
        hierarchical_interval([[1.0, 2.0]], n_boot=10.0)
    with pytest.raises(TypeError, match="rng"):
        hierarchical_bootstrap([[1.0, 2.0]], rng="seed")


def test_holm_by_hand():
    # sorted 0.01, 0.02, 0.04, 0.30 times 4, 3, 2, 1: 0.04, 0.06, 0.08, 0.30
    np.testing.assert_allclose(holm([0.04, 0.30, 0.01, 0.02]), [0.08, 0.30, 0.04, 0.06])
    # made non-decreasing in the sorted order, and capped at 1
    np.testing.assert_allclose(holm([0.02, 0.021, 0.9]), [0.06, 0.06, 0.9])
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])
    assert holm([]).shape == (0,)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        holm([0.5, 1.5])
    with pytest.raises(ValueError, match="shape"):
        holm([[0.1]])


def test_kendall_tau_b_is_scipys_with_ties_and_along_an_axis():
    rng = np.random.default_rng(3)
    x = rng.integers(0, 3, size=(50, 5)).astype(float)
    y = rng.integers(0, 3, size=(50, 5)).astype(float)
    ours = kendall_tau_b(x, y)
    for a, b, t in zip(x, y, ours, strict=True):
        theirs = kendalltau(a, b).statistic
        assert (np.isnan(t) and np.isnan(theirs)) or t == pytest.approx(theirs)
    assert kendall_tau_b([1, 2, 3], [3, 2, 1]) == -1.0
    assert np.isnan(kendall_tau_b([1, 1, 1], [1, 2, 3]))
    with pytest.raises(ValueError, match="one shape"):
        kendall_tau_b([1, 2], [1, 2, 3])


def _difficult(rng, n=60, seeds=(0, 1, 2)):
    """Per-episode values dominated by each episode's difficulty (its start state)."""
    difficulty = rng.normal(0.0, 1.0, n)
    return difficulty, {s: difficulty + rng.normal(0.0, 0.02, n) for s in seeds}


def test_paired_comparisons_use_the_episode_pairing():
    rng = np.random.default_rng(0)
    difficulty, a = _difficult(rng)
    b = {s: v + 0.05 for s, v in a.items()}  # a small shift under a large episode spread
    c = {s: v + rng.normal(0.0, 0.02, len(v)) for s, v in a.items()}  # a's distribution
    expert = difficulty + rng.normal(0.0, 0.02, len(difficulty))
    out = paired_comparisons({"a": a, "b": b, "c": c}, reference=expert, rng=1)
    got = {(r.a, r.b): r for r in out}
    assert list(got) == [("a", "expert"), ("b", "expert"), ("c", "expert"), ("a", "b"),
                         ("a", "c"), ("b", "c")]  # fmt: skip
    assert got["b", "expert"].distinguishable and got["a", "b"].distinguishable
    assert got["b", "c"].distinguishable
    assert not got["a", "expert"].distinguishable and not got["a", "c"].distinguishable
    assert got["a", "b"].difference == pytest.approx(-0.05)
    # 3 seeds x 60 episodes between methods; 60 episode indices against the expert
    assert got["a", "b"].pairs == 180 and got["a", "expert"].pairs == 60
    assert all(r.p_holm >= r.p_value for r in out)
    # the same shift with the pairing broken (b's episodes shuffled): the spread of the
    # episodes hides it
    shuffled = {s: rng.permutation(v) for s, v in b.items()}
    broken = paired_comparisons({"a": a, "b": shuffled}, rng=1)
    assert len(broken) == 1 and not broken[0].distinguishable


def test_paired_comparisons_against_the_reference_average_the_seeds():
    # episode k of every seed against the expert's episode k: the seeds' mean of it
    a = {0: [1.0, 2.0, 3.0], 1: [3.0, 4.0]}
    out = paired_comparisons({"a": a}, reference=[0.0, 0.0, 0.0, 0.0], n_perm=200)
    assert len(out) == 1 and out[0].pairs == 3
    assert out[0].difference == pytest.approx(np.mean([2.0, 3.0, 3.0]))
    # methods without a seed in common are not compared
    assert paired_comparisons({"a": {0: [1.0, 2.0]}, "b": {1: [1.0, 2.0]}}) == []


def test_paired_comparisons_input_errors():
    with pytest.raises(TypeError, match="mapping"):
        paired_comparisons([1, 2])
    with pytest.raises(TypeError, match="map seeds"):
        paired_comparisons({"a": [1.0, 2.0]})
    with pytest.raises(ValueError, match="NaN"):
        paired_comparisons({"a": {0: [1.0, np.nan]}}, reference=[1.0, 2.0])
    with pytest.raises(ValueError, match="alpha"):
        paired_comparisons({"a": {0: [1.0]}}, alpha=1.5)
    with pytest.raises(ValueError, match="n_perm"):
        paired_comparisons({"a": {0: [1.0]}}, n_perm=0)


def test_rank_correlation_of_known_orders():
    rng = np.random.default_rng(0)
    # y falls with x episode by episode, and the items' x are apart: tau 1 in every resample
    items = []
    for centre in (0.0, 1.0, 2.0):
        seeds = []
        for _ in range(3):
            x = rng.normal(centre, 0.1, 20)
            seeds.append(np.column_stack([x, 5.0 + 2.0 * x]))
        items.append(seeds)
    r = rank_correlation(items, n_boot=300, rng=1)
    assert (r.tau, r.low, r.high, r.items, r.defined) == (1.0, 1.0, 1.0, 3, 300)
    flipped = [[np.column_stack([s[:, 0], -s[:, 1]]) for s in seeds] for seeds in items]
    r = rank_correlation(flipped, n_boot=300, rng=1)
    assert (r.tau, r.low, r.high) == (-1.0, -1.0, -1.0)
    # an order of ties only: tau undefined, and so is every resample's
    ties = [[np.array([[1.0, 2.0]])], [np.array([[1.0, 3.0]])]]
    r = rank_correlation(ties, n_boot=50)
    assert r.tau is None and r.low is None and r.defined == 0
    with pytest.raises(ValueError, match="at least two items"):
        rank_correlation(items[:1])
    with pytest.raises(ValueError, match="pair"):
        rank_correlation([[np.ones((3, 3))], [np.ones((3, 3))]])
