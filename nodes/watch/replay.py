"""One replay of a run from its frames: what the nodes' buffers did, tick by tick.

The bus carries everything the receiving stages were offered, and the instants at which
they released; the replay offers the same packets to the loop's own stages
(:class:`~netsusp_core.loop.ControllerStage` for buffer 1, eq. (17);
:class:`~netsusp_core.loop.PlantStage` for buffer 2, eq. (20), and the actuator's
watchdog) and releases them at those instants, so that freshness, holds, the
COMMAND_VALID gate, the applied force and the actuator's mode follow the rules the
nodes run, not a copy of them (docs/telemetry.md, *The replay*).

What arrives: a sensor packet stamped s with the first frame that completes it among
the accepted ``*_RX`` parts (classic CAN: SENSOR_STATE_A_RX, _B_RX, ROAD_RX; CAN FD:
SENSOR_SAMPLE_RX), a command with each accepted ACTUATOR_CMD_RX (its COMMAND_VALID is
the stage's ``valid``).  Accepted: the codec's CRC, layout and, with the run's keys, MAC
checks (``check=False``: no sequence state; the stamps order these messages, and a copy
the nodes refuse as REPLAYED is a DUPLICATE to the buffer, which changes no release).

When the stages release tick k (the events the nodes' clocks open their gates on, as
the bus shows them):

=========  ==========================================  ======================================
mode       buffer 1 (the controller)                   buffer 2 (the plant)
=========  ==========================================  ======================================
lockstep   the k-th FAULT_STATS(sensor->controller)    the k-th FAULT_STATS(controller->
           (0-based; counted on the first bus it        actuator), its barrier
           appears on: a gateway sends it on both)
realtime   its first ACTUATOR_CMD_TX(k): the            SYNC(k): the plant takes in what has
           controller releases, then sends it           arrived, then sends SYNC(k),
                                                        PLANT_TRUTH(k) and releases, in one
                                                        go; the replay releases when x(k) is
                                                        whole, with the commands that came
                                                        before SYNC(k)
=========  ==========================================  ======================================

Frames are taken in the log's order (the recorder's receive order).  In lockstep that
is the order each receiver saw, so the replay equals the nodes' own records; in realtime
a frame that reached a node within microseconds of the frame that marks the release is
read on the other side of it (docs/telemetry.md gives the figures).  The plant runs
every tick: a tick whose SYNC the log lacks is marked by its last PLANT_TRUTH frame, one
with neither is released with the next.

:class:`Replay` takes one frame at a time (the telemetry follows a growing log) and
returns the ticks it completed; :func:`replay_log` replays a whole log for the report.
Pure: frames in, records out; no clock but the frames' time stamps, no I/O.
"""

from __future__ import annotations

import math
from array import array
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

import can
import numpy as np

from netsusp_core.buffers import NO_STAMP, ReceiveStatus
from netsusp_core.channels import CHANNELS
from netsusp_core.failsafe import ActuatorMode
from netsusp_core.loop import BufferCounts, ControllerStage, LoopRoad, PlantStage
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    DecodeResult,
    FaultChannel,
    FaultStats,
    Identity,
    PlantTruth,
    SamplePart,
    SensorSample,
    SyncRecord,
)
from netsusp_core.scenario import Mode, Scenario
from netsusp_core.types import BoolArray, IntArray

from ..assembly import SampleAssembler
from ..clocks import Schedule
from .buslog import LogDecoder

__all__ = ["CHANNELS", "ChannelTick", "TickRecord", "Packet", "ReplayStep", "Replay",
           "ChannelFlags", "RunReplay", "replay_log", "MessageLatencies", "message_latencies",
           "deadline_misses", "LIVE_LAG_TICKS"]

SC, CA = CHANNELS  # the two network channels, by their scenario keys
#: Stamps kept for matching frames of one packet or tick (truths, SYNC times) [ticks].
MEMORY = 1024
#: A live replay (the telemetry) gives up waiting for the controller's release of tick k
#: once the plant has released k + this; the report's waits to the end of the log.
LIVE_LAG_TICKS = 16


