"""ROS 2 node ``scenario_runner``: runs one experiment through the plant and controller nodes.

Steps, each with a bounded wait: load the experiment; set the plant node's and the controller
node's parameters from it (``/<node>/set_parameters_atomically``; a refusal aborts with the
reason); call ``/hinf_controller/synthesize`` (bounded by the experiment's
``synthesis_timeout`` plus ``synthesis_margin``; a failure aborts); publish the timeline;
record every ``/inverter/state`` row until the plant's ``finished`` or ``tripped`` event (or
``run_timeout``); write the report folder (:mod:`scenario_runner.report`). The process exits
with 0 when the run finished, 1 when it tripped or failed, and prints the report's path.

Parameters: ``experiment`` (a shipped experiment's name or a YAML path), ``report_dir`` (""
means ``reports/<experiment>-<timestamp>``), ``run_timeout`` (wall s for the run itself),
``start_timeout`` (wall s to wait for the other nodes' services and for the run to start),
``synthesis_margin`` (wall s added to the synthesis time limit).

:meth:`ScenarioNode.run` blocks: call it from a thread other than the one spinning the node.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import threading
import time
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hinf_controller.config import ControllerConfig
from hinf_controller.controller_node import CONFIG_FIELDS
from inverter_plant.ros_interface import (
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
    PLANT_PARAMETER_FIELDS,
    PLANT_PARAMETER_PREFIX,
    SCENARIO_NODE,
    STATE_QOS,
    STATE_TOPIC,
    SYNTHESIS_TOPIC,
    SYNTHESIZE_SERVICE,
    TIMELINE_TOPIC,
    NamedArray,
    init_ros,
    json_message,
    make_executor,
    parameter_messages,
    parse_json,
    spin_until,
)
from inverter_plant.sample_loop import SampleLoop
from scenario_runner.closed_loop import Recording
from scenario_runner.experiment import Experiment, ExperimentError, load_experiment
from scenario_runner.mcap_log import McapLog
from scenario_runner.progress import ProgressLine
from scenario_runner.report import FAILED, FINISHED, TRIPPED, RunOutcome, add_note, write_report

#: Diagnostics kept in a report (warnings and errors seen during the run).
_MAX_DIAGNOSTICS = 200
#: Wall seconds to wait for the last state rows once the plant's final event has arrived.
_ROWS_GRACE = 10.0
#: Besides /inverter/state, the topics a run's MCAP recording holds (topic, type, QoS).
TAPPED_TOPICS = (
    (MEASUREMENT_TOPIC, JointState, STATE_QOS),  # KEEP_ALL on the reader: none dropped here
    (CONTROL_TOPIC, JointState, STATE_QOS),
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
    """The plant node's parameters for an experiment (every plant field: the file's or NaN)."""
    config = experiment.controller
    values: dict[str, Any] = {
        "plant": config.plant,
        "formulation": config.formulation,
        "over_current": float(experiment.protection.over_current),
        "over_voltage": float(experiment.protection.over_voltage),
        "computation_delay_samples": int(config.computation_delay_samples),
        "implementation": experiment.implementation.implementation,
        "modulation": experiment.implementation.modulation,
        "switching_frequency_hz": float(experiment.implementation.switching_frequency_hz),
    }
    values.update(_plant_fields(config))
    return values


def controller_parameters_of(experiment: Experiment) -> dict[str, Any]:
    """The controller node's parameters for an experiment (typed as the node declares them)."""
    config = experiment.controller
    defaults = ControllerConfig()
    values: dict[str, Any] = {}
    for name in CONFIG_FIELDS:
        value = getattr(config, name)
        kind = type(getattr(defaults, name))
        values[name] = float(value) if kind is float else value
    values.update(_plant_fields(config))
    return values


def _plant_fields(config: ControllerConfig) -> dict[str, float]:
    given = config.plant_parameters
    return {
        PLANT_PARAMETER_PREFIX + field: float(given[field]) if field in given else math.nan
        for field in PLANT_PARAMETER_FIELDS
    }


