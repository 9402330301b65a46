"""The real-mu upper bound (D-G scalings, LMI): matrices with known real mu, a brute-force
real mu it must not undercut, never above the complex bound, and every bound verified."""

import numpy as np
import pytest

from hinf_controller import mixed_mu
from hinf_controller.mixed_mu import real_mu_upper_bound, verified_real_mu_bound
from hinf_controller.robust_stability import structured_mu_upper_bound


def _brute_force_real_mu(M: np.ndarray, index: np.ndarray, n_points: int = 20001) -> float:
    """Real mu of two real scalars: along the box's boundary, the directions where an
    eigenvalue of ``M diag(v[index])`` is real (sign changes of its imaginary part, bisected);
    ``det(I - t M diag(v)) = 0`` at ``t = 1 / lambda`` for a real positive ``lambda``."""

    def direction(s):  # the boundary of [-1, 1]^2, s in [0, 8)
        side, r = divmod(s, 2.0)
        return {
            0: (1.0, r - 1),
            1: (1 - r, 1.0),
            2: (-1.0, 1 - r),
            3: (r - 1, -1.0),
        }[int(side) % 4]

    def eigenvalues(s):
        v = np.asarray(direction(s))
        return np.linalg.eigvals(M * v[index][None, :])

    grid = np.linspace(0.0, 8.0, n_points)
    best = 0.0
    previous = eigenvalues(grid[0])
    for a, b in zip(grid[:-1], grid[1:], strict=True):
        current = eigenvalues(b)
        for k in range(current.size):
            # Match eigenvalue k of b to the nearest one of a (fine grid: they move little).
            j = int(np.argmin(np.abs(previous - current[k])))
            if np.sign(previous[j].imag) != np.sign(current[k].imag):
                low, high, target = a, b, current[k]
                for _ in range(60):
                    middle = 0.5 * (low + high)
                    values = eigenvalues(middle)
                    nearest = values[int(np.argmin(np.abs(values - target)))]
                    if np.sign(nearest.imag) == np.sign(target.imag):
                        high, target = middle, nearest
                    else:
                        low = middle
                if target.real > 1e-9:
                    best = max(best, float(target.real))
        previous = current
    return best


def test_known_real_mu():
    # Diagonal: mu = max |m_ii| over the real entries (an imaginary one is never reached).
    M = np.diag([0.5, -2.0, 3j])
    bound = real_mu_upper_bound(M, np.arange(3), upper=3.0)
    assert bound.bound == pytest.approx(2.0, rel=2e-3)
    assert verified_real_mu_bound(M, bound.D, bound.G) == pytest.approx(bound.bound, rel=1e-9)
    assert real_mu_upper_bound(np.array([[1j]]), np.array([0]), upper=1.0).bound < 1e-3


@pytest.mark.parametrize("seed", [0, 2, 4])  # seeds whose real mu is not 0
def test_random_matrix_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    index = np.array([0, 0, 1])
    M = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    exact = _brute_force_real_mu(M, index)
    complex_bound = structured_mu_upper_bound(M, index)[0]
    bound = real_mu_upper_bound(M, index, upper=complex_bound, rtol=1e-4)
    assert exact > 0
    assert bound.bound >= exact * (1 - 1e-6)
    assert bound.bound <= complex_bound * (1 + 1e-9)
    # The scalings returned prove the figure reported (block-diagonal D > 0 and G).
    assert verified_real_mu_bound(M, bound.D, bound.G) == pytest.approx(bound.bound, rel=1e-9)
    for D in (bound.D, bound.G):
        assert np.all(D[np.ix_([0, 1], [2])] == 0)
    assert np.all(np.linalg.eigvalsh(bound.D) > 0)


def test_real_bound_never_above_the_complex_one():
    rng = np.random.default_rng(7)
    for _ in range(4):
        index = np.array([0, 1, 1, 2])
        M = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))
        complex_bound = structured_mu_upper_bound(M, index)[0]
        bound = real_mu_upper_bound(M, index, upper=complex_bound)
        assert bound.bound <= complex_bound * (1 + 1e-12)


