"""H-infinity synthesis with a verified gamma.

SLICOT's SB10AD (what :func:`control.hinfsyn` calls) estimates the optimal gamma and returns the
controller at that level. On the inverter problems both can be wrong: with lightly damped
resonant weights the controller at the estimate is near-singular (poles near 1e12 rad/s), can
destabilize the loop, and the closed loop's true norm can be several times the reported gamma.
So this module only uses SB10AD's estimate as a starting point and then searches for the
smallest gamma at which SB10FD's central controller is *verified*: the closed loop is stable
and its H-infinity norm, computed independently by two methods (:mod:`hinf_controller.norms`),
is within ``gamma``. The search log says what happened at every level tried.

The controller convention is SLICOT's: positive feedback ``u = K y`` on the measurements, which
already contain the errors (``r - y``), so ``u = K e`` is applied as it is.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np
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
        First level tried, as a multiple of SB10AD's estimate (1.01: 1 % above it, as
        RobustAndOptimalControl.jl does by default).
    gamma_rtol : float
        The search stops when the verified level is within this fraction of the largest level
        known to fail.
    norm_rtol : float
        Allowed relative difference between the two norm methods, and between the true norm and
        the level the controller was computed at.
    max_iterations : int
        Bound on the number of levels tried.
    initial_gamma : float
        Where SB10AD starts its own search; it must be above the optimum (SB10AD fails when
        started below it). ``control.hinfsyn`` uses 1e100; a few times a neighbour's gamma is a
        much cheaper start in a sweep.
    """

    backoff: float = 1.01
    gamma_rtol: float = 0.01
    norm_rtol: float = 0.01
    max_iterations: int = 40
    initial_gamma: float = 1e100

    def __post_init__(self):
        if not (self.backoff >= 1.0 and math.isfinite(self.backoff)):
            raise ValueError(f"backoff must be a finite number >= 1, got {self.backoff!r}")
        for name in ("gamma_rtol", "norm_rtol"):
            value = getattr(self, name)
            if not (0 < value < 1):
                raise ValueError(f"{name} must be in (0, 1), got {value!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations!r}")
        if not (self.initial_gamma > 0):
            raise ValueError(f"initial_gamma must be > 0, got {self.initial_gamma!r}")


@dataclass(frozen=True)
class GammaTrial:
    """One level of the gamma search and what came of it."""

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
        SB10AD's estimate of the optimal gamma (what ``control.hinfsyn`` reports).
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
    if A.shape[0] == 0:
        return np.zeros(0)
    return np.atleast_1d(ct.ss(A, B, C, D).zeros())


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
        raise SynthesisError(f"SB10AD failed: {_slicot_reason(exc)}") from exc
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
    n, m, p, ncon, nmeas = _dimensions(gp)
    sys = gp.system
    try:
        Ak, Bk, Ck, Dk, rcond = slycot.sb10fd(
            n, m, p, ncon, nmeas, gamma, sys.A, sys.B, sys.C, sys.D
        )
    except slycot.exceptions.SlycotError as exc:
        raise SynthesisError(f"SB10FD at gamma {gamma:.6g}: {_slicot_reason(exc)}") from exc
    controller = ct.ss(
        Ak, Bk, Ck, Dk, inputs=list(gp.measurements), outputs=list(gp.controls), name="K"
    )
    return controller, np.asarray(rcond)


def _slicot_reason(exc: Exception) -> str:
    # SLICOT messages are long paragraphs; the first sentence names the cause.
    text = " ".join(str(exc).split())
    return text.split(". ")[0][:300]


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
    """
    b = gp.partition()
    Ak, Bk, Ck, Dk = controller.A, controller.B, controller.C, controller.D
    # u = Ck xk + Dk y with y = C2 x + D21 w + D22 u  ->  solve for u.
    gain = np.linalg.inv(np.eye(Dk.shape[0]) - Dk @ b["D22"])
    Du_x = gain @ Dk @ b["C2"]
    Du_xk = gain @ Ck
    Du_w = gain @ Dk @ b["D21"]
    Cy_x = b["C2"] + b["D22"] @ Du_x
    Cy_xk = b["D22"] @ Du_xk
    Dy_w = b["D21"] + b["D22"] @ Du_w
    A = np.block([[b["A"] + b["B2"] @ Du_x, b["B2"] @ Du_xk], [Bk @ Cy_x, Ak + Bk @ Cy_xk]])
    B = np.vstack([b["B1"] + b["B2"] @ Du_w, Bk @ Dy_w])
    C = np.hstack([b["C1"] + b["D12"] @ Du_x, b["D12"] @ Du_xk])
    D = b["D11"] + b["D12"] @ Du_w
    return ct.ss(A, B, C, D, inputs=list(gp.exogenous), outputs=list(gp.regulated))


def _try_level(gp: GeneralizedPlant, gamma: float, options: SynthesisOptions):
    """Compute and verify the central controller at one level."""
    try:
        controller, rcond = central_controller(gp, gamma)
    except SynthesisError as exc:
        return GammaTrial(gamma, False, str(exc)), None
    cl = closed_loop(gp, controller)
    poles = cl.poles()
    worst = float(np.max(poles.real))
    if worst >= 0:
        return GammaTrial(gamma, False, f"closed loop unstable (pole real part {worst:.4g})"), None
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


def synthesize(gp: GeneralizedPlant, options: SynthesisOptions | None = None) -> SynthesisResult:
    """Synthesize a verified H-infinity controller.

    Starts at ``backoff`` times SB10AD's estimate. While a level fails verification it moves up
    (to just above the true norm the failed controller achieved, when it was stabilizing, else
    by half again); once a level verifies it bisects down toward the largest failed level until
    they are within ``gamma_rtol``.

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
        When an assumption of SB10AD fails (each one named), SB10AD fails, or no level within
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
    estimate = sb10ad_gamma(gp, options.initial_gamma)
    trials: list[GammaTrial] = []
    accepted = None
    lower = estimate
    gamma = estimate * options.backoff
    while len(trials) < options.max_iterations:
        trial, outcome = _try_level(gp, gamma, options)
        trials.append(trial)
        if outcome is not None:
            accepted = (gamma, outcome)
            break
        lower = gamma
        gamma = max(gamma * 1.5, trial.true_norm * (1 + options.gamma_rtol) ** 2)
        if not math.isfinite(gamma):
            gamma = trials[-1].gamma * 1.5
    if accepted is None:
        log = "; ".join(f"gamma {t.gamma:.6g}: {t.reason}" for t in trials[-5:])
        raise SynthesisError(
            f"no verified controller after {len(trials)} levels from SB10AD's estimate "
            f"{estimate:.6g}; last levels: {log}"
        )
    upper, best = accepted
    while upper > lower * (1 + options.gamma_rtol) and len(trials) < options.max_iterations:
        middle = math.sqrt(lower * upper)
        trial, outcome = _try_level(gp, middle, options)
        trials.append(trial)
        if outcome is None:
            lower = middle
        else:
            upper, best = middle, outcome
    controller, rcond, cl, poles, norm = best
    return SynthesisResult(
        controller=controller,
        gamma=upper,
        gamma_sb10ad=estimate,
        norm=norm,
        closed_loop=cl,
        closed_loop_poles=poles,
        rcond=rcond,
        trials=tuple(trials),
        generalized_plant=gp,
        elapsed=time.perf_counter() - start,
    )
