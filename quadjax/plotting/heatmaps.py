"""Heatmaps and line plots of a sweep's cells, each written with the CSV of its numbers.

Figures are standalone :class:`matplotlib.figure.Figure` objects rendered with Agg, like the
trajectory figures. Axes are labelled by symbol and unit with the dotted key below
(:data:`SYMBOLS`, :func:`axis_label`). A heatmap's cells are rectangles sharing their edges, the
midpoints between the swept values (geometric midpoints on a log axis), ticks at their centres.
Marks never cover a cell's number: the success levels' boundaries run along the cell edges, an
undecided cell gets a small mark in its corner, a certified one an outline inside its edges, and
the legend, below the axes, says what each is.
"""

from __future__ import annotations

import functools
import itertools
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..analysis.cells import (
    VARIANT,
    CellTable,
    SelectionError,
    cell_table,
    dim_of,
    grid_dims,
    select,
)
from ..analysis.datasets import metric_units

DPI = 120
QUANTITIES = ("success", "diverged", "median", "p95")
QUANTITY_LABELS = {
    "success": "success probability",
    "diverged": "divergence rate",
    "median": "median",
    "p95": "95th percentile",
}

_PLANT = {  # plant.* symbols (head, subscript); the model's (model.*) wear a hat
    "g": ("g", ""), "m": ("m", ""), "d": ("d", ""), "Ix": ("I", "_x"), "Iy": ("I", "_y"),
    "Iz": ("I", "_z"), "b": ("b", ""), "kappa": (r"\kappa", ""),
}  # fmt: skip
# Axis symbols (matplotlib mathtext), one per scenario key; a key not here is labelled by itself.
# Units come from each setting's documentation string (``UNITS`` where it gives none to parse).
SYMBOLS = {
    "observer.theta": r"$\Theta$",
    "observer.S0": r"$S_0$",
    "observer.ekf_accel_noise": r"$q_v$ EKF",
    "observer.ekf_angular_accel_noise": r"$q_\omega$ EKF",
    "observer.ekf_measurement_noise": r"$r$ EKF",
    "observer.ekf_initial_std": r"$\sigma_{P(0)}$ EKF",
    "initial_error.magnitude": r"$\|e(0)\|$",
    "sensor.noise_std": r"$\sigma$ noise",
    "sensor.attitude_noise_std": r"$\sigma_\psi$ noise",
    "sensor.rate_hz": r"$f$ sensor",
    "controller.k_xi": r"$k_\xi$",
    "controller.k_psi": r"$k_\psi$",
    "controller.k0": r"$k_0$",
    "controller.k2_xi": r"$k_{2,\xi}$",
    "controller.k2_psi": r"$k_{2,\psi}$",
    "controller.poles_xi": r"$p_\xi$ (triple pole)",
    "controller.pole_psi": r"$p_\psi$",
    "controller.pole_integral_xi": r"$p_{I,\xi}$",
    "controller.pole_integral_psi": r"$p_{I,\psi}$",
    **{f"plant.{name}": f"${head}{tail}$" for name, (head, tail) in _PLANT.items()},
    **{f"model.{name}": rf"$\hat{{{head}}}{tail}$" for name, (head, tail) in _PLANT.items()},
    "plant.omega_min": r"$\omega$ min",
    "plant.omega_max": r"$\omega$ max",
    "plant.motor_tau": r"$\tau$ motor",
    "plant.drag": r"$c_d$ drag",
    "disturbance.force_x": r"$F_x$",
    "disturbance.force_y": r"$F_y$",
    "disturbance.force_z": r"$F_z$",
    "disturbance.torque_phi": r"$\tau_\phi$",
    "disturbance.torque_theta": r"$\tau_\theta$",
    "disturbance.torque_psi": r"$\tau_\psi$",
    "disturbance.gust_intensity": r"$\sigma$ gust",
    "disturbance.gust_length_scale": r"$L$ gust",
    "disturbance.gust_airspeed": r"$V$ gust",
    "reference.radius": r"$r$ reference",
    "reference.angular_rate": r"$\omega$ reference",
    "reference.climb_rate": r"$v_z$ reference",
    "reference.yaw_rate": r"$\dot\psi$ reference",
    "sim.dt": r"$\Delta t$",
    "sim.t_final": r"$t_f$",
}
UNITS = {"sensor.noise_std": "m, rad"}  # a doc giving two units in turn
UNIT_WORDS = {"m", "s", "kg", "N", "rad", "Hz", "deg", "1"}


