"""The ``report`` command: a sweep directory's trials as the paper's tables and figures.

A sweep's report, over its trials; the summaries of single runs (``summarize``,
``plot-progress``) are :mod:`occmatch_train.run_summary`, whose rows it tables, and the
statistics behind its intervals and marks are :mod:`occmatch_train.report_stats`.

:func:`write_report` reads every run directory under ``SWEEP_DIR/runs/``, first
evaluates those that finished training (``policy.pt``) but have no current
``evaluation.json`` (:func:`occmatch_train.run_state.evaluation_is_current`;
:func:`occmatch_train.evaluation.evaluate_run`, with the run's ``final_eval_episodes``),
and writes into one directory:

- ``table1-sinkhorn.md`` / ``.tex``: the Sinkhorn metric per environment, number of
  expert trajectories and method (BC, GAIL, AIRL, SIL), the mean over seeds with a 95%
  two-level bootstrap interval (seeds, then their test episodes:
  :func:`occmatch_train.report_stats.hierarchical_interval`) beside the paper's
  published values, the bundled expert's held-out floor in a column of its own, the
  number of expert samples each method trained on, a mark on the methods that a paired
  test cannot tell from the expert, and the best of a row in bold only where the test
  tells it from the runner-up; then the interquartile mean over seeds with a 95%
  stratified-bootstrap interval (:func:`occmatch.aggregate`); then the resolution
  table: per row, the methods indistinguishable from the expert and from each other,
  and every test's Holm-adjusted p-value (:func:`occmatch_train.report_stats.paired_comparisons`);
- ``table2-return.md`` / ``.tex``: the same for the test return;
- ``table3-experts.md`` / ``.tex``: the bundled experts' returns (and their own metric
  against their demonstrations) beside the paper's experts;
- ``table4-ablation.md`` / ``.tex``: SIL with the fixed cost against learned SIL, return
  and metric, beside the paper's ablation;
- ``ranking.md`` / ``.tex``: per environment and trajectory count with two methods or
  more, the methods ordered by metric and by return and Kendall's tau between the two
  orders (with a 95% interval from the same two-level bootstrap), ours and the paper's
  (:func:`ranking_table`);
- ``table5-perturbed.md`` / ``.tex``: where trials were also evaluated under perturbed
  actions (stochastic, Gaussian noise), each method's return and metric under each
  perturbation, and Kendall's tau between the deterministic metric's order and each
  perturbed return's order (:func:`perturbed_tables`);
- ``trials.md``: one row per evaluated trial (:func:`occmatch_train.run_summary.markdown_table`);
- ``figures/sinkhorn-<env>.png``: the fixed-cost Sinkhorn distance of the training pairs
  during training, one panel per method, one curve per trajectory count (mean +- std over
  seeds; on a log axis the geometric mean and std, so the band stays positive; the
  paper's Figures 1 and 2); ``figures/return-<env>.png``: the training return the same
  way, with the bundled expert's return as a dashed line (:func:`plot_training`);
- ``figures/metric-return.png``: every evaluated trial's test Sinkhorn metric against its
  test return as a fraction of its environment's expert return, one point per trial, a
  marker per method and a colour per environment, so that the trials of several
  environments share one axis (:func:`plot_metric_return`);
- ``index.md``: links to all of it, and what was evaluated, unfinished or failed.

The published values are the paper's :mod:`occmatch_train.published`: means and
standard deviations over 50 test episodes of one policy, whereas this report's are over
training seeds (each seed's value being its own mean over test episodes).

The expert's floor is ``occmatch_train/data/<env>/metric-floor-heldout.json``: the
bundled expert evaluated by the same protocol against the same held-out trajectories,
an ``evaluation.json`` of its own. Test episodes start from the same seeds in every
evaluation and episode ``k`` meets the same expert trajectory, so per-episode values
are paired across trials and with the expert.
"""

from __future__ import annotations

import dataclasses
import itertools
import numbers
import sys
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import methods as registry
from . import published as pub
from . import report_stats as stats
from . import run_state
from .config import bundled_data_dir
from .run_state import CONFIG_FILE, has_policy, read_evaluation, read_json, read_rows

__all__ = [
    "METHOD_LABELS",
    "METRIC_RETURN_FIGURE",
    "PERTURBED_MODES",
    "Cell",
    "Table",
    "ablation_tables",
    "bundled_floors",
    "comparison_tables",
    "evaluate_pending",
    "expert_table",
    "main",
    "perturbed_tables",
    "plot_metric_return",
    "plot_training",
    "ranking_table",
    "trial_dirs",
    "write_report",
]

#: Column labels of the methods, in the order the tables show them: the paper's methods
#: in its column order, each followed by its variants, then the other methods of
#: :data:`occmatch_train.methods.METHODS`.
METHOD_LABELS = registry.labels(first=pub.METHODS)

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
                 ("_", r"\_"), ("$", r"\$"), ("±", r"$\pm$"), ("†", r"$^\dagger$"),
                 ("≈", r"$\approx$"), ("<", r"$<$"), (">", r"$>$")):  # fmt: skip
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


def _row_keys(groups: Mapping, methods) -> list[tuple]:
    """The ``(env_id, trajectories)`` of the ``groups`` of ``methods``, in the tables' order."""
    return sorted({(e, t) for e, t, m in groups if m in methods},
                  key=lambda k: (_env_key(k[0]), k[1] is None, k[1]))  # fmt: skip


# ---------------------------------------------------------------------- the trials' values


@dataclass
class _Trial:
    """One evaluation's values: a trial's (or the expert floor's)."""

    run: str
    seed: Any
    sinkhorn: float
    ret: float
    sinkhorn_episodes: np.ndarray | None = None
    return_episodes: np.ndarray | None = None
    samples: int | None = None
    protocol: str | None = None
    pairing: list | None = None
    perturbed: dict = field(default_factory=dict)

    def episodes(self, quantity: str) -> np.ndarray | None:
        """The per-episode values of ``quantity`` ("sinkhorn" or "return"), if recorded."""
        return self.sinkhorn_episodes if quantity == "sinkhorn" else self.return_episodes

    def mean(self, quantity: str) -> float:
        """The evaluation's mean of ``quantity``."""
        return self.sinkhorn if quantity == "sinkhorn" else self.ret

    def values(self, quantity: str) -> np.ndarray:
        """The per-episode values, or the mean alone where they are not recorded."""
        eps = self.episodes(quantity)
        return eps if eps is not None else np.array([self.mean(quantity)])


def _episodes(values) -> np.ndarray | None:
    """A recorded per-episode list as an array; None if absent or not finite numbers."""
    if not isinstance(values, (list, tuple)) or not values:
        return None
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in values):
        return None
    a = np.asarray(values, dtype=np.float64)
    return a if np.isfinite(a).all() else None


def _from_evaluation(ev: Mapping, *, run: str = "", seed: Any = None) -> _Trial:
    """The values of an ``evaluation.json`` dict (``sinkhorn_mean``, ``return_mean``, ...)."""
    samples = ev.get("train_expert_samples")
    perturbed = ev.get("perturbed")
    pairing = ev.get("pairing")
    return _Trial(
        run=run,
        seed=seed,
        sinkhorn=float(ev["sinkhorn_mean"]),
        ret=float(ev["return_mean"]),
        sinkhorn_episodes=_episodes(ev.get("sinkhorn_per_episode")),
        return_episodes=_episodes(ev.get("returns")),
        samples=int(samples) if isinstance(samples, numbers.Integral) else None,
        protocol=ev.get("protocol") if isinstance(ev.get("protocol"), str) else None,
        pairing=list(pairing) if isinstance(pairing, list) else None,
        perturbed={
            str(mode): result
            for mode, result in (perturbed.items() if isinstance(perturbed, dict) else ())
            if isinstance(result, dict) and "return_mean" in result and "sinkhorn_mean" in result
        },
    )


