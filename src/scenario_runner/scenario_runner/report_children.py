"""The forkserver of the scenario's report children, started as early as its process can.

The scenario node computes parts of its report in child processes beside the run: the
design, its figures and THD repeats (``scenario_node._ReportAhead``) and the robustness
analysis (:class:`scenario_runner.report_robustness.RobustnessJob`). They fork from one
forkserver a process (:mod:`hinf_controller.guard`), which imports python-control and the
report's modules once: about 1.5 s of one CPU, and on a cold cache the controller's design,
the first thing the run waits for, comes after it.

The node starts that server when its run begins (:func:`start_report_server`), after its
own imports and node (0.5-0.8 s). ``run_experiment`` has the scenario process start it
first thing (:func:`start_early`), so that the server's imports overlap those and the other
nodes' start-up instead of following them; with python-control, on a CPU of its own: the
scenario process starts up on the plant's and the controller's CPU and comes back once the
design is made (:func:`return_cpus`). Both decide its imports alike: python-control
only when the robustness analysis is not in the reports' cache (:func:`cached_analysis`; a
warm run's children only draw and read). This module imports neither rclpy nor
python-control.
"""

from __future__ import annotations

import os

from hinf_controller.guard import process_threads, start_forkserver

#: What every report child runs (the robustness analysis's module as well: whichever child
#: starts first, the server imports the same).
REPORT_MODULES = (
    "scenario_runner.report",
    "scenario_runner.run_figures",
    "scenario_runner.report_robustness",
)
#: What only a child that computes needs (its figures use python-control).
NUMERIC_MODULES = ("scenario_runner.figures",)


def report_preload(numerics: bool) -> tuple[str, ...]:
    """The modules the report children's forkserver imports (besides python-control, with
    `numerics`)."""
    return REPORT_MODULES + (NUMERIC_MODULES if numerics else ())


def command_cpus() -> set[int] | None:
    """The CPUs the command may use (its process's, the parent of this one); None if unknown.

    ``run_experiment`` keeps one CPU for the plant and the controller and gives the scenario
    the others; until the run starts, and once it is over, the report's children may use
    that one too.
    """
    try:
        return os.sched_getaffinity(os.getppid())
    except OSError:
        return None


def start_report_server(numerics: bool, cpus: set[int] | None = None) -> bool:
    """Start the report children's forkserver, unless it runs (returns at once); False if
    it could not start (the first child's own start then fails, and the report says why).

    Parameters
    ----------
    numerics : bool
        Whether the children compute (the server imports python-control): False when the
        reports' cache holds the robustness analysis.
    cpus : set of int, optional
        The server's CPUs (its children's until they are moved): default this process's.
    """
    try:
        start_forkserver(report_preload(numerics), numerics=numerics, cpus=cpus)
    except Exception:  # noqa: BLE001 - a child's start reports it, in the report
        return False
    return True


def cached_analysis(experiment) -> dict | None:
    """The experiment's robustness analysis as the reports' cache holds it, or None (read
    without python-control: see :func:`scenario_runner.report_robustness.cached_robustness`)."""
    from scenario_runner import report_cache
    from scenario_runner.report_robustness import cached_robustness

    folder = report_cache.cache_dir()
    if folder is None:
        return None
    return cached_robustness(experiment.controller.as_dict(), str(folder))


#: This process's own CPUs while it runs on the others (:func:`start_early`), else None.
_lent_from: set[int] | None = None


def start_early(numerics: bool) -> bool:
    """Start the report children's forkserver (:func:`start_report_server`) before this
    process's other imports, on this process's CPUs; False if it could not.

    With `numerics` the server then has those CPUs to itself: this process moves to the
    command's other CPUs (the plant's and the controller's, which start up there too) until
    :func:`return_cpus`. On a cold cache the run waits for the design, which waits for the
    server's imports: beside the three nodes' start-ups they got half a CPU (measured,
    session 17: the run started 0.43 s sooner in the median of 10 alternated pairs). Without
    (a warm cache) nothing waits for them, and this process stays (measured: the command was
    0.25 s longer with it moved too).
    """
    global _lent_from
    own = os.sched_getaffinity(0)
    started = start_report_server(numerics, own)
    others = (command_cpus() or set()) - own
    if started and numerics and others:
        try:
            os.sched_setaffinity(0, others)
        except OSError:
            return started
        _lent_from = own
    return started


def return_cpus() -> None:
    """Put every thread of this process back on its own CPUs after :func:`start_early`
    moved it (the report's children and the run use them); nothing if it did not."""
    global _lent_from
    if _lent_from is None:
        return
    for thread in process_threads(os.getpid()):
        try:
            os.sched_setaffinity(thread, _lent_from)
        except OSError:  # a thread that ended meanwhile
            pass
    _lent_from = None
