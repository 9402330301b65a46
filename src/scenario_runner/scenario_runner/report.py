"""The report folder of a run: samples, metrics and a short human-readable summary.

:func:`write_report` writes

- ``samples.csv``: every recorded state row (:meth:`Recording.to_csv`, full float64 precision);
- ``metrics.json``: the segment metrics of the experiment's reference and output, the design
  summary, the outcome (finished, tripped or failed, with the reason), the sample anomalies
  both nodes reported, and the wall times;
- ``summary.md``: the same in a few lines;
- ``figures/``: the time response of the run and the figures of its design (re-made in process:
  the synthesis is deterministic, so it is the design the controller node made);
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
from pathlib import Path
from typing import Any

from inverter_plant.serialization import json_safe
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import Experiment
from scenario_runner.metrics import run_segments
from scenario_runner.outcome import ANOMALOUS, FAILED, TRIPPED, RunOutcome
from scenario_runner.power_quality import thd_if_applicable
from scenario_runner.report_markdown import report_page, summary_text
from scenario_runner.report_robustness import (
    RobustnessJob,
    robustness_for_report,
    with_robustness,
)


def _remake_design(experiment: Experiment, outcome: RunOutcome, notes: list[str]):
    from hinf_controller.design import DesignError, design_controller_guarded

    if outcome.status == FAILED and outcome.design is None:
        notes.append("no design figures: the run failed before a controller was designed")
        return None
    try:
        design = design_controller_guarded(experiment.controller)
    except DesignError as exc:
        notes.append(f"no design figures: re-making the design in process failed: {exc}")
        return None
    gamma = (outcome.design or {}).get("gamma")
    remade = design.summary().get("gamma")
    if gamma is not None and remade is not None and not math.isclose(gamma, remade, rel_tol=1e-9):
        notes.append(
            f"the design re-made for the figures has gamma {remade:.6g}, the controller node's "
            f"{gamma:.6g}: the figures may not show the controller that ran"
        )
    return design


def _figures(
    folder: Path,
    experiment: Experiment,
    recording: Recording | None,
    design,
    notes: list[str],
) -> list[str]:
    """Draw the figures that apply; returns their paths relative to the report folder."""
    from scenario_runner import figures

    directory = folder / "figures"
    directory.mkdir(exist_ok=True)
    written = []
    if recording is not None and recording.data.shape[0] >= 2:
        try:
            figures.plot_time_response(recording, experiment, directory / "time_response.png")
            written.append(directory / "time_response.png")
        except Exception as exc:  # a figure must not cost the report
            notes.append(f"time-response figure failed: {type(exc).__name__}: {exc}")
    else:
        notes.append("no time-response figure: fewer than two samples were recorded")
    if design is not None:
        try:
            written += figures.design_figures(design, directory)
        except Exception as exc:
            notes.append(f"design figures failed: {type(exc).__name__}: {exc}")
    return [str(path.relative_to(folder)) for path in written if path.is_file()]


def write_report(
    directory: str | Path,
    experiment: Experiment | None,
    recording: Recording | None,
    outcome: RunOutcome,
    experiment_name: str = "",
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
    robustness : RobustnessJob or dict, optional
        The robustness analysis started beside the run
        (:mod:`scenario_runner.report_robustness`); None: it is made now.

    Returns
    -------
    Path
        The folder.
    """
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
    design = None
    figure_files: list[str] = []
    thd: dict | None = None
    if experiment is not None:
        design = _remake_design(experiment, outcome, notes)
        figure_files = _figures(folder, experiment, recording, design, notes)
        thd, why = thd_if_applicable(experiment, recording, outcome, design)
        if why:
            notes.append(why)
    if experiment is not None:  # beside the nominal figures (started beside the run)
        metrics["robustness"] = robustness_for_report(
            experiment, robustness, (outcome.design or {}).get("gamma")
        )
    metrics["figures"] = figure_files
    metrics["thd"] = thd
    metrics["report_notes"] = notes
    with open(folder / "metrics.json", "w") as handle:
        json.dump(json_safe(metrics), handle, indent=2, allow_nan=False)
        handle.write("\n")
    (folder / "summary.md").write_text(
        with_robustness(summary_text(metrics, experiment), metrics.get("robustness"), summary=True)
    )
    summary = design.summary() if design is not None else None
    page = with_robustness(report_page(metrics, experiment, summary), metrics.get("robustness"))
    (folder / "report.md").write_text(page)
    return folder


def add_note(directory: str | Path, note: str) -> None:
    """Add a note to a written report (``notes`` in metrics.json, a line in summary.md and
    report.md).

    For what the process that ran the scenario knows and the scenario does not, e.g. that
    another node's process exited early.
    """
    folder = Path(directory)
    metrics_path = folder / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    metrics.setdefault("notes", []).append(note)
    metrics_path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    for page in (folder / "summary.md", folder / "report.md"):
        if page.is_file():
            page.write_text(page.read_text().rstrip("\n") + f"\n\nNote: {note}\n")


def note_dead_process(directory: str | Path, death: str) -> None:
    """Name a node process that died during the run (``dead_processes`` in metrics.json, a
    line in summary.md and report.md)."""
    metrics_path = Path(directory) / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    if death in metrics.get("dead_processes", []):
        return
    metrics.setdefault("dead_processes", []).append(death)
    metrics_path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    add_note(directory, f"process died: {death}")
