"""The ROS 2 stack as separate processes (and composed in one): runs equal the in-process
simulation, parameters are refused with their reason, re-synthesis is bumpless, and a missing
or unstable controller ends the run with a report that says so.

Every process is ended by its own pid; the session has a ROS domain of its own, with
discovery on localhost (see ros_helpers.py). The DC L-filter run is shortened from 30 s
(150 001 samples) to 3 s of simulated time with the same plant, controller and steps (at 1 s
and 2 s), unless INVERTER_FULL_RUNS=1.
"""

from __future__ import annotations

import copy
import json
import os
import re
import signal
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_helpers import REPO, Spinner, assert_same_run, call, read_with_rosbags, report, wait_until

from hinf_controller.design import design_controller_guarded
from inverter_plant.node_runtime import make_executor
from inverter_plant.ros_messages import parameter_messages
from inverter_plant.ros_names import (
    CLOCK_QOS,
    CLOCK_TOPIC,
    CONTROL_TOPIC,
    DIAGNOSTICS_QOS,
    DIAGNOSTICS_TOPIC,
    EVENT_QOS,
    EVENT_TOPIC,
    MEASUREMENT_TOPIC,
    STREAM_QOS,
    SYNTHESIZE_SERVICE,
)
from scenario_runner.closed_loop import simulate
from scenario_runner.experiment import load_experiment

pytestmark = [pytest.mark.ros, pytest.mark.processes]

FULL = os.environ.get("INVERTER_FULL_RUNS") == "1"
#: Wall seconds a whole run may take here (start-up, two syntheses, the run, the report; a
#: shared 2-core machine under load takes minutes).
RUN_LIMIT = 600.0 if FULL else 400.0
#: Wall seconds for the test's watcher to see the node processes' publishers.
START_LIMIT = 120.0


def experiment_file(tmp_path: Path, name: str, edit=None) -> Path:
    """A copy of a shipped experiment, optionally edited (``edit(source_dict)``)."""
    source = copy.deepcopy(load_experiment(name).source)
    if edit is not None:
        edit(source)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(source, sort_keys=False))
    return path


def shorten_dc(source: dict) -> None:
    """The DC L-filter run at 1/10 of its length: steps at 1 s and 2 s, end at 3 s."""
    source["timeline"]["end_time"] = 3.0
    for event in source["timeline"]["events"]:
        event["time"] = event["time"] / 10.0


def quarter_length(source: dict) -> None:
    """A 0.5 s grid-forming run at a quarter of its length, its steps at a quarter of their
    times."""
    source["timeline"]["end_time"] = 0.125
    for event in source["timeline"]["events"]:
        event["time"] = event["time"] / 4.0


def switched_short(source: dict) -> None:
    """The grid-forming run on the switched PWM model (unipolar), at a quarter of its length."""
    source["plant"]["implementation"] = "switched"
    source["plant"]["modulation"] = "unipolar"
    quarter_length(source)


def load_steps(source: dict) -> None:
    """The load unplugged at 0.25 s, 20 ohm again at 0.35 s, 5 ohm from 0.4 s."""
    source["timeline"]["events"] += [
        {"time": 0.25, "parameter": "load_conductance", "value": 0.0},
        {"time": 0.35, "parameter": "load_conductance", "value": 0.05},
        {"time": 0.4, "parameter": "load_conductance", "value": 0.2},
    ]


def reference_run(path: Path):
    """The experiment, its design and the in-process simulation."""
    experiment = load_experiment(path)
    design = design_controller_guarded(experiment.controller)
    return experiment, design, simulate(experiment, design)


def run_three_processes(processes, experiment: Path, report_dir: Path, watcher=None, **plant):
    plant_process = processes.plant(**plant)
    controller_process = processes.controller()
    if watcher is not None:
        # The watcher must see the sample topics' publishers before the run starts: the three
        # nodes find each other within 0.1-1 s, and a short run could end before the watcher
        # (this process's participant) matched them.
        seen = wait_until(
            lambda: all(watcher.node.count_publishers(t) for t in watcher.streams), START_LIMIT
        )
        assert seen, f"the watcher saw no publisher of {list(watcher.streams)}\n{processes.logs()}"
    scenario = processes.scenario(experiment, report_dir)
    return plant_process, controller_process, scenario


