"""A trajectory's randomness: it depends only on (study seed, seed index).

Seed index s sees the same noise, the same initial-error draw and the same initial plant offset
at every grid point (common random numbers), whatever the chunking, devices or processes.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..config.study import Study
from ..model.linalg import dot
from ..settings import DRAW_DTYPE
from ..simulation.spec import ClosedLoopParams

# The plant's initial offset is drawn from its own stream, folded from the trajectory's key, so
# that the noise and initial-error draws of every existing study stay what they were.
STATE_STREAM = 0x57A7E


def draw_trajectory(params: ClosedLoopParams, error_bounds, seed_index, study_key, weights,
                    randomize_error: bool, state_weights=None):  # fmt: skip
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
    ``initial_error`` the initial estimate error and with ``initial_state`` the plant's initial
    offset (:func:`draw_trajectory`; ``error_bounds`` then has four columns: the two ranges).
    """
    randomize_error = study.config.initial_error is not None
    weights = initial_error_weights(study)
    state_weights = initial_state_weights(study)
    study_key = jax.random.key(study.config.seed)

    def setup(params: ClosedLoopParams, error_bounds, seed_index):
        return draw_trajectory(
            params, error_bounds, seed_index, study_key, weights, randomize_error, state_weights
        )

    return setup
