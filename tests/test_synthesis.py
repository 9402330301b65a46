"""Generalized plants and the verified H-infinity synthesis, on the paper's three problems."""

import math

import numpy as np
import pytest

from hinf_controller.config import ControllerConfig
from hinf_controller.generalized_plant import build_generalized_plant
from hinf_controller.norms import hinf_norm_ab13dd, hinf_norm_sweep
from hinf_controller.synthesis import (
    GammaTrial,
    SynthesisError,
    SynthesisOptions,
    check_assumptions,
    closed_loop,
    sb10ad_gamma,
    search_gamma,
    synthesize,
)

CASE_IV = ControllerConfig()  # the defaults are the paper's Table II case IV


def problem(config: ControllerConfig):
    return build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)


def test_grid_forming_generalized_plant_has_the_paper_partition():
    gp = problem(CASE_IV)
    assert gp.exogenous == ("v_ref", "d", "n_v_err", "n_i", "n_i_inv")
    assert gp.regulated == ("z_s", "z_u")
    assert gp.measurements == ("v_err", "i", "i_inv")
    blocks = gp.partition()
    # y = measurements + noise: D21 is [reference feedthrough | noise_weight * I].
    assert np.allclose(blocks["D21"][:, 2:], 1e-5 * np.eye(3))
    assert np.allclose(blocks["D21"][:, 0], [1, 0, 0])
    assert np.allclose(blocks["D22"], 0)
    # Plant (3) + Ws (5) + Wu (1) + Wd (1) states.
    assert gp.system.nstates == 10


def test_a_fast_weight_pole_is_no_zero_on_the_imaginary_axis():
    """Case IV in the paper's formulation with Wd = 1e9/(s+1e9): unbalanced, AB08ND found a
    zero at -4.5e-20 there and the synthesis was refused; the same weight scaled by 1/120
    found none. Balanced, neither does, and the synthesis verifies."""
    gp = problem(CASE_IV.replace(formulation="paper", disturbance_weight="1e9/(s+1e9)"))
    assert check_assumptions(gp) == []
    result = synthesize(gp)
    assert result.norm.value <= result.gamma * 1.01


def test_missing_noise_channels_are_named_as_the_failed_assumption():
    gp = problem(CASE_IV.replace(noise_weight=0.0))
    failures = check_assumptions(gp)
    assert any("D21 is not of full row rank" in f for f in failures)
    with pytest.raises(SynthesisError, match="D21"):
        synthesize(gp)


def test_sb10ad_reports_a_gamma_the_closed_loop_does_not_achieve_with_large_noise():
    """The issue's measurement: with noise weight 1e-3 the optimum SB10AD reports (about 3.4)
    is far below what any controller achieves, because sensor noise on v*-v passes to Ws e
    with |Ws(j w_r)| ~ 2.9e4 where the loop must track. The verified search finds ~28.6."""
    gp = problem(CASE_IV.replace(noise_weight=1e-3))
    estimate = sb10ad_gamma(gp)
    assert estimate < 4
    result = synthesize(gp)
    floor = 1e-3 * abs(gp.weights.sensitivity.tf(1j * 2 * math.pi * 60))
    assert result.norm.value == pytest.approx(floor, rel=0.02)
    assert result.gamma > 7 * estimate
    assert result.norm.ab13dd_frequency == pytest.approx(2 * math.pi * 60, rel=1e-3)


@pytest.mark.parametrize("formulation", ["physical", "paper"])
def test_case_iv_controller_is_stabilizing_with_its_norm_verified(formulation):
    gp = problem(CASE_IV.replace(formulation=formulation))
    result = synthesize(gp)
    assert np.all(result.closed_loop_poles.real < 0)
    assert result.norm.value <= result.gamma * 1.01
    # Recompute the closed loop and its norm independently of the search.
    cl = closed_loop(gp, result.controller)
    ab13dd, _ = hinf_norm_ab13dd(cl)
    sweep, _ = hinf_norm_sweep(cl)
    assert ab13dd == pytest.approx(sweep, rel=0.01)
    assert ab13dd <= result.gamma * 1.01
    # The search log ends on the accepted level and no level below it verified.
    accepted = [t for t in result.trials if t.verified]
    assert min(t.gamma for t in accepted) == pytest.approx(result.gamma)


def test_lcl_paper_weights_give_a_stabilizing_controller():
    """control.hinfsyn's controller at the optimum destabilizes this loop (measured: poles at
    Re +4.8e3); the backed-off central controller must not."""
    config = ControllerConfig(
        plant="lcl_grid_following",
        sensitivity_weight=(
            "100/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)"
            "*(s^2+2*w_res*s+w_res^2)/(s^2+0.002*w_res*s+w_res^2)"
        ),
        control_weight="0.01*(s/1e3+1)/(s/1e7+1)",
        disturbance_weight="1/120",
        noise_weight=0.0,
    )
    result = synthesize(problem(config))
    assert np.all(result.closed_loop_poles.real < 0)
    assert result.norm.value <= result.gamma * 1.01