def wait_scenario(processes, scenario, limit: float = RUN_LIMIT) -> int:
    code = scenario.wait(limit)
    assert code is not None, f"the scenario did not end within {limit} s\n{processes.logs()}"
    return code


class Watcher:
    """An rclpy node in the test process: sees run events, calls the controller's services."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.srv import SetParameters
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        self.node = Node("test_watcher", context=context)
        self.events: list[dict] = []
        # The sample-rate topics as they cross the middleware (for the MCAP comparison).
        self.streams: dict[str, list[bytes]] = {MEASUREMENT_TOPIC: [], CONTROL_TOPIC: []}
        for topic, kept in self.streams.items():
            self.node.create_subscription(JointState, topic, kept.append, STREAM_QOS, raw=True)
        self._lock = threading.Lock()
        self.node.create_subscription(String, EVENT_TOPIC, self._on_event, EVENT_QOS)
        self.sim_time = 0.0
        self.node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, CLOCK_QOS)
        # The last values of each diagnostic status, by name (the nodes' anomaly counts).
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, DIAGNOSTICS_QOS
        )
        self.set_parameters = self.node.create_client(
            SetParameters, "/hinf_controller/set_parameters"
        )
        self.synthesize = self.node.create_client(Trigger, SYNTHESIZE_SERVICE)
        self.executor = make_executor("events", context=context)
        self.executor.add_node(self.node)
        self.spinner = Spinner(self.executor)

    def _on_clock(self, message):
        self.sim_time = message.clock.sec + 1e-9 * message.clock.nanosec

    def _on_diagnostics(self, message):
        with self._lock:
            for status in message.status:
                self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

    def controller_count(self, anomaly: str) -> int:
        """The controller's count of `anomaly` in its last diagnostic (0 before any)."""
        with self._lock:
            values = self.diagnostics.get("hinf_controller: controller", {})
            return int(values.get(anomaly, 0))

    def _on_event(self, message):
        with self._lock:
            self.events.append(json.loads(message.data))

    def seen(self, event: str) -> bool:
        with self._lock:
            return any(e["event"] == event for e in self.events)

    def set(self, **values):
        from rcl_interfaces.srv import SetParameters

        request = SetParameters.Request(parameters=parameter_messages(values))
        return call(self.set_parameters, request).results

    def trigger(self, timeout: float = 60.0):
        from std_srvs.srv import Trigger

        response = call(self.synthesize, Trigger.Request(), timeout)
        return response.success, json.loads(response.message)

    def close(self):
        self.spinner.stop()
        self.executor.remove_node(self.node)
        self.node.destroy_node()


@pytest.fixture
def watcher(ros_context):
    w = Watcher(ros_context)
    yield w
    w.close()


# --- equality with the in-process simulation ------------------------------------------------


