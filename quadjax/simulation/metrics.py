"""Per-trajectory outcome metrics, reduced sample by sample inside the solve.

Pure ``init`` / ``update`` / ``finalize`` functions over a small accumulator, so a batch of
trajectories never needs its full time series in memory. Samples are taken at the sensor rate;
integrals use the rectangle rule on that grid.
"""

from __future__ import annotations

import math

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
        5.0, "the final window of RMS metrics starts here (s)", ge=0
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
    state_bound: Float[Array, ""] = setting(1e6, "any |state| beyond this is a blow-up", gt=0)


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


class MetricAccumulator(eqx.Module):
    n_window: Float[Array, ""]  # number of samples in the final window
    sum_sq_position_window: Float[Array, ""]
    sum_sq_yaw_window: Float[Array, ""]
    sum_sq_est_position: Float[Array, ""]
    sum_sq_est_attitude: Float[Array, ""]
    sum_sq_est_velocity: Float[Array, ""]
    iae_position: Float[Array, ""]
    ise_position: Float[Array, ""]
    ise_yaw: Float[Array, ""]
    ise_estimation: Float[Array, ""]  # position estimation error
    effort: Float[Array, ""]
    chattering: Float[Array, ""]
    last_outside_position: Float[Array, ""]  # last sample time outside the settling band
    last_outside_yaw: Float[Array, ""]
    peak_tilt: Float[Array, ""]
    peak_thrust: Float[Array, ""]
    min_thrust: Float[Array, ""]
    peak_torque: Float[Array, ""]
    final_position_error: Float[Array, ""]
    final_yaw_error: Float[Array, ""]
    previous_u: Float[Array, "4"]
    n_samples: Float[Array, ""]  # samples recorded (up to the divergence)
    n_saturated: Float[Array, ""]  # those with some rotor at a speed limit


def init(dtype=jnp.float64) -> MetricAccumulator:
    zero = jnp.zeros((), dtype)
    return MetricAccumulator(
        n_window=zero, sum_sq_position_window=zero, sum_sq_yaw_window=zero,
        sum_sq_est_position=zero, sum_sq_est_attitude=zero, sum_sq_est_velocity=zero,
        iae_position=zero, ise_position=zero, ise_yaw=zero, ise_estimation=zero, effort=zero, chattering=zero,
        last_outside_position=zero, last_outside_yaw=zero,
        peak_tilt=zero, peak_thrust=zero, min_thrust=jnp.full((), jnp.inf, dtype),
        peak_torque=zero, final_position_error=zero, final_yaw_error=zero,
        previous_u=jnp.full((4,), jnp.nan, dtype), n_samples=zero, n_saturated=zero,
    )  # fmt: skip


def wrap_angle(angle):
    """Angle difference wrapped to [-pi, pi)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def update(
    acc: MetricAccumulator, s: Sample, settings: MetricSettings, period: float
) -> MetricAccumulator:
    position_error = jnp.sqrt(dot(s.X[0:3] - s.xi_ref, s.X[0:3] - s.xi_ref))
    yaw_error = jnp.abs(wrap_angle(s.X[8] - s.psi_ref))
    estimation_error = s.X_hat - s.X
    in_window = (s.t >= settings.transient).astype(acc.n_window.dtype)
    torque_change = dot(jnp.abs(s.u[1:] - acc.previous_u[1:]), jnp.ones(3, s.u.dtype))
    torque_change = jnp.where(jnp.isfinite(torque_change), torque_change, 0.0)
    return MetricAccumulator(
        n_window=acc.n_window + in_window,
        sum_sq_position_window=acc.sum_sq_position_window + in_window * position_error**2,
        sum_sq_yaw_window=acc.sum_sq_yaw_window + in_window * yaw_error**2,
        sum_sq_est_position=acc.sum_sq_est_position
        + in_window * dot(estimation_error[0:3], estimation_error[0:3]),
        sum_sq_est_attitude=acc.sum_sq_est_attitude
        + in_window * dot(estimation_error[6:9], estimation_error[6:9]),
        sum_sq_est_velocity=acc.sum_sq_est_velocity
        + in_window
        * (
            dot(estimation_error[3:6], estimation_error[3:6])
            + dot(estimation_error[9:12], estimation_error[9:12])
        ),
        iae_position=acc.iae_position + period * position_error,
        ise_position=acc.ise_position + period * position_error**2,
        ise_yaw=acc.ise_yaw + period * yaw_error**2,
        ise_estimation=acc.ise_estimation
        + period * dot(estimation_error[0:3], estimation_error[0:3]),
        effort=acc.effort + period * ((s.u[0] - s.hover_thrust) ** 2 + dot(s.u[1:], s.u[1:])),
        chattering=acc.chattering + in_window * torque_change,
        last_outside_position=jnp.where(
            position_error > settings.position_band, s.t, acc.last_outside_position
        ),
        last_outside_yaw=jnp.where(yaw_error > settings.yaw_band, s.t, acc.last_outside_yaw),
        peak_tilt=jnp.maximum(acc.peak_tilt, jnp.max(jnp.abs(s.X[6:8]))),
        peak_thrust=jnp.maximum(acc.peak_thrust, s.u[0]),
        min_thrust=jnp.minimum(acc.min_thrust, s.u[0]),
        peak_torque=jnp.maximum(acc.peak_torque, jnp.max(jnp.abs(s.u[1:]))),
        final_position_error=position_error,
        final_yaw_error=yaw_error,
        previous_u=s.u,
        n_samples=acc.n_samples + 1.0,
        n_saturated=acc.n_saturated + s.saturated.astype(acc.n_saturated.dtype),
    )


METRIC_UNITS = {
    "final_position_error": "m",
    "final_yaw_error": "rad",
    "position_rms_window": "m",
    "yaw_rms_window": "rad",
    "iae_position": "m s",
    "ise_position": "m^2 s",
    "settling_time_position": "s",
    "settling_time_yaw": "s",
    "estimation_rms_position": "m",
    "estimation_rms_attitude": "rad",
    "estimation_rms_velocity": "mixed (m/s, rad/s)",
    "peak_tilt": "rad",
    "peak_thrust": "N",
    "min_thrust": "N",
    "peak_torque": "N m",
    "control_effort": "N^2 s (thrust about hover) + (N m)^2 s",
    "chattering": "N m/s (torque total variation per second, final window)",
    "saturation_fraction": "1 (share of the samples, up to any divergence, with a rotor at a limit)",
}
"""Metrics, NaN for a diverged trajectory, except those of :data:`FINITE_METRICS`."""

FINITE_METRICS = ("saturation_fraction",)
"""Metrics of :data:`METRIC_UNITS` measured up to the divergence, so finite for every trajectory
(a run that saturates and then diverges is what they are for)."""


SURVIVAL_METRICS = {
    "survival_time": "s",
    "ise_position_survived": "m^2 s",
}
"""Finite for every trajectory, diverged or not, and stored by every sweep.

