"""The controllers' design cache: a verified design, kept under the hash of what decides it.

A design (:func:`hinf_controller.design.design_controller`) depends only on the controller's
configuration (law, weights, plant kind, formulation and values, rates, discretization: every
field of :class:`~hinf_controller.config.ControllerConfig`), the source of the packages that
compute it (``inverter_plant``, ``hinf_controller``) and the library versions. The controller
node keeps what it runs of each design, a :class:`DesignRecord` (the sampled controller's
matrices, the continuous controller's, and the design's figures: gamma, the closed-loop norm
by two methods, the closed loop's slowest decay, the sampled loop's spectral radius), under
that hash in the folder of :mod:`inverter_plant.result_cache` (the reports' folder:
``INVERTER_REPORT_CACHE``, ``none`` keeps nothing). The next design of the same configuration
is read from there without the synthesis child, and says so.

An entry that is there but cannot be used is ignored with the reason (the design is made
again and the entry replaced): unreadable bytes, another format, a record of another
configuration or source than its key says (stale), or matrices that are not a controller.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from hinf_controller.config import ControllerConfig
from hinf_controller.discrete_controller import DiscreteController
from inverter_plant import result_cache
from inverter_plant.serialization import json_safe

if TYPE_CHECKING:  # python-control loads only when a design is made
    from hinf_controller.design import ControllerDesign

#: The packages whose source decides a design.
DESIGN_PACKAGES = ("inverter_plant", "hinf_controller")

#: The format of the stored records (a record of another format is ignored).
RECORD_FORMAT = 1

#: The kind of the cache's keys.
KIND = "controller_design"


@dataclasses.dataclass(frozen=True)
class DesignRecord:
    """What the controller node runs of a verified design, and how it was obtained.

    Attributes
    ----------
    key_content : dict
        What the design's key hashes: the configuration (JSON-safe) and the source digest.
    discrete : dict
        The sampled controller: ``A``, ``B``, ``C``, ``D`` (arrays), ``inputs``,
        ``outputs`` (names) and ``sample_time`` (s).
    continuous : dict or None
        The continuous controller's ``A``, ``B``, ``C``, ``D`` (None for a discrete-time
        synthesis).
    summary : dict
        :meth:`hinf_controller.design.ControllerDesign.summary` (strict-JSON safe).
    source : str
        ``"synthesis"`` (designed now) or ``"cache"`` (read from the cache).
    cache_note : str
        What the cache did, one sentence for logs, diagnostics and the report.
    format : int
    made_by : str
        Who stored it and when (``""``: not said; records stored before it was kept).
    """

    key_content: dict
    discrete: dict
    continuous: dict | None
    summary: dict
    source: str = "synthesis"
    cache_note: str = ""
    format: int = RECORD_FORMAT
    made_by: str = ""

    def discrete_controller(self) -> DiscreteController:
        """A fresh per-sample implementation of the sampled controller."""
        d = self.discrete
        return DiscreteController(
            d["A"], d["B"], d["C"], d["D"], d["inputs"], d["outputs"], d["sample_time"]
        )


def key_content(config: ControllerConfig) -> dict[str, Any]:
    """What a design's key hashes besides the source: the whole configuration."""
    return {
        "config": json_safe(config.as_dict()),
        "source": result_cache.source_digest(DESIGN_PACKAGES).hex(),
    }


def design_key(config: ControllerConfig) -> str:
    """The cache key of `config`'s design.

    Examples
    --------
    >>> design_key(ControllerConfig()) == design_key(ControllerConfig())
    True
    >>> design_key(ControllerConfig()) == design_key(ControllerConfig(noise_weight=2e-5))
    False
    """
    return result_cache.content_key(KIND, key_content(config), packages=DESIGN_PACKAGES)


def record_of(design: ControllerDesign) -> DesignRecord:
    """The record of a design made now."""
    discrete = design.discrete
    continuous = design.continuous
    return DesignRecord(
        key_content=key_content(design.config),
        discrete={
            "A": np.array(discrete.A, dtype=float),
            "B": np.array(discrete.B, dtype=float),
            "C": np.array(discrete.C, dtype=float),
            "D": np.array(discrete.D, dtype=float),
            "inputs": tuple(discrete.input_labels),
            "outputs": tuple(discrete.output_labels),
            "sample_time": None if discrete.dt is True else float(discrete.dt),
        },
        continuous=None
        if continuous is None
        else {name: np.array(getattr(continuous, name), dtype=float) for name in "ABCD"},
        summary=design.summary(),
    )


def _designed_record(config: ControllerConfig) -> DesignRecord:
    """`config`'s design as its record (runs in the synthesis child)."""
    from hinf_controller.design import design_controller

    return record_of(design_controller(config))