@pytest.mark.parametrize(
    "name",
    [
        "grid_forming_case_iv",
        "lcl_grid_following",  # trips: the one-sample delay destabilizes this design
        "lcl_grid_following_ideal_sampling",  # the same without delay: runs to its end
        "dc_l_filter_pi",
        "switched",  # grid-forming on the PWM H-bridge model (unipolar), 0.15 s
        "load_steps",  # the classical ICOV with the load open, then 20 ohm, then 5 ohm
        "rectifier",  # the IEC 62040-3 non-linear load beside the 20 ohm load, 0.125 s
    ],
)
def test_lockstep_run_equals_in_process_simulation(processes, watcher, tmp_path, name):
    edit = {
        "dc_l_filter_pi": None if FULL else shorten_dc,
        "switched": switched_short,
        "load_steps": load_steps,
        "rectifier": quarter_length,
    }.get(name)
    shipped = {
        "switched": "grid_forming_case_iv",
        "load_steps": "grid_forming_classical_icov",
        "rectifier": "grid_forming_rectifier_load",
    }
    path = experiment_file(tmp_path, shipped.get(name, name), edit)
    experiment, design, reference = reference_run(path)
    report_dir = tmp_path / "report"
    _, _, scenario = run_three_processes(processes, path, report_dir, watcher=watcher)
    code = wait_scenario(processes, scenario)
    metrics, summary, ros = report(report_dir)
    assert ros is not None, processes.logs()
    assert_same_run(ros, reference)
    assert np.array_equal(ros.data, reference.data), "not bit for bit"
    assert metrics["trip_reason"] == reference.trip_reason
    assert code == (0 if reference.trip_reason is None else 1)
    assert (
        metrics["design"]["gamma" if experiment.controller.law == "hinf" else "law"]
        == (design.summary()["gamma" if experiment.controller.law == "hinf" else "law"])
    )
    anomalies = {k: v for k, v in metrics["anomalies"].items() if v}
    assert not anomalies, anomalies
    # Usually none; under load a late control makes the plant send its measurement again.
    resent = metrics["retransmissions"]
    assert set(resent) == {
        "plant_resent_measurements",
        "plant_repeated_controls",
        "controller_repeated_answers",
    }, resent
    assert resent["controller_repeated_answers"] <= resent["plant_resent_measurements"], resent
    assert_mcap_holds_the_run(report_dir / "run.mcap", ros, experiment, watcher.streams)
    if experiment.timeline.parameter_steps:  # the report marks them, its segments start there
        starts = {round(segment["start"], 9) for segment in metrics["segments"]}
        assert {0.25, 0.35, 0.4} <= starts, starts
        assert "load_conductance = 0 S" in (report_dir / "report.md").read_text()
        applied = [e for e in watcher.events if e["event"] == "parameter_step"]
        assert [(e["sample"], e["parameters"]) for e in applied] == [
            (5000, {"load_conductance": 0.0}),
            (7000, {"load_conductance": 0.05}),
            (8000, {"load_conductance": 0.2}),
        ]
    print(f"{name}: {len(ros.data)} samples, {metrics['wall_time']}")


