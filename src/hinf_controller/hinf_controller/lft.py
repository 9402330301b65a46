"""Linear fractional representations of the sampled plant over its real uncertain parameters.

A :class:`LinearFractional` is a matrix function of real scalars ``delta`` written as an upper
LFT, ``F(delta) = D + C Delta (I - A Delta)^-1 B`` with ``Delta = diag(delta[index])`` (each
scalar repeated as often as it occurs). Sums, products, stacking and inverses of such functions
are again LFTs; :meth:`LinearFractional.evaluate` gives the matrix at a point, which is how
every construction here is checked against the direct computation.

The plant's parameters enter the ZOH-sampled matrices ``Phi = e^{A T}`` nonlinearly, which no
finite LFT represents. :func:`sampled_plant_lft` represents instead one step of the 3-stage
Radau IIA collocation (order 5, L-stable, stiffly accurate) with the input held over the
sample, applied to the plant written as a descriptor system ``E dx/dt = A x + B u`` whose
``E`` and ``A`` are affine in the physical values (``L_i, C, L_g, R_i, R_g`` and the load
conductance ``G``: the load voltage is an algebraic variable, ``0 = i - G v_L``, so an open
circuit ``G = 0`` is a regular point). Solving the stage equations is an LFT inverse, so the
result is an exact LFT of the Radau-sampled plant; its distance to the exact ZOH plant is
measured by :func:`radau_zoh_residual`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = [
    "LinearFractional",
    "descriptor_plant",
    "radau_sampled_plant",
    "sampled_plant_lft",
    "radau_zoh_residual",
]

# Radau IIA, 3 stages (Hairer & Wanner, Solving ODEs II, table IV.5.6).
_S6 = math.sqrt(6.0)
RADAU_A = np.array(
    [
        [(88 - 7 * _S6) / 360, (296 - 169 * _S6) / 1800, (-2 + 3 * _S6) / 225],
        [(296 + 169 * _S6) / 1800, (88 + 7 * _S6) / 360, (-2 - 3 * _S6) / 225],
        [(16 - _S6) / 36, (16 + _S6) / 36, 1 / 9],
    ]
)


@dataclass(frozen=True)
class LinearFractional:
    """``F(delta) = D + C Delta (I - A Delta)^-1 B``, ``Delta = diag(delta[index])``.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray
        The interconnection: ``z = A w + B u``, ``y = C w + D u``, ``w = Delta z``.
    index : numpy.ndarray of int
        Which scalar each row of ``Delta`` is.

    Examples
    --------
    >>> x = LinearFractional.affine(np.zeros((1, 1)), {0: np.ones((1, 1))})
    >>> (x @ x + 2.0 * LinearFractional.constant(np.eye(1))).evaluate([3.0])
    array([[11.]])
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    index: np.ndarray

    # ``matrix @ lft`` must reach __rmatmul__ instead of numpy's elementwise machinery.
    __array_ufunc__ = None

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of the matrix it represents."""
        return self.D.shape

    @property
    def size(self) -> int:
        """Number of rows of ``Delta``."""
        return self.index.size

    @classmethod
    def constant(cls, matrix) -> LinearFractional:
        """A matrix that depends on no scalar."""
        D = np.atleast_2d(np.asarray(matrix, dtype=float))
        p, m = D.shape
        return cls(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), D, np.zeros(0, int))

    @classmethod
    def affine(cls, base, terms: Mapping[int, np.ndarray]) -> LinearFractional:
        """``base + sum(delta[i] * terms[i])``, each term realized with its rank."""
        D = np.atleast_2d(np.asarray(base, dtype=float))
        rows, cols, index = [], [], []
        for i, term in terms.items():
            u, s, vt = np.linalg.svd(np.atleast_2d(np.asarray(term, dtype=float)))
            rank = int(np.sum(s > 1e-14 * max(s.max(initial=0.0), 1e-300)))
            root = np.sqrt(s[:rank])
            rows.append(vt[:rank] * root[:, None])
            cols.append(u[:, :rank] * root[None, :])
            index += [i] * rank
        n = len(index)
        B = np.vstack(rows) if n else np.zeros((0, D.shape[1]))
        C = np.hstack(cols) if n else np.zeros((D.shape[0], 0))
        return cls(np.zeros((n, n)), B, C, D, np.asarray(index, dtype=int))

    def evaluate(self, delta) -> np.ndarray:
        """The matrix at ``delta``.

        Raises
        ------
        numpy.linalg.LinAlgError
            If the LFT is ill-posed there (``I - A Delta`` singular).
        """
        if not self.size:
            return self.D.copy()
        values = np.asarray(delta, dtype=float)[self.index]
        loop = np.eye(self.size) - self.A * values[None, :]
        return self.D + (self.C * values[None, :]) @ np.linalg.solve(loop, self.B)

    def __add__(self, other: LinearFractional) -> LinearFractional:
        other = _as_lft(other)
        return LinearFractional(
            scipy.linalg.block_diag(self.A, other.A),
            np.vstack([self.B, other.B]),
            np.hstack([self.C, other.C]),
            self.D + other.D,
            np.concatenate([self.index, other.index]),
        )

    def __neg__(self) -> LinearFractional:
        return LinearFractional(self.A, self.B, -self.C, -self.D, self.index)

    def __sub__(self, other: LinearFractional) -> LinearFractional:
        return self + (-_as_lft(other))

    def __rmul__(self, scalar: float) -> LinearFractional:
        return LinearFractional(self.A, self.B, scalar * self.C, scalar * self.D, self.index)

    def __matmul__(self, other) -> LinearFractional:
        if not isinstance(other, LinearFractional):
            matrix = np.atleast_2d(np.asarray(other, dtype=float))
            return LinearFractional(self.A, self.B @ matrix, self.C, self.D @ matrix, self.index)
        # u -> other -> self: w = [w_self; w_other].
        n1 = self.size
        A = np.block(
            [
                [self.A, self.B @ other.C],
                [np.zeros((other.size, n1)), other.A],
            ]
        )
        return LinearFractional(
            A,
            np.vstack([self.B @ other.D, other.B]),
            np.hstack([self.C, self.D @ other.C]),
            self.D @ other.D,
            np.concatenate([self.index, other.index]),
        )

    def __rmatmul__(self, matrix) -> LinearFractional:
        matrix = np.atleast_2d(np.asarray(matrix, dtype=float))
        return LinearFractional(self.A, self.B, matrix @ self.C, matrix @ self.D, self.index)

    def inverse(self) -> LinearFractional:
        """``F(delta)^-1``, an LFT when ``D = F(0)`` is invertible."""
        D_inv = np.linalg.inv(self.D)
        return LinearFractional(
            self.A - self.B @ D_inv @ self.C,
            self.B @ D_inv,
            -D_inv @ self.C,
            D_inv,
            self.index,
        )

    @staticmethod
    def block_diagonal(parts: Sequence[LinearFractional]) -> LinearFractional:
        """``diag(parts)``."""
        return LinearFractional(
            scipy.linalg.block_diag(*[p.A for p in parts]),
            scipy.linalg.block_diag(*[p.B for p in parts]),
            scipy.linalg.block_diag(*[p.C for p in parts]),
            scipy.linalg.block_diag(*[p.D for p in parts]),
            np.concatenate([p.index for p in parts]),
        )


def _as_lft(value) -> LinearFractional:
    return value if isinstance(value, LinearFractional) else LinearFractional.constant(value)


#: Descriptor variables of each plant: the differential states (the plant model's state order)
#: and, for the grid-forming plant, the load voltage v_L as an algebraic variable.
_DIFFERENTIAL_STATES = {"l_filter": 1, "lcl_grid_following": 3, "grid_forming": 3}


def descriptor_plant(
    kind: str, values: Mapping[str, float], formulation: str = "physical"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The plant from its control input as ``E dx/dt = A x + B u``, affine in the values.

    Parameters
    ----------
    kind : str
        ``grid_forming``, ``lcl_grid_following`` or ``l_filter``.
    values : mapping
        Physical values: the plant parameter names (``inverter_inductance``...) and, for the
        grid-forming plant, ``load_conductance`` (S; 0 is an open circuit).
    formulation : str
        Grid-forming control input, ``physical`` (``v_inv``) or ``paper`` (``v_inv - v``).

    Returns
    -------
    E, A, B : numpy.ndarray
    n_states : int
        The first ``n_states`` variables are the plant model's states, in its order.
    """
    if kind == "l_filter":
        E = np.array([[values["inductance"]]])
        A = np.array([[-values["resistance"]]])
        return E, A, np.array([[1.0]]), 1
    l_i, r_i = values["inverter_inductance"], values["inverter_resistance"]
    l_g, r_g, cap = values["grid_inductance"], values["grid_resistance"], values["capacitance"]
    if kind == "lcl_grid_following":
        # (i_inv, v_c, i_g); the grid voltage is an exogenous input, not part of the loop.
        E = np.diag([l_i, cap, l_g])
        A = np.array([[-r_i, -1.0, 0.0], [1.0, 0.0, -1.0], [0.0, 1.0, -r_g]])
        return E, A, np.array([[1.0], [0.0], [0.0]]), 3
    if kind != "grid_forming":
        raise ValueError(f"no descriptor model for plant kind {kind!r}")
    # (i_inv, i, v, v_L): L_g di/dt = v - R_g i - v_L and 0 = i - G v_L (the load).
    g = values["load_conductance"]
    E = np.diag([l_i, l_g, cap, 0.0])
    A = np.array(
        [
            [-r_i, 0.0, 0.0 if formulation == "paper" else -1.0, 0.0],
            [0.0, -r_g, 1.0, -1.0],
            [1.0, -1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, -g],
        ]
    )
    return E, A, np.array([[1.0], [0.0], [0.0], [0.0]]), 3


