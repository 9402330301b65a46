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

Any ``(D, G)`` proves its own ``beta``, the largest generalized eigenvalue, which an
eigenvalue check gives in microseconds; so a neighbouring frequency's scalings are tried
first, then refined by a local optimization of that eigenvalue (L-BFGS on a smoothing, not
convergent to the optimum: the problem is quasi-convex but not smooth), and semidefinite
programs decide only what is left. For a fixed ``beta`` the inequality is linear in
``(D, G)``; ``beta`` is found by bisection, each step one semidefinite program (Clarabel, an
interior-point conic solver) in real arithmetic (a real matrix, ``z = 1, -1, infinity``, gets
the real symmetric program, a quarter of the entries): ``minimize t`` subject to
``M^H D M + j(G M - M^H G) - beta^2 D <= t I``,
``D >= I``, ``t >= -1``, ``trace D <= 1e6 n``, ``||g||_2 <= 1e6`` for G's coordinates
(the bounds keep the homogeneous problem bounded; they only shrink the feasible set). The
solver's figures are not reported: every ``(D, G)`` it returns is checked by a Cholesky
factor of ``D`` and the largest generalized eigenvalue of ``(M^H D M + j(G M - M^H G), D)``,
and that **verified** ``beta`` is the bound.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse

__all__ = [
    "RealMuBound",
    "verified_real_mu_bound",
    "real_mu_upper_bound",
    "local_scalings",
    "scaled_top_eigenvalue",
    "pack_scalings",
    "unpack_scalings",
    "parameter_blocks",
]

#: Bounds that keep the homogeneous LMI bounded (trace of D per row, norm of G).
_SCALE_LIMIT = 1e6