def assert_mcap_holds_the_run(path: Path, recording, experiment, tapped) -> None:
    """The run's MCAP file reads back every row bit for bit, and its measurement and control
    messages are the ones that crossed the middleware (as a test subscriber received them)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        topics: dict[str, list] = {}
        for _, channel, _, message in reader.iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(message)
    rows = np.array([m.position for m in topics["/inverter/state"]])
    assert np.array_equal(rows, recording.data)
    assert list(topics["/inverter/state"][0].name) == list(recording.names)
    model = experiment.controller.plant_model()
    measured = [recording.names.index(name) for name in model.measurements]
    for topic, columns in ((MEASUREMENT_TOPIC, measured), (CONTROL_TOPIC, [-1])):
        logged = topics[topic]
        assert len(logged) == len(recording.data)
        expected = np.column_stack([recording.data[:, 0], recording.data[:, columns]])
        assert np.array_equal(np.array([m.position for m in logged]), expected)
        received = [deserialize_message(data, JointState) for data in tapped[topic]]
        received = [m for m in received if m.position[0] < len(logged)]  # this run's
        assert len(received) > len(logged) // 2, f"{topic}: the test saw too few messages"
        for message in received:
            twin = logged[int(message.position[0])]
            assert list(twin.name) == list(message.name)
            assert list(twin.position) == list(message.position)
            assert (twin.header.stamp.sec, twin.header.stamp.nanosec) == (
                message.header.stamp.sec,
                message.header.stamp.nanosec,
            )
    assert "/scenario/timeline" in topics and "/inverter/event" in topics
    assert_rosbags_reads_the_run(path, recording, experiment, sum(map(len, topics.values())))


def assert_rosbags_reads_the_run(path: Path, recording, experiment, count=None) -> None:
    """rosbags (a strict reader) reads every message of the file, with the recorded values
    and the run id in every sample-rate message."""
    topics = read_with_rosbags(path)
    if count is not None:
        assert sum(map(len, topics.values())) == count
    model = experiment.controller.plant_model()
    measured = [recording.names.index(name) for name in model.measurements]
    (timeline,) = topics["/scenario/timeline"]
    run_id = json.loads(timeline.data)["run_id"]
    for topic, columns in (
        ("/inverter/state", slice(None)),
        (MEASUREMENT_TOPIC, [0, *measured]),
        (CONTROL_TOPIC, [0, -1]),
    ):
        values = np.array([m.position for m in topics[topic]])
        assert np.array_equal(values, recording.data[:, columns]), topic
        assert {m.header.frame_id for m in topics[topic]} == {run_id}, topic


def test_composed_and_run_experiment_equal_the_simulation(processes, tmp_path):
    path = experiment_file(tmp_path, "grid_forming_case_iv")
    _, _, reference = reference_run(path)
    results = {}
    for mode in ("composed", "processes"):
        report_dir = tmp_path / mode
        command = [sys.executable, "-m", "scenario_runner.run_experiment", str(path)]
        command += ["--report-dir", str(report_dir), "--params-dir", str(REPO / "ros2_ws/params")]
        if mode == "composed":
            command.append("--composed")
        runner = processes.start_command(f"run_experiment-{mode}", command)
        code = wait_scenario(processes, runner)
        assert code == 0, processes.logs()
        assert f"report: {report_dir}" in runner.log()
        metrics, _, results[mode] = report(report_dir)
        assert_same_run(results[mode], reference)
        wall = metrics["wall_time"]
        # The loop's figures: CPU per sample of the plant's thread, the rate at the median
        # sample period (at least the overall rate: stalls stretch a few samples, not most).
        assert 0 < wall["cpu_per_sample"] < wall["run"] / len(reference.data), wall
        assert wall["samples_per_second_median_period"] >= 0.9 * wall["samples_per_second"]
        if mode == "processes" and len(os.sched_getaffinity(0)) > 1:  # the ring on one CPU
            (note,) = [n for n in metrics.get("notes", []) if "ran on CPU" in n]
            # The launcher read the policy back from the plant's and the controller's pids.
            assert f"CPU {max(os.sched_getaffinity(0))} at SCHED_BATCH, the scenario" in note, note
    assert np.array_equal(results["composed"].data, results["processes"].data)


def test_a_cold_command_designs_the_controller_once_and_a_warm_one_reads_its_report(
    processes, tmp_path
):
    """An empty design cache: the scenario's report child designs the controller and keeps it
    there, the controller node reads it (no synthesis child of its own, so python-control is
    imported once), the report says both, and the run equals the simulation. The same
    command again: the report's preparation and analysis are read from the cache, the time
    response drawn, and the run is the same."""
    from hinf_controller import design_cache
    from inverter_plant.result_cache import CACHE_ENV

    cache = tmp_path / "cache"
    processes.env = {**processes.env, CACHE_ENV: str(cache)}
    path = experiment_file(tmp_path, "grid_forming_case_iv", quarter_length)
    experiment, design, reference = reference_run(path)
    report_dir = tmp_path / "report"
    command = [sys.executable, "-m", "scenario_runner.run_experiment", str(path)]
    command += ["--report-dir", str(report_dir), "--params-dir", str(REPO / "ros2_ws/params")]
    runner = processes.start_command("run_experiment", command)
    assert wait_scenario(processes, runner) == 0, processes.logs()
    metrics, _, recording = report(report_dir)
    assert_same_run(recording, reference)
    made = metrics["design"]
    cold_margin = metrics["robustness"]["margin_lower"]
    assert made["design_source"] == "cache", made
    assert "made by the scenario_runner node's report child (pid " in made["design_cache"]
    assert made["gamma"] == design.summary()["gamma"]
    page = (report_dir / "report.md").read_text()
    assert "the report's child designed the controller and kept it in the design cache" in page
    assert design_cache.lookup(experiment.controller, cache)[0] is not None
    # Warm: the scenario reads the report's preparation and analysis from the cache itself;
    # its child only draws the time response.
    warm_dir = tmp_path / "warm"
    command[command.index(str(report_dir))] = str(warm_dir)
    runner = processes.start_command("run_experiment warm", command)
    assert wait_scenario(processes, runner) == 0, processes.logs()
    metrics, _, recording = report(warm_dir)
    assert_same_run(recording, reference)
    assert metrics["robustness"]["cached"]["folder"] == str(cache), metrics["robustness"]
    assert metrics["robustness"]["margin_lower"] == cold_margin
    page = (warm_dir / "report.md").read_text()
    assert "the THD repeats were read from the reports' cache" in page
    assert (warm_dir / "figures" / "time_response.png").is_file()
    assert "figures/time_response.png" in page


def test_cpu_placement_puts_the_ring_on_one_cpu():
    from scenario_runner.run_experiment import cpu_placement

    cpus = os.sched_getaffinity(0)
    assert cpu_placement(pin=False) is None
    placement = cpu_placement()
    if len(cpus) < 2:
        assert placement is None
        return
    assert placement["inverter_plant"] == placement["hinf_controller"] == {max(cpus)}
    assert placement["scenario_runner"] == cpus - {max(cpus)}


def test_place_process_gives_the_child_and_its_threads_the_cpu_and_sched_batch():
    import functools
    import subprocess

    from scenario_runner.run_experiment import place_process

    cpu = max(os.sched_getaffinity(0))
    # What the child's main thread and a thread it starts later run with.
    script = (
        "import os, threading, json\n"
        "seen = {}\n"
        "def look(): seen['thread'] = [os.sched_getscheduler(0), sorted(os.sched_getaffinity(0))]\n"
        "t = threading.Thread(target=look); t.start(); t.join()\n"
        "seen['main'] = [os.sched_getscheduler(0), sorted(os.sched_getaffinity(0))]\n"
        "print(json.dumps(seen))\n"
    )
    for batch, policy in ((True, os.SCHED_BATCH), (False, os.SCHED_OTHER)):
        out = subprocess.run(
            [sys.executable, "-c", script],
            preexec_fn=functools.partial(place_process, {cpu}, batch=batch),
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
        seen = json.loads(out.stdout)
        assert seen == {"main": [policy, [cpu]], "thread": [policy, [cpu]]}, seen


def test_the_node_processes_get_the_shipped_dds_profile_and_fast_dds_reads_it(ros_env, tmp_path):
    import subprocess

    from scenario_runner.run_experiment import (
        DDS_PROFILE,
        DDS_PROFILE_ENV,
        find_params_dir,
        ros_environment,
    )

    params = find_params_dir()
    env = ros_environment(ros_env, params_dir=params)
    assert env[DDS_PROFILE_ENV] == str(params.resolve() / DDS_PROFILE)
    mine = {"ROS_DOMAIN_ID": "1", DDS_PROFILE_ENV: "/elsewhere.xml"}
    assert ros_environment(mine, params_dir=params)[DDS_PROFILE_ENV] == "/elsewhere.xml"
    assert DDS_PROFILE_ENV not in ros_environment({"ROS_DOMAIN_ID": "1"})
    # Fast DDS reads the file when a participant is made: a profile it cannot parse prints
    # XMLPARSER errors (checked with a broken copy, so that the check itself can fail).
    script = "import rclpy; rclpy.init(); rclpy.create_node('probe').destroy_node(); print('ok')"
    broken = tmp_path / "broken.xml"
    broken.write_text((params / DDS_PROFILE).read_text().replace("<count>40", "<count>forty"))
    for profile, parses in ((params / DDS_PROFILE, True), (broken, False)):
        done = subprocess.run(
            [sys.executable, "-c", script],
            env={**env, DDS_PROFILE_ENV: str(profile)},
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert ("XMLPARSER" not in done.stdout + done.stderr) == parses, done.stderr


# --- parameters and synthesis during a run --------------------------------------------------


def test_refused_weight_and_failed_synthesis_leave_the_run_unchanged(
    processes,
    watcher,
    tmp_path,
):
    # A longer run (1 s, 20 001 samples), so that both requests land while it goes on.
    def longer(source):
        source["timeline"]["end_time"] = 1.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    _, _, reference = reference_run(path)
    report_dir = tmp_path / "report"
    _, _, scenario = run_three_processes(processes, path, report_dir)
    assert wait_until(lambda: watcher.seen("started"), 300), processes.logs()

    (result,) = watcher.set(sensitivity_weight="1/(s-")
    assert not result.successful
    assert result.reason.startswith("sensitivity_weight:"), result.reason
    (result,) = watcher.set(law="pi")  # the PI law exists for the L filter only
    assert not result.successful and "l_filter" in result.reason, result.reason

    # Valid as a setting, but SB10AD's D21 rank assumption fails on this plant.
    (result,) = watcher.set(noise_weight=0.0)
    assert result.successful, result.reason
    assert not watcher.seen("finished"), "the run ended too early for this test"
    success, answer = watcher.trigger()
    assert not success
    assert "D21" in answer["error"], answer

    assert wait_scenario(processes, scenario) == 0, processes.logs()
    metrics, _, ros = report(report_dir)
    assert np.array_equal(ros.data, reference.data), "the run changed"
    controller_log = processes.started[1].log()
    assert "synthesis failed" in controller_log


def test_resynthesis_during_a_run_is_bumpless(processes, watcher, tmp_path):
    def longer(source):
        source["timeline"]["end_time"] = 1.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    experiment, _, reference = reference_run(path)
    report_dir = tmp_path / "report"
    _, _, scenario = run_three_processes(processes, path, report_dir)
    assert wait_until(lambda: watcher.seen("started"), 300), processes.logs()
    # Another valid design: a larger control weight (gamma and the controller change).
    (result,) = watcher.set(control_weight="0.02*(s/100+1)/(s/1e6+1)")
    assert result.successful, result.reason
    success, summary = watcher.trigger()
    assert success, summary
    swap = summary["swapped_at_sample"]
    assert swap is not None and summary["bumpless_residual"] < 1e-6, summary
    assert wait_scenario(processes, scenario) == 0, processes.logs()
    _, _, ros = report(report_dir)
    assert ros.data.shape == reference.data.shape
    assert 0 < swap < len(ros.data) - 100, (swap, len(ros.data))

    u = ros.column("command_v_inv")
    # Before the swap: the same run; after it, another controller.
    assert np.array_equal(ros.data[:swap], reference.data[:swap])
    assert not np.array_equal(u[swap:], reference.column("command_v_inv")[swap:])
    # No jump: the step at the swap is like the steps just before it.
    steps = np.abs(np.diff(u[swap - 200 : swap]))
    assert abs(u[swap] - u[swap - 1]) <= 2 * steps.max(), (u[swap - 2 : swap + 2], steps.max())
    print(
        f"swap at sample {swap}: |du| = {abs(u[swap] - u[swap - 1]):.3g} V, "
        f"max |du| over the 200 samples before = {steps.max():.3g} V"
    )


# --- runs that end early ---------------------------------------------------------------------


def test_killed_controller_trips_the_plant_and_the_report_says_so(
    processes,
    watcher,
    tmp_path,
):
    def longer(source):
        source["timeline"]["end_time"] = 2.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    report_dir = tmp_path / "report"
    _, controller, scenario = run_three_processes(processes, path, report_dir)
    # Mid-run: 0.1 s of the 2 s simulated (the plant's /clock says how far it is).
    assert wait_until(lambda: watcher.seen("started") and watcher.sim_time >= 0.1, 300), (
        processes.logs()
    )
    controller.kill()
    assert wait_scenario(processes, scenario, 300) == 1, processes.logs()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "tripped"
    # Sent again each quarter of the timeout (at most 4 times: the watchdog runs every 50 ms).
    assert re.search(
        r"within 2 s \(its measurement sent [1-4] time\(s\); controller missing\?\)",
        metrics["trip_reason"],
    ), metrics["trip_reason"]
    assert "controller missing?" in summary
    assert ros is not None and 2000 <= len(ros.data) < 40001


def test_unstable_controller_trips_on_over_current(processes, tmp_path):
    # Six samples of computation delay: the design reports its discrete loop unstable.
    def delayed(source):
        source["controller"]["computation_delay_samples"] = 6

    path = experiment_file(tmp_path, "grid_forming_case_iv", delayed)
    experiment, design, reference = reference_run(path)
    assert not design.discrete_stable
    report_dir = tmp_path / "report"
    _, _, scenario = run_three_processes(processes, path, report_dir)
    assert wait_scenario(processes, scenario) == 1, processes.logs()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "tripped"
    assert metrics["trip_reason"].startswith("over-current"), metrics["trip_reason"]
    assert metrics["design"]["discrete_stable"] is False
    assert "reported UNSTABLE" in summary and "over-current" in summary
    assert np.array_equal(ros.data, reference.data)


def burn_cpus(processes, count=2):
    """`count` CPU-burning processes beside the test (ended by pid at teardown)."""
    for n in range(count):
        processes.start_command(f"burner-{n}", [sys.executable, "-c", "while True: pass"])


def test_free_running_run_waits_for_late_controls_and_equals_lockstep(processes, tmp_path):
    """Deadline policy ``wait`` (the default): under load (two CPU burners beside the run) the
    plant never outruns the controller; the run equals the lock-step run bit for bit, and the
    report counts the missed deadlines."""

    # 0.05 s simulated at 5 % of real time: about 1 s of wall time.
    def short(source):
        source["timeline"]["end_time"] = 0.05
        source["timeline"]["events"] = source["timeline"]["events"][:1]

    path = experiment_file(tmp_path, "grid_forming_case_iv", short)
    _, _, reference = reference_run(path)
    burn_cpus(processes)
    report_dir = tmp_path / "report"
    processes.plant(mode="free_running", real_time_factor=0.05)
    processes.controller()
    scenario = processes.scenario(path, report_dir)
    assert wait_scenario(processes, scenario) == 0, processes.logs()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "finished", metrics["reason"]
    assert np.array_equal(ros.data, reference.data), "not the lock-step run"
    deadlines = metrics["deadlines"]
    assert deadlines["policy"] == "wait" and deadlines["missed"] >= 0, deadlines
    assert "free-running deadlines (policy wait)" in summary
    assert 0.5 < metrics["wall_time"]["run"] < 60, metrics["wall_time"]
    print(f"free-running under two CPU burners: {deadlines}")


# --- faults: injected messages, killed processes --------------------------------------------


def measurement_injector(node):
    """A publisher of measurements from outside the loop, made before the node processes start:
    matched with the controller in their first discovery. (A publisher made mid-run may see
    the controller's subscription before the controller has matched it, and a best-effort
    message it sends then is dropped.)"""
    from sensor_msgs.msg import JointState

    return node.create_publisher(JointState, MEASUREMENT_TOPIC, STREAM_QOS)


def inject_measurement(publisher, sample: int, run_id: str) -> None:
    from sensor_msgs.msg import JointState

    assert wait_until(lambda: publisher.get_subscription_count() > 0, 10)
    message = JointState(name=["sample", "v_err", "i", "i_inv"], position=[float(sample), 0, 0, 0])
    message.header.frame_id = run_id
    publisher.publish(message)


def inject_until_counted(publisher, watcher, sample: int, run_id: str, anomaly: str) -> None:
    """Inject a measurement until the controller's diagnostics count it as `anomaly`: its
    reader is best-effort, and under load the middleware may drop one message (2 s a try, 5
    tries)."""
    before = watcher.controller_count(anomaly)
    for _ in range(5):
        inject_measurement(publisher, sample, run_id)
        if wait_until(lambda: watcher.controller_count(anomaly) > before, 2.0):
            return
    raise AssertionError(f"the controller never counted {anomaly} in 5 injections")


def test_a_reset_injected_mid_run_is_refused_and_the_run_is_not_clean(
    processes,
    watcher,
    tmp_path,
):
    def longer(source):
        source["timeline"]["end_time"] = 1.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    experiment, _, reference = reference_run(path)
    report_dir = tmp_path / "report"
    injector = measurement_injector(watcher.node)
    _, _, scenario = run_three_processes(processes, path, report_dir)
    assert wait_until(lambda: watcher.seen("started") and watcher.sim_time >= 0.1, 300), (
        processes.logs()
    )
    (run_id,) = {e["run_id"] for e in watcher.events if e["event"] == "started"}
    # A reset from nowhere, then one claiming to be the run.
    inject_until_counted(injector, watcher, 0, "", "foreign_measurements")
    inject_until_counted(injector, watcher, 0, run_id, "out_of_order_measurements")
    assert not watcher.seen("finished"), "the run ended before the injection"
    assert wait_scenario(processes, scenario) == 3, processes.logs()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "finished_with_anomalies", metrics["status"]
    anomalies = metrics["anomalies"]
    # Each refused message counted once: the report's counts are the controller's own.
    for anomaly in ("foreign_measurements", "out_of_order_measurements"):
        counted = anomalies[f"controller_{anomaly}"]
        assert counted >= 1, anomalies
        assert wait_until(lambda a=anomaly, c=counted: watcher.controller_count(a) == c, 5.0), (
            anomalies,
            watcher.diagnostics,
        )
    assert "Finished with anomalies" in summary
    assert np.array_equal(ros.data, reference.data), "a refused message changed the run"


def child_pid(runner, name: str, timeout: float = 60.0) -> int:
    """The pid run_experiment printed for one of its node processes."""
    pattern = f"run_experiment: {name} pid "
    assert wait_until(lambda: pattern in runner.log(), timeout, 0.1), runner.log()
    line = next(x for x in runner.log().splitlines() if x.startswith(pattern))
    return int(line[len(pattern) :])


def start_run_experiment(processes, path: Path, report_dir: Path):
    command = [sys.executable, "-m", "scenario_runner.run_experiment", str(path)]
    command += ["--report-dir", str(report_dir), "--params-dir", str(REPO / "ros2_ws/params")]
    return processes.start_command("run_experiment", command)


def test_killed_controller_keeps_every_applied_row_and_names_the_dead_process(
    processes,
    watcher,
    tmp_path,
):
    def longer(source):
        source["timeline"]["end_time"] = 2.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    experiment, _, reference = reference_run(path)
    report_dir = tmp_path / "report"
    runner = start_run_experiment(processes, path, report_dir)
    controller = child_pid(runner, "hinf_controller")
    assert wait_until(lambda: watcher.seen("started") and watcher.sim_time >= 0.2, 300), (
        runner.log()
    )
    os.kill(controller, signal.SIGKILL)  # a process run_experiment started, by its pid
    assert wait_scenario(processes, runner) == 1, runner.log()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "tripped", (metrics["status"], metrics["failure_reason"])
    reason = metrics["trip_reason"]
    assert "no control for sample" in reason and "rows arrived" not in reason, reason
    (death,) = metrics["dead_processes"]
    assert death.startswith(f"hinf_controller (pid {controller}) was killed by SIGKILL"), death
    assert "hinf_controller" in summary and "SIGKILL" in summary
    # Every row the plant applied: as many as the tripping sample's index, all as simulated.
    rows = len(ros.data)
    assert rows == metrics["end_sample"] and 4000 <= rows < 40001, (rows, metrics["end_sample"])
    assert np.array_equal(ros.data, reference.data[:rows])
    topics = read_with_rosbags(report_dir / "run.mcap")
    assert len(topics["/inverter/state"]) == rows
    assert np.array_equal(np.array([m.position for m in topics["/inverter/state"]]), ros.data)


def test_killed_scenario_still_gives_a_report_saying_what_died(
    processes,
    watcher,
    tmp_path,
):
    def longer(source):
        source["timeline"]["end_time"] = 2.0

    path = experiment_file(tmp_path, "grid_forming_case_iv", longer)
    report_dir = tmp_path / "report"
    runner = start_run_experiment(processes, path, report_dir)
    scenario = child_pid(runner, "scenario_runner")
    assert wait_until(lambda: watcher.seen("started") and watcher.sim_time >= 0.2, 300), (
        runner.log()
    )
    os.kill(scenario, signal.SIGKILL)
    assert wait_scenario(processes, runner) == 5, runner.log()
    metrics, summary, ros = report(report_dir)
    assert metrics["status"] == "failed"
    death = f"scenario_runner (pid {scenario}) was killed by SIGKILL"
    assert metrics["failure_reason"].startswith(death), metrics["failure_reason"]
    assert metrics["dead_processes"] == [death]
    assert ros is not None and len(ros.data) >= 1000, "the spooled rows are in the report"
    assert np.array_equal(ros.column("sample"), np.arange(len(ros.data)))
    assert not (report_dir / "record.spool").exists()


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_a_study_record_runs_through_the_nodes_with_its_own_controller(ros_env, tmp_path, method):
    """The study's ROS validation (`run_through_ros`) hands the controller node the record's
    gamma search start (and a discrete point's synthesis domain): the node designs the
    record's controller (its gamma to the bit) and the run through the three processes equals
    the in-process run of that controller."""
    from scenario_runner import study
    from scenario_runner.point_cache import PointCache

    points = [
        study.make_point("wd_pole", v, method, line="t", simulate_run=False) for v in (1e3, 3147.0)
    ]
    records = study.StudyRunner(PointCache(None), workers=0).run_lines({"t": points})["t"]
    record = next(r for r in records if r.get("seed_gamma"))
    recording, experiment, fields = study.run.run_through_ros(record, tmp_path / "ros", 300.0)
    assert fields["ros_status"] == "finished", fields
    assert fields["ros_gamma"] == record["gamma"], (fields["ros_gamma"], record["gamma"])
    reference = simulate(experiment, study.run.run_design(record, record["seed_gamma"]))
    assert_same_run(recording, reference)
