"""The quarter-car active suspension of the paper, eq. (1)-(2), and its exact discretisation.

State (shape ``(4,)``), paper Section 2.1::

    x1 = z_s - z_u      suspension deflection               [m]
    x2 = z_u - z_r      tyre deflection                     [m]
    x3 = dz_s/dt        sprung-mass vertical velocity       [m/s]
    x4 = dz_u/dt        unsprung-mass vertical velocity     [m/s]

Input ``u`` is the actuator force [N] (positive pushes the sprung mass up and the
unsprung mass down); the disturbance ``v = dz_r/dt`` is the road velocity [m/s].
Output ``y_c = C x + E u`` (shape ``(3,)``) is [sprung-mass acceleration m/s^2,
suspension deflection m, tyre deflection m].

Table 1 of the paper lists the two masses in newtons.  How they are read is an
explicit parameter (:class:`MassReading`); docs/derivation.md section 1 shows which
reading reproduces the paper's open-loop RMS values.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.types import FloatArray

__all__ = [
    "STANDARD_GRAVITY",
    "MassReading",
    "QuarterCarParameters",
    "ContinuousPlant",
    "DiscretePlant",
    "PAPER_TABLE1",
    "continuous_plant",
    "discretise",
    "check_positive",
]

#: Gravity used to turn Table 1's weights into masses [m/s^2].  The source of the
#: parameter set (the paper's reference [7]) quotes m_s = 972.2 kg and m_u = 113.6 kg;
#: 972.2 * 9.8 = 9527.6 and 113.6 * 9.8 = 1113.3 are exactly Table 1's "newtons".
STANDARD_GRAVITY = 9.8


class MassReading(enum.Enum):
    """How Table 1's masses, printed in newtons, are turned into kilograms."""

    #: The printed numbers are weights: mass = weight / g with g = 9.8 m/s^2.
    WEIGHT_NEWTONS = "weight"
    #: The unit is a typo: the printed numbers are already kilograms.
    LITERAL_KILOGRAMS = "kilograms"


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as float if finite and > 0, else raise :class:`ParameterError`."""
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def check_nonnegative(name: str, value: float) -> float:
    """Return ``value`` as float if finite and >= 0, else raise :class:`ParameterError`."""
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class QuarterCarParameters:
    """Physical parameters of the quarter car (paper Table 1), validated and frozen.

    Parameters
    ----------
    sprung_mass_table, unsprung_mass_table : float
        m_s and m_u as printed in Table 1 (nominally newtons), see ``mass_reading``.
    suspension_damping : float
        c_s [N s/m].
    suspension_stiffness : float
        k_s [N/m].
    tyre_stiffness : float
        k_t [N/m].
    tyre_damping : float
        c_t [N s/m] (may be 0).
    mass_reading : MassReading
        How the table masses become kilograms.
    gravity : float
        g [m/s^2] used by :attr:`MassReading.WEIGHT_NEWTONS`.
    """

    sprung_mass_table: float = 9527.6
    unsprung_mass_table: float = 1113.3
    suspension_damping: float = 1095.0
    suspension_stiffness: float = 42719.6
    tyre_stiffness: float = 101115.0
    tyre_damping: float = 14.6
    mass_reading: MassReading = MassReading.WEIGHT_NEWTONS
    gravity: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        check_positive("sprung_mass_table (m_s)", self.sprung_mass_table)
        check_positive("unsprung_mass_table (m_u)", self.unsprung_mass_table)
        check_positive("suspension_stiffness (k_s)", self.suspension_stiffness)
        check_positive("tyre_stiffness (k_t)", self.tyre_stiffness)
        check_nonnegative("suspension_damping (c_s)", self.suspension_damping)
        check_nonnegative("tyre_damping (c_t)", self.tyre_damping)
        check_positive("gravity", self.gravity)
        if not isinstance(self.mass_reading, MassReading):
            raise ParameterError(f"mass_reading must be a MassReading, got {self.mass_reading!r}")

    @property
    def sprung_mass(self) -> float:
        """m_s in kilograms."""
        if self.mass_reading is MassReading.WEIGHT_NEWTONS:
            return self.sprung_mass_table / self.gravity
        return self.sprung_mass_table

    @property
    def unsprung_mass(self) -> float:
        """m_u in kilograms."""
        if self.mass_reading is MassReading.WEIGHT_NEWTONS:
            return self.unsprung_mass_table / self.gravity
        return self.unsprung_mass_table

    @property
    def body_natural_frequency(self) -> float:
        """omega_n = sqrt(k_s / m_s) [rad/s] (paper Section 2.2)."""
        return math.sqrt(self.suspension_stiffness / self.sprung_mass)


PAPER_TABLE1 = QuarterCarParameters()


@dataclass(frozen=True)
class ContinuousPlant:
    """dx/dt = A_bar x + B_bar u + D_bar v,  y_c = C x + E u  (paper eq. (2)).

    Shapes: A_bar (4, 4), B_bar (4, 1), D_bar (4, 1), C (3, 4), E (3, 1).
    """

    A_bar: FloatArray
    B_bar: FloatArray
    D_bar: FloatArray
    C: FloatArray
    E: FloatArray


@dataclass(frozen=True)
class DiscretePlant:
    """x(k+1) = A x(k) + B u(k) + D v(k),  y_c(k) = C x(k) + E u(k)  (paper eq. (1)).

    ``A = e^{A_bar T}``, ``B = int_0^T e^{A_bar t} B_bar dt``, ``D`` likewise: the
    exact zero-order-hold discretisation (force and road velocity held over a sample).
    Shapes: A (4, 4), B (4, 1), D (4, 1), C (3, 4), E (3, 1).  ``T`` in seconds.
    """

    A: FloatArray
    B: FloatArray
    D: FloatArray
    C: FloatArray
    E: FloatArray
    T: float
    continuous: ContinuousPlant = field(repr=False)
    parameters: QuarterCarParameters = field(repr=False)


def continuous_plant(params: QuarterCarParameters = PAPER_TABLE1) -> ContinuousPlant:
    """Matrices of eq. (2) for ``params``."""
    ms, mu = params.sprung_mass, params.unsprung_mass
    ks, kt = params.suspension_stiffness, params.tyre_stiffness
    cs, ct = params.suspension_damping, params.tyre_damping
    A_bar = np.array(
        [
            [0.0, 0.0, 1.0, -1.0],
            [0.0, 0.0, 0.0, 1.0],
            [-ks / ms, 0.0, -cs / ms, cs / ms],
            [ks / mu, -kt / mu, cs / mu, -(cs + ct) / mu],
        ]
    )
    B_bar = np.array([[0.0], [0.0], [1.0 / ms], [-1.0 / mu]])
    D_bar = np.array([[0.0], [-1.0], [0.0], [ct / mu]])
    C = np.vstack([A_bar[2], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    E = np.array([[1.0 / ms], [0.0], [0.0]])
    return ContinuousPlant(A_bar=A_bar, B_bar=B_bar, D_bar=D_bar, C=C, E=E)


def discretise(T: float, params: QuarterCarParameters = PAPER_TABLE1) -> DiscretePlant:
    """Exact ZOH discretisation of eq. (2) with sample period ``T`` [s] (eq. (1)).

    Uses one matrix exponential of the augmented matrix
    ``[[A_bar, B_bar, D_bar], [0, 0, 0], [0, 0, 0]] * T`` whose top blocks are
    ``A``, ``B`` and ``D`` (Van Loan); never Euler.
    """
    T = check_positive("T (sample period, s)", T)
    cp = continuous_plant(params)
    n = 4
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = cp.A_bar
    M[:n, n : n + 1] = cp.B_bar
    M[:n, n + 1 : n + 2] = cp.D_bar
    import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
    Phi = scipy.linalg.expm(M * T)
    A = Phi[:n, :n]
    B = Phi[:n, n : n + 1]
    D = Phi[:n, n + 1 : n + 2]
    if not np.all(np.isfinite(Phi)):
        raise ParameterError(f"T={T!r} s gives a non-finite discretisation")
    return DiscretePlant(A=A, B=B, D=D, C=cp.C, E=cp.E, T=T, continuous=cp, parameters=params)
