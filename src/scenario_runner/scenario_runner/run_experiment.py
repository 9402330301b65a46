"""``run_experiment``: run one experiment through the three ROS 2 nodes and write its report.

Usage::

    run_experiment [EXPERIMENT] [--report-dir DIR] [--composed] [--no-pin] [--timeout S]
                   [--params-dir DIR]

``EXPERIMENT`` is a shipped experiment's name (default ``grid_forming_case_iv``) or a YAML
file. The report goes to ``DIR`` (default ``reports/<experiment>-<timestamp>``). The file is
loaded and validated before any process starts: a bad one ends the command with one line
naming the file, the field and the rule (exit code 2).

The command picks a ROS domain for its children (``ROS_DOMAIN_ID``: a random free one in
1..101 unless already set) and keeps discovery on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set), and gives them the params
directory's Fast DDS profile (``FASTRTPS_DEFAULT_PROFILES_FILE``: :data:`DDS_PROFILE`, unless
already set). It starts ``inverter_plant``,
``hinf_controller`` and ``scenario_runner`` as three processes, each with ``--ros-args
--params-file <params-dir>/<node>.yaml`` (``plant.yaml``, ``controller.yaml``,
``scenario.yaml``; the directory is ``ros2_ws/params``, found by walking up from the current
directory and from this file; the controller with ``-p synthesize_on_start:=false``: the
scenario asks for the experiment's design), and waits for the scenario to end (bounded). The
scenario process first starts its report children's forkserver
(:func:`scenario_runner.report_children.start_early`), so that the server's imports (those of
python-control unless the reports' cache holds the experiment's robustness analysis) go on
beside its own and the other nodes' start-up; with python-control, on the scenario's CPUs
while the scenario starts up on the plant's and the controller's (it comes back once the
design is made: on a cold cache the run waits for the design, and the design for those
imports). The
plant and the controller get SIGINT as soon as the scenario needs nothing more from them (it
says so by a file, ``outcome.NODES_DONE_NAME``, once the run's rows and the controller's
counters are in), so that they end while the report is made; whatever still runs when the
scenario has ended is ended by its process id (SIGINT, then SIGTERM and SIGKILL after a
bound). It prints each child's pid.

When the plant or the controller process dies during the run, the scenario is left to end
by itself for up to `NODE_DEATH_GRACE` seconds (a dead controller trips the plant after its
``controller_timeout``, and the plant's record reaches the scenario before its final event),
then stopped; the report names the dead process. When the scenario process dies, the report
is written here from the record blocks the scenario spooled (``record.spool``).

On a machine with two or more CPUs the plant and the controller share one CPU and the scenario
gets the others (``--no-pin``: the scheduler places them). In lock-step the two never compute
at the same time, and a hand-over on one CPU saves the cross-CPU wake-up: measured here, it
doubles the samples per second (benchmarks/bench_lockstep.py); the results are the same bit
for bit. The two run at ``SCHED_BATCH`` there (:func:`place_process`): a thread that wakes the
other's (a published sample) is not preempted by it before it blocks, so a hand-over switches
threads once instead of back and forth (measured in alternated warm runs: the run 5-10 %
shorter, also with a busy process on that CPU). A synthesis that runs during a run shares
that CPU too. With ``--composed``
the same three node classes run in this one process under one executor, on the same topics,
with the same results. The scenario node prints where the report is.

Exit codes (:mod:`scenario_runner.report`): 0 finished, 1 tripped, 2 usage error or invalid
experiment file (nothing started), 3 finished with anomalies, 4 failed (the run could not be
made or completed), 5 the scenario process died (report written from its spool), 130
interrupted (SIGINT or SIGTERM to this command; the scenario writes its report first).
"""

from __future__ import annotations

import argparse
import fcntl
import functools
import json
import os
import random
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from inverter_plant.process_clock import process_started
from scenario_runner.experiment import (
    DEFAULT_EXPERIMENT,
    Experiment,
    ExperimentError,
    default_report_dir,
    load_experiment,
)
from scenario_runner.outcome import (
    EXIT_INTERRUPTED,
    EXIT_SCENARIO_DIED,
    EXIT_USAGE,
    NODES_DONE_NAME,
)

