"""Sampled simulation of a plant as a digital controller sees it.

`DiscretePlant` discretizes a `PlantModel` exactly under a zero-order hold (every input is
held constant over a sample, as a PWM register and a sampled reference are) and steps it one
control sample at a time. It also models the computation delay of a DSP that samples at instant
k, computes, and writes the PWM register one period later.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from inverter_plant.computation_delay import ComputationDelay

from .models import PlantModel
from .sampled_plant import load_state

__all__ = ["DiscretePlant", "settle_instantaneous_states", "zoh_discretize"]


def zoh_discretize(
    a: np.ndarray, b: np.ndarray, sample_time: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of ``dx/dt = A x + B u``.

    Uses the matrix exponential of the augmented matrix ``[[A, B], [0, 0]] * Ts``, whose top
    blocks are ``Ad = exp(A Ts)`` and ``Bd = integral_0^Ts exp(A s) ds B``. Valid for singular
    A (integrators) too.

    Parameters
    ----------
    a : array_like, shape (n, n)
        Continuous state matrix.
    b : array_like, shape (n, m)
        Continuous input matrix.
    sample_time : float
        Sample time Ts in s.

    Returns
    -------
    Ad : ndarray, shape (n, n)
        Discrete state matrix.
    Bd : ndarray, shape (n, m)
        Discrete input matrix.

    Examples
    --------
    >>> ad, bd = zoh_discretize([[0.0]], [[1.0]], 0.5)  # an integrator
    >>> float(ad[0, 0]), float(bd[0, 0])
    (1.0, 0.5)
    """
    import scipy.linalg  # here: a process that only reads plant models loads no scipy

    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = a * sample_time
    augmented[:n, n:] = b * sample_time
    exponential = scipy.linalg.expm(augmented)
    return exponential[:n, :n].copy(), exponential[:n, n:].copy()


