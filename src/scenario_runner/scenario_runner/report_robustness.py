"""The robustness figures of a run report: margin bracket, worst case, disk margins, verdict.

Every run report (:func:`scenario_runner.report.write_report`) carries, beside the nominal
figures, the robustness analysis of the experiment's design over its controller's operating
set (:func:`hinf_controller.robust_stability.analyze_robustness`, with
:data:`REPORT_SAMPLES` Monte Carlo points, seed 0, the analysis's default mu grid, and no complex
mu curve: the report shows the margin, not the curve, :data:`REPORT_COMPLEX_CURVE`). For case
IV's design it takes about 1.7 s of one CPU (2.1 s with the complex curve, measured in session
17), so the scenario node starts it as soon as it has loaded the experiment
(:class:`RobustnessJob`: a thread that waits on a child process,
:class:`hinf_controller.guard.GuardedProcess`), beside the run, and the report collects it.
The scenario node starts that child niced, so that a composed run keeps its CPU, and lets it
have every CPU once the run is over.
The child designs the controller from the same configuration as the controller node (the
report says so when the two gammas differ).

The analysis is kept in the reports' cache (:mod:`scenario_runner.report_cache`), keyed by
the configuration, the designed controller's matrices, the analysis's settings and the source
that computes it (:func:`analysis_key`): a second run of the same experiment reads it instead
of computing it again, and its report says so (``cached`` in the result).

Where the analysis does not apply (a plant with more than one control input, a nominal loop
that is unstable, ...) the report says why instead.
"""

from __future__ import annotations

import math
import threading
import time
from types import SimpleNamespace
from typing import Any

from hinf_controller.guard import (
    ComputationFailed,
    ComputationTimeout,
    GuardedProcess,
)
from hinf_controller.margins import bracket_note
from scenario_runner import report_cache

__all__ = [
    "REPORT_SAMPLES",
    "REPORT_TIMEOUT",
    "RobustnessJob",
    "analysis_key",
    "report_robustness",
    "robustness_for_report",
    "robustness_markdown",
    "robustness_summary_line",
    "with_robustness",
]

#: Monte Carlo points of a report's analysis (the ``robust_analysis`` command's default is 300).
REPORT_SAMPLES = 100
#: Seed of those points.
REPORT_SEED = 0
#: Unit-circle points of the mu sweep (the analysis's default).
REPORT_MU_GRID = 40
#: Whether the mu sweep optimizes the complex bound at every point: the report reads the real
#: peak only, the same without (case IV's analysis: 1.7 s of CPU against 2.1 s).
REPORT_COMPLEX_CURVE = False
#: What the settings line says of a sweep without the complex curve.
_SPARED = " (the complex bound optimized only where a point could raise the real peak)"
#: Seconds the child may take (design and analysis) before it is stopped.
REPORT_TIMEOUT = 240.0


def analysis_key(controller: dict[str, Any], discrete) -> str:
    """The cache key of a report's analysis: the configuration, the settings, the discrete
    controller's matrices and sample time (:func:`scenario_runner.report_cache.content_key`)."""
    settings = {
        "samples": REPORT_SAMPLES,
        "seed": REPORT_SEED,
        "mu_grid": REPORT_MU_GRID,
        "complex_curve": REPORT_COMPLEX_CURVE,
    }
    content = {"controller": controller, "settings": settings, "dt": float(discrete.dt)}
    matrices = (discrete.A, discrete.B, discrete.C, discrete.D)
    return report_cache.content_key("report_robustness", content, matrices)