#: The node processes: (name, module, params file).
NODES = (
    ("inverter_plant", "inverter_plant.plant_node", "plant.yaml"),
    ("hinf_controller", "hinf_controller.controller_node", "controller.yaml"),
    ("scenario_runner", "scenario_runner.scenario_node", "scenario.yaml"),
)
#: The controller's ``-p`` values: no design of the params file's values at start-up, since
#: the scenario sets the experiment's and asks for its design (which the scenario's report
#: child makes and keeps in the design cache: the controller reads it from there).
CONTROLLER_OVERRIDES = {"synthesize_on_start": False}
#: Wall seconds a node gets to end after SIGINT, then after SIGTERM.
STOP_GRACE = (5.0, 3.0)
#: Wall seconds the scenario gets to write its report after SIGINT, then after SIGTERM.
SCENARIO_STOP_GRACE = (120.0, 10.0)
#: Wall seconds added to --timeout for start-up, parameters and synthesis.
START_MARGIN = 180.0
#: Wall seconds the scenario gets, once the plant or the controller died, to receive the
#: plant's final event (a dead controller trips the plant after its controller_timeout, and
#: the plant's last record block goes out before that event); once it has, it writes its
#: report within the command's overall bound.
NODE_DEATH_GRACE = 30.0


def describe_exit(name: str, pid: int, code: int, after: float | None = None) -> str:
    """``"hinf_controller (pid 12) was killed by SIGKILL 3.1 s into the run"``."""
    if code < 0:
        try:
            how = f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            how = f"was killed by signal {-code}"
    else:
        how = f"exited with code {code}"
    when = "" if after is None else f" {after:.1f} s after it started"
    return f"{name} (pid {pid}) {how}{when}"


_domain_locks: dict[int, object] = {}  # lock files of the claimed domains, open for life


def claim_domain_id(low: int = 1, high: int = 101, keep: bool = False) -> int:
    """A random ROS domain id in ``[low, high]`` that no other run of this tool holds.

    Each claim locks ``/tmp/inverter_ros_domain_<id>.lock`` (flock, released when the process
    ends), so concurrent runs and test sessions on one machine do not share a domain. With
    `keep`, the domains this process claimed before stay claimed too (a test session that
    needs several); otherwise the previous claim is released.
    """
    if not keep:
        for handle in _domain_locks.values():
            handle.close()
        _domain_locks.clear()
    candidates = [d for d in range(low, high + 1) if d not in _domain_locks]
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        handle = open(f"/tmp/inverter_ros_domain_{domain}.lock", "a")  # noqa: SIM115
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _domain_locks[domain] = handle
        return domain
    return candidates[0]


#: The Fast DDS profile of the stack's processes, in the params directory (its comment says
#: why: a process that starts late is discovered within 0.1 s instead of up to 3 s).
DDS_PROFILE = "fastdds_discovery.xml"
#: The variable Fast DDS 2.14 (ROS 2 Jazzy) reads its default profile file from.
DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


def ros_environment(
    base: dict[str, str] | None = None, params_dir: Path | None = None
) -> dict[str, str]:
    """The environment for the node processes: domain id, localhost discovery and, given
    `params_dir`, its Fast DDS profile (:data:`DDS_PROFILE`); each only where not set."""
    env = dict(os.environ if base is None else base)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(claim_domain_id())
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if params_dir is not None and (Path(params_dir) / DDS_PROFILE).is_file():
        env.setdefault(DDS_PROFILE_ENV, str(Path(params_dir).resolve() / DDS_PROFILE))
    # The nodes print their logs as they go.
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def find_params_dir(explicit: str | None = None) -> Path:
    """``ros2_ws/params``: the given directory, or found walking up from cwd and this file.

    Raises
    ------
    FileNotFoundError
    """
    if explicit:
        path = Path(explicit)
        if not (path / "plant.yaml").is_file():
            raise FileNotFoundError(f"{path} has no plant.yaml")
        return path
    for start in (Path.cwd(), Path(__file__).resolve().parent):
        for folder in (start, *start.parents):
            candidate = folder / "ros2_ws" / "params"
            if (candidate / "plant.yaml").is_file():
                return candidate
    raise FileNotFoundError(
        "ros2_ws/params not found above the current directory or the installed package; "
        "pass --params-dir"
    )