@dataclass(frozen=True)
class ChannelTick:
    """One buffer's release at tick k, as the bus shows it.

    ``released``: the bus shows the release; ``fresh``: it released the packet stamped
    k - m (delivered); ``held``: a release at k >= m without it (a dropout); ``stamp``:
    the stamp of the value it output (None before the first packet, or not released);
    ``at``: the receive time stamp of the frame that marks the release [epoch s] (lockstep:
    the barrier; realtime: the marker in the module docstring), None if not released.
    """

    released: bool
    fresh: bool = False
    held: bool = False
    stamp: int | None = None
    at: float | None = None

    @classmethod
    def of(cls, fresh: BoolArray, stamp: IntArray, k: int, m: int, at: float) -> ChannelTick:
        """A release at k by a stage with delay bound m: its (1,) ``fresh`` and ``stamp``."""
        new, used = bool(fresh[0]), int(stamp[0])
        return cls(True, new, k >= m and not new, None if used == NO_STAMP else used, at)


#: Not released (the bus shows no release of the tick).
_UNRELEASED = ChannelTick(False)


@dataclass(frozen=True)
class TickRecord:
    """What the nodes did at tick k, as the replay of their stages gives it.

    Attributes
    ----------
    k : int
    sync_at : float or None
        Receive stamp of the first SYNC(k) [epoch s] (None: the log has none).
    sensor_to_controller, controller_to_actuator : ChannelTick
        Buffer 1's and buffer 2's release.
    force : float or None
        u_bar(k), the force buffer 2 released [N] (None before the first command).
    gain : float
        The watchdog's g(k) (1 without a fail-safe).
    u_applied : float
        g(k) u_bar(k), the force applied [N].
    mode : ActuatorMode
    truth : PlantTruth or None
        x(k) [m, m, m/s, m/s] and v(k) [m/s] as PLANT_TRUTH(k) carried them (None if the
        log has no complete one).
    y : tuple of float or None
        y_c(k) = C x(k) + E u(k) [m/s^2, m, m] of the plant stage, from the wire's x.
    """

    k: int
    sync_at: float | None
    sensor_to_controller: ChannelTick
    controller_to_actuator: ChannelTick
    force: float | None
    gain: float
    u_applied: float
    mode: ActuatorMode
    truth: PlantTruth | None
    y: tuple[float, float, float] | None

    def channel(self, key: str) -> ChannelTick:
        """The :class:`ChannelTick` of channel ``key`` (:data:`CHANNELS`)."""
        return self.sensor_to_controller if key == SC else self.controller_to_actuator


class Packet(NamedTuple):
    """A frame that completed a packet: its channel, TX (sent) or RX (delivered), stamp."""

    channel: str
    identity: Identity
    stamp: int


class ReplayStep(NamedTuple):
    """What one frame did: its decoding (``stamp``: the record's stamp or tick unwrapped
    against the last SYNC, None for other records), the packet it completed, and the
    ticks it completed, in order."""

    result: DecodeResult
    time: float
    stamp: int | None
    packet: Packet | None
    ticks: list[TickRecord]


@dataclass
class _Open:
    """A tick not yet complete: its SYNC and the releases so far."""

    sync_at: float | None = None
    releases: dict[str, ChannelTick] = field(default_factory=dict)
    actuation: tuple[float | None, float, float, ActuatorMode] | None = None
    y: tuple[float, float, float] | None = None


