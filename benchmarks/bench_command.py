"""Wall time of the whole ``run_experiment`` command against one process's imports (not a test).

Measures, in one run of this script, repeated and interleaved (this machine's speed drifts
and other work shares its cores, so each command is compared with the import measured next
to it):

- the reference: a fresh ``python`` process importing rclpy, control, scipy.signal and
  matplotlib, timed inside the process (``perf_counter`` around the imports) and as the
  process's whole wall time;
- the command: ``run_experiment [EXPERIMENT]`` (the three node processes, the default
  experiment unless given) from launch to exit, and the stages its ``summary.md`` reports
  (each process's start-up, discovery, parameters, synthesis, run, report, figures, MCAP).

Prints each repetition, then the minimum and the median of the command, of the import and of
their ratio (the issue's goal: at most 4x), with the 1-minute load average beside each row.
Usage::

    .venv/bin/python benchmarks/bench_command.py [--repeat N] [--composed] [EXPERIMENT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IMPORTS = "rclpy, control, scipy.signal, matplotlib"
_IMPORT_SCRIPT = (
    f"import time\nt = time.perf_counter()\nimport {IMPORTS}\nprint(time.perf_counter() - t)\n"
)


def import_time() -> tuple[float, float]:
    """``(imports s, process wall s)`` of a fresh interpreter importing `IMPORTS`."""
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", _IMPORT_SCRIPT], check=True, capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    return float(out.stdout.strip().splitlines()[-1]), wall


def command_time(experiment: str | None, composed: bool) -> tuple[float, int, dict]:
    """``(wall s, exit code, the report's wall_time stages)`` of one ``run_experiment``."""
    command = [str(Path(sys.executable).parent / "run_experiment")]
    if experiment:
        command.append(experiment)
    if composed:
        command.append("--composed")
    with tempfile.TemporaryDirectory(prefix="bench_command_") as folder:
        report = Path(folder, "report")
        start = time.perf_counter()
        done = subprocess.run(
            [*command, "--report-dir", str(report)],
            capture_output=True,
            text=True,
            timeout=900,
        )
        wall = time.perf_counter() - start
        stages = {}
        metrics = report / "metrics.json"
        if metrics.is_file():
            stages = json.loads(metrics.read_text()).get("wall_time") or {}
        if done.returncode not in (0, 3):
            print(done.stderr[-2000:], file=sys.stderr)
    return wall, done.returncode, stages


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", nargs="?", help="default: run_experiment's default")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--composed", action="store_true", help="run_experiment --composed")
    args = parser.parse_args()
    os.environ.pop("ROS_DOMAIN_ID", None)  # run_experiment claims a free one per run
    print(
        f"run_experiment {args.experiment or '(default)'}{' --composed' if args.composed else ''}"
        f" against `import {IMPORTS}`; {len(os.sched_getaffinity(0))} cores"
    )
    rows = []
    for repetition in range(args.repeat):
        imports, import_wall = import_time()
        wall, code, stages = command_time(args.experiment, args.composed)
        load = os.getloadavg()[0]
        rows.append((wall, imports, import_wall, load))
        shown = ", ".join(f"{k} {v:.2f}" for k, v in stages.items() if k != "samples_per_second")
        print(
            f"[{repetition + 1}] command {wall:6.2f} s (exit {code}), import {imports:.2f} s "
            f"(process {import_wall:.2f} s), ratio {wall / imports:.2f}, load {load:.1f}\n"
            f"    stages (s, from the report): {shown}"
        )
    print(f"{'':<24} {'min':>7} {'median':>7}")
    columns = {
        "command s": [r[0] for r in rows],
        "import s": [r[1] for r in rows],
        "import process s": [r[2] for r in rows],
        "command / import": [r[0] / r[1] for r in rows],
        "load average (1 min)": [r[3] for r in rows],
    }
    for name, values in columns.items():
        print(f"{name:<24} {min(values):7.2f} {statistics.median(values):7.2f}")
    print("goal: command / import at most 4")


if __name__ == "__main__":
    main()
