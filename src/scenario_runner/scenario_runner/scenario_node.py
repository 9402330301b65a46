"""ROS 2 node ``scenario_runner``: runs one experiment through the plant and controller nodes.

Steps, each with a bounded wait: load the experiment; set the plant node's and the controller
node's parameters from it (``/<node>/set_parameters_atomically``; a refusal aborts with the
reason); call ``/hinf_controller/synthesize`` (bounded by the experiment's
``synthesis_timeout`` plus ``synthesis_margin``; a failure aborts), once this node's report
child has put the design in the design cache if it was not there (the controller then reads
it: one design, one python-control import per command); publish the timeline;
record the plant's ``/inverter/record`` blocks (every signal of every sample) and every other
topic of the run until the plant's ``finished`` or ``tripped`` event (or ``run_timeout``);
write the report folder (:mod:`scenario_runner.report`) and the run's MCAP file. The process exits
with the outcome's code (:data:`scenario_runner.outcome.EXIT_CODES`: 0 finished, 1 tripped, 3
finished with anomalies, 4 failed) and prints the report's path.

While the run goes, every record block is also appended, as it arrives, to ``record.spool``
in the report folder (:class:`RecordSpool`): if this process dies, ``run_experiment`` writes
the report from it. A report written normally removes it.

A run is clean (``finished``) only if the plant, the controller and the recorder counted no
anomaly: the controller's counters come from its ``run <id> ended`` diagnostic, waited for
(bounded) after the plant's final event.

Parameters: ``experiment`` (a shipped experiment's name or a YAML path), ``report_dir`` (""
means ``reports/<experiment>-<timestamp>``), ``run_timeout`` (wall s for the run itself),
``start_timeout`` (wall s to wait for the other nodes' services and for the run to start),
``synthesis_margin`` (wall s added to the synthesis time limit), ``command_started`` (the
``time.time()`` at which ``run_experiment`` started; 0: this process's start).

The report's wall times cover the whole command, from its launch to the report written
(:data:`WALL_STAGES`). While the plant and the controller start, are set and synthesize, and
while the run goes, this node makes the design (for the controller too, see above), draws the
design's figures and simulates the THD repeats in a guarded child process (on every CPU of
the command until the run starts, then on this process's CPUs, not the run's, to which this
process returns once the design is made if ``run_experiment``'s prelude lent them to the
children's forkserver, :func:`scenario_runner.report_children.start_early`; at nice
:data:`BACKGROUND_NICENESS` once the design is made and until the run is over, as the
robustness analysis's child: a composed run shares this process's CPUs), and draws the time
response there while it writes the MCAP file. What depends on the experiment alone is read
from the reports' cache when an earlier report made it (:mod:`scenario_runner.report_cache`).

:meth:`ScenarioNode.run` blocks: call it from a thread other than the one spinning the node.
"""

from __future__ import annotations

import functools
import heapq
import json
import math
import os
import struct
import sys
import threading
import time
import uuid
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from hinf_controller.config import CONFIG_FIELDS, ControllerConfig
from inverter_plant.cdr_codec import NamedArray, RecordBlock, stamp_array
from inverter_plant.config import PLANT_CONFIG_FIELDS, PlantConfig
from inverter_plant.node_runtime import freeze_startup_objects, init_ros, make_executor, spin_until
from inverter_plant.plant_parameters_ros import PLANT_PARAMETER_FIELDS, PLANT_PARAMETER_PREFIX
from inverter_plant.process_clock import process_started
from inverter_plant.ros_messages import json_message, parameter_messages, parse_json
from inverter_plant.ros_names import (
    CLOCK_QOS,
    CLOCK_TOPIC,
    CONTROL_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    LATCHED_QOS,
    MEASUREMENT_TOPIC,
    PLANT_NODE,
    RECORD_QOS,
    RECORD_TOPIC,
    SCENARIO_NODE,
    STATE_TOPIC,
    SYNTHESIS_TOPIC,
    SYNTHESIZE_SERVICE,
    TIMELINE_TOPIC,
)
from inverter_plant.sample_loop import measurement_columns, record_names
from scenario_runner import report_cache
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import (
    Experiment,
    ExperimentError,
    default_report_dir,
    load_experiment,
)
from scenario_runner.mcap_log import McapLog
from scenario_runner.outcome import (
    ANOMALOUS,
    FAILED,
    FINISHED,
    NODES_DONE_NAME,
    TRIPPED,
    RunOutcome,
)
from scenario_runner.progress import ProgressLine
from scenario_runner.report import (
    PreparedReport,
    cached_preparation,
    draw_time_response,
    prepare_report,
    share_design,
    write_report,
)
from scenario_runner.report_children import (
    cached_analysis,
    command_cpus,
    report_preload,
    return_cpus,
    start_report_server,
)
from scenario_runner.report_notes import add_note
from scenario_runner.report_robustness import RobustnessJob

