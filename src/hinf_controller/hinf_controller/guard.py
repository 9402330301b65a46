"""Run a computation in a child process with a time limit.

A synthesis must never hang its caller: python-control's issues #152 and #596 report
``hinfsyn`` calls that run for a very long time, and ``mixsyn`` with a zero ``D12`` was seen
here never to return. SLICOT runs in Fortran and cannot be interrupted from Python, so the only
reliable bound is a separate process that is killed when its time is up.

The child comes from a ``forkserver``: forking the server (which has imported nothing of the
caller) is cheap and safe even when the caller runs rclpy's threads, which a plain ``fork`` of
the caller would not be.
"""

from __future__ import annotations

import copyreg
import multiprocessing
import os
import traceback
from collections.abc import Callable
from typing import Any

import control


def _rebuild_statespace(A, B, C, D, dt, inputs, outputs, states, name):
    return control.ss(A, B, C, D, dt, inputs=inputs, outputs=outputs, states=states, name=name)


def _reduce_statespace(sys: control.StateSpace):
    return _rebuild_statespace, (
        sys.A,
        sys.B,
        sys.C,
        sys.D,
        sys.dt,
        sys.input_labels,
        sys.output_labels,
        sys.state_labels,
        sys.name,
    )


# python-control's StateSpace holds lambdas and does not pickle; results crossing the process
# boundary carry state-space systems, so they travel as their matrices and signal names.
copyreg.pickle(control.StateSpace, _reduce_statespace)


class ComputationTimeout(RuntimeError):
    """The child process did not finish within its time limit and was killed."""


class ComputationFailed(RuntimeError):
    """The child process raised; the message carries the child's exception and type."""

    def __init__(self, message: str, exception_type: str):
        super().__init__(message)
        self.exception_type = exception_type


def _child(connection, function, args, kwargs):
    try:
        try:
            answer = ("ok", function(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - everything goes back to the parent
            detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            answer = ("error", (type(exc).__name__, str(exc) or detail))
        connection.send(answer)
    except (BrokenPipeError, EOFError):
        pass  # the caller has gone (stopped, or gave up waiting): nobody to answer
    finally:
        connection.close()


def _context():
    # The matrices are small (tens of states): a multi-threaded BLAS only adds contention, and
    # on this project's 2-core machines it made SB10AD 10-50 times slower under load.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["control", "slycot", "scipy.linalg"])
    return context


def call_with_timeout(
    function: Callable[..., Any], args: tuple = (), kwargs: dict | None = None, timeout: float = 60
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

    Returns
    -------
    The function's return value.

    Raises
    ------
    ComputationTimeout
        When the time limit passed; the child has been killed.
    ComputationFailed
        When the function raised, or the child died without an answer.

    Examples
    --------
    >>> import math
    >>> call_with_timeout(math.sqrt, (16.0,), timeout=30)
    4.0
    """
    context = _context()
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(sender, function, args, kwargs or {}))
    process.start()
    sender.close()
    try:
        if not receiver.poll(timeout):
            raise ComputationTimeout(
                f"{getattr(function, '__name__', function)} did not finish within {timeout:g} s "
                "and was stopped"
            )
        try:
            status, payload = receiver.recv()
        except EOFError as exc:
            process.join(5)
            raise ComputationFailed(
                f"the computation process died (exit code {process.exitcode})", "ProcessDied"
            ) from exc
    finally:
        # A child that answered is exiting on its own: let it, and kill only one that hangs.
        process.join(1.0)
        if process.is_alive():
            process.kill()
        process.join(5)
        receiver.close()
    if status == "error":
        exception_type, message = payload
        raise ComputationFailed(message, exception_type)
    return payload
