"""The operating set: the plant values a controller must stay stable over.

One frozen :class:`OperatingSet`, validated in one place, declares the relative tolerances of
the filter (``L_i``, ``C``, ``L_g``, the resistances ``R_i`` and ``R_g``), the load as a
conductance range (0 S is an open circuit) and the computation-delay range in samples. It is a
field of :class:`hinf_controller.config.ControllerConfig` (``operating_set`` in an experiment
file's ``controller`` section, ``operating_set.<name>`` as ROS parameters).

For a robust-stability margin the set is normalized: each uncertain value is a function of one
real ``delta`` with ``|delta| <= 1`` on the declared set, and the margin ``k`` is the largest
factor such that the loop is stable for every ``|delta| <= k`` (MATLAB robstab's sense).

* A tolerance ``t`` of a nominal value ``p0``: ``p = p0 (1 + t delta)``, symmetric about the
  plant's nominal value.
* The load conductance ``G`` in ``[G_lo, G_hi]``: ``G = G_lo + (G_hi - G_lo) ((1 + delta)/2)^2``.
  A linear map about the range's centre would make the grown set (``k > 1``) contain negative
  conductances, active loads whose series ``L_g`` branch then has an unstable pole of rate
  ``|1/G| / L_g`` (2e6 1/s at -1000 ohm) that no sampled controller acts on: every controller's
  margin would be 1 as soon as the open circuit is in the set. The square keeps every grown set
  passive (``G >= G_lo``); ``delta = 0`` is a quarter of the range (0.05 S, the 20 ohm default,
  for the default set), ``delta = -1`` the lower end, and the upper end grows as
  ``((1 + k)/2)^2`` (k = 2: 2.25 times the width).

The delay is an integer: it is enumerated over its range, not scaled.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = [
    "OperatingSet",
    "OperatingSetError",
    "UncertainParameter",
    "TOLERANCE_FIELDS",
]

#: Tolerance field -> the plant parameters it applies to.
TOLERANCE_FIELDS: dict[str, tuple[str, ...]] = {
    "inverter_inductance_tolerance": ("inverter_inductance",),
    "capacitance_tolerance": ("capacitance",),
    "grid_inductance_tolerance": ("grid_inductance",),
    "resistance_tolerance": ("inverter_resistance", "grid_resistance"),
}

#: The L-filter plant's parameters take the tolerances of their LCL counterparts.
_L_FILTER_TOLERANCES = {
    "inductance": "inverter_inductance_tolerance",
    "resistance": "resistance_tolerance",
}


class OperatingSetError(ValueError):
    """An operating-set value that cannot be used, naming the field and the reason."""


@dataclass(frozen=True)
class UncertainParameter:
    """One real uncertain value of a plant and how it depends on its normalized ``delta``.

    Attributes
    ----------
    name : str
        Plant parameter name (``inverter_inductance``...) or ``load_conductance``.
    nominal : float
        Value at ``delta = 0``.
    linear : float
        Coefficient of ``delta``.
    quadratic : float
        Coefficient of ``delta**2`` (0 but for the load conductance).
    """

    name: str
    nominal: float
    linear: float
    quadratic: float = 0.0

    def value(self, delta: float) -> float:
        """The parameter's value at a normalized ``delta``."""
        return self.nominal + delta * (self.linear + self.quadratic * delta)


