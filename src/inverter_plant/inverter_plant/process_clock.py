"""When this process started, on the wall clock: the origin of a command's start-up timing.

``run_experiment`` reports the whole command from its launch (summary.md's wall times); each
node process's share starts when the kernel started the process, before the interpreter
imported anything, which only ``/proc/self/stat`` knows.
"""

from __future__ import annotations

import os
import time

_IMPORTED = time.time()

#: A process that started more than this many seconds before this module was imported ran
#: something else first and then executed this program (a shell running its last command in
#: its own process, ``exec``): the kernel's start is the shell's fork, not this launch.
EXEC_GAP = 10.0


def process_started() -> float:
    """Wall time (``time.time()`` seconds) at which this process started.

    From the process's start in ``/proc/self/stat`` (clock ticks after boot) and the machine's
    uptime; where that is not available (not Linux), or is more than :data:`EXEC_GAP` s
    before this module was imported (measured: ``bash -c "bash tools/setup.sh &&
    run_experiment"`` runs the command in the shell's process, whose start was 13 s before,
    the set-up's time), the time this module was imported.

    Examples
    --------
    >>> import time
    >>> 0 <= time.time() - process_started() < 3600
    True
    """
    try:
        with open("/proc/self/stat") as handle:
            # The command name (field 2) may hold spaces: count the fields after its ")".
            fields = handle.read().rpartition(")")[2].split()
        with open("/proc/uptime") as handle:
            uptime = float(handle.read().split()[0])
        ticks = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return _IMPORTED
    age = uptime - int(fields[19]) / ticks  # field 22 of the line: starttime
    started = time.time() - max(age, 0.0)
    return _IMPORTED if _IMPORTED - started > EXEC_GAP else started