def node_command(
    module: str,
    params_file: Path,
    overrides: dict[str, str] | None = None,
    prelude: str = "",
):
    """The command line of one node process: ``module.main()`` run through ``python -c``,
    after the statements `prelude` (before the node's imports).

    Not ``python -m module``: a child of the process's guarded computations
    (:mod:`hinf_controller.guard`, a ``forkserver`` child) first runs the caller's main
    module again, and with ``-m`` that is the whole node and its imports (0.13-0.2 s of CPU
    per child, measured, before the report's child can design); ``-c`` leaves no module to
    re-run.
    """
    program = f"import sys; {prelude}from {module} import main; sys.exit(main())"
    command = [sys.executable, "-c", program, "--ros-args", "--params-file", str(params_file)]
    for name, value in (overrides or {}).items():
        command += ["-p", f"{name}:={value}"]
    return command


def scenario_overrides(
    experiment: str, report_dir: str, timeout: float, started: float = 0.0
) -> dict[str, str]:
    """The scenario node's ``-p`` values (strings in ROS's YAML syntax); `started` is the
    command's start (``time.time()``), the origin of the report's wall times."""
    return {
        "experiment": _yaml_string(experiment),
        "report_dir": _yaml_string(report_dir),
        "run_timeout": repr(float(timeout)),
        "command_started": repr(float(started)),
    }


def scenario_prelude(numerics: bool) -> str:
    """The scenario process's first statements: it starts its report children's forkserver
    (:func:`scenario_runner.report_children.start_early`, with python-control if
    `numerics`) before it imports rclpy and makes its node, so that the server's imports go
    on beside those and the other nodes' start-up."""
    return f"from scenario_runner.report_children import start_early; start_early({numerics!r}); "


def children_compute(experiment: Experiment | None) -> bool:
    """Whether the report's children will compute, i.e. the reports' cache does not hold the
    experiment's robustness analysis (True when unknown)."""
    from scenario_runner.report_children import cached_analysis

    try:
        return experiment is None or cached_analysis(experiment) is None
    except Exception:  # noqa: BLE001 - the scenario node reads the cache again and says why
        return True


