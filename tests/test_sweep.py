"""The sweep engine on a real dask cluster: a ``dask scheduler`` and two ``dask worker``
processes on 127.0.0.1, each ended by its pid. Results equal the serial run, a hanging
evaluation is killed after its time limit while the sweep goes on, the cache answers a rerun."""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import pytest
import sweep_evaluations as ev
from distributed import Client, get_task_stream
from ros_helpers import wait_until

from hinf_controller.guard import ComputationFailed, call_with_timeout
from scenario_runner import study
from scenario_runner.point_cache import PointCache
from scenario_runner.progress import SweepProgress
from scenario_runner.run_experiment import stop_process
from scenario_runner.sweep import Sweep, SweepError

TESTS = Path(__file__).resolve().parent
DASK = str(Path(sys.executable).with_name("dask"))
#: Bounds of the waits; generous because the 2 cores are shared with other work.
START_TIMEOUT = 240.0
#: The time limit of the hanging-evaluation test, s.
LIMIT = 20.0


def without_timing(record):
    return {k: v for k, v in record.items() if k not in ("elapsed_s", "cached")}


def study_lines():
    """Two lines of the study (no Table I runs): 8 points, so two chains, and 3 points."""
    lines = {}
    for name, parameter, values in (
        ("wd", "wd_pole", (10.0, 31.6, 100.0, 316.0, 1000.0, 3147.0, 1e4, 3.16e4)),
        ("wu", "wu_gain", (1e-3, 1e-2, 1e-1)),
    ):
        lines[name] = [
            study.make_point(parameter, v, line=name, simulate_run=False) for v in values
        ]
    return lines


def gone(pid: int) -> bool:
    """No such process, or only a zombie left."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].startswith("Z")
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True


def descendants(pid: int) -> list[int]:
    """The processes below ``pid`` (from /proc), children first."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = [], [pid]
    while frontier:
        below = [child for child, parent in parents.items() if parent in frontier]
        found += below
        frontier = below
    return found


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    """A ``dask scheduler`` and two ``dask worker`` processes (one thread each) on 127.0.0.1.

    The workers run under a nanny with ``distributed.worker.daemon`` False (so they may start
    the guard's child processes) and find ``sweep_evaluations`` on their PYTHONPATH.
    """
    directory = tmp_path_factory.mktemp("dask")
    scheduler_file = directory / "scheduler.json"
    env = dict(os.environ)
    env.update(
        OPENBLAS_NUM_THREADS="1",
        DASK_DISTRIBUTED__WORKER__DAEMON="False",
        PYTHONPATH=os.pathsep.join(filter(None, [str(TESTS), env.get("PYTHONPATH")])),
    )
    started: list[tuple[subprocess.Popen, object]] = []

    def start(name, arguments):
        log = open(directory / f"{name}.log", "w")  # noqa: SIM115 - closed at teardown
        process = subprocess.Popen(
            [DASK, *arguments], env=env, stdout=log, stderr=subprocess.STDOUT, cwd=directory
        )
        started.append((process, log))
        return process

    try:
        start(
            "scheduler",
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--dashboard-address",
                "127.0.0.1:0",
                "--scheduler-file",
                str(scheduler_file),
            ],
        )
        assert wait_until(scheduler_file.exists, START_TIMEOUT, 0.2), "no scheduler file"
        assert wait_until(lambda: "address" in scheduler_file.read_text(), 10, 0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for k in range(2):
            start(
                f"worker{k}",
                [
                    "worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--host",
                    "127.0.0.1",
                    "--dashboard-address",
                    "127.0.0.1:0",
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--name",
                    f"worker{k}",
                    "--local-directory",
                    str(directory / f"worker{k}"),
                ],
            )
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT)
        yield address
    finally:
        # Each process by its pid, the workers first; the worker processes their nannies
        # started must be gone with them.
        children = [pid for process, _ in started for pid in descendants(process.pid)]
        for process, log in reversed(started):
            stop_process(process)
            log.close()
        for pid in children:
            if not wait_until(lambda pid=pid: gone(pid), 20, 0.1):
                os.kill(pid, 9)
                pytest.fail(f"process {pid} outlived its dask worker and was killed")


