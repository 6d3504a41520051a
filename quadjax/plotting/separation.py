"""Figure of the separation principle measured: how much of the state-feedback region output
feedback recovers, and how far its trajectories stay from their twins'
(:func:`quadjax.analysis.separation.recovery_table`)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from .adaptive import _plain_ticks
from .heatmaps import axis_label, is_log_spaced, number_text

THETA = "observer.theta"


def _numeric(column) -> bool:
    return np.issubdtype(np.asarray(column).dtype, np.number)


def recovery_axes(table, grid: list[str]) -> tuple[str, str | None, list[str]]:
    """(x axis, the axis drawn as lines, the axes of the panels): Theta on x where it is swept."""
    order = sorted(grid, key=lambda dim: dim != THETA)
    return order[0], (order[1] if len(order) > 1 else None), order[2:]


def recovery_figure(table, grid: list[str]):
    """Two rows of panels, one column per value of the panel axes: the recovery share with its
    exact interval, and the median recovery position error, against x, one line per value of
    the line axis."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    x, line, panels = recovery_axes(table, grid)
    panel_values = list(itertools.product(*(sorted(table[p].unique()) for p in panels))) or [()]
    figure, axes = plt.subplots(
        2, len(panel_values), figsize=(4.4 * len(panel_values) + 1.2, 7.0), squeeze=False,
        sharex=True, sharey="row",
    )  # fmt: skip
    lines = sorted(table[line].unique()) if line else [None]
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, len(lines)))
    for column, values in enumerate(panel_values):
        rows = table
        for dim, value in zip(panels, values):
            rows = rows[rows[dim] == value]
        share_axes, error_axes = axes[0, column], axes[1, column]
        for colour, value in zip(colours, lines):
            part = rows if line is None else rows[rows[line] == value]
            part = part.sort_values(x)
            label = None if line is None else f"{line} = {number_text(value)}"
            share_axes.plot(part[x], part["recovery_share"], "o-", color=colour, label=label, ms=4)
            share_axes.fill_between(part[x], part["recovery_ci_low"], part["recovery_ci_high"],
                                    color=colour, alpha=0.15, lw=0)  # fmt: skip
            error_axes.plot(
                part[x], part["recovery_position_error_median"], "o-", color=colour, ms=4
            )
        title = ", ".join(f"{axis_label(d)} = {number_text(v)}" for d, v in zip(panels, values))
        share_axes.set_title(title, fontsize=9)
        share_axes.set_ylim(-0.02, 1.02)
        error_axes.set_yscale("log")
        error_axes.set_xlabel(axis_label(x))
        for each in (share_axes, error_axes):
            if _numeric(table[x]) and is_log_spaced(table[x].unique()):
                each.set_xscale("log")
            _plain_ticks(each)
            each.grid(alpha=0.3)
    axes[0, 0].set_ylabel("share of the twin's successes\nrecovered (95 % interval)")
    axes[1, 0].set_ylabel("median recovery\nposition error (m)")
    if line is not None:
        handles, labels = axes[0, 0].get_legend_handles_labels()
        figure.legend(handles, labels, loc="lower center", ncols=min(len(lines), 3), fontsize=8,
                      frameon=False)  # fmt: skip
    figure.suptitle("Output feedback against its state-feedback twin", fontsize=11)
    rows_of_legend = 0 if line is None else -(-len(lines) // 3)
    figure.tight_layout(rect=(0, 0.035 * rows_of_legend, 1, 0.97))
    return figure


def plot_recovery(ds, csv: str | Path, figure_paths=(), **thresholds):
    """Write the :func:`~quadjax.analysis.separation.recovery_table` of a results dataset run
    with the state-feedback twin to ``csv`` and, where the study has an axis, its figure to
    each of ``figure_paths``; returns the table and the first figure's path (None: none)."""
    from matplotlib import pyplot as plt

    from ..analysis.separation import recovery_table

    table = recovery_table(ds, **thresholds)
    Path(csv).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(csv, index=False)
    grid = [dim for dim in ds["diverged"].dims if dim != "seed"]
    if not grid or not figure_paths:
        return table, None
    figure = recovery_figure(table, grid)
    for path in figure_paths:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=100)
    plt.close(figure)
    return table, Path(figure_paths[0])
