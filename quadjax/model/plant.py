r"""Quadrotor rigid-body model (paper section 2, eqs. 1-2) and its rotor model.

State ordering used everywhere in quadjax (the paper's $X = [\xi, \dot\xi, \eta, \dot\eta]$):

    X = [x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]

Inputs $u = [T, \tau_\phi, \tau_\theta, \tau_\psi]$ (total thrust and airframe torques).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..settings import setting
from .linalg import rows

STATE_NAMES = (
    "x", "y", "z", "vx", "vy", "vz",
    "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot",
)  # fmt: skip
INPUT_NAMES = ("T", "tau_phi", "tau_theta", "tau_psi")
OUTPUT_NAMES = ("x", "y", "z", "psi")
OUTPUT_INDICES = (0, 1, 2, 8)


class QuadrotorParams(eqx.Module):
    """Physical parameters of a quadrotor (all leaves, so they can be swept and differentiated).

    The same type describes the true plant (``plant.*``) and the model the observer and
    controller believe in (``model.*``); they differ under model mismatch.
    """

    g: Float[Array, ""] = setting(9.81, "gravity (m/s^2)", gt=0)
    m: Float[Array, ""] = setting(0.56, "mass (kg)", gt=0)
    d: Float[Array, ""] = setting(0.21, "rotor arm length (m)", gt=0)
    Ix: Float[Array, ""] = setting(0.0142, "inertia about body x (kg m^2)", gt=0)
    Iy: Float[Array, ""] = setting(0.0142, "inertia about body y (kg m^2)", gt=0)
    Iz: Float[Array, ""] = setting(0.0284, "inertia about body z (kg m^2)", gt=0)
    # b and kappa are not in the paper: typical values for a vehicle of this size.
    b: Float[Array, ""] = setting(2.98e-6, "rotor thrust coefficient, f_i = b w_i^2 (N s^2)", gt=0)
    kappa: Float[Array, ""] = setting(
        1.14e-7, "rotor drag-torque coefficient, Q_i = kappa w_i^2 (N m s^2)", gt=0
    )

    @property
    def a_coeffs(self) -> tuple[Float[Array, ""], ...]:
        r"""$(a_1, a_2, a_3) = ((I_y-I_z)/I_x, (I_z-I_x)/I_y, (I_x-I_y)/I_z)$ of eq. (1)."""
        return (
            (self.Iy - self.Iz) / self.Ix,
            (self.Iz - self.Ix) / self.Iy,
            (self.Ix - self.Iy) / self.Iz,
        )

    @property
    def b_coeffs(self) -> tuple[Float[Array, ""], ...]:
        r"""$(b_1, b_2, b_3) = (1/I_x, 1/I_y, 1/I_z)$ of eq. (1)."""
        return (1 / self.Ix, 1 / self.Iy, 1 / self.Iz)


class Disturbance(eqx.Module):
    """External force and torque acting on the true plant only (wind, payload, ...).

    Not part of the paper's model: the observer and controller do not know it.
    """

    force_x: Float[Array, ""] = setting(0.0, "inertial-frame force along x (N)")
    force_y: Float[Array, ""] = setting(0.0, "inertial-frame force along y (N)")
    force_z: Float[Array, ""] = setting(0.0, "inertial-frame force along z (N)")
    torque_phi: Float[Array, ""] = setting(0.0, "torque on phi (N m)")
    torque_theta: Float[Array, ""] = setting(0.0, "torque on theta (N m)")
    torque_psi: Float[Array, ""] = setting(0.0, "torque on psi (N m)")

    @property
    def force(self) -> Float[Array, "3"]:
        return jnp.stack([self.force_x, self.force_y, self.force_z])

    @property
    def torque(self) -> Float[Array, "3"]:
        return jnp.stack([self.torque_phi, self.torque_theta, self.torque_psi])


class Attitude(NamedTuple):
    """Sines and cosines of roll and pitch: all that the model uses of these two angles."""

    s_phi: Float[Array, ""]
    c_phi: Float[Array, ""]
    s_theta: Float[Array, ""]
    c_theta: Float[Array, ""]


def attitude_of(X: Float[Array, "12"]) -> Attitude:
    """The :class:`Attitude` of a state (computing its sines and cosines)."""
    phi, theta = rows(X)[6:8]
    return Attitude(jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta))


def times_e3(value) -> Float[Array, "3"]:
    """$v\\,e_3 = (0, 0, v)$."""
    zero = jnp.zeros_like(value)
    return jnp.stack([zero, zero, value])


def thrust_direction(att: Attitude) -> Float[Array, "3"]:
    r"""Unit thrust direction $w(\eta) = (s_\theta, -c_\theta s_\phi, c_\theta c_\phi)$.

    It is the third column of the rotation matrix $R(\eta)$ of section 2, so that
    $\ddot\xi = (u_1/m)\,w - g e_3$ (eq. 1).
    """
    return jnp.stack([att.s_theta, -att.c_theta * att.s_phi, att.c_theta * att.c_phi])


def rotation_matrix(eta: Float[Array, "3"]) -> Float[Array, "3 3"]:
    r"""Body-to-inertial rotation $R(\eta)$ of section 2 (rotations about x, new y, new z)."""
    phi, theta, psi = rows(eta)
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.array(
        [
            [cp * ct, -sp * ct, st],
            [cp * st * sf + sp * cf, -sp * st * sf + cp * cf, -ct * sf],
            [-cp * st * cf + sp * sf, sp * st * cf + cp * sf, ct * cf],
        ]
    )


def plant_vector_field(
    X: Float[Array, "12"],
    u: Float[Array, "4"],
    params: QuadrotorParams,
    disturbance: Disturbance | None = None,
) -> Float[Array, "12"]:
    r"""Quadrotor dynamics, eqs. (1)-(2).

    $$\ddot\xi = -g e_3 + w(\eta)\,u_1/m, \qquad
      \ddot\phi = a_1\dot\theta\dot\psi + b_1 u_2,\;
      \ddot\theta = a_2\dot\phi\dot\psi + b_2 u_3,\;
      \ddot\psi = a_3\dot\theta\dot\phi + b_3 u_4.$$

    An optional :class:`Disturbance` adds $F/m$ to $\ddot\xi$ and $b_i\tau_{d,i}$ to $\ddot\eta$.
    """
    X, u = rows(X), rows(u)
    phi_dot, theta_dot, psi_dot = X[9:12]
    a1, a2, a3 = params.a_coeffs
    b1, b2, b3 = params.b_coeffs
    accel = thrust_direction(attitude_of(X)) * u[0] / params.m - times_e3(params.g)
    angular_accel = jnp.stack(
        [
            a1 * theta_dot * psi_dot + b1 * u[1],
            a2 * phi_dot * psi_dot + b2 * u[2],
            a3 * theta_dot * phi_dot + b3 * u[3],
        ]
    )
    if disturbance is not None:
        accel = accel + disturbance.force / params.m
        angular_accel = angular_accel + jnp.stack(params.b_coeffs) * disturbance.torque
    return jnp.concatenate([jnp.stack(X[3:6]), accel, jnp.stack(X[9:12]), angular_accel])


def rotor_mixer(params: QuadrotorParams) -> Float[Array, "4 4"]:
    r"""Matrix $M$ with $u = M\,[\omega_1^2, \ldots, \omega_4^2]$ (section 2).

    $T = b\sum\omega_i^2$, $\tau_\phi = d\,b(\omega_2^2-\omega_4^2)$,
    $\tau_\theta = d\,b(\omega_3^2-\omega_1^2)$,
    $\tau_\psi = \kappa(\omega_2^2+\omega_4^2-\omega_1^2-\omega_3^2)$.

    Note: the paper prints $\tau_\psi = (f_2+f_4-f_1-f_3)\kappa$ with $f_i = b\omega_i^2$, which
    contradicts its own reactive torque $Q_i = \kappa\omega_i^2$ (the units differ by b). We
    follow $Q_i = \kappa\omega_i^2$, so $\kappa$ is the usual drag-torque coefficient.
    """
    b, d, k = params.b, params.d, params.kappa
    zero = jnp.zeros_like(b)
    return jnp.array(
        [
            [b, b, b, b],
            [zero, d * b, zero, -d * b],
            [-d * b, zero, d * b, zero],
            [-k, k, -k, k],
        ]
    )


def inputs_from_rotor_speeds(omega: Float[Array, "4"], params: QuadrotorParams):
    """Thrust and torques $u$ produced by rotor speeds $\\omega$ (rad/s), section 2."""
    return rotor_mixer(params) @ omega**2


def rotor_speeds_from_inputs(u: Float[Array, "4"], params: QuadrotorParams):
    r"""Inverse rotor model: the rotor speeds (rad/s) that produce $u$.

    Returns ``(omega, feasible)``; ``feasible`` is False where some $\omega_i^2 < 0$ would be
    needed (a rotor would have to spin backwards), and those speeds are reported as 0.
    """
    omega_sq = jnp.linalg.solve(rotor_mixer(params), u)
    return jnp.sqrt(jnp.maximum(omega_sq, 0.0)), jnp.all(omega_sq >= 0.0)
