"""The IEC 62040-3 reference non-linear load: sizing, waveform, sub-step convergence, options."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import scipy.optimize

from hinf_controller.design import design_controller
from inverter_plant.implementation import PlantImplementation
from inverter_plant.models import (
    LabelledSystem,
    PlantModel,
    grid_forming_plant,
    lcl_grid_following_plant,
)
from inverter_plant.parameters import LclParameters
from inverter_plant.rectifier_load import (
    RectifierLoad,
    RectifierLoadedPlant,
    RectifierLoadedSwitchedPlant,
    node_capacitance,
    rectifier_current,
)
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import ExperimentError, experiment_from_mapping, load_experiment
from scenario_runner.power_quality import run_thd

RATED_POWER = 810.0
RATED_VOLTAGE = 180.0 / math.sqrt(2.0)
PEAK = 180.0
FREQUENCY = 60.0


def stiff_source() -> PlantModel:
    """A node held at the control input through 1 mohm (a 1 us time constant on 1 mF)."""
    r, c = 1e-3, 1e-3
    system = LabelledSystem(
        [[-1 / (r * c)]],
        [[1 / (r * c), 0.0]],
        [[1.0]],
        [[0.0, 0.0]],
        ["v"],
        ["v_src", "unused"],
        ["v"],
    )
    return PlantModel("stiff_source", system, ("v_src",), ("unused",), ("v",))


def drive(load: RectifierLoad, cycles: int, sample_time: float = 10e-6):
    """The bridge on a stiff 180 V peak, 60 Hz sine; the last cycle's phase, current, v_dc."""
    plant = RectifierLoadedPlant(stiff_source(), sample_time, 0, load=load, node_capacitance=1e-3)
    omega = 2 * math.pi * FREQUENCY
    per_cycle = round(1 / (FREQUENCY * sample_time))
    n = cycles * per_cycle
    for k in range(n):
        plant.step([PEAK * math.sin(omega * (k + 0.5) * sample_time)], [0.0])
    phase = (omega * np.arange(n - per_cycle, n) * sample_time) % (2 * math.pi)
    current = np.array(plant.trace.current[-per_cycle:])
    return phase, current, np.array(plant.trace.dc_voltage), per_cycle


def half_conduction_angle(load: RectifierLoad) -> float:
    """Closed form with a ripple-free DC voltage ``Vp cos(theta)``: the DC current balance
    ``(2 Vp / (pi Rs)) (sin(theta) - theta cos(theta)) = Vp cos(theta) / R1``, i.e.
    ``tan(theta) - theta = pi Rs / (2 R1)``."""
    target = math.pi * load.series_resistance / (2 * load.load_resistance)
    return scipy.optimize.brentq(lambda x: math.tan(x) - x - target, 1e-9, 1.5)


# --- sizing and the circuit ------------------------------------------------------------------


def test_sizing_follows_the_standards_power_shares():
    load = RectifierLoad.iec62040(RATED_POWER, RATED_VOLTAGE, FREQUENCY)
    rectified = 1.22 * RATED_VOLTAGE
    assert load.initial_dc_voltage == pytest.approx(rectified)
    assert RATED_VOLTAGE**2 / load.series_resistance == pytest.approx(RATED_POWER / 0.04)
    assert rectified**2 / load.load_resistance == pytest.approx(0.66 * RATED_POWER)
    assert load.capacitance * FREQUENCY * load.load_resistance == pytest.approx(7.5)


def test_current_flows_only_beyond_the_dc_voltage_and_the_diode_drops():
    load = RectifierLoad(1.0, 50.0, 1e-3, diode_forward_voltage=0.7)
    assert rectifier_current(load, 160.0, 160.0) == 0.0
    assert rectifier_current(load, 171.4, 160.0) == pytest.approx(10.0)
    assert rectifier_current(load, -171.4, 160.0) == pytest.approx(-10.0)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"series_resistance": 0.0}, "series_resistance"),
        ({"load_resistance": -1.0}, "load_resistance"),
        ({"capacitance": math.nan}, "capacitance"),
        ({"diode_forward_voltage": -0.1}, "diode_forward_voltage"),
    ],
)
def test_invalid_circuit_values_are_refused(changes, match):
    values = {"series_resistance": 1.0, "load_resistance": 50.0, "capacitance": 1e-3, **changes}
    with pytest.raises(ValueError, match=match):
        RectifierLoad(**values)


