"""The ROS 2 interface shared by the plant, controller and scenario nodes.

Topic and service names, QoS profiles, and the helpers that turn numpy arrays into messages and
back. Only ``common_interfaces`` types are used: ``sensor_msgs/JointState`` serves as a named
float array (``name`` = signal names, ``position`` = values, ``header.stamp`` = simulation time).

Protocol
--------
Nodes: ``inverter_plant`` (the simulated inverter), ``hinf_controller`` (the digital controller)
and ``scenario_runner`` (runs an experiment and writes its report).

The sample-rate topics are JointStates with ``name = ["sample", *signals]`` and ``position =
[k, *values]``, stamped ``k * Ts``, with the run id in ``header.frame_id``; the nodes publish
and take them serialized (see :class:`NamedArray`), so any JointState with the right names
works too. Every sample-rate message is bound to its run by the run id and the index: a
message of another run, out of order, mislabelled, non-finite (a measurement) or with an
index that is not an integer in ``[0, 2**53]`` is refused before it changes any state, and
counted (the plant's counters in its events, the controller's in its diagnostics); a run
with any counted anomaly does not report a clean ``finished``.

``/inverter/measurement`` (JointState, plant -> controller; RELIABLE, KEEP_LAST 100, VOLATILE)
    ``name = ["sample", *model.measurements]``, ``position = [k, *y_k]``.
``/inverter/control`` (JointState, controller -> plant; same QoS)
    ``name = ["sample", *model.control_inputs]``, ``position = [k, *u_k]``: the control
    computed from measurement ``k``, with the same run id, sample index and stamp.
``/inverter/state`` (JointState, plant -> anyone; RELIABLE, KEEP_LAST 100, VOLATILE)
    ``name = SampleLoop.record_names`` (``sample``, ``time``, the exogenous inputs, every plant
    output, ``command_<u>``), ``position`` = the row ``SampleLoop.apply`` returned for sample
    ``k``. For watching a run live (``ros2 topic echo``, PlotJuggler): published only while it
    has a subscriber, and KEEP_LAST, so that a slow viewer never holds the loop back.
``/inverter/record`` (std_msgs/Float64MultiArray, plant -> recorder; RELIABLE, KEEP_ALL)
    The run's recording: blocks of consecutive rows (:class:`RecordBlock`), each row the
    ``/inverter/state`` row followed by ``wall_time`` (the plant's wall clock, s since the
    epoch, when it applied the sample). A block goes out when it holds
    ``RECORD_BLOCK_ROWS`` rows, after ``RECORD_FLUSH_PERIOD`` wall seconds, and before the
    run's final event. KEEP_ALL: a recorder that falls behind holds the plant back (a
    reliable writer waits for it) rather than losing rows. One message per block instead of
    per sample keeps the recorder off the lock-step path.
``/scenario/timeline`` (std_msgs/String, scenario -> plant; RELIABLE, TRANSIENT_LOCAL, depth 1)
    JSON ``{"timeline": Timeline.to_dict(), "run_id": str, "wait_for_recorder": bool}``. A
    timeline covers samples ``0 .. end_sample`` and every reference or disturbance change is
    stamped with the sample it takes effect at, so a lock-step run is deterministic. A run id
    is run once: a repeated delivery of the same run id is ignored. A new run id while a run is
    in progress ends that run (event ``tripped``, reason ``superseded by run ...``).
    ``wait_for_recorder`` (optional, default false): the plant also waits for a subscriber of
    ``/inverter/record`` before sample 0, so that no row is published before the recorder is
    matched.
``/inverter/event`` (std_msgs/String, plant -> anyone; RELIABLE, TRANSIENT_LOCAL, depth 10)
    JSON ``{"event": "started" | "finished" | "tripped", "sample": k, "reason": str,
    "run_id": str, "rows": n, "anomalies": {...}}``. ``sample`` is the sample the event
    happened at (the last applied sample for ``finished``, the tripping or pending sample for
    ``tripped``); ``rows`` is how many state rows the run published (``rows`` and
    ``anomalies``, the plant's sample-anomaly counters, are additions to the minimal event);
    free-running runs add ``deadlines`` (``policy``, ``missed``, ``worst_lateness_s``). The
    controller takes the run ids of ``started`` and of the final events from here.
``/clock`` (rosgraph_msgs/Clock, plant; RELIABLE, KEEP_LAST 1)
    Simulation time, every ``clock_period`` of simulation time, so other nodes may set
    ``use_sim_time``.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray; RELIABLE, KEEP_LAST 100)
    The plant reports trips, refused timelines, refused controls (another run's, duplicate or
    late, future, mislabelled), stray controls, and a 1 Hz status; the controller reports
    synthesis results, refused measurements (non-finite, mislabelled, another run's, out of
    order), measurements that arrived before any controller existed, and each run's counters
    when the run ends (``run <id> ended``). Reasons are cut to 300 characters.
``/hinf_controller/synthesize`` (std_srvs/Trigger)
    Designs a controller from the controller node's current parameters. ``success`` says
    whether the design was made; ``message`` is the JSON of the design summary (gamma, orders,
    ICOV figures, discrete stability, ``swapped_at_sample``...) or ``{"error": reason}``. A
    failed design leaves the running controller in place.
``/hinf_controller/synthesis`` (std_msgs/String; RELIABLE, TRANSIENT_LOCAL, depth 1)
    JSON summary of the latest successful design (latched).

Lock-step (the plant's default mode): the plant publishes measurement ``k`` and waits for
control ``k``; then it applies it (``SampleLoop.apply``), publishes the state row, and either
ends the run (event ``finished`` or ``tripped``, after the last record block) or publishes
measurement ``k + 1``. The controller resets its state on measurement 0 of a new run (a new
run starts from rest, as the in-process simulation does), and only then: a new run id is
taken when no run is in progress, the current one ended, or the plant announced it.
Parameters are set through the nodes' ``set_parameters`` and ``set_parameters_atomically``
services; the scenario uses the atomic one, because the controller's settings are checked
together (a law that only exists for one plant kind must be changed together with the plant
kind).
"""

