"""Figures of a run in time (matplotlib, no display needed; no python-control).

Each function draws one figure, saves it as PNG and returns the :class:`matplotlib.figure.Figure`
(closed, so nothing accumulates), so tests can check what it contains. The figures of a
controller design, and the layout they share with these (:func:`save_figure`), are in
:mod:`scenario_runner.figures`; this module loads no python-control, so that a report child
that only draws the time response starts in a fraction of the time.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI or over ssh

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.ticker import FuncFormatter, NullLocator  # noqa: E402

from scenario_runner.closed_loop import Recording  # noqa: E402
from scenario_runner.experiment import Experiment  # noqa: E402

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


_SUPERSCRIPTS = str.maketrans(
    "-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079"
)


def power_of_ten_label(value: float, position=None) -> str:
    """A log axis's tick label as plain text: ``10`` and a superscript exponent at a power of
    ten, the value otherwise.

    Matplotlib's log labels are mathtext (``$\\mathdefault{10^{3}}$``): parsing them took
    0.2-0.3 s of the CPU of a report's design figures. These are the same labels in
    Unicode superscripts, which the default font has.

    Examples
    --------
    >>> power_of_ten_label(1000.0), power_of_ten_label(0.01), power_of_ten_label(2e3)
    ('10³', '10⁻²', '2000')
    """
    if not value > 0:
        return ""
    exponent = round(math.log10(value))
    if math.isclose(value, 10.0**exponent, rel_tol=1e-9):
        return "10" + str(exponent).translate(_SUPERSCRIPTS)
    return f"{value:g}"


def save_figure(figure, path: Path):
    """Lay `figure` out with :data:`MARGINS_IN` (the minor grid of its log axes drawn, their
    labels as :func:`power_of_ten_label`), write it to `path` at 110 dpi and close it;
    returns it."""
    for axis in figure.axes:
        if axis.get_xscale() == "log":
            _minor_log_grid(axis)
            axis.xaxis.set_major_formatter(FuncFormatter(power_of_ten_label))
        if axis.get_yscale() == "log":
            axis.yaxis.set_major_formatter(FuncFormatter(power_of_ten_label))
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
    return save_figure(figure, path)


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
    return save_figure(figure, path)
