"""The sweep engine: one compiled, batched kernel per study, run chunk by chunk.

Trajectories are numbered in C order of (grid point, seed). Chunks of consecutive trajectories
are sharded over the local devices along the batch axis; with several processes
(``jax.distributed``) chunk c belongs to process ``c % process_count``. Each finished chunk is
written atomically to ``OUT/parts/``; a rerun skips the chunks already there, so an interrupted
sweep resumes and ends with exactly the dataset of an uninterrupted one. When every chunk is
done, process 0 assembles ``OUT/results.zarr`` and ``OUT/summary.csv``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import store
from .closed_loop import Scenario, simulate_batch
from .metrics import DIVERGENCE_REASONS, METRIC_UNITS
from .small_linalg import dot
from .study import Study, resolved_yaml

FLAG_VARIABLES = ("diverged", "divergence_reason", "divergence_time", "success")


def outcome_names(study: Study) -> list[str]:
    return study.metric_names + list(FLAG_VARIABLES)


def stacked_scenarios(study: Study) -> Scenario:
    """All grid points' scenarios as one host-side PyTree with a leading grid axis."""
    rows = [config.to_scenario(array=np.asarray) for config in study.scenarios]
    return jax.tree.map(lambda *leaves: np.stack(leaves), *rows)


def trajectory_setup(study: Study) -> Callable:
    """``setup(scenario, error_bounds, seed_index) -> (scenario, noise_key)`` of one trajectory.

    Its randomness comes only from (study seed, seed index): the noise key and, with
    ``initial_error``, X_hat0 = X0 + magnitude * (weights * d), d uniform on the unit sphere,
    magnitude uniform in ``error_bounds``.
    """
    randomize_error = study.config.initial_error is not None
    weights = np.asarray(study.config.initial_error.weights if randomize_error else np.ones(12))
    study_key = jax.random.key(study.config.seed)

    def setup(scenario: Scenario, error_bounds, seed_index):
        key = jax.random.fold_in(study_key, seed_index)
        noise_key, direction_key, magnitude_key = jax.random.split(key, 3)
        if randomize_error:
            direction = jax.random.normal(direction_key, (12,), scenario.X0.dtype)
            direction = direction / jnp.sqrt(dot(direction, direction))
            u = jax.random.uniform(magnitude_key, (), scenario.X0.dtype)
            magnitude = error_bounds[0] + (error_bounds[1] - error_bounds[0]) * u
            X_hat0 = scenario.X0 + magnitude * jnp.asarray(weights) * direction
            scenario = eqx.tree_at(lambda s: s.X_hat0, scenario, X_hat0)
        return scenario, noise_key

    return setup


# Trajectories integrated side by side on one device; larger batches run as a sequence of such
# sub-batches. On a CPU the loop's working set must stay in a core's cache (256 per device ran
# 1.5x faster than 2048); a GPU wants many, but its memory bounds them (the noise of one 10 s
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


def make_kernel(study: Study, sub_batch: int | None = None) -> Callable:
    """``kernel(scenarios, error_bounds, seed_index) -> {name: (batch,) array}``, jit-compiled."""
    spec = study.scenarios[0].to_spec()
    names = outcome_names(study)
    setup = trajectory_setup(study)

    def kernel(scenarios: Scenario, error_bounds, seed_index):
        metrics = simulate_batch(
            *jax.vmap(setup)(scenarios, error_bounds, seed_index), spec
        ).metrics
        return {name: metrics[name] for name in names}

    return jax.jit(in_sub_batches(kernel, sub_batch))


def kept_trajectories(study: Study):
    """Full trajectories of seeds 0..keep_trajectories-1 at every grid point, as a Dataset."""
    import xarray as xr

    from .plant import INPUT_NAMES, STATE_NAMES

    keep = min(study.config.keep_trajectories, study.config.n_seeds)
    spec = study.scenarios[0].to_spec(save_trajectory=True)
    setup = trajectory_setup(study)
    scenarios = stacked_scenarios(study)
    point = np.repeat(np.arange(study.n_points), keep)
    seed = np.tile(np.arange(keep), study.n_points)
    run = jax.jit(lambda s, b, i: simulate_batch(*jax.vmap(setup)(s, b, i), spec).trajectory)
    records = jax.device_get(
        run(jax.tree.map(lambda leaf: leaf[point], scenarios), study.error_bounds[point], seed)
    )
    shape = (*study.shape, keep, spec.n_samples)
    dims = [d.name for d in study.dimensions] + ["seed", "time"]
    names = {"X": "state", "X_hat": "state", "u": "input", "sigma": "surface"}
    ds = xr.Dataset(
        {k: (dims + [v], np.asarray(records[k]).reshape(*shape, -1)) for k, v in names.items()},
        coords={
            "time": np.arange(spec.n_samples) / spec.rate_hz,
            "seed": np.arange(keep),
            "state": list(STATE_NAMES),
            "input": list(INPUT_NAMES),
            "surface": ["x", "y", "z", "psi"],
            **{
                key: (dim.name, values)
                for dim in study.dimensions
                for key, values in dim.values.items()
            },
        },
    )
    return ds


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
    size); other layouts agree to rounding (see :func:`quadjax.closed_loop.simulate_batch`).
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
        dataset_path = assemble(study, out, n_chunks, chunk_size)
    return SweepReport(out, n_total, computed, wall, dataset_path)


