"""Tuning files: which gains move, the objective, the seed streams and the optimiser.

```yaml
name: tune-paper
base: paper.yaml                     # scenario file, relative to this file (or shipped)
scenario: {sensor.noise_std: 0.2}    # inline scenario keys over the base
initial_error: {magnitude: {uniform: [0, 0.5]}}   # drawn per seed, as in a study
free:                                # the gains that move, and their bounds
  observer.theta: [0.5, 8]
  controller.k_xi: [1, 100]
  controller.poles_xi: [-8, -0.25]   # each of the three poles within the bounds
start: {controller.k_xi: 20}         # starting values (default: the scenario's)
objective: {cost: ise_position, weights: {ise_yaw: 1.0}, risk: mean}   # or {cvar: 0.1}
train: {n_seeds: 64, seed: 0}        # a fresh minibatch of seeds from this stream every step
validation: {n_seeds: 512, seed: 100000, every: 10, patience: 5}   # held out
test: {n_seeds: 1024, seed: 200000}  # held out, evaluated once at the end
method: adam                         # or cmaes; baseline: the other, raced on the same budget
optimizer: {name: adam, learning_rate: 0.05, clip: 1.0, schedule: cosine}
steps: 200
```

Every key has a default here; a bad key or value is a one-line ``FILE: key: problem``.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..config.files import (
    ConfigError,
    InvalidKey,
    apply_file_overrides,
    expand_dotted_keys,
    read_yaml,
    validate_mapping,
)
from ..config.randomize import DrawSpec, check_keys, check_support, flatten_randomize
from ..config.scenario import Scenario
from ..config.study import InitialError, Study, StudyConfig, _magnitude_bounds, base_scenario
from ..simulation.metrics import COST_TERMS
from .gains import GainMap, parse_free

Pair = Annotated[list[float], Field(min_length=2, max_length=2)]
CostTerm = Literal[tuple(COST_TERMS)]  # type: ignore[valid-type]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class CVaR(_Strict):
    cvar: Annotated[float, Field(gt=0, le=1)]  # mean of the worst alpha fraction


class Quantile(_Strict):
    quantile: Annotated[float, Field(gt=0, lt=1)]


class Objective(_Strict):
    """Cost per trajectory and the risk measure over the minibatch (:mod:`.objective`)."""

    cost: CostTerm = "ise_position"
    weights: dict[CostTerm, Annotated[float, Field(ge=0)]] = {}
    risk: Literal["mean"] | CVaR | Quantile = "mean"
    # Cost per second of horizon lost to a divergence (cost units / s). The default is the
    # squared-error rate of a vehicle that stays 4.5 m from its target (paper: 4.1 m away).
    divergence_penalty: Annotated[float, Field(ge=0)] = 20.0

    @property
    def risk_measure(self) -> tuple[str, float | None]:
        if isinstance(self.risk, CVaR):
            return ("cvar", self.risk.cvar)
        if isinstance(self.risk, Quantile):
            return ("quantile", self.risk.quantile)
        return ("mean", None)


class Stream(_Strict):
    n_seeds: Annotated[int, Field(ge=1)]
    seed: Annotated[int, Field(ge=0)]


class Train(Stream):
    n_seeds: Annotated[int, Field(ge=1)] = 64
    seed: Annotated[int, Field(ge=0)] = 0


class Validation(Stream):
    n_seeds: Annotated[int, Field(ge=1)] = 512
    seed: Annotated[int, Field(ge=0)] = 100_000
    every: Annotated[int, Field(ge=1)] = 10  # optimiser steps between evaluations
    patience: Annotated[int, Field(ge=1)] | None = None  # evaluations without improvement


class Test(Stream):
    n_seeds: Annotated[int, Field(ge=1)] = 1024
    seed: Annotated[int, Field(ge=0)] = 200_000


def _optax_optimizer(name: str):
    import optax

    factory = getattr(optax, name, None)
    if not callable(factory) or "learning_rate" not in inspect.signature(factory).parameters:
        raise InvalidKey("name", f"{name!r} is not an optax optimiser taking a learning_rate")
    return factory


class Optimizer(_Strict):
    """An optax optimiser (any taking ``learning_rate``), clipped by global norm first."""

    name: str = "adam"
    learning_rate: Annotated[float, Field(gt=0)] = 0.05
    clip: Annotated[float, Field(gt=0)] | None = 1.0  # global-norm clip of the gradient
    schedule: Literal["constant", "cosine", "exponential"] = "constant"
    end_factor: Annotated[float, Field(gt=0, le=1)] = 0.1  # final / initial learning rate
    options: dict[str, Any] = {}  # further keyword arguments of the optimiser (b1, b2, ...)

    @model_validator(mode="after")
    def _known(self):
        factory = _optax_optimizer(self.name)
        accepted = inspect.signature(factory).parameters
        for key in self.options:
            if key not in accepted or key == "learning_rate":
                raise InvalidKey("options", f"optax.{self.name} takes no option {key!r}")
        return self


class CMAES(_Strict):
    """CMA-ES (the ``cma`` package) in the same unconstrained coordinates as the optimiser."""

    population: Annotated[int, Field(ge=2)] | None = None  # default 4 + 3 ln(n)
    sigma0: Annotated[float, Field(gt=0)] = 0.5  # initial step, in the unconstrained coordinates
    seed: Annotated[int, Field(ge=1)] = 1


class Smoothing(_Strict):
    """The gradient's switching law when the configured one is sign or sat (:mod:`.objective`)."""

    k0_max: Annotated[float, Field(gt=0)] = 20.0


