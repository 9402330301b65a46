"""THD of AC runs, averaged beside switched, and the LCL active-damping comparison.

:func:`run_thd` measures a run's output distortion: on the averaged model from the sampled
signal, on the switched model from the ripple-resolved waveform (the PWM ripple is what sets
the current's THD). :func:`active_damping_study` (command ``thd_study``) answers the paper's
argument for the LCL grid-following case: how THD and tracking change with and without the
high-frequency penalty of ``Wu`` and with and without the resonant peak of ``Ws1`` at the LCL
resonance, on the switched model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from inverter_plant.serialization import json_safe
from inverter_plant.thd import thd
from scenario_runner.closed_loop import Recording, simulate
from scenario_runner.experiment import Experiment, load_experiment
from scenario_runner.metrics import experiment_metrics
from scenario_runner.outcome import ANOMALOUS, FINISHED, RunOutcome

#: THD needs extra in-process runs; runs longer than this (simulated seconds) are not repeated.
THD_MAX_SIMULATED_S = 2.0
#: The plant's main current, measured for THD beside the experiment's output.
MAIN_CURRENT = {"grid_forming": "i", "lcl_grid_following": "i_g"}
ANALYSIS_CYCLES = 3  # the last three grid cycles of a run: steady state after the last step


@dataclass(frozen=True)
class DistortionFigures:
    """Distortion of one signal over the last cycles of a run.

    Attributes
    ----------
    signal : str
    implementation : str
        ``averaged`` or ``switched``.
    thd : float
        IEC 61000-4-7 / IEEE 519: harmonics 2 to 50 over the fundamental.
    thd_switching : float or None
        The switching-frequency bands over the fundamental (switched model only).
    fundamental : float
        Peak amplitude of the fundamental.
    harmonics : tuple of float
        Harmonics 0 (DC) .. 50 over the fundamental (index = order).
    """

    signal: str
    implementation: str
    thd: float
    thd_switching: float | None
    fundamental: float
    harmonics: tuple[float, ...] = ()


def run_thd(recording: Recording, experiment: Experiment, signal: str) -> DistortionFigures:
    """THD of a signal over the last :data:`ANALYSIS_CYCLES` grid cycles of a run.

    Raises
    ------
    ValueError
        For a DC experiment, or a run too short for the window.
    """
    fundamental = experiment.frequency_hz
    if fundamental <= 0:
        raise ValueError("THD needs an AC experiment")
    implementation = experiment.implementation
    plant = recording.plant
    if implementation.implementation == "switched" and plant is not None:
        waveform = plant.waveform_signal(signal)
        step = plant.waveform_time_step
        switching = implementation.switching_frequency_hz
    else:
        waveform = recording.column(signal)
        step = experiment.sample_time
        switching = None
    result = thd(
        waveform,
        step,
        fundamental,
        switching_frequency_hz=switching,
        cycles=ANALYSIS_CYCLES,
    )
    return DistortionFigures(
        signal=signal,
        implementation=implementation.implementation,
        thd=float(result.thd),
        thd_switching=None if result.thd_switching is None else float(result.thd_switching),
        fundamental=float(result.fundamental),
        harmonics=tuple(float(h) for h in result.harmonics / result.fundamental),
    )


# --- limits of the output voltage under the reference non-linear load -------------------------

#: IEC 62040-3 (output voltage classification "S", sinusoidal, with the reference non-linear
#: load): output-voltage THD at most 8 %, the IEC 61000-2-2 compatibility level; the individual
#: harmonics within the IEC 61000-2-2 levels (:func:`harmonic_voltage_limit`). Recalled for this
#: project, not re-checked against the standards' text here.
THD_LIMIT = 0.08


def harmonic_voltage_limit(order: int) -> float:
    """IEC 61000-2-2 (2002) Table 1: compatibility level of harmonic ``order`` in LV networks.

    A ratio of the fundamental. Odd non-multiples of 3: 6 % (5th), 5 % (7th), 3.5 % (11th),
    3 % (13th), ``2.27 (17/h) - 0.27`` % for 17 <= h <= 49; odd multiples of 3: 5 % (3rd),
    1.5 % (9th), 0.4 % (15th), 0.3 % (21st), 0.2 % for 21 < h <= 45; even: 2 % (2nd), 1 %
    (4th), 0.5 % (6th, 8th), ``0.25 (10/h) + 0.25`` % for 10 <= h <= 50.

    Raises
    ------
    ValueError
        For an order outside 2 .. 50.

    Examples
    --------
    >>> harmonic_voltage_limit(5), round(harmonic_voltage_limit(19), 5)
    (0.06, 0.01761)
    """
    if isinstance(order, bool) or not isinstance(order, int) or not 2 <= order <= 50:
        raise ValueError(f"harmonic orders 2 to 50 have a level, got {order!r}")
    fixed = {2: 2.0, 3: 5.0, 4: 1.0, 5: 6.0, 6: 0.5, 7: 5.0, 8: 0.5, 9: 1.5, 11: 3.5, 13: 3.0}
    fixed.update({15: 0.4, 21: 0.3})
    if order in fixed:
        percent = fixed[order]
    elif order % 2 == 0:
        percent = 0.25 * 10 / order + 0.25
    elif order % 3 == 0:
        percent = 0.2
    else:
        percent = 2.27 * 17 / order - 0.27
    return percent / 100.0


def harmonic_compliance(figures: DistortionFigures, max_order: int = 50) -> dict:
    """THD and each harmonic of a run against :data:`THD_LIMIT` and the IEC 61000-2-2 levels.

    Returns
    -------
    dict
        ``thd``, ``thd_limit``, ``thd_within``, ``harmonics`` (order, ratio, limit, within, for
        orders 2 .. ``max_order``), ``violations`` (the orders above their level) and
        ``within`` (all of it).
    """
    orders = range(2, min(max_order, len(figures.harmonics) - 1) + 1)
    rows = [
        {
            "order": h,
            "ratio": figures.harmonics[h],
            "limit": harmonic_voltage_limit(h),
            "within": figures.harmonics[h] <= harmonic_voltage_limit(h),
        }
        for h in orders
    ]
    violations = [row["order"] for row in rows if not row["within"]]
    return {
        "signal": figures.signal,
        "implementation": figures.implementation,
        "thd": figures.thd,
        "thd_limit": THD_LIMIT,
        "thd_within": figures.thd <= THD_LIMIT,
        "harmonics": rows,
        "violations": violations,
        "within": figures.thd <= THD_LIMIT and not violations,
    }


def compliance_lines(compliance: dict, orders: int = 15) -> list[str]:
    """Markdown of :func:`harmonic_compliance`: the verdict and the first harmonics' table."""
    verdict = "within" if compliance["within"] else "outside"
    violations = ", ".join(str(h) for h in compliance["violations"]) or "none"
    shown = compliance["harmonics"][:orders]

    def row(label: str, cells) -> str:
        return f"| {label} | " + " | ".join(cells) + " |"

    return [
        f"Output voltage `{compliance['signal']}` ({compliance['implementation']} model) "
        f"against IEC 62040-3 / IEC 61000-2-2: **{verdict}** the limits. THD "
        f"{100 * compliance['thd']:.2f} % (limit {100 * compliance['thd_limit']:.0f} %); "
        f"harmonics above their level: {violations}.",
        "",
        row("harmonic", (str(r["order"]) for r in shown)),
        "|---|" + "---|" * len(shown),
        row("% of fundamental", (f"{100 * r['ratio']:.2f}" for r in shown)),
        row("level (%)", (f"{100 * r['limit']:.2f}" for r in shown)),
        "",
    ]


