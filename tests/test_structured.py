"""Fixed-structure H-infinity tuning of the classical ICOV loop (no ROS).

The known optimum is derived by hand; the grid-forming checks compare the tuner's results with
independent computations (the norm recomputed by two methods on a loop closed by
``synthesis.closed_loop``, the full-order synthesis, the grid reading of ``analyze_icov``).
"""

import json
import math

import control as ct
import numpy as np
import pytest

from hinf_controller.classical import classical_icov
from hinf_controller.generalized_plant import GeneralizedPlant, build_generalized_plant
from hinf_controller.icov import analyze_icov, bandwidth, default_frequencies
from hinf_controller.norms import verified_hinf_norm
from hinf_controller.structured import (
    BARRIER,
    IcovStructure,
    LawMatrices,
    TuningOptions,
    closed_loop_bandwidth,
    closed_loop_objective,
    icov_controller,
    inner_bandwidth,
    inner_gain_for_bandwidth,
    outer_bandwidth,
    tune,
    tune_icov,
)
from hinf_controller.synthesis import SynthesisOptions, closed_loop, synthesize
from scenario_runner.experiment import load_experiment
from scenario_runner.structured_icov import margin_verdict

L_I, R_I, CAP = 1.5e-3, 0.1, 20e-6
SMALL = TuningOptions(max_evaluations=80, polish_evaluations=0)


def first_order_problem(a: float, rho: float) -> GeneralizedPlant:
    """``x' = -a x + w + u``, ``z = [x, rho u]``, ``y = x``.

    With ``u = -k y`` the map ``w -> z`` is ``[1, -rho k] / (s + a + k)``, whose peak is at
    ``w = 0``: ``sqrt(1 + rho^2 k^2) / (a + k)``. Its derivative vanishes at
    ``k* = 1 / (rho^2 a)``, where the norm is ``rho / sqrt(1 + rho^2 a^2)``.
    """
    system = ct.ss(
        [[-a]],
        [[1.0, 1.0]],
        [[1.0], [0.0], [1.0]],
        [[0.0, 0.0], [0.0, rho], [0.0, 0.0]],
        inputs=["w", "u"],
        outputs=["z1", "z2", "y"],
    )
    return GeneralizedPlant(system, ("w",), ("u",), ("z1", "z2"), ("y",), 0.0, None, None)


def static_gain(x: np.ndarray) -> LawMatrices:
    """``u = -exp(x) y``: a static negative-feedback gain on a log scale."""
    return LawMatrices(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), -np.exp(x)[None, :])


@pytest.mark.parametrize(("a", "rho"), [(1.0, 1.0), (2.0, 0.5), (0.5, 3.0)])
def test_tuner_recovers_the_closed_form_static_gain(a, rho):
    gp = first_order_problem(a, rho)
    best_gain = 1 / (rho**2 * a)
    best_norm = rho / math.sqrt(1 + rho**2 * a**2)
    starts = [np.array([math.log(best_gain) + offset]) for offset in (-3.0, 2.5)]
    result = tune(gp, static_gain, starts, [(-10.0, 10.0)])
    assert math.exp(result.x[0]) == pytest.approx(best_gain, rel=1e-3)
    assert result.objective == pytest.approx(best_norm, rel=1e-6)
    # Both starts reach it (the problem is unimodal on k > -a).
    assert max(result.start_objectives) == pytest.approx(best_norm, rel=1e-6)


def test_destabilizing_gain_gets_the_barrier_and_a_slope_back():
    gp = first_order_problem(1.0, 1.0)
    # u = +2 y: pole at +1; u = +5 y: pole at +4 (further from stability, larger value).
    plus = [
        LawMatrices(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[k]]))
        for k in (2.0, 5.0)
    ]
    values = [closed_loop_objective(gp, law) for law in plus]
    assert values[0] >= BARRIER
    assert values[1] > values[0]
    assert closed_loop_objective(gp, None) > values[1]