def _trials(rows: list[dict], evaluations: Mapping | None) -> dict:
    """(env_id, trajectories, method) -> the rows' trials, in seed order.

    A row's per-episode values, sample count, protocol and perturbed evaluations come
    from ``evaluations[row["run"]]`` (its ``evaluation.json``) where given.
    """
    out: dict = {}
    for r in sorted(rows, key=lambda r: (r["seed"] is None, r["seed"])):
        ev = (evaluations or {}).get(r.get("run"))
        if isinstance(ev, Mapping) and "sinkhorn_mean" in ev and "return_mean" in ev:
            trial = _from_evaluation(ev, run=r.get("run", ""), seed=r["seed"])
            trial.sinkhorn, trial.ret = float(r["sinkhorn_mean"]), float(r["return_mean"])
        else:
            trial = _Trial(r.get("run", ""), r["seed"], float(r["sinkhorn_mean"]),
                           float(r["return_mean"]))  # fmt: skip
        out.setdefault((r["env_id"], r["trajectories"], r["method"]), []).append(trial)
    return out


def _floor(floors: Mapping | None, env_id: str) -> _Trial | None:
    """The expert's held-out floor of ``env_id`` from ``floors``, if it has one."""
    ev = (floors or {}).get(env_id)
    if not isinstance(ev, Mapping) or "sinkhorn_mean" not in ev or "return_mean" not in ev:
        return None
    floor = _from_evaluation(ev, run="expert")
    floor.protocol = floor.protocol or "held-out"
    return floor


def bundled_floors(env_ids) -> dict:
    """The held-out floors of the bundled experts of ``env_ids`` (iterable of str), if any.

    Returns
    -------
    dict
        env_id -> the parsed ``metric-floor-heldout.json`` of its bundled data directory
        (an ``evaluation.json`` of the expert), for those environments that have one.
    """
    out = {}
    for env in set(env_ids):
        ev = read_json(bundled_data_dir(env) / "metric-floor-heldout.json")
        if isinstance(ev, dict):
            out[env] = ev
    return out


def _check_floors(floors) -> dict | None:
    if floors is None:
        return None
    if not isinstance(floors, Mapping):
        raise TypeError(
            f"floors must map env_id to an evaluation dict, got {type(floors).__name__}"
        )
    for env, ev in floors.items():
        if not isinstance(env, str) or not isinstance(ev, Mapping):
            raise TypeError(
                f"floors must map env_id (str) to an evaluation dict, got {env!r}: "
                f"{type(ev).__name__}"
            )
        missing = [k for k in ("sinkhorn_mean", "return_mean") if k not in ev]
        if missing:
            raise ValueError(f"the floor of {env!r} lacks {', '.join(missing)}")
    return dict(floors)


def _rng(seed: int, *key) -> np.random.Generator:
    """A generator of its own for each table cell, drawn from the report's seed."""
    return np.random.default_rng([seed, zlib.crc32(repr(key).encode())])


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    return int(seed)


# ---------------------------------------------------------------------- cells and tests


_DAGGER = "†"


def _ci(iv: stats.Interval, decimals: int, n: int | None = None, mark: str = "") -> Cell:
    """``mean [low, high] (n)`` and a mark; in bold the mean. No interval: ``mean (n)``."""
    m = f"{iv.mean:.{decimals}f}"
    count = "" if n is None else f" ({n})"
    tex_mark = _escape(mark)
    if iv.low is None or iv.high is None:
        return Cell(f"{m}{count}{mark}", f"${m}${count}{tex_mark}",
                    f"**{m}**{count}{mark}", f"$\\mathbf{{{m}}}${count}{tex_mark}")  # fmt: skip
    lo, hi = f"{iv.low:.{decimals}f}", f"{iv.high:.{decimals}f}"
    return Cell(
        f"{m} [{lo}, {hi}]{count}{mark}",
        f"${m}$ [${lo}$, ${hi}$]{count}{tex_mark}",
        f"**{m}** [{lo}, {hi}]{count}{mark}",
        f"$\\mathbf{{{m}}}$ [${lo}$, ${hi}$]{count}{tex_mark}",
    )


def _tau_cell(tau: float | None, low: float | None = None, high: float | None = None) -> Cell:
    """``tau [low, high]`` (two decimals), ``tau`` alone without an interval, ``-`` without."""
    if tau is None:
        return _missing()
    t = f"{tau:.2f}"
    if low is None or high is None:
        return Cell(t, f"${t}$", f"**{t}**", f"$\\mathbf{{{t}}}$")
    lo, hi = f"{low:.2f}", f"{high:.2f}"
    return Cell(f"{t} [{lo}, {hi}]", f"${t}$ [${lo}$, ${hi}$]",
                f"**{t}** [{lo}, {hi}]", f"$\\mathbf{{{t}}}$ [${lo}$, ${hi}$]")  # fmt: skip


def _interval_of(trials: list[_Trial], quantity: str, rng, n_boot: int) -> stats.Interval:
    """The mean over the trials (seeds) of their means, two-level bootstrap interval."""
    return stats.hierarchical_interval([t.values(quantity) for t in trials], n_boot=n_boot,
                                       rng=rng)  # fmt: skip


def _same_pairing(a: list | None, b: list | None) -> bool:
    """Whether two recorded pairings agree where both have episodes (True if unknown)."""
    if a is None or b is None:
        return True
    n = min(len(a), len(b))
    return list(a[:n]) == list(b[:n])


@dataclass
class _RowTests:
    """The paired tests of one row: the comparisons and what they left out."""

    comparisons: list
    excluded: list  # run names of trials with per-episode values that were not paired
    untested: list  # methods without a single tested trial
    expert_note: str  # why the expert was not compared ("" where it was)

    def find(self, a: str, b: str):
        for c in self.comparisons:
            if {c.a, c.b} == {a, b}:
                return c
        return None


def _row_tests(by_method: dict, floor: _Trial | None, quantity: str, *, alpha: float,
               n_perm: int, rng) -> _RowTests:  # fmt: skip
    """The paired tests of one row (methods' trials, the expert's floor) on ``quantity``.

    Only trials with per-episode values enter, and of those only the ones scored by one
    protocol under one pairing of episodes with expert trajectories (where recorded):
    the floor's where any trial shares them (and then the expert is compared), else the
    row's most common protocol and its first trial's pairing (and the expert is not).
    """
    with_eps = [(m, t) for m, ts in by_method.items() for t in ts
                if t.episodes(quantity) is not None]  # fmt: skip
    reference = floor if floor is not None and floor.episodes(quantity) is not None else None
    note = "" if reference is not None else "no per-episode expert floor"
    if reference is not None and not any(
        t.protocol == reference.protocol and _same_pairing(t.pairing, reference.pairing)
        for _, t in with_eps
    ):
        reference, note = None, "the expert floor's protocol or pairing is no trial's"
    if reference is not None:
        protocol, pairing = reference.protocol, reference.pairing
    else:
        counts = Counter(t.protocol for _, t in with_eps)
        protocol, pairing = (counts.most_common(1)[0][0] if counts else None), None
    samples: dict = {}
    excluded = []
    for m, t in with_eps:
        if t.protocol != protocol or not _same_pairing(t.pairing, pairing):
            excluded.append(t.run)
            continue
        pairing = pairing if pairing is not None else t.pairing
        per_seed = samples.setdefault(m, {})
        key = t.seed if t.seed not in per_seed else (t.seed, t.run)
        per_seed[key] = t.episodes(quantity)
    comparisons = stats.paired_comparisons(
        samples,
        reference=None if reference is None else reference.episodes(quantity),
        alpha=alpha,
        n_perm=n_perm,
        rng=rng,
    )
    untested = [m for m in by_method if m not in samples]
    return _RowTests(comparisons, excluded, untested, note)


def _best(methods: list[str], means: dict, tests: _RowTests, higher: bool) -> str | None:
    """The method of the best mean where the paired test tells it from the runner-up."""
    present = sorted((m for m in methods if m in means), key=lambda m: -means[m] if higher
                     else means[m])  # fmt: skip
    if len(present) < 2 or means[present[0]] == means[present[1]]:
        return None
    first, second = present[:2]
    c = tests.find(first, second)
    if c is None or not c.distinguishable:
        return None
    better = c.difference > 0 if higher else c.difference < 0
    return first if better == (c.a == first) else None


