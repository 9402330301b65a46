"""The classical controllers (inverse-based PI, P/PR ICOV) and the ICOV reading of a controller.

Every expectation here is derived by hand from the circuit formulas or computed independently
(a direct complex evaluation of ``C (sI - A)^-1 B + D``, a root finder on the exact closed-loop
magnitude), never copied from a run.
"""

import math

import control as ct
import numpy as np
import pytest
import scipy.optimize

from hinf_controller.classical import classical_icov, pi_inverse_based
from hinf_controller.icov import analyze_icov, bandwidth, default_frequencies, loop_margins

L_I, R_I, CAP = 1.5e-3, 0.1, 20e-6  # the LCL defaults: inverter-side L and R, filter C
W_R = 2 * math.pi * 60
OMEGA_I, OMEGA_V = 2 * math.pi * 2000, 2 * math.pi * 200
PROBE = np.array([0.3, 1.0, 37.7, 377.0, 1e3, 6.28e3, 3e4, 1e5, 1e6])  # rad/s


def evaluate(sys: ct.StateSpace, omega: np.ndarray) -> np.ndarray:
    """``C (j w I - A)^-1 B + D`` by a plain dense solve, shape (len(omega), outputs, inputs)."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    return np.array([C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D for w in omega])


def resonant_kv(s, kp, h=100.0, w_c=20.0, w_r=W_R):
    """The PR outer gain of the classical_icov docstring, from its formula."""
    return kp * (1 + h * 2 * w_c * s / (s**2 + 2 * w_c * s + w_r**2))


# --- inverse-based PI ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("inductance", "resistance", "bandwidth_hz"), [(2e-3, 0.2, 100), (5e-4, 1.5, 730)]
)
def test_pi_loop_gain_is_an_integrator_at_the_target_bandwidth(
    inductance, resistance, bandwidth_hz
):
    w_bw = 2 * math.pi * bandwidth_hz
    K = pi_inverse_based(inductance, resistance, w_bw)
    assert K.input_labels == ["i_err"] and K.output_labels == ["v_inv"]
    s = 1j * PROBE
    loop = evaluate(K, PROBE)[:, 0, 0] / (s * inductance + resistance)
    np.testing.assert_allclose(loop, w_bw / s, rtol=1e-9)


def test_pi_rejects_non_positive_design_values():
    with pytest.raises(ValueError, match="bandwidth"):
        pi_inverse_based(2e-3, 0.2, 0.0)
    with pytest.raises(ValueError, match="inductance"):
        pi_inverse_based(-2e-3, 0.2, 100.0)


# --- classical ICOV --------------------------------------------------------------------------


def test_classical_icov_has_the_icov_structure_exactly():
    K = classical_icov(L_I, CAP, OMEGA_I, OMEGA_V, W_R)
    assert K.input_labels == ["v_err", "i", "i_inv"]
    assert K.noutputs == 1 and K.nstates == 2
    # K2 and K3 are static gains, equal and opposite, bit for bit.
    assert np.all(K.B[:, 1:] == 0)
    assert K.D[0, 1] == -K.D[0, 2]
    response = evaluate(K, PROBE)
    assert np.array_equal(response[:, 0, 1], -response[:, 0, 2])
    ki = OMEGA_I * L_I
    np.testing.assert_allclose(response[:, 0, 1], ki, rtol=1e-12)
    # K1 / K2 is the PR gain Kv(s) with Kp = omega_v C.
    s = 1j * PROBE
    np.testing.assert_allclose(
        response[:, 0, 0] / response[:, 0, 1], resonant_kv(s, OMEGA_V * CAP), rtol=1e-9
    )


def test_classical_icov_resonant_parameters_and_output_name():
    K = classical_icov(
        L_I,
        CAP,
        OMEGA_I,
        OMEGA_V,
        W_R,
        control_input="u",
        resonant_gain_ratio=3.0,
        resonant_bandwidth=25.0,
    )
    assert K.output_labels == ["u"]
    s = 1j * PROBE
    response = evaluate(K, PROBE)
    expected = resonant_kv(s, OMEGA_V * CAP, h=3.0, w_c=25.0)
    np.testing.assert_allclose(response[:, 0, 0] / response[:, 0, 1], expected, rtol=1e-9)
    # At the grid frequency the resonant term adds exactly h times the proportional gain.
    at_wr = evaluate(K, np.array([W_R]))[0, 0]
    assert at_wr[0] / at_wr[1] == pytest.approx(OMEGA_V * CAP * (1 + 3.0), rel=1e-9)


def test_analyze_icov_reads_the_classical_design_back():
    K = classical_icov(L_I, CAP, OMEGA_I, OMEGA_V, W_R)
    analysis = analyze_icov(K, L_I, R_I, CAP)
    assert analysis.max_mismatch_below_omega_i == 0.0
    assert np.all(analysis.k2_k3_mismatch == 0.0)
    # Inner loop: T_i = Ki / (s L + R + Ki), |T_i| = 1/sqrt(2) at w^2 L^2 = 2 Ki^2 - (R + Ki)^2.
    ki = OMEGA_I * L_I
    omega_i = math.sqrt(2 * ki**2 - (R_I + ki) ** 2) / L_I
    assert analysis.omega_i == pytest.approx(omega_i, rel=1e-3)

    # Outer loop: the last -3 dB crossing of |l_v / (1 + l_v)|, l_v = Kv / (s C), by a root
    # finder on the exact formula.
    def closed_minus_3db(w):
        l_v = resonant_kv(1j * w, OMEGA_V * CAP) / (1j * w * CAP)
        return abs(l_v / (1 + l_v)) - 1 / math.sqrt(2)

    omega_v = scipy.optimize.brentq(closed_minus_3db, OMEGA_V / 2, OMEGA_V * 10, xtol=1e-9)
    grid = np.logspace(math.log10(omega_v * 1.01), 8, 2000)
    assert max(closed_minus_3db(w) for w in grid) < 0  # it is the last crossing
    assert analysis.omega_v == pytest.approx(omega_v, rel=1e-3)
    assert analysis.ratio == analysis.omega_i / analysis.omega_v
    summary = analysis.summary()
    assert summary["omega_i"] == analysis.omega_i
    assert summary["bandwidth_ratio"] == analysis.ratio
    assert summary["k2_k3_mismatch_below_omega_i"] == 0.0


def test_analyze_icov_measures_a_k2_k3_mismatch():
    # K2 = 10, K3 = -8: |K2 + K3| / max(|K2|, |K3|) = 2 / 10 at every frequency.
    K = ct.ss([], [], [], [[5.0, 10.0, -8.0]])
    analysis = analyze_icov(K, L_I, R_I, CAP)
    np.testing.assert_allclose(analysis.k2_k3_mismatch, 0.2, rtol=1e-12)
    assert analysis.max_mismatch_below_omega_i == pytest.approx(0.2, rel=1e-12)


@pytest.mark.parametrize(
    "controller",
    [
        ct.ss([], [], [], [[1.0, 2.0]]),  # two inputs
        ct.ss([], [], [], np.ones((2, 3))),  # two outputs
        ct.ss([[-1.0]], [[1.0, 1.0, 1.0, 1.0]], [[1.0]], [[0.0, 0.0, 0.0, 0.0]]),  # four inputs
    ],
)
def test_analyze_icov_rejects_a_controller_of_the_wrong_shape(controller):
    with pytest.raises(ValueError, match=r"inputs \(v_err, i, i_inv\) and one output"):
        analyze_icov(controller, L_I, R_I, CAP)


# --- bandwidth and margins -------------------------------------------------------------------


def test_bandwidth_of_a_first_order_loop_is_the_analytic_3db_frequency():
    # l = k / (s/p + 1): T = k / (s/p + 1 + k), |T| = 1/sqrt(2) at w = p sqrt(2 k^2 - (1 + k)^2).
    k, p = 10.0, 100.0
    w = default_frequencies()
    loop = k / (1j * w / p + 1)
    assert bandwidth(loop, w) == pytest.approx(p * math.sqrt(2 * k**2 - (1 + k) ** 2), rel=1e-3)
    # An integrator loop a / s closes to a / (s + a): -3 dB at a.
    assert bandwidth(250.0 / (1j * w), w) == pytest.approx(250.0, rel=1e-3)


def test_bandwidth_is_nan_when_the_closed_loop_never_reaches_3db():
    w = default_frequencies()
    # k = 1: |T| <= 1/2 everywhere.
    assert math.isnan(bandwidth(1.0 / (1j * w / 100 + 1), w))


def test_margins_of_an_integrator_with_a_lag_match_the_hand_calculation():
    # l = w_c / s / (s/p + 1): |l| = 1 at w_x^2 = p^2 / 2 (sqrt(1 + 4 w_c^2 / p^2) - 1),
    # phase -90 - atan(w_x / p): PM = 90 - atan(w_x / p); the phase never reaches -180.
    w_c, p = 100.0, 100.0
    w_x = math.sqrt(p**2 / 2 * (math.sqrt(1 + 4 * w_c**2 / p**2) - 1))
    phase_margin = 90 - math.degrees(math.atan(w_x / p))
    for w in (default_frequencies(), np.logspace(0, 4, 40001)):
        step = w[1] / w[0] - 1  # relative grid spacing: the resolution of a grid reading
        loop = w_c / (1j * w) / (1j * w / p + 1)
        margins = loop_margins(loop, w)
        assert margins.crossover == pytest.approx(w_x, rel=step)
        # The phase changes by at most 0.5 rad (29 degrees) per unit of ln(w).
        assert margins.phase_margin == pytest.approx(phase_margin, abs=60 * step)
        assert margins.gain_margin_db == math.inf


def test_margins_of_a_third_order_lag_match_the_hand_calculation():
    # l = k / (s/p + 1)^3: phase -180 at w = p tan(60 deg) = p sqrt(3), where |l| = k / 8;
    # |l| = 1 at w_x = p sqrt(k^(2/3) - 1), PM = 180 - 3 atan(w_x / p).
    k, p = 2.0, 1e3
    w_x = p * math.sqrt(k ** (2 / 3) - 1)
    w = np.logspace(1, 5, 40001)
    step = w[1] / w[0] - 1
    margins = loop_margins(k / (1j * w / p + 1) ** 3, w)
    assert margins.crossover == pytest.approx(w_x, rel=step)
    assert margins.phase_margin == pytest.approx(
        180 - 3 * math.degrees(math.atan(w_x / p)), abs=0.01
    )
    # |l| falls by 60 log10(e) * 3/4 = 19.5 dB per unit of ln(w) at the phase crossover.
    assert margins.gain_margin_db == pytest.approx(20 * math.log10(8 / k), abs=20 * step)


def test_margins_without_a_crossover_are_undefined():
    w = default_frequencies()
    margins = loop_margins(0.5 / (1j * w / 100 + 1), w)
    assert math.isnan(margins.crossover) and math.isnan(margins.phase_margin)
    assert margins.gain_margin_db == math.inf
