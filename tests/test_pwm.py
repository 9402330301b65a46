"""PWM timing alone: the switching instants of the H-bridge (inverter_plant.pwm)."""

import numpy as np
import pytest

from inverter_plant.pwm import MODULATIONS, carrier_jumps, duty_of, period_jumps


def bridge_levels(times, jumps, period, n=20_000):
    """The normalised bridge voltage on a fine grid of one period, from the jumps."""
    grid = (np.arange(n) + 0.5) * period / n
    return np.array([jumps[times <= t].sum() for t in grid])


@pytest.mark.parametrize("modulation", MODULATIONS)
@pytest.mark.parametrize("duty", [-1.0, -0.6, 0.0, 0.3, 0.95, 1.0])
def test_average_bridge_voltage_is_the_duty(modulation, duty):
    times, jumps = carrier_jumps(duty, modulation, 1.0)
    levels = bridge_levels(times, jumps, 1.0)
    assert abs(levels.mean() - duty) < 1e-3
    assert set(np.unique(levels)) <= {-1.0, 0.0, 1.0}
    assert levels[0] == levels[-1]  # the period ends at the level it starts with


@pytest.mark.parametrize("modulation", MODULATIONS)
def test_pulses_are_centred_on_the_carrier_peak(modulation):
    """The sampling instant (a carrier peak) is the centre of a pulse: the pattern is even."""
    times, jumps = carrier_jumps(0.37, modulation, 1.0)
    levels = bridge_levels(times, jumps, 1.0)
    np.testing.assert_array_equal(levels, levels[::-1])


def test_bipolar_pulse_widths():
    times, jumps = carrier_jumps(0.5, "bipolar", 1.0)
    levels = bridge_levels(times, jumps, 1.0, n=8)
    # -Vdc for (1 - m)/4, +Vdc for (1 + m)/2, -Vdc for (1 - m)/4.
    assert levels.tolist() == [-1, 1, 1, 1, 1, 1, 1, -1]


def test_unipolar_ripple_is_at_twice_the_carrier_frequency():
    times, jumps = carrier_jumps(0.4, "unipolar", 1.0)
    levels = bridge_levels(times, jumps, 1.0, n=1000)
    np.testing.assert_array_equal(levels[:500], levels[500:])
    assert (jumps > 0).sum() == 2


@pytest.mark.parametrize("modulation", MODULATIONS)
def test_control_period_repeats_the_carrier_period(modulation):
    one_t, one_j = carrier_jumps(-0.2, modulation, 1.0)
    times, jumps = period_jumps(-0.2, modulation, 1.0, 3)
    levels = bridge_levels(times, jumps, 3.0, n=3000)
    np.testing.assert_array_equal(levels, np.tile(bridge_levels(one_t, one_j, 1.0, 1000), 3))
    assert np.all(np.diff(times) >= 0.0)


def test_duty_is_clamped_at_the_dc_link():
    assert duty_of(200.0, 400.0) == (0.5, False)
    assert duty_of(400.0, 400.0) == (1.0, False)
    assert duty_of(401.0, 400.0) == (1.0, True)
    assert duty_of(-1e9, 400.0) == (-1.0, True)
