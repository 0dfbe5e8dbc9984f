"""The validation gate of the public API: every check shared by several modules.

Each public function validates its arguments through these helpers, so that bad
input is rejected everywhere with the same messages, which name the argument and
show the offending shape or value (TypeError for a wrong kind of value,
ValueError for a wrong value). Reading samples into arrays (numpy or torch,
episodes and ``(observations, actions)`` pairs) is the job of
:mod:`occmatch._arrays`, the array-adapter module; this module builds on it and
holds the rules: scalars (``check_int``, ``check_tol``, ``check_reg``), vectors
and weights (``check_vector``, ``check_weights``), the lists of the batched API
(``check_sequence``), cost matrices (``check_cost_matrix``) and pairs of sample
sets (``check_pair``). Checks used by one module only stay in that module.
"""

from __future__ import annotations

import numbers
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from occmatch._arrays import as_samples, backend_of, is_tensor

__all__ = [
    "REG_MAX_RELATIVE_DEBIASED",
    "REG_MIN_RELATIVE",
    "check_bool",
    "check_confidence",
    "check_cost_matrix",
    "check_int",
    "check_memory",
    "check_pair",
    "check_progress",
    "check_reg",
    "check_reg_scale",
    "check_sample_weights",
    "check_sequence",
    "check_tol",
    "check_vector",
    "check_weights",
]


def check_int(x: Any, name: str, minimum: int) -> int:
    """Return ``x`` as an int of at least ``minimum``.

    Parameters
    ----------
    x : int or numpy integer
        The value to check; booleans are refused.
    name : str
        The argument's name, used in error messages.
    minimum : int
        The smallest accepted value.

    Returns
    -------
    int

    Raises
    ------
    TypeError
        If ``x`` is not an integer.
    ValueError
        If ``x < minimum``.
    """
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {x!r}")
    if x < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {x}")
    return int(x)


def check_confidence(confidence: Any) -> float:
    """The confidence level of an interval or a test, checked.

    Returns
    -------
    float
        ``confidence`` as a float in (0, 1).

    Raises
    ------
    TypeError
        Not a real number (a bool included).
    ValueError
        Outside (0, 1).
    """
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real):
        raise TypeError(f"confidence must be a number in (0, 1), got {confidence!r}")
    confidence = float(confidence)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return confidence


