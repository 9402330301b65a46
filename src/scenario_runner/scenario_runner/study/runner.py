"""Running many points: the sweep engine, seeds along a line, the cache, progress."""

from __future__ import annotations

import math
from collections.abc import Sequence

from inverter_plant.serialization import json_safe
from scenario_runner.point_cache import PointCache, point_key
from scenario_runner.progress import SweepProgress
from scenario_runner.study.evaluation import (
    REMADE_FIELDS,
    evaluate_point,
    needs_set_check,
    set_check_point,
)
from scenario_runner.study.points import CHUNK_SIZE, cache_identity
from scenario_runner.sweep import Sweep

# ---------------------------------------------------------------------------------------------
# Running many points: the sweep engine, seeds along a line, the cache, progress
# ---------------------------------------------------------------------------------------------


class StaleCacheError(RuntimeError):
    """A cached record that its point's design, made again, does not reproduce."""


#: A point's own keys in a runner's records (the rest is the evaluation's record).
_POINT_KEYS = ("line", "parameter", "value", "method", "config", "simulate", "experiment")
_POINT_KEYS += ("weights", "options", "key", "cached", "cache_version")


def _same(stored, remade) -> bool:
    if isinstance(stored, float) and isinstance(remade, float):
        return stored == remade or (math.isnan(stored) and math.isnan(remade))
    return stored == remade


def _unfinished_record(point: dict, seed: float | None, reason: str) -> dict:
    """The record of a point whose evaluation hung past its time limit or died."""
    return json_safe({"status": "failed", "reason": reason, "seed_gamma": seed, "simulated": False})


class StudyRunner:
    """Evaluates study points on a :class:`scenario_runner.sweep.Sweep`, cached, seeded.

    Parameters
    ----------
    cache : PointCache, optional
    workers : int, optional
        Worker processes of the local dask cluster (default: one per core). 0 evaluates in
        this process (no time limit; what the tests use to count synthesis calls).
    timeout : float
        Seconds a point may take before its process is killed and the point recorded as
        failed (such a failure is not cached: a rerun tries the point again).
    progress : SweepProgress, optional
    scheduler : str, optional
        Address of a running dask scheduler to use instead of a local cluster.

    Notes
    -----
    A sweep line is cut into chunks of :data:`CHUNK_SIZE` consecutive points; a chunk is one
    chain of the sweep, and within it each point is seeded with its predecessor's gamma. The
    cut does not depend on the number of workers, so serial and parallel runs give identical
    records. Use as a context manager (a local cluster stops at exit).
    """

    def __init__(
        self,
        cache: PointCache | None = None,
        workers: int | None = None,
        timeout: float = 120.0,
        progress: SweepProgress | None = None,
        scheduler: str | None = None,
    ):
        self.sweep = Sweep(
            workers,
            scheduler,
            timeout,
            cache,
            progress or SweepProgress(enabled=False),
            # What a point's Table I run imports: loaded once in each worker's guarded child.
            preload=("scenario_runner.closed_loop", "scenario_runner.metrics"),
        )
        #: Cached records of an older version completed with the set check: each a design
        #: made again, not a Table I run.
        self.set_checks_added = 0

    @property
    def cache(self) -> PointCache:
        return self.sweep.cache

    @property
    def computed(self) -> int:
        """Points evaluated (not from the cache) so far."""
        return self.sweep.computed

    @property
    def workers(self) -> int:
        """Points evaluated at once (0: in this process)."""
        return self.sweep.workers

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.sweep.close()

    def _records(self, points: Sequence[dict], records: Sequence[dict]) -> list[dict]:
        out = []
        for point, record in zip(points, records, strict=True):
            fields = dict(record)
            cached = fields.pop("cached")
            key = point_key(cache_identity(point))
            out.append({**point, **fields, "key": key, "cached": cached})
        self._upgrade(out)
        return out

    def _upgrade(self, records: list[dict]) -> None:
        """Bring records of an older cache version to this one, in place, and store them.

        A record from before the operating-set check (``set_max_spectral_radius`` missing
        where :func:`evaluate_point` would run it) gets it from its design made again with its
        own seed (:func:`set_check_point`, on the sweep engine), after checking that the
        re-made design reproduces the record's :data:`REMADE_FIELDS` exactly.

        Raises
        ------
        StaleCacheError
            When a re-made design differs from its record, or cannot be made: the cache then
            does not describe what this code computes (rerun with ``--no-cache``).
        """
        legacy = [r for r in records if r.get("cache_version") is not None]
        unchecked = [r for r in legacy if needs_set_check(r) and "set_max_spectral_radius" not in r]
        checks = []
        if unchecked:
            checks = self.sweep.map(
                set_check_point,
                unchecked,
                [r.get("seed_gamma") for r in unchecked],
                failure=_unfinished_record,
                label="set check of cached records",
            )
        for record, check in zip(unchecked, checks, strict=True):
            where = f"cached point {record['key'][:12]} ({record['line']} = {record['value']:g})"
            if check.get("status") != "ok":
                raise StaleCacheError(
                    f"{where}: its design cannot be made again: {check['reason']}"
                )
            differ = [n for n in REMADE_FIELDS if not _same(record.get(n), check.get(n))]
            if differ:
                detail = ", ".join(f"{n} {record.get(n)!r} != {check.get(n)!r}" for n in differ)
                raise StaleCacheError(
                    f"{where}: the design made again differs from the record ({detail}); "
                    "the cache does not hold what this code computes: rerun with --no-cache"
                )
            record.update({k: v for k, v in check.items() if k.startswith("set_")})
            self.set_checks_added += 1
        for record in legacy:
            record.pop("cache_version")
            self.cache.put(
                cache_identity(record), {k: v for k, v in record.items() if k not in _POINT_KEYS}
            )

    def run_lines(self, lines: dict[str, list[dict]], label: str = "") -> dict[str, list[dict]]:
        """Evaluate sweep lines (each ordered along its parameter); records in the same order."""
        chains, owners = [], []
        for name, points in lines.items():
            for begin in range(0, len(points), CHUNK_SIZE):
                chains.append(points[begin : begin + CHUNK_SIZE])
                owners.append(name)
        records = self.sweep.map_chains(
            evaluate_point,
            chains,
            _seed_of,
            key=cache_identity,
            failure=_unfinished_record,
            label=label,
        )
        results: dict[str, list[dict]] = {name: [] for name in lines}
        for name, chain, chain_records in zip(owners, chains, records, strict=True):
            results[name].extend(self._records(chain, chain_records))
        return results

    def evaluate_many(self, items: Sequence[tuple[dict, float | None]], label: str = "") -> list:
        """Evaluate independent points (each with its own seed) concurrently."""
        points = [point for point, _ in items]
        records = self.sweep.map(
            evaluate_point,
            points,
            [seed for _, seed in items],
            key=cache_identity,
            failure=_unfinished_record,
            label=label,
        )
        return self._records(points, records)


def _seed_of(record: dict, fallback: float | None) -> float | None:
    if record.get("status") != "ok":
        return fallback
    for name in ("gamma_sb10ad", "gamma"):
        value = record.get(name)
        if isinstance(value, int | float) and math.isfinite(value) and value > 0:
            return float(value)
    return fallback
