"""The plant's configuration, validated in one place.

Everything the simulated samples of a run depend on, besides the timeline, is one frozen
:class:`PlantConfig`: the plant kind and formulation, the circuit values, the protection
limits, the computation delay and the implementation (averaged or switched). The plant node
declares its ROS parameters from its fields (``plant_parameters`` becomes the scalar
parameters ``plant_parameters.<name>``); the scenario node and the experiment files reach it
through a mapping. A bad value is refused here, with the field and the rule, before a plant is
built. How the node paces a run on the wall clock (mode, deadline policy, timeouts) does not
change a sample and stays with the node.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from inverter_plant.implementation import PlantImplementation
from inverter_plant.models import PLANT_KINDS, make_plant
from inverter_plant.parameters import LclParameters, LFilterParameters
from inverter_plant.protection import ProtectionLimits

if TYPE_CHECKING:
    from inverter_plant.discrete_plant import DiscretePlant
    from inverter_plant.exogenous import Timeline
    from inverter_plant.models import PlantModel
    from inverter_plant.switched import SwitchedPlant

__all__ = ["PARAMETER_CLASSES", "PLANT_CONFIG_FIELDS", "PlantConfig", "parameter_class"]

#: The circuit-value class of each plant kind.
PARAMETER_CLASSES: dict[str, type[LFilterParameters] | type[LclParameters]] = {
    "l_filter": LFilterParameters,
    "lcl_grid_following": LclParameters,
    "grid_forming": LclParameters,
}


def parameter_class(kind: str) -> type[LFilterParameters] | type[LclParameters]:
    """The circuit-value class of a plant kind.

    Raises
    ------
    ValueError
        If `kind` is not one of :data:`inverter_plant.models.PLANT_KINDS`.

    Examples
    --------
    >>> parameter_class("grid_forming").__name__
    'LclParameters'
    """
    try:
        return PARAMETER_CLASSES[kind]
    except (KeyError, TypeError):
        raise ValueError(f"must be one of {', '.join(PLANT_KINDS)}, got {kind!r}") from None


#: The non-linear load's fields, passed to PlantImplementation as they are.
_LOAD_FIELDS = (
    "nonlinear_load",
    "rectifier_rated_power",
    "rectifier_rated_voltage_rms",
    "rectifier_frequency_hz",
    "rectifier_substeps",
    "rectifier_diode_forward_voltage",
)


@dataclass(frozen=True)
class PlantConfig:
    """What the simulated plant of a run is made from.

    Attributes
    ----------
    plant : str
        One of :data:`inverter_plant.models.PLANT_KINDS`.
    formulation : str
        ``physical`` or ``paper`` (grid-forming only).
    plant_parameters : dict
        Overrides of the plant's default circuit values (:data:`PARAMETER_CLASSES`).
    over_current, over_voltage : float
        Protection limits, A and V (:class:`inverter_plant.protection.ProtectionLimits`).
    computation_delay_samples : int
        Samples between a control's arrival and its application.
    implementation, modulation, switching_frequency_hz
        Averaged or switched plant
        (:class:`inverter_plant.implementation.PlantImplementation`).
    nonlinear_load, rectifier_rated_power, rectifier_rated_voltage_rms, rectifier_frequency_hz, \
