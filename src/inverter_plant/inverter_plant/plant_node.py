"""ROS 2 node ``inverter_plant``: the simulated inverter, advanced only through SampleLoop.

The node turns ROS parameters into the core's plant, protection and delay objects, and topics
into numpy arrays and back; every sample goes through
:class:`inverter_plant.sample_loop.SampleLoop`, so a lock-step run equals the in-process
simulation bit for bit. The protocol is described in ``docs/protocol.md``.

Parameters
----------
plant, formulation, over_current, over_voltage, computation_delay_samples, implementation, ...
    The fields of :class:`inverter_plant.config.PlantConfig` (also ``modulation`` and
    ``switching_frequency_hz``), with its defaults; validated there.
plant_parameters.<field> : double
    Overrides of the plant's circuit values (the union of the L-filter and LCL fields); NaN
    (the default) keeps the plant's default. A field the chosen plant does not have must be
    NaN.
mode : str
    ``lockstep`` (default): the plant waits for the control of each sample; deterministic.
    ``free_running``: a wall-clock timer paces the plant at ``real_time_factor`` times real
    time. Measurement ``k`` goes out at wall time ``k Ts / real_time_factor``; the control of
    sample ``k`` is due one sample period later (its deadline, when the measurement of
    ``k + 1`` is due), and is applied then, so that a controller that answers within a period
    is one sample behind on the wall clock, as on a DSP. Every control that misses its
    deadline is counted (``missed``, ``worst_lateness_s`` in the run's events, diagnostics
    and report).
deadline_policy : str
    What free-running mode does when a control misses its deadline. ``wait`` (default): the
    plant waits for it (paced lock-step: the plant never outruns the controller, and the run
    equals the lock-step run bit for bit; a late sample is caught up). ``hold``: the plant
    applies the last control it received, as a DSP does; such a run depends on timing.
real_time_factor : double
    Simulated seconds per wall second in free-running mode (default 0.01).
controller_timeout : double
    Wall seconds the plant waits for each control of a running run before it trips.
start_timeout : double
    Wall seconds from a timeline's arrival until the loop's endpoints match (a subscriber of
    the measurement, a publisher of the control, the recorder when asked for) before the run
    trips. Separate from ``controller_timeout``: discovery between processes can take
    seconds, while a missing control is known after a few sample periods.
clock_period : double
    Simulation seconds between /clock messages.

Every change is checked through the core (a bad one is refused with the reason) and takes
effect at the next timeline: a run in progress is never changed.

A timeline's plant-parameter steps (:mod:`inverter_plant.parameter_events`) are applied by
the run's :class:`~inverter_plant.sample_loop.SampleLoop` at their sample; the node then
publishes a ``parameter_step`` event (``sample``, ``run_id``, ``parameters``: name to value)
on the events topic, after that sample's measurement. The controller is not told otherwise.

Composed mode (:meth:`PlantNode.serve_controller_in_process`): the controller node of the
same process gets each measurement handed over and answers at once; the sample topics then
go out only while something else subscribes to them.
"""

from __future__ import annotations

import collections
import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMessage
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from inverter_plant.cdr_codec import MessageError, NamedArray, RecordBlock, clock_bytes
from inverter_plant.config import PLANT_CONFIG_FIELDS, PlantConfig
from inverter_plant.exogenous import Timeline
from inverter_plant.models import PLANT_KINDS
from inverter_plant.node_runtime import run_node
from inverter_plant.parameters import LclParameters, LFilterParameters
from inverter_plant.plant_parameters_ros import (
    PLANT_PARAMETER_FIELDS,
    PLANT_PARAMETER_PREFIX,
    plant_parameter_overrides,
)
from inverter_plant.ros_messages import diagnostic_array, json_message, parse_json, short_text
from inverter_plant.ros_names import (
    CLOCK_QOS,
    CLOCK_TOPIC,
    CONTROL_TOPIC,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    LATCHED_QOS,
    MEASUREMENT_TOPIC,
    PLANT_NODE,
    RECORD_BLOCK_ROWS,
    RECORD_FLUSH_PERIOD,
    RECORD_QOS,
    RECORD_TOPIC,
    STATE_TOPIC,
    STREAM_QOS,
    STREAM_READER_QOS,
    TIMELINE_TOPIC,
)
from inverter_plant.sample_loop import SampleLoop
from inverter_plant.serialization import json_safe

MODES = ("lockstep", "free_running")
DEADLINE_POLICIES = ("wait", "hold")

