"""The ``report`` command: a sweep directory's trials as the paper's tables and figures.

:func:`write_report` reads every run directory under ``SWEEP_DIR/runs/``, first
evaluates those that finished training (``policy.pt``) but have no current
``evaluation.json`` (:func:`occmatch_train.evaluation.evaluate_run`, with the run's
``final_eval_episodes``), and writes into one directory:

- ``table1-sinkhorn.md`` / ``.tex``: the Sinkhorn metric per environment, number of
  expert trajectories and method (BC, GAIL, AIRL, SIL), mean +- standard deviation over
  seeds beside the paper's published values, the best method of each row in bold; then
  the interquartile mean over seeds with a 95% stratified-bootstrap interval
  (:func:`occmatch.aggregate`);
- ``table2-return.md`` / ``.tex``: the same for the test return;
- ``table3-experts.md`` / ``.tex``: the bundled experts' returns (and their own metric
  against their demonstrations) beside the paper's experts;
- ``table4-ablation.md`` / ``.tex``: SIL with the fixed cost against learned SIL, return
  and metric, beside the paper's ablation;
- ``ranking.md`` / ``.tex``: per environment and trajectory count with two methods or
  more, the methods ordered by metric and by return and Kendall's tau between the two
  orders, ours and the paper's (:func:`ranking_table`);
- ``trials.md``: one row per evaluated trial (:func:`occmatch_train.reports.markdown_table`);
- ``figures/sinkhorn-<env>.png``: the fixed-cost Sinkhorn distance of the training pairs
  during training, one panel per method, one curve per trajectory count (mean +- std over
  seeds; the paper's Figures 1 and 2); ``figures/return-<env>.png``: the training return
  the same way, with the bundled expert's return as a dashed line;
- ``index.md``: links to all of it, and what was evaluated, unfinished or failed.

The published values are the paper's :mod:`occmatch_train.published`: means and
standard deviations over 50 test episodes of one policy, whereas this report's are over
training seeds (each seed's value being its own mean over test episodes).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import published as pub
from .config import bundled_data_dir

__all__ = [
    "METHOD_LABELS",
    "Cell",
    "Table",
    "ablation_tables",
    "comparison_tables",
    "evaluate_pending",
    "expert_table",
    "main",
    "plot_training",
    "ranking_table",
    "trial_dirs",
    "write_report",
]

#: Column labels of the methods, in the order the tables show them.
METHOD_LABELS = {
    "bc": "BC",
    "gail": "GAIL",
    "airl": "AIRL",
    "airl-reference": "AIRL (reference)",
    "sil": "SIL",
    "sil-fixed": "SIL (fixed cost)",
}

_ENV_ORDER = ("Hopper", "HalfCheetah", "Walker2d", "Ant", "Humanoid")


# ---------------------------------------------------------------------- tables


@dataclass
class Cell:
    """One table cell, in Markdown and in LaTeX, plain and in bold.

    Attributes
    ----------
    markdown, latex : str
    bold_markdown, bold_latex : str
        The same marked as the best of its row.
    best : bool
        Whether the bold form is the one rendered.
    """

    markdown: str
    latex: str
    bold_markdown: str = ""
    bold_latex: str = ""
    best: bool = False

    def render(self, kind: str) -> str:
        """The cell's text.

        Parameters
        ----------
        kind : {"markdown", "latex"}

        Returns
        -------
        str
            Its bold form when ``best``.
        """
        if kind == "markdown":
            return self.bold_markdown if self.best else self.markdown
        return self.bold_latex if self.best else self.latex


def _text(text: str) -> Cell:
    return Cell(text, _escape(text), f"**{text}**", rf"\textbf{{{_escape(text)}}}")


def _escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("#", r"\#"),
                 ("_", r"\_"), ("$", r"\$"), ("±", r"$\pm$")):  # fmt: skip
        text = text.replace(a, b)
    return text


def _missing() -> Cell:
    return Cell("-", "--", "-", "--")


def _stat(mean: float, std: float, decimals: int, n: int | None = None) -> Cell:
    """``mean ± std`` and, if given, ``(n)``; in bold the ``mean ± std`` part."""
    m, s = f"{mean:.{decimals}f}", f"{std:.{decimals}f}"
    count = "" if n is None else f" ({n})"
    return Cell(
        f"{m} ± {s}{count}",
        f"${m} \\pm {s}${count}",
        f"**{m} ± {s}**{count}",
        f"$\\mathbf{{{m} \\pm {s}}}${count}",
    )


def _interval(center: float, low: float, high: float, decimals: int) -> Cell:
    """``center [low, high]``; in bold the center."""
    c, lo, hi = (f"{v:.{decimals}f}" for v in (center, low, high))
    return Cell(
        f"{c} [{lo}, {hi}]",
        f"${c}$ [${lo}$, ${hi}$]",
        f"**{c}** [{lo}, {hi}]",
        f"$\\mathbf{{{c}}}$ [${lo}$, ${hi}$]",
    )


def _bold(cell: Cell) -> Cell:
    """``cell`` marked as the best of its row."""
    return dataclasses.replace(cell, best=True)


@dataclass
class Table:
    """A table with a title, a caption, a header and rows of cells.

    Attributes
    ----------
    title : str
        Markdown heading and LaTeX caption's first sentence.
    caption : str
        What the numbers are.
    header : list of str
    rows : list of list of Cell
    label : str
        The LaTeX label.
    """

    title: str
    caption: str
    header: list[str]
    rows: list[list[Cell]] = field(default_factory=list)
    label: str = ""

    def markdown(self) -> str:
        """The table in Markdown.

        Returns
        -------
        str
            A ``###`` heading, the caption, the table, each line ending in a newline.
        """
        lines = [f"### {self.title}", "", self.caption, ""]
        lines.append("| " + " | ".join(self.header) + " |")
        lines.append("|" + "---|" * len(self.header))
        for row in self.rows:
            lines.append("| " + " | ".join(c.render("markdown") for c in row) + " |")
        return "\n".join(lines) + "\n"

    def latex(self) -> str:
        """The table as a LaTeX ``table`` float (booktabs rules).

        Returns
        -------
        str
        """
        spec = "ll" + "c" * (len(self.header) - 2)
        lines = [
            r"\begin{table}[t]",
            r"\centering",
            r"\small",
            rf"\begin{{tabular}}{{{spec}}}",
            r"\toprule",
            " & ".join(rf"\textbf{{{_escape(h)}}}" for h in self.header) + r" \\",
            r"\midrule",
        ]
        lines += [" & ".join(c.render("latex") for c in row) + r" \\" for row in self.rows]
        lines += [
            r"\bottomrule",
            r"\end{tabular}",
            rf"\caption{{{_escape(self.title)}. {_escape(self.caption)}}}",
        ]
        if self.label:
            lines.append(rf"\label{{{self.label}}}")
        lines.append(r"\end{table}")
        return "\n".join(lines) + "\n"


def _env_key(env_id: str):
    name = pub.env_name(env_id)
    return (_ENV_ORDER.index(name) if name in _ENV_ORDER else len(_ENV_ORDER), env_id)


def _mark_best(cells: list[Cell], means: list[float | None], higher: bool) -> list[Cell]:
    """Bold the cells whose mean is the best of the row (when at least two have one)."""
    present = [m for m in means if m is not None]
    if len(present) < 2:
        return cells
    best = max(present) if higher else min(present)
    return [
        _bold(c) if m is not None and m == best else c for c, m in zip(cells, means, strict=True)
    ]


def _groups(rows: list[dict], key: str) -> dict:
    """(env_id, trajectories, method) -> the runs' values of ``key``, in seed order."""
    out: dict = {}
    for r in sorted(rows, key=lambda r: (r["seed"] is None, r["seed"])):
        out.setdefault((r["env_id"], r["trajectories"], r["method"]), []).append(float(r[key]))
    return out


