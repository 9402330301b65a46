"""Run a computation in a child process with a time limit.

A synthesis must never hang its caller: python-control's issues #152 and #596 report
``hinfsyn`` calls that run for a very long time, and ``mixsyn`` with a zero ``D12`` was seen
here never to return. SLICOT runs in Fortran and cannot be interrupted from Python, so the only
reliable bound is a separate process that is killed when its time is up.

The child comes from a ``forkserver``: forking the server (which has imported nothing of the
caller) is cheap and safe even when the caller runs rclpy's threads, which a plain ``fork`` of
the caller would not be. The server imports python-control, slycot, scipy.linalg (unless
started with ``numerics=False``) and the module of the first function it runs (and
``preload``), once per calling process, so a child starts with them loaded. It also imports
:mod:`hinf_controller.forkserver_exit` first, so that it imports the rest without garbage
collections and ends without an interpreter's teardown once its caller has gone (it holds the
caller's output streams until it ends).

A daemonic process may not have children (``multiprocessing`` refuses): a dask worker started
by a nanny is daemonic unless dask's ``distributed.worker.daemon`` setting is False
(``DASK_DISTRIBUTED__WORKER__DAEMON=False``); :mod:`scenario_runner.sweep` sets it for the
clusters it starts and checks it on the ones it joins.
"""

from __future__ import annotations

import copyreg
import gc
import multiprocessing
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from multiprocessing import forkserver
from typing import Any


def _rebuild_statespace(A, B, C, D, dt, inputs, outputs, states, name):
    import control

    register_statespace_pickling()  # this process may pass it on (a dask worker's result)
    return control.ss(A, B, C, D, dt, inputs=inputs, outputs=outputs, states=states, name=name)


def _reduce_statespace(system):
    return _rebuild_statespace, (
        system.A,
        system.B,
        system.C,
        system.D,
        system.dt,
        system.input_labels,
        system.output_labels,
        system.state_labels,
        system.name,
    )


def register_statespace_pickling() -> None:
    """Let ``control.StateSpace`` pickle (imports python-control; idempotent).

    python-control's StateSpace holds lambdas and does not pickle; results crossing the
    process boundary carry state-space systems, so they travel as their matrices and signal
    names. Registered when python-control is loaded before this module, in every child, when
    a system is rebuilt, before a call is sent, and by the modules that make systems
    (:mod:`hinf_controller.design`); this module itself does not import python-control, so
    a process that only starts children (the scenario node) does not load it.
    """
    import control

    copyreg.pickle(control.StateSpace, _reduce_statespace)


if "control" in sys.modules:
    register_statespace_pickling()


#: What every child starts with (the forkserver imports them once).
PRELOAD = ("control", "slycot", "scipy.linalg")


class ComputationTimeout(RuntimeError):
    """The child process did not finish within its time limit and was killed."""


class ComputationFailed(RuntimeError):
    """The child process raised; the message carries the child's exception and type."""

    def __init__(self, message: str, exception_type: str):
        super().__init__(message)
        self.exception_type = exception_type


