"""Actuators and drag of the true vehicle (plant.actuators, plant.aerodynamics), not the paper's.

The oracles are independent of the code under test: the rotor mixer written out in NumPy from
the paper's section 2, NumPy's linear solver for its inverse, and the closed forms of a
first-order lag and of a coast under linear drag.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import quadjax
from quadjax.model import plant as pl
from quadjax.model.plant import measured_output
from quadjax.simulation import loop as cl
from quadjax.simulation.spec import FieldArgs

from ..helpers import config, random_states

# Euler steps: a loop that only has to saturate compiles fastest.
SHORT = ("sim.t_final=2", "metrics.transient=1", "sim.solver=euler")


def numpy_mixer(p) -> np.ndarray:
    """Section 2: T = b sum w_i^2, tau_phi = d b (w2^2 - w4^2), tau_theta = d b (w3^2 - w1^2),
    tau_psi = kappa (w2^2 + w4^2 - w1^2 - w3^2)."""
    b, d, k = float(p.b), float(p.d), float(p.kappa)
    return np.array(
        [[b, b, b, b], [0, d * b, 0, -d * b], [-d * b, 0, d * b, 0], [-k, k, -k, k]]
    )  # fmt: skip


def limits(p):
    return float(p.omega_min) ** 2, float(p.omega_max) ** 2


def random_commands(seed: int, n: int) -> np.ndarray:
    """(4, n) commands, many beyond what rotors in [0, 1200] rad/s can produce."""
    rng = np.random.default_rng(seed)
    return np.stack(
        [rng.uniform(0, 25, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n),
         rng.uniform(-0.15, 0.15, n)]
    )  # fmt: skip


def test_mixer_round_trips_inside_the_limits():
    """Rotor speeds inside [omega_min, omega_max] -> u (NumPy) -> the code's commanded speeds
    are the same speeds, unclipped, and limited actuators deliver u itself."""
    p = config("plant.omega_min=150").params().plant
    rng = np.random.default_rng(0)
    omega = rng.uniform(float(p.omega_min), float(p.omega_max), size=(4, 200))  # batch trailing
    u = numpy_mixer(p) @ omega**2
    np.testing.assert_allclose(
        pl.inputs_from_rotor_speeds(jnp.asarray(omega), p), u, rtol=1e-13, atol=1e-14
    )
    omega_sq, saturated = pl.commanded_squared_speeds(jnp.asarray(u), p, p)
    np.testing.assert_allclose(omega_sq, omega**2, rtol=1e-11)
    assert not np.any(saturated)
    delivered = pl.LimitedActuators().delivered_inputs(jnp.asarray(u), None, p, p)
    np.testing.assert_allclose(delivered, u, rtol=1e-11, atol=1e-15)
    # The closed-form inverse of the mixer is NumPy's solve, for any u (feasible or not).
    u_any = random_commands(1, 200)
    np.testing.assert_allclose(
        pl.squared_speeds_from_inputs(jnp.asarray(u_any), p),
        np.linalg.solve(numpy_mixer(p), u_any),
        rtol=1e-10,
        atol=1e-6,
    )


def test_delivered_forces_are_those_of_the_clipped_rotors():
    """For random commands the body receives M_plant clip(M_model^-1 u), every rotor force in
    [b omega_min^2, b omega_max^2]; the flight computer allocates with the model's mixer."""
    cfg = config("plant.omega_min=100", "model.b=3.2e-6", "model.kappa=1.0e-7")
    plant, model = cfg.params().plant, cfg.params().model
    u = random_commands(2, 500)
    low, high = limits(plant)
    wanted = np.linalg.solve(numpy_mixer(model), u)
    expected = numpy_mixer(plant) @ np.clip(wanted, low, high)
    expected_saturated = np.any((wanted < low) | (wanted > high), axis=0)
    assert 50 < expected_saturated.sum() < 450  # both kinds of command are tested

    actuators = pl.LimitedActuators()
    delivered = np.asarray(actuators.delivered_inputs(jnp.asarray(u), None, plant, model))
    np.testing.assert_allclose(delivered, expected, rtol=1e-11, atol=1e-14)
    assert np.array_equal(actuators.saturated(jnp.asarray(u), plant, model), expected_saturated)
    # the differentiable measure: squared speeds asked beyond the limits, over omega_max^2
    excess = (np.maximum(wanted - high, 0) + np.maximum(low - wanted, 0)).sum(axis=0) / high
    np.testing.assert_allclose(actuators.saturation_excess(jnp.asarray(u), plant, model), excess,
                               rtol=1e-9, atol=1e-15)  # fmt: skip
    assert np.all((excess > 0) == expected_saturated)
    assert np.all(
        np.asarray(pl.IdealActuators().saturation_excess(jnp.asarray(u), plant, model)) == 0
    )
    forces = float(plant.b) * np.linalg.solve(numpy_mixer(plant), delivered)
    assert np.all(forces >= float(plant.b) * low * (1 - 1e-9) - 1e-12)
    assert np.all(forces <= float(plant.b) * high * (1 + 1e-9))
    # Unclipped commands with a mismatched mixer: the thrust is off by b_plant / b_model.
    free = ~expected_saturated
    np.testing.assert_allclose(
        delivered[0, free], u[0, free] * float(plant.b / model.b), rtol=1e-11
    )


