"""Results as labelled xarray datasets: one layout for a run and for a sweep's kept trajectories.

A trajectory dataset holds, over ``time`` (one row per sensor sample) and any leading batch
dimensions (a sweep's grid and ``seed``):

- ``X``, ``X_hat`` (state), ``u`` and ``u_delivered`` (input: commanded, and what the vehicle
  receives of it), ``sigma`` (surface), ``y_meas`` and ``reference`` (output), ``rotor_speed``
  (rotor, of the delivered inputs by the inverse rotor model), and ``gust`` (axis) where the
  vehicle flies in Dryden gusts;
- every metric, the survival metrics, the divergence flags and ``noise_std``, over the batch
  dimensions only.

Its attributes record the success thresholds it was made with (``success_criterion``), the
precision (``precision``) and the quadjax version. ``success`` is never stored: it is evaluated
from the metrics by :func:`quadjax.success`, so that thresholds can change after the run.
"""

from __future__ import annotations

from importlib import metadata

import jax
import numpy as np
import xarray as xr

from ..config.randomize import DRAWN_PREFIX, drawn_attrs
from ..model.plant import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES, rotor_speeds_from_inputs
from ..simulation.divergence import DIVERGENCE_CHECKS, DIVERGENCE_REASONS
from ..simulation.metrics import (
    METRIC_UNITS,
    METRICS,
    PAIR_METRICS,
    SURVIVAL_METRICS,
    TWIN_PREFIX,
    twin_variables,
)
from .success import NOISE_VARIABLE

SURFACE_NAMES = ("x", "y", "z", "psi")
TRAJECTORY_VARIABLES = {
    "X": ("state", "true state"),
    "X_hat": ("state", "estimated state"),
    "u": ("input", "control inputs (N, N m)"),
    "u_delivered": ("input", "inputs the vehicle receives of u, through its actuators (N, N m)"),
    "sigma": ("surface", "sliding surfaces"),
    "y_meas": ("output", "noisy measurements"),
    "reference": ("output", "reference"),
    "rotor_speed": ("rotor", "rotor speeds of the delivered inputs (rad/s)"),
}
OPTIONAL_VARIABLES = {  # when recorded
    "gust": ("axis", "Dryden gust velocity (m/s)"),
    "X_twin": ("state", "true state of the state-feedback twin"),
}
TRAJECTORY_COORDS = {
    "state": list(STATE_NAMES),
    "input": list(INPUT_NAMES),
    "surface": list(SURFACE_NAMES),
    "output": list(OUTPUT_NAMES),
    "rotor": [1, 2, 3, 4],
    "axis": ["x", "y", "z"],
}


def version() -> str:
    try:
        return metadata.version("quadjax")
    except metadata.PackageNotFoundError:  # a source tree that is not installed
        return "unknown"


def variable_attrs(name: str) -> dict:
    """Units and flag meanings of an outcome variable (CF conventions)."""
    if name.startswith(TWIN_PREFIX):
        attrs = variable_attrs(name.removeprefix(TWIN_PREFIX))
        long_name = attrs.get("long_name")
        return {
            **attrs,
            "long_name": "state-feedback twin" + (f": {long_name}" if long_name else ""),
        }
    drawn = drawn_attrs(name)
    if drawn is not None:
        return drawn
    pair = {m.name: m for m in PAIR_METRICS}
    if name in pair:
        return {"units": pair[name].unit, "long_name": pair[name].doc + " (NaN: either diverged)"}
    if name == "divergence_reason":
        return {
            "flag_values": list(range(len(DIVERGENCE_REASONS))),
            "flag_meanings": " ".join(DIVERGENCE_REASONS),
            "long_name": "first divergence check that failed: "
            + "; ".join(f"{c.name}: {c.meaning}" for c in DIVERGENCE_CHECKS),
        }
    if name == "diverged":
        return {"long_name": "stopped by a divergence check"}
    if name == "divergence_time":
        return {"units": "s", "long_name": "time of divergence (NaN: none)"}
    if name == NOISE_VARIABLE:
        return {"units": "m, rad", "long_name": "sensor noise std of the trajectory's scenario"}
    if name in SURVIVAL_METRICS:
        return {"units": SURVIVAL_METRICS[name], "long_name": "finite even for diverged runs"}
    return {"units": METRIC_UNITS.get(name, "")}


def outcome_variable(name: str, values, dims) -> tuple:
    """``(dims, values, attrs)`` of an outcome, with flags stored as bool / int8."""
    values = np.asarray(values)
    if name.removeprefix(TWIN_PREFIX) == "divergence_reason":
        values = values.astype(np.int8)
    elif name.removeprefix(TWIN_PREFIX) == "diverged":
        values = values.astype(bool)
    return (tuple(dims), values, variable_attrs(name))


def rotor_speeds(u: np.ndarray, plant) -> np.ndarray:
    """Rotor speeds (rad/s) of inputs ``u`` (batch, time, 4) for each trajectory's ``plant``
    (leaves with a leading batch axis); NaN where ``u`` is."""
    per_sample = jax.vmap(lambda u_k, p: rotor_speeds_from_inputs(u_k, p)[0], in_axes=(0, None))
    omega = np.asarray(jax.jit(jax.vmap(per_sample))(u, plant))
    return np.where(np.isfinite(u).all(axis=-1, keepdims=True), omega, np.nan)


