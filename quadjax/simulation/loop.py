r"""The observer-based closed loop (paper section 5, eq. 25) as one compiled solve.

Time is cut at the sensor samples $t_k = k/f_s$. Over each sample period the measurement noise
$n_k$ is held, and the plant, the observer with its Riccati gain and the controller's dynamic
extension are integrated together with fixed steps ``dt`` that divide the period (the whole
batch at once, by :func:`quadjax.simulation.solvers.fixed_step_solve`), or adaptively within the
period (diffrax's ``diffeqsolve``, each trajectory choosing its steps). The noise never changes
inside a solver step, so results do not depend on the step. At each sample the loop records what
it needs (metrics, optionally the trajectory) and checks for divergence: a diverged trajectory is
frozen at its last good state, flagged with its reason and time, and never produces a NaN that
reaches another trajectory.

Everything numeric (gains, parameters, initial conditions, noise key) is a traced argument;
only the :class:`~quadjax.simulation.spec.SimSpec` is static, so a study compiles once. The
loop never names a design: it calls the instances the spec holds.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..model.controller import sliding_mode_control, tracking_errors
from ..model.linalg import rows
from ..model.plant import Disturbance, measured_output, plant_vector_field
from ..model.reference import reference_derivatives
from ..model.wind import gust_sequence
from ..settings import DRAW_DTYPE
from . import metrics as metrics_lib
from .adjoint import PeriodParts, floats_as
from .divergence import divergence_reason, thrust_floor
from .solvers import fixed_step_solve, stage_loop_solve
from .spec import ClosedLoopParams, ClosedLoopState, FieldArgs, PeriodInputs, SimSpec


def initial_state(
    params: ClosedLoopParams, spec: SimSpec, with_observer: bool = True
) -> ClosedLoopState:
    """$X(0)$, the observer's initial state for $\\hat X_0$ (for the paper's:
    $\\hat{\\mathcal Z}(0) = \\Phi(\\hat X_0)$, $P(0) = S_0^{-1} I$),
    $(u_1, \\dot u_1)(0) = (m g, 0)$ (the model's hover), the sliding law's own states for
    the tracking errors the controller sees at t = 0, and the rotor speeds of lagged actuators
    (those the model's hover thrust commands). Without ``with_observer`` (a state-feedback
    twin) the state carries no observer."""
    model = params.model
    observer = (
        spec.observer.initial_state(params.X_hat0, params.observer) if with_observer else None
    )
    state = ClosedLoopState(
        X=params.X0,
        observer=observer,
        thrust=jnp.stack([model.m * model.g, jnp.zeros_like(model.m)]),
        rotors=spec.actuators.initial_rotor_speeds(params.plant, model),
    )
    if not spec.controller.has_internal_state:
        return state
    xi_ref, psi_ref = reference_derivatives(0.0, params.reference, spec.reference)
    X, att = spec.feedback.controller_input(state, spec.observer)
    u1, u1_dot = rows(state.thrust)
    errors = tracking_errors(X, att, u1, u1_dot, xi_ref, psi_ref, model)
    return ClosedLoopState(
        X=state.X,
        observer=state.observer,
        thrust=state.thrust,
        controller=spec.controller.initial_internal_state(*errors, params.controller),
        rotors=state.rotors,
    )


def control(t, state: ClosedLoopState, params: ClosedLoopParams, spec: SimSpec, y=None):
    """Reference at t and the controller's output for the current state and measurement ``y``
    (None: the integral surfaces integrate the error of the state the controller acts on)."""
    xi_ref, psi_ref = reference_derivatives(t, params.reference, spec.reference)
    output_error = None
    if y is not None and spec.controller.has_internal_state:
        tracked = rows(spec.feedback.tracked_output(state, y))
        output_error = jnp.stack(
            [*(a - b for a, b in zip(tracked[:3], rows(xi_ref[0]))), tracked[3] - psi_ref[0]]
        )
    # Divisions by u1 are kept finite; a thrust under the floor is flagged at the next sample.
    u1, u1_dot = rows(state.thrust)
    thrust = jnp.stack([jnp.maximum(u1, thrust_floor(params)), u1_dot])
    out = sliding_mode_control(
        *spec.feedback.controller_input(state, spec.observer),
        thrust,
        xi_ref,
        psi_ref,
        params.controller,
        params.model,
        spec.controller,
        state.controller,
        output_error,
    )
    return out, xi_ref, psi_ref


def closed_loop_vector_field(t, state: ClosedLoopState, args: FieldArgs, spec: SimSpec):
    r"""The augmented system of eq. (25) plus the dynamic extension (9), with a held measurement.

    ``args`` (:class:`~quadjax.simulation.spec.FieldArgs`) holds the parameters, the held
    measurement, the period's noise and the gust velocity held over the period
    (:mod:`quadjax.model.wind`; None where the aerodynamics feel no wind); the observer sees
    $Y(t) + n_k$ (or the held $Y(t_k) + n_k$ with ``sample_and_hold``). The observer and the
    controller use the commanded $u$; the vehicle receives what ``spec.actuators`` delivers of
    it, and the aerodynamic force of ``spec.aerodynamics`` (in the gust). A state without an
    observer (a state-feedback twin) integrates none.
    """
    params = args.params
    X = rows(state.X)
    y = args.held_output if spec.sample_and_hold else measured_output(X) + args.noise
    out, _, _ = control(t, state, params, spec, y)
    actuators, plant = spec.actuators, params.plant
    delivered = actuators.delivered_inputs(out.u, state.rotors, plant, params.model)
    drag = spec.aerodynamics.drag_coefficient(plant)
    return ClosedLoopState(
        X=plant_vector_field(X, delivered, plant, params.disturbance, drag, args.gust),
        observer=None
        if state.observer is None
        else spec.observer.vector_field(state.observer, out.u, y, params.observer, params.model),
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


def period_field(t0, spec: SimSpec):
    """The closed loop's vector field over the sample period from ``t0``, in the period's own
    time tau, ``field(tau, state, args)`` with ``args`` a
    :class:`~quadjax.simulation.spec.FieldArgs`."""

    def field(tau, y, args):
        return closed_loop_vector_field(t0 + tau, y, args, spec)

    return field


def integrate_period(state, inputs: PeriodInputs, params, held_output, spec: SimSpec,
                     stage_loop: bool = False):  # fmt: skip
    """Integrate a batch (in the last axis) over one sample period; returns (state, solver_ok).

    The period is integrated in its own time tau = t - t_k in [0, period], so that the step grid
    is the same exact ``substeps`` steps in every period. ``stage_loop``: fixed steps of a chain
    tableau run their stages in a loop (the adjoint chooses it).
    """
    solver = spec.solver
    field = period_field(inputs.k * spec.period, spec)
    args = FieldArgs(params, held_output, inputs.noise, inputs.gust)
    if spec.rtol is None:
        # Fixed steps: one solve of the whole batch, the model's functions taking the batch as
        # their trailing axis (see the package docstring); that convention broadcasts a batch
        # of scalars against a batch of vectors, whatever the caller's rank-promotion setting.
        with jax.numpy_rank_promotion("allow"):
            if stage_loop and solver.tableau.chain:
                final = stage_loop_solve(
                    solver.tableau, field, state, args, spec.period, spec.substeps
                )
            else:
                final = fixed_step_solve(
                    solver.fixed_step_solver(), field, state, args, spec.period, spec.substeps
                )
        return final, jnp.ones(held_output.shape[-1:], bool)
    if solver.adaptive is None:
        raise ValueError(f"{type(solver).__name__} has no error estimate for adaptive steps")

    def solve_one(y0, args_one):  # each trajectory chooses its own steps
        solution = diffrax.diffeqsolve(
            diffrax.ODETerm(field),
            solver.adaptive(),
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


class SimulationResult(eqx.Module):
    metrics: dict[str, Array]  # metrics, survival metrics and divergence flags, per trajectory
    # state at t_final (the last good state if diverged); Twins of the two with the twin
    final_state: ClosedLoopState | Twins
    trajectory: dict[str, Array] | None  # per-sample records when spec.save_trajectory


class Twins(NamedTuple):
    """A value of the output-feedback loop and the same of its state-feedback twin."""

    output: Any
    twin: Any


class LoopCarry(eqx.Module):
    """What the loop over sensor samples carries for one trajectory."""

    state: ClosedLoopState  # integrated state (frozen at its last value once diverged)
    alive: Bool[Array, ""]  # not diverged yet
    reason: Int[Array, ""]  # index into DIVERGENCE_REASONS (0 while alive)
    divergence_time: Float[Array, ""]  # NaN while alive
    solver_ok: Bool[Array, ""]  # the last period's solve succeeded
    metrics: metrics_lib.MetricAccumulator


class TwinCarry(eqx.Module):
    """The carry of a trajectory and its state-feedback twin, side by side."""

    output: LoopCarry
    twin: LoopCarry
    recovery: Float[Array, "2"]  # metrics_lib.recovery_update's peaks


def sample_step(carry: LoopCarry, t, noise_k, params: ClosedLoopParams, state0, spec: SimSpec):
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
    # a twin without an observer measures no estimation error
    X_hat = (
        safe_state.X if state.observer is None else spec.observer.estimate(safe_state.observer)[0]
    )
    saturated = spec.actuators.saturated(out.u, params.plant, params.model)
    sample = metrics_lib.Sample(
        t=t, X=safe_state.X, X_hat=X_hat, u=out.u,
        xi_ref=xi_ref[0], psi_ref=psi_ref[0], hover_thrust=params.model.m * params.model.g,
        saturated=saturated,
        saturation_excess=spec.actuators.saturation_excess(out.u, params.plant, params.model),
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
                "u_delivered": spec.actuators.delivered_inputs(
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

    The normals are drawn in :data:`~quadjax.settings.DRAW_DTYPE` and then converted, so that
    32- and 64-bit runs see the same noise samples.
    """
    normals = jax.random.normal(key, (n_samples, 4), DRAW_DTYPE).astype(dtype)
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

    - ``params``: a :class:`~quadjax.simulation.spec.ClosedLoopParams` whose every leaf has a
      leading batch axis (:meth:`quadjax.Scenario.params` gives one trajectory's; stack or
      broadcast them).
    - ``keys``: one noise key per trajectory (``jax.random.split``), shape ``(batch,)``.
    - ``spec``: the static :class:`~quadjax.simulation.spec.SimSpec` (hashable; jit with it
      static).

    **Returns:**

    A :class:`SimulationResult` whose ``metrics`` maps each metric name, ``diverged``,
    ``divergence_reason`` (an index into ``DIVERGENCE_REASONS``) and ``divergence_time`` to a
    ``(batch,)`` array; ``trajectory`` holds ``(batch, sample, ...)`` records when
    ``spec.save_trajectory``. With ``spec.state_feedback_twin`` each trajectory runs beside its
    state-feedback twin (:meth:`~quadjax.simulation.spec.SimSpec.twin_spec`, no observer): the
    metrics add the twin's (``twin_*``) and the pair's
    (:data:`~quadjax.simulation.metrics.PAIR_METRICS`), ``final_state`` is the
    :class:`Twins` of the two, and the records add the twin's true state ``X_twin``.

    Pure. Each trajectory's result depends only on its own parameters and key, and is
    bit-reproducible for a given batch size. Across batch sizes it agrees to rounding: XLA
    compiles vector loops whose fused multiply-adds depend on the batch shape and on a
    trajectory's place in it.

    The solve runs in ``spec.precision`` (``params``' floating leaves are cast to it); at 32
    bits the metrics are float32.
    """
    dtype = params.X0.dtype if spec.precision == 64 else spec.dtype
    params = floats_as(params, dtype)
    period = spec.period
    noise = jax.vmap(lambda key, std: sensor_noise(key, std, spec.n_samples, dtype))(
        keys, params.output_noise_std
    )
    gust = None
    if spec.aerodynamics.feels_wind:
        gust = jax.vmap(lambda key, d: trajectory_gust(key, d, spec, dtype))(
            keys, params.disturbance
        )
        gust = jnp.moveaxis(gust, 0, -1)  # (sample, component, batch)
    params = jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, -1), params)
    noise = jnp.moveaxis(noise, 0, -1)  # (sample, output, batch)

    def batch_first(tree):
        return jax.tree.map(lambda leaf: jnp.moveaxis(leaf, -1, 0), tree)

    twin = spec.twin_spec() if spec.state_feedback_twin else None
    state0 = lanes(lambda p: initial_state(p, spec))(params)
    if twin is not None:
        state0 = Twins(state0, lanes(lambda p: initial_state(p, twin, with_observer=False))(params))

    def initial_carry(state0_one):
        return LoopCarry(
            state=state0_one,
            alive=jnp.asarray(True),
            reason=jnp.asarray(0),
            divergence_time=jnp.asarray(jnp.nan, dtype),
            solver_ok=jnp.asarray(True),
            metrics=metrics_lib.init(dtype),
        )

    def at_sample(carry, t, noise_k, params, state0, member_spec):
        return lanes(lambda c, n, p, s0: sample_step(c, t, n, p, s0, member_spec))(
            carry, noise_k, params, state0
        )

    def begin_period(carry, inputs: PeriodInputs, params, state0):
        t = inputs.k * period
        if twin is None:
            carry, safe_state, held_output, record = at_sample(
                carry, t, inputs.noise, params, state0, spec
            )
        else:
            output, safe, held, record = at_sample(
                carry.output, t, inputs.noise, params, state0.output, spec
            )
            twin_carry, twin_safe, twin_held, twin_record = at_sample(
                carry.twin, t, inputs.noise, params, state0.twin, twin
            )
            recovery = lanes(metrics_lib.recovery_update)(
                carry.recovery, safe.X, twin_safe.X, output.alive & twin_carry.alive
            )
            carry = TwinCarry(output, twin_carry, recovery)
            safe_state, held_output = Twins(safe, twin_safe), Twins(held, twin_held)
            if spec.save_trajectory:
                record["X_twin"] = twin_record["X"]
        if spec.save_trajectory and inputs.gust is not None:
            record["gust"] = inputs.gust
        return carry, safe_state, held_output, record

    def end_one(carry, next_state, ok):
        state = jax.tree.map(lambda a, b: jnp.where(carry.alive, a, b), next_state, carry.state)
        return eqx.tree_at(lambda c: (c.state, c.solver_ok), carry, (state, ok))

    def end_period(carry, next_state, ok):
        if twin is None:
            return end_one(carry, next_state, ok)
        return TwinCarry(
            end_one(carry.output, next_state.output, ok.output),
            end_one(carry.twin, next_state.twin, ok.twin),
            carry.recovery,
        )

    def integrate(safe_state, inputs, params, held_output, stage_loop):
        if twin is None:
            return integrate_period(safe_state, inputs, params, held_output, spec, stage_loop)
        output = integrate_period(
            safe_state.output, inputs, params, held_output.output, spec, stage_loop
        )
        other = integrate_period(
            safe_state.twin, inputs, params, held_output.twin, twin, stage_loop
        )
        return Twins(output[0], other[0]), Twins(output[1], other[1])

    period_step = spec.adjoint.period_step(
        PeriodParts(begin_period, integrate, end_period, lambda t0: period_field(t0, spec)), spec
    )

    def scan_step(carry, inputs):
        return period_step(carry, inputs, params, state0)

    if twin is None:
        carry = lanes(initial_carry)(state0)
    else:
        carry = TwinCarry(
            lanes(initial_carry)(state0.output),
            lanes(initial_carry)(state0.twin),
            lanes(lambda _: metrics_lib.recovery_init(dtype))(params.noise_std),
        )
    last = spec.n_samples - 1
    steps = jnp.arange(last, dtype=dtype)
    gust_steps = None if gust is None else gust[:last]
    carry, records = jax.lax.scan(scan_step, carry, PeriodInputs(steps, noise[:last], gust_steps))
    last_inputs = PeriodInputs(
        jnp.asarray(last, dtype), noise[last], None if gust is None else gust[last]
    )
    carry, _, _, last_record = begin_period(carry, last_inputs, params, state0)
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

    if twin is None:
        values = lanes(outcome)(carry, params)
        return SimulationResult(batch_first(values), batch_first(carry.state), records)

    def twin_outcome(c: TwinCarry, p: ClosedLoopParams):
        values, twin_values = outcome(c.output, p), outcome(c.twin, p)
        names = (*metrics_lib.TWIN_METRICS, *metrics_lib.TWIN_FLAGS)
        values.update({metrics_lib.TWIN_PREFIX + n: twin_values[n] for n in names})
        either = values["diverged"] | twin_values["diverged"]
        values.update(metrics_lib.pair_values(values, twin_values, c.recovery, either))
        return values

    values = lanes(twin_outcome)(carry, params)
    final = Twins(batch_first(carry.output.state), batch_first(carry.twin.state))
    return SimulationResult(batch_first(values), final, records)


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
