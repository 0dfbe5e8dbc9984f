import csv
import functools
import json
import math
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

from occmatch_train.algos.train_expert import train_expert
from occmatch_train.checkpoint import (
    atomic_write_bytes,
    load_checkpoint,
    load_state_dict_checked,
    parse_config,
    remove_stale_temporaries,
    require_keys,
    require_number,
    restore_rng,
    save_checkpoint,
)
from occmatch_train.cli import make_config
from occmatch_train.config import ExpertConfig
from occmatch_train.envs import RunningNormalizer
from occmatch_train.expert_files import load_expert
from occmatch_train.policies import GaussianPolicy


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


def test_a_full_disk_is_one_error_naming_the_target_file(tmp_path, monkeypatch):
    # before: a bare OSError (from atomic_write_bytes) or torch's "unexpected pos 87680
    # vs 87568" RuntimeError (from save_checkpoint, torch writing into the file itself)
    import errno

    from occmatch_train.checkpoint import WriteError

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    for write, path in (
        (lambda p: save_checkpoint(p, {"w": torch.arange(3.0)}), tmp_path / "checkpoint.pt"),
        (lambda p: atomic_write_bytes(p, b"{}"), tmp_path / "config.json"),
    ):
        with pytest.raises(WriteError) as e:
            write(path)
        assert isinstance(e.value, OSError) and isinstance(e.value, ValueError)
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
        assert str(e.value) == (
            f"cannot write {str(path)!r}: No space left on device (the disk is full)"
        )
        assert list(tmp_path.iterdir()) == []  # no temporary file left
    assert pickle.loads(pickle.dumps(e.value)).message == e.value.message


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


@pytest.mark.slow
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
    with pytest.raises(ValueError, match="already holds a run"):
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


# --- checkpoints that do not fit the code reading them ------------------------------


def _expert_payload(obs_dim=3, act_dim=2, hidden=(4, 4)):
    torch.manual_seed(0)
    policy = GaussianPolicy(obs_dim, act_dim, hidden)
    return {
        "format": "occmatch_train.expert/1",
        "env_id": "Hopper-v5",
        "hidden_sizes": list(hidden),
        "policy": policy.state_dict(),
        "normalizer": RunningNormalizer(obs_dim).state_dict(),
    }


def test_text_empty_and_directory_checkpoints(tmp_path):
    # before: a text file raised KeyError: 101 from torch's legacy unpickler, an empty
    # file "corrupt or unsafe: " with no reason, a directory "does not exist"
    text = tmp_path / "checkpoint.pt"
    text.write_text("hello, this is not a checkpoint\n")
    with pytest.raises(ValueError, match="corrupt or unsafe") as info:
        load_checkpoint(text)
    assert str(text) in str(info.value)
    text.write_bytes(b"")
    with pytest.raises(ValueError, match="the file is empty"):
        load_checkpoint(text)
    with pytest.raises(ValueError, match="is a directory"):
        load_checkpoint(tmp_path)


def test_require_keys_names_the_file_and_the_missing_keys(tmp_path):
    # before: the resume code's state["config"] / state["policy"] raised a bare KeyError
    path = save_checkpoint(tmp_path / "checkpoint.pt", {"iteration": 3, "value": {}})
    state = load_checkpoint(path)
    with pytest.raises(ValueError, match=r"lacks keys \['config', 'policy'\]") as info:
        require_keys(state, ["iteration", "policy", "config"], path)
    assert str(path) in str(info.value)
    require_keys(state, ["iteration"], path)
    with pytest.raises(ValueError, match=r"normalizer must be a dict, got list"):
        require_keys([1], ["mean"], path, "normalizer")
    with pytest.raises(ValueError, match=r"normalizer lacks keys \['var'\]"):
        require_keys({"mean": 0}, ["mean", "var"], path, "normalizer")


@pytest.mark.parametrize("key", ["policy", "normalizer", "hidden_sizes", "env_id"])
def test_expert_file_missing_a_key(tmp_path, key):
    payload = _expert_payload()
    del payload[key]
    path = save_checkpoint(tmp_path / "policy.pt", payload)
    with pytest.raises(ValueError, match=rf"lacks keys \['{key}'\]") as info:
        load_expert(path)
    assert str(path) in str(info.value)


