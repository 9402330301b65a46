"""Speed-up of the sweep engine with 2 dask workers over 1, on the bandwidth study's quick grid.

The points are those of ``bandwidth_study --quick``'s sweep lines (no cache, no bisection):

- ``--subset continuous`` (default): the continuous-synthesis weight sweeps in the physical
  formulation, each point synthesized, checked and run through the Table I experiment
  (52 points, chained along their lines as the study does);
- ``--subset sweeps``: every sweep line of the quick plan (also the paper formulation, the
  direct discrete synthesis and the classical ICOV lines).

``--chains N`` (default 4, 24 points) keeps the first N chains of 6 points of those lines (0:
all), so that a run finishes on a loaded machine; ``--budget S`` (default 1800) starts no new
configuration once that many seconds have passed, and the figures of the configurations done
are printed as each ends and at the end. Each configuration runs on a fresh local cluster; its
start and one warm-up point per worker (the workers import the study, their guarded children
start) are timed apart from the sweep. With ``--serial`` the same points in this process
(``workers=0``, no child processes) are timed too. Run::

    .venv/bin/python benchmarks/bench_sweep.py [--subset sweeps] [--chains N] [--repeat N]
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


def first_chains(lines: dict[str, list[dict]], count: int) -> dict[str, list[dict]]:
    """The first `count` chains (of ``CHUNK_SIZE`` points) of the lines, each a line of its
    own, full chains first so that 2 workers get equal shares (0: every chain)."""
    chains = {}
    for name, points in lines.items():
        for begin in range(0, len(points), study.CHUNK_SIZE):
            chains[f"{name} [{begin}:]"] = points[begin : begin + study.CHUNK_SIZE]
    keep = sorted(chains, key=lambda name: -len(chains[name]))  # stable: full chains first
    keep = keep[:count] if count else list(chains)
    return {name: chains[name] for name in keep}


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


NAMES = {
    0: "in process (workers=0)",
    1: "local cluster, 1 worker",
    2: "local cluster, 2 workers",
}


def report(results: dict[int, list[tuple[float, float, int, float]]], count: int) -> None:
    """The figures of the configurations done so far."""
    print(
        f"{'configuration':<28} {'runs':>4} {'start-up s':>10} {'sweep s':>9} {'points/s':>9} "
        f"{'failed':>7} {'load':>5}"
    )
    medians = {}
    for workers, runs in results.items():
        if not runs:
            continue
        startup = statistics.median(r[0] for r in runs)
        sweep = statistics.median(r[1] for r in runs)
        medians[workers] = sweep
        low, high = min(r[1] for r in runs), max(r[1] for r in runs)
        spread = f" (min {low:.1f}, max {high:.1f})" if len(runs) > 1 else ""
        print(
            f"{NAMES[workers]:<28} {len(runs):4d} {startup:10.1f} {sweep:9.1f} "
            f"{count / sweep:9.2f} {max(r[2] for r in runs):7d} {max(r[3] for r in runs):5.1f}"
            f"{spread}"
        )
    if 1 in medians and 2 in medians:
        rounds = min(len(results[1]), len(results[2]))
        print(
            f"speed-up of 2 workers over 1: {medians[1] / medians[2]:.2f}x "
            f"(medians, {rounds} rounds)"
        )
        ratios = [one[1] / two[1] for one, two in zip(results[1], results[2], strict=False)]
        print("  per round (same round, interleaved): " + ", ".join(f"{r:.2f}x" for r in ratios))
    if 0 in medians and 1 in medians:
        print(f"1 worker against in process: {medians[0] / medians[1]:.2f}x")
    print(
        "load: 1-minute load average at the end of the configuration's last run; above the "
        "number of cores, other work shares them and the speed-up says little about 2 cores.",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subset", choices=("continuous", "sweeps"), default="continuous")
    parser.add_argument("--chains", type=int, default=4, help="first N chains of 6 (0: all)")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of (1 worker, 2 workers)")
    parser.add_argument(
        "--budget", type=float, default=1800.0, help="s; no new configuration after"
    )
    parser.add_argument("--serial", action="store_true", help="also the in-process run")
    args = parser.parse_args()
    lines = first_chains(quick_lines(args.subset), args.chains)
    count = sum(len(points) for points in lines.values())
    print(
        f"bandwidth_study --quick, subset '{args.subset}': {count} points in {len(lines)} chains, "
        f"{len(os.sched_getaffinity(0))} cores, load {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    began = time.perf_counter()
    results: dict[int, list[tuple[float, float, int, float]]] = {0: [], 1: [], 2: []}
    plan = ([0] if args.serial else []) + [1, 2] * args.repeat  # interleaved: speed drifts
    for workers in plan:
        if time.perf_counter() - began > args.budget:
            print(f"budget of {args.budget:g} s spent: the remaining configurations not run")
            break
        results[workers].append(timed(lines, workers))
        startup, sweep, failed, load = results[workers][-1]
        print(
            f"done: {NAMES[workers]}: start-up {startup:.1f} s, sweep {sweep:.1f} s, "
            f"{failed} failed, load {load:.1f}",
            flush=True,
        )
    report(results, count)


if __name__ == "__main__":
    main()
