"""The classical ICOV loop tuned by H-infinity: ``structured_icov [--quick] --output DIR``.

For the grid-forming problem of the Table I experiment (Table II case IV weights), the
classical inner-current/outer-voltage structure (:mod:`hinf_controller.structured`) is tuned to
the smallest closed-loop H-infinity norm against the same generalized plant as the full-order
design, free and with ``omega_i / omega_v`` imposed on a grid from 0.3 to 30, in continuous time
and (full run) in discrete time with the computation delay inside. Every design is verified
(stable, norm by two methods) and run through the Table I experiment in process
(:func:`scenario_runner.closed_loop.simulate`), judged by the bandwidth study's verdict
(:func:`scenario_runner.study.works`). Writes ``structured_icov.json``, ``structured_icov.md``
and ``figures/gamma_vs_ratio.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only

import matplotlib.pyplot as plt  # noqa: E402

from hinf_controller.config import ControllerConfig  # noqa: E402
from hinf_controller.design import sampled_design  # noqa: E402
from hinf_controller.discrete_synthesis import (  # noqa: E402
    discrete_generalized_plant,
    discrete_synthesis,
)
from hinf_controller.generalized_plant import (  # noqa: E402
    GeneralizedPlant,
    build_generalized_plant,
)
from hinf_controller.structured import (  # noqa: E402
    IcovStructure,
    StructuredDesign,
    TuningOptions,
    tune_icov,
)
from hinf_controller.synthesis import SynthesisOptions, synthesize  # noqa: E402
from inverter_plant.serialization import json_safe  # noqa: E402
from scenario_runner.closed_loop import simulate  # noqa: E402
from scenario_runner.experiment import load_experiment  # noqa: E402
from scenario_runner.study import DEFAULT_EXPERIMENT, run_fields, works  # noqa: E402

#: Relative tolerance of "no structured design beats the full-order optimum": the full-order
#: gamma is itself a bisected level (synthesis gamma_rtol) and each norm is checked to 1 %.
BEATS_TOLERANCE = 0.01
MARGIN_NOT_COMPUTED = "not computed (the robustness analysis of issue 13 is not available yet)"


def robustness_margin_lower(config: ControllerConfig, controller) -> float | None:
    """THE PLACE TO CALL THE ROBUSTNESS ANALYSIS (issue 13): the lower bound of the design's
    robustness margin.

    Returns None ("not computed") until that module exists; never a made-up number.
    """
    del config, controller
    return None


#: The grid of imposed ratios of the full run.
RATIOS = (0.3, 0.5, 1.0, 2.0, 3.0, 10.0, 30.0)


@dataclass(frozen=True)
class Plan:
    """What a run computes.

    Attributes
    ----------
    jobs : tuple of (IcovStructure, str, tuple of float)
        Structure, ``continuous`` or ``discrete`` (the discrete generalized plant with the
        computation delay inside), and the imposed ratios; every job also tunes the free design.
    n_starts : int
        Seeded starts per design (the neighbouring ratio's optimum is an extra start).
    options : TuningOptions
    """

    jobs: tuple[tuple[IcovStructure, str, tuple[float, ...]], ...]
    n_starts: int
    options: TuningOptions

    @classmethod
    def full(cls) -> Plan:
        """P/PR, PI/PR and PI/PR with voltage feedforward on :data:`RATIOS`; PI/PR in discrete
        time on four of them."""
        return cls(
            jobs=(
                (IcovStructure("P"), "continuous", RATIOS),
                (IcovStructure("PI"), "continuous", RATIOS),
                (IcovStructure("PI", voltage_feedforward=True), "continuous", RATIOS),
                (IcovStructure("PI"), "discrete", (0.3, 1.0, 3.0, 10.0)),
            ),
            n_starts=2,
            options=TuningOptions(max_evaluations=400),
        )

    @classmethod
    def quick(cls) -> Plan:
        """P/PR free; PI/PR free and on five ratios; one seeded start each, continuous only."""
        return cls(
            jobs=(
                (IcovStructure("P"), "continuous", ()),
                (IcovStructure("PI"), "continuous", (0.3, 1.0, 3.0, 10.0, 30.0)),
            ),
            n_starts=1,
            options=TuningOptions(max_evaluations=150, polish_evaluations=0),
        )


def full_order_reference(gp: GeneralizedPlant) -> dict:
    """The full-order optimum on the same generalized plant: verified gamma and its bounds."""
    start = time.perf_counter()
    if gp.system.isctime():
        result = synthesize(gp, SynthesisOptions(sb10ad_estimate=True))
        return {
            "gamma": result.gamma,
            "norm": result.norm.value,
            "gamma_sb10ad": result.gamma_sb10ad,
            "order": int(result.controller.nstates),
            "elapsed_s": time.perf_counter() - start,
        }
    result = discrete_synthesis(gp)
    return {
        "gamma": result.gamma,
        "norm": result.norm.value,
        "gamma_sb10ad": None,
        "order": int(result.controller.nstates),
        "elapsed_s": time.perf_counter() - start,
    }


def table1_verdict(experiment, config: ControllerConfig, design: StructuredDesign) -> dict:
    """Sample a tuned design like every design (Tustin at the control rate, discrete loop
    with the delay) and run the Table I experiment in process; the study's verdict."""
    sampled = sampled_design(config, design.controller)
    record = {"status": "ok", **sampled.summary()}
    if sampled.discrete_stable:
        recording = simulate(experiment, sampled)
        record.update(run_fields(experiment, recording))
        record.pop("segments", None)
    else:
        record["simulated"] = False
    record["works"] = works(record)
    return record


def design_entry(
    design: StructuredDesign,
    domain: str,
    reference: dict,
    verdict: dict,
    margin_lower: float | None,
    elapsed: float,
) -> dict:
    """One element of ``designs`` in the JSON."""
    check = design.verification.norm
    gamma_full = reference["gamma"]
    return {
        "ratio": design.ratio_target if design.ratio_target is not None else design.ratio,
        "ratio_imposed": design.ratio_target is not None,
        "ratio_measured": design.ratio,
        "domain": domain,
        "structure": design.structure.label(),
        "gamma_structured": design.gamma,
        "gamma_full_order": gamma_full,
        "gamma_full_order_sb10ad": reference["gamma_sb10ad"],
        "gamma_ratio_to_full_order": design.gamma / gamma_full,
        "gains": design.gains,
        "omega_i": design.omega_i,
        "omega_v": design.omega_v,
        "works": bool(verdict["works"]),
        "margin_lower": margin_lower,
        "margin_lower_status": "computed" if margin_lower is not None else MARGIN_NOT_COMPUTED,
        "stable": design.verification.stable,
        "norm_ab13dd": check.ab13dd if check else None,
        "norm_sweep": check.sweep if check else None,
        "norm_peak_frequency": check.ab13dd_frequency if check else None,
        "norm_methods_agree": design.verification.norm_agrees,
        "search_objective": design.tuning.objective,
        "start_objectives": list(design.tuning.start_objectives),
        "evaluations": design.tuning.evaluations,
        "polished": design.polished,
        "gains_at_bounds": list(design.at_bounds),
        "discrete_stable": verdict.get("discrete_stable"),
        "discrete_spectral_radius": verdict.get("discrete_spectral_radius"),
        "simulated": verdict.get("simulated", False),
        "trip_reason": verdict.get("trip_reason"),
        "tracking_settling_cycles": verdict.get("tracking_settling_cycles"),
        "disturbance_settling_cycles": verdict.get("disturbance_settling_cycles"),
        "disturbance_peak_relative": verdict.get("disturbance_peak_relative"),
        "elapsed_s": elapsed,
    }


def tune_job(
    plan: Plan,
    structure: IcovStructure,
    domain: str,
    ratios: tuple[float, ...],
    gp: GeneralizedPlant,
    experiment,
    reference: dict,
    log=print,
) -> list[dict]:
    """The designs of one job: every imposed ratio, then the free design (JSON entries)."""
    config = experiment.controller
    entries: list[dict] = []

    def attempt(ratio, n_starts, initial):
        try:
            return tune_icov(
                gp,
                config.parameters,
                structure,
                ratio=ratio,
                n_starts=n_starts,
                options=plan.options,
                initial_gains=initial,
            )
        except ValueError as exc:
            log(f"{structure.label()} {domain} ratio {ratio}: {exc}")
            return None

    # Forward along the grid, each ratio also started from its lower neighbour's optimum;
    # then backward, each ratio started from its upper neighbour's optimum only, kept when
    # better; then the free design, also started from the grid's best optimum.
    tuned: dict[float | None, tuple[StructuredDesign, float, str]] = {}
    for k, ratio in enumerate(ratios):
        start = time.perf_counter()
        before = [tuned[ratios[k - 1]][0].gains] if k and ratios[k - 1] in tuned else []
        design = attempt(ratio, plan.n_starts, before)
        if design is not None:
            tuned[ratio] = (design, time.perf_counter() - start, "forward")
    for k in range(len(ratios) - 2, -1, -1):
        ratio, upper = ratios[k], ratios[k + 1]
        if upper not in tuned:
            continue
        start = time.perf_counter()
        design = attempt(ratio, 0, [tuned[upper][0].gains])
        elapsed = time.perf_counter() - start
        if design is not None and (ratio not in tuned or design.gamma < tuned[ratio][0].gamma):
            previous_elapsed = tuned[ratio][1] if ratio in tuned else 0.0
            tuned[ratio] = (design, previous_elapsed + elapsed, "backward")
    start = time.perf_counter()
    best = min((t[0] for t in tuned.values()), key=lambda d: d.gamma, default=None)
    design = attempt(None, plan.n_starts, [best.gains] if best else [])
    if design is not None:
        tuned[None] = (design, time.perf_counter() - start, "free")
    for ratio in (*ratios, None):
        if ratio not in tuned:
            entries.append(
                {
                    "ratio": ratio,
                    "ratio_imposed": ratio is not None,
                    "domain": domain,
                    "structure": structure.label(),
                    "gamma_structured": None,
                    "gamma_full_order": reference["gamma"],
                    "failed": "no stabilizing controller found",
                    "works": False,
                    "margin_lower": None,
                    "margin_lower_status": MARGIN_NOT_COMPUTED,
                }
            )
            continue
        design, elapsed, found_by = tuned[ratio]
        verdict = table1_verdict(experiment, config, design)
        margin = robustness_margin_lower(config, design.controller)
        entry = design_entry(design, domain, reference, verdict, margin, elapsed)
        entry["found_by"] = found_by
        entries.append(entry)
        log(
            f"{entry['structure']} {domain} ratio "
            f"{'free' if ratio is None else f'{ratio:g}'}: gamma {design.gamma:.4g} "
            f"(full order {reference['gamma']:.4g}, {found_by} pass), measured ratio "
            f"{design.ratio:.3g}, works {entry['works']}, {elapsed:.0f} s"
        )
    return entries


def run(plan: Plan, experiment_name: str = DEFAULT_EXPERIMENT, log=print) -> dict:
    """Tune every design of a plan; the content of ``structured_icov.json``."""
    begin = time.perf_counter()
    base = load_experiment(experiment_name)
    references: dict[str, dict] = {}
    designs: list[dict] = []
    for structure, domain, ratios in plan.jobs:
        experiment = base.with_controller(formulation=structure.formulation)
        config = experiment.controller
        if domain == "continuous":
            model = config.plant_model()
            gp = build_generalized_plant(model, config.weights(), config.noise_weight)
        else:
            gp = discrete_generalized_plant(config)
        key = f"{domain}/{structure.formulation}"
        if key not in references:
            references[key] = full_order_reference(gp)
            log(f"full-order {key}: gamma {references[key]['gamma']:.4g}")
        reference = references[key]

        designs += tune_job(plan, structure, domain, ratios, gp, experiment, reference, log)
    return json_safe(
        {
            "experiment": experiment_name,
            "weights": base.controller.weights().as_dict(),
            "plant_parameters": base.controller.parameters.as_dict(),
            "ratio_constraint": (
                "equality constraint by elimination: for each candidate outer gain the inner "
                "gain is solved so that omega_i = ratio * omega_v exactly (closed-form "
                "bandwidths); ratio_measured is the stack's grid reading (analyze_icov)"
            ),
            "search": {
                "n_starts": plan.n_starts,
                "max_evaluations_per_run": plan.options.max_evaluations,
                "polish_evaluations": plan.options.polish_evaluations,
            },
            "full_order": references,
            "designs": designs,
            "elapsed_s": time.perf_counter() - begin,
        }
    )


# ---------------------------------------------------------------------------------------------
# Writing the results
# ---------------------------------------------------------------------------------------------


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}g}"
    return str(value)