Method = Literal["adam", "cmaes"]


class TuneConfig(_Strict):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    base: str | None = None
    scenario: dict[str, Any] = {}
    initial_error: InitialError | None = None
    randomize: dict[str, DrawSpec] = {}  # plants drawn per seed (quadjax.config.randomize)
    free: dict[str, Pair] = {}
    start: dict[str, float | list[float]] = {}
    objective: Objective = Objective()
    train: Train = Train()
    validation: Validation = Validation()
    test: Test = Test()
    method: Method = "adam"
    baseline: Method | None = None  # raced on the same budget of training trajectories
    optimizer: Optimizer = Optimizer()
    gradient: Literal["forward", "reverse"] = "reverse"
    adjoint_precision: Literal[32, 64] = 32  # bits of reverse mode's reverse pass (.objective)
    smoothing: Smoothing = Smoothing()
    cmaes: CMAES = CMAES()
    steps: Annotated[int, Field(ge=0)] = 200  # optimiser steps (adam)
    budget: Annotated[int, Field(ge=1)] | None = None  # training trajectories (steps x n_seeds)
    checkpoint_every: Annotated[int, Field(ge=1)] = 10  # steps (adam) or generations (cmaes)
    # optimiser steps in a row whose value or gradient is not finite before the tuning stops
    nonfinite_limit: Annotated[int, Field(ge=1)] = 10

    @model_validator(mode="before")
    @classmethod
    def _dotted_randomize(cls, data):
        return flatten_randomize(data)

    @model_validator(mode="after")
    def _consistent(self):
        check_keys(self.randomize)
        if self.baseline == self.method:
            raise InvalidKey("baseline", f"the baseline must differ from method ({self.method})")
        if "adam" in self.methods and self.steps == 0:
            raise InvalidKey("steps", "0 optimiser steps: nothing to tune (give steps >= 1)")
        if "cmaes" in self.methods and self.trajectory_budget == 0:
            raise InvalidKey(
                "budget", "CMA-ES has no training trajectories to spend (give budget or steps)"
            )
        for key in self.start:
            if key not in self.free:
                raise InvalidKey("start", f"{key} is not a free gain")
        return self

    @property
    def methods(self) -> list[str]:
        return [self.method, *([self.baseline] if self.baseline else [])]

    @property
    def trajectory_budget(self) -> int:
        return self.budget or self.steps * self.train.n_seeds


STREAMS = ("train", "validation", "test")


