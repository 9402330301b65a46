"""THD of runs on the averaged and the switched inverter, and the LCL weight variants."""

import copy

import pytest
import yaml

from hinf_controller.design import design_controller
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import experiment_from_mapping, resolve_experiment_path
from scenario_runner.power_quality import LCL_VARIANTS, run_thd, variant_row


def short_lcl(end_time=0.1):
    """The ideal-sampling LCL run, cut to its first segment (5 A peak at 60 Hz)."""
    content = yaml.safe_load(
        resolve_experiment_path("lcl_grid_following_ideal_sampling").read_text()
    )
    content = copy.deepcopy(content)
    content["timeline"]["end_time"] = end_time
    content["timeline"]["events"] = content["timeline"]["events"][:1]
    return experiment_from_mapping(content, "short_lcl")


@pytest.fixture(scope="module")
def lcl_design():
    experiment = short_lcl()
    return experiment, design_controller(experiment.controller)


def test_switched_ripple_shows_in_the_switching_bands_not_in_the_averaged_run(lcl_design):
    experiment, design = lcl_design
    averaged = simulate(experiment, design)
    switched_experiment = experiment.with_implementation(
        implementation="switched", record_waveform=True
    )
    switched = simulate(switched_experiment, design)
    assert averaged.trip_reason is None and switched.trip_reason is None
    a = run_thd(averaged, experiment, "i_g")
    s = run_thd(switched, switched_experiment, "i_g")
    assert a.implementation == "averaged" and s.implementation == "switched"
    assert a.thd_switching is None
    # The fundamental is the tracked 5 A peak in both; the ripple only exists when switched.
    assert a.fundamental == pytest.approx(5.0, rel=0.01)
    assert s.fundamental == pytest.approx(5.0, rel=0.01)
    assert a.thd < 1e-4  # what is left of the start-up transient
    assert s.thd_switching > 1e-4


def test_a_paper_formulation_run_has_its_averaged_thd_and_says_why_no_switched_one(tmp_path):
    """The switched model needs the physical formulation: the classical ICOV experiment (paper
    formulation) gets the THD of its own averaged run, and a note instead of the switched
    repeat (which raised before, and left the report with no THD at all)."""
    from scenario_runner.experiment import load_experiment
    from scenario_runner.outcome import FINISHED, RunOutcome
    from scenario_runner.power_quality import switched_model_reason, thd_if_applicable
    from scenario_runner.report import prepare_report

    experiment = load_experiment("grid_forming_classical_icov")
    assert experiment.controller.formulation == "paper"
    reason = switched_model_reason(experiment)
    assert "physical formulation" in reason
    assert switched_model_reason(load_experiment("grid_forming_case_iv")) == ""
    prepared = prepare_report(experiment, tmp_path)  # no repeat to prepare: averaged is its own
    assert prepared.thd_ahead == {} and prepared.figures
    recording = simulate(experiment, design_controller(experiment.controller))
    thd, why = thd_if_applicable(
        experiment, recording, RunOutcome(FINISHED, ""), None, prepared.thd_ahead
    )
    assert why == ""
    assert thd["switched"] is None and thd["sources"]["switched"] == "not run"
    assert reason in thd["notes"] and thd["switched_saturated_samples"] is None
    assert thd["averaged"]["v"]["fundamental"] == pytest.approx(180.0, rel=0.01)


def test_thd_refuses_dc_runs():
    from scenario_runner.experiment import load_experiment

    experiment = load_experiment("dc_l_filter_pi")
    with pytest.raises(ValueError, match="AC"):
        run_thd(None, experiment, "i")


def test_removing_the_high_frequency_penalty_of_wu_is_reported_unstable_once_sampled():
    row = variant_row(
        short_lcl(0.05),
        "no Wu high-frequency penalty",
        LCL_VARIANTS["no Wu high-frequency penalty"],
        "averaged",
    )
    assert row["discrete_stable"] is False
    assert row["gamma"] is not None
