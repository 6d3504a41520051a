"""The built-in default study end to end: ``quadjax demo`` in a fresh process with an empty
compilation cache, then again with the cache it filled (section ``demo``)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .common import child_env, run_child


def demo_times(seeds: int | None = None) -> dict:
    """Wall seconds of ``quadjax demo`` (one device per core, as a user runs it), cold and
    warm, each its whole process; ``seeds`` per cell (None: the shipped study's)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = child_env(QUADJAX_CACHE_DIR=tmp / "cache")
        env.pop("QUADJAX_CPU_DEVICES", None)
        extra = [] if seeds is None else ["--seeds", seeds]
        results = {"seeds": seeds}
        for name in ("cold", "warm"):
            run, wall = run_child("run_cli", "demo", "--out", tmp / name, *extra, env=env)
            if run["exit_code"] != 0:
                raise RuntimeError(f"quadjax demo exited with {run['exit_code']}")
            results[name] = {"wall_s": wall, "peak_gb": run["peak_gb"]}
    print(
        f"  quadjax demo: {results['cold']['wall_s']:.0f} s with an empty cache, "
        f"{results['warm']['wall_s']:.0f} s with it filled",
        flush=True,
    )
    return results
