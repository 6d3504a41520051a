"""How reverse mode differentiates the loop over sample periods: one swappable object.

As diffrax's ``AbstractAdjoint``, an adjoint is passed in (``SimSpec(adjoint=...)``) and builds
the loop's step over one sample period; the forward values do not depend on it.

- :class:`RecomputePeriods` (the default): each period is checkpointed, so reverse mode keeps
  one carry per period and recomputes its steps; ``stage_loop`` runs the fixed steps of a
  chain tableau with their stages in a ``lax.scan`` (one copy of the vector field in the
  program, so it compiles faster at the same speed): the tuning's 64-bit gradient.
- :class:`KeepStageInputs`: the forward pass keeps the input of every stage, in ``dtype``, and
  the reverse pass transposes the stages from them with a hand-written pullback
  (:func:`~quadjax.simulation.solvers.stage_pullback`): nothing is recomputed from a period's
  start. The tuning's 32-bit gradient.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .solvers import solve_keeping_stage_inputs, stage_pullback


class PeriodParts(NamedTuple):
    """The pieces of one sample period that an adjoint assembles into the loop's step.

    - ``begin(carry, inputs, params, state0) -> (carry, safe_state, held_output, record)``: the
      sample at the period's start (checks, measurement, metrics, record);
    - ``integrate(safe_state, inputs, params, held_output, stage_loop) -> (next_state, ok)``;
    - ``end(carry, next_state, ok) -> carry``;
    - ``field(t0) -> f(tau, y, args)``: the vector field over the period from ``t0``, in its
      own time, with ``args`` a :class:`~quadjax.simulation.spec.FieldArgs`.
    """

    begin: Callable
    integrate: Callable
    end: Callable
    field: Callable


class AbstractAdjoint(eqx.Module):
    """How reverse mode differentiates the closed loop (module docstring)."""

    @abc.abstractmethod
    def period_step(self, parts: PeriodParts, spec) -> Callable:
        """The loop's step ``(carry, inputs, params, state0) -> (carry, record)`` over one
        sample period (``inputs``: a :class:`~quadjax.simulation.spec.PeriodInputs`)."""


class RecomputePeriods(AbstractAdjoint):
    """Checkpoint each sample period: reverse mode recomputes its steps from the carry.

    ``stage_loop``: fixed steps of a chain tableau (euler, heun, rk4) run their stages in a
    ``lax.scan`` (:func:`~quadjax.simulation.solvers.stage_loop_solve`), each stage
    checkpointed; the same arithmetic as the unrolled stages, to rounding.
    """

    stage_loop: bool = eqx.field(default=False, static=True)

    def period_step(self, parts, spec):
        def interval(carry, inputs, params, state0):
            carry, safe_state, held_output, record = parts.begin(carry, inputs, params, state0)
            next_state, ok = parts.integrate(
                safe_state, inputs, params, held_output, self.stage_loop
            )
            return parts.end(carry, next_state, ok), record

        # Reverse mode keeps one carry per sample period and recomputes the period's steps, so
        # gradients through a long horizon need little memory (CSE is harmless in a scan).
        return jax.checkpoint(interval, prevent_cse=False)


class KeepStageInputs(AbstractAdjoint):
    """Keep every stage's input in ``dtype`` (None: the solve's) and transpose the stages from
    them (:func:`period_keeping_stage_inputs`).

    It applies where the steps are fixed, the tableau a chain, no trajectory is kept and no
    state-feedback twin runs beside the loop (:meth:`applies`); elsewhere the loop runs as with
    ``RecomputePeriods(stage_loop=True)``.
    """

    dtype: str | None = eqx.field(default=None, static=True)

    def applies(self, spec) -> bool:
        return (
            spec.rtol is None
            and spec.solver.tableau.chain
            and not spec.save_trajectory
            and not spec.state_feedback_twin
        )

    def period_step(self, parts, spec):
        if not self.applies(spec):
            return RecomputePeriods(stage_loop=True).period_step(parts, spec)

        def end(carry, next_state):
            return parts.end(carry, next_state, jnp.ones_like(carry.solver_ok))

        def begin(*args):
            return parts.begin(*args)[:3]

        dtype = jnp.dtype(self.dtype) if self.dtype else None
        return period_keeping_stage_inputs(begin, end, parts.field, spec, dtype)


def _float_as(leaf, dtype):
    """A floating ``leaf`` cast to ``dtype`` (``float``: JAX's default float); any other
    (integers, booleans, float0 cotangents) unchanged."""
    if dtype is float:
        dtype = jnp.dtype(float)
    return leaf.astype(dtype) if jnp.issubdtype(leaf.dtype, jnp.floating) else leaf


def floats_as(tree, dtype):
    """``tree`` with each floating leaf cast to ``dtype``."""
    return jax.tree.map(lambda leaf: _float_as(leaf, dtype), tree)


def _floats_like(tree, like):
    """``tree`` with each floating leaf cast to the dtype of its counterpart in ``like``."""
    return jax.tree.map(lambda leaf, other: _float_as(leaf, other.dtype), tree, like)


def _add_floats(tree, other):
    """``tree + other`` leaf by leaf where floating; ``tree``'s other leaves (float0) as they are."""
    return jax.tree.map(
        lambda a, b: a + b if jnp.issubdtype(a.dtype, jnp.inexact) else a, tree, other
    )


def period_keeping_stage_inputs(begin, end, field_from, spec, dtype=None):
    """One sample period, ``(carry, inputs, params, state0) -> (carry, None)``, whose reverse
    mode keeps the input of every stage in ``dtype`` and transposes the stages from them.

    ``begin(carry, inputs, params, state0)`` gives ``(carry, safe_state, held_output)`` at the
    period's sample, the period is integrated from ``safe_state`` by
    :func:`~quadjax.simulation.solvers.solve_keeping_stage_inputs` with the vector field
    ``field_from(t0)``, and ``end(carry, next_state)`` gives the carry after it. The forward
    pass is the solve's, in its precision; the reverse pass recomputes ``begin`` from the
    period's inputs and transposes it, ``end`` and the stages
    (:func:`~quadjax.simulation.solvers.stage_pullback`), all in ``dtype`` (None: the inputs'),
    and returns the cotangents in the inputs' own dtypes. Nothing is recomputed from the
    period's start, at the price of one state per stage in memory. In a reduced ``dtype`` every
    stage restarts from its kept input, so rounding does not accumulate along the trajectory,
    only in the cotangents (tests/simulation/test_closed_loop.py measures it).
    """
    from .spec import FieldArgs, PeriodInputs

    tableau = spec.solver.tableau

    def integrate(safe_state, inputs, params, held_output):
        with jax.numpy_rank_promotion("allow"):
            return solve_keeping_stage_inputs(
                tableau, field_from(inputs.k * spec.period), safe_state,
                FieldArgs(params, held_output, inputs.noise, inputs.gust), spec.period,
                spec.substeps,
            )  # fmt: skip

    def forward(carry, inputs, params, state0):
        carry_at_sample, safe_state, held_output = begin(carry, inputs, params, state0)
        next_state, stage_inputs = integrate(safe_state, inputs, params, held_output)
        kept_dtype = dtype or jax.tree.leaves(stage_inputs)[0].dtype
        kept = (carry, inputs, params, state0), floats_as(stage_inputs, kept_dtype)
        return (end(carry_at_sample, next_state), None), kept

    @jax.custom_vjp
    def period(carry, inputs, params, state0):
        return forward(carry, inputs, params, state0)[0]

    def backward(kept, cotangent):
        args, stage_inputs = kept
        kept_dtype = jax.tree.leaves(stage_inputs)[0].dtype
        carry, inputs, params, state0 = floats_as(args, kept_dtype)
        (carry_at_sample, safe_state, held_output), begin_pullback = jax.vjp(
            begin, carry, inputs, params, state0
        )
        # end is linear in next_state: any state stands in for it
        _, end_pullback = jax.vjp(end, carry_at_sample, safe_state)
        ct_carry_at_sample, ct_next_state = end_pullback(floats_as(cotangent[0], kept_dtype))
        with jax.numpy_rank_promotion("allow"):
            ct_safe_state, ct_solve = stage_pullback(
                tableau, field_from(inputs.k * spec.period), stage_inputs,
                FieldArgs(params, held_output, inputs.noise, inputs.gust), spec.period,
                spec.substeps, ct_next_state,
            )  # fmt: skip
        ct_carry, ct_inputs, ct_params, ct_state0 = begin_pullback(
            (ct_carry_at_sample, ct_safe_state, ct_solve.held_output)
        )
        ct_noise, ct_gust = _add_floats(
            (ct_inputs.noise, ct_inputs.gust), (ct_solve.noise, ct_solve.gust)
        )
        ct_inputs = PeriodInputs(ct_inputs.k, ct_noise, ct_gust)
        ct_params = _add_floats(ct_params, ct_solve.params)
        return _floats_like((ct_carry, ct_inputs, ct_params, ct_state0), args)

    period.defvjp(forward, backward)
    return period
