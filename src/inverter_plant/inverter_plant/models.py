"""Continuous-time state-space models of the single-phase inverter plants.

Three plants from the paper, each returned as a `PlantModel` that holds a continuous system
with named states, inputs and outputs (`LabelledSystem`: its matrices and names, so that
validating an experiment and simulating the plant need no python-control; the model's
`control.StateSpace` is made from them when first asked for):

* `l_filter_plant`: DC current control of an L filter,
  ``L di/dt = v_inv - v_ac - R i``;
* `lcl_grid_following_plant`: AC grid-current control through an LCL filter into a stiff grid;
* `grid_forming_plant`: capacitor-voltage control of an LCL filter feeding a load Z_L and a
  load current i_d, with the states, signals and matrices of the paper's section "Robust
  control formulation: Voltage control for LCL filter in Grid forming inverters".

Conventions shared by all plants: the system inputs are the control inputs followed by the
exogenous inputs (references, then disturbances); the system outputs start with the
measurements (what the controller sees, errors first), followed by signals that are only
logged or used by the protection. The inverter is an averaged model: the controller sets the
bridge output voltage ``v_inv`` directly.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .parameters import LclParameters, LFilterParameters

if TYPE_CHECKING:
    import control

__all__ = [
    "PLANT_KINDS",
    "FORMULATIONS",
    "LabelledSystem",
    "PlantModel",
    "l_filter_plant",
    "lcl_grid_following_plant",
    "grid_forming_plant",
    "make_plant",
]

#: Plant kinds accepted by `make_plant`.
PLANT_KINDS: tuple[str, ...] = ("l_filter", "lcl_grid_following", "grid_forming")

#: Control-input formulations of the grid-forming plant (see `grid_forming_plant`).
FORMULATIONS: tuple[str, ...] = ("physical", "paper")


@dataclass(frozen=True, eq=False)
class LabelledSystem:
    """A continuous-time state-space system as its matrices and signal names.

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        ``dx/dt = A x + B u``, ``y = C x + D u``.
    states, inputs, outputs : tuple of str
        The names of ``x``, ``u`` and ``y``, in order.
    name : str

    Raises
    ------
    ValueError
        If the shapes do not agree with each other and with the names.

    Examples
    --------
    >>> system = LabelledSystem([[-1.0]], [[1.0]], [[1.0]], [[0.0]], ("x",), ("u",), ("y",))
    >>> system.statespace().dcgain()
    np.float64(1.0)
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    name: str = ""

    def __post_init__(self) -> None:
        for label in ("A", "B", "C", "D"):
            matrix = np.array(getattr(self, label), dtype=float, ndmin=2)
            matrix.setflags(write=False)  # shared by every user of the model
            object.__setattr__(self, label, matrix)
        for label in ("states", "inputs", "outputs"):
            object.__setattr__(self, label, tuple(getattr(self, label)))
        n, m, p = len(self.states), len(self.inputs), len(self.outputs)
        shapes = {"A": (n, n), "B": (n, m), "C": (p, n), "D": (p, m)}
        for label, shape in shapes.items():
            if getattr(self, label).shape != shape:
                raise ValueError(
                    f"{self.name or 'system'}: {label} is {getattr(self, label).shape}, "
                    f"expected {shape} for {n} states, {m} inputs and {p} outputs"
                )

    @property
    def nstates(self) -> int:
        """Number of states."""
        return len(self.states)

    def statespace(self) -> control.StateSpace:
        """The python-control system (imports python-control)."""
        import control

        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            states=list(self.states),
            inputs=list(self.inputs),
            outputs=list(self.outputs),
            name=self.name or None,
        )


