"""Which plant did the paper use? ``paper_plant [--quick] --output DIR``.

The paper gives no plant values. This command searches ``L_i``, ``C``, ``L_g`` and ``Z_L`` over
physical ranges (:data:`SPACE`: 0.1-10 mH, 1-100 uF, 0.1-10 mH, 1-100 ohm, log-spaced) for the
values whose Table II gammas (the four cases of :data:`scenario_runner.table2.PAPER_CASES`,
verified synthesis) come closest to the paper's, in both formulations:

- **residual** (:func:`residual`): the RMS over the four cases of ``log(gamma / gamma_paper)``
  (a factor of ``e`` on every case is 1; scale-free, so no case dominates);
- **search** (:func:`search`): a coarse log-spaced grid over the four values, then Nelder-Mead
  in the normalized log space (bounded to the ranges) from the best grid points; every grid
  point is a point of the sweep engine (:class:`scenario_runner.sweep.Sweep`: dask, cached,
  killed after its timeout), and every Nelder-Mead run is one point too (it runs on a worker,
  its evaluations in sequence);
- at the best fit, per case: the verified gamma, the bandwidth ratio read through ``K2`` (the
  paper's ``l_i``) and through ``-K3`` (:func:`scenario_runner.study.evaluation.icov_reading`),
  and whether the ordering ``I > II > III > IV`` holds anywhere in range.

Writes ``paper_plant.json``, ``paper_plant.md`` and ``figures/residual_slices.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inverter_plant.serialization import json_safe
from scenario_runner.point_cache import PointCache
from scenario_runner.study import rules
from scenario_runner.sweep import Sweep
from scenario_runner.table2 import FORMULATIONS, PAPER_CASES

#: The paper's Table II gammas, cases I-IV.
PAPER_GAMMAS = tuple(case.paper_gamma for case in PAPER_CASES)

#: Evaluation function of the search: ``evaluate(point, seed) -> record`` with ``residual``.
Evaluation = Callable[[dict, object], dict]


@dataclass(frozen=True)
class SearchSpace:
    """Named positive quantities searched on a logarithmic scale.

    Attributes
    ----------
    names : tuple of str
    lows, highs : tuple of float
        Range of each, in its SI unit.

    Examples
    --------
    >>> space = SearchSpace(("a", "b"), (1.0, 1.0), (100.0, 10.0))
    >>> {k: round(v, 12) for k, v in space.values(np.array([0.5, 1.0])).items()}
    {'a': 10.0, 'b': 10.0}
    >>> space.unit(space.values(np.array([0.25, 0.0]))).round(12).tolist()
    [0.25, 0.0]
    """

    names: tuple[str, ...]
    lows: tuple[float, ...]
    highs: tuple[float, ...]

    def __post_init__(self):
        if not (len(self.names) == len(self.lows) == len(self.highs)):
            raise ValueError("names, lows and highs must have the same length")
        for name, low, high in zip(self.names, self.lows, self.highs, strict=True):
            if not (0 < low < high and math.isfinite(high)):
                raise ValueError(f"{name}: need 0 < low < high, got {low!r}, {high!r}")

    def values(self, unit: np.ndarray) -> dict[str, float]:
        """Physical values at a point of the unit cube (0: low, 1: high, log-linear)."""
        unit = np.clip(np.asarray(unit, dtype=float), 0.0, 1.0)
        return {
            name: float(math.exp(math.log(low) + u * (math.log(high) - math.log(low))))
            for name, low, high, u in zip(self.names, self.lows, self.highs, unit, strict=True)
        }

    def unit(self, values: dict[str, float]) -> np.ndarray:
        """The unit-cube point of physical values."""
        return np.array(
            [
                (math.log(values[name]) - math.log(low)) / (math.log(high) - math.log(low))
                for name, low, high in zip(self.names, self.lows, self.highs, strict=True)
            ]
        )

    def grid(self, levels: int) -> list[dict[str, float]]:
        """Every combination of ``levels`` log-spaced values per quantity (ends included)."""
        axis = np.linspace(0.0, 1.0, levels) if levels > 1 else np.array([0.5])
        mesh = np.meshgrid(*[axis] * len(self.names), indexing="ij")
        units = np.stack([m.ravel() for m in mesh], axis=1)
        return [self.values(u) for u in units]


#: The physical ranges of the issue: L_i, L_g 0.1-10 mH, C 1-100 uF, Z_L 1-100 ohm.
SPACE = SearchSpace(
    names=("inverter_inductance", "capacitance", "grid_inductance", "load_resistance"),
    lows=(1e-4, 1e-6, 1e-4, 1.0),
    highs=(1e-2, 1e-4, 1e-2, 100.0),
)


def residual(gammas: Sequence[float | None], paper: Sequence[float] = PAPER_GAMMAS) -> float:
    """RMS of ``log(gamma / gamma_paper)`` over the cases; inf if any gamma is missing.

    Examples
    --------
    >>> residual([1.0, 2.0], [1.0, 2.0])
    0.0
    >>> round(residual([math.e, 1.0], [1.0, math.e]), 12)  # both a factor e off
    1.0
    >>> residual([None, 2.0], [1.0, 2.0])
    inf
    """
    if len(gammas) != len(paper):
        raise ValueError(f"{len(gammas)} gammas for {len(paper)} paper values")
    logs = []
    for gamma, target in zip(gammas, paper, strict=True):
        if gamma is None or not (math.isfinite(gamma) and gamma > 0):
            return math.inf
        logs.append(math.log(gamma / target))
    return math.sqrt(sum(x * x for x in logs) / len(logs))


def ordering_holds(gammas: Sequence[float | None]) -> bool:
    """The paper's ordering: every gamma strictly below the one before (I > II > III > IV)."""
    if any(g is None or not math.isfinite(g) for g in gammas):
        return False
    return all(a > b for a, b in zip(gammas, gammas[1:], strict=False))