def _yaml_string(text: str) -> str:
    """A YAML double-quoted string, so that names like ``1e3`` or ``true`` stay strings."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def stop_process(process: subprocess.Popen, grace=STOP_GRACE) -> int | None:
    """End one process by its pid: SIGINT, then SIGTERM, then SIGKILL; returns its code."""
    return stop_processes([process], grace)[0]


def stop_processes(processes, grace=STOP_GRACE) -> list[int | None]:
    """End processes by their pids, all at once: SIGINT to each, then SIGTERM to those still
    running after ``grace[0]`` s, SIGKILL after ``grace[1]`` s more; returns their codes.

    At once, because each node's shutdown (its DDS participant, its guarded child) takes a
    few tenths of a second that need not add up.
    """
    processes = list(processes)
    for signum, wait in ((signal.SIGINT, grace[0]), (signal.SIGTERM, grace[1])):
        running = [process for process in processes if process.poll() is None]
        for process in running:
            process.send_signal(signum)
        deadline = time.monotonic() + wait
        for process in running:
            try:
                process.wait(max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                pass
    for process in processes:
        if process.poll() is None:
            process.kill()
    return [process.wait(5.0) for process in processes]


#: The nodes that run at ``SCHED_BATCH`` when placed (:func:`place_process`): the lock-step's.
BATCH_NODES = ("inverter_plant", "hinf_controller")


def place_process(cpus: set[int], batch: bool = False) -> None:
    """Put the calling process on `cpus` and, if `batch`, at ``SCHED_BATCH`` (a ``preexec_fn``:
    every thread the program makes inherits both).

    ``SCHED_BATCH`` is a fair policy as ``SCHED_OTHER`` (same nice value, same share of the
    CPU) whose threads do not preempt the running one when they wake; no privilege is needed.
    A system that refuses it (e.g. a seccomp filter) leaves the default policy.
    """
    os.sched_setaffinity(0, cpus)
    if batch:
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass


def cpu_placement(pin: bool = True) -> dict[str, set[int]] | None:
    """CPUs of the node processes: the plant and the controller on one, the scenario on the rest.

    Returns
    -------
    dict or None
        Node name to CPU set; None when `pin` is false or fewer than two CPUs are available.
    """
    cpus = sorted(os.sched_getaffinity(0))
    if not pin or len(cpus) < 2:
        return None
    ring, rest = {cpus[-1]}, set(cpus[:-1])
    return {"inverter_plant": ring, "hinf_controller": ring, "scenario_runner": rest}


def run_processes(
    experiment: str,
    report_dir: str,
    timeout: float,
    params_dir: Path,
    env: dict[str, str],
    placement: dict[str, set[int]] | None = None,
    loaded: Experiment | None = None,
    command_started: float = 0.0,
) -> int:
    """The three nodes as separate processes; returns the exit code (see the module).

    `placement` (see `cpu_placement`) sets each process's CPUs (and the policy of
    `BATCH_NODES`) before it starts, so that every thread it creates inherits them. `loaded`
    (the validated experiment) lets a report be written from the scenario's spool if the
    scenario process dies. `command_started` is the command's start
    (:func:`scenario_overrides`).
    """
    processes: dict[str, subprocess.Popen] = {}
    started: dict[str, float] = {}
    dead: list[str] = []
    reported: set[str] = set()
    batch: list[bool] = []  # whether each of BATCH_NODES got the policy
    numerics = False  # whether the scenario's report children compute (see scenario_prelude)
    try:
        for name, module, params in NODES:
            overrides = None
            prelude = ""
            if name == "scenario_runner":
                overrides = scenario_overrides(experiment, report_dir, timeout, command_started)
                # Looked up once the plant and the controller are starting (about 0.1 s).
                numerics = children_compute(loaded)
                prelude = scenario_prelude(numerics)
            elif name == "hinf_controller":
                overrides = {k: json.dumps(v) for k, v in CONTROLLER_OVERRIDES.items()}
            cpus = (placement or {}).get(name)
            pin = None
            if cpus is not None:
                pin = functools.partial(place_process, cpus, batch=name in BATCH_NODES)
            processes[name] = subprocess.Popen(
                node_command(module, params_dir / params, overrides, prelude),
                env=env,
                preexec_fn=pin,
            )
            started[name] = time.monotonic()
            if pin is not None and name in BATCH_NODES:
                batch.append(_scheduler(processes[name].pid) == getattr(os, "SCHED_BATCH", -1))
            print(f"run_experiment: {name} pid {processes[name].pid}", file=sys.stderr)
        scenario = processes["scenario_runner"]
        scenario_exit = ExitWatch(scenario)
        deadline = time.monotonic() + timeout + START_MARGIN
        stop_at = None
        interrupted = None
        loop_nodes = ("inverter_plant", "hinf_controller")
        released = False  # the scenario needs nothing more from the loop's two nodes
        while scenario.poll() is None:
            now = time.monotonic()
            if now > deadline and interrupted is None:
                interrupted = f"the scenario did not end within {timeout + START_MARGIN:g} s"
                stop_at = now
            if not released and Path(report_dir, NODES_DONE_NAME).exists():
                # They end while the scenario makes the report; their exits are no deaths.
                released = True
                for name in loop_nodes:
                    if processes[name].poll() is None:
                        processes[name].send_signal(signal.SIGINT)
            for name in loop_nodes:
                process = processes[name]
                code = process.poll()
                if code is not None and name not in reported and not released:
                    reported.add(name)
                    death = describe_exit(name, process.pid, code, now - started[name])
                    dead.append(death)
                    print(
                        f"run_experiment: {death}; the scenario gets up to "
                        f"{NODE_DEATH_GRACE:g} s to end by itself",
                        file=sys.stderr,
                    )
                    if stop_at is None:
                        stop_at = now + NODE_DEATH_GRACE
            if stop_at is not None and not interrupted and _final_event_written(report_dir):
                stop_at = None  # the final event is in: the report is being written
            if stop_at is not None and now >= stop_at:
                reason = interrupted or f"{dead[0]}; the scenario did not end by itself"
                print(f"run_experiment: {reason}; stopping the scenario", file=sys.stderr)
                stop_process(scenario, SCENARIO_STOP_GRACE)  # SIGINT: it writes its report
                interrupted = interrupted or reason
                break
            scenario_exit.wait(0.1)  # returns as soon as the scenario has ended
        scenario_exit.close()
        code = scenario.returncode
        report = Path(report_dir, "metrics.json").is_file()
        if (code is not None and code < 0) or not Path(report_dir, "summary.md").is_file():
            death = describe_exit("scenario_runner", scenario.pid, code)
            dead.append(death)
            print(f"run_experiment: {death}", file=sys.stderr)
            report = _report_from_spool(report_dir, loaded, death)
            code = EXIT_SCENARIO_DIED
        if report:
            from scenario_runner.report_notes import add_note, note_dead_process

            for death in dead:
                note_dead_process(report_dir, death)
            if interrupted:
                add_note(report_dir, f"run_experiment stopped the scenario: {interrupted}")
            if placement:
                note = _placement_note(placement, bool(batch) and all(batch), numerics)
                add_note(report_dir, note)
        return 4 if interrupted and code in (0, 3) else code
    except KeyboardInterrupt:
        scenario = processes.get("scenario_runner")
        if scenario is not None:
            stop_process(scenario, SCENARIO_STOP_GRACE)  # SIGINT: it writes its report
        return EXIT_INTERRUPTED
    finally:
        stop_processes(processes.values())


class ExitWatch:
    """Waits for a child process to end and returns as soon as it has: through a pidfd where
    the system has them (Linux 5.3), since ``Popen.wait(timeout)`` polls with sleeps of up to
    50 ms (the command's exit would come up to that late)."""

    def __init__(self, process: subprocess.Popen):
        self.process = process
        try:
            self._fd = os.pidfd_open(process.pid)
        except (AttributeError, OSError):  # an older system: Popen's polling
            self._fd = None

    def wait(self, timeout: float) -> bool:
        """Wait up to `timeout` s; whether the process has ended (it is then reaped)."""
        if self._fd is not None:
            ready, _, _ = select.select([self._fd], [], [], timeout)
            if ready:
                self.close()
        else:
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        return self.process.poll() is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _final_event_written(report_dir: str) -> bool:
    """Whether the scenario received the plant's final event (it is writing its report)."""
    # Imported only when a node died: the command's normal path loads no rclpy, whose import
    # would take CPU from the three nodes' start-up.
    from scenario_runner.scenario_node import FINAL_EVENT_NAME

    return Path(report_dir, FINAL_EVENT_NAME).exists()


def _report_from_spool(report_dir: str, experiment: Experiment | None, death: str) -> bool:
    """The report of a run whose scenario process died, from its spool; True if written."""
    from scenario_runner.scenario_node import SPOOL_NAME, report_from_spool

    spool = Path(report_dir, SPOOL_NAME)
    if experiment is None:
        return False
    report_from_spool(report_dir, experiment, spool, f"{death} during the run")
    print(f"report: {report_dir} (written by run_experiment)", file=sys.stderr)
    return True


def _scheduler(pid: int) -> int | None:
    """The scheduling policy of process `pid`'s main thread; None if it cannot be read."""
    try:
        return os.sched_getscheduler(pid)
    except OSError:
        return None


def _placement_note(placement: dict[str, set[int]], batch: bool, lent: bool) -> str:
    def cpus(name: str) -> str:
        return ", ".join(str(c) for c in sorted(placement[name]))

    policy = "SCHED_BATCH" if batch else "the default policy (SCHED_BATCH was refused)"
    return (
        f"the plant and the controller ran on CPU {cpus('inverter_plant')} at {policy}, the "
        f"scenario on CPU {cpus('scenario_runner')} ("
        + (
            f"on CPU {cpus('inverter_plant')} until the design was made, its report's "
            "forkserver importing python-control alone; "
            if lent
            else ""
        )
        + "run_experiment --no-pin lets the scheduler place them)"
    )


def run_composed(
    experiment: str,
    report_dir: str,
    timeout: float,
    params_dir: Path,
    started: float = 0.0,
    loaded: Experiment | None = None,
) -> int:
    """The three node classes in this process under one executor; returns the exit code
    (`loaded` as for :func:`run_processes`).

    The plant hands each lock-step measurement to the controller in process
    (`PlantNode.serve_controller_in_process`): no DDS delivery on the lock-step path, the
    sample topics still published while something subscribes to them.
    """
    os.environ.update(ros_environment(params_dir=params_dir))
    from scenario_runner.report_children import start_early

    start_early(children_compute(loaded))  # its imports go on beside rclpy's and the nodes'
    import rclpy
    from rclpy.parameter import Parameter

    from hinf_controller.controller_node import ControllerNode
    from inverter_plant.node_runtime import freeze_startup_objects, init_ros, make_executor
    from inverter_plant.plant_node import PlantNode
    from scenario_runner.scenario_node import ScenarioNode, run_with_executor

    args = ["run_experiment", "--ros-args"]
    for _, _, params in NODES:
        args += ["--params-file", str(params_dir / params)]
    stop = init_ros(args)
    nodes = []
    try:
        plant = PlantNode()
        controller = ControllerNode(
            parameter_overrides=[Parameter(k, value=v) for k, v in CONTROLLER_OVERRIDES.items()]
        )
        nodes += [plant, controller]
        plant.serve_controller_in_process(controller)
        scenario = ScenarioNode(
            parameter_overrides=[
                Parameter("experiment", value=experiment),
                Parameter("report_dir", value=report_dir),
                Parameter("run_timeout", value=float(timeout)),
                Parameter("command_started", value=float(started)),
            ]
        )
        nodes.append(scenario)
        freeze_startup_objects()
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        outcome = run_with_executor(scenario, executor, stop)
        for node in nodes:
            executor.remove_node(node)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    print(f"{outcome.status}{': ' + outcome.reason if outcome.reason else ''}")
    if scenario.report_path is not None:
        print(f"report: {scenario.report_path}")
    return outcome.exit_code


def main(argv: list[str] | None = None) -> int:
    """The command (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="run_experiment",
        description="Run an experiment through the inverter_plant, hinf_controller and "
        "scenario_runner ROS 2 nodes and write its report.",
    )
    parser.add_argument(
        "experiment", nargs="?", default=DEFAULT_EXPERIMENT, help="name or YAML file"
    )
    parser.add_argument("--report-dir", help="default: reports/<experiment>-<timestamp>")
    parser.add_argument("--composed", action="store_true", help="all three nodes in this process")
    parser.add_argument(
        "--no-pin",
        action="store_true",
        help="do not run the plant and the controller on one CPU (separate processes only)",
    )
    parser.add_argument(
        "--timeout", type=float, default=600.0, help="wall seconds for the run (default 600)"
    )
    parser.add_argument("--params-dir", help="folder of plant.yaml, controller.yaml, ...")
    args = parser.parse_args(argv)
    # The report's wall times start here: at this process's start (when run as the command).
    started = process_started() if argv is None else time.time()
    try:
        params_dir = find_params_dir(args.params_dir)
    except FileNotFoundError as exc:
        parser.error(str(exc))
    try:  # before any process starts
        loaded = load_experiment(args.experiment)
    except ExperimentError as exc:
        print(f"run_experiment: {exc}", file=sys.stderr)
        return EXIT_USAGE
    report_dir = str(Path(args.report_dir or default_report_dir(args.experiment)).resolve())
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main_thread else None
    try:
        if args.composed:
            code = run_composed(
                args.experiment, report_dir, args.timeout, params_dir, started, loaded
            )
        else:
            env = ros_environment(params_dir=params_dir)
            placement = cpu_placement(not args.no_pin)
            code = run_processes(
                args.experiment,
                report_dir,
                args.timeout,
                params_dir,
                env,
                placement,
                loaded,
                started,
            )
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    if not Path(report_dir, "summary.md").is_file():
        print(f"run_experiment: no report was written (expected in {report_dir})", file=sys.stderr)
        code = code or 4
    return code


def _interrupt(signum, frame):
    raise KeyboardInterrupt  # SIGTERM as SIGINT: the scenario is stopped, its report written


if __name__ == "__main__":
    sys.exit(main())
