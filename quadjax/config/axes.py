"""The forms of a study's axes and designs: value lists, ranges, draws, space-filling designs.

An axis is a list of numbers or one of :data:`AXIS_FORMS` (``{linspace: [start, stop, n]}``,
``{logspace: ...}``, ``{uniform: [low, high], n: N}``, ``{loguniform: ...}``); a ``design`` is a
Sobol or Latin-hypercube sample over several keys jointly. :func:`parse_axis` validates one
with one-line errors; :func:`axis_values` and :func:`design_values` expand them (draws depend
only on the study seed and the key).
"""

from __future__ import annotations

import zlib
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .files import ConfigError, InvalidKey


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


Count = Annotated[int, Field(ge=0)]
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
Triple = Annotated[list[float], Field(min_length=3, max_length=3)]


class _Range(_Strict):
    @model_validator(mode="after")
    def _count_and_sign(self):
        values = getattr(self, self.form)
        if len(values) == 3 and (values[2] != int(values[2]) or values[2] < 0):
            raise InvalidKey(self.form, "the third value (n) must be a whole number >= 0")
        if self.form.startswith("log") and min(values[:2]) <= 0:
            raise InvalidKey(self.form, "start and stop must be positive")
        return self


class Linspace(_Range):
    form: ClassVar[str] = "linspace"
    linspace: Triple


class Logspace(_Range):
    form: ClassVar[str] = "logspace"
    logspace: Triple


class Uniform(_Range):
    form: ClassVar[str] = "uniform"
    uniform: Pair
    n: Count


class LogUniform(_Range):
    form: ClassVar[str] = "loguniform"
    loguniform: Pair
    n: Count


AXIS_FORMS = {
    "linspace": Linspace,
    "logspace": Logspace,
    "uniform": Uniform,
    "loguniform": LogUniform,
}
AXIS_FORMS_HELP = (
    "expected a list of numbers, {linspace: [start, stop, n]}, {logspace: [start, stop, n]}, "
    "{uniform: [low, high], n: N} or {loguniform: [low, high], n: N}"
)


def parse_axis(key: str, spec: Any, source: str):
    """A list of numbers or one of the AXIS_FORMS; one-line ConfigError otherwise."""
    where = f"{source}: axes.{key}"
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}: empty axis")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in spec):
            raise ConfigError(f"{where}: {AXIS_FORMS_HELP}")
        if not all(np.isfinite(spec)):
            raise ConfigError(f"{where}: values must be finite numbers")
        return [float(v) for v in spec]
    form = next((f for f in AXIS_FORMS if isinstance(spec, dict) and f in spec), None)
    if form is None:
        raise ConfigError(f"{where}: {AXIS_FORMS_HELP}")
    try:
        parsed = AXIS_FORMS[form].model_validate(spec)
    except ValidationError as exc:
        error = exc.errors()[0]
        ctx_error = (error.get("ctx") or {}).get("error")
        if ctx_error is not None and hasattr(ctx_error, "message"):
            raise ConfigError(f"{where}.{ctx_error.key}: {ctx_error.message}") from None
        detail = ".".join(str(p) for p in error["loc"])
        raise ConfigError(f"{where}.{detail}: {error['msg'].lower()}") from None
    return parsed


class Design(_Strict):
    """A space-filling design over several keys jointly (one grid dimension, ``design``)."""

    method: Literal["sobol", "lhs"]
    n: Annotated[int, Field(ge=1)]
    ranges: dict[str, Pair]
    log: list[str] = []


def axis_values(key: str, spec, seed: int) -> np.ndarray:
    if isinstance(spec, list):
        return np.asarray(spec, dtype=float)
    if isinstance(spec, Linspace):
        start, stop, n = spec.linspace
        return np.linspace(start, stop, int(n))
    if isinstance(spec, Logspace):
        start, stop, n = spec.logspace
        return np.geomspace(start, stop, int(n))
    rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
    if isinstance(spec, Uniform):
        return np.sort(rng.uniform(*spec.uniform, size=spec.n))
    lo, hi = np.log(spec.loguniform)
    return np.sort(np.exp(rng.uniform(lo, hi, size=spec.n)))


def design_values(design: Design, seed: int) -> dict[str, np.ndarray]:
    from scipy.stats import qmc

    keys = list(design.ranges)
    if design.method == "sobol":
        sampler = qmc.Sobol(d=len(keys), scramble=True, seed=seed)
    else:
        sampler = qmc.LatinHypercube(d=len(keys), seed=seed)
    unit = sampler.random(design.n)
    values = {}
    for j, key in enumerate(keys):
        lo, hi = design.ranges[key]
        if key in design.log:
            values[key] = np.exp(np.log(lo) + unit[:, j] * (np.log(hi) - np.log(lo)))
        else:
            values[key] = lo + unit[:, j] * (hi - lo)
    return values
