"""Lock-step throughput of the ROS 2 stack, in samples per second (not a test).

Measures, in one run of this script and on one ROS domain of its own, repeated and
interleaved (this machine's speed drifts by tens of percent within minutes, so each figure
of the stack is compared with the floors measured next to it):

1. the in-process simulation (``closed_loop.simulate``), the ceiling;
2. the three nodes as separate processes (``run_experiment``: the plant and the controller on
   one CPU; and ``--no-pin``: placed by the scheduler), and composed in one process
   (``run_experiment --composed``), with rclpy's EventsExecutor (and, with
   ``--all-executors``, the SingleThreadedExecutor); ``observed``: composed while a process
   subscribes to ``/inverter/measurement`` and ``/inverter/control`` (which composed mode
   then publishes, every sample), and counts what it receives;
3. bare rclpy ping-pongs of a 4-value JointState, EventsExecutor: between two processes (on
   one CPU at SCHED_BATCH, as the stack's plant and controller, and placed by the scheduler)
   and between two nodes in one process, each with message objects (``publish(msg)``, callbacks get
   messages) and serialized (``publish(bytes)``, ``raw=True``, as the stack does). The
   readers are best-effort, as the stack's: a ping left without an answer for
   :data:`RESEND_AFTER` s is sent again (as the stack's plant sends a measurement again),
   and the line says how many were.

The stack's figure is the scenario's ``samples_per_second``: rows per wall second between the
first and the last row of the run (the plant's clock). Usage::

    .venv/bin/python benchmarks/bench_lockstep.py [--experiment NAME] [--end-time S] [--repeat N]
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scenario_runner.report_cache import CACHE_ENV
from scenario_runner.run_experiment import claim_domain_id, cpu_placement, place_process

REPO = Path(__file__).resolve().parents[1]
#: Seconds without an answer after which the ping-pong sends its ping again.
RESEND_AFTER = 0.1


def _pingpong(role: str, rounds: int, serialized: bool) -> None:
    """One side of the ping-pong, or both (``role == "both"``) in this child process."""
    import array

    import numpy as np
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from inverter_plant.cdr_codec import NamedArray
    from inverter_plant.node_runtime import init_ros, make_executor, spin_until
    from inverter_plant.ros_names import STREAM_QOS, STREAM_READER_QOS

    stop = init_ros()
    nodes = []
    done = {"flag": False}
    codec = NamedArray(["a", "b", "c"])
    values = np.array([1.0, 2.0, 3.0])
    if role in ("ping", "both"):
        node = Node("bench_ping")
        nodes.append(node)
        publisher = node.create_publisher(JointState, "/bench/ping", STREAM_QOS)
        message = JointState(name=["sample", "a", "b", "c"])
        # The readers are best-effort, as the stack's: a lost ping or pong is sent again after
        # RESEND_AFTER s without progress (the stack's plant does the same), and counted.
        state = {"t0": 0.0, "sent": -1, "answered": -1, "seen": -1, "resent": 0}

        def send(k: int) -> None:
            state["sent"] = k
            if serialized:
                publisher.publish(codec.encode(k, values, k, 5e-5))
            else:
                message.position = array.array("d", [float(k), 1.0, 2.0, 3.0])
                publisher.publish(message)

        def on_pong(reply) -> None:
            answered = int((codec.decode(reply) if serialized else reply.position)[0])
            if answered != state["sent"] or done["flag"]:
                return  # the echo of a ping sent again: its round trip is already counted
            state["answered"] = answered
            k = answered + 1
            if k == 1:
                state["t0"] = time.perf_counter()
            if k > rounds:
                elapsed = time.perf_counter() - state["t0"]
                figures = {"round_trips_per_second": rounds / elapsed, "resent": state["resent"]}
                print(json.dumps(figures), flush=True)
                done["flag"] = True
                return
            send(k)

        node.create_subscription(
            JointState, "/bench/pong", on_pong, STREAM_READER_QOS, raw=serialized
        )

        def tick() -> None:
            if state["sent"] < 0:
                if publisher.get_subscription_count() and node.count_publishers("/bench/pong"):
                    send(0)
            elif state["answered"] < state["sent"] and state["seen"] == state["sent"]:
                state["resent"] += 1
                send(state["sent"])
            state["seen"] = state["sent"]

        node.create_timer(RESEND_AFTER, tick)
    if role in ("pong", "both"):
        node = Node("bench_pong")
        nodes.append(node)
        echo = node.create_publisher(JointState, "/bench/pong", STREAM_QOS)
        node.create_subscription(
            JointState, "/bench/ping", echo.publish, STREAM_READER_QOS, raw=serialized
        )
    executor = make_executor("events")
    for node in nodes:
        executor.add_node(node)
    spin_until(executor, lambda: done["flag"] or stop.is_set(), 120.0)
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown()


def _observe() -> None:
    """A subscriber of the two sample topics until SIGINT; prints how many of each came."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from inverter_plant.node_runtime import init_ros, make_executor, spin_until
    from inverter_plant.ros_names import CONTROL_TOPIC, MEASUREMENT_TOPIC, STREAM_QOS

    stop = init_ros()
    node = Node("bench_observer")
    counts = {MEASUREMENT_TOPIC: 0, CONTROL_TOPIC: 0}

    def counter(topic):
        def count(data: bytes) -> None:
            counts[topic] += 1

        return count

    for topic in counts:
        node.create_subscription(JointState, topic, counter(topic), STREAM_QOS, raw=True)
    executor = make_executor("events")
    executor.add_node(node)
    spin_until(executor, stop.is_set, 1800.0)
    print(json.dumps(counts), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def bench_pingpong(
    env: dict, rounds: int, serialized: bool, composed: bool, pin: bool
) -> tuple[float, int]:
    """``(round trips per second, pings sent again)`` of one ping-pong."""
    command = [sys.executable, __file__, "--rounds", str(rounds), "--pingpong-role"]
    if serialized:
        command = [*command[:-1], "--serialized", command[-1]]
    # Pinned: both processes on the CPU run_experiment gives the plant and the controller,
    # at their scheduling policy.
    placement = cpu_placement(pin)
    cpus = placement["inverter_plant"] if placement else None
    preexec = None if cpus is None else functools.partial(place_process, cpus, batch=True)
    pong = None
    if not composed:
        pong = subprocess.Popen([*command, "pong"], env=env, preexec_fn=preexec)
    try:
        ping = subprocess.run(
            [*command, "both" if composed else "ping"],
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
            preexec_fn=preexec,
        )
    finally:
        if pong is not None:
            pong.send_signal(2)
            try:
                pong.wait(10)
            except subprocess.TimeoutExpired:
                pong.kill()
                pong.wait(5)
    for line in ping.stdout.splitlines():
        if line.startswith("{"):
            figures = json.loads(line)
            return figures["round_trips_per_second"], figures["resent"]
    raise RuntimeError(f"ping-pong failed: {ping.stdout}\n{ping.stderr}")


def bench_stack(
    env: dict, experiment: Path, options: list[str], label: str, observed: bool = False
) -> dict:
    report_dir = Path(tempfile.mkdtemp(prefix=f"bench-{label}-"))
    command = [sys.executable, "-m", "scenario_runner.run_experiment", str(experiment)]
    command += ["--report-dir", str(report_dir), "--params-dir", str(REPO / "ros2_ws/params")]
    command += options
    observer = None
    if observed:
        observer = subprocess.Popen(
            [sys.executable, __file__, "--observer-role"],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
    started = time.monotonic()
    try:
        result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    finally:
        received = None
        if observer is not None:
            observer.send_signal(2)
            try:
                received = json.loads(observer.communicate(timeout=30)[0].strip().splitlines()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                observer.kill()
                observer.wait(5)
    wall = time.monotonic() - started
    metrics_path = report_dir / "metrics.json"
    if result.returncode != 0 or not metrics_path.is_file():
        raise RuntimeError(f"{label} failed ({result.returncode}):\n{result.stderr[-2000:]}")
    metrics = json.loads(metrics_path.read_text())
    wall_time = metrics["wall_time"]
    return {
        "samples": metrics["samples_recorded"],
        "samples_per_second": wall_time["samples_per_second"],
        "median_period_rate": wall_time.get("samples_per_second_median_period", math.nan),
        "cpu_per_sample": wall_time.get("cpu_per_sample", math.nan),
        "run_s": wall_time["run"],
        "command_s": wall,
        "observed": received,
    }


def bench_in_process(experiment: Path) -> float:
    from hinf_controller.design import design_controller_guarded
    from scenario_runner.closed_loop import simulate
    from scenario_runner.experiment import load_experiment

    loaded = load_experiment(experiment)
    design = design_controller_guarded(loaded.controller)
    started = time.perf_counter()
    recording = simulate(loaded, design)
    return len(recording.data) / (time.perf_counter() - started)


def _summary(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:8.0f}"
    return f"{statistics.median(values):8.0f} (min {min(values):.0f}, max {max(values):.0f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="grid_forming_case_iv")
    parser.add_argument(
        "--end-time", type=float, default=1.0, help="simulated seconds (default 1.0)"
    )
    parser.add_argument("--repeat", type=int, default=3, help="interleaved repetitions")
    parser.add_argument("--rounds", type=int, default=20000, help="ping-pong round trips")
    parser.add_argument("--all-executors", action="store_true", help="also SingleThreaded")
    parser.add_argument(
        "--stacks",
        default="ring,placed,composed",
        help="which stacks, with their floors: ring (plant and controller on one CPU), placed "
        "(--no-pin), composed, observed (composed with a subscriber of the sample topics in "
        "another process; default: ring,placed,composed)",
    )
    parser.add_argument("--pingpong-role", choices=("ping", "pong", "both"), help=argparse.SUPPRESS)
    parser.add_argument("--observer-role", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--serialized", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pingpong_role:
        _pingpong(args.pingpong_role, args.rounds, args.serialized)
        return 0
    if args.observer_role:
        _observe()
        return 0

    import yaml

    from scenario_runner.experiment import load_experiment

    source = copy.deepcopy(load_experiment(args.experiment).source)
    source["timeline"]["end_time"] = args.end_time
    source["timeline"]["events"] = [
        e for e in source["timeline"]["events"] if e["time"] <= args.end_time
    ]
    folder = Path(tempfile.mkdtemp(prefix="bench-experiment-"))
    experiment = folder / f"{args.experiment}.yaml"
    experiment.write_text(yaml.safe_dump(source, sort_keys=False))

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(claim_domain_id())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    # Every stack run computes its report's robustness analysis (no cache), as a first run
    # does: the composed run shares its CPUs with that child and the report's.
    env[CACHE_ENV] = "none"
    print(f"experiment {args.experiment}, {args.end_time:g} s simulated, domain "
          f"{env['ROS_DOMAIN_ID']}, {os.cpu_count()} CPUs, {args.repeat} repetitions, "
          f"load {os.getloadavg()[0]:.1f}")  # fmt: skip
    pinned = cpu_placement() is not None
    stacks = [  # label, run_experiment options, executor
        ("3 processes, ring on one CPU", [], "events"),
        ("3 processes, scheduler-placed", ["--no-pin"], "events"),
        ("composed", ["--composed"], "events"),
        ("composed, observed", ["--composed"], "events"),
    ]
    if args.all_executors:
        stacks += [
            ("3 processes, one CPU, single", [], "single"),
            ("composed, single", ["--composed"], "single"),
        ]
    floors = [  # label, serialized, composed, pinned
        ("ping-pong 2 processes one CPU, msg", False, False, True),
        ("ping-pong 2 processes one CPU, raw", True, False, True),
        ("ping-pong 2 processes placed, msg", False, False, False),
        ("ping-pong 2 processes placed, raw", True, False, False),
        ("ping-pong 1 process, msg", False, True, False),
        ("ping-pong 1 process, raw", True, True, False),
    ]
    if not pinned:  # one CPU: nothing to pin
        stacks = [s for s in stacks if "one CPU" not in s[0]]
        floors = [f for f in floors if not f[3]]
    chosen = set(args.stacks.split(","))
    kinds = {
        "ring": ("one CPU",),
        "placed": ("placed",),
        "composed": ("composed", "1 process"),
        "observed": ("observed", "1 process"),
    }
    unknown = chosen - set(kinds)
    if unknown:
        parser.error(f"--stacks: unknown {sorted(unknown)}; choose from {sorted(kinds)}")
    words = [word for kind in chosen for word in kinds[kind]]
    stacks = [s for s in stacks if any(word in s[0] for word in words)]
    if "observed" not in chosen:
        stacks = [s for s in stacks if "observed" not in s[0]]
    floors = [f for f in floors if any(word in f[0] for word in words)]
    results: dict[str, list[float]] = {}
    cpu_us: dict[str, list[float]] = {}
    loads: list[float] = []
    for repetition in range(args.repeat):
        print(f"repetition {repetition + 1}:")
        rate = bench_in_process(experiment)
        results.setdefault("in-process simulate", []).append(rate)
        print(f"  {'in-process simulate':38s} {rate:10.0f} samples/s")
        for label, serialized, composed, pin in floors:
            rate, resent = bench_pingpong(env, args.rounds, serialized, composed, pin)
            results.setdefault(label, []).append(rate)
            again = f" ({resent} pings lost and sent again)" if resent else ""
            print(f"  {label:38s} {rate:10.0f} round trips/s{again}")
        for label, options, executor in stacks:
            run_env = {**env, "INVERTER_EXECUTOR": executor}
            observed = "observed" in label
            figures = bench_stack(
                run_env, experiment, options, label.replace(" ", "_").replace(",", ""), observed
            )
            results.setdefault(label, []).append(figures["samples_per_second"])
            results.setdefault(f"{label}, at the median period", []).append(
                figures["median_period_rate"]
            )
            cpu_us.setdefault(label, []).append(1e6 * figures["cpu_per_sample"])
            print(
                f"  {label:38s} {figures['samples_per_second']:10.0f} samples/s "
                f"({figures['median_period_rate']:.0f} at the median sample period; the "
                f"plant's thread {1e6 * figures['cpu_per_sample']:.1f} us CPU a sample), load "
                f"{os.getloadavg()[0]:.1f} "
                f"({figures['samples']} samples, run {figures['run_s']:.2f} s, whole command "
                f"{figures['command_s']:.1f} s)"
            )
            if observed:
                print(f"    the observer received {figures['observed']} messages")
        loads.append(os.getloadavg()[0])
    print("summary (per second; median, min, max, then each repetition):")
    for label, values in results.items():
        each = ", ".join(f"{v:.0f}" for v in values)
        print(f"  {label:52s} {_summary(values)}  [{each}]")
    for label, values in cpu_us.items():
        each = ", ".join(f"{v:.1f}" for v in values)
        print(f"  {label + ', plant thread us CPU a sample':52s} [{each}]")
    shown = ", ".join(f"{v:.1f}" for v in loads)
    print(f"  load average (1 min) at each repetition's end: {shown}")
    if "composed" in results:
        low = min(results["composed"])
        print(
            f"  composed: {low:.0f} samples/s in its slowest repetition (goal: at least 20 000 "
            f"in every one: {'met' if low >= 20000 else 'not met'})"
        )
    print("the stack against the floor measured beside it (median of the per-repetition ratios):")
    for stack, floor in (
        ("3 processes, ring on one CPU", "ping-pong 2 processes one CPU, msg"),
        ("3 processes, ring on one CPU", "ping-pong 2 processes one CPU, raw"),
        ("3 processes, scheduler-placed", "ping-pong 2 processes placed, msg"),
        ("3 processes, scheduler-placed", "ping-pong 2 processes placed, raw"),
        ("composed", "ping-pong 1 process, msg"),
        ("composed", "ping-pong 1 process, raw"),
    ):
        if stack in results and floor in results:
            pairs = zip(results[stack], results[floor], strict=True)
            ratio = statistics.median(a / b for a, b in pairs)
            print(f"  {stack} / {floor}: {100 * ratio:.0f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
