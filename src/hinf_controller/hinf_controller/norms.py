"""H-infinity norms that can be trusted for lightly damped, stiff closed loops.

The inverter weights used in this project contain resonant factors such as
``(s^2 + 2 w s + w^2) / (s^2 + 0.002 w s + w^2)`` with ``w = 377 rad/s``, and
the controllers synthesized with SLICOT have poles up to about 1e12 rad/s.
The closed-loop gain peaks of such systems live in bands a few 1e-3 relative
wide, next to near pole-zero cancellations, and any single algorithm may
silently return a wrong value: on one of this project's closed loops
``control.norm(CL, 'inf')`` returned 7.32 where the true norm is 3.40, and on
a test closed loop built like the project's (16 states, controller poles up to
3e11 rad/s, norm 0.947 confirmed by exact rational arithmetic) AB13DD returned
18.0 with equilibration and 53.5 without.  This module therefore computes the
norm twice, with independent methods, and insists that they agree:

* `hinf_norm_ab13dd` calls SLICOT's AB13DD (the Bruinsma-Steinbuch
  Hamiltonian-based algorithm) directly.
* `hinf_norm_sweep` evaluates the frequency response on a dense grid adapted
  to the system's poles (with extra points around every resonance), by LU
  factorizations in the original coordinates, and refines the best
  candidates by a bounded Brent search.
* `verified_hinf_norm` runs both and raises `NormMismatchError` when they
  disagree.

Both continuous-time and discrete-time systems are supported.  Frequencies are
in rad/s; for discrete-time systems they range over ``[0, pi / dt]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import slycot

__all__ = [
    "NormCheck",
    "NormMismatchError",
    "frequency_response_lu",
    "frequency_response_modal",
    "hinf_norm_ab13dd",
    "hinf_norm_sweep",
    "verified_hinf_norm",
]


class NormMismatchError(RuntimeError):
    """The two H-infinity norm computations disagree beyond the tolerance.

    Attributes
    ----------
    check : NormCheck or None
        Both results, for callers that want to inspect them.
    """

    def __init__(self, message: str, check: NormCheck | None = None):
        super().__init__(message)
        self.check = check


@dataclass(frozen=True)
class NormCheck:
    """H-infinity norm computed by two independent methods.

    Attributes
    ----------
    ab13dd : float
        Norm returned by SLICOT AB13DD (`hinf_norm_ab13dd`).
    ab13dd_frequency : float
        Frequency of the peak found by AB13DD, in rad/s (``inf`` if the peak
        is reached as the frequency tends to infinity, ``nan`` if the system
        is unstable).
    sweep : float
        Norm found by the frequency sweep (`hinf_norm_sweep`).
    sweep_frequency : float
        Frequency of the peak found by the sweep, in rad/s.
    relative_difference : float
        ``|ab13dd - sweep| / max(ab13dd, sweep)``; 0 when both are zero or
        both are infinite.
    """

    ab13dd: float
    ab13dd_frequency: float
    sweep: float
    sweep_frequency: float
    relative_difference: float

    @property
    def value(self) -> float:
        """The larger of the two norms (the conservative one)."""
        return max(self.ab13dd, self.sweep)


def _as_statespace(sys) -> control.StateSpace:
    if isinstance(sys, control.StateSpace):
        return sys
    if isinstance(sys, control.TransferFunction):
        return control.ss(sys)
    raise TypeError(f"expected a StateSpace or TransferFunction, got {type(sys).__name__}")


def _sample_time(sys: control.StateSpace) -> float | None:
    """Sample time in seconds, or None for a continuous-time system."""
    if sys.isctime():
        return None
    # dt=True means "discrete, unspecified period": frequencies are then in rad/sample.
    return 1.0 if sys.dt is True else float(sys.dt)


def _is_stable(poles: np.ndarray, sample_time: float | None) -> bool:
    if poles.size == 0:
        return True
    if sample_time is None:
        return bool(np.all(poles.real < 0.0))
    return bool(np.all(np.abs(poles) < 1.0))


def _static_gain_norm(D: np.ndarray) -> float:
    if D.size == 0:
        return 0.0
    return float(scipy.linalg.svdvals(D)[0])


def hinf_norm_ab13dd(sys, tol: float = 1e-10, equilibrate: bool = True) -> tuple[float, float]:
    """H-infinity norm of a stable LTI system by SLICOT AB13DD.

    Parameters
    ----------
    sys : StateSpace or TransferFunction
        Continuous-time or discrete-time system.
    tol : float, optional
        Relative accuracy requested from AB13DD (``0 <= tol < 1``).
    equilibrate : bool, optional
        If True (default, as in `control.linfnorm`), let AB13DD scale the
        realization first (``EQUIL='S'``).  On 48 stiff inverter closed loops
        AB13DD missed the norm by more than 1 % in 2 cases with scaling and in
        12 without; neither setting is reliable on its own, which is why
        `verified_hinf_norm` cross-checks the result.

    Returns
    -------
    norm : float
        H-infinity norm (largest singular value of the frequency response
        over all frequencies); ``inf`` if the system is not strictly stable.
    peak_frequency : float
        Frequency of the peak in rad/s (for discrete-time systems in
        ``[0, pi / dt]``); ``inf`` if the supremum is approached as the
        frequency tends to infinity, ``nan`` if the system is unstable.

    Raises
    ------
    TypeError
        If `sys` is not a `StateSpace` or `TransferFunction`.
    slycot.exceptions.SlycotArithmeticError
        If AB13DD fails to converge.

    Examples
    --------
    >>> import control as ct
    >>> G = ct.tf([1], [1, 0.2, 1])
    >>> norm, peak_frequency = hinf_norm_ab13dd(G)
    >>> round(norm, 4), round(peak_frequency, 4)
    (5.0252, 0.9899)
    """
    sys = _as_statespace(sys)
    sample_time = _sample_time(sys)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if not _is_stable(np.linalg.eigvals(A), sample_time):
        return math.inf, math.nan
    if m == 0 or p == 0:
        return 0.0, 0.0
    if n == 0:
        # AB13DD rejects empty systems; a static gain has the same gain at all frequencies.
        return _static_gain_norm(D), 0.0
    jobd = "Z" if not np.any(D) else "D"
    # Copies in Fortran order: the wrapper may overwrite its arguments.
    matrices = [np.array(M, dtype=float, order="F") for M in (A, np.eye(n), B, C, D)]
    gpeak, fpeak = slycot.ab13dd(
        "C" if sample_time is None else "D",
        "I",
        "S" if equilibrate else "N",
        jobd,
        n,
        m,
        p,
        *matrices,
        tol=tol,
    )
    if sample_time is not None:
        fpeak = fpeak / sample_time  # AB13DD returns rad/sample
    return float(gpeak), float(fpeak)


class _FrequencyResponse:
    """``C (lambda I - A)^-1 B + D`` and its largest singular value on many frequencies.

    Each frequency costs one LU factorization of ``lambda I - A`` in the
    original coordinates, batched over frequencies.  Reductions by orthogonal
    similarity (a complex Schur form, or the Hessenberg form of SLICOT TB05AD
    behind ``control.frequency_response``) would be cheaper, but they mix the
    1e10 rad/s and the 377 rad/s scales of a stiff closed loop: on one test
    closed loop they returned 96 and 26 for a gain at 377 rad/s whose exact
    value (rational arithmetic on the stored matrices) is 0.155, which LU
    reproduces to 1e-10.
    """

    # Frequencies per batched solve: small enough for the batch to stay in cache.
    _BATCH = 128

    def __init__(self, sys: control.StateSpace, sample_time: float | None):
        self._sample_time = sample_time
        self._minus_A = -np.asarray(sys.A, dtype=complex)
        self._B = np.asarray(sys.B, dtype=complex)
        self._C = np.asarray(sys.C, dtype=complex)
        self._D = np.asarray(sys.D, dtype=float)

    def _laplace_variable(self, omega: np.ndarray) -> np.ndarray:
        if self._sample_time is None:
            return 1j * omega
        return np.exp(1j * omega * self._sample_time)

    def _response(self, omega: np.ndarray) -> np.ndarray:
        """Frequency response as an array of shape (len(omega), p, m)."""
        n = self._minus_A.shape[0]
        pencil = np.empty((omega.size, n, n), dtype=complex)
        pencil[:] = self._minus_A
        diagonal = np.arange(n)
        pencil[:, diagonal, diagonal] += self._laplace_variable(omega)[:, None]
        X = np.linalg.solve(pencil, np.broadcast_to(self._B, (omega.size, *self._B.shape)))
        return self._C @ X + self._D

    def response(self, omega) -> np.ndarray:
        """Frequency response at each frequency in `omega`, shape (len(omega), p, m)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        G = np.empty((omega.size, *self._D.shape), dtype=complex)
        for start in range(0, omega.size, self._BATCH):
            G[start : start + self._BATCH] = self._response(omega[start : start + self._BATCH])
        return G

    def sigma_max(self, omega) -> np.ndarray:
        """Largest singular value of the response at each frequency in `omega`."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        p, m = self._D.shape
        gains = np.empty(omega.size)
        for start in range(0, omega.size, self._BATCH):
            G = self._response(omega[start : start + self._BATCH])
            if p == 1 or m == 1:
                # Rank one: the singular value is the Euclidean norm.
                gains[start : start + self._BATCH] = np.sqrt(np.sum(np.abs(G) ** 2, axis=(1, 2)))
            else:
                gains[start : start + self._BATCH] = np.linalg.svd(G, compute_uv=False)[:, 0]
        return gains


class _ModalResponse:
    """The frequency response from an eigen-decomposition of ``A``, O(n) per frequency.

    With ``A = V diag(lambda) V^-1`` computed once, ``G(s) = sum_i c_i b_i^T / (s - lambda_i) + D``
    (``c_i = C v_i``, ``b_i^T`` the rows of ``V^-1 B``): one matrix product for all frequencies
    instead of an LU per frequency. That is only as accurate as the eigen-decomposition, so each
    frequency carries a first-order error estimate, ``eps (||A|| sum_i kappa_i |c_i||b_i| /
    |s - lambda_i|^2 + cond(V) sum_i |c_i||b_i| / |s - lambda_i|)`` (``kappa_i`` the eigenvalue
    condition numbers: the eigenvalue error, and the rounding of the transformation), and the
    frequencies whose estimate exceeds ``tolerance`` times a lower bound of the peak gain are
    evaluated again by LU (:class:`_FrequencyResponse`). Measured on the project's closed loops
    the estimate is 1e2-1e4 times the difference to LU; on the stiff test loop of the LU class
    (controller pole 2e10 rad/s), where the modal gain is 7 % off, it sends those frequencies to
    LU.
    """

    # Estimated error accepted, relative to the peak gain: the norms are compared at 1e-2.
    tolerance = 1e-4

    def __init__(self, sys: control.StateSpace, sample_time: float | None):
        self._lu = _FrequencyResponse(sys, sample_time)
        self._sample_time = sample_time
        A = np.asarray(sys.A, dtype=float)
        self._D = np.asarray(sys.D, dtype=float)
        self._gain_at_infinity = _static_gain_norm(self._D)
        p, m = self._D.shape
        self.n_lu = 0  # frequencies evaluated by LU, for tests and diagnostics
        try:
            self._poles, V = np.linalg.eig(A)
            # A defective A (a Jordan block: the robust design's weighted loops have one at
            # z = 0, where its controller has two poles) has no eigenvector basis: V is
            # singular to working precision and its inverse overflows.
            if not np.linalg.cond(V) < 1.0 / np.finfo(float).eps:
                raise np.linalg.LinAlgError("eigenvector basis singular to working precision")
            W = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            self._poles = None  # defective: LU everywhere
            return
        CV = np.asarray(sys.C, dtype=float) @ V
        WB = W @ np.asarray(sys.B, dtype=float)
        n = self._poles.size
        # Residues c_i b_i^T as rows: G(s) - D = (1 / (s - lambda)) @ residues.
        self._residues = (CV.T[:, :, None] * WB[:, None, :]).reshape(n, p * m)
        magnitude = np.linalg.norm(CV, axis=0) * np.linalg.norm(WB, axis=1)
        kappa = np.linalg.norm(V, axis=0) * np.linalg.norm(W, axis=1)
        eps = np.finfo(float).eps
        self._pole_error_weights = eps * np.linalg.norm(A, 1) * kappa * magnitude
        self._rounding_weights = eps * np.linalg.norm(V, 1) * np.linalg.norm(W, 1) * magnitude
        if not (np.all(np.isfinite(self._residues)) and np.all(np.isfinite(kappa))):
            self._poles = None

    def _laplace_variable(self, omega: np.ndarray) -> np.ndarray:
        if self._sample_time is None:
            return 1j * omega
        return np.exp(1j * omega * self._sample_time)

    def _modal(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modal response, shape (len(omega), p, m), and its error estimate per frequency."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = 1.0 / (self._laplace_variable(omega)[:, None] - self._poles[None, :])
        G = (inverse @ self._residues).reshape(omega.size, *self._D.shape) + self._D
        size = np.abs(inverse)
        estimate = (size * size) @ self._pole_error_weights + size @ self._rounding_weights
        estimate[~np.isfinite(estimate)] = np.inf
        return G, estimate

    def _evaluate(self, omega) -> tuple[np.ndarray, np.ndarray]:
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        if self._poles is None:
            self.n_lu += omega.size
            G = self._lu.response(omega)
            return G, _sigma_max(G)
        G, estimate = self._modal(omega)
        gains = _sigma_max(G)
        # A lower bound of the peak (where the estimate bounds the error), D's gain at least.
        peak = max(float(np.max(gains - estimate)), self._gain_at_infinity)
        inaccurate = ~(estimate <= self.tolerance * peak)
        if np.any(inaccurate):
            self.n_lu += int(np.count_nonzero(inaccurate))
            G[inaccurate] = self._lu.response(omega[inaccurate])
            gains[inaccurate] = _sigma_max(G[inaccurate])
        return G, gains

    def response(self, omega) -> np.ndarray:
        """Frequency response at each frequency in `omega`, shape (len(omega), p, m)."""
        return self._evaluate(omega)[0]

    def sigma_max(self, omega) -> np.ndarray:
        """Largest singular value of the response at each frequency in `omega`."""
        return self._evaluate(omega)[1]


def _sigma_max(G: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix of a (k, p, m) stack."""
    p, m = G.shape[1:]
    if p == 1 or m == 1:
        # Rank one: the singular value is the Euclidean norm.
        return np.sqrt(np.sum(G.real**2 + G.imag**2, axis=(1, 2)))
    # The largest eigenvalue of the smaller Gram matrix: cheaper than an SVD per frequency.
    gram = G @ np.conj(np.swapaxes(G, 1, 2)) if p <= m else np.conj(np.swapaxes(G, 1, 2)) @ G
    if gram.shape[1] == 2:
        # 2 x 2 Hermitian (two regulated outputs): the eigenvalue in closed form.
        a, c, b = gram[:, 0, 0].real, gram[:, 1, 1].real, gram[:, 0, 1]
        half_gap = 0.5 * (a - c)
        largest = 0.5 * (a + c) + np.sqrt(half_gap * half_gap + b.real**2 + b.imag**2)
    else:
        largest = np.linalg.eigvalsh(gram)[:, -1]
    return np.sqrt(np.maximum(largest, 0.0))


