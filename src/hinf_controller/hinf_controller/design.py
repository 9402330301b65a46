"""From a configuration to a digital controller, with the evidence that it works.

:func:`design_controller` runs the whole chain for any law: the continuous controller (verified
H-infinity synthesis, inverse-based PI, or classical ICOV), its ICOV reading on the
grid-forming plant, continuous closed-loop stability against the plant, discretization at the
control rate, and discrete closed-loop stability with the computation delay. With
``synthesis_domain = "discrete"`` the H-infinity controller is synthesized at the control rate
with the delay in the model (:mod:`hinf_controller.discrete_synthesis`) and only the discrete
stability check follows.
:func:`design_controller_guarded` runs the same chain in a child process with the configured
time limit, which is how the node and the commands call it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import control as ct
import numpy as np

from hinf_controller.classical import classical_icov, pi_inverse_based
from hinf_controller.config import ControllerConfig
from hinf_controller.discrete_controller import DiscreteController
from hinf_controller.discrete_loop import discrete_stability
from hinf_controller.discrete_synthesis import (
    DiscreteSynthesisResult,
    discrete_generalized_plant,
    discrete_synthesis,
)
from hinf_controller.discretization import DiscretizationReport, discretize_controller
from hinf_controller.generalized_plant import build_generalized_plant
from hinf_controller.guard import register_statespace_pickling
from hinf_controller.icov import IcovAnalysis, analyze_icov
from hinf_controller.synthesis import SynthesisOptions, SynthesisResult, synthesize
from inverter_plant.serialization import json_safe

register_statespace_pickling()  # designs are cached and sent between processes

#: The continuous gamma search's bracket around a given ``gamma_search_start`` (a neighbour's
#: gamma is close: 2, the cold bracket, would waste syntheses).
SEEDED_BRACKET_FACTOR = 1.05


class DesignError(RuntimeError):
    """A design that could not be completed, with the reason."""


@dataclass(frozen=True)
class ControllerDesign:
    """A controller ready to run, and what is known about it.

    Attributes
    ----------
    config : ControllerConfig
    continuous : control.StateSpace or None
        ``u = K y`` on the plant's measurements; None for a discrete-time synthesis.
    discrete : control.StateSpace
        The sampled controller: what runs at the control period.
    discretization : DiscretizationReport or None
        None for a discrete-time synthesis.
    synthesis : SynthesisResult, DiscreteSynthesisResult or None
        For ``law == "hinf"`` (the discrete one for ``synthesis_domain == "discrete"``).
    icov : IcovAnalysis or None
        For continuous controllers of the grid-forming plant.
    continuous_poles : numpy.ndarray or None
        Poles of the continuous plant-controller loop; None for a discrete-time synthesis.
    discrete_stable : bool
        The discrete loop, with the computation delay, is stable.
    discrete_spectral_radius : float
    """

    config: ControllerConfig
    continuous: ct.StateSpace | None
    discrete: ct.StateSpace
    discretization: DiscretizationReport | None
    synthesis: SynthesisResult | DiscreteSynthesisResult | None
    icov: IcovAnalysis | None
    continuous_poles: np.ndarray | None
    discrete_stable: bool
    discrete_spectral_radius: float

    @property
    def continuous_stable(self) -> bool | None:
        """The continuous plant-controller loop is stable (None: there is no continuous one)."""
        if self.continuous_poles is None:
            return None
        return bool(np.all(self.continuous_poles.real < 0))

    def discrete_controller(self) -> DiscreteController:
        """A fresh per-sample implementation of the discrete controller."""
        return DiscreteController.from_statespace(self.discrete)

    def summary(self) -> dict:
        """Figures of the design, strict-JSON safe (non-finite values are None)."""
        summary = {
            "law": self.config.law,
            "plant": self.config.plant,
            "formulation": self.config.formulation,
            "synthesis_domain": self.config.synthesis_domain,
            "controller_order": int((self.continuous or self.discrete).nstates),
            "discrete_order": int(self.discrete.nstates),
            "discretization": self.discretization and self.discretization.summary(),
            "continuous_stable": self.continuous_stable,
            "discrete_stable": self.discrete_stable,
            "discrete_spectral_radius": self.discrete_spectral_radius,
            "computation_delay_samples": self.config.computation_delay_samples,
            "sample_time": self.config.sample_time,
        }
        if self.synthesis is not None:
            summary.update(self.synthesis.summary())
        if self.icov is not None:
            summary.update(self.icov.summary())
        return json_safe(summary)


def plant_loop(config: ControllerConfig) -> ct.StateSpace:
    """The plant from its control input to its measurements (exogenous inputs removed)."""
    model = config.plant_model()
    n_controls = len(model.control_inputs)
    n_measurements = len(model.measurements)
    sys = model.system
    return ct.ss(
        sys.A,
        sys.B[:, :n_controls],
        sys.C[:n_measurements],
        sys.D[:n_measurements, :n_controls],
        inputs=list(model.control_inputs),
        outputs=list(model.measurements),
    )


def loop_poles(plant: ct.StateSpace, controller: ct.StateSpace) -> np.ndarray:
    """Poles of a plant (control -> measurements, no feedthrough) with ``u = K y``."""
    A = np.block(
        [
            [plant.A + plant.B @ controller.D @ plant.C, plant.B @ controller.C],
            [controller.B @ plant.C, controller.A],
        ]
    )
    return np.linalg.eigvals(A)


def continuous_controller(
    config: ControllerConfig,
) -> tuple[ct.StateSpace, SynthesisResult | None]:
    """The continuous controller of a configuration, and its synthesis evidence if H-inf."""
    parameters = config.parameters
    model = config.plant_model()
    if config.law == "pi":
        return pi_inverse_based(
            parameters.inductance, parameters.resistance, config.pi_bandwidth
        ), None
    if config.law == "icov" and config.icov_gains:
        from hinf_controller.structured import IcovStructure, icov_controller

        gains = config.tuned_icov_gains()
        structure = IcovStructure(
            inner="PI" if "inner_integral_gain" in gains else "P",
            voltage_feedforward=config.formulation == "paper",
            grid_frequency=parameters.omega_r,
        )
        return icov_controller(structure, gains, model.control_inputs[0]), None
    if config.law == "icov":
        controller = classical_icov(
            parameters.inverter_inductance,
            parameters.capacitance,
            config.icov_omega_i,
            config.icov_omega_v,
            parameters.omega_r,
            control_input=model.control_inputs[0],
        )
        return controller, None
    gp = build_generalized_plant(model, config.weights(), config.noise_weight)
    result = synthesize(gp, synthesis_options(config))
    return result.controller, result


def synthesis_options(config: ControllerConfig) -> SynthesisOptions:
    """The continuous synthesis's options of a configuration: its backoff, SB10AD's estimate
    (reported beside the verified gamma: Table II, the report page) and, given
    ``gamma_search_start``, a bracket of `SEEDED_BRACKET_FACTOR` around it."""
    options = SynthesisOptions(backoff=config.gamma_backoff, sb10ad_estimate=True)
    if config.gamma_search_start > 0:
        options = replace(
            options,
            initial_gamma=config.gamma_search_start,
            bracket_factor=SEEDED_BRACKET_FACTOR,
        )
    return options


def design_controller(config: ControllerConfig) -> ControllerDesign:
    """Design, verify and discretize the controller a configuration describes.

    Parameters
    ----------
    config : ControllerConfig
        Its ``gamma_search_start`` is where the gamma search starts (0: cold).

    Returns
    -------
    ControllerDesign

    Raises
    ------
    hinf_controller.synthesis.SynthesisError
        When the H-infinity synthesis fails.
    """
    if config.law == "hinf" and config.synthesis_domain == "discrete":
        return discrete_design(config)
    controller, synthesis = continuous_controller(config)
    return sampled_design(config, controller, synthesis)


def discrete_design(config: ControllerConfig) -> ControllerDesign:
    """The H-infinity controller synthesized at the control rate, with the delay in the model,
    and the discrete loop's stability checked on the plant alone (as for any other design).

    Parameters
    ----------
    config : ControllerConfig
        ``law == "hinf"``, grid-forming; its ``gamma_search_start`` (0: cold) is where the
        gamma search starts.

    Returns
    -------
    ControllerDesign
        ``continuous``, ``discretization``, ``icov`` and ``continuous_poles`` are None.
    """
    seed = config.gamma_search_start or None
    result = discrete_synthesis(discrete_generalized_plant(config), seed)
    plant_d = ct.c2d(plant_loop(config), config.sample_time, "zoh")
    stable, radius = discrete_stability(
        plant_d, result.controller, config.computation_delay_samples
    )
    return ControllerDesign(
        config=config,
        continuous=None,
        discrete=result.controller,
        discretization=None,
        synthesis=result,
        icov=None,
        continuous_poles=None,
        discrete_stable=bool(stable),
        discrete_spectral_radius=float(radius),
    )


def sampled_design(
    config: ControllerConfig,
    controller: ct.StateSpace,
    synthesis: SynthesisResult | None = None,
) -> ControllerDesign:
    """The chain after the continuous controller: ICOV reading (grid-forming), continuous loop
    poles, discretization at the control rate, discrete stability with the computation delay.

    Parameters
    ----------
    config : ControllerConfig
    controller : control.StateSpace
        Continuous, ``u = K y`` on the plant's measurements.
    synthesis : SynthesisResult, optional
        The evidence of an H-infinity controller.

    Returns
    -------
    ControllerDesign
    """
    poles = loop_poles(plant_loop(config), controller)
    icov = None
    if config.plant == "grid_forming":
        parameters = config.parameters
        icov = analyze_icov(
            controller,
            parameters.inverter_inductance,
            parameters.inverter_resistance,
            parameters.capacitance,
        )
    sample_time = config.sample_time
    discrete, report = discretize_controller(
        controller,
        sample_time,
        method=config.discretization,
        fast_mode_limit=config.fast_mode_limit or None,
        reduction_order=config.reduction_order or None,
    )
    plant_d = ct.c2d(plant_loop(config), sample_time, "zoh")
    stable, radius = discrete_stability(plant_d, discrete, config.computation_delay_samples)
    return ControllerDesign(
        config=config,
        continuous=controller,
        discrete=discrete,
        discretization=report,
        synthesis=synthesis,
        icov=icov,
        continuous_poles=poles,
        discrete_stable=bool(stable),
        discrete_spectral_radius=float(radius),
    )


def design_controller_guarded(
    config: ControllerConfig, timeout: float | None = None
) -> ControllerDesign:
    """:func:`design_controller` in a child process, stopped after ``synthesis_timeout``.

    Raises
    ------
    DesignError
        With the reason: the child's error, or the time limit.
    """
    from hinf_controller.design_cache import run_design_guarded

    return run_design_guarded(design_controller, config, timeout)
