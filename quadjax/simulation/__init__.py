"""The closed loop as one compiled, batched solve.

- :mod:`~quadjax.simulation.spec`: the static settings (:class:`SimSpec`), the numeric inputs
  (:class:`ClosedLoopParams`) and the state of a solve;
- :mod:`~quadjax.simulation.loop`: the vector field, the loop over sensor samples,
  :func:`simulate_batch` and :func:`simulate`;
- :mod:`~quadjax.simulation.adjoint`: how reverse mode differentiates the loop;
- :mod:`~quadjax.simulation.solvers`, :mod:`~quadjax.simulation.metrics`,
  :mod:`~quadjax.simulation.divergence`, :mod:`~quadjax.simulation.feedback`.

Public building blocks (for one's own programs around the closed loop):
:func:`~quadjax.simulation.loop.closed_loop_vector_field`,
:func:`~quadjax.simulation.loop.initial_state` and :func:`~quadjax.simulation.loop.sensor_noise`.
"""

from .adjoint import AbstractAdjoint, KeepStageInputs, RecomputePeriods
from .loop import (
    SimulationResult,
    closed_loop_vector_field,
    initial_state,
    sensor_noise,
    simulate,
    simulate_batch,
)
from .spec import ClosedLoopParams, ClosedLoopState, FieldArgs, PeriodInputs, SimSpec

__all__ = [
    "AbstractAdjoint",
    "ClosedLoopParams",
    "ClosedLoopState",
    "FieldArgs",
    "KeepStageInputs",
    "PeriodInputs",
    "RecomputePeriods",
    "SimSpec",
    "SimulationResult",
    "closed_loop_vector_field",
    "initial_state",
    "sensor_noise",
    "simulate",
    "simulate_batch",
]
