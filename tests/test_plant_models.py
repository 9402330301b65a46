"""Tests of the inverter plant models, their discretization, the experiment timeline and the
protection. Analytic values are derived from the circuits in the test bodies."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.models import (
    PLANT_KINDS,
    PlantModel,
    grid_forming_plant,
    l_filter_plant,
    lcl_grid_following_plant,
    make_plant,
)
from inverter_plant.parameters import LclParameters, LFilterParameters, ParameterError
from inverter_plant.protection import ProtectionLimits, check_trip


def dc_gain(model: PlantModel, output: str, input_name: str) -> float:
    gain = np.asarray(model.system.dcgain())
    return float(gain[model.output_index(output), model.input_index(input_name)])


# --- DC steady states --------------------------------------------------------------------------


def test_l_filter_settles_at_v_over_r():
    params = LFilterParameters()
    model = l_filter_plant(params)
    plant = DiscretePlant(model, params.sample_time, computation_delay_samples=0)
    # L/R = 10 ms; 3000 samples at 5 kHz is 60 time constants.
    for _ in range(3000):
        plant.step([10.0], [0.0, 0.0])
    expected = 10.0 / params.resistance
    assert plant.state[0] == pytest.approx(expected, rel=1e-9)
    signals = plant.signals([0.0, 0.0], control=[10.0])
    assert signals[model.output_index("i_err")] == pytest.approx(-expected, rel=1e-9)
    assert signals[model.output_index("v_inv")] == 10.0
    # The grid voltage opposes the inverter voltage.
    assert dc_gain(model, "i", "v_ac") == pytest.approx(-1.0 / params.resistance, rel=1e-12)


def test_lcl_grid_current_dc_gain_is_one_over_series_resistance():
    params = LclParameters()
    model = lcl_grid_following_plant(params)
    # At DC the capacitor is open, so i_inv = i_g = v_inv / (R_i + R_g).
    series = params.inverter_resistance + params.grid_resistance
    assert dc_gain(model, "i_g", "v_inv") == pytest.approx(1.0 / series, rel=1e-12)
    assert dc_gain(model, "i_inv", "v_inv") == pytest.approx(1.0 / series, rel=1e-12)
    assert dc_gain(model, "i_g", "v_g") == pytest.approx(-1.0 / series, rel=1e-12)
    # The capacitor sits behind L_g: v_c = R_g i_g at DC.
    assert dc_gain(model, "v_c", "v_inv") == pytest.approx(params.grid_resistance / series)
    assert dc_gain(model, "i_err", "i_ref") == 1.0


def test_grid_forming_dc_gains_follow_the_circuit():
    params = LclParameters()
    r_i, r_g, z_l = params.inverter_resistance, params.grid_resistance, params.load_resistance
    total = r_i + r_g + z_l
    physical = grid_forming_plant(params, "physical")
    # At DC: i_inv = i, and v is across R_g + Z_L (the capacitor is before L_g and R_g).
    assert dc_gain(physical, "v", "v_inv") == pytest.approx((r_g + z_l) / total, rel=1e-12)
    assert dc_gain(physical, "i", "v_inv") == pytest.approx(1.0 / total, rel=1e-12)
    # A load current i_d with v_inv = 0: -v = R_i i and v = (R_g + Z_L) i + Z_L i_d.
    assert dc_gain(physical, "i", "i_d") == pytest.approx(-z_l / total, rel=1e-12)
    assert dc_gain(physical, "v", "i_d") == pytest.approx(r_i * z_l / total, rel=1e-12)
    paper = grid_forming_plant(params, "paper")
    # u = v_inv - v = R_i i_inv at DC, so v = (R_g + Z_L) u / R_i.
    assert dc_gain(paper, "v", "u") == pytest.approx((r_g + z_l) / r_i, rel=1e-12)
    assert dc_gain(paper, "v_inv", "u") == pytest.approx(1.0 + (r_g + z_l) / r_i, rel=1e-12)


# --- Poles ---------------------------------------------------------------------------------------


def test_lcl_resonance_sits_at_omega_res():
    params = LclParameters()
    poles = lcl_grid_following_plant(params).system.poles()
    pair = poles[np.argmax(poles.imag)]
    real = poles[np.abs(poles.imag) < 1e-9]
    assert abs(pair) == pytest.approx(params.omega_res, rel=1e-3)
    assert -pair.real / abs(pair) < 0.01  # lightly damped: the reason for active damping
    # The slow pole is the total inductance against the total resistance.
    total_r = params.inverter_resistance + params.grid_resistance
    total_l = params.inverter_inductance + params.grid_inductance
    assert real.size == 1
    assert real[0].real == pytest.approx(-total_r / total_l, rel=1e-3)
    # Without losses the poles are exactly 0 and +-j omega_res.
    lossless = LclParameters(inverter_resistance=0.0, grid_resistance=0.0)
    poles = np.sort_complex(lcl_grid_following_plant(lossless).system.poles())
    expected = np.array([-1j * lossless.omega_res, 0.0, 1j * lossless.omega_res])
    np.testing.assert_allclose(poles, expected, atol=1e-9 * lossless.omega_res)


def test_grid_forming_characteristic_polynomial_and_lc_limit():
    params = LclParameters()
    l_i, l_g, cap = params.inverter_inductance, params.grid_inductance, params.capacitance
    a = params.inverter_resistance / l_i
    b = (params.grid_resistance + params.load_resistance) / l_g
    # det(sI - A) expanded by hand for the states (i_inv, i, v):
    # (s + a)(s + b) s + (s + a) / (L_g C) + (s + b) / (L_i C).
    expected = [
        1.0,
        a + b,
        a * b + 1.0 / (l_g * cap) + 1.0 / (l_i * cap),
        a / (l_g * cap) + b / (l_i * cap),
    ]
    system = grid_forming_plant(params).system
    np.testing.assert_allclose(np.poly(system.A), expected, rtol=1e-10)
    np.testing.assert_allclose(
        np.sort_complex(system.poles()), np.sort_complex(np.roots(expected)), rtol=1e-9
    )
    # With a nearly open load the load branch carries no current and L_i rings with C.
    light = LclParameters(load_resistance=1e6)
    poles = grid_forming_plant(light).system.poles()
    pair = poles[np.argmax(poles.imag)]
    assert abs(pair) == pytest.approx(light.omega_lc, rel=1e-4)
    # The default 20 ohm load damps that mode noticeably, but it stays near omega_lc.
    pair = system.poles()[np.argmax(system.poles().imag)]
    assert abs(pair) == pytest.approx(params.omega_lc, rel=0.1)
    assert 0.1 < -pair.real / abs(pair) < 0.4


# --- The paper's matrices ------------------------------------------------------------------------


def test_grid_forming_paper_formulation_reproduces_printed_matrices():
    params = LclParameters()
    l_i, r_i = params.inverter_inductance, params.inverter_resistance
    l_g, r_g = params.grid_inductance, params.grid_resistance
    cap, z_l = params.capacitance, params.load_resistance
    # As printed, states (i_inv, i, v), w = (v*, i_d), outputs (z1, z2, y1, y2, y3).
    a = [[-r_i / l_i, 0, 0], [0, -(r_g + z_l) / l_g, 1 / l_g], [1 / cap, -1 / cap, 0]]
    b1 = [[0, 0], [0, -z_l / l_g], [0, 0]]
    b2 = [[1 / l_i], [0], [0]]
    c = [[0, 0, -1], [0, 0, 1], [0, 0, -1], [0, 1, 0], [1, 0, 0]]
    d1 = [[1, 0], [0, 0], [1, 0], [0, 0], [0, 0]]
    # The printed D12 column has six entries for five outputs; only z2 = u + v contains u.
    d2 = [[0], [1], [0], [0], [0]]
    model = grid_forming_plant(params, formulation="paper")
    assert model.input_names == ("u", "v_ref", "i_d")
    assert model.state_names == ("i_inv", "i", "v")
    rows = [model.output_index(name) for name in ("v_err", "v_inv", "v_err", "i", "i_inv")]
    sys = model.system
    np.testing.assert_allclose(sys.A, a, rtol=1e-15)
    np.testing.assert_allclose(sys.B[:, :1], b2, rtol=1e-15)
    np.testing.assert_allclose(sys.B[:, 1:], b1, rtol=1e-15)
    np.testing.assert_array_equal(sys.C[rows], c)
    np.testing.assert_array_equal(sys.D[rows, 1:], d1)
    np.testing.assert_array_equal(sys.D[rows, :1], d2)
    assert model.measurements == ("v_err", "i", "i_inv")


def test_physical_formulation_is_paper_formulation_with_u_equal_v_inv_minus_v():
    params = LclParameters()
    paper = grid_forming_plant(params, "paper").system
    physical = grid_forming_plant(params, "physical").system
    v_row = paper.C[[3]]  # output v
    b_u = paper.B[:, [0]]
    # Substituting u = v_inv - v: A_physical = A_paper - B_u C_v, same input matrix.
    np.testing.assert_allclose(physical.A, paper.A - b_u @ v_row, rtol=1e-15)
    np.testing.assert_array_equal(physical.B, paper.B)
    assert physical.C[4].tolist() == [0.0, 0.0, 0.0]
    assert physical.D[4].tolist() == [1.0, 0.0, 0.0]


def test_make_plant_dispatches_and_rejects_unknown_kinds():
    assert PLANT_KINDS == ("l_filter", "lcl_grid_following", "grid_forming")
    assert make_plant("l_filter", LFilterParameters()).name == "l_filter"
    assert make_plant("grid_forming", LclParameters(), "paper").control_inputs == ("u",)
    with pytest.raises(ValueError, match="'l_filter', 'lcl_grid_following', 'grid_forming'"):
        make_plant("lc_filter", LclParameters())
    with pytest.raises(ValueError, match="'physical', 'paper'"):
        grid_forming_plant(LclParameters(), formulation="Paper")
    with pytest.raises(ValueError, match="only the 'physical' formulation"):
        make_plant("lcl_grid_following", LclParameters(), "paper")
    with pytest.raises(TypeError, match="LFilterParameters"):
        make_plant("l_filter", LclParameters())


# --- Discretization ------------------------------------------------------------------------------


def test_discrete_plant_matches_forced_response_of_c2d_system():
    params = LclParameters()
    model = lcl_grid_following_plant(params)
    ts = params.sample_time
    n = 400
    rng = np.random.default_rng(7)
    inputs = rng.normal(scale=[[50.0], [5.0], [100.0]], size=(3, n))
    reference = control.forced_response(
        control.c2d(model.system, ts, "zoh"),
        timepts=np.arange(n) * ts,
        inputs=inputs,
        return_states=True,
    )
    plant = DiscretePlant(model, ts, computation_delay_samples=0)
    states = np.empty((model.n_states, n))
    outputs = np.empty((len(model.output_names), n))
    for k in range(n):
        states[:, k] = plant.state
        outputs[:, k] = plant.signals(inputs[1:, k], control=inputs[:1, k])
        plant.step(inputs[:1, k], inputs[1:, k])
    for ours, theirs in ((states, reference.states), (outputs, reference.outputs)):
        scale = np.max(np.abs(theirs), axis=1, keepdims=True)
        np.testing.assert_allclose(ours / scale, theirs / scale, rtol=0, atol=1e-9)
    measured = plant.measurement(inputs[1:, -1])
    assert measured.shape == (1,)


def test_discrete_plant_matches_continuous_step_response_at_sample_instants():
    # L filter: i(t) = (V / R) (1 - exp(-R t / L)).
    params = LFilterParameters()
    plant = DiscretePlant(l_filter_plant(params), params.sample_time, computation_delay_samples=0)
    for k in range(1, 201):
        plant.step([10.0], [0.0, 0.0])
        t = k * params.sample_time
        exact = 10.0 / params.resistance * -math.expm1(-params.resistance * t / params.inductance)
        assert plant.state[0] == pytest.approx(exact, rel=1e-9)

    # Grid-forming plant from rest: x(t) = V diag((exp(lambda t) - 1) / lambda) V^-1 B u,
    # computed from the eigen-decomposition, independently of the matrix exponential.
    lcl = LclParameters()
    model = grid_forming_plant(lcl)
    plant = DiscretePlant(model, lcl.sample_time, computation_delay_samples=0)
    eigenvalues, vectors = np.linalg.eig(model.system.A)
    forcing = np.linalg.solve(vectors, model.system.B[:, 0] * 100.0)  # v_inv = 100 V step
    worst = 0.0
    for k in range(1, 301):
        plant.step([100.0], [0.0, 0.0])
        t = k * lcl.sample_time
        exact = (vectors @ (np.expm1(eigenvalues * t) / eigenvalues * forcing)).real
        worst = max(worst, np.max(np.abs(plant.state - exact) / np.max(np.abs(exact))))
    assert worst < 1e-9


def test_computation_delay_shifts_the_response_by_whole_samples():
    params = LclParameters()
    model = grid_forming_plant(params)
    controls = np.random.default_rng(3).normal(scale=100.0, size=60)
    zero_exogenous = np.zeros(model.n_exogenous)
    trajectories = {}
    for delay in (0, 1, 2):
        plant = DiscretePlant(model, params.sample_time, computation_delay_samples=delay)
        history = [plant.state.copy()]
        applied = []
        for u in controls:
            applied.append(plant.applied_control[0] if delay else u)
            plant.step([u], zero_exogenous)
            history.append(plant.state.copy())
        trajectories[delay] = np.array(history)
        if delay:
            # The control applied over [k, k+1) is the one passed `delay` calls earlier.
            np.testing.assert_array_equal(applied[:delay], 0.0)
            np.testing.assert_array_equal(applied[delay:], controls[:-delay])
    np.testing.assert_array_equal(trajectories[1][1:], trajectories[0][:-1])
    np.testing.assert_array_equal(trajectories[2][2:], trajectories[0][:-2])
    np.testing.assert_array_equal(trajectories[1][1], 0.0)
    assert not np.allclose(trajectories[0][1], 0.0)


def test_discrete_plant_reset_and_argument_checks():
    params = LclParameters()
    model = lcl_grid_following_plant(params)
    plant = DiscretePlant(model, params.sample_time)
    plant.step([10.0], [0.0, 0.0])
    plant.step([10.0], [0.0, 0.0])
    assert plant.sample == 2 and np.any(plant.state != 0.0)
    plant.reset([1.0, 2.0, 3.0])
    assert plant.sample == 0
    assert plant.state.tolist() == [1.0, 2.0, 3.0]
    assert plant.applied_control.tolist() == [0.0]  # delay line emptied
    with pytest.raises(ValueError, match="state"):
        plant.reset([1.0, 2.0])
    with pytest.raises(ValueError, match="exogenous"):
        plant.step([1.0], [0.0])
    with pytest.raises(ValueError, match="read-only"):
        plant.state[0] = 5.0
    with pytest.raises(ValueError, match="sample_time"):
        DiscretePlant(model, 0.0)
    with pytest.raises(ValueError, match="computation_delay_samples"):
        DiscretePlant(model, params.sample_time, computation_delay_samples=-1)


def test_discrete_plant_refuses_measurements_that_see_the_control_input():
    model = l_filter_plant(LFilterParameters())
    peeking = PlantModel(
        name="peeking",
        matrices=model.matrices,
        control_inputs=model.control_inputs,
        exogenous_inputs=model.exogenous_inputs,
        measurements=("i_err", "i", "v_inv"),  # v_inv is the control input itself
    )
    with pytest.raises(ValueError, match="depend directly on the control"):
        DiscretePlant(peeking, 1e-4)


def test_bad_parameters_are_rejected_with_their_names():
    with pytest.raises(ParameterError) as error:
        LFilterParameters(inductance=-2e-3)
    assert str(error.value) == "inductance must be a positive finite number in H, got -0.002"
    with pytest.raises(ParameterError, match="capacitance must be a positive finite number in F"):
        LclParameters(capacitance=float("nan"))
    with pytest.raises(ParameterError, match="grid_resistance must be a non-negative"):
        LclParameters(grid_resistance=-0.1)
    with pytest.raises(ParameterError, match="control_rate_hz"):
        LclParameters(control_rate_hz=float("inf"))
    with pytest.raises(ParameterError, match="dc_link_voltage"):
        LFilterParameters(dc_link_voltage=0.0)
    with pytest.raises(ParameterError, match="inductance"):
        LFilterParameters(inductance="2e-3")
    with pytest.raises(ParameterError, match="resistance"):
        LFilterParameters(resistance=True)
    assert isinstance(ParameterError("x"), ValueError)
    # Lossless filters are allowed.
    assert LclParameters(inverter_resistance=0, grid_resistance=0.0).inverter_resistance == 0.0


def test_from_mapping_rejects_unknown_keys_and_round_trips():
    with pytest.raises(ParameterError) as error:
        LclParameters.from_mapping({"capacitance": 10e-6, "capacitence": 10e-6})
    message = str(error.value)
    assert "'capacitence'" in message
    for name in LclParameters.parameter_names():
        assert name in message
    params = LclParameters.from_mapping({"capacitance": 10e-6, "control_rate_hz": 10_000})
    assert params.capacitance == 10e-6
    assert params.sample_time == 1e-4
    assert isinstance(params.control_rate_hz, float)
    assert LclParameters.from_mapping(params.as_dict()) == params
    assert LFilterParameters.from_mapping({}) == LFilterParameters()
    with pytest.raises(ParameterError, match="inductance"):
        LFilterParameters.from_mapping({"inductance": -1.0})


def test_lcl_derived_frequencies():
    params = LclParameters()
    assert params.omega_r == pytest.approx(2 * math.pi * 60.0)
    assert params.omega_lc == pytest.approx(1 / math.sqrt(1.5e-3 * 20e-6))
    assert params.omega_res == pytest.approx(math.sqrt(2e-3 / (1.5e-3 * 0.5e-3 * 20e-6)))
    assert params.sample_time == pytest.approx(5e-5)


# --- Timeline ------------------------------------------------------------------------------------


def paper_grid_following_timeline() -> Timeline:
    # The paper's LCL experiment, 60 Hz: 5 A, then 10 A at 0.5 s, then 120 V grid at 1 s.
    return Timeline.from_times(
        ("i_ref", "v_g"),
        sample_time=5e-5,
        end_time=1.5,
        events=[
            {"time": 0.0, "signal": "i_ref", "amplitude": 5.0, "frequency_hz": 60.0},
            {"time": 0.5, "signal": "i_ref", "amplitude": 10.0, "frequency_hz": 60.0},
            {"time": 1.0, "signal": "v_g", "amplitude": 120.0, "frequency_hz": 60.0},
        ],
    )


def test_timeline_dc_values_and_late_first_step():
    timeline = Timeline(
        ("i_ref", "v_ac"),
        sample_time=2e-4,
        steps=[
            SignalStep(50_000, "i_ref", 10.0),
            SignalStep(0, "i_ref", 5.0),
            SignalStep(100_000, "v_ac", 120.0),
        ],
        end_sample=150_000,
    )
    assert [step.sample for step in timeline.steps] == [0, 50_000, 100_000]
    assert timeline.values(0).tolist() == [5.0, 0.0]  # v_ac is 0 until its first step
    assert timeline.values(49_999).tolist() == [5.0, 0.0]
    assert timeline.values(50_000).tolist() == [10.0, 0.0]
    assert timeline.values(100_000).tolist() == [10.0, 120.0]
    assert timeline.values(150_000).tolist() == [10.0, 120.0]
    with pytest.raises(IndexError):
        timeline.values(150_001)


def test_timeline_ac_values_keep_absolute_phase_across_amplitude_steps():
    timeline = paper_grid_following_timeline()
    ts = 5e-5
    assert timeline.end_sample == 30_000
    assert [step.sample for step in timeline.steps] == [0, 10_000, 20_000]

    def sine(amplitude, k):
        return amplitude * math.sin(2 * math.pi * 60.0 * k * ts)

    for k in (0, 1, 83, 9_999):
        np.testing.assert_allclose(timeline.values(k), [sine(5.0, k), 0.0], atol=1e-9)
    for k in (10_000, 10_042, 19_999):
        np.testing.assert_allclose(timeline.values(k), [sine(10.0, k), 0.0], atol=1e-9)
    for k in (20_000, 20_083, 30_000):
        np.testing.assert_allclose(timeline.values(k), [sine(10.0, k), sine(120.0, k)], atol=1e-9)
    # Phase continuity: after the step the reference is the unstepped 5 A sine, doubled.
    unstepped = Timeline(("i_ref", "v_g"), ts, [SignalStep(0, "i_ref", 5.0, 60.0)], 30_000)
    for k in (10_000, 10_001, 10_083, 12_345):
        assert timeline.values(k)[0] == pytest.approx(2.0 * unstepped.values(k)[0], rel=1e-12)
    everything = timeline.values_array()
    assert everything.shape == (30_001, 2)
    expected = np.array([timeline.values(k) for k in range(0, 30_001, 7)])
    np.testing.assert_allclose(everything[::7], expected, rtol=0, atol=1e-12)
    assert timeline.values_array(5).shape == (5, 2)


def test_timeline_dict_round_trip_through_json_is_exact():
    timeline = Timeline(
        ("v_ref", "i_d"),
        sample_time=1 / 20e3,
        steps=[
            SignalStep(0, "v_ref", 170.0, frequency_hz=60.0, phase=0.1),
            SignalStep(4321, "i_d", -3.3),
            SignalStep(4321, "v_ref", 169.7, frequency_hz=60.0, phase=0.1),
        ],
        end_sample=10_000,
    )
    rebuilt = Timeline.from_dict(json.loads(json.dumps(timeline.to_dict())))
    assert rebuilt == timeline
    assert rebuilt.steps == timeline.steps  # stable order at sample 4321 kept
    np.testing.assert_array_equal(rebuilt.values_array(), timeline.values_array())


def test_timeline_rejects_invalid_input():
    names = ("i_ref", "v_g")
    with pytest.raises(ValueError, match="unknown signal 'v_ac'"):
        Timeline(names, 5e-5, [SignalStep(0, "v_ac", 120.0)], end_sample=100)
    with pytest.raises(ValueError, match="after end_sample"):
        Timeline(names, 5e-5, [SignalStep(101, "i_ref", 1.0)], end_sample=100)
    with pytest.raises(ValueError, match="two steps"):
        Timeline(names, 5e-5, [SignalStep(3, "i_ref", 1.0), SignalStep(3, "i_ref", 2.0)], 100)
    with pytest.raises(ValueError, match="Nyquist"):
        Timeline(names, 5e-5, [SignalStep(0, "i_ref", 1.0, frequency_hz=10e3)], 100)
    with pytest.raises(ValueError, match="amplitude"):
        SignalStep(0, "i_ref", float("nan"))
    with pytest.raises(ValueError, match="sample"):
        SignalStep(-1, "i_ref", 1.0)
    with pytest.raises(ValueError, match="unknown keys"):
        Timeline.from_times(names, 5e-5, 1.0, [{"time": 0.0, "signal": "i_ref", "amp": 1.0}])


# --- Protection ----------------------------------------------------------------------------------


def test_protection_trips_on_over_current_over_voltage_and_non_finite_values():
    model = lcl_grid_following_plant(LclParameters())  # outputs i_err, i_inv, v_c, i_g, v_inv
    limits = ProtectionLimits()
    assert check_trip(model, [1.0, 10.0, 170.0, 10.0, 180.0], limits) is None
    assert (
        check_trip(model, [0.0, 75.3, 170.0, 10.0, 180.0], limits)
        == "over-current: |i_inv| = 75.3 A > 60 A"
    )
    reason = check_trip(model, [0.0, 10.0, 170.0, -61.0, 180.0], limits)
    assert reason == "over-current: |i_g| = 61 A > 60 A"
    reason = check_trip(model, [0.0, 10.0, -650.0, 10.0, 180.0], limits)
    assert reason == "over-voltage: |v_c| = 650 V > 600 V"
    # v_inv is not a protected signal: the bridge voltage is bounded by the DC link instead.
    assert check_trip(model, [0.0, 10.0, 170.0, 10.0, 900.0], limits) is None
    reason = check_trip(model, [0.0, float("nan"), 170.0, 10.0, 180.0], limits)
    assert reason is not None and reason.startswith("non-finite state") and "i_inv" in reason
    assert "inf" in check_trip(model, [0.0, 1.0, float("inf"), 1.0, 1.0], limits)
    tight = ProtectionLimits(over_current=5.0)
    assert check_trip(model, [1.0, 10.0, 170.0, 10.0, 180.0], tight).startswith("over-current")
    with pytest.raises(ValueError, match="shape"):
        check_trip(model, [0.0, 1.0], limits)


def test_protection_limits_are_validated():
    with pytest.raises(ParameterError, match="over_current must be a positive finite number in A"):
        ProtectionLimits(over_current=0.0)
    with pytest.raises(ParameterError, match="over_voltage"):
        ProtectionLimits(over_voltage=float("nan"))
    with pytest.raises(ParameterError, match="over_currant"):
        ProtectionLimits.from_mapping({"over_currant": 10.0})
