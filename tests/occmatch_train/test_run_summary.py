"""Run summaries: training-curve figures, the summary table, stale evaluations, results."""

import json
from pathlib import Path

import numpy as np
import pytest

from occmatch_train.__main__ import main
from occmatch_train.algos.sil import COLUMNS as SIL_COLUMNS
from occmatch_train.algos.train_expert import COLUMNS as EXPERT_COLUMNS
from occmatch_train.cli import config_to_json
from occmatch_train.evaluation import HEADLINE_FIELDS
from occmatch_train.run_state import read_rows
from occmatch_train.run_summary import (
    aggregate_table,
    expert_reference,
    markdown_table,
    plot_runs,
    plot_sinkhorn,
    summarize_runs,
)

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
    from occmatch_train.methods import method_of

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
    from occmatch_train.run_summary import run_summary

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


def _evaluated(path, *, seed=0, evaluated=True, policy=True):
    run = _run(path, SIL_COLUMNS, 3, {"env_id": "Hopper-v5", "cost": "learned", "seed": seed})
    if evaluated:
        ev = {**dict.fromkeys(HEADLINE_FIELDS, 0.1), "iteration": 2}
        (run / "evaluation.json").write_text(json.dumps(ev))
    if policy:
        (run / "policy.pt").write_bytes(b"")
    return run


def _command_works(command, run_dir):
    """``command`` is ``python -m occmatch_train evaluate DIR``, parsed as that command."""
    import shlex

    from occmatch_train.cli import build_parser

    words = shlex.split(command)
    assert words[:3] == ["python", "-m", "occmatch_train"], command
    ns, extra = build_parser()[0].parse_known_args(words[3:])
    assert not extra and ns.command == "evaluate"
    assert Path(getattr(ns, "run_dir_positional", getattr(ns, "run_dir", ""))) == run_dir


def test_summarize_finds_the_evaluated_runs_below_a_parent_directory(tmp_path, capsys):
    parent = tmp_path / "runs" / "sil"
    _evaluated(parent / "b-seed1", seed=1)
    _evaluated(parent / "a-seed0", seed=0)
    _evaluated(parent / "deeper" / "c-seed2", seed=2)
    _evaluated(parent / "waiting-seed3", evaluated=False)  # not evaluated yet
    _evaluated(parent / "stopped-seed4", evaluated=False, policy=False)  # no policy kept
    (parent / "a-seed0" / "snapshots").mkdir()  # a run's own subdirectory is not searched
    rows = summarize_runs([parent])
    assert [r["run"] for r in rows] == ["a-seed0", "b-seed1", "deeper/c-seed2"]
    assert [r["seed"] for r in rows] == [0, 1, 2]
    # a run given itself keeps its directory name; a run given twice counts once
    assert [r["run"] for r in summarize_runs([parent / "b-seed1", parent])] == [
        "b-seed1",
        "a-seed0",
        "deeper/c-seed2",
    ]
    assert main(["summarize", "--runs", str(parent)]) == 0
    out, err = capsys.readouterr()
    assert out.count("| a-seed0 |") == 1 and "| deeper/c-seed2 |" in out
    # the runs left out are named, with an evaluate command that works for one of them
    assert err.count("\n") == 1 and "left out 2 run directories" in err
    assert str(parent / "stopped-seed4") in err and "keep no policy" in err
    command = err.split("evaluate them first: ")[1].split(" and likewise")[0].split(";")[0]
    _command_works(command.strip(), parent / "waiting-seed3")


