"""The plant and controller nodes in this process, driven through their topics and services:
parameters are checked through the core, anomalies are reported and counted (never silently
absorbed), the synthesis service answers under both executors, and a failed design leaves the
running controller in place."""

from __future__ import annotations

import collections
import functools
import json
import math
import queue
import re
import threading
import time

import numpy as np
import pytest
from ros_helpers import Spinner, call, wait_until

from inverter_plant.cdr_codec import NamedArray, RecordBlock, samples_to_stamp
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.node_runtime import make_executor
from inverter_plant.ros_messages import json_message
from inverter_plant.ros_names import (
    CONTROL_TOPIC,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    LATCHED_QOS,
    MEASUREMENT_TOPIC,
    RECORD_QOS,
    RECORD_TOPIC,
    STATE_TOPIC,
    STREAM_QOS,
    SYNTHESIZE_SERVICE,
    TIMELINE_TOPIC,
)

pytestmark = pytest.mark.ros


def test_named_array_round_trip():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    codec = NamedArray(["v_err", "i", "i_inv"])
    values = np.array([1.5, -2.25, math.pi])
    data = codec.encode(7, values, 7, 5e-5)
    message = deserialize_message(data, JointState)
    assert list(message.name) == ["sample", "v_err", "i", "i_inv"]
    assert list(message.position) == [7.0, *values.tolist()]  # exact float64
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (0, 350_000)
    assert codec.decode(data).tolist() == [7.0, *values.tolist()]
    assert NamedArray.sample_of(codec.decode(data)) == 7
    stamp = samples_to_stamp(150_000, 2e-4)
    assert (stamp.sec, stamp.nanosec) == (30, 0)
    assert codec.decode(codec.encode(150_000, values, 150_000, 2e-4)) is not None
    with pytest.raises(ValueError, match="not an integer in"):
        NamedArray.sample_of(np.array([2.5, 0.0]))
    # Another serialization of the same names (a frame_id): decoded through rclpy.
    message.header.frame_id = "inverter"
    other = serialize_message(message)
    assert len(other) != len(data)
    assert codec.decode(other).tolist() == [7.0, *values.tolist()]
    assert codec.stamp_of(other) == codec.stamp_of(data)
    # Other names, or one name fewer: not this codec's message.
    assert NamedArray(["v_err", "i", "i_out"]).decode(data) is None
    assert NamedArray(["v_err", "i"]).decode(data) is None


def test_named_array_ignores_alignment_padding():
    """A serializer leaves CDR padding uninitialized: another process's bytes differ there."""
    codec = NamedArray(["v_err", "i", "i_inv"])
    data = bytearray(codec.encode(3, np.array([1.0, 2.0, 3.0]), 3, 5e-5))
    names = range(codec._stamp_offset + 8, codec._values_offset)  # frame_id, names, count
    padding = [i for i in names if codec._layout.match(bytes(data[:i] + b"\xab" + data[i + 1 :]))]
    assert padding, "the layout has padding bytes"  # e.g. after "sample\0"
    for i in padding:
        data[i] = 0xAB
    row = codec.decode(bytes(data))
    assert row.tolist() == [3.0, 1.0, 2.0, 3.0]
    # A changed name byte is not padding.
    name = bytes(data).index(b"v_err")
    data[name] = ord("w")
    assert codec.decode(bytes(data)) is None


def test_record_block_round_trip():
    from rclpy.serialization import serialize_message

    block = RecordBlock(["sample", "time", "v"], capacity=3)
    assert not block.add(np.array([0.0, 0.0, 1.0]), 100.0)
    assert not block.add(np.array([1.0, 5e-5, 2.0]), 100.5)
    message = block.message()
    assert [d.label for d in message.layout.dim] == ["sample", "sample,time,v,wall_time"]
    rows = RecordBlock.decode(serialize_message(message), ["sample", "time", "v"])
    assert rows.tolist() == [[0.0, 0.0, 1.0, 100.0], [1.0, 5e-5, 2.0, 100.5]]
    assert block.count == 0
    assert RecordBlock.decode(serialize_message(message), ["sample", "time", "w"]) is None


