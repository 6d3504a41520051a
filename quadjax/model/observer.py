r"""The state observers of the closed loop (``observer.kind``) and the paper's, eqs. (7)-(8).

- :class:`RiccatiObserver` (``riccati``): the paper's high-gain observer (7) in canonical
  coordinates, its gain from the Riccati equation (8), integrated as $P = S^{-1}$;
- :class:`HighGainObserver` (``high_gain``): the same observer (7) with the classical constant
  gain that places the error poles at $-\Theta$, the steady state of (8);
- :class:`~quadjax.model.kalman.ExtendedKalmanFilter` (``ekf``): an extended Kalman-Bucy
  filter on the original model.

With $P = S^{-1}$ the differential Lyapunov equation (8)
$\dot S = -\Theta S - A^T(u) S - S A(u) + C^T C$ is equivalent to the Riccati equation
$$\dot P = \Theta P + A(u) P + P A^T(u) - P C^T C P,$$
and the observer gain $S^{-1} C^T = P C^T$ is the first column of each block of $P$: no linear
solve is needed at run time.

$S$ is block-diagonal. Because $A_1(u) = A_2(u)$, $A_3 = A_4$, all $C_i$ are alike and
$S(0) = s I$, the blocks for x and y are equal for all time, and so are those for z and psi;
we integrate one lateral 4x4 block and one vertical 2x2 block.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..settings import setting
from .coordinates import (
    LATERAL_BLOCKS,
    VERTICAL_BLOCKS,
    attitude_trig,
    canonical_in_domain,
    canonical_vector_field,
    from_canonical,
    lateral_block_superdiagonal,
    to_canonical,
    vertical_block_superdiagonal,
)
from .linalg import matrix_rows, rows, symmetric_matrix
from .plant import Attitude, QuadrotorParams


class ObserverGains(eqx.Module):
    """The observers' numeric settings (``observer.*``); each observer reads its own."""

    theta: Float[Array, ""] = setting(
        2.0, "high-gain parameter Theta of eq. (8); high_gain: its error poles, all at -Theta", gt=0
    )
    S0: Float[Array, ""] = setting(1.0, "riccati: S(0) = S0 I (not given in the paper)", gt=0)
    # The EKF's covariances (quadjax.model.kalman). Defaults: R from the paper's sensor (std 0.2
    # held over 0.01 s), P(0) about the paper's initial error, Q chosen on the paper's scenario
    # (docs/designs.md says how, and what the filter does with them).
    ekf_accel_noise: Float[Array, ""] = setting(
        0.3, "ekf: white acceleration noise on vx, vy, vz, Q = q^2 (m s^-1.5)", gt=0
    )
    ekf_angular_accel_noise: Float[Array, ""] = setting(
        0.03, "ekf: white angular-acceleration noise on the Euler rates, Q = q^2 (rad s^-1.5)",
        gt=0,
    )  # fmt: skip
    ekf_measurement_noise: Float[Array, ""] = setting(
        0.02, "ekf: measurement noise intensity, R = r^2 I (m s^0.5, rad s^0.5): samples of "
        "std s held over dt give r = s sqrt(dt)", gt=0,
    )  # fmt: skip
    ekf_initial_std: Float[Array, ""] = setting(
        0.3, "ekf: P(0) = std^2 I, the initial estimate's std (m, m/s, rad, rad/s)", gt=0
    )


class ObserverState(eqx.Module):
    Z_hat: Float[Array, "12"]  # estimate in canonical coordinates
    P_lateral: Float[Array, "4 4"]  # P = S^{-1} block shared by x and y
    P_vertical: Float[Array, "2 2"]  # P = S^{-1} block shared by z and psi


def initial_observer_state(Z_hat0: Float[Array, "12"], gains: ObserverGains) -> ObserverState:
    """Observer state at t = 0: the estimate and $P(0) = S(0)^{-1} = I / S_0$."""
    return ObserverState(
        Z_hat=Z_hat0,
        P_lateral=jnp.eye(4, dtype=Z_hat0.dtype) / gains.S0,
        P_vertical=jnp.eye(2, dtype=Z_hat0.dtype) / gains.S0,
    )