@pytest.mark.processes
def test_a_sweep_on_a_scheduler_with_two_workers_equals_the_serial_run(scheduler_address):
    lines = study_lines()
    serial = study.StudyRunner(None, workers=0).run_lines(lines)
    with study.StudyRunner(None, timeout=120, scheduler=scheduler_address) as runner:
        assert runner.workers == 2
        with get_task_stream(client=runner.sweep.client()) as stream:
            distributed_records = runner.run_lines(lines)
        assert runner.computed == 11
    for name in lines:
        assert len(serial[name]) == len(distributed_records[name]) == len(lines[name])
        assert [without_timing(r) for r in serial[name]] == [
            without_timing(r) for r in distributed_records[name]
        ]
    assert all(r["status"] == "ok" for rs in serial.values() for r in rs)
    # Seeds pass along a chain and not across chains.
    wd = serial["wd"]
    assert wd[1]["seed_gamma"] == wd[0]["gamma_sb10ad"]
    assert wd[study.CHUNK_SIZE]["seed_gamma"] is None
    # Both workers took part.
    assert len({task["worker"] for task in stream.data}) == 2


@pytest.mark.processes
def test_a_hanging_evaluation_is_killed_and_reported_while_the_sweep_goes_on(
    scheduler_address, tmp_path
):
    pid_file = tmp_path / "hanging.pid"
    chains = [
        [{"x": 1.0}, {"x": 2.0, "hang": True, "pid_file": str(pid_file)}, {"x": 3.0}],
        [{"x": 10.0}, {"x": 20.0}],
    ]
    # The limit leaves room for a loaded machine: the other points take milliseconds.
    with Sweep(scheduler=scheduler_address, timeout=LIMIT) as sweep:
        records = sweep.map_chains(ev.doubled, chains, ev.carry_doubled)
        reasons = [r.get("reason") for rs in records for r in rs]
        hung = records[0][1]
        assert hung["status"] == "failed", reasons
        assert hung["reason"] == f"doubled did not finish within {LIMIT:g} s and was stopped"
        # The chain goes on after the failure, seeded from the last record that had a seed.
        assert [r["status"] for r in records[0]] == ["ok", "failed", "ok"], reasons
        assert records[0][2]["doubled"] == 6.0 and records[0][2]["seed"] == 2.0
        assert [r["seed"] for r in records[1]] == [None, 20.0]
        # The hanging child was killed (it had started: it wrote its pid) and a new child
        # computed the next point.
        pid = int(pid_file.read_text())
        assert wait_until(lambda: gone(pid), 10, 0.1)
        assert records[0][2]["pid"] != pid
        # An evaluation that raises is a failed record too, with the exception's type.
        failed = sweep.map(ev.raises, [{"x": 1.0}])[0]
        assert failed["status"] == "failed"
        assert failed["reason"] == "ValueError: no value for 1.0"
        assert sweep.computed == 6


@pytest.mark.processes
def test_the_cache_answers_a_rerun_without_a_cluster_and_an_extended_one_computes_the_new_point(
    scheduler_address, tmp_path
):
    cache_dir = tmp_path / "cache"
    chain = [{"x": 1.0}, {"x": 2.0}, {"x": 4.0}]

    def key(point):
        return {"x": point["x"]}

    with Sweep(scheduler=scheduler_address, cache=PointCache(cache_dir)) as first:
        computed = first.map_chains(ev.doubled, [chain], ev.carry_doubled, key=key)[0]
    assert first.computed == 3 and not any(r["cached"] for r in computed)
    # A new run (a new process would see the same files): every point from the cache, and
    # no connection made at all.
    rerun = Sweep(scheduler="tcp://127.0.0.1:1", cache=PointCache(cache_dir))
    again = rerun.map_chains(ev.doubled, [chain], ev.carry_doubled, key=key)[0]
    assert rerun.computed == 0 and rerun.cache.hits == 3 and rerun._client is None
    assert all(r["cached"] for r in again)
    assert [{**r, "cached": False} for r in again] == computed
    # A point added in the middle: only it is computed, seeded from the cached one before it,
    # and the cached point after it keeps its stored record.
    extended = [chain[0], chain[1], {"x": 3.0}, chain[2]]
    with Sweep(scheduler=scheduler_address, cache=PointCache(cache_dir)) as third:
        records = third.map_chains(ev.doubled, [extended], ev.carry_doubled, key=key)[0]
    assert third.computed == 1
    assert [r["cached"] for r in records] == [True, True, False, True]
    assert records[2]["doubled"] == 6.0 and records[2]["seed"] == 4.0


