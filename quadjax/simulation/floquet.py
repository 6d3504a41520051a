r"""The closed loop's one-period map about the reached reference, and its linearisation.

Over one sensor period $T$, noise-free, the closed loop (plant, observer with its Riccati state,
controller with its dynamic extension and own states, actuators) maps its state at $t_k$ to its
state at $t_{k+1}$: $x_{k+1} = F(x_k)$, with the same fixed steps the study's kernel takes
(:func:`~quadjax.simulation.loop.integrate_period`). For a set-point reference $F$ does not depend
on $k$. At an equilibrium $x^* = F(x^*)$ at the reference (the vehicle there at rest, the estimate
exact, the Riccati state at its stationary value), the spectral radius $\rho$ of the Jacobian
$J = \partial F / \partial x\,(x^*)$ (its Floquet multipliers, by autodiff) decides local
stability: $\rho < 1$ means $x^*$ is a locally exponentially stable fixed point of the simulated
sampled-data loop, every small enough perturbation decaying like $\rho^k$, i.e. at the rate
$\ln(\rho)/T$ per second. The claim covers neither noise nor finite perturbations.

State coordinates: every leaf of the state flattened, a square matrix leaf (a Riccati or
covariance state, symmetric) by its upper triangle, so that antisymmetric directions (which the
symmetric vector field leaves constant) do not count as neutral modes.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model.plant import measured_output
from ..model.reference import reference_derivatives
from .loop import initial_state, integrate_period
from .spec import ClosedLoopParams, ClosedLoopState, PeriodInputs, SimSpec


def _is_matrix(leaf) -> bool:
    return leaf.ndim == 2 and leaf.shape[0] == leaf.shape[1] > 1


def flatten_state(state: ClosedLoopState) -> jax.Array:
    """The state as one vector (square matrix leaves by their upper triangles)."""
    parts = []
    for leaf in jax.tree.leaves(state):
        if _is_matrix(leaf):
            parts.append(leaf[jnp.triu_indices(leaf.shape[0])])
        else:
            parts.append(jnp.ravel(leaf))
    return jnp.concatenate(parts)


def unflatten_state(vector: jax.Array, like: ClosedLoopState) -> ClosedLoopState:
    """The inverse of :func:`flatten_state`, shaped as ``like`` (matrices made symmetric)."""
    leaves, treedef = jax.tree.flatten(like)
    out, start = [], 0
    for leaf in leaves:
        if _is_matrix(leaf):
            n = leaf.shape[0]
            rows, cols = np.triu_indices(n)
            size = len(rows)
            upper = jnp.zeros((n, n), vector.dtype).at[rows, cols].set(vector[start : start + size])
            out.append(upper + jnp.triu(upper, 1).T)
        else:
            size = leaf.size
            out.append(vector[start : start + size].reshape(leaf.shape))
        start += size
    return jax.tree.unflatten(treedef, out)


def one_period_map(params: ClosedLoopParams, spec: SimSpec) -> Callable:
    """$F$: the noise-free closed loop over one sensor period, one trajectory's state to the next
    (what :func:`~quadjax.simulation.loop.simulate_batch` does between two samples; no divergence
    check)."""

    def step(state: ClosedLoopState) -> ClosedLoopState:
        batched = jax.tree.map(lambda leaf: leaf[..., None], (state, params))
        state_b, params_b = batched
        held_output = measured_output(state_b.X)  # noise-free: Y(t_k)
        inputs = PeriodInputs(jnp.zeros((), state.X.dtype), jnp.zeros_like(held_output), None)
        final, _ = integrate_period(state_b, inputs, params_b, held_output, spec)
        return jax.tree.map(lambda leaf: leaf[..., 0], final)

    return step


def reference_start(params: ClosedLoopParams, spec: SimSpec) -> ClosedLoopState:
    """The loop's state with the vehicle at rest at the set point and the estimate exact (the
    Riccati state at its initial value): where the search for the equilibrium starts."""
    xi_ref, psi_ref = reference_derivatives(0.0, params.reference, spec.reference)
    X = jnp.zeros(12, params.X0.dtype).at[0:3].set(xi_ref[0]).at[8].set(psi_ref[0])
    at_reference = eqx.tree_at(lambda p: (p.X0, p.X_hat0), params, (X, X))
    return initial_state(at_reference, spec)


class Linearisation(eqx.Module):
    """The equilibrium found and the one-period map's Jacobian there (one grid point)."""

    state: ClosedLoopState  # x*, F(x*) = x* to the residual
    jacobian: jax.Array  # dF/dx at x*, in flatten_state's coordinates
    residual: jax.Array  # max |F(x*) - x*|
    reference_offset: (
        jax.Array
    )  # |xi* - xi_d| + |psi* - psi_d|: the equilibrium is at the reference


