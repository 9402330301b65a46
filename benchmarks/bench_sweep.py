"""Speed-up of the sweep engine with 2 dask workers over 1, on the bandwidth study's quick grid.

The points are those of ``bandwidth_study --quick``'s sweep lines (no cache, no bisection):

- ``--subset continuous`` (default): the continuous-synthesis weight sweeps in the physical
  formulation, each point synthesized, checked and run through the Table I experiment
  (52 points, chained along their lines as the study does);
- ``--subset sweeps``: every sweep line of the quick plan (also the paper formulation, the
  direct discrete synthesis and the classical ICOV lines).

Each configuration runs on a fresh local cluster; its start and one warm-up point per worker
(the workers import the study, their guarded children start) are timed apart from the sweep.
For reference, the same points in this process (``workers=0``, no child processes) are timed
too. Run: ``.venv/bin/python benchmarks/bench_sweep.py [--subset sweeps] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from scenario_runner import study  # noqa: E402


def quick_lines(subset: str) -> dict[str, list[dict]]:
    plan = study.StudyPlan.quick()
    lines = study.weight_lines(plan, "continuous")
    if subset == "sweeps":
        paper = dataclasses.replace(plan, parameters=("wd_pole",))
        lines.update(study.weight_lines(paper, "continuous", "paper", False))
        lines.update(study.weight_lines(plan, "discrete"))
        lines.update(study.classical_lines())
    return lines


def timed(lines: dict[str, list[dict]], workers: int) -> tuple[float, float, int, float]:
    """``(start-up s, sweep s, failed points, load)`` of the lines on ``workers`` (0: in
    process); ``load`` is the machine's 1-minute load average at the end (other work on the
    cores shows there)."""
    start = time.perf_counter()
    with study.StudyRunner(None, workers=workers, timeout=300) as runner:
        if workers:
            # Start the cluster and warm every worker (imports, guarded child) on points that
            # are not part of the timed sweep.
            warm = [study.make_point("wd_pole", 1e9 + k, simulate_run=False) for k in range(2)]
            runner.run_lines({f"warm {k}": [p] for k, p in enumerate(warm[:workers])})
        ready = time.perf_counter()
        records = runner.run_lines(lines)
        end = time.perf_counter()
    failed = sum(r["status"] != "ok" for rs in records.values() for r in rs)
    return ready - start, end - ready, failed, os.getloadavg()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subset", choices=("continuous", "sweeps"), default="continuous")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of (1 worker, 2 workers)")
    parser.add_argument("--no-serial", action="store_true", help="skip the in-process run")
    args = parser.parse_args()
    lines = quick_lines(args.subset)
    count = sum(len(points) for points in lines.values())
    chains = sum(-(-len(points) // study.CHUNK_SIZE) for points in lines.values())
    print(
        f"bandwidth_study --quick, subset '{args.subset}': {count} points in {chains} chains, "
        f"{len(os.sched_getaffinity(0))} cores"
    )
    results: dict[int, list[tuple[float, float, int, float]]] = {0: [], 1: [], 2: []}
    if not args.no_serial:
        results[0].append(timed(lines, 0))
    for _ in range(args.repeat):
        for workers in (1, 2):  # interleaved: this machine's speed drifts
            results[workers].append(timed(lines, workers))
    print(
        f"{'configuration':<28} {'start-up s':>10} {'sweep s':>9} {'points/s':>9} {'failed':>7} "
        f"{'load':>5}"
    )
    names = {
        0: "in process (workers=0)",
        1: "local cluster, 1 worker",
        2: "local cluster, 2 workers",
    }
    medians = {}
    for workers, runs in results.items():
        if not runs:
            continue
        startup = statistics.median(r[0] for r in runs)
        sweep = statistics.median(r[1] for r in runs)
        medians[workers] = sweep
        low, high = min(r[1] for r in runs), max(r[1] for r in runs)
        spread = f" ({low:.1f}-{high:.1f})" if len(runs) > 1 else ""
        print(
            f"{names[workers]:<28} {startup:10.1f} {sweep:9.1f} {count / sweep:9.2f} "
            f"{max(r[2] for r in runs):7d} {max(r[3] for r in runs):5.1f}{spread}"
        )
    speedup = medians[1] / medians[2]
    print(f"speed-up of 2 workers over 1: {speedup:.2f}x (medians of {args.repeat} rounds)")
    if 0 in medians:
        print(f"1 worker against in process: {medians[0] / medians[1]:.2f}x")
    print(
        "load: 1-minute load average at the end of the configuration's last run; above the "
        "number of cores, other work shares them and the speed-up says little about 2 cores."
    )


if __name__ == "__main__":
    main()
