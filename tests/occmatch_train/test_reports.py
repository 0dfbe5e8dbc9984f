"""Reports: training-curve figures, the summary table, stale evaluations, committed results."""

import json
from pathlib import Path

import numpy as np
import pytest

from occmatch_train.__main__ import main
from occmatch_train.algos.sil import COLUMNS as SIL_COLUMNS
from occmatch_train.algos.train_expert import COLUMNS as EXPERT_COLUMNS
from occmatch_train.cli import config_to_json
from occmatch_train.evaluation import HEADLINE_FIELDS
from occmatch_train.reports import (
    aggregate_table,
    expert_reference,
    markdown_table,
    plot_runs,
    plot_sinkhorn,
    summarize_runs,
)
from occmatch_train.run import read_rows

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "sil-hopper"
PNG = b"\x89PNG\r\n\x1a\n"


def _run(path, columns, rows, config):
    path.mkdir(parents=True)
    lines = [",".join(columns)]
    for i in range(rows):
        values = {k: 0.1 * (i + 1) for k in columns}
        values.update(iteration=i, env_steps=1000 * (i + 1), episodes=3)
        lines.append(",".join(str(values[k]) for k in columns))
    (path / "progress.csv").write_text("\n".join(lines) + "\n")
    (path / "config.json").write_text(json.dumps(config))
    return path


def test_plot_runs_of_both_trainers_with_the_expert_line(tmp_path):
    a = _run(tmp_path / "a", EXPERT_COLUMNS, 5, {"env_id": "Hopper-v5"})
    b = _run(tmp_path / "b", SIL_COLUMNS, 3, {"env_id": "Hopper-v5", "cost": "learned"})
    out = plot_runs([a, b], tmp_path / "fig" / "curves.png", labels=["a", "b"], title="t")
    assert out.read_bytes()[:8] == PNG
    assert expert_reference("Hopper-v5")["return_mean"] == pytest.approx(3460.2, abs=0.1)
    assert expert_reference("Nope-v0") is None
    rows = read_rows(b)
    assert plot_sinkhorn(rows, tmp_path / "s.png", "sil-learned Hopper-v5").stat().st_size > 1000