def test_summarize_errors_name_the_directory_and_a_command_that_works(tmp_path, capsys):
    parent = tmp_path / "runs"
    waiting = _evaluated(parent / "sil" / "waiting", evaluated=False)
    with pytest.raises(FileNotFoundError, match="no evaluated run under") as info:
        summarize_runs([parent])
    _command_works(str(info.value).split("evaluate it first: ")[1], waiting)
    with pytest.raises(FileNotFoundError, match="does not exist: evaluate it first") as info:
        summarize_runs([waiting])
    _command_works(str(info.value).split("evaluate it first: ")[1], waiting)
    stopped = _evaluated(tmp_path / "stopped", evaluated=False, policy=False)
    with pytest.raises(FileNotFoundError, match="it keeps no policy to evaluate"):
        summarize_runs([stopped])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no run directory"):
        summarize_runs([tmp_path / "empty"])
    for bad in (tmp_path / "nowhere", tmp_path / "empty"):
        assert main(["summarize", "--runs", str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and str(bad) in err


def test_summarize_help_says_required_once_and_shows_no_empty_default(capsys):
    for command in ("summarize", "plot-progress", "plot-diagnostics"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        runs = text.split("--runs STR [STR ...]")[-1].split(" --")[0]
        assert "(default: )" not in runs and runs.count("required") == 1, runs


def _progress(path, rows, config):
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps(config))
    with open(path / "progress.jsonl", "w") as f:
        for i, row in enumerate(rows):
            base = dict.fromkeys(SIL_COLUMNS, 0.1)
            f.write(json.dumps({**base, "iteration": i, "env_steps": 1000 * (i + 1), **row}) + "\n")
    return path


def test_plot_runs_marks_the_test_return_and_keeps_its_log_axis_positive(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from tests.occmatch_train.figures import drawn_figures, overlapping_titles, plotted_y

    config = {"env_id": "Hopper-v5", "cost": "learned"}
    distances = [1.0, 0.1, 0.01, 0.0]  # a decade apart, and a zero a log axis cannot show
    a = _progress(tmp_path / "a", [{"return_mean": 100.0 * i, "sinkhorn_fixed": d}
                                   for i, d in enumerate(distances)], config)  # fmt: skip
    b = _progress(tmp_path / "b", [{"return_mean": 50.0 * i} for i in range(3)], config)
    (a / "evaluation.json").write_text(json.dumps({"return_mean": 2500.0, "env_steps": 4000}))
    saved = drawn_figures(monkeypatch, reports)
    plot_runs([a, b], tmp_path / "p.png", labels=["A", "B"])
    ((fig, renderer),) = saved
    ret, dist = fig.axes
    stars = [line for line in ret.get_lines() if line.get_marker() == "*" and len(line.get_xdata())]
    (star,) = stars  # run b has no evaluation.json
    assert list(star.get_xdata()) == [0.004] and list(star.get_ydata()) == [2500.0]
    assert star.get_color() == ret.get_lines()[0].get_color()  # run a's colour
    names = [t.get_text() for t in ret.get_legend().get_texts()]
    assert names[:2] == ["A", "B"] and "test episodes' return" in names
    assert "expert (Hopper-v5)" in names
    assert dist.get_yscale() == "log"
    y = plotted_y(dist)
    assert y.size == 3 + 3 and (y > 0).all()  # run a's zero left out, run b's three 0.1
    assert overlapping_titles(fig, renderer) == []
    for axis in (ret, dist):
        assert axis.get_xlabel() and axis.get_ylabel() and axis.get_title()


def test_plot_runs_without_evaluations_marks_nothing(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from tests.occmatch_train.figures import drawn_figures

    run = _progress(tmp_path / "r", [{"return_mean": 10.0}, {"return_mean": 20.0}], {})
    (run / "evaluation.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"evaluation\.json' is not valid JSON"):
        plot_runs([run], tmp_path / "p.png")
    (run / "evaluation.json").unlink()
    saved = drawn_figures(monkeypatch, reports)
    plot_runs([run], tmp_path / "p.png")
    ((fig, _),) = saved
    assert not [line for line in fig.axes[0].get_lines() if line.get_marker() == "*"]


def test_plot_sinkhorn_on_a_log_axis_plots_no_zero(tmp_path, monkeypatch):
    import occmatch_train.run_summary as reports
    from tests.occmatch_train.figures import drawn_figures, overlapping_titles, plotted_y

    fixed = [1.0, 0.1, 0.01, 0.0]
    rows = [
        {"env_steps": 1000 * (i + 1), "return_mean": 100.0 * i, "sinkhorn_fixed": d}
        | {"sinkhorn_learned": 1.2 - 0.1 * i}
        for i, d in enumerate(fixed)
    ]
    saved = drawn_figures(monkeypatch, reports)
    plot_sinkhorn(rows, tmp_path / "s.png", "sil-learned Hopper-v5")
    ((fig, renderer),) = saved
    dist, ret = fig.axes
    assert dist.get_yscale() == "log"
    y = plotted_y(dist)
    assert y.size == 3 + 4 and (y > 0).all()  # the fixed cost's zero left out
    assert [t.get_text() for t in dist.get_legend().get_texts()] == ["fixed cosine cost", "learned"]
    assert [t.get_text() for t in ret.get_legend().get_texts()] == ["learner", "expert"]
    assert overlapping_titles(fig, renderer) == []


def test_run_summary_says_what_this_runs_columns_did():
    # before: a fixed text said sinkhorn_learned "tends to rise", in runs where it fell
    from occmatch_train.cli import make_config
    from occmatch_train.config import SILConfig
    from occmatch_train.run_summary import run_summary

    cfg = make_config(SILConfig, trajectories=4)
    evaluation = {"return_mean": 900.0, "sinkhorn_mean": 0.3, "episodes": 10, "output": "e.json"}
    keys = ("return_mean", "length_mean", "sinkhorn_fixed", "sinkhorn_learned")
    rows = [dict(zip(keys, (100.0, 40.0, 0.9, 1.96), strict=True)),
            dict(zip(keys, (1129.0, 300.0, 0.4, 1.5), strict=True))]  # fmt: skip
    _, text = run_summary(cfg, evaluation, rows)
    assert "sinkhorn_fixed fell from 0.9000 to 0.4000" in text
    assert "sinkhorn_learned fell from 1.9600 to 1.5000" in text
    assert "tends to rise" not in text
    assert "returned 1129.0 over 300 steps" in text and "policy's mean" in text
    assert "sinkhorn_trained is the distance the rewards came from: sinkhorn_learned" in text
    fixed = make_config(SILConfig, trajectories=4, cost="fixed", reward_form="paper")
    _, text = run_summary(fixed, evaluation, rows)
    assert "came from: sinkhorn_fixed." in text