#: Wall seconds the controller's endpoints (a subscriber of the measurement, a publisher of the
#: control) must have been matched before a run starts. That this node sees them does not mean
#: the controller has matched this node's endpoints yet: each side learns of the other's from
#: its own discovery messages, and a measurement sent before the controller's reader matched
#: the plant's writer is lost (volatile); a run then tripped at sample 0 ("no control received"),
#: seen under load (it is now sent again: `RESEND_FRACTION`). In the stack's runs the match is
#: seconds old when a timeline comes.
MATCH_SETTLE = 0.25
#: Over the topics, while the plant waits for a control (lock-step, or free-running with
#: ``deadline_policy`` ``wait``): the fraction of ``controller_timeout`` after which it sends
#: the pending measurement again (then again each such period, until the timeout trips the
#: run). A message can still be lost between two processes (a reader that matched the
#: writer after the message went out gets nothing of it: volatile); the controller answers a
#: repeat of the measurement it served last with the control it sent, so a lost measurement or
#: a lost control costs a fraction of the timeout instead of the run.
RESEND_FRACTION = 0.25
#: Anomaly diagnostics published per run before they are only counted (then one in 1000).
_ANOMALY_REPORTS = 50

#: Composed mode: lock-step samples handed over in process before the plant returns to the
#: executor, which then runs everything that arrived meanwhile (timelines, parameter and
#: service requests, a new design, timers) before the next burst. Below the sample topics'
#: KEEP_LAST depth (100), so that a subscriber in this process loses no sample.
IN_PROCESS_BURST = 50


@dataclass(frozen=True)
class PlantSettings:
    """What the plant node runs with: the core's plant config and how the node paces it.

    Mode, deadline policy, timeouts and the clock period are the node's: they decide when a
    sample is computed on the wall clock, and (``hold``) which control a late sample gets,
    never the plant that computes it; the in-process simulation has no wall clock and no use
    for them. So they are not part of :class:`inverter_plant.config.PlantConfig`.
    """

    config: PlantConfig
    mode: str
    deadline_policy: str
    real_time_factor: float
    controller_timeout: float
    start_timeout: float
    clock_period: float

    @property
    def parameters(self) -> LFilterParameters | LclParameters:
        """The circuit values."""
        return self.config.parameters


#: The node's own parameters and their defaults (see `PlantSettings`).
NODE_DEFAULTS = {
    "mode": ("lockstep", "lockstep | free_running"),
    "deadline_policy": ("wait", "free-running, control late: wait | hold"),
    "real_time_factor": (0.01, "free-running: sim s per wall s"),
    "controller_timeout": (2.0, "wall s without a control before a trip"),
    "start_timeout": (15.0, "wall s to match the controller before a run trips"),
    "clock_period": (1e-3, "sim s between /clock messages"),
}

#: What each PlantConfig field's ROS parameter says about itself.
_CONFIG_DESCRIPTIONS = {
    "plant": "plant kind: " + ", ".join(PLANT_KINDS),
    "formulation": "physical | paper (grid_forming only)",
    "over_current": "over-current trip, A",
    "over_voltage": "over-voltage trip, V",
    "computation_delay_samples": "control delay, samples",
    "implementation": "averaged | switched (PWM H-bridge)",
    "modulation": "switched: bipolar | unipolar",
    "switching_frequency_hz": "switched: carrier, a multiple of the rate",
    "nonlinear_load": "none | iec62040_rectifier (IEC 62040-3 reference non-linear load)",
    "rectifier_rated_power": "rectifier: rated apparent power it is sized for, VA",
    "rectifier_rated_voltage_rms": "rectifier: rated voltage, V rms",
    "rectifier_frequency_hz": "rectifier: rated frequency of the sizing, Hz",
    "rectifier_substeps": "rectifier: exact sub-steps per control sample",
    "rectifier_diode_forward_voltage": "rectifier: forward drop per diode, V (0: ideal)",
}


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    return float(value)


def plant_settings(values: Mapping[str, Any]) -> PlantSettings:
    """Validate the plant node's parameters: the plant through the core, then the node's own.

    Parameters
    ----------
    values : mapping
        Parameter names (as declared by the node) to values.

    Returns
    -------
    PlantSettings

    Raises
    ------
    ValueError
        Naming the parameter and the reason.
    """
    mapping = {name: values[name] for name in PLANT_CONFIG_FIELDS}
    mapping["plant_parameters"] = plant_parameter_overrides(values)
    config = PlantConfig.from_mapping(mapping)
    mode = values["mode"]
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    policy = values["deadline_policy"]
    if policy not in DEADLINE_POLICIES:
        raise ValueError(
            f"deadline_policy: must be one of {', '.join(DEADLINE_POLICIES)}, got {policy!r}"
        )
    return PlantSettings(
        config=config,
        mode=mode,
        deadline_policy=policy,
        real_time_factor=_positive("real_time_factor", values["real_time_factor"]),
        controller_timeout=_positive("controller_timeout", values["controller_timeout"]),
        start_timeout=_positive("start_timeout", values["start_timeout"]),
        clock_period=_positive("clock_period", values["clock_period"]),
    )