T_FIELD = 0.4
UNUSED_NUMBERS = ("plant.omega_max=700", "plant.omega_min=300", "plant.motor_tau=0.5",
                  "plant.drag=0.4")  # fmt: skip
VARIANTS = {
    "ideal": (),
    "limited": ("plant.actuators=limited", "plant.omega_max=700"),
    "drag": ("plant.aerodynamics=linear", "plant.drag=0.3"),
    "lagged": ("plant.actuators=lagged",),
}
ROTORS = jnp.array([600.0, 700.0, 650.0, 720.0])  # the lagged vehicle's rotor states


@pytest.fixture(scope="module")
def fields():
    """At one random true state: the ideal loop's command, and the closed loop's derivatives
    of each of :data:`VARIANTS` (measuring Y(t) without noise), compiled together."""
    cfgs = {name: config(*overrides) for name, overrides in VARIANTS.items()}
    X = random_states(3, 1)[0] * 0.5

    def state_of(cfg):
        state = dataclasses.replace(cl.initial_state(cfg.params(), cfg.spec()), X=X)
        return dataclasses.replace(state, rotors=ROTORS) if state.rotors is not None else state

    @jax.jit
    def evaluate(states, params):
        y = measured_output(X)
        noise = jnp.zeros(4)
        spec = cfgs["ideal"].spec()
        command = cl.control(T_FIELD, states["ideal"], params["ideal"], spec, y)[0].u
        derivatives = {
            name: cl.closed_loop_vector_field(
                T_FIELD, states[name], FieldArgs(params[name], y, noise, None), cfg.spec()
            )
            for name, cfg in cfgs.items()
        }
        return command, derivatives

    states = {name: state_of(cfg) for name, cfg in cfgs.items()}
    command, derivatives = evaluate(states, {name: c.params() for name, c in cfgs.items()})
    return cfgs, X, np.asarray(command), derivatives


def test_the_plant_receives_the_delivered_forces_the_observer_the_command(fields):
    """In the closed loop's vector field the rigid body gets the clipped rotors' forces and the
    drag; the observer and controller see neither (same derivatives as the ideal vehicle)."""
    cfgs, X, u, derivatives = fields
    reference, limited, drag = (derivatives[k] for k in ("ideal", "limited", "drag"))
    p = cfgs["limited"].params().plant
    wanted = np.linalg.solve(numpy_mixer(p), u)
    clipped = np.clip(wanted, *limits(p))
    assert not np.allclose(clipped, wanted)  # this command saturates
    delivered = jnp.asarray(numpy_mixer(p) @ clipped)
    np.testing.assert_allclose(limited.X, pl.plant_vector_field(X, delivered, p), rtol=1e-12)
    expected_drag = -0.3 * np.asarray(X[3:6]) / float(p.m)
    np.testing.assert_allclose(drag.X[3:6] - reference.X[3:6], expected_drag, atol=1e-13)
    others = np.r_[0:3, 6:12]
    np.testing.assert_array_equal(np.asarray(drag.X)[others], np.asarray(reference.X)[others])
    for other in (limited, drag):
        same = jax.tree.map(
            np.array_equal, (other.observer, other.thrust), (reference.observer, reference.thrust)
        )
        assert all(jax.tree.leaves(same))


