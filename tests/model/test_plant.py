"""Quadrotor model (eqs. 1-2) and rotor model (section 2)."""

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.model import plant as pl

from ..helpers import config, random_inputs, random_states

PLANT = config().params().plant


def test_thrust_direction_is_third_column_of_rotation():
    X = random_states(0, 100)
    R = jax.vmap(pl.rotation_matrix)(X[:, 6:9])
    w = jax.vmap(lambda x: pl.thrust_direction(pl.attitude_of(x)))(X)
    np.testing.assert_allclose(R[:, :, 2], w, atol=1e-14)
    np.testing.assert_allclose(
        jnp.einsum("nij,nkj->nik", R, R), jnp.broadcast_to(jnp.eye(3), R.shape), atol=1e-13
    )
    np.testing.assert_allclose(jax.vmap(jnp.linalg.det)(R), 1.0, atol=1e-13)


def test_translational_dynamics_match_rotated_thrust():
    """xi'' = R(eta) [0, 0, u1/m] - g e3 (Newton in the inertial frame)."""
    X, u = random_states(1, 100), random_inputs(2, 100)
    Xdot = jax.vmap(pl.plant_vector_field, in_axes=(0, 0, None))(X, u, PLANT)
    R = jax.vmap(pl.rotation_matrix)(X[:, 6:9])
    expected = R[:, :, 2] * (u[:, :1] / PLANT.m) - jnp.array([[0, 0, PLANT.g]])
    np.testing.assert_allclose(Xdot[:, 3:6], expected, atol=1e-13)
    np.testing.assert_allclose(Xdot[:, 0:3], X[:, 3:6], atol=0)


def test_euler_equations_of_rotation():
    """Ix phi'' = (Iy - Iz) theta' psi' + tau_phi, etc. (eq. 1 with a_i, b_i)."""
    X, u = random_states(3, 50), random_inputs(4, 50)
    acc = jax.vmap(pl.plant_vector_field, in_axes=(0, 0, None))(X, u, PLANT)[:, 9:12]
    p, q, r = X[:, 9], X[:, 10], X[:, 11]
    Ix, Iy, Iz = PLANT.Ix, PLANT.Iy, PLANT.Iz
    np.testing.assert_allclose(Ix * acc[:, 0], (Iy - Iz) * q * r + u[:, 1], atol=1e-13)
    np.testing.assert_allclose(Iy * acc[:, 1], (Iz - Ix) * p * r + u[:, 2], atol=1e-13)
    np.testing.assert_allclose(Iz * acc[:, 2], (Ix - Iy) * q * p + u[:, 3], atol=1e-13)


def test_hover_is_an_equilibrium():
    X = jnp.zeros(12).at[:3].set(jnp.array([1.0, -2.0, 3.0]))
    u = jnp.array([PLANT.m * PLANT.g, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(pl.plant_vector_field(X, u, PLANT), 0.0, atol=1e-14)


def test_rotor_model_round_trip_and_hover():
    rng = np.random.default_rng(0)
    omega = jnp.asarray(rng.uniform(300, 900, size=(100, 4)))
    u = jax.vmap(pl.inputs_from_rotor_speeds, in_axes=(0, None))(omega, PLANT)
    back, feasible = jax.vmap(pl.rotor_speeds_from_inputs, in_axes=(0, None))(u, PLANT)
    assert bool(jnp.all(feasible))
    np.testing.assert_allclose(back, omega, rtol=1e-10)
    hover = jnp.array([PLANT.m * PLANT.g, 0.0, 0.0, 0.0])
    speeds, _ = pl.rotor_speeds_from_inputs(hover, PLANT)
    np.testing.assert_allclose(speeds, jnp.sqrt(PLANT.m * PLANT.g / (4 * PLANT.b)), rtol=1e-12)
    # The torque signs of section 2: rotor 2 faster than 4 rolls positive, 3 faster than 1 pitches.
    u = pl.inputs_from_rotor_speeds(jnp.array([600.0, 610.0, 620.0, 600.0]), PLANT)
    assert float(u[1]) > 0 and float(u[2]) > 0


def test_infeasible_inputs_are_reported():
    _, feasible = pl.rotor_speeds_from_inputs(jnp.array([0.1, 1.0, 0.0, 0.0]), PLANT)
    assert not bool(feasible)
