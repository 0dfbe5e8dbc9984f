"""Diagnostic panels of run directories."""

from __future__ import annotations

import json

import pytest

from occmatch_train.diagnostics import PANELS, plot_diagnostics


def _run(tmp_path, name, columns, n=5):
    d = tmp_path / name
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"env_id": "Hopper-v5", "seed": 0}))
    with open(d / "progress.jsonl", "w") as f:
        for i in range(n):
            row = {"iteration": i, "env_steps": 1000 * (i + 1)}
            row.update(
                {c: (float("nan") if c == "sinkhorn_learned" else float(i)) for c in columns}
            )
            f.write(json.dumps(row) + "\n")
    return d


def test_draws_the_panels_some_run_logs(tmp_path):
    sil = _run(tmp_path, "sil", ["return_mean", "sinkhorn_fixed", "length_p50", "critic_loss"])
    gail = _run(tmp_path, "gail", ["return_mean", "disc_acc_learner", "disc_acc_expert"])
    out = tmp_path / "fig" / "diag.png"
    path, panels = plot_diagnostics([sil, gail], out, labels=["SIL", "GAIL"])
    assert path == out and out.stat().st_size > 10_000
    logged = {"return_mean", "sinkhorn_fixed", "length_p50", "critic_loss"}
    logged |= {"disc_acc_learner", "disc_acc_expert"}
    expected = [title for title, cols, _ in PANELS if set(cols) & logged]
    assert panels == expected
    assert "Critic feature norm: expert / learner" not in panels


def test_a_column_logged_as_nan_only_is_drawn_for_no_run(tmp_path):
    # a fixed-cost SIL run logs sinkhorn_learned as NaN: its panel exists, empty
    run = _run(tmp_path, "fixed", ["return_mean", "sinkhorn_learned"])
    _, panels = plot_diagnostics([run], tmp_path / "d.png")
    assert "Sinkhorn distance, learned cost" in panels


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="run_dirs"):
        plot_diagnostics([], tmp_path / "d.png")
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "config.json").write_text("{}")
    (empty / "progress.jsonl").write_text("")
    with pytest.raises(ValueError, match="no progress rows"):
        plot_diagnostics([empty], tmp_path / "d.png")
    other = _run(tmp_path, "other", ["something_else"])
    with pytest.raises(ValueError, match="none of the diagnostic columns"):
        plot_diagnostics([other], tmp_path / "d.png")


def test_plot_diagnostics_command(tmp_path, capsys):
    from occmatch_train.__main__ import main

    run = _run(tmp_path, "sil", ["return_mean", "kl"])
    png = tmp_path / "d.png"
    assert main(["plot-diagnostics", "--runs", str(run), "--output", str(png)]) == 0
    assert capsys.readouterr().out.strip() == str(png) and png.is_file()
    with pytest.raises(SystemExit) as info:
        main(["plot-diagnostics"])
    assert info.value.code == 2 and "runs is required" in capsys.readouterr().err
