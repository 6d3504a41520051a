"""Dynamic sliding-mode controller (eqs. 9-24, errata b, c, e, f)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model import controller as ct
from quadjax.model.plant import attitude_of
from quadjax.simulation import loop as cl
from quadjax.simulation.spec import ClosedLoopState, FieldArgs

from ..helpers import config, random_states, run

SCENARIO = config().params()
MODEL = SCENARIO.model
E3 = jnp.array([0.0, 0.0, 1.0])


def thrust_direction(phi, theta):
    """Third column of R(eta), written out independently of the code."""
    return jnp.stack(
        [jnp.sin(theta), -jnp.cos(theta) * jnp.sin(phi), jnp.cos(theta) * jnp.cos(phi)]
    )


def augmented_rhs(s, v):
    """(X, u1, u1') driven by v = (u1'', theta'', phi'', psi''), angular accelerations as inputs."""
    X = s[:12]
    accel = thrust_direction(X[6], X[7]) * s[12] / MODEL.m - MODEL.g * E3
    eta_ddot = jnp.stack([v[2], v[1], v[3]])
    return jnp.concatenate([X[3:6], accel, X[9:12], eta_ddot, s[13:14], v[:1]])


def acceleration(s):
    return thrust_direction(s[6], s[7]) * s[12] / MODEL.m - MODEL.g * E3


def jerk(s):
    return jax.jvp(acceleration, (s,), (augmented_rhs(s, jnp.zeros(4)),))[1]


def snap(s, v):
    return jax.jvp(jerk, (s,), (augmented_rhs(s, v),))[1]


def random_augmented(seed, n):
    X = random_states(seed, n)
    rng = np.random.default_rng(seed + 100)
    thrust = jnp.asarray(np.stack([rng.uniform(2, 9, n), rng.uniform(-3, 3, n)], axis=1))
    return X, thrust, jnp.concatenate([X, thrust], axis=1)


def test_jerk_matches_autodiff():
    """eq. (11) equals d/dt of xi'' along the dynamics."""
    X, thrust, s = random_augmented(0, 200)
    got = jax.vmap(lambda x, th: ct.position_jerk(x, attitude_of(x), th[0], th[1], MODEL))(
        X, thrust
    )
    np.testing.assert_allclose(got, jax.vmap(jerk)(s), rtol=1e-12, atol=1e-12)


def test_beta_alpha_match_autodiff():
    """xi'''' = beta [u1'', theta'', phi''] + alpha1 u1 + alpha2 u1' (eq. 12; errata b, c)."""
    X, thrust, s = random_augmented(1, 200)
    beta, alpha1, alpha2 = jax.vmap(
        lambda x, th: ct.snap_coefficients(x, attitude_of(x), th[0], MODEL)
    )(X, thrust)
    beta_ad = jax.vmap(lambda si: jax.jacfwd(snap, argnums=1)(si, jnp.zeros(4))[:, :3])(s)
    np.testing.assert_allclose(beta, beta_ad, rtol=1e-12, atol=1e-12)
    only_u1 = s.at[:, 13].set(0.0)
    only_u1_dot = s.at[:, 12].set(0.0)
    zero_v = jnp.zeros(4)
    np.testing.assert_allclose(
        alpha1 * thrust[:, :1], jax.vmap(snap, (0, None))(only_u1, zero_v), atol=1e-11
    )
    np.testing.assert_allclose(
        alpha2 * thrust[:, 1:], jax.vmap(snap, (0, None))(only_u1_dot, zero_v), atol=1e-11
    )
    # The printed reading (columns 2, 3 multiplying phi'', theta'') is not the derivative.
    printed_order = beta_ad[:, :, jnp.array([0, 2, 1])]
    assert float(jnp.max(jnp.abs(beta - printed_order))) > 0.1


def test_beta_inverse_closed_form():
    X, thrust, _ = random_augmented(2, 200)
    rhs = jnp.asarray(np.random.default_rng(3).normal(size=(200, 3)))
    beta = jax.vmap(lambda x, th: ct.snap_coefficients(x, attitude_of(x), th[0], MODEL)[0])(
        X, thrust
    )
    got = jax.vmap(lambda x, th, r: ct.solve_snap_equation(attitude_of(x), th[0], r, MODEL))(
        X, thrust, rhs
    )
    np.testing.assert_allclose(got, jnp.linalg.solve(beta, rhs[..., None])[..., 0], rtol=1e-9)
    det = jnp.linalg.det(beta)
    np.testing.assert_allclose(
        det, -(thrust[:, 0] ** 2) * jnp.cos(X[:, 7]) / MODEL.m**3, rtol=1e-10
    )


def test_lambdas_from_poles():
    lambda_xi, lambda_psi = ct.lambdas_from_poles(jnp.array([-2.0, -2.0, -2.0]), -2.0)
    np.testing.assert_allclose(lambda_xi, [8, 12, 6])
    assert float(lambda_psi) == 2.0
    poles = np.array([-0.7, -3.1, -5.0])
    coefficients = np.poly(poles)  # [1, l3, l2, l1]
    np.testing.assert_allclose(
        ct.lambdas_from_poles(jnp.asarray(poles), -1.0)[0], coefficients[:0:-1]
    )


@pytest.mark.parametrize(
    "lambdas, hurwitz",
    [([8, 12, 6], True), ([2, 1, 1], False), ([-1, 3, 3], False), ([5, 2, 3], True)],
)
def test_hurwitz_check(lambdas, hurwitz):
    assert ct.is_hurwitz_cubic(lambdas) == hurwitz
    roots = np.roots([1, lambdas[2], lambdas[1], lambdas[0]])
    assert bool(np.all(roots.real < 0)) == hurwitz


SWITCHING = {"sign": ct.Sign(), "sat": ct.Saturation(), "tanh": ct.Tanh()}


def test_switching_functions():
    s = jnp.array([-2.0, -0.01, 0.0, 0.03, 5.0])
    np.testing.assert_allclose(ct.Sign()(s, 10.0), [-1, -1, 0, 1, 1])
    np.testing.assert_allclose(ct.Saturation()(s, 10.0), [-1, -0.1, 0, 0.3, 1])
    np.testing.assert_allclose(ct.Tanh()(s, 10.0), np.tanh(10 * np.asarray(s)))


@pytest.mark.parametrize("reference", ["setpoint", "helix", "figure8"])
@pytest.mark.parametrize("switching", ["tanh", "sat"])
def test_sliding_dynamics_with_true_states(reference, switching):
    """With X known and model = plant, d sigma/dt = -k sw(sigma) exactly (errata e, f)."""
    cfg = config(
        f"reference.kind={reference}", "controller.feedback=state",
        f"controller.switching={switching}",
    )  # fmt: skip
    spec, scenario = cfg.spec(), cfg.params()
    X, thrust, _ = random_augmented(4, 100)
    times = jnp.linspace(0.0, 7.0, 100)
    k = jnp.array([10.0, 10.0, 10.0, 10.0])

    def sigma_of(t, X, thrust):
        state = ClosedLoopState(
            X=X, observer=cl.initial_state(scenario, spec).observer, thrust=thrust
        )
        return cl.control(t, state, scenario, spec)[0].sigma

    def check(t, X, thrust):
        state = ClosedLoopState(
            X=X, observer=cl.initial_state(scenario, spec).observer, thrust=thrust
        )
        args = FieldArgs(scenario, jnp.zeros(4), jnp.zeros(4), None)
        rhs = cl.closed_loop_vector_field(t, state, args, spec)
        sigma, sigma_dot = jax.jvp(sigma_of, (t, X, thrust), (1.0, rhs.X, rhs.thrust))
        return sigma, sigma_dot

    sigma, sigma_dot = jax.jit(jax.vmap(check))(times, X, thrust)
    expected = -k[None] * SWITCHING[switching](sigma, scenario.controller.k0)
    np.testing.assert_allclose(sigma_dot, expected, rtol=1e-8, atol=1e-8)


def test_state_feedback_tracking_converges():
    cfg = config("controller.feedback=state", "sensor.noise_std=0", "sim.t_final=15")
    m = run(cfg).metrics
    assert not bool(m["diverged"])
    assert float(m["final_position_error"]) < 1e-4
    assert float(m["final_yaw_error"]) < 1e-6


def test_a_new_switching_law_is_one_class():
    """A new law is one class, passed in as an instance: the loop runs it without knowing it
    (here a copy of sat, under test, gives sat's trajectory bit for bit)."""

    class SaturationCopy(ct.AbstractSwitching):
        def __call__(self, sigma, k0):
            return jnp.clip(k0 * sigma, -1.0, 1.0)

    cfg = config("controller.switching=sat", "sim.t_final=1", "metrics.transient=0.5")
    controller = dataclasses.replace(cfg.spec().controller, switching=SaturationCopy())
    copy = run(cfg, controller=controller).final_state.X
    np.testing.assert_array_equal(copy, run(cfg).final_state.X)
