"""Inner-current/outer-voltage (ICOV) reading of a grid-forming controller.

The paper's grid-forming H-infinity controller has three inputs and one output,
``u = K1 (v* - v) + K2 i + K3 i_inv``. A classical ICOV loop is
``u = Ki (Kv (v* - v) + i - i_inv)``, so the H-infinity controller *is* an ICOV controller when
``K2 = -K3 = Ki``, and then ``Kv = K1 / K2``. This module measures how far that holds and the
bandwidths of the two loops it implies:

- inner loop gain ``l_i = Ki / (s L_i + R_i)`` with ``Ki := K2``;
- outer loop gain ``l_v = Kv / (s C)`` with ``Kv := K1 / K2``;
- ``omega_i``, ``omega_v``: the -3 dB frequencies of ``l / (1 + l)``, and their ratio.

Everything is computed on a dense frequency grid, because ``K1 / K2`` need not be proper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np

from hinf_controller.norms import frequency_response_lu


@dataclass(frozen=True)
class LoopMargins:
    """Classical margins of a loop gain, from its frequency response.

    Attributes
    ----------
    crossover : float
        Gain crossover frequency (|l| = 1, last crossing), rad/s; nan when |l| never crosses 1.
    phase_margin : float
        Degrees, at ``crossover``.
    gain_margin_db : float
        At the phase crossover (-180 degrees) nearest above ``crossover``; inf when none.
    """

    crossover: float
    phase_margin: float
    gain_margin_db: float


@dataclass(frozen=True)
class IcovAnalysis:
    """The ICOV structure of a three-input controller.

    Attributes
    ----------
    frequencies : numpy.ndarray
        rad/s.
    k1, k2, k3 : numpy.ndarray
        Complex frequency responses of the controller's channels.
    inner_loop, outer_loop : numpy.ndarray
        ``l_i`` and ``l_v``.
    omega_i, omega_v : float
        -3 dB bandwidths of ``l_i/(1+l_i)`` and ``l_v/(1+l_v)``, rad/s.
    k2_k3_mismatch : numpy.ndarray
        ``|K2 + K3| / max(|K2|, |K3|)`` over frequency: 0 where the ICOV structure holds.
    max_mismatch_below_omega_i : float
        Its largest value below ``omega_i``.
    inner_margins, outer_margins : LoopMargins
    """

    frequencies: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    k3: np.ndarray
    inner_loop: np.ndarray
    outer_loop: np.ndarray
    omega_i: float
    omega_v: float
    k2_k3_mismatch: np.ndarray
    max_mismatch_below_omega_i: float
    inner_margins: LoopMargins
    outer_margins: LoopMargins

    @property
    def ratio(self) -> float:
        """``omega_i / omega_v``."""
        return self.omega_i / self.omega_v if self.omega_v > 0 else math.inf

    def summary(self) -> dict:
        """JSON-safe figures."""
        return {
            "omega_i": self.omega_i,
            "omega_v": self.omega_v,
            "bandwidth_ratio": self.ratio,
            "k2_k3_mismatch_below_omega_i": self.max_mismatch_below_omega_i,
            "inner_phase_margin_deg": self.inner_margins.phase_margin,
            "inner_gain_margin_db": self.inner_margins.gain_margin_db,
            "outer_phase_margin_deg": self.outer_margins.phase_margin,
            "outer_gain_margin_db": self.outer_margins.gain_margin_db,
        }


def default_frequencies() -> np.ndarray:
    """The analysis grid: 1e-1 to 1e8 rad/s, 200 points a decade."""
    return np.logspace(-1, 8, 1801)


def bandwidth(loop_gain: np.ndarray, frequencies: np.ndarray) -> float:
    """-3 dB bandwidth of ``l/(1+l)``: where its magnitude last falls below 1/sqrt(2).

    Parameters
    ----------
    loop_gain : numpy.ndarray
        Complex frequency response of the loop gain ``l``.
    frequencies : numpy.ndarray
        Increasing, rad/s.

    Returns
    -------
    float
        rad/s, interpolated on a log scale; nan when ``|l/(1+l)|`` is never above -3 dB.

    Examples
    --------
    >>> w = np.logspace(0, 4, 4001)
    >>> round(bandwidth(100 / (1j * w), w))
    100
    """
    with np.errstate(invalid="ignore", divide="ignore"):  # infinite gains where K3 = 0
        closed = np.abs(loop_gain / (1 + loop_gain))
    above = np.nonzero(closed >= 1 / math.sqrt(2))[0]
    if above.size == 0:
        return math.nan
    k = above[-1]
    if k == len(frequencies) - 1:
        return float(frequencies[-1])
    # Interpolate the crossing in log-frequency, dB-magnitude.
    m0, m1 = 20 * np.log10(closed[k]), 20 * np.log10(closed[k + 1])
    target = -10 * math.log10(2)
    fraction = (m0 - target) / (m0 - m1) if m0 != m1 else 0.0
    logw = np.log10(frequencies[k]) + fraction * (
        np.log10(frequencies[k + 1]) - np.log10(frequencies[k])
    )
    return float(10**logw)


def loop_margins(loop_gain: np.ndarray, frequencies: np.ndarray) -> LoopMargins:
    """Gain crossover, phase margin and gain margin of a loop gain's frequency response."""
    magnitude = np.abs(loop_gain)
    phase = np.degrees(np.unwrap(np.angle(loop_gain)))
    above = np.nonzero(magnitude >= 1)[0]
    if above.size == 0 or above[-1] == len(frequencies) - 1:
        return LoopMargins(math.nan, math.nan, math.inf)
    k = above[-1]
    crossover = float(np.sqrt(frequencies[k] * frequencies[k + 1]))
    phase_at = 0.5 * (phase[k] + phase[k + 1])
    # Phase margin measured to the nearest odd multiple of -180 degrees.
    phase_margin = float(((phase_at + 180) % 360 + 360) % 360)
    if phase_margin > 180:
        phase_margin -= 360
    gain_margin_db = math.inf
    wrapped = (phase + 180) % 360 - 180
    for j in range(k, len(frequencies) - 1):
        if abs(wrapped[j]) > 170 and np.sign(wrapped[j]) != np.sign(wrapped[j + 1]):
            gain_margin_db = float(-20 * np.log10(max(magnitude[j], 1e-300)))
            break
    return LoopMargins(crossover, phase_margin, gain_margin_db)


