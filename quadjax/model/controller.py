r"""Dynamic sliding-mode controller (paper section 4, eqs. 9-24, corrected per ERRATA b, e, f).

The thrust passes through a double integrator (eq. 9, $\ddot u_1 = \bar u_1$), so that the
position $\xi$ has relative degree 4 in $(\bar u_1, \ddot\theta, \ddot\phi)$ and yaw relative
degree 2 in $\ddot\psi$. The controller's internal state is $(u_1, \dot u_1)$.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..settings import setting
from .linalg import dot, rows
from .plant import Attitude, QuadrotorParams, thrust_direction, times_e3


class ControllerGains(eqx.Module):
    """Gains of the dynamic sliding-mode controller (eqs. 13-14 and 21-24).

    The surface coefficients are set in a scenario either directly (``lambda_xi``,
    ``lambda_psi``) or as the poles of the sliding dynamics (``poles_xi``, ``pole_psi``), see
    :mod:`quadjax.config.scenario`.
    """

    k_xi: Float[Array, ""] = setting(10.0, "switching gain of the position surfaces (eq. 21)", gt=0)
    k_psi: Float[Array, ""] = setting(10.0, "switching gain of the yaw surface (eq. 22)", gt=0)
    # (lambda1, lambda2, lambda3): p^3 + l3 p^2 + l2 p + l1 Hurwitz; lambda4 > 0.
    lambda_xi: Float[Array, "3"]
    lambda_psi: Float[Array, ""]
    k0: Float[Array, ""] = setting(
        10.0, "slope of tanh(k0 s), inverse boundary layer of sat(k0 s)", gt=0
    )
    k2_xi: Float[Array, ""] = setting(
        10.0, "super-twisting: gain of the integral term on the position surfaces", gt=0
    )
    k2_psi: Float[Array, ""] = setting(
        10.0, "super-twisting: gain of the integral term on the yaw surface", gt=0
    )
    pole_integral_xi: Float[Array, ""] = setting(
        -1.0, "integral surface: the pole it adds to the position sliding dynamics", lt=0
    )
    pole_integral_psi: Float[Array, ""] = setting(
        -1.0, "integral surface: the pole it adds to the yaw sliding dynamics", lt=0
    )


def lambdas_from_poles(poles_xi: Float[Array, "3"], pole_psi: Float[Array, ""]):
    r"""Surface coefficients from the (real, negative) poles of the sliding dynamics.

    $p^3 + \lambda_3 p^2 + \lambda_2 p + \lambda_1 = \prod_i (p - p_i)$ and
    $p + \lambda_4 = p - p_\psi$; the paper's $(p+2)^3$, $(p+2)$ give (8, 12, 6) and 2.
    """
    p1, p2, p3 = rows(poles_xi)
    lambda_xi = jnp.stack([-p1 * p2 * p3, p1 * p2 + p1 * p3 + p2 * p3, -(p1 + p2 + p3)])
    return lambda_xi, -pole_psi


def is_hurwitz_cubic(lambda_xi) -> bool:
    r"""Routh-Hurwitz test of $p^3 + \lambda_3 p^2 + \lambda_2 p + \lambda_1$: all $\lambda_i > 0$ and $\lambda_3\lambda_2 > \lambda_1$."""
    l1, l2, l3 = (float(v) for v in lambda_xi)
    return l1 > 0 and l2 > 0 and l3 > 0 and l3 * l2 > l1


class AbstractSwitching(eqx.Module):
    r"""A switching law $\mathrm{sw}(\sigma)$ of eqs. (21)-(22), held by the controller.

    ``controller.switching`` names one (:data:`quadjax.config.choices.CHOICES`). ``k0`` is a
    traced gain, never part of the instance.
    """

    @abc.abstractmethod
    def __call__(self, sigma, k0): ...

    def slope(self, k0) -> float | None:
        r"""$\mathrm{sw}'(0)$, the slope of the law at $\sigma = 0$ (None: discontinuous)."""
        return float(k0)


class Sign(AbstractSwitching):
    r"""$\mathrm{sign}(\sigma)$: the discontinuous law of eqs. (21)-(22)."""

    def __call__(self, sigma, k0):
        return jnp.sign(sigma)

    def slope(self, k0) -> None:
        return None


class Tanh(AbstractSwitching):
    r"""$\tanh(k_0\sigma)$, the smooth law the paper recommends against chattering."""

    def __call__(self, sigma, k0):
        return jnp.tanh(k0 * sigma)


