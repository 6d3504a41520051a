"""Uncertain plants: the ``randomize:`` section of study and tuning files.

```yaml
randomize:
  plant.m: {uniform: [0.9, 1.1], relative: true}       # +-10 % about the scenario's mass
  plant.motor_tau: {lognormal: [0.02, 0.25], bounds: [0.01, 0.04]}   # median, std of the log
  disturbance.force_x: {normal: [0.0, 0.05], bounds: [-0.15, null]}  # mean, std (N); null: open
  model.m: {normal: [0.56, 0.01], bounds: [0.5, 0.62]}  # what the controller believes
```

Each key is a number of the ``plant``, ``model`` or ``disturbance`` section, drawn per seed
from a uniform, normal or log-normal distribution, the last two truncated to ``bounds`` when
given. With ``relative: true`` the numbers (range, mean and std, median, bounds) are multiples
of the scenario's value at the grid point. A drawn plant parameter leaves the model the
controller and observer believe at its nominal value (a scenario's unset ``model.*`` follows
the plant's *nominal* value): only a drawn ``model.*`` key moves the model. Each key draws from
its own stream of the trajectory's key (:func:`quadjax.engine.randomness.draw_trajectory`), so
seed s of a study is the same plant at every grid point, adding a key leaves the other keys'
draws as they were, and the train, validation and test streams of a tuning draw different
plants. Runs store each trajectory's drawn values (:func:`drawn_name`).
"""

from __future__ import annotations

import difflib
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .files import ConfigError, InvalidKey

