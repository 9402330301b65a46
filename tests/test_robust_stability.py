"""Robust stability of the sampled loop: the bracket on problems with a known answer, the
LFT against the direct computations, and the paper's designs over the default operating set."""

import math
import warnings

import control as ct
import numpy as np
import pytest
import scipy.optimize

from hinf_controller.config import ControllerConfig
from hinf_controller.design import design_controller
from hinf_controller.lft import (
    LinearFractional,
    descriptor_plant,
    radau_sampled_plant,
    radau_zoh_residual,
)
from hinf_controller.mixed_mu import (
    pack_scalings,
    real_mu_upper_bound,
    scaled_top_eigenvalue,
    unpack_scalings,
)
from hinf_controller.norms import frequency_response_lu
from hinf_controller.robust_stability import (
    SampledLoop,
    _balanced_top_eigenvalue,
    _block_positions,
    _pole_angles,
    disk_margins_at_input,
    monte_carlo,
    mu_sweep,
    mu_upper_bound,
    structured_mu_upper_bound,
    worst_case_search,
)
from inverter_plant.discrete_plant import DiscretePlant
from inverter_plant.models import make_plant
from scenario_runner.experiment import load_experiment

L0, R0, TS = 2e-3, 0.2, 2e-4  # the L filter's defaults, 5 kHz


def _l_filter_loop(gain: float, delay: int, **tolerances) -> SampledLoop:
    config = ControllerConfig(
        law="pi",
        plant="l_filter",
        operating_set={
            "inverter_inductance_tolerance": 0.0,
            "resistance_tolerance": 0.0,
            "delay_samples_min": delay,
            "delay_samples_max": delay,
            **tolerances,
        },
    )
    return SampledLoop(config, ct.ss([], [], [], [[gain]], TS))


def _bracket(loop: SampledLoop, delay: int):
    worst = worst_case_search(loop, delay)
    sweep = mu_sweep(loop, delay, extra_theta=_pole_angles(loop, worst, delay))
    return sweep, worst


def _lft_margin(loop: SampledLoop, delay: int, direction) -> float:
    """Scale of the first crossing of the LFT (Radau) loop along a direction, bisected."""
    direction = np.asarray(direction, dtype=float)

    def radius(t):
        return np.max(np.abs(np.linalg.eigvals(loop.lft_closed_loop_matrix(t * direction, delay))))

    high = next(t for t in np.linspace(0.01, 5.0, 500) if radius(t) >= 1.0)
    return scipy.optimize.brentq(lambda t: radius(t) - 1.0, high - 0.01, high, xtol=1e-12)


