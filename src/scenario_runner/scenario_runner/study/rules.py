"""The rules that choose each qualitative statement of ``study.md`` from the numbers.

Every function here takes measured numbers and returns the key of the statement that applies
(the text for each key is in :mod:`scenario_runner.study.text`); the thresholds are the named
constants below. A rule sees only numbers, so a test can move them across a threshold and watch
the statement change.

Examples
--------
>>> correlation_trend(0.9), correlation_trend(-0.1)
('rises', 'none')
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: |Spearman rank correlation| from which a quantity is said to follow a parameter.
STRONG_CORRELATION = 0.7
#: Largest max/min factor of a bandwidth over a line for it to "hardly follow" the weights.
PINNED_SPREAD = 3.0
#: omega_v / omega_lc at most this (and at least 1) is "just above the LC resonance".
NEAR_RESONANCE = 3.0
#: Smallest max/min factor of omega_v along a line for a weight to "move omega_v far".
FAR_SPREAD = 10.0
#: Largest spread of omega_v / (Ws crossover) along the Ws gain for omega_v to follow Ws.
CROSSOVER_SPREAD = 3.0
#: Largest factor between the median norm-peak frequency and omega_v to be "around" omega_v.
NEAR_OUTER = 3.0
#: gamma within this fraction above a line's smallest gamma is "at its floor".
GAMMA_FLOOR = 0.1
#: Decades of ratio among designs at the gamma floor to say the ratio moves at fixed gamma.
RATIO_DECADES_AT_FLOOR = 1.0
#: max |K3|/|K2| at most this: the controller does not use the i_inv measurement.
K3_UNUSED = 1e-6
#: max |K3|/|K2| at least this: the controller uses the i_inv measurement.
K3_USED = 0.1
#: max |K3|/|K2| above this: K3 dominates K2.
K3_DOMINATES = 1.0
#: Reachable component of the i_inv state at most this: no exogenous input reaches it.
UNREACHABLE = 1e-6
#: Largest max/min factor of omega_v at several boundaries to call them one controller.
SAME_CONTROLLER_SPREAD = 1.05
#: A working design with a ratio this many times below the chosen one: no lower bound.
NO_BOUND_FACTOR = 10.0
#: Working ratios below this are "far below 1".
FAR_BELOW_ONE = 0.1
#: The paper's ratio for case IV (its Table II) and the decades from it that still "match".
PAPER_CASE_IV_RATIO = 1e3
ORDER_OF_MAGNITUDE = 1.0
#: Largest factor between a fitted gamma and the paper's for a plant to "reproduce" Table II.
PAPER_FIT_FACTOR = 1.1


def _finite(values: Sequence[float]) -> list[float]:
    return [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]


def spread(values: Sequence[float]) -> float:
    """max/min of the finite positive values (nan when there are none).

    Examples
    --------
    >>> spread([2.0, 8.0, float("nan")])
    4.0
    """
    positive = [v for v in _finite(values) if v > 0]
    return max(positive) / min(positive) if positive else math.nan


def correlation_trend(rho: float) -> str:
    """``rises``, ``falls`` (``|rho| >= STRONG_CORRELATION``), ``none`` or ``unranked`` (nan)."""
    if not math.isfinite(rho):
        return "unranked"
    if rho >= STRONG_CORRELATION:
        return "rises"
    if rho <= -STRONG_CORRELATION:
        return "falls"
    return "none"


def correlation_signs(rhos: Sequence[float]) -> str:
    """Among the strong correlations: ``none`` strong, ``mixed`` signs, or ``one sign``."""
    strong = [r for r in _finite(rhos) if abs(r) >= STRONG_CORRELATION]
    if not strong:
        return "none"
    return "mixed" if min(strong) < 0 < max(strong) else "one sign"


def outer_bandwidth_pinning(omega_v_over_lc: Sequence[float]) -> str:
    """How omega_v (in units of omega_lc) moves along the Wu and Ws lines.

    ``at resonance`` (within ``PINNED_SPREAD`` and between 1 and ``NEAR_RESONANCE`` times
    omega_lc), ``pinned`` (within ``PINNED_SPREAD`` elsewhere) or ``moves``.
    """
    values = _finite(omega_v_over_lc)
    if not values or not spread(values) <= PINNED_SPREAD:
        return "moves"
    if 1.0 <= min(values) and max(values) <= NEAR_RESONANCE:
        return "at resonance"
    return "pinned"


def monotonic_lines(rhos: Sequence[float]) -> str:
    """``all`` lines' correlations strong, ``some`` or ``none``."""
    values = _finite(rhos)
    strong = [abs(r) >= STRONG_CORRELATION for r in values]
    if strong and all(strong):
        return "all"
    return "some" if any(strong) else "none"


