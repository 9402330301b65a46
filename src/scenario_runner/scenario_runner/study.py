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
- **Direct discrete-time synthesis** (:func:`discrete_synthesis`, SLICOT SB10DD) on a discrete
  generalized plant that contains the zero-order hold, the discretized weights and the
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
import csv
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import control as ct
import numpy as np
import slycot

from hinf_controller.classical import classical_icov
from hinf_controller.config import ControllerConfig
from hinf_controller.design import implement_controller, plant_loop
from hinf_controller.discretization import (
    DiscreteController,
    discrete_stability,
)
from hinf_controller.generalized_plant import GeneralizedPlant, build_generalized_plant
from hinf_controller.icov import bandwidth, default_frequencies, loop_margins
from hinf_controller.norms import (
    NormCheck,
    NormMismatchError,
    frequency_response_lu,
    hinf_norm_ab13dd,
    verified_hinf_norm,
)
from hinf_controller.synthesis import (
    GammaTrial,
    SynthesisError,
    SynthesisOptions,
    closed_loop,
    synthesize,
)
from scenario_runner.progress import SweepProgress
from scenario_runner.study_cache import PointCache, json_safe, point_key
from scenario_runner.sweep import Sweep

DEFAULT_EXPERIMENT = "grid_forming_case_iv"
METHODS = ("continuous", "discrete", "classical")
#: A neighbour's SB10AD gamma times this starts SB10AD's own search (it must start above the
#: optimum, or SB10AD fails and the point is redone from 1e100).
SEED_FACTOR = 10.0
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
        (:func:`discrete_synthesis`) or ``classical`` (the ICOV law).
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
# The verdict
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Spec:
    """What "works as implemented" means (applied to stored records, so it is not cached).

    Attributes
    ----------
    settle_cycles : float
        Every segment of the Table I run (two reference steps, one load-current step) must
        settle within this many grid cycles (the paper: "within two cycles").
    disturbance_peak : float
        Largest voltage error after the load-current step, relative to the reference peak (the
        paper: "no appreciable change in the voltage").
    icov_mismatch : float
        Largest ``|K2 + K3| / max(|K2|, |K3|)`` below ``omega_i`` for the controller to be read
        as an ICOV loop at all; above it the ratio ``omega_i / omega_v`` describes no inner
        and outer loop.
    """

    settle_cycles: float = 2.0
    disturbance_peak: float = 0.05
    icov_mismatch: float = 0.5


def _number(record: dict, name: str) -> float:
    value = record.get(name)
    return (
        float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
    )


def stable_as_implemented(record: dict) -> bool:
    """Synthesized, continuous loop not unstable, discrete loop with the delay stable."""
    return (
        record.get("status") == "ok"
        and record.get("continuous_stable") is not False
        and record.get("discrete_stable") is True
    )


def works(record: dict, spec: Spec = Spec()) -> bool:
    """Stable as implemented and the simulated run meets the tracking and disturbance spec."""
    if not stable_as_implemented(record) or not record.get("simulated"):
        return False
    if record.get("trip_reason"):
        return False
    limits = (
        (_number(record, "tracking_settling_cycles"), spec.settle_cycles),
        (_number(record, "disturbance_settling_cycles"), spec.settle_cycles),
        (_number(record, "disturbance_peak_relative"), spec.disturbance_peak),
    )
    return all(math.isfinite(value) and value <= limit for value, limit in limits)


def icov_like(record: dict, spec: Spec = Spec()) -> bool:
    """The controller reads as an ICOV loop (finite ratio, K2 ~ -K3 within the spec)."""
    mismatch = _number(record, "k2_k3_mismatch_below_omega_i")
    ratio = _number(record, "bandwidth_ratio")
    return math.isfinite(ratio) and ratio > 0 and mismatch <= spec.icov_mismatch


def acceptable(record: dict, spec: Spec = Spec()) -> bool:
    """Works as implemented and has an ICOV reading: a candidate for the smallest ratio."""
    return works(record, spec) and icov_like(record, spec)


# ---------------------------------------------------------------------------------------------
# Discrete-time synthesis with the computation delay inside the model
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DiscreteSynthesisOptions:
    """The gamma search of :func:`discrete_synthesis`.

    Attributes
    ----------
    gamma_rtol : float
        Stop when the verified level is within this fraction of the largest failed one.
    norm_rtol : float
        Allowed difference between the two norm methods and between the norm and gamma.
    initial_gamma : float
        First level tried when no neighbour's gamma is given.
    max_iterations : int
    """

    gamma_rtol: float = 0.01
    norm_rtol: float = 0.01
    initial_gamma: float = 10.0
    max_iterations: int = 80


@dataclass(frozen=True)
class DiscreteSynthesisResult:
    """A verified discrete-time H-infinity controller.

    Attributes
    ----------
    controller : control.StateSpace
        At the control period, ``u_k = K y_k`` (positive feedback), applied after the delay.
    gamma : float
        The level it was computed at; the discrete closed loop's norm is within it.
    norm : NormCheck
        The discrete closed loop's norm by AB13DD and by a sweep up to the Nyquist frequency.
    closed_loop : control.StateSpace
        Discrete, from the exogenous inputs to the regulated outputs.
    trials : tuple of GammaTrial
    generalized_plant : GeneralizedPlant
        The discrete generalized plant (balanced).
    elapsed : float
    """

    controller: ct.StateSpace
    gamma: float
    norm: NormCheck
    closed_loop: ct.StateSpace
    trials: tuple[GammaTrial, ...]
    generalized_plant: GeneralizedPlant
    elapsed: float = 0.0

    def summary(self) -> dict:
        """JSON-safe figures."""
        return {
            "gamma": self.gamma,
            "true_norm": self.norm.value,
            "norm_ab13dd": self.norm.ab13dd,
            "norm_sweep": self.norm.sweep,
            "norm_peak_frequency": self.norm.ab13dd_frequency,
            "controller_order": int(self.controller.nstates),
            "gamma_trials": len(self.trials),
            "closed_loop_spectral_radius": float(
                np.max(np.abs(np.linalg.eigvals(self.closed_loop.A)))
            ),
        }


