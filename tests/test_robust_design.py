"""The robust design (issue 13 item 5): its analysis over the default set, the lower bound's
controller-independent ceiling, the verdict rule, and the load steps in process."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.optimize

from hinf_controller.config import ConfigError, ControllerConfig
from hinf_controller.design import design_controller
from hinf_controller.discrete_synthesis import discrete_generalized_plant
from hinf_controller.generalized_plant import build_generalized_plant
from hinf_controller.margins import bracket_note, set_verdict
from hinf_controller.robust_stability import (
    SampledLoop,
    analyze_robustness,
    lower_bound_ceiling,
    monte_carlo,
    mu_sweep,
    well_posedness_search,
    worst_case_search,
    zero_controller,
)
from scenario_runner.experiment import load_experiment


@pytest.fixture(scope="module")
def robust():
    experiment = load_experiment("grid_forming_robust")
    return experiment, design_controller(experiment.controller)


@pytest.fixture(scope="module")
def case_iv():
    experiment = load_experiment("grid_forming_case_iv")
    return experiment, design_controller(experiment.controller)


def test_design_load_resistance_is_validated_and_changes_the_design():
    with pytest.raises(ConfigError, match="design_load_resistance: applies to synthesis_domain"):
        ControllerConfig(design_load_resistance=1e9)
    with pytest.raises(ConfigError, match="design_load_resistance: must be a finite number"):
        ControllerConfig(synthesis_domain="discrete", design_load_resistance=-1.0)
    nominal = design_controller(ControllerConfig(synthesis_domain="discrete"))
    open_circuit = design_controller(
        ControllerConfig(synthesis_domain="discrete", design_load_resistance=1e9)
    )
    assert not math.isclose(nominal.synthesis.gamma, open_circuit.synthesis.gamma, rel_tol=1e-3)


def test_uncertainty_weight_is_validated_and_bounds_the_input_complementary_sensitivity():
    with pytest.raises(ConfigError, match="uncertainty_weight: applies to synthesis_domain"):
        ControllerConfig(uncertainty_weight="1")
    with pytest.raises(ConfigError, match="uncertainty_weight: must be text"):
        ControllerConfig(synthesis_domain="discrete", uncertainty_weight=2.0)
    with pytest.raises(ConfigError, match="uncertainty_weight: weight 'Wdel': unstable"):
        ControllerConfig(synthesis_domain="discrete", uncertainty_weight="1/(s-1)")
    config = ControllerConfig(synthesis_domain="discrete", uncertainty_weight="3")
    assert config.weights().uncertainty.text == "3"
    assert ControllerConfig(synthesis_domain="discrete").weights().uncertainty is None
    with pytest.raises(ValueError, match="discrete generalized plant only"):
        build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)
    gp = discrete_generalized_plant(config)
    assert gp.exogenous[-1] == "w_del" and gp.regulated == ("z_s", "z_u", "z_del")
    design = design_controller(config)
    # The channel w_del -> z_del of the verified closed loop is Wdel T_i, bounded by gamma.
    channel = design.synthesis.closed_loop[2, len(gp.exogenous) - 1]
    frequencies = np.linspace(1.0, 0.999 * math.pi / config.sample_time, 400)
    gain = np.asarray(channel.frequency_response(frequencies).magnitude).ravel()
    assert gain.max() <= design.synthesis.gamma * 1.01
    # T_i (w_del -> u_command, unweighted) at high frequency is the loop's, not zero.
    assert 0.01 < gain[-1] / 3.0
    plain = design_controller(ControllerConfig(synthesis_domain="discrete"))
    assert design.synthesis.gamma > plain.synthesis.gamma  # the added channel costs gamma


def test_set_verdict_both_ways():
    assert set_verdict(1.0, None) == "yes"
    assert set_verdict(1.3, 2.0) == "yes"
    assert set_verdict(0.17, 0.34) == "no"
    assert set_verdict(None, 0.999) == "no"
    assert set_verdict(0.13, 1.8) == "undecided"
    assert set_verdict(0.99, None) == "undecided"
    assert set_verdict(0.5, 1.0) == "undecided"  # upper must be below 1 for "no"
    assert set_verdict(math.nan, None) == "undecided"
    # Crossed (the certificate of the Radau model above a destabilizing ZOH point): the
    # point decides, and the note says why the bracket crosses.
    assert set_verdict(1.004, 0.998) == "no"
    assert bracket_note(0.17, 0.34) is None and bracket_note(0.5, None) is None
    note = bracket_note(0.4802, 0.4774, 0.0239)
    assert "0.4802 is 0.59 % above" in note and "2.4 %" in note and "at most 0.4774" in note


def test_lower_bound_ceiling_does_not_depend_on_the_controller(robust, case_iv):
    """At z = infinity the real-mu bound is the plant LFT's: the same with any controller, and
    no larger than the scale of an ill-posed point found by brute force."""
    config = case_iv[0].controller
    ceiling = lower_bound_ceiling(config)
    # 2.14 over the default set with the real bound (0.697 with the complex one).
    assert 1.5 < ceiling < 3.0
    loop = SampledLoop(config, zero_controller(config))
    lft = loop.plant_lft
    scale, delta = well_posedness_search(lft.A, lft.index, loop.n_parameters)
    # An ill-posed point: the margin (of the LFT model) of every controller is at most its scale.
    assert abs(np.linalg.det(np.eye(lft.size) - lft.A * delta[lft.index][None, :])) < 1e-8
    assert ceiling <= scale * (1 + 1e-9)
    for controller in (zero_controller(config), robust[1].discrete, case_iv[1].discrete):
        sweep = mu_sweep(SampledLoop(config, controller), 1, n_grid=4, n_refine=0)
        assert sweep.margin_lower <= ceiling * (1 + 1e-6)
        assert 1.0 / sweep.at_infinity == pytest.approx(ceiling, rel=1e-6)
        assert sweep.at_infinity <= sweep.at_infinity_complex * (1 + 1e-12)


def test_robust_design_over_the_default_set(robust):
    """No destabilizing point in the set (case IV has one at 0.34 of it) nor in the set grown
    1.9 times (L_g then at 5 % of its nominal value): the centre, the vertices, the axis points
    and 48 Monte Carlo points there, and the analysis's search finds none below 1.5 times the
    set; the real-mu lower bound at least 1. One analysis: minutes here (the real-mu sweep),
    the slowest test of this file."""
    experiment, design = robust
    config = experiment.controller
    assert design.discrete_stable
    loop = SampledLoop(config, design.discrete)
    n = loop.n_parameters
    grown = 1.9
    corners = [np.array(c) for c in itertools.product((-grown, grown), repeat=n)]
    axes = [grown * sign * np.eye(n)[i] for i in range(n) for sign in (-1.0, 1.0)]
    radii = [loop.spectral_radius(p, 1) for p in corners + axes]
    radii += list(monte_carlo(loop, 1, 48, 0, grown)[1])
    assert max(radii) < 1.0, max(radii)
    result = analyze_robustness(config, design.discrete, n_samples=60)
    # The vertex ray's crossing (test above) is the upper bound now.
    assert result["margin_upper"] is not None and 1.9 < result["margin_upper"] < 1.935
    assert result["monte_carlo"]["unstable_fraction"] == 0.0
    # Issue 13 item 5: the real-mu lower bound certifies the whole set, and stays below the
    # destabilizing point the grown set has (the vertex ray crosses at about 1.93).
    assert 1.0 <= result["margin_lower"] <= (result["margin_upper"] or math.inf)
    beyond = 1.95 * np.array([-1.0, -1.0, -1.0, 1.0])  # L_i, C, L_g low, load high
    assert loop.spectral_radius(beyond, 1) >= 1.0
    assert result["margin_lower"] < 1.95
    assert result["margin_lower"] <= lower_bound_ceiling(experiment.controller)
    assert result["margin_lower_complex"] < result["margin_lower"]
    assert set_verdict(result["margin_lower"], result["margin_upper"]) == "yes"


def test_worst_case_search_follows_the_vertex_rays(robust):
    """The robust design's first destabilizing point lies on a vertex ray (L_i, C, L_g low,
    load high: a real pole leaving through z = -1 at about 1.93 times the set), which the
    rays through the worst points at scale 1 and the local maximization missed (none found to
    1.998): the search scans every vertex ray, so its upper bound is that point."""
    experiment, design = robust
    loop = SampledLoop(experiment.controller, design.discrete)
    points, _ = monte_carlo(loop, 1, 100, 0)
    worst = worst_case_search(loop, 1, samples=points)
    vertex = np.array([-1.0, -1.0, -1.0, 1.0])
    assert worst.unstable and worst.spectral_radius >= 1.0
    assert loop.stack_spectral_radius(worst.delta, 1) >= 1.0
    # Bisected on that ray: at most the ray's crossing (to the search's tolerance), which the
    # stack's loop puts between 1.93 and 1.935.
    crossing = scipy.optimize.brentq(
        lambda t: loop.spectral_radius(t * vertex, 1) - 1.0, 1.9, 1.95, xtol=1e-9
    )
    assert 1.93 < crossing < 1.935
    assert worst.scale <= crossing * (1 + 1e-3)
    poles = np.linalg.eigvals(loop.closed_loop_matrix(worst.delta, 1))
    largest = poles[np.argmax(np.abs(poles))]
    assert abs(largest.imag) < 1e-9 and largest.real < -1.0 + 1e-6  # through z = -1


def test_robust_design_meets_table_i(robust):
    from scenario_runner.closed_loop import simulate
    from scenario_runner.study.evaluation import run_fields
    from scenario_runner.study.verdicts import works

    experiment, design = robust
    record = {"status": "ok", "discrete_stable": design.discrete_stable}
    record.update(run_fields(experiment, simulate(experiment, design)))
    assert works(record), record


def test_load_steps_robust_rides_through_case_iv_trips(robust, case_iv):
    """The shipped load-step experiment (plant-parameter steps in the sample loop): the robust
    design runs to the end; case IV's controller on the same timeline trips while the load is
    off (its loop's spectral radius at open circuit is above 1)."""
    import dataclasses

    from scenario_runner.closed_loop import simulate

    steps = load_experiment("grid_forming_load_steps")
    assert steps.controller == robust[0].controller
    recording = simulate(steps, design_controller(steps.controller))
    assert recording.trip_reason is None
    assert recording.data.shape[0] == steps.timeline.end_sample + 1
    assert np.all(np.isfinite(recording.data))
    fields = {
        f.name: getattr(case_iv[0].controller, f.name)
        for f in dataclasses.fields(case_iv[0].controller)
        if f.name not in ("plant", "formulation", "plant_parameters")
    }
    other = steps.with_controller(**fields)
    tripped = simulate(other, case_iv[1])
    assert tripped.trip_reason is not None and "over-current" in tripped.trip_reason
    assert 0.25 < (tripped.data.shape[0] - 1) * steps.sample_time < 0.35


def _record(ratio: float, set_radius: float | None, works_nominal: bool = True) -> dict:
    record = {
        "status": "ok",
        "discrete_stable": True,
        "simulated": True,
        "trip_reason": None,
        "tracking_settling_cycles": 1.0 if works_nominal else 3.0,
        "disturbance_settling_cycles": 1.0,
        "disturbance_peak_relative": 0.01,
        "bandwidth_ratio": ratio,
        "k2_k3_mismatch_below_omega_i": 0.2,
        "line": "continuous/physical/wd_pole",
    }
    if set_radius is not None:
        record["set_max_spectral_radius"] = set_radius
    return record


def test_study_set_verdict_on_hand_made_records():
    from types import SimpleNamespace

    from scenario_runner.study.boundaries import smallest_ratio
    from scenario_runner.study.over_set import over_set_rows
    from scenario_runner.study.verdicts import Spec, acceptable_over_set, works_over_set

    spec = Spec()
    assert works_over_set(_record(0.3, 0.99), spec)
    assert not works_over_set(_record(0.3, 1.01), spec)  # a point of the set is unstable
    assert not works_over_set(_record(0.3, None), spec)  # no check (an older cache)
    assert not works_over_set(_record(0.3, 0.5, works_nominal=False), spec)
    records = [_record(0.1, 1.02), _record(0.2, 1.0), _record(0.4, 0.98), _record(0.8, 0.97)]
    assert smallest_ratio(records, spec)["bandwidth_ratio"] == 0.1
    assert smallest_ratio(records, spec, verdict=acceptable_over_set)["bandwidth_ratio"] == 0.4
    chosen = {
        "continuous/bandwidth_ratio": records[0],
        "continuous/bandwidth_ratio/over_set": records[2],
    }
    result = SimpleNamespace(
        lines={"continuous/physical/wd_pole": records}, chosen=chosen, spec=spec
    )
    row = over_set_rows(result)[0]
    assert row["method"] == "continuous"
    assert (row["smallest_ratio"], row["smallest_ratio_over_set"]) == (0.1, 0.4)
    assert (row["working"], row["working_over_set"]) == (4, 2)
    assert math.isnan(over_set_rows(result)[2]["smallest_ratio_over_set"])  # no classical line


def test_study_set_section_does_not_count_unchecked_records_as_failing():
    from types import SimpleNamespace

    from scenario_runner.study.over_set import over_set_rows, over_set_text
    from scenario_runner.study.verdicts import Spec

    spec = Spec()
    records = [_record(0.2, None), _record(0.4, 0.98), _record(0.8, None)]
    result = SimpleNamespace(lines={"continuous/physical/wd_pole": records}, chosen={}, spec=spec)
    row = over_set_rows(result)[0]
    assert (row["working"], row["working_checked"], row["working_over_set"]) == (3, 1, 1)
    text = "\n".join(over_set_text(result))
    assert "| continuous | - | - | 3 | 1 of 1 checked |" in text
    assert "predate the check" in text
    unchecked = [_record(0.2, None)]
    result = SimpleNamespace(lines={"continuous/physical/wd_pole": unchecked}, chosen={}, spec=spec)
    assert "| 1 | not checked |" in "\n".join(over_set_text(result))
    checked = SimpleNamespace(
        lines={"continuous/physical/wd_pole": [records[1]]}, chosen={}, spec=spec
    )
    assert "predate the check" not in "\n".join(over_set_text(checked))
