"""The IEC 62040-3 reference non-linear load: a diode bridge feeding a capacitor and a resistor.

The circuit (IEC 62040-3, Annex E, "Reference non-linear load"): a single-phase diode bridge,
on its AC side a series resistor ``Rs``, on its DC side a capacitor ``C_dc`` in parallel with a
resistor ``R1``. Connected to the filter capacitor node ``v`` of the grid-forming plant it draws
``i_rect`` from that node, ``C dv/dt = i_inv - i - i_rect``, with::

    conducting (|v| - 2 V_f > v_dc):  i_rect = sign(v) (|v| - 2 V_f - v_dc) / Rs
    otherwise:                        i_rect = 0
    C_dc dv_dc/dt = |i_rect| - v_dc / R1

Diodes are ideal switches with an optional forward drop ``V_f`` each (two conduct at a time;
:attr:`RectifierLoad.diode_forward_voltage`, 0 by default: ideal diodes).

Sizing (:meth:`RectifierLoad.iec62040`), for a rated output apparent power ``S`` (VA) at a
rated rms voltage ``U`` and frequency ``f`` (IEC 62040-3:2021 Annex E, as recalled for this
project; the rules were not re-checked against the text of the standard here):

* rectified voltage ``U_c = 1.22 U`` (the peak ``sqrt(2) U`` less the standard's allowances for
  the peak-voltage distortion, 8 %, the line drop, 4 %, and half the DC ripple, 2.5 %:
  ``sqrt(2) 0.92 0.96 0.975 = 1.218``);
* ``R1 = U_c^2 / (0.66 S)``: R1 dissipates 66 % of S at ``U_c`` (the rest of S is the power
  factor of the pulsed current, about 0.7, and the losses);
* ``Rs = 0.04 U^2 / S``: Rs dissipates 4 % of S;
* ``C_dc = 7.5 / (f R1)``: a 5 % peak-to-peak ripple of ``U_c``.

The piecewise-linear circuit is linear in each of its three conduction modes (off, positive,
negative), so the plant with the load is advanced exactly in each mode: the filter and the DC
capacitor as one state vector ``[x; v_dc]``, a fixed number of equal sub-steps per control
sample, the mode taken at the start of each sub-step (so the error comes only from a mode that
changes within a sub-step, O(sub-step)). :class:`RectifierLoadedPlant` is the averaged plant
(:class:`inverter_plant.discrete_plant.DiscretePlant`) with the load; the switched one
(:class:`RectifierLoadedSwitchedPlant`) splits the sub-steps further at the PWM switching
instants, so every piece has a constant bridge voltage.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from inverter_plant.discrete_plant import DiscretePlant, zoh_discretize
from inverter_plant.models import PlantModel
from inverter_plant.pwm import period_jumps
from inverter_plant.switched import SwitchedPlant

__all__ = [
    "RectifierLoad",
    "RectifierCoupling",
    "RectifierLoadedPlant",
    "RectifierLoadedSwitchedPlant",
    "rectifier_current",
    "node_capacitance",
]

#: IEC 62040-3 Annex E: rectified voltage over the rated rms voltage.
RECTIFIED_VOLTAGE_RATIO = 1.22
#: Shares of the rated apparent power dissipated in R1 (at U_c) and in Rs (at U).
R1_POWER_SHARE = 0.66
RS_POWER_SHARE = 0.04
#: ``C_dc = RIPPLE_CONSTANT / (f R1)``: 5 % peak-to-peak ripple.
RIPPLE_CONSTANT = 7.5
#: Bound on the cached sub-step matrices of pieces of other lengths (the switched plant).
_MAX_CACHE = 4096


def _positive(name: str, value: object, unit: str, allow_zero: bool = False) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value < 0.0
        or (value == 0.0 and not allow_zero)
    ):
        rule = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a {rule} finite number in {unit}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class RectifierLoad:
    """Circuit values of the reference non-linear load.

    Attributes
    ----------
    series_resistance : float
        ``Rs`` on the AC side, ohm.
    load_resistance : float
        ``R1`` across the DC capacitor, ohm.
    capacitance : float
        ``C_dc``, F.
    diode_forward_voltage : float
        Forward drop of one diode, V (0: ideal diodes).
    initial_dc_voltage : float
        ``v_dc`` at the start of a run, V. The sizing sets it to ``U_c``: the load is
        connected charged, as on a running UPS; an empty 2.8 mF capacitor would draw its
        inrush through Rs and trip the over-current protection at the first peak.

    Raises
    ------
    ValueError
        For a value that is not finite, or a resistance or capacitance that is not positive.

    Examples
    --------
    >>> load = RectifierLoad.iec62040(810.0, 180.0 / 2**0.5, 60.0)
    >>> round(load.series_resistance, 3), round(load.load_resistance, 2)
    (0.8, 45.1)
    >>> round(load.capacitance * 1e3, 3), round(load.initial_dc_voltage, 2)
    (2.771, 155.28)
    """

    series_resistance: float
    load_resistance: float
    capacitance: float
    diode_forward_voltage: float = 0.0
    initial_dc_voltage: float = 0.0

    def __post_init__(self) -> None:
        for name, unit in (
            ("series_resistance", "ohm"),
            ("load_resistance", "ohm"),
            ("capacitance", "F"),
        ):
            object.__setattr__(self, name, _positive(name, getattr(self, name), unit))
        for name in ("diode_forward_voltage", "initial_dc_voltage"):
            object.__setattr__(self, name, _positive(name, getattr(self, name), "V", True))

    @classmethod
    def iec62040(
        cls,
        rated_apparent_power: float,
        rated_voltage_rms: float,
        frequency_hz: float,
        diode_forward_voltage: float = 0.0,
    ) -> RectifierLoad:
        """The reference non-linear load sized for a rated output (see the module docstring).

        Parameters
        ----------
        rated_apparent_power : float
            ``S``, VA.
        rated_voltage_rms : float
            ``U``, V rms.
        frequency_hz : float
            ``f``, Hz.
        diode_forward_voltage : float, default 0
            Per diode, V.

        Returns
        -------
        RectifierLoad
            With ``initial_dc_voltage = U_c``.
        """
        power = _positive("rated_apparent_power", rated_apparent_power, "VA")
        voltage = _positive("rated_voltage_rms", rated_voltage_rms, "V")
        frequency = _positive("frequency_hz", frequency_hz, "Hz")
        rectified = RECTIFIED_VOLTAGE_RATIO * voltage
        r1 = rectified**2 / (R1_POWER_SHARE * power)
        return cls(
            series_resistance=RS_POWER_SHARE * voltage**2 / power,
            load_resistance=r1,
            capacitance=RIPPLE_CONSTANT / (frequency * r1),
            diode_forward_voltage=diode_forward_voltage,
            initial_dc_voltage=rectified,
        )

    def as_dict(self) -> dict:
        """JSON-safe copy."""
        return {
            "series_resistance": self.series_resistance,
            "load_resistance": self.load_resistance,
            "capacitance": self.capacitance,
            "diode_forward_voltage": self.diode_forward_voltage,
            "initial_dc_voltage": self.initial_dc_voltage,
        }


def rectifier_current(load: RectifierLoad, v: float, v_dc: float) -> float:
    """AC current the bridge draws at node voltage ``v`` and DC voltage ``v_dc``, A.

    Examples
    --------
    >>> load = RectifierLoad(1.0, 50.0, 1e-3)
    >>> rectifier_current(load, 170.0, 160.0), rectifier_current(load, -170.0, 160.0)
    (10.0, -10.0)
    >>> rectifier_current(load, 100.0, 160.0)
    0.0
    """
    drive = abs(v) - 2.0 * load.diode_forward_voltage - v_dc
    if drive <= 0.0:
        return 0.0
    return math.copysign(drive / load.series_resistance, v)


def _mode(load: RectifierLoad, v: float, v_dc: float) -> int:
    threshold = v_dc + 2.0 * load.diode_forward_voltage
    if v > threshold:
        return 1
    if -v > threshold:
        return -1
    return 0


class RectifierCoupling:
    """A linear plant and the rectifier at one of its capacitor nodes, advanced exactly per mode.

    The augmented state is ``[x; v_dc]``, the input ``z = [u; w; 1]`` (the 1 carries the diode
    drops). In mode ``s`` (0 off, +1 / -1 conducting), ``d[x; v_dc]/dt = A_s [x; v_dc] + B_s z``.

    Parameters
    ----------
    model : PlantModel
        A plant with a capacitor-voltage state ``node_state``.
    load : RectifierLoad
    node_state : str
        The state the bridge is connected to (``"v"`` of the grid-forming plant).
    node_capacitance : float
        Capacitance of that node, F.

    Raises
    ------
    ValueError
        If the model has no such state, or the capacitance is not positive.
    """

    def __init__(
        self, model: PlantModel, load: RectifierLoad, node_state: str, node_capacitance: float
    ) -> None:
        if node_state not in model.state_names:
            raise ValueError(
                f"{model.name}: no state {node_state!r} to connect the rectifier to; states "
                f"are {model.state_names}"
            )
        self.load = load
        self.node = model.state_index(node_state)
        capacitance = _positive("node_capacitance", node_capacitance, "F")
        n = model.n_states
        self.n_states = n
        a = np.asarray(model.matrices.A, dtype=float)
        b = np.asarray(model.matrices.B, dtype=float)
        rs, r1, c_dc = load.series_resistance, load.load_resistance, load.capacitance
        drop = 2.0 * load.diode_forward_voltage
        self._matrices = {}
        for s in (0, 1, -1):
            a_s = np.zeros((n + 1, n + 1))
            a_s[:n, :n] = a
            a_s[n, n] = -1.0 / (r1 * c_dc)
            b_s = np.zeros((n + 1, b.shape[1] + 1))
            b_s[:n, :-1] = b
            if s:
                # i_rect = (v - s (v_dc + drop)) / Rs leaves the node; |i_rect| charges C_dc.
                e = self.node
                a_s[e, e] -= 1.0 / (capacitance * rs)
                a_s[e, n] += s / (capacitance * rs)
                a_s[n, e] += s / (rs * c_dc)
                a_s[n, n] -= 1.0 / (rs * c_dc)
                b_s[e, -1] = s * drop / (capacitance * rs)
                b_s[n, -1] = -drop / (rs * c_dc)
            self._matrices[s] = (a_s, b_s)
        self._cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}

    def propagator(self, mode: int, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi, Gamma)`` of mode ``mode`` over ``duration`` s (exact, cached)."""
        key = (mode, duration)
        cached = self._cache.get(key)
        if cached is None:
            if len(self._cache) >= _MAX_CACHE:
                self._cache.clear()
            a_s, b_s = self._matrices[mode]
            cached = zoh_discretize(a_s, b_s, duration)
            self._cache[key] = cached
        return cached

    def mode(self, augmented: np.ndarray) -> int:
        """Conduction mode at an augmented state."""
        return _mode(self.load, float(augmented[self.node]), float(augmented[self.n_states]))

    def advance(self, augmented: np.ndarray, z: np.ndarray, duration: float) -> np.ndarray:
        """One piece: the mode at its start, held over ``duration``."""
        phi, gamma = self.propagator(self.mode(augmented), duration)
        return phi @ augmented + gamma @ z

    def current(self, augmented: np.ndarray) -> float:
        """``i_rect`` at an augmented state, A."""
        return rectifier_current(
            self.load, float(augmented[self.node]), float(augmented[self.n_states])
        )