#: L-BFGS iterations of the local rounds before any program: a cheap one (enough for most
#: points of a sweep, started from a neighbour's scalings), then longer ones while they gain.
_LOCAL_ROUNDS = (30, 100, 100, 100)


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
    low : float
        Largest ``beta`` the programs found infeasible (0 if none): the bisection's bracket is
        ``[low, bound]``. Not certified (the solver's tolerance decides it); it says whether
        the bound was bisected to its tolerance or stopped early.
    """

    bound: float
    D: np.ndarray
    G: np.ndarray
    solves: int
    low: float = 0.0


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
    # The congruence by diag(D)^-1/2 (real, diagonal: it keeps the structure and the bound)
    # makes D's diagonal 1, so scalings of widely spread rows keep their digits.
    diagonal = np.real(np.diag(D))
    if not np.all(diagonal > 0):
        return math.inf
    root = np.sqrt(diagonal)
    M = M * root[:, None] / root[None, :]
    D = D / np.outer(root, root)
    G = G / np.outer(root, root)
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


def _hermitian_basis(index: np.ndarray, part: str = "both") -> list[np.ndarray]:
    """Real basis of the block-diagonal Hermitian matrices (a full block per parameter):
    its real symmetric elements (`part` ``"real"``), its imaginary ones (``"imaginary"``) or
    both."""
    n = index.size
    basis = []
    for i in np.unique(index):
        rows = np.flatnonzero(index == i)
        for a, k in enumerate(rows):
            for l_ in rows[a:]:
                if part != "imaginary":
                    E = np.zeros((n, n), complex)
                    E[k, l_] = E[l_, k] = 1.0
                    basis.append(E)
                if part != "real" and k != l_:
                    F = np.zeros((n, n), complex)
                    F[k, l_], F[l_, k] = 1j, -1j
                    basis.append(F)
    return basis


def _svec(R: np.ndarray) -> np.ndarray:
    """Clarabel's PSD-triangle vector of a real symmetric matrix: the upper triangle by
    columns, off-diagonal entries times sqrt(2)."""
    rows, cols = np.triu_indices(R.shape[0])
    order = np.lexsort((rows, cols))  # by column, then row
    rows, cols = rows[order], cols[order]
    scale = np.where(rows == cols, 1.0, math.sqrt(2.0))
    return R[rows, cols] * scale


def _svec_real(H: np.ndarray) -> np.ndarray:
    """:func:`_svec` of the real embedding ``[[Re, -Im], [Im, Re]]`` of a Hermitian matrix."""
    X, Y = H.real, H.imag
    return _svec(np.block([[X, -Y], [Y, X]]))


class _Program:
    """The bisection's semidefinite program for one matrix (cones and fixed parts built once).

    For a real matrix (``z = 1``, ``-1``, ``infinity``) the program is real: if ``(D, G)`` is
    feasible so is ``(conj D, -conj G)``, and so their mean, with ``D`` real symmetric and
    ``G`` imaginary; the LMI is then real symmetric, a quarter of the cone's entries.
    """

    def __init__(self, M: np.ndarray, index: np.ndarray) -> None:
        import clarabel  # heavy; only the real bound needs it

        self._clarabel = clarabel
        n = index.size
        self.n = n
        self.real = not np.any(M.imag)
        if self.real:
            self.d_basis = _hermitian_basis(index, "real")
            self.g_basis = _hermitian_basis(index, "imaginary")
            vector, self.cone_scale = (lambda H: _svec(H.real)), 1
        else:
            self.d_basis = self.g_basis = _hermitian_basis(index)
            vector, self.cone_scale = _svec_real, 2
        self._vector = vector
        MH = M.conj().T
        self.quadratic = np.array([vector(MH @ H @ M) for H in self.d_basis]).T
        self.plain = np.array([vector(H) for H in self.d_basis]).T
        self.skew = np.array([vector(1j * (H @ M - MH @ H)) for H in self.g_basis]).T
        self.skew = self.skew.reshape(self.plain.shape[0], len(self.g_basis))
        self.identity = vector(np.eye(n, dtype=complex))
        # D - I >= 0 block by block (small cones): rows of each parameter.
        self.blocks = parameter_blocks(index)
        self.floor = [
            np.array([vector(H[np.ix_(rows, rows)]) for H in self.d_basis]).T
            for rows in self.blocks
        ]
        self.traces = np.array([np.trace(H).real for H in self.d_basis])

    def solve(self, beta: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(D, G)`` of ``min t`` at ``beta`` (whatever the sign of t), None if it failed."""
        p, r = len(self.d_basis), len(self.g_basis)
        size = p + r + 1
        psd = self.identity.size
        # x = [d (p), g (r), t]; s = b - A x.
        nonneg_A = np.zeros((2, size))
        nonneg_A[0, -1] = -1.0  # t + 1 >= 0
        nonneg_A[1, :p] = self.traces  # 1e6 n - trace D >= 0
        nonneg_b = np.array([1.0, _SCALE_LIMIT * self.n])
        soc_A = np.zeros((r + 1, size))
        soc_A[1:, p : p + r] = -np.eye(r)
        soc_b = np.zeros(r + 1)
        soc_b[0] = _SCALE_LIMIT
        # t I - (sum d (M^H H M - beta^2 H) + sum g j(H M - M^H H)) >= 0.
        lmi_A = np.hstack(
            [self.quadratic - beta**2 * self.plain, self.skew, -self.identity[:, None]]
        )
        lmi_b = np.zeros(psd)
        # D - I >= 0, block by block.
        floor_A = [np.hstack([-F, np.zeros((F.shape[0], r + 1))]) for F in self.floor]
        floor_b = [-self._vector(np.eye(rows.size, dtype=complex)) for rows in self.blocks]
        if not r:  # no G (real 1x1 blocks): no norm bound on it
            soc_A, soc_b = np.zeros((0, size)), np.zeros(0)
        A = scipy.sparse.csc_matrix(np.vstack([nonneg_A, soc_A, lmi_A, *floor_A]))
        b = np.concatenate([nonneg_b, soc_b, lmi_b, *floor_b])
        q = np.zeros(size)
        q[-1] = 1.0
        P = scipy.sparse.csc_matrix((size, size))
        clarabel = self._clarabel
        k = self.cone_scale
        cones = [
            clarabel.NonnegativeConeT(2),
            *([clarabel.SecondOrderConeT(r + 1)] if r else []),
            clarabel.PSDTriangleConeT(k * self.n),
            *[clarabel.PSDTriangleConeT(k * rows.size) for rows in self.blocks],
        ]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = 100
        # One thread: the programs are small, and the analysis runs beside the stack's run.
        settings.max_threads = 1
        # A dense supernodal factorization: the PSD blocks make the KKT system dense.
        settings.direct_solve_method = "faer"
        # The bisection needs the sign of t, and the result is verified anyway.
        settings.tol_gap_abs = settings.tol_gap_rel = 1e-5
        settings.tol_feas = 1e-6
        try:
            solution = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        except Exception:  # a solver failure is no bound; the bisection treats it as infeasible
            return None
        x = np.asarray(solution.x)
        if x.size != size or not np.all(np.isfinite(x)):
            return None
        D = sum(c * H for c, H in zip(x[:p], self.d_basis, strict=True))
        G = sum(c * H for c, H in zip(x[p : p + r], self.g_basis, strict=True))
        if not r:
            G = np.zeros((self.n, self.n), complex)
        return np.asarray(D), np.asarray(G)


def real_mu_upper_bound(
    M: np.ndarray,
    index: np.ndarray,
    upper: float,
    below: float | None = None,
    rtol: float = 1e-3,
    max_solves: int = 24,
    starts: Sequence[tuple[np.ndarray, np.ndarray]] = (),
) -> RealMuBound:
    """Verified D-G upper bound of real mu for ``Delta = diag(delta[index])``, real ``delta``.

    First the scalings in `starts` (a neighbouring frequency's) are verified and the best one
    refined by a local optimization of the generalized eigenvalue (:func:`local_scalings`, in
    rounds while a round gains more than `rtol`: each re-centres the smoothing on the bound
    reached); the semidefinite programs then only decide what that leaves open: with `below`,
    first whether the bound can be brought to ``below (1 + rtol)``; otherwise (or when it
    cannot) a bisection whose first step is at ``(1 - rtol)`` times the verified bound, so a
    local optimum that is already within `rtol` costs one program. Every figure returned is
    verified on its ``(D, G)``.

    Parameters
    ----------
    M : numpy.ndarray
        Square complex matrix seen by ``Delta``.
    index : numpy.ndarray of int
        Parameter of each row.
    upper : float
        A valid upper bound (the complex-mu bound: ``G = 0``); returned as it is if nothing
        does better.
    below : float, optional
        Stop as soon as a bound at most ``below (1 + rtol)`` is verified (a sweep needs only
        to know that a frequency does not raise its maximum by more than `rtol`).
    rtol : float
        Relative width of the bisection's final bracket.
    max_solves : int
        Largest number of semidefinite programs.
    starts : sequence of (D, G)
        Scalings to try first (for `M` as given; block-diagonal like ``Delta``).

    Returns
    -------
    RealMuBound
        ``D, G`` are empty when nothing improved on `upper`.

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
    outer = np.outer(1.0 / scale, 1.0 / scale)
    best, best_D, best_G = float(upper), None, None

    def keep(D: np.ndarray, G: np.ndarray) -> float:
        nonlocal best, best_D, best_G
        verified = verified_real_mu_bound(balanced, D, G)
        if verified < best:
            best, best_D, best_G = verified, D, G
        return verified

    def enough(slack: float = 0.0) -> bool:
        # Before any program: at most `below` (a bound within rtol above it, accepted, would
        # let a sweep's maximum creep up point by point); after one at `below`, within rtol.
        return below is not None and best <= below * (1 + slack)

    for D, G in starts:
        keep(D * outer, G * outer)  # S^-1 D S^-1 for the balanced matrix
    if enough():
        return _mapped(M, best_D, best_G, scale, 0, upper)
    identity = np.eye(n, dtype=complex)
    start = (identity, np.zeros((n, n), complex)) if best_D is None else (best_D, best_G)
    # The local optimization in rounds, each smoothing at 1 % of the bound it starts from (a
    # round from far above stalls on its own blur), while a round gains more than rtol.
    for iterations in _LOCAL_ROUNDS:
        reached = best
        keep(*local_scalings(balanced, index, *start, iterations=iterations))
        if enough() or best <= 1e-9 * upper:
            return _mapped(M, best_D, best_G, scale, 0, upper)
        if best_D is None or best > reached * (1 - rtol):
            break
        start = (best_D, best_G)
    program = _Program(balanced, index)
    low, solves, step = 0.0, 0, rtol
    # With `below`, its question first (most points of a sweep are below its maximum: one
    # program); once it is infeasible, whether the bound is within rtol (one more).
    checked_top = below is None or not below > 0
    beta = below if not checked_top else best * (1 - rtol)
    while solves < max_solves and best > 0:
        solves += 1
        found = program.solve(beta)
        verified = math.inf if found is None else keep(*found)
        if verified <= beta * (1 + rtol):
            if enough(rtol):
                break
            # The program's scalings refined locally (cheap) before the next step.
            keep(*local_scalings(balanced, index, best_D, best_G))
            if enough(rtol):
                break
        if best > beta:
            # Nothing proves beta (the solver's answer verifies within its tolerance above
            # it): beta counts as infeasible, else the next step would ask the same again.
            low = max(low, beta)
        if best - low <= rtol * best * (1 + 1e-9) or best <= 1e-9 * upper:
            break
        if below is not None and low < below < best:
            beta = below
        elif low > 0 and not checked_top:
            checked_top, beta = True, best * (1 - rtol)
        elif low > 0:
            beta = 0.5 * (low + best)
        else:
            # Nothing infeasible yet: steps down from the bound, doubling (rtol, 2 rtol, ...).
            step = min(2.0 * step, 0.5)
            beta = best * (1 - step)
    return _mapped(M, best_D, best_G, scale, solves, upper, low)


def _mapped(M, D, G, scale, solves, upper, low=0.0) -> RealMuBound:
    """The bound verified again with its scalings mapped back to the unbalanced matrix (the
    figure a reader checks on the returned ``D, G``)."""
    empty = np.zeros((0, 0))
    if D is not None:
        S = np.diag(scale)
        D, G = S @ D @ S, S @ G @ S
        verified = verified_real_mu_bound(M, D, G)
        if verified < upper:
            return RealMuBound(float(verified), D, G, solves, min(low, float(verified)))
    return RealMuBound(float(upper), empty, empty, solves, min(low, float(upper)))


def parameter_blocks(index: np.ndarray) -> list[np.ndarray]:
    """The rows of each parameter, in parameter order."""
    index = np.asarray(index)
    return [np.flatnonzero(index == i) for i in np.unique(index)]


@functools.lru_cache(maxsize=64)
def _packing(index: bytes, n: int, with_g: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where :func:`pack_scalings`'s entries are, for one structure (cached: the optimizers
    pack and unpack thousands of times per sweep).

    Returns
    -------
    gather : numpy.ndarray
        The packed vector's positions in ``[Re S, Im S, Re G, Im G]`` (each raveled, ``n^2``
        long; the G parts only `with_g`).
    flat : numpy.ndarray
        The raveled positions of the blocks' entries.
    where : numpy.ndarray
        ``(2 or 4, flat.size)``: the packed positions of each of those entries' ``Re S, Im
        S`` (and ``Re G, Im G``).
    """
    width = 4 if with_g else 2
    gather, flat, where, start = [], [], [], 0
    for block in parameter_blocks(np.frombuffer(index, dtype=int)):
        positions = (block[:, None] * n + block[None, :]).ravel()
        gather += [part * n * n + positions for part in range(width)]
        flat.append(positions)
        where.append(start + np.arange(positions.size) + positions.size * np.arange(width)[:, None])
        start += width * positions.size
    return np.concatenate(gather), np.concatenate(flat), np.concatenate(where, axis=1)


def _packing_of(index: np.ndarray, with_g: bool):
    index = np.ascontiguousarray(index, dtype=int)
    return _packing(index.tobytes(), index.size, with_g)


def pack_scalings(S: np.ndarray, G: np.ndarray | None, index: np.ndarray) -> np.ndarray:
    """Real vector of the blocks of ``S`` (``D = S^H S``) and, unless None, of ``G``: per
    parameter, the real then imaginary parts of ``S``'s block (row-major), then ``G``'s."""
    gather = _packing_of(index, G is not None)[0]
    S = np.asarray(S, dtype=complex).ravel()
    parts = [S.real, S.imag]
    if G is not None:
        G = np.asarray(G, dtype=complex).ravel()
        parts += [G.real, G.imag]
    return np.concatenate(parts)[gather]


def unpack_scalings(p: np.ndarray, index: np.ndarray, with_g: bool):
    """``(S, G)`` of :func:`pack_scalings`'s vector; ``G = (P + P^H) / 2`` of its part ``P``
    (zero without it)."""
    n = np.asarray(index).size
    _, flat, where = _packing_of(index, with_g)
    S = np.zeros(n * n, complex)
    S[flat] = p[where[0]] + 1j * p[where[1]]
    S = S.reshape(n, n)
    if not with_g:
        return S, np.zeros((n, n), complex)
    P = np.zeros(n * n, complex)
    P[flat] = p[where[2]] + 1j * p[where[3]]
    P = P.reshape(n, n)
    # P is zero off the blocks, so the whole matrix's Hermitian part is the blocks' one.
    return S, 0.5 * (P + P.conj().T)


def scaled_top_eigenvalue(
    M: np.ndarray, p: np.ndarray, index: np.ndarray, temperature: float
) -> tuple[float, np.ndarray, float]:
    """Smoothed ``lambda_max(S^-H (M^H D M + j(G M - M^H G)) S^-1)``, its gradient in `p`,
    and the exact ``lambda_max`` (``beta^2``); ``(S, G)`` from :func:`unpack_scalings`.

    The smoothing is ``top + temperature log sum exp((lambda_k - top) / temperature)``
    (``temperature = 0``: the top eigenvalue itself). With an eigenpair ``(lambda, v)`` and
    ``w = S^-1 v``, ``a = M w``: ``d lambda = 2 Re tr(C dS)`` with ``C = (S a) a^T^* - lambda
    (S w) w^T^*`` conjugated as written in the code, and ``Re tr(H dP)`` with ``H = j(a w^H -
    w a^H)``.
    """
    n = M.shape[0]
    S, G = unpack_scalings(p, index, True)
    MH = M.conj().T
    X = MH @ (S.conj().T @ S) @ M
    X = X + 1j * (G @ M - MH @ G)
    failed = 1e30, np.zeros_like(p), math.inf  # a singular scaling is no bound
    try:
        S_inv = np.linalg.inv(S)
        Y = S_inv.conj().T @ X @ S_inv
        eigenvalues, vectors = np.linalg.eigh(0.5 * (Y + Y.conj().T))
    except np.linalg.LinAlgError:
        return failed
    if not np.all(np.isfinite(eigenvalues)):
        return failed
    top = float(eigenvalues[-1])
    if temperature > 0:
        weights = np.exp((eigenvalues - top) / temperature)
        total = weights.sum()
        value, weights = top + temperature * math.log(total), weights / total
    else:
        value, weights = top, np.eye(n)[-1]
    active = np.flatnonzero(weights > 1e-9)
    c, lam = weights[active], eigenvalues[active]
    W = S_inv @ vectors[:, active]
    A = M @ W
    grad_S = 2.0 * np.conj((np.conj(S @ A) * c) @ A.T - (np.conj(S @ W) * (c * lam)) @ W.T)
    Z = (A * c) @ W.conj().T
    grad_G = np.conj((1j * (Z - Z.conj().T)).T)
    return value, pack_scalings(grad_S, grad_G, index), top


def local_scalings(
    M: np.ndarray,
    index: np.ndarray,
    D: np.ndarray,
    G: np.ndarray,
    iterations: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """``(D, G)`` lowering ``beta^2 = lambda_max(M^H D M + j(G M - M^H G), D)`` from a start.

    L-BFGS-B on a log-sum-exp smoothing of the eigenvalues (1 % of the start's top one), at
    most ``2 iterations`` evaluations; the best exact value met (the start included) is
    returned. The problem is quasi-convex in ``(D, G)`` but not smooth, so this finds a good
    bound cheaply, not the optimum: the caller verifies it and the LMI decides the rest.

    Returns
    -------
    D, G : numpy.ndarray
    """
    n = index.size
    D = 0.5 * (D + D.conj().T)
    try:
        factor = scipy.linalg.cholesky(D, lower=False)  # D = S^H S
    except (np.linalg.LinAlgError, ValueError):
        factor = np.eye(n, dtype=complex)
    p0 = pack_scalings(factor, 0.5 * (G + G.conj().T), index)
    start = scaled_top_eigenvalue(M, p0, index, 0.0)[2]
    if not math.isfinite(start):
        return D, G
    temperature = 0.01 * max(abs(start), 1e-12)
    result = scipy.optimize.minimize(
        lambda q: scaled_top_eigenvalue(M, q, index, temperature)[:2],
        p0,
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": iterations, "maxfun": 2 * iterations},
    )
    if not scaled_top_eigenvalue(M, result.x, index, 0.0)[2] < start:
        return D, G
    S, G_new = unpack_scalings(result.x, index, True)
    return S.conj().T @ S, G_new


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
