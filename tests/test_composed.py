"""Composed mode: the plant hands each lock-step measurement to the controller in process.

The plant and controller nodes run in this test process under one executor, linked as
``run_experiment --composed`` links them (`PlantNode.serve_controller_in_process`), and driven
by a test node that plays the scenario (parameters, synthesis, timeline, the recorder). Checked:
the recorded rows equal the in-process simulation bit for bit, and the same nodes as two
processes; a parameter step's event names the same sample in both; a subscriber of
``/inverter/measurement`` and of ``/inverter/control`` in another node of this process, and one
of ``/inverter/measurement`` in another process, get every sample with its values.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest
from ros_helpers import Spinner, wait_until

from hinf_controller.design import design_controller_guarded
from inverter_plant.cdr_codec import NamedArray, RecordBlock, samples_to_stamp
from inverter_plant.node_runtime import make_executor
from inverter_plant.ros_messages import json_message
from inverter_plant.ros_names import (
    CLOCK_TOPIC,
    CONTROL_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    LATCHED_QOS,
    MEASUREMENT_TOPIC,
    RECORD_QOS,
    RECORD_TOPIC,
    STREAM_QOS,
    SYNTHESIS_TOPIC,
    TIMELINE_TOPIC,
)
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import experiment_from_mapping, load_experiment
from scenario_runner.scenario_node import controller_parameters_of, plant_parameters_of

pytestmark = pytest.mark.ros

#: Wall seconds for a run here (a shared, loaded 2-core machine).
LIMIT = 240.0

#: The subscriber in another process: every /inverter/measurement message it gets, saved.
OBSERVER = """
import sys, time
import numpy as np
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from inverter_plant.cdr_codec import NamedArray
from inverter_plant.node_runtime import init_ros, make_executor, spin_until
from inverter_plant.ros_names import MEASUREMENT_TOPIC, STREAM_QOS

