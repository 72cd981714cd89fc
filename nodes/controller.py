"""Controller node: buffer 1 over SENSOR_STATE, the control law, ACTUATOR_CMD_TX(k).

A sample stamped s is given to buffer 1 when its SENSOR_STATE parts A and B and its
ROAD frame have all passed the E2E check (they share one packet's fate).  At tick k
buffer 1 releases the sample stamped k - m_sc (or holds), netsusp_core's
:class:`~netsusp_core.controller.Controller` computes u(k), and it is sent stamped k.

The law needs the road state w(k):

* ``road_information = "paper"``: regenerated from the scenario's road seed (the
  paper assumes it known);
* ``"observer"``: estimated from the road velocities that arrive with the samples
  (:class:`netsusp_core.observer.RoadObserver`).

lockstep: tick k is computed after the injector's FAULT_STATS(sensor->controller) of
tick k.  realtime: half a sample after SYNC(k) arrives.

    python -m nodes.controller --channel vcan0 --scenario scenarios/table2_a.toml
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import can
import numpy as np

from netsusp_core.buffers import PlayoutBuffer, ReceiveStatus
from netsusp_core.channels import stream_rng
from netsusp_core.controller import Controller
from netsusp_core.observer import RoadObserver
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    DecodeResult,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    RoadSample,
    SampleAssembler,
    SensorState,
    SyncRecord,
)
from netsusp_core.road import draw_phases
from netsusp_core.scenario import Scenario
from netsusp_core.simulator import ExosystemState
from nodes.common import (
    BARRIER_TIMEOUT_S,
    MAX_DELTA_COUNTER,
    NodeIO,
    TimingStats,
    node_main,
    write_json,
)


def filters(codec: Codec) -> list[dict[str, int | bool]]:
    return codec.can_filters(
        "SYNC",
        "SENSOR_STATE_A_RX",
        "SENSOR_STATE_B_RX",
        "ROAD_RX",
        "FAULT_STATS",
        "NODE_STATUS_PLANT",
    )


class ControllerNode:
    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        stop: threading.Event,
        run_dir: Path | None = None,
        args: object = None,
    ) -> None:
        self.system = scenario.system()
        self.design = scenario.design(self.system)
        self.io = NodeIO(bus, NodeId.CONTROLLER, Codec(max_delta_counter=MAX_DELTA_COUNTER), stop)
        self.T, self.N = scenario.sample_period_s, scenario.n_ticks
        self.m_sc = self.system.m_sc
        self.lockstep = scenario.mode == "lockstep"
        self.run_dir = run_dir
        self.buffer1 = PlayoutBuffer(self.m_sc, 5)  # [x1..x4, v]
        self.controller = Controller(self.system, self.design.law, 1)
        self.observer = (
            RoadObserver(self.system.exo, self.m_sc)
            if scenario.road_information == "observer"
            else None
        )
        phases = draw_phases(stream_rng(scenario.seed, "road"), self.system.exo.p)
        self.road = ExosystemState(self.system.exo, phases)  # paper mode: w(k) known
        self.assembler = SampleAssembler(max_pending=self.m_sc + 4)
        self.roads: dict[int, float] = {}
        self.states: dict[int, SensorState] = {}
        self.sc_barriers = 0
        self.sync_at: dict[int, float] = {}
        self.plant_done = False
        self.receive_status: dict[str, int] = {s.value: 0 for s in ReceiveStatus}
        self.timing = TimingStats(deadline_s=self.T / 2)

    # decode -> buffer 1 ------------------------------------------------------
    def handle(self, msg: can.Message, res: DecodeResult) -> None:
        rec = res.record
        if not res.ok or rec is None:
            return
        if res.identity is Identity.TX:  # only what the network delivered (RX identities)
            return
        if isinstance(rec, SyncRecord):
            self.sync_at[rec.tick] = time.monotonic()
            self.timing.interval(self.sync_at[rec.tick])
        elif isinstance(rec, FaultStats):
            if rec.channel is FaultChannel.SENSOR_TO_CONTROLLER:
                self.sc_barriers += 1
        elif isinstance(rec, NodeStatus):
            self.plant_done = rec.tick >= self.N
        elif isinstance(rec, RoadSample):
            self.roads[rec.stamp] = rec.velocity
            self._offer(rec.stamp)
        else:
            sample = self.assembler.add_result(res)
            if isinstance(sample, SensorState):
                self.states[sample.stamp] = sample
                self._offer(sample.stamp)

    def _offer(self, stamp: int) -> None:
        if stamp in self.states and stamp in self.roads:
            x = self.states.pop(stamp).x
            status = self.buffer1.receive(stamp, [*x, self.roads.pop(stamp)])
            self.receive_status[status.value] += 1
        for old in [s for s in (*self.states, *self.roads) if s < self.io.tick - self.m_sc - 8]:
            self.states.pop(old, None)
            self.roads.pop(old, None)

    # buffer 1 -> law (16) -> encode --------------------------------------------
    def compute(self, k: int) -> None:
        xbar, stamp = self.buffer1.release(k)
        if k >= self.m_sc and stamp[0] != k - self.m_sc:  # E2E NO_NEW_DATA: the sample is due
            for name in ("SENSOR_STATE_A_RX", "SENSOR_STATE_B_RX", "ROAD_RX"):
                self.io.codec.no_new_data(name)
        if self.observer is not None:
            w = self.observer.step(stamp == k - self.m_sc, xbar[4])
        else:
            w = self.road.w[:, None]
        u = self.controller.step(k, xbar[:4], stamp, self.controller.road_terms(w))
        self.road.advance()
        self.io.send(self.io.codec.encode(ActuatorCommand(k, float(u[0]))))

    def run(self) -> None:
        io = self.io
        io.status(NodeState.STARTING, 0)
        for k in range(self.N):
            io.tick = k
            if self.lockstep:
                io.wait_for(
                    lambda k=k: self.sc_barriers >= k + 1,
                    self._handle_waiting,
                    BARRIER_TIMEOUT_S,
                    f"FAULT_STATS(sensor->controller) of tick {k}",
                )
                self.compute(k)
                io.status(NodeState.RUNNING, k)  # lockstep: "controller done with tick k"
            else:
                io.wait_for(
                    lambda k=k: k in self.sync_at or self.plant_done,
                    self._handle_waiting,
                    BARRIER_TIMEOUT_S,
                    f"SYNC({k})",
                )
                if self.plant_done:
                    break
                target = self.sync_at.pop(k) + self.T / 2
                while (left := target - time.monotonic()) > 0:
                    got = io.receive(left)
                    if got:
                        self.handle(*got)
                if self.timing.mark(target, time.monotonic()):
                    io.deadline_misses += 1
                io.drain(self.handle)
                self.compute(k)
                io.status(NodeState.RUNNING, k, force=False)
        write_json(
            self.run_dir,
            "controller.json",
            {
                "controller": self.design.law.name,
                "road_information": "observer" if self.observer is not None else "paper",
                "buffer1": self.receive_status
                | {"fresh_releases": int(self.buffer1.fresh_count[0])},
                "e2e_errors": io.e2e_errors,
                "deadline_misses": io.deadline_misses,
                "rejected": {k.value: v for k, v in io.codec.rejected.items()},
                "e2e_counters": {
                    n: dataclasses.asdict(io.codec.counters(n))
                    for n in ("SENSOR_STATE_A_RX", "SENSOR_STATE_B_RX", "ROAD_RX", "SYNC")
                },
                "timing": self.timing.summary() if not self.lockstep else {},
                "sync_intervals": {
                    "std_ms": float(np.std(self.timing.intervals) * 1e3)
                    if self.timing.intervals
                    else 0.0
                },
            },
        )

    def _handle_waiting(self, msg: can.Message, res: DecodeResult) -> None:
        self.handle(msg, res)
        if self.io.tick == 0:
            self.io.status(force=False)  # keep announcing until the plant starts


def main(argv: list[str] | None = None) -> int:
    return node_main("controller", __doc__.splitlines()[0], ControllerNode, filters, argv)


if __name__ == "__main__":
    raise SystemExit(main())