def test_structured_law_is_the_classical_icov_at_the_same_gains():
    w_r = 2 * math.pi * 60
    omega_i, omega_v, h, w_c = 2 * math.pi * 2000, 2 * math.pi * 200, 100.0, 20.0
    reference = classical_icov(L_I, CAP, omega_i, omega_v, w_r, resonant_bandwidth=w_c)
    kc, kp = omega_i * L_I, omega_v * CAP
    gains = {"inner_gain": kc, "outer_gain": kp, "resonant_gain": h * kp, "resonant_bandwidth": w_c}
    law = icov_controller(IcovStructure(grid_frequency=w_r), gains)
    w = np.array([1.0, 100.0, w_r * 0.999, w_r, 3e3, 1e5])
    np.testing.assert_allclose(
        law.frequency_response(w).complex, reference.frequency_response(w).complex, rtol=1e-9
    )


def test_pi_inner_law_adds_an_integrator_to_every_channel():
    structure = IcovStructure(inner="PI", resonant_bandwidth=5.0)
    gains = {"inner_gain": 8.0, "inner_integral_gain": 800.0, "outer_gain": 0.01,
             "resonant_gain": 1.0}  # fmt: skip
    law = icov_controller(structure, gains)
    s = 1j * np.array([0.5, 50.0, 2e3])
    kc = 8.0 + 800.0 / s
    kv = 0.01 + 1.0 * 2 * 5.0 * s / (s**2 + 2 * 5.0 * s + structure.grid_frequency**2)
    response = law.frequency_response(s.imag).complex[0]  # (inputs, frequencies)
    np.testing.assert_allclose(response[0], kc * kv, rtol=1e-9)
    np.testing.assert_allclose(response[1], kc, rtol=1e-9)
    np.testing.assert_allclose(response[2], -kc, rtol=1e-9)


@pytest.mark.parametrize("inner", ["P", "PI"])
def test_closed_form_bandwidths_match_the_grid_reading(inner):
    rng = np.random.default_rng(3)
    structure = IcovStructure(inner=inner)
    w = default_frequencies()
    for _ in range(5):
        gains = {
            "inner_gain": 10 ** rng.uniform(0, 2),
            "inner_integral_gain": 10 ** rng.uniform(1, 4),
            "outer_gain": 10 ** rng.uniform(-3, -1),
            "resonant_gain": 10 ** rng.uniform(-1, 3),
            "resonant_bandwidth": 10 ** rng.uniform(-1, 1.5),
        }
        gains = {n: gains[n] for n in structure.gain_names}
        reading = analyze_icov(icov_controller(structure, gains), L_I, R_I, CAP, w)
        assert inner_bandwidth(structure, gains, L_I, R_I) == pytest.approx(
            reading.omega_i, rel=5e-3
        )
        assert outer_bandwidth(structure, gains, CAP) == pytest.approx(reading.omega_v, rel=5e-3)


@pytest.mark.parametrize("inner", ["P", "PI"])
def test_inner_gain_is_solved_for_an_exact_bandwidth(inner):
    structure = IcovStructure(inner=inner)
    gains = {"inner_gain": 1.0, "inner_integral_gain": 300.0, "outer_gain": 0.01,
             "resonant_gain": 1.0, "resonant_bandwidth": 1.0}  # fmt: skip
    for target in (500.0, 5e3, 5e4):
        kc = inner_gain_for_bandwidth(structure, gains, target, L_I, R_I)
        solved = {**gains, "inner_gain": kc, "inner_integral_gain": 300.0 * kc}
        assert inner_bandwidth(structure, solved, L_I, R_I) == pytest.approx(target, rel=1e-9)
        # The grid reading of the stack agrees to its resolution.
        loop = icov_controller(structure, {n: solved[n] for n in structure.gain_names})
        w = default_frequencies()
        k2 = loop.frequency_response(w).complex[0, 1]
        assert bandwidth(k2 / (1j * w * L_I + R_I), w) == pytest.approx(target, rel=5e-3)


