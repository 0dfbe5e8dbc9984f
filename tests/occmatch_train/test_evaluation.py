"""The evaluate command: documented fields, the paper's metric, the expert sanity check."""

import json
from pathlib import Path

import numpy as np
import pytest

import occmatch
from occmatch_train.__main__ import main
from occmatch_train.demos import load_demonstrations
from occmatch_train.evaluation import EVALUATION_FIELDS, evaluate_run
from occmatch_train.expert_files import bundled_expert_dir
from occmatch_train.occupancy import EXPERT_SET_FILE, expert_trajectories
from occmatch_train.run_summary import markdown_table, summarize_runs


@pytest.fixture(scope="module")
def sil_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("sil") / "run"
    code = main([
        "sil", "--iterations", "1", "--steps-per-iteration", "200", "--num-envs", "2",
        "--trajectories", "3", "--seed", "4", "--run-dir", str(run), "--no-progress",
        "--final-eval-episodes", "0",
    ])  # fmt: skip
    assert code == 0
    return run


@pytest.mark.slow
def test_evaluate_run_fields_and_metric(sil_run, capsys):
    capsys.readouterr()
    result = evaluate_run(sil_run, episodes=3, pool_points=100, bootstrap=50, num_envs=2)
    assert set(EVALUATION_FIELDS) <= set(result)
    written = json.loads((sil_run / "evaluation.json").read_text())
    assert set(written) == set(EVALUATION_FIELDS)
    assert written["sinkhorn_mean"] == result["sinkhorn_mean"]
    assert result["episodes"] == 3 and result["deterministic"] is True
    # a barely trained policy falls: the termination-aware metric sees it
    assert result["length_mean"] < 1000
    assert result["sinkhorn_termination_aware"] > result["sinkhorn_mean"]
    assert len(result["returns"]) == 3 and len(result["sinkhorn_per_episode"]) == 3
    assert result["return_mean"] == pytest.approx(np.mean(result["returns"]))
    assert result["return_std"] == pytest.approx(np.std(result["returns"]))
    per = np.array(result["sinkhorn_per_episode"])
    assert result["sinkhorn_mean"] == pytest.approx(per.mean())
    assert result["sinkhorn_std"] == pytest.approx(per.std())
    low, high = result["sinkhorn_ci"]
    assert low <= result["sinkhorn_mean"] <= high
    assert 0 < result["sinkhorn_mean"] <= 2 and 0 < result["sinkhorn_all_trajectories"] <= 2
    # the exact distance never exceeds an entropic plan's cost on the same points
    assert 0 <= result["wasserstein_pooled"] <= 2
    assert np.isfinite(result["mmd_pooled"])
    # the pooled Sinkhorn distance and the MMD take every learner sample, the exact
    # distance a subset of them
    assert result["learner_points"] == round(3 * result["length_mean"])
    assert result["pool_points"] == min(100, result["learner_points"])
    assert 0 < result["sinkhorn_pooled"] <= 2
    # scored against the held-out pool, subsampled as the paper does; trained on three
    # trajectories of the training pool, 150 samples
    assert result["protocol"] == "held-out"
    assert result["expert"] == {
        "demos": "demos.npz",
        "trajectories": 16,
        "indices": list(range(16, 32)),
        "pool": "held-out",
        "subsample_every": 20,
        "subsample_seed": 0,
        "points": 800,
    }
    trained = result["train_expert"]["indices"]
    assert len(trained) == 3 and max(trained) < 16 and result["train_expert_samples"] == 150
    assert set(result["pairing"]) <= set(range(16))
    # the perturbed evaluations: from the same initial states, each scored the same way
    assert set(result["perturbed"]) == {"stochastic", "noise_0.1", "noise_0.2"}
    for mode, ev in result["perturbed"].items():
        assert len(ev["returns"]) == len(ev["sinkhorn_per_episode"]) == 3, mode
        assert ev["sinkhorn_mean"] == pytest.approx(np.mean(ev["sinkhorn_per_episode"]))
        assert ev["returns"] != result["returns"] and ev["converged"] is True
    assert result["perturbed"]["noise_0.2"]["action_noise"] == 0.2
    assert result["perturbed"]["stochastic"]["deterministic"] is False
    # in sample: against the very points it trained on, labelled so
    inside = evaluate_run(
        sil_run, episodes=3, pool_points=100, bootstrap=0, num_envs=2, in_sample=True,
        perturbed=False, output=sil_run / "in-sample.json",
    )  # fmt: skip
    assert inside["protocol"] == "in-sample" and inside["perturbed"] == {}
    assert inside["expert"]["indices"] == trained and inside["expert"]["points"] == 150
    assert inside["returns"] == result["returns"]
    assert inside["sinkhorn_mean"] != result["sinkhorn_mean"]
    assert result["iteration"] == 0 and result["env_steps"] >= 200
    # the same through the command line, RUN_DIR as a positional argument
    out = sil_run / "again.json"
    assert main([
        "evaluate", str(sil_run), "--episodes", "3", "--pool-points", "100",
        "--bootstrap", "50", "--num-envs", "2", "--output", str(out),
    ]) == 0  # fmt: skip
    printed = json.loads(capsys.readouterr().out)
    again = json.loads(out.read_text())
    assert printed["sinkhorn_mean"] == again["sinkhorn_mean"] == result["sinkhorn_mean"]
    assert again["returns"] == result["returns"]
    # the summary table reads the evaluation and the progress log
    (row,) = summarize_runs([sil_run])
    assert row["return_mean"] == result["return_mean"] and row["iterations"] == 1
    assert row["cost"] == "learned" and row["seed"] == 4 and row["env_steps"] >= 200
    assert 0 < row["overhead"] < 1 and row["overhead_last"] == row["overhead"]
    assert row["stale"] is False and result["converged"] is True
    table = markdown_table([row])
    assert table.count("\n") == 3 and f"{result['sinkhorn_mean']:.4f}" in table
    assert main(["summarize", "--runs", str(sil_run)]) == 0
    assert f"{result['return_mean']:.1f}" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="does not exist"):
        summarize_runs([sil_run.parent / "nothing"])