@functools.cache
def _docs(section: str) -> dict[str, str]:
    from ..config.scenario import section_settings

    try:
        return {key: declared.doc for key, (_, _, declared) in section_settings(section).items()}
    except (KeyError, ValueError):
        return {}


def _reads_as_units(text: str) -> bool:
    words = re.split(r"[\s,/*^()]+", text.replace("-", " "))
    words = [w for w in words if w and not re.fullmatch(r"[\d.]+", w)]
    return bool(words) and set(words) <= UNIT_WORDS


def unit_of(key: str) -> str | None:
    """The unit of a scenario key: the last parenthesis of its setting's documentation string
    that reads as units (``"mass (kg)"``: ``kg``), else none."""
    if key in UNITS:
        return UNITS[key]
    section, _, name = key.partition(".")
    groups = re.findall(r"\(([^()]*)\)", _docs(section).get(name, ""))
    units = [group for group in groups if _reads_as_units(group)]
    return units[-1] if units else None


def symbol_of(key: str) -> str:
    """A key's symbol (mathtext), or the key itself."""
    return SYMBOLS.get(key, key)


def axis_label(key: str, index: bool = False) -> str:
    """An axis label: symbol and unit, the dotted key below it (``"$\\Theta$\\n(observer.theta)"``,
    ``"$m$ (kg)\\n(plant.m)"``); a key without a symbol is labelled by itself with its unit."""
    unit = unit_of(key)
    main = symbol_of(key) + (f" ({unit})" if unit else "")
    if index:
        main += " (index)"
    return main if key not in SYMBOLS else f"{main}\n({key})"


def metric_label(metric: str, quantity: str = "median") -> str:
    """A colour bar label of a metric's quantile: what it measures, its unit, its name."""
    from ..simulation.metrics import METRICS

    docs = {m.name: m.doc for m in METRICS}
    unit = metric_units().get(metric, "")
    what = f"{QUANTITY_LABELS[quantity]} {docs.get(metric, metric)}"
    return what + (f" ({unit})" if unit else "") + (f"\n[{metric}]" if metric in docs else "")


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


def axis_scale(values) -> str:
    """``log`` for log-spaced values (:func:`is_log_spaced`; of their magnitudes when all are
    negative), else ``linear``."""
    values = np.asarray(values, float)
    if values.size and (np.all(values > 0) or np.all(values < 0)):
        if is_log_spaced(np.sort(np.abs(values))):
            return "log"
    return "linear"


def _forward(values, scale: str) -> np.ndarray:
    """Positions along an axis of the scale: ``log10 |v|`` (negated for negative values)."""
    values = np.asarray(values, float)
    if scale != "log":
        return values
    return np.log10(values) if np.all(values > 0) else -np.log10(-values)


def _inverse(positions, scale: str, negative: bool) -> np.ndarray:
    positions = np.asarray(positions, float)
    if scale != "log":
        return positions
    return -(10.0**-positions) if negative else 10.0**positions


def cell_edges(values, log: bool | str) -> np.ndarray:
    """Edges of cells centred on ``values``: midpoints between neighbours (geometric midpoints
    on a log axis, ``log`` true or ``"log"``), the outer cells as wide as their neighbour."""
    values = np.asarray(values, float)
    scale = "log" if log is True or log == "log" else "linear"
    if scale == "log" and not (np.all(values > 0) or np.all(values < 0)):
        raise ValueError(f"log cells need values of one sign: {values}")
    at = _forward(values, scale)
    if at.size == 1:
        half = np.log10(1.5) if scale == "log" else 0.5
        edges = np.array([at[0] - half, at[0] + half])
    else:
        mids = 0.5 * (at[1:] + at[:-1])
        edges = np.concatenate([[2 * at[0] - mids[0]], mids, [2 * at[-1] - mids[-1]]])
    return _inverse(edges, scale, bool(np.all(values < 0)))


