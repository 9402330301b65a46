"""The plant's core config type, and the nodes' parameter files against the core defaults."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from hinf_controller.config import CONFIG_FIELDS, ControllerConfig
from hinf_controller.operating_set import OperatingSet
from inverter_plant.config import (
    PARAMETER_CLASSES,
    PLANT_CONFIG_FIELDS,
    PlantConfig,
    parameter_class,
)
from inverter_plant.models import PLANT_KINDS
from inverter_plant.parameters import LclParameters, LFilterParameters
from inverter_plant.plant_node import NODE_DEFAULTS, plant_settings

PARAMS = Path(__file__).resolve().parents[1] / "ros2_ws" / "params"


def _ros_parameters(name: str, node: str) -> dict:
    return yaml.safe_load((PARAMS / name).read_text())[node]["ros__parameters"]


def test_plant_yaml_lists_plant_config_and_node_defaults():
    values = _ros_parameters("plant.yaml", "inverter_plant")
    defaults = PlantConfig()
    expected = {name: getattr(defaults, name) for name in PLANT_CONFIG_FIELDS}
    expected.update({name: default for name, (default, _) in NODE_DEFAULTS.items()})
    assert values == expected
    # Typed as the node declares them (a 20000 for 20000.0 would be an integer parameter).
    assert all(type(values[name]) is type(expected[name]) for name in expected)


def test_controller_yaml_lists_controller_config_defaults():
    values = _ros_parameters("controller.yaml", "hinf_controller")
    defaults = ControllerConfig()
    operating_set = values.pop("operating_set")
    assert values.pop("synthesize_on_start") is True
    assert values == {name: getattr(defaults, name) for name in CONFIG_FIELDS}
    assert all(type(values[name]) is type(getattr(defaults, name)) for name in values)
    assert OperatingSet.from_mapping(operating_set) == defaults.operating_set
    assert set(operating_set) == {f.name for f in dataclasses.fields(OperatingSet)}


def test_one_parameter_class_per_plant_kind():
    assert set(PARAMETER_CLASSES) == set(PLANT_KINDS)
    assert parameter_class("l_filter") is LFilterParameters
    assert parameter_class("lcl_grid_following") is LclParameters
    with pytest.raises(ValueError, match="must be one of"):
        parameter_class("buck")


def test_plant_config_validates_every_field_naming_it():
    cases = {
        "plant": ({"plant": "buck"}, "plant: must be one of"),
        "plant_parameters": (
            {"plant_parameters": {"capacitance": -1.0}},
            "plant_parameters: capacitance must be a positive",
        ),
        "a parameter of the other class": (
            {"plant": "l_filter", "plant_parameters": {"capacitance": 2e-5}},
            "plant_parameters: unknown LFilterParameters",
        ),
        "formulation": ({"plant": "l_filter", "formulation": "paper"}, "formulation: "),
        "protection": ({"over_current": 0.0}, "protection: over_current must be a positive"),
        "delay": ({"computation_delay_samples": -1}, "computation_delay_samples: "),
        "implementation": ({"implementation": "magic"}, "implementation: implementation must"),
        "carrier": (
            {"implementation": "switched", "switching_frequency_hz": 30e3},
            "implementation: switching_frequency_hz / control rate",
        ),
        "unknown": ({"mode": "lockstep"}, "unknown plant setting"),
    }
    for name, (mapping, message) in cases.items():
        with pytest.raises(ValueError) as error:
            PlantConfig.from_mapping(mapping)
        assert str(error.value).startswith(message), (name, str(error.value))


def test_plant_config_builds_what_the_run_steps():
    config = PlantConfig.from_mapping(
        {"plant": "l_filter", "plant_parameters": {"inductance": 3e-3}, "over_current": 40}
    )
    assert config.parameters == LFilterParameters(inductance=3e-3)
    assert config.over_current == 40.0 and type(config.over_current) is float
    assert config.limits.over_current == 40.0
    model = config.model()
    plant = config.build_plant(model)
    assert plant.model is model and plant.sample_time == config.sample_time == 2e-4
    assert PlantConfig.from_mapping(config.as_dict()) == config


def test_plant_node_settings_split_core_from_pacing():
    values = {name: getattr(PlantConfig(), name) for name in PLANT_CONFIG_FIELDS}
    values.update({name: default for name, (default, _) in NODE_DEFAULTS.items()})
    values["plant_parameters.capacitance"] = 3e-5
    values["plant_parameters.inductance"] = math.nan
    settings = plant_settings(values)
    assert settings.config == PlantConfig(plant_parameters={"capacitance": 3e-5})
    assert settings.parameters.capacitance == 3e-5
    assert settings.mode == "lockstep" and settings.controller_timeout == 2.0
    with pytest.raises(ValueError, match="^real_time_factor: "):
        plant_settings({**values, "real_time_factor": 0.0})
