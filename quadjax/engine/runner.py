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

from ..config.study import Study, resolved_yaml
from . import store
from .adaptive import AdaptiveRun, assemble_map
from .assemble import assemble, base_outcomes, noise_std_by_point, results_attrs
from .batching import per_device_count
from .evaluator import TrajectoryEvaluator
from .kernel import outcome_names
from .pilot import PilotResult, choose_numerics, write_pilot
from .refine import refine


@dataclass
class SweepReport:
    out: Path
    n_trajectories: int
    computed: int  # trajectories computed by this call (the rest were resumed)
    wall_time_s: float
    dataset_path: Path | None  # None on processes other than 0
    pilot: PilotResult | None = None  # how the step and precision were chosen, if piloted
    repaired: list[str] | None = None  # with ``repair``: what was found damaged and redone


def run_sweep(
    study: Study,
    out: Path,
    chunk_size: int = 1024,
    force: bool = False,
    progress: bool | None = None,
    spmd: bool = False,
    on_chunk: Callable[[int], None] | None = None,
    log: Callable[[str], None] | None = None,
    repair: bool = False,
) -> SweepReport:
    """Run (or resume) a study into ``out``; raises ``store.StoreError`` on a conflicting ``out``.

    Each chunk is split evenly over the local devices. By default every device runs the same
    single-device executable on its slice (dispatched asynchronously, so devices work in
    parallel). With ``spmd`` the chunk is one array sharded over the devices
    (``jax.sharding``) and compiled as one partitioned program. Results are bit-reproducible
    for a given chunk size, device count and ``spmd`` choice (a resumed sweep keeps its chunk
    size); other layouts agree to rounding (see :func:`quadjax.simulate_batch`).

    A study whose step or precision is left to the pilot runs it first
    (:mod:`quadjax.engine.pilot`, on process 0; reused when the study was piloted before) and
    records the choice in ``OUT/study.yaml``, ``pilot.json`` and ``pilot.csv``; ``log`` gets its
    lines (default: printed unless ``progress`` is False).

    With ``repair``, ``out`` must hold this study already: its parts are checked (a damaged or
    missing one is recomputed, and only those), ``results.zarr``, ``summary.csv`` and a damaged
    ``trajectories.nc`` are rebuilt, and ``SweepReport.repaired`` says what was found.
    """
    out = Path(out)
    process_index, process_count = jax.process_index(), jax.process_count()
    devices = jax.local_devices()
    per_device = per_device_count(min(chunk_size, study.n_trajectories), len(devices))
    chunk_size = per_device * len(devices)  # a resumed sweep keeps the chunk size it started with
    n_total = study.n_trajectories
    if log is None:
        log = print if progress is not False else (lambda line: None)

    repaired = None
    if repair:
        if not store.read_manifest(out):
            raise store.StoreError(f"{out}: holds no sweep to repair (no {store.MANIFEST})")
        if force:
            raise store.StoreError(f"{out}: --repair keeps what is sound; it cannot --force")
        repaired = []
    pilot = None
    if study.needs_pilot and process_index == 0:
        study, pilot = choose_numerics(study, out, devices, chunk_size, log)
    if study.needs_pilot:  # the other processes: the choice process 0 wrote
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("quadjax-pilot-written")
        study, pilot = choose_numerics(study, out, devices, chunk_size, log)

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
        if pilot is not None and process_index == 0:
            write_pilot(out, pilot)
        if process_count > 1 and pilot is not None and process_index == 0:
            from jax.experimental import multihost_utils

            multihost_utils.sync_global_devices("quadjax-pilot-written")
        chunk_size = manifest["chunk_size"]
        n_chunks = math.ceil(n_total / chunk_size)
        names = outcome_names(study)
        mine = [c for c in range(n_chunks) if c % process_count == process_index]
        todo = [c for c in mine if not store.has_part(out, c, names)]
        if repaired is not None:
            redo = sum(min(chunk_size, n_total - c * chunk_size) for c in todo)
            repaired.append(
                f"parts: {len(todo)} of {len(mine)} damaged or missing, recomputed now "
                f"({redo} trajectories)"
                if todo
                else f"parts: all {len(mine)} sound"
            )
            repaired.extend(store.damaged_outputs(out) if process_index == 0 else [])
        start_time = time.perf_counter()
        computed = 0
        runner = None
        if todo:
            runner = TrajectoryEvaluator(study, devices, chunk_size, spmd)
            computed = _run_chunks(runner, out, todo, names, progress, on_chunk)
        wall = time.perf_counter() - start_time
        if pilot is not None and pilot.run_now:
            wall += pilot.seconds  # the pilot's cost is part of the sweep's
        store.add_wall_time(out, process_index, wall)

    if process_count > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("quadjax-sweep-parts-written")
    dataset_path = None
    if study.adaptive is not None:  # every process runs the rounds; process 0 plans them
        with store.lock(out, process_index):
            start_time = time.perf_counter()
            runner = runner or TrajectoryEvaluator(study, devices, chunk_size, spmd)
            base = base_outcomes(study, out, n_chunks, names)
            adaptive = AdaptiveRun(study, out, runner, names, base)
            before = computed
            computed += adaptive.run(on_round=on_chunk, log=log if process_index == 0 else None)
            if repaired is not None:
                repaired.append(
                    f"adaptive rounds: {adaptive.recomputed_chunks} chunks damaged or missing, "
                    f"recomputed now ({computed - before} trajectories)"
                    if adaptive.recomputed_chunks
                    else "adaptive rounds: all sound"
                )
            seconds = time.perf_counter() - start_time
            store.add_wall_time(out, process_index, seconds)
            wall += seconds
        _sync_processes(process_count, "quadjax-adaptive-done")
        if process_index == 0:
            store.remove_stale_temporaries(out)
            dataset_path = assemble_map(adaptive, base, results_attrs(study, out, chunk_size))
        return SweepReport(out, adaptive.state.spent, computed, wall, dataset_path, pilot, repaired)
    if process_index == 0:
        store.remove_stale_temporaries(out)  # every process has written its parts
        if study.config.refine is not None:  # on process 0, once the base sweep is complete
            with store.lock(out, process_index):
                start_time = time.perf_counter()
                runner = runner or TrajectoryEvaluator(study, devices, chunk_size, spmd)
                base = base_outcomes(study, out, n_chunks, names)
                extra, _ = refine(study, out, runner, names, base, noise_std_by_point(study).ravel(),
                                  on_round=on_chunk)  # fmt: skip
                computed += extra
                seconds = time.perf_counter() - start_time
                store.add_wall_time(out, process_index, seconds)
                wall += seconds
        dataset_path = assemble(study, out, n_chunks, chunk_size)
    return SweepReport(out, n_total, computed, wall, dataset_path, pilot, repaired)