class Harness:
    """Nodes under test plus a test node with the other side's topics, in one executor."""

    def __init__(self, context, nodes, executor_kind="events"):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        self.nodes = nodes
        self.node = Node("test_harness", context=context)
        self.lock = threading.Lock()
        self.received = {"measurement": [], "control": [], "state": [], "record": [], "event": []}
        self.diagnostics: list = []
        self.control_pub = self.node.create_publisher(JointState, CONTROL_TOPIC, STREAM_QOS)
        self.measurement_pub = self.node.create_publisher(JointState, MEASUREMENT_TOPIC, STREAM_QOS)
        self.timeline_pub = self.node.create_publisher(String, TIMELINE_TOPIC, LATCHED_QOS)
        self.event_pub = self.node.create_publisher(String, EVENT_TOPIC, EVENT_QOS)
        self.frames: dict[str, list[str]] = {"measurement": [], "control": [], "state": []}
        for key, topic, kind, qos in (
            ("measurement", MEASUREMENT_TOPIC, JointState, STREAM_QOS),
            ("control", CONTROL_TOPIC, JointState, STREAM_QOS),
            ("state", STATE_TOPIC, JointState, STREAM_QOS),
            ("record", RECORD_TOPIC, Float64MultiArray, RECORD_QOS),
            ("event", EVENT_TOPIC, String, EVENT_QOS),
        ):
            self.node.create_subscription(kind, topic, self._keeper(key), qos)
        self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, DIAGNOSTICS_QOS
        )
        self.executor = make_executor(executor_kind, context=context)
        for node in (*nodes, self.node):
            self.executor.add_node(node)
        self.spinner = Spinner(self.executor)

    def _keeper(self, key):
        def keep(message):
            if key == "event":
                message = json.loads(message.data)
            elif key == "record":
                message = (message.layout.dim[1].label, list(message.data))
            else:
                with self.lock:
                    self.frames[key].append(message.header.frame_id)
                message = (list(message.name), list(message.position))
            with self.lock:
                self.received[key].append(message)

        return keep

    def _on_diagnostics(self, message):
        with self.lock:
            self.diagnostics.extend((s.name, s.level, s.message) for s in message.status)

    def count(self, key):
        with self.lock:
            return len(self.received[key])

    def last(self, key):
        with self.lock:
            return self.received[key][-1]

    def last_frame(self, key):
        with self.lock:
            return self.frames[key][-1]

    def events(self, name, run_id):
        with self.lock:
            return [
                e for e in self.received["event"] if e["event"] == name and e["run_id"] == run_id
            ]

    def diagnosed(self, text):
        with self.lock:
            return any(text in message for _, _, message in self.diagnostics)

    def close(self):
        self.spinner.stop()
        for node in (*self.nodes, self.node):
            self.executor.remove_node(node)
            node.destroy_node()


def set_parameter(node, name, value):
    from rclpy.parameter import Parameter

    (result,) = node.set_parameters([Parameter(name, value=value)])
    return result


# --- plant node ----------------------------------------------------------------------------


@pytest.fixture
def plant(isolated_context):
    from inverter_plant.plant_node import PlantNode

    node = PlantNode(context=isolated_context)
    harness = Harness(isolated_context, [node])
    yield node, harness
    harness.close()


def test_a_run_waits_until_the_controllers_endpoints_have_matched_for_a_while(isolated_context):
    """The plant seeing the controller's endpoints does not mean the controller matched its
    own yet: the loop counts as matched only `MATCH_SETTLE` s after both were first seen, and
    anew after they went away."""
    from inverter_plant import plant_node

    node = plant_node.PlantNode(context=isolated_context)
    counts = {"subscribers": 0, "publishers": 0}

    class Endpoint:
        def __init__(self, key):
            self.key = key

        def get_subscription_count(self):
            return counts[self.key]

        get_publisher_count = get_subscription_count

    measurement_pub, control_sub = node._measurement_pub, node._control_sub
    node._measurement_pub, node._control_sub = Endpoint("subscribers"), Endpoint("publishers")
    settle = plant_node.MATCH_SETTLE
    try:
        assert not node._loop_matched(100.0)
        counts["subscribers"] = 1
        assert not node._loop_matched(100.0)  # the control's publisher is missing
        counts["publishers"] = 1
        assert not node._loop_matched(100.0)  # both seen just now
        assert not node._loop_matched(100.0 + 0.9 * settle)
        assert node._loop_matched(100.0 + 1.1 * settle)
        counts["subscribers"] = 0  # the controller went away, and came back
        assert not node._loop_matched(101.0)
        counts["subscribers"] = 1
        assert not node._loop_matched(101.0 + 0.9 * settle)
        assert node._loop_matched(101.0 + 1.1 * settle + 0.9 * settle)
    finally:
        node._measurement_pub, node._control_sub = measurement_pub, control_sub
        node.destroy_node()


def l_filter_timeline(end_sample=20, sample_time=2e-4):
    return Timeline(("i_ref", "v_ac"), sample_time, [SignalStep(0, "i_ref", 5.0)], end_sample)


def start_run(harness, run_id, timeline):
    message = json_message({"timeline": timeline.to_dict(), "run_id": run_id})
    harness.timeline_pub.publish(message)
    assert wait_until(
        lambda: harness.events("started", run_id) or harness.events("tripped", run_id), 10
    )