def test_lft_algebra_matches_the_matrices_it_represents():
    rng = np.random.default_rng(3)
    X = LinearFractional.affine(
        rng.normal(size=(3, 3)) + 4 * np.eye(3), {0: rng.normal(size=(3, 3))}
    )
    Y = LinearFractional.affine(rng.normal(size=(3, 3)), {1: np.outer([1.0, 2, 0], [0, 1, 1])})
    F = (X @ Y - 2.0 * Y).inverse() @ X
    for _ in range(5):
        delta = rng.uniform(-0.3, 0.3, 2)
        x, y = X.evaluate(delta), Y.evaluate(delta)
        expected = np.linalg.solve(x @ y - 2 * y, x)
        np.testing.assert_allclose(F.evaluate(delta), expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kind", ["grid_forming", "lcl_grid_following", "l_filter"])
def test_plant_lft_is_the_radau_step_and_close_to_the_zoh_plant(kind):
    config = ControllerConfig(
        law="pi" if kind == "l_filter" else "hinf",
        plant=kind,
        operating_set={"resistance_tolerance": 0.5},
    )
    loop = SampledLoop(
        config,
        ct.ss(
            [], [], [], np.zeros((1, len(config.plant_model().measurements))), config.sample_time
        ),
    )
    rng = np.random.default_rng(0)
    lft = loop.plant_lft
    points = []
    for _ in range(6):
        delta = rng.uniform(-1, 1, loop.n_parameters)
        values = loop.values(delta)
        E, A, B, n_states = descriptor_plant(kind, values)
        direct = radau_sampled_plant(E, A, B, n_states, loop.sample_time)
        np.testing.assert_allclose(lft.evaluate(delta), direct, rtol=1e-9, atol=1e-12)
        points.append(values)
    # Each inductance and capacitance enters once per Radau stage (3 rows of Delta), each
    # resistance once per stage and once on the right side (A on the states), the
    # grid-forming load (quadratic in delta) twice a stage and not on the right side (it acts
    # on v_L, an algebraic variable).
    expected = {"l_filter": 3 + 4, "lcl_grid_following": 9 + 8, "grid_forming": 9 + 8 + 6}[kind]
    assert lft.size == expected
    # Away from the stiff open-circuit load branch the Radau step (order 5) is close to the
    # ZOH plant: measured 3.3e-5 for the LCL (its resonance at up to 0.9 rad per sample).
    if kind != "grid_forming":
        assert radau_zoh_residual(kind, points, loop.sample_time) < 1e-4


def test_mu_bounds_on_matrices_with_known_mu():
    # Diagonal M: mu = max |m_ii| for real and complex scalars alike.
    M = np.diag([0.5, -2.0, 1j])
    assert mu_upper_bound(M)[0] == pytest.approx(2.0, rel=1e-6)
    assert structured_mu_upper_bound(M, np.arange(3))[0] == pytest.approx(2.0, rel=1e-3)
    assert real_mu_upper_bound(M, np.arange(3), upper=2.5).bound == pytest.approx(2.0, rel=1e-3)
    # A purely imaginary scalar is never reached by a real delta: 1 - j m delta != 0; a
    # complex delta reaches it.
    assert real_mu_upper_bound(np.array([[3j]]), np.array([0]), upper=3.0).bound < 0.05
    assert structured_mu_upper_bound(np.array([[3j]]), np.array([0]))[0] == pytest.approx(3.0)


def _complex_mu_lower_bound(M: np.ndarray, index: np.ndarray, points: int = 60) -> float:
    """``max rho(M diag(exp(j phi)[index]))`` over a grid of phases (the first one fixed at
    0: a common phase changes no spectral radius), refined locally from the grid's best:
    complex mu of repeated scalars is at least this (``delta = exp(j phi) / rho`` is
    singular)."""
    blocks = int(index.max()) + 1

    def radius(phases):
        phi = np.concatenate([[0.0], phases])
        return float(np.max(np.abs(np.linalg.eigvals(M * np.exp(1j * phi)[index][None, :]))))

    grid = np.linspace(0.0, 2 * math.pi, points, endpoint=False)
    candidates = np.array(np.meshgrid(*[grid] * (blocks - 1))).reshape(blocks - 1, -1).T
    start = max(candidates, key=radius)
    found = scipy.optimize.minimize(lambda p: -radius(p), start, method="Nelder-Mead")
    return max(radius(start), -float(found.fun))


def test_diagonal_bound_is_the_perron_root_on_a_positive_matrix():
    # M > 0 entrywise: mu = rho(M) (Delta = I reaches it, the Perron scaling proves it),
    # however unbalanced M is.
    rng = np.random.default_rng(3)
    spread = np.diag(np.geomspace(1e-3, 1e3, 4))
    M = spread @ rng.uniform(0.1, 1.0, size=(4, 4)) @ np.linalg.inv(spread)
    bound, d = mu_upper_bound(M)
    assert bound == pytest.approx(max(abs(np.linalg.eigvals(M))), rel=1e-7)
    scale = np.exp(d)
    assert np.linalg.norm(M * scale[:, None] / scale[None, :], 2) == pytest.approx(bound)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_diagonal_bound_lies_between_mu_and_the_perron_root_of_abs(seed):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    index = np.arange(3)
    bound, d = mu_upper_bound(M)
    assert _complex_mu_lower_bound(M, index) <= bound * (1 + 1e-9)
    assert bound <= max(abs(np.linalg.eigvals(np.abs(M)))) * (1 + 1e-9)
    scale = np.exp(d)
    assert np.linalg.norm(M * scale[:, None] / scale[None, :], 2) == pytest.approx(bound)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_full_block_bound_is_exact_for_three_complex_scalars(seed):
    # Three non-repeated complex scalars (2 s + f <= 3): the D-scaling bound is mu itself,
    # so the optimized bound must come down to the brute-force value (within its 1 %
    # smoothing), from the looser diagonal start.
    rng = np.random.default_rng(seed)
    spread = np.diag([1e-2, 1.0, 1e2])  # unbalanced: the start and the rounds must undo it
    M = spread @ (rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))) @ np.linalg.inv(spread)
    index = np.arange(3)
    exact = _complex_mu_lower_bound(M, index)
    bound, packed = structured_mu_upper_bound(M, index)
    assert exact * (1 - 1e-9) <= bound <= exact * 1.01
    assert bound <= mu_upper_bound(M)[0] * (1 + 1e-12)
    # The packed scalings prove the bound (the same figure on the returned S).
    S = unpack_scalings(packed, index, with_g=False)[0]
    assert np.linalg.norm(S @ M @ np.linalg.inv(S), 2) == pytest.approx(bound, rel=1e-9)


