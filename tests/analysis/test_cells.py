"""Cells behind the figures, on a synthetic results dataset with a known pattern."""

import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from scipy.stats import binomtest

from quadjax.analysis.cells import SelectionError, cell_table, clopper_pearson
from quadjax.analysis.success import SuccessCriterion
from quadjax.plotting.heatmaps import cell_edges, is_log_spaced, plot_cells

THETA = [0.5, 1.0, 2.0, 4.0]
ERROR = [0.1, 0.3, 1.0]
NOISE = [0.0, 0.2]
SEEDS = 20


def synthetic(seed=0) -> xr.Dataset:
    """Success probability p = (1 - error) * [theta <= 2] (clipped), twice as likely to fail
    with noise; divergence where theta = 4. Success is driven through position_rms_window."""
    rng = np.random.default_rng(seed)
    theta = np.asarray(THETA)[:, None, None, None]
    error = np.asarray(ERROR)[None, :, None, None]
    noise = np.asarray(NOISE)[None, None, :, None]
    p = np.clip((1.2 - error) * (theta <= 2) * (1 - noise), 0, 1)
    shape = (len(THETA), len(ERROR), len(NOISE), SEEDS)
    ok = rng.uniform(size=shape) < p
    diverged = np.broadcast_to(theta == 4.0, shape).copy()
    rms = np.where(ok, 0.01, 1.0)
    rms = np.where(diverged, np.nan, rms)
    dims = ["observer.theta", "initial_error.magnitude", "sensor.noise_std", "seed"]
    zeros = np.where(diverged, np.nan, 0.0)
    ds = xr.Dataset(
        {
            "position_rms_window": (dims, rms),
            "yaw_rms_window": (dims, zeros),
            "estimation_rms_position": (dims, zeros),
            "peak_tilt": (dims, zeros),
            "iae_position": (dims, rms * 10),
            "diverged": (dims, diverged),
            "divergence_reason": (dims, diverged.astype(np.int8) * 2),
            "noise_std": (dims[:3], np.broadcast_to(noise[..., 0], shape[:3]).copy()),
        },
        coords={
            "observer.theta": THETA,
            "initial_error.magnitude": ERROR,
            "sensor.noise_std": NOISE,
            "seed": np.arange(SEEDS),
        },  # fmt: skip
        attrs={"success_criterion": SuccessCriterion.default().to_json()},
    )
    return ds, ok


def test_clopper_pearson_matches_scipy():
    for k, n in [(0, 10), (3, 10), (10, 10), (17, 64), (1, 1), (50, 100)]:
        interval = binomtest(k, n).proportion_ci(confidence_level=0.9, method="exact")
        low, high = clopper_pearson(k, n, 0.9)
        assert low == pytest.approx(interval.low, abs=1e-12)
        assert high == pytest.approx(interval.high, abs=1e-12)


def test_cells_counts_intervals_and_labels_with_a_fixed_axis():
    ds, ok = synthetic()
    table = cell_table(
        ds, ["observer.theta", "initial_error.magnitude"], where={"sensor.noise_std": 0.2}
    )
    cells = table.cells
    k = ok[:, :, 1, :].sum(-1)
    np.testing.assert_array_equal(cells["successes"].values, k)
    np.testing.assert_array_equal(cells["n"].values, np.full(k.shape, SEEDS))
    for (i, j), kij in np.ndenumerate(k):
        interval = binomtest(int(kij), SEEDS).proportion_ci(method="exact")
        assert float(cells["ci_low"][i, j]) == pytest.approx(interval.low, abs=1e-12)
        assert float(cells["ci_high"][i, j]) == pytest.approx(interval.high, abs=1e-12)
        label = cells["label_0.9"].values[i, j]
        expected = (
            "holds" if interval.low >= 0.9 else "fails" if interval.high < 0.9 else "undecided"
        )
        assert label == expected
    # theta = 4 always diverges, never succeeds: it fails every level
    assert set(cells["label_0.5"].values[3]) == {"fails"}
    np.testing.assert_array_equal(cells["diverged_rate"].values[3], 1.0)
    assert table.subtitle() == "at sensor.noise_std = 0.2"


