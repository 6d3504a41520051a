"""The ``adaptive:`` section of a study: a box of continuous axes whose region is mapped by points
placed where its boundary is (:mod:`quadjax.engine.adaptive`), not by a grid.

```yaml
adaptive:
  axes:                                        # 2 to 5 keys a study can sweep
    observer.theta: {bounds: [0.5, 32], scale: log}
    sensor.noise_std: {bounds: [0, 0.2]}       # scale: linear (the default)
  levels: [0.5, 0.9]                           # success levels each point is decided against
  confidence: 0.95                             # of each point's sequential decision
  budget: 8000                                 # trajectories in all, the initial design included
  resolution: 0.02                             # smallest distance between points, in box units
  initial: 64                                  # points of the space-filling start
n_seeds: 8                                     # seeds of a point's first look
```

A point's coordinates in the box are its *unit coordinates* u in [0, 1]^d: linear axes map
``low + u (high - low)``, log axes ``low (high / low)^u``. :func:`to_values` and
:func:`to_unit` convert between the two.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .files import InvalidKey

MAX_AXES = 5


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class AdaptiveAxis(_Strict):
    """One side of the box: its bounds and whether points spread on it linearly or in log."""

    bounds: Annotated[list[float], Field(min_length=2, max_length=2)]
    scale: Literal["linear", "log"] = "linear"

    @model_validator(mode="after")
    def _ordered(self):
        low, high = self.bounds
        if not low < high:
            raise InvalidKey("bounds", f"must be [low, high] with low < high, got {self.bounds}")
        if self.scale == "log" and low <= 0:
            raise InvalidKey("bounds", f"a log axis needs positive bounds, got {self.bounds}")
        return self


Probability = Annotated[float, Field(gt=0, lt=1)]


class Adaptive(_Strict):
    """An adaptive map: where to place points and when to stop (docs/sweeps.md, "Adaptive
    maps")."""

    axes: dict[str, AdaptiveAxis]
    levels: Annotated[list[Probability], Field(min_length=1)] = [0.5, 0.9]
    confidence: Probability = 0.95
    budget: Annotated[int, Field(ge=1)]  # trajectories in all, the initial design included
    # smallest distance between two points, per axis, in units of the box (one number: all axes)
    resolution: Annotated[float, Field(gt=0, le=0.5)] | dict[str, Annotated[
        float, Field(gt=0, le=0.5)]] = 0.02  # fmt: skip
    initial: Annotated[int, Field(ge=2)] = 64  # points of the space-filling start
    design: Literal["sobol", "lhs"] = "sobol"  # of the start
    batch: Annotated[int, Field(ge=1)] = 32  # new points a round, at most
    max_seeds: Annotated[int, Field(ge=1)] | None = None  # per point (16 n_seeds)
    candidates: Annotated[int, Field(ge=16)] = 4096  # points scored a round (a Sobol pool)

    @model_validator(mode="after")
    def _shape(self):
        if not 2 <= len(self.axes) <= MAX_AXES:
            raise InvalidKey("axes", f"needs 2 to {MAX_AXES} axes, got {len(self.axes)}")
        if len(set(self.levels)) != len(self.levels):
            raise InvalidKey("levels", "a level is given twice")
        if isinstance(self.resolution, dict):
            for key in self.resolution:
                if key not in self.axes:
                    raise InvalidKey(f"resolution.{key}", "not an axis of the box")
        return self

    @property
    def keys(self) -> list[str]:
        return list(self.axes)

    def resolution_vector(self) -> np.ndarray:
        """The resolution of each axis, in units of the box (an axis not named: 0.02)."""
        if isinstance(self.resolution, dict):
            return np.asarray([self.resolution.get(key, 0.02) for key in self.axes])
        return np.full(len(self.axes), float(self.resolution))

    def max_seeds_of(self, n_seeds: int) -> int:
        """The most seeds a point gets, in a study of ``n_seeds`` (a point's first look)."""
        return max(self.max_seeds or 16 * n_seeds, n_seeds)


def to_values(adaptive: Adaptive, unit: np.ndarray) -> dict[str, np.ndarray]:
    """Unit coordinates ``(n, d)`` to each axis's values (``key -> (n,)``)."""
    unit = np.atleast_2d(np.asarray(unit, float))
    values = {}
    for j, (key, axis) in enumerate(adaptive.axes.items()):
        low, high = axis.bounds
        if axis.scale == "log":
            values[key] = low * (high / low) ** unit[:, j]
        else:
            values[key] = low + unit[:, j] * (high - low)
    return values


def to_unit(adaptive: Adaptive, values) -> np.ndarray:
    """Each axis's values (a mapping ``key -> array``) to unit coordinates ``(n, d)``."""
    columns = []
    for key, axis in adaptive.axes.items():
        low, high = axis.bounds
        v = np.asarray(values[key], float).reshape(-1)
        if axis.scale == "log":
            columns.append(np.log(v / low) / np.log(high / low))
        else:
            columns.append((v - low) / (high - low))
    return np.stack(columns, axis=-1)


def space_filling(adaptive: Adaptive, n: int, seed: int, stream: int = 0) -> np.ndarray:
    """``n`` points of a scrambled Sobol (or Latin-hypercube) design in the unit box: stream 0
    is the initial design, stream r the candidates of round r (deterministic for a seed)."""
    from scipy.stats import qmc

    d = len(adaptive.axes)
    rng = np.random.default_rng([seed, 0x5AD, stream])
    if adaptive.design == "sobol" or stream > 0:
        sampler = qmc.Sobol(d=d, scramble=True, seed=rng)
        m = int(np.ceil(np.log2(max(n, 2))))
        return sampler.random_base2(m)[:n]
    return qmc.LatinHypercube(d=d, seed=rng).random(n)