def check_tol(tol: Any, name: str = "tol") -> float:
    """Return a tolerance as a positive finite float.

    Raises
    ------
    TypeError
        If ``tol`` is not a real number (booleans are refused).
    ValueError
        If it is not positive and finite.
    """
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating)):
        raise TypeError(f"{name} must be a positive number, got {tol!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"{name} must be a positive finite number, got {tol}")
    return float(tol)


def check_reg(reg: Any, name: str = "reg") -> float:
    """Return ``reg`` as a positive finite float, or raise ValueError/TypeError."""
    if isinstance(reg, bool) or not isinstance(reg, numbers.Real):
        raise TypeError(f"{name} must be a positive real number, got {reg!r}")
    reg = float(reg)
    if not np.isfinite(reg) or reg <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {reg}")
    return reg


def check_vector(x: Any, n: int, name: str) -> np.ndarray:
    """Validate a finite numeric vector of length ``n`` (array, list or tensor).

    Returns
    -------
    numpy.ndarray of float64, shape (n,)

    Raises
    ------
    TypeError
        If ``x`` is not numeric.
    ValueError
        If its shape is not ``(n,)`` or it holds NaN or inf.
    """
    if is_tensor(x):
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric vector, got {type(x).__name__}") from None
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite values")
    return arr


def check_weights(w: Any, n: int, name: str) -> np.ndarray:
    """Validate sample weights and return them as a float64 numpy vector.

    Parameters
    ----------
    w : None or array_like, shape (n,)
        Nonnegative weights summing to 1 (to a relative 1e-6); None means uniform.
    n : int
        The number of samples the weights belong to.
    name : str
        The argument's name, used in error messages.

    Returns
    -------
    weights : numpy.ndarray of float64, shape (n,)
        The weights, renormalised to sum to exactly 1.
    """
    if w is None:
        return np.full(n, 1.0 / n)
    arr = check_vector(w, n, name)
    if (arr < 0).any():
        i = int(np.flatnonzero(arr < 0)[0])
        raise ValueError(f"{name} must be nonnegative, got {name}[{i}] = {arr[i]}")
    total = arr.sum()
    if not abs(total - 1.0) <= 1e-6:
        raise ValueError(f"{name} must sum to 1, got a sum of {total!r}")
    return arr / total


def check_sequence(xs: Any, name: str) -> Sequence:
    """Return ``xs`` as a non-empty list (for the batched API)."""
    if isinstance(xs, (np.ndarray, Mapping, str)) or is_tensor(xs) or not isinstance(xs, Sequence):
        raise TypeError(
            f"{name} must be a list with one sample set per pair, got {type(xs).__name__}"
        )
    if len(xs) == 0:
        raise ValueError(f"{name} is empty: give at least one pair")
    return list(xs)


def check_cost_matrix(C: Any, name: str, *, finite: bool = False) -> Any:
    """Validate a cost matrix and return it with a floating dtype.

    The dtype rule: floating costs keep their dtype; integer and boolean costs
    are promoted to float64 (so that results computed from them are real
    numbers, not truncated to integers); complex, string, object and other
    non-numeric costs are refused. Whatever the solver computes in, its results
    take the dtype of the returned matrix.

    Parameters
    ----------
    C : numpy.ndarray, torch.Tensor or array_like, shape (n, m)
        The cost matrix. Anything but an array or tensor is read with
        ``numpy.asarray``.
    name : str
        The argument's name, used in error messages.
    finite : bool, default False
        The caller has checked already that every entry is finite (a pass over
        the matrix it need not repeat).

    Returns
    -------
    numpy.ndarray or torch.Tensor, shape (n, m)
        ``C`` itself where its dtype is floating (not copied), otherwise a
        float64 copy of the same array type and device.

    Raises
    ------
    TypeError
        A complex, string, object or other non-numeric dtype, or data that numpy
        cannot read as an array.
    ValueError
        Not 2-D, empty, or holding NaN or inf.
    """
    if is_tensor(C):
        if C.dtype.is_complex:
            raise TypeError(f"{name} must hold real numbers, got a tensor of dtype {C.dtype}")
        if not C.dtype.is_floating_point:
            C = C.to(sys.modules["torch"].float64)
    else:
        if not isinstance(C, np.ndarray):
            try:
                C = np.asarray(C)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"{name} could not be read as an array: {exc}") from None
        if np.issubdtype(C.dtype, np.complexfloating):
            raise TypeError(f"{name} must hold real numbers, got dtype {C.dtype}")
        if C.dtype == np.bool_ or np.issubdtype(C.dtype, np.integer):
            C = C.astype(np.float64)
        elif not np.issubdtype(C.dtype, np.floating):
            raise TypeError(f"{name} must be a numeric matrix, got dtype {C.dtype}")
    if C.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix (n, m), got shape {tuple(C.shape)}")
    if C.shape[0] == 0 or C.shape[1] == 0:
        raise ValueError(f"{name} is empty (shape {tuple(C.shape)})")
    if finite:
        return C
    if is_tensor(C):
        finite = bool(sys.modules["torch"].isfinite(C.detach()).all())
    else:
        finite = bool(np.isfinite(C).all())
    if not finite:
        raise ValueError(f"{name} contains non-finite entries (NaN or inf)")
    return C


def check_pair(expert: Any, learner: Any) -> tuple[Any, Any]:
    """Read the expert and learner sample sets and check that they fit together.

    Returns
    -------
    x, y : arrays or tensors, shapes (n, d) and (m, d)
        As :func:`occmatch.as_samples` gives them; torch learner samples are cast
        to the expert's dtype.

    Raises
    ------
    ValueError
        Invalid samples, or different feature dimensions.
    TypeError
        Non-numeric data, or numpy and torch mixed.
    """
    x = as_samples(expert, "expert")
    y = as_samples(learner, "learner")
    backend_of(x, y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"expert and learner must have the same feature dimension, got shapes "
            f"{tuple(x.shape)} and {tuple(y.shape)}"
        )
    if is_tensor(x) and x.dtype != y.dtype:
        y = y.to(x.dtype)
    return x, y


