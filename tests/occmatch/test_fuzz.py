"""Fuzz test of the public distances: no silent wrong answers.

Each example draws two sample sets of random shapes (zero rows and one-row sets
included), dtypes (integer, boolean, float16, float32, float64, bfloat16 for
torch, complex, object), magnitudes from 1e-300 to 1e200 (with zero rows mixed
in), and numpy, torch or a mix of both. The oracle for every public distance:

- a ValueError or TypeError whose message names the offending argument, where
  the input is invalid (a mix of backends, complex or object data, no samples,
  values that overflow the dtype) or out of the function's range;
- otherwise a finite value that agrees with a float64 reference computed from the
  same (cast) data: POT's ``ot.emd2`` for the exact Wasserstein distance, POT's
  ``ot.sinkhorn`` plan at a regularisation of half the cost's largest entry
  (moderate at every magnitude) for the Sinkhorn quantities, and brute force for
  the MMD and the costs.

Never NaN or inf, never another exception type.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import ot
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.distance import cdist, pdist

from occmatch import (
    cosine_cost,
    euclidean_cost,
    mmd,
    sinkhorn_distance,
    sinkhorn_distances,
    sinkhorn_divergence,
    sinkhorn_rewards,
    wasserstein_distance,
)
from tests.strategies import seeds

NUMPY_DTYPES = ["int64", "bool", "float16", "float32", "float64", "complex128", "object"]
TORCH_DTYPES = ["int64", "bool", "float16", "bfloat16", "float32", "float64", "complex64"]
#: Relative accuracy of a result computed in each dtype, against the cost's scale.
ACCURACY = {"float16": 3e-2, "bfloat16": 1e-1, "float32": 1e-4, "float64": 1e-7}
#: Words that name an argument in an error message.
NAMED = re.compile(r"\b(expert|learner|x|y|cost|reg|inputs mix)\b")


@dataclass(frozen=True)
class Case:
    """Two sample sets as given to the library, and what the oracle needs."""

    x: Any
    y: Any
    backend: str  # "numpy", "torch" or "mixed"
    dtype: str
    x64: np.ndarray | None  # float64 copies of the data as given (None: not real)
    y64: np.ndarray | None

    @property
    def compute_dtype(self) -> str:
        """The floating dtype the library computes and returns in."""
        if self.dtype in ("int64", "bool"):
            return "float32" if self.backend == "torch" else "float64"
        return self.dtype

    def expected_error(self) -> tuple[type[Exception], ...] | None:
        """The exceptions one of which every function must raise here (None: valid).

        With several faults (a mix of backends and an empty set) either is fine.
        """
        faults = []
        if self.backend == "mixed" or self.x64 is None:
            faults.append(TypeError)
        if self.x64 is not None and (0 in self.x64.shape or 0 in self.y64.shape):
            faults.append(ValueError)
        if self.x64 is not None and not (
            np.isfinite(self.x64).all() and np.isfinite(self.y64).all()
        ):
            faults.append(ValueError)
        return tuple(faults) or None


def _cast(a: np.ndarray, backend: str, dtype: str) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # float16 overflow on cast
        if backend == "numpy":
            return a.astype(dtype)
        t = torch.from_numpy(a)
        return t.to(getattr(torch, dtype)) if dtype != "bool" else t != 0


def _float64(a: Any) -> np.ndarray | None:
    if isinstance(a, torch.Tensor):
        return None if a.dtype.is_complex else a.to(torch.float64).numpy()
    if a.dtype == object or np.issubdtype(a.dtype, np.complexfloating):
        return None
    return a.astype(np.float64)


@st.composite
def cases(draw) -> Case:
    backend = draw(st.sampled_from(["numpy", "numpy", "torch", "torch", "mixed"]))
    dtype = draw(st.sampled_from(TORCH_DTYPES if backend == "torch" else NUMPY_DTYPES))
    if backend == "mixed":
        dtype = "float64"
    n = draw(st.sampled_from([0, 1, 1, 2, 3, 5]))
    m = draw(st.sampled_from([0, 1, 2, 2, 4, 6]))
    d = draw(st.integers(1, 3))
    exponent = draw(st.sampled_from([-300, -200, -20, -3, 0, 0, 3, 20, 155, 200]))
    rng = np.random.default_rng(draw(seeds()))
    if dtype in ("int64", "bool"):
        x, y = rng.integers(-3, 4, size=(n, d)), rng.integers(-3, 4, size=(m, d))
    else:
        x = rng.normal(size=(n, d)) * 10.0**exponent
        y = rng.normal(size=(m, d)) * 10.0**exponent
    if draw(st.booleans()):
        if n:
            x[rng.integers(n)] = 0
        if m:
            y[rng.integers(m)] = 0
    if backend == "mixed":
        xs, ys = torch.from_numpy(x), y
    else:
        xs, ys = _cast(x, backend, dtype), _cast(y, backend, dtype)
    return Case(xs, ys, backend, dtype, _float64(xs), _float64(ys))


# --------------------------------------------------------------------------- references


def _cost_ref(name: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    s = max(np.abs(x).max(initial=0.0), np.abs(y).max(initial=0.0)) or 1.0
    xs, ys = x / s, y / s
    if name == "euclidean":
        return cdist(xs, ys) * s
    nx, ny = np.linalg.norm(xs, axis=1), np.linalg.norm(ys, axis=1)
    ux = np.divide(xs, nx[:, None], out=np.zeros_like(xs), where=nx[:, None] > 0)
    uy = np.divide(ys, ny[:, None], out=np.zeros_like(ys), where=ny[:, None] > 0)
    return np.clip(1.0 - ux @ uy.T, 0.0, 2.0)


def _plan_ref(C: np.ndarray, reg: float) -> np.ndarray:
    a, b = np.full(C.shape[0], 1 / C.shape[0]), np.full(C.shape[1], 1 / C.shape[1])
    # POT on the cost divided by its scale (the plan is unchanged), in float64.
    scale = reg / 0.5
    return ot.sinkhorn(a, b, C / scale, 0.5, numItermax=100_000, stopThr=1e-13)


def _objective_ref(C: np.ndarray, reg: float) -> float:
    P = _plan_ref(C, reg)
    ab = np.outer(P.sum(1), P.sum(0))
    kl = np.sum(P * np.log(np.where(P > 0, P, 1.0) / ab) - P + ab)
    return float(np.sum(P * C) + reg * kl)


def _scale(cost: str, C: np.ndarray) -> float:
    """The magnitude that a result's rounding is relative to: the cost's range."""
    return 2.0 if cost == "cosine" else float(np.abs(C).max(initial=0.0))


def _reg_for(C: np.ndarray) -> float:
    """A moderate regularisation at every magnitude: half the cost's largest entry."""
    top = float(C.max())
    return 0.5 * top if top > 0 else 0.5