# eq=False: StateSpace compares by identity, so a generated __eq__ would only pretend to
# compare models.
@dataclass(frozen=True, eq=False)
class PlantModel:
    """A continuous-time plant with the roles of its signals.

    Parameters
    ----------
    name : str
        Short identifier of the plant, e.g. ``"grid_forming"``.
    matrices : LabelledSystem
        The continuous-time system with named states, inputs and outputs. Its inputs are
        ``control_inputs + exogenous_inputs``; its outputs start with `measurements`. The
        model's `system` is its `control.StateSpace`, made when first used.
    control_inputs : tuple of str
        Inputs set by the controller.
    exogenous_inputs : tuple of str
        References and disturbances, in the order the experiment timeline supplies them.
    measurements : tuple of str
        Outputs fed to the controller; they are the first outputs of `system`.
    current_signals : tuple of str
        Outputs (A) checked against the over-current limit.
    voltage_signals : tuple of str
        Outputs (V) checked against the over-voltage limit.
    formulation : str
        How the control input is defined: ``"physical"`` (the bridge voltage) or ``"paper"``
        (the grid-forming paper's ``u := v_inv - v``).
    instantaneous_states : tuple of (str, tuple of float)
        States that follow the inputs at once: over every sample interval the state equals
        the given combination of the held inputs (in `input_names` order), and the sampled
        plant ends the interval there. The continuous `system` holds such a state (its row
        and column of A and its row of B are zero), so nothing else depends on it. The
        open-circuit load branch of `grid_forming_plant` is the one case (see there).

    Raises
    ------
    ValueError
        If the system is not continuous, or the signal roles do not match its input and
        output names as described above.

    Examples
    --------
    >>> model = grid_forming_plant(LclParameters())
    >>> model.measurements
    ('v_err', 'i', 'i_inv')
    >>> model.output_index("v")
    3
    """

    name: str
    matrices: LabelledSystem
    control_inputs: tuple[str, ...]
    exogenous_inputs: tuple[str, ...]
    measurements: tuple[str, ...]
    current_signals: tuple[str, ...] = ()
    voltage_signals: tuple[str, ...] = ()
    formulation: str = "physical"
    instantaneous_states: tuple[tuple[str, tuple[float, ...]], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.matrices, LabelledSystem):
            raise ValueError(f"{self.name}: matrices must be a LabelledSystem")
        for role in (
            "control_inputs",
            "exogenous_inputs",
            "measurements",
            "current_signals",
            "voltage_signals",
        ):
            object.__setattr__(self, role, tuple(getattr(self, role)))
        inputs = self.control_inputs + self.exogenous_inputs
        if self.matrices.inputs != inputs:
            raise ValueError(
                f"{self.name}: system inputs {list(self.matrices.inputs)} must be control_inputs "
                f"+ exogenous_inputs {list(inputs)}"
            )
        outputs = self.matrices.outputs
        if outputs[: len(self.measurements)] != self.measurements:
            raise ValueError(
                f"{self.name}: system outputs {list(outputs)} must start with the measurements "
                f"{list(self.measurements)}"
            )
        for role in ("current_signals", "voltage_signals"):
            missing = [name for name in getattr(self, role) if name not in outputs]
            if missing:
                raise ValueError(f"{self.name}: {role} {missing} are not outputs of the system")
        if self.formulation not in FORMULATIONS:
            raise ValueError(
                f"{self.name}: formulation must be one of {FORMULATIONS}, got {self.formulation!r}"
            )
        states = self.matrices.states
        a, b = self.matrices.A, self.matrices.B
        for name, coefficients in self.instantaneous_states:
            if name not in states or len(coefficients) != len(inputs):
                raise ValueError(
                    f"{self.name}: instantaneous state {name!r} must be a state with one "
                    f"coefficient per input {list(inputs)}"
                )
            j = states.index(name)
            if np.any(a[j]) or np.any(a[:, j]) or np.any(b[j]) or coefficients[0] != 0.0:
                raise ValueError(
                    f"{self.name}: instantaneous state {name!r} must be held by the system "
                    "(zero row and column of A, zero row of B) and not follow the control"
                )

    @functools.cached_property
    def system(self) -> control.StateSpace:
        """The continuous-time `control.StateSpace` (python-control is imported here)."""
        return self.matrices.statespace()

    @property
    def n_states(self) -> int:
        """Number of states."""
        return self.matrices.nstates

    @property
    def n_control(self) -> int:
        """Number of control inputs."""
        return len(self.control_inputs)

    @property
    def n_exogenous(self) -> int:
        """Number of exogenous inputs."""
        return len(self.exogenous_inputs)

    @property
    def n_measurements(self) -> int:
        """Number of measurements (the first outputs)."""
        return len(self.measurements)

    @property
    def state_names(self) -> tuple[str, ...]:
        """State names in state-vector order."""
        return self.matrices.states

    @property
    def input_names(self) -> tuple[str, ...]:
        """All input names: ``control_inputs + exogenous_inputs``."""
        return self.matrices.inputs

    @property
    def output_names(self) -> tuple[str, ...]:
        """All output names; the measurements come first."""
        return self.matrices.outputs

    @functools.cached_property
    def _output_positions(self) -> dict[str, int]:
        return {name: k for k, name in enumerate(self.output_names)}

    def output_index(self, name: str) -> int:
        """Position of an output in the output vector.

        Parameters
        ----------
        name : str
            Output name.

        Returns
        -------
        int
            Index into the output vector.

        Raises
        ------
        KeyError
            If `name` is not an output (the message lists the outputs).
        """
        try:
            return self._output_positions[name]
        except KeyError:
            raise KeyError(
                f"{name!r} is not an output of {self.name}; outputs are {self.output_names}"
            ) from None

    def input_index(self, name: str) -> int:
        """Position of an input in the input vector (control inputs first).

        Parameters
        ----------
        name : str
            Input name.

        Returns
        -------
        int
            Index into the input vector.

        Raises
        ------
        KeyError
            If `name` is not an input.
        """
        if name not in self.input_names:
            raise KeyError(
                f"{name!r} is not an input of {self.name}; inputs are {self.input_names}"
            )
        return self.input_names.index(name)

    def state_index(self, name: str) -> int:
        """Position of a state in the state vector.

        Parameters
        ----------
        name : str
            State name.

        Returns
        -------
        int
            Index into the state vector.

        Raises
        ------
        KeyError
            If `name` is not a state.
        """
        if name not in self.state_names:
            raise KeyError(f"{name!r} is not a state of {self.name}; states are {self.state_names}")
        return self.state_names.index(name)


