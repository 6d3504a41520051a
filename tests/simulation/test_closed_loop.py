"""The compiled closed loop: convergence order, batching, recompilation, faults, gradients."""

import dataclasses
import functools
import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.model.coordinates import to_canonical
from quadjax.model.plant import measured_output
from quadjax.simulation import adjoint
from quadjax.simulation import loop as cl
from quadjax.simulation.divergence import (
    DIVERGENCE_CHECKS,
    DIVERGENCE_REASONS,
    divergence_reason,
)
from quadjax.simulation.solvers import fixed_step_solve
from quadjax.simulation.spec import FieldArgs

from ..helpers import config, random_inputs, random_states, run, tree_allclose

# The short runs' horizon: the tests below that need a run, not its length, share the programs
# compiled for it (simulate_jit of one trajectory, and the batched loop).
SHORT = ("sim.t_final=1.0", "metrics.transient=0.5")


def final_position(cfg, solver, dt, seed=0):
    return np.asarray(
        run(cfg.replace({"sim.solver": solver, "sim.dt": dt}), seed=seed).final_state.X[:3]
    )


ORDER_TEST = ("sim.t_final=0.5", "metrics.transient=0.2")


def order_test_reference():
    """The order test's final positions by RK4 at dt = 0.01/32 (within 1e-13 m of Dopri8 at
    0.01/128, measured once: far below the adaptive test's 1e-7)."""
    return final_position(config(*ORDER_TEST), "rk4", 0.01 / 32)


@pytest.mark.parametrize("solver, order", [("rk4", 4), ("heun", 2), ("bosh3", 3)])
def test_observed_convergence_order(solver, order):
    """Halving the step divides the change of the result by 2^order: the closed loop's vector
    field (the paper's, noise on, held) integrated over 0.1 s at h = 2.5, 1.25 and 0.625 ms by
    the solver the loop uses (one program, the step count traced); the order observed from the
    three results, with no reference solution. That the loop's limit is the right one,
    tests/test_baselines.py shows against SciPy."""
    cfg = config(*ORDER_TEST, f"sim.solver={solver}")
    params, spec = cfg.params(), cfg.spec()
    state0 = cl.initial_state(params, spec)
    noise = jnp.asarray([0.05, -0.1, 0.02, 0.03])
    held = measured_output(params.X0) + noise
    args = FieldArgs(params, held, noise, None)

    @jax.jit
    def solve(n_steps):
        field = cl.period_field(0.0, spec)
        return fixed_step_solve(spec.solver.fixed_step_solver(), field, state0, args, 0.1, n_steps)

    x = [np.asarray(solve(jnp.asarray(n)).X[:3]) for n in (40, 80, 160)]
    changes = np.linalg.norm(x[0] - x[1]), np.linalg.norm(x[1] - x[2])
    observed = np.log2(changes[0] / changes[1])
    assert abs(observed - order) < 0.25, (observed, changes)


def test_results_do_not_depend_on_the_step_beyond_solver_error():
    """Noise is held per sensor period: halving the default dt changes the result by < 1e-3 m."""
    cfg = config()
    a = final_position(cfg, "rk4", cfg.sim.dt)
    b = final_position(cfg, "rk4", cfg.sim.dt / 2)
    assert 0 < np.linalg.norm(a - b) < 1e-3


def broadcast(scenario, n):
    return jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (n, *leaf.shape)), scenario)