def send_control(harness, sample, value=1.0, names=("sample", "v_inv"), run_id=""):
    from sensor_msgs.msg import JointState

    message = JointState(name=list(names), position=[float(sample), value])
    message.header.frame_id = run_id
    harness.control_pub.publish(message)


def test_plant_refuses_invalid_parameters_with_the_reason(plant):
    node, _ = plant
    result = set_parameter(node, "plant_parameters.capacitance", -1e-6)
    assert not result.successful
    assert result.reason.startswith("plant_parameters: capacitance must be a positive"), result
    result = set_parameter(node, "plant", "buck")
    assert not result.successful and "plant: must be one of" in result.reason
    result = set_parameter(node, "mode", "fast")
    assert not result.successful and result.reason.startswith("mode:")
    result = set_parameter(node, "controller_timeout", 0.0)
    assert not result.successful and result.reason.startswith("controller_timeout:")
    result = set_parameter(node, "computation_delay_samples", -1)
    assert not result.successful and result.reason.startswith("computation_delay_samples:")
    result = set_parameter(node, "over_current", -5.0)
    assert not result.successful and "over_current" in result.reason
    # A grid-forming-only formulation on the L filter, and an LCL value on the L filter.
    assert set_parameter(node, "plant", "l_filter").successful
    result = set_parameter(node, "formulation", "paper")
    assert not result.successful and result.reason.startswith("formulation:")
    result = set_parameter(node, "plant_parameters.capacitance", 2e-5)
    assert not result.successful and "valid names are" in result.reason
    assert node.get_parameter("plant_parameters.capacitance").value != 2e-5
    assert set_parameter(node, "plant_parameters.inductance", 3e-3).successful
    assert node.settings.parameters.inductance == 3e-3


def test_plant_refuses_controls_of_another_run_or_out_of_order(plant):
    """Refused controls change nothing: counted, reported, and the pending sample waits."""
    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "controller_timeout", 1.0).successful
    start_run(harness, "run-1", l_filter_timeline())
    assert wait_until(lambda: harness.count("measurement") == 1, 5)
    names, values = harness.last("measurement")
    assert names == ["sample", "i_err"] and values[0] == 0.0
    send_control(harness, 0, run_id="run-1")
    assert wait_until(lambda: harness.count("measurement") == 2 and harness.count("state"), 5)
    state_names, row = harness.last("state")
    assert state_names[:2] == ["sample", "time"] and state_names[-1] == "command_v_inv"
    assert row[0] == 0.0 and row[-1] == 1.0
    send_control(harness, 0, run_id="run-1")  # a duplicate: ignored, reported, counted
    assert wait_until(lambda: harness.diagnosed("duplicate or late control for sample 0"), 5)
    send_control(harness, 4, run_id="run-1")  # sample 1 is pending
    assert wait_until(lambda: harness.diagnosed("future control for sample 4"), 5)
    send_control(harness, 1, run_id="run-0")  # the right index, another run's
    assert wait_until(lambda: harness.diagnosed("of run 'run-0' during run 'run-1'"), 5)
    send_control(harness, 1e300, run_id="run-1")  # an index no run reaches
    assert wait_until(lambda: harness.diagnosed("sample index 1e+300 is not an integer"), 5)
    assert harness.count("state") == 1
    send_control(harness, 1, value=2.0, run_id="run-1")  # the pending one: applied
    assert wait_until(lambda: harness.count("state") == 2, 5)
    assert harness.last("state")[1][-1] == 2.0
    assert wait_until(lambda: harness.events("tripped", "run-1"), 5)  # nothing for sample 2
    (event,) = harness.events("tripped", "run-1")
    assert event["run_id"] == "run-1" and event["sample"] == 2 and event["rows"] == 2
    # Sample 2's measurement went out again every quarter of the timeout (RESEND_FRACTION).
    assert re.fullmatch(
        r"no control for sample 2 within 1 s \(its measurement sent ([1-4]) time\(s\); "
        r"controller missing\?\)",
        event["reason"],
    ), event["reason"]
    sent = int(re.search(r"sent (\d)", event["reason"]).group(1))
    resent = event["retransmissions"]["resent_measurements"]
    # On another topic than the event: the last ones may arrive after it.
    assert wait_until(lambda: harness.count("measurement") == 3 + resent, 5)
    with harness.lock:
        measured = [values[0] for _, values in harness.received["measurement"]]
    assert measured.count(2.0) == sent and sorted(set(measured)) == [0.0, 1.0, 2.0], measured
    assert event["retransmissions"]["repeated_controls"] == 0
    assert event["anomalies"] == {
        "duplicate_controls": 1,
        "future_controls": 1,
        "mislabelled_controls": 1,
        "foreign_controls": 1,
    }
    assert max(len(m) for _, _, m in harness.diagnostics) < 400