def _radau_operators():
    """Constant matrices of the Radau step, stage values X = T^-1 R [x; u].

    Stage equations with ``K = (a^-1 (X - 1 x)) / h`` (stiffly accurate: x+ is the last stage)::

        (a^-1 (x) E - h I (x) A) X = (a^-1 1 (x) E) x + h (1 (x) B) u
    """
    a_inv = np.linalg.inv(RADAU_A)
    ones = np.ones((3, 1))
    return a_inv, a_inv @ ones, ones


def radau_sampled_plant(E, A, B, n_states: int, sample_time: float) -> np.ndarray:
    """``[Phi, Gamma]`` of one Radau IIA step of ``E dx/dt = A x + B u``, u held.

    Returns
    -------
    numpy.ndarray
        ``n_states x (n_states + n_inputs)``: the next differential states from the current
        ones and the held input.
    """
    n = A.shape[0]
    a_inv, a_inv_ones, ones = _radau_operators()
    T = np.kron(a_inv, E) - sample_time * np.kron(np.eye(3), A)
    embed = np.eye(n)[:, :n_states]
    right = np.hstack([np.kron(a_inv_ones, E @ embed), sample_time * np.kron(ones, B)])
    stages = np.linalg.solve(T, right)
    return stages[2 * n : 2 * n + n_states]


