"""Plant-parameter steps mid-run: sample exact, the state carried over, the open circuit exact,
and refused at load time when the plant cannot take them."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.models import grid_forming_plant, lcl_grid_following_plant, make_plant
from inverter_plant.parameter_events import ParameterStep, step_models
from inverter_plant.parameters import LclParameters
from inverter_plant.protection import ProtectionLimits
from inverter_plant.sample_loop import SampleLoop
from inverter_plant.switched import SwitchedPlant
from scenario_runner.experiment import ExperimentError, experiment_from_mapping, load_experiment

PARAMETERS = LclParameters()
TS = PARAMETERS.sample_time
LIMITS = ProtectionLimits(over_current=1e6, over_voltage=1e6)
STEP = 300  # the sample of the parameter step
END = 700


def _controls(k_zero: int) -> np.ndarray:
    """An open-loop bridge voltage with some content; zero at `k_zero` (see `_reference`)."""
    k = np.arange(END + 1)
    u = 180.0 * np.sin(2 * np.pi * 60.0 * k * TS) + 30.0 * np.sin(2 * np.pi * 1500.0 * k * TS)
    u[k_zero] = 0.0
    return u


def _timeline(parameter_steps=(), i_d=5.0) -> Timeline:
    signals = [SignalStep(0, "v_ref", 150.0, 60.0), SignalStep(100, "i_d", i_d, 60.0)]
    return Timeline(("v_ref", "i_d"), TS, signals, END, parameter_steps)


def _plant(model, implementation: str, delay: int = 1):
    if implementation == "averaged":
        return DiscretePlant(model, TS, delay)
    return SwitchedPlant(model, TS, delay, dc_link_voltage=PARAMETERS.dc_link_voltage)


def _run(loop: SampleLoop, controls: np.ndarray, stop: int | None = None):
    """Rows of a loop driven by the given controls; the state at `stop` if asked."""
    rows, state = [], None
    while not loop.finished:
        if loop.sample == stop:
            state = loop.plant.state.copy()
        k, _ = loop.measurement()
        rows.append(loop.apply(np.array([controls[k]])))
    return np.array(rows), state


def _loop(steps, implementation: str, i_d=5.0) -> SampleLoop:
    model = grid_forming_plant(PARAMETERS)
    timeline = _timeline(steps, i_d)
    plant = _plant(model, implementation)
    models = step_models("grid_forming", "physical", PARAMETERS, timeline.parameter_steps)
    return SampleLoop(model, timeline, LIMITS, 1, plant=plant, step_models=models)


@pytest.mark.parametrize("implementation", ["averaged", "switched"])
@pytest.mark.parametrize(
    "step",
    [
        ParameterStep(STEP, "load_conductance", 0.0),
        ParameterStep(STEP, "load_conductance", 0.2),
        ParameterStep(STEP, "grid_inductance", 2e-3),
        ParameterStep(STEP, "capacitance", 15e-6),
    ],
    ids=lambda step: f"{step.parameter}={step.value:g}",
)
def test_a_step_at_k_is_the_run_of_a_plant_started_at_k_from_that_state(step, implementation):
    # u[STEP - 1] = 0: a fresh plant's empty delay line holds what the running one applies.
    controls = _controls(STEP - 1)
    rows, state = _run(_loop([step], implementation), controls, stop=STEP)
    before, _ = _run(_loop([], implementation), controls)
    assert np.array_equal(rows[:STEP], before[:STEP])  # nothing changes before the step
    assert not np.array_equal(rows[STEP + 1 :], before[STEP + 1 :])

    # The reference: a plant built with the new value, started at STEP from the state there.
    ((_, new_model),) = step_models("grid_forming", "physical", PARAMETERS, [step])
    reference = _plant(new_model, implementation)
    reference.reset(state)
    timeline = _timeline()
    expected = []
    for k in range(STEP, END + 1):
        w = timeline.values(k)
        expected.append(reference.signals(w, np.array([controls[k]])))
        reference.step(np.array([controls[k]]), w)
    signals = slice(4, 9)  # sample, time, v_ref, i_d, then the outputs
    assert np.array_equal(rows[STEP:, signals], np.array(expected))
    assert rows[STEP, 0] == STEP


@pytest.mark.parametrize("implementation", ["averaged", "switched"])
def test_an_open_circuit_draws_no_load_current_from_the_next_sample(implementation):
    loop = _loop([ParameterStep(STEP, "load_conductance", 0.0)], implementation, i_d=0.0)
    rows, _ = _run(loop, _controls(0))
    i = rows[:, loop.record_names.index("i")]
    assert abs(i[STEP]) > 0.1  # the inductor current at the step is carried over ...
    assert np.all(i[STEP + 1 :] == 0.0)  # ... and the open load passes none after it
    assert np.all(np.abs(rows[STEP:, loop.record_names.index("v")]) < 1e4)


def test_an_open_circuit_passes_the_disturbance_current_of_the_interval():
    loop = _loop([ParameterStep(STEP, "load_conductance", 0.0)], "averaged")
    rows, _ = _run(loop, _controls(0))
    i = rows[:, loop.record_names.index("i")]
    i_d = rows[:, loop.record_names.index("i_d")]
    assert np.array_equal(i[STEP + 1 :], -i_d[STEP:-1])


def test_the_open_circuit_is_the_limit_of_a_growing_load_resistance():
    exact = DiscretePlant(grid_forming_plant(PARAMETERS, load_conductance=0.0), TS)
    gaps = []
    for resistance in (1e5, 1e7, 1e9):
        plant = DiscretePlant(grid_forming_plant(LclParameters(load_resistance=resistance)), TS)
        gaps.append(max(np.max(np.abs(plant.Ad - exact.Ad)), np.max(np.abs(plant.Bd - exact.Bd))))
    # The gap shrinks as 1 / R (a factor 100 per step here).
    assert 50 < gaps[0] / gaps[1] < 200 and 50 < gaps[1] / gaps[2] < 200, gaps
    assert gaps[2] < 1e-7


def test_a_load_conductance_is_the_same_model_as_its_resistance():
    by_conductance = grid_forming_plant(PARAMETERS, load_conductance=0.25)
    by_resistance = grid_forming_plant(LclParameters(load_resistance=1 / 0.25))
    assert np.array_equal(by_conductance.system.A, by_resistance.system.A)
    assert np.array_equal(by_conductance.system.B, by_resistance.system.B)


def test_steps_accumulate_and_a_resistance_replaces_a_conductance():
    steps = [
        ParameterStep(10, "load_conductance", 0.0),
        ParameterStep(10, "grid_inductance", 1e-3),
        ParameterStep(20, "load_resistance", 5.0),
    ]
    (k1, open_load), (k2, five_ohm) = step_models("grid_forming", "physical", PARAMETERS, steps)
    assert (k1, k2) == (10, 20)
    assert open_load.instantaneous_states and not five_ohm.instantaneous_states
    expected = grid_forming_plant(LclParameters(grid_inductance=1e-3, load_resistance=5.0))
    assert np.array_equal(five_ohm.system.A, expected.system.A)


def test_a_loop_needs_the_models_of_its_timelines_steps():
    model = grid_forming_plant(PARAMETERS)
    timeline = _timeline([ParameterStep(5, "load_conductance", 0.0)])
    with pytest.raises(ValueError, match="need the plant model"):
        SampleLoop(model, timeline, LIMITS, 1)
    other = lcl_grid_following_plant(PARAMETERS)
    with pytest.raises(ValueError, match="can only switch"):
        DiscretePlant(model, TS).switch_to(DiscretePlant(other, TS))


def test_the_timeline_carries_its_parameter_steps_through_json():
    timeline = Timeline.from_times(
        ("v_ref", "i_d"),
        TS,
        0.5,
        [
            {"time": 0.0, "signal": "v_ref", "amplitude": 150.0, "frequency_hz": 60.0},
            {"time": 0.4, "parameter": "load_conductance", "value": 0.2},
            {"time": 0.25, "parameter": "load_conductance", "value": 0},
        ],
    )
    assert [(s.sample, s.value) for s in timeline.parameter_steps] == [(5000, 0.0), (8000, 0.2)]
    again = Timeline.from_dict(json.loads(json.dumps(timeline.to_dict())))
    assert again == timeline and again.parameter_steps == timeline.parameter_steps
    assert "parameter_steps" not in _timeline().to_dict()  # the shipped runs' JSON as before
    with pytest.raises(ValueError, match="missing keys"):
        Timeline.from_times(("v_ref", "i_d"), TS, 0.5, [{"time": 0.1, "parameter": "x"}])


SOURCE = load_experiment("grid_forming_case_iv").source


def _experiment(*events, kind_source=SOURCE):
    content = copy.deepcopy(kind_source)
    content["timeline"]["events"] = [*content["timeline"]["events"], *events]
    return experiment_from_mapping(content, "steps.yaml")


def test_an_experiment_takes_the_load_steps_and_marks_them():
    experiment = _experiment(
        {"time": 0.25, "parameter": "load_conductance", "value": 0.0},
        {"time": 0.35, "parameter": "load_conductance", "value": 0.05},
        {"time": 0.4, "parameter": "load_conductance", "value": 0.2},
    )
    boundaries = dict(experiment.boundaries())
    assert boundaries[0.25] == "load_conductance = 0 S"
    assert boundaries[0.4] == "load_conductance = 0.2 S"
    assert [k for k, _ in experiment.step_models()] == [5000, 7000, 8000]


LCL_SOURCE = load_experiment("lcl_grid_following").source


@pytest.mark.parametrize(
    ("event", "source", "message"),
    [
        (
            {"time": 0.1, "parameter": "dc_link_voltage", "value": 300.0},
            SOURCE,
            "steps.yaml: timeline: events[3]: parameter 'dc_link_voltage' cannot step on the "
            "grid_forming plant; it can step load_conductance, load_resistance",
        ),
        (
            {"time": 0.1, "parameter": "load_conductance", "value": -0.1},
            SOURCE,
            "steps.yaml: timeline: events[3]: load_conductance: value must be a finite number "
            ">= 0, got -0.1",
        ),
        (
            {"time": 0.1, "parameter": "grid_inductance", "value": 0.0},
            SOURCE,
            "steps.yaml: timeline: events[3]: grid_inductance must be a positive finite number "
            "in H, got 0.0",
        ),
        (
            {"time": 0.01, "parameter": "load_conductance", "value": 0.1},
            LCL_SOURCE,
            "parameter 'load_conductance' cannot step on the lcl_grid_following plant",
        ),
        (
            {"time": 0.1, "parameter": "load_conductance", "value": 0.1, "amplitude": 1.0},
            SOURCE,
            "unknown keys ['amplitude']",
        ),
        (
            {"time": 9.0, "parameter": "load_conductance", "value": 0.1},
            SOURCE,
            "is after end_sample",
        ),
    ],
)
def test_a_step_the_plant_cannot_take_is_refused_at_load_time(event, source, message):
    with pytest.raises(ExperimentError) as error:
        _experiment(event, kind_source=source)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_make_plant_refuses_a_load_conductance_on_a_plant_without_load():
    with pytest.raises(ValueError, match="no load conductance"):
        make_plant("lcl_grid_following", PARAMETERS, load_conductance=0.1)


@pytest.mark.parametrize("implementation", ["averaged", "switched"])
def test_a_switch_takes_every_attribute_that_depends_on_the_model(implementation):
    """A model-dependent attribute added to a plant later must be switched too."""
    one = _plant(grid_forming_plant(PARAMETERS), implementation)
    other = _plant(grid_forming_plant(PARAMETERS, load_conductance=0.0), implementation)

    def differs(a, b) -> bool:
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            return np.shape(a) != np.shape(b) or not np.array_equal(a, b)
        return a is not b and a != b

    kept = {"_delay"}  # the delay line: run state (an object compared by identity here)
    depending = {
        name
        for name, value in vars(one).items()
        if name in vars(other) and name not in kept and differs(value, vars(other)[name])
    }
    assert depending, "the models' plants should differ"
    assert depending <= set(type(one)._MODEL_ATTRIBUTES), depending - set(
        type(one)._MODEL_ATTRIBUTES
    )


def test_a_grid_inductance_step_of_the_grid_following_plant_is_sample_exact():
    model = lcl_grid_following_plant(PARAMETERS)
    timeline = Timeline(
        model.exogenous_inputs,
        TS,
        [SignalStep(0, "v_g", 120.0, 60.0)],
        END,
        [ParameterStep(STEP, "grid_inductance", 2e-3)],
    )
    models = step_models("lcl_grid_following", "physical", PARAMETERS, timeline.parameter_steps)
    loop = SampleLoop(model, timeline, LIMITS, 1, step_models=models)
    controls = _controls(STEP - 1)
    rows, state = _run(loop, controls, stop=STEP)
    reference = DiscretePlant(models[0][1], TS, 1)
    reference.reset(state)
    expected = []
    for k in range(STEP, END + 1):
        w = timeline.values(k)
        expected.append(reference.signals(w, np.array([controls[k]])))
        reference.step(np.array([controls[k]]), w)
    assert np.array_equal(rows[STEP:, 4:9], np.array(expected))
    assert np.array_equal(loop.plant.state, reference.state)
