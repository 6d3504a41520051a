r"""The tuning objective: a risk measure of a tracking cost over noise seeds and initial errors.

Per trajectory the cost is

$$c = J_{\text{cost}} + \sum_j w_j J_j + \rho\,(t_f - t_s),$$

each $J$ integrated up to the survival time $t_s$ (the divergence time, or $t_f$ when the
trajectory did not diverge: :data:`~quadjax.simulation.metrics.COST_TERMS`), and $\rho$ the
``divergence_penalty``, a cost per second of horizon lost. A diverged trajectory therefore has a
finite cost, larger the earlier it diverged. Its derivative with respect to the gains is that of
the tracking error it accumulated before diverging ($t_s$ is a sample time: piecewise constant);
the penalty's value is what pushes CMA-ES, and the risk measure's mean, away from divergence.

Over a minibatch of $n$ trajectories the objective is the mean of $c$, its CVaR at level
$\alpha$ (the mean of the $\lceil \alpha n\rceil$ largest costs) or its $q$-quantile.

The gradient is taken through the fixed-step solve in reverse mode (``jax.grad``, the
default) or forward mode (``jax.jacfwd``: one tangent per free gain, pushed along with the
solve). Reverse mode differentiates the loop with the adjoint of :data:`ADJOINTS` that the
tuning file's ``adjoint_precision`` names (:mod:`quadjax.simulation.adjoint`): with 32 (the
default), :class:`~quadjax.simulation.adjoint.KeepStageInputs` in 32 bits, the forward pass
keeping every stage's input and the reverse pass transposing the stages from them, while the
value and the trajectory stay 64-bit; with 64,
:class:`~quadjax.simulation.adjoint.RecomputePeriods` with its stages in a loop. Their cost and
their difference are measured in docs/performance.md. Forward mode keeps the stages unrolled,
which is faster there. Where the steps are adaptive or the tableau not a chain, reverse mode
checkpoints each period in 64 bits. The gradient's programs compile with
:data:`COMPILER_OPTIONS`.

When the configured switching law is ``sign`` or ``sat``, the gradient is taken through
``tanh(k0 sigma)`` instead, with ``k0`` capped at ``smoothing.k0_max`` (the derivative of
``sign`` is zero, and a steep boundary layer makes it explosive); every reported cost (training
CMA-ES, validation, test) uses the configured controller.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..analysis.success import CRITERION_INPUTS
from ..config.study import Study
from ..engine.batching import in_sub_batches, over_devices, sub_batch_size
from ..engine.compile import kept_module
from ..engine.randomness import draw_trajectory, drawn_values, initial_error_weights
from ..model.controller import Saturation, Sign, Tanh
from ..simulation.adjoint import AbstractAdjoint, KeepStageInputs, RecomputePeriods
from ..simulation.loop import simulate_batch
from ..simulation.metrics import COST_TERMS
from ..simulation.spec import ClosedLoopParams, SimSpec
from .gains import GainMap

NEEDS_SMOOTHING = (Sign, Saturation)  # switching laws the gradient is taken through tanh for


def aggregate(costs, risk) -> jax.Array:
    """The risk measure of a batch of costs: ``"mean"``, ``("cvar", alpha)`` or ``("quantile", q)``."""
    kind, level = risk
    if kind == "mean":
        return jnp.mean(costs)
    if kind == "cvar":
        worst = max(1, math.ceil(level * costs.shape[0]))
        return jnp.mean(jnp.sort(costs)[-worst:])
    return jnp.quantile(costs, level)


def needs_smoothing(spec: SimSpec) -> bool:
    """Whether the spec's switching law is ``sign`` or ``sat`` (:data:`NEEDS_SMOOTHING`)."""
    return isinstance(spec.controller.switching, NEEDS_SMOOTHING)


def gradient_spec(spec: SimSpec) -> SimSpec:
    """The spec the gradient is taken through: ``sign``/``sat`` smoothed to ``tanh``."""
    if needs_smoothing(spec):
        controller = dataclasses.replace(spec.controller, switching=Tanh())
        return dataclasses.replace(spec, controller=controller)
    return spec


