"""The YAML schema is derived from the model's declarations: the two cannot drift."""

import dataclasses
from typing import get_args

import pytest

import quadjax
from quadjax.config import scenario as schema
from quadjax.config.study import STATIC_KEYS
from quadjax.model.controller import SWITCHING_LAWS
from quadjax.model.observer import OBSERVERS
from quadjax.model.plant import QuadrotorParams
from quadjax.model.reference import REFERENCES
from quadjax.settings import declared_settings, undeclared_fields
from quadjax.simulation.closed_loop import FEEDBACKS, SimSpec
from quadjax.simulation.solvers import SOLVERS


@pytest.mark.parametrize("group", list(schema.GROUP_SECTION), ids=lambda g: g.__name__)
def test_every_field_of_a_group_is_a_key_or_documented_as_derived(group):
    assert set(undeclared_fields(group)) == set(schema.DERIVED_FIELDS.get(group, {}))
    for name, declared in declared_settings(group).items():
        section = declared.section or schema.GROUP_SECTION[group]
        key = declared.key or name
        field = schema.SECTION_MODELS[section].model_fields.get(key)
        assert field is not None, f"{group.__name__}.{name} is not the key {section}.{key}"
        assert field.default == declared.default, f"{section}.{key}"
        assert field.description == declared.doc


@pytest.mark.parametrize("section", schema.SECTIONS)
def test_every_key_of_a_section_comes_from_a_declaration(section):
    declared = set(schema.section_settings(section))
    yaml_only = set(schema.SURFACE_KEYS) if section == "controller" else set()
    assert set(schema.SECTION_MODELS[section].model_fields) == declared | yaml_only


def test_the_model_section_mirrors_the_plant_with_plant_defaults():
    plant = schema.SECTION_MODELS["plant"].model_fields
    model = schema.SECTION_MODELS["model"].model_fields
    # The actuators' numbers and the static choices belong to the vehicle alone.
    assert set(model) == set(declared_settings(QuadrotorParams)) - set(QuadrotorParams.PLANT_ONLY)
    assert set(model) < set(plant) and {"omega_max", "actuators"} <= set(plant) - set(model)
    assert all(field.default is None for field in model.values())
    scenario = quadjax.Scenario.from_mapping({"plant.m": 0.7, "model.Ix": 0.02})
    values = scenario.model_values()
    assert values["m"] == 0.7 and values["Ix"] == 0.02 and values["Iy"] == 0.0142


def literal_choices(section, key):
    annotation = schema.SECTION_MODELS[section].model_fields[key].annotation
    return set(get_args(annotation))


def test_discrete_choices_are_their_registries():
    assert (
        literal_choices("controller", "switching") == set(SWITCHING_LAWS) == {"sign", "tanh", "sat"}
    )
    assert literal_choices("controller", "feedback") == set(FEEDBACKS) == {"output", "state"}
    assert (
        literal_choices("reference", "kind") == set(REFERENCES) == {"setpoint", "helix", "figure8"}
    )
    assert literal_choices("observer", "kind") == set(OBSERVERS) == {"riccati", "high_gain", "ekf"}
    assert literal_choices("sim", "solver") == set(SOLVERS)


def test_static_keys_are_the_fields_of_simspec():
    fields = {f.name for f in dataclasses.fields(SimSpec)} - set(schema.DERIVED_FIELDS[SimSpec])
    assert len(STATIC_KEYS - {"seed"}) == len(fields)
    for key in STATIC_KEYS - {"seed"}:
        section, name = key.split(".")
        assert section in schema.SECTIONS and name in schema.SECTION_MODELS[section].model_fields


def test_params_take_every_declared_value():
    """A value set in YAML reaches its leaf of the PyTree, for every declared numeric key."""
    base = quadjax.Scenario(plant={"aerodynamics": "linear", "drag": 0.1})  # gusts need drag
    for group, section in schema.GROUP_SECTION.items():
        if group in (SimSpec, quadjax.SuccessCriterion):
            continue
        for name, declared in declared_settings(group).items():
            key = f"{declared.section or section}.{declared.key or name}"
            default = 0.05 if declared.default is None else declared.default  # null: derived
            changed = (
                [v * 1.1 + 0.01 for v in default]
                if isinstance(default, list)
                else default * 1.1 + 0.01
            )
            params = base.replace({key: changed}).params()
            holder = params if group is quadjax.ClosedLoopParams else getattr(params, section)
            assert float(getattr(holder, name).ravel()[0]) == pytest.approx(
                changed[0] if isinstance(changed, list) else changed
            ), key
