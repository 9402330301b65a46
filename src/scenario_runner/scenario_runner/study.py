"""The bandwidth study: how the inner/outer bandwidths of the H-infinity controller follow the
weights and gamma, how small their ratio can be, and what makes the ICOV structure appear.

The paper (sections "Relationship between bandwidths" and "Observations from the Table II")
leaves three questions open: how the bandwidths of the synthesized controller relate to the
weighting functions, how they relate to gamma, and what in the synthesis forces the inner
current / outer voltage (ICOV) structure. It also promises a numerical method: the smallest
ratio ``omega_i / omega_v`` whose controller still works. This module answers them by
measurement:

- **Sweeps** of the grid-forming weights (the pole of ``Wd``, the gain and the corner of ``Wu``,
  the gain of ``Ws``, which sets its crossover), each point synthesized with a verified gamma
  and read as an ICOV loop (:mod:`hinf_controller.icov`), checked for continuous stability and
  for discrete stability at the control rate with the computation delay, and run through the
  paper's Table I experiment (:func:`scenario_runner.closed_loop.simulate`). A point that fails
  is recorded with its reason; the sweep goes on.
- **Bisection** along a weight parameter for the boundary of the designs that work as
  implemented: discrete loop with the delay stable, tracking within two grid cycles after every
  step, load-current disturbance within the spec (:class:`Spec`).
- **The classical ICOV loop** (:func:`hinf_controller.classical.classical_icov`) designed
  directly at ratios 1.5 to 20, on the same plant, rate and delay.
- **Direct discrete-time synthesis** (:mod:`hinf_controller.discrete_synthesis`, SB10DD) on a
  discrete generalized plant that contains the zero-order hold, the discretized weights and the
  computation delay, compared with the continuous design discretized afterwards.
- The paper's formulation (``u := v_inv - v``) beside the physical one (``u = v_inv``).

Points run on dask.distributed (:class:`StudyRunner` on :class:`scenario_runner.sweep.Sweep`:
a local cluster of one worker per core, or a running cluster by its scheduler's address; each
point killable on a time limit), seeded with the gamma of their neighbour along the sweep, and
cached on disk (:mod:`scenario_runner.study_cache`). The command ``bandwidth_study`` writes the data
(CSV/JSON), figures and ``study.md`` with the answers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import control as ct
import numpy as np

from hinf_controller.classical import classical_icov
from hinf_controller.config import ControllerConfig
from hinf_controller.design import design_controller, implement_controller
from hinf_controller.generalized_plant import GeneralizedPlant, build_generalized_plant
from hinf_controller.icov import bandwidth, default_frequencies, loop_margins
from hinf_controller.norms import (
    frequency_response_lu,
)
from hinf_controller.synthesis import (
    SynthesisOptions,
    synthesize,
)
from scenario_runner.progress import SweepProgress
from scenario_runner.study_cache import PointCache, json_safe, point_key
from scenario_runner.study_data import write_data
from scenario_runner.study_figures import write_figures
from scenario_runner.study_markdown import study_markdown
from scenario_runner.study_verdicts import (
    Spec,
    _number,
    acceptable,
    works,
)
from scenario_runner.study_verdicts import stable_as_implemented as stable_as_implemented
from scenario_runner.sweep import Sweep

DEFAULT_EXPERIMENT = "grid_forming_case_iv"
METHODS = ("continuous", "discrete", "classical")
#: Consecutive points of a sweep line that form one task; seeds pass along a chunk, so the
#: results do not depend on how many workers there are.
CHUNK_SIZE = 6

# ---------------------------------------------------------------------------------------------
# Weights as parameters
# ---------------------------------------------------------------------------------------------

WS_SHAPE = (
    "(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
)


@dataclass(frozen=True)
class WeightParameters:
    """The grid-forming weights of Table II case IV as numbers a sweep can move.

    ``Ws = ws_gain / (s/ws_corner + 1) * R(w_r) * LC factor`` (its crossover moves with
    ``ws_gain * ws_corner``), ``Wu = wu_gain (s/wu_corner + 1) / (s/wu_pole + 1)``,
    ``Wd = 1 / (s/wd_pole + 1)``. ``ws_lc_factor=False`` drops the LC factor of ``Ws``.

    Examples
    --------
    >>> WeightParameters(wd_pole=10.0).texts()["disturbance_weight"]
    '1/(s/10.0+1)'
    """

    ws_gain: float = 50.0
    ws_corner: float = 1e3
    ws_lc_factor: bool = True
    wu_gain: float = 0.01
    wu_corner: float = 100.0
    wu_pole: float = 1e6
    wd_pole: float = 3147.0

    def texts(self) -> dict[str, str]:
        """The weights as :class:`ControllerConfig` fields."""
        shape = WS_SHAPE if self.ws_lc_factor else WS_SHAPE.split(")*(s^2+2*w_lc")[0] + ")"
        return {
            "sensitivity_weight": f"{self.ws_gain!r}/(s/{self.ws_corner!r}+1)*{shape}",
            "control_weight": (f"{self.wu_gain!r}*(s/{self.wu_corner!r}+1)/(s/{self.wu_pole!r}+1)"),
            "disturbance_weight": f"1/(s/{self.wd_pole!r}+1)",
        }


#: The sweep parameters: name -> (WeightParameters field, label for figures).
PARAMETERS = {
    "wd_pole": ("wd_pole", "pole of Wd (rad/s)"),
    "wu_gain": ("wu_gain", "gain of Wu"),
    "wu_corner": ("wu_corner", "corner of Wu (rad/s)"),
    "ws_gain": ("ws_gain", "gain of Ws (crossover ~ gain x 1e3 rad/s)"),
}


def make_point(
    parameter: str,
    value: float,
    method: str = "continuous",
    *,
    line: str = "",
    formulation: str = "physical",
    weights: WeightParameters | None = None,
    simulate_run: bool = True,
    experiment: str = DEFAULT_EXPERIMENT,
    config_changes: dict | None = None,
    options: dict | None = None,
) -> dict:
    """One study point: a full controller configuration and how to design and check it.

    Parameters
    ----------
    parameter : str
        A key of :data:`PARAMETERS` (a weight parameter), or for ``method="classical"``
        ``"icov_ratio_at_omega_v"`` / ``"icov_ratio_at_omega_i"`` (``value`` is the ratio).
    value : float
    method : str
        ``continuous`` (verified continuous synthesis, discretized afterwards), ``discrete``
        (:mod:`hinf_controller.discrete_synthesis`) or ``classical`` (the ICOV law).
    line : str
        Name of the sweep line it belongs to (not part of the cache key).
    formulation, weights, config_changes
        The configuration around the swept value.
    simulate_run : bool
        Also run the Table I experiment.
    options : dict, optional
        Method options that are not configuration fields (classical: ``resonant_bandwidth``,
        the width ``w_c`` of the outer PR term, rad/s).

    Returns
    -------
    dict
        JSON-safe; ``config`` is the full :meth:`ControllerConfig.as_dict`.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    value = float(value)
    changes = dict(config_changes or {})
    if method == "classical":
        base = ControllerConfig(law="icov")
        if parameter == "icov_ratio_at_omega_v":
            changes.setdefault("icov_omega_i", value * base.icov_omega_v)
        elif parameter == "icov_ratio_at_omega_i":
            changes.setdefault("icov_omega_v", base.icov_omega_i / value)
        else:
            raise ValueError(f"unknown classical parameter {parameter!r}")
        config = base.replace(formulation=formulation, **changes)
    else:
        if parameter not in PARAMETERS:
            raise ValueError(f"unknown parameter {parameter!r}; known: {', '.join(PARAMETERS)}")
        weights = replace(weights or WeightParameters(), **{PARAMETERS[parameter][0]: value})
        config = ControllerConfig(formulation=formulation).replace(**{**weights.texts(), **changes})
    point = {
        "line": line,
        "parameter": parameter,
        "value": value,
        "method": method,
        "config": config.as_dict(),
        "simulate": bool(simulate_run),
        "experiment": experiment,
    }
    if method != "classical":
        point["weights"] = asdict(weights)
    if options:
        point["options"] = dict(options)
    return point