def comparison_tables(
    rows: list[dict],
    *,
    quantity: str,
    methods: list[str],
    paper: Callable | None,
    paper_methods: tuple[str, ...] | list[str],
    title: str,
    label: str,
    seed: int = 0,
) -> tuple[Table, Table]:
    """Per environment and trajectory count: each method's value over seeds, and the paper's.

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.reports.summarize_runs` rows (``env_id``, ``trajectories``,
        ``method``, ``seed``, ``sinkhorn_mean``, ``return_mean``).
    quantity : {"sinkhorn", "return"}
        The Sinkhorn metric (smaller is better) or the test return (larger is better).
    methods : list of str
        The methods to show, in column order (those without any run are dropped).
    paper : callable, optional
        ``paper(env_id, trajectories, method) -> (mean, std) or None``.
    paper_methods : sequence of str
        The methods of the paper's columns.
    title, label : str
    seed : int, default 0
        Seeds the bootstrap.

    Returns
    -------
    main : Table
        Columns: environment, trajectories, each method's ``mean ± std (seeds)``, then
        the paper's ``mean ± std``; the best of ours and the best of the paper's in bold.
    iqm : Table
        Columns: environment, trajectories, each method's interquartile mean over seeds
        ``[95% bootstrap interval]``; the best in bold.
    """
    import occmatch

    key = "sinkhorn_mean" if quantity == "sinkhorn" else "return_mean"
    higher, decimals = quantity == "return", 4 if quantity == "sinkhorn" else 1
    pub_decimals = 3 if quantity == "sinkhorn" else 2
    groups = _groups(rows, key)
    methods = [m for m in methods if any(k[2] == m for k in groups)]
    keys = sorted({(e, t) for e, t, m in groups if m in methods},
                  key=lambda k: (_env_key(k[0]), k[1] is None, k[1]))  # fmt: skip
    labels = [METHOD_LABELS.get(m, m) for m in methods]
    paper_labels = [f"paper {METHOD_LABELS.get(m, m)}" for m in paper_methods] if paper else []
    what = "Sinkhorn metric (fixed cosine cost; smaller is closer)" if not higher else "return"
    main = Table(
        title=title,
        caption=f"Test {what}: mean ± standard deviation over seeds (number of seeds), each "
        "seed the mean over its test episodes"
        + ("; the paper's values (-v2 environments) are mean ± standard deviation over "
           "its 50 test episodes" if paper else "")
        + ". The best of each row in bold.",
        header=["Environment", "Trajectories", *labels, *paper_labels],
        label=label,
    )  # fmt: skip
    iqm = Table(
        title=f"{title}: interquartile mean over seeds",
        caption=f"Test {what}: interquartile mean over seeds [95% stratified bootstrap "
        "interval]. The best of each row in bold.",
        header=["Environment", "Trajectories", *labels],
        label=f"{label}-iqm" if label else "",
    )
    for env, traj in keys:
        head = [_text(env), _text("-" if traj is None else str(traj))]
        ours, means, iqm_cells, iqms = [], [], [], []
        for m in methods:
            values = groups.get((env, traj, m))
            if not values:
                ours.append(_missing())
                means.append(None)
                iqm_cells.append(_missing())
                iqms.append(None)
                continue
            v = np.asarray(values)
            ours.append(_stat(v.mean(), v.std(), decimals, len(v)))
            means.append(float(v.mean()))
            agg = occmatch.aggregate(v, seed=seed)
            iqm_cells.append(_interval(agg.iqm, agg.iqm_ci[0], agg.iqm_ci[1], decimals))
            iqms.append(float(agg.iqm))
        theirs, paper_means = [], []
        for m in paper_methods if paper else ():
            value = paper(env, traj, m) if traj is not None else None
            theirs.append(_missing() if value is None else _stat(*value, pub_decimals))
            paper_means.append(None if value is None else value[0])
        main.rows.append(
            [*head, *_mark_best(ours, means, higher), *_mark_best(theirs, paper_means, higher)]
        )
        iqm.rows.append([*head, *_mark_best(iqm_cells, iqms, higher)])
    return main, iqm


