"""The operating set: validation, defaults, normalization, and where it can be set."""

import math

import pytest
import yaml

from hinf_controller.config import ConfigError, ControllerConfig
from hinf_controller.controller_node import (
    OPERATING_SET_FIELDS,
    OPERATING_SET_PREFIX,
    controller_config,
)
from hinf_controller.operating_set import OperatingSet, OperatingSetError
from inverter_plant.parameters import LclParameters
from scenario_runner.experiment import load_experiment


def test_defaults_are_the_issue_s_set():
    s = OperatingSet()
    assert (s.inverter_inductance_tolerance, s.capacitance_tolerance) == (0.2, 0.2)
    assert s.grid_inductance_tolerance == 0.5
    assert (s.load_conductance_min, s.load_conductance_max) == (0.0, 0.2)
    assert s.delays == (1,)


@pytest.mark.parametrize(
    ("changes", "field", "detail"),
    [
        ({"capacitance_tolerance": 1.0}, "capacitance_tolerance", "[0, 1)"),
        ({"inverter_inductance_tolerance": -0.1}, "inverter_inductance_tolerance", "[0, 1)"),
        ({"resistance_tolerance": 1.5}, "resistance_tolerance", "[0, 1]"),
        ({"grid_inductance_tolerance": math.nan}, "grid_inductance_tolerance", "nan"),
        ({"load_conductance_min": -0.01}, "load_conductance_min", "open circuit"),
        ({"load_conductance_min": 0.3}, "load_conductance_max", ">= load_conductance_min"),
        ({"load_conductance_max": "0.2"}, "load_conductance_max", "'0.2'"),
        ({"delay_samples_min": 1.5}, "delay_samples_min", "integer"),
        ({"delay_samples_min": 2}, "delay_samples_max", ">= delay_samples_min"),
        ({"capacitance_tolerance": True}, "capacitance_tolerance", "True"),
    ],
)
def test_bad_values_are_refused_naming_the_field_and_the_reason(changes, field, detail):
    with pytest.raises(OperatingSetError, match=rf"operating_set\.{field}: .*") as info:
        OperatingSet(**changes)
    assert detail in str(info.value)
    # The same error through the controller configuration, as a ConfigError.
    with pytest.raises(ConfigError, match=rf"operating_set\.{field}"):
        ControllerConfig(operating_set=changes)


def test_unknown_settings_are_refused_with_the_known_names():
    with pytest.raises(ConfigError, match="unknown setting.*load_resistance.*known: "):
        ControllerConfig(operating_set={"load_resistance": 5.0})


def test_config_takes_a_mapping_and_round_trips():
    config = ControllerConfig(operating_set={"load_conductance_max": 0.1, "delay_samples_max": 2})
    assert isinstance(config.operating_set, OperatingSet)
    assert config.operating_set.delays == (1, 2)
    again = ControllerConfig.from_mapping(config.as_dict())
    assert again.operating_set == config.operating_set
    assert config.replace(noise_weight=1e-4).operating_set == config.operating_set


def test_normalized_parameters_cover_the_declared_ranges():
    params = LclParameters()
    uncertain = {p.name: p for p in OperatingSet().uncertain_parameters("grid_forming", params)}
    assert list(uncertain) == [
        "inverter_inductance",
        "capacitance",
        "grid_inductance",
        "load_conductance",
    ]
    li = uncertain["inverter_inductance"]
    assert li.value(-1) == pytest.approx(1.2e-3) and li.value(1) == pytest.approx(1.8e-3)
    load = uncertain["load_conductance"]
    assert load.value(-1) == pytest.approx(0.0, abs=1e-15)
    assert load.value(1) == pytest.approx(0.2)
    assert load.value(0) == pytest.approx(0.05)  # 20 ohm, the plant's default load
    # Grown sets stay passive.
    assert min(load.value(d / 10) for d in range(-40, 41)) >= 0.0
    # Zero-width values are not parameters; the grid-following plant has no load.
    names = [p.name for p in OperatingSet().uncertain_parameters("lcl_grid_following", params)]
    assert names == ["inverter_inductance", "capacitance", "grid_inductance"]


def test_operating_set_as_scalar_ros_parameters():
    defaults = ControllerConfig()
    values = {name: getattr(defaults, name) for name in defaults.as_dict()}
    values.pop("plant_parameters")
    values.pop("operating_set")
    for name in OPERATING_SET_FIELDS:
        values[OPERATING_SET_PREFIX + name] = getattr(defaults.operating_set, name)
    values[OPERATING_SET_PREFIX + "load_conductance_max"] = 0.5
    assert controller_config(values).operating_set.load_conductance_max == 0.5
    values[OPERATING_SET_PREFIX + "load_conductance_max"] = -1.0
    with pytest.raises(ConfigError, match="operating_set.load_conductance_max"):
        controller_config(values)


def test_operating_set_in_an_experiment_file(tmp_path):
    experiment = load_experiment("grid_forming_classical_icov")
    data = dict(experiment.source)
    data["controller"] = {**data["controller"], "operating_set": {"capacitance_tolerance": 0.3}}
    path = tmp_path / "icov_tolerant.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_experiment(path).controller.operating_set.capacitance_tolerance == 0.3
    data["controller"]["operating_set"] = {"capacitance_tolerance": 3}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="operating_set.capacitance_tolerance"):
        load_experiment(path)
