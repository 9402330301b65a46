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
CACHE_VERSION = 5
# 3: records carry the operating-set check; 4: sampled_* keys (were impl_*); 5: the SB10AD
# assumption check finds invariant zeros on the balanced compound matrix (version 4 refused
# some syntheses for zeros that are not there: case IV's paper formulation with Wd = 1e9/(s+1e9)).
#: Older versions whose records :meth:`PointCache.get` still reads, renamed to this version's
#: keys: 4, 3 (``impl_*`` for ``sampled_*``) and 2 (also without the operating-set check, which
#: :class:`scenario_runner.study.runner.StudyRunner` adds from the re-made controller). Only
#: their completed points: a failure an older version recorded may be one a later version no
#: longer makes, so it is computed again.
LEGACY_VERSIONS = (4, 3, 2)


def _renamed(record: dict) -> dict:
    """A version 2-3 record with this version's names (``impl_x`` is ``sampled_x``)."""
    return {(f"sampled_{k[5:]}" if k.startswith("impl_") else k): v for k, v in record.items()}


def point_key(point: dict, version: int = CACHE_VERSION) -> str:
    """SHA-256 of a point's full description (canonical JSON) and :data:`CACHE_VERSION`.

    Examples
    --------
    >>> point_key({"a": 1, "b": [2.0]}) == point_key({"b": [2.0], "a": 1})
    True
    >>> point_key({"a": 1}) == point_key({"a": 1.5})
    False
    """
    text = json.dumps(
        {"version": version, "point": json_safe(point)}, sort_keys=True, allow_nan=False
    )
    return hashlib.sha256(text.encode()).hexdigest()


class PointCache:
    """Finished points on disk; ``None`` as directory keeps nothing (every lookup misses).

    Attributes
    ----------
    hits, misses, writes : int
        Counts since the cache was opened (for the progress line and the tests).
    legacy_hits : int
        Of the hits, records found under an older version's key.
    """

    def __init__(self, directory: str | Path | None):
        self.directory = Path(directory) if directory is not None else None
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        self.hits = 0
        self.legacy_hits = 0
        self.misses = 0
        self.writes = 0

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / key[:2] / f"{key}.json"

    def _read(self, key: str) -> dict | None:
        try:
            return json.loads(self._path(key).read_text())["record"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def get(self, point: dict) -> dict | None:
        """The stored record of a point, or None (also for an unreadable entry).

        A point stored only by an older version (:data:`LEGACY_VERSIONS`) is found as well,
        unless its record is a failure (``status`` other than ``ok``), its record renamed to
        this version's keys and marked ``cache_version``; it is not rewritten here (whoever
        completes it stores it with :meth:`put`).
        """
        if self.directory is None:
            self.misses += 1
            return None
        record = self._read(point_key(point))
        if record is None:
            for version in LEGACY_VERSIONS:
                legacy = self._read(point_key(point, version))
                if legacy is not None:
                    if legacy.get("status") == "ok":
                        record = {**_renamed(legacy), "cache_version": version}
                        self.legacy_hits += 1
                    break
        if record is None:
            self.misses += 1
            return None
        self.hits += 1
        return record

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
