"""Tests of the switched (PWM H-bridge) plant and of the THD analysis.

The bounds on the switched-minus-averaged differences are derived in the test bodies from the
PWM pulse pattern (module docstring of `inverter_plant.switched`):

* bipolar, duty m, carrier period Tc: over each carrier period the bridge deviates from its
  average ``m Vdc`` by a zero-mean, symmetric pulse pattern, so an inductor L between the
  bridge and a slowly moving voltage carries a triangular ripple of peak
  ``Vdc Tc (1 - m^2) / (4 L) <= Vdc Tc / (4 L)`` around the averaged current;
* unipolar: peak ripple ``Vdc Tc |m| (1 - |m|) / (4 L)`` at twice the carrier frequency.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
import scipy.linalg

from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.exogenous import SignalStep, Timeline
from inverter_plant.models import grid_forming_plant, l_filter_plant, lcl_grid_following_plant
from inverter_plant.parameters import LclParameters, LFilterParameters
from inverter_plant.protection import ProtectionLimits
from inverter_plant.pwm import period_jumps
from inverter_plant.sample_loop import SampleLoop
from inverter_plant.switched import SwitchedPlant
from inverter_plant.thd import harmonic_spectrum, thd

F1 = 60.0  # Hz


def sine(amplitude: float, k: int, sample_time: float, offset: float = 0.0) -> float:
    return offset + amplitude * math.sin(2.0 * math.pi * F1 * k * sample_time)


# --- THD of synthetic signals -------------------------------------------------------------


def synthetic(samples_per_cycle: int, cycles: int) -> tuple[np.ndarray, float]:
    sample_time = 1.0 / (F1 * samples_per_cycle)
    return 2.0 * math.pi * F1 * np.arange(samples_per_cycle * cycles) * sample_time, sample_time


def test_thd_of_known_harmonics():
    wt, ts = synthetic(1000, 3)
    signal = 0.2 + np.sin(wt) + 0.1 * np.sin(3 * wt + 0.4) + 0.05 * np.cos(5 * wt)
    result = thd(signal, ts, F1)
    assert result.thd == pytest.approx(math.sqrt(0.1**2 + 0.05**2), rel=1e-12)
    assert result.fundamental == pytest.approx(1.0, rel=1e-12)
    assert result.dc == pytest.approx(0.2, rel=1e-12)
    assert result.harmonics.shape == (51,)
    assert result.harmonics[[3, 5]] == pytest.approx([0.1, 0.05], rel=1e-12)
    # No other component: the total figure equals the harmonic one; no switching frequency.
    assert result.thd_total == pytest.approx(result.thd, rel=1e-12)
    assert result.thd_switching is None and result.switching_bands.size == 0
    assert thd(signal, ts, F1, include_sidebands=False).thd_total is None


def test_thd_of_a_pure_sine_is_zero_and_only_the_last_cycles_count():
    wt, ts = synthetic(1000, 6)
    signal = np.sin(wt + 0.3)
    signal[:1500] += 0.5 * np.sin(7 * wt[:1500])  # a transient in the first 1.5 cycles
    assert thd(signal, ts, F1).thd > 0.01  # default window: all 6 cycles
    clean = thd(signal, ts, F1, cycles=4)  # the last 4 cycles only
    assert clean.thd < 1e-12 and clean.thd_total < 1e-12
    assert clean.fundamental == pytest.approx(1.0, rel=1e-12)


def test_thd_of_a_square_wave():
    samples_per_cycle = 2000
    k = np.arange(3 * samples_per_cycle)
    # Half-wave symmetric, +-1 at every sample: only odd harmonics, mean square exactly 1.
    square = np.where(k % samples_per_cycle < samples_per_cycle // 2, 1.0, -1.0)
    ts = 1.0 / (F1 * samples_per_cycle)
    result = thd(square, ts, F1, cycles=3)
    # V_h / V_1 = 1 / h for odd h; the sampled (aliased) amplitudes differ by O((h / N)^2).
    partial = math.sqrt(sum(1.0 / h**2 for h in range(3, 50, 2)))
    assert result.thd == pytest.approx(partial, rel=1e-3)
    assert result.fundamental == pytest.approx(4.0 / math.pi, rel=1e-5)
    # Every component above the fundamental: sqrt(sum_{odd h >= 3} 1/h^2) = sqrt(pi^2/8 - 1).
    assert result.thd_total == pytest.approx(math.sqrt(math.pi**2 / 8.0 - 1.0), rel=1e-5)
    assert result.thd_total == pytest.approx(0.4834, abs=1e-4)


def test_switching_bands_are_reported_separately():
    wt, ts = synthetic(4000, 3)  # 240 kHz sampling, 20 Hz bins
    t = wt / (2.0 * math.pi * F1)
    signal = (
        np.sin(wt)
        + 0.03 * np.sin(7 * wt)
        + 0.02 * np.sin(2 * math.pi * 20e3 * t)
        + 0.01 * np.sin(2 * math.pi * (40e3 + F1) * t)
    )
    result = thd(signal, ts, F1, switching_frequency_hz=20e3)
    assert result.thd == pytest.approx(0.03, rel=1e-9)  # the sidebands are above the 50th
    assert result.switching_bands[:2] == pytest.approx([0.02, 0.01], rel=1e-9)
    assert result.thd_switching == pytest.approx(math.hypot(0.02, 0.01), rel=1e-9)
    assert result.thd_total == pytest.approx(math.sqrt(0.03**2 + 0.02**2 + 0.01**2), rel=1e-9)
    narrow = thd(signal, ts, F1, switching_frequency_hz=20e3, sideband_halfwidth_hz=100.0)
    assert narrow.switching_bands[:2] == pytest.approx([0.02, 0.01], rel=1e-9)
    narrower = thd(signal, ts, F1, switching_frequency_hz=20e3, sideband_halfwidth_hz=50.0)
    assert narrower.thd_switching == pytest.approx(0.02, rel=1e-9)  # 40.06 kHz is outside
    assert narrow.thd_total == pytest.approx(result.thd_total, rel=1e-12)


def test_thd_rejects_unsynchronised_windows_and_missing_fundamentals():
    wt, ts = synthetic(1000, 3)
    with pytest.raises(ValueError, match="not an integer"):
        harmonic_spectrum(np.sin(wt), ts * 1.0001, F1, cycles=3)
    with pytest.raises(ValueError, match="fewer than"):
        harmonic_spectrum(np.sin(wt), ts, F1, cycles=4)
    with pytest.raises(ValueError, match="no fundamental"):
        thd(np.sin(2 * wt), ts, F1)
    with pytest.raises(ValueError, match="max_harmonic"):
        thd(np.sin(wt), ts, F1, max_harmonic=600)
    with pytest.raises(ValueError, match="at most"):
        thd(np.sin(wt), ts, F1, switching_frequency_hz=20e3, sideband_halfwidth_hz=11e3)


# --- switched plant: construction ---------------------------------------------------------


def l_plant(**overrides):
    params = LFilterParameters(**overrides)
    return params, l_filter_plant(params)


def lcl_plant():
    params = LclParameters()
    return params, lcl_grid_following_plant(params)


def switched(params, model, **options):
    return SwitchedPlant(
        model, params.sample_time, dc_link_voltage=params.dc_link_voltage, **options
    )


def test_paper_formulation_and_fractional_carrier_ratios_are_refused():
    params = LclParameters()
    with pytest.raises(ValueError, match="physical formulation"):
        switched(params, grid_forming_plant(params, formulation="paper"))
    model = lcl_grid_following_plant(params)
    for carrier in (30e3, 10e3):  # 1.5 and 0.5 carrier periods per 20 kHz control period
        with pytest.raises(ValueError, match="positive integer"):
            switched(params, model, switching_frequency_hz=carrier)
    assert switched(params, model, switching_frequency_hz=40e3).carriers_per_sample == 2
    with pytest.raises(ValueError, match="modulation"):
        switched(params, model, modulation="three-level")
    with pytest.raises(RuntimeError, match="record_waveform"):
        switched(params, model).waveform()


@pytest.mark.parametrize("modulation", ["bipolar", "unipolar"])
def test_modal_and_matrix_exponential_integration_agree(modulation):
    params, model = lcl_plant()
    plants = [
        switched(params, model, modulation=modulation, method=method, record_waveform=True)
        for method in ("modal", "expm")
    ]
    assert [plant.method for plant in plants] == ["modal", "expm"]
    for k in range(60):
        command = [sine(330.0, k, params.sample_time, offset=20.0)]
        for plant in plants:
            plant.step(command, [0.0, sine(120.0, k, params.sample_time)])
    np.testing.assert_allclose(plants[0].state, plants[1].state, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(plants[0].waveform()[1], plants[1].waveform()[1], atol=1e-9)


def _exact_state(a, x0, pieces):
    """The state after `pieces` ((duration, constant input B u) each) from x0, by expm each."""
    n = a.shape[0]
    x = np.asarray(x0, dtype=float)
    for duration, forcing in pieces:
        augmented = np.zeros((n + 1, n + 1))
        augmented[:n, :n] = a
        augmented[:n, n] = forcing
        x = (scipy.linalg.expm(augmented * duration) @ np.append(x, 1.0))[:n]
    return x


@pytest.mark.parametrize("modulation", ["bipolar", "unipolar"])
def test_waveform_points_are_the_exact_states_across_blocks_reads_and_a_model_switch(modulation):
    # The waveform is evaluated a block of periods at a time: check its points against a
    # piecewise-exact integration, around a block boundary (256 periods), a read of the
    # waveform mid-run and a switch to another model (whose periods must use the new one).
    params, model = lcl_plant()
    other = lcl_grid_following_plant(dataclasses.replace(params, grid_inductance=1e-3))
    ts, vdc = params.sample_time, params.dc_link_voltage
    plant = SwitchedPlant(
        model, ts, 0, dc_link_voltage=vdc, modulation=modulation, record_waveform=True
    )
    later = plant.variant(other)
    starts, duties, exogenous = [], [], []
    for k in range(400):
        if k == 330:
            plant.switch_to(later)
        if k == 150:
            assert plant.waveform()[0].size == 150 * plant.waveform_points_per_sample
        command = sine(1.2 * vdc, k, ts)  # saturates near the peaks
        starts.append(plant.state.copy())
        duties.append(min(max(command / vdc, -1.0), 1.0))
        exogenous.append(np.array([0.0, sine(120.0, k, ts)]))
        plant.step([command], exogenous[-1])
    assert plant.saturated_samples > 0
    times, values = plant.waveform()
    points = plant.waveform_points_per_sample
    assert times.size == 400 * points
    np.testing.assert_allclose(times, np.arange(times.size) * plant.waveform_time_step, atol=1e-15)
    scale = np.abs(values).max(axis=0)  # each output's range: every one moves here
    carrier = ts / plant.carriers_per_sample
    for k in (0, 149, 150, 255, 256, 257, 329, 330, 399):
        system = (model if k < 330 else other).matrices
        a, b, c, d = (np.asarray(m, dtype=float) for m in (system.A, system.B, system.C, system.D))
        instants, jumps = period_jumps(duties[k], modulation, carrier, plant.carriers_per_sample)
        levels = np.cumsum(np.broadcast_to(jumps, instants.shape))
        held = b[:, 1:] @ exogenous[k]
        for p in (0, 1, points // 2, points - 1):
            offset = p * ts / points
            before = instants < offset  # the jumps inside [0, offset)
            bounds = [0.0, *instants[before], offset]
            level = [0.0, *levels[before]]  # level 0 before the period's first jump
            pieces = [
                (end - start, b[:, 0] * vdc * value + held)
                for start, end, value in zip(bounds[:-1], bounds[1:], level, strict=True)
            ]
            state = _exact_state(a, starts[k], pieces)
            acted = instants <= offset  # right-continuous bridge level at the point
            bridge = vdc * levels[acted][-1] if acted.any() else 0.0
            expected = c @ state + d[:, 0] * bridge + d[:, 1:] @ exogenous[k]
            np.testing.assert_allclose(values[k * points + p] / scale, expected / scale, atol=1e-11)


# --- switched plant: exact cases ----------------------------------------------------------


def test_lossless_l_filter_sampled_current_equals_the_averaged_model_exactly():
    # With R = 0 the inductor integrates the bridge voltage, and the switched-minus-averaged
    # voltage integrates to zero over every control period: the samples coincide for any duty.
    params, model = l_plant(resistance=0.0)
    averaged = DiscretePlant(model, params.sample_time)
    rng = np.random.default_rng(1)
    for modulation in ("bipolar", "unipolar"):
        plant = switched(params, model, modulation=modulation)
        averaged.reset()
        for _ in range(200):
            command, disturbance = rng.uniform(-400.0, 400.0), rng.uniform(-300.0, 300.0)
            plant.step([command], [0.0, disturbance])
            averaged.step([command], [0.0, disturbance])
            assert plant.state[0] == pytest.approx(averaged.state[0], abs=1e-9)


def test_saturation_clamps_and_counts():
    params, model = lcl_plant()
    plant = switched(params, model, computation_delay_samples=0)
    averaged = DiscretePlant(model, params.sample_time, computation_delay_samples=0)
    vdc = params.dc_link_voltage
    commands = [500.0] * 10 + [100.0] * 5 + [-600.0] * 3 + [vdc] * 2
    w = np.array([0.0, 0.0])
    for k, command in enumerate(commands):
        clamped = float(np.clip(command, -vdc, vdc))
        assert plant.signals(w, [command])[model.output_index("v_inv")] == clamped
        plant.step([command], w)
        averaged.step([clamped], w)
        assert plant.applied_control.tolist() == [clamped]
        if k < 10:  # at |m| = 1 the bridge output is constant: the averaged model is exact
            np.testing.assert_allclose(plant.state, averaged.state, rtol=1e-12, atol=1e-12)
    # m = +-1 exactly (the last two) is at the DC link, not beyond it.
    assert (plant.saturated_samples, plant.saturation_events) == (13, 2)
    plant.reset()
    assert (plant.saturated_samples, plant.saturation_events, plant.sample) == (0, 0, 0)


@pytest.mark.parametrize("hold", ["zoh", "ramp"])
def test_exogenous_hold_of_a_linear_disturbance(hold):
    # L filter, R = 0, bridge at +Vdc (m = 1, constant), v_ac(t) = a t sampled at k Ts.
    params, model = l_plant(resistance=0.0)
    plant = switched(params, model, computation_delay_samples=0, exogenous_hold=hold)
    vdc, ts, slope, inductance = params.dc_link_voltage, params.sample_time, 2e5, 2e-3
    for k in range(1, 51):
        plant.step([vdc], [0.0, slope * (k - 1) * ts])
        if hold == "zoh":  # v_ac held at a j Ts over [j, j+1)
            expected = (vdc * k * ts - slope * ts**2 * k * (k - 1) / 2) / inductance
        else:  # exact ramp from the second period on (no previous sample in the first)
            expected = (vdc * k * ts - slope * ts**2 * (k**2 - 1) / 2) / inductance
        assert plant.state[0] == pytest.approx(expected, rel=1e-12)


def test_unipolar_ripple_is_m_over_1_plus_m_of_bipolar():
    # L filter, R = 0, m = 0.5 and v_ac = m Vdc: the average current is constant and the
    # ripple periodic. With 64 points per 200 us period (16 per carrier period) all switching
    # instants of m = 0.5 lie on the waveform grid, so max - min is the exact peak-to-peak.
    params, model = l_plant(resistance=0.0)
    vdc, duty = params.dc_link_voltage, 0.5
    tc = 1.0 / 20e3
    ripples, spectra = {}, {}
    for modulation in ("bipolar", "unipolar"):
        plant = switched(
            params,
            model,
            computation_delay_samples=0,
            modulation=modulation,
            record_waveform=True,
            waveform_points_per_sample=64,
        )
        for _ in range(24):
            plant.step([duty * vdc], [0.0, duty * vdc])
        current = plant.waveform_signal("i")
        ripples[modulation] = current.max() - current.min()
        # The ripple is periodic in the carrier: its "harmonics" of 20 kHz.
        spectra[modulation] = harmonic_spectrum(current, plant.waveform_time_step, 20e3, 96)
    inductance = params.inductance
    assert ripples["bipolar"] == pytest.approx(vdc * tc * (1 - duty**2) / (2 * inductance))
    assert ripples["unipolar"] == pytest.approx(vdc * tc * duty * (1 - duty) / (2 * inductance))
    assert ripples["unipolar"] / ripples["bipolar"] == pytest.approx(duty / (1 + duty))
    # Bipolar ripple: a line at the carrier; unipolar: none there, its first line is at 2 fc.
    bipolar, unipolar = spectra["bipolar"], spectra["unipolar"]
    assert np.argmax(bipolar.harmonics[1:]) + 1 == 1
    assert np.argmax(unipolar.harmonics[1:]) + 1 == 2
    assert unipolar.harmonic(1) < 1e-9 * unipolar.harmonic(2)


def test_unipolar_dominant_sideband_is_at_twice_the_carrier():
    # L filter (5 kHz control, 20 kHz carrier) driven by a 60 Hz command against a 60 Hz grid.
    params, model = l_plant()
    ts = params.sample_time
    results = {}
    for modulation in ("bipolar", "unipolar"):
        plant = switched(
            params,
            model,
            modulation=modulation,
            record_waveform=True,
            waveform_points_per_sample=64,
            exogenous_hold="ramp",
        )
        for k in range(round(6 / F1 / ts)):
            plant.step([sine(200.0, k, ts)], [0.0, sine(190.0, k, ts)])
        results[modulation] = thd(
            plant.waveform_signal("i"), plant.waveform_time_step, F1, 50, True, 20e3, cycles=3
        )
    for modulation, band in (("bipolar", 1), ("unipolar", 2)):
        spectrum = results[modulation].spectrum
        high = spectrum.frequencies_hz > 5e3
        peak = spectrum.frequencies_hz[high][np.argmax(spectrum.amplitudes[high])]
        assert abs(peak - band * 20e3) <= 3 * F1, modulation
    bipolar, unipolar = results["bipolar"], results["unipolar"]
    assert unipolar.switching_bands[0] < 0.05 * unipolar.switching_bands[1]
    # Sine-triangle PWM: the 2 fc sideband group is the same for both schemes; unipolar
    # cancels the odd carrier groups.
    assert unipolar.switching_bands[1] == pytest.approx(bipolar.switching_bands[1], rel=0.05)
    assert unipolar.thd_switching < 0.5 * bipolar.thd_switching
    assert max(bipolar.thd, unipolar.thd) < 1e-3  # no baseband distortion below the 50th


# --- switched vs averaged -----------------------------------------------------------------


def compare_with_averaged(params, model, commands, disturbance, points=32):
    """Run the switched plant and two averaged references on the same inputs.

    Returns the switched waveform, the averaged trajectory on the same grid (a DiscretePlant
    at Ts / points fed the already delayed command), and the switched and averaged
    (DiscretePlant at Ts) measurements per control sample.
    """
    ts = params.sample_time
    plant = switched(params, model, record_waveform=True, waveform_points_per_sample=points)
    coarse = DiscretePlant(model, ts)
    fine = DiscretePlant(model, ts / points, computation_delay_samples=0)
    fine_outputs, measured, reference = [], [], []
    for k, command in enumerate(commands):
        w = np.array([0.0, disturbance(k, ts)])
        measured.append(plant.measurement(w))
        reference.append(coarse.measurement(w))
        applied = plant.applied_control  # the delayed command the PWM holds over [k, k+1)
        plant.step([command], w)
        coarse.step([command], w)
        for _ in range(points):
            fine_outputs.append(fine.signals(w))
            fine.step(applied, w)
    return plant.waveform()[1], np.array(fine_outputs), np.array(measured), np.array(reference)


@pytest.mark.parametrize("waveform", ["constant", "sinusoidal"])
def test_switched_l_filter_agrees_with_the_averaged_model_within_the_ripple(waveform):
    params, model = l_plant()
    ts, vdc, inductance, resistance = (
        params.sample_time,
        params.dc_link_voltage,
        params.inductance,
        params.resistance,
    )
    n = round(3 / F1 / ts)
    if waveform == "constant":
        commands, disturbance = [100.0] * n, functools.partial(sine, 0.0, offset=90.0)
    else:
        commands = [sine(300.0, k, ts) for k in range(n)]
        disturbance = functools.partial(sine, 290.0)
    wave, avg, measured, reference = compare_with_averaged(params, model, commands, disturbance)
    i = model.output_index("i")
    tc = 1.0 / 20e3
    ripple = vdc * tc / (4.0 * inductance)  # peak ripple, worst case m = 0: 2.5 A
    # The carrier-peak sample is the ripple's midpoint; what is left is the second moment of
    # the pulse pattern through the e^{-R t / L} weighting: R Vdc Tc^2 / (32 L^2) in steady
    # state (1.6 mA here).
    sampled = resistance * vdc * tc**2 / (32.0 * inductance**2)
    assert np.abs(measured - reference).max() <= 2.0 * sampled
    assert np.abs(measured - reference).max() < ripple
    # Pointwise, the switched current stays within the ripple of the averaged one.
    difference = wave[:, i] - avg[:, i]
    assert np.abs(difference).max() <= ripple + 2.0 * sampled
    assert np.abs(difference).max() > 0.5 * ripple * (1 - (100.0 / vdc) ** 2)  # it is there
    # Per control period the ripple averages out (same 32-point mean for both).
    period_means = difference.reshape(n, -1).mean(axis=1)
    assert np.abs(period_means).max() <= 0.02 * ripple


@pytest.mark.parametrize("waveform", ["constant", "sinusoidal"])
def test_switched_lcl_agrees_with_the_averaged_model_within_the_ripple(waveform):
    params, model = lcl_plant()
    ts, vdc = params.sample_time, params.dc_link_voltage
    l_i, l_g, cap = params.inverter_inductance, params.grid_inductance, params.capacitance
    n = round(2 / F1 / ts)
    grid = params.grid_voltage_peak
    if waveform == "constant":
        commands, disturbance = [15.0] * n, functools.partial(sine, 0.0)
    else:
        # The grid voltage plus 10 V a quarter period (83 samples) ahead: about 13 A of current.
        commands = [sine(grid, k, ts) + sine(10.0, k + 83, ts) for k in range(n)]
        disturbance = functools.partial(sine, grid)
    wave, avg, measured, reference = compare_with_averaged(params, model, commands, disturbance)
    tc = 1.0 / 20e3
    omega_c, omega_res = 2.0 * math.pi / tc, params.omega_res
    ripple_inv = vdc * tc / (4.0 * l_i)  # 3.3 A peak in the inverter-side inductor
    # That triangular ripple current flows into C: capacitor ripple of peak Vdc Tc^2 /
    # (32 L_i C) (1.04 V), and the grid current sees it through L_g: i_inv / (w_c^2 L_g C - 1).
    ripple_vc = vdc * tc**2 / (32.0 * l_i * cap)
    ripple_g = ripple_inv / (omega_c**2 * l_g * cap - 1.0)
    # At the carrier peak the capacitor voltage is at its ripple extremum (the ripple of an
    # integrated triangle), not at its mean: the PWM start leaves the filter offset by up to
    # ripple_vc from the averaged model, which rings at the lightly damped LCL resonance with
    # current amplitude ripple_vc / (w_res L). Factor 2: the offset moves with m.
    ring_inv = 2.0 * ripple_vc / (omega_res * l_i)
    ring_g = 2.0 * ripple_vc / (omega_res * l_g)
    i_inv, i_g = model.output_index("i_inv"), model.output_index("i_g")
    difference = wave - avg
    assert np.abs(difference[:, i_inv]).max() <= ripple_inv + ring_inv
    assert np.abs(difference[:, i_g]).max() <= ripple_g + ring_g
    period_means = difference[:, i_inv].reshape(n, -1).mean(axis=1)
    assert np.abs(period_means).max() <= ring_inv
    # The sampled measurement i_err = i_ref - i_g.
    assert np.abs(measured - reference).max() <= ripple_g + ring_g
    assert ripple_g + ring_g < 0.12 * ripple_inv


# --- inside the sample loop ---------------------------------------------------------------


def test_switched_plant_runs_inside_the_sample_loop_with_a_proportional_controller():
    params, model = l_plant()
    ts = params.sample_time
    timeline = Timeline(model.exogenous_inputs, ts, [SignalStep(0, "i_ref", 10.0)], 500)
    # Kp Ts / L = 0.3: z^2 - z + 0.3 with the one-sample delay, |z| = 0.55.
    gain = 3.0
    runs = {}
    for kind in ("averaged", "switched"):
        plant = switched(params, model) if kind == "switched" else None
        loop = SampleLoop(model, timeline, ProtectionLimits(), 1, plant=plant)
        rows = []
        while not loop.finished:
            _, error = loop.measurement()
            rows.append(loop.apply(gain * error))
        assert loop.trip_reason is None
        runs[kind] = np.array(rows)
    i = loop.record_names.index("i")
    current = runs["switched"][:, i]
    assert np.all(np.isfinite(runs["switched"]))
    assert np.abs(current).max() < 15.0
    final = gain * 10.0 / (gain + params.resistance)  # 9.375 A
    assert current[-50:] == pytest.approx(final, abs=0.01)
    ripple = params.dc_link_voltage / 20e3 / (4.0 * params.inductance)
    assert np.abs(current - runs["averaged"][:, i]).max() < 0.01 * ripple
    assert loop.plant.saturated_samples == 0