def _samples_cell(by_method: dict, methods: list[str]) -> Cell:
    """The expert samples the methods trained on: one count, or each method's if unequal."""
    counts = {m: sorted({t.samples for t in by_method.get(m, []) if t.samples is not None})
              for m in methods}  # fmt: skip
    known = {c for v in counts.values() for c in v}
    if not known:
        return _missing()
    if len(known) == 1:
        return _text(str(known.pop()))
    parts = [f"{METHOD_LABELS.get(m, m)} {'/'.join(map(str, v))}" for m, v in counts.items() if v]
    return _text("unequal: " + ", ".join(parts))


def _protocol_sentence(trials: list[_Trial]) -> str:
    """What the trials' recorded protocols are, for a caption."""
    counts = Counter(t.protocol for t in trials)
    if not trials or set(counts) == {None}:
        return (" The trials do not record their protocol (evaluated before the held-out "
                "protocol).")  # fmt: skip
    if set(counts) == {"held-out"}:
        return (" Every trial is scored held-out: against expert trajectories no method "
                "trained on.")  # fmt: skip
    parts = [f"{n} {p or 'unrecorded'}" for p, n in sorted(counts.items(), key=str)]
    return (f" Protocols: {', '.join(parts)} trials; only trials of one protocol (the "
            "expert's where it is given) enter the paired tests.")  # fmt: skip


def _marks_text(quantity: str, alpha: float) -> str:
    """What the marks of resolution are: the caption text of the paired tests."""
    what = "Sinkhorn metric" if quantity == "sinkhorn" else "return"
    return (
        f"Resolution: per row, a two-sided paired sign-flip permutation test of the mean "
        f"per-episode difference in the {what}, of each method against the expert and of "
        "each pair of methods, the values paired by (seed, test episode index); against "
        "the expert, by test episode index: the mean over a method's seeds of its episode "
        "k with the expert's episode k, which starts from the same state and meets the "
        "same expert trajectory (each expert episode in one pair). Level "
        f"{alpha:g}, with Holm's correction over the comparisons of one row. The test "
        "treats the episodes of one seed as independent, which overstates the resolution "
        "between seeds: it tells these trained policies apart, not the methods over new "
        "seeds."
    )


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
    evaluations: Mapping | None = None,
    floors: Mapping | None = None,
    alpha: float = 0.05,
    n_boot: int = 2000,
    n_perm: int = 2000,
) -> tuple[Table, Table, Table]:
    """Per environment and trajectory count: each method's value over seeds, and the paper's.

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.run_summary.summarize_runs` rows (``run``, ``env_id``,
        ``trajectories``, ``method``, ``seed``, ``sinkhorn_mean``, ``return_mean``).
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
        Seeds the bootstraps and the permutation tests.
    evaluations : mapping, optional
        Run name (a row's ``run``) -> its ``evaluation.json`` dict, for the per-episode
        values (``sinkhorn_per_episode``, ``returns``), ``train_expert_samples``,
        ``protocol`` and ``pairing``; without it, or where a trial has none, the
        intervals resample its mean alone and the trial enters no test.
    floors : mapping, optional
        env_id -> the expert's held-out floor (an evaluation dict of the same format).
    alpha : float, default 0.05
        The level of the paired tests (after Holm's correction).
    n_boot, n_perm : int, default 2000
        Bootstrap resamples of each interval; sign patterns of each test.

    Returns
    -------
    main : Table
        Columns: environment, trajectories, each method's ``mean [95% interval]
        (seeds)`` (mean over seeds of the seeds' means, two-level bootstrap interval;
        ``†`` where indistinguishable from the expert), the expert's floor ``mean [95%
        episode interval]`` (where any environment has one), the expert samples of the
        row's trials (where any is recorded), then the paper's ``mean ± std``; the best
        of ours in bold only where the paired test tells it from the runner-up.
    iqm : Table
        Columns: environment, trajectories, each method's interquartile mean over seeds
        ``[95% stratified bootstrap interval]`` (:func:`occmatch.aggregate`); no bold.
    resolution : Table
        Columns: environment, trajectories, the methods indistinguishable from the
        expert, the pairs of methods indistinguishable from each other, and every test
        with its Holm-adjusted p-value and number of pairs.

    Raises
    ------
    ValueError
        An unknown ``quantity``, or invalid ``seed``, ``alpha``, ``n_boot``, ``n_perm``.
    TypeError
        ``floors`` or ``evaluations`` that are not mappings.
    """
    if quantity not in ("sinkhorn", "return"):
        raise ValueError(f"quantity must be 'sinkhorn' or 'return', got {quantity!r}")
    seed = _check_seed(seed)
    floors = _check_floors(floors)
    if evaluations is not None and not isinstance(evaluations, Mapping):
        raise TypeError(f"evaluations must be a mapping, got {type(evaluations).__name__}")
    groups = _trials(rows, evaluations)
    methods = [m for m in methods if any(k[2] == m for k in groups)]
    keys = _row_keys(groups, methods)
    shown = [t for k, ts in groups.items() if k[2] in methods for t in ts]
    c = _Comparison(
        quantity=quantity, methods=methods, paper=paper, paper_methods=paper_methods,
        seed=seed, floors=floors, alpha=alpha, n_boot=n_boot, n_perm=n_perm,
        with_floor=any(_floor(floors, e) is not None for e, _ in keys),
        with_samples=any(t.samples is not None for t in shown),
    )  # fmt: skip
    main, iqm, resolution = _comparison_frames(c, title, label, shown)
    for env, traj in keys:
        head = [_text(env), _text("-" if traj is None else str(traj))]
        ours, iqm_cells, tests = _compared_cells(c, env, traj, groups)
        main.rows.append([*head, *ours])
        iqm.rows.append([*head, *iqm_cells])
        resolution.rows.append([*head, *_resolution_cells(tests, methods)])
    return main, iqm, resolution


@dataclass
class _Comparison:
    """The settings of :func:`comparison_tables`, and which optional columns it shows."""

    quantity: str
    methods: list
    paper: Callable | None
    paper_methods: tuple[str, ...] | list[str]
    seed: int
    floors: dict | None
    alpha: float
    n_boot: int
    n_perm: int
    with_floor: bool
    with_samples: bool

    @property
    def higher(self) -> bool:
        """Whether larger is better (the return)."""
        return self.quantity == "return"

    @property
    def decimals(self) -> int:
        """The decimals of our values."""
        return 4 if self.quantity == "sinkhorn" else 1

    @property
    def what(self) -> str:
        """The quantity in words, for the captions."""
        if self.higher:
            return "return"
        return "Sinkhorn metric (fixed cosine cost; smaller is closer)"


def _comparison_caption(c: _Comparison, shown: list[_Trial]) -> str:
    """The caption of :func:`comparison_tables`' main table."""
    caption = (
        f"Test {c.what}: mean over seeds of each seed's mean over its test episodes [95% "
        "interval] (number of seeds). The interval is a two-level bootstrap: the seeds "
        "resampled with replacement, then each drawn seed's test episodes with "
        "replacement, the mean of the means taken, its 2.5 and 97.5 percentiles over "
        f"{c.n_boot} resamples seeded by the report's seed; with one seed, the interval of "
        "its episodes alone."
    )
    if c.with_floor:
        caption += (
            " Expert: the bundled expert scored by the same protocol against the same "
            "held-out expert trajectories (the floor), the mean over its test episodes "
            "[95% episode bootstrap interval]."
        )
    if c.with_samples:
        caption += (
            " Expert samples: the expert state-action samples the row's trials trained on "
            "(each method's where they are unequal)."
        )
    caption += _protocol_sentence(shown)
    if c.with_floor:
        caption += f" {_DAGGER}: indistinguishable from the expert."
    caption += (
        f" {_marks_text(c.quantity, c.alpha)} In bold the best of a row, only where that "
        "test tells it from the runner-up; the pairs of methods it cannot tell apart are "
        "listed in the resolution table."
    )
    if c.paper:
        caption += (
            " The paper's values (-v2 environments) are mean ± standard deviation over its "
            "50 test episodes, not in bold: without their episodes nothing tests them."
        )
    return caption


