"""The smallest working ratio again, under "works over the whole operating set".

:func:`scenario_runner.study.verdicts.works_over_set` asks, beyond the nominal Table I run,
that no point of the controller's operating set found by
:func:`hinf_controller.robust_stability.set_gridding` (centre, vertices, axis points, 48
seeded Monte Carlo points) makes the sampled loop unstable. The study picks the smallest ratio
under both verdicts (``chosen["<method>/<key>"]`` and ``chosen["<method>/<key>/over_set"]``,
``method`` continuous, discrete or classical); this module writes the comparison.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from scenario_runner.study import rules
from scenario_runner.study.verdicts import _number, works, works_over_set

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult

METHODS = ("continuous", "discrete", "classical")


def _fmt(value: float) -> str:
    return f"{value:.3g}" if math.isfinite(value) else "-"


def over_set_rows(result: StudyResult) -> list[dict]:
    """Per method: the smallest acceptable ratio at nominal and over the set, and how many of
    the method's working records also work over the set."""
    rows = []
    for method in METHODS:
        records = [r for n, rs in result.lines.items() if n.startswith(f"{method}/") for r in rs]
        nominal = result.chosen.get(f"{method}/bandwidth_ratio") or {}
        robust = result.chosen.get(f"{method}/bandwidth_ratio/over_set") or {}
        working = [r for r in records if works(r, result.spec)]
        # Records of a cache older than the check carry no radius: counted apart, not as fails.
        checked = [r for r in working if math.isfinite(_number(r, "set_max_spectral_radius"))]
        radii = [_number(r, "set_max_spectral_radius") for r in checked]
        rows.append(
            {
                "method": method,
                "smallest_ratio": _number(nominal, "bandwidth_ratio"),
                "smallest_ratio_over_set": _number(robust, "bandwidth_ratio"),
                "working": len(working),
                "working_checked": len(checked),
                "working_over_set": sum(works_over_set(r, result.spec) for r in checked),
                "max_spectral_radius_of_robust_choice": _number(robust, "set_max_spectral_radius"),
                "least_set_spectral_radius": min(radii) if radii else math.nan,
            }
        )
    return rows


def over_set_answer(row: dict) -> str:
    """One method's answer over the set, in words (:func:`rules.over_set_answer` picks it)."""
    method = row["method"]
    key = rules.over_set_answer(
        row["working"],
        row["working_checked"],
        row["working_over_set"],
        row["smallest_ratio_over_set"],
    )
    if key == "no working design":
        return f"{method}: no design works at nominal, so none works over the set."
    if key == "unchecked":
        return (
            f"{method}: {row['working_checked']} of the {row['working']} working designs' "
            "records carry the set check (the others predate it): no answer over the set yet."
        )
    if key == "none":
        return (
            f"{method}: none of the {row['working']} working designs works over the whole set "
            "(the least of their largest spectral radii over the set is "
            f"{row['least_set_spectral_radius']:.4f})."
        )
    if key == "no ICOV reading":
        return (
            f"{method}: {row['working_over_set']} of the {row['working']} working designs work "
            "over the whole set, none of them with an ICOV reading (no ratio)."
        )
    return (
        f"{method}: the smallest ICOV-like ratio that works over the whole set is "
        f"{_fmt(row['smallest_ratio_over_set'])} (at nominal {_fmt(row['smallest_ratio'])}; "
        f"set spectral radius {row['max_spectral_radius_of_robust_choice']:.4f}); "
        f"{row['working_over_set']} of the {row['working']} working designs work over the set."
    )


def over_set_text(result: StudyResult) -> list[str]:
    """The study.md section's lines."""
    out = [
        "Works over the whole set: works at nominal (Table I) and the sampled loop's spectral "
        "radius stays below 1 at the centre, the vertices, the axis points and 48 seeded Monte "
        "Carlo points of the controller's default operating set (L_i, C +-20 %, L_g +-50 %, "
        "open circuit to 5 ohm, one sample of delay); a necessary condition, not the mu "
        "certificate.",
        "",
        "| method | smallest working ICOV-like ratio | over the whole set | working designs | "
        "of them working over the set |",
        "|---|---|---|---|---|",
    ]
    unchecked = False
    rows = over_set_rows(result)
    for row in rows:
        if row["working_checked"] == row["working"]:
            over = str(row["working_over_set"])
        elif row["working_checked"] == 0:
            over, unchecked = "not checked", True
        else:
            over, unchecked = f"{row['working_over_set']} of {row['working_checked']} checked", True
        out.append(
            f"| {row['method']} | {_fmt(row['smallest_ratio'])} | "
            f"{_fmt(row['smallest_ratio_over_set'])} | {row['working']} | {over} |"
        )
    out += ["", *(f"- {over_set_answer(row)}" for row in rows)]
    if unchecked:
        out += [
            "",
            "Some working designs' records predate the check over the set (a study cached "
            "before it): they are neither counted as working over the set nor as failing; "
            "a new run of the study checks them.",
        ]
    return out