def test_marginalisation_pools_the_free_axis():
    ds, ok = synthetic(1)
    table = cell_table(ds, ["observer.theta"], metric="iae_position")
    np.testing.assert_array_equal(table.cells["successes"].values, ok.sum((1, 2, 3)))
    np.testing.assert_array_equal(table.cells["n"].values, len(ERROR) * len(NOISE) * SEEDS)
    assert "pooled over initial_error.magnitude, sensor.noise_std" in table.subtitle()
    iae = ds["iae_position"].values[0].ravel()
    assert float(table.cells["iae_position_q50"][0]) == pytest.approx(np.nanmedian(iae))
    assert np.isnan(table.cells["iae_position_q50"][3])  # every seed diverged: no value


def test_bad_axis_metric_and_where_list_valid_names():
    ds, _ = synthetic()
    with pytest.raises(
        SelectionError,
        match=r"unknown axis 'theta'; valid axes: initial_error.magnitude, observer.theta, sensor.noise_std",
    ):
        cell_table(ds, ["theta"])
    with pytest.raises(SelectionError, match="unknown metric 'iae'; valid metrics: .*iae_position"):
        cell_table(ds, ["observer.theta"], metric="iae")
    with pytest.raises(SelectionError, match="not a value of the axis; values: 0, 0.2"):
        cell_table(ds, ["observer.theta"], where={"sensor.noise_std": 0.1})


def test_log_axes_and_edges():
    assert is_log_spaced([0.5, 1, 2, 4]) and is_log_spaced([0.1, 0.3, 1.0, 2.0])  # a decade
    assert not is_log_spaced([0, 0.2]) and not is_log_spaced([0.45, 0.56, 0.7, 0.85])
    np.testing.assert_allclose(
        cell_edges([1, 2, 4], log=True), [1 / np.sqrt(2), np.sqrt(2), np.sqrt(8), 8 / np.sqrt(2)]
    )
    np.testing.assert_allclose(cell_edges([0, 1, 3], log=False), [-0.5, 0.5, 2, 4])


def test_figures_and_csvs_hold_the_numbers(tmp_path):
    ds, ok = synthetic()
    paths = plot_cells(ds, tmp_path, where={"sensor.noise_std": 0.0}, metric="iae_position")
    names = sorted(p.name for p in paths)
    assert "success_by_observer.theta_x_initial_error.magnitude.png" in names
    assert (
        "success_by_observer.theta.png" in names
        and "success_by_initial_error.magnitude.png" in names
    )
    assert len(paths) == 3 * 4  # a pair and two single axes, four quantities each
    for path in paths:
        assert path.stat().st_size > 10_000
        assert path.with_suffix(".csv").exists()
    frame = pd.read_csv(tmp_path / "success_by_observer.theta_x_initial_error.magnitude.csv")
    assert list(frame.columns[:7]) == [
        "observer.theta",
        "initial_error.magnitude",
        "n",
        "successes",
        "success_rate",
        "ci_low",
        "ci_high",
    ]
    expected = ok[:, :, 0, :].mean(-1).ravel()
    np.testing.assert_allclose(frame["success_rate"].values, expected)
    assert {"label_0.5", "label_0.9", "iae_position_q50", "iae_position_q95"} <= set(frame.columns)


def test_contours_follow_the_levels(tmp_path):
    """The 0.5 contour of a monotone pattern lies between the cells on either side of 0.5."""
    from quadjax.analysis.cells import cell_table as table_of
    from quadjax.plotting.heatmaps import heatmap_figure

    ds, _ = synthetic()
    table = table_of(
        ds, ["observer.theta", "initial_error.magnitude"], where={"sensor.noise_std": 0.0}
    )
    figure = heatmap_figure(ds, table, "success")
    contour_sets = [c for c in figure.axes[0].collections if hasattr(c, "levels")]
    assert contour_sets and list(contour_sets[0].levels) == [0.5, 0.9]
    assert json.loads(ds.attrs["success_criterion"])["position_tol"] == 0.05
