"""``python -m occmatch score EXPERT LEARNER [LEARNER ...]``: score data files.

Each learner's episodes are scored against the expert's trajectories (the
paper's protocol: every expert trajectory subsampled every 20 steps from a
seeded random offset, one seeded random expert trajectory per learner episode,
the same pairing for every learner and every metric) by

- ``paper``: the paper's Sinkhorn metric (cosine cost, ``reg`` 0.01);
- ``termination``: the same with ``horizon`` (default: the longest expert
  episode), terminated episodes putting their remaining mass on an absorbing point;
- ``discounted``: the same with ``discount`` (default 0.99);
- ``wasserstein``: the exact transport cost with the same cost;
- ``mmd``: the squared MMD (RBF kernel, median bandwidth, V-statistic);

each the mean over episodes with a percentile bootstrap interval, and, with
several learners, :func:`occmatch.compare` of every pair on the paper's and the
termination-aware metrics. Features: ``state-action`` rows ``[s_norm, a]`` (the
paper's), ``state`` or ``action``; states are normalised by the expert's
statistics (the file's ``obs_mean`` / ``obs_std`` / ``obs_clip`` when it has them,
else the mean and standard deviation of the expert's observations, clipped at
5) unless ``--normalize none``. Plain ``(n, d)`` arrays are used as they are.
See :mod:`occmatch.io` for the file formats.

The command prints :func:`format_table` (at most :data:`WIDTH` characters a line) on
stdout, writes the whole result as JSON with ``--output``, and shows its progress on
stderr (:class:`StatusLine`; ``--quiet``: none).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from occmatch._npz import DEFAULT_MAX_BYTES
from occmatch.io import DataError, EpisodeFile, read_episodes
from occmatch.wasserstein import numpy_only_pot

__all__ = ["StatusLine", "format_table", "main", "score_files"]

METRICS = ("paper", "termination", "discounted", "wasserstein", "mmd")

#: The most characters in a line of :func:`format_table`.
WIDTH = 100


def _features(f: EpisodeFile, kind: str, stats: tuple | None) -> list:
    """Learner/expert episodes as mappings of feature rows with their flags."""
    out = []
    for e in f.episodes:
        if f.plain:
            x = e["actions"]
        else:
            s, a = e["observations"], e["actions"]
            if stats is not None:
                mean, std, clip = stats
                s = np.clip((s - mean) / std, -clip, clip)
            x = {"state-action": None, "state": s, "action": a}[kind]
            if x is None:
                x = np.hstack([s, a])
        out.append({"samples": x, "terminations": e["terminations"]})
    return out


def _stats(expert: EpisodeFile, normalize: str) -> tuple | None:
    if normalize == "none" or expert.plain:
        return None
    if expert.obs_mean is not None:
        return expert.obs_mean, expert.obs_std, expert.obs_clip or 5.0
    obs = np.concatenate([e["observations"] for e in expert.episodes])
    return obs.mean(axis=0), np.sqrt(obs.var(axis=0) + 1e-8), 5.0


def _mean_ci(values: np.ndarray, idx: np.ndarray, confidence: float) -> dict:
    q = 1.0 - confidence
    lo, hi = np.quantile(values[idx].mean(axis=1), [q / 2, 1 - q / 2])
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "ci": [float(lo), float(hi)],
    }


def score_files(
    expert_path: str | os.PathLike[str],
    learner_paths: list[str | os.PathLike[str]],
    *,
    features: str = "state-action",
    normalize: str = "expert",
    reg: float = 0.01,
    seed: int = 0,
    every: int = 20,
    horizon: int | None = None,
    discount: float = 0.99,
    n_boot: int = 1000,
    confidence: float = 0.95,
    max_bytes: int = DEFAULT_MAX_BYTES,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Score learner files against an expert file.

    Parameters
    ----------
    expert_path : path-like
    learner_paths : list of path-like
    features : {"state-action", "state", "action"}
    normalize : {"expert", "none"}
    reg : float
    seed : int
    every : int
        Expert subsampling step (1: no subsampling).
    horizon : int, optional
        Default: the longest expert episode.
    discount : float
    n_boot : int
    confidence : float
    max_bytes : int
        The most bytes the compressed arrays of one ``.npz`` may declare (see
        :func:`occmatch.io.read_episodes`).
    progress : callable, optional
        ``progress(stage, done, total)``, called with ``done = 0`` when a stage starts
        (each learner's five metrics, each comparison) and with ``done = 1 .. total``
        as its units (episodes, or one batch of solves) finish; the first call comes
        after every file was read and checked, so a refused input is reported before
        any progress. A :class:`StatusLine` shows them on a terminal or in a log. None:
        nothing is called.

    Returns
    -------
    dict
        JSON-ready: ``options``, ``expert`` (path, episodes), ``learners`` (one entry
        per file: path, episodes, mean length, terminated count and, per metric
        of :data:`METRICS`, ``mean``, ``std`` and ``ci``), ``comparisons`` (one per
        pair of learners and metric: the :class:`occmatch.Comparison` fields
        ``difference``, ``ci``, ``p_value``, ``significant``), ``seconds``.

    Raises
    ------
    DataError
        A bad file (see :func:`occmatch.io.read_episodes`) or files that do not fit
        together.
    """
    import occmatch

    t0 = time.perf_counter()
    report = progress if progress is not None else _no_progress
    expert, learners, experts, stats, horizon = _read_inputs(
        expert_path, learner_paths, features, normalize, horizon, max_bytes
    )
    labels = _labels([f.path for f in learners])
    n_max = max(len(f.episodes) for f in learners)
    pair_seq, boot_seq = np.random.SeedSequence(seed).spawn(2)
    pairing = occmatch.pair_episodes(n_max, len(experts), rng=np.random.default_rng(pair_seq))
    sub_every = None if every == 1 else every
    points = _expert_points(experts, sub_every, seed)
    ex_maps = [
        {
            "observations": e["samples"],
            "actions": e["samples"][:, :0],
            "terminations": e["terminations"],
        }
        for e in experts
    ]
    common = dict(
        reg=reg,
        seed=seed,
        subsample_every=sub_every,
        all_trajectories=False,
        pooled=False,
        bootstrap=0,
    )
    options = dict(
        features=features,
        normalize=normalize,
        reg=reg,
        seed=seed,
        every=every,
        horizon=horizon,
        discount=discount,
        n_boot=n_boot,
        confidence=confidence,
    )
    expert_flags = any(bool(e["terminations"].any()) for e in experts)
    rows, episode_sets = [], []
    for k, f in enumerate(learners):
        who = f"learner {k + 1}/{len(learners)} {labels[k]} ({len(f.episodes)} episodes)"
        row, episodes = _learner_row(
            f, _features(f, features, stats), pairing, ex_maps, points, common, boot_seq,
            horizon=horizon, expert_flags=expert_flags, discount=discount, n_boot=n_boot,
            confidence=confidence, report=report, who=who,
        )  # fmt: skip
        rows.append(row)
        episode_sets.append(episodes)
    comparisons = _comparisons(
        ex_maps, learners, labels, episode_sets,
        seed=seed, reg=reg, sub_every=sub_every, horizon=horizon, n_boot=n_boot,
        confidence=confidence, report=report,
    )  # fmt: skip
    return {
        "options": options,
        "expert": {"path": expert.path, "episodes": len(experts)},
        "learners": rows,
        "comparisons": comparisons,
        "seconds": time.perf_counter() - t0,
    }


