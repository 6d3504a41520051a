"""A trajectory's randomness: it depends only on (study seed, seed index).

Seed index s sees the same noise and the same initial-error draw at every grid point (common
random numbers), whatever the chunking, devices or processes.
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


def draw_trajectory(params: ClosedLoopParams, error_bounds, seed_index, study_key, weights,
                    randomize_error: bool):  # fmt: skip
    """``(params, noise_key)`` of trajectory ``seed_index`` of the stream ``study_key``.

    With ``randomize_error``, X_hat0 = X0 + magnitude * (weights * d), d uniform on the unit
    sphere, magnitude uniform in ``error_bounds``; every argument may be traced. The draws are
    made in :data:`DRAW_DTYPE` and then converted, so that every precision sees the same ones.
    """
    key = jax.random.fold_in(study_key, seed_index)
    noise_key, direction_key, magnitude_key = jax.random.split(key, 3)
    if randomize_error:
        dtype = params.X0.dtype
        direction = jax.random.normal(direction_key, (12,), DRAW_DTYPE).astype(dtype)
        direction = direction / jnp.sqrt(dot(direction, direction))
        u = jax.random.uniform(magnitude_key, (), DRAW_DTYPE).astype(dtype)
        magnitude = error_bounds[0] + (error_bounds[1] - error_bounds[0]) * u
        X_hat0 = params.X0 + magnitude * jnp.asarray(weights) * direction
        params = eqx.tree_at(lambda p: p.X_hat0, params, X_hat0)
    return params, noise_key


def initial_error_weights(study: Study) -> np.ndarray:
    """The study's initial-error weights (ones without an ``initial_error`` section)."""
    initial_error = study.config.initial_error
    return np.asarray(initial_error.weights if initial_error is not None else np.ones(12))


def trajectory_setup(study: Study) -> Callable:
    """``setup(params, error_bounds, seed_index) -> (params, noise_key)`` of one trajectory.

    Its randomness comes only from (study seed, seed index): the noise key and, with
    ``initial_error``, the initial estimate error (:func:`draw_trajectory`).
    """
    randomize_error = study.config.initial_error is not None
    weights = initial_error_weights(study)
    study_key = jax.random.key(study.config.seed)

    def setup(params: ClosedLoopParams, error_bounds, seed_index):
        return draw_trajectory(
            params, error_bounds, seed_index, study_key, weights, randomize_error
        )

    return setup
