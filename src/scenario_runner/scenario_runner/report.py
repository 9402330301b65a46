"""The report folder of a run: samples, metrics and a short human-readable summary.

:func:`write_report` writes

- ``samples.csv``: every recorded state row (:meth:`Recording.to_csv`, full float64 precision);
- ``metrics.json``: the segment metrics of the experiment's reference and output, the design
  summary, the outcome (finished, tripped or failed, with the reason), the sample anomalies
  both nodes reported, and the wall times;
- ``summary.md``: the same in a few lines;
- ``figures/``: the time response of the run and the figures of its design (re-made in a
  child process: the synthesis is deterministic, so it is the design the controller node made;
  the scenario node has it made, with its figures and the THD repeats, while the run goes:
  :func:`prepare_report`);
- ``report.md``: the page an engineer reads: outcome, parameters, segment metrics (with the rise
  time), design figures, the THD of AC runs on the averaged and the switched model side by side
  (the other implementation is simulated in process), and the figures embedded.

The segment metrics with their rise times come from :mod:`scenario_runner.metrics`, the THD
comparison from :mod:`scenario_runner.power_quality`, the pages from
:mod:`scenario_runner.report_markdown`.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inverter_plant.serialization import json_safe
from scenario_runner import report_cache
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import Experiment
from scenario_runner.metrics import run_segments
from scenario_runner.outcome import ANOMALOUS, FAILED, TRIPPED, RunOutcome
from scenario_runner.report_markdown import report_page, summary_text
from scenario_runner.report_robustness import (
    RobustnessJob,
    robustness_for_report,
    with_robustness,
)


def remake_design(experiment: Experiment, outcome: RunOutcome | None, notes: list[str]):
    """The run's design re-made here for the figures (in a guarded child), or None (`notes`
    says why)."""
    from hinf_controller.design import DesignError, design_controller_guarded

    if outcome is not None and outcome.status == FAILED and outcome.design is None:
        notes.append("no design figures: the run failed before a controller was designed")
        return None
    try:
        design = design_controller_guarded(experiment.controller)
    except DesignError as exc:
        notes.append(f"no design figures: re-making the design in process failed: {exc}")
        return None
    if outcome is not None:
        _check_remade(design.summary(), outcome, notes)
    return design


def _check_remade(summary: dict, outcome: RunOutcome, notes: list[str]) -> None:
    """A note when the re-made design's gamma (its `summary`'s) is not the controller node's."""
    gamma = (outcome.design or {}).get("gamma")
    remade = summary.get("gamma")
    if gamma is not None and remade is not None and not math.isclose(gamma, remade, rel_tol=1e-9):
        notes.append(
            f"the design re-made for the figures has gamma {remade:.6g}, the controller node's "
            f"{gamma:.6g}: the figures may not show the controller that ran"
        )


@dataclass
class PreparedReport:
    """What a report needs that does not depend on the run's samples, made while the run goes
    (:func:`prepare_report`, in the scenario node's guarded child).

    Attributes
    ----------
    design_summary : dict or None
        The summary of the design re-made for the figures (None: `notes` says why); the
        design itself stays in the child, so that the scenario node receives this without
        loading python-control (about 1.4 s of CPU after the run).
    figures : list of str
        Figure files written in the report folder (relative to it): the design's, and the
        time response once drawn (:func:`draw_time_response`).
    thd_ahead : dict
        Implementation to its :func:`scenario_runner.power_quality.simulated_thd`, for those
        a ROS recording does not give.
    notes : list of str
    wall_time : dict
        Seconds the preparation spent on ``design``, ``design_figures`` and ``thd_ahead``.
    """

    design_summary: dict | None = None
    figures: list = field(default_factory=list)
    thd_ahead: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    wall_time: dict = field(default_factory=dict)


