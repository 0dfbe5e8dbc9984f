"""SIL: config and presets, and CLI runs that write, resume, extend and evaluate a run."""

import json

import numpy as np
import pytest
import torch

from occmatch_train.__main__ import main
from occmatch_train.algos.sil import COLUMNS
from occmatch_train.checkpoint import load_checkpoint
from occmatch_train.cli import make_config
from occmatch_train.config import SILConfig
from occmatch_train.expert_files import load_expert
from occmatch_train.occupancy import load_expert_set

# ---------------------------------------------------------------- config


def test_config_presets_and_validation():
    # The defaults are the main job's: 120 iterations of 10,000 steps, the small preset's
    # trust region and critic, the potential reward cost.
    main_job = make_config(SILConfig)
    assert main_job.n_iterations() == 120 and main_job.steps_per_iteration == 10000
    assert main_job.max_env_steps is None and main_job.reward_cost == "potential"
    paper = make_config(SILConfig, "paper")
    assert paper.n_iterations() == 250 and paper.steps_per_iteration == 50000
    assert make_config(SILConfig, "paper", env_id="Humanoid-v5").n_iterations() == 350
    assert make_config(SILConfig, "paper", iterations=7).n_iterations() == 7
    small = make_config(SILConfig, "small")
    assert small.n_iterations() * small.steps_per_iteration == 3_000_000
    assert small.max_env_steps == 3_000_000
    # The paper's preset is the paper's critic and reward cost; the default and the
    # 3M-step preset use a critic of 1e-4.
    assert paper.critic_lr == 5e-4 and paper.reward_cost == "transported"
    assert make_config(SILConfig).critic_lr == small.critic_lr == 1e-4
    assert small.max_kl == main_job.max_kl == 0.03
    assert make_config(SILConfig, "small", critic_lr=5e-4).critic_lr == 5e-4
    for name, bad in (("cost", "l2"), ("trajectories", 0), ("critic_lr", -1e-4), ("reg", -1.0)):
        with pytest.raises(ValueError, match=name):
            make_config(SILConfig, **{name: bad})


# ---------------------------------------------------------------- CLI smoke run


