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
from typing import TYPE_CHECKING, Any

import numpy as np

from occmatch._arrays import as_2d, backend_of, check_finite, is_tensor
from occmatch._typing import Array, ArrayLike, CostLike
from occmatch.validation import check_cost_matrix

if TYPE_CHECKING:
    import torch

__all__ = [
    "COSTS",
    "LearnedCosineCost",
    "cosine_cost",
    "cost_range",
    "euclidean_cost",
    "sqeuclidean_cost",
    "unit_rows",
]


def _points(x: Any, name: str) -> Any:
    """Read one argument of a cost function as a 2-D floating array or tensor.

    Arrays and tensors of a floating dtype pass unchanged; integer and boolean
    data become float64 (torch: the default dtype); lists and other array-likes
    are read with ``numpy.asarray``. Complex or non-numeric data raise TypeError;
    anything but 2-D, and NaN or inf entries, raise ValueError, naming ``name``.
    """
    x = as_2d(x, name)
    check_finite(x, name)
    return x


def _check_widths(x: Any, y: Any) -> None:
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"x and y must have the same feature dimension, got shapes "
            f"{tuple(x.shape)} and {tuple(y.shape)}"
        )


def _row_scale(x: Any) -> Any:
    """Largest absolute entry of each row as a column (n, 1); 1 for a row of zeros.

    Held constant under autograd: dividing a row by a positive constant changes
    neither its direction nor the gradient of anything computed from it.
    """
    if is_tensor(x):
        torch = sys.modules["torch"]
        s = x.detach().abs().amax(dim=1, keepdim=True)
        return torch.where(s > 0, s, torch.ones_like(s))
    s = np.abs(x).max(axis=1, keepdims=True)
    return np.where(s > 0, s, np.ones_like(s))


#: Squared row norms within which scaling rows first is unnecessary (far inside
#: float64's range, squares of entries included: see normalized_rows).
_SAFE_SQ_LO, _SAFE_SQ_HI = 1e-280, 1e280


def normalized_rows(x: Any) -> Any:
    """:func:`unit_rows` of an array or tensor already read and checked (2-D, floating,
    finite): rows scaled to unit norm, rows of zeros kept at zero, shape (n, d).

    Each row is divided by its largest absolute entry before its norm is taken,
    so that the norm neither overflows (entries above about 1e154 in float64,
    or 256 in float16) nor underflows (subnormal entries) for any finite input.
    """
    if x.shape[0] == 0 or x.shape[1] == 0:
        return x
    if not is_tensor(x) and x.dtype == np.float64:
        # Where no squared norm is near float64's limits (nor any entry's square, as
        # each is within a factor d of its row's), the rows' norms are exact to
        # rounding without the scaling: one pass for the norms, one for the quotient.
        # (A squared norm of 0 is a row of zeros only if no entry is nonzero: tiny
        # entries' squares underflow.)
        sq = np.einsum("ij,ij->i", x, x)
        zero = sq == 0.0
        safe = zero | ((sq > _SAFE_SQ_LO) & (sq < _SAFE_SQ_HI))
        if safe.all() and not (zero.any() and x[zero].any()):
            norm = np.sqrt(sq, out=sq)
            norm[zero] = 1.0
            return x / norm[:, None]
    x = x / _row_scale(x)
    # A nonzero scaled row has norm at least 1; a row of zeros keeps norm 0 and is
    # divided by 1 instead (a fixed floor such as 1e-12 would be 0 in float16).
    if is_tensor(x):
        torch = sys.modules["torch"]
        norm = torch.linalg.vector_norm(x, dim=1, keepdim=True)
        return x / torch.where(norm > 0, norm, torch.ones_like(norm))
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return x / np.where(norm > 0, norm, np.ones_like(norm))