def analyze_icov(
    controller: ct.StateSpace,
    inverter_inductance: float,
    inverter_resistance: float,
    capacitance: float,
    frequencies: np.ndarray | None = None,
) -> IcovAnalysis:
    """Read a grid-forming controller as an ICOV loop.

    Parameters
    ----------
    controller : control.StateSpace
        Continuous, inputs ``(v_err, i, i_inv)`` in that order, one output; ``u = K y``.
    inverter_inductance, inverter_resistance, capacitance : float
        ``L_i`` (H), ``R_i`` (ohm), ``C`` (F).
    frequencies : numpy.ndarray, optional
        rad/s; :func:`default_frequencies` by default.

    Returns
    -------
    IcovAnalysis

    Raises
    ------
    ValueError
        If the controller does not have three inputs and one output.

    Examples
    --------
    >>> Ki, Kv = 10.0, 0.5
    >>> K = ct.ss([], [], [], [[Ki * Kv, Ki, -Ki]])
    >>> a = analyze_icov(K, 1.5e-3, 0.1, 20e-6)
    >>> round(a.omega_i / (Ki / 1.5e-3), 1), float(a.max_mismatch_below_omega_i)
    (1.0, 0.0)
    """
    if controller.ninputs != 3 or controller.noutputs != 1:
        raise ValueError(
            "ICOV analysis needs a controller with inputs (v_err, i, i_inv) and one output, "
            f"got {controller.ninputs} inputs and {controller.noutputs} outputs"
        )
    w = default_frequencies() if frequencies is None else np.asarray(frequencies, dtype=float)
    # LU solves: python-control's Hessenberg evaluation is badly wrong on these stiff
    # controllers (poles to 1e12 rad/s), see hinf_controller.norms.
    response = frequency_response_lu(controller, w)
    k1, k2, k3 = response[:, 0, 0], response[:, 0, 1], response[:, 0, 2]
    s = 1j * w
    inner = k2 / (s * inverter_inductance + inverter_resistance)
    with np.errstate(divide="ignore", invalid="ignore"):
        outer = (k1 / k2) / (s * capacitance)
        mismatch = np.abs(k2 + k3) / np.maximum(np.abs(k2), np.abs(k3))
    omega_i = bandwidth(inner, w)
    omega_v = bandwidth(outer, w)
    band = w <= (omega_i if math.isfinite(omega_i) else w[-1])
    finite = mismatch[band][np.isfinite(mismatch[band])]
    return IcovAnalysis(
        frequencies=w,
        k1=k1,
        k2=k2,
        k3=k3,
        inner_loop=inner,
        outer_loop=outer,
        omega_i=omega_i,
        omega_v=omega_v,
        k2_k3_mismatch=mismatch,
        max_mismatch_below_omega_i=float(finite.max()) if finite.size else math.nan,
        inner_margins=loop_margins(inner, w),
        outer_margins=loop_margins(outer, w),
    )
