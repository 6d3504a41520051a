"""What the sections share: the scenario, batches run the way sweeps run, timing, child processes.

Nothing here configures JAX or starts it: the ``main()`` functions do (:func:`jax_settings`
reads what they pass to :func:`quadjax.configure`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
STUDIES = PACKAGE_DIR.parent  # on PYTHONPATH of every child process
ROOT = STUDIES.parent  # the source tree
TUNE_CONFIG = ROOT / "configs" / "tune_paper.yaml"
PACKAGE = "benchmark"  # the package's name with STUDIES on sys.path


def jax_settings() -> dict:
    """The arguments of :func:`quadjax.configure` the command line would use: 64-bit unless
    ``QUADJAX_X64=0``, ``QUADJAX_CPU_DEVICES`` CPU devices (default: one per core)."""
    devices = os.environ.get("QUADJAX_CPU_DEVICES")
    return {
        "x64": os.environ.get("QUADJAX_X64", "1") != "0",
        "cpu_devices": int(devices) if devices else None,
    }


def horizon_overrides(horizon_s: float) -> list[str]:
    """Scenario overrides of a horizon, its metrics' transient half of it."""
    return [f"sim.t_final={horizon_s:g}", f"metrics.transient={horizon_s / 2:g}"]


@dataclass(frozen=True)
class Setup:
    """What every section runs on: the paper's scenario over ``horizon_s`` seconds."""

    horizon_s: float = 10.0
    quick: bool = False

    @property
    def overrides(self) -> list[str]:
        return horizon_overrides(self.horizon_s)

    def paper(self, *overrides: str):
        """``(scenario, params, spec)`` of the paper's scenario with ``overrides``."""
        import quadjax

        scenario = quadjax.Scenario.from_mapping({}, "<benchmark>", [*self.overrides, *overrides])
        return scenario, scenario.params(), scenario.spec()


def solver_name(spec) -> str:
    """The scenario name of a spec's solver (``rk4``)."""
    from quadjax.config.choices import choice_names

    return choice_names(spec)["sim.solver"]


def broadcast(tree, n: int):
    """Every leaf of ``tree`` with a leading batch axis of ``n`` (the same trajectory n times)."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (n, *jnp.shape(leaf))), tree)


def iae_position(result):
    return result.metrics["iae_position"]


def final_position(result):
    return result.final_state.X[:, :3]


def device_runner(params, spec, batch: int, output=iae_position):
    """``run(keys)`` over ``batch`` noise keys the way sweeps run them, with the engine's
    batching (:mod:`quadjax.engine.batching`): split over the local devices (at least
    ``MIN_PER_DEVICE`` trajectories each, so a small batch takes fewer devices), one compiled
    single-device program per device, in sub-batches of at most ``sub_batch_size()``. The
    programs are compiled here; ``run`` returns ``output(result)`` on the host."""
    import jax

    from quadjax.engine.batching import (
        MIN_PER_DEVICE,
        DeviceSplit,
        in_sub_batches,
        pad_rows,
        per_device_count,
    )
    from quadjax.simulation.loop import simulate_batch

    local = jax.local_devices()
    devices = local[: max(1, min(len(local), batch // MIN_PER_DEVICE))]
    split = DeviceSplit(devices, per_device_count(batch, len(devices)))

    def solve(key_data):
        keys = jax.random.wrap_key_data(key_data)
        return output(simulate_batch(broadcast(params, len(key_data)), keys, spec))

    program = jax.jit(in_sub_batches(solve))
    example = jax.random.key_data(jax.random.split(jax.random.key(0), split.size))
    executables = split.compile(program, split.slices(jax.device_get(example))[0])

    def run(keys):
        data = pad_rows(jax.device_get(jax.random.key_data(keys)), split.size)
        return split.run(executables, data, len(keys))

    return run


def final_positions(params, spec, keys):
    """``(run, positions)``: a runner of the final positions over ``keys``, and its result."""
    run = device_runner(params, spec, len(keys), final_position)
    return run, run(keys)


def timed(fn, *args, repeats: int = 1) -> float:
    """Best wall time of ``repeats`` calls of ``fn(*args)`` (after one warm-up call)."""
    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def peak_gb() -> float:
    """This process's peak resident memory so far (GB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


# Child processes -------------------------------------------------------------------------------


class ChildError(RuntimeError):
    """A child process failed, or its last line of output was not a JSON object."""


def child_env(pythonpath=(), **changes) -> dict:
    """This process's environment with ``pythonpath`` then ``studies/`` first on PYTHONPATH
    (so that ``python -m benchmark.<child>`` finds the package) and ``changes`` set."""
    path = [*map(str, pythonpath), str(STUDIES)]
    if os.environ.get("PYTHONPATH"):
        path.append(os.environ["PYTHONPATH"])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    env.update({name: str(value) for name, value in changes.items()})
    return env


def last_json_line(stdout: str) -> dict:
    """The JSON object on the last non-empty line of ``stdout``."""
    lines = [line for line in stdout.splitlines() if line.strip()]
    if not lines:
        raise ChildError("the child printed nothing")
    try:
        return json.loads(lines[-1])
    except json.JSONDecodeError as exc:
        raise ChildError(f"the child's last line is not JSON: {lines[-1][:200]!r}") from exc


def run_child(module: str, *args, env: dict | None = None, cwd: Path | None = None):
    """``python -m benchmark.<module> ARGS`` in a fresh process (this interpreter, working
    directory ``cwd``, default the source tree): ``(its JSON line, the process's wall seconds)``.
    """
    command = [sys.executable, "-m", f"{PACKAGE}.{module}", *map(str, args)]
    start = time.perf_counter()
    proc = subprocess.run(
        command, env=env if env is not None else child_env(), cwd=cwd or ROOT,
        capture_output=True, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise ChildError(
            f"{' '.join(command[1:])} exited with {proc.returncode}:\n{proc.stderr[-3000:]}"
        )
    return last_json_line(proc.stdout), wall


def print_json(result: dict) -> None:
    """A child's result: one JSON line, the last of its output."""
    print(json.dumps(result), flush=True)