def _require(params: object, expected: type, function: str) -> None:
    if not isinstance(params, expected):
        raise TypeError(f"{function} needs {expected.__name__}, got {type(params).__name__}")


def l_filter_plant(params: LFilterParameters) -> PlantModel:
    """L-filter plant for DC current control.

    One state, the inductor current ``i``, with ``L di/dt = v_inv - v_ac - R i``. The grid (or
    load) voltage ``v_ac`` is a disturbance and ``i_ref`` the current reference.

    Parameters
    ----------
    params : LFilterParameters
        Inductance, resistance and rates.

    Returns
    -------
    PlantModel
        States ``(i,)``; inputs ``(v_inv, i_ref, v_ac)``; outputs ``(i_err, i, v_inv)`` with the
        measurement ``i_err = i_ref - i``.

    Raises
    ------
    TypeError
        If `params` is not `LFilterParameters`.

    Examples
    --------
    >>> model = l_filter_plant(LFilterParameters())
    >>> float(model.system.dcgain()[model.output_index("i"), 0])  # 1 / R
    5.0
    """
    _require(params, LFilterParameters, "l_filter_plant")
    inductance, resistance = params.inductance, params.resistance
    a = np.array([[-resistance / inductance]])
    # Inputs: v_inv, i_ref, v_ac.
    b = np.array([[1.0 / inductance, 0.0, -1.0 / inductance]])
    # Outputs: i_err = i_ref - i, i, v_inv.
    c = np.array([[-1.0], [1.0], [0.0]])
    d = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    system = LabelledSystem(
        a, b, c, d, ["i"], ["v_inv", "i_ref", "v_ac"], ["i_err", "i", "v_inv"], "l_filter"
    )
    return PlantModel(
        name="l_filter",
        matrices=system,
        control_inputs=("v_inv",),
        exogenous_inputs=("i_ref", "v_ac"),
        measurements=("i_err",),
        current_signals=("i",),
        voltage_signals=(),
        formulation="physical",
    )


