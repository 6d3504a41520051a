"""Adaptive seeds: decide the boundary of the success region where it matters.

After the base sweep (``n_seeds`` at every grid point), rounds add seeds to the cells not yet
decided against one of the study's levels (``refine.levels``) by the sequential test of
:mod:`quadjax.analysis.sequential` (Clopper-Pearson with the error spent across looks, valid
however many rounds a cell gets), up to ``max_seeds`` per cell and ``budget`` trajectories in
all. A cell that gets more seeds gets the
next seed indices, so seed index s is the same draw wherever it is used. Each round's
trajectories are written atomically to ``OUT/parts/refine-RRRR.npz`` with their (point, seed)
indices; a rerun recomputes the decisions from the stored rounds (they are deterministic) and
continues with the first missing one, so a killed refinement resumes like any sweep.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..analysis.success import CRITERION_INPUTS
from ..config.study import Study
from . import store


def refine_part_path(out: Path, round_index: int) -> Path:
    return out / "parts" / f"refine-{round_index:04d}.npz"


def read_round(out: Path, round_index: int, names) -> dict | None:
    path = refine_part_path(out, round_index)
    if not path.exists():
        return None
    try:
        with np.load(path) as data:
            return {name: data[name] for name in ["point", "seed", *names]}
    except Exception:  # a damaged round is recomputed
        path.unlink(missing_ok=True)
        return None


def write_round(out: Path, round_index: int, arrays: dict) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    store.atomic_write_bytes(refine_part_path(out, round_index), buffer.getvalue())


def point_successes(study: Study, outcomes: dict, point: np.ndarray, noise_std: np.ndarray):
    """Success of each trajectory (its grid point given) under the study's criterion."""
    criterion = study.success_criterion()
    values = {name: np.asarray(outcomes[name]) for name in CRITERION_INPUTS}
    return np.asarray(criterion.evaluate(values, noise_std[point]), bool)


def next_round(study: Study, n: np.ndarray, k: np.ndarray, spent: int):
    """(points, first new seed, count) of the next round, or None when refinement is over."""
    from ..analysis.sequential import refinement_looks, sequential_labels  # scipy: when refining

    refine = study.config.refine
    per_round, max_seeds, budget = study.refine_limits
    looks = refinement_looks(n, study.config.n_seeds, per_round)
    undecided = np.zeros(len(n), bool)
    for level in refine.levels:
        undecided |= sequential_labels(k, n, looks, level, refine.confidence) == "undecided"
    room = np.minimum(per_round, max_seeds - n)
    chosen = np.nonzero(undecided & (room > 0))[0]
    if budget is not None:
        left = budget - spent
        counts = np.cumsum(room[chosen])
        chosen = chosen[counts <= left]
    if chosen.size == 0:
        return None
    return chosen, room[chosen]


def refine(study: Study, out: Path, runner, names: list[str], base: dict, noise_std, on_round=None):
    """Run (or resume) the refinement rounds; returns (trajectories computed now, rounds).

    ``base`` holds the base sweep's outcomes, each ``(n_points, n_seeds)``; ``runner`` evaluates
    (point, seed) pairs (:class:`~quadjax.engine.evaluator.TrajectoryEvaluator`).
    """
    n_points, n_seeds = study.n_points, study.config.n_seeds
    n = np.full(n_points, n_seeds)
    point_index = np.repeat(np.arange(n_points), n_seeds)
    flat = {name: np.asarray(base[name]).reshape(-1) for name in CRITERION_INPUTS}
    k = np.bincount(point_index, point_successes(study, flat, point_index, noise_std), n_points)
    computed, spent, round_index = 0, 0, 0
    while True:
        decision = next_round(study, n, k, spent)
        if decision is None:
            return computed, round_index
        points, counts = decision
        point = np.repeat(points, counts)
        seed = np.concatenate([np.arange(n[p], n[p] + c) for p, c in zip(points, counts)])
        stored = read_round(out, round_index, names)
        if stored is None or not (
            np.array_equal(stored["point"], point) and np.array_equal(stored["seed"], seed)
        ):
            outcomes = {name: [] for name in names}
            for start in range(0, len(point), runner.chunk_size):
                part = runner.evaluate_pairs(
                    point[start : start + runner.chunk_size],
                    seed[start : start + runner.chunk_size],
                )
                for name in names:
                    outcomes[name].append(part[name])
            stored = {"point": point, "seed": seed}
            stored.update({name: np.concatenate(v) for name, v in outcomes.items()})
            write_round(out, round_index, stored)
            computed += len(point)
            if on_round is not None:
                on_round(round_index)
        ok = point_successes(study, stored, point, noise_std)
        k += np.bincount(point, ok, n_points).astype(k.dtype)
        n += np.bincount(point, minlength=n_points)
        spent += len(point)
        round_index += 1


def read_rounds(out: Path, names: list[str]) -> list[dict]:
    rounds, index = [], 0
    while (part := read_round(out, index, names)) is not None:
        rounds.append(part)
        index += 1
    return rounds
