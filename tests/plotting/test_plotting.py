"""Tests for quadjax.plotting."""

from __future__ import annotations

import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr
from matplotlib.figure import Figure

from quadjax.plotting import plot_paper_figures, plot_trajectory_summary
from quadjax.simulation.divergence import DIVERGENCE_REASONS

STATES = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot"]
INPUTS = ["T", "tau_phi", "tau_theta", "tau_psi"]
OUTPUTS = ["x", "y", "z", "psi"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 10_000
EXPECTED_NAMES = [
    "fig3_position_attitude.png",
    "fig4_velocities.png",
    "fig5_estimation_error_position_attitude.png",
    "fig6_estimation_error_velocities.png",
    "fig7_control_inputs.png",
    "fig7b_rotor_speeds.png",
    "fig8_sliding_surfaces.png",
    "trajectory_3d.png",
]


def make_dataset(n_time: int = 201, *, with_rotor_speed: bool = True) -> xr.Dataset:
    """Synthetic simulation output made of sine waves, in the simulator's format."""
    rng = np.random.default_rng(0)
    time = np.linspace(0.0, 2.0, n_time)
    phases = np.arange(len(STATES))[None, :]
    true_state = np.sin(2.0 * np.pi * 0.5 * time[:, None] + phases)
    estimate = true_state + 0.05 * np.exp(-time[:, None]) * np.cos(3.0 * time[:, None] + phases)
    reference = np.sin(2.0 * np.pi * 0.5 * time[:, None] + np.array([0, 1, 2, 8])[None, :])
    ds = xr.Dataset(
        {
            "X": (("time", "state"), true_state),
            "X_hat": (("time", "state"), estimate),
            "u": (("time", "input"), 9.81 + np.cos(time[:, None] + np.arange(4)[None, :])),
            "sigma": (("time", "surface"), np.exp(-time[:, None]) * np.ones((1, 4))),
            "y_meas": (("time", "output"), reference + 0.02 * rng.standard_normal((n_time, 4))),
            "reference": (("time", "output"), reference),
            "rotor_speed": (("time", "rotor"), 400.0 + 10.0 * np.sin(time[:, None] + np.arange(4))),
        },
        coords={
            "time": time,
            "state": STATES,
            "input": INPUTS,
            "surface": OUTPUTS,
            "output": OUTPUTS,
            "rotor": [1, 2, 3, 4],
        },
    )
    return ds if with_rotor_speed else ds.drop_vars("rotor_speed")


def make_diverged_dataset() -> xr.Dataset:
    """Dataset whose second half is NaN, flagged as diverged at t=1 s."""
    ds = make_dataset()
    after_divergence = ds["time"] > 1.0
    ds = ds.map(lambda variable: variable.where(~after_divergence))
    return ds.assign(
        diverged=True,
        divergence_reason=np.int8(DIVERGENCE_REASONS.index("tilt_limit")),
        divergence_time=1.0,
    )


def assert_valid_png(path) -> None:
    assert path.is_file()
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    assert path.stat().st_size > MIN_PNG_BYTES
    height, width = matplotlib.image.imread(path).shape[:2]
    assert width >= 600 and height >= 400


@pytest.fixture
def suptitles(monkeypatch) -> list[str]:
    """Record every figure suptitle set while the test runs."""
    recorded: list[str] = []
    original = Figure.suptitle

    def recording_suptitle(self, text, **kwargs):
        recorded.append(text)
        return original(self, text, **kwargs)

    monkeypatch.setattr(Figure, "suptitle", recording_suptitle)
    return recorded


def test_paper_figures_written_in_order(tmp_path, suptitles):
    out_dir = tmp_path / "figures" / "run"
    paths = plot_paper_figures(make_dataset(), out_dir, title="Helix")

    assert [path.name for path in paths] == EXPECTED_NAMES
    assert all(path.parent == out_dir for path in paths)
    for path in paths:
        assert_valid_png(path)
    assert sorted(path.name for path in out_dir.iterdir()) == sorted(EXPECTED_NAMES)
    assert len(suptitles) == len(EXPECTED_NAMES)
    assert all(text.startswith("Helix: ") for text in suptitles)
    assert not any("diverged" in text for text in suptitles)
    assert plt.get_fignums() == []


def test_rerun_overwrites_and_skips_fig7b_without_rotor_speed(tmp_path):
    for name in EXPECTED_NAMES:
        (tmp_path / name).write_bytes(b"stale")

    paths = plot_paper_figures(make_dataset(with_rotor_speed=False), tmp_path)

    assert [path.name for path in paths] == [
        name for name in EXPECTED_NAMES if name != "fig7b_rotor_speeds.png"
    ]
    for path in paths:
        assert_valid_png(path)
    assert (tmp_path / "fig7b_rotor_speeds.png").read_bytes() == b"stale"


def test_diverged_dataset_with_nans_plots_and_is_flagged(tmp_path, suptitles):
    paths = plot_paper_figures(make_diverged_dataset(), tmp_path, title="Hover")

    assert [path.name for path in paths] == EXPECTED_NAMES
    for path in paths:
        assert_valid_png(path)
    note = "(diverged: tilt_limit at t=1.00 s)"
    assert len(suptitles) == len(EXPECTED_NAMES)
    assert all(text.startswith("Hover: ") and text.endswith(note) for text in suptitles)


@pytest.mark.parametrize("make", [make_dataset, make_diverged_dataset])
def test_trajectory_summary(tmp_path, make):
    path = plot_trajectory_summary(make(), tmp_path / "docs" / "summary.png")

    assert path == tmp_path / "docs" / "summary.png"
    assert_valid_png(path)
    assert plt.get_fignums() == []
