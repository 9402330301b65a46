"""Robust stability and worst-case performance of the sampled loop over an operating set.

The loop analysed is the one the stack runs and checks (:func:`hinf_controller.design.
sampled_design`): the plant model sampled with a zero-order hold, the discrete
controller, and the computation delay in samples, in positive feedback ``u = K y``. Over an
:class:`hinf_controller.operating_set.OperatingSet`, normalized to ``|delta_i| <= 1``, the
robust-stability margin (MATLAB robstab's sense) is the largest factor ``k`` such that the loop
is stable for every ``|delta_i| <= k``. It is bracketed:

* **Lower bound**: ``1 / mu_ub`` with ``mu_ub`` the largest real-mu upper bound (D-G
  scalings, :mod:`hinf_controller.mixed_mu`, each bound verified) of the loop's LFT
  (:mod:`hinf_controller.lft`) over the unit circle, the parameters as repeated real scalars.
  Why the unit circle suffices for real ``Delta`` (``A0`` stable, ``M(z) = Dqw + Cq (zI -
  A0)^-1 Bw``): ``q_t(z) = det(zI - A0) det(I - M(z) t Delta)`` is a polynomial in ``z`` of
  degree at most ``n`` whose leading coefficient is ``det(I - Dqw t Delta)``, and equals
  ``det(I - Dqw t Delta) det(zI - A(t Delta))`` where the loop is well-posed. If no ``t`` in
  [0, 1] and no ``theta`` give ``det(I - M(e^{j theta}) t Delta) = 0``, the number of roots of
  ``q_t`` inside the circle (its winding number on the circle) stays ``n`` from ``t = 0``, so
  ``q_t`` keeps degree ``n`` (the loop stays well-posed) and all its roots inside (stable).
  So the margin is at least ``1 / sup_theta mu_R(M(e^{j theta}))``; the well-posedness term
  ``mu_R(Dqw)`` (``at_infinity``) is implied, and is also a ceiling no controller passes (a
  real ``Delta`` making ``I - Dqw Delta`` singular is in no stable box): it is computed
  (real bound, one matrix, no grid) and kept in the ``max``, where it can only lower the
  figure. The real bound is the one the parameters need; the complex bound (G = 0) is
  reported beside it. Real mu can be discontinuous in frequency (with one real parameter it
  is zero but where a pole crosses the circle), so the grid is seeded with the crossing
  angles of the worst case found on the LFT model, and refined around its peak: the bound
  holds at the points evaluated; between them it is not certified. It bounds the margin of
  the Radau-sampled LFT model; the report gives that model's measured distance to the ZOH
  model.
* **Upper bound**: a destabilizing parameter combination actually found on the stack's own
  ZOH loop (spectral radius >= 1), by a worst-case search: every vertex ray of the box and
  the rays through the worst of the vertices, axis points and a Monte Carlo sample, then
  bisection on the scale with a local maximization of the spectral radius at each scale.

The load conductance ``G = 0`` (open circuit) is the models' exact open circuit, sampled as
the stack's plant samples it (the load branch's current an instantaneous state).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.optimize

from hinf_controller.config import ControllerConfig
from hinf_controller.discrete_loop import discrete_closed_loop, discrete_stability
from hinf_controller.lft import LinearFractional, radau_zoh_residual, sampled_plant_lft
from hinf_controller.mixed_mu import (
    pack_scalings,
    parameter_blocks,
    real_mu_upper_bound,
    unpack_scalings,
)
from hinf_controller.norms import NormMismatchError, hinf_norm_ab13dd, verified_hinf_norm
from hinf_controller.operating_set import OperatingSet, UncertainParameter
from inverter_plant.computation_delay import ComputationDelay
from inverter_plant.config import parameter_class
from inverter_plant.discrete_plant import settle_instantaneous_states, zoh_discretize
from inverter_plant.models import make_plant
from inverter_plant.serialization import json_safe

__all__ = [
    "SampledLoop",
    "MuSweep",
    "WorstCase",
    "plant_model_at",
    "zoh_plant",
    "mu_upper_bound",
    "structured_mu_upper_bound",
    "mu_sweep",
    "worst_case_search",
    "monte_carlo",
    "disk_margins_at_input",
    "worst_case_performance",
    "set_gridding",
    "lower_bound_ceiling",
    "well_posedness_bounds",
    "well_posedness_search",
]


#: The complex bound's rounds, each re-balanced on the best scaling so far: (L-BFGS-B
#: iterations, the least relative gain of ``beta^2`` that lets the next round run). The first
#: is short: from a neighbouring frequency's scalings it gains little, and that ends it.
_COMPLEX_ROUNDS = ((3, 1e-3), (20, 1e-2), (20, 1e-2), (20, 1e-2), (20, 1e-2))


def plant_model_at(kind: str, values: Mapping[str, float], formulation: str = "physical"):
    """The stack's plant model at physical values; ``load_conductance`` (S) is passed as it
    is, so 0 is the models' exact open circuit (:func:`inverter_plant.models.
    grid_forming_plant`)."""
    cls = parameter_class(kind)
    names = set(cls.parameter_names())
    mapping = {k: v for k, v in values.items() if k in names}
    return make_plant(kind, cls.from_mapping(mapping), formulation, values.get("load_conductance"))


def zoh_plant(model, sample_time: float) -> ct.StateSpace:
    """The model ZOH-sampled as the stack's plant samples it: an instantaneous state (the
    open-circuit load branch's current) ends every interval at its combination of the held
    inputs (:func:`inverter_plant.discrete_plant.settle_instantaneous_states`)."""
    sys = model.system
    return ct.ss(*_zoh_matrices(model, sample_time), sys.C, sys.D, sample_time)


def _zoh_matrices(model, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of :func:`zoh_plant` without its state-space object (the searches
    need thousands of them, and building one costs as much as the matrix exponential)."""
    matrices = model.matrices
    return settle_instantaneous_states(model, *zoh_discretize(matrices.A, matrices.B, sample_time))


@dataclass
class SampledLoop:
    """The discrete loop of a design over an operating set, as a function of ``delta``.

    Parameters
    ----------
    config : ControllerConfig
        The design's configuration (plant kind, formulation, nominal values, operating set).
    controller : control.StateSpace
        The sampled controller, ``u = K y``.

    Attributes
    ----------
    uncertain : tuple of UncertainParameter
        The normalized parameters, in ``delta`` order.
    """

    config: ControllerConfig
    controller: ct.StateSpace
    uncertain: tuple[UncertainParameter, ...] = field(init=False)

    def __post_init__(self) -> None:
        config = self.config
        self.kind, self.formulation = config.plant, config.formulation
        self.operating_set: OperatingSet = config.operating_set
        self.sample_time = config.sample_time
        nominal = config.parameters.as_dict()
        self.uncertain = self.operating_set.uncertain_parameters(self.kind, config.parameters)
        if self.kind == "grid_forming":
            fixed = self.operating_set.fixed_load_conductance(self.kind)
            nominal["load_conductance"] = fixed if fixed is not None else self.uncertain[-1].nominal
        self.nominal_values = nominal
        model = config.plant_model()
        n_meas, n_u = model.n_measurements, model.n_control
        if n_u != 1:
            raise ValueError("the analysis handles plants with one control input")
        D = np.asarray(model.system.D)[:n_meas, :n_u]
        if np.any(D):
            raise ValueError("the measurements must not feed through from the control input")
        self.measurement_matrix = np.asarray(model.system.C)[:n_meas]
        K = self.controller
        self._Ak, self._Bk, self._Ck, self._Dk = (
            np.atleast_2d(np.asarray(M, dtype=float)) for M in (K.A, K.B, K.C, K.D)
        )
        if K.nstates == 0:
            self._Ak = np.zeros((0, 0))
            self._Bk = np.zeros((0, n_meas))
            self._Ck = np.zeros((n_u, 0))
        self.n_plant = model.n_states
        self._lft: LinearFractional | None = None
        self._parts: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def n_parameters(self) -> int:
        """Number of normalized parameters."""
        return len(self.uncertain)

    def values(self, delta: Sequence[float]) -> dict[str, float]:
        """Physical values at a normalized point (the rest at their nominal values)."""
        values = dict(self.nominal_values)
        for parameter, d in zip(self.uncertain, np.asarray(delta, dtype=float), strict=True):
            values[parameter.name] = parameter.value(float(d))
        return values

    def physical_limit(self) -> float:
        """Largest scale at which every value stays physical (inductances, C > 0, G >= 0)."""
        limits = [math.inf]
        for parameter in self.uncertain:
            if parameter.quadratic == 0 and parameter.linear > 0:
                limits.append(parameter.nominal / parameter.linear)
        return min(limits)

    # --- the loop --------------------------------------------------------------------------

    def _closed_loop_parts(self, delay: int):
        """``A_cl = rest + P [Phi, Gamma] Q`` on the state (plant, controller, delay line);
        built once per delay (the searches evaluate thousands of loops), not to be modified."""
        if delay not in self._parts:
            self._parts[delay] = self._build_closed_loop_parts(delay)
        return self._parts[delay]

    def _build_closed_loop_parts(self, delay: int):
        n, nk = self.n_plant, self._Ak.shape[0]
        Cm, Ak, Bk, Ck, Dk = self.measurement_matrix, self._Ak, self._Bk, self._Ck, self._Dk
        size = n + nk + delay
        rest = np.zeros((size, size))
        rest[n : n + nk, :n] = Bk @ Cm
        rest[n : n + nk, n : n + nk] = Ak
        controller_output = np.zeros((1, size))
        controller_output[:, :n] = Dk @ Cm
        controller_output[:, n : n + nk] = Ck
        Q = np.zeros((n + 1, size))
        Q[:n, :n] = np.eye(n)
        if delay:
            rest[n + nk] = controller_output
            for j in range(1, delay):
                rest[n + nk + j, n + nk + j - 1] = 1.0
            Q[n, size - 1] = 1.0
        else:
            Q[n] = controller_output
        P = np.zeros((size, n))
        P[:n] = np.eye(n)
        return rest, P, Q

    def sampled_plant(self, delta: Sequence[float]) -> np.ndarray:
        """``[Phi, Gamma]`` of the stack's plant model, ZOH-sampled, at ``delta``."""
        model = plant_model_at(self.kind, self.values(delta), self.formulation)
        ad, bd = _zoh_matrices(model, self.sample_time)
        return np.hstack([ad, bd[:, : model.n_control]])

    def closed_loop_matrix(self, delta: Sequence[float], delay: int) -> np.ndarray:
        """State matrix of the discrete loop at ``delta`` (ZOH plant)."""
        rest, P, Q = self._closed_loop_parts(delay)
        return rest + P @ self.sampled_plant(delta) @ Q

    def spectral_radius(self, delta: Sequence[float], delay: int) -> float:
        """Largest closed-loop pole magnitude at ``delta`` (ZOH plant, ``delay`` samples)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop_matrix(delta, delay)))))

    def stack_spectral_radius(self, delta: Sequence[float], delay: int) -> float:
        """The same through the stack's own check (``control.c2d`` + ``discrete_stability``;
        an open circuit's instantaneous state settled as the stack's plant does)."""
        model = plant_model_at(self.kind, self.values(delta), self.formulation)
        n_u, n_meas = model.n_control, model.n_measurements
        sampled = ct.c2d(model.system, self.sample_time, "zoh")
        ad, bd = settle_instantaneous_states(model, np.array(sampled.A), np.array(sampled.B))
        sys = model.system
        plant_d = ct.ss(ad, bd[:, :n_u], sys.C[:n_meas], sys.D[:n_meas, :n_u], self.sample_time)
        return float(discrete_stability(plant_d, self.controller, delay)[1])

    # --- the LFT ---------------------------------------------------------------------------

    @property
    def plant_lft(self) -> LinearFractional:
        """``[Phi, Gamma]`` of the Radau-sampled plant as an LFT of ``delta``."""
        if self._lft is None:
            self._lft = sampled_plant_lft(
                self.kind, self.nominal_values, self.uncertain, self.sample_time, self.formulation
            )
        return self._lft

    def lft_closed_loop_matrix(self, delta: Sequence[float], delay: int) -> np.ndarray:
        """State matrix of the loop with the LFT (Radau) plant at ``delta``."""
        rest, P, Q = self._closed_loop_parts(delay)
        return rest + P @ self.plant_lft.evaluate(delta) @ Q

    def mu_interconnection(self, delay: int):
        """``(A0, Bw, Cq, Dqw, index)``: ``xi+ = A0 xi + Bw w, q = Cq xi + Dqw w, w = Delta q``."""
        rest, P, Q = self._closed_loop_parts(delay)
        lft = self.plant_lft
        return rest + P @ lft.D @ Q, P @ lft.C, lft.B @ Q, lft.A, lft.index


# --- structured singular value --------------------------------------------------------------


def mu_upper_bound(M: np.ndarray) -> tuple[float, np.ndarray]:
    """Complex-mu upper bound with diagonal D-scaling, every row its own scalar, in closed form.

    ``sigma_max(exp(d) M exp(-d))`` at the Perron-Frobenius scaling of ``P = |M| + eps``
    (``eps = 1e-9 rho(|M|) / n``, so ``P`` is positive and its Perron vectors are):
    with right and left Perron vectors ``x``, ``y`` of ``P``, ``exp(2 d) = y / x`` makes ``v =
    sqrt(x y)`` a right and left Perron vector of ``B = exp(d) P exp(-d)``, so ``B^T B v =
    rho(P)^2 v`` and ``sigma_max(B) = rho(P)``; as ``|exp(d) M exp(-d)| <= B`` entrywise, the
    bound is at most ``rho(P)``. Valid for any structure whose blocks are scalars (repeated or
    not, real or complex); the most conservative bound here (diagonal D, through ``|M|``), the
    starting point of :func:`structured_mu_upper_bound`. No optimization: the full-block one
    that follows does better than an optimized diagonal D anyway.

    Parameters
    ----------
    M : numpy.ndarray
        Square complex matrix.

    Returns
    -------
    bound : float
        ``sigma_max`` at the scaling returned (or unscaled, if that is lower).
    d : numpy.ndarray
        The scaling (median 0, clipped to +-15).

    Examples
    --------
    >>> M = np.array([[0.0, 100.0], [0.01, 0.0]])
    >>> round(mu_upper_bound(M)[0], 6)  # sigma_max(M) = 100, mu = 1
    1.0
    """
    n = M.shape[0]
    if n == 0:
        return 0.0, np.zeros(0)
    absolute = np.abs(M)
    # eps relative to rho(|M|), not to the largest entry: a badly balanced M has entries far
    # above its spectral radius, and eps raises rho(P) by up to n eps.
    radius = float(np.max(np.abs(np.linalg.eigvals(absolute))))
    eps = 1e-9 * radius / n if radius > 0 else 1e-12 * max(float(absolute.max()), 1e-300)
    positive = absolute + eps
    vectors = []
    for matrix in (positive, positive.T):
        eigenvalues, eigenvectors = np.linalg.eig(matrix)
        # The Perron vector has one sign: its absolute value drops rounding's stray signs.
        vectors.append(np.abs(eigenvectors[:, np.argmax(eigenvalues.real)]) + 1e-300)
    right, left = vectors
    d = 0.5 * np.log(left / right)
    d = np.clip(d - np.median(d), -15.0, 15.0)
    scale = np.exp(d)
    scaled = float(np.linalg.norm(M * scale[:, None] / scale[None, :], 2))
    unscaled = float(np.linalg.norm(M, 2))
    if unscaled < scaled:
        return unscaled, np.zeros(n)
    return scaled, d


def structured_mu_upper_bound(
    M: np.ndarray,
    index: np.ndarray,
    start: np.ndarray | None = None,
) -> tuple[float, np.ndarray]:
    """Complex-mu upper bound for repeated scalar blocks with full-block D-scalings.

    ``min_D sigma_max(D^1/2 M D^-1/2)`` over Hermitian ``D > 0`` commuting with ``Delta``
    (full blocks over each parameter's repeated rows): valid for real and complex scalars,
    continuous in ``M``. The real-parameter bound (G-scalings too) is
    :func:`hinf_controller.mixed_mu.real_mu_upper_bound`; this one is its starting point and
    the sweep's cheap screen.

    ``beta^2`` is minimized as ``sigma_max(S M S^-1)^2`` with ``D = S^T S``, ``S`` real
    block-diagonal (:func:`_balanced_top_eigenvalue`), by L-BFGS-B on a log-sum-exp smoothing
    of the eigenvalues (1 % of the round's start), in rounds (:data:`_COMPLEX_ROUNDS`: a short
    one, then longer ones while a round lowers ``beta^2`` by more than 1 %). Each round
    optimizes a factor ``R`` of ``S = R S_0`` from ``R = I`` on the matrix balanced by the best
    ``S_0`` so far, ``S_0 M S_0^-1``: in ``S``'s own coordinates
    the entries of a widely spread scaling differ by orders of magnitude and L-BFGS stalls
    (measured on the grid-forming sweeps: 40 iterations there end up to 50 % above these
    rounds). Any ``D`` reached gives a valid bound; the figure returned is the exact
    eigenvalue of the final ``S`` on `M` itself.

    Parameters
    ----------
    M : numpy.ndarray
        Square complex matrix seen by ``Delta = diag(delta[index])``.
    index : numpy.ndarray of int
        Parameter of each row.
    start : numpy.ndarray, optional
        Packed scalings from a previous call (a neighbouring frequency).

    Returns
    -------
    bound : float
    scalings : numpy.ndarray
        ``S`` reached, packed by :func:`hinf_controller.mixed_mu.pack_scalings` (no ``G``),
        for warm starts.

    Examples
    --------
    >>> M = np.array([[1j]])  # 1 - j delta = 0 at delta = -j: complex mu 1 (real mu is 0)
    >>> round(structured_mu_upper_bound(M, np.array([0]))[0], 6)
    1.0
    """
    n = M.shape[0]
    if n == 0:
        return 0.0, np.zeros(0)
    M = np.asarray(M, dtype=complex)
    index = np.asarray(index)
    positions = _block_positions(index)
    # Real blocks of S (D = S^T S real): the packing's imaginary parts stay at zero.
    real_part = pack_scalings(np.ones((n, n)), None, index) != 0

    def scaling(q):
        S = np.zeros(n * n)
        S[positions] = q
        return S.reshape(n, n)

    # The diagonal complex-mu scaling, and the warm start when given: the better one first.
    S = np.diag(np.exp(mu_upper_bound(M)[1]))
    best = _balanced_top_eigenvalue(M, S, positions)[2]
    if start is not None and start.size == real_part.size:
        warm_scaling = scaling(start[real_part])
        warm = _balanced_top_eigenvalue(M, warm_scaling, positions)[2]
        if warm < best:
            S, best = warm_scaling, warm
    identity = np.eye(n).ravel()[positions]
    for iterations, least_gain in _COMPLEX_ROUNDS:
        reached = best
        balanced = S @ M @ np.linalg.inv(S)
        temperature = 0.01 * max(abs(best), 1e-12)

        def smoothed(q, balanced=balanced, temperature=temperature):
            return _balanced_top_eigenvalue(balanced, scaling(q), positions, temperature)[:2]

        result = scipy.optimize.minimize(
            smoothed,
            identity,
            jac=True,
            method="L-BFGS-B",
            options={"maxiter": iterations, "maxfun": 2 * iterations},
        )
        candidate = scaling(result.x) @ S
        # A common factor changes no bound: kept near 1 so rounds do not drift in magnitude.
        candidate *= math.sqrt(n) / np.linalg.norm(candidate)
        exact = _balanced_top_eigenvalue(M, candidate, positions)[2]
        if exact < best:
            best, S = exact, candidate
        if not best < reached * (1 - least_gain):
            break
    packed = np.zeros(real_part.size)
    packed[real_part] = S.ravel()[positions]
    return math.sqrt(max(best, 0.0)), packed


def _block_positions(index: np.ndarray) -> np.ndarray:
    """Raveled positions of the parameters' blocks in an ``n x n`` matrix, in the order
    :func:`hinf_controller.mixed_mu.pack_scalings` packs a block's real parts."""
    n = index.size
    return np.concatenate(
        [(rows[:, None] * n + rows[None, :]).ravel() for rows in parameter_blocks(index)]
    )


def _balanced_top_eigenvalue(
    M: np.ndarray, S: np.ndarray, positions: np.ndarray, temperature: float = 0.0
) -> tuple[float, np.ndarray, float]:
    """Smoothed ``lambda_max(C^H C)`` with ``C = S M S^-1``, its gradient in ``S``'s entries
    at `positions` (``S`` real), and the exact ``lambda_max`` (``sigma_max(C)^2``).

    The smoothing is ``top + temperature log sum exp((lambda_k - top) / temperature)``
    (``temperature = 0``: the top eigenvalue itself). With an eigenpair ``(lambda, v)`` and
    ``a = C v``: ``dC = dS S^-1 C - C dS S^-1`` and ``C^H a = lambda v``, so ``d lambda = 2 Re
    (a^H dS S^-1 a) - 2 lambda Re(v^H dS S^-1 v)``. The complex bound's case (``G = 0``, real
    ``D``) of :func:`hinf_controller.mixed_mu.scaled_top_eigenvalue`, with half its products.
    """
    try:
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return 1e30, np.zeros(positions.size), math.inf  # a singular scaling is no bound
    C = S @ M @ S_inv
    eigenvalues, vectors = np.linalg.eigh(C.conj().T @ C)
    if not np.all(np.isfinite(eigenvalues)):
        return 1e30, np.zeros(positions.size), math.inf
    top = float(eigenvalues[-1])
    if temperature > 0:
        weights = np.exp((eigenvalues - top) / temperature)
        total = weights.sum()
        value, weights = top + temperature * math.log(total), weights / total
        active = np.flatnonzero(weights > 1e-9)
    else:
        value, active = top, np.array([eigenvalues.size - 1])
        weights = np.ones(eigenvalues.size)
    c, lam, V = weights[active], eigenvalues[active], vectors[:, active]
    A = C @ V
    gradient = (A.conj() * c) @ (S_inv @ A).T - (V.conj() * (c * lam)) @ (S_inv @ V).T
    return value, 2.0 * gradient.real.ravel()[positions], top


@dataclass(frozen=True)
class MuSweep:
    """The real-mu upper bound over the unit circle, beside the complex one.

    Attributes
    ----------
    theta : numpy.ndarray
        Angles ``omega T`` in [0, pi], sorted (grid, added and refined points).
    mu : numpy.ndarray
        Real-mu upper bound (D-G scalings, verified) at each angle. Where a point cannot raise
        the maximum it is the first verified bound found below it (an upper bound there, not
        the tightest one).
    mu_complex : numpy.ndarray
        Complex-mu upper bound (D-scalings) at each angle; at a point spared by
        :func:`mu_sweep`'s ``screen_below``, the diagonal-scaling one.
    peak, peak_theta : float
        Largest real bound and where.
    peak_complex : float
        Largest complex bound.
    at_infinity, at_infinity_complex : float
        Real and complex bounds of ``Dqw`` (well-posedness, ``z -> infinity``).
    nominal_radius : float
        Spectral radius of the nominal (``delta = 0``) LFT loop.
    lft_size : int
        Rows of ``Delta``.
    lmi_solves : int
        Semidefinite programs solved for the real bounds (``at_infinity`` included).
    """

    theta: np.ndarray
    mu: np.ndarray
    mu_complex: np.ndarray
    peak: float
    peak_theta: float
    peak_complex: float
    at_infinity: float
    at_infinity_complex: float
    nominal_radius: float
    lft_size: int
    lmi_solves: int

    @property
    def margin_lower(self) -> float:
        """``1 / max(peak, at_infinity)`` with the real bounds; 0 if the nominal loop is
        unstable."""
        return _margin(self.nominal_radius, max(self.peak, self.at_infinity))

    @property
    def margin_lower_complex(self) -> float:
        """The same with the complex bounds (for comparison)."""
        return _margin(self.nominal_radius, max(self.peak_complex, self.at_infinity_complex))


def _margin(nominal_radius: float, worst: float) -> float:
    if not nominal_radius < 1.0:
        return 0.0
    return math.inf if worst == 0 else 1.0 / worst


@functools.lru_cache(maxsize=32)
def _well_posedness_bounds(matrix: bytes, shape: tuple[int, int], index: bytes):
    """Complex and real bound of the plant LFT's ``Delta``-to-``Delta`` matrix (cached: it
    is the same for every controller over one set)."""
    Dqw = np.frombuffer(matrix).reshape(shape)
    rows = np.frombuffer(index, dtype=int)
    complex_bound = structured_mu_upper_bound(Dqw, rows)[0]
    real = real_mu_upper_bound(Dqw, rows, upper=complex_bound, rtol=1e-3)
    return complex_bound, real.bound, real.solves


def well_posedness_bounds(Dqw: np.ndarray, index: np.ndarray) -> tuple[float, float, int]:
    """``(complex bound, real bound, LMI solves)`` of ``mu(Dqw)`` for ``diag(delta[index])``."""
    Dqw = np.ascontiguousarray(Dqw, dtype=float)
    index = np.ascontiguousarray(index, dtype=int)
    if not index.size:
        return 0.0, 0.0, 0
    return _well_posedness_bounds(Dqw.tobytes(), Dqw.shape, index.tobytes())


def mu_sweep(
    loop: SampledLoop,
    delay: int,
    n_grid: int = 40,
    n_refine: int = 2,
    extra_theta: Sequence[float] = (),
    rtol: float = 1e-2,
    screen_below: float = 0.0,
) -> MuSweep:
    """Real- and complex-mu upper bounds of the loop's LFT over ``z = exp(j theta)``.

    The grid is logarithmic in theta from 1e-3 to pi (``n_grid`` points) with 0 and pi, with
    points around the angles of the lightly damped nominal closed-loop poles (``|p| > 0.9``)
    and the given `extra_theta` (the analysis adds the pole angles of the worst case found:
    where a real perturbation puts a pole on the circle, real mu has a peak that may be
    isolated). The complex bound (cheap) is computed everywhere and its ``n_refine`` largest
    local maxima refined by a bounded scalar search. The real bound (D-G scalings,
    :func:`hinf_controller.mixed_mu.real_mu_upper_bound`, an LMI bisection to `rtol`) is
    never above the complex one, so the points are taken in descending complex bound, and a
    point whose complex bound is at most the largest real bound found so far is skipped (its
    real bound is its complex one, no larger than that maximum); a point is first tried with
    the scalings of the 8 nearest points already solved and its own complex scaling (one
    eigenvalue problem each), then a local optimization from the best of them, and the LMIs
    only decide what these leave open (most points: one program at the running maximum). The
    two neighbours of the real peak are then bisected twice (4 more points). At the end the
    largest value is bisected to `rtol`, or shown within `rtol` of a bisected one, until it
    is: every value is a verified upper bound, so the peak is never below the grid maximum of
    the optimal D-G bound and at most about ``2 rtol`` above it. Real systems give the same
    bounds at ``-theta``. Certified at the points evaluated only.

    `screen_below` (a real-mu value expected at or below the peak, e.g. the inverse of the
    smallest destabilizing scale found) spares the complex bound's optimization where it
    cannot matter: a grid point whose diagonal-scaling bound (:func:`mu_upper_bound`, no
    optimization, at least the complex bound) is below it keeps that as both its bounds,
    and the chain of warm starts goes on from the last point optimized. If the real peak
    comes out below `screen_below`, the points so spared whose diagonal bound is above the
    peak are solved as the others (complex bound, then real bound) before the peak is
    refined, so the peak is the same guarantee as without. The default 0 spares none: the
    complex curve (``mu_complex``) is then the optimized bound everywhere.
    """
    A0, Bw, Cq, Dqw, index = loop.mu_interconnection(delay)
    size = index.size
    poles = np.linalg.eigvals(A0)
    nominal_radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    at_infinity_complex, at_infinity, solves = well_posedness_bounds(Dqw, index)
    pieces = [np.geomspace(1e-3, math.pi, n_grid), [0.0, math.pi]]
    for pole in poles:
        if abs(pole) > 0.9 and pole.imag >= 0:
            distance = max(1.0 - abs(pole), 1e-4)
            pieces.append(np.clip(np.angle(pole) + distance * np.linspace(-2, 2, 5), 0.0, math.pi))
    pieces.append(np.clip(np.abs(np.asarray(extra_theta, dtype=float)), 0.0, math.pi))
    theta = np.unique(np.concatenate(pieces))
    identity = np.eye(A0.shape[0])
    starts: dict[float, np.ndarray] = {}

    def matrix(angle: float) -> np.ndarray:
        return Cq @ np.linalg.solve(np.exp(1j * angle) * identity - A0, Bw) + Dqw

    def complex_bound(angle: float, start=None) -> float:
        value, scalings = structured_mu_upper_bound(matrix(angle), index, start)
        starts[angle] = scalings
        return value

    values = np.empty(theta.size)
    previous = None
    spared = set()  # grid points left at their diagonal bound (below screen_below)
    for k, angle in enumerate(theta):
        if screen_below > 0:
            diagonal = mu_upper_bound(matrix(angle))[0]
            if diagonal < screen_below:
                values[k] = diagonal
                spared.add(float(angle))
                continue
        values[k] = complex_bound(angle, previous)
        previous = starts[angle]
    extra_theta_found, extra_values = [], []
    local_maxima = [
        k
        for k in range(theta.size)
        if values[k] >= values[max(k - 1, 0)]
        and values[k] >= values[min(k + 1, theta.size - 1)]
        and float(theta[k]) not in spared  # below screen_below: no maximum that matters
    ]
    for k in sorted(local_maxima, key=lambda k: -values[k])[:n_refine]:
        low, high = theta[max(k - 1, 0)], theta[min(k + 1, theta.size - 1)]
        if high <= low:
            continue
        warm = starts[theta[k]]
        found = scipy.optimize.minimize_scalar(
            lambda a, warm=warm: -complex_bound(a, warm),
            bounds=(low, high),
            method="bounded",
            options={"xatol": 1e-4 * (high - low), "maxiter": 12},
        )
        extra_theta_found.append(float(found.x))
        extra_values.append(-float(found.fun))
    theta = np.concatenate([theta, extra_theta_found])
    complex_values = np.concatenate([values, extra_values])
    order = np.argsort(theta)
    theta, complex_values = theta[order], complex_values[order]

    # Real bound: descending complex bound, screened by the largest real bound so far.
    real_values = complex_values.copy()
    proofs: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    bisected: set[float] = set()  # angles whose bound is bisected to rtol
    best = 0.0

    def real_bound(angle: float, complex_value: float) -> float:
        nonlocal best, solves
        if complex_value <= best:
            return complex_value
        # The nearest solved angles' scalings (verified here: often enough to stay below the
        # maximum), then this angle's complex scaling (G = 0), as starts.
        tried = [proofs[a] for a in sorted(proofs, key=lambda a: abs(a - angle))[:8]]
        if angle in starts:
            S = unpack_scalings(starts[angle], index, with_g=False)[0]
            tried.append((S.conj().T @ S, np.zeros_like(S)))
        result = real_mu_upper_bound(
            matrix(angle), index, upper=complex_value, below=best, rtol=rtol, starts=tried
        )
        solves += result.solves
        if result.D.size:
            proofs[angle] = (result.D, result.G)
        if result.bound - result.low <= rtol * result.bound * (1 + 1e-9):
            bisected.add(angle)
        best = max(best, result.bound)
        return result.bound

    # The crossing angles first (where the real peak usually is: a high maximum early lets
    # most points stop at their first solve), then by descending complex bound.
    seeded = {float(a) for a in np.clip(np.abs(np.asarray(extra_theta, dtype=float)), 0, math.pi)}
    first = [k for k in range(theta.size) if float(theta[k]) in seeded]
    solved = [k for k in np.argsort(-complex_values) if float(theta[k]) not in spared]
    for k in [k for k in first if k in solved] + [k for k in solved if k not in first]:
        real_values[k] = real_bound(theta[k], complex_values[k])
    # A peak below screen_below: the spared points that could top it are solved too.
    for k in np.argsort(-complex_values):
        if float(theta[k]) in spared and complex_values[k] > best:
            complex_values[k] = complex_bound(theta[k], starts.get(float(theta[k - 1])))
            real_values[k] = real_bound(theta[k], complex_values[k])
    refined_theta, refined_real, refined_complex = [], [], []
    peak_at = int(np.argmax(real_values))
    left, right = theta[max(peak_at - 1, 0)], theta[min(peak_at + 1, theta.size - 1)]
    centre, centre_value = theta[peak_at], real_values[peak_at]
    for _ in range(2):
        halves = [0.5 * (left + centre), 0.5 * (centre + right)]
        found = []
        for angle in halves:
            value = complex_bound(angle)
            refined_theta.append(angle)
            refined_complex.append(value)
            refined_real.append(real_bound(angle, value))
            found.append(refined_real[-1])
        if found[0] > max(centre_value, found[1]):
            right, centre, centre_value = centre, halves[0], found[0]
        elif found[1] > centre_value:
            left, centre, centre_value = centre, halves[1], found[1]
        else:
            left, right = halves
    theta = np.concatenate([theta, refined_theta])
    real_values = np.concatenate([real_values, refined_real])
    complex_values = np.concatenate([complex_values, refined_complex])
    order = np.argsort(theta)
    theta, real_values, complex_values = theta[order], real_values[order], complex_values[order]
    # A point that stopped below the running maximum (within rtol of it) may top the grid at
    # the end, when that maximum was a value that stopped early too: until the largest value
    # is bisected or within rtol of the largest bisected one, its point is solved again
    # against that one (a bisection if it has none).
    settled = set(bisected)
    while True:
        peak_at = int(np.argmax(real_values))
        angle = float(theta[peak_at])
        if angle in settled or real_values[peak_at] <= 0:
            break
        settled.add(angle)
        floor = max(
            (v for a, v in zip(theta, real_values, strict=True) if float(a) in bisected),
            default=None,
        )
        result = real_mu_upper_bound(
            matrix(angle),
            index,
            upper=real_values[peak_at],
            below=floor,
            rtol=rtol,
            starts=[proofs[angle]] if angle in proofs else [],
        )
        solves += result.solves
        if result.bound - result.low <= rtol * result.bound * (1 + 1e-9):
            bisected.add(angle)
        real_values[peak_at] = min(real_values[peak_at], result.bound)
    return MuSweep(
        theta=theta,
        mu=real_values,
        mu_complex=complex_values,
        peak=float(real_values[peak_at]),
        peak_theta=float(theta[peak_at]),
        peak_complex=float(np.max(complex_values)),
        at_infinity=float(at_infinity),
        at_infinity_complex=float(at_infinity_complex),
        nominal_radius=nominal_radius,
        lft_size=int(size),
        lmi_solves=int(solves),
    )


# --- worst-case search (upper bound) --------------------------------------------------------


@dataclass(frozen=True)
class WorstCase:
    """A destabilizing point found, or the worst point when none was found.

    Attributes
    ----------
    scale : float
        ``max |delta_i|`` of the point: the margin upper bound when `unstable`.
    delta : numpy.ndarray
    spectral_radius : float
        On the stack's ZOH loop (checked by ``discrete_stability``).
    frequency : float
        Angle of the largest closed-loop pole times ``1/T``, rad/s.
    unstable : bool
    searched_to : float
        Largest scale searched.
    evaluations : int
        Spectral radii computed.
    """

    scale: float
    delta: np.ndarray
    spectral_radius: float
    frequency: float
    unstable: bool
    searched_to: float
    evaluations: int


def _box_points(n: int, scale: float) -> np.ndarray:
    if n == 0:
        return np.zeros((1, 0))
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    axes = np.vstack([np.eye(n), -np.eye(n)])
    return scale * np.vstack([np.zeros((1, n)), corners, axes])


def worst_case_search(
    loop: SampledLoop,
    delay: int,
    samples: np.ndarray | None = None,
    max_scale: float | None = None,
    n_rays: int = 4,
    tolerance: float = 1e-3,
) -> WorstCase:
    """Smallest scale at which a destabilizing point is found, with the point.

    The rays from the centre through every vertex of the box and through the `n_rays` worst
    starting points (the centre, vertices and axis points at scale 1, and `samples`) are
    scanned (40 steps to the largest scale) and their first unstable step bisected (an
    unstable nominal loop is returned at scale 0 at once); from the
    smallest crossing found, a bisection on the scale with a local maximization of the
    spectral radius in each box looks for a smaller one. Each evaluation is one eigenvalue
    problem of the sampled loop.

    Parameters
    ----------
    loop : SampledLoop
    delay : int
        Computation delay, samples.
    samples : numpy.ndarray, optional
        Extra starting points in the unit box (e.g. a Monte Carlo sample), ``(N, n)``.
    max_scale : float, optional
        Largest scale searched; default the physical limit (a value reaching 0) and at most 10.
    n_rays : int
        Worst points whose rays are followed.
    tolerance : float
        Relative accuracy of the bisection on the scale.

    Returns
    -------
    WorstCase
    """
    n = loop.n_parameters
    limit = min(loop.physical_limit() * 0.999, 10.0) if max_scale is None else max_scale
    count = 0

    def radius(delta) -> float:
        nonlocal count
        count += 1
        try:
            return loop.spectral_radius(delta, delay)
        except (ValueError, np.linalg.LinAlgError):
            return math.inf

    if n == 0:
        value = radius(np.zeros(0))
        return _finish(loop, delay, np.zeros(0), value >= 1.0, 0.0, count)
    if radius(np.zeros(n)) >= 1.0:
        # The nominal loop is unstable: scale 0 is the smallest there is (bisecting a ray
        # towards it took about 1000 evaluations, then the scale bisection divided 0 by 0).
        return _finish(loop, delay, np.zeros(n), True, limit, count)
    starts = _box_points(n, 1.0)
    if samples is not None and len(samples):
        starts = np.vstack([starts, samples])
    starts = starts[np.max(np.abs(starts), axis=1) > 0]
    scores = np.array([radius(point) for point in starts])
    best_found: np.ndarray | None = None
    best_scale = math.inf

    def first_crossing(direction: np.ndarray) -> None:
        # Scan the ray (max |delta_i| = t), then bisect the first unstable step.
        nonlocal best_found, best_scale
        previous = 0.0
        for t in np.linspace(0.0, min(limit, best_scale), 41)[1:]:
            if radius(t * direction) >= 1.0:
                low, high = previous, t
                while high - low > tolerance * high:
                    middle = 0.5 * (low + high)
                    if radius(middle * direction) >= 1.0:
                        high = middle
                    else:
                        low = middle
                if high < best_scale:
                    best_scale, best_found = high, high * direction
                return
            previous = t

    # Every vertex ray of the box (where a monotone parameter's worst case lies, and where
    # the local maximization below cannot reach from an inside start), then the rays through
    # the worst points.
    for vertex in _box_points(n, 1.0)[1 : 1 + 2**n]:
        first_crossing(vertex)
    for k in np.argsort(-scores)[:n_rays]:
        first_crossing(starts[k] / np.max(np.abs(starts[k])))

    def box_maximum(scale: float, start: np.ndarray) -> tuple[float, np.ndarray]:
        result = scipy.optimize.minimize(
            lambda d: -radius(d),
            np.clip(start, -scale, scale),
            method="L-BFGS-B",
            bounds=[(-scale, scale)] * n,
            options={"maxiter": 30, "eps": 1e-7},
        )
        return -float(result.fun), np.asarray(result.x)

    if best_found is None:
        # No ray crosses: maximize at the largest scale from the worst start.
        start = (
            starts[int(np.argmax(scores))] * limit / np.max(np.abs(starts[int(np.argmax(scores))]))
        )
        value, point = box_maximum(limit, start)
        if value >= 1.0:
            best_found, best_scale = point, float(np.max(np.abs(point)))
        else:
            return _finish(loop, delay, point, False, limit, count)
    # Bisection on the scale: a local maximum of the radius in the smaller box.
    low = 0.0
    for _ in range(8):
        middle = 0.5 * (low + best_scale)
        value, point = box_maximum(middle, best_found * middle / best_scale)
        if value >= 1.0:
            best_found, best_scale = point, float(np.max(np.abs(point)))
        else:
            low = middle
        if best_scale - low <= tolerance * best_scale:
            break
    return _finish(loop, delay, best_found, True, limit, count)


def _pole_angles(loop: SampledLoop, worst: WorstCase, delay: int) -> list[float]:
    """Angles where the LFT model's loop has a pole on the unit circle along the worst case's
    ray (its first crossing, bisected), or of its poles near the circle (``|p| > 0.9``) at the
    worst case if that ray does not cross."""
    if not np.size(worst.delta) or worst.scale == 0:
        return []
    direction = worst.delta / worst.scale

    def radius(t: float) -> float:
        try:
            return float(
                np.max(np.abs(np.linalg.eigvals(loop.lft_closed_loop_matrix(t * direction, delay))))
            )
        except np.linalg.LinAlgError:
            return math.inf

    scales = np.linspace(0.0, 1.5 * worst.scale, 61)[1:]
    crossing = next((t for t in scales if radius(t) >= 1.0), None)
    if crossing is None:
        poles = np.linalg.eigvals(loop.closed_loop_matrix(worst.delta, delay))
        return [float(abs(np.angle(p))) for p in poles if abs(p) > 0.9]
    low, high = crossing - scales[0], crossing
    while high - low > 1e-12 * high:
        middle = 0.5 * (low + high)
        low, high = (low, middle) if radius(middle) >= 1.0 else (middle, high)
    poles = np.linalg.eigvals(loop.lft_closed_loop_matrix(high * direction, delay))
    return [float(abs(np.angle(p))) for p in poles if abs(abs(p) - 1.0) < 1e-6]


def _finish(loop, delay, delta, unstable, searched_to, count) -> WorstCase:
    A = loop.closed_loop_matrix(delta, delay)
    poles = np.linalg.eigvals(A)
    largest = poles[int(np.argmax(np.abs(poles)))]
    radius = loop.stack_spectral_radius(delta, delay)
    return WorstCase(
        scale=float(np.max(np.abs(delta))) if np.size(delta) else 0.0,
        delta=np.asarray(delta, dtype=float),
        spectral_radius=radius,
        frequency=float(abs(np.angle(largest)) / loop.sample_time),
        unstable=bool(unstable and radius >= 1.0),
        searched_to=float(searched_to),
        evaluations=int(count),
    )


def monte_carlo(
    loop: SampledLoop, delay: int, n_samples: int, seed: int, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Spectral radii at uniform random points of the box ``|delta_i| <= scale``.

    Returns
    -------
    points : numpy.ndarray
        ``(n_samples, n)``.
    radii : numpy.ndarray
    """
    generator = np.random.default_rng(seed)
    points = scale * generator.uniform(-1.0, 1.0, size=(n_samples, loop.n_parameters))
    radii = np.array([loop.spectral_radius(p, delay) for p in points])
    return points, radii


# --- disk margins and worst-case performance ------------------------------------------------


def _loop_systems(loop: SampledLoop, delta, delay: int):
    """Discrete plant (control + exogenous inputs) and the controller, at ``delta``."""
    model = plant_model_at(loop.kind, loop.values(delta), loop.formulation)
    return model, zoh_plant(model, loop.sample_time)


def disk_margins_at_input(loop: SampledLoop, delta, delay: int) -> dict:
    """Balanced disk margins (skew 0) with the loop broken at the modulator input.

    The loop gain there is ``L = -z^-delay K P`` (``control.disk_margins`` takes negative
    feedback; the controller acts in positive feedback).

    Returns
    -------
    dict
        ``disk_margin``, ``gain_margin`` (factor), ``gain_margin_db``, ``phase_margin_deg`` and
        the frequency (rad/s) where the disk margin is smallest.
    """
    model, plant_d = _loop_systems(loop, delta, delay)
    n_u, n_meas = model.n_control, model.n_measurements
    plant = ct.ss(
        plant_d.A,
        plant_d.B[:, :n_u],
        plant_d.C[:n_meas],
        plant_d.D[:n_meas, :n_u],
        loop.sample_time,
    )
    K = ct.ss(loop._Ak, loop._Bk, loop._Ck, loop._Dk, loop.sample_time)
    # All in state space: a product with a transfer-function delay is a TransferFunction,
    # whose polynomials lose the lightly damped poles (the classical ICOV's loop gain came
    # out with poles at |z| = 1.06 and a disk margin of 0.0103 instead of 0.390).
    L = -(ComputationDelay(delay, n_u).statespace(loop.sample_time) * K * plant)
    omega = np.geomspace(1.0, math.pi / loop.sample_time * (1 - 1e-9), 3000)
    dm, dgm_db, dpm = ct.disk_margins(L, omega, skew=0.0, returnall=True)
    k = int(np.argmin(dm))
    # control returns the disk-based gain margin in dB.
    gain_db = float(dgm_db[k])
    return {
        "disk_margin": float(dm[k]),
        "gain_margin": float(10 ** (gain_db / 20)) if math.isfinite(gain_db) else math.inf,
        "gain_margin_db": gain_db,
        "phase_margin_deg": float(dpm[k]),
        "frequency": float(omega[k]),
    }


def _discrete_weights(weights, sample_time: float) -> tuple[ct.StateSpace, ct.StateSpace]:
    """``(Ws, Wd)`` discretized by Tustin (once per analysis: the same at every point)."""
    Ws = ct.c2d(ct.ss(weights.sensitivity.tf), sample_time, "tustin")
    Wd = ct.c2d(ct.ss(weights.disturbance.tf), sample_time, "tustin")
    return Ws, Wd


def _weighted_channel_norms(
    loop: SampledLoop, delta, delay: int, discrete_weights, verify: bool = False
) -> dict:
    """H-inf norms of ``Ws e`` from the reference and from ``Wd d``, on the discrete loop
    (AB13DD; with `verify`, also a frequency sweep, the larger kept); `discrete_weights` from
    :func:`_discrete_weights`."""

    model, plant_d = _loop_systems(loop, delta, delay)
    T = loop.sample_time
    n_u = model.n_control
    # Exogenous inputs enter as disturbances at their own plant inputs: close the loop on the
    # control input, keep the exogenous columns.
    K = ct.ss(loop._Ak, loop._Bk, loop._Ck, loop._Dk, T)
    n_meas = model.n_measurements
    full = ct.ss(plant_d.A, plant_d.B, plant_d.C[:n_meas], plant_d.D[:n_meas], T)
    padded = ct.ss(
        K.A,
        K.B,
        np.vstack([K.C, np.zeros((full.ninputs - n_u, K.nstates))]),
        np.vstack([K.D, np.zeros((full.ninputs - n_u, n_meas))]),
        T,
    )
    closed = discrete_closed_loop(full, padded, delay)
    # The loop's input j is an additive disturbance at plant input j; with the padded
    # controller, inputs n_u.. are the exogenous signals themselves.
    error = ct.ss(closed.A, closed.B, closed.C[:1], closed.D[:1], T)
    Ws, Wd = discrete_weights
    tracking = Ws * ct.ss(error.A, error.B[:, n_u], error.C, error.D[:, n_u], T)
    disturbance = Ws * ct.ss(error.A, error.B[:, n_u + 1], error.C, error.D[:, n_u + 1], T) * Wd
    result = {}
    for name, sys in (("tracking", tracking), ("disturbance", disturbance)):
        if not verify:
            result[name] = hinf_norm_ab13dd(sys)
            continue
        try:
            check = verified_hinf_norm(sys, rtol=0.02)
        except NormMismatchError as exc:  # keep the larger (conservative) figure
            check = exc.check
        result[name] = (float(check.value), float(check.sweep_frequency))
    return result


def worst_case_performance(
    loop: SampledLoop, delay: int, points: np.ndarray, radii: np.ndarray
) -> dict:
    """Worst weighted tracking and disturbance norms over points of the set.

    Evaluated (AB13DD) at the centre, the vertices and the given points (e.g. the Monte Carlo
    sample); unstable points count as infinite and are reported apart. The nominal and the
    worst point's norms are computed by AB13DD and a frequency sweep, the larger reported. The
    weights are discretized by Tustin.

    Returns
    -------
    dict
        Per channel: ``nominal``, ``worst`` (over the stable points evaluated), ``worst_delta``
        and ``worst_values`` (physical), ``worst_frequency`` (rad/s); and
        ``unstable_points`` (how many of the evaluated points are unstable), ``points``.
    """
    n = loop.n_parameters
    candidates = [np.zeros(n)] + list(_box_points(n, 1.0)[1 : 1 + 2**n])
    candidates += list(points)
    weights = _discrete_weights(loop.config.weights(), loop.sample_time)
    stable, unstable = [], 0
    for delta in candidates:
        if loop.spectral_radius(delta, delay) >= 1.0:
            unstable += 1
        else:
            stable.append(np.asarray(delta))
    result: dict = {"points": len(candidates), "unstable_points": unstable}
    evaluated = [(delta, _weighted_channel_norms(loop, delta, delay, weights)) for delta in stable]
    nominal = _weighted_channel_norms(loop, np.zeros(n), delay, weights, verify=True)
    for channel in ("tracking", "disturbance"):
        entry = {"nominal": nominal[channel][0]}
        if evaluated:
            # The worst point's norms by the two methods (AB13DD alone picked it).
            delta, _ = max(evaluated, key=lambda item: item[1][channel][0])
            norms = _weighted_channel_norms(loop, delta, delay, weights, verify=True)
            entry.update(
                worst=norms[channel][0],
                worst_frequency=norms[channel][1],
                worst_delta=delta.tolist(),
                worst_values=_named_values(loop, delta),
            )
        result[channel] = entry
    return result


def _named_values(loop: SampledLoop, delta) -> dict[str, float]:
    values = loop.values(delta)
    return {p.name: values[p.name] for p in loop.uncertain}


# --- the whole analysis ---------------------------------------------------------------------


def analyze_robustness(
    config: ControllerConfig,
    controller: ct.StateSpace,
    n_samples: int = 300,
    seed: int = 0,
    mu_grid: int = 40,
    performance_samples: int = 24,
    complex_curve: bool = True,
) -> dict:
    """Robust stability margin bracket, worst case, Monte Carlo and disk margins of a design.

    Parameters
    ----------
    config : ControllerConfig
        The design's configuration; its ``operating_set`` is the set analysed.
    controller : control.StateSpace
        The sampled controller (``ControllerDesign.discrete``).
    n_samples : int
        Monte Carlo points (uniform in the normalized box), seeded by `seed`.
    mu_grid : int
        Logarithmic unit-circle points of the mu sweep (pole-angle points are added).
    performance_samples : int
        Monte Carlo points (the first ones) at which the weighted norms are computed.
    complex_curve : bool
        Whether the mu sweep optimizes the complex bound at every point (its curve in
        ``curves["mu_complex"]``, its peak in ``margin_lower_complex``). False spares it
        below the inverse of the smallest destabilizing scale found (:func:`mu_sweep`'s
        ``screen_below``), where no point can raise the real peak: the same real bound, the
        sweep of case IV's design 0.77 s of CPU against 1.3 s; the complex curve is then the
        diagonal-scaling bound at the points spared, and its peak may differ in the last
        digits (the optimization goes along another chain of warm starts).

    Returns
    -------
    dict
        Strict-JSON-safe: ``margin_lower``, ``margin_upper``, ``worst_case``,
        ``worst_frequency``, ``disk_margins``, ``monte_carlo``, ``mu``, ``performance``,
        ``lft_model``, ``parameters``, ``operating_set`` and per-delay details, plus the arrays
        the figures need under ``curves``.
    """
    if not (isinstance(n_samples, int) and n_samples >= 1):
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    loop = SampledLoop(config, controller)
    n = loop.n_parameters
    per_delay = []
    started = time.perf_counter()
    for delay in config.operating_set.delays:
        clock = time.perf_counter()
        points, radii = monte_carlo(loop, delay, n_samples, seed)
        worst = worst_case_search(loop, delay, samples=points)
        search_seconds = time.perf_counter() - clock
        clock, cpu_clock = time.perf_counter(), time.process_time()
        # The worst case's pole angles: where a real perturbation puts a pole on the circle,
        # real mu peaks (possibly at that angle only), so the sweep evaluates them.
        screen_below = 0.0
        if not complex_curve and worst.unstable and worst.scale > 0:
            screen_below = 1.0 / worst.scale
        sweep = (
            mu_sweep(
                loop,
                delay,
                n_grid=mu_grid,
                extra_theta=_pole_angles(loop, worst, delay),
                screen_below=screen_below,
            )
            if n
            else None
        )
        mu_seconds = time.perf_counter() - clock
        mu_cpu_seconds = time.process_time() - cpu_clock
        lower = sweep.margin_lower if sweep is not None else math.inf
        # Cross-check of the lower bound: no unstable point inside the box it certifies.
        check_scale = min(lower, worst.searched_to) if math.isfinite(lower) else worst.searched_to
        inside_points, inside_radii = monte_carlo(loop, delay, n_samples, seed + 1, check_scale)
        per_delay.append(
            {
                "delay": delay,
                "sweep": sweep,
                "lower": lower,
                "worst": worst,
                "points": points,
                "radii": radii,
                "check_scale": check_scale,
                "inside_radii": inside_radii,
                "seconds": {
                    "mu": mu_seconds,
                    "mu_cpu": mu_cpu_seconds,
                    "search_and_monte_carlo": search_seconds,
                },
            }
        )
    governing = min(per_delay, key=lambda d: d["worst"].scale if d["worst"].unstable else math.inf)
    worst: WorstCase = governing["worst"]
    delay = governing["delay"]
    margin_lower = min(d["lower"] for d in per_delay)
    margin_lower_complex = min(
        d["sweep"].margin_lower_complex if d["sweep"] is not None else math.inf for d in per_delay
    )
    unstable_found = [d["worst"] for d in per_delay if d["worst"].unstable]
    margin_upper = min(w.scale for w in unstable_found) if unstable_found else None
    nominal = np.zeros(n)
    radii, points = governing["radii"], governing["points"]
    k_max = int(np.argmax(radii))
    direction = worst.delta / max(worst.scale, 1e-300) if n else np.zeros(0)
    ray_end = min(loop.physical_limit() * 0.999, 2.0 * max(worst.scale, 1e-3), 10.0)
    ray_scales = np.linspace(0.0, ray_end, 81)
    ray = [loop.spectral_radius(t * direction, delay) for t in ray_scales] if n else []
    sample_points = list(points[: min(len(points), 64)])
    residual_points = [loop.values(p) for p in [nominal, *_box_points(n, 1.0), *sample_points]]
    residual = radau_zoh_residual(loop.kind, residual_points, loop.sample_time, loop.formulation)
    clock = time.perf_counter()
    performance = worst_case_performance(
        loop, delay, points[:performance_samples], radii[:performance_samples]
    )
    performance_seconds = time.perf_counter() - clock
    try:
        disk = disk_margins_at_input(loop, nominal, delay)
        disk["at"] = _named_values(loop, nominal)
    except Exception as exc:  # e.g. an unstable nominal loop
        disk = {"error": f"{type(exc).__name__}: {exc}"}
    result = {
        "margin_lower": margin_lower,
        "lower_bound_method": "1 / real-mu upper bound (D-G scalings, LMI, verified) over the "
        "unit-circle grid and the pole angles of the worst case",
        "margin_lower_complex": margin_lower_complex,
        "margin_upper": margin_upper,
        "margin_upper_searched_to": worst.searched_to,
        "robustly_stable_over_set": bool(margin_lower > 1.0),
        "unstable_in_set": bool(margin_upper is not None and margin_upper <= 1.0),
        "worst_case": {
            "delay_samples": delay,
            "scale": worst.scale,
            "delta": worst.delta.tolist(),
            "values": _named_values(loop, worst.delta),
            "spectral_radius": worst.spectral_radius,
            "unstable": worst.unstable,
            "evaluations": worst.evaluations,
        },
        "worst_frequency": worst.frequency,
        "worst_frequency_hz": worst.frequency / (2 * math.pi),
        "disk_margins": disk,
        "monte_carlo": {
            "n_samples": n_samples,
            "seed": seed,
            "delay_samples": delay,
            "scale": 1.0,
            "unstable_fraction": float(np.mean(radii >= 1.0)),
            "max_spectral_radius": float(radii[k_max]),
            "max_at": _named_values(loop, points[k_max]),
            "median_spectral_radius": float(np.median(radii)),
            "inside_lower_bound": {
                "scale": governing["check_scale"],
                "n_samples": n_samples,
                "seed": seed + 1,
                "max_spectral_radius": float(np.max(governing["inside_radii"])),
                "unstable": int(np.sum(governing["inside_radii"] >= 1.0)),
            },
        },
        "mu": None
        if governing["sweep"] is None
        else {
            "bound": "real-mu upper bound: D-G scalings (full blocks over each parameter's "
            "repeated rows), an LMI bisection, each bound verified by an eigenvalue check",
            "peak": governing["sweep"].peak,
            "peak_frequency": governing["sweep"].peak_theta / loop.sample_time,
            "at_infinity": governing["sweep"].at_infinity,
            "complex_peak": governing["sweep"].peak_complex,
            "complex_at_infinity": governing["sweep"].at_infinity_complex,
            "lmi_solves": governing["sweep"].lmi_solves,
            "lft_size": governing["sweep"].lft_size,
            "frequency_points": int(governing["sweep"].theta.size),
            "nominal_spectral_radius": governing["sweep"].nominal_radius,
        },
        "lft_model": {
            "model": "3-stage Radau IIA step of the descriptor plant, input held",
            "max_relative_difference_to_zoh": residual,
            "points_compared": len(residual_points),
        },
        "performance": performance,
        "parameters": [
            {
                "name": p.name,
                "nominal": p.nominal,
                "at_minus_1": p.value(-1.0),
                "at_plus_1": p.value(1.0),
            }
            for p in loop.uncertain
        ],
        "operating_set": config.operating_set.as_dict(),
        "per_delay": [
            {
                "delay_samples": d["delay"],
                "margin_lower": d["lower"],
                "margin_upper": d["worst"].scale if d["worst"].unstable else None,
                "seconds": d["seconds"],
            }
            for d in per_delay
        ],
        "seconds": {
            "total": time.perf_counter() - started,
            "performance": performance_seconds,
        },
        "curves": {
            "mu_frequency": []
            if governing["sweep"] is None
            else (governing["sweep"].theta / loop.sample_time).tolist(),
            "mu": [] if governing["sweep"] is None else governing["sweep"].mu.tolist(),
            "mu_complex": []
            if governing["sweep"] is None
            else governing["sweep"].mu_complex.tolist(),
            "monte_carlo_radii": radii.tolist(),
            "ray_scales": ray_scales.tolist(),
            "ray_spectral_radius": ray,
        },
    }
    return json_safe(result)


def lower_bound_ceiling(config: ControllerConfig) -> float:
    """The largest margin lower bound any controller can get over ``config``'s set.

    :attr:`MuSweep.margin_lower` is ``1 / max(peak, at_infinity)``, and ``at_infinity`` is the
    real-mu bound on ``Dqw``, the plant LFT's own ``Delta``-to-``Delta`` map (the controller
    and the delay line act through the loop's state only), so it is the same for every
    controller. It is also what the margin itself cannot pass: a real ``Delta`` with
    ``det(I - Dqw Delta) = 0`` makes the LFT model ill-posed, and a loop stable over a box is
    well-posed over it (module notes), so the margin of the LFT model is at most
    ``1 / mu(Dqw)``; :func:`well_posedness_search` gives such a point from below.

    Returns
    -------
    float
        ``1 / mu_ub(Dqw)`` with the real (D-G) bound (``inf`` without uncertain parameters).
    """
    loop = SampledLoop(config, zero_controller(config))
    if not loop.n_parameters:
        return math.inf
    mu = well_posedness_bounds(loop.plant_lft.A, loop.plant_lft.index)[1]
    return 1.0 / mu if mu > 0 else math.inf


def well_posedness_search(
    matrix: np.ndarray,
    index: np.ndarray,
    n_parameters: int,
    n_directions: int = 4000,
    seed: int = 0,
) -> tuple[float, np.ndarray]:
    """Smallest scale of a real ``Delta = diag(delta[index])`` found with ``det(I - matrix Delta)
    = 0``: a lower bound of real mu (``1 / scale``) by brute force.

    Along a direction ``v`` (``max |v_i| = 1``) the singular scales are ``1 / lambda`` for the
    real positive eigenvalues ``lambda`` of ``matrix diag(v[index])``; the vertices of the box
    and `n_directions` seeded random directions on its surface are tried.

    Returns
    -------
    scale : float
        ``inf`` if no direction has a real positive eigenvalue.
    delta : numpy.ndarray
    """
    generator = np.random.default_rng(seed)
    directions = list(_box_points(n_parameters, 1.0)[1 : 1 + 2**n_parameters])
    for _ in range(n_directions):
        v = generator.uniform(-1.0, 1.0, n_parameters)
        v[generator.integers(n_parameters)] = generator.choice([-1.0, 1.0])
        directions.append(v)
    best, best_delta = math.inf, np.zeros(n_parameters)
    for v in directions:
        eigenvalues = np.linalg.eigvals(matrix * v[index][None, :])
        real = eigenvalues[
            (np.abs(eigenvalues.imag) <= 1e-9 * np.abs(eigenvalues)) & (eigenvalues.real > 0)
        ]
        if real.size and 1.0 / real.real.max() < best:
            best = 1.0 / float(real.real.max())
            best_delta = best * np.asarray(v)
    return best, best_delta


def zero_controller(config: ControllerConfig) -> ct.StateSpace:
    """The zero controller (no state, zero gain) on ``config``'s plant, at its control rate."""
    n_meas = config.plant_model().n_measurements
    zeros = np.zeros((0, 0)), np.zeros((0, n_meas)), np.zeros((1, 0)), np.zeros((1, n_meas))
    return ct.ss(*zeros, config.sample_time)


def set_gridding(
    config: ControllerConfig, controller: ct.StateSpace, n_samples: int = 48, seed: int = 0
) -> dict:
    """The cheap set check of a sweep: the sampled loop's spectral radius at the centre, the
    vertices, the axis points and `n_samples` seeded Monte Carlo points of the operating set,
    for every delay of it.

    A point with spectral radius >= 1 proves the design is not robustly stable over the set
    (it is the search side of the bracket, without the local maximization); none found is no
    certificate. About 0.1-0.5 s for the default grid-forming set (16 vertices).

    Returns
    -------
    dict
        ``set_max_spectral_radius``, ``set_unstable_points``, ``set_points``.
    """
    loop = SampledLoop(config, controller)
    n = loop.n_parameters
    radii = []
    for delay in config.operating_set.delays:
        points = _box_points(n, 1.0)
        radii += [loop.spectral_radius(p, delay) for p in points]
        radii += list(monte_carlo(loop, delay, n_samples, seed)[1]) if n else []
    radii = np.asarray(radii)
    return {
        "set_max_spectral_radius": float(radii.max()),
        "set_unstable_points": int(np.sum(radii >= 1.0)),
        "set_points": int(radii.size),
    }
