"""The robustness figures of a run report (issue 13 item 6): a real run's report carries the
margin bracket, the worst case, the disk margins and the verdict; the page and summary helpers
on hand-made results."""

from __future__ import annotations

import json
import math
import pickle
import time

import pytest

from hinf_controller.design import design_controller
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import load_experiment
from scenario_runner.outcome import FINISHED, RunOutcome
from scenario_runner.report import write_report
from scenario_runner.report_robustness import (
    REPORT_SAMPLES,
    RobustnessJob,
    robustness_for_report,
    robustness_markdown,
    with_robustness,
)


def hand_made(lower=0.17, upper=0.34, verdict="no") -> dict:
    return {
        "margin_lower": lower,
        "margin_upper": upper,
        "margin_upper_searched_to": 0.34,
        "verdict": verdict,
        "worst_case": {
            "spectral_radius": 1.000002,
            "scale": 0.336,
            "delay_samples": 1,
            "values": {"inverter_inductance": 0.0014, "capacitance": 1.87e-5},
        },
        "worst_frequency": 7958.0,
        "disk_margins": {
            "disk_margin": 0.353,
            "gain_margin_db": 3.1,
            "phase_margin_deg": 20.0,
            "frequency": 8193.0,
        },
        "monte_carlo": {
            "n_samples": 100,
            "seed": 0,
            "unstable_fraction": 0.2,
            "max_spectral_radius": 1.046,
        },
        "performance": {
            "tracking": {"nominal": 3.0, "worst": 5.0},
            "disturbance": {"nominal": 1.0, "worst": 2.0},
        },
        "operating_set": {"load_conductance_max": 0.2},
        "settings": {
            "monte_carlo_samples": 100,
            "seed": 0,
            "mu_grid": 40,
            "performance_samples": 24,
        },
        "design_gamma": 3.379,
    }


def test_section_shows_the_bracket_worst_case_disk_margin_and_verdict():
    text = robustness_markdown(hand_made())
    assert "Robustly stable over the set: **no**" in text
    assert "| margin lower bound (1 / real-mu upper bound) | 0.17 |" in text
    assert "| margin upper bound (destabilizing point found) | 0.34 |" in text
    assert "7958 rad/s" in text and "inverter_inductance 0.0014" in text
    assert "0.353 (gain 3.1 dB, phase 20 deg) at 8193 rad/s" in text
    assert "100 Monte Carlo points (seed 0)" in text
    none_found = robustness_markdown(hand_made(0.25, None, "undecided"))
    assert "none found up to 0.34" in none_found and "**undecided**" in none_found
    assert "Not analysed: boom" in robustness_markdown({"error": "boom"})
    assert "crossed" not in text
    crossed = robustness_markdown({**hand_made(0.4802, 0.4774), "model_difference": 0.0239})
    assert "Note: the bracket is crossed: the lower bound 0.4802 is 0.59 % above" in crossed
    assert "on that plant the margin is at most 0.4774." in crossed


def test_section_goes_before_the_distortion_and_the_summary_gets_a_line():
    page = "# run\n\n## Design\n\nx\n\n## Harmonic distortion\n\ny\n"
    out = with_robustness(page, hand_made())
    assert out.index("## Design") < out.index("## Robustness") < out.index("## Harmonic")
    summary = with_robustness("# Run report\n\n- status\n", hand_made(), summary=True)
    assert summary.endswith("(margin [0.17, 0.34], 20.0 % of 100 Monte Carlo points unstable)\n")
    assert with_robustness(page, None) == page


def test_a_gamma_mismatch_is_noted():
    experiment = load_experiment("grid_forming_case_iv")
    assert "note" not in robustness_for_report(experiment, hand_made(), 3.379)
    assert "controller node's 3.5" in robustness_for_report(experiment, hand_made(), 3.5)["note"]


@pytest.fixture(scope="module")
def case_iv_report(tmp_path_factory):
    experiment = load_experiment("grid_forming_case_iv")
    job = RobustnessJob(experiment)  # started before the run, as the scenario node does
    design = design_controller(experiment.controller)
    recording = simulate(experiment, design)
    folder = tmp_path_factory.mktemp("report")
    outcome = RunOutcome(FINISHED, design=design.summary())
    write_report(folder, experiment, recording, outcome, robustness=job)
    return folder


