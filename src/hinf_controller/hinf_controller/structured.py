"""Fixed-structure H-infinity tuning: the classical ICOV loop tuned against the H-infinity weights.

The full-order H-infinity controller of the grid-forming problem is a 13th-order (or so) law on
``(v* - v, i, i_inv)``. What is put on a DSP is the classical inner-current/outer-voltage
loop (:func:`hinf_controller.classical.classical_icov`): an inner P or PI on the inverter
current, an outer proportional-resonant (PR) on the capacitor voltage at the grid frequency::

    u = Kc(s) (Kv(s) (v* - v) + i - i_inv)
    Kc(s) = kc [+ kci / s]                          inner_gain, inner_integral_gain
    Kv(s) = kp + kr 2 w_c s / (s^2 + 2 w_c s + w_r^2)   outer_gain, resonant_gain,
                                                        resonant_bandwidth

This module closes that structure against the *same* generalized plant the full-order design
uses (:func:`hinf_controller.generalized_plant.build_generalized_plant`, or a discrete one with
the computation delay inside) and minimizes the closed-loop H-infinity norm over the gains:

- the norm is AB13DD's (:func:`hinf_controller.norms.hinf_norm_ab13dd`); an unstable loop gets
  a barrier value that grows with the distance of its poles from stability;
- the search is Nelder-Mead on the logarithms of the gains (the norm is not smooth in the gains:
  its peak jumps between frequencies), from several seeded starts, each restarted once from its
  end point with a fresh simplex;
- the result is verified like every design: stable closed loop, norm by two methods
  (:func:`hinf_controller.norms.verified_hinf_norm`), and the *reported* gamma is the verified
  norm, not the optimizer's value.

With ``ratio`` given, the bandwidth ratio ``omega_i / omega_v`` of the paper's reading
(:mod:`hinf_controller.icov`: ``l_i = Kc / (s L_i + R_i)``, ``l_v = Kv / (s C)``, -3 dB of
``l / (1 + l)``) is imposed as an equality *constraint*, by elimination: ``omega_v`` depends on
the outer gains only and ``omega_i`` on the inner ones only, so for every candidate outer gain the
inner gain ``kc`` is solved (bracketed root search) so that ``omega_i = ratio * omega_v``
exactly; the optimizer moves the remaining gains.

The capacitor-voltage feedforward is the paper's formulation of the plant: with ``u := v_inv - v``
the bridge voltage is ``v_inv = u + v``, i.e. the measured capacitor voltage is fed forward.
``v`` itself is not among the controller's three measurements, so the structure with feedforward
must be closed against the paper-formulation generalized plant (checked).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import control as ct
import numpy as np
import scipy.optimize
import scipy.signal
import slycot

from hinf_controller.generalized_plant import GeneralizedPlant
from hinf_controller.icov import analyze_icov
from hinf_controller.norms import (
    NormCheck,
    NormMismatchError,
    hinf_norm_ab13dd,
    hinf_norm_sweep,
    verified_hinf_norm,
)
from hinf_controller.synthesis import closed_loop
from inverter_plant.parameters import LclParameters

INNER_LAWS = ("P", "PI")
#: Objective value of a destabilizing (or unbuildable) gain vector; instability adds to it.
BARRIER = 1e6

#: Bounds of each gain (units: V/A, V/(A s), A/V, A/V, rad/s): wide, only to keep the search
#: away from overflow; a tuned gain at a bound is reported as such.
GAIN_BOUNDS = {
    "inner_gain": (1e-3, 1e4),
    "inner_integral_gain": (1e-2, 1e8),
    "outer_gain": (1e-6, 1e2),
    "resonant_gain": (1e-6, 1e4),
    "resonant_bandwidth": (0.1, 1e3),
}


@dataclass(frozen=True)
class IcovStructure:
    """Which classical ICOV law is tuned.

    Attributes
    ----------
    inner : {"P", "PI"}
        The inner current controller ``Kc``.
    voltage_feedforward : bool
        The capacitor voltage is fed forward to the bridge (``v_inv = u + v``): the paper's
        formulation of the plant.
    grid_frequency : float
        ``w_r``, rad/s: the centre of the resonant term.
    resonant_bandwidth : float or None
        ``w_c``, rad/s, held fixed; None tunes it with the gains.

    Examples
    --------
    >>> IcovStructure(inner="PI").gain_names
    ('inner_gain', 'inner_integral_gain', 'outer_gain', 'resonant_gain', 'resonant_bandwidth')
    """

    inner: str = "P"
    voltage_feedforward: bool = False
    grid_frequency: float = 2 * math.pi * 60
    resonant_bandwidth: float | None = None

    def __post_init__(self):
        if self.inner not in INNER_LAWS:
            raise ValueError(f"inner must be one of {', '.join(INNER_LAWS)}, got {self.inner!r}")
        if not (math.isfinite(self.grid_frequency) and self.grid_frequency > 0):
            raise ValueError(f"grid_frequency must be positive, got {self.grid_frequency!r}")
        w_c = self.resonant_bandwidth
        if w_c is not None and not (math.isfinite(w_c) and w_c > 0):
            raise ValueError(f"resonant_bandwidth must be positive or None, got {w_c!r}")

    @property
    def gain_names(self) -> tuple[str, ...]:
        """The tuned gains, in the order of the optimizer's vector."""
        names = ["inner_gain"]
        if self.inner == "PI":
            names.append("inner_integral_gain")
        names += ["outer_gain", "resonant_gain"]
        if self.resonant_bandwidth is None:
            names.append("resonant_bandwidth")
        return tuple(names)

    @property
    def formulation(self) -> str:
        """The plant formulation this structure is closed against."""
        return "paper" if self.voltage_feedforward else "physical"

    def label(self) -> str:
        """A short name, e.g. ``P/PR`` or ``PI/PR+ff``."""
        return f"{self.inner}/PR" + ("+ff" if self.voltage_feedforward else "")

    def full_gains(self, gains: dict[str, float]) -> dict[str, float]:
        """Every gain of the law (zero integral gain for P, the fixed ``w_c``)."""
        missing = [n for n in self.gain_names if n not in gains]
        if missing:
            raise ValueError(f"missing gain(s) {', '.join(missing)} for {self.label()}")
        full = {name: float(gains[name]) for name in self.gain_names}
        full.setdefault("inner_integral_gain", 0.0)
        full.setdefault("resonant_bandwidth", float(self.resonant_bandwidth or 0.0))
        return full