class _Recorder:
    """State rows of one run: kept serialized while the run goes, decoded at its end.

    The subscription is raw (the serialized bytes): the per-row work in the run is one list
    append, which keeps the recorder off the lock-step path's CPU budget. :meth:`decode`
    checks the rows' names and sample indices and fills a preallocated array.
    """

    def __init__(self, names: tuple[str, ...], end_sample: int):
        self.names = list(names)
        self.end_sample = end_sample
        self.raw: list[bytes] = []
        self.data = np.empty((0, len(names)))
        self.rows = 0  # rows 0 .. rows - 1 (a missing one is NaN)
        self.valid = 0  # rows decoded
        self.anomalies = {"missing_rows": 0, "duplicate_rows": 0, "mislabelled_rows": 0}

    @property
    def count(self) -> int:
        """Rows received so far."""
        return len(self.raw)

    def decode(self) -> None:
        """Decode the rows received, in order of arrival."""
        data = np.full((self.end_sample + 1, len(self.names)), np.nan)  # NaN: a missing row
        expected = 0
        valid = 0
        started = False
        for raw in self.raw:
            message = deserialize_message(raw, JointState)
            position = message.position
            sample = int(position[0]) if len(position) else -1
            if not started:
                if sample != 0:  # a row of an earlier run, still in flight
                    continue
                started = True
            if message.name != self.names or len(position) != len(self.names):
                self.anomalies["mislabelled_rows"] += 1
                continue
            if sample != expected:
                if sample < expected or sample > self.end_sample:
                    self.anomalies["duplicate_rows"] += 1
                    continue
                self.anomalies["missing_rows"] += sample - expected
            data[sample] = NamedArray.row_of(message)
            expected = sample + 1
            valid += 1
        self.data = data
        self.rows = expected
        self.valid = valid

    def recording(self, trip_reason: str | None) -> Recording:
        return Recording(tuple(self.names), self.data[: self.rows].copy(), trip_reason)


