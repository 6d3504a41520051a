"""Rival sliding-mode laws (controller.kind): super-twisting and integral surfaces."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadjax.model import controller as ct
from quadjax.simulation import loop as cl
from quadjax.simulation.spec import ClosedLoopState, FieldArgs

from ..helpers import config, run
from .test_controller import random_augmented

K1 = np.array([10.0, 10.0, 10.0, 10.0])  # the scenario's default k_xi, k_psi
K2 = np.array([10.0, 10.0, 10.0, 10.0])  # its default k2_xi, k2_psi


def sliding_rates(kind, switching, reference="setpoint", seed=5, n=60):
    """sigma, d sigma/dt and the law's states and their derivative at random states, with true
    states and model = plant; the derivative of sigma is taken by forward autodiff along the
    closed loop's vector field."""
    cfg = config(
        f"reference.kind={reference}", f"controller.kind={kind}", "controller.feedback=state",
        f"controller.switching={switching}",
    )  # fmt: skip
    spec, scenario = cfg.spec(), cfg.params()
    X, thrust, _ = random_augmented(seed, n)
    internal = jnp.asarray(np.random.default_rng(seed).uniform(-2, 2, (n, 4)))
    times = jnp.linspace(0.0, 7.0, n)
    observer = cl.initial_state(scenario, spec).observer

    def sigma_of(t, X, thrust, internal):
        state = ClosedLoopState(X=X, observer=observer, thrust=thrust, controller=internal)
        return cl.control(t, state, scenario, spec)[0].sigma

    def one(t, X, thrust, internal):
        state = ClosedLoopState(X=X, observer=observer, thrust=thrust, controller=internal)
        rhs = cl.closed_loop_vector_field(
            t, state, FieldArgs(scenario, jnp.zeros(4), jnp.zeros(4), None), spec
        )
        tangents = (1.0, rhs.X, rhs.thrust, rhs.controller)
        sigma, sigma_dot = jax.jvp(sigma_of, (t, X, thrust, internal), tangents)
        return sigma, sigma_dot, rhs.controller

    sigma, sigma_dot, internal_dot = jax.jit(jax.vmap(one))(times, X, thrust, internal)
    return scenario, np.asarray(sigma), np.asarray(sigma_dot), np.asarray(internal), internal_dot


@pytest.mark.parametrize("reference", ["setpoint", "helix"])
@pytest.mark.parametrize("switching", ["sign", "tanh"])
def test_super_twisting_imposes_its_sliding_dynamics(reference, switching):
    """d sigma/dt = -k1 sqrt|sigma| sw(sigma) + v and dv/dt = -k2 sw(sigma) at any state."""
    _, sigma, sigma_dot, v, v_dot = sliding_rates("super_twisting", switching, reference)
    sw = np.sign(sigma) if switching == "sign" else np.tanh(10.0 * sigma)
    np.testing.assert_allclose(
        sigma_dot, -K1 * np.sqrt(np.abs(sigma)) * sw + v, rtol=1e-8, atol=1e-8
    )
    np.testing.assert_allclose(v_dot, -K2 * sw, rtol=1e-12, atol=1e-12)


def test_integral_surface_coefficients_are_the_product_polynomial():
    """(p - pI)(p^3 + l3 p^2 + l2 p + l1) and (p - pIpsi)(p + l4), against numpy's polynomials."""
    poles, pole_psi, pole_i, pole_i_psi = np.array([-2.0, -3.0, -0.5]), -1.5, -0.7, -0.4
    lambda_xi, lambda_psi = ct.lambdas_from_poles(jnp.asarray(poles), pole_psi)
    c, d = ct.integral_surface_coefficients(lambda_xi, lambda_psi, pole_i, pole_i_psi)
    np.testing.assert_allclose(np.poly([*poles, pole_i])[::-1][:4], c, rtol=1e-12)
    np.testing.assert_allclose(np.poly([pole_psi, pole_i_psi])[::-1][:2], d, rtol=1e-12)


