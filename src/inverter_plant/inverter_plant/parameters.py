"""Physical parameters of the simulated inverter plants.

Two frozen dataclasses hold the circuit values of the plants in `models`:

* `LFilterParameters` for the DC current control of an L filter (the paper's section
  "DC current control of a L plant");
* `LclParameters` for the LCL filter, used both by the grid-following current loop and by the
  grid-forming voltage loop (the paper's sections "AC current control of a LCL plant in Grid
  Following Inverter" and "Robust control formulation: Voltage control for LCL filter in Grid
  forming inverters").

The paper gives no numeric plant values (only the experiment amplitudes: 5 A and 10 A
references, a 120 V peak grid voltage, 60 Hz). Every default below is therefore an assumption
of this project, chosen as a plausible small single-phase inverter: a 400 V DC link, a few mH of
inverter-side inductance, tens of uF of filter capacitance, an LCL resonance of about 1.8 kHz
and control rates of 5 kHz (L filter) and 20 kHz (LCL). Change them through `from_mapping`,
which is how ROS parameters and YAML files reach these classes.

All values are SI (H, F, ohm, V, s); angular frequencies are in rad/s and only names ending in
``_hz`` are in Hz. Every value is checked once, in ``__post_init__``; an invalid value raises
`ParameterError` naming the parameter and the rule it broke.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Self

__all__ = [
    "ParameterError",
    "ParameterSet",
    "quantity_field",
    "POSITIVE",
    "NON_NEGATIVE",
    "LFilterParameters",
    "LclParameters",
]


class ParameterError(ValueError):
    """A plant, protection or experiment parameter has an invalid value or name.

    The message names the parameter and says why it was rejected, for example
    ``"inductance must be a positive finite number in H, got -0.002"``.
    """


#: Validation rules of a `quantity_field`.
POSITIVE = "positive"
NON_NEGATIVE = "non-negative"


def quantity_field(default: float, unit: str, rule: str) -> Any:
    """Declare a float field of a `ParameterSet` with its unit and validation rule.

    Parameters
    ----------
    default : float
        Default value.
    unit : str
        SI unit, used in error messages (e.g. ``"H"``).
    rule : {POSITIVE, NON_NEGATIVE}
        What `ParameterSet.__post_init__` accepts besides finiteness.

    Returns
    -------
    dataclasses.Field
        The field, with ``{"unit": unit, "rule": rule}`` as metadata.

    Raises
    ------
    ValueError
        If `rule` is not `POSITIVE` or `NON_NEGATIVE`.
    """
    if rule not in (POSITIVE, NON_NEGATIVE):
        raise ValueError(f"rule must be {POSITIVE!r} or {NON_NEGATIVE!r}, got {rule!r}")
    return field(default=default, metadata={"unit": unit, "rule": rule})


class ParameterSet:
    """Shared behaviour of the frozen parameter dataclasses of this package.

    Subclasses are frozen dataclasses whose fields are floats declared with a unit and a rule
    (positive, or non-negative) in the field metadata. This base class validates them in
    ``__post_init__``, builds instances from untrusted mappings and converts them back to plain
    dictionaries.
    """

    def __post_init__(self) -> None:
        for spec in dataclasses.fields(self):
            unit, rule = spec.metadata["unit"], spec.metadata["rule"]
            checked = _check_quantity(spec.name, getattr(self, spec.name), unit, rule)
            # Frozen dataclass: store the normalised float (ints from YAML become floats).
            object.__setattr__(self, spec.name, checked)

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """Names accepted by `from_mapping`, in declaration order.

        Returns
        -------
        tuple of str
            The dataclass field names.
        """
        return tuple(spec.name for spec in dataclasses.fields(cls))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> Self:
        """Build the parameters from a mapping, using defaults for missing keys.

        Parameters
        ----------
        mapping : Mapping[str, Any]
            Parameter names and values, typically from ROS parameters or a YAML file.

        Returns
        -------
        instance of the class
            The validated parameters.

        Raises
        ------
        ParameterError
            If a key is not a parameter of this class (the message lists the valid names), or
            if a value is invalid.
        TypeError
            If `mapping` is not a mapping.

        Examples
        --------
        >>> params = LclParameters.from_mapping({"capacitance": 10e-6})
        >>> params.capacitance
        1e-05
        """
        if not isinstance(mapping, Mapping):
            raise TypeError(f"{cls.__name__}.from_mapping expects a mapping, got {mapping!r}")
        valid = cls.parameter_names()
        unknown = sorted(str(key) for key in mapping if key not in valid)
        if unknown:
            raise ParameterError(
                f"unknown {cls.__name__} parameter(s) {', '.join(map(repr, unknown))}; "
                f"valid names are: {', '.join(valid)}"
            )
        return cls(**dict(mapping))

    def as_dict(self) -> dict[str, float]:
        """Return the parameters as a plain dictionary of floats.

        Returns
        -------
        dict of str to float
            Field names and values; ``cls.from_mapping(p.as_dict()) == p``.
        """
        return {spec.name: getattr(self, spec.name) for spec in dataclasses.fields(self)}


def _check_quantity(name: str, value: Any, unit: str, rule: str) -> float:
    """Return `value` as a float or raise `ParameterError` naming `name`."""
    requirement = "a positive" if rule == POSITIVE else "a non-negative"
    message = f"{name} must be {requirement} finite number in {unit}, got {value!r}"
    # numbers.Real admits Python and numpy scalars; bool is an int subclass, and True as an
    # inductance is a typo rather than 1 H. Strings from YAML ("2e-3") are rejected, not parsed.
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(message)
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(message)
    if rule == POSITIVE and not number > 0.0:
        raise ParameterError(message)
    if rule == NON_NEGATIVE and not number >= 0.0:
        raise ParameterError(message)
    return number


@dataclass(frozen=True)
class LFilterParameters(ParameterSet):
    """Parameters of the L-filter plant (DC current control).

    Parameters
    ----------
    inductance : float, default 2e-3
        Filter inductance L in H.
    resistance : float, default 0.2
        Series resistance R of the inductor in ohm.
    dc_link_voltage : float, default 400.0
        DC-link voltage in V; bounds the inverter voltage the controller can ask for.
    control_rate_hz : float, default 5e3
        Sampling and control rate in Hz.

    Raises
    ------
    ParameterError
        If a value is not a finite number, an inductance, voltage or rate is not positive, or a
        resistance is negative.

    Examples
    --------
    >>> params = LFilterParameters(resistance=0.5)
    >>> params.sample_time
    0.0002
    >>> LFilterParameters(inductance=-2e-3)
    Traceback (most recent call last):
        ...
    inverter_plant.parameters.ParameterError: inductance must be a positive finite number in H, got -0.002
    """  # noqa: E501 - doctest output line

    inductance: float = quantity_field(2e-3, "H", POSITIVE)
    resistance: float = quantity_field(0.2, "ohm", NON_NEGATIVE)
    dc_link_voltage: float = quantity_field(400.0, "V", POSITIVE)
    control_rate_hz: float = quantity_field(5e3, "Hz", POSITIVE)

    @property
    def sample_time(self) -> float:
        """Control sample time in s, ``1 / control_rate_hz``."""
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class LclParameters(ParameterSet):
    """Parameters of the LCL-filter plants (grid-following and grid-forming).

    Parameters
    ----------
    inverter_inductance : float, default 1.5e-3
        Inverter-side inductance L_i in H.
    inverter_resistance : float, default 0.1
        Series resistance R_i of the inverter-side inductor in ohm.
    capacitance : float, default 20e-6
        Filter capacitance C in F.
    grid_inductance : float, default 0.5e-3
        Grid-side inductance L_g in H.
    grid_resistance : float, default 0.05
        Series resistance R_g of the grid-side inductor in ohm.
    load_resistance : float, default 20.0
        Load impedance Z_L of the grid-forming plant in ohm (a resistor); unused by the
        grid-following plant.
    grid_voltage_peak : float, default 120.0
        Peak grid voltage in V of the grid-following experiments (the paper's 120 V peak).
    grid_frequency_hz : float, default 60.0
        Grid (reference) frequency in Hz.
    dc_link_voltage : float, default 400.0
        DC-link voltage in V.
    control_rate_hz : float, default 20e3
        Sampling and control rate in Hz.

    Raises
    ------
    ParameterError
        If a value is not a finite number, an inductance, capacitance, voltage, frequency or
        rate is not positive, or a resistance (or the grid voltage) is negative.

    Examples
    --------
    >>> params = LclParameters()
    >>> round(params.omega_res / (2 * 3.141592653589793))  # LCL resonance in Hz
    1838
    >>> params.sample_time
    5e-05
    """

    inverter_inductance: float = quantity_field(1.5e-3, "H", POSITIVE)
    inverter_resistance: float = quantity_field(0.1, "ohm", NON_NEGATIVE)
    capacitance: float = quantity_field(20e-6, "F", POSITIVE)
    grid_inductance: float = quantity_field(0.5e-3, "H", POSITIVE)
    grid_resistance: float = quantity_field(0.05, "ohm", NON_NEGATIVE)
    load_resistance: float = quantity_field(20.0, "ohm", NON_NEGATIVE)
    grid_voltage_peak: float = quantity_field(120.0, "V", NON_NEGATIVE)
    grid_frequency_hz: float = quantity_field(60.0, "Hz", POSITIVE)
    dc_link_voltage: float = quantity_field(400.0, "V", POSITIVE)
    control_rate_hz: float = quantity_field(20e3, "Hz", POSITIVE)

    @property
    def sample_time(self) -> float:
        """Control sample time in s, ``1 / control_rate_hz``."""
        return 1.0 / self.control_rate_hz

    @property
    def omega_r(self) -> float:
        """Grid (reference) angular frequency in rad/s, ``2 pi grid_frequency_hz``."""
        return 2.0 * math.pi * self.grid_frequency_hz

    @property
    def omega_lc(self) -> float:
        """Resonance of L_i with C in rad/s, ``1 / sqrt(L_i C)``.

        The grid-forming plant rings near this frequency when its load draws little current.
        """
        return 1.0 / math.sqrt(self.inverter_inductance * self.capacitance)

    @property
    def omega_res(self) -> float:
        """LCL resonance in rad/s, ``sqrt((L_i + L_g) / (L_i L_g C))``.

        The undamped resonance of the grid-following plant seen from the inverter voltage.
        """
        l_i, l_g = self.inverter_inductance, self.grid_inductance
        return math.sqrt((l_i + l_g) / (l_i * l_g * self.capacitance))
