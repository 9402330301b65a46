"""The real-mu upper bound (D-G scalings, LMI): matrices with known real mu, a brute-force
real mu it must not undercut, never above the complex bound, and every bound verified."""

import numpy as np
import pytest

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
    assert 2.0 * (1 - 1e-3) <= stopped.bound <= 2.2 and stopped.solves == 1
