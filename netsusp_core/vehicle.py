"""The full car: 7 degrees of freedom, 14 states, four actuators, two road tracks.

The body heaves (z_s), pitches (theta) and rolls (phi); four unsprung masses move
vertically (z_u,i).  Corners in the order FL, FR, RL, RR (i = 0..3) sit at longitudinal
``x_i`` (+a front, -b rear) and lateral ``y_i`` (+t left, -t right) from the centre of
gravity; the body's height over corner i is ``z_c,i = z_s + x_i theta + y_i phi``
(theta > 0 lifts the front, phi > 0 lifts the left side; small angles).

State (shape ``(14,)``), docs/vehicle.md s. 2::

    x = [z_s, theta, phi, z_u,FL .. z_u,RR,  dz_s, dtheta, dphi, dz_u,FL .. dz_u,RR]
        [m, rad, rad, m x4,                  m/s, rad/s, rad/s, m/s x4]

Input ``u`` (4,) [N]: the four actuator forces, each as in the quarter car (positive
pushes the body up and its wheel down).  The road enters through the road displacement
``z_r,i`` and velocity ``dz_r,i`` under each tyre, both linear in the exosystem state w:
a full car in the paper's relative coordinates (road velocity as input) needs a 15th
state that no force can move (the road's warp), docs/vehicle.md s. 2.2.

Outputs, corner-major (12,): per corner the paper's ``y_c`` = [body acceleration over
the corner m/s^2, suspension deflection m, tyre deflection m] =
``C x + E u + H w``.  Per corner the paper's quarter-car state
``[z_c - z_u, z_u - z_r, dz_c, dz_u]`` and ``v = dz_r`` are :meth:`FullCar.corner_sample`.

Parameters default to Table 1 of Nguyen et al., "Designing a Kalman-Bucy state
estimator for a full vertical car model", Mathematical Problems in Engineering 2023,
article 6941084 (their wheels 1, 4 are the front, 2, 3 the rear).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.plant import (
    MassReading,
    QuarterCarParameters,
    check_nonnegative,
    check_positive,
)
from netsusp_core.road import Exosystem, RoadParameters, exosystem
from netsusp_core.types import FloatArray

__all__ = [
    "CORNERS",
    "FullCarParameters",
    "MPE_2023_TABLE1",
    "VehicleRoad",
    "vehicle_road",
    "FullCar",
    "full_car",
]

#: Corner names in state and output order.
CORNERS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class FullCarParameters:
    """Physical parameters of the 7-DOF car, validated and frozen.

    Parameters
    ----------
    sprung_mass : float
        m_s [kg].
    unsprung_mass_front, unsprung_mass_rear : float
        m_u per wheel [kg].
    suspension_stiffness_front, suspension_stiffness_rear : float
        k_s per corner [N/m].
    suspension_damping_front, suspension_damping_rear : float
        c_s per corner [N s/m].
    tyre_stiffness : float
        k_t [N/m], every tyre.
    tyre_damping : float
        c_t [N s/m], every tyre (the source lists none: 0).
    pitch_inertia, roll_inertia : float
        I_y, I_x of the body about its centre of gravity [kg m^2].
    cg_to_front, cg_to_rear : float
        a, b [m]; the wheelbase is L = a + b.
    half_track : float
        t [m], centre of gravity to each wheel sideways.
    """

    sprung_mass: float = 1150.0
    unsprung_mass_front: float = 30.2
    unsprung_mass_rear: float = 49.7
    suspension_stiffness_front: float = 30000.0
    suspension_stiffness_rear: float = 32500.0
    suspension_damping_front: float = 1400.0
    suspension_damping_rear: float = 1600.0
    tyre_stiffness: float = 181000.0
    tyre_damping: float = 0.0
    pitch_inertia: float = 861.8
    roll_inertia: float = 330.5
    cg_to_front: float = 1.116
    cg_to_rear: float = 1.232
    half_track: float = 0.621

    def __post_init__(self) -> None:
        for name in ("sprung_mass", "unsprung_mass_front", "unsprung_mass_rear",
                     "suspension_stiffness_front", "suspension_stiffness_rear",
                     "tyre_stiffness", "pitch_inertia", "roll_inertia", "cg_to_front",
                     "cg_to_rear", "half_track"):
            check_positive(name, getattr(self, name))
        for name in ("suspension_damping_front", "suspension_damping_rear", "tyre_damping"):
            check_nonnegative(name, getattr(self, name))

    @property
    def wheelbase(self) -> float:
        """L = a + b [m]."""
        return self.cg_to_front + self.cg_to_rear

    def _per_corner(self, front: float, rear: float) -> FloatArray:
        return np.array([front, front, rear, rear])

    @property
    def corner_x(self) -> FloatArray:
        """x_i [m]: +a front, -b rear, shape (4,)."""
        return self._per_corner(self.cg_to_front, -self.cg_to_rear)

    @property
    def corner_y(self) -> FloatArray:
        """y_i [m]: +t left, -t right, shape (4,)."""
        t = self.half_track
        return np.array([t, -t, t, -t])

    def quarter_car(self, corner: int) -> QuarterCarParameters:
        """The paper's quarter car of one corner (docs/vehicle.md s. 3).

        Its sprung mass is the corner's static share of the body, ``m_s b / (2L)`` at a
        front corner and ``m_s a / (2L)`` at a rear one (moment balance); springs,
        dampers, tyre and wheel are the corner's own.
        """
        if corner not in range(4):
            raise ParameterError(f"corner must be 0..3 ({', '.join(CORNERS)}), got {corner!r}")
        front = corner < 2
        share = (self.cg_to_rear if front else self.cg_to_front) / (2.0 * self.wheelbase)
        return QuarterCarParameters(
            sprung_mass_table=self.sprung_mass * share,
            unsprung_mass_table=self.unsprung_mass_front if front else self.unsprung_mass_rear,
            suspension_damping=(self.suspension_damping_front if front
                                else self.suspension_damping_rear),
            suspension_stiffness=(self.suspension_stiffness_front if front
                                  else self.suspension_stiffness_rear),
            tyre_stiffness=self.tyre_stiffness,
            tyre_damping=self.tyre_damping,
            mass_reading=MassReading.LITERAL_KILOGRAMS,
        )

    @property
    def heave_frequency(self) -> float:
        """omega_n = sqrt(sum k_s / m_s) [rad/s]: the paper's ``sqrt(k_s/m_s)`` for the body,
        which sets the road's frequency band (eq. (5))."""
        ks = 2.0 * (self.suspension_stiffness_front + self.suspension_stiffness_rear)
        return math.sqrt(ks / self.sprung_mass)


