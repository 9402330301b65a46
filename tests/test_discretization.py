"""Fast-mode residualization, order reduction, sampling and the per-sample controller."""

import math

import control as ct
import numpy as np
import pytest

from hinf_controller.discrete_controller import DiscreteController
from hinf_controller.discrete_loop import discrete_closed_loop, discrete_stability
from hinf_controller.discretization import (
    DiscretizationReport,
    discretize_controller,
    reduce_order,
    remove_fast_modes,
)
from hinf_controller.norms import frequency_response_lu, hinf_norm_sweep

SAMPLE_TIME = 5e-5  # s, the 20 kHz control rate


def response(sys, omega):
    return frequency_response_lu(sys, omega)[:, 0, 0]


def named(sys, inputs="e", outputs="u", name="K"):
    return ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=[inputs], outputs=[outputs], name=name)


# --- remove_fast_modes -----------------------------------------------------------------------


def test_residualizing_a_fast_lag_keeps_the_low_frequency_response():
    K = named(ct.ss(ct.tf([10], [1, 10]) * ct.tf([1e9], [1, 1e9])))
    K_slow, n_removed, fastest = remove_fast_modes(K, 1e5)
    assert (K_slow.nstates, n_removed) == (1, 1)
    assert fastest == pytest.approx(1e9, rel=1e-9)
    assert K_slow.poles() == pytest.approx([-10.0], rel=1e-9)
    omega = np.geomspace(1e-2, 1e3, 200)
    np.testing.assert_allclose(response(K_slow, omega), response(K, omega), rtol=1e-6)
    assert K_slow.dcgain() == pytest.approx(1.0, rel=1e-12)
    assert (K_slow.input_labels, K_slow.output_labels, K_slow.name) == (["e"], ["u"], "K")


def test_residualization_keeps_the_fast_modes_dc_contribution():
    # The fast branch carries half the DC gain: truncating it would give 1 instead of 2.
    K = ct.ss(ct.tf([10], [1, 10]) + ct.tf([1e9], [1, 1e9]))
    K_slow, n_removed, _ = remove_fast_modes(K, 1e5)
    assert (K_slow.nstates, n_removed) == (1, 1)
    assert K_slow.dcgain() == pytest.approx(2.0, rel=1e-12)
    omega = np.geomspace(1e-2, 1e2, 100)
    np.testing.assert_allclose(response(K_slow, omega), response(K, omega), rtol=1e-6)


def test_fast_unstable_mode_cannot_be_residualized():
    K = ct.ss(ct.tf([1], [1, 10]) * ct.tf([1], [1, -1e9]))
    with pytest.raises(ValueError, match="unstable"):
        remove_fast_modes(K, 1e5)


def test_nothing_to_remove_returns_the_system_unchanged():
    K = ct.ss(ct.tf([1, 100], [1, 0]))
    K_slow, n_removed, fastest = remove_fast_modes(K, 1e5)
    assert (K_slow is K, n_removed, fastest) == (True, 0, None)
    with pytest.raises(ValueError):
        remove_fast_modes(K, 0.0)


def test_removing_all_modes_leaves_the_dc_gain():
    K = ct.ss(ct.tf([3e12], [1, 1e12]))
    K_slow, n_removed, _ = remove_fast_modes(K, 1e5)
    assert (K_slow.nstates, n_removed) == (0, 1)
    assert K_slow.D[0, 0] == pytest.approx(3.0, rel=1e-12)


# --- discretize_controller -------------------------------------------------------------------


def transfer_coefficients(sys):
    """Numerator and denominator of a SISO system, normalized to a monic denominator."""
    tf = ct.tf(sys)
    num, den = np.atleast_1d(np.squeeze(tf.num[0][0])), np.atleast_1d(np.squeeze(tf.den[0][0]))
    return num / den[0], den / den[0]


