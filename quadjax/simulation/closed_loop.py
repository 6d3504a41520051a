r"""The observer-based closed loop (paper section 5, eq. 25) as one compiled solve.

Time is cut at the sensor samples $t_k = k/f_s$. Over each sample period the measurement noise
$n_k$ is held, and the plant, the observer with its Riccati gain and the controller's dynamic
extension are integrated together with fixed steps ``dt`` that divide the period (the whole
batch at once, by :func:`quadjax.simulation.solvers.fixed_step_solve`), or adaptively within the period
(diffrax's ``diffeqsolve``, each trajectory choosing its steps). The noise never changes inside
a solver step, so results do not depend on the step. At each sample the loop records what it needs (metrics, optionally the
trajectory) and checks for divergence: a diverged trajectory is frozen at its last good state,
flagged with its reason and time, and never produces a NaN that reaches another trajectory.

Everything numeric (gains, parameters, initial conditions, noise key) is a traced argument;
only the discrete choices in :class:`SimSpec` are static, so a study compiles once.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar, Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray, PyTree

from ..model.controller import (
    CONTROLLERS,
    SWITCHING_LAWS,
    AbstractController,
    ControllerGains,
    sliding_mode_control,
    tracking_errors,
)
from ..model.linalg import rows
from ..model.observer import OBSERVERS, AbstractObserver, ObserverGains
from ..model.plant import (
    ACTUATORS,
    AERODYNAMICS,
    OUTPUT_INDICES,
    AbstractActuators,
    AbstractAerodynamics,
    Disturbance,
    QuadrotorParams,
    attitude_of,
    plant_vector_field,
)
from ..model.reference import REFERENCES, ReferenceParams, reference_derivatives
from ..model.wind import gust_sequence
from ..settings import Choice, setting
from . import metrics as metrics_lib
from .divergence import divergence_reason, thrust_floor
from .solvers import (
    SOLVERS,
    fixed_step_solve,
    solve_keeping_stage_inputs,
    stage_loop_solve,
    stage_pullback,
)

FEEDBACKS: dict[str, type] = {}  # name -> class, filled by subclassing


class AbstractFeedback(Choice, eqx.Module):
    """What the controller acts on; ``controller.feedback`` names it.

    A subclass with a ``name`` is registered in :data:`FEEDBACKS`.
    """

    uses_estimate: ClassVar[bool]  # whether the observer's domain matters for divergence

    registry = FEEDBACKS

    @abc.abstractmethod
    def controller_input(self, state: ClosedLoopState, observer: AbstractObserver):
        """The state the controller acts on, with the sines and cosines of its attitude."""

    @abc.abstractmethod
    def tracked_output(self, state: ClosedLoopState, y):
        """The outputs (x, y, z, psi) whose error an integral surface integrates."""


class OutputFeedback(AbstractFeedback):
    """The paper's output feedback: the controller acts on the observer's estimate."""

    name = "output"
    uses_estimate = True

    def controller_input(self, state, observer):
        return observer.estimate(state.observer)

    def tracked_output(self, state, y):
        return y


class StateFeedback(AbstractFeedback):
    """The controller acts on the true state (a reference for the separation principle)."""

    name = "state"
    uses_estimate = False

    def controller_input(self, state, observer):
        return state.X, attitude_of(state.X)

    def tracked_output(self, state, y):
        return measured_output(state.X)


def _choice(registry: dict) -> type:
    return Literal[tuple(registry)]  # type: ignore[valid-type]


@dataclass(frozen=True)
class SimSpec:
    """Static settings of a simulation: changing any of them recompiles.

    Built by :meth:`quadjax.Scenario.spec`; each field's scenario key, default and meaning are
    declared here. Discrete choices are names in their registries (:data:`SOLVERS`,
    :data:`~quadjax.model.controller.SWITCHING_LAWS`, :data:`FEEDBACKS`,
    :data:`~quadjax.model.reference.REFERENCES`, :data:`~quadjax.model.observer.OBSERVERS`,
    :data:`~quadjax.model.controller.CONTROLLERS`, :data:`~quadjax.model.plant.ACTUATORS`,
    :data:`~quadjax.model.plant.AERODYNAMICS`).
    """

    t_final: float = setting(10.0, "horizon (s)", section="sim", gt=0)
    # RK4 at 2.5 ms: final-position error under 1e-3 m (results/benchmark/benchmark.md)
    dt: float = setting(0.0025, "step, must divide the sensor period (s)", section="sim", gt=0)
    rate_hz: float = setting(100.0, "sensor sample rate (Hz)", section="sensor", gt=0)
    solver: str = setting("rk4", "Runge-Kutta method", section="sim", yaml_type=_choice(SOLVERS))
    rtol: float | None = setting(
        None, "relative tolerance, with atol: adaptive steps in each sensor period", section="sim",
        yaml_type=float | None, gt=0,
    )  # fmt: skip
    atol: float | None = setting(
        None, "absolute tolerance, with rtol", section="sim", yaml_type=float | None, gt=0
    )
    switching: str = setting(
        "tanh", "switching law sw(sigma)", section="controller", yaml_type=_choice(SWITCHING_LAWS)
    )
    controller: str = setting(
        "smc", "sliding-mode law (smc: the paper's dynamic SMC)",
        section="controller", key="kind", yaml_type=_choice(CONTROLLERS),
    )  # fmt: skip
    feedback: str = setting(
        "output", "output: the controller uses the estimates (the paper); state: true states",
        section="controller", yaml_type=_choice(FEEDBACKS),
    )  # fmt: skip
    reference: str = setting(
        "setpoint", "desired trajectory", section="reference", key="kind",
        yaml_type=_choice(REFERENCES),
    )  # fmt: skip
    observer: str = setting(
        "riccati", "state observer", section="observer", key="kind", yaml_type=_choice(OBSERVERS)
    )
    actuators: str = setting(
        "ideal", "actuator model (ideal: the paper's, u delivered at once and unlimited; "
        "limited: rotor speed limits; lagged: limits and first-order motors)",
        section="plant", yaml_type=_choice(ACTUATORS),
    )  # fmt: skip
    aerodynamics: str = setting(
        "none", "aerodynamic force (none: the paper's; linear: drag -plant.drag * velocity)",
        section="plant", yaml_type=_choice(AERODYNAMICS),
    )  # fmt: skip
    sample_and_hold: bool = setting(
        False, "true: the observer sees Y(t_k) + n_k held; false: Y(t) + n_k",
        section="sensor", yaml_type=bool,
    )  # fmt: skip
    save_trajectory: bool = False  # keep one record per sensor sample (not a scenario key)
    # fixed steps of a chain tableau (rk4) with the stages in a loop: the tuning's 64-bit
    # reverse-mode gradient (quadjax.simulation.solvers.stage_loop_solve; not a scenario key)
    stage_loop: bool = False
    # reverse mode keeps the input of every stage and transposes the stages from them, where
    # the steps are fixed and the tableau a chain (euler, heun, rk4): the tuning's 32-bit
    # gradient (quadjax.simulation.closed_loop.period_keeping_stage_inputs; not a scenario key)
    keep_stage_inputs: bool = False
    # the floating dtype those stage inputs are kept and transposed in, e.g. "float32" (None:
    # the solve's; not a scenario key)
    adjoint_dtype: str | None = None

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_samples(self) -> int:
        return int(round(self.t_final * self.rate_hz)) + 1

    @property
    def substeps(self) -> int:
        return int(round(self.period / self.dt))

    @property
    def observer_kind(self) -> AbstractObserver:
        return AbstractObserver.named(self.observer)

    @property
    def controller_law(self) -> AbstractController:
        return AbstractController.named(self.controller)

    @property
    def feedback_law(self) -> AbstractFeedback:
        return AbstractFeedback.named(self.feedback)

    @property
    def actuator_model(self) -> AbstractActuators:
        return AbstractActuators.named(self.actuators)

    @property
    def aerodynamic_model(self) -> AbstractAerodynamics:
        return AbstractAerodynamics.named(self.aerodynamics)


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


def initial_state(params: ClosedLoopParams, spec: SimSpec) -> ClosedLoopState:
    """$X(0)$, the observer's initial state for $\\hat X_0$ (for the paper's:
    $\\hat{\\mathcal Z}(0) = \\Phi(\\hat X_0)$, $P(0) = S_0^{-1} I$),
    $(u_1, \\dot u_1)(0) = (m g, 0)$ (the model's hover), the sliding law's own states for
    the tracking errors the controller sees at t = 0, and the rotor speeds of lagged actuators
    (those the model's hover thrust commands)."""
    model = params.model
    state = ClosedLoopState(
        X=params.X0,
        observer=spec.observer_kind.initial_state(params.X_hat0, params.observer),
        thrust=jnp.stack([model.m * model.g, jnp.zeros_like(model.m)]),
        rotors=spec.actuator_model.initial_rotor_speeds(params.plant, model),
    )
    law = spec.controller_law
    if not law.has_internal_state:
        return state
    xi_ref, psi_ref = reference_derivatives(0.0, params.reference, spec.reference)
    X, att = spec.feedback_law.controller_input(state, spec.observer_kind)
    u1, u1_dot = rows(state.thrust)
    errors = tracking_errors(X, att, u1, u1_dot, xi_ref, psi_ref, model)
    return ClosedLoopState(
        X=state.X,
        observer=state.observer,
        thrust=state.thrust,
        controller=law.initial_internal_state(*errors, params.controller),
        rotors=state.rotors,
    )


def control(t, state: ClosedLoopState, params: ClosedLoopParams, spec: SimSpec, y=None):
    """Reference at t and the controller's output for the current state and measurement ``y``
    (None: the integral surfaces integrate the error of the state the controller acts on)."""
    xi_ref, psi_ref = reference_derivatives(t, params.reference, spec.reference)
    output_error = None
    if y is not None and spec.controller_law.has_internal_state:
        tracked = rows(spec.feedback_law.tracked_output(state, y))
        output_error = jnp.stack(
            [*(a - b for a, b in zip(tracked[:3], rows(xi_ref[0]))), tracked[3] - psi_ref[0]]
        )
    # Divisions by u1 are kept finite; a thrust under the floor is flagged at the next sample.
    u1, u1_dot = rows(state.thrust)
    thrust = jnp.stack([jnp.maximum(u1, thrust_floor(params)), u1_dot])
    out = sliding_mode_control(
        *spec.feedback_law.controller_input(state, spec.observer_kind),
        thrust,
        xi_ref,
        psi_ref,
        params.controller,
        params.model,
        spec.switching,
        spec.controller,
        state.controller,
        output_error,
    )
    return out, xi_ref, psi_ref


def measured_output(X) -> Float[Array, "4"]:
    r"""The measured outputs $Y = (x, y, z, \psi)$ of a state, before noise."""
    X = rows(X)
    return jnp.stack([X[i] for i in OUTPUT_INDICES])


def closed_loop_vector_field(t, state: ClosedLoopState, args) -> ClosedLoopState:
    r"""The augmented system of eq. (25) plus the dynamic extension (9), with a held measurement.

    ``args = (params, held_output, noise, spec)``, or with a fifth element, the gust velocity
    held over the period (:mod:`quadjax.model.wind`); the observer sees
    $Y(t) + n_k$ (or the held $Y(t_k) + n_k$ with ``sample_and_hold``). The observer and the
    controller use the commanded $u$; the vehicle receives what ``spec.actuators`` delivers of
    it, and the aerodynamic force of ``spec.aerodynamics`` (in the gust).
    """
    params, held_output, noise, spec = args[:4]
    gust = args[4] if len(args) > 4 else None
    X = rows(state.X)
    y = held_output if spec.sample_and_hold else measured_output(X) + noise
    out, _, _ = control(t, state, params, spec, y)
    actuators, plant = spec.actuator_model, params.plant
    delivered = actuators.delivered_inputs(out.u, state.rotors, plant, params.model)
    drag = spec.aerodynamic_model.drag_coefficient(plant)
    return ClosedLoopState(
        X=plant_vector_field(X, delivered, plant, params.disturbance, drag, gust),
        observer=spec.observer_kind.vector_field(
            state.observer, out.u, y, params.observer, params.model
        ),
        thrust=jnp.stack([rows(state.thrust)[1], out.u1_ddot]),
        controller=out.internal_dot,
        rotors=actuators.rotor_acceleration(out.u, state.rotors, plant, params.model),
    )


def lanes(fn):
    """``fn`` of one trajectory, applied to a batch held in the last axis of every array.

    The whole loop keeps the batch in the last (contiguous) axis, so that each scalar of the
    model is one contiguous vector and XLA's loops over it vectorise. The vector field, where
    the time goes, is called on the batch directly (the model's functions broadcast over
    trailing axes); ``vmap`` there would move the batch to the front of every stacked vector
    and fill the loop with transposes (docs/performance.md).
    """
    return jax.vmap(fn, in_axes=-1, out_axes=-1)


def _period_field(t0, spec: SimSpec):
    """The closed loop's vector field over the sample period from ``t0``, in the period's own
    time tau, with ``args = (params, held_output, noise, gust)``."""

    def field(tau, y, args):
        params, held_output, noise, gust = args
        return closed_loop_vector_field(t0 + tau, y, (params, held_output, noise, spec, gust))

    return field


def _integrate_period(state, t0, params, held_output, noise, gust, spec: SimSpec):
    """Integrate a batch (in the last axis) over one sample period; returns (state, solver_ok).

    The period is integrated in its own time tau = t - t0 in [0, period], so that the step grid
    is the same exact ``substeps`` steps in every period.
    """
    choice = SOLVERS[spec.solver]

    field = _period_field(t0, spec)
    args = (params, held_output, noise, gust)
    if spec.rtol is None:
        # Fixed steps: one solve of the whole batch, the model's functions taking the batch as
        # their trailing axis (see the package docstring); that convention broadcasts a batch
        # of scalars against a batch of vectors, whatever the caller's rank-promotion setting.
        with jax.numpy_rank_promotion("allow"):
            if spec.stage_loop and choice.tableau.chain:
                final = stage_loop_solve(
                    choice.tableau, field, state, args, spec.period, spec.substeps
                )
            else:
                final = fixed_step_solve(
                    choice.fixed_step_solver(), field, state, args, spec.period, spec.substeps
                )
        return final, jnp.ones(held_output.shape[-1:], bool)
    if choice.adaptive is None:
        raise ValueError(f"solver {spec.solver!r} has no error estimate for adaptive steps")

    def solve_one(y0, args_one):  # each trajectory chooses its own steps
        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field),
            choice.adaptive(),
            t0=0.0,
            t1=spec.period,
            dt0=spec.period / spec.substeps,
            y0=y0,
            args=args_one,
            saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.PIDController(rtol=spec.rtol, atol=spec.atol),
            max_steps=4096,
            throw=False,
        )
        final = jax.tree.map(lambda leaf: leaf[-1], solution.ys)
        return final, solution.result == diffrax.RESULTS.successful

    return lanes(solve_one)(state, args)


