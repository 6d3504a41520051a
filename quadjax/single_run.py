"""One scenario end to end: simulate, label the trajectory, write files and figures."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import xarray as xr
import yaml

from .closed_loop import SimulationResult, simulate_jit
from .config import ScenarioConfig
from .metrics import DIVERGENCE_REASONS, METRIC_UNITS
from .plant import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, rotor_speeds_from_inputs


def simulate_scenario(config: ScenarioConfig) -> SimulationResult:
    """Simulate one scenario with its trajectory kept (one row per sensor sample)."""
    result = simulate_jit(
        config.to_scenario(), jax.random.key(config.seed), config.to_spec(save_trajectory=True)
    )
    return jax.block_until_ready(result)


def trajectory_dataset(config: ScenarioConfig, result: SimulationResult) -> xr.Dataset:
    """Label a simulated trajectory as an xarray Dataset (time x state, input, surface, ...)."""
    traj = {k: np.asarray(v) for k, v in result.trajectory.items()}
    spec = config.to_spec()
    time = np.arange(spec.n_samples) / spec.rate_hz
    plant = config.to_scenario().plant
    omega, _ = jax.vmap(rotor_speeds_from_inputs, in_axes=(0, None))(traj["u"], plant)
    omega = np.where(np.isfinite(traj["u"]).all(axis=1, keepdims=True), omega, np.nan)
    metric_values = metrics_dict(result)
    ds = xr.Dataset(
        {
            "X": (("time", "state"), traj["X"], {"long_name": "true state"}),
            "X_hat": (("time", "state"), traj["X_hat"], {"long_name": "estimated state"}),
            "u": (("time", "input"), traj["u"], {"long_name": "control inputs (N, N m)"}),
            "sigma": (("time", "surface"), traj["sigma"], {"long_name": "sliding surfaces"}),
            "y_meas": (("time", "output"), traj["y_meas"], {"long_name": "noisy measurements"}),
            "reference": (("time", "output"), traj["reference"], {"long_name": "reference"}),
            "rotor_speed": (("time", "rotor"), np.asarray(omega), {"units": "rad/s"}),
        },
        coords={
            "time": ("time", time, {"units": "s"}),
            "state": list(STATE_NAMES),
            "input": list(INPUT_NAMES),
            "surface": ["x", "y", "z", "psi"],
            "output": list(OUTPUT_NAMES),
            "rotor": [1, 2, 3, 4],
        },
        attrs={
            "diverged": int(metric_values["diverged"]),
            "divergence_reason": metric_values["divergence_reason"],
            "divergence_time": metric_values["divergence_time"] or float("nan"),
            "config": yaml.safe_dump(config.model_dump(), sort_keys=False),
        },
    )
    return ds


def metrics_dict(result: SimulationResult) -> dict:
    """Metrics as plain JSON-ready values (NaN -> None, reason code -> name)."""
    out = {}
    for key, value in result.metrics.items():
        value = np.asarray(value).item()
        if key == "divergence_reason":
            value = DIVERGENCE_REASONS[int(value)]
        elif key == "diverged":
            value = bool(value)
        elif isinstance(value, float) and not np.isfinite(value):
            value = None
        out[key] = value
    return out


def write_run(config: ScenarioConfig, out_dir: Path, title: str | None = None) -> dict:
    """Simulate, then write trajectory.nc, metrics.json, config.yaml and the figures."""
    from .plotting import plot_paper_figures, plot_trajectory_summary

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = simulate_scenario(config)
    ds = trajectory_dataset(config, result)
    ds.to_netcdf(out_dir / "trajectory.nc")
    metrics = metrics_dict(result)
    metrics_doc = {"metrics": metrics, "units": METRIC_UNITS}
    (out_dir / "metrics.json").write_text(json.dumps(metrics_doc, indent=2) + "\n")
    (out_dir / "config.yaml").write_text(yaml.safe_dump(config.model_dump(), sort_keys=False))
    figures = plot_paper_figures(ds, out_dir, title=title)
    figures.append(plot_trajectory_summary(ds, out_dir / "summary.png"))
    return {"metrics": metrics, "figures": figures, "dataset": ds}
