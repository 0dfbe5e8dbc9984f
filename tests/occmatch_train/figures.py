"""Checks of drawn matplotlib figures shared by the figure tests: the figures a module
saves, whether titles overlap, what a log axis plots."""

from __future__ import annotations

import numpy as np


def drawn_figures(monkeypatch, module) -> list:
    """The figures ``module.save_figure`` saves from now on, as ``(figure, renderer)``.

    Each is drawn first (``fig.canvas.draw()``), so its layout is final and the
    renderer measures its artists as written.
    """
    saved = []
    save = module.save_figure

    def spy(fig, output):
        fig.canvas.draw()
        saved.append((fig, fig.canvas.get_renderer()))
        return save(fig, output)

    monkeypatch.setattr(module, "save_figure", spy)
    return saved


def overlapping_titles(fig, renderer) -> list[str]:
    """The titles of visible axes whose box overlaps the suptitle's or another's."""
    boxes = [(ax.get_title(), ax.title.get_window_extent(renderer)) for ax in fig.axes]
    boxes = [(t, b) for (t, b), ax in zip(boxes, fig.axes, strict=True) if ax.get_visible() and t]
    if fig.get_suptitle():
        boxes.append(("(suptitle)", fig._suptitle.get_window_extent(renderer)))
    return sorted(
        {
            a
            for i, (a, box) in enumerate(boxes)
            for b, other in boxes[i + 1 :]
            if box.overlaps(other)
        }
        | {
            b
            for i, (_, box) in enumerate(boxes)
            for b, other in boxes[i + 1 :]
            if box.overlaps(other)
        }
    )


def plotted_y(ax) -> np.ndarray:
    """Every y value that ``ax``'s lines and filled bands draw (finite values only)."""
    ys = [np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()]
    for collection in ax.collections:
        ys += [path.vertices[:, 1] for path in collection.get_paths()]
    y = np.concatenate(ys) if ys else np.zeros(0)
    return y[np.isfinite(y)]
