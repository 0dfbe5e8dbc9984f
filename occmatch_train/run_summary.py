"""Summaries of run directories: training-curve figures, summary tables, the run summary.

This module reads runs one by one (a sweep's tables are :mod:`occmatch_train.sweep_report`),
through :mod:`occmatch_train.run_state`: the one progress schema of
:mod:`occmatch_train.run` (``progress.jsonl`` if intact, else ``progress.csv``) and the
``evaluation.json`` of :mod:`occmatch_train.evaluation`:

- :func:`plot_runs` (``plot-progress``): return against environment steps for any runs,
  with the expert's return as a reference line and each evaluated run's test return
  marked at its last step, and the fixed-cost Sinkhorn distance for runs that log it;
- :func:`plot_sinkhorn`: one SIL run's distances (learned and fixed cost) and return;
- :func:`find_run_dirs`, :func:`summarize_runs` / :func:`markdown_table` /
  :func:`aggregate_table` (``summarize``): the evaluated runs given or found below the
  directories given, one row per evaluated run, flagging an ``evaluation.json`` older than
  the run's last iteration, then one row per method over its runs (mean, interquartile
  mean and a bootstrap interval, :func:`occmatch.aggregate`);
- :func:`run_summary`: the few lines that end an imitation run, beside the expert.

Figures always have a title and labelled axes; a log scale is used only where the
plotted values span more than a decade.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import sys
from pathlib import Path

import numpy as np

from .config import bundled_data_dir
from .methods import method_of
from .run_state import (
    CONFIG_FILE,
    EVALUATION_FILE,
    HEADLINE_FIELDS,
    has_checkpoint,
    has_policy,
    is_current,
    load_json,
    read_config,
    read_rows,
)

__all__ = [
    "aggregate_table",
    "expert_reference",
    "find_run_dirs",
    "load_runs",
    "markdown_table",
    "paths_and_labels",
    "plot_runs",
    "plot_sinkhorn",
    "pyplot",
    "run_summary",
    "save_figure",
    "summarize_runs",
]


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, output) -> Path:
    """Write ``fig`` to the PNG ``output`` (parents created), close it, return the path.

    Returns
    -------
    pathlib.Path
    """
    output = Path(output)
    if output.suffix.lower() != ".png":
        raise ValueError(f"output must be a .png file, got {str(output)!r}")
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output)
    pyplot().close(fig)
    return output


def paths_and_labels(paths, labels, name, default_label) -> tuple[list[Path], list[str]]:
    """``paths`` as Paths and one legend label each (``default_label(path)`` if none).

    Returns
    -------
    paths : list of pathlib.Path
    labels : list of str

    Raises
    ------
    ValueError
        Naming ``name`` when ``paths`` is empty or the counts differ.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError(f"{name} must name at least one path")
    labels = list(labels) if labels else [default_label(p) for p in paths]
    if len(labels) != len(paths):
        raise ValueError(f"labels has {len(labels)} entries for {len(paths)} {name}")
    return paths, labels


def expert_reference(env_id: str) -> dict | None:
    """The bundled expert's measured return and metric floor for ``env_id``.

    Returns
    -------
    dict or None
        ``return_mean`` (deterministic return over its evaluation episodes) and, where
        recorded, ``floor`` (the bundled ``metric-floor-heldout.json``: the expert's own
        test episodes scored against the held-out demonstrations, the protocol every run
        is scored by) and ``floor_in_sample`` (``metric-floor.json``: against its first
        demonstrations, the in-sample protocol); None without a bundled expert.
    """
    d = bundled_data_dir(env_id)
    if not (d / "expert.json").is_file():
        return None
    ref = {"return_mean": json.loads((d / "expert.json").read_text())["evaluation"]["return_mean"]}
    for key, name in (
        ("floor", "metric-floor-heldout.json"),
        ("floor_in_sample", "metric-floor.json"),
    ):
        if (d / name).is_file():
            ref[key] = json.loads((d / name).read_text())
    return ref


