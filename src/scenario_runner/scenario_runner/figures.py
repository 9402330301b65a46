"""Figures of a controller design (matplotlib, no display needed).

Each function draws one figure, saves it as PNG and returns the :class:`matplotlib.figure.Figure`
(closed, so nothing accumulates), so tests can check what it contains. Frequency responses are
evaluated with :func:`hinf_controller.norms.frequency_response_lu`, which stays accurate on the
stiff H-infinity controllers where python-control's Hessenberg evaluation does not. The
figures of a run in time, and the layout every figure shares, are in
:mod:`scenario_runner.run_figures`.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or over ssh

import control as ct  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hinf_controller.design import ControllerDesign  # noqa: E402
from hinf_controller.discrete_synthesis import discrete_generalized_plant  # noqa: E402
from hinf_controller.generalized_plant import (  # noqa: E402
    ProblemWeights,
    build_generalized_plant,
)
from hinf_controller.norms import frequency_response_lu  # noqa: E402
from hinf_controller.synthesis import closed_loop  # noqa: E402
from hinf_controller.weights import parse_weight  # noqa: E402
from scenario_runner.run_figures import GRID_ALPHA, save_figure  # noqa: E402

FREQUENCIES = np.logspace(0, 7, 1400)


def _magnitude_db(sys, frequencies=FREQUENCIES) -> np.ndarray:
    response = frequency_response_lu(sys, frequencies)[:, 0, 0]
    return 20 * np.log10(np.maximum(np.abs(response), 1e-300))


def _frequencies(sys) -> np.ndarray:
    """The figures' grid; for a sampled system only below its Nyquist frequency."""
    if sys.dt:
        return FREQUENCIES[FREQUENCIES < np.pi / sys.dt]
    return FREQUENCIES


def _roles(weights: ProblemWeights) -> list[tuple[str, object]]:
    roles = [
        ("sensitivity", weights.sensitivity),
        ("control", weights.control),
        ("disturbance", weights.disturbance),
    ]
    if weights.uncertainty is not None:
        roles.append(("uncertainty", weights.uncertainty))
    return roles


def plot_weights(weights: ProblemWeights, path: Path):
    """Magnitude of the weights over frequency (the continuous ones a user typed)."""
    figure, axis = plt.subplots(figsize=(8, 4.5))
    for role, weight in _roles(weights):
        axis.semilogx(FREQUENCIES, _magnitude_db(ct.ss(weight.tf)), label=f"{weight.name} ({role})")
    axis.set_xlabel("frequency (rad/s)")
    axis.set_ylabel("magnitude (dB)")
    axis.set_title("weighting functions")
    axis.legend()
    axis.grid(True, alpha=GRID_ALPHA)
    return save_figure(figure, path)


def plot_controller_channels(design: ControllerDesign, path: Path):
    """Bode plot of the controller's channels; for grid-forming ``K1, K2, K3`` and ``-K3``.

    A discrete-time synthesis has no continuous controller: its sampled one is drawn at
    ``z = exp(j omega T)`` up to the Nyquist frequency.
    """
    controller = design.continuous if design.continuous is not None else design.discrete
    frequencies = _frequencies(controller)
    response = frequency_response_lu(controller, frequencies)
    figure, (magnitude, phase) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    channels = [
        (f"K{j + 1} ({name})", response[:, 0, j]) for j, name in enumerate(controller.input_labels)
    ]
    if controller.ninputs == 3:
        channels.append(("-K3", -response[:, 0, 2]))
    for label, values in channels:
        magnitude.semilogx(frequencies, 20 * np.log10(np.abs(values) + 1e-300), label=label)
        phase.semilogx(frequencies, np.degrees(np.angle(values)), label=label)
    magnitude.set_ylabel("magnitude (dB)")
    sampled = f", sampled at {1 / controller.dt:.4g} Hz" if controller.dt else ""
    magnitude.set_title(
        f"controller channels ({design.config.law}, order {controller.nstates}{sampled})"
    )
    phase.set_ylabel("phase (deg)")
    phase.set_xlabel("frequency (rad/s)")
    for axis in (magnitude, phase):
        axis.legend(fontsize=8)
        axis.grid(True, alpha=GRID_ALPHA)
    return save_figure(figure, path)


def plot_loops(design: ControllerDesign, path: Path):
    """Loop gains ``l_i``, ``l_v`` and closed loops ``l/(1+l)`` with the bandwidths marked."""
    icov = design.icov
    if icov is None:
        raise ValueError("loop plots need the ICOV analysis of a grid-forming controller")
    w = icov.frequencies
    figure, (open_axis, closed_axis) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for label, loop, bandwidth in (
        ("l_i (inner, current)", icov.inner_loop, icov.omega_i),
        ("l_v (outer, voltage)", icov.outer_loop, icov.omega_v),
    ):
        open_axis.semilogx(w, 20 * np.log10(np.abs(loop) + 1e-300), label=label)
        closed = np.abs(loop / (1 + loop))
        (line,) = closed_axis.semilogx(
            w, 20 * np.log10(closed + 1e-300), label=f"{label.split()[0]}/(1+{label.split()[0]})"
        )
        if math.isfinite(bandwidth):
            closed_axis.axvline(
                bandwidth,
                color=line.get_color(),
                linestyle="--",
                label=f"{'omega_i' if 'inner' in label else 'omega_v'} = {bandwidth:.4g} rad/s",
            )
    closed_axis.axhline(-3, color="0.5", linewidth=0.8)
    open_axis.set_ylabel("loop gain (dB)")
    open_axis.set_title(f"ICOV loops: omega_i/omega_v = {icov.ratio:.3g}")
    closed_axis.set_ylabel("closed loop (dB)")
    closed_axis.set_xlabel("frequency (rad/s)")
    closed_axis.set_ylim(-60, 20)
    for axis in (open_axis, closed_axis):
        axis.legend(fontsize=8)
        axis.grid(True, alpha=GRID_ALPHA)
    return save_figure(figure, path)


