"""The study's data files: every record as CSV and JSON, the refined boundaries, the summary."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from scenario_runner.study_cache import json_safe
from scenario_runner.study_verdicts import Spec, icov_like, works

if TYPE_CHECKING:
    from scenario_runner.study import StudyResult

RECORD_COLUMNS = (
    "line",
    "method",
    "parameter",
    "value",
    "status",
    "reason",
    "gamma",
    "gamma_sb10ad",
    "true_norm",
    "controller_order",
    "omega_i",
    "omega_v",
    "bandwidth_ratio",
    "omega_i_k3",
    "omega_v_k3",
    "ratio_k3",
    "norm_peak_frequency",
    "k2_k3_mismatch_below_omega_i",
    "k3_over_k2_max",
    "impl_omega_i",
    "impl_omega_v",
    "impl_bandwidth_ratio",
    "impl_k2_k3_mismatch_below_omega_i",
    "continuous_stable",
    "discrete_stable",
    "discrete_spectral_radius",
    "inner_crossover",
    "inner_phase_margin_deg",
    "inner_gain_margin_db",
    "outer_crossover",
    "outer_phase_margin_deg",
    "outer_gain_margin_db",
    "impl_inner_phase_margin_deg",
    "impl_outer_phase_margin_deg",
    "simulated",
    "trip_reason",
    "tracking_settling_cycles",
    "disturbance_settling_cycles",
    "disturbance_peak_relative",
    "works",
    "icov_like",
    "elapsed_s",
    "cached",
    "key",
)


def _flat(record: dict, spec: Spec) -> dict:
    row = {c: record.get(c) for c in RECORD_COLUMNS}
    row["works"] = works(record, spec)
    row["icov_like"] = icov_like(record, spec)
    return row


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}g}"
    return str(value)


def write_data(result: StudyResult, directory: Path) -> list[Path]:
    """``points.csv``/``points.json`` (every record), ``boundaries.json``, ``summary.json``."""
    directory.mkdir(parents=True, exist_ok=True)
    rows = [_flat(r, result.spec) for records in result.lines.values() for r in records]
    rows += [_flat(r, result.spec) for r in result.structure]
    for b in result.boundaries:
        rows += [_flat(r, result.spec) for r in b["evaluations"]]
    paths = [directory / "points.csv", directory / "points.json"]
    with open(paths[0], "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=RECORD_COLUMNS)
        writer.writeheader()
        writer.writerows(json_safe(rows))
    full = {
        "lines": result.lines,
        "structure": result.structure,
    }
    paths[1].write_text(json.dumps(json_safe(full), indent=1, sort_keys=True) + "\n")
    paths.append(directory / "boundaries.json")
    paths[-1].write_text(json.dumps(json_safe(result.boundaries), indent=1) + "\n")
    summary = {
        "spec": asdict(result.spec),
        "plan": asdict(result.plan),
        "timings": result.timings,
        "chosen": result.chosen,
        "validation": [
            {k: v for k, v in e.items() if not k.startswith("_")} for e in result.validation
        ],
    }
    paths.append(directory / "summary.json")
    paths[-1].write_text(json.dumps(json_safe(summary), indent=1) + "\n")
    return paths
