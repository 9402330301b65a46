"""One computation delay for the sampled plant, the switched bridge and the checked loop."""

import control
import numpy as np
import pytest

from inverter_plant.computation_delay import ComputationDelay


@pytest.mark.parametrize(("samples", "channels"), [(0, 1), (1, 1), (2, 1), (3, 2)])
def test_ring_and_statespace_delay_alike(samples, channels):
    """What the plants apply sample by sample is what the stability check's z^-d passes on."""
    rng = np.random.default_rng(samples * 10 + channels)
    commands = rng.normal(size=(12, channels))
    delay = ComputationDelay(samples, channels)
    applied = np.zeros(channels)
    ring = []
    for command in commands:
        delay.shift(command, applied)
        ring.append(applied.copy())
    response = control.forced_response(
        delay.statespace(1e-3), T=np.arange(12) * 1e-3, U=commands.T
    ).outputs
    np.testing.assert_array_equal(np.array(ring), np.atleast_2d(response).T)
    np.testing.assert_array_equal(np.array(ring)[samples:], commands[: 12 - samples])


def test_reset_empties_the_line():
    delay = ComputationDelay(2)
    applied = np.zeros(1)
    for value in (1.0, 2.0):
        delay.shift(np.array([value]), applied)
    delay.reset()
    delay.shift(np.array([3.0]), applied)
    assert applied[0] == 0.0


@pytest.mark.parametrize("samples", [-1, 1.5, True, "1"])
def test_refuses_what_is_not_a_sample_count(samples):
    with pytest.raises(ValueError, match="non-negative integer"):
        ComputationDelay(samples)
