"""Seconds of one design's robustness analysis (``robust_analysis``'s core), per stage.

Designs the experiment's controller once (not counted in the analysis), then runs
:func:`hinf_controller.robust_stability.analyze_robustness` ``--repeat`` times and prints the
total, its CPU time and the stages (mu sweep with its CPU time and LMI solves, worst-case
search with the Monte Carlo, worst-case performance) of each run, with the margin bracket
found and the load averages before and after it (the machine is shared: wall time follows the
load). The target is 30 s per analysis on this machine. Run:
``.venv/bin/python benchmarks/bench_robust_analysis.py [NAME] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hinf_controller import robust_stability  # noqa: E402
from hinf_controller.design import design_controller  # noqa: E402
from hinf_controller.robust_stability import analyze_robustness  # noqa: E402
from scenario_runner.experiment import DEFAULT_EXPERIMENT, load_experiment  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", nargs="?", default=DEFAULT_EXPERIMENT)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--samples", type=int, default=300)
    args = parser.parse_args()
    experiment = load_experiment(args.experiment)
    clock = time.perf_counter()
    design = design_controller(experiment.controller)
    print(f"{experiment.name}: design {time.perf_counter() - clock:.1f} s (not counted)")
    for run in range(args.repeat):
        # The well-posedness bound is cached per set: cleared so every run pays it.
        robust_stability._well_posedness_bounds.cache_clear()
        load_before = os.getloadavg()[0]
        cpu = time.process_time()
        result = analyze_robustness(experiment.controller, design.discrete, n_samples=args.samples)
        cpu = time.process_time() - cpu
        stages = result["per_delay"][0]["seconds"]
        print(
            f"run {run + 1}: analysis {result['seconds']['total']:.1f} s, CPU {cpu:.1f} s "
            f"(mu {stages['mu']:.1f} s, CPU {stages['mu_cpu']:.1f} s, "
            f"{result['mu']['lmi_solves']} LMI solves; worst-case search + Monte Carlo "
            f"N={args.samples} "
            f"{stages['search_and_monte_carlo']:.1f} s, performance "
            f"{result['seconds']['performance']:.1f} s); margin "
            f"[{result['margin_lower']:.4g}, {result['margin_upper']}] (complex bound: "
            f"{result['margin_lower_complex']:.4g}); load average {load_before:.1f} -> "
            f"{os.getloadavg()[0]:.1f}"
        )


if __name__ == "__main__":
    main()