def riccati_rhs(P: Float[Array, "n n"], a: Float[Array, " n1"], theta) -> Float[Array, "n n"]:
    r"""$\dot P = \Theta P + A P + P A^T - P C^T C P$ with $C = [1, 0, \ldots, 0]$ (eq. 8 in $P = S^{-1}$).

    Equivalent to eq. (8): $\dot P = -P \dot S P$. The block $A$ is given by its superdiagonal
    ``a`` (its only nonzero entries), so that entrywise
    $\dot P_{ij} = \Theta P_{ij} + a_i P_{i+1,j} + a_j P_{i,j+1} - P_{i0} P_{j0}$ (terms past the
    last row or column are zero). The upper triangle is computed and mirrored: the result is
    exactly symmetric, which matters because the $\Theta P$ term would otherwise amplify
    round-off asymmetry of $P$ like $e^{\Theta t}$ (the antisymmetric part is unstable).
    """
    P, a = matrix_rows(P), rows(a)
    n = len(P)

    def entry(i, j):
        value = theta * P[i][j] - P[i][0] * P[j][0]
        if i + 1 < n:
            value = value + a[i] * P[i + 1][j]
        if j + 1 < n:
            value = value + a[j] * P[i][j + 1]
        return value

    return symmetric_matrix(entry, n)


def observer_gain(P: Float[Array, "n n"]) -> Float[Array, " n"]:
    r"""Observer gain $S^{-1} C^T = P C^T$ of one block: the first column of $P$."""
    return jnp.stack([row[0] for row in matrix_rows(P)])


def high_gain_observer_gain(superdiagonal: Float[Array, " n1"], theta) -> Float[Array, " n"]:
    r"""The gain $K$ of one block that puts all its error poles at $-\Theta$ (Khalil's high gain).

    For a chain $A$ with superdiagonal $(a_0, \ldots, a_{n-2})$ and $C = [1, 0, \ldots, 0]$,
    $\det(pI - A + KC) = p^n + \sum_{i<n} \bigl(\prod_{l<i} a_l\bigr) k_i\, p^{n-1-i}$, so
    $$k_i = \binom{n}{i+1} \frac{\Theta^{i+1}}{\prod_{l<i} a_l}
      \quad\text{gives}\quad \det(pI - A + KC) = (p + \Theta)^n:$$
    $(2\Theta, \Theta^2)$ for the vertical blocks, $(4\Theta, 6\Theta^2, 4\Theta^3 m/u_1,
    \Theta^4 m/u_1)$ for the lateral ones.
    """
    a = rows(superdiagonal)
    n = len(a) + 1
    gain, chain = [], 1.0
    for i in range(n):
        gain.append(math.comb(n, i + 1) * theta ** (i + 1) / chain)
        if i + 1 < n:
            chain = chain * a[i]
    return jnp.stack(jnp.broadcast_arrays(*gain))


def canonical_observer_rhs(
    Z_hat: Float[Array, "12"],
    u: Float[Array, "4"],
    y: Float[Array, "4"],
    gain_lateral: Float[Array, "4"],
    gain_vertical: Float[Array, "2"],
    model: QuadrotorParams,
) -> Float[Array, "12"]:
    r"""Observer (eq. 7, output equation $Y = C\mathcal Z$ per erratum g) with a given gain.

    $$\dot{\hat{\mathcal Z}} = A(u)\hat{\mathcal Z} + \varphi(\hat{\mathcal Z}, u)
      - K (C\hat{\mathcal Z} - Y),$$
    $K = \mathrm{diag}(K_1, K_2, K_3, K_4)$ with $K_1 = K_2$ = ``gain_lateral`` and
    $K_3 = K_4$ = ``gain_vertical`` ($S^{-1} C^T$ in the paper).
    """
    Z_hat, y = rows(Z_hat), rows(y)
    blocks = LATERAL_BLOCKS + VERTICAL_BLOCKS
    gains_per_block = (gain_lateral, gain_lateral, gain_vertical, gain_vertical)
    correction = jnp.concatenate(
        [g * (Z_hat[blk][0] - y_i) for blk, g, y_i in zip(blocks, gains_per_block, y)]
    )
    return canonical_vector_field(Z_hat, u, model) - correction


def observer_vector_field(
    state: ObserverState,
    u: Float[Array, "4"],
    y: Float[Array, "4"],
    gains: ObserverGains,
    model: QuadrotorParams,
) -> ObserverState:
    r"""The paper's observer: eq. (7) with the gain $S^{-1} C^T = P C^T$, and $P$ by eq. (8)."""
    u = rows(u)
    return ObserverState(
        Z_hat=canonical_observer_rhs(
            state.Z_hat,
            u,
            y,
            observer_gain(state.P_lateral),
            observer_gain(state.P_vertical),
            model,
        ),
        P_lateral=riccati_rhs(
            state.P_lateral, lateral_block_superdiagonal(u[0], model), gains.theta
        ),
        P_vertical=riccati_rhs(
            state.P_vertical, vertical_block_superdiagonal(state.P_vertical.dtype), gains.theta
        ),
    )


