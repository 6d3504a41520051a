r"""Adaptive maps: points placed where the region's boundary is, each decided sequentially.

An adaptive study (``adaptive:``, :mod:`quadjax.config.adaptive`) maps the success region over a
box of 2-5 axes. Its grid is the initial space-filling design, run as any sweep (resumable
chunks on every device and process, the pilot's step and precision). Then rounds follow, each
planned by process 0 from everything computed so far:

1. **Looks.** Every point is decided against each level by the sequential test of
   :mod:`quadjax.analysis.sequential` (Clopper-Pearson with the error spent across looks: the
   chance of any wrong decision at a point and level is at most 1 - ``confidence``, whatever the
   number of looks). Each look of a point doubles its seeds, up to ``max_seeds``. Looks go
   first to the undecided points where the model below straddles a level (at most ``batch`` a
   round); once nothing straddles, to every undecided point, closest to a level first.
2. **New points.** A Gaussian process fitted to every point's logit success rate
   (:class:`~quadjax.analysis.region.RateModel`) scores a fresh Sobol pool of candidates by the
   straddle heuristic (Bryan et al., 2005), $z\,\sigma(x) - |\mu(x) - \operatorname{logit}h|$
   at the nearest level h (z the normal quantile of the confidence, 1.96 at 95 %): high where the
   boundary may pass. Up to ``batch`` candidates of
   positive score are taken, best first; after each, the model's variance is conditioned on it
   (as if observed with ``n_seeds`` seeds), so a batch spreads along the boundary rather than
   piling on one spot, and no point comes closer to another than ``resolution`` on every axis
   (scipy's ``cKDTree``). Each new point gets ``n_seeds`` seeds.

A round's looks and new points are cut to the budget left (whole looks only, so the test's
sample sizes stay fixed in advance). The map ends when the budget is spent, or when every point
is decided (or at its cap) and no candidate straddles a level.

Each point runs seed indices 0, 1, ... (the same draws at every point: common random numbers),
through the study's one compiled kernel. Round r's plan is written to
``OUT/parts/adaptive-RRRR-plan.npz`` before its trajectories run; its chunks (chunk j on process
j mod the process count) to ``adaptive-RRRR-JJJJ.npz``. A rerun reads the stored plans and
chunks and computes only what is missing, so a killed map resumes, and a map is deterministic
for a given seed and layout.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from ..analysis.success import CRITERION_INPUTS, NOISE_VARIABLE
from ..config.adaptive import space_filling, to_values
from ..config.files import set_dotted, validate_mapping
from ..config.scenario import Scenario
from ..config.study import DRAWN_AXES, POINT_DIMENSION, Study, with_drawn_axis
from . import store


@dataclass
class MapState:
    """Every point so far: its unit coordinates, seeds, successes and the round that added it."""

    unit: np.ndarray  # (P, d)
    n: np.ndarray  # (P,) seeds run
    k: np.ndarray  # (P,) successes
    added: np.ndarray  # (P,) round that added the point (0: the initial design)
    spent: int  # trajectories run, the initial design included

    @property
    def size(self) -> int:
        return len(self.n)


@dataclass
class Plan:
    """One round: the points it adds and the (point, seed) pairs it runs."""

    new_unit: np.ndarray  # (m, d)
    point: np.ndarray  # (pairs,)
    seed: np.ndarray  # (pairs,)
    reason: str = ""  # why the map stops (an empty plan)

    @property
    def done(self) -> bool:
        return len(self.point) == 0


# -- points as scenarios ------------------------------------------------------------------------


def point_scenarios(study: Study, unit: np.ndarray) -> tuple[list[Scenario], np.ndarray]:
    """The scenarios of points of the box (unit coordinates) and their initial-error bounds."""
    values = to_values(study.adaptive, unit)
    scenarios, bounds = [], []
    from ..config.study import draw_bounds

    for i in range(len(unit)):
        data, point_bounds = study.base, draw_bounds(study.config)
        for key, column in values.items():
            if key in DRAWN_AXES:
                point_bounds = with_drawn_axis(point_bounds, key, float(column[i]))
            else:
                data = set_dotted(data, key, float(column[i]))
        scenarios.append(validate_mapping(data, study.source, Scenario))
        bounds.append(point_bounds)
    return scenarios, np.asarray(bounds, float).reshape(len(unit), -1)


def stack_params(rows: list):
    """Per-point parameters (``Scenario.params``) as one PyTree with a leading point axis."""
    return jax.tree.map(lambda *leaves: np.stack(leaves), *rows)


def initial_unit(study: Study) -> np.ndarray:
    adaptive = study.adaptive
    return space_filling(adaptive, adaptive.initial, study.config.seed)


# -- planning ----------------------------------------------------------------------------------


def point_labels(study: Study, state: MapState) -> dict[float, np.ndarray]:
    """Each level's sequential decision of every point at its current look."""
    from ..analysis.sequential import doubling_looks, sequential_labels

    adaptive = study.adaptive
    looks = doubling_looks(state.n, study.config.n_seeds)
    return {
        level: sequential_labels(state.k, state.n, looks, level, adaptive.confidence)
        for level in adaptive.levels
    }


