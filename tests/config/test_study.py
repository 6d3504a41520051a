"""Study files: axes, grid expansion and every bad-input case."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import quadjax
from quadjax.config.files import ConfigError, shipped_config
from quadjax.config.study import load_study


def write(tmp_path, text, name="study.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_issue_example_expands_to_product_grid(tmp_path):
    path = write(
        tmp_path,
        """
        name: theta-k
        base: paper.yaml
        axes:
          observer.theta: [1, 2, 8]
          controller.k_xi: {linspace: [10, 20, 2]}
        n_seeds: 16
        seed: 0
        """,
    )
    study = load_study(path)
    assert study.shape == (3, 2) and study.n_trajectories == 96
    assert [d.name for d in study.dimensions] == ["observer.theta", "controller.k_xi"]
    points = [(s.observer.theta, s.controller.k_xi) for s in study.scenarios]
    assert points == [(1, 10), (1, 20), (2, 10), (2, 20), (8, 10), (8, 20)]
    assert all(s.sim.t_final == 15.0 for s in study.scenarios)  # from the shipped paper.yaml


def test_axis_forms_links_and_design(tmp_path):
    path = write(
        tmp_path,
        """
        name: forms
        scenario: {sim.t_final: 2, metrics.transient: 1}
        axes:
          sensor.noise_std: {logspace: [0.01, 1, 3]}
          plant.m: {uniform: [0.4, 0.7], n: 4}
          model.m: [0.5, 0.55, 0.6, 0.65]
          controller.k0: {loguniform: [1, 100], n: 2}
          controller.poles_xi: [-1, -3]
        link: [[plant.m, model.m]]
        design: {method: sobol, n: 4, ranges: {plant.Ix: [0.01, 0.02], plant.Iy: [0.01, 0.02]}}
        """,
    )
    study = load_study(path)
    assert [d.name for d in study.dimensions] == [
        "sensor.noise_std", "plant.m", "controller.k0", "controller.poles_xi", "design",
    ]  # fmt: skip
    np.testing.assert_allclose(study.dimensions[0].values["sensor.noise_std"], [0.01, 0.1, 1])
    masses = study.dimensions[1].values["plant.m"]
    assert np.all(np.diff(masses) > 0) and np.all((0.4 <= masses) & (masses <= 0.7))
    assert study.shape == (3, 4, 2, 2, 4)
    # Linked axes move together (zipped): point (0, j, 0, 0, 0) has the j-th value of both.
    per_mass = int(np.prod(study.shape[2:]))
    for j in range(4):
        point = study.scenarios[j * per_mass]
        assert (point.plant.m, point.model.m) == (masses[j], [0.5, 0.55, 0.6, 0.65][j])
    first = study.scenarios[0]
    assert first.controller.poles_xi == [-1, -1, -1]  # a number is a triple pole
    design = study.dimensions[4].values
    assert len(set(design["plant.Ix"])) == 4 and all(0.01 <= v <= 0.02 for v in design["plant.Iy"])
    # Drawn values depend only on the study seed.
    assert np.array_equal(load_study(path).dimensions[1].values["plant.m"], masses)


def test_overrides_and_hash(tmp_path):
    path = write(tmp_path, "name: h\naxes: {observer.theta: [1, 2]}\nn_seeds: 3\n")
    base = load_study(path)
    changed = load_study(path, ["n_seeds=4", "sensor.noise_std=0.1", "axes.observer.theta=[1, 3]"])
    assert changed.config.n_seeds == 4
    assert changed.scenarios[0].sensor.noise_std == 0.1
    assert [s.observer.theta for s in changed.scenarios] == [1, 3]
    assert base.digest() == load_study(path).digest() != changed.digest()


def test_shipped_studies_validate():
    expected = {
        "paper_seeds.yaml": 1000,
        "separation_region.yaml": 5 * 4 * 64,
        "gains_k_poles.yaml": 5 * 4 * 32,
        "robustness_mismatch.yaml": 4 * 3 * 4 * 16,
    }
    for name, n in expected.items():
        assert load_study(shipped_config(name)).n_trajectories == n


BAD_STUDIES = [
    ("name: b\naxis: {observer.theta: [1]}\n", "axis: unknown key; did you mean 'axes'?"),
    (
        "name: b\naxes: {observer.thetaa: [1]}\n",
        "axes.observer.thetaa: not a scenario key; did you mean 'observer.theta'?",
    ),
    ("name: b\naxes: {observer.theta: []}\n", "axes.observer.theta: empty axis"),
    ("name: b\naxes: {observer.theta: {linspace: [1, 2, 0]}}\n", "axes.observer.theta: empty axis"),
    (
        "name: b\naxes: {observer.theta: [1, fast]}\n",
        "axes.observer.theta: expected a list of numbers",
    ),
    (
        "name: b\naxes: {observer.theta: {range: [1, 2]}}\n",
        "axes.observer.theta: expected a list of numbers",
    ),
    (
        "name: b\naxes: {controller.k_xi: [10, -1]}\n",
        "axes.controller.k_xi: input should be greater than 0",
    ),
    (
        "name: b\naxes: {observer.theta: [0, 1]}\n",
        "axes.observer.theta: input should be greater than 0",
    ),
    (
        "name: b\nscenario: {controller.lambda_xi: [2, 1, 1]}\n",
        "scenario.controller.lambda_xi: p^3 + 1.0 p^2 + 1.0 p + 2.0 is not Hurwitz",
    ),
    (
        "name: b\naxes: {controller.poles_xi: [-1, 0.5]}\n",
        "axes.controller.poles_xi: poles must be negative",
    ),
    (
        "name: b\nscenario: {sim.dt: 0.003}\n",
        "scenario.sim.dt: dt = 0.003 must divide the sensor period",
    ),
    (
        "name: b\naxes: {sim.dt: [0.01, 0.005]}\n",
        "axes.sim.dt: cannot be swept: it changes the compiled program",
    ),
    ("name: b\nn_seeds: 0\n", "n_seeds: input should be greater than or equal to 1"),
    ("name: b\nn_seeds: many\n", "n_seeds: input should be a valid integer"),
    (
        "name: b\naxes: {plant.m: [0.5, 0.6], model.m: [0.5]}\nlink: [[plant.m, model.m]]\n",
        "link: linked axes ['plant.m', 'model.m'] have different lengths",
    ),
    (
        "name: b\naxes: {plant.m: [0.5]}\nlink: [[plant.m, model.m]]\n",
        "link: model.m is linked but is not an axis",
    ),
    ("name: b\nmetrics: [iae, peak_tilt]\n", "metrics: unknown metric 'iae'"),
    ("name: b\nbase: nowhere.yaml\n", "base: no such scenario file 'nowhere.yaml'"),
    (
        "name: b\naxes: {sensor.noise_std: [.nan]}\n",
        "axes.sensor.noise_std: values must be finite numbers",
    ),
    (
        "name: b\naxes: {sensor.noise_std: {logspace: [0, 1, 3]}}\n",
        "axes.sensor.noise_std.logspace: start and stop must be positive",
    ),
    # a key given twice: in the file, in a variant, or dotted beside its section
    ("name: b\nn_seeds: 2\nn_seeds: 3\n", "n_seeds: given twice (lines 2 and 3)"),
    ("name: b\nvariants:\n  - {name: a, observer.kind: ekf, name: c}\n",
     "variants[0].name: given twice (line 3)"),
    ("name: b\nvariants:\n  - {observer.theta: 3, observer: {theta: 4}}\n",
     "variants[0].observer.theta: given twice (as a dotted key and inside its section)"),
    ("name: b\nscenario: {observer.theta: 3, observer: {theta: 4}}\n",
     "scenario.observer.theta: given twice (as a dotted key and inside its section)"),
    # in the user's words: no union members, model classes or pydantic types
    ("name: b\npilot: 3\n", "pilot: expected a mapping of keys (got 3)"),
    ("name: b\ninitial_error: {magnitude: big}\n",
     "initial_error.magnitude: expected a number or {uniform: ...} (got 'big')"),
    ("name: b\ninitial_error: {magnitude: {uniform: 3}}\n",
     "initial_error.magnitude.uniform: input should be a valid list (got 3)"),
    ("name: b\ninitial_error: {magnitude: -1}\n",
     "initial_error.magnitude: input should be greater than or equal to 0 (got -1)"),
]  # fmt: skip


@pytest.mark.parametrize("text, message", BAD_STUDIES)
def test_bad_study_names_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_study(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("command", ["validate", "sweep"])
def test_cli_bad_study_exits_2(tmp_path, command):
    path = write(tmp_path, "name: b\naxes: {controller.k_xi: [10, -1]}\n")
    out = tmp_path / "out"
    args = [sys.executable, "-m", "quadjax", command, str(path)]
    if command == "sweep":
        args += ["--out", str(out)]
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"quadjax: error: {path}: axes.controller.k_xi: input should be greater than 0 (got -1.0)"
    )
    assert not out.exists()


def test_what_no_variant_reads_is_warned_and_what_some_ignore_is_named(tmp_path):
    """A setting or axis that no variant's design reads warns (one line each); an axis that only
    some variants ignore is a comparison of designs: legal, and named by validate and the report."""
    path = tmp_path / "s.yaml"
    path.write_text(
        "name: s\nscenario: {plant.drag: 0.2}\n"
        "axes: {plant.motor_tau: [0.01, 0.02], observer.theta: [1, 2]}\n"
    )
    with pytest.warns(quadjax.ConfigWarning) as caught:
        load_study(path)
    assert [str(w.message) for w in caught] == [
        f"{path}: plant.drag: 0.2 is not read with plant.aerodynamics: none (only with linear)",
        f"{path}: axes.plant.motor_tau: not read with plant.actuators: ideal (only with lagged): "
        "the axis changes nothing",
    ]
    shipped = load_study(shipped_config("actuators.yaml"))
    assert shipped.unread_axes() == {
        "ideal": ["plant.motor_tau", "plant.omega_max"],
        "limited": ["plant.motor_tau"],
        "lagged": [],
    }
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "validate", str(shipped_config("compare_observers.yaml"))],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0 and proc.stderr == ""
    assert "  variant ekf does not read the axes observer.theta" in proc.stdout.splitlines()