def test_balanced_top_eigenvalue_is_the_scaled_one_and_its_gradient_matches_differences():
    # The complex bound's evaluation: sigma_max(S M S^-1)^2 for a real block-diagonal S, the
    # same figure as the D-G form at G = 0; its gradient in S's block entries by central
    # differences, with and without the smoothing.
    rng = np.random.default_rng(3)
    index = np.array([0, 1, 0, 1, 2])
    n = index.size
    M = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
    same = index[:, None] == index[None, :]
    S = np.where(same, np.eye(n) + 0.3 * rng.normal(size=(n, n)), 0.0)
    positions = _block_positions(index)
    assert np.array_equal(np.sort(positions), np.flatnonzero(same.ravel()))
    value, gradient, top = _balanced_top_eigenvalue(M, S, positions)
    assert value == top == pytest.approx(np.linalg.norm(S @ M @ np.linalg.inv(S), 2) ** 2)
    packed = pack_scalings(S.astype(complex), np.zeros((n, n)), index)
    assert top == pytest.approx(scaled_top_eigenvalue(M, packed, index, 0.0)[2], rel=1e-12)
    direction = rng.normal(size=positions.size)
    h = 1e-6
    for temperature in (0.0, 0.05 * top):
        gradient = _balanced_top_eigenvalue(M, S, positions, temperature)[1]
        steps = []
        for sign in (1, -1):
            moved = S.copy().ravel()
            moved[positions] += sign * h * direction
            steps.append(_balanced_top_eigenvalue(M, moved.reshape(n, n), positions, temperature))
        difference = (steps[0][0] - steps[1][0]) / (2 * h)
        assert difference == pytest.approx(gradient @ direction, rel=1e-5)


def test_full_block_bound_is_valid_for_repeated_scalars():
    # Repeated complex scalars: between the brute-force lower bound and the diagonal bound,
    # with a warm start from a neighbouring matrix as the sweep gives it.
    rng = np.random.default_rng(5)
    index = np.array([0, 0, 1, 1, 2])
    M = rng.normal(size=(5, 5)) + 1j * rng.normal(size=(5, 5))
    near = M + 0.01 * rng.normal(size=(5, 5))
    for start in (None, structured_mu_upper_bound(near, index)[1]):
        bound, packed = structured_mu_upper_bound(M, index, start)
        assert _complex_mu_lower_bound(M, index, points=40) <= bound * (1 + 1e-9)
        assert bound <= mu_upper_bound(M)[0] * (1 + 1e-12)
        S = unpack_scalings(packed, index, with_g=False)[0]
        assert np.all(S[np.ix_([0, 1], [2, 3, 4])] == 0)  # block-diagonal: commutes with Delta
        assert np.linalg.norm(S @ M @ np.linalg.inv(S), 2) == pytest.approx(bound, rel=1e-9)


