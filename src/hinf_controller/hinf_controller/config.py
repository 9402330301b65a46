"""The controller's configuration, validated in one place.

Everything a controller design depends on is one frozen :class:`ControllerConfig`: the law,
the plant it is designed for, the weights (as the text a user types), the synthesis and
discretization options. The ROS node maps its parameters onto it; the experiment files and the
commands build it from a mapping. A bad value is refused here, with the field and the reason,
before anything is built.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

from hinf_controller.operating_set import OperatingSet, OperatingSetError
from hinf_controller.weights import Weight, WeightError, parse_weight
from inverter_plant.config import parameter_class
from inverter_plant.models import PLANT_KINDS, make_plant
from inverter_plant.parameters import LclParameters

if TYPE_CHECKING:
    from hinf_controller.generalized_plant import ProblemWeights

LAWS = ("hinf", "icov", "pi")
FORMULATIONS = ("physical", "paper")
DISCRETIZATIONS = ("tustin", "zoh")
SYNTHESIS_DOMAINS = ("continuous", "discrete")
#: The gains of a tuned ICOV law (``icov_gains``); ``inner_integral_gain`` is optional (PI).
ICOV_GAIN_NAMES = (
    "inner_gain",
    "inner_integral_gain",
    "outer_gain",
    "resonant_gain",
    "resonant_bandwidth",
)


class ConfigError(ValueError):
    """A configuration value that cannot be used, naming the field and the reason."""


def plant_parameters(kind: str, overrides: dict[str, Any] | None = None):
    """The plant parameter object of a plant kind, with overrides applied and validated."""
    return parameter_class(kind).from_mapping(dict(overrides or {}))


def weight_constants(parameters) -> dict[str, float]:
    """Named constants a weight's text may use: ``w_r`` always, ``w_lc``, ``w_res`` for LCL."""
    if isinstance(parameters, LclParameters):
        return {
            "w_r": parameters.omega_r,
            "w_lc": parameters.omega_lc,
            "w_res": parameters.omega_res,
        }
    return {"w_r": 2 * math.pi * 60.0}