def _serve(connection, niceness: int = 0) -> None:
    """The child: run the calls that arrive until told to stop or the caller has gone."""
    # The forkserver collects no garbage (hinf_controller.forkserver_exit): what came from it
    # stays out of this process's collections, which run again.
    gc.freeze()
    gc.enable()
    if niceness > os.getpriority(os.PRIO_PROCESS, 0):  # raising it needs no privilege
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    if "control" in sys.modules:  # preloaded (unless the server was started without it)
        register_statespace_pickling()
    while True:
        try:
            message = connection.recv()
        except (EOFError, OSError):
            return  # the caller has gone
        if message is None:
            return
        function, args, kwargs = message
        try:
            answer = ("ok", function(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent
            detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            answer = ("error", (type(exc).__name__, str(exc) or detail))
        try:
            try:
                connection.send(answer)
            except (BrokenPipeError, EOFError):
                raise
            except Exception as exc:  # noqa: BLE001 - e.g. a result that does not pickle
                reason = f"the result cannot be sent: {exc}"
                connection.send(("error", (type(exc).__name__, reason)))
        except (BrokenPipeError, EOFError, OSError):
            return  # the caller has gone (stopped, or gave up waiting): nobody to answer


def process_threads(pid: int) -> list[int]:
    """The thread ids of process `pid`, its main thread first (Linux sets nice values and
    CPUs per thread: a thread the child started before keeps its own otherwise)."""
    try:
        others = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
    except OSError:
        others = []
    return [pid, *others]


def _context():
    # The forkserver inherits this process's environment: one BLAS thread (this package's
    # __init__ set it: inverter_plant.blas_threads).
    return multiprocessing.get_context("forkserver")


def start_forkserver(
    preload: Sequence[str] = (),
    numerics: bool = True,
    cpus: set[int] | None = None,
    function: Callable | None = None,
) -> None:
    """Start this process's forkserver now, unless it runs: returns at once, the server
    imports its modules while this process goes on.

    The children of :class:`GuardedProcess` fork from it; it starts once per process, with
    the modules asked for by the first call (this one, or a child's start). A process that
    knows early which children it will need starts it before its own imports, so that the
    server's (python-control's: about 1.5 s of one CPU) overlap them.

    Parameters
    ----------
    preload, numerics, cpus
        As for :class:`GuardedProcess`.
    function : callable, optional
        The first function a child will run: its module is imported too.
    """
    module = getattr(function, "__module__", None)
    modules = [
        "hinf_controller.forkserver_exit",  # first: the server ends without teardown
        *(PRELOAD if numerics else ()),
        *([module] if module and module != "__main__" else []),
        *preload,
    ]
    _context().set_forkserver_preload(list(dict.fromkeys(modules)))
    # A forkserver started now inherits the CPUs of this thread (Linux: per thread).
    previous = os.sched_getaffinity(0) if cpus else None
    try:
        if previous is not None:
            os.sched_setaffinity(0, cpus)
        forkserver.ensure_running()
    finally:
        if previous is not None:
            os.sched_setaffinity(0, previous)


class GuardedProcess:
    """A child process that runs calls one at a time, each with a time limit.

    The child is started at the first call and kept for the next ones (its imports and caches
    stay warm); a call that overruns its limit, or a child that dies, ends it, and the next
    call starts a new one. :func:`call_with_timeout` is one call on a new child.

    Parameters
    ----------
    preload : sequence of str
        Further modules for the forkserver to import when this process starts it (it starts
        once per process, with the modules asked for then; the called function's module and
        :data:`PRELOAD` are always among them).
    numerics : bool
        Whether the forkserver, if this call starts it, imports :data:`PRELOAD` (python-control
        and the rest: about 1.5 s of CPU); False for a process whose children only draw or
        read (a call that needs them then imports them in its child).
    niceness : int
        The child's nice value when it starts, if above this process's (background work that
        must not take a CPU from this process's own: up to 19); :meth:`set_niceness` changes
        it later.
    cpus : set of int, optional
        The CPUs of the child, and of the forkserver if this call starts it (the server's
        imports then use them too); default: this process's. :meth:`set_cpus` changes them.

    Examples
    --------
    >>> import math
    >>> with GuardedProcess() as guarded:
    ...     guarded.call(math.sqrt, (16.0,), timeout=30), guarded.call(math.sqrt, (9.0,))
    (4.0, 3.0)
    """

    def __init__(
        self,
        preload: Sequence[str] = (),
        niceness: int = 0,
        cpus: set[int] | None = None,
        numerics: bool = True,
    ):
        self.preload = tuple(preload)
        self.numerics = bool(numerics)
        self.niceness = int(niceness)
        self.cpus = None if cpus is None else set(cpus)
        self._process = None
        self._connection = None

    def __enter__(self) -> GuardedProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        """Start the child now, if it is not running (its forkserver's imports come first,
        which this waits for): a call then finds it ready."""
        if self._process is None or not self._process.is_alive():
            self.kill()
            self._start(None)

    def _start(self, function) -> None:
        if multiprocessing.current_process().daemon:
            raise ComputationFailed(
                "this process is daemonic and may not start the child process that bounds the "
                "computation's time (a dask worker: set distributed.worker.daemon to False, "
                "e.g. DASK_DISTRIBUTED__WORKER__DAEMON=False)",
                "DaemonicProcess",
            )
        context = _context()
        parent, child = context.Pipe()
        process = context.Process(target=_serve, args=(child, self.niceness))
        try:
            start_forkserver(self.preload, self.numerics, self.cpus, function)
            process.start()
        except Exception as exc:  # nothing started: nothing to stop later
            parent.close()
            child.close()
            raise ComputationFailed(
                f"the computation process could not start: {type(exc).__name__}: {exc}",
                "StartFailed",
            ) from exc
        self._process = process
        child.close()
        self._connection = parent
        if self.cpus:  # a forkserver started earlier may have had other CPUs
            self.set_cpus(self.cpus)

    def call(
        self,
        function: Callable[..., Any],
        args: tuple = (),
        kwargs: dict | None = None,
        timeout: float = 60,
    ) -> Any:
        """Call ``function(*args, **kwargs)`` in the child; arguments as for
        :func:`call_with_timeout`, which documents the result and the errors."""
        if self._process is None or not self._process.is_alive():
            self.kill()
            self._start(function)
        if "control" in sys.modules:  # the arguments may hold systems
            register_statespace_pickling()
        try:
            self._connection.send((function, args, kwargs or {}))
        except (BrokenPipeError, EOFError, OSError) as exc:
            code = self._process.exitcode
            self.kill()
            raise ComputationFailed(
                f"the computation process died (exit code {code})", "ProcessDied"
            ) from exc
        if not self._connection.poll(timeout):
            self.kill()
            raise ComputationTimeout(
                f"{getattr(function, '__name__', function)} did not finish within {timeout:g} s "
                "and was stopped"
            )
        try:
            status, payload = self._connection.recv()
        except (EOFError, OSError) as exc:
            self._process.join(5)
            code = self._process.exitcode
            self.kill()
            raise ComputationFailed(
                f"the computation process died (exit code {code})", "ProcessDied"
            ) from exc
        if status == "error":
            exception_type, message = payload
            raise ComputationFailed(message, exception_type)
        return payload

    @property
    def pid(self) -> int | None:
        """The child's process id while it is alive (e.g. to move it to other CPUs), else None."""
        process = self._process
        return process.pid if process is not None and process.is_alive() else None

    def set_niceness(self, niceness: int) -> bool:
        """Set the running child's nice value (and that of a child started later); False if
        the system refused (lowering it needs ``CAP_SYS_NICE``) or there is no child."""
        self.niceness = int(niceness)
        pid = self.pid
        if pid is None:
            return False
        try:
            for thread in process_threads(pid):
                os.setpriority(os.PRIO_PROCESS, thread, self.niceness)
        except OSError:
            return False
        return True

    def set_cpus(self, cpus: set[int]) -> bool:
        """Run the child (and one started later) on `cpus`; False if the system refused
        (CPUs this process may not use) or there is no child."""
        self.cpus = set(cpus)
        pid = self.pid
        if pid is None:
            return False
        try:
            for thread in process_threads(pid):
                os.sched_setaffinity(thread, self.cpus)
        except OSError:  # gone, or CPUs this process may not use: stay
            return False
        return True

    def release(self, cpus: set[int] | None = None) -> None:
        """Let the child run as this process does: at its nice value (when the system allows
        lowering it) and, given `cpus`, on those CPUs; no child: a later one starts so."""
        self.set_niceness(os.getpriority(os.PRIO_PROCESS, 0))
        if cpus is not None:
            self.set_cpus(cpus)

    def kill(self) -> None:
        """End the child now (if there is one) and reap it."""
        if self._process is not None:
            if self._process.is_alive():
                self._process.kill()
            self._process.join(5)
            self._process = None
        if self._connection is not None:
            self._connection.close()
            self._connection = None

    def close(self) -> None:
        """Let the child exit (it is killed if it has not within 1 s)."""
        if self._process is not None and self._process.is_alive():
            try:
                self._connection.send(None)
            except (BrokenPipeError, EOFError, OSError):
                pass
            self._process.join(1.0)
        self.kill()


def call_with_timeout(
    function: Callable[..., Any],
    args: tuple = (),
    kwargs: dict | None = None,
    timeout: float = 60,
    preload: Sequence[str] = (),
) -> Any:
    """Call ``function(*args, **kwargs)`` in a child process and return its result.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled by reference).
    args, kwargs
        Its arguments; they and the result must be picklable.
    timeout : float
        Seconds before the child is killed.
    preload : sequence of str
        As for :class:`GuardedProcess`.

    Returns
    -------
    The function's return value.

    Raises
    ------
    ComputationTimeout
        When the time limit passed; the child has been killed.
    ComputationFailed
        When the function raised, or the child died without an answer, or this process is
        daemonic and may not start one (``exception_type`` ``"DaemonicProcess"``).

    Examples
    --------
    >>> import math
    >>> call_with_timeout(math.sqrt, (16.0,), timeout=30)
    4.0
    """
    with GuardedProcess(preload) as guarded:
        return guarded.call(function, args, kwargs, timeout)