# ---------------------------------------------------------------------------------------------
# The evaluation of one plant (runs on a worker)
# ---------------------------------------------------------------------------------------------


def evaluate_plant(point: dict, seed: object = None) -> dict:
    """Table II's four verified gammas and ICOV readings for one plant.

    Parameters
    ----------
    point : dict
        ``values`` (the :data:`SPACE` quantities, SI), ``formulation``; optional ``readings``
        (default True): the ICOV readings, which cost a frequency sweep per case.
    seed : ignored
        (The sweep engine's signature.)

    Returns
    -------
    dict
        ``status``, ``gammas`` (None where the synthesis failed, with ``errors``), ``residual``,
        ``ordering``, and per case ``ratio_k2``, ``ratio_k3``, ``omega_i``, ``omega_v``,
        ``omega_i_k3``, ``omega_v_k3`` (lists in case order).
    """
    from hinf_controller.config import ControllerConfig
    from hinf_controller.generalized_plant import build_generalized_plant
    from hinf_controller.synthesis import SynthesisOptions, synthesize
    from scenario_runner.study.evaluation import icov_reading

    del seed
    start = time.perf_counter()
    readings = point.get("readings", True)
    record: dict = {"status": "ok", "gammas": [], "errors": {}}
    keys = ("omega_i", "omega_v", "bandwidth_ratio", "omega_i_k3", "omega_v_k3", "ratio_k3")
    for key in keys:
        record[key] = []
    for case in PAPER_CASES:
        config = ControllerConfig(
            formulation=point["formulation"],
            plant_parameters=dict(point["values"]),
            control_weight=case.control_weight,
            disturbance_weight=case.disturbance_weight,
        )
        reading = dict.fromkeys(keys)
        try:
            gp = build_generalized_plant(
                config.plant_model(), config.weights(), config.noise_weight
            )
            result = synthesize(gp, SynthesisOptions(backoff=config.gamma_backoff))
            gamma = float(result.gamma)
            if readings:
                reading.update(
                    {
                        k: v
                        for k, v in icov_reading(result.controller, config.parameters).items()
                        if k in keys
                    }  # fmt: skip
                )
        except Exception as exc:  # noqa: BLE001 - a case without a controller is recorded
            gamma = None
            record["errors"][case.name] = (
                f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
            )
        record["gammas"].append(gamma)
        for key in keys:
            record[key].append(reading[key])
    record["residual"] = residual(record["gammas"])
    record["ordering"] = ordering_holds(record["gammas"])
    record["seconds"] = time.perf_counter() - start
    return json_safe(record)