from __future__ import annotations

import array
import gc
import json
import math
import os
import re
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import Executor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from inverter_plant.parameters import LclParameters, LFilterParameters

__all__ = [
    "PLANT_NODE",
    "CONTROLLER_NODE",
    "SCENARIO_NODE",
    "MEASUREMENT_TOPIC",
    "CONTROL_TOPIC",
    "STATE_TOPIC",
    "RECORD_TOPIC",
    "TIMELINE_TOPIC",
    "EVENT_TOPIC",
    "CLOCK_TOPIC",
    "DIAGNOSTICS_TOPIC",
    "SYNTHESIS_TOPIC",
    "SYNTHESIZE_SERVICE",
    "STREAM_QOS",
    "RECORD_QOS",
    "RECORD_BLOCK_ROWS",
    "RECORD_FLUSH_PERIOD",
    "WALL_TIME",
    "LATCHED_QOS",
    "EVENT_QOS",
    "CLOCK_QOS",
    "DIAGNOSTICS_QOS",
    "SAMPLE",
    "PLANT_PARAMETER_PREFIX",
    "PLANT_PARAMETER_FIELDS",
    "MAX_SAMPLE_INDEX",
    "MessageError",
    "NamedArray",
    "RecordBlock",
    "short_text",
    "stamp_bytes",
    "plant_parameter_overrides",
    "samples_to_stamp",
    "json_message",
    "parse_json",
    "parameter_messages",
    "diagnostic_array",
    "make_executor",
    "spin_until",
    "init_ros",
    "freeze_startup_objects",
]

PLANT_NODE = "inverter_plant"
CONTROLLER_NODE = "hinf_controller"
SCENARIO_NODE = "scenario_runner"

MEASUREMENT_TOPIC = "/inverter/measurement"
CONTROL_TOPIC = "/inverter/control"
STATE_TOPIC = "/inverter/state"
RECORD_TOPIC = "/inverter/record"
TIMELINE_TOPIC = "/scenario/timeline"
EVENT_TOPIC = "/inverter/event"
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"
SYNTHESIS_TOPIC = "/hinf_controller/synthesis"
SYNTHESIZE_SERVICE = "/hinf_controller/synthesize"

#: Measurement and control: one message in flight per sample in lock-step.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Record blocks: KEEP_ALL, so that a recorder that falls behind slows the plant down instead of
#: losing rows (measured here: with KEEP_LAST 1000 a reader at 2 kHz kept 1650 of 20000
#: messages published in a burst; with KEEP_ALL the publisher waited and all 20000 arrived in
#: order).
RECORD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1000,  # unused by KEEP_ALL; kept for rmw implementations that read it
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: Rows per full record block, and the wall seconds after which a partial block goes out.
RECORD_BLOCK_ROWS = 1000
RECORD_FLUSH_PERIOD = 0.1
#: The record's last column: the plant's wall clock when it applied the sample.
WALL_TIME = "wall_time"
#: Timeline and synthesis summary: the last message reaches late subscribers.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: Run events: the last few reach late subscribers (they carry the run id).
EVENT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: /clock: reliable publisher, compatible with rclpy's best-effort time-source subscription.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: First name of every measurement, control and state message: the sample index.
SAMPLE = "sample"

