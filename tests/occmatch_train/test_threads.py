"""limit_threads: torch's and the BLAS pools' sizes, and its refusals."""

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

from occmatch_train.threads import limit_threads


def _blas_threads() -> list[int]:
    np.ones((2, 2)) @ np.ones((2, 2))  # (numpy's BLAS is loaded with numpy)
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]


def test_one_thread_in_every_pool_and_restored():
    before_torch, before_blas = torch.get_num_threads(), _blas_threads()
    assert before_blas, "numpy should be linked to a BLAS that threadpoolctl sees"
    limiter = limit_threads(1)
    try:
        assert torch.get_num_threads() == 1
        assert _blas_threads() == [1] * len(before_blas)
    finally:
        limiter.restore_original_limits()
        torch.set_num_threads(before_torch)
    assert _blas_threads() == before_blas


@pytest.mark.parametrize("bad", [0, -1, 1.0, True, "1", None])
def test_refuses_what_is_not_a_positive_integer(bad):
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        limit_threads(bad)
