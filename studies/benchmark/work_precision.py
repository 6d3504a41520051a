"""Work-precision of the solver choices: final-position error against a tight reference on the
same noise, and throughput."""

from __future__ import annotations

import functools

from .common import Setup, final_positions, timed

SOLVERS = ("heun", "bosh3", "rk4", "tsit5", "dopri5")
STEPS = (0.01, 0.005, 0.01 / 3, 0.0025)
REFERENCE = ("sim.solver=dopri8", f"sim.dt={0.01 / 128!r}")  # Dopri8 at dt = 0.01/128


@functools.cache
def reference_final_positions(setup: Setup, batch: int):
    """``(keys, positions)``: the final positions of seeds ``key(1)`` split ``batch`` ways, by
    :data:`REFERENCE` (in this process's precision)."""
    import jax
    import numpy as np

    _, params, spec = setup.paper(*REFERENCE)
    keys = jax.random.split(jax.random.key(1), batch)
    return keys, np.asarray(final_positions(params, spec, keys)[1])


def errors_against(positions, reference):
    import numpy as np

    return np.linalg.norm(np.asarray(positions, float) - reference, axis=1)


def work_precision(setup: Setup, batch: int = 64) -> list[dict]:
    import numpy as np

    keys, reference = reference_final_positions(setup, batch)
    rows = []
    for solver in SOLVERS:
        for dt in STEPS:
            _, params, spec = setup.paper(f"sim.solver={solver}", f"sim.dt={dt!r}")
            run, x = final_positions(params, spec, keys)
            seconds = timed(run, keys, repeats=3)
            errors = errors_against(x, reference)
            rows.append({"solver": solver, "dt": dt, "seeds": batch,
                         "max_final_position_error_m": float(errors.max()),
                         "median_final_position_error_m": float(np.median(errors)),
                         "trajectories_per_s": batch / seconds})  # fmt: skip
            print(
                f"  {solver:6} dt={dt:<7.5f} error max {errors.max():.1e} m, median "
                f"{np.median(errors):.1e} m  {batch / seconds:7.1f} traj/s",
                flush=True,
            )
    return rows