def _comparison_frames(c: _Comparison, title: str, label: str,
                       shown: list[_Trial]) -> tuple[Table, Table, Table]:  # fmt: skip
    """:func:`comparison_tables`' three tables, with their captions and headers, no rows."""
    labels = [METHOD_LABELS.get(m, m) for m in c.methods]
    paper_labels = [f"paper {METHOD_LABELS.get(m, m)}" for m in c.paper_methods] if c.paper else []
    header = ["Environment", "Trajectories", *labels]
    header += ["Expert"] if c.with_floor else []
    header += ["Expert samples"] if c.with_samples else []
    main = Table(title=title, caption=_comparison_caption(c, shown),
                 header=[*header, *paper_labels], label=label)  # fmt: skip
    iqm = Table(
        title=f"{title}: interquartile mean over seeds",
        caption=f"Test {c.what}: interquartile mean over seeds [95% stratified bootstrap "
        "interval]. Not in bold: the resolution of the means is in the tables beside.",
        header=["Environment", "Trajectories", *labels],
        label=f"{label}-iqm" if label else "",
    )
    resolution = Table(
        title=f"{title}: resolution",
        caption=f"{_marks_text(c.quantity, c.alpha)} Per row: the methods whose difference "
        "from the expert is not significant, the pairs of methods whose difference is not "
        "significant, and every test's Holm-adjusted p-value (pairs: the number of "
        "(seed, episode) pairs, or of episodes against the expert). Trials without "
        "per-episode values, or scored by another protocol or pairing than the expert's, "
        "are not tested.",
        header=["Environment", "Trajectories", "indistinguishable from the expert",
                "indistinguishable pairs", "tests: Holm-adjusted p (pairs)"],
        label=f"{label}-resolution" if label else "",
    )  # fmt: skip
    return main, iqm, resolution


def _compared_cells(c: _Comparison, env: str, traj, groups: dict):
    """One row of :func:`comparison_tables` after its environment and trajectory count.

    Returns
    -------
    main : list of Cell
        Each method's interval (the best in bold, ``†`` where indistinguishable from the
        expert), the expert's floor and the expert samples where shown, the paper's.
    iqm : list of Cell
        Each method's interquartile mean over seeds.
    tests : _RowTests
        The row's paired tests (for the resolution table).
    """
    import occmatch

    quantity, seed, decimals = c.quantity, c.seed, c.decimals
    by_method = {m: groups[env, traj, m] for m in c.methods if (env, traj, m) in groups}
    floor = _floor(c.floors, env)
    tests = _row_tests(by_method, floor, quantity, alpha=c.alpha, n_perm=c.n_perm,
                       rng=_rng(seed, "tests", quantity, env, traj))  # fmt: skip
    same = {t.a for t in tests.comparisons if t.b == "expert" and not t.distinguishable}
    intervals = {
        m: _interval_of(ts, quantity, _rng(seed, quantity, env, traj, m), c.n_boot)
        for m, ts in by_method.items()
    }
    best = _best(c.methods, {m: iv.mean for m, iv in intervals.items()}, tests, c.higher)
    ours, iqm_cells = [], []
    for m in c.methods:
        if m not in by_method:
            ours.append(_missing())
            iqm_cells.append(_missing())
            continue
        cell = _ci(intervals[m], decimals, len(by_method[m]), _DAGGER if m in same else "")
        ours.append(_bold(cell) if m == best else cell)
        v = np.array([t.mean(quantity) for t in by_method[m]])
        agg = occmatch.aggregate(v, seed=seed)
        iqm_cells.append(_interval(agg.iqm, agg.iqm_ci[0], agg.iqm_ci[1], decimals))
    if c.with_floor:
        ours.append(_missing() if floor is None else _ci(
            _interval_of([floor], quantity, _rng(seed, quantity, env, "expert"), c.n_boot),
            decimals,
        ))  # fmt: skip
    if c.with_samples:
        ours.append(_samples_cell(by_method, c.methods))
    pub_decimals = 3 if quantity == "sinkhorn" else 2
    for m in c.paper_methods if c.paper else ():
        value = c.paper(env, traj, m) if traj is not None else None
        ours.append(_missing() if value is None else _stat(*value, pub_decimals))
    return ours, iqm_cells, tests


def _resolution_cells(tests: _RowTests, methods: list[str]) -> list[Cell]:
    """A row of the resolution table: vs the expert, the pairs, every test's p."""
    name = {m: METHOD_LABELS.get(m, m) for m in methods} | {"expert": "expert"}
    if not tests.comparisons:
        why = "no per-episode values" if not tests.excluded else "no trials to pair"
        return [_missing(), _missing(), _text(f"- ({why})")]
    tested = [m for m in methods if m not in tests.untested]
    if not tests.expert_note:
        same = [name[c.a] for c in tests.comparisons if c.b == "expert" and not c.distinguishable]
        vs_expert = _text(", ".join(same) if same else "none")
    else:
        vs_expert = _text(f"- ({tests.expert_note})")
    pairs = [f"{name[c.a]} ≈ {name[c.b]}" for c in tests.comparisons
             if c.b != "expert" and not c.distinguishable]  # fmt: skip
    pair_cell = _text(", ".join(pairs) if pairs else "none") if len(tested) > 1 else _missing()

    def p(v: float) -> str:
        return "< 0.001" if v < 0.001 else f"{v:.3f}"

    listed = [f"{name[c.a]} vs {name[c.b]} {p(c.p_holm)} ({c.pairs})" for c in tests.comparisons]
    if tests.untested:
        listed.append("untested: " + ", ".join(name[m] for m in tests.untested))
    if tests.excluded:
        listed.append("not paired: " + ", ".join(tests.excluded))
    return [vs_expert, pair_cell, _text("; ".join(listed))]


def ablation_tables(
    rows: list[dict],
    *,
    seed: int = 0,
    evaluations: Mapping | None = None,
    floors: Mapping | None = None,
) -> list[Table]:
    """SIL with the fixed cosine cost against learned SIL (the paper's ablation, Table 4).

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.run_summary.summarize_runs` rows.
    seed : int, default 0
    evaluations, floors : mapping, optional
        As :func:`comparison_tables`.

    Returns
    -------
    list of Table
        Return, return IQM, return resolution, Sinkhorn metric, metric IQM, metric
        resolution (:func:`comparison_tables` with the methods ``sil-fixed`` and
        ``sil`` and the paper's ablation and SIL values); empty when no trial is of SIL
        with the fixed cost.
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
            evaluations=evaluations,
            floors=floors,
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


def _paired_rows(x: np.ndarray | None, y: np.ndarray | None, x_mean: float,
                 y_mean: float) -> np.ndarray:  # fmt: skip
    """Rows ``(x, y)`` of one trial's episodes, or its means alone where not paired."""
    if x is not None and y is not None and len(x) == len(y):
        return np.column_stack([x, y])
    return np.array([[x_mean, y_mean]])


def _tau(items: list[list[np.ndarray]], rng, n_boot: int) -> Cell:
    """Kendall's tau of the items' means with its two-level bootstrap interval, as a cell."""
    r = stats.rank_correlation(items, n_boot=n_boot, rng=rng)
    return _tau_cell(r.tau, r.low, r.high)