@dataclass
class HeatmapGrid:
    """Where a heatmap's cells lie: centres (the swept values), edges and scale of each axis."""

    x: np.ndarray
    y: np.ndarray
    x_scale: str
    y_scale: str

    @property
    def x_edges(self) -> np.ndarray:
        return cell_edges(self.x, self.x_scale)

    @property
    def y_edges(self) -> np.ndarray:
        return cell_edges(self.y, self.y_scale)

    def point(self, i, j, fx: float = 0.5, fy: float = 0.5):
        """Data coordinates at fractions (``fx``, ``fy``) across cell (``i``, ``j``), measured
        along each axis's scale from the cell's lower (left, bottom) edge."""
        return (
            _along(self.x_edges, i, fx, self.x_scale),
            _along(self.y_edges, j, fy, self.y_scale),
        )

    def index(self, axis: str, value) -> np.ndarray:
        """Index of the cell centred nearest ``value`` along ``x`` or ``y``."""
        centres = self.x if axis == "x" else self.y
        value = np.asarray(value, float)
        return np.argmin(np.abs(centres[None, :] - value.reshape(-1, 1)), axis=1).reshape(
            value.shape
        )


def _along(edges, i, fraction, scale):
    edges = np.asarray(edges, float)
    i = np.asarray(i)
    low, high = np.minimum(edges[i], edges[i + 1]), np.maximum(edges[i], edges[i + 1])
    negative = bool(np.all(edges < 0))
    a, b = _forward(low, scale), _forward(high, scale)
    return _inverse(a + np.asarray(fraction) * (b - a), scale, negative)


def _negative_log(v):
    with np.errstate(divide="ignore", invalid="ignore"):  # 0 (the default limits): -inf
        return -np.log10(-np.asarray(v, float))


def _set_scale(axes, which: str, scale: str, values) -> None:
    setter = axes.set_xscale if which == "x" else axes.set_yscale
    if scale == "log" and np.all(np.asarray(values) < 0):  # magnitudes on a log axis, in order
        setter("function", functions=(_negative_log, lambda p: -(10.0**-p)))
    else:
        setter(scale)


def heatmap_grid(table: CellTable) -> HeatmapGrid:
    """The cells of a heatmap of ``table`` (two axes): where :func:`heatmap_figure` draws them,
    for marks added to its figure."""
    x_dim, y_dim = table.axes
    x, _ = axis_values(table.cells, x_dim)
    y, _ = axis_values(table.cells, y_dim)
    x_scale = "linear" if is_categorical(table.cells, x_dim) else axis_scale(x)
    y_scale = "linear" if is_categorical(table.cells, y_dim) else axis_scale(y)
    return HeatmapGrid(x, y, x_scale, y_scale)


def axis_values(ds: xr.Dataset, dim: str) -> tuple[np.ndarray, str]:
    """Values plotted along a grid dimension, and their label (:func:`axis_label`)."""
    if dim in ds.coords and np.issubdtype(ds[dim].dtype, np.number):
        return np.asarray(ds[dim].values, float), axis_label(dim)
    if dim in ds.coords:  # labels (the variants): one evenly spaced position each
        return np.arange(ds.sizes[dim], dtype=float), axis_label(dim)
    return np.arange(ds.sizes[dim], dtype=float), axis_label(dim, index=True)


def number_text(value) -> str:
    """A swept value as a tick label: three significant digits, without an exponent from 1e-4 to
    1e6 (``1200``, ``0.00949``)."""
    text = f"{value:.3g}"
    if "e" in text and 1e-4 <= abs(value) < 1e6:
        text = np.format_float_positional(value, precision=3, fractional=False, trim="-")
    return text