def trajectory_dataset(
    records: dict,
    outcomes: dict,
    plant,
    rate_hz: float,
    batch_dims: dict[str, int] | None = None,
    batch_coords: dict | None = None,
    attrs: dict | None = None,
) -> xr.Dataset:
    """Label simulated trajectories (module docstring for the layout).

    **Arguments:**

    - ``records``: ``simulate_batch(...).trajectory``, each ``(n, time, k)`` with ``n`` the
      product of the batch dimensions' sizes (1 for none).
    - ``outcomes``: the ``(n,)`` metrics and flags, plus ``noise_std``.
    - ``plant``: the true plants' parameters, leaves ``(n,)`` (for the rotor speeds).
    - ``rate_hz``: the sensor rate (the time coordinate).
    - ``batch_dims``, ``batch_coords``: names and sizes, and coordinates, of the batch
      dimensions; the ``n`` trajectories are in C order over them.
    - ``attrs``: dataset attributes to add.

    **Returns:** the labelled ``xarray.Dataset``.
    """
    names = {
        **TRAJECTORY_VARIABLES,
        **{k: v for k, v in OPTIONAL_VARIABLES.items() if k in records},
    }
    records = {k: np.asarray(records[k]) for k in names if k != "rotor_speed"}
    n, n_samples = records["u"].shape[:2]
    records["rotor_speed"] = rotor_speeds(records["u_delivered"], plant)
    batch_dims = dict(batch_dims or {})
    shape = tuple(batch_dims.values())
    if int(np.prod(shape)) != n:
        raise ValueError(f"{n} trajectories do not fill the batch dimensions {batch_dims}")
    variables = {}
    for name, (dim, long_name) in names.items():
        values = records[name].reshape(*shape, n_samples, -1)
        variables[name] = ((*batch_dims, "time", dim), values, {"long_name": long_name})
    for name, values in outcomes.items():
        variables[name] = outcome_variable(
            name, np.asarray(values).reshape(shape), list(batch_dims)
        )
    coords = {
        "time": ("time", np.arange(n_samples) / rate_hz, {"units": "s"}),
        **{dim: TRAJECTORY_COORDS[dim] for dim, _ in names.values()},
        **(batch_coords or {}),
    }
    return xr.Dataset(variables, coords=coords, attrs=dict(attrs or {}))


def provenance_attrs(criterion, precision: str) -> dict:
    """Attributes every dataset carries: success thresholds, precision, quadjax version."""
    return {
        "success_criterion": criterion.to_json(),
        "precision": precision,
        "quadjax_version": version(),
    }


def metrics_dict(dataset: xr.Dataset) -> dict:
    """A run's metrics as plain JSON-ready values (NaN -> None, reason code -> name)."""
    out = {}
    for name in sorted(dataset.data_vars):
        if name in TRAJECTORY_VARIABLES or name in OPTIONAL_VARIABLES or name == NOISE_VARIABLE:
            continue
        value = dataset[name].values.item()
        if name.removeprefix(TWIN_PREFIX) == "divergence_reason":
            value = DIVERGENCE_REASONS[int(value)]
        elif name.removeprefix(TWIN_PREFIX) == "diverged":
            value = bool(value)
        elif isinstance(value, float) and not np.isfinite(value):
            value = None
        out[name] = value
    return out


def metric_units() -> dict:
    """The unit of every stored metric, the state-feedback twin's included."""
    return {**METRIC_UNITS, **SURVIVAL_METRICS, **twin_variables()}


def metric_reference() -> str:
    """Every variable a run or sweep stores per trajectory, with its unit and meaning, as a
    Markdown table (docs/keys.md)."""
    rows = [(m.name, m.unit, m.doc + ("" if m.finite else " (NaN: diverged)"))
            for m in METRICS if m.stored]  # fmt: skip
    rows.append(("survival_time", "s", "time of divergence, t_final when none"))
    rows += [(f"{m.name}_survived", m.unit, f"{m.doc}, up to the divergence")
             for m in METRICS if m.swept_survived]  # fmt: skip
    rows += [
        ("diverged", "", variable_attrs("diverged")["long_name"]),
        ("divergence_reason", "", "index of the first divergence check that failed: "
         + ", ".join(DIVERGENCE_REASONS)),
        ("divergence_time", "s", variable_attrs("divergence_time")["long_name"]),
    ]  # fmt: skip
    twin = {name for name in twin_variables() if name.startswith(TWIN_PREFIX)}
    pair = {m.name: m for m in PAIR_METRICS}
    for name, unit in twin_variables().items():
        if name in twin:
            rows.append((name, unit, f"the state-feedback twin's {name.removeprefix(TWIN_PREFIX)}"))
        else:
            rows.append((name, unit, pair[name].doc + " (NaN: either diverged)"))
    rows.append((f"{DRAWN_PREFIX}SECTION_KEY", "the key's", "with a randomize: section, the value "
                 "each trajectory drew for the key SECTION.KEY (drawn_plant_m: plant.m)"))  # fmt: skip
    lines = ["| metric | unit | meaning |", "|---|---|---|"]
    for name, unit, meaning in rows:
        meaning = meaning.replace("|", "\\|")
        lines.append(f"| `{name}` | {unit or '—'} | {meaning} |")
    return "\n".join(lines) + "\n"
