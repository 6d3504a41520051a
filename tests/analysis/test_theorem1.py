"""Theorem 1's quantities: closed forms, finite differences, and a study end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax
from quadjax.analysis.theorem1 import certificate, phi_jacobian_norm
from quadjax.model.coordinates import canonical_nonlinearity, to_canonical
from quadjax.model.observer import ObserverState

from ..helpers import random_inputs, random_states


def vertical_steady_state(theta):
    """P = S^{-1} at steady state of the z / psi block: [[2T, T^2], [T^2, T^3]] (gain [2T, T^2])."""
    return np.array([[2 * theta, theta**2], [theta**2, theta**3]])


def test_vertical_steady_state_solves_the_riccati_equation():
    from quadjax.model.observer import riccati_rhs

    for theta in (0.5, 2.0, 5.0):
        P = jnp.asarray(vertical_steady_state(theta))
        np.testing.assert_allclose(riccati_rhs(P, jnp.ones(1), theta), 0.0, atol=1e-12)


@pytest.mark.parametrize("theta", [1.0, 2.0, 4.0])
def test_certificate_on_constant_blocks_matches_the_closed_form(theta):
    """Constant P blocks along a constant trajectory: every sup and inf is the closed form."""
    n = 5
    vertical = vertical_steady_state(theta)
    lateral = np.diag([0.5, 1.0, 2.0, 3.0])
    X = np.asarray(random_states(1, 1))[0]
    u = np.asarray(random_inputs(2, 1))[0]
    Z = np.asarray(to_canonical(jnp.asarray(X)))
    Z_hat0 = Z + 0.1
    Z_hat = np.tile(Z, (n, 1))
    Z_hat[0] = Z_hat0
    records = {
        "X": jnp.tile(jnp.asarray(X), (n, 1)),
        "u": jnp.tile(jnp.asarray(u), (n, 1)),
        "observer": ObserverState(
            Z_hat=jnp.asarray(Z_hat),
            P_lateral=jnp.tile(jnp.asarray(lateral), (n, 1, 1)),
            P_vertical=jnp.tile(jnp.asarray(vertical), (n, 1, 1)),
        ),
    }
    params = quadjax.Scenario.from_mapping(
        {"observer.theta": theta, "controller.k_xi": 7.0, "controller.k_psi": 9.0}
    ).params()
    got = {k: float(v) for k, v in jax.jit(certificate)(records, params).items()}
    eig = np.concatenate([np.linalg.eigvalsh(vertical), np.linalg.eigvalsh(lateral)])
    rho1, lambda_min_S, rho2 = 1 / eig.min(), 1 / eig.max(), eig.max()
    b = np.sqrt(rho1 / lambda_min_S)
    e0 = np.linalg.norm(Z_hat0 - Z)
    norm = jax.jit(phi_jacobian_norm)
    mu = max(float(norm(jnp.asarray(z), jnp.asarray(u), params.model)) for z in (Z, Z_hat0))
    assert got["rho1"] == pytest.approx(rho1) and got["rho2"] == pytest.approx(rho2)
    assert got["lambda_min_S"] == pytest.approx(lambda_min_S)
    assert got["b"] == pytest.approx(b) and got["e0"] == pytest.approx(e0)
    assert got["k1"] == 7.0 and got["mu_phi"] == pytest.approx(mu)
    assert got["gamma_theta"] == pytest.approx(theta - 2 * mu * rho1 / lambda_min_S)
    assert got["G"] == pytest.approx(7.0 - rho2 * b * e0)


def test_lipschitz_constant_from_autodiff_matches_finite_differences():
    params = quadjax.Scenario().params()
    for i in range(3):
        Z = to_canonical(random_states(10 + i, 1)[0])
        u = random_inputs(20 + i, 1)[0]
        h = 1e-6
        columns = [
            (
                canonical_nonlinearity(Z + h * e, u, params.model)
                - canonical_nonlinearity(Z - h * e, u, params.model)
            )
            / (2 * h)
            for e in jnp.eye(12)
        ]
        finite = np.linalg.norm(np.stack(columns, axis=1), 2)
        assert float(phi_jacobian_norm(Z, u, params.model)) == pytest.approx(finite, rel=1e-6)


@pytest.mark.slow
def test_theorem1_on_a_small_study(tmp_path):
    from quadjax.analysis.theorem1 import certified_table
    from quadjax.engine.certificates import theorem1_evaluations

    study = quadjax.load_study({
        "name": "t1", "scenario": {"sim.t_final": 2.0, "metrics.transient": 1.0},
        "axes": {"observer.theta": [1.0, 3.0], "initial_error.magnitude": [0.05, 0.5]},
        "n_seeds": 2, "seed": 5,
    })  # fmt: skip
    noisy, quiet = theorem1_evaluations(study, (True, False), batch=4)  # one program
    assert noisy["gamma_theta"].shape == (2, 2, 2)
    for quantities in (noisy, quiet):
        assert np.isfinite(quantities["gamma_theta"]).all() and np.isfinite(quantities["G"]).all()
    # e(0) is the drawn initial error in canonical coordinates: it grows with the magnitude
    assert (quiet["e0"][:, 1] > quiet["e0"][:, 0]).all()
    # the same draws with and without noise: the same e(0)
    np.testing.assert_allclose(noisy["e0"], quiet["e0"])
    assert not np.allclose(noisy["gamma_theta"], quiet["gamma_theta"])  # the noise was removed
    table = certified_table(study, noisy)
    assert list(table.columns) == [
        "observer.theta",
        "initial_error.magnitude",
        "gamma_theta",
        "G",
        "certified",
        "success_rate",
    ]
    assert (table["certified"] == ((table["gamma_theta"] > 0) & (table["G"] > 0))).all()
    # success matches the sweep's own evaluation
    results = quadjax.sweep(study)
    np.testing.assert_array_equal(noisy["success"], quadjax.success(results).values)
    assert jax.numpy.zeros(1).dtype == jnp.float64