MPE_2023_TABLE1 = FullCarParameters()


@dataclass(frozen=True)
class VehicleRoad:
    """Two road tracks (left, right), each the paper's cosine road (5), rear delayed.

    The exosystem state w (4p,) is laid out ``[pos_L; pos_R; vel_L; vel_R]``, so that
    :attr:`exo` is an ordinary :class:`~netsusp_core.road.Exosystem` of 2p oscillators
    (frequencies ``omegas`` twice; phases ``[theta_L, theta_R]``) and every road tool
    (``RoadFeed``, ``road_projection``, ``initial_state``) works on it unchanged.

    Attributes
    ----------
    exo : Exosystem
        The two tracks together, 2p oscillators.
    track : Exosystem
        One track (p oscillators); what each corner's quarter car is designed on.
    delay : float
        tau = L / v0 [s], how much later a rear wheel meets its front wheel's road.
    Fz, Fv : (4, 4p) arrays
        ``z_r,i = Fz w`` [m] and ``dz_r,i = Fv w`` [m/s] under each tyre.
    """

    exo: Exosystem
    track: Exosystem
    delay: float
    Fz: FloatArray
    Fv: FloatArray

    def corner_phases(self, phases: FloatArray) -> FloatArray:
        """The phases of each corner's own road, eq. (5) (docs/vehicle.md s. 2.3).

        Parameters
        ----------
        phases : (..., 2p) array
            ``[theta_L, theta_R]`` [rad].

        Returns
        -------
        (..., 4, p) array
            FL, FR: the track's phases; RL, RR: ``theta - omega tau`` (the road tau
            earlier, i.e. the front wheel's road tau later).
        """
        th = np.asarray(phases, dtype=np.float64)
        p = self.track.p
        left, right = th[..., :p], th[..., p:]
        lag = self.track.omegas * self.delay
        return np.stack([left, right, left - lag, right - lag], axis=-2)