def test_closed_loop_bandwidth_of_an_integrator():
    assert closed_loop_bandwidth([250.0], [1.0, 0.0]) == pytest.approx(250.0, rel=1e-12)
    assert math.isnan(closed_loop_bandwidth([0.1], [1.0, 1.0]))  # |T| = 0.09 < -3 dB always


# --- the grid-forming problem ----------------------------------------------------------------


@pytest.fixture(scope="module")
def case_iv():
    config = load_experiment("grid_forming_case_iv").controller
    gp = build_generalized_plant(config.plant_model(), config.weights(), config.noise_weight)
    return config, gp


@pytest.fixture(scope="module")
def full_order(case_iv):
    return synthesize(case_iv[1], SynthesisOptions(sb10ad_estimate=True))


def test_structure_and_plant_formulation_must_match(case_iv):
    config, gp = case_iv
    with pytest.raises(ValueError, match="paper"):
        tune_icov(gp, config.parameters, IcovStructure(voltage_feedforward=True), options=SMALL)
    with pytest.raises(ValueError, match="ratio"):
        tune_icov(gp, config.parameters, IcovStructure(), ratio=-1.0, options=SMALL)
    with pytest.raises(ValueError, match="grid frequency"):
        tune_icov(gp, config.parameters, IcovStructure(grid_frequency=2 * math.pi * 50))


def test_reported_gamma_is_the_verified_norm_and_the_ratio_is_met(case_iv):
    config, gp = case_iv
    design = tune_icov(gp, config.parameters, IcovStructure("PI"), ratio=3.0, options=SMALL)
    # Closed again, independently of the tuner's own closing.
    cl = closed_loop(gp, design.controller)
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    check = verified_hinf_norm(cl, rtol=0.05)
    assert design.gamma == pytest.approx(check.value, rel=1e-6)
    assert design.verification.stable
    # The search's AB13DD value is not above what is reported (reported = conservative).
    assert design.tuning.objective <= design.gamma * (1 + 1e-9)
    reading = analyze_icov(design.controller, L_I, R_I, CAP)
    assert reading.ratio == pytest.approx(3.0, rel=0.01)
    assert design.ratio == pytest.approx(reading.ratio, rel=1e-12)


@pytest.mark.parametrize(("inner", "ratio"), [("PI", 1.0), ("P", 10.0), ("PI", None)])
def test_no_structured_design_beats_the_full_order_optimum(case_iv, full_order, inner, ratio):
    config, gp = case_iv
    design = tune_icov(gp, config.parameters, IcovStructure(inner), ratio=ratio, options=SMALL)
    assert design.verification.stable
    # The full-order gamma is a bisected level (1 % tolerance) above SB10AD's estimate.
    assert design.gamma >= full_order.gamma * (1 - 0.01)
    assert design.gamma >= full_order.gamma_sb10ad * (1 - 1e-6)