def fit_model(study: Study, state: MapState):
    from ..analysis.region import RateModel

    return RateModel(state.unit, state.k, state.n)


def straddle_width(confidence: float) -> float:
    """The straddle heuristic's multiple of the model's standard deviation: the two-sided normal
    quantile of the study's confidence (1.96 at 95 %)."""
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2))


def straddle(model, unit, levels, confidence: float) -> np.ndarray:
    """The straddle score at ``unit``: width times the model's standard deviation less the
    distance of its mean to the nearest level (logit scale); positive where the boundary may
    pass."""
    from ..analysis.region import logit

    mean, std = model.latent(unit)
    gap = np.min(np.abs(mean[:, None] - logit(np.asarray(levels))[None, :]), axis=1)
    return straddle_width(confidence) * std - gap


def plan_round(study: Study, state: MapState, round_index: int) -> Plan:
    """The next round's looks and new points (an empty plan, with its reason, when done).

    Looks go first to the undecided points where the model straddles a level (highest score
    first, ``batch`` of them at most), then up to ``batch`` new points are placed; when neither
    is left, the remaining undecided points get their looks (closest to a level first) until
    each is decided or at its cap. Every choice fits the budget left, whole looks only.
    """
    adaptive, n_seeds = study.adaptive, study.config.n_seeds
    max_seeds = adaptive.max_seeds_of(n_seeds)
    left = adaptive.budget - state.spent
    empty = np.zeros((0, state.unit.shape[1]))

    labels = point_labels(study, state)
    undecided = np.zeros(state.size, bool)
    for level_labels in labels.values():
        undecided |= level_labels == "undecided"
    room = np.minimum(state.n, max_seeds - state.n)  # a look doubles the seeds, to the cap
    model = fit_model(study, state)
    score = straddle(model, state.unit, adaptive.levels, adaptive.confidence)
    open_points = np.nonzero(undecided & (room > 0))[0]
    looking = open_points[score[open_points] > 0]
    looking = looking[np.argsort(-score[looking], kind="stable")][: adaptive.batch]
    looking = looking[np.cumsum(room[looking]) <= left]
    left -= int(room[looking].sum())
    new_unit = empty
    if left >= n_seeds:
        count = min(adaptive.batch, left // n_seeds)
        new_unit = select_points(study, state, model, count, round_index)
    if len(looking) == 0 and len(new_unit) == 0 and len(open_points):
        # nothing straddles: finish the sequential decisions, closest to a level first
        rate = (state.k[open_points] + 0.5) / (state.n[open_points] + 1.0)
        gap = np.min([np.abs(rate - h) for h in adaptive.levels], axis=0)
        looking = open_points[np.argsort(gap, kind="stable")]
        looking = looking[np.cumsum(room[looking]) <= left]
    if len(looking) == 0 and len(new_unit) == 0:
        if len(open_points):
            reason = f"budget spent ({state.spent} of {adaptive.budget} trajectories)"
        elif undecided.any():
            reason = "no candidate straddles a level; the undecided points are at max_seeds"
        else:
            reason = "every point decided and no candidate straddles a level"
        return Plan(empty, np.zeros(0, int), np.zeros(0, int), reason)
    first_new = state.size
    point = [np.repeat(looking, room[looking])]
    seed = [np.concatenate([np.arange(state.n[p], state.n[p] + room[p]) for p in looking])
            if len(looking) else np.zeros(0, int)]  # fmt: skip
    point.append(np.repeat(np.arange(first_new, first_new + len(new_unit)), n_seeds))
    seed.append(np.tile(np.arange(n_seeds), len(new_unit)))
    return Plan(new_unit, np.concatenate(point).astype(int), np.concatenate(seed).astype(int))


def select_points(study: Study, state: MapState, model, count: int, round_index: int):
    """Up to ``count`` new points where the boundary is uncertain (the straddle heuristic, the
    model conditioned on each pick; none closer than the resolution to another point)."""
    from scipy.spatial import cKDTree

    from ..analysis.region import logit

    adaptive = study.adaptive
    scale = adaptive.resolution_vector()
    candidates = space_filling(adaptive, adaptive.candidates, study.config.seed, round_index + 1)
    # a candidate closer than the resolution on every axis to a point is no new point
    near = cKDTree(state.unit / scale).query(candidates / scale, p=np.inf)[0] < 1.0
    candidates = candidates[~near]
    if len(candidates) == 0 or count == 0:
        return np.zeros((0, state.unit.shape[1]))
    mean, std = model.latent(candidates)
    variance = std**2
    thresholds = logit(np.asarray(adaptive.levels))
    gap = np.min(np.abs(mean[:, None] - thresholds[None, :]), axis=1)
    width = straddle_width(adaptive.confidence)
    cross = model.cross_terms(candidates)  # L^-1 K(X, candidates)
    noise = 4.0 / (study.config.n_seeds + 1.0)  # a new point's logit variance at p = 1/2
    picked, updates = [], []
    available = np.ones(len(candidates), bool)
    tree = cKDTree(candidates / scale)
    for _ in range(count):
        score = width * np.sqrt(np.maximum(variance, 0.0)) - gap
        score[~available] = -np.inf
        j = int(np.argmax(score))
        if not score[j] > 0:
            break
        picked.append(j)
        # the posterior covariance of every candidate with candidate j, given the data and the
        # points picked before it; conditioning on j lowers the variance around it
        c = model.prior(candidates, candidates[j : j + 1])[:, 0] - cross.T @ cross[:, j]
        for u in updates:
            c -= u * u[j]
        u = c / np.sqrt(max(c[j], 0.0) + noise)
        variance = variance - u**2
        updates.append(u)
        available[tree.query_ball_point(candidates[j] / scale, r=1.0 - 1e-12, p=np.inf)] = False
    return candidates[picked]


# -- the rounds ------------------------------------------------------------------------------


def plan_path(out: Path, round_index: int) -> Path:
    return out / "parts" / f"adaptive-{round_index:04d}-plan.npz"


def chunk_path(out: Path, round_index: int, chunk: int) -> Path:
    return out / "parts" / f"adaptive-{round_index:04d}-{chunk:04d}.npz"


def _save(path: Path, arrays: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    store.atomic_write_bytes(path, buffer.getvalue())


def _load(path: Path, names) -> dict | None:
    if not path.exists():
        return None
    try:
        with np.load(path) as data:
            return {name: data[name] for name in names}
    except Exception:  # noqa: BLE001 (a damaged file is recomputed)
        path.unlink(missing_ok=True)
        return None


def write_plan(out: Path, round_index: int, plan: Plan) -> None:
    _save(plan_path(out, round_index), {"new_unit": plan.new_unit, "point": plan.point,
                                        "seed": plan.seed, "reason": np.asarray(plan.reason)})  # fmt: skip


def read_plan(out: Path, round_index: int) -> Plan | None:
    stored = _load(plan_path(out, round_index), ["new_unit", "point", "seed", "reason"])
    if stored is None:
        return None
    return Plan(stored["new_unit"], stored["point"], stored["seed"], str(stored["reason"]))


def successes_of(study: Study, outcomes: dict, noise_std: np.ndarray) -> np.ndarray:
    """Success of each trajectory under the study's criterion (``noise_std`` per trajectory)."""
    criterion = study.success_criterion()
    values = {name: np.asarray(outcomes[name]) for name in CRITERION_INPUTS}
    return np.asarray(criterion.evaluate(values, noise_std), bool)


def _sync(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


class AdaptiveRun:
    """The rounds of an adaptive map after its initial design (every process runs this)."""

    def __init__(self, study: Study, out: Path, evaluator, names: list[str], base: dict):
        self.study, self.out, self.evaluator, self.names = study, out, evaluator, names
        unit = initial_unit(study)
        self.rows = [scenario.params(array=np.asarray) for scenario in study.scenarios]
        self.bounds = np.asarray(study.error_bounds, float)
        self.noise_std = np.asarray([row.noise_std for row in self.rows])
        n_points, n_seeds = study.n_points, study.config.n_seeds
        point = np.repeat(np.arange(n_points), n_seeds)
        flat = {name: np.asarray(base[name]).reshape(-1) for name in names}
        ok = successes_of(study, flat, self.noise_std[point])
        self.state = MapState(
            unit=unit,
            n=np.full(n_points, n_seeds),
            k=np.bincount(point, ok, n_points).astype(int),
            added=np.zeros(n_points, int),
            spent=study.n_trajectories,
        )
        self.rounds: list[dict] = []  # each round's (point, seed, outcomes)
        self.reason = ""
        self.recomputed_chunks = 0  # round chunks this call computed (missing or damaged)

    def add_points(self, new_unit: np.ndarray, round_index: int) -> None:
        if len(new_unit) == 0:
            return
        scenarios, bounds = point_scenarios(self.study, new_unit)
        rows = [scenario.params(array=np.asarray) for scenario in scenarios]
        self.rows.extend(rows)
        self.bounds = np.concatenate([self.bounds, bounds])
        self.noise_std = np.concatenate([self.noise_std, [row.noise_std for row in rows]])
        s = self.state
        s.unit = np.concatenate([s.unit, new_unit])
        s.n = np.concatenate([s.n, np.zeros(len(new_unit), int)])
        s.k = np.concatenate([s.k, np.zeros(len(new_unit), int)])
        s.added = np.concatenate([s.added, np.full(len(new_unit), round_index + 1)])

    def run(self, on_round=None, log=None) -> int:
        """Run (or resume) every round; returns the trajectories computed now. ``log`` gets a
        line a round and the reason the map stopped."""
        process_index, process_count = jax.process_index(), jax.process_count()
        chunk_size = self.evaluator.chunk_size
        computed, round_index = 0, 0
        while True:
            plan = read_plan(self.out, round_index)
            if plan is None and process_index == 0:
                plan = plan_round(self.study, self.state, round_index)
                write_plan(self.out, round_index, plan)
            _sync(f"quadjax-adaptive-plan-{round_index}")
            plan = plan or read_plan(self.out, round_index)
            if plan.done:
                self.reason = plan.reason
                if log is not None:
                    log(f"adaptive: {self.state.size} points, {self.state.spent} trajectories: "
                        f"{plan.reason}")  # fmt: skip
                return computed
            self.add_points(plan.new_unit, round_index)
            self.evaluator.params = stack_params(self.rows)
            self.evaluator.error_bounds = self.bounds
            names = ["point", "seed", *self.names]
            n_chunks = -(-len(plan.point) // chunk_size)
            for chunk in range(process_index, n_chunks, process_count):
                path = chunk_path(self.out, round_index, chunk)
                stored = _load(path, names)
                sl = slice(chunk * chunk_size, (chunk + 1) * chunk_size)
                if (
                    stored is not None
                    and np.array_equal(stored["point"], plan.point[sl])
                    and np.array_equal(stored["seed"], plan.seed[sl])
                ):
                    continue
                part = self.evaluator.evaluate_pairs(plan.point[sl], plan.seed[sl])
                _save(path, {"point": plan.point[sl], "seed": plan.seed[sl],
                             **{name: part[name] for name in self.names}})  # fmt: skip
                computed += len(plan.point[sl])
                self.recomputed_chunks += 1
            _sync(f"quadjax-adaptive-round-{round_index}")
            parts = [_load(chunk_path(self.out, round_index, c), names) for c in range(n_chunks)]
            if any(part is None for part in parts):
                raise store.StoreError(f"{self.out}: a chunk of adaptive round {round_index} is "
                                       "missing after every process wrote its own")  # fmt: skip
            outcomes = {name: np.concatenate([p[name] for p in parts]) for name in names}
            self.rounds.append(outcomes)
            ok = successes_of(self.study, outcomes, self.noise_std[outcomes["point"]])
            s = self.state
            s.k = s.k + np.bincount(outcomes["point"], ok, s.size).astype(int)
            s.n = s.n + np.bincount(outcomes["point"], minlength=s.size)
            s.spent += len(outcomes["point"])
            if log is not None:
                looks = len(np.unique(plan.point[plan.point < s.size - len(plan.new_unit)]))
                log(f"adaptive: round {round_index + 1}: {looks} looks, {len(plan.new_unit)} new "
                    f"points; {s.spent} of {self.study.adaptive.budget} trajectories")  # fmt: skip
            if on_round is not None:
                on_round(round_index)
            round_index += 1


# -- the results -------------------------------------------------------------------------------


def assemble_map(run: AdaptiveRun, base: dict, attrs: dict) -> Path:
    """``OUT/results.zarr`` (dimensions point and seed) and ``OUT/points.csv`` of a finished map."""
    import xarray as xr

    from ..analysis.cells import clopper_pearson
    from ..analysis.datasets import outcome_variable
    from ..analysis.region import RateModel
    from ..analysis.sequential import doubling_looks, look_confidence
    from .assemble import FILL, write_results_store

    study, state, out = run.study, run.state, run.out
    adaptive, n_seeds = study.adaptive, study.config.n_seeds
    width = int(state.n.max())
    valid = np.zeros((state.size, width), bool)
    valid[: study.n_points, :n_seeds] = True
    variables = {}
    for name in run.names:
        values = np.asarray(base[name])
        fill = FILL.get(name, np.nan)
        full = np.full((state.size, width), fill, dtype=values.dtype)
        full[: study.n_points, :n_seeds] = values.reshape(study.n_points, n_seeds)
        for r in run.rounds:
            full[r["point"], r["seed"]] = r[name]
        variables[name] = outcome_variable(name, full, [POINT_DIMENSION, "seed"])
    for r in run.rounds:
        valid[r["point"], r["seed"]] = True
    look = doubling_looks(state.n, n_seeds)
    confidence = look_confidence(adaptive.confidence, look)
    low, high = np.empty(state.size), np.empty(state.size)
    for c in np.unique(confidence):
        mask = confidence == c
        low[mask], high[mask] = clopper_pearson(state.k[mask], state.n[mask], float(c))
    labels = point_labels(study, state)
    model = RateModel(state.unit, state.k, state.n)
    dims = [POINT_DIMENSION]
    variables.update({
        "valid": ([POINT_DIMENSION, "seed"], valid, {"long_name": "the point has this seed"}),
        "n": (dims, state.n, {"long_name": "trajectories of the point"}),
        "successes": (dims, state.k, {"long_name": "successful trajectories of the point"}),
        "ci_low": (dims, low, {"long_name": "sequential Clopper-Pearson interval, lower end"}),
        "ci_high": (dims, high, {"long_name": "sequential Clopper-Pearson interval, upper end"}),
        "look": (dims, look, {"long_name": "the point's last look"}),
        NOISE_VARIABLE: outcome_variable(NOISE_VARIABLE, run.noise_std, dims),
    })  # fmt: skip
    for level, level_labels in labels.items():
        variables[f"label_{level:g}"] = (dims, level_labels.astype(str),
                                         {"long_name": f"sequential decision at level {level:g}"})  # fmt: skip
    for j in range(state.unit.shape[1]):
        variables[f"unit_{j}"] = (dims, state.unit[:, j], {"long_name": f"unit coordinate {j}"})
    coords = {key: (dims, column) for key, column in to_values(adaptive, state.unit).items()}
    coords["round"] = (dims, state.added)
    coords["seed"] = ("seed", np.arange(width))
    info = {
        "budget": adaptive.budget,
        "spent": int(state.spent),
        "points": int(state.size),
        "initial_points": int(study.n_points),
        "rounds": len(run.rounds),
        "stop": run.reason,
        "theta": model.theta,
        "length_scales": model.length_scales.tolist(),
    }
    ds = xr.Dataset(variables, coords=coords, attrs={**attrs, "adaptive": json.dumps(info)})
    path = write_results_store(ds, out)
    points_table(ds, adaptive).to_csv(out / ".points.csv.tmp", index=False)
    os.replace(out / ".points.csv.tmp", out / "points.csv")
    return path


def points_table(ds, adaptive):
    """One row per point: its axis values, seeds, successes, interval and labels."""
    import pandas as pd

    columns = {key: ds[key].values for key in adaptive.axes}
    n, k = ds["n"].values, ds["successes"].values
    columns.update({"n": n, "successes": k, "success_rate": k / n,
                    "ci_low": ds["ci_low"].values, "ci_high": ds["ci_high"].values})  # fmt: skip
    for level in adaptive.levels:
        columns[f"label_{level:g}"] = ds[f"label_{level:g}"].values
    columns["round"] = ds["round"].values
    return pd.DataFrame(columns)
