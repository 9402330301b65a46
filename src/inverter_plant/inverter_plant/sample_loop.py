"""One control sample of the simulated inverter, in the one order every runner uses.

The plant node and the in-process simulation both advance the plant through
:class:`SampleLoop`, so a run through the ROS stack and a run in process make the same
floating-point operations in the same order and agree sample by sample. Per sample ``k``:

1. :meth:`SampleLoop.measurement`: the exogenous inputs ``w_k`` from the timeline and the
   measurement ``y_k`` (it does not depend on the control of sample ``k``);
2. the controller computes ``u_k`` from ``y_k`` (elsewhere);
3. :meth:`SampleLoop.apply`: every output signal at ``k`` (the measured ones as measured in
   step 1, so that the row holds exactly the measurement the controller got), the protection
   check, then the step to ``k + 1``. A trip stops the loop before the step.

A plant-parameter step of the timeline at sample ``k`` switches the plant to the new
model's matrices before the measurement of ``k`` (prepared when the loop is built, see
`SampleLoop`); the state is carried over.
"""

from __future__ import annotations

import math

import numpy as np

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import Timeline
from inverter_plant.models import PlantModel
from inverter_plant.protection import ProtectionLimits, TripCheck
from inverter_plant.sampled_plant import SampledPlant


def record_names(model: PlantModel) -> tuple[str, ...]:
    """Names of a recorded row of `model`: ``sample``, ``time``, the exogenous inputs, the
    plant's outputs, then ``command_<control>`` for each control input.

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> record_names(l_filter_plant(LFilterParameters()))
    ('sample', 'time', 'i_ref', 'v_ac', 'i_err', 'i', 'v_inv', 'command_v_inv')
    """
    return (
        ("sample", "time")
        + tuple(model.exogenous_inputs)
        + tuple(model.output_names)
        + tuple(f"command_{c}" for c in model.control_inputs)
    )


def measurement_columns(model: PlantModel) -> tuple[int, ...]:
    """Columns of a recorded row (:func:`record_names`) that hold the measurement, in
    ``model.measurements`` order."""
    first_output = 2 + len(model.exogenous_inputs)
    return tuple(first_output + model.output_index(name) for name in model.measurements)