def report_robustness(controller: dict[str, Any], cache: str | None = None) -> dict:
    """Design the controller of a configuration and analyse it (runs in the child process).

    Parameters
    ----------
    controller : dict
        ``ControllerConfig.as_dict()``.
    cache : str, optional
        The reports' cache folder (:func:`scenario_runner.report_cache.cache_dir`); None: no
        cache.

    Returns
    -------
    dict
        The figures a report shows (see :func:`_compact`), JSON-safe; read from the cache,
        it has ``cached`` (the key and the folder) and the seconds the analysis had taken.
    """
    from hinf_controller.config import ControllerConfig
    from hinf_controller.design import design_controller
    from hinf_controller.robust_stability import analyze_robustness
    from hinf_controller.weights import WeightError

    config = ControllerConfig.from_mapping(controller)
    started = time.perf_counter()
    design = design_controller(config)
    design_seconds = time.perf_counter() - started
    key = analysis_key(controller, design.discrete)
    stored = _cached(cache, key, design_seconds)
    if stored is not None:
        return stored
    weighted = True
    try:
        config.weights()
    except WeightError:  # a PI or ICOV law's unused weights need not parse on its plant
        weighted = False
        flat = {"sensitivity_weight": "1", "control_weight": "1", "disturbance_weight": "1"}
        config = config.replace(**flat)  # only the weighted norms read them
    result = analyze_robustness(
        config,
        design.discrete,
        n_samples=REPORT_SAMPLES,
        seed=REPORT_SEED,
        mu_grid=REPORT_MU_GRID,
        complex_curve=REPORT_COMPLEX_CURVE,
    )
    compact = _compact(result)
    if not weighted:
        compact["performance"] = None
    compact["design_gamma"] = design.summary().get("gamma")
    compact["seconds"] = {"design": design_seconds, "analysis": result["seconds"]["total"]}
    report_cache.write(cache, key, compact)
    return compact


def cached_robustness(controller: dict[str, Any], cache: str | None) -> dict | None:
    """What :func:`report_robustness` would read from the `cache` folder for this
    configuration, or None (no folder, no entry, or no design of it in the design cache).

    The analysis's key holds the discrete controller's matrices: they are taken from the
    design cache's record of the configuration (the same arrays as the design's), so that
    this loads no python-control (it runs in the scenario node's process).
    """
    from hinf_controller import design_cache
    from hinf_controller.config import ControllerConfig

    if cache is None:
        return None
    record = design_cache.lookup(ControllerConfig.from_mapping(controller), cache)[0]
    if record is None:
        return None
    d = record.discrete
    discrete = SimpleNamespace(A=d["A"], B=d["B"], C=d["C"], D=d["D"], dt=d["sample_time"])
    return _cached(cache, analysis_key(controller, discrete), 0.0)


def _cached(cache: str | None, key: str, design_seconds: float) -> dict | None:
    stored = report_cache.read(cache, key)
    if stored is None:
        return None
    seconds = {**stored["seconds"], "design": design_seconds}
    return {**stored, "seconds": seconds, "cached": {"key": key, "folder": str(cache)}}


def _compact(result: dict) -> dict:
    from hinf_controller.margins import set_verdict

    mc = result["monte_carlo"]
    mu = result["mu"] or {}
    perf = result["performance"]
    return {
        "margin_lower": result["margin_lower"],
        "lower_bound_method": result.get("lower_bound_method"),
        "margin_upper": result["margin_upper"],
        "margin_upper_searched_to": result["margin_upper_searched_to"],
        "verdict": set_verdict(result["margin_lower"], result["margin_upper"]),
        "worst_case": result["worst_case"],
        "worst_frequency": result["worst_frequency"],
        "disk_margins": result["disk_margins"],
        "monte_carlo": {
            k: mc[k]
            for k in ("n_samples", "seed", "unstable_fraction", "max_spectral_radius", "max_at")
        },
        "mu": {k: mu.get(k) for k in ("bound", "peak", "peak_frequency", "at_infinity")},
        "performance": {
            channel: {k: perf[channel].get(k) for k in ("nominal", "worst", "worst_frequency")}
            for channel in ("tracking", "disturbance")
        },
        "operating_set": result["operating_set"],
        "model_difference": result["lft_model"]["max_relative_difference_to_zoh"],
        "settings": {
            "monte_carlo_samples": REPORT_SAMPLES,
            "seed": REPORT_SEED,
            "mu_grid": REPORT_MU_GRID,
            "complex_curve": REPORT_COMPLEX_CURVE,
            "performance_samples": 24,  # analyze_robustness's default
        },
    }