def _read_inputs(
    expert_path: str | os.PathLike[str],
    learner_paths: list[str | os.PathLike[str]],
    features: str,
    normalize: str,
    horizon: int | None,
    max_bytes: int,
) -> tuple:
    """The expert and learner files of :func:`score_files`, read and checked.

    Returns
    -------
    expert : EpisodeFile
    learners : list of EpisodeFile
    experts : list of dict
        The expert's episodes as :func:`_features` gives them.
    stats : tuple or None
        The state normalisation of :func:`_stats`.
    horizon : int
        The given horizon, or the longest expert episode.

    Raises
    ------
    DataError
        A bad file, or an episode longer than the horizon.
    """
    expert = read_episodes(expert_path, max_bytes=max_bytes)
    # the learners' form and widths are checked from their headers, before their arrays
    learners = [read_episodes(p, like=expert, max_bytes=max_bytes) for p in learner_paths]
    stats = _stats(expert, normalize)
    experts = _features(expert, features, stats)
    if horizon is None:
        horizon = int(expert.lengths.max())
    for f in [expert, *learners]:
        if f.lengths.max() > horizon:
            i = int(np.argmax(f.lengths))
            raise DataError(
                f"{f.path}: episode {i} has {f.lengths[i]} steps, more than the horizon "
                f"{horizon}; give --horizon"
            )
    return expert, learners, experts, stats, horizon


