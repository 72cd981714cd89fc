"""Fault-injection node: the network between sensor, controller and actuator.

It forwards *_TX as *_RX, on one bus or as a gateway between two (plant and sensor; controller).
Each packet's fate (dropped, delayed, a bit flipped, duplicated) is netsusp_core's
:class:`~netsusp_core.channels.Forwarder` over the offline simulator's fates.  FAULT_STATS
says what was done; in lockstep one per channel and tick ends that phase (docs/nodes.md).

A frame that passed the codec but whose stamp no sender can have made -- outside the run,
or beyond the plant's tick as the injector can bound it -- is not offered to the network:
it would move a channel's phase ahead of the plant (in lockstep, FAULT_STATS barriers for
ticks not run yet).  The bound (:meth:`InjectorNode.newest`): the last SYNC seen (a sample
or a command of tick k follows SYNC(k) on the bus), or the channel's last packet + 1 (a
lost SYNC stalls nothing), or in realtime the last SYNC plus the periods since it came; a
frame the injector authenticated (SecOC's hop MAC) is bounded by the run only.  Such a
frame is counted as ``STAMP_OUT_OF_RUN`` among the report's rejections.

    netsusp-injector --scenario scenarios/table2_a.toml -c vcan0 [--gateway-channel vcan1]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import can

from netsusp_core.channels import Forwarder, sample_channel, stream_rng
from netsusp_core.protocol import (
    ActuatorCommand,
    DecodeResult,
    FaultChannel,
    FaultStats,
    NodeId,
    NodeState,
    Record,
    SamplePart,
    SensorSample,
    SyncRecord,
)

from .base import Node, NodeReport
from .cli import node_main

#: The network's two channels: which, the record whose TX frames it carries, scenario key.
CHANNELS = ((FaultChannel.SENSOR_TO_CONTROLLER, SensorSample, "sensor_to_controller"),
            (FaultChannel.CONTROLLER_TO_ACTUATOR, ActuatorCommand, "controller_to_actuator"))
#: Gateway mode: bridged unchanged to the controller's side, and to the plant's side.
TO_CONTROLLER_SIDE = ("SYNC", "NODE_STATUS_PLANT", "NODE_STATUS_SENSOR")
TO_PLANT_SIDE = ("NODE_STATUS_CONTROLLER",)
#: The report's rejection of a decoded packet frame whose stamp no sender can have made.
STAMP_OUT_OF_RUN = "STAMP_OUT_OF_RUN"


@dataclass
class Channel:
    """One direction of the network: whose TX messages, their Forwarder, where to."""

    which: FaultChannel
    messages: tuple[str, ...]
    forwarder: Forwarder[can.Message]
    jitter_s: float
    out: can.BusABC
    jitter: tuple[int, float] = (-1, 0.0)  # (stamp, extra delay [s]): one per packet
    done: int = -1  # the sender's last finished tick: the last packet's last frame seen
    flushed: int = -1
    last_stats: float = -float("inf")


@dataclass(frozen=True, kw_only=True)
class InjectorReport(NodeReport):
    """Per channel: frames seen, forwarded, dropped, delayed, late, corrupted, duplicated."""

    channels: dict[str, dict[str, int]]


def _flip_one_bit(frame: can.Message, stamp: int) -> can.Message:
    data = bytearray(frame.data)
    data[2 + stamp % 6] ^= 1 << (stamp % 8)  # a payload bit: the receiver's E2E CRC sees it
    return can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, data=data,
                       dlc=frame.dlc, is_fd=frame.is_fd, bitrate_switch=frame.bitrate_switch)


class InjectorNode(Node):
    node_id = NodeId.INJECTOR
    listens = (*TO_CONTROLLER_SIDE, *TO_PLANT_SIDE)
    extra_buses = ("gateway",)  # --gateway-channel vcan1 ...: the controller's bus

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.controller_bus = self.more_buses[0] if self.more_buses else None  # gateway mode
        sc = self.scenario
        self.channels = tuple(
            Channel(which, self.codec.messages(kind), Forwarder(sample_channel(
                getattr(sc, key).model, stream_rng(sc.seed, key), self.n_ticks,
                sc.sample_period_s)), getattr(sc, key).realtime_jitter_ms / 1e3, out)
            for (which, kind, key), out
            in zip(CHANNELS, (self.controller_bus or self.bus, self.bus), strict=True))
        self.jitter_rng = stream_rng(sc.seed, "realtime_jitter")
        self.stats_period_s = (self.codec.spec.message("FAULT_STATS").cycle_time_ms or 1000) / 1e3
        self.state = NodeState.RUNNING
        #: The highest tick of a SYNC seen, and when it came (this clock's time).
        self.last_sync = 0
        self.last_sync_at: float | None = None
        #: Packet frames decoded but not offered: stamp outside [0, :meth:`newest`].
        self.out_of_run = 0
        self.last_packet_at = -float("inf")  # when the last packet frame came [s]

    def reads(self) -> tuple[str, ...]:
        return (*(m for _, kind, _ in CHANNELS for m in self.codec.messages(kind)), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        if self.controller_bus is not None:  # gateway: bridge what both sides need, by
            # the side it came from (udp_multicast hands a sender its own frames back)
            if result.message in TO_CONTROLLER_SIDE and self.rx_bus is self.bus:
                self.send([msg], self.controller_bus)
            elif result.message in TO_PLANT_SIDE and self.rx_bus is self.controller_bus:
                self.send([msg], self.bus)
        if isinstance(record, SyncRecord) and record.tick >= self.last_sync:
            self.last_sync, self.last_sync_at = record.tick, self.clock.arrival(msg.timestamp)
        if not isinstance(record, SamplePart | ActuatorCommand):
            return
        for ch in self.channels:
            if result.message not in ch.messages:
                continue
            stamp = record.stamp
            frame = self.codec.forward(msg)  # None only for a frame the codec let through
            # an authenticated frame (the hop MAC) is the sender's: only the run bounds it;
            # else a stamp beyond what the plant can have reached is no sender's (the SYNC
            # is read unverified, so with keys it must not gate a verified frame)
            bound = self.n_ticks - 1 if result.authenticated else self.newest(ch)
            if not 0 <= stamp <= bound or frame is None:
                self.out_of_run += 1  # no sender made it: counted, never forwarded
                return
            self._offer(ch, stamp, msg, frame)
            self.last_packet_at = self.clock.now()
            if result.message == ch.messages[-1]:  # a packet's frames come in order
                ch.done = max(ch.done, stamp)
                self.tick = max(self.tick, self.channels[-1].done)

    def newest(self, ch: Channel) -> int:
        """The highest stamp a sender on ``ch`` can have made by now: the last SYNC seen,
        the channel's last packet + 1, and in realtime the last SYNC plus the periods
        since it came (+ 1); never beyond the run's last tick."""
        newest = max(self.last_sync, ch.done + 1)
        if self.clock.realtime and self.last_sync_at is not None:
            periods = (self.clock.now() - self.last_sync_at) / self.scenario.sample_period_s
            newest = max(newest, self.last_sync + math.floor(periods) + 1)
        return min(newest, self.n_ticks - 1)

    def _offer(self, ch: Channel, stamp: int, msg: can.Message, frame: can.Message) -> None:
        if ch.jitter[0] != stamp:  # a packet's frames come one after the other
            ch.jitter = (stamp, float(self.jitter_rng.uniform(0.0, ch.jitter_s)))
        jitter, m = ch.jitter[1], ch.forwarder.fate.delay_bound_samples
        arrived = self.clock.arrival(msg.timestamp)  # the kernel's time stamp, not "now"
        ch.forwarder.offer(stamp, frame,
                           lambda s, tau: self.clock.release_at(s, tau, m, jitter, arrived),
                           _flip_one_bit)

    def poll(self) -> bool:
        ran = False
        for ch in self.channels:
            if not self.clock.ready(barrier=ch.done > ch.flushed, at=ch.forwarder.next_due()):
                continue
            ch.flushed = min(ch.flushed + 1, ch.done)  # lockstep: one phase at a time
            frames = ch.forwarder.due(self.clock.horizon(ch.flushed))
            self.send(frames, ch.out)
            ran |= bool(frames)
            if self.clock.status_due(ch.last_stats, self.stats_period_s, barrier=True):
                self._broadcast(ch)  # lockstep: the barrier frame of this phase
                ran = True
        return ran

    def _broadcast(self, ch: Channel) -> None:
        ch.last_stats, c = self.clock.now(), ch.forwarder.counts
        stats = FaultStats(ch.which, c["dropped"], c["delayed"], c["corrupted"], c["duplicated"])
        for bus in (self.bus, self.controller_bus) if self.controller_bus else (self.bus,):
            self.send([stats], bus)

    @property
    def done(self) -> bool:
        """The plant said so (verified, or without security); else both channels are
        through their last tick: lockstep, its phase flushed; realtime, nothing queued.
        With SecOC the injector cannot verify the plant's NODE_STATUS (it holds no plant
        key), so a forged "finished" must not end the network: the channels decide, or --
        realtime, when the last frames were lost -- the unverified word and 1 s without a
        packet frame."""
        if self.plant_finished:
            return True
        last = self.n_ticks - 1
        if self.clock.realtime:
            if all(ch.done >= last and ch.forwarder.next_due() is None for ch in self.channels):
                return True
            return self.plant_said_finished and self.clock.now() - self.last_packet_at > 1.0
        return all(ch.flushed >= last for ch in self.channels)

    def finish(self) -> None:
        for ch in self.channels:  # frames delayed past the end: deliver them (late)
            self.send(ch.forwarder.due(float("inf")), ch.out)
            self._broadcast(ch)

    def common_report(self) -> dict[str, Any]:
        """The base report, its rejections with the packet frames not offered."""
        common = super().common_report()
        if self.out_of_run:
            common["rejected"][STAMP_OUT_OF_RUN] = self.out_of_run
        return common

    def report(self) -> InjectorReport:
        return InjectorReport(**self.common_report(), channels={
            ch.which.name.lower(): {c: ch.forwarder.counts[c] for c in Forwarder.COUNTS}
            for ch in self.channels})


def main(argv: list[str] | None = None) -> int:
    return node_main(InjectorNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