def prepare_report(
    experiment: Experiment, directory: str | Path, cache: str | None = None
) -> PreparedReport:
    """The design, its figures and the THD repeats of a report, before the run's samples.

    The design is made here (call this in a child process: :mod:`hinf_controller.guard`); the
    figures are written in ``directory/figures``. The THD repeats are the implementations a
    recording of the ROS nodes does not hold a waveform of (all but an averaged run's own),
    when the experiment is AC and short enough (``THD_MAX_SIMULATED_S``).

    With a `cache` folder (:mod:`scenario_runner.report_cache`) all of it is read from there
    when an earlier report of the same experiment made it (:func:`cached_preparation`), and
    kept there otherwise.
    """
    folder = Path(directory)
    prepared = cached_preparation(experiment, folder, cache)
    if prepared is not None:
        return prepared
    prepared = _prepare(experiment, folder)
    if prepared.design_summary is not None:
        files = {name: (folder / name).read_bytes() for name in prepared.figures}
        report_cache.write(cache, prepared_key(experiment), (prepared, files))
    return prepared


def cached_preparation(
    experiment: Experiment, directory: str | Path, cache: str | None
) -> PreparedReport | None:
    """What :func:`prepare_report` made for an earlier report of the same experiment (key:
    :func:`prepared_key`), its figure files written in `directory`, and a note saying so;
    None when the `cache` folder (None: no cache) has none. Loads no python-control."""
    folder = Path(directory)
    key = prepared_key(experiment)
    at = time.monotonic()
    stored = report_cache.read(cache, key)
    if stored is None:
        return None
    prepared, files = stored
    for name, content in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(content)
    prepared.notes.append(
        f"the design, its figures and the THD repeats were read from the reports' cache "
        f"({cache}, key {key[:16]}...), made by an earlier report of the same experiment "
        f"with the same source; `{report_cache.CACHE_ENV}=none` makes them again"
    )
    prepared.wall_time = {"cache": time.monotonic() - at}
    return prepared


def prepared_key(experiment: Experiment) -> str:
    """The cache key of a report's preparation: everything the experiment says (its file,
    its controller, implementation, protection and timeline as loaded)."""
    content = {
        "source": experiment.source,
        "controller": experiment.controller.as_dict(),
        "implementation": experiment.implementation.as_dict(),
        "protection": repr(experiment.protection),
        "timeline": experiment.timeline.to_dict(),
        "metrics": [experiment.reference, experiment.output, experiment.frequency_hz],
        "tolerance": experiment.tolerance,
    }
    return report_cache.content_key("prepare_report", content)


#: The design this process made last, by its design cache key: :func:`share_design` makes it
#: and :func:`prepare_report`, called next in the same child, draws it.
_made: dict[str, Any] = {}


def _design_of(config):
    from hinf_controller.design import design_controller
    from hinf_controller.design_cache import design_key

    key = design_key(config)
    if key not in _made:
        design = design_controller(config)
        _made.clear()
        _made[key] = design
    return _made[key]


def share_design(experiment: Experiment) -> str:
    """Make the experiment's design here (a child of the scenario node) and keep its record in
    the controllers' design cache, so that the controller node reads it from there; returns
    what was done, one sentence.

    The report's child imports python-control for its figures anyway; the controller node's
    own synthesis child would import it once more (about 1.4 s of CPU) on the command's
    critical path. Nothing is stored without a cache folder or when the design fails (the
    controller then designs it itself and reports its own error).
    """
    from hinf_controller import design_cache
    from inverter_plant import result_cache

    if result_cache.cache_dir() is None:
        return "no design cache: the controller node designs its controller itself"
    config = experiment.controller
    if design_cache.lookup(config)[0] is not None:
        return "the controller's design was in the design cache already"
    try:
        design = _design_of(config)
    except Exception as exc:  # noqa: BLE001 - the controller node reports its own failure
        return f"the report's child could not design the controller ({type(exc).__name__}: {exc})"
    made_by = f"the scenario_runner node's report child (pid {os.getpid()})"
    design_cache.store(design_cache.record_of(design), config, made_by=made_by)
    return "the report's child designed the controller and kept it in the design cache"


