"""The node framework: a bus handed in, the codec, one receive path, status and reports.

A node is ``decode -> stage -> encode``: :meth:`Node.on_record` feeds decoded records
to a netsusp_core stage, :meth:`Node.poll` runs the stage when the clock opens its
gate, and :meth:`Node.send` encodes what it produced.  The node is one thread: it
receives through :class:`~netsusp_nodes.receive.Receiver` (``bus.recv`` in its own
loop, no python-can Notifier thread).  :meth:`Node.step` is driven by :meth:`Node.run`
or by a test.
The caller owns the buses: it hands them in and shuts them down after :meth:`close`.
"""

from __future__ import annotations

import errno
import logging
import time
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

import can

import netsusp_core.canbus  # noqa: F401  (registers the bus of [network] model = "can")
from netsusp_core.alarm import WINDOW_TICKS, SecurityAlarm, alarm_threshold
from netsusp_core.canbus.vehicle_bus import corner_specs
from netsusp_core.errors import BusError, BusTimeoutError, ScenarioError
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    DecodeResult,
    EncodableRecord,
    FailSafeReason,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    ProtocolSpec,
    Record,
    Rejection,
    SensorSample,
    SyncRecord,
)
from netsusp_core.scenario import Scenario

from . import host
from .clocks import Clock
from .keyfile import Security
from .receive import Receiver, can_filters
from .reports import NodeReport
from .tally import Tally

__all__ = ["BARRIER_TIMEOUT_S", "HEARTBEAT_TIMEOUT_S", "Node", "scenario_codecs"]

log = logging.getLogger("netsusp.nodes")

#: A running node whose NODE_STATUS heartbeat (every 100 ms, the DBC's cycle time) has
#: not been seen for this long is hung [s] (the launcher's supervision, the telemetry).
HEARTBEAT_TIMEOUT_S = 1.0
#: A node that sees neither a frame nor progress for this long gives up [s].
BARRIER_TIMEOUT_S = 30.0
#: Frames read per drain at most: under a flood a node still runs its stage and sends its
#: heartbeat between batches (the rest wait in the socket).
DRAIN_LIMIT = 512
#: Rejections that mean a frame did not authenticate (SecOC), logged as intrusions.
INTRUSION = frozenset({Rejection.BAD_MAC, Rejection.REPLAYED, Rejection.STALE})
#: Dropped: a stamp or tick no sender can have made yet (beyond the newest SYNC), or
#: outside the run.
STAMP_OUT_OF_RUN = "STAMP_OUT_OF_RUN"

def scenario_codecs(scenario: Scenario, security: Security | None = None
                    ) -> tuple[Codec, ...]:
    """One codec per corner the node speaks for: the quarter car's one (the scenario's DBC);
    with ``[vehicle]`` four, each a corner's frames under the quarter car's records
    (:func:`~netsusp_core.canbus.vehicle_bus.corner_specs`), SYNC and the cyclic frames in
    the first (docs/nodes.md, *The full car*)."""
    if scenario.vehicle is None:
        return (Codec(scenario.dbc_path, security),)
    return tuple(Codec(spec=spec, security=security)
                 for spec in corner_specs(scenario.vehicle.priority))


def _merged(codecs: Sequence[Codec]) -> ProtocolSpec:
    """Every message of the codecs' DBC views, by name (one name, one frame)."""
    if len(codecs) == 1:
        return codecs[0].spec
    first = codecs[0].spec
    return ProtocolSpec(first.path, first.db, {n: m for c in codecs
                                               for n, m in c.spec.messages.items()})