def test_a_run_report_has_the_robustness_figures(case_iv_report):
    metrics = json.loads((case_iv_report / "metrics.json").read_text())
    robustness = metrics["robustness"]
    assert "error" not in robustness, robustness
    # Case IV over the default set: unstable inside it (the analysis's measured bracket).
    assert robustness["verdict"] == "no"
    assert 0 < robustness["margin_lower"] < robustness["margin_upper"] < 1
    assert robustness["worst_case"]["spectral_radius"] >= 1.0
    assert math.isfinite(robustness["worst_frequency"])
    assert 0 < robustness["disk_margins"]["disk_margin"] < 2
    assert robustness["monte_carlo"]["n_samples"] == REPORT_SAMPLES
    assert robustness["design_gamma"] == pytest.approx(metrics["design"]["gamma"], rel=1e-9)
    assert "note" not in robustness
    page = (case_iv_report / "report.md").read_text()
    assert "## Robustness over the operating set" in page
    assert f"{robustness['margin_lower']:.4g}" in page
    summary = (case_iv_report / "summary.md").read_text()
    assert "robustly stable over the operating set: **no**" in summary


def test_the_pi_law_gets_the_stability_figures_without_weighted_norms():
    from scenario_runner.report_robustness import report_robustness

    result = report_robustness(load_experiment("dc_l_filter_pi").controller.as_dict())
    assert result["verdict"] == "yes"  # the L filter's PI: certified to about 4 times the set
    assert 1.0 <= result["margin_lower"] <= result["margin_upper"]
    assert result["performance"] is None
    assert "not applicable: the law's weights do not apply" in robustness_markdown(result)


def test_a_second_analysis_of_the_same_design_is_read_from_the_cache(tmp_path, monkeypatch):
    from scenario_runner.report_cache import CACHE_ENV, cache_dir
    from scenario_runner.report_robustness import analysis_key, report_robustness

    controller = load_experiment("dc_l_filter_pi").controller.as_dict()
    first = report_robustness(controller, str(tmp_path))
    (stored,) = tmp_path.glob("*.pickle")
    again = report_robustness(controller, str(tmp_path))
    assert "cached" not in first and again["cached"]["key"] == stored.stem
    same = {k: v for k, v in again.items() if k not in ("cached", "seconds")}
    assert same == {k: v for k, v in first.items() if k != "seconds"}
    assert again["seconds"]["analysis"] == first["seconds"]["analysis"]  # the time it had taken
    assert "read from the cache" in robustness_markdown({**hand_made(), "cached": again["cached"]})
    # Another controller is another key; without a cache folder nothing is kept.
    design = design_controller(load_experiment("dc_l_filter_pi").controller)
    other = design_controller(load_experiment("dc_l_filter_hinf_first_order").controller)
    assert analysis_key(controller, design.discrete) == stored.stem
    assert analysis_key(controller, other.discrete) != stored.stem
    monkeypatch.setenv(CACHE_ENV, "none")
    assert cache_dir() is None
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "elsewhere"))
    assert cache_dir() == tmp_path / "elsewhere"


def test_a_second_preparation_of_the_same_experiment_is_read_from_the_cache(tmp_path):
    from scenario_runner.report import prepare_report, prepared_key

    experiment = load_experiment("dc_l_filter_hinf_first_order")
    cache = tmp_path / "cache"
    first = prepare_report(experiment, tmp_path / "first", str(cache))
    assert first.figures and (cache / f"{prepared_key(experiment)}.pickle").is_file()
    again = prepare_report(experiment, tmp_path / "again", str(cache))
    assert again.figures == first.figures
    for name in first.figures:  # the same files, written into the new report's folder
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / "first" / name).read_bytes()
    assert again.design_summary == first.design_summary and first.design_summary["gamma"] > 0
    # What the scenario node receives holds no python-control system (it would load it).
    sent = pickle.dumps(first)
    assert b"control.statesp" not in sent and b"_rebuild_statespace" not in sent
    assert any("read from the reports' cache" in note for note in again.notes)
    assert not any("cache" in note for note in first.notes)
    other = experiment.with_controller(
        synthesis_timeout=experiment.controller.synthesis_timeout + 1
    )
    assert prepared_key(other) != prepared_key(experiment)


def test_a_preparation_that_fails_in_its_child_leaves_the_reason_for_the_report(
    tmp_path, monkeypatch
):
    """The scenario's report child runs out of time: no preparation (the report makes its
    figures itself), and the reason is kept for the report (it was dropped before)."""
    from scenario_runner.scenario_node import _ReportAhead

    monkeypatch.setenv("INVERTER_REPORT_CACHE", "none")
    experiment = load_experiment("dc_l_filter_pi")
    ahead = _ReportAhead(experiment, str(tmp_path), timeout=0.01, numerics=False)
    try:
        assert ahead.result() is None
        assert ahead.failures() == ["the report's child did not finish within 0.01 s"]
        # Its call then fails on its own time limit, and says so too.
        for _ in range(300):
            if len(ahead.failures()) > 1:
                break
            time.sleep(0.1)
        assert "prepare_report failed in its child process" in ahead.failures()[1]
    finally:
        ahead.close()