def test_rotor_states_exist_only_when_lagged_and_start_at_hover(fields):
    for kind in ("ideal", "limited"):
        cfg = config(f"plant.actuators={kind}")
        assert cl.initial_state(cfg.params(), cfg.spec()).rotors is None
    cfg = config("plant.actuators=lagged", "model.m=0.6")
    rotors = cl.initial_state(cfg.params(), cfg.spec()).rotors
    model = cfg.params().model
    hover = np.sqrt(float(model.m * model.g) / (4 * float(model.b)))  # the model's hover
    np.testing.assert_allclose(rotors, np.full(4, hover), rtol=1e-14)
    # In the vector field the body gets the rotors' forces, not the commanded ones.
    cfgs, X, _, derivatives = fields
    p = cfgs["lagged"].params().plant
    delivered = jnp.asarray(numpy_mixer(p) @ np.asarray(ROTORS) ** 2)
    lagged = derivatives["lagged"]
    np.testing.assert_allclose(lagged.X, pl.plant_vector_field(X, delivered, p), rtol=1e-12)
    assert lagged.rotors.shape == (4,)


def solve(field, y0, ts):
    """``field(y)`` (jitted) integrated by SciPy's DOP853 at tight tolerances, at times ``ts``."""
    field = jax.jit(field)
    solution = solve_ivp(
        lambda t, y: np.asarray(field(jnp.asarray(y))), (0.0, ts[-1]), np.asarray(y0),
        method="DOP853", t_eval=ts, rtol=1e-12, atol=1e-12,
    )  # fmt: skip
    assert solution.success
    return solution.y.T


def test_motor_step_response_is_first_order():
    """A step of the command from hover: omega follows 1 - exp(-t/tau) towards the commanded
    speed, and towards omega_max where the command is beyond it."""
    cfg = config("plant.actuators=lagged", "plant.motor_tau=0.03")
    p = cfg.params()
    tau, omega_max = 0.03, float(p.plant.omega_max)
    omega0 = jnp.asarray(cl.initial_state(p, cfg.spec()).rotors)
    target = np.array([500.0, 900.0, 1100.0, 1500.0])  # the last is beyond omega_max
    u = jnp.asarray(numpy_mixer(p.plant) @ target**2)
    lag = pl.LaggedActuators()
    ts = np.linspace(0.0, 0.15, 16)
    omega = solve(lambda w: lag.rotor_acceleration(u, w, p.plant, p.model), omega0, ts)
    reached = np.minimum(target, omega_max)
    step = (omega - np.asarray(omega0)) / (reached - np.asarray(omega0))
    expected = 1 - np.exp(-ts / tau)
    np.testing.assert_allclose(step, np.broadcast_to(expected[:, None], step.shape), atol=1e-9)


