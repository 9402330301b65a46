"""The recomputed Table II: one real row (case IV, physical formulation), its formatting and
its files.

The row is computed once per module (a guarded synthesis in a child process and a 0.5 s run);
its figures are checked against an in-process design and run of the same configuration.
"""

import copy
import csv
import json
import math
import re

import pytest
import yaml

from hinf_controller.design import design_controller
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import EXPERIMENTS_DIR, load_experiment
from scenario_runner.metrics import segment_metrics
from scenario_runner.table2 import (
    COLUMNS,
    PAPER_CASES,
    markdown_table,
    table2_row,
    write_table2,
)

CASE_IV = next(case for case in PAPER_CASES if case.name == "IV")
EXPERIMENT = "grid_forming_case_iv"


@pytest.fixture(scope="module")
def row():
    return table2_row(CASE_IV, "physical", EXPERIMENT)


@pytest.fixture(scope="module")
def failed_row(tmp_path_factory):
    """A row whose synthesis fails: the case IV file without sensor noise (D21 rank)."""
    content = yaml.safe_load((EXPERIMENTS_DIR / f"{EXPERIMENT}.yaml").read_text())
    content = copy.deepcopy(content)
    content["controller"]["noise_weight"] = 0.0
    path = tmp_path_factory.mktemp("noiseless") / "noiseless.yaml"
    path.write_text(yaml.safe_dump(content))
    return table2_row(PAPER_CASES[0], "paper", str(path))


def same(a, b) -> bool:
    """Equal values, nan equal to nan, and of the same kind (True is not 1)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return type(a) is type(b) and a == b


def test_case_iv_row_is_verified_and_works(row):
    assert set(row) == set(COLUMNS)
    assert row["case"] == "IV" and row["formulation"] == "physical"
    assert row["paper_gamma"] == CASE_IV.paper_gamma
    assert row["paper_simulation_works"] is CASE_IV.paper_simulation_works
    assert row["note"] == ""
    assert math.isfinite(row["gamma"]) and row["gamma"] > 0
    assert row["gamma"] >= row["gamma_sb10ad"]
    assert row["continuous_stable"] is True and row["discrete_stable"] is True
    assert row["simulation_works"] is True
    assert math.isfinite(row["max_settling_cycles"])
    assert row["bandwidth_ratio"] == pytest.approx(row["omega_i"] / row["omega_v"], rel=1e-12)


def test_case_iv_row_agrees_with_an_in_process_design_and_run(row):
    experiment = load_experiment(EXPERIMENT).with_controller(
        formulation="physical",
        control_weight=CASE_IV.control_weight,
        disturbance_weight=CASE_IV.disturbance_weight,
    )
    design = design_controller(experiment.controller)
    summary = design.summary()
    # The reported gamma is verified: the closed loop's own norm is within it.
    assert summary["true_norm"] <= row["gamma"] * 1.01
    assert row["gamma"] == pytest.approx(summary["gamma"], rel=1e-9)
    assert row["controller_order"] == summary["controller_order"]
    assert row["omega_i"] == pytest.approx(summary["omega_i"], rel=1e-9)
    assert row["omega_v"] == pytest.approx(summary["omega_v"], rel=1e-9)
    assert row["k2_k3_mismatch"] == pytest.approx(
        summary["k2_k3_mismatch_below_omega_i"], rel=1e-9, abs=1e-12
    )
    recording = simulate(experiment, design)
    assert recording.trip_reason is None
    metrics = segment_metrics(
        recording.time,
        recording.column("v_ref"),
        recording.column("v"),
        experiment.boundaries(),
        experiment.timeline.end_sample * experiment.sample_time,
        60.0,
        experiment.tolerance,
    )
    assert len(metrics) == 3
    assert row["max_settling_cycles"] == pytest.approx(
        max(m.settling_cycles for m in metrics), rel=1e-9
    )


def test_a_failed_synthesis_becomes_a_row_with_the_reason(failed_row):
    assert failed_row["case"] == "I" and failed_row["formulation"] == "paper"
    assert failed_row["note"].startswith("synthesis failed: SynthesisError")
    assert "D21" in failed_row["note"]
    assert "gamma" not in failed_row and "simulation_works" not in failed_row


def cells(line: str) -> list[str]:
    """The cells of a Markdown table line (split on unescaped pipes)."""
    assert line.startswith("|") and line.endswith("|")
    return [cell.strip() for cell in re.split(r"(?<!\\)\|", line[1:-1])]


def test_markdown_table_has_a_header_and_one_line_per_row(row, failed_row):
    lines = markdown_table([row, failed_row]).splitlines()
    assert len(lines) == 2 + 2
    assert cells(lines[0]) == list(COLUMNS)
    assert all(set(cell) == {"-"} for cell in cells(lines[1]))
    assert len(cells(lines[1])) == len(COLUMNS)
    first = dict(zip(COLUMNS, cells(lines[2]), strict=True))
    assert first["case"] == "IV" and first["formulation"] == "physical"
    assert first["simulation_works"] == "yes" and first["discrete_stable"] == "yes"
    assert first["paper_ratio"] == CASE_IV.paper_ratio
    assert float(first["gamma"]) == pytest.approx(row["gamma"], rel=5e-4)  # 4 significant
    assert int(first["controller_order"]) == row["controller_order"]
    second = dict(zip(COLUMNS, cells(lines[3]), strict=True))
    assert second["gamma"] == "" and second["simulation_works"] == ""
    assert second["paper_simulation_works"] == "no"
    assert second["note"].startswith("synthesis failed")


def test_markdown_table_keeps_its_columns_with_a_trip_note():
    line = markdown_table([{"case": "I", "note": "over-current: |i_inv| = 75.3 A > 60 A"}])
    assert len(cells(line.splitlines()[2])) == len(COLUMNS)


def test_write_table2_files_read_back_with_the_same_values(row, failed_row, tmp_path):
    rows = [row, failed_row]
    directory = tmp_path / "nested" / "out"
    write_table2(rows, directory)
    assert sorted(p.name for p in directory.iterdir()) == [
        "table2.csv",
        "table2.json",
        "table2.md",
    ]
    assert (directory / "table2.md").read_text() == markdown_table(rows) + "\n"

    back = json.loads((directory / "table2.json").read_text())
    assert len(back) == len(rows)
    for original, loaded in zip(rows, back, strict=True):
        assert set(loaded) == set(original)
        for key, value in original.items():
            assert same(float(value) if isinstance(value, float) else value, loaded[key]), key

    with open(directory / "table2.csv", newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == COLUMNS
        read = list(reader)
    assert len(read) == len(rows)
    for original, loaded in zip(rows, read, strict=True):
        for column in COLUMNS:
            text = loaded[column]
            if column not in original:
                assert text == ""
                continue
            value = original[column]
            if isinstance(value, bool):
                assert text == str(value)
            elif isinstance(value, int):
                assert int(text) == value
            elif isinstance(value, float):
                assert same(float(text), float(value)), column  # full precision
            else:
                assert text == value
