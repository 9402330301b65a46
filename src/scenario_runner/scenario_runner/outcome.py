"""How a run ended: its status, the exit code it gives, and what is known about it.

Apart from the report (:mod:`scenario_runner.report`), which needs matplotlib, so that a command
can refuse an experiment file and say so before it loads anything heavy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Outcomes of a run.
FINISHED, TRIPPED, FAILED = "finished", "tripped", "failed"
#: The timeline ran to its end, but sample anomalies were counted (refused messages, rows
#: missing): not a clean run.
ANOMALOUS = "finished_with_anomalies"
#: Exit codes of ``run_experiment`` and ``scenario_node`` by outcome (README, "What a run
#: guarantees"); 2 is a usage error or an invalid experiment file, 5 a scenario process that
#: died (the report written by run_experiment from its spool), 130 an interrupted command.
EXIT_CODES = {FINISHED: 0, TRIPPED: 1, ANOMALOUS: 3, FAILED: 4}
EXIT_USAGE, EXIT_SCENARIO_DIED, EXIT_INTERRUPTED = 2, 5, 130
#: The file the scenario node writes in the report folder once it needs nothing more from the
#: plant and the controller (the run's rows and the controller's counters are in):
#: ``run_experiment`` then stops those two while the report is made.
NODES_DONE_NAME = "record.spool.nodes_done"


@dataclass
class RunOutcome:
    """How a run ended, and what is known about it.

    Attributes
    ----------
    status : str
        ``finished`` (the timeline ran to its end, no anomaly), ``finished_with_anomalies``
        (it ran to its end, but messages were refused or rows are missing), ``tripped`` (the
        plant's protection or a missing controller stopped it) or ``failed`` (the run could
        not be made: a refused parameter, a failed synthesis, a timeout, a dead process).
    reason : str
        Why it tripped or failed ("" when finished).
    run_id : str
    design : dict or None
        The controller's design summary (the synthesize service's answer).
    anomalies : dict
        Sample anomalies: the plant's counters (duplicate, future, mislabelled controls), the
        recorder's (missing, duplicate, mislabelled rows), and the diagnostics' warnings.
    diagnostics : list of dict
        Warnings and errors published on /diagnostics during the run.
    wall_time : dict
        Seconds spent on each phase (``parameters``, ``synthesis``, ``run``, ``total``), and
        ``samples_per_second`` (rows per wall second between the first and the last row,
        on the plant's clock), ``samples_per_second_median_period`` (the inverse of the
        median time between rows) and ``cpu_per_sample`` (CPU seconds of the plant's executor
        thread per row; composed, every node's callbacks run on it).
    end_sample : int or None
        The last sample the plant reported (event ``sample``).
    deadlines : dict or None
        Free-running runs: the deadline policy, the controls that missed their deadline and
        the worst lateness (wall s).
    dead_processes : list of str
        Node processes that died during the run (filled by run_experiment).
    retransmissions : dict
        Over the topics: measurements the plant sent again because their control
        was late (``plant_resent_measurements``), second answers to them it ignored
        (``plant_repeated_controls``) and the controller's repeated answers
        (``controller_repeated_answers``). Not anomalies: the run's samples are the same.
    """

    status: str
    reason: str = ""
    run_id: str = ""
    design: dict | None = None
    anomalies: dict = field(default_factory=dict)
    diagnostics: list = field(default_factory=list)
    wall_time: dict = field(default_factory=dict)
    end_sample: int | None = None
    deadlines: dict | None = None
    dead_processes: list = field(default_factory=list)
    retransmissions: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        """The process exit code for this outcome (`EXIT_CODES`)."""
        return EXIT_CODES[self.status]
