"""The result of a bus run as data: what ``metrics.json`` holds and report.html shows.

:mod:`~netsusp_nodes.run.report` makes it from the run folder's files;
:mod:`~netsusp_nodes.run.report_html` draws the page from it (neither imports the other's
page or collector: one way, report -> report_html -> result).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from netsusp_core.design import ControllerName
from netsusp_core.loop import RoadInformation
from netsusp_core.metrics import RunMetrics
from netsusp_core.scenario import Mode, Scenario
from netsusp_core.simulator import BatchResult

from ..reports import ControllerReport, InjectorReport, NodeReport, PlantReport, SensorReport
from ..watch import replay

__all__ = ["SCHEMA_VERSION", "Check", "Verdict", "verdict", "RunResult", "reduction", "SHADING",
           "comparison_lines"]

#: Version of the ``metrics.json`` layout (keys added since -- passive, channels,
#: bus_load, ... -- leave it at 2: a reader of 2 finds everything it knew).
SCHEMA_VERSION = 2
@dataclass(frozen=True)
class Check:
    """One limit of the realtime verdict: the run's value against the scenario's."""

    name: str
    value: float
    limit: float
    unit: str

    @property
    def ok(self) -> bool:
        return bool(self.value <= self.limit)

    def text(self) -> str:
        return (f"{self.name} {self.value:.3g}{self.unit} "
                f"{'<=' if self.ok else '>'} {self.limit:.3g}{self.unit}")


@dataclass(frozen=True)
class Verdict:
    """Did a realtime run keep time (every :class:`Check` within its limit)?"""

    checks: list[Check]

    @property
    def kept_time(self) -> bool:
        return all(c.ok for c in self.checks)

    def to_json(self) -> dict[str, Any]:
        """metrics.json's ``verdict``: kept_time and every check with its ``ok``."""
        return {"kept_time": self.kept_time,
                "checks": [{**asdict(c), "ok": c.ok} for c in self.checks]}

    def line(self) -> str:
        """One line saying whether and why."""
        if self.kept_time:
            return "realtime verdict: kept time (" + "; ".join(c.text() for c in self.checks) + ")"
        return ("realtime verdict: did NOT keep time (exit 4): " + "; ".join(
            c.text() for c in self.checks if not c.ok) + " -- scenario [realtime] limits, "
            "docs/nodes.md")


def verdict(scenario: Scenario, plant: NodeReport, controller: NodeReport | None,
            deviation: float) -> Verdict:
    """The realtime verdict from the plant's and the controller's timing and J's deviation."""
    gates = [r.timing for r in (plant, controller) if r is not None]
    events = sum(t.events for t in gates)
    misses = sum(t.deadline_misses for t in gates)
    limits = scenario.realtime
    return Verdict([
        Check("deadline misses", misses / max(1, events), limits.deadline_miss_fraction, ""),
        Check("lateness p99", max(t.lateness_p99_ms for t in gates), scenario.lateness_limit_ms,
              " ms"),
        Check("J deviation from the offline prediction", deviation, limits.relative_deviation,
              ""),
    ])


