"""The YAML schema is derived from the model's declarations: the two cannot drift."""

import dataclasses
from typing import get_args

import pytest

import quadjax
from quadjax.config import scenario as schema
from quadjax.config.choices import CHOICES, choice_names
from quadjax.config.study import STATIC_KEYS
from quadjax.model.plant import QuadrotorParams
from quadjax.settings import declared_settings, undeclared_fields
from quadjax.simulation.spec import SimSpec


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


def test_discrete_choices_are_the_table_of_choices():
    assert literal_choices("controller", "switching") == {"sign", "tanh", "sat"}
    assert literal_choices("controller", "feedback") == {"output", "state"}
    assert literal_choices("reference", "kind") == {"setpoint", "helix", "figure8"}
    assert literal_choices("observer", "kind") == {"riccati", "high_gain", "ekf"}
    for key, choice in CHOICES.items():
        section, name = key.split(".")
        assert literal_choices(section, name) == set(choice.options), key
        assert schema.SECTION_MODELS[section].model_fields[name].default == choice.default


@pytest.mark.parametrize("key", sorted(CHOICES))
def test_every_named_choice_reaches_the_spec_as_an_instance_of_its_class(key):
    """A scenario's name becomes an instance of the table's class (no string reaches the
    core), and the spec's instances name back to the scenario's names."""
    for name, cls in CHOICES[key].options.items():
        spec = quadjax.Scenario.from_mapping({key: name}).spec()
        instance = (
            spec.controller.switching
            if key == "controller.switching"
            else getattr(spec, CHOICES[key].field)
        )
        assert type(instance) is cls
        assert choice_names(spec)[key] == name
    for field in dataclasses.fields(SimSpec):
        assert not isinstance(getattr(quadjax.Scenario().spec(), field.name), str), field.name


def test_choice_classes_are_final_and_their_bases_abstract():
    """Every class of the table is final (nothing of the table derives from it), derives from
    an abstract base that cannot be instantiated (equinox's rule), and hashes, as a static spec
    must."""
    classes = {cls for choice in CHOICES.values() for cls in choice.options.values()}
    for cls in classes:
        assert not any(issubclass(other, cls) for other in classes - {cls}), cls
        base = cls.__mro__[1]
        assert base.__name__.startswith("Abstract"), cls
        with pytest.raises(TypeError):
            base()
    spec = quadjax.Scenario().spec()
    assert hash(spec) == hash(quadjax.Scenario().spec()) and spec == quadjax.Scenario().spec()
    assert spec != quadjax.Scenario.from_mapping({"controller.switching": "sat"}).spec()


def test_static_keys_are_the_fields_of_simspec():
    """The static keys are SimSpec's numbers and the keys of the choices that fill its other
    fields (the switching law inside the controller)."""
    fields = {f.name for f in dataclasses.fields(SimSpec)} - set(schema.DERIVED_FIELDS[SimSpec])
    assert STATIC_KEYS - {"seed"} == {
        f"{declared.section}.{declared.key or name}"
        for name, declared in declared_settings(SimSpec).items()
    } | set(CHOICES)
    assert len(STATIC_KEYS - {"seed"}) == len(fields) + len(CHOICES)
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