@pytest.mark.slow
def test_evaluation_reads_the_runs_recorded_expert_set_not_the_algorithm(sil_run, tmp_path):
    # the recorded points are used as they are: a run whose expert_set.npz holds other
    # points is scored against those, and a run without one falls back to its config
    import shutil

    from occmatch_train.occupancy import ExpertSet, load_expert_set, save_expert_set

    copy = tmp_path / "copy"
    shutil.copytree(sil_run, copy)
    recorded = load_expert_set(copy)
    first = [t[:10] for t in recorded.trajectories]
    save_expert_set(copy, ExpertSet(first, {**recorded.spec, "points": 30}))
    kw = dict(episodes=2, pool_points=50, bootstrap=0, num_envs=2, perturbed=False)
    assert evaluate_run(copy, in_sample=True, **kw)["expert"]["points"] == 30
    # a run that trained on a held-out trajectory is refused a held-out score
    save_expert_set(copy, ExpertSet(first, {**recorded.spec, "indices": [0, 1, 17]}))
    with pytest.raises(ValueError, match=r"trained on demonstrations \[17\]"):
        evaluate_run(copy, **kw)
    (copy / EXPERT_SET_FILE).unlink()
    # without a recorded set: the config's first three trajectories, as runs trained
    # before the pools existed
    ev = evaluate_run(copy, in_sample=True, **kw)
    assert ev["expert"]["points"] == 150 and ev["expert"]["indices"] == [0, 1, 2]
    assert evaluate_run(copy, **kw)["train_expert"]["indices"] == [0, 1, 2]
    # an unreadable config.json is an error, not a silent default expert set
    (copy / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"config\.json.*unreadable"):
        evaluate_run(copy, **kw)


