r"""Plain NumPy / SciPy versions of the closed loop: benchmark baselines and a test oracle.

The equations are written again from the paper's maths (they do not call quadjax's physics)
for the scenario the paper simulates: output feedback, a set-point reference (all reference
derivatives zero), tanh switching, no disturbance, and the measurement $Y(t) + n_k$ with the
noise $n_k$ held over sensor period $k$. The loop state is the tuple
``(X, Z_hat, P_lat, P_vert, thrust)`` with a leading batch axis: shapes (B, 12), (B, 12),
(B, 4, 4), (B, 2, 2), (B, 2).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from scipy.integrate import solve_ivp

from quadjax import load_scenario

SIN_MAX = math.sin(0.4999 * math.pi)  # Phi^{-1} clips the sines of theta and phi to +-this
E3 = np.array([0.0, 0.0, 1.0])


def _vehicle(p) -> SimpleNamespace:
    """g, m and the coefficients a_i, b_i of eq. (1) of one parameter set."""
    Ix, Iy, Iz = float(p.Ix), float(p.Iy), float(p.Iz)
    return SimpleNamespace(
        g=float(p.g),
        m=float(p.m),
        a=((Iy - Iz) / Ix, (Iz - Ix) / Iy, (Ix - Iy) / Iz),
        b=(1 / Ix, 1 / Iy, 1 / Iz),
    )


def paper_params() -> SimpleNamespace:
    """The numbers of the paper scenario (quadjax's defaults), read from ``load_scenario()``."""
    s = load_scenario().params(array=np.asarray)
    c = s.controller
    return SimpleNamespace(
        plant=_vehicle(s.plant),
        model=_vehicle(s.model),
        theta=float(s.observer.theta),
        S0=float(s.observer.S0),
        k_xi=float(c.k_xi),
        k_psi=float(c.k_psi),
        lambda_xi=tuple(float(v) for v in c.lambda_xi),
        lambda_psi=float(c.lambda_psi),
        k0=float(c.k0),
        position=np.asarray(s.reference.position, dtype=float),
        yaw=float(s.reference.yaw),
        noise_std=float(s.noise_std),
        thrust_min=float(s.metrics.thrust_min_fraction * s.model.m * s.model.g),
        X0=np.asarray(s.X0, dtype=float),
        X_hat0=np.asarray(s.X_hat0, dtype=float),
    )


def noise_samples(seed: int, B: int, n_samples: int, std: float) -> np.ndarray:
    """Sensor noise ``std * N(0, 1)`` of shape (B, n_samples, 4) on (x, y, z, psi)."""
    return std * np.random.default_rng(seed).standard_normal((B, n_samples, 4))


def to_canonical(X):
    r"""$\mathcal Z = \Phi(X)$ row-wise."""
    phi, theta = X[:, 6], X[:, 7]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    phi_dot, theta_dot = X[:, 9], X[:, 10]
    columns = [
        X[:, 0], X[:, 3], st, theta_dot * ct,
        X[:, 1], X[:, 4], -ct * sf, theta_dot * st * sf - phi_dot * ct * cf,
        X[:, 2], X[:, 5],
        X[:, 8], X[:, 11],
    ]  # fmt: skip
    return np.stack(columns, axis=1)


def from_canonical(Z):
    r"""$X = \Phi^{-1}(\mathcal Z)$ row-wise, with the sines of theta and phi clipped."""
    theta = np.arcsin(np.clip(Z[:, 2], -SIN_MAX, SIN_MAX))
    ct, st = np.cos(theta), np.sin(theta)
    phi = np.arcsin(np.clip(-Z[:, 6] / ct, -SIN_MAX, SIN_MAX))
    cf, sf = np.cos(phi), np.sin(phi)
    theta_dot = Z[:, 3] / ct
    phi_dot = (theta_dot * st * sf - Z[:, 7]) / (ct * cf)
    columns = [
        Z[:, 0], Z[:, 4], Z[:, 8], Z[:, 1], Z[:, 5], Z[:, 9],
        phi, theta, Z[:, 10], phi_dot, theta_dot, Z[:, 11],
    ]  # fmt: skip
    return np.stack(columns, axis=1)


def _angular_accelerations(X, u, v):
    """(phi_ddot, theta_ddot, psi_ddot) of eq. (1) for vehicle ``v``."""
    phi_dot, theta_dot, psi_dot = X[:, 9], X[:, 10], X[:, 11]
    return (
        v.a[0] * theta_dot * psi_dot + v.b[0] * u[:, 1],
        v.a[1] * phi_dot * psi_dot + v.b[1] * u[:, 2],
        v.a[2] * theta_dot * phi_dot + v.b[2] * u[:, 3],
    )


def plant_rhs(X, u, v):
    r"""Eqs. (1)-(2): $\ddot\xi = (u_1/m) w(\eta) - g e_3$, $\ddot\eta$ from the torques."""
    phi, theta = X[:, 6], X[:, 7]
    w = np.stack([np.sin(theta), -np.cos(theta) * np.sin(phi), np.cos(theta) * np.cos(phi)], 1)
    accel = w * (u[:, 0] / v.m)[:, None] - v.g * E3
    return np.concatenate(
        [X[:, 3:6], accel, X[:, 9:12], np.stack(_angular_accelerations(X, u, v), 1)], 1
    )


def control(X_hat, thrust, p):
    r"""Dynamic sliding-mode law, eqs. (9)-(24) as corrected in quadjax: returns (u, u1_ddot).

    $\xi^{(4)} = \beta [\ddot u_1, \ddot\theta, \ddot\phi]^T + \alpha_1 u_1 + \alpha_2 \dot u_1$
    with $\beta = [w, u_1 w_\theta, u_1 w_\phi]/m$, solved by ``np.linalg.solve``.
    """
    v = p.model
    l1, l2, l3 = p.lambda_xi
    u1 = np.maximum(thrust[:, 0], p.thrust_min)
    u1_dot = thrust[:, 1]
    phi, theta = X_hat[:, 6], X_hat[:, 7]
    phi_dot, theta_dot, psi_dot = X_hat[:, 9], X_hat[:, 10], X_hat[:, 11]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    zero = np.zeros_like(phi)
    w = np.stack([st, -ct * sf, ct * cf], 1)
    w_t = np.stack([ct, st * sf, -st * cf], 1)  # dw/dtheta
    w_p = np.stack([zero, -ct * cf, -ct * sf], 1)  # dw/dphi
    w_tt = np.stack([-st, ct * sf, -ct * cf], 1)
    w_tp = np.stack([zero, st * cf, st * sf], 1)
    w_pp = np.stack([zero, ct * sf, -ct * cf], 1)
    td, pd = theta_dot[:, None], phi_dot[:, None]
    w_dot = w_t * td + w_p * pd
    w_ddot_free = w_tt * td**2 + 2 * w_tp * td * pd + w_pp * pd**2  # w_ddot at eta_ddot = 0
    e0 = X_hat[:, 0:3] - p.position
    e1 = X_hat[:, 3:6]
    e2 = w * (u1 / v.m)[:, None] - v.g * E3
    e3 = (w_dot * u1[:, None] + w * u1_dot[:, None]) / v.m
    sigma_xi = e3 + l3 * e2 + l2 * e1 + l1 * e0
    sigma_psi = psi_dot + p.lambda_psi * (X_hat[:, 8] - p.yaw)
    snap = -l3 * e3 - l2 * e2 - l1 * e1 - p.k_xi * np.tanh(p.k0 * sigma_xi)
    rhs = snap - (w_ddot_free * u1[:, None] + 2 * w_dot * u1_dot[:, None]) / v.m
    beta = np.stack([w, w_t * u1[:, None], w_p * u1[:, None]], axis=2) / v.m
    u1_ddot, theta_ddot, phi_ddot = np.linalg.solve(beta, rhs[:, :, None])[:, :, 0].T
    psi_ddot = -p.lambda_psi * psi_dot - p.k_psi * np.tanh(p.k0 * sigma_psi)
    a, b = v.a, v.b
    u = np.stack(
        [
            u1,
            (phi_ddot - a[0] * theta_dot * psi_dot) / b[0],
            (theta_ddot - a[1] * phi_dot * psi_dot) / b[1],
            (psi_ddot - a[2] * theta_dot * phi_dot) / b[2],
        ],
        1,
    )
    return u, u1_ddot


def _riccati_rhs(P, A, theta):
    r"""$\Theta P + A P + P A^T - P C^T C P$, $C = [1, 0, \ldots]$, symmetrised."""
    rhs = theta * P + A @ P + P @ A.transpose(0, 2, 1) - P[:, :, :1] * P[:, None, 0, :]
    return 0.5 * (rhs + rhs.transpose(0, 2, 1))


def numpy_vector_field(X, Z_hat, P_lat, P_vert, thrust, noise_k, p):
    """Time derivatives of ``(X, Z_hat, P_lat, P_vert, thrust)`` with the held noise ``noise_k`` (B, 4)."""
    B, v = X.shape[0], p.model
    X_hat = from_canonical(Z_hat)
    u, u1_ddot = control(X_hat, thrust, p)
    y = X[:, [0, 1, 2, 8]] + noise_k
    # Canonical form (eq. 6): A(u) Z + varphi(Z, u), angles and rates from X_hat.
    A_lat = np.zeros((B, 4, 4))
    A_lat[:, 0, 1] = A_lat[:, 2, 3] = 1.0
    A_lat[:, 1, 2] = u[:, 0] / v.m
    A_vert = np.broadcast_to(np.array([[0.0, 1.0], [0.0, 0.0]]), (B, 2, 2))
    phi, theta = X_hat[:, 6], X_hat[:, 7]
    phi_dot, theta_dot = X_hat[:, 9], X_hat[:, 10]
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    phi_ddot, theta_ddot, psi_ddot = _angular_accelerations(X_hat, u, v)
    varphi = np.zeros((B, 12))
    varphi[:, 3] = theta_ddot * ct - theta_dot**2 * st
    varphi[:, 7] = (
        theta_ddot * st * sf
        - phi_ddot * ct * cf
        + (theta_dot**2 + phi_dot**2) * ct * sf
        + 2 * theta_dot * phi_dot * st * cf
    )
    varphi[:, 9] = -v.g + ct * cf * u[:, 0] / v.m
    varphi[:, 11] = psi_ddot
    Z_hat_dot = varphi
    for i, (start, A, P) in enumerate(
        [(0, A_lat, P_lat), (4, A_lat, P_lat), (8, A_vert, P_vert), (10, A_vert, P_vert)]
    ):
        block = slice(start, start + A.shape[1])
        innovation = (Z_hat[:, start] - y[:, i])[:, None]
        Z_hat_dot[:, block] += (A @ Z_hat[:, block, None])[:, :, 0] - P[:, :, 0] * innovation
    return (
        plant_rhs(X, u, p.plant),
        Z_hat_dot,
        _riccati_rhs(P_lat, A_lat, p.theta),
        _riccati_rhs(P_vert, A_vert, p.theta),
        np.stack([thrust[:, 1], u1_ddot], 1),
    )


def initial_state(p, B: int):
    """X0, Z_hat0 = Phi(X_hat0), P = I / S0, thrust = (m g, 0) of the model, repeated B times."""
    v = p.model
    return (
        np.tile(p.X0, (B, 1)),
        to_canonical(np.tile(p.X_hat0, (B, 1))),
        np.tile(np.eye(4) / p.S0, (B, 1, 1)),
        np.tile(np.eye(2) / p.S0, (B, 1, 1)),
        np.tile([v.m * v.g, 0.0], (B, 1)),
    )


def _periods(t_final: float, rate_hz: float) -> int:
    return round(t_final * rate_hz)


def _rk4_step(state, dt: float, noise_k, p):
    """One classical RK4 step of the loop; all four stages see the held noise ``noise_k``."""
    k1 = numpy_vector_field(*state, noise_k, p)
    k2 = numpy_vector_field(*(s + 0.5 * dt * d for s, d in zip(state, k1)), noise_k, p)
    k3 = numpy_vector_field(*(s + 0.5 * dt * d for s, d in zip(state, k2)), noise_k, p)
    k4 = numpy_vector_field(*(s + dt * d for s, d in zip(state, k3)), noise_k, p)
    return tuple(
        s + dt / 6 * (d1 + 2 * d2 + 2 * d3 + d4) for s, d1, d2, d3, d4 in zip(state, k1, k2, k3, k4)
    )


def simulate_numpy_rk4(p, noise, dt: float, t_final: float, rate_hz: float) -> np.ndarray:
    """Final X (B, 12) by classical RK4 with ``period / dt`` equal steps per sensor period.

    ``noise`` (B, n_samples, 4): every stage of the steps inside period k sees ``noise[:, k]``.
    """
    substeps = round(1.0 / (rate_hz * dt))
    if not math.isclose(substeps * dt * rate_hz, 1.0, rel_tol=1e-9):
        raise ValueError(f"dt = {dt} must divide the sensor period 1/rate_hz")
    state = initial_state(p, noise.shape[0])
    for k in range(_periods(t_final, rate_hz)):
        for _ in range(substeps):
            state = _rk4_step(state, dt, noise[:, k], p)
    return state[0]


_SHAPES = ((12,), (12,), (4, 4), (2, 2), (2,))  # one trajectory's loop state, for solve_ivp
_SPLITS = np.cumsum([math.prod(shape) for shape in _SHAPES])[:-1]


def _pack(state) -> np.ndarray:
    return np.concatenate([s.reshape(-1) for s in state])


def _unpack(y: np.ndarray):
    return tuple(part.reshape((1, *shape)) for part, shape in zip(np.split(y, _SPLITS), _SHAPES))


def _flat_rhs(t, y, noise_k, p):
    return _pack(numpy_vector_field(*_unpack(y), noise_k, p))


def simulate_scipy(
    p,
    noise,
    t_final: float,
    rate_hz: float,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    method: str = "DOP853",
) -> np.ndarray:
    """Final X (12,) of one trajectory: one adaptive ``solve_ivp`` per sensor period.

    ``noise`` (n_samples, 4) is held over each period; ``method`` is "RK45" or "DOP853".
    """
    period = 1.0 / rate_hz
    y = _pack(initial_state(p, 1))
    for k in range(_periods(t_final, rate_hz)):
        span = (k * period, (k + 1) * period)
        solution = solve_ivp(
            _flat_rhs, span, y, method, rtol=rtol, atol=atol, args=(noise[None, k], p)
        )
        if not solution.success:
            raise RuntimeError(f"solve_ivp failed in period {k}: {solution.message}")
        y = solution.y[:, -1]
    return y[:12]