def test_tustin_pi_matches_the_bilinear_transform():
    Kp, Ki, Ts = 0.5, 200.0, 1e-4
    K = ct.ss(ct.tf([Kp, Ki], [1, 0]))
    Kd, report = discretize_controller(K, Ts, "tustin")
    # Kp + Ki Ts (z + 1) / (2 (z - 1)) = ((Kp + Ki Ts/2) z + (Ki Ts/2 - Kp)) / (z - 1)
    num, den = transfer_coefficients(Kd)
    np.testing.assert_allclose(num, [Kp + Ki * Ts / 2, Ki * Ts / 2 - Kp], rtol=1e-12)
    np.testing.assert_allclose(den, [1.0, -1.0], rtol=1e-12)
    assert Kd.dt == Ts
    assert (report.n_fast_modes_removed, report.final_order) == (0, 1)


def test_zoh_first_order_lag_has_the_exponential_pole():
    a, Ts = 300.0, 1e-3
    Kd, _ = discretize_controller(ct.tf([a], [1, a]), Ts, "zoh")
    pole = math.exp(-a * Ts)
    num, den = transfer_coefficients(Kd)
    np.testing.assert_allclose(den, [1.0, -pole], rtol=1e-12)
    np.testing.assert_allclose(num, [1.0 - pole], rtol=1e-12)


def test_discretization_report_describes_the_fast_mode_removal():
    K = named(ct.ss(ct.tf([1, 100], [1, 0]) * ct.tf([1], [1e-12, 1])))
    Kd, report = discretize_controller(K, SAMPLE_TIME)
    assert isinstance(report, DiscretizationReport)
    assert report.fast_mode_limit == pytest.approx(2 * math.pi / SAMPLE_TIME)
    assert (report.continuous_order, report.n_fast_modes_removed, report.final_order) == (2, 1, 1)
    assert report.fastest_removed_pole == pytest.approx(1e12, rel=1e-9)
    assert report.decoupling_error < 1e-9
    assert (report.reduction_order, report.hankel_singular_values) == (None, ())
    assert (Kd.dt, Kd.nstates, Kd.input_labels, Kd.output_labels) == (SAMPLE_TIME, 1, ["e"], ["u"])
    summary = report.summary()
    assert "tustin" in summary and "1e+12" in summary and "\n" not in summary
    # The slow pole (the integrator, which control's tf -> ss conversion has already moved to
    # about 1e-6 rad/s) survives and is mapped by z = (1 + p Ts/2) / (1 - p Ts/2).
    slow_pole = K.poles()[np.argmin(np.abs(K.poles()))].real
    assert abs(slow_pole) < 1e-5
    tustin_pole = (1 + slow_pole * SAMPLE_TIME / 2) / (1 - slow_pole * SAMPLE_TIME / 2)
    assert Kd.poles().real == pytest.approx([tustin_pole], abs=1e-14)


def test_a_static_gain_discretizes_to_itself():
    K = ct.ss([], [], [], [[2.5, -1.0]], inputs=["a", "b"], outputs=["u"], name="gain")
    for method in ("tustin", "zoh"):
        Kd, report = discretize_controller(K, SAMPLE_TIME, method)
        assert (Kd.nstates, Kd.dt, report.final_order) == (0, SAMPLE_TIME, 0)
        np.testing.assert_array_equal(Kd.D, [[2.5, -1.0]])
        assert Kd.input_labels == ["a", "b"]


def test_discretize_rejects_bad_arguments():
    K = ct.ss(ct.tf([1], [1, 1]))
    with pytest.raises(ValueError):
        discretize_controller(K, 0.0)
    with pytest.raises(ValueError):
        discretize_controller(K, SAMPLE_TIME, method="euler")
    with pytest.raises(ValueError):
        discretize_controller(ct.c2d(K, SAMPLE_TIME), SAMPLE_TIME)


# --- reduce_order ----------------------------------------------------------------------------


