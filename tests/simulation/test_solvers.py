"""Unrolled explicit Runge-Kutta: diffrax's own solvers, observed orders, closed-form gradients."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.config.choices import CHOICES
from quadjax.simulation.solvers import (
    RK4_TABLEAU,
    Tableau,
    UnrolledERK,
    fixed_step_solve,
    solve_keeping_stage_inputs,
    stage_loop_solve,
    stage_pullback,
)

from ..helpers import tree_allclose

# A damped oscillator with a time-dependent forcing: y' = A y + (0, sin 3t).
A = jnp.array([[0.0, 1.0], [-4.0, -0.5]])


def field(t, y, args):
    return A @ y + jnp.stack([0.0, jnp.sin(3.0 * t)])


Y0 = jnp.array([1.0, -0.5])
SOLVERS = {name: cls() for name, cls in CHOICES["sim.solver"].options.items()}  # sim.solver's


@pytest.mark.parametrize("name", ["heun", "bosh3", "tsit5", "dopri5", "dopri8"])
def test_same_steps_as_diffrax_own_solver(name):
    """Same tableau, same fixed steps: the unrolled stages give diffrax's result."""
    choice = SOLVERS[name]
    ours = fixed_step_solve(choice.fixed_step_solver(), field, Y0, None, 2.0, 40)
    theirs = diffrax.diffeqsolve(
        diffrax.ODETerm(field), choice.adaptive(), 0.0, 2.0, 2.0 / 40, Y0,
        stepsize_controller=diffrax.ConstantStepSize(), max_steps=64,
    ).ys[-1]  # fmt: skip
    np.testing.assert_allclose(ours, theirs, rtol=1e-13, atol=1e-14)


def test_first_same_as_last_stage_is_recomputed_after_a_jump():
    """A step flagged as after a jump ignores the kept (stale) last stage; one that is not uses it."""
    solver, term = SOLVERS["bosh3"].fixed_step_solver(), diffrax.ODETerm(field)
    fresh = solver.init(term, 0.3, 0.4, Y0, None)
    stale = fresh + 1.0

    def step(state, jumped):
        return solver.step(term, 0.3, 0.4, Y0, None, state, jumped)[0]

    np.testing.assert_array_equal(step(stale, jnp.asarray(True)), step(fresh, False))
    assert not np.allclose(step(stale, jnp.asarray(False)), step(fresh, False))


def test_first_same_as_last_matches_diffrax():
    for name, choice in SOLVERS.items():
        if choice.adaptive is not None:
            assert choice.tableau.fsal == choice.adaptive.tableau.fsal, name
    assert not RK4_TABLEAU.fsal


@pytest.mark.parametrize("name", list(SOLVERS))
def test_observed_order_on_a_forced_oscillator(name):
    """The error of y(2) against a tight Dopri8 solution falls like dt**order."""
    reference = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, 2.0, 1e-3, Y0,
        stepsize_controller=diffrax.PIDController(rtol=1e-14, atol=1e-16), max_steps=100_000,
    ).ys[-1]  # fmt: skip
    choice = SOLVERS[name]
    steps = {1: [128, 256, 512, 1024], 5: [32, 48, 64, 96], 8: [4, 6, 8, 12]}.get(
        choice.order, [16, 32, 64, 128]
    )
    errors = [
        float(jnp.linalg.norm(fixed_step_solve(choice.fixed_step_solver(), field, Y0, None, 2.0, n)
                              - reference))
        for n in steps
    ]  # fmt: skip
    slope = -np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert abs(slope - choice.order) < 0.3, (slope, errors)


def kept_stages_solve(tableau, field, y0, args, t1, n):
    """:func:`solve_keeping_stage_inputs` with its reverse mode by :func:`stage_pullback`."""

    @jax.custom_vjp
    def solve(y0, args):
        return solve_keeping_stage_inputs(tableau, field, y0, args, t1, n)[0]

    def forward(y0, args):
        y1, stage_inputs = solve_keeping_stage_inputs(tableau, field, y0, args, t1, n)
        return y1, (stage_inputs, args)

    def backward(kept, cotangent):
        stage_inputs, args = kept
        return stage_pullback(tableau, field, stage_inputs, args, t1, n, cotangent)

    solve.defvjp(forward, backward)
    return solve(y0, args)


