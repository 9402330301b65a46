"""A node process's runtime: executors, a bounded spin loop, signal handling, ``run_node``."""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import Executor
from rclpy.task import Future

#: Executors ``make_executor`` knows.
EXECUTORS = ("events", "single")


def make_executor(kind: str | None = None, context=None):
    """An rclpy executor: ``"events"`` (rclpy.experimental.EventsExecutor) or ``"single"``.

    The EventsExecutor is about twice as fast on the lock-step path here (see
    benchmarks/bench_lockstep.py); it runs neither guard conditions nor coroutine callbacks,
    which none of the nodes use.

    Parameters
    ----------
    kind : str, optional
        Default: the environment variable ``INVERTER_EXECUTOR``, else ``"events"``.
    """
    kind = kind or os.environ.get("INVERTER_EXECUTOR", "events")
    if kind not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # an rclpy without it
            kind = "single"
        else:
            return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def spin_until(
    executor,
    done: Callable[[], bool],
    timeout: float | None,
    step: float = 0.05,
    wake: Future | None = None,
) -> bool:
    """Spin an executor until ``done()`` or the timeout (wall seconds; None: no limit).

    ``spin_once`` with a short timeout is used rather than ``spin``: rclpy's EventsExecutor
    does not return from ``spin`` on SIGINT here, and a bounded loop always ends.
    With the EventsExecutor each round runs every event for up to `step` seconds
    (``spin_until_future_complete`` on a future that never completes), so ``done()`` is seen
    at most `step` seconds late; or at once if `wake`, an rclpy ``Future`` that another
    thread completes when ``done()`` becomes true, is given (the EventsExecutor returns
    within a millisecond of its completion, measured).

    Returns
    -------
    bool
        ``done()`` at the end.
    """

    deadline = None if timeout is None else time.monotonic() + timeout
    context = getattr(executor, "context", None)
    # rclpy's EventsExecutor (C++, not an rclpy.executors.Executor) runs one event per
    # spin_once; with a future that never completes, spin_until_future_complete runs every
    # event for up to `step` seconds in one call, which saves a Python round per event.
    slices = not isinstance(executor, Executor) and hasattr(executor, "spin_until_future_complete")
    never = (wake or Future()) if slices else None
    while not done():
        if deadline is not None and time.monotonic() >= deadline:
            break
        if context is not None and not context.ok():
            break
        if context is None and not rclpy.ok():
            break
        if slices:
            wait = step if deadline is None else min(step, max(deadline - time.monotonic(), 1e-3))
            executor.spin_until_future_complete(never, timeout_sec=wait)
        else:
            executor.spin_once(timeout_sec=step)
    return done()


def init_ros(args: list[str] | None = None) -> threading.Event:
    """``rclpy.init`` for a node process, with SIGINT and SIGTERM setting the returned event.

    rclpy's own signal handlers are not installed: a KeyboardInterrupt raised while the
    EventsExecutor runs a callback reaches its C++ code and aborts the process. Instead the
    handlers only set the event, and the process's spin loop (:func:`spin_until`, which
    returns every 50 ms) ends cleanly. Call it from the main thread.
    """
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def request_stop(signum, frame):
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, request_stop)
    return stop


def freeze_startup_objects() -> None:
    """Keep the objects made so far (modules, nodes) out of later garbage collections.

    A full collection traverses every tracked object: with numpy, scipy, python-control and
    rclpy loaded it stalls the lock-step loop each time one runs. After ``gc.freeze()`` it only
    traverses what was made since (the README's benchmark section has the measured effect).
    Call it once the nodes are built.
    """
    gc.freeze()


def run_node(make_node: Callable[[], Any], name: str, args: list[str] | None = None) -> int:
    """A node's process: build it, spin it until SIGINT or SIGTERM, shut down cleanly.

    Parameters
    ----------
    make_node : callable
        Builds the node; a ``ValueError`` (invalid parameters) ends the process with code 2.
    name : str
        For the error message.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``).

    Returns
    -------
    int
        The process's exit code.
    """
    stop = init_ros(args)
    try:
        node = make_node()
    except ValueError as exc:
        print(f"{name}: invalid parameters: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    freeze_startup_objects()
    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until(executor, stop.is_set, None)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
