"""Lock-step throughput of the ROS 2 stack, in samples per second (not a test).

Measures, in one run of this script and on one ROS domain of its own:

1. the in-process simulation (``closed_loop.simulate``), the ceiling;
2. the three nodes as separate processes (``run_experiment``), with rclpy's EventsExecutor
   (the default) and with the SingleThreadedExecutor (``INVERTER_EXECUTOR=single``);
3. the three nodes composed in one process (``run_experiment --composed``);
4. a bare rclpy ping-pong between two processes (a JointState of 4 values, EventsExecutor),
   the cost of one round trip without any plant or controller work.

The stack's figure is the scenario's ``samples_per_second`` (state rows recorded per wall
second between publishing the timeline and the final event). Usage::

    .venv/bin/python benchmarks/bench_lockstep.py [--experiment NAME] [--end-time S]
"""

from __future__ import annotations

import argparse
import array
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _pingpong(role: str, rounds: int) -> None:
    """One side of the ping-pong (run in a child process)."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from inverter_plant.ros_interface import STREAM_QOS, init_ros, make_executor, spin_until

    stop = init_ros()
    node = Node(f"bench_{role}")
    done = {"flag": False}
    if role == "ping":
        publisher = node.create_publisher(JointState, "/bench/ping", STREAM_QOS)
        message = JointState(name=["sample", "a", "b", "c"])
        state = {"t0": 0.0}

        def send(k: int) -> None:
            message.position = array.array("d", [float(k), 1.0, 2.0, 3.0])
            publisher.publish(message)

        def on_pong(reply) -> None:
            k = int(reply.position[0]) + 1
            if k == 1:
                state["t0"] = time.perf_counter()
            if k > rounds:
                elapsed = time.perf_counter() - state["t0"]
                print(json.dumps({"round_trips_per_second": rounds / elapsed}), flush=True)
                done["flag"] = True
                return
            send(k)

        node.create_subscription(JointState, "/bench/pong", on_pong, STREAM_QOS)

        def start() -> None:
            if publisher.get_subscription_count() and node.count_publishers("/bench/pong"):
                timer.cancel()
                send(0)

        timer = node.create_timer(0.1, start)
    else:
        publisher = node.create_publisher(JointState, "/bench/pong", STREAM_QOS)
        node.create_subscription(JointState, "/bench/ping", publisher.publish, STREAM_QOS)
    executor = make_executor("events")
    executor.add_node(node)
    spin_until(executor, lambda: done["flag"] or stop.is_set(), 120.0)
    node.destroy_node()
    rclpy.try_shutdown()


def bench_pingpong(env: dict, rounds: int) -> float:
    command = [sys.executable, __file__, "--pingpong-role"]
    pong = subprocess.Popen([*command, "pong"], env=env)
    try:
        ping = subprocess.run(
            [*command, "ping", "--rounds", str(rounds)],
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        pong.send_signal(2)
        try:
            pong.wait(10)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait(5)
    for line in ping.stdout.splitlines():
        if line.startswith("{"):
            return json.loads(line)["round_trips_per_second"]
    raise RuntimeError(f"ping-pong failed: {ping.stdout}\n{ping.stderr}")


def bench_stack(env: dict, experiment: Path, composed: bool, label: str) -> dict:
    report_dir = Path(tempfile.mkdtemp(prefix=f"bench-{label}-"))
    command = [sys.executable, "-m", "scenario_runner.run_experiment", str(experiment)]
    command += ["--report-dir", str(report_dir), "--params-dir", str(REPO / "ros2_ws/params")]
    if composed:
        command.append("--composed")
    started = time.monotonic()
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - started
    metrics_path = report_dir / "metrics.json"
    if result.returncode != 0 or not metrics_path.is_file():
        raise RuntimeError(f"{label} failed ({result.returncode}):\n{result.stderr[-2000:]}")
    metrics = json.loads(metrics_path.read_text())
    return {
        "samples": metrics["samples_recorded"],
        "samples_per_second": metrics["wall_time"]["samples_per_second"],
        "run_s": metrics["wall_time"]["run"],
        "command_s": wall,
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="grid_forming_case_iv")
    parser.add_argument(
        "--end-time", type=float, default=1.0, help="simulated seconds (default 1.0)"
    )
    parser.add_argument("--rounds", type=int, default=20000, help="ping-pong round trips")
    parser.add_argument("--pingpong-role", choices=("ping", "pong"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pingpong_role:
        _pingpong(args.pingpong_role, args.rounds)
        return 0

    import yaml

    from scenario_runner.experiment import load_experiment
    from scenario_runner.run_experiment import claim_domain_id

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
    print(f"experiment {args.experiment}, {args.end_time:g} s simulated, domain "
          f"{env['ROS_DOMAIN_ID']}, {os.cpu_count()} CPUs")  # fmt: skip
    results = {"in-process simulate": bench_in_process(experiment)}
    print(f"  {'in-process simulate':40s} {results['in-process simulate']:10.0f} samples/s")
    for label, composed, executor in (
        ("three processes, EventsExecutor", False, "events"),
        ("three processes, SingleThreadedExecutor", False, "single"),
        ("composed, EventsExecutor", True, "events"),
        ("composed, SingleThreadedExecutor", True, "single"),
    ):
        run_env = {**env, "INVERTER_EXECUTOR": executor}
        figures = bench_stack(run_env, experiment, composed, label.replace(" ", "_"))
        results[label] = figures["samples_per_second"]
        print(
            f"  {label:40s} {figures['samples_per_second']:10.0f} samples/s "
            f"({figures['samples']} samples in {figures['run_s']:.2f} s; whole command "
            f"{figures['command_s']:.1f} s)"
        )
    rate = bench_pingpong(env, args.rounds)
    results["ping-pong"] = rate
    print(f"  {'bare rclpy ping-pong, 2 processes':40s} {rate:10.0f} round trips/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