def run_design_guarded(function, config: ControllerConfig, timeout: float | None = None):
    """``function(config)`` in a guarded child, stopped after ``config.synthesis_timeout``
    (or `timeout`); what the child raised, or the time limit, as a ``DesignError``.

    The controller node runs :func:`_designed_record` so: the child returns plain arrays, and
    the node receives the design without loading python-control (1.5 s of CPU when the
    child's result carried python-control systems).
    """
    from hinf_controller.guard import ComputationFailed, ComputationTimeout, call_with_timeout

    limit = config.synthesis_timeout if timeout is None else timeout
    try:
        return call_with_timeout(function, (config,), timeout=limit)
    except (ComputationTimeout, ComputationFailed) as exc:
        from hinf_controller.design import DesignError

        if isinstance(exc, ComputationFailed):
            raise DesignError(f"{exc.exception_type}: {exc}") from exc
        raise DesignError(str(exc)) from exc


def lookup(config: ControllerConfig, folder=None) -> tuple[DesignRecord | None, str | None]:
    """``(record, problem)``: the cached design of `config` or None, and why an entry that is
    there was ignored (None when there is no cache folder or no entry).

    Parameters
    ----------
    config : ControllerConfig
    folder : path, optional
        Default: :func:`inverter_plant.result_cache.cache_dir`.
    """
    folder = result_cache.cache_dir() if folder is None else folder
    if folder is None:
        return None, None
    key = design_key(config)
    stored, problem = result_cache.load(folder, key)
    if problem is not None:
        return None, f"design cache entry ignored: {problem}"
    if stored is None:
        return None, None
    where = result_cache.entry_path(folder, key)
    if not isinstance(stored, DesignRecord) or stored.format != RECORD_FORMAT:
        found = getattr(stored, "format", type(stored).__name__)
        return None, (
            f"design cache entry ignored: {where} holds {found!r}, not a design record of "
            f"format {RECORD_FORMAT}"
        )
    if stored.key_content != key_content(config):
        return None, (
            f"design cache entry ignored: {where} is stale (its record is of another "
            "configuration or source than its key)"
        )
    try:
        stored.discrete_controller()
        if not isinstance(stored.summary.get("discrete_stable"), bool):
            raise ValueError("its summary has no discrete_stable")
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        return None, f"design cache entry ignored: {where} is not a controller ({exc})"
    note = (
        f"the design was read from the design cache ({folder}, key {key[:16]}...), made by "
        f"{stored.made_by or 'an earlier synthesis'} for the same configuration and source; "
        f"`{result_cache.CACHE_ENV}=none` synthesizes again"
    )
    return dataclasses.replace(stored, source="cache", cache_note=note), None


def store(record: DesignRecord, config: ControllerConfig, folder=None, made_by: str = "") -> None:
    """Keep `record` as `config`'s design (nothing without a cache folder); `made_by` names
    who made it (the time is added), for the note of a later read."""
    folder = result_cache.cache_dir() if folder is None else folder
    when = time.strftime("%Y-%m-%d %H:%M:%S")
    clean = dataclasses.replace(
        record,
        source="synthesis",
        cache_note="",
        made_by=f"{made_by or 'a synthesis'} at {when}",
    )
    result_cache.write(folder, design_key(config), clean)


def cached_design(
    config: ControllerConfig,
    timeout: float | None = None,
    folder=None,
    made_by: str = "a synthesis child",
) -> tuple[DesignRecord, float]:
    """`config`'s design from the cache, else designed in a guarded child and stored.

    Parameters
    ----------
    config : ControllerConfig
    timeout : float, optional
        The synthesis child's limit (default ``config.synthesis_timeout``).
    folder : path, optional
        The cache folder (default :func:`inverter_plant.result_cache.cache_dir`).
    made_by : str
        Who designs it on a miss, kept with the entry (:func:`store`).

    Returns
    -------
    record : DesignRecord
        ``source`` says where it came from, ``cache_note`` what the cache did (an entry
        ignored, and why, is said there).
    seconds : float
        Wall time of the lookup and, on a miss, of the design.

    Raises
    ------
    hinf_controller.design.DesignError
        When the design fails (nothing is stored).
    """
    started = time.monotonic()
    folder = result_cache.cache_dir() if folder is None else folder
    record, problem = lookup(config, folder)
    if record is not None:
        return record, time.monotonic() - started
    record = run_design_guarded(_designed_record, config, timeout)
    store(record, config, folder, made_by)
    if folder is None:
        note = f"no design cache (`{result_cache.CACHE_ENV}=none`): synthesized"
    else:
        note = f"synthesized and kept in the design cache ({folder})"
    if problem is not None:
        note = f"{problem}; {note}"
    return dataclasses.replace(record, cache_note=note), time.monotonic() - started
