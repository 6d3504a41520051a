"""Each rival design's throughput at one batch size and its compile time, in one run."""

from __future__ import annotations

import time

from .common import Setup, device_runner, timed

DESIGNS = {
    # label: overrides of the paper's scenario (the rival designs of docs/designs.md)
    "paper (riccati + smc)": (),
    "super_twisting": ("controller.kind=super_twisting", "controller.switching=sign"),
    "integral": ("controller.kind=integral",),
    "high_gain": ("observer.kind=high_gain",),
    "ekf": ("observer.kind=ekf",),
    "limited rotors": ("plant.actuators=limited",),
    "lagged motors": ("plant.actuators=lagged",),
    "drag + Dryden gusts": (
        "plant.aerodynamics=linear", "plant.drag=0.1", "disturbance.gust_intensity=2",
    ),
    # the paper's design beside its state-feedback twin, in one solve: the twin's cost
    "paper + state-feedback twin": ("controller.state_feedback_twin=true",),
}  # fmt: skip


def designs(setup: Setup, batch: int = 1024) -> list[dict]:
    """Throughput of each design at ``batch`` trajectories, and its compile time (empty
    in-memory cache, persistent cache off), on the same machine in one run."""
    import jax

    rows = []
    for label, overrides in DESIGNS.items():
        _, params, spec = setup.paper(*overrides)
        start = time.perf_counter()
        run = device_runner(params, spec, batch)
        compile_s = time.perf_counter() - start
        keys = jax.random.split(jax.random.key(0), batch)
        seconds = timed(run, keys, repeats=2)
        rows.append({"design": label, "overrides": list(overrides), "batch": batch,
                     "compile_s": compile_s, "trajectories_per_s": batch / seconds})  # fmt: skip
        print(f"  {label:>22}: {batch / seconds:8.1f} trajectories/s, compile {compile_s:.1f} s",
              flush=True)  # fmt: skip
    return rows
