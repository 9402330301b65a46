"""Syntheses per second on the grid-forming case IV problem along a sweep of the Wd pole.

Compares, in one run and on the same points:

- ``control.hinfsyn`` as it is (SB10AD from gamma = 1e100, no verification);
- the project's verified synthesis (``hinf_controller.synthesis.synthesize``) cold (the gamma
  bracket starts at 1 with factor 2) and with SB10AD's estimate reported beside it (what the
  design pipeline does);
- the same verified synthesis seeded with the neighbour's gamma along the sweep (what the
  bandwidth study does: the bracket starts at the neighbour's gamma with factor 1.05);
- the whole study point (synthesis, ICOV reading, discretization, discrete stability with the
  delay; no Table I run) through :class:`scenario_runner.study.StudyRunner`;

each serial and on a pool of two worker processes (the sweep is cut into chunks; a chunk keeps
its seeds). Run: ``.venv/bin/python benchmarks/bench_synthesis.py [--points N]``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import control as ct  # noqa: E402
import numpy as np  # noqa: E402

from hinf_controller.generalized_plant import build_generalized_plant  # noqa: E402
from hinf_controller.synthesis import SynthesisOptions, synthesize  # noqa: E402
from scenario_runner import study  # noqa: E402

CHUNK = study.CHUNK_SIZE


def problems(values):
    """Generalized plants of the case IV weights with the Wd pole at each value."""
    out = []
    for value in values:
        config = study.ControllerConfig.from_mapping(study.make_point("wd_pole", value)["config"])
        out.append(build_generalized_plant(config.plant_model(), config.weights(), 1e-5))
    return out


def run_chunk(method: str, values: list[float]) -> int:
    """Synthesize a chunk of the sweep; returns how many syntheses were done."""
    seed = None
    for gp in problems(values):
        if method == "hinfsyn":
            ct.hinfsyn(gp.system, gp.n_measurements, gp.n_controls)
        elif method == "verified, cold":
            synthesize(gp, SynthesisOptions())
        elif method == "verified, cold + SB10AD":
            synthesize(gp, SynthesisOptions(sb10ad_estimate=True))
        elif method == "verified, seeded":
            options = SynthesisOptions()
            if seed is not None:
                options = SynthesisOptions(initial_gamma=seed, bracket_factor=1.05)
            seed = synthesize(gp, options).gamma
        else:
            raise ValueError(method)
    return len(values)


def chunks(values):
    return [list(values[i : i + CHUNK]) for i in range(0, len(values), CHUNK)]


def timed_serial(method, values) -> float:
    start = time.perf_counter()
    count = sum(run_chunk(method, c) for c in chunks(values))
    return count / (time.perf_counter() - start)


def timed_parallel(pool, method, values) -> float:
    start = time.perf_counter()
    count = sum(pool.map(run_chunk, [method] * len(chunks(values)), chunks(values)))
    return count / (time.perf_counter() - start)


def study_points(values, workers) -> float:
    lines = {
        "bench": [study.make_point("wd_pole", v, line="bench", simulate_run=False) for v in values]
    }
    with study.StudyRunner(None, workers=workers, timeout=120) as runner:
        # Start every worker (each imports the study once) before timing.
        runner.run_lines({f"warm {k}": [p] for k, p in enumerate(lines["bench"][: workers or 1])})
        start = time.perf_counter()
        runner.run_lines(lines)
        return len(values) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=24, help="points of the Wd-pole sweep")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    values = list(np.logspace(-2, 5, args.points))
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["control", "slycot", "scipy.linalg"])
    methods = ("hinfsyn", "verified, cold", "verified, cold + SB10AD", "verified, seeded")
    rows = []
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        list(pool.map(run_chunk, ["hinfsyn"] * args.workers, [values[:1]] * args.workers))
        for method in methods:
            serial = timed_serial(method, values)
            parallel = timed_parallel(pool, method, values)
            rows.append((method, serial, parallel))
    rows.append(
        (
            "study point (design + checks)",
            study_points(values, 0),
            study_points(values, args.workers),
        )
    )
    base = rows[0][1]
    print(f"{args.points} points along the Wd pole (1e-2 .. 1e5 rad/s), {os.cpu_count()} cores")
    print(
        f"{'method':<32} {'serial /s':>10} {'parallel /s':>12} {'par/ser':>8} "
        f"{'serial vs hinfsyn':>18} {'parallel vs hinfsyn':>20}"
    )
    for method, serial, parallel in rows:
        print(
            f"{method:<32} {serial:10.2f} {parallel:12.2f} {parallel / serial:8.2f} "
            f"{serial / base:17.2f}x {parallel / base:19.2f}x"
        )
    print(
        "hinfsyn does no verification; 'verified' checks every controller (stable closed loop, "
        "norm by AB13DD and a dense sweep, within gamma). 'vs hinfsyn': over serial "
        "control.hinfsyn measured in this run."
    )


if __name__ == "__main__":
    main()