# --- the textbook waveform on a stiff source --------------------------------------------------


def test_current_pulses_are_symmetric_about_the_peaks_with_the_closed_form_angle():
    sized = RectifierLoad.iec62040(RATED_POWER, RATED_VOLTAGE, FREQUENCY)
    theta = half_conduction_angle(sized)
    # A DC capacitor 1000 times larger: the ripple-free DC voltage the closed form assumes,
    # started at its operating point Vp cos(theta).
    load = RectifierLoad(
        sized.series_resistance,
        sized.load_resistance,
        1000 * sized.capacitance,
        initial_dc_voltage=PEAK * math.cos(theta),
    )
    phase, current, dc_voltage, per_cycle = drive(load, cycles=3)
    positive, negative = current > 0, current < 0
    for mask, peak in ((positive, math.pi / 2), (negative, 3 * math.pi / 2)):
        angles = phase[mask]
        assert angles.min() > peak - theta - 0.02 and angles.max() < peak + theta + 0.02
        assert (angles.max() - angles.min()) / 2 == pytest.approx(theta, abs=math.radians(0.5))
        centroid = np.sum(angles * np.abs(current[mask])) / np.sum(np.abs(current[mask]))
        assert centroid == pytest.approx(peak, abs=math.radians(0.5))
    # Half-wave symmetry: the negative pulse mirrors the positive one.
    half = per_cycle // 2
    assert np.max(np.abs(current[:half] + current[half : 2 * half])) < 0.02 * current.max()
    # The DC current balance holds: v_dc stays at Vp cos(theta).
    assert dc_voltage[-1] == pytest.approx(PEAK * math.cos(theta), rel=1e-4)


def test_dc_ripple_of_the_sized_load_is_near_the_design_five_percent():
    load = RectifierLoad.iec62040(RATED_POWER, RATED_VOLTAGE, FREQUENCY)
    _, current, dc_voltage, per_cycle = drive(load, cycles=45, sample_time=20e-6)
    last = dc_voltage[-per_cycle:]
    ripple = (last.max() - last.min()) / last.mean()
    assert 0.04 < ripple < 0.06, ripple
    assert np.count_nonzero(current) < 0.4 * per_cycle  # pulses, not a sine


# --- in the plant, averaged and switched -------------------------------------------------------


@pytest.fixture(scope="module")
def short_run():
    """The shipped experiment, cut to 0.2 s (150 V, 180 V at 0.1 s), and its design."""
    experiment = load_experiment("grid_forming_rectifier_load")
    source = copy.deepcopy(experiment.source)
    source["timeline"]["end_time"] = 0.2
    short = experiment_from_mapping(source, "short")
    return short, design_controller(short.controller)


def test_sub_steps_converge_in_the_averaged_plant(short_run):
    experiment, design = short_run
    figures = {}
    for substeps in (8, 16, 32):
        variant = experiment.with_implementation(rectifier_substeps=substeps)
        recording = simulate(variant, design)
        assert recording.trip_reason is None
        figures[substeps] = run_thd(recording, variant, "v").thd
    assert abs(figures[16] - figures[32]) < 1e-4
    assert abs(figures[8] - figures[16]) < 1e-4
    assert figures[16] > 0.03  # the load distorts: a THD the linear load does not give


def test_switched_plant_carries_the_load_like_the_averaged_one(short_run):
    experiment, design = short_run
    averaged = simulate(experiment, design)
    variant = experiment.with_implementation(implementation="switched", record_waveform=True)
    switched = simulate(variant, design)
    assert isinstance(switched.plant, RectifierLoadedSwitchedPlant)
    assert switched.trip_reason is None and averaged.trip_reason is None
    thd_averaged = run_thd(averaged, experiment, "v").thd
    thd_switched = run_thd(switched, variant, "v").thd
    assert thd_switched == pytest.approx(thd_averaged, abs=0.01)
    assert switched.plant.rectifier_dc_voltage == pytest.approx(
        averaged.plant.rectifier_dc_voltage, rel=0.01
    )


