"""The paper's PI against H-infinity figure: the three DC L-filter controllers on one timeline.

Command ``compare_dc [--output DIR]`` runs ``dc_l_filter_pi``, ``dc_l_filter_hinf_first_order``
and ``dc_l_filter_hinf_second_order`` in process (:func:`scenario_runner.closed_loop.simulate`,
which the ROS runs equal bit for bit) and writes

- ``comparison.png``: all three on one axis (:func:`scenario_runner.run_figures.plot_comparison`);
- ``comparison_zoom.png``: a zoom on every step (the reference step and the grid-voltage
  disturbance), long enough to show the slowest controller's recovery;
- ``comparison_error.png``: the tracking error over the last 10 % of each segment, where the
  steady-state error is measured;
- ``comparison.md``: a table per controller (steady-state error after each step, rise time,
  overshoot, settling and recovery times, peak error).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from hinf_controller.design import design_controller_guarded  # noqa: E402
from scenario_runner import run_figures  # noqa: E402
from scenario_runner.closed_loop import Recording, simulate  # noqa: E402
from scenario_runner.experiment import (  # noqa: E402
    Experiment,
    experiment_from_mapping,
    load_experiment,
)
from scenario_runner.metrics import run_segments  # noqa: E402

DC_EXPERIMENTS = {
    "PI (inverse-based)": "dc_l_filter_pi",
    "H-inf, first-order Ws1": "dc_l_filter_hinf_first_order",
    "H-inf, second-order Ws1": "dc_l_filter_hinf_second_order",
}


@dataclass
class Comparison:
    """What :func:`compare_dc` ran and measured.

    Attributes
    ----------
    experiments, recordings : dict
        By controller label.
    rows : dict
        Controller label -> segment metrics (dicts, with ``rise_time``).
    files : list of Path
        Written files.
    """

    experiments: dict[str, Experiment]
    recordings: dict[str, Recording]
    rows: dict[str, list[dict]]
    files: list[Path]


def _experiment(source) -> Experiment:
    if isinstance(source, Experiment):
        return source
    if isinstance(source, dict):
        return experiment_from_mapping(source, str(source.get("name", "<mapping>")))
    return load_experiment(source)


def compare_dc(sources: dict | None = None, output: str | Path = "comparison") -> Comparison:
    """Run the controllers on their (shared) timeline and write the comparison.

    Parameters
    ----------
    sources : dict, optional
        Controller label -> experiment (an :class:`Experiment`, a mapping like an experiment
        file's content, a shipped name or a YAML path). Default: :data:`DC_EXPERIMENTS`.
    output : str or Path
        Folder to write into (created).

    Raises
    ------
    ValueError
        When the experiments do not share a timeline, reference and output.
    """
    folder = Path(output)
    folder.mkdir(parents=True, exist_ok=True)
    experiments = {k: _experiment(v) for k, v in (sources or DC_EXPERIMENTS).items()}
    first = next(iter(experiments.values()))
    for label, experiment in experiments.items():
        same = (
            experiment.timeline.end_sample == first.timeline.end_sample
            and experiment.boundaries() == first.boundaries()
            and (experiment.reference, experiment.output) == (first.reference, first.output)
        )
        if not same:
            raise ValueError(f"{label}: not the timeline, reference and output of the others")
    recordings, rows = {}, {}
    for label, experiment in experiments.items():
        design = design_controller_guarded(experiment.controller)
        recording = simulate(experiment, design)
        recordings[label], rows[label] = recording, run_segments(experiment, recording)
    files = [
        folder / "comparison.png",
        folder / "comparison_zoom.png",
        folder / "comparison_error.png",
        folder / "comparison.md",
    ]
    run_figures.plot_comparison(recordings, first, files[0])
    plot_step_zooms(recordings, rows, first, files[1])
    plot_steady_state_errors(recordings, first, files[2])
    files[3].write_text(markdown(experiments, recordings, rows))
    return Comparison(experiments, recordings, rows, files)


def _window(rows: dict[str, list[dict]], index: int, start: float, stop: float) -> float:
    """How long after a step to show: 1.5 times the slowest finite recovery (at least 10 ms)."""
    times = [
        r[index]["recovery_time"]
        for r in rows.values()
        if index < len(r) and r[index]["recovery_time"] is not None
    ]
    return min(stop - start, max(0.01, 1.5 * max(times, default=0.0)))


def plot_step_zooms(recordings, rows, experiment: Experiment, path: Path):
    """One panel per step after the first: the output of each controller around it."""
    boundaries = experiment.boundaries()
    end = experiment.timeline.end_sample * experiment.sample_time
    steps = list(enumerate(boundaries))[1:] or list(enumerate(boundaries))
    figure, axes = plt.subplots(len(steps), 1, figsize=(9, 3.5 * len(steps)), squeeze=False)
    for axis, (index, (start, event)) in zip(axes[:, 0], steps, strict=True):
        stop = boundaries[index + 1][0] if index + 1 < len(boundaries) else end
        span = _window(rows, index, start, stop)
        low, high = start - 0.1 * span, start + span
        first = next(iter(recordings.values()))
        mask = (first.time >= low) & (first.time <= high)
        axis.plot(
            first.time[mask],
            first.column(experiment.reference)[mask],
            "k:",
            label=f"{experiment.reference} (reference)",
        )
        for label, recording in recordings.items():
            mask = (recording.time >= low) & (recording.time <= high)
            axis.plot(
                recording.time[mask],
                recording.column(experiment.output)[mask],
                linewidth=1,
                label=label,
            )
        axis.axvline(start, color="0.5", linestyle=":", linewidth=1)
        axis.set_title(f"after {event} at {start:g} s")
        axis.set_ylabel(experiment.output)
        axis.legend(fontsize=8)
        axis.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return figure


def plot_steady_state_errors(recordings, experiment: Experiment, path: Path):
    """The error over the last 10 % of each segment, one panel per segment."""
    boundaries = experiment.boundaries()
    end = experiment.timeline.end_sample * experiment.sample_time
    figure, axes = plt.subplots(
        1, len(boundaries), figsize=(4 * len(boundaries), 3.5), squeeze=False
    )
    for index, (start, event) in enumerate(boundaries):
        axis = axes[0, index]
        stop = boundaries[index + 1][0] if index + 1 < len(boundaries) else end
        low = stop - 0.1 * (stop - start)
        for label, recording in recordings.items():
            t = recording.time
            mask = (t >= low) & (t < stop if index + 1 < len(boundaries) else t <= stop)
            error = recording.column(experiment.reference) - recording.column(experiment.output)
            axis.plot(t[mask], error[mask], linewidth=1, label=label)
        axis.set_title(f"{event}: last 10 %", fontsize=9)
        axis.set_xlabel("time (s)")
        axis.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel(f"{experiment.reference} - {experiment.output}")
    axes[0, 0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return figure


def _number(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}g}"


def markdown(experiments, recordings, rows) -> str:
    """comparison.md: a table per controller."""
    first = next(iter(experiments.values()))
    lines = [
        "# PI against H-infinity: DC current control of the L filter",
        "",
        f"Reference {first.reference}, output {first.output}; settling and recovery bands "
        f"{100 * first.tolerance:g} % of the reference. Steady-state error: mean error over the "
        "last 10 % of the segment. Recovery: until the error stays within the band around its "
        "own final value.",
        "",
        "![comparison](comparison.png)",
        "",
        "![zoom on each step](comparison_zoom.png)",
        "",
        "![steady-state error](comparison_error.png)",
        "",
    ]
    for label, segments in rows.items():
        experiment = experiments[label]
        recording = recordings[label]
        lines += [f"## {label} (`{experiment.name}`, {experiment.controller.law})", ""]
        if recording.trip_reason:
            lines += [f"**Tripped**: {recording.trip_reason}", ""]
        lines += [
            "| step at (s) | event | steady-state error | rise time (s) | overshoot | "
            "settling (s) | recovery (s) | peak error |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m in segments:
            overshoot = m["overshoot"]
            lines.append(
                f"| {_number(m['start'])} | {m['event']} | {_number(m['steady_state_error'])} | "
                f"{_number(m['rise_time'])} | "
                f"{'n/a' if overshoot is None else f'{100 * overshoot:.3g} %'} | "
                f"{_number(m['settling_time'])} | {_number(m['recovery_time'])} | "
                f"{_number(m['peak_error'])} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``compare_dc [--output DIR]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=Path("comparison"), help="folder")
    args = parser.parse_args(argv)
    result = compare_dc(output=args.output)
    print((args.output / "comparison.md").read_text())
    print("written: " + ", ".join(str(p) for p in result.files), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
