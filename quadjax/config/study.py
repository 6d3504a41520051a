"""Study files: a base scenario, the axes to sweep and the Monte-Carlo dimension.

```yaml
name: theta-k
base: paper.yaml                    # scenario file, relative to this file (or shipped)
scenario: {sim.t_final: 12}         # inline scenario keys, applied over the base
axes:
  observer.theta: [1, 2, 8]                       # a list
  controller.k_xi: {linspace: [10, 20, 2]}        # linspace: [start, stop, n]
  sensor.noise_std: {logspace: [0.01, 0.3, 4]}    # geometric from start to stop, n values
  plant.m: {uniform: [0.4, 0.7], n: 5}            # drawn (also loguniform)
link: [[observer.theta, controller.k_xi]]         # zipped axes move together
design: {method: sobol, n: 16, ranges: {plant.Ix: [0.01, 0.02]}}  # or lhs; one dimension
initial_error: {magnitude: 0.5}     # or {uniform: [0, 1]}, or an axis initial_error.magnitude
variants:                           # designs compared on the same draws: one kernel each
  - {name: paper}                   # no overrides: the base scenario
  - {observer.kind: ekf}            # labelled "observer.kind=ekf"
n_seeds: 16
seed: 0
```

The grid is the product of the variants (a first, categorical dimension ``variant``), the
independent axes, the linked groups and the design; every grid point is validated as a scenario
before anything runs. Randomness (noise, initial-error
direction and drawn magnitude) depends only on (study seed, seed index): the same seed index
sees the same noise at every grid point (common random numbers), and results never depend on
chunking, devices or processes.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..analysis.success import SuccessCriterion
from ..settings import declared_settings
from ..simulation.metrics import METRIC_UNITS
from .adaptive import Adaptive, space_filling, to_values
from .axes import Design, axis_values, design_values, parse_axis
from .choices import CHOICES, choice_class
from .files import (
    ConfigError,
    InvalidKey,
    apply_file_overrides,
    expand_dotted,
    expand_dotted_keys,
    read_yaml,
    set_dotted,
    shipped_config,
    validate_mapping,
)
from .randomize import Draw, DrawSpec, check_keys, check_support, flatten_randomize
from .scenario import Scenario, static_keys, valid_scenario_keys

INITIAL_ERROR_AXIS = "initial_error.magnitude"
INITIAL_STATE_AXIS = "initial_state.magnitude"
DRAWN_AXES = (INITIAL_ERROR_AXIS, INITIAL_STATE_AXIS)  # axes of a draw's size, not scenario keys
VARIANT_DIMENSION = "variant"
TWIN_KEY = "controller.state_feedback_twin"  # study-wide: every variant stores the same variables
POINT_DIMENSION = "point"  # the one dimension of an adaptive study: its points
# What an adaptive study cannot have beside its box (its points are not a grid)
NOT_WITH_ADAPTIVE = ("axes", "link", "design", "refine", "variants", "keep_trajectories")
# Keys that shape the compiled program: one study compiles one kernel, so they cannot be axes.
STATIC_KEYS = static_keys()
SCALAR_VECTOR_KEYS = {"controller.poles_xi"}  # a number p sweeps the triple pole (p, p, p)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


Count = Annotated[int, Field(ge=0)]
Pair = Annotated[list[float], Field(min_length=2, max_length=2)]


class MagnitudeRange(_Strict):
    uniform: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2, max_length=2)]


class InitialError(_Strict):
    """Random initial estimate error X_hat0 = X0 + magnitude * (weights * d), d uniform on the sphere."""

    magnitude: Annotated[float, Field(ge=0)] | MagnitudeRange = 0.0
    weights: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=12, max_length=12)] = [
        1.0
    ] * 12


class InitialState(_Strict):
    """Random initial plant state X0 = X0 + magnitude * (weights * d), d uniform on the sphere of
    the 12 states (x, y, z, their rates, phi, theta, psi, their rates); the scenario's initial
    estimate moves with it, and ``initial_error`` draws the estimate about the offset state."""

    magnitude: Annotated[float, Field(ge=0)] | MagnitudeRange = 0.0
    weights: Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=12, max_length=12)] = [
        1.0
    ] * 12


class Refine(_Strict):
    """Adaptive seeds: rounds of extra seeds for the cells whose success interval straddles a
    level, until every cell is decided, reaches ``max_seeds``, or ``budget`` is spent."""

    levels: Annotated[list[Annotated[float, Field(gt=0, lt=1)]], Field(min_length=1)] = [0.5, 0.9]
    confidence: Annotated[float, Field(gt=0, lt=1)] = 0.95
    round_seeds: Annotated[int, Field(ge=1)] | None = None  # seeds added per round (n_seeds)
    max_seeds: Annotated[int, Field(ge=1)] | None = None  # per cell (8 n_seeds)
    budget: Annotated[int, Field(ge=0)] | None = None  # extra trajectories in all (no limit)


class MetricTolerance(_Strict):
    """Largest paired relative shift of the criterion's metrics a candidate may have."""

    median: Annotated[float, Field(gt=0)] = 0.01
    q95: Annotated[float, Field(gt=0)] = 0.05


