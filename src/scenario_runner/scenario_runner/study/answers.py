"""The answers of ``study.md`` to the paper's three questions (how the bandwidths follow the
weights, how they follow gamma, what forces the ICOV structure).

Every qualitative statement is picked by a rule of :mod:`scenario_runner.study.rules` from the
numbers it rests on; the sentences for each outcome are here.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from hinf_controller.config import ControllerConfig
from hinf_controller.generalized_plant import build_generalized_plant
from scenario_runner.study import rules
from scenario_runner.study.data import _fmt
from scenario_runner.study.text import (
    _decades,
    _log_rank,
    _ok,
    _span,
    _trend,
    _works_ranges,
)
from scenario_runner.study.verdicts import Spec, _number, icov_like

if TYPE_CHECKING:
    from scenario_runner.study.run import StudyResult


def _q1_text(lines_, spec, wd, wd_like, ws_rows) -> list[str]:
    from scenario_runner.study.points import PARAMETERS

    omega_lc = ControllerConfig().parameters.omega_lc
    text = []
    pinned, other_omega_v, other_rho_i, other_decades = [], [], [], []
    for name, records in lines_.items():
        if not name.startswith("continuous/physical/"):
            continue
        ok = _ok(records)
        label = PARAMETERS[records[0]["parameter"]][1]
        rho_i = _log_rank(ok, "value", "omega_i_k3")
        rho_v = _log_rank(ok, "value", "omega_v")
        like = [r for r in ok if icov_like(r, spec)]
        if records[0]["parameter"] != "wd_pole":
            pinned += [_number(r, "omega_v") / omega_lc for r in ok]
            other_omega_v += [_number(r, "omega_v") for r in ok]
            other_rho_i.append(rho_i)
            other_decades.append(_decades(records))
        text.append(
            f"- **{label}** ({len(ok)} designs): omega_i read from -K3 "
            f"({_span(ok, 'omega_i_k3')} rad/s) {_trend(rho_i)}; omega_v "
            f"({_span(ok, 'omega_v')} rad/s) {_trend(rho_v)}; K2-reading ratio "
            f"{_span(ok, 'bandwidth_ratio')}. {len(like)} designs are ICOV-like. Works as "
            f"sampled for {_works_ranges(records, spec)}."
        )
    pinned = [v for v in pinned if math.isfinite(v)]
    if pinned:
        pinning = rules.outer_bandwidth_pinning(pinned)
        sentence = (
            f"- Along the Wu and Ws lines ({len(pinned)} designs, each weight moved over "
            f"{min(other_decades):.0f} - {max(other_decades):.0f} decades) omega_v stays within "
            f"{min(pinned):.3g} - {max(pinned):.3g} times the LC resonance omega_lc = "
            f"1/sqrt(L_i C) = {omega_lc:.4g} rad/s: "
            + {
                "at resonance": "the outer bandwidth sits just above the filter resonance and "
                "hardly follows these weights.",
                "pinned": f"a factor {rules.spread(pinned):.3g}, so the outer bandwidth hardly "
                "follows these weights.",
                "moves": f"a factor {rules.spread(pinned):.3g}, so these weights do move the "
                "outer bandwidth.",
            }[pinning]
        )
        monotonic = rules.monotonic_lines(other_rho_i)
        sentence += {
            "all": " What they move is the current channel (omega_i read from -K3 changes "
            "monotonically with each of them) and the split of the controller into K2 and K3.",
            "some": " omega_i read from -K3 changes monotonically with some of them only.",
            "none": " omega_i read from -K3 follows none of them monotonically.",
        }[monotonic]
        wd_omega_v = [_number(r, "omega_v") for r in wd]
        reach = rules.omega_v_reach(rules.spread(wd_omega_v), rules.spread(other_omega_v))
        if reach != "none":
            finite = [r for r in wd if math.isfinite(_number(r, "omega_v"))]
            top = max(finite, key=lambda r: _number(r, "omega_v"))
            place = rules.where_extreme(top["value"], [r["value"] for r in wd_like])
            sentence += (
                " Only the Wd pole moves omega_v far"
                if reach == "only wd"
                else " The Wd pole, too, moves omega_v far"
            ) + {
                "below": ", at its low end where the K2 reading degenerates.",
                "above": ", at its high end, above the ICOV-like poles.",
                "inside": ", inside its ICOV-like range.",
                "no range": " (no design of that line is ICOV-like).",
            }[place]
        text.append(sentence)
    if ws_rows:
        ratios = [row[3] for row in ws_rows if math.isfinite(row[3])]
        if ratios:
            verdict = {
                "follows": "so omega_v does follow the crossover of Ws, as the paper suggests",
                "does not follow": "so omega_v does not follow the crossover of Ws (the "
                "paper's suggestion)",
            }[rules.crossover_following(ratios)]
            text.append(
                f"- The Ws crossover moves over {ws_rows[0][1]:.3g} - {ws_rows[-1][1]:.3g} rad/s "
                f"while omega_v / crossover spans {min(ratios):.3g} - {max(ratios):.3g} "
                f"(a factor {rules.spread(ratios):.3g}), {verdict}."
            )
    if wd:
        low = [r for r in wd if not icov_like(r, spec)]
        like_values = [r["value"] for r in wd if icov_like(r, spec)]
        text.append(
            f"- **Wd pole, the paper's candidate for omega_i**: across {wd[0]['value']:.3g} - "
            f"{wd[-1]['value']:.3g} rad/s gamma spans {_span(wd, 'gamma')}, omega_i (K2) "
            f"{_span(wd, 'omega_i')} rad/s, omega_i (-K3) {_span(wd, 'omega_i_k3')} rad/s and "
            f"omega_v {_span(wd, 'omega_v')} rad/s. ICOV-like only for Wd poles "
            + (
                f"{min(like_values):.3g} - {max(like_values):.3g} rad/s"
                if like_values
                else "(none)"
            )
            + f"; at the {len(low)} other poles the K2 reading gives ratios "
            f"{_span(low, 'bandwidth_ratio')} that describe no inner loop"
            + _low_end_clause(wd, spec)
            + "."
        )
    return text


def _low_end(wd, spec) -> tuple[str, float, float]:
    """Whether the -K3 current channel fades below the Wd line's ICOV-like range:
    ``(key, median omega_i (-K3) at the low end, smallest ICOV-like one)``."""
    like = [r for r in wd if icov_like(r, spec)]
    if not like:
        return "unknown", math.nan, math.nan
    start = min(r["value"] for r in like)
    low = [_number(r, "omega_i_k3") for r in wd if r["value"] < start]
    low = [v for v in low if math.isfinite(v)]
    inside = [_number(r, "omega_i_k3") for r in like]
    median = float(np.median(low)) if low else math.nan
    key = rules.channels_fade([median] if low else [], inside)
    return key, median, min(inside)


def _low_end_clause(wd, spec) -> str:
    key, median, smallest = _low_end(wd, spec)
    if key == "fade":
        return (
            f" (below the ICOV-like poles the current channel fades: omega_i read from -K3 is "
            f"{median:.3g} rad/s in the median, against at least {smallest:.3g} rad/s in the "
            "ICOV-like designs, and the controller acts on the voltage error almost alone)"
        )
    if key == "kept":
        return (
            f" (below the ICOV-like poles omega_i read from -K3 is still {median:.3g} rad/s in "
            f"the median, against at least {smallest:.3g} rad/s in the ICOV-like designs: the "
            "current channel stays; only the balance of K2 and K3 is lost)"
        )
    return ""


def _q2_text(rows, result: StudyResult, spec: Spec) -> list[str]:
    pooled = rows[-1]
    values = [v for row in rows[:-1] for v in row[2:] if isinstance(v, float) and math.isfinite(v)]
    strong = sum(abs(v) >= rules.STRONG_CORRELATION for v in values)
    designs = [
        r for n, rs in result.lines.items() if n.startswith("continuous/physical/") for r in _ok(rs)
    ]
    w_r = ControllerConfig().parameters.omega_r
    at_grid = [r for r in designs if abs(_number(r, "norm_peak_frequency") / w_r - 1) < 0.01]
    elsewhere = [r for r in designs if r not in at_grid]
    peak_over_v = [
        _number(r, "norm_peak_frequency") / _number(r, "omega_v")
        for r in elsewhere
        if _number(r, "omega_v") < 1e5
    ]
    peak_over_v = [v for v in peak_over_v if math.isfinite(v)]
    signs = {
        "mixed": ", with signs that differ between lines",
        "one sign": ", all of one sign",
        "none": "",
    }[rules.correlation_signs(values)]
    rho_gi, rho_gv = _log_rank(at_grid, "gamma", "omega_i"), _log_rank(at_grid, "gamma", "omega_v")
    explains = {
        "neither": "so gamma there says nothing about either loop",
        "some": "yet gamma there still follows a bandwidth",
    }[rules.gamma_explains(rho_gi, rho_gv)]
    median = float(np.median(peak_over_v)) if peak_over_v else math.nan
    place = {
        "around": ": there gamma prices the loop around the outer bandwidth.",
        "below": ": there gamma prices the loop below the outer bandwidth.",
        "above": ": there gamma prices the loop above the outer bandwidth.",
        "unknown": ".",
    }[rules.peak_place(median)]
    wd = _ok(result.lines.get("continuous/physical/wd_pole", []))
    floor_key, at_floor, decades = rules.ratio_at_gamma_floor(
        [_number(r, "gamma") for r in wd], [_number(r, "bandwidth_ratio") for r in wd]
    )
    if rules.gamma_predicts_ratio(pooled[2]) == "predicts":
        verdict = f" gamma predicts omega_i/omega_v here (pooled rank correlation {pooled[2]:.2f})."
    else:
        verdict = " gamma does not predict omega_i/omega_v" + (
            f"; equal gammas come with ratios decades apart ({at_floor} designs of the Wd-pole "
            f"line have gamma within {100 * rules.GAMMA_FLOOR:g} % of its floor while their "
            f"ratio spans {decades:.1f} decades)."
            if floor_key == "moves"
            else "."
        )
    text = [
        f"Pooled over the continuous lines the rank correlation of gamma with the ratio is "
        f"{_fmt(pooled[2], 2)}, with omega_i {_fmt(pooled[3], 2)} and with omega_v "
        f"{_fmt(pooled[4], 2)}; {strong} of {len(values)} per-line correlations are strong "
        f"(|rho| >= {rules.STRONG_CORRELATION:g}){signs}.",
        "",
        f"Where gamma is decided explains why: in {len(at_grid)} of {len(designs)} continuous "
        f"designs the closed-loop norm peaks at the grid frequency {w_r:.4g} rad/s (the resonant "
        f"factor of Ws against the sensor noise; their gamma spans {_span(at_grid, 'gamma')}, "
        f"ratios {_span(at_grid, 'bandwidth_ratio')}; rank correlation of gamma with omega_i "
        f"{_fmt(rho_gi, 2)}, with omega_v {_fmt(rho_gv, 2)}), {explains}. In the other "
        f"{len(elsewhere)} the peak sits at "
        + (
            f"{median:.3g} times omega_v in the median (quartiles "
            f"{float(np.percentile(peak_over_v, 25)):.3g} - "
            f"{float(np.percentile(peak_over_v, 75)):.3g})"
            if peak_over_v
            else "other frequencies"
        )
        + place
        + verdict,
    ]
    return text


@functools.cache
def reachable_component(formulation: str) -> float:
    """Norm of the ``i_inv`` state's projection on the subspace of the case IV generalized
    plant reachable from the exogenous inputs (0: no disturbance, reference or noise moves it).
    """
    config = ControllerConfig(formulation=formulation)
    gp = build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)
    blocks = gp.partition()
    A, B1 = blocks["A"], blocks["B1"]
    n = A.shape[0]
    scaled = A / np.linalg.norm(A)
    krylov = np.hstack([np.linalg.matrix_power(scaled, k) @ B1 for k in range(n)])
    U, S, _ = np.linalg.svd(krylov)
    rank = int(np.sum(S > S[0] * 1e-10))
    index = next(i for i, label in enumerate(gp.system.state_labels) if label.endswith("i_inv"))
    unit = np.zeros(n)
    unit[index] = 1.0
    return float(np.linalg.norm(U[:, :rank] @ (U[:, :rank].T @ unit)))


def _q3_text(result: StudyResult, spec: Spec) -> list[str]:
    paper = [r for r in _ok(result.structure) if r["config"]["formulation"] == "paper"]
    physical = {
        r.get("label"): r for r in _ok(result.structure) if r["config"]["formulation"] == "physical"
    }
    k3 = [_number(r, "k3_over_k2_max") for r in paper]
    paper_line = _ok(result.lines.get("continuous/paper/wd_pole", []))
    k3_line = [_number(r, "k3_over_k2_max") for r in paper_line]
    base = physical.get("case IV", {})
    no_lc = physical.get("case IV, Ws without the LC factor", {})
    flat_wd = physical.get("Wd = 1 over the band (pole at 1e9 rad/s, like case II)", {})
    wd = _ok(result.lines.get("continuous/physical/wd_pole", []))
    like = [r["value"] for r in wd if icov_like(r, spec)]
    k3_paper = max(k3 + k3_line) if k3 + k3_line else math.nan
    reach_paper, reach_physical = reachable_component("paper"), reachable_component("physical")
    paper_text = (
        f"- **Paper formulation (u := v_inv - v)**: max |K3|/|K2| over frequency is "
        f"{_fmt(max(k3) if k3 else math.nan)} in the variants above and at most "
        f"{_fmt(max(k3_line) if k3_line else math.nan)} over the whole Wd-pole sweep "
        f"({len(paper_line)} designs): "
        + {
            "unused": "the synthesized controller does not use i_inv at all, so K2 = -K3 "
            "cannot hold and there is no ICOV structure to find.",
            "weak": "the synthesized controller uses i_inv only weakly.",
            "used": "the synthesized controller does use i_inv.",
            "unknown": "nothing can be read about K3.",
        }[rules.k3_use(k3_paper)]
    )
    measured = (
        f"the component of the i_inv state in the subspace reachable from the exogenous inputs "
        f"is {_fmt(reach_paper)} in the paper's generalized plant and {_fmt(reach_physical)} in "
        "the physical one"
    )
    if rules.i_inv_reachability(reach_paper, reach_physical) == "structural":
        paper_text += (
            " The reason is structural: with u := v_inv - v the state i_inv obeys L_i "
            "di_inv/dt = u - R_i i_inv; it is driven by the control alone, no exogenous input "
            f"(reference, load current, noise) reaches it. Measured: {measured}. The filter "
            "Riccati solution Y of the synthesis lives on that subspace; its i_inv row and "
            "column are zero, so the observer gain on the i_inv measurement, the controller "
            "channel K3, vanishes: the controller reconstructs i_inv from its own output, and "
            "the measurement would only add noise."
        )
    else:
        paper_text += f" Measured: {measured}, so reachability does not separate the two."
    base_mismatch = _number(base, "k2_k3_mismatch_below_omega_i")
    physical_text = (
        "- **Physical formulation (u = v_inv)**: i_inv obeys L_i di_inv/dt = v_inv - v - R_i "
        "i_inv, so the capacitor voltage, moved by the load current, reaches it and its "
        "measurement carries information. "
        + {
            "used": "K3 is used",
            "weak": "K3 is used only weakly",
            "unused": "Even so K3 is not used",
            "unknown": "K3 cannot be read",
        }[rules.k3_use(_number(base, "k3_over_k2_max"))]
        + f" (case IV: max |K3|/|K2| {_fmt(base.get('k3_over_k2_max'))}, mismatch "
        f"{_fmt(base.get('k2_k3_mismatch_below_omega_i'))}). "
    )
    if icov_like(base, spec):
        physical_text += (
            "With K2 = -K3 = K the two current channels are K (i - i_inv) = -K C dv/dt: feedback "
            "of the capacitor current, a damping (derivative) action on v obtained without "
            "differentiating a noisy voltage. No ARE or LMI term imposes a cascade; the "
            "structure is what an optimal observer-based controller does with these "
            "measurements when the weights make the load current matter."
        )
    else:
        physical_text += (
            f"Case IV itself is not ICOV-like here (mismatch above {spec.icov_mismatch:g})."
        )
    fade = {
        "fade": "with Wd concentrated at DC the current channels fade",
        "kept": "with Wd concentrated at DC the current channel stays but K2 and K3 part",
        "unknown": "",
    }[_low_end(wd, spec)[0]]
    flat = (
        "with Wd flat up to high frequency K3 dominates K2 (see the Wd = 1 row)"
        if rules.k3_dominates(_number(flat_wd, "k3_over_k2_max"))
        else "with Wd flat up to high frequency K3 does not dominate K2 (see the Wd = 1 row)"
    )
    without = _number(no_lc, "k2_k3_mismatch_below_omega_i")
    numbers = f"{_fmt(no_lc.get('k2_k3_mismatch_below_omega_i'))} against {_fmt(base_mismatch)}"
    lc = {
        "not needed": f"The LC factor of Ws is not what forces it: without it the mismatch is "
        f"{numbers} with it.",
        "needed": f"The LC factor of Ws keeps case IV inside the limit: without it the mismatch "
        f"is {numbers} with it, and the limit is {spec.icov_mismatch:g}.",
        "hinders": f"The LC factor of Ws works against it: without it the mismatch is {numbers} "
        f"with it, and the limit is {spec.icov_mismatch:g}.",
        "neither": f"With or without the LC factor of Ws case IV is not ICOV-like (mismatch "
        f"{numbers} with it).",
        "unknown": "",
    }[rules.lc_factor_role(base_mismatch, without, spec.icov_mismatch)]
    text = [
        paper_text,
        physical_text,
        f"- What decides whether it appears is Wd, the load-current weight: along the Wd pole "
        f"the controller is ICOV-like (mismatch <= {spec.icov_mismatch:g}) only for poles "
        + (f"{min(like):.3g} - {max(like):.3g} rad/s" if like else "(none)")
        + "; "
        + ", ".join(p for p in (fade, flat) if p)
        + ". "
        + lc,
    ]
    return text


# ---------------------------------------------------------------------------------------------
# The paper's question (how much faster must the inner loop be), from the companion results
# ---------------------------------------------------------------------------------------------

#: The companion results the answer reads, by name: the folder (beside the study's) and file.
COMPANIONS = {
    "structured_icov": ("structured_icov", "structured_icov.json"),
    "paper_plant": ("paper_plant", "paper_plant.json"),
}


def companion_results(results_directory) -> dict:
    """The :data:`COMPANIONS` results found under ``results_directory`` (e.g. ``docs/results``),
    by name; missing ones are left out."""
    import json
    from pathlib import Path

    found = {}
    for name, (folder, filename) in COMPANIONS.items():
        path = Path(results_directory) / folder / filename
        if path.is_file():
            found[name] = json.loads(path.read_text())
    return found


def _bracket(margin: dict | None) -> str:
    if not margin or margin.get("margin_lower") is None:
        return "not computed"
    upper = margin.get("margin_upper")
    verdict = margin.get("verdict") or margin.get("margin_verdict")
    upper_text = _fmt(upper) if upper is not None else "none found"
    return f"[{_fmt(margin['margin_lower'])}, {upper_text}] ({verdict})"


def _structured_text(result: dict) -> list[str]:
    text = []
    for domain in ("continuous", "discrete"):
        group = [
            d
            for d in result["designs"]
            if d["structure"] == "PI/PR" and d["domain"] == domain and d.get("gamma_structured")
        ]
        free = [d for d in group if not d["ratio_imposed"]]
        if not free:
            continue
        free = free[0]
        ratio = free["ratio_measured"]
        where = {
            "far below": "far below 1",
            "below": "below 1: the inner loop slower than the outer one",
            "not below": "not below 1",
        }[rules.below_one(ratio)]
        sentence = (
            f"- **The classical PI/PR loop tuned by H-infinity** ({domain}"
            f"{', delay inside' if domain == 'discrete' else ''}; `structured_icov`): its "
            f"optimum picks omega_i/omega_v = {_fmt(ratio)}, {where}, at gamma "
            f"{_fmt(free['gamma_structured'])} = {_fmt(free['gamma_ratio_to_full_order'])} x the "
            "full-order optimum."
        )
        at_ten = [d for d in group if d["ratio_imposed"] and d["ratio"] == 10.0]
        if at_ten:
            d = at_ten[0]
            cost = d["gamma_structured"] / free["gamma_structured"] - 1
            sentence += (
                f" Imposing the factor-of-ten rule costs {100 * cost:.0f} % more gamma, and that "
                f"design's Table I run {'works' if d['works'] else 'does not work'}."
            )
        margins = [
            f"{'free' if not d['ratio_imposed'] else 'ratio ' + _fmt(d['ratio'])} {_bracket(d)}"
            for d in [free, *at_ten]
            if d.get("margin_lower") is not None
        ]
        reference = result["full_order"].get(f"{domain}/physical", {}).get("margin")
        if margins:
            sentence += (
                " Robustness margin over the default operating set: "
                + "; ".join(margins)
                + f"; the full-order design {_bracket(reference)}."
            )
        text.append(sentence)
    return text


def _paper_plant_text(result: dict) -> list[str]:
    text = []
    paper = result["paper_gammas"]
    for search in result["searches"][:1] if _same_fit(result) else result["searches"]:
        best = search["best"]
        record = best["record"]
        formulation = "both formulations" if _same_fit(result) else search["formulation"]
        fit = {
            "reproduces": "reproduces the paper's gammas",
            "does not reproduce": "does not reproduce the paper's gammas",
        }[rules.paper_fit(record["gammas"], paper)]
        ordering = {
            "all": "at every plant evaluated",
            "some": f"at {search['ordering_count']} of {search['evaluated_complete']} plants "
            "evaluated",
            "none": f"at none of the {search['evaluated_complete']} plants evaluated",
        }[rules.share(search["ordering_count"], search["evaluated_complete"])]
        iv_ratio = _number({"r": record["bandwidth_ratio"][3]}, "r")
        order = {
            "matches": "matches the paper's ~1e3",
            "differs": "is not of the paper's order ~1e3",
            "unknown": "cannot be read (no inner bandwidth)",
        }[rules.matches_paper_order(iv_ratio)]
        text.append(
            f"- **Which plant did the paper use?** (`paper_plant`, {formulation}): the plant in "
            "range (L_i, L_g 0.1-10 mH, C 1-100 uF, Z_L 1-100 ohm) closest to the paper's "
            f"Table II gammas has residual {_fmt(best['residual'])} (RMS log ratio; gammas "
            + " / ".join(_fmt(g) for g in record["gammas"])
            + f" against {' / '.join(_fmt(g) for g in paper)}) and {fit}. The ordering "
            f"I > II > III > IV holds {ordering}. At that fit case IV's ratio (K2 reading, "
            f"{search['formulation']} formulation) is "
            f"{_fmt(iv_ratio)}, which {order}."
        )
    return text


def _same_fit(result: dict) -> bool:
    """Both formulations found the same best plant with the same gammas."""
    searches = result["searches"]
    return len(searches) > 1 and all(
        s["best"]["values"] == searches[0]["best"]["values"]
        and s["best"]["record"]["gammas"] == searches[0]["best"]["record"]["gammas"]
        for s in searches
    )


def paper_question_text(companions: dict) -> list[str]:
    """The answer to the paper's question (how much faster must the inner loop be?) from the
    structured-ICOV and paper-plant results (:func:`companion_results`); [] without them."""
    text = []
    if "structured_icov" in companions:
        text += _structured_text(companions["structured_icov"])
    if "paper_plant" in companions:
        text += _paper_plant_text(companions["paper_plant"])
    return text
