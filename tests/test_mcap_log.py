"""MCAP recordings: ROS 2 schemas, and the samples read back unchanged."""

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from scenario_runner.mcap_log import McapLog, message_definition


def test_definitions_carry_their_dependencies_once():
    text = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    assert text.count("MSG: diagnostic_msgs/DiagnosticStatus") == 1
    assert text.count("MSG: diagnostic_msgs/KeyValue") == 1
    assert text.count("MSG: std_msgs/Header") == 1
    assert text.count("MSG: builtin_interfaces/Time") == 1


def test_joint_state_samples_read_back_bit_for_bit(tmp_path):
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(3)
    values = rng.normal(size=(50, 4)) * 1e3
    log = McapLog(path)
    for k, row in enumerate(values):
        message = JointState(name=["sample", "v_err", "i", "i_inv"])
        message.header.stamp.nanosec = 50_000 * k
        message.position = np.concatenate([[k], row[1:]])
        log.write(
            "/inverter/measurement",
            "sensor_msgs/msg/JointState",
            serialize_message(message),
            50_000 * k,
        )
    status = DiagnosticStatus(
        name="plant", message="tripped", values=[KeyValue(key="k", value="1")]
    )
    log.write(
        "/diagnostics",
        "diagnostic_msgs/msg/DiagnosticArray",
        serialize_message(DiagnosticArray(status=[status])),
        0,
    )
    log.write("/clock", "rosgraph_msgs/msg/Clock", serialize_message(Clock()), 0)
    log.close()

    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    joint = [m for _, channel, _, m in decoded if channel.topic == "/inverter/measurement"]
    assert len(joint) == 50
    read = np.array([m.position for m in joint])
    assert np.array_equal(read[:, 1:], values[:, 1:])
    assert np.array_equal(read[:, 0], np.arange(50))
    assert list(joint[0].name) == ["sample", "v_err", "i", "i_inv"]
    diagnostics = [m for _, c, _, m in decoded if c.topic == "/diagnostics"]
    assert diagnostics[0].status[0].message == "tripped"
    schemas = {schema.name: schema.encoding for schema, _, _, _ in decoded}
    assert schemas["sensor_msgs/msg/JointState"] == "ros2msg"


def test_the_sample_rate_streams_are_the_messages_the_nodes_encode_one_at_a_time():
    """`sample_rate_messages` encodes each stream at once; every message is the bytes the
    plant's codec gives for that sample alone, rows that never arrived are left out, and
    the order is sample by sample, measurement, control, state."""
    from inverter_plant.cdr_codec import NamedArray
    from scenario_runner.experiment import load_experiment
    from scenario_runner.scenario_node import (
        CONTROL_TOPIC,
        MEASUREMENT_TOPIC,
        STATE_TOPIC,
        _Recorder,
        sample_rate_messages,
        stream_layout,
    )

    experiment = load_experiment("grid_forming_case_iv")
    layout = stream_layout(experiment, "run-1")
    recorder = _Recorder(layout.record_names, 40)
    rng = np.random.default_rng(3)
    recorder.data = rng.normal(size=(41, len(layout.record_names))) * 1e3
    recorder.data[:, 0] = np.arange(41)
    recorder.wall_time = 1.7e9 + np.arange(41) * 3.3e-4 + rng.uniform(0, 1e-5, 41)
    recorder.wall_time[[5, 17]] = np.nan  # never arrived
    recorder.rows = 39  # the last two not placed
    expected = []
    codecs = {
        MEASUREMENT_TOPIC: NamedArray(layout.measurements, frame_id="run-1"),
        CONTROL_TOPIC: NamedArray(layout.control_inputs, frame_id="run-1"),
        STATE_TOPIC: NamedArray(layout.record_names, include_sample=False, frame_id="run-1"),
    }
    columns = list(layout.measurement_columns)
    n_control = len(layout.control_inputs)
    ts = layout.sample_time
    for row, wall in zip(recorder.data[:39], recorder.wall_time, strict=False):
        if not np.isfinite(wall):
            continue
        k, wall_ns = int(row[0]), int(wall * 1e9)
        expected += [
            (MEASUREMENT_TOPIC, codecs[MEASUREMENT_TOPIC].encode(k, row[columns], k, ts), wall_ns),
            (CONTROL_TOPIC, codecs[CONTROL_TOPIC].encode(k, row[-n_control:], k, ts), wall_ns),
            (STATE_TOPIC, codecs[STATE_TOPIC].encode_row(row, k, ts), wall_ns),
        ]
    got = [(topic, data, stamp) for topic, _, data, stamp in sample_rate_messages(recorder, layout)]
    assert len(got) == 3 * 37
    assert got == expected