OUTCOMES = (
    *(f"{term}_survived" for term in COST_TERMS),
    "survival_time",
    *CRITERION_INPUTS,
    "divergence_reason",
)


@dataclasses.dataclass(frozen=True)
class Cost:
    """The objective's static settings (hashable: a static argument of the compiled functions)."""

    cost: str = "ise_position"
    weights: tuple[tuple[str, float], ...] = ()
    divergence_penalty: float = 20.0
    risk: tuple[str, float | None] = ("mean", None)
    k0_max: float = 20.0  # cap of k0 in the smoothed gradient

    @classmethod
    def of(cls, objective, smoothing) -> Cost:
        """From a tuning file's ``objective`` and ``smoothing`` sections."""
        return cls(
            cost=objective.cost,
            weights=tuple(sorted(objective.weights.items())),
            divergence_penalty=objective.divergence_penalty,
            risk=objective.risk_measure,
            k0_max=smoothing.k0_max,
        )


class Stream(eqx.Module):
    """A seed stream's numeric inputs (traced: validation and test share one compilation)."""

    params: ClosedLoopParams  # the scenario's, one trajectory (no batch axis)
    error_bounds: jax.Array  # (2,): initial-error magnitude drawn in [lo, hi]
    error_weights: jax.Array  # (12,)
    key: jax.Array  # the stream's key (its seed), as raw key data (uint32)
    randomize_error: bool = eqx.field(static=True)
    draws: tuple = eqx.field(static=True, default=())  # the randomize: section's draws

    @classmethod
    def of(cls, study: Study) -> Stream:
        return cls(
            params=study.scenarios[0].params(),
            error_bounds=jnp.asarray(study.error_bounds[0]),
            error_weights=jnp.asarray(initial_error_weights(study), float),
            key=jax.random.key_data(jax.random.key(study.config.seed)),
            randomize_error=study.config.initial_error is not None,
            draws=study.draws,
        )


def trajectory_cost(metrics: dict, cost: Cost, t_final: float):
    """The cost $c$ of each trajectory (module docstring) from its survived cost terms."""
    value = metrics[f"{cost.cost}_survived"]
    for term, weight in cost.weights:
        if weight:
            value = value + weight * metrics[f"{term}_survived"]
    return value + cost.divergence_penalty * (t_final - metrics["survival_time"])


def _outcomes(z, seed_index, stream: Stream, gains: GainMap, spec: SimSpec, cost: Cost, smooth):
    """One trajectory per row of ``z`` (n, size) with its seed index, split over the devices and
    run in sub-batches: ``{name: (n,)}`` of :data:`OUTCOMES` and the drawn parameters."""
    params0 = stream.params
    if smooth and needs_smoothing(spec):
        k0 = jnp.minimum(params0.controller.k0, cost.k0_max)
        params0 = eqx.tree_at(lambda p: p.controller.k0, params0, k0)
    if smooth:
        spec = gradient_spec(spec)

    def outcomes(z, seed_index):
        params = jax.vmap(lambda row: gains.apply(params0, row))(z)
        params, keys = jax.vmap(
            lambda p, i: draw_trajectory(
                p, stream.error_bounds, i, jax.random.wrap_key_data(stream.key),
                stream.error_weights,
                stream.randomize_error,
                draws=stream.draws,
            )
        )(params, seed_index)  # fmt: skip
        metrics = simulate_batch(params, keys, spec).metrics
        return {**{name: metrics[name] for name in OUTCOMES}, **drawn_values(params, stream.draws)}

    return over_devices(in_sub_batches(outcomes))(z, seed_index)


def objective(z, seed_index, stream: Stream, gains: GainMap, spec: SimSpec, cost: Cost):
    """``(value, outcomes)``: the risk measure of the cost of gains ``z`` over the trajectories
    ``seed_index``, through the smoothed gradient spec."""
    rows = jnp.broadcast_to(z, (seed_index.shape[0], z.shape[0]))
    out = _outcomes(rows, seed_index, stream, gains, spec, cost, smooth=True)
    return aggregate(trajectory_cost(out, cost, spec.t_final), cost.risk), out