def test_plant_trips_when_no_control_comes(plant):
    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "controller_timeout", 0.3).successful
    start_run(harness, "run-timeout", l_filter_timeline())
    assert wait_until(lambda: harness.events("tripped", "run-timeout"), 5)
    (event,) = harness.events("tripped", "run-timeout")
    assert re.fullmatch(
        r"no control for sample 0 within 0\.3 s \(its measurement sent \d time\(s\); "
        r"controller missing\?\)",
        event["reason"],
    ), event["reason"]
    # On /diagnostics, another topic than the event's: it may arrive after the event.
    assert wait_until(lambda: harness.diagnosed("no control for sample 0"), 5)


def test_plant_sends_a_measurement_again_when_its_control_is_late(plant):
    """A lost measurement or control costs a quarter of the timeout, not the run: the plant
    sends the pending measurement again, and ignores (counts, not as an anomaly) the second
    answer to a measurement it sent twice."""
    from sensor_msgs.msg import JointState

    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "controller_timeout", 1.0).successful
    codec = NamedArray(["i_err"], frame_id="run-lossy")
    deliveries = collections.Counter()
    inbox: queue.Queue = queue.Queue()

    def receive(data):
        sample = int(codec.decode(data)[0])
        deliveries[sample] += 1
        inbox.put((sample, deliveries[sample]))

    def answer():  # in order, as a controller does; the control for sample k is k volts
        while (item := inbox.get()) is not None:
            sample, delivery = item
            if sample == 0 and delivery == 1:
                continue  # measurement 0 lost
            if sample == 3 and delivery == 1:
                # Control 3 late: it goes out once the plant has sent measurement 3 again,
                # which is then answered too.
                wait_until(lambda: deliveries[3] > 1, 5)
            send_control(harness, sample, float(sample), run_id="run-lossy")

    harness.node.create_subscription(JointState, MEASUREMENT_TOPIC, receive, STREAM_QOS, raw=True)
    worker = threading.Thread(target=answer)
    worker.start()
    try:
        start_run(harness, "run-lossy", l_filter_timeline(end_sample=8))
        assert wait_until(lambda: harness.events("finished", "run-lossy"), 10)
    finally:
        inbox.put(None)
        worker.join(10)
    (event,) = harness.events("finished", "run-lossy")
    assert event["rows"] == 9 and not any(event["anomalies"].values()), event
    resent = event["retransmissions"]
    assert wait_until(lambda: sum(deliveries.values()) == 9 + resent["resent_measurements"], 5)
    assert deliveries[0] >= 2 and deliveries[3] >= 2, deliveries
    assert resent["repeated_controls"] >= 1, resent
    with harness.lock:
        applied = [row[-1] for _, row in harness.received["state"]]
    assert applied == [float(k) for k in range(9)], applied  # each sample's own control, once


def test_plant_gives_a_run_its_start_timeout_to_match_the_controller(plant):
    """The start window is the plant's start_timeout, not its controller_timeout."""
    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert not set_parameter(node, "start_timeout", 0.0).successful
    assert set_parameter(node, "start_timeout", 0.5).successful
    assert set_parameter(node, "controller_timeout", 60.0).successful
    harness.node.destroy_publisher(harness.control_pub)  # no controller's publisher
    started = time.monotonic()
    start_run(harness, "run-alone", l_filter_timeline())
    (event,) = harness.events("tripped", "run-alone")
    assert time.monotonic() - started < 5.0
    assert event["sample"] == 0 and harness.count("measurement") == 0
    assert event["reason"] == (
        "run run-alone could not start within 0.5 s: no publisher of /inverter/control "
        "(controller missing?)"
    )


def test_plant_runs_to_the_end_of_the_timeline_and_no_further(plant):
    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    # No measurement sent again (after a quarter of it) while the test counts them.
    assert set_parameter(node, "controller_timeout", 60.0).successful
    timeline = l_filter_timeline(end_sample=5)
    start_run(harness, "run-end", timeline)
    for k in range(6):
        assert wait_until(lambda k=k: harness.count("measurement") == k + 1, 5)
        # A parameter change during the run is accepted but only applies to the next run.
        if k == 2:
            assert set_parameter(node, "over_current", 1e-3).successful
        send_control(harness, k, value=10.0, run_id="run-end")
    assert wait_until(lambda: harness.events("finished", "run-end"), 5)
    (event,) = harness.events("finished", "run-end")
    assert event["sample"] == 5 and event["rows"] == 6 and not event["reason"]
    send_control(harness, 6)  # nothing is pending any more
    assert wait_until(lambda: harness.diagnosed("no run is in progress"), 5)
    assert harness.count("state") == 6 and harness.count("measurement") == 6
    # The record holds the same six rows, each with its wall time, out before the final event.
    with harness.lock:
        records = list(harness.received["record"])
        states = [row for _, row in harness.received["state"]]
    label = records[0][0]
    assert label.split(",")[-1] == "wall_time" and label.split(",")[:-1] == harness.last("state")[0]
    width = len(label.split(","))
    rows = [values[i : i + width] for _, values in records for i in range(0, len(values), width)]
    assert [row[:-1] for row in rows] == states
    # The same run id again is ignored; a new one uses the new protection limit.
    start_run(harness, "run-end", timeline)
    start_run(harness, "run-next", timeline)
    assert wait_until(lambda: harness.events("started", "run-next"), 5)
    assert len(harness.events("started", "run-end")) == 1
    for k in range(6):
        assert wait_until(lambda k=k: harness.count("measurement") == 7 + k, 5)
        send_control(harness, k, value=10.0, run_id="run-next")
        if wait_until(lambda: harness.events("tripped", "run-next"), 0.5):
            break
    (event,) = harness.events("tripped", "run-next")
    assert event["run_id"] == "run-next" and event["reason"].startswith("over-current")