def _groups(designs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    groups: dict[tuple[str, str], list[dict]] = {}
    for d in designs:
        groups.setdefault((d["structure"], d["domain"]), []).append(d)
    return groups


def findings(result: dict) -> list[str]:
    """The sentences of the summary, each chosen from the numbers by a stated rule."""
    lines = []
    tuned = [d for d in result["designs"] if d.get("gamma_structured") is not None]
    below = [
        d for d in tuned if d["gamma_structured"] < d["gamma_full_order"] * (1 - BEATS_TOLERANCE)
    ]
    if below:
        lines.append(
            f"- {len(below)} of {len(tuned)} structured designs are more than "
            f"{BEATS_TOLERANCE:.0%} below the full-order gamma: a verification failed somewhere "
            "(a structured law cannot beat the full-order optimum)."
        )
    else:
        lowest = min(d["gamma_ratio_to_full_order"] for d in tuned) if tuned else math.nan
        lines.append(
            f"- No structured design beats the full-order optimum: gamma_structured / "
            f"gamma_full_order is at least {_fmt(lowest)} over all {len(tuned)} designs."
        )
    for (structure, domain), group in _groups(result["designs"]).items():
        free = [d for d in group if not d["ratio_imposed"] and d.get("gamma_structured")]
        grid = [d for d in group if d["ratio_imposed"] and d.get("gamma_structured")]
        if free:
            f = free[0]
            lines.append(
                f"- {structure} ({domain}): the free optimum has gamma "
                f"{_fmt(f['gamma_structured'])} = {_fmt(f['gamma_ratio_to_full_order'], 3)} x "
                "the full order, at "
                f"omega_i / omega_v = {_fmt(f['ratio_measured'], 3)} (omega_i "
                f"{_fmt(f['omega_i'])} rad/s, omega_v {_fmt(f['omega_v'])} rad/s); Table I run "
                f"works: {_fmt(f['works'])}."
            )
        if grid:
            gammas = [d["gamma_structured"] for d in grid]
            low, high = min(gammas), max(gammas)
            spread = (high - low) / low
            best = grid[gammas.index(low)]
            worst = grid[gammas.index(high)]
            # Rule: over at least three ratios, a spread under 2 % is "does not depend on the
            # ratio" (the norms are checked to 1 %); otherwise the extremes are named.
            if len(grid) >= 3 and spread < 0.02:
                trend = (
                    f"does not depend on the imposed ratio on this grid "
                    f"(spread {spread:.1%}, gamma {_fmt(low)} to {_fmt(high)})"
                )
            else:
                trend = (
                    f"ranges from {_fmt(low)} at ratio {_fmt(best['ratio'], 3)} to "
                    f"{_fmt(high)} at ratio {_fmt(worst['ratio'], 3)}"
                )
            n_works = sum(bool(d["works"]) for d in grid)
            working = [_fmt(d["ratio"], 3) for d in grid if d["works"]]
            lines.append(
                f"- {structure} ({domain}) with the ratio imposed: gamma_structured {trend}; "
                f"the Table I run works at {n_works} of {len(grid)} ratios"
                + (f" ({', '.join(working)})." if working else ".")
            )
    return lines


def _verdict_text(design: dict) -> str:
    """``yes``, or ``no`` with the first reason the verdict failed."""
    if design["works"]:
        return "yes"
    if design.get("discrete_stable") is False:
        return f"no: discrete loop unstable (radius {_fmt(design['discrete_spectral_radius'])})"
    if design.get("trip_reason"):
        return f"no: tripped ({design['trip_reason']})"
    return "no: settling or load-step peak out of spec"


def markdown(result: dict) -> str:
    """``structured_icov.md``."""
    out = [
        "# The classical ICOV loop tuned by H-infinity",
        "",
        f"Experiment `{result['experiment']}` (Table I run), weights: "
        + ", ".join(f"{k} `{v}`" for k, v in result["weights"].items())
        + ".",
        "",
        "Structure `u = Kc (Kv (v*-v) + i - i_inv)`: `Kc` = P (`kc`) or PI (`kc + kci/s`), "
        "`Kv = kp + kr 2 w_c s/(s^2 + 2 w_c s + w_r^2)`; `+ff` = capacitor-voltage feedforward "
        "(`v_inv = u + v`, the paper formulation). Closed against the same generalized plant as "
        "the full-order design; gains tuned by Nelder-Mead on log-gains (AB13DD norm, "
        "instability barrier, seeded starts); every gamma below is the verified norm (AB13DD "
        "and a frequency sweep, the larger of the two). The imposed ratio is a constraint: "
        f"{result['ratio_constraint']}.",
        "",
        f"Search: {result['search']['n_starts']} seeded start(s) per design plus the "
        "neighbouring ratio's optimum, "
        f"{result['search']['max_evaluations_per_run']} evaluations per Nelder-Mead run, each "
        "start run twice (restart from its end). Total "
        f"{result['elapsed_s']:.0f} s.",
        "",
        "## Findings",
        "",
        *findings(result),
        "",
        "## Full-order references",
        "",
        "| domain / formulation | gamma (verified) | SB10AD estimate | order |",
        "|---|---|---|---|",
    ]
    for key, ref in result["full_order"].items():
        out.append(
            f"| {key} | {_fmt(ref['gamma'])} | {_fmt(ref['gamma_sb10ad'])} | {ref['order']} |"
        )
    out.append("")
    for (structure, domain), group in _groups(result["designs"]).items():
        out += [
            f"## {structure}, {domain}",
            "",
            "| ratio | measured ratio | gamma_structured | / full order | AB13DD | sweep | "
            "omega_i (rad/s) | omega_v (rad/s) | gains | works | settling (cycles) | "
            "margin_lower |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for d in group:
            if d.get("gamma_structured") is None:
                out.append(f"| {_fmt(d['ratio'])} | failed: {d.get('failed', '')} |" + " |" * 10)
                continue
            gains = ", ".join(f"{k.replace('_gain', '')} {v:.4g}" for k, v in d["gains"].items())
            if d["gains_at_bounds"]:
                gains += f" (at bound: {', '.join(d['gains_at_bounds'])})"
            settle = (
                f"{_fmt(d['tracking_settling_cycles'], 3)} / "
                f"{_fmt(d['disturbance_settling_cycles'], 3)}"
            )
            ratio = _fmt(d["ratio"], 3) if d["ratio_imposed"] else "free"
            out.append(
                f"| {ratio} | {_fmt(d['ratio_measured'], 4)} | {_fmt(d['gamma_structured'])} | "
                f"{_fmt(d['gamma_ratio_to_full_order'], 3)} | {_fmt(d['norm_ab13dd'])} | "
                f"{_fmt(d['norm_sweep'])} | {_fmt(d['omega_i'])} | {_fmt(d['omega_v'])} | "
                f"{gains} | {_verdict_text(d)} | {settle} | "
                f"{_fmt(d['margin_lower']) if d['margin_lower'] is not None else 'not computed'} |"
            )
        out.append("")
    out += [
        "Settling: worst tracking / disturbance segment of the Table I run, in grid cycles "
        "(the study's verdict: both within 2 cycles and the load-step peak within 5 % of the "
        "reference). margin_lower: " + MARGIN_NOT_COMPUTED + ".",
        "",
        "![gamma against the ratio](figures/gamma_vs_ratio.png)",
        "",
    ]
    return "\n".join(out)


def figure(result: dict, path: Path) -> Path:
    """Gamma against the imposed ratio, per structure; full-order gammas as horizontal lines;
    the free optimum as a star; filled markers: the Table I run works."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axis = plt.subplots(figsize=(7.5, 4.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, ((structure, domain), group) in enumerate(_groups(result["designs"]).items()):
        color = colors[k % len(colors)]
        style = "-" if domain == "continuous" else "--"
        grid = [d for d in group if d["ratio_imposed"] and d.get("gamma_structured")]
        if grid:
            xs = [d["ratio"] for d in grid]
            ys = [d["gamma_structured"] for d in grid]
            axis.plot(xs, ys, style, color=color, label=f"{structure} ({domain})")
            for d in grid:
                axis.plot(
                    d["ratio"],
                    d["gamma_structured"],
                    "o",
                    color=color,
                    markerfacecolor=color if d["works"] else "white",
                )
        for d in group:
            if not d["ratio_imposed"] and d.get("gamma_structured"):
                axis.plot(
                    d["ratio_measured"],
                    d["gamma_structured"],
                    "*",
                    color=color,
                    markersize=13,
                    markerfacecolor=color if d["works"] else "white",
                )
    # One line per distinct full-order gamma (both formulations give the same to 4 digits).
    levels: dict[str, list[str]] = {}
    for key, ref in result["full_order"].items():
        levels.setdefault(f"{ref['gamma']:.4g}", []).append(key)
    for k, (level, keys) in enumerate(levels.items()):
        axis.axhline(float(level), color="k", linestyle=[":", "-."][k % 2], linewidth=1)
        axis.annotate(
            f"full order ({', '.join(keys)}): {level}",
            (0.31, float(level)),
            fontsize=7,
            va="bottom",
        )
    axis.set_xscale("log")
    axis.set_yscale("log")
    axis.set_xlabel("omega_i / omega_v")
    axis.set_ylabel("closed-loop H-infinity norm (verified)")
    axis.set_title("structured ICOV: gamma against the imposed ratio (star: free optimum)")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_results(result: dict, directory: Path) -> list[Path]:
    """``structured_icov.json``, ``structured_icov.md`` and the figure."""
    directory.mkdir(parents=True, exist_ok=True)
    json_path = directory / "structured_icov.json"
    json_path.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    md_path = directory / "structured_icov.md"
    md_path.write_text(markdown(result))
    return [json_path, md_path, figure(result, directory / "figures" / "gamma_vs_ratio.png")]


def main(argv: list[str] | None = None) -> int:
    """Command line: ``structured_icov [--quick] --output DIR [--experiment NAME]``."""
    parser = argparse.ArgumentParser(prog="structured_icov", description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument("--quick", action="store_true", help="fewer structures, ratios, starts")
    parser.add_argument("--experiment", default=DEFAULT_EXPERIMENT)
    parser.add_argument(
        "--only",
        action="append",
        metavar="JOB",
        help="run only this job of the plan, e.g. 'PI/PR+ff continuous' (repeatable)",
    )
    args = parser.parse_args(argv)
    plan = Plan.quick() if args.quick else Plan.full()
    if args.only:
        jobs = [j for j in plan.jobs if f"{j[0].label()} {j[1]}" in args.only]
        known = ", ".join(f"'{j[0].label()} {j[1]}'" for j in plan.jobs)
        if len(jobs) != len(set(args.only)):
            parser.error(f"--only must name jobs of the plan: {known}")
        plan = replace(plan, jobs=tuple(jobs))
    result = run(plan, args.experiment, log=lambda text: print(text, file=sys.stderr, flush=True))
    paths = write_results(result, args.output)
    print(
        f"structured_icov: {len(result['designs'])} designs, {result['elapsed_s']:.0f} s; wrote "
        + ", ".join(str(p) for p in paths)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