def achieved_maps(design: ControllerDesign) -> dict[str, np.ndarray]:
    """Magnitudes of ``S`` (r to e), ``KS`` (r to v_inv) and the disturbance map (d to e).

    The controller closes the loop around the plant with unit weights, so the maps are the
    unweighted closed-loop transfer functions. A discrete-time synthesis's maps are those of
    its own sampled loop (ZOH plant, computation delay), on :func:`_frequencies`, with
    ``T_i`` (the uncertainty input to the command) as well when it has ``Wdel``.
    """
    config = design.config
    if design.continuous is None:
        unit = config.replace(
            sensitivity_weight="1",
            control_weight="1",
            disturbance_weight="1",
            uncertainty_weight="1" if config.uncertainty_weight else "",
        )
        gp = discrete_generalized_plant(unit)
        cl = closed_loop(gp, design.synthesis.controller)
    else:
        one = parse_weight("1", "1")
        gp = build_generalized_plant(config.plant_model(), ProblemWeights(one, one, one), 0.0)
        cl = closed_loop(gp, design.continuous)
    response = np.abs(frequency_response_lu(cl, _frequencies(cl)))
    maps = {"S": response[:, 0, 0], "KS": response[:, 1, 0], "disturbance": response[:, 0, 1]}
    if "w_del" in gp.exogenous:
        maps["T_i"] = response[:, gp.regulated.index("z_del"), gp.exogenous.index("w_del")]
    return maps


def _weight_magnitude(weight, sample_time: float | None, frequencies) -> np.ndarray:
    # A discrete synthesis bounds the Tustin-discretized weight (discrete_generalized_plant).
    sys = ct.ss(weight.tf)
    if sample_time:
        sys = ct.c2d(sys, sample_time, "tustin")
    return np.abs(frequency_response_lu(sys, frequencies)[:, 0, 0])


def plot_specification(design: ControllerDesign, path: Path):
    """The achieved maps against ``gamma/|W|``: where each weight binds."""
    if design.synthesis is None:
        raise ValueError("a specification plot needs an H-infinity design")
    gamma = design.synthesis.gamma
    weights = design.synthesis.generalized_plant.weights
    sample_time = design.discrete.dt if design.continuous is None else None
    maps = achieved_maps(design)
    frequencies = FREQUENCIES[: len(maps["S"])]

    def db(values):
        return 20 * np.log10(np.maximum(values, 1e-300))

    ws, wu, wd = (
        _weight_magnitude(w, sample_time, frequencies)
        for w in (weights.sensitivity, weights.control, weights.disturbance)
    )
    panels = [
        ("S", gamma / ws, "gamma/|Ws|"),
        ("KS", gamma / wu, "gamma/|Wu|"),
        ("disturbance", gamma / (ws * wd), "gamma/(|Ws||Wd|)"),
    ]
    if "T_i" in maps:
        wdel = _weight_magnitude(weights.uncertainty, sample_time, frequencies)
        panels.append(("T_i", gamma / wdel, "gamma/|Wdel|"))
    figure, axes = plt.subplots(len(panels), 1, figsize=(8, 3.4 * len(panels)), sharex=True)
    for axis, (name, bound, label) in zip(axes, panels, strict=True):
        axis.semilogx(frequencies, db(maps[name]), label=f"|{name}| achieved")
        axis.semilogx(frequencies, db(bound), "--", label=label)
        axis.set_ylabel("dB")
        axis.legend(fontsize=8)
        axis.grid(True, alpha=GRID_ALPHA)
    sampled = "; sampled loop, to Nyquist" if sample_time else ""
    axes[0].set_title(f"specification: achieved maps, gamma/|W| (gamma = {gamma:.4g}{sampled})")
    axes[-1].set_xlabel("frequency (rad/s)")
    return save_figure(figure, path)


def design_figures(design: ControllerDesign, directory: Path) -> list[Path]:
    """Every design figure that applies to a design; returns the files written."""
    written = []
    if design.synthesis is not None:
        plot_weights(design.synthesis.generalized_plant.weights, directory / "weights.png")
        plot_specification(design, directory / "specification.png")
        written += [directory / "weights.png", directory / "specification.png"]
    plot_controller_channels(design, directory / "controller.png")
    written.append(directory / "controller.png")
    if design.icov is not None:
        plot_loops(design, directory / "loops.png")
        written.append(directory / "loops.png")
    return written