class SampleLoop:
    """A plant, its timeline and its protection, advanced one sample at a time.

    Parameters
    ----------
    model : PlantModel
    timeline : Timeline
        Its signal names must be the model's exogenous inputs.
    limits : ProtectionLimits
    computation_delay_samples : int
        See :class:`inverter_plant.discrete_plant.DiscretePlant`.
    plant : SampledPlant, optional
        The plant implementation (`DiscretePlant`, `SwitchedPlant`, or anything else with what
        :class:`inverter_plant.sampled_plant.SampledPlant` lists); by default the averaged
        model, exactly discretized. It must be built for ``model`` at the timeline's sample
        time.
    step_models : sequence of (int, PlantModel), optional
        The plant model from each sample of the timeline's ``parameter_steps`` on
        (:func:`inverter_plant.parameter_events.step_models`); required when there are such
        steps. Their sampled plants (``plant.variant``) are built here, before the run.

    Attributes
    ----------
    record_names : tuple of str
        Names of the row :meth:`apply` returns: ``sample``, ``time``, the exogenous inputs, the
        plant's outputs, then ``command_<control>`` for each control input.
    trip_reason : str or None
        Why the plant tripped, once it has.
    switched_sample : int
        The sample at which the plant last took a parameter step's model (-1: none yet).

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> p = LFilterParameters()
    >>> model = l_filter_plant(p)
    >>> timeline = Timeline(model.exogenous_inputs, p.sample_time, [], end_sample=2)
    >>> loop = SampleLoop(model, timeline, ProtectionLimits(), 0)
    >>> sample, y = loop.measurement()
    >>> row = loop.apply(np.array([1.0]))
    >>> loop.sample, loop.finished
    (1, False)
    """

    def __init__(
        self,
        model: PlantModel,
        timeline: Timeline,
        limits: ProtectionLimits,
        computation_delay_samples: int = 1,
        plant: SampledPlant | None = None,
        step_models=(),
    ):
        if tuple(timeline.signal_names) != tuple(model.exogenous_inputs):
            raise ValueError(
                f"timeline signals {tuple(timeline.signal_names)} are not the plant's exogenous "
                f"inputs {tuple(model.exogenous_inputs)}"
            )
        self.model = model
        self.timeline = timeline
        self.limits = limits
        if plant is None:
            plant = DiscretePlant(model, timeline.sample_time, computation_delay_samples)
        elif plant.model is not model or plant.sample_time != timeline.sample_time:
            raise ValueError("the plant must be built for this model at the timeline's rate")
        self.plant: SampledPlant = plant
        samples = sorted({step.sample for step in timeline.parameter_steps})
        if [sample for sample, _ in step_models] != samples:
            raise ValueError(
                f"the timeline's parameter steps at samples {samples} need the plant model from "
                f"each of them on (step_models), got {[sample for sample, _ in step_models]}"
            )
        self._switches = [(sample, plant.variant(other)) for sample, other in step_models]
        self._switches.reverse()  # popped from the end, in sample order
        self._next_switch = self._switches[-1][0] if self._switches else -1
        self.switched_sample = -1
        self.record_names = record_names(model)
        self.trip_reason: str | None = None
        self._trip_check = TripCheck(model, limits)
        self._exogenous = timeline.values(0)
        self._row = np.empty(len(self.record_names))
        n_w, n_y = len(model.exogenous_inputs), len(model.output_names)
        self._exogenous_columns = slice(2, 2 + n_w)
        self._signal_columns = slice(2 + n_w, 2 + n_w + n_y)
        self._control_columns = slice(2 + n_w + n_y, None)
        #: Columns of the row that hold the measurement, in ``model.measurements`` order.
        self.measurement_columns = measurement_columns(model)
        measured = [model.output_index(name) for name in model.measurements]
        first = measured[0] if measured else 0
        # A slice when the measured outputs are consecutive (every shipped plant's): an
        # assignment through it costs a fraction of one through an index array.
        self._measured_outputs = (
            slice(first, first + len(measured))
            if measured == list(range(first, first + len(measured)))
            else np.array(measured, dtype=np.intp)
        )
        self._measurement: np.ndarray | None = None

    @property
    def sample(self) -> int:
        """Index of the sample the next :meth:`measurement` is for."""
        return self.plant.sample

    @property
    def finished(self) -> bool:
        """The timeline's last sample has been applied, or the plant tripped."""
        return self.trip_reason is not None or self.plant.sample > self.timeline.end_sample

    def measurement(self) -> tuple[int, np.ndarray]:
        """The sample index and the measurement ``y_k`` the controller gets.

        Raises
        ------
        RuntimeError
            When the loop is finished.
        """
        if self.finished:
            raise RuntimeError("the run is over: no further samples")
        if self.plant.sample == self._next_switch:
            self.plant.switch_to(self._switches.pop()[1])
            self.switched_sample = self.plant.sample
            self._next_switch = self._switches[-1][0] if self._switches else -1
        self._exogenous = self.timeline.values(self.plant.sample)
        self._measurement = self.plant.measurement(self._exogenous)
        return self.plant.sample, self._measurement

    def apply(self, control: np.ndarray) -> np.ndarray:
        """Apply the controller's ``u_k``: record sample ``k``, check protection, step.

        Parameters
        ----------
        control : numpy.ndarray
            ``u_k``.

        Returns
        -------
        numpy.ndarray
            The row of sample ``k`` in :attr:`record_names` order (a new array).
        """
        control = np.asarray(control, dtype=float)
        k = self.plant.sample
        signals = self.plant.signals(self._exogenous, control)
        if self._measurement is not None:  # the same values, computed once (bit for bit)
            signals[self._measured_outputs] = self._measurement
            self._measurement = None
        row = self._row
        row[0] = k
        row[1] = k * self.timeline.sample_time
        row[self._exogenous_columns] = self._exogenous
        row[self._signal_columns] = signals
        row[self._control_columns] = control
        if not all(map(math.isfinite, control.tolist())):  # floats: 4x numpy scalars
            self.trip_reason = f"non-finite control at sample {k}: {control.tolist()}"
        else:
            self.trip_reason = self._trip_check(signals)
        if self.trip_reason is None:
            self.plant.step(control, self._exogenous)
        return row.copy()

    def trip(self, reason: str) -> None:
        """Trip the plant from outside (a missing controller, a lost sample)."""
        if self.trip_reason is None:
            self.trip_reason = reason
