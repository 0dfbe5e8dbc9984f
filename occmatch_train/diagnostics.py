"""Per-iteration diagnostics of imitation runs: one panel per logged quantity.

:func:`plot_diagnostics` (the ``plot-diagnostics`` command) overlays any runs on a
grid of panels, one per entry of :data:`PANELS` that at least one of the runs logs,
against environment steps. It is meant for questions such as why some seeds of a
method settle on a gait that falls: the episode-length percentiles, the learned and
fixed distances, the critic's loss and feature norms, the reward before and after
scaling and how much of it is clipped, the value function's fit, the TRPO step (KL and
the line search's step fraction) and the policy's entropy, side by side.
"""

from __future__ import annotations

import math

import numpy as np

from .run_summary import expert_reference, load_runs, pyplot, save_figure

__all__ = ["PANELS", "main", "plot_diagnostics"]

#: The panels, in order: (title, progress columns drawn in it, y-axis label). A panel
#: with several columns draws them in one colour per run with different line styles
#: (solid, dashed, dotted, in the order given).
PANELS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("Return (training episodes)", ("return_mean",), "return"),
    ("Episode length p10 / p50 / p90", ("length_p10", "length_p50", "length_p90"), "steps"),
    ("Mean episode length", ("length_mean",), "steps"),
    ("Sinkhorn distance, learned cost", ("sinkhorn_learned",), "distance"),
    ("Sinkhorn distance, fixed cost", ("sinkhorn_fixed",), "distance"),
    ("Sinkhorn distance of the training solves", ("sinkhorn_trained",), "distance"),
    ("Critic loss", ("critic_loss",), "loss"),
    (
        "Critic feature norm: expert / learner",
        ("critic_norm_expert", "critic_norm_learner"),
        "mean norm",
    ),
    ("Raw reward: mean / std", ("reward_raw_mean", "reward_raw_std"), "reward"),
    ("Reward scale (running std)", ("reward_std",), "std"),
    ("Scaled reward mean", ("reward_scaled_mean",), "reward / running std"),
    ("Rewards at the clip", ("reward_clip_fraction",), "fraction"),
    (
        "Discriminator accuracy: learner / expert",
        ("disc_acc_learner", "disc_acc_expert"),
        "accuracy",
    ),
    ("Value loss", ("value_loss",), "loss"),
    ("Explained variance", ("explained_variance",), "explained variance"),
    ("KL of the TRPO step", ("kl",), "KL"),
    ("Line-search step fraction", ("step_fraction",), "fraction"),
    ("Policy entropy", ("entropy",), "nats"),
)
_STYLES = ("-", "--", ":")


def plot_diagnostics(run_dirs, output, labels=None, title: str | None = None) -> tuple:
    """Draw the diagnostic panels of runs (any trainer) into one PNG.

    Each panel of :data:`PANELS` that some run logs is drawn, one line (colour) per
    run, against environment steps in millions; the return panel carries the bundled
    expert's deterministic return as a dashed line where one is known. Columns a run
    does not log, or logs as NaN (e.g. the learned distance of a fixed-cost run), are
    left out of its lines. The figure's legend, under the panels, gives each run's
    colour (and the expert's line); a panel of several columns has a legend of its own
    naming the column of each line style.

    Parameters
    ----------
    run_dirs, output, labels
        As for :func:`~occmatch_train.run_summary.plot_runs`.
    title : str, optional
        Figure title (default: the environments of the runs).

    Returns
    -------
    path : pathlib.Path
        The written PNG.
    panels : list of str
        The titles of the panels drawn, in order.

    Raises
    ------
    ValueError
        No run directory, a run without progress rows, or runs that log none of the
        panels' columns.
    """
    from matplotlib.lines import Line2D

    plt = pyplot()
    runs = [(label, rows, cfg) for _, label, rows, cfg in load_runs(run_dirs, labels)]
    logged = set().union(*(rows[0].keys() for _, rows, _ in runs))
    panels = [p for p in PANELS if any(c in logged for c in p[1])]
    if not panels:
        raise ValueError("the runs log none of the diagnostic columns")
    ncols = 3 if len(panels) > 4 else len(panels)
    nrows = math.ceil(len(panels) / ncols)
    # constrained layout keeps the suptitle, the panel titles and the legend strip apart
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(4.6 * ncols, 3.0 * nrows + 0.8),
        squeeze=False,
        layout="constrained",
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    envs = sorted({cfg.get("env_id", "?") for *_, cfg in runs})
    expert_drawn = False
    for ax, (panel_title, columns, ylabel) in zip(axes.flat, panels, strict=False):
        styles_drawn = {}
        for k, (label, rows, _) in enumerate(runs):
            steps = np.array([r["env_steps"] for r in rows], dtype=float) / 1e6
            for column, style in zip(columns, _STYLES, strict=False):
                if column not in rows[0]:
                    continue
                y = np.array([r.get(column, np.nan) for r in rows], dtype=float)
                if np.isnan(y).all():
                    continue
                name = label if len(columns) == 1 else f"{label}: {column}"
                ax.plot(steps, y, style, color=colours[k % len(colours)], lw=1.0, label=name)
                styles_drawn[column] = style
        if len(columns) > 1 and styles_drawn:
            # which line style is which column (the colours are the runs, in the
            # figure's legend)
            keys = [
                Line2D([], [], color="0.3", ls=styles_drawn[c], lw=1.0, label=c)
                for c in columns
                if c in styles_drawn
            ]
            ax.legend(handles=keys, fontsize=7, loc="best")
        if columns == ("return_mean",):
            for env_id in envs:
                ref = expert_reference(env_id)
                if ref is not None:
                    ax.axhline(ref["return_mean"], color="k", ls="--", lw=1, label="expert")
                    expert_drawn = True
        ax.set_title(panel_title, fontsize=10)
        ax.set_xlabel("environment steps (millions)")
        if ylabel:
            ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    # the figure's legend: one colour per run, and the expert's line where drawn
    handles = [
        Line2D([], [], color=colours[k % len(colours)], lw=1.0, label=label)
        for k, (label, _, _) in enumerate(runs)
    ]
    if expert_drawn:
        handles.append(Line2D([], [], color="k", ls="--", lw=1, label="expert"))
    fig.suptitle(title or ", ".join(envs))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8)
    return save_figure(fig, output), [p[0] for p in panels]


def main(cfg) -> int:
    """The ``plot-diagnostics`` command: draw the panels, print the PNG's path.

    Returns
    -------
    int
        0.
    """
    path, _ = plot_diagnostics(cfg.runs, cfg.output, cfg.labels or None, cfg.title)
    print(path)
    return 0