def floor_of(ref: dict, evaluation: dict) -> dict | None:
    """The expert's floor scored against the same expert set as ``evaluation``, if any."""
    if evaluation.get("protocol", "in-sample") == "held-out":
        floor = ref.get("floor")
        same = floor is not None and all(
            floor["expert"].get(k) == evaluation["expert"].get(k)
            for k in ("demos", "indices", "subsample_every", "subsample_seed")
        )
        return floor if same else None
    floor = ref.get("floor_in_sample")
    trajectories = evaluation.get("expert", {}).get("trajectories")
    return floor if floor is not None and floor["expert"]["trajectories"] == trajectories else None


def load_runs(run_dirs, labels=None) -> list[tuple[Path, str, list[dict], dict]]:
    """The runs to plot: directory, legend label, progress rows and config of each.

    Labels default to the directory names (:func:`paths_and_labels`).

    Returns
    -------
    list of (pathlib.Path, str, list of dict, dict)

    Raises
    ------
    ValueError
        Labels that do not match the runs, or a run without progress rows.
    """
    run_dirs, labels = paths_and_labels(run_dirs, labels, "run_dirs", lambda d: d.name)
    runs = [
        (d, label, read_rows(d), read_config(d)) for d, label in zip(run_dirs, labels, strict=True)
    ]
    for d, _, rows, _ in runs:
        if not rows:
            raise ValueError(f"{str(d)!r} has no progress rows yet")
    return runs


def _log_scale_if_wide(ax, values) -> None:
    """A log y axis where the positive ``values`` span more than a decade; its lines then
    leave out their non-positive points (which a log axis cannot show)."""
    v = np.asarray([x for x in values if np.isfinite(x) and x > 0])
    if v.size and v.max() > 10 * v.min():
        for line in ax.get_lines():
            y = np.asarray(line.get_ydata(), dtype=float)
            if (y <= 0).any():
                line.set_ydata(np.where(y > 0, y, np.nan))
        ax.set_yscale("log")


def plot_sinkhorn(rows: list[dict], output, title: str) -> Path:
    """Plot one SIL run: Sinkhorn distances (learned and fixed cost) and return.

    The left panel draws ``sinkhorn_fixed`` and ``sinkhorn_learned`` and, dashed,
    ``sinkhorn_trained`` where it differs from both (the fixed cost's absorbing form).

    Parameters
    ----------
    rows : list of dict
        Progress rows with ``env_steps``, ``sinkhorn_learned``, ``sinkhorn_fixed``,
        ``return_mean`` and, optionally, ``sinkhorn_trained``.
    output : path-like
        PNG file to write.
    title : str

    Returns
    -------
    pathlib.Path
        The written PNG path.
    """
    plt = pyplot()
    if not rows:
        raise ValueError("rows must hold at least one progress row")
    steps = np.array([r["env_steps"] for r in rows], dtype=float) / 1e6
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.6, 3.6), dpi=110)
    shown, drawn = [], []
    curves = (
        ("sinkhorn_fixed", "fixed cosine cost", "-"),
        ("sinkhorn_learned", "learned", "-"),
        ("sinkhorn_trained", "the training solves", "--"),
    )
    for key, label, style in curves:
        y = np.array([r.get(key, np.nan) for r in rows], dtype=float)
        # (the training solves' distance is drawn only where it is a curve of its own:
        # the fixed cost's absorbing form; otherwise it equals one drawn already)
        if np.isfinite(y).any() and not any(np.array_equal(y, d, equal_nan=True) for d in drawn):
            ax.plot(steps, y, style, label=label)
            shown.extend(y)
            drawn.append(y)
    _log_scale_if_wide(ax, shown)
    ax.set_title("Sinkhorn distance (training pairs)")
    ax.set_ylabel("Sinkhorn distance")
    ax.legend(loc="upper right")
    ax2.plot(steps, [r["return_mean"] for r in rows], color="tab:green", label="learner")
    env_id = title.split()[-1]
    ref = expert_reference(env_id)
    if ref is not None:
        ax2.axhline(ref["return_mean"], color="k", ls="--", lw=1, label="expert")
    ax2.set_title("Return (training episodes)")
    ax2.set_ylabel("environment return")
    ax2.legend(loc="lower right")
    for a in (ax, ax2):
        a.set_xlabel("environment steps (millions)")
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, output)


