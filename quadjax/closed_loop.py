r"""The observer-based closed loop (paper section 5, eq. 25) as one compiled solve.

Time is cut at the sensor samples $t_k = k/f_s$. Over each sample period the measurement noise
$n_k$ is held, and the plant, the observer with its Riccati gain and the controller's dynamic
extension are integrated together with fixed steps ``dt`` that divide the period (the whole
batch at once, by :func:`quadjax.solvers.fixed_step_solve`), or adaptively within the period
(diffrax's ``diffeqsolve``, each trajectory choosing its steps). The noise never changes inside
a solver step, so results do not depend on the step. At each sample the loop records what it needs (metrics, optionally the
trajectory) and checks for divergence: a diverged trajectory is frozen at its last good state,
flagged with its reason and time, and never produces a NaN that reaches another trajectory.

Everything numeric (gains, parameters, initial conditions, noise key) is a traced argument;
only the discrete choices in :class:`SimSpec` are static, so a study compiles once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from . import metrics as metrics_lib
from .controller import ControllerGains, Switching, sliding_mode_control
from .coordinates import attitude_trig, canonical_in_domain, from_canonical, to_canonical
from .observer import ObserverGains, ObserverState, initial_observer_state, observer_vector_field
from .plant import OUTPUT_INDICES, Disturbance, QuadrotorParams, attitude_of, plant_vector_field
from .reference import ReferenceKind, ReferenceParams, reference_derivatives
from .solvers import SOLVERS, fixed_step_solve

Feedback = Literal["output", "state"]


@dataclass(frozen=True)
class SimSpec:
    """Static settings of a simulation: changing any of them recompiles.

    Built from a scenario file by :meth:`quadjax.config.ScenarioConfig.to_spec`, where the
    defaults live.
    """

    t_final: float
    dt: float
    rate_hz: float
    solver: str
    rtol: float | None  # set (with atol) for adaptive steps inside each sample period
    atol: float | None
    switching: Switching
    feedback: Feedback
    reference: ReferenceKind
    sample_and_hold: bool  # True: the sensor holds Y(t_k) + n_k; False: Y(t) + n_k
    save_trajectory: bool

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_samples(self) -> int:
        return int(round(self.t_final * self.rate_hz)) + 1

    @property
    def substeps(self) -> int:
        return int(round(self.period / self.dt))


class Scenario(eqx.Module):
    """Every numeric input of one closed-loop simulation (a PyTree: vmap and grad over it)."""

    plant: QuadrotorParams  # the true vehicle
    model: QuadrotorParams  # what the observer and controller believe
    disturbance: Disturbance  # acts on the true vehicle only
    observer: ObserverGains
    controller: ControllerGains
    reference: ReferenceParams
    noise_std: Float[Array, ""]  # std of the noise on x, y, z (m) and psi (rad)
    X0: Float[Array, "12"]  # true initial state
    X_hat0: Float[Array, "12"]  # initial estimate
    metrics: metrics_lib.MetricSettings


class ClosedLoopState(eqx.Module):
    X: Float[Array, "12"]  # true plant state
    observer: ObserverState
    thrust: Float[Array, "2"]  # dynamic extension (u1, u1_dot), eq. (9)


def initial_state(scenario: Scenario) -> ClosedLoopState:
    """$X(0)$, $\\hat{\\mathcal Z}(0) = \\Phi(\\hat X_0)$, $P(0) = S_0^{-1} I$, $(u_1, \\dot u_1)(0) = (m g, 0)$ (model's hover)."""
    model = scenario.model
    return ClosedLoopState(
        X=scenario.X0,
        observer=initial_observer_state(to_canonical(scenario.X_hat0), scenario.observer),
        thrust=jnp.stack([model.m * model.g, jnp.zeros_like(model.m)]),
    )


def controller_input_state(state: ClosedLoopState, spec: SimSpec):
    """The state the controller acts on, with its attitude's sines and cosines.

    $\\Phi^{-1}(\\hat{\\mathcal Z})$ under output feedback (the trigonometric values then come
    straight from $\\hat{\\mathcal Z}$), or X under state feedback.
    """
    if spec.feedback == "state":
        return state.X, attitude_of(state.X)
    Z_hat = state.observer.Z_hat
    return from_canonical(Z_hat)[0], attitude_trig(Z_hat)


def control(t, state: ClosedLoopState, scenario: Scenario, spec: SimSpec):
    """Reference at t and the controller's output for the current state."""
    xi_ref, psi_ref = reference_derivatives(t, scenario.reference, spec.reference)
    # Divisions by u1 are kept finite; a thrust under thrust_min is flagged at the next sample.
    u1_floor = scenario.metrics.thrust_min
    thrust = state.thrust.at[0].set(jnp.maximum(state.thrust[0], u1_floor))
    out = sliding_mode_control(
        *controller_input_state(state, spec),
        thrust,
        xi_ref,
        psi_ref,
        scenario.controller,
        scenario.model,
        spec.switching,
    )
    return out, xi_ref, psi_ref


def closed_loop_vector_field(t, state: ClosedLoopState, args) -> ClosedLoopState:
    r"""The augmented system of eq. (25) plus the dynamic extension (9), with a held measurement.

    ``args = (scenario, held_output, noise, spec)``; the observer sees
    $Y(t) + n_k$ (or the held $Y(t_k) + n_k$ with ``sample_and_hold``).
    """
    scenario, held_output, noise, spec = args
    out, _, _ = control(t, state, scenario, spec)
    y = held_output if spec.sample_and_hold else state.X[jnp.array(OUTPUT_INDICES)] + noise
    return ClosedLoopState(
        X=plant_vector_field(state.X, out.u, scenario.plant, scenario.disturbance),
        observer=observer_vector_field(state.observer, out.u, y, scenario.observer, scenario.model),
        thrust=jnp.stack([state.thrust[1], out.u1_ddot]),
    )


def lanes(fn):
    """``fn`` of one trajectory, applied to a batch held in the last axis of every array.

    The whole loop keeps the batch in the last (contiguous) axis, so that each scalar of the
    model is one contiguous vector and XLA's loops over it vectorise. The vector field, where
    the time goes, is called on the batch directly (the model's functions broadcast over
    trailing axes); ``vmap`` there would move the batch to the front of every stacked vector
    and fill the loop with transposes (1.5x slower).
    """
    return jax.vmap(fn, in_axes=-1, out_axes=-1)


def _integrate_period(state, t0, scenarios, held_output, noise, spec: SimSpec):
    """Integrate a batch (in the last axis) over one sample period; returns (state, solver_ok).

    The period is integrated in its own time tau = t - t0 in [0, period], so that the step grid
    is the same exact ``substeps`` steps in every period.
    """
    choice = SOLVERS[spec.solver]

    def field(tau, y, args):
        return closed_loop_vector_field(t0 + tau, y, (*args, spec))

    args = (scenarios, held_output, noise)
    if spec.rtol is None:
        # Fixed steps: one solve of the whole batch, the model's functions taking the batch as
        # their trailing axis (see the package docstring); that convention broadcasts a batch
        # of scalars against a batch of vectors, whatever the caller's rank-promotion setting.
        with jax.numpy_rank_promotion("allow"):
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


def _state_is_finite(state: ClosedLoopState):
    leaves = jax.tree.leaves(state)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _state_max_abs(state: ClosedLoopState):
    leaves = jax.tree.leaves(state)
    return jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in leaves]))