@dataclass(frozen=True)
class ControllerConfig:
    """What a controller design is made from.

    Attributes
    ----------
    law : str
        ``hinf`` (weighting-function synthesis), ``icov`` (classical inner P, outer PR; the
        grid-forming plant only) or ``pi`` (inverse-based PI; the L filter only).
    plant : str
        One of :data:`inverter_plant.models.PLANT_KINDS`.
    formulation : str
        Grid-forming control input: ``physical`` (``u = v_inv``) or ``paper``
        (``u := v_inv - v``).
    plant_parameters : dict
        Overrides of the plant's default parameters.
    sensitivity_weight, control_weight, disturbance_weight : str
        ``Ws``, ``Wu``, ``Wd`` as text (see :func:`hinf_controller.weights.parse_weight`).
    noise_weight : float
        Gain of the sensor-noise inputs of the generalized plant (0: none).
    gamma_backoff : float
        First gamma verified, relative to the largest level whose central controller does not
        stabilize (continuous synthesis).
    gamma_search_start : float
        Where the synthesis's gamma search starts (continuous: a bracket of
        :data:`hinf_controller.design.SEEDED_BRACKET_FACTOR` around it; discrete: doubled or
        halved from it): a sweep starts each point at its neighbour's gamma, and a point's
        controller is made again exactly only from the same start. 0 (default): a cold
        search. Either way the search ends within its tolerance of the optimal gamma, not at
        the same bits (measured near the study's boundaries: 0.2-0.4 % apart).
    synthesis_domain : str
        ``continuous``: H-infinity synthesis in continuous time, discretized afterwards (the
        computation delay is only checked); ``discrete``: SB10DD synthesis at the control rate
        with the computation delay in the model
        (:mod:`hinf_controller.discrete_synthesis`; ``hinf`` on the grid-forming plant, with a
        nonzero ``noise_weight``). ``discretization``, ``reduction_order`` and
        ``fast_mode_limit`` apply to the continuous domain only.
    synthesis_timeout : float
        Seconds a synthesis may take before it is stopped.
    discretization : str
        ``tustin`` or ``zoh``.
    reduction_order : int
        Balanced-truncation order of the controller; 0 keeps the full order.
    fast_mode_limit : float
        Controller modes faster than this (rad/s) are residualized before discretization;
        0 means the sampling frequency ``2 pi / Ts``.
    computation_delay_samples : int
        Samples between measuring and applying the control (1 for a DSP that updates the PWM at
        the next period); used by the discrete stability check and the plant.
    design_load_resistance : float
        Load (ohm) of the plant the discrete H-infinity synthesis is built on, in place of the
        plant's ``load_resistance`` (1e9 stands for an open circuit, the least damped load);
        0 (default): the plant's own load. The analysis, the stability check and the runs keep
        the plant's load.
    uncertainty_weight : str
        ``Wdel``, an input multiplicative uncertainty weight of the discrete synthesis (text, as
        the other weights): the generalized plant gains an input added to the applied control
        and an output ``Wdel`` times the commanded control, so the synthesis also bounds
        ``Wdel T_i`` (``T_i`` the complementary sensitivity at the plant input), the
        small-gain condition for the plants ``G (1 + Wdel Delta)``; empty (default): none.
    operating_set : OperatingSet
        Tolerances, load and delay ranges the robustness analysis covers (a mapping of its
        fields is accepted and validated by :class:`hinf_controller.operating_set.OperatingSet`).
    pi_bandwidth : float
        Target bandwidth of the PI design, rad/s.
    icov_omega_i, icov_omega_v : float
        Target bandwidths of the classical ICOV design, rad/s.
    icov_gains : str
        The gains of a tuned ICOV law (:func:`hinf_controller.structured.icov_controller`) as
        ``name=value`` pairs separated by commas (:data:`ICOV_GAIN_NAMES`; with
        ``inner_integral_gain`` the inner law is PI; in the paper formulation the capacitor
        voltage is fed forward), used instead of ``icov_omega_i``/``icov_omega_v``; empty: the
        ICOV law is designed from those bandwidths.
    """

    law: str = "hinf"
    plant: str = "grid_forming"
    formulation: str = "physical"
    plant_parameters: dict[str, Any] = field(default_factory=dict)
    sensitivity_weight: str = (
        "50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)"
        "*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
    )
    control_weight: str = "0.01*(s/100+1)/(s/1e6+1)"
    disturbance_weight: str = "1/(s/3147+1)"
    noise_weight: float = 1e-5
    gamma_backoff: float = 1.01
    gamma_search_start: float = 0.0
    synthesis_domain: str = "continuous"
    synthesis_timeout: float = 120.0
    discretization: str = "tustin"
    reduction_order: int = 0
    fast_mode_limit: float = 0.0
    computation_delay_samples: int = 1
    design_load_resistance: float = 0.0
    uncertainty_weight: str = ""
    operating_set: OperatingSet = field(default_factory=OperatingSet)
    pi_bandwidth: float = 2 * math.pi * 100
    icov_omega_i: float = 2 * math.pi * 2000
    icov_omega_v: float = 2 * math.pi * 200
    icov_gains: str = ""

    def __post_init__(self):
        def fail(name, reason):
            raise ConfigError(f"{name}: {reason}")

        if self.icov_gains != "":
            if self.law != "icov":
                fail("icov_gains", f"is for law icov only, got law {self.law!r}")
            self.tuned_icov_gains()  # raises ConfigError naming the gain

        if self.law not in LAWS:
            fail("law", f"must be one of {', '.join(LAWS)}, got {self.law!r}")
        if self.plant not in PLANT_KINDS:
            fail("plant", f"must be one of {', '.join(PLANT_KINDS)}, got {self.plant!r}")
        if self.formulation not in FORMULATIONS:
            fail("formulation", f"must be one of {', '.join(FORMULATIONS)}")
        if self.discretization not in DISCRETIZATIONS:
            fail("discretization", f"must be one of {', '.join(DISCRETIZATIONS)}")
        if self.synthesis_domain not in SYNTHESIS_DOMAINS:
            fail(
                "synthesis_domain",
                f"must be one of {', '.join(SYNTHESIS_DOMAINS)}, got {self.synthesis_domain!r}",
            )
        if not isinstance(self.uncertainty_weight, str):
            fail("uncertainty_weight", f"must be text, got {self.uncertainty_weight!r}")
        if self.synthesis_domain == "discrete":
            if self.law != "hinf":
                fail("synthesis_domain", "discrete synthesis is for law hinf only")
            if self.plant != "grid_forming":
                fail("synthesis_domain", "discrete synthesis is built for the grid_forming plant")
            if not (isinstance(self.noise_weight, int | float) and self.noise_weight > 0):
                fail("synthesis_domain", "discrete synthesis needs noise_weight > 0")
        else:
            if self.design_load_resistance:
                fail("design_load_resistance", "applies to synthesis_domain discrete only")
            if self.uncertainty_weight != "":
                fail("uncertainty_weight", "applies to synthesis_domain discrete only")
        if self.law == "pi" and self.plant != "l_filter":
            fail("law", "the inverse-based PI is designed for the l_filter plant only")
        if self.law == "icov" and self.plant != "grid_forming":
            fail("law", "the classical ICOV design is for the grid_forming plant only")

        def number(value) -> bool:
            return (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
            )

        for name in (
            "noise_weight",
            "gamma_search_start",
            "fast_mode_limit",
            "design_load_resistance",
        ):
            value = getattr(self, name)
            if not (number(value) and value >= 0):
                fail(name, f"must be a finite number >= 0, got {value!r}")
        for name in ("synthesis_timeout", "pi_bandwidth", "icov_omega_i", "icov_omega_v"):
            value = getattr(self, name)
            if not (number(value) and value > 0):
                fail(name, f"must be a positive finite number, got {value!r}")
        if not (number(self.gamma_backoff) and self.gamma_backoff >= 1):
            fail("gamma_backoff", f"must be a number >= 1, got {self.gamma_backoff!r}")
        if not isinstance(self.plant_parameters, dict):
            fail("plant_parameters", f"must be a mapping, got {self.plant_parameters!r}")
        for name in ("reduction_order", "computation_delay_samples"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                fail(name, f"must be an integer >= 0, got {value!r}")
        try:
            # Frozen: store the validated object (experiment files and as_dict give a mapping).
            object.__setattr__(self, "operating_set", OperatingSet.from_mapping(self.operating_set))
        except (OperatingSetError, TypeError) as exc:
            raise ConfigError(str(exc)) from None
        try:
            parameters = plant_parameters(self.plant, self.plant_parameters)
        except ValueError as exc:
            fail("plant_parameters", str(exc))
        if self.law == "hinf":
            constants = weight_constants(parameters)
            for name, label in (
                ("sensitivity_weight", "Ws"),
                ("control_weight", "Wu"),
                ("disturbance_weight", "Wd"),
                ("uncertainty_weight", "Wdel"),
            ):
                if name == "uncertainty_weight" and self.uncertainty_weight == "":
                    continue
                try:
                    parse_weight(label, getattr(self, name), constants)
                except WeightError as exc:
                    fail(name, str(exc))

    @classmethod
    def from_mapping(cls, mapping: dict[str, Any]) -> ControllerConfig:
        """Build from a mapping (an experiment file, ROS parameters); unknown keys are refused.

        Raises
        ------
        ConfigError
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ConfigError(
                f"unknown controller setting(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        return cls(**mapping)

    def replace(self, **changes) -> ControllerConfig:
        """A validated copy with some fields changed."""
        return ControllerConfig.from_mapping({**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, Any]:
        """JSON-safe copy of every field."""
        return asdict(self)

    def tuned_icov_gains(self) -> dict[str, float]:
        """``icov_gains`` as a mapping ({} when empty).

        Raises
        ------
        ConfigError

        Examples
        --------
        >>> ControllerConfig(law="icov", icov_gains="inner_gain=9.5, outer_gain=0.01, "
        ...     "resonant_gain=500, resonant_bandwidth=0.4").tuned_icov_gains()["inner_gain"]
        9.5
        """
        if not isinstance(self.icov_gains, str):
            raise ConfigError(f"icov_gains: must be text, got {self.icov_gains!r}")
        gains: dict[str, float] = {}
        for item in filter(None, (part.strip() for part in self.icov_gains.split(","))):
            name, equals, value = (text.strip() for text in item.partition("="))
            if not equals or name not in ICOV_GAIN_NAMES:
                raise ConfigError(
                    f"icov_gains: {item!r} is not name=value with a name of "
                    f"{', '.join(ICOV_GAIN_NAMES)}"
                )
            try:
                number = float(value)
            except ValueError:
                raise ConfigError(f"icov_gains: {name}: not a number: {value!r}") from None
            if not (math.isfinite(number) and number > 0) or name in gains:
                raise ConfigError(f"icov_gains: {name}: must be given once, finite and > 0")
            gains[name] = number
        missing = [n for n in ICOV_GAIN_NAMES if n != "inner_integral_gain" and n not in gains]
        if gains and missing:
            raise ConfigError(f"icov_gains: missing {', '.join(missing)}")
        return gains

    @property
    def parameters(self):
        """The plant parameter object (validated)."""
        return plant_parameters(self.plant, self.plant_parameters)

    @property
    def sample_time(self) -> float:
        """Control period, s."""
        return self.parameters.sample_time

    def plant_model(self):
        """The plant model this controller is designed for."""
        return make_plant(self.plant, self.parameters, self.formulation)

    def weights(self) -> ProblemWeights:
        """The parsed weights."""
        constants = weight_constants(self.parameters)

        def parsed(label: str, text: str) -> Weight:
            return parse_weight(label, text, constants)

        label = "Ws" if self.plant == "grid_forming" else "Ws1"
        from hinf_controller.generalized_plant import ProblemWeights  # imports control

        return ProblemWeights(
            sensitivity=parsed(label, self.sensitivity_weight),
            control=parsed("Wu", self.control_weight),
            disturbance=parsed("Wd", self.disturbance_weight),
            uncertainty=(
                parsed("Wdel", self.uncertainty_weight) if self.uncertainty_weight else None
            ),
        )


#: ControllerConfig fields that are ROS parameters of their own (``plant_parameters`` and
#: ``operating_set`` are split into ``plant_parameters.<name>`` and ``operating_set.<name>``).
CONFIG_FIELDS = tuple(
    f.name for f in fields(ControllerConfig) if f.name not in ("plant_parameters", "operating_set")
)