def ablation_tables(rows: list[dict], *, seed: int = 0) -> list[Table]:
    """SIL with the fixed cosine cost against learned SIL (the paper's ablation, Table 4).

    Returns
    -------
    list of Table
        Return, return IQM, Sinkhorn metric, metric IQM (:func:`comparison_tables`
        with the methods ``sil-fixed`` and ``sil`` and the paper's ablation and SIL
        values); empty when no trial is of SIL with the fixed cost.
    """
    if not any(r["method"] == "sil-fixed" for r in rows):
        return []
    rows = [r for r in rows if r["method"] in ("sil-fixed", "sil")]
    out = []
    for quantity, name in (("return", "return"), ("sinkhorn", "Sinkhorn metric")):
        out += comparison_tables(
            rows,
            quantity=quantity,
            methods=["sil-fixed", "sil"],
            paper=lambda e, t, m, q=quantity: pub.published(q, e, t, m),
            paper_methods=["sil-fixed", "sil"],
            title=f"Table 4: ablation, {name} of SIL with the fixed cost and with the learned "
            "critic",
            label=f"tab:ablation-{quantity}",
            seed=seed,
        )
    return out


def _kendall(a: list[float], b: list[float]) -> float | None:
    """Kendall's tau-b of two sequences (None with fewer than 2 items or no ordering)."""
    if len(a) < 2:
        return None
    from scipy.stats import kendalltau

    tau = kendalltau(a, b).statistic
    return None if not np.isfinite(tau) else float(tau)


def _order(methods: list[str], values: list[float], higher: bool) -> Cell:
    """The methods best first: ``AIRL > BC = GAIL`` (``=`` for equal values)."""
    ranked = sorted(zip(values, methods, strict=True), key=lambda p: -p[0] if higher else p[0])
    first = METHOD_LABELS.get(ranked[0][1], ranked[0][1])
    md, tex = first, _escape(first)
    for (prev, _), (v, m) in itertools.pairwise(ranked):
        sign, label = ("=" if v == prev else ">"), METHOD_LABELS.get(m, m)
        md += f" {sign} {label}"
        tex += f" ${sign}$ {_escape(label)}"
    return Cell(md, tex, f"**{md}**", rf"\textbf{{{tex}}}")


