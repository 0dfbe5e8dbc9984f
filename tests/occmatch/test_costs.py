"""Ground costs: built-in costs against scipy, their invariances, torch gradients,
the learned cosine cost and the checks of cost_matrix."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from occmatch import (
    LearnedCosineCost,
    cosine_cost,
    euclidean_cost,
    sinkhorn_distance,
    sqeuclidean_cost,
)
from occmatch.costs import COSTS, cost_matrix, cost_range, resolve_cost
from tests.strategies import point_sets, seeds

SCIPY_METRIC = {"cosine": "cosine", "sqeuclidean": "sqeuclidean", "euclidean": "euclidean"}


def test_registry_names_the_three_builtin_costs():
    assert COSTS == {
        "cosine": cosine_cost,
        "sqeuclidean": sqeuclidean_cost,
        "euclidean": euclidean_cost,
    }
    assert resolve_cost("euclidean") is euclidean_cost
    fn = lambda x, y: x @ y.T  # noqa: E731
    assert resolve_cost(fn) is fn


@given(xy=point_sets(), name=st.sampled_from(sorted(SCIPY_METRIC)))
def test_builtin_costs_match_scipy(backend, xy, name):
    x, y = xy
    C = COSTS[name](backend(x), backend(y))
    assert backend.is_native(C) and tuple(C.shape) == (len(x), len(y))
    ref = cdist(x, y, SCIPY_METRIC[name])
    if name == "cosine":
        ref = np.clip(ref, 0.0, 2.0)
    # The Gram-matrix form of the squared distance loses ~1e-16 of |x|^2 + |y|^2.
    scale = (np.abs(x).max() ** 2 + np.abs(y).max() ** 2) * x.shape[1]
    atol = {"cosine": 1e-12, "sqeuclidean": 1e-13 * scale, "euclidean": 1e-6 * np.sqrt(scale)}
    np.testing.assert_allclose(backend.numpy(C), ref, rtol=1e-9, atol=atol[name])
    assert (backend.numpy(C) >= 0).all()


@given(xy=point_sets(), name=st.sampled_from(sorted(SCIPY_METRIC)))
def test_torch_and_numpy_costs_agree(xy, name):
    x, y = xy
    ref = COSTS[name](x, y)
    C = COSTS[name](torch.from_numpy(x), torch.from_numpy(y))
    assert C.dtype == torch.float64
    np.testing.assert_allclose(C.numpy(), ref, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("name", sorted(COSTS))
def test_float32_is_kept(backend, name):
    rng = np.random.default_rng(0)
    x = backend(rng.normal(size=(4, 3)), np.float32)
    y = backend(rng.normal(size=(5, 3)), np.float32)
    C = COSTS[name](x, y)
    assert str(C.dtype).endswith("float32")
    C64 = COSTS[name](backend(backend.numpy(x)), backend(backend.numpy(y)))
    assert str(C64.dtype).endswith("float64")
    np.testing.assert_allclose(backend.numpy(C), backend.numpy(C64), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", sorted(COSTS))
def test_mixed_float_dtypes_promote_like_numpy(backend, name):
    rng = np.random.default_rng(1)
    x32, y64 = rng.normal(size=(4, 3)).astype(np.float32), rng.normal(size=(5, 3))
    C = COSTS[name](backend(x32, np.float32), backend(y64))
    assert str(C.dtype).endswith("float64")
    ref = COSTS[name](x32.astype(np.float64), y64)
    np.testing.assert_allclose(backend.numpy(C), ref, rtol=1e-12, atol=1e-12)


@given(xy=point_sets(), seed=seeds())
def test_cosine_cost_ignores_positive_rescaling_of_rows(backend, xy, seed):
    x, y = xy
    rng = np.random.default_rng(seed)
    sx = 10.0 ** rng.uniform(-3, 3, (len(x), 1))
    sy = 10.0 ** rng.uniform(-3, 3, (len(y), 1))
    C = backend.numpy(cosine_cost(backend(x), backend(y)))
    Cs = backend.numpy(cosine_cost(backend(x * sx), backend(y * sy)))
    np.testing.assert_allclose(Cs, C, rtol=0, atol=1e-12)
    # So is the Sinkhorn distance built on it.
    d = sinkhorn_distance(backend(x), backend(y), reg=0.1)
    ds = sinkhorn_distance(backend(x * sx), backend(y * sy), reg=0.1)
    assert float(ds) == pytest.approx(float(d), rel=1e-8, abs=1e-10)


def test_cosine_cost_of_hand_made_directions(backend):
    x = backend(np.array([[1.0, 0.0], [0.0, 3.0], [0.0, 0.0]]))
    y = backend(np.array([[2.0, 0.0], [-5.0, 0.0], [1.0, 1.0], [0.0, 0.0]]))
    C = backend.numpy(cosine_cost(x, y))
    s = 1 - 1 / np.sqrt(2)
    expected = np.array(
        [
            [0.0, 2.0, s, 1.0],
            [1.0, 1.0, s, 1.0],
            [1.0, 1.0, 1.0, 1.0],  # a zero vector has cosine similarity 0 to everything
        ]
    )
    np.testing.assert_allclose(C, expected, atol=1e-15)


def test_zero_vector_under_cosine_gives_finite_values_and_gradients():
    x = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 2.0, 0.5]], dtype=torch.float64)
    d = sinkhorn_distance(x, y)
    assert torch.isfinite(d)
    d.backward()
    assert torch.isfinite(x.grad).all()
    # The numpy distance is the same finite number, and a set of zero vectors costs 1.
    assert float(sinkhorn_distance(x.detach().numpy(), y.numpy())) == pytest.approx(d.item())
    assert float(sinkhorn_distance(np.zeros((3, 2)), np.ones((2, 2)))) == pytest.approx(1.0)


def test_euclidean_gradient_at_zero_distance_is_zero_not_nan():
    x = torch.tensor([[1.0, 2.0], [0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float64)
    C = euclidean_cost(x, y)
    assert C[0, 0].item() == 0.0 and C[1, 1].item() == pytest.approx(5.0)
    C.sum().backward()
    assert torch.isfinite(x.grad).all()
    # Row 0: only y_1 contributes, (x_0 - y_1) / |x_0 - y_1|.
    expected0 = (x[0] - y[1]).detach() / torch.linalg.norm((x[0] - y[1]).detach())
    torch.testing.assert_close(x.grad[0], expected0)


def test_sqeuclidean_of_a_point_with_itself_is_zero_not_negative(backend):
    x = np.random.default_rng(1).normal(size=(30, 5)) * 1e4
    C = backend.numpy(sqeuclidean_cost(backend(x), backend(x)))
    assert (C >= 0).all()
    assert np.abs(np.diag(C)).max() <= 1e-7 * np.abs(x).max() ** 2


# --------------------------------------------------------------------------- learned cost


def test_learned_cosine_cost_is_the_cosine_of_the_features():
    torch.manual_seed(0)
    emb = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 4))
    cost = LearnedCosineCost(emb)
    x, y = torch.randn(6, 3), torch.randn(5, 3)
    C = cost(x, y)
    assert C.shape == (6, 5) and C.dtype == torch.float32
    with torch.no_grad():
        torch.testing.assert_close(C, cosine_cost(emb(x), emb(y)))
    assert "LearnedCosineCost" in repr(cost)


def test_learned_cosine_cost_on_numpy_returns_numpy_without_gradient():
    torch.manual_seed(1)
    emb = torch.nn.Linear(3, 2).double()
    cost = LearnedCosineCost(emb)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(4, 3)), rng.normal(size=(7, 3))
    C = cost(x, y)
    assert isinstance(C, np.ndarray) and C.dtype == np.float64 and C.shape == (4, 7)
    with torch.no_grad():
        ref = cosine_cost(emb(torch.from_numpy(x)), emb(torch.from_numpy(y))).numpy()
    np.testing.assert_allclose(C, ref, rtol=1e-12, atol=1e-14)
    C32 = cost(x.astype(np.float32), y.astype(np.float32))
    assert C32.dtype == np.float32


def test_learned_cosine_cost_gradient_reaches_the_embedding():
    """d W / d theta = sum_ij P_ij d C_ij / d theta, the plan held fixed."""
    torch.manual_seed(2)
    emb = torch.nn.Linear(4, 3).double()
    cost = LearnedCosineCost(emb)
    x, y = torch.randn(7, 4, dtype=torch.float64), torch.randn(9, 4, dtype=torch.float64)
    d = sinkhorn_distance(x, y, cost=cost, reg=0.1)
    d.backward()
    grads = [p.grad.clone() for p in emb.parameters()]
    assert all(g is not None and torch.isfinite(g).all() and g.abs().sum() > 0 for g in grads)
    # The same gradient from an independent autograd of <P, C_theta> with P fixed.
    from occmatch import sinkhorn

    with torch.no_grad():
        plan = sinkhorn(None, None, cost(x, y), reg=0.1).plan
    emb.zero_grad()
    (plan * cost(x, y)).sum().backward()
    for g, p in zip(grads, emb.parameters(), strict=True):
        torch.testing.assert_close(g, p.grad, rtol=1e-9, atol=1e-12)


def test_learned_cosine_cost_rejects_a_non_module():
    with pytest.raises(TypeError, match="embedding"):
        LearnedCosineCost(lambda x: x)


def test_learned_cosine_cost_without_torch_says_how_to_install_it(monkeypatch):
    import sys

    embedding = torch.nn.Linear(2, 2)
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch raises ImportError
    with pytest.raises(ImportError) as info:
        LearnedCosineCost(embedding)
    message = str(info.value)
    assert message.startswith("LearnedCosineCost needs torch")
    assert 'pip install -e ".[torch]"' in message and "pip install 'occmatch[torch]'" in message


# --------------------------------------------------------------------------- cost_matrix checks


def test_cost_matrix_rejects_a_callable_of_the_wrong_shape():
    x, y = np.zeros((3, 2)), np.ones((4, 2))
    with pytest.raises(ValueError, match=r"cost must return a matrix of shape \(3, 4\)"):
        cost_matrix(lambda a, b: np.zeros((4, 3)), x, y)


def test_cost_matrix_rejects_a_callable_of_the_wrong_type():
    x, y = np.zeros((3, 2)), np.ones((4, 2))
    with pytest.raises(TypeError, match="cost must return a numpy array"):
        cost_matrix(lambda a, b: np.zeros((3, 4)).tolist(), x, y)
    with pytest.raises(TypeError, match="cost must return a torch tensor"):
        cost_matrix(lambda a, b: np.zeros((3, 4)), torch.from_numpy(x), torch.from_numpy(y))


def test_cost_matrix_rejects_non_finite_entries():
    x, y = np.zeros((2, 2)), np.ones((2, 2))
    with pytest.raises(ValueError, match="cost returned non-finite"):
        cost_matrix(lambda a, b: np.full((2, 2), np.nan), x, y)
    with pytest.raises(ValueError, match="cost returned non-finite"):
        cost_matrix(lambda a, b: torch.full((2, 2), np.inf), torch.zeros(2, 2), torch.ones(2, 2))


def test_cost_matrix_rejects_unknown_names_and_non_callables():
    with pytest.raises(ValueError, match="unknown cost 'manhattan'"):
        cost_matrix("manhattan", np.zeros((1, 1)), np.zeros((1, 1)))
    with pytest.raises(TypeError, match="cost must be a string or a callable"):
        cost_matrix(3, np.zeros((1, 1)), np.zeros((1, 1)))


# --------------------------------------------------------------------------- dtypes and magnitudes


def _hamming(a, b):
    return (a[:, None] != b[None]).sum(-1)


def test_integer_and_boolean_callable_costs_give_float64_results(backend):
    rng = np.random.default_rng(0)
    x = backend(rng.integers(0, 2, size=(6, 5)))
    y = backend(rng.integers(0, 2, size=(7, 5)))
    C = cost_matrix(_hamming, x, y)
    assert backend.is_native(C)
    assert str(C.dtype).endswith("float64")
    C_bool = cost_matrix(lambda a, b: _hamming(a, b) > 2, x, y)
    assert str(C_bool.dtype).endswith("float64")
    # The Hamming distance is not truncated to the integer 0.
    exact = sinkhorn_distance(x, y, cost=_hamming, reg=1.0)
    as_float = sinkhorn_distance(
        x, y, cost=lambda a, b: backend(backend.numpy(_hamming(a, b))), reg=1.0
    )
    assert float(exact) == pytest.approx(float(as_float), rel=1e-12)
    assert float(exact) > 0.5


@pytest.mark.parametrize(
    "make",
    [
        lambda c: c + 1j,
        lambda c: c.astype(str),
        lambda c: c.astype(object),
    ],
    ids=["complex", "string", "object"],
)
def test_complex_string_and_object_callable_costs_raise_type_error(make):
    x, y = np.zeros((3, 2)), np.ones((4, 2))
    with pytest.raises(TypeError, match="cost"):
        cost_matrix(lambda a, b: make(cdist(a, b)), x, y)
    with pytest.raises(TypeError, match="cost"):
        sinkhorn_distance(x, y, cost=lambda a, b: make(cdist(a, b)))


def test_complex_torch_cost_raises_type_error():
    x, y = torch.zeros(3, 2), torch.ones(4, 2)
    with pytest.raises(TypeError, match="cost must hold real numbers"):
        cost_matrix(lambda a, b: torch.cdist(a, b).to(torch.complex64), x, y)


@pytest.mark.parametrize("scale", [1e-300, 1e-200, 1e155, 1e200, 1e300])
def test_cosine_cost_is_correct_at_any_finite_magnitude(backend, scale):
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=(4, 3))
    ref = cdist(x, y, "cosine")
    C = cosine_cost(backend(x * scale), backend(y))
    np.testing.assert_allclose(backend.numpy(C), ref, rtol=0, atol=1e-12)
    C = cosine_cost(backend(x * scale), backend(y * scale))
    np.testing.assert_allclose(backend.numpy(C), ref, rtol=0, atol=1e-12)


def test_cosine_cost_in_float16_does_not_overflow(backend):
    x = np.array([[300.0, 400.0], [-3.0, 0.0]])
    y = np.array([[1.0, 0.0]])
    C = cosine_cost(backend(x, np.float16), backend(y, np.float16))
    np.testing.assert_allclose(backend.numpy(C), [[0.4], [2.0]], atol=2e-3)


@pytest.mark.parametrize("scale", [1e-200, 1e200])
def test_euclidean_cost_is_correct_at_extreme_magnitudes(backend, scale):
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(5, 3)), rng.normal(size=(4, 3))
    C = euclidean_cost(backend(x * scale), backend(y * scale))
    np.testing.assert_allclose(backend.numpy(C) / scale, cdist(x, y), rtol=1e-12)


def test_wasserstein_with_cosine_cost_at_huge_magnitude():
    from occmatch import wasserstein_distance

    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(6, 3)), rng.normal(size=(5, 3))
    assert float(wasserstein_distance(x * 1e200, y * 1e200)) == pytest.approx(
        float(wasserstein_distance(x, y)), rel=1e-12
    )


def test_an_overflowing_cost_raises_a_value_error_naming_the_cost():
    x = np.full((2, 2), 1e200)
    with pytest.raises(ValueError, match=r"cost returned non-finite.*largest magnitude is 1e\+200"):
        cost_matrix("sqeuclidean", x, -x)


# --------------------------------------------------------------------------- array-likes and widths


def test_cost_functions_accept_lists_like_the_distances():
    x, y = [[1, 0], [0, 2]], [[1.0, 1.0]]
    for name, fn in COSTS.items():
        np.testing.assert_allclose(
            fn(x, y), cdist(np.asarray(x, float), np.asarray(y), SCIPY_METRIC[name]), atol=1e-12
        )


def test_cost_functions_reject_bad_arguments_naming_them():
    for fn in COSTS.values():
        with pytest.raises(TypeError, match="x must be a numeric array"):
            fn([["a", "b"]], [[1.0, 2.0]])
        with pytest.raises(TypeError, match="y must hold real numbers"):
            fn(np.ones((1, 2)), np.ones((1, 2)) * 1j)
        with pytest.raises(ValueError, match="y must be 2-D"):
            fn(np.ones((1, 2)), np.ones(2))
        with pytest.raises(ValueError, match=r"x and y must have the same feature dimension"):
            fn(np.ones((1, 2)), np.ones((1, 3)))


def test_learned_cost_checks_the_input_width_against_the_first_linear_layer():
    cost = LearnedCosineCost(torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Tanh()))
    with pytest.raises(ValueError, match=r"x has shape \(2, 4\).*takes 3 features"):
        cost(torch.zeros(2, 4), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"y has shape \(5, 2\).*takes 3 features"):
        cost(np.zeros((2, 3)), np.zeros((5, 2)))
    assert cost([[1, 2, 3]], [[0.0, 1.0, 2.0]]).shape == (1, 1)


def test_learned_cost_without_a_linear_layer_reraises_shape_errors_as_value_errors():
    class Project(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(3, 2))

        def forward(self, x):
            return x @ self.w

    cost = LearnedCosineCost(Project())
    with pytest.raises(ValueError, match=r"embedding cannot take x of shape \(2, 4\)"):
        cost(torch.zeros(2, 4), torch.zeros(2, 3))


def test_cosine_cost_of_a_zero_row_in_float16_is_one_not_nan(backend):
    # A fixed norm floor of 1e-12 is 0 in float16: the zero row used to give 0/0.
    C = cosine_cost(backend(np.zeros((1, 2)), np.float16), backend(np.ones((2, 2)), np.float16))
    np.testing.assert_array_equal(backend.numpy(C), [[1.0, 1.0]])


def test_euclidean_cost_in_half_precision_torch():
    x = torch.tensor([[0.0, 0.0]], dtype=torch.float16)
    y = torch.tensor([[3.0, 4.0]], dtype=torch.float16)
    for dtype in (torch.float16, torch.bfloat16):
        C = euclidean_cost(x.to(dtype), y.to(dtype))
        assert C.dtype == dtype and float(C) == 5.0


def test_cost_functions_reject_non_finite_samples(backend):
    x = np.array([[np.inf, 0.0]])
    for fn in COSTS.values():
        with pytest.raises(ValueError, match="x contains 1 non-finite"):
            fn(backend(x), backend(np.ones((1, 2))))


def test_a_cost_declares_its_range_and_others_have_none():
    assert cost_range("cosine") == 2.0 and cost_range(cosine_cost) == 2.0
    assert cost_range(LearnedCosineCost(torch.nn.Linear(3, 2))) == 2.0
    assert cost_range("sqeuclidean") is None and cost_range("euclidean") is None

    def bounded_cost(x, y):
        return np.minimum(cost_matrix("sqeuclidean", x, y), 5.0)

    assert cost_range(bounded_cost) is None
    bounded_cost.value_range = 5
    assert cost_range(bounded_cost) == 5.0
    with pytest.raises(ValueError, match="unknown cost"):
        cost_range("manhattan")
