"""Throughput of the solve against batch size (one metric kept, as the baselines keep only the
final state)."""

from __future__ import annotations

from .common import Setup, device_runner, timed


def throughput(setup: Setup, batches) -> list[dict]:
    import jax

    _, params, spec = setup.paper()
    rows = []
    for batch in batches:
        run = device_runner(params, spec, batch)
        keys = jax.random.split(jax.random.key(0), batch)
        seconds = timed(run, keys, repeats=2 if batch <= 1024 else 1)
        rows.append({"batch": batch, "seconds": seconds, "trajectories_per_s": batch / seconds})
        print(f"  batch {batch:>6}: {batch / seconds:8.1f} trajectories/s", flush=True)
    return rows
