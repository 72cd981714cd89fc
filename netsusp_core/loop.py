"""The stages of one tick, written once, vectorised over ``S`` loops.

One tick ``k`` of the networked loop (docs/derivation.md s. 8)::

    plant      truth(k) = [x(k); v(k)]                      -> PLANT_TRUTH(k) -> sensor
    sensor     sends truth(k) stamped k                     -> SENSOR_STATE(k), ROAD(k)
    controller buffer 1 (eq. (17)) releases stamp k - m_sc, or holds;
               u(k) by law (16)                             -> ACTUATOR_CMD(k)
    plant      buffer 2 (eq. (20)) releases stamp k - m_ca, or holds: u_bar(k);
               the watchdog's gain g(k) (netsusp_core.failsafe; 1 without one);
               y_c(k) = C x(k) + E g u_bar(k);  x(k+1) = A x(k) + B g u_bar(k) + D_w w(k)

:class:`PlantStage` and :class:`ControllerStage` are those stages.  The offline
engine (:func:`netsusp_core.simulator.simulate`) runs them for S seeds with the
channels' pre-drawn packet fates between them; each node runs one of them with
S = 1 and the bus between them.  The sensor stage has no state: it forwards what
it samples (the wire's rounding, :class:`Wire`, is all that happens to the values).
Layout is feature-major: a batch of vectors is ``(n, S)``.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from netsusp_core.buffers import PlayoutBuffer, ReceiveStatus
from netsusp_core.controller import Controller, ControllerMatrices, RoadTerms
from netsusp_core.errors import ParameterError
from netsusp_core.failsafe import (
    ActuatorMode,
    ActuatorRating,
    ActuatorWatchdog,
    FailSafeLimits,
    Plausibility,
    SensorHoldLimit,
)
from netsusp_core.metrics import RunMetrics, run_metrics
from netsusp_core.observer import RoadObserver
from netsusp_core.road import RoadFeed
from netsusp_core.system import ControlLaw, NetworkedSystem, RoadCoupling
from netsusp_core.types import BoolArray, FloatArray, IntArray

__all__ = [
    "RoadInformation",
    "Quantiser",
    "Wire",
    "SAMPLE_WIDTH",
    "LoopRoad",
    "BufferCounts",
    "Release",
    "BufferedStage",
    "Actuation",
    "PlantStep",
    "PlantStage",
    "ControllerStep",
    "ControllerStage",
    "Loop",
]

#: A map from physical values to what a receiver decodes (same shape in and out).
Quantiser = Callable[[FloatArray], FloatArray]

#: One sensor packet: x1..x4 [m, m, m/s, m/s] and the road velocity v [m/s].
SAMPLE_WIDTH = 5
#: Names (with units) of y_c's rows and of the truth's (x(k), v(k)) in a plant's time series.
_Y_NAMES = ("sma_m_s2", "sd_m", "td_m")
_TRUTH_NAMES = ("x1_m", "x2_m", "x3_m_s", "x4_m_s", "road_velocity_m_s")


class RoadInformation(enum.StrEnum):
    """What the controller knows of the road exosystem state w(k)."""

    #: w(k) known, as the paper assumes (a node regenerates it from the road seed).
    PAPER = "paper"
    #: w(k) estimated from the road velocities that travel with the samples
    #: (:class:`~netsusp_core.observer.RoadObserver`).
    OBSERVER = "observer"


@dataclass(frozen=True)
class Wire:
    """What the bus does to the values it carries (the DBC's rounding); identity if None.

    Attributes
    ----------
    sample : callable, optional
        Packets ``(..., 5)`` (x1..x4 [m, m, m/s, m/s], v [m/s]) -> what the controller
        decodes, same shape.
    force : callable, optional
        Forces (any shape) [N] -> what the actuator decodes.

    :func:`netsusp_core.prediction.dbc_wire` builds both from the DBC.
    """

    sample: Quantiser | None = None
    force: Quantiser | None = None

    def carry_sample(self, packet: FloatArray) -> FloatArray:
        """Packets (5, S) as the controller receives them."""
        return packet if self.sample is None else self.sample(packet.T).T

    def carry_force(self, u: FloatArray) -> FloatArray:
        """Forces (S,) [N] as the actuator receives them."""
        return u if self.force is None else self.force(u)


class LoopRoad:
    """The road terms of every tick for S loops: one closed-form integration of the road.

    Gives the plant ``v(k)`` and ``D_w w(k)`` and, built with a law, the controller
    ``Kw w(k)`` and ``Psi w(k)`` too (:class:`~netsusp_core.controller.RoadTerms`), all
    from one :class:`~netsusp_core.road.RoadFeed`.  The engine shares one between its two
    stages; a node builds its own (the plant's without a law).

    Parameters
    ----------
    system : NetworkedSystem
    phases : (S, p) array or None
        Road phases [rad]; None runs without road (every term 0).
    batch : int, optional
        S when ``phases`` is None.
    law : ControlLaw, optional
        Adds the controller's terms.
    ticks : int, optional
        The run length (bounds the road's chunks).

    Notes
    -----
    With ZOH coupling ``D_w = D F`` and ``Psi w(k) = sum_{i=1}^{m_sc} A^{i-1} D v(k-i)``
    (docs/derivation.md s. 9): the road is read as v and ``Kw w`` only, two rows.
    """

    def __init__(self, system: NetworkedSystem, phases: FloatArray | None, batch: int = 1,
                 law: ControlLaw | None = None, ticks: int | None = None) -> None:
        self.system, exo, msc = system, system.exo, system.m_sc
        self.zoh = system.coupling is RoadCoupling.ZOH
        rows = [exo.F] if self.zoh else [exo.F, system.Dw]  # v; D_w (continuous)
        self.with_law = law is not None
        if law is not None:
            mat = ControllerMatrices.build(system, law)
            rows += [mat.Kw[None, :]] + ([] if self.zoh else [mat.Psi])
            # column j multiplies v(k - m_sc + j): A^{m_sc - 1 - j} D   (4, m_sc)
            A, D = system.A, system.plant.D[:, 0]
            self._M_psi = np.array(
                [np.linalg.matrix_power(A, msc - 1 - j) @ D for j in range(msc)]
            ).T.reshape(4, msc)
        history = msc if (self.zoh and law is not None) else 0
        self.feed = RoadFeed(exo, np.vstack(rows), phases, history=history, batch=batch,
                             ticks=ticks)
        self.batch = self.feed.batch

    def velocity(self, k: int) -> FloatArray:
        """v(k) = F w(k), eq. (6): shape (S,) [m/s]."""
        out: FloatArray = self.feed.at(k)[0]
        return out

    def plant_terms(self, k: int) -> tuple[FloatArray, FloatArray]:
        """The plant's road terms of tick k.

        Returns
        -------
        v : (S,) array
            v(k) [m/s].
        dw_w : (4, S) array
            D_w w(k), the road's effect over the sample in eq. (1) [m, m, m/s, m/s].
        """
        now = self.feed.at(k)
        return now[0], (self.system.plant.D * now[0] if self.zoh else now[1:5])

    def at(self, k: int) -> RoadTerms:
        """Every road term of tick k for law (16) (the instance must have a law).

        Returns
        -------
        RoadTerms
            v (S,), D_w w (4, S), Kw w (S,) [N], Psi w (4, S).
        """
        now = self.feed.at(k)
        v, dw_w = self.plant_terms(k)
        if self.zoh:
            past_v = self.feed.past(k)[:, 0]  # (m_sc, S): v(k - m_sc) .. v(k - 1)
            return RoadTerms(v=v, dw_w=dw_w, kw_w=now[1], psi_w=self._M_psi @ past_v)
        return RoadTerms(v=v, dw_w=dw_w, kw_w=now[5], psi_w=now[6:10])


@dataclass(frozen=True)
class BufferCounts:
    """What a play-out buffer did (S = 1): receive statuses and releases.

    ``holds`` counts release ticks k >= m without the packet stamped k - m: the dropouts
    the receiving stage saw (its share of the run's PDS).
    """

    accepted: int
    duplicate: int
    late: int
    too_early: int
    fresh_releases: int
    holds: int


@dataclass(frozen=True)
class Release:
    """A buffer's output at tick k (eq. (17) / (20)) for S loops.

    ``value`` (width, S) the packet stamped k - m where it arrived, else the held one;
    ``stamp`` (S,) its stamp (``NO_STAMP`` before the first); ``fresh`` (S,) True where
    it is the packet stamped k - m -- the freshness rule, here and nowhere else.
    """

    value: FloatArray
    stamp: IntArray
    fresh: BoolArray


class BufferedStage:
    """A stage behind a play-out buffer: what arrives goes in through :meth:`offer`,
    :meth:`release` says whether the tick's packet was there.  No driver touches the
    buffer itself."""

    def __init__(self, m: int, width: int, batch: int) -> None:
        self._buffer = PlayoutBuffer(m, width, batch)
        self.m, self.batch = m, batch
        #: Packets offered that said they were not one (COMMAND_VALID 0): never stored.
        self.not_valid = 0

    def offer(self, stamp: int, value: FloatArray | float | Sequence[float],
              valid: bool | BoolArray = True) -> ReceiveStatus | None:
        """A packet stamped ``stamp`` arrives; stored only if ``valid``.

        Parameters
        ----------
        stamp : int
            Its time stamp (the sample index it was made at).
        value : (width,) or (width, S) array
            One packet (a node, S = 1), or the packet of every loop (the engine).
        valid : bool or (S,) bool array
            A node: False for a packet that says it is not one (an ACTUATOR_CMD with
            COMMAND_VALID 0, the controller not commanding): counted, never stored.
            The engine: where the packet arrived (its fate) and is one; ``stamp`` must
            then be the newest stamp (the engine offers stamp k at tick k).

        Returns
        -------
        ReceiveStatus or None
            What the buffer did with one packet (``NOT_VALID`` if not valid); None for a
            batch.
        """
        if np.ndim(valid) == 0:
            if not valid:
                self.not_valid += 1
                return ReceiveStatus.NOT_VALID
            return self._buffer.receive(stamp, value)
        self._buffer.receive_many(stamp, np.asarray(value, dtype=np.float64),
                                  np.asarray(valid, dtype=bool))
        return None

    @property
    def buffers(self) -> list[BufferedStage]:
        """The buffers a node offers packets to, by corner: the quarter car's stage is its
        own one (the full car's stages have four: :mod:`netsusp_core.vehicle_stages`)."""
        return [self]

    def release(self, k: int) -> Release:
        """The buffer's output at tick k, eq. (17) / (20) (k strictly increasing)."""
        value, stamp = self._buffer.release(k)
        return Release(value, stamp, stamp == k - self.m)

    def counts(self, ticks: int) -> BufferCounts:
        """What the buffer did over ``ticks`` releases (S = 1)."""
        b, c = self._buffer, self._buffer.receive_counts
        fresh, releasable = int(b.fresh_count[0]), max(0, ticks - self.m)
        return BufferCounts(c[ReceiveStatus.ACCEPTED], c[ReceiveStatus.DUPLICATE],
                            c[ReceiveStatus.LATE], c[ReceiveStatus.TOO_EARLY], fresh,
                            releasable - fresh)


class _Trace:
    """Per-tick records of a stage, (K, ..., S) arrays written tick by tick (``ticks`` K)."""

    def __init__(self, ticks: int, batch: int, **shapes: tuple[tuple[int, ...], Any]) -> None:
        self.ticks = ticks
        # written, not just allocated: the run's memory is committed (and a run too long for
        # it fails) at the start, and resident memory stays flat while it runs
        self.columns = {name: np.full((ticks, *shape, batch), 0, dtype=dtype)
                        for name, (shape, dtype) in shapes.items()}

    def put(self, k: int, **values: Any) -> None:
        if 0 <= k < self.ticks:
            for name, value in values.items():
                self.columns[name][k] = value


@dataclass(frozen=True)
class Actuation:
    """The actuator at tick k (S loops): buffer 2's release and the watchdog.

    ``u_bar`` (S,) u_bar(k) [N]; ``gain`` (S,) g(k) (1 without a fail-safe);
    ``u_applied`` (S,) g(k) u_bar(k) [N]; ``fresh`` (S,) buffer 2 released the command
    stamped k - m_ca; ``stamp`` (S,) the stamp of u_bar; ``mode`` (S,) the watchdog's
    :class:`~netsusp_core.failsafe.ActuatorMode` (NORMAL without a fail-safe);
    ``implausible`` (S,) the fresh command was beyond the actuator's rating, refused.
    """

    u_bar: FloatArray
    gain: FloatArray
    u_applied: FloatArray
    fresh: BoolArray
    stamp: IntArray
    mode: IntArray
    implausible: BoolArray


@dataclass(frozen=True)
class PlantStep:
    """What the plant did at tick k (S loops): the :class:`Actuation` and
    ``y`` (3, S) y_c(k) = [SMA m/s^2, SD m, TD m]."""

    actuation: Actuation
    y: FloatArray

    @property
    def u_applied(self) -> FloatArray:
        return self.actuation.u_applied

    @property
    def fresh(self) -> BoolArray:
        return self.actuation.fresh

    @property
    def mode(self) -> IntArray:
        return self.actuation.mode


class PlantStage(BufferedStage):
    """Actuator and plant: buffer 2 (eq. (20)) and the sampled quarter car (eq. (1)).

    Parameters
    ----------
    system : NetworkedSystem
        Plant, road and delay bounds.
    road : LoopRoad
        The road of these S loops.
    x0 : (4,) or (4, S) array, optional
        Initial state x(0) (default 0, as in the paper).
    failsafe : FailSafeLimits, optional
        The actuator's watchdog (:mod:`netsusp_core.failsafe`); None: buffer 2 holds the
        last command for ever, the paper's semantics.
    ticks : int, optional
        K: keep :attr:`trace` of the run (truth, y_c, u_applied, fresh, mode per tick).
    rating : ActuatorRating, optional
        The actuator's limits (:class:`~netsusp_core.failsafe.Plausibility`): a command
        beyond them is rejected and held over; None: any force (the paper's actuator).
    """

    def __init__(self, system: NetworkedSystem, road: LoopRoad,
                 x0: FloatArray | None = None, failsafe: FailSafeLimits | None = None,
                 ticks: int | None = None, rating: ActuatorRating | None = None) -> None:
        super().__init__(system.m_ca, 1, road.batch)
        self.system, self.road = system, road
        self.plausibility = (None if rating is None
                             else Plausibility(rating, system.plant.T, road.batch))
        self.watchdog = (None if failsafe is None
                         else ActuatorWatchdog(failsafe, system.m_ca, road.batch))
        self._normal = np.full(road.batch, ActuatorMode.NORMAL, dtype=np.int64)
        self._one = np.ones(road.batch)
        self.x: FloatArray = np.zeros((4, road.batch))  # x(k) [m, m, m/s, m/s]
        if x0 is not None:
            self.x[:] = np.asarray(x0, dtype=np.float64).reshape(4, -1)
        self.trace = None if ticks is None else _Trace(
            ticks, road.batch, truth=((SAMPLE_WIDTH,), np.float64), y=((3,), np.float64),
            u_applied=((), np.float64), fresh=((), bool), mode=((), np.int64))

    def sample(self, k: int) -> FloatArray:
        """What PLANT_TRUTH(k) carries: truth(k) = [x(k); v(k)].

        Returns
        -------
        (5, S) array
            x1, x2 [m], x3, x4 [m/s], v [m/s].
        """
        truth = np.vstack([self.x, self.road.velocity(k)[None, :]])
        if self.trace is not None:
            self.trace.put(k, truth=truth)
        return truth

    def actuate(self, k: int) -> Actuation:
        """Release buffer 2 (eq. (20)) and scale by the watchdog's gain: u(k) applied."""
        r = self.release(k)
        u_bar, fresh = r.value[0], r.fresh
        implausible = np.zeros_like(fresh)
        if self.plausibility is not None:  # a command beyond the rating is held over
            u_bar, good = self.plausibility.step(k, u_bar, fresh)
            implausible, fresh = fresh & ~good, good
        gain = self._one if self.watchdog is None else self.watchdog.step(k, fresh)
        mode = self._normal if self.watchdog is None else self.watchdog.mode
        return Actuation(u_bar, gain, gain * u_bar, fresh, r.stamp, mode.copy(), implausible)

    def timeseries(self, ticks: int, loop: int = 0) -> dict[str, FloatArray | BoolArray | IntArray]:
        """The first ``ticks`` ticks of one loop's :attr:`trace`, by column name with its unit:
        y_c (``sma_m_s2``, ``sd_m``, ``td_m``), the truth (``x1_m`` .. ``x4_m_s``,
        ``road_velocity_m_s``), ``u_applied_n``, ``ca_fresh``, ``actuator_mode``."""
        if self.trace is None:
            raise ParameterError("PlantStage: no trace (construct it with ticks=K)")
        c = {name: col[:ticks, ..., loop] for name, col in self.trace.columns.items()}
        return {**dict(zip(_Y_NAMES, c["y"].T, strict=True)),
                **dict(zip(_TRUTH_NAMES, c["truth"].T, strict=True)),
                "u_applied_n": c["u_applied"], "ca_fresh": c["fresh"], "actuator_mode": c["mode"]}

    def metrics(self, ticks: int, loop: int = 0) -> RunMetrics:
        """Eq. (8) and the RMS figures of the first ``ticks`` ticks of one loop's trace (PDS
        is the receivers' count, left at 0 here)."""
        c = self.timeseries(ticks, loop)
        y = np.stack([c[n] for n in _Y_NAMES], axis=1).astype(np.float64)[None]  # (1, ticks, 3)
        u = np.asarray(c["u_applied_n"], dtype=np.float64)[None]  # (1, ticks) [N]
        return run_metrics(y, u, self.system.weights)[0]

    def step(self, k: int) -> PlantStep:
        """:meth:`actuate`, output y_c(k) and move to x(k+1) (eq. (1)).

        Parameters
        ----------
        k : int
            The tick; strictly increasing from call to call.

        Returns
        -------
        PlantStep
        """
        system = self.system
        a = self.actuate(k)
        y: FloatArray = system.plant.C @ self.x + system.plant.E * a.u_applied
        self.x = system.A @ self.x + system.B * a.u_applied + self.road.plant_terms(k)[1]
        if self.trace is not None:
            self.trace.put(k, y=y, u_applied=a.u_applied, fresh=a.fresh, mode=a.mode)
        return PlantStep(a, y)


@dataclass(frozen=True)
class ControllerStep:
    """What the controller did at tick k: ``u`` (S,) u(k) [N]; ``fresh`` (S,) buffer 1
    fresh; ``valid`` (S,) the command is one (False: buffer 1 held beyond the sensor-hold
    limit, the command goes out with COMMAND_VALID = 0 and the actuator ignores it)."""

    u: FloatArray
    fresh: BoolArray
    valid: BoolArray


class ControllerStage(BufferedStage):
    """Buffer 1 (eq. (17)), the road information and law (16).

    Parameters
    ----------
    system : NetworkedSystem
    law : ControlLaw
        Gains from :func:`netsusp_core.design.design`.
    road : LoopRoad
        Built with ``law``; used when w(k) is known (``RoadInformation.PAPER``).
    road_information : RoadInformation, optional
        OBSERVER estimates w(k) from the road velocities in the packets instead.
    failsafe : FailSafeLimits, optional
        Its sensor-hold limit stops the commands while buffer 1 holds too long; None:
        always command (the paper).
    ticks : int, optional
        K: keep :attr:`trace` of the run (u, fresh, valid per tick).

    Notes
    -----
    Buffer 1 stores packets ``[x(s); v(s)]`` (5, S): the road sample shares the state's
    packet fate.
    """

    def __init__(self, system: NetworkedSystem, law: ControlLaw, road: LoopRoad,
                 road_information: RoadInformation = RoadInformation.PAPER,
                 failsafe: FailSafeLimits | None = None, ticks: int | None = None) -> None:
        if not road.with_law:
            raise ParameterError("road: ControllerStage needs a LoopRoad built with its law")
        super().__init__(system.m_sc, SAMPLE_WIDTH, road.batch)
        self.system, self.road, S = system, road, road.batch
        self.controller = Controller(system, law, S)
        self.road_information = RoadInformation(road_information)
        self.observer = (
            RoadObserver(system.exo, system.m_sc, S)
            if self.road_information is RoadInformation.OBSERVER
            else None
        )
        self.hold_limit = (None if failsafe is None
                           else SensorHoldLimit(failsafe, system.m_sc, S))
        self._valid = np.ones(S, dtype=bool)
        self.trace = None if ticks is None else _Trace(
            ticks, S, u=((), np.float64), fresh=((), bool), valid=((), bool))

    @property
    def law_name(self) -> str:
        """The design's name (a key of :data:`netsusp_core.design.DESIGNS`)."""
        return self.controller.law.name

    def step(self, k: int) -> ControllerStep:
        """Release buffer 1 (eq. (17)) and compute u(k) by law (16).

        Parameters
        ----------
        k : int
            The tick; strictly increasing from call to call, starting at 0.

        Returns
        -------
        ControllerStep
            u(k) (S,) [N] and whether buffer 1 released the sample stamped k - m_sc.
        """
        r = self.release(k)
        if self.observer is not None:
            terms = self.controller.road_terms(self.observer.step(r.fresh, r.value[4]))
        else:
            terms = self.road.at(k)
        u = self.controller.step(k, r.value[:4], r.fresh, terms)
        valid = self._valid if self.hold_limit is None else self.hold_limit.step(k, r.fresh)
        if self.trace is not None:
            self.trace.put(k, u=u, fresh=r.fresh, valid=valid)
        return ControllerStep(u=u, fresh=r.fresh, valid=valid)


class Loop:
    """One period of the networked loop, composed once (docs/nodes.md, *One tick*)::

        plant.sample(k)                       truth(k) = [x(k); v(k)]      -> channel 1
        controller.offer(k, ...)              what channel 1 delivered
        controller.step(k)                    buffer 1 (17), law (16)      -> channel 2
        plant.offer(k, ...)                   what channel 2 delivered, if a command
        plant.step(k)                         buffer 2 (20), g(k), eq. (1)

    The offline engine runs it for S loops with each packet's fate (arrived in time or
    not) drawn beforehand; each node runs its own part of it with S = 1, in this order,
    when its clock opens the gate, and the bus carries what the channels carry here.

    Parameters
    ----------
    system : NetworkedSystem
    law : ControlLaw
    road : LoopRoad
        Built with ``law``; shared by both stages.
    x0 : (4,) or (4, S) array, optional
    failsafe : FailSafeLimits, optional
    road_information : RoadInformation, optional
    wire : Wire, optional
        What the channels do to the values (the DBC's rounding); default nothing.
    ticks : int, optional
        K: keep both stages' traces.
    rating : ActuatorRating, optional
        The actuator's limits; None: any force.
    """

    def __init__(self, system: NetworkedSystem, law: ControlLaw, road: LoopRoad, *,
                 x0: FloatArray | None = None, failsafe: FailSafeLimits | None = None,
                 road_information: RoadInformation = RoadInformation.PAPER,
                 wire: Wire | None = None, ticks: int | None = None,
                 rating: ActuatorRating | None = None) -> None:
        self.plant = PlantStage(system, road, x0, failsafe, ticks, rating)
        self.controller = ControllerStage(system, law, road, road_information, failsafe,
                                          ticks)
        self.wire = wire or Wire()

    def tick(self, k: int, sample_arrives: BoolArray, command_arrives: BoolArray
             ) -> tuple[ControllerStep, PlantStep]:
        """Tick k of every loop.

        Parameters
        ----------
        k : int
        sample_arrives, command_arrives : (S,) bool arrays
            The channels' fates of the packets stamped k: True where the sample
            (sensor -> controller) / the command (controller -> actuator) arrives in
            time for its release at k + m.

        Returns
        -------
        (ControllerStep, PlantStep)
        """
        truth = self.plant.sample(k)
        self.controller.offer(k, self.wire.carry_sample(truth), sample_arrives)
        c = self.controller.step(k)
        # a command that is not one (COMMAND_VALID = 0) is never stored
        self.plant.offer(k, self.wire.carry_force(c.u)[None, :], command_arrives & c.valid)
        return c, self.plant.step(k)
