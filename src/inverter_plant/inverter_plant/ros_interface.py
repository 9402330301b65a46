"""The ROS 2 interface shared by the plant, controller and scenario nodes.

Topic and service names, QoS profiles, and the helpers that turn numpy arrays into messages and
back. Only ``common_interfaces`` types are used: ``sensor_msgs/JointState`` serves as a named
float array (``name`` = signal names, ``position`` = values, ``header.stamp`` = simulation time).

Protocol
--------
Nodes: ``inverter_plant`` (the simulated inverter), ``hinf_controller`` (the digital controller)
and ``scenario_runner`` (runs an experiment and writes its report).

``/inverter/measurement`` (JointState, plant -> controller; RELIABLE, KEEP_LAST 100, VOLATILE)
    ``name = ["sample", *model.measurements]``, ``position = [k, *y_k]``, stamp ``k * Ts``.
``/inverter/control`` (JointState, controller -> plant; same QoS)
    ``name = ["sample", *model.control_inputs]``, ``position = [k, *u_k]``: the control
    computed from measurement ``k``, with the same sample index and stamp.
``/inverter/state`` (JointState, plant -> anyone; RELIABLE, KEEP_ALL, VOLATILE)
    ``name = SampleLoop.record_names`` (``sample``, ``time``, the exogenous inputs, every plant
    output, ``command_<u>``), ``position`` = the row ``SampleLoop.apply`` returned for sample
    ``k``, stamp ``k * Ts``. One row per applied sample, published right after the next
    measurement (so that the controller computes while the plant publishes the row); the
    recorder checks that the indices are contiguous. KEEP_ALL: a recorder that falls behind
    holds the plant back (a reliable writer waits for it) rather than losing rows.
``/scenario/timeline`` (std_msgs/String, scenario -> plant; RELIABLE, TRANSIENT_LOCAL, depth 1)
    JSON ``{"timeline": Timeline.to_dict(), "run_id": str, "wait_for_recorder": bool}``. A
    timeline covers samples ``0 .. end_sample`` and every reference or disturbance change is
    stamped with the sample it takes effect at, so a lock-step run is deterministic. A run id
    is run once: a repeated delivery of the same run id is ignored. A new run id while a run is
    in progress ends that run (event ``tripped``, reason ``superseded by run ...``).
    ``wait_for_recorder`` (optional, default false): the plant also waits for a subscriber of
    ``/inverter/state`` before sample 0, so that no row is published before the recorder is
    matched.
``/inverter/event`` (std_msgs/String, plant -> anyone; RELIABLE, TRANSIENT_LOCAL, depth 10)
    JSON ``{"event": "started" | "finished" | "tripped", "sample": k, "reason": str,
    "run_id": str, "rows": n, "anomalies": {...}}``. ``sample`` is the sample the event
    happened at (the last applied sample for ``finished``, the tripping or pending sample for
    ``tripped``); ``rows`` is how many state rows the run published (``rows`` and
    ``anomalies``, the plant's sample-anomaly counters, are additions to the minimal event).
``/clock`` (rosgraph_msgs/Clock, plant; RELIABLE, KEEP_LAST 1)
    Simulation time, every ``clock_period`` of simulation time, so other nodes may set
    ``use_sim_time``.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray; RELIABLE, KEEP_LAST 100)
    The plant reports trips, refused timelines, duplicate, late, stray and future control
    indices, and a 1 Hz status; the controller reports synthesis results, refused (non-finite
    or mislabelled) measurements, lost and duplicate measurement indices, and measurements
    that arrived before any controller existed.
``/hinf_controller/synthesize`` (std_srvs/Trigger)
    Designs a controller from the controller node's current parameters. ``success`` says
    whether the design was made; ``message`` is the JSON of the design summary (gamma, orders,
    ICOV figures, discrete stability, ``swapped_at_sample``...) or ``{"error": reason}``. A
    failed design leaves the running controller in place.
``/hinf_controller/synthesis`` (std_msgs/String; RELIABLE, TRANSIENT_LOCAL, depth 1)
    JSON summary of the latest successful design (latched).

Lock-step (the plant's default mode): the plant publishes measurement ``k`` and waits for
control ``k``; then it applies it (``SampleLoop.apply``), publishes the state row, and either
ends the run (event ``finished`` or ``tripped``) or publishes measurement ``k + 1``. The
controller resets its state on measurement 0 (a new run starts from rest, as the in-process
simulation does). Parameters are set through the nodes' ``set_parameters`` and
``set_parameters_atomically`` services; the scenario uses the atomic one, because the
controller's settings are checked together (a law that only exists for one plant kind must be
changed together with the plant kind).
"""

