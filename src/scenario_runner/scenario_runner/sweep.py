"""The sweep engine: an evaluation function mapped over many points on dask.distributed.

Every sweep of the project (the bandwidth study, a Monte Carlo over plant values, a parameter
search) is "points (and seeds) in, records out, in order": :meth:`Sweep.map` evaluates
``function(point, seed)`` for independent points, :meth:`Sweep.map_chains` evaluates chains
of points in order, each seeded from the record before it (a warm start along a sweep line).

- **Where it runs.** A :class:`distributed.LocalCluster` on this machine by default (one
  worker process per core, one thread each: the numerics are small and single-threaded), or an
  existing cluster by its scheduler's address; ``workers=0`` evaluates in this process.
- **Same results everywhere.** A record depends only on its point and its seed, and a chain's
  seeds pass along the chain, so a serial run, a local cluster and a remote one give equal
  records, in the order the points were given.
- **Cache.** With a :class:`~scenario_runner.point_cache.PointCache` and a ``key`` function,
  a point whose record is stored is not sent to a worker; computed records are stored by this
  process as they arrive (workers need no shared disk). Records that the engine made for a call
  that hung or died are not stored, so a rerun tries those points again.
- **Time limit.** On a worker each call runs in a child process of that worker
  (:class:`hinf_controller.guard.GuardedProcess`, kept from call to call) that is killed after
  ``timeout`` s; the point gets a failure record, the next call gets a new child, and the sweep
  goes on. Workers must be allowed children: the
  local cluster is started with dask's ``distributed.worker.daemon`` set to False, and the
  workers of a cluster joined by address are checked for it.
- **Progress** on one terminal line (:class:`~scenario_runner.progress.SweepProgress`), nothing
  when the output is not a terminal.

Examples
--------
>>> import math
>>> def square_root(point, seed):
...     return {"status": "ok", "value": math.sqrt(point["x"])}
>>> with Sweep(workers=0) as sweep:
...     [r["value"] for r in sweep.map(square_root, [{"x": 4.0}, {"x": 9.0}])]
[2.0, 3.0]
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
from collections.abc import Callable, Sequence
from typing import Any

from hinf_controller.guard import ComputationFailed, ComputationTimeout, GuardedProcess
from scenario_runner.point_cache import PointCache, point_key
from scenario_runner.progress import SweepProgress

#: ``function(point, seed) -> record``: what a sweep evaluates.
Evaluation = Callable[[Any, Any], dict]


class SweepError(RuntimeError):
    """The sweep cannot run as asked (no cluster at the address, workers without children)."""


def failure_record(point: Any, seed: Any, reason: str) -> dict:
    """The record of a call that raised, hung past its time limit or whose process died."""
    return {"status": "failed", "reason": reason}


def default_workers() -> int:
    """Worker processes of a local cluster: the cores this process may run on."""
    return len(os.sched_getaffinity(0))


#: Each worker thread's guarded child, kept from call to call (replaced after a timeout).
_guarded = threading.local()


def _run_on_worker(function, point, seed, timeout, preload):
    """One call where it runs: ``(record, None)``, or ``(None, reason)`` when it failed."""
    try:
        if timeout is None:
            return function(point, seed), None
        if getattr(_guarded, "process", None) is None:
            _guarded.process = GuardedProcess(preload)
        return _guarded.process.call(function, (point, seed), timeout=timeout), None
    except ComputationTimeout as exc:
        return None, str(exc)
    except ComputationFailed as exc:
        return None, f"{exc.exception_type}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a failed call is a record, the sweep goes on
        return None, f"{type(exc).__name__}: {' '.join(str(exc).split())[:400]}"


def _may_start_children() -> bool:
    return not multiprocessing.current_process().daemon


class Sweep:
    """Evaluates points on dask.distributed (or in this process), with a cache and progress.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (default: :func:`default_workers`); 0 evaluates
        in this process, without a time limit. Not used with ``scheduler``.
    scheduler : str, optional
        Address of a running dask scheduler (``tcp://host:port``) whose workers do the work.
        Its workers need ``distributed.worker.daemon: False`` when ``timeout`` is set.
    timeout : float or None
        Seconds one call may take on a worker before its process is killed; None runs calls in
        the worker process itself, unbounded.
    cache : PointCache, optional
        Where records are stored (by the ``key`` given to each map); none by default.
    progress : SweepProgress, optional
        Quiet unless standard error is a terminal, by default.
    preload : sequence of str
        Modules the guard's child processes import once on each worker (the function's own
        module is always among them).

    Attributes
    ----------
    computed : int
        Calls evaluated (not taken from the cache) since the sweep was made.

    Notes
    -----
    The local cluster starts at the first point that needs computing (a run answered wholly
    from the cache starts none) and stops at :meth:`close`; use the sweep as a context manager.
    """

    def __init__(
        self,
        workers: int | None = None,
        scheduler: str | None = None,
        timeout: float | None = 120.0,
        cache: PointCache | None = None,
        progress: SweepProgress | None = None,
        preload: Sequence[str] = (),
    ):
        if workers is not None and workers < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        if scheduler is not None and workers == 0:
            raise ValueError("workers=0 evaluates in this process; it excludes a scheduler")
        self.scheduler = scheduler
        self.local_workers = default_workers() if workers is None else int(workers)
        self.timeout = None if timeout is None else float(timeout)
        self.cache = cache if cache is not None else PointCache(None)
        self.progress = progress if progress is not None else SweepProgress()
        self.preload = tuple(preload)
        self.computed = 0
        self._client = None
        self._cluster = None

    @property
    def serial(self) -> bool:
        """True when points are evaluated in this process."""
        return self.scheduler is None and self.local_workers == 0

    @property
    def workers(self) -> int:
        """How many points run at once: the local workers, or the cluster's (0: serial)."""
        if self.scheduler is None:
            return self.local_workers
        return len(self.client().scheduler_info()["workers"])

    def __enter__(self) -> Sweep:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect, and stop the local cluster if this sweep started one."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def client(self):
        """The :class:`distributed.Client` (connecting, or starting the local cluster, once)."""
        if self.serial:
            raise SweepError("a serial sweep (workers=0) has no cluster")
        if self._client is not None:
            return self._client
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler is not None:
            try:
                self._client = Client(self.scheduler, timeout=30)
            except OSError as exc:
                raise SweepError(f"no dask scheduler at {self.scheduler}: {exc}") from exc
            if self.timeout is not None:
                daemonic = [
                    address
                    for address, ok in self._client.run(_may_start_children).items()
                    if not ok
                ]
                if daemonic:
                    self.close()
                    raise SweepError(
                        f"the workers {', '.join(sorted(daemonic))} are daemonic and cannot "
                        "run a call in a killable child process; start them with "
                        "DASK_DISTRIBUTED__WORKER__DAEMON=False (or --no-nanny)"
                    )
            return self._client
        # The workers inherit this process's environment: one BLAS thread (this package's
        # __init__ set it: inverter_plant.blas_threads).
        # Global, not a context: the nanny reads it again when it restarts a worker.
        dask.config.set({"distributed.worker.daemon": False})
        self._cluster = LocalCluster(
            n_workers=self.local_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # loopback only; a free port
            silence_logs=logging.ERROR,
        )
        self._client = Client(self._cluster)
        return self._client

    def map(
        self,
        function: Evaluation,
        points: Sequence[Any],
        seeds: Sequence[Any] | None = None,
        *,
        key: Callable[[Any], dict] | None = None,
        failure: Callable[[Any, Any, str], dict] = failure_record,
        label: str = "",
    ) -> list[dict]:
        """Evaluate independent points; one record per point, in the order of ``points``.

        Parameters
        ----------
        function : callable
            ``function(point, seed) -> dict``, a module-level function (workers import it by
            name); the record should be JSON-safe when a cache is used.
        points : sequence
            Picklable points.
        seeds : sequence, optional
            One per point (a random seed, a warm start); None for every point by default.
        key : callable, optional
            ``key(point)``: what the record depends on, hashed for the cache (no caching
            without it).
        failure : callable
            ``failure(point, seed, reason)``: the record of a call that raised, hung or died.
        label : str
            Shown on the progress line.

        Returns
        -------
        list of dict
            Each record with ``cached`` added (True when it came from the cache).
        """
        seeds = [None] * len(points) if seeds is None else list(seeds)
        if len(seeds) != len(points):
            raise ValueError(f"{len(points)} points but {len(seeds)} seeds")
        chains = [[point] for point in points]
        records = self._run(function, chains, seeds, None, key, failure, label)
        return [chain[0] for chain in records]

    def map_chains(
        self,
        function: Evaluation,
        chains: Sequence[Sequence[Any]],
        carry: Callable[[dict, Any], Any],
        *,
        seeds: Sequence[Any] | None = None,
        key: Callable[[Any], dict] | None = None,
        failure: Callable[[Any, Any, str], dict] = failure_record,
        label: str = "",
    ) -> list[list[dict]]:
        """Evaluate chains of points, each in order, the chains in parallel.

        Parameters
        ----------
        function, key, failure, label
            As for :meth:`map`.
        chains : sequence of sequences
            Points; within a chain each is seeded from the one before.
        carry : callable
            ``carry(record, seed) -> seed``: the seed of the next point of the chain, from the
            record of this one (computed or cached) and the seed it had.
        seeds : sequence, optional
            The seed of each chain's first point (None by default).

        Returns
        -------
        list of list of dict
            The records of each chain in order, each with ``cached`` added.
        """
        seeds = [None] * len(chains) if seeds is None else list(seeds)
        if len(seeds) != len(chains):
            raise ValueError(f"{len(chains)} chains but {len(seeds)} seeds")
        return self._run(function, chains, seeds, carry, key, failure, label)

    def _run(self, function, chains, seeds, carry, key, failure, label) -> list[list[dict]]:
        chains = [list(chain) for chain in chains]
        results: list[list[dict | None]] = [[None] * len(chain) for chain in chains]
        position = [0] * len(chains)
        seed = list(seeds)
        self.progress.add(sum(len(chain) for chain in chains), label)

        def finish(c: int, record: dict, cached: bool) -> None:
            results[c][position[c]] = {**record, "cached": cached}
            self.progress.advance(cached, record.get("status") != "ok")
            if carry is not None:
                seed[c] = carry(record, seed[c])
            position[c] += 1

        def computed(c: int, record: dict | None, reason: str | None) -> None:
            point = chains[c][position[c]]
            self.computed += 1
            if reason is None:
                if key is not None:
                    self.cache.put(key(point), record)
            else:
                record = failure(point, seed[c], reason)
            finish(c, record, cached=False)

        # A point that occurs twice (in two chains, with different seeds) is computed once
        # when a cache is kept, as in the serial run: by its first occurrence in the serial
        # order (chain by chain); a later one waits for that record.
        first: dict[str, tuple[int, int]] = {}
        if key is not None and self.cache.directory is not None:
            for c, chain in enumerate(chains):
                for i, point in enumerate(chain):
                    first.setdefault(point_key(key(point)), (c, i))
        waiting: set[int] = set()

        def next_uncached(c: int):
            """Take the chain's cached points; its next point to compute, or None at its end
            or while it waits for an earlier occurrence of its next point."""
            while position[c] < len(chains[c]):
                point = chains[c][position[c]]
                stored = self.cache.get(key(point)) if key is not None else None
                if stored is None:
                    here = (c, position[c])
                    oc, oi = first.get(point_key(key(point)), here) if first else here
                    if (oc, oi) != here and results[oc][oi] is None:
                        waiting.add(c)
                        return None
                    return point
                finish(c, stored, cached=True)
            return None

        if self.serial:
            for c in range(len(chains)):
                while (point := next_uncached(c)) is not None:
                    computed(c, *_run_on_worker(function, point, seed[c], None, ()))
            return results  # type: ignore[return-value]

        from distributed import as_completed

        pending: dict = {}

        def start(c: int) -> list:
            """Send chain ``c``'s next point to compute (its future in a list, or nothing)."""
            waiting.discard(c)
            point = next_uncached(c)
            if point is None:
                return []
            future = self.client().submit(
                _run_on_worker,
                function,
                point,
                seed[c],
                self.timeout,
                self.preload,
                pure=False,
            )
            pending[future] = c
            return [future]

        def start_waiting() -> list:
            """Start the waiting chains whose earlier occurrence has its record now."""
            new, changed = [], True
            while changed:
                changed = False
                for c in sorted(waiting):
                    before = position[c]
                    started = start(c)
                    changed |= bool(started) or position[c] != before or c not in waiting
                    new += started
            return new

        futures = [f for c in range(len(chains)) for f in start(c)] + start_waiting()
        finished = as_completed(futures) if futures else []
        try:
            for future in finished:
                c = pending.pop(future)
                try:
                    answer = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the point failed
                    answer = (None, f"{type(exc).__name__}: {exc}")
                computed(c, *answer)
                for following in start(c) + start_waiting():
                    finished.add(following)
        finally:
            for future in pending:
                future.cancel()
        if waiting:  # cannot happen: a chain waits only for an earlier one, which goes on
            raise SweepError(f"chains {sorted(waiting)} were left waiting")
        return results  # type: ignore[return-value]
