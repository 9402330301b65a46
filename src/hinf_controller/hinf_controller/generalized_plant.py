"""Generalized plants of the paper's weighting-function H-infinity problems.

Every problem of the paper has the same shape (its Fig. 3): the plant's error measurement is
weighted by the sensitivity weight ``Ws``, the inverter voltage by the control weight ``Wu``, the
disturbance enters through ``Wd``, the reference enters unweighted, and, where SLICOT needs it,
small weighted sensor noise is added to each measurement::

        w = [r, d, n_1 .. n_p]          z = [Ws e, Wu v_inv]
        u = control input               y = measurements + noise_weight * n

The generalized plant is assembled with :func:`control.interconnect` from the plant model and
the weights, so its inputs and outputs keep their names.
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from hinf_controller.weights import Weight
from inverter_plant.models import PlantModel


@dataclass(frozen=True)
class ProblemWeights:
    """The three weights of a problem, in the paper's notation.

    Attributes
    ----------
    sensitivity : Weight
        ``Ws`` (``Ws1`` in the current-control sections), on the error measurement.
    control : Weight
        ``Wu``, on the inverter voltage ``v_inv``. SLICOT needs its high-frequency gain to be
        nonzero (``D12`` of full column rank).
    disturbance : Weight
        ``Wd``, shaping the disturbance input (grid voltage or load current).
    uncertainty : Weight or None
        ``Wdel``, an input multiplicative uncertainty weight (the plant as
        ``G (1 + Wdel Delta)``; the discrete synthesis only), or None for none.
    """

    sensitivity: Weight
    control: Weight
    disturbance: Weight
    uncertainty: Weight | None = None

    def as_dict(self) -> dict[str, str]:
        """The weights as the text a user typed, keyed by their role."""
        texts = {
            "sensitivity": self.sensitivity.text,
            "control": self.control.text,
            "disturbance": self.disturbance.text,
        }
        if self.uncertainty is not None:
            texts["uncertainty"] = self.uncertainty.text
        return texts


@dataclass(frozen=True)
class GeneralizedPlant:
    """A partitioned plant ready for H-infinity synthesis.

    Attributes
    ----------
    system : control.StateSpace
        Inputs ``exogenous + controls``, outputs ``regulated + measurements``.
    exogenous, controls, regulated, measurements : tuple of str
        The names of each partition, in order.
    noise_weight : float
        Gain of each sensor-noise input (0 when the problem needs none).
    plant : PlantModel
        The plant the problem was built from.
    weights : ProblemWeights
        The weights the problem was built from.
    """

    system: ct.StateSpace
    exogenous: tuple[str, ...]
    controls: tuple[str, ...]
    regulated: tuple[str, ...]
    measurements: tuple[str, ...]
    noise_weight: float
    plant: PlantModel
    weights: ProblemWeights

    @property
    def n_measurements(self) -> int:
        """Number of controller inputs."""
        return len(self.measurements)

    @property
    def n_controls(self) -> int:
        """Number of controller outputs."""
        return len(self.controls)

    def partition(self) -> dict[str, np.ndarray]:
        """The state-space blocks ``A, B1, B2, C1, C2, D11, D12, D21, D22``."""
        sys = self.system
        m1 = len(self.exogenous)
        p1 = len(self.regulated)
        return {
            "A": sys.A,
            "B1": sys.B[:, :m1],
            "B2": sys.B[:, m1:],
            "C1": sys.C[:p1],
            "C2": sys.C[p1:],
            "D11": sys.D[:p1, :m1],
            "D12": sys.D[:p1, m1:],
            "D21": sys.D[p1:, :m1],
            "D22": sys.D[p1:, m1:],
        }


def build_generalized_plant(
    plant: PlantModel, weights: ProblemWeights, noise_weight: float = 0.0
) -> GeneralizedPlant:
    """Build the weighted generalized plant of a problem.

    Parameters
    ----------
    plant : PlantModel
        The plant. Its first exogenous input is the reference, its second the disturbance, its
        first measurement the tracking error, and it has an output ``v_inv``.
    weights : ProblemWeights
        ``Ws`` on the error, ``Wu`` on ``v_inv``, ``Wd`` on the disturbance.
    noise_weight : float, optional
        Gain of a sensor-noise input added to every measurement. Zero adds none. SB10AD needs
        ``D21`` of full row rank, so a plant with more measurements than exogenous inputs that
        reach them (the grid-forming problem: three measurements) needs it.

    Returns
    -------
    GeneralizedPlant

    Raises
    ------
    ValueError
        If ``noise_weight`` is negative or not finite, or `weights` has an uncertainty weight
        (:func:`hinf_controller.discrete_synthesis.discrete_generalized_plant` builds that).

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> from hinf_controller.weights import parse_weight
    >>> w = ProblemWeights(parse_weight("Ws1", "(s/2+628)/(s+0.628)"),
    ...                    parse_weight("Wu", "1e-3"), parse_weight("Wd", "1/120"))
    >>> gp = build_generalized_plant(l_filter_plant(LFilterParameters()), w)
    >>> gp.system.ninputs, gp.system.noutputs
    (3, 3)
    """
    if not np.isfinite(noise_weight) or noise_weight < 0:
        raise ValueError(f"noise_weight must be a finite number >= 0, got {noise_weight!r}")
    if weights.uncertainty is not None:
        raise ValueError("the uncertainty weight is built into the discrete generalized plant only")
    reference, disturbance = plant.exogenous_inputs[:2]
    error = plant.measurements[0]
    # The physical plant has an input and an output both named v_inv; interconnect joins
    # equal names, so the control input gets its own name inside the interconnection.
    controls = list(plant.control_inputs)
    internal_controls = [f"{c}_command" for c in controls]
    exogenous_inputs = list(plant.exogenous_inputs)
    sys = plant.system
    renamed = ct.ss(
        sys.A,
        sys.B,
        sys.C,
        sys.D,
        inputs=internal_controls + exogenous_inputs,
        outputs=list(plant.output_names),
        states=list(plant.state_names),
        name="G",
    )
    blocks = [
        renamed,
        ct.ss(weights.sensitivity.tf, inputs=error, outputs="z_s", name="Ws"),
        ct.ss(weights.control.tf, inputs="v_inv", outputs="z_u", name="Wu"),
        ct.ss(weights.disturbance.tf, inputs="d", outputs=disturbance, name="Wd"),
    ]
    exogenous = [reference, "d"]
    if noise_weight > 0:
        noise_inputs = [f"n_{m}" for m in plant.measurements]
        blocks.append(
            ct.ss(
                [],
                [],
                [],
                noise_weight * np.eye(len(noise_inputs)),
                inputs=noise_inputs,
                outputs=[f"noise_{m}" for m in plant.measurements],
                name="noise",
            )
        )
        for m in plant.measurements:
            blocks.append(
                ct.summing_junction(inputs=[m, f"noise_{m}"], output=f"y_{m}", name=f"sum_{m}")
            )
        measured = [f"y_{m}" for m in plant.measurements]
        exogenous += noise_inputs
    else:
        measured = list(plant.measurements)
    interconnected = ct.interconnect(
        blocks,
        inplist=exogenous + internal_controls,
        outlist=["z_s", "z_u"] + measured,
        inputs=exogenous + controls,
        outputs=["z_s", "z_u"] + measured,
        name="P",
        check_unused=False,  # plant outputs such as v or i_g are not needed by every problem
    )
    # A plain StateSpace (not the interconnection object with its subsystems).
    system = ct.ss(
        interconnected.A,
        interconnected.B,
        interconnected.C,
        interconnected.D,
        inputs=interconnected.input_labels,
        outputs=interconnected.output_labels,
        states=interconnected.state_labels,
        name="P",
    )
    return GeneralizedPlant(
        system=system,
        exogenous=tuple(exogenous),
        controls=tuple(controls),
        regulated=("z_s", "z_u"),
        measurements=tuple(plant.measurements),
        noise_weight=float(noise_weight),
        plant=plant,
        weights=weights,
    )
