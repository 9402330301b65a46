"""Which model of the inverter a run simulates: averaged or switched.

The paper's models differ by filter and by implementation (its Fig. 1 c, d). The averaged one
(:class:`inverter_plant.discrete_plant.DiscretePlant`) holds the commanded voltage over each control
period; the switched one (:class:`inverter_plant.switched.SwitchedPlant`) builds it from the DC
link with sine-triangle PWM and resolves the ripple that sets the current's THD. Both are
stepped through :class:`inverter_plant.sample_loop.SampleLoop` the same way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

from inverter_plant.pwm import MODULATIONS

if TYPE_CHECKING:
    from inverter_plant.discrete_plant import DiscretePlant
    from inverter_plant.models import PlantModel
    from inverter_plant.switched import SwitchedPlant

IMPLEMENTATIONS = ("averaged", "switched")
#: Non-linear loads a plant can carry (``none``: only the linear load of the model;
#: :mod:`inverter_plant.rectifier_load` models the other). Here, not there: checking a file
#: then loads no scipy (0.3 s of the command's start-up).
NONLINEAR_LOADS: tuple[str, ...] = ("none", "iec62040_rectifier")


@dataclass(frozen=True)
class PlantImplementation:
    """How the plant is simulated.

    Attributes
    ----------
    implementation : str
        ``averaged`` (default) or ``switched``.
    modulation : str
        Switched only: ``bipolar`` (+-Vdc) or ``unipolar`` (+Vdc/0/-Vdc).
    switching_frequency_hz : float
        Switched only: carrier frequency, an integer multiple of the control rate.
    record_waveform : bool
        Switched only: keep the ripple-resolved outputs (for THD).
    nonlinear_load : str
        ``none`` (default) or ``iec62040_rectifier``: the IEC 62040-3 reference non-linear
        load at the filter capacitor of the grid-forming plant
        (:mod:`inverter_plant.rectifier_load`), sized by the next three fields. A field of the
        implementation, not of the circuit values: the load makes the plant non-linear, so it
        decides how the plant is integrated (sub-steps instead of one ZOH step), and the one
        place that validates and builds the plant object is here.
    rectifier_rated_power : float
        Rated apparent power S the load is sized for, VA (required with the rectifier).
    rectifier_rated_voltage_rms : float
        Rated output voltage U, V rms (required with the rectifier).
    rectifier_frequency_hz : float
        Rated frequency f of the sizing, Hz.
    rectifier_substeps : int
        Sub-steps per control sample (each exact in its conduction mode).
    rectifier_diode_forward_voltage : float
        Forward drop of each diode, V (0: ideal diodes).
    """

    implementation: str = "averaged"
    modulation: str = "bipolar"
    switching_frequency_hz: float = 20e3
    record_waveform: bool = False
    nonlinear_load: str = "none"
    rectifier_rated_power: float = 0.0
    rectifier_rated_voltage_rms: float = 0.0
    rectifier_frequency_hz: float = 60.0
    rectifier_substeps: int = 16
    rectifier_diode_forward_voltage: float = 0.0

    def __post_init__(self):
        if self.implementation not in IMPLEMENTATIONS:
            raise ValueError(
                f"implementation must be one of {', '.join(IMPLEMENTATIONS)}, "
                f"got {self.implementation!r}"
            )
        if self.modulation not in MODULATIONS:
            raise ValueError(
                f"modulation must be one of {', '.join(MODULATIONS)}, got {self.modulation!r}"
            )
        frequency = self.switching_frequency_hz
        if not (isinstance(frequency, int | float) and math.isfinite(frequency) and frequency > 0):
            raise ValueError(f"switching_frequency_hz must be positive, got {frequency!r}")
        self._check_nonlinear_load()

    def _check_nonlinear_load(self) -> None:
        if self.nonlinear_load not in NONLINEAR_LOADS:
            raise ValueError(
                f"nonlinear_load must be one of {', '.join(NONLINEAR_LOADS)}, "
                f"got {self.nonlinear_load!r}"
            )
        if self.nonlinear_load == "none":
            return
        for name in ("rectifier_rated_power", "rectifier_rated_voltage_rms"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool)) or not (
                math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name} must be a positive number with {self.nonlinear_load}")
        frequency = self.rectifier_frequency_hz
        if not (isinstance(frequency, int | float) and math.isfinite(frequency) and frequency > 0):
            raise ValueError(f"rectifier_frequency_hz must be positive, got {frequency!r}")
        steps = self.rectifier_substeps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"rectifier_substeps must be a positive integer, got {steps!r}")
        drop = self.rectifier_diode_forward_voltage
        if not (isinstance(drop, int | float) and math.isfinite(drop) and drop >= 0):
            raise ValueError(f"rectifier_diode_forward_voltage must be >= 0 V, got {drop!r}")

    def rectifier_load(self):
        """The sized :class:`~inverter_plant.rectifier_load.RectifierLoad`, or None."""
        if self.nonlinear_load == "none":
            return None
        from inverter_plant.rectifier_load import RectifierLoad

        return RectifierLoad.iec62040(
            self.rectifier_rated_power,
            self.rectifier_rated_voltage_rms,
            self.rectifier_frequency_hz,
            self.rectifier_diode_forward_voltage,
        )

    @classmethod
    def from_mapping(cls, mapping: dict) -> PlantImplementation:
        """From an experiment's ``plant`` section or node parameters; unknown keys refused."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ValueError(
                f"unknown plant implementation setting(s) {', '.join(unknown)}; "
                f"known: {', '.join(sorted(known))}"
            )
        return cls(**mapping)

    def as_dict(self) -> dict:
        """JSON-safe copy."""
        return asdict(self)

    def build(
        self,
        model: PlantModel,
        sample_time: float,
        dc_link_voltage: float,
        computation_delay_samples: int = 1,
    ) -> DiscretePlant | SwitchedPlant:
        """The plant object for :class:`inverter_plant.sample_loop.SampleLoop`."""
        # Here, not at import: validating an experiment file builds no plant.
        from inverter_plant.discrete_plant import DiscretePlant
        from inverter_plant.switched import SwitchedPlant

        if self.nonlinear_load != "none":
            return self._build_with_load(
                model, sample_time, dc_link_voltage, computation_delay_samples
            )
        if self.implementation == "averaged":
            return DiscretePlant(model, sample_time, computation_delay_samples)
        return SwitchedPlant(
            model,
            sample_time,
            computation_delay_samples,
            dc_link_voltage=dc_link_voltage,
            modulation=self.modulation,
            switching_frequency_hz=self.switching_frequency_hz,
            record_waveform=self.record_waveform,
        )

    def _build_with_load(self, model, sample_time, dc_link_voltage, computation_delay_samples):
        from inverter_plant.rectifier_load import (
            RectifierLoadedPlant,
            RectifierLoadedSwitchedPlant,
            node_capacitance,
        )

        if model.name != "grid_forming":
            raise ValueError(
                f"nonlinear_load {self.nonlinear_load} needs the grid_forming plant (its filter "
                f"capacitor node), got {model.name}"
            )
        common = {
            "load": self.rectifier_load(),
            "node_capacitance": node_capacitance(model),
            "substeps": self.rectifier_substeps,
        }
        if self.implementation == "averaged":
            return RectifierLoadedPlant(model, sample_time, computation_delay_samples, **common)
        return RectifierLoadedSwitchedPlant(
            model,
            sample_time,
            computation_delay_samples,
            dc_link_voltage=dc_link_voltage,
            modulation=self.modulation,
            switching_frequency_hz=self.switching_frequency_hz,
            record_waveform=self.record_waveform,
            **common,
        )