def _source_digest() -> str:
    """Hash of quadjax's own source files: a kept kernel is valid only for the code that made it."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()


def exported_kernel(study: Study, example_args: tuple) -> Callable:
    """The study's kernel as a ``jax.export`` module over the flat list of input arrays.

    ``program(*jax.tree.leaves(args))`` computes ``kernel(*args)``. When
    JAX's persistent compilation cache is on (the CLI turns it on), the serialized module is
    kept beside it, keyed by everything the kernel depends on, so that a warm start skips
    tracing and lowering as well as compiling. Cold or warm, the same module runs.
    """
    leaves, treedef = jax.tree.flatten(example_args)
    avals = [jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype) for leaf in leaves]
    cache_dir = jax.config.jax_compilation_cache_dir
    path = None
    if cache_dir:
        config = study.config
        weights = config.initial_error.weights if config.initial_error is not None else None
        identity = repr((
            study.scenarios[0].to_spec(), outcome_names(study), weights, config.seed,
            sub_batch_size(), jax.local_devices()[0].platform, jax.config.jax_enable_x64,
            store.package_versions(), _source_digest(), str(treedef), [str(a) for a in avals],
        ))  # fmt: skip
        path = Path(cache_dir) / "quadjax-kernels" / hashlib.sha256(identity.encode()).hexdigest()
    exported = None
    if path is not None and path.exists():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 (a damaged or foreign file is rebuilt)
            exported = None
    if exported is None:
        kernel = make_kernel(study)
        flat = jax.jit(lambda *flat_args: kernel(*jax.tree.unflatten(treedef, flat_args)))
        exported = jax.export.export(flat)(*avals)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                store.atomic_write_bytes(path, bytes(exported.serialize()))
            except (OSError, ImportError):
                pass  # an unwritable cache only costs time
    return jax.jit(exported.call)


def compile_per_device(jitted: Callable, example_args: tuple, devices) -> list:
    """``jitted`` compiled for each device, for arguments shaped like ``example_args``.

    Tracing and lowering are shared; XLA compiles the copies in parallel threads. Every copy is
    the same single-device program, so a trajectory's result does not depend on its device.
    """
    from concurrent.futures import ThreadPoolExecutor

    from jax.sharding import SingleDeviceSharding

    def lowered(device):
        sharding = SingleDeviceSharding(device)
        specs = jax.tree.map(
            lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype, sharding=sharding),
            example_args,
        )
        return jitted.trace(*specs).lower()

    lowerings = [lowered(device) for device in devices]
    with ThreadPoolExecutor(len(lowerings)) as pool:
        return list(pool.map(lambda lowering: lowering.compile(), lowerings))


class _ChunkRunner:
    """Evaluates chunks of consecutive trajectory indices on the local devices."""

    def __init__(self, study: Study, devices, chunk_size: int, spmd: bool):
        self.study, self.devices, self.chunk_size, self.spmd = study, devices, chunk_size, spmd
        # Every device gets the same number (at least 2) of trajectories; chunks are padded.
        self.per_device = max(2, math.ceil(chunk_size / len(devices)))
        self.scenarios = stacked_scenarios(study)
        self.executables = None
        if spmd:
            self.kernel = make_kernel(study)
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.asarray(devices), ("batch",))
            self.sharding = NamedSharding(mesh, PartitionSpec("batch"))

    def inputs(self, start: int, stop: int):
        n_seeds = self.study.config.n_seeds
        index = _padded(np.arange(start, stop), self.per_device * len(self.devices))
        point = index // n_seeds
        return (
            jax.tree.map(lambda leaf: leaf[point], self.scenarios),
            self.study.error_bounds[point],
            (index % n_seeds).astype(np.int64),
        )

    def evaluate(self, start: int, stop: int) -> dict[str, np.ndarray]:
        inputs = self.inputs(start, stop)
        if self.spmd:
            outcome = jax.device_get(self.kernel(*jax.device_put(inputs, self.sharding)))
        else:
            size = self.per_device
            slices = [
                jax.tree.map(lambda leaf, i=i: leaf[i * size : (i + 1) * size], inputs)
                for i in range(len(self.devices))
            ]
            if self.executables is None:
                program = exported_kernel(self.study, slices[0])
                self.executables = compile_per_device(
                    program, jax.tree.leaves(slices[0]), self.devices
                )
            pending = [
                executable(*jax.device_put(jax.tree.leaves(part), device))
                for executable, part, device in zip(self.executables, slices, self.devices)
            ]
            parts = jax.device_get(pending)
            outcome = {k: np.concatenate([part[k] for part in parts]) for k in parts[0]}
        return {name: np.asarray(values)[: stop - start] for name, values in outcome.items()}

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


def assemble(study: Study, out: Path, n_chunks: int, chunk_size: int) -> Path:
    """Gather every part into the labelled ``results.zarr`` and ``summary.csv`` (atomically)."""
    import xarray as xr

    names = outcome_names(study)
    parts = [store.read_part(out, c, names) for c in range(n_chunks)]
    flat = {
        name: np.concatenate([p[name] for p in parts])[: study.n_trajectories] for name in names
    }
    shape = (*study.shape, study.config.n_seeds)
    dims = [d.name for d in study.dimensions] + ["seed"]
    coords: dict = {"seed": ("seed", np.arange(study.config.n_seeds))}
    for dim in study.dimensions:
        for key, values in dim.values.items():
            coords[key] = (dim.name, values)
        if dim.name not in dim.values:
            coords[dim.name] = (dim.name, np.arange(dim.size))
    variables = {}
    for name in names:
        values = flat[name].reshape(shape)
        attrs = {"units": METRIC_UNITS.get(name, "")}
        if name == "divergence_reason":
            values = values.astype(np.int8)
            attrs = {
                "flag_values": list(range(len(DIVERGENCE_REASONS))),
                "flag_meanings": " ".join(DIVERGENCE_REASONS),
            }
        elif name in ("diverged", "success"):
            values = values.astype(bool)
            attrs = {}
        elif name == "divergence_time":
            attrs = {"units": "s", "long_name": "time of divergence (NaN: none)"}
        variables[name] = (dims, values, attrs)
    ds = xr.Dataset(
        variables,
        coords=coords,
        attrs={
            "study": resolved_yaml(study),
            "study_hash": study.digest(),
            "n_trajectories": study.n_trajectories,
            "chunk_size": chunk_size,
            "versions": json.dumps(store.package_versions()),
            "git_commit": store.git_commit(),
            "devices": json.dumps(store.device_description()),
            "wall_time_s": store.wall_time(out),
        },
    )
    path = out / "results.zarr"
    tmp = out / f".results.zarr.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    ds.to_zarr(tmp, mode="w", zarr_format=2, consolidated=True)
    store.replace_directory(tmp, path)
    summary_table(ds, study).to_csv(out / ".summary.csv.tmp", index=False)
    os.replace(out / ".summary.csv.tmp", out / "summary.csv")
    if study.config.keep_trajectories and not (out / "trajectories.nc").exists():
        kept_trajectories(study).to_netcdf(out / ".trajectories.nc.tmp")
        os.replace(out / ".trajectories.nc.tmp", out / "trajectories.nc")
    return path


SUMMARY_COSTS = ("position_rms_window", "iae_position", "estimation_rms_position")


def summary_table(ds, study: Study):
    """Per grid point: axis values, success and divergence rates, cost quantiles over seeds."""
    import pandas as pd

    point_dims = [d.name for d in study.dimensions]
    stacked = ds.stack(point=point_dims) if point_dims else ds.expand_dims(point=[0])
    rows = []
    for i in range(stacked.sizes["point"]):
        sel = stacked.isel(point=i)
        row = {key: float(sel[key]) for dim in study.dimensions for key in dim.values}
        row["n"] = int(sel.sizes["seed"])
        row["success_rate"] = float(sel["success"].mean())
        row["diverged_rate"] = float(sel["diverged"].mean())
        for cost in SUMMARY_COSTS:
            if cost in sel:
                values = sel[cost].values
                finite = values[np.isfinite(values)]
                for q in (5, 50, 95):
                    row[f"{cost}_q{q:02d}"] = (
                        float(np.percentile(finite, q)) if finite.size else float("nan")
                    )
        rows.append(row)
    return pd.DataFrame(rows)


def success_by_axis(ds, study: Study) -> list[str]:
    """Lines of a short table: the success rate along each dimension (others averaged)."""
    lines = [
        f"success rate {float(ds['success'].mean()):.3f} over {study.n_trajectories} trajectories"
    ]
    for dim in study.dimensions:
        rates = ds["success"].mean([d for d in ds["success"].dims if d != dim.name]).values
        for key, values in dim.values.items():
            cells = "  ".join(f"{v:.4g}: {r:.2f}" for v, r in zip(values, rates))
            lines.append(f"  {key:<28} {cells}")
    return lines