def _test_return(run_dir: Path) -> tuple[float | None, float] | None:
    """The environment steps and return mean of a run's ``evaluation.json``, if any."""
    path = run_dir / EVALUATION_FILE
    if not path.is_file():
        return None
    ev = load_json(path)
    if not isinstance(ev, dict) or not isinstance(ev.get("return_mean"), (int, float)):
        return None
    steps = ev.get("env_steps")
    return (float(steps) if isinstance(steps, (int, float)) else None), float(ev["return_mean"])


def plot_runs(run_dirs, output, labels=None, title: str | None = None) -> Path:
    """Overlay the training curves of runs (any trainer), with the expert's return.

    The left panel is the mean training return against environment steps, with a
    dashed line at the bundled expert's deterministic return for each environment
    shown, and a star in the run's colour at the test episodes' return of each run
    that has an ``evaluation.json`` (its ``return_mean``, at the environment steps of
    the policy it scored, else at the run's last step); when any run logs
    ``sinkhorn_fixed`` (SIL), a right panel shows that distance.

    Parameters
    ----------
    run_dirs : sequence of path-like
        Run directories holding ``progress.jsonl`` or ``progress.csv`` and
        ``config.json``.
    output : path-like
        PNG file to write.
    labels : sequence of str, optional
        Legend labels (default: directory names).
    title : str, optional
        Default: the environments plotted.

    Returns
    -------
    pathlib.Path
        The written PNG path.
    """
    plt = pyplot()
    runs = load_runs(run_dirs, labels)
    sinkhorn = any("sinkhorn_fixed" in rows[0] for _, _, rows, _ in runs)
    fig, axes = plt.subplots(1, 2 if sinkhorn else 1, figsize=(10.4 if sinkhorn else 6.4, 3.8))
    ax = axes[0] if sinkhorn else axes
    envs = sorted({cfg.get("env_id", "?") for *_, cfg in runs})
    shown = []
    # more runs than the default cycle's 10 colours: 20 distinct ones
    cycle = plt.get_cmap("tab20").colors if len(runs) > 10 else [None]
    colours = [cycle[k % len(cycle)] for k in range(len(runs))]
    tested = False
    for (d, label, rows, _), colour in zip(runs, colours, strict=True):
        steps = np.array([r["env_steps"] for r in rows], dtype=float) / 1e6
        (line,) = ax.plot(steps, [r["return_mean"] for r in rows], label=label, color=colour)
        test = _test_return(d)
        if test is not None:
            at, value = test
            at = steps[-1] if at is None else at / 1e6
            ax.plot([at], [value], "*", color=line.get_color(), ms=11, mec="k", mew=0.6)
            tested = True
        if sinkhorn and "sinkhorn_fixed" in rows[0]:
            y = [r["sinkhorn_fixed"] for r in rows]
            axes[1].plot(steps, y, label=label, color=colour)
            shown.extend(y)
    for env_id in envs:
        ref = expert_reference(env_id)
        if ref is not None:
            ax.axhline(ref["return_mean"], color="k", ls="--", lw=1, label=f"expert ({env_id})")
    if tested:  # one legend entry for the runs' markers (each in its run's colour)
        ax.plot([], [], "*", color="0.6", ms=11, mec="k", mew=0.6, label="test episodes' return")
    ax.set_title("Return (training episodes)")
    ax.set_ylabel("environment return")
    outside = len(runs) > 6  # many runs: the legend beside the panels, not over the curves
    if outside:
        fig.set_figwidth(fig.get_figwidth() + 2.2)
        fig.legend(*ax.get_legend_handles_labels(), loc="center right", fontsize=8)
    else:
        ax.legend(loc="lower right", fontsize=8)
    if sinkhorn:
        axes[1].set_title("Sinkhorn distance, fixed cosine cost")
        axes[1].set_ylabel("Sinkhorn distance (training pairs)")
        _log_scale_if_wide(axes[1], shown)
    for a in np.atleast_1d(axes):
        a.set_xlabel("environment steps (millions)")
        a.grid(alpha=0.3)
    fig.suptitle(title or ", ".join(envs))
    fig.tight_layout(rect=(0, 0, 1 - 2.2 / fig.get_figwidth(), 1) if outside else None)
    return save_figure(fig, output)