out, count, names = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(",")
stop = init_ros()
node = Node("test_measurement_observer")
received = []
node.create_subscription(JointState, MEASUREMENT_TOPIC, received.append, STREAM_QOS, raw=True)
executor = make_executor("events")
executor.add_node(node)
print("subscribed", flush=True)
spin_until(executor, lambda: len(received) >= count or stop.is_set(), 200.0)
codec = NamedArray(names)
np.save(out, np.array([codec.decode(data) for data in received]).reshape(len(received), -1))
node.destroy_node()
rclpy.try_shutdown()
"""


def short_run_with_a_load_step():
    """Case IV cut to 0.1 s (2001 samples), the load 10 ohm from 0.05 s (sample 1000)."""
    source = copy.deepcopy(load_experiment("grid_forming_case_iv").source)
    source["timeline"]["end_time"] = 0.1
    source["timeline"]["events"] = [e for e in source["timeline"]["events"] if e["time"] <= 0.1]
    source["timeline"]["events"].append(
        {"time": 0.05, "parameter": "load_conductance", "value": 0.1}
    )
    return experiment_from_mapping(source, "composed_test.yaml")


@pytest.fixture(scope="module")
def reference():
    experiment = short_run_with_a_load_step()
    return experiment, simulate(experiment, design_controller_guarded(experiment.controller))


class Driver:
    """A test node playing the scenario: sends the timeline, keeps the sample topics, the
    record blocks and the events."""

    def __init__(self, context, measurements, controls):
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        self.node = Node("test_driver", context=context)
        self.lock = threading.Lock()
        self.received = {"measurement": [], "control": [], "record": [], "event": [], "clock": []}
        self.timeline_pub = self.node.create_publisher(String, TIMELINE_TOPIC, LATCHED_QOS)
        for key, topic, kind, qos in (
            ("measurement", MEASUREMENT_TOPIC, JointState, STREAM_QOS),
            ("control", CONTROL_TOPIC, JointState, STREAM_QOS),
            ("record", RECORD_TOPIC, Float64MultiArray, RECORD_QOS),
            # Deeper than the plant's KEEP_LAST 1: a burst holds two or three clock messages.
            ("clock", CLOCK_TOPIC, Clock, QoSProfile(depth=1000)),
        ):
            self.node.create_subscription(kind, topic, self._keeper(key), qos, raw=True)
        self.node.create_subscription(String, EVENT_TOPIC, self._on_event, EVENT_QOS)
        self.codecs = {"measurement": NamedArray(measurements), "control": NamedArray(controls)}

    def _keeper(self, key):
        def keep(data):
            with self.lock:
                self.received[key].append(data)

        return keep

    def _on_event(self, message):
        with self.lock:
            self.received["event"].append(json.loads(message.data))

    def events(self, name=None):
        with self.lock:
            return [e for e in self.received["event"] if name is None or e["event"] == name]

    def start(self, experiment, run_id):
        content = {
            "timeline": experiment.timeline.to_dict(),
            "run_id": run_id,
            "wait_for_recorder": True,
        }
        self.timeline_pub.publish(json_message(content))

    def wait_end(self, rows):
        assert wait_until(lambda: self.events("finished") or self.events("tripped"), LIMIT)
        (final,) = self.events("finished") + self.events("tripped")
        assert final["event"] == "finished", final
        assert final["rows"] == rows and not any(final["anomalies"].values()), final
        assert wait_until(lambda: self.recorded_rows() == rows, 30)
        return final

    def recorded_rows(self) -> int:
        with self.lock:
            return sum(RecordBlock.rows_in(data) for data in self.received["record"])

    def rows(self, names):
        with self.lock:
            blocks = [RecordBlock.decode(data, names) for data in self.received["record"]]
        return np.vstack(blocks)[:, :-1]  # without the wall time

    def stream(self, key):
        with self.lock:
            messages = list(self.received[key])
        return np.array([self.codecs[key].decode(data) for data in messages])


def set_parameters(node, values: dict) -> None:
    from rclpy.parameter import Parameter

    result = node.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
    assert result.successful, result.reason


def composed_run(context, experiment, observer_count=0, executor_kind="events", **plant_values):
    """Run the experiment on linked plant and controller nodes in this process (the plant's
    parameters: the experiment's, then `plant_values`); the driver and the final event."""
    from rclpy.parameter import Parameter

    from hinf_controller.controller_node import ControllerNode
    from inverter_plant.plant_node import PlantNode

    plant = PlantNode(context=context)
    controller = ControllerNode(
        context=context, parameter_overrides=[Parameter("synthesize_on_start", value=False)]
    )
    plant.serve_controller_in_process(controller)
    model = experiment.plant_config().model()
    driver = Driver(context, model.measurements, model.control_inputs)
    executor = make_executor(executor_kind, context=context)
    for node in (plant, controller, driver.node):
        executor.add_node(node)
    spinner = Spinner(executor)
    try:
        set_parameters(plant, {**plant_parameters_of(experiment), **plant_values})
        set_parameters(controller, controller_parameters_of(experiment))
        future = controller.start_synthesis("test")
        assert wait_until(future.done, LIMIT) and future.result()[0], future.result()
        # Every subscriber matched before the run: the driver's two, and the observers.
        assert wait_until(
            lambda: (
                plant._measurement_pub.get_subscription_count() == 1 + observer_count
                and controller._control_pub.get_subscription_count() == 1
            ),
            30,
        )
        driver.start(experiment, "composed-run")
        final = driver.wait_end(experiment.timeline.end_sample + 1)
        return driver, final
    finally:
        spinner.stop()
        for node in (plant, controller, driver.node):
            executor.remove_node(node)
            node.destroy_node()


@pytest.mark.processes  # the subscriber in another process
def test_a_composed_run_equals_the_simulation_and_publishes_every_sample(
    isolated_context, reference, tmp_path
):
    experiment, recording = reference
    samples = experiment.timeline.end_sample + 1
    model = experiment.plant_config().model()
    env = dict(os.environ, ROS_DOMAIN_ID=str(isolated_context.get_domain_id()))
    out = tmp_path / "observed.npy"
    observer = subprocess.Popen(
        [
            sys.executable,
            "-c",
            OBSERVER,
            str(out),
            str(samples),
            ",".join(model.measurements),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert observer.stdout.readline().strip() == "subscribed"
        driver, final = composed_run(isolated_context, experiment, observer_count=1)
        assert observer.wait(60) == 0, observer.stdout.read()
    finally:
        if observer.poll() is None:
            observer.kill()
            observer.wait(10)
    rows = driver.rows(recording.names)
    assert rows.shape == recording.data.shape
    assert np.array_equal(rows, recording.data)  # bit for bit
    # The load step's event, after that sample's measurement.
    (step,) = driver.events("parameter_step")
    assert step["sample"] == 1000 and step["parameters"] == {"load_conductance": 0.1}
    measured = [recording.names.index(name) for name in model.measurements]
    commands = [recording.names.index(f"command_{name}") for name in model.control_inputs]
    expected_measurements = recording.data[:, [0, *measured]]
    expected_controls = recording.data[:, [0, *commands]]
    # Another node of this process, and another process: every sample, its values.
    assert np.array_equal(driver.stream("measurement"), expected_measurements)
    assert np.array_equal(driver.stream("control"), expected_controls)
    assert np.array_equal(np.load(out), expected_measurements)
    # /clock every clock_period (1 ms: 20 samples) of simulated time.
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    with driver.lock:
        clocks = [deserialize_message(data, Clock).clock for data in driver.received["clock"]]
    assert clocks == [samples_to_stamp(k, experiment.sample_time) for k in range(0, samples, 20)]


@pytest.mark.processes
def test_a_composed_run_equals_the_plant_and_controller_as_processes(
    isolated_context, ros_context, processes, reference
):
    """The same timeline through the two node processes (the topics both ways) and composed:
    the same rows, and the load step's event at the same sample."""
    experiment, recording = reference
    samples = experiment.timeline.end_sample + 1
    model = experiment.plant_config().model()
    from std_msgs.msg import String

    processes.plant(**plant_parameters_of(experiment))
    processes.controller(**controller_parameters_of(experiment))
    driver = Driver(ros_context, model.measurements, model.control_inputs)
    executor = make_executor("events", context=ros_context)
    executor.add_node(driver.node)
    spinner = Spinner(executor)
    try:
        # The controller designs on start (latched on the synthesis topic); the plant starts
        # the run once the controller and the driver's recorder are matched.
        designed = []
        driver.node.create_subscription(String, SYNTHESIS_TOPIC, designed.append, LATCHED_QOS)
        assert wait_until(lambda: designed, LIMIT), processes.logs()
        driver.start(experiment, "processes-run")
        separate_final = driver.wait_end(samples)
        separate_rows = driver.rows(recording.names)
        (separate_step,) = driver.events("parameter_step")
    finally:
        spinner.stop()
        executor.remove_node(driver.node)
        driver.node.destroy_node()
    composed, composed_final = composed_run(isolated_context, experiment)
    assert np.array_equal(composed.rows(recording.names), separate_rows)
    assert np.array_equal(separate_rows, recording.data)
    (composed_step,) = composed.events("parameter_step")
    assert composed_step["sample"] == separate_step["sample"] == 1000
    assert composed_final["sample"] == separate_final["sample"] == samples - 1


@pytest.mark.parametrize(
    ("executor_kind", "mode"),
    [("events", "lockstep"), ("single", "lockstep"), ("events", "free_running")],
)
def test_composed_with_either_executor_and_free_running_equals_the_simulation(
    isolated_context, reference, executor_kind, mode
):
    experiment, recording = reference
    values = {"mode": mode, "real_time_factor": 0.05} if mode == "free_running" else {}
    driver, final = composed_run(isolated_context, experiment, 0, executor_kind, **values)
    assert np.array_equal(driver.rows(recording.names), recording.data)
    if mode == "free_running":  # paced by the wall clock; a late sample is waited for
        assert final["deadlines"]["policy"] == "wait", final
