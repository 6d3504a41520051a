"""End to end, as a user runs it: quadjax run / reproduce."""

import json
import subprocess
import sys

import pytest
import xarray as xr

from quadjax.plant import INPUT_NAMES, STATE_NAMES

FIGURES = [
    "fig3_position_attitude.png",
    "fig4_velocities.png",
    "fig5_estimation_error_position_attitude.png",
    "fig6_estimation_error_velocities.png",
    "fig7_control_inputs.png",
    "fig7b_rotor_speeds.png",
    "fig8_sliding_surfaces.png",
    "trajectory_3d.png",
    "summary.png",
]


def quadjax_cli(*args):
    proc = subprocess.run([sys.executable, "-m", "quadjax", *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.slow
def test_reproduce_converges_with_and_without_noise(tmp_path):
    """The paper's section 6 over 15 s: converged to xi_d, psi_d in both cases."""
    out = tmp_path / "paper"
    quadjax_cli("reproduce", "--out", str(out))
    noisy = json.loads((out / "metrics.json").read_text())["metrics"]
    clean = json.loads((out / "noise_free" / "metrics.json").read_text())["metrics"]
    for metrics in (noisy, clean):
        assert metrics["diverged"] is False
    # Noise-free: exact convergence; settled in the 0.1 m band well before the horizon.
    assert clean["final_position_error"] < 1e-4 and clean["final_yaw_error"] < 1e-6
    assert clean["settling_time_position"] < 10.0 and clean["settling_time_yaw"] < 5.0
    # Noise 0.2 (std) on x, y, z, psi: tracking within the noise-filtered band.
    assert noisy["position_rms_window"] < 0.15 and noisy["yaw_rms_window"] < 0.05
    assert noisy["final_position_error"] < 0.2
    for folder in (out, out / "noise_free"):
        for name in FIGURES:
            assert (folder / name).stat().st_size > 10_000, name
        ds = xr.open_dataset(folder / "trajectory.nc")
        assert list(ds["state"].values) == list(STATE_NAMES)
        assert list(ds["input"].values) == list(INPUT_NAMES)
        assert list(ds["surface"].values) == ["x", "y", "z", "psi"]
        assert ds.sizes["time"] == 1501 and float(ds["time"][-1]) == 15.0
        assert {"X", "X_hat", "u", "sigma", "y_meas", "reference", "rotor_speed"} <= set(ds)
        assert (folder / "config.yaml").exists()


def test_run_with_overrides_writes_its_files(tmp_path):
    scenario = tmp_path / "short.yaml"
    scenario.write_text("sim: {t_final: 1.0}\nmetrics: {transient: 0.5}\n")
    out = tmp_path / "run"
    stdout = quadjax_cli(
        "run", str(scenario), "--set", "observer.theta=3", "--set", "sensor.noise_std=0",
        "--out", str(out),
    )  # fmt: skip
    assert "ok" in stdout
    resolved = (out / "config.yaml").read_text()
    assert "theta: 3" in resolved and "noise_std: 0" in resolved
    ds = xr.open_dataset(out / "trajectory.nc")
    assert ds.sizes["time"] == 101
    assert float(abs(ds["y_meas"] - ds["X"].sel(state=["x", "y", "z", "psi"]).values).max()) == 0.0


def test_32_bit_mode_runs_and_converges():
    code = (
        "import quadjax, jax; "
        "cfg = quadjax.load_scenario(None, ['sensor.noise_std=0', 'sim.t_final=15', 'metrics.transient=10']); "
        "r = quadjax.simulate_jit(cfg.to_scenario(), jax.random.key(0), cfg.to_spec()); "
        "print(r.final_state.X.dtype, float(r.metrics['final_position_error']))"
    )
    env = dict(__import__("os").environ, QUADJAX_X64="0")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    dtype, error = proc.stdout.split()
    assert dtype == "float32" and float(error) < 1e-2, proc.stderr