def _divergence_reason(state, solver_ok, scenario: Scenario, spec: SimSpec):
    """Index into ``metrics.DIVERGENCE_REASONS`` of the first fault found (0: none)."""
    settings = scenario.metrics
    finite = _state_is_finite(state)
    faults = [
        ~finite,
        _state_max_abs(state) > settings.state_bound,
        jnp.max(jnp.abs(state.X[6:8])) > settings.tilt_limit,
        state.thrust[0] < settings.thrust_min,
        (~canonical_in_domain(state.observer.Z_hat))
        if spec.feedback == "output"
        else jnp.asarray(False),
        ~solver_ok,
    ]
    reason = jnp.asarray(0)
    for index in reversed(range(len(faults))):
        reason = jnp.where(faults[index], index + 1, reason)
    return reason


class SimulationResult(eqx.Module):
    metrics: dict[str, Array]
    final_state: ClosedLoopState  # state at t_final (the last good state if diverged)
    trajectory: dict[str, Array] | None  # per-sample records when spec.save_trajectory


def _sample_step(carry, t, noise_k, scenario: Scenario, state0, spec: SimSpec):
    """At t_k for one trajectory: check, measure and record; return the state to integrate from."""
    state, alive, reason, t_div, solver_ok, acc = carry
    held_output = state.X[jnp.array(OUTPUT_INDICES)] + noise_k
    new_reason = _divergence_reason(state, solver_ok, scenario, spec)
    just_diverged = alive & (new_reason > 0)
    reason = jnp.where(just_diverged, new_reason, reason)
    t_div = jnp.where(just_diverged, t, t_div)
    alive = alive & ~just_diverged
    # A diverged trajectory continues from its initial state, masked out, so that no NaN
    # or inf enters the computation (nor its gradient).
    safe_state = jax.tree.map(lambda a, b: jnp.where(alive, a, b), state, state0)
    out, xi_ref, psi_ref = control(t, safe_state, scenario, spec)
    X_hat = from_canonical(safe_state.observer.Z_hat)[0]
    sample = metrics_lib.Sample(
        t=t, X=safe_state.X, X_hat=X_hat, u=out.u,
        xi_ref=xi_ref[0], psi_ref=psi_ref[0], hover_thrust=scenario.model.m * scenario.model.g,
    )  # fmt: skip
    new_acc = metrics_lib.update(acc, sample, scenario.metrics, spec.period)
    acc = jax.tree.map(lambda a, b: jnp.where(alive, a, b), new_acc, acc)
    record = None
    if spec.save_trajectory:
        nan = jnp.asarray(jnp.nan, X_hat.dtype)
        record = jax.tree.map(
            lambda v: jnp.where(alive, v, nan),
            {
                "X": safe_state.X,
                "X_hat": X_hat,
                "u": out.u,
                "sigma": out.sigma,
                "y_meas": held_output,
                "reference": jnp.concatenate([xi_ref[0], psi_ref[:1]]),
            },
        )
    return (state, alive, reason, t_div, solver_ok, acc), safe_state, held_output, record


