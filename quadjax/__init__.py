"""quadjax: batched Monte-Carlo studies of a high-gain observer + sliding-mode controller.

Implements Guisser & Medromi, "A High Gain Observer and Sliding Mode Controller for an
Autonomous Quadrotor Helicopter", with the corrections listed in ``docs/errata.md``.

Importing quadjax changes nothing global. Call :func:`configure` first to compute as the
command line does (64-bit floats, one CPU device per core)::

    import quadjax
    quadjax.configure()
    ds = quadjax.run({"observer.theta": 4})
    results = quadjax.sweep("configs/separation_region.yaml", out="results/separation_region")
    ok = quadjax.success(results, position_tol=0.1)
"""

import importlib
from importlib import metadata as _metadata

# Public names and the modules that define them, imported on first use (PEP 562) so that
# ``import quadjax`` stays cheap: the command line starts faster, and nothing runs on import.
_EXPORTS = {
    "ClosedLoopParams": "simulation.spec",
    "ConfigError": "config.files",
    "ConfigWarning": "config.files",
    "ConfigureError": "runtime",
    "DIVERGENCE_REASONS": "simulation.divergence",
    "ResultsError": "config.files",
    "Scenario": "config.scenario",
    "SelectionError": "analysis.cells",
    "SimSpec": "simulation.spec",
    "SimulationResult": "simulation.loop",
    "Study": "config.study",
    "SuccessCriterion": "analysis.success",
    "configure": "runtime",
    "load_scenario": "config.scenario",
    "load_study": "config.study",
    "open_results": "api",
    "plot": "api",
    "plot_paper_figures": "plotting.trajectories",
    "plot_trajectory_summary": "plotting.trajectories",
    "region": "analysis.region",
    "run": "api",
    "simulate": "simulation.loop",
    "simulate_batch": "simulation.loop",
    "success": "analysis.success",
    "sweep": "api",
    "tune": "api",
    "twin_success": "analysis.success",
}
__all__ = sorted(_EXPORTS)

try:
    __version__ = _metadata.version("quadjax")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "unknown"


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'quadjax' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_EXPORTS])