def test_plant_applies_a_timelines_parameter_step_at_its_sample_or_refuses_it(plant):
    from inverter_plant.parameter_events import ParameterStep

    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    steps = [SignalStep(0, "i_ref", 5.0)]
    # The L filter has no load: refused with the reason, before the run starts.
    refused = Timeline(
        ("i_ref", "v_ac"), 2e-4, steps, 5, [ParameterStep(2, "load_conductance", 0.0)]
    )
    start_run(harness, "run-no-load", refused)
    (event,) = harness.events("tripped", "run-no-load")
    assert "cannot step on the l_filter plant" in event["reason"]
    timeline = Timeline(("i_ref", "v_ac"), 2e-4, steps, 5, [ParameterStep(3, "inductance", 4e-3)])
    assert set_parameter(node, "controller_timeout", 60.0).successful  # no measurement resent
    start_run(harness, "run-step", timeline)
    for k in range(6):
        assert wait_until(lambda k=k: harness.count("measurement") == k + 1, 5)
        send_control(harness, k, value=10.0, run_id="run-step")
    assert wait_until(lambda: harness.events("finished", "run-step"), 5)
    (applied,) = harness.events("parameter_step", "run-step")
    assert applied["sample"] == 3 and applied["parameters"] == {"inductance": 4e-3}
    # i_err = 5 - i: the current's slope is 10 V / L, so it halves with L doubled at sample 3.
    with harness.lock:
        errors = [values[1] for _, values in harness.received["measurement"]]
    slopes = np.diff(-np.array(errors))
    assert slopes[1] > 1.9 * slopes[3] > 0  # a one-sample delay: sample 1 has 10 V on L


def test_free_running_plant_applies_each_answer_one_period_later(plant):
    """Measurement k goes out at k Ts / rtf; the control received within that period is the
    one applied to sample k (not the answer to an earlier sample)."""
    from sensor_msgs.msg import JointState

    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "mode", "free_running").successful
    # 2e-4 s samples at 0.5 % of real time: a sample every 40 ms of wall time.
    assert set_parameter(node, "real_time_factor", 0.005).successful
    codec = NamedArray(["i_err"])

    def answer(data):  # the control for sample k is k volts: the row shows which one was used
        sample = codec.decode(data)[0]
        send_control(harness, int(sample), value=float(sample), run_id="run-free")

    harness.node.create_subscription(JointState, MEASUREMENT_TOPIC, answer, STREAM_QOS, raw=True)
    start_run(harness, "run-free", l_filter_timeline(end_sample=15))
    assert wait_until(lambda: harness.events("finished", "run-free"), 10)
    with harness.lock:
        rows = [row for _, row in harness.received["state"]]
    assert [row[0] for row in rows] == [float(k) for k in range(16)]
    applied = [row[-1] for row in rows]  # command_v_inv of each sample
    assert applied == [float(k) for k in range(16)], applied


