r"""Change of coordinates $\mathcal Z = \Phi(X)$ and the observer canonical form (eqs. 3-6).

Canonical state ordering (the paper's $\mathcal Z = [\mathcal Z_1, \mathcal Z_2, \mathcal Z_3,
\mathcal Z_4]$ with $\mathcal Z_{1,2} \in \mathbb R^4$ and $\mathcal Z_{3,4} \in \mathbb R^2$):

    Z = [Z11, Z12, Z13, Z14, Z21, Z22, Z23, Z24, Z31, Z32, Z41, Z42]

The two four-dimensional blocks (outputs x and y) are called *lateral*, the two
two-dimensional blocks (outputs z and psi) *vertical*.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .linalg import rows
from .plant import Attitude, QuadrotorParams

LATERAL_BLOCKS = (slice(0, 4), slice(4, 8))
VERTICAL_BLOCKS = (slice(8, 10), slice(10, 12))
MEASURED_CANONICAL_INDICES = (0, 4, 8, 10)  # C Z = (Z11, Z21, Z31, Z41) = (x, y, z, psi)

# Phi^{-1} is evaluated only where |phi|, |theta| <= this angle (rad); beyond it the
# estimate is clipped there and reported out of domain (see `from_canonical`).
MAX_INVERTIBLE_ANGLE = 0.4999 * jnp.pi


def to_canonical(X: Float[Array, "12"]) -> Float[Array, "12"]:
    r"""$\mathcal Z = \Phi(X)$ (section 3).

    $\mathcal Z_1 = (x, \dot x, s_\theta, \dot\theta c_\theta)$,
    $\mathcal Z_2 = (y, \dot y, -c_\theta s_\phi, \dot\theta s_\theta s_\phi - \dot\phi c_\theta c_\phi)$,
    $\mathcal Z_3 = (z, \dot z)$, $\mathcal Z_4 = (\psi, \dot\psi)$.
    """
    x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot = rows(X)
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    return jnp.stack(
        [
            x, vx, st, theta_dot * ct,
            y, vy, -ct * sf, theta_dot * st * sf - phi_dot * ct * cf,
            z, vz,
            psi, psi_dot,
        ]
    )  # fmt: skip


def canonical_in_domain(Z: Float[Array, "12"]) -> Bool[Array, ""]:
    r"""Whether $\Phi^{-1}$ is defined at $\mathcal Z$ (erratum h).

    $\Phi^{-1}$ needs $|\theta|, |\phi| < \pi/2$, i.e. $\mathcal Z_{13}^2 + \mathcal Z_{23}^2 < 1$;
    we require the margin $|\theta|, |\phi| \le$ ``MAX_INVERTIBLE_ANGLE``.
    """
    Z = rows(Z)
    s_max = jnp.sin(MAX_INVERTIBLE_ANGLE)
    sin_theta = Z[2]
    cos_theta = jnp.sqrt(jnp.maximum(1.0 - sin_theta**2, 0.0))
    return (jnp.abs(sin_theta) <= s_max) & (jnp.abs(Z[6]) <= s_max * cos_theta)


def attitude_trig(Z: Float[Array, "12"]) -> Attitude:
    r"""The sines and cosines of the attitude encoded in $\mathcal Z$, clipped to the domain.

    $s_\theta = \mathcal Z_{13}$, $c_\theta = \sqrt{1 - s_\theta^2}$, $s_\phi = -\mathcal Z_{23}/c_\theta$,
    $c_\phi = \sqrt{1 - s_\phi^2}$: the sines and cosines of $\Phi^{-1}$'s angles without any
    trigonometric function.
    """
    Z = rows(Z)
    s_max = jnp.sin(MAX_INVERTIBLE_ANGLE)
    st = jnp.clip(Z[2], -s_max, s_max)
    ct = jnp.sqrt(1.0 - st**2)
    sf = jnp.clip(-Z[6] / ct, -s_max, s_max)
    return Attitude(s_phi=sf, c_phi=jnp.sqrt(1.0 - sf**2), s_theta=st, c_theta=ct)


def from_canonical(Z: Float[Array, "12"]) -> tuple[Float[Array, "12"], Bool[Array, ""]]:
    r"""$X = \Phi^{-1}(\mathcal Z)$ (section 3), guarded (erratum h).

    $\theta = \arcsin \mathcal Z_{13}$, $\phi = \arcsin(-\mathcal Z_{23}/c_\theta)$,
    $\dot\theta = \mathcal Z_{14}/c_\theta$,
    $\dot\phi = (\dot\theta s_\theta s_\phi - \mathcal Z_{24})/(c_\theta c_\phi)$.

    Returns ``(X, in_domain)``. Outside the domain the sines are clipped to
    $\pm\sin(\text{MAX\_INVERTIBLE\_ANGLE})$, so X stays finite; callers must act on
    ``in_domain`` (the closed loop flags the trajectory as diverged).
    """
    Z = rows(Z)
    sf, cf, st, ct = attitude_trig(Z)
    theta, phi = jnp.arcsin(st), jnp.arcsin(sf)
    theta_dot = Z[3] / ct
    phi_dot = (theta_dot * st * sf - Z[7]) / (ct * cf)
    X = jnp.stack(
        [Z[0], Z[4], Z[8], Z[1], Z[5], Z[9], phi, theta, Z[10], phi_dot, theta_dot, Z[11]]
    )
    return X, canonical_in_domain(Z)


def lateral_block_superdiagonal(u1: Float[Array, ""], model: QuadrotorParams) -> Float[Array, "3"]:
    r"""$A_1(u) = A_2(u)$ of eqs. (3)-(4), corrected (erratum a), as its superdiagonal $(1, u_1/m, 1)$.

    The printed matrix puts $u_1/m$ in row 1; since $\dot{\mathcal Z}_{12} = (u_1/m)\mathcal
    Z_{13}$ it belongs to row 2, column 3:
    $A_1 = [[0,1,0,0],[0,0,u_1/m,0],[0,0,0,1],[0,0,0,0]]$. Every other entry is zero, so the
    blocks are stored and multiplied as superdiagonals (see :func:`shift_matrix`).
    """
    one = jnp.ones_like(u1)
    return jnp.stack([one, u1 / model.m, one])


def vertical_block_superdiagonal(dtype=None) -> Float[Array, "1"]:
    r"""$A_3 = A_4 = [[0, 1], [0, 0]]$ of eq. (5), as its superdiagonal (in ``dtype``; None: the
    default float)."""
    return jnp.ones(1, dtype)


def shift_matrix(superdiagonal: Float[Array, " n1"]) -> Float[Array, "n n"]:
    """The dense matrix whose only nonzero entries are ``superdiagonal`` (just above the diagonal)."""
    return jnp.diag(superdiagonal, k=1)


def shift_matvec(superdiagonal: Float[Array, " n1"], z: Float[Array, " n"]) -> Float[Array, " n"]:
    r"""``shift_matrix(superdiagonal) @ z`` without the zeros: $(a_0 z_1, \ldots, a_{n-2} z_{n-1}, 0)$."""
    z = rows(z)
    return jnp.concatenate([superdiagonal * jnp.stack(z[1:]), jnp.zeros_like(z[0])[None]])


def lateral_block_matrix(u1: Float[Array, ""], model: QuadrotorParams) -> Float[Array, "4 4"]:
    """$A_1(u) = A_2(u)$ as a dense matrix (see :func:`lateral_block_superdiagonal`)."""
    return shift_matrix(lateral_block_superdiagonal(u1, model))


def vertical_block_matrix() -> Float[Array, "2 2"]:
    """$A_3 = A_4$ as a dense matrix (see :func:`vertical_block_superdiagonal`)."""
    return shift_matrix(vertical_block_superdiagonal())


def canonical_matrix(u1: Float[Array, ""], model: QuadrotorParams) -> Float[Array, "12 12"]:
    r"""$A(u) = \mathrm{diag}(A_1(u), A_2(u), A_3, A_4)$ of eq. (6)."""
    lateral, vertical = lateral_block_matrix(u1, model), vertical_block_matrix()
    A = jnp.zeros((12, 12), dtype=lateral.dtype)
    for block in LATERAL_BLOCKS:
        A = A.at[block, block].set(lateral)
    for block in VERTICAL_BLOCKS:
        A = A.at[block, block].set(vertical)
    return A


def output_matrix() -> Float[Array, "4 12"]:
    r"""$C = \mathrm{diag}(C_1, C_2, C_3, C_4)$, $C_i = [1, 0, \ldots]$: $Y = C\mathcal Z$ (erratum g)."""
    return jnp.eye(12)[jnp.array(MEASURED_CANONICAL_INDICES)]


def canonical_nonlinearity(
    Z: Float[Array, "12"], u: Float[Array, "4"], model: QuadrotorParams
) -> Float[Array, "12"]:
    r"""$\varphi(\mathcal Z, u)$ of eqs. (3)-(6); nonzero only in the last row of each block.

    $$\varphi_{14} = \ddot\theta c_\theta - \dot\theta^2 s_\theta,\quad
      \varphi_{24} = \ddot\theta s_\theta s_\phi - \ddot\phi c_\theta c_\phi
        + (\dot\theta^2 + \dot\phi^2) c_\theta s_\phi + 2\dot\theta\dot\phi s_\theta c_\phi,$$
    $$\varphi_{32} = -g + c_\theta c_\phi u_1/m, \quad \varphi_{42} = a_3\dot\phi\dot\theta + b_3 u_4,$$
    with $\ddot\phi = a_1\dot\theta\dot\psi + b_1 u_2$, $\ddot\theta = a_2\dot\phi\dot\psi + b_2 u_3$
    from the model, and the angles and rates from $\Phi^{-1}(\mathcal Z)$.
    """
    Z, u = rows(Z), rows(u)
    X, _ = from_canonical(Z)
    phi_dot, theta_dot, psi_dot = rows(X)[9:12]
    a1, a2, a3 = model.a_coeffs
    b1, b2, b3 = model.b_coeffs
    sf, cf, st, ct = attitude_trig(Z)
    phi_ddot = a1 * theta_dot * psi_dot + b1 * u[1]
    theta_ddot = a2 * phi_dot * psi_dot + b2 * u[2]
    phi14 = theta_ddot * ct - theta_dot**2 * st
    phi24 = (
        theta_ddot * st * sf
        - phi_ddot * ct * cf
        + (theta_dot**2 + phi_dot**2) * ct * sf
        + 2 * theta_dot * phi_dot * st * cf
    )
    phi32 = -model.g + ct * cf * u[0] / model.m
    phi42 = a3 * phi_dot * theta_dot + b3 * u[3]
    zero = jnp.zeros_like(phi14)
    return jnp.stack([zero, zero, zero, phi14, zero, zero, zero, phi24, zero, phi32, zero, phi42])


def canonical_vector_field(
    Z: Float[Array, "12"], u: Float[Array, "4"], model: QuadrotorParams
) -> Float[Array, "12"]:
    r"""$\dot{\mathcal Z} = A(u)\mathcal Z + \varphi(\mathcal Z, u)$, eq. (6), using the block structure."""
    Z, u = rows(Z), rows(u)
    lateral = lateral_block_superdiagonal(u[0], model)
    vertical = vertical_block_superdiagonal(jnp.result_type(u[0]))
    linear = jnp.concatenate(
        [shift_matvec(lateral, Z[block]) for block in LATERAL_BLOCKS]
        + [shift_matvec(vertical, Z[block]) for block in VERTICAL_BLOCKS]
    )
    return linear + canonical_nonlinearity(Z, u, model)