#: The largest sample index a message may carry: every integer up to it is exact in float64.
MAX_SAMPLE_INDEX = 2**53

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


class MessageError(ValueError):
    """A sample-rate message that cannot be read: not a JointState, or a bad sample index."""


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


def samples_to_stamp(sample: int, sample_time: float) -> Time:
    """The stamp ``k * Ts`` as a ``builtin_interfaces/Time``."""
    total = round(sample * sample_time * 1e9)
    seconds, nanoseconds = divmod(total, 1_000_000_000)
    return Time(sec=int(seconds), nanosec=int(nanoseconds))


#: ``builtin_interfaces/Time`` as CDR little-endian: int32 sec, uint32 nanosec.
_STAMP = struct.Struct("<iI")
_STAMP_MARK = (0x1A2B3C4D, 0x2C3D4E5F)  # found once in the template, then cleared


def stamp_bytes(sample: int, sample_time: float) -> bytes:
    """The stamp ``k * Ts`` as the 8 CDR bytes of a ``builtin_interfaces/Time``."""
    seconds, nanoseconds = divmod(round(sample * sample_time * 1e9), 1_000_000_000)
    return _STAMP.pack(int(seconds), int(nanoseconds))


class NamedArray:
    """A JointState with one fixed list of signal names, as serialized CDR bytes.

    The sample-rate topics carry ``name = ["sample", *signals]``, ``position = [k,
    *values]`` and the run id in ``header.frame_id``. Publishers send bytes
    (``Publisher.publish`` accepts a serialized message) and subscribers take bytes
    (``raw=True``): the message is serialized once by rclpy into a template, cut to its exact
    CDR size (rclpy's output carries 8 bytes past the last field, which strict readers such as
    rosbags refuse), and each sample only writes its values and stamp into a copy of it, and
    reads them back as a float64 view. A message in any other layout (another ``frame_id``,
    extra fields, a different publisher's CDR) is deserialized instead, so every valid
    JointState with these names is accepted.

    Parameters
    ----------
    signal_names : sequence of str
        Names after ``sample``.
    include_sample : bool, default True
        False when `signal_names` already starts with ``sample`` (the state rows).
    frame_id : str, default ""
        The ``header.frame_id`` of the messages encoded (the run id).

    Examples
    --------
    >>> codec = NamedArray(["v_err", "i", "i_inv"], frame_id="run-1")
    >>> data = codec.encode(3, np.array([1.0, 2.0, 3.0]), 3, 5e-5)
    >>> message = deserialize_message(data, JointState)
    >>> list(message.name), list(message.position), message.header.stamp.nanosec
    (['sample', 'v_err', 'i', 'i_inv'], [3.0, 1.0, 2.0, 3.0], 150000)
    >>> codec.read(data)[0], codec.decode(serialize_message(message)).tolist()
    ('run-1', [3.0, 1.0, 2.0, 3.0])
    >>> NamedArray(["v_err"]).decode(data) is None  # other names
    True
    """

    def __init__(self, signal_names: Sequence[str], include_sample: bool = True, frame_id=""):
        names = [SAMPLE, *signal_names] if include_sample else list(signal_names)
        if not names or names[0] != SAMPLE:
            raise ValueError(f"the first name must be {SAMPLE!r}, got {names!r}")
        self.names: list[str] = names
        self.frame_id = str(frame_id)
        self.size = size = len(names)
        marks = np.arange(1.0, size + 1.0) * math.pi * 1e100  # values no name can contain
        message = JointState(name=names, position=array.array("d", marks.tobytes()))
        message.header.stamp = Time(sec=_STAMP_MARK[0], nanosec=_STAMP_MARK[1])
        message.header.frame_id = self.frame_id
        data = serialize_message(message)
        self._stamp_offset = _find_once(data, _STAMP.pack(*_STAMP_MARK))
        self._values_offset = _find_once(data, marks.tobytes())
        self._values_end = self._values_offset + 8 * size
        # The message ends with the empty velocity and effort (two uint32 counts).
        self._end = self._values_end + 8
        # What identifies this layout: the encapsulation kind (CDR, little-endian), every byte
        # between the stamp and the values but the alignment padding (which a serializer
        # leaves uninitialized: it differs between processes), and the empty velocity and
        # effort after the values.
        spans = [(0, data[:2])]
        spans += _cdr_spans(data, self._stamp_offset + 8, len(names))
        spans.append((self._values_end, data[self._values_end : self._end]))
        # One regular expression over the message: the spans literally, anything between them
        # (stamp, padding, values); matching it is one C call per message.
        pattern, at = b"", 0
        for offset, part in spans:
            if offset < at:
                raise RuntimeError("unexpected JointState serialization: overlapping fields")
            pattern += b".{%d}" % (offset - at) + re.escape(part)
            at = offset + len(part)
        # At most the 8 bytes rclpy appends may follow (8-byte alignment of the whole).
        self._layout = re.compile(pattern + b".{0,8}\\Z", re.DOTALL)
        template = bytearray(data[: self._end])
        template[self._stamp_offset : self._stamp_offset + 8] = bytes(8)
        template[self._values_offset : self._values_end] = bytes(8 * size)
        self._template = template
        self._values = np.frombuffer(template, np.float64, size, self._values_offset)
        self._matched: bytes | None = None  # the last message found in this layout

    def encode(
        self, sample: int, values: np.ndarray, stamp_sample: int, sample_time: float
    ) -> bytes:
        """The message ``[sample, *values]`` stamped ``stamp_sample * sample_time``."""
        return self.encode_stamped(sample, values, stamp_bytes(stamp_sample, sample_time))

    def encode_stamped(self, sample: int, values: np.ndarray, stamp: bytes) -> bytes:
        """The message ``[sample, *values]`` with the stamp's 8 CDR bytes (see `stamp_of`)."""
        self._values[0] = sample
        self._values[1:] = values
        offset = self._stamp_offset
        self._template[offset : offset + 8] = stamp
        return bytes(self._template)

    def encode_row(self, row: np.ndarray, stamp_sample: int, sample_time: float) -> bytes:
        """The message for a row that already starts with the sample index."""
        self._values[:] = row
        offset = self._stamp_offset
        self._template[offset : offset + 8] = stamp_bytes(stamp_sample, sample_time)
        return bytes(self._template)

    def _is_template(self, data: bytes) -> bool:
        if data is self._matched:
            return True
        if self._layout.match(data) is None:
            return False
        self._matched = data
        return True

    def read(self, data: bytes) -> tuple[str, np.ndarray] | None:
        """``(frame_id, [sample, *values])`` of a serialized JointState with these names.

        A float64 view of `data` for a message in this codec's layout; a new array for any
        other serialization of a JointState with exactly these names and values; None for a
        JointState with other names or another number of values.

        Raises
        ------
        MessageError
            If `data` is not a serialized JointState.
        """
        if self._is_template(data):
            return self.frame_id, np.frombuffer(data, np.float64, self.size, self._values_offset)
        message = _joint_state(data)
        if message.name != self.names or len(message.position) != self.size:
            return None
        return message.header.frame_id, np.array(message.position, dtype=np.float64)

    def decode(self, data: bytes) -> np.ndarray | None:
        """``[sample, *values]`` of a serialized JointState with these names, else None
        (see `read`)."""
        found = self.read(data)
        return None if found is None else found[1]

    def stamp_of(self, data: bytes) -> bytes:
        """The 8 CDR bytes of a serialized JointState's stamp (to stamp a reply with)."""
        if self._is_template(data):
            return data[self._stamp_offset : self._stamp_offset + 8]
        stamp = _joint_state(data).header.stamp
        return _STAMP.pack(stamp.sec, stamp.nanosec)

    @staticmethod
    def describe(data: bytes) -> str:
        """The names and value count of a serialized JointState, for a diagnostic."""
        try:
            message = _joint_state(data)
        except MessageError as exc:
            return str(exc)
        return short_text(f"{list(message.name)} with {len(message.position)} values", 200)

    @staticmethod
    def sample_of(row: np.ndarray) -> int:
        """The sample index of a decoded row (its first value).

        Raises
        ------
        MessageError
            If the row is empty or its index is not an integer in ``[0, MAX_SAMPLE_INDEX]``.
        """
        if len(row) == 0:
            raise MessageError("empty message: no sample index")
        index = float(row[0])
        if not (0 <= index <= MAX_SAMPLE_INDEX and index == int(index)):
            raise MessageError(
                f"sample index {index:.6g} is not an integer in [0, 2**53]"
                if math.isfinite(index)
                else f"sample index {index} is not an integer in [0, 2**53]"
            )
        return int(index)


