"""Actuator/plant node, the time master; buffer 2 lives here.

Tick k: SYNC(k), PLANT_TRUTH(k) (x(k), v(k): what a HIL rig hands the sensor), then
:class:`~netsusp_core.loop.PlantStage` releases buffer 2 (stamp k - m_ca, or the held force),
outputs y_c(k), integrates to x(k+1).  Lockstep: on FAULT_STATS(controller->actuator) of
tick k; realtime: at the schedule's t0 + k T, with whatever has arrived.  The full car: one
plant integrating the coupled body, each corner's truth and commands in its own frames.

    netsusp-plant --scenario scenarios/table2_a.toml -i socketcan -c vcan0 --run-dir out/
"""

from __future__ import annotations

from typing import Any

import can

from netsusp_core.errors import EncodeError, NetsuspError
from netsusp_core.failsafe import ActuatorMode
from netsusp_core.protocol import (
    ActuatorCommand,
    DecodeResult,
    FailSafeReason,
    FaultChannel,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    Record,
    SyncRecord,
)
from netsusp_core.vehicle_stages import corner_figures, node_plant

from .base import Node
from .cli import node_main
from .clocks import Latency
from .reports import PlantReport

PEERS = {NodeId.SENSOR, NodeId.CONTROLLER, NodeId.INJECTOR}
#: NODE_STATUS state and reason of the actuator per watchdog mode.
_STATUS_OF = {ActuatorMode.NORMAL: (NodeState.RUNNING, FailSafeReason.NONE),
              ActuatorMode.FAIL_SAFE: (NodeState.FAIL_SAFE, FailSafeReason.NO_COMMAND),
              ActuatorMode.RECOVERING: (NodeState.DEGRADED, FailSafeReason.RECOVERING)}


class PlantNode(Node):
    barrier_channel = FaultChannel.CONTROLLER_TO_ACTUATOR
    node_id = NodeId.PLANT
    listens = ("FAULT_STATS", "NODE_STATUS_SENSOR", "NODE_STATUS_CONTROLLER",
               "NODE_STATUS_INJECTOR")

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stage = node_plant(self.scenario)  # the quarter car's or the full car's; its
        self.m_ca = self.scenario.m_ca  # trace: the CSV
        self.commands = self.per_corner(ActuatorCommand, Identity.RX)  # what is delivered
        self.peers: set[NodeId] = set()
        self.published = -1  # last tick whose SYNC/PLANT_TRUTH went out
        self.applied = 0  # ticks applied
        self.t0: float | None = None  # when tick 0 starts [s]
        self.tick_loop_s = 0.0
        self.latency = Latency.of_loop(self.clock, self.m_ca, self.schedule.period_s)

    def reads(self) -> tuple[str, ...]:
        return (*self.corner_messages(ActuatorCommand, Identity.RX), *self.listens)

    def on_record(self, record: Record, result: DecodeResult, msg: can.Message) -> None:
        if isinstance(record, ActuatorCommand) and result.identity is Identity.RX:
            if self.rx_corner == 0:  # the full car: corner FL's latency stands for the four
                self.latency.answered(record.stamp, self.clock.arrival(msg.timestamp))
            self.stage.buffers[self.rx_corner].offer(record.stamp, record.force, record.valid)
        elif isinstance(record, NodeStatus):
            self.peers.add(record.node)

    def poll(self) -> bool:
        if self.t0 is None:  # start when every peer has announced itself
            if not PEERS <= self.peers:
                return False
            self.t0, self.state = self.clock.now(), NodeState.RUNNING
        k, ran = self.applied, False
        at = self.schedule.plant_at(self.t0, k)
        if self.published < k < self.n_ticks and self.clock.ready(at=at):
            self._publish(k)
            ran = True
        if self.published == k and self.clock.ready(barrier=self.barrier >= k):
            step = self.stage.step(k)  # arrays (C,), one per corner (the quarter car: C = 1)
            for c, names in enumerate(self.commands):
                self.missed(k, self.m_ca, bool(step.fresh[c]), *names)
                if step.actuation.implausible[c]:  # beyond the rating: held, and an event
                    self.security_event("IMPLAUSIBLE", self.frame_label(names[0]), f"the "
                                        f"command of tick {k} is beyond {self.scenario.actuator}")
            self.state, self.reason = _STATUS_OF[ActuatorMode(int(step.mode[0]))]
            self.tick = self.applied = k + 1
            ran = True
            if self.done:  # NODE_STATUS tick N: "the plant has finished"
                self.tick_loop_s = self.clock.now() - self.t0
                self.send_status(force=True)
        return ran

    def _publish(self, k: int) -> None:
        """SYNC(k) and PLANT_TRUTH(k): x(k) [m, m, m/s, m/s] and v(k) [m/s]."""
        truth = self.stage.sample(k)  # (5, C): a column per corner
        self.latency.sent(k)
        try:
            self.send([SyncRecord(k, self.schedule.period_us)])
            for c in range(truth.shape[1]):
                self.send([PlantTruth(k, tuple(truth[:4, c]), truth[4, c])], corner=c)
        except EncodeError as exc:
            raise NetsuspError(f"tick {k}: the plant state leaves the DBC's range ({exc}): "
                               "the loop has diverged") from exc
        self.published = k

    @property
    def done(self) -> bool:
        return self.applied >= self.n_ticks

    @property
    def wakes_on_frames(self) -> bool:
        return self.t0 is None or not self.clock.realtime  # realtime: ticks are times

    def waiting_for(self) -> str:
        if self.t0 is None:
            missing = ", ".join(sorted(p.name for p in PEERS - self.peers))
            return f"NODE_STATUS of {missing} (are they running?)"
        return f"FAULT_STATS(controller->actuator) of tick {self.applied}"

    def outputs(self) -> dict[str, Any]:
        return self.stage.timeseries(self.applied)

    def report(self) -> PlantReport:
        n, dog = self.applied, self.stage.watchdog
        return PlantReport(
            **self.common_report(), metrics=self.stage.metrics(n), buffer2=self.stage.counts(n),
            truth_to_command_ms=self.latency.summary(),
            truth_to_command_histogram=self.latency.histogram(), tick_loop_s=self.tick_loop_s,
            corners=corner_figures(self.stage, n),
            failsafe_episodes=0 if dog is None else int(dog.episodes[0]),
            failsafe_ticks=0 if dog is None else int(dog.fail_safe_ticks[0]),
            invalid_commands=self.stage.not_valid,
            implausible_commands=0 if (p := self.stage.plausibility) is None
            else int(p.rejected[0]))


def main(argv: list[str] | None = None) -> int:
    return node_main(PlantNode, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
