"""JSON-safe copies of results: reports, ROS messages and caches all go through one function."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def json_safe(value: Any) -> Any:
    """A copy with NaN and inf floats replaced by None, numpy values by Python ones.

    Examples
    --------
    >>> json_safe({"gamma": float("inf"), "order": np.int64(3), "poles": np.array([1.0])})
    {'gamma': None, 'order': 3, 'poles': [1.0]}
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)  # anything else (a path, an enum): its text