def linearise(params: ClosedLoopParams, spec: SimSpec, settle_periods: int,
              newton_steps: int = 8, hold_reference=False) -> Linearisation:  # fmt: skip
    """Find the equilibrium at the reference and linearise the one-period map about it.

    From :func:`reference_start`, ``settle_periods`` periods of $F$ (the Riccati state settles),
    then ``newton_steps`` Newton steps on $F(x) = x$ with the autodiff Jacobian. Where the loop
    has no equilibrium at the reference (a model mismatch, a constant force the law does not
    reject), the search drifts off it: ``reference_offset`` says so.

    With ``hold_reference`` (traced) the settle keeps every vector leaf of the state (plant,
    estimate, controller states) at the reference and lets only the matrix leaves (the Riccati
    or covariance state) evolve: the search then finds the equilibrium at the reference where
    the loop has one but is driven away from it (rounding grows along an unstable mode, as at a
    step where the sliding mode's linear rate leaves the solver's stability region).
    """
    step = one_period_map(params, spec)
    start = reference_start(params, spec)

    def settle(_, state):
        moved = step(state)
        return jax.tree.map(
            lambda new, old: new if _is_matrix(new) else jnp.where(hold_reference, old, new),
            moved, start,
        )  # fmt: skip

    # a traced count (a while loop): every settle length shares one compiled program
    state = jax.lax.fori_loop(0, settle_periods, settle, start)
    like = state

    def F(vector):
        return flatten_state(step(unflatten_state(vector, like)))

    def with_value(x):
        value = F(x)
        return value, value

    def newton(i, carry):
        # F and its Jacobian from one forward-mode pass; the last pass only evaluates (the
        # program holds one copy of the map's JVP)
        x, _, _ = carry
        J, value = jax.jacfwd(with_value, has_aux=True)(x)
        step = jnp.linalg.solve(J - jnp.eye(len(x), dtype=x.dtype), value - x)
        return jnp.where(i < newton_steps, x - step, x), J, value

    x0 = flatten_state(state)
    empty = (x0, jnp.zeros((len(x0), len(x0)), x0.dtype), x0)
    x, J, value = jax.lax.fori_loop(0, newton_steps + 1, newton, empty)
    equilibrium = unflatten_state(x, like)
    xi_ref, psi_ref = reference_derivatives(0.0, params.reference, spec.reference)
    X = equilibrium.X
    offset = jnp.linalg.norm(X[0:3] - xi_ref[0]) + jnp.abs(X[8] - psi_ref[0])
    return Linearisation(equilibrium, J, jnp.max(jnp.abs(value - x)), offset)


def map_of_flat(params: ClosedLoopParams, spec: SimSpec, like: ClosedLoopState,
                periods: int = 1) -> Callable:  # fmt: skip
    """$F^{periods}$ (``periods`` periods of the loop) in :func:`flatten_state`'s coordinates."""
    step = one_period_map(params, spec)

    def mapped(vector):
        state = unflatten_state(vector, like)
        state = jax.lax.fori_loop(0, periods, lambda _, s: step(s), state)
        return flatten_state(state)

    return mapped


_linearise_point = jax.jit(linearise, static_argnums=(1,))


def linearise_batch(params: ClosedLoopParams, spec: SimSpec, settle_periods,
                    hold_reference=False) -> Linearisation:  # fmt: skip
    """:func:`linearise` of a batch of points (a leading axis on every leaf), stacked.

    Each point runs one compiled single-point program, one per ``spec`` whatever the batch size
    (``settle_periods`` and ``hold_reference`` are traced): a vmapped Jacobian traces several
    times slower, and a batched program would compile again for every batch size, while the
    certificate's run time is small beside its compilation."""
    size = len(jax.tree.leaves(params)[0])
    found = [
        _linearise_point(
            jax.tree.map(lambda leaf, i=i: leaf[i], params),
            spec,
            settle_periods,
            hold_reference=hold_reference,
        )
        for i in range(size)
    ]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *found)


@partial(jax.jit, static_argnums=(2,))
def map_rows(vectors, params: ClosedLoopParams, spec: SimSpec, like: ClosedLoopState, periods):
    """$F^{periods}$ of each row of ``vectors`` (one point's ``params``; ``like`` gives the state's
    structure; ``periods`` is traced, so that every level set shares one program)."""
    return jax.vmap(map_of_flat(params, spec, like, periods))(vectors)


