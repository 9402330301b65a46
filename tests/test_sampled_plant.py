"""The plant protocol of SampleLoop: both plants provide it, and SampleLoop needs nothing else."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.models import lcl_grid_following_plant
from inverter_plant.parameters import LclParameters
from inverter_plant.protection import ProtectionLimits
from inverter_plant.sample_loop import SampleLoop
from inverter_plant.sampled_plant import SampledPlant
from inverter_plant.switched import SwitchedPlant

PARAMETERS = LclParameters()
MODEL = lcl_grid_following_plant(PARAMETERS)
MEMBERS = ("model", "sample_time", "sample", "measurement", "signals", "step")


def _plants():
    ts = PARAMETERS.sample_time
    return {
        "averaged": DiscretePlant(MODEL, ts, 1),
        "switched": SwitchedPlant(MODEL, ts, dc_link_voltage=PARAMETERS.dc_link_voltage),
    }


class _OnlyTheProtocol:
    """A plant seen through the protocol's members only: anything else raises."""

    def __init__(self, plant):
        object.__setattr__(self, "_plant", plant)

    def __getattr__(self, name):
        if name not in MEMBERS:
            raise AttributeError(f"SampleLoop used {name!r}, which SampledPlant does not list")
        return getattr(object.__getattribute__(self, "_plant"), name)


def _run(plant, samples: int = 40) -> np.ndarray:
    timeline = Timeline(
        MODEL.exogenous_inputs,
        PARAMETERS.sample_time,
        [SignalStep(0, MODEL.exogenous_inputs[0], 10.0, frequency_hz=50.0)],
        end_sample=samples - 1,
    )
    loop = SampleLoop(MODEL, timeline, ProtectionLimits(), 1, plant=plant)
    rows = []
    while not loop.finished:
        _, y = loop.measurement()
        rows.append(loop.apply(np.array([-0.5 * y[0]])))
    return np.array(rows)


def test_the_protocol_lists_what_sample_loop_uses():
    assert set(MEMBERS) == {name for name in dir(SampledPlant) if not name.startswith("_")} | set(
        SampledPlant.__annotations__
    )


@pytest.mark.parametrize("kind", ["averaged", "switched"])
def test_both_plants_satisfy_the_protocol_with_its_signatures(kind):
    plant = _plants()[kind]
    assert isinstance(plant, SampledPlant)
    for name in ("measurement", "signals", "step"):
        expected = list(inspect.signature(getattr(SampledPlant, name)).parameters)
        assert list(inspect.signature(getattr(type(plant), name)).parameters) == expected


def test_an_object_without_step_is_not_a_sampled_plant():
    class NoStep:
        model, sample_time, sample = MODEL, PARAMETERS.sample_time, 0

        def measurement(self, exogenous):
            return np.zeros(3)

        def signals(self, exogenous, control=None):
            return np.zeros(5)

    assert not isinstance(NoStep(), SampledPlant)


@pytest.mark.parametrize("kind", ["averaged", "switched"])
def test_sample_loop_runs_on_the_protocols_members_alone(kind):
    direct = _run(_plants()[kind])
    through_protocol = _run(_OnlyTheProtocol(_plants()[kind]))
    assert direct.shape == (40, len(direct[0]))
    np.testing.assert_array_equal(through_protocol, direct)


@pytest.mark.parametrize("kind", ["averaged", "switched"])
def test_reset_sets_a_state_and_refuses_a_bad_one_unchanged(kind):
    plant = _plants()[kind]
    n = len(MODEL.state_names)
    plant.reset(np.arange(1.0, n + 1.0))
    assert plant.state.tolist() == list(np.arange(1.0, n + 1.0)) and plant.sample == 0
    for bad in (np.ones(n + 1), np.full(n, np.nan)):
        with pytest.raises(ValueError, match=f"state must be {n} finite values"):
            plant.reset(bad)
        assert plant.state.tolist() == list(np.arange(1.0, n + 1.0))
    plant.reset()
    assert not plant.state.any()
