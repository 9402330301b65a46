"""Warm in-process CPU cost of each piece of a lock-step sample, in microseconds (not a test).

The lock-step loop's per-sample Python, without ROS: what the plant node's control callback
and the controller node's measurement callback do between their publishes, on the core's
objects (the experiment's `SampleLoop`, its `DiscreteController`, the `NamedArray` codecs and
the `RecordBlock` of the nodes). Prints:

- each piece's median CPU microseconds per call (each piece called `--calls` times in a row,
  median of `--repeat` repetitions): the plant's model products (measurement, signals, step),
  the protection check, a finite check, the sample loop's `measurement` and `apply`, the
  record row, the codec (encode, read, sample index), the controller's step;
- the total: a whole sample as the two callbacks run it (the plant reads the control,
  applies it, records the row, reads the next measurement and encodes it; the controller
  reads it, checks it, steps and encodes the control), median microseconds per sample over
  `--repeat` runs of the experiment, and the samples per second that Python alone allows;
  and the same sample as composed mode computes it (the measurement and the control handed
  over as arrays: no codec), the two interleaved.

Every figure is CPU time of this thread (``time.thread_time``), which other work on the
machine moves less than wall time (cache and frequency effects remain).

Run: ``.venv/bin/python benchmarks/bench_sample_path.py [--experiment NAME] [--repeat N]``.
The pieces overlap (``SampleLoop.apply`` contains the signals, the protection check and the
step): compare a piece with itself across versions, and the total with the total.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

from hinf_controller.design import design_controller
from inverter_plant.cdr_codec import NamedArray, RecordBlock
from inverter_plant.protection import TripCheck
from inverter_plant.ros_names import RECORD_BLOCK_ROWS
from inverter_plant.sample_loop import SampleLoop
from scenario_runner.experiment import load_experiment


def _loop(experiment) -> SampleLoop:
    plant = experiment.build_plant()
    return SampleLoop(
        plant.model,
        experiment.timeline,
        experiment.protection,
        experiment.controller.computation_delay_samples,
        plant=plant,
        step_models=experiment.step_models(),
    )


def _per_call(function, calls: int, repeat: int) -> float:
    """Median over `repeat` runs of the microseconds per call of ``function()``."""
    runs = []
    for _ in range(repeat):
        start = time.thread_time()
        for _ in range(calls):
            function()
        runs.append((time.thread_time() - start) / calls * 1e6)
    return statistics.median(runs)


def _finite(values: np.ndarray) -> bool:
    return all(map(math.isfinite, values.tolist()))


def whole_samples(
    experiment, design, run_id: str = "bench", in_process: bool = False
) -> tuple[float, int]:
    """One run of the experiment as the two callbacks compute it; (seconds, samples).

    `in_process`: as composed mode hands the samples over (no codec: the measurement and the
    control go from one node to the other as arrays).
    """
    loop = _loop(experiment)
    controller = design.discrete_controller()
    model = loop.model
    sample_time = loop.timeline.sample_time
    plant_measurement = NamedArray(model.measurements, frame_id=run_id)
    plant_control = NamedArray(model.control_inputs, frame_id=run_id)
    controller_measurement = NamedArray(model.measurements, frame_id=run_id)
    controller_control = NamedArray(model.control_inputs, frame_id=run_id)
    record = RecordBlock(loop.record_names, RECORD_BLOCK_ROWS)
    sample, measurement = loop.measurement()
    message = plant_measurement.encode(sample, measurement, sample, sample_time)
    samples = 0
    start = time.thread_time()
    while True:
        # The controller's measurement callback.
        if in_process:
            measured = measurement
        else:
            _, row = controller_measurement.read(message)
            sample = NamedArray.sample_of(row)
            measured = row[1:]
        if not _finite(measured):
            break
        output = controller.step(measured)
        if in_process:
            control = output
        else:
            control_message = controller_control.encode_stamped(
                sample, output, controller_measurement.stamp_of(message)
            )
            # The plant's control callback.
            _, row = plant_control.read(control_message)
            NamedArray.sample_of(row)
            control = row[1:]
        recorded = loop.apply(control)
        samples += 1
        now = time.time()
        if record.add(recorded, now):
            record.message()
        if loop.finished:
            break
        sample, measurement = loop.measurement()
        if not _finite(measurement):
            break
        if not in_process:
            message = plant_measurement.encode(sample, measurement, sample, sample_time)
    return time.thread_time() - start, samples


def pieces(experiment, design, calls: int, repeat: int) -> dict[str, float]:
    """Median microseconds per call of each piece (see the module docstring)."""
    loop = _loop(experiment)
    plant = loop.plant
    controller = design.discrete_controller()
    model = loop.model
    sample_time = loop.timeline.sample_time
    exogenous = loop.timeline.values(0)
    control = np.zeros(model.n_control)
    codec = NamedArray(model.measurements, frame_id="bench")
    control_codec = NamedArray(model.control_inputs, frame_id="bench")
    record = RecordBlock(loop.record_names, RECORD_BLOCK_ROWS)
    check = TripCheck(model, loop.limits)
    measurement = plant.measurement(exogenous)
    signals = plant.signals(exogenous, control)
    message = codec.encode(1, measurement, 1, sample_time)
    control_message = control_codec.encode_stamped(1, control, codec.stamp_of(message))
    row = np.zeros(len(loop.record_names))

    def sample_loop_step() -> None:
        if loop.finished:  # the run's end: from sample 0 again
            plant.reset()
        loop.measurement()
        loop.apply(control)

    def add_row() -> None:
        if record.add(row, 0.0):
            record.message()

    plant.reset()
    timed = {
        "plant measurement (DiscretePlant.measurement)": lambda: plant.measurement(exogenous),
        "plant signals (DiscretePlant.signals)": lambda: plant.signals(exogenous, control),
        "plant step (DiscretePlant.step)": lambda: plant.step(control, exogenous),
        "protection check (TripCheck)": lambda: check(signals),
        "finite check of the measurement": lambda: _finite(measurement),
        "timeline values (Timeline.values)": lambda: loop.timeline.values(0),
        "sample loop: measurement + apply": sample_loop_step,
        "record row (RecordBlock.add)": add_row,
        "codec: encode the measurement": lambda: codec.encode(1, measurement, 1, sample_time),
        "codec: read a message + sample index": lambda: NamedArray.sample_of(
            codec.read(message)[1]
        ),
        "codec: encode the control (+ stamp_of)": lambda: control_codec.encode_stamped(
            1, control, codec.stamp_of(message)
        ),
        "controller step (DiscreteController.step)": lambda: controller.step(measurement),
    }
    figures = {}
    for label, function in timed.items():
        figures[label] = _per_call(function, calls, repeat)
    plant.reset()
    del control_message
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="grid_forming_case_iv")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions (median)")
    parser.add_argument("--calls", type=int, default=20000, help="calls of a piece per run")
    args = parser.parse_args(argv)
    experiment = load_experiment(args.experiment)
    design = design_controller(experiment.controller)
    whole_samples(experiment, design)  # warm: imports, caches, the timeline's first chunks
    figures = pieces(experiment, design, args.calls, args.repeat)
    totals: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeat):  # interleaved
        for in_process in totals:
            seconds, samples = whole_samples(experiment, design, in_process=in_process)
            totals[in_process].append(seconds / samples * 1e6)
    load = os.getloadavg()[0]
    print(
        f"{args.experiment}: warm per-sample Python without ROS, CPU time, median of {args.repeat} "
        f"(load average {load:.1f})"
    )
    width = max(map(len, [*figures, "whole sample, topics (both callbacks, no publish)"]))
    for label, us in figures.items():
        print(f"  {label:<{width}} {us:7.2f} us")
    for in_process, label in (
        (False, "whole sample, topics (both callbacks, no publish)"),
        (True, "whole sample, composed (handed over, no codec)"),
    ):
        total = statistics.median(totals[in_process])
        print(
            f"  {label:<{width}} {total:7.2f} us ({1e6 / total:,.0f} samples/s; each run: "
            + ", ".join(f"{t:.2f}" for t in totals[in_process])
            + " us)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
