"""The reference and disturbance timeline of an experiment.

An experiment (such as the paper's "5 A reference, 10 A at 0.5 s, 120 V grid voltage later")
is a list of `SignalStep` events on the plant's exogenous inputs. A `Timeline` turns them into
the exogenous vector ``w_k`` at every control sample k, cheaply enough to be called once per
sample by a ROS node, and serializes to JSON-safe dictionaries so that it can be sent over a
topic.

Each step sets the waveform of one signal from its sample on: a DC value (``frequency_hz ==
0``) or ``amplitude * sin(2 pi frequency_hz t + phase)`` with the absolute time ``t = k Ts``, so
the phase of an AC signal is continuous across amplitude steps. A signal is 0 until its first
step.

A timeline also carries the plant-parameter steps of the run
(:class:`inverter_plant.parameter_events.ParameterStep`, ``{time, parameter, value}`` in an
experiment file): they travel with it (`to_dict`, `from_dict`) to the plant, which applies
them at their sample; the exogenous values do not depend on them.
"""

from __future__ import annotations

import bisect
import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from inverter_plant.parameter_events import ParameterStep

__all__ = ["SignalStep", "Timeline"]

_STEP_KEYS = ("sample", "signal", "amplitude", "frequency_hz", "phase")
_EVENT_KEYS = ("time", "signal", "amplitude", "frequency_hz", "phase")
_PARAMETER_EVENT_KEYS = ("time", "parameter", "value")
_PARAMETER_STEP_KEYS = ("sample", "parameter", "value")


def _finite_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return number


#: Samples whose values `Timeline` computes at once (a fixed grid: see `Timeline._chunk`).
_CHUNK = 1024


@dataclass(frozen=True)
class SignalStep:
    """From sample `sample` on, exogenous input `signal` follows a new waveform.

    Parameters
    ----------
    sample : int
        Sample index k >= 0 at which the step takes effect.
    signal : str
        Name of the exogenous input, e.g. ``"i_ref"`` or ``"v_g"``.
    amplitude : float
        DC value, or peak of the sinusoid, in the signal's unit (A or V).
    frequency_hz : float, default 0.0
        0 for a DC value; otherwise the sinusoid frequency in Hz.
    phase : float, default 0.0
        Phase of the sinusoid in rad at t = 0 (absolute time).

    Raises
    ------
    ValueError
        If `sample` is not a non-negative integer, `signal` is not a non-empty string, or a
        number is not finite (or `frequency_hz` is negative).

    Examples
    --------
    >>> SignalStep(sample=10_000, signal="i_ref", amplitude=10.0, frequency_hz=60.0)
    SignalStep(sample=10000, signal='i_ref', amplitude=10.0, frequency_hz=60.0, phase=0.0)
    """

    sample: int
    signal: str
    amplitude: float
    frequency_hz: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if (
            isinstance(self.sample, bool)
            or not isinstance(self.sample, numbers.Integral)
            or self.sample < 0
        ):
            raise ValueError(f"sample must be a non-negative integer, got {self.sample!r}")
        if not isinstance(self.signal, str) or not self.signal:
            raise ValueError(f"signal must be a non-empty string, got {self.signal!r}")
        # Normalise numpy scalars and ints to Python types so that to_dict() is JSON-safe.
        object.__setattr__(self, "sample", int(self.sample))
        object.__setattr__(self, "amplitude", _finite_float("amplitude", self.amplitude))
        frequency = _finite_float("frequency_hz", self.frequency_hz)
        if frequency < 0.0:
            raise ValueError(f"frequency_hz must be >= 0, got {self.frequency_hz!r}")
        object.__setattr__(self, "frequency_hz", frequency)
        object.__setattr__(self, "phase", _finite_float("phase", self.phase))

    def to_dict(self) -> dict[str, Any]:
        """Return the step as a JSON-safe dictionary (the keys are the field names)."""
        return {key: getattr(self, key) for key in _STEP_KEYS}


