"""Tuning files: defaults, --set overrides, and one-line errors naming the file and the key."""

import subprocess
import sys

import pytest

from quadjax import ConfigError
from quadjax.tuning.config import load_tuning

GOOD = """\
name: t
base: paper.yaml
scenario: {sim.t_final: 2.0, metrics.transient: 1.0}
free:
  observer.theta: [0.5, 8]
  controller.poles_xi: [-8, -0.25]
objective: {cost: ise_position, weights: {ise_yaw: 1.0}, risk: {cvar: 0.1}}
train: {n_seeds: 16}
"""


def write(tmp_path, text, name="t.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_tuning_file_loads_with_its_defaults(tmp_path):
    tuning = load_tuning(write(tmp_path, GOOD))
    config = tuning.config
    assert config.objective.risk_measure == ("cvar", 0.1)
    assert (config.train.n_seeds, config.validation.n_seeds, config.test.n_seeds) == (16, 512, 1024)
    assert config.method == "adam" and config.gradient == "reverse"
    assert tuning.scenario.sim.t_final == 2.0
    assert tuning.gains.labels == [
        "observer.theta",
        *(f"controller.poles_xi[{i}]" for i in range(3)),
    ]
    assert config.trajectory_budget == 200 * 16


def test_set_overrides_tuning_keys_bounds_and_scenario_keys(tmp_path):
    tuning = load_tuning(
        write(tmp_path, GOOD),
        ["steps=20", "train.n_seeds=256", "free.observer.theta=[1, 4]", "sensor.noise_std=0.1"],
    )
    assert tuning.config.steps == 20 and tuning.config.train.n_seeds == 256
    assert tuning.config.free["observer.theta"] == [1.0, 4.0]
    assert tuning.scenario.sensor.noise_std == 0.1


def test_start_values_replace_the_scenario_values(tmp_path):
    tuning = load_tuning(
        write(tmp_path, GOOD + "start: {observer.theta: 3.0, controller.poles_xi: -1}\n")
    )
    assert float(tuning.start_values()["observer.theta"][0]) == 3.0
    assert tuning.start_values()["controller.poles_xi"].tolist() == [-1.0, -1.0, -1.0]
    assert float(tuning.paper_values()["observer.theta"][0]) == 2.0


@pytest.mark.parametrize(
    "extra, message",
    [
        ("stepz: 3\n", "stepz: unknown key"),
        ("steps: -1\n", "steps: input should be greater than or equal to 0"),
        ("optimizer: {name: adamz}\n", "optimizer.name: 'adamz' is not an optax optimiser"),
        (
            "optimizer: {name: adam, options: {beta: 1}}\n",
            "optimizer.options: optax.adam takes no option 'beta'",
        ),
        ("method: cmaes\nbaseline: cmaes\n", "baseline: the baseline must differ"),
        ("start: {controller.k_xi: 3}\n", "start: controller.k_xi is not a free gain"),
        (
            "start: {observer.theta: 9}\n",
            "start.observer.theta: the starting value [9.0] is outside",
        ),
        ("gradient: sideways\n", "gradient: input should be 'forward' or 'reverse'"),
        (
            "validation: {every: 0}\n",
            "validation.every: input should be greater than or equal to 1",
        ),
        # a tuning with nothing to do
        ("steps: 0\n", "steps: 0 optimiser steps: nothing to tune (give steps >= 1)"),
        ("method: cmaes\nsteps: 0\n", "budget: CMA-ES has no training trajectories to spend"),
        ("method: cmaes\nbudget: 10\n", "budget: 10 training trajectories buy no CMA-ES "
         "generation (one costs 8 candidates x 16 seeds = 128)"),
        # the risk measure, in the user's words whatever the union behind it
        ("objective: {risk: {cvar: 1.5}}\n", "objective.risk.cvar: must be in (0, 1] (got 1.5)"),
        ("objective: {risk: {cvar: 0}}\n", "objective.risk.cvar: must be in (0, 1] (got 0)"),
        ("objective: {risk: {quantile: 1}}\n", "objective.risk.quantile: must be in (0, 1)"),
        ("objective: {risk: {var: 0.1}}\n", "objective.risk: expected 'mean', {cvar: ...} "
         "or {quantile: ...} (got a mapping with var)"),
        ("objective: {risk: median}\n", "objective.risk: expected 'mean', {cvar: ...} "
         "or {quantile: ...} (got 'median')"),
    ],
)  # fmt: skip
def test_bad_tuning_keys_are_one_line_errors(tmp_path, extra, message):
    text = GOOD
    for key in ("objective:", "train:"):
        if extra.startswith(key.rstrip(":")):
            text = "\n".join(line for line in text.splitlines() if not line.startswith(key)) + "\n"
    with pytest.raises(ConfigError) as info:
        load_tuning(write(tmp_path, text + extra))
    assert str(info.value).startswith(f"{tmp_path / 't.yaml'}: {message}"), str(info.value)
    assert "\n" not in str(info.value)


def test_a_bad_inline_scenario_key_names_the_tuning_file(tmp_path):
    with pytest.raises(
        ConfigError, match=r"t.yaml: scenario.sim.t_final: input should be greater than 0"
    ):
        load_tuning(write(tmp_path, GOOD.replace("sim.t_final: 2.0,", "sim.t_final: -2.0,")))


def test_the_command_line_answers_bad_input_with_one_line_and_status_2(tmp_path):
    path = write(tmp_path, GOOD + "risk: mean\n")
    result = subprocess.run(
        [sys.executable, "-m", "quadjax", "tune", str(path)], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"quadjax: error: {path}: risk: unknown key"
    check = subprocess.run(
        [sys.executable, "-m", "quadjax", "validate", str(write(tmp_path, GOOD, "ok.yaml"))],
        capture_output=True, text=True,
    )  # fmt: skip
    assert check.returncode == 0 and "ok: tuning 't', 4 free values" in check.stdout


def test_tuned_gains_beyond_the_steps_stability_limit_are_flagged(tmp_path):
    """k_xi k0 dt = 120 x 10 x 2.5 ms = 3 leaves RK4's stability interval (2.785, margin 0.9):
    the tuned loop's cost may rest on the discretisation; 60 (1.5) is within it."""
    from types import SimpleNamespace

    from quadjax.tuning.report import step_warnings

    tuning = load_tuning(
        write(tmp_path, GOOD.replace("free:\n", "free:\n  controller.k_xi: [1, 200]\n"))
    )
    values = tuning.start_values()

    def run(k_xi):
        return SimpleNamespace(best_z=tuning.gains.coordinates({**values, "controller.k_xi": k_xi}))

    (line,) = step_warnings(tuning, {"adam": run(120.0), "cmaes": run(60.0)})
    assert line == ("tuned (adam) at its 2.5 ms step: position surfaces (k_xi k0): h|lambda| = 3 "
                    "> 0.9 x RK4's stability limit 2.79")  # fmt: skip