# ---------------------------------------------------------------------------------------------
# The search: a grid, then Nelder-Mead from its best points (both on the sweep engine)
# ---------------------------------------------------------------------------------------------


def refine(point: dict, seed: object = None) -> dict:
    """Nelder-Mead on ``point["evaluate"]``'s residual in the unit cube of ``point["space"]``,
    from ``point["start"]`` (physical values); one sweep point, run on a worker.

    Returns
    -------
    dict
        ``status``, ``values`` and ``record`` of the best evaluation, ``residual``,
        ``evaluations``, ``start``.
    """
    import scipy.optimize

    del seed
    evaluate: Evaluation = point["evaluate"]
    space: SearchSpace = point["space"]
    context = dict(point.get("context") or {})
    seen: dict[tuple, dict] = {}

    def objective(unit: np.ndarray) -> float:
        values = space.values(unit)
        key = tuple(round(v, 15) for v in values.values())
        if key not in seen:
            seen[key] = {"values": values, "record": evaluate({**context, "values": values}, None)}
        value = seen[key]["record"].get("residual", math.inf)
        return float(value) if value is not None and math.isfinite(value) else 1e6

    x0 = space.unit(point["start"])
    step = float(point.get("initial_step", 0.1))
    simplex = np.vstack([x0] + [np.clip(x0 + step * e, 0, 1) if x0 @ e < 0.5 else x0 - step * e
                                for e in np.eye(x0.size)])  # fmt: skip
    scipy.optimize.minimize(
        objective,
        x0,
        method="Nelder-Mead",
        bounds=[(0.0, 1.0)] * x0.size,
        options={
            "maxfev": int(point.get("max_evaluations", 60)),
            "initial_simplex": simplex,
            "xatol": 1e-3,
            "fatol": 1e-4,
        },
    )
    best = min(seen.values(), key=lambda s: _finite(s["record"].get("residual")))
    ordered = [s for s in seen.values() if s["record"].get("ordering")]
    best_ordered = min(ordered, key=lambda s: _finite(s["record"].get("residual")), default=None)
    return json_safe(
        {
            "status": "ok",
            "start": point["start"],
            "values": best["values"],
            "record": best["record"],
            "residual": best["record"].get("residual"),
            "evaluations": len(seen),
            "path_residuals": [_finite(s["record"].get("residual")) for s in seen.values()],
            "evaluated": [
                {"values": s["values"], "gammas": s["record"].get("gammas")} for s in seen.values()
            ],
            "best_ordered": best_ordered,
        }
    )


def refine_key(point: dict) -> dict:
    """What a Nelder-Mead run's record depends on (its cache key)."""
    return {
        "evaluate": f"{point['evaluate'].__module__}.{point['evaluate'].__qualname__}",
        "space": [point["space"].names, point["space"].lows, point["space"].highs],
        "context": point.get("context"),
        "start": point["start"],
        "max_evaluations": point.get("max_evaluations"),
        "initial_step": point.get("initial_step"),
    }


def _finite(value) -> float:
    return float(value) if value is not None and math.isfinite(value) else math.inf


@dataclass(frozen=True)
class SearchPlan:
    """The size of a search.

    Attributes
    ----------
    levels : int
        Grid values per quantity (``levels ** len(space.names)`` points per context).
    n_refine : int
        Nelder-Mead runs per context, from the best grid points.
    max_evaluations : int
        Evaluations per Nelder-Mead run.
    """

    levels: int
    n_refine: int
    max_evaluations: int