class AbstractObserver(eqx.Module):
    """A state observer of the closed loop; ``observer.kind`` names one
    (:data:`quadjax.config.choices.CHOICES`).

    Its state is any PyTree; the closed loop integrates it with the plant and reads the estimate
    through :meth:`estimate`. Its numeric settings are traced (:class:`ObserverGains`). A new
    observer is a final subclass plus its entry in the choice table; the loop never names it.
    """

    @abc.abstractmethod
    def initial_state(self, X_hat0: Float[Array, "12"], gains: ObserverGains):
        """The observer's state for the initial estimate ``X_hat0``."""

    @abc.abstractmethod
    def vector_field(self, state, u, y, gains: ObserverGains, model: QuadrotorParams):
        """Time derivative of the observer's state, given the inputs ``u`` and measurement ``y``."""

    @abc.abstractmethod
    def estimate(self, state) -> tuple[Float[Array, "12"], Attitude]:
        """The state estimate and the sines and cosines of its roll and pitch."""

    @abc.abstractmethod
    def in_domain(self, state):
        """False where the estimate cannot be used (a divergence)."""

    def bounded_part(self, state):
        r"""What of the state ``metrics.state_bound`` bounds: the estimate, not a gain or
        covariance state that legitimately grows with the design's gains (the Riccati $P$
        grows like $\Theta^{2n-1}$: entries past $10^6$ at $\Theta = 16$)."""
        return state

    def error_modes(self, gains: ObserverGains) -> dict[str, complex]:
        """The eigenvalues of the estimation error's linear dynamics (concrete gains), where
        known in closed form: the fast modes a fixed step must resolve. None by default (the
        EKF's follow its covariance)."""
        return {}


def high_gain_error_modes(gains: ObserverGains) -> dict[str, complex]:
    r"""Every block's error poles at $-\Theta$: :func:`high_gain_observer_gain` by
    construction, and the steady state of eq. (8) ($S_\Theta^{-1}C^T$ has the same binomial
    entries)."""
    return {"observer error (Theta)": complex(-float(gains.theta))}


class RiccatiObserver(AbstractObserver):
    r"""The paper's high-gain observer (eq. 7) in canonical coordinates, gain from eq. (8).

    The estimate is $\hat X = \Phi^{-1}(\hat{\mathcal Z})$; it is out of domain where
    $\Phi^{-1}$ is undefined (erratum h).
    """

    def initial_state(self, X_hat0, gains):
        return initial_observer_state(to_canonical(X_hat0), gains)

    def vector_field(self, state, u, y, gains, model):
        return observer_vector_field(state, u, y, gains, model)

    def estimate(self, state):
        return from_canonical(state.Z_hat)[0], attitude_trig(state.Z_hat)

    def in_domain(self, state):
        return canonical_in_domain(state.Z_hat)

    def bounded_part(self, state):
        return state.Z_hat

    def error_modes(self, gains):
        return high_gain_error_modes(gains)


class HighGainState(eqx.Module):
    Z_hat: Float[Array, "12"]  # estimate in canonical coordinates


class HighGainObserver(AbstractObserver):
    r"""The classical high-gain observer (Khalil) in the paper's canonical coordinates.

    Eq. (7) with the constant-structure gain of :func:`high_gain_observer_gain` in place of
    eq. (8)'s $S^{-1} C^T$:
    $$\dot{\hat{\mathcal Z}} = A(u)\hat{\mathcal Z} + \varphi(\hat{\mathcal Z}, u)
      - K_\Theta(u_1)(C\hat{\mathcal Z} - Y),$$
    where each block of $A(u) - K_\Theta(u_1) C$ has all its eigenvalues at $-\Theta$. The
    lateral gain depends on the thrust: it is computed from the current $u_1$, so the poles sit
    at $-\Theta$ at every instant (frozen-time poles; $u_1$ is the controller's, held above
    the thrust floor). At constant $u$ it is the steady state of the paper's gain (8). Its state
    is the estimate $\hat{\mathcal Z}$ alone; estimate and domain as :class:`RiccatiObserver`.
    """

    def initial_state(self, X_hat0, gains):
        return HighGainState(Z_hat=to_canonical(X_hat0))

    def vector_field(self, state, u, y, gains, model):
        u = rows(u)
        return HighGainState(
            Z_hat=canonical_observer_rhs(
                state.Z_hat,
                u,
                y,
                high_gain_observer_gain(lateral_block_superdiagonal(u[0], model), gains.theta),
                high_gain_observer_gain(vertical_block_superdiagonal(u[0].dtype), gains.theta),
                model,
            )
        )

    def estimate(self, state):
        return from_canonical(state.Z_hat)[0], attitude_trig(state.Z_hat)

    def in_domain(self, state):
        return canonical_in_domain(state.Z_hat)

    def error_modes(self, gains):
        return high_gain_error_modes(gains)