class Node:
    """Base of the four nodes.

    Parameters
    ----------
    bus : can.BusABC
        Ready-made (virtual in tests, socketcan or a real adapter in production).
    scenario : Scenario
    clock : Clock
        :class:`~netsusp_nodes.clocks.LockstepClock` or :class:`~netsusp_nodes.clocks.RealtimeClock`.
    buses : sequence of can.BusABC, optional
        More buses to listen to (the injector as a gateway).
    security : Security, optional
        SecOC keys (CAN FD only): the node signs what it sends and verifies what it
        reads (docs/security.md); None: E2E only.
    """

    node_id: ClassVar[NodeId]
    #: DBC messages this node reads besides those of :meth:`reads` (its bus filters).
    listens: ClassVar[tuple[str, ...]] = ()
    #: Command-line prefixes of further buses the node may be handed (``buses``).
    extra_buses: ClassVar[tuple[str, ...]] = ()
    #: A gateway (handed a second bus): DBC messages bridged unchanged from the first bus to
    #: the second, and from the second to the first (the frames' sides, not their IDs: on
    #: udp_multicast a sender gets its own frames back).
    bridged: ClassVar[tuple[tuple[str, ...], tuple[str, ...]]] = ((), ())
    #: The channel whose FAULT_STATS are this node's lockstep barrier (:attr:`barrier`).
    barrier_channel: ClassVar[FaultChannel | None] = None

    def __init__(self, bus: can.BusABC, scenario: Scenario, clock: Clock,
                 buses: Sequence[can.BusABC] = (), security: Security | None = None) -> None:
        self.bus, self.scenario, self.clock = bus, scenario, clock
        #: When each stage runs (the period's home on the node side): the clock's.
        self.schedule = clock.schedule
        self.more_buses = tuple(buses)
        # classic or CAN FD, as the scenario says; authenticated with keys (FD only); the
        # full car: a codec per corner (its frames), SYNC and the cyclic ones in the first
        self.codecs = scenario_codecs(scenario, security)
        self.codec = self.codecs[0]
        #: Every message the node's codecs know, by name (IDs, filters, counts).
        self.spec = _merged(self.codecs)
        self._corner_of = {fid: c for c in reversed(range(len(self.codecs)))
                           for fid in self.codecs[c].spec.by_id}  # shared frames: the first
        #: The corner the frame being handled belongs to (0: the quarter car, shared frames).
        self.rx_corner = 0
        #: What the node counts of the codec's results: rejections, E2E counters.
        self.tally = Tally(self.spec)
        self._intrusions: dict[str, int] = {}  # rejected as forged/replayed since the log
        #: Refused frames counted, their rate against what the network's faults explain.
        self.alarm = SecurityAlarm(alarm_threshold(self._expected_events()))
        self._intrusion_logged = -float("inf")
        self.n_ticks = scenario.n_ticks
        self.tick = 0
        self.state = NodeState.STARTING
        #: Why the node is FAIL_SAFE or DEGRADED (NODE_STATUS's FAILSAFE_REASON).
        self.reason = FailSafeReason.NONE
        self.bus_errors = 0
        self._last_status = -float("inf")
        self._stop = False
        #: Set when the run ends before the node finished (its report says so).
        self.interrupted = False
        #: NODE_STATUS_PLANT said tick N, verified: the run is over (for its listeners).
        self.plant_finished = False
        #: The last tick whose phase of :attr:`barrier_channel` the injector has delivered
        #: (its FAULT_STATS): lockstep, the stage of tick k waits for ``barrier >= k``.
        self.barrier = -1
        self.status_period_s = self.cycle_s(f"NODE_STATUS_{self.node_id.name}")
        self.buses = (bus, *buses)
        reads = self.reads()
        self._wanted = frozenset(self.spec.message(n).frame_id for n in reads)
        for b in self.buses:  # kernel filters where the backend has them (SocketCAN)
            if type(b)._apply_filters is not can.BusABC._apply_filters:
                b.set_filters(can_filters(self.spec, *reads))
        self.receiver = Receiver(self.buses, self._wanted)
        #: The bus the frame being handled came from.
        self.rx_bus: can.BusABC = bus
        #: Frames the node dropped after decoding, by reason (its report's rejections).
        self.dropped: dict[str, int] = {}
        #: The newest SYNC heard (tick, arrival on the clock) by a node that reads SYNC.
        self.last_sync: tuple[int, float | None] = (0, None)

    def _expected_events(self) -> float:
        """Mean refused frames per alarm window the network's own faults give this node:
        each corrupted or duplicated frame of the channel it receives through (the
        plant's and the controller's :attr:`barrier_channel`) fails its MAC or is REPLAYED.
        Without SecOC (classic frames, ``--insecure``) they make none: a corrupted frame
        fails E2E, a copy is a DUPLICATE, neither a security event."""
        if self.barrier_channel is None or self.codec.security is None:
            return 0.0
        kind, ch = ((SensorSample, self.scenario.sensor_to_controller)
                    if self.barrier_channel is FaultChannel.SENSOR_TO_CONTROLLER
                    else (ActuatorCommand, self.scenario.controller_to_actuator))
        frames = len(self.corner_messages(kind, Identity.RX))  # per tick: a packet per corner
        faults = ch.model.corruption_probability + ch.model.duplicate_probability
        return float(WINDOW_TICKS * frames * faults)

    def per_corner(self, kind: type[EncodableRecord], identity: Identity = Identity.TX
                   ) -> list[tuple[str, ...]]:
        """Per corner the DBC messages of a ``kind`` record (:meth:`Codec.messages`)."""
        return [c.messages(kind, identity) for c in self.codecs]

    def corner_messages(self, kind: type[EncodableRecord], identity: Identity = Identity.TX
                        ) -> tuple[str, ...]:
        """The DBC messages of ``kind`` of every corner, in order."""
        return tuple(n for names in self.per_corner(kind, identity) for n in names)

    # -- subclass hooks ---------------------------------------------------------
    def reads(self) -> tuple[str, ...]:
        """The DBC messages this node reads: :attr:`listens` and, in subclasses, those
        the DBC's frame format decides (:meth:`Codec.messages`)."""
        return self.listens

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        """Feed one accepted record (decoded from ``msg``) to the stage."""

    def poll(self) -> bool:
        """Run whatever the clock lets run now; True if a stage ran."""
        return False

    @property
    def done(self) -> bool:
        """True when the node has finished its run (here: when the plant has)."""
        return self.plant_finished

    @property
    def wakes_on_frames(self) -> bool:
        """Wait for frames (True), or sleep until the clock's next gate and take what has
        arrived then (False: a realtime node whose gates are times; frames keep their
        kernel time stamps, :meth:`Clock.arrival`).  Not waking for each frame halves the
        wake-ups of a realtime tick (docs/nodes.md, *A lean tick*)."""
        return True

    def waiting_for(self) -> str:
        """What the node is waiting for (named in a timeout)."""
        return "frames"

    def finish(self) -> None:
        """Called once when :attr:`done` (e.g. deliver what is still queued)."""

    def outputs(self) -> dict[str, Any]:
        """Time series for ``timeseries.csv`` (name with unit -> (N,) array); none here."""
        return {}

    def report(self) -> NodeReport:
        """The node's report (subclasses extend :meth:`common_report`)."""
        return NodeReport(**self.common_report())

    def cycle_s(self, message: str) -> float:
        """The DBC's cycle time of a CYCLIC message [s] (1 s if it gives none)."""
        return (self.codec.spec.message(message).cycle_time_ms or 1000) / 1000.0

    # -- frames -----------------------------------------------------------------
    def send(self, records: Iterable[EncodableRecord | can.Message],
             bus: can.BusABC | None = None, corner: int = 0) -> None:
        """Encode (as ``corner``'s frames) and send in order; retries SocketCAN's full TX
        queue (ENOBUFS)."""
        codec = self.codecs[corner]
        for item in records:
            frames = (item,) if isinstance(item, can.Message) else codec.encode(item)
            for frame in frames:
                self._send_frame(frame, bus or self.bus)

    def _send_frame(self, frame: can.Message, bus: can.BusABC) -> None:
        for attempt in range(200):
            try:
                bus.send(frame, timeout=0.5)
                return
            except can.CanOperationError as exc:
                full = getattr(exc, "error_code", None) == errno.ENOBUFS or (
                    "No buffer space" in str(exc))  # SocketCAN's TX queue (10 frames)
                if not full:
                    self.bus_errors += 1
                    raise BusError(f"{self.node_id.name}: send failed: {exc}") from exc
                time.sleep(0.0005 * (attempt + 1))  # the qdisc drains at the bit rate
        self.bus_errors += 1
        raise BusError(f"{self.node_id.name}: TX queue full for 10 s (ENOBUFS)")

    def broadcast(self, record: EncodableRecord) -> None:
        """Send ``record`` on every bus the node is on (a gateway: both sides)."""
        for bus in self.buses:
            self.send([record], bus)

    def missed(self, k: int, m: int, fresh: bool, *messages: str) -> None:
        """E2E NO_NEW_DATA for ``messages`` when the packet due at tick k (k >= m) was not."""
        if k >= m and not fresh:
            for name in messages:
                self.tally.no_new_data(name)

    def send_status(self, *, force: bool = False) -> None:
        """NODE_STATUS now if forced or the heartbeat is due."""
        if force or self.clock.status_due(self._last_status, self.status_period_s):
            self._last_status = self.clock.now()
            rejected = sum(self.tally.rejected.values())
            status = NodeStatus(self.node_id, self.state, self.tick, rejected,
                                self.clock.misses, self.bus_errors, self.reason,
                                self.alarm.active(self.tick))
            self.broadcast(status)

    # -- the loop ---------------------------------------------------------------
    def step(self, first: tuple[can.BusABC, can.Message] | None = None) -> bool:
        """Handle ``first`` and every frame received so far, then let the stage run.

        Returns True on progress: a stage ran or the node's tick moved (frames alone,
        heartbeats among them, are not progress).
        """
        self.clock.begin_step()
        tick = self.tick
        self._drain(first)
        ran = False
        while not self.done and self.poll():  # one stage may open the next one's gate
            ran = True
            self._drain()  # what arrived meanwhile counts for the next one
        self.send_status()
        if self.tick != tick:
            self.clock.ticks_done(self.tick - tick)
        return ran or self.tick != tick

    def _drain(self, first: tuple[can.BusABC, can.Message] | None = None) -> int:
        """Decode and handle every frame received so far; how many there were."""
        handled = 0
        if first is not None:
            handled += self._handle(*first)
        for read, (bus, msg) in enumerate(self.receiver.pending(), 1):
            handled += self._handle(bus, msg)
            if read >= DRAIN_LIMIT:  # a flood: let the stage and the heartbeat run too
                break
        return handled

    def _handle(self, bus: can.BusABC, msg: can.Message) -> int:
        if msg.arbitration_id not in self._wanted:  # software-filtered buses (udp, virtual)
            return 0
        self.rx_bus = bus
        self.rx_corner = corner = self._corner_of.get(msg.arbitration_id, 0)
        result = self.codecs[corner].decode(msg, reference_tick=self.tick)
        self.tally.add(result)
        record = result.record
        if isinstance(record, SyncRecord) and record.period_us != self.schedule.period_us:
            return self._other_period(record, result)
        if self.more_buses and record is not None:  # a gateway: bridge by the frame's side
            side = 0 if bus is self.bus else 1
            if result.message in self.bridged[side]:
                self.send([msg], self.more_buses[0] if side == 0 else self.bus)
        # a forwarder's read of a frame it holds no key for (authenticated False) is
        # bridged and moves none of the base's state: no SYNC bound, no "finished", no
        # barrier (the injector's stage takes only packet frames, their hop tags verified)
        verified = result.authenticated is not False
        if isinstance(record, SyncRecord) and verified and record.tick >= self.last_sync[0]:
            self.last_sync = (record.tick, self.clock.arrival(msg.timestamp))
        elif isinstance(record, NodeStatus) and verified and record.node is NodeId.PLANT:
            self.plant_finished |= record.tick >= self.n_ticks  # the plant's own word only
        elif (isinstance(record, FaultStats) and verified
              and record.channel is self.barrier_channel):
            self._barrier(record)
        if record is not None:
            self.on_record(record, result, msg)
        else:
            log.debug("%s: rejected: %s", self.node_id.name, result.detail)
            if result.reason in INTRUSION:
                self._intrusion(result, msg)
        return 1

    def _other_period(self, record: SyncRecord, result: DecodeResult) -> int:
        """A SYNC whose PERIOD_US is not this node's schedule's: verified, it is the plant's
        own word -- the nodes run different scenarios, and this one stops; unverified (E2E
        only, or read by the forwarder) it may be anyone's: dropped, counted and said."""
        what = (f"{self.node_id.name}: SYNC({record.tick}) says PERIOD_US {record.period_us} us;"
                f" this node's scenario {self.scenario.name} has T = "
                f"{self.schedule.period_us} us")
        if result.authenticated:
            raise ScenarioError(f"{what}: the nodes run different scenarios")
        if (n := self.drop("PERIOD_MISMATCH")) & (n - 1) == 0:  # the 1st, 2nd, 4th, 8th ...: said, not a flood of lines
            log.error("%s: not used (not authenticated: another scenario's plant on this bus, "
                      "or a forged frame; %d so far)", what, n)
        return 1

    def _barrier(self, record: FaultStats) -> None:
        """FAULT_STATS(k): the injector has delivered phase k.  Verified (or E2E only with
        ``--insecure``), once per tick (the newest counts), and never for a tick not yet
        begun: beyond the newest SYNC (the plant: its own tick) it is dropped."""
        if record.tick > max(self.last_sync[0], self.tick):
            self.drop(STAMP_OUT_OF_RUN)
        else:
            self.barrier = max(self.barrier, record.tick)

    def drop(self, reason: str) -> int:
        """Count a decoded frame the node will not use (its report's rejections); how
        many of ``reason`` so far."""
        self.dropped[reason] = n = self.dropped.get(reason, 0) + 1
        return n

    def _intrusion(self, result: DecodeResult, msg: can.Message) -> None:
        assert result.reason is not None
        self.security_event(result.reason.value, self.frame_label(result.message,
                                                                  msg.arbitration_id),
                            result.detail)

    def frame_label(self, message: str | None, frame_id: int | None = None) -> str:
        """``0x020 ACTUATOR_CMD_RX``: a frame as the alarm counts it (its ID says who
        claims to have sent it, the DBC's sender)."""
        fid = self.spec.message(message).frame_id if frame_id is None and message else (
            frame_id or 0)
        return f"0x{fid:03X} {message or '(not in the DBC)'}"

    def security_event(self, reason: str, frame: str, detail: str) -> None:
        """A frame refused as forged, replayed or implausible: counted by the alarm
        (:mod:`netsusp_core.alarm`), one WARNING per second at most (a burst is one line,
        with its count by reason) and an ERROR when the alarm is raised."""
        self._intrusions[reason] = self._intrusions.get(reason, 0) + 1
        was = self.alarm.raised_at
        self.alarm.note(reason, frame, self.tick)
        if was is None and self.alarm.raised_at is not None:
            log.error("%s: SECURITY ALARM at tick %d: more than %d refused frames in %d ticks "
                      "(forged, replayed or implausible; the network's own faults explain "
                      "at most that many); last: %s %s: %s", self.node_id.name, self.tick,
                      self.alarm.threshold, self.alarm.window, reason, frame, detail)
        now = self.clock.now()
        if now - self._intrusion_logged >= 1.0:
            counts = ", ".join(f"{n} {r}" for r, n in sorted(self._intrusions.items()))
            log.warning("%s: rejected %s (not authentic, not fresh or not plausible: forged, "
                        "replayed, or duplicated by the network); last: %s", self.node_id.name,
                        counts, detail)
            self._intrusions.clear()
            self._intrusion_logged = now

    def run(self) -> NodeReport:
        """Run until :attr:`done`; BusTimeoutError after BARRIER_TIMEOUT_S without progress
        (no stage run, no tick moved: a peer that is alive but stuck ends the run too;
        before the first stage that times :func:`~netsusp_nodes.host.start_up_factor`)."""
        progress_at = self.clock.now()
        # until its first stage the node waits for peers still starting (imports, designs)
        limit = BARRIER_TIMEOUT_S * host.start_up_factor()
        self.step()
        while not self.done:
            if self._stop:
                raise KeyboardInterrupt(f"{self.node_id.name}: stopped")
            timeout = self.clock.timeout()
            if self.wakes_on_frames:
                got = self.receiver.wait(timeout)
            else:
                self.clock.sleep(timeout)
                got = None
            if self.step(got):
                progress_at, limit = self.clock.now(), BARRIER_TIMEOUT_S
            elif self.clock.now() - progress_at > limit:
                raise BusTimeoutError(f"{self.node_id.name}: waited {limit:.0f} s for"
                                      f" {self.waiting_for()} (tick {self.tick})")
        self.finish()
        return self.report()

    def stop(self) -> None:
        """Ask :meth:`run` (in another thread) to end: it raises KeyboardInterrupt."""
        self._stop = True

    def close(self) -> None:
        """Release what the node holds besides the buses (the caller shuts those down)."""

    def common_report(self) -> dict[str, Any]:
        """The :class:`NodeReport` fields every node fills in."""
        rejected = {r.value: n for r, n in self.tally.rejected.items()} | self.dropped
        if self.receiver.undecodable:  # not even a CAN frame (udp_multicast)
            rejected["MALFORMED"] = rejected.get("MALFORMED", 0) + self.receiver.undecodable
        return {"node": self.node_id.name.lower(), "ticks": self.tick,
                "rejected": rejected,
                "e2e": {n: c.snapshot() for n, c in self.tally.all_counters().items()},
                "timing": self.clock.summary(), "bus_errors": self.bus_errors,
                "interrupted": self.interrupted, "security": self.alarm.summary()}