def test_state_dict_of_the_wrong_shape_names_file_and_parameter(tmp_path):
    # before: torch's RuntimeError "Error(s) in loading state_dict ... size mismatch"
    path = tmp_path / "checkpoint.pt"
    policy = GaussianPolicy(3, 2, (4, 4))
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    sd = GaussianPolicy(3, 2, (5, 4)).state_dict()
    with pytest.raises(ValueError, match=r"parameter 'mean_net\.0\.weight' has shape") as info:
        load_state_dict_checked(policy, sd, "policy", path)
    assert str(path) in str(info.value) and "policy" in str(info.value)
    assert "[5, 3]" in str(info.value) and "[4, 3]" in str(info.value)
    assert all(torch.equal(before[k], v) for k, v in policy.state_dict().items())
    with pytest.raises(ValueError, match=r"lacks parameters \['log_std'\]"):
        load_state_dict_checked(policy, {k: v for k, v in sd.items() if k != "log_std"},
                                "policy", path)  # fmt: skip
    with pytest.raises(ValueError, match=r"unexpected parameters \['extra'\]"):
        load_state_dict_checked(policy, {**before, "extra": torch.zeros(1)}, "policy", path)
    with pytest.raises(ValueError, match=r"'log_std' must be a tensor, got list"):
        load_state_dict_checked(policy, {**before, "log_std": [0.0, 0.0]}, "policy", path)
    with pytest.raises(ValueError, match="policy must be a dict"):
        load_state_dict_checked(policy, [1, 2], "policy", path)
    load_state_dict_checked(policy, before, "policy", path)
    # an expert file whose output layer does not fit its hidden sizes
    payload = _expert_payload()
    payload["policy"]["mean_net.4.weight"] = torch.zeros(2, 5)
    bad = save_checkpoint(tmp_path / "policy.pt", payload)
    with pytest.raises(ValueError, match=r"'mean_net\.4\.weight' has shape \[2, 5\]") as info:
        load_expert(bad)
    assert str(bad) in str(info.value) and "hidden_sizes [4, 4]" in str(info.value)
    payload = _expert_payload()
    payload["hidden_sizes"] = "4 4"
    with pytest.raises(ValueError, match="hidden_sizes must be a list of positive ints"):
        load_expert(save_checkpoint(tmp_path / "p2.pt", payload))


def test_optimizer_and_other_states_that_do_not_fit(tmp_path):
    path = tmp_path / "checkpoint.pt"

    def adam(n_in):
        net = torch.nn.Linear(n_in, 2)
        opt = torch.optim.Adam(net.parameters())
        net(torch.ones(1, n_in)).sum().backward()
        opt.step()
        return opt

    # before: Adam loaded moments of the wrong shape and failed inside its next step
    with pytest.raises(ValueError, match=r"value_optimizer: 'exp_avg' of parameter 0"):
        load_state_dict_checked(adam(3), adam(4).state_dict(), "value_optimizer", path)
    load_state_dict_checked(adam(3), adam(3).state_dict(), "value_optimizer", path)
    two_groups = torch.optim.Adam([{"params": [torch.zeros(1)]}, {"params": [torch.zeros(1)]}])
    with pytest.raises(ValueError, match="has 1 parameter groups, the optimiser has 2"):
        load_state_dict_checked(two_groups, adam(3).state_dict(), "value_optimizer", path)
    # objects that are not modules: their own errors get the file and the key in front
    # (before: "could not convert string to float: 'x'" without either)
    state = {**RunningNormalizer(3).state_dict(), "count": "x"}
    with pytest.raises(ValueError, match="could not convert") as info:
        load_state_dict_checked(RunningNormalizer(3), state, "normalizer", path)
    assert str(path) in str(info.value) and "normalizer" in str(info.value)
    payload = _expert_payload()
    payload["normalizer"] = {"mean": torch.zeros(3)}
    bad = save_checkpoint(tmp_path / "policy.pt", payload)
    with pytest.raises(ValueError, match="normalizer") as info:
        load_expert(bad)
    assert str(bad) in str(info.value)