def cache_identity(point: dict) -> dict:
    """What a point's result depends on (its cache key is the hash of this)."""
    identity = {k: point[k] for k in ("method", "config", "simulate", "experiment")}
    if point.get("options"):
        identity["options"] = point["options"]
    return identity


# ---------------------------------------------------------------------------------------------
# Reading controllers as ICOV loops
# ---------------------------------------------------------------------------------------------


def icov_reading(controller: ct.StateSpace, parameters, frequencies=None, prefix: str = "") -> dict:
    """ICOV figures of a three-input controller, continuous or discrete.

    The paper's reading (``l_i = K2 / (s L_i + R_i)``, ``l_v = K1 / K2 / (s C)``) as in
    :func:`hinf_controller.icov.analyze_icov`, evaluated at ``z = exp(j w Ts)`` for a discrete
    controller (up to the Nyquist frequency), plus the inner loop read from the ``i_inv``
    channel instead (``Ki := -K3``, what the controller actually feeds back of the inductor
    current, and ``Kv := K1 / -K3``), and ``max |K3| / |K2|`` (0 when the controller ignores
    ``i_inv``). Both readings agree when ``K2 = -K3``.
    """
    if frequencies is None:
        if controller.isdtime(strict=True):
            nyquist = math.pi / float(controller.dt)
            frequencies = np.logspace(-1, math.log10(0.999 * nyquist), 1200)
        else:
            frequencies = default_frequencies()
    w = np.asarray(frequencies, dtype=float)
    response = frequency_response_lu(controller, w)
    k1, k2, k3 = response[:, 0, 0], response[:, 0, 1], response[:, 0, 2]
    s = 1j * w
    inductor = s * parameters.inverter_inductance + parameters.inverter_resistance
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = k2 / inductor
        inner_k3 = -k3 / inductor
        outer = (k1 / k2) / (s * parameters.capacitance)
        outer_k3 = (k1 / -k3) / (s * parameters.capacitance)
        mismatch = np.abs(k2 + k3) / np.maximum(np.abs(k2), np.abs(k3))
        k3_over_k2 = np.abs(k3) / np.abs(k2)
    with np.errstate(divide="ignore", invalid="ignore"):  # K3 = 0 makes the -K3 reading inf
        omega_i = bandwidth(inner, w)
        omega_v = bandwidth(outer, w)
        omega_i_k3 = bandwidth(inner_k3, w)
        omega_v_k3 = bandwidth(outer_k3, w)
    band = w <= (omega_i if math.isfinite(omega_i) else w[-1])
    finite = mismatch[band][np.isfinite(mismatch[band])]
    inner_m, outer_m = loop_margins(inner, w), loop_margins(outer, w)
    ratio_finite = k3_over_k2[np.isfinite(k3_over_k2)]
    return {
        f"{prefix}omega_i": omega_i,
        f"{prefix}omega_v": omega_v,
        f"{prefix}bandwidth_ratio": omega_i / omega_v if omega_v > 0 else math.nan,
        f"{prefix}omega_i_k3": omega_i_k3,
        f"{prefix}omega_v_k3": omega_v_k3,
        f"{prefix}ratio_k3": omega_i_k3 / omega_v_k3 if omega_v_k3 > 0 else math.nan,
        f"{prefix}k2_k3_mismatch_below_omega_i": float(finite.max()) if finite.size else math.nan,
        f"{prefix}k3_over_k2_max": float(ratio_finite.max()) if ratio_finite.size else math.nan,
        f"{prefix}inner_crossover": inner_m.crossover,
        f"{prefix}inner_phase_margin_deg": inner_m.phase_margin,
        f"{prefix}inner_gain_margin_db": inner_m.gain_margin_db,
        f"{prefix}outer_crossover": outer_m.crossover,
        f"{prefix}outer_phase_margin_deg": outer_m.phase_margin,
        f"{prefix}outer_gain_margin_db": outer_m.gain_margin_db,
    }