def ranking_table(rows: list[dict], methods: list[str]) -> Table | None:
    """Does the Sinkhorn metric rank the methods as the return does? Ours and the paper's.

    Per environment and trajectory count with at least two of ``methods``: the methods
    ordered by their mean metric over seeds (smallest first) and by their mean return
    (largest first), Kendall's tau-b between the two orders (1: the same order, -1: the
    reverse; of the negated metric against the return), the same tau over the row's
    trials (every method's every seed), and the paper's orders and tau from its
    published means of the same methods.

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.reports.summarize_runs` rows.
    methods : list of str
        The methods to rank (``sil-fixed`` included where given).

    Returns
    -------
    Table or None
        Columns: environment, trajectories, ours by metric, ours by return, tau of the
        means, tau of the trials, the paper's by metric, by return, tau; None when no
        row has two methods.
    """
    metric, ret = _groups(rows, "sinkhorn_mean"), _groups(rows, "return_mean")
    keys = sorted({(e, t) for e, t, m in metric if m in methods},
                  key=lambda k: (_env_key(k[0]), k[1] is None, k[1]))  # fmt: skip
    table = Table(
        title="Ranking: the Sinkhorn metric against the return",
        caption="Methods best first by their mean test Sinkhorn metric over seeds (smallest "
        "first) and by their mean test return (largest first); Kendall's tau-b between "
        "the two orders over the methods' means and over the row's trials (1: the metric "
        "ranks as the return does); the paper's orders and tau from its published means "
        "of the same methods.",
        header=["Environment", "Trajectories", "by metric", "by return", "tau (means)",
                "tau (trials)", "paper by metric", "paper by return", "paper tau"],
        label="tab:ranking",
    )  # fmt: skip

    def tau_cell(tau: float | None) -> Cell:
        if tau is None:
            return _missing()
        t = f"{tau:.2f}"
        return Cell(t, f"${t}$", f"**{t}**", f"$\\mathbf{{{t}}}$")

    for env, traj in keys:
        present = [m for m in methods if (env, traj, m) in metric]
        if len(present) < 2:
            continue
        means_m = [float(np.mean(metric[env, traj, m])) for m in present]
        means_r = [float(np.mean(ret[env, traj, m])) for m in present]
        trials_m = [v for m in present for v in metric[env, traj, m]]
        trials_r = [v for m in present for v in ret[env, traj, m]]
        paper = [
            (m, pub.published("sinkhorn", env, traj, m), pub.published("return", env, traj, m))
            for m in present
        ] if traj is not None else []  # fmt: skip
        paper = [(m, s[0], r[0]) for m, s, r in paper if s is not None and r is not None]
        cells = [
            _text(env),
            _text("-" if traj is None else str(traj)),
            _order(present, means_m, higher=False),
            _order(present, means_r, higher=True),
            tau_cell(_kendall([-v for v in means_m], means_r)),
            tau_cell(_kendall([-v for v in trials_m], trials_r)),
        ]
        if len(paper) >= 2:
            names, pm, pr = map(list, zip(*paper, strict=True))
            cells += [
                _order(names, pm, higher=False),
                _order(names, pr, higher=True),
                tau_cell(_kendall([-v for v in pm], pr)),
            ]
        else:
            cells += [_missing(), _missing(), _missing()]
        table.rows.append(cells)
    return table if table.rows else None


def expert_table(env_ids) -> Table:
    """The experts' returns (the paper's first table; this report's Table 3).

    Parameters
    ----------
    env_ids : iterable of str

    Returns
    -------
    Table
        Per environment: the bundled expert's deterministic return ``mean ± std (episodes)``
        (from its ``expert.json``), its own Sinkhorn metric against its first
        demonstrations (``metric-floor.json``, where recorded) and the paper's expert
        return (-v2); ``-`` where a value is missing.
    """
    table = Table(
        title="Table 3: expert returns",
        caption="The bundled TRPO experts that provide the demonstrations: deterministic "
        "return, mean ± standard deviation over test episodes (their number), and the "
        "expert's own Sinkhorn metric against its first demonstrations (their number), "
        "the floor of every learner's; the paper's experts (-v2 environments).",
        header=["Environment", "Expert return", "Expert's own metric", "paper expert return"],
        label="tab:experts",
    )
    for env in sorted(set(env_ids), key=_env_key):
        d = bundled_data_dir(env)
        info = _read_json(d / "expert.json")
        ours = _missing()
        if isinstance(info, dict) and isinstance(info.get("evaluation"), dict):
            e = info["evaluation"]
            ours = _stat(e["return_mean"], e["return_std"], 1, e.get("episodes"))
        floor = _read_json(d / "metric-floor.json")
        floor_cell = _missing()
        if isinstance(floor, dict) and "sinkhorn_mean" in floor:
            n = floor.get("expert", {}).get("trajectories")
            floor_cell = _stat(floor["sinkhorn_mean"], floor["sinkhorn_std"], 4, n)
        paper = pub.EXPERT_RETURN.get(pub.env_name(env))
        paper_cell = _missing() if paper is None else _stat(*paper, 2)
        table.rows.append([_text(env), ours, floor_cell, paper_cell])
    return table


