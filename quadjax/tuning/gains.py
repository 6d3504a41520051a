r"""The free gains of a tuning run and the bounded map that keeps them admissible.

The optimisers move an unconstrained vector $z \in \mathbb R^n$; every gain is a function of it
that cannot leave its bounds $[l, h]$:

- bounds of one sign (every gain here: $\Theta$, $k$ and $k_0$ positive, poles negative) map on a
  log scale, $v = s\,\exp\big(\log|l| + (\log|h| - \log|l|)\,\varsigma(z)\big)$ with
  $\varsigma$ the logistic function and $s$ the bounds' sign;
- the result is clipped to $[l, h]$, so rounding of ``exp(log(.))`` cannot step past a bound.

Positive gains stay positive, and the sliding surfaces are built from real negative poles,
$p^3 + \lambda_3 p^2 + \lambda_2 p + \lambda_1 = \prod_i (p - p_i)$, so $\lambda$ is Hurwitz
for every $z$ (tested with arbitrary vectors in ``tests/tuning/test_gains.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..config.files import ConfigError
from ..config.scenario import Scenario, section_settings
from ..model.controller import lambdas_from_poles
from ..simulation.spec import ClosedLoopParams

# Keys that set the sliding surfaces through their poles (the lambdas are derived).
POLE_KEYS = {"controller.poles_xi": 3, "controller.pole_psi": 1}
GAIN_SECTIONS = ("observer", "controller")


def _signed_keys(bound: str) -> list[str]:
    return [
        f"{section}.{key}"
        for section in GAIN_SECTIONS
        for key, (_, _, declared) in section_settings(section).items()
        if declared.bounds.get(bound) == 0 and declared.yaml_type is float
    ]


def negative_keys() -> list[str]:
    """The free keys whose values are negative: the poles of the sliding dynamics (and the
    integral surface's added poles)."""
    return [*_signed_keys("lt"), *POLE_KEYS]


def tunable_keys() -> list[str]:
    """Every key that may be free: positive observer and controller gains, and the poles."""
    return [*_signed_keys("gt"), *negative_keys()]


BOUND_MARGIN = 0.01
"""A tuned gain within this fraction of a bound's value of that bound is flagged as at it."""


@dataclass(frozen=True)
class FreeGain:
    """One free key with its bounds; ``size`` entries of ``z`` (3 for ``poles_xi``)."""

    key: str
    low: float
    high: float
    size: int = 1

    def value(self, z):
        """The gain(s) for the unconstrained ``z`` (shape ``(size,)``), inside [low, high]."""
        sign = 1.0 if self.low > 0 else -1.0
        log_low, log_high = np.log(abs(self.low)), np.log(abs(self.high))
        magnitude = jnp.exp(log_low + (log_high - log_low) * jax.nn.sigmoid(z))
        return jnp.clip(sign * magnitude, self.low, self.high)

    def coordinate(self, value) -> np.ndarray:
        """The ``z`` that maps to ``value`` (the inverse of :meth:`value` inside the bounds)."""
        value = np.broadcast_to(np.asarray(value, float), (self.size,))
        log_low, log_high = np.log(abs(self.low)), np.log(abs(self.high))
        fraction = (np.log(np.abs(value)) - log_low) / (log_high - log_low)
        fraction = np.clip(fraction, 1e-9, 1 - 1e-9)
        return np.log(fraction) - np.log1p(-fraction)


def parse_free(free: Mapping[str, list[float]], source: str) -> tuple[FreeGain, ...]:
    """Validate the ``free:`` section: known tunable keys, bounds of one admissible sign."""
    allowed = tunable_keys()
    gains = []
    for key, bounds in free.items():
        where = f"{source}: free.{key}"
        if key not in allowed:
            hint = " (tune the poles instead)" if key.endswith(("lambda_xi", "lambda_psi")) else ""
            raise ConfigError(f"{where}: not a tunable gain{hint}; tunable: {', '.join(allowed)}")
        low, high = (float(b) for b in bounds)
        if not low < high:
            raise ConfigError(f"{where}: expected [low, high] with low < high, got {bounds}")
        negative = key in negative_keys()
        if negative and not high < 0:
            raise ConfigError(f"{where}: poles must be negative: both bounds below 0")
        if not negative and not low > 0:
            raise ConfigError(f"{where}: this gain is positive: both bounds above 0")
        gains.append(FreeGain(key, low, high, POLE_KEYS.get(key, 1)))
    if not gains:
        raise ConfigError(f"{source}: free: name at least one gain to tune")
    return tuple(gains)


@dataclass(frozen=True)
class GainMap:
    """Unconstrained vector <-> gains <-> closed-loop parameters and scenario keys (hashable: a
    static argument of the compiled functions)."""

    free: tuple[FreeGain, ...]

    @property
    def offsets(self) -> list[int]:
        return [0, *np.cumsum([g.size for g in self.free]).tolist()]

    @property
    def size(self) -> int:
        return int(self.offsets[-1])

    @property
    def labels(self) -> list[str]:
        """One label per entry of ``z``: the key, with ``[i]`` for a vector key."""
        return [g.key if g.size == 1 else f"{g.key}[{i}]" for g in self.free for i in range(g.size)]

    def values(self, z) -> dict[str, jax.Array]:
        """Key -> gain(s) (shape ``(size,)``) for the vector ``z``."""
        return {
            g.key: g.value(z[self.offsets[i] : self.offsets[i + 1]])
            for i, g in enumerate(self.free)
        }

    def coordinates(self, values: Mapping[str, object]) -> np.ndarray:
        """The vector ``z`` for gains given as key -> value(s)."""
        return np.concatenate([g.coordinate(values[g.key]) for g in self.free])

    def start(self, scenario: Scenario) -> dict[str, np.ndarray]:
        """The scenario's own values of the free keys."""
        out = {}
        for g in self.free:
            section, key = g.key.split(".")
            out[g.key] = np.broadcast_to(
                np.asarray(getattr(getattr(scenario, section), key), float), (g.size,)
            )
        return out

    def apply(self, params: ClosedLoopParams, z) -> ClosedLoopParams:
        """``params`` (one trajectory's, no batch axis) with the gains of ``z``."""
        for key, value in self.values(z).items():
            section, name = key.split(".")
            if key == "controller.poles_xi":
                lambda_xi, _ = lambdas_from_poles(value, 0.0)
                params = eqx.tree_at(lambda p: p.controller.lambda_xi, params, lambda_xi)
            elif key == "controller.pole_psi":
                params = eqx.tree_at(lambda p: p.controller.lambda_psi, params, -value[0])
            else:
                params = eqx.tree_at(
                    lambda p, s=section, n=name: getattr(getattr(p, s), n), params, value[0]
                )
        return params

    def at_bounds(self, values: Mapping[str, object], within: float = BOUND_MARGIN) -> list[str]:
        """One phrase per gain (entry) of ``values`` within ``within`` of a bound, measured
        in the gain's own units relative to that bound: ``|value - bound| <= within |bound|``."""
        out = []
        for g in self.free:
            entries = np.broadcast_to(np.asarray(values[g.key], float), (g.size,))
            for i, v in enumerate(entries):
                label = g.key if g.size == 1 else f"{g.key}[{i}]"
                for side, bound in (("lower", g.low), ("upper", g.high)):
                    if abs(v - bound) <= within * abs(bound):
                        out.append(f"{label} = {v:.4g} is at its {side} bound {bound:g}")
        return out

    def scenario_changes(self, z) -> dict[str, object]:
        """Dotted scenario keys -> plain values for ``z`` (for ``Scenario.replace``)."""
        out = {}
        for key, value in self.values(jnp.asarray(z)).items():
            value = [float(v) for v in np.asarray(value)]
            out[key] = value if key == "controller.poles_xi" else value[0]
        return out