def tick_labels(ds: xr.Dataset, dim: str, values) -> list[str]:
    """Tick labels along a grid dimension: its labels, else its values."""
    if dim in ds.coords and not np.issubdtype(ds[dim].dtype, np.number):
        return [str(v) for v in ds[dim].values]
    return [number_text(v) for v in values]


def is_categorical(ds: xr.Dataset, dim: str) -> bool:
    return dim in ds.coords and not np.issubdtype(ds[dim].dtype, np.number)


def _values(table: CellTable, quantity: str) -> tuple[np.ndarray, str, Normalize]:
    cells = table.cells
    if quantity == "success":
        label = "success probability (share of the seeds that succeed)"
        return cells["success_rate"].values, label, Normalize(0, 1)
    if quantity == "diverged":
        label = "divergence rate (share of the seeds that diverge)"
        return cells["diverged_rate"].values, label, Normalize(0, 1)
    column = f"{table.metric}_q{50 if quantity == 'median' else 95}"
    values = cells[column].values
    finite = values[np.isfinite(values)]
    norm = Normalize(*(finite.min(), finite.max())) if finite.size else Normalize(0, 1)
    return values, metric_label(table.metric, quantity), norm


def figure_name(quantity: str, axes: Sequence[str], metric: str | None) -> str:
    subject = quantity if quantity in ("success", "diverged") else f"{metric}_{quantity}"
    return f"{subject}_by_" + "_x_".join(axes)


def title_of(table: CellTable, quantity: str, seeds_per_cell: str) -> str:
    what = QUANTITY_LABELS[quantity]
    if quantity in ("median", "p95"):
        what += f" of {table.metric}"
    title = f"{what} over {' and '.join(symbol_of(axis) for axis in table.axes)}"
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


# The success levels' boundaries, highest level first: a thin line on top of wider ones, so that
# boundaries on the same cell edge stay told apart.
LEVEL_STYLES = (
    {"color": "#e8141b", "linestyle": "-", "linewidth": 1.4},
    {"color": "white", "linestyle": (0, (3, 2)), "linewidth": 3.0},
    {"color": "black", "linestyle": ":", "linewidth": 3.6},
    {"color": "#ff9f1c", "linestyle": "-.", "linewidth": 4.2},
)
UNDECIDED_MARKERS = ("o", "^", "s", "D")  # one small corner mark per level, highest first
LEGEND_FACE = "0.82"  # grey, so that white lines and marks show in the legend
CMAP = colormaps["viridis"].with_extremes(bad="0.85")  # grey: a cell without a value (n/a)


def _level_field(grid: HeatmapGrid, rate: np.ndarray, margin: float = 1e-3):
    """The cells' rates on a fine grid, two points just inside each cell's edges along each
    axis, so that a contour of it runs along the cell edges between cells either side of a
    level (a staircase, not an interpolation between centres)."""

    def points(values, scale):
        edges = np.sort(cell_edges(values, scale))
        at = _forward(edges, scale)
        inner = np.ravel(np.column_stack([at[:-1] + margin * np.diff(at),
                                          at[1:] - margin * np.diff(at)]))  # fmt: skip
        order = np.argsort(values)
        return _inverse(inner, scale, bool(np.all(edges < 0))), np.repeat(order, 2)

    xs, i = points(grid.x, grid.x_scale)
    ys, j = points(grid.y, grid.y_scale)
    return xs, ys, rate[np.ix_(i, j)].T


def _level_style(levels, level) -> dict:
    return LEVEL_STYLES[sorted(levels, reverse=True).index(level) % len(LEVEL_STYLES)]


