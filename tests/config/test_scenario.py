"""Scenario files: defaults, the shipped paper scenario, and bad input."""

import math
import subprocess
import sys

import numpy as np
import pytest

import quadjax
from quadjax.config.files import ConfigError, shipped_config
from quadjax.config.scenario import load_scenario


def test_defaults_are_the_papers_section_6(paper):
    p = paper.plant
    assert (p.g, p.m, p.d, p.Ix, p.Iy, p.Iz) == (9.81, 0.56, 0.21, 0.0142, 0.0142, 2 * 0.0142)
    assert paper.controller.k_xi == paper.controller.k_psi == 10
    lambda_xi, lambda_psi = paper.controller.surface_coefficients()
    assert lambda_xi == [8.0, 12.0, 6.0] and lambda_psi == 2.0
    assert paper.observer.theta == 2
    assert paper.reference.position == [2, 2, 3] and paper.reference.yaw == math.pi / 4
    assert paper.initial.X0 == [0] * 12
    assert paper.initial.X_hat0 == [0.2] * 6 + [0.1, 0.1, 0.4, 0.2, 0.2, 0.5]
    assert paper.sensor.noise_std == 0.2
    # The model believes in the plant unless told otherwise.
    assert paper.model_values() == paper.plant.model_dump()


def test_shipped_paper_file_matches_defaults(paper):
    shipped = load_scenario(shipped_config("paper.yaml"))
    assert shipped.sim.t_final == 15.0 and shipped.metrics.transient == 10.0
    same = shipped.model_dump()
    defaults = paper.model_dump()
    for key in ("sim", "metrics"):
        same.pop(key), defaults.pop(key)
    assert same == defaults


def test_model_mismatch_is_expressible():
    cfg = load_scenario(None, ["model.m=0.6", "plant.Ix=0.015"])
    scenario = cfg.params()
    assert float(scenario.plant.m) == 0.56 and float(scenario.model.m) == 0.6
    assert float(scenario.model.Ix) == 0.015  # unspecified model keys follow the plant


def test_gains_as_lambda_coefficients():
    cfg = load_scenario(None, ["controller.lambda_xi=[6, 11, 6]", "controller.lambda_psi=3"])
    np.testing.assert_allclose(cfg.params().controller.lambda_xi, [6, 11, 6])


BAD_INPUTS = [
    ("observer.thetaa: 2\n", "observer.thetaa: unknown key; did you mean 'observer.theta'?"),
    ("plant: {mass: 1}\n", "plant.mass: unknown key; did you mean 'plant.m'?"),
    ("observer: {theta: fast}\n", "observer.theta: input should be a valid number"),
    ("observer: {theta: -1}\n", "observer.theta: input should be greater than 0"),
    ("controller: {k_xi: 0}\n", "controller.k_xi: input should be greater than 0"),
    ("sensor: {noise_std: .nan}\n", "sensor.noise_std: input should be a finite number"),
    ("plant: {m: .inf}\n", "plant.m: input should be a finite number"),
    (
        "controller: {lambda_xi: [2, 1, 1]}\n",
        "controller.lambda_xi: p^3 + 1.0 p^2 + 1.0 p + 2.0 is not Hurwitz",
    ),
    ("controller: {poles_xi: [-1, 2, -1]}\n", "controller.poles_xi: poles must be negative"),
    (
        "controller: {poles_xi: [-1, -1]}\n",
        "controller.poles_xi: list should have at least 3 items",
    ),
    ("sim: {dt: 0.003}\n", "sim.dt: dt = 0.003 must divide the sensor period"),
    ("sim: {t_final: 0}\n", "sim.t_final: input should be greater than 0"),
    ("sim: {t_final: -3}\n", "sim.t_final: input should be greater than 0"),
    ("sim: {t_final: 2.005, dt: 0.01}\n", "sim.t_final: t_final = 2.005 must be a whole number"),
    (
        "controller: {switching: smooth}\n",
        "controller.switching: input should be 'sign', 'tanh' or 'sat'",
    ),
    ("sim: {solver: rk4, rtol: 1e-6, atol: 1e-8}\n", "sim.solver: rk4 has no error estimate"),
    ("initial: {X0: [0, 0]}\n", "initial.X0: list should have at least 12 items"),
    ("seed: 1.5\n", "seed: input should be a valid integer"),
    ("- just\n- a list\n", "the file must hold a mapping"),
    ("observer: {theta: [1, 2\n", "YAML syntax error at line 2, column 1"),
    # a key given twice, at any depth, or as a dotted key beside its section
    ("observer: {theta: 2}\nsensor: {noise_std: 0}\nobserver: {theta: 3}\n",
     "observer: given twice (lines 1 and 3); keep one"),
    ("observer:\n  theta: 2\n  theta: 4\n", "observer.theta: given twice (lines 2 and 3)"),
    ("reference: {position: [1, 2, 3], position: [0, 0, 1]}\n",
     "reference.position: given twice (line 1)"),
    ("observer.theta: 4\nobserver: {theta: 2}\n",
     "observer.theta: given twice (as a dotted key and inside its section); keep one"),
    ("observer: {theta: 2}\nobserver.theta: 4\n", "observer.theta: given twice (as a dotted"),
    # a study or tuning file given where a scenario is expected
    ("axes: {observer.theta: [1]}\nn_seeds: 2\n",
     "a study file, not a scenario (it has axes, n_seeds): quadjax sweep it"),
    ("free: {observer.theta: [1, 4]}\n", "a tuning file, not a scenario (it has free): quadjax tune"),
]  # fmt: skip