def test_vector_field_on_a_trailing_batch_equals_each_trajectory():
    """The model's functions take a batch in trailing axes: lanes with different parameters,
    gains, states and a moving reference give what each lane gives alone."""
    cfg = config("reference.kind=helix", "disturbance.force_x=0.1", "disturbance.torque_psi=0.01")
    spec = cfg.spec()
    n, rng = 5, np.random.default_rng(3)

    def vary(leaf):  # each lane's parameters scaled by its own factor in [0.8, 1.2]
        leaf = jnp.broadcast_to(leaf, (n, *jnp.shape(leaf)))
        return leaf * jnp.asarray(rng.uniform(0.8, 1.2, size=leaf.shape))

    scenarios = jax.tree.map(vary, cfg.params())
    states = jax.vmap(lambda p: cl.initial_state(p, spec))(scenarios)
    X = random_states(4, n)
    states = eqx.tree_at(
        lambda s: (s.X, s.observer.Z_hat, s.thrust),
        states,
        (X, jax.vmap(to_canonical)(X + 0.05 * random_states(5, n)), random_inputs(6, n)[:, :2]),
    )
    held, noise = jnp.asarray(rng.normal(size=(n, 4))), jnp.asarray(rng.normal(size=(n, 4)))
    t = 1.3

    def lanes_last(tree):
        return jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, -1), tree)

    @jax.jit
    def field(state, scenario, held, noise):
        with jax.numpy_rank_promotion("allow"):  # a batch of scalars times a batch of vectors
            return cl.closed_loop_vector_field(
                t, state, FieldArgs(scenario, held, noise, None), spec
            )

    batched = field(lanes_last(states), lanes_last(scenarios), held.T, noise.T)
    for i in range(n):
        alone = field(*jax.tree.map(lambda leaf: leaf[i], (states, scenarios, held, noise)))
        got = jax.tree.map(lambda leaf: leaf[..., i], batched)
        assert tree_allclose(got, alone, rtol=1e-12, atol=1e-12)


def test_batch_over_seeds_equals_loop():
    cfg = config(*SHORT)
    scenario, spec = cfg.params(), cfg.spec()
    keys = jax.random.split(jax.random.key(7), 5)
    batched = cl.simulate_batch_jit(broadcast(scenario, 5), keys, spec)
    for i, key in enumerate(keys):
        single = cl.simulate_jit(scenario, key, spec)
        row = jax.tree.map(lambda leaf: leaf[i], batched)
        assert tree_allclose(row.metrics, single.metrics, rtol=1e-12, atol=1e-14)
        assert tree_allclose(row.final_state, single.final_state, rtol=1e-12, atol=1e-14)
    # Different seeds give different noise, hence different outcomes.
    assert len(set(np.asarray(batched.metrics["estimation_rms_position"]).round(12))) == 5


def test_vmap_of_simulate_over_gains_equals_loop():
    cfg = config(*SHORT)
    spec = cfg.spec()
    thetas = [1.5, 2.0, 4.0]
    scenarios = [config(f"observer.theta={th}", *SHORT).params() for th in thetas]
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *scenarios)
    vmapped = jax.jit(jax.vmap(cl.simulate, in_axes=(0, None, None)), static_argnums=2)
    batched = vmapped(stacked, jax.random.key(0), spec)
    for i, scenario in enumerate(scenarios):
        single = cl.simulate_jit(scenario, jax.random.key(0), spec)
        assert tree_allclose(jax.tree.map(lambda x: x[i], batched.metrics), single.metrics)


def test_changing_numbers_does_not_recompile():
    cfg = config("sim.t_final=0.5", "metrics.transient=0.2")
    spec = cfg.spec()
    traces = []

    def traced_simulate(scenario, key, spec):
        traces.append(spec)  # runs once per trace (compilation), not per call
        return cl.simulate(scenario, key, spec)

    compiled = jax.jit(traced_simulate, static_argnums=2)
    compiled(cfg.params(), jax.random.key(0), spec)
    for overrides in [
        ["observer.theta=5"],
        ["controller.k_xi=3", "controller.poles_xi=[-1, -2, -3]"],
        ["sensor.noise_std=0.05", "plant.m=0.7", "initial.X_hat0=[0,0,0,0,0,0,0,0,0,0,0,0]"],
        ["controller.k0=50", "reference.position=[1, 0, 2]"],
    ]:
        other = config("sim.t_final=0.5", "metrics.transient=0.2", *overrides)
        assert other.spec() == spec
        compiled(other.params(), jax.random.key(3), spec)
    assert len(traces) == 1 and compiled._cache_size() == 1


def test_zero_noise_is_deterministic_across_seeds():
    cfg = config("sensor.noise_std=0", *SHORT)
    a, b = run(cfg, seed=0), run(cfg, seed=123)
    assert tree_allclose(a.final_state, b.final_state, rtol=0, atol=0)