def ranking_table(
    rows: list[dict],
    methods: list[str],
    *,
    evaluations: Mapping | None = None,
    seed: int = 0,
    n_boot: int = 2000,
) -> Table | None:
    """Does the Sinkhorn metric rank the methods as the return does? Ours and the paper's.

    Per environment and trajectory count with at least two of ``methods``: the methods
    ordered by their mean metric over seeds (smallest first) and by their mean return
    (largest first), Kendall's tau-b between the two orders (1: the same order, -1: the
    reverse; of the negated metric against the return) with a 95% interval, the same
    tau over the row's trials (every method's every seed), and the paper's orders and
    tau from its published means of the same methods.

    The interval resamples each method's seeds, then each drawn seed's test episodes
    (an episode's metric and return together), and takes the 2.5 and 97.5 percentiles
    of tau over the resamples in which it is defined
    (:func:`occmatch_train.report_stats.rank_correlation`).

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.run_summary.summarize_runs` rows.
    methods : list of str
        The methods to rank (``sil-fixed`` included where given).
    evaluations : mapping, optional
        As :func:`comparison_tables`: the per-episode values; without them each trial's
        means are resampled as one value.
    seed : int, default 0
        Seeds the bootstrap.
    n_boot : int, default 2000

    Returns
    -------
    Table or None
        Columns: environment, trajectories, ours by metric, ours by return, ``tau
        [95% interval]`` of the means, tau of the trials, the paper's by metric, by
        return, tau; None when no row has two methods.
    """
    seed = _check_seed(seed)
    groups = _trials(rows, evaluations)
    keys = _row_keys(groups, methods)
    table = Table(
        title="Ranking: the Sinkhorn metric against the return",
        caption="Methods best first by their mean test Sinkhorn metric over seeds (smallest "
        "first) and by their mean test return (largest first); Kendall's tau-b between "
        "the two orders over the methods' means [95% interval of a two-level bootstrap: "
        "each method's seeds resampled with replacement, then each drawn seed's test "
        "episodes, an episode's metric and return together; percentiles over the "
        f"{n_boot} resamples where tau is defined, seeded by the report's seed] and over "
        "the row's trials (1: the metric ranks as the return does); the paper's orders and "
        "tau from its published means of the same methods.",
        header=["Environment", "Trajectories", "by metric", "by return",
                "tau (means) [95% CI]", "tau (trials)", "paper by metric", "paper by return",
                "paper tau"],
        label="tab:ranking",
    )  # fmt: skip
    for env, traj in keys:
        present = [m for m in methods if (env, traj, m) in groups]
        if len(present) < 2:
            continue
        by_method = {m: groups[env, traj, m] for m in present}
        means_m = [float(np.mean([t.sinkhorn for t in by_method[m]])) for m in present]
        means_r = [float(np.mean([t.ret for t in by_method[m]])) for m in present]
        trials_m = [t.sinkhorn for m in present for t in by_method[m]]
        trials_r = [t.ret for m in present for t in by_method[m]]
        items = [
            [_paired_rows(None if t.sinkhorn_episodes is None else -t.sinkhorn_episodes,
                          t.return_episodes, -t.sinkhorn, t.ret) for t in by_method[m]]
            for m in present
        ]  # fmt: skip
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
            _tau(items, _rng(seed, "ranking", env, traj), n_boot),
            _tau_cell(_kendall([-v for v in trials_m], trials_r)),
        ]
        if len(paper) >= 2:
            names, pm, pr = map(list, zip(*paper, strict=True))
            cells += [
                _order(names, pm, higher=False),
                _order(names, pr, higher=True),
                _tau_cell(_kendall([-v for v in pm], pr)),
            ]
        else:
            cells += [_missing(), _missing(), _missing()]
        table.rows.append(cells)
    return table if table.rows else None


#: The perturbed evaluations' modes in the order the table shows them, and their labels.
PERTURBED_MODES = {
    "stochastic": "stochastic",
    "noise_0.1": "noise 0.1",
    "noise_0.2": "noise 0.2",
}


def _perturbed(trial: _Trial, mode: str) -> _Trial | None:
    """A trial's evaluation under one perturbation, as a trial of its own."""
    result = trial.perturbed.get(mode)
    if result is None:
        return None
    try:
        return _from_evaluation(result, run=trial.run, seed=trial.seed)
    except (TypeError, ValueError):
        return None


def perturbed_tables(
    rows: list[dict],
    methods: list[str],
    *,
    evaluations: Mapping | None,
    floors: Mapping | None = None,
    seed: int = 0,
    n_boot: int = 2000,
) -> list[Table]:
    """The methods under perturbed actions, and whether the metric still ranks them.

    Parameters
    ----------
    rows : list of dict
        :func:`occmatch_train.run_summary.summarize_runs` rows.
    methods : list of str
        The methods to show, in row order.
    evaluations : mapping
        Run name -> its ``evaluation.json`` dict, whose ``perturbed`` maps a mode
        (``stochastic``: actions sampled from the policy; ``noise_0.1``, ``noise_0.2``:
        the deterministic action plus Gaussian noise of that standard deviation, in
        units of the action half-range) to an evaluation (``return_mean``,
        ``returns``, ``sinkhorn_mean``, ``sinkhorn_per_episode``, ...).
    floors : mapping, optional
        env_id -> the expert's held-out floor; its ``perturbed`` gives an expert row.
    seed : int, default 0
    n_boot : int, default 2000

    Returns
    -------
    list of Table
        Empty when no trial has a perturbed evaluation; else two tables. The first:
        per environment, trajectory count and method (and the expert), for each mode
        the return and the metric, ``mean [95% interval] (seeds)`` over seeds
        (two-level bootstrap). The second: per environment and trajectory count,
        Kendall's tau-b between the methods' order by the deterministic metric and
        their order by each mode's return, ``tau [95% interval]`` (:func:`ranking_table`'s
        bootstrap, an episode's deterministic metric and perturbed return resampled
        together where both are recorded for the same episodes).
    """
    seed = _check_seed(seed)
    floors = _check_floors(floors)
    groups = _trials(rows, evaluations)
    found = {mode for ts in groups.values() for t in ts for mode in t.perturbed}
    if not found:
        return []
    modes = [m for m in PERTURBED_MODES if m in found] + sorted(found - set(PERTURBED_MODES))
    names = [PERTURBED_MODES.get(m, m) for m in modes]
    keys = _row_keys(groups, methods)
    values = Table(
        title="Table 5: perturbed evaluation",
        caption="Test return and Sinkhorn metric of the trained policies under perturbed "
        "actions: stochastic (actions sampled from the policy), noise s (the deterministic "
        "action plus Gaussian noise of standard deviation s times the action half-range). "
        "Mean over seeds of each seed's mean over its test episodes [95% two-level "
        "bootstrap interval: seeds, then their episodes, resampled] (number of seeds); "
        "the expert's row is its own evaluation under the same perturbations, against the "
        "same held-out trajectories.",
        header=["Environment", "Trajectories", "Method",
                *[f"{n}: {q}" for n in names for q in ("return", "metric")]],
        label="tab:perturbed",
    )  # fmt: skip
    ranks = Table(
        title="Table 5: perturbed evaluation: rank correlation",
        caption="Kendall's tau-b between the methods' order by the deterministic held-out "
        "Sinkhorn metric (smallest first) and their order by each perturbed mode's return "
        "(largest first), over the methods' means (1: the metric ranks as that return "
        "does) [95% interval of a two-level bootstrap: each method's seeds, then their "
        "test episodes, an episode's metric and perturbed return together, seeded by the "
        "report's seed].",
        header=["Environment", "Trajectories", *[f"tau: metric vs {n} return" for n in names]],
        label="tab:perturbed-rank",
    )  # fmt: skip
    for env, traj in keys:
        head = [_text(env), _text("-" if traj is None else str(traj))]
        present = [m for m in methods if (env, traj, m) in groups]
        listed = [(m, METHOD_LABELS.get(m, m), groups[env, traj, m]) for m in present]
        floor = _floor(floors, env)
        if floor is not None and floor.perturbed:
            listed.append(("expert", "Expert (held-out floor)", [floor]))
        for m, name, trials in listed:
            cells = _perturbed_cells(trials, modes, m, env, traj, seed=seed, n_boot=n_boot)
            if any(c.markdown != "-" for c in cells):
                values.rows.append([*head, _text(name), *cells])
        taus = [
            _perturbed_tau([groups[env, traj, m] for m in present], mode,
                           _rng(seed, "perturbed-rank", mode, env, traj), n_boot)
            for mode in modes
        ]  # fmt: skip
        if any(c.markdown != "-" for c in taus):
            ranks.rows.append([*head, *taus])
    return [values] + ([ranks] if ranks.rows else [])


def _perturbed_cells(trials: list[_Trial], modes: list[str], method: str, env, traj, *,
                     seed: int, n_boot: int) -> list[Cell]:  # fmt: skip
    """A row of the perturbed table: per mode, the return and the metric of ``trials``."""
    cells = []
    for mode in modes:
        under = [p for p in (_perturbed(t, mode) for t in trials) if p is not None]
        for quantity, decimals in (("return", 1), ("sinkhorn", 4)):
            cells.append(_missing() if not under else _ci(
                _interval_of(under, quantity, _rng(seed, mode, quantity, env, traj, method),
                             n_boot),
                decimals, None if method == "expert" else len(under),
            ))  # fmt: skip
    return cells