def _joint_state(data: bytes) -> JointState:
    """A serialized JointState, deserialized; MessageError when it is not one."""
    try:
        return deserialize_message(data, JointState)
    except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds for bad bytes
        raise MessageError(
            f"undecodable JointState ({len(data)} bytes): {short_text(exc, 120)}"
        ) from None


def _cdr_spans(data: bytes, offset: int, n_names: int) -> list[tuple[int, bytes]]:
    """The non-padding byte spans of a JointState's frame_id, names and position length.

    CDR aligns each field to its size, counted from the end of the 4-byte encapsulation
    header; strings are a uint32 length (with the NUL) and the bytes.
    """

    def align(at: int, size: int) -> int:
        return at + (-(at - 4)) % size

    spans = []

    def string(at: int) -> int:
        at = align(at, 4)
        (length,) = struct.unpack_from("<I", data, at)
        spans.append((at, data[at : at + 4 + length]))
        return at + 4 + length

    offset = string(offset)  # header.frame_id
    offset = align(offset, 4)
    spans.append((offset, data[offset : offset + 4]))  # the name count
    offset += 4
    for _ in range(n_names):
        offset = string(offset)
    offset = align(offset, 4)
    spans.append((offset, data[offset : offset + 4]))  # the position count
    return spans


def _find_once(data: bytes, part: bytes) -> int:
    offset = data.find(part)
    if offset < 0 or data.find(part, offset + 1) >= 0:
        raise RuntimeError("unexpected JointState serialization: marker not found exactly once")
    return offset