def icov_matrices(structure: IcovStructure, gains: dict[str, float]):
    """``A, B, C, D`` of the structured law ``u = Kc (Kv v_err + i - i_inv)``.

    States: the resonant pair of ``Kv``, then the integrator of a PI ``Kc``.
    """
    g = structure.full_gains(gains)
    w_r, w_c = structure.grid_frequency, g["resonant_bandwidth"]
    kc, kci = g["inner_gain"], g["inner_integral_gain"]
    # Kv's resonant part 2 kr w_c s / (s^2 + 2 w_c s + w_r^2), controllable canonical form.
    A1 = np.array([[0.0, 1.0], [-(w_r**2), -2.0 * w_c]])
    B1 = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    C1 = np.array([[0.0, 2.0 * w_c * g["resonant_gain"]]])
    D1 = np.array([[g["outer_gain"], 1.0, -1.0]])  # e_i = Kv v_err + i - i_inv
    if structure.inner == "P":
        return A1, B1, kc * C1, kc * D1
    A = np.block([[A1, np.zeros((2, 1))], [C1, np.zeros((1, 1))]])
    B = np.vstack([B1, D1])
    C = np.hstack([kc * C1, [[kci]]])
    return A, B, C, kc * D1


@dataclass(frozen=True)
class LawMatrices:
    """``A, B, C, D`` of a controller ``u = K y`` and its sample time (None: continuous): what
    :func:`hinf_controller.synthesis.closed_loop` reads of a controller, without the cost of a
    named :class:`control.StateSpace` in the optimizer's inner loop."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_time: float | None = None

    def discretized(self, sample_time: float) -> LawMatrices:
        """Tustin at ``sample_time`` (:func:`control.c2d`'s ``tustin``, without prewarping)."""
        A, B, C, D, _ = scipy.signal.cont2discrete(
            (self.A, self.B, self.C, self.D), sample_time, method="bilinear"
        )
        return LawMatrices(A, B, C, D, sample_time)

    def statespace(self, inputs, outputs, name: str = "K_struct") -> ct.StateSpace:
        """As a named :class:`control.StateSpace`."""
        dt = 0 if self.sample_time is None else self.sample_time
        return ct.ss(self.A, self.B, self.C, self.D, dt, inputs=inputs, outputs=outputs, name=name)


def icov_controller(
    structure: IcovStructure,
    gains: dict[str, float],
    control_input: str = "v_inv",
    sample_time: float | None = None,
) -> ct.StateSpace:
    """The structured ICOV law as a controller with the full-order controller's inputs/outputs.

    Parameters
    ----------
    structure : IcovStructure
    gains : dict
        By :attr:`IcovStructure.gain_names`.
    control_input : str
        Name of the output (``v_inv``, or ``u`` in the paper formulation).
    sample_time : float, optional
        Tustin-discretized at this period (what the stack runs); continuous when None.

    Returns
    -------
    control.StateSpace
        Inputs ``v_err, i, i_inv``, ``u = K y`` (positive feedback, SLICOT's convention).

    Examples
    --------
    >>> K = icov_controller(IcovStructure(), {"inner_gain": 10.0, "outer_gain": 0.02,
    ...                     "resonant_gain": 2.0, "resonant_bandwidth": 10.0})
    >>> K.nstates, K.D.tolist()
    (2, [[0.2, 10.0, -10.0]])
    """
    law = LawMatrices(*icov_matrices(structure, gains))
    if sample_time is not None:
        law = law.discretized(sample_time)
    return law.statespace(["v_err", "i", "i_inv"], [control_input])


# ---------------------------------------------------------------------------------------------
# Bandwidths of the paper's ICOV reading, in closed form
# ---------------------------------------------------------------------------------------------


def _squared_magnitude(poly: np.ndarray) -> np.ndarray:
    """Coefficients (in w, highest first) of ``|p(j w)|^2`` for a real polynomial ``p(s)``."""
    degree = len(poly) - 1
    powers = np.arange(degree, -1, -1)
    on_axis = poly * (1j) ** powers  # p(j w) as a polynomial in w
    return np.real(np.polymul(on_axis, np.conj(on_axis)))


def closed_loop_bandwidth(numerator: Sequence[float], denominator: Sequence[float]) -> float:
    """-3 dB bandwidth of ``l / (1 + l)`` for ``l = numerator / denominator``, exactly.

    The largest positive root of ``2 |n(j w)|^2 - |n(j w) + d(j w)|^2`` (the last frequency
    where ``|l/(1+l)|`` falls through ``1/sqrt(2)``; the same definition as
    :func:`hinf_controller.icov.bandwidth`, which reads it off a grid).

    Parameters
    ----------
    numerator, denominator : sequence of float
        Polynomial coefficients in ``s``, highest power first.

    Returns
    -------
    float
        rad/s; nan when ``|l/(1+l)|`` never crosses -3 dB.

    Examples
    --------
    >>> round(closed_loop_bandwidth([100.0], [1.0, 0.0]), 6)  # l = 100/s
    100.0
    """
    n = np.atleast_1d(np.asarray(numerator, dtype=float))
    d = np.atleast_1d(np.asarray(denominator, dtype=float))
    size = max(len(n), len(d))
    n = np.concatenate([np.zeros(size - len(n)), n])
    d = np.concatenate([np.zeros(size - len(d)), d])
    equation = np.polysub(2 * _squared_magnitude(n), _squared_magnitude(n + d))
    roots = np.roots(np.trim_zeros(equation, "f")) if np.any(equation) else np.array([])
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    positive = real[real > 0]
    return float(positive.max()) if positive.size else math.nan


def inner_bandwidth(structure: IcovStructure, gains: dict, inductance: float, resistance: float):
    """``omega_i`` of ``l_i = Kc / (s L_i + R_i)``, rad/s."""
    g = structure.full_gains(gains)
    if structure.inner == "P":
        return closed_loop_bandwidth([g["inner_gain"]], [inductance, resistance])
    return closed_loop_bandwidth(
        [g["inner_gain"], g["inner_integral_gain"]], [inductance, resistance, 0.0]
    )


def outer_bandwidth(structure: IcovStructure, gains: dict, capacitance: float) -> float:
    """``omega_v`` of ``l_v = Kv / (s C)``, rad/s."""
    g = structure.full_gains(gains)
    w_r, w_c = structure.grid_frequency, g["resonant_bandwidth"]
    resonance = np.array([1.0, 2 * w_c, w_r**2])
    numerator = g["outer_gain"] * resonance + np.array([0.0, 2 * w_c * g["resonant_gain"], 0.0])
    return closed_loop_bandwidth(numerator, capacitance * np.polymul([1.0, 0.0], resonance))


def inner_gain_for_bandwidth(
    structure: IcovStructure,
    gains: dict,
    omega_i: float,
    inductance: float,
    resistance: float,
) -> float | None:
    """The inner gain ``kc`` that puts ``omega_i`` at a target (the other gains held).

    With ``Kc = kc (1 + z / s)`` (``z = kci / kc``, 0 for a P) and ``w = omega_i``,
    ``|l_i / (1 + l_i)|^2 = 1/2`` is the quadratic
    ``kc^2 (w^2 + z^2) + 2 kc w^2 (z L - R) - w^2 (L^2 w^2 + R^2) = 0``, which has exactly one
    positive root (its constant term is negative). For a PI the zero ``z`` is held, so
    ``inner_integral_gain`` scales with ``kc``.

    Returns
    -------
    float or None
        None when the root is outside :data:`GAIN_BOUNDS` or ``w`` is not the *last* -3 dB
        crossing at that gain (checked with :func:`inner_bandwidth`).

    Examples
    --------
    >>> kc = inner_gain_for_bandwidth(IcovStructure(), {}, 1e4, 1.5e-3, 0.1)
    >>> round(inner_bandwidth(IcovStructure(), {"inner_gain": kc, "outer_gain": 1.0,
    ...       "resonant_gain": 1.0, "resonant_bandwidth": 1.0}, 1.5e-3, 0.1))
    10000
    """
    low, high = GAIN_BOUNDS["inner_gain"]
    zero = gains["inner_integral_gain"] / gains["inner_gain"] if structure.inner == "PI" else 0.0
    w2 = omega_i**2
    a = w2 + zero**2
    b = 2 * w2 * (zero * inductance - resistance)
    c = -w2 * (inductance**2 * w2 + resistance**2)
    kc = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    if not low <= kc <= high:
        return None
    if structure.inner == "PI":
        trial = {**gains, "inner_gain": kc, "inner_integral_gain": zero * kc}
        reached = inner_bandwidth(structure, trial, inductance, resistance)
        if not abs(reached - omega_i) <= 1e-6 * omega_i:
            return None
    return kc


# ---------------------------------------------------------------------------------------------
# The generic tuner
# ---------------------------------------------------------------------------------------------


def lower_lft(gp: GeneralizedPlant, controller) -> ct.StateSpace:
    """:func:`hinf_controller.synthesis.closed_loop`, kept discrete for a discrete plant.

    ``controller`` is a :class:`control.StateSpace` or :class:`LawMatrices`.
    """
    cl = closed_loop(gp, controller)
    if gp.system.isctime():
        return cl
    return ct.ss(
        cl.A, cl.B, cl.C, cl.D, gp.system.dt, inputs=cl.input_labels, outputs=cl.output_labels
    )


def stability_excess(system: ct.StateSpace) -> float:
    """How far the poles are from stability: largest real part (continuous, rad/s) or largest
    magnitude minus 1 (discrete); negative when stable."""
    if system.nstates == 0:
        return -math.inf
    poles = np.linalg.eigvals(system.A)
    if system.isctime():
        return float(np.max(poles.real))
    return float(np.max(np.abs(poles)) - 1.0)


def closed_loop_objective(gp: GeneralizedPlant, controller, both_methods: bool = False) -> float:
    """AB13DD's closed-loop H-infinity norm, or the barrier for an unstable or failed loop.

    Parameters
    ----------
    gp : GeneralizedPlant
    controller : control.StateSpace, LawMatrices or None
        None (a controller that could not be built) gets ten times the barrier.
    both_methods : bool
        The larger of AB13DD's norm and the frequency sweep's
        (:func:`hinf_controller.norms.hinf_norm_sweep`): slower, and not fooled where AB13DD
        misses a narrow peak.

    Returns
    -------
    float
        The norm when the loop is stable; ``BARRIER * (1 + log1p(excess))`` when it is not
        (:func:`stability_excess`), so the search is drawn back towards stability.
    """
    if controller is None:
        return 10 * BARRIER
    cl = lower_lft(gp, controller)
    if not np.isfinite(cl.A).all():
        return 10 * BARRIER
    try:
        norm, _ = hinf_norm_ab13dd(cl)
    except (slycot.exceptions.SlycotError, ValueError, np.linalg.LinAlgError):
        return 10 * BARRIER
    if math.isinf(norm):  # hinf_norm_ab13dd's answer for an unstable loop
        return BARRIER * (1.0 + math.log1p(max(stability_excess(cl), 0.0)))
    if both_methods:
        norm = max(norm, hinf_norm_sweep(cl)[0])
    return norm


@dataclass(frozen=True)
class TuningOptions:
    """The search of :func:`tune`.

    Attributes
    ----------
    max_evaluations : int
        Objective evaluations per Nelder-Mead run (each start runs twice: once from the start,
        once restarted from its end point).
    initial_step : float
        Edge of the first simplex in log-gain (natural log; 0.7 is a factor 2).
    restart_step : float
        Edge of the restart simplex.
    relative_tolerance : float
        Nelder-Mead stops when the simplex's objective values agree to this (relative).
    both_methods : bool
        The objective takes the larger of AB13DD's and the sweep's norm
        (:func:`closed_loop_objective`).
    polish_evaluations : int
        When AB13DD and the sweep disagree at the optimum, :func:`tune_icov` searches on from
        it with ``both_methods`` for this many evaluations per run (the sweep costs about 50
        AB13DD calls); 0 skips it.
    """

    max_evaluations: int = 600
    initial_step: float = 0.7
    restart_step: float = 0.2
    relative_tolerance: float = 1e-5
    both_methods: bool = False
    polish_evaluations: int = 40


@dataclass(frozen=True)
class TuningResult:
    """The best point of a multi-start search.

    Attributes
    ----------
    x : numpy.ndarray
        Best log-parameter vector.
    objective : float
        Its objective value (AB13DD's norm when stabilizing).
    start_objectives : tuple of float
        The best value reached from each start.
    evaluations : int
        Objective evaluations in all.
    elapsed : float
        Seconds.
    """

    x: np.ndarray
    objective: float
    start_objectives: tuple[float, ...]
    evaluations: int
    elapsed: float


def tune(
    gp: GeneralizedPlant,
    controller_of: Callable[[np.ndarray], LawMatrices | ct.StateSpace | None],
    starts: Sequence[np.ndarray],
    bounds: Sequence[tuple[float, float]],
    options: TuningOptions | None = None,
) -> TuningResult:
    """Minimize the closed-loop H-infinity norm over a parameterized controller.

    Parameters
    ----------
    gp : GeneralizedPlant
        Continuous or discrete.
    controller_of : callable
        Maps a parameter vector to the controller (``u = K y``), or None where it cannot be
        built (the objective is then the barrier).
    starts : sequence of numpy.ndarray
        Starting vectors.
    bounds : sequence of (float, float)
        Box of each parameter.
    options : TuningOptions, optional

    Returns
    -------
    TuningResult

    Raises
    ------
    ValueError
        Without starts.
    """
    if not starts:
        raise ValueError("tune needs at least one start")
    options = options or TuningOptions()
    begin = time.perf_counter()
    evaluations = 0

    def objective(x: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        controller = controller_of(np.asarray(x, dtype=float))
        return closed_loop_objective(gp, controller, options.both_methods)

    def simplex(x0: np.ndarray, step: float) -> np.ndarray:
        lower = np.array([b[0] for b in bounds])
        upper = np.array([b[1] for b in bounds])
        points = [x0]
        for k in range(len(x0)):
            point = x0.copy()
            point[k] = point[k] + step if point[k] + step <= upper[k] else point[k] - step
            points.append(np.clip(point, lower, upper))
        return np.array(points)

    def run(x0: np.ndarray, step: float):
        result = scipy.optimize.minimize(
            objective,
            x0,
            method="Nelder-Mead",
            bounds=bounds,
            options={
                "initial_simplex": simplex(x0, step),
                "maxfev": options.max_evaluations,
                "xatol": 1e-6,
                "fatol": options.relative_tolerance * max(objective(x0), 1e-12),
                "adaptive": len(x0) > 3,
            },
        )
        return np.asarray(result.x, dtype=float), float(result.fun)

    best_x, best_value = None, math.inf
    per_start = []
    for start in starts:
        x, value = run(np.asarray(start, dtype=float), options.initial_step)
        x2, value2 = run(x, options.restart_step)
        if value2 < value:
            x, value = x2, value2
        per_start.append(value)
        if value < best_value:
            best_x, best_value = x, value
    return TuningResult(
        x=best_x,
        objective=best_value,
        start_objectives=tuple(per_start),
        evaluations=evaluations,
        elapsed=time.perf_counter() - begin,
    )


@dataclass(frozen=True)
class VerifiedLoop:
    """The verification every design gets: stable closed loop, norm by two methods.

    Attributes
    ----------
    stable : bool
    stability_excess : float
        See :func:`stability_excess` (negative when stable).
    norm : NormCheck or None
        Both norms (None when unstable).
    norm_agrees : bool
        AB13DD and the sweep agree within the tolerance.
    gamma : float
        The verified norm (the larger of the two; inf when unstable).
    """

    stable: bool
    stability_excess: float
    norm: NormCheck | None
    norm_agrees: bool
    gamma: float


def verify_loop(gp: GeneralizedPlant, controller: ct.StateSpace, rtol: float = 0.01):
    """Close ``controller`` against ``gp``; check stability and the norm by two methods.

    Returns
    -------
    VerifiedLoop
        On disagreement of the two norms the larger (conservative) is the gamma and
        ``norm_agrees`` is False.
    """
    cl = lower_lft(gp, controller)
    excess = stability_excess(cl)
    if excess >= 0:
        return VerifiedLoop(False, excess, None, False, math.inf)
    try:
        check = verified_hinf_norm(cl, rtol=rtol)
        agrees = True
    except NormMismatchError as exc:
        check, agrees = exc.check, False
    return VerifiedLoop(True, excess, check, agrees, check.value)


# ---------------------------------------------------------------------------------------------
# The ICOV tuner
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StructuredDesign:
    """A tuned, verified structured ICOV controller.

    Attributes
    ----------
    structure : IcovStructure
    gains : dict
        The tuned gains (:attr:`IcovStructure.gain_names`), SI units.
    controller : control.StateSpace
        Continuous, inputs ``(v_err, i, i_inv)``; the stack runs its Tustin
        discretization.
    closed : control.StateSpace
        The controller closed against ``gp`` (continuous, or Tustin-discretized for a discrete
        ``gp``).
    verification : VerifiedLoop
    gamma : float
        The verified closed-loop norm (what is reported).
    omega_i, omega_v : float
        The paper's ICOV reading of ``controller`` (:func:`hinf_controller.icov.analyze_icov`),
        rad/s.
    ratio_target : float or None
        The imposed ``omega_i / omega_v`` (None: free).
    at_bounds : tuple of str
        Gains that ended within 1 % of a bound of :data:`GAIN_BOUNDS`.
    polished : bool
        AB13DD and the sweep disagreed at the AB13DD optimum, and a further search on the
        larger of the two norms found a better verified gamma.
    tuning : TuningResult
    """

    structure: IcovStructure
    gains: dict[str, float]
    controller: ct.StateSpace
    closed: ct.StateSpace
    verification: VerifiedLoop
    gamma: float
    omega_i: float
    omega_v: float
    ratio_target: float | None
    at_bounds: tuple[str, ...]
    polished: bool
    tuning: TuningResult = field(repr=False)

    @property
    def ratio(self) -> float:
        """Measured ``omega_i / omega_v``."""
        return self.omega_i / self.omega_v if self.omega_v > 0 else math.nan


def nominal_gains(
    structure: IcovStructure,
    inductance: float,
    capacitance: float,
    omega_i: float = 2 * math.pi * 2000,
    omega_v: float = 2 * math.pi * 200,
) -> dict[str, float]:
    """Gains of :func:`hinf_controller.classical.classical_icov` at target bandwidths (the
    factor-of-ten rule by default): the first start of the search.

    Examples
    --------
    >>> g = nominal_gains(IcovStructure(), 1.5e-3, 20e-6)
    >>> round(g["inner_gain"], 3), round(g["outer_gain"], 5)
    (18.85, 0.02513)
    """
    kc = omega_i * inductance
    kp = omega_v * capacitance
    gains = {"inner_gain": kc, "outer_gain": kp, "resonant_gain": 100.0 * kp}
    if structure.inner == "PI":
        gains["inner_integral_gain"] = kc * omega_i / 10  # zero a decade below omega_i
    if structure.resonant_bandwidth is None:
        gains["resonant_bandwidth"] = 10.0
    return gains


def tune_icov(
    gp: GeneralizedPlant,
    parameters: LclParameters,
    structure: IcovStructure,
    ratio: float | None = None,
    n_starts: int = 4,
    seed: int = 0,
    options: TuningOptions | None = None,
    initial_gains: Sequence[dict[str, float]] = (),
    norm_rtol: float = 0.01,
) -> StructuredDesign:
    """Tune the structured ICOV law for the smallest closed-loop H-infinity norm.

    Parameters
    ----------
    gp : GeneralizedPlant
        The grid-forming generalized plant of the full-order design (continuous), or its
        discrete counterpart with the computation delay (the law is then Tustin-discretized at
        ``gp.system.dt`` inside the loop).
    parameters : inverter_plant.parameters.LclParameters
        The filter ``gp`` was built from (``L_i``, ``R_i``, ``C`` of the ICOV reading).
    structure : IcovStructure
        Its formulation must be the plant's.
    ratio : float, optional
        Impose ``omega_i / omega_v`` (a constraint, by eliminating the inner gain); free when
        None.
    n_starts : int
        Starts: the given ``initial_gains``, then the factor-of-ten classical design and seeded
        random log-normal perturbations of it (one decade standard deviation), this many in all
        (the given ones come on top; 0: the given ones only).
    seed : int
        Seed of the perturbations.
    options : TuningOptions, optional
    initial_gains : sequence of dict
        Extra starting gains, e.g. the optimum at a neighbouring ratio.
    norm_rtol : float
        Tolerance of the two-method norm check.

    Returns
    -------
    StructuredDesign

    Raises
    ------
    ValueError
        When the structure's formulation is not the plant's, its resonance is not at the
        plant's grid frequency, ``ratio`` is not positive, or no start leads to a stabilizing
        controller.
    """
    plant = gp.plant
    if plant.name != "grid_forming" or plant.formulation != structure.formulation:
        raise ValueError(
            f"structure {structure.label()} is closed against the {structure.formulation} "
            f"grid-forming plant; got the {plant.formulation} {plant.name} plant"
        )
    if ratio is not None and not (math.isfinite(ratio) and ratio > 0):
        raise ValueError(f"ratio must be a positive number, got {ratio!r}")
    if not math.isclose(structure.grid_frequency, parameters.omega_r, rel_tol=1e-9):
        raise ValueError(
            f"the resonant term sits at {structure.grid_frequency:.6g} rad/s but the plant's "
            f"grid frequency is {parameters.omega_r:.6g} rad/s"
        )
    inductance, resistance = parameters.inverter_inductance, parameters.inverter_resistance
    capacitance = parameters.capacitance
    control_input = gp.controls[0]
    sample_time = None if gp.system.isctime() else float(gp.system.dt)
    names = structure.gain_names
    free = [n for n in names if not (ratio is not None and n == "inner_gain")]
    bounds = [tuple(math.log(b) for b in GAIN_BOUNDS[n]) for n in free]

    def gains_of(x: np.ndarray) -> dict[str, float] | None:
        gains = dict(zip(free, np.exp(x), strict=True))
        if ratio is None:
            return gains
        # kc is solved below; for a PI the vector carries the integral gain at kc = 1.
        gains["inner_gain"] = 1.0
        omega_v = outer_bandwidth(structure, gains, capacitance)
        if not math.isfinite(omega_v):
            return None
        kc = inner_gain_for_bandwidth(structure, gains, ratio * omega_v, inductance, resistance)
        if kc is None:
            return None
        if structure.inner == "PI":
            gains["inner_integral_gain"] *= kc
        gains["inner_gain"] = kc
        return gains

    def controller_of(x: np.ndarray) -> LawMatrices | None:
        gains = gains_of(x)
        if gains is None:
            return None
        law = LawMatrices(*icov_matrices(structure, gains))
        return law if sample_time is None else law.discretized(sample_time)

    def vector(gains: dict[str, float]) -> np.ndarray:
        g = dict(gains)
        if ratio is not None and structure.inner == "PI":
            g["inner_integral_gain"] = g["inner_integral_gain"] / g["inner_gain"]
        x = np.log([g[n] for n in free])
        return np.clip(x, [b[0] for b in bounds], [b[1] for b in bounds])

    base = vector(nominal_gains(structure, inductance, capacitance))
    rng = np.random.default_rng(seed)
    starts = [vector(g) for g in initial_gains]
    if n_starts > 0:
        starts.append(base)
        starts += [base + rng.normal(0.0, math.log(10.0), base.size) for _ in range(n_starts - 1)]
    starts = [np.clip(s, [b[0] for b in bounds], [b[1] for b in bounds]) for s in starts]
    result = tune(gp, controller_of, starts, bounds, options)
    if result.objective >= BARRIER:
        raise ValueError(
            f"no stabilizing {structure.label()} controller found from {len(starts)} starts"
        )
    verification = verify_loop(gp, controller_of(result.x), norm_rtol)
    polished = False
    options = options or TuningOptions()
    if verification.stable and not verification.norm_agrees and options.polish_evaluations:
        # AB13DD missed a peak the sweep found: the search may have used AB13DD's blind spot,
        # so it goes on from there with the conservative norm of both methods.
        polish = TuningOptions(
            max_evaluations=options.polish_evaluations,
            initial_step=0.2,
            restart_step=0.05,
            both_methods=True,
        )
        polished_result = tune(gp, controller_of, [result.x], bounds, polish)
        candidate = verify_loop(gp, controller_of(polished_result.x), norm_rtol)
        if candidate.stable and candidate.gamma < verification.gamma:
            result, verification, polished = polished_result, candidate, True
    gains = gains_of(result.x)
    controller = icov_controller(structure, gains, control_input)
    closed_controller = icov_controller(structure, gains, control_input, sample_time)
    reading = analyze_icov(controller, inductance, resistance, capacitance)
    at_bounds = tuple(
        n
        for n in names
        if min(abs(math.log(gains[n] / b)) for b in GAIN_BOUNDS[n]) < math.log(1.01)
    )
    return StructuredDesign(
        structure=structure,
        gains={n: float(gains[n]) for n in names},
        controller=controller,
        closed=lower_lft(gp, closed_controller),
        verification=verification,
        gamma=verification.gamma,
        omega_i=float(reading.omega_i),
        omega_v=float(reading.omega_v),
        ratio_target=ratio,
        at_bounds=at_bounds,
        polished=polished,
        tuning=result,
    )
