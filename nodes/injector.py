"""Fault-injection node: the network between sensor, controller and actuator.

It forwards *_TX as *_RX, on one bus or as a gateway between two (plant and sensor; controller),
each packet's fate (dropped, delayed, a bit flipped, duplicated) the offline engine's, through
netsusp_core's :class:`~netsusp_core.channels.Hop`.  FAULT_STATS says what was done; in
lockstep one per channel and tick ends that phase (docs/nodes.md).  A frame whose stamp no
sender can have made (outside the run, or beyond the plant's tick as :meth:`Hop.newest
<netsusp_core.channels.Hop.newest>` bounds it; a frame the injector authenticated, by the
run only) is never offered: it would move a phase ahead of the plant.  It is counted as
``STAMP_OUT_OF_RUN`` among the report's rejections.  The full car: a hop per corner.

    netsusp-injector --scenario scenarios/table2_a.toml -c vcan0 [--gateway-channel vcan1]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can

from netsusp_core.canbus.frames import flip_payload_bit
from netsusp_core.channels import Hop, Hops, stream_rng
from netsusp_core.prediction import corner_fates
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
)

from .base import STAMP_OUT_OF_RUN, Node
from .cli import node_main
from .reports import InjectorReport

#: The network's two channels: which, the record whose TX frames it carries, scenario key.
CHANNELS = ((FaultChannel.SENSOR_TO_CONTROLLER, SensorSample, "sensor_to_controller"),
            (FaultChannel.CONTROLLER_TO_ACTUATOR, ActuatorCommand, "controller_to_actuator"))
#: Gateway mode: bridged unchanged to the controller's side, and to the plant's side.
BRIDGED = (("SYNC", "NODE_STATUS_PLANT", "NODE_STATUS_SENSOR"), ("NODE_STATUS_CONTROLLER",))


@dataclass(eq=False)
class Channel:
    """One direction of the network on the bus: its hops (a corner's each), the bus it
    delivers to."""

    which: FaultChannel
    hops: Hops[can.Message]
    out: can.BusABC
    last_stats: float = -float("inf")


class InjectorNode(Node):
    node_id = NodeId.INJECTOR
    listens = (*BRIDGED[0], *BRIDGED[1])
    extra_buses = ("gateway",)  # --gateway-channel vcan1 ...: the controller's bus
    bridged = BRIDGED

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        sc, jitter = self.scenario, stream_rng(self.scenario.seed, "realtime_jitter")
        fates = corner_fates(sc)  # the offline engine's, one seed: per corner (sc, ca)
        outs = (self.more_buses[0] if self.more_buses else self.bus, self.bus)  # gateway: 2
        # TX message -> its channel, its corner's hop, the message of the packet's last frame
        self.route: dict[str, tuple[Channel, Hop[can.Message], str]] = {}
        for i, ((which, kind, key), out) in enumerate(zip(CHANNELS, outs, strict=True)):
            hops = [Hop[can.Message](f[i], getattr(sc, key).realtime_jitter_ms / 1e3, jitter)
                    for f in fates]
            ch = Channel(which, Hops(hops), out)
            for hop, names in zip(hops, self.per_corner(kind), strict=True):
                self.route |= dict.fromkeys(names, (ch, hop, names[-1]))
        self.channels = tuple(dict.fromkeys(ch for ch, _, _ in self.route.values()))
        self.state = NodeState.RUNNING
        self.last_packet_at = -float("inf")  # when the last packet frame came [s]

    def reads(self) -> tuple[str, ...]:
        return (*(m for _, kind, _ in CHANNELS for m in self.corner_messages(kind)), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        routed = self.route.get(result.message or "")
        if routed is None or not isinstance(record, SamplePart | ActuatorCommand):
            return
        _, hop, last = routed
        stamp, frame = record.stamp, self.codecs[self.rx_corner].forward(msg)
        sync, at = self.last_sync  # read unverified: it bounds only unverified frames
        if frame is None or not hop.admits(stamp, bool(result.authenticated), sync,
                                           self.clock.periods_since(at), self.n_ticks - 1):
            self.drop(STAMP_OUT_OF_RUN)
            return
        m, jitter = hop.fate.delay_bound_samples, hop.jitter(stamp)
        arrived = self.clock.arrival(msg.timestamp)  # the kernel's time stamp, not "now"
        hop.offer(stamp, frame, lambda s, tau: self.clock.release_at(s, tau, m, jitter, arrived),
                  flip_payload_bit)
        self.last_packet_at = self.clock.now()
        if result.message == last:
            hop.done = max(hop.done, stamp)
            self.tick = max(self.tick, self.channels[-1].hops.done)

    def poll(self) -> bool:
        ran = False
        for ch in self.channels:
            hops = ch.hops
            if not self.clock.ready(barrier=hops.done > hops.flushed, at=hops.next_due()):
                continue
            frames = hops.flush(self.clock.horizon)  # lockstep: one phase at a time
            self.send(frames, ch.out)
            ran |= bool(frames)
            if self.clock.status_due(ch.last_stats, self.cycle_s("FAULT_STATS"), barrier=True):
                self._broadcast(ch)  # lockstep: the barrier frame of this phase
                ran = True
        return ran

    def _broadcast(self, ch: Channel) -> None:
        ch.last_stats, c = self.clock.now(), ch.hops.counts
        done = ch.hops.flushed if not self.clock.realtime else ch.hops.done  # lockstep: barrier
        self.broadcast(FaultStats(ch.which, c["dropped"], c["delayed"], c["corrupted"],
                                  c["duplicated"], max(done, 0)))

    @property
    def done(self) -> bool:
        """Both channels are through their last tick (or the plant said so, without
        security: the injector holds no plant key, and no unverified frame moves its
        state); realtime, when the last frames were lost: one channel through and 1 s
        without a packet frame."""
        through = [ch.hops.through(self.n_ticks - 1, self.clock.realtime) for ch in self.channels]
        return (self.plant_finished or all(through) or (
            self.clock.realtime and any(through) and self.clock.now() - self.last_packet_at > 1.0))

    def finish(self) -> None:
        for ch in self.channels:  # frames delayed past the end: deliver them (late)
            self.send(ch.hops.due(float("inf")), ch.out)
            self._broadcast(ch)

    def report(self) -> InjectorReport:
        return InjectorReport(**self.common_report(), channels={
            ch.which.name.lower(): ch.hops.tally() for ch in self.channels})


def main(argv: list[str] | None = None) -> int:
    return node_main(InjectorNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
