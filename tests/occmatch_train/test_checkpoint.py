import csv
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from occmatch_train.algos.expert import ExpertConfig, train_expert
from occmatch_train.checkpoint import load_checkpoint, save_checkpoint
from occmatch_train.cli import make_config


class _Evil:
    def __reduce__(self):
        return (os.getcwd, ())


def test_round_trip_and_atomic_failure(tmp_path):
    path = tmp_path / "ck.pt"
    payload = {"w": torch.arange(3.0), "n": 3, "s": "x", "nested": {"l": [1, 2.5, None]}}
    save_checkpoint(path, payload)
    back = load_checkpoint(path)
    assert torch.equal(back["w"], payload["w"]) and back["nested"] == payload["nested"]
    # a failing write leaves the previous file intact and no temporary file behind
    with pytest.raises(Exception):  # noqa: B017 - pickling a lambda fails inside torch.save
        save_checkpoint(path, {"bad": lambda: 0})
    assert torch.equal(load_checkpoint(path)["w"], payload["w"])
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]


def test_load_rejects_corrupt_and_unsafe_files(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    save_checkpoint(corrupt, {"w": torch.zeros(100)})
    corrupt.write_bytes(corrupt.read_bytes()[:50])
    with pytest.raises(ValueError, match="corrupt"):
        load_checkpoint(corrupt)
    evil = tmp_path / "evil.pt"
    with evil.open("wb") as f:
        pickle.dump({"x": _Evil()}, f, protocol=2)
    with pytest.raises(ValueError, match="unsafe"):
        load_checkpoint(evil)
    listing = tmp_path / "list.pt"
    torch.save([1, 2], listing)
    with pytest.raises(ValueError, match="dict"):
        load_checkpoint(listing)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(TypeError, match="payload"):
        save_checkpoint(tmp_path / "x.pt", [1])


def _cfg(run_dir, iterations, **kw):
    kw.setdefault("snapshot_every", 1)
    return make_config(
        ExpertConfig,
        env_id="Hopper-v5",
        iterations=iterations,
        steps_per_iteration=300,
        num_envs=2,
        hidden_sizes=(16, 16),
        vf_iters=5,
        run_dir=str(run_dir),
        progress=False,
        eval_episodes=0,
        **kw,
    )


def _rows(run_dir):
    with (Path(run_dir) / "progress.csv").open() as f:
        return list(csv.DictReader(f))


def _assert_same_state(a, b):
    ca, cb = load_checkpoint(Path(a) / "checkpoint.pt"), load_checkpoint(Path(b) / "checkpoint.pt")
    assert ca["iteration"] == cb["iteration"] and ca["env_steps"] == cb["env_steps"]
    for key in ("policy", "value"):
        for name in ca[key]:
            assert torch.equal(ca[key][name], cb[key][name]), (key, name)
    assert torch.equal(ca["normalizer"]["mean"], cb["normalizer"]["mean"])
    assert ca["normalizer"]["count"] == cb["normalizer"]["count"]
    assert torch.equal(ca["torch_rng"], cb["torch_rng"])
    ra, rb = _rows(a), _rows(b)
    assert [r["iteration"] for r in ra] == [r["iteration"] for r in rb]
    for x, y in zip(ra, rb, strict=True):
        for col in ("env_steps", "episodes", "return_mean", "kl", "value_loss"):
            assert x[col] == y[col]


@pytest.mark.parametrize("vf_method", ["lbfgs", "adam"])
def test_resume_after_simulated_kill_reproduces_uninterrupted_run(tmp_path, vf_method):
    full, cut = tmp_path / "full", tmp_path / "cut"
    train_expert(_cfg(full, 3, vf_method=vf_method))
    train_expert(_cfg(cut, 2, vf_method=vf_method))
    # a kill in iteration 2: a half-written CSV row and a stray temporary checkpoint
    with (cut / "progress.csv").open("a") as f:
        f.write("2,123")
    (cut / ".checkpoint.pt.abc.tmp").write_bytes(b"partial")
    out = train_expert(_cfg(cut, 3, vf_method=vf_method, resume=True))
    assert out["iteration"] == 2
    _assert_same_state(full, cut)
    assert sorted(p.name for p in (cut / "snapshots").iterdir()) == [
        "iter_00000.pt",
        "iter_00001.pt",
        "iter_00002.pt",
    ]


def test_resume_refuses_a_different_config(tmp_path):
    train_expert(_cfg(tmp_path, 1))
    with pytest.raises(ValueError, match="max_kl"):
        train_expert(_cfg(tmp_path, 2, resume=True, max_kl=0.5))
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        train_expert(_cfg(tmp_path, 2))


@pytest.mark.slow
def test_resume_after_real_sigkill(tmp_path):
    killed, ref = tmp_path / "killed", tmp_path / "ref"
    args = [
        sys.executable, "-m", "occmatch_train", "expert", "--env", "Hopper-v5",
        "--iterations", "500", "--steps-per-iteration", "300", "--num-envs", "2",
        "--hidden-sizes", "16", "16", "--vf-iters", "5", "--eval-episodes", "0",
        "--no-progress", "--run-dir", str(killed),
    ]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if (killed / "progress.csv").exists() and len(_rows(killed)) >= 4:
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # the CSV row of iteration k is written before checkpoint k, so a fourth row means
    # checkpoint 2 exists; the kill may have hit any later point
    last = int(load_checkpoint(killed / "checkpoint.pt")["iteration"])
    assert last >= 2
    train_expert(_cfg(killed, last + 2, resume=True, snapshot_every=10))
    train_expert(_cfg(ref, last + 2, snapshot_every=10))
    _assert_same_state(ref, killed)
    assert int(_rows(killed)[-1]["iteration"]) == last + 1
    assert np.isfinite(float(_rows(killed)[-1]["return_mean"]))