def sampled_plant_lft(
    kind: str,
    nominal: Mapping[str, float],
    uncertain: Sequence,
    sample_time: float,
    formulation: str = "physical",
) -> LinearFractional:
    """The Radau-sampled ``[Phi, Gamma]`` as an LFT of the normalized parameters.

    Parameters
    ----------
    kind, formulation
        As for :func:`descriptor_plant`.
    nominal : mapping
        Physical values at ``delta = 0`` (every name :func:`descriptor_plant` reads).
    uncertain : sequence of hinf_controller.operating_set.UncertainParameter
        Scalar ``i`` of the LFT is ``uncertain[i]``'s ``delta``; its value is
        ``nominal + linear delta + quadratic delta^2``.
    sample_time : float
        s.

    Returns
    -------
    LinearFractional
        ``n_states x (n_states + 1)``.
    """
    E0, A0, B, n_states = descriptor_plant(kind, nominal, formulation)
    n = A0.shape[0]
    # E and A are affine in each physical value: a unit change gives the derivative.
    derivatives = []
    for parameter in uncertain:
        bumped = dict(nominal)
        bumped[parameter.name] = nominal[parameter.name] + 1.0
        E1, A1, _, _ = descriptor_plant(kind, bumped, formulation)
        derivatives.append((E1 - E0, A1 - A0))
    a_inv, _, ones = _radau_operators()
    h = sample_time
    embed = np.eye(n)[:, :n_states]

    def stacked(which: int, columns: np.ndarray | None = None) -> LinearFractional:
        # E (which 0) or A (which 1), times `columns`, as an LFT: nominal + sum c_i(delta) dX_i.
        base = (E0, A0)[which]
        columns = np.eye(n) if columns is None else columns
        total = LinearFractional.constant(base @ columns)
        for i, parameter in enumerate(uncertain):
            term = derivatives[i][which] @ columns
            if not np.any(term):
                continue
            u, s, vt = np.linalg.svd(term)
            rank = int(np.sum(s > 1e-14 * s.max()))
            left, right = u[:, :rank] * s[:rank], vt[:rank]
            # c(delta) = delta (linear + quadratic delta), as a scalar LFT, one per rank.
            if parameter.quadratic:
                delta = LinearFractional.affine(np.zeros((1, 1)), {i: np.ones((1, 1))})
                coefficient = delta @ LinearFractional.affine(
                    np.array([[parameter.linear]]), {i: np.array([[parameter.quadratic]])}
                )
            else:
                coefficient = LinearFractional.affine(
                    np.zeros((1, 1)), {i: np.array([[parameter.linear]])}
                )
            scaled = LinearFractional.block_diagonal([coefficient] * rank)
            total = total + (left @ scaled) @ right
        return total

    # Stage increments Z = X - 1 (x) x (the stage values less the current state):
    #     (a^-1 (x) E - h I (x) A) Z = h (1 (x) A) x + h (1 (x) B) u,   x+ = x + Z_3,
    # so E enters once per stage and A's right side only through the differential states'
    # columns (the load conductance acts on v_L, an algebraic variable: it is not there).
    E, A = stacked(0), stacked(1)
    blocks_E = LinearFractional.block_diagonal([E] * 3)
    blocks_A = LinearFractional.block_diagonal([A] * 3)
    T = np.kron(a_inv, np.eye(n)) @ blocks_E - h * blocks_A
    on_states = stacked(1, embed)
    right = h * (
        np.kron(ones, np.eye(n))
        @ LinearFractional(
            on_states.A,
            np.hstack([on_states.B, np.zeros((on_states.size, B.shape[1]))]),
            on_states.C,
            np.hstack([on_states.D, B]),
            on_states.index,
        )
    )
    select = np.zeros((n_states, 3 * n))
    select[:, 2 * n : 2 * n + n_states] = np.eye(n_states)
    current = np.hstack([np.eye(n_states), np.zeros((n_states, B.shape[1]))])
    return select @ (T.inverse() @ right) + LinearFractional.constant(current)


def radau_zoh_residual(
    kind: str,
    points: Sequence[Mapping[str, float]],
    sample_time: float,
    formulation: str = "physical",
) -> float:
    """Largest ``||[Phi, Gamma]_radau - [Phi, Gamma]_zoh||_2 / ||[Phi, Gamma]_zoh||_2``.

    The ZOH side is the stack's plant model (:func:`inverter_plant.models.make_plant`),
    sampled as the stack samples it (an open circuit exactly), so this measures how far the
    LFT's model is from the simulated one.
    """
    from hinf_controller.robust_stability import plant_model_at, zoh_plant

    worst = 0.0
    for values in points:
        E, A, B, n_states = descriptor_plant(kind, values, formulation)
        radau = radau_sampled_plant(E, A, B, n_states, sample_time)
        model = plant_model_at(kind, values, formulation)
        sampled = zoh_plant(model, sample_time)
        zoh = np.hstack([sampled.A, sampled.B[:, : model.n_control]])
        worst = max(worst, float(np.linalg.norm(radau - zoh, 2) / np.linalg.norm(zoh, 2)))
    return worst
