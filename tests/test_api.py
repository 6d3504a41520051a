"""The Python API mirrors the command line; success is decided after the run."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
import xarray as xr

import quadjax
from quadjax.analysis.success import SuccessCriterion
from quadjax.model.controller import Tanh

from .helpers import assert_equal_to_rounding

SCENARIO = "sim: {t_final: 2.0}\nmetrics: {transient: 1.0}\nobserver: {theta: 3.0}\n"
STUDY = """
name: api
base: paper.yaml
scenario: {sim.t_final: 2.0, metrics.transient: 1.0}
axes:
  observer.theta: [1.0, 4.0]
  initial_error.magnitude: [0.05, 1.5]
n_seeds: 3
seed: 2
keep_trajectories: 1
"""


def cli(*args, env=None):
    env = dict(os.environ if env is None else env)
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", *map(str, args)], capture_output=True, text=True, env=env
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


# One test worker runs this module, so that its module fixtures are made once.
pytestmark = pytest.mark.xdist_group("api")


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "api.yaml"
    path.write_text(textwrap.dedent(STUDY))
    return path


@pytest.fixture(scope="module")
def swept(study_file, tmp_path_factory):
    """The study run from Python into a folder, as ``quadjax sweep --out`` would."""
    out = tmp_path_factory.mktemp("swept") / "out"
    return out, quadjax.sweep(study_file, out=out, chunk_size=5)


def test_scenario_from_keywords_yaml_mapping_and_replace(tmp_path):
    paper = quadjax.Scenario()
    assert paper.observer.theta == 2.0 and isinstance(paper.spec().controller.switching, Tanh)
    by_keywords = quadjax.Scenario(observer={"theta": 4.0}, seed=3)
    by_mapping = quadjax.Scenario.from_mapping({"observer.theta": 4.0, "seed": 3})
    path = tmp_path / "s.yaml"
    path.write_text("observer:\n  theta: 4.0\nseed: 3\n")
    by_file = quadjax.Scenario.from_yaml(path)
    by_replace = paper.replace({"observer.theta": 4.0}, seed=3)
    for scenario in (by_mapping, by_file, by_replace):
        assert scenario == by_keywords
    assert paper.observer.theta == 2.0  # replace returns a copy
    # One form of the surfaces replaces the other; bad values give the one-line error.
    coefficients = paper.replace({"controller.lambda_xi": [6.0, 11.0, 6.0]})
    assert coefficients.controller.surface_coefficients()[0] == [6.0, 11.0, 6.0]
    assert coefficients.replace({"controller.poles_xi": -3.0}).controller.lambda_xi is None
    with pytest.raises(quadjax.ConfigError, match=r"^<replace>: observer.theta: input should"):
        paper.replace({"observer.theta": -1})
    with pytest.raises(quadjax.ConfigError, match="observer.thetaa: unknown key"):
        quadjax.Scenario.from_mapping({"observer.thetaa": 1})


def test_run_equals_the_command_line(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    cli("run", path, "--out", tmp_path / "cli")
    with xr.open_dataset(tmp_path / "cli" / "trajectory.nc") as from_cli:
        from_cli = from_cli.load()
    for scenario in (path, {"sim.t_final": 2.0, "metrics.transient": 1.0, "observer.theta": 3.0}):
        ds = quadjax.run(scenario)
        assert_equal_to_rounding(ds, from_cli, rtol=1e-12)
        assert ds.attrs["precision"] == "float64"
    metrics = json.loads((tmp_path / "cli" / "metrics.json").read_text())["metrics"]
    assert set(metrics) == set(ds.data_vars) - set(
        quadjax.analysis.datasets.TRAJECTORY_VARIABLES
    ) - {"noise_std"} | {"success"}
    assert metrics["success"] == bool(quadjax.success(ds))


def test_sweep_equals_the_command_line(swept, study_file, tmp_path):
    out, from_python = swept
    env = dict(os.environ, QUADJAX_CPU_DEVICES="1")
    cli("sweep", study_file, "--out", tmp_path / "cli", "--chunk-size", 5, env=env)
    from_cli = quadjax.open_results(tmp_path / "cli")
    assert_equal_to_rounding(from_python, from_cli)
    # no folder: computed in a temporary one (in the fixture's chunks: the program it compiled)
    in_memory = quadjax.sweep(study_file, chunk_size=5)
    assert_equal_to_rounding(in_memory, from_cli)
    assert from_python.attrs["precision"] == "float64"
    # A mapping in the study-file form gives the same study.
    mapping = {
        "name": "api", "base": "paper.yaml",
        "scenario": {"sim.t_final": 2.0, "metrics.transient": 1.0},
        "axes": {"observer.theta": [1.0, 4.0], "initial_error.magnitude": [0.05, 1.5]},
        "n_seeds": 3, "seed": 2, "keep_trajectories": 1,
    }  # fmt: skip
    assert quadjax.load_study(mapping).digest() == quadjax.load_study(study_file).digest()


def direct_success(ds, tol, factor, yaw_tol, yaw_factor, est_tol, est_factor, tilt_max):
    """The criterion written out with NumPy, independently of quadjax.success."""
    noise = ds["noise_std"].values[..., None]
    return (
        ~ds["diverged"].values
        & (ds["position_rms_window"].values <= tol + factor * noise)
        & (ds["yaw_rms_window"].values <= yaw_tol + yaw_factor * noise)
        & (ds["estimation_rms_position"].values <= est_tol + est_factor * noise)
        & (ds["peak_tilt"].values <= tilt_max)
    )


def test_changing_a_threshold_needs_no_rerun_and_no_compilation(swept):
    out, _ = swept
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    compilations = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: compilations.append(event) if "compile" in event else None
    )
    ds = quadjax.open_results(out)
    default = quadjax.success(ds)
    loose = quadjax.success(ds, position_tol=10.0, estimation_tol=10.0, yaw_tol=10.0, tilt_max=1.5)
    strict = quadjax.success(ds, position_tol=0.001, position_noise_factor=0.0)
    assert compilations == []
    assert before == {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    c = SuccessCriterion.default()
    args = [c.position_tol, c.position_noise_factor, c.yaw_tol, c.yaw_noise_factor,
            c.estimation_tol, c.estimation_noise_factor, c.tilt_max]  # fmt: skip
    np.testing.assert_array_equal(default.values, direct_success(ds, *args))
    np.testing.assert_array_equal(
        loose.values, direct_success(ds, 10.0, args[1], 10.0, args[3], 10.0, args[5], 1.5)
    )
    np.testing.assert_array_equal(strict.values, direct_success(ds, 0.001, 0.0, *args[2:]))
    assert int(loose.sum()) > int(default.sum()) >= int(strict.sum())
    assert not bool(strict.any())
    with pytest.raises(quadjax.ConfigError, match="unknown success threshold position_tolerance"):
        quadjax.success(ds, position_tolerance=1.0)
    with pytest.raises(quadjax.ConfigError, match="position_tol: must be a finite number greater"):
        quadjax.success(ds, position_tol=-1.0)
    with pytest.raises(quadjax.ResultsError, match="lacks position_rms_window"):
        quadjax.success(ds.drop_vars("position_rms_window"))


def test_thresholds_are_not_part_of_the_study_hash(study_file):
    study = quadjax.load_study(study_file)
    stricter = quadjax.load_study(study_file, ["metrics.position_tol=0.01"])
    longer = quadjax.load_study(study_file, ["sim.t_final=3"])
    assert stricter.digest() == study.digest() != longer.digest()
    assert stricter.success_criterion().position_tol == 0.01


def test_kept_trajectories_and_a_run_share_variables_and_figures(swept, tmp_path):
    out, results = swept
    kept = quadjax.open_results(out, trajectories=True)
    one = kept.isel({"observer.theta": 1, "initial_error.magnitude": 0, "seed": 0})
    study = quadjax.load_study(out / "study.yaml")
    run = quadjax.run(study.scenarios[2])  # the same grid point (theta = 4, |e0| = 0.05)
    assert set(kept.data_vars) == set(run.data_vars)
    for name in ("X", "X_hat", "u", "sigma", "y_meas", "reference", "rotor_speed"):
        assert kept[name].dims[-2:] == run[name].dims
    # The kept trajectory is the sweep's: same metrics as results.zarr.
    np.testing.assert_allclose(
        one["ise_position"],
        results["ise_position"].isel(
            {"observer.theta": 1, "initial_error.magnitude": 0, "seed": 0}
        ),
        rtol=1e-11,
    )
    for source, ds in (("run", run), ("kept", one)):
        paths = quadjax.plot_paper_figures(ds, tmp_path / source)
        paths.append(quadjax.plot_trajectory_summary(ds, tmp_path / source / "summary.png"))
        assert len(paths) == 9 and all(p.stat().st_size > 10_000 for p in paths)
    with pytest.raises(ValueError, match="several trajectories"):
        quadjax.plot_paper_figures(kept, tmp_path / "all")


def test_results_of_an_older_version_are_refused(swept, tmp_path):
    out, results = swept
    old = results.copy()
    old.attrs.pop("format")
    old.attrs["versions"] = json.dumps({"quadjax": "0.0.9"})
    old.to_zarr(tmp_path / "old" / "results.zarr", zarr_format=2, consolidated=True)
    with pytest.raises(
        quadjax.ResultsError, match=r"written by quadjax 0.0.9 \(results format 1\)"
    ):
        quadjax.open_results(tmp_path / "old")
    with pytest.raises(quadjax.ResultsError, match="holds no quadjax results"):
        quadjax.open_results(tmp_path)
