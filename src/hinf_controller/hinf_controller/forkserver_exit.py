"""Imported by the forkserver of :mod:`hinf_controller.guard` only: it ends without teardown.

The forkserver outlives the process that started it until that process is gone; it then
leaves through ``SystemExit``, and an interpreter that loaded python-control, SciPy and
matplotlib takes about 0.3 s to tear down (measured: 0.27-0.29 s from its caller's exit to
the end of the output pipes it inherited, 0.02 s with this module). A command whose output
is read to its end (a benchmark, ``$(...)``, CI) waits that long. The server holds no file,
connection or child worth a clean teardown (its children are separate processes that end
with ``os._exit`` anyway), so at exit it flushes its standard streams and leaves at once.

It also turns the cyclic garbage collector off in the server, before its other imports:
importing python-control, SciPy and matplotlib runs about 300 collections, 0.2 s of the
server's 2.3 s of imports, measured, which every design in a new process waits for. The server
only forks after that; each child freezes what it inherited (none of it is garbage it could
free: it was all kept) and turns collection back on (:func:`hinf_controller.guard._serve`).

Anywhere else it does nothing: it acts only when the forkserver's preload imports it (the
import runs inside :func:`multiprocessing.forkserver.main`). A process that skipped its own
teardown would also lose its exit status (``os._exit(0)``): pytest's ``--doctest-modules``
imports every module of the packages, and the test command then exited 0 with a failed test.
"""

from __future__ import annotations

import atexit
import gc
import os
import sys
from multiprocessing import forkserver


def _leave() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):  # closed or replaced
            pass
    os._exit(0)


def _imported_by_the_forkserver() -> bool:
    """Whether this import runs inside the forkserver's preload."""
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code is forkserver.main.__code__:
            return True
        frame = frame.f_back
    return False


if _imported_by_the_forkserver():
    gc.disable()
    # Registered first (the server imports this module before the others): atexit runs its
    # functions last-registered first, so the others' exit functions still run before it.
    atexit.register(_leave)
