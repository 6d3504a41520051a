"""Cells of a sweep: success probability with exact intervals, rates and metric quantiles.

A figure shows one or two of a study's grid dimensions; every other dimension is fixed by a
selection (``where``) or marginalised: its points are pooled, each weighing as its seeds do.
Each cell gets its number of trajectories ``n``, its successes, the success rate with an exact
(Clopper-Pearson) confidence interval, the divergence rate and quantiles of a metric, and one
label per level: ``holds`` (the interval lies at or above the level), ``fails`` (below it) or
``undecided`` (it straddles the level).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..config.files import ConfigError
from .success import success, valid_mask

LABELS = ("fails", "undecided", "holds")
VARIANT = "variant"  # a study's categorical dimension of designs: never pooled


class SelectionError(ConfigError, ValueError):
    """A bad axis, metric or selection; its message lists the valid names."""


CERTIFICATE_MARKS = ("certified", "locally_stable")  # Theorem 1's, the local certificate's


def clopper_pearson(successes, n, confidence: float = 0.95):
    """Exact two-sided interval of a binomial proportion, elementwise.

    $[B(\\alpha/2; k, n-k+1),\\; B(1-\\alpha/2; k+1, n-k)]$ with $B$ the beta quantile, $0$ and $1$
    at the ends; NaN where ``n`` is 0.
    """
    from scipy import stats

    k, n = np.asarray(successes, float), np.asarray(n, float)
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        low = np.where(k > 0, stats.beta.ppf(alpha / 2, k, n - k + 1), 0.0)
        high = np.where(k < n, stats.beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    empty = n <= 0
    return np.where(empty, np.nan, low), np.where(empty, np.nan, high)


def label_cells(ci_low, ci_high, level: float) -> np.ndarray:
    """``holds`` / ``fails`` / ``undecided`` of each cell against a success level."""
    labels = np.full(np.shape(ci_low), "undecided", dtype=object)
    labels[np.asarray(ci_low) >= level] = "holds"
    labels[np.asarray(ci_high) < level] = "fails"
    return labels


def grid_dims(ds: xr.Dataset) -> list[str]:
    """The grid dimensions of a results dataset (all but ``seed``)."""
    return [d for d in ds["diverged"].dims if d != "seed"]


def dim_of(ds: xr.Dataset, axis: str) -> str:
    """The grid dimension an axis name (a dimension or any key moving along one) belongs to."""
    dims = grid_dims(ds)
    if axis in dims:
        return axis
    for name, coord in ds.coords.items():
        if name != axis or coord.ndim != 1:
            continue
        if coord.dims[0] in dims:
            return coord.dims[0]
    keys = sorted(k for k, c in ds.coords.items() if c.ndim == 1 and c.dims[0] in dims)
    raise SelectionError(f"unknown axis {axis!r}; valid axes: {', '.join(keys) or 'none'}")


def metric_names(ds: xr.Dataset) -> list[str]:
    return sorted(
        name for name, var in ds.data_vars.items()
        if "seed" in var.dims and np.issubdtype(var.dtype, np.floating)
        and name not in ("divergence_time",)
    )  # fmt: skip


def check_metric(ds: xr.Dataset, metric: str | None) -> None:
    if metric is not None and metric not in metric_names(ds):
        raise SelectionError(
            f"unknown metric {metric!r}; valid metrics: {', '.join(metric_names(ds))}"
        )


def select(ds: xr.Dataset, where: Mapping[str, float]) -> tuple[xr.Dataset, list[str]]:
    """Fix axes at values (the nearest grid value within 1e-9 relative); returns the selection
    and its description, e.g. ``["sensor.noise_std = 0.2"]``."""
    notes = []
    for axis, value in where.items():
        dim = dim_of(ds, axis)
        if not np.issubdtype(ds[axis].dtype, np.number):  # labels (the variants)
            labels = [str(v) for v in ds[axis].values]
            if str(value) not in labels:
                raise SelectionError(
                    f"--where {axis}={value}: not a label; labels: {', '.join(labels)}"
                )
            ds = ds.isel({dim: labels.index(str(value))})
            notes.append(f"{axis} = {value}")
            continue
        values = np.asarray(ds[axis].values, float)
        index = int(np.argmin(np.abs(values - float(value))))
        if not np.isclose(values[index], float(value), rtol=1e-9, atol=1e-12):
            shown = ", ".join(f"{v:g}" for v in values)
            raise SelectionError(
                f"--where {axis}={value}: not a value of the axis; values: {shown}"
            )
        ds = ds.isel({dim: index})
        notes.append(f"{axis} = {values[index]:g}")
    return ds, notes


@dataclass
class CellTable:
    """The numbers behind one figure (see the module docstring)."""

    cells: xr.Dataset  # over the figure's dimensions
    axes: list[str]  # the figure's dimensions, x first
    fixed: list[str]  # descriptions of the axes fixed by `where`
    marginalised: list[str]  # grid dimensions pooled into each cell
    metric: str | None
    confidence: float
    levels: tuple[float, ...]

    def to_dataframe(self):
        """One row per cell: a column per axis key, ``n``, ``success_rate``, ``ci_low``,
        ``ci_high``, the rates, the metric quantiles, one label column per level."""
        import pandas as pd

        frame = self.cells.to_dataframe(dim_order=self.axes).reset_index()
        keys = [
            name for axis in self.axes for name, coord in self.cells.coords.items()
            if coord.ndim == 1 and coord.dims[0] == axis
        ]  # fmt: skip
        columns = [*keys, "n", "successes", "success_rate", "ci_low", "ci_high", "diverged_rate"]
        columns += (
            [c for c in frame.columns if c.startswith(f"{self.metric}_")] if self.metric else []
        )
        columns += [f"label_{level:g}" for level in self.levels]
        columns += [name for name in CERTIFICATE_MARKS if name in frame]
        return pd.DataFrame({c: frame[c] for c in columns})

    def subtitle(self) -> str:
        parts = []
        if self.fixed:
            parts.append("at " + ", ".join(self.fixed))
        if self.marginalised:
            parts.append("pooled over " + ", ".join(self.marginalised))
        return "; ".join(parts)


def cell_table(
    ds: xr.Dataset,
    axes: Sequence[str],
    where: Mapping[str, float] | None = None,
    metric: str | None = None,
    confidence: float = 0.95,
    levels: Sequence[float] = (0.5, 0.9),
    **thresholds,
) -> CellTable:
    """Aggregate a results dataset into the cells of a figure over ``axes`` (one or two).

    ``where`` fixes other axes at values; the remaining grid dimensions are pooled. Success is
    :func:`quadjax.success` with any ``thresholds`` overridden.
    """
    if not 0 < confidence < 1:
        raise SelectionError(f"confidence {confidence} must be between 0 and 1")
    for level in levels:
        if not 0 < level < 1:
            raise SelectionError(f"level {level} must be between 0 and 1")
    check_metric(ds, metric)
    ok = success(ds, **thresholds)
    ds = ds.assign(success=ok, valid=valid_mask(ds))
    ds, fixed = select(ds, dict(where or {}))
    dims = [dim_of(ds, a) for a in axes]
    if len(set(dims)) != len(dims):
        raise SelectionError(f"axes {list(axes)} are the same grid dimension")
    pooled = [d for d in grid_dims(ds) if d not in dims]
    if VARIANT in pooled:
        labels = ", ".join(str(v) for v in ds[VARIANT].values)
        raise SelectionError(
            f"the variants are different designs and are not pooled: make {VARIANT} an axis or "
            f"fix one with where {VARIANT}=LABEL ({labels})"
        )
    stacked = ds.stack(sample=[*pooled, "seed"])
    n = stacked["valid"].sum("sample")
    successes = (stacked["success"] & stacked["valid"]).sum("sample")
    low, high = clopper_pearson(successes.values, n.values, confidence)
    cells = xr.Dataset(
        {
            "n": n,
            "successes": successes,
            "success_rate": successes / n,
            "ci_low": (successes.dims, low),
            "ci_high": (successes.dims, high),
            "diverged_rate": (stacked["diverged"] & stacked["valid"]).sum("sample") / n,
        }
    )
    if metric is not None:
        values = stacked[metric]
        with warnings.catch_warnings():  # a cell whose every seed diverged has no value: NaN
            warnings.filterwarnings("ignore", "All-NaN slice", RuntimeWarning)
            for q in (50, 95):
                quantile = values.quantile(q / 100, "sample", skipna=True)
                cells[f"{metric}_q{q}"] = quantile.drop_vars("quantile")
    for level in levels:
        cells[f"label_{level:g}"] = (successes.dims, label_cells(low, high, level))
    for name in CERTIFICATE_MARKS:  # grid points: a cell is marked if all it pools are
        if name in ds:
            marked = ds[name].astype(bool)
            cells[name] = marked.stack(points=pooled).all("points") if pooled else marked
    cells = cells.transpose(*dims)
    drop = [
        c
        for c in cells.coords
        if c not in cells.dims and cells[c].dims[:1] not in [(d,) for d in dims]
    ]
    return CellTable(cells.drop_vars(drop), dims, fixed, pooled, metric, confidence, tuple(levels))
