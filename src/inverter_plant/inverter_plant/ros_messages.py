"""Message helpers of the nodes: JSON strings, diagnostics, parameter messages, short text."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import String

#: Characters of a reason or diagnostic before it is cut (a reason is read, not parsed).
REASON_LIMIT = 300


def short_text(text: str, limit: int = REASON_LIMIT) -> str:
    """`text` cut to `limit` characters (the cut marked with an ellipsis).

    Examples
    --------
    >>> short_text("x" * 10, 5)
    'xxxx…'
    """
    text = str(text)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def json_message(content: Mapping[str, Any]) -> String:
    """A std_msgs/String holding ``content`` as JSON (NaN and inf are refused)."""
    return String(data=json.dumps(content, allow_nan=False, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def parse_json(message: String) -> dict[str, Any]:
    """The JSON object a std_msgs/String carries.

    Raises
    ------
    ValueError
        If it is not JSON or not an object.
    """
    content = json.loads(message.data)
    if not isinstance(content, dict):
        raise ValueError(f"expected a JSON object, got {type(content).__name__}")
    return content


LEVELS = {
    "ok": DiagnosticStatus.OK,
    "warn": DiagnosticStatus.WARN,
    "error": DiagnosticStatus.ERROR,
    "stale": DiagnosticStatus.STALE,
}


def diagnostic_array(
    name: str,
    level: str,
    message: str,
    values: Mapping[str, Any] | None = None,
    stamp: Time | None = None,
    hardware_id: str = "simulated_inverter",
) -> DiagnosticArray:
    """One DiagnosticStatus in a DiagnosticArray.

    Parameters
    ----------
    name : str
        Status name, e.g. ``"inverter_plant: run"``.
    level : {"ok", "warn", "error", "stale"}
    message : str
    values : mapping, optional
        Key-value pairs (values are converted with ``str``).
    stamp : builtin_interfaces/Time, optional
    """
    status = DiagnosticStatus(
        level=LEVELS[level],
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=str(v)) for k, v in (values or {}).items()],
    )
    array_msg = DiagnosticArray(status=[status])
    if stamp is not None:
        array_msg.header.stamp = stamp
    return array_msg


def parameter_messages(values: Mapping[str, Any]) -> list:
    """rcl_interfaces/Parameter messages for a mapping of names to Python values."""
    from rclpy.parameter import Parameter

    return [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]
