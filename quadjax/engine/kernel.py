"""The study's kernel: trajectory indices in, the outcome of each trajectory out.

One jit-compiled function of a batch of (grid-point parameters, initial-error bounds, seed
index), evaluated in sub-batches that keep the loop's working set in cache.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..analysis.success import CRITERION_INPUTS
from ..config.study import Study
from ..simulation.closed_loop import ClosedLoopParams, simulate_batch
from ..simulation.metrics import SURVIVAL_METRICS
from .randomness import trajectory_setup

FLAG_VARIABLES = ("diverged", "divergence_reason", "divergence_time")


def outcome_names(study: Study) -> list[str]:
    """What the kernel returns per trajectory: the study's metrics, what the success criterion
    needs, the survival metrics (finite for diverged runs) and the divergence flags."""
    names = list(study.metric_names)
    for name in (*CRITERION_INPUTS, *SURVIVAL_METRICS, *FLAG_VARIABLES):
        if name not in names:
            names.append(name)
    return names


def stacked_params(study: Study) -> ClosedLoopParams:
    """All grid points' parameters as one host-side PyTree with a leading grid axis."""
    rows = [scenario.params(array=np.asarray) for scenario in study.scenarios]
    return jax.tree.map(lambda *leaves: np.stack(leaves), *rows)


# Trajectories integrated side by side on one device; larger batches run as a sequence of such
# sub-batches. On a CPU the loop's working set must stay in a core's cache (the sizes tried are
# in docs/performance.md); a GPU wants many, but its memory bounds them (the noise of one 10 s
# trajectory alone is 32 kB).
SUB_BATCH = {"cpu": 256}
SUB_BATCH_OTHER = 131_072


def sub_batch_size(platform: str | None = None) -> int:
    """Trajectories per sub-batch on ``platform`` (default: that of the local devices)."""
    return SUB_BATCH.get(platform or jax.local_devices()[0].platform, SUB_BATCH_OTHER)


def in_sub_batches(fn: Callable, max_batch: int | None = None) -> Callable:
    """``fn`` over a batch (leading axis of every argument), run ``max_batch`` at most at a time.

    The batch is cut into equal sub-batches (padded by repeating its last entry), evaluated one
    after the other by ``lax.map``. Trajectories are independent, so results do not change.
    """

    max_batch = max_batch or sub_batch_size()

    def batched(*args):
        n = jax.tree.leaves(args)[0].shape[0]
        count = math.ceil(n / max_batch)
        if count <= 1:
            return fn(*args)
        size = math.ceil(n / count)

        def split(leaf):
            pad = jnp.repeat(leaf[-1:], count * size - n, axis=0)
            return jnp.concatenate([leaf, pad]).reshape(count, size, *leaf.shape[1:])

        out = jax.lax.map(lambda chunk: fn(*chunk), jax.tree.map(split, args))
        return jax.tree.map(lambda leaf: leaf.reshape(count * size, *leaf.shape[2:])[:n], out)

    return batched


def make_kernel(study: Study, sub_batch: int | None = None, variant: int = 0) -> Callable:
    """``kernel(scenarios, error_bounds, seed_index) -> {name: (batch,) array}``, jit-compiled,
    for the grid points of ``variant`` (its static settings)."""
    spec = study.variant_scenario(variant).spec()
    names = outcome_names(study)
    setup = trajectory_setup(study)

    def kernel(params: ClosedLoopParams, error_bounds, seed_index):
        metrics = simulate_batch(*jax.vmap(setup)(params, error_bounds, seed_index), spec).metrics
        return {name: metrics[name] for name in names}

    return jax.jit(in_sub_batches(kernel, sub_batch))