def _sync_processes(process_count: int, name: str) -> None:
    if process_count > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _run_chunks(runner: TrajectoryEvaluator, out: Path, todo: list[int], names, progress,
                on_chunk) -> int:  # fmt: skip
    """Evaluate and write the chunks ``todo``, with a progress bar; returns the trajectories."""
    from tqdm import tqdm

    study = runner.study
    n_total, chunk_size = study.n_trajectories, runner.chunk_size
    bounds = [(c * chunk_size, min((c + 1) * chunk_size, n_total)) for c in todo]
    bar = tqdm(
        total=sum(stop - start for start, stop in bounds),
        unit="traj",
        unit_scale=n_total >= 10_000,
        dynamic_ncols=True,
        disable=(not progress) if progress is not None else None,
        desc=study.config.name,
    )
    computed = 0

    def store_part(chunk, start, stop, part):
        nonlocal computed
        store.write_part(out, chunk, {name: part[name] for name in names})
        computed += stop - start
        bar.update(stop - start)
        if on_chunk is not None:
            on_chunk(chunk)

    with bar:
        # The devices compute the next chunk while the host stores the last one; one chunk at a
        # time is in flight (two would share the devices' threads and their caches).
        pending = None
        for chunk, (start, stop) in zip(todo, bounds):
            if pending is None:
                pending = (chunk, start, stop, runner.submit(start, stop))
                continue
            done_chunk, done_start, done_stop, outcome = pending
            part = outcome()
            pending = (chunk, start, stop, runner.submit(start, stop))
            store_part(done_chunk, done_start, done_stop, part)
        if pending is not None:
            done_chunk, done_start, done_stop, outcome = pending
            store_part(done_chunk, done_start, done_stop, outcome())
    return computed
