"""The closed loop as one compiled, batched solve: solvers, divergence checks, metrics.

Public building blocks (for one's own programs around the closed loop):
:func:`~quadjax.simulation.closed_loop.closed_loop_vector_field`,
:func:`~quadjax.simulation.closed_loop.initial_state` and
:func:`~quadjax.simulation.closed_loop.sensor_noise`.
"""

from .closed_loop import (
    ClosedLoopParams,
    ClosedLoopState,
    SimSpec,
    SimulationResult,
    closed_loop_vector_field,
    initial_state,
    sensor_noise,
    simulate,
    simulate_batch,
)

__all__ = [
    "ClosedLoopParams",
    "ClosedLoopState",
    "SimSpec",
    "SimulationResult",
    "closed_loop_vector_field",
    "initial_state",
    "sensor_noise",
    "simulate",
    "simulate_batch",
]