def _evaluate_hint(run_dirs: list[Path]) -> str:
    """How to evaluate the (sorted, unevaluated) ``run_dirs``: a command that works."""
    kept = [d for d in run_dirs if has_policy(d) or has_checkpoint(d)]
    parts = []
    if kept:
        first = f"python -m occmatch_train evaluate {shlex.quote(str(kept[0]))}"
        parts.append(f"evaluate {'it' if len(run_dirs) == 1 else 'them'} first: {first}")
        if len(kept) > 1:
            parts[-1] += f" and likewise the other {len(kept) - 1}"
    if len(kept) < len(run_dirs):
        none = len(run_dirs) - len(kept)
        which = (
            "it keeps"
            if len(run_dirs) == 1
            else "none of them keeps"
            if none == len(run_dirs)
            else f"{none} of them keep"
        )
        parts.append(f"{which} no policy to evaluate (neither policy.pt nor checkpoint.pt)")
    return "; ".join(parts)


def find_run_dirs(paths) -> tuple[list[tuple[Path, str]], list[Path]]:
    """The run directories given, and those found below the other directories given.

    A run directory holds ``config.json``; an evaluated one also ``evaluation.json``.
    A path that is not a run directory is searched recursively (not below the run
    directories found in it), so ``runs/sil`` or a sweep's storage stands for every run
    it holds.

    Parameters
    ----------
    paths : sequence of path-like
        Run directories, or directories holding them at any depth.

    Returns
    -------
    evaluated : list of (pathlib.Path, str)
        Each evaluated run once, in the order given, those found below one path sorted
        by their path: the directory, and its name for a table (the directory name for a
        run given itself; for a run found below a path, its path relative to that one,
        with ``/`` separators, such as ``budget-study/v2-learned-traj4-seed0``).
    unevaluated : list of pathlib.Path
        The run directories found below a path that have no ``evaluation.json`` (sorted;
        a run directory given itself without one is an error).

    Raises
    ------
    FileNotFoundError
        When a path does not exist or is not a directory; when a run directory given
        itself has no ``evaluation.json`` (the message gives the ``evaluate`` command for
        it); when a directory holds no evaluated run (the message gives the ``evaluate``
        command of its first unevaluated run, if it has any).
    """
    evaluated: list[tuple[Path, str]] = []
    unevaluated: list[Path] = []
    for top in map(Path, paths):
        if not top.is_dir():
            what = "is not a directory" if top.exists() else "does not exist"
            raise FileNotFoundError(f"{str(top)!r} {what}")
        if (top / EVALUATION_FILE).is_file():
            evaluated.append((top, top.name))
            continue
        if (top / CONFIG_FILE).is_file():
            raise FileNotFoundError(
                f"{str(top / 'evaluation.json')!r} does not exist: {_evaluate_hint([top])}"
            )
        found, bare = [], []
        for root, dirs, files in os.walk(top):
            here = Path(root)
            if EVALUATION_FILE in files:
                found.append(here)
            elif CONFIG_FILE in files:
                bare.append(here)
            else:
                continue
            dirs.clear()  # a run directory's own subdirectories hold no other runs
        if not found:
            raise FileNotFoundError(
                f"no evaluated run under {str(top)!r}: "
                + (
                    f"its {len(bare)} run director{'y has' if len(bare) == 1 else 'ies have'} "
                    f"no evaluation.json; {_evaluate_hint(sorted(bare))}"
                    if bare
                    else "it holds no run directory (one with config.json)"
                )
            )
        evaluated += [(d, d.relative_to(top).as_posix()) for d in sorted(found)]
        unevaluated += sorted(bare)
    seen: set[Path] = set()
    unique = []
    for d, name in evaluated:
        if d.resolve() not in seen:
            seen.add(d.resolve())
            unique.append((d, name))
    return unique, unevaluated


