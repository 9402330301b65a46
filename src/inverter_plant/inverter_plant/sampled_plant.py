"""What :class:`inverter_plant.sample_loop.SampleLoop` needs of a plant, and the state they share.

`SampledPlant` lists exactly the attributes and methods `SampleLoop` uses;
:class:`inverter_plant.discrete_plant.DiscretePlant` (the averaged model, exactly discretized)
and :class:`inverter_plant.switched.SwitchedPlant` (the H-bridge) provide them, and so must a
new plant implementation. `load_state` is the initial-state check of their ``reset``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from inverter_plant.models import PlantModel


@runtime_checkable
class SampledPlant(Protocol):
    """A plant advanced one control sample at a time.

    Attributes
    ----------
    model : PlantModel
        The model it simulates (its names order every array below).
    sample_time : float
        Control period, s.
    sample : int
        Index ``k`` of the sample the next `measurement` is for.
    """

    model: PlantModel
    sample_time: float
    sample: int

    def measurement(self, exogenous: np.ndarray) -> np.ndarray:
        """``y_k`` (``model.measurements`` order) from the state and ``w_k``."""
        ...

    def signals(self, exogenous: np.ndarray, control: np.ndarray | None = None) -> np.ndarray:
        """Every output at sample ``k`` (``model.output_names`` order)."""
        ...

    def step(self, control: np.ndarray, exogenous: np.ndarray) -> None:
        """Apply ``u_k`` (through the computation delay) and advance to ``k + 1``."""
        ...


def load_state(target: np.ndarray, state, state_names: Sequence[str]) -> None:
    """Write an initial state into `target` in place; zero when `state` is None.

    Parameters
    ----------
    target : numpy.ndarray
        The plant's state vector.
    state : array_like or None
        In `state_names` order.
    state_names : sequence of str
        For the error message.

    Raises
    ------
    ValueError
        If `state` has the wrong length or is not finite (`target` is left unchanged).

    Examples
    --------
    >>> x = np.ones(2)
    >>> load_state(x, None, ("i", "v")); x.tolist()
    [0.0, 0.0]
    >>> load_state(x, [1.0, float("nan")], ("i", "v"))
    Traceback (most recent call last):
    ...
    ValueError: state must be 2 finite values ('i', 'v'), got [1.0, nan]
    """
    if state is None:
        target[:] = 0.0
        return
    values = np.asarray(state, dtype=float)
    if values.shape != target.shape or not np.all(np.isfinite(values)):
        raise ValueError(f"state must be {target.size} finite values {state_names}, got {state!r}")
    target[:] = values
