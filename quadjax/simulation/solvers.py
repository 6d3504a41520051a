"""The integrators the closed loop offers, and fixed-step explicit Runge-Kutta with unrolled stages.

Each method is a small final class (:class:`RK4`, :class:`Tsit5`, ...) holding its Butcher
tableau, its order and, where it has an error estimate, diffrax's adaptive solver of the same
tableau; ``sim.solver`` names one (:data:`quadjax.config.choices.CHOICES`).

Fixed steps run :class:`UnrolledERK`, a diffrax solver that writes a Butcher tableau's stages
out at trace time: each stage is straight-line code that XLA fuses with the vector field.
diffrax's own Runge-Kutta solvers loop over the stages, keeping them in a buffer combined by dot
products, which is the right choice for compile time in large models; for the closed loop's small
vector field that machinery, with ``diffeqsolve``'s per-step bookkeeping, costs a large share of
the run time (docs/performance.md). :func:`fixed_step_solve` calls the solver's ``step`` in a
loop. Adaptive steps use diffrax's
solvers and ``diffeqsolve`` unchanged.

The tuning's reverse-mode gradient runs the stages in a loop instead (:func:`stage_loop_solve`,
and :func:`solve_keeping_stage_inputs` with its hand-written reverse pass
:func:`stage_pullback`): one copy of the vector field rather than one per stage, which the
reverse pass would multiply again, so that it compiles faster at the same speed
(docs/performance.md).
"""

from __future__ import annotations