def lcl_grid_following_plant(params: LclParameters) -> PlantModel:
    """LCL-filter plant of a grid-following inverter (grid-current control).

    States: inverter current ``i_inv``, capacitor voltage ``v_c`` and grid current ``i_g``::

        L_i di_inv/dt = v_inv - v_c - R_i i_inv
        C   dv_c/dt   = i_inv - i_g
        L_g di_g/dt   = v_c - v_g - R_g i_g

    The grid voltage ``v_g`` is a disturbance; ``i_ref`` is the grid-current reference.

    Parameters
    ----------
    params : LclParameters
        Filter values; `load_resistance` is not used.

    Returns
    -------
    PlantModel
        Inputs ``(v_inv, i_ref, v_g)``; outputs ``(i_err, i_inv, v_c, i_g, v_inv)`` with the
        measurement ``i_err = i_ref - i_g``.

    Raises
    ------
    TypeError
        If `params` is not `LclParameters`.

    Examples
    --------
    >>> model = lcl_grid_following_plant(LclParameters())
    >>> model.state_names
    ('i_inv', 'v_c', 'i_g')
    """
    _require(params, LclParameters, "lcl_grid_following_plant")
    l_i, r_i = params.inverter_inductance, params.inverter_resistance
    l_g, r_g = params.grid_inductance, params.grid_resistance
    cap = params.capacitance
    a = np.array(
        [
            [-r_i / l_i, -1.0 / l_i, 0.0],
            [1.0 / cap, 0.0, -1.0 / cap],
            [0.0, 1.0 / l_g, -r_g / l_g],
        ]
    )
    # Inputs: v_inv, i_ref, v_g.
    b = np.array(
        [
            [1.0 / l_i, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0 / l_g],
        ]
    )
    # Outputs: i_err = i_ref - i_g, i_inv, v_c, i_g, v_inv.
    c = np.array(
        [
            [0.0, 0.0, -1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 0.0],
        ]
    )
    d = np.zeros((5, 3))
    d[0, 1] = 1.0  # i_err includes i_ref
    d[4, 0] = 1.0  # v_inv passes straight through
    system = LabelledSystem(
        a,
        b,
        c,
        d,
        ["i_inv", "v_c", "i_g"],
        ["v_inv", "i_ref", "v_g"],
        ["i_err", "i_inv", "v_c", "i_g", "v_inv"],
        "lcl_grid_following",
    )
    return PlantModel(
        name="lcl_grid_following",
        matrices=system,
        control_inputs=("v_inv",),
        exogenous_inputs=("i_ref", "v_g"),
        measurements=("i_err",),
        current_signals=("i_inv", "i_g"),
        voltage_signals=("v_c",),
        formulation="physical",
    )


