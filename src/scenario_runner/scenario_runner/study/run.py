"""The whole study: sweeps, boundaries, the chosen design and its validation through ROS."""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hinf_controller.config import ControllerConfig
from scenario_runner.point_cache import point_key
from scenario_runner.study.boundaries import refine_line, smallest_ratio
from scenario_runner.study.evaluation import (
    _run_experiment,
    design_point,
    run_fields,
    seeded_config,
)
from scenario_runner.study.plan import (
    StudyPlan,
    classical_lines,
    map_lines,
    structure_points,
    weight_lines,
)
from scenario_runner.study.points import cache_identity
from scenario_runner.study.runner import StudyRunner
from scenario_runner.study.verdicts import (
    Spec,
    acceptable,
    acceptable_over_set,
    works,
)

# ---------------------------------------------------------------------------------------------
# The whole study
# ---------------------------------------------------------------------------------------------


@dataclass
class StudyResult:
    """Everything the study measured (what ``study.md`` and the figures are made from)."""

    lines: dict[str, list[dict]]
    boundaries: list[dict]
    structure: list[dict]
    chosen: dict
    validation: list[dict]
    spec: Spec
    plan: StudyPlan
    timings: dict


def run_study(
    runner: StudyRunner,
    plan: StudyPlan = StudyPlan(),  # noqa: B008 - a frozen dataclass
    spec: Spec = Spec(),  # noqa: B008 - a frozen dataclass
    validate: bool = True,
    ros_directory: Path | None = None,
) -> StudyResult:
    """Run the sweeps, refine the boundaries, pick the smallest working ratio, validate it."""
    start = time.perf_counter()
    timings = {}
    lines = {}
    lines.update(runner.run_lines(weight_lines(plan, "continuous"), "continuous sweeps"))
    timings["continuous_sweeps_s"] = time.perf_counter() - start
    if plan.paper_formulation:
        mark = time.perf_counter()
        paper = weight_lines(replace(plan, parameters=("wd_pole",)), "continuous", "paper", False)
        lines.update(runner.run_lines(paper, "paper formulation"))
        timings["paper_formulation_s"] = time.perf_counter() - mark
    if plan.discrete:
        mark = time.perf_counter()
        lines.update(runner.run_lines(weight_lines(plan, "discrete"), "discrete synthesis"))
        timings["discrete_sweeps_s"] = time.perf_counter() - mark
    if plan.stability_map:
        mark = time.perf_counter()
        lines.update(runner.run_lines(map_lines(plan), "stability map"))
        timings["stability_map_s"] = time.perf_counter() - mark
    if plan.classical:
        mark = time.perf_counter()
        lines.update(runner.run_lines(classical_lines(), "classical ICOV"))
        timings["classical_s"] = time.perf_counter() - mark
    mark = time.perf_counter()
    structure = runner.evaluate_many([(p, None) for p in structure_points()], "structure")
    for point, record in zip(structure_points(), structure, strict=True):
        record["label"] = point["label"]
    timings["structure_s"] = time.perf_counter() - mark

    mark = time.perf_counter()
    boundaries = []
    refinable = [
        name
        for name in lines
        if name.startswith(("continuous/physical/", "discrete/physical/", "classical/"))
    ]
    for name in refinable:
        for boundary in refine_line(runner, lines[name], spec, plan):
            boundaries.append(boundary)
    timings["bisection_s"] = time.perf_counter() - mark

    chosen = {}
    for method in ("continuous", "discrete"):
        pool = [r for n, rs in lines.items() if n.startswith(f"{method}/physical/") for r in rs]
        pool += [
            r
            for b in boundaries
            if b["method"] == method
            for r in (b["good"], b["bad"], *b["evaluations"])
        ]
        for key in ("bandwidth_ratio", "sampled_bandwidth_ratio"):
            best = smallest_ratio(pool, spec, key)
            chosen[f"{method}/{key}"] = best
            chosen[f"{method}/{key}/over_set"] = smallest_ratio(
                pool, spec, key, acceptable_over_set
            )
        chosen[f"{method}/boundaries"] = [
            {
                "line": b["line"],
                "predicate": b["predicate"],
                "good": b["good"],
                "bad": b["bad"],
            }
            for b in boundaries
            if b["method"] == method
        ]
    classical = [r for n, rs in lines.items() if n.startswith("classical/") for r in rs]
    for name, verdict in (("", acceptable), ("/over_set", acceptable_over_set)):
        chosen[f"classical/bandwidth_ratio{name}"] = smallest_ratio(
            classical, spec, "bandwidth_ratio", verdict
        )
    validation = []
    if validate:
        mark = time.perf_counter()
        validation = validate_choice(chosen, boundaries, lines, spec, ros_directory)
        timings["validation_s"] = time.perf_counter() - mark
    timings["total_s"] = time.perf_counter() - start
    timings["points_computed"] = runner.computed
    timings["cache_hits"] = runner.cache.hits
    return StudyResult(lines, boundaries, structure, chosen, validation, spec, plan, timings)


def _neighbours(chosen: dict, boundaries: list[dict], lines: dict) -> list[tuple[str, dict]]:
    """The chosen design, the point just beyond its boundary and its grid neighbour."""
    out = [("chosen", chosen)]
    for b in boundaries:
        if b["good"].get("key") == chosen.get("key"):
            out.append(("beyond the boundary", b["bad"]))
            break
    line = lines.get(chosen.get("line", "").replace(" (bisection)", ""), [])
    values = [r for r in line if r.get("status") == "ok"]
    if values:
        beyond = out[1][1]["value"] if len(out) > 1 else None
        others = [
            r
            for r in values
            if r["value"] != chosen["value"]
            and (beyond is None or (r["value"] - chosen["value"]) * (beyond - chosen["value"]) < 0)
        ]
        if others:
            nearest = min(others, key=lambda r: abs(math.log10(r["value"] / chosen["value"])))
            out.append(("grid neighbour inside", nearest))
    return out


