"""Divergence detection: one table of reasons, each with its predicate.

At every sensor sample the closed loop evaluates the predicates in table order; the first that
holds is the trajectory's divergence reason, stored as its index in :data:`DIVERGENCE_REASONS`
(0 is ``none``). A diverged trajectory is stopped there, flagged with the reason and the time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class DivergenceCheck(NamedTuple):
    name: str
    meaning: str
    # predicate(state, solver_ok, params, spec) -> bool: True when the trajectory has diverged
    predicate: Callable


def _non_finite(state, solver_ok, params, spec):
    leaves = jax.tree.leaves(state)
    return ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _state_bound(state, solver_ok, params, spec):
    observer = None if state.observer is None else spec.observer.bounded_part(state.observer)
    leaves = jax.tree.leaves((state.X, observer, state.thrust, state.controller, state.rotors))
    return jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in leaves])) > (
        params.metrics.state_bound
    )


def _tilt_limit(state, solver_ok, params, spec):
    return jnp.max(jnp.abs(state.X[6:8])) > params.metrics.tilt_limit


def _thrust_singular(state, solver_ok, params, spec):
    return state.thrust[0] < thrust_floor(params)


def _estimate_out_of_domain(state, solver_ok, params, spec):
    if not spec.feedback.uses_estimate:
        return jnp.asarray(False)
    return ~spec.observer.in_domain(state.observer)


def _solver_failure(state, solver_ok, params, spec):
    return ~solver_ok


DIVERGENCE_CHECKS = (
    DivergenceCheck("non_finite", "a state became NaN or infinite", _non_finite),
    DivergenceCheck(
        "state_bound",
        "a state (plant, estimate, thrust, controller, rotors; not a Riccati or covariance "
        "state) exceeded metrics.state_bound",
        _state_bound,
    ),
    DivergenceCheck("tilt_limit", "|phi| or |theta| exceeded metrics.tilt_limit", _tilt_limit),
    DivergenceCheck(
        "thrust_singular",
        "thrust fell below metrics.thrust_min_fraction of hover (beta singular)",
        _thrust_singular,
    ),
    DivergenceCheck(
        "phi_inverse_domain",
        "the estimate left the domain of the observer's coordinates (erratum h)",
        _estimate_out_of_domain,
    ),
    DivergenceCheck(
        "solver_failure", "the adaptive solver failed in a sample period", _solver_failure
    ),
)
DIVERGENCE_REASONS = ("none", *(check.name for check in DIVERGENCE_CHECKS))


def thrust_floor(params):
    """$u_1$ under which the thrust counts as singular: a fraction of the model's hover thrust."""
    return params.metrics.thrust_min_fraction * params.model.m * params.model.g


def divergence_reason(state, solver_ok, params, spec):
    """Index into :data:`DIVERGENCE_REASONS` of the first check that fails (0: none)."""
    reason = jnp.asarray(0)
    for index in reversed(range(len(DIVERGENCE_CHECKS))):
        fault = DIVERGENCE_CHECKS[index].predicate(state, solver_ok, params, spec)
        reason = jnp.where(fault, index + 1, reason)
    return reason