class RecordBlock:
    """Consecutive recorded rows and their wall times, as ``std_msgs/Float64MultiArray``.

    ``layout.dim[0]``: label ``sample``, size = rows in the block; ``layout.dim[1]``: label =
    the column names joined by commas (the row's names, then ``wall_time``), size = columns;
    ``data``: the rows, row-major. The plant ships its recording this way (one message per
    block rather than per sample).

    Parameters
    ----------
    names : sequence of str
        Names of a row; the first is ``sample``.
    capacity : int
        Rows per full block.

    Examples
    --------
    >>> block = RecordBlock(["sample", "x"], capacity=2)
    >>> block.add(np.array([0.0, 1.5]), 10.0), block.add(np.array([1.0, 2.5]), 10.5)
    (False, True)
    >>> data = serialize_message(block.message())
    >>> RecordBlock.decode(data, ["sample", "x"]).tolist()
    [[0.0, 1.5, 10.0], [1.0, 2.5, 10.5]]
    >>> RecordBlock.rows_in(data)
    2
    """

    def __init__(self, names: Sequence[str], capacity: int):
        self.names = list(names)
        self.label = ",".join([*self.names, WALL_TIME])
        self._rows = np.empty((capacity, len(self.names) + 1))
        self.count = 0

    def add(self, row: np.ndarray, wall_time: float) -> bool:
        """Append a row and its wall time; True when the block is full."""
        target = self._rows[self.count]
        target[:-1] = row
        target[-1] = wall_time
        self.count += 1
        return self.count == len(self._rows)

    def message(self) -> Float64MultiArray:
        """The rows added since the last call, as a message; the block is emptied."""
        rows, columns = self.count, self._rows.shape[1]
        message = Float64MultiArray()
        message.layout.dim = [
            MultiArrayDimension(label=SAMPLE, size=rows, stride=rows * columns),
            MultiArrayDimension(label=self.label, size=columns, stride=columns),
        ]
        message.data = array.array("d", self._rows[:rows].tobytes())
        self.count = 0
        return message

    @staticmethod
    def rows_in(data: bytes) -> int:
        """How many rows a serialized block holds (``layout.dim[0].size``), without decoding it.

        Reads the CDR directly: the dimension count, the first label's length, then its size
        (uint32s aligned to 4 after the encapsulation header). 0 for anything else.
        """
        try:
            (dims,) = struct.unpack_from("<I", data, 4)
            (length,) = struct.unpack_from("<I", data, 8)
            offset = 12 + length
            offset += (-(offset - 4)) % 4
            (rows,) = struct.unpack_from("<I", data, offset)
        except struct.error:
            return 0
        return rows if dims == 2 and data[:2] == b"\x00\x01" else 0

    @staticmethod
    def decode(data: bytes, names: Sequence[str]) -> np.ndarray | None:
        """Rows (wall time last) of a serialized block with these row names, else None."""
        message = deserialize_message(data, Float64MultiArray)
        dims = message.layout.dim
        label = ",".join([*names, WALL_TIME])
        if len(dims) != 2 or dims[1].label != label or dims[1].size != len(names) + 1:
            return None
        if len(message.data) != dims[0].size * dims[1].size:
            return None
        return np.frombuffer(message.data, np.float64).reshape(dims[0].size, dims[1].size)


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