class Saturation(AbstractSwitching):
    r"""$\mathrm{sat}(k_0\sigma) = \min(1, \max(-1, k_0\sigma))$: boundary layer $1/k_0$."""

    def __call__(self, sigma, k0):
        return jnp.clip(k0 * sigma, -1.0, 1.0)


def thrust_direction_partials(att: Attitude):
    r"""$\partial w/\partial\theta$ and $\partial w/\partial\phi$ of $w = (s_\theta, -c_\theta s_\phi, c_\theta c_\phi)$."""
    sf, cf, st, ct = att
    w_theta = jnp.stack([ct, st * sf, -st * cf])
    w_phi = jnp.stack([jnp.zeros_like(sf), -ct * cf, -ct * sf])
    return w_theta, w_phi


def position_jerk(X: Float[Array, "12"], att: Attitude, u1, u1_dot, model: QuadrotorParams):
    r"""$\xi^{(3)} = \dot w\,u_1/m + w\,\dot u_1/m$, eq. (11), with $\dot w = w_\theta\dot\theta + w_\phi\dot\phi$.

    ``att`` holds the sines and cosines of the angles in ``X`` (see :class:`~quadjax.plant.Attitude`).
    """
    phi_dot, theta_dot = rows(X)[9:11]
    w_theta, w_phi = thrust_direction_partials(att)
    w_dot = w_theta * theta_dot + w_phi * phi_dot
    return (w_dot * u1 + thrust_direction(att) * u1_dot) / model.m


def snap_coefficients(X: Float[Array, "12"], att: Attitude, u1, model: QuadrotorParams):
    r"""$\beta(X, u_1)$, $\alpha_1(X)$, $\alpha_2(X)$ of eq. (12), corrected (errata b, c).

    $\xi^{(4)} = \beta\,[\bar u_1, \ddot\theta, \ddot\phi]^T + \alpha_1 u_1 + \alpha_2 \dot u_1$ with
    $\beta = \tfrac1m [w, u_1 w_\theta, u_1 w_\phi]$ (the printed matrix, whose columns 2 and 3
    multiply $\ddot\theta$ and $\ddot\phi$, not $\bar u_2 = \ddot\phi$, $\bar u_3 = \ddot\theta$),
    $\alpha_2 = \tfrac2m \dot w$ and $\alpha_1 = \tfrac1m \ddot w|_{\ddot\eta = 0}$.
    """
    phi_dot, theta_dot = rows(X)[9:11]
    sf, cf, st, ct = att
    w = thrust_direction(att)
    w_theta, w_phi = thrust_direction_partials(att)
    beta = jnp.stack([w, u1 * w_theta, u1 * w_phi], axis=1) / model.m
    w_dot = w_theta * theta_dot + w_phi * phi_dot
    alpha2 = 2.0 * w_dot / model.m
    zero = jnp.zeros_like(sf)
    w_tt = jnp.stack([-st, ct * sf, -ct * cf])
    w_tp = jnp.stack([zero, st * cf, st * sf])
    w_pp = jnp.stack([zero, ct * sf, -ct * cf])
    alpha1 = (w_tt * theta_dot**2 + 2.0 * w_tp * theta_dot * phi_dot + w_pp * phi_dot**2) / model.m
    return beta, alpha1, alpha2


def solve_snap_equation(att: Attitude, u1, rhs: Float[Array, "3"], model: QuadrotorParams):
    r"""$[\bar u_1, \ddot\theta_c, \ddot\phi_c] = \beta^{-1}(X, u_1)\,r$ in closed form.

    The columns $w$, $w_\theta$, $w_\phi$ of $m\beta$ are orthogonal with norms 1, 1 and
    $c_\theta$, hence $\det\beta = -u_1^2 c_\theta / m^3$ and
    $\beta^{-1} r = m\,(w\cdot r,\; w_\theta\cdot r / u_1,\; w_\phi\cdot r / (u_1 c_\theta^2))$.
    """
    w = thrust_direction(att)
    w_theta, w_phi = thrust_direction_partials(att)
    return model.m * jnp.stack(
        [dot(w, rhs), dot(w_theta, rhs) / u1, dot(w_phi, rhs) / (u1 * att.c_theta**2)]
    )


