"""quadjax: batched Monte-Carlo studies of a high-gain observer + sliding-mode controller.

Implements Guisser & Medromi, "A High Gain Observer and Sliding Mode Controller for an
Autonomous Quadrotor Helicopter", with the corrections listed in the README.

The model's functions (plant, coordinates, observer, controller, reference) take one
trajectory's arrays, shaped as their annotations say, or a batch of trajectories held in extra
trailing axes of every argument: they index and stack along leading axes only and broadcast
over the rest. The closed loop integrates whole batches this way, each model scalar a
contiguous vector over the batch.

64-bit floats are the default; set ``QUADJAX_X64=0`` before importing to compute in 32 bits.
Importing quadjax sets ``EQX_ON_ERROR=nan`` unless it is already set, and, when JAX has not
started yet and nothing else asks for a CPU device count, exposes one CPU device per available
core (``QUADJAX_CPU_DEVICES=N`` chooses N).
"""

import os

# Our own divergence detection replaces equinox's runtime checks; without their host
# callbacks the compiled programs can also be kept in JAX's persistent compilation cache.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", os.environ.get("QUADJAX_X64", "1") != "0")


def _expose_cpu_cores() -> None:
    """One CPU device per core, so that sweeps run one single-threaded program per core.

    XLA's intra-op threading keeps a second core only about a quarter busy on this workload;
    one device per core keeps them all busy (about 3x the throughput on 2 cores).
    """
    from jax._src import xla_bridge

    requested = os.environ.get("QUADJAX_CPU_DEVICES")
    if requested is None and (
        "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
        or jax.config.jax_num_cpu_devices >= 0
    ):
        return
    if xla_bridge.backends_are_initialized():
        return
    count = int(requested) if requested else len(os.sched_getaffinity(0))
    jax.config.update("jax_num_cpu_devices", max(count, 1))


_expose_cpu_cores()

from .closed_loop import Scenario, SimSpec, SimulationResult, simulate, simulate_jit  # noqa: E402
from .config import ConfigError, ScenarioConfig, load_scenario  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "Scenario",
    "ScenarioConfig",
    "SimSpec",
    "SimulationResult",
    "load_scenario",
    "simulate",
    "simulate_jit",
]
