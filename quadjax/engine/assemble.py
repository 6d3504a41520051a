"""Assembling a finished sweep: parts into the labelled ``results.zarr``, ``summary.csv`` and
the kept ``trajectories.nc``."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import numpy as np

from ..analysis.success import NOISE_VARIABLE
from ..config.study import Study, resolved_yaml
from ..runtime import precision
from ..simulation.loop import simulate_batch
from ..simulation.metrics import METRIC_UNITS
from . import store
from .kernel import outcome_names, stacked_params
from .randomness import drawn_values, trajectory_setup

if TYPE_CHECKING:
    import xarray as xr

# xarray, pandas and the labelling are imported when a sweep is assembled, not when it starts.


def grid_coords(study: Study) -> dict:
    """Coordinates of the grid dimensions: every key moving along a dimension."""
    coords: dict = {}
    for dim in study.dimensions:
        for key, values in dim.values.items():
            coords[key] = (dim.name, values)
        if dim.name not in dim.values:
            coords[dim.name] = (dim.name, np.arange(dim.size))
    return coords


def study_attrs(study: Study) -> dict:
    from ..analysis.datasets import provenance_attrs

    return {
        "format": store.FORMAT_VERSION,
        "study": resolved_yaml(study),
        "study_hash": study.digest(),
        "n_trajectories": study.n_trajectories,
        **provenance_attrs(study.success_criterion(), _precision(study)),
        "numerics": json.dumps(
            {label: asdict(study.numerics(v)) for v, label in enumerate(study.labels)}
        ),
    }


def results_attrs(study: Study, out: Path, chunk_size: int) -> dict:
    """The attributes of a results store: the study, its provenance and what it cost."""
    return {
        **study_attrs(study),
        "chunk_size": chunk_size,
        "versions": json.dumps(store.package_versions()),
        "git_commit": store.git_commit(),
        "devices": json.dumps(store.device_description()),
        "wall_time_s": store.wall_time(out),
    }


def _precision(study: Study) -> str:
    """``float64``, ``float32``, or ``per variant`` when the variants differ."""
    values = {precision(study.variant_spec(v)) for v in range(study.n_variants)}
    return values.pop() if len(values) == 1 else "per variant (attribute numerics)"


def noise_std_by_point(study: Study) -> np.ndarray:
    return np.asarray([s.params(array=np.asarray).noise_std for s in study.scenarios]).reshape(
        study.shape
    )


def base_outcomes(study: Study, out: Path, n_chunks: int, names) -> dict[str, np.ndarray]:
    """The base sweep's outcomes from its parts, each ``(n_points, n_seeds)``."""
    parts = [store.read_part(out, c, names) for c in range(n_chunks)]
    return {
        name: np.concatenate([p[name] for p in parts])[: study.n_trajectories].reshape(
            study.n_points, study.config.n_seeds
        )
        for name in names
    }


FILL = {
    "diverged": False,
    "divergence_reason": -1,
    "twin_diverged": False,
    "twin_divergence_reason": -1,
}  # for seeds a cell does not have


def with_refinement(study: Study, out: Path, names, base: dict):
    """The base outcomes widened by the refinement rounds: ``(n_points, max seeds)`` arrays and
    the mask of the (point, seed) entries that exist."""
    from .refine import read_rounds

    rounds = read_rounds(out, names)
    n_seeds = study.config.n_seeds
    width = max([n_seeds, *(int(r["seed"].max()) + 1 for r in rounds)])
    valid = np.zeros((study.n_points, width), bool)
    valid[:, :n_seeds] = True
    widened = {}
    for name in names:
        values = base[name]
        fill = FILL.get(name, np.nan)
        full = np.full((study.n_points, width), fill, dtype=values.dtype)
        full[:, :n_seeds] = values
        for r in rounds:
            full[r["point"], r["seed"]] = r[name]
        widened[name] = full
    for r in rounds:
        valid[r["point"], r["seed"]] = True
    return widened, valid


