"""Soak: a long lock-step run through the three node processes (not a test).

Runs the grid-forming case IV experiment stretched to ``--samples`` samples (default
1 000 000, 50 s simulated at 20 kHz) with ``run_experiment``'s placement (the plant and the
controller on one CPU), and prints

- samples lost: the timeline's samples minus the rows in the report (must be 0), and every
  anomaly counter that is not 0;
- each process's resident memory (VmRSS) when the run starts (the first record block is
  spooled) and when it ends (the plant's final event is in), and its peak (VmHWM);
- samples per wall second over the run (the plant's clock, first to last row).

The MCAP file is left out unless ``--mcap`` (3 messages per sample to write after the run).
Usage::

    .venv/bin/python benchmarks/bench_soak.py [--samples N] [--mcap] [--keep DIR]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from scenario_runner.experiment import load_experiment
from scenario_runner.run_experiment import (
    NODES,
    cpu_placement,
    find_params_dir,
    node_command,
    ros_environment,
    scenario_overrides,
    stop_processes,
)
from scenario_runner.scenario_node import FINAL_EVENT_NAME, SPOOL_NAME


def memory_kib(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of a process, KiB (empty when it is gone)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return {}
    found = {}
    for line in lines:
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            found[key] = int(value.split()[0])
    return found


def soak_experiment(folder: Path, samples: int) -> Path:
    source = copy.deepcopy(load_experiment("grid_forming_case_iv").source)
    sample_time = load_experiment("grid_forming_case_iv").sample_time
    source["name"] = "soak"
    source["timeline"]["end_time"] = (samples - 1) * sample_time
    path = folder / "soak.yaml"
    path.write_text(yaml.safe_dump(source, sort_keys=False))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--mcap", action="store_true", help="also write run.mcap")
    parser.add_argument("--keep", help="report folder to keep (default: a temporary one)")
    args = parser.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="soak-"))
    report_dir = Path(args.keep).resolve() if args.keep else work / "report"
    path = soak_experiment(work, args.samples)
    expected = load_experiment(path).timeline.end_sample + 1
    params = find_params_dir()
    env = ros_environment(params_dir=params)
    placement = cpu_placement() or {}
    processes: dict[str, subprocess.Popen] = {}
    memory: dict[str, dict] = {}
    log = open(work / "nodes.log", "w")  # noqa: SIM115 - closed below
    started = time.monotonic()
    try:
        for name, module, params_file in NODES:
            overrides = None
            if name == "scenario_runner":
                overrides = scenario_overrides(str(path), str(report_dir), 3600.0)
                overrides["record_mcap"] = "true" if args.mcap else "false"
            cpus = placement.get(name)
            processes[name] = subprocess.Popen(
                node_command(module, params / params_file, overrides),
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=None if cpus is None else (lambda c=cpus: os.sched_setaffinity(0, c)),
            )
        spool, final = report_dir / SPOOL_NAME, report_dir / FINAL_EVENT_NAME
        scenario = processes["scenario_runner"]
        run_start = run_end = None
        while scenario.poll() is None and time.monotonic() - started < 7200:
            if run_start is None and spool.is_file() and spool.stat().st_size > 1000:
                run_start = time.monotonic()
                memory["start"] = {n: memory_kib(p.pid) for n, p in processes.items()}
            if run_end is None and final.is_file():
                run_end = time.monotonic()
                memory["end"] = {n: memory_kib(p.pid) for n, p in processes.items()}
            time.sleep(0.05)
        code = scenario.wait(600)
    finally:
        stop_processes(processes.values())
        log.close()
    metrics = json.loads((report_dir / "metrics.json").read_text())
    recorded = metrics["samples_recorded"]
    anomalies = {k: v for k, v in metrics["anomalies"].items() if v}
    print(f"soak: {expected} lock-step samples, exit code {code}, status {metrics['status']}")
    print(f"samples lost: {expected - recorded} (recorded {recorded})")
    print(f"anomalies: {anomalies or 'none'}")
    for name in processes:
        start = memory.get("start", {}).get(name, {})
        end = memory.get("end", {}).get(name, {})
        print(
            f"memory {name}: {start.get('VmRSS', 0) / 1024:.0f} MiB at the start, "
            f"{end.get('VmRSS', 0) / 1024:.0f} MiB at the end (peak "
            f"{end.get('VmHWM', 0) / 1024:.0f} MiB)"
        )
    rate = metrics["wall_time"].get("samples_per_second")
    print(
        f"samples per second: {rate:.0f} (plant's clock, first to last row); "
        f"run {metrics['wall_time'].get('run', float('nan')):.1f} s, whole command "
        f"{time.monotonic() - started:.1f} s"
    )
    print(f"report: {report_dir}" if args.keep else f"(logs in {work})")
    return 0 if expected == recorded and not anomalies else 1


if __name__ == "__main__":
    sys.exit(main())