class Replay:
    """The run's stages, fed and released from its frames (module docstring).

    Parameters
    ----------
    scenario : Scenario
        The run's scenario: delay bounds, fail-safe limits, mode, T.
    codec : Codec
        The run's DBC, with its keys for an authenticated run
        (:func:`~netsusp_nodes.watch.buslog.run_codec`).
    ticks : int, optional
        The ticks to give records of (default the scenario's; a partial run's done).
    lag : int or None
        Ticks the plant may run ahead before a tick is given without the controller's
        release (None: wait for it, or :meth:`finish`).
    latencies : bool
        Also time every message from its release (:class:`MessageLatencies`).
    """

    def __init__(self, scenario: Scenario, codec: Codec, *, ticks: int | None = None,
                 lag: int | None = None, latencies: bool = False) -> None:
        system = scenario.system()
        law = scenario.design(system).law
        self.codec, self.schedule = codec, Schedule.of(scenario)
        self.realtime = scenario.mode is Mode.REALTIME
        self.n_ticks = scenario.n_ticks if ticks is None else ticks
        self.m = {SC: system.m_sc, CA: system.m_ca}
        self.lag = lag
        # the buffer sides of the nodes' stages; no road (only the plant's output
        # equation and the buffers are used, with x set from the wire)
        self.controller = ControllerStage(system, law, LoopRoad(system, None, 1, law),
                                          scenario.road_information, scenario.failsafe)
        self.plant = PlantStage(system, LoopRoad(system, None), failsafe=scenario.failsafe,
                                rating=scenario.actuator)
        self._assemblers = {  # as the controller node assembles (max_pending m_sc + 4)
            identity: SampleAssembler(SensorSample, layout=codec.sample_frames(SensorSample),
                                      max_pending=system.m_sc + 4)
            for identity in (Identity.TX, Identity.RX)}
        self._truths = SampleAssembler(PlantTruth, layout=codec.sample_frames(PlantTruth))
        self._sample_rx = frozenset(codec.messages(SensorSample, Identity.RX))
        self._truth_last = codec.messages(PlantTruth)[-1]
        self._decode = LogDecoder(codec)
        self.frames = 0
        self._last = {SC: -1, CA: -1}  # the last tick released per channel
        self._barriers = {SC: 0, CA: 0}  # the next tick each channel's barrier releases
        self._barrier_bus: dict[str, str] = {}
        self._open: dict[int, _Open] = defaultdict(_Open)
        self._truth: dict[int, PlantTruth] = {}
        self._truth_at: dict[int, float] = {}  # first PLANT_TRUTH frame of k [epoch s]
        self._next = 0  # the next tick to give
        #: Ticks whose packet (stamped k - m) arrived after the release at k, per channel.
        self.late: dict[str, set[int]] = {c: set() for c in CHANNELS}
        #: Per channel the tick (the last SYNC before it) of every ``*_RX`` packet frame
        #: the codec rejected (a bit the network flipped fails the E2E CRC or the MAC).
        self.rejected_packet_ticks: dict[str, list[int]] = {c: [] for c in CHANNELS}
        #: Per channel the releases given so far: (fresh, held) counts.
        self.fresh = dict.fromkeys(CHANNELS, 0)
        self.holds = dict.fromkeys(CHANNELS, 0)
        self.latencies = MessageLatencies(codec, self.schedule) if latencies else None
        self.finished = False
        #: Realtime: the plant's release of tick k due at SYNC(k) [epoch s], made when
        #: x(k) is whole; the commands that arrive meanwhile are offered after it.
        self._due: tuple[int, float] | None = None
        self._held_back: list[tuple[int, float, bool]] = []

    # -- frames in ---------------------------------------------------------------------
    def feed(self, msg: can.Message) -> ReplayStep:
        """One frame, in the log's order: what it did (:class:`ReplayStep`)."""
        self.frames += 1
        t = float(msg.timestamp)
        result, stamp = self._decode(msg)
        rec, name = result.record, result.message
        packet: Packet | None = None
        done: list[TickRecord] = []
        if rec is None:
            if result.identity is Identity.RX and name is not None:
                key = SC if name in self._sample_rx else (
                    CA if name.startswith("ACTUATOR_CMD") else None)
                if key is not None:
                    self.rejected_packet_ticks[key].append(self._decode.reference)
        elif isinstance(rec, SyncRecord):
            k = rec.tick
            if self._next <= k < self.n_ticks and self._open[k].sync_at is None:
                self._open[k].sync_at = t
            if self.realtime and not self.finished and self._last[CA] < k < self.n_ticks and (
                    self._due is None or self._due[0] < k):
                done += self._settle()  # the last one's x never came whole
                self._due = (k, t)
        elif isinstance(rec, SamplePart):
            if name is not None and name.startswith("PLANT_TRUTH"):
                self._truth_at.setdefault(rec.stamp, t)
                if isinstance(truth := self._truths.add(rec), PlantTruth):
                    self._truth[rec.stamp] = truth
                if name == self._truth_last and self.realtime:
                    if self._due is not None and self._due[0] == rec.stamp:
                        done += self._settle()
                    elif self._due is None:  # its SYNC is not in the log: this marks it
                        done += self._release(CA, rec.stamp, t)
            elif result.identity is not None:
                sample = self._assemblers[result.identity].add(rec)
                if sample is not None:
                    packet = Packet(SC, result.identity, sample.stamp)
                    if result.identity is Identity.RX:  # the controller uses these only
                        self._arrive(SC, sample.stamp, sample.values, True)
        elif isinstance(rec, ActuatorCommand):
            if result.identity is Identity.RX:
                packet = Packet(CA, Identity.RX, rec.stamp)
                if self._due is not None:  # after SYNC(k): for the next release
                    self._held_back.append((rec.stamp, rec.force, rec.valid))
                else:
                    self._arrive(CA, rec.stamp, rec.force, rec.valid)
            elif result.identity is Identity.TX:
                packet = Packet(CA, Identity.TX, rec.stamp)
                if self.realtime:
                    done += self._release(SC, rec.stamp, t)
        elif isinstance(rec, FaultStats) and not self.realtime:
            # FAULT_STATS(k): phase k delivered, the receiving stage runs tick k (as the
            # node's barrier: the newest counts).  A gateway sends it on both buses; the
            # log orders frames of two buses only by their time stamps, so the copy on the
            # other bus may come before the packet it closes: one bus only, the first.
            key = SC if rec.channel is FaultChannel.SENSOR_TO_CONTROLLER else CA
            if self._barrier_bus.setdefault(key, str(msg.channel)) == str(msg.channel):
                for k in range(self._barriers[key], min(rec.tick, self.n_ticks - 1) + 1):
                    done += self._release(key, k, t)
                self._barriers[key] = max(self._barriers[key], rec.tick + 1)
        if self.latencies is not None and name is not None and stamp is not None:
            self.latencies.add(name, stamp, t, result.identity)
        return ReplayStep(result, t, stamp, packet, done)

    def _arrive(self, key: str, stamp: int, value: float | tuple[float, ...],
                valid: bool) -> None:
        """A packet delivered: offered to its receiving stage, as the node offers it."""
        stage = self.controller if key == SC else self.plant
        status = stage.offer(stamp, value, valid)  # the COMMAND_VALID gate: the stage's
        if status is ReceiveStatus.LATE:
            self.late[key].add(stamp + self.m[key])

    def _settle(self) -> list[TickRecord]:
        """Realtime: make the plant's release due at SYNC(k) (with x(k) if it came), then
        offer the commands that arrived after SYNC(k)."""
        if self._due is None:
            return []
        (k, at), self._due = self._due, None
        out = self._release(CA, k, at)
        for stamp, force, valid in self._held_back:
            self._arrive(CA, stamp, force, valid)
        self._held_back.clear()
        return out

    # -- releases ----------------------------------------------------------------------
    def _release(self, key: str, k: int, at: float) -> list[TickRecord]:
        if self.finished or k <= self._last[key] or not 0 <= k < self.n_ticks:
            return []  # the end was declared, a repeated marker, or beyond the run
        if key == SC:
            r = self.controller.release(k)
            self._put(k, SC, ChannelTick.of(r.fresh, r.stamp, k, self.m[SC], at))
        else:  # the plant runs every tick: one whose marker is missing goes with this one
            for j in range(self._last[CA] + 1, k + 1):
                self._actuate(j, at)
        self._last[key] = k
        return self._complete()

    def _put(self, k: int, key: str, tick: ChannelTick) -> None:
        if k >= self._next:  # else given already without it (``lag``): counted only
            self._open[k].releases[key] = tick
        self.fresh[key] += tick.fresh
        self.holds[key] += tick.held

    def _actuate(self, k: int, at: float) -> None:
        """Buffer 2 and the watchdog at k; y_c(k) by the plant stage from the wire's x(k)."""
        truth = self._truth.get(k)
        y: tuple[float, float, float] | None = None
        if truth is None:
            a = self.plant.actuate(k)
        else:
            self.plant.x[:, 0] = truth.x
            step = self.plant.step(k)  # x(k+1) is not used: the next x comes from the wire
            a, y = step.actuation, (float(step.y[0, 0]), float(step.y[1, 0]),
                                    float(step.y[2, 0]))
        tick = ChannelTick.of(a.fresh, a.stamp, k, self.m[CA], at)
        self._put(k, CA, tick)
        self._open[k].actuation = (None if tick.stamp is None else float(a.u_bar[0]),
                                   float(a.gain[0]), float(a.u_applied[0]),
                                   ActuatorMode(int(a.mode[0])))
        self._open[k].y = y

    def _resolved(self, k: int) -> bool:
        if self._last[CA] < k:
            return False
        return self._last[SC] >= k or (self.lag is not None and self._last[CA] >= k + self.lag)

    def _complete(self, *, through: int | None = None) -> list[TickRecord]:
        """Give every tick, in order, that is complete (or up to ``through``)."""
        out: list[TickRecord] = []
        while self._next < self.n_ticks and (
                self._resolved(self._next) or (through is not None and self._next <= through)):
            k = self._next
            o = self._open.pop(k, _Open())
            force, gain, u, mode = o.actuation or (None, 1.0, 0.0, ActuatorMode.NORMAL)
            out.append(TickRecord(k, o.sync_at, o.releases.get(SC, _UNRELEASED),
                                  o.releases.get(CA, _UNRELEASED), force, gain, u, mode,
                                  self._truth.pop(k, None), o.y))
            self._next += 1
        if len(self._truth) + len(self._truth_at) > 2 * MEMORY:  # bounded memory
            for old in [s for s in self._truth if s < self._next]:
                del self._truth[old]
            for old in [s for s in self._truth_at if s < self._next - MEMORY // 2]:
                del self._truth_at[old]
        return out

    def counts(self) -> dict[str, BufferCounts]:
        """Per channel the buffer's counts over the ticks released so far (a node reports
        its own over the ticks it ran: the same when the bus showed every release)."""
        return {SC: self.controller.counts(self._last[SC] + 1),
                CA: self.plant.counts(self._last[CA] + 1)}

    def truth_at(self, k: int) -> float | None:
        """Receive stamp of the first PLANT_TRUTH(k) frame [epoch s] (recent ticks)."""
        return self._truth_at.get(k)

    def finish(self) -> list[TickRecord]:
        """The end of the frames: every tick the plant released, complete or not."""
        if self.finished:
            return []
        out = self._settle()
        out += self._complete(through=self._last[CA])
        self.finished = True
        return out


@dataclass(frozen=True)
class ChannelFlags:
    """One channel's buffer, tick by tick, as the replay gives it; (K,) bool arrays.

    ``released``: the bus shows the receiver's release of tick k; ``delivered``: it was
    fresh (the packet stamped k - m had arrived); ``held``: a release at k >= m without
    it; ``late``: held, and the packet did arrive -- after its release.
    """

    released: BoolArray
    delivered: BoolArray
    held: BoolArray
    late: BoolArray


@dataclass(frozen=True)
class RunReplay:
    """A whole log replayed (:func:`replay_log`).

    ``ticks`` the :class:`TickRecord` of ticks 0 .. K-1; ``flags`` per channel;
    ``rejected_packet_ticks`` per channel; realtime only (else empty):
    ``deadline_missed`` per node (plant, controller), (K,) bool, and
    ``message_latency_ms`` per DBC message (:class:`MessageLatencies`).
    """

    ticks: list[TickRecord]
    flags: dict[str, ChannelFlags]
    rejected_packet_ticks: dict[str, list[int]]
    deadline_missed: dict[str, BoolArray]
    message_latency_ms: dict[str, dict[str, float]]
    #: Per channel what the replay's buffer counted over the ticks it released, as the
    #: nodes report theirs (buffer1, buffer2).
    counts: dict[str, BufferCounts]
    #: Commands offered with COMMAND_VALID 0 (never stored), as the plant counts them.
    not_valid_commands: int


def replay_log(frames: Iterable[can.Message], scenario: Scenario, codec: Codec,
               ticks: int | None = None) -> RunReplay:
    """Replay a whole log (bus.log, in order) over ``ticks`` ticks (default the scenario's)."""
    replay = Replay(scenario, codec, ticks=ticks, latencies=scenario.mode is Mode.REALTIME)
    records: list[TickRecord] = []
    for msg in frames:
        records += replay.feed(msg).ticks
    records += replay.finish()
    n = replay.n_ticks
    by_k = {r.k: r for r in records}
    flags = {}
    for key in CHANNELS:
        cols = np.zeros((3, n), dtype=bool)
        for k, r in by_k.items():
            c = r.channel(key)
            cols[:, k] = (c.released, c.fresh, c.held)
        late = np.zeros(n, dtype=bool)
        late[[k for k in replay.late[key] if 0 <= k < n]] = True
        flags[key] = ChannelFlags(cols[0], cols[1], cols[2], late & cols[2])
    realtime = replay.realtime
    return RunReplay(
        [by_k.get(k) or _missing(k) for k in range(n)], flags, replay.rejected_packet_ticks,
        deadline_misses(records, replay.schedule, n) if realtime else {},
        replay.latencies.result() if replay.latencies is not None else {},
        replay.counts(), replay.plant.not_valid)


def _missing(k: int) -> TickRecord:
    """A tick the plant never released on the bus."""
    return TickRecord(k, None, _UNRELEASED, _UNRELEASED, None, 1.0, 0.0, ActuatorMode.NORMAL,
                      None, None)


def deadline_misses(ticks: Iterable[TickRecord], schedule: Schedule,
                    n_ticks: int) -> dict[str, BoolArray]:
    """Realtime: the ticks whose gate the bus shows opened more than the deadline late.

    ``plant``: SYNC(k) later than ``schedule.plant_at(t0, k)`` (t0:
    :meth:`Schedule.anchor` of the log's SYNCs); ``controller``: its release of k (its
    first ACTUATOR_CMD_TX(k)) later than ``schedule.controller_at(t(SYNC(k)))``.  The
    nodes count their own misses on their own clocks (the reports); these are the same
    events as the recorder's stamps show them, so that they can be drawn where they were.
    """
    ticks = [r for r in ticks if 0 <= r.k < n_ticks]
    out = {"plant": np.zeros(n_ticks, dtype=bool), "controller": np.zeros(n_ticks, dtype=bool)}
    sync = {r.k: r.sync_at for r in ticks if r.sync_at is not None}
    if not sync:
        return out
    t0 = schedule.anchor(sync)
    for r in ticks:
        if r.sync_at is None:
            continue
        out["plant"][r.k] = r.sync_at - schedule.plant_at(t0, r.k) > schedule.deadline_s
        if (at := r.sensor_to_controller.at) is not None:
            out["controller"][r.k] = at - schedule.controller_at(r.sync_at) > schedule.deadline_s
    return out


class MessageLatencies:
    """Per DBC message the time from its release to its (first) frame on the bus.

    Every time is a receive stamp of the launcher's recorder (the kernel's), so all are
    on one clock.  Releases (the same events the replay releases the stages at):

    =====================  ==========================================================
    message                released at
    =====================  ==========================================================
    SYNC, PLANT_TRUTH*     the plant's tick k, ``schedule.plant_at(t0, k)``, t0 the
                           :meth:`Schedule.anchor` of every SYNC
    SENSOR_*_TX, ROAD_TX   the first frame of the last PLANT_TRUTH message of sample k
    ACTUATOR_CMD_TX        ``schedule.controller_at(t(SYNC(k)))``, the controller's gate
    any *_RX               its *_TX twin: the network's hold, injected delay and jitter
    =====================  ==========================================================

    The plant's t0 is not on the bus; anchoring it at SYNC(0) would make every later
    frame look early when SYNC(0) itself was late (a start-up stall).  The earliest SYNC
    against the schedule is the tightest anchor no frame precedes: SYNC's minimum latency
    is 0 by construction, so its figures are lower bounds by the best case (on these
    buses, tens of microseconds).  docs/protocol.md sets these against the worst-case
    response times of the message set (:mod:`netsusp_core.canbus.timing`).
    """

    def __init__(self, codec: Codec, schedule: Schedule) -> None:
        self.codec, self.schedule = codec, schedule
        self._truth_last = codec.messages(PlantTruth)[-1]
        self._first: dict[str, dict[int, float]] = defaultdict(dict)  # message -> stamp -> t
        self._sync: dict[int, float] = {}
        self._t0 = math.inf
        self._seen_sync0 = False
        #: SYNC, PLANT_TRUTH*: t - plant_at(0, k), made latencies when t0 is known [s]
        self._offsets: dict[str, array[float]] = defaultdict(lambda: array("d"))
        self._samples: dict[str, array[float]] = defaultdict(lambda: array("d"))

    def add(self, name: str, stamp: int, t: float, identity: Identity | None) -> None:
        """An accepted frame of DBC message ``name``, stamped (SYNC: ticked) ``stamp``."""
        first = self._first[name]
        if stamp in first:
            return  # a duplicate (the network's): the first copy is timed
        first[stamp] = t
        if len(first) > 2 * MEMORY:  # forget the oldest half
            for old in sorted(first)[:MEMORY]:
                del first[old]
        release: float | None
        twin = self.codec.spec.partner(self.codec.spec.message(name))
        if name == "SYNC" or name.startswith("PLANT_TRUTH"):
            if name == "SYNC":
                self._sync[stamp] = t
                self._t0 = min(self._t0, self.schedule.anchor({stamp: t}))
                self._seen_sync0 |= stamp == 0
                self._sync.pop(stamp - MEMORY, None)
            self._offsets[name].append(t - self.schedule.plant_at(0.0, stamp))
            return
        if identity is Identity.RX and twin is not None:
            release = self._first[twin.name].get(stamp)
        elif name.startswith("ACTUATOR_CMD"):
            sync = self._sync.get(stamp)
            release = None if sync is None else self.schedule.controller_at(sync)
        else:  # the sensor's TX frames
            release = self._first[self._truth_last].get(stamp)
        if release is not None:
            self._samples[name].append(t - release)

    def result(self) -> dict[str, dict[str, float]]:
        """Per message: ``median_ms``, ``p99_ms``, ``max_ms``, ``count`` ({} without SYNC(0))."""
        if not self._seen_sync0:
            return {}
        samples = {n: np.frombuffer(v, dtype=np.float64) for n, v in self._samples.items()}
        for n, v in self._offsets.items():
            samples[n] = np.frombuffer(v, dtype=np.float64) - self._t0
        out = {}
        for n, s in sorted(samples.items()):
            if len(s):
                ms = s * 1e3
                out[n] = {"median_ms": float(np.median(ms)),
                          "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
                          "count": len(ms)}
        return out


def message_latencies(frames: Iterable[can.Message], codec: Codec,
                      schedule: Schedule) -> dict[str, dict[str, float]]:
    """:class:`MessageLatencies` of a whole log (frames decoded as :class:`Replay` does)."""
    lat, decode = MessageLatencies(codec, schedule), LogDecoder(codec)
    for f in frames:
        result, stamp = decode(f)
        if result.message is not None and stamp is not None:
            lat.add(result.message, stamp, float(f.timestamp), result.identity)
    return lat.result()
