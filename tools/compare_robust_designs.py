"""Measure candidate robust designs (issue 13 item 5) side by side.

Each candidate is ``grid_forming_robust``'s controller with some fields changed, given as a
JSON mapping on the command line. For each: gamma, the ICOV reading (omega_i, omega_v), the
largest spectral radius over the default set grown by a few scales (vertices, axis points and
seeded Monte Carlo points), the worst-case search's first destabilizing scale (the margin's
upper bound), the Table I verdict ("works") and whether the load steps finish. ``--lower``
adds the mu lower bound (``analyze_robustness`` with 60 Monte Carlo points; minutes a design
with the real-mu bound).

Usage::

    .venv/bin/python tools/compare_robust_designs.py '{}' '{"noise_weight": 1e-3}' [--lower]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np

from hinf_controller.design import design_controller
from hinf_controller.robust_stability import (
    SampledLoop,
    analyze_robustness,
    monte_carlo,
    worst_case_search,
)
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import load_experiment
from scenario_runner.study.evaluation import icov_reading, run_fields
from scenario_runner.study.verdicts import works

SCALES = (1.0, 1.25, 1.5, 1.75, 1.9, 1.95)


def scaled_set_radius(loop: SampledLoop, delay: int, scale: float, n_samples: int = 48) -> float:
    """Largest spectral radius at the centre, vertices, axis points and Monte Carlo points of
    the set grown by ``scale``."""
    n = loop.n_parameters
    corners = [np.array(c) for c in itertools.product((-scale, scale), repeat=n)]
    axes = [scale * s * np.eye(n)[i] for i in range(n) for s in (-1.0, 1.0)]
    radii = [loop.spectral_radius(p, delay) for p in [np.zeros(n), *corners, *axes]]
    radii += list(monte_carlo(loop, delay, n_samples, 0, scale)[1])
    return float(max(radii))


def evaluate(changes: dict, lower: bool) -> dict:
    experiment = load_experiment("grid_forming_robust").with_controller(**changes)
    started = time.perf_counter()
    design = design_controller(experiment.controller)
    row = {"changes": changes, "design_seconds": time.perf_counter() - started}
    row["gamma"] = design.synthesis.gamma
    row["nominal_radius"] = design.discrete_spectral_radius
    reading = icov_reading(design.discrete, experiment.controller.parameters)
    row["omega_i"], row["omega_v"] = reading["omega_i"], reading["omega_v"]
    loop = SampledLoop(experiment.controller, design.discrete)
    delay = experiment.controller.computation_delay_samples
    row["set_radius"] = {s: scaled_set_radius(loop, delay, s) for s in SCALES}
    unstable_scales = [s for s, radius in row["set_radius"].items() if radius >= 1.0]
    row["grid_first_unstable_scale"] = min(unstable_scales, default=None)
    limit = loop.physical_limit() * 0.999
    points, _ = monte_carlo(loop, delay, 100, 0)
    worst = worst_case_search(loop, delay, samples=points, max_scale=min(limit, 3.0))
    row["upper"] = worst.scale if worst.unstable else None
    row["searched_to"] = worst.searched_to
    record = {"status": "ok", "discrete_stable": design.discrete_stable}
    record.update(run_fields(experiment, simulate(experiment, design)))
    row["table_i_works"] = works(record)
    row["tracking_settling_cycles"] = record["tracking_settling_cycles"]
    row["disturbance_settling_cycles"] = record["disturbance_settling_cycles"]
    row["disturbance_peak_relative"] = record["disturbance_peak_relative"]
    steps = load_experiment("grid_forming_load_steps").with_controller(**changes)
    recording = simulate(steps, design)
    row["load_steps_trip"] = recording.trip_reason
    if lower:
        result = analyze_robustness(experiment.controller, design.discrete, n_samples=60)
        row["lower"] = result["margin_lower"]
        row["analysis_upper"] = result["margin_upper"]
        row["disk_margin"] = result["disk_margins"].get("disk_margin")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidates", nargs="+", help="JSON mappings of controller fields")
    parser.add_argument("--lower", action="store_true", help="also the mu lower bound")
    args = parser.parse_args()
    for text in args.candidates:
        try:
            row = evaluate(json.loads(text), args.lower)
        except Exception as exc:  # a candidate that fails is a result too
            row = {"changes": text, "error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps(row, default=lambda v: None if v is None else str(v)), flush=True)


if __name__ == "__main__":
    main()