@pytest.mark.parametrize("policy", ["wait", "hold"])
def test_free_running_deadline_policies(plant, policy):
    """A control that misses its deadline is counted; ``wait`` applies it when it comes (the
    lock-step result), ``hold`` applies the last control received instead."""
    from sensor_msgs.msg import JointState

    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "mode", "free_running").successful
    assert set_parameter(node, "deadline_policy", policy).successful
    assert not set_parameter(node, "deadline_policy", "skip").successful
    # 2e-4 s samples at 0.5 % of real time: a sample every 40 ms of wall time.
    assert set_parameter(node, "real_time_factor", 0.005).successful
    codec = NamedArray(["i_err"], frame_id="run-late")
    timers = []

    def answer(data):  # the control for sample k is k volts; sample 3's comes 100 ms late
        sample = int(codec.decode(data)[0])
        reply = functools.partial(send_control, harness, sample, float(sample), run_id="run-late")
        if sample == 3:
            timers.append(threading.Timer(0.1, reply))
            timers[-1].start()
        else:
            reply()

    harness.node.create_subscription(JointState, MEASUREMENT_TOPIC, answer, STREAM_QOS, raw=True)
    start_run(harness, "run-late", l_filter_timeline(end_sample=8))
    assert wait_until(lambda: harness.events("finished", "run-late"), 10)
    for timer in timers:
        timer.join(5)
    with harness.lock:
        applied = [row[-1] for _, row in harness.received["state"]]
    (event,) = harness.events("finished", "run-late")
    deadlines = event["deadlines"]
    assert deadlines["policy"] == policy and deadlines["missed"] >= 1, deadlines
    assert deadlines["worst_lateness_s"] > 0.04, deadlines  # 100 ms after, 40 ms allowed
    if policy == "wait":
        assert applied == [float(k) for k in range(9)], applied
    else:  # sample 3 got an earlier sample's control; none got a later one's
        assert applied[3] < 3.0 and all(u <= k for k, u in enumerate(applied)), applied
    assert event["anomalies"]["duplicate_controls"] == 0, event["anomalies"]


def test_free_running_plant_waiting_for_a_lost_control_sends_the_measurement_again(plant):
    """``wait`` waits for the pending sample's control as lock-step does, so a lost message
    is sent again there too; ``hold`` never waits (the held control is applied)."""
    from sensor_msgs.msg import JointState

    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    assert set_parameter(node, "mode", "free_running").successful
    assert set_parameter(node, "real_time_factor", 0.005).successful  # 40 ms a sample
    assert set_parameter(node, "controller_timeout", 0.6).successful  # resent after 0.15 s
    codec = NamedArray(["i_err"], frame_id="run-free-lossy")
    deliveries = collections.Counter()

    def answer(data):  # measurement 2 lost once; the control for sample k is k volts
        sample = int(codec.decode(data)[0])
        deliveries[sample] += 1
        if sample != 2 or deliveries[sample] > 1:
            send_control(harness, sample, float(sample), run_id="run-free-lossy")

    harness.node.create_subscription(JointState, MEASUREMENT_TOPIC, answer, STREAM_QOS, raw=True)
    start_run(harness, "run-free-lossy", l_filter_timeline(end_sample=5))
    assert wait_until(lambda: harness.events("finished", "run-free-lossy"), 10)
    (event,) = harness.events("finished", "run-free-lossy")
    assert not any(event["anomalies"].values()), event
    assert event["retransmissions"]["resent_measurements"] >= 1, event
    assert deliveries[2] >= 2, deliveries
    with harness.lock:
        applied = [row[-1] for _, row in harness.received["state"]]
    assert applied == [float(k) for k in range(6)], applied  # the lock-step result


def test_plant_refuses_a_timeline_that_does_not_fit(plant):
    node, harness = plant
    assert set_parameter(node, "plant", "l_filter").successful
    start_run(harness, "run-rate", l_filter_timeline(sample_time=1e-4))
    (event,) = harness.events("tripped", "run-rate")
    assert "differs from the plant's 0.0002 s" in event["reason"]
    wrong = Timeline(("v_ref", "i_d"), 2e-4, [], end_sample=3)
    start_run(harness, "run-signals", wrong)
    (event,) = harness.events("tripped", "run-signals")
    assert "are not the plant's exogenous inputs" in event["reason"]


# --- controller node -----------------------------------------------------------------------


def controller_harness(context, executor_kind):
    from rclpy.parameter import Parameter

    from hinf_controller.controller_node import ControllerNode

    node = ControllerNode(
        context=context, parameter_overrides=[Parameter("synthesize_on_start", value=False)]
    )
    return node, Harness(context, [node], executor_kind)


def trigger(harness, timeout=90.0):
    from std_srvs.srv import Trigger

    client = harness.node.create_client(Trigger, SYNTHESIZE_SERVICE)
    response = call(client, Trigger.Request(), timeout)
    harness.node.destroy_client(client)
    return response.success, json.loads(response.message)


def test_the_nodes_read_the_sample_topics_best_effort_and_write_them_reliable(isolated_context):
    # The writers' RELIABLE lets any reader match (the harness's readers here are RELIABLE
    # and receive); the nodes' own readers are BEST_EFFORT (ros_names.STREAM_READER_QOS).
    from rclpy.qos import ReliabilityPolicy

    from inverter_plant.plant_node import PlantNode

    controller, harness = controller_harness(isolated_context, "events")
    plant = PlantNode(context=isolated_context)
    harness.executor.add_node(plant)
    try:
        ours = {"inverter_plant", "hinf_controller"}
        for topic, writer, reader in (
            (MEASUREMENT_TOPIC, "inverter_plant", "hinf_controller"),
            (CONTROL_TOPIC, "hinf_controller", "inverter_plant"),
        ):
            writers = {
                info.node_name: info.qos_profile.reliability
                for info in harness.node.get_publishers_info_by_topic(topic)
                if info.node_name in ours
            }
            readers = {
                info.node_name: info.qos_profile.reliability
                for info in harness.node.get_subscriptions_info_by_topic(topic)
                if info.node_name in ours
            }
            assert writers == {writer: ReliabilityPolicy.RELIABLE}, topic
            assert readers == {reader: ReliabilityPolicy.BEST_EFFORT}, topic
    finally:
        harness.executor.remove_node(plant)
        plant.destroy_node()
        harness.close()