def omega_v_reach(wd_spread: float, other_spread: float) -> str:
    """Whether the Wd pole moves omega_v far (``FAR_SPREAD``) and the other weights do not."""
    wd_far = math.isfinite(wd_spread) and wd_spread >= FAR_SPREAD
    others_far = math.isfinite(other_spread) and other_spread >= FAR_SPREAD
    if wd_far and not others_far:
        return "only wd"
    if wd_far:
        return "several"
    return "none"


def where_extreme(value_at_extreme: float, icov_like_values: Sequence[float]) -> str:
    """Where on a line an extreme lies against its ICOV-like range: ``below``, ``above``,
    ``inside`` or ``no range`` (no ICOV-like design)."""
    like = _finite(icov_like_values)
    if not like:
        return "no range"
    if value_at_extreme < min(like):
        return "below"
    if value_at_extreme > max(like):
        return "above"
    return "inside"


def crossover_following(omega_v_over_crossover: Sequence[float]) -> str:
    """``follows`` when omega_v / (Ws crossover) stays within ``CROSSOVER_SPREAD``."""
    return "follows" if spread(omega_v_over_crossover) < CROSSOVER_SPREAD else "does not follow"


def channels_fade(low_end: Sequence[float], icov_like: Sequence[float]) -> str:
    """``fade`` when every low-end current bandwidth is below every ICOV-like one, ``kept``
    otherwise, ``unknown`` when either side is empty."""
    low, like = _finite(low_end), _finite(icov_like)
    if not low or not like:
        return "unknown"
    return "fade" if max(low) < min(like) else "kept"


def gamma_explains(rho_omega_i: float, rho_omega_v: float) -> str:
    """``neither`` bandwidth follows gamma strongly, or ``some`` does."""
    values = _finite([rho_omega_i, rho_omega_v])
    return "some" if any(abs(v) >= STRONG_CORRELATION for v in values) else "neither"


def peak_place(peak_over_omega_v_median: float) -> str:
    """The median norm-peak frequency against omega_v: ``around`` (within ``NEAR_OUTER``),
    ``below``, ``above``, or ``unknown``."""
    x = peak_over_omega_v_median
    if not math.isfinite(x) or x <= 0:
        return "unknown"
    if x < 1 / NEAR_OUTER:
        return "below"
    if x > NEAR_OUTER:
        return "above"
    return "around"


def gamma_predicts_ratio(rho: float) -> str:
    """``predicts`` when the pooled rank correlation of gamma with the ratio is strong."""
    return "predicts" if math.isfinite(rho) and abs(rho) >= STRONG_CORRELATION else "does not"


def ratio_at_gamma_floor(
    gammas: Sequence[float], ratios: Sequence[float]
) -> tuple[str, int, float]:
    """Designs whose gamma is within ``GAMMA_FLOOR`` of the line's smallest: ``(key, how
    many, decades their ratio spans)``; key ``moves`` when it spans at least
    ``RATIO_DECADES_AT_FLOOR`` decades, else ``fixed``."""
    pairs = [
        (g, r)
        for g, r in zip(gammas, ratios, strict=True)
        if math.isfinite(g) and math.isfinite(r) and r > 0
    ]
    if not pairs:
        return "fixed", 0, math.nan
    floor = min(g for g, _ in pairs)
    at_floor = [r for g, r in pairs if g <= floor * (1 + GAMMA_FLOOR)]
    decades = math.log10(max(at_floor) / min(at_floor))
    return ("moves" if decades >= RATIO_DECADES_AT_FLOOR else "fixed"), len(at_floor), decades


def k3_use(k3_over_k2_max: float) -> str:
    """``unused`` (``<= K3_UNUSED``), ``used`` (``>= K3_USED``), ``weak`` or ``unknown``."""
    if not math.isfinite(k3_over_k2_max):
        return "unknown"
    if k3_over_k2_max <= K3_UNUSED:
        return "unused"
    return "used" if k3_over_k2_max >= K3_USED else "weak"


def k3_dominates(k3_over_k2_max: float) -> bool:
    """max |K3|/|K2| above ``K3_DOMINATES``."""
    return math.isfinite(k3_over_k2_max) and k3_over_k2_max > K3_DOMINATES