def contracting_periods(jacobian: np.ndarray, factor: float = 0.5, most: int = 4096) -> int:
    r"""The fewest periods $N$ with $\|J^N\|_2 \le$ ``factor`` (at most ``most``): over $N$
    periods the linear map contracts every direction, transients of a non-normal $J$ included."""
    power = np.eye(len(jacobian))
    for n in range(1, most + 1):
        power = jacobian @ power
        if np.linalg.norm(power, 2) <= factor:
            return n
    return most


def lyapunov_matrix(jacobian: np.ndarray) -> np.ndarray:
    """$S$ with $M^T S M - S = -I$ for $M$ = ``jacobian``: $V(\\delta) = \\delta^T S \\delta$
    decreases along the linear map (exists, positive definite, where $\\rho(M) < 1$)."""
    from scipy.linalg import solve_discrete_lyapunov

    S = solve_discrete_lyapunov(np.asarray(jacobian).T, np.eye(len(jacobian)))
    return 0.5 * (S + S.T)


def plant_block(like: ClosedLoopState) -> np.ndarray:
    """The indices of the plant's state X in :func:`flatten_state`'s coordinates."""
    marked = jax.tree.map(lambda leaf: np.zeros(leaf.shape), like)
    marked = eqx.tree_at(lambda s: s.X, marked, np.ones(12))
    return np.flatnonzero(np.asarray(flatten_state(jax.tree.map(jnp.asarray, marked))))


def level_set_estimate(batched_map: Callable, x_star: np.ndarray, S: np.ndarray,
                       plant: np.ndarray, radii: np.ndarray, directions: int = 64,
                       seed: int = 0, group: int = 6) -> tuple[float, float, float]:  # fmt: skip
    r"""The largest sublevel set $\{V \le c\}$ of $V(\delta) = \delta^T S \delta$ on which a
    sampled check finds the nonlinear map ``batched_map`` (the loop over $N$ periods, $S$ from
    its Jacobian) decreasing $V$: returns $(c, r, r_0)$, $r$ the radius of the largest ball of
    plant-state offsets (all else at $x^*$) inside it and $r_0$ that of the smallest level that
    passed; (0, 0, NaN) where none of the levels passes.

    The levels are those whose plant radius is each of ``radii`` (increasing); on each,
    ``directions`` points uniformly on the level surface $V = c$ are mapped by
    ``batched_map`` (rows of states to rows of states), and the level passes if every one is
    finite with $V(F(x^* + \delta) - x^*) < V(\delta)$. The estimate is the last level of an
    unbroken run of passes from the first level that passes (tried ``group`` levels at a time,
    up to the first failure after it): a sampled estimate, never a proof. Levels below the
    first pass fail by rounding: for a smooth map the ratio tends to the linear map's, below 1,
    as $c \to 0$, and a failure that the larger levels do not repeat is the arithmetic's, not
    the map's (at Θ = 32 a floor near $10^{-9}$ in $V$: ``studies/level_set_rounding.py``);
    $r_0$ says where the check's resolution begins.
    """
    rng = np.random.default_rng(seed)
    lower = np.linalg.cholesky(S)  # S = L L^T
    largest = np.linalg.eigvalsh(S[np.ix_(plant, plant)])[-1]
    unit = rng.standard_normal((directions, len(x_star)))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    along = np.linalg.solve(lower.T, unit.T).T  # u^T L^-1 S L^-T u = 1
    levels = np.asarray(radii) ** 2 * largest
    first = last = None  # the first level that passes, the last of its unbroken run
    for start in range(0, len(levels), group):  # a few levels at a time, up to a failure
        chunk = levels[start : start + group]
        # a short last group is padded with its last level: one batch shape, one program
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], group - len(chunk))])
        deltas = np.concatenate([np.sqrt(c) * along for c in padded])
        mapped = np.asarray(batched_map(x_star + deltas)) - x_star
        before = np.einsum("ni,ij,nj->n", deltas, S, deltas)
        after = np.einsum("ni,ij,nj->n", mapped, S, mapped)
        passes = (np.isfinite(after) & (after < before)).reshape(group, directions).all(1)
        passes = passes[: len(chunk)]
        if first is None and passes.any():
            first = start + int(np.argmax(passes))
        if first is not None:
            rest = passes[max(first - start, 0) :]
            if rest.all():
                last = start + len(chunk) - 1
            else:
                last = max(first, start) + int(np.argmin(rest)) - 1
                break
    if first is None:
        return 0.0, 0.0, float("nan")
    return float(levels[last]), float(radii[last]), float(radii[first])
