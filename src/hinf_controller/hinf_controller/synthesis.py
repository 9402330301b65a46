"""H-infinity synthesis with a verified gamma.

SLICOT's SB10AD (what :func:`control.hinfsyn` calls) estimates the optimal gamma and returns the
controller at that level. On the inverter problems both can be wrong: with lightly damped
resonant weights the controller at the estimate is near-singular (poles near 1e12 rad/s), can
destabilize the loop, and the closed loop's true norm can be several times the reported gamma.
So this module searches for the smallest gamma at which SB10FD's central controller is
*verified*: the closed loop is stable and its H-infinity norm, computed independently by two
methods (:mod:`hinf_controller.norms`), is within ``gamma``. :func:`search_gamma` is that search
for any "controller at level gamma" step (continuous SB10FD here, discrete SB10DD in
:mod:`hinf_controller.discrete_synthesis`): a bracket and a bisection on the cheap test (the
controller exists and stabilizes), then the full verification, moving up while it fails. SB10AD
is not needed for it (from ``gamma = 1e100`` its own bisection takes about 330 Riccati steps); its
estimate can be reported beside the result (``SynthesisOptions.sb10ad_estimate``). The search log
says what happened at every level tried.

The controller convention is SLICOT's: positive feedback ``u = K y`` on the measurements, which
already contain the errors (``r - y``), so ``u = K e`` is applied as it is.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
import slycot

from hinf_controller.generalized_plant import GeneralizedPlant
from hinf_controller.norms import NormCheck, NormMismatchError, verified_hinf_norm


class SynthesisError(RuntimeError):
    """A synthesis that cannot produce a verified stabilizing controller, with the reason."""


@dataclass(frozen=True)
class SynthesisOptions:
    """How the gamma search runs.

    Attributes
    ----------
    backoff : float
        The first level verified is at least this multiple of the largest level whose central
        controller does not stabilize (1.01: 1 % above it, as RobustAndOptimalControl.jl backs
        off from the optimum by default).
    gamma_rtol : float
        The search stops when the verified level is within this fraction of the largest level
        known to fail.
    norm_rtol : float
        Allowed relative difference between the two norm methods, and between the true norm and
        the level the controller was computed at.
    max_iterations : int
        Bound on the number of levels tried.
    initial_gamma : float
        First level of the bracket, anywhere above 0 (a neighbour's gamma in a sweep).
    bracket_factor : float
        First step of the bracket; each further step squares it. Near 1 (1.05) when
        ``initial_gamma`` is a neighbour's gamma, 2 for a cold start.
    sb10ad_estimate : bool
        Also run SB10AD, started at the verified level, to report its estimate of the optimum
        (``SynthesisResult.gamma_sb10ad``; NaN otherwise). It costs about as much as the rest
        of the synthesis and plays no part in the search.
    """

    backoff: float = 1.01
    gamma_rtol: float = 0.01
    norm_rtol: float = 0.01
    max_iterations: int = 40
    initial_gamma: float = 1.0
    bracket_factor: float = 2.0
    sb10ad_estimate: bool = False

    def __post_init__(self):
        if not (self.backoff >= 1.0 and math.isfinite(self.backoff)):
            raise ValueError(f"backoff must be a finite number >= 1, got {self.backoff!r}")
        for name in ("gamma_rtol", "norm_rtol"):
            value = getattr(self, name)
            if not (0 < value < 1):
                raise ValueError(f"{name} must be in (0, 1), got {value!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations!r}")
        if not (self.initial_gamma > 0 and math.isfinite(self.initial_gamma)):
            raise ValueError(
                f"initial_gamma must be a finite number > 0, got {self.initial_gamma!r}"
            )
        if not (self.bracket_factor > 1 and math.isfinite(self.bracket_factor)):
            raise ValueError(
                f"bracket_factor must be a finite number > 1, got {self.bracket_factor!r}"
            )


@dataclass(frozen=True)
class GammaTrial:
    """One level of the gamma search and what came of it.

    ``verified`` is True for a level that passed the full check (stable closed loop, norm by two
    methods within gamma); a level that only passed the search's cheap test is not verified.
    """

    gamma: float
    verified: bool
    reason: str
    true_norm: float = math.nan


@dataclass(frozen=True)
class SynthesisResult:
    """A verified H-infinity controller and the evidence for it.

    Attributes
    ----------
    controller : control.StateSpace
        Continuous controller, ``u = K y`` (positive feedback on the measurements).
    gamma : float
        The level the controller was computed at; the closed loop's norm is within it.
    gamma_sb10ad : float
        SB10AD's estimate of the optimal gamma (what ``control.hinfsyn`` reports), NaN unless
        ``SynthesisOptions.sb10ad_estimate``.
    norm : NormCheck
        The closed loop's norm by AB13DD and by a dense sweep.
    closed_loop : control.StateSpace
        From the exogenous inputs to the regulated outputs.
    closed_loop_poles : numpy.ndarray
    rcond : numpy.ndarray
        SB10FD's reciprocal condition estimates for the accepted controller.
    trials : tuple of GammaTrial
        The search log.
    generalized_plant : GeneralizedPlant
    elapsed : float
        Wall time of the synthesis, s.
    """

    controller: ct.StateSpace
    gamma: float
    gamma_sb10ad: float
    norm: NormCheck
    closed_loop: ct.StateSpace
    closed_loop_poles: np.ndarray
    rcond: np.ndarray
    trials: tuple[GammaTrial, ...]
    generalized_plant: GeneralizedPlant
    elapsed: float = field(default=0.0)

    def summary(self) -> dict:
        """A JSON-safe summary for reports and ROS messages."""
        return {
            "gamma": self.gamma,
            "gamma_sb10ad": self.gamma_sb10ad,
            "true_norm": self.norm.value,
            "norm_ab13dd": self.norm.ab13dd,
            "norm_sweep": self.norm.sweep,
            "norm_peak_frequency": self.norm.ab13dd_frequency,
            "controller_order": int(self.controller.nstates),
            "fastest_controller_pole": _fastest_pole(self.controller),
            "slowest_closed_loop_decay": float(-np.max(self.closed_loop_poles.real)),
            "noise_weight": self.generalized_plant.noise_weight,
            "gamma_trials": len(self.trials),
            "elapsed_s": self.elapsed,
        }


def _fastest_pole(sys: ct.StateSpace) -> float:
    return float(np.max(np.abs(sys.poles()))) if sys.nstates else 0.0


def _invariant_zeros(A, B, C, D) -> np.ndarray:
    """The invariant zeros of ``(A, B, C, D)``: SLICOT AB08ND on the balanced compound matrix.

    Balanced (``equil="S"``), unlike python-control's ``zeros()``: with a weight pole at 1e9
    rad/s and the 1e-5 noise weights the compound matrix spans 14 decades, and unbalanced
    AB08ND found 7 zeros of ``(A, B1, C2, D21)`` for case IV's paper formulation, one at
    -4.5e-20 (reported as a zero on the imaginary axis, so the synthesis was refused), where
    balanced it finds the one zero it finds with any other scaling of the same weight.
    """
    if A.shape[0] == 0:
        return np.zeros(0)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = slycot.ab08nd(n, m, p, A, B, C, D, equil="S")
    count, pencil, scale = out[0], out[8], out[9]
    if count == 0:
        return np.zeros(0, dtype=complex)
    return scipy.linalg.eigvals(pencil[:count, :count], scale[:count, :count]).astype(complex)


def check_assumptions(gp: GeneralizedPlant) -> list[str]:
    """SLICOT SB10AD's assumptions on a generalized plant, and which ones fail.

    Parameters
    ----------
    gp : GeneralizedPlant

    Returns
    -------
    list of str
        One sentence per failed assumption; empty when all hold.
    """
    blocks = gp.partition()
    A, B2, C2 = blocks["A"], blocks["B2"], blocks["C2"]
    failures = []
    d12_rank = np.linalg.matrix_rank(blocks["D12"])
    if d12_rank < blocks["D12"].shape[1]:
        failures.append(
            f"D12 is not of full column rank (rank {d12_rank} < {blocks['D12'].shape[1]}): "
            "the control weight Wu needs a nonzero high-frequency gain"
        )
    d21_rank = np.linalg.matrix_rank(blocks["D21"])
    if d21_rank < blocks["D21"].shape[0]:
        failures.append(
            f"D21 is not of full row rank (rank {d21_rank} < {blocks['D21'].shape[0]}): "
            "every measurement needs an exogenous input with direct feedthrough "
            "(set a nonzero noise_weight)"
        )
    n = A.shape[0]
    for eig in np.linalg.eigvals(A):
        if eig.real < -1e-9 * max(1.0, abs(eig)):
            continue
        pencil = np.hstack([A - eig * np.eye(n), B2])
        if np.linalg.matrix_rank(pencil, tol=1e-9 * np.linalg.norm(pencil)) < n:
            failures.append(f"(A, B2) is not stabilizable: mode {eig:.4g} is uncontrollable")
        pencil = np.vstack([A - eig * np.eye(n), C2])
        if np.linalg.matrix_rank(pencil, tol=1e-9 * np.linalg.norm(pencil)) < n:
            failures.append(f"(C2, A) is not detectable: mode {eig:.4g} is unobservable")
    if not failures:
        for label, zeros in (
            ("(A, B2, C1, D12)", _invariant_zeros(A, B2, blocks["C1"], blocks["D12"])),
            ("(A, B1, C2, D21)", _invariant_zeros(A, blocks["B1"], C2, blocks["D21"])),
        ):
            on_axis = [z for z in zeros if abs(z.real) <= 1e-9 * max(1.0, abs(z))]
            if on_axis:
                failures.append(
                    f"{label} has invariant zeros on the imaginary axis ({on_axis[0]:.4g}); "
                    "a weight has a zero or pole there"
                )
    return failures


def _dimensions(gp: GeneralizedPlant) -> tuple[int, int, int, int, int]:
    sys = gp.system
    return sys.nstates, sys.ninputs, sys.noutputs, gp.n_controls, gp.n_measurements


def sb10ad_gamma(gp: GeneralizedPlant, initial_gamma: float = 1e100) -> float:
    """SB10AD's estimate of the optimal gamma (what ``control.hinfsyn`` reports).

    Raises
    ------
    SynthesisError
        With SLICOT's reason when SB10AD fails.
    """
    n, m, p, ncon, nmeas = _dimensions(gp)
    sys = gp.system
    try:
        out = slycot.sb10ad(n, m, p, ncon, nmeas, initial_gamma, sys.A, sys.B, sys.C, sys.D)
    except slycot.exceptions.SlycotError as exc:
        raise SynthesisError(f"SB10AD failed: {slicot_reason(exc)}") from exc
    return float(out[0])


def central_controller(gp: GeneralizedPlant, gamma: float) -> tuple[ct.StateSpace, np.ndarray]:
    """SB10FD's central controller at a given gamma.

    Returns
    -------
    controller : control.StateSpace
        ``u = K y``, inputs named after the measurements, outputs after the controls.
    rcond : numpy.ndarray
        Reciprocal condition estimates of SB10FD.

    Raises
    ------
    SynthesisError
        With SLICOT's reason when no admissible controller exists at this gamma.
    """
    Ak, Bk, Ck, Dk, rcond = _sb10fd(gp, gamma)
    return _controller(gp, Ak, Bk, Ck, Dk), np.asarray(rcond)


def _sb10fd(gp: GeneralizedPlant, gamma: float):
    n, m, p, ncon, nmeas = _dimensions(gp)
    sys = gp.system
    try:
        return slycot.sb10fd(n, m, p, ncon, nmeas, gamma, sys.A, sys.B, sys.C, sys.D)
    except slycot.exceptions.SlycotError as exc:
        raise SynthesisError(f"SB10FD at gamma {gamma:.6g}: {slicot_reason(exc)}") from exc


def _controller(gp: GeneralizedPlant, Ak, Bk, Ck, Dk) -> ct.StateSpace:
    return ct.ss(Ak, Bk, Ck, Dk, inputs=list(gp.measurements), outputs=list(gp.controls), name="K")


def slicot_reason(exc: Exception, length: int = 300) -> str:
    """The first sentence of a SLICOT error (its messages are long paragraphs), cut at `length`."""
    text = " ".join(str(exc).split())
    return text.split(". ")[0][:length]


def closed_loop(gp: GeneralizedPlant, controller: ct.StateSpace) -> ct.StateSpace:
    """Lower linear fractional transformation of the generalized plant with ``u = K y``.

    Parameters
    ----------
    gp : GeneralizedPlant
    controller : control.StateSpace

    Returns
    -------
    control.StateSpace
        From the exogenous inputs to the regulated outputs; states: plant then controller.
        Sampled at the generalized plant's sample time when it is discrete.
    """
    A, B, C, D = _closed_loop_matrices(
        gp.partition(), controller.A, controller.B, controller.C, controller.D
    )
    dt = gp.system.dt or 0
    return ct.ss(A, B, C, D, dt, inputs=list(gp.exogenous), outputs=list(gp.regulated))


def _closed_loop_matrices(b: dict, Ak, Bk, Ck, Dk):
    # u = Ck xk + Dk y with y = C2 x + D21 w + D22 u  ->  solve for u. Assembled in place: this
    # runs at every level of the gamma search, where np.block's checks cost more than the
    # products of these small matrices.
    n, nk = b["A"].shape[0], Ak.shape[0]
    A = np.empty((n + nk, n + nk))
    B = np.empty((n + nk, b["B1"].shape[1]))
    C = np.empty((b["C1"].shape[0], n + nk))
    if b["D22"].any():
        gain = np.linalg.inv(np.eye(Dk.shape[0]) - Dk @ b["D22"])
        Du_x = gain @ Dk @ b["C2"]
        Du_xk = gain @ Ck
        Du_w = gain @ Dk @ b["D21"]
        A[n:, :n] = Bk @ (b["C2"] + b["D22"] @ Du_x)
        A[n:, n:] = Ak + Bk @ (b["D22"] @ Du_xk)
        B[n:] = Bk @ (b["D21"] + b["D22"] @ Du_w)
    else:  # the usual generalized plant: the measurement does not feed through from u
        Du_x = Dk @ b["C2"]
        Du_xk = Ck
        Du_w = Dk @ b["D21"]
        A[n:, :n] = Bk @ b["C2"]
        A[n:, n:] = Ak
        B[n:] = Bk @ b["D21"]
    A[:n, :n] = b["A"] + b["B2"] @ Du_x
    A[:n, n:] = b["B2"] @ Du_xk
    B[:n] = b["B1"] + b["B2"] @ Du_w
    C[:, :n] = b["C1"] + b["D12"] @ Du_x
    C[:, n:] = b["D12"] @ Du_xk
    D = b["D11"] + b["D12"] @ Du_w
    return A, B, C, D


Level = Callable[[float, bool], tuple[GammaTrial, Any]]


def search_gamma(
    level: Level,
    start: float,
    *,
    gamma_rtol: float,
    max_iterations: int,
    bracket_factor: float = 2.0,
    gallop: bool = True,
    backoff: float = 1.0,
    move_up: Callable[[float, GammaTrial], float] | None = None,
    refine: bool = True,
    max_verifications: int = 8,
    label: str = "controller",
) -> tuple[float, Any, list[GammaTrial]]:
    """The smallest level at which a controller is verified, within ``gamma_rtol``.

    ``level(gamma, verify)`` computes the controller at ``gamma`` and returns the trial and,
    when it passes, an outcome (else None): with ``verify=False`` the cheap test (the
    controller exists and stabilizes), with ``verify=True`` the full one. The search

    1. brackets the cheap test's boundary from ``start``: down while it passes, up while it
       fails, by ``bracket_factor`` (squared after every step when ``gallop``);
    2. bisects that bracket (geometric mean) on the cheap test to within ``gamma_rtol``;
    3. verifies at ``max(upper, backoff * lower)``; while that fails it moves up
       (``move_up(gamma, trial)``; by default ``gamma (1 + 2 gamma_rtol)``), at most
       ``max_verifications`` times;
    4. when ``refine`` and a verification failed, bisects between the last failed and the
       verified level with the full test.

    Parameters
    ----------
    level : callable
        ``level(gamma, verify) -> (GammaTrial, outcome or None)``.
    start : float
        First level, > 0.
    gamma_rtol : float
    max_iterations : int
        Bound on the levels of steps 1 and 2 (steps 3 and 4 may add ``max_verifications``).
    bracket_factor : float, optional
    gallop : bool, optional
    backoff : float, optional
    move_up : callable, optional
    refine : bool, optional
    max_verifications : int, optional
    label : str, optional
        What the controller is called in error messages.

    Returns
    -------
    gamma : float
        The verified level.
    outcome
        What ``level`` returned for it.
    trials : list of GammaTrial
        Every level tried, in order.

    Raises
    ------
    SynthesisError
        When the bracket finds no passing level (or no failing one above 1e-9), or no level
        verifies; the message lists the last levels and why they failed.

    Examples
    --------
    >>> def level(gamma, verify):  # the cheap test passes above 2, the full one above 2.03
    ...     ok = gamma > (2.03 if verify else 2.0)
    ...     return GammaTrial(gamma, ok and verify, "ok" if ok else "no"), (gamma if ok else None)
    >>> gamma, _, trials = search_gamma(level, 1.0, gamma_rtol=0.01, max_iterations=40)
    >>> bool(2.03 < gamma < 2.03 * 1.01), len(trials)
    (True, 14)
    """
    move_up = move_up or (lambda gamma, trial: gamma * (1 + 2 * gamma_rtol))
    trials: list[GammaTrial] = []

    def attempt(gamma: float, verify: bool):
        trial, outcome = level(gamma, verify)
        trials.append(trial)
        return trial, outcome

    def failure(what: str) -> SynthesisError:
        log = "; ".join(f"gamma {t.gamma:.6g}: {t.reason}" for t in trials[-4:])
        return SynthesisError(f"{what}; last levels: {log}")

    factor = bracket_factor
    _, best = attempt(start, False)
    if best is not None:
        upper, lower = start, None
        while lower is None and len(trials) < max_iterations:
            candidate = upper / factor
            _, outcome = attempt(candidate, False)
            if outcome is None:
                lower = candidate
            else:
                upper, best = candidate, outcome
                if upper < 1e-9:
                    lower = 0.0
            factor = factor * factor if gallop else factor
    else:
        lower, upper = start, None
        while upper is None and len(trials) < max_iterations:
            candidate = lower * factor
            _, outcome = attempt(candidate, False)
            if outcome is None:
                lower = candidate
                if lower > 1e12:
                    break
            else:
                upper, best = candidate, outcome
            factor = factor * factor if gallop else factor
    if best is None or lower is None:
        raise failure(f"no admissible {label} found")
    while upper > max(lower, 1e-300) * (1 + gamma_rtol) and len(trials) < max_iterations:
        middle = math.sqrt(lower * upper) if lower > 0 else upper / 2
        _, outcome = attempt(middle, False)
        if outcome is None:
            lower = middle
        else:
            upper, best = middle, outcome
    gamma = max(upper, backoff * lower)
    verified, failed_full = None, None
    limit = max_iterations + max_verifications
    for _ in range(max_verifications):
        trial, verified = attempt(gamma, True)
        if verified is not None or len(trials) >= limit:
            break
        failed_full = gamma
        gamma = move_up(gamma, trial)
    if verified is None:
        raise failure(f"no {label} verified")
    if refine and failed_full is not None:
        while gamma > failed_full * (1 + gamma_rtol) and len(trials) < limit:
            middle = math.sqrt(failed_full * gamma)
            _, outcome = attempt(middle, True)
            if outcome is None:
                failed_full = middle
            else:
                gamma, verified = middle, outcome
    return gamma, verified, trials


def _continuous_level(gp: GeneralizedPlant, options: SynthesisOptions) -> Level:
    """SB10FD's central controller at a level: stabilizing (cheap test), verified (full)."""
    blocks = gp.partition()
    stabilizing: dict[float, tuple] = {}  # the full test at a level reuses the cheap one's work

    def level(gamma: float, verify: bool):
        if gamma not in stabilizing:
            try:
                Ak, Bk, Ck, Dk, rcond = _sb10fd(gp, gamma)
            except SynthesisError as exc:
                return GammaTrial(gamma, False, str(exc)), None
            matrices = _closed_loop_matrices(blocks, Ak, Bk, Ck, Dk)
            poles = np.linalg.eigvals(matrices[0])
            worst = float(np.max(poles.real))
            if worst >= 0:
                reason = f"closed loop unstable (pole real part {worst:.4g})"
                return GammaTrial(gamma, False, reason), None
            stabilizing[gamma] = ((Ak, Bk, Ck, Dk), np.asarray(rcond), matrices, poles)
        if not verify:
            return GammaTrial(gamma, False, "stabilizing (norm not checked)"), gamma
        controller_matrices, rcond, matrices, poles = stabilizing[gamma]
        controller = _controller(gp, *controller_matrices)
        cl = ct.ss(*matrices, inputs=list(gp.exogenous), outputs=list(gp.regulated))
        try:
            norm = verified_hinf_norm(cl, rtol=options.norm_rtol)
        except NormMismatchError as exc:
            return GammaTrial(gamma, False, f"norm methods disagree: {exc}"), None
        if norm.value > gamma * (1 + options.norm_rtol):
            reason = (
                f"true closed-loop norm {norm.value:.6g} at {norm.ab13dd_frequency:.6g} rad/s "
                f"exceeds gamma"
            )
            return GammaTrial(gamma, False, reason, norm.value), None
        return GammaTrial(gamma, True, "verified", norm.value), (controller, rcond, cl, poles, norm)

    return level


def _move_up(gamma_rtol: float) -> Callable[[float, GammaTrial], float]:
    def move_up(gamma: float, trial: GammaTrial) -> float:
        # Just above the norm the failed (stabilizing) controller achieved, else by half again.
        candidate = max(gamma * 1.5, trial.true_norm * (1 + gamma_rtol) ** 2)
        return candidate if math.isfinite(candidate) else gamma * 1.5

    return move_up


def synthesize(gp: GeneralizedPlant, options: SynthesisOptions | None = None) -> SynthesisResult:
    """Synthesize a verified H-infinity controller.

    :func:`search_gamma` on SB10FD's central controller: bracket and bisect the smallest level
    whose controller stabilizes the closed loop (from ``initial_gamma``), verify at ``backoff``
    above it (the norm by AB13DD and by the sweep, within gamma); while that fails, move up to
    just above the true norm the failed controller achieved (when it was stabilizing, else by
    half again) and bisect down between the failed and the verified level.

    Parameters
    ----------
    gp : GeneralizedPlant
    options : SynthesisOptions, optional

    Returns
    -------
    SynthesisResult

    Raises
    ------
    SynthesisError
        When an assumption of SB10AD fails (each one named), or no level within
        ``max_iterations`` verifies (the log says why each failed).

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> from hinf_controller.generalized_plant import ProblemWeights, build_generalized_plant
    >>> from hinf_controller.weights import parse_weight
    >>> w = ProblemWeights(parse_weight("Ws1", "(s/2+628)/(s+0.628)"),
    ...                    parse_weight("Wu", "1e-3"), parse_weight("Wd", "1/120"))
    >>> result = synthesize(build_generalized_plant(l_filter_plant(LFilterParameters()), w))
    >>> bool(result.norm.value <= result.gamma * 1.01)
    True
    """
    options = options or SynthesisOptions()
    start = time.perf_counter()
    failures = check_assumptions(gp)
    if failures:
        raise SynthesisError("SB10AD assumptions fail: " + "; ".join(failures))
    gamma, best, trials = search_gamma(
        _continuous_level(gp, options),
        options.initial_gamma,
        gamma_rtol=options.gamma_rtol,
        max_iterations=options.max_iterations,
        bracket_factor=options.bracket_factor,
        backoff=options.backoff,
        move_up=_move_up(options.gamma_rtol),
    )
    estimate = math.nan
    if options.sb10ad_estimate:
        try:
            estimate = sb10ad_gamma(gp, gamma)  # SB10AD must start above the optimum
        except SynthesisError:
            estimate = math.nan
    controller, rcond, cl, poles, norm = best
    return SynthesisResult(
        controller=controller,
        gamma=gamma,
        gamma_sb10ad=estimate,
        norm=norm,
        closed_loop=cl,
        closed_loop_poles=poles,
        rcond=rcond,
        trials=tuple(trials),
        generalized_plant=gp,
        elapsed=time.perf_counter() - start,
    )