#: Diagnostics kept in a report (warnings and errors seen during the run).
_MAX_DIAGNOSTICS = 200
#: Wall seconds before a parameter request without an answer is first sent again (then
#: twice as long each time, up to `_REPLY_RETRY_MAX`).
_REPLY_RETRY = 0.25
_REPLY_RETRY_MAX = 3.0
#: The stages of the report's wall times, in order (s): the command's own start-up (its
#: imports, the file's validation, the launch); this process's start-up (imports, the node);
#: loading the experiment here (numpy and scipy only, no python-control); discovery of the
#: plant's and the controller's parameter services, and after the synthesis of their loop
#: topics (what remains of their start-up); their parameters; the synthesis; the run; the MCAP
#: file; the wait for the figures (drawn in a child while the run goes: only what is not
#: overlapped); the THD; the rest of the report; ``total`` from the command's launch to the
#: report written.
WALL_STAGES = (
    "command_startup",
    "scenario_startup",
    "experiment",
    "discovery",
    "parameters",
    "synthesis",
    "run",
    "mcap",
    "figures",
    "thd",
    "report",
    "total",
)
#: The nice value of the report's children (its figures, its robustness analysis) while the
#: run goes: a composed run shares this process's CPUs with them, and keeps its CPU so
#: (nice 19 gets about 1.5 % of a CPU beside a nice-0 thread that wants it).
BACKGROUND_NICENESS = 19
#: Wall seconds to wait for the last record rows once the plant's final event has arrived.
_ROWS_GRACE = 10.0
#: Wall seconds to wait for the controller's counters once the plant's final event has arrived.
_COUNTERS_GRACE = 3.0
#: The file in the report folder the record blocks are spooled to while the run goes, and the
#: one written when the plant's final event has arrived (the report is being made).
SPOOL_NAME = "record.spool"
FINAL_EVENT_NAME = "record.spool.end"
#: The topics a run's MCAP file holds as received (topic, type, QoS); the sample-rate topics
#: are written from the record (see `ScenarioNode._write_mcap`).
TAPPED_TOPICS = (
    (TIMELINE_TOPIC, String, LATCHED_QOS),
    (EVENT_TOPIC, String, EVENT_QOS),
    (CLOCK_TOPIC, Clock, CLOCK_QOS),
    (DIAGNOSTICS_TOPIC, DiagnosticArray, DIAGNOSTICS_QOS),
    (SYNTHESIS_TOPIC, String, LATCHED_QOS),
)


def type_name(message_type) -> str:
    """``package/msg/Name`` of a message class."""
    return f"{message_type.__module__.split('.')[0]}/msg/{message_type.__name__}"


def plant_parameters_of(experiment: Experiment) -> dict[str, Any]:
    """The plant node's parameters for an experiment (every plant field: the file's or NaN).

    From :meth:`Experiment.plant_settings`: the plant node checks them together when they are
    set (and says why it refuses them). A :class:`PlantConfig` here would discretize the plant
    and load scipy in this process, 0.22-0.27 s before the run (measured) that nothing else of
    the scenario needs.
    """
    settings = experiment.plant_settings()
    values = {
        name: float(settings[name]) if type(_PLANT_DEFAULTS[name]) is float else settings[name]
        for name in PLANT_CONFIG_FIELDS
    }
    values.update(_plant_fields(experiment.controller))
    return values


#: The plant node's defaults by field (the declared types: floats where these are floats).
_PLANT_DEFAULTS = {f.name: f.default for f in fields(PlantConfig)}


def controller_parameters_of(experiment: Experiment) -> dict[str, Any]:
    """The controller node's parameters for an experiment (typed as the node declares them)."""
    values = _typed(experiment.controller, ControllerConfig(), CONFIG_FIELDS)
    values.update(_plant_fields(experiment.controller))
    return values


def _typed(config, defaults, names) -> dict[str, Any]:
    """A config's fields as the node declares them (floats where the default is a float)."""
    values: dict[str, Any] = {}
    for name in names:
        value = getattr(config, name)
        values[name] = float(value) if type(getattr(defaults, name)) is float else value
    return values


def _plant_fields(config: ControllerConfig) -> dict[str, float]:
    given = config.plant_parameters
    return {
        PLANT_PARAMETER_PREFIX + field: float(given[field]) if field in given else math.nan
        for field in PLANT_PARAMETER_FIELDS
    }


@dataclass(frozen=True)
class _StreamLayout:
    """Where the sample-rate topics' values are in a recorded row."""

    measurements: tuple[str, ...]
    measurement_columns: tuple[int, ...]
    control_inputs: tuple[str, ...]
    record_names: tuple[str, ...]
    sample_time: float
    run_id: str


def _log_time(entry: tuple) -> int:
    return entry[3]


def sample_rate_messages(recorder: _Recorder, layout: _StreamLayout):
    """The run's measurement, control and state messages, serialized, from its record.

    Sample ``k``'s measurement is ``[k, *row[measurement columns]]`` (the plant records the
    measured outputs as measured), its control ``[k, *row[command columns]]``, its state the
    row; each stamped ``k * Ts``, as the nodes publish them. Yields ``(topic, type,
    bytes, log time ns)`` in sample order, at the wall time the plant applied the sample.
    Each stream is encoded at once (:meth:`NamedArray.encode_rows`), the same bytes as a
    message at a time.
    """
    kind = "sensor_msgs/msg/JointState"
    measurement = NamedArray(layout.measurements, frame_id=layout.run_id)
    control = NamedArray(layout.control_inputs, frame_id=layout.run_id)
    state = NamedArray(layout.record_names, include_sample=False, frame_id=layout.run_id)
    rows = recorder.data[: recorder.rows]
    wall = recorder.wall_time[: len(rows)]
    arrived = np.isfinite(wall)  # a row that never arrived has none
    rows, wall = rows[arrived], wall[arrived]
    samples = rows[:, 0].astype(np.int64)
    index = samples.astype(np.float64)[:, None]
    stamps = stamp_array(samples, layout.sample_time)
    n_control = len(layout.control_inputs)
    streams = (
        (
            MEASUREMENT_TOPIC,
            measurement.encode_rows(
                np.hstack([index, rows[:, list(layout.measurement_columns)]]), stamps
            ),
        ),
        (CONTROL_TOPIC, control.encode_rows(np.hstack([index, rows[:, -n_control:]]), stamps)),
        (STATE_TOPIC, state.encode_rows(rows, stamps)),
    )
    for i, wall_ns in enumerate((wall * 1e9).astype(np.int64).tolist()):
        for topic, messages in streams:
            yield topic, kind, messages[i].tobytes(), wall_ns


