"""Bit-identical snapshot of the shipped experiments' in-process runs and of Table II.

``snapshot_runs.py DIR`` runs every shipped experiment through
:func:`scenario_runner.closed_loop.simulate` (the design from ``design_controller``, as the
tests do), plus the switched variants of ``grid_forming_case_iv`` and ``lcl_grid_following``,
and saves every recorded array as ``.npy`` (the samples, the column names, a switched plant's
waveform), ``table2``'s output and the report folder of the ``grid_forming_case_iv`` run
(``report/``, from :func:`scenario_runner.report.write_report`) in DIR.
``snapshot_runs.py --compare DIR_A DIR_B`` says per file whether the bytes are identical;
exit code 1 if any file differs or is missing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

SWITCHED = ("grid_forming_case_iv", "lcl_grid_following")


def snapshot(directory: Path) -> None:
    """Write the runs' arrays and Table II's files into `directory`."""
    from hinf_controller.design import design_controller
    from scenario_runner import table2
    from scenario_runner.closed_loop import simulate
    from scenario_runner.experiment import experiment_names, load_experiment
    from scenario_runner.outcome import FINISHED, TRIPPED, RunOutcome
    from scenario_runner.report import write_report

    directory.mkdir(parents=True, exist_ok=True)
    runs = [(name, load_experiment(name)) for name in experiment_names()]
    runs += [
        (f"{name}_switched", load_experiment(name).with_implementation(implementation="switched"))
        for name in SWITCHED
    ]
    for label, experiment in runs:
        design = design_controller(experiment.controller)
        recording = simulate(experiment, design)
        np.save(directory / f"{label}.data.npy", recording.data)
        np.save(directory / f"{label}.names.npy", np.array(recording.names))
        np.save(directory / f"{label}.trip.npy", np.array(str(recording.trip_reason)))
        if getattr(recording.plant, "record_waveform", False):
            times, values = recording.plant.waveform()
            np.save(directory / f"{label}.waveform_times.npy", times)
            np.save(directory / f"{label}.waveform_values.npy", values)
        print(f"{label}: {recording.data.shape[0]} samples", file=sys.stderr)
        if label == "grid_forming_case_iv":
            status = TRIPPED if recording.trip_reason else FINISHED
            outcome = RunOutcome(
                status, reason=recording.trip_reason or "", design=design.summary()
            )
            write_report(directory / "report", experiment, recording, outcome)
    table2.main(["--output", str(directory / "table2")])


def compare(first: Path, second: Path) -> int:
    """Print per file ``identical``, ``DIFFERENT`` or ``missing``; 1 if any is not identical."""
    names = sorted(
        {p.relative_to(first) for p in first.rglob("*") if p.is_file()}
        | {p.relative_to(second) for p in second.rglob("*") if p.is_file()}
    )
    bad = 0
    for name in names:
        a, b = first / name, second / name
        if not (a.is_file() and b.is_file()):
            verdict = "missing in " + (str(second) if a.is_file() else str(first))
        else:
            verdict = "identical" if a.read_bytes() == b.read_bytes() else "DIFFERENT"
        bad += verdict != "identical"
        print(f"{verdict:>12}  {name}")
    print(f"{len(names) - bad} of {len(names)} files identical")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory", nargs="?", type=Path, help="write the snapshot here")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("DIR_A", "DIR_B"))
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if args.directory is None:
        parser.error("give DIR or --compare DIR_A DIR_B")
    snapshot(args.directory)
    return 0


if __name__ == "__main__":
    sys.exit(main())