class ScenarioNode(Node):
    """The ``scenario_runner`` node (see the module docstring)."""

    def __init__(self, **node_options):
        super().__init__(SCENARIO_NODE, **node_options)
        self.declare_parameter("experiment", "grid_forming_case_iv")
        self.declare_parameter("report_dir", "")
        self.declare_parameter("run_timeout", 600.0)
        self.declare_parameter("start_timeout", 30.0)
        self.declare_parameter("synthesis_margin", 15.0)
        self.declare_parameter("record_mcap", True)
        self._timeline_pub = self.create_publisher(String, TIMELINE_TOPIC, LATCHED_QOS)
        self.create_subscription(JointState, STATE_TOPIC, self._on_state, STATE_QOS, raw=True)
        # Every other topic of a run, kept serialized for the MCAP file (a list append each).
        self._tap: list[tuple[str, str, bytes, int]] | None = None
        self._tap_counts: dict[str, int] = {}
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
        self.report_path: Path | None = None

    # --- callbacks (executor thread) -------------------------------------------------------

    def _on_state(self, message: bytes) -> None:
        recorder = self._recorder
        if recorder is not None:
            recorder.raw.append(message)
        self._on_tap(STATE_TOPIC, "sensor_msgs/msg/JointState", message)

    def _on_tap(self, topic: str, message_type: str, message: bytes) -> None:
        tap = self._tap
        if tap is not None:
            tap.append((topic, message_type, message, time.time_ns()))
            self._tap_counts[topic] = self._tap_counts.get(topic, 0) + 1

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
        deadline = time.monotonic() + timeout
        while not future.done():
            if self._abort.is_set() or time.monotonic() > deadline:
                return None
            time.sleep(0.002)
        return future.result()

    def _wait_service(self, client, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if self._abort.is_set() or time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _set_parameters(self, node: str, values: dict[str, Any], timeout: float) -> str | None:
        """Set a node's parameters at once; None on success, else why not."""
        client = self._parameter_clients[node]
        if not self._wait_service(client, timeout):
            return f"{client.srv_name} is not available within {timeout:g} s (is {node} running?)"
        request = SetParametersAtomically.Request(parameters=parameter_messages(values))
        response = self._wait_future(client.call_async(request), timeout)
        if response is None:
            return f"{client.srv_name} did not answer within {timeout:g} s"
        if not response.result.successful:
            return f"{node} refused the experiment's parameters: {response.result.reason}"
        return None

    def run(self) -> RunOutcome:
        """Run the experiment and write the report; returns the outcome."""
        started = time.monotonic()
        name = str(self._parameter("experiment"))
        report_dir = str(self._parameter("report_dir")) or default_report_dir(name)
        wall: dict[str, float] = {}
        experiment = None
        recorder = None
        try:
            experiment = load_experiment(name)
        except ExperimentError as exc:
            outcome = RunOutcome(FAILED, str(exc))
        else:
            outcome, recorder = self._run(experiment, wall)
        wall["total"] = time.monotonic() - started
        outcome.wall_time = wall
        outcome.diagnostics = list(self._diagnostics)
        recording = None
        if recorder is not None and recorder.rows > 0:
            recording = recorder.recording(outcome.reason if outcome.status == TRIPPED else None)
        self.report_path = write_report(report_dir, experiment, recording, outcome, name)
        if self._tap:
            self._write_mcap(self.report_path / "run.mcap")
        self.get_logger().info(
            f"{outcome.status}{': ' + outcome.reason if outcome.reason else ''}; "
            f"report in {self.report_path}"
        )
        return outcome

    def _write_mcap(self, path: Path) -> None:
        tap, self._tap = self._tap, None
        log = McapLog(path)
        for topic, message_type, data, stamp in tap:
            log.write(topic, message_type, data, stamp)
        log.close()
        add_note(
            path.parent,
            f"every topic of the run is in {path.name} ({len(tap)} messages, ROS 2 schemas: "
            "PlotJuggler and Foxglove open it, ros2 bag play replays it)",
        )

    def _run(self, experiment: Experiment, wall: dict) -> tuple[RunOutcome, _Recorder | None]:
        start_timeout = float(self._parameter("start_timeout"))
        t0 = time.monotonic()
        for node, values in (
            (PLANT_NODE, plant_parameters_of(experiment)),
            (CONTROLLER_NODE, controller_parameters_of(experiment)),
        ):
            problem = self._set_parameters(node, values, start_timeout)
            if problem is not None:
                return RunOutcome(FAILED, self._abort_reason or problem), None
        wall["parameters"] = time.monotonic() - t0

        t0 = time.monotonic()
        limit = experiment.controller.synthesis_timeout + float(self._parameter("synthesis_margin"))
        if not self._wait_service(self._synthesize, start_timeout):
            reason = f"{SYNTHESIZE_SERVICE} is not available (is {CONTROLLER_NODE} running?)"
            return RunOutcome(FAILED, self._abort_reason or reason), None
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

        config = experiment.controller
        names = SampleLoop(
            config.plant_model(),
            experiment.timeline,
            experiment.protection,
            config.computation_delay_samples,
        ).record_names
        recorder = _Recorder(names, experiment.timeline.end_sample)
        run_id = f"{experiment.name}-{uuid.uuid4().hex[:12]}"
        self._events = {}
        self._event_arrived.clear()
        self._run_id = run_id
        self._recorder = recorder
        self._diagnostics.clear()
        self._collect_diagnostics = True
        self._tap_counts = {}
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
            if self._tap is not None:
                # The recording holds the measurements and controls of every row too.
                while time.monotonic() < deadline and any(
                    self._tap_counts.get(topic, 0) < rows
                    for topic in (MEASUREMENT_TOPIC, CONTROL_TOPIC)
                ):
                    time.sleep(0.01)
        self._collect_diagnostics = False
        self._recorder = None
        recorder.decode()
        if final is not None:
            outcome.end_sample = int(final.get("sample", 0))
            outcome.status = FINISHED if final["event"] == "finished" else TRIPPED
            outcome.reason = str(final.get("reason", ""))
            if recorder.valid < rows:
                outcome.status = FAILED if outcome.status == FINISHED else outcome.status
                shortfall = f"only {recorder.valid} of the {rows} state rows arrived"
                outcome.reason = f"{outcome.reason}; {shortfall}" if outcome.reason else shortfall
            outcome.anomalies.update(
                {f"plant_{k}": v for k, v in (final.get("anomalies") or {}).items()}
            )
        if wall["run"] > 0 and recorder.valid:
            wall["samples_per_second"] = recorder.valid / wall["run"]
        outcome.anomalies.update({f"recorder_{k}": v for k, v in recorder.anomalies.items()})
        outcome.anomalies.update(self._controller_anomalies())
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
        """The latest counters the controller published on /diagnostics during the run."""
        latest: dict[str, int] = {}
        for entry in self._diagnostics:
            if entry["name"].startswith(CONTROLLER_NODE):
                for key, value in entry["values"].items():
                    if key.endswith("measurements") or key == "measurements_without_controller":
                        try:
                            latest[f"controller_{key}"] = int(value)
                        except ValueError:
                            pass
        return latest


def default_report_dir(experiment: str) -> str:
    """``reports/<experiment>-<timestamp>``."""
    stem = Path(experiment).stem if experiment.endswith((".yaml", ".yml")) else experiment
    return str(Path("reports") / f"{stem}-{datetime.now().strftime('%Y%m%d-%H%M%S')}")


def run_with_executor(
    scenario: ScenarioNode, executor, stop: threading.Event | None = None
) -> RunOutcome:
    """Run the scenario in a worker thread while this thread spins the executor.

    When `stop` is set (SIGINT or SIGTERM, see :func:`inverter_plant.ros_interface.init_ros`)
    the run is aborted; the report is still written.
    """
    stop = stop or threading.Event()
    result: dict[str, Any] = {}

    def work():
        try:
            result["outcome"] = scenario.run()
        except Exception as exc:  # noqa: BLE001 - re-raised below
            result["error"] = exc

    worker = threading.Thread(target=work, name="scenario_runner-run", daemon=True)
    worker.start()
    spin_until(executor, lambda: stop.is_set() or not worker.is_alive(), None)
    if worker.is_alive():
        scenario.abort("interrupted (SIGINT or SIGTERM)")
        spin_until(executor, lambda: not worker.is_alive(), 30.0)
    worker.join(5.0)
    if "error" in result:
        raise result["error"]
    if "outcome" not in result:
        return RunOutcome(FAILED, scenario._abort_reason or "the scenario did not complete")
    return result["outcome"]


def main(args: list[str] | None = None) -> int:
    """Run one experiment (see the module docstring); exit code 0 if it finished, else 1."""
    stop = init_ros(args)
    node = ScenarioNode()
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
