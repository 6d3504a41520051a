r"""Extended Kalman-Bucy filter on the original 12-state model (``observer.kind: ekf``).

Not in the paper: the practitioner's default observer, a rival to its high-gain observer. The
continuous-time extended Kalman filter (Jazwinski, *Stochastic Processes and Filtering Theory*,
1970, ch. 8; Gelb, *Applied Optimal Estimation*, 1974, sec. 6.1) estimates $X$ from the paper's
measurements $Y = HX = (x, y, z, \psi)$ with the model's dynamics $\dot X = f(X, u)$ (eqs. 1-2,
:func:`~quadjax.model.plant.plant_vector_field` with the ``model`` parameters, no disturbance):

$$\dot{\hat X} = f(\hat X, u) + P H^T R^{-1} (Y - H\hat X),$$
$$\dot P = F P + P F^T + Q - P H^T R^{-1} H P, \qquad
  F = \frac{\partial f}{\partial X}(\hat X, u),$$

$Q = \mathrm{diag}(0_3, q_a^2 I_3, 0_3, q_\omega^2 I_3)$ (white acceleration and angular
acceleration noise), $R = r^2 I_4$, $P(0) = p_0^2 I$: the keys ``observer.ekf_accel_noise``,
``ekf_angular_accel_noise``, ``ekf_measurement_noise`` and ``ekf_initial_std``.

$F$ is never formed: $P F^T = (F P)^T$ is the forward-mode derivative of $f$ along each column
of $P$ (autodiff, :func:`jacobian_times`). The right-hand side of $P$ is exactly symmetric
(:func:`kalman_bucy_covariance_rhs`), so $P$ stays exactly symmetric.

With fixed steps, the largest rate of the $P$ equation at the start, $2 p_0^2 / r^2$, times the
step must stay well inside the explicit solver's stability region (RK4: below about 2.8; the
defaults give 1.1 at the default 2.5 ms step).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .coordinates import MAX_INVERTIBLE_ANGLE
from .linalg import dot, rows
from .observer import AbstractObserver, ObserverGains
from .plant import OUTPUT_INDICES, Attitude, QuadrotorParams, attitude_of, plant_vector_field

VELOCITY_INDICES = (3, 4, 5)  # vx, vy, vz: driven by the acceleration noise
RATE_INDICES = (9, 10, 11)  # phi_dot, theta_dot, psi_dot: by the angular-acceleration noise
TILT_INDICES = (6, 7)  # phi, theta


class KalmanState(eqx.Module):
    X_hat: Float[Array, "12"]  # state estimate
    P: Float[Array, "12 12"]  # error covariance, exactly symmetric


def process_noise_intensity(gains: ObserverGains) -> Float[Array, "12"]:
    r"""The diagonal of $Q = \mathrm{diag}(0_3, q_a^2 I_3, 0_3, q_\omega^2 I_3)$."""
    accel = gains.ekf_accel_noise**2
    angular = gains.ekf_angular_accel_noise**2
    zero = jnp.zeros_like(accel)
    intensity = {**dict.fromkeys(VELOCITY_INDICES, accel), **dict.fromkeys(RATE_INDICES, angular)}
    return jnp.stack([intensity.get(i, zero) for i in range(12)])


def jacobian_times(X_hat, u, model: QuadrotorParams, P):
    r"""$f(\hat X, u)$ and $(F P)^T = P F^T$, $F = \partial f / \partial X(\hat X, u)$, by autodiff.

    One linearisation of $f$ and its Jacobian-vector product mapped over the rows of $P$ (its
    columns, $P$ being symmetric): row $j$ of the result is $F P_{:, j}$. Works on trailing
    batch axes (each lane its own $F$).
    """
    f_hat, f_linear = jax.linearize(lambda X: plant_vector_field(X, u, model), X_hat)
    return f_hat, jax.vmap(f_linear)(P)


def kalman_bucy_covariance_rhs(P, PFt, process_noise, measurement_variance):
    r"""$\dot P = F P + P F^T + Q - P H^T R^{-1} H P$ (Kalman-Bucy), $H$ picking ``OUTPUT_INDICES``.

    ``PFt`` is $P F^T$, ``process_noise`` the diagonal of $Q$ and $R = $ ``measurement_variance``
    $\cdot I$; $P H^T R^{-1} H P = \sum_{k \in H} P_{:, k} P_{:, k}^T / R$. Computed as
    $M + M^T$ with $M = P F^T + \tfrac12 (Q - P H^T R^{-1} H P)$, so that the result is exactly
    symmetric.
    """
    measured_columns = tuple(P[:, k, None] for k in OUTPUT_INDICES)  # P H^T, as columns
    measured_rows = tuple(P[None, :, k] for k in OUTPUT_INDICES)  # H P, as rows
    measured = dot(measured_columns, measured_rows)
    identity = jnp.eye(len(P), dtype=P.dtype).reshape(P.shape[:2] + (1,) * (P.ndim - 2))
    half = PFt + 0.5 * (identity * process_noise[:, None] - measured / measurement_variance)
    return half + jnp.swapaxes(half, 0, 1)


def ekf_vector_field(
    state: KalmanState,
    u: Float[Array, "4"],
    y: Float[Array, "4"],
    gains: ObserverGains,
    model: QuadrotorParams,
) -> KalmanState:
    r"""The extended Kalman-Bucy filter (module docstring):
    $\dot{\hat X} = f(\hat X, u) + P H^T R^{-1}(Y - H\hat X)$ and $\dot P$ of
    :func:`kalman_bucy_covariance_rhs` with $F$ at $\hat X$."""
    measurement_variance = gains.ekf_measurement_noise**2
    X_hat, y, P_rows = rows(state.X_hat), rows(y), rows(state.P)
    f_hat, PFt = jacobian_times(state.X_hat, u, model, state.P)
    # P H^T R^-1 (Y - H X_hat): the measured columns of P weighted by the innovations
    correction = dot(
        tuple(P_rows[k] for k in OUTPUT_INDICES),
        tuple(y_k - X_hat[k] for k, y_k in zip(OUTPUT_INDICES, y)),
    )
    return KalmanState(
        X_hat=f_hat + correction / measurement_variance,
        P=kalman_bucy_covariance_rhs(
            state.P, PFt, process_noise_intensity(gains), measurement_variance
        ),
    )


def initial_covariance(gains: ObserverGains, like) -> Float[Array, "12 12"]:
    """$P(0) = p_0^2 I$ (with the batch axes of ``ekf_initial_std``)."""
    identity = jnp.eye(12, dtype=like.dtype)
    return jnp.einsum("ij,...->ij...", identity, gains.ekf_initial_std**2)


class ExtendedKalmanFilter(AbstractObserver):
    r"""The extended Kalman-Bucy filter on the original model (module docstring).

    Its state is $(\hat X, P)$. The estimate is $\hat X$ with the sines and cosines of its roll
    and pitch, clipped to $\pm$ ``MAX_INVERTIBLE_ANGLE`` as the paper's observer clips them;
    it is out of domain, as the paper's is, where $|\hat\phi|$ or $|\hat\theta|$ exceeds that
    angle (the controller divides by $\cos\hat\phi\cos\hat\theta$) or is not finite.
    """

    def initial_state(self, X_hat0, gains):
        return KalmanState(X_hat=X_hat0, P=initial_covariance(gains, X_hat0))

    def vector_field(self, state, u, y, gains, model):
        return ekf_vector_field(state, u, y, gains, model)

    def estimate(self, state) -> tuple[Float[Array, "12"], Attitude]:
        X_hat = rows(state.X_hat)
        phi, theta = (
            jnp.clip(X_hat[i], -MAX_INVERTIBLE_ANGLE, MAX_INVERTIBLE_ANGLE) for i in TILT_INDICES
        )
        return state.X_hat, attitude_of((*X_hat[:6], phi, theta, *X_hat[8:]))

    def bounded_part(self, state):
        return state.X_hat

    def in_domain(self, state):
        X_hat = rows(state.X_hat)
        return jnp.all(
            jnp.stack([jnp.abs(X_hat[i]) <= MAX_INVERTIBLE_ANGLE for i in TILT_INDICES]), axis=0
        )
