"""Figures of an adaptive map: its points and estimated boundary on every pair of axes.

For each level, one figure holds a panel per pair of the box's axes: the model's probability
that the region holds (:mod:`quadjax.analysis.region`) on a slice through the other axes, the
estimated boundary on that slice (the model's mean rate at the level), and the points near the
slice (within :data:`SLICE_WIDTH` of it on every other axis, in box units), coloured by their
sequential decision (``holds``, ``fails``, ``undecided``) and sized by their seeds. The slice is
through the paper's value of each other axis where the box holds it, else the box's middle
(``where`` chooses others). A second figure projects every point on each pair; a histogram shows
where the seeds went, by each point's distance to the estimated boundary.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

LABEL_COLOURS = {"holds": "#1a9850", "undecided": "#999999", "fails": "#d73027"}
SLICE_RESOLUTION = 48  # model evaluations per side of a panel
DPI = 100
SLICE_WIDTH = 0.125  # points this close to a slice (box units, every other axis) are drawn on it


def slice_values(ds, adaptive, where: Mapping[str, float] | None = None) -> dict[str, float]:
    """The value each axis is fixed at on the slices: ``where``, else the paper's value where
    the box holds it, else the middle of the box (geometric on a log axis)."""
    from ..config.scenario import Scenario

    paper = Scenario().to_dict()
    values = {}
    for key, axis in adaptive.axes.items():
        low, high = axis.bounds
        if where and key in where:
            values[key] = float(where[key])
            continue
        section, _, name = key.partition(".")
        default = paper.get(section, {}).get(name) if isinstance(paper.get(section), dict) else None
        if isinstance(default, list):  # a vector key swept by one number (the triple pole)
            default = default[0] if len(set(default)) == 1 else None
        if isinstance(default, int | float) and low <= default <= high:
            values[key] = float(default)
        else:
            values[key] = float(np.sqrt(low * high) if axis.scale == "log" else (low + high) / 2)
    return values


def _grid_of(axis, n: int) -> np.ndarray:
    low, high = axis.bounds
    return np.geomspace(low, high, n) if axis.scale == "log" else np.linspace(low, high, n)


def boundary_distance(region, ds, adaptive, pool: int = 8192, seed: int = 0) -> np.ndarray:
    """Each point's distance (unit box, Euclidean) to the estimated boundary: to the nearest
    point of a Sobol pool that the model labels otherwise than the point's own estimate."""
    from scipy.spatial import cKDTree

    from ..config.adaptive import space_filling, to_unit, to_values

    unit_pool = space_filling(adaptive, pool, seed, stream=10_000)
    pool_labels = region.predict(to_values(adaptive, unit_pool))["label"]
    points = {key: ds[key].values for key in adaptive.axes}
    own = region.predict(points)["label"]
    unit_points = to_unit(adaptive, points)
    distance = np.full(len(own), np.inf)
    for label in ("holds", "fails"):
        other = unit_pool[pool_labels != label]
        mine = own == label
        if len(other) and mine.any():
            distance[mine] = cKDTree(other).query(unit_points[mine])[0]
    return distance


def _plain_ticks(axes) -> None:
    """Plain numbers at 1, 2 and 5 times the powers of ten on a log axis (not 2×10⁰)."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    for axis in (axes.xaxis, axes.yaxis):
        if axis.get_scale() == "log":
            axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_formatter(NullFormatter())


def region_figure(ds, level: float, where=None, projection: bool = False):
    """The figure of one level (every pair of axes) and the table of its slices' model values;
    with ``projection``, every point projected on each pair and no model."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from ..analysis.region import adaptive_section, region
    from .heatmaps import axis_label

    adaptive = adaptive_section(ds)
    estimate = region(ds, level)
    keys = list(adaptive.axes)
    fixed = slice_values(ds, adaptive, where)
    pairs = list(itertools.combinations(range(len(keys)), 2))
    side = len(keys) - 1
    figure, grid = plt.subplots(side, side, figsize=(max(3.6 * side + 0.8, 5.6), 3.3 * side + 0.9),
                                squeeze=False, constrained_layout=True)  # fmt: skip
    labels = ds[f"label_{level:g}"].values
    n = ds["n"].values
    from ..config.adaptive import to_unit

    unit = to_unit(adaptive, {key: ds[key].values for key in keys})
    unit_fixed = to_unit(adaptive, {key: [value] for key, value in fixed.items()})[0]
    rows = []
    image = None
    for i, j in itertools.product(range(side), range(side)):
        if j > i:
            grid[i, j].set_visible(False)
    for a, b in pairs:
        axes = grid[b - 1, a]
        xs, ys = _grid_of(adaptive.axes[keys[a]], SLICE_RESOLUTION), _grid_of(
            adaptive.axes[keys[b]], SLICE_RESOLUTION)  # fmt: skip
        X, Y = np.meshgrid(xs, ys)
        others = [k for k in keys if k not in (keys[a], keys[b])]
        shown = np.ones(len(n), bool)
        if not projection:
            query = {key: np.full(X.shape, value) for key, value in fixed.items()}
            query[keys[a]], query[keys[b]] = X, Y
            predicted = estimate.predict(query)
            image = axes.pcolormesh(X, Y, predicted["probability"], cmap="RdYlGn", vmin=0,
                                    vmax=1, shading="auto", alpha=0.55, rasterized=True)  # fmt: skip
            rate = predicted["success_rate"]
            if rate.min() < level < rate.max():
                axes.contour(X, Y, rate, levels=[level], colors="k", linewidths=1.6)
            for c in (keys.index(k) for k in others):
                shown &= np.abs(unit[:, c] - unit_fixed[c]) <= SLICE_WIDTH
            for index in np.ndindex(X.shape):
                rows.append({"x_axis": keys[a], "y_axis": keys[b],
                             **{k: float(query[k][index]) for k in keys},
                             "probability": float(predicted["probability"][index]),
                             "success_rate": float(rate[index])})  # fmt: skip
        for label, colour in LABEL_COLOURS.items():
            mine = (labels == label) & shown
            size = 3.0 if projection else 6 + 2 * np.sqrt(n[mine])  # a projection: every point
            axes.scatter(ds[keys[a]].values[mine], ds[keys[b]].values[mine], s=size, c=colour,
                         edgecolors="none" if projection else "k", linewidths=0.3, label=label,
                         rasterized=True)  # fmt: skip
        for name, axis in (("x", adaptive.axes[keys[a]]), ("y", adaptive.axes[keys[b]])):
            getattr(axes, f"set_{name}scale")("log" if axis.scale == "log" else "linear")
        axes.set_xlabel(axis_label(keys[a]))
        axes.set_ylabel(axis_label(keys[b]))
        _plain_ticks(axes)
        axes.set_xlim(*adaptive.axes[keys[a]].bounds)
        axes.set_ylim(*adaptive.axes[keys[b]].bounds)
        if others and not projection:
            axes.set_title(
                "slice: " + ", ".join(f"{k.split('.')[-1]}={fixed[k]:.3g}" for k in others)
                + f" ({int(shown.sum())} points within {SLICE_WIDTH:g})", fontsize=8)  # fmt: skip
    handles, names = grid[side - 1, 0].get_legend_handles_labels()
    legend = figure.legend(handles, names, loc="outside lower center", ncols=3, fontsize=8,
                  title="points (area: seeds)")  # fmt: skip
    for handle in legend.legend_handles:  # one size in the legend, whatever a panel holds
        handle.set_sizes([30.0])
    if image is not None:
        figure.colorbar(image, ax=grid, shrink=0.6, label=f"P(success probability >= {level:g})")
    info = json.loads(ds.attrs["adaptive"])
    kind = " (every point projected)" if projection else " (slices)" if side > 1 else ""
    figure.suptitle(f"adaptive map at level {level:g}{kind}: {info['points']} points, "
                    f"{info['spent']} trajectories", fontsize=10)  # fmt: skip
    return figure, pd.DataFrame(rows)