def vehicle_road(T: float, road: RoadParameters, car: FullCarParameters = MPE_2023_TABLE1
                 ) -> VehicleRoad:
    """The two tracks' exosystem for sample period ``T`` [s] and speed ``road.velocity``.

    Each track is :func:`~netsusp_core.road.exosystem` with the body's heave frequency
    as omega_n (:attr:`FullCarParameters.heave_frequency`).  The rear wheels' road is the
    front one delayed by tau = L/v0: per oscillator a rotation ``e^{-G_tilde tau}``
    of the (position, velocity) pair, the same frequencies (docs/vehicle.md s. 2.3).
    """
    # A stand-in quarter car whose only role is omega_n = sqrt(sum k_s / m_s).
    band = QuarterCarParameters(
        sprung_mass_table=car.sprung_mass,
        suspension_stiffness=2.0 * (car.suspension_stiffness_front
                                    + car.suspension_stiffness_rear),
        mass_reading=MassReading.LITERAL_KILOGRAMS)
    track = exosystem(T, road, band)
    tau = car.wheelbase / road.velocity
    back = exosystem(tau, road, band).G_inv  # e^{-G_tilde tau}, (2p, 2p)
    p = track.p
    # w = [pos_L; pos_R; vel_L; vel_R]: track j's own (2p,) state is w[sel_j].
    sel = [np.r_[0:p, 2 * p:3 * p], np.r_[p:2 * p, 3 * p:4 * p]]

    def spread(blk: FloatArray) -> FloatArray:
        """A (2p, 2p) per-track matrix applied to both tracks, in w's layout."""
        out = np.zeros((4 * p, 4 * p))
        for s in sel:
            out[np.ix_(s, s)] = blk
        return out

    exo = Exosystem(G=spread(track.G), G_inv=spread(track.G_inv),
                    F=np.concatenate([np.zeros(2 * p), np.ones(2 * p)])[None, :],
                    G_tilde=spread(track.G_tilde),
                    omegas=np.concatenate([track.omegas, track.omegas]),
                    amplitude=track.amplitude, T=track.T, road=road)
    pos = np.concatenate([np.ones(p), np.zeros(p)])[None, :]  # a track's z_r, (1, 2p)
    vel = track.F
    Fz, Fv = np.zeros((4, 4 * p)), np.zeros((4, 4 * p))
    for corner, (j, rear) in enumerate([(0, False), (1, False), (0, True), (1, True)]):
        shift = back if rear else np.eye(2 * p)
        Fz[corner, sel[j]] = (pos @ shift)[0]
        Fv[corner, sel[j]] = (vel @ shift)[0]
    return VehicleRoad(exo=exo, track=track, delay=tau, Fz=Fz, Fv=Fv)


@dataclass(frozen=True)
class FullCar:
    """The sampled full car with its road: ``x(k+1) = A x + B u + Dw w``, ``y = C x + E u + H w``.

    ``A = e^{A_bar T}``, ``B`` the zero-order hold of the forces, ``Dw`` the road
    integrated exactly over the sample (the continuous coupling of the quarter car,
    docs/derivation.md s. 2), all from one matrix exponential.

    Shapes: A (14, 14), B (14, 4), Dw (14, 4p), C (12, 14), E (12, 4), H (12, 4p);
    the continuous ``A_bar`` (14, 14), ``B_bar`` (14, 4), ``Dz_bar``, ``Dv_bar`` (14, 4)
    (road displacement and velocity under each tyre); ``J`` (4, 3) maps
    (z_s, theta, phi) to the body's height over each corner.
    """

    A: FloatArray
    B: FloatArray
    Dw: FloatArray
    C: FloatArray
    E: FloatArray
    H: FloatArray
    T: float
    A_bar: FloatArray = field(repr=False)
    B_bar: FloatArray = field(repr=False)
    Dz_bar: FloatArray = field(repr=False)
    Dv_bar: FloatArray = field(repr=False)
    J: FloatArray = field(repr=False)
    road: VehicleRoad = field(repr=False)
    parameters: FullCarParameters = field(repr=False)

    def corner_map(self, corner: int) -> tuple[FloatArray, FloatArray]:
        """``(Tc, Hc)``: corner i's quarter-car state ``Tc x + Hc w`` (paper's x1..x4).

        Returns
        -------
        (4, 14), (4, 4p) arrays
            Rows: suspension deflection, tyre deflection [m], body and wheel velocity
            over the corner [m/s].
        """
        Tc = np.zeros((4, 14))
        Tc[0, :3], Tc[0, 3 + corner] = self.J[corner], -1.0
        Tc[1, 3 + corner] = 1.0
        Tc[2, 7:10] = self.J[corner]
        Tc[3, 10 + corner] = 1.0
        Hc = np.zeros((4, self.Dw.shape[1]))
        Hc[1] = -self.road.Fz[corner]
        return Tc, Hc

    def corner_sample(self, x: FloatArray, w: FloatArray) -> FloatArray:
        """What corner sensors send: ``[x1..x4, v]`` per corner (the quarter car's packet).

        Parameters
        ----------
        x : (14, S) array
        w : (4p, S) array

        Returns
        -------
        (4, 5, S) array
        """
        out = np.empty((4, 5, x.shape[1]))
        for c in range(4):
            Tc, Hc = self.corner_map(c)
            out[c, :4] = Tc @ x + Hc @ w
            out[c, 4] = self.road.Fv[c] @ w
        return out


