"""Switched (PWM) simulation of a plant: an H-bridge instead of an ideal voltage source.

`SwitchedPlant` is a drop-in alternative to `inverter_plant.discrete_plant.DiscretePlant` for the
physical formulation of a `PlantModel`: the controller's ``v_inv`` is not applied as is, but
turned into a duty ``m = v_inv / Vdc`` (clamped to [-1, 1]) that a sine-triangle modulator
compares with a triangular carrier. The bridge output is then a pulse train of ``+-Vdc``
(bipolar) or ``+Vdc / 0 / -Vdc`` (unipolar), and the filter sees the switching ripple that the
averaged model leaves out. The controller still gets one sample per control period.

Timing: regular-sampled, single-update symmetric PWM with every sampling instant on a carrier
peak; the switching instants of a period come from `inverter_plant.pwm`. The computation
delay is the one of `DiscretePlant` (`inverter_plant.computation_delay`).

Integration (exact)
-------------------
Between switching instants the state equation ``dx/dt = A x + B_u v(t) + B_w w`` has a
constant input, so the state is advanced exactly: by superposition of steps,
``x(t) = e^{A t} x_k + G_w(t) w_k + Vdc sum_j dp_j G_u(t - t_j)`` with ``G(tau) = int_0^tau
e^{A s} ds B``, the switching instants ``t_j`` computed analytically from the carrier and the
duty, and ``dp_j`` the jumps of the normalised bridge voltage. At the end of the period this
is ``x_{k+1} = Ad x_k + Bd_w w_k + S_N f_c(m)``, where ``f_c`` is the forcing of one carrier
period and ``S_N = sum_{i<N} e^{A Tc i}`` is precomputed. ``G_u(tau)`` is evaluated either in
modal coordinates (``A = V diag(lambda) V^-1``, ``G_u = V ((e^{lambda tau} - 1)/lambda * V^-1
B_u)``: a few vectorised complex exponentials, no matrix exponential per step) or, for a state
matrix without a well-conditioned eigenvector basis, by the matrix exponential of
``[[A, B_u], [0, 0]] tau``, cached by interval length (constant and saturated duties repeat
their lengths). A fixed grid of sub-steps would misplace every edge by up to a sub-step and
cost more: `benchmarks/bench_plant_step.py` prints the cost per control period of each method.

Waveform
--------
With ``record_waveform=True`` every `step` also stores all outputs at
`waveform_points_per_sample` uniformly spaced instants ``k Ts + p Ts / P`` of the period it
advances over (``p = 0`` is the sampling instant), evaluated exactly from the same formula.
A step only keeps ``x_k``, ``w_k`` and the duty; the outputs of up to 256 periods are then
evaluated together (and before `waveform` returns or `switch_to` changes the model), with
``G_u(t_p - t_j)`` from the grid's ``e^{A t_m}`` and ``G_u(t_m)`` and one new ``G_u`` per jump
(see `SwitchedPlant._flush_waveform`). `waveform` returns them for a THD analysis
(`inverter_plant.thd`). The ``v_inv`` output of the waveform is the instantaneous bridge
voltage at those instants; the pulse edges do not lie on the grid, so its sampled spectrum
aliases: analyse currents and capacitor voltages.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import scipy.linalg

from inverter_plant.computation_delay import ComputationDelay

from .discrete_plant import check_variant, settle_instantaneous_states, zoh_discretize
from .models import PlantModel
from .pwm import MODULATIONS, carrier_jumps, duty_of, period_jumps
from .sampled_plant import load_state

__all__ = ["EXOGENOUS_HOLDS", "MODULATIONS", "METHODS", "SwitchedPlant", "ramp_response"]

#: Ways of evaluating the exact sub-interval responses (see the module docstring).
METHODS: tuple[str, ...] = ("auto", "modal", "expm")

#: How the exogenous inputs move within a control period (see `SwitchedPlant`).
EXOGENOUS_HOLDS: tuple[str, ...] = ("zoh", "ramp")

# "auto" uses modal coordinates when the eigenvector matrix is at most this ill-conditioned
# (the modal results then lose at most about cond * 1e-16 relative accuracy).
_MAX_MODAL_CONDITION = 1e6
# Carriers per control period: accept Ts * fsw within this relative distance of an integer.
_RATIO_TOLERANCE = 1e-9
# Bound on the cached matrix exponentials of the "expm" method.
_MAX_CACHE = 20_000
# Control periods whose waveform is evaluated together (see `SwitchedPlant._flush_waveform`):
# enough to make the per-call overhead of numpy negligible, few enough to keep the largest
# intermediate arrays (periods x jumps x points x states) near 1 MB for the shipped plants.
_WAVEFORM_BLOCK = 256


def _positive_finite(name: str, value: object, unit: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(value)
        or value <= 0.0
    ):
        raise ValueError(f"{name} must be a positive finite number in {unit}, got {value!r}")
    return float(value)


def ramp_response(a: np.ndarray, b: np.ndarray, duration: float) -> np.ndarray:
    """``int_0^tau e^{A (tau - s)} B s ds``: the state reached from 0 under the input ramp ``s``.

    The top-right block of ``expm([[A, B, 0], [0, 0, I], [0, 0, 0]] tau)``.

    Parameters
    ----------
    a : array_like, shape (n, n)
    b : array_like, shape (n, m)
    duration : float
        tau in s (0 gives zeros).

    Returns
    -------
    ndarray, shape (n, m)

    Examples
    --------
    >>> float(ramp_response([[0.0]], [[1.0]], 2.0)[0, 0])  # integral of s from 0 to 2
    2.0
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    n, m = b.shape
    augmented = np.zeros((n + 2 * m, n + 2 * m))
    augmented[:n, :n] = a * duration
    augmented[:n, n : n + m] = b * duration
    augmented[n : n + m, n + m :] = np.eye(m) * duration
    return scipy.linalg.expm(augmented)[:n, n + m :].copy()


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class SwitchedPlant:
    """A PWM H-bridge and its filter, stepped at the control rate like `DiscretePlant`.

    At sample k the state is ``x_k`` (at a carrier peak); `measurement` and `signals` give the
    outputs at that instant, and `step` advances exactly through the switching instants of the
    period to ``x_{k+1}``. The control passed to `step` is applied `computation_delay_samples`
    calls later (zero before that), as a duty ``clip(v_inv / Vdc, -1, 1)`` held over the
    period; the exogenous inputs are held over the period as in `DiscretePlant` (or ramped,
    see `exogenous_hold`).

    Parameters
    ----------
    model : PlantModel
        Plant in the physical formulation, with the single control input ``v_inv``.
    sample_time : float
        Control sample time Ts in s.
    computation_delay_samples : int, default 1
        As in `DiscretePlant`.
    dc_link_voltage : float
        DC-link voltage Vdc in V (keyword only; ``params.dc_link_voltage``).
    modulation : {"bipolar", "unipolar"}, default "bipolar"
        Sine-triangle scheme, see the module docstring.
    switching_frequency_hz : float, default 20e3
        Carrier frequency. ``switching_frequency_hz * sample_time`` must be a positive
        integer: a whole number of carrier periods per control period keeps every sampling
        instant on a carrier peak. 20 kHz is the control rate of the LCL plants (one carrier
        period per sample) and four carrier periods per sample of the 5 kHz L-filter plant.
    record_waveform : bool, default False
        Store the outputs at `waveform_points_per_sample` instants per period (see `waveform`).
    waveform_points_per_sample : int, default 32
        Points P per control period of the recorded waveform.
    method : {"auto", "modal", "expm"}, default "auto"
        How the exact sub-interval responses are evaluated; ``"auto"`` picks ``"modal"``
        unless the eigenvector matrix of A has a condition number above 1e6.
    exogenous_hold : {"zoh", "ramp"}, default "zoh"
        ``"zoh"``: ``w_k`` is held over ``[k, k+1)``, exactly as in `DiscretePlant` (use it to
        compare the two). The staircase of a held grid voltage then has images at the control
        rate (about ``V_g f_1 / f_s`` each side of it: 0.36 V near 20 kHz for 120 V, 60 Hz),
        which an L_g sees directly and which fall in the first switching band of a THD
        analysis. ``"ramp"``: ``w(t) = w_k + (w_k - w_{k-1}) (t - k Ts) / Ts``, a linear
        extrapolation from the last two samples (``w_{k-1} = w_k`` after `reset`), which is
        continuous up to second differences of the signal and removes that artefact for
        smooth signals; at a step of an exogenous input it overshoots by the step size for one
        period. Use it for ripple and THD studies with a sinusoidal grid.

    Attributes
    ----------
    model, sample_time, computation_delay_samples, sample
        As in `DiscretePlant`.
    dc_link_voltage : float
        Vdc in V.
    exogenous_hold : str
        ``"zoh"`` or ``"ramp"``.
    modulation : str
        ``"bipolar"`` or ``"unipolar"``.
    switching_frequency_hz : float
        Carrier frequency in Hz.
    carriers_per_sample : int
        Carrier periods per control period, N.
    method : str
        ``"modal"`` or ``"expm"``, as resolved from ``"auto"``.
    saturated_samples : int
        Control periods whose command exceeded the DC link (``|v_inv| > Vdc``) and whose duty
        was therefore clamped to +-1. Counted when the command is applied (after the delay).
    saturation_events : int
        Number of saturation episodes: periods that are saturated while the previous one was
        not.

    Raises
    ------
    ValueError
        If the model is in the paper's formulation or its control input is not ``v_inv``, a
        measurement depends directly on ``v_inv``, or a number, modulation, method or the
        carrier/control ratio is invalid.
    TypeError
        If `model` is not a `PlantModel`.

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> params = LFilterParameters()
    >>> plant = SwitchedPlant(
    ...     l_filter_plant(params), params.sample_time, dc_link_voltage=params.dc_link_voltage
    ... )
    >>> plant.carriers_per_sample
    4
    >>> for _ in range(3):
    ...     plant.step([500.0], [0.0, 0.0])  # beyond the 400 V DC link
    >>> plant.applied_control.tolist(), plant.saturated_samples, plant.saturation_events
    ([400.0], 2, 1)
    """

    def __init__(
        self,
        model: PlantModel,
        sample_time: float,
        computation_delay_samples: int = 1,
        *,
        dc_link_voltage: float,
        modulation: str = "bipolar",
        switching_frequency_hz: float = 20e3,
        record_waveform: bool = False,
        waveform_points_per_sample: int = 32,
        method: str = "auto",
        exogenous_hold: str = "zoh",
    ) -> None:
        if not isinstance(model, PlantModel):
            raise TypeError(f"model must be a PlantModel, got {type(model).__name__}")
        if model.formulation != "physical":
            raise ValueError(
                f"{model.name}: SwitchedPlant needs the physical formulation. The bridge holds "
                f"its output voltage v_inv over each PWM pulse, while the {model.formulation!r} "
                f"formulation's control input {model.control_inputs} (u = v_inv - v) moves with "
                "the capacitor voltage within the period, so it cannot be turned into a duty. "
                "Build the model with formulation='physical' and convert the controller output "
                "with v_inv = u + v."
            )
        if model.control_inputs != ("v_inv",):
            raise ValueError(
                f"{model.name}: SwitchedPlant modulates a single bridge voltage 'v_inv'; the "
                f"model's control inputs are {model.control_inputs}"
            )
        self.sample_time = _positive_finite("sample_time", sample_time, "s")
        delay = ComputationDelay(computation_delay_samples)
        self.dc_link_voltage = _positive_finite("dc_link_voltage", dc_link_voltage, "V")
        if modulation not in MODULATIONS:
            raise ValueError(f"modulation must be one of {MODULATIONS}, got {modulation!r}")
        self.switching_frequency_hz = _positive_finite(
            "switching_frequency_hz", switching_frequency_hz, "Hz"
        )
        ratio = self.switching_frequency_hz * self.sample_time
        carriers = round(ratio)
        if carriers < 1 or abs(ratio - carriers) > _RATIO_TOLERANCE * max(ratio, 1.0):
            raise ValueError(
                "switching_frequency_hz / control rate must be a positive integer (a whole "
                "number of carrier periods per control period keeps every sampling instant on "
                f"a carrier peak); got {self.switching_frequency_hz:g} Hz * {self.sample_time:g}"
                f" s = {ratio:.6g}"
            )
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if exogenous_hold not in EXOGENOUS_HOLDS:
            raise ValueError(
                f"exogenous_hold must be one of {EXOGENOUS_HOLDS}, got {exogenous_hold!r}"
            )
        if exogenous_hold != "zoh" and model.instantaneous_states:
            raise ValueError(
                f"{model.name}: an instantaneous state (an open-circuit load) follows the "
                "held inputs; exogenous_hold must be 'zoh'"
            )
        if not isinstance(record_waveform, bool):
            raise ValueError(f"record_waveform must be a bool, got {record_waveform!r}")
        points = _positive_int("waveform_points_per_sample", waveform_points_per_sample)

        system = model.matrices
        n_control = model.n_control
        n_meas = model.n_measurements
        feedthrough = np.asarray(system.D, dtype=float)
        if np.any(feedthrough[:n_meas, :n_control] != 0.0):
            raise ValueError(
                f"{model.name}: measurements {model.measurements} depend directly on the "
                f"control inputs {model.control_inputs}; a sampled controller cannot see them"
            )

        self.model = model
        self.computation_delay_samples = delay.samples
        self._delay = delay
        self._applied_command = np.zeros(1)
        self.modulation = modulation
        self.carriers_per_sample = int(carriers)
        self.record_waveform = record_waveform
        self.waveform_points_per_sample = points
        self.exogenous_hold = exogenous_hold

        a = np.array(system.A, dtype=float)
        b = np.array(system.B, dtype=float)
        n_states = model.n_states
        self._n_states = n_states
        self._n_exogenous = model.n_exogenous
        self._a = a
        self._b_u = b[:, 0].copy()
        self._b_w = b[:, 1:].copy()
        self._c = np.array(system.C, dtype=float)
        self._d_u = feedthrough[:, 0].copy()
        self._d_w = feedthrough[:, 1:].copy()
        self._carrier_period = self.sample_time / self.carriers_per_sample

        # The state transition and the exogenous input over one control period are those of
        # the averaged model: only the bridge voltage is switched.
        ad, bd = settle_instantaneous_states(model, *zoh_discretize(a, b, self.sample_time))
        # Instantaneous states end each interval, and sit within it, at their input
        # combination (`PlantModel.instantaneous_states`); none in the usual models.
        self._settled = np.array(
            [model.state_index(name) for name, _ in model.instantaneous_states], dtype=np.intp
        )
        self._settled_w = bd[self._settled, 1:].copy()
        # Response to the per-period ramp (w_k - w_{k-1}) (t - k Ts) / Ts of "ramp".
        ramp_w = ramp_response(a, self._b_w, self.sample_time) / self.sample_time

        self._expm_cache: dict[float, np.ndarray] = {}
        self._requested_method = method
        self.method = self._choose_method(method)

        # Forcing of the carrier periods of one control period: S_N = sum_{i<N} e^{A Tc i}.
        phi_carrier = scipy.linalg.expm(a * self._carrier_period)
        repeat = np.zeros((n_states, n_states))
        power = np.eye(n_states)
        for _ in range(self.carriers_per_sample):
            repeat += power
            power = phi_carrier @ power
        n_w = self._n_exogenous
        # One work vector [f; x_k; v_bridge; w_k; w_k - w_{k-1}] and one product per quantity
        # (as in `DiscretePlant`). f holds, per method, what the bridge forcing Vdc S_N sum_j
        # dp_j G_u(Tc - t_j) of a step is linear in, as complex numbers (real and imaginary
        # parts interleaved): the modal sums sum_j dp_j (e^{lambda (Tc - t_j)} - 1), times
        # Vdc S_N `_modal_to_state`, or the sum of the G_u themselves, times Vdc S_N. The
        # ramp slot stays zero with "zoh".
        self._work = np.zeros(3 * n_states + 2 * n_w + 1)
        slots = np.cumsum([2 * n_states, n_states, 1, n_w])
        self._forcing_slot = self._work[: slots[0]].view(complex)  # first: aligned for complex
        self._state = self._work[slots[0] : slots[1]]
        self._bridge_slot = self._work[slots[1] : slots[2]]
        self._exogenous_slot = self._work[slots[2] : slots[3]]
        self._ramp_slot = self._work[slots[3] :]
        self._signal_inputs = self._work[slots[0] : slots[3]]  # [x_k; v_bridge; w_k]
        gain = self.dc_link_voltage * (
            repeat @ self._modal_to_state if self.method == "modal" else repeat.astype(complex)
        )
        # Re(gain f) = Re(gain) Re(f) - Im(gain) Im(f): the columns of f's interleaved parts.
        forcing = np.stack([gain.real, -gain.imag], axis=-1).reshape(n_states, 2 * n_states)
        self._state_update = np.hstack([forcing, ad, np.zeros((n_states, 1)), bd[:, 1:], ramp_w])
        # Every output from [x; v_bridge; w], at a sample (`signals`) and within the period
        # (`_flush_waveform`).
        self._outputs = np.hstack([self._c, self._d_u[:, np.newaxis], self._d_w])
        # Measurements: the bridge column is zero (checked above), so they read x_k and w_k.
        self._measurements = self._outputs[:n_meas].copy()
        self._next_state = np.zeros(n_states)

        # Fixed waveform grid: e^{A t_p}, G_u(t_p) and G_w(t_p) at t_p = p Ts / P, p = 0..P-1;
        # the matrices stacked as rows p n .. p n + n - 1 (one product for a block of steps).
        self._wave_offsets = np.arange(points) * (self.sample_time / points)
        self._wave_phi = np.empty((points * n_states, n_states))
        self._wave_gu = np.empty((points, n_states))
        self._wave_gw = np.empty((points * n_states, n_w))
        self._wave_ramp = np.empty((points * n_states, n_w))
        for p, offset in enumerate(self._wave_offsets):
            phi_p, gamma_p = zoh_discretize(a, b, offset)  # identity and zero at offset 0
            rows = slice(p * n_states, (p + 1) * n_states)
            self._wave_phi[rows] = phi_p
            self._wave_gu[p] = gamma_p[:, 0]
            self._wave_gw[rows] = gamma_p[:, 1:]
            self._wave_ramp[rows] = ramp_response(a, self._b_w, offset) / self.sample_time
        self._wave_times: list[np.ndarray] = []
        self._wave_values: list[np.ndarray] = []
        # What `step` keeps of each period for the waveform, evaluated a block at a time by
        # `_flush_waveform`: sample, duty, [x_k; v_bridge; w_k] (the bridge column unused) and
        # the ramp of w (zero when held).
        self._pending_steps = 0
        self._pending_samples = np.zeros(_WAVEFORM_BLOCK)
        self._pending_duties = np.zeros(_WAVEFORM_BLOCK)
        self._pending_signal_inputs = np.zeros((_WAVEFORM_BLOCK, n_states + 1 + n_w))
        self._pending_ramps = np.zeros((_WAVEFORM_BLOCK, n_w))

        self._previous_exogenous = np.zeros(n_w)  # w_{k-1} of "ramp", once there is one
        self._has_previous_exogenous = False
        self._state_view = self._state.view()
        self._state_view.flags.writeable = False
        self._applied_duty = 0.0
        self._previous_saturated = False
        self.saturated_samples = 0
        self.saturation_events = 0
        self.sample = 0

    # --- exact sub-interval responses -----------------------------------------------------

    def _choose_method(self, method: str) -> str:
        if method == "expm":
            return "expm"
        eigenvalues, vectors = np.linalg.eig(self._a)
        condition = np.linalg.cond(vectors)
        if not np.isfinite(condition) or condition > _MAX_MODAL_CONDITION:
            if method == "modal":
                raise ValueError(
                    f"{self.model.name}: the eigenvector matrix of A has condition number "
                    f"{condition:.3g} > {_MAX_MODAL_CONDITION:g} (A is not safely "
                    "diagonalizable); use method='expm' or 'auto'"
                )
            return "expm"
        self._eigenvalues = eigenvalues
        # G_u(tau) = V diag(V^-1 B_u / lambda) (e^{lambda tau} - 1), and tau in place of
        # (e^{lambda tau} - 1) / lambda for lambda == 0: this maps `_modal_weights` to states.
        zero = eigenvalues == 0.0
        self._zero_eigenvalue = zero if zero.any() else None
        divisor = np.where(zero, 1.0, eigenvalues)
        self._modal_to_state = vectors * (
            np.linalg.solve(vectors, self._b_u.astype(complex)) / divisor
        )
        return "modal"

    def _modal_weights(self, taus: np.ndarray) -> np.ndarray:
        """``e^{lambda tau} - 1`` (tau for lambda == 0) for every tau; last axis: lambda."""
        taus = taus[..., np.newaxis]
        weights = np.expm1(taus * self._eigenvalues)
        if self._zero_eigenvalue is not None:
            return np.where(self._zero_eigenvalue, taus, weights)
        return weights

    def _gamma_u_expm(self, tau: float) -> np.ndarray:
        """``G_u(tau) = int_0^tau e^{A s} ds B_u`` by a cached matrix exponential."""
        cached = self._expm_cache.get(tau)
        if cached is None:
            if tau <= 0.0:
                cached = np.zeros(self._n_states)
            else:
                _, gamma = zoh_discretize(self._a, self._b_u[:, np.newaxis], tau)
                cached = gamma[:, 0]
            if len(self._expm_cache) >= _MAX_CACHE:
                self._expm_cache.clear()
            self._expm_cache[tau] = cached
        return cached

    def _gamma_u(self, taus: np.ndarray) -> np.ndarray:
        """``G_u(tau)`` for every tau >= 0 of an array; shape ``taus.shape + (n,)``."""
        if self.method == "modal":
            return (self._modal_weights(taus) @ self._modal_to_state.T).real
        gammas = [self._gamma_u_expm(float(tau)) for tau in taus.reshape(-1)]
        return np.array(gammas).reshape(*taus.shape, self._n_states)

    # --- the modulator --------------------------------------------------------------------

    # --- public interface (as DiscretePlant) ------------------------------------------------

    #: What `switch_to` takes from the other plant: everything that depends on the model.
    _MODEL_ATTRIBUTES = (
        "model",
        "_a",
        "_b_u",
        "_b_w",
        "_c",
        "_d_u",
        "_d_w",
        "_state_update",
        "_outputs",
        "_measurements",
        "_settled",
        "_settled_w",
        "_expm_cache",
        "method",
        "_eigenvalues",
        "_modal_to_state",
        "_zero_eigenvalue",
        "_wave_phi",
        "_wave_gu",
        "_wave_gw",
        "_wave_ramp",
    )

    def variant(self, model: PlantModel) -> SwitchedPlant:
        """The same bridge, modulator and options for another model of the same signals.

        Build it when a run starts, and `switch_to` it at its sample: no matrix exponential
        is then computed while the run goes.
        """
        return SwitchedPlant(
            model,
            self.sample_time,
            self.computation_delay_samples,
            dc_link_voltage=self.dc_link_voltage,
            modulation=self.modulation,
            switching_frequency_hz=self.switching_frequency_hz,
            record_waveform=self.record_waveform,
            waveform_points_per_sample=self.waveform_points_per_sample,
            method=self._requested_method,
            exogenous_hold=self.exogenous_hold,
        )

    def switch_to(self, variant: SwitchedPlant) -> None:
        """From this sample on, advance with `variant`'s model (a plant-parameter step).

        The state, the delay line, the duty, the saturation counters and the recorded
        waveform stay: the inductor currents and the capacitor voltage are continuous.

        Raises
        ------
        ValueError
            If `variant` is not a plant built by `variant` for the same signals.
        """
        check_variant(self, variant)
        if (variant.dc_link_voltage, variant.modulation, variant.carriers_per_sample) != (
            self.dc_link_voltage,
            self.modulation,
            self.carriers_per_sample,
        ):
            raise ValueError("a SwitchedPlant can only switch to a plant of the same bridge")
        self._flush_waveform()  # the periods before the switch with the model they ran on
        for name in self._MODEL_ATTRIBUTES:
            if name in variant.__dict__:  # the modal ones exist for the modal method only
                setattr(self, name, variant.__dict__[name])

    @property
    def state(self) -> np.ndarray:
        """State ``x_k`` (read-only view, names in ``model.state_names``); set it with `reset`."""
        return self._state_view

    @property
    def applied_duty(self) -> float:
        """Duty ``m`` in [-1, 1] held over the current interval (see `applied_control`)."""
        if self.computation_delay_samples == 0:
            return self._applied_duty
        return self._duty(float(self._delay.due[0]))[0]

    @property
    def applied_control(self) -> np.ndarray:
        """Average bridge voltage ``m Vdc`` over the current interval ``[k, k+1)``, as a copy.

        This is the command after the clamp at the DC link. As in `DiscretePlant`, without a
        computation delay it is the control of the previous interval until `step` is called.
        """
        return np.array([self.applied_duty * self.dc_link_voltage])

    def reset(self, state: np.ndarray | None = None) -> None:
        """Return to sample 0 with the given state, an empty delay line and no waveform.

        Also clears the saturation counters. `state` and its errors as for
        :meth:`inverter_plant.discrete_plant.DiscretePlant.reset`.
        """
        load_state(self._state, state, self.model.state_names)
        self._delay.reset()
        self._applied_duty = 0.0
        self._previous_saturated = False
        self._has_previous_exogenous = False
        self._ramp_slot[:] = 0.0
        self.saturated_samples = 0
        self.saturation_events = 0
        self.clear_waveform()
        self.sample = 0

    def _exogenous_vector(self, exogenous: np.ndarray) -> np.ndarray:
        """Check ``w_k`` and put it in the work vector; returns that slot (a view)."""
        values = np.asarray(exogenous, dtype=float)
        if values.shape != (self._n_exogenous,):
            raise ValueError(
                f"exogenous must have shape ({self._n_exogenous},) for "
                f"{self.model.exogenous_inputs}, got {values.shape}"
            )
        self._exogenous_slot[:] = values
        return self._exogenous_slot

    def _control_value(self, control: np.ndarray) -> float:
        values = np.asarray(control, dtype=float).reshape(-1)
        if values.shape != (1,):
            raise ValueError(f"control must have shape (1,) for ('v_inv',), got {values.shape}")
        if not math.isfinite(values[0]):
            raise ValueError(f"control must be finite, got {values[0]!r}")
        return float(values[0])

    def _duty(self, command: float) -> tuple[float, bool]:
        return duty_of(command, self.dc_link_voltage)

    def measurement(self, exogenous: np.ndarray) -> np.ndarray:
        """Measurements ``y_k`` sampled at the carrier peak ``k Ts``.

        Parameters
        ----------
        exogenous : array_like, shape (n_exogenous,)
            ``w_k`` in ``model.exogenous_inputs`` order.

        Returns
        -------
        ndarray, shape (n_measurements,)
            In ``model.measurements`` order.
        """
        self._exogenous_vector(exogenous)
        # ndarray.dot: the same BLAS product as ``@`` (bit for bit), with less call overhead.
        return self._measurements.dot(self._signal_inputs)

    def signals(self, exogenous: np.ndarray, control: np.ndarray | None = None) -> np.ndarray:
        """All outputs at sample k; ``v_inv`` is the average bridge voltage of ``[k, k+1)``.

        Parameters
        ----------
        exogenous : array_like, shape (n_exogenous,)
            ``w_k`` in ``model.exogenous_inputs`` order.
        control : array_like, shape (1,), optional
            As in `DiscretePlant.signals`: only used without computation delay, where it is the
            command about to be applied (clamped at the DC link here).

        Returns
        -------
        ndarray, shape (n_outputs,)
            In ``model.output_names`` order.
        """
        self._exogenous_vector(exogenous)
        if control is not None and self.computation_delay_samples == 0:
            voltage = self._duty(self._control_value(control))[0] * self.dc_link_voltage
        else:
            voltage = self.applied_duty * self.dc_link_voltage
        self._bridge_slot[0] = voltage
        return self._outputs.dot(self._signal_inputs)

    def step(self, control: np.ndarray, exogenous: np.ndarray) -> None:
        """Advance from ``x_k`` to ``x_{k+1}`` through the switching instants of the period.

        Parameters
        ----------
        control : array_like, shape (1,)
            ``v_inv`` command computed at sample k, applied over ``[k+d, k+d+1)`` with ``d =
            computation_delay_samples`` as the duty ``clip(v_inv / Vdc, -1, 1)``.
        exogenous : array_like, shape (n_exogenous,)
            ``w_k``, held over ``[k, k+1)``.

        Raises
        ------
        ValueError
            If an argument has the wrong shape or the control is not finite.
        """
        w = self._exogenous_vector(exogenous)
        command = self._control_value(control)
        self._delay.shift(command, self._applied_command)
        applied = float(self._applied_command[0])
        duty, saturated = self._duty(applied)
        self._applied_duty = duty
        if saturated:
            self.saturated_samples += 1
            if not self._previous_saturated:
                self.saturation_events += 1
        self._previous_saturated = saturated
        if self.exogenous_hold == "ramp":  # the ramp slot stays zero until there is a w_{k-1}
            if self._has_previous_exogenous:
                np.subtract(w, self._previous_exogenous, out=self._ramp_slot)
            self._previous_exogenous[:] = w
            self._has_previous_exogenous = True

        if self.record_waveform:
            self._queue_waveform(duty)
        times, jumps = carrier_jumps(duty, self.modulation, self._carrier_period)
        lags = self._carrier_period - times
        if self.method == "modal":
            self._forcing_slot[:] = jumps @ self._modal_weights(lags)
        else:
            self._forcing_slot[:] = jumps @ self._gamma_u(lags)
        self._state_update.dot(self._work, out=self._next_state)
        if self._settled.size:  # exactly, not through the modal sums
            self._next_state[self._settled] = self._settled_w @ w
        self._state[:] = self._next_state
        self.sample += 1

    # --- waveform -----------------------------------------------------------------------------

    def _queue_waveform(self, duty: float) -> None:
        """Keep what the waveform of the period starting now needs (before the state moves)."""
        row = self._pending_steps
        self._pending_samples[row] = self.sample
        self._pending_duties[row] = duty
        self._pending_signal_inputs[row] = self._signal_inputs
        if self.exogenous_hold == "ramp":
            self._pending_ramps[row] = self._ramp_slot
        self._pending_steps = row + 1
        if self._pending_steps == _WAVEFORM_BLOCK:
            self._flush_waveform()

    def _flush_waveform(self) -> None:
        """Evaluate the waveform of the queued periods, all at once, with the current model.

        Per period k (start state x_k) and point p (offset t_p): ``x(t_p) = e^{A t_p} x_k +
        G_w(t_p) w_k + Vdc sum_j dp_j G_u(t_p - t_j)`` over the jumps at or before t_p, plus
        the ramp's response; then the outputs with the bridge level at t_p.
        """
        steps = self._pending_steps
        if steps == 0:
            return
        self._pending_steps = 0
        n, offsets = self._n_states, self._wave_offsets
        points = offsets.size
        times, jumps = period_jumps(
            self._pending_duties[:steps],
            self.modulation,
            self._carrier_period,
            self.carriers_per_sample,
        )
        jumps = np.broadcast_to(jumps, times.shape)  # (K, J)
        # A jump at t_j acts from the first point at or after it, p_j, with the lag
        # t_m + (t_{p_j} - t_j) at p = p_j + m. G_u(a + b) = G_u(a) + e^{A a} G_u(b): only the
        # lead G_u(t_{p_j} - t_j) is new per jump, the rest is the grid's e^{A t_m}, G_u(t_m).
        first = np.searchsorted(offsets, times)  # (K, J); `points` after the last point
        lead = np.maximum(offsets[np.minimum(first, points - 1)] - times, 0.0)
        after_first = (self._gamma_u(lead).reshape(-1, n) @ self._wave_phi.T).reshape(
            *times.shape, points, n
        ) + self._wave_gu  # (K, J, m, n)
        shift = np.arange(points) - first[..., np.newaxis]  # (K, J, P): m = p - p_j
        # Right-continuous: a jump at t_j belongs to the pulse that starts there.
        acting = (shift >= 0) * jumps[..., np.newaxis]  # (K, J, P)
        # after_first[k, j, max(shift, 0)], as rows of the flattened array (np.take: the fast
        # gather); where shift < 0 the jump has not acted and `acting` is zero.
        rows = np.maximum(shift, 0) + (np.arange(times.size) * points).reshape(*times.shape, 1)
        responses = np.take(after_first.reshape(-1, n), rows, axis=0)  # (K, J, P, n)
        x = self._pending_signal_inputs[:steps, :n]
        w = self._pending_signal_inputs[:steps, n + 1 :]
        # [x(t_p); v_bridge(t_p); w(t_p)] at every period and point: one product with the
        # output matrix gives every output.
        inputs = np.empty((steps, points, self._outputs.shape[1]))
        states = inputs[..., :n]
        np.add(
            (x @ self._wave_phi.T).reshape(steps, points, n)
            + (w @ self._wave_gw.T).reshape(steps, points, n),
            self.dc_link_voltage * np.einsum("kjpn,kjp->kpn", responses, acting),
            out=states,
        )
        if self._settled.size:  # at their value from just after the sampling instant on
            states[:, 1:, self._settled] = (w @ self._settled_w.T)[:, np.newaxis, :]
        np.multiply(self.dc_link_voltage, acting.sum(axis=1), out=inputs[..., n])
        inputs[..., n + 1 :] = w[:, np.newaxis, :]
        if self.exogenous_hold == "ramp":
            ramps = self._pending_ramps[:steps]
            states += (ramps @ self._wave_ramp.T).reshape(steps, points, n)
            inputs[..., n + 1 :] += (offsets / self.sample_time)[:, np.newaxis] * ramps[
                :, np.newaxis, :
            ]
        outputs = inputs.reshape(steps * points, -1) @ self._outputs.T
        sample_times = self._pending_samples[:steps, np.newaxis] * self.sample_time + offsets
        self._wave_times.append(sample_times.reshape(-1))
        self._wave_values.append(outputs)

    @property
    def waveform_names(self) -> tuple[str, ...]:
        """Column names of `waveform` values: ``model.output_names``."""
        return self.model.output_names

    @property
    def waveform_time_step(self) -> float:
        """Spacing of the recorded points, ``sample_time / waveform_points_per_sample``."""
        return self.sample_time / self.waveform_points_per_sample

    def waveform(self) -> tuple[np.ndarray, np.ndarray]:
        """The recorded ripple-resolved outputs since the last `reset` or `clear_waveform`.

        Returns
        -------
        times : ndarray, shape (M,)
            Instants in s (``M = P * steps recorded``), uniformly spaced by
            `waveform_time_step` when recording was never interrupted.
        values : ndarray, shape (M, n_outputs)
            Outputs in `waveform_names` order; ``v_inv`` is the instantaneous bridge voltage.

        Raises
        ------
        RuntimeError
            If the plant was built with ``record_waveform=False``.
        """
        if not self.record_waveform:
            raise RuntimeError("the waveform is only recorded with record_waveform=True")
        self._flush_waveform()
        if not self._wave_times:
            return np.empty(0), np.empty((0, len(self.waveform_names)))
        return np.concatenate(self._wave_times), np.concatenate(self._wave_values)

    def waveform_signal(self, name: str) -> np.ndarray:
        """One column of `waveform`, by output name (e.g. ``"i_g"``)."""
        return self.waveform()[1][:, self.model.output_index(name)]

    def clear_waveform(self) -> None:
        """Drop the recorded waveform (recording continues with the next `step`)."""
        self._pending_steps = 0
        self._wave_times.clear()
        self._wave_values.clear()