def _prepare(experiment: Experiment, folder: Path) -> PreparedReport:
    from hinf_controller.design import DesignError
    from scenario_runner.power_quality import (
        THD_MAX_SIMULATED_S,
        simulated_thd,
        switched_model_reason,
    )

    prepared = PreparedReport()
    at = time.monotonic()
    try:
        design = _design_of(experiment.controller)
    except DesignError as exc:
        prepared.notes.append(f"no design figures: re-making the design in process failed: {exc}")
        return prepared
    prepared.design_summary = design.summary()
    prepared.wall_time["design"] = time.monotonic() - at
    at = time.monotonic()
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    prepared.figures = _design_figures(folder, design, prepared.notes)
    prepared.wall_time["design_figures"] = time.monotonic() - at
    simulated = experiment.timeline.end_sample * experiment.sample_time
    if experiment.frequency_hz > 0 and simulated <= THD_MAX_SIMULATED_S:
        at = time.monotonic()
        own = experiment.implementation.implementation
        repeated = ["averaged"] if switched_model_reason(experiment) else ["averaged", "switched"]
        for implementation in repeated:
            if implementation != own or own == "switched":
                prepared.thd_ahead[implementation] = simulated_thd(
                    experiment, design, implementation
                )
        prepared.wall_time["thd_ahead"] = time.monotonic() - at
    return prepared


def draw_time_response(
    directory: str | Path, experiment: Experiment, recording: Recording | None
) -> tuple[list[str], list[str]]:
    """The time-response figure of a run (in ``directory/figures``); ``(files, notes)``."""
    folder = Path(directory)
    (folder / "figures").mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    return _time_response_figure(folder, experiment, recording, notes), notes


def _figures(
    folder: Path,
    experiment: Experiment,
    recording: Recording | None,
    design,
    notes: list[str],
) -> list[str]:
    """Draw the figures that apply; returns their paths relative to the report folder."""
    (folder / "figures").mkdir(exist_ok=True)
    written = _time_response_figure(folder, experiment, recording, notes)
    if design is not None:
        written += _design_figures(folder, design, notes)
    return written


def _time_response_figure(
    folder: Path, experiment: Experiment, recording: Recording | None, notes: list[str]
) -> list[str]:
    from scenario_runner import run_figures

    path = folder / "figures" / "time_response.png"
    if recording is None or recording.data.shape[0] < 2:
        notes.append("no time-response figure: fewer than two samples were recorded")
        return []
    try:
        run_figures.plot_time_response(recording, experiment, path)
    except Exception as exc:  # a figure must not cost the report
        notes.append(f"time-response figure failed: {type(exc).__name__}: {exc}")
        return []
    return [str(path.relative_to(folder))] if path.is_file() else []


def _design_figures(folder: Path, design, notes: list[str]) -> list[str]:
    from scenario_runner import figures

    try:
        written = figures.design_figures(design, folder / "figures")
    except Exception as exc:
        notes.append(f"design figures failed: {type(exc).__name__}: {exc}")
        return []
    return [str(path.relative_to(folder)) for path in written if path.is_file()]


