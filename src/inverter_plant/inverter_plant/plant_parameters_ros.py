"""The plant parameters as ROS parameters (``plant_parameters.<field>``)."""

from __future__ import annotations

import math
from collections.abc import Mapping

from inverter_plant.parameters import LclParameters, LFilterParameters

#: Plant parameters are ROS parameters named ``plant_parameters.<field>``.
PLANT_PARAMETER_PREFIX = "plant_parameters."


def _union_fields() -> tuple[str, ...]:
    names = list(LFilterParameters.parameter_names())
    names += [n for n in LclParameters.parameter_names() if n not in names]
    return tuple(names)


#: Union of the `LFilterParameters` and `LclParameters` fields; a NaN value means "the plant's
#: default".
PLANT_PARAMETER_FIELDS: tuple[str, ...] = _union_fields()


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
