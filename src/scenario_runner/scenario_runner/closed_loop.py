"""The closed loop in one process: the reference every ROS run is compared with.

:func:`simulate` runs an experiment's plant (exact zero-order-hold discretization, through
:class:`inverter_plant.sample_loop.SampleLoop`, the same code the plant node runs) against the
discrete controller of a design, sample by sample, and returns a :class:`Recording` with the
same columns the scenario node records from the topics.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from inverter_plant.sample_loop import SampleLoop
from scenario_runner.experiment import Experiment

if TYPE_CHECKING:  # a Recording is read without loading python-control
    from hinf_controller.design import ControllerDesign


@dataclass
class Recording:
    """Every signal of a run, a row per control sample.

    Attributes
    ----------
    names : tuple of str
        Column names (see :attr:`inverter_plant.sample_loop.SampleLoop.record_names`).
    data : numpy.ndarray
        Shape ``(samples, len(names))``.
    trip_reason : str or None
        Why the plant tripped, if it did.
    plant : object, optional
        The plant object of an in-process run (not written to CSV).
    """

    names: tuple[str, ...]
    data: np.ndarray
    trip_reason: str | None = None
    plant: object = None

    def column(self, name: str) -> np.ndarray:
        """One signal over the run.

        Raises
        ------
        KeyError
            With the known names.
        """
        try:
            return self.data[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; recorded: {', '.join(self.names)}") from None

    @property
    def time(self) -> np.ndarray:
        """Simulation time of each row, s."""
        return self.column("time")

    def to_csv(self, path: str | Path) -> None:
        """Write the samples with a header row (full float64 precision)."""
        with open(path, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(self.names)
            writer.writerows(self.data.tolist())

    @classmethod
    def from_csv(cls, path: str | Path, trip_reason: str | None = None) -> Recording:
        """Read what :meth:`to_csv` wrote."""
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
        data = np.array(rows[1:], dtype=float).reshape(len(rows) - 1, len(rows[0]))
        return cls(tuple(rows[0]), data, trip_reason)


def simulate(experiment: Experiment, design: ControllerDesign) -> Recording:
    """Run an experiment in process.

    Parameters
    ----------
    experiment : Experiment
    design : ControllerDesign
        Its discrete controller runs at the experiment's control rate.

    Returns
    -------
    Recording
        Ends early, with the reason, when the plant trips. On the switched model the plant
        object (with its ripple-resolved waveform) is :attr:`Recording.plant`.
    """
    plant = experiment.build_plant()
    loop = SampleLoop(
        plant.model,
        experiment.timeline,
        experiment.protection,
        experiment.controller.computation_delay_samples,
        plant=plant,
        step_models=experiment.step_models(),
    )
    controller = design.discrete_controller()
    rows = np.empty((experiment.timeline.end_sample + 1, len(loop.record_names)))
    count = 0
    while not loop.finished:
        sample, measurement = loop.measurement()
        if not all(map(math.isfinite, measurement.tolist())):  # floats: 4x np.isfinite
            loop.trip(f"non-finite measurement at sample {sample}")
            break
        rows[count] = loop.apply(controller.step(measurement))
        count += 1
    return Recording(loop.record_names, rows[:count], loop.trip_reason, plant)