def _float_as(leaf, dtype):
    """A floating ``leaf`` cast to ``dtype``; any other (integers, booleans, float0 cotangents)
    unchanged."""
    return leaf.astype(dtype) if jnp.issubdtype(leaf.dtype, jnp.floating) else leaf


def _floats_as(tree, dtype):
    """``tree`` with each floating leaf cast to ``dtype``."""
    return jax.tree.map(lambda leaf: _float_as(leaf, dtype), tree)


def _floats_like(tree, like):
    """``tree`` with each floating leaf cast to the dtype of its counterpart in ``like``."""
    return jax.tree.map(lambda leaf, other: _float_as(leaf, other.dtype), tree, like)


def keeps_stage_inputs(spec: SimSpec) -> bool:
    """Whether reverse mode keeps every stage's input (``spec.keep_stage_inputs``, where the
    steps are fixed and the tableau a chain); otherwise it checkpoints each sample period."""
    return (
        spec.keep_stage_inputs
        and spec.rtol is None
        and SOLVERS[spec.solver].tableau.chain
        and not spec.save_trajectory
    )


def period_keeping_stage_inputs(begin, end, spec: SimSpec, dtype):
    """One sample period, ``(carry, inputs, params, state0) -> (carry, None)``, whose reverse
    mode keeps the input of every stage in ``dtype`` and transposes the stages from them.

    ``begin(carry, inputs, params, state0)`` gives ``(carry, safe_state, held_output)`` at the
    period's sample, the period is integrated from ``safe_state`` by
    :func:`~quadjax.simulation.solvers.solve_keeping_stage_inputs`, and
    ``end(carry, next_state)`` gives the carry after it. The forward pass is the solve's, in its
    precision; the reverse pass recomputes ``begin`` from the period's inputs and transposes it,
    ``end`` and the stages (:func:`~quadjax.simulation.solvers.stage_pullback`), all in
    ``dtype``, and returns the cotangents in the inputs' own dtypes. Nothing is recomputed from
    the period's start, at the price of one state per stage in memory. In a reduced ``dtype``
    every stage restarts from its kept input, so rounding does not accumulate along the
    trajectory, only in the cotangents (tests/simulation/test_closed_loop.py measures it).
    """
    tableau = SOLVERS[spec.solver].tableau

    def integrate(safe_state, inputs, params, held_output):
        k, noise_k, gust_k = inputs
        with jax.numpy_rank_promotion("allow"):
            return solve_keeping_stage_inputs(
                tableau, _period_field(k * spec.period, spec), safe_state,
                (params, held_output, noise_k, gust_k), spec.period, spec.substeps,
            )  # fmt: skip

    def forward(carry, inputs, params, state0):
        carry_at_sample, safe_state, held_output = begin(carry, inputs, params, state0)
        next_state, stage_inputs = integrate(safe_state, inputs, params, held_output)
        kept = (carry, inputs, params, state0), _floats_as(stage_inputs, dtype)
        return (end(carry_at_sample, next_state), None), kept

    @jax.custom_vjp
    def period(carry, inputs, params, state0):
        return forward(carry, inputs, params, state0)[0]

    def backward(kept, cotangent):
        args, stage_inputs = kept
        carry, inputs, params, state0 = _floats_as(args, dtype)
        (carry_at_sample, safe_state, held_output), begin_pullback = jax.vjp(
            begin, carry, inputs, params, state0
        )
        # end is linear in next_state: any state stands in for it
        _, end_pullback = jax.vjp(end, carry_at_sample, safe_state)
        ct_carry_at_sample, ct_next_state = end_pullback(_floats_as(cotangent[0], dtype))
        k, noise_k, gust_k = inputs
        with jax.numpy_rank_promotion("allow"):
            ct_safe_state, ct_solve = stage_pullback(
                tableau, _period_field(k * spec.period, spec), stage_inputs,
                (params, held_output, noise_k, gust_k), spec.period, spec.substeps,
                ct_next_state,
            )  # fmt: skip
        ct_params_solve, ct_held_output, ct_noise_solve, ct_gust_solve = ct_solve
        ct_carry, ct_inputs, ct_params, ct_state0 = begin_pullback(
            (ct_carry_at_sample, ct_safe_state, ct_held_output)
        )
        ct_k, ct_noise, ct_gust = ct_inputs
        ct_inputs = (ct_k, *_add_floats((ct_noise, ct_gust), (ct_noise_solve, ct_gust_solve)))
        ct_params = _add_floats(ct_params, ct_params_solve)
        return _floats_like((ct_carry, ct_inputs, ct_params, ct_state0), args)

    period.defvjp(forward, backward)
    return period


