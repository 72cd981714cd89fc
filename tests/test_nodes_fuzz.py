"""Every node survives any frame, and counts every frame it does not accept.

Each of the four nodes, alone on python-can's virtual bus, is fed thousands of frames
through its receive path (:meth:`Node.step` with the frame, as :meth:`Node.run` hands it
one): random IDs (those the node reads, others, extended ones), lengths, payloads and frame
types, classic and CAN FD; genuine frames with bits flipped; and genuine frames with a
valid E2E header carrying absurd values (stamps and ticks far in the future or past,
beyond the run, every signal at its DBC limits).  Seeded (numpy Generator) and, for raw
frames, hypothesis; CAN FD also with SecOC keys (every frame signed and verified).  For each frame: no exception, and either the node accepted it
(:meth:`Node.on_record` ran) or exactly one rejection was counted; a frame of an ID the
node does not read is dropped uncounted (as the kernel's filter would).  Accepted packet
frames are accounted for too: the plant's buffer 2 (or its count of invalid commands),
the injector's network (or its count of stamps no sender can have made).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from cantools.database.can import Signal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from netsusp_core.errors import EncodeError, ScenarioError
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    DecodeResult,
    FaultChannel,
    FaultStats,
    Record,
    SyncRecord,
    p11_crc,
)
from netsusp_core.protocol.spec import MessageSpec
from netsusp_core.scenario import Mode, Scenario, load_scenario
from netsusp_nodes.base import Node
from netsusp_nodes.clocks import Clock, LockstepClock, RealtimeClock, Schedule
from netsusp_nodes.controller import ControllerNode
from netsusp_nodes.injector import STAMP_OUT_OF_RUN, InjectorNode
from netsusp_nodes.keyfile import KeyRing, Security
from netsusp_nodes.plant import PlantNode
from netsusp_nodes.sensor import SensorNode

DATA = Path(__file__).parent / "data" / "scenarios" / "valid"
SCENARIOS = {"classic-lockstep": load_scenario(DATA / "fuzz_lockstep.toml"),
             "fd-realtime": load_scenario(DATA / "fuzz_fd_realtime.toml")}
#: The configurations: a scenario and whether the nodes hold SecOC keys (CAN FD only).
CONFIGS = {"classic-lockstep": ("classic-lockstep", False),
           "fd-realtime": ("fd-realtime", False),
           "fd-realtime-secoc": ("fd-realtime", True)}
#: One made-up 128-bit key per node (never a real one) and the trip counter.
KEYS = {"plant": bytes(range(16)), "sensor": bytes(range(16, 32)),
        "controller": bytes(range(32, 48)), "injector": bytes(range(48, 64))}
TRIP = 3
NODES: tuple[type[Node], ...] = (PlantNode, SensorNode, ControllerNode, InjectorNode)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
FRAMES_PER_PHASE = 1500


class FakeTime:
    """The nodes' clock: moved by the harness, a little per frame."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _no_age() -> float:
    return 0.0  # every frame counts as just arrived (the virtual bus stamps wall time)


class Harness:
    """One node on a virtual bus, a spy on what it accepts, and its rejection counts."""

    def __init__(self, cls: type[Node], scenario: Scenario, secoc: bool = False) -> None:
        self.scenario, self.time, self.secoc = scenario, FakeTime(), secoc
        self.channel = f"fuzz-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        clock: Clock = (RealtimeClock(Schedule.of(scenario), self.time, wall_fn=_no_age)
                        if scenario.mode is Mode.REALTIME else
                        LockstepClock(Schedule.of(scenario), self.time, wall_fn=_no_age))
        self.node = cls(self.bus, scenario, clock, security=_security(cls.node_id.name)
                        if secoc else None)
        self.accepted: list[DecodeResult] = []
        on_record = self.node.on_record

        def spy(record: Record, result: DecodeResult, msg: can.Message) -> None:
            self.accepted.append(result)
            on_record(record, result, msg)

        self.node.on_record = spy  # type: ignore[method-assign]
        # genuine frames: each message from its sender's codec (its E2E counters, its key)
        self.senders = {node: Codec(scenario.dbc_path, _security(node) if secoc else None)
                        for node in KEYS}
        self.sender = self.senders["plant"]
        self.wanted = self.node.receiver.wanted
        self.fed = 0

    def sender_of(self, m: MessageSpec) -> Codec:
        return self.senders[m.senders[0].lower()]

    def rejected(self) -> int:
        """Frames the codec rejected, and those the node dropped unused after decoding
        (a SYNC of another period that is not authenticated)."""
        return sum(self.node.tally.rejected.values()) + self.node.dropped.get("PERIOD_MISMATCH", 0)

    def absorbed(self) -> int:
        """Accepted packet frames the node's stage took or counted (see the docstring)."""
        node = self.node
        if isinstance(node, InjectorNode):
            return (sum(ch.hops.counts["seen"] for ch in node.channels)
                    + node.dropped.get("STAMP_OUT_OF_RUN", 0))
        if isinstance(node, PlantNode):
            c = node.stage.counts(0)
            return c.accepted + c.duplicate + c.late + c.too_early + node.stage.not_valid
        return 0

    def feed(self, msg: can.Message) -> None:
        """One frame through the receive path; the accounting checked for it."""
        before = len(self.accepted), self.rejected(), self.absorbed()
        self.time.t += self.scenario.sample_period_s / 7
        try:
            self.node.step((self.bus, msg))
        except Exception as exc:  # the frame, for the report
            raise AssertionError(f"{type(self.node).__name__} raised on {msg!r}") from exc
        accepted = len(self.accepted) - before[0]
        rejected = self.rejected() - before[1]
        if msg.arbitration_id in self.wanted:
            assert (accepted, rejected) in ((1, 0), (0, 1)), (msg, accepted, rejected)
        else:
            assert (accepted, rejected) == (0, 0), msg
        if accepted and self._packet(self.accepted[-1]):
            assert self.absorbed() - before[2] == 1, (msg, self.accepted[-1])
        self.fed += 1

    def _packet(self, result: DecodeResult) -> bool:
        if isinstance(self.node, InjectorNode):
            return result.message in self.node.route
        if isinstance(self.node, PlantNode):
            return result.message == "ACTUATOR_CMD_RX"
        return False

    def close(self) -> None:
        self.node.close()
        self.bus.shutdown()


