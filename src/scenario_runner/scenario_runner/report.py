"""The report folder of a run: samples, metrics and a short human-readable summary.

:func:`write_report` writes

- ``samples.csv``: every recorded state row (:meth:`Recording.to_csv`, full float64 precision);
- ``metrics.json``: the segment metrics of the experiment's reference and output, the design
  summary, the outcome (finished, tripped or failed, with the reason), the sample anomalies
  both nodes reported, and the wall times;
- ``summary.md``: the same in a few lines.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from inverter_plant.ros_interface import json_safe
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import Experiment
from scenario_runner.metrics import segment_metrics

#: Outcomes of a run.
FINISHED, TRIPPED, FAILED = "finished", "tripped", "failed"


@dataclass
class RunOutcome:
    """How a run ended, and what is known about it.

    Attributes
    ----------
    status : str
        ``finished`` (the timeline ran to its end), ``tripped`` (the plant's protection or a
        missing controller stopped it) or ``failed`` (the run could not be made: a refused
        parameter, a failed synthesis, a timeout).
    reason : str
        Why it tripped or failed ("" when finished).
    run_id : str
    design : dict or None
        The controller's design summary (the synthesize service's answer).
    anomalies : dict
        Sample anomalies: the plant's counters (duplicate, future, mislabelled controls), the
        recorder's (missing, duplicate, mislabelled rows), and the diagnostics' warnings.
    diagnostics : list of dict
        Warnings and errors published on /diagnostics during the run.
    wall_time : dict
        Seconds spent on each phase (``parameters``, ``synthesis``, ``run``, ``total``), and
        ``samples_per_second`` (rows recorded per wall second of the run).
    end_sample : int or None
        The last sample the plant reported (event ``sample``).
    """

    status: str
    reason: str = ""
    run_id: str = ""
    design: dict | None = None
    anomalies: dict = field(default_factory=dict)
    diagnostics: list = field(default_factory=list)
    wall_time: dict = field(default_factory=dict)
    end_sample: int | None = None

    @property
    def exit_code(self) -> int:
        """0 when finished, 1 otherwise."""
        return 0 if self.status == FINISHED else 1


def run_metrics(experiment: Experiment, recording: Recording) -> list[dict]:
    """Segment metrics of the experiment's reference and output over the recorded rows."""
    if recording.data.shape[0] < 2:
        return []
    timeline = experiment.timeline
    metrics = segment_metrics(
        recording.time,
        recording.column(experiment.reference),
        recording.column(experiment.output),
        experiment.boundaries(),
        timeline.end_sample * timeline.sample_time,
        frequency_hz=experiment.frequency_hz,
        tolerance=experiment.tolerance,
    )
    return [m.as_dict() for m in metrics]


def write_report(
    directory: str | Path,
    experiment: Experiment | None,
    recording: Recording | None,
    outcome: RunOutcome,
    experiment_name: str = "",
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

    Returns
    -------
    Path
        The folder.
    """
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    rows = 0 if recording is None else int(recording.data.shape[0])
    if recording is not None:
        recording.to_csv(folder / "samples.csv")
    segments = run_metrics(experiment, recording) if experiment and recording else []
    name = experiment.name if experiment is not None else experiment_name
    metrics: dict[str, Any] = {
        "experiment": name,
        "description": experiment.description if experiment is not None else "",
        "run_id": outcome.run_id,
        "status": outcome.status,
        "trip_reason": outcome.reason if outcome.status == TRIPPED else None,
        "failure_reason": outcome.reason if outcome.status == FAILED else None,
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
    with open(folder / "metrics.json", "w") as handle:
        json.dump(json_safe(metrics), handle, indent=2, allow_nan=False)
        handle.write("\n")
    (folder / "summary.md").write_text(_summary(metrics, experiment))
    return folder


def add_note(directory: str | Path, note: str) -> None:
    """Add a note to a written report (``notes`` in metrics.json, a line in summary.md).

    For what the process that ran the scenario knows and the scenario does not, e.g. that
    another node's process exited early.
    """
    folder = Path(directory)
    metrics_path = folder / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    metrics.setdefault("notes", []).append(note)
    metrics_path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    summary = folder / "summary.md"
    summary.write_text(summary.read_text().rstrip("\n") + f"\n\nNote: {note}\n")


def _number(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _summary(metrics: dict, experiment: Experiment | None) -> str:
    status = metrics["status"]
    lines = [f"# Run report: {metrics['experiment']}", ""]
    if metrics["description"]:
        lines += [metrics["description"], ""]
    headline = {
        FINISHED: "**Finished**: the timeline ran to its end.",
        TRIPPED: f"**Tripped**: {metrics['trip_reason']}",
        FAILED: f"**Failed**: {metrics['failure_reason']}",
    }[status]
    lines += [headline, ""]
    sample_time = metrics["sample_time"]
    recorded = metrics["samples_recorded"]
    if experiment is not None:
        lines.append(
            f"- samples recorded: {recorded} of {metrics['timeline_end_sample'] + 1} "
            f"({recorded * sample_time:.4g} s of {experiment.timeline.end_sample * sample_time:.4g}"
            f" s simulated at Ts = {sample_time:g} s)"
        )
    design = metrics["design"] or {}
    if design:
        stable = design.get("discrete_stable")
        lines.append(
            f"- controller: {design.get('law')} for {design.get('plant')}, order "
            f"{design.get('controller_order')} (discrete {design.get('discrete_order')}), "
            f"gamma {_number(design.get('gamma'))}, discrete loop "
            f"{'stable' if stable else 'reported UNSTABLE'} (spectral radius "
            f"{_number(design.get('discrete_spectral_radius'), 6)})"
        )
        for key in ("omega_i", "omega_v"):
            if design.get(key) is not None:
                lines.append(f"- ICOV {key}: {_number(design[key])} rad/s")
    anomalies = {k: v for k, v in (metrics["anomalies"] or {}).items() if v}
    lines.append(
        "- sample anomalies: "
        + (", ".join(f"{k} = {v}" for k, v in anomalies.items()) if anomalies else "none")
    )
    wall = dict(metrics["wall_time"] or {})
    rate = wall.pop("samples_per_second", None)
    if wall:
        lines.append("- wall time: " + ", ".join(f"{k} {_number(v, 3)} s" for k, v in wall.items()))
    if rate is not None:
        lines.append(f"- lock-step rate: {rate:.0f} samples per wall second")
    if metrics["segments"]:
        lines += [
            "",
            f"Segments ({metrics['reference']} -> {metrics['output']}):",
            "",
            "| start (s) | event | reference | steady-state error | peak error | settling (s) |",
            "|---|---|---|---|---|---|",
        ]
        for segment in metrics["segments"]:
            lines.append(
                f"| {_number(segment['start'])} | {segment['event']} | "
                f"{_number(segment['reference_level'])} | "
                f"{_number(segment['steady_state_error'])} | {_number(segment['peak_error'])} | "
                f"{_number(segment['settling_time'])} |"
            )
    lines.append("")
    return "\n".join(lines)
