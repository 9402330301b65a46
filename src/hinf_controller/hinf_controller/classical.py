"""Classical controllers the paper compares its H-infinity designs with.

Both follow the H-infinity controllers' convention, ``u = K y`` on the error measurements, so
every law runs through the same discretization and the same node.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def pi_inverse_based(inductance: float, resistance: float, bandwidth: float) -> ct.StateSpace:
    """The paper's inverse-based PI for an L filter, ``Gc = (omega_bw / s) Gp^-1``.

    With ``Gp = 1 / (s L + R)`` this is ``Kp + Ki / s`` with ``Kp = omega_bw L`` and
    ``Ki = omega_bw R``, and the loop gain is exactly ``omega_bw / s``.

    Parameters
    ----------
    inductance, resistance : float
        H, ohm.
    bandwidth : float
        Target closed-loop bandwidth ``omega_bw``, rad/s.

    Returns
    -------
    control.StateSpace
        Input ``i_err``, output ``v_inv``.

    Examples
    --------
    >>> K = pi_inverse_based(2e-3, 0.2, 2 * math.pi * 100)
    >>> round(float(K.D[0, 0]), 4)  # Kp = omega_bw * L
    1.2566
    """
    bandwidth = _positive("bandwidth", bandwidth)
    kp = bandwidth * _positive("inductance", inductance)
    ki = bandwidth * float(resistance)
    return ct.ss(ct.tf([kp, ki], [1, 0]), inputs=["i_err"], outputs=["v_inv"], name="PI")


def classical_icov(
    inverter_inductance: float,
    capacitance: float,
    omega_i: float,
    omega_v: float,
    grid_frequency: float,
    control_input: str = "v_inv",
    resonant_gain_ratio: float = 100.0,
    resonant_bandwidth: float = 20.0,
) -> ct.StateSpace:
    """A classical ICOV controller designed from the two target bandwidths.

    Inner loop: proportional, ``Ki = omega_i L_i``, so ``l_i = Ki / (s L_i + R_i)`` crosses 0 dB
    near ``omega_i``. Outer loop: proportional-resonant,
    ``Kv(s) = Kp (1 + h * 2 w_c s / (s^2 + 2 w_c s + w_r^2))`` with ``Kp = omega_v C``, so
    ``l_v = Kv / (s C)`` crosses near ``omega_v`` and has high gain at the grid frequency. The
    controller is ``u = Ki (Kv (v* - v) + i - i_inv)``, i.e. ``K = [Ki Kv, Ki, -Ki]``.

    Parameters
    ----------
    inverter_inductance, capacitance : float
        ``L_i`` (H), ``C`` (F).
    omega_i, omega_v : float
        Target inner and outer bandwidths, rad/s.
    grid_frequency : float
        ``w_r``, rad/s: the resonant term's centre.
    control_input : str
        Name of the controller's output (``v_inv`` or the paper's ``u``).
    resonant_gain_ratio : float
        ``h``: resonant gain at ``w_r`` relative to the proportional gain.
    resonant_bandwidth : float
        ``w_c``, rad/s: width of the resonant peak (sets how fast amplitude errors settle).

    Returns
    -------
    control.StateSpace
        Inputs ``v_err, i, i_inv``; order 2.

    Examples
    --------
    >>> K = classical_icov(1.5e-3, 20e-6, 2 * math.pi * 2000, 2 * math.pi * 200, 2 * math.pi * 60)
    >>> K.ninputs, K.nstates
    (3, 2)
    """
    ki = _positive("omega_i", omega_i) * _positive("inverter_inductance", inverter_inductance)
    kp = _positive("omega_v", omega_v) * _positive("capacitance", capacitance)
    w_r = _positive("grid_frequency", grid_frequency)
    h = _positive("resonant_gain_ratio", resonant_gain_ratio)
    w_c = _positive("resonant_bandwidth", resonant_bandwidth)
    kv = kp * (1 + ct.tf([2 * h * w_c, 0], [1, 2 * w_c, w_r**2]))
    # One output summing the three channels: Ki Kv on v_err, +Ki on i, -Ki on i_inv.
    voltage_channel = ct.ss(ki * kv)
    A, B = voltage_channel.A, np.hstack([voltage_channel.B, np.zeros((voltage_channel.nstates, 2))])
    C = voltage_channel.C
    D = np.array([[voltage_channel.D[0, 0], ki, -ki]])
    return ct.ss(
        A,
        B,
        C,
        D,
        inputs=["v_err", "i", "i_inv"],
        outputs=[control_input],
        name="ICOV",
    )
