"""The computation delay of a sampled controller: ``d`` samples from computing to applying.

A DSP samples at instant k, computes the control during the period and writes the PWM register
for the next one, so ``u_k`` acts over ``[k+d, k+d+1)`` with ``d = 1``. `ComputationDelay` is
that delay once, for every place that models it: the sampled plant (`DiscretePlant`), the
switched bridge (`SwitchedPlant`) and the closed loop whose stability is checked
(`hinf_controller.discrete_loop.discrete_closed_loop`, through `ComputationDelay.statespace`).
"""

from __future__ import annotations

import numbers

import numpy as np


def delay_samples(value: object, name: str = "computation_delay_samples") -> int:
    """`value` as a number of samples of delay.

    Raises
    ------
    ValueError
        If `value` is not a non-negative integer (booleans are refused).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


class ComputationDelay:
    """A line of ``samples`` controls waiting to be applied, oldest first.

    Parameters
    ----------
    samples : int
        The delay ``d`` in samples (0: a control is applied in the period it is computed).
    n_channels : int, default 1
        Number of control inputs.

    Raises
    ------
    ValueError
        If `samples` is not a non-negative integer.

    Examples
    --------
    >>> import numpy as np
    >>> delay = ComputationDelay(1)
    >>> applied = np.zeros(1)
    >>> delay.shift(np.array([5.0]), applied)  # computed at k = 0, applied from k = 1
    >>> applied.tolist(), delay.due.tolist()
    ([0.0], [5.0])
    """

    def __init__(self, samples: int, n_channels: int = 1) -> None:
        self.samples = delay_samples(samples)
        self.n_channels = int(n_channels)
        # Ring buffer; slot _head is the oldest (the next one applied).
        self._line = np.zeros((max(self.samples, 1), self.n_channels))
        self._head = 0

    @property
    def due(self) -> np.ndarray:
        """The control the next `shift` applies (a view; only meaningful with ``samples >= 1``)."""
        return self._line[self._head]

    def shift(self, control: np.ndarray, applied: np.ndarray) -> None:
        """Queue `control` and write the control applied over this period into `applied`.

        Parameters
        ----------
        control : ndarray, shape (n_channels,)
            The control computed at this sample.
        applied : ndarray, shape (n_channels,)
            Receives the control computed `samples` samples earlier (zero before that), or
            `control` itself without delay.
        """
        if self.samples == 0:
            applied[:] = control
            return
        head = self._head
        applied[:] = self._line[head]
        self._line[head] = control
        self._head = (head + 1) % self.samples

    def reset(self) -> None:
        """Empty (zero) the line."""
        self._line[:] = 0.0
        self._head = 0

    def statespace(self, dt: float):
        """The delay as a discrete-time system: ``z^-samples`` on each channel.

        States: ``samples`` blocks of ``n_channels``, the newest first, the oldest last.
        """
        import control

        n_channels = self.n_channels
        n = n_channels * self.samples
        if n == 0:
            return control.ss([], [], [], np.eye(n_channels), dt)
        A = np.eye(n, k=-n_channels)  # shift register: block i+1 <- block i
        B = np.zeros((n, n_channels))
        B[:n_channels] = np.eye(n_channels)
        C = np.zeros((n_channels, n))
        C[:, n - n_channels :] = np.eye(n_channels)
        return control.ss(A, B, C, np.zeros((n_channels, n_channels)), dt)
