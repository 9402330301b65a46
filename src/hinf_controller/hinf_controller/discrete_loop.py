"""The sampled closed loop of a plant and a discrete controller, with the computation delay.

`discrete_closed_loop` builds it (the delay from `inverter_plant.computation_delay`) and
`discrete_stability` says whether it is stable: the check every design passes before it runs.

Sign convention: controllers act in POSITIVE feedback, ``u = K y``, as in SLICOT and
``control.hinfsyn``; the measurement already contains the error.
"""

from __future__ import annotations

import control
import numpy as np

from inverter_plant.computation_delay import ComputationDelay
from inverter_plant.computation_delay import delay_samples as delay_samples_of


def discrete_closed_loop(
    plant_d: control.StateSpace,
    controller_d: control.StateSpace,
    delay_samples: int = 1,
) -> control.StateSpace:
    """Sampled closed loop of a plant and a controller in positive feedback.

    The controller output reaches the plant input through `delay_samples`
    unit delays (``z^-1`` each; one sample models the computation delay of
    a DSP that applies ``u_k`` at the next sampling instant)::

        u_plant = z^-delay_samples * K y + d,   y = P u_plant

    The controller acts in POSITIVE feedback (``u = K y``, the SLICOT and
    ``control.hinfsyn`` convention: the measurement already contains the
    error ``r - y``).

    Parameters
    ----------
    plant_d : StateSpace
        Discrete-time plant; inputs: the control inputs only, outputs: the
        measurements.
    controller_d : StateSpace
        Discrete-time controller with the same sample time, as many inputs
        as the plant has outputs and as many outputs as it has inputs.
    delay_samples : int, optional
        Number of unit delays between controller output and plant input.

    Returns
    -------
    StateSpace
        Closed loop from an additive disturbance ``d`` at the plant input to
        the measurements ``y``.  States: plant, then controller, then delay
        line (oldest sample last).  Its ``A`` matrix decides stability.

    Raises
    ------
    ValueError
        If the systems are not discrete-time with equal sample times, their
        sizes do not match, `delay_samples` is negative, or the loop has no
        well-defined solution (``I - D_plant D_controller`` singular with no
        delay).

    Examples
    --------
    >>> import control as ct
    >>> plant = ct.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 1e-3)
    >>> gain = ct.ss([], [], [], [[-0.25]], 1e-3)
    >>> discrete_closed_loop(plant, gain, delay_samples=0).A
    array([[0.25]])
    """
    for label, sys in (("plant_d", plant_d), ("controller_d", controller_d)):
        if not isinstance(sys, control.StateSpace) or not sys.isdtime(strict=True):
            raise ValueError(f"{label} must be a discrete-time StateSpace")
    if not np.isclose(float(plant_d.dt), float(controller_d.dt), rtol=1e-9, atol=0.0):
        raise ValueError(f"sample times differ: {plant_d.dt} and {controller_d.dt}")
    if controller_d.ninputs != plant_d.noutputs or controller_d.noutputs != plant_d.ninputs:
        raise ValueError(
            f"controller is {controller_d.noutputs}x{controller_d.ninputs} (outputs x inputs), "
            f"plant needs {plant_d.ninputs}x{plant_d.noutputs}"
        )
    delay = ComputationDelay(delay_samples_of(delay_samples, "delay_samples"), plant_d.ninputs)

    dt = plant_d.dt
    # Controller followed by the delay line, as one system from y to u.
    feedback_path = control.series(
        control.ss(controller_d.A, controller_d.B, controller_d.C, controller_d.D, dt),
        delay.statespace(dt),
    )
    Ap, Bp, Cp, Dp = (
        np.asarray(M, dtype=float) for M in (plant_d.A, plant_d.B, plant_d.C, plant_d.D)
    )
    Ak, Bk, Ck, Dk = (
        np.asarray(M, dtype=float)
        for M in (feedback_path.A, feedback_path.B, feedback_path.C, feedback_path.D)
    )
    # y = Cp xp + Dp (u + d), u = Ck xk + Dk y  =>  (I - Dp Dk) y = Cp xp + Dp Ck xk + Dp d.
    loop = np.eye(plant_d.noutputs) - Dp @ Dk
    if np.linalg.cond(loop) > 1e12:
        raise ValueError("the loop is ill-posed: I - D_plant D_controller is singular")
    y_state = np.linalg.solve(loop, np.hstack([Cp, Dp @ Ck]))
    y_input = np.linalg.solve(loop, Dp)
    u_state = np.hstack([np.zeros((plant_d.ninputs, Ap.shape[0])), Ck]) + Dk @ y_state
    u_input = Dk @ y_input
    n_plant = Ap.shape[0]
    A = np.block(
        [
            [Ap, np.zeros((n_plant, Ak.shape[0]))],
            [np.zeros((Ak.shape[0], n_plant)), Ak],
        ]
    )
    A[:n_plant] += Bp @ u_state
    A[n_plant:] += Bk @ y_state
    B = np.vstack([Bp @ (u_input + np.eye(plant_d.ninputs)), Bk @ y_input])
    return control.ss(
        A,
        B,
        y_state,
        y_input,
        dt,
        inputs=[f"{label}_disturbance" for label in plant_d.input_labels],
        outputs=plant_d.output_labels,
    )


def discrete_stability(
    plant_d: control.StateSpace,
    controller_d: control.StateSpace,
    delay_samples: int = 1,
) -> tuple[bool, float]:
    """Stability of the sampled loop built by `discrete_closed_loop`.

    Parameters
    ----------
    plant_d, controller_d, delay_samples
        As for `discrete_closed_loop` (positive feedback, ``u = K y``).

    Returns
    -------
    stable : bool
        True if every closed-loop pole lies strictly inside the unit circle.
    spectral_radius : float
        Largest closed-loop pole magnitude (0 for a loop without states).

    Raises
    ------
    ValueError
        As for `discrete_closed_loop`.

    Examples
    --------
    >>> import control as ct
    >>> plant = ct.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 1e-3)
    >>> gain = ct.ss([], [], [], [[-0.25]], 1e-3)
    >>> discrete_stability(plant, gain, delay_samples=0)
    (True, 0.25)
    """
    A = discrete_closed_loop(plant_d, controller_d, delay_samples).A
    radius = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
    return radius < 1.0, radius