SOLVES = {
    "unrolled": lambda field, y0, args, t1, n: fixed_step_solve(
        UnrolledERK(RK4_TABLEAU, 4), field, y0, args, t1, n
    ),
    "stage_loop": lambda field, y0, args, t1, n: stage_loop_solve(
        RK4_TABLEAU, field, y0, args, t1, n
    ),
    "kept_stages": lambda field, y0, args, t1, n: kept_stages_solve(
        RK4_TABLEAU, field, y0, args, t1, n
    ),
}


@pytest.mark.parametrize("how", list(SOLVES))
def test_rk4_on_a_linear_decay_is_its_stability_polynomial(how):
    """y' = lam y: N steps of RK4 give R(h lam)^N y0 with R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24,
    and the gradient through the solve is that polynomial's derivative (by autodiff of the
    unrolled stages or of the stage loop, or transposed from the kept stage inputs)."""

    def solve(lam):
        return SOLVES[how](lambda t, y, a: a * y, jnp.asarray(1.5), lam, 1.0, 10)

    def closed_form(lam):
        z = 0.1 * lam
        return (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** 10 * 1.5

    lam = -3.7
    np.testing.assert_allclose(solve(lam), closed_form(lam), rtol=1e-14)
    np.testing.assert_allclose(jax.grad(solve)(lam), jax.grad(closed_form)(lam), rtol=1e-13)


def test_tableau_of_diffrax_keeps_coefficients():
    bosh3 = Tableau.of(diffrax.Bosh3.tableau)
    assert bosh3.c == (0.5, 0.75, 1.0)
    assert bosh3.b == (2 / 9, 1 / 3, 4 / 9, 0.0)
    assert bosh3.fsal


CHAINS = [name for name, choice in SOLVERS.items() if choice.tableau.chain]


def test_the_chain_tableaus_are_the_one_stage_history_methods():
    assert CHAINS == ["euler", "heun", "rk4"]


@pytest.mark.parametrize("name", CHAINS)
def test_the_kept_stage_inputs_are_the_unrolled_solve_and_its_vjp(name):
    """The solve keeping its stage inputs is the unrolled one to rounding, keeps one state per
    stage (the first, y0), and its pullback is the VJP of the unrolled solve, for a field with
    a time dependence, a state-dependent Jacobian and parameters (an integer one included)."""
    choice = SOLVERS[name]

    def nonlinear(t, y, args):
        gains, power = args
        return {
            "a": -gains[0] * y["a"] * y["b"] + jnp.sin(3.0 * t),
            "b": y["a"] ** power - gains[1] * y["b"],
        }

    y0 = {"a": jnp.asarray([0.3, 0.5]), "b": jnp.asarray([1.0, -0.2])}
    args = (jnp.asarray([0.7, 1.1]), jnp.asarray(2))
    t1, n = 0.5, 3

    def unrolled(y, gains):
        return fixed_step_solve(choice.fixed_step_solver(), nonlinear, y, (gains, args[1]), t1, n)

    y1, stage_inputs = solve_keeping_stage_inputs(choice.tableau, nonlinear, y0, args, t1, n)
    expected, pullback = jax.vjp(unrolled, y0, args[0])
    assert tree_allclose(y1, expected, rtol=1e-15)
    assert stage_inputs["a"].shape == (n * len(choice.tableau.b), 2)
    np.testing.assert_array_equal(stage_inputs["a"][0], y0["a"])

    cotangent = {"a": jnp.asarray([1.0, -2.0]), "b": jnp.asarray([0.5, 0.25])}
    ct_y0, (ct_gains, ct_power) = stage_pullback(
        choice.tableau, nonlinear, stage_inputs, args, t1, n, cotangent
    )
    expected_y0, expected_gains = pullback(cotangent)
    assert tree_allclose(ct_y0, expected_y0, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(ct_gains, expected_gains, rtol=1e-13)
    assert ct_power.dtype == jax.dtypes.float0


@pytest.mark.parametrize("name", CHAINS)
def test_stage_loop_is_the_unrolled_solve(name):
    """Stages in a loop: the unrolled solver's result and gradient, to rounding."""
    tableau = SOLVERS[name].tableau

    def unrolled(scale):
        return fixed_step_solve(
            SOLVERS[name].fixed_step_solver(), lambda t, y, a: a * field(t, y, None), Y0, scale,
            2.0, 40,
        )  # fmt: skip

    def looped(scale):
        return stage_loop_solve(tableau, lambda t, y, a: a * field(t, y, None), Y0, scale, 2.0, 40)

    np.testing.assert_allclose(looped(0.8), unrolled(0.8), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(
        jax.grad(lambda s: looped(s).sum())(0.8), jax.grad(lambda s: unrolled(s).sum())(0.8),
        rtol=1e-13,
    )  # fmt: skip


def test_the_stage_loops_refuse_a_tableau_with_a_longer_history():
    with pytest.raises(ValueError, match="chain"):
        stage_loop_solve(SOLVERS["bosh3"].tableau, field, Y0, None, 1.0, 4)
    with pytest.raises(ValueError, match="chain"):
        solve_keeping_stage_inputs(SOLVERS["bosh3"].tableau, field, Y0, None, 1.0, 4)


@pytest.mark.parametrize("name", list(SOLVERS))
def test_evaluations_count_the_vector_fields_calls(name):
    """What the pilot's cost model counts: the calls of the vector field that a fixed-step solve
    of 1, 2 and 4 steps makes from a fresh start (as each sensor period starts)."""
    solver, calls = SOLVERS[name].fixed_step_solver(), []
    term = diffrax.ODETerm(lambda t, y, args: calls.append(t) or field(t, y, args))
    for steps in (1, 2, 4):
        calls.clear()
        y, state = Y0, solver.init(term, 0.0, 0.1, Y0, None)
        for i in range(steps):
            y, _, _, state, _ = solver.step(term, 0.1 * i, 0.1 * (i + 1), y, None, state, False)
        assert len(calls) == solver.tableau.evaluations(steps), (name, steps)
    # RK4: 4 a step; Heun: 2; Bosh3 (first same as last): 1 + 3 a step
    assert (SOLVERS["rk4"].tableau.evaluations(4), SOLVERS["heun"].tableau.evaluations(1),
            SOLVERS["bosh3"].tableau.evaluations(1)) == (16, 2, 4)  # fmt: skip


@pytest.mark.parametrize("name", list(SOLVERS))
def test_the_stability_function_is_one_step_on_a_linear_mode(name):
    """R(z) from the tableau against one step of the solver itself on y' = lam y, complex lam as
    the real system [[a, -b], [b, a]]: the step maps (1, 0) to (Re R, Im R)."""
    method = SOLVERS[name]
    for z in (-0.7, -2.5, 0.3 + 1.9j, -1.2 - 0.8j):
        matrix = jnp.array([[z.real, -z.imag], [z.imag, z.real]])
        step = fixed_step_solve(method.fixed_step_solver(), lambda t, y, m: m @ y,
                                jnp.array([1.0, 0.0]), matrix, 1.0, 1)  # fmt: skip
        expected = method.tableau.stability_function(z)
        np.testing.assert_allclose(step, [expected.real, expected.imag], rtol=1e-13, atol=1e-14)


def test_stability_limits_in_closed_form():
    """Euler |1 + z| <= 1: 2 on the negative real axis, nothing of the imaginary one; Heun the
    same (1 - x + x^2/2 = 1 at x = 2, |R(iy)|^2 = 1 + y^4/4); RK4: |R(iy)|^2 = 1 - y^6/72 + y^8/576
    gives 2 sqrt 2, and its real limit is where R(-x), past its minimum, climbs back to 1."""
    euler, heun, rk4 = (SOLVERS[n].tableau for n in ("euler", "heun", "rk4"))
    np.testing.assert_allclose(
        rk4.stability_coefficients(), [1, 1, 1 / 2, 1 / 6, 1 / 24], rtol=1e-15
    )
    assert euler.stability_limit() == pytest.approx(2.0, rel=1e-12)
    assert heun.stability_limit() == pytest.approx(2.0, rel=1e-12)
    assert euler.stability_limit(1j) == 0.0 and heun.stability_limit(1j) == 0.0
    assert rk4.stability_limit(1j) == pytest.approx(2 * np.sqrt(2), rel=1e-12)
    x = rk4.stability_limit(-1.0)
    assert 2.78 < x < 2.79 and rk4.stability_function(-x) == pytest.approx(1.0, abs=1e-12)
    assert abs(rk4.stability_function(-0.99 * x)) < 1 < abs(rk4.stability_function(-1.01 * x))
    # a direction is taken as a unit vector
    assert rk4.stability_limit(-400.0) == x
