"""Array backends and the sample adapter of the public API.

Samples given as numpy arrays, torch tensors, ``(observations, actions)`` pairs,
episodes or lists of episodes are read here into 2-D arrays, and results are
converted back to the input's array type. The checks of every other argument
(scalars, weights, cost matrices, pairs of sample sets) live in
:mod:`occmatch.validation`, which builds on this module. torch is never imported
by this module: a tensor is recognised by its type's module, and torch is looked
up in ``sys.modules`` only once a tensor has been seen.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from occmatch._typing import Array, Samples

__all__ = [
    "as_2d",
    "as_samples",
    "backend_of",
    "check_finite",
    "from_float64",
    "is_episode_like",
    "is_tensor",
    "read_only",
    "to_float64",
]


def is_tensor(x: Any) -> bool:
    """Return True when ``x`` is a ``torch.Tensor`` (without importing torch)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def backend_of(*arrays: Any) -> str:
    """Return ``"torch"`` or ``"numpy"`` for a group of arrays that must agree.

    Raises
    ------
    TypeError
        When torch tensors and numpy arrays are mixed.
    """
    kinds = {"torch" if is_tensor(x) else "numpy" for x in arrays if x is not None}
    if len(kinds) > 1:
        raise TypeError(
            "inputs mix numpy arrays and torch tensors; pass all of them as one type "
            "(for example torch.as_tensor(x) or tensor.detach().cpu().numpy())"
        )
    return kinds.pop() if kinds else "numpy"


def is_episode_like(x: Any) -> bool:
    """Return True when ``x`` can be one episode: an array, a tensor, an
    ``(observations, actions)`` tuple, a mapping or an object with both attributes."""
    return (
        isinstance(x, (np.ndarray, tuple, Mapping))
        or is_tensor(x)
        or (hasattr(x, "observations") and hasattr(x, "actions"))
    )


def _concat(parts: list, name: str) -> Any:
    backend_of(*parts)
    if is_tensor(parts[0]):
        torch = sys.modules["torch"]
        return torch.cat(parts, dim=1) if len(parts) == 2 else torch.cat(parts, dim=0)
    return np.concatenate(parts, axis=1) if len(parts) == 2 else np.concatenate(parts, axis=0)


def as_2d(x: Any, name: str) -> Any:
    """``x`` as a real floating 2-D array or tensor of shape (n, d).

    Integer and boolean inputs become float64 arrays (tensors: torch's default dtype);
    floating inputs keep their dtype.

    Raises
    ------
    TypeError
        Naming ``name``, for an input that is not numeric, or is complex.
    ValueError
        Naming ``name``, for an input that is not 2-D.
    """
    if is_tensor(x):
        arr = x
        if arr.dtype.is_complex:
            raise TypeError(f"{name} must hold real numbers, got a tensor of dtype {arr.dtype}")
        if not arr.dtype.is_floating_point:
            torch = sys.modules["torch"]
            arr = arr.to(torch.get_default_dtype())
    else:
        try:
            arr = np.asarray(x)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} could not be read as an array: {exc}") from None
        if arr.dtype == object or not (
            np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_
        ):
            raise TypeError(
                f"{name} must be a numeric array of shape (n_samples, n_features), "
                f"got dtype {arr.dtype}"
            )
        if np.issubdtype(arr.dtype, np.complexfloating):
            raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
        if not np.issubdtype(arr.dtype, np.floating):
            arr = arr.astype(np.float64)
    if arr.ndim == 1:
        raise ValueError(
            f"{name} must be 2-D (n_samples, n_features), got a 1-D array of shape "
            f"{tuple(arr.shape)}; use x[None, :] for one sample or x[:, None] for scalars"
        )
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be 2-D (n_samples, n_features), got shape {tuple(arr.shape)}"
        )
    return arr


def _pair_to_samples(obs: Any, act: Any, name: str) -> Any:
    obs = as_2d(_column_if_1d(obs), f"{name} observations")
    act = as_2d(_column_if_1d(act), f"{name} actions")
    backend_of(obs, act)
    n_obs, n_act = obs.shape[0], act.shape[0]
    if n_obs == n_act + 1:
        # Minari convention: observations hold the final next-observation too.
        obs = obs[:n_act]
    elif n_obs != n_act:
        raise ValueError(
            f"{name}: observations and actions must have the same number of rows "
            f"(or one more observation, Minari's convention), got {n_obs} and {n_act}"
        )
    if obs.dtype != act.dtype:
        if is_tensor(obs):
            act = act.to(obs.dtype)
        else:
            dtype = np.promote_types(obs.dtype, act.dtype)
            obs, act = obs.astype(dtype), act.astype(dtype)
    return _concat([obs, act], name)


def _column_if_1d(x: Any) -> Any:
    """One-dimensional observations or actions are one feature per step."""
    if not is_tensor(x) and not isinstance(x, np.ndarray):
        x = np.asarray(x)
    return x[:, None] if x.ndim == 1 else x