def test_below_stops_as_soon_as_a_frequency_cannot_raise_the_maximum():
    M = np.diag([0.5, 2.0 + 0j])
    quick = real_mu_upper_bound(M, np.arange(2), upper=2.0, below=3.0)
    assert quick.bound <= 2.0 and quick.solves == 0
    stopped = real_mu_upper_bound(M, np.arange(2), upper=2.5, below=2.2)
    assert 2.0 * (1 - 1e-3) <= stopped.bound <= 2.2 and stopped.solves <= 1


def _bisection(M: np.ndarray, index: np.ndarray, upper: float, rtol: float) -> float:
    """The bound as the analysis computed it before the local optimization and the warm
    starts: a plain bisection of the LMI from half the complex bound, each step verified."""
    program = mixed_mu._Program(M, index)
    best, low, beta = upper, 0.0, 0.5 * upper
    for _ in range(40):
        found = program.solve(beta)
        verified = np.inf if found is None else verified_real_mu_bound(M, *found)
        best = min(best, verified)
        if verified > beta * (1 + rtol):
            low = beta
        if best - low <= rtol * best:
            break
        beta = 0.5 * (low + best)
    return best


def test_real_program_for_a_real_matrix_gives_the_complex_program_s_bound():
    # A real matrix (z = 1, -1, infinity) gets the real symmetric program (D real, G
    # imaginary); its bound is the one of the Hermitian program, to the bisection.
    rng = np.random.default_rng(11)
    index = np.array([0, 0, 1, 1, 2])
    M = rng.normal(size=(5, 5))
    assert mixed_mu._Program(M.astype(complex), index).real
    real = real_mu_upper_bound(M, index, upper=10.0, rtol=1e-4)
    # A vanishing imaginary part (1e-300) makes the program Hermitian, the problem the same.
    assert not mixed_mu._Program(M + 1e-300j, index).real
    hermitian = _bisection(M + 1e-300j, index, 10.0, 1e-4)
    assert real.bound == pytest.approx(hermitian, rel=3e-4)
    assert verified_real_mu_bound(M, real.D, real.G) == pytest.approx(real.bound, rel=1e-9)
    assert np.allclose(real.D.imag, 0) and np.allclose(real.G.real, 0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_warm_started_bound_equals_the_plain_bisection_to_its_tolerance(seed):
    # The starts, the local optimization and the first step at (1 - rtol) of the bound only
    # change the path: the bound is the plain bisection's to rtol, and verified.
    rng = np.random.default_rng(seed)
    index = np.array([0, 0, 1, 1, 2, 2])
    M = rng.normal(size=(6, 6)) + 1j * rng.normal(size=(6, 6))
    complex_bound = structured_mu_upper_bound(M, index)[0]
    rtol = 1e-2
    plain = _bisection(M, index, complex_bound, rtol)
    near = M + 0.01 * (rng.normal(size=(6, 6)) + 1j * rng.normal(size=(6, 6)))
    neighbour = real_mu_upper_bound(near, index, upper=structured_mu_upper_bound(near, index)[0])
    bound = real_mu_upper_bound(
        M, index, upper=complex_bound, rtol=rtol, starts=[(neighbour.D, neighbour.G)]
    )
    assert bound.bound == pytest.approx(plain, rel=rtol)
    assert bound.bound - bound.low <= rtol * bound.bound * (1 + 1e-9)
    assert verified_real_mu_bound(M, bound.D, bound.G) == pytest.approx(bound.bound, rel=1e-9)


def _random_case(seed: int):
    rng = np.random.default_rng(seed)
    index = np.array([0, 0, 1, 1, 2, 2])
    M = rng.normal(size=(6, 6)) + 1j * rng.normal(size=(6, 6))
    return M, index, structured_mu_upper_bound(M, index)[0]


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_local_rounds_alone_reach_the_bisected_bound(seed):
    # No program at all (max_solves=0): the local rounds from the identity come within rtol
    # of the LMI bisection (one round of 30 iterations stays up to 50 % above it here).
    M, index, complex_bound = _random_case(seed)
    plain = _bisection(M, index, complex_bound, 1e-2)
    local = real_mu_upper_bound(M, index, upper=complex_bound, rtol=1e-2, max_solves=0)
    assert local.solves == 0
    assert local.bound <= plain * (1 + 1e-2)
    assert verified_real_mu_bound(M, local.D, local.G) == pytest.approx(local.bound, rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_a_new_maximum_above_below_is_bisected_in_two_programs(seed):
    # `below` 10 % under the bound: infeasible there, then within rtol at (1 - rtol) of the
    # local bound; seed 0's program returns scalings just above beta, which once made the
    # bisection ask the same beta until max_solves.
    M, index, complex_bound = _random_case(seed)
    rtol = 1e-2
    plain = _bisection(M, index, complex_bound, rtol)
    bound = real_mu_upper_bound(M, index, upper=complex_bound, below=0.9 * plain, rtol=rtol)
    assert bound.solves <= 2
    assert bound.bound - bound.low <= rtol * bound.bound * (1 + 1e-9)
    assert bound.bound == pytest.approx(plain, rel=rtol)


def test_local_scalings_never_return_a_worse_bound_than_their_start():
    rng = np.random.default_rng(5)
    index = np.array([0, 1, 1, 2])
    M = rng.normal(size=(4, 4)) + 1j * rng.normal(size=(4, 4))
    start_D, start_G = np.eye(4, dtype=complex), np.zeros((4, 4), complex)
    D, G = mixed_mu.local_scalings(M, index, start_D, start_G)
    before = verified_real_mu_bound(M, start_D, start_G)
    after = verified_real_mu_bound(M, D, G)
    assert after <= before
    assert after < 0.9 * before  # it does lower it here (sigma_max(M) is far from mu)
    # G stays block-diagonal and Hermitian, D block-diagonal and positive definite.
    for X in (D, G):
        assert np.allclose(X, X.conj().T)
        assert np.all(X[np.ix_([0], [1, 2, 3])] == 0) and np.all(X[np.ix_([1, 2], [3])] == 0)
    assert np.all(np.linalg.eigvalsh(D) > 0)


def test_scaled_top_eigenvalue_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    index = np.array([0, 0, 1])
    M = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    S = np.eye(3) + 0.2 * rng.normal(size=(3, 3))
    G = 0.2 * (rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3)))
    p = mixed_mu.pack_scalings(S.astype(complex), G + G.conj().T, index)
    direction = rng.normal(size=p.size)
    for temperature in (0.0, 0.05):
        _, gradient, _ = mixed_mu.scaled_top_eigenvalue(M, p, index, temperature)
        h = 1e-6
        up = mixed_mu.scaled_top_eigenvalue(M, p + h * direction, index, temperature)
        down = mixed_mu.scaled_top_eigenvalue(M, p - h * direction, index, temperature)
        assert (up[0] - down[0]) / (2 * h) == pytest.approx(gradient @ direction, rel=1e-5)