#: Executors ``make_executor`` knows.
EXECUTORS = ("events", "single")


def make_executor(kind: str | None = None, context=None):
    """An rclpy executor: ``"events"`` (rclpy.experimental.EventsExecutor) or ``"single"``.

    The EventsExecutor is about twice as fast on the lock-step path here (see
    benchmarks/bench_lockstep.py); it runs neither guard conditions nor coroutine callbacks,
    which none of the nodes use.

    Parameters
    ----------
    kind : str, optional
        Default: the environment variable ``INVERTER_EXECUTOR``, else ``"events"``.
    """
    kind = kind or os.environ.get("INVERTER_EXECUTOR", "events")
    if kind not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # an rclpy without it
            kind = "single"
        else:
            return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def spin_until(
    executor,
    done: Callable[[], bool],
    timeout: float | None,
    step: float = 0.05,
) -> bool:
    """Spin an executor until ``done()`` or the timeout (wall seconds; None: no limit).

    ``spin_once`` with a short timeout is used rather than ``spin``: rclpy's EventsExecutor
    does not return from ``spin`` on SIGINT here, and a bounded loop always ends.
    With the EventsExecutor each round runs every event for up to `step` seconds
    (``spin_until_future_complete`` on a future that never completes), so ``done()`` is seen
    at most `step` seconds late.

    Returns
    -------
    bool
        ``done()`` at the end.
    """

    deadline = None if timeout is None else time.monotonic() + timeout
    context = getattr(executor, "context", None)
    # rclpy's EventsExecutor (C++, not an rclpy.executors.Executor) runs one event per
    # spin_once; with a future that never completes, spin_until_future_complete runs every
    # event for up to `step` seconds in one call, which saves a Python round per event.
    slices = not isinstance(executor, Executor) and hasattr(executor, "spin_until_future_complete")
    never = Future() if slices else None
    while not done():
        if deadline is not None and time.monotonic() >= deadline:
            break
        if context is not None and not context.ok():
            break
        if context is None and not rclpy.ok():
            break
        if slices:
            wait = step if deadline is None else min(step, max(deadline - time.monotonic(), 1e-3))
            executor.spin_until_future_complete(never, timeout_sec=wait)
        else:
            executor.spin_once(timeout_sec=step)
    return done()


def init_ros(args: list[str] | None = None) -> threading.Event:
    """``rclpy.init`` for a node process, with SIGINT and SIGTERM setting the returned event.

    rclpy's own signal handlers are not installed: a KeyboardInterrupt raised while the
    EventsExecutor runs a callback reaches its C++ code and aborts the process. Instead the
    handlers only set the event, and the process's spin loop (:func:`spin_until`, which
    returns every 50 ms) ends cleanly. Call it from the main thread.
    """
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def request_stop(signum, frame):
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    return stop


def parameter_messages(values: Mapping[str, Any]) -> list:
    """rcl_interfaces/Parameter messages for a mapping of names to Python values."""
    from rclpy.parameter import Parameter

    return [Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]


def freeze_startup_objects() -> None:
    """Keep the objects made so far (modules, nodes) out of later garbage collections.

    A full collection traverses every tracked object: with numpy, scipy, python-control and
    rclpy loaded it stalls the lock-step loop each time one runs. After ``gc.freeze()`` it only
    traverses what was made since (the README's benchmark section has the measured effect).
    Call it once the nodes are built.
    """
    gc.freeze()


def run_node(make_node: Callable[[], Any], name: str, args: list[str] | None = None) -> int:
    """A node's process: build it, spin it until SIGINT or SIGTERM, shut down cleanly.

    Parameters
    ----------
    make_node : callable
        Builds the node; a ``ValueError`` (invalid parameters) ends the process with code 2.
    name : str
        For the error message.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``).

    Returns
    -------
    int
        The process's exit code.
    """
    stop = init_ros(args)
    try:
        node = make_node()
    except ValueError as exc:
        print(f"{name}: invalid parameters: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    freeze_startup_objects()
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until(executor, stop.is_set, None)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