class RecordSpool:
    """The record blocks of a run, appended to a file as they arrive.

    The file is a JSON line (``run_id``, ``experiment``) and then each serialized block as a
    4-byte little-endian length and the bytes, written unbuffered: what the process received
    is in the file even if it is killed.

    Parameters
    ----------
    path : str or Path
    header : dict
    """

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb", buffering=0)  # noqa: SIM115 - closed by close()
        self._file.write(json.dumps(header).encode() + b"\n")

    def add(self, data: bytes) -> None:
        self._file.write(struct.pack("<I", len(data)) + bytes(data))

    def close(self) -> None:
        self._file.close()

    @staticmethod
    def read(path: str | Path) -> tuple[dict, list[bytes]]:
        """The header and the complete blocks of a spool (a block cut short is dropped)."""
        content = Path(path).read_bytes()
        line, _, rest = content.partition(b"\n")
        header = json.loads(line)
        blocks, at = [], 0
        while at + 4 <= len(rest):
            (size,) = struct.unpack_from("<I", rest, at)
            if at + 4 + size > len(rest):
                break
            blocks.append(rest[at + 4 : at + 4 + size])
            at += 4 + size
        return header, blocks


def stream_layout(experiment: Experiment, run_id: str) -> _StreamLayout:
    """Where an experiment's sample-rate values are in its recorded rows."""
    model = experiment.controller.plant_model()
    return _StreamLayout(
        model.measurements,
        measurement_columns(model),
        model.control_inputs,
        record_names(model),
        experiment.sample_time,
        run_id,
    )


class _Recorder:
    """The rows of one run, from the plant's ``/inverter/record`` blocks.

    While the run goes the blocks are kept serialized (a list append and a row count read from
    the CDR: the executor thread stays free for the lock-step path, which composed mode runs
    on the same thread); :meth:`decode` checks each block's column names and the sample
    indices (contiguous from 0) and fills a preallocated array, a missing row being NaN.
    """

    def __init__(self, names: tuple[str, ...], end_sample: int):
        self.names = list(names)
        self.end_sample = end_sample
        self.raw: list[bytes] = []
        self.count = 0  # rows received so far
        self.data = np.empty((0, len(names)))
        self.wall_time = np.empty(0)
        self.rows = 0  # rows 0 .. rows - 1 (a missing one is NaN)
        self.valid = 0  # rows decoded
        self.anomalies = {"missing_rows": 0, "duplicate_rows": 0, "mislabelled_blocks": 0}

    def add(self, data: bytes) -> None:
        """A serialized block as it arrived (executor thread)."""
        self.raw.append(data)
        self.count += RecordBlock.rows_in(data)

    def decode(self) -> None:
        """Place the rows received, in order of arrival."""
        data = np.full((self.end_sample + 1, len(self.names) + 1), np.nan)  # + wall time
        expected = 0
        valid = 0
        started = False
        for raw in self.raw:
            block = RecordBlock.decode(raw, self.names)
            if block is None:
                self.anomalies["mislabelled_blocks"] += 1
                continue
            for row in block:  # a block is contiguous in a good run: a few checks per row
                sample = int(row[0])
                if not started:
                    if sample != 0:  # a row of an earlier run, still in flight
                        continue
                    started = True
                if sample != expected:
                    if sample < expected or sample > self.end_sample:
                        self.anomalies["duplicate_rows"] += 1
                        continue
                    self.anomalies["missing_rows"] += sample - expected
                data[sample] = row
                expected = sample + 1
                valid += 1
        self.data = data[:, :-1]
        self.wall_time = data[:, -1]
        self.rows = expected
        self.valid = valid

    def recording(self, trip_reason: str | None) -> Recording:
        return Recording(tuple(self.names), self.data[: self.rows].copy(), trip_reason)


