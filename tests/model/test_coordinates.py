"""Change of coordinates Phi and the canonical form (eqs. 3-6, errata a, d, h)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model import coordinates as co
from quadjax.model.plant import plant_vector_field

from ..helpers import config, random_inputs, random_states

PLANT = config().params().plant


def test_inverse_recovers_state():
    X = random_states(0, 500)
    X_back, in_domain = jax.vmap(co.from_canonical)(jax.vmap(co.to_canonical)(X))
    assert bool(jnp.all(in_domain))
    np.testing.assert_allclose(X_back, X, rtol=0, atol=1e-12)


def test_canonical_form_is_time_derivative_of_phi():
    """d/dt Phi(X) along the plant equals A(u) Z + phi(Z, u): proves errata a and d."""
    X, u = random_states(1, 300), random_inputs(2, 300)

    def along_plant(x, ui):
        return jax.jvp(co.to_canonical, (x,), (plant_vector_field(x, ui, PLANT),))[1]

    expected = jax.vmap(along_plant)(X, u)
    Z = jax.vmap(co.to_canonical)(X)
    got = jax.vmap(co.canonical_vector_field, in_axes=(0, 0, None))(Z, u, PLANT)
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=1e-11)
    # The full matrix form A(u) Z + phi agrees with the block form.
    full = jax.vmap(
        lambda z, ui: (
            co.canonical_matrix(ui[0], PLANT) @ z + co.canonical_nonlinearity(z, ui, PLANT)
        )
    )(Z, u)
    np.testing.assert_allclose(full, got, rtol=1e-13, atol=1e-13)


def test_printed_A1_is_wrong():
    """The printed A1 (u1/m in row 1, column 2) does not reproduce dZ/dt (erratum a)."""
    X, u = random_states(3, 50), random_inputs(4, 50)

    def printed_lateral_rhs(x, ui):
        z = co.to_canonical(x)
        A1 = jnp.array([[0, ui[0] / PLANT.m, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]])
        return A1 @ z[:4] + co.canonical_nonlinearity(z, ui, PLANT)[:4]

    def true_lateral_rhs(x, ui):
        return jax.jvp(co.to_canonical, (x,), (plant_vector_field(x, ui, PLANT),))[1][:4]

    gap = jax.vmap(printed_lateral_rhs)(X, u) - jax.vmap(true_lateral_rhs)(X, u)
    assert float(jnp.max(jnp.abs(gap))) > 0.1


def test_jacobian_determinant():
    """det dPhi/dX = cos^2(phi) cos^4(theta) (up to sign): Phi is a local diffeomorphism."""
    X = random_states(5, 100)
    det = jax.vmap(lambda x: jnp.linalg.det(jax.jacfwd(co.to_canonical)(x)))(X)
    expected = jnp.cos(X[:, 6]) ** 2 * jnp.cos(X[:, 7]) ** 4
    np.testing.assert_allclose(jnp.abs(det), expected, rtol=1e-10)


@pytest.mark.parametrize("z13, z23", [(1.2, 0.0), (0.0, -1.01), (0.8, 0.7), (jnp.sin(1.5708), 0.0)])
def test_out_of_domain_is_reported_and_finite(z13, z23):
    Z = jnp.zeros(12).at[2].set(z13).at[6].set(z23).at[3].set(0.3).at[7].set(0.2)
    X, in_domain = co.from_canonical(Z)
    assert not bool(in_domain)
    assert bool(jnp.all(jnp.isfinite(X)))


def test_domain_boundary():
    inside = jnp.zeros(12).at[2].set(0.6).at[6].set(0.79)  # 0.36 + 0.62 < 1
    outside = jnp.zeros(12).at[2].set(0.6).at[6].set(0.81)  # 0.36 + 0.66 > 1
    assert bool(co.canonical_in_domain(inside)) and not bool(co.canonical_in_domain(outside))


def test_output_matrix_selects_measurements():
    X = random_states(6, 1)[0]
    Y = co.output_matrix() @ co.to_canonical(X)
    np.testing.assert_allclose(Y, X[jnp.array([0, 1, 2, 8])], atol=0)