def draw_level_boundaries(axes, grid: HeatmapGrid, rate: np.ndarray, levels):
    """Lines along the cell edges where the success rate crosses each level."""
    levels = sorted(levels)
    xs, ys, field = _level_field(grid, rate)
    field = field + 1e-12  # a rate equal to a level lies on its upper side (rate >= level)
    styles = [_level_style(levels, level) for level in levels]
    contours = axes.contour(
        xs, ys, np.ma.masked_invalid(field), levels=levels,
        colors=[s["color"] for s in styles], linestyles=[s["linestyle"] for s in styles],
        linewidths=[s["linewidth"] for s in styles], zorder=2,
    )  # fmt: skip
    drawn = [len(path.vertices) > 0 for path in contours.get_paths()]
    for level, style, shown in zip(levels[::-1], styles[::-1], drawn[::-1]):
        if shown:  # the legend names what the figure shows
            axes.plot([], [], **style, label=f"edge of the cells of success rate ≥ {level:g}")
    return contours


def mark_undecided(axes, grid: HeatmapGrid, table: CellTable) -> None:
    """A small mark in the top right corner of each cell undecided against a level (its
    interval straddles it), one mark per level, side by side."""
    for k, level in enumerate(sorted(table.levels, reverse=True)):
        undecided = table.cells[f"label_{level:g}"].values == "undecided"
        i, j = np.nonzero(undecided)
        x, y = grid.point(i, j, 0.9 - 0.1 * k, 0.86) if i.size else ([], [])
        axes.scatter(
            x, y, s=20, marker=UNDECIDED_MARKERS[k % len(UNDECIDED_MARKERS)], facecolor="white",
            edgecolor="black", linewidths=0.7, zorder=4,
            label=f"undecided against {level:g}: its {table.confidence:.0%} interval straddles it"
            if i.size else None,
        )  # fmt: skip


def outline_cells(axes, grid: HeatmapGrid, mask, inset: float | tuple = 0.05, **style):
    """Rectangles inside the cells of ``mask``, ``inset`` (a fraction of the cell, or one along
    x and one along y) from their edges; the first carries ``label``."""
    label = style.pop("label", None)
    ix, iy = (inset, inset) if np.isscalar(inset) else inset
    for n, (i, j) in enumerate(zip(*np.nonzero(mask))):
        x0, y0 = grid.point(i, j, ix, iy)
        x1, y1 = grid.point(i, j, 1 - ix, 1 - iy)
        axes.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, zorder=3,
                                 label=label if n == 0 else None, **style))  # fmt: skip


def legend_below(figure: Figure, axes=None, ncols: int = 1, **options):
    """One legend of every labelled artist of ``axes`` (the figure's first), below the axes and
    outside them; it replaces the figure's previous legend. ``options``: of the legend."""
    axes = axes or figure.axes[0]
    for legend in list(figure.legends):
        legend.remove()
    handles, labels = axes.get_legend_handles_labels()
    if not handles:
        return None
    options = {"fontsize": "x-small", "facecolor": LEGEND_FACE, "edgecolor": "none",
               "framealpha": 1.0, **options}  # fmt: skip
    return figure.legend(handles, labels, loc="outside lower center", ncols=ncols, **options)


