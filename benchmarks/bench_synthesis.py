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

each serial (the syntheses interleaved point by point, so that the machine's drifting speed
hits every method alike) and on a pool of two worker processes (the sweep is cut into chunks; a
chunk keeps its seeds). Run: ``.venv/bin/python benchmarks/bench_synthesis.py [--points N]``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import control as ct  # noqa: E402
import numpy as np  # noqa: E402

from hinf_controller.config import ControllerConfig  # noqa: E402
from hinf_controller.generalized_plant import build_generalized_plant  # noqa: E402
from hinf_controller.synthesis import SynthesisOptions, synthesize  # noqa: E402
from scenario_runner import study  # noqa: E402

CHUNK = study.CHUNK_SIZE


def problems(values):
    """Generalized plants of the case IV weights with the Wd pole at each value."""
    out = []
    for value in values:
        config = ControllerConfig.from_mapping(study.make_point("wd_pole", value)["config"])
        out.append(build_generalized_plant(config.plant_model(), config.weights(), 1e-5))
    return out


METHODS = ("hinfsyn", "verified, cold", "verified, cold + SB10AD", "verified, seeded")


def synthesize_one(method: str, gp, seed: float | None) -> float | None:
    """One synthesis by `method`; returns the seed for the next point of the chunk."""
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
        return synthesize(gp, options).gamma
    else:
        raise ValueError(method)
    return None


def run_chunk(method: str, values: list[float]) -> int:
    """Synthesize a chunk of the sweep; returns how many syntheses were done."""
    seed = None
    for gp in problems(values):
        seed = synthesize_one(method, gp, seed)
    return len(values)


def chunks(values):
    return [list(values[i : i + CHUNK]) for i in range(0, len(values), CHUNK)]


def timed_serial(values) -> dict[str, list[float]]:
    """Seconds per point of every method, the methods interleaved point by point (so that the
    machine's drifting speed hits them alike); seeds pass along a chunk as in the study."""
    seconds: dict[str, list[float]] = {method: [] for method in METHODS}
    for chunk in chunks(values):
        seeds: dict[str, float | None] = dict.fromkeys(METHODS)
        for gp in problems(chunk):
            for method in METHODS:
                start = time.perf_counter()
                seeds[method] = synthesize_one(method, gp, seeds[method])
                seconds[method].append(time.perf_counter() - start)
    return seconds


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
    rows = []
    run_chunk("hinfsyn", values[:1])  # imports and first LAPACK calls, before timing
    seconds = timed_serial(values)
    reference = np.asarray(seconds["hinfsyn"])
    with ProcessPoolExecutor(args.workers, mp_context=context) as pool:
        list(pool.map(run_chunk, ["hinfsyn"] * args.workers, [values[:1]] * args.workers))
        for method in METHODS:
            serial = len(values) / sum(seconds[method])
            per_point = float(np.median(reference / np.asarray(seconds[method])))
            parallel = timed_parallel(pool, method, values)
            rows.append((method, serial, parallel, per_point))
    rows.append(
        (
            "study point (design + checks)",
            study_points(values, 0),
            study_points(values, args.workers),
            math.nan,
        )
    )
    base = rows[0][1]
    print(f"{args.points} points along the Wd pole (1e-2 .. 1e5 rad/s), {os.cpu_count()} cores")
    print(
        f"{'method':<30} {'serial /s':>9} {'parallel /s':>11} {'par/ser':>7} "
        f"{'serial vs hinfsyn':>17} {'per point (median)':>18} {'parallel vs hinfsyn':>19}"
    )
    for method, serial, parallel, per_point in rows:
        per_point_text = f"{per_point:17.2f}x" if math.isfinite(per_point) else f"{'-':>18}"
        print(
            f"{method:<30} {serial:9.2f} {parallel:11.2f} {parallel / serial:7.2f} "
            f"{serial / base:16.2f}x {per_point_text} {parallel / base:18.2f}x"
        )
    print(
        "hinfsyn does no verification; 'verified' checks every controller (stable closed loop, "
        "norm by AB13DD and a dense sweep, within gamma). Serial: the methods interleaved point "
        "by point; 'vs hinfsyn': over serial control.hinfsyn of this run; 'per point': median "
        "over the points of hinfsyn's time over the method's time on the same point."
    )


if __name__ == "__main__":
    main()