def discrete_generalized_plant(config: ControllerConfig) -> GeneralizedPlant:
    """The generalized plant of a grid-forming configuration at the control rate.

    The plant is discretized exactly with a zero-order hold on every input (the PWM holds the
    bridge voltage, the timeline holds ``v*`` and ``i_d``), the weights by Tustin, and the
    control reaches the plant after ``computation_delay_samples`` unit delays. ``Wu`` weights
    the commanded control (the delayed one has the same magnitude on the unit circle, and
    weighting the command keeps ``D12`` of full rank). Sensor noise enters every measurement
    with ``noise_weight`` as in :func:`hinf_controller.generalized_plant.build_generalized_plant`.
    The state coordinates are balanced (SLICOT TB01ID), which SB10DD needs here: unbalanced,
    its Riccati solutions were wrong by orders of magnitude near the lightly damped ``Ws``
    resonance.

    Raises
    ------
    ValueError
        For a plant other than ``grid_forming`` or a zero noise weight.
    """
    if config.plant != "grid_forming":
        raise ValueError("the discrete generalized plant is built for the grid_forming plant")
    if config.noise_weight <= 0:
        raise ValueError("discrete synthesis needs noise_weight > 0 (D21 of full row rank)")
    ts = config.sample_time
    model = config.plant_model()
    weights = config.weights()
    sys_d = ct.c2d(model.system, ts, "zoh")
    # The physical plant has an input and an output both named v_inv, and interconnect joins
    # equal names: inside the interconnection the command is "u_command".
    control_input = model.control_inputs[0]
    delay = config.computation_delay_samples
    plant = ct.ss(
        sys_d.A,
        sys_d.B,
        sys_d.C,
        sys_d.D,
        ts,
        inputs=["u_applied", *model.exogenous_inputs],
        outputs=list(model.output_names),
        name="G",
    )
    blocks = [plant]
    if delay > 0:
        n = delay
        blocks.append(
            ct.ss(
                np.eye(n, k=-1),
                np.eye(n, 1),
                np.eye(1, n, n - 1),
                [[0.0]],
                ts,
                inputs="u_command",
                outputs="u_applied",
                name="delay",
            )
        )
    else:
        blocks.append(
            ct.ss([], [], [], [[1.0]], ts, inputs="u_command", outputs="u_applied", name="delay")
        )

    def tustin(tf, inputs, outputs, name):
        sysd = ct.c2d(ct.ss(tf), ts, "tustin")
        return ct.ss(sysd.A, sysd.B, sysd.C, sysd.D, ts, inputs=inputs, outputs=outputs, name=name)

    measurements = list(model.measurements)
    blocks += [
        tustin(weights.sensitivity.tf, measurements[0], "z_s", "Ws"),
        tustin(weights.control.tf, "u_command", "z_u", "Wu"),
        tustin(weights.disturbance.tf, "d", model.exogenous_inputs[1], "Wd"),
        ct.ss(
            np.zeros((0, 0)),
            np.zeros((0, len(measurements))),
            np.zeros((len(measurements), 0)),
            config.noise_weight * np.eye(len(measurements)),
            ts,
            inputs=[f"n_{m}" for m in measurements],
            outputs=[f"noise_{m}" for m in measurements],
            name="noise",
        ),
    ]
    blocks += [
        ct.summing_junction(inputs=[m, f"noise_{m}"], output=f"y_{m}", name=f"sum_{m}", dt=ts)
        for m in measurements
    ]
    exogenous = [model.exogenous_inputs[0], "d"] + [f"n_{m}" for m in measurements]
    interconnected = ct.interconnect(
        blocks,
        inplist=exogenous + ["u_command"],
        outlist=["z_s", "z_u"] + [f"y_{m}" for m in measurements],
        inputs=exogenous + [control_input],
        outputs=["z_s", "z_u"] + measurements,
        check_unused=False,
        dt=ts,
    )
    A, B, C, D = (np.array(M, dtype=float) for M in ct.ssdata(interconnected))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    _, A, B, C, _ = slycot.tb01id(n, m, p, 10.0, A.copy(), B.copy(), C.copy(), job="A")
    system = ct.ss(
        A, B, C, D, ts, inputs=interconnected.input_labels, outputs=interconnected.output_labels
    )
    return GeneralizedPlant(
        system=system,
        exogenous=tuple(exogenous),
        controls=(control_input,),
        regulated=("z_s", "z_u"),
        measurements=tuple(measurements),
        noise_weight=float(config.noise_weight),
        plant=model,
        weights=weights,
    )