rectifier_substeps, rectifier_diode_forward_voltage
        The IEC 62040-3 non-linear load, if any, and its sizing (the same fields of
        :class:`~inverter_plant.implementation.PlantImplementation`).

    Examples
    --------
    >>> config = PlantConfig.from_mapping({"plant": "l_filter"})
    >>> config.parameters.inductance, config.limits.over_current
    (0.002, 60.0)
    >>> PlantConfig.from_mapping({"over_voltage": -1.0})
    Traceback (most recent call last):
        ...
    ValueError: protection: over_voltage must be a positive finite number in V, got -1.0
    """

    plant: str = "grid_forming"
    formulation: str = "physical"
    plant_parameters: dict[str, Any] = field(default_factory=dict)
    over_current: float = ProtectionLimits.over_current
    over_voltage: float = ProtectionLimits.over_voltage
    computation_delay_samples: int = 1
    implementation: str = PlantImplementation.implementation
    modulation: str = PlantImplementation.modulation
    switching_frequency_hz: float = PlantImplementation.switching_frequency_hz
    nonlinear_load: str = PlantImplementation.nonlinear_load
    rectifier_rated_power: float = PlantImplementation.rectifier_rated_power
    rectifier_rated_voltage_rms: float = PlantImplementation.rectifier_rated_voltage_rms
    rectifier_frequency_hz: float = PlantImplementation.rectifier_frequency_hz
    rectifier_substeps: int = PlantImplementation.rectifier_substeps
    rectifier_diode_forward_voltage: float = PlantImplementation.rectifier_diode_forward_voltage

    def __post_init__(self) -> None:
        try:
            cls = parameter_class(self.plant)
        except ValueError as exc:
            raise ValueError(f"plant: {exc}") from None
        if not isinstance(self.plant_parameters, Mapping):
            raise ValueError(f"plant_parameters: must be a mapping, got {self.plant_parameters!r}")
        try:
            parameters = cls.from_mapping(self.plant_parameters)
        except ValueError as exc:
            raise ValueError(f"plant_parameters: {exc}") from None
        try:
            model = make_plant(self.plant, parameters, self.formulation)
        except ValueError as exc:
            raise ValueError(f"formulation: {exc}") from None
        try:
            limits = ProtectionLimits.from_mapping(
                {"over_current": self.over_current, "over_voltage": self.over_voltage}
            )
        except ValueError as exc:
            raise ValueError(f"protection: {exc}") from None
        delay = self.computation_delay_samples
        from inverter_plant.discrete_plant import DiscretePlant

        try:
            DiscretePlant(model, parameters.sample_time, delay)
        except ValueError as exc:
            raise ValueError(f"computation_delay_samples: {exc}") from None
        try:
            implementation = PlantImplementation(
                implementation=self.implementation,
                modulation=self.modulation,
                switching_frequency_hz=self.switching_frequency_hz,
                **{name: getattr(self, name) for name in _LOAD_FIELDS},
            )
            implementation.build(model, parameters.sample_time, parameters.dc_link_voltage, delay)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"implementation: {exc}") from None
        # Frozen: keep the validated objects (ints from YAML become floats there).
        object.__setattr__(self, "plant_parameters", dict(self.plant_parameters))
        object.__setattr__(self, "computation_delay_samples", int(delay))
        object.__setattr__(self, "over_current", limits.over_current)
        object.__setattr__(self, "over_voltage", limits.over_voltage)
        # ROS parameters keep the type of their declared default: ints from YAML become floats.
        for name in ("switching_frequency_hz", *_LOAD_FIELDS[1:]):
            kind = int if name == "rectifier_substeps" else float
            object.__setattr__(self, name, kind(getattr(self, name)))
        object.__setattr__(self, "_parameters", parameters)
        object.__setattr__(self, "_limits", limits)
        object.__setattr__(self, "_implementation", implementation)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> PlantConfig:
        """Build from a mapping (node parameters, an experiment); unknown keys are refused.

        Raises
        ------
        ValueError
            ``"<field>: <rule>"``.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(map(str, set(mapping) - known))
        if unknown:
            raise ValueError(
                f"unknown plant setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        return cls(**mapping)

    def as_dict(self) -> dict[str, Any]:
        """JSON-safe copy of every field."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["plant_parameters"] = dict(self.plant_parameters)  # the frozen config's own
        return values

    @property
    def parameters(self) -> LFilterParameters | LclParameters:
        """The circuit values (validated)."""
        return self._parameters

    @property
    def limits(self) -> ProtectionLimits:
        """The protection limits."""
        return self._limits

    @property
    def plant_implementation(self) -> PlantImplementation:
        """Averaged or switched, with the modulation settings."""
        return self._implementation

    @property
    def sample_time(self) -> float:
        """Control period, s."""
        return self._parameters.sample_time

    def model(self) -> PlantModel:
        """The plant model."""
        return make_plant(self.plant, self._parameters, self.formulation)

    def step_models(self, timeline: Timeline) -> list[tuple[int, PlantModel]]:
        """The plant model from each of the timeline's parameter steps on.

        Raises
        ------
        ValueError
            A step this plant cannot take (see
            :func:`inverter_plant.parameter_events.check_parameter_steps`).
        """
        from inverter_plant.parameter_events import step_models  # it imports this module

        return step_models(self.plant, self.formulation, self._parameters, timeline.parameter_steps)

    def build_plant(self, model: PlantModel) -> DiscretePlant | SwitchedPlant:
        """The averaged or switched plant object a run steps."""
        return self._implementation.build(
            model,
            self._parameters.sample_time,
            self._parameters.dc_link_voltage,
            self.computation_delay_samples,
        )


#: PlantConfig fields that are ROS parameters of their own (plant_parameters is split).
PLANT_CONFIG_FIELDS = tuple(
    f.name for f in dataclasses.fields(PlantConfig) if f.name != "plant_parameters"
)