def test_restore_rng_rejects_bad_states(tmp_path):
    # before: torch's RuntimeError "Expected a CPUGeneratorImplState of size 5056 ..." or
    # "Invalid mt19937 state", or TypeError for a non-tensor
    path = tmp_path / "checkpoint.pt"
    gen = torch.Generator().manual_seed(7)
    saved = gen.get_state()
    expected = torch.rand(3, generator=torch.Generator().manual_seed(7))
    for bad, message in [
        (saved[:10], "uint8 tensor of shape"),
        (saved.float(), "uint8 tensor of shape"),
        ([1, 2, 3], "must be a uint8 tensor, got list"),
        (torch.zeros_like(saved), "not a valid generator state"),
    ]:
        with pytest.raises(ValueError, match=message) as info:
            restore_rng(gen, bad, path)
        assert str(path) in str(info.value) and "torch_rng" in str(info.value)
    assert torch.equal(torch.rand(3, generator=gen), expected)  # unchanged by the failures
    restore_rng(gen, saved, path)
    assert torch.equal(torch.rand(3, generator=gen), expected)


def test_require_number_refuses_strings_and_bools(tmp_path):
    # before: int(state["iteration"]) parsed "3" and accepted True
    path = tmp_path / "checkpoint.pt"
    state = {"iteration": 3, "wall_s": 2, "env_steps": "300", "flag": True, "nan": math.nan}
    assert require_number(state, "iteration", path) == 3
    assert require_number(state, "wall_s", path, float) == 2.0
    with pytest.raises(ValueError, match="env_steps must be an integer, got str '300'"):
        require_number(state, "env_steps", path)
    with pytest.raises(ValueError, match="flag must be an integer, got bool"):
        require_number(state, "flag", path)
    with pytest.raises(ValueError, match="nan must be a finite number"):
        require_number(state, "nan", path, float)
    with pytest.raises(ValueError, match=">= 0"):
        require_number({"iteration": -1}, "iteration", path, minimum=0)
    with pytest.raises(ValueError, match=r"lacks keys \['steps'\]"):
        require_number(state, "steps", path)


def test_parse_config_names_the_file(tmp_path):
    path = tmp_path / "checkpoint.pt"

    def parse(text):
        values = json.loads(text)
        if not isinstance(values["max_kl"], float):
            raise ValueError(f"max_kl must be float, got {values['max_kl']!r}")
        if values["max_kl"] > 1:  # a comparison as in validate() raising TypeError
            raise TypeError("'>' not supported")
        return values

    assert parse_config({"config": '{"max_kl": 0.01}'}, path, parse) == {"max_kl": 0.01}
    with pytest.raises(ValueError, match="config: max_kl must be float") as info:
        parse_config({"config": '{"max_kl": "0.01"}'}, path, parse)
    assert str(info.value).startswith(f"checkpoint {str(path)!r}, config: ")
    with pytest.raises(ValueError, match="config: '>' not supported"):
        parse_config({"config": '{"max_kl": 2.0}'}, path, parse)
    with pytest.raises(ValueError, match="config must be a JSON string"):
        parse_config({"config": {"max_kl": 0.01}}, path, parse)
    with pytest.raises(ValueError, match=r"lacks keys \['config'\]"):
        parse_config({}, path, parse)


def test_config_json_field_of_the_wrong_type(tmp_path):
    # a string where the config expects a number: "max_kl": "0.01" raised "TypeError: '>'
    # not supported between instances of 'str' and 'int'" from validate(), and
    # "seed": "1" was accepted; make_config (occmatch_train/cli.py) checks the types
    from occmatch_train.cli import config_from_json, config_to_json

    good = make_config(ExpertConfig, env_id="Hopper-v5")
    values = json.loads(config_to_json(good))
    path = tmp_path / "checkpoint.pt"
    parse = functools.partial(config_from_json, ExpertConfig)
    assert parse_config({"config": config_to_json(good)}, path, parse) == good
    for field, value in [("max_kl", "0.01"), ("iterations", "10"), ("seed", "1")]:
        text = json.dumps({**values, field: value})
        with pytest.raises(ValueError, match=field) as info:
            parse_config({"config": text}, path, parse)
        assert str(path) in str(info.value) and "config" in str(info.value)


# --- temporaries of interrupted atomic writes --------------------------------------