def _add_floats(tree, other):
    """``tree + other`` leaf by leaf where floating; ``tree``'s other leaves (float0) as they are."""
    return jax.tree.map(
        lambda a, b: a + b if jnp.issubdtype(a.dtype, jnp.inexact) else a, tree, other
    )


class SimulationResult(eqx.Module):
    metrics: dict[str, Array]  # metrics, survival metrics and divergence flags, per trajectory
    final_state: ClosedLoopState  # state at t_final (the last good state if diverged)
    trajectory: dict[str, Array] | None  # per-sample records when spec.save_trajectory


class LoopCarry(eqx.Module):
    """What the loop over sensor samples carries for one trajectory."""

    state: ClosedLoopState  # integrated state (frozen at its last value once diverged)
    alive: Bool[Array, ""]  # not diverged yet
    reason: Int[Array, ""]  # index into DIVERGENCE_REASONS (0 while alive)
    divergence_time: Float[Array, ""]  # NaN while alive
    solver_ok: Bool[Array, ""]  # the last period's solve succeeded
    metrics: metrics_lib.MetricAccumulator


def _sample_step(carry: LoopCarry, t, noise_k, params: ClosedLoopParams, state0, spec: SimSpec):
    """At t_k for one trajectory: check, measure and record; return the state to integrate from."""
    state = carry.state
    held_output = measured_output(state.X) + noise_k
    new_reason = divergence_reason(state, carry.solver_ok, params, spec)
    just_diverged = carry.alive & (new_reason > 0)
    alive = carry.alive & ~just_diverged
    # A diverged trajectory continues from its initial state, masked out, so that no NaN
    # or inf enters the computation (nor its gradient).
    safe_state = jax.tree.map(lambda a, b: jnp.where(alive, a, b), state, state0)
    out, xi_ref, psi_ref = control(t, safe_state, params, spec)
    X_hat = spec.observer_kind.estimate(safe_state.observer)[0]
    saturated = spec.actuator_model.saturated(out.u, params.plant, params.model)
    sample = metrics_lib.Sample(
        t=t, X=safe_state.X, X_hat=X_hat, u=out.u,
        xi_ref=xi_ref[0], psi_ref=psi_ref[0], hover_thrust=params.model.m * params.model.g,
        saturated=saturated,
    )  # fmt: skip
    new_acc = metrics_lib.update(carry.metrics, sample, params.metrics, spec.period)
    carry = LoopCarry(
        state=state,
        alive=alive,
        reason=jnp.where(just_diverged, new_reason, carry.reason),
        divergence_time=jnp.where(just_diverged, t, carry.divergence_time),
        solver_ok=carry.solver_ok,
        metrics=jax.tree.map(lambda a, b: jnp.where(alive, a, b), new_acc, carry.metrics),
    )
    record = None
    if spec.save_trajectory:
        nan = jnp.asarray(jnp.nan, X_hat.dtype)
        record = jax.tree.map(
            lambda v: jnp.where(alive, v, nan),
            {
                "X": safe_state.X,
                "X_hat": X_hat,
                "u": out.u,
                # what the vehicle receives of u (u itself with ideal actuators)
                "u_delivered": spec.actuator_model.delivered_inputs(
                    out.u, safe_state.rotors, params.plant, params.model
                ),
                "sigma": out.sigma,
                "y_meas": held_output,
                "reference": jnp.concatenate([xi_ref[0], psi_ref[:1]]),
                "observer": safe_state.observer,  # the observer's own state (a PyTree)
            },
        )
    return carry, safe_state, held_output, record


