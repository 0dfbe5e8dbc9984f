"""Shared test configuration: hypothesis profiles, and the array backends every
array test runs over.

Hypothesis profiles, chosen with the environment variable ``HYPOTHESIS_PROFILE``:

- ``dev`` (the default): few examples per property, for the edit-and-test loop;
- ``ci``: more examples, derandomized (each run tries the same examples, so a
  failure is reproducible and no run fails by chance), and failures print the
  ``@reproduce_failure`` blob.

Tests that need their own example count or seed state it with ``@settings``;
everything they leave unset comes from the profile.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import settings

# No deadlines in either profile: test timings vary too much from run to run to judge.
settings.register_profile("dev", max_examples=10, deadline=None)
settings.register_profile("ci", max_examples=100, deadline=None, derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Under pytest-xdist (-n N) the workers share the cores: one BLAS and one torch
    # thread each. Two workers with two spinning BLAS threads each made small solves
    # 40 times slower (0.28 s alone, 11.9 s under -n 2 on two cores).
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    torch.set_num_threads(1)


@dataclass(frozen=True)
class Backend:
    """Converts numpy test data to one array backend and results back to numpy."""

    name: str

    def __call__(self, x: Any, dtype: Any = None) -> Any:
        """Return ``x`` (a numpy array) as this backend's array, float64 unless told."""
        x = np.asarray(x, dtype=np.float64 if dtype is None else dtype)
        if self.name == "torch":
            return torch.from_numpy(x.copy())
        return x

    def is_native(self, x: Any) -> bool:
        """Whether ``x`` has this backend's array type (a scalar result included)."""
        if self.name == "torch":
            return isinstance(x, torch.Tensor)
        return isinstance(x, (np.ndarray, np.generic))

    @staticmethod
    def numpy(x: Any) -> np.ndarray:
        """Return a float64 numpy copy of an array, tensor or scalar."""
        if isinstance(x, torch.Tensor):
            return x.detach().cpu().to(torch.float64).numpy()
        return np.asarray(x, dtype=np.float64)


BACKENDS = (Backend("numpy"), Backend("torch"))


@pytest.fixture(params=BACKENDS, ids=lambda b: b.name, scope="session")
def backend(request: pytest.FixtureRequest) -> Backend:
    """Each array backend in turn (session-scoped, so hypothesis tests may use it)."""
    return request.param
