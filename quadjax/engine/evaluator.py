"""Evaluating any set of a study's trajectories on the local devices.

A trajectory is a (grid point, seed index) pair. :class:`TrajectoryEvaluator` runs pairs in
batches of one fixed shape through the study's kernel, each variant's pairs through that
variant's program, split over the local devices (:mod:`quadjax.engine.batching`). Sweeps, their
refinement rounds and the evaluation of certificates along trajectories all run through it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from ..config.study import Study
from .batching import DeviceSplit, pad_rows, per_device_count
from .compile import exported_kernel
from .kernel import make_kernel, stacked_params


class TrajectoryEvaluator:
    """Outcomes of (grid point, seed) pairs of ``study``, ``chunk_size`` pairs at a time.

    By default every device runs the same single-device executable of the study's kept kernel
    (:func:`~quadjax.engine.compile.exported_kernel`) on its slice. With ``spmd`` a chunk is
    one array sharded over the devices (``jax.sharding``) and compiled as one partitioned
    program. With ``outputs(result, params)`` (and ``save_trajectory``) the kernel returns
    those instead of the metrics (:func:`~quadjax.engine.kernel.make_kernel`), compiled with
    ``jax.jit``; ``params`` replaces the study's stacked grid parameters (the same PyTree, a
    leading grid axis). ``compiler_options``: XLA's options for the kept kernel (None: XLA's
    defaults).
    """

    def __init__(
        self,
        study: Study,
        devices,
        chunk_size: int,
        spmd: bool = False,
        outputs: Callable | None = None,
        save_trajectory: bool = False,
        params=None,
        compiler_options: dict | None = None,
    ):
        self.study, self.spmd = study, spmd
        self.compiler_options = compiler_options
        self.outputs, self.save_trajectory = outputs, save_trajectory
        self.split = DeviceSplit(devices, per_device_count(chunk_size, len(devices)))
        self.chunk_size = chunk_size
        self.params = stacked_params(study) if params is None else params
        self.error_bounds = study.error_bounds  # per row of params: initial-error magnitudes
        self.executables = {}  # variant -> one compiled kernel per device
        self.kernels = {}  # variant -> the partitioned kernel (spmd)
        if spmd:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.asarray(devices), ("batch",))
            self.sharding = NamedSharding(mesh, PartitionSpec("batch"))

    def inputs(self, point: np.ndarray, seed: np.ndarray):
        """Kernel inputs of trajectories (grid point, seed index), padded to the chunk."""
        point, seed = pad_rows((point, seed), self.split.size)
        return (
            jax.tree.map(lambda leaf: leaf[point], self.params),
            self.error_bounds[point],
            seed.astype(np.int64),
        )

    def evaluate_pairs(self, point: np.ndarray, seed: np.ndarray) -> dict[str, np.ndarray]:
        """Outcomes of the trajectories (point[i], seed[i]), at most one chunk of them.

        Each variant's trajectories run through that variant's kernel (a chunk that spans two
        variants runs twice, each time padded to the chunk's shape).
        """
        variant = self.study.variant_of_points(point)
        if (variant == variant[0]).all():
            return self._evaluate_variant(int(variant[0]), point, seed)
        outcome = {}
        for v in np.unique(variant):
            mine = variant == v
            part = self._evaluate_variant(int(v), point[mine], seed[mine])
            for name, values in part.items():
                if name not in outcome:
                    outcome[name] = np.empty((len(point), *values.shape[1:]), values.dtype)
                outcome[name][mine] = values
        return outcome

    def _kernel(self, variant: int) -> Callable:
        return make_kernel(
            self.study, variant=variant, outputs=self.outputs, save_trajectory=self.save_trajectory
        )

    def _evaluate_variant(self, variant: int, point, seed) -> dict[str, np.ndarray]:
        return self._dispatch_variant(variant, point, seed)()

    def _dispatch_variant(self, variant: int, point, seed) -> Callable[[], dict]:
        """Start the variant's trajectories; the returned function waits for their outcomes."""
        inputs = self.inputs(point, seed)
        if self.spmd:
            if variant not in self.kernels:
                self.kernels[variant] = self._kernel(variant)
            pending = self.kernels[variant](*jax.device_put(inputs, self.sharding))
            return lambda: {
                name: np.asarray(values)[: len(point)]
                for name, values in jax.device_get(pending).items()
            }
        if variant not in self.executables:
            example = self.split.slices(inputs)[0]
            if self.outputs is None:
                program = exported_kernel(self.study, example, variant, self.compiler_options)
            else:
                kernel, treedef = self._kernel(variant), jax.tree.structure(example)
                program = jax.jit(lambda *leaves: kernel(*jax.tree.unflatten(treedef, leaves)))
            self.executables[variant] = self.split.compile(program, example)
        pending = self.split.dispatch(self.executables[variant], inputs)
        return lambda: self.split.collect(pending, len(point))

    def _pairs(self, start: int, stop: int):
        index = np.arange(start, stop)
        n_seeds = self.study.config.n_seeds
        return index // n_seeds, index % n_seeds

    def evaluate(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Outcomes of the trajectories numbered start..stop-1 (C order of point, seed)."""
        return self.evaluate_pairs(*self._pairs(start, stop))

    def submit(self, start: int, stop: int) -> Callable[[], dict[str, np.ndarray]]:
        """:meth:`evaluate` started without waiting: the returned function waits for the
        outcomes, so the caller can store one chunk while the devices compute the next (a
        chunk that spans two variants is computed at once)."""
        point, seed = self._pairs(start, stop)
        variant = self.study.variant_of_points(point)
        if (variant == variant[0]).all():
            return self._dispatch_variant(int(variant[0]), point, seed)
        outcome = self.evaluate_pairs(point, seed)
        return lambda: outcome

    def evaluate_all(self) -> dict[str, np.ndarray]:
        """Outcomes of every trajectory of the study, each shaped ``(grid..., seed, ...)``."""
        n = self.study.n_trajectories
        parts = [
            self.evaluate(start, min(start + self.split.size, n))
            for start in range(0, n, self.split.size)
        ]
        joined = jax.tree.map(lambda *leaves: np.concatenate(leaves), *parts)
        shape = (*self.study.shape, self.study.config.n_seeds)
        return jax.tree.map(lambda leaf: leaf.reshape(*shape, *leaf.shape[1:]), joined)
