"""Running a study chunk by chunk on the local devices, resumably.

Trajectories are numbered in C order of (grid point, seed). Chunks of consecutive trajectories
are split over the local devices along the batch axis; with several processes
(``jax.distributed``) chunk c belongs to process ``c % process_count``. Each finished chunk is
written atomically to ``OUT/parts/``; a rerun skips the chunks already there, so an interrupted
sweep resumes and ends with exactly the dataset of an uninterrupted one. When every chunk is
done, process 0 assembles ``OUT/results.zarr`` and ``OUT/summary.csv``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from ..config.study import Study, resolved_yaml
from . import store
from .assemble import assemble, base_outcomes, noise_std_by_point
from .compile import compile_per_device, exported_kernel
from .kernel import make_kernel, outcome_names, stacked_params
from .refine import refine


@dataclass
class SweepReport:
    out: Path
    n_trajectories: int
    computed: int  # trajectories computed by this call (the rest were resumed)
    wall_time_s: float
    dataset_path: Path | None  # None on processes other than 0


def _padded(array: np.ndarray, size: int) -> np.ndarray:
    if len(array) == size:
        return array
    pad = np.repeat(array[-1:], size - len(array), axis=0)
    return np.concatenate([array, pad])


def run_sweep(
    study: Study,
    out: Path,
    chunk_size: int = 1024,
    force: bool = False,
    progress: bool | None = None,
    spmd: bool = False,
    on_chunk: Callable[[int], None] | None = None,
) -> SweepReport:
    """Run (or resume) a study into ``out``; raises ``store.StoreError`` on a conflicting ``out``.

    Each chunk is split evenly over the local devices. By default every device runs the same
    single-device executable on its slice (dispatched asynchronously, so devices work in
    parallel). With ``spmd`` the chunk is one array sharded over the devices
    (``jax.sharding``) and compiled as one partitioned program. Results are bit-reproducible
    for a given chunk size, device count and ``spmd`` choice (a resumed sweep keeps its chunk
    size); other layouts agree to rounding (see :func:`quadjax.simulate_batch`).
    """
    out = Path(out)
    process_index, process_count = jax.process_index(), jax.process_count()
    devices = jax.local_devices()
    # At least 2 trajectories per device: XLA compiles a batch of one as scalar code, whose
    # rounding differs from the vectorised code used for every larger batch.
    per_device = max(2, math.ceil(min(chunk_size, study.n_trajectories) / len(devices)))
    chunk_size = per_device * len(devices)  # a resumed sweep keeps the chunk size it started with
    n_total = study.n_trajectories

    with store.lock(out, process_index):
        manifest = store.open_output(
            out,
            study_hash=study.digest(),
            study_yaml=resolved_yaml(study),
            n_trajectories=n_total,
            chunk_size=chunk_size,
            force=force and process_index == 0,
            writer=process_index == 0,
        )
        chunk_size = manifest["chunk_size"]
        n_chunks = math.ceil(n_total / chunk_size)
        names = outcome_names(study)
        mine = [c for c in range(n_chunks) if c % process_count == process_index]
        todo = [c for c in mine if not store.has_part(out, c, names)]
        start_time = time.perf_counter()
        computed = 0
        runner = None
        if todo:
            runner = _ChunkRunner(study, devices, chunk_size, spmd)
            computed = runner.run(out, todo, names, progress, on_chunk)
        wall = time.perf_counter() - start_time
        store.add_wall_time(out, process_index, wall)

    if process_count > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("quadjax-sweep-parts-written")
    dataset_path = None
    if process_index == 0:
        store.remove_stale_temporaries(out)  # every process has written its parts
        if study.config.refine is not None:  # on process 0, once the base sweep is complete
            with store.lock(out, process_index):
                start_time = time.perf_counter()
                runner = runner or _ChunkRunner(study, devices, chunk_size, spmd)
                base = base_outcomes(study, out, n_chunks, names)
                extra, _ = refine(study, out, runner, names, base, noise_std_by_point(study).ravel(),
                                  on_round=on_chunk)  # fmt: skip
                computed += extra
                seconds = time.perf_counter() - start_time
                store.add_wall_time(out, process_index, seconds)
                wall += seconds
        dataset_path = assemble(study, out, n_chunks, chunk_size)
    return SweepReport(out, n_total, computed, wall, dataset_path)


class _ChunkRunner:
    """Evaluates chunks of consecutive trajectory indices on the local devices."""

    def __init__(self, study: Study, devices, chunk_size: int, spmd: bool):
        self.study, self.devices, self.chunk_size, self.spmd = study, devices, chunk_size, spmd
        # Every device gets the same number (at least 2) of trajectories; chunks are padded.
        self.per_device = max(2, math.ceil(chunk_size / len(devices)))
        self.params = stacked_params(study)
        self.executables = {}  # variant -> one compiled kernel per device
        self.kernels = {}  # variant -> the partitioned kernel (spmd)
        if spmd:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.asarray(devices), ("batch",))
            self.sharding = NamedSharding(mesh, PartitionSpec("batch"))

    def inputs(self, point: np.ndarray, seed: np.ndarray):
        """Kernel inputs of trajectories (grid point, seed index), padded to the chunk."""
        size = self.per_device * len(self.devices)
        point, seed = _padded(point, size), _padded(seed, size)
        return (
            jax.tree.map(lambda leaf: leaf[point], self.params),
            self.study.error_bounds[point],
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
                    outcome[name] = np.empty(len(point), values.dtype)
                outcome[name][mine] = values
        return outcome

    def _evaluate_variant(self, variant: int, point, seed) -> dict[str, np.ndarray]:
        inputs = self.inputs(point, seed)
        if self.spmd:
            if variant not in self.kernels:
                self.kernels[variant] = make_kernel(self.study, variant=variant)
            kernel = self.kernels[variant]
            outcome = jax.device_get(kernel(*jax.device_put(inputs, self.sharding)))
        else:
            size = self.per_device
            slices = [
                jax.tree.map(lambda leaf, i=i: leaf[i * size : (i + 1) * size], inputs)
                for i in range(len(self.devices))
            ]
            if variant not in self.executables:
                program = exported_kernel(self.study, slices[0], variant)
                self.executables[variant] = compile_per_device(
                    program, jax.tree.leaves(slices[0]), self.devices
                )
            pending = [
                executable(*jax.device_put(jax.tree.leaves(part), device))
                for executable, part, device in zip(self.executables[variant], slices, self.devices)
            ]
            parts = jax.device_get(pending)
            outcome = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
        return {name: np.asarray(values)[: len(point)] for name, values in outcome.items()}

    def evaluate(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Outcomes of the trajectories numbered start..stop-1 (C order of point, seed)."""
        index = np.arange(start, stop)
        n_seeds = self.study.config.n_seeds
        return self.evaluate_pairs(index // n_seeds, index % n_seeds)

    def run(self, out: Path, todo: list[int], names, progress, on_chunk) -> int:
        from tqdm import tqdm

        n_total = self.study.n_trajectories
        bounds = [(c * self.chunk_size, min((c + 1) * self.chunk_size, n_total)) for c in todo]
        bar = tqdm(
            total=sum(stop - start for start, stop in bounds),
            unit="traj",
            unit_scale=n_total >= 10_000,
            dynamic_ncols=True,
            disable=(not progress) if progress is not None else None,
            desc=self.study.config.name,
        )
        computed = 0
        with bar:
            for chunk, (start, stop) in zip(todo, bounds):
                part = self.evaluate(start, stop)
                store.write_part(out, chunk, {name: part[name] for name in names})
                computed += stop - start
                bar.update(stop - start)
                if on_chunk is not None:
                    on_chunk(chunk)
        return computed