SolverName = Literal[tuple(CHOICES["sim.solver"].options)]
# the method of a file written before the pilot recorded methods (they only ever chose steps)
DEFAULT_SOLVER = CHOICES["sim.solver"].default


class Pilot(_Strict):
    """Choosing the step, method and precision from paired statistics
    (:mod:`quadjax.engine.pilot`)."""

    enabled: bool = True
    step_factors: Annotated[list[Annotated[int, Field(ge=2)]], Field(min_length=0)] = [4, 2]
    # Runge-Kutta methods tried besides the reference's, at each step, where they are cheaper
    # per period (opt-in: docs/performance.md says why Heun is not tried by default)
    solvers: list[SolverName] = []
    precisions: list[Literal[32, 64]] = [32, 64]
    points: Annotated[int, Field(ge=1)] = 16  # grid points of each variant, at most
    share: Annotated[float, Field(gt=0, le=0.25)] = 0.02  # pairs / the variant's trajectories
    min_pairs: Annotated[int, Field(ge=2)] = 64  # pairs of a variant's pilot, at least
    max_pairs: Annotated[int, Field(ge=2)] = 1024  # ... and at most
    significance: Annotated[float, Field(gt=0, lt=1)] = 0.05  # McNemar's test level
    rate_tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.01  # overall success rate
    point_tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.02  # a point near the boundary
    metric_tolerance: MetricTolerance = MetricTolerance()
    # a step is tried only if h |lambda| of every fast mode is within this share of the
    # solver's stability limit (quadjax.engine.pilot.unresolved_modes)
    stability_margin: Annotated[float, Field(gt=0, le=1)] = 0.9


class VariantNumerics(_Strict):
    """A variant's chosen step, precision and method, as a study's run records it."""

    dt: Annotated[float, Field(gt=0)]
    precision: Literal[32, 64]
    solver: SolverName | None = None  # None: the scenario's (recorded only where it differs)


@dataclass(frozen=True)
class Numerics:
    """The step, precision and Runge-Kutta method (its ``sim.solver`` name) a variant's kernel
    runs at."""

    dt: float
    precision: int
    solver: str = DEFAULT_SOLVER

    def label(self) -> str:
        return f"{self.solver} {self.dt * 1e3:g} ms, {self.precision}-bit"


NUMERIC_KEYS = ("sim.dt", "sim.precision", "sim.solver")  # what a pilot chooses, unless fixed


