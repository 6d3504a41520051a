"""Summaries of a sweep's dataset: per grid point rates and cost quantiles, per-axis lines."""

from __future__ import annotations

import numpy as np
import xarray as xr

from .success import success, valid_mask

SUMMARY_COSTS = (
    "position_rms_window",
    "iae_position",
    "estimation_rms_position",
    "settling_time_position",
    "saturation_fraction",
)


def summary_table(ds: xr.Dataset, study, **thresholds):
    """Per grid point: axis values, success and divergence rates, cost quantiles over seeds.

    ``thresholds`` override the dataset's success criterion (see :func:`quadjax.success`).
    """
    import pandas as pd

    ds = ds.assign(success=success(ds, **thresholds), valid=valid_mask(ds))
    point_dims = [d.name for d in study.dimensions]
    stacked = ds.stack(point=point_dims) if point_dims else ds.expand_dims(point=[0])
    rows = []
    for i in range(stacked.sizes["point"]):
        sel = stacked.isel(point=i)
        row = {key: _coordinate(sel[key]) for dim in study.dimensions for key in dim.values}
        n = int(sel["valid"].sum())
        row["n"] = n
        row["success_rate"] = float(sel["success"].sum()) / n
        row["diverged_rate"] = float((sel["diverged"] & sel["valid"]).sum()) / n
        for cost in SUMMARY_COSTS:
            if cost in sel:
                values = sel[cost].values
                finite = values[np.isfinite(values)]
                for q in (5, 50, 95):
                    row[f"{cost}_q{q:02d}"] = (
                        float(np.percentile(finite, q)) if finite.size else float("nan")
                    )
        rows.append(row)
    return pd.DataFrame(rows)


def success_by_axis(ds: xr.Dataset, study, **thresholds) -> list[str]:
    """Lines of a short table: the success rate along each dimension (others averaged)."""
    ok, valid = success(ds, **thresholds), valid_mask(ds)
    total = int(valid.sum())
    lines = [f"success rate {float(ok.sum()) / total:.3f} over {total} trajectories"]
    for dim in study.dimensions:
        others = [d for d in ok.dims if d != dim.name]
        rates = (ok.sum(others) / valid.sum(others)).values
        for key, values in dim.values.items():
            cells = "  ".join(f"{_label(v)}: {r:.2f}" for v, r in zip(values, rates))
            lines.append(f"  {key:<28} {cells}")
    return lines


def _coordinate(value: xr.DataArray):
    """A grid coordinate's value: a float, or a label (the ``variant`` dimension)."""
    item = value.item()
    return item if isinstance(item, str) else float(item)


def _label(value) -> str:
    return value if isinstance(value, str) else f"{value:.4g}"