def _continuous(car: FullCarParameters) -> tuple[FloatArray, ...]:
    """A_bar, B_bar, Dz_bar, Dv_bar and J (docs/vehicle.md eq. (V1)-(V3))."""
    J = np.column_stack([np.ones(4), car.corner_x, car.corner_y])  # (4, 3)
    Sdef = np.hstack([J, -np.eye(4)])  # suspension deflections from q = (z_s, theta, phi, z_u)
    Tdef = np.hstack([np.zeros((4, 3)), np.eye(4)])  # wheel heights
    ks = np.diag([car.suspension_stiffness_front] * 2 + [car.suspension_stiffness_rear] * 2)
    cs = np.diag([car.suspension_damping_front] * 2 + [car.suspension_damping_rear] * 2)
    kt, ct = car.tyre_stiffness * np.eye(4), car.tyre_damping * np.eye(4)
    Minv = np.diag(1.0 / np.array(
        [car.sprung_mass, car.pitch_inertia, car.roll_inertia]
        + [car.unsprung_mass_front] * 2 + [car.unsprung_mass_rear] * 2))
    K = Sdef.T @ ks @ Sdef + Tdef.T @ kt @ Tdef  # (7, 7) [N/m, N m/rad ...]
    Cd = Sdef.T @ cs @ Sdef + Tdef.T @ ct @ Tdef
    A_bar = np.block([[np.zeros((7, 7)), np.eye(7)], [-Minv @ K, -Minv @ Cd]])
    B_bar = np.vstack([np.zeros((7, 4)), Minv @ Sdef.T])
    Dz_bar = np.vstack([np.zeros((7, 4)), Minv @ Tdef.T @ kt])
    Dv_bar = np.vstack([np.zeros((7, 4)), Minv @ Tdef.T @ ct])
    return A_bar, B_bar, Dz_bar, Dv_bar, J


def full_car(T: float, road: RoadParameters, car: FullCarParameters = MPE_2023_TABLE1
             ) -> FullCar:
    """Sample the full car with period ``T`` [s] on the two-track road ``road``.

    One ``expm`` of ``[[A_bar, B_bar, D_bar_w], [0, 0, 0], [0, 0, G_tilde]] T`` gives
    A, B and Dw (Van Loan, as :func:`netsusp_core.plant.discretise`), where
    ``D_bar_w = Dz_bar Fz + Dv_bar Fv`` is the road's continuous effect through w.
    """
    T = check_positive("T (sample period, s)", T)
    r = vehicle_road(T, road, car)
    A_bar, B_bar, Dz_bar, Dv_bar, J = _continuous(car)
    q = r.exo.G.shape[0]
    M = np.zeros((18 + q, 18 + q))
    M[:14, :14], M[:14, 14:18] = A_bar, B_bar
    M[:14, 18:] = Dz_bar @ r.Fz + Dv_bar @ r.Fv
    M[18:, 18:] = r.exo.G_tilde
    import scipy.linalg  # lazily: nodes that need no design never load scipy (docs/vm.md)
    Phi = scipy.linalg.expm(M * T)
    if not np.all(np.isfinite(Phi)):
        raise ParameterError(f"T={T!r} s gives a non-finite discretisation")
    A, B, Dw = Phi[:14, :14], Phi[:14, 14:18], Phi[:14, 18:]
    # y corner-major: [SMA_i, SD_i, TD_i]; SMA_i = J_i (d/dt) of the body rates.
    C, E, H = np.zeros((12, 14)), np.zeros((12, 4)), np.zeros((12, q))
    road_acc = (Dz_bar @ r.Fz + Dv_bar @ r.Fv)[7:10]  # zero: the road acts on wheels only
    for c in range(4):
        C[3 * c] = J[c] @ A_bar[7:10]
        E[3 * c] = J[c] @ B_bar[7:10]
        H[3 * c] = J[c] @ road_acc
        C[3 * c + 1, :3], C[3 * c + 1, 3 + c] = J[c], -1.0
        C[3 * c + 2, 3 + c] = 1.0
        H[3 * c + 2] = -r.Fz[c]
    return FullCar(A=A, B=B, Dw=Dw, C=C, E=E, H=H, T=T, A_bar=A_bar, B_bar=B_bar,
                   Dz_bar=Dz_bar, Dv_bar=Dv_bar, J=J, road=r, parameters=car)
