"""Actuator/plant node: the time master.  Buffer 2 lives here.

Each tick k it publishes SYNC(k) and PLANT_TRUTH(k) (the states and the road
velocity a HIL simulator's I/O would hand the sensor ECU), releases buffer 2
(ACTUATOR_CMD_RX stamped k - m_ca, or the held force), applies u_bar(k) over the
sample and integrates the quarter car and the road exactly to x(k+1)
(netsusp_core's exact discretisation; with ``road.coupling = "continuous"`` the road
is integrated between ticks, with ``"zoh"`` it is held as in the paper's eq. (1)).

lockstep: tick k+1 starts only after the injector's FAULT_STATS(controller->actuator)
of tick k, the last frame of the tick's barrier chain (docs/nodes.md).
realtime: SYNC every T seconds of wall clock; whatever has arrived is used.

    python -m nodes.plant --channel vcan0 --scenario scenarios/table2_a.toml
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import threading
import time
from pathlib import Path

import can
import numpy as np

from netsusp_core.buffers import PlayoutBuffer, ReceiveStatus
from netsusp_core.channels import stream_rng
from netsusp_core.errors import EncodeError, NetsuspError
from netsusp_core.metrics import run_metrics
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
    PlantTruth,
    SyncRecord,
)
from netsusp_core.road import draw_phases
from netsusp_core.scenario import Scenario
from netsusp_core.simulator import ExosystemState, PlantStepper
from nodes.common import (
    BARRIER_TIMEOUT_S,
    MAX_DELTA_COUNTER,
    NodeIO,
    TimingStats,
    node_main,
    write_json,
)

log = logging.getLogger("netsusp.nodes.plant")
PEERS = (NodeId.SENSOR, NodeId.CONTROLLER, NodeId.INJECTOR)


def filters(codec: Codec) -> list[dict[str, int | bool]]:
    return codec.can_filters(
        "ACTUATOR_CMD_RX",
        "FAULT_STATS",
        "NODE_STATUS_SENSOR",
        "NODE_STATUS_CONTROLLER",
        "NODE_STATUS_INJECTOR",
    )


class PlantNode:
    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        stop: threading.Event,
        run_dir: Path | None = None,
        args: object = None,
    ) -> None:
        self.scenario = scenario
        self.system = scenario.system()
        self.run_dir = run_dir
        self.io = NodeIO(bus, NodeId.PLANT, Codec(max_delta_counter=MAX_DELTA_COUNTER), stop)
        self.T, self.N = scenario.sample_period_s, scenario.n_ticks
        self.lockstep = scenario.mode == "lockstep"
        self.plant = PlantStepper(self.system, 1)
        phases = draw_phases(stream_rng(scenario.seed, "road"), self.system.exo.p)
        self.road = ExosystemState(self.system.exo, phases)
        self.buffer2 = PlayoutBuffer(self.system.m_ca, 1)
        self.y = np.zeros((self.N, 3))
        self.u_applied = np.zeros(self.N)
        self.x = np.zeros((self.N, 4))
        self.v = np.zeros(self.N)
        self.peers: dict[NodeId, NodeState] = {}
        self.ca_barriers = 0  # FAULT_STATS(controller->actuator) frames seen
        self.receive_status: dict[str, int] = {s.value: 0 for s in ReceiveStatus}
        self.truth_sent_at: dict[int, float] = {}
        self.latency_s: list[float] = []
        self.timing = TimingStats(deadline_s=self.T / 2)
        self.loop_started = self.loop_wall_s = 0.0

    # decode -> core ---------------------------------------------------------
    def handle(self, msg: can.Message, res: DecodeResult) -> None:
        rec = res.record
        if not res.ok or rec is None:
            return
        if isinstance(rec, ActuatorCommand) and res.identity is Identity.RX:
            status = self.buffer2.receive(rec.stamp, rec.force)
            self.receive_status[status.value] += 1
            sent = self.truth_sent_at.pop(rec.stamp, None)
            if sent is not None:
                self.latency_s.append(time.monotonic() - sent)
        elif isinstance(rec, FaultStats) and rec.channel is FaultChannel.CONTROLLER_TO_ACTUATOR:
            self.ca_barriers += 1
        elif isinstance(rec, NodeStatus):
            self.peers[rec.node] = rec.state

    def _publish(self, k: int) -> None:
        """SYNC(k) and PLANT_TRUTH(k): x(k) [m, m, m/s, m/s] and v(k) [m/s]."""
        x = self.plant.x[:, 0]
        try:
            frames = self.io.codec.encode(SyncRecord(k, round(self.T * 1e6)))
            frames += self.io.codec.encode(
                PlantTruth(k, (x[0], x[1], x[2], x[3]), self.road.velocity())
            )
        except EncodeError as exc:
            raise NetsuspError(
                f"tick {k}: plant state leaves the DBC range ({exc}); the loop has diverged"
            ) from exc
        self.truth_sent_at[k] = time.monotonic()
        self.io.send(frames)

    def _apply(self, k: int) -> None:
        """Buffer 2 -> u_bar(k); y_c(k); x(k+1) (netsusp_core)."""
        u_bar, stamp = self.buffer2.release(k)
        u_bar = u_bar[0]
        if k >= self.system.m_ca and stamp[0] != k - self.system.m_ca:
            self.io.codec.no_new_data("ACTUATOR_CMD_RX")  # E2E NO_NEW_DATA: the command is due
        self.x[k] = self.plant.x[:, 0]
        self.v[k] = self.road.velocity()
        self.y[k] = self.plant.output(u_bar)[:, 0]
        self.u_applied[k] = u_bar[0]
        dw_w = (self.system.Dw @ self.road.w)[:, None]
        self.plant.advance(u_bar, dw_w)
        self.road.advance()

    # the run -------------------------------------------------------------------
    def run(self) -> None:
        io = self.io
        io.status(NodeState.STARTING, 0)
        io.wait_for(
            lambda: all(p in self.peers for p in PEERS),
            self._handle_and_announce,
            BARRIER_TIMEOUT_S,
            "NODE_STATUS of sensor, controller and injector (are they running?)",
        )
        io.status(NodeState.RUNNING, 0)
        log.info("all nodes up: %d ticks of %g s, %s", self.N, self.T, self.scenario.mode)
        t0 = time.monotonic() + 0.05
        self.loop_started = time.monotonic()
        for k in range(self.N):
            io.tick = k
            if self.lockstep:
                self._publish(k)
                io.wait_for(
                    lambda k=k: self.ca_barriers >= k + 1,
                    self.handle,
                    BARRIER_TIMEOUT_S,
                    f"FAULT_STATS(controller->actuator) of tick {k}",
                )
                self._apply(k)
                io.status(tick=k)
            else:
                target = t0 + k * self.T
                while (left := target - time.monotonic()) > 0:
                    got = io.receive(left)
                    if got:
                        self.handle(*got)
                if self.timing.mark(target, time.monotonic()):
                    io.deadline_misses += 1
                io.drain(self.handle)
                self._publish(k)
                self._apply(k)
                io.status(tick=k, force=False)
        self.loop_wall_s = time.monotonic() - self.loop_started
        io.status(NodeState.RUNNING, self.N)  # tick N: "the plant has finished"
        self.write_outputs()

    def _handle_and_announce(self, msg: can.Message, res: DecodeResult) -> None:
        self.handle(msg, res)
        self.io.status(force=False)

    def write_outputs(self) -> None:
        m = run_metrics(self.y[None], self.u_applied[None], self.system.weights)[0]
        lat = np.array(self.latency_s) if self.latency_s else np.zeros(1)
        write_json(
            self.run_dir,
            "plant.json",
            {
                "metrics": m.as_dict(),
                "ticks": self.N,
                "tick_loop_wall_s": self.loop_wall_s,
                "buffer2": self.receive_status
                | {"fresh_releases": int(self.buffer2.fresh_count[0])},
                "timing": self.timing.summary(),
                "deadline_misses": self.io.deadline_misses,
                "e2e_errors": self.io.e2e_errors,
                "e2e_counters": dataclasses.asdict(self.io.codec.counters("ACTUATOR_CMD_RX")),
                "truth_to_command_latency_ms": {
                    "median": float(np.median(lat) * 1e3),
                    "p99": float(np.percentile(lat, 99) * 1e3),
                    "samples": len(self.latency_s),
                },
            },
        )
        if self.run_dir is None:
            return
        with (self.run_dir / "timeseries.csv").open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(
                [
                    "t_s",
                    "sma_m_s2",
                    "sd_m",
                    "td_m",
                    "u_applied_n",
                    "x1_m",
                    "x2_m",
                    "x3_m_s",
                    "x4_m_s",
                    "road_velocity_m_s",
                ]
            )
            for k in range(self.N):
                w.writerow(
                    [
                        f"{k * self.T:.6f}",
                        *(f"{v:.9g}" for v in self.y[k]),
                        f"{self.u_applied[k]:.9g}",
                        *(f"{v:.9g}" for v in self.x[k]),
                        f"{self.v[k]:.9g}",
                    ]
                )


def main(argv: list[str] | None = None) -> int:
    return node_main("plant", __doc__.splitlines()[0], PlantNode, filters, argv)


if __name__ == "__main__":
    raise SystemExit(main())