def unit_rows(x: ArrayLike) -> Array:
    r"""Rows of ``x`` scaled to unit Euclidean norm; rows of zeros stay zero.

    The cosine cost is :math:`C = 1 - U V^\top` for the unit rows ``U`` of ``x`` and
    ``V`` of ``y``; code that needs the factors (a plan-weighted cosine without the
    ``(n, m)`` matrix, a learned critic's loss) takes them from here, computed the
    same way (each row divided by its largest absolute entry first, so no norm over-
    or underflows). Keeps autograd on torch tensors.

    Parameters
    ----------
    x : numpy.ndarray, torch.Tensor or array_like, shape (n, d)

    Returns
    -------
    same type as ``x``, shape (n, d)
        In ``x``'s floating dtype (integer and boolean data: float64).

    Examples
    --------
    >>> import numpy as np
    >>> unit_rows(np.array([[3.0, 4.0], [0.0, 0.0]]))
    array([[0.6, 0.8],
           [0. , 0. ]])
    """
    return normalized_rows(_points(x, "x"))


def _max_abs(x: Any) -> float:
    if is_tensor(x):
        return float(x.detach().abs().max()) if x.numel() else 0.0
    return float(np.abs(x).max()) if x.size else 0.0


def common_scale(x: Any, y: Any) -> float:
    """The scale that keeps distances of ``x`` and ``y`` in range: a float, the power of
    two within a factor 2 of their largest absolute entry (1 if all are 0).

    Dividing by a power of two is exact, so distances computed from the scaled
    data and multiplied back differ from the unscaled ones only where those
    would have overflowed or underflowed.
    """
    m = max(_max_abs(x), _max_abs(y))
    if m == 0.0 or not np.isfinite(m):
        return 1.0
    # 2**(e - 1) <= m < 2**e: the scaled entries lie in [-2, 2], and the scale
    # itself stays finite up to the largest float64.
    return float(np.ldexp(1.0, int(np.frexp(m)[1]) - 1))


def _inputs(x: Any, y: Any) -> tuple[Any, Any]:
    """The two arguments of a cost function, read and checked (see :func:`_points`)."""
    backend_of(x, y)
    x, y = _points(x, "x"), _points(y, "y")
    _check_widths(x, y)
    return x, y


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


def cosine_cost(x: ArrayLike, y: ArrayLike) -> Array:
    r"""Cosine cost matrix :math:`C_{ij} = 1 - \cos(x_i, y_j)`, clipped to [0, 2].

    Parameters
    ----------
    x : numpy.ndarray, torch.Tensor or array_like, shape (n, d)
    y : numpy.ndarray, torch.Tensor or array_like, shape (m, d)
        Of the same array type as ``x`` and the same feature dimension. Integer
        and boolean data are read as float64 (torch: the default dtype).

    Returns
    -------
    C : same type as ``x``, shape (n, m)
        Entries in ``[0, 2]``, in the promoted dtype of ``x`` and ``y``. Rows or
        columns of zero vectors are exactly 1. Correct for any finite input: each
        row is divided by its largest absolute entry before its norm is taken.

    Raises
    ------
    TypeError
        Complex or non-numeric data, or numpy and torch mixed.
    ValueError
        Data that is not 2-D or holds NaN or inf, or different feature dimensions.

    Examples
    --------
    >>> import numpy as np
    >>> cosine_cost(np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[2.0, 0.0], [-1.0, 0.0]]))
    array([[0., 2.],
           [1., 1.]])
    """
    x, y = _inputs(x, y)
    x, y = _promote(x, y)
    s = normalized_rows(x) @ normalized_rows(y).T
    if is_tensor(s):
        return _clip(1.0 - s, 0.0, 2.0)
    # In place: the (n, m) product is the only matrix allocated.
    np.subtract(1.0, s, out=s)
    return np.clip(s, 0.0, 2.0, out=s)


#: The width of the interval the cost's values lie in (a cost may declare it so; see
#: :func:`cost_range`).
cosine_cost.value_range = 2.0  # type: ignore[attr-defined]