def heatmap_figure(ds: xr.Dataset, table: CellTable, quantity: str) -> Figure:
    """A heatmap of one quantity over the table's two axes (x, y).

    Cells are rectangles between the midpoints of the swept values (geometric midpoints on a log
    axis), ticks at their centres. On the success map: the level boundaries along the cell
    edges, a corner mark on each undecided cell, a black outline on the cells Theorem 1
    certifies, all explained in the legend below the axes.
    """
    x_dim, y_dim = table.axes
    grid = heatmap_grid(table)
    x, y = grid.x, grid.y
    values, bar_label, norm = _values(table, quantity)  # (x, y)
    figure = Figure(figsize=(7.5, 6.0), layout="constrained")
    axes = figure.subplots()
    _set_scale(axes, "x", grid.x_scale, x)
    _set_scale(axes, "y", grid.y_scale, y)
    x_edges, y_edges = grid.x_edges, grid.y_edges
    mesh = axes.pcolormesh(
        x_edges, y_edges, np.ma.masked_invalid(values.T), norm=norm, cmap=CMAP,
        shading="flat", edgecolors="white", linewidth=0.3,
    )  # fmt: skip
    axes.set_xlim(x_edges.min(), x_edges.max())
    axes.set_ylim(y_edges.min(), y_edges.max())
    figure.colorbar(mesh, ax=axes, label=bar_label)
    axes.set_xticks(x, tick_labels(table.cells, x_dim, x), minor=False)
    axes.set_yticks(y, tick_labels(table.cells, y_dim, y), minor=False)
    if is_categorical(table.cells, x_dim) or len(x) > 9:
        axes.tick_params(axis="x", labelrotation=30 if len(x) > 9 else 15)
    axes.minorticks_off()
    axes.tick_params(length=0)
    axes.set_xlabel(axis_values(table.cells, x_dim)[1])
    axes.set_ylabel(axis_values(table.cells, y_dim)[1])
    n = table.cells["n"].values
    for i, j in itertools.product(range(len(x)), range(len(y))):
        fmt = ".2f" if quantity in ("success", "diverged") else ".2g"  # a metric: 2 digits
        text = f"{values[i, j]:{fmt}}" if np.isfinite(values[i, j]) else "n/a"
        if quantity == "success":
            text += f"\nn={int(n[i, j])}"
        colour = "white" if np.isfinite(values[i, j]) and norm(values[i, j]) < 0.5 else "black"
        axes.text(x[i], y[j], text, ha="center", va="center", fontsize=7, color=colour,
                  zorder=5)  # fmt: skip
    if quantity == "success":
        if len(x) > 1 or len(y) > 1:
            draw_level_boundaries(axes, grid, values, table.levels)
        mark_undecided(axes, grid, table)
        if "certified" in table.cells:
            certified = table.cells["certified"].values.astype(bool)
            share = f"{int(certified.sum())} of {certified.size} cells"
            outline_cells(axes, grid, certified, edgecolor="black", linewidth=2.0,
                          label=f"certified by Theorem 1 ({share})")  # fmt: skip
            if not certified.any():
                axes.plot([], [], " ", label=f"certified by Theorem 1 (outlined): {share}")
        if "locally_stable" in table.cells:
            stable = table.cells["locally_stable"].values.astype(bool)
            share = f"{int(stable.sum())} of {stable.size} cells"
            label = f"locally exponentially stable, one-period map rho < 1 ({share})"
            points = [grid.point(i, j, 0.12, 0.85) for i, j in zip(*np.nonzero(stable))]
            if points:
                axes.scatter(*zip(*points), marker="o", s=22, facecolor="black",
                             edgecolor="white", linewidth=0.6, zorder=6, label=label)  # fmt: skip
            else:
                axes.plot([], [], " ", label=label)
    axes.set_title(title_of(table, quantity, _seeds_note(table)), fontsize=9)
    legend_below(figure, axes, ncols=2)
    return figure


def line_figure(ds: xr.Dataset, table: CellTable, quantity: str) -> Figure:
    """A line plot over one axis; success with its confidence interval as a band."""
    (x_dim,) = table.axes
    x, x_label = axis_values(table.cells, x_dim)
    values, y_label, _ = _values(table, quantity)
    figure = Figure(figsize=(7.0, 4.8), layout="constrained")
    axes = figure.subplots()
    axes.plot(x, values, marker="o", label=QUANTITY_LABELS[quantity])
    if quantity == "success":
        axes.fill_between(x, table.cells["ci_low"], table.cells["ci_high"], alpha=0.25,
                          label=f"{table.confidence:.0%} Clopper-Pearson interval")  # fmt: skip
        for k, level in enumerate(sorted(table.levels, reverse=True)):
            style = ("--", ":", "-.")[k % 3]
            axes.axhline(level, linestyle=style, linewidth=0.8, color="grey",
                         label=f"level {level:g}")  # fmt: skip
        axes.set_ylim(-0.02, 1.02)
    if not is_categorical(table.cells, x_dim):
        _set_scale(axes, "x", axis_scale(x), x)
    axes.set_xticks(x, tick_labels(table.cells, x_dim, x))
    if is_categorical(table.cells, x_dim) or len(x) > 9:
        axes.tick_params(axis="x", labelrotation=30 if len(x) > 9 else 15)
    axes.minorticks_off()
    axes.set_xlabel(x_label)
    axes.set_ylabel(y_label)
    axes.grid(True, alpha=0.3)
    axes.set_title(title_of(table, quantity, _seeds_note(table)), fontsize=9)
    if quantity == "success":
        legend_below(figure, axes, ncols=3)
    return figure


