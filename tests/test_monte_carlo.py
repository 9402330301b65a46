"""Monte Carlo runs over the operating set: seeded draws, statistics, the dask sweep, ROS."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
import yaml

from hinf_controller.design import design_controller
from hinf_controller.operating_set import OperatingSet
from inverter_plant.models import grid_forming_plant
from scenario_runner import monte_carlo
from scenario_runner.experiment import load_experiment
from scenario_runner.outcome import EXIT_CODES, TRIPPED


@pytest.fixture(scope="module")
def short_case_iv(tmp_path_factory):
    """Case IV cut to 0.12 s (150 V, then 180 V at 0.1 s) as a file, with its nominal design."""
    experiment = load_experiment("grid_forming_case_iv")
    content = copy.deepcopy(experiment.source)
    content["name"] = "short_case_iv"
    content["timeline"]["end_time"] = 0.12
    content["timeline"]["events"] = content["timeline"]["events"][:2]
    path = tmp_path_factory.mktemp("mc") / "short_case_iv.yaml"
    path.write_text(yaml.safe_dump(content))
    short = load_experiment(path)
    return path, short, design_controller(short.controller)


def test_a_draw_is_the_nominal_file_with_the_drawn_plant_stepped_at_t0(short_case_iv):
    path, experiment, _ = short_case_iv
    draw = {"index": 4, "values": {"capacitance": 1e-5, "load_conductance": 0.0}}
    content = monte_carlo.sample_content(path, {**draw, "delay_samples": 1})
    assert content["plant"] == experiment.source["plant"]  # the nominal plant section
    assert content["controller"] == {
        **experiment.source["controller"],
        "computation_delay_samples": 1,
    }
    variant = monte_carlo.sample_experiment(path, {**draw, "delay_samples": 1})
    assert variant.controller == experiment.controller  # designed at nominal
    steps = variant.timeline.parameter_steps
    assert [(s.sample, s.parameter, s.value) for s in steps] == [
        (0, "capacitance", 1e-5),
        (0, "load_conductance", 0.0),  # an exact open circuit, not a large resistor
    ]
    ((sample, model),) = variant.step_models()
    stepped = dataclasses.replace(experiment.controller.parameters, capacitance=1e-5)
    expected = grid_forming_plant(stepped, "physical", load_conductance=0.0)
    assert sample == 0 and np.array_equal(model.system.A, expected.system.A)
    assert variant.timeline.steps == experiment.timeline.steps
    assert variant.name == "short_case_iv_mc4"


def test_steps_at_t0_run_like_a_plant_built_at_the_draw(short_case_iv):
    """From a zero state, stepping to the drawn plant at sample 0 is starting there."""
    from scenario_runner.closed_loop import simulate

    path, experiment, design = short_case_iv
    config = experiment.controller
    (draw,) = monte_carlo.draw_samples(config, 1, seed=11)
    assert draw["values"]["load_conductance"] > 0  # a resistor the plant section can hold
    point = {
        **draw,
        "experiment": str(path),
        "controller": monte_carlo.controller_point(design.discrete),
    }
    _, stepped = monte_carlo._simulate_sample(point)
    values = dict(draw["values"])
    values["load_resistance"] = 1.0 / values.pop("load_conductance")
    built = experiment.with_controller(plant_parameters={**config.parameters.as_dict(), **values})
    reference = simulate(built, monte_carlo._FixedController(design.discrete_controller()))
    assert np.array_equal(stepped.data, reference.data)


def test_draws_are_seeded_and_inside_the_set():
    config = load_experiment("grid_forming_case_iv").controller
    first = monte_carlo.draw_samples(config, 50, seed=3)
    assert first == monte_carlo.draw_samples(config, 50, seed=3)
    assert first != monte_carlo.draw_samples(config, 50, seed=4)
    nominal = config.parameters
    for sample in first:
        assert all(-1.0 <= d <= 1.0 for d in sample["delta"])
        values = sample["values"]
        assert abs(values["inverter_inductance"] / nominal.inverter_inductance - 1) <= 0.2
        assert abs(values["grid_inductance"] / nominal.grid_inductance - 1) <= 0.5
        assert 0.0 <= values["load_conductance"] <= 0.2
        assert sample["delay_samples"] == 1
    with pytest.raises(ValueError, match="number of runs"):
        monte_carlo.draw_samples(config, -1, seed=0)


def test_a_set_of_only_open_circuits_draws_the_open_circuit():
    config = load_experiment("grid_forming_case_iv").controller.replace(
        operating_set=OperatingSet(load_conductance_max=0.0, delay_samples_max=2)
    )
    samples = monte_carlo.draw_samples(config, 20, seed=0)
    assert {s["values"]["load_conductance"] for s in samples} == {0.0}
    assert {s["delay_samples"] for s in samples} == {1, 2}


def test_statistics_of_a_hand_made_set():
    runs = [
        {"status": "ok", "settling_time": 0.010, "peak_error": 4.0, "thd": 0.01},
        {"status": "ok", "settling_time": 0.020, "peak_error": 6.0, "thd": 0.03},
        {"status": "ok", "settling_time": None, "peak_error": 8.0, "thd": 0.02},
        {"status": "tripped", "reason": "over-current: |i_inv| = 70 A > 60 A", "trip_time": 0.05},
        {"status": "tripped", "reason": "over-current: |i_inv| = 61 A > 60 A", "trip_time": 0.01},
        {"status": "diverged", "reason": "error RMS still growing", "trip_time": None},
    ]
    summary = monte_carlo.summarize(runs)
    assert summary["trips"] == 3 and summary["trip_rate"] == 0.5
    assert summary["trip_reasons"] == {"diverged": 1, "over-current": 2}
    assert summary["not_settled"] == 1
    assert summary["settling_time"]["count"] == 2
    assert summary["settling_time"]["median"] == pytest.approx(0.015)
    assert summary["peak_error"]["max"] == 8.0 and summary["peak_error"]["min"] == 4.0
    assert summary["thd"]["median"] == pytest.approx(0.02)
    # The worst first: the earliest trip, the later one, the diverged run, then by peak error.
    assert monte_carlo.severity_order(runs) == [4, 3, 5, 2, 1, 0]
    chosen = monte_carlo.choose_reruns({"runs": runs, "seed": 1}, 3)
    assert chosen[0] == 4 and len(set(chosen)) == 3
    assert chosen == monte_carlo.choose_reruns({"runs": runs, "seed": 1}, 3)


def test_same_seed_same_results_in_process(short_case_iv, tmp_path):
    path, experiment, design = short_case_iv
    first = monte_carlo.run_monte_carlo(
        path, experiment.controller, design.discrete, 3, seed=5, workers=0
    )
    again = monte_carlo.run_monte_carlo(
        path, experiment.controller, design.discrete, 3, seed=5, workers=0
    )
    assert first == again
    assert [r["index"] for r in first["runs"]] == [0, 1, 2]
    for run in first["runs"]:
        assert run["status"] in ("ok", "tripped", "diverged"), run
        if run["status"] == "ok":
            assert run["peak_error"] > 0 and math.isfinite(run["peak_error"])
    json.dumps(first, allow_nan=True)  # plain data
    figure = monte_carlo.figure(first, tmp_path / "mc.png")
    assert figure.stat().st_size > 0
    assert "Monte Carlo runs over the operating set" in monte_carlo.markdown_section(first, None)


def test_a_nominal_draw_runs_like_the_nominal_experiment(short_case_iv):
    """A run at delta = 0 is the experiment itself (20 ohm): the same samples, bit for bit."""
    from scenario_runner.closed_loop import simulate

    path, experiment, design = short_case_iv
    point = {
        "index": 0,
        "delta": [0.0, 0.0, 0.0, 0.0],
        "values": {},
        "delay_samples": 1,
        "experiment": str(path),
        "controller": monte_carlo.controller_point(design.discrete),
    }
    record = monte_carlo.run_sample(point)
    reference = simulate(experiment, design)
    error = reference.column("v_ref") - reference.column("v")
    assert record["status"] == "ok"
    assert record["peak_error"] == float(np.max(np.abs(error)))


@pytest.mark.processes
def test_dask_sweep_of_four_runs_equals_the_serial_one(short_case_iv):
    path, experiment, design = short_case_iv
    serial = monte_carlo.run_monte_carlo(
        path, experiment.controller, design.discrete, 4, seed=2, workers=0
    )
    cluster = monte_carlo.run_monte_carlo(
        path, experiment.controller, design.discrete, 4, seed=2, workers=2
    )
    assert cluster == serial


@pytest.mark.processes
@pytest.mark.ros
def test_a_rerun_through_the_ros_nodes_equals_the_in_process_run(short_case_iv, ros_env, tmp_path):
    path, experiment, design = short_case_iv
    result = monte_carlo.run_monte_carlo(
        path, experiment.controller, design.discrete, 3, seed=0, workers=0
    )
    (entry,) = monte_carlo.ros_reruns(
        path, result, design.discrete, 1, work_dir=tmp_path, env=ros_env
    )
    assert entry["index"] == monte_carlo.severity_order(result["runs"])[0]
    record = result["runs"][entry["index"]]
    tripped = record["status"] == "tripped"  # with the nominal controller, the worst run trips
    expected_code = EXIT_CODES[TRIPPED] if tripped else 0
    assert entry["ros_exit_code"] == expected_code, (
        tmp_path / f"run_{entry['index']}.log"
    ).read_text()
    end = round(record["trip_time"] / experiment.sample_time) if tripped else None
    assert entry["samples"] == (end if tripped else experiment.timeline.end_sample) + 1
    assert entry["equal"] is True and entry["max_abs_difference"] == 0.0
    assert entry["twin_status"].startswith("tripped") == tripped
    # Through ROS the controller is the nominal design, not one made at the drawn plant.
    metrics = json.loads((tmp_path / f"run_{entry['index']}" / "metrics.json").read_text())
    assert metrics["design"]["gamma"] == design.summary()["gamma"]