LCL_VARIANTS = {
    "paper weights": {},
    "no Wu high-frequency penalty": {"control_weight": "0.01"},
    "no Ws1 peak at w_res": {
        "sensitivity_weight": "100/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)"
    },
    "neither": {
        "control_weight": "0.01",
        "sensitivity_weight": "100/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)",
    },
}
COLUMNS = (
    "variant",
    "delay",
    "implementation",
    "gamma",
    "discrete_stable",
    "trip",
    "max_settling_cycles",
    "final_error_rms",
    "thd_i_g",
    "thd_switching_i_g",
    "saturated_samples",
    "note",
)


def switched_model_reason(experiment: Experiment) -> str:
    """Why the switched model cannot run `experiment`, or "" when it can.

    The bridge holds ``v_inv`` over each PWM pulse; in the paper formulation the control
    input is ``u = v_inv - v``, which moves with the capacitor voltage within the period, so
    it has no duty (:class:`inverter_plant.switched.SwitchedPlant` refuses it).
    """
    formulation = experiment.controller.formulation
    if formulation == "physical":
        return ""
    return (
        f"no switched run: the switched model needs the physical formulation, and this plant "
        f"is in the {formulation!r} one (its control input u = v_inv - v has no PWM duty)"
    )


def thd_comparison(experiment: Experiment, recording: Recording, design, ahead=None) -> dict:
    """THD of the output (and main current) on the averaged and the switched model.

    The recorded run gives its own implementation; an in-process run of the same experiment gives
    the other. A switched run without a ripple-resolved waveform (a ROS recording) is repeated in
    process with the waveform recorded.

    Parameters
    ----------
    experiment : Experiment
    recording : Recording
    design : ControllerDesign or None
        For the implementations `ahead` does not hold (None: each must be there).
    ahead : dict, optional
        Implementation to its :func:`simulated_thd`, computed beforehand (the scenario node's
        :class:`scenario_runner.report.PreparedReport`); the others are simulated here.

    Returns
    -------
    dict
        ``signals``, ``averaged`` and ``switched`` (signal -> THD figures), ``sources`` (where each
        implementation's run came from), ``switched_saturated_samples`` and ``notes``; with a
        non-linear load, ``compliance`` (implementation -> :func:`harmonic_compliance` of the
        output).
    """
    own = experiment.implementation.implementation
    result: dict[str, Any] = {
        "signals": thd_signals(experiment),
        "sources": {},
        "averaged": None,
        "switched": None,
        "switched_saturated_samples": None,
        "notes": [],
    }
    plant = recording.plant
    has_waveform = own == "averaged" or bool(getattr(plant, "record_waveform", False))
    order = (own, *(i for i in ("averaged", "switched") if i != own)) if has_waveform else None
    for implementation in order or ("averaged", "switched"):
        if implementation == own and has_waveform:
            entry = _thd_of_run(experiment, recording, "the recorded run", implementation)
        elif implementation == "switched" and switched_model_reason(experiment):
            reason = switched_model_reason(experiment)
            entry = {"figures": None, "source": "not run", "saturated": None, "notes": [reason]}
        elif ahead is not None and implementation in ahead:
            entry = ahead[implementation]
        elif design is None:
            raise ValueError(f"no design to repeat the run on the {implementation} model with")
        else:
            entry = simulated_thd(experiment, design, implementation)
        result["sources"][implementation] = entry["source"]
        if implementation == "switched":
            result["switched_saturated_samples"] = entry["saturated"]
        result["notes"] += entry["notes"]
        result[implementation] = entry["figures"]
        if entry.get("compliance") is not None:
            result.setdefault("compliance", {})[implementation] = entry["compliance"]
    saturated = result["switched_saturated_samples"]
    if saturated:
        result["notes"].append(f"the switched run saturated the bridge on {saturated} samples")
    return result