``survival_time`` is the time of divergence (``t_final`` when none) and
``ise_position_survived`` the integral of the squared position error up to it.
"""

COST_TERMS = {
    "ise_position": "m^2 s",
    "ise_yaw": "rad^2 s",
    "control_effort": "N^2 s (thrust about hover) + (N m)^2 s",
    "chattering": "N m/s (torque total variation per second, final window)",
    "ise_estimation": "m^2 s (position estimation error)",
}
"""Terms of a tuning cost (:mod:`quadjax.tuning`), accumulated up to the divergence time (or
``t_final``): ``finalize`` returns each as ``NAME_survived``, finite for every trajectory.
Sweeps store only the :data:`SURVIVAL_METRICS` among them."""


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
    each of the :data:`COST_TERMS` as ``NAME_survived``.

    ``saturation_fraction`` is the share of the sensor samples, up to any divergence, at which
    the command put some rotor at a speed limit (0 with ideal actuators)."""
    n = jnp.maximum(acc.n_window, 1.0)
    window_duration = jnp.maximum(t_final - settings.transient, period)

    def settling(last_outside):
        # The error is inside the band from the sample after the last excursion on.
        return jnp.where(last_outside > 0, jnp.minimum(last_outside + period, t_final), 0.0)

    values = {
        "final_position_error": acc.final_position_error,
        "final_yaw_error": acc.final_yaw_error,
        "position_rms_window": jnp.sqrt(acc.sum_sq_position_window / n),
        "yaw_rms_window": jnp.sqrt(acc.sum_sq_yaw_window / n),
        "iae_position": acc.iae_position,
        "ise_position": acc.ise_position,
        "settling_time_position": settling(acc.last_outside_position),
        "settling_time_yaw": settling(acc.last_outside_yaw),
        "estimation_rms_position": jnp.sqrt(acc.sum_sq_est_position / n),
        "estimation_rms_attitude": jnp.sqrt(acc.sum_sq_est_attitude / n),
        "estimation_rms_velocity": jnp.sqrt(acc.sum_sq_est_velocity / n),
        "peak_tilt": acc.peak_tilt,
        "peak_thrust": acc.peak_thrust,
        "min_thrust": acc.min_thrust,
        "peak_torque": acc.peak_torque,
        "control_effort": acc.effort,
        "chattering": acc.chattering / window_duration,
        "saturation_fraction": acc.n_saturated / jnp.maximum(acc.n_samples, 1.0),
    }
    survived = {
        "ise_position": acc.ise_position,
        "ise_yaw": acc.ise_yaw,
        "control_effort": acc.effort,
        "chattering": acc.chattering / window_duration,
        "ise_estimation": acc.ise_estimation,
    }
    values = {
        k: v if k in FINITE_METRICS else jnp.where(diverged, jnp.nan, v) for k, v in values.items()
    }
    values["survival_time"] = jnp.where(diverged, divergence_time, t_final)
    values.update({f"{name}_survived": survived[name] for name in COST_TERMS})
    return values
