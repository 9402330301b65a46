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
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from inverter_plant.serialization import json_safe
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import Experiment
from scenario_runner.metrics import segment_metrics
from scenario_runner.outcome import (
    ANOMALOUS,
    FAILED,
    FINISHED,
    TRIPPED,
    RunOutcome,
)
from scenario_runner.report_robustness import (
    RobustnessJob,
    robustness_for_report,
    with_robustness,
)

#: THD needs extra in-process runs; runs longer than this (simulated seconds) are not repeated.
THD_MAX_SIMULATED_S = 2.0
#: The plant's main current, measured for THD beside the experiment's output.
MAIN_CURRENT = {"grid_forming": "i", "lcl_grid_following": "i_g"}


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


def rise_times(experiment: Experiment, recording: Recording, segments: list[dict]) -> list:
    """10-90 % rise time of the output after each reference step (None where none applies).

    DC: the output crossing 10 % and 90 % of the step from the previous reference to the new one.
    AC: the output's one-cycle RMS envelope crossing 10 % and 90 % of its change over the segment
    (from the envelope just before the step to the segment's last value). Segments that start with
    a disturbance step only (the reference level unchanged) have no rise time.
    """
    if not segments:
        return []
    time = recording.time
    output = recording.column(experiment.output)
    if experiment.frequency_hz > 0:
        window = max(1, int(round(1 / (experiment.frequency_hz * experiment.sample_time))))
        padded = np.concatenate([np.zeros(window), output])
        sums = np.concatenate([[0.0], np.cumsum(padded**2)])
        # RMS over the window ending at each sample, the run preceded by zeros.
        signal = np.sqrt(np.maximum(sums[window + 1 :] - sums[1 : len(output) + 1], 0) / window)
    else:
        signal = output
    result = []
    previous_reference = 0.0
    for segment in segments:
        level = segment["reference_level"] or 0.0
        previous, previous_reference = previous_reference, level
        changed = abs(level - previous) > 1e-3 * max(abs(level), 1.0)
        mask = (time >= segment["start"]) & (time <= segment["end"])
        index = np.nonzero(mask)[0]
        if not changed or index.size < 2:
            result.append(None)
            continue
        if experiment.frequency_hz > 0:
            before = float(signal[index[0] - 1]) if index[0] > 0 else 0.0
            after = float(signal[index[-1]])
        else:
            before, after = previous, level
        change = after - before
        if abs(change) <= 1e-9 * max(abs(after), 1.0):
            result.append(None)
            continue
        progress = (signal[index] - before) / change
        t10 = np.nonzero(progress >= 0.1)[0]
        t90 = np.nonzero(progress >= 0.9)[0]
        if t10.size == 0 or t90.size == 0:
            result.append(None)
            continue
        result.append(float(time[index[t90[0]]] - time[index[t10[0]]]))
    return result