DRAWN_SECTIONS = ("plant", "model", "disturbance")
DRAWN_PREFIX = "drawn_"  # a stored variable: drawn_plant_m
DISTRIBUTIONS = ("uniform", "normal", "lognormal")

Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class DrawSpec(BaseModel):
    """One key's distribution, as the file gives it."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    uniform: Pair | None = None  # [low, high]
    normal: Pair | None = None  # [mean, std]
    lognormal: Pair | None = None  # [median, std of the natural log]
    # truncation of a normal or log-normal draw; null: that side unbounded
    bounds: Annotated[list[float | None], Field(min_length=2, max_length=2)] | None = None
    relative: bool = False  # the numbers are multiples of the scenario's value

    @model_validator(mode="after")
    def _one_distribution(self):
        given = [name for name in DISTRIBUTIONS if getattr(self, name) is not None]
        if len(given) != 1:
            raise InvalidKey(
                "", "give exactly one of uniform: [low, high], normal: [mean, std], "
                f"lognormal: [median, log_std] (got {', '.join(given) or 'none'})"
            )  # fmt: skip
        a, b = getattr(self, given[0])
        if given[0] == "uniform" and not a < b:
            raise InvalidKey("uniform", f"expected [low, high] with low < high, got {[a, b]}")
        if given[0] != "uniform" and not b > 0:
            raise InvalidKey(given[0], f"the std must be positive, got {b}")
        if given[0] == "lognormal" and not a > 0:
            raise InvalidKey("lognormal", f"the median must be positive, got {a}")
        if self.bounds is not None:
            low, high = _ends(self.bounds)
            if given[0] == "uniform":
                raise InvalidKey("bounds", "a uniform draw is bounded by its own range")
            if not low < high:
                raise InvalidKey(
                    "bounds", f"expected [low, high] with low < high, got {[low, high]}"
                )
            if given[0] == "lognormal" and not low > 0:
                raise InvalidKey(
                    "bounds", f"a log-normal draw is positive: low must be > 0, got {low}"
                )
        return self

    def draw(self, key: str) -> Draw:
        kind = next(name for name in DISTRIBUTIONS if getattr(self, name) is not None)
        a, b = getattr(self, kind)
        low, high = _ends(self.bounds)
        section, name = key.split(".", 1)
        return Draw(key, section, name, kind, float(a), float(b), float(low), float(high),
                    self.relative)  # fmt: skip


def _ends(bounds) -> tuple[float, float]:
    """``bounds`` with a missing side (null, or no bounds at all) as an infinite end."""
    low, high = bounds or (None, None)
    return (-math.inf if low is None else float(low), math.inf if high is None else float(high))


@dataclass(frozen=True)
class Draw:
    """One randomised key, validated (hashable: part of the compiled program's identity)."""

    key: str  # dotted scenario key, e.g. plant.m
    section: str  # plant, model or disturbance
    name: str  # the field of that group
    kind: str  # uniform, normal or lognormal
    a: float  # low, mean or median
    b: float  # high, std or std of the log
    low: float  # truncation (-inf without bounds)
    high: float  # (inf without bounds)
    relative: bool

    @property
    def stream(self) -> int:
        """The key's own random stream, folded into the trajectory's key (stable under adding
        or removing other keys)."""
        return zlib.crc32(self.key.encode()) & 0x7FFFFFFF

    def support(self) -> tuple[float, float]:
        """The closed range the draw can fall in (multiples of the nominal when relative)."""
        if self.kind == "uniform":
            return (self.a, self.b)
        if self.kind == "lognormal":
            return (max(self.low, 0.0), self.high)
        return (self.low, self.high)

    def absolute_support(self, nominal: float) -> tuple[float, float]:
        low, high = self.support()
        if not self.relative:
            return (low, high)
        ends = sorted(v * nominal if math.isfinite(v) else math.copysign(math.inf, v * nominal)
                      for v in (low, high))  # fmt: skip
        return (ends[0], ends[1])

    def describe(self) -> str:
        unit = " x nominal" if self.relative else ""
        form = {"uniform": "uniform [{a:g}, {b:g}]", "normal": "normal (mean {a:g}, std {b:g})",
                "lognormal": "log-normal (median {a:g}, log std {b:g})"}[self.kind]  # fmt: skip
        text = form.format(a=self.a, b=self.b) + unit
        if math.isfinite(self.low) or math.isfinite(self.high):
            text += f", truncated to [{self.low:g}, {self.high:g}]"
        return text


def drawn_name(key: str) -> str:
    """The stored variable of a drawn key: ``plant.m`` -> ``drawn_plant_m``."""
    return DRAWN_PREFIX + key.replace(".", "_")


def _flat(mapping: Mapping, prefix: str = "") -> dict[str, Any]:
    """Nested ``{plant: {m: {...}}}`` and dotted ``{plant.m: {...}}`` forms, flattened to the
    dotted one (a mapping holding a distribution's key is a leaf)."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        dotted = f"{prefix}{key}"
        is_leaf = not isinstance(value, Mapping) or set(value) & {
            *DISTRIBUTIONS,
            "bounds",
            "relative",
        }
        if is_leaf or not value:
            out[dotted] = value
        else:
            out.update(_flat(value, dotted + "."))
    return out


def flatten_randomize(data):
    """The ``randomize`` value of a raw file, in its dotted form (a model's before-validator)."""
    if isinstance(data, dict) and isinstance(data.get("randomize"), Mapping):
        data = {**data, "randomize": _flat(data["randomize"])}
    return data


def drawable_keys() -> dict[str, Any]:
    """Every key a ``randomize:`` section may draw -> its :class:`~quadjax.settings.Setting`."""
    from .scenario import section_settings

    keys = {}
    for section in DRAWN_SECTIONS:
        for name, (_group, _field, declared) in section_settings(section).items():
            if declared.yaml_type is float:
                keys[f"{section}.{name}"] = declared
    return keys


def check_keys(randomize: Mapping[str, DrawSpec]) -> tuple[Draw, ...]:
    """The validated draws of a ``randomize:`` section (raised as :class:`InvalidKey`)."""
    drawable = drawable_keys()
    draws = []
    for key, spec in randomize.items():
        if key not in drawable:
            close = difflib.get_close_matches(key, drawable, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise InvalidKey(
                f"randomize.{key}",
                f"not a number that can be drawn per seed; {hint}(plant.*, model.* and "
                "disturbance.* numbers can: " + ", ".join(sorted(drawable)) + ")",
            )
        draws.append(spec.draw(key))
    return tuple(sorted(draws, key=lambda d: d.key))


def check_support(draws: tuple[Draw, ...], scenario, source: str, where: str = "") -> None:
    """Every value a draw can take satisfies its key's bounds at ``scenario`` (a grid point),
    and a lagged motor's drawn time constant stays at or above ``sim.dt``."""
    drawable = drawable_keys()
    for draw in draws:
        nominal = float(_nominal(scenario, draw))
        if draw.relative and nominal == 0:
            raise ConfigError(
                f"{source}: randomize.{draw.key}: relative to a nominal value of 0{where}: "
                "give the draw in the key's units (relative: false)"
            )
        low, high = draw.absolute_support(nominal)
        bounds = drawable[draw.key].bounds
        problems = []
        if "gt" in bounds and not low > bounds["gt"]:
            problems.append(f"must be > {bounds['gt']:g}")
        if "ge" in bounds and not low >= bounds["ge"]:
            problems.append(f"must be >= {bounds['ge']:g}")
        if "lt" in bounds and not high < bounds["lt"]:
            problems.append(f"must be < {bounds['lt']:g}")
        if "le" in bounds and not high <= bounds["le"]:
            problems.append(f"must be <= {bounds['le']:g}")
        if draw.key == "plant.motor_tau" and scenario.spec().actuators.has_rotor_states:
            if not low >= scenario.sim.dt:
                problems.append(f"must be at least sim.dt = {scenario.sim.dt:g} s")
        if problems:
            raise ConfigError(
                f"{source}: randomize.{draw.key}: the draw can reach [{low:g}, {high:g}]{where}, "
                f"but the value {' and '.join(problems)}: give bounds inside the key's range"
            )


def _nominal(scenario, draw: Draw) -> float:
    if draw.section == "model":
        return scenario.model_values()[draw.name]
    return getattr(getattr(scenario, draw.section), draw.name)


def drawn_attrs(name: str) -> dict | None:
    """Units and meaning of a stored drawn variable (None: not one)."""
    if not name.startswith(DRAWN_PREFIX):
        return None
    for key, declared in drawable_keys().items():
        if drawn_name(key) == name:
            return {"long_name": f"{key} drawn per seed: {declared.doc}", "key": key}
    return None
