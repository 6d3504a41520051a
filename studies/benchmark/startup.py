"""Cold start (empty compilation cache) and warm start (cache filled) of a sweep, each in a
fresh process (section ``compile``)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from .common import Setup, child_env, run_child


def study_text(name: str, n_seeds: int, horizon_s: float, base: Path | None = None) -> str:
    """A one-point study of the paper's scenario over ``horizon_s`` seconds (YAML)."""
    lines = [f"name: {name}"]
    if base is not None:
        lines.append(f"base: {json.dumps(str(base))}")
    lines += [
        f"scenario: {{sim.t_final: {horizon_s:g}, metrics.transient: {horizon_s / 2:g}}}",
        f"n_seeds: {n_seeds}",
        "seed: 0",
    ]
    return "\n".join(lines) + "\n"


def compile_times(setup: Setup, n_trajectories: int = 64, piloted: int = 10_000) -> dict:
    """Seconds from process start to the first computed chunk of ``n_trajectories``, and to the
    written dataset (what ``quadjax sweep`` runs; :mod:`.startup_child`), with an empty cache
    and then with it filled; the wall time of a process that only imports ``quadjax.cli``; and
    a default sweep of ``piloted`` trajectories with an empty cache, its pilot's share of it."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = tmp / "start.yaml"
        study.write_text(study_text("start", n_trajectories, setup.horizon_s))
        env = child_env(QUADJAX_CACHE_DIR=tmp / "cache")
        results = {"n_trajectories": n_trajectories}
        for name in ("cold", "warm"):
            results[name], _ = run_child("startup_child", study, tmp / name, env=env)
        _, results["import_s"] = run_child("startup_child", "--import-only", env=env)
        big = tmp / "piloted.yaml"
        big.write_text(study_text("piloted", piloted, setup.horizon_s))
        empty = child_env(QUADJAX_CACHE_DIR=tmp / "cache_piloted")
        results["piloted"], _ = run_child("startup_child", big, tmp / "piloted", env=empty)
        results["piloted"]["n_trajectories"] = piloted
    print(
        f"  cold start {results['cold']['first_result_s']:.1f} s; warm start "
        f"{results['warm']['first_result_s']:.1f} s (import alone {results['import_s']:.1f} s)",
        flush=True,
    )
    big = results["piloted"]
    print(f"  {piloted} trajectories, empty cache: {big['total_s']:.1f} s, its pilot "
          f"{big['pilot_s'] or 0:.1f} s of it", flush=True)  # fmt: skip
    return results