# ---------------------------------------------------------------------- trials


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def trial_dirs(sweep_dir) -> list[Path]:
    """The run directories of a sweep directory.

    Parameters
    ----------
    sweep_dir : path-like
        Holding ``runs/<trial>/``, each with a ``config.json``.

    Returns
    -------
    list of pathlib.Path
        Sorted by name.

    Raises
    ------
    FileNotFoundError
        If ``sweep_dir`` holds no ``runs/`` directory.
    """
    runs = Path(sweep_dir) / "runs"
    if not runs.is_dir():
        raise FileNotFoundError(f"{str(runs)!r} does not exist: is {str(sweep_dir)!r} a sweep?")
    return sorted(d for d in runs.iterdir() if (d / "config.json").is_file())


def _evaluation_is_current(run_dir: Path) -> bool:
    from .run import read_rows

    ev = _read_json(run_dir / "evaluation.json")
    if not isinstance(ev, dict):
        return False
    try:
        rows = read_rows(run_dir)
    except (FileNotFoundError, ValueError):
        return False
    last = rows[-1]["iteration"] if rows else None
    return ev.get("iteration") is None or last is None or int(ev["iteration"]) >= int(last)


def evaluate_pending(run_dirs, *, echo: Callable = print) -> dict:
    """Evaluate every run that finished training but has no current ``evaluation.json``.

    Each is scored by :func:`occmatch_train.evaluation.evaluate_run` with its config's
    ``final_eval_episodes`` (50 where that is 0) and ``num_envs``; one line is echoed
    per run.

    Parameters
    ----------
    run_dirs : iterable of path-like
    echo : callable, default print

    Returns
    -------
    dict
        ``evaluated`` (paths with a current evaluation, this call's included),
        ``evaluated_now``, ``unfinished`` (no ``policy.pt`` and no current evaluation)
        and ``errors`` (path -> one-line error of an evaluation that raised); lists of
        str, and a dict.
    """
    out = {"evaluated": [], "evaluated_now": [], "unfinished": [], "errors": {}}
    for d in map(Path, run_dirs):
        if _evaluation_is_current(d):
            out["evaluated"].append(str(d))
            continue
        if not (d / "policy.pt").is_file():
            out["unfinished"].append(str(d))
            continue
        from .evaluation import evaluate_run

        cfg = _read_json(d / "config.json") or {}
        episodes = int(cfg.get("final_eval_episodes") or 50)
        try:
            ev = evaluate_run(d, episodes=episodes, num_envs=int(cfg.get("num_envs", 8)))
        except Exception as exc:
            out["errors"][str(d)] = " ".join(f"{type(exc).__name__}: {exc}".split())
            echo(f"could not evaluate {d.name}: {out['errors'][str(d)]}")
            continue
        out["evaluated"].append(str(d))
        out["evaluated_now"].append(str(d))
        echo(
            f"evaluated {d.name}: return {ev['return_mean']:.1f}, Sinkhorn metric "
            f"{ev['sinkhorn_mean']:.4f} ({episodes} test episodes)"
        )
    return out


# ---------------------------------------------------------------------- figures


def _curve(runs: list[list[dict]], key: str):
    """Mean and std over runs of ``key`` per iteration (the runs that reached it)."""
    n = max(len(r) for r in runs)
    x, mean, std = [], [], []
    for k in range(n):
        at = [r[k] for r in runs if len(r) > k and key in r[k]]
        values = np.array([float(row[key]) for row in at])
        values = values[np.isfinite(values)]
        if not values.size:
            continue
        x.append(np.mean([row["env_steps"] for row in at]) / 1e6)
        mean.append(values.mean())
        std.append(values.std())
    return np.array(x), np.array(mean), np.array(std)


