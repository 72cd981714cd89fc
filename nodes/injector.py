"""Fault-injection node: the network between sensor, controller and actuator.

It reads the *_TX identities and forwards them as the *_RX identities: on one bus
(vcan0: candump shows every frame before and after the network), or as a gateway
between two buses (``--gateway-channel``: plant and sensor on the first, controller on
the second; SYNC and the nodes' status frames are bridged unchanged).  Every packet's fate comes from netsusp_core's channel model drawn
with the scenario's seed -- the same function and the same streams as the offline
simulator -- so a lockstep run reproduces the offline run exactly:

* dropped (Bernoulli / Gilbert-Elliott loss, or a scheduled outage): not forwarded;
* delayed tau samples: forwarded at tick s + tau + 1 (s + tau when m = 0) in lockstep,
  tau * T (+ jitter) later in realtime; tau >= m makes the frame late;
* corrupted: forwarded with one bit flipped (the receiver's E2E check rejects it);
* duplicated: forwarded twice.

All frames of a sample (SENSOR_STATE A and B, ROAD) share the packet's fate.
FAULT_STATS reports per channel what was done; in lockstep one FAULT_STATS per channel
per tick ends that channel's barrier phase.

    python -m nodes.injector --channel vcan0 --scenario scenarios/table2_a.toml
    python -m nodes.injector --channel vcan0 --gateway-channel vcan1 --scenario ...
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from netsusp_core.channels import ChannelRealisation, sample_channel, stream_rng
from netsusp_core.protocol import (
    Codec,
    DecodeResult,
    FaultChannel,
    FaultStats,
    NodeId,
    NodeState,
    NodeStatus,
)
from netsusp_core.scenario import Scenario
from nodes.common import MAX_DELTA_COUNTER, NodeIO, node_main, open_bus, write_json

SC_MESSAGES = ("SENSOR_STATE_A_TX", "SENSOR_STATE_B_TX", "ROAD_TX")
CA_MESSAGES = ("ACTUATOR_CMD_TX",)
#: Gateway mode: frames bridged unchanged, sensor/plant side -> controller side ...
TO_CONTROLLER_SIDE = ("SYNC", "NODE_STATUS_PLANT", "NODE_STATUS_SENSOR")
#: ... and controller side -> sensor/plant side.
TO_PLANT_SIDE = ("NODE_STATUS_CONTROLLER",)
FAULT_STATS_PERIOD_S = 1.0


def filters(codec: Codec) -> list[dict[str, int | bool]]:
    return codec.can_filters(*SC_MESSAGES, *CA_MESSAGES, *TO_CONTROLLER_SIDE, *TO_PLANT_SIDE)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--gateway-channel",
        default=None,
        help="second bus (controller side): run as a gateway between the two",
    )


@dataclass
class Channel:
    """One direction of the network: its drawn packet fates, queue and counters."""

    which: FaultChannel
    fate: ChannelRealisation
    m: int
    jitter_s: float
    queue: list[tuple[float, int, can.Message]] = field(default_factory=list)
    counts: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(
            ("seen", "forwarded", "dropped", "delayed", "late", "corrupted", "duplicated"), 0
        )
    )

    def stats(self) -> FaultStats:
        c = self.counts
        return FaultStats(self.which, c["dropped"], c["delayed"], c["corrupted"], c["duplicated"])


class InjectorNode:
    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        stop: threading.Event,
        run_dir: Path | None = None,
        args: argparse.Namespace | None = None,
        controller_bus: can.BusABC | None = None,
    ) -> None:
        if controller_bus is None and args is not None and args.gateway_channel:
            controller_bus = open_bus(
                argparse.Namespace(**{**vars(args), "channel": args.gateway_channel}),
                filters(Codec()),
            )
        #: Gateway mode: the controller's bus (None: one bus for everybody).
        self.controller_bus = controller_bus
        self.extra_buses = (controller_bus,) if controller_bus is not None else ()
        self.io = NodeIO(
            bus,
            NodeId.INJECTOR,
            Codec(max_delta_counter=MAX_DELTA_COUNTER),
            stop,
            other_buses=self.extra_buses,
        )
        self.T, self.N = scenario.sample_period_s, scenario.n_ticks
        self.lockstep = scenario.mode == "lockstep"
        self.run_dir = run_dir
        seed = scenario.seed
        self.sc = Channel(
            FaultChannel.SENSOR_TO_CONTROLLER,
            sample_channel(
                scenario.sensor_to_controller.model,
                stream_rng(seed, "sensor_to_controller"),
                self.N,
                self.T,
            ),
            scenario.m_sc,
            scenario.sensor_to_controller.realtime_jitter_ms / 1e3,
        )
        self.ca = Channel(
            FaultChannel.CONTROLLER_TO_ACTUATOR,
            sample_channel(
                scenario.controller_to_actuator.model,
                stream_rng(seed, "controller_to_actuator"),
                self.N,
                self.T,
            ),
            scenario.m_ca,
            scenario.controller_to_actuator.realtime_jitter_ms / 1e3,
        )
        # Realtime jitter only (lockstep is exact): its own seeded stream.
        self.jitter_rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(99,)))
        )
        self.seq = itertools.count()
        self.phase_done = {NodeId.SENSOR: -1, NodeId.CONTROLLER: -1}
        self.plant_done = False

    # decode -> fate (netsusp_core channel model) -> schedule --------------------
    def handle(self, msg: can.Message, res: DecodeResult) -> None:
        if self.controller_bus is not None:  # gateway: bridge the frames both sides need
            if res.message in TO_CONTROLLER_SIDE:
                self.io.send([msg], self.controller_bus)
            elif res.message in TO_PLANT_SIDE:
                self.io.send([msg])
        if isinstance(res.record, NodeStatus):
            node, tick = res.record.node, res.record.tick
            if node is NodeId.PLANT:
                self.plant_done = tick >= self.N
            elif (
                self.lockstep and res.record.state is NodeState.RUNNING and node in self.phase_done
            ):
                # RUNNING + tick k = "done with tick k" (startup announcements say STARTING)
                if tick == self.phase_done[node] + 1:
                    self.phase_done[node] = tick
                    ch = self.sc if node is NodeId.SENSOR else self.ca
                    self.flush(ch, due=tick)
                    self.broadcast(ch.stats())  # the barrier frame of this phase
                    if node is NodeId.CONTROLLER:
                        self.io.tick = tick
                        self.io.status(NodeState.RUNNING, tick)
            return
        # Only the TX identities enter the network (never trust the bus filter alone).
        if res.message in SC_MESSAGES:
            ch = self.sc
        elif res.message in CA_MESSAGES:
            ch = self.ca
        else:
            return
        self.schedule(ch, msg, int(res.record.stamp))  # type: ignore[union-attr]

    def schedule(self, ch: Channel, msg: can.Message, s: int) -> None:
        ch.counts["seen"] += 1
        if not 0 <= s < self.N:
            return
        f = ch.fate
        if not f.delivered[0, s] or f.in_outage[0, s]:
            ch.counts["dropped"] += 1
            return
        tau = int(f.delay[0, s])
        ch.counts["delayed"] += tau > 0
        ch.counts["late"] += bool(f.late[0, s])
        out = self.io.codec.forward(msg)
        if out is None:
            return
        if f.corrupted[0, s]:
            data = bytearray(out.data)
            data[2 + s % 6] ^= 1 << (s % 8)  # one payload bit: the E2E CRC catches it
            out.data = data
            ch.counts["corrupted"] += 1
        if self.lockstep:
            due = float(s + tau + (1 if ch.m >= 1 else 0))
        else:
            due = time.monotonic() + tau * self.T + float(self.jitter_rng.uniform(0, ch.jitter_s))
        copies = 2 if f.duplicated[0, s] else 1
        ch.counts["duplicated"] += copies - 1
        for _ in range(copies):
            heapq.heappush(ch.queue, (due, next(self.seq), out))

    def flush(self, ch: Channel, due: float) -> None:
        """Forward every queued frame due by ``due`` (tick or monotonic time), in order."""
        # Sensor-channel frames go to the controller's side, actuator-channel frames to
        # the plant's (the same bus when there is only one).
        out = self.controller_bus if ch is self.sc else None
        while ch.queue and ch.queue[0][0] <= due:
            _, _, frame = heapq.heappop(ch.queue)
            ch.counts["forwarded"] += 1
            self.io.send([frame], out)

    def broadcast(self, stats: FaultStats) -> None:
        frames = self.io.codec.encode(stats)
        self.io.send(frames)
        if self.controller_bus is not None:
            self.io.send(frames, self.controller_bus)

    def run(self) -> None:
        io = self.io
        io.status(NodeState.STARTING, 0)
        last_stats = time.monotonic()
        while not self.plant_done and not (
            self.lockstep and self.phase_done[NodeId.CONTROLLER] >= self.N - 1
        ):
            if io.stop.is_set():
                raise KeyboardInterrupt
            timeout = 0.1
            if not self.lockstep:
                now = time.monotonic()
                for ch in (self.sc, self.ca):
                    self.flush(ch, now)
                    if ch.queue:
                        timeout = min(timeout, max(0.0, ch.queue[0][0] - now))
                if now - last_stats >= FAULT_STATS_PERIOD_S:
                    self.broadcast(self.sc.stats())
                    self.broadcast(self.ca.stats())
                    last_stats = now
            got = io.receive(timeout)
            if got:
                self.handle(*got)
            io.status(force=False)
        for ch in (self.sc, self.ca):  # frames delayed past the end: deliver them (late)
            self.flush(ch, float("inf"))
        self.broadcast(self.sc.stats())
        self.broadcast(self.ca.stats())
        write_json(
            self.run_dir,
            "injector.json",
            {
                "sensor_to_controller": self.sc.counts
                | {"unusable_packets": int((~self.sc.fate.usable).sum())},
                "controller_to_actuator": self.ca.counts
                | {"unusable_packets": int((~self.ca.fate.usable).sum())},
            },
        )


def main(argv: list[str] | None = None) -> int:
    return node_main(
        "injector", __doc__.splitlines()[0], InjectorNode, filters, argv, add_arguments
    )


if __name__ == "__main__":
    raise SystemExit(main())
