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
    """

    implementation: str = "averaged"
    modulation: str = "bipolar"
    switching_frequency_hz: float = 20e3
    record_waveform: bool = False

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