def _perturbed_tau(by_method: list[list[_Trial]], mode: str, rng, n_boot: int) -> Cell:
    """Kendall's tau between the methods' deterministic metric and their ``mode`` return."""
    items = []
    for trials in by_method:
        seeds = []
        for t in trials:
            p = _perturbed(t, mode)
            if p is not None:
                x = None if t.sinkhorn_episodes is None else -t.sinkhorn_episodes
                seeds.append(_paired_rows(x, p.return_episodes, -t.sinkhorn, p.ret))
        if seeds:
            items.append(seeds)
    return _tau(items, rng, n_boot) if len(items) >= 2 else _missing()


def expert_table(env_ids) -> Table:
    """The returns of the experts of ``env_ids`` (the paper's first table; this report's Table 3).

    ``env_ids``: an iterable of str, as for :func:`bundled_floors`.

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
        info = read_json(d / "expert.json")
        ours = _missing()
        if isinstance(info, dict) and isinstance(info.get("evaluation"), dict):
            e = info["evaluation"]
            ours = _stat(e["return_mean"], e["return_std"], 1, e.get("episodes"))
        floor = read_json(d / "metric-floor.json")
        floor_cell = _missing()
        if isinstance(floor, dict) and "sinkhorn_mean" in floor:
            n = floor.get("expert", {}).get("trajectories")
            floor_cell = _stat(floor["sinkhorn_mean"], floor["sinkhorn_std"], 4, n)
        paper = pub.EXPERT_RETURN.get(pub.env_name(env))
        paper_cell = _missing() if paper is None else _stat(*paper, 2)
        table.rows.append([_text(env), ours, floor_cell, paper_cell])
    return table


# ---------------------------------------------------------------------- trials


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
    return sorted(d for d in runs.iterdir() if (d / CONFIG_FILE).is_file())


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
        if run_state.evaluation_is_current(d):
            out["evaluated"].append(str(d))
            continue
        if not has_policy(d):
            out["unfinished"].append(str(d))
            continue
        from .evaluation import evaluate_run

        cfg = read_json(d / CONFIG_FILE) or {}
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


def _curve(runs: list[list[dict]], key: str, *, geometric: bool = False):
    """The centre and band over runs of ``key`` per iteration (the runs that reached it).

    Returns ``x`` (mean environment steps, millions), ``centre``, ``low`` and ``high``:
    the mean and mean -+ std; or, ``geometric``, the geometric mean and geometric std
    of the positive values (the mean and std of their logarithms, exponentiated: the
    band ``centre / s`` to ``centre * s`` stays positive, for a log axis).
    """
    n = max(len(r) for r in runs)
    x, centre, low, high = [], [], [], []
    for k in range(n):
        at = [r[k] for r in runs if len(r) > k and key in r[k]]
        values = np.array([float(row[key]) for row in at])
        values = values[np.isfinite(values) & ((values > 0) if geometric else True)]
        if not values.size:
            continue
        x.append(np.mean([row["env_steps"] for row in at]) / 1e6)
        if geometric:
            logs = np.log(values)
            mid, spread = logs.mean(), logs.std()
            centre.append(np.exp(mid))
            low.append(np.exp(mid - spread))
            high.append(np.exp(mid + spread))
        else:
            centre.append(values.mean())
            low.append(values.mean() - values.std())
            high.append(values.mean() + values.std())
    return np.array(x), np.array(centre), np.array(low), np.array(high)


def plot_training(
    curves: dict,
    key: str,
    output,
    *,
    title: str,
    ylabel: str,
    expert: float | None = None,
    panel_titles: dict | None = None,
    panel_ylabels: dict | None = None,
) -> Path:
    """One panel per method, one curve per trajectory count, with a band over seeds.

    The panels share their y axis; it is logarithmic where the curves of ``key`` (any
    column but ``return_mean``) span more than a decade. On a linear axis each curve is
    the mean over seeds with a band of ± one std; on a log axis the geometric mean with
    a band of ×/÷ one geometric std (the mean and std of the logarithms of the positive
    values), which stays positive where the mean - std would not. The title ends with
    which of the two is drawn.

    Parameters
    ----------
    curves : dict
        method -> trajectories -> list of progress-row lists (one per seed).
    key : str
        The progress column plotted (``sinkhorn_fixed``, ``return_mean``).
    output : path-like
        The PNG to write.
    title : str
        The figure's title, before `` (mean ± std over seeds)`` or `` (geometric mean
        ×/÷ geometric std over seeds)``.
    ylabel : str
        The y label of the panels, shown once, on the leftmost panel without one of its
        own.
    expert : float, optional
        A dashed horizontal line (the expert's return).
    panel_titles : dict, optional
        method -> the title of its panel (default: its label).
    panel_ylabels : dict, optional
        method -> the y label of its panel, for a panel whose quantity differs from
        ``ylabel`` (its tick labels are shown too).

    Returns
    -------
    pathlib.Path
        The written PNG.

    Raises
    ------
    ValueError
        When ``curves`` holds no method.
    """
    from .run_summary import pyplot, save_figure

    plt = pyplot()
    methods = list(curves)
    if not methods:
        raise ValueError("curves must hold at least one method")
    width = max(6.4, 4.0 * len(methods) + 0.8)
    fig, axes = plt.subplots(
        1, len(methods), figsize=(width, 4.0), sharey=True, squeeze=False, layout="constrained"
    )
    order = sorted({t for c in curves.values() for t in c}, key=lambda t: (t is None, t))

    def trajectories(method):
        return sorted(curves[method], key=lambda t: (t is None, t))

    means = [
        v
        for m in methods
        for t in trajectories(m)
        for v in _curve(curves[m][t], key)[1]
        if np.isfinite(v) and v > 0
    ]
    log = key != "return_mean" and bool(means) and max(means) > 10 * min(means)
    for ax, method in zip(axes[0], methods, strict=True):
        for traj in trajectories(method):
            runs = curves[method][traj]
            x, centre, low, high = _curve(runs, key, geometric=log)
            if not x.size:
                continue
            color = f"C{order.index(traj) % 10}"  # one colour per trajectory count
            seeds = f"{len(runs)} seed{'s' if len(runs) > 1 else ''}"
            ax.plot(x, centre, color=color, label=f"{traj} traj. ({seeds})")
            ax.fill_between(x, low, high, color=color, alpha=0.2)
        if expert is not None:
            ax.axhline(expert, color="k", ls="--", lw=1, label="expert")
        ax.set_title((panel_titles or {}).get(method, METHOD_LABELS.get(method, method)))
        ax.set_xlabel("environment steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        own = (panel_ylabels or {}).get(method)
        if own:
            ax.set_ylabel(own)
            ax.tick_params(labelleft=True)
    shared = [ax for ax, m in zip(axes[0], methods, strict=True) if m not in (panel_ylabels or {})]
    if shared:
        shared[0].set_ylabel(ylabel)
        shared[0].tick_params(labelleft=True)
    if log:
        axes[0][0].set_yscale("log")
    band = "geometric mean \u00d7/\u00f7 geometric std" if log else "mean ± std"
    fig.suptitle(f"{title} ({band} over seeds)", fontsize=11)
    return save_figure(fig, output)


def _figures(evaluated: list[Path], out_dir: Path) -> tuple[list[tuple[str, str, Path]], set]:
    """The training figures of every environment, ``(env_id, kind, path)``, and the
    environments whose Sinkhorn figure has a panel of absorbing-form distances."""
    from .run_summary import expert_reference

    by_env: dict = {}
    # (env, method) whose sinkhorn_fixed is the absorbing-form distance: fixed-cost SIL
    # runs of the absorbing form logged before the plain monitor and sinkhorn_trained
    trained = set()
    for d in evaluated:
        cfg = read_json(d / CONFIG_FILE) or {}
        rows = read_rows(d)
        if not rows or "env_steps" not in rows[0]:
            continue  # BC logs epochs, not rollouts
        method = registry.method_of(cfg)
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
            absorbing = [m for m in sinkhorn if (env, m) in trained]
            path = plot_training(
                sinkhorn, "sinkhorn_fixed", out_dir / "figures" / f"sinkhorn-{slug}.png",
                title=f"{env}: Sinkhorn distance during training",
                ylabel="Sinkhorn distance (fixed cost, training pairs)",
                panel_titles={m: f"{METHOD_LABELS.get(m, m)}:\nits absorbing-form distance"
                              for m in absorbing},
                panel_ylabels={m: "Sinkhorn distance (fixed cost, absorbing form,\n"
                                  "training solves)" for m in absorbing},
            )  # fmt: skip
            figures.append((env, "sinkhorn", path))
        ref = expert_reference(env)
        path = plot_training(
            curves, "return_mean", out_dir / "figures" / f"return-{slug}.png",
            title=f"{env}: return during training",
            ylabel="return of the training episodes",
            expert=None if ref is None else ref["return_mean"],
        )  # fmt: skip
        figures.append((env, "return", path))
    return figures, {env for env, _ in trained}


#: The figure of every trial's test metric against its return, under ``figures/``.
METRIC_RETURN_FIGURE = "metric-return.png"

#: The markers of the methods in :func:`plot_metric_return`, in the methods' order.
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*", "<", ">", "h", "p")


def plot_metric_return(
    points: list[dict],
    output,
    *,
    floors: Mapping | None = None,
    ylabel: str = "test Sinkhorn metric (fixed cosine cost)",
) -> Path:
    """Each trial's test Sinkhorn metric against its return as a fraction of the expert's.

    One point per trial: a marker per method, a colour per environment, so that the
    trials of several environments share one axis (a return of 1 is the expert's, 0 a
    return of zero; a negative return, which HalfCheetah allows, is drawn where it
    falls, left of 0). A dashed vertical line marks the expert's return; a dotted
    horizontal line in an environment's colour its expert's metric floor, where given.
    The y axis is logarithmic where the metrics are positive and span more than a
    decade. The legend has one entry per method (its marker, in grey) and one per
    environment (its colour), methods first.

    Parameters
    ----------
    points : list of dict
        One per trial: ``env_id``, ``method``, ``sinkhorn`` (its test metric) and
        ``fraction`` (its test return divided by its environment's expert return).
    output : path-like
        As for :func:`plot_training`.
    floors : mapping, optional
        env_id -> the expert's metric floor in that environment.
    ylabel : str, default "test Sinkhorn metric (fixed cosine cost)"

    Returns
    -------
    pathlib.Path
        The written PNG, ``output``.

    Raises
    ------
    ValueError
        When ``points`` is empty.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from .run_summary import pyplot, save_figure

    if not points:
        raise ValueError("points must hold at least one trial")
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 4.8), layout="constrained")
    envs = sorted({p["env_id"] for p in points}, key=_env_key)
    order = list(METHOD_LABELS)
    methods = sorted({p["method"] for p in points},
                     key=lambda m: (order.index(m) if m in order else len(order), m))  # fmt: skip
    colour = {e: f"C{k % 10}" for k, e in enumerate(envs)}
    marker = {m: _MARKERS[k % len(_MARKERS)] for k, m in enumerate(methods)}
    for env in envs:
        for m in methods:
            at = [p for p in points if p["env_id"] == env and p["method"] == m]
            if at:
                ax.scatter([p["fraction"] for p in at], [p["sinkhorn"] for p in at],
                           color=colour[env], marker=marker[m], s=40, alpha=0.85)  # fmt: skip
        if floors and env in floors:
            ax.axhline(floors[env], color=colour[env], ls=":", lw=1.2)
    ax.axvline(1.0, color="k", ls="--", lw=1)
    metrics = np.array([p["sinkhorn"] for p in points], dtype=float)
    if (metrics > 0).all() and metrics.max() > 10 * metrics.min():
        ax.set_yscale("log")
    ax.set_xlabel("test return / the expert's return (1: the expert's)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    handles = [Line2D([], [], ls="none", marker=marker[m], color="0.4",
                      label=METHOD_LABELS.get(m, m)) for m in methods]  # fmt: skip
    handles += [Patch(color=colour[e], label=e) for e in envs]
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    dotted = "; dotted: each environment's expert floor" if floors else ""
    ax.set_title(
        "Test Sinkhorn metric against the return, one point per trial\n"
        f"(dashed: the expert's return{dotted})",
        fontsize=10,
    )
    return save_figure(fig, output)


