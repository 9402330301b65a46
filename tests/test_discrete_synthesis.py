"""Discrete-time H-infinity synthesis with the computation delay in the model: the core module,
the configuration that selects it, the design pipeline, and the controller node's synthesize
service with ``synthesis_domain = discrete``."""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest
from ros_helpers import Spinner, call

from hinf_controller.config import ConfigError, ControllerConfig
from hinf_controller.design import design_controller, plant_loop
from hinf_controller.discrete_loop import discrete_closed_loop, discrete_stability
from hinf_controller.discrete_synthesis import (
    DiscreteSynthesisOptions,
    _discrete_level,
    discrete_generalized_plant,
    discrete_synthesis,
)
from hinf_controller.norms import hinf_norm_ab13dd, hinf_norm_sweep
from hinf_controller.synthesis import SynthesisError, closed_loop

DISCRETE = ControllerConfig(synthesis_domain="discrete")


@pytest.fixture(scope="module")
def case_iv():
    gp = discrete_generalized_plant(DISCRETE)
    return gp, discrete_synthesis(gp)


def test_discrete_synthesis_with_the_delay_in_the_model_is_stable_in_the_sampled_loop(case_iv):
    gp, result = case_iv
    config = DISCRETE
    assert gp.system.dt == config.sample_time
    # Plant (3) + delay (1) + Ws (5) + Wu (1) + Wd (1).
    assert gp.system.nstates == 11
    K = result.controller
    assert K.dt == config.sample_time and (K.ninputs, K.noutputs) == (3, 1)
    # The sampled loop: exact ZOH plant, the controller as synthesized, one sample delay.
    plant_d = ct.c2d(plant_loop(config), config.sample_time, "zoh")
    stable, radius = discrete_stability(plant_d, K, config.computation_delay_samples)
    assert stable and radius < 1
    # The weighted discrete closed loop, rebuilt here, has the norm the search reports, by both
    # methods (the sweep by LU here, independent of the modal sweep the search used).
    lft = closed_loop(gp, K)
    cl = ct.ss(lft.A, lft.B, lft.C, lft.D, config.sample_time)
    sweep, peak = hinf_norm_sweep(cl, method="lu")
    assert 0 < peak <= math.pi / config.sample_time
    assert sweep == pytest.approx(result.norm.ab13dd, rel=0.01)
    assert hinf_norm_ab13dd(cl)[0] == pytest.approx(result.norm.ab13dd, rel=1e-9)
    assert result.norm.value <= result.gamma * 1.01
    assert result.norm.value >= result.gamma / 1.01**3  # gamma is near-optimal, not loose
    # The sampled loop's poles are among the weighted closed loop's (weights add poles).
    sampled = np.linalg.eigvals(
        discrete_closed_loop(plant_d, K, config.computation_delay_samples).A
    )
    weighted = np.linalg.eigvals(cl.A)
    for pole in sampled:
        assert np.min(np.abs(weighted - pole)) < 1e-6 * max(1.0, abs(pole))
    # The search log ends on the one fully verified level; below the optimum nothing passes.
    assert result.trials[-1].verified and result.trials[-1].gamma == result.gamma
    assert sum(t.verified for t in result.trials) == 1
    trial, outcome = _discrete_level(gp, DiscreteSynthesisOptions())(result.gamma / 1.05, False)
    assert outcome is None and not trial.verified


def test_a_seeded_discrete_search_finds_the_same_level_in_fewer_steps(case_iv):
    gp, cold = case_iv
    seeded = discrete_synthesis(gp, seed_gamma=cold.gamma)
    assert seeded.gamma == pytest.approx(cold.gamma, rel=0.011)
    assert len(seeded.trials) <= len(cold.trials)


