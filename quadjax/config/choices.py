"""The one table from a scenario's names to the classes of the closed loop's discrete choices.

A scenario file names its designs (``observer.kind: ekf``, ``controller.switching: sign``); the
core never sees those names: :meth:`quadjax.Scenario.spec` turns them here into instances
(``ExtendedKalmanFilter()``, ``DynamicSlidingMode(switching=Sign())``) and passes those in, as
diffrax takes ``solver=Tsit5()``. A new observer is its class plus one line below; the schema,
``docs/keys.md`` and the error messages follow from this table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from ..model.controller import (
    DynamicSlidingMode,
    IntegralSlidingMode,
    Saturation,
    Sign,
    SuperTwisting,
    Tanh,
)
from ..model.kalman import ExtendedKalmanFilter
from ..model.observer import HighGainObserver, RiccatiObserver
from ..model.plant import (
    IdealActuators,
    LaggedActuators,
    LimitedActuators,
    LinearDrag,
    NoAerodynamics,
)
from ..model.reference import FigureEight, Helix, SetPoint
from ..settings import Setting
from ..simulation import solvers
from ..simulation.feedback import OutputFeedback, StateFeedback


@dataclass(frozen=True)
class ChoiceKey:
    """One scenario key that picks a class: its default name, meaning and the named classes.

    ``field`` is the :class:`~quadjax.simulation.spec.SimSpec` field the instance fills (None:
    it is part of another choice, as the switching law is of the controller).
    """

    key: str  # dotted scenario key
    default: str
    doc: str
    options: Mapping[str, type]
    field: str | None

    @property
    def section(self) -> str:
        return self.key.split(".")[0]

    @property
    def name(self) -> str:
        return self.key.split(".")[1]

    def setting(self) -> Setting:
        """The schema's view: a ``Literal`` of the names, with the default and the meaning."""
        return Setting(
            self.default, self.doc, Literal[tuple(self.options)], section=self.section,
            key=self.name,
        )  # fmt: skip

    def name_of(self, instance) -> str:
        """The scenario name of an instance of one of the classes."""
        for name, cls in self.options.items():
            if type(instance) is cls:
                return name
        raise ValueError(f"{type(instance).__name__} is not a choice of {self.key}")


CHOICES = {
    choice.key: choice
    for choice in (
        ChoiceKey("sim.solver", "rk4", "Runge-Kutta method", {
            "euler": solvers.Euler, "heun": solvers.Heun, "bosh3": solvers.Bosh3,
            "rk4": solvers.RK4, "tsit5": solvers.Tsit5, "dopri5": solvers.Dopri5,
            "dopri8": solvers.Dopri8,
        }, "solver"),
        ChoiceKey("controller.switching", "tanh", "switching law sw(sigma)",
                  {"sign": Sign, "tanh": Tanh, "sat": Saturation}, None),
        ChoiceKey("controller.kind", "smc", "sliding-mode law (smc: the paper's dynamic SMC)", {
            "smc": DynamicSlidingMode, "super_twisting": SuperTwisting,
            "integral": IntegralSlidingMode,
        }, "controller"),
        ChoiceKey("controller.feedback", "output",
                  "output: the controller uses the estimates (the paper); state: true states",
                  {"output": OutputFeedback, "state": StateFeedback}, "feedback"),
        ChoiceKey("reference.kind", "setpoint", "desired trajectory",
                  {"setpoint": SetPoint, "helix": Helix, "figure8": FigureEight}, "reference"),
        ChoiceKey("observer.kind", "riccati", "state observer", {
            "riccati": RiccatiObserver, "high_gain": HighGainObserver, "ekf": ExtendedKalmanFilter,
        }, "observer"),
        ChoiceKey("plant.actuators", "ideal",
                  "actuator model (ideal: the paper's, u delivered at once and unlimited; "
                  "limited: rotor speed limits; lagged: limits and first-order motors)",
                  {"ideal": IdealActuators, "limited": LimitedActuators, "lagged": LaggedActuators},
                  "actuators"),
        ChoiceKey("plant.aerodynamics", "none",
                  "aerodynamic force (none: the paper's; linear: drag -plant.drag * velocity)",
                  {"none": NoAerodynamics, "linear": LinearDrag}, "aerodynamics"),
    )
}  # fmt: skip
"""Dotted scenario key -> :class:`ChoiceKey`."""


def choice_class(key: str, name: str) -> type:
    """The class named ``name`` for the scenario key ``key``."""
    return CHOICES[key].options[name]


def spec_choices(names: Mapping[str, str]) -> dict:
    """The :class:`~quadjax.simulation.spec.SimSpec` choice fields for the names of a scenario
    (dotted key -> name): each an instance, the controller holding its switching law."""
    switching = choice_class("controller.switching", names["controller.switching"])()
    fields = {}
    for choice in CHOICES.values():
        if choice.field is None:
            continue
        cls = choice.options[names[choice.key]]
        fields[choice.field] = cls(switching=switching) if choice.field == "controller" else cls()
    return fields


def choice_names(spec) -> dict[str, str]:
    """The scenario names of a spec's choices (dotted key -> name), inverse of
    :func:`spec_choices`."""
    names = {}
    for choice in CHOICES.values():
        instance = getattr(spec, choice.field) if choice.field else spec.controller.switching
        names[choice.key] = choice.name_of(instance)
    return names


# Settings that only some designs read: setting key -> (choice key, the names that read it). A
# value given for a design that does not read it changes nothing; the loaders say so.
READ_ONLY_BY: dict[str, tuple[str, tuple[str, ...]]] = {
    **dict.fromkeys(("plant.omega_min", "plant.omega_max"),
                    ("plant.actuators", ("limited", "lagged"))),
    "plant.motor_tau": ("plant.actuators", ("lagged",)),
    **dict.fromkeys(("plant.drag", "disturbance.gust_intensity", "disturbance.gust_length_scale",
                     "disturbance.gust_airspeed"), ("plant.aerodynamics", ("linear",))),
    "observer.theta": ("observer.kind", ("riccati", "high_gain")),
    "observer.S0": ("observer.kind", ("riccati",)),
    **dict.fromkeys(("observer.ekf_accel_noise", "observer.ekf_angular_accel_noise",
                     "observer.ekf_measurement_noise", "observer.ekf_initial_std"),
                    ("observer.kind", ("ekf",))),
    "controller.k0": ("controller.switching", ("tanh", "sat")),
    **dict.fromkeys(("controller.k2_xi", "controller.k2_psi"),
                    ("controller.kind", ("super_twisting",))),
    **dict.fromkeys(("controller.pole_integral_xi", "controller.pole_integral_psi"),
                    ("controller.kind", ("integral",))),
    **dict.fromkeys(("reference.radius", "reference.angular_rate", "reference.yaw_rate"),
                    ("reference.kind", ("helix", "figure8"))),
    "reference.climb_rate": ("reference.kind", ("helix",)),
}  # fmt: skip


def unread_by(key: str, names: Mapping[str, str]) -> str | None:
    """Why the design named by ``names`` (choice key -> name) does not read the setting ``key``
    (None when it does), e.g. ``not read with plant.aerodynamics: none (only with linear)``."""
    if key not in READ_ONLY_BY:
        return None
    choice, readers = READ_ONLY_BY[key]
    if names[choice] in readers:
        return None
    return f"not read with {choice}: {names[choice]} (only with {' or '.join(readers)})"