def sqeuclidean_cost(x: ArrayLike, y: ArrayLike) -> Array:
    r"""Squared Euclidean cost matrix :math:`C_{ij} = \|x_i - y_j\|^2`.

    Parameters
    ----------
    x, y : arrays, shapes (n, d) and (m, d)
        As in :func:`cosine_cost`. On torch the expansion
        :math:`|x|^2 + |y|^2 - 2 x \cdot y` is taken about ``y``'s mean, accurate for
        data far from the origin; numpy takes coordinate differences.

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
    x, y = _inputs(x, y)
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


def euclidean_cost(x: ArrayLike, y: ArrayLike) -> Array:
    r"""Euclidean cost matrix :math:`C_{ij} = \|x_i - y_j\|`.

    Parameters
    ----------
    x, y : arrays, shapes (n, d) and (m, d)
        As in :func:`cosine_cost`. Any finite entries (near 1e200 or 1e-200 too): the
        distances are those of the data divided by a power of two near its largest
        entry, multiplied back.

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
    x, y = _inputs(x, y)
    # Distances of the data divided by a power of two near its largest entry,
    # multiplied back: exact where nothing overflows, and no square of a
    # coordinate difference over- or underflows (entries near 1e200 or 1e-200).
    s = common_scale(x, y)
    if not is_tensor(x):
        from scipy.spatial.distance import cdist

        d = cdist(x / s, y / s, "euclidean") * s
        return d.astype(np.result_type(x.dtype, y.dtype), copy=False)
    torch = sys.modules["torch"]
    x, y = _promote(x, y)
    dtype = x.dtype
    if dtype in (torch.float16, torch.bfloat16):
        # torch.cdist has no half-precision kernels on the CPU: float32, cast back.
        x, y = x.float(), y.float()
    # Coordinate differences, not the |x|^2 + |y|^2 - 2 x.y expansion: the square
    # root of the expansion's rounding error (about 1e-8 of the data's scale) would
    # swamp small distances. The gradient at a zero distance is 0.
    d = torch.cdist(x / s, y / s, p=2.0, compute_mode="donot_use_mm_for_euclid_dist") * s
    return d.to(dtype)


