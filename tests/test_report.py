"""Report folders (report.md, figures, THD) and the DC controller comparison."""

import copy
import json
import os
from dataclasses import replace

import numpy as np
import pytest
import yaml

from hinf_controller.design import design_controller
from scenario_runner import figures, run_figures
from scenario_runner.closed_loop import Recording, simulate
from scenario_runner.comparison import compare_dc
from scenario_runner.experiment import experiment_from_mapping, resolve_experiment_path
from scenario_runner.outcome import FINISHED, TRIPPED, RunOutcome
from scenario_runner.report import write_report

PNG = b"\x89PNG\r\n\x1a\n"


def shipped(name):
    return copy.deepcopy(yaml.safe_load(resolve_experiment_path(name).read_text()))


def short_grid_forming():
    content = shipped("grid_forming_case_iv")
    events = content["timeline"]["events"]
    content["timeline"]["end_time"] = 0.1
    content["timeline"]["events"] = [
        events[0],
        {**events[1], "time": 0.03},
        {**events[2], "time": 0.06},
    ]
    return experiment_from_mapping(content, "short_grid_forming")


def short_dc(name):
    content = shipped(name)
    content["timeline"]["end_time"] = 0.3
    events = content["timeline"]["events"]
    content["timeline"]["events"] = [
        events[0],
        {**events[1], "time": 0.1},
        {**events[2], "time": 0.2},
    ]
    return content


