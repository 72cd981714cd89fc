"""What the nodes report at the end of a run: typed, versioned, read back by the launcher.

Each node's :meth:`~netsusp_nodes.base.Node.run` returns one of these; the process writes
it as ``<node>.json`` (:meth:`NodeReport.to_json`, with ``schema`` and ``kind``) and the
run's report reads it back (:meth:`NodeReport.from_json`).
"""

from __future__ import annotations

import dataclasses
import enum
import typing
from dataclasses import dataclass
from typing import Any, Self, cast

from netsusp_core.errors import ProtocolError
from netsusp_core.loop import BufferCounts, RoadInformation
from netsusp_core.metrics import RunMetrics

from .clocks import Histogram, TimingSummary

__all__ = ["SCHEMA_VERSION", "BufferReport", "NodeReport", "SensorReport", "ControllerReport",
           "PlantReport", "InjectorReport"]

#: Version of the node reports' JSON layout.
SCHEMA_VERSION = 1


#: What a node's play-out buffer did (its report's ``buffer1`` / ``buffer2``).
BufferReport = BufferCounts


@dataclass(frozen=True, kw_only=True)
class NodeReport:
    """What every node reports at the end: ticks, rejections, E2E counters, timing."""

    node: str
    ticks: int
    rejected: dict[str, int]
    e2e: dict[str, dict[str, int]]
    timing: TimingSummary
    bus_errors: int
    #: The run was stopped (signal, a lost peer) before the node finished: a partial report.
    interrupted: bool = False
    #: The security alarm (:meth:`netsusp_core.alarm.SecurityAlarm.summary`): threshold,
    #: window_ticks, raised_at_tick (None: never), events, counts by reason and frame.
    security: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: The scheduling it ran under, read from the kernel at the end (realtime.policy):
    #: policy, priority, nice, mlockall, locked_kib, cpus, refused.
    scheduling: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The report as JSON data, with ``schema`` and ``kind`` (the report class)."""
        return {"schema": SCHEMA_VERSION, "kind": type(self).__name__,
                **dataclasses.asdict(self)}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Self:
        """Rebuild a report written by :meth:`to_json` (ProtocolError on another schema)."""
        if data.get("schema") != SCHEMA_VERSION or data.get("kind") != cls.__name__:
            raise ProtocolError(f"{cls.__name__}: schema {data.get('schema')!r} kind "
                                f"{data.get('kind')!r}, expected {SCHEMA_VERSION} {cls.__name__}")
        return cast(Self, _build(cls, data))


def _build(cls: type[Any], data: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data and (f.default is not dataclasses.MISSING
                                   or f.default_factory is not dataclasses.MISSING):
            continue  # a field added since the report was written: its default
        value, kind = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = _build(kind, value)  # type: ignore[arg-type]
        elif isinstance(kind, type) and issubclass(kind, enum.Enum):
            value = kind(value)
        kwargs[f.name] = value
    return cls(**kwargs)


@dataclass(frozen=True, kw_only=True)
class SensorReport(NodeReport):
    """Samples sent (complete PLANT_TRUTH samples seen)."""

    samples_sent: int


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


@dataclass(frozen=True, kw_only=True)
class PlantReport(NodeReport):
    """The run's figures (eq. (8), RMS; PDS left to the launcher) and buffer 2."""

    metrics: RunMetrics
    buffer2: BufferReport
    #: PLANT_TRUTH(k) sent -> ACTUATOR_CMD_RX(k) received [ms]: median, p99, count.
    truth_to_command_ms: dict[str, float]
    truth_to_command_histogram: Histogram
    tick_loop_s: float
    #: The actuator's watchdog: times it went fail-safe, ticks not NORMAL, commands
    #: marked not valid (COMMAND_VALID 0) that were not used.
    failsafe_episodes: int = 0
    failsafe_ticks: int = 0
    invalid_commands: int = 0
    #: Commands beyond the actuator's rating (the scenario's ``[actuator]``): not applied.
    implausible_commands: int = 0
    #: The full car: per corner (FL ..) its figures (RunMetrics' fields; PDS the plant's
    #: share, 0); empty for the quarter car.
    corners: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class InjectorReport(NodeReport):
    """Per channel: frames seen, forwarded, dropped, delayed, late, corrupted, duplicated."""

    channels: dict[str, dict[str, int]]