def test_evaluate_command_exits_3_when_a_solve_did_not_converge(monkeypatch, capsys):
    import occmatch_train.evaluation as evaluation
    from occmatch_train.config import EvaluateConfig

    def fake(path, **kw):
        values = dict.fromkeys(evaluation.EVALUATION_FIELDS, 0.5)
        return values | {"converged": False, "max_marginal_error": 0.02, "output": "x.json"}

    monkeypatch.setattr(evaluation, "evaluate_run", fake)
    assert evaluation.main(EvaluateConfig(run_dir="somewhere")) == 3
    assert "did not converge" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_bundled_expert_against_its_demos(tmp_path):
    out = tmp_path / "expert.json"
    result = evaluate_run(
        bundled_expert_dir("Hopper-v5"),
        episodes=2,
        trajectories=4,
        pool_points=200,
        bootstrap=0,
        perturbed=False,
        output=out,
    )
    assert result["protocol"] == "held-out" and result["train_expert"] is None
    assert out.is_file() and result["sinkhorn_ci"] is None
    assert result["return_mean"] > 3000 and result["length_mean"] == 1000
    assert result["sinkhorn_mean"] < 0.1  # the expert matches its own demonstrations
    # it never falls: the termination-aware metric is the paper's
    assert result["horizon"] == 1000
    assert result["sinkhorn_termination_aware"] == pytest.approx(result["sinkhorn_mean"])
    # the metric is occmatch.evaluate's paired distance on [normalised state, action]
    demos = load_demonstrations(bundled_expert_dir("Hopper-v5") / "demos.npz")
    experts = expert_trajectories(demos, [16, 17, 18, 19], every=20, seed=0)
    assert result["expert"]["indices"] == [16, 17, 18, 19]
    assert result["expert"]["points"] == sum(len(e) for e in experts)
    for k, d in zip(result["pairing"], result["sinkhorn_per_episode"], strict=True):
        assert 0 <= k < 4 and 0 < d < 0.1
    assert occmatch.sinkhorn_distance(experts[0], experts[0]) < result["sinkhorn_mean"]


def test_evaluate_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="episodes"):
        evaluate_run(bundled_expert_dir("Hopper-v5"), episodes=0)
    with pytest.raises(ValueError, match="pool_points"):
        evaluate_run(bundled_expert_dir("Hopper-v5"), pool_points=1)
    with pytest.raises(FileNotFoundError, match=r"policy\.pt"):
        evaluate_run(tmp_path)
    with pytest.raises(ValueError, match="not a run directory"):
        evaluate_run(bundled_expert_dir("Hopper-v5"), in_sample=True, episodes=1)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        evaluate_run(tmp_path / "missing.pt")


def test_evaluate_keeps_a_runs_evaluation_unless_told_to_replace_it(tmp_path, monkeypatch, capsys):
    # before: evaluate silently overwrote the run's evaluation.json
    import occmatch_train.evaluation as evaluation
    from occmatch_train.config import EvaluateConfig

    seen = []

    def fake(path, **kw):
        seen.append(kw["output"])
        out = kw["output"] or Path(path) / "evaluation.json"
        Path(out).write_text("{}")
        values = dict.fromkeys(evaluation.EVALUATION_FIELDS, 0.5)
        return values | {"converged": True, "output": str(out)}

    monkeypatch.setattr(evaluation, "evaluate_run", fake)
    assert evaluation.main(EvaluateConfig(run_dir=str(tmp_path))) == 0
    assert seen[-1] is None  # the first: evaluation.json itself
    capsys.readouterr()
    assert evaluation.main(EvaluateConfig(run_dir=str(tmp_path))) == 0
    assert seen[-1] == tmp_path / "evaluation-2.json"
    assert "evaluation-2.json" in capsys.readouterr().err
    assert evaluation.main(EvaluateConfig(run_dir=str(tmp_path))) == 0
    assert seen[-1] == tmp_path / "evaluation-3.json"
    assert evaluation.main(EvaluateConfig(run_dir=str(tmp_path), replace=True)) == 0
    assert seen[-1] is None
    out = tmp_path / "mine.json"
    assert evaluation.main(EvaluateConfig(run_dir=str(tmp_path), output=str(out))) == 0
    assert seen[-1] == str(out)
