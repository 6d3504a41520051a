"""The rival observers: the classical high-gain observer and the extended Kalman-Bucy filter."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import quadjax
from quadjax.analysis.theorem1 import NotApplicable, certificate, require_paper_observer
from quadjax.model import coordinates as co
from quadjax.model import kalman as kf
from quadjax.model import observer as ob
from quadjax.model.plant import OUTPUT_INDICES, plant_vector_field
from quadjax.simulation.solvers import RK4, fixed_step_solve

from ..helpers import config, random_inputs, random_states, run, tree_allclose

MODEL = config().params().model
HOVER_THRUST = float(MODEL.m * MODEL.g)
H = np.eye(12)[list(OUTPUT_INDICES)]  # y = H X
plant_jacobian = jax.jit(jax.jacfwd(plant_vector_field))  # df/dX at one state, dense


def binomial(n, theta):
    """Coefficients of (p + theta)^n, highest power first."""
    return [math.comb(n, i) * theta**i for i in range(n + 1)]


def riccati_steady_state(a, theta):
    """Steady state of eq. (8) in P form, by SciPy's algebraic Riccati solver:
    (A + Theta/2 I) P + P (A + Theta/2 I)^T - P C^T C P = 0."""
    n = len(a) + 1
    A = np.diag(np.asarray(a, float), k=1)
    C = np.eye(n)[:1]
    return scipy.linalg.solve_continuous_are(
        (A + theta / 2 * np.eye(n)).T, C.T, np.zeros((n, n)), np.eye(1)
    )


BLOCKS = {  # name -> superdiagonal at thrust u1
    "vertical": lambda u1: np.ones(1),
    "lateral": lambda u1: np.asarray(co.lateral_block_superdiagonal(u1, MODEL)),
}


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("theta", [0.5, 2.0, 8.0])
@pytest.mark.parametrize("thrust", [0.5, 1.0, 2.0])
def test_high_gain_gain_places_the_error_poles_at_minus_theta(block, theta, thrust):
    """det(pI - A + K C) = (p + Theta)^n for each block, at any thrust u1."""
    a = BLOCKS[block](thrust * HOVER_THRUST)
    K = np.asarray(ob.high_gain_observer_gain(jnp.asarray(a), theta))
    closed = np.diag(a, k=1) - np.outer(K, np.eye(len(K))[0])
    np.testing.assert_allclose(np.poly(closed), binomial(len(K), theta), rtol=1e-9)


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("theta", [0.5, 2.0, 8.0])
@pytest.mark.parametrize("thrust", [0.5, 1.0, 2.0])
def test_high_gain_gain_is_the_steady_state_of_the_riccati_gain(block, theta, thrust):
    """At constant u the paper's gain P C^T (eq. 8) tends to the high-gain one: SciPy's steady
    state of eq. (8) is a zero of quadjax's riccati_rhs, and its first column is the gain
    (vertical: the closed form (2 Theta, Theta^2))."""
    a = BLOCKS[block](thrust * HOVER_THRUST)
    P = riccati_steady_state(a, theta)
    residual = np.asarray(ob.riccati_rhs(jnp.asarray(P), jnp.asarray(a), theta))
    assert np.abs(residual).max() < 1e-9 * theta * np.abs(P).max()
    K = np.asarray(ob.high_gain_observer_gain(jnp.asarray(a), theta))
    np.testing.assert_allclose(P[:, 0], K, rtol=1e-8)
    if block == "vertical":
        np.testing.assert_allclose(K, [2 * theta, theta**2], rtol=1e-15)


@pytest.mark.parametrize("theta", [1.0, 3.0])
def test_high_gain_observer_error_poles_sit_at_minus_theta_at_every_thrust(theta):
    """The observer's error dynamics, d(Z_hat')/dZ_hat - d(phi)/dZ = A(u) - K(u1) C, at random
    states and inputs: every canonical block has the characteristic polynomial (p + Theta)^n."""
    observer = ob.HighGainObserver()
    gains = config(f"observer.theta={theta}").params().observer

    @jax.jit
    def error_matrix(Z, u, y, gains):
        def field(Z_hat):
            return observer.vector_field(ob.HighGainState(Z_hat), u, y, gains, MODEL).Z_hat

        return jax.jacfwd(field)(Z) - jax.jacfwd(co.canonical_nonlinearity)(Z, u, MODEL)

    for seed in range(3):
        Z = co.to_canonical(random_states(seed, 1)[0])
        u = random_inputs(seed, 1)[0]
        y = jnp.asarray(np.random.default_rng(seed).normal(size=4))
        matrix = np.asarray(error_matrix(Z, u, y, gains))
        for block in co.LATERAL_BLOCKS + co.VERTICAL_BLOCKS:
            inside = matrix[block, block]
            np.testing.assert_allclose(np.poly(inside), binomial(len(inside), theta), rtol=1e-9)
            outside = np.delete(matrix[block], np.arange(12)[block], axis=1)
            np.testing.assert_allclose(outside, 0.0, atol=1e-12)


def test_high_gain_error_decays_at_the_rate_theta_near_hover():
    """Observer and plant integrated together, noise-free, the plant hovering, the estimate
    0.2 off in every state: the error decays like t^3 exp(-Theta t), the (p + Theta)^4 of the
    lateral blocks, so the slope of log |e| over 4-8 s is -Theta + 3 ln(2) / 4 (about)."""
    observer = ob.HighGainObserver()
    u = jnp.asarray([HOVER_THRUST, 0.0, 0.0, 0.0])
    X_hat0 = jnp.asarray(np.random.default_rng(0).uniform(-0.2, 0.2, 12))

    @jax.jit
    def canonical_errors(gains):
        def field(t, state, args):
            X, estimate = state
            y = jnp.stack([X[i] for i in OUTPUT_INDICES])
            return plant_vector_field(X, u, MODEL), observer.vector_field(
                estimate, u, y, gains, MODEL
            )

        def sample_period(state, _):
            solver = RK4().fixed_step_solver()
            state = fixed_step_solve(solver, field, state, None, 0.1, 40)
            return state, jnp.linalg.norm(state[1].Z_hat - co.to_canonical(state[0]))

        state0 = (jnp.zeros(12), observer.initial_state(X_hat0, gains))
        return jax.lax.scan(sample_period, state0, None, length=80)[1]

    t = 0.1 * np.arange(1, 81)
    window = (t >= 4) & (t <= 8)
    for theta in (2.0, 4.0):
        error = np.asarray(canonical_errors(config(f"observer.theta={theta}").params().observer))
        slope = np.polyfit(t[window], np.log(error[window]), 1)[0]
        assert -theta < slope < -theta + 0.75, (theta, slope)


def hover_linearisation():
    """F = df/dX at hover (X = 0, u = (m g, 0, 0, 0)), by jacfwd of the plant on one state."""
    u = jnp.asarray([HOVER_THRUST, 0.0, 0.0, 0.0])
    return u, np.asarray(plant_jacobian(jnp.zeros(12), u, MODEL))


def noise_matrices(gains):
    """Q and R from the EKF's keys, written out independently of the model's helpers."""
    qa, qw = float(gains.ekf_accel_noise) ** 2, float(gains.ekf_angular_accel_noise) ** 2
    Q = np.diag([0, 0, 0, qa, qa, qa, 0, 0, 0, qw, qw, qw])
    return Q, float(gains.ekf_measurement_noise) ** 2 * np.eye(4)


def test_ekf_at_hover_is_the_kalman_bucy_filter_and_reaches_the_algebraic_riccati_solution():
    """Linear case: at hover with Y = H X_hat the EKF's estimate stays put and its P follows the
    Kalman-Bucy equation of the linearised model, converging to SciPy's solution of
    F P + P F^T + Q - P H^T R^-1 H P = 0; the filter's error poles F - K H are stable."""
    gains = config().params().observer
    ekf = kf.ExtendedKalmanFilter()
    u, F = hover_linearisation()
    Q, R = noise_matrices(gains)
    expected = scipy.linalg.solve_continuous_are(F.T, H.T, Q, R)
    y = jnp.zeros(4)

    @jax.jit
    def final_state(state):  # RK4 over 20 s: P's fixed point is the ODE's steady state
        def field(t, state, args):
            return ekf.vector_field(state, u, y, gains, MODEL)

        return fixed_step_solve(RK4().fixed_step_solver(), field, state, None, 40.0, 20_000)

    final = final_state(ekf.initial_state(jnp.zeros(12), gains))
    np.testing.assert_allclose(final.X_hat, 0.0, atol=1e-12)
    np.testing.assert_allclose(final.P, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    K = expected @ H.T @ np.linalg.inv(R)
    assert np.linalg.eigvals(F - K @ H).real.max() < 0


def random_covariance(seed, n=12):
    M = np.random.default_rng(seed).normal(size=(n, n))
    P = 0.1 * M @ M.T / n + 0.05 * np.eye(n)
    return jnp.asarray(0.5 * (P + P.T))


def test_ekf_vector_field_is_the_extended_kalman_bucy_filter():
    """Away from hover: x_hat' = f + P H^T R^-1 (y - H x_hat) and
    P' = F P + P F^T + Q - P H^T R^-1 H P with F the dense autodiff Jacobian, P' exactly symmetric."""
    gains = config("observer.ekf_accel_noise=0.3", "observer.ekf_measurement_noise=0.05").params()
    gains = gains.observer
    Q, R = noise_matrices(gains)

    @jax.jit
    def field_and_model(X_hat, P, u, y):
        got = kf.ExtendedKalmanFilter().vector_field(kf.KalmanState(X_hat, P), u, y, gains, MODEL)
        F = plant_jacobian(X_hat, u, MODEL)
        return got, F, plant_vector_field(X_hat, u, MODEL)

    for seed in range(3):
        X_hat, u = random_states(seed, 1)[0], random_inputs(seed, 1)[0]
        y = jnp.asarray(np.random.default_rng(seed).normal(size=4))
        P = random_covariance(seed)
        got, F, f = jax.tree.map(np.asarray, field_and_model(X_hat, P, u, y))
        P, gain = np.asarray(P), np.asarray(P) @ H.T @ np.linalg.inv(R)
        np.testing.assert_allclose(got.X_hat, f + gain @ (y - H @ X_hat), rtol=1e-12, atol=1e-12)
        expected = F @ P + P @ F.T + Q - gain @ R @ gain.T
        np.testing.assert_allclose(got.P, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(got.P, got.P.T)


@pytest.mark.parametrize("kind", ["high_gain", "ekf"])
def test_vector_field_on_a_trailing_batch_equals_each_lane(kind):
    """Lanes in trailing axes with their own states, inputs, gains and models give what each
    lane gives alone."""
    n, rng = 4, np.random.default_rng(9)
    observer = config(f"observer.kind={kind}").spec().observer
    params = config().params()

    def vary(leaf):  # each lane's numbers scaled by its own factor in [0.8, 1.2]
        leaf = jnp.broadcast_to(leaf, (n, *jnp.shape(leaf)))
        return leaf * jnp.asarray(rng.uniform(0.8, 1.2, size=leaf.shape))

    gains, model = jax.tree.map(vary, (params.observer, params.model))
    X_hat = random_states(1, n)
    states = [
        observer.initial_state(X_hat[i], jax.tree.map(lambda g: g[i], gains)) for i in range(n)
    ]
    if kind == "ekf":  # a general covariance rather than P(0) = p0^2 I
        states = [kf.KalmanState(s.X_hat, random_covariance(i)) for i, s in enumerate(states)]
    states = jax.tree.map(lambda *leaves: jnp.stack(leaves), *states)
    u, y = random_inputs(2, n), jnp.asarray(rng.normal(size=(n, 4)))

    @jax.jit
    def field(state, u, y, gains, model):
        with jax.numpy_rank_promotion("allow"):  # a batch of scalars times a batch of vectors
            return observer.vector_field(state, u, y, gains, model)

    def lanes_last(tree):
        return jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, -1), tree)

    batched = field(*lanes_last((states, u, y, gains, model)))
    for i in range(n):
        alone = field(*jax.tree.map(lambda leaf: leaf[i], (states, u, y, gains, model)))
        got = jax.tree.map(lambda leaf: leaf[..., i], batched)
        assert tree_allclose(got, alone, rtol=1e-12, atol=1e-12)