def reason_of(result):
    return DIVERGENCE_REASONS[int(result.metrics["divergence_reason"])]


def test_tilt_limit_is_flagged_at_its_time():
    cfg = config("initial.X0=[0,0,0,0,0,0,1.5,0,0,0,0,0]", *SHORT)
    result = run(cfg)
    assert bool(result.metrics["diverged"]) and reason_of(result) == "tilt_limit"
    assert float(result.metrics["divergence_time"]) == 0.0
    assert np.isnan(float(result.metrics["final_position_error"]))  # marked invalid


def test_diverging_run_is_flagged_never_nan_and_spares_its_batch():
    """An unstable gain choice ends flagged; its neighbours in the batch are untouched."""
    base = SHORT  # the bad gains diverge after about half a second
    good = config(*base).params()
    bad = config(*base, "observer.theta=0.05", "initial.X_hat0=[0,0,0,0,0,0,0.6,-0.6,0,3,3,0]")
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), good, bad.params(), good)
    spec = config(*base).spec()
    keys = jnp.stack([jax.random.key(0)] * 3)
    batched = cl.simulate_batch_jit(stacked, keys, spec)
    diverged = np.asarray(batched.metrics["diverged"])
    assert diverged.tolist() == [False, True, False]
    assert DIVERGENCE_REASONS[int(batched.metrics["divergence_reason"][1])] != "none"
    assert 0 < float(batched.metrics["divergence_time"][1]) < 1
    assert all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree.leaves(batched.final_state))
    single = cl.simulate_jit(good, jax.random.key(0), spec)
    for i in (0, 2):
        row = jax.tree.map(lambda x: x[i], batched)
        assert tree_allclose(row.metrics, single.metrics, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(
    "fault, reason",
    [
        (lambda s: eqx.tree_at(lambda t: t.X, s, s.X.at[3].set(jnp.nan)), "non_finite"),
        (lambda s: eqx.tree_at(lambda t: t.X, s, s.X.at[0].set(1e7)), "state_bound"),
        (lambda s: eqx.tree_at(lambda t: t.thrust, s, s.thrust.at[0].set(0.0)), "thrust_singular"),
        (
            lambda s: eqx.tree_at(lambda t: t.observer.Z_hat, s, s.observer.Z_hat.at[6].set(1.2)),
            "phi_inverse_domain",
        ),
    ],
)
def test_divergence_reasons(fault, reason):
    cfg = config()
    scenario, spec = cfg.params(), cfg.spec()
    state = fault(cl.initial_state(scenario, spec))
    code = divergence_reason(state, jnp.asarray(True), scenario, spec)
    assert DIVERGENCE_REASONS[int(code)] == reason


def test_divergence_reasons_are_one_table():
    """Each reason's name and predicate live in one table; its index is the stored code."""
    assert DIVERGENCE_REASONS[0] == "none"
    assert DIVERGENCE_REASONS[1:] == tuple(check.name for check in DIVERGENCE_CHECKS)
    assert len(set(DIVERGENCE_REASONS)) == len(DIVERGENCE_REASONS)


# The closed loop's reverse-mode programs, each compiled once (tens of seconds apiece) and
# shared by the four tests below, which run on one test worker: the paper's loop over 1 s, the
# gradient of its position cost with respect to (observer.theta, controller.k_xi).
GRADIENT_TEST = SHORT
GRADIENT_SCENARIO = config(*GRADIENT_TEST)
GRADIENT_PARAMS = GRADIENT_SCENARIO.params()
GRADIENT_AT = jnp.asarray([2.0, 10.0])
GRADIENT_PROGRAMS = {  # the adjoint of each program
    "checkpointed": adjoint.RecomputePeriods(),
    "stage loop": adjoint.RecomputePeriods(stage_loop=True),
    "kept stage inputs": adjoint.KeepStageInputs(),
    "kept stage inputs, 32-bit": adjoint.KeepStageInputs(dtype="float32"),
}
shares_gradients = pytest.mark.xdist_group("closed-loop-gradients")


def gradient_spec(program):
    return dataclasses.replace(GRADIENT_SCENARIO.spec(), adjoint=GRADIENT_PROGRAMS[program])


def gains_at(gains):
    return eqx.tree_at(
        lambda t: (t.observer.theta, t.controller.k_xi), GRADIENT_PARAMS, tuple(gains)
    )


def position_cost_and_run(gains, spec):
    """The cost, with the run's metrics and final state as auxiliary outputs."""
    result = cl.simulate(gains_at(gains), jax.random.key(3), spec)
    return result.metrics["ise_position"], (result.metrics, result.final_state)


@functools.cache
def gradient_program(program):
    """``((value, run), gradient)`` of the position cost at any gains through ``program``,
    compiled once: its forward pass also gives the run (metrics, final state)."""
    return jax.jit(jax.value_and_grad(position_cost_and_run, has_aux=True), static_argnums=1)


@functools.cache
def paper_gradient(program):
    """(value, gradient, run) of the position cost at GRADIENT_AT through ``program``."""
    (value, run), grad = gradient_program(program)(GRADIENT_AT, gradient_spec(program))
    return float(value), np.asarray(grad), jax.device_get(run)


def paper_run(program):
    """The run (metrics, final state) at GRADIENT_AT through ``program``'s forward pass."""
    return paper_gradient(program)[2]


@shares_gradients
def test_gradient_through_the_solve_matches_finite_differences():
    """The gradient against central differences of the cost (the values of the same program at
    the shifted gains), and the program's value against a plain run of the loop."""
    spec = gradient_spec("checkpointed")
    value, grad, _ = paper_gradient("checkpointed")
    plain = cl.simulate_jit(gains_at(GRADIENT_AT), jax.random.key(3), spec)
    assert value == pytest.approx(float(plain.metrics["ise_position"]), rel=1e-13)

    def cost(gains):
        return float(gradient_program("checkpointed")(gains, spec)[0][0])

    h = 1e-4
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (cost(GRADIENT_AT + e) - cost(GRADIENT_AT - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-4)
    assert np.all(grad != 0)


@shares_gradients
def test_stage_loop_closed_loop_is_the_unrolled_one():
    """The stages in a loop (the reverse-mode tuning gradient's program) run the paper's loop
    to rounding, and differentiate it the same way."""
    (a_metrics, a_state), (b_metrics, b_state) = paper_run("checkpointed"), paper_run("stage loop")
    assert tree_allclose(a_metrics, b_metrics, rtol=1e-11, atol=1e-14)
    assert tree_allclose(a_state, b_state, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(
        paper_gradient("stage loop")[1], paper_gradient("checkpointed")[1], rtol=1e-10
    )


@shares_gradients
def test_keeping_stage_inputs_runs_and_differentiates_the_paper_loop():
    """The 32-bit tuning gradient's program in 64 bits (every stage's input kept, the stages
    transposed from them) runs the paper's loop to rounding, and gives the gradient that
    autodiff through the checkpointed loop gives."""
    kept = gradient_spec("kept stage inputs")
    assert kept.adjoint.applies(kept)
    assert not kept.adjoint.applies(dataclasses.replace(kept, save_trajectory=True))
    (a_metrics, a_state) = paper_run("checkpointed")
    (b_metrics, b_state) = paper_run("kept stage inputs")
    assert tree_allclose(a_metrics, b_metrics, rtol=1e-11, atol=1e-14)
    assert tree_allclose(a_state, b_state, rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(
        paper_gradient("kept stage inputs")[1], paper_gradient("checkpointed")[1], rtol=1e-10
    )


@shares_gradients
def test_a_32_bit_reverse_pass_differentiates_the_64_bit_loop():
    """With a 32-bit ``KeepStageInputs`` the forward pass is the 64-bit loop, bit for bit, and the gradient,
    transposed in 32 bits from the kept stage inputs, stays within the 32-bit rounding of the
    64-bit gradient, and off it (RK4, the paper's loop over 1 s)."""
    value64, grad64, _ = paper_gradient("kept stage inputs")
    value32, grad32, _ = paper_gradient("kept stage inputs, 32-bit")
    assert value64 == value32
    relative = np.abs(grad32 - grad64) / np.abs(grad64)
    assert 1e-10 < relative.max() < 1e-4, relative


@pytest.mark.parametrize(
    "design",
    ["", "observer.kind=high_gain", "observer.kind=ekf", "controller.kind=super_twisting",
     "controller.kind=integral", "plant.actuators=lagged", "plant.aerodynamics=linear",
     "reference.kind=helix", "controller.switching=sat", "sensor.sample_and_hold=true"],
)  # fmt: skip
def test_a_32_bit_loop_stays_32_bit_with_x64_on(design):
    """No constant of the model promotes a 32-bit loop to 64 bits (what a 32-bit reverse pass
    needs; a promotion would also change the loop's carry type, which scan refuses)."""
    cfg = config(*filter(None, [design]))
    to_32 = functools.partial(adjoint.floats_as, dtype=jnp.float32)
    params = broadcast(to_32(cfg.params()), 2)
    keys = jax.random.split(jax.random.key(0), 2)
    for spec in (
        cfg.spec(),
        dataclasses.replace(cfg.spec(), adjoint=adjoint.KeepStageInputs()),
    ):
        out = jax.eval_shape(functools.partial(cl.simulate_batch, spec=spec), params, keys)
        floats = {a.dtype for a in jax.tree.leaves(out) if jnp.issubdtype(a.dtype, jnp.floating)}
        assert floats == {jnp.dtype(jnp.float32)}, spec


def test_state_feedback_differs_from_output_feedback():
    cfg = config(*SHORT)
    out = run(cfg)
    state = run(cfg.replace({"controller.feedback": "state"}))
    assert not tree_allclose(out.final_state.X, state.final_state.X, rtol=1e-3)


def test_sample_and_hold_sensor_converges_noise_free():
    cfg = config("sensor.noise_std=0", "sensor.sample_and_hold=true", "sim.t_final=15")
    metrics = run(cfg).metrics
    assert not bool(metrics["diverged"])
    assert float(metrics["final_position_error"]) < 1e-3


def test_adaptive_steps_reach_the_reference():
    cfg = config(*ORDER_TEST)
    reference = order_test_reference()
    adaptive = run(cfg.replace({"sim.solver": "tsit5", "sim.rtol": 1e-8, "sim.atol": 1e-10}))
    adaptive = adaptive.final_state.X[:3]
    np.testing.assert_allclose(adaptive, reference, atol=1e-7)


def test_32_and_64_bit_runs_see_the_same_noise():
    code = (
        "import jax, numpy as np, quadjax; from quadjax.simulation import loop as cl; "
        "print(repr(np.asarray(cl.sensor_noise(jax.random.key(3), 0.2, 5, jax.numpy.float32)"
        ".astype(np.float64)).tolist()))"
    )
    env = dict(os.environ, QUADJAX_X64="0")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    noise32 = np.array(eval(proc.stdout))  # noqa: S307 (a list literal we printed)
    noise64 = np.asarray(cl.sensor_noise(jax.random.key(3), 0.2, 5, jnp.float64))
    np.testing.assert_allclose(noise64, noise32, rtol=1e-7)  # 0.2 rounds differently in 32 bits
    assert noise64.std() > 0.05


def test_the_cost_terms_agree_with_the_stored_metrics():
    """Of a run that did not diverge, each cost term (up to the survival time: t_final) is its
    stored metric, and the window ISE is the window RMS squared times the window's 51 samples
    (t = 0.5 .. 1.0 s at 100 Hz) of 10 ms each."""
    metrics = jax.device_get(run(config(*SHORT)).metrics)
    assert not metrics["diverged"]
    for name in ("ise_position", "control_effort", "chattering", "peak_thrust", "peak_torque"):
        assert metrics[f"{name}_survived"] == pytest.approx(float(metrics[name]), rel=1e-14)
    window = float(metrics["position_rms_window"]) ** 2 * 51 * 0.01
    assert float(metrics["ise_position_window_survived"]) == pytest.approx(window, rel=1e-12)
    assert (
        float(metrics["saturation_time_survived"])
        == 0
        == float(metrics["saturation_excess_survived"])
    )
