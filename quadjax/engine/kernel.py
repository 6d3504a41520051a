"""The study's kernel: trajectory indices in, the outcome of each trajectory out.

One jit-compiled function of a batch of (grid-point parameters, initial-error bounds, seed
index), evaluated in sub-batches that keep the loop's working set in cache
(:mod:`quadjax.engine.batching`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from ..analysis.success import CRITERION_INPUTS
from ..config.randomize import drawn_name
from ..config.study import Study
from ..simulation.adjoint import floats_as
from ..simulation.loop import SimulationResult, simulate_batch
from ..simulation.metrics import SURVIVAL_METRICS, twin_variables
from ..simulation.spec import ClosedLoopParams
from .batching import in_sub_batches
from .randomness import drawn_values, trajectory_setup

FLAG_VARIABLES = ("diverged", "divergence_reason", "divergence_time")


def outcome_names(study: Study) -> list[str]:
    """What the kernel returns per trajectory: the study's metrics, what the success criterion
    needs, the survival metrics (finite for diverged runs), the divergence flags, and with the
    state-feedback twin its variables (:func:`~quadjax.simulation.metrics.twin_variables`), and
    with a ``randomize:`` section each trajectory's drawn values (``drawn_plant_m``)."""
    names = list(study.metric_names)
    twin = twin_variables() if study.has_twin else {}
    drawn = [drawn_name(d.key) for d in study.draws]
    for name in (*CRITERION_INPUTS, *SURVIVAL_METRICS, *FLAG_VARIABLES, *twin, *drawn):
        if name not in names:
            names.append(name)
    return names


def stacked_params(study: Study) -> ClosedLoopParams:
    """All grid points' parameters as one host-side PyTree with a leading grid axis."""
    rows = [scenario.params(array=np.asarray) for scenario in study.scenarios]
    return jax.tree.map(lambda *leaves: np.stack(leaves), *rows)


def make_kernel(
    study: Study,
    sub_batch: int | None = None,
    variant: int = 0,
    outputs: Callable[[SimulationResult, ClosedLoopParams], dict] | None = None,
    save_trajectory: bool = False,
) -> Callable:
    """``kernel(scenarios, error_bounds, seed_index) -> {name: (batch,) array}``, jit-compiled,
    for the grid points of ``variant`` (its static settings).

    ``outputs(result, params)`` chooses what it returns of each batch's
    :class:`~quadjax.simulation.loop.SimulationResult` and drawn parameters (default: the
    :func:`outcome_names` of the metrics); ``save_trajectory`` keeps the records it may read.
    """
    spec = study.variant_spec(variant, save_trajectory=save_trajectory)
    names = outcome_names(study)
    setup = trajectory_setup(study)
    if outputs is None:

        draws = study.draws

        def outputs(result, params):
            # stored in JAX's default float whatever the precision: variants of one study at
            # different precisions share one store
            values = {**result.metrics, **drawn_values(params, draws)}
            return {name: floats_as(values[name], float) for name in names}

    def kernel(params: ClosedLoopParams, error_bounds, seed_index):
        params, keys = jax.vmap(setup)(params, error_bounds, seed_index)
        return outputs(simulate_batch(params, keys, spec), params)

    return jax.jit(in_sub_batches(kernel, sub_batch))