@pytest.mark.parametrize("text, message", BAD_INPUTS)
def test_bad_input_names_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    text_of_error = str(info.value)
    assert text_of_error.startswith(f"{path}: ")
    assert message in text_of_error, text_of_error
    assert "\n" not in text_of_error


def test_missing_file():
    with pytest.raises(ConfigError, match="no-such.yaml: no such file"):
        load_scenario("no-such.yaml")


def test_a_folder_is_not_a_file(tmp_path):
    (tmp_path / "study.yaml").write_text("name: s\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path)
    assert str(info.value) == (
        f"{tmp_path}: is a folder, not a YAML file; a sweep's results folder holds its study.yaml"
    )


def test_bad_override():
    with pytest.raises(ConfigError, match=r"observer\.theta: input should be greater than 0"):
        load_scenario(None, ["observer.theta=-2"])
    with pytest.raises(ConfigError, match="expected dotted.key=value"):
        load_scenario(None, ["observer.theta"])


@pytest.mark.parametrize("text", ["observer: {theta: -1}\n", "nope: 1\n", "a: [\n"])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    proc = subprocess.run(
        [sys.executable, "-m", "quadjax", "run", str(path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"quadjax: error: {path}: "), proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_version():
    assert quadjax.__version__


@pytest.mark.parametrize(
    "text, warning",
    [
        ("plant: {drag: 0.1}\n",
         "plant.drag: 0.1 is not read with plant.aerodynamics: none (only with linear)"),
        ("plant: {omega_max: 900}\n", "plant.omega_max: 900.0 is not read with plant.actuators: "
         "ideal (only with limited or lagged)"),
        ("plant: {actuators: limited, motor_tau: 0.05}\n",
         "plant.motor_tau: 0.05 is not read with plant.actuators: limited (only with lagged)"),
        ("observer: {kind: ekf, S0: 2}\n",
         "observer.S0: 2.0 is not read with observer.kind: ekf (only with riccati)"),
        ("controller: {switching: sign, k0: 5}\n",
         "controller.k0: 5.0 is not read with controller.switching: sign (only with tanh or sat)"),
    ],
)  # fmt: skip
def test_a_setting_the_design_does_not_read_gets_one_warning(tmp_path, text, warning):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.warns(quadjax.ConfigWarning) as caught:
        load_scenario(path)
    assert [str(w.message) for w in caught] == [f"{path}: {warning}"]


def test_settings_the_design_reads_or_left_at_their_default_warn_of_nothing(tmp_path, recwarn):
    path = tmp_path / "s.yaml"
    path.write_text("plant: {aerodynamics: linear, drag: 0.1, actuators: lagged, omega_max: 900,"
                    " motor_tau: 0.01}\nobserver: {kind: ekf, theta: 2.0}\n")  # fmt: skip
    load_scenario(path)  # theta 2.0 is the default: nothing is said about it
    load_scenario(shipped_config("paper.yaml"))
    assert [w for w in recwarn if issubclass(w.category, quadjax.ConfigWarning)] == []


def test_the_command_line_prints_the_warning_as_one_line(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("plant: {drag: 0.1}\n")
    proc = subprocess.run([sys.executable, "-m", "quadjax", "validate", str(path)],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0
    assert proc.stderr.strip().splitlines() == [
        f"quadjax: warning: {path}: plant.drag: 0.1 is not read with plant.aerodynamics: none "
        "(only with linear)"
    ]
