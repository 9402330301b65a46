"""The study's data files: every record as CSV and JSON, the refined boundaries, the summary;
and the :class:`StudyResult` read back from them, to render ``study.md`` again without
computing anything (``python -m scenario_runner.study.data DIR``)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from inverter_plant.serialization import json_safe
from scenario_runner.study.verdicts import Spec, icov_like, works

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult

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
    "sampled_omega_i",
    "sampled_omega_v",
    "sampled_bandwidth_ratio",
    "sampled_k2_k3_mismatch_below_omega_i",
    "continuous_stable",
    "discrete_stable",
    "discrete_spectral_radius",
    "inner_crossover",
    "inner_phase_margin_deg",
    "inner_gain_margin_db",
    "outer_crossover",
    "outer_phase_margin_deg",
    "outer_gain_margin_db",
    "sampled_inner_phase_margin_deg",
    "sampled_outer_phase_margin_deg",
    "simulated",
    "trip_reason",
    "tracking_settling_cycles",
    "disturbance_settling_cycles",
    "disturbance_peak_relative",
    "set_max_spectral_radius",
    "set_unstable_points",
    "set_points",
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


def _cell(text: str):
    """A value of ``points.csv`` as :func:`write_data` wrote it (empty: None)."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def read_result(directory: Path) -> StudyResult:
    """The :class:`StudyResult` of a study's stored data files, without computing any point.

    ``summary.json`` gives the spec, plan, choice, validation and timings, ``boundaries.json``
    the refined brackets with their records; the sweep and structure records are the plan's
    points (:func:`scenario_runner.study.weight_lines` and the others, which hold each point's
    configuration) completed by their rows of ``points.csv``. The validation runs' recordings
    are not stored, so :func:`write_figures` then leaves ``validation_runs.png`` out.

    Raises
    ------
    ValueError
        When ``points.csv`` does not hold the plan's points.
    """
    from scenario_runner import study

    directory = Path(directory)
    summary = json.loads((directory / "summary.json").read_text())
    boundaries = json.loads((directory / "boundaries.json").read_text())
    plan = study.StudyPlan(
        **{**summary["plan"], "parameters": tuple(summary["plan"]["parameters"])}
    )
    by_line: dict[str, list[dict]] = {}
    with open(directory / "points.csv", newline="") as handle:
        for row in csv.DictReader(handle):
            by_line.setdefault(row["line"], []).append({k: _cell(v) for k, v in row.items()})

    def completed(point: dict, row: dict) -> dict:
        record = {**point, **row}
        if point["method"] == "classical":
            # What the study records for a classical point besides the CSV columns.
            record["icov_omega_i_target"] = point["config"]["icov_omega_i"]
            record["icov_omega_v_target"] = point["config"]["icov_omega_v"]
            options = point.get("options") or {}
            record["resonant_bandwidth"] = float(options.get("resonant_bandwidth", 10.0))
        return record

    def rows_of(name: str, points: list[dict]) -> list[dict]:
        rows = by_line.get(name, [])
        if [p["value"] for p in points] != [r["value"] for r in rows]:
            raise ValueError(f"points.csv does not hold the plan's points of {name!r}")
        return [completed(p, r) for p, r in zip(points, rows, strict=True)]

    planned = dict(study.weight_lines(plan, "continuous"))
    if plan.paper_formulation:
        paper = dataclasses.replace(plan, parameters=("wd_pole",))
        planned.update(study.weight_lines(paper, "continuous", "paper", False))
    if plan.discrete:
        planned.update(study.weight_lines(plan, "discrete"))
    if plan.stability_map:
        planned.update(study.map_lines(plan))
    if plan.classical:
        planned.update(study.classical_lines())
    lines = {name: rows_of(name, points) for name, points in planned.items()}
    structure = []
    for point in study.structure_points():
        (record,) = rows_of(point["line"], [point])
        record["label"] = point["label"]
        structure.append(record)
    return study.StudyResult(
        lines,
        boundaries,
        structure,
        summary["chosen"],
        summary["validation"],
        Spec(**summary["spec"]),
        plan,
        summary["timings"],
    )


def rerender(directory: Path, output: Path | None = None) -> list[Path]:
    """Write ``study.md``, the data files and the figures again from a study's stored data
    (into ``output``, default ``directory``); nothing is synthesized or simulated. The
    companion results beside ``directory`` (``../structured_icov``, ``../paper_plant``) add the
    answer to the paper's question."""
    from scenario_runner.study.answers import companion_results
    from scenario_runner.study.figures import write_figures
    from scenario_runner.study.markdown import study_markdown

    result = read_result(directory)
    output = Path(output or directory)
    paths = write_data(result, output)
    paths += write_figures(result, output / "figures")
    companions = companion_results(Path(directory).resolve().parent)
    (output / "study.md").write_text(study_markdown(result, companions))
    return [*paths, output / "study.md"]


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m scenario_runner.study.data",
        description="Re-render a bandwidth study's study.md, data files and figures from its "
        "stored data (points.csv, boundaries.json, summary.json) without computing any point.",
    )
    parser.add_argument("directory", type=Path, help="the study's output folder")
    parser.add_argument("--output", type=Path, default=None, help="default: the same folder")
    args = parser.parse_args()
    for path in rerender(args.directory, args.output):
        print(path)