def settle_instantaneous_states(
    model: PlantModel, ad: np.ndarray, bd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The sampled matrices with the model's instantaneous states set by the held inputs.

    Such a state (`PlantModel.instantaneous_states`) ends every interval at its combination
    of the inputs held over it, whatever it was at the start, and no other state depends on
    it: its row of ``Ad`` and its column are zero, its row of ``Bd`` is the combination.

    Parameters
    ----------
    model : PlantModel
    ad, bd : numpy.ndarray
        ZOH matrices of ``model.matrices``.

    Returns
    -------
    Ad, Bd : numpy.ndarray
        The same arrays, changed in place (unchanged for a model without such states).
    """
    for name, coefficients in model.instantaneous_states:
        j = model.state_index(name)
        ad[j, :] = 0.0
        ad[:, j] = 0.0
        bd[j, :] = coefficients
    return ad, bd


class DiscretePlant:
    """A plant stepped at the control rate, with zero-order hold and computation delay.

    At sample k the state is ``x_k``; `measurement` and `signals` give the outputs at that
    instant, and `step` advances to ``x_{k+1} = Ad x_k + Bd [u_applied; w_k]``, where ``w_k``
    is the exogenous vector held over ``[k, k+1)`` and ``u_applied`` is the control passed to
    `step` `computation_delay_samples` calls earlier (zero before that).

    Parameters
    ----------
    model : PlantModel
        Continuous plant to discretize.
    sample_time : float
        Control sample time Ts in s.
    computation_delay_samples : int, default 1
        Delay d, in samples, between passing a control to `step` and applying it. ``1`` models
        a DSP that writes the PWM register one period after sampling; ``0`` applies it over the
        interval that starts at the sampling instant.

    Attributes
    ----------
    model : PlantModel
        The continuous plant.
    sample_time : float
        Ts in s.
    computation_delay_samples : int
        The delay d.
    Ad, Bd, Cd, Dd : ndarray
        Discrete matrices; inputs ordered as the model's (control inputs first). ``Cd`` and
        ``Dd`` equal the continuous C and D (outputs are read at the sampling instants).
    sample : int
        Index k of the current sample.

    Raises
    ------
    ValueError
        If `sample_time` is not a positive finite number, the delay is not a non-negative
        integer, or a measurement depends directly on the control input (the controller would
        see the control it is computing).

    Examples
    --------
    >>> from inverter_plant.models import l_filter_plant
    >>> from inverter_plant.parameters import LFilterParameters
    >>> params = LFilterParameters()
    >>> plant = DiscretePlant(l_filter_plant(params), params.sample_time)
    >>> for _ in range(3):
    ...     plant.step([10.0], [0.0, 0.0])  # v_inv = 10 V; i_ref = 0, v_ac = 0
    >>> plant.sample, plant.applied_control.tolist()
    (3, [10.0])
    """

    def __init__(
        self,
        model: PlantModel,
        sample_time: float,
        computation_delay_samples: int = 1,
    ) -> None:
        if not isinstance(model, PlantModel):
            raise TypeError(f"model must be a PlantModel, got {type(model).__name__}")
        if (
            isinstance(sample_time, bool)
            or not isinstance(sample_time, numbers.Real)
            or not math.isfinite(sample_time)
            or sample_time <= 0.0
        ):
            raise ValueError(
                f"sample_time must be a positive finite number in s, got {sample_time!r}"
            )
        delay = ComputationDelay(computation_delay_samples, model.n_control)
        system = model.matrices
        n_control = model.n_control
        n_meas = model.n_measurements
        feedthrough = np.asarray(system.D, dtype=float)
        if np.any(feedthrough[:n_meas, :n_control] != 0.0):
            raise ValueError(
                f"{model.name}: measurements {model.measurements} depend directly on the "
                f"control inputs {model.control_inputs}; a sampled controller cannot see them"
            )

        self.model = model
        self.sample_time = float(sample_time)
        self.computation_delay_samples = delay.samples
        self._delay = delay
        self.Ad, self.Bd = settle_instantaneous_states(
            model, *zoh_discretize(system.A, system.B, self.sample_time)
        )
        self.Cd = np.array(system.C, dtype=float)
        self.Dd = feedthrough.copy()

        n_states = model.n_states
        n_exogenous = model.n_exogenous
        self._n_control = n_control
        self._n_exogenous = n_exogenous
        # One work vector [x_k; w_k; u_applied] and one product per quantity, so that a sample
        # costs three small matrix-vector products and allocates only what it returns.
        self._work = np.zeros(n_states + n_exogenous + n_control)
        self._state = self._work[:n_states]
        self._exogenous_slot = self._work[n_states : n_states + n_exogenous]
        self._control_slot = self._work[n_states + n_exogenous :]
        self._state_and_exogenous = self._work[: n_states + n_exogenous]
        self._state_update = np.hstack([self.Ad, self.Bd[:, n_control:], self.Bd[:, :n_control]])
        self._outputs = np.hstack([self.Cd, self.Dd[:, n_control:], self.Dd[:, :n_control]])
        # Measurements: no control feedthrough (checked above): they read x_k and w_k only.
        self._measurements = self._outputs[:n_meas, : n_states + n_exogenous].copy()
        self._state_view = self._state.view()
        self._state_view.flags.writeable = False
        self._next_state = np.zeros(n_states)
        self.sample = 0

    #: What `switch_to` takes from the other plant: everything that depends on the model.
    _MODEL_ATTRIBUTES = (
        "model",
        "Ad",
        "Bd",
        "Cd",
        "Dd",
        "_state_update",
        "_outputs",
        "_measurements",
    )

    def variant(self, model: PlantModel) -> DiscretePlant:
        """The same plant (rate, delay) for another model of the same signals.

        Build it when a run starts, and `switch_to` it at its sample: no matrix exponential
        is then computed while the run goes.
        """
        return DiscretePlant(model, self.sample_time, self.computation_delay_samples)

    def switch_to(self, variant: DiscretePlant) -> None:
        """From this sample on, advance with `variant`'s model (a plant-parameter step).

        The state, the delay line and the sample index stay: the inductor currents and the
        capacitor voltage are continuous across the step.

        Raises
        ------
        ValueError
            If `variant` is not a plant of this class with the same signals, rate and delay.
        """
        check_variant(self, variant)
        for name in self._MODEL_ATTRIBUTES:
            setattr(self, name, getattr(variant, name))

    @property
    def state(self) -> np.ndarray:
        """State ``x_k`` (read-only view, names in ``model.state_names``); set it with `reset`."""
        return self._state_view

    @property
    def applied_control(self) -> np.ndarray:
        """Control held over the current interval ``[k, k+1)``, as a copy.

        With a delay of at least one sample it is already fixed by earlier calls to `step`.
        With no delay it is only known once `step` is called for sample k, so this returns the
        control of the previous interval (what the PWM register holds until rewritten).
        """
        if self.computation_delay_samples == 0:
            return self._control_slot.copy()
        return self._delay.due.copy()

    def reset(self, state: np.ndarray | None = None) -> None:
        """Return to sample 0 with the given state and an empty (zero) delay line.

        Parameters
        ----------
        state : array_like, optional
            Initial state in ``model.state_names`` order; zero when omitted.

        Raises
        ------
        ValueError
            If `state` has the wrong length or is not finite.
        """
        load_state(self._state, state, self.model.state_names)
        self._delay.reset()
        self._work[self._state.size :] = 0.0  # w and the applied control
        self.sample = 0

    def _set_exogenous(self, exogenous: np.ndarray) -> None:
        values = np.asarray(exogenous, dtype=float)
        if values.shape != self._exogenous_slot.shape:
            raise ValueError(
                f"exogenous must have shape ({self._n_exogenous},) for "
                f"{self.model.exogenous_inputs}, got {values.shape}"
            )
        self._exogenous_slot[:] = values

    def _set_applied(self, control: np.ndarray | None) -> None:
        """The control slot: the control applied over ``[k, k+1)`` (see `signals`)."""
        if self.computation_delay_samples == 0:
            if control is not None:
                self._control_slot[:] = np.asarray(control, dtype=float).reshape(self._n_control)
        else:
            self._control_slot[:] = self._delay.due

    def measurement(self, exogenous: np.ndarray) -> np.ndarray:
        """Measurements ``y_k`` from ``x_k`` and the exogenous inputs ``w_k``.

        Parameters
        ----------
        exogenous : array_like, shape (n_exogenous,)
            ``w_k`` in ``model.exogenous_inputs`` order (e.g. a `Timeline` value).

        Returns
        -------
        ndarray, shape (n_measurements,)
            In ``model.measurements`` order.
        """
        self._set_exogenous(exogenous)
        # ndarray.dot: the same BLAS product as ``@`` (bit for bit), with less call overhead.
        return self._measurements.dot(self._state_and_exogenous)

    def signals(self, exogenous: np.ndarray, control: np.ndarray | None = None) -> np.ndarray:
        """All outputs at sample k, including those fed through from the control input.

        Parameters
        ----------
        exogenous : array_like, shape (n_exogenous,)
            ``w_k`` in ``model.exogenous_inputs`` order.
        control : array_like, shape (n_control,), optional
            Only used without computation delay: the control about to be passed to `step` for
            this sample, which is the one applied over ``[k, k+1)``. Omitted, `applied_control`
            is used. With a delay the applied control is fixed by the delay line and this
            argument is ignored.

        Returns
        -------
        ndarray, shape (n_outputs,)
            In ``model.output_names`` order.
        """
        self._set_exogenous(exogenous)
        self._set_applied(control)
        return self._outputs.dot(self._work)

    def step(self, control: np.ndarray, exogenous: np.ndarray) -> None:
        """Advance from ``x_k`` to ``x_{k+1}``.

        Parameters
        ----------
        control : array_like, shape (n_control,)
            Control computed at sample k. It is applied over ``[k+d, k+d+1)`` with ``d =
            computation_delay_samples``.
        exogenous : array_like, shape (n_exogenous,)
            ``w_k``, held over ``[k, k+1)``.

        Raises
        ------
        ValueError
            If an argument has the wrong shape.
        """
        self._set_exogenous(exogenous)
        control = np.asarray(control, dtype=float)
        if control.shape != self._control_slot.shape:
            control = control.reshape(self._n_control)
        self._delay.shift(control, self._control_slot)
        self._state_update.dot(self._work, out=self._next_state)
        self._state[:] = self._next_state
        self.sample += 1


def check_variant(plant, variant) -> None:
    """`variant` can replace `plant`'s model mid-run (same class, signals, rate and delay)."""
    same = (
        type(variant) is type(plant)
        and variant.sample_time == plant.sample_time
        and variant.computation_delay_samples == plant.computation_delay_samples
        and all(
            getattr(variant.model, names) == getattr(plant.model, names)
            for names in ("state_names", "input_names", "output_names", "measurements")
        )
    )
    if not same:
        raise ValueError(
            f"a {type(plant).__name__} can only switch to a plant of its class built for the "
            "same signals, rate and delay (use its variant method)"
        )