def test_plot_runs_bad_input(tmp_path):
    a = _run(tmp_path / "a", EXPERT_COLUMNS, 2, {"env_id": "Hopper-v5"})
    with pytest.raises(ValueError, match="labels"):
        plot_runs([a], tmp_path / "x.png", labels=["a", "b"])
    with pytest.raises(ValueError, match="at least one"):
        plot_runs([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="png"):
        plot_runs([a], tmp_path / "x.pdf")
    with pytest.raises(FileNotFoundError, match="progress"):
        plot_runs([tmp_path], tmp_path / "x.png")
    empty = _run(tmp_path / "e", EXPERT_COLUMNS, 0, {"env_id": "Hopper-v5"})
    with pytest.raises(ValueError, match="no progress rows"):
        plot_runs([empty], tmp_path / "x.png")


def test_summarize_and_plot_read_the_committed_results(tmp_path, capsys):
    runs = sorted(p for p in RESULTS.glob("*-traj4-seed*") if (p / "evaluation.json").is_file())
    assert len(runs) >= 6
    rows = summarize_runs(runs)
    for r in rows:
        assert r["iterations"] > 100 and r["env_steps"] > 1_000_000
        assert 0 < r["overhead"] < 0.2 and r["stale"] is False
        assert r["overhead_last"] <= r["overhead_max"] < 1 and r["overhead"] <= r["overhead_max"]
        assert r["return_pct"] == pytest.approx(100 * r["return_mean"] / 3460.2, rel=1e-4)
    table = markdown_table(rows)
    seed0 = next(r for r in rows if r["run"] == "learned-traj4-seed0")
    assert f"| {seed0['return_pct']:.1f}% |" in table and f"{seed0['return_pct']:.1f}" == "97.9"
    assert table.count("\n") == 2 + len(rows)
    agg = aggregate_table(rows)
    lines = agg.splitlines()
    assert len(lines) == 4 and "| sil |" in agg and "| sil-fixed |" in agg
    learned = [r["return_mean"] for r in rows if r["method"] == "sil"]
    assert f"{np.mean(learned):.0f} +- {np.std(learned):.0f}" in agg
    # the training return first at 90% of the expert's 3460 (docs/sil.md: 1.83M, 2.77M)
    first = {r["run"]: r["steps_to_90"] for r in rows}
    assert first["learned-traj4-seed1"] is None and "| - |" in table
    for name, steps in (("learned-traj4-seed0", 1.83e6), ("learned-traj4-seed3", 2.77e6)):
        assert abs(first[name] - steps) < 0.01e6
        run = RESULTS / name
        by_hand = next(r["env_steps"] for r in read_rows(run) if r["return_mean"] >= 0.9 * 3460.2)
        assert first[name] == by_hand
    png = tmp_path / "committed.png"
    assert main(["plot-progress", "--runs", *map(str, runs[:2]), "--output", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG and str(png) in capsys.readouterr().out


def test_summary_flags_an_evaluation_older_than_the_run(tmp_path):
    run = _run(tmp_path / "r", SIL_COLUMNS, 4, {"env_id": "Hopper-v5", "cost": "fixed"})
    ev = dict.fromkeys(HEADLINE_FIELDS, 0.1)
    (run / "evaluation.json").write_text(json.dumps({**ev, "iteration": 1}))
    (row,) = summarize_runs([run])
    assert row["method"] == "sil-fixed"
    assert row["stale"] is True and "(stale)" in markdown_table([row])
    (run / "evaluation.json").write_text(json.dumps({**ev, "iteration": 3}))
    assert summarize_runs([run])[0]["stale"] is False


def test_method_of_every_trainer_config():
    from occmatch_train.config import AIRLConfig, BCConfig, ExpertConfig, GAILConfig, SILConfig
    from occmatch_train.reports import method_of

    def cfg(cls, **kw):
        return json.loads(config_to_json(cls(**kw)))

    assert method_of(cfg(SILConfig)) == "sil"
    assert method_of(cfg(SILConfig, cost="fixed")) == "sil-fixed"
    assert method_of(cfg(GAILConfig)) == "gail"
    assert method_of(cfg(AIRLConfig)) == "airl"
    assert method_of(cfg(AIRLConfig, variant="reference")) == "airl-reference"
    assert method_of(cfg(BCConfig)) == "bc"
    assert method_of(cfg(ExpertConfig)) == "expert"


def test_summary_of_a_run_without_rollouts(tmp_path):
    from occmatch_train.algos.bc import COLUMNS as BC_COLUMNS

    run = _run(tmp_path / "bc", BC_COLUMNS, 5, {"env_id": "Hopper-v5", "val_fraction": 0.2})
    (run / "evaluation.json").write_text(json.dumps(dict.fromkeys(HEADLINE_FIELDS, 0.2)))
    (row,) = summarize_runs([run])
    assert row["method"] == "bc" and row["env_steps"] == 0 and np.isnan(row["overhead"])
    assert "| bc |" in aggregate_table([row])
    # no reward step: its share is "-", not "nan%"
    line = markdown_table([row]).splitlines()[2]
    assert line.endswith("| - |") and "nan" not in line


@pytest.mark.parametrize(("ret", "hint"), [(3440.0, False), (1200.0, True)])
def test_run_summary_hints_at_the_budget_only_below_90_percent(ret, hint):
    from occmatch_train.cli import make_config
    from occmatch_train.config import GAILConfig
    from occmatch_train.reports import run_summary

    cfg = make_config(GAILConfig, "small", trajectories=4)
    evaluation = {"return_mean": ret, "sinkhorn_mean": 0.05, "episodes": 50, "output": "e.json"}
    summary, text = run_summary(cfg, evaluation)
    assert summary["return_pct_of_expert"] == pytest.approx(100 * ret / 3460.2, rel=1e-3)
    assert ("--preset small" in text) is hint
    assert "Details: e.json." in text
    # GAIL has no learned-cost columns to explain
    assert "sinkhorn_learned" not in text


def _plot_calls(monkeypatch, keyword):
    """The ``keyword`` argument of every ``Axes.plot`` call from now on, in order."""
    import matplotlib.axes

    seen = []
    plot = matplotlib.axes.Axes.plot

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get(keyword))
        return plot(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    return seen


def test_plot_runs_of_many_runs_keeps_colours_distinct(tmp_path, monkeypatch):
    runs = [_run(tmp_path / f"r{k}", EXPERT_COLUMNS, 3, {"env_id": "Hopper-v5"}) for k in range(12)]
    colours = _plot_calls(monkeypatch, "color")
    out = plot_runs(runs, tmp_path / "many.png")
    assert out.read_bytes()[:8] == PNG
    assert len(colours) == 12 and len(set(colours)) == 12


@pytest.mark.parametrize(
    ("cost", "form", "expected"),
    [
        ("fixed", "absorbing", ["fixed cosine cost", "the training solves"]),
        ("fixed", "paper", ["fixed cosine cost"]),
        ("learned", "absorbing", ["fixed cosine cost", "learned"]),
    ],
)
def test_plot_sinkhorn_draws_the_training_solves_where_they_are_a_curve_of_their_own(
    tmp_path, monkeypatch, cost, form, expected
):
    nan = float("nan")
    rows = []
    for i in range(4):
        plain, learned = 0.5 - 0.1 * i, 1.2 - 0.1 * i
        trained = {"learned": learned, "fixed": plain if form == "paper" else 1.9 - 0.2 * i}
        rows.append({"env_steps": 1000 * (i + 1), "return_mean": 100.0 * i,
                     "sinkhorn_fixed": plain,
                     "sinkhorn_learned": learned if cost == "learned" else nan,
                     "sinkhorn_trained": trained[cost]})  # fmt: skip
    labels = _plot_calls(monkeypatch, "label")
    out = plot_sinkhorn(rows, tmp_path / "s.png", f"sil-{cost} Hopper-v5")
    assert out.read_bytes()[:8] == PNG
    assert labels[: len(expected)] == expected and labels[len(expected)] == "learner"
