"""Over-current, over-voltage and divergence protection of the simulated inverter.

A real inverter trips (opens its switches) when a current or voltage exceeds the ratings of its
semiconductors and capacitors; a simulation should also stop once a state has diverged to
NaN or infinity. `check_trip` applies both checks to the output vector of a plant; `TripCheck`
is the same decision prepared once for a plant, for the per-sample path.
"""

from __future__ import annotations

import operator
import sys
from dataclasses import dataclass

import numpy as np

from .models import PlantModel
from .parameters import POSITIVE, ParameterSet, quantity_field

__all__ = ["ProtectionLimits", "TripCheck", "check_trip"]


@dataclass(frozen=True)
class ProtectionLimits(ParameterSet):
    """Trip thresholds, compared with the magnitude of instantaneous values.

    Parameters
    ----------
    over_current : float, default 60.0
        Peak current limit in A, applied to every ``model.current_signals`` output.
    over_voltage : float, default 600.0
        Peak voltage limit in V, applied to every ``model.voltage_signals`` output.

    Raises
    ------
    ParameterError
        If a limit is not a positive finite number.

    Examples
    --------
    >>> ProtectionLimits.from_mapping({"over_current": 40.0}).over_current
    40.0
    """

    over_current: float = quantity_field(60.0, "A", POSITIVE)
    over_voltage: float = quantity_field(600.0, "V", POSITIVE)


def check_trip(
    model: PlantModel,
    signal_values: np.ndarray,
    limits: ProtectionLimits,
) -> str | None:
    """Say whether the protection trips for the given outputs, and why.

    Non-finite values are reported first (nothing else is meaningful then), then
    over-currents, then over-voltages; the first violated check names its signals.

    Parameters
    ----------
    model : PlantModel
        Plant whose ``current_signals`` and ``voltage_signals`` are checked.
    signal_values : array_like, shape (n_outputs,)
        All outputs in ``model.output_names`` order, e.g. from `DiscretePlant.signals`.
    limits : ProtectionLimits
        Thresholds.

    Returns
    -------
    str or None
        A human-readable reason such as ``"over-current: |i_inv| = 75.3 A > 60 A"``, or None
        when nothing trips.

    Raises
    ------
    ValueError
        If `signal_values` does not have one value per output.

    Examples
    --------
    >>> from inverter_plant.models import lcl_grid_following_plant
    >>> from inverter_plant.parameters import LclParameters
    >>> model = lcl_grid_following_plant(LclParameters())
    >>> check_trip(model, [0.0, 75.3, 300.0, 10.0, 320.0], ProtectionLimits())
    'over-current: |i_inv| = 75.3 A > 60 A'
    >>> check_trip(model, [0.0, 5.0, 300.0, 5.0, 320.0], ProtectionLimits()) is None
    True
    """
    values = np.asarray(signal_values, dtype=float)
    names = model.output_names
    if values.shape != (len(names),):
        raise ValueError(
            f"signal_values must have shape ({len(names)},) for outputs {names}, got {values.shape}"
        )
    if not np.all(np.isfinite(values)):
        finite = np.isfinite(values)
        bad = [
            f"{name} = {value}"
            for name, value, ok in zip(names, values, finite, strict=True)
            if not ok
        ]
        return f"non-finite state: {', '.join(bad)}"
    for kind, signals, limit, unit in (
        ("over-current", model.current_signals, limits.over_current, "A"),
        ("over-voltage", model.voltage_signals, limits.over_voltage, "V"),
    ):
        tripped = [
            f"|{name}| = {abs(values[model.output_index(name)]):.4g} {unit} > {limit:g} {unit}"
            for name in signals
            if abs(values[model.output_index(name)]) > limit
        ]
        if tripped:
            return f"{kind}: {', '.join(tripped)}"
    return None


class TripCheck:
    """`check_trip` for one plant and one set of limits, prepared for the per-sample path.

    Every output gets a bound: its limit for a current or voltage signal, the largest finite
    float otherwise. ``|value| <= bound`` for all outputs is then false exactly when
    `check_trip` reports something (a NaN compares false, an infinity exceeds every bound),
    and only then is `check_trip` called for the reason.

    Parameters
    ----------
    model : PlantModel
    limits : ProtectionLimits

    Examples
    --------
    >>> from inverter_plant.models import lcl_grid_following_plant
    >>> from inverter_plant.parameters import LclParameters
    >>> check = TripCheck(lcl_grid_following_plant(LclParameters()), ProtectionLimits())
    >>> check(np.array([0.0, 75.3, 300.0, 10.0, 320.0]))
    'over-current: |i_inv| = 75.3 A > 60 A'
    >>> check(np.array([0.0, 5.0, 300.0, 5.0, 320.0])) is None
    True
    """

    def __init__(self, model: PlantModel, limits: ProtectionLimits):
        self.model = model
        self.limits = limits
        bounds = [sys.float_info.max] * len(model.output_names)
        for signals, limit in (
            (model.current_signals, limits.over_current),
            (model.voltage_signals, limits.over_voltage),
        ):
            for name in signals:
                bounds[model.output_index(name)] = float(limit)
        self._bounds = bounds

    def __call__(self, signal_values: np.ndarray) -> str | None:
        """The trip reason for these outputs, or None (as `check_trip`)."""
        values = np.asarray(signal_values, dtype=float)
        # Plain floats: for a handful of values this is faster than any numpy expression.
        if values.shape == (len(self._bounds),) and all(
            map(operator.le, map(abs, values.tolist()), self._bounds)
        ):
            return None
        return check_trip(self.model, values, self.limits)