def tracking_errors(
    X: Float[Array, "12"], att: Attitude, u1, u1_dot, xi_ref, psi_ref, model: QuadrotorParams
):
    r"""Position errors $(\varepsilon, \dot\varepsilon, \ddot\varepsilon, \dddot\varepsilon)$ (4, 3) and yaw $(\varepsilon_\psi, \dot\varepsilon_\psi)$.

    ``xi_ref`` holds $\xi_d$ and its derivatives up to order 4 (shape 5 x 3), ``psi_ref`` holds
    $\psi_d, \dot\psi_d, \ddot\psi_d$. Uses $\ddot\xi = (u_1/m) w - g e_3$ and eq. (11).
    """
    X, xi_ref, psi_ref = rows(X), rows(xi_ref), rows(psi_ref)
    accel = thrust_direction(att) * u1 / model.m - times_e3(model.g)
    position = jnp.stack(X[0:3]), jnp.stack(X[3:6])
    eps_xi = tuple(
        derivative - reference
        for derivative, reference in zip(
            (*position, accel, position_jerk(X, att, u1, u1_dot, model)), xi_ref
        )
    )
    eps_psi = (X[8] - psi_ref[0], X[11] - psi_ref[1])
    return jnp.stack(eps_xi), jnp.stack(eps_psi)


def sliding_surfaces(eps_xi, eps_psi, gains: ControllerGains) -> Float[Array, "4"]:
    r"""$\sigma = (\sigma_x, \sigma_y, \sigma_z, \sigma_\psi)$, eqs. (13)-(14), corrected (erratum e).

    $\sigma_\xi = \dddot\varepsilon_\xi + \lambda_3\ddot\varepsilon_\xi + \lambda_2\dot\varepsilon_\xi
    + \lambda_1\varepsilon_\xi$ (the printed form has relative degree 2, not 3), and
    $\sigma_\psi = \dot\varepsilon_\psi + \lambda_4\varepsilon_\psi$.
    """
    eps_xi, eps_psi = rows(eps_xi), rows(eps_psi)
    l1, l2, l3 = rows(gains.lambda_xi)
    sigma_xi = eps_xi[3] + l3 * eps_xi[2] + l2 * eps_xi[1] + l1 * eps_xi[0]
    sigma_psi = eps_psi[1] + gains.lambda_psi * eps_psi[0]
    return jnp.concatenate([sigma_xi, sigma_psi[None]])


class ControlOutput(eqx.Module):
    u: Float[Array, "4"]  # applied inputs (T, tau_phi, tau_theta, tau_psi)
    u1_ddot: Float[Array, ""]  # thrust second derivative, drives the dynamic extension (eq. 9)
    sigma: Float[Array, "4"]  # sliding surfaces (x, y, z, psi)
    internal_dot: Float[Array, "4"] | None = None  # the law's own states' derivative, if any


class SlidingLaw(eqx.Module):
    r"""What a controller kind adds to the shared part of the law (eqs. 23-24).

    ``sigma`` are the surfaces; $\dot\sigma$ is the top error derivative ($\varepsilon^{(4)}_\xi$,
    $\ddot\varepsilon_\psi$) plus the ``*_terms``, so that imposing the law means
    $\xi^{(4)} = \xi_d^{(4)} - \sum$ ``position_terms`` and
    $\ddot\psi = \ddot\psi_d - \sum$ ``yaw_terms`` (subtracted in order).
    """

    sigma: Float[Array, "4"]
    position_terms: tuple
    yaw_terms: tuple
    internal_dot: Float[Array, "4"] | None


class AbstractController(eqx.Module):
    """A sliding-mode law on the paper's error coordinates, with its switching law.

    ``controller.kind`` names one (:data:`quadjax.config.choices.CHOICES`). The shared part (the
    dynamic extension, $\\beta^{-1}$, the attitude inversion) is :func:`sliding_mode_control`;
    a kind chooses the surfaces and the reaching law, and may carry 4 states of its own
    (``has_internal_state``), integrated with the loop. The gains are traced arguments
    (:class:`ControllerGains`), never part of the instance.
    """

    switching: eqx.AbstractVar[AbstractSwitching]
    has_internal_state: eqx.AbstractClassVar[bool]

    def initial_internal_state(self, eps_xi, eps_psi, gains: ControllerGains):
        """The law's own states at t = 0 given the initial tracking errors (zeros), or None."""
        if not self.has_internal_state:
            return None
        return jnp.zeros((4, *jnp.shape(eps_psi)[1:]), jnp.result_type(eps_psi))

    def reaching_modes(self, gains: ControllerGains) -> dict[str, complex]:
        r"""The eigenvalues of the reaching law linearised at $\sigma = 0$ (concrete gains):
        $\dot\sigma = -k\,\mathrm{sw}(\sigma)$ gives $-k\,\mathrm{sw}'(0)$ ($-k k_0$ for
        tanh and sat), on the position surfaces and on the yaw surface; none for the
        discontinuous sign. A fixed-step solver integrates these modes only if $h\lambda$ lies
        in its stability region (:meth:`~quadjax.simulation.solvers.Tableau.stability_limit`)."""
        slope = self.switching.slope(gains.k0)
        if slope is None:
            return {}
        return {
            "position surfaces (k_xi k0)": complex(-float(gains.k_xi) * slope),
            "yaw surface (k_psi k0)": complex(-float(gains.k_psi) * slope),
        }

    @abc.abstractmethod
    def law(
        self, eps_xi, eps_psi, internal, gains: ControllerGains, output_error=None
    ) -> SlidingLaw:
        """The surfaces, the terms of $\\dot\\sigma$ that the control cancels, and the states'
        derivative. ``output_error`` is the tracked output's error (x, y, z, psi) when known
        (:func:`sliding_mode_control`)."""