def plot_training(
    curves: dict,
    key: str,
    output,
    *,
    title: str,
    ylabel: str,
    expert: float | None = None,
    panel_titles: dict | None = None,
) -> Path:
    """One panel per method, one curve per trajectory count: mean ± std over seeds.

    Parameters
    ----------
    curves : dict
        method -> trajectories -> list of progress-row lists (one per seed).
    key : str
        The progress column plotted (``sinkhorn_fixed``, ``return_mean``).
    output : path-like
        The PNG to write.
    title, ylabel : str
    expert : float, optional
        A dashed horizontal line (the expert's return).
    panel_titles : dict, optional
        method -> the title of its panel (default: its label).

    Returns
    -------
    pathlib.Path
        The written PNG.
    """
    from .reports import pyplot, save_figure

    plt = pyplot()
    methods = list(curves)
    if not methods:
        raise ValueError("curves must hold at least one method")
    width = max(6.4, 4.0 * len(methods) + 0.8)
    fig, axes = plt.subplots(1, len(methods), figsize=(width, 3.8), sharey=True, squeeze=False)
    shown = []
    order = sorted({t for c in curves.values() for t in c}, key=lambda t: (t is None, t))
    for ax, method in zip(axes[0], methods, strict=True):
        for traj in sorted(curves[method], key=lambda t: (t is None, t)):
            runs = curves[method][traj]
            x, mean, std = _curve(runs, key)
            if not x.size:
                continue
            color = f"C{order.index(traj) % 10}"  # one colour per trajectory count
            seeds = f"{len(runs)} seed{'s' if len(runs) > 1 else ''}"
            ax.plot(x, mean, color=color, label=f"{traj} traj. ({seeds})")
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)
            shown.extend(mean)
        if expert is not None:
            ax.axhline(expert, color="k", ls="--", lw=1, label="expert")
        ax.set_title((panel_titles or {}).get(method, METHOD_LABELS.get(method, method)))
        ax.set_xlabel("environment steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel(ylabel)
    v = np.asarray([s for s in shown if np.isfinite(s) and s > 0])
    if key != "return_mean" and v.size and v.max() > 10 * v.min():
        axes[0][0].set_yscale("log")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, output)


def _figures(evaluated: list[Path], out_dir: Path) -> tuple[list[tuple[str, str, Path]], set]:
    """The training figures of every environment, ``(env_id, kind, path)``, and the
    environments whose Sinkhorn figure has a panel of absorbing-form distances."""
    from .reports import expert_reference, method_of
    from .run import read_rows

    by_env: dict = {}
    # (env, method) whose sinkhorn_fixed is the absorbing-form distance: fixed-cost SIL
    # runs of the absorbing form logged before the plain monitor and sinkhorn_trained
    trained = set()
    for d in evaluated:
        cfg = _read_json(d / "config.json") or {}
        rows = read_rows(d)
        if not rows or "env_steps" not in rows[0]:
            continue  # BC logs epochs, not rollouts
        method = method_of(cfg)
        env = cfg.get("env_id", "?")
        if (
            cfg.get("cost") == "fixed"
            and cfg.get("reward_form") == "absorbing"
            and "sinkhorn_trained" not in rows[0]
        ):
            trained.add((env, method))
        by_env.setdefault(env, {}).setdefault(method, {}).setdefault(
            cfg.get("trajectories"), []
        ).append(rows)
    order = list(METHOD_LABELS)
    figures = []
    for env in sorted(by_env, key=_env_key):
        methods = sorted(by_env[env], key=lambda m: order.index(m) if m in order else len(order))
        curves = {m: by_env[env][m] for m in methods}
        slug = env.lower()
        sinkhorn = {
            m: c
            for m, c in curves.items()
            if any("sinkhorn_fixed" in run[0] for runs in c.values() for run in runs)
        }
        if sinkhorn:
            path = plot_training(
                sinkhorn, "sinkhorn_fixed", out_dir / "figures" / f"sinkhorn-{slug}.png",
                title=f"{env}: Sinkhorn distance during training (mean ± std over seeds)",
                ylabel="Sinkhorn distance (fixed cost, training pairs)",
                panel_titles={m: f"{METHOD_LABELS.get(m, m)}:\nits absorbing-form distance"
                              for m in sinkhorn if (env, m) in trained},
            )  # fmt: skip
            figures.append((env, "sinkhorn", path))
        ref = expert_reference(env)
        path = plot_training(
            curves, "return_mean", out_dir / "figures" / f"return-{slug}.png",
            title=f"{env}: return during training (mean ± std over seeds)",
            ylabel="return of the training episodes",
            expert=None if ref is None else ref["return_mean"],
        )  # fmt: skip
        figures.append((env, "return", path))
    return figures, {env for env, _ in trained}