def seeds_figure(ds, levels):
    """Histogram of the seeds spent by distance to the estimated boundary, one line per level."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from ..analysis.region import adaptive_section, region

    adaptive = adaptive_section(ds)
    figure, axes = plt.subplots(figsize=(6, 3.6), constrained_layout=True)
    edges = np.linspace(0, 0.5, 21)
    rows = []
    for level in levels:
        distance = boundary_distance(region(ds, level), ds, adaptive)
        counts, _ = np.histogram(np.minimum(distance, edges[-1]), edges, weights=ds["n"].values)
        axes.stairs(counts, edges, label=f"level {level:g}")
        rows += [{"level": level, "distance_low": lo, "distance_high": hi, "seeds": int(c)}
                 for lo, hi, c in zip(edges[:-1], edges[1:], counts)]  # fmt: skip
    axes.set_xlabel("distance of the point to the estimated boundary (units of the box; last bin: "
                    "0.5 and more)", fontsize=8)  # fmt: skip
    axes.set_ylabel("seeds")
    axes.legend()
    axes.set_title("where the trajectories went", fontsize=10)
    return figure, pd.DataFrame(rows)


def plot_adaptive(ds, out_dir: str | Path, levels=None, where=None, fmt: str = "png"):
    """Write the figures of an adaptive map (and the CSV of each) to ``out_dir``; returns a
    list of (figure path, caption)."""
    import matplotlib.pyplot as plt

    from ..analysis.region import adaptive_section

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    adaptive = adaptive_section(ds)
    levels = list(levels or adaptive.levels)
    made = []
    fixed = slice_values(ds, adaptive, where)
    for level in levels:
        figure, table = region_figure(ds, level, where)
        stem = f"region_{level:g}"
        for suffix in {fmt, "png"}:
            figure.savefig(out_dir / f"{stem}.{suffix}", dpi=DPI)
        plt.close(figure)
        table.to_csv(out_dir / f"{stem}.csv", index=False, float_format="%.5g")
        others = ", ".join(f"{k} = {v:.3g}" for k, v in fixed.items())
        made.append((out_dir / f"{stem}.png", (
            f"Level {level:g}: on each pair of axes, the model's probability that the success "
            f"rate is at least {level:g} on the slice through {others} (for the axes not "
            "shown), the estimated boundary on that slice (black line), and the points near the "
            "slice coloured by their sequential decision (area: seeds).")))  # fmt: skip
        if len(adaptive.axes) > 2:
            figure, _ = region_figure(ds, level, where, projection=True)
            stem = f"region_{level:g}_projections"
            for suffix in {fmt, "png"}:
                figure.savefig(out_dir / f"{stem}.{suffix}", dpi=DPI)
            plt.close(figure)
            made.append((out_dir / f"{stem}.png", (
                f"Level {level:g}: every point of the map projected on each pair of axes, "
                "coloured by its sequential decision (its values: RESULTS/points.csv).")))  # fmt: skip
    figure, table = seeds_figure(ds, levels)
    stem = out_dir / "seeds_by_distance"
    for suffix in {fmt, "png"}:
        figure.savefig(stem.with_suffix(f".{suffix}"), dpi=DPI)
    plt.close(figure)
    table.to_csv(stem.with_suffix(".csv"), index=False)
    made.append(
        (
            stem.with_suffix(".png"),
            "Seeds spent by the points' distance to the estimated boundary at each level.",
        )
    )
    return made
