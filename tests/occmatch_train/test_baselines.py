"""BC, GAIL and AIRL from the command line: artefacts, exact resume, evaluation, bad input."""

import json

import pytest
import torch

from occmatch_train.__main__ import main
from occmatch_train.algos.airl import COLUMNS as AIRL_COLUMNS
from occmatch_train.algos.bc import COLUMNS as BC_COLUMNS
from occmatch_train.algos.gail import COLUMNS as GAIL_COLUMNS
from occmatch_train.checkpoint import load_checkpoint
from occmatch_train.config import bundled_data_dir
from occmatch_train.expert_files import load_expert

TINY = ["--steps-per-iteration", "300", "--num-envs", "2", "--trajectories", "2",
        "--no-progress", "--final-eval-episodes", "0", "--disc-batch", "256"]  # fmt: skip
FILES = ("config.json", "expert_set.npz", "progress.csv", "progress.jsonl", "checkpoint.pt")


def _assert_same_state(a, b, keys):
    for key in keys:
        for name, tensor in a[key].items():
            torch.testing.assert_close(b[key][name], tensor, msg=f"{key}.{name}")


@pytest.mark.slow
@pytest.mark.parametrize(("method", "columns"), [("gail", GAIL_COLUMNS), ("airl", AIRL_COLUMNS)])
def test_adversarial_cli_writes_resumes_exactly_and_evaluates(tmp_path, capsys, method, columns):
    cut, straight = tmp_path / "cut", tmp_path / "straight"
    assert main([method, *TINY, "--iterations", "2", "--run-dir", str(cut)]) == 0
    assert main([method, *TINY, "--iterations", "3", "--run-dir", str(cut), "--resume"]) == 0
    assert main([method, *TINY, "--iterations", "3", "--run-dir", str(straight)]) == 0
    capsys.readouterr()
    for name in (*FILES, "policy.pt"):
        assert (cut / name).is_file(), name
    header = (cut / "progress.csv").read_text().splitlines()[0]
    assert header.split(",") == list(columns)
    rows = [json.loads(x) for x in (cut / "progress.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert all(0 < r["sinkhorn_fixed"] <= 2 and r["disc_loss"] > 0 for r in rows)
    a, b = load_checkpoint(cut / "checkpoint.pt"), load_checkpoint(straight / "checkpoint.pt")
    _assert_same_state(a, b, ("policy", "value"))
    inner = "g" if method == "airl" else "net"
    for name, t in a["reward_model"]["model"][inner].items():
        torch.testing.assert_close(b["reward_model"]["model"][inner][name], t)
    straight_rows = [json.loads(x) for x in (straight / "progress.jsonl").read_text().splitlines()]
    assert [r["disc_loss"] for r in straight_rows] == [r["disc_loss"] for r in rows]
    code = main(["evaluate", str(cut), "--episodes", "2", "--pool-points", "50",
                 "--bootstrap", "0", "--num-envs", "2"])  # fmt: skip
    assert code == 0
    ev = json.loads((cut / "evaluation.json").read_text())
    assert ev["train_expert"]["trajectories"] == 2 and ev["converged"] is True
    assert ev["protocol"] == "held-out" and ev["train_expert_samples"] == 100
    assert load_expert(cut / "policy.pt").env_id == "Hopper-v5"


@pytest.mark.slow
def test_bc_cli_trains_stops_early_resumes_and_evaluates(tmp_path, capsys):
    run = tmp_path / "bc"
    args = ["bc", "--trajectories", "2", "--no-progress", "--final-eval-episodes", "2",
            "--num-envs", "2", "--patience", "3", "--lr", "3e-2",
            "--run-dir", str(run)]  # fmt: skip
    assert main([*args, "--iterations", "400"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    assert (run / "progress.csv").read_text().splitlines()[0].split(",") == list(BC_COLUMNS)
    assert len(rows) < 400 and rows[-1]["stale_epochs"] == 3  # stopped early
    assert out["best_val_nll"] == min(r["val_nll"] for r in rows)
    assert out["evaluation"]["episodes"] == 2 and (run / "evaluation.json").is_file()
    # the exported policy is the best held-out one
    best = load_checkpoint(run / "checkpoint.pt")["policy"]
    exported = load_checkpoint(run / "policy.pt")["policy"]
    _assert_same_state({"p": best}, {"p": exported}, ("p",))
    # a BC run directory is not a GAIL run
    code = main(["gail", *TINY, "--iterations", "1", "--run-dir", str(run), "--resume"])
    assert code == 2 and "bc-checkpoint" in capsys.readouterr().err
    # the reference preset is BC as the reference code trains it
    ref = tmp_path / "ref"
    ref_args = ["bc", "--preset", "reference", "--iterations", "2", "--trajectories", "2",
                "--no-progress", "--final-eval-episodes", "0", "--run-dir", str(ref)]  # fmt: skip
    assert main(ref_args) == 0
    config = json.loads((ref / "config.json").read_text())
    assert config["subsample_every"] == 20 and config["lr"] == 1e-4 and config["patience"] == 0
    assert "expert_every" not in config


@pytest.mark.slow
def test_init_from_bc_pretrains_in_the_run_directory(tmp_path, capsys):
    run = tmp_path / "gail-bc"
    assert main(["gail", *TINY, "--iterations", "1", "--init-from-bc", "--run-dir", str(run)]) == 0
    capsys.readouterr()
    record = json.loads((run / "bc.json").read_text())
    assert record["epochs"] >= 1 and record["best_val_nll"] < 5
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    # a cloned policy walks much longer than a fresh one in its first batch
    assert rows[0]["length_mean"] > 60


@pytest.mark.slow
def test_init_policy_starts_from_a_given_policy_and_snapshots_the_path(tmp_path, capsys):
    expert = str(bundled_data_dir("Hopper-v5"))
    run = tmp_path / "warm"
    argv = ["gail", *TINY, "--iterations", "2", "--init-policy", expert, "--snapshot-every", "1",
            "--run-dir", str(run)]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    record = json.loads((run / "init.json").read_text())
    assert record["init_policy"] == expert and record["env_id"] == "Hopper-v5"
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    # the expert's policy walks from the first batch on; a fresh one falls within ~20 steps
    assert rows[0]["length_mean"] > 200
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == [
        "iter_00000.pt",
        "iter_00001.pt",
    ]
    assert load_expert(run / "snapshots" / "iter_00001.pt").env_id == "Hopper-v5"
    walker = str(bundled_data_dir("Walker2d-v5"))
    code = main(["gail", *TINY, "--iterations", "1", "--init-policy", walker,
                 "--run-dir", str(tmp_path / "w")])  # fmt: skip
    assert code == 2 and "policy of Walker2d-v5, not of Hopper-v5" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["gail", *TINY, "--iterations", "1", "--init-policy", expert, "--init-from-bc",
              "--run-dir", str(tmp_path / "b")])  # fmt: skip
    assert "give init_from_bc or init_policy, not both" in capsys.readouterr().err


def test_bad_input_gives_one_clear_error(tmp_path, capsys):
    hopper = str(bundled_data_dir("Hopper-v5") / "demos.npz")
    code = main(["gail", *TINY, "--env", "Walker2d-v5", "--demos", hopper, "--iterations", "1",
                 "--run-dir", str(tmp_path / "w")])  # fmt: skip
    assert code == 2 and "Hopper-v5" in capsys.readouterr().err
    code = main(["airl", *TINY, "--trajectories", "40", "--run-dir", str(tmp_path / "t")])
    assert code == 2 and "trajectories=40" in capsys.readouterr().err
    code = main(["bc", "--trajectories", "40", "--run-dir", str(tmp_path / "b"), "--no-progress"])
    assert code == 2 and "trajectories" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["airl", "--variant", "fu"])
    assert "'reference'" in capsys.readouterr().err