def _expert_points(experts: list, sub_every: int | None, seed: int) -> list:
    """The expert points of the paper's metric, Wasserstein and MMD.

    :func:`occmatch.evaluate` draws the same offsets from the same seed for the
    weighted variants.

    Returns
    -------
    list of numpy.ndarray
        Each expert episode's samples, (n_k, d), or every ``sub_every``-th of them
        from a seeded random offset.
    """
    import occmatch

    sub_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[0])
    return [
        e["samples"]
        if sub_every is None
        else occmatch.subsample(e["samples"], every=sub_every, rng=sub_rng)
        for e in experts
    ]


def _learner_row(
    f: EpisodeFile,
    eps: list,
    pairing: np.ndarray,
    ex_maps: list,
    points: list,
    common: dict,
    boot_seq: np.random.SeedSequence,
    *,
    horizon: int,
    expert_flags: bool,
    discount: float,
    n_boot: int,
    confidence: float,
    report: Callable[[str, int, int], None],
    who: str,
) -> tuple[dict, tuple[list, list]]:
    """One learner's entry of :func:`score_files` from its episodes ``eps``.

    Returns
    -------
    row : dict
        ``path``, ``episodes``, ``mean_length``, ``terminated`` and, per metric of
        :data:`METRICS`, ``mean``, ``std``, ``ci`` and ``per_episode``.
    episodes : tuple (samples, flags)
        The episodes' feature rows, each (L_i, d), and whether each terminated.
    """
    samples = [e["samples"] for e in eps]
    flags = [bool(e["terminations"].any()) for e in eps]
    pair = pairing[: len(eps)]
    values = _metric_values(
        ex_maps, samples, flags, pair, points, common,
        horizon=horizon if any(flags) or expert_flags else None,
        discount=discount, report=report, who=who,
    )  # fmt: skip
    # The interval of every metric resamples the same episodes.
    idx = np.random.default_rng(boot_seq.spawn(1)[0]).integers(0, len(eps), size=(n_boot, len(eps)))
    row = {
        "path": f.path,
        "episodes": len(eps),
        "mean_length": float(f.lengths.mean()),
        "terminated": int(sum(flags)),
    }
    for name in METRICS:
        row[name] = _mean_ci(np.asarray(values[name]), idx, confidence)
        row[name]["per_episode"] = [float(v) for v in values[name]]
    return row, (samples, flags)