def search(
    evaluate: Evaluation,
    space: SearchSpace,
    contexts: Sequence[dict],
    plan: SearchPlan,
    sweep: Sweep,
    key: Callable[[dict], dict] | None = None,
    refine_timeout: float | None = None,
    log=print,
) -> list[dict]:
    """Grid then Nelder-Mead, for every context (e.g. each formulation).

    Parameters
    ----------
    evaluate : callable
        Module-level ``evaluate(point, seed) -> record`` with ``residual``; ``point`` is a
        context with ``values`` added.
    space : SearchSpace
    contexts : sequence of dict
        What each search holds fixed (picklable, JSON-safe).
    plan : SearchPlan
    sweep : Sweep
        Where the grid points and the Nelder-Mead runs are evaluated.
    key : callable, optional
        The cache key of a grid point (no caching without it).
    refine_timeout : float, optional
        The time limit of one Nelder-Mead run (all its evaluations); the sweep's own by default.

    Returns
    -------
    list of dict
        Per context: ``context``, ``grid`` (points with their records), ``refined`` (the
        Nelder-Mead records) and ``best`` (``values``, ``record``, ``residual``, ``found_by``).
    """
    grid = space.grid(plan.levels)
    points = [{**context, "values": values} for context in contexts for values in grid]
    log(f"search: {len(points)} grid points on {sweep.workers or 'this process'} worker(s)")
    records = sweep.map(evaluate, points, key=key, label="grid")
    out = []
    for c, context in enumerate(contexts):
        mine = records[c * len(grid) : (c + 1) * len(grid)]
        out.append(
            {
                "context": context,
                "grid": [{"values": v, "record": r} for v, r in zip(grid, mine, strict=True)],
            }
        )
    starts = []
    for entry in out:
        ranked = sorted(entry["grid"], key=lambda g: _finite(g["record"].get("residual")))
        for g in ranked[: plan.n_refine]:
            if math.isfinite(_finite(g["record"].get("residual"))):
                starts.append(
                    {
                        "evaluate": evaluate,
                        "space": space,
                        "context": entry["context"],
                        "start": g["values"],
                        "max_evaluations": plan.max_evaluations,
                        "initial_step": 0.5 / max(plan.levels - 1, 1),
                    }
                )
    log(f"search: {len(starts)} Nelder-Mead runs of up to {plan.max_evaluations} evaluations")
    grid_timeout = sweep.timeout
    if refine_timeout is not None and grid_timeout is not None:
        sweep.timeout = refine_timeout
    try:
        refined = sweep.map(refine, starts, key=refine_key, label="refine") if starts else []
    finally:
        sweep.timeout = grid_timeout
    for entry in out:
        entry["refined"] = [
            r for s, r in zip(starts, refined, strict=True) if s["context"] == entry["context"]
        ]
        candidates = [
            {"values": g["values"], "record": g["record"], "found_by": "grid"}
            for g in entry["grid"]
        ] + [
            {"values": r["values"], "record": r["record"], "found_by": "nelder-mead"}
            for r in entry["refined"]
            if r.get("status") == "ok"
        ]
        best = min(candidates, key=lambda c: _finite(c["record"].get("residual")))
        entry["best"] = {**best, "residual": best["record"].get("residual")}
    return out


# ---------------------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------------------

#: The shipped plans: the full run (about 15 minutes on 2 loaded cores) and ``--quick``.
FULL = SearchPlan(levels=3, n_refine=2, max_evaluations=30)
QUICK = SearchPlan(levels=2, n_refine=1, max_evaluations=8)

#: Evaluation version: part of every cache key, changed when a record's meaning changes.
EVALUATION_VERSION = 1


def plant_key(point: dict) -> dict:
    """The cache key of one plant evaluation."""
    return {"version": EVALUATION_VERSION, "paper_plant": point}