def _one_episode(x: Any, name: str) -> Any:
    if isinstance(x, tuple):
        if len(x) != 2:
            raise ValueError(
                f"{name}: a tuple is read as (observations, actions), got a tuple of {len(x)}"
            )
        return _pair_to_samples(x[0], x[1], name)
    if isinstance(x, Mapping):
        missing = {"observations", "actions"} - set(x)
        if missing:
            raise ValueError(
                f"{name}: a mapping needs the keys 'observations' and 'actions' "
                f"(Minari's field names); missing {sorted(missing)}"
            )
        return _pair_to_samples(x["observations"], x["actions"], name)
    if not isinstance(x, np.ndarray) and not is_tensor(x) and hasattr(x, "observations"):
        return _pair_to_samples(x.observations, x.actions, name)
    return as_2d(x, name)


def as_samples(x: Samples, name: str) -> Array:
    """Read one set of samples as a 2-D array ``(n_samples, n_features)``.

    Parameters
    ----------
    x : array_like, tensor, tuple, mapping, episode object or list of those
        - a numpy array or torch tensor of shape ``(n, d)``;
        - a tuple ``(observations, actions)``, concatenated feature-wise into
          ``[observation, action]`` rows; an observation array with one row more
          than the actions (Minari's convention) loses its final row;
        - a mapping with the keys ``"observations"`` and ``"actions"``, or an
          object with those attributes (a Minari ``EpisodeData``);
        - a list of any of these (episodes), pooled into one set.
    name : str
        The argument's name, used in error messages.

    Returns
    -------
    samples : numpy.ndarray or torch.Tensor, shape (n, d)
        Floating point samples of the input's array type (integers are cast to
        float64, or torch's default dtype). Not copied where no cast is needed.

    Raises
    ------
    ValueError
        Wrong number of dimensions, no samples, mismatched episode widths or
        non-finite values.
    TypeError
        Non-numeric data, or numpy and torch mixed.
    """
    if isinstance(x, list) and not x:
        raise ValueError(f"{name} holds no samples (an empty list)")
    if isinstance(x, list) and all(is_episode_like(e) for e in x):
        parts = [_one_episode(e, f"{name}[{i}]") for i, e in enumerate(x)]
        backend_of(*parts)
        widths = {p.shape[1] for p in parts}
        if len(widths) > 1:
            raise ValueError(f"{name}: episodes have different feature dimensions {sorted(widths)}")
        dtypes = {p.dtype for p in parts}
        if len(dtypes) > 1 and not is_tensor(parts[0]):
            dtype = np.result_type(*dtypes)
            parts = [p.astype(dtype) for p in parts]
        elif len(dtypes) > 1:
            parts = [p.to(parts[0].dtype) for p in parts]
        samples = _concat_rows(parts)
    else:
        samples = _one_episode(x, name)
    if samples.shape[0] == 0:
        raise ValueError(f"{name} holds no samples (shape {tuple(samples.shape)})")
    if samples.shape[1] == 0:
        raise ValueError(f"{name} has no features (shape {tuple(samples.shape)})")
    check_finite(samples, name)
    return samples


def _concat_rows(parts: list) -> Any:
    if len(parts) == 1:
        return parts[0]
    if is_tensor(parts[0]):
        return sys.modules["torch"].cat(parts, dim=0)
    return np.concatenate(parts, axis=0)


def check_finite(x: Any, name: str) -> None:
    """Raise ValueError naming ``name`` (and the count of bad entries) when ``x`` holds a
    NaN or an infinity; return None otherwise."""
    if is_tensor(x):
        torch = sys.modules["torch"]
        bad = ~torch.isfinite(x.detach())
        n_bad = int(bad.sum())
        if n_bad:
            row = int(bad.any(dim=1).nonzero()[0, 0])
            raise ValueError(
                f"{name} contains {n_bad} non-finite value(s) (NaN or inf), first in row {row}"
            )
    else:
        bad = ~np.isfinite(x)
        if bad.any():
            row = int(np.flatnonzero(bad.any(axis=1))[0])
            raise ValueError(
                f"{name} contains {int(bad.sum())} non-finite value(s) (NaN or inf), "
                f"first in row {row}"
            )


def to_float64(x: Any) -> np.ndarray:
    """Return a detached float64 numpy copy (or view) of an array or tensor."""
    if is_tensor(x):
        torch = sys.modules["torch"]
        if x.device.type == "cpu" and x.dtype in (torch.float64, torch.float32):
            # (numpy's cast of a CPU view: the same values, without torch's dispatch)
            return np.asarray(x.detach().numpy(), dtype=np.float64)
        return x.detach().to("cpu", dtype=torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


def from_float64(x: np.ndarray, like: Any) -> Any:
    """Return ``x`` with the array type, dtype and device of ``like``."""
    if is_tensor(like):
        torch = sys.modules["torch"]
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    dtype = like.dtype if hasattr(like, "dtype") else np.float64
    return np.asarray(x, dtype=dtype)


def read_only(x: np.ndarray) -> np.ndarray:
    """Mark ``x`` read-only, in place, and return it (the same array, any shape)."""
    x.setflags(write=False)
    return x