COSTS: dict[str, Callable[[ArrayLike, ArrayLike], Array]] = {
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

    #: The width of the interval the cost's values lie in (:func:`cost_range`).
    value_range: float = 2.0

    def __init__(self, embedding: torch.nn.Module) -> None:
        torch = _import_torch("LearnedCosineCost")
        if not isinstance(embedding, torch.nn.Module):
            raise TypeError(f"embedding must be a torch.nn.Module, got {type(embedding).__name__}")
        self.embedding = embedding

    def _param(self) -> Any:
        torch = sys.modules["torch"]
        for p in self.embedding.parameters():
            return p
        return torch.empty(0)

    def in_features(self) -> int | None:
        """The input width of the embedding's first ``torch.nn.Linear``, if it has one."""
        torch = sys.modules["torch"]
        for module in self.embedding.modules():
            if isinstance(module, torch.nn.Linear):
                return int(module.in_features)
        return None

    def features(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        """Return the embedding of ``x``.

        Parameters
        ----------
        x : torch.Tensor, shape (n, d)
        name : str, default "x"
            The argument's name, used in error messages.

        Returns
        -------
        features : torch.Tensor, shape (n, k)

        Raises
        ------
        ValueError
            ``x`` is not 2-D, its width ``d`` differs from the ``in_features`` of
            the embedding's first ``Linear`` layer, or the embedding rejects its
            shape.
        """
        x = _points(x, name)
        width = self.in_features()
        if width is not None and x.shape[1] != width:
            raise ValueError(
                f"{name} has shape {tuple(x.shape)}, but the embedding's first Linear "
                f"layer takes {width} features"
            )
        p = self._param()
        x = x.to(device=p.device, dtype=p.dtype)
        try:
            return self.embedding(x)
        except RuntimeError as exc:
            if "shape" not in str(exc) and "size" not in str(exc):
                raise
            raise ValueError(
                f"the embedding cannot take {name} of shape {tuple(x.shape)}: {exc}"
            ) from None

    def unit_features(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        """Return the embedding of ``x`` with rows scaled to unit norm (:func:`unit_rows`).

        The learned cost is ``1 - unit_features(x) @ unit_features(y).T``, clipped to
        ``[0, 2]``.

        Returns
        -------
        torch.Tensor, shape (n, k)
            Keeps autograd.
        """
        return normalized_rows(self.features(x, name))

    def __call__(self, x: ArrayLike, y: ArrayLike) -> Array:
        """Return the cost matrix ``(n, m)`` between ``x`` (n, d) and ``y`` (m, d).

        Numpy inputs (or array-likes) give a numpy matrix of their promoted
        floating dtype, computed without gradient; torch inputs give a tensor of
        the embedding's dtype and device that keeps autograd.
        """
        torch = sys.modules["torch"]
        backend = backend_of(x, y)
        x, y = _points(x, "x"), _points(y, "y")
        if backend == "numpy":
            with torch.no_grad():
                c = self(torch.as_tensor(x), torch.as_tensor(y))
            return c.detach().cpu().numpy().astype(np.result_type(x.dtype, y.dtype))
        return cosine_cost(self.features(x, "x"), self.features(y, "y"))

    def __repr__(self) -> str:
        return f"LearnedCosineCost({self.embedding!r})"


def _import_torch(what: str) -> Any:
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError(
            f'{what} needs torch; install it with `pip install -e ".[torch]"` in a '
            "checkout of the repository, or `pip install 'occmatch[torch]'` from a package index"
        ) from None
    return torch


def resolve_cost(cost: CostLike, name: str = "cost") -> Callable[[Array, Array], Array]:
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


def cost_range(cost: CostLike) -> float | None:
    """The width of the interval a cost's values lie in, where the cost declares it.

    A cost declares it by a ``value_range`` attribute: 2 for ``"cosine"`` and
    :class:`LearnedCosineCost` (values in [0, 2]); a user's callable may carry one too.
    The horizon variants use it to set the default absorbing cost, and the
    regularisation check of the debiased divergence to judge ``reg``.

    Returns
    -------
    float or None
        The declared width; None where the cost declares none (its range is then read
        from the cost matrices themselves).

    Raises
    ------
    ValueError, TypeError
        As :func:`resolve_cost`, for an unknown name or a non-callable.
    """
    value = getattr(resolve_cost(cost), "value_range", None)
    return None if value is None else float(value)


def cost_matrix(cost: CostLike, x: Array, y: Array, name: str = "cost") -> Array:
    """Evaluate ``cost`` on ``x`` (n, d) and ``y`` (m, d) and check its output.

    The output follows the dtype rule of
    :func:`occmatch.validation.check_cost_matrix`: a floating matrix keeps its
    dtype, an integer or boolean one is promoted to float64 (so that a distance
    computed from it is not truncated to an integer), and a complex, string or
    object one is refused.

    Returns
    -------
    C : same type as ``x``, shape (n, m)
        Of a floating dtype.

    Raises
    ------
    ValueError
        The callable returned the wrong shape or non-finite entries (for finite
        samples: the cost overflows at the samples' magnitude or dtype).
    TypeError
        The callable returned another array type than its inputs, or a complex
        or non-numeric matrix.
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
    checked = _is_floating(c)
    if checked and not _all_finite(c):
        raise ValueError(
            f"{name} returned non-finite entries (NaN or inf) in {c.dtype} for samples "
            f"whose largest magnitude is {_largest(x, y):.3g}: the cost overflows (or "
            "the callable is wrong); rescale the samples, use a wider dtype, or a "
            "bounded cost such as 'cosine'"
        )
    return check_cost_matrix(c, name, finite=checked)


def _is_floating(c: Any) -> bool:
    if is_tensor(c):
        return bool(c.dtype.is_floating_point)
    return bool(np.issubdtype(c.dtype, np.floating))


def _all_finite(c: Any) -> bool:
    if is_tensor(c):
        return bool(sys.modules["torch"].isfinite(c.detach()).all())
    return bool(np.isfinite(c).all())


def _largest(x: Any, y: Any) -> float:
    """The largest absolute entry of ``x`` and ``y`` (0 when both are empty)."""
    return max(_max_abs(x), _max_abs(y))