@dataclass
class Tuning:
    """A validated tuning file: the scenario, the free gains and the three seed streams."""

    config: TuneConfig
    source: str
    base: dict  # the scenario mapping (base file + inline keys)
    scenario: Scenario  # the starting point (base + inline + start)
    gains: GainMap

    def stream(self, part: str) -> Study:
        """The train, validation or test stream as a one-point study (its seed, initial errors)."""
        stream = getattr(self.config, part)
        config = StudyConfig(
            name=f"{self.config.name}-{part}",
            n_seeds=stream.n_seeds,
            seed=stream.seed,
            initial_error=self.config.initial_error,
            randomize=self.config.randomize,
        )
        bounds = np.asarray([_magnitude_bounds(self.config.initial_error)], dtype=float)
        return Study(config, self.source, self.base, [], [self.scenario], bounds)

    def start_values(self) -> dict[str, np.ndarray]:
        return self.gains.start(self.scenario)

    def paper_values(self) -> dict[str, np.ndarray]:
        """The paper's gains (the built-in defaults), clipped into the bounds."""
        paper = self.gains.start(Scenario())
        return {g.key: np.clip(paper[g.key], g.low, g.high) for g in self.gains.free}

    def resolved(self) -> dict:
        """The tuning file as run: every default filled in (written to OUT/tune.yaml)."""
        doc = self.config.model_dump(mode="json", exclude_none=True)
        doc["scenario"] = Scenario.model_validate(self.base).to_dict()
        doc.pop("base", None)
        return doc

    def digest(self) -> str:
        """Hash of everything that determines the result (checkpoints refuse any other)."""
        text = json.dumps(self.resolved(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def tuned_scenario(self, z) -> Scenario:
        """The starting scenario with the gains of ``z``: ``tuned.yaml``."""
        return self.scenario.replace(self.gains.scenario_changes(z))


def apply_tuning_overrides(raw: dict, overrides: list[str], source: str) -> dict:
    """``--set`` for tuning files: ``steps=20`` and ``train.n_seeds=256`` set tuning keys,
    ``free.observer.theta=[1, 4]`` a bound, and any other key goes into the inline scenario."""
    fields = set(TuneConfig.model_fields)
    mappings = ("free", "start", "scenario")
    return apply_file_overrides(raw, overrides, source, fields, mappings, nested_fields=fields)


def load_tuning(tuning: str | Path | Mapping, overrides: list[str] = ()) -> Tuning:
    """Read, validate and expand a tuning file (or a mapping in its form); one-line errors."""
    if isinstance(tuning, Mapping):
        path, source = Path("<tuning>"), "<tuning>"
        raw = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in tuning.items()}
        raw.setdefault("name", "tuning")
    else:
        path = Path(tuning)
        source = str(path)
        raw = read_yaml(path)
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: the file must hold a mapping of keys")
    raw = apply_tuning_overrides(dict(raw), list(overrides), source)
    raw.setdefault("name", path.stem)
    config = validate_mapping(raw, source, TuneConfig)
    gains = GainMap(parse_free(config.free, source))
    base = base_scenario(config.base, config.scenario, path, source)
    scenario = validate_mapping(base, source, Scenario)
    if scenario.controller.lambda_xi is not None or scenario.controller.lambda_psi is not None:
        if any(g.key.startswith("controller.pole") for g in gains.free):
            raise ConfigError(
                f"{source}: scenario: give the surfaces as poles to tune them (not lambda_xi)"
            )
    if config.start:
        try:
            scenario = scenario.replace(config.start)
        except ConfigError as exc:
            raise ConfigError(f"{source}: start.{str(exc).split(': ', 1)[1]}") from None
    for gain in gains.free:
        value = np.broadcast_to(
            np.asarray(getattr(getattr(scenario, gain.key.split(".")[0]), gain.key.split(".")[1])),
            (gain.size,),
        )
        if np.any(value < gain.low) or np.any(value > gain.high):
            where = "start" if gain.key in config.start else "free"
            raise ConfigError(
                f"{source}: {where}.{gain.key}: the starting value {value.tolist()} is outside "
                f"the bounds [{gain.low:g}, {gain.high:g}]"
            )
    check_support(check_keys(config.randomize), scenario, source)
    if "cmaes" in config.methods:
        population = config.cmaes.population or 4 + int(3 * np.log(gains.size))  # CMA-ES' default
        generation = population * config.train.n_seeds
        if config.trajectory_budget < generation:
            raise ConfigError(
                f"{source}: budget: {config.trajectory_budget} training trajectories buy no CMA-ES "
                f"generation (one costs {population} candidates x {config.train.n_seeds} seeds = "
                f"{generation})"
            )
    base = expand_dotted_keys(base)
    return Tuning(config=config, source=source, base=base, scenario=scenario, gains=gains)


def resolved_yaml(tuning: Tuning) -> str:
    return yaml.safe_dump(tuning.resolved(), sort_keys=False)