def summarize_runs(run_dirs) -> list[dict]:
    """One summary row per evaluated run: test metrics, budget and reward-step share.

    Parameters
    ----------
    run_dirs : sequence of path-like
        Run directories holding ``evaluation.json``, ``config.json`` and a progress log,
        or directories holding them at any depth (:func:`find_run_dirs`: the evaluated
        runs below, sorted; runs without ``evaluation.json`` below them are left out).

    Returns
    -------
    list of dict
        Per run: ``run`` (directory name; for a run found below a directory given, its
        path relative to that directory), ``method``
        (:func:`occmatch_train.methods.method_of`), ``env_id``,
        ``cost`` (SIL; else ``-``),
        ``seed``, ``trajectories`` (SIL; else None), ``return_mean``, ``return_std``,
        ``sinkhorn_mean``, ``sinkhorn_std``, ``sinkhorn_all_trajectories``,
        ``wasserstein_pooled``, ``mmd_pooled``, ``iterations``, ``env_steps``,
        ``wall_s`` (training time as logged), ``overhead`` (the reward step's share of
        the iteration time, excluding the monitoring solve), ``overhead_last`` (the same
        over the last 10 iterations), ``overhead_max`` (its largest share in one
        iteration), ``return_pct`` (the test return as a percentage of the bundled
        expert's deterministic return; None without a bundled expert), ``steps_to_90``
        (the environment steps at which the mean training return first reached 90% of
        the bundled expert's deterministic return; None if it never did, for runs
        without rollouts and without a bundled expert) and ``stale`` (True when
        ``evaluation.json`` is of an earlier iteration than the last logged one).

    Raises
    ------
    FileNotFoundError
        As :func:`find_run_dirs`, or if a run directory lacks a needed file.
    ValueError
        If a run has no progress rows.
    """
    out = []
    for d, name in find_run_dirs(run_dirs)[0]:
        ev, cfg, rows = load_json(d / EVALUATION_FILE), read_config(d), read_rows(d)
        if not rows:
            raise ValueError(f"{str(d)!r} has no progress rows")
        # runs without rollouts (BC) have no reward step: their share is nan
        reward = np.array(
            [r.get("time_reward_s", np.nan) - r.get("time_monitor_s", 0.0) for r in rows]
        )
        total = np.array([r["time_iteration_s"] for r in rows])
        ref = expert_reference(cfg.get("env_id", "?"))
        steps_to_90 = None
        pct = None if ref is None else 100.0 * float(ev["return_mean"]) / ref["return_mean"]
        if ref is not None and "return_mean" in rows[0]:
            reached = [r for r in rows if r["return_mean"] >= 0.9 * ref["return_mean"]]
            steps_to_90 = int(reached[0]["env_steps"]) if reached else None
        out.append(
            {
                "run": name,
                "method": method_of(cfg),
                "env_id": cfg.get("env_id", "?"),
                "cost": cfg.get("cost", "-"),
                "seed": cfg.get("seed"),
                "trajectories": cfg.get("trajectories"),
                **{k: ev[k] for k in HEADLINE_FIELDS},
                "iterations": len(rows),
                "env_steps": int(rows[-1].get("env_steps", 0)),
                "wall_s": rows[-1]["wall_s"],
                "overhead": float(reward.sum() / total.sum()),
                "overhead_last": float(reward[-10:].sum() / total[-10:].sum()),
                "overhead_max": float(np.max(reward / total)),
                "return_pct": pct,
                "steps_to_90": steps_to_90,
                "stale": not is_current(ev.get("iteration"), int(rows[-1]["iteration"])),
            }
        )
    return out


def _steps(steps: int | None) -> str:
    """Environment steps as ``1.83M``, or "-" for None."""
    return "-" if steps is None else f"{steps / 1e6:.2f}M"


def _pct(pct: float | None) -> str:
    """A percentage as ``99.0%``, or "-" for None."""
    return "-" if pct is None else f"{pct:.1f}%"


