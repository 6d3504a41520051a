r"""Quadrotor rigid-body model (paper section 2, eqs. 1-2), its rotor model and its actuators.

State ordering used everywhere in quadjax (the paper's $X = [\xi, \dot\xi, \eta, \dot\eta]$):

    X = [x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]

Inputs $u = [T, \tau_\phi, \tau_\theta, \tau_\psi]$ (total thrust and airframe torques).

The paper's vehicle receives the commanded $u$ at once and without limit
(:class:`IdealActuators`, ``plant.actuators: ideal``). The other actuators pass it through the
rotors: the rotor mixer, speed limits and, for :class:`LaggedActuators`, first-order motors. They
and the linear drag (:class:`LinearDrag`) are not in the paper's model, so the observer and
controller do not know them.
"""

from __future__ import annotations

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..settings import setting
from .linalg import dot, matrix_rows, rows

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
    controller believe in (``model.*``); they differ under model mismatch. The rotor limits and
    the motors' time constant act only through the actuator model ``plant.actuators`` selects
    (:class:`AbstractActuators`; the ideal ones use none of them), the drag only through
    ``plant.aerodynamics`` (:class:`AbstractAerodynamics`). The observer and controller know
    none of them: these
    :attr:`PLANT_ONLY` fields are not ``model.*`` keys, the model's copies are the plant's.
    """

    PLANT_ONLY: ClassVar[tuple[str, ...]] = ("omega_min", "omega_max", "motor_tau", "drag")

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
    # Not in the paper's model: the true vehicle's only (PLANT_ONLY). A 0.56 kg vehicle with
    # b = 2.98e-6 hovers at sqrt(m g / 4b) = 677 rad/s: 1200 rad/s is 1.77 times that, a
    # thrust-to-weight ratio of 3.1; idle 0 as in RotorPy (the rotors may stop, not reverse).
    omega_min: Float[Array, ""] = setting(
        0.0, "lowest rotor speed of limited and lagged actuators (rad/s)", ge=0
    )
    omega_max: Float[Array, ""] = setting(
        1200.0, "highest rotor speed of limited and lagged actuators (rad/s)", gt=0
    )
    motor_tau: Float[Array, ""] = setting(
        0.02, "time constant of lagged actuators' motors, keep it above sim.dt (s)", gt=0
    )
    drag: Float[Array, ""] = setting(
        0.0, "linear aerodynamic drag, force -drag * velocity, with aerodynamics linear (N s/m)",
        ge=0,
    )  # fmt: skip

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
    # Dryden gusts (quadjax.model.wind), felt through the drag of plant.aerodynamics: linear.
    gust_intensity: Float[Array, ""] = setting(
        0.0, "Dryden gust intensity sigma, each component's std (m/s); needs aerodynamics linear",
        ge=0,
    )  # fmt: skip
    gust_length_scale: Float[Array, ""] = setting(20.0, "Dryden gust length scale L (m)", gt=0)
    gust_airspeed: Float[Array, ""] = setting(
        5.0, "airspeed V that turns the gust field into time, time scale L/V (m/s)", gt=0
    )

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


def measured_output(X) -> Float[Array, "4"]:
    r"""The measured outputs $Y = (x, y, z, \psi)$ of a state, before noise."""
    X = rows(X)
    return jnp.stack([X[i] for i in OUTPUT_INDICES])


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


def aerodynamic_drag(velocity: Float[Array, "3"], drag, wind=None) -> Float[Array, "3"]:
    r"""Linear aerodynamic drag on the airframe, $F_D = -D\,(\dot\xi - w)$ ($D$: ``plant.drag``;
    $w$: the wind's velocity, zero if None)."""
    airspeed = velocity if wind is None else velocity - wind
    return -drag * airspeed


def plant_vector_field(
    X: Float[Array, "12"],
    u: Float[Array, "4"],
    params: QuadrotorParams,
    disturbance: Disturbance | None = None,
    drag=None,
    wind=None,
) -> Float[Array, "12"]:
    r"""Quadrotor dynamics, eqs. (1)-(2).

    $$\ddot\xi = -g e_3 + w(\eta)\,u_1/m, \qquad
      \ddot\phi = a_1\dot\theta\dot\psi + b_1 u_2,\;
      \ddot\theta = a_2\dot\phi\dot\psi + b_2 u_3,\;
      \ddot\psi = a_3\dot\theta\dot\phi + b_3 u_4.$$

    An optional :class:`Disturbance` adds $F/m$ to $\ddot\xi$ and $b_i\tau_{d,i}$ to $\ddot\eta$;
    an optional ``drag`` coefficient $D$ adds :func:`aerodynamic_drag` $/m$ to $\ddot\xi$ (not in
    the paper), in a ``wind`` of the given velocity (inertial frame, m/s).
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
    if drag is not None:
        accel = accel + aerodynamic_drag(jnp.stack(X[3:6]), drag, wind) / params.m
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


def inputs_from_squared_speeds(omega_sq: Float[Array, "4"], params: QuadrotorParams):
    r"""Thrust and torques $u = M\,\omega^2$ (:func:`rotor_mixer`) of squared rotor speeds."""
    return jnp.stack([dot(row, omega_sq) for row in matrix_rows(rotor_mixer(params))])


def inputs_from_rotor_speeds(omega: Float[Array, "4"], params: QuadrotorParams):
    """Thrust and torques $u$ produced by rotor speeds $\\omega$ (rad/s), section 2."""
    return inputs_from_squared_speeds(omega**2, params)


def squared_speeds_from_inputs(u: Float[Array, "4"], params: QuadrotorParams):
    r"""$\omega^2 = M^{-1} u$, the inverse of :func:`rotor_mixer` in closed form:

    $$\omega_{1,3}^2 = \frac{T}{4b} \mp \frac{\tau_\theta}{2db} - \frac{\tau_\psi}{4\kappa},
      \qquad
      \omega_{2,4}^2 = \frac{T}{4b} \pm \frac{\tau_\phi}{2db} + \frac{\tau_\psi}{4\kappa}.$$

    Some $\omega_i^2$ are negative where $u$ needs a rotor to spin backwards.
    """
    T, tau_phi, tau_theta, tau_psi = rows(u)
    b, d, k = params.b, params.d, params.kappa
    collective, yaw = T / (4 * b), tau_psi / (4 * k)
    roll, pitch = tau_phi / (2 * d * b), tau_theta / (2 * d * b)
    return jnp.stack(
        [collective - pitch - yaw, collective + roll + yaw, collective + pitch - yaw,
         collective - roll + yaw]
    )  # fmt: skip


def rotor_speeds_from_inputs(u: Float[Array, "4"], params: QuadrotorParams):
    r"""Inverse rotor model: the rotor speeds (rad/s) that produce $u$.

    Returns ``(omega, feasible)``; ``feasible`` is False where some $\omega_i^2 < 0$ would be
    needed (a rotor would have to spin backwards), and those speeds are reported as 0.
    """
    omega_sq = squared_speeds_from_inputs(u, params)
    return jnp.sqrt(jnp.maximum(omega_sq, 0.0)), jnp.all(omega_sq >= 0.0, axis=0)


def clip_squared_speeds(omega_sq: Float[Array, "4"], plant: QuadrotorParams):
    r"""Rotor speed limits: $\mathrm{clip}(\omega_i^2, \omega_{min}^2, \omega_{max}^2)$ per rotor,
    and whether some rotor is at a limit ($\omega_i^2$ outside the interval)."""
    low, high = plant.omega_min**2, plant.omega_max**2
    clipped = jnp.clip(omega_sq, low, high)
    return clipped, jnp.any((omega_sq < low) | (omega_sq > high), axis=0)


def squared_speed_excess(omega_sq: Float[Array, "4"], plant: QuadrotorParams):
    r"""$\sum_i [\max(\omega_i^2 - \omega_{max}^2, 0) + \max(\omega_{min}^2 - \omega_i^2, 0)]
    / \omega_{max}^2$: how far squared speeds ``omega_sq`` (rotors in the first axis) lie beyond
    the plant's limits, in units of $\omega_{max}^2$. Zero inside the limits, growing linearly
    outside: unlike the indicator of a limit, its derivative pushes a command back inside."""
    low, high = plant.omega_min**2, plant.omega_max**2
    beyond = jnp.maximum(omega_sq - high, 0.0) + jnp.maximum(low - omega_sq, 0.0)
    return jnp.sum(beyond, axis=0) / high


def commanded_squared_speeds(u, plant: QuadrotorParams, model: QuadrotorParams):
    r"""The squared rotor speeds a command $u$ gets: the flight computer allocates it with the
    mixer it believes in, $M_{model}^{-1} u$ (:func:`squared_speeds_from_inputs`), and the
    rotors reach those speeds within their limits (:func:`clip_squared_speeds` of the plant).
    Returns them and whether some rotor is at a limit."""
    return clip_squared_speeds(squared_speeds_from_inputs(u, model), plant)


def _sqrt_at_zero_safe(x):
    """$\\sqrt{x}$ for $x \\ge 0$ whose derivative at 0 is 0 (not infinite, which would turn a
    clipped rotor's zero derivative into a NaN gradient)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def motor_lag(omega_cmd: Float[Array, "4"], omega: Float[Array, "4"], plant: QuadrotorParams):
    r"""First-order motors: $\dot\omega_i = (\omega_{cmd,i} - \omega_i)/\tau_m$
    ($\tau_m$: ``plant.motor_tau``), so a step of the command is followed as
    $1 - e^{-t/\tau_m}$."""
    return (omega_cmd - omega) / plant.motor_tau


class AbstractActuators(eqx.Module):
    """How the controller's commanded $u$ reaches the rigid body; ``plant.actuators`` names one
    (:data:`quadjax.config.choices.CHOICES`).

    Its methods take one trajectory's arrays or a batch in trailing axes; ``omega`` is the
    rotors' state (None without one), ``plant`` the true vehicle, ``model`` what the flight
    computer believes.
    """

    has_rotor_states: eqx.AbstractClassVar[bool]  # the rotor speeds are states of the plant

    def initial_rotor_speeds(self, plant: QuadrotorParams, model: QuadrotorParams):
        """The rotor states at t = 0 (None without rotor states)."""
        return None

    @abc.abstractmethod
    def delivered_inputs(self, u, omega, plant, model) -> Float[Array, "4"]:
        """The thrust and torques the rigid body receives for the command ``u``."""

    def rotor_acceleration(self, u, omega, plant, model):
        r"""$\dot\omega$ of the rotor states (None without rotor states)."""
        return None

    def saturated(self, u, plant, model):
        """Whether the command ``u`` puts some rotor at a speed limit."""
        return jnp.zeros(jnp.shape(u)[1:], bool)

    def saturation_excess(self, u, plant, model):
        """How far the command ``u`` asks beyond the speed limits (0 for unlimited rotors)."""
        return jnp.zeros(jnp.shape(u)[1:], jnp.result_type(u))


class IdealActuators(AbstractActuators):
    """The paper's vehicle: $u$ is delivered at once and without limit."""

    has_rotor_states: ClassVar[bool] = False

    def delivered_inputs(self, u, omega, plant, model):
        return u


class LimitedActuators(AbstractActuators):
    r"""Instant rotors with speed limits: the body receives $M_{plant}\,\omega^2$ of the
    clipped commanded speeds (:func:`commanded_squared_speeds`)."""

    has_rotor_states: ClassVar[bool] = False

    def delivered_inputs(self, u, omega, plant, model):
        return inputs_from_squared_speeds(commanded_squared_speeds(u, plant, model)[0], plant)

    def saturated(self, u, plant, model):
        return commanded_squared_speeds(u, plant, model)[1]

    def saturation_excess(self, u, plant, model):
        return squared_speed_excess(squared_speeds_from_inputs(u, model), plant)


class LaggedActuators(AbstractActuators):
    r"""Rotor speeds as states (:func:`motor_lag`) following the clipped commanded speeds; the
    body receives $M_{plant}\,\omega^2$ of the rotors' actual speeds. They start at the
    commanded speeds of the model's hover thrust $m g$ (no torque)."""

    has_rotor_states: ClassVar[bool] = True

    def initial_rotor_speeds(self, plant, model):
        zero = jnp.zeros_like(model.m)
        hover = jnp.stack([model.m * model.g, zero, zero, zero])
        return _sqrt_at_zero_safe(commanded_squared_speeds(hover, plant, model)[0])

    def delivered_inputs(self, u, omega, plant, model):
        return inputs_from_rotor_speeds(omega, plant)

    def rotor_acceleration(self, u, omega, plant, model):
        omega_cmd = _sqrt_at_zero_safe(commanded_squared_speeds(u, plant, model)[0])
        return motor_lag(omega_cmd, omega, plant)

    def saturated(self, u, plant, model):
        return commanded_squared_speeds(u, plant, model)[1]

    def saturation_excess(self, u, plant, model):
        return squared_speed_excess(squared_speeds_from_inputs(u, model), plant)


class AbstractAerodynamics(eqx.Module):
    """The aerodynamic force on the airframe; ``plant.aerodynamics`` names one
    (:data:`quadjax.config.choices.CHOICES`).

    A static choice, so that the paper's vehicle (:class:`NoAerodynamics`) compiles to the very
    program it always did (a traced zero drag would give the same numbers only to rounding: XLA
    fuses the loop differently).
    """

    feels_wind: eqx.AbstractClassVar[bool]  # the Dryden gusts act through this force

    @abc.abstractmethod
    def drag_coefficient(self, plant: QuadrotorParams):
        """The ``drag`` argument of :func:`plant_vector_field` (None: no aerodynamic force)."""


class NoAerodynamics(AbstractAerodynamics):
    """The paper's vehicle: no aerodynamic force (``plant.drag`` is not used)."""

    feels_wind: ClassVar[bool] = False

    def drag_coefficient(self, plant):
        return None


class LinearDrag(AbstractAerodynamics):
    """:func:`aerodynamic_drag` with the coefficient ``plant.drag``, in the Dryden gusts."""

    feels_wind: ClassVar[bool] = True

    def drag_coefficient(self, plant):
        return plant.drag