def node_capacitance(model: PlantModel, node_state: str = "v", feed: str = "i_inv") -> float:
    """The capacitance at a capacitor node, F, read from the model: ``dv/dt = i_feed / C + ...``.

    Raises
    ------
    ValueError
        If the model has no such states, or ``d node / d feed`` is not positive.
    """
    a = np.asarray(model.matrices.A, dtype=float)
    coefficient = float(a[model.state_index(node_state), model.state_index(feed)])
    if not coefficient > 0:
        raise ValueError(f"{model.name}: {node_state} is not a capacitor fed by {feed}")
    return 1.0 / coefficient


def _substeps(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"substeps must be a positive integer, got {value!r}")
    return int(value)


class _RectifierTrace:
    """``v_dc`` and ``i_rect`` at each sampling instant (one row per `step`)."""

    def __init__(self) -> None:
        self.dc_voltage: list[float] = []
        self.current: list[float] = []

    def clear(self) -> None:
        self.dc_voltage.clear()
        self.current.clear()

    def add(self, coupling: RectifierCoupling, augmented: np.ndarray) -> None:
        self.dc_voltage.append(float(augmented[coupling.n_states]))
        self.current.append(coupling.current(augmented))


class _RectifierState:
    """What both rectifier-loaded plants add to their base: ``v_dc`` beside the filter state
    (``_augmented``), its current, and the reset of both."""

    @property
    def rectifier_dc_voltage(self) -> float:
        """``v_dc`` at the current sample, V."""
        return float(self._augmented[-1])

    @property
    def rectifier_current(self) -> float:
        """``i_rect`` at the current sample, A."""
        return self.coupling.current(self._augmented)

    def reset(self, state: np.ndarray | None = None, dc_voltage: float | None = None) -> None:
        """As the base plant's ``reset``; ``v_dc`` back to `dc_voltage` (the load's initial)."""
        super().reset(state)
        if hasattr(self, "coupling"):
            load = self.coupling.load
            self._augmented[:-1] = self._state
            self._augmented[-1] = load.initial_dc_voltage if dc_voltage is None else dc_voltage
            self.trace.clear()