def _mmd_ref(x: np.ndarray, y: np.ndarray) -> float:
    s = max(np.abs(x).max(), np.abs(y).max()) or 1.0
    x, y = x / s, y / s
    d = pdist(np.concatenate([x, y]))
    h = np.median(d) if np.median(d) > 0 else (np.median(d[d > 0]) if (d > 0).any() else 1.0)

    def k(a, b):
        return np.exp(-(cdist(a, b) ** 2) / (2 * h * h))

    n, m = len(x), len(y)
    kxx, kyy, kxy = k(x, x), k(y, y), k(x, y)
    return (
        (kxx.sum() - np.trace(kxx)) / (n * (n - 1))
        + (kyy.sum() - np.trace(kyy)) / (m * (m - 1))
        - 2 * kxy.mean()
    )


# --------------------------------------------------------------------------- the oracle


def _to64(v: Any) -> np.ndarray:
    if isinstance(v, torch.Tensor):
        return v.detach().to(torch.float64).numpy()
    return np.asarray(v, dtype=np.float64)


def _check(case: Case, compute, reference, scale) -> None:
    """Run ``compute()`` under the oracle; ``reference()`` and ``scale()`` give the
    float64 answer and the magnitude its accuracy is relative to."""
    expected = case.expected_error()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no RuntimeWarning, no ConvergenceWarning
            got = compute()
    except (ValueError, TypeError) as exc:
        assert NAMED.search(str(exc)), f"the message names no argument: {exc}"
        if expected is not None:
            assert isinstance(exc, expected), f"expected one of {expected}, got {exc!r}"
            return
        # A valid input may only be refused for its range (a cost that overflows
        # its dtype at this magnitude).
        assert isinstance(exc, ValueError) and re.search("overflow|too (small|large)", str(exc)), (
            f"valid input refused: {exc!r}"
        )
        return
    assert expected is None, f"expected one of {expected}, got {got!r}"
    value = _to64(got)
    assert np.isfinite(value).all(), f"non-finite result {got!r}"
    ref = np.asarray(reference(), dtype=np.float64)
    tol = ACCURACY[case.compute_dtype] * max(scale(), np.abs(ref).max(initial=0.0))
    np.testing.assert_allclose(value, ref, rtol=0, atol=tol + 1e-300)