class StudyConfig(_Strict):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    base: str | None = None
    scenario: dict[str, Any] = {}
    axes: dict[str, Any] = {}  # key -> AxisSpec, parsed in load_study for clearer messages
    link: list[Annotated[list[str], Field(min_length=2)]] = []
    design: Design | None = None
    n_seeds: Annotated[int, Field(ge=1)] = 1
    seed: Annotated[int, Field(ge=0)] = 0
    initial_error: InitialError | None = None
    initial_state: InitialState | None = None  # the plant's initial state drawn per seed
    randomize: dict[str, DrawSpec] = {}  # plant, model and disturbance numbers drawn per seed
    metrics: list[str] | None = None  # kept metrics (default: all)
    keep_trajectories: Annotated[int, Field(ge=0)] = 0  # full trajectories of the first seeds
    refine: Refine | None = None  # adaptive seeds for undecided cells
    adaptive: Adaptive | None = None  # points placed on the boundary of a box, not a grid
    variants: list[dict[str, Any]] = []  # scenario overrides (and an optional name) per design
    pilot: Pilot = Pilot()  # `pilot: false`: no pilot (every variant at its scenario's numerics)
    numerics: dict[str, VariantNumerics] = {}  # variant label -> chosen (written by the run)

    @model_validator(mode="before")
    @classmethod
    def _pilot_switch(cls, data):
        if isinstance(data, dict) and isinstance(data.get("pilot"), bool):
            data = {**data, "pilot": {"enabled": data["pilot"]}}
        return flatten_randomize(data)

    @model_validator(mode="after")
    def _consistent(self):
        for group in self.link:
            for key in group:
                if key not in self.axes:
                    raise InvalidKey("link", f"{key} is linked but is not an axis")
        linked = [key for group in self.link for key in group]
        if len(linked) != len(set(linked)):
            raise InvalidKey("link", "an axis appears in more than one linked group")
        if self.metrics is not None:
            for name in self.metrics:
                if name not in METRIC_UNITS:
                    raise InvalidKey("metrics", f"unknown metric {name!r}")
        check_keys(self.randomize)
        box = self.adaptive.keys if self.adaptive is not None else []
        if (INITIAL_ERROR_AXIS in self.axes or INITIAL_ERROR_AXIS in box) and (
            self.initial_error is None
        ):
            self.initial_error = InitialError()
        if (INITIAL_STATE_AXIS in self.axes or INITIAL_STATE_AXIS in box) and (
            self.initial_state is None
        ):
            self.initial_state = InitialState()
        return self


@dataclass(frozen=True)
class Dimension:
    """One dimension of the result grid: its name and the keys (with values) moving along it."""

    name: str
    values: dict[str, np.ndarray]  # key -> values along this dimension (all the same length)

    @property
    def size(self) -> int:
        return len(next(iter(self.values.values())))


