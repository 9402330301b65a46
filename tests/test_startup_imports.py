"""What the command's and the nodes' start-up import: no python-control (it costs about 2 s
of CPU with the scipy.signal and matplotlib it pulls in), and state-space systems still
pickle wherever they are made."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import REPO


def _modules_loaded(script: str) -> set[str]:
    """The top-level modules a fresh interpreter has loaded after `script`."""
    done = subprocess.run(
        [sys.executable, "-c", script + "\nimport sys\nprint(' '.join(sys.modules))\n"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return {name.split(".")[0] for name in done.stdout.split()}


def test_validating_an_experiment_and_building_its_plant_import_no_python_control():
    loaded = _modules_loaded(
        "from scenario_runner.experiment import load_experiment\n"
        "from scenario_runner.scenario_node import stream_layout, plant_parameters_of\n"
        "experiment = load_experiment('grid_forming_case_iv')\n"
        "experiment.build_plant(); stream_layout(experiment, 'run'); "
        "plant_parameters_of(experiment)\n"
        "load_experiment('lcl_grid_following').build_plant()\n"
        "load_experiment('dc_l_filter_pi').build_plant()\n"
    )
    assert "control" not in loaded and "matplotlib" not in loaded
    assert "scenario_runner" in loaded and "rclpy" in loaded


def test_the_commands_validation_and_the_scenarios_stream_layout_import_no_scipy():
    # scipy.linalg is about 0.3 s of CPU on the command's critical path (its start-up, before
    # any node starts): checking every shipped experiment file, laying out the recorded
    # streams and making the plant node's parameters need none of it; building a plant (its
    # ZOH) does.
    loaded = _modules_loaded(
        "from scenario_runner.experiment import experiment_names, load_experiment\n"
        "from scenario_runner.scenario_node import plant_parameters_of, stream_layout\n"
        "experiments = [load_experiment(name) for name in experiment_names()]\n"
        "for experiment in experiments: stream_layout(experiment, 'run')\n"
        "for experiment in experiments: plant_parameters_of(experiment)\n"
        "assert any(e.implementation.nonlinear_load != 'none' for e in experiments)\n"
    )
    assert "scipy" not in loaded
    assert "scipy" in _modules_loaded(
        "from scenario_runner.experiment import load_experiment\n"
        "load_experiment('grid_forming_case_iv').build_plant()\n"
    )


def test_the_node_modules_import_no_python_control():
    loaded = _modules_loaded(
        "import scenario_runner.run_experiment, inverter_plant.plant_node, "
        "hinf_controller.controller_node, scenario_runner.scenario_node"
    )
    assert "control" not in loaded and "matplotlib" not in loaded


def test_the_controller_nodes_synthesis_loads_no_python_control_in_the_node_process():
    # The synthesis child returns the design's record (plain arrays), not python-control
    # systems, so the controller node receives a design without loading python-control.
    loaded = _modules_loaded(
        "import os; os.environ['INVERTER_REPORT_CACHE'] = 'none'\n"
        "from hinf_controller.config import ControllerConfig\n"
        "from hinf_controller.design_cache import cached_design\n"
        "record, _ = cached_design(ControllerConfig())\n"
        "assert record.source == 'synthesis' and record.discrete['A'].shape[0] > 0\n"
        "record.discrete_controller()\n"
    )
    assert "control" not in loaded and "slycot" not in loaded
    assert "hinf_controller" in loaded


def _prepared_run(folder: str):
    """(In a child) the case IV run's preparation, recording and robustness analysis."""
    from hinf_controller.design import design_controller
    from scenario_runner.closed_loop import simulate
    from scenario_runner.experiment import load_experiment
    from scenario_runner.report import prepare_report
    from scenario_runner.report_robustness import report_robustness

    experiment = load_experiment("grid_forming_case_iv")
    design = design_controller(experiment.controller)
    return (
        prepare_report(experiment, folder),
        simulate(experiment, design),
        report_robustness(experiment.controller.as_dict(), None),
        design.summary(),
    )