# ------------------------------------------------------------------------- frames
def random_frame(rng: np.random.Generator, h: Harness) -> can.Message:
    """Any frame at all: mostly IDs the node reads, random length, payload and flags."""
    spec = h.sender.spec
    u = rng.random()
    if u < 0.7:
        arbitration_id, extended = int(rng.choice(sorted(h.wanted))), bool(rng.random() < 0.05)
    elif u < 0.9:
        arbitration_id, extended = int(rng.integers(0, 0x800)), False
    else:
        arbitration_id, extended = int(rng.integers(0, 1 << 29)), True
    is_fd = bool(rng.random() < 0.5)
    n = int(rng.choice(FD_LENGTHS if is_fd else FD_LENGTHS[:9]))
    data = bytearray(rng.bytes(n))
    message = spec.by_id.get(arbitration_id)
    if message is not None and message.e2e is not None and n == message.length and (
            rng.random() < 0.6):  # a matching CRC: the counter, range and record paths
        data[message.e2e.crc_byte] = p11_crc(message.e2e.seed, data, message.e2e.crc_byte)
    flags = rng.random()
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=bytes(data),
                       dlc=n if rng.random() < 0.9 else int(rng.integers(0, 16)),
                       is_fd=is_fd, bitrate_switch=is_fd and bool(rng.random() < 0.5),
                       is_remote_frame=flags < 0.02, is_error_frame=0.02 <= flags < 0.04,
                       check=False)


def _value(rng: np.random.Generator, s: Signal, wraps: bool, n_ticks: int) -> Any:
    """A signal value within its DBC range, mostly at an extreme; stamps and ticks absurd."""
    if wraps:  # STAMP, TICK: far past, far future, beyond the run
        return int(rng.choice([0, 1, n_ticks - 1, n_ticks, n_ticks + 1, 2 * n_ticks + 7,
                               2**15, 2**16 - 1, 2**16, 2**31 - 1, int(rng.integers(0, 2**40))]))
    if s.choices:
        return int(rng.choice(sorted(s.choices)))
    x = float(rng.choice([s.minimum, s.maximum, min(max(0.0, s.minimum), s.maximum),
                          rng.uniform(s.minimum, s.maximum)]))
    return round(x) if (s.scale, s.offset) == (1, 0) else x


def genuine_frame(rng: np.random.Generator, h: Harness, messages: list[MessageSpec]
                  ) -> can.Message | None:
    """A frame as a sender would make it (valid E2E header, values in range), or None
    when the value drawn cannot be encoded."""
    m = messages[int(rng.integers(len(messages)))]
    values = {s.name: _value(rng, s, s.name in m.wraps, h.scenario.n_ticks)
              for s in m.payload_signals}
    if m.logical == "SYNC":  # a genuine plant of this run says its own period (another one
        values["PERIOD_US"] = h.node.schedule.period_us  # stops a node: tested apart)
    try:
        return h.sender_of(m).encode_signals(m.name, values)
    except EncodeError:
        return None


def flipped(rng: np.random.Generator, msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    for _ in range(int(rng.integers(1, 4))):
        bit = int(rng.integers(8 * len(data)))
        data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       data=bytes(data), dlc=msg.dlc, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch)


