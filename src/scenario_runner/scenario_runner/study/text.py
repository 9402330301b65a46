"""Small helpers of the study's text: spans, ranges, failure reasons, tables, trends."""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hinf_controller.config import ControllerConfig
from hinf_controller.norms import frequency_response_lu
from scenario_runner.study import rules
from scenario_runner.study.data import _fmt
from scenario_runner.study.verdicts import Spec, _number, icov_like, works

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult


def _spearman(xs, ys) -> float:
    """Rank correlation of two sequences over the entries where both are finite and positive."""
    from scipy.stats import spearmanr

    pairs = [(x, y) for x, y in zip(xs, ys, strict=True) if math.isfinite(x) and math.isfinite(y)]
    if len(pairs) < 4:
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a constant input gives nan, handled below
        value = spearmanr([p[0] for p in pairs], [p[1] for p in pairs]).statistic
    return float(value) if math.isfinite(value) else math.nan


def _ok(records):
    return [r for r in records if r.get("status") == "ok"]


def _span(records, name) -> str:
    values = [_number(r, name) for r in records]
    values = [v for v in values if math.isfinite(v) and v > 0]
    if not values:
        return "-"
    return f"{min(values):.3g} - {max(values):.3g}"


def _works_ranges(records, spec) -> str:
    """The parameter intervals (grid values) where the designs work, e.g. ``1e-4 - 0.3``."""
    pieces, current = [], []
    for r in records:
        if works(r, spec):
            current.append(r["value"])
        elif current:
            pieces.append(current)
            current = []
    if current:
        pieces.append(current)
    if not pieces:
        return "none"
    return ", ".join(f"{p[0]:.3g} - {p[-1]:.3g}" if len(p) > 1 else f"{p[0]:.3g}" for p in pieces)


def _failure(record: dict, spec: Spec) -> str:
    """Why a record does not work, in a few words."""
    if record.get("status") != "ok":
        return f"synthesis failed ({record.get('reason', '')[:60]})"
    if record.get("continuous_stable") is False:
        return "continuous loop unstable"
    if not record.get("discrete_stable"):
        return (
            f"discrete loop with delay unstable (spectral radius "
            f"{_fmt(record.get('discrete_spectral_radius'), 4)})"
        )
    if record.get("trip_reason"):
        return f"tripped: {record['trip_reason'][:60]}"
    if not record.get("simulated"):
        return "not simulated"
    reasons = []
    for name, limit in (
        ("tracking_settling_cycles", spec.settle_cycles),
        ("disturbance_settling_cycles", spec.settle_cycles),
    ):
        value = _number(record, name)
        if not (value <= limit):
            reasons.append(f"{name.split('_')[0]} settles in {_fmt(value)} cycles")
    value = _number(record, "disturbance_peak_relative")
    if not (value <= spec.disturbance_peak):
        reasons.append(f"disturbance peak {_fmt(100 * value)} %")
    if works(record, spec) and not icov_like(record, spec):
        reasons.append(
            f"works, but K2/K3 mismatch {_fmt(record.get('k2_k3_mismatch_below_omega_i'))} "
            "(no ICOV reading)"
        )
    return "; ".join(reasons) or "works"


@functools.cache
def _ws_crossover(ws_gain: float) -> float:
    """Highest frequency where |Ws| = 1 for a ``ws_gain`` (rad/s)."""
    from scenario_runner.study.points import WeightParameters

    config = ControllerConfig().replace(**WeightParameters(ws_gain=ws_gain).texts())
    tf = config.weights().sensitivity.tf
    w = np.logspace(0, 9, 4000)
    magnitude = np.abs(frequency_response_lu(tf, w)[:, 0, 0])
    above = np.nonzero(magnitude >= 1)[0]
    return float(w[above[-1]]) if above.size else math.nan


def _elapsed_summary(result: StudyResult) -> str:
    from scenario_runner.study.points import METHODS

    records = [r for rs in result.lines.values() for r in rs]
    parts = []
    for method in METHODS:
        for simulated in (False, True):
            chosen = [
                _number(r, "elapsed_s")
                for r in records
                if r.get("method") == method and bool(r.get("simulated")) == simulated
            ]
            chosen = [v for v in chosen if math.isfinite(v)]
            if chosen:
                parts.append(
                    f"{method}{' + run' if simulated else ''}: median "
                    f"{float(np.median(chosen)):.2f} s per point ({len(chosen)} points)"
                )
    return "; ".join(parts) or "-"


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += [
        "| " + " | ".join(_fmt(c) if not isinstance(c, str) else c for c in row) + " |"
        for row in rows
    ]
    return lines


_TREND = {
    "rises": "rises with it",
    "falls": "falls as it rises",
    "none": "does not follow it monotonically",
}


def _trend(rho: float) -> str:
    key = rules.correlation_trend(rho)
    if key == "unranked":
        return "cannot be ranked (too few points)"
    return f"{_TREND[key]} (rank correlation {rho:.2f})"


def _log_rank(records, x: str, y: str) -> float:
    """Rank correlation of log10 of two fields over records."""
    return _spearman(
        [math.log10(max(_number(r, x), 1e-300)) for r in records],
        [math.log10(max(_number(r, y), 1e-300)) for r in records],
    )


def _decades(records) -> float:
    values = [r["value"] for r in records]
    return math.log10(max(values) / min(values)) if values else math.nan
