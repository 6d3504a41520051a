"""End to end, as a user runs it: quadjax demo (which reproduces the paper) and quadjax run."""

import json
import os
import subprocess
import sys

import pytest
import xarray as xr

from quadjax.model.plant import INPUT_NAMES, STATE_NAMES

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


def assert_paper_reproduced(out):
    """The paper's section 6 over 15 s in ``out`` (as ``quadjax reproduce`` writes it):
    converged to xi_d, psi_d with and without noise, every figure and both trajectories."""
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


def test_reproduce_takes_overrides_and_writes_both_runs(tmp_path):
    """The command on its own (the demo runs it in full): the paper with and without noise."""
    out = tmp_path / "paper"
    quadjax_cli("reproduce", "--set", "sim.t_final=1", "--set", "metrics.transient=0.5",
                "--out", str(out))  # fmt: skip
    for folder, noise in ((out, 0.2), (out / "noise_free", 0.0)):
        with xr.open_dataset(folder / "trajectory.nc") as ds:
            assert ds.sizes["time"] == 101
        assert f"noise_std: {noise}" in (folder / "config.yaml").read_text()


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


def test_32_bit_mode_runs_and_converges(tmp_path):
    """QUADJAX_X64=0 makes the command line compute in 32 bits, and the dataset says so."""
    scenario = tmp_path / "s.yaml"
    scenario.write_text("sensor: {noise_std: 0}\nsim: {t_final: 15}\nmetrics: {transient: 10}\n")
    env = dict(os.environ, QUADJAX_X64="0")
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "run", str(scenario), "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with xr.open_dataset(tmp_path / "run" / "trajectory.nc") as ds:
        assert ds.attrs["precision"] == "float32"
        assert float(ds["final_position_error"]) < 1e-2


def test_a_binary_file_gives_one_line_and_exit_2(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(bytes(range(256)) * 4)
    for command in ("run", "sweep", "validate"):
        proc = subprocess.run(
            [sys.executable, "-m", "quadjax", command, str(path)], capture_output=True, text=True
        )
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert lines == [f"quadjax: error: {path}: not a UTF-8 text file (byte 128 cannot be "
                         "decoded); expected a YAML scenario or study"], proc.stderr  # fmt: skip


def test_an_older_results_folder_is_refused_with_its_version(tmp_path):
    study = tmp_path / "s.yaml"
    study.write_text("name: s\nscenario: {sim.t_final: 1.0, metrics.transient: 0.5}\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_text('{"format": 1, "name": "s", "study_hash": "abc"}')
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "sweep", str(study), "--out", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "was written by an older quadjax (results format 1" in proc.stderr
    assert "use --force" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_demo_reproduces_the_paper_sweeps_and_reports(tmp_path):
    """The demo as shipped, with 4 of its 128 seeds per cell."""
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "demo", "--out", str(tmp_path), "--seeds", "4"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"open the report: {tmp_path / 'demo' / 'report.html'}" in proc.stdout
    assert_paper_reproduced(tmp_path / "paper")  # the demo's first step is `quadjax reproduce`
    assert (tmp_path / "demo" / "theorem1.csv").exists()
    html = (tmp_path / "demo" / "report.html").read_text()
    assert "Theorem 1 certifies" in html and html.count("<img ") == 6


@pytest.mark.parametrize(
    "args, message",
    [
        (["sweep", "s.yaml", "--chunk-size", "abc"],
         "quadjax sweep: Invalid value for '--chunk-size': Input should be a valid integer"),
        (["plot", "results", "--bogus"], "quadjax plot: No such option: --bogus"),
        (["plot"], "quadjax plot: Missing argument 'results'."),
        (["frob"], "quadjax: No such command 'frob'."),
    ],
)  # fmt: skip
def test_a_bad_option_or_command_is_one_line_and_exit_2(args, message):
    proc = subprocess.run([sys.executable, "-m", "quadjax", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"quadjax: error: {message}"), proc.stderr
    assert lines[0].endswith("--help)")