from __future__ import annotations

import array
import json
import math
import os
import signal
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
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from inverter_plant.parameters import LclParameters, LFilterParameters
from inverter_plant.serialization import json_safe  # noqa: F401 - part of this interface

__all__ = [
    "PLANT_NODE",
    "CONTROLLER_NODE",
    "SCENARIO_NODE",
    "MEASUREMENT_TOPIC",
    "CONTROL_TOPIC",
    "STATE_TOPIC",
    "TIMELINE_TOPIC",
    "EVENT_TOPIC",
    "CLOCK_TOPIC",
    "DIAGNOSTICS_TOPIC",
    "SYNTHESIS_TOPIC",
    "SYNTHESIZE_SERVICE",
    "STREAM_QOS",
    "STATE_QOS",
    "LATCHED_QOS",
    "EVENT_QOS",
    "CLOCK_QOS",
    "DIAGNOSTICS_QOS",
    "SAMPLE",
    "PLANT_PARAMETER_PREFIX",
    "PLANT_PARAMETER_FIELDS",
    "NamedArray",
    "plant_parameter_overrides",
    "samples_to_stamp",
    "json_message",
    "json_safe",
    "parse_json",
    "parameter_messages",
    "diagnostic_array",
    "make_executor",
    "spin_until",
    "init_ros",
]

PLANT_NODE = "inverter_plant"
CONTROLLER_NODE = "hinf_controller"
SCENARIO_NODE = "scenario_runner"

MEASUREMENT_TOPIC = "/inverter/measurement"
CONTROL_TOPIC = "/inverter/control"
STATE_TOPIC = "/inverter/state"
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
#: State rows: KEEP_ALL, so that a recorder that falls behind slows the plant down instead of
#: losing rows (measured here: with KEEP_LAST 1000 a reader at 2 kHz kept 1650 of 20000 rows
#: published in a burst; with KEEP_ALL the publisher waited and all 20000 arrived in order).
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1000,  # unused by KEEP_ALL; kept for rmw implementations that read it
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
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