def _comparisons(
    ex_maps: list,
    learners: list,
    labels: list,
    episode_sets: list,
    *,
    seed: int,
    reg: float,
    sub_every: int | None,
    horizon: int,
    n_boot: int,
    confidence: float,
    report: Callable[[str, int, int], None],
) -> list:
    """Every pair of learners compared on the paper's and the termination-aware metrics.

    ``episode_sets`` holds each learner's ``(samples, flags)``, compared by
    :func:`occmatch.compare` against ``ex_maps``.

    Returns
    -------
    list of dict
        One per pair and metric: ``a``, ``b``, ``metric`` and the
        :class:`occmatch.Comparison` fields.
    """
    import occmatch

    comparisons = []
    for (i, a), (j, b) in itertools.combinations(enumerate(episode_sets), 2):
        for name, extra in (("paper", {}), ("termination", {"horizon": horizon})):
            stage = f"comparing {labels[i]} - {labels[j]}: {name}"
            report(stage, 0, 1)
            c = occmatch.compare(
                ex_maps,
                _maps(*a),
                _maps(*b),
                seed=seed,
                reg=reg,
                subsample_every=sub_every,
                n_boot=n_boot,
                n_perm=n_boot,
                confidence=confidence,
                **extra,
            )
            comparisons.append(
                {
                    "a": learners[i].path,
                    "b": learners[j].path,
                    "metric": name,
                    "difference": c.difference,
                    "ci": list(c.ci),
                    "p_value": c.p_value,
                    "significant": c.significant,
                    "alpha": c.alpha,
                    "paired": c.paired,
                }
            )
            report(stage, 1, 1)
    return comparisons


def _metric_values(
    ex_maps: list,
    samples: list,
    flags: list,
    pair: np.ndarray,
    points: list,
    common: dict,
    *,
    horizon: int | None,
    discount: float,
    report: Callable[[str, int, int], None],
    who: str,
) -> dict:
    """Each metric of :data:`METRICS` on one learner's episodes, as ``(n_episodes,)`` arrays.

    ``horizon`` None: no episode terminated on either side, so the termination-aware
    solves would be the paper's, bit for bit; they are not repeated.
    """
    import occmatch

    def solved(metric: str, **extra: Any) -> np.ndarray:
        report(f"{who}: {metric}", 0, 1)
        eps = _maps(samples, flags) if "horizon" in extra else samples
        out = occmatch.evaluate(ex_maps, eps, pairing=pair, **common, **extra).per_episode
        report(f"{who}: {metric}", 1, 1)
        return np.asarray(out)

    def per_episode(metric: str, distance: Callable) -> np.ndarray:
        out: list[float] = []
        report(f"{who}: {metric}", 0, len(samples))
        for j, y in zip(pair, samples, strict=True):
            out.append(float(distance(points[j], y)))
            report(f"{who}: {metric}", len(out), len(samples))
        return np.array(out)

    values = {"paper": solved("paper")}
    values["termination"] = (
        values["paper"] if horizon is None else solved("termination", horizon=horizon)
    )
    values["discounted"] = solved("discounted", discount=discount)
    values["wasserstein"] = per_episode("wasserstein", occmatch.wasserstein_distance)
    values["mmd"] = per_episode("mmd", lambda x, y: occmatch.mmd(x, y, unbiased=False))
    return values


def _no_progress(stage: str, done: int, total: int) -> None:
    """The ``progress`` of :func:`score_files` when none is given: nothing."""


def _labels(paths: list) -> list[str]:
    """The shortest trailing parts of ``paths`` that tell them apart (file names if unique).

    ``runs/a/episodes.npz`` and ``runs/b/episodes.npz`` become ``a/episodes.npz`` and
    ``b/episodes.npz``; the same path given twice keeps its file name.
    """
    parts = [Path(p).parts or (str(p),) for p in paths]
    depth = 1
    while True:
        labels = ["/".join(q[-depth:]) for q in parts]
        distinct = {str(Path(p)) for p in paths}
        if len(set(labels)) == len(distinct) or depth >= max(len(q) for q in parts):
            return labels
        depth += 1


