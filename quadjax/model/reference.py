r"""Desired trajectories $\xi_d(t)$, $\psi_d(t)$ and their time derivatives.

The controller needs $\xi_d$ up to its 4th derivative and $\psi_d$ up to its 2nd. They come from
JAX (nested forward-mode differentiation of the trajectory), never from hand-written formulas, so a
new trajectory is a single smooth function of time.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..settings import setting


class ReferenceParams(eqx.Module):
    position: Float[Array, "3"] = setting(
        [2.0, 2.0, 3.0],
        "set-point, or centre of the helix / figure-eight (m)",
        yaml_type=list[float],
        min_length=3,
        max_length=3,
    )
    yaw: Float[Array, ""] = setting(math.pi / 4, "desired yaw at t = 0 (rad)")
    radius: Float[Array, ""] = setting(1.0, "helix radius / figure-eight half-width (m)", ge=0)
    angular_rate: Float[Array, ""] = setting(
        0.5, "angular rate along the helix / figure-eight (rad/s)"
    )
    climb_rate: Float[Array, ""] = setting(0.1, "vertical speed of the helix (m/s)")
    yaw_rate: Float[Array, ""] = setting(0.0, "constant yaw rate of the moving kinds (rad/s)")


class AbstractReference(eqx.Module):
    r"""A desired trajectory $(\xi_d(t), \psi_d(t))$; ``reference.kind`` names one
    (:data:`quadjax.config.choices.CHOICES`). Its derivatives come from JAX; its numbers are
    traced (:class:`ReferenceParams`).
    """

    @abc.abstractmethod
    def __call__(self, t, params: ReferenceParams):
        r"""$(\xi_d(t), \psi_d(t))$."""


class SetPoint(AbstractReference):
    r"""$\xi_d = p$, $\psi_d = \psi_0$ (the paper's section 6: $p = (2, 2, 3)$, $\psi_0 = \pi/4$)."""

    def __call__(self, t, params):
        return params.position + 0.0 * t, params.yaw + 0.0 * t


class Helix(AbstractReference):
    r"""$\xi_d = p + (r\cos\omega t, r\sin\omega t, v_z t)$, $\psi_d = \psi_0 + \dot\psi_d t$."""

    def __call__(self, t, params):
        r, w = params.radius, params.angular_rate
        offset = jnp.stack([r * jnp.cos(w * t), r * jnp.sin(w * t), params.climb_rate * t])
        return params.position + offset, params.yaw + params.yaw_rate * t


class FigureEight(AbstractReference):
    r"""$\xi_d = p + (r\sin\omega t, \tfrac r2\sin 2\omega t, 0)$ (Gerono lemniscate), $\psi_d = \psi_0 + \dot\psi_d t$."""

    def __call__(self, t, params):
        r, w = params.radius, params.angular_rate
        offset = jnp.stack([r * jnp.sin(w * t), 0.5 * r * jnp.sin(2 * w * t), 0.0 * t])
        return params.position + offset, params.yaw + params.yaw_rate * t


def time_derivatives(f: Callable, t, order: int):
    """$[f(t), f'(t), \\ldots, f^{(order)}(t)]$ of a smooth scalar-time function, by nested ``jax.jvp``."""

    def derivative(g):
        return lambda s: jax.jvp(g, (s,), (jnp.ones_like(s),))[1]

    values, g = [], f
    for _ in range(order + 1):
        values.append(g(t))
        g = derivative(g)
    return jnp.stack(values)


def reference_derivatives(t, params: ReferenceParams, reference: AbstractReference):
    r"""$\xi_d$ with derivatives 0..4 (shape 5 x 3) and $\psi_d$ with derivatives 0..2 (shape 3)."""
    xi = time_derivatives(lambda s: reference(s, params)[0], t, 4)
    psi = time_derivatives(lambda s: reference(s, params)[1], t, 2)
    return xi, psi