import functools
import itertools
import operator
from dataclasses import dataclass
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Tableau:
    """Butcher tableau of an explicit method: $c_i$ and rows $a_i$ for stages 2.., and $b$."""

    c: tuple[float, ...]
    a_lower: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]

    @classmethod
    def of(cls, tableau: diffrax.ButcherTableau) -> Tableau:
        """The same tableau as diffrax's (e.g. ``diffrax.Bosh3.tableau``)."""
        return cls(
            tuple(map(float, tableau.c)),
            tuple(tuple(map(float, row)) for row in tableau.a_lower),
            tuple(map(float, tableau.b_sol)),
        )

    @property
    def chain(self) -> bool:
        r"""Each stage after the first is evaluated at $y_0 + h\,a_{i,i-1} k_{i-1}$ (Euler, Heun,
        the classical RK4): the stages can run in a loop carrying one stage."""
        return all(not any(row[:-1]) for row in self.a_lower)

    def stability_coefficients(self) -> np.ndarray:
        r"""Coefficients of the stability polynomial, lowest power first:
        $R(z) = 1 + \sum_{k \ge 1} z^k\, b^T A^{k-1} \mathbb 1$ (a step maps $y' = \lambda y$ to
        $y_1 = R(h\lambda)\, y_0$; for an explicit method $A$ is nilpotent and $R$ a polynomial
        of degree at most the stage count)."""
        stages = len(self.b)
        a = np.zeros((stages, stages))
        for i, row in enumerate(self.a_lower, start=1):
            a[i, : len(row)] = row
        coefficients, power = [1.0], np.ones(stages)
        for _ in range(stages):
            coefficients.append(float(np.asarray(self.b) @ power))
            power = a @ power
        return np.asarray(coefficients)

    def stability_function(self, z):
        """$R(z)$ (:meth:`stability_coefficients`) at complex ``z``."""
        return np.polynomial.polynomial.polyval(
            np.asarray(z, complex), self.stability_coefficients()
        )

    def stability_limit(self, direction: complex = -1.0) -> float:
        r"""The largest $r$ with $|R(s\,d)| \le 1$ for every $s \in (0, r]$ along the unit
        direction $d$ of ``direction`` (0 where even the smallest step amplifies): 2.785 on the
        negative real axis and $2\sqrt 2$ on the imaginary axis for the classical RK4, 2 and 0
        for Euler. The first positive root of the polynomial $q(s) = |R(s\,d)|^2 - 1$ at which
        $q$ turns positive."""
        d = complex(direction) / abs(complex(direction))
        c = self.stability_coefficients()
        q = np.zeros(2 * len(c) - 1)
        for j, k in itertools.product(range(len(c)), repeat=2):
            q[j + k] += c[j] * c[k] * (d**j * np.conj(d) ** k).real
        q[0] -= 1.0
        scale = np.abs(q).max()
        low = next(n for n in range(1, len(q)) if abs(q[n]) > 1e-12 * scale)
        if q[low] > 0:
            return 0.0
        roots = np.roots(q[low:][::-1])
        positive = sorted(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
        value = lambda s: np.polynomial.polynomial.polyval(s, q)  # noqa: E731
        return float(next((r for r in positive if value(r * (1 + 1e-7)) > 0), np.inf))

    def evaluations(self, steps: int) -> int:
        """Evaluations of the vector field in ``steps`` steps from a fresh start, as
        :func:`fixed_step_solve` makes them (each sensor period is one: the held control jumps):
        one per stage and step; with a first-same-as-last tableau one at the start and one
        fewer per step."""
        stages = len(self.b)
        return 1 + steps * (stages - 1) if self.fsal else steps * stages

    @property
    def fsal(self) -> bool:
        """First same as last: the last stage is evaluated at $y_1$ itself, at $t_1$."""
        return (
            bool(self.c)
            and self.c[-1] == 1.0
            and self.a_lower[-1] == self.b[:-1]
            and self.b[-1] == 0.0
        )


EULER_TABLEAU = Tableau(c=(), a_lower=(), b=(1.0,))
RK4_TABLEAU = Tableau(
    c=(0.5, 0.5, 1.0), a_lower=((0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)), b=(1 / 6, 1 / 3, 1 / 3, 1 / 6)
)  # the classical 4th-order method


class UnrolledERK(diffrax.AbstractSolver):
    r"""Explicit Runge-Kutta method of a Butcher tableau with its stages unrolled; fixed steps only.

    $k_i = f(t_0 + c_i h,\; y_0 + h\sum_{j<i} a_{ij} k_j)$, $y_1 = y_0 + h\sum_i b_i k_i$; zero
    coefficients are skipped. With a first-same-as-last tableau the last stage, $f(t_1, y_1)$, is
    kept as the next step's first stage (``solver_state``). Dense output is linear.
    """

    tableau: Tableau = eqx.field(static=True)
    method_order: int = eqx.field(static=True)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return self.method_order

    def init(self, terms, t0, t1, y0, args):
        return terms.vf(t0, y0, args) if self.tableau.fsal else None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tableau, h = self.tableau, t1 - t0

        def combine(coefficients, stages):
            used = [(a, k) for a, k in zip(coefficients, stages) if a != 0.0]
            weights = [a for a, _ in used]
            if not used:
                return y0

            def leaf(y, *ks):
                return y + h * functools.reduce(operator.add, [a * k for a, k in zip(weights, ks)])

            return jax.tree.map(leaf, y0, *[k for _, k in used])

        if not tableau.fsal:
            first = terms.vf(t0, y0, args)
        elif made_jump is False:  # known at trace time (as in `fixed_step_solve`)
            first = solver_state
        else:  # after a jump in the vector field the kept last stage is stale
            first = jax.lax.cond(made_jump, lambda: terms.vf(t0, y0, args), lambda: solver_state)
        stages = [first]
        for c, a in zip(tableau.c, tableau.a_lower):
            stages.append(terms.vf(t0 + c * h, combine(a, stages), args))
        if tableau.fsal:  # the last stage was evaluated at y1 itself
            y1, next_state = combine(tableau.a_lower[-1], stages[:-1]), stages[-1]
        else:
            y1, next_state = combine(tableau.b, stages), None
        return y1, None, dict(y0=y0, y1=y1), next_state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


def fixed_step_solve(solver: UnrolledERK, field, y0, args, t1, n_steps: int):
    """$y(t_1)$ from $y(0) = y_0$ by ``n_steps`` equal steps of ``solver`` (``field(t, y, args)``).

    Differentiable; reverse mode keeps only $y_0$ and ``args`` and recomputes the steps (as
    diffrax's checkpointed adjoint would), so that a long chain of solves needs little memory.
    """
    term = diffrax.ODETerm(field)
    h = t1 / n_steps

    def solve(y0, args):
        def step(i, carry):
            y, state = carry
            y, _, _, state, _ = solver.step(term, i * h, (i + 1) * h, y, args, state, False)
            return y, state

        return jax.lax.fori_loop(0, n_steps, step, (y0, solver.init(term, 0.0, h, y0, args)))[0]

    return solve(y0, args)


def _chain_coefficients(tableau: Tableau):
    """$(c_i)$ and $(a_{i,i-1})$ of each stage of a chain ``tableau`` (0 for the first)."""
    if not tableau.chain:
        raise ValueError("a stage loop needs a tableau whose stages form a chain")
    return (0.0, *tableau.c), (0.0, *(row[-1] for row in tableau.a_lower))


def _stage_schedule(tableau: Tableau, t1, n_steps: int, dtype):
    """The stages of ``n_steps`` steps of a chain ``tableau`` in order: the step ``h`` and, per
    stage, its $(c_i, a_{i,i-1}, b_i)$, whether it is its step's first and last, and its step's
    start time."""
    c, a = _chain_coefficients(tableau)
    h = t1 / n_steps
    per_stage = [(c[i], a[i], tableau.b[i]) for i in range(len(tableau.b))]
    coefficients = jnp.asarray(per_stage * n_steps, dtype).T
    first = jnp.asarray([i == 0 for i in range(len(per_stage))] * n_steps)
    last = jnp.asarray([i == len(per_stage) - 1 for i in range(len(per_stage))] * n_steps)
    step_start = jnp.repeat(jnp.arange(n_steps, dtype=dtype) * h, len(per_stage))
    return h, (tuple(coefficients), first, last, step_start)


def _chain_stage(field, args, h):
    """One stage of a chain tableau as the body of a ``lax.scan`` over :func:`_stage_schedule`:
    it carries y at its step's start, the previous stage and the weighted sum of the step's
    stages so far, and outputs the state it evaluated ``field`` at."""

    def stage(carry, inputs):
        y_step, k_previous, weighted = carry
        (c_i, a_i, b_i), is_first, is_last, t_step = inputs
        y_in = jax.tree.map(lambda y, k: y + h * (a_i * k), y_step, k_previous)
        k = field(t_step + c_i * h, y_in, args)
        weighted = jax.tree.map(
            lambda total, k_: jnp.where(is_first, b_i * k_, total + b_i * k_), weighted, k
        )
        y_next = jax.tree.map(
            lambda y, total: jnp.where(is_last, y + h * total, y), y_step, weighted
        )
        return (y_next, k, weighted), y_in

    return stage


def stage_loop_solve(tableau: Tableau, field, y0, args, t1, n_steps: int):
    """What :func:`fixed_step_solve` computes with :class:`UnrolledERK` of a chain ``tableau``
    (:attr:`Tableau.chain`), the ``n_steps`` x stages evaluations of ``field`` run as one
    ``lax.scan``: the same arithmetic in the same order, to rounding (the time of a stage is
    $t_0 + c_i h$ with $h$ = ``t1 / n_steps``).

    Each stage is checkpointed, so that reverse mode recomputes one stage's intermediates just
    before it transposes them and keeps only the carries (y at the step's start, the last
    stage, the weighted sum of the stages).
    """
    h, schedule = _stage_schedule(tableau, t1, n_steps, jax.tree.leaves(y0)[0].dtype)
    chain_stage = _chain_stage(field, args, h)

    @functools.partial(jax.checkpoint, prevent_cse=False)
    def stage(carry, inputs):
        return chain_stage(carry, inputs)[0], None

    zeros = jax.tree.map(jnp.zeros_like, y0)
    (y, _, _), _ = jax.lax.scan(stage, (y0, zeros, zeros), schedule)
    return y


def solve_keeping_stage_inputs(tableau: Tableau, field, y0, args, t1, n_steps: int):
    """``(y(t1), stage_inputs)``: what :func:`stage_loop_solve` computes, and the state each
    stage evaluated ``field`` at, stacked along a leading axis (steps x stages, in order), for
    :func:`stage_pullback`. The stages run in one ``lax.scan``, as there: with one copy of
    ``field`` rather than one per stage, the tuning's 32-bit gradient compiles faster."""
    h, schedule = _stage_schedule(tableau, t1, n_steps, jax.tree.leaves(y0)[0].dtype)
    zeros = jax.tree.map(jnp.zeros_like, y0)
    (y, _, _), stage_inputs = jax.lax.scan(
        _chain_stage(field, args, h), (y0, zeros, zeros), schedule
    )
    return y, stage_inputs


def stage_pullback(tableau: Tableau, field, stage_inputs, args, t1, n_steps: int, cotangent):
    r"""``(cotangent of y0, cotangent of args)`` of :func:`solve_keeping_stage_inputs`'s
    $y(t_1)$, given the ``cotangent`` of $y(t_1)$ and the ``stage_inputs`` it kept.

    The stages transposed in one ``lax.scan`` from the last to the first: each transposes the
    linearisation of ``field`` at its kept input (one evaluation recomputed), so no step is
    recomputed from its start, and the program holds one copy of the vector field's VJP. With
    $Y_i = y_0 + h a_{i,i-1} k_{i-1}$, $k_i = f(Y_i)$ and $y_1 = y_0 + h \sum_i b_i k_i$:
    $ar k_i = h b_i ar y_1 + h a_{i+1,i} ar Y_{i+1}$, $ar Y_i = (\partial f/\partial
    y)^T ar k_i$ and $ar y_0 = ar y_1 + \sum_i ar Y_i$. The arithmetic runs in the dtype
    of ``stage_inputs``, which ``args`` and ``cotangent`` must share; non-floating leaves of
    ``args`` get ``float0`` cotangents.
    """
    dtype = jax.tree.leaves(stage_inputs)[0].dtype
    h, schedule = _stage_schedule(tableau, t1, n_steps, dtype)
    leaves, treedef = jax.tree.flatten(args)
    inexact = [jnp.issubdtype(leaf.dtype, jnp.inexact) for leaf in leaves]

    def args_of(floats):
        floats = iter(floats)
        return treedef.unflatten([next(floats) if f else x for x, f in zip(leaves, inexact)])

    floats = [x for x, f in zip(leaves, inexact) if f]

    def transposed_stage(carry, inputs):
        # cotangents of the stage's outputs: y after it (y1 past a step's last stage), its
        # k, and the weighted sum of the step's stages so far; and of args so far
        ct_y, ct_k, ct_weighted, ct_floats = carry
        ((c_i, a_i, b_i), is_first, is_last, t_step), y_in = inputs
        ct_weighted = jax.tree.map(lambda w, y: jnp.where(is_last, h * y, w), ct_weighted, ct_y)
        ct_k = jax.tree.map(lambda k, w: k + b_i * w, ct_k, ct_weighted)
        _, field_pullback = jax.vjp(
            lambda y, fl: field(t_step + c_i * h, y, args_of(fl)), y_in, floats
        )
        ct_y_in, ct_floats_stage = field_pullback(ct_k)
        ct_y = jax.tree.map(operator.add, ct_y, ct_y_in)
        ct_k_previous = jax.tree.map(lambda y: h * (a_i * y), ct_y_in)
        ct_floats = jax.tree.map(operator.add, ct_floats, ct_floats_stage)
        return (ct_y, ct_k_previous, ct_weighted, ct_floats), None

    zeros = jax.tree.map(jnp.zeros_like, cotangent)
    (ct_y0, _, _, ct_floats), _ = jax.lax.scan(
        transposed_stage,
        (cotangent, zeros, zeros, jax.tree.map(jnp.zeros_like, floats)),
        (schedule, stage_inputs),
        reverse=True,
    )
    ct_floats = iter(ct_floats)
    ct_args = [
        next(ct_floats) if f else np.zeros(x.shape, jax.dtypes.float0)
        for x, f in zip(leaves, inexact)
    ]
    return ct_y0, treedef.unflatten(ct_args)


class AbstractMethod(eqx.Module):
    """A Runge-Kutta method of the closed loop: its tableau (fixed steps, :class:`UnrolledERK`),
    its order, and diffrax's adaptive solver of the same tableau (None: no error estimate)."""

    tableau: eqx.AbstractClassVar[Tableau]
    order: eqx.AbstractClassVar[int]
    adaptive: eqx.AbstractClassVar[type[diffrax.AbstractAdaptiveSolver] | None]

    def fixed_step_solver(self) -> UnrolledERK:
        return UnrolledERK(self.tableau, self.order)


class Euler(AbstractMethod):
    """Forward Euler, order 1 (no error estimate)."""

    tableau: ClassVar[Tableau] = EULER_TABLEAU
    order: ClassVar[int] = 1
    adaptive: ClassVar[None] = None


class Heun(AbstractMethod):
    """Heun's method, order 2, with diffrax's embedded Euler estimate."""

    tableau: ClassVar[Tableau] = Tableau.of(diffrax.Heun.tableau)
    order: ClassVar[int] = 2
    adaptive: ClassVar[type] = diffrax.Heun


class Bosh3(AbstractMethod):
    """Bogacki-Shampine, order 3."""

    tableau: ClassVar[Tableau] = Tableau.of(diffrax.Bosh3.tableau)
    order: ClassVar[int] = 3
    adaptive: ClassVar[type] = diffrax.Bosh3


class RK4(AbstractMethod):
    """The classical Runge-Kutta method, order 4 (no error estimate): the paper's runs."""

    tableau: ClassVar[Tableau] = RK4_TABLEAU
    order: ClassVar[int] = 4
    adaptive: ClassVar[None] = None


class Tsit5(AbstractMethod):
    """Tsitouras' 5(4) method."""

    tableau: ClassVar[Tableau] = Tableau.of(diffrax.Tsit5.tableau)
    order: ClassVar[int] = 5
    adaptive: ClassVar[type] = diffrax.Tsit5


class Dopri5(AbstractMethod):
    """Dormand-Prince 5(4)."""

    tableau: ClassVar[Tableau] = Tableau.of(diffrax.Dopri5.tableau)
    order: ClassVar[int] = 5
    adaptive: ClassVar[type] = diffrax.Dopri5


class Dopri8(AbstractMethod):
    """Dormand-Prince 8(7)."""

    tableau: ClassVar[Tableau] = Tableau.of(diffrax.Dopri8.tableau)
    order: ClassVar[int] = 8
    adaptive: ClassVar[type] = diffrax.Dopri8