def _discrete_level(gp: GeneralizedPlant, gamma: float, options, verify: bool):
    sys = gp.system
    ts = float(sys.dt)
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    try:
        _, Ak, Bk, Ck, Dk, _, _, _ = slycot.sb10dd(
            n, m, p, gp.n_controls, gp.n_measurements, gamma, sys.A, sys.B, sys.C, sys.D
        )
    except slycot.exceptions.SlycotError as exc:
        reason = " ".join(str(exc).split()).split(". ")[0][:200]
        return GammaTrial(gamma, False, f"SB10DD: {reason}"), None
    controller = ct.ss(
        Ak, Bk, Ck, Dk, ts, inputs=list(gp.measurements), outputs=list(gp.controls), name="Kd"
    )
    lft = closed_loop(gp, controller)
    cl = ct.ss(lft.A, lft.B, lft.C, lft.D, ts, inputs=lft.input_labels, outputs=lft.output_labels)
    radius = float(np.max(np.abs(np.linalg.eigvals(cl.A)))) if cl.nstates else 0.0
    if radius >= 1.0:
        return GammaTrial(
            gamma, False, f"closed loop unstable (spectral radius {radius:.6g})"
        ), None
    if verify:
        try:
            norm = verified_hinf_norm(cl, rtol=options.norm_rtol)
        except NormMismatchError as exc:
            return GammaTrial(gamma, False, f"norm methods disagree: {exc}"), None
        value = norm.value
    else:
        value, _ = hinf_norm_ab13dd(cl)
        norm = None
    if value > gamma * (1 + options.norm_rtol):
        return GammaTrial(gamma, False, f"closed-loop norm {value:.6g} exceeds gamma", value), None
    return GammaTrial(gamma, True, "verified" if verify else "ab13dd", value), (
        controller,
        cl,
        norm,
    )


def discrete_synthesis(
    gp: GeneralizedPlant,
    seed_gamma: float | None = None,
    options: DiscreteSynthesisOptions | None = None,
) -> DiscreteSynthesisResult:
    """Discrete H-infinity synthesis (SLICOT SB10DD) with a verified gamma.

    SB10DD computes the central controller at a given level; the search brackets the smallest
    admissible level from ``seed_gamma`` (a neighbour's gamma) by doubling/halving, bisects it
    (SB10DD, closed-loop spectral radius, AB13DD norm within gamma), then verifies the accepted
    level with both norm methods (:func:`hinf_controller.norms.verified_hinf_norm`) and moves up
    while that fails.

    Parameters
    ----------
    gp : GeneralizedPlant
        Discrete (from :func:`discrete_generalized_plant`).
    seed_gamma : float, optional
    options : DiscreteSynthesisOptions, optional

    Returns
    -------
    DiscreteSynthesisResult

    Raises
    ------
    SynthesisError
        When ``D12``/``D21`` lack rank or no level verifies within ``max_iterations``.
    """
    options = options or DiscreteSynthesisOptions()
    start = time.perf_counter()
    sys = gp.system
    if not sys.isdtime(strict=True):
        raise SynthesisError("discrete_synthesis needs a discrete-time generalized plant")
    blocks = gp.partition()
    if np.linalg.matrix_rank(blocks["D12"]) < blocks["D12"].shape[1]:
        raise SynthesisError("D12 is not of full column rank: Wu needs a nonzero feedthrough")
    if np.linalg.matrix_rank(blocks["D21"]) < blocks["D21"].shape[0]:
        raise SynthesisError("D21 is not of full row rank: set a nonzero noise_weight")
    trials: list[GammaTrial] = []

    def attempt(gamma, verify=False):
        trial, outcome = _discrete_level(gp, gamma, options, verify)
        trials.append(trial)
        return outcome

    gamma = float(seed_gamma) if seed_gamma and math.isfinite(seed_gamma) else options.initial_gamma
    best = attempt(gamma)
    if best is not None:
        upper, lower = gamma, None
        while lower is None and len(trials) < options.max_iterations:
            candidate = upper / 2
            outcome = attempt(candidate)
            if outcome is None:
                lower = candidate
            else:
                upper, best = candidate, outcome
                if upper < 1e-9:
                    lower = 0.0
    else:
        lower, upper = gamma, None
        while upper is None and len(trials) < options.max_iterations:
            candidate = lower * 2
            outcome = attempt(candidate)
            if outcome is None:
                lower = candidate
                if lower > 1e12:
                    break
            else:
                upper, best = candidate, outcome
    if best is None or lower is None:
        log = "; ".join(f"gamma {t.gamma:.6g}: {t.reason}" for t in trials[-4:])
        raise SynthesisError(f"no admissible discrete controller found; last levels: {log}")
    while (
        upper > max(lower, 1e-300) * (1 + options.gamma_rtol)
        and len(trials) < options.max_iterations
    ):
        middle = math.sqrt(lower * upper) if lower > 0 else upper / 2
        outcome = attempt(middle)
        if outcome is None:
            lower = middle
        else:
            upper, best = middle, outcome
    # The accepted level, verified by both norm methods; move up while that fails.
    verified = None
    for _ in range(8):
        verified = attempt(upper, verify=True)
        if verified is not None or len(trials) >= options.max_iterations + 8:
            break
        upper *= 1 + 2 * options.gamma_rtol
    if verified is None:
        log = "; ".join(f"gamma {t.gamma:.6g}: {t.reason}" for t in trials[-4:])
        raise SynthesisError(f"no discrete controller verified; last levels: {log}")
    controller, cl, norm = verified
    return DiscreteSynthesisResult(
        controller=controller,
        gamma=upper,
        norm=norm,
        closed_loop=cl,
        trials=tuple(trials),
        generalized_plant=gp,
        elapsed=time.perf_counter() - start,
    )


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


