"""Sensor node: PLANT_TRUTH(k) in, SENSOR_STATE_A/B(k) and ROAD(k) out (TX identities).

The sensor ECU samples what the plant's I/O hands it and sends it stamped with its
sample index k (the paper's capsule time stamp).  A sample is sent only when all
three PLANT_TRUTH frames of tick k passed their E2E check.  The packet's last frame
ends the sensor's phase of tick k (in lockstep, the injector's cue: docs/nodes.md).
The full car: the four corners' sensors, each corner's samples in its own frames
(PLANT_TRUTH_FL in, SENSOR_SAMPLE_FL_TX out ...; docs/nodes.md, *The full car*).

    netsusp-sensor --scenario scenarios/table2_a.toml -i socketcan -c vcan0
"""

from __future__ import annotations

from typing import Any

import can

from netsusp_core.protocol import (
    DecodeResult,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    Record,
    SensorSample,
)

from .assembly import SampleAssembler
from .base import Node
from .cli import node_main
from .reports import SensorReport


class SensorNode(Node):
    node_id = NodeId.SENSOR
    listens = ("NODE_STATUS_PLANT",)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.assemblers = [SampleAssembler(PlantTruth, layout=c.sample_frames(PlantTruth))
                           for c in self.codecs]  # per corner
        self.last = [-1] * len(self.codecs)  # per corner: the last stamp sent
        self.sent = 0

    @property
    def last_stamp(self) -> int:
        """The last tick whose samples every corner has sent."""
        return min(self.last)

    def reads(self) -> tuple[str, ...]:
        return (*self.corner_messages(PlantTruth), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        if isinstance(record, NodeStatus):  # the plant's (base.Node notes when it is done)
            return
        c = self.rx_corner
        sample = self.assemblers[c].add_result(result)
        if sample is None or sample.stamp <= self.last[c]:
            return
        self.send([SensorSample(sample.stamp, sample.x, sample.road_velocity)], corner=c)
        self.last[c] = sample.stamp
        self.tick = max(self.tick, self.last_stamp)
        self.sent += 1
        self.state = NodeState.RUNNING

    @property
    def done(self) -> bool:
        return self.plant_finished or self.last_stamp >= self.n_ticks - 1

    def waiting_for(self) -> str:
        return f"PLANT_TRUTH({self.last_stamp + 1})"

    def report(self) -> SensorReport:
        return SensorReport(**self.common_report(), samples_sent=self.sent)


def main(argv: list[str] | None = None) -> int:
    return node_main(SensorNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