def _frames(rng: np.random.Generator, h: Harness,
            make: Callable[[], can.Message | None]) -> Iterator[can.Message]:
    made = 0
    while made < FRAMES_PER_PHASE:
        msg = make()
        if msg is not None:
            made += 1
            yield msg


# ------------------------------------------------------------------------- tests
def _security(node: str) -> Security:
    return Security(KeyRing.for_node(TRIP, KEYS, node.lower()), node.lower())


@pytest.fixture(params=[(cls, name) for name in CONFIGS for cls in NODES],
                ids=[f"{cls.__name__}-{name}" for name in CONFIGS for cls in NODES])
def harness(request: pytest.FixtureRequest) -> Iterator[Harness]:
    cls, name = request.param
    scenario, secoc = CONFIGS[name]
    h = Harness(cls, SCENARIOS[scenario], secoc)
    try:
        yield h
    finally:
        h.close()


def test_random_flipped_and_absurd_frames(harness: Harness) -> None:
    h = harness
    rng = np.random.default_rng([2026, NODES.index(type(h.node)), h.scenario.seed])
    spec = h.sender.spec
    everything = list(spec.messages.values())
    read = [m for m in everything if m.frame_id in h.wanted]
    for msg in _frames(rng, h, lambda: random_frame(rng, h)):
        h.feed(msg)
    for msg in _frames(rng, h, lambda: genuine_frame(rng, h, everything)):
        h.feed(flipped(rng, msg))
    rejected_so_far, accepted_so_far = h.rejected(), len(h.accepted)
    # a clean E2E sequence per message: the absurd values reach the nodes' stages
    for msg in _frames(rng, h, lambda: genuine_frame(rng, h, read)):
        h.feed(msg)
    assert h.fed == 3 * FRAMES_PER_PHASE
    assert rejected_so_far > FRAMES_PER_PHASE // 2  # random and flipped frames are refused
    assert len(h.accepted) - accepted_so_far > FRAMES_PER_PHASE // 4  # the absurd ones pass
    report = h.node.report()
    node_rejections = sum(report.rejected.values())
    # decoded, then dropped: stamps (the injector) or barrier ticks (the plant, the
    # controller) beyond the run or the last SYNC
    extra = h.node.dropped.get(STAMP_OUT_OF_RUN, 0)
    assert node_rejections == h.rejected() + extra
    if isinstance(h.node, InjectorNode):
        assert report.rejected[STAMP_OUT_OF_RUN] == extra > 0
    # the alarm counts every frame refused as forged or replayed, and implausible commands
    refused = sum(report.rejected.get(r, 0) for r in ("BAD_MAC", "REPLAYED", "STALE"))
    implausible = getattr(report, "implausible_commands", 0)
    assert report.security["events"] == refused + implausible
    if h.secoc and not isinstance(h.node, InjectorNode):  # hundreds of forged frames
        assert refused > report.security["threshold"]
        assert report.security["raised_at_tick"] is not None
    report.to_json()


def _raw_frame(raw: bytes, h: Harness) -> can.Message:
    """A frame from 80 drawn bytes: byte 0 the ID kind, 1..4 the ID, 5 the flags, 6 the
    length, 7 the DLC, 8.. the data (a matching CRC when byte 0's top bit says so)."""
    wanted = sorted(h.wanted)
    kind = raw[0] & 0x0F
    if kind < 11:
        arbitration_id, extended = wanted[raw[1] % len(wanted)], False
    elif kind < 14:
        arbitration_id, extended = int.from_bytes(raw[1:3], "little") & 0x7FF, False
    else:
        arbitration_id, extended = int.from_bytes(raw[1:5], "little") & 0x1FFFFFFF, True
    is_fd = bool(raw[5] & 0x10)
    n = FD_LENGTHS[raw[6] % len(FD_LENGTHS)] if is_fd else raw[6] % 9
    data = bytearray(raw[8:8 + n])
    message = h.sender.spec.by_id.get(arbitration_id)
    if raw[0] & 0x80 and message is not None and message.e2e is not None and (
            n == message.length):
        data[message.e2e.crc_byte] = p11_crc(message.e2e.seed, data, message.e2e.crc_byte)
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=bytes(data),
                       dlc=n if raw[7] < 240 else raw[7] & 0x0F, is_fd=is_fd,
                       is_remote_frame=raw[5] & 0x0F == 13, is_error_frame=raw[5] & 0x0F == 14,
                       check=False)