def run(plan: SearchPlan, sweep: Sweep, log=print) -> dict:
    """The search in both formulations; the content of ``paper_plant.json``."""
    begin = time.perf_counter()
    contexts = [{"formulation": formulation} for formulation in FORMULATIONS]
    refine_timeout = None if sweep.timeout is None else sweep.timeout * plan.max_evaluations
    searches = search(
        evaluate_plant,
        SPACE,
        contexts,
        plan,
        sweep,
        key=plant_key,
        refine_timeout=refine_timeout,
        log=log,
    )
    out = []
    for entry in searches:
        evaluated = [(g["values"], g["record"]) for g in entry["grid"]]
        evaluated += [
            (e["values"], {"gammas": e["gammas"]})
            for r in entry["refined"]
            if r.get("status") == "ok"
            for e in r["evaluated"]
        ]
        gammas = [r.get("gammas") for _, r in evaluated if r.get("gammas")]
        complete = [g for g in gammas if all(x is not None for x in g)]
        ordered_grid = [g for g in entry["grid"] if g["record"].get("ordering")]
        ordered_refined = [r["best_ordered"] for r in entry["refined"] if r.get("best_ordered")]
        ordered = [{"values": g["values"], "record": g["record"]} for g in ordered_grid]
        ordered += ordered_refined
        best_ordered = min(
            ordered, key=lambda o: _finite(o["record"].get("residual")), default=None
        )
        out.append(
            {
                "formulation": entry["context"]["formulation"],
                "best": entry["best"],
                "grid": entry["grid"],
                "refined": [
                    {k: v for k, v in r.items() if k != "evaluated"} for r in entry["refined"]
                ],
                "evaluated": len(evaluated),
                "evaluated_complete": len(complete),
                "ordering_count": sum(ordering_holds(g) for g in complete),
                "case_i_above_ii_count": sum(g[0] > g[1] for g in complete),
                "best_ordered": best_ordered,
                "failed_points": sum(g["record"].get("status") != "ok" for g in entry["grid"]),
            }
        )
    return json_safe(
        {
            "paper_gammas": list(PAPER_GAMMAS),
            "cases": [case.name for case in PAPER_CASES],
            "residual": "RMS over the four cases of log(gamma / gamma_paper)",
            "space": {
                name: [low, high]
                for name, low, high in zip(SPACE.names, SPACE.lows, SPACE.highs, strict=True)
            },
            "plan": {
                "levels": plan.levels,
                "grid_points_per_formulation": plan.levels ** len(SPACE.names),
                "n_refine": plan.n_refine,
                "max_evaluations": plan.max_evaluations,
            },
            "workers": sweep.workers,
            "searches": out,
            "elapsed_s": time.perf_counter() - begin,
        }
    )


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if math.isfinite(value) else "-"
    return str(value)


_UNITS = {
    "inverter_inductance": (1e3, "mH", "L_i"),
    "capacitance": (1e6, "uF", "C"),
    "grid_inductance": (1e3, "mH", "L_g"),
    "load_resistance": (1.0, "ohm", "Z_L"),
}


def _values_text(values: dict) -> str:
    return ", ".join(
        f"{_UNITS[name][2]} {_fmt(value * _UNITS[name][0], 3)} {_UNITS[name][1]}"
        for name, value in values.items()
    )


