"""Upper bound of the real structured singular value by D-G scalings, solved as an LMI.

For ``Delta = diag(delta[index])`` with real scalars ``delta_i`` (each repeated over its rows),
``mu(M)`` is ``1 / min{max |delta_i| : det(I - M Delta) = 0}``. Fan, Tits and Doyle (1991;
Young, Newlin and Doyle 1995 for repeated scalars): if there are Hermitian ``D > 0`` and
``G``, both block-diagonal with a full block over each parameter's rows, such that::

    M^H D M + j (G M - M^H G) - beta^2 D <= 0,

then ``mu(M) <= beta``. (If ``det(I - Delta M) = 0`` with ``|delta_i| <= 1/beta``, there
is ``x != 0`` with ``x = Delta y``, ``y = M x``; then ``x^H (M^H D M) x = y^H D y >= beta^2
x^H D x`` because ``Delta`` commutes with ``D`` and ``|delta_i| <= 1/beta``, and
``x^H j(G M - M^H G) x = -2 Im(y^H Delta G y) = 0`` because ``Delta G`` is Hermitian; so
the left side is ``>= 0`` at ``x``: a strict inequality at every ``beta' > beta`` rules the
singular point out.) ``G = 0`` is the complex-mu bound
with the same D-scalings, so this bound is never above it.

For a fixed ``beta`` the inequality is linear in ``(D, G)``; ``beta`` is found by bisection,
each step one semidefinite program (Clarabel, an interior-point conic solver) in real
arithmetic: ``minimize t`` subject to ``M^H D M + j(G M - M^H G) - beta^2 D <= t I``,
``D >= I``, ``t >= -1``, ``trace D <= 1e6 n``, ``||g||_2 <= 1e6`` for G's coordinates
(the bounds keep the homogeneous problem bounded; they only shrink the feasible set). The
solver's figures are not reported: every ``(D, G)`` it returns is checked by a Cholesky
factor of ``D`` and the largest generalized eigenvalue of ``(M^H D M + j(G M - M^H G), D)``,
and that **verified** ``beta`` is the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

__all__ = ["RealMuBound", "verified_real_mu_bound", "real_mu_upper_bound"]

#: Bounds that keep the homogeneous LMI bounded (trace of D per row, norm of G).
_SCALE_LIMIT = 1e6


@dataclass(frozen=True)
class RealMuBound:
    """A verified real-mu upper bound and the scalings that prove it.

    Attributes
    ----------
    bound : float
        ``beta`` verified on ``(D, G)``.
    D, G : numpy.ndarray
        The scalings (for the matrix as given, not the internally balanced one).
    solves : int
        Semidefinite programs solved.
    """

    bound: float
    D: np.ndarray
    G: np.ndarray
    solves: int


def verified_real_mu_bound(M: np.ndarray, D: np.ndarray, G: np.ndarray) -> float:
    """Smallest ``beta`` with ``M^H D M + j(G M - M^H G) <= beta^2 D``, ``inf`` unless ``D > 0``.

    The structure is the caller's: ``D`` and ``G`` must commute with ``Delta`` (block-diagonal
    over each parameter's rows) for ``beta`` to bound mu.

    Examples
    --------
    >>> M = np.array([[2.0 + 0j]])
    >>> verified_real_mu_bound(M, np.eye(1), np.zeros((1, 1)))
    2.0
    """
    D = 0.5 * (D + D.conj().T)
    try:
        factor = scipy.linalg.cholesky(D, lower=True)
    except (np.linalg.LinAlgError, ValueError):
        return math.inf
    MH = M.conj().T
    X = MH @ D @ M + 1j * (G @ M - MH @ G)
    X = 0.5 * (X + X.conj().T)
    inner = scipy.linalg.solve_triangular(factor, X, lower=True)
    inner = scipy.linalg.solve_triangular(factor, inner.conj().T, lower=True)
    top = float(np.linalg.eigvalsh(0.5 * (inner + inner.conj().T))[-1])
    if not math.isfinite(top):
        return math.inf
    return math.sqrt(max(top, 0.0))


def _hermitian_basis(index: np.ndarray) -> list[np.ndarray]:
    """Real basis of the block-diagonal Hermitian matrices (a full block per parameter)."""
    n = index.size
    basis = []
    for i in np.unique(index):
        rows = np.flatnonzero(index == i)
        for a, k in enumerate(rows):
            for l_ in rows[a:]:
                E = np.zeros((n, n), complex)
                if k == l_:
                    E[k, k] = 1.0
                    basis.append(E)
                    continue
                E[k, l_] = E[l_, k] = 1.0
                basis.append(E)
                F = np.zeros((n, n), complex)
                F[k, l_], F[l_, k] = 1j, -1j
                basis.append(F)
    return basis


def _svec_real(H: np.ndarray) -> np.ndarray:
    """Clarabel's PSD-triangle vector of the real embedding ``[[Re, -Im], [Im, Re]]`` of a
    Hermitian matrix: the upper triangle by columns, off-diagonal entries times sqrt(2)."""
    X, Y = H.real, H.imag
    R = np.block([[X, -Y], [Y, X]])
    rows, cols = np.triu_indices(R.shape[0])
    order = np.lexsort((rows, cols))  # by column, then row
    rows, cols = rows[order], cols[order]
    scale = np.where(rows == cols, 1.0, math.sqrt(2.0))
    return R[rows, cols] * scale


class _Program:
    """The bisection's semidefinite program for one matrix (cones and fixed parts built once)."""

    def __init__(self, M: np.ndarray, index: np.ndarray) -> None:
        import clarabel  # heavy; only the real bound needs it

        self._clarabel = clarabel
        n = index.size
        self.n = n
        self.basis = _hermitian_basis(index)
        MH = M.conj().T
        self.quadratic = np.array([_svec_real(MH @ H @ M) for H in self.basis]).T
        self.plain = np.array([_svec_real(H) for H in self.basis]).T
        self.skew = np.array([_svec_real(1j * (H @ M - MH @ H)) for H in self.basis]).T
        self.identity = _svec_real(np.eye(n, dtype=complex))
        # D - I >= 0 block by block (small cones): rows of each parameter.
        self.blocks = [np.flatnonzero(index == i) for i in np.unique(index)]
        self.floor = [
            np.array([_svec_real(H[np.ix_(rows, rows)]) for H in self.basis]).T
            for rows in self.blocks
        ]
        self.traces = np.array([np.trace(H).real for H in self.basis])

    def solve(self, beta: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(D, G)`` of ``min t`` at ``beta`` (whatever the sign of t), None if it failed."""
        p = len(self.basis)
        psd = self.identity.size
        # x = [d (p), g (p), t]; s = b - A x.
        nonneg_A = np.zeros((2, 2 * p + 1))
        nonneg_A[0, -1] = -1.0  # t + 1 >= 0
        nonneg_A[1, :p] = self.traces  # 1e6 n - trace D >= 0
        nonneg_b = np.array([1.0, _SCALE_LIMIT * self.n])
        soc_A = np.zeros((p + 1, 2 * p + 1))
        soc_A[1:, p : 2 * p] = -np.eye(p)
        soc_b = np.zeros(p + 1)
        soc_b[0] = _SCALE_LIMIT
        # t I - (sum d (M^H H M - beta^2 H) + sum g j(H M - M^H H)) >= 0.
        lmi_A = np.hstack(
            [self.quadratic - beta**2 * self.plain, self.skew, -self.identity[:, None]]
        )
        lmi_b = np.zeros(psd)
        # D - I >= 0, block by block.
        floor_A = [np.hstack([-F, np.zeros((F.shape[0], p + 1))]) for F in self.floor]
        floor_b = [-_svec_real(np.eye(rows.size, dtype=complex)) for rows in self.blocks]
        A = scipy.sparse.csc_matrix(np.vstack([nonneg_A, soc_A, lmi_A, *floor_A]))
        b = np.concatenate([nonneg_b, soc_b, lmi_b, *floor_b])
        q = np.zeros(2 * p + 1)
        q[-1] = 1.0
        P = scipy.sparse.csc_matrix((2 * p + 1, 2 * p + 1))
        clarabel = self._clarabel
        cones = [
            clarabel.NonnegativeConeT(2),
            clarabel.SecondOrderConeT(p + 1),
            clarabel.PSDTriangleConeT(2 * self.n),
            *[clarabel.PSDTriangleConeT(2 * rows.size) for rows in self.blocks],
        ]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = 100
        # A dense supernodal factorization: the PSD blocks make the KKT system dense.
        settings.direct_solve_method = "faer"
        # The bisection needs the sign of t, and the result is verified anyway.
        settings.tol_gap_abs = settings.tol_gap_rel = 1e-6
        settings.tol_feas = 1e-7
        try:
            solution = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        except Exception:  # a solver failure is no bound; the bisection treats it as infeasible
            return None
        x = np.asarray(solution.x)
        if x.size != 2 * p + 1 or not np.all(np.isfinite(x)):
            return None
        D = sum(c * H for c, H in zip(x[:p], self.basis, strict=True))
        G = sum(c * H for c, H in zip(x[p : 2 * p], self.basis, strict=True))
        return np.asarray(D), np.asarray(G)


def real_mu_upper_bound(
    M: np.ndarray,
    index: np.ndarray,
    upper: float,
    below: float | None = None,
    rtol: float = 1e-3,
    max_solves: int = 24,
) -> RealMuBound:
    """Verified D-G upper bound of real mu for ``Delta = diag(delta[index])``, real ``delta``.

    Parameters
    ----------
    M : numpy.ndarray
        Square complex matrix seen by ``Delta``.
    index : numpy.ndarray of int
        Parameter of each row.
    upper : float
        A valid upper bound to start the bisection from (the complex-mu bound: ``G = 0``);
        returned as it is if no solve does better.
    below : float, optional
        Stop as soon as a bound at most `below` is verified (a sweep needs only to know that
        a frequency does not raise its maximum).
    rtol : float
        Relative width of the bisection's final bracket.
    max_solves : int
        Largest number of semidefinite programs.

    Returns
    -------
    RealMuBound
        ``D, G`` are empty when no solve improved on `upper`.

    Examples
    --------
    >>> # 1 - j delta has no real root: real mu is 0 (the complex one is 1).
    >>> real_mu_upper_bound(np.array([[1j]]), np.array([0]), upper=1.0).bound < 1e-3
    True
    >>> round(real_mu_upper_bound(np.array([[2.0 + 0j]]), np.array([0]), upper=2.0).bound, 3)
    2.0
    """
    M = np.asarray(M, dtype=complex)
    index = np.asarray(index)
    n = index.size
    empty = np.zeros((0, 0))
    if n == 0:
        return RealMuBound(0.0, empty, empty, 0)
    if below is not None and upper <= below:
        return RealMuBound(float(upper), empty, empty, 0)
    # Balance by the diagonal scaling of |M| (a similarity that keeps the structure) so the
    # program is well scaled; the scalings are mapped back at the end.
    scale = _balancing(M)
    balanced = M * scale[:, None] / scale[None, :]
    program = _Program(balanced, index)
    best, best_D, best_G = float(upper), None, None
    low, solves = 0.0, 0
    beta = below if below is not None and below < best else 0.5 * best
    while solves < max_solves and best > 0:
        solves += 1
        found = program.solve(beta)
        verified = math.inf if found is None else verified_real_mu_bound(balanced, *found)
        if verified < best:
            best, (best_D, best_G) = verified, found
        if verified <= beta * (1 + 1e-9):
            if below is not None and best <= below:
                break
        else:
            low = beta
        if best - low <= rtol * best or best <= 1e-9 * upper:
            break
        beta = 0.5 * (low + best)
    if best_D is None:
        return RealMuBound(float(upper), empty, empty, solves)
    S = np.diag(scale)
    return RealMuBound(float(best), S @ best_D @ S, S @ best_G @ S, solves)


def _balancing(M: np.ndarray) -> np.ndarray:
    """Diagonal ``s`` making the rows and columns of ``|diag(s) M diag(s)^-1|`` comparable."""
    absolute = np.abs(M)
    d = np.zeros(M.shape[0])
    for _ in range(30):
        scaled = absolute * np.exp(d)[:, None] / np.exp(d)[None, :]
        rows = np.linalg.norm(scaled, axis=1) + 1e-300
        cols = np.linalg.norm(scaled, axis=0) + 1e-300
        d = np.clip(d + 0.25 * np.log(cols / rows), -30.0, 30.0)
    return np.exp(d - np.median(d))
