"""Sine-triangle PWM of a single-phase H-bridge: where the bridge voltage switches.

The switching instants of one carrier period, and of one control period, as functions of the
duty; `inverter_plant.switched.SwitchedPlant` integrates the filter through them exactly.

Timing (regular-sampled, single-update symmetric PWM, as on a DSP)
-------------------------------------------------------------------
* The carrier is a triangle between -1 and +1 with period ``Tc = 1 / switching_frequency_hz``.
  The control period Ts must hold a whole number ``N = Ts / Tc`` of carrier periods; the carrier
  phase is chosen so that every sampling instant ``k Ts`` is a carrier **peak**. There the
  ripple of a regular-sampled PWM crosses its average (the peak is the centre of a pulse), so
  the sampled current is the average current, as on a DSP that samples synchronously with the
  carrier. This holds for the inductor currents (the integral of the pulse pattern); a filter
  capacitor integrates that triangular current once more, so its voltage is at a ripple
  *extremum* at the peak: with bipolar PWM the sampled capacitor voltage exceeds its period
  mean by up to ``Vdc Tc^2 / (32 L_i C)`` (1.04 V for the default LCL at ``m = 0``, 0.8 V at
  ``m = 0.6``), with unipolar PWM by about a tenth of that. A real DSP sees the same offset.
* The duty applied over ``[k, k+1)`` is fixed for the whole control period (the compare
  register is loaded once per period), so the N carrier periods of a control period are
  identical.
* Bipolar: leg A is high while ``m > carrier``, leg B is its complement; the bridge voltage is
  ``-Vdc`` for ``(1 - m) Tc / 4``, ``+Vdc`` for ``(1 + m) Tc / 2``, ``-Vdc`` for ``(1 - m) Tc / 4``
  in each carrier period (starting at the peak). Average: ``m Vdc``.
* Unipolar: leg A compares ``m``, leg B the mirrored ``-m``, with the same carrier; the bridge
  voltage is ``sign(m) Vdc`` for ``|m| Tc / 2`` twice per carrier period and 0 otherwise, so
  the ripple is at twice the carrier frequency. Average: ``m Vdc``.

"""

from __future__ import annotations

import numpy as np

#: Modulation schemes of the H-bridge.
MODULATIONS: tuple[str, ...] = ("bipolar", "unipolar")


def duty_of(command: float, dc_link_voltage: float) -> tuple[float, bool]:
    """The duty ``m = v_inv / Vdc`` clamped to [-1, 1], and whether it was clamped.

    Examples
    --------
    >>> duty_of(200.0, 400.0), duty_of(-500.0, 400.0)
    ((0.5, False), (-1.0, True))
    """
    duty = command / dc_link_voltage
    if duty > 1.0:
        return 1.0, True
    if duty < -1.0:
        return -1.0, True
    return duty, False


_BIPOLAR_JUMPS = np.array([-1.0, 2.0, -2.0])
_BIPOLAR_JUMPS.flags.writeable = False
_UNIPOLAR_JUMPS = np.array([1.0, -1.0, 1.0, -1.0])


def carrier_jumps(
    duty: float | np.ndarray, modulation: str, carrier_period: float
) -> tuple[np.ndarray, np.ndarray]:
    """Instants (from the carrier peak) and sizes of the jumps of ``v_bridge / Vdc``.

    One carrier period, starting from the level 0 just before the period; the level at the
    end of the period equals the level at its start.

    Parameters
    ----------
    duty : float or ndarray, shape (K,)
        ``m`` in [-1, 1]; an array gives the jumps of each of its duties.
    modulation : str
        ``bipolar`` or ``unipolar`` (see `MODULATIONS`).
    carrier_period : float
        ``Tc`` in s.

    Returns
    -------
    times : ndarray, shape (J,) or (K, J)
        The switching instants in s within ``[0, Tc)`` (``J`` = 3 bipolar, 4 unipolar).
    jumps : ndarray, shape (J,) or (K, J)
        The jump of the normalised bridge voltage at each instant. Bipolar: the same for
        every duty, shape (J,) (broadcast it against `times`) and read-only.

    Examples
    --------
    >>> times, jumps = carrier_jumps(0.5, "bipolar", 1.0)
    >>> times.tolist(), jumps.tolist()
    ([0.0, 0.125, 0.875], [-1.0, 2.0, -2.0])
    >>> carrier_jumps(np.array([0.5, -0.5]), "unipolar", 1.0)[0].tolist()
    [[0.125, 0.375, 0.625, 0.875], [0.125, 0.375, 0.625, 0.875]]
    """
    tc = carrier_period
    # The same expressions for a float and an array: np.array(...).T puts the jumps last.
    if modulation == "bipolar":
        # -1 until the falling carrier meets m, +1 until it meets m again rising.
        a = 0.25 * (1.0 - duty) * tc
        return np.array([0.0 * a, a, tc - a]).T, _BIPOLAR_JUMPS
    magnitude = abs(duty)
    # Leg A switches where the carrier meets m, leg B where it meets -m.
    alpha = 0.25 * (1.0 - magnitude) * tc
    beta = 0.25 * (1.0 + magnitude) * tc
    times = np.array([alpha, beta, tc - beta, tc - alpha]).T
    return times, np.multiply.outer(np.sign(duty), _UNIPOLAR_JUMPS)


def period_jumps(
    duty: float | np.ndarray, modulation: str, carrier_period: float, carriers: int
) -> tuple[np.ndarray, np.ndarray]:
    """Jumps of ``v_bridge / Vdc`` over a control period of `carriers` carrier periods.

    From level 0 at the start of the control period. As `carrier_jumps`, also for an array
    of duties (the jumps along the last axis; bipolar jumps of shape ``(J,)``).

    Examples
    --------
    >>> times, jumps = period_jumps(0.0, "unipolar", 1.0, 2)
    >>> times.size, float(jumps.sum())
    (8, 0.0)
    """
    times, jumps = carrier_jumps(duty, modulation, carrier_period)
    if carriers == 1:
        return times, jumps
    tc = carrier_period
    if modulation == "bipolar":
        # Only the first carrier period starts with a jump (from 0 to -1).
        inner_times, inner_jumps = times[..., 1:], jumps[..., 1:]
        all_times = [times[..., :1]] + [inner_times + i * tc for i in range(carriers)]
        all_jumps = [jumps[..., :1]] + [inner_jumps] * carriers
    else:
        all_times = [times + i * tc for i in range(carriers)]
        all_jumps = [jumps] * carriers
    return np.concatenate(all_times, axis=-1), np.concatenate(all_jumps, axis=-1)