def thd_signals(experiment: Experiment) -> list[str]:
    """The signals whose THD a report gives: the output and the plant's main current."""
    signals = [experiment.output]
    current = MAIN_CURRENT.get(experiment.controller.plant)
    if current and current not in signals:
        signals.append(current)
    return signals


def simulated_thd(experiment: Experiment, design, implementation: str) -> dict:
    """The THD figures of an in-process run of the experiment on `implementation`.

    Returns
    -------
    dict
        ``figures`` (signal -> THD figures; None if the run tripped), ``source``,
        ``saturated`` (switched: samples the bridge saturated), ``notes`` and, with a
        non-linear load, ``compliance`` (:func:`harmonic_compliance` of the output).
    """
    variant = experiment.with_implementation(
        implementation=implementation, record_waveform=implementation == "switched"
    )
    return _thd_of_run(variant, simulate(variant, design), "in-process simulation", implementation)


def _thd_of_run(variant: Experiment, run: Recording, source: str, implementation: str) -> dict:
    entry: dict[str, Any] = {"figures": None, "source": source, "saturated": None, "notes": []}
    if implementation == "switched":
        entry["saturated"] = int(getattr(run.plant, "saturated_samples", 0))
    if run.trip_reason is not None:
        entry["notes"].append(f"the {implementation} run ({source}) tripped: {run.trip_reason}")
        return entry
    figures = {}
    for signal in thd_signals(variant):
        try:
            measured = run_thd(run, variant, signal)
        except ValueError as exc:
            entry["notes"].append(f"{implementation} THD of {signal}: {exc}")
            continue
        figures[signal] = {
            "thd": measured.thd,
            "thd_switching": measured.thd_switching,
            "fundamental": measured.fundamental,
        }
        if signal == variant.output and variant.implementation.nonlinear_load != "none":
            entry["compliance"] = harmonic_compliance(measured)
    entry["figures"] = figures
    return entry