class _ReportAhead:
    """The report's work that can be done before the run ends, in a guarded child process
    (on this process's CPUs; a thread here only waits for it, the GIL stays free).

    At the start of a run the child re-makes the design and draws its figures and the THD
    repeats (:func:`scenario_runner.report.prepare_report`), while the plant and the
    controller start, synthesize and run; after the run it may use every CPU (the run's is
    free) and draws the time response (:func:`scenario_runner.report.draw_time_response`)
    while this process writes the MCAP file.

    With `share_design`, the child first makes the design at this process's nice value and
    keeps it in the design cache (:func:`scenario_runner.report.share_design`), for the
    controller node to read: :meth:`wait_design` waits for that. The child (and its
    forkserver, whose imports come first) runs on `cpus` until :meth:`confine`.

    Given `prepared` (read from the reports' cache here), the child only draws the time
    response; without `numerics` its forkserver imports no python-control (about 1.5 s of
    CPU beside the nodes' start-up).
    """

    def __init__(
        self,
        experiment: Experiment,
        folder: str,
        timeout: float,
        share_design: bool = False,
        cpus: set[int] | None = None,
        prepared: PreparedReport | None = None,
        numerics: bool = True,
    ):
        from hinf_controller.guard import GuardedProcess

        self._guarded = GuardedProcess(
            preload=report_preload(numerics),
            niceness=0 if share_design else BACKGROUND_NICENESS,
            cpus=cpus,
            numerics=numerics,
        )
        self._timeout = timeout
        self._prepared: PreparedReport | None = prepared
        self._notes: list[str] = []
        self._design_shared = threading.Event()
        if not share_design:
            self._design_shared.set()
        self._thread = self._start(self._prepare, experiment, folder)

    @staticmethod
    def _start(target, *args) -> threading.Thread:
        thread = threading.Thread(target=target, args=args, name="scenario_runner-report")
        thread.daemon = True
        thread.start()
        return thread

    def _call(self, function, args):
        from hinf_controller.guard import ComputationFailed, ComputationTimeout

        try:
            return self._guarded.call(function, args, timeout=self._timeout)
        except (ComputationFailed, ComputationTimeout) as exc:
            self._notes.append(f"{function.__name__} failed in its child process: {exc}")
            return None

    def _prepare(self, experiment: Experiment, folder: str) -> None:
        if self._prepared is not None:  # read from the cache: the child only draws, later
            try:
                self._guarded.start()
            except Exception as exc:  # noqa: BLE001 - the report draws the figure itself
                self._notes.append(f"the report's child did not start: {exc}")
            return
        if not self._design_shared.is_set():
            try:
                shared = self._call(share_design, (experiment,))
                if shared is not None:
                    self._notes.append(f"controller design: {shared}")
            finally:
                self._guarded.set_niceness(BACKGROUND_NICENESS)
                self._design_shared.set()
        cache = report_cache.cache_dir()
        args = (experiment, folder, None if cache is None else str(cache))
        self._prepared = self._call(prepare_report, args)

    def wait_design(self, timeout: float) -> bool:
        """Wait until the design is in the design cache, or known not to be put there
        (at most `timeout` s); False if the wait ran out."""
        return self._design_shared.wait(timeout)

    def _draw(self, preparing, folder: str, experiment: Experiment, recording) -> None:
        preparing.join(self._timeout)
        if preparing.is_alive() or self._prepared is None:
            self._prepared = None
            return
        drawn = self._call(draw_time_response, (folder, experiment, recording))
        if drawn is not None and self._prepared is not None:
            files, notes = drawn
            self._prepared.figures[:0] = files
            self._prepared.notes += notes
        elif self._prepared is not None:
            self._prepared = None  # the report draws its figures itself

    def draw_time_response(self, folder: str, experiment: Experiment, recording) -> None:
        """Draw the run's time response once the preparation is done (returns at once)."""
        self._thread = self._start(self._draw, self._thread, folder, experiment, recording)

    def result(self) -> PreparedReport | None:
        """What was prepared, or None (the report then makes it all itself)."""
        self._thread.join(self._timeout)
        if self._thread.is_alive():
            self._notes.append(f"the report's child did not finish within {self._timeout:g} s")
            return None
        prepared = self._prepared
        if prepared is not None:
            prepared.notes += self._notes
        return prepared

    def failures(self) -> list[str]:
        """Why the child's calls failed (the report's notes; :meth:`result` puts them in the
        preparation it returns, and a report made without one has them from here)."""
        return list(self._notes)

    def confine(self, cpus: set[int]) -> None:
        """The run starts: the child runs on `cpus` only."""
        self._guarded.set_cpus(cpus)

    def release_cpus(self, cpus: set[int] | None) -> None:
        """Let the child run at this process's nice value, on `cpus` (the run is over)."""
        self._guarded.release(cpus)

    def close(self) -> None:
        self._guarded.close()