def test_drag_free_coast_decays_exponentially():
    """Level, thrust m g, initial velocity v0: v(t) = v0 exp(-D t / m) and
    xi(t) = xi0 + v0 m / D (1 - exp(-D t / m))."""
    cfg = config("plant.aerodynamics=linear", "plant.drag=0.25")
    p = cfg.params().plant
    D, m = 0.25, float(p.m)
    drag = cfg.spec().aerodynamics.drag_coefficient(p)
    u = jnp.array([m * float(p.g), 0.0, 0.0, 0.0])
    v0 = np.array([1.5, -0.7, 0.4])
    X0 = jnp.zeros(12).at[3:6].set(v0)
    ts = np.linspace(0.0, 3.0, 7)
    X = solve(lambda X: pl.plant_vector_field(X, u, p, None, drag), X0, ts)
    decay = np.exp(-D * ts / m)[:, None]
    np.testing.assert_allclose(X[:, 3:6], v0 * decay, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(X[:, 0:3], v0 * m / D * (1 - decay), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(X[:, 6:], 0.0, atol=1e-12)


@pytest.mark.slow
def test_actuators_off_give_todays_results(fields):
    """With ideal actuators and no aerodynamics the vehicle receives the command itself (the
    paper's eq. 1 with u), and the actuator numbers, then unused, change no bit of a run.

    (The paper's loop itself is checked against an independent NumPy RK4 to 1e-12 in
    tests/test_baselines.py.)"""
    cfgs, X, u, derivatives = fields
    p = cfgs["ideal"].params()
    field = derivatives["ideal"]
    expected = pl.plant_vector_field(X, jnp.asarray(u), p.plant, p.disturbance)
    np.testing.assert_allclose(field.X, expected, rtol=1e-14, atol=1e-15)
    assert field.rotors is None
    # The spec of tests/simulation/test_closed_loop.py's 2 s runs: compiled once per session.
    paper = config("sim.t_final=2.0", "metrics.transient=1.0")
    changed = config("sim.t_final=2.0", "metrics.transient=1.0", *UNUSED_NUMBERS)
    today, other = (
        cl.simulate_jit(c.params(), jax.random.key(4), c.spec()) for c in (paper, changed)
    )
    assert today.final_state.rotors is None
    same = jax.tree.map(
        lambda a, b: np.array_equal(a, b, equal_nan=True),
        (today.metrics, today.final_state),
        (other.metrics, other.final_state),
    )
    assert all(jax.tree.leaves(same))
    assert float(today.metrics["saturation_fraction"]) == 0.0
    assert float(today.metrics["saturation_time_survived"]) == 0.0
    assert float(today.metrics["saturation_excess_survived"]) == 0.0


@pytest.mark.slow
def test_saturation_fraction():
    """The share of the samples with a rotor at a limit: positive with low limits (0 with ideal
    actuators: above), and finite for a diverged run (its samples before the divergence)."""
    cfgs = [
        config(*SHORT, "plant.actuators=limited", "plant.omega_max=700"),
        config(*SHORT, "plant.actuators=limited", "plant.omega_max=700", "metrics.tilt_limit=0.1"),
    ]
    params = jax.tree.map(lambda *leaves: jnp.stack(leaves), *(c.params() for c in cfgs))
    keys = jax.random.split(jax.random.key(4), len(cfgs))
    metrics = cl.simulate_batch_jit(params, keys, cfgs[0].spec()).metrics
    fraction, diverged = np.asarray(metrics["saturation_fraction"]), np.asarray(metrics["diverged"])
    assert 0.05 < fraction[0] <= 1 and not diverged[0]
    # the cost terms: time at a limit is the share of the 201 samples times their period
    np.testing.assert_allclose(metrics["saturation_time_survived"][0], fraction[0] * 201 * 0.01,
                               rtol=1e-12)  # fmt: skip
    assert float(metrics["saturation_excess_survived"][0]) > 0
    assert diverged[1] and float(metrics["survival_time"][1]) < 2.0
    assert 0 < fraction[1] <= 1
    assert np.isnan(metrics["final_position_error"][1])  # the other metrics are invalid


def test_actuator_keys_are_validated():
    with pytest.raises(quadjax.ConfigError, match="omega_min"):
        config("plant.omega_min=800", "plant.omega_max=700")
    with pytest.raises(quadjax.ConfigError, match="model.omega_max"):
        config("model.omega_max=900")  # the observer and controller know no rotor limits
    with pytest.raises(quadjax.ConfigError, match="plant.actuators"):
        config("plant.actuators=perfect")
    assert config("plant.actuators=lagged").spec().actuators.has_rotor_states


def test_inconsistent_actuator_settings_get_one_line():
    with pytest.raises(quadjax.ConfigError, match=r"plant.motor_tau: motor_tau = 0.001 must be"):
        config("plant.actuators=lagged", "plant.motor_tau=0.001")
    config("plant.motor_tau=0.001")  # not used by ideal actuators
