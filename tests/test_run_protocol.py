"""Pieces of the run protocol without ROS processes: the record spool a dead scenario leaves,
the report written from it, exit codes, short reasons, deadline counts."""

from __future__ import annotations

import json

import numpy as np
from rclpy.serialization import serialize_message

from inverter_plant.cdr_codec import RecordBlock
from inverter_plant.plant_node import DeadlineMisses
from inverter_plant.ros_messages import short_text
from scenario_runner.experiment import experiment_from_mapping, load_experiment
from scenario_runner.outcome import ANOMALOUS, EXIT_CODES, FAILED, FINISHED, TRIPPED, RunOutcome
from scenario_runner.scenario_node import RecordSpool, report_from_spool, stream_layout


def short_experiment():
    source = load_experiment("grid_forming_case_iv").source
    source = json.loads(json.dumps(source))
    source["timeline"]["end_time"] = 0.01  # 201 samples
    source["timeline"]["events"] = source["timeline"]["events"][:1]
    return experiment_from_mapping(source, "short")


def test_a_dead_scenario_s_spool_gives_a_report_of_its_complete_blocks(tmp_path):
    experiment = short_experiment()
    names = stream_layout(experiment, "run-x").record_names
    spool = RecordSpool(tmp_path / "record.spool", {"run_id": "run-x", "experiment": "short"})
    block = RecordBlock(names, capacity=50)
    rows = np.arange(120 * len(names), dtype=float).reshape(120, len(names))
    rows[:, 0] = np.arange(120)
    for k, row in enumerate(rows):
        if block.add(row, 1000.0 + k):
            spool.add(serialize_message(block.message()))
    spool.add(serialize_message(block.message()))  # the last 20 rows
    spool.close()
    # A kill in the middle of writing a block: the block cut short is dropped.
    data = (tmp_path / "record.spool").read_bytes()
    (tmp_path / "record.spool").write_bytes(data[:-100])
    header, blocks = RecordSpool.read(tmp_path / "record.spool")
    assert header == {"run_id": "run-x", "experiment": "short"} and len(blocks) == 2

    report_dir = tmp_path / "report"
    report_dir.mkdir()
    (report_dir / "record.spool").write_bytes(data[:-100])
    reason = "scenario_runner (pid 7) was killed by SIGKILL during the run"
    report_from_spool(report_dir, experiment, report_dir / "record.spool", reason)
    metrics = json.loads((report_dir / "metrics.json").read_text())
    assert metrics["status"] == FAILED and metrics["failure_reason"] == reason
    assert metrics["run_id"] == "run-x" and metrics["samples_recorded"] == 100
    assert "SIGKILL" in (report_dir / "summary.md").read_text()
    assert not (report_dir / "record.spool").exists()
    samples = np.loadtxt(report_dir / "samples.csv", delimiter=",", skiprows=1)
    assert np.array_equal(samples, rows[:100])


def test_exit_codes_by_outcome():
    assert {s: RunOutcome(s).exit_code for s in (FINISHED, TRIPPED, ANOMALOUS, FAILED)} == {
        FINISHED: 0,
        TRIPPED: 1,
        ANOMALOUS: 3,
        FAILED: 4,
    }
    assert set(EXIT_CODES.values()) == {0, 1, 3, 4}


def test_reasons_stay_short():
    assert short_text("x" * 1000) == "x" * 299 + "…"
    assert short_text("short") == "short"


def test_deadline_misses_count_each_sample_once():
    misses = DeadlineMisses("hold")
    misses.late(4, 0.001)
    misses.late(4, 0.003)  # the same sample, seen again later
    misses.late(5, 0.002)
    misses.late(4, 0.010)  # sample 4's control arrived at last
    assert misses.as_dict() == {"policy": "hold", "missed": 2, "worst_lateness_s": 0.010}


_STOPPED_CHILD = """
import pathlib, signal, sys, time
mine, other, code = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), int(sys.argv[3])
def on_int(*_):
    mine.write_text("INT")
    deadline = time.monotonic() + 20
    while not other.exists() and time.monotonic() < deadline:  # the other got its SIGINT too
        time.sleep(0.01)
    sys.exit(code if other.exists() else 9)
signal.signal(signal.SIGINT, on_int)
if len(sys.argv) > 4:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(int(sys.argv[4])))
print("ready", flush=True)
while True:
    time.sleep(0.1)
"""


def test_stop_processes_signals_every_process_before_waiting_and_escalates(tmp_path):
    import subprocess
    import sys

    from scenario_runner.run_experiment import stop_processes

    a, b = tmp_path / "a", tmp_path / "b"
    # Each child exits (3 and 4) only once both have their SIGINT: stopping them one after
    # the other would leave the first waiting for the second, past its grace.
    children = [
        subprocess.Popen(
            [sys.executable, "-c", _STOPPED_CHILD, str(mine), str(other), str(code)],
            stdout=subprocess.PIPE,
            text=True,
        )
        for mine, other, code in ((a, b, 3), (b, a, 4))
    ]
    stubborn = subprocess.Popen(  # ignores SIGINT: SIGTERM ends it with 5
        [
            sys.executable,
            "-c",
            _STOPPED_CHILD,
            str(tmp_path / "c"),
            str(tmp_path / "never"),
            "0",
            "5",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    for process in (*children, stubborn):
        assert process.stdout.readline().strip() == "ready"
    codes = stop_processes([*children, stubborn], grace=(3.0, 10.0))
    assert codes[:2] == [3, 4]
    assert codes[2] == 5 and (tmp_path / "c").read_text() == "INT"


def test_the_exit_watch_returns_when_the_process_ends_and_reaps_it():
    import subprocess
    import sys
    import time

    from scenario_runner.run_experiment import ExitWatch

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"])
    watch = ExitWatch(child)
    try:
        assert watch.wait(0.01) is False  # still running: the timeout
        started = time.monotonic()
        assert watch.wait(60.0) is True
        assert time.monotonic() - started < 30.0  # at its end, not at the timeout
        assert child.returncode == 0
        assert watch.wait(0.01) is True  # ended: at once, also later
    finally:
        watch.close()
        child.kill()
        child.wait(5)


def test_a_process_start_is_the_kernels_unless_the_program_was_executed_later(monkeypatch):
    """A fresh interpreter's start is before its imports (by its start-up, well within the
    gap); a process that ran something else for longer first (a shell's last command run in
    its own process) starts at this module's import."""
    import subprocess
    import sys
    import time

    from inverter_plant import process_clock

    probe = (
        "from inverter_plant import process_clock as c; print(c._IMPORTED - c.process_started())"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    assert 0.0 < float(done.stdout) < process_clock.EXEC_GAP
    later = time.time() + process_clock.EXEC_GAP + 5.0
    monkeypatch.setattr(process_clock, "_IMPORTED", later)
    assert process_clock.process_started() == later
