"""Sustained against raw: a default ``quadjax sweep`` (``run_sweep``, pilot included) of
``n_trajectories`` one-point trajectories, its rate timed from the first stored chunk to the
last, against the raw rate of the same program on the same devices (one chunk's inputs run back
to back, nothing gathered or stored), measured after the sweep in the same process."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from .common import Setup


def _raw_rate(evaluator, repeats: int) -> float:
    """The program alone: one chunk's inputs, built once, run ``repeats`` times back to back on
    the devices (nothing gathered, stored or converted between runs); the best of three."""
    import numpy as np

    size = evaluator.chunk_size
    n_seeds = evaluator.study.config.n_seeds
    index = np.arange(size)
    inputs = evaluator.inputs(index // n_seeds, index % n_seeds)
    program = evaluator.executables[0]
    evaluator.split.run(program, inputs)  # warm
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            evaluator.split.run(program, inputs)
        best = min(best, time.perf_counter() - start)
    return repeats * size / best


def sustained(setup: Setup, n_trajectories: int = 100_000, chunk_size: int = 1024,
              raw_chunks: int = 4) -> dict:  # fmt: skip
    import jax

    from quadjax.config.study import load_study
    from quadjax.engine.evaluator import TrajectoryEvaluator
    from quadjax.engine.pilot import read_pilot
    from quadjax.engine.runner import run_sweep

    doc = {
        "name": "sustained", "base": "paper.yaml", "n_seeds": n_trajectories, "seed": 0,
        "scenario": {"sim.t_final": setup.horizon_s, "metrics.transient": setup.horizon_s / 2},
    }  # fmt: skip
    study = load_study(doc)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        stored = []
        start = time.perf_counter()
        report = run_sweep(study, out, chunk_size=chunk_size, progress=False,
                           on_chunk=lambda chunk: stored.append(time.perf_counter()))  # fmt: skip
        wall = time.perf_counter() - start
        pilot = read_pilot(out)
    chosen = study
    if pilot is not None:
        from quadjax.config.study import DEFAULT_SOLVER, Numerics

        n = pilot.numerics["base"]
        chosen = study.with_numerics(
            {"base": Numerics(n["sim.dt"], n["sim.precision"], n.get("sim.solver", DEFAULT_SOLVER))}
        )
    evaluator = TrajectoryEvaluator(chosen, jax.local_devices(), chunk_size)
    evaluator.evaluate(0, chunk_size)  # compiles (or loads) the program the sweep ran
    raw_after = _raw_rate(evaluator, raw_chunks)
    rate = (len(stored) - 1) * chunk_size / (stored[-1] - stored[0])
    result = {
        "n_trajectories": n_trajectories, "chunk_size": chunk_size,
        "numerics": None if pilot is None else pilot.numerics["base"],
        "pilot_s": None if pilot is None else pilot.seconds,
        "pilot_trajectories": None if pilot is None else pilot.trajectories,
        "wall_s": wall, "sweep_wall_s": report.wall_time_s,
        "sustained_trajectories_per_s": rate, "raw_trajectories_per_s": raw_after,
        "sustained_over_raw": rate / raw_after,
    }  # fmt: skip
    print(
        f"  sustained: {rate:.0f} trajectories/s after the first chunk against {raw_after:.0f} "
        f"raw ({rate / raw_after:.0%}); {n_trajectories} in {wall:.1f} s, pilot "
        f"{result['pilot_s'] or 0:.1f} s",
        flush=True,
    )
    return result