def _share(row: dict) -> str:
    """The reward-step shares of a summary row, or "-" for a run without one (BC)."""
    if np.isnan(row["overhead"]):
        return "-"
    return (
        f"{100 * row['overhead']:.1f}% / {100 * row['overhead_last']:.1f}% / "
        f"{100 * row['overhead_max']:.1f}%"
    )


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table of :func:`summarize_runs` rows.

    Returns
    -------
    str
        Header, separator, one line per row, and a note under the table for every run
        whose evaluation is stale.
    """
    head = (
        "| run | cost | seed | return | % of expert | Sinkhorn metric | all-traj. | Wasserstein "
        "| MMD | iterations | env steps | train return first at 90% of expert | train wall "
        "| reward-step share (all / last 10 / largest) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {r['run']}{' (stale)' if r['stale'] else ''} | {r['cost']} | {r['seed']} | "
        f"{r['return_mean']:.1f} +- {r['return_std']:.1f} | {_pct(r['return_pct'])} | "
        f"{r['sinkhorn_mean']:.4f} +- "
        f"{r['sinkhorn_std']:.4f} | {r['sinkhorn_all_trajectories']:.4f} | "
        f"{r['wasserstein_pooled']:.4f} | {r['mmd_pooled']:.4f} | {r['iterations']} | "
        f"{r['env_steps']:,} | {_steps(r['steps_to_90'])} | {r['wall_s'] / 60:.1f} min | "
        f"{_share(r)} |\n"
        for r in rows
    ]
    notes = [
        f"\n(stale) {r['run']}: evaluation.json is older than the run's last iteration; "
        "re-run evaluate.\n"
        for r in rows
        if r["stale"]
    ]
    return head + "".join(lines) + "".join(notes)


def _column_guide(cfg, rows: list[dict]) -> str:
    """What SIL's per-iteration columns did in this run, first iteration to last."""

    def moved(name: str) -> str | None:
        values = [r[name] for r in rows if name in r and np.isfinite(r[name])]
        if len(values) < 2:
            return None
        a, b = values[0], values[-1]
        verb = "rose" if b > a else "fell" if b < a else "stayed"
        return f"{name} {verb} from {a:.4f} to {b:.4f}"

    fixed, learned = moved("sinkhorn_fixed"), moved("sinkhorn_learned")
    parts = []
    if fixed:
        parts.append(
            f"{fixed} (the paper's metric on the training pairs, fixed cosine cost; lower "
            "is closer)"
        )
    if learned:
        parts.append(
            f"{learned} (the same pairs under the critic's cost, which each critic step "
            "raises: it rises while the critic finds differences and falls when the policy "
            "closes them faster)"
        )
    trained = "sinkhorn_learned" if cfg.cost == "learned" else "sinkhorn_fixed"
    form = cfg.reward_form == "absorbing"
    parts.append(
        f"sinkhorn_trained is the distance the rewards came from: {trained}"
        + (", with an early end's remaining mass at cost 2 (the absorbing form)" if form else "")
    )
    return "In this run: " + "; ".join(parts) + "."


def run_summary(cfg, evaluation: dict, rows: list[dict] | None = None) -> tuple[dict, str]:
    """Where a finished imitation run stands beside the expert, as numbers and as text.

    Parameters
    ----------
    cfg : ImitationConfig or BCConfig
    evaluation : dict
        :func:`~occmatch_train.evaluation.evaluate_run`'s result.
    rows : list of dict, optional
        The run's progress rows: the text then says what its columns did, first
        iteration to last, and compares the training return with the test return.

    Returns
    -------
    summary : dict
        ``return_mean``, ``return_pct_of_expert`` (None without a bundled expert),
        ``sinkhorn_mean``, ``expert_floor`` (the expert's own metric against the same
        expert trajectories: the held-out floor for a held-out score; None where not
        recorded), ``expert_floor_ci`` (its bootstrap interval or None), ``protocol``,
        ``episodes``, ``output``.
    text : str
        Those numbers, what the per-iteration columns mean, and the next command.
    """
    ref = expert_reference(cfg.env_id) or {}
    floor = floor_of(ref, evaluation)
    same_set = floor is not None
    protocol = evaluation.get("protocol", "in-sample")
    summary = {
        "return_mean": evaluation["return_mean"],
        "return_pct_of_expert": (
            100 * evaluation["return_mean"] / ref["return_mean"] if ref else None
        ),
        "sinkhorn_mean": evaluation["sinkhorn_mean"],
        "expert_floor": floor["sinkhorn_mean"] if same_set else None,
        "expert_floor_ci": floor.get("sinkhorn_ci") if same_set else None,
        "protocol": protocol,
        "episodes": evaluation["episodes"],
        "output": evaluation["output"],
    }
    lines = [f"Evaluated on {summary['episodes']} deterministic test episodes:"]
    ret = f"  return          {summary['return_mean']:8.1f}"
    if ref:
        ret += (
            f"  = {summary['return_pct_of_expert']:.0f}% of the expert's {ref['return_mean']:.0f}"
        )
    lines.append(ret)
    metric = f"  Sinkhorn metric {summary['sinkhorn_mean']:8.4f} ({protocol})"
    if same_set:
        ci = summary["expert_floor_ci"]
        within = f" [{ci[0]:.4f}, {ci[1]:.4f}]" if ci else ""
        metric += (
            f"  (the expert's own test episodes against the same demos: "
            f"{floor['sinkhorn_mean']:.4f}{within}; lower is closer)"
        )
    lines.append(metric)
    last = rows[-1] if rows else None
    if last is not None and "return_mean" in last and "length_mean" in last:
        lines.append(
            f"The last iteration's training episodes (sampled actions) returned "
            f"{last['return_mean']:.1f} over {last['length_mean']:.0f} steps; the test "
            f"episodes above act with the policy's mean, so the two differ, most where the "
            f"policy's noise is large or its gait is still unstable."
        )
    if "cost" in dataclasses.asdict(cfg) and rows:
        lines.append(_column_guide(cfg, rows))
    details = f"Details: {summary['output']}."
    pct = summary["return_pct_of_expert"]
    if pct is None or pct < 90:
        details += (
            " Below 90% of the expert: the budget that reaches it on Hopper-v5 is --preset "
            "small (3M steps; docs/sil.md and docs/baselines.md give every method's results "
            "seed by seed)."
        )
    lines.append(details)
    return summary, "\n".join(lines)