class ScenarioNode(Node):
    """The ``scenario_runner`` node (see the module docstring)."""

    def __init__(self, **node_options):
        super().__init__(SCENARIO_NODE, **node_options)
        self.declare_parameter("experiment", "grid_forming_case_iv")
        self.declare_parameter("report_dir", "")
        self.declare_parameter("run_timeout", 600.0)
        self.declare_parameter("start_timeout", 120.0)
        self.declare_parameter("synthesis_margin", 15.0)
        self.declare_parameter("record_mcap", True)
        self.declare_parameter("command_started", 0.0)
        self._timeline_pub = self.create_publisher(String, TIMELINE_TOPIC, LATCHED_QOS)
        self.create_subscription(
            Float64MultiArray, RECORD_TOPIC, self._on_record, RECORD_QOS, raw=True
        )
        # The other topics of a run, kept serialized for the MCAP file (a list append each).
        self._tap: list[tuple[str, str, bytes, int]] | None = None
        self._layout: _StreamLayout | None = None
        for topic, message_type, qos in TAPPED_TOPICS:
            callback = functools.partial(self._on_tap, topic, type_name(message_type))
            self.create_subscription(message_type, topic, callback, qos, raw=True)
        self.create_subscription(String, EVENT_TOPIC, self._on_event, EVENT_QOS)
        self.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, DIAGNOSTICS_QOS
        )
        self._parameter_clients = {
            node: self.create_client(SetParametersAtomically, f"/{node}/set_parameters_atomically")
            for node in (PLANT_NODE, CONTROLLER_NODE)
        }
        self._synthesize = self.create_client(Trigger, SYNTHESIZE_SERVICE)
        self._recorder: _Recorder | None = None
        self._run_id: str | None = None
        self._events: dict[str, dict] = {}
        self._event_arrived = threading.Event()
        self._diagnostics: list[dict] = []
        self._collect_diagnostics = False
        self._abort_reason: str | None = None
        self._abort = threading.Event()
        self._controller_final: dict | None = None
        self._spool: RecordSpool | None = None
        self.report_path: Path | None = None
        self._ready = time.time()

    # --- callbacks (executor thread) -------------------------------------------------------

    def _on_record(self, message: bytes) -> None:
        recorder = self._recorder
        if recorder is not None:
            recorder.add(message)
            spool = self._spool
            if spool is not None:
                spool.add(message)

    def _on_tap(self, topic: str, message_type: str, message: bytes) -> None:
        tap = self._tap
        if tap is not None:
            tap.append((topic, message_type, message, time.time_ns()))

    def _on_event(self, message: String) -> None:
        try:
            event = parse_json(message)
        except ValueError:
            return
        if self._run_id is None or event.get("run_id") != self._run_id:
            return
        self._events[str(event.get("event"))] = event
        self._event_arrived.set()

    def _on_diagnostics(self, message: DiagnosticArray) -> None:
        if not self._collect_diagnostics:
            return
        for status in message.status:
            if status.name.startswith(CONTROLLER_NODE) and status.message.startswith(
                f"run {self._run_id} ended"
            ):
                self._controller_final = {kv.key: kv.value for kv in status.values}
            if status.level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR):
                if len(self._diagnostics) < _MAX_DIAGNOSTICS:
                    self._diagnostics.append(
                        {
                            "name": status.name,
                            "level": "warn" if status.level == DiagnosticStatus.WARN else "error",
                            "message": status.message,
                            "values": {kv.key: kv.value for kv in status.values},
                        }
                    )

    def abort(self, reason: str) -> None:
        """Stop a run in progress (from any thread); the report says why."""
        self._abort_reason = reason
        self._abort.set()
        self._event_arrived.set()

    # --- the sequence (worker thread) ------------------------------------------------------

    def _parameter(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _wait_future(self, future, timeout: float):
        done = threading.Event()  # set from the executor thread: no polling delay
        future.add_done_callback(lambda _: done.set())
        deadline = time.monotonic() + timeout
        while not future.done():
            remaining = deadline - time.monotonic()
            if self._abort.is_set() or remaining <= 0:
                return None
            done.wait(min(remaining, 0.05))
        return future.result()

    def _wait_service(self, client, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if self._abort.is_set() or time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _set_parameters(self, requests: dict[str, dict[str, Any]], timeout: float) -> str | None:
        """Set each node's parameters at once (the nodes in parallel); None on success, else
        why not."""
        pending = {
            node: SetParametersAtomically.Request(parameters=parameter_messages(values))
            for node, values in requests.items()
        }
        # Right after discovery a reply can be lost (the service's "failed to send response":
        # this client's reply reader not matched yet). Setting the same values again is
        # harmless, so a request without an answer is repeated, after 0.25 s, then twice as
        # long each time, until the timeout.
        deadline = time.monotonic() + timeout
        retry = _REPLY_RETRY
        while pending and not self._abort.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            attempts = {
                node: self._parameter_clients[node].call_async(request)
                for node, request in pending.items()
            }
            wait_until = time.monotonic() + min(retry, remaining)
            for node, attempt in attempts.items():
                response = self._wait_future(attempt, max(wait_until - time.monotonic(), 0.0))
                if response is None:
                    self._parameter_clients[node].remove_pending_request(attempt)
                    continue
                del pending[node]
                if not response.result.successful:
                    return f"{node} refused the experiment's parameters: {response.result.reason}"
            retry = min(2 * retry, _REPLY_RETRY_MAX)
        for node in pending:
            client = self._parameter_clients[node]
            return f"{client.srv_name} did not answer within {timeout:g} s"
        return None

    def run(self) -> RunOutcome:
        """Run the experiment and write the report; returns the outcome."""
        process_start = process_started()
        command_started = float(self._parameter("command_started")) or process_start
        wall: dict[str, float] = {}  # in the order of WALL_STAGES
        if command_started < process_start:
            wall["command_startup"] = process_start - command_started
        wall["scenario_startup"] = max(self._ready - process_start, 0.0)
        name = str(self._parameter("experiment"))
        report_dir = str(self._parameter("report_dir")) or default_report_dir(name)
        experiment = None
        recorder = None
        ahead = None
        at = time.monotonic()
        robustness = None
        try:
            experiment = load_experiment(name)
        except ExperimentError as exc:
            outcome = RunOutcome(FAILED, str(exc))
        else:
            wall["experiment"] = time.monotonic() - at
            limit = experiment.controller.synthesis_timeout + float(
                self._parameter("synthesis_margin")
            )
            # Until the run starts, the report's children may use the CPUs of the plant and
            # the controller, which wait for the scenario then.
            cpus = command_cpus()
            share = _design_to_share(experiment)
            prepared, analysis = _cached_report(experiment, report_dir)
            # Started here unless run_experiment had this process start it early.
            start_report_server(analysis is None, cpus)
            ahead = _ReportAhead(
                experiment, report_dir, limit, share, cpus, prepared, numerics=analysis is None
            )
            robustness = RobustnessJob(
                experiment, niceness=BACKGROUND_NICENESS, cpus=cpus, cached=analysis
            )
            outcome, recorder = self._run(experiment, wall, report_dir, ahead, robustness)
            ahead.release_cpus(cpus)
            robustness.release(cpus)
        return_cpus()  # if the run ended before the design was made (or never began)
        outcome.wall_time = wall
        outcome.diagnostics = list(self._diagnostics)
        recording = None
        if recorder is not None and recorder.rows > 0:
            recording = recorder.recording(outcome.reason if outcome.status == TRIPPED else None)
        if robustness is not None and self._abort_reason:  # stopped: the report cannot wait
            robustness = robustness.result(wait=5.0)
        prepared = None
        try:
            if ahead is not None and outcome.design is not None:
                ahead.draw_time_response(report_dir, experiment, recording)
            mcap = None
            if self._tap is not None:  # before the report, so that its time is in the report
                at = time.monotonic()
                mcap = self._write_mcap(Path(report_dir) / "run.mcap", recorder)
                wall["mcap"] = time.monotonic() - at
            if ahead is not None and outcome.design is not None:
                at = time.monotonic()
                prepared = ahead.result()
                wall["figures"] = time.monotonic() - at  # the child's work not overlapped
            self.report_path = write_report(
                report_dir,
                experiment,
                recording,
                outcome,
                name,
                prepared,
                command_started,
                robustness=robustness,
            )
        finally:
            if ahead is not None:
                ahead.close()
        if mcap is not None:
            add_note(self.report_path, mcap)
        if ahead is not None and outcome.design is not None and prepared is None:
            # Made here: say why the child did not.
            for failure in ahead.failures():
                add_note(self.report_path, f"{failure}; the report made its figures here")
        design_cache = (outcome.design or {}).get("design_cache")
        if design_cache:  # where the controller's design came from (its cache, or made now)
            add_note(self.report_path, f"controller: {design_cache}")
        if self._spool is not None:  # the report holds what it held
            self._spool.close()
            self._spool.path.unlink(missing_ok=True)
            Path(report_dir, FINAL_EVENT_NAME).unlink(missing_ok=True)
            Path(report_dir, NODES_DONE_NAME).unlink(missing_ok=True)
            self._spool = None
        self.get_logger().info(
            f"{outcome.status}{': ' + outcome.reason if outcome.reason else ''}; "
            f"report in {self.report_path}"
        )
        return outcome

    def _write_mcap(self, path: Path, recorder: _Recorder | None) -> str:
        """Write the run's MCAP file; returns the report's note about it."""
        tap, self._tap = self._tap, None
        path.parent.mkdir(parents=True, exist_ok=True)
        streams = sample_rate_messages(recorder, self._layout) if recorder is not None else []
        log = McapLog(path)
        count = 0
        for topic, message_type, data, stamp in heapq.merge(streams, tap, key=_log_time):
            log.write(topic, message_type, data, stamp)
            count += 1
        log.close()
        return (
            f"every topic of the run is in {path.name} ({count} messages, ROS 2 schemas: "
            "PlotJuggler and Foxglove open it, ros2 bag play replays it); the sample-rate "
            f"topics {MEASUREMENT_TOPIC}, {CONTROL_TOPIC} and {STATE_TOPIC} are written from "
            f"the plant's {RECORD_TOPIC} blocks, with the names, values and stamps the plant "
            "and the controller published, at the wall time the plant applied each sample"
        )

    def _run(
        self,
        experiment: Experiment,
        wall: dict,
        report_dir: str,
        ahead: _ReportAhead,
        robustness: RobustnessJob,
    ) -> tuple[RunOutcome, _Recorder | None]:
        start_timeout = float(self._parameter("start_timeout"))
        t0 = time.monotonic()  # discovery: what remains of the other nodes' start-up
        for node, client in self._parameter_clients.items():
            if not self._wait_service(client, start_timeout - (time.monotonic() - t0)):
                problem = (
                    f"{client.srv_name} is not available within {start_timeout:g} s "
                    f"(is {node} running?)"
                )
                return RunOutcome(FAILED, self._abort_reason or problem), None
        wall["discovery"] = time.monotonic() - t0
        t0 = time.monotonic()
        problem = self._set_parameters(
            {
                PLANT_NODE: plant_parameters_of(experiment),
                CONTROLLER_NODE: controller_parameters_of(experiment),
            },
            start_timeout,
        )
        if problem is not None:
            return RunOutcome(FAILED, self._abort_reason or problem), None
        wall["parameters"] = time.monotonic() - t0

        t0 = time.monotonic()
        limit = experiment.controller.synthesis_timeout + float(self._parameter("synthesis_margin"))
        if not self._wait_service(self._synthesize, start_timeout):
            reason = f"{SYNTHESIZE_SERVICE} is not available (is {CONTROLLER_NODE} running?)"
            return RunOutcome(FAILED, self._abort_reason or reason), None
        # The report's child makes the design: the controller then reads it from the cache.
        ahead.wait_design(limit)
        return_cpus()  # the report's forkserver has made its imports
        response = self._wait_future(self._synthesize.call_async(Trigger.Request()), limit)
        wall["synthesis"] = time.monotonic() - t0
        if response is None:
            reason = self._abort_reason or f"{SYNTHESIZE_SERVICE} did not answer within {limit:g} s"
            return RunOutcome(FAILED, reason), None
        try:
            answer = json.loads(response.message)
        except ValueError:
            answer = {"error": response.message}
        if not response.success:
            reason = f"synthesis failed: {answer.get('error', response.message)}"
            return RunOutcome(FAILED, reason, design=answer), None
        design = answer

        own = os.sched_getaffinity(0)  # the run's CPU stays the plant's and the controller's
        ahead.confine(own)
        robustness.confine(own)
        run_id = f"{experiment.name}-{uuid.uuid4().hex[:12]}"
        self._layout = stream_layout(experiment, run_id)
        recorder = _Recorder(self._layout.record_names, experiment.timeline.end_sample)
        self._spool = RecordSpool(
            Path(report_dir) / SPOOL_NAME, {"run_id": run_id, "experiment": experiment.name}
        )
        self._controller_final = None
        self._events = {}
        self._event_arrived.clear()
        self._run_id = run_id
        self._recorder = recorder
        self._diagnostics.clear()
        self._collect_diagnostics = True
        self._tap = [] if self._parameter("record_mcap") else None
        self._timeline_pub.publish(
            json_message(
                {
                    "timeline": experiment.timeline.to_dict(),
                    "run_id": run_id,
                    "wait_for_recorder": True,
                }
            )
        )
        t0 = time.monotonic()
        run_timeout = float(self._parameter("run_timeout"))
        progress = ProgressLine()
        end_time = experiment.timeline.end_sample * experiment.sample_time

        def show_progress():
            simulated = recorder.count * experiment.sample_time
            progress.show(f"{experiment.name}: t = {simulated:.4f} s of {end_time:.4g} s")

        final = self._wait_event(
            ("finished", "tripped"), "started", start_timeout, run_timeout, show_progress
        )
        progress.close()
        if final is not None:  # run_experiment: the run is over, the report is being made
            Path(report_dir, FINAL_EVENT_NAME).write_text(json.dumps(final))
        wall["run"] = time.monotonic() - t0
        outcome = RunOutcome(FAILED, "", run_id=run_id, design=design)
        if final is None:
            outcome.reason = self._abort_reason or (
                f"the run did not start within {start_timeout:g} s (is {PLANT_NODE} running?)"
                if "started" not in self._events
                else f"the run did not end within run_timeout = {run_timeout:g} s"
            )
        else:
            rows = int(final.get("rows", 0))
            deadline = time.monotonic() + _ROWS_GRACE
            while recorder.count < rows and time.monotonic() < deadline:
                time.sleep(0.01)
            deadline = time.monotonic() + _COUNTERS_GRACE
            while self._controller_final is None and time.monotonic() < deadline:
                time.sleep(0.01)
            Path(report_dir, NODES_DONE_NAME).touch()  # run_experiment may stop those two now
        self._collect_diagnostics = False
        self._recorder = None
        recorder.decode()
        if final is not None:
            outcome.end_sample = int(final.get("sample", 0))
            outcome.status = FINISHED if final["event"] == "finished" else TRIPPED
            outcome.reason = str(final.get("reason", ""))
            if recorder.valid < rows:
                outcome.status = FAILED if outcome.status == FINISHED else outcome.status
                shortfall = f"only {recorder.valid} of the {rows} recorded rows arrived"
                outcome.reason = f"{outcome.reason}; {shortfall}" if outcome.reason else shortfall
            outcome.anomalies.update(
                {f"plant_{k}": v for k, v in (final.get("anomalies") or {}).items()}
            )
            outcome.deadlines = final.get("deadlines")
            outcome.retransmissions = {
                f"plant_{k}": int(v) for k, v in (final.get("retransmissions") or {}).items()
            }
        # The loop's own rate: rows per wall second between the first and the last row (the
        # plant's clock), without the start-up and the end of the run.
        applied = recorder.wall_time[np.isfinite(recorder.wall_time)]
        if len(applied) > 1 and applied[-1] > applied[0]:
            wall["samples_per_second"] = (len(applied) - 1) / (applied[-1] - applied[0])
            # The same from the median time between rows: what a sample takes when nothing
            # preempts the loop (other work on the CPUs stretches some samples, not most).
            period = float(np.median(np.diff(applied)))
            if period > 0:
                wall["samples_per_second_median_period"] = 1.0 / period
        if final is not None and recorder.valid and "thread_cpu_seconds" in final:
            # CPU seconds per row of the plant's executor thread (composed: every node's).
            wall["cpu_per_sample"] = float(final["thread_cpu_seconds"]) / recorder.valid
        outcome.anomalies.update({f"recorder_{k}": v for k, v in recorder.anomalies.items()})
        outcome.anomalies.update(self._controller_anomalies())
        if self._controller_final is not None and "repeated_answers" in self._controller_final:
            repeated = int(self._controller_final["repeated_answers"])
            outcome.retransmissions["controller_repeated_answers"] = repeated
        if final is not None and self._controller_final is None:
            outcome.diagnostics.append(
                {
                    "name": SCENARIO_NODE,
                    "level": "warn",
                    "message": f"the controller's counters of run {run_id} did not arrive "
                    f"within {_COUNTERS_GRACE:g} s (controller process gone?)",
                    "values": {},
                }
            )
        counted = {k: v for k, v in outcome.anomalies.items() if v}
        if outcome.status == FINISHED and counted:
            outcome.status = ANOMALOUS
            outcome.reason = (
                "the timeline ran to its end, but "
                + ", ".join(f"{k} = {v}" for k, v in counted.items())
                + " (each refused message changed nothing; the run is still not clean)"
            )
        return outcome, recorder

    def _wait_event(
        self, final_events, start_event, start_timeout, run_timeout, tick=None
    ) -> dict | None:
        deadline = time.monotonic() + start_timeout
        while not self._abort.is_set():
            if tick is not None:
                tick()
            for name in final_events:
                if name in self._events:
                    return self._events[name]
            if start_event in self._events and deadline is not None:
                deadline = time.monotonic() + run_timeout  # from the start of the run
                start_event = None
            if time.monotonic() > deadline:
                return None
            self._event_arrived.wait(0.05)
            self._event_arrived.clear()
        return None

    def _controller_anomalies(self) -> dict:
        """The controller's counters of this run: its ``run <id> ended`` diagnostic, else the
        latest it published with an anomaly."""
        latest: dict[str, int] = {}
        sources = [
            entry["values"]
            for entry in self._diagnostics
            if entry["name"].startswith(CONTROLLER_NODE)
            and entry["values"].get("run_id") == self._run_id
        ]
        if self._controller_final is not None:
            sources.append(self._controller_final)
        for values in sources:
            for key, value in values.items():
                if key.endswith("measurements") or key == "measurements_without_controller":
                    try:
                        latest[f"controller_{key}"] = int(value)
                    except ValueError:
                        pass
        return latest


def _design_to_share(experiment: Experiment) -> bool:
    """Whether the report's child should design the controller for the controller node: a
    design cache is kept and does not hold this design (read here without python-control)."""
    from hinf_controller import design_cache

    if report_cache.cache_dir() is None:
        return False
    return design_cache.lookup(experiment.controller)[0] is None


def _cached_report(experiment: Experiment, report_dir: str):
    """``(prepared, robustness)``: what the reports' cache holds of this experiment's report,
    read here (each None when not there), so that a warm run starts no child that imports
    python-control only to read it."""
    folder = report_cache.cache_dir()
    if folder is None:
        return None, None
    return cached_preparation(experiment, report_dir, str(folder)), cached_analysis(experiment)


def report_from_spool(
    report_dir: str | Path, experiment: Experiment, spool: Path, reason: str
) -> Path:
    """The report of a run whose scenario process died: the rows it had spooled.

    The outcome is ``failed`` with `reason`; the spool is removed once the report holds it.
    """
    header, blocks = RecordSpool.read(spool) if spool.is_file() else ({}, [])
    recorder = _Recorder(stream_layout(experiment, "").record_names, experiment.timeline.end_sample)
    for block in blocks:
        recorder.add(block)
    recorder.decode()
    outcome = RunOutcome(FAILED, reason, run_id=str(header.get("run_id", "")))
    outcome.anomalies.update({f"recorder_{k}": v for k, v in recorder.anomalies.items()})
    recording = recorder.recording(None) if recorder.rows > 0 else None
    path = write_report(report_dir, experiment, recording, outcome, experiment.name)
    add_note(
        path,
        f"written by run_experiment from {len(blocks)} record block(s) ({recorder.valid} rows) "
        f"the scenario had spooled to {SPOOL_NAME}; no run.mcap, no controller counters",
    )
    spool.unlink(missing_ok=True)
    return path


def run_with_executor(
    scenario: ScenarioNode, executor, stop: threading.Event | None = None
) -> RunOutcome:
    """Run the scenario in a worker thread while this thread spins the executor.

    When `stop` is set (SIGINT or SIGTERM, see :func:`inverter_plant.node_runtime.init_ros`)
    the run is aborted; the report is still written.
    """
    stop = stop or threading.Event()
    result: dict[str, Any] = {}
    finished = Future()  # wakes the spin as soon as the run is over (its report written)

    def work():
        try:
            result["outcome"] = scenario.run()
        except Exception as exc:  # noqa: BLE001 - re-raised below
            result["error"] = exc
        finally:
            finished.set_result(None)

    worker = threading.Thread(target=work, name="scenario_runner-run", daemon=True)
    worker.start()
    spin_until(executor, lambda: stop.is_set() or finished.done(), None, wake=finished)
    if not finished.done():
        scenario.abort("interrupted (SIGINT or SIGTERM)")
        spin_until(executor, finished.done, 30.0, wake=finished)
    worker.join(5.0)
    if "error" in result:
        raise result["error"]
    if "outcome" not in result:
        return RunOutcome(FAILED, scenario._abort_reason or "the scenario did not complete")
    return result["outcome"]


def main(args: list[str] | None = None) -> int:
    """Run one experiment (see the module docstring); the exit code of its outcome."""
    stop = init_ros(args)
    node = ScenarioNode()
    freeze_startup_objects()
    executor = make_executor()
    executor.add_node(node)
    try:
        outcome = run_with_executor(node, executor, stop)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"{outcome.status}{': ' + outcome.reason if outcome.reason else ''}")
    if node.report_path is not None:
        print(f"report: {node.report_path}")
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main())