def test_balanced_truncation_meets_the_hankel_error_bound():
    # Two dominant modes and two weak ones.
    K = named(
        ct.ss(
            ct.tf([100], [1, 10])
            + ct.tf([50], [1, 3])
            + ct.tf([1e-3], [1, 30])
            + ct.tf([1e-3], [1, 60])
        )
    )
    Kd, report = discretize_controller(K, SAMPLE_TIME, reduction_order=2)
    hsv = report.hankel_singular_values
    assert len(hsv) == 4 and report.final_order == 2
    K_reduced = reduce_order(K, 2)
    assert (K_reduced.nstates, K_reduced.input_labels, K_reduced.name) == (2, ["e"], "K")
    error_norm, _ = hinf_norm_sweep(K - K_reduced)
    assert error_norm <= 2 * sum(hsv[2:]) * (1 + 1e-6)
    assert "Hankel" in report.summary()


def test_reduction_keeps_an_integrator():
    K = ct.ss(ct.tf([2, 100], [1, 0]) * ct.tf([1], [1e-3, 1]) * ct.tf([1], [1e-4, 1]))
    K_reduced = reduce_order(K, 2)
    assert np.min(np.abs(K_reduced.poles())) < 1e-6
    # The integral gain (low-frequency asymptote 100/s) is kept.
    assert abs(response(K_reduced, [1e-3])[0]) == pytest.approx(1e5, rel=1e-3)


def test_reduce_order_validates_the_order():
    K = ct.ss(ct.tf([1], [1, 1]) * ct.tf([1], [1, 2]))
    for order in (0, 3, 1.5):
        with pytest.raises(ValueError):
            reduce_order(K, order)
    unstable = ct.ss(ct.tf([1], [1, -1]) * ct.tf([1], [1, -2]) * ct.tf([1], [1, 5]))
    with pytest.raises(ValueError, match="unstable"):
        reduce_order(unstable, 1)


# --- DiscreteController ----------------------------------------------------------------------


def random_discrete_system(n_states, n_inputs, n_outputs, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n_states, n_states))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return ct.ss(
        A,
        rng.standard_normal((n_states, n_inputs)),
        rng.standard_normal((n_outputs, n_states)),
        rng.standard_normal((n_outputs, n_inputs)),
        SAMPLE_TIME,
    )