def test_the_scenario_writes_a_prepared_report_without_python_control(tmp_path):
    # What the report's children send back (preparation, robustness) holds no python-control
    # system, and writing the report from them loads none (1.4 s of CPU after a run).
    loaded = _modules_loaded(
        "import os; os.environ['INVERTER_REPORT_CACHE'] = 'none'\n"
        "from hinf_controller.guard import call_with_timeout\n"
        "from scenario_runner.experiment import load_experiment\n"
        "from scenario_runner.outcome import FINISHED, RunOutcome\n"
        "from scenario_runner.report import write_report\n"
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from test_startup_imports import _prepared_run\n"
        f"folder = {str(tmp_path)!r}\n"
        "prepared, recording, robustness, design = call_with_timeout(\n"
        "    _prepared_run, (folder,), timeout=300)\n"
        "experiment = load_experiment('grid_forming_case_iv')\n"
        "outcome = RunOutcome(FINISHED, design=design)\n"
        "write_report(folder, experiment, recording, outcome, prepared=prepared,\n"
        "             robustness=robustness)\n"
    )
    assert "control" not in loaded and "matplotlib" not in loaded
    page = (tmp_path / "report.md").read_text()
    assert "figures/controller.png" in page and "gamma" in page


def test_the_plant_models_system_is_made_on_first_use():
    from inverter_plant.models import grid_forming_plant
    from inverter_plant.parameters import LclParameters

    model = grid_forming_plant(LclParameters())
    assert "system" not in vars(model)  # not made yet
    system = model.system
    assert model.system is system  # made once
    np.testing.assert_array_equal(system.A, model.matrices.A)
    assert tuple(system.input_labels) == model.input_names
    assert tuple(system.output_labels) == model.output_names
    assert tuple(system.state_labels) == model.state_names