def frequency_response_modal(sys, omega) -> np.ndarray:
    """Frequency response from an eigen-decomposition, by LU where that is not accurate.

    What :func:`hinf_norm_sweep` evaluates: ``O(n)`` work per frequency after one
    eigen-decomposition, and :func:`frequency_response_lu` at the frequencies whose first-order
    error estimate exceeds 1e-4 of the peak gain (see :class:`_ModalResponse`).

    Parameters
    ----------
    sys : StateSpace or TransferFunction
        Continuous-time or discrete-time system.
    omega : array_like
        Frequencies in rad/s.

    Returns
    -------
    ndarray
        Complex array of shape ``(len(omega), noutputs, ninputs)``.

    Examples
    --------
    >>> import control as ct
    >>> G = ct.tf([1], [1, 1])
    >>> frequency_response_modal(G, [0.0, 1.0])[:, 0, 0].round(12)
    array([1. +0.j , 0.5-0.5j])
    """
    sys = _as_statespace(sys)
    if sys.nstates == 0:
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        return np.broadcast_to(np.asarray(sys.D, dtype=complex), (omega.size, *sys.D.shape)).copy()
    return _ModalResponse(sys, _sample_time(sys)).response(omega)


def frequency_response_lu(sys, omega) -> np.ndarray:
    """Frequency response evaluated by LU factorizations in the original coordinates.

    ``control.frequency_response`` goes through a Hessenberg form (SLICOT
    TB05AD), which is inaccurate for stiff systems whose realizations mix
    1e10 rad/s and 377 rad/s dynamics; this function factors
    ``lambda I - A`` directly, which is slower (about 15 ms per 1000
    frequencies for 30 states) but accurate on such systems.

    Parameters
    ----------
    sys : StateSpace or TransferFunction
        Continuous-time or discrete-time system.
    omega : array_like
        Frequencies in rad/s (for a discrete-time system the response is
        evaluated at ``z = exp(j omega dt)``).

    Returns
    -------
    ndarray
        Complex array of shape ``(len(omega), noutputs, ninputs)``.

    Raises
    ------
    TypeError
        If `sys` is not a `StateSpace` or `TransferFunction`.

    Examples
    --------
    >>> import control as ct
    >>> G = ct.tf([1], [1, 1])
    >>> frequency_response_lu(G, [0.0, 1.0])[:, 0, 0]
    array([1. +0.j , 0.5-0.5j])
    """
    sys = _as_statespace(sys)
    return _FrequencyResponse(sys, _sample_time(sys)).response(omega)