def test_command_writes_designs_with_their_margin_brackets(tmp_path):
    from scenario_runner.structured_icov import MarginSettings, Plan, run, write_results

    plan = Plan(
        jobs=((IcovStructure("PI"), "continuous", (2.0,)),),
        n_starts=1,
        options=TuningOptions(max_evaluations=40, polish_evaluations=0),
        margins=MarginSettings(n_samples=20, mu_grid=8, performance_samples=0),
    )
    result = run(plan, log=lambda text: None)
    paths = write_results(result, tmp_path)
    data = json.loads((tmp_path / "structured_icov.json").read_text())
    assert [d["ratio_imposed"] for d in data["designs"]] == [True, False]
    keys = {"ratio", "gamma_structured", "gamma_full_order", "structure", "gains", "omega_i",
            "omega_v", "works", "margin_lower"}  # fmt: skip
    for d in data["designs"]:
        assert keys <= set(d)
        assert isinstance(d["works"], bool)
        assert d["gamma_structured"] >= d["gamma_full_order"] * 0.99
        # A bracket: the certified lower bound below any destabilizing scale found.
        assert d["margin_lower"] is not None and d["margin_lower"] >= 0
        if d["margin_upper"] is not None:
            assert d["margin_lower"] <= d["margin_upper"]
        assert d["margin_verdict"] == margin_verdict(d["margin_lower"], d["margin_upper"])
    reference = data["full_order"]["continuous/physical"]["margin"]
    assert 0 < reference["margin_lower"] <= (reference["margin_upper"] or math.inf)
    # The free design also starts from the grid's optimum, so it is not worse than it.
    grid, free = data["designs"]
    assert free["gamma_structured"] <= grid["gamma_structured"] * 1.01
    text = (tmp_path / "structured_icov.md").read_text()
    assert "No structured design beats the full-order optimum" in text
    assert f"[{free['margin_lower']:.3g}, " in text
    assert "Robustness over the default operating set, PI/PR (continuous)" in text
    assert all(p.exists() for p in paths)


def test_margin_verdict_follows_the_bracket():
    assert margin_verdict(1.2, None) == "robustly stable"
    assert margin_verdict(1.2, 1.5) == "robustly stable"
    assert margin_verdict(0.174, 0.336) == "not robustly stable"
    assert margin_verdict(0.5, 0.999) == "not robustly stable"
    assert margin_verdict(0.5, 1.0) == "undecided"  # as set_verdict: the point must be inside
    assert margin_verdict(1.004, 0.998) == "not robustly stable"  # crossed: the point decides
    assert margin_verdict(0.0, 0.0) == "nominally unstable"
    assert margin_verdict(0.125, 1.80) == "undecided"
    assert margin_verdict(0.9, None) == "undecided"
    assert margin_verdict(None, None) == "not computed"


def test_margin_findings_compare_with_the_full_order_only_when_verdicts_differ():
    from scenario_runner.structured_icov import margin_findings

    def design(ratio, lower, upper):
        return {"structure": "PI/PR", "domain": "continuous", "ratio": ratio,
                "ratio_imposed": ratio is not None, "margin_lower": lower, "margin_upper": upper,
                "margin_verdict": margin_verdict(lower, upper)}  # fmt: skip

    def result(reference_upper):
        margin = {"margin_lower": 0.174, "margin_upper": reference_upper,
                  "verdict": margin_verdict(0.174, reference_upper)}  # fmt: skip
        return {
            "designs": [design(10.0, 1.3, None), design(None, 0.2, 0.5)],
            "full_order": {"continuous/physical": {"margin": margin}},
        }

    (line,) = margin_findings(result(0.336))
    assert "ratio 10 [1.3, none found] (robustly stable)" in line
    assert "free [0.2, 0.5] (not robustly stable)" in line
    assert "certified robustly stable (10) where the full-order design is not" in line
    (line,) = margin_findings(result(None))  # the full order undecided: no comparison
    assert "where the full-order design is not" not in line


def test_findings_flag_a_design_below_the_full_order():
    from scenario_runner.structured_icov import findings

    design = {"structure": "P/PR", "domain": "continuous", "ratio": 1.0, "ratio_imposed": True,
              "gamma_structured": 2.0, "gamma_full_order": 3.0, "gamma_ratio_to_full_order": 2 / 3,
              "works": False}  # fmt: skip
    lines = findings({"designs": [design]})
    assert "verification failed" in lines[0]


# --- a tuned law as a controller configuration (what the controller node builds) -------------

TUNED_PI = {"inner_gain": 6.4055150428874885, "inner_integral_gain": 1788.6849627833617,
            "outer_gain": 0.01236901358607435, "resonant_gain": 650.7803710146954,
            "resonant_bandwidth": 0.3352425632504038}  # fmt: skip