class RobustnessJob:
    """The report's robustness analysis, started now in a child process, collected later.

    The child runs at nice `niceness` (the run beside it keeps its CPU) until
    :meth:`release` (the run is over: the child may take every CPU this process may use).

    Parameters
    ----------
    experiment : scenario_runner.experiment.Experiment
    timeout : float
        Seconds the child may take.
    niceness : int
        The child's nice value until :meth:`release` (0: as this process).
    cpus : set of int, optional
        The child's CPUs until :meth:`confine` or :meth:`release` (default: this process's).
    cached : dict, optional
        The analysis read from the cache already (:func:`cached_robustness`): no child.
    """

    def __init__(
        self,
        experiment,
        timeout: float = REPORT_TIMEOUT,
        niceness: int = 0,
        cpus: set[int] | None = None,
        cached: dict | None = None,
    ):
        self._controller = experiment.controller.as_dict()
        folder = report_cache.cache_dir()
        self._cache = None if folder is None else str(folder)
        self._timeout = timeout
        self._result: dict | None = cached
        self._started = time.monotonic()
        self._guarded = GuardedProcess(niceness=niceness, cpus=cpus)
        self._thread = threading.Thread(target=self._work, name="robustness", daemon=True)
        if cached is None:
            self._thread.start()

    def _work(self) -> None:
        try:
            with self._guarded:
                result = self._guarded.call(
                    report_robustness, (self._controller, self._cache), timeout=self._timeout
                )
        except (ComputationFailed, ComputationTimeout) as exc:
            result = {"error": f"{type(exc).__name__}: {exc}"}
        except Exception as exc:  # noqa: BLE001 - the report must be written anyway
            result = {"error": f"{type(exc).__name__}: {exc}"}
        result["elapsed_since_start"] = time.monotonic() - self._started
        self._result = result

    def confine(self, cpus: set[int]) -> None:
        """The run starts: the child runs on `cpus` only (the run's own CPU stays free)."""
        self._guarded.set_cpus(cpus)

    def release(self, cpus: set[int] | None = None) -> None:
        """The run is over: the child runs at this process's nice value (on `cpus` if
        given)."""
        self._guarded.release(cpus)

    def result(self, wait: float | None = None) -> dict:
        """Wait for the analysis (at most `wait` s; None: its timeout and a few seconds) and
        return it, or an ``error`` saying it was not waited for."""
        waited = time.monotonic()
        if self._thread.ident is not None:  # started (none when read from the cache)
            self._thread.join(self._timeout + 10.0 if wait is None else wait)
        if self._result is None:
            limit = self._timeout if wait is None else wait
            return {"error": f"not finished within the {limit:g} s the report waited"}
        return {**self._result, "waited": time.monotonic() - waited}


def robustness_for_report(experiment, job: RobustnessJob | dict | None, gamma=None) -> dict:
    """The robustness entry of a report: the job's result (started now if there is none),
    with a note when its design's gamma differs from the run's."""
    if experiment is None:
        return {"error": "no experiment: nothing to analyse"}
    if job is None:
        job = RobustnessJob(experiment)
    result = job.result() if isinstance(job, RobustnessJob) else dict(job)
    remade = result.get("design_gamma")
    if gamma is not None and remade is not None and not math.isclose(gamma, remade, rel_tol=1e-9):
        result["note"] = (
            f"the analysed design has gamma {remade:.6g}, the controller node's {gamma:.6g}"
        )
    return result


