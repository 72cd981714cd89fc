"""The full car's networked loop: one plant, four corners' channel pairs, two controllers.

Every corner has the paper's two channels: its sensor's packet ``[x1..x4, v]`` goes to
the controller through a buffer 1 (eq. (17)), the controller's command for its actuator
through a buffer 2 (eq. (20)).  One tick k, in the order of
:meth:`netsusp_core.loop.Loop.tick` (docs/vehicle.md s. 5)::

    plant      samples the four corners           -> 4 sample channels
    controller offers what arrived, releases its buffer(s) 1, u(k) (4,)
    plant      offers what arrived to its four buffers 2, releases them, eq. (1)

The corner controllers are four :class:`~netsusp_core.loop.ControllerStage` (the
quarter car's, unchanged), each fed by its own corner's channel.  The central
controller has four buffers 1 and law :class:`~netsusp_core.vehicle_design.CentralLaw`.
Layout is feature-major, as in :mod:`netsusp_core.loop`: a batch is ``(n, S)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from netsusp_core.buffers import NO_STAMP
from netsusp_core.design import Design
from netsusp_core.errors import ParameterError
from netsusp_core.loop import SAMPLE_WIDTH, BufferedStage, ControllerStage, LoopRoad, Wire
from netsusp_core.metrics import cost_j, rms
from netsusp_core.road import RoadFeed
from netsusp_core.system import CostWeights, NetworkedSystem
from netsusp_core.types import BoolArray, FloatArray
from netsusp_core.vehicle import FullCar
from netsusp_core.vehicle_design import CentralLaw

__all__ = ["VehiclePlantStage", "CornerControllers", "CentralController", "VehicleLoop",
           "VehicleRun", "simulate_vehicle", "vehicle_controller", "vehicle_figures",
           "rest_state"]


def rest_state(car: FullCar, zr: FloatArray) -> FloatArray:
    """The car at rest on road heights ``zr`` (4, S) [m]: static equilibrium, (14, S).

    Solves ``K q = K_t z_r`` (the position rows of A_bar with zero velocities); used as
    x(0), so a run starts without the tyres' step onto the road (docs/vehicle.md s. 5).
    """
    Kq = car.A_bar[7:, :7]  # -M^{-1} K
    q = -np.linalg.solve(Kq, car.Dz_bar[7:] @ zr)
    return np.vstack([q, np.zeros_like(q)])


class VehiclePlantStage:
    """The coupled body, eq. (1) for the full car, behind four buffers 2 (eq. (20)).

    Parameters
    ----------
    car : FullCar
    m_ca : int
        Buffer 2's delay [samples].
    phases : (S, 2p) array
        ``[theta_L, theta_R]`` per loop [rad].
    ticks : int
        K, the run length (the trace's).
    """

    def __init__(self, car: FullCar, m_ca: int, phases: FloatArray, ticks: int) -> None:
        self.car, S = car, phases.shape[0]
        self.buffers = [BufferedStage(m_ca, 1, S) for _ in range(4)]
        self.feed = RoadFeed(car.road.exo, np.vstack([car.Dw, car.H, car.road.Fz,
                                                      car.road.Fv]), phases, ticks=ticks)
        self.Tc = np.stack([car.corner_map(c)[0] for c in range(4)])  # (4, 4, 14)
        self.x = rest_state(car, self.feed.at(0)[26:30])
        self.y = np.zeros((ticks, 12, S))  # y_c(k), corner-major [m/s^2, m, m]
        self.u = np.zeros((ticks, 4, S))  # applied forces [N]
        self.fresh = np.zeros((ticks, 4, S), dtype=bool)

    def sample(self, k: int) -> FloatArray:
        """The four corners' packets at tick k: (4, SAMPLE_WIDTH, S), ``[x1..x4, v]``."""
        road = self.feed.at(k)
        out = np.empty((4, SAMPLE_WIDTH, self.x.shape[1]))
        out[:, :4] = np.einsum("cij,js->cis", self.Tc, self.x)
        out[:, 1] -= road[26:30]  # tyre deflection z_u - z_r
        out[:, 4] = road[30:34]  # v = dz_r
        return out

    def step(self, k: int) -> FloatArray:
        """Release the buffers 2, output y_c(k), move to x(k+1); returns u_bar(k) (4, S)."""
        car, road = self.car, self.feed.at(k)
        rel = [b.release(k) for b in self.buffers]
        u = np.vstack([r.value for r in rel])
        self.stamps = np.vstack([r.stamp for r in rel])  # (4, S): what each buffer 2 released
        if 0 <= k < self.y.shape[0]:
            self.y[k] = car.C @ self.x + car.E @ u + road[14:26]
            self.u[k], self.fresh[k] = u, np.vstack([r.fresh for r in rel])
        self.x = car.A @ self.x + car.B @ u + road[:14]
        return u


class VehicleController(Protocol):
    """What the loop needs of a controller: four sample inputs, four commands out (and its
    four buffers 1, for a node that offers each packet as it comes)."""

    buffers: list[BufferedStage]

    def offer(self, k: int, samples: FloatArray, arrives: BoolArray) -> None: ...

    def step(self, k: int) -> tuple[FloatArray, BoolArray]: ...


class CornerControllers:
    """Four quarter-car controllers, each with its corner's buffer 1 and road.

    Parameters
    ----------
    systems : list of 4 NetworkedSystem
        :func:`~netsusp_core.vehicle_design.corner_systems`.
    designs : list of 4 Design
    corner_phases : (S, 4, p) array
        :meth:`~netsusp_core.vehicle.VehicleRoad.corner_phases`.
    ticks : int
    """

    def __init__(self, systems: list[NetworkedSystem], designs: list[Design],
                 corner_phases: FloatArray, ticks: int) -> None:
        self.stages = [
            ControllerStage(s, d.law, LoopRoad(s, corner_phases[:, c], law=d.law, ticks=ticks))
            for c, (s, d) in enumerate(zip(systems, designs, strict=True))]
        #: Each corner's buffer 1 (a node offers what it receives to its corner's).
        self.buffers: list[BufferedStage] = list(self.stages)

    def offer(self, k: int, samples: FloatArray, arrives: BoolArray) -> None:
        for c, stage in enumerate(self.stages):
            stage.offer(k, samples[c], arrives[c])

    def step(self, k: int) -> tuple[FloatArray, BoolArray]:
        steps = [stage.step(k) for stage in self.stages]
        return np.vstack([s.u for s in steps]), np.vstack([s.fresh for s in steps])


class CentralController:
    """Four buffers 1 and one law for the whole car (law (16) in the full state).

    Buffer 1's four outputs are turned into the full state (:meth:`reconstruct`), taken
    to be m_sc samples old (law (16) as printed, ``paper``) and predicted to x(k)::

        xhat(k) = A^{m_sc} xbar + sum_{i=1}^{m_sc} A^{i-1} [B u(k-m_ca-i) + Dw w(k-i)]
        z(k)    = xhat(k) + sum_{l=1}^{m_ca} A^{-(m_ca+1-l)} B u(k-l)          (10)
        u(k)    = -K z(k) - Kw w(k)

    Parameters
    ----------
    car : FullCar
    law : CentralLaw
    phases : (S, 2p) array
    ticks : int
    """

    def __init__(self, car: FullCar, law: CentralLaw, phases: FloatArray, ticks: int) -> None:
        S, msc, mca = phases.shape[0], law.m_sc, law.m_ca
        self.car, self.law = car, law
        self.buffers = [BufferedStage(msc, SAMPLE_WIDTH, S) for _ in range(4)]
        self.feed = RoadFeed(car.road.exo, np.vstack([law.Kw, car.Dw, car.road.Fz]), phases,
                             history=msc, ticks=ticks)
        Jp = np.linalg.pinv(car.J)  # (3, 4): least squares, exact for a rigid body
        # xbar = M [x1..x4 per corner] + N z_r (docs/vehicle.md eq. (V7))
        self.M, self.N = np.zeros((14, 16)), np.zeros((14, 4))
        for c in range(4):
            self.M[:3, 4 * c] = self.M[:3, 4 * c + 1] = Jp[:, c]  # J q = s + t + z_r
            self.M[3 + c, 4 * c + 1] = 1.0  # z_u = t + z_r
            self.M[7:10, 4 * c + 2] = Jp[:, c]  # J dq = dz_c
            self.M[10 + c, 4 * c + 3] = 1.0
        self.N[:3], self.N[3:7] = Jp, np.eye(4)
        A, B = car.A, car.B
        Ap = [np.eye(14)]
        for _ in range(max(msc, 1)):
            Ap.append(Ap[-1] @ A)
        Ainv = np.linalg.inv(A)
        self.A_msc = Ap[msc]
        # past[j] = u(k-1-j); lag l = j + 1. Predictor: lag m_ca + i; (10): lag l <= m_ca.
        self.H = mca + msc
        self.Bpast = np.zeros((self.H, 14, 4))
        for i in range(1, msc + 1):
            self.Bpast[mca + i - 1] += Ap[i - 1] @ B
        for lag in range(1, mca + 1):
            self.Bpast[lag - 1] += np.linalg.matrix_power(Ainv, mca + 1 - lag) @ B
        self.Ai = Ap[:msc]  # A^{i-1}, i = 1..m_sc
        self.past = np.zeros((self.H, 4, S))

    def reconstruct(self, corners: FloatArray, zr: FloatArray) -> FloatArray:
        """The full state from the four corners' ``[x1..x4]`` (16, S) and road heights (4, S)."""
        out: FloatArray = self.M @ corners + self.N @ zr
        return out

    def offer(self, k: int, samples: FloatArray, arrives: BoolArray) -> None:
        for c, b in enumerate(self.buffers):
            b.offer(k, samples[c], arrives[c])

    def step(self, k: int) -> tuple[FloatArray, BoolArray]:
        msc = self.law.m_sc
        rel = [b.release(k) for b in self.buffers]
        corners = np.vstack([r.value[:4] for r in rel])  # (16, S)
        now, hist = self.feed.at(k), self.feed.past(k)  # rows: Kw (4), Dw (14), Fz (4)
        zr = (hist[0] if msc else now)[18:22]  # z_r(k - m_sc), the nominal age
        has = np.vstack([r.stamp != NO_STAMP for r in rel])  # before a first packet: 0
        xhat = self.A_msc @ self.reconstruct(corners, zr * has)
        for i in range(1, msc + 1):
            xhat = xhat + self.Ai[i - 1] @ hist[msc - i][4:18]  # A^{i-1} Dw w(k-i)
        z = xhat + np.einsum("lij,ljs->is", self.Bpast, self.past)
        u: FloatArray = -(self.law.K @ z + now[:4])
        if self.H:
            self.past = np.concatenate([u[None], self.past[:-1]])
        return u, np.vstack([r.fresh for r in rel])


class VehicleLoop:
    """One period of the full car's loop, composed once (the order of ``Loop.tick``);
    ``wire``: what the channels do to the values (the DBC's rounding), default nothing."""

    def __init__(self, plant: VehiclePlantStage, controller: VehicleController,
                 wire: Wire | None = None) -> None:
        self.plant, self.controller, self.wire = plant, controller, wire or Wire()

    def tick(self, k: int, sample_arrives: BoolArray, command_arrives: BoolArray
             ) -> tuple[FloatArray, BoolArray]:
        """Tick k; arrivals (4, S) per corner channel.  Returns u(k) (4, S) and buffer 1's
        freshness (4, S)."""
        samples = self.plant.sample(k)
        if self.wire.sample is not None:
            samples = np.stack([self.wire.carry_sample(s) for s in samples])
        self.controller.offer(k, samples, sample_arrives)
        u, fresh = self.controller.step(k)
        carried = self.wire.carry_force(u)
        for c, b in enumerate(self.plant.buffers):
            b.offer(k, carried[c][None, :], command_arrives[c])
        self.plant.step(k)
        return u, fresh


@dataclass(frozen=True)
class VehicleRun:
    """Figures of S runs: ``j`` (S, 4) eq. (8) per corner, ``j_total`` (S,) their sum;
    RMS (S, 4) ``sma`` [m/s^2], ``sd``, ``td`` [m], ``u_rms`` [N]; ``pds`` (S,) holds of
    the eight buffers (release ticks k >= m without the packet stamped k - m)."""

    j: FloatArray
    j_total: FloatArray
    sma: FloatArray
    sd: FloatArray
    td: FloatArray
    u_rms: FloatArray
    pds: FloatArray


def simulate_vehicle(car: FullCar, controller: Literal["corner", "central", "passive"], *,
                     systems: list[NetworkedSystem], designs: list[Design] | None,
                     central: CentralLaw | None, delta_sc: float = 1.0,
                     delta_ca: float = 1.0, ticks: int, seeds: int,
                     rng: np.random.Generator | None, weights: CostWeights,
                     arrivals: tuple[BoolArray, BoolArray] | None = None,
                     phases: FloatArray | None = None, wire: Wire | None = None) -> VehicleRun:
    """Run the full car's loop offline, S = ``seeds`` loops at once.

    Randomness comes from ``rng`` only, in this order: the phases (S, 2p), the sample
    channels' fates (ticks, 4, S), the command channels' (ticks, 4, S); each packet
    arrives with probability delta (the paper's delta is a delivery probability,
    docs/derivation.md s. 4).  ``designs`` are the corner designs (also the passive
    one); ``central`` the central law.

    ``arrivals``: the packets' fates given instead of drawn, (sample, command), each
    (ticks, 4) bool: True where the packet stamped k of a corner is usable at its release
    (a bus run, :func:`netsusp_core.canbus.vehicle_bus.vehicle_fates`); every seed shares
    them (only the road phases are drawn) and the deltas must stay 1.

    ``phases`` (S, 2p): the road's phases given instead of drawn (with ``arrivals`` too,
    ``rng`` may be None: nothing is drawn); ``wire``: the DBC's rounding of samples and
    forces (:func:`netsusp_core.prediction.vehicle_prediction`).
    """
    if not (0.0 <= delta_sc <= 1.0 and 0.0 <= delta_ca <= 1.0):
        raise ParameterError(f"delta_sc, delta_ca must be in [0, 1], got {delta_sc}, {delta_ca}")
    m_sc, m_ca = systems[0].m_sc, systems[0].m_ca
    if (phases is None or arrivals is None) and rng is None:
        raise ParameterError("simulate_vehicle: rng is needed to draw the phases or fates")
    if phases is None:
        assert rng is not None
        phases = rng.uniform(0.0, 2.0 * np.pi, size=(seeds, 2 * car.road.track.p))
    elif phases.shape != (seeds, 2 * car.road.track.p):
        raise ParameterError(f"phases have shape {phases.shape}, the run needs "
                             f"{(seeds, 2 * car.road.track.p)}")
    if arrivals is None:
        assert rng is not None
        sc = rng.random((ticks, 4, seeds)) < delta_sc
        ca = rng.random((ticks, 4, seeds)) < delta_ca
    else:
        if (delta_sc, delta_ca) != (1.0, 1.0):
            raise ParameterError(f"arrivals given: delta_sc, delta_ca must stay 1, got "
                                 f"{delta_sc}, {delta_ca} (the bus decides the losses)")
        given = [np.asarray(a, dtype=bool) for a in arrivals]
        for name, a in zip(("sample", "command"), given, strict=True):
            if a.shape != (ticks, 4):
                raise ParameterError(f"arrivals ({name}) have shape {a.shape}, the run needs "
                                     f"{(ticks, 4)}")
        sc, ca = (np.broadcast_to(a[:, :, None], (ticks, 4, seeds)) for a in given)
    plant = VehiclePlantStage(car, m_ca, phases, ticks)
    ctrl = vehicle_controller(car, controller, systems=systems, designs=designs,
                              central=central, phases=phases, ticks=ticks)
    loop = VehicleLoop(plant, ctrl, wire)
    sc_fresh = np.zeros((ticks, 4, seeds), dtype=bool)
    for k in range(ticks):
        sc_fresh[k] = loop.tick(k, sc[k], ca[k])[1]
    pds = ((~sc_fresh[m_sc:]).sum(axis=(0, 1)) + (~plant.fresh[m_ca:]).sum(axis=(0, 1)))
    return vehicle_figures(plant, ticks, weights, pds.astype(np.float64))


def vehicle_controller(car: FullCar, controller: Literal["corner", "central", "passive"], *,
                       systems: list[NetworkedSystem], designs: list[Design] | None,
                       central: CentralLaw | None, phases: FloatArray, ticks: int
                       ) -> VehicleController:
    """The corner controllers (``designs``: the corner or the passive ones) or the central
    one (``central``), for the road ``phases`` (S, 2p)."""
    if controller == "central":
        if central is None:
            raise ParameterError("controller 'central' needs central=CentralLaw")
        return CentralController(car, central, phases, ticks)
    if designs is None:
        raise ParameterError(f"controller {controller!r} needs the corner designs")
    return CornerControllers(systems, designs, car.road.corner_phases(phases), ticks)


def vehicle_figures(plant: VehiclePlantStage, ticks: int, weights: CostWeights,
                    pds: FloatArray) -> VehicleRun:
    """The figures of the first ``ticks`` ticks of the plant's trace, S loops: eq. (8) and
    the RMS per corner; ``pds`` (S,) the holds the receivers counted."""
    S = plant.y.shape[-1]
    y = plant.y[:ticks].reshape(ticks, 4, 3, S).transpose(3, 1, 0, 2)  # (S, 4, N, 3)
    u = plant.u[:ticks].transpose(2, 1, 0)  # (S, 4, N)
    j = cost_j(y, u, weights)
    r = rms(y, axis=2)  # (S, 4, 3)
    return VehicleRun(j=j, j_total=j.sum(axis=1), sma=r[..., 0], sd=r[..., 1], td=r[..., 2],
                      u_rms=rms(u, axis=2), pds=pds)