@pytest.mark.parametrize("formulation", ["physical", "paper"])
def test_icov_gains_give_the_tuners_law_exactly(formulation):
    from hinf_controller.config import ControllerConfig
    from hinf_controller.design import design_controller, sampled_design
    from scenario_runner.structured_icov import gains_text

    config = ControllerConfig(law="icov", formulation=formulation, icov_gains=gains_text(TUNED_PI))
    assert config.tuned_icov_gains() == TUNED_PI  # the text round-trips every bit
    design = design_controller(config)
    structure = IcovStructure("PI", voltage_feedforward=formulation == "paper")
    control_input = config.plant_model().control_inputs[0]
    tuned = sampled_design(config, icov_controller(structure, TUNED_PI, control_input))
    for m in ("A", "B", "C", "D"):
        assert np.array_equal(getattr(design.discrete, m), getattr(tuned.discrete, m)), m
    # P inner law: no integral gain given.
    p_gains = {k: v for k, v in TUNED_PI.items() if k != "inner_integral_gain"}
    p_design = design_controller(config.replace(icov_gains=gains_text(p_gains)))
    assert p_design.continuous.nstates == 2 and design.continuous.nstates == 3


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"icov_gains": "inner_gain=1, outer_gain=1, resonant_gain=1"},
         "missing resonant_bandwidth"),
        ({"icov_gains": "inner_gain=-1, outer_gain=1, resonant_gain=1, resonant_bandwidth=1"},
         "inner_gain: must be given once, finite and > 0"),
        ({"icov_gains": "inner_gain=x"}, "inner_gain: not a number"),
        ({"icov_gains": "kp=1"}, "'kp=1' is not name=value"),
        ({"icov_gains": "inner_gain=1, inner_gain=2"}, "must be given once"),
        ({"icov_gains": 3.0}, "must be text"),
        ({"icov_gains": "inner_gain=1", "law": "hinf"}, "is for law icov only"),
    ],
)  # fmt: skip
def test_bad_icov_gains_are_refused_naming_the_gain(changes, message):
    from hinf_controller.config import ConfigError, ControllerConfig

    with pytest.raises(ConfigError, match="icov_gains: ") as caught:
        ControllerConfig.from_mapping({"law": "icov", **changes})
    assert message in str(caught.value)


def test_margins_of_stored_designs_are_added_from_their_gains():
    from scenario_runner.structured_icov import MarginSettings, add_margins

    stored = {
        "experiment": "grid_forming_case_iv",
        "full_order": {"continuous/physical": {"gamma": 3.379}},
        "designs": [
            {"structure": "PI/PR", "domain": "continuous", "ratio": 0.615,
             "ratio_imposed": False, "gamma_structured": 8.05, "gains": TUNED_PI,
             "margin_lower": None},
            {"structure": "PI/PR", "domain": "continuous", "ratio": 10.0, "ratio_imposed": True,
             "gamma_structured": None, "margin_lower": None},
        ],
    }  # fmt: skip
    settings = MarginSettings(n_samples=20, mu_grid=8, performance_samples=0)
    out = add_margins(stored, settings, log=lambda text: None)
    design, failed = out["designs"]
    assert 0 < design["margin_lower"] <= (design["margin_upper"] or math.inf)
    assert design["margin_verdict"] == margin_verdict(
        design["margin_lower"], design["margin_upper"]
    )
    assert design["gamma_structured"] == 8.05  # the stored gamma is kept
    assert failed["margin_lower"] is None
    reference = out["full_order"]["continuous/physical"]
    assert reference["gamma"] == 3.379 and reference["margin"]["margin_lower"] > 0
    assert reference["margin"]["gamma_of_analysed_design"] == pytest.approx(3.379, rel=0.01)
    assert (
        out["margin_settings"]["n_samples"] == 20 and stored["designs"][0]["margin_lower"] is None
    )