def test_controller_refuses_invalid_parameters_with_the_reason(isolated_context):
    node, harness = controller_harness(isolated_context, "events")
    try:
        result = set_parameter(node, "sensitivity_weight", "1/(s+")
        assert not result.successful and result.reason.startswith("sensitivity_weight:")
        result = set_parameter(node, "law", "pi")
        assert not result.successful
        assert result.reason == "law: the inverse-based PI is designed for the l_filter plant only"
        result = set_parameter(node, "synthesis_timeout", -1.0)
        assert not result.successful and result.reason.startswith("synthesis_timeout:")
        result = set_parameter(node, "plant_parameters.inductance", 1e-3)  # an L-filter field
        assert not result.successful and result.reason.startswith("plant_parameters:")
        assert node.config.sensitivity_weight.startswith("50/(s/1e3+1)")
    finally:
        harness.close()


@pytest.mark.parametrize("executor_kind", ["events", "single"])
def test_synthesis_service_and_a_failed_design(isolated_context, executor_kind):
    node, harness = controller_harness(isolated_context, executor_kind)
    try:
        success, summary = trigger(harness)
        assert success, summary
        assert summary["gamma"] > 1 and summary["discrete_stable"] is True
        assert summary["swapped_at_sample"] is None  # no run yet: a plain start
        active = node._active
        # Accepted as a setting, refused by the synthesis (D21 rank).
        assert set_parameter(node, "noise_weight", 0.0).successful
        success, answer = trigger(harness)
        assert not success and "D21 is not of full row rank" in answer["error"]
        assert node._active is active, "the old controller must stay in place"
        assert wait_until(lambda: harness.diagnosed("synthesis failed (service)"), 5)
    finally:
        harness.close()


