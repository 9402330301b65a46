"""Cost of one control period of each plant implementation, and of the BLAS thread setting.

Prints, for the default LCL grid-following plant at 20 kHz (one sample of delay):

- microseconds per `step` of the averaged `DiscretePlant`;
- microseconds per `step` of the switched `SwitchedPlant` (bipolar PWM at 20 kHz) with its
  sub-interval responses in modal coordinates and by cached matrix exponentials, each with
  and without recording the ripple-resolved waveform (32 points per period);
- the seconds (CPU and wall) of the report's THD repeat of the default experiment
  (`scenario_runner.power_quality.simulated_thd` of ``grid_forming_case_iv`` on the switched
  implementation: the closed loop with the ripple-resolved waveform, then its THD), and
  the microseconds per control sample that makes;
- the time of one verified synthesis of the case IV problem with ``OPENBLAS_NUM_THREADS=1``
  (the packages set it on import) and with the BLAS left to choose its threads, each in a
  fresh process, since the setting only takes effect before numpy loads.

These are the figures the module docstrings used to quote. Run:
``.venv/bin/python benchmarks/bench_plant_step.py [--periods N] [--parts step thd synthesis]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.models import lcl_grid_following_plant
from inverter_plant.parameters import LclParameters
from inverter_plant.switched import SwitchedPlant

#: The figures `main` can print.
PARTS = ("step", "thd", "synthesis")

SYNTHESIS_TIMING = """
import time
from hinf_controller.config import ControllerConfig
from hinf_controller.design import design_controller
design_controller(ControllerConfig())  # imports and caches warm
start = time.perf_counter()
for _ in range(3):
    design_controller(ControllerConfig())
print((time.perf_counter() - start) / 3)
"""


def per_step(plant, periods: int) -> float:
    """Median over 5 runs of the microseconds per `step` along a slowly varying command."""
    commands = 200.0 * np.sin(np.arange(periods) * 2 * np.pi * 60 / 20e3)
    exogenous = np.zeros(plant.model.n_exogenous)
    runs = []
    for _ in range(5):
        plant.reset()
        start = time.perf_counter()
        for command in commands:
            plant.step(np.array([command]), exogenous)
        runs.append((time.perf_counter() - start) / periods * 1e6)
    return float(np.median(runs))


def thd_repeat_seconds(runs: int) -> tuple[float, float, int]:
    """Median CPU and wall seconds of `simulated_thd` on the switched plant, and its samples.

    The design is made (or read from its cache) before the clock starts: only the closed
    loop and the THD analysis are timed.
    """
    from hinf_controller.design import design_controller
    from scenario_runner.experiment import load_experiment
    from scenario_runner.power_quality import simulated_thd

    experiment = load_experiment("grid_forming_case_iv")
    design = design_controller(experiment.controller)
    cpu, wall = [], []
    for _ in range(runs):
        start_cpu, start_wall = time.process_time(), time.perf_counter()
        result = simulated_thd(experiment, design, "switched")
        cpu.append(time.process_time() - start_cpu)
        wall.append(time.perf_counter() - start_wall)
        if result["figures"] is None:
            raise RuntimeError(f"the switched repeat did not finish: {result['notes']}")
    return float(np.median(cpu)), float(np.median(wall)), experiment.timeline.end_sample + 1


def synthesis_seconds(single_thread: bool) -> float:
    env = dict(os.environ)
    env.pop("OPENBLAS_NUM_THREADS", None)
    code = SYNTHESIS_TIMING
    if not single_thread:
        # The packages only set the variable when it is unset: give the BLAS its default.
        env["OPENBLAS_NUM_THREADS"] = str(os.cpu_count() or 1)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000, help="control periods per run")
    parser.add_argument(
        "--parts",
        nargs="+",
        choices=PARTS,
        default=list(PARTS),
        help="which figures to print (default: all)",
    )
    parser.add_argument("--thd-runs", type=int, default=3, help="runs of the THD repeat")
    args = parser.parse_args(argv)
    if "step" in args.parts:
        params = LclParameters()
        model = lcl_grid_following_plant(params)
        ts = params.sample_time
        print(f"one control period, LCL plant at {1 / ts / 1e3:g} kHz, median of 5 runs:")
        averaged = per_step(DiscretePlant(model, ts), args.periods)
        print(f"  {'DiscretePlant (averaged)':<32}{averaged:8.1f} us")
        for method in ("modal", "expm"):
            for record in (False, True):
                plant = SwitchedPlant(
                    model,
                    ts,
                    dc_link_voltage=params.dc_link_voltage,
                    method=method,
                    record_waveform=record,
                )
                label = f"SwitchedPlant {method}" + (" + waveform" if record else "")
                print(f"  {label:<32}{per_step(plant, args.periods):8.1f} us")
    if "thd" in args.parts:
        cpu, wall, samples = thd_repeat_seconds(args.thd_runs)
        print(
            f"switched THD repeat of grid_forming_case_iv ({samples} samples, median of "
            f"{args.thd_runs}): {cpu:.3f} s CPU, {wall:.3f} s wall, "
            f"{cpu / samples * 1e6:.1f} us CPU a sample"
        )
    if "synthesis" in args.parts:
        one = synthesis_seconds(True)
        many = synthesis_seconds(False)
        print(
            f"case IV design: {one * 1e3:.0f} ms with 1 BLAS thread, {many * 1e3:.0f} ms with "
            f"{os.cpu_count()} ({many / one:.1f}x)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
