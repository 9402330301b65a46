"""H-infinity norms: AB13DD, the pole-adapted sweep and their cross-check."""

import math
import warnings
from fractions import Fraction

import control as ct
import numpy as np
import pytest
import slycot

from hinf_controller import norms
from hinf_controller.norms import (
    NormCheck,
    NormMismatchError,
    frequency_response_lu,
    frequency_response_modal,
    hinf_norm_ab13dd,
    hinf_norm_sweep,
    verified_hinf_norm,
)

GRID_FREQUENCY = 377.0  # rad/s


def second_order(natural_frequency, damping):
    w, z = natural_frequency, damping
    return ct.ss(ct.tf([w**2], [1, 2 * z * w, w**2]))


def resonant_weight(w=GRID_FREQUENCY):
    """The project's resonant weight factor: peak 1000 exactly at w."""
    return ct.ss(ct.tf([1, 2 * w, w**2], [1, 0.002 * w, w**2]))


def modal_mimo(frequencies, dampings, n_outputs, n_inputs, seed, mix_states=True):
    """Sum of second-order modes with random output/input directions, densified."""
    rng = np.random.default_rng(seed)
    blocks, B_rows, C_cols = [], [], []
    for w, z in zip(frequencies, dampings, strict=True):
        # Real modal form: entries of the size of w (a companion form would have w^2).
        sigma, w_d = -z * w, w * math.sqrt(1 - z**2)
        blocks.append(np.array([[sigma, w_d], [-w_d, sigma]]))
        B_rows.append(math.sqrt(w) * rng.standard_normal((2, n_inputs)))
        C_cols.append(math.sqrt(w) * rng.standard_normal((n_outputs, 2)))
    A = np.zeros((2 * len(blocks),) * 2)
    for k, block in enumerate(blocks):
        A[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = block
    B, C = np.vstack(B_rows), np.hstack(C_cols)
    D = 0.1 * rng.standard_normal((n_outputs, n_inputs))
    if mix_states:
        # A well-conditioned dense change of coordinates, so that A is no longer sparse.
        Q, _ = np.linalg.qr(rng.standard_normal(A.shape))
        A, B, C = Q.T @ A @ Q, Q.T @ B, C @ Q
    return ct.ss(A, B, C, D)


def test_lightly_damped_second_order_matches_analytic_peak():
    damping = 1e-3
    G = second_order(GRID_FREQUENCY, damping)
    peak = 1 / (2 * damping * math.sqrt(1 - damping**2))
    peak_frequency = GRID_FREQUENCY * math.sqrt(1 - 2 * damping**2)
    for norm, frequency in (hinf_norm_ab13dd(G), hinf_norm_sweep(G)):
        assert norm == pytest.approx(peak, rel=1e-6)
        assert frequency == pytest.approx(peak_frequency, rel=1e-6)


def test_resonant_weight_peak_is_the_damping_ratio_quotient():
    # |W(jw)| = (2 w^2) / (0.002 w^2) = 1000 at s = j w, its maximum.
    for norm, frequency in (
        hinf_norm_ab13dd(resonant_weight()),
        hinf_norm_sweep(resonant_weight()),
    ):
        assert norm == pytest.approx(1000.0, rel=1e-9)
        assert frequency == pytest.approx(GRID_FREQUENCY, rel=1e-6)


def test_sweep_finds_a_peak_a_coarse_grid_misses():
    damping = 1e-4
    G = second_order(GRID_FREQUENCY, damping)
    peak = 1 / (2 * damping * math.sqrt(1 - damping**2))
    coarse = np.geomspace(1e-3, 1e5, 1000)
    coarse_peak = np.abs(frequency_response_lu(G, coarse)).max()
    assert coarse_peak < 0.05 * peak  # the coarse grid sees about 79 of 5000
    norm, frequency = hinf_norm_sweep(G)
    assert norm == pytest.approx(peak, rel=1e-6)
    assert frequency == pytest.approx(GRID_FREQUENCY, rel=1e-6)


def test_mimo_methods_agree_and_match_a_dense_local_sweep():
    G = modal_mimo([50.0, 377.0, 1131.0, 4e3], [0.3, 2e-3, 5e-3, 0.05], 3, 2, seed=1)
    check = verified_hinf_norm(G, rtol=1e-6)
    assert check.relative_difference < 1e-6
    # Independent brute force: a very fine linear grid around the reported peak.
    omega = check.sweep_frequency * (1 + np.linspace(-1e-2, 1e-2, 20001))
    brute = np.linalg.svd(frequency_response_lu(G, omega), compute_uv=False)[:, 0].max()
    assert brute <= check.value * (1 + 1e-9)
    assert brute == pytest.approx(check.value, rel=1e-6)


def test_sweep_of_a_30_state_mimo_system_finds_the_peak():
    # Its speed is a benchmark figure (benchmarks/bench_synthesis.py), not a test.
    frequencies = np.geomspace(10.0, 1e5, 15)
    dampings = np.geomspace(1e-3, 0.3, 15)
    G = modal_mimo(frequencies, dampings, 3, 3, seed=2)
    assert G.nstates == 30
    norm, _ = hinf_norm_sweep(G)
    assert norm == pytest.approx(hinf_norm_ab13dd(G)[0], rel=1e-6)


def test_mismatch_raises_with_both_values(monkeypatch):
    G = second_order(GRID_FREQUENCY, 1e-3)
    true_norm, true_frequency = hinf_norm_sweep(G)

    def inconsistent_sweep(sys):
        return 1.1 * true_norm, 0.5 * true_frequency

    monkeypatch.setattr(norms, "hinf_norm_sweep", inconsistent_sweep)
    with pytest.raises(NormMismatchError) as error:
        verified_hinf_norm(G, rtol=0.01)
    message = str(error.value)
    assert f"{true_norm:.6g}" in message and f"{1.1 * true_norm:.6g}" in message
    assert f"{true_frequency:.6g}" in message and f"{0.5 * true_frequency:.6g}" in message
    assert error.value.check.sweep == pytest.approx(1.1 * true_norm)
    # Within tolerance the larger (conservative) value is reported.
    assert verified_hinf_norm(G, rtol=0.2).value == pytest.approx(1.1 * true_norm)


def test_unstable_system_gives_infinite_norms_without_error():
    check = verified_hinf_norm(ct.tf([1], [1, -1]))
    assert check == NormCheck(math.inf, check.ab13dd_frequency, math.inf, check.sweep_frequency, 0)
    assert math.isinf(check.value)
    # An integrator is not strictly stable either.
    assert hinf_norm_sweep(ct.tf([1], [1, 0]))[0] == math.inf
    assert hinf_norm_ab13dd(ct.tf([1], [1, 0]))[0] == math.inf


def test_peak_at_infinite_frequency_and_static_gain():
    high_pass = ct.tf([2, 0], [1, 1])
    for norm, frequency in (hinf_norm_ab13dd(high_pass), hinf_norm_sweep(high_pass)):
        assert norm == pytest.approx(2.0, rel=1e-9)
        assert frequency == math.inf
    static = ct.ss([], [], [], [[3.0, 4.0]])
    assert hinf_norm_ab13dd(static) == (5.0, 0.0)
    assert hinf_norm_sweep(static) == (5.0, 0.0)


@pytest.mark.parametrize("method", ["tustin", "zoh"])
def test_discrete_time_methods_agree(method):
    sample_time = 1e-3
    G = second_order(0.9 * math.pi / sample_time, 1e-3) + second_order(GRID_FREQUENCY, 1e-4)
    Gd = ct.c2d(G, sample_time, method)
    check = verified_hinf_norm(Gd, rtol=1e-6)
    assert 0 < check.sweep_frequency <= math.pi / sample_time
    assert check.ab13dd_frequency == pytest.approx(check.sweep_frequency, rel=1e-5)
    omega = np.linspace(0, math.pi / sample_time, 200001)
    brute = np.linalg.svd(frequency_response_lu(Gd, omega), compute_uv=False)[:, 0].max()
    assert brute <= check.value * (1 + 1e-9)


def exact_sigma_max(sys, omega):
    """sigma_max of C (j omega I - A)^-1 B + D in exact rational arithmetic on the stored floats."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n, m = B.shape
    # Complex numbers as (real, imaginary) pairs of Fractions; the augmented matrix [jwI - A | B].
    rows = [
        [(Fraction(-A[i, j]), Fraction(omega) if i == j else Fraction(0)) for j in range(n)]
        + [(Fraction(B[i, k]), Fraction(0)) for k in range(m)]
        for i in range(n)
    ]

    def mul(a, b):
        return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]

    def div(a, b):
        den = b[0] ** 2 + b[1] ** 2
        return (a[0] * b[0] + a[1] * b[1]) / den, (a[1] * b[0] - a[0] * b[1]) / den

    for col in range(n):
        # Partial pivoting keeps the fractions small.
        pivot = max(range(col, n), key=lambda r: abs(complex(*map(float, rows[r][col]))))
        rows[col], rows[pivot] = rows[pivot], rows[col]
        for r in range(col + 1, n):
            if rows[r][col] != (0, 0):
                f = div(rows[r][col], rows[col][col])
                rows[r] = [
                    (x[0] - y[0], x[1] - y[1])
                    for x, y in zip(rows[r], (mul(f, v) for v in rows[col]), strict=True)
                ]
    X = [[None] * m for _ in range(n)]
    for i in range(n - 1, -1, -1):
        for k in range(m):
            acc = rows[i][n + k]
            for j in range(i + 1, n):
                product = mul(rows[i][j], X[j][k])
                acc = (acc[0] - product[0], acc[1] - product[1])
            X[i][k] = div(acc, rows[i][i])
    G = np.array(
        [
            [
                complex(
                    float(
                        Fraction(D[a, k]) + sum(Fraction(C[a, j]) * X[j][k][0] for j in range(n))
                    ),
                    float(sum(Fraction(C[a, j]) * X[j][k][1] for j in range(n))),
                )
                for k in range(m)
            ]
            for a in range(C.shape[0])
        ]
    )
    return np.linalg.svd(G, compute_uv=False)[0]


def stiff_inverter_closed_loop(gamma=1.0):
    """H-infinity closed loop built like the project's: LC filter, squared resonant weight.

    The SB10FD controller (fixed gamma, fast) has a pole at 2e10 rad/s next to the 377 rad/s
    internal model.  On this loop ``control.frequency_response`` (Hessenberg-based) was
    measured 22 % off at 377 rad/s.
    """
    L, R, C = 1.5e-3, 0.1, 50e-6
    plant = ct.ss(
        [[-R / L, -1 / L], [1 / C, 0]],
        [[0, 1 / L], [-1 / C, 0]],
        np.eye(2),
        0,
        inputs=["io", "u"],
        outputs=["vC", "iL"],
        name="P",
    )
    weight = resonant_weight() ** 2 * ct.tf([1 / 2000, 1], [1 / 20, 1]) * 0.5
    Wp = ct.ss(weight, inputs=["e"], outputs=["z1"], name="Wp")
    Wu = ct.ss(ct.tf([1e-3, 1], [1e-5, 1]) * 1e-2, inputs=["u"], outputs=["z2"], name="Wu")
    Wn = ct.ss([], [], [], [[1e-6]], inputs=["n"], outputs=["nn"], name="Wn")
    error = ct.summing_junction(["r", "-vC"], "e", name="error")
    current = ct.summing_junction(["iL", "nn"], "iLm", name="current")
    P = ct.ss(
        ct.interconnect(
            [plant, Wp, Wu, Wn, error, current],
            inplist=["r", "io", "n", "u"],
            outlist=["z1", "z2", "e", "iLm"],
        )
    )
    Ak, Bk, Ck, Dk, _ = slycot.sb10fd(P.nstates, 4, 4, 1, 2, gamma, P.A, P.B, P.C, P.D)
    controller = ct.ss(Ak, Bk, Ck, Dk)
    assert np.abs(controller.poles()).max() > 1e9
    return P.lft(controller)


def test_lu_response_is_exact_on_a_stiff_closed_loop():
    closed_loop = stiff_inverter_closed_loop()
    norm, frequency = hinf_norm_sweep(closed_loop)
    assert norm < 1.0  # SB10FD's gamma bounds the closed-loop norm
    for omega in (frequency, GRID_FREQUENCY, 10.0):
        lu = np.linalg.svd(frequency_response_lu(closed_loop, [omega]), compute_uv=False)[0, 0]
        exact = exact_sigma_max(closed_loop, omega)
        assert lu == pytest.approx(exact, rel=1e-8)
        assert exact <= norm * (1 + 1e-8)
    assert verified_hinf_norm(closed_loop).value == pytest.approx(norm, rel=1e-6)


def random_stable(seed, n_states, n_outputs, n_inputs):
    """A dense random stable system (control.rss: real and complex poles, some slow)."""
    np.random.seed(seed)  # noqa: NPY002 - control.rss draws from numpy's global generator
    return ct.rss(n_states, n_outputs, n_inputs, strictly_proper=False)


def relative_gap(a, b):
    """Largest difference of two responses, relative to the largest gain."""
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.parametrize("seed", range(6))
def test_modal_response_agrees_with_lu_on_random_stable_systems(seed):
    sys = random_stable(seed, 12, 2, 3)
    poles = np.linalg.eigvals(sys.A)
    grid = norms._frequency_grid(poles, None, 2000, 51, 10.0, 1e-3)
    assert (
        relative_gap(frequency_response_modal(sys, grid), frequency_response_lu(sys, grid)) < 1e-9
    )
    modal, lu = hinf_norm_sweep(sys), hinf_norm_sweep(sys, method="lu")
    assert modal[0] == pytest.approx(lu[0], rel=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_modal_response_agrees_with_lu_on_lightly_damped_systems(seed):
    dampings = [1e-4, 1e-3, 2e-3, 0.05]
    G = modal_mimo([377.0, 380.0, 1131.0, 4e3], dampings, 2, 5, seed=seed)
    grid = norms._frequency_grid(np.linalg.eigvals(G.A), None, 4000, 101, 10.0, 1e-3)
    response = norms._ModalResponse(G, None)
    modal = response.response(grid)
    assert response.n_lu == 0  # well conditioned: all modal
    assert relative_gap(modal, frequency_response_lu(G, grid)) < 1e-9
    modal_norm, lu_norm = hinf_norm_sweep(G), hinf_norm_sweep(G, method="lu")
    assert modal_norm[0] == pytest.approx(lu_norm[0], rel=1e-9)
    assert modal_norm[1] == pytest.approx(lu_norm[1], rel=1e-6)
    assert modal_norm[0] == pytest.approx(hinf_norm_ab13dd(G)[0], rel=1e-6)


def test_modal_response_falls_back_to_lu_on_the_stiff_closed_loop():
    """Where the eigen-decomposition is not accurate (7 % off on this loop), LU takes over."""
    closed_loop = stiff_inverter_closed_loop()
    grid = norms._frequency_grid(np.linalg.eigvals(closed_loop.A), None, 4000, 101, 10.0, 1e-3)
    response = norms._ModalResponse(closed_loop, None)
    raw, estimate = response._modal(grid)
    lu = frequency_response_lu(closed_loop, grid)
    assert relative_gap(raw, lu) > 1e-2  # the plain modal response is wrong here ...
    assert 0 < np.count_nonzero(estimate > 1e-4 * np.abs(lu).max())  # ... and says so
    checked = response.response(grid)
    assert response.n_lu > 0
    assert relative_gap(checked, lu) < 1e-9
    for omega in (GRID_FREQUENCY, 10.0):
        gain = np.linalg.svd(frequency_response_modal(closed_loop, [omega]), compute_uv=False)[0]
        assert gain[0] == pytest.approx(exact_sigma_max(closed_loop, omega), rel=1e-8)


def test_modal_response_of_a_discrete_system_agrees_with_lu():
    sample_time = 1e-3
    G = second_order(0.9 * math.pi / sample_time, 1e-3) + second_order(GRID_FREQUENCY, 1e-4)
    Gd = ct.c2d(G, sample_time, "tustin")
    omega = np.linspace(0, math.pi / sample_time, 5001)
    assert (
        relative_gap(frequency_response_modal(Gd, omega), frequency_response_lu(Gd, omega)) < 1e-8
    )
    assert hinf_norm_sweep(Gd)[0] == pytest.approx(hinf_norm_sweep(Gd, method="lu")[0], rel=1e-9)


def test_sweep_refuses_an_unknown_method():
    with pytest.raises(ValueError, match="method"):
        hinf_norm_sweep(second_order(1.0, 0.1), method="hessenberg")


def test_modal_response_of_a_defective_matrix_is_lu_without_overflow():
    """A Jordan block (here z = 0 twice, one eigenvector) has no eigenvector basis: the modal
    path is skipped instead of inverting a V singular to working precision (its inverse's
    entries are about 1e291 here, and their squares overflowed in the norms)."""
    A = np.zeros((4, 4))
    A[0, 1] = 1.0  # the Jordan block at 0
    A[2, 2], A[3, 3] = 0.5, 0.9
    rng = np.random.default_rng(0)
    sys = ct.ss(A, rng.normal(size=(4, 2)), rng.normal(size=(1, 4)), np.zeros((1, 2)), 1e-4)
    omega = np.geomspace(1.0, math.pi / 1e-4, 50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        response = norms._ModalResponse(sys, 1e-4)
        values = response.response(omega)
    assert response.n_lu == omega.size
    assert relative_gap(values, norms._FrequencyResponse(sys, 1e-4).response(omega)) < 1e-12