@pytest.mark.processes
def test_a_point_in_two_chains_gets_the_record_of_its_first_occurrence_as_in_serial(
    scheduler_address, tmp_path
):
    """x=4 ends the first chain and starts the second: the serial run computes it in the first
    chain (seeded) and the second takes it from the cache; on the cluster the second chain
    gets there first and must wait for it rather than compute it unseeded."""
    chains = [[{"x": 1.0}, {"x": 2.0}, {"x": 3.0}, {"x": 4.0}], [{"x": 4.0}, {"x": 5.0}]]

    def key(point):
        return {"x": point["x"]}

    def run(**where):
        with Sweep(cache=PointCache(tmp_path / str(where)), **where) as sweep:
            records = sweep.map_chains(ev.doubled, chains, ev.carry_doubled, key=key)
        assert sweep.computed == 5
        return [[{k: v for k, v in r.items() if k != "pid"} for r in rs] for rs in records]

    serial = run(workers=0)
    assert serial[0][3]["seed"] == 6.0 and serial[1][0] == {**serial[0][3], "cached": True}
    assert serial[1][1]["seed"] == 8.0
    assert run(scheduler=scheduler_address) == serial


@pytest.mark.processes
def test_a_study_point_over_its_time_limit_is_recorded_as_failed_and_not_cached(
    scheduler_address, tmp_path
):
    points = study_lines()["wu"][:2]
    with study.StudyRunner(PointCache(tmp_path), timeout=1e-3, scheduler=scheduler_address) as r:
        records = r.run_lines({"wu": points})["wu"]
        single = r.evaluate_many([(points[0], 3.5)])[0]
    for record in (*records, single):
        assert record["status"] == "failed" and "did not finish within 0.001 s" in record["reason"]
        assert record["simulated"] is False and not record["cached"]
    assert single["seed_gamma"] == 3.5
    assert len(PointCache(tmp_path)) == 0  # a rerun tries them again


@pytest.mark.processes
def test_the_study_cache_survives_a_distributed_run(scheduler_address, tmp_path):
    lines = {"wd": study_lines()["wd"][:3]}
    with study.StudyRunner(PointCache(tmp_path), scheduler=scheduler_address) as runner:
        first = runner.run_lines(lines)["wd"]
    rerun = study.StudyRunner(PointCache(tmp_path), workers=0)
    second = rerun.run_lines(lines)["wd"]
    assert rerun.computed == 0 and all(r["cached"] for r in second)
    assert [without_timing(r) for r in second] == [without_timing(r) for r in first]


def test_no_scheduler_at_the_address_is_a_clear_error():
    with pytest.raises(SweepError, match="no dask scheduler at tcp://127.0.0.1:1"):
        with Sweep(scheduler="tcp://127.0.0.1:1") as sweep:
            sweep.map(ev.doubled, [{"x": 1.0}])


def test_a_daemonic_process_refuses_to_start_the_guarded_child_with_a_clear_error(monkeypatch):
    monkeypatch.setitem(multiprocessing.current_process()._config, "daemon", True)
    with pytest.raises(ComputationFailed, match="DASK_DISTRIBUTED__WORKER__DAEMON") as caught:
        call_with_timeout(abs, (-1,), timeout=30)
    assert caught.value.exception_type == "DaemonicProcess"


def test_a_serial_sweep_keeps_the_order_and_reports_failures():
    with Sweep(workers=0) as sweep:
        records = sweep.map(ev.doubled, [{"x": 3.0}, {"x": 1.0}], seeds=[7, 8])
        assert [(r["doubled"], r["seed"]) for r in records] == [(6.0, 7), (2.0, 8)]
        assert records[0]["pid"] == os.getpid()  # in this process
        assert sweep.map(ev.raises, [{"x": 2.0}])[0]["reason"] == "ValueError: no value for 2.0"
        with pytest.raises(ValueError, match="2 points but 1 seeds"):
            sweep.map(ev.doubled, [{"x": 1.0}, {"x": 2.0}], seeds=[1])


def test_progress_shows_on_a_terminal_and_is_quiet_otherwise(capsys):
    import io

    terminal = io.StringIO()
    progress = SweepProgress(terminal, enabled=True)
    with Sweep(workers=0, progress=progress) as sweep:
        sweep.map(ev.doubled, [{"x": 1.0}, {"x": 2.0}], label="doubling")
    progress.close()
    shown = terminal.getvalue()
    assert "doubling" in shown and "2/2" in shown and shown.endswith("\n")
    with Sweep(workers=0) as sweep:  # the default: on only when stderr is a terminal
        sweep.map(ev.doubled, [{"x": 1.0}])
    assert capsys.readouterr().err == ""


def test_bandwidth_study_takes_either_workers_or_a_scheduler(capsys):
    with pytest.raises(SystemExit):
        study.main(["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"])
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        study.main(["--workers", "-1"])
    assert "--workers must be 0 or more" in capsys.readouterr().err