@pytest.mark.parametrize("cls", NODES, ids=[c.__name__ for c in NODES])
def test_hypothesis_frames(cls: type[Node]) -> None:
    h = Harness(cls, SCENARIOS["classic-lockstep"])  # one node: its state sees every example
    try:
        @settings(max_examples=1500, deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
        @given(raw=st.binary(min_size=80, max_size=80))
        def one_frame(raw: bytes) -> None:
            h.feed(_raw_frame(raw, h))

        one_frame()
        assert h.fed >= 1000 and h.rejected() > 0 and h.accepted
    finally:
        h.close()


def test_a_forged_stamp_opens_no_phase_of_the_injector() -> None:
    """A valid command frame stamped 25 before the plant's SYNC(1): in lockstep the
    injector would have sent FAULT_STATS barriers for ticks 0..25 (the plant would have
    run them without a command); it is counted instead, tick 0 goes on as usual, and so
    does tick 1 when its SYNC was lost."""
    h = Harness(InjectorNode, SCENARIOS["classic-lockstep"])
    peer = can.Bus(interface="virtual", channel=h.channel)
    rx = Codec(h.scenario.dbc_path)
    try:
        def barriers() -> list[FaultStats]:
            out = []
            while (msg := peer.recv(timeout=0.0)) is not None:
                record = rx.decode(msg, check=False).record
                if isinstance(record, FaultStats):
                    out.append(record)
            return out

        assert h.node.n_ticks == 30
        (forged,) = h.senders["controller"].encode(ActuatorCommand(25, 1.0))
        h.feed(forged)
        assert barriers() == [] and h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 1
        assert h.node.report().rejected == {STAMP_OUT_OF_RUN: 1}
        for sender, record in (("plant", SyncRecord(0, 100_000)),
                               ("controller", ActuatorCommand(0, 1.0))):
            (frame,) = h.senders[sender].encode(record)
            h.feed(frame)
        assert [b.channel for b in barriers()] == [FaultChannel.CONTROLLER_TO_ACTUATOR]
        assert h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 1
        (lost_sync,) = h.senders["controller"].encode(ActuatorCommand(1, 1.0))
        h.feed(lost_sync)  # SYNC(1) lost on the way: the channel's next packet still goes
        assert [b.channel for b in barriers()] == [FaultChannel.CONTROLLER_TO_ACTUATOR]
        assert h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 1 and h.node.channels[1].hops.done == 1
    finally:
        peer.shutdown()
        h.close()


def test_in_realtime_the_bound_moves_with_the_time_since_the_last_sync() -> None:
    """Realtime: the plant ticks every T whether or not its SYNCs reach the injector; a
    stamp is possible up to the last SYNC's tick plus the periods since it came (+ 1)."""
    h = Harness(InjectorNode, SCENARIOS["fd-realtime"])
    T = h.scenario.sample_period_s
    try:
        (sync,) = h.senders["plant"].encode(SyncRecord(5, round(T * 1e6)))
        h.feed(sync)  # arrives at t (the harness moves the clock by T/7 per frame)
        at = h.time.t

        def command(stamp: int) -> can.Message:
            (frame,) = h.senders["controller"].encode(ActuatorCommand(stamp, 1.0))
            return frame

        h.feed(command(7))  # t + T/7: the plant can be at tick 6, not 7
        assert h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 1
        h.time.t = at + 2 * T  # t + 2T + T/7: tick 7 (or 8) may be running
        h.feed(command(7))
        assert h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 1 and h.node.channels[1].hops.done == 7
        h.feed(command(40))  # far ahead of any time since
        assert h.node.dropped.get(STAMP_OUT_OF_RUN, 0) == 2
    finally:
        h.close()


@pytest.mark.parametrize("secoc", [True, False], ids=["authenticated", "e2e-only"])
def test_a_sync_of_another_period_stops_a_node_only_when_it_is_the_plants(secoc: bool) -> None:
    """SYNC carries PERIOD_US: the controller's scenario has T = 10 ms.  An authenticated
    SYNC saying 20 ms is the plant's own word -- the nodes run different scenarios: the
    node says so and stops.  Without SecOC anyone could have sent it: dropped, counted,
    never used (its tick is not taken)."""
    h = Harness(ControllerNode, SCENARIOS["fd-realtime"], secoc=secoc)
    try:
        assert h.node.schedule.period_us == 10_000
        (other,) = h.senders["plant"].encode(SyncRecord(0, 20_000))
        if secoc:
            with pytest.raises(ScenarioError, match=r"SYNC\(0\) says PERIOD_US 20000 us; this "
                               r"node's scenario .* has T = 10000 us: the nodes run different"):
                h.node.step((h.bus, other))
            return
        h.feed(other)
        assert h.node.dropped == {"PERIOD_MISMATCH": 1} and h.node.joined_at is None
        (own,) = h.senders["plant"].encode(SyncRecord(0, 10_000))
        h.feed(own)
        assert h.node.joined_at == 0 and h.node.report().rejected["PERIOD_MISMATCH"] == 1
    finally:
        h.close()
