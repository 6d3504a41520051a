"""The state-feedback twin (controller.state_feedback_twin): a separate state-feedback run of the
same draws, inside the output-feedback solve, and the metrics of the pair."""

import equinox as eqx
import jax
import numpy as np
import pytest
import xarray as xr

import quadjax
from quadjax.config.files import ConfigError, ResultsError
from quadjax.config.scenario import Scenario
from quadjax.config.study import load_study
from quadjax.simulation.loop import simulate_batch_jit
from quadjax.simulation.metrics import TWIN_FLAGS, TWIN_METRICS, TWIN_PREFIX

# Everything a twin must share with its trajectory: noise, gusts through drag, lagged motors, an
# integral surface (the sliding law's own states integrate the tracked output).
SCENARIO = {
    "sim": {"t_final": 1.5},
    "metrics": {"transient": 1.0},
    "plant": {"actuators": "lagged", "aerodynamics": "linear", "drag": 0.1},
    "disturbance": {"gust_intensity": 1.0, "force_x": 0.2},
    "controller": {"kind": "integral"},
}


def scenario(**controller):
    return Scenario.model_validate(
        {**SCENARIO, "controller": {**SCENARIO["controller"], **controller}}
    )


@pytest.fixture(scope="module")
def batch():
    """Three trajectories of distinct noise and initial states; the third starts with an
    estimate so far off that output feedback diverges while its twin does not."""
    params = scenario().params()
    rng = np.random.default_rng(4)
    offsets = 0.3 * rng.standard_normal((3, 12)) * np.r_[np.ones(6), np.zeros(6)]
    X0 = np.asarray(params.X0) + offsets  # position and velocity offsets
    X_hat0 = X0 + np.asarray(params.X_hat0 - params.X0)
    X_hat0[2, 6:8] += 1.2  # the estimate's roll and pitch far off: output feedback tips over
    stacked = jax.tree.map(lambda leaf: np.stack([leaf] * 3), params)
    stacked = eqx.tree_at(lambda p: (p.X0, p.X_hat0), stacked, (X0, X_hat0))
    keys = jax.random.split(jax.random.key(11), 3)
    return stacked, keys


@pytest.fixture(scope="module")
def runs(batch):
    params, keys = batch
    paired = simulate_batch_jit(params, keys, scenario(state_feedback_twin=True).spec(True))
    state = simulate_batch_jit(params, keys, scenario(feedback="state").spec())
    output = simulate_batch_jit(params, keys, scenario().spec())
    return jax.device_get((paired, state, output))


def test_the_twin_is_a_separate_state_feedback_run_of_the_same_draws(runs):
    paired, state, _ = runs
    assert not paired.metrics["twin_diverged"].any()
    for name in (*TWIN_METRICS, *TWIN_FLAGS):
        np.testing.assert_allclose(
            paired.metrics[TWIN_PREFIX + name], state.metrics[name], rtol=1e-12, atol=1e-12,
            err_msg=name,
        )  # fmt: skip
    twin, alone = paired.final_state.twin, state.final_state
    for a, b in ((twin.X, alone.X), (twin.thrust, alone.thrust), (twin.rotors, alone.rotors),
                 (twin.controller, alone.controller)):  # fmt: skip
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert twin.observer is None  # the twin integrates no observer


def test_the_output_feedback_trajectory_is_the_run_without_a_twin(runs):
    paired, _, output = runs
    assert output.metrics["diverged"].tolist() == [False, False, True]
    for name, values in output.metrics.items():
        np.testing.assert_allclose(paired.metrics[name], values, rtol=1e-12, atol=1e-12,
                                   err_msg=name)  # fmt: skip
    np.testing.assert_allclose(paired.final_state.output.X, output.final_state.X, rtol=1e-12)


def test_the_pair_metrics_follow_from_the_two_trajectories(runs):
    paired, _, _ = runs
    X, X_twin = paired.trajectory["X"], paired.trajectory["X_twin"]
    alive = ~paired.metrics["diverged"]
    for i in np.flatnonzero(alive):
        position = np.linalg.norm(X[i, :, 0:3] - X_twin[i, :, 0:3], axis=-1).max()
        angles = (X[i, :, 6:9] - X_twin[i, :, 6:9] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(
            paired.metrics["recovery_position_error"][i], position, rtol=1e-12
        )
        np.testing.assert_allclose(
            paired.metrics["recovery_attitude_error"][i], np.linalg.norm(angles, axis=-1).max(),
            rtol=1e-12,
        )  # fmt: skip
        ratio = paired.metrics["ise_position"][i] / paired.metrics["twin_ise_position"][i]
        np.testing.assert_allclose(paired.metrics["cost_ratio"][i], ratio, rtol=1e-12)
    # the twin starts where its trajectory starts; they part as the estimate errs
    np.testing.assert_array_equal(X[:, 0], X_twin[:, 0])
    assert (paired.metrics["recovery_position_error"][alive] > 0).all()
    for name in ("recovery_position_error", "recovery_attitude_error", "cost_ratio"):
        assert np.isnan(paired.metrics[name][~alive]).all()  # a diverged pair is flagged


def test_the_twin_succeeds_by_the_same_criterion_without_its_estimation_term():
    noise = xr.DataArray([0.0, 0.0, 0.2], dims="seed")
    ds = xr.Dataset({
        "noise_std": noise,
        "diverged": ("seed", [False, False, False]),
        "twin_diverged": ("seed", [False, True, False]),
        "twin_position_rms_window": ("seed", [0.04, 0.01, 0.14]),  # tol 0.05 + 0.5 sigma
        "twin_yaw_rms_window": ("seed", [0.01, 0.01, 0.01]),
        "twin_peak_tilt": ("seed", [0.1, 0.1, 0.1]),
    })  # fmt: skip
    assert quadjax.twin_success(ds).values.tolist() == [True, False, True]
    assert quadjax.twin_success(ds, position_tol=0.03).values.tolist() == [False, False, False]
    with pytest.raises(ResultsError, match="state_feedback_twin"):
        quadjax.twin_success(ds.drop_vars("twin_peak_tilt"))


def test_a_twin_of_state_feedback_or_per_variant_is_refused_in_one_line(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("controller: {feedback: state, state_feedback_twin: true}\n")
    with pytest.raises(ConfigError) as caught:
        quadjax.load_scenario(path)
    assert "controller.state_feedback_twin" in str(caught.value)
    assert "\n" not in str(caught.value)
    with pytest.raises(ConfigError, match=r"variants\[0\]\.controller\.state_feedback_twin"):
        load_study({"name": "v", "n_seeds": 1,
                    "variants": [{"controller.state_feedback_twin": True}, {}]})  # fmt: skip
