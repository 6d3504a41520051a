"""The bounded map: any unconstrained vector gives admissible gains within their bounds."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadjax import ConfigError, Scenario
from quadjax.model.controller import is_hurwitz_cubic, lambdas_from_poles
from quadjax.tuning.gains import GainMap, parse_free, tunable_keys

FREE = {
    "observer.theta": [0.5, 8.0],
    "controller.k_xi": [1.0, 100.0],
    "controller.k_psi": [1.0, 100.0],
    "controller.poles_xi": [-8.0, -0.25],
    "controller.pole_psi": [-8.0, -0.25],
}
GAINS = GainMap(parse_free(FREE, "<test>"))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=7, max_size=7))
def test_any_vector_gives_admissible_gains_within_bounds(z):
    values = {k: np.asarray(v) for k, v in GAINS.values(jnp.asarray(z)).items()}
    for key, (low, high) in FREE.items():
        assert np.all(values[key] >= low) and np.all(values[key] <= high), (key, values[key])
    for key in ("observer.theta", "controller.k_xi", "controller.k_psi"):
        assert np.all(values[key] > 0)
    lambda_xi, lambda_psi = lambdas_from_poles(
        values["controller.poles_xi"], values["controller.pole_psi"][0]
    )
    assert is_hurwitz_cubic(lambda_xi) and float(lambda_psi) > 0


def test_coordinates_invert_the_map_inside_the_bounds():
    values = {
        "observer.theta": 3.0, "controller.k_xi": 25.0, "controller.k_psi": 1.5,
        "controller.poles_xi": [-1.0, -2.5, -7.0], "controller.pole_psi": -0.3,
    }  # fmt: skip
    back = GAINS.values(jnp.asarray(GAINS.coordinates(values)))
    for key, value in values.items():
        np.testing.assert_allclose(
            np.asarray(back[key]), np.broadcast_to(value, back[key].shape), rtol=1e-12
        )


def test_applied_gains_equal_the_scenario_with_those_keys():
    """GainMap.apply on the parameter PyTree == Scenario.replace(...).params() (the schema's path)."""
    scenario = Scenario()
    z = jnp.asarray([0.3, -1.2, 2.0, 0.1, -0.4, 1.7, -2.2])
    applied = GAINS.apply(scenario.params(), z)
    expected = scenario.replace(GAINS.scenario_changes(z)).params()
    for got, want in zip(
        (applied.observer.theta, applied.controller.k_xi, applied.controller.k_psi,
         applied.controller.lambda_xi, applied.controller.lambda_psi),
        (expected.observer.theta, expected.controller.k_xi, expected.controller.k_psi,
         expected.controller.lambda_xi, expected.controller.lambda_psi),
    ):  # fmt: skip
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12)


@pytest.mark.parametrize(
    "free, message",
    [
        (
            {"controller.lambda_xi": [1, 2]},
            "free.controller.lambda_xi: not a tunable gain (tune the poles instead)",
        ),
        ({"plant.m": [0.1, 1]}, "free.plant.m: not a tunable gain"),
        ({"observer.theta": [4, 1]}, "free.observer.theta: expected [low, high] with low < high"),
        ({"observer.theta": [-1, 1]}, "free.observer.theta: this gain is positive"),
        ({"controller.poles_xi": [-2, 1]}, "free.controller.poles_xi: poles must be negative"),
        ({}, "free: name at least one gain"),
    ],
)
def test_bad_free_sections_are_one_line_errors(free, message):
    with pytest.raises(ConfigError, match=None) as info:
        parse_free(free, "t.yaml")
    assert str(info.value).startswith(f"t.yaml: {message}")
    assert "\n" not in str(info.value)


def test_tunable_keys_are_the_positive_gains_and_the_poles():
    assert set(tunable_keys()) == {
        "observer.theta", "observer.S0", "controller.k_xi", "controller.k_psi", "controller.k0",
        "controller.poles_xi", "controller.pole_psi",
        "observer.ekf_accel_noise", "observer.ekf_angular_accel_noise",
        "observer.ekf_measurement_noise", "observer.ekf_initial_std",
        "controller.k2_xi", "controller.k2_psi",
        "controller.pole_integral_xi", "controller.pole_integral_psi",
    }  # fmt: skip


def test_gains_within_one_percent_of_a_bound_are_flagged_in_their_own_units():
    gains = GainMap(parse_free({"controller.k_xi": [1, 100], "controller.poles_xi": [-8, -0.25]},
                               "<t>"))  # fmt: skip
    flagged = gains.at_bounds(
        {"controller.k_xi": 99.0, "controller.poles_xi": [-7.93, -4, -0.2524]}
    )
    assert flagged == [
        "controller.k_xi = 99 is at its upper bound 100",
        "controller.poles_xi[0] = -7.93 is at its lower bound -8",
        "controller.poles_xi[2] = -0.2524 is at its upper bound -0.25",
    ]
    # 1 % of the bound's own value: 98.9 is 1.1 away from 100, 1.009 is 0.9 % above 1
    assert (
        gains.at_bounds({"controller.k_xi": 98.9, "controller.poles_xi": [-7.9, -4, -0.26]}) == []
    )
    assert gains.at_bounds({"controller.k_xi": 1.009, "controller.poles_xi": [-2, -2, -2]}) == [
        "controller.k_xi = 1.009 is at its lower bound 1"
    ]
