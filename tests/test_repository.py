"""The repository keeps what its sweeps produce: no ignore rule drops a sweep's runs."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = sorted((ROOT / "docs" / "reproduction").glob("*.toml"))


def _ignored(path: str) -> bool:
    out = subprocess.run(
        ["git", "check-ignore", "--no-index", "-q", path], cwd=ROOT, capture_output=True
    )
    assert out.returncode in (0, 1), out.stderr.decode()
    return out.returncode == 0


def test_the_documented_sweeps_are_found():
    assert {"fair", "three-envs", "reward-cross"} <= {p.stem for p in SWEEPS}


@pytest.mark.parametrize("sweep", SWEEPS, ids=lambda p: p.stem)
def test_a_sweeps_run_directories_are_not_ignored(sweep):
    # a sweep file's trials go to docs/reproduction/<its name>/runs/<trial>/ (a trial
    # name that is no link: some committed trials are links to an earlier sweep's)
    for name in ("config.json", "evaluation.json", "policy.pt", "checkpoint.pt"):
        path = f"docs/reproduction/{sweep.stem}/runs/a-trial-of-the-sweep/{name}"
        assert not _ignored(path), path


def test_scratch_run_directories_elsewhere_stay_ignored():
    assert _ignored("runs/sil-Hopper-v5-traj4-seed100/config.json")
    assert _ignored("docs/runs/x/config.json")
    assert _ignored("docs/reproduction/fair/runs/x/.lock")
