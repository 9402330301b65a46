"""Notes added to a written report by a process other than the one that wrote it.

``run_experiment`` adds what it knows and the scenario does not (a node's process that died,
where the processes ran); it imports this module, not :mod:`scenario_runner.report`, whose
imports (the simulation, python-control's users) would cost the command's exit a few
seconds.
"""

from __future__ import annotations

import json
from pathlib import Path


def add_note(directory: str | Path, note: str) -> None:
    """Add a note to a written report (``notes`` in metrics.json, a line in summary.md and
    report.md).

    For what the process that ran the scenario knows and the scenario does not, e.g. that
    another node's process exited early.
    """
    folder = Path(directory)
    metrics_path = folder / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    metrics.setdefault("notes", []).append(note)
    metrics_path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    for page in (folder / "summary.md", folder / "report.md"):
        if page.is_file():
            page.write_text(page.read_text().rstrip("\n") + f"\n\nNote: {note}\n")


def note_dead_process(directory: str | Path, death: str) -> None:
    """Name a node process that died during the run (``dead_processes`` in metrics.json, a
    line in summary.md and report.md)."""
    metrics_path = Path(directory) / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    if death in metrics.get("dead_processes", []):
        return
    metrics.setdefault("dead_processes", []).append(death)
    metrics_path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    add_note(directory, f"process died: {death}")