def thd_comparison(experiment: Experiment, recording: Recording, design) -> dict:
    """THD of the output (and main current) on the averaged and the switched model.

    The recorded run gives its own implementation; an in-process run of the same experiment gives
    the other. A switched run without a ripple-resolved waveform (a ROS recording) is repeated in
    process with the waveform recorded.

    Returns
    -------
    dict
        ``signals``, ``averaged`` and ``switched`` (signal -> THD figures), ``sources`` (where each
        implementation's run came from), ``switched_saturated_samples`` and ``notes``.
    """
    from scenario_runner.closed_loop import simulate
    from scenario_runner.power_quality import run_thd

    signals = [experiment.output]
    current = MAIN_CURRENT.get(experiment.controller.plant)
    if current and current not in signals:
        signals.append(current)
    own = experiment.implementation.implementation
    result: dict[str, Any] = {
        "signals": signals,
        "sources": {},
        "averaged": None,
        "switched": None,
        "switched_saturated_samples": None,
        "notes": [],
    }
    runs = {}
    plant = recording.plant
    has_waveform = own == "averaged" or bool(getattr(plant, "record_waveform", False))
    if has_waveform:
        runs[own] = (experiment, recording, "the recorded run")
    for implementation in ("averaged", "switched"):
        if implementation in runs:
            continue
        variant = experiment.with_implementation(
            implementation=implementation, record_waveform=implementation == "switched"
        )
        runs[implementation] = (variant, simulate(variant, design), "in-process simulation")
    for implementation, (variant, run, source) in runs.items():
        result["sources"][implementation] = source
        if implementation == "switched":
            result["switched_saturated_samples"] = int(getattr(run.plant, "saturated_samples", 0))
        if run.trip_reason is not None:
            result["notes"].append(
                f"the {implementation} run ({source}) tripped: {run.trip_reason}"
            )
            continue
        figures = {}
        for signal in signals:
            try:
                measured = run_thd(run, variant, signal)
            except ValueError as exc:
                result["notes"].append(f"{implementation} THD of {signal}: {exc}")
                continue
            figures[signal] = {
                "thd": measured.thd,
                "thd_switching": measured.thd_switching,
                "fundamental": measured.fundamental,
            }
        result[implementation] = figures
    saturated = result["switched_saturated_samples"]
    if saturated:
        result["notes"].append(f"the switched run saturated the bridge on {saturated} samples")
    return result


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
    segments = run_metrics(experiment, recording) if experiment and recording else []
    if segments:
        for segment, rise in zip(
            segments, rise_times(experiment, recording, segments), strict=True
        ):
            segment["rise_time"] = rise
            segment["rise_cycles"] = (
                rise * experiment.frequency_hz
                if rise is not None and experiment.frequency_hz > 0
                else None
            )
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
        thd, why = _thd_if_applicable(experiment, recording, outcome, design)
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
        with_robustness(_summary(metrics, experiment), metrics.get("robustness"), summary=True)
    )
    summary = design.summary() if design is not None else None
    page = with_robustness(_page(metrics, experiment, summary), metrics.get("robustness"))
    (folder / "report.md").write_text(page)
    return folder


def _thd_if_applicable(
    experiment: Experiment, recording: Recording | None, outcome: RunOutcome, design
) -> tuple[dict | None, str]:
    """The THD comparison, or None and why not ("" for DC runs, where it does not apply)."""
    if experiment.frequency_hz <= 0:
        return None, ""
    if outcome.status not in (FINISHED, ANOMALOUS) or recording is None or recording.trip_reason:
        return None, f"no THD: the run {outcome.status} before the end of its timeline"
    simulated = experiment.timeline.end_sample * experiment.sample_time
    if simulated > THD_MAX_SIMULATED_S:
        return None, (
            f"no THD: the run simulates {simulated:g} s, more than the {THD_MAX_SIMULATED_S:g} s "
            "an in-process repeat on the other implementation is allowed"
        )
    if design is None:
        return None, "no THD: no design to repeat the run with"
    try:
        return thd_comparison(experiment, recording, design), ""
    except Exception as exc:
        return None, f"no THD: {type(exc).__name__}: {exc}"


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
        ANOMALOUS: f"**Finished with anomalies**: {metrics['anomaly_reason']}",
    }[status]
    lines += [headline, ""]
    lines += _died_and_deadlines(metrics)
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


def _died_and_deadlines(metrics: dict) -> list[str]:
    """The lines on dead processes and missed deadlines (none when there are none)."""
    lines = [f"- process died: {entry}" for entry in metrics.get("dead_processes") or []]
    deadlines = metrics.get("deadlines")
    if deadlines:
        lines.append(
            f"- free-running deadlines (policy {deadlines['policy']}): "
            f"{deadlines['missed']} control(s) missed their deadline, the worst by "
            f"{1e3 * deadlines['worst_lateness_s']:.3g} ms"
        )
    return lines + [""] if lines else []