# ---------------------------------------------------------------------- the report


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def write_report(sweep_dir, output=None, *, evaluate: bool = True, seed: int = 0,
                 echo: Callable = print) -> dict:  # fmt: skip
    """Evaluate what is pending, then write the tables, figures and ``index.md``.

    Parameters
    ----------
    sweep_dir : path-like
        A sweep directory (``runs/<trial>/`` run directories).
    output : path-like, optional
        The report directory (default ``sweep_dir/report``).
    evaluate : bool, default True
        Evaluate trials that finished training but lack a current evaluation; without
        it they count as unfinished.
    seed : int, default 0
        Seeds the bootstrap intervals.
    echo : callable, default print
        Receives one line per evaluation.

    Returns
    -------
    dict
        ``index`` (path of ``index.md``), ``files`` (every file written, index first),
        :func:`evaluate_pending`'s ``evaluated``, ``evaluated_now``, ``unfinished`` and
        ``errors``, and ``not_started`` (names of the trials that the sweep's
        ``trials.json`` lists without a run directory; empty without the file); paths
        as str.

    Raises
    ------
    FileNotFoundError
        If ``sweep_dir`` holds no ``runs/``.
    ValueError
        If no trial has an evaluation.
    """
    from .reports import markdown_table, summarize_runs

    sweep_dir = Path(sweep_dir)
    out_dir = Path(output) if output is not None else sweep_dir / "report"
    dirs = trial_dirs(sweep_dir)
    if evaluate:
        state = evaluate_pending(dirs, echo=echo)
    else:
        current = [d for d in dirs if _evaluation_is_current(d)]
        state = {"evaluated": [str(d) for d in current], "evaluated_now": [], "errors": {},
                 "unfinished": [str(d) for d in dirs if d not in current]}  # fmt: skip
    state["not_started"] = _not_started(sweep_dir, dirs)
    evaluated = [Path(p) for p in state["evaluated"]]
    if not evaluated:
        raise ValueError(
            f"no trial of {str(sweep_dir)!r} has an evaluation yet ({len(dirs)} run "
            "directories, none finished)"
        )
    rows = summarize_runs(evaluated)
    files: list[Path] = []
    order = [m for m in METHOD_LABELS if m != "sil-fixed"]
    found = {r["method"] for r in rows}
    methods = [m for m in order if m in found]
    methods += sorted(found - set(METHOD_LABELS) - {"expert"})
    tables: dict[str, list] = {}
    if methods:
        tables["table1-sinkhorn"] = list(comparison_tables(
            rows, quantity="sinkhorn", methods=methods,
            paper=lambda e, t, m: pub.published("sinkhorn", e, t, m),
            paper_methods=pub.METHODS, title="Table 1: Sinkhorn metric",
            label="tab:sinkhorn", seed=seed,
        ))  # fmt: skip
        tables["table2-return"] = list(comparison_tables(
            rows, quantity="return", methods=methods,
            paper=lambda e, t, m: pub.published("return", e, t, m),
            paper_methods=pub.METHODS, title="Table 2: return", label="tab:return",
            seed=seed,
        ))  # fmt: skip
    tables["table3-experts"] = [expert_table(r["env_id"] for r in rows)]
    ablation = ablation_tables(rows, seed=seed)
    if ablation:
        tables["table4-ablation"] = ablation
    ranked = methods + (["sil-fixed"] if found & {"sil-fixed"} else [])
    ranking = ranking_table(rows, ranked)
    if ranking is not None:
        tables["ranking"] = [ranking]
    for name, parts in tables.items():
        files.append(_write(out_dir / f"{name}.md", "\n".join(t.markdown() for t in parts)))
        tex = "% needs \\usepackage{booktabs}\n" + "\n".join(t.latex() for t in parts)
        files.append(_write(out_dir / f"{name}.tex", tex))
    trials_md = "## Every evaluated trial\n\n" + markdown_table(rows)
    files.append(_write(out_dir / "trials.md", trials_md))
    figures, absorbing = _figures(evaluated, out_dir)
    files += [p for *_, p in figures]
    index = _index(sweep_dir, out_dir, tables, figures, state, rows, absorbing)
    files.insert(0, _write(out_dir / "index.md", index))
    return {"index": str(out_dir / "index.md"), "files": [str(f) for f in files], **state}


def _not_started(sweep_dir: Path, dirs) -> list[str]:
    """The trials that the sweep's ``trials.json`` lists and that have no run directory."""
    listing = _read_json(Path(sweep_dir) / "trials.json")
    if not isinstance(listing, list):
        return []
    have = {Path(d).name for d in dirs}
    names = [t.get("name") for t in listing if isinstance(t, dict)]
    return [n for n in names if isinstance(n, str) and n not in have]


