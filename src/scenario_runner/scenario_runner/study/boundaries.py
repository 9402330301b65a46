"""Bisection of a boundary along a sweep line, and the smallest working ratio."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from scenario_runner.study.plan import StudyPlan
from scenario_runner.study.points import point_like
from scenario_runner.study.runner import StudyRunner, _seed_of
from scenario_runner.study.verdicts import (
    Spec,
    _number,
    acceptable,
    works,
)

# ---------------------------------------------------------------------------------------------
# Bisection
# ---------------------------------------------------------------------------------------------


@dataclass
class Bisection:
    """A refined boundary of a predicate between ``good`` (True) and ``bad`` (False).

    Attributes
    ----------
    good, bad : float
        The final bracket (``|t(good) - t(bad)| <= tolerance``, ``t`` = log10 or identity).
    evaluations : list of (float, bool)
        Every point tried, in order.
    rounds : int
    """

    good: float
    bad: float
    evaluations: list[tuple[float, bool]] = field(default_factory=list)
    rounds: int = 0


def bisect_threshold(
    predicate: Callable[[list[float]], list[bool]],
    good: float,
    bad: float,
    tolerance: float,
    *,
    log_scale: bool = True,
    points_per_round: int = 1,
    max_rounds: int = 60,
) -> Bisection:
    """Bisect (or k-sect) for the boundary of a predicate along one parameter.

    Parameters
    ----------
    predicate : callable
        Takes a list of parameter values, returns one bool each (a batch, so the points of a
        round can run in parallel).
    good, bad : float
        Bracket: the predicate holds at ``good`` and not at ``bad`` (either order on the axis).
    tolerance : float
        Final bracket width, in decades when ``log_scale`` else in the parameter's units.
    points_per_round : int
        Interior points per round (the bracket shrinks by ``points_per_round + 1``).

    Returns
    -------
    Bisection

    Examples
    --------
    >>> b = bisect_threshold(lambda xs: [x < 0.37 for x in xs], 0.0, 1.0, 1e-3, log_scale=False)
    >>> b.good < 0.37 <= b.bad and b.bad - b.good <= 1e-3
    True
    """
    if points_per_round < 1:
        raise ValueError("points_per_round must be >= 1")
    if log_scale and (good <= 0 or bad <= 0):
        raise ValueError("a log-scale bisection needs positive bounds")
    forward = math.log10 if log_scale else (lambda x: x)
    backward = (lambda t: 10.0**t) if log_scale else (lambda t: t)
    result = Bisection(good, bad)
    while (
        abs(forward(result.bad) - forward(result.good)) > tolerance and result.rounds < max_rounds
    ):
        tg, tb = forward(result.good), forward(result.bad)
        ts = [tg + (tb - tg) * (k + 1) / (points_per_round + 1) for k in range(points_per_round)]
        xs = [backward(t) for t in ts]
        values = [bool(v) for v in predicate(xs)]
        if len(values) != len(xs):
            raise ValueError("the predicate must return one value per point")
        result.evaluations.extend(zip(xs, values, strict=True))
        result.rounds += 1
        # Walk from the good end toward the bad one: the first failure is the new bad end.
        new_good, new_bad = result.good, result.bad
        for x, value in zip(xs, values, strict=True):
            if value:
                new_good = x
            else:
                new_bad = x
                break
        result.good, result.bad = new_good, new_bad
    return result


def refine_boundary(
    runner: StudyRunner,
    template: dict,
    good: dict,
    bad: dict,
    predicate: Callable[[dict], bool],
    tolerance: float = 0.01,
    known: Sequence[dict] = (),
) -> dict:
    """Bisect a sweep line between two of its records for the boundary of ``predicate``.

    Each trial point is ``template`` with the line's parameter changed, seeded with the gamma of
    the nearest record already known, evaluated (in parallel within a round) and cached.

    Returns
    -------
    dict
        ``good`` and ``bad`` (the final records on either side), ``evaluations`` (all records
        computed), the line and parameter.
    """
    records = {float(r["value"]): r for r in (*known, good, bad)}

    def point_at(value: float) -> dict:
        return point_like(template, value, line=template["line"] + " (bisection)")

    def nearest_seed(value: float):
        ok = [r for r in records.values() if r.get("status") == "ok"]
        if not ok:
            return None
        nearest = min(ok, key=lambda r: abs(math.log10(float(r["value"])) - math.log10(value)))
        return _seed_of(nearest, None)

    def batch(values: list[float]) -> list[bool]:
        items = [(point_at(v), nearest_seed(v)) for v in values]
        new = runner.evaluate_many(items, label=f"bisect {template['line']}")
        for value, record in zip(values, new, strict=True):
            records[value] = record
        return [predicate(r) for r in new]

    result = bisect_threshold(
        batch,
        float(good["value"]),
        float(bad["value"]),
        tolerance,
        points_per_round=max(1, runner.workers),
    )
    return {
        "line": template["line"],
        "parameter": template["parameter"],
        "method": template["method"],
        "good": records[result.good],
        "bad": records[result.bad],
        "evaluations": [records[x] for x, _ in result.evaluations],
        "rounds": result.rounds,
    }


# ---------------------------------------------------------------------------------------------
# Boundaries and the smallest working ratio
# ---------------------------------------------------------------------------------------------


def _ratio_of(record: dict) -> float:
    return _number(record, "bandwidth_ratio")


def transitions(records: Sequence[dict], predicate: Callable[[dict], bool]) -> list[tuple]:
    """Consecutive records of a line where ``predicate`` changes: ``(good, bad)`` pairs."""
    pairs = []
    for a, b in zip(records, records[1:], strict=False):
        pa, pb = predicate(a), predicate(b)
        if pa and not pb:
            pairs.append((a, b))
        elif pb and not pa:
            pairs.append((b, a))
    return pairs


def refine_line(
    runner: StudyRunner, records: list[dict], spec: Spec, plan: StudyPlan
) -> list[dict]:
    """Refine a line's boundaries: where ``works`` changes, and around its smallest ratio."""
    refined = []
    pairs = transitions(records, lambda r: works(r, spec))
    candidates = [r for r in records if acceptable(r, spec)]
    if candidates:
        smallest = min(candidates, key=_ratio_of)
        index = records.index(smallest)
        for neighbour in records[max(0, index - 1) : index] + records[index + 1 : index + 2]:
            if not acceptable(neighbour, spec) and _ratio_of(neighbour) != _ratio_of(smallest):
                pairs.append((smallest, neighbour))
    seen = set()
    for good, bad in pairs[: plan.max_boundaries_per_line + 2]:
        key = (good["value"], bad["value"])
        if key in seen:
            continue
        seen.add(key)
        predicate_name = "works" if not works(bad, spec) else "acceptable"
        predicate = (
            (lambda r: works(r, spec))
            if predicate_name == "works"
            else (lambda r: acceptable(r, spec))
        )
        boundary = refine_boundary(
            runner, good, good, bad, predicate, plan.bisection_tolerance, known=records
        )
        boundary["predicate"] = predicate_name
        refined.append(boundary)
    return refined


def smallest_ratio(
    records: Sequence[dict], spec: Spec, key: str = "bandwidth_ratio", verdict=acceptable
):
    """The record with the smallest ratio among those `verdict` accepts, or None."""
    candidates = [r for r in records if verdict(r, spec) and math.isfinite(_number(r, key))]
    return min(candidates, key=lambda r: _number(r, key)) if candidates else None