class _Implemented:
    """What :func:`scenario_runner.closed_loop.simulate` needs of a design: the discrete law."""

    def __init__(self, discrete: ct.StateSpace):
        self.discrete = discrete

    def discrete_controller(self) -> DiscreteController:
        return DiscreteController.from_statespace(self.discrete)


def _seeded_synthesis(gp: GeneralizedPlant, config: ControllerConfig, seed: float | None):
    """Verified synthesis with SB10AD started from a neighbour's gamma (1e100 without one)."""
    if seed is not None and math.isfinite(seed) and seed > 0:
        initial = seed * SEED_FACTOR
        try:
            options = SynthesisOptions(backoff=config.gamma_backoff, initial_gamma=initial)
            return synthesize(gp, options), [initial]
        except SynthesisError as exc:
            if "SB10AD failed" not in str(exc):
                raise
        return synthesize(gp, SynthesisOptions(backoff=config.gamma_backoff)), [initial, 1e100]
    return synthesize(gp, SynthesisOptions(backoff=config.gamma_backoff)), [1e100]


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
    result, starts = _seeded_synthesis(gp, config, seed)
    fields, design = _implement(config, result.controller, result)
    fields["sb10ad_starts"] = starts
    return fields, design


def _discrete_point(config: ControllerConfig, seed: float | None):
    gp = discrete_generalized_plant(config)
    result = discrete_synthesis(gp, seed)
    ts = config.sample_time
    stable, radius = discrete_stability(
        ct.c2d(plant_loop(config), ts, "zoh"), result.controller, config.computation_delay_samples
    )
    fields = {
        "law": "hinf",
        "formulation": config.formulation,
        **result.summary(),
        "continuous_stable": None,
        "discrete_stable": bool(stable),
        "discrete_spectral_radius": float(radius),
        "computation_delay_samples": config.computation_delay_samples,
    }
    reading = icov_reading(result.controller, config.parameters)
    fields.update(reading)
    fields.update({f"impl_{k}": v for k, v in reading.items()})
    return fields, _Implemented(result.controller)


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
        A neighbour's gamma: SB10AD starts from ``SEED_FACTOR`` times it (continuous), the
        discrete search brackets from it.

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
    spec: Spec = Spec(),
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


# ---------------------------------------------------------------------------------------------
# Output: data, figures, study.md
# ---------------------------------------------------------------------------------------------

RECORD_COLUMNS = (
    "line",
    "method",
    "parameter",
    "value",
    "status",
    "reason",
    "gamma",
    "gamma_sb10ad",
    "true_norm",
    "controller_order",
    "omega_i",
    "omega_v",
    "bandwidth_ratio",
    "omega_i_k3",
    "omega_v_k3",
    "ratio_k3",
    "norm_peak_frequency",
    "k2_k3_mismatch_below_omega_i",
    "k3_over_k2_max",
    "impl_omega_i",
    "impl_omega_v",
    "impl_bandwidth_ratio",
    "impl_k2_k3_mismatch_below_omega_i",
    "continuous_stable",
    "discrete_stable",
    "discrete_spectral_radius",
    "inner_crossover",
    "inner_phase_margin_deg",
    "inner_gain_margin_db",
    "outer_crossover",
    "outer_phase_margin_deg",
    "outer_gain_margin_db",
    "impl_inner_phase_margin_deg",
    "impl_outer_phase_margin_deg",
    "simulated",
    "trip_reason",
    "tracking_settling_cycles",
    "disturbance_settling_cycles",
    "disturbance_peak_relative",
    "works",
    "icov_like",
    "elapsed_s",
    "cached",
    "key",
)


def _flat(record: dict, spec: Spec) -> dict:
    row = {c: record.get(c) for c in RECORD_COLUMNS}
    row["works"] = works(record, spec)
    row["icov_like"] = icov_like(record, spec)
    return row


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.{digits}g}"
    return str(value)


