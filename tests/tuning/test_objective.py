"""The tuning objective: its cost terms, risk measures, and gradients against finite differences."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model.controller import Sign, Tanh
from quadjax.tuning.config import load_tuning
from quadjax.tuning.objective import (
    ADJOINTS,
    Cost,
    Stream,
    aggregate,
    evaluate,
    gradient_spec,
    kept,
    objective,
    seed_block,
    trajectory_cost,
    value_and_gradient,
)

# A short horizon with Euler steps keeps the compiled programs small; the gradient code is the
# same for every solver. The plants are drawn per seed (mass and inertia), their rotors limited
# close to the hover speed so that the priced saturation moves the cost.
SMALL = {
    "name": "small",
    "scenario": {"sim.t_final": 0.6, "metrics.transient": 0.3, "sim.solver": "euler",
                 "sim.dt": 0.01, "plant.actuators": "limited", "plant.omega_max": 720.0},
    "initial_error": {"magnitude": {"uniform": [0.0, 0.5]}},
    "randomize": {"plant.m": {"uniform": [0.9, 1.1], "relative": True},
                  "plant.Ix": {"normal": [1.0, 0.05], "bounds": [0.85, 1.15], "relative": True}},
    "free": {"observer.theta": [0.5, 8], "controller.k_xi": [1, 100],
             "controller.poles_xi": [-8, -0.25], "controller.pole_psi": [-8, -0.25]},
    "objective": {"weights": {"ise_yaw": 1.0, "control_effort": 1e-3, "saturation_excess": 10.0,
                              "ise_position_window": 1.0}},
}  # fmt: skip


def test_the_cost_adds_weighted_terms_and_the_divergence_penalty():
    metrics = {
        "ise_position_survived": np.array([2.0, 3.0]),
        "ise_yaw_survived": np.array([0.5, 1.0]),
        "control_effort_survived": np.array([10.0, 0.0]),
        "survival_time": np.array([10.0, 4.0]),  # the second diverged at 4 s of 10
    }
    cost = Cost(weights=(("control_effort", 0.1), ("ise_yaw", 2.0)), divergence_penalty=20.0)
    np.testing.assert_allclose(
        trajectory_cost(metrics, cost, 10.0), [2 + 1 + 1 + 0, 3 + 2 + 0 + 20 * 6]
    )


def test_risk_measures_against_numpy():
    costs = np.random.default_rng(0).lognormal(size=101)
    assert float(aggregate(jnp.asarray(costs), ("mean", None))) == pytest.approx(costs.mean())
    worst = np.sort(costs)[-11:]  # ceil(0.1 * 101) = 11
    assert float(aggregate(jnp.asarray(costs), ("cvar", 0.1))) == pytest.approx(worst.mean())
    assert float(aggregate(jnp.asarray(costs), ("quantile", 0.9))) == pytest.approx(
        np.quantile(costs, 0.9)
    )


def test_sign_and_sat_are_smoothed_for_the_gradient_only():
    tuning = load_tuning(
        {**SMALL, "scenario": {**SMALL["scenario"], "controller.switching": "sign"}}
    )
    spec = tuning.scenario.spec()
    assert isinstance(gradient_spec(spec).controller.switching, Tanh)
    assert isinstance(spec.controller.switching, Sign)
    tanh = load_tuning(SMALL).scenario.spec()
    assert gradient_spec(tanh) is tanh


@pytest.fixture(scope="module")
def problem():
    tuning = load_tuning(SMALL)
    stream = Stream.of(tuning.stream("train"))
    static = dict(gains=tuning.gains, spec=tuning.scenario.spec(), cost=Cost.of(
        tuning.config.objective, tuning.config.smoothing))  # fmt: skip
    z = jnp.asarray(tuning.gains.coordinates(tuning.start_values())) + jnp.asarray(
        [0.3, -0.2, 0.1, -0.15, 0.05, 0.2]
    )
    return stream, static, z, jnp.asarray(seed_block(0, 4))


@pytest.fixture(scope="module")
def central_differences(problem):
    """The objective's value at z and its central differences, one compiled program for both."""
    stream, static, z, seeds = problem
    h = 1e-5
    value = jax.jit(lambda z_: objective(z_, seeds, stream, **static)[0])
    grads = []
    for i in range(z.shape[0]):
        e = jnp.zeros_like(z).at[i].set(h)
        grads.append((value(z + e) - value(z - e)) / (2 * h))
    return float(value(z)), np.asarray(grads)


@pytest.mark.slow
@pytest.mark.xdist_group("objective-differences")  # one worker computes the differences once
@pytest.mark.parametrize("mode, bits", [("forward", 64), ("reverse", 64), ("reverse", 32)])
def test_the_gradient_matches_central_differences(problem, central_differences, mode, bits):
    """The program `quadjax tune` runs: kept, with its XLA options."""
    stream, static, z, seeds = problem
    expected_value, expected = central_differences
    gradient_program = kept(value_and_gradient, **static, mode=mode, adjoint=ADJOINTS[bits])
    got_value, gradient, out = gradient_program(z, seeds, stream)
    assert float(got_value) == pytest.approx(expected_value, rel=1e-12)
    assert not bool(np.any(out["diverged"]))
    # a 32-bit reverse pass rounds the cotangents to about 1e-7 at each stage, and decides
    # which rotors are at a limit from its 32-bit stage inputs: 1.3e-3 measured here (8.3e-6
    # on the paper's ideal vehicle, docs/tuning.md)
    rtol = 1e-5 if bits == 64 else 3e-3
    np.testing.assert_allclose(
        np.asarray(gradient), expected, rtol=rtol, atol=1e-8 * np.abs(expected).max()
    )
    assert np.all(expected != 0)  # every free value moves the cost
    assert np.ptp(np.asarray(out["drawn_plant_m"])) > 0  # four plants
    assert float(np.mean(out["saturation_excess_survived"])) > 0  # the priced term is active


def test_evaluation_equals_the_objective_per_trajectory(problem):
    """evaluate() of the configured controller (tanh here) gives the objective's costs."""
    stream, static, z, seeds = problem
    costs, _ = evaluate(jnp.broadcast_to(z, (4, z.shape[0])), seeds, stream, **static)
    value, _, _ = value_and_gradient(
        z, seeds, stream, **static, mode="forward", adjoint=ADJOINTS[64]
    )
    assert float(jnp.mean(costs)) == pytest.approx(float(value), rel=1e-12)


def test_a_diverging_trajectory_has_a_finite_cost_with_the_penalty(problem):
    stream, static, z, seeds = problem
    # Roll 86 degrees at t = 0: beyond the tilt limit, so every trajectory diverges at once.
    bad = eqx.tree_at(lambda s: s.params.X0, stream, stream.params.X0.at[6].set(1.5))
    costs, out = evaluate(jnp.broadcast_to(z, (4, z.shape[0])), seeds, bad, **static)
    assert bool(np.all(out["diverged"]))
    penalty = static["cost"].divergence_penalty * static["spec"].t_final
    assert np.all(np.isfinite(costs)) and np.all(np.asarray(costs) >= 0.9 * penalty)