def findings(result: dict) -> list[str]:
    """The summary sentences, each chosen from the numbers by a stated rule."""
    lines = []
    for s in result["searches"]:
        best = s["best"]
        record = best["record"]
        offs = [
            abs(math.log(g / target)) if g else math.inf
            for g, target in zip(record["gammas"], result["paper_gammas"], strict=True)
        ]
        worst = int(np.argmax(offs))
        # Rule (the study's): every case within PAPER_FIT_FACTOR of the paper's.
        if rules.paper_fit(record["gammas"], result["paper_gammas"]) == "reproduces":
            verdict = (
                f"reproduces the paper's gammas (every case within a factor "
                f"{rules.PAPER_FIT_FACTOR:g})"
            )
        else:
            verdict = (
                f"does not reproduce them: case {result['cases'][worst]} is a factor "
                f"{math.exp(offs[worst]):.3g} off"
            )
        gammas = " / ".join(_fmt(g) for g in record["gammas"])
        paper = " / ".join(_fmt(g) for g in result["paper_gammas"])
        lines.append(
            f"- {s['formulation']}: the best fit ({best['found_by']}) is "
            f"{_values_text(best['values'])}, residual {_fmt(best['residual'], 3)}; gammas "
            f"{gammas} against the paper's {paper}; it {verdict}."
        )
        if s["ordering_count"]:
            o = s["best_ordered"]
            ordering = (
                f"the ordering I > II > III > IV holds at {s['ordering_count']} of "
                f"{s['evaluated_complete']} plants evaluated; the closest of them"
                + (
                    f" ({_values_text(o['values'])}) has residual "
                    f"{_fmt(o['record'].get('residual'), 3)}"
                    if o
                    else ""
                )
            )
        else:
            ordering = (
                f"the ordering I > II > III > IV holds at none of the {s['evaluated_complete']} "
                "plants evaluated"
            )
        lines.append(
            f"- {s['formulation']}: {ordering}; gamma_I > gamma_II (the paper's) at "
            f"{s['case_i_above_ii_count']} of them."
        )
        ratios = ", ".join(
            f"{case} {_fmt(k2, 3)} (K2) / {_fmt(k3, 3)} (-K3)"
            for case, k2, k3 in zip(
                result["cases"], record["bandwidth_ratio"], record["ratio_k3"], strict=True
            )
        )
        lines.append(
            f"- {s['formulation']}: bandwidth ratios omega_i / omega_v at the best fit: {ratios} "
            "(the paper: ~1e-2, ~1, ~1e3, ~1e3; '-': no inner bandwidth)."
        )
    return lines


