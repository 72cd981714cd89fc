"""Controller node: buffer 1 and law (16); SENSOR_STATE/ROAD (RX) in, ACTUATOR_CMD_TX(k) out.

A sample stamped s is offered to :class:`~netsusp_core.loop.ControllerStage` when all its
frames (SENSOR_STATE_A, _B, ROAD; CAN FD: SENSOR_SAMPLE) passed the codec (they share one
packet's fate).  At tick k the stage releases stamp k - m_sc (or holds) and computes u(k),
sent stamped k; w(k) comes from the road seed (``road_information = "paper"``) or the ROAD
samples (``"observer"``).  Tick k runs when the clock opens its gate: lockstep, on the
injector's FAULT_STATS(sensor->controller) of tick k; realtime, half a sample after SYNC(k).
The full car: the four corner controllers or the central one, each corner's samples and
commands in its own frames (docs/nodes.md, *The full car*).

    netsusp-controller --scenario scenarios/table2_a.toml -i socketcan -c vcan0
"""

from __future__ import annotations

import math
from typing import Any

import can

from netsusp_core.protocol import (
    ActuatorCommand,
    DecodeResult,
    FailSafeReason,
    FaultChannel,
    Identity,
    NodeId,
    NodeState,
    Record,
    SensorSample,
    SyncRecord,
)
from netsusp_core.vehicle_stages import node_controller

from .assembly import SampleAssembler
from .base import Node
from .cli import node_main
from .reports import ControllerReport


class ControllerNode(Node):
    barrier_channel = FaultChannel.SENSOR_TO_CONTROLLER
    node_id = NodeId.CONTROLLER
    listens = ("SYNC", "FAULT_STATS", "NODE_STATUS_PLANT")

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stage = node_controller(self.scenario)  # the quarter car's, or the full car's
        m_sc = self.m_sc = self.scenario.m_sc
        # per corner: what the network delivers, and its frames joined
        self.samples = self.per_corner(SensorSample, Identity.RX)
        self.assemblers = [SampleAssembler(SensorSample, layout=c.sample_frames(SensorSample),
                                           max_pending=m_sc + 4) for c in self.codecs]
        self.sync_at: dict[int, float] = {}  # tick -> arrival time of SYNC(tick) [s]
        self.ran_sync_at: float | None = None  # arrival of the SYNC of the last tick run [s]
        self.next_tick = 0
        self.joined_at: int | None = None  # realtime: the tick it started at
        self.informed = False  # a fresh sample since it joined (or it joined at tick 0)
        self.silent = 0  # commands sent with COMMAND_VALID 0
        self.skipped = 0  # realtime: ticks whose SYNC never arrived

    def reads(self) -> tuple[str, ...]:
        return (*self.corner_messages(SensorSample, Identity.RX), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        if result.identity is Identity.TX:  # only what the network delivered
            return
        if isinstance(record, SyncRecord):
            self.sync_at[record.tick] = self.clock.arrival(msg.timestamp)
            if self.joined_at is None and self.clock.realtime:
                # the first SYNC heard: 0 at a start, later when restarted mid-run (it
                # rejoins with empty buffers while the actuator is fail-safe)
                self.joined_at = self.next_tick = record.tick
        elif (sample := self.assemblers[c := self.rx_corner].add_result(result)) is not None:
            self.stage.buffers[c].offer(sample.stamp, sample.values)

    def poll(self) -> bool:
        if (self.clock.realtime and self.next_tick not in self.sync_at
                and (later := [t for t in self.sync_at if t > self.next_tick])):
            # SYNC(k) never came (lost, a flood) but a later one did: no command for the
            # ticks between (the actuator holds, or goes fail-safe); go on from that one
            self.skipped += min(later) - self.next_tick
            self.next_tick = min(later)
        k, sched = self.next_tick, self.schedule
        sync = self.sync_at.get(k)  # realtime: tick k is due half a sample after SYNC(k)
        due = math.inf if sync is None else sched.controller_at(sync)
        if sync is None and self.clock.realtime and self.ran_sync_at is not None:
            now, expected = self.clock.now(), sched.next_sync_at(self.ran_sync_at)
            self.clock.wake_at(expected if expected > now else now + sched.period_s / 8)
        if self.done or not self.clock.ready(barrier=self.barrier >= k, at=due):
            return False
        self.ran_sync_at = self.sync_at.pop(k, self.ran_sync_at)
        step = self.stage.step(k)  # arrays (C,): one per corner (the quarter car: C = 1)
        for c, names in enumerate(self.samples):
            self.missed(k, self.m_sc, step.fresh[c], *names)
        # rejoined mid-run: no command until a sample has arrived (buffer 1 starts empty)
        self.informed |= bool(step.fresh.all()) or not self.joined_at
        # not valid: buffer 1 held beyond the sensor-hold limit, or nothing known yet
        valid = [bool(v) and self.informed for v in step.valid]  # per corner
        for c, ok in enumerate(valid):
            self.silent += not ok
            self.send([ActuatorCommand(k, float(step.u[c]), ok)], corner=c)
        self.tick, self.next_tick = k, k + 1
        self.state = NodeState.RUNNING if all(valid) else NodeState.DEGRADED
        self.reason = FailSafeReason.NONE if all(valid) else FailSafeReason.SENSOR_HOLD
        return True

    @property
    def done(self) -> bool:
        return self.plant_finished or self.next_tick >= self.n_ticks

    @property
    def wakes_on_frames(self) -> bool:
        # realtime: its gates are times (SYNC + T/2); at start it waits for SYNC(0)
        return not (self.clock.realtime and self.ran_sync_at is not None)

    def waiting_for(self) -> str:
        return f"the sensor->controller phase of tick {self.next_tick} (SYNC, FAULT_STATS)"

    def report(self) -> ControllerReport:
        return ControllerReport(
            **self.common_report(), controller=self.stage.law_name,
            road_information=self.scenario.road_information,
            buffer1=self.stage.counts(self.next_tick - (self.joined_at or 0)),
            joined_at_tick=self.joined_at,
            silent_ticks=self.silent, skipped_ticks=self.skipped)


def main(argv: list[str] | None = None) -> int:
    return node_main(ControllerNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
