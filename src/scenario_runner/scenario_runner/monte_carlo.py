"""Monte Carlo runs over the controller's operating set: the experiment run with drawn plants.

:func:`draw_samples` draws N plant parameter sets from the controller's
:class:`hinf_controller.operating_set.OperatingSet` (each normalized ``delta`` uniform in
[-1, 1], the delay uniform over the set's delays; seeded: the same seed gives the same draws).
:func:`run_monte_carlo` runs the experiment in process against each of them with the
**nominal** design's discrete controller (the controller does not know the plant moved), on the
dask sweep engine (:class:`scenario_runner.sweep.Sweep`), and :func:`summarize` gives the
distributions of settling time, peak error and output THD, and the trip rate: a run that
tripped, or whose error still grows at the end, counts as a trip, with its reason.

A draw enters a run as plant-parameter steps at t = 0 (:func:`sample_content`: the timeline's
``{time: 0, parameter, value}`` events, :mod:`inverter_plant.parameter_events`), the plant and
controller sections left at their nominal values. So the run in process and the run through
the ROS nodes (:func:`ros_reruns`) are the same experiment file: the controller node designs
the nominal controller from it, the plant node steps to the drawn plant at sample 0 (from a
zero state, the same as starting there), and a load conductance of 0 is an exact open circuit.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "draw_samples",
    "run_sample",
    "run_monte_carlo",
    "summarize",
    "severity_order",
    "choose_reruns",
    "sample_content",
    "sample_experiment",
    "ros_reruns",
    "figure",
    "markdown_section",
]

#: What a run's record keeps of its draw.
DRAW_KEYS = ("index", "delta", "values", "delay_samples")
#: Wall seconds one re-run through the ROS nodes may take (start-up, synthesis, the run).
ROS_RUN_TIMEOUT = 600.0

#: THD below this is the round-off of a linear averaged run, not distortion.
ROUND_OFF_THD = 1e-9

#: A run "diverges" when its error RMS over the last grid cycle exceeds the cycle before's
#: by this factor and the last segment never settled.
GROWTH_FACTOR = 1.0


def draw_samples(config, n_runs: int, seed: int) -> list[dict]:
    """N seeded draws from a controller's operating set.

    Parameters
    ----------
    config : hinf_controller.config.ControllerConfig
        Its plant kind, nominal plant values and operating set.
    n_runs : int
    seed : int

    Returns
    -------
    list of dict
        ``index``, ``delta`` (normalized values), ``values`` (the plant values the run steps
        to at t = 0: the uncertain parameters', and a fixed load conductance when the set's
        load range is one value) and ``delay_samples``.

    Raises
    ------
    ValueError
        For a negative N.
    """
    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or n_runs < 0:
        raise ValueError(f"the number of runs must be an integer >= 0, got {n_runs!r}")
    operating_set = config.operating_set
    nominal = config.parameters
    uncertain = operating_set.uncertain_parameters(config.plant, nominal)
    delays = operating_set.delays
    generator = np.random.default_rng(seed)
    deltas = generator.uniform(-1.0, 1.0, size=(n_runs, len(uncertain)))
    delay_draws = generator.integers(0, len(delays), size=n_runs)
    fixed_load = operating_set.fixed_load_conductance(config.plant)
    samples = []
    for index in range(n_runs):
        values = {p.name: p.value(float(d)) for p, d in zip(uncertain, deltas[index], strict=True)}
        if fixed_load is not None:
            values["load_conductance"] = fixed_load
        samples.append(
            {
                "index": index,
                "delta": [float(d) for d in deltas[index]],
                "values": values,
                "delay_samples": int(delays[delay_draws[index]]),
            }
        )
    return samples


@functools.lru_cache(maxsize=4)
def _file_content(path: str) -> dict:
    import yaml

    return yaml.safe_load(Path(path).read_text())


def sample_content(experiment_path: str | Path, draw: Mapping[str, Any]) -> dict:
    """The experiment file's content for one draw: the drawn plant as steps at t = 0.

    The plant and controller sections stay as in the file (the controller is designed at the
    nominal plant); the timeline gains one ``{time: 0, parameter, value}`` event per drawn
    value, before the file's own events, and the controller's ``computation_delay_samples``
    is the drawn delay (the plant node takes it from there; a design that depends on the
    delay, a discrete-time synthesis, would then be made for it).

    Examples
    --------
    >>> from scenario_runner.experiment import resolve_experiment_path
    >>> path = resolve_experiment_path("grid_forming_case_iv")
    >>> draw = {"index": 7, "values": {"load_conductance": 0.0}, "delay_samples": 1}
    >>> content = sample_content(path, draw)
    >>> content["name"], content["timeline"]["events"][0]
    ('grid_forming_case_iv_mc7', {'time': 0.0, 'parameter': 'load_conductance', 'value': 0.0})
    """
    import copy

    content = copy.deepcopy(_file_content(str(experiment_path)))
    content["name"] = f"{content.get('name', Path(experiment_path).stem)}_mc{draw['index']}"
    steps = [
        {"time": 0.0, "parameter": name, "value": float(value)}
        for name, value in draw["values"].items()
    ]
    timeline = content["timeline"]
    timeline["events"] = [*steps, *(timeline.get("events") or [])]
    content["controller"]["computation_delay_samples"] = int(draw["delay_samples"])
    return content


def sample_experiment(experiment_path: str | Path, draw: Mapping[str, Any]):
    """:func:`sample_content` validated as an :class:`~scenario_runner.experiment.Experiment`."""
    from scenario_runner.experiment import experiment_from_mapping

    return experiment_from_mapping(sample_content(experiment_path, draw), str(experiment_path))


def _cycle_rms(error: np.ndarray, samples_per_cycle: int, cycles_back: int) -> float:
    end = error.size - (cycles_back - 1) * samples_per_cycle
    window = error[max(end - samples_per_cycle, 0) : end]
    return float(np.sqrt(np.mean(window**2))) if window.size else math.nan


class _FixedController:
    """Stands for a design in :func:`scenario_runner.closed_loop.simulate`: one controller."""

    def __init__(self, controller) -> None:
        self._controller = controller

    def discrete_controller(self):
        return self._controller


def _simulate_sample(point: Mapping[str, Any]):
    """``(experiment, recording)`` of one draw's run in process with the point's controller."""
    from hinf_controller.discrete_controller import DiscreteController
    from scenario_runner.closed_loop import simulate

    experiment = sample_experiment(point["experiment"], point)
    k = point["controller"]
    controller = DiscreteController(
        np.array(k["A"], dtype=float).reshape(k["shape"][0], k["shape"][0]),
        np.array(k["B"], dtype=float).reshape(k["shape"][0], k["shape"][1]),
        np.array(k["C"], dtype=float).reshape(k["shape"][2], k["shape"][0]),
        np.array(k["D"], dtype=float).reshape(k["shape"][2], k["shape"][1]),
        input_names=k["inputs"],
        output_names=k["outputs"],
        sample_time=k["dt"],
    )
    return experiment, simulate(experiment, _FixedController(controller))


def run_sample(point: dict, seed: Any = None) -> dict:
    """One Monte Carlo run in process (a :class:`~scenario_runner.sweep.Sweep` evaluation).

    Parameters
    ----------
    point : dict
        ``experiment`` (a file path), ``controller`` (the discrete controller: ``A``, ``B``,
        ``C``, ``D``, ``dt``, ``inputs``, ``outputs``) and one of :func:`draw_samples`' draws.
    seed : ignored
        The draw is in the point.

    Returns
    -------
    dict
        ``status`` ``ok`` (the run finished and settled or decays), ``tripped`` (the
        protection, or a non-finite value) or ``diverged`` (finished with a growing error),
        ``reason``, ``settling_time`` (the longest of the segments, s; None if one never
        settles), ``peak_error`` (V, over the run), ``thd`` (of the output over the last three
        cycles; None when tripped), ``final_error_rms`` and the draw.
    """
    from scenario_runner.metrics import experiment_metrics
    from scenario_runner.power_quality import run_thd

    experiment, recording = _simulate_sample(point)
    draw = {key: point[key] for key in DRAW_KEYS}
    error = recording.column(experiment.reference) - recording.column(experiment.output)
    peak = float(np.max(np.abs(error))) if error.size else math.nan
    if recording.trip_reason is not None:
        return {
            **draw,
            "status": "tripped",
            "reason": recording.trip_reason,
            "trip_time": float(recording.time[-1]) if recording.time.size else 0.0,
            "settling_time": None,
            "peak_error": peak,
            "thd": None,
            "final_error_rms": None,
        }
    segments = experiment_metrics(experiment, recording)
    settling = [s.settling_time for s in segments]
    per_cycle = round(1.0 / (experiment.frequency_hz * experiment.sample_time))
    last, before = _cycle_rms(error, per_cycle, 1), _cycle_rms(error, per_cycle, 2)
    status, reason = "ok", None
    if math.isnan(settling[-1]) and last > GROWTH_FACTOR * before:
        status = "diverged"
        reason = f"error RMS still growing at the end ({before:.4g} -> {last:.4g} V per cycle)"
    try:
        distortion = run_thd(recording, experiment, experiment.output).thd
    except ValueError:
        distortion = None
    return {
        **draw,
        "status": status,
        "reason": reason,
        "trip_time": None,
        "settling_time": None if any(map(math.isnan, settling)) else float(max(settling)),
        "peak_error": peak,
        "thd": None if distortion is None else float(distortion),
        "final_error_rms": last,
    }


def controller_point(discrete) -> dict:
    """The discrete controller as plain lists (picklable, hashable as JSON)."""
    matrices = (discrete.A, discrete.B, discrete.C, discrete.D)
    a, b, c, d = (np.asarray(m, dtype=float) for m in matrices)
    return {
        "A": a.ravel().tolist(),
        "B": b.ravel().tolist(),
        "C": c.ravel().tolist(),
        "D": d.ravel().tolist(),
        "shape": [a.shape[0], b.shape[1], c.shape[0]],
        "dt": float(discrete.dt),
        "inputs": list(discrete.input_labels),
        "outputs": list(discrete.output_labels),
    }


def run_monte_carlo(
    experiment_path: str | Path,
    config,
    discrete,
    n_runs: int,
    seed: int = 0,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeout: float | None = 300.0,
) -> dict:
    """N runs of an experiment over its controller's operating set, on the sweep engine.

    Parameters
    ----------
    experiment_path : str or Path
        The experiment file (workers load it by path).
    config : ControllerConfig
        The experiment's (nominal) controller configuration.
    discrete : control.StateSpace
        The nominal design's discrete controller, run against every drawn plant.
    n_runs, seed : int
    workers, scheduler, timeout
        As for :class:`scenario_runner.sweep.Sweep` (``workers=0``: in this process).

    Returns
    -------
    dict
        ``n_runs``, ``seed``, ``runs`` (one record each, in draw order) and ``summary``
        (:func:`summarize`).
    """
    from scenario_runner.sweep import Sweep

    samples = draw_samples(config, n_runs, seed)
    controller = controller_point(discrete)
    points = [
        {**sample, "experiment": str(experiment_path), "controller": controller}
        for sample in samples
    ]
    with Sweep(workers=workers, scheduler=scheduler, timeout=timeout) as sweep:
        records = sweep.map(run_sample, points, label="Monte Carlo runs")
    runs = []
    for sample, record in zip(samples, records, strict=True):
        record = dict(record)
        record.pop("cached", None)
        if record.get("status") == "failed":  # the call itself failed: counted as a trip
            record = {
                **{k: sample[k] for k in DRAW_KEYS},
                "status": "failed",
                "reason": record.get("reason"),
                "trip_time": None,
                "settling_time": None,
                "peak_error": None,
                "thd": None,
                "final_error_rms": None,
            }
        runs.append(record)
    return {"n_runs": n_runs, "seed": seed, "runs": runs, "summary": summarize(runs)}


def _distribution(values: Sequence[float]) -> dict:
    data = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if data.size == 0:
        return {"count": 0}
    return {
        "count": int(data.size),
        "min": float(data.min()),
        "median": float(np.median(data)),
        "p90": float(np.quantile(data, 0.9)),
        "max": float(data.max()),
        "mean": float(data.mean()),
    }


def summarize(runs: Sequence[dict]) -> dict:
    """Distributions and the trip rate of a set of Monte Carlo records.

    A run that tripped, diverged or failed counts as a trip; settling, peak error and THD are
    taken over the other runs (settling over those whose every segment settled).

    Examples
    --------
    >>> runs = [
    ...     {"status": "ok", "settling_time": 0.01, "peak_error": 5.0, "thd": 0.01},
    ...     {"status": "ok", "settling_time": None, "peak_error": 7.0, "thd": 0.02},
    ...     {"status": "tripped", "reason": "over-current", "peak_error": 90.0},
    ... ]
    >>> s = summarize(runs)
    >>> s["trip_rate"], s["not_settled"], s["peak_error"]["max"]
    (0.3333333333333333, 1, 7.0)
    """
    n = len(runs)
    tripped = [r for r in runs if r.get("status") != "ok"]
    good = [r for r in runs if r.get("status") == "ok"]
    reasons = Counter(_reason_kind(r) for r in tripped)
    return {
        "n_runs": n,
        "trips": len(tripped),
        "trip_rate": len(tripped) / n if n else math.nan,
        "trip_reasons": dict(sorted(reasons.items())),
        "not_settled": sum(1 for r in good if r.get("settling_time") is None),
        "settling_time": _distribution([r.get("settling_time") for r in good]),
        "peak_error": _distribution([r.get("peak_error") for r in good]),
        "thd": _distribution([r.get("thd") for r in good]),
    }


def _reason_kind(record: dict) -> str:
    """A trip's reason without its numbers (``over-current``, ``diverged``...)."""
    if record.get("status") == "diverged":
        return "diverged"
    reason = str(record.get("reason") or record.get("status"))
    return reason.split(":")[0].split(" at ")[0].strip()