def test_an_unstable_nominal_loop_is_its_own_worst_case():
    # Delay 1, gain 20: the nominal pole pair is outside the unit circle (radius 1.41).
    loop = _l_filter_loop(20.0, 1, inverter_inductance_tolerance=0.2)
    assert loop.spectral_radius(np.zeros(1), 1) > 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # it divided 0 by 0 before: a RuntimeWarning
        worst = worst_case_search(loop, 1)
    assert worst.unstable and worst.scale == 0.0 and worst.spectral_radius > 1.0
    assert worst.evaluations == 1  # not a bisection of a ray towards 0
    assert worst.searched_to == pytest.approx(loop.physical_limit() * 0.999)


def test_first_order_loop_with_one_uncertain_gain():
    # x+ = (Phi - k Gamma) x with Phi = exp(-R T/L), Gamma = (1 - Phi)/R: unstable when the
    # pole passes -1, i.e. when L (the plant's gain 1/L) drops below L*.
    gain, tolerance = 15.0, 0.1

    def pole(inductance):
        phi = math.exp(-R0 * TS / inductance)
        return phi - gain * (1 - phi) / R0

    critical = scipy.optimize.brentq(lambda x: pole(x) + 1.0, 1e-4, L0)
    exact = (1 - critical / L0) / tolerance
    loop = _l_filter_loop(gain, 0, inverter_inductance_tolerance=tolerance)
    sweep, worst = _bracket(loop, 0)
    lower = sweep.margin_lower
    assert worst.unstable
    assert exact <= worst.scale * (1 + 1e-9)
    assert worst.scale == pytest.approx(exact, rel=2e-3)
    # The real bound is the LFT model's margin (the pole crosses z = -1) to the bisection's
    # 1 %; the complex bound is below it.
    lft_exact = _lft_margin(loop, 0, worst.delta / worst.scale)
    # (1e-6: the crossing angle is known to the bisection's accuracy, and real mu falls to 0
    # beside it; at the angle evaluated the bound is valid, the peak is missed by 1e-8.)
    assert lower <= lft_exact * (1 + 1e-6)
    assert lft_exact == pytest.approx(exact, rel=1e-4)  # the Radau model against the ZOH one
    assert lower == pytest.approx(lft_exact, rel=1.5e-2)
    assert sweep.margin_lower_complex <= lower * (1 + 1e-9)
    assert loop.values(worst.delta)["inductance"] == pytest.approx(critical, rel=1e-3)
    # Disk margin at the plant input: 1 / max |(S - T)/2| with L = k Gamma / (z - Phi).
    margins = disk_margins_at_input(loop, np.zeros(1), 0)
    phi = math.exp(-R0 * TS / L0)
    z = np.exp(1j * np.geomspace(1.0, math.pi / TS, 20001) * TS)
    loop_gain = gain * (1 - phi) / R0 / (z - phi)
    expected = 1 / np.max(np.abs((1 - loop_gain) / (2 * (1 + loop_gain))))
    assert margins["disk_margin"] == pytest.approx(expected, rel=1e-3)
    alpha = margins["disk_margin"]
    assert margins["gain_margin"] == pytest.approx((1 + alpha / 2) / (1 - alpha / 2), rel=1e-9)


