"""The paper's Table II, recomputed: ``table2`` prints it beside the paper's values.

For each case (I-IV: ``Wu`` = 1 or ``0.01(s/100+1)/(s/1e6+1)``, ``Wd`` = 1 or
``1/(s/3147+1)``, the same ``Ws``) and each formulation (``physical``: ``u = v_inv``;
``paper``: ``u := v_inv - v``) it synthesizes the controller with a verified gamma, reads its
ICOV structure, checks continuous and discrete (one-sample delay) stability, and runs the
paper's Table I experiment in process to answer "does the simulation work?": the run ends
without a trip and the voltage settles within the tolerance after every step. The column
"robustly stable over the default set" is :func:`hinf_controller.margins.set_verdict`
of the sampled loop's margin bracket over the default operating set
(:func:`hinf_controller.robust_stability.analyze_robustness`, :data:`ROBUSTNESS_SAMPLES` Monte
Carlo points, seed 0).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from hinf_controller.design import DesignError, design_controller_guarded
from hinf_controller.margins import set_verdict
from hinf_controller.robust_stability import analyze_robustness
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import load_experiment
from scenario_runner.metrics import experiment_metrics
from scenario_runner.progress import ProgressLine

WU_CASES = {"1": "1", "lead": "0.01*(s/100+1)/(s/1e6+1)"}
WD_CASES = {"1": "1", "lowpass": "1/(s/3147+1)"}


@dataclass(frozen=True)
class PaperCase:
    """A row of the paper's Table II, with the paper's own results."""

    name: str
    control_weight: str
    disturbance_weight: str
    paper_ratio: str
    paper_simulation_works: bool
    paper_gamma: float


PAPER_CASES = (
    PaperCase("I", WU_CASES["1"], WD_CASES["1"], "~1e-2", False, 6.2828),
    PaperCase("II", WU_CASES["lead"], WD_CASES["1"], "~1", False, 4.9437),
    PaperCase("III", WU_CASES["1"], WD_CASES["lowpass"], "~1e3", True, 4.566),
    PaperCase("IV", WU_CASES["lead"], WD_CASES["lowpass"], "~1e3", True, 2.395),
)
FORMULATIONS = ("physical", "paper")
COLUMNS = (
    "case",
    "formulation",
    "gamma",
    "gamma_sb10ad",
    "paper_gamma",
    "controller_order",
    "omega_i",
    "omega_v",
    "bandwidth_ratio",
    "paper_ratio",
    "k2_k3_mismatch",
    "continuous_stable",
    "discrete_stable",
    "simulation_works",
    "paper_simulation_works",
    "max_settling_cycles",
    "margin_lower",
    "margin_upper",
    "robustly_stable_over_default_set",
    "note",
)
#: Monte Carlo points of each row's robustness analysis (seed 0).
ROBUSTNESS_SAMPLES = 100


def robust_column(margin_lower: float | None, margin_upper: float | None) -> str:
    """The "robustly stable over the default set" cell: ``yes``, ``no``, or ``undecided``
    with the bracket (``-``: no destabilizing point found).

    Examples
    --------
    >>> robust_column(1.2, None), robust_column(0.17, 0.34), robust_column(0.13, 1.8)
    ('yes', 'no', 'undecided [0.13, 1.8]')
    """
    verdict = set_verdict(margin_lower, margin_upper)
    if verdict != "undecided":
        return verdict
    lower = "-" if margin_lower is None else f"{margin_lower:.3g}"
    upper = "-" if margin_upper is None else f"{margin_upper:.3g}"
    return f"undecided [{lower}, {upper}]"


def table2_row(case: PaperCase, formulation: str, experiment_name: str) -> dict:
    """Synthesize, analyze and run one case; failures become a row with a note."""
    experiment = load_experiment(experiment_name).with_controller(
        formulation=formulation,
        control_weight=case.control_weight,
        disturbance_weight=case.disturbance_weight,
    )
    row = {
        "case": case.name,
        "formulation": formulation,
        "paper_gamma": case.paper_gamma,
        "paper_ratio": case.paper_ratio,
        "paper_simulation_works": case.paper_simulation_works,
        "note": "",
    }
    try:
        design = design_controller_guarded(experiment.controller)
    except DesignError as exc:
        row["note"] = f"synthesis failed: {exc}"
        return row
    summary = design.summary()
    recording = simulate(experiment, design)
    metrics = experiment_metrics(experiment, recording)
    cycles = [m.settling_cycles for m in metrics]
    works = recording.trip_reason is None and all(math.isfinite(c) for c in cycles)
    row.update(
        gamma=summary["gamma"],
        gamma_sb10ad=summary["gamma_sb10ad"],
        controller_order=summary["controller_order"],
        omega_i=summary["omega_i"],
        omega_v=summary["omega_v"],
        bandwidth_ratio=summary["bandwidth_ratio"],
        k2_k3_mismatch=summary["k2_k3_mismatch_below_omega_i"],
        continuous_stable=summary["continuous_stable"],
        discrete_stable=summary["discrete_stable"],
        simulation_works=works,
        max_settling_cycles=max(cycles) if cycles else math.nan,
        note=recording.trip_reason or "",
    )
    try:
        robustness = analyze_robustness(
            experiment.controller, design.discrete, n_samples=ROBUSTNESS_SAMPLES, seed=0
        )
    except Exception as exc:  # noqa: BLE001 - the row keeps its other figures, with why
        row["note"] = f"{row['note']}; robustness analysis failed: {exc}".lstrip("; ")
        return row
    row.update(
        margin_lower=robustness["margin_lower"],
        margin_upper=robustness["margin_upper"],
        robustly_stable_over_default_set=robust_column(
            robustness["margin_lower"], robustness["margin_upper"]
        ),
    )
    return row


def compute_table2(experiment_name: str = "grid_forming_case_iv") -> list[dict]:
    """Every case in both formulations (progress on a terminal)."""
    progress = ProgressLine()
    jobs = [(case, formulation) for formulation in FORMULATIONS for case in PAPER_CASES]
    rows = []
    for done, (case, formulation) in enumerate(jobs):
        progress.show(f"table2: {done}/{len(jobs)} designed and run", force=True)
        rows.append(table2_row(case, formulation, experiment_name))
    progress.show(f"table2: {len(jobs)}/{len(jobs)} designed and run", force=True)
    progress.close()
    return rows


def _format(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    # A cell's own pipes (trip reasons such as "|i_inv| = 75 A") must not split the row.
    return "" if value is None else str(value).replace("|", "\\|")


def markdown_table(rows: list[dict]) -> str:
    """The rows as a Markdown table in :data:`COLUMNS` order."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        lines.append("| " + " | ".join(_format(row.get(c)) for c in COLUMNS) + " |")
    return "\n".join(lines)


def write_table2(rows: list[dict], directory: Path) -> None:
    """``table2.md``, ``table2.csv`` and ``table2.json`` in a directory."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "table2.md").write_text(markdown_table(rows) + "\n")
    with open(directory / "table2.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    (directory / "table2.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Command line: ``table2 [--output DIR]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, help="also write table2.{md,csv,json} here")
    parser.add_argument("--experiment", default="grid_forming_case_iv")
    args = parser.parse_args(argv)
    rows = compute_table2(args.experiment)
    print(markdown_table(rows))
    if args.output:
        write_table2(rows, args.output)
        print(f"written to {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