def severity_order(runs: Sequence[dict]) -> list[int]:
    """Run indices from the worst: trips first (earliest first), then by peak error."""

    def key(i: int):
        r = runs[i]
        if r.get("status") != "ok":
            time = r.get("trip_time")
            return (0, time if time is not None else math.inf, 0.0)
        peak = r.get("peak_error")
        return (1, 0.0, -(peak if peak is not None else math.inf))

    return sorted(range(len(runs)), key=key)


def choose_reruns(result: dict, count: int) -> list[int]:
    """Which runs to repeat through ROS: the worst (:func:`severity_order`), then others drawn
    with the Monte Carlo's seed (the same seed, the same choice)."""
    runs = result["runs"]
    if count <= 0 or not runs:
        return []
    order = severity_order(runs)
    rest = sorted(order[1:])
    generator = np.random.default_rng(result["seed"])
    extra = generator.choice(rest, size=min(count - 1, len(rest)), replace=False) if rest else []
    return [order[0], *sorted(int(i) for i in extra)]


def ros_reruns(
    experiment_path: str | Path,
    result: dict,
    discrete,
    count: int,
    work_dir: str | Path | None = None,
    env: Mapping[str, str] | None = None,
    timeout: float = ROS_RUN_TIMEOUT,
) -> list[dict]:
    """Repeat some runs through the three ROS node processes (``run_experiment``).

    Each chosen run (:func:`choose_reruns`) becomes an experiment file (:func:`sample_content`:
    the nominal plant and controller sections, the drawn plant as parameter steps at t = 0)
    that ``run_experiment`` runs through the plant, controller and scenario processes. The
    controller node designs the nominal controller from it; its recorded samples are compared
    with the Monte Carlo's own in-process run of that draw (the same file, ``discrete`` the
    nominal controller), run again here to have its samples.

    Parameters
    ----------
    experiment_path : str or Path
    result : dict
        :func:`run_monte_carlo`'s.
    discrete : control.StateSpace
        The nominal design's discrete controller the Monte Carlo ran.
    count : int
    work_dir, env, timeout
        Where the files, logs and reports go; the processes' environment; seconds per run.

    Returns
    -------
    list of dict
        ``index``, ``in_process_status`` (the Monte Carlo record's), ``twin_status`` (its run
        again in process: ``ok`` or ``tripped: reason``), ``ros_status``, ``ros_exit_code``,
        ``samples``, ``equal`` (bit for bit), ``max_abs_difference`` and ``report_dir``.
    """
    import os
    import subprocess
    import sys
    import tempfile

    import yaml

    from scenario_runner.closed_loop import Recording

    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="mc_ros_"))
    work.mkdir(parents=True, exist_ok=True)
    environment = dict(os.environ if env is None else env)
    environment.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    controller = controller_point(discrete)
    entries = []
    for index in choose_reruns(result, count):
        record = result["runs"][index]
        path = work / f"run_{index}.yaml"
        path.write_text(yaml.safe_dump(sample_content(experiment_path, record), sort_keys=False))
        report_dir = work / f"run_{index}"
        command = [sys.executable, "-m", "scenario_runner.run_experiment", str(path)]
        command += ["--report-dir", str(report_dir)]
        entry = {"index": index, "in_process_status": record.get("status"), "report_dir": None}
        with open(work / f"run_{index}.log", "w") as log:
            process = subprocess.Popen(command, env=environment, stdout=log, stderr=log)
            try:
                code = process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                process.kill()  # the command we started, by its handle; it ends its children
                code = process.wait(timeout=30)
                entry["ros_status"] = f"timed out after {timeout:g} s"
        entry["ros_exit_code"] = code
        point = {**record, "experiment": str(experiment_path), "controller": controller}
        _, twin = _simulate_sample(point)
        entry["twin_status"] = "ok" if twin.trip_reason is None else f"tripped: {twin.trip_reason}"
        csv = report_dir / "samples.csv"
        if not csv.is_file():
            entry.setdefault("ros_status", f"no samples (exit code {code})")
            entries.append(entry)
            continue
        ros = Recording.from_csv(csv)
        entry["report_dir"] = str(report_dir)
        entry.setdefault("ros_status", "ok" if code == 0 else f"exit code {code}")
        entry["samples"] = int(ros.data.shape[0])
        same_shape = ros.data.shape == twin.data.shape and ros.names == twin.names
        entry["equal"] = bool(same_shape and np.array_equal(ros.data, twin.data))
        entry["max_abs_difference"] = (
            float(np.max(np.abs(ros.data - twin.data))) if same_shape else None
        )
        entries.append(entry)
    return entries