def sensor_noise(key: PRNGKeyArray, std, n_samples: int, dtype) -> Float[Array, "n 4"]:
    """Measurement noise $n_k$ on (x, y, z, psi) at every sample: ``std`` times standard normals
    (``std`` a scalar, or one per output).

    The normals are drawn in 32 bits and then converted, so that 32- and 64-bit runs see the
    same noise samples.
    """
    normals = jax.random.normal(key, (n_samples, 4), jnp.float32).astype(dtype)
    return jnp.asarray(std)[..., None, :] * normals if jnp.ndim(std) else std * normals


GUST_STREAM = 1  # the gusts' key: fold_in(noise key, GUST_STREAM), apart from the sensor noise


def trajectory_gust(key: PRNGKeyArray, disturbance: Disturbance, spec: SimSpec, dtype):
    """The Dryden gust velocity at every sensor sample of the trajectory with noise ``key``."""
    return gust_sequence(
        jax.random.fold_in(key, GUST_STREAM),
        disturbance.gust_intensity,
        disturbance.gust_length_scale,
        disturbance.gust_airspeed,
        spec.period,
        spec.n_samples,
        dtype,
    )


def simulate_batch(params: ClosedLoopParams, keys: PRNGKeyArray, spec: SimSpec) -> SimulationResult:
    """Run a batch of closed-loop trajectories.

    **Arguments:**

    - ``params``: a :class:`ClosedLoopParams` whose every leaf has a leading batch axis
      (:meth:`quadjax.Scenario.params` gives one trajectory's; stack or broadcast them).
    - ``keys``: one noise key per trajectory (``jax.random.split``), shape ``(batch,)``.
    - ``spec``: the static :class:`SimSpec` (hashable; jit with it static).

    **Returns:**

    A :class:`SimulationResult` whose ``metrics`` maps each metric name, ``diverged``,
    ``divergence_reason`` (an index into ``DIVERGENCE_REASONS``) and ``divergence_time`` to a
    ``(batch,)`` array; ``trajectory`` holds ``(batch, sample, ...)`` records when
    ``spec.save_trajectory``.

    Pure. Each trajectory's result depends only on its own parameters and key, and is
    bit-reproducible for a given batch size. Across batch sizes it agrees to rounding: XLA compiles vector loops whose fused multiply-adds depend on the batch
    shape and on a trajectory's place in it.
    """
    dtype = params.X0.dtype
    period = spec.period
    noise = jax.vmap(lambda key, std: sensor_noise(key, std, spec.n_samples, dtype))(
        keys, params.output_noise_std
    )
    gust = None
    if spec.aerodynamic_model.feels_wind:
        gust = jax.vmap(lambda key, d: trajectory_gust(key, d, spec, dtype))(
            keys, params.disturbance
        )
        gust = jnp.moveaxis(gust, 0, -1)  # (sample, component, batch)
    params = jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, -1), params)
    noise = jnp.moveaxis(noise, 0, -1)  # (sample, output, batch)

    def batch_first(tree):
        return jax.tree.map(lambda leaf: jnp.moveaxis(leaf, -1, 0), tree)

    state0 = lanes(lambda p: initial_state(p, spec))(params)

    def initial_carry(state0_one):
        return LoopCarry(
            state=state0_one,
            alive=jnp.asarray(True),
            reason=jnp.asarray(0),
            divergence_time=jnp.asarray(jnp.nan, dtype),
            solver_ok=jnp.asarray(True),
            metrics=metrics_lib.init(dtype),
        )

    def at_sample(carry, t, noise_k, params, state0):
        return lanes(lambda c, n, p, s0: _sample_step(c, t, n, p, s0, spec))(
            carry, noise_k, params, state0
        )

    def begin_period(carry, inputs, params, state0):
        k, noise_k, gust_k = inputs
        return at_sample(carry, k * period, noise_k, params, state0)

    def end_period(carry, next_state, ok):
        state = jax.tree.map(lambda a, b: jnp.where(carry.alive, a, b), next_state, carry.state)
        return eqx.tree_at(lambda c: (c.state, c.solver_ok), carry, (state, ok))

    def interval(carry, inputs, params, state0):
        k, noise_k, gust_k = inputs
        carry, safe_state, held_output, record = begin_period(carry, inputs, params, state0)
        if spec.save_trajectory and gust_k is not None:
            record["gust"] = gust_k
        next_state, ok = _integrate_period(
            safe_state, k * period, params, held_output, noise_k, gust_k, spec
        )
        return end_period(carry, next_state, ok), record

    if keeps_stage_inputs(spec):
        period_step = period_keeping_stage_inputs(
            lambda *args: begin_period(*args)[:3],
            lambda carry, next_state: end_period(carry, next_state, jnp.ones_like(carry.solver_ok)),
            spec,
            jnp.dtype(spec.adjoint_dtype or dtype),
        )
    else:
        # Reverse mode keeps one carry per sample period and recomputes the period's steps, so
        # gradients through a long horizon need little memory (CSE is harmless in a scan).
        period_step = jax.checkpoint(interval, prevent_cse=False)

    def scan_step(carry, inputs):
        return period_step(carry, inputs, params, state0)

    carry = lanes(initial_carry)(state0)
    last = spec.n_samples - 1
    steps = jnp.arange(last, dtype=dtype)
    gust_steps = None if gust is None else gust[:last]
    carry, records = jax.lax.scan(scan_step, carry, (steps, noise[:last], gust_steps))
    carry, _, _, last_record = at_sample(
        carry, jnp.asarray(last, dtype) * period, noise[last], params, state0
    )
    if spec.save_trajectory and gust is not None:
        last_record["gust"] = gust[last]
    if spec.save_trajectory:
        records = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), records, last_record)
        records = batch_first(records)

    def outcome(c: LoopCarry, p: ClosedLoopParams):
        values = metrics_lib.finalize(
            c.metrics, ~c.alive, c.divergence_time, spec.t_final, p.metrics, period
        )
        values["diverged"] = ~c.alive
        values["divergence_reason"] = c.reason
        values["divergence_time"] = jnp.where(c.alive, jnp.nan, c.divergence_time)
        return values

    values = lanes(outcome)(carry, params)
    return SimulationResult(batch_first(values), batch_first(carry.state), records)


def simulate(params: ClosedLoopParams, key: PRNGKeyArray, spec: SimSpec) -> SimulationResult:
    """Run one closed-loop trajectory (a batch of one of :func:`simulate_batch`).

    **Arguments:** ``params`` of one trajectory (no batch axis), its noise ``key``, the static
    ``spec``. **Returns:** a :class:`SimulationResult` of scalars (and ``(sample, ...)`` records).

    Pure; jit with ``spec`` static. For many trajectories call :func:`simulate_batch`, which
    vectorises far better than ``jax.vmap`` of this function.
    """
    batched = simulate_batch(jax.tree.map(lambda leaf: leaf[None], params), key[None], spec)
    return jax.tree.map(lambda leaf: leaf[0], batched)


simulate_jit = jax.jit(simulate, static_argnames="spec")
simulate_batch_jit = jax.jit(simulate_batch, static_argnames="spec")
