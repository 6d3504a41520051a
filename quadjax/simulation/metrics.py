"""Per-trajectory outcome metrics, reduced sample by sample inside the solve.

Each metric is declared once, in :data:`METRICS`: its name, unit and meaning, the per-sample
term it accumulates, how samples fold into its accumulator (:class:`Reduction`), and how its
value follows from the accumulated total. Pure ``init`` / ``update`` / ``finalize`` functions
run the table over a small accumulator, so a batch of trajectories never needs its full time
series in memory. Samples are taken at the sensor rate; integrals use the rectangle rule on that
grid. The tables other modules read (:data:`METRIC_UNITS`, :data:`FINITE_METRICS`,
:data:`SURVIVAL_METRICS`, :data:`COST_TERMS`) are views of :data:`METRICS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ..model.linalg import dot
from ..settings import setting


class MetricSettings(eqx.Module):
    """Numeric settings of the metrics and of divergence detection (leaves: sweepable).

    The success criterion, applied after the run, is :class:`quadjax.analysis.SuccessCriterion`.
    """

    transient: Float[Array, ""] = setting(
        10.0, "the final window of RMS metrics starts here (s)", ge=0
    )
    position_band: Float[Array, ""] = setting(
        0.1, "settling band of the position error norm (m)", gt=0
    )
    yaw_band: Float[Array, ""] = setting(0.05, "settling band of the yaw error (rad)", gt=0)
    tilt_limit: Float[Array, ""] = setting(
        math.radians(80), "|phi| or |theta| beyond this is a divergence (rad)", gt=0, lt=math.pi / 2
    )
    thrust_min_fraction: Float[Array, ""] = setting(
        0.01, "u1 below this fraction of the model's hover thrust is a divergence", gt=0, lt=1
    )
    state_bound: Float[Array, ""] = setting(
        1e6, "any |state| beyond this is a blow-up (plant, estimate, thrust, controller, rotors; "
        "not the observer's Riccati or covariance state)", gt=0,
    )  # fmt: skip


class Sample(eqx.Module):
    """What the closed loop exposes at one sensor sample (inputs of ``update``)."""

    t: Float[Array, ""]
    X: Float[Array, "12"]
    X_hat: Float[Array, "12"]
    u: Float[Array, "4"]
    xi_ref: Float[Array, "3"]
    psi_ref: Float[Array, ""]
    hover_thrust: Float[Array, ""]
    saturated: Bool[Array, ""]  # the command puts some rotor at a speed limit
    saturation_excess: Float[Array, ""]  # squared speeds asked beyond the limits / omega_max^2


def wrap_angle(angle):
    """Angle difference wrapped to [-pi, pi)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


class Quantities(NamedTuple):
    """What the metrics' terms read of one sample, each computed once."""

    sample: Sample
    position_error: Float[Array, ""]  # |xi - xi_d| (m)
    yaw_error: Float[Array, ""]  # |psi - psi_d| wrapped (rad)
    estimation_error: Float[Array, "12"]  # X_hat - X
    torque_change: Float[Array, ""]  # sum |u_i - u_i(previous sample)|, i = 2..4 (0 at first)


class Totals(NamedTuple):
    """What the metrics' values read besides their own total."""

    n_window: Float[Array, ""]  # samples in the final window (at least 1)
    n_samples: Float[Array, ""]  # samples recorded, up to any divergence (at least 1)
    window_duration: Float[Array, ""]  # t_final - transient, at least one period (s)
    period: float
    t_final: float


@dataclass(frozen=True)
class Reduction:
    """How a term folds into its accumulator over the samples: ``fold(total, term, t, in_window,
    period)`` gives the new total, starting from ``init``; ``in_window`` is 1 in the final
    window (``t >= metrics.transient``) and 0 before it."""

    name: str
    init: float
    fold: Callable


SUM = Reduction("sum", 0.0, lambda total, term, t, w, period: total + term)
INTEGRAL = Reduction("integral", 0.0, lambda total, term, t, w, period: total + period * term)
WINDOW_SUM = Reduction("window sum", 0.0, lambda total, term, t, w, period: total + w * term)
WINDOW_INTEGRAL = Reduction("window integral", 0.0,
                            lambda total, term, t, w, period: total + period * w * term)  # fmt: skip
PEAK = Reduction("peak", 0.0, lambda total, term, t, w, period: jnp.maximum(total, term))
TROUGH = Reduction("trough", math.inf, lambda total, term, t, w, period: jnp.minimum(total, term))
LAST = Reduction("last", 0.0, lambda total, term, t, w, period: term)
LAST_TIME = Reduction("last time", 0.0, lambda total, term, t, w, period: jnp.where(term, t, total))