def _rows(path):
    """The rows of a progress.jsonl."""
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow
def test_sil_cli_smoke_run_writes_artefacts_and_resumes(tmp_path, capsys):
    # The paper's reward: the critic's loss is minus the learned distance, and the
    # running scaler counts every reward.
    run = tmp_path / "run"
    common = [
        "sil", "--steps-per-iteration", "300", "--num-envs", "2", "--trajectories", "2",
        "--no-progress", "--plot-every", "1", "--final-eval-episodes", "0",
        "--reward-form", "paper", "--reward-scale", "running",
    ]  # fmt: skip
    assert main([*common, "--iterations", "2", "--run-dir", str(run)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["iteration"] == 1 and out["env_steps"] >= 600
    for name in ("config.json", "progress.csv", "progress.jsonl", "checkpoint.pt", "policy.pt"):
        assert (run / name).is_file(), name
    assert (run / "sinkhorn.png").stat().st_size > 1000
    csv_lines = (run / "progress.csv").read_text().splitlines()
    assert csv_lines[0] == ",".join(COLUMNS) and len(csv_lines) == 3
    rows = _rows(run / "progress.jsonl")
    assert [r["iteration"] for r in rows] == [0, 1]
    for r in rows:
        assert 0 < r["sinkhorn_fixed"] <= 2 and 0 < r["sinkhorn_learned"] <= 2
        assert r["critic_loss"] == pytest.approx(-r["sinkhorn_learned"], rel=1e-4)
        assert 0 < r["time_reward_s"] - r["time_monitor_s"] < r["time_iteration_s"]
    config = json.loads((run / "config.json").read_text())
    assert config["steps_per_iteration"] == 300 and config["cost"] == "learned"
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["iteration"] == 1 and state["reward_model"]["critic"] is not None
    assert state["reward_scaler"]["count"] == out["env_steps"]
    assert load_expert(run / "policy.pt").env_id == "Hopper-v5"
    recorded = load_expert_set(run)
    assert recorded.spec["trajectories"] == 2 and recorded.spec["points"] == 100

    # without --resume the run is refused; a finished run says how to extend it; with a
    # larger --iterations, training continues where it stopped
    assert main([*common, "--iterations", "3", "--run-dir", str(run)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*common, "--iterations", "2", "--run-dir", str(run), "--resume"]) == 0
    assert "--iterations" in capsys.readouterr().err
    assert main([*common, "--iterations", "3", "--run-dir", str(run), "--resume"]) == 0
    capsys.readouterr()
    rows = _rows(run / "progress.jsonl")
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    resumed = load_checkpoint(run / "checkpoint.pt")
    assert resumed["iteration"] == 2 and resumed["reward_scaler"]["count"] == rows[-1]["env_steps"]

    # the resumed run equals an uninterrupted one
    straight = tmp_path / "straight"
    assert main([*common, "--iterations", "3", "--run-dir", str(straight)]) == 0
    capsys.readouterr()
    ref = load_checkpoint(straight / "checkpoint.pt")
    for key in ("policy", "value"):
        for name, tensor in ref[key].items():
            torch.testing.assert_close(resumed[key][name], tensor, msg=f"{key}.{name}")
    for name, tensor in ref["reward_model"]["critic"].items():
        torch.testing.assert_close(resumed["reward_model"]["critic"][name], tensor)
    assert _rows(straight / "progress.jsonl")[-1]["env_steps"] == rows[-1]["env_steps"]

    # the overlay plot of several runs, with the expert's return as a reference
    png = tmp_path / "runs.png"
    assert main(["plot-progress", "--runs", str(run), str(straight), "--output", str(png)]) == 0
    assert png.stat().st_size > 1000 and str(png) in capsys.readouterr().out

    # a step budget stops before an iteration that would exceed it
    budget = tmp_path / "budget"
    code = main(
        [*common, "--iterations", "10", "--max-env-steps", "1000", "--run-dir", str(budget)]
    )
    assert code == 0
    capsys.readouterr()
    budget_rows = _rows(budget / "progress.jsonl")
    assert 1 <= len(budget_rows) < 10 and budget_rows[-1]["env_steps"] <= 1000

    # a changed training setting is refused on resume
    code = main([*common, "--iterations", "4", "--run-dir", str(run), "--resume", "--reg", "0.1"])
    assert code == 2 and "reg" in capsys.readouterr().err


def test_expert_pairing_reaches_the_reward_model():
    from occmatch_train.algos.sil import sinkhorn_reward

    expert = [np.ones((4, 3), dtype=np.float32), np.zeros((6, 3), dtype=np.float32)]
    for pairing, sizes in (("random", [4, 6]), ("pooled", [10])):
        cfg = SILConfig(cost="fixed", expert_pairing=pairing)
        model = sinkhorn_reward(cfg, expert, None).model
        assert model.pairing == pairing and [len(e) for e in model.expert] == sizes
    assert SILConfig().expert_pairing == "random"


@pytest.mark.slow
def test_sil_fixed_cost_ablation_smoke(tmp_path, capsys):
    run = tmp_path / "fixed"
    code = main([
        "sil", "--cost", "fixed", "--iterations", "1", "--steps-per-iteration", "200",
        "--num-envs", "2", "--run-dir", str(run), "--no-progress",
    ])  # fmt: skip
    assert code == 0
    capsys.readouterr()
    (row,) = _rows(run / "progress.jsonl")
    assert np.isnan(row["sinkhorn_learned"]) and np.isnan(row["critic_loss"])
    # the default absorbing form: the plain metric, and the distance that trained, which
    # counts the falls of the untrained policy at cost 2
    assert 0 < row["sinkhorn_fixed"] < 1.5 and 1.8 < row["sinkhorn_trained"] <= 2
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["reward_model"]["critic"] is None
    assert (run / "sinkhorn.png").is_file()


@pytest.mark.slow
def test_sil_absorbing_reward_form_smoke(tmp_path, capsys):
    # An untrained Hopper policy falls within tens of steps: every episode of the
    # iteration terminated, so every pair has its absorbing point.
    # With the fixed reward scale each step earns (T/2) 2 (2/T - c_i) = 2 - T c_i.
    # Both are the defaults.
    run = tmp_path / "absorbing"
    code = main([
        "sil", "--iterations", "1", "--steps-per-iteration", "200", "--num-envs", "2",
        "--run-dir", str(run), "--no-progress",
    ])  # fmt: skip
    assert code == 0
    capsys.readouterr()
    (row,) = _rows(run / "progress.jsonl")
    config = json.loads((run / "config.json").read_text())
    assert config["reward_form"] == "absorbing" and config["reward_scale"] == "fixed"
    assert row["reward_scaled_mean"] == pytest.approx(500 * row["reward_raw_mean"])
    assert 0 < row["reward_scaled_mean"] <= 2 and row["reward_clip_fraction"] == 0.0
    # the termination-aware distance of episodes of under 100 of 1000 steps is mostly
    # the absorbing mass at cost 2
    assert row["length_p90"] < 100
    assert 1.8 < row["sinkhorn_learned"] == row["sinkhorn_trained"] <= 2.0
    assert 0 < row["sinkhorn_fixed"] < 1.5  # the plain metric, without absorbing points
    assert np.isfinite(row["critic_loss"]) and row["converged"] == 1.0
    # the critic's loss leaves out the absorbing point's constant cost
    assert 0 < -row["critic_loss"] < row["sinkhorn_learned"] - 1.0


@pytest.mark.slow
def test_main_job_ends_with_a_summary_beside_the_expert(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["sil", "--iterations", "1", "--steps-per-iteration", "200", "--num-envs", "2",
            "--final-eval-episodes", "2"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr()
    start = out.out.index("{\n")
    result = json.loads(out.out[start : out.out.index("\n}\n") + 3])
    run = tmp_path / "runs" / "sil" / "Hopper-v5-learned-traj4-seed0"
    assert result["run_dir"] == str(run.relative_to(tmp_path))
    assert "run directory: runs/sil/Hopper-v5-learned-traj4-seed0" in out.err
    summary = result["evaluation"]
    assert summary["episodes"] == 2 and summary["expert_floor"] == pytest.approx(0.0389, abs=1e-4)
    assert summary["return_pct_of_expert"] == pytest.approx(
        100 * summary["return_mean"] / 3460.2, rel=1e-3
    )
    for text in (
        "% of the expert's",
        "own test episodes against the same demos",
        "sinkhorn_fixed",
        "--preset small",
    ):
        assert text in out.out
    ev = json.loads((run / "evaluation.json").read_text())
    assert (
        ev["episodes"] == 2 and ev["converged"] is True and ev["train_expert"]["trajectories"] == 4
    )
    # the same command again makes a second run directory instead of failing
    assert main(args) == 0
    assert "Hopper-v5-learned-traj4-seed0-2" in capsys.readouterr().err
