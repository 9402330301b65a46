"""Evaluation functions for the sweep-engine tests, importable by dask workers by name.

The workers of the tests' clusters import this module from ``tests/`` (on their PYTHONPATH,
or on ``sys.path`` inherited by a local cluster's spawned workers).
"""

from __future__ import annotations

import os
import time


def doubled(point: dict, seed):
    """``2 x`` with the seed it was given and the process that computed it; a point with
    ``hang`` writes its pid to ``point["pid_file"]`` and sleeps far beyond any test's limit."""
    if point.get("hang"):
        with open(point["pid_file"], "w") as stream:
            stream.write(str(os.getpid()))
        time.sleep(3600)
    return {
        "status": "ok",
        "x": point["x"],
        "doubled": 2 * point["x"],
        "seed": seed,
        "pid": os.getpid(),
    }


def raises(point: dict, seed):
    """Fails like a bug in an evaluation would."""
    raise ValueError(f"no value for {point['x']}")


def carry_doubled(record: dict, seed):
    """The next seed along a chain: the last computed ``doubled``, kept over failures."""
    return record.get("doubled", seed)
