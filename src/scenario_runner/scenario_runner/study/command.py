"""The ``bandwidth_study`` command."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from scenario_runner.point_cache import PointCache
from scenario_runner.progress import SweepProgress
from scenario_runner.study.data import write_data
from scenario_runner.study.figures import write_figures
from scenario_runner.study.markdown import study_markdown
from scenario_runner.study.plan import StudyPlan
from scenario_runner.study.run import run_study
from scenario_runner.study.runner import StudyRunner
from scenario_runner.study.verdicts import (
    Spec,
)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bandwidth_study --output DIR [--cache DIR] [--workers N | --scheduler
    ADDRESS] [--quick]``."""
    parser = argparse.ArgumentParser(
        prog="bandwidth_study", description=__doc__.splitlines()[0].rstrip(",")
    )
    parser.add_argument("--output", type=Path, default=Path("bandwidth_study"))
    parser.add_argument(
        "--cache", type=Path, default=None, help="point cache (default: OUTPUT/cache)"
    )
    parser.add_argument("--no-cache", action="store_true", help="compute every point again")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of the local dask cluster (default: one per core; 0: all in "
        "this process, no time limit)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running dask scheduler (tcp://host:port) whose workers evaluate the points",
    )
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per point")
    parser.add_argument("--quick", action="store_true", help="2 points a decade, no map")
    parser.add_argument("--per-decade", type=int, default=None)
    parser.add_argument("--no-validation", action="store_true")
    parser.add_argument(
        "--ros",
        action="store_true",
        help="validation runs of the continuous designs through the ROS 2 nodes "
        "(run_experiment; reports in OUTPUT/ros_runs)",
    )
    parser.add_argument("--settle-cycles", type=float, default=Spec.settle_cycles)
    parser.add_argument("--disturbance-peak", type=float, default=Spec.disturbance_peak)
    parser.add_argument("--icov-mismatch", type=float, default=Spec.icov_mismatch)
    args = parser.parse_args(argv)
    plan = StudyPlan.quick() if args.quick else StudyPlan()
    if args.per_decade:
        plan = replace(plan, per_decade=args.per_decade)
    spec = Spec(args.settle_cycles, args.disturbance_peak, args.icov_mismatch)
    cache = PointCache(None if args.no_cache else (args.cache or args.output / "cache"))
    if args.workers is not None and args.workers < 0:
        parser.error("--workers must be 0 or more")
    progress = SweepProgress()
    with StudyRunner(cache, args.workers, args.timeout, progress, args.scheduler) as runner:
        result = run_study(
            runner,
            plan,
            spec,
            validate=not args.no_validation,
            ros_directory=(args.output / "ros_runs").resolve() if args.ros else None,
        )
    progress.close()
    args.output.mkdir(parents=True, exist_ok=True)
    write_data(result, args.output)
    write_figures(result, args.output / "figures")
    (args.output / "study.md").write_text(study_markdown(result))
    t = result.timings
    print(
        f"bandwidth_study: {t['points_computed']} points computed, {t['cache_hits']} from the "
        f"cache, {t['total_s']:.1f} s; wrote {args.output / 'study.md'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