def test_discrete_synthesis_refuses_a_continuous_plant_and_missing_ranks():
    from hinf_controller.generalized_plant import build_generalized_plant

    config = ControllerConfig()
    continuous = build_generalized_plant(config.plant_model(), config.weights(), 1e-5)
    with pytest.raises(SynthesisError, match="discrete-time generalized plant"):
        discrete_synthesis(continuous)
    with pytest.raises(ValueError, match="noise_weight > 0"):
        discrete_generalized_plant(config.replace(noise_weight=0.0))


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"synthesis_domain": "sampled"}, "must be one of continuous, discrete"),
        ({"synthesis_domain": "discrete", "law": "icov"}, "for law hinf only"),
        ({"synthesis_domain": "discrete", "noise_weight": 0.0}, "needs noise_weight > 0"),
        (
            {"synthesis_domain": "discrete", "plant": "lcl_grid_following", "noise_weight": 0.0},
            "grid_forming plant",
        ),
    ],
)
def test_config_refuses_what_the_discrete_synthesis_cannot_do(changes, reason):
    with pytest.raises(ConfigError, match=f"^synthesis_domain: .*{reason}"):
        ControllerConfig.from_mapping(changes)


def test_design_pipeline_synthesizes_in_discrete_time_when_asked(case_iv):
    _, result = case_iv
    design = design_controller(DISCRETE)
    assert design.continuous is None and design.discretization is None
    assert design.continuous_stable is None
    assert design.discrete_stable and design.discrete_spectral_radius < 1
    assert design.synthesis.gamma == result.gamma
    np.testing.assert_array_equal(design.discrete.A, result.controller.A)
    summary = design.summary()
    json.dumps(summary, allow_nan=False)  # strict JSON
    assert summary["synthesis_domain"] == "discrete"
    assert summary["gamma"] == result.gamma and summary["discretization"] is None
    assert summary["controller_order"] == summary["discrete_order"] == result.controller.nstates
    # The per-sample law is the synthesized one, at the control period.
    law = design.discrete_controller()
    assert law.sample_time == DISCRETE.sample_time
    # The same configuration in the continuous domain designs a different controller.
    continuous = design_controller(ControllerConfig())
    assert continuous.continuous is not None
    assert continuous.summary()["synthesis_domain"] == "continuous"


# --- the controller node -------------------------------------------------------------------


@pytest.mark.ros
def test_controller_node_synthesizes_in_discrete_time_through_its_service(
    isolated_context,
):
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from hinf_controller.controller_node import ControllerNode
    from inverter_plant.node_runtime import make_executor
    from inverter_plant.ros_names import SYNTHESIZE_SERVICE

    node = ControllerNode(
        context=isolated_context,
        parameter_overrides=[Parameter("synthesize_on_start", value=False)],
    )
    client_node = Node("test_discrete_client", context=isolated_context)
    executor = make_executor("events", context=isolated_context)
    for each in (node, client_node):
        executor.add_node(each)
    spinner = Spinner(executor)
    client = client_node.create_client(Trigger, SYNTHESIZE_SERVICE)
    try:
        # Refused as a setting, with the reason; the node keeps its configuration.
        (refused,) = node.set_parameters([Parameter("synthesis_domain", value="sampled")])
        assert not refused.successful and refused.reason.startswith("synthesis_domain:")
        (accepted,) = node.set_parameters([Parameter("synthesis_domain", value="discrete")])
        assert accepted.successful, accepted.reason
        assert node.config.synthesis_domain == "discrete"
        response = call(client, Trigger.Request(), timeout=120.0)
        summary = json.loads(response.message)
        assert response.success, summary
        assert summary["synthesis_domain"] == "discrete"
        assert summary["discrete_stable"] is True and summary["discrete_spectral_radius"] < 1
        assert summary["norm_ab13dd"] <= summary["gamma"] * 1.01
        assert summary["norm_sweep"] == pytest.approx(summary["norm_ab13dd"], rel=0.01)
        reference = discrete_synthesis(discrete_generalized_plant(DISCRETE))
        assert summary["gamma"] == pytest.approx(reference.gamma, rel=1e-12)
        assert node._active.design.continuous is None
    finally:
        client_node.destroy_client(client)
        spinner.stop()
        for each in (node, client_node):
            executor.remove_node(each)
            each.destroy_node()