def _expert_returns(env_ids, floors: Mapping | None) -> dict[str, float]:
    """env_id -> the expert return a trial's return is divided by in the figure.

    The expert's held-out floor's (the same protocol and test episodes as the trials)
    where ``floors`` has one, else the bundled ``expert.json``'s; environments with
    neither, or with an expert return that is not positive, are left out.
    """
    from .run_summary import expert_reference

    out = {}
    for env in set(env_ids):
        floor = _floor(floors, env)
        if floor is not None:
            value = floor.ret
        else:
            ref = expert_reference(env)
            value = None if ref is None else float(ref["return_mean"])
        if value is not None and np.isfinite(value) and value > 0:
            out[env] = value
    return out


def _metric_return_figure(rows: list[dict], evaluations: Mapping, floors: Mapping | None,
                          out_dir: Path) -> tuple[Path | None, list[str]]:  # fmt: skip
    """:func:`plot_metric_return` of every evaluated trial, into ``figures/``.

    Returns the figure's path (None when no trial's environment has an expert return)
    and the environments left out for want of one.
    """
    experts = _expert_returns((r["env_id"] for r in rows), floors)
    points = [
        {"env_id": r["env_id"], "method": r["method"], "sinkhorn": float(r["sinkhorn_mean"]),
         "fraction": float(r["return_mean"]) / experts[r["env_id"]],
         "protocol": (evaluations.get(r["run"]) or {}).get("protocol")}
        for r in rows
        if r["env_id"] in experts
    ]  # fmt: skip
    left_out = sorted({r["env_id"] for r in rows} - set(experts), key=_env_key)
    if not points:
        return None, left_out
    held_out = all(p["protocol"] == "held-out" for p in points)
    floor_metrics = {}
    for env in {p["env_id"] for p in points}:
        floor = _floor(floors, env)
        if held_out and floor is not None and floor.protocol == "held-out":
            floor_metrics[env] = floor.sinkhorn
    path = plot_metric_return(
        points, out_dir / "figures" / METRIC_RETURN_FIGURE, floors=floor_metrics,
        ylabel="held-out Sinkhorn metric (fixed cosine cost)" if held_out
        else "test Sinkhorn metric (fixed cosine cost)",
    )  # fmt: skip
    return path, left_out


