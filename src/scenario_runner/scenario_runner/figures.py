"""Figures of a run and of its controller design (matplotlib, no display needed).

Each function draws one figure, saves it as PNG and returns the :class:`matplotlib.figure.Figure`
(closed, so nothing accumulates), so tests can check what it contains. Frequency responses are
evaluated with :func:`hinf_controller.norms.frequency_response_lu`, which stays accurate on the
stiff H-infinity controllers where python-control's Hessenberg evaluation does not.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or over ssh

import control as ct  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.ticker import NullLocator  # noqa: E402

from hinf_controller.design import ControllerDesign  # noqa: E402
from hinf_controller.discrete_synthesis import discrete_generalized_plant  # noqa: E402
from hinf_controller.generalized_plant import (  # noqa: E402
    ProblemWeights,
    build_generalized_plant,
)
from hinf_controller.norms import frequency_response_lu  # noqa: E402
from hinf_controller.synthesis import closed_loop  # noqa: E402
from hinf_controller.weights import parse_weight  # noqa: E402
from scenario_runner.closed_loop import Recording  # noqa: E402
from scenario_runner.experiment import Experiment  # noqa: E402

FREQUENCIES = np.logspace(0, 7, 1400)
#: The grid lines' opacity.
GRID_ALPHA = 0.3


#: Margins of every figure, in inches: room for the tick labels and axis labels (left,
#: bottom), a title or suptitle (top), and between stacked axes a title plus x tick labels
#: (``gap``; ``shared_gap`` when the axes share x and only the lowest has tick labels).
#: Fixed margins instead of ``tight_layout``, which draws every figure once more to measure it
#: (1.2 s of the 2.8 s a report's design figures took).
MARGINS_IN = {"left": 0.95, "right": 0.2, "bottom": 0.6, "top": 0.5, "gap": 0.65, "shared_gap": 0.4}


def _minor_log_grid(axis) -> None:
    """The minor grid of a log x axis as one line collection, without minor ticks.

    Matplotlib makes each minor tick an object of its own (a tick line and a label each):
    seven decades of them cost 40 % of a Bode figure's drawing. The lines drawn here are the
    minor grid those ticks drew (at 2..9 times each power of ten, in the grid's style).
    """
    low, high = axis.get_xlim()
    decades = range(math.floor(math.log10(low)), math.ceil(math.log10(high)))
    lines = [
        [(x, 0.0), (x, 1.0)]
        for x in (m * 10.0**k for k in decades for m in range(2, 10))
        if low < x < high
    ]
    axis.xaxis.set_minor_locator(NullLocator())
    grid = {
        "colors": matplotlib.rcParams["grid.color"],
        "linewidths": matplotlib.rcParams["grid.linewidth"],
        "alpha": GRID_ALPHA,
    }
    # x in data, y in axes coordinates: from the bottom to the top whatever the y limits.
    collection = LineCollection(lines, transform=axis.get_xaxis_transform(), zorder=0.5, **grid)
    axis.add_collection(collection, autolim=False)


def _save(figure, path: Path):
    for axis in figure.axes:
        if axis.get_xscale() == "log":
            _minor_log_grid(axis)
    width, height = figure.get_size_inches()
    axes = figure.axes
    rows = axes[0].get_subplotspec().get_gridspec().nrows if axes else 1
    shared = len(axes) > 1 and axes[0].get_shared_x_axes().joined(axes[0], axes[-1])
    gap = MARGINS_IN["shared_gap" if shared else "gap"]
    top = height - MARGINS_IN["top"]
    bottom = MARGINS_IN["bottom"]
    axis_height = (top - bottom - (rows - 1) * gap) / rows
    figure.subplots_adjust(
        left=MARGINS_IN["left"] / width,
        right=1 - MARGINS_IN["right"] / width,
        bottom=bottom / height,
        top=top / height,
        hspace=gap / axis_height,
    )
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return figure


def _magnitude_db(sys, frequencies=FREQUENCIES) -> np.ndarray:
    response = frequency_response_lu(sys, frequencies)[:, 0, 0]
    return 20 * np.log10(np.maximum(np.abs(response), 1e-300))


def _mark_steps(axis, experiment: Experiment):
    for start, label in experiment.boundaries()[1:]:
        axis.axvline(start, color="0.5", linestyle=":", linewidth=1)
        axis.annotate(
            label,
            (start, 1),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
            va="top",
            ha="right",
            color="0.3",
        )


def plot_time_response(recording: Recording, experiment: Experiment, path: Path):
    """Reference and output, control, disturbance, and a zoom on the final error.

    Parameters
    ----------
    recording : Recording
    experiment : Experiment
    path : Path
        PNG file to write.
    """
    t = recording.time
    reference = recording.column(experiment.reference)
    output = recording.column(experiment.output)
    model = experiment.controller.plant_model()
    control = model.control_inputs[0]
    disturbance = model.exogenous_inputs[1]
    figure, axes = plt.subplots(4, 1, figsize=(9, 10))
    axes[0].plot(t, reference, label=f"{experiment.reference} (reference)", linewidth=1)
    axes[0].plot(t, output, label=f"{experiment.output} (measured)", linewidth=1, alpha=0.8)
    axes[0].set_ylabel("A" if experiment.output.startswith("i") else "V")
    axes[0].set_title(f"{experiment.name}: tracking")
    axes[1].plot(t, recording.column(f"command_{control}"), label=f"{control} command", linewidth=1)
    axes[1].set_ylabel("V")
    axes[1].set_title("control")
    axes[2].plot(t, recording.column(disturbance), label=disturbance, linewidth=1)
    axes[2].set_title("disturbance")
    # Zoom: the last grid cycles (AC) or last 10 % (DC) of the run.
    if experiment.frequency_hz > 0:
        span = 3 / experiment.frequency_hz
    else:
        span = 0.1 * (t[-1] - t[0])
    tail = t >= t[-1] - span
    axes[3].plot(
        t[tail],
        (reference - output)[tail],
        label=f"{experiment.reference} - {experiment.output}",
        linewidth=1,
    )
    axes[3].set_title("steady-state error (end of run)")
    axes[3].set_xlabel("time (s)")
    for axis in axes[:3]:
        _mark_steps(axis, experiment)
    for axis in axes:
        axis.legend(loc="upper right", fontsize=8)
        axis.grid(True, alpha=GRID_ALPHA)
    if recording.trip_reason:
        figure.suptitle(f"TRIPPED: {recording.trip_reason}", color="red")
    return _save(figure, path)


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
    return _save(figure, path)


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
    return _save(figure, path)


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
    return _save(figure, path)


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
    return _save(figure, path)


def plot_comparison(recordings: dict[str, Recording], experiment: Experiment, path: Path):
    """Several controllers' runs of the same timeline on one axis (the paper's PI vs H-inf)."""
    figure, (tracking, control) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    first = next(iter(recordings.values()))
    tracking.plot(
        first.time,
        first.column(experiment.reference),
        "k:",
        linewidth=1,
        label=f"{experiment.reference} (reference)",
    )
    model = experiment.controller.plant_model()
    command = f"command_{model.control_inputs[0]}"
    for label, recording in recordings.items():
        tracking.plot(recording.time, recording.column(experiment.output), linewidth=1, label=label)
        control.plot(recording.time, recording.column(command), linewidth=1, label=label)
    tracking.set_ylabel(experiment.output)
    tracking.set_title("controllers compared on the same timeline")
    control.set_ylabel(command)
    control.set_xlabel("time (s)")
    for axis in (tracking, control):
        _mark_steps(axis, experiment)
        axis.legend(fontsize=8)
        axis.grid(True, alpha=GRID_ALPHA)
    return _save(figure, path)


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