@dataclass
class DeadlineMisses:
    """Controls that missed their deadline in a free-running run (wall seconds).

    Examples
    --------
    >>> misses = DeadlineMisses("wait")
    >>> misses.late(3, 0.002), misses.late(3, 0.004), misses.late(5, 0.001)
    (None, None, None)
    >>> misses.as_dict()
    {'policy': 'wait', 'missed': 2, 'worst_lateness_s': 0.004}
    """

    policy: str
    missed: int = 0
    worst_lateness_s: float = 0.0
    _last_missed: int = -1

    def late(self, sample: int, lateness: float) -> None:
        """Sample `sample`'s control is `lateness` s past its deadline (each sample counts once:
        samples are marked in order, a late answer to an earlier one only updates the worst)."""
        if sample > self._last_missed:
            self._last_missed = sample
            self.missed += 1
        self.worst_lateness_s = max(self.worst_lateness_s, lateness)

    def as_dict(self) -> dict:
        return {
            "policy": self.policy,
            "missed": self.missed,
            "worst_lateness_s": self.worst_lateness_s,
        }


class _Run:
    """One timeline being simulated."""

    def __init__(
        self, run_id: str, loop: SampleLoop, settings: PlantSettings, wait_for_recorder: bool
    ):
        self.run_id = run_id
        self.loop = loop
        self.settings = settings
        self.sample_time = loop.timeline.sample_time
        self.wait_for_recorder = wait_for_recorder
        self.state = "waiting"  # waiting -> running -> ended
        model = loop.model
        # Every sample-rate message carries the run id (header.frame_id).
        self.measurement = NamedArray(model.measurements, frame_id=run_id)
        self.control = NamedArray(model.control_inputs, frame_id=run_id)
        self.n_control = len(model.control_inputs)
        self.state_codec = NamedArray(loop.record_names, include_sample=False, frame_id=run_id)
        self.record = RecordBlock(loop.record_names, RECORD_BLOCK_ROWS)
        self.flushed_wall = time.time()
        self.clock_every = max(1, round(settings.clock_period / self.sample_time))
        self.expected = 0
        self.rows = 0
        self.created = time.monotonic()
        self.thread_cpu_start = math.nan  # time.thread_time() of the executor at the start
        self.pending_since = self.created
        self.wall_start = self.created
        self.last_control_wall = self.created
        self.anomalies = {
            "duplicate_controls": 0,
            "future_controls": 0,
            "mislabelled_controls": 0,
            "foreign_controls": 0,
        }
        self.reported = 0
        # While the plant waits for a control (`_waits_for_control`): the bytes of the pending
        # sample's measurement (sent again when no control came within RESEND_FRACTION of the
        # timeout), when that was last done, the sample it was done for and how often, and
        # the run's counts (a second answer to a measurement sent twice is ignored).
        self.pending_bytes = b""
        self.resent_at = self.created
        self.resent_sample = -1
        self.resends_of_pending = 0
        self.retransmissions = {"resent_measurements": 0, "repeated_controls": 0}
        self.refused_since_pending = 0  # refusals while the pending sample waited
        self.last_refusal = ""
        self.timer = None
        # Free-running: the last sample whose measurement went out, the control received for
        # the pending sample, the last control received (hold), the wall period of a sample.
        self.published = -1
        self.answered = -1
        self.answered_recently: collections.deque[int] = collections.deque(maxlen=1000)
        self.answer = np.zeros(self.n_control)
        self.held = np.zeros(self.n_control)
        self.held_sample = -1
        self.period = self.sample_time / settings.real_time_factor
        self.deadlines = (
            DeadlineMisses(settings.deadline_policy) if settings.mode == "free_running" else None
        )

    def due(self, sample: int) -> float:
        """Free-running: the wall time (monotonic) measurement `sample` is due; the control
        of `sample` is due at ``due(sample + 1)``."""
        return self.wall_start + sample * self.period


