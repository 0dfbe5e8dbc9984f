r"""Ground costs between two sample sets.

A cost is a string naming a built-in cost or any callable ``cost(x, y)`` that maps
``x`` of shape ``(n, d)`` and ``y`` of shape ``(m, d)`` to a matrix of shape
``(n, m)`` of the same array type. Built-in costs work on numpy arrays and on torch
tensors (keeping autograd).

- ``"cosine"``: :math:`c(x, y) = 1 - \frac{x \cdot y}{\|x\| \|y\|}`, clipped to
  :math:`[0, 2]`. A zero vector has no direction; it is given cosine similarity 0,
  hence cost 1, to every point (itself included), so the cost stays finite.
- ``"sqeuclidean"``: :math:`\|x - y\|^2`.
- ``"euclidean"``: :math:`\|x - y\|`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from occmatch._arrays import backend_of, is_tensor

__all__ = ["COSTS", "LearnedCosineCost", "cosine_cost", "euclidean_cost", "sqeuclidean_cost"]

#: Norms below this are treated as zero by the cosine cost.
_TINY_NORM = 1e-12


def _unit_rows(x: Any) -> Any:
    if is_tensor(x):
        torch = sys.modules["torch"]
        norm = torch.linalg.vector_norm(x, dim=1, keepdim=True)
        return x / norm.clamp_min(_TINY_NORM)
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return x / np.maximum(norm, _TINY_NORM)


def _promote(x: Any, y: Any) -> tuple[Any, Any]:
    """Both inputs in their common float dtype, before any arithmetic on either."""
    if x.dtype == y.dtype:
        return x, y
    if is_tensor(x):
        dtype = sys.modules["torch"].promote_types(x.dtype, y.dtype)
        return x.to(dtype), y.to(dtype)
    dtype = np.result_type(x.dtype, y.dtype)
    return x.astype(dtype, copy=False), y.astype(dtype, copy=False)


def _clip(c: Any, lo: float, hi: float | None) -> Any:
    if is_tensor(c):
        return c.clamp(min=lo, max=hi)
    return np.clip(c, lo, hi)


def cosine_cost(x: Any, y: Any) -> Any:
    r"""Cosine cost matrix :math:`C_{ij} = 1 - \cos(x_i, y_j)`, clipped to [0, 2].

    Parameters
    ----------
    x : numpy.ndarray or torch.Tensor, shape (n, d)
    y : numpy.ndarray or torch.Tensor, shape (m, d)

    Returns
    -------
    C : same type as ``x``, shape (n, m)
        Entries in ``[0, 2]``. Rows or columns of zero vectors are exactly 1.

    Examples
    --------
    >>> import numpy as np
    >>> cosine_cost(np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[2.0, 0.0], [-1.0, 0.0]]))
    array([[0., 2.],
           [1., 1.]])
    """
    backend_of(x, y)
    x, y = _promote(x, y)
    c = 1.0 - _unit_rows(x) @ _unit_rows(y).T
    return _clip(c, 0.0, 2.0)


def sqeuclidean_cost(x: Any, y: Any) -> Any:
    r"""Squared Euclidean cost matrix :math:`C_{ij} = \|x_i - y_j\|^2`.

    Parameters
    ----------
    x : numpy.ndarray or torch.Tensor, shape (n, d)
    y : numpy.ndarray or torch.Tensor, shape (m, d)

    Returns
    -------
    C : same type as ``x``, shape (n, m)
        Nonnegative entries (rounding below zero is clipped).

    Examples
    --------
    >>> import numpy as np
    >>> sqeuclidean_cost(np.array([[0.0, 0.0]]), np.array([[3.0, 4.0], [0.0, 1.0]]))
    array([[25.,  1.]])
    """
    backend_of(x, y)
    if is_tensor(x):
        # Centring first keeps the expansion |x|^2 + |y|^2 - 2 x.y accurate for
        # data far from the origin (the error scales with |x - c|^2, not |x|^2).
        c = y.detach().mean(dim=0, keepdim=True)
        xc, yc = x - c, y - c
        xx = (xc * xc).sum(dim=1, keepdim=True)
        yy = (yc * yc).sum(dim=1, keepdim=True).T
        return _clip(xx + yy - 2.0 * (xc @ yc.T), 0.0, None)
    from scipy.spatial.distance import cdist

    # Coordinate differences: exactly 0 between identical points.
    return cdist(x, y, "sqeuclidean").astype(np.result_type(x.dtype, y.dtype), copy=False)


def euclidean_cost(x: Any, y: Any) -> Any:
    r"""Euclidean cost matrix :math:`C_{ij} = \|x_i - y_j\|`.

    Parameters
    ----------
    x : numpy.ndarray or torch.Tensor, shape (n, d)
    y : numpy.ndarray or torch.Tensor, shape (m, d)

    Returns
    -------
    C : same type as ``x``, shape (n, m)
        Nonnegative entries. With torch the gradient at a zero distance is 0
        (a subgradient), never NaN.

    Examples
    --------
    >>> import numpy as np
    >>> euclidean_cost(np.array([[0.0, 0.0]]), np.array([[3.0, 4.0]]))
    array([[5.]])
    """
    backend_of(x, y)
    if not is_tensor(x):
        from scipy.spatial.distance import cdist

        return cdist(x, y, "euclidean").astype(np.result_type(x.dtype, y.dtype), copy=False)
    torch = sys.modules["torch"]
    x, y = _promote(x, y)
    # Coordinate differences, not the |x|^2 + |y|^2 - 2 x.y expansion: the square
    # root of the expansion's rounding error (about 1e-8 of the data's scale) would
    # swamp small distances. The gradient at a zero distance is 0.
    return torch.cdist(x, y, p=2.0, compute_mode="donot_use_mm_for_euclid_dist")


COSTS: dict[str, Callable[[Any, Any], Any]] = {
    "cosine": cosine_cost,
    "sqeuclidean": sqeuclidean_cost,
    "euclidean": euclidean_cost,
}


class LearnedCosineCost:
    r"""Cosine cost between learned features, :math:`c_w(x, y) = 1 - \cos(f_w(x), f_w(y))`.

    This is the adversarial critic of Sinkhorn Imitation Learning (equation 9 of
    the paper): ``embedding`` is any ``torch.nn.Module`` mapping ``(n, d)`` samples
    to ``(n, k)`` features. Called on torch tensors it keeps autograd, so the
    gradient of a Sinkhorn distance computed with this cost flows to the
    embedding's parameters (through the cost, with the plan held fixed). Called on
    numpy arrays it runs the embedding without gradient and returns numpy.

    Parameters
    ----------
    embedding : torch.nn.Module
        The feature map :math:`f_w`.

    Examples
    --------
    >>> import torch
    >>> cost = LearnedCosineCost(torch.nn.Linear(3, 2))
    >>> cost(torch.zeros(4, 3), torch.ones(5, 3)).shape
    torch.Size([4, 5])
    """

    def __init__(self, embedding: Any) -> None:
        torch = _import_torch("LearnedCosineCost")
        if not isinstance(embedding, torch.nn.Module):
            raise TypeError(f"embedding must be a torch.nn.Module, got {type(embedding).__name__}")
        self.embedding = embedding

    def _param(self) -> Any:
        torch = sys.modules["torch"]
        for p in self.embedding.parameters():
            return p
        return torch.empty(0)

    def features(self, x: Any) -> Any:
        """Return the embedding of ``x``.

        Parameters
        ----------
        x : torch.Tensor, shape (n, d)

        Returns
        -------
        features : torch.Tensor, shape (n, k)
        """
        p = self._param()
        return self.embedding(x.to(device=p.device, dtype=p.dtype))

    def __call__(self, x: Any, y: Any) -> Any:
        """Return the cost matrix ``(n, m)`` between ``x`` (n, d) and ``y`` (m, d)."""
        torch = sys.modules["torch"]
        backend = backend_of(x, y)
        if backend == "numpy":
            with torch.no_grad():
                c = self(torch.as_tensor(x), torch.as_tensor(y))
            return c.detach().cpu().numpy().astype(np.result_type(x.dtype, y.dtype))
        return cosine_cost(self.features(x), self.features(y))

    def __repr__(self) -> str:
        return f"LearnedCosineCost({self.embedding!r})"


def _import_torch(what: str) -> Any:
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError(
            f"{what} needs torch; install it with `pip install occmatch[torch]`"
        ) from None
    return torch


def resolve_cost(cost: Any, name: str = "cost") -> Callable[[Any, Any], Any]:
    """Return the cost callable named or given by ``cost``.

    Raises
    ------
    ValueError
        An unknown cost name.
    TypeError
        Neither a string nor a callable.
    """
    if isinstance(cost, str):
        try:
            return COSTS[cost]
        except KeyError:
            raise ValueError(
                f"unknown {name} {cost!r}; choose one of {sorted(COSTS)} or pass a callable"
            ) from None
    if callable(cost):
        return cost
    raise TypeError(f"{name} must be a string or a callable (x, y) -> (n, m), got {cost!r}")


def cost_matrix(cost: Any, x: Any, y: Any, name: str = "cost") -> Any:
    """Evaluate ``cost`` on ``x`` (n, d) and ``y`` (m, d) and check its output.

    Returns
    -------
    C : same type as ``x``, shape (n, m)

    Raises
    ------
    ValueError
        The callable returned the wrong shape or non-finite entries.
    TypeError
        The callable returned another array type than its inputs.
    """
    fn = resolve_cost(cost, name)
    c = fn(x, y)
    if is_tensor(x) != is_tensor(c) or not hasattr(c, "shape"):
        want = "a torch tensor" if is_tensor(x) else "a numpy array"
        raise TypeError(f"{name} must return {want} for these inputs, got {type(c).__name__}")
    expected = (x.shape[0], y.shape[0])
    if tuple(c.shape) != expected:
        raise ValueError(
            f"{name} must return a matrix of shape {expected} for inputs of shapes "
            f"{tuple(x.shape)} and {tuple(y.shape)}, got shape {tuple(c.shape)}"
        )
    finite = (
        bool(sys.modules["torch"].isfinite(c.detach()).all())
        if is_tensor(c)
        else bool(np.isfinite(c).all())
    )
    if not finite:
        raise ValueError(f"{name} returned non-finite entries (NaN or inf)")
    return c
