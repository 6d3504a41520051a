"""What one closed-loop solve takes: its static settings, its numeric inputs, its state.

- :class:`SimSpec`: everything that shapes the compiled program, the discrete choices as
  instances (diffrax's way: ``solver=RK4()``), the horizon, step and sensor rate as numbers;
- :class:`ClosedLoopParams`: every numeric input (a PyTree: vmap and grad over it);
- :class:`ClosedLoopState`: the integrated state (plant, observer, dynamic extension, ...);
- :class:`FieldArgs` and :class:`PeriodInputs`: the vector field's arguments and the loop's
  inputs of one sample period, as named tuples.

A scenario builds the first two (:meth:`quadjax.Scenario.spec`, :meth:`quadjax.Scenario.params`);
the one table from a scenario's names to these classes is :data:`quadjax.config.choices.CHOICES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, PyTree

from ..model.controller import AbstractController, ControllerGains
from ..model.observer import AbstractObserver, ObserverGains
from ..model.plant import AbstractActuators, AbstractAerodynamics, Disturbance, QuadrotorParams
from ..model.reference import AbstractReference, ReferenceParams
from ..settings import setting
from . import metrics as metrics_lib
from .adjoint import AbstractAdjoint, RecomputePeriods
from .feedback import AbstractFeedback
from .solvers import AbstractMethod


@dataclass(frozen=True)
class SimSpec:
    """Static settings of a simulation: changing any of them recompiles.

    Built by :meth:`quadjax.Scenario.spec`. The numbers are declared here with their scenario
    keys, defaults and meanings; the choices are instances, built from their scenario names
    (``observer.kind: riccati``) by the table :data:`quadjax.config.choices.CHOICES`:

    ```python
    SimSpec(..., solver=RK4(), observer=RiccatiObserver(),
            controller=DynamicSlidingMode(switching=Tanh()), feedback=OutputFeedback(),
            reference=SetPoint(), actuators=IdealActuators(), aerodynamics=NoAerodynamics())
    ```

    An instance holds a choice only: every number a study sweeps or a tuner moves (gains,
    ``k0``, the rotor limits, ...) is a traced leaf of :class:`ClosedLoopParams`.
    """

    t_final: float = setting(15.0, "horizon (s)", section="sim", gt=0)
    dt: float = setting(0.0025, "step, must divide the sensor period (s)", section="sim", gt=0)
    rate_hz: float = setting(100.0, "sensor sample rate (Hz)", section="sensor", gt=0)
    rtol: float | None = setting(
        None, "relative tolerance, with atol: adaptive steps in each sensor period", section="sim",
        yaml_type=float | None, gt=0,
    )  # fmt: skip
    atol: float | None = setting(
        None, "absolute tolerance, with rtol", section="sim", yaml_type=float | None, gt=0
    )
    sample_and_hold: bool = setting(
        False, "true: the observer sees Y(t_k) + n_k held; false: Y(t) + n_k",
        section="sensor", yaml_type=bool,
    )  # fmt: skip
    precision: int = setting(
        64, "floating-point bits of the solve, 64 or 32 (the random draws are the same in "
        "both); 64 runs in 32 where 64-bit floats are off (QUADJAX_X64=0)",
        section="sim", yaml_type=Literal[64, 32],
    )  # fmt: skip
    state_feedback_twin: bool = setting(
        False, "true: beside each trajectory, its state-feedback twin (the same plant, draws and "
        "gusts, the controller fed the true states) in the same solve, and the metrics of the "
        "pair (recovery errors, cost ratio, twin_*)", section="controller", yaml_type=bool,
    )  # fmt: skip
    solver: AbstractMethod
    observer: AbstractObserver
    controller: AbstractController  # with its switching law
    feedback: AbstractFeedback
    reference: AbstractReference
    actuators: AbstractActuators
    aerodynamics: AbstractAerodynamics
    # how reverse mode differentiates the loop (not a scenario key; the tuning chooses it)
    adjoint: AbstractAdjoint = RecomputePeriods()
    save_trajectory: bool = False  # keep one record per sensor sample (not a scenario key)

    def twin_spec(self) -> SimSpec:
        """The settings of the state-feedback twin: these, with the controller fed the true
        states."""
        from dataclasses import replace

        from .feedback import StateFeedback

        return replace(self, feedback=StateFeedback(), state_feedback_twin=False)

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def dtype(self):
        """The floating dtype of the solve: float32 at 32 bits, else JAX's default float."""
        return jnp.dtype(jnp.float32) if self.precision == 32 else jnp.dtype(float)

    @property
    def n_samples(self) -> int:
        return int(round(self.t_final * self.rate_hz)) + 1

    @property
    def substeps(self) -> int:
        return int(round(self.period / self.dt))


class ClosedLoopParams(eqx.Module):
    """Every numeric input of one closed-loop simulation (a PyTree: vmap and grad over it).

    Built by :meth:`quadjax.Scenario.params`.
    """

    plant: QuadrotorParams  # the true vehicle
    model: QuadrotorParams  # what the observer and controller believe
    disturbance: Disturbance  # acts on the true vehicle only
    observer: ObserverGains
    controller: ControllerGains
    reference: ReferenceParams
    noise_std: Float[Array, ""] = setting(
        0.2, "std of the Gaussian noise on x, y, z (m) and psi (rad), held between samples",
        section="sensor", ge=0,
    )  # fmt: skip
    attitude_noise_std: Float[Array, ""] = setting(
        None, "std of the noise on the measured attitude psi (rad); null: noise_std",
        section="sensor", yaml_type=float | None, ge=0,
    )  # fmt: skip
    X0: Float[Array, "12"] = setting(
        [0.0] * 12, "true initial state, order x y z vx vy vz phi theta psi phi_dot theta_dot psi_dot",
        section="initial", yaml_type=list[float], min_length=12, max_length=12,
    )  # fmt: skip
    X_hat0: Float[Array, "12"] = setting(
        [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.4, 0.2, 0.2, 0.5], "initial estimate",
        section="initial", yaml_type=list[float], min_length=12, max_length=12,
    )  # fmt: skip
    metrics: metrics_lib.MetricSettings

    @property
    def output_noise_std(self) -> Float[Array, "4"]:
        """The noise std of each measured output (x, y, z, psi)."""
        return jnp.stack([self.noise_std] * 3 + [self.attitude_noise_std], axis=-1)


class ClosedLoopState(eqx.Module):
    X: Float[Array, "12"]  # true plant state
    observer: PyTree  # the observer's own state: an ObserverState for riccati and high_gain
    thrust: Float[Array, "2"]  # dynamic extension (u1, u1_dot), eq. (9)
    controller: Float[Array, "4"] | None = None  # the sliding law's own states, if it has any
    rotors: Float[Array, "4"] | None = None  # rotor speeds (rad/s), with lagged actuators


class FieldArgs(NamedTuple):
    """The arguments of the closed loop's vector field over one sample period."""

    params: ClosedLoopParams
    held_output: Float[Array, "4"]  # Y(t_k) + n_k, the measurement held over the period
    noise: Float[Array, "4"]  # n_k
    gust: Float[Array, "3"] | None  # the Dryden gust velocity held over the period, if felt


class PeriodInputs(NamedTuple):
    """What the loop over sample periods scans over (one row per period)."""

    k: Float[Array, ""]  # the period's index, as a float: its sample is at t = k / rate_hz
    noise: Float[Array, "4"]  # n_k
    gust: Float[Array, "3"] | None  # the gust velocity at t_k (None without gusts)