def grid_forming_plant(
    params: LclParameters, formulation: str = "physical", load_conductance: float | None = None
) -> PlantModel:
    """LCL-filter plant of a grid-forming inverter (capacitor-voltage control).

    States exactly as in the paper: inverter current ``i_inv``, load-branch current ``i`` and
    capacitor voltage ``v``. The load branch is L_g and R_g in series with the load Z_L, which
    also carries the load current ``i_d`` (the paper's ``v = (i + i_d) Z_L + i (s L_g + R_g)``)::

        L_i di_inv/dt = v_inv - v - R_i i_inv
        L_g di/dt     = v - (R_g + Z_L) i - Z_L i_d
        C   dv/dt     = i_inv - i

    Parameters
    ----------
    params : LclParameters
        Filter values; `load_resistance` is Z_L.
    formulation : {"physical", "paper"}, default "physical"
        ``"physical"``: the control input is the bridge voltage ``v_inv``. ``"paper"``: the
        control input is the paper's ``u := v_inv - v``, so ``di_inv/dt = -R_i/L_i i_inv +
        u/L_i`` and the A and B matrices are the printed ones; the output ``v_inv = u + v``
        then has a direct term from ``u``.
    load_conductance : float, optional
        The load as a conductance G in S instead of `load_resistance`: ``Z_L = 1 / G`` for
        G > 0, and G = 0 is the open circuit (see Notes). None (default): ``Z_L =
        load_resistance``.

    Returns
    -------
    PlantModel
        Inputs ``(v_inv or u, v_ref, i_d)``; outputs ``(v_err, i, i_inv, v, v_inv)``, the first
        three being the paper's measurements ``(v* - v, i, i_inv)``.

    Raises
    ------
    ValueError
        If `formulation` is not one of `FORMULATIONS`.
    TypeError
        If `params` is not `LclParameters`.

    Notes
    -----
    Both formulations describe the same circuit: substituting ``u = v_inv - v`` turns one into
    the other (``A_physical = A_paper - B_u C_v``). They differ once sampled: a zero-order hold
    on ``u`` is not a hold on ``v_inv``, because ``v`` moves within the sample. A PWM bridge
    holds ``v_inv``, so simulate with ``"physical"``; ``"paper"`` reproduces the printed
    matrices for synthesis, and its controller output must be converted with ``v_inv = u + v``.

    The open circuit (``load_conductance=0``) is the limit G -> 0 of the circuit, which no
    finite resistance gives exactly: the load branch's time constant ``L_g G / (1 + R_g G)``
    goes to 0, so the branch current settles at once to the current the load node lets
    through, ``i = -i_d``, and the capacitor then sees ``C dv/dt = i_inv + i_d``. The model
    holds ``i`` in the continuous system and declares it an instantaneous state
    (`PlantModel.instantaneous_states`): the sampled plants carry ``i`` unchanged into the
    sampling instant (an inductor current is continuous) and end every interval at ``-i_d``
    of that interval, which is the exact ZOH limit (the transient of ``i`` carries a charge
    ``(i_k + i_d) L_g G`` into C, 0 in the limit). With ``i_d = 0`` the open load draws no
    current from the next sample on.

    Examples
    --------
    >>> model = grid_forming_plant(LclParameters(), formulation="paper")
    >>> model.input_names
    ('u', 'v_ref', 'i_d')
    >>> model.system.A[0].tolist()  # di_inv/dt does not see v in the paper's formulation
    [-66.66666666666667, 0.0, 0.0]
    """
    _require(params, LclParameters, "grid_forming_plant")
    if formulation not in FORMULATIONS:
        raise ValueError(
            f"formulation must be one of {', '.join(map(repr, FORMULATIONS))}, got {formulation!r}"
        )
    l_i, r_i = params.inverter_inductance, params.inverter_resistance
    l_g, r_g = params.grid_inductance, params.grid_resistance
    cap, z_load = params.capacitance, params.load_resistance
    if load_conductance is not None:
        if not load_conductance >= 0.0 or not np.isfinite(load_conductance):
            raise ValueError(
                f"load_conductance must be a non-negative finite number in S, got "
                f"{load_conductance!r}"
            )
        if load_conductance == 0.0:
            return _open_circuit_plant(params, formulation)
        z_load = 1.0 / load_conductance
    paper = formulation == "paper"
    a = np.array(
        [
            # With u := v_inv - v the capacitor voltage moves into the control input.
            [-r_i / l_i, 0.0, 0.0 if paper else -1.0 / l_i],
            [0.0, -(r_g + z_load) / l_g, 1.0 / l_g],
            [1.0 / cap, -1.0 / cap, 0.0],
        ]
    )
    # Inputs: control (u or v_inv), v_ref, i_d. The reference does not drive the plant.
    b = np.array(
        [
            [1.0 / l_i, 0.0, 0.0],
            [0.0, 0.0, -z_load / l_g],
            [0.0, 0.0, 0.0],
        ]
    )
    return _grid_forming_model(a, b, formulation)