def _index(sweep_dir, out_dir, tables, figures, state, rows, absorbing=frozenset()) -> str:
    titles = {
        "table1-sinkhorn": "Table 1: Sinkhorn metric (the paper's metric: fixed cosine cost, "
        "smaller is closer)",
        "table2-return": "Table 2: return",
        "table3-experts": "Table 3: expert returns",
        "table4-ablation": "Table 4: ablation, SIL with the fixed cost against learned SIL",
        "ranking": "Ranking: does the Sinkhorn metric order the methods as the return does?",
    }
    lines = [
        f"# Report: {Path(sweep_dir).resolve().name}",
        "",
        f"{len(state['evaluated'])} evaluated trials of {str(sweep_dir)!r} "
        f"({len(state['evaluated_now'])} evaluated by this report), "
        f"{len(state['unfinished'])} unfinished, {len(state['errors'])} that could not be "
        "evaluated. Our values are mean ± standard deviation over seeds (each seed's "
        "value the mean over its test episodes) and the interquartile mean with a 95% "
        "stratified bootstrap interval; the paper's (-v2 environments) are mean ± "
        "standard deviation over its 50 test episodes. The best of each row is in bold.",
        "",
        "## Tables",
        "",
    ]
    for name, title in titles.items():
        if name in tables:
            lines.append(f"- [{title}]({name}.md) ([LaTeX]({name}.tex))")
        elif name == "table4-ablation":
            lines.append(f"- {title}: no trial of SIL with the fixed cost in this sweep")
        elif name == "ranking":
            lines.append(f"- {title}: no environment and trajectory count with two methods")
        else:
            lines.append(f"- {title}: no trial of BC, GAIL, AIRL or SIL in this sweep")
    lines += ["- [Every evaluated trial](trials.md)", "", "## Figures", ""]
    if not figures:
        lines.append("No trial with rollouts (BC has none), so no training curves.")
    kinds = {"sinkhorn": "Sinkhorn distance during training (the paper's Figures 1 and 2)",
             "return": "Return during training, with the expert's"}  # fmt: skip
    for env, kind, path in figures:
        rel = path.relative_to(out_dir).as_posix()
        lines += [f"### {env}: {kinds[kind]}", "", f"![{env} {kind}]({rel})", ""]
        if kind == "sinkhorn" and env in absorbing:
            lines += [
                "The panel of SIL with the fixed cost shows the distance that trained it, "
                "that of the absorbing reward form: an episode that ended before the time "
                "limit has its remaining mass on an absorbing point at cost 2, so the curve "
                "starts near 2 and is not the quantity of the other panels (the plain "
                "distance). Those runs were logged by an earlier trainer, which monitored the "
                "plain distance only under the learned cost; the current one logs it for "
                "every cost in sinkhorn_fixed, and the distance that trained in "
                "sinkhorn_trained.",
                "",
            ]
    unconverged = [r["run"] for r in rows if not _converged(Path(sweep_dir) / "runs" / r["run"])]
    notes = []
    if state["unfinished"]:
        notes.append("Unfinished (no policy.pt yet, or not evaluated): "
                     + ", ".join(Path(p).name for p in state["unfinished"]))  # fmt: skip
    if state.get("not_started"):
        notes.append(f"Not started ({len(state['not_started'])} trials of the sweep's "
                     "trials.json without a run directory): "
                     + ", ".join(state["not_started"]))  # fmt: skip
    for path, error in state["errors"].items():
        notes.append(f"Could not be evaluated: {Path(path).name}: {error}")
    failures = sorted((Path(sweep_dir) / "failures").glob("*.json"))
    if failures:
        notes.append("Failed in the sweep (records in failures/): "
                     + ", ".join(p.stem for p in failures))  # fmt: skip
    if unconverged:
        notes.append("A Sinkhorn solve of the metric did not converge (approximate values): "
                     + ", ".join(unconverged))  # fmt: skip
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def _converged(run_dir: Path) -> bool:
    ev = _read_json(run_dir / "evaluation.json")
    return not isinstance(ev, dict) or ev.get("converged", True) is not False


def main(cfg) -> int:
    """The ``report`` command: write the report, print where its index is.

    Returns
    -------
    int
        0.
    """
    result = write_report(
        cfg.sweep_dir, cfg.output, evaluate=cfg.evaluate, seed=cfg.seed,
        echo=lambda line: print(line, flush=True),
    )  # fmt: skip
    not_started = f", {len(result['not_started'])} not started" if result["not_started"] else ""
    print(
        f"report of {len(result['evaluated'])} evaluated trials ({len(result['unfinished'])} "
        f"unfinished{not_started}): {result['index']}",
        file=sys.stdout,
    )
    return 0