def test_a_statespace_pickles_after_guard_was_imported_before_python_control():
    script = (
        "import pickle\n"
        "import hinf_controller.guard\n"
        "import sys; assert 'control' not in sys.modules\n"
        "from hinf_controller.design import plant_loop\n"
        "from hinf_controller.config import ControllerConfig\n"
        "system = plant_loop(ControllerConfig())\n"
        "again = pickle.loads(pickle.dumps(system))\n"
        "assert (again.A == system.A).all() and again.input_labels == system.input_labels\n"
        "print('ok')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert done.stdout.strip() == "ok", done.stderr


def test_a_statespace_pickles_in_this_process():
    from hinf_controller.config import ControllerConfig
    from hinf_controller.design import plant_loop

    system = plant_loop(ControllerConfig())
    again = pickle.loads(pickle.dumps(system))
    np.testing.assert_array_equal(again.B, system.B)


def _fill_report_cache(folder: str) -> None:
    """(In a child) what a cold run of case IV keeps in the cache `folder`: its design, the
    report's preparation and its robustness analysis."""
    from hinf_controller import design_cache
    from hinf_controller.design import design_controller
    from scenario_runner.experiment import load_experiment
    from scenario_runner.report import prepare_report
    from scenario_runner.report_robustness import report_robustness

    experiment = load_experiment("grid_forming_case_iv")
    design = design_controller(experiment.controller)
    design_cache.store(design_cache.record_of(design), experiment.controller, folder)
    prepare_report(experiment, Path(folder) / "cold_report", folder)
    report_robustness(experiment.controller.as_dict(), folder)


def test_a_warm_scenario_reads_its_report_parts_without_python_control(tmp_path):
    # A warm run's scenario reads the preparation and the analysis from the reports' cache
    # itself (the analysis's key from the design cache's record), so that it starts no
    # child that imports python-control only to read them.
    from hinf_controller.guard import call_with_timeout

    cache = tmp_path / "cache"
    call_with_timeout(_fill_report_cache, (str(cache),), timeout=300)
    loaded = _modules_loaded(
        f"import os; os.environ['INVERTER_REPORT_CACHE'] = {str(cache)!r}\n"
        "from scenario_runner.experiment import load_experiment\n"
        "from scenario_runner.scenario_node import _cached_report\n"
        "experiment = load_experiment('grid_forming_case_iv')\n"
        f"prepared, robustness = _cached_report(experiment, {str(tmp_path / 'warm')!r})\n"
        "assert prepared is not None and robustness is not None, (prepared, robustness)\n"
        # run_experiment's own lookup: the scenario's forkserver then imports no python-control
        "from scenario_runner.run_experiment import children_compute\n"
        "assert children_compute(experiment) is False\n"
        "assert robustness['cached']['folder'] == os.environ['INVERTER_REPORT_CACHE']\n"
        "assert 0 < robustness['margin_lower'] < 1, robustness\n"
    )
    assert "control" not in loaded and "matplotlib" not in loaded
    assert (tmp_path / "warm" / "figures" / "controller.png").is_file()


_LIGHT_CHILD_SCRIPT = """
import os
from hinf_controller.guard import GuardedProcess
with GuardedProcess(numerics={numerics}) as guarded:
    pid = guarded.call(os.getpid, (), timeout=60)
    print("slycot" in open(f"/proc/{{pid}}/maps").read())
"""


@pytest.mark.parametrize("numerics", [True, False])
def test_a_guarded_child_without_numerics_loads_no_slycot(numerics):
    # slycot's Fortran library is mapped into a process that imported it (python-control's
    # own modules are not files mapped, so its SLICOT wrapper stands for the preload).
    done = subprocess.run(
        [sys.executable, "-c", _LIGHT_CHILD_SCRIPT.format(numerics=numerics)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert done.stdout.strip() == str(numerics)


_SERVER_EXIT_SCRIPT = """
import os, sys
from hinf_controller.guard import GuardedProcess

LOADED = "'hinf_controller.forkserver_exit' in __import__('sys').modules"
with GuardedProcess(numerics=False) as guarded:
    server = guarded.call(os.getppid, (), timeout=60)
    in_server = guarded.call(eval, (LOADED,), timeout=60)
print(server, in_server, eval(LOADED))
"""


def test_the_forkserver_alone_ends_without_teardown_and_its_output_closes():
    """The forkserver (the child's parent) imports `hinf_controller.forkserver_exit`, its
    caller does not; it ends once its caller has, and the output it inherited closes."""
    from ros_helpers import wait_until

    done = subprocess.run(  # returns at the end of the output: the server's copy closed too
        [sys.executable, "-c", _SERVER_EXIT_SCRIPT],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    server, in_server, in_caller = done.stdout.split()
    assert (in_server, in_caller) == ("True", "False"), done.stdout

    def gone() -> bool:
        try:
            with open(f"/proc/{server}/stat") as stat:
                return stat.read().rsplit(")", 1)[1].split()[0] == "Z"
        except OSError:
            return True

    assert wait_until(gone, 10), f"forkserver {server} still running"


def test_forkserver_exit_does_nothing_outside_the_forkserver():
    """Imported by any other process it keeps that process's exit status and garbage
    collector (it would otherwise leave with ``os._exit(0)``)."""
    script = "import gc, sys, hinf_controller.forkserver_exit; print(gc.isenabled()); sys.exit(3)"
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert (done.returncode, done.stdout.strip()) == (3, "True"), done


def test_the_test_command_fails_when_a_test_fails(tmp_path):
    """pytest with the project's options (``--doctest-modules`` imports every module of the
    packages, forkserver_exit too) exits 1 on a failed test: CI reads that status."""
    failing = tmp_path / "test_fails.py"
    failing.write_text("def test_fails():\n    assert False\n")
    module = REPO / "src/hinf_controller/hinf_controller/forkserver_exit.py"
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
    command += ["-c", str(REPO / "pyproject.toml"), "--rootdir", str(REPO), str(failing)]
    done = subprocess.run(
        [*command, str(module)], capture_output=True, text=True, timeout=120, cwd=REPO
    )
    assert done.returncode == 1, done.stdout + done.stderr
    assert "1 failed" in done.stdout, done.stdout


_COLLECTION_SCRIPT = """
import gc
from hinf_controller.guard import GuardedProcess

with GuardedProcess(numerics=False) as guarded:
    enabled = guarded.call(gc.isenabled, (), timeout=60)
    frozen = guarded.call(gc.get_freeze_count, (), timeout=60)
print(enabled, frozen, gc.isenabled())
"""


def test_a_guarded_child_collects_garbage_and_keeps_what_it_inherited_out_of_it():
    """The forkserver imports without collections; its child freezes what it inherited (the
    server's imports) and collects again; the caller is untouched."""
    done = subprocess.run(
        [sys.executable, "-c", _COLLECTION_SCRIPT],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    enabled, frozen, in_caller = done.stdout.split()
    assert (enabled, in_caller) == ("True", "True"), done.stdout
    assert int(frozen) > 1000, done.stdout  # the modules the server had imported


_PROBE_NODE = """
import sys

PROBE_MARKER = True


def main_module_ran_again():
    return getattr(sys.modules["__main__"], "PROBE_MARKER", False)


def main():
    from hinf_controller.guard import GuardedProcess

    with GuardedProcess(numerics=False) as guarded:
        print(guarded.call(main_module_ran_again, (), timeout=60))
    return 0


if __name__ == "__main__":
    sys.exit(main())
"""


def test_a_node_process_guarded_child_does_not_run_the_node_module_again(tmp_path):
    """`run_experiment`'s node command leaves the forkserver's child no main module to run
    again; ``python -m`` would (the whole node and its imports, in every child)."""
    import os

    from scenario_runner.run_experiment import node_command

    (tmp_path / "probe_node.py").write_text(_PROBE_NODE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    outputs = []
    for command in (
        node_command("probe_node", tmp_path / "params.yaml"),
        [sys.executable, "-m", "probe_node"],
    ):
        done = subprocess.run(
            command, env=env, capture_output=True, text=True, timeout=120, check=True
        )
        outputs.append(done.stdout.strip())
    assert outputs == ["False", "True"]


_EARLY_PROBE_NODE = """
import multiprocessing.forkserver as forkserver
import os
import sys

# At this module's import (the node's), the prelude has started the forkserver already.
SERVER_AT_IMPORT = forkserver._forkserver._forkserver_pid


def main():
    from hinf_controller.guard import GuardedProcess

    with GuardedProcess(numerics=True) as guarded:  # started without numerics: none there
        parent = guarded.call(os.getppid, (), timeout=60)
        pid = guarded.call(os.getpid, (), timeout=60)
        slycot = "slycot" in open(f"/proc/{pid}/maps").read()
    print(SERVER_AT_IMPORT, parent, slycot)
    return 0
"""


def test_the_scenarios_prelude_starts_its_forkserver_before_the_node_module_is_imported(
    tmp_path,
):
    """`run_experiment`'s scenario command starts the report children's forkserver before it
    imports the node module; the children fork from that server, with its imports (here
    none of python-control's, as for a warm run, though the child asks for them)."""
    import os

    from scenario_runner.run_experiment import node_command, scenario_prelude

    (tmp_path / "early_probe_node.py").write_text(_EARLY_PROBE_NODE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    command = node_command(
        "early_probe_node", tmp_path / "params.yaml", None, scenario_prelude(False)
    )
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120, check=True)
    server_at_import, parent, slycot = done.stdout.split()
    assert server_at_import != "None" and server_at_import == parent, done.stdout
    assert slycot == "False"


def test_start_forkserver_returns_before_the_servers_imports_and_its_children_use_them():
    """`start_forkserver` does not wait for the server's imports (python-control's here, more
    than a second of CPU); a child started later forks from that server with them loaded."""
    script = """
import time
import multiprocessing.forkserver as forkserver
from hinf_controller.guard import GuardedProcess, start_forkserver

t = time.perf_counter()
start_forkserver(numerics=True)
started = time.perf_counter() - t
server = forkserver._forkserver._forkserver_pid
PROBE = "__import__('os').getppid(), 'control' in __import__('sys').modules"
t = time.perf_counter()
with GuardedProcess(numerics=False) as guarded:
    parent, loaded = guarded.call(eval, (PROBE,), timeout=120)
first_call = time.perf_counter() - t
print(started < first_call, server == parent, loaded)
"""
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=180, check=True
    )
    assert done.stdout.split() == ["True", "True", "True"], done.stdout + done.stderr


def test_a_report_server_that_cannot_start_is_reported_not_raised(monkeypatch):
    """The scenario's run goes on (its report children's start then fails and the report
    says why): neither the prelude's start nor the node's raises."""
    from scenario_runner import report_children

    def refuse(*args, **kwargs):
        raise OSError("no processes left")

    monkeypatch.setattr(report_children, "start_forkserver", refuse)
    assert report_children.start_early(True) is False
    assert report_children.start_report_server(False, None) is False


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_prelude_leaves_the_forkserver_its_cpus_until_they_are_returned():
    """Started on one of its parent's CPUs, the scenario's prelude starts the report's
    forkserver there and moves the process to the parent's other CPUs while the server
    imports python-control; `return_cpus` puts every thread back, one started meanwhile
    too. Without python-control to import, the process stays."""
    script = """
import os, threading
import multiprocessing.forkserver as forkserver
from scenario_runner import report_children

own = os.sched_getaffinity(0)
report_children.start_early(True)
server = os.sched_getaffinity(forkserver._forkserver._forkserver_pid)
lent = os.sched_getaffinity(0)
release = threading.Event()
worker = threading.Thread(target=release.wait)
worker.start()
report_children.return_cpus()
back = os.sched_getaffinity(0), os.sched_getaffinity(worker.native_id)
release.set()
worker.join()
print(sorted(own), sorted(server), sorted(lent), sorted(back[0]), sorted(back[1]))
"""
    cpus = sorted(os.sched_getaffinity(0))
    first, rest = str([cpus[0]]), str(cpus[1:])
    for numerics, lent in ((True, rest), (False, first)):
        done = subprocess.run(
            [sys.executable, "-c", script.replace("start_early(True)", f"start_early({numerics})")],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
            preexec_fn=lambda: os.sched_setaffinity(0, {cpus[0]}),
        )
        assert done.stdout.strip() == " ".join([first, first, lent, first, first]), done.stdout