def _open_circuit_plant(params: LclParameters, formulation: str) -> PlantModel:
    """The grid-forming plant with its load open (see `grid_forming_plant`, Notes)."""
    l_i, r_i, cap = params.inverter_inductance, params.inverter_resistance, params.capacitance
    paper = formulation == "paper"
    a = np.array(
        [
            [-r_i / l_i, 0.0, 0.0 if paper else -1.0 / l_i],
            [0.0, 0.0, 0.0],  # i is held here and set by the sampled plant
            [1.0 / cap, 0.0, 0.0],  # C dv/dt = i_inv - i with i = -i_d
        ]
    )
    b = np.array(
        [
            [1.0 / l_i, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0 / cap],
        ]
    )
    return _grid_forming_model(a, b, formulation, (("i", (0.0, 0.0, -1.0)),))


def _grid_forming_model(
    a: np.ndarray, b: np.ndarray, formulation: str, instantaneous_states=()
) -> PlantModel:
    """The grid-forming PlantModel around its A and B (C and D are those of every load)."""
    paper = formulation == "paper"
    # Outputs: v_err = v_ref - v, i, i_inv, v, v_inv.
    c = np.array(
        [
            [0.0, 0.0, -1.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            # v_inv = u + v in the paper's formulation, the control input itself otherwise.
            [0.0, 0.0, 1.0 if paper else 0.0],
        ]
    )
    d = np.zeros((5, 3))
    d[0, 1] = 1.0  # v_err includes v_ref
    d[4, 0] = 1.0  # v_inv contains the control input in both formulations
    control_input = "u" if paper else "v_inv"
    system = LabelledSystem(
        a,
        b,
        c,
        d,
        ["i_inv", "i", "v"],
        [control_input, "v_ref", "i_d"],
        ["v_err", "i", "i_inv", "v", "v_inv"],
        "grid_forming",
    )
    return PlantModel(
        name="grid_forming",
        matrices=system,
        control_inputs=(control_input,),
        exogenous_inputs=("v_ref", "i_d"),
        measurements=("v_err", "i", "i_inv"),
        current_signals=("i_inv", "i"),
        voltage_signals=("v",),
        formulation=formulation,
        instantaneous_states=instantaneous_states,
    )


def make_plant(
    kind: str,
    params: LFilterParameters | LclParameters,
    formulation: str = "physical",
    load_conductance: float | None = None,
) -> PlantModel:
    """Build a plant by kind name, e.g. from a ROS parameter.

    Parameters
    ----------
    kind : {"l_filter", "lcl_grid_following", "grid_forming"}
        Which plant; see `PLANT_KINDS`.
    params : LFilterParameters or LclParameters
        `LFilterParameters` for ``"l_filter"``, `LclParameters` for the other two.
    formulation : {"physical", "paper"}, default "physical"
        Control-input formulation. Only the grid-forming plant has a ``"paper"`` formulation;
        the other two plants take the bridge voltage as control input, as in the paper.
    load_conductance : float, optional
        Grid-forming only: the load as a conductance (S; 0 is an open circuit), see
        `grid_forming_plant`.

    Returns
    -------
    PlantModel
        The requested plant.

    Raises
    ------
    ValueError
        If `kind` is not in `PLANT_KINDS`, or `formulation` is not valid for that kind.
    TypeError
        If `params` has the wrong type for `kind`.

    Examples
    --------
    >>> make_plant("lcl_grid_following", LclParameters()).control_inputs
    ('v_inv',)
    """
    if kind not in PLANT_KINDS:
        raise ValueError(
            f"unknown plant kind {kind!r}; valid kinds are {', '.join(map(repr, PLANT_KINDS))}"
        )
    if kind == "grid_forming":
        return grid_forming_plant(params, formulation, load_conductance)
    if load_conductance is not None:
        raise ValueError(f"plant kind {kind!r} has no load conductance")
    if formulation != "physical":
        raise ValueError(
            f"plant kind {kind!r} has only the 'physical' formulation, got {formulation!r}"
        )
    if kind == "l_filter":
        return l_filter_plant(params)
    return lcl_grid_following_plant(params)