def test_step_reproduces_forced_response():
    Kd = random_discrete_system(4, 2, 3, seed=0)
    controller = DiscreteController.from_statespace(Kd)
    rng = np.random.default_rng(1)
    n_samples = 200
    measurements = rng.standard_normal((n_samples, 2))
    initial_state = rng.standard_normal(4)
    controller.reset(initial_state)
    outputs = np.array([controller.step(y) for y in measurements])
    expected = ct.forced_response(
        Kd, T=np.arange(n_samples) * SAMPLE_TIME, U=measurements.T, X0=initial_state
    ).outputs.T
    np.testing.assert_allclose(outputs, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_output_does_not_advance_and_nan_leaves_the_state():
    controller = DiscreteController(
        [[0.5, 0.1], [0.0, 0.8]], [[1.0], [2.0]], [[1.0, -1.0]], [[0.3]]
    )
    controller.step([1.0])
    state = controller.state.copy()
    first = controller.output([2.0])
    np.testing.assert_array_equal(controller.output([2.0]), first)
    np.testing.assert_array_equal(controller.state, state)
    for bad in ([math.nan], [math.inf], [1.0, 2.0]):
        with pytest.raises(ValueError):
            controller.step(bad)
        np.testing.assert_array_equal(controller.state, state)
    assert controller.step([2.0]) == pytest.approx(first)
    controller.reset()
    np.testing.assert_array_equal(controller.state, [0.0, 0.0])


def test_bumpless_start_matches_the_previous_output():
    Kd = random_discrete_system(5, 2, 2, seed=3)
    controller = DiscreteController.from_statespace(Kd)
    previous, measurement = np.array([0.7, -1.2]), np.array([0.1, 0.4])
    residual = controller.bumpless_start(previous, measurement)
    assert residual < 1e-12
    np.testing.assert_allclose(controller.step(measurement), previous, atol=1e-12)
    # With C = 0 the output cannot be moved: the residual says so.
    blind = DiscreteController([[0.5]], [[1.0]], [[0.0]], [[2.0]])
    residual = blind.bumpless_start([1.0], [0.0])
    assert residual == pytest.approx(1.0)


def test_static_gain_controller_and_names():
    K = ct.ss([], [], [], [[2.0, -1.0]], SAMPLE_TIME, inputs=["v", "i"], outputs=["u"])
    controller = DiscreteController.from_statespace(K)
    assert controller.step([1.0, 3.0]) == pytest.approx([-1.0])
    assert (controller.input_names, controller.output_names) == (("v", "i"), ("u",))
    assert controller.sample_time == SAMPLE_TIME
    with pytest.raises(ValueError):
        DiscreteController([[1.0]], [[1.0, 2.0]], [[1.0]], [[0.0]])


# --- discrete_closed_loop / discrete_stability -----------------------------------------------


def first_order_plant(sample_time):
    """1/(s + 1) under a zero-order hold: x+ = a x + b u with a = exp(-Ts), b = 1 - a."""
    return ct.c2d(ct.ss(ct.tf([1], [1, 1])), sample_time, "zoh")


def gain(k, sample_time):
    return ct.ss([], [], [], [[k]], sample_time)


def test_critical_gains_with_and_without_computation_delay():
    Ts = 0.1
    a = math.exp(-Ts)
    b = 1 - a
    plant = first_order_plant(Ts)
    # Negative feedback of gain g is K = -g here (positive-feedback convention).
    # No delay: z - a + g b = 0, pole a - g b reaches -1 at g = (1 + a) / b.
    # One delay: z^2 - a z + g b = 0, |z|^2 = g b reaches 1 at g = 1 / b.
    critical = {0: (1 + a) / b, 1: 1 / b}
    assert critical[1] < critical[0]
    for delay, g in critical.items():
        assert discrete_stability(plant, gain(-0.99 * g, Ts), delay)[0]
        assert not discrete_stability(plant, gain(-1.01 * g, Ts), delay)[0]
        assert discrete_stability(plant, gain(-g, Ts), delay)[1] == pytest.approx(1.0, abs=1e-9)
    # Positive feedback: pole a + k b, unstable from k = 1 on.
    stable, radius = discrete_stability(plant, gain(0.5, Ts), 0)
    assert stable and radius == pytest.approx(a + 0.5 * b, rel=1e-12)
    assert not discrete_stability(plant, gain(1.01, Ts), 0)[0]


def test_closed_loop_matches_a_sample_by_sample_simulation():
    Ts = 0.01
    plant = ct.c2d(ct.ss(ct.tf([1], [1, 2, 5])), Ts, "zoh")
    controller_d = ct.ss([[0.9]], [[1.0]], [[-0.5]], [[-0.8]], Ts)
    delay = 2
    loop = discrete_closed_loop(plant, controller_d, delay)
    assert loop.nstates == plant.nstates + 1 + delay
    n_samples = 60
    disturbance = np.sin(0.3 * np.arange(n_samples))
    expected = ct.forced_response(loop, T=np.arange(n_samples) * Ts, U=disturbance).outputs

    controller = DiscreteController.from_statespace(controller_d)
    x = np.zeros(plant.nstates)
    pending = [0.0] * delay  # controller outputs on their way to the plant, oldest first
    simulated = []
    for d in disturbance:
        u = pending[0] + d
        y = (plant.C @ x + plant.D[:, 0] * u)[0]
        simulated.append(y)
        pending = pending[1:] + [controller.step([y])[0]]
        x = plant.A @ x + plant.B[:, 0] * u
    np.testing.assert_allclose(simulated, expected, atol=1e-12)


def test_closed_loop_rejects_mismatched_systems():
    plant = first_order_plant(0.1)
    with pytest.raises(ValueError):
        discrete_closed_loop(plant, gain(1.0, 0.2))
    with pytest.raises(ValueError):
        discrete_closed_loop(plant, ct.ss([], [], [], [[1.0, 1.0]], 0.1))
    with pytest.raises(ValueError):
        discrete_closed_loop(plant, gain(1.0, 0.1), delay_samples=-1)