def _n(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if math.isfinite(value) else str(value)
    return str(value)


def robustness_summary_line(robustness: dict) -> str:
    """One line for summary.md."""
    if "error" in robustness:
        return f"- robustness over the operating set: not analysed ({robustness['error']})"
    return (
        f"- robustly stable over the operating set: **{robustness['verdict']}** (margin "
        f"[{_n(robustness['margin_lower'], 3)}, {_n(robustness['margin_upper'], 3)}], "
        f"{100 * robustness['monte_carlo']['unstable_fraction']:.1f} % of "
        f"{robustness['monte_carlo']['n_samples']} Monte Carlo points unstable"
        + ("; read from the cache" if robustness.get("cached") else "")
        + ")"
    )


def robustness_markdown(robustness: dict) -> str:
    """The report.md section "Robustness over the operating set"."""
    lines = ["## Robustness over the operating set", ""]
    if "error" in robustness:
        return "\n".join(lines + [f"Not analysed: {robustness['error']}", ""]) + "\n"
    worst, disk, mc = (
        robustness["worst_case"],
        robustness["disk_margins"],
        robustness["monte_carlo"],
    )
    upper = robustness["margin_upper"]
    lines += [
        f"Robustly stable over the set: **{robustness['verdict']}** (yes: margin lower bound "
        ">= 1; no: a destabilizing point inside the set; undecided: the bracket straddles 1).",
        "",
        "| | value |",
        "|---|---|",
        f"| margin lower bound (1 / real-mu upper bound) | {_n(robustness['margin_lower'])} |",
        "| margin upper bound (destabilizing point found) | "
        + (
            _n(upper)
            if upper is not None
            else f"none found up to {_n(robustness['margin_upper_searched_to'])}"
        )
        + " |",
        f"| worst case: spectral radius | {_n(worst['spectral_radius'], 6)} "
        f"(at scale {_n(worst['scale'])}, delay {worst['delay_samples']}) |",
        "| worst case: values | "
        + ", ".join(f"{k} {_n(v, 3)}" for k, v in worst["values"].items())
        + " |",
        f"| worst frequency | {_n(robustness['worst_frequency'])} rad/s |",
        f"| Monte Carlo over the set | {100 * mc['unstable_fraction']:.1f} % unstable, largest "
        f"spectral radius {_n(mc['max_spectral_radius'], 6)} |",
    ]
    if "error" in disk:
        lines.append(f"| disk margin at the modulator input | not computed: {disk['error']} |")
    else:
        lines.append(
            f"| disk margin at the modulator input (delta = 0) | {_n(disk['disk_margin'])} "
            f"(gain {_n(disk['gain_margin_db'], 3)} dB, phase {_n(disk['phase_margin_deg'], 3)}"
            f" deg) at {_n(disk['frequency'])} rad/s |"
        )
    for channel, label in (("tracking", "Ws S"), ("disturbance", "Ws T_ed Wd")):
        if robustness["performance"] is None:
            lines.append(f"| worst-case {label} | not applicable: the law's weights do not apply |")
            continue
        entry = robustness["performance"][channel]
        lines.append(
            f"| worst-case {label} (nominal) | {_n(entry['worst'])} ({_n(entry['nominal'])}) |"
        )
    settings = robustness["settings"]
    seconds = robustness.get("seconds", {})
    lines += [
        "",
        f"Settings: the controller's operating set {robustness['operating_set']}; "
        f"{settings['monte_carlo_samples']} Monte Carlo points (seed {settings['seed']}), "
        f"{settings['mu_grid']} unit-circle points of the mu sweep"
        f"{'' if settings.get('complex_curve', True) else _SPARED}, "
        f"{settings['performance_samples']} points for the weighted norms. Design "
        f"{_n(seconds.get('design'), 3)} s, analysis {_n(seconds.get('analysis'), 3)} s in a "
        f"child process; the report waited {_n(robustness.get('waited'), 3)} s for it.",
    ]
    cached = robustness.get("cached")
    if cached:
        lines.append(
            f"The analysis was read from the cache ({cached['folder']}, key "
            f"{cached['key'][:16]}...): an earlier run computed it, in the time above, for the "
            f"same configuration, controller matrices, settings and source; "
            f"`{report_cache.CACHE_ENV}=none` computes it again."
        )
    crossed = bracket_note(robustness["margin_lower"], upper, robustness.get("model_difference"))
    if crossed:
        lines.append(f"Note: {crossed}.")
    if robustness.get("note"):
        lines.append(f"Note: {robustness['note']}.")
    return "\n".join(lines) + "\n\n"


def with_robustness(page: str, robustness: dict | None, summary: bool = False) -> str:
    """A report page with the robustness figures: report.md gets the section before its
    "Harmonic distortion" (or "Notes", or at the end), summary.md a line after its list."""
    if robustness is None:
        return page
    if summary:
        return page.rstrip("\n") + "\n" + robustness_summary_line(robustness) + "\n"
    section = robustness_markdown(robustness)
    for heading in ("## Harmonic distortion", "## Notes", "## Figures"):
        if f"\n{heading}\n" in page:
            return page.replace(f"\n{heading}\n", f"\n{section}{heading}\n", 1)
    return page.rstrip("\n") + "\n\n" + section