class DynamicSlidingMode(AbstractController):
    r"""The paper's dynamic SMC: $\dot\sigma = -k\,\mathrm{sw}(\sigma)$ on the surfaces (13)-(14)."""

    switching: AbstractSwitching
    has_internal_state: ClassVar[bool] = False

    def law(self, eps_xi, eps_psi, internal, gains, output_error=None):
        sigma = sliding_surfaces(eps_xi, eps_psi, gains)
        eps_xi, eps_psi = rows(eps_xi), rows(eps_psi)
        sw = rows(self.switching(sigma, gains.k0))
        l1, l2, l3 = rows(gains.lambda_xi)
        return SlidingLaw(
            sigma=sigma,
            position_terms=(
                l3 * eps_xi[3], l2 * eps_xi[2], l1 * eps_xi[1], gains.k_xi * jnp.stack(sw[:3])
            ),
            yaw_terms=(gains.lambda_psi * eps_psi[1], gains.k_psi * sw[3]),
            internal_dot=None,
        )  # fmt: skip


def super_twisting_reaching(sigma, v, k1, k2, sw):
    r"""Super-twisting reaching law (Levant's second-order sliding mode) on one surface.

    $$\dot\sigma = -k_1\sqrt{|\sigma|}\,\mathrm{sw}(\sigma) + v, \qquad \dot v = -k_2\,\mathrm{sw}(\sigma).$$
    With $\mathrm{sw} = \mathrm{sign}$, $\sigma$ and $\dot\sigma$ reach zero in finite time and
    the control is continuous (only $\dot v$ switches). Returns the term the control subtracts,
    $k_1\sqrt{|\sigma|}\,\mathrm{sw}(\sigma) - v$, and $\dot v$.
    """
    return k1 * jnp.sqrt(jnp.abs(sigma)) * sw - v, -k2 * sw


class SuperTwisting(AbstractController):
    r"""Super-twisting law on the paper's surfaces (13)-(14): :func:`super_twisting_reaching`
    with $k_1 = k_\xi, k_2 = k_{2,\xi}$ (position) and $k_\psi, k_{2,\psi}$ (yaw); its states
    are $v = (v_x, v_y, v_z, v_\psi)$, $v(0) = 0$."""

    switching: AbstractSwitching
    has_internal_state: ClassVar[bool] = True

    def reaching_modes(self, gains: ControllerGains) -> dict[str, complex]:
        r"""Linearised at $\sigma = v = 0$, $\sqrt{|\sigma|}\,\mathrm{sw}(\sigma)$ has slope 0,
        so $\dot\sigma = v$, $\dot v = -k_2\,\mathrm{sw}'(0)\,\sigma$: an undamped pair
        $\pm i\sqrt{k_2 k_0}$ on each surface (none for sign)."""
        slope = self.switching.slope(gains.k0)
        if slope is None:
            return {}
        return {
            "position surfaces (k2_xi k0)": 1j * np.sqrt(float(gains.k2_xi) * slope),
            "yaw surface (k2_psi k0)": 1j * np.sqrt(float(gains.k2_psi) * slope),
        }

    def law(self, eps_xi, eps_psi, internal, gains, output_error=None):
        sigma = sliding_surfaces(eps_xi, eps_psi, gains)
        eps_xi, eps_psi = rows(eps_xi), rows(eps_psi)
        sw = self.switching(sigma, gains.k0)
        k1 = jnp.stack([gains.k_xi, gains.k_xi, gains.k_xi, gains.k_psi])
        k2 = jnp.stack([gains.k2_xi, gains.k2_xi, gains.k2_xi, gains.k2_psi])
        reaching, v_dot = super_twisting_reaching(sigma, internal, k1, k2, sw)
        reaching = rows(reaching)
        l1, l2, l3 = rows(gains.lambda_xi)
        return SlidingLaw(
            sigma=sigma,
            position_terms=(
                l3 * eps_xi[3],
                l2 * eps_xi[2],
                l1 * eps_xi[1],
                jnp.stack(reaching[:3]),
            ),
            yaw_terms=(gains.lambda_psi * eps_psi[1], reaching[3]),
            internal_dot=v_dot,
        )