def assemble(study: Study, out: Path, n_chunks: int, chunk_size: int) -> Path:
    """Gather every part into the labelled ``results.zarr`` and ``summary.csv`` (atomically)."""
    import xarray as xr

    from ..analysis.datasets import outcome_variable
    from ..analysis.summary import summary_table

    names = outcome_names(study)
    flat = base_outcomes(study, out, n_chunks, names)  # each (n_points, n_seeds)
    grid_dims = [d.name for d in study.dimensions]
    extra = {}
    if study.config.refine is not None:
        flat, valid = with_refinement(study, out, names, flat)
        extra["valid"] = ([*grid_dims, "seed"], valid.reshape(*study.shape, -1),
                          {"long_name": "the cell has this seed (refined cells have more)"})  # fmt: skip
        extra["n"] = (grid_dims, valid.sum(-1).reshape(study.shape),
                      {"long_name": "trajectories of the cell"})  # fmt: skip
    variables = {
        name: outcome_variable(name, flat[name].reshape(*study.shape, -1), [*grid_dims, "seed"])
        for name in names
    }
    variables.update(extra)
    variables[NOISE_VARIABLE] = outcome_variable(
        NOISE_VARIABLE, noise_std_by_point(study), grid_dims
    )
    n_seeds_stored = next(iter(flat.values())).shape[-1]
    ds = xr.Dataset(
        variables,
        coords={"seed": ("seed", np.arange(n_seeds_stored)), **grid_coords(study)},
        attrs=results_attrs(study, out, chunk_size),
    )
    path = write_results_store(ds, out)
    summary_table(ds, study).to_csv(out / ".summary.csv.tmp", index=False)
    os.replace(out / ".summary.csv.tmp", out / "summary.csv")
    if study.config.keep_trajectories and not (out / "trajectories.nc").exists():
        kept_trajectories(study).to_netcdf(out / ".trajectories.nc.tmp")
        os.replace(out / ".trajectories.nc.tmp", out / "trajectories.nc")
    return path


def write_results_store(ds: xr.Dataset, out: Path) -> Path:
    """``ds`` written to ``OUT/results.zarr`` atomically (a temporary store swapped into place)."""
    path = out / "results.zarr"
    tmp = out / f".results.zarr.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    ds.to_zarr(tmp, mode="w", zarr_format=2, consolidated=True)
    store.replace_directory(tmp, path)
    return path


def kept_trajectories(study: Study) -> xr.Dataset:
    """Full trajectories of seeds 0..keep_trajectories-1 at every grid point.

    The same variables as a run's dataset (:func:`quadjax.run`), over the grid dimensions and
    ``seed``; the same draws as in ``results.zarr``.
    """
    from ..analysis.datasets import OPTIONAL_VARIABLES, TRAJECTORY_VARIABLES, trajectory_dataset

    keep = min(study.config.keep_trajectories, study.config.n_seeds)
    setup = trajectory_setup(study)
    params = stacked_params(study)
    names = [*outcome_names(study), *(n for n in METRIC_UNITS if n not in outcome_names(study))]

    def run(p, bounds, seed_index, spec):
        drawn, keys = jax.vmap(setup)(p, bounds, seed_index)
        result = simulate_batch(drawn, keys, spec)
        # only what the dataset stores: not the observer's own state (an EKF's P is 144 numbers)
        stored = {**TRAJECTORY_VARIABLES, **OPTIONAL_VARIABLES}
        records = {k: v for k, v in result.trajectory.items() if k in stored}
        values = {**result.metrics, **drawn_values(drawn, study.draws)}
        # the plant each trajectory flew (its drawn numbers): its rotor speeds are its own
        return records, {name: values[name] for name in names}, drawn.plant

    per_variant = study.n_points // study.n_variants
    pieces = []
    for variant in range(study.n_variants):  # one program per variant, in grid order
        spec = study.variant_spec(variant, save_trajectory=True)
        points = np.arange(variant * per_variant, (variant + 1) * per_variant)
        point, seed = np.repeat(points, keep), np.tile(np.arange(keep), per_variant)
        p = jax.tree.map(lambda leaf, point=point: leaf[point], params)
        run_variant = jax.jit(run, static_argnames="spec")
        pieces.append(jax.device_get(run_variant(p, study.error_bounds[point], seed, spec=spec)))
    # a variable some variants do not record (the gust of a vehicle without drag) is left out
    common = set.intersection(*(set(records) for records, _, _ in pieces))
    pieces = [({k: v for k, v in records.items() if k in common}, out, plant)
              for records, out, plant in pieces]  # fmt: skip
    records, outcomes, plants = jax.tree.map(lambda *parts: np.concatenate(parts), *pieces)
    point = np.repeat(np.arange(study.n_points), keep)
    point_params = jax.tree.map(lambda leaf: leaf[point], params)
    outcomes[NOISE_VARIABLE] = np.asarray(point_params.noise_std)
    return trajectory_dataset(
        records,
        outcomes,
        plants,
        spec.rate_hz,
        batch_dims={**{d.name: d.size for d in study.dimensions}, "seed": keep},
        batch_coords={"seed": np.arange(keep), **grid_coords(study)},
        attrs=study_attrs(study),
    )