def _local_grid(center: float, half_width: float, n_points: int) -> np.ndarray:
    # sinh spacing: densest at the centre, where a resonance peak is sharpest.
    t = np.linspace(-1.0, 1.0, n_points)
    return center + half_width * np.sinh(4.0 * t) / np.sinh(4.0)


def _frequency_grid(
    poles: np.ndarray,
    sample_time: float | None,
    n_points: int,
    points_per_resonance: int,
    resonance_width: float,
    low_frequency: float,
) -> np.ndarray:
    if sample_time is None:
        modes = poles
        nyquist = None
    else:
        # Equivalent continuous-time modes; poles at z = 0 carry no frequency information.
        z = poles[np.abs(poles) > 1e-300]
        modes = np.log(z.astype(complex)) / sample_time
        nyquist = math.pi / sample_time
    magnitudes = np.abs(modes)
    magnitudes = magnitudes[magnitudes > 0]
    w_low = low_frequency
    w_high = 10.0
    if magnitudes.size:
        w_low = min(w_low, 0.01 * magnitudes.min())
        w_high = max(w_high, 100.0 * magnitudes.max())
    if nyquist is not None:
        w_high = nyquist
        w_low = min(w_low, 1e-3 * nyquist)
    pieces = [np.array([0.0]), np.geomspace(w_low, w_high, n_points)]
    if nyquist is not None:
        # Discrete-time features near Nyquist are spread evenly in linear frequency.
        pieces.append(np.linspace(0.0, nyquist, n_points // 4 + 2))
    if modes.size:
        pieces.append(np.abs(modes))
        pieces.append(np.abs(modes.imag))
    for mode in modes:
        if mode.imag > 0.0:
            half_width = resonance_width * max(abs(mode.real), 1e-12 * abs(mode))
            pieces.append(_local_grid(mode.imag, half_width, points_per_resonance))
    grid = np.concatenate(pieces)
    upper = math.inf if nyquist is None else nyquist
    grid = grid[(grid >= 0.0) & (grid <= upper) & np.isfinite(grid)]
    return np.unique(grid)


def _refine_peaks(response, grid: np.ndarray, peaks: np.ndarray) -> tuple[float, float]:
    """The largest gain near the given grid peaks, by zooming in on all of them at once.

    Each round evaluates `_ZOOM_POINTS` evenly spaced frequencies in every peak's bracket (one
    vectorized evaluation for all peaks) and keeps the best point's neighbours as the next
    bracket, until the brackets are 1e-12 relative wide: a bracket search like Brent's, without
    a Python call per frequency.
    """
    left = grid[np.maximum(peaks - 1, 0)]
    right = grid[np.minimum(peaks + 1, grid.size - 1)]
    keep = right > left
    left, right = left[keep], right[keep]
    best_gain, best_frequency = -math.inf, math.nan
    steps = np.linspace(0.0, 1.0, _ZOOM_POINTS)
    rows = np.arange(left.size)
    for _ in range(60):
        if left.size == 0:
            break
        omega = left[:, None] + (right - left)[:, None] * steps[None, :]
        gains = response.sigma_max(omega.ravel()).reshape(omega.shape)
        best = np.argmax(gains, axis=1)
        top = int(np.argmax(gains[rows, best]))
        if gains[top, best[top]] > best_gain:
            best_gain, best_frequency = float(gains[top, best[top]]), float(omega[top, best[top]])
        left = omega[rows, np.maximum(best - 1, 0)]
        right = omega[rows, np.minimum(best + 1, _ZOOM_POINTS - 1)]
        if np.all(right - left <= np.maximum(1e-12 * right, 1e-300)):
            break
    return best_gain, best_frequency


# Frequencies per bracket and round of the peak refinement (the bracket shrinks 8 times a round).
_ZOOM_POINTS = 17


def hinf_norm_sweep(
    sys,
    n_points: int = 4000,
    *,
    points_per_resonance: int = 101,
    resonance_width: float = 10.0,
    low_frequency: float = 1e-3,
    n_refine: int = 5,
    method: str = "modal",
) -> tuple[float, float]:
    """H-infinity norm of a stable LTI system by a pole-adapted frequency sweep.

    The largest singular value of the frequency response is evaluated on the
    union of

    * a log-spaced grid of `n_points` frequencies from below the slowest pole
      (and at most `low_frequency`) to 100 times the fastest pole (for
      discrete-time systems: up to the Nyquist frequency ``pi / dt``, plus a
      linear grid over ``[0, pi / dt]``),
    * zero frequency, and the magnitude and imaginary part of every pole,
    * for every complex pole ``sigma + j omega_d``, `points_per_resonance`
      frequencies in ``omega_d +- resonance_width * |sigma|``, clustered at
      ``omega_d``.

    The `n_refine` best local maxima of the grid are then refined by a
    bracket search between their grid neighbours (all peaks at once).  The limit of the
    gain at infinite frequency, ``sigma_max(D)``, is also a candidate for
    continuous-time systems.

    Parameters
    ----------
    sys : StateSpace or TransferFunction
        Continuous-time or discrete-time system.
    n_points : int, optional
        Number of points of the global log-spaced grid.
    points_per_resonance : int, optional
        Number of points of the local grid around each complex pole.
    resonance_width : float, optional
        Half-width of each local grid, in multiples of the pole's ``|Re|``.
    low_frequency : float, optional
        The global grid starts at or below this frequency, in rad/s.
    n_refine : int, optional
        Number of local maxima of the grid that are refined.
    method : {"modal", "lu"}, optional
        How the response is evaluated: ``modal`` (:func:`frequency_response_modal`, an
        eigen-decomposition computed once, LU where its error estimate is too large) or ``lu``
        (:func:`frequency_response_lu`, an LU per frequency; about 10 times slower).

    Returns
    -------
    norm : float
        H-infinity norm; ``inf`` if the system is not strictly stable.
    peak_frequency : float
        Frequency of the peak in rad/s; ``inf`` if the supremum is the
        infinite-frequency limit, ``nan`` if the system is unstable.

    Raises
    ------
    TypeError
        If `sys` is not a `StateSpace` or `TransferFunction`.
    ValueError
        If `n_points` or `points_per_resonance` is smaller than 2, or `method` is unknown.

    Examples
    --------
    >>> import control as ct
    >>> G = ct.tf([1], [1, 0.2, 1])
    >>> norm, peak_frequency = hinf_norm_sweep(G)
    >>> round(norm, 4), round(peak_frequency, 4)
    (5.0252, 0.9899)
    """
    if n_points < 2 or points_per_resonance < 2:
        raise ValueError("n_points and points_per_resonance must be at least 2")
    if method not in ("modal", "lu"):
        raise ValueError(f"method must be 'modal' or 'lu', got {method!r}")
    sys = _as_statespace(sys)
    sample_time = _sample_time(sys)
    A = np.asarray(sys.A, dtype=float)
    D = np.asarray(sys.D, dtype=float)
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0, dtype=complex)
    if not _is_stable(poles, sample_time):
        return math.inf, math.nan
    if D.size == 0:
        return 0.0, 0.0
    if A.shape[0] == 0:
        return _static_gain_norm(D), 0.0

    response = (_ModalResponse if method == "modal" else _FrequencyResponse)(sys, sample_time)
    grid = _frequency_grid(
        poles, sample_time, n_points, points_per_resonance, resonance_width, low_frequency
    )
    gains = response.sigma_max(grid)
    best_index = int(np.argmax(gains))
    best_gain, best_frequency = float(gains[best_index]), float(grid[best_index])

    # Local maxima of the sampled gain (plateaus count once, at their first point).
    padded = np.concatenate(([-np.inf], gains, [-np.inf]))
    is_peak = (padded[1:-1] >= padded[:-2]) & (padded[1:-1] > padded[2:])
    peaks = np.flatnonzero(is_peak)
    peaks = peaks[np.argsort(gains[peaks])[::-1][:n_refine]]

    if peaks.size:
        gain, frequency = _refine_peaks(response, grid, peaks)
        if gain > best_gain:
            best_gain, best_frequency = gain, frequency

    if sample_time is None:
        gain_at_infinity = _static_gain_norm(D)
        if gain_at_infinity > best_gain:
            best_gain, best_frequency = gain_at_infinity, math.inf
    return best_gain, best_frequency


def _relative_difference(a: float, b: float) -> float:
    if a == b:  # covers 0 == 0 and inf == inf
        return 0.0
    return abs(a - b) / max(abs(a), abs(b))


def verified_hinf_norm(sys, rtol: float = 0.01, *, equilibrate: bool = True) -> NormCheck:
    """H-infinity norm computed by AB13DD and by a frequency sweep, cross-checked.

    Parameters
    ----------
    sys : StateSpace or TransferFunction
        Continuous-time or discrete-time system.
    rtol : float, optional
        Largest accepted relative difference between the two results.
    equilibrate : bool, optional
        Passed to `hinf_norm_ab13dd` (AB13DD's own scaling).

    Returns
    -------
    NormCheck
        Both results; use `NormCheck.value` (the larger one) as the norm.
        For an unstable system both norms are ``inf`` and no error is raised:
        callers check stability separately.

    Raises
    ------
    NormMismatchError
        If the two methods differ by more than `rtol` (relative).
    TypeError
        If `sys` is not a `StateSpace` or `TransferFunction`.

    Examples
    --------
    >>> import control as ct
    >>> G = ct.tf([1], [1, 0.2, 1])
    >>> check = verified_hinf_norm(G)
    >>> round(check.value, 4)
    5.0252
    """
    sys = _as_statespace(sys)
    ab13dd_norm, ab13dd_frequency = hinf_norm_ab13dd(sys, equilibrate=equilibrate)
    sweep_norm, sweep_frequency = hinf_norm_sweep(sys)
    check = NormCheck(
        ab13dd=ab13dd_norm,
        ab13dd_frequency=ab13dd_frequency,
        sweep=sweep_norm,
        sweep_frequency=sweep_frequency,
        relative_difference=_relative_difference(ab13dd_norm, sweep_norm),
    )
    if not check.relative_difference <= rtol:
        raise NormMismatchError(_mismatch_message(sys, check, rtol), check)
    return check


def _mismatch_message(sys: control.StateSpace, check: NormCheck, rtol: float) -> str:
    message = (
        f"H-infinity norm methods disagree by {check.relative_difference:.3g} (rtol {rtol:g}): "
        f"AB13DD gives {check.ab13dd:.6g} at {check.ab13dd_frequency:.6g} rad/s, "
        f"the frequency sweep gives {check.sweep:.6g} at {check.sweep_frequency:.6g} rad/s"
    )
    frequency = check.ab13dd_frequency
    if sys.nstates and math.isfinite(frequency):
        # If the gain at AB13DD's own peak frequency is not AB13DD's value, AB13DD is wrong.
        gain = _FrequencyResponse(sys, _sample_time(sys)).sigma_max(frequency)[0]
        message += f"; the gain evaluated (LU) at AB13DD's frequency is {gain:.6g}"
    return message
