"""The per-sample update of a discrete-time controller, as a DSP runs it.

Sign convention: controllers act in POSITIVE feedback, ``u = K y``, as in SLICOT and
``control.hinfsyn``; the measurement already contains the error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the controller node serves samples without loading python-control
    import control


def _matrix(values, shape: tuple[int, int], label: str) -> np.ndarray:
    matrix = np.array(values, dtype=float)
    if matrix.size == 0:
        # control stores empty matrices with varying shapes; only the size matters.
        matrix = np.zeros(shape) if 0 in shape else matrix
    if matrix.shape != shape:
        raise ValueError(f"{label} must have shape {shape}, got {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"{label} has non-finite entries")
    return matrix


class DiscreteController:
    """Per-sample implementation of a discrete-time state-space controller.

    Computes ``u_k = C x_k + D y_k`` and ``x_{k+1} = A x_k + B y_k`` with
    preallocated arrays and no control-library calls, for use inside a
    real-time loop.

    Parameters
    ----------
    A, B, C, D : array_like
        Discrete-time realization; ``A`` is (n, n), ``B`` (n, m), ``C``
        (p, n), ``D`` (p, m).  ``n = 0`` (a static gain) is allowed.
    input_names, output_names : sequence of str, optional
        Names of the measurements and of the control outputs.
    sample_time : float, optional
        Sample time in s, for reference only.

    Attributes
    ----------
    state : ndarray
        Copy of the current state ``x_k`` (use `reset` or `bumpless_start`
        to change it).

    Raises
    ------
    ValueError
        If the matrix shapes do not match or an entry is not finite.

    Examples
    --------
    >>> controller = DiscreteController([[1.0]], [[1e-4]], [[1.0]], [[2.0]])
    >>> controller.step([1.0])
    array([2.])
    >>> controller.step([1.0])
    array([2.0001])
    """

    def __init__(
        self,
        A,
        B,
        C,
        D,
        input_names: Sequence[str] = (),
        output_names: Sequence[str] = (),
        sample_time: float | None = None,
    ):
        D = np.array(D, dtype=float, ndmin=2)
        p, m = D.shape
        n = np.shape(A)[0] if np.size(A) else 0
        A = _matrix(A, (n, n), "A")
        B = _matrix(B, (n, m), "B")
        C = _matrix(C, (p, n), "C")
        if not np.all(np.isfinite(D)):
            raise ValueError("D has non-finite entries")
        if input_names and len(input_names) != m:
            raise ValueError(f"{len(input_names)} input names for {m} inputs")
        if output_names and len(output_names) != p:
            raise ValueError(f"{len(output_names)} output names for {p} outputs")
        self._A, self._B, self._C, self._D = A, B, C, D
        self.input_names = tuple(input_names)
        self.output_names = tuple(output_names)
        self.sample_time = sample_time
        # One product per sample: [u_k; x_{k+1}] = [[C, D], [A, B]] @ [x_k; y_k], with
        # preallocated vectors (the lock-step path runs this at tens of kHz).
        self._system = np.zeros((p + n, n + m))
        self._system[:p, :n] = C
        self._system[:p, n:] = D
        self._system[p:, :n] = A
        self._system[p:, n:] = B
        self._stacked = np.zeros(n + m)  # [x_k; y_k]
        self._result = np.zeros(p + n)  # [u_k; x_{k+1}]
        self._state = self._stacked[:n]
        # Views made once: each slice taken per sample is an object made per sample.
        self._stacked_inputs = self._stacked[n:]
        self._output = self._result[:p]
        self._next_state = self._result[p:]
        self._input_shape = (m,)

    @classmethod
    def from_statespace(cls, Kd: control.StateSpace) -> DiscreteController:
        """Controller from a discrete-time `StateSpace` (e.g. from `discretize_controller`).

        Raises
        ------
        ValueError
            If `Kd` is not discrete-time.
        """
        if not Kd.isdtime(strict=True):
            raise ValueError("expected a discrete-time system")
        return cls(
            Kd.A,
            Kd.B,
            Kd.C,
            Kd.D,
            input_names=Kd.input_labels,
            output_names=Kd.output_labels,
            sample_time=None if Kd.dt is True else float(Kd.dt),
        )

    @property
    def n_states(self) -> int:
        return self._A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self._D.shape[1]

    @property
    def n_outputs(self) -> int:
        return self._D.shape[0]

    @property
    def state(self) -> np.ndarray:
        return self._state.copy()

    def _measurement(self, measurement) -> np.ndarray:
        y = np.asarray(measurement, dtype=float)
        if y.shape != self._input_shape:
            y = y.reshape(-1)
            if y.size != self.n_inputs:
                raise ValueError(f"expected {self.n_inputs} measurements, got {y.size}")
        if not all(map(math.isfinite, y.tolist())):  # floats: 4x faster than numpy scalars
            raise ValueError(f"measurement is not finite: {y}")
        return y

    def output(self, measurement) -> np.ndarray:
        """Control output ``C x_k + D y_k`` for the current state, without advancing it.

        Raises
        ------
        ValueError
            If `measurement` has the wrong size or is not finite.
        """
        y = self._measurement(measurement)
        stacked = self._stacked.copy()
        stacked[self.n_states :] = y
        return (self._system @ stacked)[: self.n_outputs]

    def step(self, measurement) -> np.ndarray:
        """Control output for this sample, then advance the state one sample.

        Parameters
        ----------
        measurement : array_like
            Controller input ``y_k`` (length `n_inputs`).

        Returns
        -------
        ndarray
            ``u_k = C x_k + D y_k``.

        Raises
        ------
        ValueError
            If `measurement` has the wrong size or is not finite; the state
            is then left unchanged.
        """
        self._stacked_inputs[:] = self._measurement(measurement)
        # ndarray.dot: the same BLAS product as np.matmul (bit for bit), less call overhead.
        self._system.dot(self._stacked, out=self._result)
        self._state[:] = self._next_state
        return self._output.copy()

    def reset(self, state=None) -> None:
        """Set the state to zero, or to `state`."""
        if state is None:
            self._state[:] = 0.0
            return
        state = np.asarray(state, dtype=float).reshape(-1)
        if state.size != self.n_states or not np.all(np.isfinite(state)):
            raise ValueError(f"state must be {self.n_states} finite values")
        self._state[:] = state

    def bumpless_start(self, previous_output, measurement) -> float:
        """Set the state so that the next output equals `previous_output`.

        Solves ``C x = previous_output - D y`` for the least-norm state
        (least squares when no exact solution exists), so that switching to
        this controller does not make the actuator command jump.

        Parameters
        ----------
        previous_output : array_like
            Output to reproduce (e.g. the last command of the controller
            being replaced), length `n_outputs`.
        measurement : array_like
            Measurement ``y`` of the sample at which this controller starts.

        Returns
        -------
        float
            Residual ``||C x + D y - previous_output||``; nonzero when exact
            matching is impossible (e.g. ``C = 0`` or fewer states than
            outputs).

        Raises
        ------
        ValueError
            If an argument has the wrong size or is not finite; the state
            is then left unchanged.
        """
        y = self._measurement(measurement)
        target = np.asarray(previous_output, dtype=float).reshape(-1)
        if target.size != self.n_outputs or not np.all(np.isfinite(target)):
            raise ValueError(f"previous_output must be {self.n_outputs} finite values")
        required = target - self._D @ y
        if self.n_states == 0:
            return float(np.linalg.norm(required))
        state, *_ = np.linalg.lstsq(self._C, required, rcond=None)
        self._state[:] = state
        return float(np.linalg.norm(self._C @ state - required))
