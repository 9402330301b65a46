"""Recordings of a run's topics as MCAP files with ROS 2 schemas.

The file is what ``ros2 bag record -s mcap`` would write: one ``ros2msg`` schema per message
type (the ``.msg`` definition with its dependencies appended, as rosbag2 stores them), one
channel per topic with ``cdr`` encoding, and serialized messages (the scenario node writes
the low-rate topics as they crossed the middleware, and the sample-rate ones from the plant's
record; see :func:`scenario_runner.scenario_node.sample_rate_messages`). PlotJuggler and
Foxglove open it; ``ros2 bag play`` replays it on a full ROS install.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from mcap.writer import CompressionType, Writer

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
SEPARATOR = "=" * 80


def _share_directories() -> list[Path]:
    """Where installed ``.msg`` files live: the ament prefixes, then this Python's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in prefixes] + [Path(sys.prefix) / "share"]


def _definition_file(package: str, name: str) -> Path:
    for share in _share_directories():
        candidate = share / package / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"no definition of {package}/msg/{name} under {_share_directories()}")


def _dependencies(package: str, text: str) -> list[tuple[str, str]]:
    found = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split()[0:2][-1]:
            continue
        field_type = re.sub(r"\[.*\]$", "", line.split()[0]).split("<=")[0]
        if field_type in PRIMITIVES:
            continue
        if "/" in field_type:
            dep_package, dep_name = field_type.split("/")[0], field_type.split("/")[-1]
        elif field_type == "Header":
            dep_package, dep_name = "std_msgs", "Header"
        else:
            dep_package, dep_name = package, field_type
        found.append((dep_package, dep_name))
    return found


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` text of a message type with every dependency appended.

    Parameters
    ----------
    type_name : str
        ``package/msg/Name``, e.g. ``sensor_msgs/msg/JointState``.

    Returns
    -------
    str

    Examples
    --------
    >>> text = message_definition("std_msgs/msg/String")
    >>> "string data" in text
    True
    """
    package, _, name = type_name.split("/")
    main = _definition_file(package, name).read_text()
    parts = [main.rstrip("\n")]
    seen = {(package, name)}
    pending = _dependencies(package, main)
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _definition_file(*dep).read_text()
        parts.append(f"{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}")
        pending.extend(_dependencies(dep[0], text))
    return "\n".join(parts) + "\n"


class McapLog:
    """An MCAP file being written, a channel per topic.

    Parameters
    ----------
    path : str or Path

    Examples
    --------
    >>> import tempfile
    >>> from rclpy.serialization import serialize_message
    >>> from std_msgs.msg import String
    >>> path = Path(tempfile.mkdtemp()) / "run.mcap"
    >>> log = McapLog(path)
    >>> log.write("/chatter", "std_msgs/msg/String", serialize_message(String(data="hi")), 0)
    >>> log.close()
    >>> path.stat().st_size > 0
    True
    """

    def __init__(self, path: str | Path):
        self._file = open(path, "wb")  # noqa: SIM115 - closed by close()
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="hinf-inverter-stack")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0

    def _channel(self, topic: str, type_name: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._schemas.get(type_name)
            if schema is None:
                schema = self._writer.register_schema(
                    name=type_name,
                    encoding="ros2msg",
                    data=message_definition(type_name).encode(),
                )
                self._schemas[type_name] = schema
            channel = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema
            )
            self._channels[topic] = channel
        return channel

    def write(self, topic: str, type_name: str, data: bytes, log_time_ns: int) -> None:
        """Append one serialized message."""
        channel = self._channel(topic, type_name)
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns,
            sequence=self._sequence,
        )
        self._sequence += 1

    def close(self) -> None:
        """Write the summary and close the file."""
        self._writer.finish()
        self._file.close()