def check_bool(x: Any, name: str, *, allow_none: bool = False) -> bool | None:
    """Return ``x`` as a bool; only ``bool`` and ``numpy.bool_`` are accepted.

    Parameters
    ----------
    x : bool or numpy.bool_ (or None where ``allow_none``)
        The value to check. Truthy stand-ins (a string such as ``'yes'``, an int,
        a one-element array) are refused, not read as True.
    name : str
        The argument's name, used in error messages.
    allow_none : bool, default False
        Also accept None (returned as None), for options whose documented
        default None means "decide automatically".

    Returns
    -------
    bool or None

    Raises
    ------
    TypeError
        For anything else (a string such as ``'yes'``, an int, or None unless
        ``allow_none``).
    """
    if x is None and allow_none:
        return None
    if not isinstance(x, (bool, np.bool_)):
        want = "a bool (True or False) or None" if allow_none else "a bool (True or False)"
        raise TypeError(f"{name} must be {want}, got {x!r}")
    return bool(x)


def check_sample_weights(w: Any, samples: Any, name: str) -> np.ndarray:
    """Validate the weights of a sample set, of the samples' array type.

    The rule for every metric function: weights are None, or of the samples'
    array type (a numpy array or array-like such as a list for numpy samples, a
    torch tensor for torch samples), of shape ``(n,)``, nonnegative, summing to 1.

    Returns
    -------
    weights : numpy.ndarray of float64, shape (n,)
        As :func:`check_weights` returns them.

    Raises
    ------
    TypeError
        Weights of another array type than the samples, or non-numeric weights.
    ValueError
        As :func:`check_weights`.
    """
    if w is not None and is_tensor(w) != is_tensor(samples):
        want = "a torch tensor" if is_tensor(samples) else "a numpy array (or a list)"
        raise TypeError(
            f"{name} must be {want}, like the samples it weights, got {type(w).__name__}"
        )
    return check_weights(w, samples.shape[0], name)


#: ``reg`` below this fraction of a cost's largest magnitude is below float64's
#: resolution of the cost (about 2.2e-16 of it): the plan is then undetermined
#: and Sinkhorn may run to ``max_iter`` without converging.
REG_MIN_RELATIVE = 1e-12
#: ``reg`` above this multiple of a cost's magnitude cancels the entropic terms of
#: the debiased divergence to rounding.
REG_MAX_RELATIVE_DEBIASED = 1e6
#: The smallest ``reg`` whose reciprocal float64 holds (the smallest normal number):
#: the kernel of a cost entry of 0 is ``exp(0 * (1 / reg))``.
_REG_TINY = float(np.finfo(np.float64).tiny)


def _largest_magnitude(C: Any) -> float:
    if is_tensor(C):
        return float(C.detach().abs().max())
    return float(max(C.max(), -C.min()))


def check_reg_scale(
    reg: float,
    costs: Sequence,
    *,
    debiased: bool = False,
    cost_range: float | None = None,
    name: str | None = None,
    magnitudes: Sequence[float] | None = None,
) -> None:
    """Check that ``reg`` fits the magnitude of the cost matrices it regularises.

    Parameters
    ----------
    reg : float
        A regularisation already checked by :func:`check_reg`.
    costs : sequence of arrays or tensors, shapes (n_k, m_k)
        Finite cost matrices (checked by :func:`check_cost_matrix`).
    debiased : bool, default False
        Also refuse a ``reg`` above ``REG_MAX_RELATIVE_DEBIASED`` times the costs'
        magnitude, where the debiased divergence is lost to rounding.
    cost_range : float or None, default None
        The width of the range that the cost function's values lie in, where it
        is known (2 for cosine costs). The debiased bound measures ``reg`` against
        the larger of it and the costs' largest magnitude: a cosine cost is
        computed as ``1 - cos`` and so rounds relative to 1, not to its entries
        (a point's cost with itself is 0 or about 2.2e-16), and the divergence's
        rounding is relative to the same range. None: the costs' largest
        magnitude alone.
    name : str or None, default None
        The costs' argument name for the messages: the matrix's name for one
        cost, the sequence's name for several (the message then names the entry
        of the largest magnitude, ``name[k]``). None says "a cost".
    magnitudes : sequence of float, optional
        The costs' largest magnitudes where the caller has them already (one per
        cost, in order); None computes them.

    Raises
    ------
    ValueError
        ``reg`` below the smallest normal float64 (its reciprocal overflows), or
        below ``REG_MIN_RELATIVE`` times the costs' largest magnitude (or, with
        ``debiased``, above the upper bound), naming ``reg``, the cost and the
        magnitude. A cost matrix of zeros accepts any normal ``reg``.
    """
    if reg < _REG_TINY:
        raise ValueError(
            f"reg={reg:g} is too small: below the smallest normal float64 "
            f"({_REG_TINY:.3g}) its reciprocal overflows; raise reg"
        )
    if magnitudes is None:
        magnitudes = [_largest_magnitude(C) for C in costs]
    k = int(np.argmax(magnitudes))
    largest = magnitudes[k]
    if name is None:
        what = "a cost"
    elif len(magnitudes) == 1:
        what = f"{name}, a cost"
    else:
        what = f"{name}[{k}], a cost"
    if largest == 0.0:
        return
    if reg < REG_MIN_RELATIVE * largest:
        raise ValueError(
            f"reg={reg:g} is too small for {what} of largest magnitude {largest:.3g}: "
            f"float64 resolves such a cost only to about {largest * 2.2e-16:.2g}, so the "
            f"entropic plan is undetermined below reg={REG_MIN_RELATIVE * largest:.3g}; "
            "raise reg (or rescale the cost), or use wasserstein_distance for the "
            "reg -> 0 limit"
        )
    scale = largest if cost_range is None else max(largest, float(cost_range))
    if debiased and reg > REG_MAX_RELATIVE_DEBIASED * scale:
        of = (
            f"largest magnitude {largest:.3g}"
            if scale == largest
            else f"range {scale:.3g} (largest magnitude {largest:.3g})"
        )
        raise ValueError(
            f"reg={reg:g} is too large for {what} of {of}: "
            "the entropic terms of the debiased divergence cancel to rounding above "
            f"reg={REG_MAX_RELATIVE_DEBIASED * scale:.3g} (where the divergence is "
            "close to its reg -> inf limit, an MMD with kernel -C: use mmd); lower reg"
        )