@dataclass(frozen=True)
class RunResult:
    """One bus run: scenario, the bus figures, the offline prediction, the node reports."""

    scenario: str
    mode: Mode
    controller: ControllerName
    road_information: RoadInformation
    seed: int
    bus: RunMetrics
    offline: RunMetrics
    relative_difference: dict[str, float]
    plant: PlantReport
    #: None: the node was lost and wrote no report (the run is then partial).
    controller_node: ControllerReport | None
    sensor: SensorReport | None
    injector: InjectorReport | None
    #: Frames per tick on each bus, every frame counted (from bus.log).
    frames_per_tick: dict[str, float]
    #: Realtime: per message the time from its release to the bus [ms] (the replay).
    message_latency_ms: dict[str, dict[str, float]]
    verdict: Verdict | None
    #: The run ended early (a signal, a lost node): every figure covers ``ticks_done``.
    interrupted: bool = False
    ticks_done: int = 0
    #: Nodes the launcher restarted (realtime --restart): node, why, plant tick, epoch.
    restarts: tuple[dict[str, Any], ...] = ()
    #: Frames that were on the bus and are missing from bus.log (the recorder fell
    #: behind), per message (watch.buslog.missing_frames); empty when the log is whole.
    bus_log_missing: dict[str, int] = dataclasses.field(default_factory=dict)
    #: The passive suspension on the run's road over the same ticks (S = 1, u = 0).
    passive: RunMetrics | None = None
    #: Per channel the bus's releases: counts of ticks released, delivered, held, late
    #: (and, lockstep, whether the plant's own ca_fresh record agrees tick for tick).
    channels: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    #: Per recorded bus: frames, span, frames/s, bus time at the bit rates used.
    bus_load: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    #: Per channel the ticks at which a forwarded (RX) frame was rejected (corrupted).
    rejected_packet_ticks: dict[str, list[int]] = dataclasses.field(default_factory=dict)
    #: The per-tick flags themselves (timeseries.csv, not metrics.json).
    flags: dict[str, replay.ChannelFlags] = dataclasses.field(default_factory=dict,
                                                              repr=False, compare=False)
    #: Realtime: per node (plant, controller) the ticks whose gate the bus shows more
    #: than T/2 late (replay.deadline_misses; run.png, not metrics.json).
    deadline_missed: dict[str, Any] = dataclasses.field(default_factory=dict, repr=False,
                                                        compare=False)
    #: The passive suspension's trajectories (run.png; not metrics.json).
    passive_run: BatchResult | None = dataclasses.field(default=None, repr=False,
                                                        compare=False)
    #: The launcher's recorder: datagrams it could not unpack (udp_multicast), not in bus.log.
    recorder: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def security(self) -> dict[str, Any]:
        """The nodes' alarms together: ``alarm`` (raised by any node), ``raised_by``
        (node -> first tick), ``events`` by reason, then by frame, summed over the nodes."""
        raised: dict[str, int] = {}
        events: dict[str, dict[str, int]] = {}
        for node in (self.plant, self.controller_node, self.sensor, self.injector):
            summary = {} if node is None else node.security
            if summary.get("raised_at_tick") is not None:
                raised[node.node] = int(summary["raised_at_tick"])  # type: ignore[union-attr]
            for reason, frames in summary.get("counts", {}).items():
                for frame, n in frames.items():
                    by_frame = events.setdefault(reason, {})
                    by_frame[frame] = by_frame.get(frame, 0) + int(n)
        return {"alarm": bool(raised), "raised_by": raised, "events": events}

    @property
    def max_relative_difference(self) -> float:
        finite = [v for v in self.relative_difference.values() if not math.isnan(v)]
        return max(finite, default=math.nan)  # a lost node: its figures are unknown

    def to_json(self) -> dict[str, Any]:
        out = asdict(dataclasses.replace(self, flags={}, passive_run=None, deadline_missed={}))
        del out["flags"], out["passive_run"], out["deadline_missed"]
        if self.mode is Mode.REALTIME:
            out["deadline_misses_on_bus"] = {n: int(np.count_nonzero(v))
                                             for n, v in self.deadline_missed.items()}
        if self.passive is not None:
            out["reduction_vs_passive_percent"] = {
                k: reduction(getattr(self.bus, k), getattr(self.passive, k))
                for k in ("sma", "sd", "td", "j")}
        for name in ("plant", "controller_node", "sensor", "injector"):
            node = getattr(self, name)
            out[name] = None if node is None else node.to_json()
        if self.verdict is not None:
            out["verdict"] = self.verdict.to_json()
        out["security"] = self.security
        return {"schema": SCHEMA_VERSION, **out}


def reduction(value: float, passive: float) -> float:
    """Percentage reduction against the passive suspension: 100 (passive - value) / passive."""
    return 100.0 * (passive - value) / passive if passive else math.nan


#: Shading of run.png per interval kind: colour, (bottom, top) fraction of each panel.
SHADING = {
    "outage": ("tab:red", (0.0, 1.0)),
    "fail-safe": ("tab:purple", (0.0, 1.0)),
    "recovering": ("thistle", (0.0, 1.0)),
    "dropped sensor_to_controller": ("tab:orange", (0.92, 1.0)),
    "late sensor_to_controller": ("saddlebrown", (0.92, 1.0)),
    "dropped controller_to_actuator": ("tab:green", (0.84, 0.92)),
    "late controller_to_actuator": ("darkgreen", (0.84, 0.92)),
    "corrupted frame rejected": ("black", (0.0, 0.05)),
    "deadline miss plant": ("tab:red", (0.05, 0.10)),
    "deadline miss controller": ("tab:blue", (0.05, 0.10)),
}


def comparison_lines(max_relative_difference: float, frames_per_tick: dict[str, float]
                     ) -> list[str]:
    """The last lines of a run's table (the quarter car's and the full car's): its largest
    relative difference from the offline prediction, the frames per tick on each bus."""
    return [f"{'max rel. diff':16s} {max_relative_difference:.2e}   (PDS counted by the "
            "receiving nodes' buffers)",
            "frames per tick: " + ", ".join(f"{ch} {n:.2f}" for ch, n in
                                            frames_per_tick.items())]
