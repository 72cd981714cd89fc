"""Sensor node: PLANT_TRUTH(k) in, SENSOR_STATE_TX(k) and ROAD_TX(k) out.

The sensor ECU samples what the plant's I/O hands it and sends the state stamped
with its sample index k (the paper's capsule time stamp) and the road velocity.
A sample is sent only when all three PLANT_TRUTH parts of tick k passed their E2E
check.  In lockstep its NODE_STATUS(k) tells the injector that tick k's frames are out.

    python -m nodes.sensor --channel vcan0 --scenario scenarios/table2_a.toml
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from netsusp_core.protocol import (
    Codec,
    DecodeResult,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    RoadSample,
    SampleAssembler,
    SensorState,
)
from netsusp_core.scenario import Scenario
from nodes.common import MAX_DELTA_COUNTER, NodeIO, TimingStats, node_main, write_json


def filters(codec: Codec) -> list[dict[str, int | bool]]:
    return codec.can_filters("PLANT_TRUTH_A", "PLANT_TRUTH_B", "PLANT_TRUTH_C", "NODE_STATUS_PLANT")


class SensorNode:
    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        stop: threading.Event,
        run_dir: Path | None = None,
        args: object = None,
    ) -> None:
        self.io = NodeIO(bus, NodeId.SENSOR, Codec(max_delta_counter=MAX_DELTA_COUNTER), stop)
        self.N = scenario.n_ticks
        self.lockstep = scenario.mode == "lockstep"
        self.run_dir = run_dir
        self.assembler = SampleAssembler()
        self.last_stamp = -1
        self.plant_done = False
        self.timing = TimingStats(deadline_s=scenario.sample_period_s / 2)

    def handle(self, msg: can.Message, res: DecodeResult) -> None:
        if isinstance(res.record, NodeStatus):
            self.plant_done = res.record.tick >= self.N
            return
        sample = self.assembler.add_result(res)
        if not isinstance(sample, PlantTruth) or sample.stamp <= self.last_stamp:
            return
        self.timing.interval(time.monotonic())
        k = sample.stamp
        self.io.send(
            self.io.codec.encode(SensorState(k, sample.x))
            + self.io.codec.encode(RoadSample(k, sample.road_velocity))
        )
        self.last_stamp = k
        self.io.tick = k
        # lockstep: RUNNING + tick k = "sensor done with tick k" (the injector's cue)
        self.io.status(NodeState.RUNNING, k, force=self.lockstep)

    def run(self) -> None:
        self.io.status(NodeState.STARTING, 0)
        while self.last_stamp < self.N - 1 and not self.plant_done:
            if self.io.stop.is_set():
                raise KeyboardInterrupt
            got = self.io.receive(0.1)
            if got:
                self.handle(*got)
            if self.last_stamp < 0:
                self.io.status(force=False)  # keep announcing until the plant starts
        write_json(
            self.run_dir,
            "sensor.json",
            {
                "samples_sent": self.last_stamp + 1,
                "e2e_errors": self.io.e2e_errors,
                "rejected": {k.value: v for k, v in self.io.codec.rejected.items()},
                "plant_truth_arrivals": self.timing.summary(),
            },
        )


def main(argv: list[str] | None = None) -> int:
    return node_main("sensor", __doc__.splitlines()[0], SensorNode, filters, argv)


if __name__ == "__main__":
    raise SystemExit(main())
