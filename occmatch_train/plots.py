"""Training-curve plots from ``progress.csv`` files (``plot-progress`` command)."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cli import register_command

__all__ = ["PlotConfig", "plot_progress", "read_progress"]


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, output) -> Path:
    """Write ``fig`` to the PNG ``output`` (parents created), close it, return the path."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output)
    pyplot().close(fig)
    return output


def paths_and_labels(paths, labels, name, default_label) -> tuple[list[Path], list[str]]:
    """``paths`` as Paths and one legend label each (``default_label(path)`` if none).

    Raises ValueError naming ``name`` when ``paths`` is empty or the counts differ.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError(f"{name} must name at least one path")
    labels = list(labels) if labels else [default_label(p) for p in paths]
    if len(labels) != len(paths):
        raise ValueError(f"labels has {len(labels)} entries for {len(paths)} {name}")
    return paths, labels


def read_progress(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a training ``progress.csv`` into columns.

    Returns
    -------
    dict of str to numpy.ndarray
        One float64 array of shape (n_rows,) per column.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"progress file {str(path)!r} does not exist")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"progress file {str(path)!r} has no rows")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def plot_progress(
    csv_paths, output: str | os.PathLike, labels=None, title: str | None = None
) -> Path:
    """Plot mean training return (with min-max band) against environment steps.

    Parameters
    ----------
    csv_paths : sequence of path-like
        ``progress.csv`` files written by the ``expert`` command.
    output : path-like
        PNG file to write.
    labels : sequence of str, optional
        Legend labels (default: parent directory names).
    title : str, optional

    Returns
    -------
    pathlib.Path
        The written PNG path.
    """
    plt = pyplot()
    csv_paths, labels = paths_and_labels(csv_paths, labels, "csv_paths", lambda p: p.parent.name)
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
    for path, label in zip(csv_paths, labels, strict=True):
        cols = read_progress(path)
        steps = cols["env_steps"] / 1e6
        (line,) = ax.plot(steps, cols["return_mean"], label=label)
        ax.fill_between(
            steps, cols["return_min"], cols["return_max"], color=line.get_color(), alpha=0.15
        )
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("training return (stochastic policy)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, output)


@dataclass
class PlotConfig:
    """Plot training returns from progress.csv files into a PNG."""

    csv: tuple[str, ...] = field(
        default=("runs/expert/Hopper-v5-seed0/progress.csv",),
        metadata={"help": "progress.csv files to plot."},
    )
    output: str = field(default="runs/training-curve.png", metadata={"help": "PNG file to write."})
    labels: tuple[str, ...] = field(
        default=(), metadata={"help": "Legend labels, one per csv (default: directory names)."}
    )
    title: str | None = field(default=None, metadata={"help": "Figure title."})


@register_command("plot-progress", PlotConfig, "Plot training curves from progress.csv files.")
def _run(cfg: PlotConfig) -> int:
    print(plot_progress(cfg.csv, cfg.output, cfg.labels, cfg.title))
    return 0