def sensor_noise(key: PRNGKeyArray, std, n_samples: int, dtype) -> Float[Array, "n 4"]:
    """Measurement noise $n_k$ on (x, y, z, psi) at every sample: ``std`` times standard normals.

    The normals are drawn in 32 bits and then converted, so that 32- and 64-bit runs see the
    same noise samples.
    """
    return std * jax.random.normal(key, (n_samples, 4), jnp.float32).astype(dtype)


def simulate_batch(scenarios: Scenario, keys: PRNGKeyArray, spec: SimSpec) -> SimulationResult:
    """Run a batch of closed-loop trajectories: the leading axis of every leaf and of ``keys``.

    Pure; jit with ``spec`` static. Each trajectory's result depends only on its own scenario
    and key, and is bit-reproducible for a given batch size. Across batch sizes it agrees to
    rounding (about 1e-13 relative): XLA compiles vector loops whose fused multiply-adds depend
    on the batch shape and on a trajectory's place in it.
    """
    dtype = scenarios.X0.dtype
    period = spec.period
    noise = jax.vmap(lambda key, std: sensor_noise(key, std, spec.n_samples, dtype))(
        keys, scenarios.noise_std
    )
    scenarios = jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, -1), scenarios)
    noise = jnp.moveaxis(noise, 0, -1)  # (sample, output, batch)

    def batch_first(tree):
        return jax.tree.map(lambda leaf: jnp.moveaxis(leaf, -1, 0), tree)

    state0 = lanes(initial_state)(scenarios)

    def initial_carry(state0_one):
        return (
            state0_one,
            jnp.asarray(True),
            jnp.asarray(0),
            jnp.asarray(jnp.nan, dtype),
            jnp.asarray(True),
            metrics_lib.init(dtype),
        )

    def at_sample(carry, t, noise_k):
        return lanes(lambda c, n, s, s0: _sample_step(c, t, n, s, s0, spec))(
            carry, noise_k, scenarios, state0
        )

    def interval(carry, inputs):
        k, noise_k = inputs
        carry, safe_state, held_output, record = at_sample(carry, k * period, noise_k)
        state, alive, reason, t_div, _, acc = carry
        next_state, ok = _integrate_period(
            safe_state, k * period, scenarios, held_output, noise_k, spec
        )
        state = jax.tree.map(lambda a, b: jnp.where(alive, a, b), next_state, state)
        return (state, alive, reason, t_div, ok, acc), record

    carry = lanes(initial_carry)(state0)
    last = spec.n_samples - 1
    # Reverse mode keeps one carry per sample period and recomputes the period's steps, so
    # gradients through a long horizon need little memory (CSE is harmless inside a scan).
    interval = jax.checkpoint(interval, prevent_cse=False)
    carry, records = jax.lax.scan(interval, carry, (jnp.arange(last, dtype=dtype), noise[:last]))
    carry, _, _, last_record = at_sample(carry, jnp.asarray(last, dtype) * period, noise[last])
    final_state, alive, reason, t_div, _, acc = carry
    if spec.save_trajectory:
        records = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), records, last_record)
        records = batch_first(records)
    values = lanes(
        lambda a, alive_, reason_, t_div_, s: metrics_lib.finalize(
            a, ~alive_, reason_, t_div_, spec.t_final, s.metrics, period, s.noise_std
        )
    )(acc, alive, reason, t_div, scenarios)
    return SimulationResult(batch_first(values), batch_first(final_state), records)


def simulate(scenario: Scenario, key: PRNGKeyArray, spec: SimSpec) -> SimulationResult:
    """Run one closed-loop trajectory (a batch of one of :func:`simulate_batch`).

    Pure; jit with ``spec`` static. For many trajectories call :func:`simulate_batch`, which
    vectorises far better than ``jax.vmap`` of this function.
    """
    batched = simulate_batch(jax.tree.map(lambda leaf: leaf[None], scenario), key[None], spec)
    return jax.tree.map(lambda leaf: leaf[0], batched)


simulate_jit = jax.jit(simulate, static_argnames="spec")
simulate_batch_jit = jax.jit(simulate_batch, static_argnames="spec")