ADJOINTS: dict[int, AbstractAdjoint] = {
    32: KeepStageInputs(dtype="float32"),
    64: RecomputePeriods(stage_loop=True),
}
"""A tuning file's ``adjoint_precision`` -> the adjoint reverse mode differentiates the loop with."""


@functools.partial(jax.jit, static_argnames=("gains", "spec", "cost", "mode", "adjoint"))
def value_and_gradient(z, seed_index, stream: Stream, *, gains, spec, cost, mode, adjoint):
    """``(value, gradient, outcomes)`` of :func:`objective` in forward or reverse mode, reverse
    mode differentiating the loop with ``adjoint`` (:data:`ADJOINTS`)."""
    if mode == "forward":
        gradient, (value, out) = jax.jacfwd(
            lambda z_: (lambda v, o: (v, (v, o)))(
                *objective(z_, seed_index, stream, gains, spec, cost)
            ),
            has_aux=True,
        )(z)
    elif mode == "reverse":
        (value, out), gradient = jax.value_and_grad(objective, has_aux=True)(
            z, seed_index, stream, gains, dataclasses.replace(spec, adjoint=adjoint), cost
        )
    else:
        raise ValueError(f"gradient mode must be 'forward' or 'reverse', not {mode!r}")
    return value, gradient, out


@functools.partial(jax.jit, static_argnames=("gains", "spec", "cost"))
def evaluate(z_rows, seed_index, stream: Stream, *, gains, spec, cost):
    """``(costs, outcomes)`` with the configured controller, one trajectory per row of
    ``z_rows`` (candidates x seeds, flattened by the caller)."""
    out = _outcomes(z_rows, seed_index, stream, gains, spec, cost, smooth=False)
    return trajectory_cost(out, cost, spec.t_final), out


# XLA options of a kept program, by the name of its function and by platform. On a CPU, XLA's
# loop emitters compile and run the reverse-mode gradient faster than its fusion emitters, its
# default (docs/performance.md). The solve that evaluates gains keeps XLA's defaults, and with
# them the results of the studies.
COMPILER_OPTIONS = {"value_and_gradient": {"cpu": {"xla_cpu_use_fusion_emitters": False}}}


def compiler_options(fn: Callable) -> dict | None:
    """The :data:`COMPILER_OPTIONS` of ``fn`` on the local devices' platform (None: XLA's)."""
    return COMPILER_OPTIONS.get(fn.__name__, {}).get(jax.local_devices()[0].platform)


def kept(fn: Callable, **static) -> Callable:
    """``fn`` (:func:`value_and_gradient` or :func:`evaluate`) with its static arguments bound,
    compiled once per shape of its inputs as a kept ``jax.export`` module
    (:func:`quadjax.engine.compile.kept_module`) with its :data:`COMPILER_OPTIONS`: with the
    compilation cache on, a second run skips tracing, which for the reverse-mode gradient is
    most of its start-up."""
    identity = (fn.__name__, *sorted((name, repr(value)) for name, value in static.items()))

    def call(*args):
        leaves, treedef = jax.tree.flatten(args)
        shapes = tuple((np.shape(leaf), np.dtype(leaf.dtype)) for leaf in leaves)
        key = (identity, sub_batch_size(), str(treedef), shapes)
        if key not in _PROGRAMS:
            _PROGRAMS[key] = kept_module(
                lambda: functools.partial(fn, **static), args, key[:2], compiler_options(fn)
            )
        return _PROGRAMS[key](*leaves)

    return call


_PROGRAMS: dict = {}  # kept programs of this process, shared by every caller of `kept`


def seed_block(start: int, n: int) -> np.ndarray:
    """Seed indices ``start .. start + n - 1`` (a minibatch or a held-out set)."""
    return np.arange(start, start + n, dtype=np.int64)
