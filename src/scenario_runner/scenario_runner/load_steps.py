"""Load steps in process: the discrete loop re-discretized at each load, its state carried over.

Until the plant node takes plant-parameter events (issue 13 item 4), this is how a run with the
load switched mid-run is made: the experiment's timeline drives the references and the
load-current disturbance, the design's discrete controller runs sample by sample with the
computation delay, and at each load step the plant's ZOH matrices are those of the new load
conductance (``G = 0`` is the robustness analysis's open circuit,
:data:`hinf_controller.robust_stability.OPEN_CIRCUIT_RESISTANCE`); the plant state, the
controller state and the delay line go on unchanged. No protection trips the run: the first
sample at which the experiment's limits are exceeded is reported, and the run stops only when
a state passes 1e6 (diverged).

``python -m scenario_runner.load_steps --output DIR`` runs ``grid_forming_robust`` and
``grid_forming_case_iv`` through the steps of ``grid_forming_load_steps`` and writes
``load_steps.json``, ``load_steps.md`` and ``load_steps.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hinf_controller.design import ControllerDesign, design_controller_guarded, plant_loop
from hinf_controller.discrete_loop import discrete_stability
from hinf_controller.robust_stability import OPEN_CIRCUIT_RESISTANCE
from inverter_plant.discrete_plant import zoh_discretize
from inverter_plant.serialization import json_safe
from scenario_runner.experiment import Experiment, load_experiment

#: The load steps of ``grid_forming_load_steps.yaml`` (s, S): disconnected, reconnected, 5 ohm.
LOAD_STEPS = ((0.25, 0.0), (0.35, 0.05), (0.4, 0.2))
DIVERGED = 1e6


def _config_at(experiment: Experiment, conductance: float):
    resistance = OPEN_CIRCUIT_RESISTANCE if conductance <= 0 else 1.0 / conductance
    config = experiment.controller
    return config.replace(
        plant_parameters={**config.plant_parameters, "load_resistance": resistance}
    )


def simulate_load_steps(
    experiment: Experiment,
    design: ControllerDesign,
    steps: Sequence[tuple[float, float]] = LOAD_STEPS,
) -> dict:
    """Run an experiment's timeline with the load conductance stepped at given times.

    Parameters
    ----------
    experiment : Experiment
        Grid-forming; its timeline, protection limits and initial load.
    design : ControllerDesign
        Its discrete controller runs at the control rate, after the computation delay.
    steps : sequence of (time, conductance)
        Load conductance (S, 0 = open circuit) from each time on.

    Returns
    -------
    dict
        ``time``, ``v``, ``v_ref``, ``i`` arrays; ``segments`` (per load: the interval, the
        closed loop's spectral radius at that load, the largest ``|v* - v|``, the error's RMS
        over the segment's last grid cycle relative to the reference's); ``limits_exceeded_at``
        (s, or None); ``diverged_at`` (s, or None).
    """
    if experiment.controller.plant != "grid_forming":
        raise ValueError("load steps are defined for the grid_forming plant")
    ts = experiment.sample_time
    timeline = experiment.timeline
    delay = experiment.controller.computation_delay_samples
    initial = 1.0 / experiment.controller.parameters.load_resistance
    schedule = [(0.0, initial), *sorted(steps)]
    model = experiment.controller.plant_model()
    n_u, n_meas = model.n_control, model.n_measurements
    names = list(model.output_names)
    v_row, i_row = names.index("v"), names.index("i")
    systems = []
    for _, conductance in schedule:
        config = _config_at(experiment, conductance)
        system = config.plant_model().system
        Ad, Bd = zoh_discretize(np.asarray(system.A), np.asarray(system.B), ts)
        plant_d = _sampled_loop_plant(config)
        _, radius = discrete_stability(plant_d, design.discrete, delay)
        systems.append((Ad, Bd, np.asarray(system.C), np.asarray(system.D), radius))
    controller = design.discrete_controller()
    starts = [round(t / ts) for t, _ in schedule]
    n = timeline.end_sample + 1
    x = np.zeros(model.n_states)
    line = [np.zeros(n_u) for _ in range(delay)]
    v, v_ref, current = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    limits = experiment.protection
    exceeded = diverged = None
    segment = 0
    reference_row = list(timeline.signal_names).index(experiment.reference)
    for k in range(n):
        while segment + 1 < len(starts) and k >= starts[segment + 1]:
            segment += 1
        Ad, Bd, C, D, _ = systems[segment]
        w = timeline.values(k)
        outputs = C @ x + D[:, n_u:] @ w
        u = np.asarray(controller.step(outputs[:n_meas]), dtype=float)
        applied = line.pop(0) if delay else u
        if delay:
            line.append(u)
        outputs = outputs + D[:, :n_u] @ applied
        v[k], current[k], v_ref[k] = outputs[v_row], outputs[i_row], w[reference_row]
        if exceeded is None and (
            abs(v[k]) > limits.over_voltage or abs(current[k]) > limits.over_current
        ):
            exceeded = round(k * ts, 9)
        x = Ad @ x + Bd @ np.concatenate([applied, w])
        if not np.all(np.abs(x) < DIVERGED):
            diverged = round(k * ts, 9)
            break
    time = np.arange(n) * ts
    cycle = round(1.0 / (experiment.frequency_hz * ts))
    segments = []
    for index, (start_time, conductance) in enumerate(schedule):
        a = starts[index]
        b = starts[index + 1] if index + 1 < len(starts) else n
        error = v_ref[a:b] - v[a:b]
        tail = slice(max(b - cycle, a), b)
        finite = np.isfinite(v[tail])
        rms_ref = float(np.sqrt(np.mean(v_ref[tail][finite] ** 2))) if finite.all() else 0.0
        rms_err = float(np.sqrt(np.mean((v_ref[tail] - v[tail]) ** 2))) if finite.all() else 0.0
        segments.append(
            {
                "from": start_time,
                "to": b * ts if b < n else float(time[-1]),
                "load_conductance": conductance,
                "spectral_radius": systems[index][4],
                "peak_error": float(np.nanmax(np.abs(error)))
                if np.any(np.isfinite(error))
                else None,
                "last_cycle_error_rms_relative": rms_err / rms_ref if rms_ref > 0 else math.nan,
            }
        )
    return {
        "experiment": experiment.name,
        "time": time,
        "v": v,
        "v_ref": v_ref,
        "i": current,
        "segments": segments,
        "limits_exceeded_at": exceeded,
        "diverged_at": diverged,
    }


def _sampled_loop_plant(config):
    import control as ct

    return ct.c2d(plant_loop(config), config.sample_time, "zoh")


def _figure(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(9, 2.6 * len(results)), sharex=True)
    for ax, result in zip(np.atleast_1d(axes), results, strict=True):
        ax.plot(result["time"], result["v_ref"], "k", lw=0.7, label="v*")
        ax.plot(result["time"], result["v"], lw=0.8, label="v")
        for segment in result["segments"][1:]:
            ax.axvline(segment["from"], color="r", lw=0.6, ls="--")
        ax.set_ylim(-400, 400)
        ax.set_ylabel("V")
        ax.set_title(
            f"{result['experiment']}: the load conductance stepped at the dashed lines",
            fontsize=9,
        )
        ax.legend(loc="upper left", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(results: list[dict]) -> str:
    lines = [
        "# Load steps in process (discrete loop re-discretized per load, state carried over)",
        "",
        "| experiment | from (s) | load (S) | spectral radius | peak abs(v*-v) (V) | "
        "last-cycle error RMS / reference RMS |",
        "|---|---|---|---|---|---|",
    ]
    for result in results:
        for s in result["segments"]:
            peak = "-" if s["peak_error"] is None else f"{s['peak_error']:.4g}"
            lines.append(
                f"| {result['experiment']} | {s['from']:g} | {s['load_conductance']:g} | "
                f"{s['spectral_radius']:.6f} | {peak} | "
                f"{s['last_cycle_error_rms_relative']:.3g} |"
            )
    lines.append("")
    for result in results:
        lines.append(
            f"- {result['experiment']}: protection limits first exceeded at "
            f"{result['limits_exceeded_at']} s; diverged (a state past 1e6) at "
            f"{result['diverged_at']} s."
        )
    return "\n".join(lines) + "\n\n![load steps](load_steps.png)\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m scenario_runner.load_steps --output DIR``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument(
        "experiments", nargs="*", default=["grid_forming_robust", "grid_forming_case_iv"]
    )
    args = parser.parse_args(argv)
    results = []
    for name in args.experiments:
        experiment = load_experiment(name)
        results.append(
            simulate_load_steps(experiment, design_controller_guarded(experiment.controller))
        )
    args.output.mkdir(parents=True, exist_ok=True)
    _figure(results, args.output / "load_steps.png")
    (args.output / "load_steps.md").write_text(_markdown(results))
    summary = [
        {k: r[k] for k in ("experiment", "segments", "limits_exceeded_at", "diverged_at")}
        for r in results
    ]
    (args.output / "load_steps.json").write_text(json.dumps(json_safe(summary), indent=2) + "\n")
    print(_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