def integral_surface_coefficients(lambda_xi, lambda_psi, pole_xi, pole_psi):
    r"""Coefficients of the integral surfaces: the paper's sliding dynamics times $(p - p_I)$.

    $(p - p_{I})(p^3 + \lambda_3 p^2 + \lambda_2 p + \lambda_1) = p^4 + c_3 p^3 + c_2 p^2 + c_1 p + c_0$
    gives $(c_0, c_1, c_2, c_3) = (-p_I\lambda_1,\ \lambda_1 - p_I\lambda_2,\ \lambda_2 - p_I\lambda_3,\
    \lambda_3 - p_I)$, and $(p - p_{I\psi})(p + \lambda_4) = p^2 + d_1 p + d_0$ gives
    $(d_0, d_1) = (-p_{I\psi}\lambda_4,\ \lambda_4 - p_{I\psi})$: Hurwitz whenever the paper's are
    and $p_I < 0$.
    """
    l1, l2, l3 = rows(lambda_xi)
    c = (-pole_xi * l1, l1 - pole_xi * l2, l2 - pole_xi * l3, l3 - pole_xi)
    d = (-pole_psi * lambda_psi, lambda_psi - pole_psi)
    return c, d


class IntegralSlidingMode(AbstractController):
    r"""Integral sliding surfaces: the paper's (13)-(14) plus the integral of the error.

    $$\sigma_\xi = \dddot\varepsilon_\xi + c_3\ddot\varepsilon_\xi + c_2\dot\varepsilon_\xi
      + c_1\varepsilon_\xi + c_0\!\int\!\varepsilon_\xi, \qquad
      \sigma_\psi = \dot\varepsilon_\psi + d_1\varepsilon_\psi + d_0\!\int\!\varepsilon_\psi,$$
    coefficients from :func:`integral_surface_coefficients`, with $\dot\sigma = -k\,\mathrm{sw}(\sigma)$.
    A constant model error leaves $\sigma$ at a constant; at rest that forces
    $\varepsilon = \tfrac{d}{dt}\!\int\!\varepsilon = 0$: no steady offset. Its states are
    $(\int\varepsilon_x, \int\varepsilon_y, \int\varepsilon_z, \int\varepsilon_\psi)$, set at $t = 0$
    so that $\sigma(0) = 0$ (:meth:`initial_internal_state`).
    The integrated error is that of the tracked output when the loop gives it (the measurement
    under output feedback): a model error biases the observer's estimate, and only the
    measurement's integral drives the true position to the reference.
    """

    switching: AbstractSwitching
    has_internal_state: ClassVar[bool] = True

    def initial_internal_state(self, eps_xi, eps_psi, gains):
        r"""$\int\varepsilon(0)$ such that $\sigma(0) = 0$ (Utkin's integral sliding mode): the
        loop starts on the surface, with no reaching phase, and its error follows the linear
        sliding dynamics from $t = 0$."""
        eps_xi, eps_psi = rows(eps_xi), rows(eps_psi)
        c, d = integral_surface_coefficients(
            gains.lambda_xi, gains.lambda_psi, gains.pole_integral_xi, gains.pole_integral_psi
        )
        rest_xi = eps_xi[3] + c[3] * eps_xi[2] + c[2] * eps_xi[1] + c[1] * eps_xi[0]
        rest_psi = eps_psi[1] + d[1] * eps_psi[0]
        return jnp.concatenate([-rest_xi / c[0], (-rest_psi / d[0])[None]])

    def law(self, eps_xi, eps_psi, internal, gains, output_error=None):
        eps_xi, eps_psi, internal = rows(eps_xi), rows(eps_psi), rows(internal)
        c, d = integral_surface_coefficients(
            gains.lambda_xi, gains.lambda_psi, gains.pole_integral_xi, gains.pole_integral_psi
        )
        integral_xi = jnp.stack(internal[:3])
        sigma_xi = (
            eps_xi[3] + c[3] * eps_xi[2] + c[2] * eps_xi[1] + c[1] * eps_xi[0] + c[0] * integral_xi
        )
        sigma_psi = eps_psi[1] + d[1] * eps_psi[0] + d[0] * internal[3]
        sigma = jnp.concatenate([sigma_xi, sigma_psi[None]])
        sw = rows(self.switching(sigma, gains.k0))
        return SlidingLaw(
            sigma=sigma,
            position_terms=(
                c[3] * eps_xi[3], c[2] * eps_xi[2], c[1] * eps_xi[1], c[0] * eps_xi[0],
                gains.k_xi * jnp.stack(sw[:3]),
            ),
            yaw_terms=(d[1] * eps_psi[1], d[0] * eps_psi[0], gains.k_psi * sw[3]),
            internal_dot=(
                jnp.concatenate([eps_xi[0], eps_psi[0][None]]) if output_error is None else output_error
            ),
        )  # fmt: skip


