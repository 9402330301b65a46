"""Step-response figures of a run, segment by segment.

A run's timeline splits it into segments at every reference or disturbance step. For each
segment this module reports how the tracking error behaves after the step:

- DC signals (the L-filter experiment): steady-state error (mean error over the segment's last
  10 %), peak error after the step, overshoot of the output past its new reference, and the
  settling time: when ``|e|`` enters and stays within ``tolerance`` times the reference.
- AC signals: the same on the error's RMS over a sliding grid cycle, relative to the
  reference's RMS, and settling expressed in grid cycles as well as seconds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: closed_loop imports the controller packages
    from scenario_runner.closed_loop import Recording
    from scenario_runner.experiment import Experiment


@dataclass(frozen=True)
class SegmentMetrics:
    """What a segment of a run shows.

    Attributes
    ----------
    start, end : float
        Segment bounds, s.
    event : str
        The step that starts the segment.
    reference_level : float
        DC: the reference value; AC: the reference's RMS over the segment's last cycle.
    steady_state_error : float
        DC: mean error over the last 10 % of the segment (signed); AC: RMS of the error over the
        last grid cycle.
    peak_error : float
        Largest ``|e|`` in the segment.
    overshoot : float
        DC only: largest excursion of the output past the reference, relative to the step size
        of the reference (0 when there is none, nan when the reference did not change).
    settling_time : float
        Seconds after ``start`` until the error (DC: ``|e|``; AC: its cycle RMS) stays within
        ``tolerance * max(|reference_level|, floor)``; nan if it never does.
    settling_cycles : float
        ``settling_time`` in grid cycles (AC); nan for DC.
    recovery_time : float
        Seconds after ``start`` until the error stays within the same band around its own final
        value (DC: the mean of the last 10 %; AC: the last cycle's RMS): how fast the loop
        recovers, even where it settles with an offset.
    """

    start: float
    end: float
    event: str
    reference_level: float
    steady_state_error: float
    peak_error: float
    overshoot: float
    settling_time: float
    settling_cycles: float
    recovery_time: float

    def as_dict(self) -> dict:
        """JSON-safe (nan and inf become None)."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


def _moving_rms(signal: np.ndarray, window: int) -> np.ndarray:
    """RMS over the ``window`` samples ending at each sample (shorter at the start)."""
    squared = np.concatenate([[0.0], np.cumsum(signal**2)])
    index = np.arange(1, len(signal) + 1)
    low = np.maximum(index - window, 0)
    return np.sqrt((squared[index] - squared[low]) / (index - low))


def _settling(error_level: np.ndarray, bound: float, time: np.ndarray) -> float:
    outside = np.nonzero(error_level > bound)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last >= len(time) - 1:
        return math.nan
    return float(time[last + 1] - time[0])


def segment_metrics(
    time: np.ndarray,
    reference: np.ndarray,
    output: np.ndarray,
    boundaries: list[tuple[float, str]],
    end_time: float,
    frequency_hz: float = 0.0,
    tolerance: float = 0.02,
    floor: float = 1e-3,
) -> list[SegmentMetrics]:
    """Metrics of each segment of a run.

    Parameters
    ----------
    time, reference, output : numpy.ndarray
        Sampled run.
    boundaries : list of (float, str)
        Start time and description of each segment, increasing.
    end_time : float
        End of the last segment, s.
    frequency_hz : float
        0 for DC signals, else the grid frequency.
    tolerance : float
        Settling band, relative to the reference level.
    floor : float
        Smallest reference level the band is relative to (a zero reference has a band too).

    Returns
    -------
    list of SegmentMetrics

    Examples
    --------
    >>> t = np.linspace(0, 1, 1001)
    >>> y = 1 - np.exp(-t / 0.05)
    >>> m = segment_metrics(t, np.ones_like(t), y, [(0.0, "step")], 1.0)
    >>> round(m[0].settling_time, 2)  # 2 % band: 4 time constants
    0.2
    """
    error = reference - output
    metrics = []
    previous_reference = 0.0
    for index, (start, event) in enumerate(boundaries):
        stop = boundaries[index + 1][0] if index + 1 < len(boundaries) else end_time
        mask = (time >= start) & (time < stop if index + 1 < len(boundaries) else time <= stop)
        t, r, y, e = time[mask], reference[mask], output[mask], error[mask]
        if t.size < 2:
            continue
        if frequency_hz > 0:
            window = max(1, int(round(1 / (frequency_hz * (t[1] - t[0])))))
            level = float(np.sqrt(np.mean(r[-window:] ** 2)))
            rms = _moving_rms(e, window)
            steady = float(rms[-1])
            settling = _settling(rms[window - 1 :], tolerance * max(abs(level), floor), t)
            recovery = _settling(
                np.abs(rms[window - 1 :] - steady), tolerance * max(abs(level), floor), t
            )
            if math.isfinite(settling):
                settling += (window - 1) * (t[1] - t[0])
            if math.isfinite(recovery):
                recovery += (window - 1) * (t[1] - t[0])
            cycles = settling * frequency_hz
            overshoot = math.nan
        else:
            level = float(r[-1])
            tail = max(1, t.size // 10)
            steady = float(np.mean(e[-tail:]))
            bound = tolerance * max(abs(level), floor)
            settling = _settling(np.abs(e), bound, t)
            recovery = _settling(np.abs(e - steady), bound, t)
            cycles = math.nan
            step = level - previous_reference
            if abs(step) > floor:
                overshoot = float(max(0.0, np.max((y - level) * np.sign(step))) / abs(step))
            else:
                overshoot = math.nan
            previous_reference = level
        metrics.append(
            SegmentMetrics(
                start=float(start),
                end=float(stop),
                event=event,
                reference_level=level,
                steady_state_error=steady,
                peak_error=float(np.max(np.abs(e))),
                overshoot=overshoot,
                settling_time=settling,
                settling_cycles=cycles,
                recovery_time=recovery,
            )
        )
    return metrics


def experiment_metrics(experiment, recording) -> list[SegmentMetrics]:
    """:func:`segment_metrics` of an experiment's reference and output over a recorded run.

    Parameters
    ----------
    experiment : scenario_runner.experiment.Experiment
    recording : scenario_runner.closed_loop.Recording

    Returns
    -------
    list of SegmentMetrics
        Empty when fewer than two samples were recorded.
    """
    if recording.data.shape[0] < 2:
        return []
    return segment_metrics(
        recording.time,
        recording.column(experiment.reference),
        recording.column(experiment.output),
        experiment.boundaries(),
        experiment.timeline.end_sample * experiment.sample_time,
        experiment.frequency_hz,
        experiment.tolerance,
    )


def rise_times(experiment: Experiment, recording: Recording, segments: list[dict]) -> list:
    """10-90 % rise time of the output after each reference step (None where none applies).

    DC: the output crossing 10 % and 90 % of the step from the previous reference to the new one.
    AC: the output's one-cycle RMS envelope crossing 10 % and 90 % of its change over the segment
    (from the envelope just before the step to the segment's last value). Segments that start with
    a disturbance step only (the reference level unchanged) have no rise time.
    """
    if not segments:
        return []
    time = recording.time
    output = recording.column(experiment.output)
    if experiment.frequency_hz > 0:
        window = max(1, int(round(1 / (experiment.frequency_hz * experiment.sample_time))))
        padded = np.concatenate([np.zeros(window), output])
        sums = np.concatenate([[0.0], np.cumsum(padded**2)])
        # RMS over the window ending at each sample, the run preceded by zeros.
        signal = np.sqrt(np.maximum(sums[window + 1 :] - sums[1 : len(output) + 1], 0) / window)
    else:
        signal = output
    result = []
    previous_reference = 0.0
    for segment in segments:
        level = segment["reference_level"] or 0.0
        previous, previous_reference = previous_reference, level
        changed = abs(level - previous) > 1e-3 * max(abs(level), 1.0)
        mask = (time >= segment["start"]) & (time <= segment["end"])
        index = np.nonzero(mask)[0]
        if not changed or index.size < 2:
            result.append(None)
            continue
        if experiment.frequency_hz > 0:
            before = float(signal[index[0] - 1]) if index[0] > 0 else 0.0
            after = float(signal[index[-1]])
        else:
            before, after = previous, level
        change = after - before
        if abs(change) <= 1e-9 * max(abs(after), 1.0):
            result.append(None)
            continue
        progress = (signal[index] - before) / change
        t10 = np.nonzero(progress >= 0.1)[0]
        t90 = np.nonzero(progress >= 0.9)[0]
        if t10.size == 0 or t90.size == 0:
            result.append(None)
            continue
        result.append(float(time[index[t90[0]]] - time[index[t10[0]]]))
    return result


def run_segments(experiment: Experiment, recording: Recording) -> list[dict]:
    """The segment metrics of a run as dicts, each with its rise time.

    Returns
    -------
    list of dict
        :meth:`SegmentMetrics.as_dict` of :func:`experiment_metrics`, plus ``rise_time``
        (:func:`rise_times`, s) and ``rise_cycles`` (grid cycles; None for DC).
    """
    segments = [m.as_dict() for m in experiment_metrics(experiment, recording)]
    for segment, rise in zip(segments, rise_times(experiment, recording, segments), strict=True):
        segment["rise_time"] = rise
        segment["rise_cycles"] = (
            rise * experiment.frequency_hz
            if rise is not None and experiment.frequency_hz > 0
            else None
        )
    return segments