def plan_figures(
    ds: xr.Dataset,
    x: str | None = None,
    y: str | None = None,
    metric: str | None = None,
    where: Mapping[str, float] | None = None,
    levels: Sequence[float] = (0.5, 0.9),
    confidence: float = 0.95,
    fmt: str = "png",
    also: Sequence[str] = (),
    **thresholds,
) -> list[tuple[CellTable, str | None]]:
    """The cell table of every figure :func:`plot_cells` draws, with the variant it is drawn
    for (None when it is not faceted); raises :class:`SelectionError` for any bad option before
    anything is drawn or written."""
    for ext in (fmt, *also):
        if ext not in ("png", "svg", "pdf"):
            raise SelectionError(f"--format {ext}: expected png, svg or pdf")
    where = dict(where or {})
    select(ds, where)  # every selection on the grid, whatever the figures
    fixed = {dim_of(ds, axis): axis for axis in where}
    for axis in (x, y):
        if axis is not None and dim_of(ds, axis) in fixed:
            raise SelectionError(
                f"--where {fixed[dim_of(ds, axis)]}: fixes the axis {axis} that the figure draws"
            )
    free = [d for d in grid_dims(ds) if d not in fixed]
    if x is None and y is None:
        groups = [list(pair) for pair in itertools.combinations(free, 2)] + [[d] for d in free]
    else:
        groups = [[a for a in (x, y) if a is not None]]
    if not groups:
        raise SelectionError(
            f"--where fixes every axis ({', '.join(where)}): no axis is left to draw; fix fewer"
        )
    # The variants are designs, not samples: a figure without them as an axis is drawn per variant.
    facets = [str(label) for label in ds[VARIANT].values] if VARIANT in free else [None]
    tables = []
    for axes, facet in itertools.product(groups, facets):
        facet_where = dict(where)
        if facet is not None and VARIANT not in [dim_of(ds, a) for a in axes]:
            facet_where[VARIANT] = facet
        elif facet is not None and facet != facets[0]:
            continue  # the variant is an axis of this figure: drawn once
        else:
            facet = None
        table = cell_table(ds, axes, facet_where, metric, confidence, levels, **thresholds)
        tables.append((table, facet))
    return tables


def check_plot_options(ds, x=None, y=None, metric=None, where=None, levels=(0.5, 0.9),
                       confidence=0.95, fmt="png") -> None:  # fmt: skip
    """Raise :class:`SelectionError` for any option :func:`plot_cells` would refuse."""
    plan_figures(ds, x, y, metric, where, levels, confidence, fmt)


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
    tables = plan_figures(ds, x, y, metric, where, levels, confidence, fmt, also, **thresholds)
    if quantities is None:
        quantities = ["success", "diverged"] + (["median", "p95"] if metric else [])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for table, facet in tables:
        for quantity in quantities:
            draw = heatmap_figure if len(table.axes) == 2 else line_figure
            figure = draw(ds, table, quantity)
            name = figure_name(quantity, table.axes, metric)
            if facet is not None:
                name += "__" + re.sub(r"[^A-Za-z0-9_.=-]+", "_", facet)
            paths = [out_dir / f"{name}.{ext}" for ext in dict.fromkeys([fmt, *also])]
            FigureCanvasAgg(figure)
            for path in paths:
                figure.savefig(path, dpi=DPI)
            table.to_dataframe().to_csv(out_dir / f"{name}.csv", index=False)
            written.append((paths[0], table, quantity))
    return written if with_tables else [path for path, _, _ in written]