def test_dc_problem_needs_a_nonzero_control_weight():
    config = ControllerConfig(
        plant="l_filter",
        sensitivity_weight="(s/2+2*pi*100)/(s+1e-3*2*pi*100)",
        control_weight="1e-4",
        disturbance_weight="1/120",
        noise_weight=0.0,
    )
    result = synthesize(problem(config))
    assert np.all(result.closed_loop_poles.real < 0)
    # Ws1 S is bounded by gamma: |S(0)| <= gamma / |Ws1(0)| = gamma * eps.
    assert result.gamma < 2.5


def threshold_level(admissible, verifiable, log):
    """A level step that passes the cheap test above `admissible`, the full one above
    `verifiable`; it records what it was asked."""

    def level(gamma, verify):
        log.append((gamma, verify))
        ok = gamma > (verifiable if verify else admissible)
        return GammaTrial(gamma, ok and verify, "ok" if ok else "refused", 1.3 * gamma), (
            gamma if ok else None
        )

    return level


@pytest.mark.parametrize("start", [1e-3, 1.0, 2.9, 3.0, 1e6])
def test_gamma_search_brackets_the_cheap_boundary_from_any_start(start):
    log = []
    gamma, outcome, trials = search_gamma(
        threshold_level(3.0, 0.0, log), start, gamma_rtol=0.01, max_iterations=60
    )
    assert outcome == gamma
    assert 3.0 < gamma <= 3.0 * 1.01
    assert len(trials) == len(log) < 30
    assert [t.gamma for t in trials] == [g for g, _ in log]
    assert sum(verify for _, verify in log) == 1  # one full verification


def test_gamma_search_moves_up_and_bisects_with_the_full_test_when_verification_fails():
    log = []
    gamma, _, trials = search_gamma(
        threshold_level(3.0, 4.0, log),
        1.0,
        gamma_rtol=0.01,
        max_iterations=60,
        move_up=lambda g, trial: 1.5 * g,
    )
    assert 4.0 < gamma <= 4.0 * 1.01
    full = [g for g, verify in log if verify]
    assert len(full) > 2 and trials[-1].gamma in full
    # Without refining, the first verified level stands (the discrete synthesis' rule).
    gamma, _, _ = search_gamma(
        threshold_level(3.0, 4.0, []),
        1.0,
        gamma_rtol=0.01,
        max_iterations=60,
        move_up=lambda g, trial: 2 * g,
        refine=False,
    )
    assert 6.0 < gamma <= 8.0 * 1.01


def test_gamma_search_failures_name_the_last_levels():
    with pytest.raises(SynthesisError, match="no admissible controller found.*refused"):
        search_gamma(threshold_level(math.inf, 0.0, []), 1.0, gamma_rtol=0.01, max_iterations=20)
    with pytest.raises(SynthesisError, match="no controller verified"):
        search_gamma(
            threshold_level(3.0, math.inf, []),
            1.0,
            gamma_rtol=0.01,
            max_iterations=40,
            max_verifications=3,
        )


def test_cold_and_seeded_searches_verify_the_same_level_without_sb10ad():
    gp = problem(CASE_IV)
    cold = synthesize(gp)
    assert math.isnan(cold.gamma_sb10ad)  # SB10AD is not run unless asked
    seeded = synthesize(gp, SynthesisOptions(initial_gamma=cold.gamma * 1.2, bracket_factor=1.05))
    assert seeded.gamma == pytest.approx(cold.gamma, rel=0.011)
    assert len(seeded.trials) < len(cold.trials) + 3
    for result in (cold, seeded):
        assert result.trials[-1].verified and result.trials[-1].gamma == result.gamma
        assert np.all(result.closed_loop_poles.real < 0)
        assert result.norm.value <= result.gamma * 1.01
        # No stabilizing level more than gamma_rtol (and the backoff) below the result.
        refused = [t.gamma for t in result.trials if not t.verified and "unstable" in t.reason]
        assert max(refused) >= result.gamma / 1.0201


def test_sb10ad_estimate_is_reported_when_asked_and_below_the_verified_level():
    gp = problem(CASE_IV)
    result = synthesize(gp, SynthesisOptions(sb10ad_estimate=True))
    assert result.gamma_sb10ad == pytest.approx(sb10ad_gamma(gp), rel=1e-4)
    assert result.gamma_sb10ad <= result.gamma * 1.01
