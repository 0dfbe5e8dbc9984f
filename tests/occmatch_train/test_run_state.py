"""A run directory's state: its config, rows, checkpoint, policy and evaluation."""

from __future__ import annotations

import json

import pytest

from occmatch_train.cli import make_config
from occmatch_train.config import BCConfig, SILConfig
from occmatch_train.run_state import (
    config_json,
    evaluation_is_current,
    has_rows,
    holds_run,
    is_current,
    last_iteration,
    load_json,
    policy_file,
    read_config,
    read_evaluation,
    read_json,
    run_config,
    split_command,
)


def _rows(d, n):
    d.mkdir(parents=True, exist_ok=True)
    rows = "".join(json.dumps({"iteration": k}) + "\n" for k in range(n))
    (d / "progress.jsonl").write_text(rows)


def test_config_json_is_the_config_and_its_command():
    cfg = make_config(SILConfig, None, cost="fixed")
    saved = json.loads(config_json(cfg))
    command, fields = split_command(saved)
    assert command == "sil" and fields["cost"] == "fixed" and "command" not in fields
    assert split_command({"lr": 1.0}) == (None, {"lr": 1.0})
    assert json.loads(config_json(make_config(BCConfig)))["command"] == "bc"


@pytest.mark.parametrize(
    ("evaluated", "last", "lenient", "strict"),
    [
        (4, 4, True, True),
        (5, 4, True, True),
        (3, 4, False, False),
        (None, 4, True, False),  # an evaluation that does not record its iteration
        (4, None, True, False),  # a run without a logged row
    ],
)
def test_is_current(evaluated, last, lenient, strict):
    assert is_current(evaluated, last) is lenient
    assert is_current(evaluated, last, strict=True) is strict


def test_evaluation_is_current_from_the_run_directory(tmp_path):
    d = tmp_path / "run"
    _rows(d, 5)
    assert not evaluation_is_current(d) and read_evaluation(d) is None
    (d / "evaluation.json").write_text(json.dumps({"iteration": 4}))
    assert evaluation_is_current(d) and evaluation_is_current(d, strict=True)
    _rows(d, 6)
    assert not evaluation_is_current(d) and not evaluation_is_current(d, strict=True)
    (d / "evaluation.json").write_text(json.dumps({"episodes": 5}))
    assert evaluation_is_current(d) and not evaluation_is_current(d, strict=True)
    assert not evaluation_is_current(d, evaluation=[1])
    (d / "evaluation.json").write_text("[1]")
    assert read_evaluation(d) is None and not evaluation_is_current(d)
    # unreadable logs: not current
    (d / "evaluation.json").write_text(json.dumps({"iteration": 9}))
    (d / "progress.jsonl").write_text("{bad\n{}\n")
    assert not evaluation_is_current(d)


def test_the_last_iteration_of_the_logs(tmp_path):
    with pytest.raises(FileNotFoundError):
        last_iteration(tmp_path)
    (tmp_path / "progress.csv").write_text("iteration,loss\n")
    assert last_iteration(tmp_path) is None and not has_rows(tmp_path)
    (tmp_path / "progress.csv").write_text("iteration,loss\n0,1.5\n1,0.5\n")
    assert last_iteration(tmp_path) == 1 and has_rows(tmp_path)
    (tmp_path / "progress.jsonl").write_text('{"loss": 1}\n')
    with pytest.raises(ValueError, match="no iteration"):
        last_iteration(tmp_path)


def test_a_directory_holds_a_run_with_a_checkpoint_or_a_row(tmp_path):
    assert not holds_run(tmp_path / "missing") and not holds_run(tmp_path)
    (tmp_path / "progress.csv").write_text("iteration\n")
    assert not holds_run(tmp_path)
    (tmp_path / "checkpoint.pt").write_bytes(b"x")
    assert holds_run(tmp_path)


def test_the_policy_of_a_run_is_its_policy_else_its_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"neither policy\.pt nor checkpoint\.pt"):
        policy_file(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        policy_file(tmp_path / "x.pt")
    (tmp_path / "checkpoint.pt").write_bytes(b"x")
    assert policy_file(tmp_path) == tmp_path / "checkpoint.pt"
    (tmp_path / "policy.pt").write_bytes(b"x")
    assert policy_file(tmp_path) == tmp_path / "policy.pt"
    assert policy_file(tmp_path / "checkpoint.pt") == tmp_path / "checkpoint.pt"


def test_json_files_read_leniently_or_strictly(tmp_path):
    path = tmp_path / "config.json"
    assert read_json(path) is None and run_config(tmp_path) is None
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_config(tmp_path)
    path.write_text("{broken")
    assert read_json(path) is None
    with pytest.raises(ValueError, match="is not valid JSON"):
        load_json(path)
    with pytest.raises(ValueError, match=r"unreadable .*; fix or remove it"):
        run_config(tmp_path / "policy.pt")
    path.write_text("[1]")
    with pytest.raises(ValueError, match="does not hold a config object"):
        read_config(tmp_path)
    path.write_text('{"seed": 1, "command": "bc"}')
    assert read_config(tmp_path) == run_config(tmp_path) == {"seed": 1, "command": "bc"}
