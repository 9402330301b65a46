"""The findings of ``study.md`` past the three questions: the smallest working ratio, the
classical ICOV loop, the direct discrete-time synthesis, the differences from the paper.

Every qualitative statement is picked by a rule of :mod:`scenario_runner.study.rules` from the
numbers it rests on; the sentences for each outcome are here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from hinf_controller.config import ControllerConfig
from scenario_runner.study import rules
from scenario_runner.study.data import _fmt
from scenario_runner.study.text import (
    _failure,
    _ok,
    _span,
    _table,
    _works_ranges,
)
from scenario_runner.study.verdicts import Spec, _number, icov_like, stable_as_sampled, works

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult


#: The weight parameters as the text names them.
WEIGHT_NAMES = {
    "wd_pole": "the Wd pole",
    "wu_gain": "the Wu gain",
    "wu_corner": "the Wu corner",
    "ws_gain": "the Ws gain",
}


def _smallest_working_ratio(result: StudyResult, spec: Spec, method: str, key: str) -> float:
    """Smallest ratio of any working design of a method, ICOV-like or not (grid and trials)."""
    pool = [r for n, rs in result.lines.items() if n.startswith(f"{method}/physical/") for r in rs]
    pool += [r for b in result.boundaries if b["method"] == method for r in b["evaluations"]]
    ratios = [_number(r, key) for r in pool if works(r, spec)]
    ratios = [v for v in ratios if math.isfinite(v) and v > 0]
    return min(ratios) if ratios else math.nan


def _choice_text(result: StudyResult, spec: Spec) -> list[str]:
    text = [
        "Method: every weight line is swept on its grid; where the verdict *works as "
        "sampled* changes between neighbours, and next to the line's smallest ICOV-like "
        "working ratio, the parameter is bisected (in log, two trial points per round on two "
        f"cores) to {result.plan.bisection_tolerance:g} decades. The chosen design is the "
        "working, ICOV-like design with the smallest ratio over all lines and trials.",
        "",
    ]
    rows = []
    for b in result.boundaries:
        good, bad = b["good"], b["bad"]
        rows.append(
            [
                b["line"],
                b["predicate"],
                good["value"],
                bad["value"],
                good.get("bandwidth_ratio")
                if b["method"] != "discrete"
                else good.get("sampled_bandwidth_ratio"),
                good.get("omega_i") if b["method"] != "discrete" else good.get("sampled_omega_i"),
                good.get("omega_v") if b["method"] != "discrete" else good.get("sampled_omega_v"),
                good.get("gamma"),
                _failure(bad, spec),
            ]
        )
    if rows:
        text += _table(
            [
                "line",
                "boundary of",
                "last good",
                "first bad",
                "ratio at good",
                "omega_i",
                "omega_v",
                "gamma",
                "beyond it",
            ],
            rows,
        )
        text.append("")
    w_r = ControllerConfig().parameters.omega_r
    for method in ("continuous", "discrete"):
        best = result.chosen.get(f"{method}/bandwidth_ratio")
        if not best:
            text.append(f"- {method}: no design is both working and ICOV-like.")
            continue
        text.append(
            f"- **{method}**: smallest working ICOV-like ratio {_fmt(best.get('bandwidth_ratio'))} "
            f"(sampled reading {_fmt(best.get('sampled_bandwidth_ratio'))}, -K3 reading "
            f"{_fmt(best.get('ratio_k3'))}) at {best['parameter']} = {best['value']:.4g} on "
            f"{best['line']}: omega_i {_fmt(best.get('omega_i'))}, omega_v "
            f"{_fmt(best.get('omega_v'))} rad/s, gamma {_fmt(best.get('gamma'))}, K2/K3 mismatch "
            f"{_fmt(best.get('k2_k3_mismatch_below_omega_i'))}, discrete spectral radius "
            f"{_fmt(best.get('discrete_spectral_radius'), 5)}."
        )
        if _number(best, "omega_i") < w_r:
            smallest = _smallest_working_ratio(result, spec, method, "bandwidth_ratio")
            bound = {
                "unbounded": "the ratio can be pushed toward 0 with designs that still work "
                f"(down to {_fmt(smallest)}, no longer ICOV-like), so stability sets no lower "
                "bound on it.",
                "bounded": f"no working design has a ratio {rules.NO_BOUND_FACTOR:g} times "
                f"smaller (the smallest is {_fmt(smallest)}).",
            }[rules.ratio_lower_bound(_number(best, "bandwidth_ratio"), smallest)]
            text.append(
                f"  Its inner loop reading has omega_i = {_fmt(best.get('omega_i'))} rad/s, "
                f"below the grid frequency {w_r:.4g} rad/s: the K2 and K3 channels are small and "
                "the controller works on the voltage error nearly alone. The K2/K3 test passes "
                f"(both are small together), yet there is no inner loop to speak of: {bound}"
            )
    stability = [
        b for b in result.boundaries if b["method"] == "continuous" and b["predicate"] == "works"
    ]
    if stability:
        ratios = [_number(b["good"], "bandwidth_ratio") for b in stability]
        unstable = sum(not stable_as_sampled(b["bad"]) for b in stability)
        rate = ControllerConfig().parameters.control_rate_hz
        beyond = {
            "unstable": "the first failing design beyond each is unstable as sampled: the "
            f"bandwidths become too high for {rate / 1e3:g} kHz with one sample of delay.",
            "slow": "the first failing design beyond each is still stable as sampled and "
            f"misses the {spec.settle_cycles:g}-cycle settling or the disturbance spec.",
            "both": f"beyond {unstable} of them the first failing design is unstable as "
            f"sampled (too fast for {rate / 1e3:g} kHz with one sample of delay), beyond "
            f"the others it misses the {spec.settle_cycles:g}-cycle settling or the "
            "disturbance spec.",
            "none": "",
        }[rules.failure_kinds(unstable, len(stability) - unstable)]
        text.append(
            f"- At the continuous designs' *works* boundaries the ratio is "
            f"{', '.join(_fmt(r) for r in ratios)}: {beyond}"
        )
        omegas = [_number(b["good"], "omega_v") for b in stability]
        inner = [_number(b["good"], "omega_i_k3") for b in stability]
        if rules.same_controller(omegas):
            names = list(dict.fromkeys(WEIGHT_NAMES[b["parameter"]] for b in stability))
            moved = ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]
            every = "both" if len(names) == 2 else "all"
            text.append(
                f"  The {len(stability)} boundaries, on different weights, end at the same "
                f"controller: omega_v {min(omegas):.4g} - {max(omegas):.4g} rad/s, omega_i "
                f"(-K3) {min(inner):.4g} - {max(inner):.4g} rad/s. {moved[0].upper()}{moved[1:]} "
                f"{every} lead to it: the design stops working at one bandwidth, whatever weight "
                "moved it there."
            )
        elif len(stability) > 1:
            text.append(
                f"  The {len(stability)} boundaries end at different controllers: omega_v "
                f"{min(omegas):.4g} - {max(omegas):.4g} rad/s, omega_i (-K3) {min(inner):.4g} - "
                f"{max(inner):.4g} rad/s."
            )
    if result.validation:
        text += ["", "Validation runs of the chosen designs and their neighbours:", ""]
        text += _table(
            [
                "method",
                "role",
                "line",
                "value",
                "ratio",
                "runner",
                "tracking cycles",
                "disturbance cycles",
                "disturbance peak %",
                "works",
                "gamma through ROS / record's",
            ],
            [
                [
                    e["method"],
                    e["role"],
                    e.get("line"),
                    e["value"],
                    e.get("bandwidth_ratio"),
                    e.get("runner", e.get("error", "")),
                    e.get("tracking_settling_cycles"),
                    e.get("disturbance_settling_cycles"),
                    100 * e["disturbance_peak_relative"]
                    if isinstance(e.get("disturbance_peak_relative"), float)
                    else None,
                    e.get("works"),
                    _ros_gamma(e),
                ]
                for e in result.validation
            ],
        )
    return text


def _classical_text(result: StudyResult, spec: Spec) -> list[str]:
    text = []
    records = []
    for name, line in result.lines.items():
        if not name.startswith("classical/"):
            continue
        records += _ok(line)
        good = [r["value"] for r in line if works(r, spec)]
        unstable = [
            r["value"] for r in line if r.get("status") == "ok" and not r.get("discrete_stable")
        ]
        refined = [b for b in result.boundaries if b["line"] == name]
        detail = "; ".join(
            f"boundary between ratio {b['good']['value']:.3g} (works) and {b['bad']['value']:.3g} "
            f"({_failure(b['bad'], spec)})"
            for b in refined
        )
        text.append(
            f"- {name}: works at designed ratios {', '.join(f'{v:g}' for v in good) or 'none'}; "
            "discrete loop with delay unstable at "
            f"{', '.join(f'{v:g}' for v in unstable) or 'none'}"
            + (f"; {detail}" if detail else "")
            + "."
        )
    grid = list(records)
    for b in result.boundaries:
        if b["method"] == "classical":
            records += [b["good"], b["bad"], *b["evaluations"]]
    stable = [r for r in records if r.get("discrete_stable")]
    unstable = [r for r in records if r.get("status") == "ok" and not r.get("discrete_stable")]
    slow = [r for r in stable if r.get("simulated") and not works(r, spec)]
    fine = [r for r in stable if works(r, spec)]
    if unstable and stable:
        wi = "icov_omega_i_target"
        wv = "icov_omega_v_target"
        top_stable = max(_number(r, wi) for r in stable)
        odd = sorted(
            {(_number(r, wi), _number(r, wv)) for r in unstable if _number(r, wi) <= top_stable}
        )
        sentence = (
            f"- Across all classical designs (grid and bisection) the smallest omega_i of an "
            f"unstable one is {min(_number(r, wi) for r in unstable):.4g} rad/s and the largest "
            f"omega_i of a stable one {top_stable:.4g} rad/s"
        )
        if odd:
            sentence += (
                f"; the {len(odd)} unstable designs below that have omega_v >= "
                f"{min(b for _, b in odd):.4g} rad/s"
            )
        if slow and fine:
            slow_v, fine_v = [_number(r, wv) for r in slow], [_number(r, wv) for r in fine]
            sentence += (
                f". Stable designs that miss the two-cycle spec have omega_v <= "
                f"{max(slow_v):.4g} rad/s, working ones omega_v >= {min(fine_v):.4g} rad/s "
                + {
                    "overlaps": "(the settling depends on both bandwidths)",
                    "separates": "(omega_v alone separates them)",
                }[rules.omega_v_separates(slow_v, fine_v)]
            )
        unit_ratio = [r for r in records if works(r, spec) and r["value"] <= 1.0]
        if unit_ratio:
            limits = ", or ".join(
                reason
                for reason, present in (
                    ("too fast for the delay", bool(unstable)),
                    ("too slow for two cycles", bool(slow)),
                )
                if present
            )
            sentence += (
                f". Ratio 1 itself works (omega_v = {_number(unit_ratio[0], wv):.4g} rad/s): "
                f"what stops the classical loop is an absolute bandwidth ({limits}), which a "
                "fixed omega_v or omega_i turns into a ratio window"
            )
        sentence += "."
        text.append(sentence)
    measured = [r for r in grid if math.isfinite(_number(r, "bandwidth_ratio"))]
    lower = sum(_number(r, "bandwidth_ratio") < r["value"] for r in measured)
    compared = {
        "all": "The measured (-3 dB) ratios of the classical loops are below the designed ones "
        "(the PR term and the inner loop's lag move the closed-loop bandwidths)",
        "some": f"The measured (-3 dB) ratios of the classical loops are below the designed "
        f"ones in {lower} of {len(measured)} designs",
        "none": "The measured (-3 dB) ratios of the classical loops are not below the designed "
        "ones",
    }[rules.share(lower, len(measured))]
    best = result.chosen.get("continuous/bandwidth_ratio") or {}
    hinf = {
        "far below": "the H-infinity designs work at measured ratios far below 1",
        "below": "the H-infinity designs work at measured ratios below 1",
        "not below": "no H-infinity design works at a measured ratio below 1",
    }[rules.below_one(_number(best, "bandwidth_ratio"))]
    text.append(f"- {compared}; {hinf}.")
    return text


def _discrete_text(result: StudyResult, spec: Spec) -> list[str]:
    from scenario_runner.study.points import PARAMETERS

    rows = []
    above = total = 0
    rescued = rescued_unstable = 0
    for parameter in PARAMETERS:
        c = result.lines.get(f"continuous/physical/{parameter}")
        d = result.lines.get(f"discrete/physical/{parameter}")
        if not c or not d:
            continue
        for rc, rd in zip(c, d, strict=False):
            if rc["value"] == rd["value"] and rc.get("status") == rd.get("status") == "ok":
                total += 1
                above += _number(rd, "gamma") >= _number(rc, "gamma") * 0.99
            if rc["value"] == rd["value"] and works(rd, spec) and not works(rc, spec):
                rescued += 1
                rescued_unstable += not stable_as_sampled(rc)
        rows.append(
            [
                PARAMETERS[parameter][1],
                _works_ranges(c, spec),
                _works_ranges(d, spec),
                _span(_ok(c), "gamma"),
                _span(_ok(d), "gamma"),
                _span([r for r in c if works(r, spec)], "sampled_bandwidth_ratio"),
                _span([r for r in d if works(r, spec)], "sampled_bandwidth_ratio"),
            ]
        )
    discrete = [r for n, rs in result.lines.items() if n.startswith("discrete/") for r in rs]
    verified = _ok(discrete)
    stable = [r for r in verified if r.get("discrete_stable")]
    cost = {
        "all": ": it is the sampled-data cost including the delay.",
        "some": ": not always, so it is not simply the sampled-data cost of the delay.",
        "none": ": the discrete gamma is never the higher one.",
    }[rules.share(above, total)]
    text = [
        "The discrete generalized plant: exact ZOH plant (every input held), Tustin weights, "
        "one unit delay between the controller output and the bridge, Wu on the command, the "
        "same sensor noise; balanced (TB01ID) before SLICOT SB10DD. gamma is bisected on "
        "SB10DD plus a stable closed loop and its AB13DD norm, then verified by both norm "
        "methods on the discrete closed loop (verified_hinf_norm, up to the Nyquist "
        "frequency). The controller runs as synthesized: nothing is residualized or "
        "discretized afterwards.",
        "",
        *_table(
            [
                "weight parameter",
                "continuous+discretized works for",
                "discrete synthesis works for",
                "gamma (continuous)",
                "gamma (discrete)",
                "sampled ratio, working (continuous)",
                "sampled ratio, working (discrete)",
            ],
            rows,
        ),
        "",
        f"- {len(verified)} of {len(discrete)} discrete syntheses verified; {len(stable)} of "
        f"them are stable with the delay in the sampled loop (the plant, not the "
        "weighted model).",
        f"- At the same weights the discrete gamma is at or above the continuous one in "
        f"{above} of {total} pairs{cost}",
    ]
    c_best = result.chosen.get("continuous/sampled_bandwidth_ratio")
    d_best = result.chosen.get("discrete/sampled_bandwidth_ratio")
    bounds = [
        rules.ratio_lower_bound(
            _number(best or {}, "sampled_bandwidth_ratio"),
            _smallest_working_ratio(result, spec, method, "sampled_bandwidth_ratio"),
        )
        for method, best in (("continuous", c_best), ("discrete", d_best))
    ]
    sentence = (
        f"- Smallest working ICOV-like sampled ratio: continuous design discretized "
        f"afterwards {_fmt(c_best.get('sampled_bandwidth_ratio') if c_best else None)}, direct "
        f"discrete synthesis {_fmt(d_best.get('sampled_bandwidth_ratio') if d_best else None)}. "
        + {
            2: "Neither is bounded below by stability (working designs that are not ICOV-like "
            "go ten times lower); ",
            1: "Only one of them has working designs ten times lower (not ICOV-like); ",
            0: "No working design of either method has an sampled ratio ten times lower; ",
        }[bounds.count("unbounded")]
        + "the difference that matters is the range of weights that still works (table): "
    )
    sentence += {
        "all": f"the direct design keeps working at {rescued} grid points where the continuous "
        "design, unaware of the delay, becomes unstable once discretized.",
        "some": f"the direct design keeps working at {rescued} grid points where the "
        f"continuous design does not ({rescued_unstable} of them unstable once discretized, "
        "the others too slow).",
        "none": f"the direct design keeps working at {rescued} grid points where the "
        "continuous design, still stable once discretized, misses the spec.",
    }[rules.share(rescued_unstable, rescued)]
    if not rescued:
        sentence = (
            sentence.rsplit(": ", 1)[0]
            + ": at no grid point does only the direct "
            + ("design work.")
        )
    text.append(sentence)
    return text


def _differences_text(result: StudyResult, spec: Spec, base: dict) -> list[str]:
    wd = _ok(result.lines.get("continuous/physical/wd_pole", []))
    low = [r for r in wd if r["value"] <= 1e-3]
    passing = sum(works(r, spec) for r in low)
    like = sum(icov_like(r, spec) for r in low)
    order = {
        "matches": "the order of magnitude of the ratio does match.",
        "differs": "the order of magnitude of the ratio does not match either.",
        "unknown": "the ratio cannot be compared.",
    }[rules.matches_paper_order(_number(base, "bandwidth_ratio"))]
    icov = {
        "none": "with no ICOV reading",
        "some": f"{like} of them ICOV-like",
        "all": "all ICOV-like",
    }[rules.share(like, len(low))]
    run = {
        "all": f"and they work: {passing} of {len(low)} pass the run.",
        "some": f"and only {passing} of {len(low)} pass the run.",
        "none": f"and they fail, as in the paper: {passing} of {len(low)} pass the run.",
    }[rules.share(passing, len(low))]
    paper = [r for r in _ok(result.structure) if r["config"]["formulation"] == "paper"]
    paper += _ok(result.lines.get("continuous/paper/wd_pole", []))
    k3_paper = max((_number(r, "k3_over_k2_max") for r in paper), default=math.nan)
    structure = (
        "- The paper's formulation cannot produce K2 = -K3 (K3 is identically zero, see question 3)"
        if rules.k3_use(k3_paper) == "unused"
        else f"- In the paper's formulation K3 is not zero here (max |K3|/|K2| {_fmt(k3_paper)})"
    )
    structure += (
        "; the approximate ICOV structure appears only in the physical formulation."
        if icov_like(base, spec)
        else "; case IV is not ICOV-like in the physical formulation either."
    )
    best = result.chosen.get("continuous/bandwidth_ratio") or {}
    smallest = _smallest_working_ratio(result, spec, "continuous", "bandwidth_ratio")
    pushed = {
        "far below": "working H-infinity designs have ratios well below 1",
        "below": "working H-infinity designs have ratios below 1",
        "not below": "no working ICOV-like H-infinity design has a ratio below 1",
    }[rules.below_one(_number(best, "bandwidth_ratio"))]
    bound = {
        "unbounded": " and no stability bound on the ratio itself was found: what limits a "
        "design as sampled is its absolute bandwidth against the sample rate and the delay.",
        "bounded": ".",
    }[rules.ratio_lower_bound(_number(best, "bandwidth_ratio"), smallest)]
    text = [
        f"- Case IV: the paper reports omega_i/omega_v ~ 1e3 and gamma 2.395; measured here "
        f"{_fmt(base.get('bandwidth_ratio'))} and {_fmt(base.get('gamma'))} (verified norm). "
        "The plant parameters of the paper are not given, so its numbers cannot be expected to "
        f"match exactly; {order}",
        f"- The paper: Wd = 1/(s/1e-4+1) gives a ratio ~1e-2 and an oscillatory, unstable "
        f"simulation. Here the Wd poles <= 1e-3 give K2-reading ratios "
        f"{_span(low, 'bandwidth_ratio')} {icov} (mismatch "
        f"{_span(low, 'k2_k3_mismatch_below_omega_i')}), {run}",
        structure,
        "- The paper concludes that the ratio can only be pushed to ~1e3; measured here, "
        f"{pushed}{bound}",
    ]
    return text


def _ros_gamma(entry: dict) -> str | None:
    """A ROS validation run's gamma against its record's: ``same`` (the node designed the
    record's controller), else their ratio; None for a run in process."""
    ros, recorded = entry.get("ros_gamma"), entry.get("gamma")
    if not isinstance(ros, float) or not isinstance(recorded, float):
        return None
    return "same" if ros == recorded else f"{ros / recorded:.6g}"
