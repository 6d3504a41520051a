r"""Dryden wind gusts (MIL-F-8785C), not in the paper: filtered white noise with the standard spectra.

The gust velocity $w = (w_u, w_v, w_w)$ is in the inertial frame, its longitudinal component
along $x$ (the direction of the mean wind) and its two transverse components along $y$ and $z$.
All three share the intensity $\sigma$ (``disturbance.gust_intensity``) and the length scale
$L$ (``disturbance.gust_length_scale``), as in the specification's form above 2000 ft; the
airspeed $V$ (``disturbance.gust_airspeed``) turns the frozen spatial field into a time
signal with time scale $T = L/V$. Their one-sided spectra in $\omega$ (rad/s), each of which
integrates to $\sigma^2$ over $[0, \infty)$, are

$$\Phi_u(\omega) = \sigma^2 \frac{2T}{\pi}\,\frac{1}{1 + T^2\omega^2}, \qquad
  \Phi_v(\omega) = \Phi_w(\omega) = \sigma^2 \frac{T}{\pi}\,
  \frac{1 + 3T^2\omega^2}{(1 + T^2\omega^2)^2},$$

the outputs of the shaping filters $H_u(s) \propto 1/(1 + Ts)$ and
$H_v(s) \propto (1 + \sqrt3\,Ts)/(1 + Ts)^2 = \sqrt3/(1 + Ts) + (1 - \sqrt3)/(1 + Ts)^2$
driven by white noise. :func:`gust_sequence` samples that process exactly at the sensor
instants (:func:`dryden_discretisation`, starting from the stationary distribution), and the
closed loop holds each sample over its sensor period, as it holds the measurement noise. The
gust acts on the true vehicle only, through its drag: the air's velocity relative to the
airframe is $\dot\xi - w$ (:func:`quadjax.model.plant.aerodynamic_drag`).

Everything here is elementwise arithmetic (no LAPACK call): the discretisation has a closed form.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import gammainc
from jaxtyping import Array, Float, PRNGKeyArray

from ..settings import DRAW_DTYPE

SQRT3 = 3.0**0.5


def dryden_spectra(omega, intensity, length_scale, airspeed):
    r"""$(\Phi_u, \Phi_v)$ at angular frequencies ``omega`` (rad/s): the one-sided spectra above."""
    T = length_scale / airspeed
    x = (T * omega) ** 2
    longitudinal = intensity**2 * 2 * T / jnp.pi / (1 + x)
    transverse = intensity**2 * T / jnp.pi * (1 + 3 * x) / (1 + x) ** 2
    return longitudinal, transverse


class DrydenDiscretisation(NamedTuple):
    r"""One sample period $h$ of the shaping filters, exactly.

    A filter stage $\dot s_1 = (\eta - s_1)/T$ driven by unit white noise $\eta$, and for the
    transverse components a second stage $\dot s_2 = (s_1 - s_2)/T$ in cascade. With
    $a = e^{-h/T}$ and $P_n$ the regularised lower incomplete gamma function at $x = 2h/T$:

    $$s_1' = a s_1 + q_1, \qquad s_2' = a (h/T) s_1 + a s_2 + q_2, \qquad
      \operatorname{cov}(q) = \frac{1}{4T}\begin{pmatrix} 2P_1 & P_2 \\ P_2 & P_3\end{pmatrix},$$

    whose limit $h \to \infty$, $\frac{1}{4T}\begin{pmatrix} 2 & 1 \\ 1 & 1\end{pmatrix}$, is the
    stationary covariance. The outputs are $w_u = \sigma\sqrt{2T}\,s_1$ and
    $w_v = \sigma\sqrt{T}\,(\sqrt3\,s_1 + (1-\sqrt3)\,s_2)$, of variance $\sigma^2$.
    """

    decay: Array  # a
    coupling: Array  # a h / T
    noise_cholesky: tuple[Array, Array, Array]  # (L11, L21, L22) of cov(q)
    stationary_cholesky: tuple[Array, Array, Array]  # of the stationary covariance
    longitudinal_gain: Array  # sigma sqrt(2T)
    transverse_gain: Array  # sigma sqrt(T)


def _cholesky_2x2(c11, c21, c22):
    l11 = jnp.sqrt(c11)
    l21 = c21 / l11
    return l11, l21, jnp.sqrt(jnp.maximum(c22 - l21 * l21, 0.0))


def dryden_discretisation(intensity, length_scale, airspeed, period) -> DrydenDiscretisation:
    """The :class:`DrydenDiscretisation` of sample period ``period`` (s)."""
    T = length_scale / airspeed
    ratio = period / T
    x = jnp.asarray(2 * ratio)
    p1, p2, p3 = (gammainc(jnp.asarray(n, x.dtype), x) for n in (1, 2, 3))
    scale = 1 / (4 * T)
    decay = jnp.exp(-ratio)
    return DrydenDiscretisation(
        decay=decay,
        coupling=decay * ratio,
        noise_cholesky=_cholesky_2x2(2 * p1 * scale, p2 * scale, p3 * scale),
        stationary_cholesky=_cholesky_2x2(2 * scale, scale, scale),
        longitudinal_gain=intensity * jnp.sqrt(2 * T),
        transverse_gain=intensity * jnp.sqrt(T),
    )


def gust_sequence(
    key: PRNGKeyArray, intensity, length_scale, airspeed, period: float, n_samples: int, dtype
) -> Float[Array, "n 3"]:
    """The gust velocity (m/s) at the ``n_samples`` sensor instants of one trajectory.

    Five filter states: one stage for x, two in cascade for each of y and z. Their normals are
    drawn in :data:`~quadjax.settings.DRAW_DTYPE` and converted (as the sensor noise's), so 32-
    and 64-bit runs see the same draws. The gust statistics carry no gradient (they are not tunable).
    """
    intensity, length_scale, airspeed = (
        jax.lax.stop_gradient(jnp.asarray(v, dtype)) for v in (intensity, length_scale, airspeed)
    )
    d = dryden_discretisation(intensity, length_scale, airspeed, period)
    normals = jax.random.normal(key, (n_samples, 5), DRAW_DTYPE).astype(dtype)

    def correlate(cholesky, n):  # (first stages, second stages) of x, y, z from 5 normals
        l11, l21, l22 = cholesky
        first = l11 * n[jnp.array([0, 1, 3])]
        second = l21 * n[jnp.array([1, 3])] + l22 * n[jnp.array([2, 4])]
        return first, second

    def step(states, n):
        first, second = states
        q1, q2 = correlate(d.noise_cholesky, n)
        new_second = d.coupling * first[1:] + d.decay * second + q2
        new_first = d.decay * first + q1
        return (new_first, new_second), (new_first, new_second)

    initial = correlate(d.stationary_cholesky, normals[0])
    _, (firsts, seconds) = jax.lax.scan(step, initial, normals[1:])
    firsts = jnp.concatenate([initial[0][None], firsts])
    seconds = jnp.concatenate([initial[1][None], seconds])
    longitudinal = d.longitudinal_gain * firsts[:, 0]
    transverse = d.transverse_gain * (SQRT3 * firsts[:, 1:] + (1 - SQRT3) * seconds)
    return jnp.concatenate([longitudinal[:, None], transverse], axis=1)
