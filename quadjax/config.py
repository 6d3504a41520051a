"""Scenario files: the one place where defaults live, the only reader of YAML for scenarios.

A scenario YAML is validated by pydantic models that reject unknown keys, wrong types, non-finite
numbers and inconsistent settings; every problem becomes a :class:`ConfigError` with a one-line
message ``FILE: key: what is wrong``. The validated model is then turned into the PyTrees of the
core (:class:`quadjax.closed_loop.Scenario`) and the static :class:`~quadjax.closed_loop.SimSpec`.

The defaults are the paper's section 6 (Guisser & Medromi), so an empty file is the paper's
scenario.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import jax.numpy as jnp
import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .closed_loop import SOLVERS, Scenario, SimSpec
from .controller import ControllerGains, is_hurwitz_cubic, lambdas_from_poles
from .metrics import MetricSettings
from .observer import ObserverGains
from .plant import Disturbance, QuadrotorParams
from .reference import ReferenceParams


class ConfigError(Exception):
    """A bad input, with a one-line message naming the file and the key."""


Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vector12 = Annotated[list[float], Field(min_length=12, max_length=12)]

PAPER_X_HAT0 = [0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.1, 0.1, 0.4, 0.2, 0.2, 0.5]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class PlantConfig(_Section):
    g: Positive = 9.81
    m: Positive = 0.56
    d: Positive = 0.21
    Ix: Positive = 0.0142
    Iy: Positive = 0.0142
    Iz: Positive = 0.0284
    b: Positive = 2.98e-6  # not in the paper: a typical value for a vehicle of this size
    kappa: Positive = 1.14e-7  # not in the paper: likewise


class ModelConfig(_Section):
    """What the observer and controller believe; each key defaults to the plant's value."""

    g: Positive | None = None
    m: Positive | None = None
    d: Positive | None = None
    Ix: Positive | None = None
    Iy: Positive | None = None
    Iz: Positive | None = None
    b: Positive | None = None
    kappa: Positive | None = None


class ObserverConfig(_Section):
    theta: Positive = 2.0
    S0: Positive = 1.0