def _total(total, totals):
    return total


def _window_rms(total, totals):
    return jnp.sqrt(total / totals.n_window)


def _settling(last_outside, totals):
    # The error is inside the band from the sample after the last excursion on.
    return jnp.where(
        last_outside > 0, jnp.minimum(last_outside + totals.period, totals.t_final), 0.0
    )


def _per_window_second(total, totals):
    return total / totals.window_duration


def _share_of_samples(total, totals):
    return total / totals.n_samples


@dataclass(frozen=True)
class Metric:
    """One metric, declared once.

    ``term(q)`` is its per-sample term (``q``: :class:`Quantities`, and ``settings``:
    :class:`MetricSettings`), folded by ``reduction``; ``value(total, totals)`` is the metric.
    ``stored``: a variable of runs and sweeps (otherwise only a tuning cost term);
    ``finite``: measured up to any divergence, so finite for every trajectory (the others are
    NaN for a diverged one); ``cost_term``: also returned as ``NAME_survived``, accumulated up
    to the divergence, a term of the tuning cost; ``swept_survived``: that ``NAME_survived``
    is stored by every sweep too.
    """

    name: str
    unit: str
    doc: str
    reduction: Reduction
    term: Callable
    value: Callable = _total
    stored: bool = True
    finite: bool = False
    cost_term: bool = False
    swept_survived: bool = False


def _squared(v):
    return dot(v, v)


METRICS = (
    Metric("final_position_error", "m", "position error norm at t_final",
           LAST, lambda q, s: q.position_error),
    Metric("final_yaw_error", "rad", "yaw error at t_final",
           LAST, lambda q, s: q.yaw_error),
    Metric("position_rms_window", "m", "RMS position error norm over the final window",
           WINDOW_SUM, lambda q, s: q.position_error**2, _window_rms),
    Metric("yaw_rms_window", "rad", "RMS yaw error over the final window",
           WINDOW_SUM, lambda q, s: q.yaw_error**2, _window_rms),
    Metric("iae_position", "m s", "integral of the position error norm",
           INTEGRAL, lambda q, s: q.position_error),
    Metric("ise_position", "m^2 s", "integral of the squared position error norm",
           INTEGRAL, lambda q, s: q.position_error**2, cost_term=True, swept_survived=True),
    Metric("ise_yaw", "rad^2 s", "integral of the squared yaw error",
           INTEGRAL, lambda q, s: q.yaw_error**2, stored=False, cost_term=True),
    Metric("ise_position_window", "m^2 s", "integral of the squared position error norm over "
           "the final window (what the success criterion's RMS reads)", WINDOW_INTEGRAL,
           lambda q, s: q.position_error**2, stored=False, cost_term=True),
    Metric("settling_time_position", "s", "time after which the position error stays in "
           "metrics.position_band", LAST_TIME, lambda q, s: q.position_error > s.position_band,
           _settling),
    Metric("settling_time_yaw", "s", "time after which the yaw error stays in metrics.yaw_band",
           LAST_TIME, lambda q, s: q.yaw_error > s.yaw_band, _settling),
    Metric("estimation_rms_position", "m", "RMS position estimation error over the final window",
           WINDOW_SUM, lambda q, s: _squared(q.estimation_error[0:3]), _window_rms),
    Metric("estimation_rms_attitude", "rad", "RMS attitude estimation error over the final "
           "window", WINDOW_SUM, lambda q, s: _squared(q.estimation_error[6:9]), _window_rms),
    Metric("estimation_rms_velocity", "mixed (m/s, rad/s)", "RMS velocity and rate estimation "
           "error over the final window", WINDOW_SUM,
           lambda q, s: _squared(q.estimation_error[3:6]) + _squared(q.estimation_error[9:12]),
           _window_rms),
    Metric("ise_estimation", "m^2 s (position estimation error)", "integral of the squared "
           "position estimation error", INTEGRAL, lambda q, s: _squared(q.estimation_error[0:3]),
           stored=False, cost_term=True),
    Metric("peak_tilt", "rad", "largest |phi| or |theta|",
           PEAK, lambda q, s: jnp.max(jnp.abs(q.sample.X[6:8]))),
    Metric("peak_thrust", "N", "largest commanded thrust",
           PEAK, lambda q, s: q.sample.u[0], cost_term=True),
    Metric("min_thrust", "N", "smallest commanded thrust",
           TROUGH, lambda q, s: q.sample.u[0]),
    Metric("peak_torque", "N m", "largest commanded torque component",
           PEAK, lambda q, s: jnp.max(jnp.abs(q.sample.u[1:])), cost_term=True),
    Metric("control_effort", "N^2 s (thrust about hover) + (N m)^2 s", "integral of the squared "
           "thrust about hover plus the squared torques", INTEGRAL,
           lambda q, s: (q.sample.u[0] - q.sample.hover_thrust) ** 2 + dot(q.sample.u[1:], q.sample.u[1:]),
           cost_term=True),
    Metric("chattering", "N m/s (torque total variation per second, final window)", "total "
           "variation of the commanded torques per second of the final window", WINDOW_SUM,
           lambda q, s: q.torque_change, _per_window_second, cost_term=True),
    Metric("saturation_fraction", "1 (share of the samples, up to any divergence, with a rotor "
           "at a limit)", "share of the samples at which the command put a rotor at a speed "
           "limit (0 with ideal actuators)", SUM,
           lambda q, s: q.sample.saturated.astype(q.position_error.dtype), _share_of_samples,
           finite=True),
    Metric("saturation_time", "s", "time during which the command put a rotor at a speed limit "
           "(0 with ideal actuators)", INTEGRAL,
           lambda q, s: q.sample.saturated.astype(q.position_error.dtype),
           stored=False, cost_term=True),
    Metric("saturation_excess", "s (squared rotor speed beyond a limit / omega_max^2)",
           "integral of the squared rotor speeds the command asks beyond the limits, over "
           "omega_max^2: saturation_time's differentiable counterpart", INTEGRAL,
           lambda q, s: q.sample.saturation_excess, stored=False, cost_term=True),
)  # fmt: skip
"""Every metric, in the order runs and sweeps store them."""