# ---------------------------------------------------------------------------------------------
# Evaluating one point
# ---------------------------------------------------------------------------------------------


def _seeded_synthesis(gp: GeneralizedPlant, config: ControllerConfig, seed: float | None):
    """Verified synthesis with the gamma bracket started at a neighbour's gamma (cold without)."""
    options = SynthesisOptions(backoff=config.gamma_backoff, sb10ad_estimate=True)
    if seed is not None and math.isfinite(seed) and seed > 0:
        options = replace(options, initial_gamma=seed, bracket_factor=1.05)
    return synthesize(gp, options), options.initial_gamma


def _implement(config: ControllerConfig, controller: ct.StateSpace, synthesis=None):
    """The design chain after the continuous controller: ICOV reading, continuous loop poles,
    discretization at the control rate, discrete stability with the computation delay."""
    parameters = config.parameters
    design = implement_controller(config, controller, synthesis)
    icov = design.icov
    report = design.discretization
    fields = design.summary()
    fields.pop("discretization")
    fields["n_fast_modes_removed"] = report.n_fast_modes_removed
    extra = icov_reading(controller, parameters, icov.frequencies)
    for name in ("omega_i_k3", "omega_v_k3", "ratio_k3", "k3_over_k2_max"):
        fields[name] = extra[name]
    for name in ("crossover",):
        fields[f"inner_{name}"] = icov.inner_margins.crossover
        fields[f"outer_{name}"] = icov.outer_margins.crossover
    fields.update(icov_reading(design.discrete, parameters, prefix="impl_"))
    return fields, design