def test_second_order_loop_with_uncertain_damping():
    # One sample of delay: z^2 - Phi z + k Gamma = 0, unstable when k Gamma(R) >= 1; Gamma
    # grows as the resistance (the damping of the RL branch) falls.
    tolerance, critical = 0.5, 0.05
    gain = critical / (1 - math.exp(-critical * TS / L0))  # k Gamma(R*) = 1
    exact = (1 - critical / R0) / tolerance
    loop = _l_filter_loop(gain, 1, resistance_tolerance=tolerance)
    sweep, worst = _bracket(loop, 1)
    lower = sweep.margin_lower
    assert worst.unstable
    assert exact <= worst.scale * (1 + 1e-9)
    assert worst.scale == pytest.approx(exact, rel=2e-3)
    # The poles cross at an angle the worst case's ray gives (real mu is 0 elsewhere: one real
    # parameter); there the real bound is the LFT model's margin, the complex one is lower.
    lft_exact = _lft_margin(loop, 1, worst.delta / worst.scale)
    # (1e-6: the crossing angle is known to the bisection's accuracy, and real mu falls to 0
    # beside it; at the angle evaluated the bound is valid, the peak is missed by 1e-8.)
    assert lower <= lft_exact * (1 + 1e-6)
    assert lft_exact == pytest.approx(exact, rel=1e-4)  # the Radau model against the ZOH one
    assert lower == pytest.approx(lft_exact, rel=1.5e-2)
    assert sweep.margin_lower_complex < 0.9 * lower
    assert loop.values(worst.delta)["resistance"] == pytest.approx(critical, rel=5e-3)


@pytest.fixture(scope="module")
def case_iv():
    design = design_controller(load_experiment("grid_forming_case_iv").controller)
    return design, SampledLoop(design.config, design.discrete)


@pytest.fixture(scope="module")
def classical_icov():
    design = design_controller(load_experiment("grid_forming_classical_icov").controller)
    return design, SampledLoop(design.config, design.discrete)


@pytest.mark.parametrize("which", ["case_iv", "classical_icov"])
def test_spectral_radius_is_the_stack_s_own_loop(which, request):
    design, loop = request.getfixturevalue(which)
    # delta = 0 is the plant's nominal point (20 ohm = 0.05 S): the design's own figure.
    assert loop.spectral_radius(np.zeros(loop.n_parameters), 1) == pytest.approx(
        design.discrete_spectral_radius, rel=1e-12
    )
    rng = np.random.default_rng(1)
    for _ in range(4):
        delta = rng.uniform(-1, 1, loop.n_parameters)
        assert loop.spectral_radius(delta, 1) == pytest.approx(
            loop.stack_spectral_radius(delta, 1), rel=1e-12
        )


def test_case_iv_is_unstable_at_open_circuit_inside_the_default_set(case_iv):
    _, loop = case_iv
    names = [p.name for p in loop.uncertain]
    open_circuit = np.zeros(loop.n_parameters)
    open_circuit[names.index("load_conductance")] = -1.0
    assert loop.values(open_circuit)["load_conductance"] == pytest.approx(0.0, abs=1e-15)
    # Unstable with the load unplugged (1.0155 with the controller of the earlier gamma
    # search, 1.0151 with the current one), on the stack's own discrete loop too.
    assert loop.spectral_radius(open_circuit, 1) > 1.01
    assert loop.stack_spectral_radius(open_circuit, 1) == pytest.approx(
        loop.spectral_radius(open_circuit, 1), rel=1e-12
    )
    # G = 0 is the models' exact open circuit, sampled as the stack's plant samples it.
    model = make_plant("grid_forming", loop.config.parameters, loop.formulation, 0.0)
    plant = DiscretePlant(model, loop.sample_time)
    np.testing.assert_allclose(
        loop.sampled_plant(open_circuit), np.hstack([plant.Ad, plant.Bd[:, :1]]), atol=1e-15
    )
    worst = worst_case_search(loop, 1)
    assert worst.unstable and worst.scale < 1.0
    assert loop.stack_spectral_radius(worst.delta, 1) >= 1.0
    _, radii = monte_carlo(loop, 1, 100, seed=0)
    assert np.mean(radii >= 1.0) > 0.05


