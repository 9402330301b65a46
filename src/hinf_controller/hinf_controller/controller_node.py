"""ROS 2 node ``hinf_controller``: the digital controller of the inverter.

A thin adapter: its parameters are the fields of
:class:`hinf_controller.config.ControllerConfig` (same names; ``plant_parameters.<field>`` for
the plant's circuit values, NaN meaning the plant's default), checked through the core when
they are set; the service ``/hinf_controller/synthesize`` designs a controller from the current
parameters with :func:`hinf_controller.design_cache.cached_design` (read from the design cache
when an earlier synthesis made the same configuration with the same source, else designed by
:func:`hinf_controller.design.design_controller_guarded` in a child process; waited for by a
worker thread, so measurements keep being served), and each measurement is
passed to :meth:`hinf_controller.discrete_controller.DiscreteController.step`. The protocol is
described in ``docs/protocol.md``.

Extra parameter: ``synthesize_on_start`` (bool, default true) designs a controller from the
start-up parameters as soon as the node spins. A service request made while the parameters are
those of the design in place, or of the one running, is answered with that design (the
synthesis is deterministic; python-control itself is loaded with the first design that is
not read from the cache). The log, the diagnostics and the design's summary (``design_source``
``"cache"`` or ``"synthesis"``, ``design_cache``: what the cache did) say where a design came
from; a cache entry that could not be used is ignored with the reason (a warning).

A new design replaces the running controller between two samples, started with
``bumpless_start(last_output, last_measurement)`` so that the control output does not jump;
a failed design leaves the running controller in place.

Runs: every measurement carries its run id (``header.frame_id``) and sample index, and each
control goes out with the same run id. Measurement 0 of a new run id starts that run (the
controller's state reset to zero, as in the in-process simulation, and the anomaly counters
restart) when no run is in progress, when the plant's ``/inverter/event`` said the current one
ended, or when the plant announced the new one (event ``started``); a measurement 0 that
arrives before the announcement waits for it. Every other measurement is served only if it is
the current run's next sample with finite values, or a repeat of the one served last (the
plant sends a measurement again when its control is late: it gets the control sent for it, the
controller not advanced, counted as ``repeated_answers``); anything else (another run's, out of
order, non-finite, mislabelled) is refused before it touches any state: counted, reported on
/diagnostics. When the plant's final event of a run arrives the node publishes the run's
counters (diagnostic ``run <id> ended``), which the scenario puts in the report.

The synthesis service answers when the design is done, without holding the executor: its
callback starts the worker and returns a "deferred" marker; the node keeps the request's header
and sends the response (:meth:`rclpy.service.Service.send_response`) from the executor thread
once the worker is done. This works with every rclpy executor, including the EventsExecutor,
which runs neither coroutine callbacks nor guard conditions; it relies on rclpy's executors
passing a service callback's return value to ``service.send_response(response, header)``,
which is how rclpy 7.1 (Jazzy) does it (tests/test_ros_nodes.py checks it for both executors).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.service import Service
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hinf_controller.config import CONFIG_FIELDS, ConfigError, ControllerConfig
from hinf_controller.operating_set import OperatingSet
from inverter_plant.cdr_codec import MessageError, NamedArray
from inverter_plant.node_runtime import run_node
from inverter_plant.plant_parameters_ros import (
    PLANT_PARAMETER_FIELDS,
    PLANT_PARAMETER_PREFIX,
    plant_parameter_overrides,
)
from inverter_plant.ros_messages import diagnostic_array, json_message, parse_json, short_text
from inverter_plant.ros_names import (
    CONTROL_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    LATCHED_QOS,
    MEASUREMENT_TOPIC,
    STREAM_QOS,
    STREAM_READER_QOS,
    SYNTHESIS_TOPIC,
    SYNTHESIZE_SERVICE,
)
from inverter_plant.serialization import json_safe

if TYPE_CHECKING:  # python-control loads with the first design, not at start-up
    from hinf_controller.design_cache import DesignRecord

#: The operating set's fields are the scalar ROS parameters ``operating_set.<field>``.
OPERATING_SET_PREFIX = "operating_set."
OPERATING_SET_FIELDS = tuple(f.name for f in dataclasses.fields(OperatingSet))

#: What the service callback returns: "the answer comes later" (see the module docstring).
_DEFERRED = Trigger.Response(success=False, message="deferred")

#: Anomaly diagnostics published before they are only counted (then one in 1000).
_ANOMALY_REPORTS = 50


def controller_config(values: dict[str, Any]) -> ControllerConfig:
    """The controller configuration the node's parameter values describe.

    Raises
    ------
    ConfigError
        Naming the field and the reason.
    """
    mapping = {name: values[name] for name in CONFIG_FIELDS}
    mapping["plant_parameters"] = plant_parameter_overrides(values)
    mapping["operating_set"] = {
        name: values[OPERATING_SET_PREFIX + name] for name in OPERATING_SET_FIELDS
    }
    try:
        return ControllerConfig.from_mapping(mapping)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc)) from None


#: Run ids whose end or start the node remembers (plant events).
_KNOWN_RUNS = 64

#: The counters of a run (published with every anomaly and when the run ends).
ANOMALY_KINDS = (
    "refused_measurements",
    "mislabelled_measurements",
    "foreign_measurements",
    "out_of_order_measurements",
    "measurements_without_controller",
)


@dataclasses.dataclass
class _Run:
    """The run being served: its id, its codecs, the next sample index."""

    run_id: str
    measurement: NamedArray
    control: NamedArray
    expected: int = 0


@dataclasses.dataclass
class _Active:
    """The controller in use and the message layout it expects."""

    controller: Any
    design: DesignRecord
    config: ControllerConfig
    measurement: NamedArray
    control: NamedArray
    summary: dict


class ControllerNode(Node):
    """The ``hinf_controller`` node (see the module docstring)."""

    def __init__(self, **node_options):
        super().__init__(CONTROLLER_NODE, **node_options)
        self._parameter_names: list[str] = []
        defaults = ControllerConfig()
        for name in CONFIG_FIELDS:
            self._declare(name, getattr(defaults, name), f"ControllerConfig.{name}")
        for field in PLANT_PARAMETER_FIELDS:
            self._declare(PLANT_PARAMETER_PREFIX + field, math.nan, "plant value; NaN: default")
        for name in OPERATING_SET_FIELDS:
            value = getattr(defaults.operating_set, name)
            self._declare(OPERATING_SET_PREFIX + name, value, f"OperatingSet.{name}")
        self.declare_parameter(
            "synthesize_on_start",
            True,
            ParameterDescriptor(description="design a controller as soon as the node spins"),
        )
        # Refuses to start on an invalid configuration (a params file with a bad value).
        controller_config(self._parameter_values())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._control_pub = self.create_publisher(JointState, CONTROL_TOPIC, STREAM_QOS)
        # Per sample: the serialized bytes' publish without rclpy's wrapper (see the plant node).
        self._publish_control_bytes = self._control_pub.handle.publish_raw
        self._synthesis_pub = self.create_publisher(String, SYNTHESIS_TOPIC, LATCHED_QOS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_QOS
        )
        self._measurement_sub = self.create_subscription(
            JointState, MEASUREMENT_TOPIC, self._on_measurement, STREAM_READER_QOS, raw=True
        )
        # Composed mode (`take_measurements_in_process`): the plant hands each measurement
        # over directly and the control is published only while something else subscribes.
        self._control_watched = True
        self._service = self.create_service(Trigger, SYNTHESIZE_SERVICE, self._on_synthesize)
        self._service.send_response = self._send_or_defer
        self._deferred: list = []  # headers of requests answered when the design is done

        self._lock = threading.Lock()
        self._active: _Active | None = None
        self._running: Future | None = None
        self._running_config: ControllerConfig | None = None
        self._queued = False
        self._last_output: np.ndarray | None = None
        self._last_measurement: np.ndarray | None = None
        self._last_sample = -1
        self._run: _Run | None = None
        self._started_runs: list[str] = []  # announced by the plant (event "started")
        self._ended_runs: list[str] = []  # ended (event "finished" or "tripped")
        # A measurement 0 that came before the plant announced its run: (run id, message).
        self._waiting_start: tuple[str, bytes] | None = None
        self.anomalies = dict.fromkeys(ANOMALY_KINDS, 0)
        self.repeated_answers = 0  # this run's measurements answered again (sent twice)
        self.create_subscription(String, EVENT_TOPIC, self._on_event, EVENT_QOS)
        self._reported = 0
        self._start_timer = None
        if self.get_parameter("synthesize_on_start").value:
            self._start_timer = self.create_timer(
                0.0, self._synthesize_on_start, clock=Clock(clock_type=ClockType.STEADY_TIME)
            )

    # --- parameters ------------------------------------------------------------------------

    def _declare(self, name: str, default: Any, description: str) -> None:
        self.declare_parameter(name, default, ParameterDescriptor(description=description))
        self._parameter_names.append(name)

    def _parameter_values(self) -> dict[str, Any]:
        return {p.name: p.value for p in self.get_parameters(self._parameter_names)}

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        values = self._parameter_values()
        changed = False
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
                changed = True
        if changed:
            try:
                controller_config(values)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    @property
    def config(self) -> ControllerConfig:
        """The configuration the next synthesis uses (the current parameters)."""
        return controller_config(self._parameter_values())

    @property
    def active_summary(self) -> dict | None:
        """Summary of the design in use, or None."""
        active = self._active
        return None if active is None else active.summary

    # --- measurements ----------------------------------------------------------------------

    def _on_measurement(self, data: bytes) -> None:
        with self._lock:
            self._serve(data)

    def _serve(self, data: bytes) -> None:
        """Answer a serialized measurement, or refuse it without changing any state (see the
        module docstring)."""
        active = self._active
        if active is None:
            self._anomaly(
                "measurements_without_controller",
                "measurement received but no controller has been designed yet (nothing published)",
            )
            return
        run = self._run
        codec = active.measurement if run is None else run.measurement
        try:
            found = codec.read(data)
            if found is None:
                raise MessageError(
                    f"{NamedArray.describe(data)}: the controller expects {codec.names} "
                    "(nothing published)"
                )
            frame, row = found
            sample = NamedArray.sample_of(row)
        except MessageError as exc:
            self._anomaly("mislabelled_measurements", f"refused measurement {exc}")
            return
        # row[1:]: a view of the received bytes, which are immutable.
        answered = self._answer(active, frame, sample, row[1:], data)
        if answered is not None:
            run, output = answered
            self._publish_control_bytes(
                run.control.encode_stamped(sample, output, codec.stamp_of(data))
            )

    def _answer(
        self,
        active: _Active,
        frame: str,
        sample: int,
        measurement: np.ndarray,
        data: bytes | None,
    ) -> tuple[_Run, np.ndarray] | None:
        """Serve a decoded measurement: the control and the run it belongs to, or None when
        it is refused (counted, nothing changed). `data`: the serialized message, kept when
        measurement 0 waits for the plant's announcement (None: handed over in process)."""
        run = self._run
        if not all(map(math.isfinite, measurement.tolist())):  # floats: 4x numpy scalars
            self._anomaly(
                "refused_measurements",
                f"refused measurement {sample}: not finite (controller not advanced, nothing "
                "published)",
            )
            return None
        new_run = run is None or frame != run.run_id
        if new_run:
            if sample != 0:
                self._anomaly(
                    "foreign_measurements",
                    f"refused measurement {sample} of run {short_text(frame, 80)!r}: "
                    + ("no run" if run is None else f"run {run.run_id!r}")
                    + " is in progress and a run starts at sample 0 (ignored)",
                )
                return None
            if not self._may_start(frame):
                self._waiting_start = None if data is None else (frame, data)
                self._anomaly(
                    "foreign_measurements",
                    f"refused measurement 0 of run {short_text(frame, 80)!r}: run "
                    f"{run.run_id!r} is in progress and the plant has not announced the new "
                    "one (kept until it does)",
                )
                return None
        elif sample == self._last_sample == run.expected - 1 and np.array_equal(
            measurement, self._last_measurement
        ):
            # The plant sent the measurement again (no control came in time): the control
            # computed for it, again, without advancing the controller.
            self.repeated_answers += 1
            return run, self._last_output
        elif sample != run.expected:
            what = "duplicate or late" if sample < run.expected else "future"
            self._anomaly(
                "out_of_order_measurements",
                f"{what} measurement {sample} (expected {run.expected}; ignored)",
            )
            return None
        controller = active.controller
        if new_run:
            saved = controller.state
            controller.reset()  # a new run: from rest
        try:
            output = controller.step(measurement)
        except ValueError as exc:
            if new_run:
                controller.reset(saved)
            self._anomaly(
                "refused_measurements",
                f"refused measurement {sample}: {exc} (controller not advanced, nothing published)",
            )
            return None
        if new_run:
            model = active.config.plant_model()
            run = self._run = _Run(
                frame,
                NamedArray(model.measurements, frame_id=frame),
                NamedArray(model.control_inputs, frame_id=frame),
            )
            self.anomalies = dict.fromkeys(ANOMALY_KINDS, 0)
            self.repeated_answers = 0
            self._reported = 0
            self._waiting_start = None
        run.expected = sample + 1
        self._last_output = output
        self._last_measurement = measurement
        self._last_sample = sample
        return run, output

    # --- composed mode: measurements handed over in process --------------------------------

    def take_measurements_in_process(self) -> None:
        """Composed mode: the plant node in this process hands every measurement over.

        The measurement subscription goes (the plant publishes ``/inverter/measurement`` only
        for other subscribers, so nothing arrives twice); :meth:`serve_in_process` serves
        instead. Call it before the node spins.
        """
        if self._measurement_sub is not None:
            self.destroy_subscription(self._measurement_sub)
            self._measurement_sub = None
        self.refresh_in_process_observers()

    def refresh_in_process_observers(self) -> None:
        """Composed mode: publish ``/inverter/control`` from now on only while it has a
        subscriber (the plant's own subscription is gone, so any subscriber is another)."""
        self._control_watched = self._control_pub.get_subscription_count() > 0

    def serve_in_process(
        self, run_id: str, sample: int, measurement: np.ndarray, sample_time: float
    ) -> np.ndarray | None:
        """Composed mode: the control for the plant's measurement `sample` of `run_id`.

        The same checks, step and counters as a measurement received on the topic (the
        plant hands measurement 0 over only for a run it has announced). The control also
        goes out on ``/inverter/control``, the same bytes as in a three-process run, while
        something subscribes to it.

        Parameters
        ----------
        run_id : str
        sample : int
        measurement : numpy.ndarray
            ``y_k``; kept (for a bumpless start), so the caller must not change it.
        sample_time : float
            The stamp of the control is ``sample * sample_time``.

        Returns
        -------
        numpy.ndarray or None
            ``u_k``, or None when the measurement is refused (counted, nothing published).
        """
        with self._lock:
            if sample == 0 and run_id not in self._started_runs:
                self._started_runs.append(run_id)  # the plant's announcement, in process
                del self._started_runs[:-_KNOWN_RUNS]
            active = self._active
            if active is None:
                self._anomaly(
                    "measurements_without_controller",
                    "measurement received but no controller has been designed yet (nothing "
                    "published)",
                )
                return None
            answered = self._answer(active, run_id, sample, measurement, None)
            if answered is None:
                return None
            run, output = answered
            if self._control_watched:
                self._publish_control_bytes(run.control.encode(sample, output, sample, sample_time))
            return output

    def _may_start(self, run_id: str) -> bool:
        """Whether measurement 0 of `run_id` may start a run now."""
        run = self._run
        return run is None or run.run_id in self._ended_runs or run_id in self._started_runs

    def _on_event(self, message: String) -> None:
        """The plant's run events: which runs started and ended."""
        try:
            event = parse_json(message)
            name, run_id = str(event["event"]), str(event["run_id"])
        except (ValueError, KeyError):
            return
        if name not in ("started", "finished", "tripped"):
            return
        with self._lock:
            known = self._started_runs if name == "started" else self._ended_runs
            if run_id in known:
                return
            known.append(run_id)
            del known[:-_KNOWN_RUNS]
            waiting = self._waiting_start
            if name == "started" and waiting is not None and waiting[0] == run_id:
                self._waiting_start = None
                self._serve(waiting[1])
            run = self._run
            if name != "started" and run is not None and run.run_id == run_id:
                self._diagnose(
                    "warn" if any(self.anomalies.values()) else "ok",
                    f"run {run_id} ended: {run.expected} measurement(s) served",
                    {
                        "run_id": run_id,
                        "served": run.expected,
                        "repeated_answers": self.repeated_answers,
                        **self.anomalies,
                    },
                )

    def _anomaly(self, kind: str, text: str) -> None:
        self.anomalies[kind] += 1
        self._reported += 1
        if self._reported <= _ANOMALY_REPORTS or self._reported % 1000 == 0:
            run_id = "" if self._run is None else self._run.run_id
            self._diagnose("warn", short_text(text), {"run_id": run_id, **self.anomalies})

    # --- synthesis -------------------------------------------------------------------------

    def _synthesize_on_start(self) -> None:
        if self._start_timer is not None:
            self._start_timer.cancel()
            self.destroy_timer(self._start_timer)
            self._start_timer = None
        self.start_synthesis("synthesize_on_start")

    def _on_synthesize(self, request, response):
        """Start a design; answered by `_answer_deferred` once it is in place (or failed).

        When the design in place, or the one running, comes from the current parameters, it
        is the answer: the synthesis is deterministic, so designing again would only repeat
        it (the scenario's request right after the start-up design, on the same values).
        """
        try:
            config = self.config
        except ConfigError:
            config = None  # start_synthesis answers with the reason
        if self._running is not None:
            if config is None or config != self._running_config:
                self._queued = True  # from older parameters: answer with the next one
            return _DEFERRED
        active = self._active
        if active is not None and config is not None and config == active.config:
            response.success, response.message = True, _json(active.summary)
            return response
        future = self.start_synthesis("service")
        if future.done():  # refused at once (invalid parameters)
            response.success, response.message = future.result()
            return response
        return _DEFERRED

    def _send_or_defer(self, response, header) -> None:
        if response is _DEFERRED:
            self._deferred.append(header)
        else:
            Service.send_response(self._service, response, header)

    def _answer_deferred(self, future: Future) -> None:
        """Answer the waiting requests (executor thread), or start the design they queued."""
        if self._queued:
            self._queued = False
            future = self.start_synthesis("service")
            if not future.done():
                return  # answered when this one is done
        success, message = future.result()
        headers, self._deferred = self._deferred, []
        for header in headers:
            Service.send_response(
                self._service, Trigger.Response(success=success, message=message), header
            )

    def start_synthesis(self, trigger: str) -> Future:
        """Design from the current parameters in a worker thread.

        Returns
        -------
        rclpy.task.Future
            Done with ``(success, message)``, ``message`` being the JSON summary or the JSON
            ``{"error": reason}``, once the new controller is in place (or the design failed).
        """
        future = Future()
        if self._running is not None:
            future.set_result((False, _json({"error": "a synthesis is already running"})))
            return future
        try:
            config = self.config
        except ConfigError as exc:
            future.set_result((False, _json({"error": str(exc)})))
            return future
        self._running = future
        self._running_config = config
        future.add_done_callback(self._answer_deferred)
        worker = threading.Thread(
            target=self._synthesis_worker,
            args=(config, future, trigger),
            name="hinf_controller-synthesis",
            daemon=True,
        )
        worker.start()
        return future

    def _synthesis_worker(self, config: ControllerConfig, future: Future, trigger: str) -> None:
        from hinf_controller.design_cache import cached_design

        started = time.monotonic()
        try:
            made_by = "the hinf_controller node's synthesis child"
            design: DesignRecord | str = cached_design(config, made_by=made_by)[0]
        except Exception as exc:  # noqa: BLE001 - reported, never a dead worker
            from hinf_controller.design import DesignError  # loaded by the failed design

            design = str(exc) if isinstance(exc, DesignError) else f"{type(exc).__name__}: {exc}"
        elapsed = time.monotonic() - started
        executor = self.executor
        if executor is None:  # not spun: install from this thread (under the lock)
            self._finish_synthesis(config, design, elapsed, future, trigger)
        else:
            executor.create_task(self._finish_synthesis, config, design, elapsed, future, trigger)

    def _finish_synthesis(
        self,
        config: ControllerConfig,
        design: DesignRecord | str,
        elapsed: float,
        future: Future,
        trigger: str,
    ) -> None:
        try:
            if isinstance(design, str):
                self._diagnose(
                    "error",
                    f"synthesis failed ({trigger}); the previous controller stays in place: "
                    f"{design}",
                    {"wall_time": f"{elapsed:.3f}"},
                )
                self.get_logger().error(f"synthesis failed: {design}")
                outcome = (False, _json({"error": design, "wall_time": elapsed}))
            else:
                outcome = (True, _json(self._install(config, design, elapsed, trigger)))
        except Exception as exc:  # noqa: BLE001
            outcome = (False, _json({"error": f"{type(exc).__name__}: {exc}"}))
        finally:
            self._running = None
        future.set_result(outcome)

    def _install(
        self, config: ControllerConfig, design: DesignRecord, elapsed: float, trigger: str
    ) -> dict:
        controller = design.discrete_controller()
        model = config.plant_model()
        summary = json_safe(dict(design.summary))
        cached = design.source == "cache"
        if design.cache_note.startswith("design cache entry ignored"):
            self.get_logger().warning(design.cache_note)
            self._diagnose("warn", short_text(design.cache_note))
        with self._lock:
            residual = None
            swapped_at = None
            if self._last_output is not None:
                try:
                    residual = controller.bumpless_start(self._last_output, self._last_measurement)
                    swapped_at = self._last_sample + 1
                except ValueError as exc:  # another plant: nothing to match
                    self._diagnose("warn", f"no bumpless start for the new controller: {exc}")
            summary.update(
                {
                    "trigger": trigger,
                    "synthesis_wall_time": elapsed,
                    "swapped_at_sample": swapped_at,
                    "bumpless_residual": residual,
                    "design_source": design.source,
                    "design_cache": design.cache_note,
                    "config": json_safe(config.as_dict()),
                }
            )
            self._active = _Active(
                controller=controller,
                design=design,
                config=config,
                measurement=NamedArray(model.measurements),
                control=NamedArray(model.control_inputs),
                summary=summary,
            )
        self._synthesis_pub.publish(json_message(summary))
        stable = summary.get("discrete_stable")
        self._diagnose(
            "ok" if stable else "warn",
            f"controller {'read from the design cache' if cached else 'designed'} ({trigger}): "
            f"{config.law} for {config.plant}, "
            f"gamma {summary.get('gamma', 'n/a')}, discrete loop "
            f"{'stable' if stable else 'reported UNSTABLE'}"
            + ("" if swapped_at is None else f", in use from sample {swapped_at}"),
            {
                "gamma": summary.get("gamma"),
                "controller_order": summary.get("controller_order"),
                "discrete_order": summary.get("discrete_order"),
                "discrete_spectral_radius": summary.get("discrete_spectral_radius"),
                "wall_time": f"{elapsed:.3f}",
                "design_source": design.source,
            },
        )
        self.get_logger().info(
            f"controller {'read from the design cache' if cached else 'designed'} in "
            f"{elapsed:.2f} s ({trigger}); discrete stable: {stable}"
        )
        return summary

    def _diagnose(self, level: str, message: str, values: dict | None = None) -> None:
        self._diagnostics_pub.publish(
            diagnostic_array(f"{CONTROLLER_NODE}: controller", level, message, values)
        )


def _json(content: dict) -> str:
    return json_message(json_safe(content)).data


def main(args: list[str] | None = None) -> int:
    """Run the controller node until SIGINT or SIGTERM."""
    return run_node(ControllerNode, CONTROLLER_NODE, args)


if __name__ == "__main__":
    sys.exit(main())
