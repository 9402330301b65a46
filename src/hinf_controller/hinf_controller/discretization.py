"""Digital implementation of continuous-time H-infinity controllers.

Controllers from SLICOT SB10AD/SB10FD for this project's inverter problems
have poles up to about 1e12 rad/s, far beyond what a 20 kHz control loop can
represent (its sampling frequency is ``2 pi * 20e3 = 1.26e5 rad/s``).  The
path from such a controller to the per-sample update a DSP runs is:

1. `remove_fast_modes`: modes faster than a limit (by default the sampling
   frequency ``2 pi / dt``) are decoupled and replaced by their DC gain
   (residualization), which keeps the low-frequency response.
2. `reduce_order` (optional): balanced truncation.
3. ``control.c2d`` by Tustin or zero-order hold.

`discretize_controller` runs the three steps and returns a
`DiscretizationReport` that says what was done.  The per-sample state update
is `hinf_controller.discrete_controller.DiscreteController`; the sampled loop
with the DSP's computation delay is checked in `hinf_controller.discrete_loop`.

Sign convention: controllers act in POSITIVE feedback, ``u = K y``, as in
SLICOT and ``control.hinfsyn``; the measurement already contains the error.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg
import slycot

from hinf_controller.norms import frequency_response_lu

__all__ = [
    "DiscretizationReport",
    "discretize_controller",
    "reduce_order",
    "remove_fast_modes",
]

_METHODS = ("tustin", "zoh")


@dataclass(frozen=True)
class DiscretizationReport:
    """What `discretize_controller` did to a continuous-time controller.

    Attributes
    ----------
    method : str
        Discretization method, ``'tustin'`` or ``'zoh'``.
    sample_time : float
        Sample time in s.
    continuous_order : int
        Number of states of the continuous-time controller.
    fast_mode_limit : float
        Modes with ``|pole| > fast_mode_limit`` (rad/s) were residualized.
    n_fast_modes_removed : int
        Number of residualized modes (a complex pair counts two).
    fastest_removed_pole : float or None
        Largest ``|pole|`` among the residualized modes, in rad/s; None if
        no mode was removed.
    decoupling_error : float
        Numerical error of the slow/fast split: the largest relative
        difference ``sigma_max(K_split - K) / sigma_max(K)``, over frequencies
        up to `fast_mode_limit`, between the controller and its decoupled
        (block-diagonal slow + fast) realization before the fast part is
        replaced by its DC gain; 0 if no mode was removed.  (The
        residualization itself changes the response by about
        ``omega / |p_fast|`` times the fast modes' contribution.)
    reduction_order : int or None
        Requested order of the balanced truncation; None if not reduced.
    hankel_singular_values : tuple of float
        Hankel singular values of the stable part of the residualized
        controller (its unstable modes, integrators included, are kept
        exactly by the truncation); empty if not reduced.
    final_order : int
        Number of states of the discrete-time controller.
    """

    method: str
    sample_time: float
    continuous_order: int
    fast_mode_limit: float
    n_fast_modes_removed: int
    fastest_removed_pole: float | None
    decoupling_error: float
    reduction_order: int | None
    hankel_singular_values: tuple[float, ...]
    final_order: int

    def summary(self) -> str:
        """One-line description of the discretization."""
        parts = [
            f"{self.method} at Ts = {self.sample_time:.4g} s "
            f"({1.0 / self.sample_time / 1e3:.4g} kHz): order {self.continuous_order}"
        ]
        if self.n_fast_modes_removed:
            parts.append(
                f"residualized {self.n_fast_modes_removed} "
                f"mode{'s' if self.n_fast_modes_removed > 1 else ''} above "
                f"{self.fast_mode_limit:.3g} rad/s (fastest |p| = "
                f"{self.fastest_removed_pole:.3g} rad/s, decoupling error "
                f"{self.decoupling_error:.2g})"
            )
        else:
            parts.append(f"no mode above {self.fast_mode_limit:.3g} rad/s")
        if self.reduction_order is not None:
            text = f"balanced truncation to {self.reduction_order}"
            n_stable = len(self.hankel_singular_values)
            n_kept_stable = self.reduction_order - (
                self.continuous_order - self.n_fast_modes_removed - n_stable
            )
            if 0 <= n_kept_stable < n_stable:
                text += (
                    f" (largest discarded Hankel singular value "
                    f"{self.hankel_singular_values[n_kept_stable]:.3g} of "
                    f"{self.hankel_singular_values[0]:.3g})"
                )
            parts.append(text)
        parts.append(f"discrete order {self.final_order}")
        return " -> ".join(parts)


def _as_continuous_statespace(K) -> control.StateSpace:
    if isinstance(K, control.TransferFunction):
        K = control.ss(K)
    if not isinstance(K, control.StateSpace):
        raise TypeError(f"expected a StateSpace or TransferFunction, got {type(K).__name__}")
    if K.isdtime(strict=True):
        raise ValueError("expected a continuous-time system, got a discrete-time one")
    return K


def _with_signal_names(
    sys: control.StateSpace, like: control.StateSpace, dt=None
) -> control.StateSpace:
    """`sys` with the name and input/output names of `like`."""
    return control.ss(
        sys.A,
        sys.B,
        sys.C,
        sys.D,
        like.dt if dt is None else dt,
        inputs=like.input_labels,
        outputs=like.output_labels,
        name=like.name,
    )


def _split_fast_modes(A, B, C, D, limit: float):
    """Decouple the modes with ``|pole| > limit`` of (A, B, C, D).

    Returns the slow part (A_s, B_s, C_s) and the fast part (A_f, B_f, C_f) of a
    block-diagonal realization with the same D.
    """
    T, Z, n_slow = scipy.linalg.schur(
        A, output="real", sort=lambda re, im: np.hypot(re, im) <= limit
    )
    T11, T12, T22 = T[:n_slow, :n_slow], T[:n_slow, n_slow:], T[n_slow:, n_slow:]
    fast_poles = np.linalg.eigvals(T22)
    if np.any(fast_poles.real >= 0.0):
        unstable = fast_poles[fast_poles.real >= 0.0]
        raise ValueError(
            f"cannot residualize unstable fast modes (poles {unstable}): their DC "
            "contribution does not describe their effect"
        )
    # With T11 X - X T22 = -T12 the similarity [[I, X], [0, I]] decouples the fast block.
    if n_slow:
        X = scipy.linalg.solve_sylvester(T11, -T22, -T12)
    else:
        X = np.zeros((0, A.shape[0]))
    B_schur, C_schur = Z.T @ B, C @ Z
    slow = (T11, B_schur[:n_slow] - X @ B_schur[n_slow:], C_schur[:, :n_slow])
    fast = (T22, B_schur[n_slow:], C_schur[:, :n_slow] @ X + C_schur[:, n_slow:])
    return slow, fast


def _check_frequencies(slow_poles: np.ndarray, upper: float) -> np.ndarray:
    magnitudes = np.abs(slow_poles[np.abs(slow_poles) > 0])
    lower = min(1e-2, 1e-2 * magnitudes.min()) if magnitudes.size else 1e-2
    pieces = [np.geomspace(lower, max(upper, 10 * lower), 300)]
    for pole in slow_poles:
        if 0 < pole.imag < upper:
            # Lightly damped slow modes are where a perturbed realization shows first.
            pieces.append(pole.imag + 5 * abs(pole.real) * np.linspace(-1, 1, 21))
    omega = np.concatenate(pieces)
    return np.unique(omega[omega > 0])


def _relative_response_error(reference_sys, other_sys, omega: np.ndarray) -> float:
    G = frequency_response_lu(reference_sys, omega)
    difference = np.linalg.svd(frequency_response_lu(other_sys, omega) - G, compute_uv=False)
    reference = np.linalg.svd(G, compute_uv=False)[:, 0]
    if not reference.max() > 0:
        return float(difference[:, 0].max())
    # Guard against exact transmission zeros on the grid.
    reference = np.maximum(reference, 1e-12 * reference.max())
    return float(np.max(difference[:, 0] / reference))


def _residualize(K: control.StateSpace, limit: float):
    """`remove_fast_modes`, also returning the numerical error of the decoupling."""
    if not limit > 0:
        raise ValueError(f"fast-mode limit must be positive, got {limit}")
    A = np.asarray(K.A, dtype=float)
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0)
    if not np.any(np.abs(poles) > limit):
        return K, 0, None, 0.0
    B, C, D = (np.asarray(M, dtype=float) for M in (K.B, K.C, K.D))
    # The orthogonal Schur reduction perturbs the slow block by about eps * ||A||, and ||A|| is
    # 1e10..1e12 here.  Diagonal balancing (exact powers of 2) usually shrinks this by orders
    # of magnitude but made it far worse on one stiff test controller.  Both are tried; the
    # one whose decoupled realization reproduces the original response best is kept.
    balanced_A, scaling = scipy.linalg.matrix_balance(A, permute=False)
    scale = np.diag(scaling)
    candidates = [(A, B, C), (balanced_A, B / scale[:, None], C * scale[None, :])]
    best = None
    for A_candidate, B_candidate, C_candidate in candidates:
        slow, fast = _split_fast_modes(A_candidate, B_candidate, C_candidate, D, limit)
        decoupled = control.ss(
            scipy.linalg.block_diag(slow[0], fast[0]),
            np.vstack([slow[1], fast[1]]),
            np.hstack([slow[2], fast[2]]),
            D,
        )
        slow_poles = np.linalg.eigvals(slow[0]) if slow[0].size else np.zeros(0)
        error = _relative_response_error(K, decoupled, _check_frequencies(slow_poles, limit))
        if best is None or error < best[0]:
            best = (error, slow, fast)
    error, (A_slow, B_slow, C_slow), (A_fast, B_fast, C_fast) = best
    # Residualization: the fast states settle instantly, x_f = -A_f^-1 B_f y.
    D_slow = D - C_fast @ np.linalg.solve(A_fast, B_fast)
    K_slow = control.ss(A_slow, B_slow, C_slow, D_slow)
    fast_poles = np.linalg.eigvals(A_fast)
    return (
        _with_signal_names(K_slow, K),
        int(fast_poles.size),
        float(np.abs(fast_poles).max()),
        error,
    )


def remove_fast_modes(
    K: control.StateSpace, limit: float
) -> tuple[control.StateSpace, int, float | None]:
    """Residualize the modes of a continuous-time system faster than a limit.

    The state space is split by an ordered real Schur form into modes with
    ``|pole| <= limit`` and ``|pole| > limit``, the two blocks are decoupled
    by solving a Sylvester equation, and the fast block is replaced by its DC
    contribution, ``D_new = D - C_f A_f^-1 B_f``.  The slow poles and the DC
    gain are kept; the response changes by about ``omega / |p_fast|`` of the
    fast modes' contribution at frequency ``omega``.

    Parameters
    ----------
    K : StateSpace or TransferFunction
        Continuous-time system, typically an H-infinity controller.
    limit : float
        Modes with ``|pole| > limit`` (rad/s) are removed.

    Returns
    -------
    K_slow : StateSpace
        System with the fast modes residualized; same input/output names
        and name as `K` (`K` itself if no mode is faster than `limit`).
    n_removed : int
        Number of removed modes (a complex pair counts two).
    fastest : float or None
        Largest ``|pole|`` among the removed modes in rad/s, None if no mode
        was removed.

    Raises
    ------
    ValueError
        If a fast mode is unstable (it cannot be residualized honestly), if
        `limit` is not positive or `K` is discrete-time.
    TypeError
        If `K` is not a `StateSpace` or `TransferFunction`.

    Examples
    --------
    >>> import control as ct
    >>> K = ct.ss(ct.tf([10], [1, 10]) * ct.tf([1e9], [1, 1e9]))
    >>> K_slow, n_removed, fastest = remove_fast_modes(K, 1e5)
    >>> K_slow.nstates, n_removed, fastest
    (1, 1, 1000000000.0)
    """
    K = _as_continuous_statespace(K)
    K_slow, n_removed, fastest, _ = _residualize(K, limit)
    return K_slow, n_removed, fastest


def _unstable_mode_count(A: np.ndarray) -> int:
    return int(np.sum(np.linalg.eigvals(A).real >= 0.0)) if A.size else 0


def _stable_part_hankel_singular_values(K: control.StateSpace) -> tuple[float, ...]:
    """Hankel singular values of the stable part, as AB09MD (used by balred) sees it."""
    A, B, C = (np.array(M, dtype=float, order="F") for M in (K.A, K.B, K.C))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    with warnings.catch_warnings():
        # Asking for the full order of a non-minimal system only triggers a notice.
        warnings.simplefilter("ignore", slycot.exceptions.SlycotResultWarning)
        _, _, _, _, n_stable, hsv = slycot.ab09md("C", "B", "N", n, m, p, A, B, C, alpha=0.0, nr=n)
    return tuple(float(h) for h in hsv[:n_stable])


def reduce_order(K: control.StateSpace, order: int) -> control.StateSpace:
    """Balanced truncation of a continuous-time system.

    Uses `control.balred` (method ``'truncate'``): SLICOT AB09AD for stable
    systems and AB09MD, which keeps the unstable part (poles with
    ``Re >= 0``, integrators included) exactly and truncates the stable part,
    otherwise.

    Parameters
    ----------
    K : StateSpace or TransferFunction
        Continuous-time system.
    order : int
        Requested number of states, ``1 <= order <= K.nstates``, and at
        least the number of unstable modes.

    Returns
    -------
    StateSpace
        Reduced system with the input/output names and name of `K`.  SLICOT
        returns fewer states than requested when the stable part has a
        smaller minimal realization.

    Raises
    ------
    ValueError
        If `order` is out of range or smaller than the number of unstable
        modes, or `K` is discrete-time.
    TypeError
        If `K` is not a `StateSpace` or `TransferFunction`.

    Examples
    --------
    >>> import control as ct
    >>> K = ct.ss(ct.tf([1], [1, 1]) * ct.tf([1], [1e-3, 1]))
    >>> reduce_order(K, 1).nstates
    1
    """
    K = _as_continuous_statespace(K)
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"order must be an integer, got {order!r}")
    if not 1 <= order <= K.nstates:
        raise ValueError(f"order must be between 1 and {K.nstates}, got {order}")
    n_unstable = _unstable_mode_count(np.asarray(K.A, dtype=float))
    if order < n_unstable:
        raise ValueError(
            f"order {order} is below the {n_unstable} unstable modes, which truncation keeps"
        )
    return _with_signal_names(control.balred(K, int(order)), K)


def discretize_controller(
    K,
    sample_time: float,
    method: str = "tustin",
    fast_mode_limit: float | None = None,
    reduction_order: int | None = None,
) -> tuple[control.StateSpace, DiscretizationReport]:
    """Discrete-time implementation of a continuous-time controller.

    Fast modes are residualized first (`remove_fast_modes`), then the
    controller is optionally reduced by balanced truncation (`reduce_order`)
    and finally sampled with ``control.c2d``.

    Parameters
    ----------
    K : StateSpace or TransferFunction
        Continuous-time controller; a static gain (no states) is accepted.
    sample_time : float
        Sample time in s.
    method : {'tustin', 'zoh'}, optional
        Sampling method: bilinear (Tustin) transform or zero-order hold.
    fast_mode_limit : float, optional
        Modes with ``|pole|`` above this value (rad/s) are residualized.
        Default ``2 pi / sample_time``, the sampling frequency: faster modes
        cannot be represented at this rate.  Pass ``math.inf`` to keep all.
    reduction_order : int, optional
        If given, the residualized controller is reduced to this order by
        balanced truncation.

    Returns
    -------
    Kd : StateSpace
        Discrete-time controller, ``dt = sample_time``, with the input/output
        names and name of `K`.
    report : DiscretizationReport
        What was done.

    Raises
    ------
    ValueError
        If `sample_time` is not positive and finite, `method` is unknown,
        `K` is discrete-time, a fast mode is unstable or `reduction_order`
        is out of range.
    TypeError
        If `K` is not a `StateSpace` or `TransferFunction`.

    Examples
    --------
    >>> import control as ct
    >>> K = ct.ss(ct.tf([1, 100], [1, 0]) * ct.tf([1], [1e-12, 1]))
    >>> Kd, report = discretize_controller(K, 5e-5)
    >>> Kd.nstates, Kd.dt, report.n_fast_modes_removed
    (1, 5e-05, 1)
    """
    K = _as_continuous_statespace(K)
    if not (math.isfinite(sample_time) and sample_time > 0):
        raise ValueError(f"sample_time must be positive and finite, got {sample_time}")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    limit = 2 * math.pi / sample_time if fast_mode_limit is None else float(fast_mode_limit)

    K_slow, n_removed, fastest, decoupling_error = _residualize(K, limit)
    hankel_singular_values: tuple[float, ...] = ()
    if reduction_order is not None:
        K_reduced = reduce_order(K_slow, reduction_order)
        hankel_singular_values = _stable_part_hankel_singular_values(K_slow)
    else:
        K_reduced = K_slow
    Kd = control.c2d(K_reduced, sample_time, method=method)
    Kd = _with_signal_names(Kd, K, dt=sample_time)
    report = DiscretizationReport(
        method=method,
        sample_time=float(sample_time),
        continuous_order=K.nstates,
        fast_mode_limit=limit,
        n_fast_modes_removed=n_removed,
        fastest_removed_pole=fastest,
        decoupling_error=decoupling_error,
        reduction_order=reduction_order,
        hankel_singular_values=hankel_singular_values,
        final_order=Kd.nstates,
    )
    return Kd, report