@dataclass(frozen=True)
class OperatingSet:
    """Where the plant may operate: tolerances, load range, delay range.

    Attributes
    ----------
    inverter_inductance_tolerance : float
        Relative tolerance of ``L_i`` (the L filter's ``L``), in [0, 1).
    capacitance_tolerance : float
        Relative tolerance of ``C``, in [0, 1).
    grid_inductance_tolerance : float
        Relative tolerance of ``L_g``, in [0, 1): the load-branch inductor of the grid-forming
        plant, the grid-side inductance (with the grid's, the short-circuit ratio) of the
        grid-following plant.
    resistance_tolerance : float
        Relative tolerance of ``R_i`` and ``R_g`` (each varies on its own; the L filter's
        ``R``), in [0, 1].
    load_conductance_min, load_conductance_max : float
        Load conductance range of the grid-forming plant, S (0: open circuit); replaces its
        ``load_resistance``.
    delay_samples_min, delay_samples_max : int
        Computation-delay range, samples.

    Raises
    ------
    OperatingSetError
        Naming the field and the reason.

    Examples
    --------
    >>> OperatingSet().load_conductance_max
    0.2
    >>> OperatingSet(capacitance_tolerance=1.5)
    Traceback (most recent call last):
        ...
    hinf_controller.operating_set.OperatingSetError: operating_set.capacitance_tolerance: must be a number in [0, 1), got 1.5
    """  # noqa: E501 - doctest output line

    inverter_inductance_tolerance: float = 0.2
    capacitance_tolerance: float = 0.2
    grid_inductance_tolerance: float = 0.5
    resistance_tolerance: float = 0.0
    load_conductance_min: float = 0.0
    load_conductance_max: float = 0.2
    delay_samples_min: int = 1
    delay_samples_max: int = 1

    def __post_init__(self) -> None:
        def fail(name: str, reason: str) -> None:
            raise OperatingSetError(f"operating_set.{name}: {reason}")

        def number(value: Any) -> bool:
            return (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
            )

        for name in TOLERANCE_FIELDS:
            value = getattr(self, name)
            # An inductance or capacitance at -100 % is zero; a resistance may reach zero.
            upper_ok = value <= 1 if name == "resistance_tolerance" else value < 1
            if not (number(value) and value >= 0 and upper_ok):
                interval = "[0, 1]" if name == "resistance_tolerance" else "[0, 1)"
                fail(name, f"must be a number in {interval}, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("load_conductance_min", "load_conductance_max"):
            value = getattr(self, name)
            if not (number(value) and value >= 0):
                fail(name, f"must be a finite number >= 0 (S; 0 is an open circuit), got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.load_conductance_max < self.load_conductance_min:
            fail(
                "load_conductance_max",
                f"must be >= load_conductance_min ({self.load_conductance_min}), "
                f"got {self.load_conductance_max}",
            )
        for name in ("delay_samples_min", "delay_samples_max"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                fail(name, f"must be an integer >= 0, got {value!r}")
        if self.delay_samples_max < self.delay_samples_min:
            fail(
                "delay_samples_max",
                f"must be >= delay_samples_min ({self.delay_samples_min}), "
                f"got {self.delay_samples_max}",
            )

    @classmethod
    def from_mapping(cls, mapping: Any) -> OperatingSet:
        """Build from a mapping (an experiment file, ROS parameters); unknown keys are refused.

        Raises
        ------
        OperatingSetError
        """
        if isinstance(mapping, OperatingSet):
            return mapping
        if not isinstance(mapping, dict):
            raise OperatingSetError(f"operating_set: must be a mapping, got {mapping!r}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(mapping) - set(known))
        if unknown:
            raise OperatingSetError(
                f"operating_set: unknown setting(s) {', '.join(map(str, unknown))}; "
                f"known: {', '.join(known)}"
            )
        return cls(**mapping)

    def as_dict(self) -> dict[str, Any]:
        """Plain copy of every field."""
        return asdict(self)

    @property
    def delays(self) -> tuple[int, ...]:
        """Every computation delay of the set, samples."""
        return tuple(range(self.delay_samples_min, self.delay_samples_max + 1))

    def uncertain_parameters(self, plant: str, parameters) -> tuple[UncertainParameter, ...]:
        """The real uncertain values of a plant over this set (zero-width ones left out).

        Parameters
        ----------
        plant : str
            Plant kind (``grid_forming``, ``lcl_grid_following``, ``l_filter``).
        parameters : LclParameters or LFilterParameters
            The nominal plant values.

        Returns
        -------
        tuple of UncertainParameter
            In a fixed order: the filter values, then the load conductance (grid-forming).

        Examples
        --------
        >>> from inverter_plant.parameters import LclParameters
        >>> names = OperatingSet().uncertain_parameters("grid_forming", LclParameters())
        >>> [p.name for p in names]
        ['inverter_inductance', 'capacitance', 'grid_inductance', 'load_conductance']
        """
        result = []
        if plant == "l_filter":
            pairs = [(name, getattr(self, tol)) for name, tol in _L_FILTER_TOLERANCES.items()]
        else:
            pairs = [
                (name, getattr(self, tol))
                for tol, names in TOLERANCE_FIELDS.items()
                for name in names
            ]
        for name, tolerance in pairs:
            nominal = getattr(parameters, name)
            if tolerance > 0 and nominal > 0:
                result.append(UncertainParameter(name, nominal, nominal * tolerance))
        if plant == "grid_forming":
            low, width = (
                self.load_conductance_min,
                self.load_conductance_max - self.load_conductance_min,
            )
            if width > 0:
                # G = low + width ((1 + d)/2)^2 = low + width/4 + width/2 d + width/4 d^2.
                result.append(
                    UncertainParameter("load_conductance", low + width / 4, width / 2, width / 4)
                )
        return tuple(result)

    def fixed_load_conductance(self, plant: str) -> float | None:
        """The load conductance when its range is a single value (grid-forming), else None."""
        if plant == "grid_forming" and self.load_conductance_max == self.load_conductance_min:
            return self.load_conductance_min
        return None
