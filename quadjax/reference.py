r"""Desired trajectories $\xi_d(t)$, $\psi_d(t)$ and their time derivatives.

The controller needs $\xi_d$ up to its 4th derivative and $\psi_d$ up to its 2nd. They come from
JAX (nested forward-mode differentiation of the trajectory), never from hand-written formulas, so a
new trajectory is a single smooth function of time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

ReferenceKind = Literal["setpoint", "helix", "figure8"]


class ReferenceParams(eqx.Module):
    position: Float[Array, "3"]  # set-point, or centre of the helix / figure-eight (m)
    yaw: Float[Array, ""]  # desired yaw at t = 0 (rad)
    radius: Float[Array, ""]  # helix radius / figure-eight half-width (m)
    angular_rate: Float[Array, ""]  # angular rate along the helix / figure-eight (rad/s)
    climb_rate: Float[Array, ""]  # vertical speed of the helix (m/s)
    yaw_rate: Float[Array, ""]  # constant yaw rate (rad/s)


def reference_position_yaw(t, params: ReferenceParams, kind: ReferenceKind):
    r"""$(\xi_d(t), \psi_d(t))$ for the chosen kind.

    - ``setpoint``: $\xi_d = p$, $\psi_d = \psi_0$ (the paper's section 6: $p = (2, 2, 3)$, $\psi_0 = \pi/4$);
    - ``helix``: $\xi_d = p + (r\cos\omega t, r\sin\omega t, v_z t)$;
    - ``figure8``: $\xi_d = p + (r\sin\omega t, \tfrac r2\sin 2\omega t, 0)$ (Gerono lemniscate);

    and $\psi_d = \psi_0 + \dot\psi_d t$ for the moving kinds.
    """
    p, r, w = params.position, params.radius, params.angular_rate
    if kind == "setpoint":
        return p + 0.0 * t, params.yaw + 0.0 * t
    if kind == "helix":
        offset = jnp.stack([r * jnp.cos(w * t), r * jnp.sin(w * t), params.climb_rate * t])
    elif kind == "figure8":
        offset = jnp.stack([r * jnp.sin(w * t), 0.5 * r * jnp.sin(2 * w * t), 0.0 * t])
    else:
        raise ValueError(f"unknown reference kind {kind!r}")
    return p + offset, params.yaw + params.yaw_rate * t


def time_derivatives(f: Callable, t, order: int):
    """$[f(t), f'(t), \\ldots, f^{(order)}(t)]$ of a smooth scalar-time function, by nested ``jax.jvp``."""

    def derivative(g):
        return lambda s: jax.jvp(g, (s,), (jnp.ones_like(s),))[1]

    values, g = [], f
    for _ in range(order + 1):
        values.append(g(t))
        g = derivative(g)
    return jnp.stack(values)


def reference_derivatives(t, params: ReferenceParams, kind: ReferenceKind):
    r"""$\xi_d$ with derivatives 0..4 (shape 5 x 3) and $\psi_d$ with derivatives 0..2 (shape 3)."""
    xi = time_derivatives(lambda s: reference_position_yaw(s, params, kind)[0], t, 4)
    psi = time_derivatives(lambda s: reference_position_yaw(s, params, kind)[1], t, 2)
    return xi, psi