class ControllerConfig(_Section):
    k_xi: Positive = 10.0
    k_psi: Positive = 10.0
    poles_xi: Vector3 = [-2.0, -2.0, -2.0]  # (p+2)^3: (lambda1, lambda2, lambda3) = (8, 12, 6)
    pole_psi: float = -2.0  # (p+2): lambda4 = 2
    lambda_xi: Vector3 | None = None  # instead of poles_xi: (lambda1, lambda2, lambda3)
    lambda_psi: Positive | None = None  # instead of pole_psi: lambda4
    switching: Literal["sign", "tanh", "sat"] = "tanh"
    k0: Positive = 10.0
    feedback: Literal["output", "state"] = "output"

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
            raise _KeyError("lambda_xi", "give either poles_xi or lambda_xi, not both")
        if self.lambda_psi is not None and "pole_psi" in given:
            raise _KeyError("lambda_psi", "give either pole_psi or lambda_psi, not both")
        if any(p >= 0 for p in self.poles_xi):
            raise _KeyError("poles_xi", f"poles must be negative, got {self.poles_xi}")
        if self.pole_psi >= 0:
            raise _KeyError("pole_psi", f"pole must be negative, got {self.pole_psi}")
        if self.lambda_xi is not None and not is_hurwitz_cubic(self.lambda_xi):
            raise _KeyError(
                "lambda_xi",
                f"p^3 + {self.lambda_xi[2]} p^2 + {self.lambda_xi[1]} p + {self.lambda_xi[0]} "
                "is not Hurwitz (need all > 0 and lambda3*lambda2 > lambda1)",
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


class ReferenceConfig(_Section):
    kind: Literal["setpoint", "helix", "figure8"] = "setpoint"
    position: Vector3 = [2.0, 2.0, 3.0]
    yaw: float = math.pi / 4
    radius: NonNegative = 1.0
    angular_rate: float = 0.5
    climb_rate: float = 0.1
    yaw_rate: float = 0.0


class SensorConfig(_Section):
    rate_hz: Positive = 100.0
    noise_std: NonNegative = 0.2
    sample_and_hold: bool = False


class InitialConfig(_Section):
    X0: Vector12 = [0.0] * 12
    X_hat0: Vector12 = PAPER_X_HAT0


class SimConfig(_Section):
    t_final: Positive = 10.0
    dt: Positive = 0.0025  # RK4 at 2.5 ms: final-position error under 1e-3 m (results/benchmark)
    solver: Literal[tuple(SOLVERS)] = "rk4"  # type: ignore[valid-type]
    rtol: Positive | None = None
    atol: Positive | None = None

    @model_validator(mode="after")
    def _tolerances(self):
        if (self.rtol is None) != (self.atol is None):
            raise _KeyError("atol" if self.atol is None else "rtol", "give both rtol and atol")
        if self.rtol is not None and SOLVERS[self.solver].adaptive is None:
            raise _KeyError("solver", f"{self.solver} has no error estimate for rtol/atol")
        return self


class DisturbanceConfig(_Section):
    """Constant force (inertial frame, N) and torque (N m) on the true plant: wind, payload."""

    force_x: float = 0.0
    force_y: float = 0.0
    force_z: float = 0.0
    torque_phi: float = 0.0
    torque_theta: float = 0.0
    torque_psi: float = 0.0


class MetricsConfig(_Section):
    transient: NonNegative = 5.0
    position_band: Positive = 0.1
    yaw_band: Positive = 0.05
    tilt_limit: Annotated[float, Field(gt=0, lt=math.pi / 2)] = math.radians(80)
    thrust_min_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.01  # of the model's hover thrust
    state_bound: Positive = 1e6
    # success: RMS errors over the final window <= tol + noise_factor * sensor.noise_std
    position_tol: Positive = 0.05
    position_noise_factor: NonNegative = 0.5
    yaw_tol: Positive = 0.02
    yaw_noise_factor: NonNegative = 0.25
    estimation_tol: Positive = 0.05
    estimation_noise_factor: NonNegative = 0.75
    tilt_max: Annotated[float, Field(gt=0, lt=math.pi / 2)] = math.radians(60)


class ScenarioConfig(_Section):
    plant: PlantConfig = PlantConfig()
    model: ModelConfig = ModelConfig()
    disturbance: DisturbanceConfig = DisturbanceConfig()
    observer: ObserverConfig = ObserverConfig()
    controller: ControllerConfig = ControllerConfig()
    reference: ReferenceConfig = ReferenceConfig()
    sensor: SensorConfig = SensorConfig()
    initial: InitialConfig = InitialConfig()
    sim: SimConfig = SimConfig()
    metrics: MetricsConfig = MetricsConfig()
    seed: Annotated[int, Field(ge=0)] = 0

    @model_validator(mode="after")
    def _timing(self):
        period = 1.0 / self.sensor.rate_hz
        ratio = period / self.sim.dt
        if self.sim.dt > period * (1 + 1e-9) or abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise _KeyError(
                "sim.dt",
                f"dt = {self.sim.dt} must divide the sensor period 1/rate_hz = {period:g} s",
            )
        samples = self.sim.t_final * self.sensor.rate_hz
        if abs(samples - round(samples)) > 1e-6 * max(samples, 1.0):
            raise _KeyError(
                "sim.t_final",
                f"t_final = {self.sim.t_final} must be a whole number of sensor periods "
                f"({period:g} s)",
            )
        if self.metrics.transient >= self.sim.t_final:
            raise _KeyError(
                "metrics.transient",
                f"transient = {self.metrics.transient} must be shorter than t_final",
            )
        return self

    # -- conversion to the core's PyTrees -------------------------------------------------
    def model_params(self) -> dict[str, float]:
        plant = self.plant.model_dump()
        given = {k: v for k, v in self.model.model_dump().items() if v is not None}
        return plant | given

    def to_scenario(self, array=jnp.asarray) -> Scenario:
        """The core's PyTree; ``array=np.asarray`` builds it on the host (for stacking)."""

        def arr(value):
            return array(value, dtype=float)

        lambda_xi, lambda_psi = self.controller.surface_coefficients()
        model = self.model_params()
        ref, dist = self.reference, self.disturbance
        return Scenario(
            plant=QuadrotorParams(**{k: arr(v) for k, v in self.plant.model_dump().items()}),
            model=QuadrotorParams(**{k: arr(v) for k, v in model.items()}),
            disturbance=Disturbance(
                force=arr([dist.force_x, dist.force_y, dist.force_z]),
                torque=arr([dist.torque_phi, dist.torque_theta, dist.torque_psi]),
            ),
            observer=ObserverGains(theta=arr(self.observer.theta), S0=arr(self.observer.S0)),
            controller=ControllerGains(
                k_xi=arr(self.controller.k_xi),
                k_psi=arr(self.controller.k_psi),
                lambda_xi=arr(lambda_xi),
                lambda_psi=arr(lambda_psi),
                k0=arr(self.controller.k0),
            ),
            reference=ReferenceParams(
                position=arr(ref.position),
                yaw=arr(ref.yaw),
                radius=arr(ref.radius),
                angular_rate=arr(ref.angular_rate),
                climb_rate=arr(ref.climb_rate),
                yaw_rate=arr(ref.yaw_rate),
            ),
            noise_std=arr(self.sensor.noise_std),
            X0=arr(self.initial.X0),
            X_hat0=arr(self.initial.X_hat0),
            metrics=MetricSettings(
                thrust_min=arr(self.metrics.thrust_min_fraction * model["m"] * model["g"]),
                **{
                    k: arr(v)
                    for k, v in self.metrics.model_dump().items()
                    if k != "thrust_min_fraction"
                },
            ),
        )

    def to_spec(self, save_trajectory: bool = False) -> SimSpec:
        return SimSpec(
            t_final=self.sim.t_final,
            dt=self.sim.dt,
            rate_hz=self.sensor.rate_hz,
            solver=self.sim.solver,
            rtol=self.sim.rtol,
            atol=self.sim.atol,
            switching=self.controller.switching,
            feedback=self.controller.feedback,
            reference=self.reference.kind,
            sample_and_hold=self.sensor.sample_and_hold,
            save_trajectory=save_trajectory,
        )


class _KeyError(ValueError):
    """Raised inside validators to name the offending key relative to its section."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key
        self.message = message


# -- reading files ---------------------------------------------------------------------------


def valid_keys(model: type[BaseModel] = ScenarioConfig, prefix: str = "") -> list[str]:
    """All dotted keys a scenario accepts (sections and leaves)."""
    keys = []
    for name, field in model.model_fields.items():
        dotted = f"{prefix}{name}"
        keys.append(dotted)
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            keys.extend(valid_keys(annotation, dotted + "."))
    return keys


def _describe_error(error: dict[str, Any], model: type[BaseModel]) -> tuple[str, str]:
    loc = [str(p) for p in error["loc"]]
    kind = error["type"]
    ctx_error = (error.get("ctx") or {}).get("error")
    if isinstance(ctx_error, _KeyError):
        # A validator names its key relative to its section, or fully dotted from the top.
        if "." in ctx_error.key:
            return ctx_error.key, ctx_error.message
        section = [p for p in loc if not p.isdigit()]
        return ".".join([*section, ctx_error.key]), ctx_error.message
    key = ".".join(loc)
    if kind == "extra_forbidden":
        keys = valid_keys(model)
        parent = ".".join(loc[:-1])
        siblings = [
            k for k in keys if k.rsplit(".", 1)[0] == parent or (not parent and "." not in k)
        ]
        close = difflib.get_close_matches(key, siblings or keys, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        return key, f"unknown key{hint}"
    value = error.get("input")
    shown = repr(value) if not isinstance(value, dict) else "a mapping"
    return key, f"{error['msg'].lower()} (got {shown})"


def validate_mapping(data: Any, source: str, model: type[BaseModel] = ScenarioConfig):
    """Validate a parsed mapping; raise ConfigError('source: key: message')."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: the file must hold a mapping of keys, not {type(data).__name__}"
        )
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        key, message = _describe_error(exc.errors()[0], model)
        raise ConfigError(f"{source}: {key}: {message}") from None


