"""On-disk cache of finished study points, keyed by a hash of everything a point depends on.

A point of the bandwidth study is a full :class:`hinf_controller.config.ControllerConfig` plus
how it is designed (continuous synthesis discretized afterwards, direct discrete synthesis, a
classical law) and whether the Table I run is simulated. :func:`point_key` hashes all of it,
together with :data:`CACHE_VERSION`, so a rerun or an extended sweep finds every point it has
already computed and recomputes nothing; changing any setting of a point, or the evaluation
itself (bump the version), gives a new key.

Each point is one JSON file ``<directory>/<key[:2]>/<key>.json``, written to a temporary file
and renamed, so concurrent writers and an interrupted run never leave a half-written entry.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from inverter_plant.serialization import json_safe

#: Part of every key: bump it when the evaluation of a point changes what it records.
CACHE_VERSION = 4  # 3: records carry the operating-set check; 4: sampled_* keys (were impl_*)


def point_key(point: dict) -> str:
    """SHA-256 of a point's full description (canonical JSON) and :data:`CACHE_VERSION`.

    Examples
    --------
    >>> point_key({"a": 1, "b": [2.0]}) == point_key({"b": [2.0], "a": 1})
    True
    >>> point_key({"a": 1}) == point_key({"a": 1.5})
    False
    """
    text = json.dumps(
        {"version": CACHE_VERSION, "point": json_safe(point)}, sort_keys=True, allow_nan=False
    )
    return hashlib.sha256(text.encode()).hexdigest()


class PointCache:
    """Finished points on disk; ``None`` as directory keeps nothing (every lookup misses).

    Attributes
    ----------
    hits, misses, writes : int
        Counts since the cache was opened (for the progress line and the tests).
    """

    def __init__(self, directory: str | Path | None):
        self.directory = Path(directory) if directory is not None else None
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.misses = 0
        self.writes = 0

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / key[:2] / f"{key}.json"

    def get(self, point: dict) -> dict | None:
        """The stored record of a point, or None (also for an unreadable entry)."""
        if self.directory is None:
            self.misses += 1
            return None
        path = self._path(point_key(point))
        try:
            entry = json.loads(path.read_text())
        except (OSError, ValueError):
            self.misses += 1
            return None
        self.hits += 1
        return entry["record"]

    def put(self, point: dict, record: dict) -> None:
        """Store a point's record (atomically)."""
        if self.directory is None:
            return
        key = point_key(point)
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        entry = {"key": key, "version": CACHE_VERSION, "point": point, "record": record}
        text = json.dumps(json_safe(entry), sort_keys=True, allow_nan=False)
        handle, temporary = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(handle, "w") as stream:
                stream.write(text)
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        self.writes += 1

    def __len__(self) -> int:
        if self.directory is None:
            return 0
        return sum(1 for _ in self.directory.glob("*/*.json"))
