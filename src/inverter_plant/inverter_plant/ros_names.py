"""Names and QoS of the ROS 2 interface: nodes, topics, the service, record-block constants.

What each topic carries, and in which order, is in ``docs/protocol.md``.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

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

#: Measurement, control and state publishers: one message in flight per sample in lock-step.
#: RELIABLE, so that any subscriber matches (a reliable one too: ``ros2 topic echo``, a
#: user's node with rclpy's defaults).
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: The nodes' own subscriptions to the measurement and the control: BEST_EFFORT. A reliable
#: writer keeps no acknowledgement state for a best-effort reader (no heartbeats, no NACK
#: suppression per message on Fast DDS's event thread): a serialized ping-pong of two
#: processes on one CPU ran 36 % more round trips per second with these readers
#: (``benchmarks/bench_lockstep.py``). What a loss would cost is repaired by the protocol: a
#: plant that waits for a control sends its measurement again (docs/protocol.md, "A lost
#: message"), and the controller answers a repeat with the control it sent.
STREAM_READER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.BEST_EFFORT,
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