class RectifierLoadedPlant(_RectifierState, DiscretePlant):
    """The averaged plant with the reference non-linear load at its capacitor node.

    Stepped like :class:`~inverter_plant.discrete_plant.DiscretePlant` (same delay, same
    outputs: the rectifier current is not a model output, see :attr:`rectifier_dc_voltage`),
    but each control sample is integrated in `substeps` equal sub-steps, each exact in the
    conduction mode at its start.

    Parameters
    ----------
    model : PlantModel
        The grid-forming plant (state ``v``).
    sample_time : float
    computation_delay_samples : int
    load : RectifierLoad
    node_capacitance : float
        The filter capacitance C, F.
    substeps : int, default 16
        Sub-steps per control sample (16 at 20 kHz: 3.1 us, against Rs C = 16 us of the
        810 VA load on 20 uF; halving it moves the output THD by less than 1e-4, see the tests).
    node_state : str, default "v"

    Examples
    --------
    >>> from inverter_plant.models import grid_forming_plant
    >>> from inverter_plant.parameters import LclParameters
    >>> p = LclParameters(load_resistance=1e9)
    >>> load = RectifierLoad.iec62040(810.0, 127.28, 60.0)
    >>> plant = RectifierLoadedPlant(
    ...     grid_forming_plant(p), p.sample_time, 1, load=load, node_capacitance=p.capacitance
    ... )
    >>> round(plant.rectifier_dc_voltage, 2)
    155.28
    """

    def __init__(
        self,
        model: PlantModel,
        sample_time: float,
        computation_delay_samples: int = 1,
        *,
        load: RectifierLoad,
        node_capacitance: float,
        substeps: int = 16,
        node_state: str = "v",
    ) -> None:
        super().__init__(model, sample_time, computation_delay_samples)
        self.substeps = _substeps(substeps)
        self.coupling = RectifierCoupling(model, load, node_state, node_capacitance)
        self._substep = self.sample_time / self.substeps
        self._augmented = np.zeros(model.n_states + 1)
        self._z = np.zeros(model.n_control + model.n_exogenous + 1)
        self._z[-1] = 1.0
        self.trace = _RectifierTrace()
        self.reset()

    def step(self, control: np.ndarray, exogenous: np.ndarray) -> None:
        """Advance from ``x_k`` to ``x_{k+1}`` through `substeps` mode-wise exact sub-steps."""
        self._set_exogenous(exogenous)
        control = np.asarray(control, dtype=float)
        if control.shape != self._control_slot.shape:
            control = control.reshape(self._n_control)
        self._delay.shift(control, self._control_slot)
        self.trace.add(self.coupling, self._augmented)
        n_u = self._n_control
        self._z[:n_u] = self._control_slot
        self._z[n_u:-1] = self._exogenous_slot
        augmented = self._augmented
        for _ in range(self.substeps):
            augmented = self.coupling.advance(augmented, self._z, self._substep)
        self._augmented[:] = augmented
        self._state[:] = augmented[:-1]
        self.sample += 1