#: Units of a memory size given as a string (decimal and binary prefixes).
_MEMORY_UNITS = {
    "": 1,
    "b": 1,
    "kb": 10**3,
    "mb": 10**6,
    "gb": 10**9,
    "tb": 10**12,
    "kib": 2**10,
    "mib": 2**20,
    "gib": 2**30,
    "tib": 2**40,
}


def check_memory(memory: Any, name: str = "memory") -> int | None:
    """Read a memory budget: None, a positive number of bytes, or a string such as "1GB".

    Strings are a number followed by an optional unit, case-insensitive: B, kB, MB,
    GB, TB (powers of 1000) or KiB, MiB, GiB, TiB (powers of 1024), as in ``"512MB"``,
    ``"1.5 GiB"`` or ``"2e9"``.

    Returns
    -------
    int or None
        The budget in bytes (rounded down), or None for None.

    Raises
    ------
    TypeError
        A value that is neither None, a real number nor a string (bools included).
    ValueError
        A string that does not parse, an unknown unit, or a budget that is not a
        finite number of at least one byte.
    """
    if memory is None:
        return None
    if isinstance(memory, (bool, np.bool_)) or not isinstance(memory, (numbers.Real, str)):
        raise TypeError(
            f"{name} must be None, a number of bytes or a string such as '1GB', got {memory!r}"
        )
    if isinstance(memory, str):
        text = memory.strip().lower().replace(" ", "")
        i = len(text)
        while i > 0 and text[i - 1].isalpha():
            i -= 1
        number, unit = text[:i], text[i:]
        if unit not in _MEMORY_UNITS:
            raise ValueError(
                f"{name}={memory!r}: unknown unit {unit!r}; use B, kB, MB, GB, TB, KiB, "
                "MiB, GiB or TiB"
            )
        try:
            value = float(number) * _MEMORY_UNITS[unit]
        except ValueError:
            raise ValueError(
                f"{name}={memory!r} is not a memory size; give bytes or a string such as "
                "'1GB' or '512MiB'"
            ) from None
    else:
        value = float(memory)
    if not np.isfinite(value) or value < 1:
        raise ValueError(f"{name} must be a finite size of at least 1 byte, got {memory!r}")
    return int(value)


def check_progress(progress: Any, name: str = "progress") -> Any:
    """Read a progress option: a bool, or a callable receiving progress reports.

    Raises
    ------
    TypeError
        Anything else (truthy stand-ins such as ``'yes'`` or 1 included).
    """
    if isinstance(progress, (bool, np.bool_)):
        return bool(progress)
    if callable(progress):
        return progress
    raise TypeError(f"{name} must be a bool or a callable taking a report, got {progress!r}")