# --------------------------------------------------------------------------- the tests


@pytest.mark.parametrize("cost", ["cosine", "euclidean"])
@given(case=cases())
def test_cost_functions(cost, case):
    fn = {"cosine": cosine_cost, "euclidean": euclidean_cost}[cost]

    def scale():
        return _scale(cost, _cost_ref(cost, case.x64, case.y64))

    expected = case.expected_error()
    if expected == (ValueError,) and 0 in case.x64.shape + case.y64.shape:
        # The cost functions take empty sets: an empty matrix.
        assert tuple(fn(case.x, case.y).shape) == (case.x64.shape[0], case.y64.shape[0])
        return
    _check(case, lambda: fn(case.x, case.y), lambda: _cost_ref(cost, case.x64, case.y64), scale)


def _cost_and_reg(case: Case, cost: str) -> tuple[np.ndarray | None, float]:
    if case.expected_error() is not None:
        return None, 0.01
    C = _cost_ref(cost, case.x64, case.y64)
    return C, _reg_for(C) if np.isfinite(C).all() else 0.01


@pytest.mark.parametrize("cost", ["cosine", "euclidean"])
@given(case=cases())
def test_sinkhorn_distance(cost, case):
    C, reg = _cost_and_reg(case, cost)
    _check(
        case,
        lambda: sinkhorn_distance(case.x, case.y, cost=cost, reg=reg),
        lambda: np.sum(_plan_ref(C, reg) * C),
        lambda: _scale(cost, C),
    )


@given(case=cases())
def test_sinkhorn_distances(case):
    C, reg = _cost_and_reg(case, "cosine")
    _check(
        case,
        lambda: sinkhorn_distances([case.x, case.y], [case.y, case.x], reg=reg),
        lambda: [np.sum(_plan_ref(C, reg) * C), np.sum(_plan_ref(C.T, reg) * C.T)],
        lambda: _scale("cosine", C),
    )


@pytest.mark.parametrize("cost", ["cosine", "euclidean"])
@given(case=cases())
def test_sinkhorn_divergence(cost, case):
    C, reg = _cost_and_reg(case, cost)

    def reference():
        Cxx, Cyy = _cost_ref(cost, case.x64, case.x64), _cost_ref(cost, case.y64, case.y64)
        return _objective_ref(C, reg) - _objective_ref(Cxx, reg) / 2 - _objective_ref(Cyy, reg) / 2

    _check(
        case,
        lambda: sinkhorn_divergence(case.x, case.y, cost=cost, reg=reg),
        reference,
        # The objectives hold reg * KL terms: their rounding is relative to reg too.
        lambda: max(_scale(cost, C), reg),
    )


@given(case=cases())
def test_sinkhorn_rewards(case):
    C, reg = _cost_and_reg(case, "cosine")
    _check(
        case,
        lambda: sinkhorn_rewards(case.x, case.y, reg=reg),
        lambda: -(_plan_ref(C, reg) * C).sum(axis=0),
        lambda: _scale("cosine", C) / C.shape[1],
    )


@pytest.mark.parametrize("cost", ["cosine", "euclidean"])
@given(case=cases())
def test_wasserstein_distance(cost, case):
    C, _ = _cost_and_reg(case, cost)

    def reference():
        n, m = C.shape
        return ot.emd2(np.full(n, 1 / n), np.full(m, 1 / m), C)

    _check(
        case,
        lambda: wasserstein_distance(case.x, case.y, cost=cost),
        reference,
        lambda: _scale(cost, C),
    )


@given(case=cases())
def test_mmd(case):
    expected = case.expected_error()
    if expected is None and min(case.x64.shape[0], case.y64.shape[0]) < 2:
        with pytest.raises(ValueError, match="at least 2 samples on each side, got expert"):
            mmd(case.x, case.y)
        return
    _check(case, lambda: mmd(case.x, case.y), lambda: _mmd_ref(case.x64, case.y64), lambda: 1.0)
