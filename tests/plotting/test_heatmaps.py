"""Heatmaps people read: labels by symbol and unit, cells on clean edges, marks that leave the
cell numbers readable, legends outside the axes (on synthetic cells of a known pattern)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection, QuadMesh
from matplotlib.contour import ContourSet
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from quadjax.analysis.cells import cell_table
from quadjax.analysis.success import SuccessCriterion
from quadjax.plotting.heatmaps import (
    axis_label,
    axis_scale,
    cell_edges,
    heatmap_figure,
    heatmap_grid,
    line_figure,
    number_text,
    unit_of,
)

ROOT = Path(__file__).resolve().parents[2]
SEEDS = 16
THETA = [0.5, 1.0, 2.0, 4.0, 8.0]
NOISE = [0.003, 0.03, 0.3]
# successes out of SEEDS per (theta, noise): 16 holds 0.5 and is undecided against 0.9, 12 is
# undecided against both, 8 and 10 undecided against 0.5 and fail 0.9, 0 fails both
SUCCESSES = [[0, 0, 0], [16, 16, 8], [16, 16, 12], [16, 10, 0], [0, 0, 0]]


def synthetic(axes=None, successes=SUCCESSES) -> xr.Dataset:
    """A sweep over two axes whose cells succeed in exactly ``successes`` of their seeds."""
    axes = axes or {"observer.theta": THETA, "sensor.noise_std": NOISE}
    (x_key, x), (y_key, y) = axes.items()
    k = np.asarray(successes)
    ok = np.arange(SEEDS)[None, None, :] < k[:, :, None]
    theta = np.asarray(x, float)[:, None, None]
    dims = [x_key, y_key, "seed"]
    zeros = np.zeros(ok.shape)
    noise = np.asarray(y, float) if y_key == "sensor.noise_std" else np.zeros(len(y))
    ds = xr.Dataset(
        {
            "position_rms_window": (dims, np.where(ok, 0.0, 1.0)),
            "yaw_rms_window": (dims, zeros),
            "estimation_rms_position": (dims, np.where(ok, 1e-4 * (1 + np.abs(theta - 2)), 0.5)),
            "peak_tilt": (dims, zeros),
            "diverged": (dims, np.zeros(ok.shape, bool)),
            "divergence_reason": (dims, np.zeros(ok.shape, np.int8)),
            "noise_std": (dims[:2], np.broadcast_to(noise, k.shape).copy()),
        },
        coords={x_key: x, y_key: y, "seed": np.arange(SEEDS)},
        attrs={"success_criterion": SuccessCriterion.default().to_json()},
    )
    return ds


def drawn(figure):
    FigureCanvasAgg(figure)
    figure.canvas.draw()
    return figure.canvas.get_renderer()


def success_map(ds=None, certified=None):
    ds = synthetic() if ds is None else ds
    if certified is not None:
        ds = ds.assign(certified=(list(ds["noise_std"].dims), certified))
    table = cell_table(ds, list(ds["noise_std"].dims))
    return table, heatmap_figure(ds, table, "success")


def cell_numbers(axes):
    return [t for t in axes.texts if "n=" in t.get_text()]


def test_axes_are_labelled_by_symbol_and_unit_with_the_key():
    x = axis_label("observer.theta")
    assert r"$\Theta$" in x and "(observer.theta)" in x
    assert r"$\|e(0)\|$" in axis_label("initial_error.magnitude")
    assert axis_label("plant.m").startswith("$m$ (kg)") and "plant.m" in axis_label("plant.m")
    assert r"$\tau$ motor (s)" in axis_label("plant.motor_tau")
    assert r"$\omega$ max (rad/s)" in axis_label("plant.omega_max")
    assert r"$\sigma$ noise (m, rad)" in axis_label("sensor.noise_std")
    assert r"$k_\xi$" in axis_label("controller.k_xi")
    # units parsed from the setting's documentation; a parenthesis that is no unit is left out
    assert unit_of("disturbance.force_x") == "N" and unit_of("plant.Ix") == "kg m^2"
    assert unit_of("disturbance.gust_intensity") == "m/s"  # "... std (m/s); needs ..."
    assert unit_of("observer.S0") is None and unit_of("plant.actuators") is None
    assert unit_of("controller.k0") is None  # "tanh(k0 s)" is no unit
    # a key without a symbol: the key itself, with its unit
    assert axis_label("metrics.position_band") == "metrics.position_band (m)"
    assert axis_label("no_such.key") == "no_such.key"

    table, figure = success_map()
    axes = figure.axes[0]
    assert r"$\Theta$" in axes.get_xlabel() and "observer.theta" in axes.get_xlabel()
    assert (
        r"$\sigma$ noise (m, rad)" in axes.get_ylabel() and "sensor.noise_std" in axes.get_ylabel()
    )
    assert figure.axes[1].get_ylabel().startswith("success probability")
    median = heatmap_figure(
        synthetic(), cell_table(synthetic(), list(table.axes), metric="estimation_rms_position"),
        "median",
    )  # fmt: skip
    bar = median.axes[1].get_ylabel()
    assert bar.startswith("median RMS position estimation error") and "(m)" in bar
    assert "estimation_rms_position" in bar


def test_swept_values_label_the_ticks_at_the_cell_centres():
    assert number_text(1200.0) == "1200" and number_text(0.00949) == "0.00949"
    assert number_text(0.3) == "0.3" and number_text(-0.5) == "-0.5"
    _, figure = success_map()
    axes = figure.axes[0]
    np.testing.assert_allclose(axes.get_xticks(), THETA)
    np.testing.assert_allclose(axes.get_yticks(), NOISE)
    assert [t.get_text() for t in axes.get_yticklabels()] == ["0.003", "0.03", "0.3"]


def test_cell_edges_are_midpoints_and_cells_share_them():
    # non-uniform linear values: arithmetic midpoints, the outer cells as wide as their neighbours
    mass = [0.45, 0.56, 0.7, 0.85]
    assert axis_scale(mass) == "linear" and axis_scale([0.0, 0.25, 0.5, 1.0]) == "linear"
    np.testing.assert_allclose(cell_edges(mass, "linear"), [0.395, 0.505, 0.63, 0.775, 0.925])
    # a decade or more of positive values: geometric midpoints on a log axis
    error = [0.1, 0.3, 1.0, 2.0]
    assert axis_scale(error) == "log"
    mids = np.sqrt([0.03, 0.3, 2.0])
    expected = [0.1**2 / mids[0], *mids, 2.0**2 / mids[-1]]
    np.testing.assert_allclose(cell_edges(error, "log"), expected)
    # negative values in constant ratio: a log axis of their magnitudes
    poles = [-0.5, -1.0, -2.0, -4.0]
    assert axis_scale(poles) == "log"
    np.testing.assert_allclose(
        cell_edges(poles, "log"),
        -np.array([0.5 / np.sqrt(2), *np.sqrt([0.5, 2, 8]), 4 * np.sqrt(2)]),
    )

    axes_keys = {"initial_error.magnitude": error, "controller.poles_xi": poles}
    ds = synthetic(axes_keys, np.full((4, 4), 8))
    table, figure = success_map(ds)
    axes = figure.axes[0]
    grid = heatmap_grid(table)
    (mesh,) = [c for c in axes.collections if isinstance(c, QuadMesh)]
    corners = mesh.get_coordinates()  # (y edges, x edges, 2): every cell a rectangle on them
    np.testing.assert_allclose(corners[..., 0], np.broadcast_to(grid.x_edges, corners.shape[:2]))
    np.testing.assert_allclose(
        corners[..., 1].T, np.broadcast_to(grid.y_edges, corners.shape[1::-1])
    )
    drawn(figure)
    # on screen: cells of geometric values are equally tall, ticks at their centres
    y_screen = axes.transData.transform(np.column_stack([np.ones(5), grid.y_edges]))[:, 1]
    np.testing.assert_allclose(np.abs(np.diff(y_screen)), np.abs(np.diff(y_screen))[0], rtol=1e-6)
    centres = axes.transData.transform(np.column_stack([np.ones(4), poles]))[:, 1]
    np.testing.assert_allclose(centres, 0.5 * (y_screen[1:] + y_screen[:-1]), rtol=1e-6)
    np.testing.assert_allclose(axes.get_yticks(), poles)


def test_level_boundaries_run_along_the_cell_edges_without_labels():
    table, figure = success_map()
    axes = figure.axes[0]
    grid = heatmap_grid(table)
    (contours,) = [c for c in axes.collections if isinstance(c, ContourSet)]
    assert list(contours.levels) == [0.5, 0.9]
    x_at, y_at = np.log10(grid.x_edges), np.log10(grid.y_edges)
    x_cell, y_cell = np.diff(x_at).min(), np.diff(y_at).min()
    vertices = np.concatenate([p.vertices for p in contours.get_paths() if len(p.vertices)])
    assert len(vertices) > 0
    vx, vy = np.log10(vertices[:, 0]), np.log10(vertices[:, 1])
    on_x_edge = np.min(np.abs(vx[:, None] - x_at[None, :]), axis=1) < 0.01 * x_cell
    on_y_edge = np.min(np.abs(vy[:, None] - y_at[None, :]), axis=1) < 0.01 * y_cell
    assert np.all(on_x_edge | on_y_edge)
    # a rate equal to the level is on its upper side: 8 of 16 at (theta 1, noise 0.3) is
    # parted from the 0 at theta 0.5 by the 0.5 boundary
    half = contours.get_paths()[0].vertices
    left = np.abs(np.log10(half[:, 0]) - x_at[1]) < 0.01 * x_cell
    assert np.any(left & (half[:, 1] > NOISE[2]))
    # no inline contour labels: the only texts are the cell numbers
    assert len(axes.texts) == len(cell_numbers(axes)) == len(THETA) * len(NOISE)


def undecided_marks(axes) -> dict[str, PathCollection]:
    return {
        c.get_label(): c
        for c in axes.collections
        if isinstance(c, PathCollection) and c.get_label().startswith("undecided")
    }


def test_undecided_cells_are_marked_and_decided_ones_not():
    table, figure = success_map()
    axes = figure.axes[0]
    grid = heatmap_grid(table)
    marks = undecided_marks(axes)
    assert set(marks) == {
        "undecided against 0.9: its 95% interval straddles it",
        "undecided against 0.5: its 95% interval straddles it",
    }
    for level in (0.5, 0.9):
        (mark,) = [m for label, m in marks.items() if f"against {level:g}:" in label]
        offsets = mark.get_offsets()
        i = np.searchsorted(grid.x_edges, offsets[:, 0]) - 1
        j = np.searchsorted(grid.y_edges, offsets[:, 1]) - 1
        marked = np.zeros((len(THETA), len(NOISE)), bool)
        marked[i, j] = True
        undecided = table.cells[f"label_{level:g}"].values == "undecided"
        np.testing.assert_array_equal(marked, undecided)
        assert len(offsets) == undecided.sum()
    # no hatching left: no patch covers a whole cell
    assert not [p for p in axes.patches if p.get_hatch()]


def overlaps_any(box, boxes) -> bool:
    return any(box.overlaps(other) for other in boxes)


def test_marks_outlines_and_legend_leave_the_numbers_and_the_axes_clear():
    certified = np.zeros((len(THETA), len(NOISE)), bool)
    certified[1:3, :2] = True
    table, figure = success_map(certified=certified)
    renderer = drawn(figure)
    axes = figure.axes[0]
    numbers = [t.get_window_extent(renderer) for t in cell_numbers(axes)]
    for mark in undecided_marks(axes).values():
        radius = np.sqrt(mark.get_sizes()[0]) / 2 * figure.dpi / 72
        for x, y in axes.transData.transform(mark.get_offsets()):
            assert not any(
                b.x0 - radius < x < b.x1 + radius and b.y0 - radius < y < b.y1 + radius
                for b in numbers
            )
    outlines = [p for p in axes.patches if isinstance(p, Rectangle) and not p.get_fill()]
    assert len(outlines) == certified.sum()
    for outline in outlines:  # each number inside its outline or clear of it
        box = outline.get_window_extent(renderer)
        for number in numbers:
            inside = box.x0 < number.x0 and number.x1 < box.x1 and box.y0 < number.y0
            assert (inside and number.y1 < box.y1) or not box.overlaps(number)
    (legend,) = figure.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert any(label.startswith("certified by Theorem 1 (4 of 15 cells)") for label in labels)
    assert any(label.startswith("undecided against 0.9") for label in labels)
    assert any(label == "edge of the cells of success rate ≥ 0.5" for label in labels)
    assert not legend.get_window_extent(renderer).overlaps(axes.get_window_extent(renderer))
    assert figure.bbox.contains(*legend.get_window_extent(renderer).p0)


def test_a_line_plot_keeps_its_legend_outside_the_axes():
    ds = synthetic()
    table = cell_table(ds, ["observer.theta"], where={"sensor.noise_std": 0.03})
    figure = line_figure(ds, table, "success")
    renderer = drawn(figure)
    axes = figure.axes[0]
    assert r"$\Theta$" in axes.get_xlabel() and axes.get_xscale() == "log"
    (legend,) = figure.legends
    assert not legend.get_window_extent(renderer).overlaps(axes.get_window_extent(renderer))


@pytest.fixture(scope="module")
def run_studies():
    spec = importlib.util.spec_from_file_location(
        "run_studies", ROOT / "studies" / "run_studies.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_best_theta_figures_keep_legends_and_marks_off_the_numbers(
    run_studies, tmp_path, monkeypatch
):
    ds = synthetic()
    frame, slopes = run_studies.best_theta(ds)
    np.testing.assert_allclose(frame["best_theta"], [2.0, 2.0, 2.0])  # ties: lowest error
    made = []
    original = Figure.savefig

    def keep(self, *args, **kwargs):
        made.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    run_studies.best_theta_figure(frame, slopes, tmp_path / "best_theta.png")
    run_studies.best_theta_on_heatmap(ds, frame, tmp_path / "best_theta_on_heatmap.png")
    assert (tmp_path / "best_theta.png").stat().st_size > 10_000
    for figure in made:
        renderer = figure.canvas.get_renderer()
        (legend,) = figure.legends
        for axes in figure.axes:
            assert not legend.get_window_extent(renderer).overlaps(axes.get_window_extent(renderer))
    heatmap = made[1]
    renderer = heatmap.canvas.get_renderer()
    axes = heatmap.axes[0]
    numbers = [t.get_window_extent(renderer) for t in cell_numbers(axes)]
    best = [p for p in axes.patches if tuple(p.get_edgecolor()[:3]) == (1.0, 0.0, 1.0)]
    assert len(best) == len(NOISE)
    for outline in best:  # around the number, not across it
        box = outline.get_window_extent(renderer)
        for n in numbers:
            inside = box.x0 < n.x0 and n.x1 < box.x1 and box.y0 < n.y0 and n.y1 < box.y1
            assert inside or not box.overlaps(n)
    bars = [line for line in axes.lines if len(line.get_xdata())]
    assert len(bars) == len(NOISE)
    assert any(line.get_label().startswith("Θ whose success interval") for line in bars)
    for bar in bars:
        assert not overlaps_any(bar.get_window_extent(renderer), numbers)


def test_the_legend_names_only_what_the_figure_shows():
    everywhere = np.full((len(THETA), len(NOISE)), SEEDS)  # holds 0.5, undecided against 0.9
    _, figure = success_map(synthetic(successes=everywhere))
    (legend,) = figure.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["undecided against 0.9: its 95% interval straddles it"]
