"""Helpers of the ROS tests: an isolated ROS domain, node processes, in-process nodes, waits.

- :func:`ros_env` (session fixture): a ROS domain id of its own for the test session (claimed
  with a lock file, so concurrent sessions on one machine do not share it) and discovery kept
  on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), for this process and every
  child.
- :class:`NodeProcess` and the :func:`processes` fixture: node processes, each ended by its own
  pid (SIGINT, then SIGTERM and SIGKILL after a bound), their output kept in ``tmp_path``.
- :func:`ros_context` (the session's domain, to talk to node processes),
  :func:`isolated_context` (a domain of its own per test) and :class:`Spinner`: rclpy nodes in
  the test process, spun by a background thread, torn down with bounded joins.
- :func:`wait_until`: every wait is bounded.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from scenario_runner.closed_loop import Recording
from scenario_runner.run_experiment import node_command, stop_process

REPO = Path(__file__).resolve().parents[1]
PARAMS_DIR = REPO / "ros2_ws" / "params"
PLANT_MODULE = "inverter_plant.plant_node"
CONTROLLER_MODULE = "hinf_controller.controller_node"
SCENARIO_MODULE = "scenario_runner.scenario_node"


def wait_until(predicate: Callable[[], bool], timeout: float, step: float = 0.01) -> bool:
    """Poll `predicate` until it is true or `timeout` wall seconds passed; its last value."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return bool(predicate())
        time.sleep(step)
    return True


class NodeProcess:
    """One node process with its log file; :meth:`stop` ends it by its pid."""

    def __init__(self, name: str, command: list[str], env: dict, log_dir: Path):
        self.name = name
        self.command = command
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(
            command, env=env, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO
        )
        self.pid = self.process.pid

    def wait(self, timeout: float) -> int | None:
        """The exit code, or None if still running after `timeout` s."""
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL (a crash, as far as the other nodes can tell)."""
        self.process.kill()
        self.process.wait(10)

    def stop(self) -> int | None:
        code = stop_process(self.process)
        self._log.close()
        return code

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()


class Processes:
    """Starts node processes for one test; all are stopped (by pid) at teardown."""

    def __init__(self, env: dict, log_dir: Path):
        self.env = env
        self.log_dir = log_dir
        self.started: list[NodeProcess] = []

    def start(
        self, name: str, module: str, params_file: str, overrides: dict | None = None
    ) -> NodeProcess:
        command = node_command(module, PARAMS_DIR / params_file, overrides)
        process = NodeProcess(name, command, self.env, self.log_dir)
        self.started.append(process)
        return process

    def start_command(self, name: str, command: list[str]) -> NodeProcess:
        process = NodeProcess(name, command, self.env, self.log_dir)
        self.started.append(process)
        return process

    def plant(self, **overrides) -> NodeProcess:
        return self.start("plant", PLANT_MODULE, "plant.yaml", _ros_values(overrides))

    def controller(self, **overrides) -> NodeProcess:
        return self.start(
            "controller", CONTROLLER_MODULE, "controller.yaml", _ros_values(overrides)
        )

    def scenario(self, experiment: str, report_dir: Path, **overrides) -> NodeProcess:
        values = {"experiment": str(experiment), "report_dir": str(report_dir), **overrides}
        return self.start("scenario", SCENARIO_MODULE, "scenario.yaml", _ros_values(values))

    def stop_all(self) -> None:
        for process in reversed(self.started):
            process.stop()

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (pid {p.pid}) ---\n{p.log()}" for p in self.started)


def _ros_values(values: dict) -> dict[str, str]:
    """``-p`` values: strings quoted, floats as floats, so that ROS types them as declared."""
    out = {}
    for name, value in values.items():
        if isinstance(value, str):
            out[name] = json.dumps(value)
        elif isinstance(value, bool):
            out[name] = "true" if value else "false"
        elif isinstance(value, float):
            out[name] = repr(value)
        else:
            out[name] = str(value)
    return out


def new_context(domain_id: int | None):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    return context


def close_context(context) -> None:
    context.try_shutdown()
    context.destroy()  # the DDS participant goes with it


class Spinner:
    """Spins an executor in a background thread until :meth:`stop`."""

    def __init__(self, executor):
        self.executor = executor
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._spin, name="test-spinner", daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.02)
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)
        assert not self._thread.is_alive(), "the executor thread did not stop"
        if self.error is not None:
            raise self.error


def call(client, request, timeout: float = 30.0):
    """Call a service (the executor spins elsewhere); the response, or fail after `timeout`."""
    assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not available"
    future = client.call_async(request)
    assert wait_until(future.done, timeout), f"{client.srv_name} did not answer in {timeout} s"
    return future.result()


def report(report_dir: Path) -> tuple[dict, str, Recording | None]:
    """metrics.json, summary.md and the samples of a report folder."""
    metrics = json.loads((report_dir / "metrics.json").read_text())
    summary = (report_dir / "summary.md").read_text()
    samples = report_dir / "samples.csv"
    return metrics, summary, Recording.from_csv(samples) if samples.is_file() else None


def assert_same_run(ros: Recording, reference: Recording, rtol: float = 1e-9) -> float:
    """Same columns, same rows, values within `rtol` of each column's scale; the max error."""
    assert ros.names == reference.names
    assert ros.data.shape == reference.data.shape, (ros.data.shape, reference.data.shape)
    scale = np.maximum(np.max(np.abs(reference.data), axis=0), 1e-300)
    error = float(np.max(np.abs(ros.data - reference.data) / scale)) if ros.data.size else 0.0
    assert error <= rtol, f"max relative error {error:.3g} > {rtol:g}"
    return error


def read_with_rosbags(path: Path) -> dict[str, list]:
    """Every message of an MCAP file, read and deserialized by rosbags (a strict reader: a
    message whose CDR size does not match its content is refused), by topic."""
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    reader = McapReader(Path(path))
    reader.open()
    try:
        topics: dict[str, list] = {}
        for connection, _, data in reader.messages(reader.connections):
            message = typestore.deserialize_cdr(bytes(data), connection.msgtype)
            topics.setdefault(connection.topic, []).append(message)
    finally:
        reader.close()
    return topics