def _maps(samples: list, flags: list) -> list:
    """Episodes as mappings whose terminations carry each episode's flag."""
    out = []
    for x, t in zip(samples, flags, strict=True):
        term = np.zeros(len(x), bool)
        term[-1] = t
        out.append({"observations": x, "actions": x[:, :0], "terminations": term})
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m occmatch score",
        description="Score learner data against expert data (see occmatch.score and occmatch.io).",
    )
    p.add_argument(
        "expert",
        help="expert data: .npz (Minari field layout), .npy, or a Minari dataset directory",
    )
    p.add_argument("learners", nargs="+", metavar="learner", help="learner data files, same forms")
    p.add_argument(
        "--features",
        choices=("state-action", "state", "action"),
        default="state-action",
        help="the columns compared (default: state-action, the paper's [s_norm, a])",
    )
    p.add_argument(
        "--normalize",
        choices=("expert", "none"),
        default="expert",
        help="normalise states by the expert's statistics (default) or not",
    )
    p.add_argument("--reg", type=float, default=0.01, help="entropic regularisation (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="seed of pairing, subsampling, bootstrap")
    p.add_argument(
        "--every",
        type=int,
        default=20,
        help="subsample expert trajectories every this many steps from seeded offsets "
        "(default 20; 1: none)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="horizon of the termination-aware metric (default: the longest expert episode)",
    )
    p.add_argument(
        "--discount",
        type=float,
        default=0.99,
        help="discount of the discounted metric (default 0.99)",
    )
    p.add_argument(
        "--bootstrap",
        type=int,
        default=1000,
        help="bootstrap resamples and permutations (default 1000)",
    )
    p.add_argument("--confidence", type=float, default=0.95, help="interval level (default 0.95)")
    p.add_argument(
        "--output", type=Path, default=None, help="write the results as JSON to this file"
    )
    p.add_argument(
        "--max-decompressed-mb",
        type=float,
        default=DEFAULT_MAX_BYTES / 2**20,
        metavar="MB",
        help="the most MiB that the compressed arrays of one .npz may declare "
        f"(default {DEFAULT_MAX_BYTES // 2**20}); uncompressed arrays are bounded by the "
        "file's size",
    )
    p.add_argument(
        "--quiet",
        action="store_true",
        help="show no progress on stderr (default: a status line on a terminal, else a line "
        "per stage)",
    )
    return p


def _check_options(args: argparse.Namespace) -> None:
    if args.reg <= 0 or not np.isfinite(args.reg):
        raise DataError(f"option --reg must be positive, got {args.reg}")
    if args.seed < 0:
        raise DataError(f"option --seed must be nonnegative, got {args.seed}")
    if args.every < 1:
        raise DataError(f"option --every must be >= 1, got {args.every}")
    if args.horizon is not None and args.horizon < 1:
        raise DataError(f"option --horizon must be >= 1, got {args.horizon}")
    if not 0.0 < args.discount <= 1.0:
        raise DataError(f"option --discount must lie in (0, 1], got {args.discount}")
    if args.bootstrap < 1:
        raise DataError(f"option --bootstrap must be >= 1, got {args.bootstrap}")
    if not 0.0 < args.confidence < 1.0:
        raise DataError(f"option --confidence must lie in (0, 1), got {args.confidence}")
    mb = args.max_decompressed_mb
    if not (np.isfinite(mb) and mb > 0):
        raise DataError(f"option --max-decompressed-mb must be positive, got {mb}")
    if args.output is not None:
        _check_output(args.output, [args.expert, *args.learners])


def _check_output(output: Path, inputs: list) -> None:
    """Refuse an ``--output`` that could not be written, before any scoring work."""
    if output.resolve() in {Path(p).resolve() for p in inputs}:
        raise DataError(f"option --output {output} is an input file; it would be overwritten")
    if output.is_dir():
        raise DataError(f"option --output {output} is a directory, not a file")
    if output.exists() and not output.is_file():
        raise DataError(f"option --output {output} exists and is not a regular file")
    parent = output.parent
    nearest = next(q for q in [parent, *parent.parents] if q.exists())
    if not nearest.is_dir():
        raise DataError(f"option --output {output}: {nearest} is a file, not a directory")
    if nearest != parent:
        raise DataError(f"option --output {output}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise DataError(f"option --output {output}: directory {parent} is not writable")


class StatusLine:
    """The ``progress`` of :func:`score_files` shown on a text stream.

    On a terminal, one status line rewritten in place: the seconds since the start, the
    stage and its count (``wasserstein 12/50``), erased by :meth:`close`. Elsewhere (a
    pipe, a log file), one line per stage when it starts, without counts.

    Parameters
    ----------
    stream : text stream, optional
        Default :data:`sys.stderr`.
    live : bool, optional
        Rewrite one line in place; default: whether ``stream`` is a terminal.
    """

    def __init__(self, stream: TextIO | None = None, *, live: bool | None = None):
        self.stream = sys.stderr if stream is None else stream
        if live is None:
            isatty = getattr(self.stream, "isatty", None)
            live = bool(isatty()) if callable(isatty) else False
        self.live = live
        self._t0 = time.perf_counter()
        self._shown = False

    def __call__(self, stage: str, done: int, total: int) -> None:
        """Show that ``done`` of the ``total`` units of ``stage`` are finished.

        Returns
        -------
        None
        """
        elapsed = time.perf_counter() - self._t0
        if self.live:
            count = f" {done}/{total}" if total > 1 else ""
            text = _fit(
                f"[{elapsed:5.1f} s] {stage}{count}", max(self._columns() - 1, 20), keep="both"
            )
            self.stream.write(f"\r{text}\x1b[K")  # back to the line's start, clear its rest
            self._shown = True
        elif done == 0:
            self.stream.write(f"[{elapsed:5.1f} s] {stage}\n")
        else:
            return
        self.stream.flush()

    def close(self) -> None:
        """Erase the status line on a terminal (the lines of a log stay).

        Returns
        -------
        None
        """
        if self.live and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

    def _columns(self) -> int:
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, OSError, ValueError):
            return shutil.get_terminal_size((WIDTH, 24)).columns


def p_value_text(p: float, n_perm: int) -> str:
    """A permutation p-value as the text its resolution supports.

    With ``n_perm`` permutations the smallest p-value is ``1 / (n_perm + 1)``: a test
    that reached it says only that p is at most that bound, rounded up.

    Parameters
    ----------
    p : float
        The p-value, ``(1 + #{|d*| >= |d|}) / (1 + n_perm)``.
    n_perm : int
        The number of permutations.

    Returns
    -------
    str
        ``"p <= 0.001"`` at the bound of 1,000 permutations, else ``"p = 0.0123"``.

    Examples
    --------
    >>> p_value_text(1 / 1001, 1000)
    'p <= 0.001'
    >>> p_value_text(0.25, 1000)
    'p = 0.2500'
    """
    bound = 1.0 / (int(n_perm) + 1)
    if p <= bound * (1 + 1e-9):
        return f"p <= {math.ceil(bound * 1e4 - 1e-9) / 1e4:g}"
    return f"p = {p:.4f}"


def _fit(text: str, width: int, *, keep: str = "end") -> str:
    """``text`` cut to ``width`` characters with an ellipsis, keeping its end
    (``keep="end"``: a path's file name) or both its ends (``"both"``)."""
    if len(text) <= width:
        return text
    if keep == "end":
        return "…" + text[len(text) - width + 1 :]
    head = (width - 1) // 2
    return text[:head] + "…" + text[len(text) - (width - 1 - head) :]


def format_table(result: dict) -> str:
    """The printed report of :func:`score_files`, every line at most :data:`WIDTH` wide.

    Three parts: the learners (episodes, mean length, terminated episodes); each
    metric of :data:`METRICS` for every learner, grouped by metric, as the mean over
    episodes with its bootstrap interval; and the pairwise comparisons, grouped by
    pair. Learners are named by the shortest trailing parts of their paths that tell
    them apart; a name or path too long for its column is cut with an ellipsis. The
    per-episode values, the standard deviations and every option are in the result
    (the JSON of ``--output``), not in the table.

    Parameters
    ----------
    result : dict
        As :func:`score_files` returns it.

    Returns
    -------
    str
        The report's lines joined by newlines, without a final newline; no line is
        longer than :data:`WIDTH` characters.
    """
    o = result["options"]
    conf = round(100 * o["confidence"])
    lines = [
        "expert: " + _fit(str(result["expert"]["path"]), WIDTH - len("expert: ")),
        f"  {result['expert']['episodes']} trajectories, every {o['every']} steps; "
        f"horizon {o['horizon']}, discount {o['discount']}, reg {o['reg']}",
    ]
    learners = result["learners"]
    labels = _labels([r["path"] for r in learners])
    # a metric's row is the name and 46 characters (metric 12, mean 2 + 8, interval 3 + 17
    # for "[-0.0001, 0.0123]"), so names are cut at WIDTH - 46
    name_w = min(max([len("learner"), *map(len, labels)]), WIDTH - 46)
    names = [_fit(label, name_w, keep="both") for label in labels]
    if learners:
        head = f"{'learner':<{name_w}}  {'episodes':>8}  {'mean length':>11}  {'terminated':>10}"
        lines += ["", head, "-" * len(head)]
        for name, r in zip(names, learners, strict=True):
            lines.append(
                f"{name:<{name_w}}  {r['episodes']:>8}  {r['mean_length']:>11.1f}"
                f"  {r['terminated']:>10}"
            )
        head = f"{'metric':<12}{'learner':<{name_w}}  {'mean':>8}   {conf}% interval"
        lines += ["", head, "-" * len(head)]
        for m in METRICS:
            for k, (name, r) in enumerate(zip(names, learners, strict=True)):
                lo, hi = r[m]["ci"]
                lines.append(
                    f"{m if k == 0 else '':<12}{name:<{name_w}}  {r[m]['mean']:>8.4f}"
                    f"   [{lo:.4f}, {hi:.4f}]"
                )
        lines.append(
            f"each metric: mean over episodes [{conf}% bootstrap interval]; smaller is closer "
            "to the expert"
        )
    if result["comparisons"]:
        label = dict(zip([r["path"] for r in learners], labels, strict=True))
        lines += ["", f"pairwise: difference A - B [{conf}% interval], permutation p-value"]
        pair = None
        for c in result["comparisons"]:
            if (c["a"], c["b"]) != pair:
                pair = (c["a"], c["b"])
                a, b = (label.get(x, Path(x).name) for x in pair)
                if len(a) + len(b) + 3 > WIDTH:  # each name keeps both its ends
                    a, b = (_fit(x, (WIDTH - 3) // 2, keep="both") for x in (a, b))
                lines.append(f"{a} - {b}")
            mark = "significant" if c["significant"] else "not significant"
            lines.append(
                f"  {c['metric']:<12}{c['difference']:>+9.4f}  "
                f"[{c['ci'][0]:+.4f}, {c['ci'][1]:+.4f}]  "
                f"{p_value_text(c['p_value'], o['n_boot'])} ({mark} at {c['alpha']})"
            )
    lines.append(f"({result['seconds']:.2f} s)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the ``score`` command; returns the exit status (2 for bad files or options)."""
    args = _parser().parse_args(argv)
    numpy_only_pot()  # the files hold numpy data
    progress = None if args.quiet else StatusLine(sys.stderr)
    try:
        _check_options(args)
        result = score_files(
            args.expert,
            args.learners,
            features=args.features,
            normalize=args.normalize,
            reg=args.reg,
            seed=args.seed,
            every=args.every,
            horizon=args.horizon,
            discount=args.discount,
            n_boot=args.bootstrap,
            confidence=args.confidence,
            max_bytes=max(1, int(args.max_decompressed_mb * 2**20)),
            progress=progress,
        )
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if progress is not None:
            progress.close()  # the status line is erased before the table or the error
    print(format_table(result))
    if args.output is not None:
        try:
            args.output.write_text(json.dumps(result, indent=1) + "\n")
        except OSError as exc:
            print(f"error: --output {args.output}: {exc}", file=sys.stderr)
            return 2
    return 0