class NamedArray:
    """A reusable JointState for one fixed list of signal names, and its decoding.

    The first name is always ``sample``; the values are a sample index followed by the
    signals. The message object and its name list are built once and reused for every
    publication (rclpy serializes on ``publish``), which keeps the per-sample path short.

    Parameters
    ----------
    signal_names : sequence of str
        Names after ``sample``.
    include_sample : bool, default True
        False when `signal_names` already starts with ``sample`` (the state rows).

    Examples
    --------
    >>> codec = NamedArray(["v_err", "i", "i_inv"])
    >>> msg = codec.encode(3, np.array([1.0, 2.0, 3.0]), 5e-5)
    >>> list(msg.name), list(msg.position), msg.header.stamp.nanosec
    (['sample', 'v_err', 'i', 'i_inv'], [3.0, 1.0, 2.0, 3.0], 150000)
    >>> codec.matches(msg), NamedArray.sample_of(msg), NamedArray.values_of(msg).tolist()
    (True, 3, [1.0, 2.0, 3.0])
    """

    def __init__(self, signal_names: Sequence[str], include_sample: bool = True):
        names = [SAMPLE, *signal_names] if include_sample else list(signal_names)
        if not names or names[0] != SAMPLE:
            raise ValueError(f"the first name must be {SAMPLE!r}, got {names!r}")
        self.names: list[str] = names
        self.size = len(names)
        self._message = JointState()
        self._message.name = self.names
        # The message's position array is allocated once and written in place through a
        # float64 view (an array.array whose buffer is exported cannot be resized); rclpy
        # serializes it on publish, so no per-sample array or Time object is created.
        self._adopt_position()
        self._stamp = self._message.header.stamp

    def _adopt_position(self) -> None:
        # The setter may copy the array (without field checks it does): view the stored one.
        self._message.position = array.array("d", bytes(8 * self.size))
        self._position = self._message.position
        self._buffer = np.frombuffer(self._position, dtype=np.float64)

    def encode(self, sample: int, values: np.ndarray, sample_time: float) -> JointState:
        """The message for ``[sample, *values]`` stamped ``sample * sample_time`` (reused)."""
        return self.encode_values(sample, values, sample, sample_time)

    def encode_values(
        self, sample: int, values: np.ndarray, stamp_sample: int, sample_time: float
    ) -> JointState:
        """The message for ``[sample, *values]`` stamped ``stamp_sample * sample_time``."""
        message = self._prepare()
        buffer = self._buffer
        buffer[0] = sample
        buffer[1:] = values
        self._set_stamp(stamp_sample, sample_time)
        return message

    def encode_stamped(self, sample: int, values: np.ndarray, stamp: Time) -> JointState:
        """The message for ``[sample, *values]`` with a copy of ``stamp`` (reused)."""
        message = self._prepare()
        if len(values) + 1 == self.size:
            buffer = self._buffer
            buffer[0] = sample
            buffer[1:] = values
        else:  # not this codec's length: a message of that length, as it is
            message.position = array.array("d", [float(sample), *map(float, values)])
        own = self._stamp
        own.sec = stamp.sec
        own.nanosec = stamp.nanosec
        return message

    def encode_row(self, row: np.ndarray, stamp: Time) -> JointState:
        """The message for a row that already starts with the sample index (reused)."""
        message = self._fill_row(row)
        own = self._stamp
        own.sec = stamp.sec
        own.nanosec = stamp.nanosec
        return message

    def encode_row_at(self, row: np.ndarray, sample: int, sample_time: float) -> JointState:
        """`encode_row` stamped ``sample * sample_time`` (reused; no Time object created)."""
        message = self._fill_row(row)
        self._set_stamp(sample, sample_time)
        return message

    def _prepare(self) -> JointState:
        """The reused message, its own name list, stamp and position array in place."""
        message = self._message
        if message.position is not self._position:  # replaced: a preallocated one again
            self._adopt_position()
        if message.header.stamp is not self._stamp:
            message.header.stamp = self._stamp
        return message

    def _fill_row(self, row: np.ndarray) -> JointState:
        message = self._prepare()
        if len(row) == self.size:
            self._buffer[:] = row
        else:  # not this codec's length: a message of that length, as it is
            message.position = array.array("d", np.asarray(row, dtype=np.float64).tobytes())
        return message

    def _set_stamp(self, sample: int, sample_time: float) -> None:
        """The message's stamp set to ``sample * sample_time``, as `samples_to_stamp` does."""
        seconds, nanoseconds = divmod(round(sample * sample_time * 1e9), 1_000_000_000)
        stamp = self._stamp
        stamp.sec = int(seconds)
        stamp.nanosec = int(nanoseconds)

    def matches(self, message: JointState) -> bool:
        """The message carries exactly this list of names."""
        return message.name == self.names

    @staticmethod
    def sample_of(message: JointState) -> int:
        """The sample index of a message (its first value).

        Raises
        ------
        ValueError
            If the message is empty or its index is not a non-negative integer.
        """
        if not message.position:
            raise ValueError("empty message: no sample index")
        index = message.position[0]
        if not (index >= 0 and index == int(index)):
            raise ValueError(f"sample index {index!r} is not a non-negative integer")
        return int(index)

    @staticmethod
    def values_of(message: JointState) -> np.ndarray:
        """The values after the sample index, as a float64 view of the message's buffer."""
        return np.frombuffer(message.position, dtype=np.float64)[1:]

    @staticmethod
    def row_of(message: JointState) -> np.ndarray:
        """All values, the sample index included, as a float64 view."""
        return np.frombuffer(message.position, dtype=np.float64)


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
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until(executor, stop.is_set, None)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