def test_classical_icov_is_stable_over_the_default_set(classical_icov):
    _, loop = classical_icov
    worst = worst_case_search(loop, 1)
    _, radii = monte_carlo(loop, 1, 100, seed=0)
    assert np.all(radii < 1.0)
    assert not (worst.unstable and worst.scale <= 1.0)
    sweep = mu_sweep(loop, 1)
    assert sweep.nominal_radius < 1.0
    assert 0.0 < sweep.margin_lower <= (worst.scale if worst.unstable else math.inf)
    # The certified box holds no unstable point.
    _, inside = monte_carlo(loop, 1, 100, seed=1, scale=sweep.margin_lower)
    assert np.all(inside < 1.0)
    margins = disk_margins_at_input(loop, np.zeros(loop.n_parameters), 1)
    alpha = margins["disk_margin"]
    assert 0.0 < alpha < 2.0
    assert margins["gain_margin"] == pytest.approx((1 + alpha / 2) / (1 - alpha / 2), rel=1e-9)
    assert 0.0 < margins["phase_margin_deg"] < 90.0
    # Against the loop gain -z^-1 K P evaluated by LU factorizations in state space: the
    # balanced disk margin is 1 / max |(1 - L) / (2 (1 + L))|.
    design, _ = classical_icov
    ts = loop.sample_time
    plant_d = ct.c2d(design.config.plant_model().system, ts, "zoh")
    plant = ct.ss(plant_d.A, plant_d.B[:, :1], plant_d.C[:3], plant_d.D[:3, :1], ts)
    omega = np.geomspace(1.0, math.pi / ts * (1 - 1e-9), 20001)
    kp = frequency_response_lu(design.discrete * plant, omega)[:, 0, 0]
    loop_gain = -kp * np.exp(-1j * omega * ts)
    expected = 1 / np.max(np.abs((1 - loop_gain) / (2 * (1 + loop_gain))))
    assert alpha == pytest.approx(expected, rel=2e-3)


def _sweep_counting_optimizations(monkeypatch, loop, delay, **options):
    """mu_sweep, and how many complex-bound optimizations it made."""
    from hinf_controller import robust_stability

    calls = []

    def counted(M, index, start=None):
        calls.append(1)
        return structured_mu_upper_bound(M, index, start)

    monkeypatch.setattr(robust_stability, "structured_mu_upper_bound", counted)
    sweep = mu_sweep(loop, delay, **options)
    monkeypatch.undo()
    return sweep, len(calls)


def test_a_screened_sweep_finds_the_same_peak_with_fewer_optimizations(case_iv, monkeypatch):
    _, loop = case_iv
    worst = worst_case_search(loop, 1)
    assert worst.unstable
    angles = _pole_angles(loop, worst, 1)
    full, full_calls = _sweep_counting_optimizations(monkeypatch, loop, 1, extra_theta=angles)
    screen = 1.0 / worst.scale
    screened, screened_calls = _sweep_counting_optimizations(
        monkeypatch, loop, 1, extra_theta=angles, screen_below=screen
    )
    assert screened.peak == pytest.approx(full.peak, rel=1e-6)
    assert screened.margin_lower == pytest.approx(full.margin_lower, rel=1e-6)
    assert screened_calls < 0.6 * full_calls
    # A spared point keeps its diagonal-scaling bound: below the screen, and at least the
    # optimized complex bound the full sweep found there.
    full_complex = dict(zip(full.theta.tolist(), full.mu_complex, strict=True))
    spared = [
        (angle, value)
        for angle, value in zip(screened.theta.tolist(), screened.mu_complex, strict=True)
        if value < screen and angle in full_complex
    ]
    assert len(spared) > 20
    for angle, value in spared:
        assert value >= full_complex[angle] * (1 - 1e-9)
        assert screened.mu[np.flatnonzero(screened.theta == angle)[0]] == value


def test_a_screen_above_the_peak_spares_nothing_that_could_top_it(case_iv):
    _, loop = case_iv
    worst = worst_case_search(loop, 1)
    angles = _pole_angles(loop, worst, 1)
    full = mu_sweep(loop, 1, extra_theta=angles)
    # Every grid point spared at first; the real peak comes out below the screen, so the
    # points whose diagonal bound tops it are solved after all.
    screened = mu_sweep(loop, 1, extra_theta=angles, screen_below=100.0 * full.peak)
    # (Left at their diagonal bounds, the peak would be theirs: 1.6x the complex ones here.)
    assert screened.peak == pytest.approx(full.peak, rel=1e-3)
