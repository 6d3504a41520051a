"""The recovery of the state-feedback region, per cell, from hand-counted synthetic outcomes."""

import numpy as np
import xarray as xr
from scipy import stats

from quadjax.analysis.separation import recovery_table
from quadjax.plotting.separation import plot_recovery


def outcomes(twin_ok, output_ok, theta=(1.0, 4.0)):
    """A dataset over (observer.theta, seed) whose trajectories and twins succeed as given
    (noise-free thresholds: 0.05 m; a failure is an RMS error of 1 m)."""
    twin_ok, output_ok = np.asarray(twin_ok, bool), np.asarray(output_ok, bool)
    dims = ("observer.theta", "seed")
    rms = lambda ok: np.where(ok, 0.01, 1.0)  # noqa: E731
    zeros = np.zeros(twin_ok.shape)
    recovery = np.where(output_ok, 0.1, 2.0) * np.arange(1, twin_ok.shape[1] + 1)
    return xr.Dataset(
        {
            "noise_std": (dims, zeros),
            "diverged": (dims, zeros.astype(bool)),
            "position_rms_window": (dims, rms(output_ok)),
            "yaw_rms_window": (dims, zeros),
            "estimation_rms_position": (dims, zeros),
            "peak_tilt": (dims, zeros),
            "twin_diverged": (dims, zeros.astype(bool)),
            "twin_position_rms_window": (dims, rms(twin_ok)),
            "twin_yaw_rms_window": (dims, zeros),
            "twin_peak_tilt": (dims, zeros),
            "recovery_position_error": (dims, recovery),
            "recovery_attitude_error": (dims, recovery / 10),
            "cost_ratio": (dims, 1 + recovery),
        },
        coords={"observer.theta": list(theta), "seed": np.arange(twin_ok.shape[1])},
    )


def test_the_share_counts_output_successes_among_the_twins_successes():
    twin_ok = [[1, 1, 1, 1, 0], [0, 0, 0, 0, 0]]
    output_ok = [[1, 0, 1, 0, 1], [1, 1, 0, 0, 0]]  # the last seed of theta 1: no twin success
    table = recovery_table(outcomes(twin_ok, output_ok))
    first, second = table.iloc[0], table.iloc[1]
    assert (first["twin_successes"], first["recovered"], first["n"]) == (4, 2, 5)
    assert first["recovery_share"] == 0.5 and first["success_rate"] == 0.6
    low, high = stats.beta.ppf(0.025, 2, 3), stats.beta.ppf(0.975, 3, 2)  # k = 2 of n = 4
    np.testing.assert_allclose([first["recovery_ci_low"], first["recovery_ci_high"]], [low, high])
    # the median of 0.1 * 1, 2 * 2, 0.1 * 3, 2 * 4, 0.1 * 5
    np.testing.assert_allclose(first["recovery_position_error_median"], 0.5)
    # no twin success: no share, no interval (not a share of 0)
    assert second["twin_successes"] == 0 and np.isnan(second["recovery_share"])
    assert np.isnan(second["recovery_ci_low"]) and second["success_rate"] == 0.4


def test_the_table_and_figure_are_written(tmp_path):
    ds = outcomes([[1, 1, 0], [1, 1, 1]], [[1, 0, 0], [1, 1, 1]])
    table, figure = plot_recovery(ds, tmp_path / "recovery.csv", [tmp_path / "recovery.png"])
    assert figure.stat().st_size > 0 and (tmp_path / "recovery.csv").read_text().count("\n") == 3
    assert table["recovery_share"].tolist() == [0.5, 1.0]
