"""The full car's run as its frames tell it, corner by corner: the telemetry's aggregator for a
``[vehicle]`` scenario (docs/vehicle.md s. 8).

The quarter car's :class:`~netsusp_nodes.watch.telemetry.TelemetryState` replays the run
through its stages; this one counts what the bus shows of each corner: its last
PLANT_TRUTH (tick, suspension and tyre deflection x1, x2 [m]) and their running RMS, its
samples sent (``SENSOR_SAMPLE_c_TX``) and delivered (``_RX``), its commands sent and delivered
and the last delivered force [N]; and, as the quarter car's, each node's NODE_STATUS.  It
publishes ``corners`` (QoS 0, at most every ``interval_s`` of bus time, and at the end) and
``status/<node>`` (QoS 1, on a change of state, else at most once a second).  Pure: frames
in, publications out; no clock but the frames' time stamps.  Each frame is decoded with its
corner's codec (:func:`~netsusp_nodes.base.scenario_codecs`, the run's keys: MACs checked).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from netsusp_core.metrics import RunningRms
from netsusp_core.protocol import ActuatorCommand, Identity, NodeStatus, SamplePart
from netsusp_core.scenario import Scenario
from netsusp_core.vehicle import CORNERS

from ..base import scenario_codecs
from .buslog import LogDecoder, run_security
from .telemetry import NODES, STATE_NAMES, Publication, _NodeHealth

__all__ = ["CornerTelemetry"]


@dataclass
class _Corner:
    """What the bus showed of one corner so far."""

    name: str
    tick: int = -1
    x: tuple[float, float] | None = None  # x1, x2 of the last PLANT_TRUTH [m]
    rms: RunningRms = field(default_factory=lambda: RunningRms("sd", "td"))
    counts: dict[str, set[int]] = field(default_factory=lambda: {
        "samples_sent": set(), "samples_delivered": set(), "commands_sent": set(),
        "commands_delivered": set()})
    force: float | None = None

    def payload(self) -> dict[str, Any]:
        sd, td = (None, None) if self.x is None else self.x
        return {"tick": self.tick, "sd_m": sd, "td_m": td,
                "rms": {"sd_m": self.rms["sd"], "td_m": self.rms["td"]},
                **{k: len(v) for k, v in self.counts.items()}, "force_N": self.force}


class CornerTelemetry:
    """The aggregator of a full-car run (module docstring); ``on_frame`` and ``finish``
    as :class:`~netsusp_nodes.watch.telemetry.TelemetryState`'s."""

    def __init__(self, scenario: Scenario, *, keys: str | None = None,
                 interval_s: float = 0.1, status_interval_s: float = 1.0) -> None:
        codecs = scenario_codecs(scenario, run_security(scenario, keys))
        self.decoders = [LogDecoder(c) for c in codecs]
        self._corner_of = {fid: c for c in reversed(range(len(codecs)))
                           for fid in codecs[c].spec.by_id}
        self.corners = [_Corner(n) for n in CORNERS]
        self.health = {n: _NodeHealth(n) for n in NODES}
        self.interval_s, self.status_interval_s = interval_s, status_interval_s
        self.n_ticks, self.frames, self.ticks_total = scenario.n_ticks, 0, 0
        self.bus_time, self._published_at = 0.0, -float("inf")

    def on_frame(self, msg: can.Message) -> list[Publication]:
        self.frames += 1
        at = float(msg.timestamp or self.bus_time)
        self.bus_time = max(self.bus_time, at)
        c = self._corner_of.get(msg.arbitration_id, 0)
        result, stamp = self.decoders[c](msg)
        rec, corner, rx = result.record, self.corners[c], result.identity is Identity.RX
        out: list[Publication] = []
        if isinstance(rec, SamplePart) and stamp is not None:
            if result.logical == "PLANT_TRUTH" and stamp > corner.tick:
                corner.tick, corner.x = stamp, (rec.values[0], rec.values[1])
                corner.rms.add(sd=rec.values[0], td=rec.values[1])
                self.ticks_total = min(k.tick for k in self.corners) + 1
            elif result.logical == "SENSOR_SAMPLE":
                corner.counts["samples_delivered" if rx else "samples_sent"].add(stamp)
        elif isinstance(rec, ActuatorCommand):
            corner.counts["commands_delivered" if rx else "commands_sent"].add(rec.stamp)
            corner.force = rec.force if rx else corner.force
        elif isinstance(rec, NodeStatus) and result.message == f"NODE_STATUS_{rec.node.name}":
            out += self._status(rec, at)
        if at - self._published_at >= self.interval_s:
            out.append(self._corners(at))
        return out

    def _status(self, rec: NodeStatus, at: float) -> list[Publication]:
        h = self.health[rec.node.name.lower()]
        h.tick, h.bus_errors, h.e2e_errors = rec.tick, rec.bus_errors, rec.e2e_errors
        h.heartbeats, h.last_seen, h.alarm = h.heartbeats + 1, at, rec.alarm
        h.state = "done" if h.name == "plant" and rec.tick >= self.n_ticks else STATE_NAMES[
            rec.state]
        seen = (h.state, h.reason, h.alarm)
        if h.published_as == seen and h.published_at is not None and (
                at - h.published_at < self.status_interval_s):
            return []
        h.published_at, h.published_as = at, seen
        return [Publication(f"status/{h.name}", h.payload(at), 1)]

    def _corners(self, at: float) -> Publication:
        self._published_at = at
        return Publication("corners", {"n_ticks": self.n_ticks, "frames": self.frames,
                                       "corners": {k.name: k.payload() for k in self.corners}},
                           0)

    def finish(self) -> list[Publication]:
        """The end of the frames: the last ``corners``."""
        return [self._corners(self.bus_time)]
