"""``quadjax sweep`` in fresh processes: peak resident memory and wall time, with an empty
compilation cache and then with it filled."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .common import child_env, run_child
from .startup import study_text


def sweep_memory(n_trajectories: int, horizon_s: float, chunk_size: int = 1024) -> dict:
    """``quadjax sweep`` over ``n_trajectories`` noise seeds (:mod:`.run_cli`): peak resident
    memory (GB) and wall time with an empty compilation cache, then the wall time again with
    the cache filled (the sustained rate: compilation is paid once per study). Wall times are
    of the whole process, from its start (imports included) to its exit."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = tmp / "memory.yaml"
        study.write_text(study_text("memory", n_trajectories, horizon_s))
        env = child_env(QUADJAX_CACHE_DIR=tmp / "cache")
        runs = []
        for out in ("cold", "warm"):
            run, wall = run_child(
                "run_cli", "sweep", study, "--out", tmp / out, "--chunk-size", chunk_size, env=env
            )
            if run["exit_code"] != 0:
                raise RuntimeError(f"quadjax sweep exited with {run['exit_code']}")
            runs.append({**run, "wall_s": wall})
    cold, warm = runs
    result = {
        "n_trajectories": n_trajectories,
        "horizon_s": horizon_s,
        "peak_gb": max(cold["peak_gb"], warm["peak_gb"]),
        "wall_s": cold["wall_s"],
        "trajectories_per_s": n_trajectories / cold["wall_s"],
        "warm_wall_s": warm["wall_s"],
        "warm_trajectories_per_s": n_trajectories / warm["wall_s"],
    }
    print(
        f"  {n_trajectories} trajectories ({horizon_s:g} s): peak {result['peak_gb']:.2f} GB; "
        f"{cold['wall_s']:.0f} s cold ({result['trajectories_per_s']:.0f} trajectories/s), "
        f"{warm['wall_s']:.0f} s warm ({result['warm_trajectories_per_s']:.0f} trajectories/s)",
        flush=True,
    )
    return result