@dataclass
class Study:
    """A validated study, expanded to its grid."""

    config: StudyConfig
    source: str
    base: dict  # the scenario mapping (base file + inline keys), before axes
    dimensions: list[Dimension]
    scenarios: list[Scenario]  # one per grid point, in C order of the dimensions
    # (n_points, 2): initial-error magnitude drawn in [lo, hi]; with ``initial_state``
    # (n_points, 4): then the plant offset's magnitude range
    error_bounds: np.ndarray
    variants: list[dict] = None  # each variant's scenario overrides ([{}] without variants)
    labels: list[str] = None  # each variant's label (["base"] without variants)
    # the numeric keys (NUMERIC_KEYS) each variant's file or --set fixes: not piloted
    fixed: list[frozenset] = None

    def __post_init__(self):
        if self.variants is None:
            self.variants = [{}]
        if self.labels is None:
            self.labels = ["base"] * len(self.variants)
        if self.fixed is None:
            self.fixed = [frozenset()] * len(self.variants)

    @property
    def n_variants(self) -> int:
        return len(self.variants)

    @property
    def adaptive(self) -> Adaptive | None:
        """The box of an adaptive study (its grid is then the initial design), else None."""
        return self.config.adaptive

    def variant_of_points(self, point):
        """The variant of each grid point (the variant is the grid's first dimension)."""
        if self.n_variants == 1:  # also the points an adaptive study adds beyond its grid
            return np.zeros(np.shape(point), int)
        return np.asarray(point) // (self.n_points // self.n_variants)

    def variant_scenario(self, variant: int) -> Scenario:
        """A scenario of the variant: its static settings (``spec()``) are the variant's, but for
        its numerics (:meth:`variant_spec`)."""
        return self.scenarios[variant * (self.n_points // self.n_variants)]

    def axis_keys(self) -> list[str]:
        """Every scenario key moving along a grid dimension."""
        return [key for dim in self.dimensions for key in dim.values if key in _SCENARIO_KEYS]

    def unread_axes(self) -> dict[str, list[str]]:
        """Variant label -> the axis keys its designs do not read (an EKF ignores
        ``observer.theta``): legal in a comparison of designs, said in the report."""
        from .choices import unread_by

        unread = {}
        for variant, label in enumerate(self.labels):
            names = self.variant_scenario(variant).choice_names()
            unread[label] = [key for key in self.axis_keys() if unread_by(key, names)]
        return unread

    def variant_points(self, variant: int) -> range:
        per_variant = self.n_points // self.n_variants
        return range(variant * per_variant, (variant + 1) * per_variant)

    def scenario_numerics(self, variant: int) -> Numerics:
        """The step, precision and method of the variant's scenarios (the pilot's reference)."""
        sim = self.variant_scenario(variant).sim
        return Numerics(sim.dt, sim.precision, sim.solver)

    def numerics(self, variant: int) -> Numerics:
        """What the variant runs at: its recorded ``numerics`` (a pilot's choice), else its
        scenarios'."""
        chosen = self.config.numerics.get(self.labels[variant])
        if chosen is None:
            return self.scenario_numerics(variant)
        return self.recorded_numerics(variant, chosen.model_dump())

    def recorded_numerics(self, variant: int, recorded: Mapping) -> Numerics:
        """A recorded choice (``dt``, ``precision``, ``solver``: None or absent is the
        scenario's method, as in files written before the pilot chose methods)."""
        solver = recorded.get("solver") or self.scenario_numerics(variant).solver
        return Numerics(recorded["dt"], recorded["precision"], solver)

    def variant_spec(self, variant: int, save_trajectory: bool = False):
        """The static settings of the variant's kernel, at its :meth:`numerics`."""
        n = self.numerics(variant)
        spec = self.variant_scenario(variant).spec(save_trajectory=save_trajectory)
        solver = spec.solver
        if n.solver != CHOICES["sim.solver"].name_of(solver):
            solver = choice_class("sim.solver", n.solver)()
        return replace(spec, dt=n.dt, precision=n.precision, solver=solver)

    def with_numerics(self, numerics: Mapping[str, Numerics]) -> Study:
        """A copy that records the numerics of each variant label given (the others as
        they are): what a pilot's choice makes of the study. The method is recorded where it
        is not the scenario's."""
        chosen = dict(self.config.numerics)
        for label, n in numerics.items():
            own = self.scenario_numerics(self.labels.index(label)).solver
            solver = None if n.solver == own else n.solver
            chosen[label] = VariantNumerics(dt=n.dt, precision=n.precision, solver=solver)
        config = self.config.model_copy(update={"numerics": chosen})
        return replace(self, config=config)

    def piloted_keys(self, variant: int) -> frozenset:
        """The numeric keys a pilot may choose for the variant: those the study does not fix
        (its file, ``--set``); a fixed step fixes the method too (the pilot chooses a method
        only with its step), and an adaptive solve (``sim.rtol``) is never piloted in step or
        method."""
        fixed = set(self.fixed[variant])
        if "sim.dt" in fixed or self.variant_scenario(variant).sim.rtol is not None:
            fixed |= {"sim.dt", "sim.solver"}
        return frozenset(NUMERIC_KEYS) - fixed

    @property
    def needs_pilot(self) -> bool:
        """Whether some variant's numerics are neither recorded nor fixed by the study, with
        the pilot on."""
        return self.config.pilot.enabled and any(
            label not in self.config.numerics and self.piloted_keys(v)
            for v, label in enumerate(self.labels)
        )

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(d.size for d in self.dimensions)

    @property
    def n_points(self) -> int:
        return len(self.scenarios)

    @property
    def n_trajectories(self) -> int:
        return self.n_points * self.config.n_seeds

    @property
    def draws(self) -> tuple[Draw, ...]:
        """The ``randomize:`` section's draws, sorted by key (:mod:`quadjax.config.randomize`)."""
        return check_keys(self.config.randomize)

    @property
    def has_twin(self) -> bool:
        """Whether each trajectory runs beside its state-feedback twin (a study-wide key)."""
        return self.variant_scenario(0).spec().state_feedback_twin

    @property
    def metric_names(self) -> list[str]:
        return list(self.config.metrics or METRIC_UNITS)

    def resolved(self, with_numerics: bool = True) -> dict:
        """The study as run: every default filled in (written to OUT/study.yaml); without the
        recorded ``numerics`` if not ``with_numerics`` (the study before its pilot)."""
        doc = self.config.model_dump(mode="json", exclude_none=True)
        if not with_numerics or not doc["numerics"]:
            doc.pop("numerics")
        doc["scenario"] = Scenario.model_validate(self.base).to_dict()
        doc.pop("base", None)
        doc["grid"] = {
            d.name: {k: v.tolist() for k, v in d.values.items()} for d in self.dimensions
        }
        return doc

    def digest(self, with_numerics: bool = True) -> str:
        """Hash of everything that determines the computed numbers: with the numerics the
        variants run at where a pilot changed them, not with how they were chosen (``pilot``).

        Not chunking, not devices, and not the success thresholds, which are applied to the
        stored metrics after the run (:func:`quadjax.success`), unless the study refines: its
        thresholds then decide which cells get more seeds.
        """
        doc = self.resolved(with_numerics)
        doc.pop("pilot", None)
        # a variant at its scenario's own numerics hashes as a study that never chose them
        changed = {
            label: recorded
            for v, label in enumerate(self.labels)
            if (recorded := doc.get("numerics", {}).get(label)) is not None
            and self.recorded_numerics(v, recorded) != self.scenario_numerics(v)
        }
        doc.pop("numerics", None)
        if changed:
            doc["numerics"] = changed
        if self.config.refine is None and self.config.adaptive is None:
            for name in declared_settings(SuccessCriterion):
                doc["scenario"]["metrics"].pop(name, None)
        text = json.dumps(doc, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def refine_limits(self) -> tuple[int, int, int | None]:
        """(seeds per round, max seeds per cell, budget) of a refining study."""
        refine, n = self.config.refine, self.config.n_seeds
        return (refine.round_seeds or n, max(refine.max_seeds or 8 * n, n), refine.budget)

    def success_criterion(self) -> SuccessCriterion:
        """The study's success thresholds (its scenario's ``metrics.*`` success keys)."""
        return self.scenarios[0].success_criterion()


_SCENARIO_KEYS = set(valid_scenario_keys())


def _check_axis_key(key: str, where: str, source: str) -> None:
    if key in DRAWN_AXES:
        return
    if key.startswith("metrics.") and key.split(".", 1)[1] in declared_settings(SuccessCriterion):
        raise ConfigError(
            f"{source}: {where}.{key}: a success threshold is not swept: it is applied after "
            "the run (quadjax.success(dataset, ...))"
        )
    if key in STATIC_KEYS:
        raise ConfigError(
            f"{source}: {where}.{key}: cannot be swept: it changes the compiled program "
            "(run one study per value)"
        )
    if key not in _SCENARIO_KEYS or "." not in key:
        import difflib

        close = difflib.get_close_matches(key, sorted(_SCENARIO_KEYS | set(DRAWN_AXES)), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"{source}: {where}.{key}: not a scenario key{hint}")


def _grid_point_error(exc: ConfigError, source: str, axis_keys: set[str]) -> ConfigError:
    """Re-attribute a scenario validation error to the study file (and its axis)."""
    message = str(exc).split(": ", 1)[1]
    key = message.split(": ", 1)[0]
    prefix = "axes." if key in axis_keys else "scenario."
    return ConfigError(f"{source}: {prefix}{message}")


def load_study(study: str | Path | Mapping, overrides: list[str] = ()) -> Study:
    """Read, validate and expand a study (a file, or a mapping in the study-file form).

    Every problem is a one-line ConfigError. A mapping's ``base`` is relative to the working
    directory (or a shipped scenario); it needs a ``name`` only to write results.
    """
    if isinstance(study, Mapping):
        path, source, raw = Path("<study>"), "<study>", expand_study_mapping(study)
        raw.setdefault("name", "study")
    else:
        path = Path(study)
        source = str(path)
        raw = read_yaml(path)
        if raw is None or not isinstance(raw, dict):
            raise ConfigError(f"{source}: the file must hold a mapping of keys")
    raw = dict(raw)
    raw.pop("grid", None)  # a resolved study.yaml records its expanded grid: it loads as the study
    raw = apply_study_overrides(raw, list(overrides), source)
    raw.setdefault("name", path.stem)
    config = validate_mapping(raw, source, StudyConfig)
    for key in config.axes:
        _check_axis_key(key, "axes", source)
    axes = {key: parse_axis(key, spec, source) for key, spec in config.axes.items()}
    if config.design:
        for key in config.design.ranges:
            _check_axis_key(key, "design.ranges", source)
            if key in config.axes:
                raise ConfigError(f"{source}: design.ranges.{key}: already an axis")
        for key in config.design.log:
            if key not in config.design.ranges:
                raise ConfigError(f"{source}: design.log: {key} has no range")

    base = base_scenario(config.base, config.scenario, path, source)
    if config.adaptive is not None:
        _check_adaptive(config, raw, base, source)
    dimensions = _dimensions(config, axes, source)
    axis_keys = {k for d in dimensions for k in d.values}
    variants, labels = _variants(config, axis_keys, source)
    for label in config.numerics:
        if label not in (labels or ["base"]):
            valid = ", ".join(labels or ["base"])
            raise ConfigError(f"{source}: numerics.{label}: not a variant; variants: {valid}")
    if variants:
        dimensions.insert(0, Dimension(VARIANT_DIMENSION, {VARIANT_DIMENSION: np.asarray(labels)}))
    scenarios, bounds = [], []
    default_bounds = draw_bounds(config)
    for index in itertools.product(*(range(d.size) for d in dimensions)):
        data, point_bounds, variant = base, default_bounds, None
        for dim, i in zip(dimensions, index):
            if dim.name == VARIANT_DIMENSION:
                variant = i
                for key, value in variants[i].items():
                    data = set_dotted(data, key, value)
                continue
            for key, values in dim.values.items():
                if key in DRAWN_AXES:
                    point_bounds = with_drawn_axis(point_bounds, key, float(values[i]))
                else:
                    data = set_dotted(data, key, float(values[i]))
        try:
            scenarios.append(validate_mapping(data, source, Scenario))
        except ConfigError as exc:
            if config.adaptive is not None:
                raise _box_error(exc, source) from None
            if variant is not None and exc.args[0].split(": ")[1] in variants[variant]:
                raise ConfigError(
                    f"{source}: variants[{variant}].{str(exc).split(': ', 1)[1]}"
                ) from None
            raise _grid_point_error(exc, source, axis_keys) from None
        bounds.append(point_bounds)
    draws = check_keys(config.randomize)
    varied = axis_keys | {key for variant in variants or [] for key in variant}
    for key in sorted({d.key for d in draws if not d.relative} & varied):
        raise ConfigError(f"{source}: randomize.{key}: also an axis or a variant's key: draw it "
                          "relative to the grid point's value (relative: true), or drop one")  # fmt: skip
    for i, scenario in enumerate(scenarios):
        check_support(draws, scenario, source, f" at grid point {i}" if len(scenarios) > 1 else "")
    study = Study(
        config=config,
        source=source,
        base=base,
        dimensions=dimensions,
        scenarios=scenarios,
        error_bounds=np.asarray(bounds, dtype=float),
        variants=variants or None,
        labels=labels or None,
        fixed=_fixed_numerics(config, variants or [{}]),
    )
    _warn_unread(study)
    return study


def _warn_unread(study: Study) -> None:
    """One warning line for each setting or axis that no variant's design reads (one that only
    some variants ignore is a comparison of designs: the report names it)."""
    import warnings

    from .files import ConfigWarning

    axes = set(study.axis_keys())
    per_variant = []
    for variant in range(study.n_variants):
        lines = study.variant_scenario(variant).unread_settings()
        per_variant.append({line.split(":", 1)[0]: line for line in lines})
    for key, line in per_variant[0].items():
        if key not in axes and all(key in unread for unread in per_variant):
            warnings.warn(ConfigWarning(f"{study.source}: {line}"), stacklevel=3)
    unread_axes = study.unread_axes()
    for key in study.axis_keys():
        if all(key in keys for keys in unread_axes.values()):
            names = study.variant_scenario(0).choice_names()
            from .choices import unread_by

            warnings.warn(
                ConfigWarning(f"{study.source}: axes.{key}: {unread_by(key, names)}: the axis "
                              "changes nothing"), stacklevel=3)  # fmt: skip


def _fixed_numerics(config: StudyConfig, variants: list[dict]) -> list[frozenset]:
    """The numeric keys each variant fixes: given in the study's inline scenario (or by
    ``--set``) or in the variant's overrides. The base file's values are the pilot's reference,
    not a choice of the study's."""
    inline = set(_flatten(expand_dotted_keys(dict(config.scenario)))) & set(NUMERIC_KEYS)
    return [frozenset(inline | (set(overrides) & set(NUMERIC_KEYS))) for overrides in variants]


def _variants(config: StudyConfig, axis_keys: set[str], source: str):
    """Each variant's overrides (dotted scenario keys) and its label: its ``name``, else the
    overrides as ``key=value`` joined by commas; one-line errors for bad entries."""
    overrides, labels = [], []
    for i, entry in enumerate(config.variants):
        where = f"{source}: variants[{i}]"
        entry = dict(entry)
        name = entry.pop("name", None)
        if name is not None and (not isinstance(name, str) or not name):
            raise ConfigError(f"{where}.name: must be a non-empty string")
        try:
            flat = _flatten(expand_dotted_keys(entry))
        except InvalidKey as exc:
            raise ConfigError(f"{where}.{exc.key}: {exc.message}") from None
        for key in flat:
            if key in axis_keys:
                raise ConfigError(f"{where}.{key}: already an axis of the study")
            if config.keep_trajectories and key in ("sim.t_final", "sensor.rate_hz"):
                raise ConfigError(
                    f"{where}.{key}: kept trajectories need one sample grid for all variants"
                )
            if key == TWIN_KEY:
                raise ConfigError(
                    f"{where}.{key}: the state-feedback twin is study-wide: set it in scenario"
                )
            if key in DRAWN_AXES or key not in _SCENARIO_KEYS:
                import difflib

                close = difflib.get_close_matches(key, sorted(_SCENARIO_KEYS), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise ConfigError(f"{where}.{key}: not a scenario key{hint}")
        label = name or ",".join(f"{k}={_label_value(v)}" for k, v in flat.items()) or "base"
        if label in labels:
            raise ConfigError(
                f"{where}: label {label!r} repeats variant {labels.index(label)}; give it a name"
            )
        overrides.append(flat)
        labels.append(label)
    return overrides, labels


def _flatten(mapping: Mapping, prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in mapping.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _label_value(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def base_scenario(base_file: str | None, inline: Mapping, path: Path, source: str) -> dict:
    """The scenario mapping of a study or tuning file: its ``base`` file (relative to the file,
    to the working directory for a mapping, or shipped) with the inline ``scenario`` keys over
    it, validated (errors name the file and ``scenario.KEY``)."""
    base: dict = {}
    if base_file is not None:
        base_path = Path(base_file)
        if not base_path.is_absolute():
            base_path = (Path.cwd() if source.startswith("<") else path.parent) / base_path
            if not base_path.exists() and shipped_config(base_file).exists():
                base_path = shipped_config(base_file)
        if not base_path.exists():
            raise ConfigError(f"{source}: base: no such scenario file {base_file!r}")
        base_data = read_yaml(base_path) or {}
        if not isinstance(base_data, dict):
            raise ConfigError(f"{base_path}: the file must hold a mapping of keys")
        base = expand_dotted(base_data, str(base_path))
        validate_mapping(base, str(base_path), Scenario)
    try:
        expand_dotted_keys(dict(inline))  # a setting given twice is refused
    except InvalidKey as exc:
        raise ConfigError(f"{source}: scenario.{exc.key}: {exc.message}") from None
    for key, value in inline.items():
        base = set_dotted(base, key, value)
    base = expand_dotted_keys(base)
    try:
        validate_mapping(base, source, Scenario)
    except ConfigError as exc:
        raise _grid_point_error(exc, source, set()) from None
    return base


def expand_study_mapping(study: Mapping) -> dict:
    """A study mapping as a study file would hold it (a copy; nested values kept)."""
    return {
        key: (dict(value) if isinstance(value, Mapping) else value) for key, value in study.items()
    }


def apply_study_overrides(raw: dict, overrides: list[str], source: str) -> dict:
    """``--set`` for studies: ``n_seeds=4`` sets a study key, ``adaptive.budget=4000`` one of an
    adaptive map's, ``pilot.solvers=[heun]`` one of the pilot's (``pilot: false`` stays off),
    ``axes.plant.m=[0.5, 0.6]`` an axis, and any scenario key (``sensor.noise_std=0``) goes into
    the inline scenario."""
    fields = set(StudyConfig.model_fields)
    if isinstance(raw.get("pilot"), bool) and any(o.strip().startswith("pilot.") for o in overrides):
        raw = {**raw, "pilot": {"enabled": raw["pilot"]}}
    return apply_file_overrides(raw, overrides, source, fields, ("axes", "scenario"),
                                nested_fields={"adaptive", "pilot"})  # fmt: skip


def draw_bounds(config: StudyConfig) -> tuple[float, ...]:
    """A grid point's default draw ranges: the initial error's, then with ``initial_state``
    the plant offset's (the columns of :attr:`Study.error_bounds`)."""
    bounds = _magnitude_bounds(config.initial_error)
    if config.initial_state is not None:
        bounds = bounds + _magnitude_bounds(config.initial_state)
    return bounds


def with_drawn_axis(bounds: tuple[float, ...], key: str, value: float) -> tuple[float, ...]:
    """``bounds`` with the range of the draw an axis ``key`` sets fixed at ``value``."""
    column = 2 * DRAWN_AXES.index(key)
    return bounds[:column] + (value, value) + bounds[column + 2 :]


def _magnitude_bounds(initial_error: InitialError | None) -> tuple[float, float]:
    if initial_error is None:
        return (np.nan, np.nan)
    if isinstance(initial_error.magnitude, MagnitudeRange):
        lo, hi = initial_error.magnitude.uniform
        return (min(lo, hi), max(lo, hi))
    return (initial_error.magnitude, initial_error.magnitude)


def _dimensions(config: StudyConfig, axes: dict, source: str) -> list[Dimension]:
    linked = {key: group for group in config.link for key in group}
    dimensions, seen = [], set()
    for key in axes:
        if key in seen:
            continue
        group = linked.get(key, [key])
        values = {k: axis_values(k, axes[k], config.seed) for k in group}
        sizes = {len(v) for v in values.values()}
        if len(sizes) != 1:
            raise ConfigError(
                f"{source}: link: linked axes {group} have different lengths "
                f"{[len(v) for v in values.values()]}"
            )
        if 0 in sizes:
            raise ConfigError(f"{source}: axes.{key}: empty axis")
        dimensions.append(Dimension(name=group[0], values=values))
        seen.update(group)
    if config.design is not None:
        dimensions.append(Dimension("design", design_values(config.design, config.seed)))
    if config.adaptive is not None:  # the grid of an adaptive study is its initial design
        unit = space_filling(config.adaptive, config.adaptive.initial, config.seed)
        dimensions.append(Dimension(POINT_DIMENSION, to_values(config.adaptive, unit)))
    return dimensions


def _check_adaptive(config: StudyConfig, raw: Mapping, base: dict, source: str) -> None:
    """One-line errors for an adaptive study: its keys, its budget, and every corner of its box
    valid as a scenario (so that every point inside is)."""
    adaptive = config.adaptive
    for name in NOT_WITH_ADAPTIVE:
        if raw.get(name):
            raise ConfigError(
                f"{source}: {name}: an adaptive study places its own points in its box "
                f"(adaptive.axes); it has no {name} (run a grid study for them)"
            )
    for key in adaptive.axes:
        _check_axis_key(key, "adaptive.axes", source)
    first = adaptive.initial * config.n_seeds
    if adaptive.budget < first:
        raise ConfigError(
            f"{source}: adaptive.budget: {adaptive.budget} trajectories is less than the initial "
            f"design ({adaptive.initial} points x {config.n_seeds} seeds = {first})"
        )
    keys = adaptive.keys
    for corner in itertools.product(*(adaptive.axes[k].bounds for k in keys)):
        data = base
        for key, value in zip(keys, corner):
            if key not in DRAWN_AXES:
                data = set_dotted(data, key, float(value))
        try:
            validate_mapping(data, source, Scenario)
        except ConfigError as exc:
            raise _box_error(exc, source) from None


def _box_error(exc: ConfigError, source: str) -> ConfigError:
    """A scenario error at a point of an adaptive box, attributed to the box's axis."""
    message = str(exc).split(": ", 1)[1]
    return ConfigError(f"{source}: adaptive.axes.{message.split(': ', 1)[0]}.bounds: "
                       f"{message.split(': ', 1)[-1]} (at a corner of the box)")  # fmt: skip


def resolved_yaml(study: Study) -> str:
    return yaml.safe_dump(study.resolved(), sort_keys=False)