# ---------------------------------------------------------------------- the report


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def write_report(sweep_dir, output=None, *, evaluate: bool = True, seed: int = 0,
                 echo: Callable = print, floors: Mapping | None = None) -> dict:  # fmt: skip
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
        Seeds the bootstrap intervals and the permutation tests.
    echo : callable, default print
        Receives one line per evaluation.
    floors : mapping, optional
        env_id -> the expert's held-out floor (an ``evaluation.json`` dict of the
        expert: ``sinkhorn_mean``, ``return_mean``, ``sinkhorn_per_episode``,
        ``returns``, ``perturbed``, ...), used instead of the bundled ones; default: the
        bundled ``metric-floor-heldout.json`` of each environment that has one
        (:func:`bundled_floors`).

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
        If no trial has an evaluation, or a floor lacks its means.
    TypeError
        If ``floors`` is not a mapping of env_id to dict, or ``seed`` not an integer.
    """
    from .run_summary import markdown_table, summarize_runs

    seed = _check_seed(seed)
    floors = _check_floors(floors)
    sweep_dir = Path(sweep_dir)
    out_dir = Path(output) if output is not None else sweep_dir / "report"
    dirs = trial_dirs(sweep_dir)
    state = _trial_states(sweep_dir, dirs, evaluate=evaluate, echo=echo)
    evaluated = [Path(p) for p in state["evaluated"]]
    if not evaluated:
        raise ValueError(
            f"no trial of {str(sweep_dir)!r} has an evaluation yet ({len(dirs)} run "
            "directories, none finished)"
        )
    rows = summarize_runs(evaluated)
    evaluations = {d.name: read_evaluation(d) for d in evaluated}
    if floors is None:
        floors = bundled_floors(r["env_id"] for r in rows)
    tables = _tables(rows, seed=seed, evaluations=evaluations, floors=floors)
    files: list[Path] = []
    for name, parts in tables.items():
        files.append(_write(out_dir / f"{name}.md", "\n".join(t.markdown() for t in parts)))
        tex = "% needs \\usepackage{booktabs}\n" + "\n".join(t.latex() for t in parts)
        files.append(_write(out_dir / f"{name}.tex", tex))
    trials_md = "## Every evaluated trial\n\n" + markdown_table(rows)
    files.append(_write(out_dir / "trials.md", trials_md))
    figures, absorbing = _figures(evaluated, out_dir)
    files += [p for *_, p in figures]
    scatter = _metric_return_figure(rows, evaluations, floors, out_dir)
    files += [scatter[0]] if scatter[0] is not None else []
    index = _index(sweep_dir, out_dir, tables, figures, state, rows, absorbing, scatter)
    files.insert(0, _write(out_dir / "index.md", index))
    return {"index": str(out_dir / "index.md"), "files": [str(f) for f in files], **state}


def _trial_states(sweep_dir: Path, dirs: list[Path], *, evaluate: bool, echo: Callable) -> dict:
    """What :func:`write_report` reports on: :func:`evaluate_pending`'s dict (evaluating
    what is pending only with ``evaluate``) and ``not_started``."""
    if evaluate:
        state = evaluate_pending(dirs, echo=echo)
    else:
        current = [d for d in dirs if run_state.evaluation_is_current(d)]
        state = {"evaluated": [str(d) for d in current], "evaluated_now": [], "errors": {},
                 "unfinished": [str(d) for d in dirs if d not in current]}  # fmt: skip
    state["not_started"] = _not_started(sweep_dir, dirs)
    return state


def _tables(rows: list[dict], *, seed: int, evaluations: dict, floors) -> dict[str, list]:
    """The report's tables, by file name (those that have rows), in the index's order."""
    common = dict(seed=seed, evaluations=evaluations, floors=floors)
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
            label="tab:sinkhorn", **common,
        ))  # fmt: skip
        tables["table2-return"] = list(comparison_tables(
            rows, quantity="return", methods=methods,
            paper=lambda e, t, m: pub.published("return", e, t, m),
            paper_methods=pub.METHODS, title="Table 2: return", label="tab:return",
            **common,
        ))  # fmt: skip
    tables["table3-experts"] = [expert_table(r["env_id"] for r in rows)]
    ablation = ablation_tables(rows, **common)
    if ablation:
        tables["table4-ablation"] = ablation
    ranked = methods + (["sil-fixed"] if found & {"sil-fixed"} else [])
    perturbed = perturbed_tables(rows, ranked, **common)
    if perturbed:
        tables["table5-perturbed"] = perturbed
    ranking = ranking_table(rows, ranked, evaluations=evaluations, seed=seed)
    if ranking is not None:
        tables["ranking"] = [ranking]
    return tables


def _not_started(sweep_dir: Path, dirs) -> list[str]:
    """The trials that the sweep's ``trials.json`` lists and that have no run directory."""
    listing = read_json(Path(sweep_dir) / "trials.json")
    if not isinstance(listing, list):
        return []
    have = {Path(d).name for d in dirs}
    names = [t.get("name") for t in listing if isinstance(t, dict)]
    return [n for n in names if isinstance(n, str) and n not in have]


#: The tables of ``index.md``: file name -> title.
_TABLE_TITLES = {
    "table1-sinkhorn": "Table 1: Sinkhorn metric (the paper's metric: fixed cosine cost, "
    "smaller is closer)",
    "table2-return": "Table 2: return",
    "table3-experts": "Table 3: expert returns",
    "table4-ablation": "Table 4: ablation, SIL with the fixed cost against learned SIL",
    "table5-perturbed": "Table 5: perturbed evaluation (stochastic actions, action "
    "noise) and whether the metric still ranks the methods by the perturbed return",
    "ranking": "Ranking: does the Sinkhorn metric order the methods as the return does?",
}


def _index(sweep_dir, out_dir, tables, figures, state, rows, absorbing=frozenset(),
           scatter=(None, [])) -> str:  # fmt: skip
    """The text of ``index.md``: what was evaluated, the tables, the figures, the notes.

    ``scatter`` is :func:`_metric_return_figure`'s path and the environments it left out.
    """
    lines = [
        f"# Report: {Path(sweep_dir).resolve().name}",
        "",
        f"{len(state['evaluated'])} evaluated trials of {str(sweep_dir)!r} "
        f"({len(state['evaluated_now'])} evaluated by this report), "
        f"{len(state['unfinished'])} unfinished, {len(state['errors'])} that could not be "
        "evaluated. Our values are means over seeds (each seed's value the mean over its "
        "test episodes) with a 95% two-level bootstrap interval (seeds, then their "
        "episodes), and the interquartile mean with a 95% stratified bootstrap interval; "
        "the paper's (-v2 environments) are mean ± standard deviation over its 50 test "
        "episodes. A paired permutation test per row (Holm-corrected, level 0.05) marks "
        "the methods indistinguishable from the expert's held-out floor and lists the "
        "pairs of methods indistinguishable from each other; the best of a row is in bold "
        "only where that test tells it from the runner-up.",
        "",
        "## Tables",
        "",
        *_table_lines(tables),
        "- [Every evaluated trial](trials.md)",
        "",
        "## Figures",
        "",
        *_metric_return_lines(*scatter, out_dir),
        *_figure_lines(figures, out_dir, absorbing),
    ]
    notes = _notes(sweep_dir, state, rows)
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def _table_lines(tables) -> list[str]:
    """The index's list of tables: a link to each written, else why there is none."""
    lines = []
    for name, title in _TABLE_TITLES.items():
        if name in tables:
            lines.append(f"- [{title}]({name}.md) ([LaTeX]({name}.tex))")
        elif name == "table4-ablation":
            lines.append(f"- {title}: no trial of SIL with the fixed cost in this sweep")
        elif name == "ranking":
            lines.append(f"- {title}: no environment and trajectory count with two methods")
        elif name == "table5-perturbed":
            lines.append(
                f"- {title}: no trial has a perturbed evaluation (`perturbed` in "
                "its evaluation.json), so no table"
            )
        else:
            lines.append(f"- {title}: no trial of BC, GAIL, AIRL or SIL in this sweep")
    return lines


def _metric_return_lines(path: Path | None, left_out: list[str], out_dir: Path) -> list[str]:
    """The index's heading, link and description of :func:`plot_metric_return`'s figure."""
    lines = ["### Every trial: the test metric against the return, across environments", ""]
    if path is None:
        return [*lines, "No trial's environment has an expert return to divide by, so no figure.",
                ""]  # fmt: skip
    rel = path.relative_to(out_dir).as_posix()
    lines += [
        f"![metric against return]({rel})",
        "",
        "One point per evaluated trial: its test Sinkhorn metric (y) against its test "
        "return divided by its environment's expert return (x; 1 is the expert's: the "
        "return of the expert's held-out floor where the environment has one, scored on "
        "the same test episodes, else the bundled expert's), a marker per method and a "
        "colour per environment, every trajectory count together. A trial with a negative "
        "return falls left of 0.",
        "",
    ]
    if left_out:
        lines += ["Left out, without an expert return: " + ", ".join(left_out) + ".", ""]
    return lines


def _figure_lines(figures, out_dir, absorbing) -> list[str]:
    """The index's figures, each under a heading, with a note on absorbing-form panels."""
    lines = []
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
    return lines


def _notes(sweep_dir, state, rows) -> list[str]:
    """The index's notes: unfinished, not started, failed and unconverged trials."""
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
    return notes


def _converged(run_dir: Path) -> bool:
    ev = read_evaluation(run_dir)
    return ev is None or ev.get("converged", True) is not False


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