def thd_if_applicable(
    experiment: Experiment, recording: Recording | None, outcome: RunOutcome, design, ahead=None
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
    if design is None and ahead is None:  # prepared: a repeat it lacks is named below
        return None, "no THD: no design to repeat the run with"
    try:
        return thd_comparison(experiment, recording, design, ahead), ""
    except Exception as exc:
        return None, f"no THD: {type(exc).__name__}: {exc}"


def variant_row(experiment: Experiment, variant: str, changes: dict, implementation: str) -> dict:
    """Design one variant, run it on one implementation, measure tracking and THD."""
    experiment = experiment.with_controller(**changes).with_implementation(
        implementation=implementation, record_waveform=implementation == "switched"
    )
    row = {
        "variant": variant,
        "delay": experiment.controller.computation_delay_samples,
        "implementation": implementation,
        "note": "",
    }
    from hinf_controller.design import DesignError, design_controller_guarded

    try:
        design = design_controller_guarded(experiment.controller)
    except DesignError as exc:
        return {**row, "note": f"design failed: {exc}"}
    summary = design.summary()
    recording = simulate(experiment, design)
    metrics = experiment_metrics(experiment, recording)
    row.update(
        gamma=summary.get("gamma"),
        discrete_stable=summary["discrete_stable"],
        trip=recording.trip_reason or "",
        max_settling_cycles=max((m.settling_cycles for m in metrics), default=math.nan),
        final_error_rms=metrics[-1].steady_state_error if metrics else math.nan,
        saturated_samples=getattr(recording.plant, "saturated_samples", 0),
    )
    if recording.trip_reason is None:
        figures = run_thd(recording, experiment, experiment.output)
        row.update(thd_i_g=figures.thd, thd_switching_i_g=figures.thd_switching)
    return row


def active_damping_study(
    experiments: tuple[str, ...] = ("lcl_grid_following_ideal_sampling", "lcl_grid_following"),
    implementations: tuple[str, ...] = ("averaged", "switched"),
) -> list[dict]:
    """Every LCL weight variant, with and without the delay, on each implementation."""
    rows = []
    for name in experiments:
        experiment = load_experiment(name)
        for variant, changes in LCL_VARIANTS.items():
            for implementation in implementations:
                rows.append(variant_row(experiment, variant, changes, implementation))
    return rows


def _format(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "-"
    return "" if value is None else str(value).replace("|", "\\|")


def markdown_table(rows: list[dict]) -> str:
    """Rows as a Markdown table in :data:`COLUMNS` order."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_format(row.get(c)) for c in COLUMNS) + " |" for row in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``thd_study [--output DIR]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, help="also write thd_study.{md,json} here")
    args = parser.parse_args(argv)
    rows = active_damping_study()
    table = markdown_table(rows)
    print(table)
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "thd_study.md").write_text(table + "\n")
        (args.output / "thd_study.json").write_text(json.dumps(json_safe(rows), indent=2) + "\n")
        print(f"written to {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
