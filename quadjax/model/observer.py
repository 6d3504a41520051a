r"""High-gain observer (eq. 7) with its Riccati gain equation (eq. 8, integrated as $P = S^{-1}$).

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

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..settings import Choice, setting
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
from .linalg import matrix_rows, rows
from .plant import Attitude, QuadrotorParams


class ObserverGains(eqx.Module):
    theta: Float[Array, ""] = setting(2.0, "high-gain parameter Theta of eq. (8)", gt=0)
    S0: Float[Array, ""] = setting(1.0, "S(0) = S0 I (not given in the paper)", gt=0)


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

    upper = {(i, j): entry(i, j) for i in range(n) for j in range(i, n)}
    return jnp.stack([jnp.stack([upper[min(i, j), max(i, j)] for j in range(n)]) for i in range(n)])


def observer_gain(P: Float[Array, "n n"]) -> Float[Array, " n"]:
    r"""Observer gain $S^{-1} C^T = P C^T$ of one block: the first column of $P$."""
    return jnp.stack([row[0] for row in matrix_rows(P)])


def observer_vector_field(
    state: ObserverState,
    u: Float[Array, "4"],
    y: Float[Array, "4"],
    gains: ObserverGains,
    model: QuadrotorParams,
) -> ObserverState:
    r"""Observer (eq. 7, output equation $Y = C\mathcal Z$ per erratum g) and its gain (eq. 8).

    $$\dot{\hat{\mathcal Z}} = A(u)\hat{\mathcal Z} + \varphi(\hat{\mathcal Z}, u)
      - S^{-1} C^T (C\hat{\mathcal Z} - Y).$$
    """
    Z_hat, u, y = rows(state.Z_hat), rows(u), rows(y)
    gain_lateral = observer_gain(state.P_lateral)
    gain_vertical = observer_gain(state.P_vertical)
    blocks = LATERAL_BLOCKS + VERTICAL_BLOCKS
    gains_per_block = (gain_lateral, gain_lateral, gain_vertical, gain_vertical)
    correction = jnp.concatenate(
        [g * (Z_hat[blk][0] - y_i) for blk, g, y_i in zip(blocks, gains_per_block, y)]
    )
    Z_hat_dot = canonical_vector_field(Z_hat, u, model) - correction
    return ObserverState(
        Z_hat=Z_hat_dot,
        P_lateral=riccati_rhs(
            state.P_lateral, lateral_block_superdiagonal(u[0], model), gains.theta
        ),
        P_vertical=riccati_rhs(state.P_vertical, vertical_block_superdiagonal(), gains.theta),
    )


OBSERVERS: dict[str, type] = {}  # name -> class, filled by subclassing


class AbstractObserver(Choice, eqx.Module):
    """A state observer of the closed loop; ``observer.kind`` names it.

    Its state is any PyTree; the closed loop integrates it with the plant and reads the estimate
    through :meth:`estimate`. A subclass with a ``name`` is registered in :data:`OBSERVERS` and
    becomes a valid value of ``observer.kind``.
    """

    registry = OBSERVERS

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


class RiccatiObserver(AbstractObserver):
    r"""The paper's high-gain observer (eq. 7) in canonical coordinates, gain from eq. (8).

    The estimate is $\hat X = \Phi^{-1}(\hat{\mathcal Z})$; it is out of domain where
    $\Phi^{-1}$ is undefined (erratum h).
    """

    name = "riccati"

    def initial_state(self, X_hat0, gains):
        return initial_observer_state(to_canonical(X_hat0), gains)

    def vector_field(self, state, u, y, gains, model):
        return observer_vector_field(state, u, y, gains, model)

    def estimate(self, state):
        return from_canonical(state.Z_hat)[0], attitude_trig(state.Z_hat)

    def in_domain(self, state):
        return canonical_in_domain(state.Z_hat)
