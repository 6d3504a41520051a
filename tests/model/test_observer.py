"""High-gain observer (eq. 7) and its Riccati gain (eq. 8)."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model import coordinates as co
from quadjax.model import observer as ob

from ..helpers import config, run

MODEL = config().params().model


def lyapunov_rhs(S, A, theta):
    """eq. (8) as printed: S' = -theta S - A^T S - S A + C^T C."""
    C = jnp.zeros((1, S.shape[0])).at[0, 0].set(1.0)
    return -theta * S - A.T @ S - S @ A + C.T @ C


def test_riccati_form_equals_lyapunov_equation():
    """P = S^{-1} obeys P' = -P S' P with S' from eq. (8)."""
    rng = np.random.default_rng(0)
    blocks = [co.lateral_block_superdiagonal(5.3, MODEL), co.vertical_block_superdiagonal()]
    for a in blocks + [jnp.asarray(rng.normal(size=5))]:
        n = a.size + 1
        A = jnp.diag(a, k=1)
        M = rng.normal(size=(n, n))
        S = jnp.asarray(M @ M.T + n * np.eye(n))
        P = jnp.linalg.inv(S)
        P = 0.5 * (P + P.T)
        expected = -P @ lyapunov_rhs(S, A, 2.5) @ P
        got = ob.riccati_rhs(P, a, 2.5)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
        assert bool(jnp.all(got == got.T))


def test_lateral_block_matrix_is_erratum_a():
    """A1(u): u1/m in row 2, column 3 (0-based (1, 2)); ones at (0, 1) and (2, 3); else zero."""
    expected = np.zeros((4, 4))
    expected[0, 1], expected[1, 2], expected[2, 3] = 1.0, 5.3 / float(MODEL.m), 1.0
    np.testing.assert_array_equal(co.lateral_block_matrix(5.3, MODEL), expected)
    np.testing.assert_array_equal(co.vertical_block_matrix(), [[0.0, 1.0], [0.0, 0.0]])


def steady_state(P0, a, theta):
    term = diffrax.ODETerm(lambda t, P, args: ob.riccati_rhs(P, a, theta))
    solution = diffrax.diffeqsolve(
        term, diffrax.Tsit5(), 0.0, 60.0 / theta, 0.01, P0,
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-13), max_steps=100_000,
    )  # fmt: skip
    return solution.ys[-1]


@pytest.mark.parametrize("theta", [1.0, 2.0, 8.0])
def test_vertical_gain_steady_state_is_classical(theta):
    """z and psi blocks: S^{-1} C^T -> [2 Theta, Theta^2], both error poles at -Theta."""
    P = steady_state(jnp.eye(2), co.vertical_block_superdiagonal(), theta)
    np.testing.assert_allclose(ob.observer_gain(P), [2 * theta, theta**2], rtol=1e-7)


@pytest.mark.parametrize("theta", [1.0, 2.0, 5.0])
def test_lateral_error_poles_at_minus_theta(theta):
    """x and y blocks at hover: A1 - K C has characteristic polynomial (p + Theta)^4."""
    a = co.lateral_block_superdiagonal(MODEL.m * MODEL.g, MODEL)
    A = jnp.diag(a, k=1)
    P = steady_state(jnp.eye(4), a, theta)
    K = ob.observer_gain(P)
    closed = A - jnp.outer(K, jnp.eye(4)[0])
    binomial = [math.comb(4, i) * theta**i for i in range(5)]
    np.testing.assert_allclose(np.poly(np.asarray(closed)), binomial, rtol=1e-6)
    np.testing.assert_allclose(P, P.T, atol=1e-12)


def test_noise_free_estimation_error_decays_exponentially():
    cfg = config("sensor.noise_std=0", "sim.t_final=15")
    result = run(cfg, save=True)
    traj = result.trajectory
    Z = jax.vmap(co.to_canonical)(traj["X"])
    Z_hat = jax.vmap(co.to_canonical)(traj["X_hat"])
    error = np.asarray(jnp.linalg.norm(Z_hat - Z, axis=1))
    t = np.arange(error.size) / cfg.sensor.rate_hz
    assert error[0] > 0.3
    assert error[-1] < 1e-7
    # Exponential: log error decreases at a steady rate over the horizon.
    window = t >= 3
    slope = np.polyfit(t[window], np.log(error[window]), 1)[0]
    assert slope < -1.0
    for a, b in [(4, 8), (8, 12), (11, 15)]:
        i, j = int(a * 100), int(b * 100)
        assert error[j] < 1e-2 * error[i]
