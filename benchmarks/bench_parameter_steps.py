"""Cost of plant-parameter steps: preparing them when a run starts, and per sample after.

Prints, for the grid-forming plant at 20 kHz (one sample of delay, an open-loop bridge
voltage), averaged and switched (bipolar PWM at 20 kHz):

- milliseconds to build a `SampleLoop` without parameter steps and with the three load steps
  of issue 13 (open circuit, 20 ohm, 5 ohm): the difference is the precomputed matrices;
- microseconds per sample (`measurement` + `apply`) of a run without and with those steps,
  interleaved and repeated (median, min-max), since this machine's speed drifts.

Run: ``.venv/bin/python benchmarks/bench_parameter_steps.py [--samples N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.models import grid_forming_plant
from inverter_plant.parameter_events import ParameterStep, step_models
from inverter_plant.parameters import LclParameters
from inverter_plant.protection import ProtectionLimits
from inverter_plant.sample_loop import SampleLoop
from inverter_plant.switched import SwitchedPlant

PARAMETERS = LclParameters()
TS = PARAMETERS.sample_time


def build(implementation: str, samples: int, with_steps: bool) -> SampleLoop:
    model = grid_forming_plant(PARAMETERS)
    steps = (
        [
            ParameterStep(samples // 2, "load_conductance", 0.0),
            ParameterStep(samples * 7 // 10, "load_conductance", 0.05),
            ParameterStep(samples * 8 // 10, "load_conductance", 0.2),
        ]
        if with_steps
        else []
    )
    signals = [SignalStep(0, "v_ref", 150.0, 60.0), SignalStep(0, "i_d", 5.0, 60.0)]
    timeline = Timeline(model.exogenous_inputs, TS, signals, samples - 1, steps)
    if implementation == "averaged":
        plant = DiscretePlant(model, TS, 1)
    else:
        plant = SwitchedPlant(model, TS, 1, dc_link_voltage=PARAMETERS.dc_link_voltage)
    models = step_models("grid_forming", "physical", PARAMETERS, timeline.parameter_steps)
    limits = ProtectionLimits(over_current=1e6, over_voltage=1e6)
    return SampleLoop(model, timeline, limits, 1, plant=plant, step_models=models)


def per_sample(loop: SampleLoop, controls: np.ndarray) -> float:
    start = time.perf_counter()
    count = 0
    while not loop.finished:
        k, _ = loop.measurement()
        loop.apply(controls[k : k + 1])
        count += 1
    return (time.perf_counter() - start) / count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    k = np.arange(args.samples)
    controls = 180.0 * np.sin(2 * np.pi * 60.0 * k * TS)
    for implementation in ("averaged", "switched"):
        builds: dict[bool, list[float]] = {False: [], True: []}
        steps: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(args.repeat):
            for with_steps in (False, True):
                start = time.perf_counter()
                loop = build(implementation, args.samples, with_steps)
                builds[with_steps].append(time.perf_counter() - start)
                steps[with_steps].append(per_sample(loop, controls))
        for with_steps in (False, True):
            label = "3 load steps" if with_steps else "no steps    "
            b, s = builds[with_steps], steps[with_steps]
            print(
                f"{implementation:8s} {label}: build {1e3 * statistics.median(b):7.2f} ms "
                f"({1e3 * min(b):.2f}-{1e3 * max(b):.2f}), per sample "
                f"{1e6 * statistics.median(s):6.2f} us ({1e6 * min(s):.2f}-{1e6 * max(s):.2f})"
            )


if __name__ == "__main__":
    main()
