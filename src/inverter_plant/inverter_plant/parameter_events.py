"""Plant-parameter steps in a run: a load unplugged, a grid inductance changed, mid-run.

A `ParameterStep` sets one circuit value of the plant from its sample on; an experiment's
timeline lists them beside its signal steps (``{time, parameter, value}``). The plant's
continuous model changes at that sample; the sampled plant switches to the model's
re-discretized matrices there with its state carried over (inductor currents and capacitor
voltage are continuous), see `step_models` and :class:`inverter_plant.sample_loop.SampleLoop`.

Which values may step (:data:`STEPPABLE_PARAMETERS`): the circuit values of the plant's
model, R, L and C, and for the grid-forming plant its load as ``load_conductance`` (S; 0 is
an open circuit, exactly: see :func:`inverter_plant.models.grid_forming_plant`) or
``load_resistance``. Refused: the control rate (the run's sample time), the DC-link voltage
(the bridge and the controller's saturation, not the filter), the grid voltage and frequency
(inputs of the timeline and the weights, not of the model), and a load on the grid-following
plant (it has none).
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from inverter_plant.config import parameter_class
from inverter_plant.models import make_plant
from inverter_plant.parameters import POSITIVE, LclParameters, LFilterParameters

if TYPE_CHECKING:
    from inverter_plant.models import PlantModel

__all__ = [
    "LOAD_CONDUCTANCE",
    "STEPPABLE_PARAMETERS",
    "ParameterStep",
    "check_parameter_steps",
    "parameter_unit",
    "step_models",
]

#: The grid-forming load as a conductance, S (0: open circuit).
LOAD_CONDUCTANCE = "load_conductance"

_FILTER = ("inverter_inductance", "inverter_resistance", "capacitance")
_GRID = ("grid_inductance", "grid_resistance")

#: The parameters a `ParameterStep` may set, per plant kind.
STEPPABLE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "l_filter": ("inductance", "resistance"),
    "lcl_grid_following": (*_GRID, *_FILTER),
    "grid_forming": (LOAD_CONDUCTANCE, "load_resistance", *_GRID, *_FILTER),
}


@dataclass(frozen=True)
class ParameterStep:
    """From sample `sample` on, plant parameter `parameter` has the value `value`.

    Parameters
    ----------
    sample : int
        Sample index k >= 0 from which the new value holds.
    parameter : str
        A name of :data:`STEPPABLE_PARAMETERS` for the plant (checked by
        `check_parameter_steps`, which knows the plant).
    value : float
        In SI units (H, F, ohm, S), finite and >= 0.

    Raises
    ------
    ValueError
        If the sample is not a non-negative integer, the parameter not a non-empty string or
        the value not a finite number >= 0.

    Examples
    --------
    >>> ParameterStep(5000, "load_conductance", 0)
    ParameterStep(sample=5000, parameter='load_conductance', value=0.0)
    """

    sample: int
    parameter: str
    value: float

    def __post_init__(self) -> None:
        if (
            isinstance(self.sample, bool)
            or not isinstance(self.sample, numbers.Integral)
            or self.sample < 0
        ):
            raise ValueError(f"sample must be a non-negative integer, got {self.sample!r}")
        if not isinstance(self.parameter, str) or not self.parameter:
            raise ValueError(f"parameter must be a non-empty string, got {self.parameter!r}")
        value = self.value
        if (
            isinstance(value, bool)
            or not isinstance(value, numbers.Real)
            or not math.isfinite(value)
            or value < 0
        ):
            raise ValueError(f"{self.parameter}: value must be a finite number >= 0, got {value!r}")
        object.__setattr__(self, "sample", int(self.sample))
        object.__setattr__(self, "value", float(value))

    def to_dict(self) -> dict[str, Any]:
        """The step as a JSON-safe dictionary (the keys are the field names)."""
        return {"sample": self.sample, "parameter": self.parameter, "value": self.value}


def parameter_unit(kind: str, parameter: str) -> str:
    """SI unit of a steppable parameter (``S`` for the load conductance)."""
    if parameter == LOAD_CONDUCTANCE:
        return "S"
    cls = parameter_class(kind)
    return cls.__dataclass_fields__[parameter].metadata["unit"]


def check_parameter_steps(
    kind: str, parameters: LFilterParameters | LclParameters, steps: Sequence[ParameterStep]
) -> None:
    """Check that a plant can take these steps: known names, values within their rules.

    Raises
    ------
    ValueError
        One line: the parameter and the rule (or the names this plant allows).
    """
    allowed = STEPPABLE_PARAMETERS[kind]
    fields = parameter_class(kind).__dataclass_fields__
    for step in steps:
        if step.parameter not in allowed:
            raise ValueError(
                f"parameter {step.parameter!r} cannot step on the {kind} plant; it can step "
                f"{', '.join(allowed)}"
            )
        if step.parameter != LOAD_CONDUCTANCE and fields[step.parameter].metadata["rule"] == (
            POSITIVE
        ):
            # The parameter class words the rule (with the unit).
            type(parameters).from_mapping({**parameters.as_dict(), step.parameter: step.value})


def step_models(
    kind: str,
    formulation: str,
    parameters: LFilterParameters | LclParameters,
    steps: Sequence[ParameterStep],
) -> list[tuple[int, PlantModel]]:
    """The plant model from each step's sample on, every earlier step applied.

    Parameters
    ----------
    kind, formulation : str
        As :func:`inverter_plant.models.make_plant`.
    parameters : LFilterParameters or LclParameters
        The plant's values at the start of the run.
    steps : sequence of ParameterStep
        Sorted by sample (a `Timeline`'s ``parameter_steps``); the steps of one sample are
        applied in their order.

    Returns
    -------
    list of (int, PlantModel)
        One entry per distinct sample, in order.

    Raises
    ------
    ValueError
        As `check_parameter_steps`.

    Examples
    --------
    >>> models = step_models(
    ...     "grid_forming", "physical", LclParameters(),
    ...     [ParameterStep(10, "load_conductance", 0.0), ParameterStep(20, "load_resistance", 5)],
    ... )
    >>> [(k, model.instantaneous_states != ()) for k, model in models]
    [(10, True), (20, False)]
    """
    check_parameter_steps(kind, parameters, steps)
    values = parameters.as_dict()
    conductance: float | None = None  # None: the load is values["load_resistance"]
    result = []
    for sample, group in itertools.groupby(steps, key=lambda step: step.sample):
        for step in group:
            if step.parameter == LOAD_CONDUCTANCE:
                conductance = step.value
            else:
                values[step.parameter] = step.value
                if step.parameter == "load_resistance":
                    conductance = None
        current = type(parameters).from_mapping(values)
        result.append((sample, make_plant(kind, current, formulation, conductance)))
    return result