class PlantNode(Node):
    """The ``inverter_plant`` node (see the module docstring)."""

    def __init__(self, **node_options):
        super().__init__(PLANT_NODE, **node_options)
        self._parameter_names: list[str] = []
        defaults = PlantConfig()
        for name in PLANT_CONFIG_FIELDS:
            self._declare(name, getattr(defaults, name), _CONFIG_DESCRIPTIONS[name])
        for field in PLANT_PARAMETER_FIELDS:
            self._declare(
                PLANT_PARAMETER_PREFIX + field, math.nan, "circuit value (SI); NaN: default"
            )
        for name, (default, description) in NODE_DEFAULTS.items():
            self._declare(name, default, description)
        # Refuses to start on invalid parameters (a params file with a bad value).
        plant_settings(self._parameter_values())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._measurement_pub = self.create_publisher(JointState, MEASUREMENT_TOPIC, STREAM_QOS)
        self._matched_since: float | None = None  # since when the controller's endpoints match
        # The per-sample publish of serialized bytes, without rclpy's Publisher.publish around
        # it (a type check and a hold on the handle against destruction, which happens here
        # only after spinning stopped).
        self._publish_measurement_bytes = self._measurement_pub.handle.publish_raw
        self._state_pub = self.create_publisher(JointState, STATE_TOPIC, STREAM_QOS)
        self._record_pub = self.create_publisher(Float64MultiArray, RECORD_TOPIC, RECORD_QOS)
        self._event_pub = self.create_publisher(String, EVENT_TOPIC, EVENT_QOS)
        self._clock_pub = self.create_publisher(ClockMessage, CLOCK_TOPIC, CLOCK_QOS)
        # Serialized, as the sample topics: rclpy's conversion of a message object costs
        # more than the rest of the publish.
        self._publish_clock_bytes = self._clock_pub.handle.publish_raw
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS
        )
        self._control_sub = self.create_subscription(
            JointState, CONTROL_TOPIC, self._on_control, STREAM_READER_QOS, raw=True
        )
        self.create_subscription(String, TIMELINE_TOPIC, self._on_timeline, LATCHED_QOS)

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # /inverter/state goes out only while watched; the watchdog refreshes this flag.
        self._state_watched = False
        self.create_timer(0.05, self._watchdog, clock=self._steady)
        self.create_timer(1.0, self._publish_status, clock=self._steady)

        # Composed mode: the controller node of this process, which serves each measurement
        # in process (`serve_controller_in_process`); /inverter/measurement then goes out only
        # while something subscribes to it.
        self._in_process = None
        self._measurement_watched = True
        self._run: _Run | None = None
        self._last_run: _Run | None = None
        self._seen_runs: set[str] = set()
        self._stray_controls = 0

    # --- parameters ------------------------------------------------------------------------

    def _declare(self, name: str, default: Any, description: str) -> None:
        self.declare_parameter(name, default, ParameterDescriptor(description=description))
        self._parameter_names.append(name)

    def _parameter_values(self) -> dict[str, Any]:
        return {p.name: p.value for p in self.get_parameters(self._parameter_names)}

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        values = self._parameter_values()
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        try:
            plant_settings(values)
        except (ValueError, TypeError, KeyError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    @property
    def settings(self) -> PlantSettings:
        """The settings the next run will use."""
        return plant_settings(self._parameter_values())

    # --- runs ------------------------------------------------------------------------------

    def _on_timeline(self, message: String) -> None:
        try:
            content = parse_json(message)
            run_id = str(content["run_id"])
        except (ValueError, KeyError, TypeError) as exc:
            self._diagnose("error", f"refused timeline: {exc}")
            return
        if run_id in self._seen_runs:
            return
        self._seen_runs.add(run_id)
        if self._run is not None:
            run = self._run
            run.loop.trip(f"superseded by run {run_id}")
            self._end_run(run, "tripped", run.expected, run.loop.trip_reason)
        try:
            timeline = Timeline.from_dict(content["timeline"])
            settings = self.settings
            if timeline.sample_time != settings.parameters.sample_time:
                raise ValueError(
                    f"timeline sample time {timeline.sample_time!r} s differs from the plant's "
                    f"{settings.parameters.sample_time!r} s (control_rate_hz)"
                )
            config = settings.config
            model = config.model()
            loop = SampleLoop(
                model,
                timeline,
                config.limits,
                config.computation_delay_samples,
                plant=config.build_plant(model),
                step_models=config.step_models(timeline),
            )
        except (ValueError, KeyError, TypeError) as exc:
            reason = f"refused timeline of run {run_id}: {exc}"
            self._diagnose("error", reason)
            self._publish_event("tripped", 0, reason, run_id, 0, {})
            return
        self._run = _Run(run_id, loop, settings, bool(content.get("wait_for_recorder", False)))
        self._try_start(self._run)

    def serve_controller_in_process(self, controller) -> None:
        """Composed mode: hand each lock-step measurement to `controller` directly.

        `controller` is the ``ControllerNode`` of this process: its
        ``serve_in_process(run_id, sample, measurement, sample_time)`` returns the control
        (or None: refused), with the checks and counters of the topic path. The exchange then
        takes no DDS delivery, no executor wake-up and no CDR encoding; the plant publishes
        ``/inverter/measurement`` (and the controller ``/inverter/control``) only while
        something subscribes, with the bytes of a three-process run. Samples go in bursts of
        `IN_PROCESS_BURST`, each continued by a task queued on the executor. Call it before
        the nodes spin.
        """
        controller.take_measurements_in_process()
        # Controls come only in process now: nothing arrives twice, and a subscriber of
        # /inverter/measurement is never the controller.
        self.destroy_subscription(self._control_sub)
        self._control_sub = None
        self._in_process = controller
        self._refresh_in_process_observers()

    def _refresh_in_process_observers(self) -> None:
        self._measurement_watched = self._measurement_pub.get_subscription_count() > 0
        self._in_process.refresh_in_process_observers()

    def _connected(self, run: _Run) -> bool:
        return (self._in_process is not None or self._loop_matched()) and (
            not run.wait_for_recorder or self._record_pub.get_subscription_count() > 0
        )

    def _loop_matched(self, now: float | None = None) -> bool:
        """Whether the controller's endpoints have been matched for `MATCH_SETTLE` s (at `now`,
        default: ``time.monotonic()``)."""
        matched = (
            self._measurement_pub.get_subscription_count() > 0
            and self._control_sub.get_publisher_count() > 0
        )
        now = time.monotonic() if now is None else now
        if not matched:
            self._matched_since = None
        elif self._matched_since is None:
            self._matched_since = now
        return matched and now - self._matched_since >= MATCH_SETTLE

    def _try_start(self, run: _Run) -> None:
        if not self._connected(run):
            return
        run.state = "running"
        self._state_watched = self._state_pub.get_subscription_count() > 0
        if self._in_process is not None:
            self._refresh_in_process_observers()
        now = time.monotonic()
        run.wall_start = run.pending_since = run.last_control_wall = now
        run.thread_cpu_start = time.thread_time()
        self._publish_event("started", 0, "", run.run_id, 0, {})
        if run.settings.mode == "lockstep":
            if self._in_process is not None:
                self._run_in_process(run)
            elif self._publish_measurement(run) is None:
                self._end_run(run, "tripped", 0, run.loop.trip_reason)
        else:  # a wall-clock timer for this run only: the lock-step path has none
            # A tick per sample period (0.5 to 5 ms): the controller has a period to answer.
            period = min(max(run.sample_time / run.settings.real_time_factor, 5e-4), 5e-3)
            run.timer = self.create_timer(period, self._free_running_tick, clock=self._steady)

    def _publish_measurement(self, run: _Run) -> np.ndarray | None:
        """Publish the pending sample's measurement and return it; a non-finite one trips the
        plant instead (None).

        The same check and reason as ``closed_loop.simulate``, so that such a run ends the
        same way in both (rather than by the controller refusing it and timing out). In
        composed mode the measurement goes out only while something subscribes to it.
        """
        sample, measurement = run.loop.measurement()
        if not all(map(math.isfinite, measurement.tolist())):  # floats: 4x numpy scalars
            run.loop.trip(f"non-finite measurement at sample {sample}")
            return None
        if self._measurement_watched:
            data = run.measurement.encode(sample, measurement, sample, run.sample_time)
            run.pending_bytes = data
            self._publish_measurement_bytes(data)
        if sample % run.clock_every == 0:
            self._publish_clock_bytes(clock_bytes(sample, run.sample_time))
        if run.loop.switched_sample == sample:  # after the measurement: the controller goes on
            steps = [s for s in run.loop.timeline.parameter_steps if s.sample == sample]
            content = {
                "event": "parameter_step",
                "sample": int(sample),
                "run_id": run.run_id,
                "parameters": {step.parameter: step.value for step in steps},
            }
            self._event_pub.publish(json_message(json_safe(content)))
        return measurement

    def _apply(self, run: _Run, control: np.ndarray, lockstep: bool) -> None:
        """Apply a control, record its row; in lock-step, publish the next measurement.

        The next measurement goes out first, so that the controller computes while the plant
        records the row (and publishes it on /inverter/state when watched). In composed mode
        `_run_in_process` hands the next one over instead.
        """
        loop = run.loop
        sample = loop.sample
        row = loop.apply(control)
        now = time.time()
        run.rows += 1
        going_on = loop.trip_reason is None and not loop.finished
        if going_on and lockstep:
            run.expected = sample + 1
            run.pending_since = time.monotonic()
            run.refused_since_pending = 0
            if self._in_process is None:  # else the next burst round hands it over
                self._publish_measurement(run)
        if run.record.add(row, now) or now - run.flushed_wall >= RECORD_FLUSH_PERIOD:
            self._flush_record(run, now)
        if self._state_watched:
            self._state_pub.publish(run.state_codec.encode_row(row, sample, run.sample_time))
        if loop.trip_reason is not None:
            # The tripping sample: this one, or the next if its measurement was not finite.
            self._end_run(run, "tripped", loop.sample, loop.trip_reason)
        elif not going_on:  # the timeline's last sample
            self._end_run(run, "finished", sample, "")

    def _run_in_process(self, run: _Run) -> None:
        """Composed lock-step: up to `IN_PROCESS_BURST` samples, each measurement handed to
        the controller and its control applied at once, then a task on the executor for the
        next burst (queued behind whatever arrived meanwhile, which thus runs between two
        samples as it did between two deliveries). A refused measurement leaves its sample
        pending: the watchdog trips the run after ``controller_timeout``, as on the topics."""
        if self._run is not run or run.state != "running":
            return  # ended (a trip, a new timeline) while this burst was queued
        serve = self._in_process.serve_in_process
        try:
            for _ in range(IN_PROCESS_BURST):
                measurement = self._publish_measurement(run)
                if measurement is None:
                    self._end_run(run, "tripped", run.expected, run.loop.trip_reason)
                    return
                control = serve(run.run_id, run.expected, measurement, run.sample_time)
                if control is None:
                    return
                self._apply(run, control, lockstep=True)
                if run.state != "running":
                    return
        except Exception as exc:  # noqa: BLE001 - a run ends with a reason, never a dead node
            run.loop.trip(f"plant error at sample {run.expected}: {type(exc).__name__}: {exc}")
            self._end_run(run, "tripped", run.expected, run.loop.trip_reason)
            return
        executor = self.executor
        if executor is not None:  # None: removed from its executor (shutting down)
            executor.create_task(self._run_in_process, run)

    def _flush_record(self, run: _Run, now: float) -> None:
        run.flushed_wall = now
        if run.record.count:
            self._record_pub.publish(run.record.message())

    def _on_control(self, data: bytes) -> None:
        """A control: applied when it is the pending sample's of this run, else refused.

        A refused control (another run's, out of order, mislabelled, undecodable) changes
        nothing: it is counted, reported on /diagnostics, and the pending sample keeps
        waiting (bounded by ``controller_timeout``).
        """
        run = self._run
        if run is None or run.state != "running":
            self._stray_controls += 1
            if self._stray_controls <= _ANOMALY_REPORTS or self._stray_controls % 1000 == 0:
                self._diagnose(
                    "warn",
                    "control received while no run is in progress (ignored)",
                    {"stray_controls": self._stray_controls},
                )
            return
        try:
            found = run.control.read(data)
            if found is None:
                raise MessageError(
                    f"control message {NamedArray.describe(data)} does not match the plant's "
                    f"{run.control.names}"
                )
            frame, row = found
            sample = NamedArray.sample_of(row)
        except MessageError as exc:
            self._refuse(run, "mislabelled_controls", f"refused control: {exc}")
            return
        if frame != run.run_id:
            self._refuse(
                run,
                "foreign_controls",
                f"refused control for sample {sample} of run {short_text(frame, 80)!r} during "
                f"run {run.run_id!r}",
            )
            return
        if run.settings.mode == "free_running":
            self._free_running_control(run, sample, row[1:])
            return
        if sample != run.expected:
            if sample == run.resent_sample and sample < run.expected:
                # The second answer to a measurement sent twice: expected, not an anomaly.
                run.retransmissions["repeated_controls"] += 1
                return
            self._out_of_order(run, sample, run.expected)
            return
        try:
            self._apply(run, row[1:], lockstep=True)
        except Exception as exc:  # noqa: BLE001 - a run ends with a reason, never a dead node
            run.loop.trip(f"plant error at sample {run.expected}: {type(exc).__name__}: {exc}")
            self._end_run(run, "tripped", run.expected, run.loop.trip_reason)

    def _refuse(self, run: _Run, kind: str, text: str) -> None:
        run.anomalies[kind] += 1
        run.refused_since_pending += 1
        run.last_refusal = short_text(text, 160)
        self._anomaly(run, short_text(text))

    def _out_of_order(self, run: _Run, sample: int, pending: int) -> None:
        if sample < pending:
            kind, what = "duplicate_controls", "duplicate or late"
        else:
            kind, what = "future_controls", "future"
        self._refuse(
            run,
            kind,
            f"{what} control for sample {sample} while sample {pending} is pending (ignored)",
        )

    def _free_running_control(
        self, run: _Run, sample: int, control: np.ndarray, pace: bool = True
    ) -> None:
        """Free-running: keep the pending sample's control until its deadline (see `_pace`;
        `pace` False: called from it, which applies the control itself)."""
        now = time.monotonic()
        pending = run.loop.sample
        late = now - run.due(sample + 1)
        if sample in run.answered_recently and sample == run.resent_sample:
            # The second answer to a measurement sent twice: expected, not an anomaly.
            run.retransmissions["repeated_controls"] += 1
            return
        if sample in run.answered_recently or not (
            sample < pending or (sample == pending and run.published == pending)
        ):
            self._out_of_order(run, sample, pending)
            return
        # The pending sample's answer, or (hold) a late answer to a sample that got the held
        # control: the newest one is the control held from now on.
        run.answered_recently.append(sample)
        if sample == pending:
            run.answered = sample
            run.answer = control.copy()
        run.last_control_wall = now
        if sample > run.held_sample:
            run.held, run.held_sample = control.copy(), sample
        if late > 0:
            run.deadlines.late(sample, late)
        if pace and sample == pending and late >= 0:
            self._pace(run)  # its deadline has passed: applied now

    def _free_running_tick(self) -> None:
        run = self._run
        if run is None or run.state != "running" or run.settings.mode != "free_running":
            return
        self._pace(run)

    def _pace(self, run: _Run) -> None:
        """Free-running: publish the measurements that are due, apply the controls whose
        deadline has come; a control missing at its deadline is waited for or held."""
        try:
            while run.state == "running":
                now = time.monotonic()
                sample = run.loop.sample
                if run.published < sample:
                    if now < run.due(sample):
                        break
                    run.expected = sample
                    run.refused_since_pending = 0
                    measurement = self._publish_measurement(run)
                    if measurement is None:
                        self._end_run(run, "tripped", run.expected, run.loop.trip_reason)
                        break
                    run.published = sample
                    run.pending_since = now
                    if self._in_process is not None:  # answered at once; applied when due
                        control = self._in_process.serve_in_process(
                            run.run_id, sample, measurement, run.sample_time
                        )
                        if control is not None:
                            self._free_running_control(run, sample, control, pace=False)
                    continue
                deadline = run.due(sample + 1)
                if now < deadline:
                    break
                if run.answered == sample:
                    self._apply(run, run.answer, lockstep=False)
                    continue
                run.deadlines.late(sample, now - deadline)
                if run.settings.deadline_policy == "wait":
                    break  # applied when it arrives (`_free_running_control`)
                self._apply(run, run.held, lockstep=False)
        except Exception as exc:  # noqa: BLE001
            run.loop.trip(f"plant error at sample {run.expected}: {type(exc).__name__}: {exc}")
            self._end_run(run, "tripped", run.expected, run.loop.trip_reason)

    def _watchdog(self) -> None:
        self._state_watched = self._state_pub.get_subscription_count() > 0
        if self._in_process is not None:  # composed: the sample topics too, as the state
            self._refresh_in_process_observers()
        else:  # keeps the time the controller's endpoints matched up to date
            self._loop_matched()
        run = self._run
        if run is None:
            return
        now = time.monotonic()
        timeout = run.settings.controller_timeout
        if run.state == "waiting":
            self._try_start(run)
            timeout = run.settings.start_timeout
            if run.state == "waiting" and now - run.created > timeout:
                missing = []
                if self._in_process is None:
                    if self._measurement_pub.get_subscription_count() == 0:
                        missing.append(f"no subscriber of {MEASUREMENT_TOPIC}")
                    if self._control_sub.get_publisher_count() == 0:
                        missing.append(f"no publisher of {CONTROL_TOPIC}")
                if run.wait_for_recorder and self._record_pub.get_subscription_count() == 0:
                    missing.append(f"no subscriber of {RECORD_TOPIC}")
                reason = (
                    f"run {run.run_id} could not start within {timeout:g} s: "
                    f"{', '.join(missing)} (controller missing?)"
                )
                run.loop.trip(reason)
                self._end_run(run, "tripped", 0, reason)
            return
        if run.state != "running":
            return
        sent = 1 + (run.resends_of_pending if run.resent_sample == run.expected else 0)
        if run.settings.mode == "lockstep" and now - run.pending_since > timeout:
            reason = (
                f"no control for sample {run.expected} within {timeout:g} s (its measurement "
                f"sent {sent} time(s); controller missing?)"
            )
        elif run.settings.mode == "free_running" and now - run.last_control_wall > timeout:
            reason = (
                f"no control received for {timeout:g} s (at sample {run.expected}, its "
                f"measurement sent {sent} time(s); controller missing?)"
            )
        else:
            if self._waits_for_control(run):
                self._resend_pending(run, now)
            return
        if run.refused_since_pending:
            reason += (
                f"; {run.refused_since_pending} control(s) refused meanwhile, the last: "
                f"{run.last_refusal}"
            )
        run.loop.trip(reason)
        self._end_run(run, "tripped", run.expected, reason)

    @staticmethod
    def _waits_for_control(run: _Run) -> bool:
        """Whether the plant is waiting for the pending sample's control: always in lock-step;
        free-running with ``deadline_policy`` ``wait`` once its measurement is out and no
        answer came (``hold`` never waits: the held control is applied at the deadline)."""
        if run.settings.mode == "lockstep":
            return True
        return (
            run.settings.deadline_policy == "wait"
            and run.published == run.loop.sample
            and run.answered != run.loop.sample
        )

    def _resend_pending(self, run: _Run, now: float) -> None:
        """Over the topics, while the plant waits for a control (`_waits_for_control`): send
        the pending measurement again when its control has not come within
        ``RESEND_FRACTION`` of the timeout (and again each such period)."""
        period = RESEND_FRACTION * run.settings.controller_timeout
        if self._in_process is not None or not run.pending_bytes:
            return  # composed: nothing to lose in process; nothing sent yet
        if now - run.pending_since < period or now - run.resent_at < period:
            return
        if run.resent_sample != run.expected:
            run.resent_sample, run.resends_of_pending = run.expected, 0
        run.resent_at = now
        run.resends_of_pending += 1
        run.retransmissions["resent_measurements"] += 1
        self._publish_measurement_bytes(run.pending_bytes)

    def _end_run(self, run: _Run, event: str, sample: int, reason: str | None) -> None:
        if run.state == "ended":
            return
        run.state = "ended"
        reason = short_text(reason or "")
        if run.timer is not None:
            self.destroy_timer(run.timer)
            run.timer = None
        self._flush_record(run, time.time())  # every row is out before the final event
        deadlines = None if run.deadlines is None else run.deadlines.as_dict()
        # CPU seconds of the executor thread over the run: the plant's callbacks (composed
        # mode: every node's), a figure the machine's load does not set as it sets wall time.
        cpu = time.thread_time() - run.thread_cpu_start
        retransmissions = run.retransmissions
        self._publish_event(
            event,
            sample,
            reason,
            run.run_id,
            run.rows,
            run.anomalies,
            deadlines,
            cpu,
            retransmissions,
        )
        level = "ok" if event == "finished" else "error"
        text = f"run {run.run_id} {event} at sample {sample}" + (f": {reason}" if reason else "")
        values = {"run_id": run.run_id, "rows": run.rows, **run.anomalies}
        if retransmissions is not None:
            values.update(retransmissions)
        if deadlines is not None:
            values.update({f"deadline_{k}": v for k, v in deadlines.items()})
        self._diagnose(level, text, values)
        if event == "tripped":
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        if self._run is run:
            self._run = None
        self._last_run = run

    # --- reporting -------------------------------------------------------------------------

    def _publish_event(
        self,
        event: str,
        sample: int,
        reason: str,
        run_id: str,
        rows: int,
        anomalies: dict,
        deadlines: dict | None = None,
        thread_cpu: float | None = None,
        retransmissions: dict | None = None,
    ) -> None:
        content = {
            "event": event,
            "sample": int(sample),
            "reason": short_text(reason),
            "run_id": run_id,
            "rows": int(rows),
            "anomalies": dict(anomalies),
        }
        if deadlines is not None:
            content["deadlines"] = deadlines
        if thread_cpu is not None and math.isfinite(thread_cpu):
            content["thread_cpu_seconds"] = thread_cpu
        if retransmissions is not None:
            content["retransmissions"] = dict(retransmissions)
        self._event_pub.publish(json_message(json_safe(content)))

    def _anomaly(self, run: _Run, text: str) -> None:
        run.reported += 1
        if run.reported <= _ANOMALY_REPORTS or run.reported % 1000 == 0:
            self._diagnose("warn", text, {"run_id": run.run_id, **run.anomalies})

    def _diagnose(self, level: str, message: str, values: dict | None = None) -> None:
        self._diagnostics_pub.publish(
            diagnostic_array(f"{PLANT_NODE}: run", level, short_text(message), values)
        )

    def _publish_status(self) -> None:
        run = self._run or self._last_run
        values: dict[str, Any] = {"stray_controls": self._stray_controls}
        if run is None:
            message = "idle: waiting for a timeline"
        else:
            if run.deadlines is not None:
                values.update({f"deadline_{k}": v for k, v in run.deadlines.as_dict().items()})
            values.update(
                {
                    "run_id": run.run_id,
                    "mode": run.settings.mode,
                    "sample": run.loop.sample,
                    "end_sample": run.loop.timeline.end_sample,
                    "rows": run.rows,
                    **run.anomalies,
                }
            )
            message = f"run {run.run_id} {run.state}"
            if run.loop.trip_reason:
                message += f" (tripped: {run.loop.trip_reason})"
        self._diagnostics_pub.publish(
            diagnostic_array(f"{PLANT_NODE}: status", "ok", message, values)
        )


def main(args: list[str] | None = None) -> int:
    """Run the plant node until SIGINT or SIGTERM."""
    return run_node(PlantNode, PLANT_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