def _continuous_point(config: ControllerConfig, seed: float | None):
    gp = build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)
    result, start = _seeded_synthesis(gp, config, seed)
    fields, design = _implement(config, result.controller, result)
    fields["gamma_search_start"] = start
    return fields, design


def _discrete_point(config: ControllerConfig, seed: float | None):
    design = design_controller(config.replace(synthesis_domain="discrete"), seed)
    fields = {
        "law": "hinf",
        "formulation": config.formulation,
        **design.synthesis.summary(),
        "continuous_stable": None,
        "discrete_stable": design.discrete_stable,
        "discrete_spectral_radius": design.discrete_spectral_radius,
        "computation_delay_samples": config.computation_delay_samples,
    }
    reading = icov_reading(design.discrete, config.parameters)
    fields.update(reading)
    fields.update({f"impl_{k}": v for k, v in reading.items()})
    return fields, design


def _classical_point(config: ControllerConfig, options: dict):
    parameters = config.parameters
    controller = classical_icov(
        parameters.inverter_inductance,
        parameters.capacitance,
        config.icov_omega_i,
        config.icov_omega_v,
        parameters.omega_r,
        control_input=config.plant_model().control_inputs[0],
        resonant_bandwidth=float(options.get("resonant_bandwidth", 10.0)),
    )
    fields, design = _implement(config, controller)
    fields["icov_omega_i_target"] = config.icov_omega_i
    fields["icov_omega_v_target"] = config.icov_omega_v
    fields["resonant_bandwidth"] = float(options.get("resonant_bandwidth", 10.0))
    return fields, design


def _simulation_fields(point: dict, config: ControllerConfig, design) -> dict:
    return _run_experiment(point, config, design)[2]


def _run_experiment(point: dict, config: ControllerConfig, design):
    """Run the point's experiment with a design: ``(recording, experiment, fields)``."""
    from scenario_runner.closed_loop import simulate
    from scenario_runner.experiment import load_experiment

    experiment = load_experiment(point["experiment"]).with_controller(**config.as_dict())
    recording = simulate(experiment, design)
    return recording, experiment, run_fields(experiment, recording)


def run_fields(experiment, recording) -> dict:
    """The verdict's inputs from a recorded run (in process or through the ROS nodes)."""
    from scenario_runner.metrics import experiment_metrics

    metrics = experiment_metrics(experiment, recording)
    complete = recording.trip_reason is None and bool(metrics)
    tracking = [m for m in metrics if experiment.reference in m.event]
    disturbance = [m for m in metrics if experiment.reference not in m.event]

    def worst(items, name):
        values = [getattr(m, name) for m in items]
        if not values or not complete:
            return math.nan
        return max(v if math.isfinite(v) else math.inf for v in values)

    peak = math.nan
    if disturbance and complete:
        reference_peak = math.sqrt(2) * max(abs(m.reference_level) for m in disturbance)
        peak = max(m.peak_error for m in disturbance) / max(reference_peak, 1e-9)
    return {
        "simulated": True,
        "trip_reason": recording.trip_reason,
        "simulated_until": float(recording.time[-1]) if len(recording.time) else 0.0,
        "tracking_settling_cycles": worst(tracking, "settling_cycles"),
        "disturbance_settling_cycles": worst(disturbance, "settling_cycles"),
        "disturbance_peak_relative": peak,
        "steady_state_error_max": worst(metrics, "steady_state_error"),
        "segments": [m.as_dict() for m in metrics],
    }


