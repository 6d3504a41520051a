"""quadjax: batched Monte-Carlo studies of a high-gain observer + sliding-mode controller.

Implements Guisser & Medromi, "A High Gain Observer and Sliding Mode Controller for an
Autonomous Quadrotor Helicopter", with the corrections listed in the README.

64-bit floats are the default; set ``QUADJAX_X64=0`` before importing to compute in 32 bits.
Importing quadjax sets ``EQX_ON_ERROR=nan`` unless it is already set.
"""

import os

# Our own divergence detection replaces equinox's runtime checks; without their host
# callbacks the compiled programs can also be kept in JAX's persistent compilation cache.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", os.environ.get("QUADJAX_X64", "1") != "0")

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
