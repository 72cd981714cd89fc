"""Controller node: buffer 1 over SENSOR_STATE/ROAD (RX), law (16), ACTUATOR_CMD_TX(k).

A sample stamped s enters buffer 1 when its SENSOR_STATE_A, _B and ROAD frames (CAN
FD: its SENSOR_SAMPLE frame) have all passed the E2E check (they share one packet's
fate).  At tick k netsusp_core's :class:`~netsusp_core.loop.ControllerStage` releases
the sample stamped k - m_sc (or holds) and computes u(k), sent stamped k.  The road state w(k) is regenerated from the
scenario's road seed (``road_information = "paper"``) or estimated from the ROAD
samples (``"observer"``).  Tick k is due (lockstep) when the injector's
FAULT_STATS(sensor->controller) of tick k arrives, (realtime) half a sample after SYNC(k).

    netsusp-controller --scenario scenarios/table2_a.toml -i socketcan -c vcan0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import can

from netsusp_core.loop import ControllerStage, LoopRoad, RoadInformation
from netsusp_core.protocol import (
    ActuatorCommand,
    DecodeResult,
    FailSafeReason,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    Record,
    SensorSample,
    SyncRecord,
)
from netsusp_core.simulator import road_phases

from .base import BufferReport, Node, NodeReport
from .cli import node_main


@dataclass(frozen=True, kw_only=True)
class ControllerReport(NodeReport):
    """The law that ran, its road information and what buffer 1 did."""

    controller: str  # a key of netsusp_core.design.DESIGNS
    road_information: RoadInformation
    buffer1: BufferReport
    #: Realtime: the tick of the first SYNC it heard (> 0: it rejoined a running loop).
    joined_at_tick: int | None = None
    #: Ticks it sent COMMAND_VALID 0 (buffer 1 held beyond its limit).
    silent_ticks: int = 0
    #: Realtime: ticks skipped because their SYNC never arrived (no command sent).
    skipped_ticks: int = 0


class ControllerNode(Node):
    node_id = NodeId.CONTROLLER
    listens = ("SYNC", "FAULT_STATS", "NODE_STATUS_PLANT")

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        sc = self.scenario
        system = sc.system()
        law = sc.design(system).law
        road = LoopRoad(system, road_phases(system.exo, [sc.seed]), 1, law, self.n_ticks)
        self.stage = ControllerStage(system, law, road, sc.road_information, sc.failsafe)
        self.samples = self.codec.messages(SensorSample, Identity.RX)  # what the network delivers
        self.assembler = self.codec.assembler(SensorSample, max_pending=system.m_sc + 4)
        self.barriers = 0  # FAULT_STATS(sensor->controller) frames seen
        self.sync_at: dict[int, float] = {}  # tick -> arrival time of SYNC(tick) [s]
        self.last_sync: float | None = None  # arrival of the SYNC of the last tick run [s]
        self.next_tick = 0
        self.joined_at: int | None = None  # realtime: the tick it started at
        self.informed = False  # a fresh sample since it joined (or it joined at tick 0)
        self.silent = 0  # commands sent with COMMAND_VALID 0
        self.skipped = 0  # realtime: ticks whose SYNC never arrived
    def reads(self) -> tuple[str, ...]:
        return (*self.codec.messages(SensorSample, Identity.RX), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        if result.identity is Identity.TX:  # only what the network delivered
            return
        if isinstance(record, SyncRecord):
            self.sync_at[record.tick] = self.clock.arrival(msg.timestamp)
            if self.joined_at is None and self.clock.realtime:
                # the first SYNC heard: 0 at a start, later when restarted mid-run (it
                # rejoins with empty buffers while the actuator is fail-safe)
                self.joined_at = self.next_tick = record.tick
        elif isinstance(record, FaultStats):
            self.barriers += record.channel is FaultChannel.SENSOR_TO_CONTROLLER
        elif (sample := self.assembler.add_result(result)) is not None:
            self.stage.buffer.receive(sample.stamp, sample.values)

    def poll(self) -> bool:
        if (self.clock.realtime and self.next_tick not in self.sync_at
                and (later := [t for t in self.sync_at if t > self.next_tick])):
            # SYNC(k) never came (lost, a flood) but a later one did: no command for the
            # ticks between (the actuator holds, or goes fail-safe); go on from that one
            self.skipped += min(later) - self.next_tick
            self.next_tick = min(later)
        k, T = self.next_tick, self.scenario.sample_period_s
        sync = self.sync_at.get(k)  # realtime: tick k is due half a sample after SYNC(k)
        due = math.inf if sync is None else sync + T / 2
        if sync is None and self.clock.realtime and self.last_sync is not None:
            now = self.clock.now()  # SYNC(k) is expected a sample after SYNC(k - 1)
            self.clock.wake_at(self.last_sync + T if self.last_sync + T > now else now + T / 8)
        if self.done or not self.clock.ready(barrier=self.barriers > k, at=due):
            return False
        self.last_sync = self.sync_at.pop(k, self.last_sync)
        step = self.stage.step(k)
        self.missed(k, self.stage.system.m_sc, step.fresh[0], *self.samples)
        # rejoined mid-run: no command until a sample has arrived (buffer 1 starts empty)
        self.informed |= bool(step.fresh[0]) or not self.joined_at
        # not valid: buffer 1 held beyond the sensor-hold limit, or nothing known yet
        valid = bool(step.valid[0]) and self.informed
        self.silent += not valid
        self.send([ActuatorCommand(k, float(step.u[0]), valid)])
        self.tick, self.next_tick = k, k + 1
        self.state = NodeState.RUNNING if valid else NodeState.DEGRADED
        self.reason = FailSafeReason.NONE if valid else FailSafeReason.SENSOR_HOLD
        return True

    @property
    def done(self) -> bool:
        return self.plant_finished or self.next_tick >= self.n_ticks

    @property
    def wakes_on_frames(self) -> bool:
        # realtime: its gates are times (SYNC + T/2); at start it waits for SYNC(0)
        return not (self.clock.realtime and self.last_sync is not None)

    def waiting_for(self) -> str:
        return f"the sensor->controller phase of tick {self.next_tick} (SYNC, FAULT_STATS)"

    def report(self) -> ControllerReport:
        return ControllerReport(
            **self.common_report(), controller=self.stage.controller.law.name,
            road_information=self.stage.road_information,
            buffer1=BufferReport.of(self.stage.buffer, self.next_tick - (self.joined_at or 0)),
            joined_at_tick=self.joined_at,
            silent_ticks=self.silent, skipped_ticks=self.skipped)


def main(argv: list[str] | None = None) -> int:
    return node_main(ControllerNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
