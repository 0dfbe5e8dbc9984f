"""The prepared GPU check says why it runs nothing on a machine without a CUDA device."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.py"


@pytest.mark.skipif(
    torch.cuda.is_available(),
    reason="a CUDA device is present: the check itself runs (python benchmarks/gpu_check.py)",
)
def test_without_a_gpu_the_check_exits_2_naming_the_reason_and_runs_nothing():
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--sizes", "1000"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "nothing run" in out.stderr and "CUDA" in out.stderr
    assert out.stdout == ""