def test_node_capacitance_is_read_from_the_model():
    params = LclParameters(capacitance=15e-6)
    assert node_capacitance(grid_forming_plant(params)) == pytest.approx(15e-6)


# --- the plant option -----------------------------------------------------------------------


def test_option_builds_the_loaded_plant_and_refuses_bad_settings():
    settings = {
        "nonlinear_load": "iec62040_rectifier",
        "rectifier_rated_power": RATED_POWER,
        "rectifier_rated_voltage_rms": RATED_VOLTAGE,
    }
    params = LclParameters()
    plant = PlantImplementation(**settings).build(
        grid_forming_plant(params), params.sample_time, params.dc_link_voltage
    )
    assert isinstance(plant, RectifierLoadedPlant)
    with pytest.raises(ValueError, match="nonlinear_load must be one of"):
        PlantImplementation(nonlinear_load="diode")
    with pytest.raises(ValueError, match="rectifier_rated_power"):
        PlantImplementation(nonlinear_load="iec62040_rectifier", rectifier_rated_voltage_rms=1.0)
    with pytest.raises(ValueError, match="rectifier_substeps"):
        PlantImplementation(**settings, rectifier_substeps=0)
    with pytest.raises(ValueError, match="needs the grid_forming plant"):
        PlantImplementation(**settings).build(
            lcl_grid_following_plant(params), params.sample_time, params.dc_link_voltage
        )


def test_experiment_file_refuses_a_bad_load_in_one_line():
    source = copy.deepcopy(load_experiment("grid_forming_rectifier_load").source)
    source["plant"]["rectifier_rated_power"] = -5.0
    with pytest.raises(ExperimentError, match=r"^bad\.yaml: plant: rectifier_rated_power"):
        experiment_from_mapping(source, "bad.yaml")


# --- the limits ---------------------------------------------------------------------------------


def test_limits_are_the_iec_61000_2_2_levels_and_the_8_percent_thd():
    from scenario_runner.power_quality import (
        THD_LIMIT,
        DistortionFigures,
        harmonic_compliance,
        harmonic_voltage_limit,
    )

    assert THD_LIMIT == 0.08
    levels = {2: 2.0, 3: 5.0, 4: 1.0, 5: 6.0, 7: 5.0, 9: 1.5, 11: 3.5, 13: 3.0, 15: 0.4, 17: 2.0}
    for order, percent in levels.items():
        assert harmonic_voltage_limit(order) == pytest.approx(percent / 100)
    assert harmonic_voltage_limit(27) == pytest.approx(0.002)  # odd multiple of 3 above 21
    with pytest.raises(ValueError, match="2 to 50"):
        harmonic_voltage_limit(51)
    ratios = [0.0] * 51
    ratios[1], ratios[5], ratios[9] = 1.0, 0.059, 0.016  # 5th within, 9th above 1.5 %
    figures = DistortionFigures("v", "averaged", 0.061, None, 180.0, tuple(ratios))
    compliance = harmonic_compliance(figures)
    assert compliance["thd_within"] and compliance["violations"] == [9]
    assert not compliance["within"]


def test_a_run_report_shows_the_output_voltage_against_the_limits(short_run, tmp_path):
    from scenario_runner.outcome import FINISHED, RunOutcome
    from scenario_runner.report import write_report

    experiment, design = short_run
    recording = simulate(experiment, design)
    write_report(tmp_path, experiment, recording, RunOutcome(FINISHED, design=design.summary()))
    page = (tmp_path / "report.md").read_text()
    for model in ("averaged", "switched"):
        assert f"Output voltage `v` ({model} model) against IEC 62040-3 / IEC 61000-2-2" in page
    assert "| level (%) | 2.00 | 5.00 | 1.00 | 6.00 |" in page
