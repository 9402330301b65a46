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
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only

import matplotlib.pyplot as plt  # noqa: E402

from hinf_controller.config import ControllerConfig  # noqa: E402
from hinf_controller.design import discrete_design, sampled_design  # noqa: E402
from hinf_controller.discrete_synthesis import discrete_generalized_plant  # noqa: E402
from hinf_controller.generalized_plant import (  # noqa: E402
    GeneralizedPlant,
    build_generalized_plant,
)
from hinf_controller.margins import set_verdict  # noqa: E402
from hinf_controller.robust_stability import analyze_robustness  # noqa: E402
from hinf_controller.structured import (  # noqa: E402
    IcovStructure,
    StructuredDesign,
    TuningOptions,
    icov_controller,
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


@dataclass(frozen=True)
class MarginSettings:
    """How the robustness analysis of each design is run
    (:func:`hinf_controller.robust_stability.analyze_robustness`).

    Attributes
    ----------
    n_samples : int
        Monte Carlo points over the operating set (seeded by ``seed``).
    mu_grid : int
        Log-spaced unit-circle points of the mu sweep (points at lightly damped poles added).
    performance_samples : int
        Monte Carlo points at which the weighted norms are computed (not reported here).
    seed : int
    """

    n_samples: int = 300
    mu_grid: int = 40
    performance_samples: int = 24
    seed: int = 0


#: ``--quick``'s analysis: fewer Monte Carlo and mu-sweep points than ``robust_analysis``'s
#: defaults (300, 40) to keep the command within its time budget.
QUICK_MARGINS = MarginSettings(n_samples=100, mu_grid=20, performance_samples=0)


def robustness_margin(config: ControllerConfig, sampled, settings: MarginSettings) -> dict:
    """The robustness margin bracket of a sampled design over the controller's default
    operating set (``config.operating_set``): the analysis's lower bound (1 / its real-mu
    upper bound, :func:`hinf_controller.robust_stability.analyze_robustness`) and the smallest
    destabilizing scale found (None when none was found).

    Parameters
    ----------
    config : ControllerConfig
    sampled : ControllerDesign
        Its ``discrete`` controller is the loop analysed (ZOH plant, computation delay).
    settings : MarginSettings

    Returns
    -------
    dict
        ``margin_lower``, ``margin_upper``, ``margin_upper_searched_to``, ``verdict``
        (:func:`margin_verdict`), ``monte_carlo_unstable_fraction``, ``seconds``; or
        ``margin_error`` when the analysis raised.
    """
    if not sampled.discrete_stable:
        # The nominal loop (delta = 0) is unstable: both bounds are 0, nothing to search.
        return {
            "margin_lower": 0.0,
            "margin_upper": 0.0,
            "margin_upper_searched_to": 0.0,
            "verdict": margin_verdict(0.0, 0.0),
            "monte_carlo_unstable_fraction": None,
            "seconds": 0.0,
            "note": "nominal loop unstable "
            f"(spectral radius {sampled.discrete_spectral_radius:.4g}): not analysed",
        }
    start = time.perf_counter()
    try:
        result = analyze_robustness(
            config,
            sampled.discrete,
            n_samples=settings.n_samples,
            seed=settings.seed,
            mu_grid=settings.mu_grid,
            performance_samples=settings.performance_samples,
        )
    except Exception as exc:  # noqa: BLE001 - a failed analysis is reported, the run goes on
        return {
            "margin_lower": None,
            "margin_upper": None,
            "verdict": "not computed",
            "margin_error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}",
            "seconds": time.perf_counter() - start,
        }
    lower, upper = result["margin_lower"], result["margin_upper"]
    return {
        "margin_lower": lower,
        "margin_upper": upper,
        "margin_upper_searched_to": result["margin_upper_searched_to"],
        "verdict": margin_verdict(lower, upper),
        "monte_carlo_unstable_fraction": result["monte_carlo"]["unstable_fraction"],
        "seconds": time.perf_counter() - start,
    }


def margin_verdict(lower: float | None, upper: float | None) -> str:
    """What a margin bracket says about the declared set (scale 1).

    :func:`hinf_controller.margins.set_verdict` in words, and ``nominally unstable`` when the
    destabilizing point is at scale 0 (the loop with the delay is unstable at the centre).

    Examples
    --------
    >>> margin_verdict(0.174, 0.336), margin_verdict(0.125, 1.80), margin_verdict(1.2, None)
    ('not robustly stable', 'undecided', 'robustly stable')
    """
    if lower is None:
        return "not computed"
    if upper is not None and upper <= 0.0:
        return "nominally unstable"
    return _VERDICT_WORDS[set_verdict(lower, upper)]


_VERDICT_WORDS = {"yes": "robustly stable", "no": "not robustly stable", "undecided": "undecided"}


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
    margins : MarginSettings or None
        The robustness analysis of every design and of the full-order reference; None skips
        it (``margin_lower`` null, "not computed").
    """

    jobs: tuple[tuple[IcovStructure, str, tuple[float, ...]], ...]
    n_starts: int
    options: TuningOptions
    margins: MarginSettings | None = MarginSettings()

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
            margins=QUICK_MARGINS,
        )


def full_order_reference(
    gp: GeneralizedPlant, config: ControllerConfig, margins: MarginSettings | None = None
) -> dict:
    """The full-order optimum on the same generalized plant: verified gamma and its bounds,
    and with ``margins`` its robustness margin bracket (the loop the stack implements)."""
    start = time.perf_counter()
    if gp.system.isctime():
        result = synthesize(gp, SynthesisOptions(sb10ad_estimate=True))
        sampled = sampled_design(config, result.controller, result)
        gamma_sb10ad = result.gamma_sb10ad
    else:
        # The discrete pipeline builds this same generalized plant from the configuration.
        sampled = discrete_design(config.replace(synthesis_domain="discrete"))
        result = sampled.synthesis
        gamma_sb10ad = None
    reference = {
        "gamma": result.gamma,
        "norm": result.norm.value,
        "gamma_sb10ad": gamma_sb10ad,
        "order": int(result.controller.nstates),
        "elapsed_s": time.perf_counter() - start,
    }
    if margins is not None:
        reference["margin"] = robustness_margin(config, sampled, margins)
    return reference


def table1_verdict(
    experiment, config: ControllerConfig, design: StructuredDesign, margins: MarginSettings | None
) -> dict:
    """Sample a tuned design like every design (Tustin at the control rate, discrete loop
    with the delay) and run the Table I experiment in process; the study's verdict, and with
    ``margins`` the robustness margin bracket under ``margin``."""
    sampled = sampled_design(config, design.controller)
    record = {"status": "ok", **sampled.summary()}
    if sampled.discrete_stable:
        recording = simulate(experiment, sampled)
        record.update(run_fields(experiment, recording))
        record.pop("segments", None)
    else:
        record["simulated"] = False
    record["works"] = works(record)
    if margins is not None:
        record["margin"] = robustness_margin(config, sampled, margins)
    return record


def design_entry(
    design: StructuredDesign,
    domain: str,
    reference: dict,
    verdict: dict,
    elapsed: float,
) -> dict:
    """One element of ``designs`` in the JSON."""
    check = design.verification.norm
    margin = verdict.get("margin") or {}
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
        "margin_lower": margin.get("margin_lower"),
        "margin_upper": margin.get("margin_upper"),
        "margin_upper_searched_to": margin.get("margin_upper_searched_to"),
        "margin_verdict": margin.get("verdict", "not computed"),
        "margin_error": margin.get("margin_error"),
        "margin_monte_carlo_unstable_fraction": margin.get("monte_carlo_unstable_fraction"),
        "margin_seconds": margin.get("seconds"),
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
                    "margin_upper": None,
                    "margin_verdict": "not computed",
                }
            )
            continue
        design, elapsed, found_by = tuned[ratio]
        verdict = table1_verdict(experiment, config, design, plan.margins)
        entry = design_entry(design, domain, reference, verdict, elapsed)
        entry["found_by"] = found_by
        entries.append(entry)
        log(
            f"{entry['structure']} {domain} ratio "
            f"{'free' if ratio is None else f'{ratio:g}'}: gamma {design.gamma:.4g} "
            f"(full order {reference['gamma']:.4g}, {found_by} pass), measured ratio "
            f"{design.ratio:.3g}, works {entry['works']}, margin "
            f"[{_fmt(entry['margin_lower'], 3)}, {_fmt(entry['margin_upper'], 3)}], {elapsed:.0f} s"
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
            references[key] = full_order_reference(gp, config, plan.margins)
            margin = references[key].get("margin") or {}
            log(
                f"full-order {key}: gamma {references[key]['gamma']:.4g}, margin "
                f"[{_fmt(margin.get('margin_lower'), 3)}, {_fmt(margin.get('margin_upper'), 3)}]"
            )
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
            "margin_settings": None if plan.margins is None else asdict(plan.margins),
            "operating_set": base.controller.operating_set.as_dict(),
            "full_order": references,
            "designs": designs,
            "elapsed_s": time.perf_counter() - begin,
        }
    )


def structure_of(label: str) -> IcovStructure:
    """The structure of a label (:meth:`IcovStructure.label`), e.g. ``PI/PR+ff``."""
    return IcovStructure(inner=label.split("/")[0], voltage_feedforward=label.endswith("+ff"))


def add_margins(result: dict, settings: MarginSettings, log=print) -> dict:
    """A stored result with every design's margin bracket (re)computed from its gains, and each
    full-order reference's from the current full-order design (its gamma is recorded beside
    the margin, ``gamma_of_analysed_design``); the gammas are left as stored."""
    base = load_experiment(result["experiment"])
    out = json_safe(result)
    for key, reference in out["full_order"].items():
        domain, formulation = key.split("/")
        config = base.with_controller(formulation=formulation).controller
        gp = (
            build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)
            if domain == "continuous"
            else discrete_generalized_plant(config)
        )
        fresh = full_order_reference(gp, config, settings)
        reference["margin"] = {**fresh["margin"], "gamma_of_analysed_design": fresh["gamma"]}
        log(f"full-order {key}: margin {_bracket(reference['margin'])}")
    for design in out["designs"]:
        if design.get("gamma_structured") is None:
            continue
        structure = structure_of(design["structure"])
        config = base.with_controller(formulation=structure.formulation).controller
        control_input = config.plant_model().control_inputs[0]
        sampled = sampled_design(config, icov_controller(structure, design["gains"], control_input))
        margin = robustness_margin(config, sampled, settings)
        design.update(
            margin_lower=margin.get("margin_lower"),
            margin_upper=margin.get("margin_upper"),
            margin_upper_searched_to=margin.get("margin_upper_searched_to"),
            margin_verdict=margin.get("verdict", "not computed"),
            margin_error=margin.get("margin_error"),
            margin_monte_carlo_unstable_fraction=margin.get("monte_carlo_unstable_fraction"),
            margin_seconds=margin.get("seconds"),
        )
        log(
            f"{design['structure']} {design['domain']} ratio {design['ratio']:.3g}: margin "
            f"{_bracket(_design_margin(design))}"
        )
    out["margin_settings"] = asdict(settings)
    out["operating_set"] = base.controller.operating_set.as_dict()
    return out


# ---------------------------------------------------------------------------------------------
# The best designs through the ROS 2 nodes
# ---------------------------------------------------------------------------------------------

#: The imposed ratio whose design also runs through the nodes (when its Table I run works).
ROS_RATIO = 10.0


def gains_text(gains: dict[str, float]) -> str:
    """``icov_gains`` text of a design: ``name=value`` pairs, each value's shortest exact repr.

    Examples
    --------
    >>> gains_text({"inner_gain": 0.1, "outer_gain": 2.5e-3})
    'inner_gain=0.1, outer_gain=0.0025'
    """
    return ", ".join(f"{name}={float(value)!r}" for name, value in gains.items())


def ros_candidates(designs: list[dict]) -> list[dict]:
    """The designs run through the nodes: each job's free optimum, and its design at
    :data:`ROS_RATIO`, when its in-process Table I run works."""
    return [
        d
        for d in designs
        if d.get("gamma_structured") is not None
        and d["works"]
        and (not d["ratio_imposed"] or d["ratio"] == ROS_RATIO)
    ]


def structured_experiment(experiment_name: str, design: dict):
    """The Table I experiment with a tuned design as its controller (law ``icov`` with
    ``icov_gains``), the formulation the design was tuned in."""
    formulation = "paper" if design["structure"].endswith("+ff") else "physical"
    return load_experiment(experiment_name).with_controller(
        law="icov", formulation=formulation, icov_gains=gains_text(design["gains"])
    )


def ros_run(experiment_name: str, design: dict, directory: Path, timeout: float = 900.0) -> dict:
    """One tuned design through the three node processes (``run_experiment``), compared with
    the in-process run of the same experiment.

    The controller node builds the law from ``icov_gains`` itself; the in-process run is the
    same configuration designed and simulated here. Also checked: that law, as sampled,
    equals the tuner's (its gains through :func:`hinf_controller.structured.icov_controller`).

    Returns
    -------
    dict
        ``ros_status``, ``equal_in_process`` (every sample bit for bit), ``rows`` of each run,
        ``max_abs_difference``, ``same_law_as_tuned``, ``report`` (folder), ``wall_s``.
    """
    import numpy as np

    from hinf_controller.design import design_controller_guarded
    from scenario_runner.study.run import run_through_ros

    experiment = structured_experiment(experiment_name, design)
    config = experiment.controller
    sampled = design_controller_guarded(config)
    structure = structure_of(design["structure"])
    tuned = sampled_design(
        config, icov_controller(structure, design["gains"], config.plant_model().control_inputs[0])
    )
    same_law = all(
        np.array_equal(getattr(tuned.discrete, m), getattr(sampled.discrete, m))
        for m in ("A", "B", "C", "D")
    )
    reference = simulate(experiment, sampled)
    start = time.perf_counter()
    record = {
        "method": "structured",
        "experiment": experiment_name,
        "simulate": True,
        "config": config.as_dict(),
    }
    recording, _, fields = run_through_ros(record, directory, timeout)
    wall = time.perf_counter() - start
    rows = (len(recording.data), len(reference.data))
    same_shape = recording.data.shape == reference.data.shape
    equal = same_shape and recording.names == reference.names
    equal = bool(equal and np.array_equal(recording.data, reference.data))
    difference = float(np.max(np.abs(recording.data - reference.data))) if same_shape else None
    reports = sorted(p for p in directory.iterdir() if p.is_dir())
    return {
        "structure": design["structure"],
        "domain": design["domain"],
        "ratio": design["ratio"],
        "ratio_imposed": design["ratio_imposed"],
        "icov_gains": config.icov_gains,
        "ros_status": fields.get("ros_status"),
        "ros_trip_reason": recording.trip_reason,
        "in_process_trip_reason": reference.trip_reason,
        "rows_ros": rows[0],
        "rows_in_process": rows[1],
        "equal_in_process": equal,
        "max_abs_difference": difference,
        "same_law_as_tuned": bool(same_law),
        "ros_works": bool(works({"status": "ok", **sampled.summary(), **fields})),
        "report": str(reports[-1]) if reports else None,
        "wall_s": wall,
    }


def ros_runs(result: dict, directory: Path, log=print) -> list[dict]:
    """:func:`ros_run` for every :func:`ros_candidates` design; a failed run is recorded."""
    out = []
    for k, design in enumerate(ros_candidates(result["designs"])):
        label = (
            f"{design['structure']} {design['domain']} "
            f"{'ratio ' + format(design['ratio'], 'g') if design['ratio_imposed'] else 'free'}"
        )
        try:
            entry = ros_run(result["experiment"], design, directory / f"design_{k}")
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the others go on
            entry = {
                "structure": design["structure"],
                "domain": design["domain"],
                "ratio": design["ratio"],
                "ratio_imposed": design["ratio_imposed"],
                "error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}",
            }
        log(
            f"ROS run {label}: status {entry.get('ros_status')}, bit for bit "
            f"{entry.get('equal_in_process')}, {entry.get('error', '')}"
        )
        out.append(entry)
    return out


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
    return lines + margin_findings(result)


def _bracket(margin: dict | None) -> str:
    """``[lower, upper] (verdict)``; an upper bound not found is ``>searched``."""
    if not margin or margin.get("margin_lower") is None:
        return "not computed"
    upper = margin.get("margin_upper")
    if upper is None:
        searched = margin.get("margin_upper_searched_to")
        upper_text = f"none up to {_fmt(searched, 3)}" if searched is not None else "none found"
    else:
        upper_text = _fmt(upper, 3)
    return f"[{_fmt(margin['margin_lower'], 3)}, {upper_text}] ({margin['verdict']})"


def _design_margin(design: dict) -> dict:
    return {
        "margin_lower": design.get("margin_lower"),
        "margin_upper": design.get("margin_upper"),
        "margin_upper_searched_to": design.get("margin_upper_searched_to"),
        "verdict": design.get("margin_verdict", "not computed"),
    }


def margin_findings(result: dict) -> list[str]:
    """The robustness sentences: each group's free design and imposed ratios against the
    full-order reference of the same domain and formulation (verdicts by
    :func:`margin_verdict`)."""
    lines = []
    for (structure, domain), group in _groups(result["designs"]).items():
        computed = [d for d in group if d.get("margin_lower") is not None]
        if not computed:
            continue
        formulation = "paper" if structure.endswith("+ff") else "physical"
        reference = result["full_order"].get(f"{domain}/{formulation}", {}).get("margin")
        ref_verdict = (reference or {}).get("verdict", "not computed")
        parts = [
            f"{'free' if not d['ratio_imposed'] else 'ratio ' + _fmt(d['ratio'], 3)} "
            f"{_bracket(_design_margin(d))}"
            for d in computed
        ]
        stable = [d for d in computed if d["margin_verdict"] == "robustly stable"]
        where_not = [
            _fmt(d["ratio"], 3) if d["ratio_imposed"] else "free"
            for d in stable
            if ref_verdict in ("not robustly stable", "nominally unstable")
        ]
        sentence = (
            f"- Robustness over the default operating set, {structure} ({domain}): margin "
            f"bracket {'; '.join(parts)}; the full order {_bracket(reference)}."
        )
        # Rule: the comparison is stated only when the verdicts differ in kind.
        if where_not:
            sentence += (
                f" The structured loop is certified robustly stable ({', '.join(where_not)}) "
                "where the full-order design is not."
            )
        lines.append(sentence)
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
        "| domain / formulation | gamma (verified) | SB10AD estimate | order | "
        "margin [lower, upper] |",
        "|---|---|---|---|---|",
    ]
    for key, ref in result["full_order"].items():
        out.append(
            f"| {key} | {_fmt(ref['gamma'])} | {_fmt(ref['gamma_sb10ad'])} | {ref['order']} | "
            f"{_bracket(ref.get('margin'))} |"
        )
    out.append("")
    for (structure, domain), group in _groups(result["designs"]).items():
        out += [
            f"## {structure}, {domain}",
            "",
            "| ratio | measured ratio | gamma_structured | / full order | AB13DD | sweep | "
            "omega_i (rad/s) | omega_v (rad/s) | gains | works | settling (cycles) | "
            "margin [lower, upper] |",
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
                f"{_bracket(_design_margin(d))} |"
            )
        out.append("")
    if "ros_runs" in result:
        out += ros_markdown(result["ros_runs"])
    out += [
        "Settling: worst tracking / disturbance segment of the Table I run, in grid cycles "
        "(the study's verdict: both within 2 cycles and the load-step peak within 5 % of the "
        "reference). Margin: the robustness analysis of the sampled loop over the "
        "controller's default operating set (scale 1 = the set; lower: 1 / the analysis's "
        "mu upper bound, upper: the smallest destabilizing scale found; "
        + _margin_settings_text(result.get("margin_settings"))
        + ").",
        "",
        "![gamma against the ratio](figures/gamma_vs_ratio.png)",
        "",
    ]
    return "\n".join(out)


def ros_markdown(runs: list[dict]) -> list[str]:
    """The section on the designs run through the three node processes."""
    out = [
        "## Through the ROS 2 nodes",
        "",
        "Each job's free optimum and its design at ratio "
        f"{_fmt(ROS_RATIO)} when its in-process Table I run works, as an experiment with "
        "`law: icov` and the tuned `icov_gains`, through the plant, controller and scenario node "
        "processes (`run_experiment`); compared sample by sample with the in-process run of the "
        "same experiment.",
        "",
        "| design | ROS status | works (ROS run) | rows (ROS / in process) | bit for bit | "
        "max difference | law = the tuner's | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    if not runs:
        out.append("| none (no design qualified) | | | | | | | |")
    for r in runs:
        label = (
            f"{r['structure']} {r['domain']} "
            f"{'ratio ' + _fmt(r['ratio'], 3) if r['ratio_imposed'] else 'free'}"
        )
        if "error" in r:
            out.append(f"| {label} | failed: {r['error']} | | | | | | |")
            continue
        out.append(
            f"| {label} | {r['ros_status']} | {_fmt(r['ros_works'])} | {r['rows_ros']} / "
            f"{r['rows_in_process']} | {_fmt(r['equal_in_process'])} | "
            f"{_fmt(r['max_abs_difference'], 3)} | {_fmt(r['same_law_as_tuned'])} | "
            f"{_fmt(r['wall_s'], 3)} |"
        )
    out.append("")
    return out


def _margin_settings_text(settings: dict | None) -> str:
    if settings is None:
        return "not computed in this run"
    return (
        f"{settings['n_samples']} Monte Carlo points, seed {settings['seed']}, "
        f"{settings['mu_grid']} mu-sweep points"
    )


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
        "--ros",
        action="store_true",
        help="also run the best designs through the three ROS 2 node processes",
    )
    parser.add_argument(
        "--ros-dir", type=Path, help="where the ROS runs' reports go (default: OUTPUT/ros)"
    )
    parser.add_argument(
        "--margins-of",
        type=Path,
        metavar="JSON",
        help="tune nothing: add the margin brackets to the designs of a stored "
        "structured_icov.json (default analysis settings) and write the result to OUTPUT",
    )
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
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    if args.margins_of:
        start = time.perf_counter()
        result = add_margins(json.loads(args.margins_of.read_text()), MarginSettings(), log)
        paths = write_results(result, args.output)
        print(
            f"structured_icov: margins of {len(result['designs'])} designs, "
            f"{time.perf_counter() - start:.0f} s; wrote " + ", ".join(str(p) for p in paths)
        )
        return 0
    result = run(plan, args.experiment, log=log)
    if args.ros:
        result["ros_runs"] = json_safe(ros_runs(result, args.ros_dir or args.output / "ros", log))
    paths = write_results(result, args.output)
    print(
        f"structured_icov: {len(result['designs'])} designs, {result['elapsed_s']:.0f} s; wrote "
        + ", ".join(str(p) for p in paths)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
