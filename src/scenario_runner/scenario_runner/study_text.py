"""The prose of ``study.md``: small formatting helpers and the text of each section."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hinf_controller.config import ControllerConfig
from hinf_controller.generalized_plant import build_generalized_plant
from hinf_controller.norms import frequency_response_lu
from scenario_runner.study_data import _fmt
from scenario_runner.study_verdicts import Spec, _number, icov_like, works

if TYPE_CHECKING:
    from scenario_runner.study import StudyResult


def _spearman(xs, ys) -> float:
    """Rank correlation of two sequences over the entries where both are finite and positive."""
    from scipy.stats import spearmanr

    pairs = [(x, y) for x, y in zip(xs, ys, strict=True) if math.isfinite(x) and math.isfinite(y)]
    if len(pairs) < 4:
        return math.nan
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


def _ws_crossover(ws_gain: float) -> float:
    """Highest frequency where |Ws| = 1 for a ``ws_gain`` (rad/s)."""
    from scenario_runner.study import WeightParameters  # lazy: study imports us

    config = ControllerConfig().replace(**WeightParameters(ws_gain=ws_gain).texts())
    tf = config.weights().sensitivity.tf
    w = np.logspace(0, 9, 4000)
    magnitude = np.abs(frequency_response_lu(tf, w)[:, 0, 0])
    above = np.nonzero(magnitude >= 1)[0]
    return float(w[above[-1]]) if above.size else math.nan


def _elapsed_summary(result: StudyResult) -> str:
    from scenario_runner.study import METHODS  # lazy: study imports us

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


def _trend(rho: float) -> str:
    if not math.isfinite(rho):
        return "cannot be ranked (too few points)"
    if rho >= 0.7:
        return f"rises with it (rank correlation {rho:.2f})"
    if rho <= -0.7:
        return f"falls as it rises (rank correlation {rho:.2f})"
    return f"does not follow it monotonically (rank correlation {rho:.2f})"


def _q1_text(lines_, spec, wd, wd_like, ws_rows) -> list[str]:
    from scenario_runner.study import PARAMETERS  # lazy: study imports us

    omega_lc = ControllerConfig().parameters.omega_lc
    text = []
    pinned = []
    for name, records in lines_.items():
        if not name.startswith("continuous/physical/"):
            continue
        ok = _ok(records)
        label = PARAMETERS[records[0]["parameter"]][1]
        logp = [math.log10(r["value"]) for r in ok]
        rho_i = _spearman(logp, [math.log10(max(_number(r, "omega_i_k3"), 1e-300)) for r in ok])
        rho_v = _spearman(logp, [math.log10(max(_number(r, "omega_v"), 1e-300)) for r in ok])
        like = [r for r in ok if icov_like(r, spec)]
        if records[0]["parameter"] != "wd_pole":
            pinned += [_number(r, "omega_v") / omega_lc for r in ok]
        text.append(
            f"- **{label}** ({len(ok)} designs): omega_i read from -K3 "
            f"({_span(ok, 'omega_i_k3')} rad/s) {_trend(rho_i)}; omega_v "
            f"({_span(ok, 'omega_v')} rad/s) {_trend(rho_v)}; K2-reading ratio "
            f"{_span(ok, 'bandwidth_ratio')}. {len(like)} designs are ICOV-like. Works as "
            f"implemented for {_works_ranges(records, spec)}."
        )
    pinned = [v for v in pinned if math.isfinite(v)]
    if pinned:
        text.append(
            f"- Along the Wu and Ws lines ({len(pinned)} designs, each weight moved over 4 - 6 "
            f"decades) omega_v stays within {min(pinned):.3g} - {max(pinned):.3g} times the LC "
            f"resonance omega_lc = 1/sqrt(L_i C) = {omega_lc:.4g} rad/s: the outer bandwidth "
            "sits just above the filter resonance and hardly follows these weights. What they "
            "move is the current channel (omega_i read from -K3 changes monotonically with "
            "each of them) and the split of the controller into K2 and K3. Only the Wd pole "
            "moves omega_v far, at its low end where the K2 reading degenerates."
        )
    if ws_rows:
        ratios = [row[3] for row in ws_rows if math.isfinite(row[3])]
        if ratios:
            spread = max(ratios) / min(ratios)
            verdict = (
                "so omega_v does follow the crossover of Ws, as the paper suggests"
                if spread < 3
                else "so omega_v does not follow the crossover of Ws (the paper's suggestion)"
            )
            text.append(
                f"- The Ws crossover moves over {ws_rows[0][1]:.3g} - {ws_rows[-1][1]:.3g} rad/s "
                f"while omega_v / crossover spans {min(ratios):.3g} - {max(ratios):.3g} "
                f"(a factor {spread:.3g}), {verdict}."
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
            f"{_span(low, 'bandwidth_ratio')} that describe no inner loop (at the low end K2 "
            "and K3 both shrink and the controller acts on the voltage error almost alone)."
        )
    return text


def _q2_text(rows, result: StudyResult, spec: Spec) -> list[str]:
    pooled = rows[-1]
    values = [
        abs(v) for row in rows[:-1] for v in row[2:] if isinstance(v, float) and math.isfinite(v)
    ]
    strong = sum(v >= 0.7 for v in values)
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
    text = [
        f"Pooled over the continuous lines the rank correlation of gamma with the ratio is "
        f"{_fmt(pooled[2], 2)}, with omega_i {_fmt(pooled[3], 2)} and with omega_v "
        f"{_fmt(pooled[4], 2)}; {strong} of {len(values)} per-line correlations are strong "
        "(|rho| >= 0.7), with signs that differ between lines.",
        "",
        f"Where gamma is decided explains why: in {len(at_grid)} of {len(designs)} continuous "
        f"designs the closed-loop norm peaks at the grid frequency {w_r:.4g} rad/s (the resonant "
        f"factor of Ws against the sensor noise; their gamma spans {_span(at_grid, 'gamma')}, "
        f"ratios {_span(at_grid, 'bandwidth_ratio')}), so gamma there says nothing about "
        f"either loop. In the other {len(elsewhere)} the peak sits at "
        + (
            f"{float(np.median(peak_over_v)):.3g} times omega_v in the median (quartiles "
            f"{float(np.percentile(peak_over_v, 25)):.3g} - "
            f"{float(np.percentile(peak_over_v, 75)):.3g})"
            if peak_over_v
            else "other frequencies"
        )
        + ": there gamma prices the loop around the outer bandwidth. gamma does not "
        "predict omega_i/omega_v; equal gammas come with ratios decades apart (the Wd-pole "
        "line holds gamma at its floor while the ratio changes by orders of magnitude).",
    ]
    return text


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
    wd = _ok(result.lines.get("continuous/physical/wd_pole", []))
    like = [r["value"] for r in wd if icov_like(r, spec)]
    text = [
        f"- **Paper formulation (u := v_inv - v)**: max |K3|/|K2| over frequency is "
        f"{_fmt(max(k3) if k3 else math.nan)} in the variants above and at most "
        f"{_fmt(max(k3_line) if k3_line else math.nan)} over the whole Wd-pole sweep "
        f"({len(paper_line)} designs): the synthesized controller does not use i_inv at all, so "
        "K2 = -K3 cannot hold and there is no ICOV structure to find. The reason is structural: "
        "with u := v_inv - v the state i_inv obeys L_i di_inv/dt = u - R_i i_inv; it is driven "
        "by the control alone, no exogenous input (reference, load current, noise) reaches it. "
        f"Measured: the component of the i_inv state in the subspace reachable from the "
        f"exogenous inputs is {_fmt(reachable_component('paper'))} in the paper's generalized "
        f"plant and {_fmt(reachable_component('physical'))} in the physical one. The filter "
        "Riccati solution Y of the synthesis lives on that subspace; its i_inv row and column "
        "are zero, so the observer gain on the i_inv "
        "measurement, the controller channel K3, vanishes: the controller reconstructs i_inv "
        "from its own output, and the measurement would only add noise.",
        "- **Physical formulation (u = v_inv)**: i_inv obeys L_i di_inv/dt = v_inv - v - R_i "
        "i_inv, so the capacitor voltage, moved by the load current, reaches it and its "
        f"measurement carries information. K3 is used (case IV: max |K3|/|K2| "
        f"{_fmt(base.get('k3_over_k2_max'))}, mismatch "
        f"{_fmt(base.get('k2_k3_mismatch_below_omega_i'))}). "
        "With K2 = -K3 = K the two current channels are K (i - i_inv) = -K C dv/dt: feedback "
        "of the capacitor current, a damping (derivative) action on v obtained without "
        "differentiating a noisy voltage. No ARE or LMI term imposes a cascade; the structure "
        "is what an optimal observer-based controller does with these measurements when the "
        "weights make the load current matter.",
        f"- What decides whether it appears is Wd, the load-current weight: along the Wd pole "
        f"the controller is ICOV-like (mismatch <= {spec.icov_mismatch:g}) only for poles "
        + (f"{min(like):.3g} - {max(like):.3g} rad/s" if like else "(none)")
        + "; with Wd concentrated at DC the current channels fade, with Wd flat up to high "
        "frequency K3 dominates K2 (see the Wd = 1 row). The LC factor of Ws is not what forces "
        f"it: without it the mismatch is {_fmt(no_lc.get('k2_k3_mismatch_below_omega_i'))} "
        f"against {_fmt(base.get('k2_k3_mismatch_below_omega_i'))} with it.",
    ]
    return text


def _choice_text(result: StudyResult, spec: Spec) -> list[str]:
    text = [
        "Method: every weight line is swept on its grid; where the verdict *works as "
        "implemented* changes between neighbours, and next to the line's smallest ICOV-like "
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
                else good.get("impl_bandwidth_ratio"),
                good.get("omega_i") if b["method"] != "discrete" else good.get("impl_omega_i"),
                good.get("omega_v") if b["method"] != "discrete" else good.get("impl_omega_v"),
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
    for method in ("continuous", "discrete"):
        best = result.chosen.get(f"{method}/bandwidth_ratio")
        if not best:
            text.append(f"- {method}: no design is both working and ICOV-like.")
            continue
        text.append(
            f"- **{method}**: smallest working ICOV-like ratio {_fmt(best.get('bandwidth_ratio'))} "
            f"(implemented reading {_fmt(best.get('impl_bandwidth_ratio'))}, -K3 reading "
            f"{_fmt(best.get('ratio_k3'))}) at {best['parameter']} = {best['value']:.4g} on "
            f"{best['line']}: omega_i {_fmt(best.get('omega_i'))}, omega_v "
            f"{_fmt(best.get('omega_v'))} rad/s, gamma {_fmt(best.get('gamma'))}, K2/K3 mismatch "
            f"{_fmt(best.get('k2_k3_mismatch_below_omega_i'))}, discrete spectral radius "
            f"{_fmt(best.get('discrete_spectral_radius'), 5)}."
        )
    w_r = ControllerConfig().parameters.omega_r
    best = result.chosen.get("continuous/bandwidth_ratio")
    if best and _number(best, "omega_i") < w_r:
        text.append(
            f"  Its inner loop reading has omega_i = {_fmt(best.get('omega_i'))} rad/s, below "
            f"the grid frequency {w_r:.4g} rad/s: the K2 and K3 channels are small and the "
            "controller works on the voltage error nearly alone. The K2/K3 test passes "
            "(both are small together), yet there is no inner loop to speak of: the ratio can "
            "be pushed toward 0 with designs that still work, so stability sets no lower "
            "bound on it."
        )
    stability = [
        b for b in result.boundaries if b["method"] == "continuous" and b["predicate"] == "works"
    ]
    if stability:
        ratios = [_number(b["good"], "bandwidth_ratio") for b in stability]
        text.append(
            f"- At the continuous designs' *works* boundaries the ratio is "
            f"{', '.join(_fmt(r) for r in ratios)}: the designs stop working where their "
            "bandwidths (not their ratio) become too high for 20 kHz with one sample of delay, "
            "or where the run no longer settles in two cycles."
        )
        omegas = [_number(b["good"], "omega_v") for b in stability]
        inner = [_number(b["good"], "omega_i_k3") for b in stability]
        if len(omegas) > 1 and max(omegas) / min(omegas) < 1.05:
            text.append(
                f"  The {len(stability)} boundaries, on different weights, end at the same "
                f"controller: omega_v {min(omegas):.4g} - {max(omegas):.4g} rad/s, omega_i "
                f"(-K3) {min(inner):.4g} - {max(inner):.4g} rad/s. The Wu gain, the Wu corner "
                "and the Ws gain all trade tracking against control effort, and the design "
                "stops working at one bandwidth, whatever weight moved it there."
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
            sentence += (
                f". Stable designs that miss the two-cycle spec have omega_v <= "
                f"{max(_number(r, wv) for r in slow):.4g} rad/s, working ones omega_v >= "
                f"{min(_number(r, wv) for r in fine):.4g} rad/s (the settling depends on both "
                "bandwidths)"
            )
        unit_ratio = [r for r in records if works(r, spec) and r["value"] <= 1.0]
        if unit_ratio:
            sentence += (
                f". Ratio 1 itself works (omega_v = {_number(unit_ratio[0], wv):.4g} rad/s): "
                "what stops the classical loop is an absolute bandwidth (too fast for the "
                "delay, or too slow for two cycles), which a fixed omega_v or omega_i turns "
                "into a ratio window"
            )
        sentence += "."
        text.append(sentence)
    text.append(
        "- The measured (-3 dB) ratios of the classical loops are below the designed ones "
        "(the PR term and the inner loop's lag move the closed-loop bandwidths); the "
        "H-infinity designs work at measured ratios far below 1."
    )
    return text


def _discrete_text(result: StudyResult, spec: Spec) -> list[str]:
    from scenario_runner.study import PARAMETERS  # lazy: study imports us

    rows = []
    above = total = 0
    for parameter in PARAMETERS:
        c = result.lines.get(f"continuous/physical/{parameter}")
        d = result.lines.get(f"discrete/physical/{parameter}")
        if not c or not d:
            continue
        for rc, rd in zip(c, d, strict=False):
            if rc["value"] == rd["value"] and rc.get("status") == rd.get("status") == "ok":
                total += 1
                above += _number(rd, "gamma") >= _number(rc, "gamma") * 0.99
        rows.append(
            [
                PARAMETERS[parameter][1],
                _works_ranges(c, spec),
                _works_ranges(d, spec),
                _span(_ok(c), "gamma"),
                _span(_ok(d), "gamma"),
                _span([r for r in c if works(r, spec)], "impl_bandwidth_ratio"),
                _span([r for r in d if works(r, spec)], "impl_bandwidth_ratio"),
            ]
        )
    discrete = [r for n, rs in result.lines.items() if n.startswith("discrete/") for r in rs]
    verified = _ok(discrete)
    stable = [r for r in verified if r.get("discrete_stable")]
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
                "implemented ratio, working (continuous)",
                "implemented ratio, working (discrete)",
            ],
            rows,
        ),
        "",
        f"- {len(verified)} of {len(discrete)} discrete syntheses verified; {len(stable)} of "
        f"them are stable with the delay in the implemented loop (the plant, not the "
        "weighted model).",
        f"- At the same weights the discrete gamma is at or above the continuous one in "
        f"{above} of {total} pairs: it is the sampled-data cost including the delay.",
    ]
    c_best = result.chosen.get("continuous/impl_bandwidth_ratio")
    d_best = result.chosen.get("discrete/impl_bandwidth_ratio")
    text.append(
        f"- Smallest working ICOV-like implemented ratio: continuous design discretized "
        f"afterwards {_fmt(c_best.get('impl_bandwidth_ratio') if c_best else None)}, direct "
        f"discrete synthesis {_fmt(d_best.get('impl_bandwidth_ratio') if d_best else None)}. "
        "Neither is bounded below by stability; the difference that matters is the range of "
        "weights that still works (table): the direct design keeps working where the "
        "continuous design, unaware of the delay, becomes unstable once discretized."
    )
    return text


def _differences_text(result: StudyResult, spec: Spec, base: dict) -> list[str]:
    wd = _ok(result.lines.get("continuous/physical/wd_pole", []))
    low = [r for r in wd if r["value"] <= 1e-3]
    text = [
        f"- Case IV: the paper reports omega_i/omega_v ~ 1e3 and gamma 2.395; measured here "
        f"{_fmt(base.get('bandwidth_ratio'))} and {_fmt(base.get('gamma'))} (verified norm). "
        "The plant parameters of the paper are not given, so its numbers cannot be expected to "
        "match exactly; the order of magnitude of the ratio does not match either.",
        f"- The paper: Wd = 1/(s/1e-4+1) gives a ratio ~1e-2 and an oscillatory, unstable "
        f"simulation. Here the Wd poles <= 1e-3 give K2-reading ratios "
        f"{_span(low, 'bandwidth_ratio')} with no ICOV reading (mismatch "
        f"{_span(low, 'k2_k3_mismatch_below_omega_i')}), and they work: "
        f"{sum(works(r, spec) for r in low)} of {len(low)} pass the run.",
        "- The paper's formulation cannot produce K2 = -K3 (K3 is identically zero, see "
        "question 3); the approximate ICOV structure appears only in the physical "
        "formulation.",
        "- The paper concludes that the ratio can only be pushed to ~1e3; measured here, "
        "working H-infinity designs have ratios well below 1 and no stability bound on the "
        "ratio itself was found: what limits a design as implemented is its absolute "
        "bandwidth against the sample rate and the delay.",
    ]
    return text