class RectifierLoadedSwitchedPlant(_RectifierState, SwitchedPlant):
    """The switched (PWM) plant with the reference non-linear load at its capacitor node.

    As :class:`~inverter_plant.switched.SwitchedPlant`, but each control period is cut into
    `substeps` equal sub-steps and these again at the switching instants, so that on every
    piece the bridge voltage is constant; each piece is exact in the conduction mode at its
    start. With ``record_waveform`` the outputs are recorded at the sub-step instants
    (``waveform_points_per_sample = substeps``). Exogenous inputs are held (``zoh``).

    Parameters
    ----------
    model, sample_time, computation_delay_samples, dc_link_voltage, modulation,
    switching_frequency_hz, record_waveform
        As for :class:`~inverter_plant.switched.SwitchedPlant`.
    load : RectifierLoad
    node_capacitance : float
    substeps : int, default 32
    node_state : str, default "v"
    """

    def __init__(
        self,
        model: PlantModel,
        sample_time: float,
        computation_delay_samples: int = 1,
        *,
        dc_link_voltage: float,
        load: RectifierLoad,
        node_capacitance: float,
        modulation: str = "bipolar",
        switching_frequency_hz: float = 20e3,
        record_waveform: bool = False,
        substeps: int = 32,
        node_state: str = "v",
    ) -> None:
        substeps = _substeps(substeps)
        super().__init__(
            model,
            sample_time,
            computation_delay_samples,
            dc_link_voltage=dc_link_voltage,
            modulation=modulation,
            switching_frequency_hz=switching_frequency_hz,
            record_waveform=record_waveform,
            waveform_points_per_sample=substeps,
            method="expm",
        )
        self.substeps = substeps
        self.coupling = RectifierCoupling(model, load, node_state, node_capacitance)
        self._substep = self.sample_time / substeps
        self._grid = np.arange(substeps + 1) * self._substep
        self._augmented = np.zeros(model.n_states + 1)
        self._z = np.zeros(1 + model.n_exogenous + 1)
        self._z[-1] = 1.0
        self.trace = _RectifierTrace()
        self.reset()

    def step(self, control: np.ndarray, exogenous: np.ndarray) -> None:
        """Advance from ``x_k`` to ``x_{k+1}`` piece by piece (sub-steps, switching instants)."""
        w = self._exogenous_vector(exogenous)
        command = self._control_value(control)
        self._delay.shift(command, self._applied_command)
        duty, saturated = self._duty(float(self._applied_command[0]))
        self._applied_duty = duty
        if saturated:
            self.saturated_samples += 1
            if not self._previous_saturated:
                self.saturation_events += 1
        self._previous_saturated = saturated
        self.trace.add(self.coupling, self._augmented)
        times, jumps = period_jumps(
            duty, self.modulation, self._carrier_period, self.carriers_per_sample
        )
        levels = np.cumsum(jumps) * self.dc_link_voltage
        self._z[1:-1] = w
        n = self._n_states
        augmented = self._augmented.copy()
        record = self.record_waveform
        if record:
            outputs = np.empty((self.substeps, len(self.model.output_names)))
        switch = 0
        level = 0.0  # the bridge level before the period's first jump
        for p in range(self.substeps):
            start, end = self._grid[p], self._grid[p + 1]
            while switch < times.size and times[switch] <= start:
                level = levels[switch]
                switch += 1
            if record:
                outputs[p] = self._c @ augmented[:n] + self._d_u * level + self._d_w @ w
            t = start
            while switch < times.size and times[switch] < end:
                self._z[0] = level
                augmented = self.coupling.advance(augmented, self._z, float(times[switch] - t))
                t = times[switch]
                level = levels[switch]
                switch += 1
            self._z[0] = level
            # A whole sub-step has one length (one cached propagator per mode).
            duration = self._substep if t == start else float(end - t)
            augmented = self.coupling.advance(augmented, self._z, duration)
        if record:
            self._wave_times.append(self.sample * self.sample_time + self._grid[:-1])
            self._wave_values.append(outputs)
        self._augmented[:] = augmented
        self._state[:] = augmented[:n]
        self.sample += 1
