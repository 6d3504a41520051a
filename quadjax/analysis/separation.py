r"""The separation principle, measured: output feedback against its state-feedback twin.

A study run with ``controller.state_feedback_twin: true`` holds, per trajectory, the outcome of the
output-feedback loop and of its twin (the same plant, draws and gusts, the controller fed the
true states). Per grid cell, :func:`recovery_table` gives the share of the state-feedback region
that output feedback recovers,

$$\hat r = \frac{\#\{\text{output feedback succeeds and its twin succeeds}\}}{\#\{\text{twin succeeds}\}},$$

an estimate of $P(\text{output feedback succeeds} \mid \text{twin succeeds})$ with its exact
(Clopper-Pearson) interval, and the median recovery error and cost ratio over the pairs in
which neither diverged.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

from .cells import clopper_pearson
from .success import success, twin_success, valid_mask

if TYPE_CHECKING:
    import pandas as pd
    import xarray as xr


def recovery_table(dataset: xr.Dataset, confidence: float = 0.95, **thresholds) -> pd.DataFrame:
    """One row per grid cell: its axis values, ``n`` (trajectories), ``twin_successes``,
    ``twin_success_rate``, ``success_rate`` (output feedback), ``recovered`` (both succeed),
    ``recovery_share`` (recovered over twin successes, NaN where the twin never succeeds),
    ``recovery_ci_low``/``recovery_ci_high`` (exact interval at ``confidence``), and the medians
    of ``recovery_position_error``, ``recovery_attitude_error`` and ``cost_ratio`` over the
    pairs in which neither diverged.

    ``thresholds``: success thresholds overriding the dataset's, for both loops.
    """
    import pandas as pd

    ok = success(dataset, **thresholds)
    twin_ok = twin_success(dataset, **thresholds)
    valid = valid_mask(dataset)
    grid = [dim for dim in dataset["diverged"].dims if dim != "seed"]
    n = valid.sum("seed")
    twin_n = twin_ok.sum("seed")
    recovered = (ok & twin_ok).sum("seed")
    low, high = clopper_pearson(recovered.values, twin_n.values, confidence)  # NaN: no twin
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(twin_n.values > 0, recovered.values / twin_n.values, np.nan)
    columns = {
        "n": n.values,
        "twin_successes": twin_n.values,
        "twin_success_rate": (twin_n / n).values,
        "success_rate": (ok.sum("seed") / n).values,
        "recovered": recovered.values,
        "recovery_share": share,
        "recovery_ci_low": low,
        "recovery_ci_high": high,
    }
    with warnings.catch_warnings():  # a cell whose every pair diverged has no median
        warnings.simplefilter("ignore", RuntimeWarning)
        for name in ("recovery_position_error", "recovery_attitude_error", "cost_ratio"):
            columns[f"{name}_median"] = dataset[name].where(valid).median("seed").values
    frame = {}
    mesh = np.meshgrid(*(dataset[dim].values for dim in grid), indexing="ij")
    for dim, values in zip(grid, mesh):
        frame[dim] = values.ravel()
    for name, values in columns.items():
        frame[name] = np.asarray(values).ravel()
    return pd.DataFrame(frame)