def i_inv_reachability(paper: float, physical: float) -> str:
    """``structural``: i_inv unreachable from the exogenous inputs in the paper's generalized
    plant and reachable in the physical one; otherwise ``not structural``."""
    return "structural" if paper <= UNREACHABLE < physical else "not structural"


def lc_factor_role(with_lc: float, without_lc: float, limit: float) -> str:
    """What the LC factor of Ws does to the K2/K3 mismatch against the ICOV-like limit:
    ``not needed`` (both within), ``needed`` (only with it), ``hinders`` (only without it),
    ``neither`` (neither within) or ``unknown``."""
    if not (math.isfinite(with_lc) and math.isfinite(without_lc)):
        return "unknown"
    inside_with, inside_without = with_lc <= limit, without_lc <= limit
    if inside_with and inside_without:
        return "not needed"
    if inside_with:
        return "needed"
    return "hinders" if inside_without else "neither"


def ratio_lower_bound(chosen_ratio: float, smallest_working_ratio: float) -> str:
    """``unbounded`` when some working design (ICOV-like or not) has a ratio
    ``NO_BOUND_FACTOR`` times below the chosen one, else ``bounded``."""
    if not (math.isfinite(chosen_ratio) and math.isfinite(smallest_working_ratio)):
        return "bounded"
    return "unbounded" if smallest_working_ratio * NO_BOUND_FACTOR <= chosen_ratio else "bounded"


def failure_kinds(unstable: int, slow: int) -> str:
    """Why the designs beyond boundaries fail: ``unstable``, ``slow``, ``both`` or ``none``."""
    if unstable and slow:
        return "both"
    if unstable:
        return "unstable"
    return "slow" if slow else "none"


def same_controller(omega_v: Sequence[float]) -> bool:
    """Several boundaries whose omega_v agree within ``SAME_CONTROLLER_SPREAD``."""
    values = _finite(omega_v)
    return len(values) > 1 and spread(values) < SAME_CONTROLLER_SPREAD


def omega_v_separates(slow: Sequence[float], working: Sequence[float]) -> str:
    """``separates`` when every too-slow design has a smaller omega_v than every working one,
    ``overlaps`` otherwise."""
    slow, working = _finite(slow), _finite(working)
    if slow and working and max(slow) < min(working):
        return "separates"
    return "overlaps"


def share(count: int, total: int) -> str:
    """``all``, ``none``, or ``some`` of ``total`` (``none`` when there are none)."""
    if total and count == total:
        return "all"
    return "some" if count else "none"


def below_one(ratio: float) -> str:
    """``far below`` (< ``FAR_BELOW_ONE``), ``below`` (< 1), ``not below`` 1."""
    if math.isfinite(ratio) and ratio < FAR_BELOW_ONE:
        return "far below"
    return "below" if math.isfinite(ratio) and ratio < 1 else "not below"


def matches_paper_order(ratio: float, paper: float = PAPER_CASE_IV_RATIO) -> str:
    """``matches`` when ``ratio`` is within ``ORDER_OF_MAGNITUDE`` decades of the paper's."""
    if not (math.isfinite(ratio) and ratio > 0):
        return "unknown"
    return "matches" if abs(math.log10(ratio / paper)) < ORDER_OF_MAGNITUDE else "differs"


def paper_fit(gammas: Sequence[float | None], paper: Sequence[float]) -> str:
    """``reproduces`` when every gamma is within ``PAPER_FIT_FACTOR`` of the paper's, else
    ``does not reproduce`` (a missing gamma never reproduces)."""
    for gamma, target in zip(gammas, paper, strict=True):
        if gamma is None or not (math.isfinite(gamma) and gamma > 0):
            return "does not reproduce"
        if abs(math.log(gamma / target)) > math.log(PAPER_FIT_FACTOR):
            return "does not reproduce"
    return "reproduces"


def over_set_answer(
    working: int, checked: int, working_over_set: int, smallest_ratio_over_set: float
) -> str:
    """The answer over the whole operating set for one method: ``no working design`` (none
    works at nominal), ``unchecked`` (some working designs' records predate the set check),
    ``none`` (no working design works over the set), ``smallest`` (a smallest ICOV-like ratio
    exists) or ``no ICOV reading`` (designs work over the set, none reads as an ICOV loop)."""
    if working == 0:
        return "no working design"
    if checked < working:
        return "unchecked"
    if math.isfinite(smallest_ratio_over_set):
        return "smallest"
    return "none" if working_over_set == 0 else "no ICOV reading"