class Timeline:
    """Exogenous inputs of an experiment, sample by sample.

    Parameters
    ----------
    signal_names : sequence of str
        Exogenous inputs in vector order, normally ``model.exogenous_inputs``.
    sample_time : float
        Control sample time Ts in s.
    steps : iterable of SignalStep
        The events. They are kept sorted by sample; the order of steps at the same sample is
        preserved.
    end_sample : int
        Last sample of the experiment; `values` is defined for samples 0..end_sample.
    parameter_steps : iterable of ParameterStep, optional
        Plant-parameter steps, kept sorted by sample (stable). Which parameters a plant
        takes is checked where the plant is known
        (:func:`inverter_plant.parameter_events.check_parameter_steps`).

    Raises
    ------
    ValueError
        If a signal name is unknown or repeated, `sample_time` is not positive and finite, a
        step lies outside [0, end_sample], two steps set the same signal (or parameter) at
        the same sample, or a frequency is at or above the Nyquist frequency ``1 / (2 Ts)``.

    Examples
    --------
    >>> timeline = Timeline(
    ...     ("i_ref", "v_g"),
    ...     sample_time=1e-3,
    ...     steps=[SignalStep(0, "i_ref", 5.0), SignalStep(10, "i_ref", 10.0)],
    ...     end_sample=20,
    ... )
    >>> timeline.values(9).tolist(), timeline.values(10).tolist()
    ([5.0, 0.0], [10.0, 0.0])
    """

    def __init__(
        self,
        signal_names: Sequence[str],
        sample_time: float,
        steps: Iterable[SignalStep],
        end_sample: int,
        parameter_steps: Iterable[ParameterStep] = (),
    ) -> None:
        names = tuple(signal_names)
        if not names or not all(isinstance(name, str) and name for name in names):
            raise ValueError(f"signal_names must be non-empty strings, got {signal_names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"signal_names must be unique, got {names}")
        sample_time = _finite_float("sample_time", sample_time)
        if sample_time <= 0.0:
            raise ValueError(f"sample_time must be positive, got {sample_time!r}")
        if (
            isinstance(end_sample, bool)
            or not isinstance(end_sample, numbers.Integral)
            or end_sample < 0
        ):
            raise ValueError(f"end_sample must be a non-negative integer, got {end_sample!r}")
        end_sample = int(end_sample)
        steps = tuple(steps)
        nyquist_hz = 0.5 / sample_time
        seen: set[tuple[str, int]] = set()
        for step in steps:
            if not isinstance(step, SignalStep):
                raise ValueError(f"steps must be SignalStep instances, got {step!r}")
            if step.signal not in names:
                raise ValueError(f"unknown signal {step.signal!r}; valid signals are {names}")
            if step.sample > end_sample:
                raise ValueError(
                    f"step of {step.signal!r} at sample {step.sample} is after end_sample "
                    f"{end_sample}"
                )
            if step.frequency_hz >= nyquist_hz:
                raise ValueError(
                    f"step of {step.signal!r} at sample {step.sample}: frequency_hz "
                    f"{step.frequency_hz} is not below the Nyquist frequency {nyquist_hz} Hz"
                )
            if (step.signal, step.sample) in seen:
                raise ValueError(f"two steps set {step.signal!r} at sample {step.sample}; keep one")
            seen.add((step.signal, step.sample))
        parameter_steps = tuple(parameter_steps)
        seen_parameters: set[tuple[str, int]] = set()
        for step in parameter_steps:
            if not isinstance(step, ParameterStep):
                raise ValueError(f"parameter_steps must be ParameterStep instances, got {step!r}")
            if step.sample > end_sample:
                raise ValueError(
                    f"step of parameter {step.parameter!r} at sample {step.sample} is after "
                    f"end_sample {end_sample}"
                )
            if (step.parameter, step.sample) in seen_parameters:
                raise ValueError(
                    f"two steps set parameter {step.parameter!r} at sample {step.sample}; keep one"
                )
            seen_parameters.add((step.parameter, step.sample))

        self._signal_names = names
        self._sample_time = sample_time
        self._end_sample = end_sample
        # sorted() is stable: steps at the same sample keep the order they were given in.
        self._steps = tuple(sorted(steps, key=lambda step: step.sample))
        self._parameter_steps = tuple(sorted(parameter_steps, key=lambda step: step.sample))
        self._build_segments()

    def _build_segments(self) -> None:
        """Precompute, per interval between steps, the waveform of every signal.

        Segment s covers samples ``[starts[s], starts[s+1])``; there the value of signal j is
        ``offset[s, j] + peak[s, j] * sin(omega_per_sample[s, j] * k + phase[s, j])``.
        """
        n_signals = len(self._signal_names)
        column = {name: j for j, name in enumerate(self._signal_names)}
        starts = sorted({0, *(step.sample for step in self._steps)})
        offset = np.zeros((len(starts), n_signals))
        peak = np.zeros_like(offset)
        omega_per_sample = np.zeros_like(offset)
        phase = np.zeros_like(offset)
        row_of = {start: s for s, start in enumerate(starts)}
        for step in self._steps:
            s, j = row_of[step.sample], column[step.signal]
            # The step holds until the signal's next step: fill every later segment now; a
            # later step of the same signal overwrites its own rows.
            is_dc = step.frequency_hz == 0.0
            offset[s:, j] = step.amplitude if is_dc else 0.0
            peak[s:, j] = 0.0 if is_dc else step.amplitude
            omega_per_sample[s:, j] = 2.0 * math.pi * step.frequency_hz * self._sample_time
            phase[s:, j] = 0.0 if is_dc else step.phase
        self._starts = starts
        self._chunk_index = -1  # the chunk `values` holds
        self._chunk_rows = np.empty((0, len(self._signal_names)))
        self._offset = offset
        self._peak = peak
        self._omega_per_sample = omega_per_sample
        self._phase = phase
        self._is_dc = [not np.any(row) for row in peak]

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Exogenous inputs in vector order."""
        return self._signal_names

    @property
    def sample_time(self) -> float:
        """Sample time Ts in s."""
        return self._sample_time

    @property
    def end_sample(self) -> int:
        """Last sample index of the experiment."""
        return self._end_sample

    @property
    def steps(self) -> tuple[SignalStep, ...]:
        """The steps, sorted by sample (stable)."""
        return self._steps

    @property
    def parameter_steps(self) -> tuple[ParameterStep, ...]:
        """The plant-parameter steps, sorted by sample (stable)."""
        return self._parameter_steps

    def values(self, sample: int) -> np.ndarray:
        """Exogenous vector ``w_k`` at one sample.

        Parameters
        ----------
        sample : int
            Sample index k in [0, end_sample].

        Returns
        -------
        ndarray, shape (n_signals,)
            Values in `signal_names` order (a new array).

        Raises
        ------
        IndexError
            If `sample` is outside [0, end_sample].
        """
        if not 0 <= sample <= self._end_sample:
            raise IndexError(f"sample {sample} is outside [0, {self._end_sample}]")
        chunk = sample // _CHUNK
        if chunk != self._chunk_index:  # runs ask sample after sample: one chunk at a time
            self._chunk_rows = self._chunk(chunk)
            self._chunk_index = chunk
        return self._chunk_rows[sample - chunk * _CHUNK].copy()

    def _chunk(self, chunk: int) -> np.ndarray:
        """The values of samples ``chunk * _CHUNK ..`` (up to `_CHUNK` of them).

        `values` and `values_array` both take every value from here, so that they agree bit
        for bit whatever the order of the calls.
        """
        first = chunk * _CHUNK
        stop = min(first + _CHUNK, self._end_sample + 1)
        result = np.empty((stop - first, len(self._signal_names)))
        bounds = [*self._starts, self._end_sample + 1]
        for s in range(bisect.bisect_right(self._starts, first) - 1, len(self._starts)):
            low, high = max(bounds[s], first), min(bounds[s + 1], stop)
            if low >= high:
                break
            if self._is_dc[s]:
                result[low - first : high - first] = self._offset[s]
                continue
            k = np.arange(low, high, dtype=float)[:, np.newaxis]
            result[low - first : high - first] = self._offset[s] + self._peak[s] * np.sin(
                self._omega_per_sample[s] * k + self._phase[s]
            )
        return result

    def values_array(self, n_samples: int | None = None) -> np.ndarray:
        """Exogenous vectors of samples ``0 .. n_samples - 1``.

        Parameters
        ----------
        n_samples : int, optional
            Number of samples, at most ``end_sample + 1`` (the default).

        Returns
        -------
        ndarray, shape (n_samples, n_signals)
            Row k equals ``values(k)``.

        Raises
        ------
        ValueError
            If `n_samples` is negative or larger than ``end_sample + 1``.
        """
        if n_samples is None:
            n_samples = self._end_sample + 1
        if not 0 <= n_samples <= self._end_sample + 1:
            raise ValueError(f"n_samples must be in [0, {self._end_sample + 1}], got {n_samples!r}")
        result = np.empty((n_samples, len(self._signal_names)))
        for chunk in range(-(-n_samples // _CHUNK)):
            first = chunk * _CHUNK
            result[first : first + _CHUNK] = self._chunk(chunk)[: n_samples - first]
        return result

    @classmethod
    def from_times(
        cls,
        signal_names: Sequence[str],
        sample_time: float,
        end_time: float,
        events: Iterable[Mapping[str, Any]],
    ) -> Timeline:
        """Build a timeline from events given in seconds.

        Each time t becomes the sample ``round(t / Ts)``, the nearest sample (Python's
        ``round``, ties to even); the last sample is ``round(end_time / Ts)``.

        Parameters
        ----------
        signal_names : sequence of str
            Exogenous inputs in vector order.
        sample_time : float
            Sample time Ts in s.
        end_time : float
            Duration of the experiment in s.
        events : iterable of mapping
            ``{"time": s, "signal": name, "amplitude": A}`` with optional ``"frequency_hz"``
            (default 0, DC) and ``"phase"`` (rad, default 0), or a plant-parameter step
            ``{"time": s, "parameter": name, "value": v}`` (SI units).

        Returns
        -------
        Timeline

        Raises
        ------
        ValueError
            If an event has unknown or missing keys, a negative or non-finite time, or is
            invalid for `Timeline`.

        Examples
        --------
        >>> timeline = Timeline.from_times(
        ...     ("i_ref", "v_ac"),
        ...     sample_time=2e-4,
        ...     end_time=30.0,
        ...     events=[
        ...         {"time": 0.0, "signal": "i_ref", "amplitude": 5.0},
        ...         {"time": 10.0, "signal": "i_ref", "amplitude": 10.0},
        ...         {"time": 20.0, "signal": "v_ac", "amplitude": 120.0},
        ...     ],
        ... )
        >>> timeline.end_sample, [step.sample for step in timeline.steps]
        (150000, [0, 50000, 100000])
        """
        sample_time = _finite_float("sample_time", sample_time)
        if sample_time <= 0.0:
            raise ValueError(f"sample_time must be positive, got {sample_time!r}")
        end_time = _finite_float("end_time", end_time)
        if end_time < 0.0:
            raise ValueError(f"end_time must be >= 0, got {end_time!r}")
        steps = []
        parameter_steps = []
        for event in events:
            if not isinstance(event, Mapping):
                raise ValueError(f"each event must be a mapping, got {event!r}")
            if "parameter" in event:
                unknown = sorted(set(event) - set(_PARAMETER_EVENT_KEYS))
                missing = [key for key in _PARAMETER_EVENT_KEYS if key not in event]
                if unknown or missing:
                    raise ValueError(
                        f"parameter event {dict(event)!r}: unknown keys {unknown}, missing keys "
                        f"{missing}; valid keys are {_PARAMETER_EVENT_KEYS}"
                    )
                time = _finite_float("time", event["time"])
                if time < 0.0:
                    raise ValueError(f"event time must be >= 0, got {time!r}")
                parameter_steps.append(
                    ParameterStep(round(time / sample_time), event["parameter"], event["value"])
                )
                continue
            unknown = sorted(set(event) - set(_EVENT_KEYS))
            missing = [key for key in ("time", "signal", "amplitude") if key not in event]
            if unknown or missing:
                raise ValueError(
                    f"event {dict(event)!r}: unknown keys {unknown}, missing keys {missing}; "
                    f"valid keys are {_EVENT_KEYS}"
                )
            time = _finite_float("time", event["time"])
            if time < 0.0:
                raise ValueError(f"event time must be >= 0, got {time!r}")
            steps.append(
                SignalStep(
                    sample=round(time / sample_time),
                    signal=event["signal"],
                    amplitude=event["amplitude"],
                    frequency_hz=event.get("frequency_hz", 0.0),
                    phase=event.get("phase", 0.0),
                )
            )
        return cls(signal_names, sample_time, steps, round(end_time / sample_time), parameter_steps)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-safe dictionary; `from_dict` rebuilds an equal timeline.

        Returns
        -------
        dict
            ``{"signal_names": [...], "sample_time": Ts, "end_sample": N, "steps": [{"sample",
            "signal", "amplitude", "frequency_hz", "phase"}, ...]}``, and, when there are
            any, ``"parameter_steps": [{"sample", "parameter", "value"}, ...]``. All numbers
            are finite Python ints and floats, which ``json`` round-trips exactly.
        """
        content = {
            "signal_names": list(self._signal_names),
            "sample_time": self._sample_time,
            "end_sample": self._end_sample,
            "steps": [step.to_dict() for step in self._steps],
        }
        if self._parameter_steps:
            content["parameter_steps"] = [step.to_dict() for step in self._parameter_steps]
        return content

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Timeline:
        """Rebuild a timeline from `to_dict` output (e.g. after a JSON round trip).

        Parameters
        ----------
        data : mapping
            As produced by `to_dict`.

        Returns
        -------
        Timeline

        Raises
        ------
        ValueError
            If keys are missing or unknown, or the content is invalid.
        """
        expected = {"signal_names", "sample_time", "end_sample", "steps"}
        if not isinstance(data, Mapping) or not expected <= set(data) <= {
            *expected,
            "parameter_steps",
        }:
            keys = sorted(data) if isinstance(data, Mapping) else data
            raise ValueError(
                f"timeline dictionary must have keys {sorted(expected)} (and optionally "
                f"'parameter_steps'), got {keys}"
            )
        steps = []
        for entry in data["steps"]:
            if not isinstance(entry, Mapping) or not set(entry) <= set(_STEP_KEYS):
                raise ValueError(f"step {entry!r} must be a mapping with keys from {_STEP_KEYS}")
            steps.append(SignalStep(**entry))
        parameter_steps = []
        for entry in data.get("parameter_steps", ()):
            if not isinstance(entry, Mapping) or set(entry) != set(_PARAMETER_STEP_KEYS):
                raise ValueError(
                    f"parameter step {entry!r} must be a mapping with keys {_PARAMETER_STEP_KEYS}"
                )
            parameter_steps.append(ParameterStep(**entry))
        return cls(
            data["signal_names"], data["sample_time"], steps, data["end_sample"], parameter_steps
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Timeline):
            return NotImplemented
        return (
            self._signal_names == other._signal_names
            and self._sample_time == other._sample_time
            and self._end_sample == other._end_sample
            and self._steps == other._steps
            and self._parameter_steps == other._parameter_steps
        )

    def __hash__(self) -> int:
        return hash(
            (
                self._signal_names,
                self._sample_time,
                self._end_sample,
                self._steps,
                self._parameter_steps,
            )
        )

    def __repr__(self) -> str:
        parameters = (
            f", parameter_steps={list(self._parameter_steps)!r}" if self._parameter_steps else ""
        )
        return (
            f"Timeline(signal_names={self._signal_names!r}, sample_time={self._sample_time!r}, "
            f"steps={list(self._steps)!r}, end_sample={self._end_sample!r}{parameters})"
        )