def aggregate_table(rows: list[dict], *, seed: int = 0) -> str:
    """Per method (and environment, trajectory count): the runs' return and metric.

    Each group's runs are aggregated with :func:`occmatch.aggregate`: mean +- standard
    deviation over runs, and the interquartile mean with a 95% stratified bootstrap
    interval (Agarwal et al. 2021), for the test return (also as % of the bundled
    expert's) and for the Sinkhorn metric.

    Parameters
    ----------
    rows : list of dict
        :func:`summarize_runs` rows.
    seed : int, default 0
        Seeds the bootstraps.

    Returns
    -------
    str
        A Markdown table, one line per group.
    """
    import occmatch

    groups: dict = {}
    for r in rows:
        groups.setdefault((r["env_id"], r["trajectories"], r["method"]), []).append(r)
    head = (
        "| env | traj. | method | runs | return | return IQM [95% CI] | % of expert | "
        "Sinkhorn metric | metric IQM [95% CI] |\n|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for (env_id, traj, method), runs in sorted(groups.items(), key=str):
        ret = np.array([r["return_mean"] for r in runs])
        met = np.array([r["sinkhorn_mean"] for r in runs])
        a_ret, a_met = occmatch.aggregate(ret, seed=seed), occmatch.aggregate(met, seed=seed)
        ref = expert_reference(env_id)
        pct = f"{100 * ret.mean() / ref['return_mean']:.0f}%" if ref else "-"
        lines.append(
            f"| {env_id} | {traj if traj is not None else '-'} | {method} | {len(runs)} | "
            f"{ret.mean():.0f} +- {ret.std():.0f} | {a_ret.iqm:.0f} [{a_ret.iqm_ci[0]:.0f}, "
            f"{a_ret.iqm_ci[1]:.0f}] | {pct} | {met.mean():.4f} +- {met.std():.4f} | "
            f"{a_met.iqm:.4f} [{a_met.iqm_ci[0]:.4f}, {a_met.iqm_ci[1]:.4f}] |\n"
        )
    return head + "".join(lines)


def summarize_main(cfg) -> int:
    """The ``summarize`` command.

    Prints the tables of the evaluated runs given or found below the directories given
    (:func:`find_run_dirs`), and on stderr one line naming the run directories found
    below them that were left out for want of an ``evaluation.json``.

    Returns
    -------
    int
        0.
    """
    unevaluated = find_run_dirs(cfg.runs)[1]
    rows = summarize_runs(cfg.runs)
    if unevaluated:
        names = ", ".join(str(d) for d in unevaluated)
        print(
            f"summarize: left out {len(unevaluated)} run director"
            f"{'y' if len(unevaluated) == 1 else 'ies'} without evaluation.json ({names}); "
            f"{_evaluate_hint(unevaluated)}",
            file=sys.stderr,
        )
    print(markdown_table(rows))
    print(aggregate_table(rows), end="")
    return 0


def plot_main(cfg) -> int:
    """The ``plot-progress`` command.

    Returns
    -------
    int
        0.
    """
    print(plot_runs(cfg.runs, cfg.output, cfg.labels or None, cfg.title))
    return 0
