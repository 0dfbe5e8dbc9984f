"""Squared maximum mean discrepancy and the median heuristic."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from occmatch import median_bandwidth, mmd
from tests.strategies import kernel_names, seeds

KERNEL_NAMES = ("rbf", "laplacian")


@pytest.fixture(params=["numpy", "torch"])
def array_of(request):
    """Convert float64 numpy data to the backend under test."""
    if request.param == "numpy":
        return lambda a: np.asarray(a)
    return lambda a: torch.as_tensor(a)


def _k(kernel: str, u: np.ndarray, v: np.ndarray, s: float) -> float:
    d = float(np.linalg.norm(u - v))
    return np.exp(-(d**2) / (2 * s**2)) if kernel == "rbf" else np.exp(-d / s)


def _brute_mmd(x, y, kernel, s, unbiased):
    """The estimators written as explicit double sums."""
    n, m = len(x), len(y)

    def mean_k(a, b, skip_diagonal):
        vals = [
            _k(kernel, a[i], b[j], s)
            for i in range(len(a))
            for j in range(len(b))
            if not (skip_diagonal and i == j)
        ]
        return sum(vals) / len(vals)

    return (
        mean_k(x, x, unbiased) + mean_k(y, y, unbiased) - 2 * mean_k(x, y, False)
        if n and m
        else None
    )


def _value(v) -> float:
    return float(v.detach()) if isinstance(v, torch.Tensor) else float(v)


@given(
    n=st.integers(2, 7),
    m=st.integers(2, 7),
    seed=seeds(),
    kernel=kernel_names(),
    unbiased=st.booleans(),
    s=st.floats(0.3, 5.0),
)
def test_matches_the_explicit_double_sums(n, m, seed, kernel, unbiased, s):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3)) + 0.5
    expected = _brute_mmd(x, y, kernel, s, unbiased)
    got = mmd(x, y, kernel=kernel, bandwidth=s, unbiased=unbiased)
    assert np.isclose(got, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kernel", KERNEL_NAMES)
@pytest.mark.parametrize(
    ("sizes", "unbiased"),
    [
        ((1, 1999), False),
        ((1999, 1), False),
        ((40, 1100), True),
        ((1200, 900), True),
        ((1200, 900), False),
    ],
)
def test_pooled_and_three_matrix_paths_agree_with_the_block_sums(kernel, sizes, unbiased):
    # Up to 2000 pooled numpy points one condensed distance vector gives all three
    # sums; above, three kernel matrices do. Both against the block sums by hand.
    from scipy.spatial.distance import cdist

    n, m = sizes
    rng = np.random.default_rng(n)
    x, y = rng.normal(size=(n, 4)), rng.normal(size=(m, 4)) + 0.2
    s = 1.7
    d = {k: cdist(a, b) for k, (a, b) in {"xx": (x, x), "yy": (y, y), "xy": (x, y)}.items()}
    K = {
        k: np.exp(-(v**2) / (2 * s**2)) if kernel == "rbf" else np.exp(-v / s) for k, v in d.items()
    }
    if unbiased:
        expected = (
            (K["xx"].sum() - n) / (n * (n - 1))
            + (K["yy"].sum() - m) / (m * (m - 1))
            - 2 * K["xy"].mean()
        )
    else:
        expected = K["xx"].mean() + K["yy"].mean() - 2 * K["xy"].mean()
    got = mmd(x, y, kernel=kernel, bandwidth=s, unbiased=unbiased)
    assert np.isclose(got, expected, rtol=1e-10, atol=1e-14)
    # the pooled path's median is the median heuristic's
    if n + m <= 2000:
        b = median_bandwidth(x, y)
        assert mmd(x, y, kernel=kernel, unbiased=unbiased) == pytest.approx(
            float(mmd(x, y, kernel=kernel, bandwidth=b, unbiased=unbiased)), rel=1e-12, abs=1e-15
        )


def test_biased_is_zero_for_identical_sets(array_of):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 4))
    for kernel in KERNEL_NAMES:
        for data in (x, x[rng.permutation(30)]):
            v = mmd(array_of(x), array_of(data), kernel=kernel, unbiased=False)
            assert abs(_value(v)) < 1e-12
            assert _value(v) >= 0.0


@given(n=st.integers(1, 6), seed=seeds(), kernel=kernel_names())
def test_biased_is_nonnegative(n, seed, kernel):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 2)), rng.normal(size=(n + 1, 2))
    assert mmd(x, y, kernel=kernel, unbiased=False) >= 0.0


def test_unbiased_estimator_averages_to_zero_for_one_distribution():
    # Many independent pairs of samples of N(0, I): the U-statistic's mean is
    # MMD^2 = 0 within its standard error, while the V-statistic is biased upwards
    # by (1/n + 1/m)(1 - E k(x, x')) > 0.
    rng = np.random.default_rng(1)
    n, m, draws = 8, 10, 600
    u = np.empty(draws)
    v = np.empty(draws)
    for t in range(draws):
        x, y = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        u[t] = mmd(x, y, bandwidth=1.0)
        v[t] = mmd(x, y, bandwidth=1.0, unbiased=False)
    se = u.std() / np.sqrt(draws)
    assert abs(u.mean()) < 4 * se
    assert v.mean() > u.mean() + 10 * se
    assert (u < 0).any()  # the U-statistic is not clipped


@given(
    seed=seeds(),
    kernel=kernel_names(),
    s=st.floats(0.1, 10.0),
)
def test_closed_form_for_one_and_two_points(seed, kernel, s):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    # One point per side: 2 - 2 k(x, y).
    one = mmd(x[:1], y[:1], kernel=kernel, bandwidth=s, unbiased=False)
    assert np.isclose(one, 2 - 2 * _k(kernel, x[0], y[0], s), rtol=1e-10, atol=1e-14)
    # Two points per side, unbiased: k(x1, x2) + k(y1, y2) - mean of the four cross terms.
    cross = np.mean([_k(kernel, a, b, s) for a, b in itertools.product(x, y)])
    expected = _k(kernel, x[0], x[1], s) + _k(kernel, y[0], y[1], s) - 2 * cross
    got = mmd(x, y, kernel=kernel, bandwidth=s)
    assert np.isclose(got, expected, rtol=1e-10, atol=1e-14)


@given(
    seed=seeds(),
    c=st.floats(1e-3, 1e3),
    kernel=kernel_names(),
    unbiased=st.booleans(),
)
def test_scaling_points_and_bandwidth_together_leaves_it_unchanged(seed, c, kernel, unbiased):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(9, 3)), rng.normal(size=(7, 3)) + 0.3
    base = mmd(x, y, kernel=kernel, bandwidth=1.3, unbiased=unbiased)
    scaled = mmd(c * x, c * y, kernel=kernel, bandwidth=1.3 * c, unbiased=unbiased)
    assert np.isclose(scaled, base, rtol=1e-8, atol=1e-12)
    # The median heuristic scales with the data, so its MMD is scale invariant.
    assert np.isclose(median_bandwidth(c * x, c * y), c * median_bandwidth(x, y), rtol=1e-10)
    med = mmd(x, y, kernel=kernel, unbiased=unbiased)
    assert np.isclose(mmd(c * x, c * y, kernel=kernel, unbiased=unbiased), med, rtol=1e-8)


def test_translation_and_symmetry():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(12, 3)), rng.normal(size=(15, 3))
    v = mmd(x, y)
    assert np.isclose(mmd(y, x), v, rtol=1e-12)
    shift = np.array([100.0, -50.0, 3.0])
    assert np.isclose(mmd(x + shift, y + shift), v, rtol=1e-9)


@given(n=st.integers(1, 25), m=st.integers(1, 25), seed=seeds())
def test_median_heuristic_matches_brute_force(n, m, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    z = np.concatenate([x, y])
    pairs = [np.linalg.norm(z[i] - z[j]) for i in range(len(z)) for j in range(i + 1, len(z))]
    assert np.isclose(median_bandwidth(x, y), np.median(pairs), rtol=1e-12)


def test_median_heuristic_subsamples_large_sets_deterministically():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(400, 2)), rng.normal(size=(300, 2))
    full = median_bandwidth(x, y)
    sub = median_bandwidth(x, y, max_points=300)
    assert sub == median_bandwidth(x, y, max_points=300)  # deterministic
    assert sub != full  # a subsample was used ...
    assert abs(sub - full) < 0.05 * full  # ... that represents the whole
    assert median_bandwidth(x, y, max_points=300, seed=1) != sub
    assert median_bandwidth(x, y, max_points=700) == full  # 700 pooled points: no subsample


def test_median_heuristic_with_coinciding_points():
    # Five copies of the origin and one point at distance 2: 10 of the 15 pairs
    # have distance 0, so the median is 0 and the positive distances decide.
    x = np.zeros((5, 2))
    y = np.array([[2.0, 0.0]])
    assert median_bandwidth(x, y) == 2.0
    assert np.isfinite(mmd(x, y, unbiased=False))
    # All points identical: bandwidth 1.0, and the MMD is exactly 0.
    same = np.ones((4, 3))
    assert median_bandwidth(same, same) == 1.0
    for kernel in KERNEL_NAMES:
        assert mmd(same, same, kernel=kernel) == 0.0
        assert mmd(same, same, kernel=kernel, unbiased=False) == 0.0


def test_numpy_and_torch_agree_and_torch_keeps_autograd():
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(20, 3)), rng.normal(size=(25, 3)) + 0.2
    for kernel in KERNEL_NAMES:
        for unbiased in (True, False):
            ref = mmd(x, y, kernel=kernel, unbiased=unbiased)
            got = mmd(torch.tensor(x), torch.tensor(y), kernel=kernel, unbiased=unbiased)
            assert isinstance(got, torch.Tensor) and got.shape == ()
            assert np.isclose(float(got), ref, rtol=1e-12)
    xt = torch.tensor(x, requires_grad=True)
    for kernel in KERNEL_NAMES:
        assert torch.autograd.gradcheck(
            lambda a, kernel=kernel: mmd(a, torch.tensor(y), kernel=kernel, bandwidth=1.5),
            (xt,),
        )


def test_result_keeps_the_dtype():
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(6, 2)), rng.normal(size=(7, 2))
    v32 = mmd(x.astype(np.float32), y.astype(np.float32))
    assert isinstance(v32, np.float32)
    assert isinstance(mmd(x, y), np.float64)
    t32 = mmd(torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32))
    assert t32.dtype == torch.float32 and t32.shape == ()
    assert np.isclose(float(v32), float(mmd(x, y)), rtol=1e-5)


def test_callable_kernel():
    rng = np.random.default_rng(6)
    x, y = rng.normal(size=(10, 3)), rng.normal(size=(8, 3))

    def gaussian(a, b):
        d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
        return np.exp(-d2 / 2.0)

    for unbiased in (True, False):
        assert np.isclose(
            mmd(x, y, kernel=gaussian, unbiased=unbiased),
            mmd(x, y, kernel="rbf", bandwidth=1.0, unbiased=unbiased),
            rtol=1e-10,
        )
    # A linear kernel gives the squared distance of the means (biased estimator).
    lin = mmd(x, y, kernel=lambda a, b: a @ b.T, unbiased=False)
    assert np.isclose(lin, np.sum((x.mean(0) - y.mean(0)) ** 2))


def test_bad_inputs_raise_clear_errors():
    rng = np.random.default_rng(7)
    x, y = rng.normal(size=(4, 3)), rng.normal(size=(5, 3))
    with pytest.raises(ValueError, match=r"at least 2 samples.*\(1, 3\)"):
        mmd(x[:1], y)
    with pytest.raises(ValueError, match=r"at least 2 samples.*\(1, 3\)"):
        mmd(x, y[:1])
    assert np.isfinite(mmd(x[:1], y[:1], unbiased=False))
    with pytest.raises(ValueError, match="unknown kernel 'gauss'"):
        mmd(x, y, kernel="gauss")
    with pytest.raises(TypeError, match="kernel must be"):
        mmd(x, y, kernel=3)
    with pytest.raises(ValueError, match="bandwidth must be a positive finite"):
        mmd(x, y, bandwidth=-1.0)
    with pytest.raises(ValueError, match="bandwidth must be a positive finite"):
        mmd(x, y, bandwidth=float("inf"))
    with pytest.raises(ValueError, match="'median' or a positive number"):
        mmd(x, y, bandwidth="mean")
    with pytest.raises(TypeError, match="bandwidth"):
        mmd(x, y, bandwidth=[1.0])
    with pytest.raises(ValueError, match="built-in kernels only"):
        mmd(x, y, kernel=lambda a, b: a @ b.T, bandwidth=2.0)
    with pytest.raises(ValueError, match=r"kernel must return a matrix of shape \(4, 4\)"):
        mmd(x, y, kernel=lambda a, b: np.ones((2, 2)))
    with pytest.raises(TypeError, match="unbiased must be a bool"):
        mmd(x, y, unbiased="yes")
    with pytest.raises(TypeError, match="mix numpy"):
        mmd(x, torch.tensor(y))
    with pytest.raises(ValueError, match="same feature dimension"):
        mmd(x, rng.normal(size=(5, 2)))
    with pytest.raises(ValueError, match="max_points must be >= 2"):
        median_bandwidth(x, y, max_points=1)


# --------------------------------------------------------------------------- magnitudes


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e200, 1e300])
@pytest.mark.parametrize("kernel", ["rbf", "laplacian"])
def test_mmd_and_median_are_scale_invariant_at_extreme_magnitudes(backend, scale, kernel):
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(20, 3)), rng.normal(size=(25, 3)) + 0.5
    ref_bandwidth = median_bandwidth(x, y)
    assert median_bandwidth(backend(x * scale), backend(y * scale)) == pytest.approx(
        ref_bandwidth * scale, rel=1e-12
    )
    ref = float(mmd(x, y, kernel=kernel))
    got = mmd(backend(x * scale), backend(y * scale), kernel=kernel)
    assert np.isfinite(float(got))
    assert float(got) == pytest.approx(ref, rel=1e-9)
    given = mmd(backend(x * scale), backend(y * scale), kernel=kernel, bandwidth=2.0 * scale)
    assert float(given) == pytest.approx(float(mmd(x, y, kernel=kernel, bandwidth=2.0)), rel=1e-9)


def test_mmd_with_extreme_bandwidths_is_finite_and_warns_not():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(10, 2)) * 1e300, rng.normal(size=(12, 2)) * 1e300
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # A tiny bandwidth: every kernel value off the diagonal is 0.
        assert float(mmd(x, y, bandwidth=1e-300)) == 0.0
        assert float(mmd(x, y, bandwidth=1e-300, unbiased=False)) == pytest.approx(1 / 10 + 1 / 12)
        # A huge one: every kernel value is 1.
        assert float(mmd(x / 1e300 * 1e-300, y / 1e300 * 1e-300, bandwidth=1e300)) == 0.0


def test_median_bandwidth_beyond_float64_raises_naming_the_samples():
    x, y = np.array([[1.5e308], [1.4e308]]), np.array([[-1.5e308], [-1.4e308]])
    with pytest.raises(ValueError, match="expert and learner are too far apart"):
        median_bandwidth(x, y)
    # mmd computes in scaled form and needs no float64 bandwidth.
    assert np.isfinite(mmd(x, y, unbiased=False))