def sliding_mode_control(
    X: Float[Array, "12"],
    att: Attitude,
    thrust: Float[Array, "2"],
    xi_ref: Float[Array, "5 3"],
    psi_ref: Float[Array, "3"],
    gains: ControllerGains,
    model: QuadrotorParams,
    controller: AbstractController,
    internal: Float[Array, "4"] | None = None,
    output_error: Float[Array, "4"] | None = None,
) -> ControlOutput:
    r"""Control law, eqs. (23)-(24) with (9)-(10), corrected (erratum f).

    $$[\bar u_1, \ddot\theta_c, \ddot\phi_c] = \beta^{-1}\big[\xi_d^{(4)} - \alpha_1 u_1 - \alpha_2\dot u_1
      - \lambda_3\dddot\varepsilon_\xi - \lambda_2\ddot\varepsilon_\xi - \lambda_1\dot\varepsilon_\xi
      - k_\xi\,\mathrm{sw}(\sigma_\xi)\big],$$
    $u_3 = (\ddot\theta_c - a_2\dot\phi\dot\psi)/b_2$, $u_2 = (\ddot\phi_c - a_1\dot\theta\dot\psi)/b_1$,
    $u_4 = (\ddot\psi_d - \lambda_4\dot\varepsilon_\psi - k_\psi\,\mathrm{sw}(\sigma_\psi)
      - a_3\dot\theta\dot\phi)/b_3$; the printed law uses $\xi$'s derivatives where the errors'
    belong. With true states and model = plant this gives $\dot\sigma = -k\,\mathrm{sw}(\sigma)$.
    ``controller`` gives the bracket's surface and reaching terms (:class:`SlidingLaw`; the paper's
    are :class:`DynamicSlidingMode`'s); ``internal`` holds its states and ``output_error`` is
    the error of the tracked outputs $(x, y, z, \psi)$, which the integral surfaces integrate.

    ``thrust`` is the controller state $(u_1, \dot u_1)$; ``X`` the state it acts on (the
    estimate under output feedback) and ``att`` the sines and cosines of its angles.
    """
    X, xi_ref, psi_ref = rows(X), rows(xi_ref), rows(psi_ref)
    u1, u1_dot = rows(thrust)
    eps_xi, eps_psi = tracking_errors(X, att, u1, u1_dot, xi_ref, psi_ref, model)
    terms = controller.law(eps_xi, eps_psi, internal, gains, output_error)
    _, alpha1, alpha2 = snap_coefficients(X, att, u1, model)
    snap_command = xi_ref[4]
    for term in terms.position_terms:
        snap_command = snap_command - term
    u1_ddot, theta_ddot_c, phi_ddot_c = rows(
        solve_snap_equation(att, u1, snap_command - alpha1 * u1 - alpha2 * u1_dot, model)
    )
    psi_ddot_c = psi_ref[2]
    for term in terms.yaw_terms:
        psi_ddot_c = psi_ddot_c - term
    phi_dot, theta_dot, psi_dot = X[9:12]
    a1, a2, a3 = model.a_coeffs
    b1, b2, b3 = model.b_coeffs
    u = jnp.stack(
        [
            u1,
            (phi_ddot_c - a1 * theta_dot * psi_dot) / b1,
            (theta_ddot_c - a2 * phi_dot * psi_dot) / b2,
            (psi_ddot_c - a3 * theta_dot * phi_dot) / b3,
        ]
    )
    return ControlOutput(u=u, u1_ddot=u1_ddot, sigma=terms.sigma, internal_dot=terms.internal_dot)
