"""Type aliases of the public signatures (package-internal).

The public functions of occmatch take numpy arrays or torch tensors and return the
input's array type; their signatures name these aliases instead of ``Any``:

- :data:`Array`: a numpy array or a torch tensor, what a result "of the input's
  array type" is;
- :data:`ArrayLike`: an :data:`Array` or anything ``numpy.asarray`` reads (nested
  sequences of numbers, scalars);
- :data:`Scalar`: a 0-d result, a numpy floating scalar or a 0-d torch tensor;
- :data:`Episode` and :data:`Samples`: one episode, and what
  :func:`occmatch.as_samples` reads (an episode or a list of episodes);
- :data:`CostLike` and :data:`KernelLike`: a built-in name or a callable
  ``(x, y) -> (n, m)`` matrix;
- :data:`Weights`, :data:`Terminated`, :data:`Seed` and :data:`ProgressOption`:
  the optional sample weights, termination flags, seeds and progress reports.

torch is optional: it is named here only as the string ``"torch.Tensor"`` (a forward
reference, resolved by type checkers through the ``TYPE_CHECKING`` import), so
importing this module, and ``import occmatch``, never imports torch. The aliases
are for readers and type checkers; no function checks its arguments against them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Protocol, TypeAlias, Union

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import torch

    from occmatch._progress import Progress

__all__ = [
    "Array",
    "ArrayLike",
    "CostLike",
    "Episode",
    "EpisodeData",
    "KernelLike",
    "ProgressOption",
    "Samples",
    "Scalar",
    "Seed",
    "Terminated",
    "Weights",
]

# Array, ArrayLike and Scalar use typing.Union rather than ``|``: their string member,
# "torch.Tensor", cannot be joined with ``|`` at run time.

Array: TypeAlias = Union[np.ndarray, "torch.Tensor"]
"""A numpy array or a torch tensor; a result "of the input's array type"."""

ArrayLike: TypeAlias = Union["torch.Tensor", npt.ArrayLike]
"""An :data:`Array`, or anything ``numpy.asarray`` reads (nested sequences, scalars)."""

Scalar: TypeAlias = Union[np.floating, "torch.Tensor"]
"""A 0-d result of the input's array type: a numpy floating scalar or a 0-d tensor."""


class EpisodeData(Protocol):
    """An object with ``observations`` and ``actions`` (such as Minari's ``EpisodeData``)."""

    @property
    def observations(self) -> ArrayLike: ...

    @property
    def actions(self) -> ArrayLike: ...


Episode: TypeAlias = ArrayLike | tuple[ArrayLike, ArrayLike] | Mapping[str, ArrayLike] | EpisodeData
"""One episode: an array ``(n, d)``, an ``(observations, actions)`` pair, a mapping with
those keys or an object with those attributes."""

Samples: TypeAlias = Episode | Sequence[Episode]
"""One sample set, as :func:`occmatch.as_samples` reads it: an episode or a list of
episodes (pooled)."""

CostLike: TypeAlias = str | Callable[[Array, Array], Array]
"""A built-in cost name (``"cosine"``, ``"sqeuclidean"``, ``"euclidean"``) or a callable
``cost(x, y) -> (n, m)``, such as :class:`occmatch.LearnedCosineCost`."""

KernelLike: TypeAlias = str | Callable[[Array, Array], Array]
"""A built-in kernel name (``"rbf"``, ``"laplacian"``) or a callable ``k(x, y) -> (n, m)``."""

Weights: TypeAlias = ArrayLike | None
"""Sample weights ``(n,)`` (nonnegative, summing to 1), or None for uniform."""

Terminated: TypeAlias = bool | Sequence[bool] | npt.ArrayLike | None
"""Whether each episode terminated: a bool, one flag per episode, or None (read from the
episodes' ``terminations``)."""

Seed: TypeAlias = int | np.random.Generator
"""A nonnegative integer seed or a ``numpy.random.Generator``."""

ProgressOption: TypeAlias = bool | Callable[["Progress"], object]
"""Progress reports: a bool (True: lines on ``sys.stderr``) or a callable receiving each
:class:`occmatch.bounded.Progress`."""