def _percent(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{100 * value:.3g} %"


def _cell(value: Any) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


FIGURE_TITLES = {
    "time_response.png": "Time response",
    "weights.png": "Weighting functions",
    "specification.png": "Achieved maps against the specification",
    "controller.png": "Controller channels",
    "loops.png": "ICOV loops",
}


def _page(metrics: dict, experiment: Experiment | None, design: dict | None) -> str:
    """report.md: everything about the run on one page."""
    status = metrics["status"]
    lines = [f"# {metrics['experiment']}", ""]
    if metrics["description"]:
        lines += [metrics["description"], ""]
    lines += ["## Outcome", ""]
    lines.append(
        {
            FINISHED: "**Finished**: the timeline ran to its end.",
            TRIPPED: f"**Tripped**: {metrics['trip_reason']}",
            FAILED: f"**Failed**: {metrics['failure_reason']}",
            ANOMALOUS: f"**Finished with anomalies**: {metrics['anomaly_reason']}",
        }[status]
    )
    lines.append("")
    lines += _died_and_deadlines(metrics)
    if experiment is not None:
        sample_time = metrics["sample_time"]
        lines.append(
            f"Samples recorded: {metrics['samples_recorded']} of "
            f"{metrics['timeline_end_sample'] + 1} "
            f"({metrics['samples_recorded'] * sample_time:.4g} s of "
            f"{experiment.timeline.end_sample * sample_time:.4g} s at Ts = {sample_time:g} s)."
        )
        lines.append("")
        lines += _parameters(experiment, design)
    if metrics["segments"]:
        lines += _segment_table(metrics, experiment)
    if design:
        lines += _design_table(design)
    if experiment is not None and experiment.frequency_hz > 0:
        lines += ["## Harmonic distortion", ""]
        if metrics["thd"]:
            lines += _thd_table(metrics["thd"])
        else:
            lines += ["Not measured (see the notes).", ""]
    if metrics["report_notes"]:
        lines += ["## Notes", ""] + [f"- {note}" for note in metrics["report_notes"]] + [""]
    if metrics["figures"]:
        lines += ["## Figures", ""]
        for path in metrics["figures"]:
            title = FIGURE_TITLES.get(Path(path).name, Path(path).stem)
            lines += [f"### {title}", "", f"![{title}]({path})", ""]
    return "\n".join(lines)


def _parameters(experiment: Experiment, design: dict | None) -> list[str]:
    config = experiment.controller
    implementation = experiment.implementation
    lines = ["## Parameters", "", "| parameter | value |", "|---|---|"]
    rows = [
        ("plant", config.plant),
        ("formulation", config.formulation),
        ("implementation", implementation.implementation),
    ]
    if implementation.implementation == "switched":
        rows += [
            ("modulation", implementation.modulation),
            ("switching frequency (Hz)", f"{implementation.switching_frequency_hz:g}"),
        ]
    rows.append(("control law", config.law))
    if config.law == "hinf":
        rows += [
            ("Ws (sensitivity weight)", f"`{config.sensitivity_weight}`"),
            ("Wu (control weight)", f"`{config.control_weight}`"),
            ("Wd (disturbance weight)", f"`{config.disturbance_weight}`"),
            ("noise weight", f"{config.noise_weight:g}"),
        ]
    elif config.law == "pi":
        rows.append(("PI bandwidth (rad/s)", f"{config.pi_bandwidth:.6g}"))
    elif config.law == "icov":
        rows += [
            ("ICOV omega_i (rad/s)", f"{config.icov_omega_i:.6g}"),
            ("ICOV omega_v (rad/s)", f"{config.icov_omega_v:.6g}"),
        ]
    discretization = (design or {}).get("discretization") or config.discretization
    rows += [
        ("discretization", discretization),
        ("computation delay (samples)", config.computation_delay_samples),
        (
            "protection",
            f"over-current {experiment.protection.over_current:g} A, "
            f"over-voltage {experiment.protection.over_voltage:g} V",
        ),
    ]
    for key, value in asdict_parameters(config).items():
        overridden = key in (config.plant_parameters or {})
        rows.append(
            (
                f"{key}{' (set by the experiment)' if overridden else ''}",
                f"{value:g}" if isinstance(value, float) else value,
            )
        )
    lines += [f"| {_cell(k)} | {_cell(v)} |" for k, v in rows]
    lines += [
        "",
        "Timeline:",
        "",
        "| time (s) | signal | amplitude | frequency (Hz) |",
        "|---|---|---|---|",
    ]
    for event in (experiment.source.get("timeline") or {}).get("events") or []:
        lines.append(
            f"| {event.get('time')} | {event.get('signal')} | {event.get('amplitude')} | "
            f"{event.get('frequency_hz', 0)} |"
        )
    lines.append("")
    return lines


def asdict_parameters(config) -> dict:
    """The plant parameter values (defaults with the experiment's overrides)."""
    from dataclasses import asdict, is_dataclass

    parameters = config.parameters
    return asdict(parameters) if is_dataclass(parameters) else dict(vars(parameters))


def _segment_table(metrics: dict, experiment: Experiment | None) -> list[str]:
    ac = experiment is not None and experiment.frequency_hz > 0
    if ac:
        header = (
            "| start (s) | event | reference RMS | rise time (s / cycles) | "
            "settling (s / cycles) | recovery (s) | steady-state error (RMS) | peak error |"
        )
    else:
        header = (
            "| start (s) | event | reference | rise time (s) | overshoot | settling (s) | "
            "recovery (s) | steady-state error | peak error |"
        )
    lines = [
        f"## Metrics ({metrics['reference']} -> {metrics['output']})",
        "",
        header,
        "|" + "---|" * (header.count("|") - 1),
    ]
    for m in metrics["segments"]:
        if ac:
            lines.append(
                f"| {_number(m['start'])} | {_cell(m['event'])} | "
                f"{_number(m['reference_level'])} | "
                f"{_number(m['rise_time'])} / {_number(m['rise_cycles'], 3)} | "
                f"{_number(m['settling_time'])} / {_number(m['settling_cycles'], 3)} | "
                f"{_number(m['recovery_time'])} | {_number(m['steady_state_error'])} | "
                f"{_number(m['peak_error'])} |"
            )
        else:
            lines.append(
                f"| {_number(m['start'])} | {_cell(m['event'])} | "
                f"{_number(m['reference_level'])} | {_number(m['rise_time'])} | "
                f"{_percent(m['overshoot'])} | {_number(m['settling_time'])} | "
                f"{_number(m['recovery_time'])} | {_number(m['steady_state_error'])} | "
                f"{_number(m['peak_error'])} |"
            )
    lines += [
        "",
        f"Settling: the error stays within {100 * experiment.tolerance:g} % of the reference"
        if experiment is not None
        else "",
        "",
    ]
    return lines


def _design_table(design: dict) -> list[str]:
    rows = [
        ("law", design.get("law")),
        ("gamma", _number(design.get("gamma"), 6)),
        ("SB10AD's gamma estimate", _number(design.get("gamma_sb10ad"), 6)),
        ("true closed-loop H-inf norm", _number(design.get("true_norm"), 6)),
        (
            "controller order (continuous / discrete)",
            f"{design.get('controller_order')} / {design.get('discrete_order')}",
        ),
        ("omega_i (rad/s)", _number(design.get("omega_i"))),
        ("omega_v (rad/s)", _number(design.get("omega_v"))),
        ("omega_i / omega_v", _number(design.get("bandwidth_ratio"))),
        (
            "discrete loop",
            ("stable" if design.get("discrete_stable") else "UNSTABLE")
            + f" (spectral radius {_number(design.get('discrete_spectral_radius'), 6)})",
        ),
    ]
    lines = ["## Design", "", "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {_cell(v)} |" for k, v in rows if v not in (None, "n/a")]
    return lines + [""]


def _thd_table(thd: dict) -> list[str]:
    lines = [
        "Over the last cycles of the run: THD (harmonics 2-50) and, on the switched model, the "
        "switching-frequency bands, both relative to the fundamental.",
        "",
        "| signal | averaged THD | switched THD | switched switching bands | "
        "fundamental (averaged / switched) |",
        "|---|---|---|---|---|",
    ]
    averaged, switched = thd.get("averaged") or {}, thd.get("switched") or {}
    for signal in thd["signals"]:
        a, s = averaged.get(signal, {}), switched.get(signal, {})
        lines.append(
            f"| {signal} | {_percent(a.get('thd'))} | {_percent(s.get('thd'))} | "
            f"{_percent(s.get('thd_switching'))} | {_number(a.get('fundamental'))} / "
            f"{_number(s.get('fundamental'))} |"
        )
    sources = thd.get("sources") or {}
    lines += [
        "",
        "Runs: " + ", ".join(f"{k}: {v}" for k, v in sources.items()) + ".",
        f"Switched bridge saturated on {thd.get('switched_saturated_samples') or 0} samples.",
        "",
    ]
    lines += [f"- {note}" for note in thd.get("notes") or []]
    return lines + [""]
