"""The study plan: which lines of points the study sweeps."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from scenario_runner.study.points import WeightParameters, make_point

# ---------------------------------------------------------------------------------------------
# The study plan
# ---------------------------------------------------------------------------------------------


def log_values(low: int, high: int, per_decade: int) -> list[float]:
    """``10**(k/per_decade)`` from decade ``low`` to ``high`` inclusive (exact, stable keys).

    Examples
    --------
    >>> log_values(0, 1, 2)
    [1.0, 3.1622776601683795, 10.0]
    """
    return [10.0 ** (k / per_decade) for k in range(low * per_decade, high * per_decade + 1)]


#: Decade ranges of the weight sweeps.
RANGES = {"wd_pole": (-4, 5), "wu_gain": (-5, 0), "wu_corner": (0, 6), "ws_gain": (0, 4)}
CLASSICAL_RATIOS = (1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0)
CLASSICAL_OMEGA_V = (2 * math.pi * 200, 2 * math.pi * 500, 2 * math.pi * 1000)


@dataclass(frozen=True)
class StudyPlan:
    """How much of the study to run.

    Attributes
    ----------
    per_decade : int
        Points per decade of the weight sweeps (the discrete-synthesis and paper-formulation
        lines use the same grid; the stability map half of it).
    parameters : tuple of str
        Which weight parameters to sweep.
    discrete : bool
        Also sweep with the direct discrete-time synthesis.
    paper_formulation : bool
        Also sweep the Wd pole in the paper's formulation (structure only, no runs).
    stability_map : bool
        The (Wd pole, Wu gain) map of discrete stability.
    classical : bool
        The classical ICOV ratio lines.
    bisection_tolerance : float
        Final bracket of a refined boundary, decades.
    max_boundaries_per_line : int
    """

    per_decade: int = 4
    parameters: tuple[str, ...] = tuple(RANGES)
    discrete: bool = True
    paper_formulation: bool = True
    stability_map: bool = True
    classical: bool = True
    bisection_tolerance: float = 0.01
    max_boundaries_per_line: int = 3

    @classmethod
    def quick(cls) -> StudyPlan:
        """A coarse plan (a few minutes less): 2 points a decade, no map."""
        return cls(per_decade=2, stability_map=False, bisection_tolerance=0.05)


def weight_lines(plan: StudyPlan, method: str, formulation: str = "physical", simulate_run=True):
    """The weight-sweep lines of a method: ``{line name: points}``."""
    lines = {}
    for parameter in plan.parameters:
        low, high = RANGES[parameter]
        name = f"{method}/{formulation}/{parameter}"
        lines[name] = [
            make_point(
                parameter,
                value,
                method,
                line=name,
                formulation=formulation,
                simulate_run=simulate_run,
            )
            for value in log_values(low, high, plan.per_decade)
        ]
    return lines


def map_lines(plan: StudyPlan) -> dict[str, list[dict]]:
    """The stability map: Wd-pole lines, one per Wu gain (continuous, not simulated)."""
    per = max(1, plan.per_decade // 2)
    lines = {}
    for wu_gain in log_values(*RANGES["wu_gain"], per):
        name = f"map/wu_gain={wu_gain:.3g}"
        weights = WeightParameters(wu_gain=wu_gain)
        lines[name] = [
            make_point("wd_pole", v, line=name, weights=weights, simulate_run=False)
            for v in log_values(*RANGES["wd_pole"], per)
        ]
    return lines


def classical_lines() -> dict[str, list[dict]]:
    """Classical ICOV at the study's ratios, for fixed outer bandwidths and a fixed inner one."""
    lines = {}
    for omega_v in CLASSICAL_OMEGA_V:
        name = f"classical/omega_v={omega_v / (2 * math.pi):.0f}Hz"
        lines[name] = [
            make_point(
                "icov_ratio_at_omega_v",
                ratio,
                "classical",
                line=name,
                config_changes={"icov_omega_v": omega_v, "icov_omega_i": ratio * omega_v},
            )
            for ratio in CLASSICAL_RATIOS
        ]
    name = "classical/omega_i=2000Hz"
    lines[name] = [
        make_point("icov_ratio_at_omega_i", ratio, "classical", line=name)
        for ratio in CLASSICAL_RATIOS
    ]
    return lines


def structure_points() -> list[dict]:
    """Designs that isolate what makes the ICOV structure appear (the paper's question 3)."""
    variants = (
        ("case IV", {}),
        ("case IV, Ws without the LC factor", {"ws_lc_factor": False}),
        ("Wd = 1 over the band (pole at 1e9 rad/s, like case II)", {"wd_pole": 1e9}),
        ("case IV, Wu gain 1e-3", {"wu_gain": 1e-3}),
    )
    points = []
    for formulation in ("physical", "paper"):
        for label, changes in variants:
            weights = replace(WeightParameters(), **changes)
            point = make_point(
                "wd_pole",
                weights.wd_pole,
                line=f"structure/{formulation}/{label}",
                formulation=formulation,
                weights=weights,
                simulate_run=formulation == "physical",
            )
            point["label"] = label
            points.append(point)
    return points