def markdown(result: dict) -> str:
    """``paper_plant.md``."""
    plan = result["plan"]
    out = [
        "# Which plant did the paper use?",
        "",
        "Search over "
        + ", ".join(
            f"{_UNITS[n][2]} {_fmt(lo * _UNITS[n][0], 3)}-{_fmt(hi * _UNITS[n][0], 3)} "
            f"{_UNITS[n][1]}"
            for n, (lo, hi) in result["space"].items()
        )
        + f" (log-spaced) for the Table II gammas closest to the paper's "
        f"({', '.join(_fmt(g) for g in result['paper_gammas'])}). Residual: "
        f"{result['residual']}. Grid of {plan['levels']} values per quantity "
        f"({plan['grid_points_per_formulation']} plants per formulation), then Nelder-Mead in "
        f"log space from the {plan['n_refine']} best grid point(s), {plan['max_evaluations']} "
        f"evaluations each; {result['workers']} worker(s), {result['elapsed_s']:.0f} s.",
        "",
        "## Findings",
        "",
        *findings(result),
        "",
        "## Best fit per formulation",
        "",
        "| formulation | plant | residual | case | gamma | paper | ratio (K2) | ratio (-K3) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in result["searches"]:
        record = s["best"]["record"]
        for k, case in enumerate(result["cases"]):
            head = (
                [
                    s["formulation"],
                    _values_text(s["best"]["values"]),
                    _fmt(s["best"]["residual"], 3),
                ]
                if k == 0
                else ["", "", ""]
            )
            out.append(
                "| "
                + " | ".join(
                    head
                    + [
                        case,
                        _fmt(record["gammas"][k]),
                        _fmt(result["paper_gammas"][k]),
                        _fmt(record["bandwidth_ratio"][k], 3),
                        _fmt(record["ratio_k3"][k], 3),
                    ]
                )
                + " |"
            )
    out += ["", "## Nelder-Mead runs", "", "| formulation | start | end | residual | evaluations |"]
    out.append("|---|---|---|---|---|")
    for s in result["searches"]:
        for r in s["refined"]:
            if r.get("status") != "ok":
                out.append(f"| {s['formulation']} | failed: {r.get('reason', '')} | | | |")
                continue
            out.append(
                f"| {s['formulation']} | {_values_text(r['start'])} | {_values_text(r['values'])} "
                f"| {_fmt(r['residual'], 3)} | {r['evaluations']} |"
            )
    out += ["", "![residual over the grid](figures/residual_slices.png)", ""]
    return "\n".join(out)


def figure(result: dict, path: Path) -> Path:
    """Residual over two 2-D slices of the grid per formulation: (L_i, C) at the best grid
    point's (L_g, Z_L), and (L_g, Z_L) at its (L_i, C)."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    searches = result["searches"]
    fig, axes = plt.subplots(len(searches), 2, figsize=(10, 4.2 * len(searches)), squeeze=False)
    pairs = ((0, 1), (2, 3))
    for row, s in enumerate(searches):
        grid = s["grid"]
        best = min(grid, key=lambda g: _finite(g["record"].get("residual")))
        for col, (a, b) in enumerate(pairs):
            names = SPACE.names
            held = [n for k, n in enumerate(names) if k not in (a, b)]
            chosen = [
                g
                for g in grid
                if all(math.isclose(g["values"][n], best["values"][n]) for n in held)
            ]
            xs = sorted({g["values"][names[a]] for g in chosen})
            ys = sorted({g["values"][names[b]] for g in chosen})
            z = np.full((len(ys), len(xs)), np.nan)
            for g in chosen:
                z[ys.index(g["values"][names[b]]), xs.index(g["values"][names[a]])] = _finite(
                    g["record"].get("residual")
                )
            z[~np.isfinite(z)] = np.nan
            axis = axes[row][col]
            sx, sy = _UNITS[names[a]], _UNITS[names[b]]
            # Log10 coordinates on linear axes: every grid value gets a cell of equal size.
            mesh = axis.pcolormesh(
                [math.log10(x * sx[0]) for x in xs],
                [math.log10(y * sy[0]) for y in ys],
                z,
                shading="nearest",
            )
            fig.colorbar(mesh, ax=axis, label="residual")
            axis.set_xlabel(f"log10 {sx[2]} ({sx[1]})")
            axis.set_ylabel(f"log10 {sy[2]} ({sy[1]})")
            axis.set_title(
                f"{s['formulation']}: at {_values_text({n: best['values'][n] for n in held})}",
                fontsize=9,
            )
            fit = s["best"]["values"]
            axis.plot(
                math.log10(fit[names[a]] * sx[0]),
                math.log10(fit[names[b]] * sy[0]),
                "r*",
                markersize=12,
            )
    fig.suptitle("residual RMS log(gamma / gamma_paper) over the grid (star: best fit)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_results(result: dict, directory: Path) -> list[Path]:
    """``paper_plant.json``, ``paper_plant.md`` and the figure."""
    directory.mkdir(parents=True, exist_ok=True)
    json_path = directory / "paper_plant.json"
    json_path.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    md_path = directory / "paper_plant.md"
    md_path.write_text(markdown(result))
    return [json_path, md_path, figure(result, directory / "figures" / "residual_slices.png")]


def main(argv: list[str] | None = None) -> int:
    """Command line: ``paper_plant [--quick] --output DIR [--scheduler ADDRESS] [--workers N]``."""
    parser = argparse.ArgumentParser(prog="paper_plant", description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, required=True)
    parser.add_argument("--quick", action="store_true", help="a 2-level grid, short refinement")
    parser.add_argument("--scheduler", help="address of a running dask scheduler")
    parser.add_argument(
        "--workers", type=int, help="local workers (default: one per core; 0: in this process)"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        help="s per plant evaluation (a Nelder-Mead run gets this times its evaluations)",
    )
    parser.add_argument(
        "--cache", type=Path, help="point cache folder (default: OUTPUT/cache; 'none': no cache)"
    )
    args = parser.parse_args(argv)
    if args.scheduler and args.workers is not None:
        parser.error("--workers and --scheduler exclude each other")
    plan = QUICK if args.quick else FULL
    cache_dir = args.output / "cache" if args.cache is None else args.cache
    cache = PointCache(None if str(cache_dir) == "none" else cache_dir)
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    with Sweep(
        workers=args.workers, scheduler=args.scheduler, timeout=args.timeout, cache=cache
    ) as sweep:
        result = run(plan, sweep, log=log)
    paths = write_results(result, args.output)
    best = ", ".join(
        f"{s['formulation']} residual {_fmt(s['best']['residual'], 3)}" for s in result["searches"]
    )
    print(
        f"paper_plant: {best}; {result['elapsed_s']:.0f} s; wrote "
        + ", ".join(str(p) for p in paths)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
