"""The plant parameters as ROS parameters (``plant_parameters.<field>``)."""

from __future__ import annotations

import math
from collections.abc import Mapping

from inverter_plant.config import PARAMETER_CLASSES

#: Plant parameters are ROS parameters named ``plant_parameters.<field>``.
PLANT_PARAMETER_PREFIX = "plant_parameters."


#: Union of the fields of every plant kind's parameter class (`LFilterParameters`, then
#: `LclParameters`); a NaN value means "the plant's default".
PLANT_PARAMETER_FIELDS: tuple[str, ...] = tuple(
    dict.fromkeys(name for cls in PARAMETER_CLASSES.values() for name in cls.parameter_names())
)


def plant_parameter_overrides(values: Mapping[str, float]) -> dict[str, float]:
    """The non-NaN ``plant_parameters.<field>`` values, keyed by field.

    Parameters
    ----------
    values : mapping
        ROS parameter names (``plant_parameters.inductance``...) to values; other names are
        ignored.

    Returns
    -------
    dict
        Field name to value, for `ParameterSet.from_mapping`.
    """
    overrides = {}
    for name, value in values.items():
        if not name.startswith(PLANT_PARAMETER_PREFIX):
            continue
        if isinstance(value, float) and math.isnan(value):
            continue
        overrides[name[len(PLANT_PARAMETER_PREFIX) :]] = value
    return overrides
