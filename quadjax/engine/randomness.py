"""A trajectory's randomness: it depends only on (study seed, seed index).

Seed index s sees the same noise, the same initial-error draw, the same initial plant offset and
the same drawn plant (``randomize:``) at every grid point (common random numbers), whatever the
chunking, devices or processes.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..config.randomize import Draw, drawn_name
from ..config.study import Study
from ..model.linalg import dot
from ..settings import DRAW_DTYPE
from ..simulation.spec import ClosedLoopParams

# The plant's initial offset is drawn from its own stream, folded from the trajectory's key, so
# that the noise and initial-error draws of every existing study stay what they were.
STATE_STREAM = 0x57A7E
# Drawn parameters (``randomize:``) come from a third stream, one sub-stream per key.
PARAMETER_STREAM = 0x9A2A


def draw_parameters(params: ClosedLoopParams, key, draws: tuple[Draw, ...]) -> ClosedLoopParams:
    """``params`` with each key of ``draws`` (:mod:`quadjax.config.randomize`) drawn from the
    trajectory's ``key``: uniform, or normal / log-normal truncated to the draw's bounds by
    inverse-CDF sampling. A relative draw multiplies the grid point's value."""
    stream = jax.random.fold_in(key, PARAMETER_STREAM)
    for draw in draws:
        u_key = jax.random.fold_in(stream, draw.stream)
        if draw.kind == "uniform":
            value = draw.a + (draw.b - draw.a) * jax.random.uniform(u_key, (), DRAW_DTYPE)
        else:
            center = math.log(draw.a) if draw.kind == "lognormal" else draw.a
            edges = [math.log(e) if draw.kind == "lognormal" and e > 0 else e
                     for e in (draw.low, draw.high)]  # fmt: skip
            z_low, z_high = ((e - center) / draw.b for e in edges)
            z = _truncated_standard_normal(u_key, z_low, z_high)
            value = center + draw.b * z
            if draw.kind == "lognormal":
                value = jnp.exp(value)
            value = jnp.clip(value, draw.low, draw.high)  # the inverse CDF's rounding
        group = getattr(params, draw.section)
        nominal = getattr(group, draw.name)
        value = value.astype(nominal.dtype)
        params = eqx.tree_at(
            lambda p, d=draw: getattr(getattr(p, d.section), d.name),
            params,
            nominal * value if draw.relative else value,
        )
    return params


def _truncated_standard_normal(key, low: float, high: float):
    """A standard normal draw in [low, high], either end possibly infinite. jax's sampler maps
    a uniform in [erf(low), erf(high)) through erf^-1: the closed lower end gives -inf at
    erf(-inf) = -1, so an unbounded lower end is drawn as the negative of a bounded upper one."""
    if math.isinf(low) and math.isinf(high):
        return jax.random.normal(key, (), DRAW_DTYPE)
    if math.isinf(low):
        return -jax.random.truncated_normal(key, -high, -low, (), DRAW_DTYPE)
    return jax.random.truncated_normal(key, low, high, (), DRAW_DTYPE)


def drawn_values(params: ClosedLoopParams, draws: tuple[Draw, ...]) -> dict:
    """The drawn values of one trajectory or a batch, by stored name (``drawn_plant_m``)."""
    return {drawn_name(d.key): getattr(getattr(params, d.section), d.name) for d in draws}


def draw_trajectory(params: ClosedLoopParams, error_bounds, seed_index, study_key, weights,
                    randomize_error: bool, state_weights=None, draws=()):  # fmt: skip
    """``(params, noise_key)`` of trajectory ``seed_index`` of the stream ``study_key``.

    With ``state_weights`` (an ``initial_state`` section), the plant starts offset from the
    scenario's X0 by magnitude * (state_weights * d), d uniform on the unit sphere, magnitude
    uniform in ``error_bounds[2:4]``; the scenario's initial estimate moves with it (its error
    stays the scenario's). With ``randomize_error``, X_hat0 = X0 + magnitude * (weights * d)
    about the (offset) X0, magnitude uniform in ``error_bounds[0:2]``. Every argument may be
    traced. The draws are made in :data:`DRAW_DTYPE` and then converted, so that every
    precision sees the same ones.
    """
    key = jax.random.fold_in(study_key, seed_index)
    noise_key, direction_key, magnitude_key = jax.random.split(key, 3)
    dtype = params.X0.dtype
    if draws:
        params = draw_parameters(params, key, draws)
    if state_weights is not None:
        offset = _sphere_draw(jax.random.fold_in(key, STATE_STREAM), error_bounds[2:4],
                              state_weights, dtype)  # fmt: skip
        params = eqx.tree_at(lambda p: (p.X0, p.X_hat0), params,
                             (params.X0 + offset, params.X_hat0 + offset))  # fmt: skip
    if randomize_error:
        direction = jax.random.normal(direction_key, (12,), DRAW_DTYPE).astype(dtype)
        direction = direction / jnp.sqrt(dot(direction, direction))
        u = jax.random.uniform(magnitude_key, (), DRAW_DTYPE).astype(dtype)
        magnitude = error_bounds[0] + (error_bounds[1] - error_bounds[0]) * u
        X_hat0 = params.X0 + magnitude * jnp.asarray(weights) * direction
        params = eqx.tree_at(lambda p: p.X_hat0, params, X_hat0)
    return params, noise_key


def _sphere_draw(key, bounds, weights, dtype):
    """magnitude * (weights * d): d uniform on the unit sphere, magnitude uniform in bounds."""
    direction_key, magnitude_key = jax.random.split(key)
    direction = jax.random.normal(direction_key, (12,), DRAW_DTYPE).astype(dtype)
    direction = direction / jnp.sqrt(dot(direction, direction))
    u = jax.random.uniform(magnitude_key, (), DRAW_DTYPE).astype(dtype)
    return (bounds[0] + (bounds[1] - bounds[0]) * u) * jnp.asarray(weights, dtype) * direction


def initial_error_weights(study: Study) -> np.ndarray:
    """The study's initial-error weights (ones without an ``initial_error`` section)."""
    initial_error = study.config.initial_error
    return np.asarray(initial_error.weights if initial_error is not None else np.ones(12))


def initial_state_weights(study: Study) -> np.ndarray | None:
    """The weights of the plant's initial offset (None without an ``initial_state`` section)."""
    initial_state = study.config.initial_state
    return None if initial_state is None else np.asarray(initial_state.weights, float)


def trajectory_setup(study: Study) -> Callable:
    """``setup(params, error_bounds, seed_index) -> (params, noise_key)`` of one trajectory.

    Its randomness comes only from (study seed, seed index): the noise key, with
    ``initial_error`` the initial estimate error, with ``initial_state`` the plant's initial
    offset and with ``randomize`` the drawn parameters (:func:`draw_trajectory`; ``error_bounds`` then has four columns: the two ranges).
    """
    randomize_error = study.config.initial_error is not None
    weights = initial_error_weights(study)
    state_weights = initial_state_weights(study)
    study_key = jax.random.key(study.config.seed)
    draws = study.draws

    def setup(params: ClosedLoopParams, error_bounds, seed_index):
        return draw_trajectory(params, error_bounds, seed_index, study_key, weights,
                               randomize_error, state_weights, draws)  # fmt: skip

    return setup