@pytest.mark.parametrize("switching", ["sign", "tanh"])
def test_integral_surface_imposes_its_sliding_dynamics(switching):
    """d sigma/dt = -k sw(sigma) on the integral surfaces, whose states integrate the errors."""
    scenario, sigma, sigma_dot, _, internal_dot = sliding_rates("integral", switching)
    sw = np.sign(sigma) if switching == "sign" else np.tanh(10.0 * sigma)
    np.testing.assert_allclose(sigma_dot, -K1 * sw, rtol=1e-8, atol=1e-8)
    # The states' derivative is the tracking error (x, y, z, psi) at a setpoint reference.
    X, _, _ = random_augmented(5, 60)
    target = np.array([*scenario.reference.position, scenario.reference.yaw])
    np.testing.assert_allclose(internal_dot, np.asarray(X)[:, [0, 1, 2, 8]] - target, atol=1e-12)


def recorded_sigma(*overrides):
    cfg = config("controller.feedback=state", "sensor.noise_std=0", *overrides)
    result = run(cfg, save=True)
    assert not bool(result.metrics["diverged"])
    return cfg, np.asarray(result.trajectory["sigma"]), np.asarray(result.final_state.controller)


def test_super_twisting_reaches_the_surface_in_finite_time():
    """Along the closed loop with true states, sigma_z follows the super-twisting ODE (solved
    here by SciPy from the loop's first sample), which reaches sigma = dsigma/dt = 0 at a finite
    time and stays: the loop's sigma and v are then at the step's error floor."""
    cfg, sigma, v_final = recorded_sigma(
        "controller.kind=super_twisting",
        "controller.switching=sign",
        "sim.t_final=4",
        "metrics.transient=2",
    )
    t = np.arange(sigma.shape[0]) / cfg.sensor.rate_hz
    k1, k2 = cfg.controller.k_xi, cfg.controller.k2_xi

    def sta(_, y):
        return [-k1 * np.sqrt(abs(y[0])) * np.sign(y[0]) + y[1], -k2 * np.sign(y[0])]

    def hits_zero(_, y):
        return abs(y[0]) + abs(y[1]) - 1e-9

    hits_zero.terminal = True
    sigma0 = sigma[0, 2]
    assert abs(sigma0) > 1.0  # a real reaching phase
    ode = solve_ivp(sta, (0, t[-1]), [sigma0, 0.0], events=hits_zero, rtol=1e-10, atol=1e-12,
                    dense_output=True, max_step=1e-3)  # fmt: skip
    reach = ode.t_events[0][0]
    assert reach < 2.0
    before = t < reach - 0.05
    np.testing.assert_allclose(sigma[before, 2], ode.sol(t[before])[0], atol=2e-3 * abs(sigma0))
    after = t > reach + 0.2
    assert np.abs(sigma[after]).max() < 1e-4
    # v, hence d sigma/dt, is down to one step's switching: |v| <= k2 dt.
    assert np.abs(v_final).max() <= 1.01 * k2 * cfg.sim.dt


@pytest.mark.parametrize("mismatch", [0.95, 1.05])
def test_integral_surface_removes_the_offset_of_a_constant_mismatch(mismatch):
    """True states, the vehicle's mass 5 % off the model's and a constant 0.1 N wind force: the
    paper's SMC settles off the setpoint (its surface holds the model's acceleration error), the
    integral surface settles on it, its integral states at the constant that balances the error."""
    mass = config().plant.m
    common = (
        "controller.feedback=state", "sensor.noise_std=0", f"model.m={mass}",
        f"plant.m={mismatch * mass}", "disturbance.force_x=0.1", "sim.t_final=20",
    )  # fmt: skip
    smc = run(config(*common))
    integral = run(config(*common, "controller.kind=integral"))
    assert not bool(smc.metrics["diverged"]) and not bool(integral.metrics["diverged"])
    assert float(smc.metrics["final_position_error"]) > 0.1
    assert float(integral.metrics["final_position_error"]) < 1e-5
    assert np.abs(np.asarray(integral.final_state.controller)[[0, 2]]).min() > 1e-2
