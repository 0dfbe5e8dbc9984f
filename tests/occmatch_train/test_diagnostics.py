"""Diagnostic panels of run directories."""

from __future__ import annotations

import json

import pytest

from occmatch_train.diagnostics import PANELS, plot_diagnostics
from tests.occmatch_train.figures import drawn_figures, overlapping_titles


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


def test_titles_do_not_overlap_and_multi_line_panels_name_their_lines(tmp_path, monkeypatch):
    import occmatch_train.diagnostics as diagnostics

    every = [c for _, columns, _ in PANELS for c in columns]
    runs = [_run(tmp_path, name, every) for name in ("a", "b")]
    saved = drawn_figures(monkeypatch, diagnostics)
    _, panels = plot_diagnostics(runs, tmp_path / "d.png", labels=["run a", "run b"])
    ((fig, renderer),) = saved
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in shown] == panels
    assert fig.get_suptitle() == "Hopper-v5" and overlapping_titles(fig, renderer) == []
    for ax in shown:
        assert ax.get_xlabel() and ax.get_ylabel(), ax.get_title()
    for ax, (_, columns, _) in zip(shown, PANELS, strict=True):
        legend = ax.get_legend()
        if len(columns) > 1:
            assert [t.get_text() for t in legend.get_texts()] == list(columns)
            styles = [h.get_linestyle() for h in legend.legend_handles]
            assert len(set(styles)) == len(columns)
        else:
            assert legend is None
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["run a", "run b", "expert"]
    # the figure's legend under the panels, not over them
    bottom = min(ax.get_window_extent(renderer).y0 for ax in shown)
    assert legend.get_window_extent(renderer).y1 <= bottom
