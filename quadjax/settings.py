"""Declaring a setting once: its default, bounds, unit and meaning, beside the field it fills.

Every numeric group of the model (:class:`~quadjax.model.plant.QuadrotorParams`,
:class:`~quadjax.model.observer.ObserverGains`, ...) and the static settings of a simulation
(:class:`~quadjax.simulation.spec.SimSpec`) declare their fields with :func:`setting`.
The YAML schema (:mod:`quadjax.config.scenario`) is derived from these declarations, so a field
added to a model group is a scenario key, with its default and bounds, without a second
declaration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import numpy as np

DRAW_DTYPE = np.float32
"""The dtype of every random draw (sensor noise, gusts, initial errors, randomised plants),
whatever the precision of the solve: a 32- and a 64-bit run of a seed see the same draws, so
their outcomes pair exactly (converted draws, rounded once to the run's precision)."""


@dataclass(frozen=True)
class Setting:
    """What the schema needs to know of one field.

    ``default``: the value of the paper's scenario (or None where a key is optional);
    ``doc``: meaning, and unit in parentheses; ``yaml_type``: the Python type of the YAML value
    (``float``, ``bool``, ``list[float]``, or a ``Literal`` of choices); ``bounds``: pydantic's
    ``gt``/``ge``/``lt``/``le`` and ``min_length``/``max_length``; ``section`` and ``key``:
    where the key lives in a scenario file (default: the group's section, the field's name).
    """

    default: Any
    doc: str
    yaml_type: Any = float
    bounds: dict = dataclasses.field(default_factory=dict)
    section: str | None = None
    key: str | None = None


def setting(
    default: Any,
    doc: str,
    *,
    yaml_type: Any = float,
    section: str | None = None,
    key: str | None = None,
    static: bool = False,
    **bounds,
):
    """A dataclass / ``eqx.Module`` field carrying its :class:`Setting` in its metadata.

    The field itself has no default: the model's groups are always built complete, from a
    scenario, where the defaults apply.
    """
    declared = Setting(default, doc, yaml_type, bounds, section, key)
    metadata = {"setting": declared}
    if static:
        return eqx.field(static=True, metadata=metadata)
    return dataclasses.field(metadata=metadata)


def declared_settings(cls) -> dict[str, Setting]:
    """Field name -> :class:`Setting` for every declared field of ``cls`` (in order)."""
    return {
        field.name: field.metadata["setting"]
        for field in dataclasses.fields(cls)
        if "setting" in field.metadata
    }


def undeclared_fields(cls) -> list[str]:
    """Fields of ``cls`` without a :class:`Setting` (filled from other keys, or derived)."""
    return [field.name for field in dataclasses.fields(cls) if "setting" not in field.metadata]