class _Loader(yaml.SafeLoader):
    """Safe YAML loader that also reads 1e-6 as a number (YAML 1.2 floats), not a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file; missing files and syntax errors become one-line ConfigErrors."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: YAML syntax error at {where}{problem}") from None


def set_dotted(data: dict, key: str, value: Any) -> dict:
    """Copy of a nested mapping with ``a.b.c`` set to value."""
    data = dict(data)
    node = data
    parts = key.strip().split(".")
    for part in parts[:-1]:
        child = node.get(part)
        child = dict(child) if isinstance(child, dict) else {}
        node[part] = child
        node = child
    node[parts[-1]] = value
    return data


def expand_dotted_keys(data: dict) -> dict:
    """Nested mapping from one that may use dotted keys (``observer.theta: 4``)."""
    out: dict = {}
    for key, value in data.items():
        if isinstance(value, dict):
            value = expand_dotted_keys(value)
        if isinstance(key, str) and "." in key:
            out = set_dotted(out, key, value)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def apply_overrides(data: dict, overrides: list[str], source: str) -> dict:
    """Apply ``dotted.key=value`` overrides (values parsed as YAML) to a nested mapping."""
    data = expand_dotted_keys(dict(data or {}))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item}: expected dotted.key=value")
        key, raw = item.split("=", 1)
        try:
            value = parse_yaml(raw)
        except yaml.YAMLError:
            raise ConfigError(f"{source}: {key}: cannot parse value {raw!r}") from None
        data = set_dotted(data, key, value)
    return data


def load_scenario(path: str | Path | None = None, overrides: list[str] = ()) -> ScenarioConfig:
    """Read and validate a scenario file (None: the built-in paper scenario)."""
    if path is None:
        source, data = "<defaults>", {}
    else:
        source, data = str(path), read_yaml(path)
        if data is not None and not isinstance(data, dict):
            raise ConfigError(f"{source}: the file must hold a mapping of keys")
    return validate_mapping(apply_overrides(data, list(overrides), source), source)


def shipped_config(name: str) -> Path:
    """Path of a file shipped in the project's configs/ folder (installed with the package)."""
    return Path(__file__).parent / "configs" / name