def figure(result: dict, path: str | Path) -> Path:
    """ECDFs of settling time, peak error and THD of the runs that did not trip (a PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in result["runs"] if r.get("status") == "ok"]
    summary = result["summary"]
    panels = (
        ("settling_time", 1e3, "longest settling time (ms)"),
        ("peak_error", 1.0, "peak error (V)"),
        ("thd", 100.0, "output THD (%)"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    for ax, (key, scale, label) in zip(axes, panels, strict=True):
        values = np.sort([r[key] * scale for r in runs if r.get(key) is not None])
        if values.size:
            ax.step(values, np.arange(1, values.size + 1) / len(result["runs"]), where="post")
        ax.set_xlabel(label)
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("fraction of all runs")
    fig.suptitle(
        f"Monte Carlo runs over the operating set: N = {summary['n_runs']}, seed "
        f"{result['seed']}, trip rate {100 * summary['trip_rate']:.1f} %",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}g}" if isinstance(value, float) else str(value)


def markdown_section(result: dict, figure_name: str | None) -> str:
    """The robustness report's section on the Monte Carlo runs."""
    s = result["summary"]
    lines = [
        "## Monte Carlo runs over the operating set",
        "",
        f"{s['n_runs']} runs of the experiment (seed {result['seed']}), each against a plant "
        "drawn uniformly from the operating set, all with the nominal design's controller. "
        f"Trips (protection, non-finite values, a growing error at the end, a failed run): "
        f"{s['trips']} ({100 * s['trip_rate']:.1f} %)"
        + (
            ": " + ", ".join(f"{k} {v}" for k, v in s["trip_reasons"].items())
            if s["trip_reasons"]
            else ""
        )
        + f". Of the others, {s['not_settled']} had a segment that never settled.",
        "",
        "| over the runs that did not trip | count | min | median | 90 % | max |",
        "|---|---|---|---|---|---|",
    ]
    for key, scale, label in (
        ("settling_time", 1e3, "longest settling time (ms)"),
        ("peak_error", 1.0, "peak error (V)"),
        ("thd", 100.0, "output THD (%)"),
    ):
        d = s[key]
        if d["count"] == 0:
            lines.append(f"| {label} | 0 | - | - | - | - |")
            continue
        lines.append(
            f"| {label} | {d['count']} | "
            + " | ".join(_fmt(d[q] * scale) for q in ("min", "median", "p90", "max"))
            + " |"
        )
    thd = s["thd"]
    if thd["count"] and thd["max"] < ROUND_OFF_THD:
        lines += [
            "",
            f"The THD figures are round-off (at most {thd['max']:.1e}): the averaged plant with a "
            "linear load and a sinusoidal reference has no distortion to measure.",
        ]
    ros = result.get("ros_reruns")
    if ros:
        lines += [
            "",
            "Re-runs through the ROS nodes (three processes):",
            "",
            "| run | Monte Carlo record | its run again in process | through ROS | samples | "
            "bit for bit | max abs difference |",
            "|---|---|---|---|---|---|---|",
        ]
        for entry in ros:
            cell = {k: str(v).replace("|", "\\|") for k, v in entry.items()}  # |i_inv| in a cell
            lines.append(
                f"| {entry['index']} | {entry['in_process_status']} | "
                f"{cell.get('twin_status', '-')} | {cell['ros_status']} | "
                f"{entry.get('samples', '-')} | {entry.get('equal', '-')} | "
                f"{_fmt(entry.get('max_abs_difference'))} |"
            )
        lines += [
            "",
            "Each re-run is the Monte Carlo's experiment file of that draw: the controller "
            "node designs the nominal controller, the plant node steps to the drawn plant at "
            "t = 0; its samples are compared with the Monte Carlo's in-process run of the draw.",
        ]
    if figure_name:
        lines += ["", f"![Monte Carlo runs](figures/{figure_name})"]
    return "\n".join(lines) + "\n"
