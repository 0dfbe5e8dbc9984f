"""The conjugate gradients of both solvers' Newton polish (occmatch._cg)."""

from __future__ import annotations

import numpy as np
import torch

from occmatch._cg import cg


def _system(n: int, seed: int = 0):
    """``diag(r) - W`` of a plan's semi-dual Hessian (a Laplacian, plus a coupling)."""
    rng = np.random.default_rng(seed)
    P = rng.random((n, n + 5)) ** 4
    P /= P.sum()
    r, c = P.sum(1), P.sum(0)
    W = P @ np.diag(1 / c) @ P.T
    coupling = r.mean()
    A = np.diag(r) - W + coupling
    return A, r, W, coupling


def test_cg_solves_the_newton_system_to_its_target():
    A, r, W, coupling = _system(60)
    x_true = np.random.default_rng(1).normal(size=60)
    grad = A @ x_true

    def product(p):
        return W @ p - coupling * p.sum()

    x, res, passes = cg(product, r, grad, np.diag(A), 1e-12 * np.linalg.norm(grad), 500)
    assert res <= 1e-12 * np.linalg.norm(grad) and 0 < passes <= 500
    np.testing.assert_allclose(A @ x, grad, atol=1e-11 * np.linalg.norm(grad))


def test_cg_stops_at_its_product_budget_with_a_residual_that_never_grew():
    A, r, W, coupling = _system(80, seed=2)
    grad = np.random.default_rng(3).normal(size=80)
    grad -= grad.mean()
    norms = []
    for budget in (1, 2, 4, 8):
        x, res, passes = cg(lambda p: W @ p - coupling * p.sum(), r, grad, r, 0.0, budget)
        assert passes == budget
        assert res == np.linalg.norm(grad - A @ x) or np.isclose(res, np.linalg.norm(grad - A @ x))
        norms.append(res)
    assert norms == sorted(norms, reverse=True) and norms[-1] < np.linalg.norm(grad)


def test_cg_on_torch_equals_numpy():
    A, r, W, coupling = _system(40, seed=4)
    grad = np.random.default_rng(5).normal(size=40)
    x_np, res_np, n_np = cg(lambda p: W @ p - coupling * p.sum(), r, grad, np.diag(A), 1e-10, 100)
    Wt = torch.from_numpy(W)
    x_t, res_t, n_t = cg(
        lambda p: Wt @ p - coupling * p.sum(), torch.from_numpy(r), torch.from_numpy(grad),
        torch.from_numpy(np.diag(A).copy()), 1e-10, 100,
    )  # fmt: skip
    assert n_t == n_np and np.isclose(res_t, res_np, rtol=1e-8)
    np.testing.assert_allclose(x_t.numpy(), x_np, rtol=1e-10, atol=1e-12)