METRIC_UNITS = {m.name: m.unit for m in METRICS if m.stored}
"""Stored metrics and their units: NaN for a diverged trajectory, except :data:`FINITE_METRICS`."""

FINITE_METRICS = tuple(m.name for m in METRICS if m.stored and m.finite)
"""Metrics measured up to the divergence, so finite for every trajectory (a run that saturates
and then diverges is what they are for)."""

SURVIVAL_METRICS = {
    "survival_time": "s",
    **{f"{m.name}_survived": m.unit for m in METRICS if m.swept_survived},
}
"""Finite for every trajectory, diverged or not, and stored by every sweep: ``survival_time``
is the time of divergence (``t_final`` when none), ``NAME_survived`` a metric accumulated up
to it."""

COST_TERMS = {m.name: m.unit for m in METRICS if m.cost_term}
"""Terms of a tuning cost (:mod:`quadjax.tuning`), accumulated up to the divergence time (or
``t_final``): ``finalize`` returns each as ``NAME_survived``, finite for every trajectory.
Sweeps store only the :data:`SURVIVAL_METRICS` among them."""


class MetricAccumulator(eqx.Module):
    """The running totals of one trajectory: one per metric, and the counters their values
    share."""

    totals: dict[str, Float[Array, ""]]  # metric name -> its accumulated total
    n_window: Float[Array, ""]  # samples in the final window
    n_samples: Float[Array, ""]  # samples recorded (up to the divergence)
    previous_u: Float[Array, "4"]  # the command at the previous sample (NaN before the first)


def init(dtype=jnp.float64) -> MetricAccumulator:
    return MetricAccumulator(
        totals={m.name: jnp.full((), m.reduction.init, dtype) for m in METRICS},
        n_window=jnp.zeros((), dtype),
        n_samples=jnp.zeros((), dtype),
        previous_u=jnp.full((4,), jnp.nan, dtype),
    )


def update(
    acc: MetricAccumulator, s: Sample, settings: MetricSettings, period: float
) -> MetricAccumulator:
    position_error = jnp.sqrt(dot(s.X[0:3] - s.xi_ref, s.X[0:3] - s.xi_ref))
    torque_change = dot(jnp.abs(s.u[1:] - acc.previous_u[1:]), jnp.ones(3, s.u.dtype))
    q = Quantities(
        sample=s,
        position_error=position_error,
        yaw_error=jnp.abs(wrap_angle(s.X[8] - s.psi_ref)),
        estimation_error=s.X_hat - s.X,
        torque_change=jnp.where(jnp.isfinite(torque_change), torque_change, 0.0),
    )
    in_window = (s.t >= settings.transient).astype(acc.n_window.dtype)
    return MetricAccumulator(
        totals={
            m.name: m.reduction.fold(
                acc.totals[m.name], m.term(q, settings), s.t, in_window, period
            )
            for m in METRICS
        },
        n_window=acc.n_window + in_window,
        n_samples=acc.n_samples + 1.0,
        previous_u=s.u,
    )