def strict_json(path):
    def refuse(name):
        raise ValueError(f"non-strict JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.fixture(scope="module")
def grid_forming_run():
    experiment = short_grid_forming()
    design = design_controller(experiment.controller)
    return experiment, design, simulate(experiment, design)


@pytest.fixture(scope="module")
def finished_report(grid_forming_run, tmp_path_factory):
    experiment, design, recording = grid_forming_run
    folder = tmp_path_factory.mktemp("finished")
    write_report(folder, experiment, recording, RunOutcome(FINISHED, design=design.summary()))
    return folder


def test_report_page_embeds_every_figure_and_the_design(finished_report, grid_forming_run):
    _, design, _ = grid_forming_run
    page = (finished_report / "report.md").read_text()
    pngs = sorted((finished_report / "figures").glob("*.png"))
    names = {p.name for p in pngs}
    assert {"time_response.png", "weights.png", "specification.png", "controller.png"} <= names
    assert "loops.png" in names  # grid-forming: the ICOV analysis applies
    for path in pngs:
        assert path.read_bytes()[:8] == PNG
        assert f"](figures/{path.name})" in page
    assert "**Finished**" in page
    summary = design.summary()
    assert f"{summary['gamma']:.6g}" in page and f"{summary['gamma_sb10ad']:.6g}" in page
    assert f"{summary['omega_i']:.4g}" in page and f"{summary['omega_v']:.4g}" in page
    assert "`0.01*(s/100+1)/(s/1e6+1)`" in page  # the weights text
    assert "load_resistance" in page and "computation delay" in page
    assert (finished_report / "summary.md").read_text().startswith("# Run report")


def test_metrics_json_is_strict_and_holds_averaged_and_switched_thd(finished_report):
    metrics = strict_json(finished_report / "metrics.json")
    thd = metrics["thd"]
    assert thd["signals"] == ["v", "i"]
    for signal in thd["signals"]:
        averaged, switched = thd["averaged"][signal], thd["switched"][signal]
        assert averaged["thd_switching"] is None or averaged["thd_switching"] < 1e-6
        assert switched["thd_switching"] > (averaged["thd_switching"] or 0.0)
        assert switched["fundamental"] == pytest.approx(averaged["fundamental"], rel=0.01)
    assert thd["sources"]["switched"] == "in-process simulation"
    assert thd["switched_saturated_samples"] == 0
    page = (finished_report / "report.md").read_text()
    assert "## Harmonic distortion" in page and "| v | " in page and "| i | " in page
    # Rise times: reference steps have one, the disturbance step none.
    rises = [s["rise_time"] for s in metrics["segments"]]
    assert rises[0] > 0 and rises[1] > 0 and rises[2] is None
    assert metrics["segments"][0]["rise_cycles"] == pytest.approx(60 * rises[0])


def test_tripped_run_is_reported_tripped_without_thd(grid_forming_run, tmp_path):
    experiment, design, recording = grid_forming_run
    cut = Recording(recording.names, recording.data[:500], "over-current: |i| > 60 A")
    outcome = RunOutcome(TRIPPED, reason="over-current: |i| > 60 A", design=design.summary())
    outcome.retransmissions = {
        "plant_resent_measurements": 2,
        "plant_repeated_controls": 1,
        "controller_repeated_answers": 1,
    }
    write_report(tmp_path, experiment, cut, outcome)
    page = (tmp_path / "report.md").read_text()
    metrics = strict_json(tmp_path / "metrics.json")
    assert "**Tripped**: over-current" in page
    assert metrics["retransmissions"] == outcome.retransmissions
    for text in (page, (tmp_path / "summary.md").read_text()):
        assert (
            "retransmissions: the plant sent 2 measurement(s) again (their control "
            "was late), the controller answered 1 of them again, the plant ignored 1 second "
            "answer(s)"
        ) in text
    assert metrics["thd"] is None and "| v | " not in page
    assert any("no THD" in note for note in metrics["report_notes"])
    assert (tmp_path / "figures" / "time_response.png").read_bytes()[:8] == PNG


def test_failed_design_still_writes_the_report(grid_forming_run, tmp_path):
    experiment, _, recording = grid_forming_run
    impossible = replace(
        experiment, controller=experiment.controller.replace(synthesis_timeout=1e-3)
    )
    write_report(tmp_path, impossible, recording, RunOutcome(FINISHED))
    metrics = strict_json(tmp_path / "metrics.json")
    assert metrics["figures"] == ["figures/time_response.png"]
    assert any("no design figures" in note for note in metrics["report_notes"])
    assert "no design figures" in (tmp_path / "report.md").read_text()


def legend_texts(axis):
    return [text.get_text() for text in axis.get_legend().get_texts()]


def test_figures_are_labelled_from_the_data(grid_forming_run, tmp_path):
    experiment, design, recording = grid_forming_run
    figure = run_figures.plot_time_response(recording, experiment, tmp_path / "t.png")
    tracking = figure.axes[0]
    assert tracking.get_title() == f"{experiment.name}: tracking"
    labels = [line.get_label() for line in tracking.get_lines()]
    assert "v_ref (reference)" in labels and "v (measured)" in labels
    (measured,) = [line for line in tracking.get_lines() if line.get_label() == "v (measured)"]
    np.testing.assert_array_equal(measured.get_ydata(), recording.column("v"))
    assert figure.axes[3].get_xlabel() == "time (s)"

    figure = figures.plot_loops(design, tmp_path / "l.png")
    texts = legend_texts(figure.axes[1])
    assert f"omega_i = {design.icov.omega_i:.4g} rad/s" in texts
    assert f"omega_v = {design.icov.omega_v:.4g} rad/s" in texts
    assert f"{design.icov.ratio:.3g}" in figure.axes[0].get_title()

    figure = figures.plot_weights(design.synthesis.generalized_plant.weights, tmp_path / "w.png")
    assert figure.axes[0].get_title() == "weighting functions"
    assert len(figure.axes[0].get_lines()) == 3


def test_dc_comparison_tables_match_the_recordings(tmp_path):
    sources = {
        "PI": short_dc("dc_l_filter_pi"),
        "first": short_dc("dc_l_filter_hinf_first_order"),
        "second": short_dc("dc_l_filter_hinf_second_order"),
    }
    result = compare_dc(sources, tmp_path)
    for path in result.files:
        assert path.is_file()
    for path in result.files[:3]:
        assert path.read_bytes()[:8] == PNG
    page = (tmp_path / "comparison.md").read_text()
    for label, rows in result.rows.items():
        recording = result.recordings[label]
        assert recording.trip_reason is None
        t = recording.time
        error = recording.column("i_ref") - recording.column("i")
        assert [r["start"] for r in rows] == pytest.approx([0.0, 0.1, 0.2])
        assert f"## {label} " in page
        for index, row in enumerate(rows):
            stop = rows[index + 1]["start"] if index + 1 < len(rows) else 0.3
            mask = (t >= row["start"]) & ((t < stop) if index + 1 < len(rows) else (t <= stop))
            segment = error[mask]
            assert row["peak_error"] == pytest.approx(np.max(np.abs(segment)))
            tail = max(1, segment.size // 10)
            assert row["steady_state_error"] == pytest.approx(np.mean(segment[-tail:]))
            assert f"| {row['steady_state_error']:.4g} |" in page
            assert f"| {row['peak_error']:.4g} |" in page
        assert rows[0]["rise_time"] > 0 and rows[2]["rise_time"] is None
    # The comparison figure: the reference and one line per controller.
    figure = run_figures.plot_comparison(
        result.recordings, next(iter(result.experiments.values())), tmp_path / "again.png"
    )
    labels = [line.get_label() for line in figure.axes[0].get_lines()]
    labels = [label for label in labels if not label.startswith("_")]  # step markers
    assert labels == ["i_ref (reference)", "PI", "first", "second"]


@pytest.fixture(scope="module")
def discrete_design():
    from hinf_controller.design import design_controller

    return design_controller(experiment_from_mapping(shipped("grid_forming_robust")).controller)


def test_discrete_design_figures_are_drawn_on_its_sampled_loop(discrete_design, tmp_path):
    design = discrete_design
    assert design.continuous is None
    written = figures.design_figures(design, tmp_path)
    assert [p.name for p in written] == ["weights.png", "specification.png", "controller.png"]
    for path in written:
        assert path.read_bytes()[:8] == PNG
    nyquist = np.pi / design.discrete.dt
    # The achieved maps of the sampled loop respect the synthesis's bound below Nyquist:
    # ||Ws S||, ||Wu KS|| and ||Wdel T_i|| are each at most the closed loop's norm <= gamma.
    figure = figures.plot_specification(design, tmp_path / "s.png")
    assert len(figure.axes) == 4 and "Nyquist" in figure.axes[0].get_title()
    for axis in figure.axes:
        achieved, bound = axis.get_lines()[:2]
        assert achieved.get_xdata().max() < nyquist
        assert np.all(achieved.get_ydata() <= bound.get_ydata() + 0.05)  # dB
    assert legend_texts(figure.axes[3]) == ["|T_i| achieved", "gamma/|Wdel|"]
    figure = figures.plot_controller_channels(design, tmp_path / "c.png")
    assert "sampled at 2e+04 Hz" in figure.axes[0].get_title()
    assert [line.get_label() for line in figure.axes[0].get_lines()] == [
        "K1 (v_err)",
        "K2 (i)",
        "K3 (i_inv)",
        "-K3",
    ]


def test_share_design_keeps_the_design_the_controller_node_then_reads(
    grid_forming_run, tmp_path, monkeypatch
):
    """The report's child designs the controller once and keeps its record in the design cache:
    the controller node's lookup reads that record (the same matrices as its own synthesis
    would make) and says who made it; a second share finds it there; no cache folder or a
    failed design stores nothing."""
    from hinf_controller import design_cache
    from inverter_plant.result_cache import CACHE_ENV
    from scenario_runner.report import share_design

    experiment, design, _ = grid_forming_run
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    assert design_cache.lookup(experiment.controller) == (None, None)
    assert share_design(experiment) == (
        "the report's child designed the controller and kept it in the design cache"
    )
    record, _ = design_cache.cached_design(experiment.controller)
    assert record.source == "cache"
    assert f"made by the scenario_runner node's report child (pid {os.getpid()}) at " in (
        record.cache_note
    )
    own = design_cache.record_of(design)
    for name in "ABCD":
        np.testing.assert_array_equal(record.discrete[name], own.discrete[name])
    assert record.summary["gamma"] == own.summary["gamma"]
    assert share_design(experiment) == "the controller's design was in the design cache already"

    failing = replace(experiment, controller=experiment.controller.replace(noise_weight=0.0))
    shared = share_design(failing)
    assert shared.startswith("the report's child could not design the controller (")
    assert "D21" in shared
    assert design_cache.lookup(failing.controller) == (None, None)
    monkeypatch.setenv(CACHE_ENV, "none")
    assert share_design(experiment).startswith("no design cache")
