"""Heatmaps and line plots of a sweep's cells, each written with the CSV of its numbers.

Figures are standalone :class:`matplotlib.figure.Figure` objects rendered with Agg, like the
trajectory figures.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..analysis.cells import VARIANT, CellTable, cell_table, dim_of, grid_dims
from ..analysis.datasets import metric_units

DPI = 120
QUANTITIES = ("success", "diverged", "median", "p95")
QUANTITY_LABELS = {
    "success": "success probability",
    "diverged": "divergence rate",
    "median": "median",
    "p95": "95th percentile",
}


def is_log_spaced(values) -> bool:
    """Increasing positive values with a constant ratio, or spanning a decade or more."""
    values = np.asarray(values, float)
    if values.size < 2 or np.any(values <= 0) or np.any(np.diff(values) <= 0):
        return False
    ratios = values[1:] / values[:-1]
    constant = (
        values.size > 2 and bool(np.allclose(ratios, ratios[0], rtol=1e-6)) and ratios[0] > 1.5
    )
    return constant or values[-1] / values[0] >= 10


def cell_edges(values, log: bool) -> np.ndarray:
    """Edges of cells centred on ``values`` (geometric midpoints on a log axis)."""
    values = np.asarray(values, float)
    if values.size == 1:
        v = values[0]
        return np.array([v / 1.5, v * 1.5]) if log and v > 0 else np.array([v - 0.5, v + 0.5])
    if log:
        mids = np.sqrt(values[1:] * values[:-1])
        return np.concatenate([[values[0] ** 2 / mids[0]], mids, [values[-1] ** 2 / mids[-1]]])
    mids = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - mids[0]], mids, [2 * values[-1] - mids[-1]]])


def axis_values(ds: xr.Dataset, dim: str) -> tuple[np.ndarray, str]:
    """Values plotted along a grid dimension, and their label (the dimension's key)."""
    if dim in ds.coords and np.issubdtype(ds[dim].dtype, np.number):
        return np.asarray(ds[dim].values, float), dim
    if dim in ds.coords:  # labels (the variants): one evenly spaced position each
        return np.arange(ds.sizes[dim], dtype=float), dim
    return np.arange(ds.sizes[dim], dtype=float), f"{dim} (index)"


def tick_labels(ds: xr.Dataset, dim: str, values) -> list[str]:
    """Tick labels along a grid dimension: its labels, else its values."""
    if dim in ds.coords and not np.issubdtype(ds[dim].dtype, np.number):
        return [str(v) for v in ds[dim].values]
    return [f"{v:.3g}" for v in values]


def is_categorical(ds: xr.Dataset, dim: str) -> bool:
    return dim in ds.coords and not np.issubdtype(ds[dim].dtype, np.number)


def _values(table: CellTable, quantity: str) -> tuple[np.ndarray, str, Normalize]:
    cells = table.cells
    if quantity == "success":
        return cells["success_rate"].values, "success probability", Normalize(0, 1)
    if quantity == "diverged":
        return cells["diverged_rate"].values, "divergence rate", Normalize(0, 1)
    column = f"{table.metric}_q{50 if quantity == 'median' else 95}"
    values = cells[column].values
    unit = metric_units().get(table.metric, "")
    finite = values[np.isfinite(values)]
    norm = Normalize(*(finite.min(), finite.max())) if finite.size else Normalize(0, 1)
    label = f"{QUANTITY_LABELS[quantity]} of {table.metric}" + (f" ({unit})" if unit else "")
    return values, label, norm


def figure_name(quantity: str, axes: Sequence[str], metric: str | None) -> str:
    subject = quantity if quantity in ("success", "diverged") else f"{metric}_{quantity}"
    return f"{subject}_by_" + "_x_".join(axes)


def title_of(table: CellTable, quantity: str, seeds_per_cell: str) -> str:
    what = QUANTITY_LABELS[quantity]
    if quantity in ("median", "p95"):
        what += f" of {table.metric}"
    title = f"{what} over {' and '.join(table.axes)}"
    detail = table.subtitle()
    lines = [title, f"{detail}; {seeds_per_cell}" if detail else seeds_per_cell]
    return "\n".join(lines)


def _seeds_note(table: CellTable) -> str:
    n = np.unique(table.cells["n"].values)
    return (
        f"n = {int(n[0])} per cell"
        if n.size == 1
        else f"n = {int(n.min())}-{int(n.max())} per cell"
    )


def heatmap_figure(ds: xr.Dataset, table: CellTable, quantity: str) -> Figure:
    """A heatmap of one quantity over the table's two axes (x, y)."""
    x_dim, y_dim = table.axes
    x, x_label = axis_values(table.cells, x_dim)
    y, y_label = axis_values(table.cells, y_dim)
    x_log = is_log_spaced(x) and not is_categorical(table.cells, x_dim)
    y_log = is_log_spaced(y) and not is_categorical(table.cells, y_dim)
    values, bar_label, norm = _values(table, quantity)  # (x, y)
    figure = Figure(figsize=(7.5, 5.5), layout="constrained")
    axes = figure.subplots()
    mesh = axes.pcolormesh(
        cell_edges(x, x_log), cell_edges(y, y_log), values.T, norm=norm, cmap="viridis",
        shading="flat",
    )  # fmt: skip
    figure.colorbar(mesh, ax=axes, label=bar_label)
    axes.set_xscale("log" if x_log else "linear")
    axes.set_yscale("log" if y_log else "linear")
    axes.set_xticks(x, tick_labels(table.cells, x_dim, x), minor=False)
    axes.set_yticks(y, tick_labels(table.cells, y_dim, y), minor=False)
    if is_categorical(table.cells, x_dim):
        axes.tick_params(axis="x", labelrotation=15)
    axes.minorticks_off()
    axes.set_xlabel(x_label)
    axes.set_ylabel(y_label)
    n = table.cells["n"].values
    for i, j in itertools.product(range(len(x)), range(len(y))):
        text = f"{values[i, j]:.2f}" if np.isfinite(values[i, j]) else "n/a"
        if quantity == "success":
            text += f"\nn={int(n[i, j])}"
        colour = "white" if np.isfinite(values[i, j]) and norm(values[i, j]) < 0.5 else "black"
        axes.text(x[i], y[j], text, ha="center", va="center", fontsize=7, color=colour)
    if quantity == "success":
        x_edges, y_edges = cell_edges(x, x_log), cell_edges(y, y_log)
        for level in table.levels:
            undecided = table.cells[f"label_{level:g}"].values == "undecided"
            for i, j in zip(*np.nonzero(undecided)):
                axes.add_patch(Rectangle(
                    (x_edges[i], y_edges[j]), x_edges[i + 1] - x_edges[i], y_edges[j + 1] - y_edges[j],
                    fill=False, hatch="//", edgecolor="red", linewidth=0.0, alpha=0.6,
                ))  # fmt: skip
        if len(x) > 1 and len(y) > 1:
            rate = values.T
            contours = axes.contour(x, y, rate, levels=sorted(table.levels), colors="white",
                                    linewidths=1.2, linestyles="--")  # fmt: skip
            axes.clabel(contours, fmt=lambda v: f"{v:g}", fontsize=8)
        if "certified" in table.cells:
            certified = table.cells["certified"].values
            for i, j in zip(*np.nonzero(certified)):
                axes.add_patch(Rectangle(
                    (x_edges[i], y_edges[j]), x_edges[i + 1] - x_edges[i], y_edges[j + 1] - y_edges[j],
                    fill=False, edgecolor="black", linewidth=2.5,
                ))  # fmt: skip
            share = f"{int(certified.sum())} of {certified.size} cells"
            axes.annotate(f"outlined in black: certified by Theorem 1 ({share})", (0, -0.21),
                          xycoords="axes fraction", fontsize=7)  # fmt: skip
        undecided_note = (
            f"hatched: {table.confidence:.0%} interval straddles a level "
            f"({', '.join(f'{v:g}' for v in table.levels)}); dashed: contours at the levels"
        )
        axes.annotate(undecided_note, (0, -0.16), xycoords="axes fraction", fontsize=7)
    axes.set_title(title_of(table, quantity, _seeds_note(table)), fontsize=9)
    return figure


def line_figure(ds: xr.Dataset, table: CellTable, quantity: str) -> Figure:
    """A line plot over one axis; success with its confidence interval as a band."""
    (x_dim,) = table.axes
    x, x_label = axis_values(table.cells, x_dim)
    values, y_label, _ = _values(table, quantity)
    figure = Figure(figsize=(7.0, 4.5), layout="constrained")
    axes = figure.subplots()
    axes.plot(x, values, marker="o")
    if quantity == "success":
        axes.fill_between(x, table.cells["ci_low"], table.cells["ci_high"], alpha=0.25,
                          label=f"{table.confidence:.0%} Clopper-Pearson interval")  # fmt: skip
        for level in table.levels:
            axes.axhline(level, linestyle="--", linewidth=0.8, color="grey")
        axes.set_ylim(-0.02, 1.02)
        axes.legend(fontsize="small")
    if is_log_spaced(x) and not is_categorical(table.cells, x_dim):
        axes.set_xscale("log")
    axes.set_xticks(x, tick_labels(table.cells, x_dim, x))
    if is_categorical(table.cells, x_dim):
        axes.tick_params(axis="x", labelrotation=15)
    axes.minorticks_off()
    axes.set_xlabel(x_label)
    axes.set_ylabel(y_label)
    axes.grid(True, alpha=0.3)
    axes.set_title(title_of(table, quantity, _seeds_note(table)), fontsize=9)
    return figure


def plot_cells(
    ds: xr.Dataset,
    out_dir: str | Path,
    x: str | None = None,
    y: str | None = None,
    metric: str | None = None,
    where: Mapping[str, float] | None = None,
    levels: Sequence[float] = (0.5, 0.9),
    confidence: float = 0.95,
    fmt: str = "png",
    quantities: Sequence[str] | None = None,
    also: Sequence[str] = (),
    with_tables: bool = False,
    **thresholds,
) -> list[Path]:
    """Write heatmaps (two axes) or line plots (one axis) of a sweep, each with its CSV.

    **Arguments:**

    - ``ds``: a sweep's dataset (:func:`quadjax.open_results`).
    - ``out_dir``: where the figures and their CSVs go (``RESULTS/figures`` from the CLI).
    - ``x``, ``y``: axes (dotted keys or grid dimensions). With neither, one figure for every
      pair of axes and every single axis; with ``x`` alone, a line plot.
    - ``metric``: also draw its median and 95th percentile.
    - ``where``: axes fixed at values; the others are pooled.
    - ``levels``, ``confidence``: success levels labelled and contoured, interval confidence.
    - ``fmt``: ``png``, ``svg`` or ``pdf``.
    - ``quantities``: among ``success``, ``diverged``, ``median``, ``p95`` (default: success,
      diverged, and the two quantiles when a metric is given).
    - ``also``: other formats to write each figure in as well (the report embeds PNGs).
    - ``with_tables``: return ``(path, CellTable, quantity)`` triples instead of paths.
    - ``**thresholds``: success thresholds overriding the dataset's.

    **Returns:** the written figure paths (in ``fmt``); each ``NAME.FMT`` has ``NAME.csv``
    beside it.
    """
    for ext in (fmt, *also):
        if ext not in ("png", "svg", "pdf"):
            raise ValueError(f"format {ext!r}: expected png, svg or pdf")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fixed = {dim_of(ds, axis) for axis in (where or {})}
    free = [d for d in grid_dims(ds) if d not in fixed]
    if x is None and y is None:
        groups = [list(pair) for pair in itertools.combinations(free, 2)] + [[d] for d in free]
    elif y is None:
        groups = [[x]]
    elif x is None:
        groups = [[y]]
    else:
        groups = [[x, y]]
    if quantities is None:
        quantities = ["success", "diverged"] + (["median", "p95"] if metric else [])
    # The variants are designs, not samples: a figure without them as an axis is drawn per variant.
    facets = [None]
    if VARIANT in free:
        facets = [str(label) for label in ds[VARIANT].values]
    written = []
    for axes, facet in itertools.product(groups, facets):
        facet_where = dict(where or {})
        if facet is not None and VARIANT not in axes:
            facet_where[VARIANT] = facet
        elif facet is not None and facet != facets[0]:
            continue  # the variant is an axis of this figure: drawn once
        table = cell_table(ds, axes, facet_where, metric, confidence, levels, **thresholds)
        for quantity in quantities:
            draw = heatmap_figure if len(axes) == 2 else line_figure
            figure = draw(ds, table, quantity)
            name = figure_name(quantity, table.axes, metric)
            if VARIANT in facet_where and VARIANT not in (where or {}):
                name += "__" + re.sub(r"[^A-Za-z0-9_.=-]+", "_", facet)
            paths = [out_dir / f"{name}.{ext}" for ext in dict.fromkeys([fmt, *also])]
            FigureCanvasAgg(figure)
            for path in paths:
                figure.savefig(path, dpi=DPI)
            table.to_dataframe().to_csv(out_dir / f"{name}.csv", index=False)
            written.append((paths[0], table, quantity))
    return written if with_tables else [path for path, _, _ in written]