def finalize(
    acc: MetricAccumulator,
    diverged: Bool[Array, ""],
    divergence_time: Float[Array, ""],
    t_final: float,
    settings: MetricSettings,
    period: float,
) -> dict[str, Array]:
    """Metric values (keys of :data:`METRIC_UNITS`), NaN for a diverged trajectory (invalid)
    except the :data:`FINITE_METRICS`, and, finite for every trajectory, ``survival_time`` and
    each of the :data:`COST_TERMS` as ``NAME_survived``."""
    totals = Totals(
        n_window=jnp.maximum(acc.n_window, 1.0),
        n_samples=jnp.maximum(acc.n_samples, 1.0),
        window_duration=jnp.maximum(t_final - settings.transient, period),
        period=period,
        t_final=t_final,
    )
    computed = {m.name: m.value(acc.totals[m.name], totals) for m in METRICS}
    values = {
        m.name: computed[m.name] if m.finite else jnp.where(diverged, jnp.nan, computed[m.name])
        for m in METRICS
        if m.stored
    }
    values["survival_time"] = jnp.where(diverged, divergence_time, t_final)
    values.update({f"{m.name}_survived": computed[m.name] for m in METRICS if m.cost_term})
    return values


# --- The state-feedback twin (``controller.state_feedback_twin``) ---

TWIN_PREFIX = "twin_"
TWIN_METRICS = (
    "final_position_error", "position_rms_window", "yaw_rms_window", "ise_position",
    "settling_time_position", "peak_tilt",
)  # fmt: skip
"""The twin's own metrics, stored as ``twin_NAME`` (the estimation terms do not apply to it):
those its success needs and those it is compared on."""

TWIN_FLAGS = ("diverged", "divergence_reason", "divergence_time")  # stored as twin_NAME


@dataclass(frozen=True)
class PairMetric:
    """A metric of an output-feedback trajectory against its state-feedback twin, NaN where
    either diverged."""

    name: str
    unit: str
    doc: str


PAIR_METRICS = (
    PairMetric("recovery_position_error", "m", "largest distance between the positions of the "
               "output-feedback trajectory and its state-feedback twin over the horizon"),
    PairMetric("recovery_attitude_error", "rad", "largest norm of the (phi, theta, psi) "
               "differences, wrapped, between the trajectory and its twin"),
    PairMetric("cost_ratio", "1", "ise_position of the output-feedback trajectory over its twin's"),
)  # fmt: skip


def twin_variables() -> dict[str, str]:
    """Every variable a study with the twin adds, with its unit ('' for flags)."""
    out = {TWIN_PREFIX + name: METRIC_UNITS[name] for name in TWIN_METRICS}
    out.update(
        {TWIN_PREFIX + name: "s" if name == "divergence_time" else "" for name in TWIN_FLAGS}
    )
    out.update({m.name: m.unit for m in PAIR_METRICS})
    return out


def recovery_init(dtype) -> Float[Array, "2"]:
    """The running (position, attitude) distances of a trajectory from its twin."""
    return jnp.zeros((2,), dtype)


def recovery_update(peaks, X, X_twin, both_alive) -> Float[Array, "2"]:
    """The peaks with one sample of the two true states (while both trajectories are alive)."""
    dxi = X[0:3] - X_twin[0:3]
    deta = wrap_angle(X[6:9] - X_twin[6:9])
    distances = jnp.stack([jnp.sqrt(dot(dxi, dxi)), jnp.sqrt(dot(deta, deta))])
    return jnp.where(both_alive, jnp.maximum(peaks, distances), peaks)


def pair_values(values, twin_values, peaks, either_diverged) -> dict[str, Array]:
    """The :data:`PAIR_METRICS` of a trajectory (``values``: its finalized metrics) and its
    twin (``twin_values``), from the peaks of :func:`recovery_update`."""
    computed = {
        "recovery_position_error": peaks[0],
        "recovery_attitude_error": peaks[1],
        "cost_ratio": values["ise_position_survived"] / twin_values["ise_position_survived"],
    }
    return {m.name: jnp.where(either_diverged, jnp.nan, computed[m.name]) for m in PAIR_METRICS}