def evaluate_point(point: dict, seed: float | None = None) -> dict:
    """Design, check and (optionally) run one point; never raises.

    Parameters
    ----------
    point : dict
        From :func:`make_point`.
    seed : float, optional
        A neighbour's gamma: the gamma search (continuous and discrete) brackets from it.

    Returns
    -------
    dict
        JSON-safe record: ``status`` (``ok`` or ``failed``) and ``reason``, the synthesis and
        ICOV figures, stability, margins, and the run's metrics when simulated.
    """
    start = time.perf_counter()
    record: dict = {"status": "failed", "reason": "", "seed_gamma": seed, "simulated": False}
    try:
        config = ControllerConfig.from_mapping(point["config"])
        method = point["method"]
        if method == "continuous":
            fields, design = _continuous_point(config, seed)
        elif method == "discrete":
            fields, design = _discrete_point(config, seed)
        elif method == "classical":
            fields, design = _classical_point(config, point.get("options") or {})
        else:
            raise ValueError(f"unknown method {method!r}")
        record.update(fields)
        record["status"] = "ok"
        if point.get("simulate"):
            if record.get("discrete_stable"):
                record.update(_simulation_fields(point, config, design))
            else:
                record["reason"] = "not simulated: the discrete loop with the delay is unstable"
    except Exception as exc:  # noqa: BLE001 - a failed point is a result, recorded with why
        record["status"] = "failed"
        record["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())[:400]}"
    record["elapsed_s"] = time.perf_counter() - start
    return json_safe(record)


# ---------------------------------------------------------------------------------------------
# Running many points: the sweep engine, seeds along a line, the cache, progress
# ---------------------------------------------------------------------------------------------


def _unfinished_record(point: dict, seed: float | None, reason: str) -> dict:
    """The record of a point whose evaluation hung past its time limit or died."""
    return json_safe({"status": "failed", "reason": reason, "seed_gamma": seed, "simulated": False})


class StudyRunner:
    """Evaluates study points on a :class:`scenario_runner.sweep.Sweep`, cached, seeded.

    Parameters
    ----------
    cache : PointCache, optional
    workers : int, optional
        Worker processes of the local dask cluster (default: one per core). 0 evaluates in
        this process (no time limit; what the tests use to count synthesis calls).
    timeout : float
        Seconds a point may take before its process is killed and the point recorded as
        failed (such a failure is not cached: a rerun tries the point again).
    progress : SweepProgress, optional
    scheduler : str, optional
        Address of a running dask scheduler to use instead of a local cluster.

    Notes
    -----
    A sweep line is cut into chunks of :data:`CHUNK_SIZE` consecutive points; a chunk is one
    chain of the sweep, and within it each point is seeded with its predecessor's gamma. The
    cut does not depend on the number of workers, so serial and parallel runs give identical
    records. Use as a context manager (a local cluster stops at exit).
    """

    def __init__(
        self,
        cache: PointCache | None = None,
        workers: int | None = None,
        timeout: float = 120.0,
        progress: SweepProgress | None = None,
        scheduler: str | None = None,
    ):
        self.sweep = Sweep(
            workers,
            scheduler,
            timeout,
            cache,
            progress or SweepProgress(enabled=False),
            # What a point's Table I run imports: loaded once in each worker's guarded child.
            preload=("scenario_runner.closed_loop", "scenario_runner.metrics"),
        )

    @property
    def cache(self) -> PointCache:
        return self.sweep.cache

    @property
    def computed(self) -> int:
        """Points evaluated (not from the cache) so far."""
        return self.sweep.computed

    @property
    def workers(self) -> int:
        """Points evaluated at once (0: in this process)."""
        return self.sweep.workers

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.sweep.close()

    @staticmethod
    def _records(points: Sequence[dict], records: Sequence[dict]) -> list[dict]:
        out = []
        for point, record in zip(points, records, strict=True):
            fields = dict(record)
            cached = fields.pop("cached")
            key = point_key(cache_identity(point))
            out.append({**point, **fields, "key": key, "cached": cached})
        return out

    def run_lines(self, lines: dict[str, list[dict]], label: str = "") -> dict[str, list[dict]]:
        """Evaluate sweep lines (each ordered along its parameter); records in the same order."""
        chains, owners = [], []
        for name, points in lines.items():
            for begin in range(0, len(points), CHUNK_SIZE):
                chains.append(points[begin : begin + CHUNK_SIZE])
                owners.append(name)
        records = self.sweep.map_chains(
            evaluate_point,
            chains,
            _seed_of,
            key=cache_identity,
            failure=_unfinished_record,
            label=label,
        )
        results: dict[str, list[dict]] = {name: [] for name in lines}
        for name, chain, chain_records in zip(owners, chains, records, strict=True):
            results[name].extend(self._records(chain, chain_records))
        return results

    def evaluate_many(self, items: Sequence[tuple[dict, float | None]], label: str = "") -> list:
        """Evaluate independent points (each with its own seed) concurrently."""
        points = [point for point, _ in items]
        records = self.sweep.map(
            evaluate_point,
            points,
            [seed for _, seed in items],
            key=cache_identity,
            failure=_unfinished_record,
            label=label,
        )
        return self._records(points, records)


def _seed_of(record: dict, fallback: float | None) -> float | None:
    if record.get("status") != "ok":
        return fallback
    for name in ("gamma_sb10ad", "gamma"):
        value = record.get(name)
        if isinstance(value, int | float) and math.isfinite(value) and value > 0:
            return float(value)
    return fallback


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


def point_like(template: dict, value: float, line: str | None = None) -> dict:
    """A point like ``template`` with its swept parameter set to ``value``."""
    config = template["config"]
    common = {
        "line": template["line"] if line is None else line,
        "formulation": config["formulation"],
        "simulate_run": template["simulate"],
        "experiment": template["experiment"],
        "options": template.get("options"),
    }
    parameter = template["parameter"]
    if template["method"] == "classical":
        if parameter == "icov_ratio_at_omega_v":
            omega_v = config["icov_omega_v"]
            changes = {"icov_omega_v": omega_v, "icov_omega_i": value * omega_v}
        else:
            omega_i = config["icov_omega_i"]
            changes = {"icov_omega_i": omega_i, "icov_omega_v": omega_i / value}
        return make_point(parameter, value, "classical", config_changes=changes, **common)
    return make_point(
        parameter, value, template["method"], weights=template_weights(template), **common
    )


def template_weights(point: dict) -> WeightParameters:
    """The :class:`WeightParameters` a weight-sweep point was made from."""
    return WeightParameters(**point["weights"])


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


def smallest_ratio(records: Sequence[dict], spec: Spec, key: str = "bandwidth_ratio"):
    """The acceptable record with the smallest ratio, or None."""
    candidates = [r for r in records if acceptable(r, spec) and math.isfinite(_number(r, key))]
    return min(candidates, key=lambda r: _number(r, key)) if candidates else None


# ---------------------------------------------------------------------------------------------
# The whole study
# ---------------------------------------------------------------------------------------------


@dataclass
class StudyResult:
    """Everything the study measured (what ``study.md`` and the figures are made from)."""

    lines: dict[str, list[dict]]
    boundaries: list[dict]
    structure: list[dict]
    chosen: dict
    validation: list[dict]
    spec: Spec
    plan: StudyPlan
    timings: dict


def run_study(
    runner: StudyRunner,
    plan: StudyPlan = StudyPlan(),
    spec: Spec = Spec(),  # noqa: B008 - a frozen dataclass
    validate: bool = True,
    ros_directory: Path | None = None,
) -> StudyResult:
    """Run the sweeps, refine the boundaries, pick the smallest working ratio, validate it."""
    start = time.perf_counter()
    timings = {}
    lines = {}
    lines.update(runner.run_lines(weight_lines(plan, "continuous"), "continuous sweeps"))
    timings["continuous_sweeps_s"] = time.perf_counter() - start
    if plan.paper_formulation:
        mark = time.perf_counter()
        paper = weight_lines(replace(plan, parameters=("wd_pole",)), "continuous", "paper", False)
        lines.update(runner.run_lines(paper, "paper formulation"))
        timings["paper_formulation_s"] = time.perf_counter() - mark
    if plan.discrete:
        mark = time.perf_counter()
        lines.update(runner.run_lines(weight_lines(plan, "discrete"), "discrete synthesis"))
        timings["discrete_sweeps_s"] = time.perf_counter() - mark
    if plan.stability_map:
        mark = time.perf_counter()
        lines.update(runner.run_lines(map_lines(plan), "stability map"))
        timings["stability_map_s"] = time.perf_counter() - mark
    if plan.classical:
        mark = time.perf_counter()
        lines.update(runner.run_lines(classical_lines(), "classical ICOV"))
        timings["classical_s"] = time.perf_counter() - mark
    mark = time.perf_counter()
    structure = runner.evaluate_many([(p, None) for p in structure_points()], "structure")
    for point, record in zip(structure_points(), structure, strict=True):
        record["label"] = point["label"]
    timings["structure_s"] = time.perf_counter() - mark

    mark = time.perf_counter()
    boundaries = []
    refinable = [
        name
        for name in lines
        if name.startswith(("continuous/physical/", "discrete/physical/", "classical/"))
    ]
    for name in refinable:
        for boundary in refine_line(runner, lines[name], spec, plan):
            boundaries.append(boundary)
    timings["bisection_s"] = time.perf_counter() - mark

    chosen = {}
    for method in ("continuous", "discrete"):
        pool = [r for n, rs in lines.items() if n.startswith(f"{method}/physical/") for r in rs]
        pool += [
            r
            for b in boundaries
            if b["method"] == method
            for r in (b["good"], b["bad"], *b["evaluations"])
        ]
        for key in ("bandwidth_ratio", "impl_bandwidth_ratio"):
            best = smallest_ratio(pool, spec, key)
            chosen[f"{method}/{key}"] = best
        chosen[f"{method}/boundaries"] = [
            {
                "line": b["line"],
                "predicate": b["predicate"],
                "good": b["good"],
                "bad": b["bad"],
            }
            for b in boundaries
            if b["method"] == method
        ]
    validation = []
    if validate:
        mark = time.perf_counter()
        validation = validate_choice(chosen, boundaries, lines, spec, ros_directory)
        timings["validation_s"] = time.perf_counter() - mark
    timings["total_s"] = time.perf_counter() - start
    timings["points_computed"] = runner.computed
    timings["cache_hits"] = runner.cache.hits
    return StudyResult(lines, boundaries, structure, chosen, validation, spec, plan, timings)


def _neighbours(chosen: dict, boundaries: list[dict], lines: dict) -> list[tuple[str, dict]]:
    """The chosen design, the point just beyond its boundary and its grid neighbour."""
    out = [("chosen", chosen)]
    for b in boundaries:
        if b["good"].get("key") == chosen.get("key"):
            out.append(("beyond the boundary", b["bad"]))
            break
    line = lines.get(chosen.get("line", "").replace(" (bisection)", ""), [])
    values = [r for r in line if r.get("status") == "ok"]
    if values:
        beyond = out[1][1]["value"] if len(out) > 1 else None
        others = [
            r
            for r in values
            if r["value"] != chosen["value"]
            and (beyond is None or (r["value"] - chosen["value"]) * (beyond - chosen["value"]) < 0)
        ]
        if others:
            nearest = min(others, key=lambda r: abs(math.log10(r["value"] / chosen["value"])))
            out.append(("grid neighbour inside", nearest))
    return out


def run_design(point: dict, seed: float | None):
    """Rebuild a point's implemented design in this process (for validation runs)."""
    config = ControllerConfig.from_mapping(point["config"])
    if point["method"] == "continuous":
        return _continuous_point(config, seed)[1]
    if point["method"] == "discrete":
        return _discrete_point(config, seed)[1]
    return _classical_point(config, point.get("options") or {})[1]


def run_through_ros(record: dict, directory: Path, timeout: float = 900.0):
    """Run a continuous or classical design's experiment through the three ROS 2 node
    processes (:func:`scenario_runner.run_experiment.main`); ``(recording, experiment, fields)``.

    The experiment file written to ``directory`` carries the point's full controller
    configuration; the controller node designs the controller from it itself.

    Raises
    ------
    RuntimeError
        When the run wrote no samples.
    """
    import yaml

    from scenario_runner import run_experiment
    from scenario_runner.closed_loop import Recording
    from scenario_runner.experiment import load_experiment, resolve_experiment_path

    if record["method"] == "discrete":
        raise ValueError("the controller node cannot synthesize in discrete time")
    directory.mkdir(parents=True, exist_ok=True)
    content = yaml.safe_load(resolve_experiment_path(record["experiment"]).read_text())
    config = dict(record["config"])
    slug = f"study_{point_key(cache_identity(record))[:12]}"
    content["name"] = slug
    content["plant"] = {
        **(content.get("plant") or {}),
        "kind": config.pop("plant"),
        "formulation": config.pop("formulation"),
        "parameters": config.pop("plant_parameters") or {},
    }
    content["controller"] = config
    path = directory / f"{slug}.yaml"
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    report = directory / slug
    code = run_experiment.main([str(path), "--report-dir", str(report), "--timeout", str(timeout)])
    samples = report / "samples.csv"
    if not samples.is_file():
        raise RuntimeError(f"run_experiment exited {code} without samples in {report}")
    experiment = load_experiment(path)
    metrics_file = report / "metrics.json"
    trip, extra = None, {}
    if metrics_file.is_file():
        report_metrics = json.loads(metrics_file.read_text())
        if report_metrics.get("status") != "finished":
            trip = (
                report_metrics.get("trip_reason")
                or report_metrics.get("failure_reason")
                or str(report_metrics.get("status"))
            )
        extra = {
            "ros_status": report_metrics.get("status"),
            "ros_gamma": (report_metrics.get("design") or {}).get("gamma"),
            "ros_wall_time": report_metrics.get("wall_time"),
        }
    recording = Recording.from_csv(samples, trip)
    return recording, experiment, {**run_fields(experiment, recording), **extra}


def validate_choice(
    chosen: dict, boundaries, lines, spec: Spec, ros_directory: Path | None = None
) -> list[dict]:
    """Run the chosen designs and their neighbours again and record what the runs show.

    With ``ros_directory`` the continuous designs run through the ROS 2 node processes
    (:func:`run_through_ros`, experiment files and reports in that folder); otherwise, and for
    the discrete-synthesis designs, in process (:func:`scenario_runner.closed_loop.simulate`).
    """
    results = []
    runs = []
    for method in ("continuous", "discrete"):
        best = chosen.get(f"{method}/bandwidth_ratio")
        if best:
            runs += [(method, role, r) for role, r in _neighbours(best, boundaries, lines)]
    for b in boundaries:
        if b["method"] == "continuous" and b["predicate"] == "works":
            runs += [("continuous", f"works boundary, {side}", b[side]) for side in ("good", "bad")]
    for method, role, record in runs:
        entry = {
            "method": method,
            "role": role,
            "line": record.get("line"),
            "value": record["value"],
        }
        entry.update(
            {
                k: record.get(k)
                for k in (
                    "bandwidth_ratio",
                    "impl_bandwidth_ratio",
                    "gamma",
                    "discrete_stable",
                    "discrete_spectral_radius",
                )
            }
        )
        try:
            ros = ros_directory is not None and record["method"] != "discrete"
            if ros:
                recording, experiment, fields = run_through_ros(record, ros_directory)
            else:
                design = run_design(record, record.get("seed_gamma"))
                config = ControllerConfig.from_mapping(record["config"])
                recording, experiment, fields = _run_experiment(record, config, design)
            entry.update(
                {
                    "runner": "ROS 2 nodes (run_experiment)" if ros else "in process (simulate)",
                    "trip_reason": fields["trip_reason"],
                    "tracking_settling_cycles": fields["tracking_settling_cycles"],
                    "disturbance_settling_cycles": fields["disturbance_settling_cycles"],
                    "disturbance_peak_relative": fields["disturbance_peak_relative"],
                    "works": works({**record, **fields}, spec),
                    **{k: v for k, v in fields.items() if k.startswith("ros_")},
                    "max_abs_error": float(
                        np.max(np.abs(recording.column("v_ref") - recording.column("v")))
                    ),
                }
            )
            entry["_recording"] = recording
            entry["_experiment"] = experiment
        except Exception as exc:  # noqa: BLE001 - recorded
            entry["error"] = f"{type(exc).__name__}: {exc}"
        results.append(entry)
    return results


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bandwidth_study --output DIR [--cache DIR] [--workers N | --scheduler
    ADDRESS] [--quick]``."""
    parser = argparse.ArgumentParser(
        prog="bandwidth_study", description=__doc__.splitlines()[0].rstrip(",")
    )
    parser.add_argument("--output", type=Path, default=Path("bandwidth_study"))
    parser.add_argument(
        "--cache", type=Path, default=None, help="point cache (default: OUTPUT/cache)"
    )
    parser.add_argument("--no-cache", action="store_true", help="compute every point again")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of the local dask cluster (default: one per core; 0: all in "
        "this process, no time limit)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running dask scheduler (tcp://host:port) whose workers evaluate the points",
    )
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds per point")
    parser.add_argument("--quick", action="store_true", help="2 points a decade, no map")
    parser.add_argument("--per-decade", type=int, default=None)
    parser.add_argument("--no-validation", action="store_true")
    parser.add_argument(
        "--ros",
        action="store_true",
        help="validation runs of the continuous designs through the ROS 2 nodes "
        "(run_experiment; reports in OUTPUT/ros_runs)",
    )
    parser.add_argument("--settle-cycles", type=float, default=Spec.settle_cycles)
    parser.add_argument("--disturbance-peak", type=float, default=Spec.disturbance_peak)
    parser.add_argument("--icov-mismatch", type=float, default=Spec.icov_mismatch)
    args = parser.parse_args(argv)
    plan = StudyPlan.quick() if args.quick else StudyPlan()
    if args.per_decade:
        plan = replace(plan, per_decade=args.per_decade)
    spec = Spec(args.settle_cycles, args.disturbance_peak, args.icov_mismatch)
    cache = PointCache(None if args.no_cache else (args.cache or args.output / "cache"))
    if args.workers is not None and args.workers < 0:
        parser.error("--workers must be 0 or more")
    progress = SweepProgress()
    with StudyRunner(cache, args.workers, args.timeout, progress, args.scheduler) as runner:
        result = run_study(
            runner,
            plan,
            spec,
            validate=not args.no_validation,
            ros_directory=(args.output / "ros_runs").resolve() if args.ros else None,
        )
    progress.close()
    args.output.mkdir(parents=True, exist_ok=True)
    write_data(result, args.output)
    write_figures(result, args.output / "figures")
    (args.output / "study.md").write_text(study_markdown(result))
    t = result.timings
    print(
        f"bandwidth_study: {t['points_computed']} points computed, {t['cache_hits']} from the "
        f"cache, {t['total_s']:.1f} s; wrote {args.output / 'study.md'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