def test_controller_serves_measurements_and_reports_anomalies(isolated_context):
    from sensor_msgs.msg import JointState

    node, harness = controller_harness(isolated_context, "events")
    try:
        names = ["sample", "v_err", "i", "i_inv"]

        def measure(sample, values, message_names=names, run_id="run-a"):
            message = JointState(name=list(message_names), position=[float(sample), *values])
            message.header.frame_id = run_id
            harness.measurement_pub.publish(message)

        def event(name, run_id):
            harness.event_pub.publish(json_message({"event": name, "run_id": run_id}))

        measure(0, [1.0, 0.0, 0.0])
        assert wait_until(lambda: harness.diagnosed("no controller has been designed"), 5)
        assert harness.count("control") == 0
        assert trigger(harness)[0]
        reference = node._active.design.discrete_controller()

        measure(0, [1.0, 0.0, 0.0])
        assert wait_until(lambda: harness.count("control") == 1, 5)
        control_names, control = harness.last("control")
        assert control_names == ["sample", "v_inv"] and control[0] == 0.0
        assert control[1] == reference.step([1.0, 0.0, 0.0])[0]
        assert harness.last_frame("control") == "run-a"  # the control carries the run id

        # Refused, each without changing any state: the next real sample is served as if
        # they had never come.
        measure(1, [math.nan, 0.0, 0.0])  # not finite
        assert wait_until(lambda: harness.diagnosed("refused measurement 1: not finite"), 5)
        measure(1001, [math.nan, 0.0, 0.0])  # not finite, and far in the future
        measure(1000, [0.5, 0.1, 0.2])  # in the future
        assert wait_until(lambda: harness.diagnosed("future measurement 1000 (expected 1"), 5)
        measure(0, [9.0, 9.0, 9.0])  # a reset in the middle of the run
        assert wait_until(lambda: harness.diagnosed("duplicate or late measurement 0"), 5)
        measure(0, [9.0, 9.0, 9.0], run_id="")  # another run's start, not announced
        assert wait_until(lambda: harness.diagnosed("the plant has not announced"), 5)
        measure(1, [9.0, 9.0, 9.0], run_id="run-b")  # another run's sample
        assert wait_until(lambda: harness.diagnosed("refused measurement 1 of run 'run-b'"), 5)
        measure(1e300, [0.5, 0.1, 0.2])  # an index no run reaches: a short reason
        assert wait_until(lambda: harness.diagnosed("sample index 1e+300 is not an integer"), 5)
        measure(1, [0.5, 0.1], ["sample", "v_err", "i"])
        assert wait_until(lambda: harness.diagnosed("refused measurement ['sample'"), 5)
        assert harness.count("control") == 1
        measure(1, [0.5, 0.1, 0.2])
        assert wait_until(lambda: harness.count("control") == 2, 5)
        answer = [1.0, reference.step([0.5, 0.1, 0.2])[0]]
        assert harness.last("control")[1] == answer
        # The plant sends a measurement again when its control is late: the same control
        # again, the controller not advanced (measurement 2 gets what it gets without it).
        measure(1, [0.5, 0.1, 0.2])
        assert wait_until(lambda: harness.count("control") == 3, 5)
        assert harness.last("control")[1] == answer and node.repeated_answers == 1
        measure(1, [0.5, 0.1, 0.3])  # the same index, another value: refused
        assert wait_until(lambda: harness.diagnosed("duplicate or late measurement 1"), 5)
        measure(2, [0.2, 0.0, 0.0])
        assert wait_until(lambda: harness.count("control") == 4, 5)
        assert harness.last("control")[1] == [2.0, reference.step([0.2, 0.0, 0.0])[0]]
        assert node.anomalies == {
            "refused_measurements": 2,
            "mislabelled_measurements": 2,
            "foreign_measurements": 2,
            "out_of_order_measurements": 3,
            "measurements_without_controller": 0,  # counted before the run started
        }
        assert max(len(m) for _, _, m in harness.diagnostics) < 400
        # The plant's final event: the run's counters are published.
        event("finished", "run-a")
        assert wait_until(lambda: harness.diagnosed("run run-a ended: 3 measurement(s)"), 5)
        # A new run starts from rest, with its own counts.
        measure(0, [1.0, 0.0, 0.0], run_id="run-c")
        assert wait_until(lambda: harness.count("control") == 5, 5)
        assert harness.last("control")[1] == [0.0, control[1]]
        assert harness.last_frame("control") == "run-c"
        assert not any(node.anomalies.values()) and node.repeated_answers == 0
        # A run announced by the plant before its measurement 0 arrives... and after.
        measure(0, [1.0, 0.0, 0.0], run_id="run-d")
        assert wait_until(lambda: harness.diagnosed("refused measurement 0 of run 'run-d'"), 5)
        assert harness.count("control") == 5
        event("started", "run-d")  # the kept measurement 0 is served now
        assert wait_until(lambda: harness.count("control") == 6, 5)
        assert harness.last("control")[1] == [0.0, control[1]]
        assert harness.last_frame("control") == "run-d"
    finally:
        harness.close()


# --- scenario node -------------------------------------------------------------------------


def test_scenario_repeats_a_parameter_request_whose_reply_was_lost(isolated_context):
    """Right after discovery a service reply can be lost; the scenario asks again."""
    from rcl_interfaces.msg import SetParametersResult
    from rcl_interfaces.srv import SetParametersAtomically
    from rclpy.node import Node
    from rclpy.service import Service

    from scenario_runner.scenario_node import ScenarioNode

    scenario = ScenarioNode(context=isolated_context)
    fake = Node("inverter_plant", context=isolated_context, start_parameter_services=False)
    received = []

    def answer(request, response):
        received.append([p.name for p in request.parameters])
        response.result = SetParametersResult(successful=True)
        return response

    service = fake.create_service(
        SetParametersAtomically, "/inverter_plant/set_parameters_atomically", answer
    )

    def send_response(response, header):  # the first reply is lost
        if len(received) > 1:
            Service.send_response(service, response, header)

    service.send_response = send_response
    harness = Harness(isolated_context, [scenario, fake])
    try:
        started = time.monotonic()
        requests = {"inverter_plant": {"over_current": 50.0}}
        assert scenario._set_parameters(requests, 20.0) is None
        # Asked again (after 0.25 s, then 0.5 s, ...): on a loaded machine a reply slower than
        # that gets one more (harmless) request.
        assert len(received) >= 2 and all(r == ["over_current"] for r in received), received
        assert time.monotonic() - started < 10.0
    finally:
        harness.close()


def test_spin_until_returns_when_its_wake_future_completes(isolated_context):
    """A future completed by another thread ends the spin at once, not at the end of its
    step (the scenario's run thread ends its process's spin so)."""
    from rclpy.task import Future

    from inverter_plant.node_runtime import spin_until

    executor = make_executor("events", context=isolated_context)
    finished = Future()
    timer = threading.Timer(0.2, finished.set_result, (None,))
    timer.start()
    try:
        started = time.monotonic()
        assert spin_until(executor, finished.done, 60.0, step=30.0, wake=finished)
        assert time.monotonic() - started < 15.0  # the step is 30 s
    finally:
        timer.cancel()
        executor.shutdown()
