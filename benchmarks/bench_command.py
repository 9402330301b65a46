"""Wall time of the whole ``run_experiment`` command against one process's imports (not a test).

Measures, in one run of this script, repeated and interleaved (this machine's speed drifts
and other work shares its cores, so each command is compared with the import measured next
to it):

- the reference: a fresh ``python`` process importing rclpy, control, scipy.signal and
  matplotlib, timed inside the process (``perf_counter`` around the imports) and as the
  process's whole wall time;
- the command: ``run_experiment [EXPERIMENT]`` (the three node processes, the default
  experiment unless given) from launch to exit, and the stages its ``summary.md`` reports
  (each process's start-up, discovery, parameters, synthesis, run, report, figures, MCAP),
  twice: cold (an empty cache folder, so the controller synthesizes and the report computes
  its robustness analysis, design figures and THD repeats) and warm (the folder the cold run
  filled: the controller reads its design from the design cache, the report its analysis and
  preparation from the reports' cache; both say so).

Each command's CPU is that of every process it started, down to the report's children and
their forkserver (this process is their child subreaper, so that the ones that outlive their
parent are reaped here and counted); divided by the cores, it is the least wall time the
command could take if it kept every core busy from launch to exit (``CPU floor``). Beside it,
the CPU-seconds the cores this process may use stood idle while the command ran (``/proc/stat``
sampled every 0.1 s; the whole machine's, so another process's work is not counted as idle),
in all and in each quarter of the command's wall time: where the command waits on one core.

Prints each repetition, then a table of the minimum and the median of each command, of the
import and of their ratios (the issue's goal: at most 4x), and the 1-minute load average.
Usage::

    .venv/bin/python benchmarks/bench_command.py [--repeat N] [--composed] [EXPERIMENT]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from scenario_runner.report_cache import CACHE_ENV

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


#: ``prctl`` option: orphaned descendants are re-parented to this process, not to init.
PR_SET_CHILD_SUBREAPER = 36


def adopt_orphans() -> bool:
    """Make this process the subreaper of its descendants (Linux); False if refused."""
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0


def children_cpu() -> float:
    """User + system CPU seconds of the reaped descendants so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def reap_descendants(timeout: float = 30.0) -> bool:
    """Wait for every descendant left (e.g. a forkserver tearing down); False on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return True
        if pid == 0:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)


def idle_ticks(cpus: set[int]) -> int:
    """Idle and I/O-wait clock ticks of `cpus` since boot (``/proc/stat``)."""
    total = 0
    with open("/proc/stat") as stat:
        for line in stat:
            name, *fields = line.split()
            if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
                total += int(fields[3]) + int(fields[4])
    return total


class IdleSampler:
    """Samples the idle ticks of this process's CPUs every `period` s in a thread, from
    :meth:`start` to :meth:`stop`."""

    def __init__(self, period: float = 0.1):
        self.cpus = os.sched_getaffinity(0)
        self.period = period
        self.samples: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while True:
            self.samples.append((time.perf_counter(), idle_ticks(self.cpus)))
            if self._stop.wait(self.period):
                break

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.samples.append((time.perf_counter(), idle_ticks(self.cpus)))

    def idle_seconds(self, parts: int = 4) -> tuple[float, list[float]]:
        """``(idle CPU-seconds in all, in each of `parts` equal parts of the time)``."""
        tick = os.sysconf("SC_CLK_TCK")
        (t0, first), (t1, last) = self.samples[0], self.samples[-1]
        edges = [t0 + (t1 - t0) * k / parts for k in range(parts + 1)]

        def at(when: float) -> float:  # idle ticks at `when`, linear between samples
            for (ta, a), (tb, b) in zip(self.samples, self.samples[1:], strict=False):
                if ta <= when <= tb:
                    return a if tb == ta else a + (b - a) * (when - ta) / (tb - ta)
            return last

        return (last - first) / tick, [
            (at(b) - at(a)) / tick for a, b in zip(edges, edges[1:], strict=False)
        ]


def command_time(
    experiment: str | None, composed: bool, cache: str
) -> tuple[float, int, dict, dict, dict, float, tuple[float, list[float]]]:
    """``(wall s, exit code, the report's wall_time stages, its robustness entry, its design
    summary, CPU s of all its processes, idle CPU-seconds in all and by quarter)`` of one
    ``run_experiment`` with the cache in folder `cache` (NaN CPU if a descendant outlived it
    by more than 30 s)."""
    command = [str(Path(sys.executable).parent / "run_experiment")]
    if experiment:
        command.append(experiment)
    if composed:
        command.append("--composed")
    with tempfile.TemporaryDirectory(prefix="bench_command_") as folder:
        report = Path(folder, "report")
        cpu = children_cpu()
        sampler = IdleSampler()
        sampler.start()
        start = time.perf_counter()
        done = subprocess.run(
            [*command, "--report-dir", str(report)],
            capture_output=True,
            text=True,
            timeout=900,
            env={**os.environ, CACHE_ENV: cache},
        )
        wall = time.perf_counter() - start
        sampler.stop()
        cpu = children_cpu() - cpu if reap_descendants() else math.nan
        stages, robustness, design = {}, {}, {}
        metrics = report / "metrics.json"
        if metrics.is_file():
            content = json.loads(metrics.read_text())
            stages = content.get("wall_time") or {}
            robustness = content.get("robustness") or {}
            design = content.get("design") or {}
        if done.returncode not in (0, 3):
            print(done.stderr[-2000:], file=sys.stderr)
    return wall, done.returncode, stages, robustness, design, cpu, sampler.idle_seconds()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", nargs="?", help="default: run_experiment's default")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--composed", action="store_true", help="run_experiment --composed")
    args = parser.parse_args()
    os.environ.pop("ROS_DOMAIN_ID", None)  # run_experiment claims a free one per run
    cores = len(os.sched_getaffinity(0))
    if not adopt_orphans():
        print("(not a subreaper here: the CPU figures miss processes that outlive their parent)")
    print(
        f"run_experiment {args.experiment or '(default)'}{' --composed' if args.composed else ''}"
        f" against `import {IMPORTS}`; {cores} cores, load "
        f"{os.getloadavg()[0]:.1f}"
    )
    rows = []
    for repetition in range(args.repeat):
        imports, import_wall = import_time()
        row = {"import s": imports, "import process s": import_wall}
        with tempfile.TemporaryDirectory(prefix="bench_command_cache_") as cache:
            for kind in ("cold", "warm"):
                wall, code, stages, robustness, design, cpu, idle = command_time(
                    args.experiment, args.composed, cache
                )
                row[f"{kind} command s"] = wall
                row[f"{kind} / import"] = wall / imports
                row[f"{kind} CPU s"] = cpu
                row[f"{kind} CPU floor / import"] = cpu / cores / imports
                row[f"{kind} idle CPU s"] = idle[0]
                seconds = robustness.get("seconds") or {}
                print(
                    f"[{repetition + 1}] {kind}: command {wall:6.2f} s (exit {code}), import "
                    f"{imports:.2f} s (process {import_wall:.2f} s), ratio {wall / imports:.2f}, "
                    f"CPU {cpu:.2f} s (on {cores} cores at least {cpu / cores:.2f} s, "
                    f"{cpu / cores / imports:.2f}x the import), idle {idle[0]:.2f} CPU-s "
                    f"(by quarter: {', '.join(f'{x:.2f}' for x in idle[1])}), "
                    f"load {os.getloadavg()[0]:.1f}; robustness analysis "
                    f"{'read from the cache' if robustness.get('cached') else 'computed'} "
                    f"({seconds.get('analysis', float('nan')):.2f} s when computed); design "
                    f"from the {design.get('design_source', '?')}\n"
                    f"    stages (s, from the report): "
                    + ", ".join(f"{k} {v:.3g}" for k, v in stages.items() if not _rate(k))
                    + "\n    loop: "
                    + ", ".join(f"{k} {v:.4g}" for k, v in stages.items() if _rate(k))
                )
        row["load average (1 min)"] = os.getloadavg()[0]
        rows.append(row)
    print(f"\n{'':<24} {'min':>7} {'median':>7}  repetitions")
    for name in rows[0]:
        values = [r[name] for r in rows]
        each = ", ".join(f"{v:.2f}" for v in values)
        print(f"{name:<24} {min(values):7.2f} {statistics.median(values):7.2f}  {each}")
    print("goal: command / import at most 4")


def _rate(stage: str) -> bool:
    """The loop's figures among the report's stages (not seconds of a stage)."""
    return stage.startswith("samples_per_second") or stage == "cpu_per_sample"


if __name__ == "__main__":
    main()