def write_report(
    directory: str | Path,
    experiment: Experiment | None,
    recording: Recording | None,
    outcome: RunOutcome,
    experiment_name: str = "",
    prepared: PreparedReport | None = None,
    started: float | None = None,
    robustness=None,
) -> Path:
    """Write the report folder.

    Parameters
    ----------
    directory : str or Path
        Created if needed.
    experiment : Experiment or None
        None when the experiment could not be loaded (the outcome says why).
    recording : Recording or None
        The rows recorded (None when the run never started).
    outcome : RunOutcome
    experiment_name : str
        Used when `experiment` is None.
    prepared : PreparedReport, optional
        The design, the figures and the THD repeats made while the run went
        (:func:`prepare_report`, :func:`draw_time_response`); by default they are made here.
    started : float, optional
        Wall time (``time.time()``) the command started: the wall times then end with the
        whole command's ``total``, up to this report written.
    robustness : RobustnessJob or dict, optional
        The robustness analysis started beside the run
        (:mod:`scenario_runner.report_robustness`); None: it is made now.

    Returns
    -------
    Path
        The folder.
    """
    from scenario_runner.power_quality import thd_if_applicable

    began = time.monotonic()
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    if robustness is None and experiment is not None:  # overlaps the figures and THD below
        robustness = RobustnessJob(experiment)
    rows = 0 if recording is None else int(recording.data.shape[0])
    if recording is not None:
        recording.to_csv(folder / "samples.csv")
    segments = run_segments(experiment, recording) if experiment and recording else []
    name = experiment.name if experiment is not None else experiment_name
    metrics: dict[str, Any] = {
        "experiment": name,
        "description": experiment.description if experiment is not None else "",
        "run_id": outcome.run_id,
        "status": outcome.status,
        "trip_reason": outcome.reason if outcome.status == TRIPPED else None,
        "failure_reason": outcome.reason if outcome.status == FAILED else None,
        "anomaly_reason": outcome.reason if outcome.status == ANOMALOUS else None,
        "dead_processes": outcome.dead_processes,
        "deadlines": outcome.deadlines,
        "retransmissions": outcome.retransmissions,
        "samples_recorded": rows,
        "end_sample": outcome.end_sample,
        "timeline_end_sample": experiment.timeline.end_sample if experiment else None,
        "sample_time": experiment.sample_time if experiment else None,
        "reference": experiment.reference if experiment else None,
        "output": experiment.output if experiment else None,
        "segments": segments,
        "design": outcome.design,
        "anomalies": outcome.anomalies,
        "diagnostics": outcome.diagnostics,
        "wall_time": outcome.wall_time,
    }
    notes: list[str] = []
    design = None  # re-made here only without a preparation
    summary = None
    figure_files: list[str] = []
    thd: dict | None = None
    wall = metrics["wall_time"] = dict(outcome.wall_time)
    apart = 0.0  # the figures and the THD, timed on their own
    ahead = None
    if experiment is not None and prepared is not None:
        summary, ahead = prepared.design_summary, prepared.thd_ahead
        notes += prepared.notes
        if summary is not None:
            _check_remade(summary, outcome, notes)
        figure_files = list(prepared.figures)
    elif experiment is not None:
        design = remake_design(experiment, outcome, notes)
        summary = design.summary() if design is not None else None
        at = time.monotonic()
        figure_files = _figures(folder, experiment, recording, design, notes)
        wall["figures"] = time.monotonic() - at
        apart += wall["figures"]
    if experiment is not None:
        at = time.monotonic()
        # Prepared: the repeats on the other implementation are among `ahead` (no design here).
        thd, why = thd_if_applicable(experiment, recording, outcome, design, ahead)
        wall["thd"] = time.monotonic() - at
        apart += wall["thd"]
        if why:
            notes.append(why)
    if experiment is not None:  # beside the nominal figures (started beside the run)
        at = time.monotonic()
        metrics["robustness"] = robustness_for_report(
            experiment, robustness, (outcome.design or {}).get("gamma")
        )
        wall["robustness_wait"] = time.monotonic() - at
        apart += wall["robustness_wait"]
    # The rest of this report: samples.csv, metrics, the design when re-made here, the text.
    wall["report"] = time.monotonic() - began - apart
    if started is not None:
        wall["total"] = time.time() - started
    metrics["figures"] = figure_files
    metrics["thd"] = thd
    metrics["report_notes"] = notes
    with open(folder / "metrics.json", "w") as handle:
        json.dump(json_safe(metrics), handle, indent=2, allow_nan=False)
        handle.write("\n")
    (folder / "summary.md").write_text(
        with_robustness(summary_text(metrics, experiment), metrics.get("robustness"), summary=True)
    )
    page = with_robustness(report_page(metrics, experiment, summary), metrics.get("robustness"))
    (folder / "report.md").write_text(page)
    return folder
