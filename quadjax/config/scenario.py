"""Scenarios: the YAML schema, derived from the model's declarations, and the Scenario object.

Each section of a scenario file is built from the :func:`~quadjax.settings.setting` declarations
of the groups that own its keys (:data:`SECTION_GROUPS`): defaults, bounds and meanings live
there, once. The only keys declared here are the two ways of giving the sliding surfaces
(:data:`SURFACE_KEYS`) and ``seed``. Validation rejects unknown keys, wrong types, non-finite
numbers and inconsistent settings with a one-line :class:`~quadjax.config.files.ConfigError`.

The defaults are the paper's section 6 (Guisser & Medromi), so an empty file is the paper's
scenario.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin

import jax.numpy as jnp
import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    create_model,
    field_validator,
    model_validator,
)

from ..analysis.success import SuccessCriterion
from ..model.controller import ControllerGains, is_hurwitz_cubic, lambdas_from_poles
from ..model.observer import ObserverGains
from ..model.plant import Disturbance, QuadrotorParams
from ..model.reference import ReferenceParams
from ..settings import Setting, declared_settings
from ..simulation.metrics import MetricSettings
from ..simulation.spec import ClosedLoopParams, SimSpec
from .choices import CHOICES, choice_class, spec_choices, unread_by
from .files import (
    ConfigError,
    ConfigWarning,
    InvalidKey,
    apply_overrides,
    expand_dotted,
    expand_dotted_keys,
    read_yaml,
    validate_mapping,
)

# The groups whose declared settings make up each section, with the section their fields
# belong to unless a setting names another (SimSpec's and ClosedLoopParams' own fields do).
GROUP_SECTION = {
    QuadrotorParams: "plant",
    Disturbance: "disturbance",
    ObserverGains: "observer",
    ControllerGains: "controller",
    ReferenceParams: "reference",
    MetricSettings: "metrics",
    SuccessCriterion: "metrics",
    ClosedLoopParams: None,
    SimSpec: None,
}
SECTIONS = (
    "plant", "model", "disturbance", "observer", "controller", "reference", "sensor",
    "initial", "sim", "metrics",
)  # fmt: skip
# Group fields not declared as settings, and what fills them.
DERIVED_FIELDS = {
    ControllerGains: {"lambda_xi": "controller.poles_xi or lambda_xi",
                      "lambda_psi": "controller.pole_psi or lambda_psi"},
    ClosedLoopParams: {name: f"section {name}" for name in
                       ("plant", "model", "disturbance", "observer", "controller", "reference", "metrics")},
    SimSpec: {**{choice.field: f"{choice.key}, through quadjax.config.choices"
                 for choice in CHOICES.values() if choice.field},
              "save_trajectory": "set by the caller",
              "adjoint": "set by the tuning's reverse-mode gradient"},
}  # fmt: skip
SURFACE_KEYS = ("poles_xi", "pole_psi", "lambda_xi", "lambda_psi")  # controller.*, YAML only


def _section_of(group, name: str, declared: Setting) -> str:
    return declared.section or GROUP_SECTION[group]


def section_settings(section: str) -> dict[str, tuple[type, str, Setting]]:
    """YAML key -> (group, field name, setting) of every declared key of ``section``.

    ``model`` holds what the observer and controller believe: the :class:`QuadrotorParams` keys
    of ``plant`` but its :attr:`~QuadrotorParams.PLANT_ONLY` ones, and not its static choices
    (``plant.actuators``, ``plant.aerodynamics``). A section's choice keys
    (:data:`~quadjax.config.choices.CHOICES`) come after its declared settings.
    """
    owner = "plant" if section == "model" else section
    out = {}
    for group in (QuadrotorParams,) if section == "model" else GROUP_SECTION:
        for name, declared in declared_settings(group).items():
            if section == "model" and name in QuadrotorParams.PLANT_ONLY:
                continue
            if _section_of(group, name, declared) == owner:
                out[declared.key or name] = (group, name, declared)
    if section != "model":
        for choice in CHOICES.values():
            if choice.section == section:
                out[choice.name] = (SimSpec, choice.field, choice.setting())
    return out


def _annotation(declared: Setting, optional: bool = False):
    yaml_type = declared.yaml_type
    nullable = get_origin(yaml_type) is Union or type(None) in get_args(yaml_type)
    if nullable:
        yaml_type = next(arg for arg in get_args(yaml_type) if arg is not type(None))
    annotated = Annotated[yaml_type, Field(**declared.bounds)] if declared.bounds else yaml_type
    return annotated | None if (nullable or optional) else annotated


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _ControllerRules(_Section):
    """The sliding surfaces are given as poles (default) or as coefficients, not both."""

    poles_xi: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        [-2.0, -2.0, -2.0],
        description="poles of the position sliding dynamics: (p+2)^3 gives (8, 12, 6); a number p is (p, p, p)",
    )
    pole_psi: float = Field(-2.0, description="pole of the yaw sliding dynamics: lambda4 = -pole")
    lambda_xi: Annotated[list[float], Field(min_length=3, max_length=3)] | None = Field(
        None, description="instead of poles_xi: (lambda1, lambda2, lambda3), checked Hurwitz"
    )
    lambda_psi: Annotated[float, Field(gt=0)] | None = Field(
        None, description="instead of pole_psi: lambda4"
    )

    @field_validator("poles_xi", mode="before")
    @classmethod
    def _triple_pole(cls, value):
        """A single number p means the triple pole (p, p, p)."""
        if isinstance(value, int | float) and not isinstance(value, bool):
            return [float(value)] * 3
        return value

    @model_validator(mode="after")
    def _gains_given_once(self):
        given = self.model_fields_set
        if self.lambda_xi is not None and "poles_xi" in given:
            raise InvalidKey("lambda_xi", "give either poles_xi or lambda_xi, not both")
        if self.lambda_psi is not None and "pole_psi" in given:
            raise InvalidKey("lambda_psi", "give either pole_psi or lambda_psi, not both")
        if any(p >= 0 for p in self.poles_xi):
            raise InvalidKey("poles_xi", f"poles must be negative, got {self.poles_xi}")
        if self.pole_psi >= 0:
            raise InvalidKey("pole_psi", f"pole must be negative, got {self.pole_psi}")
        if self.lambda_xi is not None and not is_hurwitz_cubic(self.lambda_xi):
            raise InvalidKey(
                "lambda_xi",
                f"p^3 + {self.lambda_xi[2]} p^2 + {self.lambda_xi[1]} p + {self.lambda_xi[0]} "
                "is not Hurwitz (need all > 0 and lambda3*lambda2 > lambda1)",
            )
        return self

    @model_validator(mode="after")
    def _twin_of_output_feedback(self):
        if self.state_feedback_twin and self.feedback != "output":
            raise InvalidKey(
                "state_feedback_twin",
                "the state-feedback twin runs beside output feedback: needs feedback: output",
            )
        return self

    def surface_coefficients(self) -> tuple[list[float], float]:
        """(lambda1, lambda2, lambda3) and lambda4, from the lambdas if given, else the poles."""
        if self.lambda_xi is not None:
            lambda_xi = self.lambda_xi
        else:
            lambda_xi = [float(v) for v in lambdas_from_poles(np.asarray(self.poles_xi), 0.0)[0]]
        lambda_psi = self.lambda_psi if self.lambda_psi is not None else -self.pole_psi
        return lambda_xi, lambda_psi


class _SimRules(_Section):
    @model_validator(mode="after")
    def _tolerances(self):
        if (self.rtol is None) != (self.atol is None):
            raise InvalidKey("atol" if self.atol is None else "rtol", "give both rtol and atol")
        if self.rtol is not None and choice_class("sim.solver", self.solver).adaptive is None:
            raise InvalidKey("solver", f"{self.solver} has no error estimate for rtol/atol")
        return self


class _PlantRules(_Section):
    @model_validator(mode="after")
    def _rotor_limits(self):
        if self.omega_min >= self.omega_max:
            raise InvalidKey(
                "omega_min",
                f"omega_min = {self.omega_min} must be below omega_max = {self.omega_max}",
            )
        return self


SECTION_RULES = {"plant": _PlantRules, "controller": _ControllerRules, "sim": _SimRules}


def _section_model(section: str) -> type[BaseModel]:
    optional = section == "model"  # what the observer and controller believe: plant's by default
    fields = {}
    for key, (_, _, declared) in section_settings(section).items():
        default = None if optional else declared.default
        fields[key] = (_annotation(declared, optional), Field(default, description=declared.doc))
    name = f"{section.capitalize()}Section"
    model = create_model(name, __base__=SECTION_RULES.get(section, _Section), **fields)
    model.__doc__ = (
        "What the observer and controller believe; each key defaults to the plant's value."
        if optional
        else f"Keys of the scenario section ``{section}``."
    )
    return model


SECTION_MODELS = {section: _section_model(section) for section in SECTIONS}


def _section_field(section: str):
    model = SECTION_MODELS[section]
    return (model, Field(default_factory=model))


class _ScenarioBase(_Section):
    seed: Annotated[int, Field(ge=0)] = Field(0, description="noise seed")

    @model_validator(mode="after")
    def _timing(self):
        period = 1.0 / self.sensor.rate_hz
        ratio = period / self.sim.dt
        if self.sim.dt > period * (1 + 1e-9) or abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise InvalidKey(
                "sim.dt",
                f"dt = {self.sim.dt} must divide the sensor period 1/rate_hz = {period:g} s",
            )
        samples = self.sim.t_final * self.sensor.rate_hz
        if abs(samples - round(samples)) > 1e-6 * max(samples, 1.0):
            raise InvalidKey(
                "sim.t_final",
                f"t_final = {self.sim.t_final} must be a whole number of sensor periods "
                f"({period:g} s)",
            )
        actuators = choice_class("plant.actuators", self.plant.actuators)
        if actuators.has_rotor_states and self.plant.motor_tau < self.sim.dt:
            raise InvalidKey(
                "plant.motor_tau",
                f"motor_tau = {self.plant.motor_tau} must be at least sim.dt = {self.sim.dt} "
                "(fixed steps are unstable on a faster motor)",
            )
        aerodynamics = choice_class("plant.aerodynamics", self.plant.aerodynamics)
        if self.disturbance.gust_intensity > 0 and not (
            aerodynamics.feels_wind and self.plant.drag > 0
        ):
            raise InvalidKey(
                "disturbance.gust_intensity",
                "gusts act through the drag: set plant.aerodynamics: linear and plant.drag > 0",
            )
        if self.metrics.transient >= self.sim.t_final:
            raise InvalidKey(
                "metrics.transient",
                f"transient = {self.metrics.transient} must be shorter than t_final",
            )
        return self


_ScenarioFields = create_model(
    "_ScenarioFields",
    __base__=_ScenarioBase,
    **{section: _section_field(section) for section in SECTIONS},
)


def _mapping(scenario_like: Any, source: str) -> dict:
    if not isinstance(scenario_like, Mapping):
        raise ConfigError(
            f"{source}: expected a mapping of keys, not {type(scenario_like).__name__}"
        )
    return expand_dotted(dict(scenario_like), source)


class Scenario(_ScenarioFields):
    """One closed-loop scenario: every key of a scenario file, validated, with the paper's defaults.

    Build it from keyword arguments (sections as mappings), a YAML file or a mapping:

    ```python
    quadjax.Scenario()                                   # the paper's section 6
    quadjax.Scenario(observer={"theta": 4}, seed=3)
    quadjax.Scenario.from_yaml("configs/paper.yaml", overrides=["sensor.noise_std=0"])
    quadjax.Scenario.from_mapping({"observer.theta": 4, "sim": {"t_final": 5}})
    scenario.replace({"controller.k_xi": 20}, seed=1)   # a validated copy
    ```

    ``from_yaml`` and ``from_mapping`` raise :class:`~quadjax.ConfigError` for invalid values
    (one line: source, key, problem); the constructor raises pydantic's ``ValidationError``.
    ``params()`` and ``spec()`` give the numeric PyTree and the static settings of the solve.
    """

    @model_validator(mode="before")
    @classmethod
    def _dotted_keys(cls, data):
        return expand_dotted_keys(data) if isinstance(data, Mapping) else data

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_mapping(
        cls, data: Mapping | None, source: str = "<mapping>", overrides: list[str] = ()
    ) -> Scenario:
        """A scenario from a mapping of nested or dotted keys, with ``key=value`` overrides.

        A setting the chosen designs do not read (a nonzero ``plant.drag`` with
        ``aerodynamics: none``) gives a :class:`~quadjax.ConfigWarning` naming it."""
        data = apply_overrides(_mapping(data or {}, source), list(overrides), source)
        scenario = validate_mapping(data, source, cls)
        for line in scenario.unread_settings():
            warnings.warn(ConfigWarning(f"{source}: {line}"), stacklevel=2)
        return scenario

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: list[str] = ()) -> Scenario:
        """Read and validate a scenario file; ``overrides`` are ``dotted.key=value`` strings."""
        data = read_yaml(path)
        if data is not None and not isinstance(data, dict):
            raise ConfigError(f"{path}: the file must hold a mapping of keys")
        for kind, keys, command in _OTHER_FILES:
            found = sorted(set(data or {}) & keys)
            if found:
                raise ConfigError(
                    f"{path}: a {kind} file, not a scenario (it has {', '.join(found)}): "
                    f"{command} it"
                )
        return cls.from_mapping(data or {}, str(path), overrides)

    @classmethod
    def coerce(cls, scenario: Scenario | Mapping | str | Path | None) -> Scenario:
        """A Scenario from a Scenario, a mapping, a path, or None (the paper's defaults)."""
        if isinstance(scenario, Scenario):
            return scenario
        if scenario is None:
            return cls.from_mapping({}, "<defaults>")
        if isinstance(scenario, str | Path):
            return cls.from_yaml(scenario)
        return cls.from_mapping(scenario)

    def replace(self, changes: Mapping | None = None, **sections) -> Scenario:
        """A validated copy with some keys changed.

        ``changes`` maps nested or dotted keys to values; keyword arguments are sections (as
        mappings, merged into the current ones) or ``seed``. Giving one form of the sliding
        surfaces (``poles_xi`` or ``lambda_xi``, ``pole_psi`` or ``lambda_psi``) drops the other.
        """
        update = expand_dotted_keys({**dict(changes or {}), **sections})
        data = self.to_dict(only_set=True)
        for section, values in update.items():
            if isinstance(values, Mapping) and isinstance(data.get(section), dict):
                current = dict(data[section])
                if section == "controller":
                    for a, b in (("poles_xi", "lambda_xi"), ("pole_psi", "lambda_psi")):
                        if a in values:
                            current.pop(b, None)
                        if b in values:
                            current.pop(a, None)
                data[section] = {**current, **values}
            else:
                data[section] = values
        return validate_mapping(_mapping(data, "<replace>"), "<replace>", type(self))

    # -- output ---------------------------------------------------------------------------
    def to_dict(self, only_set: bool = False) -> dict:
        """The scenario as a nested mapping (``only_set``: just the keys that were given)."""
        return self.model_dump(mode="json", exclude_unset=only_set)

    def to_yaml(self) -> str:
        """The scenario with every default filled in, as a scenario file."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def success_criterion(self) -> SuccessCriterion:
        """The success thresholds of this scenario (its ``metrics.*`` success keys)."""
        names = declared_settings(SuccessCriterion)
        return SuccessCriterion(**{name: getattr(self.metrics, name) for name in names})

    # -- the core's inputs ----------------------------------------------------------------
    def model_values(self) -> dict[str, float]:
        """The model's parameters: the plant's, overridden by the ``model`` section."""
        given = {k: v for k, v in self.model.model_dump().items() if v is not None}
        return self.plant.model_dump() | given

    def _group(self, group, section_values: Mapping, array, **derived):
        values = dict(derived)
        for name, declared in declared_settings(group).items():
            if name in values:  # a declared key whose value is derived (a null default)
                continue
            section = _section_of(group, name, declared)
            source = section_values if section == GROUP_SECTION[group] else self._section(section)
            values[name] = array(source[declared.key or name])
        return group(**values)

    def _section(self, section: str) -> dict:
        return getattr(self, section).model_dump()

    def params(self, array=jnp.asarray) -> ClosedLoopParams:
        """The numeric PyTree of the solve; ``array=np.asarray`` builds it on the host."""

        def arr(value):
            return array(value, dtype=float)

        lambda_xi, lambda_psi = self.controller.surface_coefficients()
        attitude_noise_std = self.sensor.attitude_noise_std
        return self._group(
            ClosedLoopParams,
            {},
            arr,
            attitude_noise_std=arr(
                self.sensor.noise_std if attitude_noise_std is None else attitude_noise_std
            ),
            plant=self._group(QuadrotorParams, self._section("plant"), arr),
            model=self._group(QuadrotorParams, self.model_values(), arr),
            disturbance=self._group(Disturbance, self._section("disturbance"), arr),
            observer=self._group(ObserverGains, self._section("observer"), arr),
            controller=self._group(
                ControllerGains,
                self._section("controller"),
                arr,
                lambda_xi=arr(lambda_xi),
                lambda_psi=arr(lambda_psi),
            ),  # fmt: skip
            reference=self._group(ReferenceParams, self._section("reference"), arr),
            metrics=self._group(MetricSettings, self._section("metrics"), arr),
        )

    def spec(self, save_trajectory: bool = False) -> SimSpec:
        """The static settings of the solve (changing one recompiles): the declared numbers,
        and the choices as instances (:func:`quadjax.config.choices.spec_choices`)."""
        values = {
            name: self._section(declared.section)[declared.key or name]
            for name, declared in declared_settings(SimSpec).items()
        }
        return SimSpec(
            **values, **spec_choices(self.choice_names()), save_trajectory=save_trajectory
        )

    def choice_names(self) -> dict[str, str]:
        """The names of the scenario's designs: choice key -> name (``observer.kind: riccati``)."""
        return {key: self._section(choice.section)[choice.name] for key, choice in CHOICES.items()}

    def unread_settings(self) -> list[str]:
        """``key: why`` for every setting given with a value other than its default that the
        chosen designs do not read (a nonzero ``plant.drag`` with ``aerodynamics: none``)."""
        given = _leaf_values(self.to_dict(only_set=True))
        defaults = _leaf_values(Scenario().to_dict())
        names = self.choice_names()
        lines = []
        for key, value in given.items():
            why = unread_by(key, names)
            if why is not None and value != defaults.get(key):
                lines.append(f"{key}: {value} is {why}")
        return lines


def valid_scenario_keys() -> list[str]:
    """Every dotted key a scenario accepts (sections and leaves)."""
    from .files import valid_keys

    return valid_keys(_ScenarioFields)


def static_keys() -> set[str]:
    """Scenario keys that change the compiled program: the fields of :class:`SimSpec` (its
    numbers and its choices)."""
    return (
        {
            f"{declared.section}.{declared.key or name}"
            for name, declared in declared_settings(SimSpec).items()
        }
        | set(CHOICES)
        | {"seed"}
    )


# Keys only a study or a tuning file has: a scenario command given one says which it is.
_OTHER_FILES = (
    (
        "study",
        {"axes", "n_seeds", "variants", "design", "refine", "link", "adaptive"},
        "quadjax sweep",
    ),
    ("tuning", {"free", "objective", "train", "validation"}, "quadjax tune"),
)


def _leaf_values(mapping: Mapping, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(_leaf_values(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def load_scenario(path: str | Path | None = None, overrides: list[str] = ()) -> Scenario:
    """Read and validate a scenario file (None: the built-in paper scenario)."""
    if path is None:
        return Scenario.from_mapping({}, "<defaults>", overrides)
    return Scenario.from_yaml(path, overrides)


def key_reference() -> str:
    """Every scenario key with its default and meaning, as a Markdown table (docs/keys.md)."""
    static: dict[str, set] = {}
    for key in static_keys() - {"seed"}:
        section, name = key.split(".")
        static.setdefault(section, set()).add(name)
    success_keys = declared_settings(SuccessCriterion)
    lines = ["| key | default | meaning |", "|---|---|---|"]
    for section in SECTIONS:
        for key, field in SECTION_MODELS[section].model_fields.items():
            default = field.default
            if section == "model":
                shown = "the plant's"
            elif isinstance(default, float):
                shown = f"{default:.6g}"
            else:
                shown = "—" if default is None else str(default)
            meaning = field.description or ""
            if section == "model":
                meaning = "what the observer and controller believe: " + meaning
            if section == "metrics" and key in success_keys:
                meaning = "success criterion, applied after the run: " + meaning
            choices = getattr(field.annotation, "__args__", ())
            if choices and all(isinstance(c, str) for c in choices):
                meaning += f": {', '.join(choices)}"
            if key in static.get(section, ()):
                meaning += " (static: changes the compiled program, not an axis)"
            meaning = meaning.replace("|", "\\|")
            lines.append(f"| `{section}.{key}` | {shown} | {meaning} |")
    lines.append(f"| `seed` | 0 | {_ScenarioBase.model_fields['seed'].description} |")
    return "\n".join(lines) + "\n"