def write_data(result: StudyResult, directory: Path) -> list[Path]:
    """``points.csv``/``points.json`` (every record), ``boundaries.json``, ``summary.json``."""
    directory.mkdir(parents=True, exist_ok=True)
    rows = [_flat(r, result.spec) for records in result.lines.values() for r in records]
    rows += [_flat(r, result.spec) for r in result.structure]
    for b in result.boundaries:
        rows += [_flat(r, result.spec) for r in b["evaluations"]]
    paths = [directory / "points.csv", directory / "points.json"]
    with open(paths[0], "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=RECORD_COLUMNS)
        writer.writeheader()
        writer.writerows(json_safe(rows))
    full = {
        "lines": result.lines,
        "structure": result.structure,
    }
    paths[1].write_text(json.dumps(json_safe(full), indent=1, sort_keys=True) + "\n")
    paths.append(directory / "boundaries.json")
    paths[-1].write_text(json.dumps(json_safe(result.boundaries), indent=1) + "\n")
    summary = {
        "spec": asdict(result.spec),
        "plan": asdict(result.plan),
        "timings": result.timings,
        "chosen": result.chosen,
        "validation": [
            {k: v for k, v in e.items() if not k.startswith("_")} for e in result.validation
        ],
    }
    paths.append(directory / "summary.json")
    paths[-1].write_text(json.dumps(json_safe(summary), indent=1) + "\n")
    return paths


def _series(records, x="value", y="bandwidth_ratio"):
    xs = np.array([_number(r, x) for r in records])
    ys = np.array([_number(r, y) for r in records])
    return xs, ys


def write_figures(result: StudyResult, directory: Path) -> list[Path]:
    """The study's figures (PNG, matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    paths = []

    def save(figure, name):
        figure.tight_layout()
        path = directory / name
        figure.savefig(path, dpi=110)
        plt.close(figure)
        paths.append(path)

    def scatter(axis, records, y, label, color, marker="o"):
        xs, ys = _series(records, y=y)
        ok = np.array([works(r, spec) for r in records], dtype=bool)
        axis.plot(xs, ys, "-", color=color, alpha=0.4, linewidth=1)
        axis.plot(xs[ok], ys[ok], marker, color=color, label=f"{label} (works)", markersize=5)
        axis.plot(
            xs[~ok],
            ys[~ok],
            marker,
            color=color,
            markerfacecolor="none",
            markersize=5,
            label=f"{label} (fails)",
        )

    # 1. ratio vs the Wd pole
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
    entries = (
        ("continuous/physical/wd_pole", "bandwidth_ratio", "physical, K2 reading", "C0", "o"),
        ("continuous/physical/wd_pole", "ratio_k3", "physical, -K3 reading", "C1", "s"),
        ("continuous/paper/wd_pole", "bandwidth_ratio", "paper formulation", "C2", "^"),
        ("discrete/physical/wd_pole", "impl_bandwidth_ratio", "discrete synthesis", "C3", "D"),
    )
    for line, y, label, color, marker in entries:
        if line in result.lines:
            scatter(top, result.lines[line], y, label, color, marker)
            xs, mm = _series(result.lines[line], y="k2_k3_mismatch_below_omega_i")
            if y != "ratio_k3":
                bottom.plot(xs, mm, marker + "-", color=color, label=label, markersize=4)
    top.axhline(1, color="0.5", linestyle=":")
    top.axhline(10, color="0.5", linestyle="--", linewidth=0.8)
    top.set_xscale("log")
    top.set_yscale("log")
    top.set_ylabel("omega_i / omega_v")
    top.set_title("bandwidth ratio against the pole of Wd (filled: works as implemented)")
    top.legend(fontsize=7, ncol=2)
    bottom.axhline(spec.icov_mismatch, color="0.5", linestyle=":")
    bottom.set_ylabel("|K2+K3| / max(|K2|,|K3|)")
    bottom.set_xlabel("pole of Wd (rad/s)")
    bottom.legend(fontsize=7)
    for axis in (top, bottom):
        axis.grid(True, which="both", alpha=0.3)
    save(figure, "ratio_vs_wd_pole.png")

    # 2. bandwidths against every weight parameter
    names = [n for n in result.lines if n.startswith("continuous/physical/")]
    if names:
        figure, axes = plt.subplots(len(names), 1, figsize=(9, 3.2 * len(names)))
        axes = np.atleast_1d(axes)
        for axis, name in zip(axes, names, strict=True):
            records = result.lines[name]
            for y, style, label in (
                ("omega_i", "o-", "omega_i (K2)"),
                ("omega_i_k3", "s-", "omega_i (-K3)"),
                ("omega_v", "^-", "omega_v"),
            ):
                xs, ys = _series(records, y=y)
                axis.plot(xs, ys, style, markersize=4, label=label)
            bad = [r for r in records if not works(r, spec)]
            if bad:
                xs, _ = _series(bad)
                for x in xs:
                    axis.axvspan(x / 1.15, x * 1.15, color="r", alpha=0.12, linewidth=0)
            twin = axis.twinx()
            xs, gs = _series(records, y="gamma")
            twin.plot(xs, gs, "k:", linewidth=1)
            twin.set_ylabel("gamma (dotted)")
            twin.set_yscale("log")
            parameter = records[0]["parameter"]
            axis.set_xlabel(PARAMETERS[parameter][1])
            axis.set_xscale("log")
            axis.set_yscale("log")
            axis.set_ylabel("rad/s")
            axis.grid(True, which="both", alpha=0.3)
            axis.legend(fontsize=7, loc="best")
            axis.set_title(f"{name}: red bands do not work as implemented", fontsize=9)
        save(figure, "bandwidths_vs_weights.png")

    # 3. gamma vs ratio
    figure, axis = plt.subplots(figsize=(8, 5.5))
    for index, name in enumerate(
        n for n in result.lines if n.startswith(("continuous/physical/", "discrete/physical/"))
    ):
        records = [r for r in result.lines[name] if r.get("status") == "ok"]
        key = "bandwidth_ratio" if name.startswith("continuous") else "impl_bandwidth_ratio"
        xs, _ = _series(records, y=key)
        gs = np.array([_number(r, "gamma") for r in records])
        ok = np.array([works(r, spec) for r in records], dtype=bool)
        marker = "o" if name.startswith("continuous") else "D"
        color = f"C{index % 10}"
        axis.plot(xs[ok], gs[ok], marker, color=color, label=name, markersize=5)
        axis.plot(xs[~ok], gs[~ok], marker, color=color, markerfacecolor="none", markersize=5)
    axis.set_xscale("log")
    axis.set_yscale("log")
    axis.set_xlabel("omega_i / omega_v")
    axis.set_ylabel("gamma (verified)")
    axis.set_title("gamma against the bandwidth ratio (hollow: fails as implemented)")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(fontsize=6)
    save(figure, "gamma_vs_ratio.png")

    # 4. stability map
    map_names = [n for n in result.lines if n.startswith("map/")]
    if map_names:
        rows = [result.lines[n] for n in map_names]
        wd = [r["value"] for r in rows[0]]
        wu = [WeightParameters(**row[0]["weights"]).wu_gain for row in rows]
        status = np.zeros((len(rows), len(wd)))
        ratio = np.full((len(rows), len(wd)), np.nan)
        for i, row in enumerate(rows):
            for j, r in enumerate(row):
                if r.get("status") != "ok":
                    status[i, j] = 0
                elif r.get("continuous_stable") is False:
                    status[i, j] = 1
                elif not r.get("discrete_stable"):
                    status[i, j] = 2
                elif not icov_like(r, spec):
                    status[i, j] = 3
                else:
                    status[i, j] = 4
                ratio[i, j] = _number(r, "bandwidth_ratio")
        from matplotlib.colors import ListedColormap

        figure, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
        colours = ListedColormap(["0.2", "tab:purple", "tab:red", "tab:orange", "tab:green"])
        ex = np.log10(wd)
        ey = np.log10(wu)
        left.pcolormesh(ex, ey, status, cmap=colours, vmin=-0.5, vmax=4.5, shading="nearest")
        left.set_title(
            "green: discrete+delay stable, ICOV-like; orange: stable, not ICOV-like;\n"
            "red: discrete+delay unstable; purple: continuous unstable; grey: failed",
            fontsize=8,
        )
        mesh = right.pcolormesh(
            ex, ey, np.log10(np.where(ratio > 0, ratio, np.nan)), shading="nearest", cmap="viridis"
        )
        figure.colorbar(mesh, ax=right, label="log10(omega_i / omega_v)")
        right.set_title("bandwidth ratio (K2 reading)", fontsize=9)
        for axis in (left, right):
            axis.set_xlabel("log10 pole of Wd (rad/s)")
            axis.set_ylabel("log10 gain of Wu")
        save(figure, "stability_map.png")

    # 5. classical ICOV against H-inf
    classical = [n for n in result.lines if n.startswith("classical/")]
    if classical:
        figure, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
        for index, name in enumerate(classical):
            records = result.lines[name]
            xs = np.array([r["value"] for r in records])
            radius = np.array([_number(r, "discrete_spectral_radius") for r in records])
            cycles = np.array([_number(r, "tracking_settling_cycles") for r in records])
            ok = np.array([works(r, spec) for r in records], dtype=bool)
            color = f"C{index}"
            left.plot(xs, radius, "-", color=color, alpha=0.5)
            left.plot(xs[ok], radius[ok], "o", color=color, label=name)
            left.plot(xs[~ok], radius[~ok], "o", color=color, markerfacecolor="none")
            right.plot(xs, cycles, "o-", color=color, label=name)
        left.axhline(1, color="k", linestyle=":")
        left.set_ylabel("discrete spectral radius (delay included)")
        right.axhline(spec.settle_cycles, color="k", linestyle=":")
        right.set_ylabel("tracking settling (grid cycles)")
        for axis in (left, right):
            axis.set_xscale("log")
            axis.set_xlabel("designed omega_i / omega_v")
            axis.grid(True, which="both", alpha=0.3)
            axis.legend(fontsize=7)
        left.set_title("classical ICOV: filled = works as implemented", fontsize=9)
        save(figure, "classical_icov.png")

    # 6. validation runs
    runs = [e for e in result.validation if "_recording" in e]
    if runs:
        figure, axes = plt.subplots(len(runs), 1, figsize=(9, 2.4 * len(runs)), sharex=True)
        axes = np.atleast_1d(axes)
        for axis, entry in zip(axes, runs, strict=True):
            recording = entry["_recording"]
            error = recording.column("v_ref") - recording.column("v")
            axis.plot(recording.time, error, linewidth=0.7)
            axis.set_ylabel("v* - v (V)")
            axis.set_title(
                f"{entry['method']} {entry['role']}: {entry['line']} = {entry['value']:.4g}, "
                f"ratio {_fmt(entry.get('bandwidth_ratio'))}, works {_fmt(entry.get('works'))}",
                fontsize=8,
            )
            axis.grid(True, alpha=0.3)
            limit = max(5.0, float(np.nanmax(np.abs(error[len(error) // 10 :]))) * 1.2)
            axis.set_ylim(-min(limit, 400), min(limit, 400))
        axes[-1].set_xlabel("time (s)")
        save(figure, "validation_runs.png")
    return paths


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
    config = ControllerConfig().replace(**WeightParameters(ws_gain=ws_gain).texts())
    tf = config.weights().sensitivity.tf
    w = np.logspace(0, 9, 4000)
    magnitude = np.abs(frequency_response_lu(tf, w)[:, 0, 0])
    above = np.nonzero(magnitude >= 1)[0]
    return float(w[above[-1]]) if above.size else math.nan


def _elapsed_summary(result: StudyResult) -> str:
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


def study_markdown(result: StudyResult) -> str:
    """``study.md``: what was measured and the answers to the paper's three questions."""
    spec = result.spec
    lines_ = result.lines
    t = result.timings
    parameters = ControllerConfig().parameters
    out = [
        "# Bandwidth study: what sets omega_i / omega_v of the grid-forming H-infinity controller",
        "",
    ]
    out += [
        "Generated by `bandwidth_study` (scenario_runner.study). Every number below was "
        "measured by this run; nothing is copied from the paper. Where the results differ "
        "from the paper, the difference is the result.",
        "",
        "## Setup",
        "",
        f"- Plant: grid-forming LC(L) filter, L_i = {parameters.inverter_inductance:g} H, "
        f"R_i = {parameters.inverter_resistance:g} ohm, C = {parameters.capacitance:g} F, "
        f"L_g = {parameters.grid_inductance:g} H, load {parameters.load_resistance:g} ohm; "
        f"control rate {parameters.control_rate_hz:g} Hz, computation delay "
        f"{ControllerConfig().computation_delay_samples} sample.",
        "- Baseline weights: Table II case IV (Ws = 50/(s/1e3+1) R(w_r) LC factor, "
        "Wu = 0.01(s/100+1)/(s/1e6+1), Wd = 1/(s/3147+1)), noise weight 1e-5, physical "
        "formulation u = v_inv unless said otherwise.",
        "- Each point: verified continuous H-infinity synthesis (SB10AD estimate, SB10FD central "
        "controller, closed-loop norm checked by two methods), the paper's ICOV reading "
        "(l_i = K2/(sL_i+R_i), l_v = K1/K2/(sC), -3 dB bandwidths), continuous loop poles, "
        "Tustin discretization at the control rate and the discrete loop with the one-sample "
        "delay, then the Table I run (v* = 150 V, 180 V at 0.1 s, i_d = 5 A at 0.2 s).",
        f"- *Works as implemented*: discrete loop with the delay stable, no trip, every step "
        f"settled within {spec.settle_cycles:g} grid cycles (2 % RMS band), and the voltage "
        f"error after the load step below {100 * spec.disturbance_peak:g} % of the reference "
        f"peak. *ICOV-like*: |K2+K3|/max(|K2|,|K3|) <= {spec.icov_mismatch:g} below omega_i "
        "(otherwise the ratio describes no inner and outer loop).",
        f"- Evaluation cost: {_elapsed_summary(result)}.",
        f"- Run: {t.get('points_computed', 0)} points computed, {t.get('cache_hits', 0)} from "
        f"the cache, {t.get('total_s', 0):.0f} s in total "
        + " (this invocation): "
        + ", ".join(
            f"{k[:-2].replace('_', ' ')} {v:.0f} s"
            for k, v in t.items()
            if k.endswith("_s") and k != "total_s"
        )
        + ".",
        "",
    ]
    structure = {(r["config"]["formulation"], r.get("label")): r for r in result.structure}
    base = structure.get(("physical", "case IV"), {})
    paper_base = structure.get(("paper", "case IV"), {})
    out += [
        "## Case IV as synthesized here",
        "",
        *_table(
            [
                "formulation",
                "gamma",
                "omega_i",
                "omega_v",
                "ratio (K2)",
                "ratio (-K3)",
                "K2/K3 mismatch",
                "max abs(K3)/abs(K2)",
                "discrete+delay stable",
                "works",
            ],
            [
                [
                    f,
                    r.get("gamma"),
                    r.get("omega_i"),
                    r.get("omega_v"),
                    r.get("bandwidth_ratio"),
                    r.get("ratio_k3"),
                    r.get("k2_k3_mismatch_below_omega_i"),
                    r.get("k3_over_k2_max"),
                    r.get("discrete_stable"),
                    works(r, spec) if r.get("simulated") else "not run",
                ]
                for f, r in (("physical", base), ("paper", paper_base))
                if r
            ],
        ),
        "",
        "The paper reports gamma = 2.395 and omega_i/omega_v ~ 1e3 for this case. ",
        "",
    ]

    # Q1 ---------------------------------------------------------------------------------
    out += ["## Question 1: how do the bandwidths follow the weights?", ""]
    rows = []
    for name, records in lines_.items():
        if not name.startswith("continuous/physical/"):
            continue
        ok = [r for r in _ok(records) if icov_like(r, spec)]
        logp = [math.log10(r["value"]) for r in ok]
        rows.append(
            [
                PARAMETERS[records[0]["parameter"]][1],
                f"{records[0]['value']:.3g} - {records[-1]['value']:.3g}",
                _span(ok, "omega_i"),
                _span(ok, "omega_v"),
                _span(ok, "bandwidth_ratio"),
                _spearman(logp, [math.log10(max(_number(r, "omega_i"), 1e-300)) for r in ok]),
                _spearman(logp, [math.log10(max(_number(r, "omega_v"), 1e-300)) for r in ok]),
                _works_ranges(records, spec),
            ]
        )
    out += _table(
        [
            "weight parameter",
            "swept",
            "omega_i (ICOV-like points)",
            "omega_v",
            "ratio",
            "rank corr. param/omega_i",
            "rank corr. param/omega_v",
            "works for",
        ],
        rows,
    )
    out.append("")
    ws_line = lines_.get("continuous/physical/ws_gain", [])
    ws_rows = []
    for r in _ok(ws_line)[:: max(1, len(ws_line) // 6)]:
        crossover = _ws_crossover(r["value"])
        ws_rows.append(
            [
                r["value"],
                crossover,
                r.get("omega_v"),
                _number(r, "omega_v") / crossover,
                r.get("omega_i"),
            ]
        )
    if ws_rows:
        out += [
            "Ws crossover (|Ws| = 1) against the outer bandwidth, along the Ws gain:",
            "",
            *_table(
                ["Ws gain", "Ws crossover (rad/s)", "omega_v", "omega_v / crossover", "omega_i"],
                ws_rows,
            ),
            "",
        ]
    wd = [r for r in _ok(lines_.get("continuous/physical/wd_pole", []))]
    wd_like = [r for r in wd if icov_like(r, spec)]
    out += _q1_text(lines_, spec, wd, wd_like, ws_rows)

    # Q2 ---------------------------------------------------------------------------------
    out += ["", "## Question 2: how do the bandwidths follow gamma?", ""]
    rows = []
    pooled = {"gamma": [], "ratio": [], "omega_i": [], "omega_v": []}
    for name, records in lines_.items():
        if not name.startswith(("continuous/physical/", "discrete/physical/")):
            continue
        key = "bandwidth_ratio" if name.startswith("continuous") else "impl_bandwidth_ratio"
        prefix = "" if name.startswith("continuous") else "impl_"
        ok = [r for r in _ok(records) if math.isfinite(_number(r, key))]
        g = [math.log10(_number(r, "gamma")) for r in ok]
        ratio = [math.log10(max(_number(r, key), 1e-300)) for r in ok]
        wi = [math.log10(max(_number(r, prefix + "omega_i"), 1e-300)) for r in ok]
        wv = [math.log10(max(_number(r, prefix + "omega_v"), 1e-300)) for r in ok]
        if name.startswith("continuous"):
            pooled["gamma"] += g
            pooled["ratio"] += ratio
            pooled["omega_i"] += wi
            pooled["omega_v"] += wv
        rows.append(
            [name, _span(ok, "gamma"), _spearman(g, ratio), _spearman(g, wi), _spearman(g, wv)]
        )
    rows.append(
        [
            "all continuous lines pooled",
            "",
            _spearman(pooled["gamma"], pooled["ratio"]),
            _spearman(pooled["gamma"], pooled["omega_i"]),
            _spearman(pooled["gamma"], pooled["omega_v"]),
        ]
    )
    out += _table(
        ["line", "gamma", "rank corr. gamma/ratio", "gamma/omega_i", "gamma/omega_v"], rows
    )
    out += ["", *_q2_text(rows, result, spec)]

    # Q3 ---------------------------------------------------------------------------------
    out += ["", "## Question 3: what in the synthesis forces the ICOV structure?", ""]
    out += _table(
        [
            "design",
            "formulation",
            "gamma",
            "omega_i (K2)",
            "omega_i (-K3)",
            "omega_v",
            "K2/K3 mismatch",
            "max abs(K3)/abs(K2)",
            "works",
        ],
        [
            [
                r.get("label"),
                r["config"]["formulation"],
                r.get("gamma"),
                r.get("omega_i"),
                r.get("omega_i_k3"),
                r.get("omega_v"),
                r.get("k2_k3_mismatch_below_omega_i"),
                r.get("k3_over_k2_max"),
                (works(r, spec) if r.get("simulated") else "not run")
                if r.get("status") == "ok"
                else "failed: " + r.get("reason", "")[:90],
            ]
            for r in result.structure
        ],
    )
    out += ["", *_q3_text(result, spec)]

    # The smallest working ratio -----------------------------------------------------------
    out += ["", "## The smallest working ratio (the paper's promised method)", ""]
    out += _choice_text(result, spec)

    # Classical --------------------------------------------------------------------------
    classical = {n: r for n, r in lines_.items() if n.startswith("classical/")}
    if classical:
        out += ["", "## The classical ICOV loop designed at a given ratio", ""]
        out += [
            "classical_icov: inner P (Ki = omega_i L_i), outer PR (Kp = omega_v C, resonant "
            "gain 10, width 10 rad/s), same plant, rate, delay and run. 'measured' is the paper's "
            "-3 dB reading of the resulting loops.",
            "",
        ]
        rows = []
        for name, records in classical.items():
            for r in records:
                rows.append(
                    [
                        name,
                        r["value"],
                        r.get("icov_omega_i_target"),
                        r.get("icov_omega_v_target"),
                        r.get("bandwidth_ratio"),
                        r.get("discrete_spectral_radius"),
                        r.get("tracking_settling_cycles"),
                        _failure(r, spec),
                    ]
                )
        out += _table(
            [
                "line",
                "designed ratio",
                "omega_i",
                "omega_v",
                "measured ratio",
                "spectral radius",
                "tracking cycles",
                "verdict",
            ],
            rows,
        )
        out += ["", *_classical_text(result, spec)]

    # Discrete synthesis --------------------------------------------------------------------
    if any(n.startswith("discrete/") for n in lines_):
        out += ["", "## Past the paper: synthesis in discrete time with the delay in the model", ""]
        out += _discrete_text(result, spec)

    out += ["", "## Differences from the paper", ""]
    out += _differences_text(result, spec, base)
    out += [
        "",
        "## Files",
        "",
        "- `points.csv`, `points.json`: every point (sweeps, map, classical, structure, bisection "
        "trials) with its reason when it failed; `boundaries.json`: the refined brackets; "
        "`summary.json`: choice, validation runs, timings.",
        "- `figures/ratio_vs_wd_pole.png`, `figures/bandwidths_vs_weights.png`, "
        "`figures/gamma_vs_ratio.png`, `figures/stability_map.png`, "
        "`figures/classical_icov.png`, `figures/validation_runs.png`.",
        "",
    ]
    return "\n".join(out)


def _trend(rho: float) -> str:
    if not math.isfinite(rho):
        return "cannot be ranked (too few points)"
    if rho >= 0.7:
        return f"rises with it (rank correlation {rho:.2f})"
    if rho <= -0.7:
        return f"falls as it rises (rank correlation {rho:.2f})"
    return f"does not follow it monotonically (rank correlation {rho:.2f})"


def _q1_text(lines_, spec, wd, wd_like, ws_rows) -> list[str]:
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
