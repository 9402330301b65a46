"""The run reports' cache: results that depend only on the experiment and its design.

A report computes, beside its run, things its samples do not change: the robustness analysis
(:mod:`scenario_runner.report_robustness`) and the design's figures and THD repeats
(:func:`scenario_runner.report.prepare_report`). They are kept in the folder of
:mod:`inverter_plant.result_cache` (:data:`CACHE_ENV`, ``none`` keeps nothing), each under a
key that hashes everything they depend on (:func:`content_key`: the given content and the
source of the three packages that compute them, with the library versions), so a second run
of the same experiment reads them instead of computing them again; its report says so.
"""

from __future__ import annotations

from typing import Any

from inverter_plant import result_cache
from inverter_plant.result_cache import CACHE_ENV, cache_dir, read, write

__all__ = ["CACHE_ENV", "cache_dir", "content_key", "read", "write"]


def content_key(kind: str, content: dict[str, Any], arrays=()) -> str:
    """The key of a report's cached result: :func:`inverter_plant.result_cache.content_key`
    over the source of the three packages (a report uses all of them)."""
    return result_cache.content_key(kind, content, arrays, result_cache.ALL_PACKAGES)