def run_design(point: dict, seed: float | None):
    """Rebuild a point's sampled design in this process (for validation runs)."""
    return design_point(point, seed)[1]


def run_through_ros(record: dict, directory: Path, timeout: float = 900.0):
    """Run a design's experiment through the three ROS 2 node processes
    (:func:`scenario_runner.run_experiment.main`); ``(recording, experiment, fields)``.

    The experiment file written to ``directory`` carries the point's full controller
    configuration (a discrete-synthesis point's with ``synthesis_domain: discrete``), with the
    gamma search started where the record's was (its ``seed_gamma``): the controller node
    designs the record's controller itself, to the bit.

    Raises
    ------
    RuntimeError
        When the run wrote no samples.
    """
    import yaml

    from scenario_runner import run_experiment
    from scenario_runner.closed_loop import Recording
    from scenario_runner.experiment import load_experiment, resolve_experiment_path

    directory.mkdir(parents=True, exist_ok=True)
    content = yaml.safe_load(resolve_experiment_path(record["experiment"]).read_text())
    recorded = ControllerConfig.from_mapping(record["config"])
    if record["method"] == "discrete":  # as the sweep designs it (evaluation._discrete_point)
        recorded = recorded.replace(synthesis_domain="discrete")
    config = seeded_config(recorded, record.get("seed_gamma")).as_dict()
    slug = f"study_{point_key(cache_identity(record))[:12]}"
    content["name"] = slug
    content["plant"] = {
        **(content.get("plant") or {}),
        "kind": config.pop("plant"),
        "formulation": config.pop("formulation"),
        "parameters": config.pop("plant_parameters") or {},
    }
    content["controller"] = config
    path = directory / f"{slug}.yaml"
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    report = directory / slug
    code = run_experiment.main([str(path), "--report-dir", str(report), "--timeout", str(timeout)])
    samples = report / "samples.csv"
    if not samples.is_file():
        raise RuntimeError(f"run_experiment exited {code} without samples in {report}")
    experiment = load_experiment(path)
    metrics_file = report / "metrics.json"
    trip, extra = None, {}
    if metrics_file.is_file():
        report_metrics = json.loads(metrics_file.read_text())
        if report_metrics.get("status") != "finished":
            trip = (
                report_metrics.get("trip_reason")
                or report_metrics.get("failure_reason")
                or str(report_metrics.get("status"))
            )
        extra = {
            "ros_status": report_metrics.get("status"),
            "ros_gamma": (report_metrics.get("design") or {}).get("gamma"),
            "ros_wall_time": report_metrics.get("wall_time"),
        }
    recording = Recording.from_csv(samples, trip)
    return recording, experiment, {**run_fields(experiment, recording), **extra}


def validate_choice(
    chosen: dict, boundaries, lines, spec: Spec, ros_directory: Path | None = None
) -> list[dict]:
    """Run the chosen designs and their neighbours again and record what the runs show.

    With ``ros_directory`` the designs run through the ROS 2 node processes
    (:func:`run_through_ros`, experiment files and reports in that folder); otherwise in
    process (:func:`scenario_runner.closed_loop.simulate`).
    """
    results = []
    runs = []
    for method in ("continuous", "discrete"):
        best = chosen.get(f"{method}/bandwidth_ratio")
        if best:
            runs += [(method, role, r) for role, r in _neighbours(best, boundaries, lines)]
    for b in boundaries:
        if b["method"] == "continuous" and b["predicate"] == "works":
            runs += [("continuous", f"works boundary, {side}", b[side]) for side in ("good", "bad")]
    for method, role, record in runs:
        entry = {
            "method": method,
            "role": role,
            "line": record.get("line"),
            "value": record["value"],
        }
        entry.update(
            {
                k: record.get(k)
                for k in (
                    "bandwidth_ratio",
                    "sampled_bandwidth_ratio",
                    "gamma",
                    "discrete_stable",
                    "discrete_spectral_radius",
                )
            }
        )
        try:
            ros = ros_directory is not None
            if ros:
                recording, experiment, fields = run_through_ros(record, ros_directory)
            else:
                design = run_design(record, record.get("seed_gamma"))
                config = ControllerConfig.from_mapping(record["config"])
                recording, experiment, fields = _run_experiment(record, config, design)
            entry.update(
                {
                    "runner": "ROS 2 nodes (run_experiment)" if ros else "in process (simulate)",
                    "trip_reason": fields["trip_reason"],
                    "tracking_settling_cycles": fields["tracking_settling_cycles"],
                    "disturbance_settling_cycles": fields["disturbance_settling_cycles"],
                    "disturbance_peak_relative": fields["disturbance_peak_relative"],
                    "works": works({**record, **fields}, spec),
                    **{k: v for k, v in fields.items() if k.startswith("ros_")},
                    "max_abs_error": float(
                        np.max(np.abs(recording.column("v_ref") - recording.column("v")))
                    ),
                }
            )
            entry["_recording"] = recording
            entry["_experiment"] = experiment
        except Exception as exc:  # noqa: BLE001 - recorded
            entry["error"] = f"{type(exc).__name__}: {exc}"
        results.append(entry)
    return results