def estimation_error(trajectory):
    """|Z_hat - Z| per sample, in canonical coordinates (the same measure for every observer)."""
    Z = jax.vmap(co.to_canonical)(trajectory["X"])
    Z_hat = jax.vmap(co.to_canonical)(trajectory["X_hat"])
    return np.asarray(jnp.linalg.norm(Z_hat - Z, axis=1))


def test_ekf_covariance_stays_symmetric_positive_definite_in_the_paper_scenario():
    """The paper's scenario with its sensor noise: P is exactly symmetric and positive definite
    at every sample, and the run's dataset (quadjax.run) holds the same estimates."""
    cfg = config("observer.kind=ekf")
    result = run(cfg, save=True)
    assert not bool(result.metrics["diverged"])
    P = np.asarray(result.trajectory["observer"].P)
    assert P.shape == (cfg.spec().n_samples, 12, 12)
    np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
    assert np.linalg.eigvalsh(P).min() > 0
    ds = quadjax.run(cfg)
    np.testing.assert_array_equal(ds["X_hat"].values, result.trajectory["X_hat"])


def test_ekf_noise_free_estimation_error_decays_exponentially():
    """The paper's scenario without noise: the EKF's error vanishes at an exponential rate."""
    cfg = config("observer.kind=ekf", "sensor.noise_std=0")
    result = run(cfg, save=True)
    assert not bool(result.metrics["diverged"])
    error = estimation_error(result.trajectory)
    t = np.arange(error.size) / cfg.sensor.rate_hz
    assert error[0] > 0.3 and error[-1] < 1e-3 * error[0]
    assert np.polyfit(t[t >= 2], np.log(error[t >= 2]), 1)[0] < -0.5
    assert error[t >= 8].max() < 1e-2 * error[t <= 1].max()


def test_theorem1_refuses_other_observers():
    """Theorem 1 is the paper's observer's: other observers get a one-line refusal, not a crash."""
    with pytest.raises(NotApplicable, match="observer.kind: ekf"):
        require_paper_observer(kf.ExtendedKalmanFilter())
    require_paper_observer(ob.RiccatiObserver())
    state = kf.ExtendedKalmanFilter().initial_state(jnp.zeros(12), config().params().observer)
    with pytest.raises(NotApplicable, match="KalmanState"):
        certificate({"observer": state}, config().params())