def test_pack_and_unpack_keep_each_parameter_s_block_for_interleaved_rows():
    # The LFT's rows interleave the parameters (0, 1, 2, 0, 1, 2, ...): the packed vector
    # holds, per parameter, S's block then G's, and unpacking gives them back (G Hermitian),
    # with nothing off the blocks.
    index = np.array([0, 1, 2, 0, 1, 2, 0, 1, 2, 3, 3])
    rng = np.random.default_rng(5)
    n = index.size
    same = index[:, None] == index[None, :]
    S = np.where(same, rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n)), 0)
    P = np.where(same, rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n)), 0)
    packed = mixed_mu.pack_scalings(S + 7.0 * ~same, P, index)  # off-block entries ignored
    assert packed.size == 4 * int(np.sum(same))
    rows = np.flatnonzero(index == 0)
    assert np.array_equal(packed[:9], S[np.ix_(rows, rows)].real.ravel())
    assert np.array_equal(packed[9:18], S[np.ix_(rows, rows)].imag.ravel())
    S_back, G_back = mixed_mu.unpack_scalings(packed, index, with_g=True)
    assert np.array_equal(S_back, S)
    assert np.allclose(G_back, 0.5 * (P + P.conj().T), rtol=0, atol=1e-15)
    S_only, zero = mixed_mu.unpack_scalings(mixed_mu.pack_scalings(S, None, index), index, False)
    assert np.array_equal(S_only, S) and not np.any(zero)