def test_remove_stale_temporaries(tmp_path, monkeypatch):
    # an interrupted write: the rename and the clean-up never happen
    with monkeypatch.context() as m:
        m.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
        m.setattr(os, "unlink", lambda *a: None)
        with pytest.raises(KeyboardInterrupt):
            save_checkpoint(tmp_path / "checkpoint.pt", {"x": 1})
        with pytest.raises(KeyboardInterrupt):
            atomic_write_bytes(tmp_path / "progress.jsonl", b"{}\n")
    leftovers = sorted(p.name for p in tmp_path.iterdir())
    assert len(leftovers) == 2
    assert leftovers[0].startswith(".checkpoint.pt.") and leftovers[0].endswith(".tmp")
    assert leftovers[1].startswith(".progress.jsonl.") and leftovers[1].endswith(".tmp")
    save_checkpoint(tmp_path / "checkpoint.pt", {"x": 2})
    (tmp_path / ".checkpoint.pt.abc.tmp").write_bytes(b"partial")
    keep = ["checkpoint.pt", "notes.tmp", ".hidden.tmp", ".a.UPPER.tmp", ".a.b.tmp.bak"]
    for name in keep[1:]:
        (tmp_path / name).write_text("keep")
    (tmp_path / ".dir.abcdefgh.tmp").mkdir()
    (tmp_path / ".link.abcdefgh.tmp").symlink_to(tmp_path / "notes.tmp")
    snapshots = tmp_path / "snapshots"
    snapshots.mkdir()
    (snapshots / ".iter_00001.pt.k3j_x9ab.tmp").write_bytes(b"")
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted([*leftovers, ".checkpoint.pt.abc.tmp"])
    assert all(p.parent == tmp_path for p in removed)
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {*keep, ".dir.abcdefgh.tmp", ".link.abcdefgh.tmp", "snapshots"}
    assert load_checkpoint(tmp_path / "checkpoint.pt") == {"x": 2}
    assert remove_stale_temporaries(tmp_path) == []
    assert remove_stale_temporaries(tmp_path, recursive=True) == [
        snapshots / ".iter_00001.pt.k3j_x9ab.tmp"
    ]
    with pytest.raises(ValueError, match="not a directory"):
        remove_stale_temporaries(tmp_path / "checkpoint.pt")


# Imports torch once, then for each path read from stdin forks a child that writes
# checkpoints in a loop, prints the child's pid, and after the kill its wait status.
_WRITER = """
import os
import sys
import torch
from occmatch_train.checkpoint import save_checkpoint
n = 1 << 18
for line in sys.stdin:
    pid = os.fork()
    if pid == 0:
        i = 0
        while True:
            i += 1
            x = torch.full((n,), float(i))
            save_checkpoint(line.strip(), {"i": i, "x": x, "n": n, "last": i})
    print(pid, flush=True)
    print(os.waitpid(pid, 0)[1], flush=True)
"""


@pytest.mark.slow
def test_checkpoint_survives_sigkill_at_random_moments(tmp_path):
    rng = np.random.default_rng(20240610)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    writer = subprocess.Popen(
        [sys.executable, "-c", _WRITER],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    )
    seen = []
    try:
        for trial in range(10):
            run_dir = tmp_path / f"trial{trial}"
            run_dir.mkdir()
            path = run_dir / "checkpoint.pt"
            writer.stdin.write(f"{path}\n")
            writer.stdin.flush()
            pid = int(writer.stdout.readline())
            time.sleep(0.2 * float(rng.random()) ** 2)  # more kills near the first write
            os.kill(pid, signal.SIGKILL)
            status = int(writer.stdout.readline())
            assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
            others = [p.name for p in run_dir.iterdir() if p.name != "checkpoint.pt"]
            assert len(others) <= 1
            assert all(n.startswith(".checkpoint.pt.") and n.endswith(".tmp") for n in others)
            if path.exists():
                ck = load_checkpoint(path)
                assert ck["i"] == ck["last"] >= 1 and ck["n"] == ck["x"].numel()
                assert torch.all(ck["x"] == float(ck["i"]))
                seen.append(ck["i"])
            else:
                seen.append(0)
            assert sorted(p.name for p in remove_stale_temporaries(run_dir)) == sorted(others)
            assert [p.name for p in run_dir.iterdir()] == (["checkpoint.pt"] * path.exists())
    finally:
        writer.stdin.close()
        writer.wait(timeout=60)
    assert writer.returncode == 0
    assert max(seen) >= 2  # some kills came after several writes
