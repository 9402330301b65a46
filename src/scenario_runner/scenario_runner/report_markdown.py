"""The Markdown pages of a run's report folder: ``summary.md`` and ``report.md``.

:func:`summary_text` is the few-line summary, :func:`report_page` the page an engineer reads
(outcome, parameters and timeline, segment metrics, design, harmonic distortion, notes and the
figures embedded); both read the ``metrics.json`` content that
:func:`scenario_runner.report.write_report` builds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from scenario_runner.experiment import Experiment
from scenario_runner.outcome import ANOMALOUS, FAILED, FINISHED, TRIPPED


def _number(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def summary_text(metrics: dict, experiment: Experiment | None) -> str:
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
    lines += _run_conditions(metrics)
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
    cpu = wall.pop("cpu_per_sample", None)
    typical = wall.pop("samples_per_second_median_period", None)
    if wall:
        lines.append("- wall time: " + ", ".join(f"{k} {_number(v, 3)} s" for k, v in wall.items()))
    if rate is not None:
        lines.append(
            f"- lock-step rate: {rate:.0f} samples per wall second"
            + ("" if typical is None else f" ({typical:.0f} at the median sample period)")
            + ("" if cpu is None else f"; the plant's executor thread {1e6 * cpu:.1f} us CPU each")
        )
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


def _run_conditions(metrics: dict) -> list[str]:
    """The lines on dead processes, missed deadlines and retransmissions (none when
    there are none)."""
    lines = [f"- process died: {entry}" for entry in metrics.get("dead_processes") or []]
    deadlines = metrics.get("deadlines")
    if deadlines:
        lines.append(
            f"- free-running deadlines (policy {deadlines['policy']}): "
            f"{deadlines['missed']} control(s) missed their deadline, the worst by "
            f"{1e3 * deadlines['worst_lateness_s']:.3g} ms"
        )
    resent = metrics.get("retransmissions") or {}
    if resent.get("plant_resent_measurements"):
        lines.append(
            f"- retransmissions: the plant sent {resent['plant_resent_measurements']} "
            "measurement(s) again (their control was late), the controller answered "
            f"{resent.get('controller_repeated_answers', 'n/a')} of them again, the plant "
            f"ignored {resent.get('plant_repeated_controls', 0)} second answer(s)"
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


def report_page(metrics: dict, experiment: Experiment | None, design: dict | None) -> str:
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
    lines += _run_conditions(metrics)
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
        if "parameter" in event:  # a plant-parameter step: the plant's value, not a signal
            lines.append(f"| {event['time']} | plant {event['parameter']} | {event['value']} | |")
            continue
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
    ]
    saturated = thd.get("switched_saturated_samples")
    if saturated is not None:  # None: no switched run
        lines.append(f"Switched bridge saturated on {saturated} samples.")
    lines.append("")
    lines += [f"- {note}" for note in thd.get("notes") or []]
    if thd.get("compliance"):  # a non-linear load: the output voltage against the limits
        from scenario_runner.power_quality import compliance_lines

        for compliance in thd["compliance"].values():
            lines += ["", *compliance_lines(compliance)]
    return lines + [""]
