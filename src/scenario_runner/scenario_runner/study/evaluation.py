"""Evaluating one point: synthesis, the ICOV reading, the sampled design, its Table I run."""

from __future__ import annotations

import math
import time

import control as ct
import numpy as np

from hinf_controller.classical import classical_icov
from hinf_controller.config import ControllerConfig
from hinf_controller.design import (
    continuous_controller,
    design_controller,
    sampled_design,
    synthesis_options,
)
from hinf_controller.icov import bandwidth, default_frequencies, loop_margins
from hinf_controller.norms import (
    frequency_response_lu,
)
from hinf_controller.robust_stability import set_gridding
from inverter_plant.serialization import json_safe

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


def seeded_config(config: ControllerConfig, seed: float | None) -> ControllerConfig:
    """`config` with its gamma search started at a neighbour's gamma `seed` (None, not finite
    or not positive: a cold search)."""
    valid = seed is not None and math.isfinite(seed) and seed > 0
    return config.replace(gamma_search_start=float(seed) if valid else 0.0)


def _sampled_design(config: ControllerConfig, controller: ct.StateSpace, synthesis=None):
    """The design chain after the continuous controller: ICOV reading, continuous loop poles,
    discretization at the control rate, discrete stability with the computation delay."""
    parameters = config.parameters
    design = sampled_design(config, controller, synthesis)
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
    fields.update(icov_reading(design.discrete, parameters, prefix="sampled_"))
    return fields, design


def _continuous_point(config: ControllerConfig, seed: float | None):
    seeded = seeded_config(config, seed)
    controller, result = continuous_controller(seeded)  # as the controller node designs it
    fields, design = _sampled_design(config, controller, result)
    fields["gamma_search_start"] = synthesis_options(seeded).initial_gamma
    return fields, design


def _discrete_point(config: ControllerConfig, seed: float | None):
    design = design_controller(seeded_config(config.replace(synthesis_domain="discrete"), seed))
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
    fields.update({f"sampled_{k}": v for k, v in reading.items()})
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
    fields, design = _sampled_design(config, controller)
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


def design_point(point: dict, seed: float | None = None):
    """A point's design figures and sampled design, ``(fields, design)`` (no Table I run).

    Deterministic: the same point and seed (the record's ``seed_gamma``) give the same
    controller, which is how a stored record's controller is made again.
    """
    config = ControllerConfig.from_mapping(point["config"])
    method = point["method"]
    if method == "continuous":
        return _continuous_point(config, seed)
    if method == "discrete":
        return _discrete_point(config, seed)
    if method == "classical":
        return _classical_point(config, point.get("options") or {})
    raise ValueError(f"unknown method {method!r}")


def needs_set_check(record: dict) -> bool:
    """Whether :func:`evaluate_point` runs the operating-set check on a point with this record:
    synthesized, its sampled loop stable, on the grid-forming plant (the set's loads)."""
    return (
        record.get("status") == "ok"
        and bool(record.get("discrete_stable"))
        and record["config"]["plant"] == "grid_forming"
    )


#: What a stored record's re-made design must reproduce before the set check is added to it.
REMADE_FIELDS = ("gamma", "discrete_spectral_radius", "bandwidth_ratio")


def set_check_point(point: dict, seed: float | None = None) -> dict:
    """The operating-set check of a point's design made again from ``seed`` (no Table I run);
    for a stored record that predates the check. Never raises.

    Returns
    -------
    dict
        ``status`` (``ok`` or ``failed``), ``reason``, the re-made design's
        :data:`REMADE_FIELDS` and :func:`hinf_controller.robust_stability.set_gridding`'s
        fields.
    """
    start = time.perf_counter()
    record: dict = {"status": "failed", "reason": ""}
    try:
        fields, design = design_point(point, seed)
        record.update({name: fields.get(name) for name in REMADE_FIELDS})
        record.update(set_gridding(ControllerConfig.from_mapping(point["config"]), design.discrete))
        record["status"] = "ok"
    except Exception as exc:  # noqa: BLE001 - reported by the runner
        record["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())[:400]}"
    record["elapsed_s"] = time.perf_counter() - start
    return json_safe(record)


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
        fields, design = design_point(point, seed)
        record.update(fields)
        record["status"] = "ok"
        if needs_set_check({**record, "config": point["config"]}):
            # The set verdict's input (study.verdicts.works_over_set), about 0.2 s.
            record.update(set_gridding(config, design.discrete))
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
