r"""The success criterion, applied to a results dataset after the run.

A trajectory succeeds when it did not diverge, its final-window RMS tracking and estimation
errors are within tolerances that grow with the sensor noise, and its tilt stayed bounded:

$$\mathrm{rms}_\xi \le tol_\xi + f_\xi\,\sigma_n,\quad \mathrm{rms}_\psi \le tol_\psi + f_\psi\,\sigma_n,
  \quad \mathrm{rms}_{\hat\xi - \xi} \le tol_e + f_e\,\sigma_n,\quad \max(|\phi|, |\theta|) \le tilt_{max}.$$

The kernel stores the metrics this needs, so a different threshold is a new evaluation of a
stored dataset, never a new run. The thresholds are the ``metrics.*`` keys declared below; a
dataset carries the values its scenario or study set (``attrs["success_criterion"]``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..settings import declared_settings, setting

if TYPE_CHECKING:
    import xarray as xr

# What the criterion reads from a dataset (always kept by the kernel).
CRITERION_INPUTS = (
    "diverged",
    "position_rms_window",
    "yaw_rms_window",
    "estimation_rms_position",
    "peak_tilt",
)
NOISE_VARIABLE = "noise_std"  # sensor noise std of each trajectory's scenario


@dataclass(frozen=True)
class SuccessCriterion:
    """Thresholds of the success criterion (scenario keys ``metrics.*``)."""

    position_tol: float = setting(0.05, "RMS position error allowed without noise (m)", gt=0)
    position_noise_factor: float = setting(
        0.5, "extra RMS position error allowed per unit of sensor noise std", ge=0
    )
    yaw_tol: float = setting(0.02, "RMS yaw error allowed without noise (rad)", gt=0)
    yaw_noise_factor: float = setting(
        0.25, "extra RMS yaw error allowed per unit of sensor noise std", ge=0
    )
    estimation_tol: float = setting(
        0.05, "RMS position estimation error allowed without noise (m)", gt=0
    )
    estimation_noise_factor: float = setting(
        0.75, "extra RMS estimation error allowed per unit of sensor noise std", ge=0
    )
    tilt_max: float = setting(
        math.radians(60), "peak |phi|, |theta| allowed (rad)", gt=0, lt=math.pi / 2
    )

    @classmethod
    def default(cls) -> SuccessCriterion:
        return cls(**{name: s.default for name, s in declared_settings(cls).items()})

    def replace(self, **thresholds) -> SuccessCriterion:
        """A copy with some thresholds changed; unknown names raise ``TypeError``."""
        from ..config.files import ConfigError

        unknown = set(thresholds) - set(declared_settings(type(self)))
        if unknown:
            valid = ", ".join(declared_settings(type(self)))
            raise ConfigError(
                f"unknown success threshold {', '.join(sorted(unknown))}; valid: {valid}"
            )
        for name, value in thresholds.items():
            bounds = declared_settings(type(self))[name].bounds
            try:
                ok = np.isfinite(value) and _within(value, bounds)
            except TypeError:
                ok = False
            if not ok:
                said = " and ".join(f"{_WORDS[k]} {b:g}" for k, b in bounds.items() if k in _WORDS)
                raise ConfigError(
                    f"success threshold {name}: must be a finite number {said} (got {value!r})"
                )
        return dataclasses.replace(self, **{k: float(v) for k, v in thresholds.items()})

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @classmethod
    def from_json(cls, text: str) -> SuccessCriterion:
        return cls(**json.loads(text))

    def evaluate(self, values, noise_std, estimation: bool = True):
        """Success of each trajectory from its metric values (arrays or DataArrays); without
        ``estimation`` the estimation term does not apply (a state-feedback twin)."""
        if not estimation:
            values = {**values, "estimation_rms_position": 0.0 * values["position_rms_window"]}
        terms = self.terms(values, noise_std)
        return (
            terms["survived"]
            & terms["position"]
            & terms["yaw"]
            & terms["estimation"]
            & terms["tilt"]
        )

    def terms(self, values, noise_std) -> dict:
        """Each term of the criterion on its own, per trajectory: ``survived`` (no divergence),
        ``position`` and ``yaw`` (RMS of the final window), ``estimation`` (RMS position
        estimation error of the window) and ``tilt`` (peak tilt)."""
        return {
            "survived": ~values["diverged"].astype(bool),
            "position": values["position_rms_window"]
            <= self.position_tol + self.position_noise_factor * noise_std,
            "yaw": values["yaw_rms_window"] <= self.yaw_tol + self.yaw_noise_factor * noise_std,
            "estimation": values["estimation_rms_position"]
            <= self.estimation_tol + self.estimation_noise_factor * noise_std,
            "tilt": values["peak_tilt"] <= self.tilt_max,
        }


_WORDS = {"gt": "greater than", "ge": "at least", "lt": "less than", "le": "at most"}


def _within(value, bounds) -> bool:
    checks = {
        "gt": lambda b: value > b,
        "ge": lambda b: value >= b,
        "lt": lambda b: value < b,
        "le": lambda b: value <= b,
    }
    return all(checks[name](bound) for name, bound in bounds.items() if name in checks)


def criterion_of(dataset: xr.Dataset) -> SuccessCriterion:
    """The criterion a dataset was made with (its scenario's or study's ``metrics.*`` keys)."""
    text = dataset.attrs.get("success_criterion")
    return SuccessCriterion.from_json(text) if text else SuccessCriterion.default()


def success(
    dataset: xr.Dataset, criterion: SuccessCriterion | None = None, **thresholds
) -> xr.DataArray:
    """Evaluate the success criterion on a results dataset.

    **Arguments:**

    - ``dataset``: from :func:`quadjax.run`, :func:`quadjax.sweep` or
      :func:`quadjax.open_results` (anything holding the :data:`CRITERION_INPUTS` and
      ``noise_std``).
    - ``criterion``: the thresholds to start from (default: the dataset's own).
    - ``**thresholds``: any of the ``metrics.*`` success keys (``position_tol``,
      ``position_noise_factor``, ``yaw_tol``, ``yaw_noise_factor``, ``estimation_tol``,
      ``estimation_noise_factor``, ``tilt_max``), overriding those values.

    **Returns:**

    A boolean ``DataArray`` named ``success`` over the dataset's dimensions (grid and seed for
    a sweep, none for a run). Nothing is recomputed: this reads stored metrics only. In a
    refined sweep, the seeds a cell does not have (``valid`` False) are False: divide by
    :func:`valid_mask` for rates.
    """
    return _evaluated(
        dataset, CRITERION_INPUTS, "", "success", criterion, thresholds,
        "which the success criterion needs (open a sweep's or a run's results with "
        "quadjax.open_results)",
    )  # fmt: skip


def _evaluated(dataset, names, prefix: str, name: str, criterion, thresholds, hint: str):
    """The criterion (the dataset's, ``thresholds`` over it) on the variables ``prefix + n`` of
    ``names``, masked by :func:`valid_mask`; without the estimation term when it is not among
    ``names``. A missing variable is a :class:`~quadjax.config.files.ResultsError` ending in
    ``hint``."""
    from ..config.files import ResultsError

    stored = [prefix + n for n in names]
    missing = [n for n in (*stored, NOISE_VARIABLE) if n not in dataset]
    if missing:
        raise ResultsError(f"the dataset lacks {', '.join(missing)}, {hint}")
    criterion = (criterion or criterion_of(dataset)).replace(**thresholds)
    values = {n: dataset[prefix + n] for n in names}
    estimation = "estimation_rms_position" in names
    result = criterion.evaluate(values, dataset[NOISE_VARIABLE], estimation) & valid_mask(dataset)
    result.name = name
    result.attrs = {"criterion": criterion.to_json()}
    return result


def twin_success(
    dataset: xr.Dataset, criterion: SuccessCriterion | None = None, **thresholds
) -> xr.DataArray:
    """The success of each trajectory's state-feedback twin, as :func:`success` evaluates a
    trajectory's but for the estimation term, which does not apply to it.

    ``dataset`` must come from a study or run with ``controller.state_feedback_twin: true``
    (its ``twin_*`` variables). With :func:`success`, the share of the state-feedback region
    that output feedback recovers is ``(success & twin_success).sum() / twin_success.sum()``.
    """
    from ..simulation.metrics import TWIN_PREFIX

    names = [name for name in CRITERION_INPUTS if name != "estimation_rms_position"]
    return _evaluated(dataset, names, TWIN_PREFIX, "twin_success", criterion, thresholds,
                      "run it with controller.state_feedback_twin: true")  # fmt: skip


def valid_mask(dataset: xr.Dataset) -> xr.DataArray:
    """Which (grid point, seed) entries exist: all of them, except in a refined sweep."""
    if "valid" in dataset:
        return dataset["valid"].astype(bool)
    return dataset["diverged"].notnull()
