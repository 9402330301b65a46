"""Discrete-time H-infinity synthesis with the computation delay inside the model.

The continuous design (:mod:`hinf_controller.synthesis`) is discretized afterwards and the
sample of computation delay is only checked, not designed for; with the delay some weights give
loops that are stable in continuous time and unstable once sampled. Here the generalized plant
is built at the control rate, the delay is part of it (:func:`discrete_generalized_plant`), and
SLICOT's SB10DD computes the discrete central controller at each level of the same gamma search
as the continuous synthesis (:func:`hinf_controller.synthesis.search_gamma`): the cheap test is
SB10DD, a closed-loop spectral radius below 1 and the AB13DD norm within gamma; the accepted
level is then verified by both norm methods (:func:`hinf_controller.norms.verified_hinf_norm`).

Selected by ``ControllerConfig.synthesis_domain = "discrete"`` in the design pipeline
(:func:`hinf_controller.design.design_controller`), hence by the controller node's
``synthesis_domain`` parameter and the experiment files.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import control as ct
import numpy as np
import slycot

from hinf_controller.config import ControllerConfig
from hinf_controller.generalized_plant import GeneralizedPlant
from hinf_controller.norms import NormCheck, NormMismatchError, hinf_norm_ab13dd, verified_hinf_norm
from hinf_controller.synthesis import (
    GammaTrial,
    SynthesisError,
    closed_loop,
    search_gamma,
    slicot_reason,
)
from inverter_plant.computation_delay import ComputationDelay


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
    With ``design_load_resistance`` set, the plant is taken at that load instead of its own.
    With ``uncertainty_weight`` set (``Wdel``), an exogenous input ``w_del`` is added to the
    applied control and a regulated output ``z_del = Wdel u_command`` is appended, so the
    closed loop's norm bounds ``Wdel T_i`` as well (input multiplicative uncertainty).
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
    if config.design_load_resistance > 0:  # designed at another load (e.g. an open circuit)
        load = {"load_resistance": config.design_load_resistance}
        model = config.replace(plant_parameters={**config.plant_parameters, **load}).plant_model()
    weights = config.weights()
    sys_d = ct.c2d(model.system, ts, "zoh")
    # The physical plant has an input and an output both named v_inv, and interconnect joins
    # equal names: inside the interconnection the command is "u_command".
    control_input = model.control_inputs[0]
    delay = config.computation_delay_samples
    uncertain = weights.uncertainty is not None
    plant = ct.ss(
        sys_d.A,
        sys_d.B,
        sys_d.C,
        sys_d.D,
        ts,
        inputs=["u_plant" if uncertain else "u_applied", *model.exogenous_inputs],
        outputs=list(model.output_names),
        name="G",
    )
    blocks = [plant]
    line = ComputationDelay(delay).statespace(ts)
    blocks.append(
        ct.ss(
            *(line.A, line.B, line.C, line.D),
            ts,
            inputs="u_command",
            outputs="u_applied",
            name="delay",
        )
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
    regulated = ["z_s", "z_u"]
    if uncertain:  # u_plant = u_applied + w_del, z_del = Wdel u_command
        blocks += [
            ct.summing_junction(inputs=["u_applied", "w_del"], output="u_plant", dt=ts),
            tustin(weights.uncertainty.tf, "u_command", "z_del", "Wdel"),
        ]
        exogenous.append("w_del")
        regulated.append("z_del")
    interconnected = ct.interconnect(
        blocks,
        inplist=exogenous + ["u_command"],
        outlist=regulated + [f"y_{m}" for m in measurements],
        inputs=exogenous + [control_input],
        outputs=regulated + measurements,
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
        regulated=tuple(regulated),
        measurements=tuple(measurements),
        noise_weight=float(config.noise_weight),
        plant=model,
        weights=weights,
    )


def _discrete_level(gp: GeneralizedPlant, options: DiscreteSynthesisOptions):
    """SB10DD's controller at a level: spectral radius and AB13DD (cheap), both norms (full)."""
    sys = gp.system
    ts = float(sys.dt)
    n, m, p = sys.nstates, sys.ninputs, sys.noutputs

    def level(gamma: float, verify: bool):
        try:
            _, Ak, Bk, Ck, Dk, _, _, _ = slycot.sb10dd(
                n, m, p, gp.n_controls, gp.n_measurements, gamma, sys.A, sys.B, sys.C, sys.D
            )
        except slycot.exceptions.SlycotError as exc:
            return GammaTrial(gamma, False, f"SB10DD: {slicot_reason(exc, 200)}"), None
        controller = ct.ss(
            Ak, Bk, Ck, Dk, ts, inputs=list(gp.measurements), outputs=list(gp.controls), name="Kd"
        )
        cl = closed_loop(gp, controller)
        radius = float(np.max(np.abs(np.linalg.eigvals(cl.A)))) if cl.nstates else 0.0
        if radius >= 1.0:
            reason = f"closed loop unstable (spectral radius {radius:.6g})"
            return GammaTrial(gamma, False, reason), None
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
            reason = f"closed-loop norm {value:.6g} exceeds gamma"
            return GammaTrial(gamma, False, reason, value), None
        reason = "verified" if verify else "AB13DD norm within gamma (sweep not run)"
        return GammaTrial(gamma, verify, reason, value), (controller, cl, norm)

    return level


def discrete_synthesis(
    gp: GeneralizedPlant,
    seed_gamma: float | None = None,
    options: DiscreteSynthesisOptions | None = None,
) -> DiscreteSynthesisResult:
    """Discrete H-infinity synthesis (SLICOT SB10DD) with a verified gamma.

    :func:`hinf_controller.synthesis.search_gamma` on SB10DD's central controller: the bracket
    starts at ``seed_gamma`` (a neighbour's gamma) and doubles or halves, the bisection uses the
    cheap test (SB10DD, closed-loop spectral radius, AB13DD norm within gamma), the accepted
    level is verified with both norm methods and moved up by ``2 gamma_rtol`` while that fails.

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
        When the plant is not discrete, ``D12``/``D21`` lack rank, or no level verifies within
        ``max_iterations``.

    Examples
    --------
    >>> config = ControllerConfig(synthesis_domain="discrete")
    >>> result = discrete_synthesis(discrete_generalized_plant(config))
    >>> bool(result.norm.value <= result.gamma * 1.01)
    True
    >>> bool(np.max(np.abs(np.linalg.eigvals(result.closed_loop.A))) < 1)
    True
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
    seeded = seed_gamma is not None and math.isfinite(seed_gamma) and seed_gamma > 0
    gamma, (controller, cl, norm), trials = search_gamma(
        _discrete_level(gp, options),
        float(seed_gamma) if seeded else options.initial_gamma,
        gamma_rtol=options.gamma_rtol,
        max_iterations=options.max_iterations,
        bracket_factor=2.0,
        gallop=False,
        refine=False,
        label="discrete controller",
    )
    return DiscreteSynthesisResult(
        controller=controller,
        gamma=gamma,
        norm=norm,
        closed_loop=cl,
        trials=tuple(trials),
        generalized_plant=gp,
        elapsed=time.perf_counter() - start,
    )
