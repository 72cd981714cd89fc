"""Telemetry node: the run's frames as MQTT messages (docs/telemetry.md), listen-only.

It reads a python-can bus (the nodes' bus options; it never sends) or follows a growing
candump -L log (``--follow results/<run>/bus.log``, what the launcher's ``--mqtt`` does on
every tier), decodes every frame with the run's DBC (and its SecOC keys, so that forged
frames are counted, not shown) and publishes, under ``netsusp/<run>/``: ``tick`` (QoS 0,
one per plant tick, in order), ``metrics`` (QoS 0, at most 10 a second of bus time),
``status/<node>`` and ``faults`` (QoS 1), ``telemetry`` (QoS 1, its own counters) and at the
end ``summary`` (QoS 1, retained: the run's metrics.json and the counters).  A full-car run
(``[vehicle]``): ``corners`` instead of ``tick`` and ``metrics`` (:class:`CornerTelemetry`).

Two parts: :class:`TelemetryState`, a pure aggregator (frames in, :class:`Publication` s
out; no clock but the frames' time stamps, no I/O), which ``netsusp monitor`` can run
in-process, and :class:`MqttPublisher` (aiomqtt 2.x), which a bounded queue separates
from the frame reader: when the broker is down or slow, publications are dropped and
counted, and it reconnects with exponential backoff.  Nothing here can make a node wait:
it is its own process, reading a file (or a bus) the nodes never wait on.

    netsusp-telemetry --scenario scenarios/table2_a.toml --follow results/RUN/bus.log \\
                      --mqtt localhost:1883 --run-dir results/RUN
    netsusp-telemetry --scenario scenarios/table2_a.toml -i socketcan -c vcan0 --mqtt

Exit status: 0 done, 2 bad input, 3 the bus could not be opened.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import can
import numpy as np

from netsusp_core.alarm import EVENTS
from netsusp_core.errors import BusError, NetsuspError
from netsusp_core.failsafe import ActuatorMode
from netsusp_core.files import write_json
from netsusp_core.metrics import RunningRms
from netsusp_core.protocol import (
    ActuatorCommand,
    FailSafeReason,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    SamplePart,
    SyncRecord,
)
from netsusp_core.scenario import FrameFormat, Mode, Scenario, load_scenario
from netsusp_core.vehicle import CORNERS

from ..base import HEARTBEAT_TIMEOUT_S, scenario_codecs
from ..cli import OneLineParser
from . import buslog
from .buslog import LogDecoder, run_codec, run_security
from .mqtt import TOPIC_ROOT, parse_broker
from .replay import CHANNELS, LIVE_LAG_TICKS, Packet, Replay, TickRecord

__all__ = ["Publication", "TelemetryState", "CornerTelemetry", "check_quarter_car", "MqttPublisher", "parse_broker",
           "TOPIC_ROOT", "main"]

log = logging.getLogger("netsusp.telemetry")
NODES = ("plant", "sensor", "controller", "injector")
STATE_NAMES = {NodeState.STARTING: "starting", NodeState.RUNNING: "running",
               NodeState.DEGRADED: "degraded", NodeState.FAIL_SAFE: "failsafe"}
MODE_NAMES = {ActuatorMode.NORMAL: "normal", ActuatorMode.FAIL_SAFE: "failsafe",
              ActuatorMode.RECOVERING: "recovering"}
#: A node whose NODE_STATUS has not been seen for this long (bus time) is "silent" [s]:
#: the launcher's supervision's figure.
SILENT_AFTER_S = HEARTBEAT_TIMEOUT_S
#: Realtime latency percentiles are over this many most recent ticks.
LATENCY_WINDOW = 4096
#: Stamps remembered to count distinct packets (duplicates, delays) [ticks].
STAMP_MEMORY = 1024


def check_quarter_car(scenario: Scenario) -> None:
    """NetsuspError for a full-car scenario: the replay behind the telemetry is the quarter
    car's stages, fed from the quarter car's frames."""
    if scenario.vehicle is not None:
        raise NetsuspError(f"scenario {scenario.name}: [vehicle]: the telemetry and the "
                           "monitor know the quarter car's frames only, not the full car's "
                           "(docs/vehicle.md s. 8): see the run's report.html")


class Publication(NamedTuple):
    """One MQTT message: topic suffix (after ``netsusp/<run>/``), JSON payload, QoS, retain."""

    topic: str
    payload: dict[str, Any]
    qos: int
    retain: bool = False


@dataclass
class _NodeHealth:
    """What one node's NODE_STATUS frames said, and when [bus time, epoch s]."""

    name: str
    state: str = "unknown"
    reason: str | None = None
    tick: int = 0
    bus_errors: int = 0
    e2e_errors: int = 0
    deadline_misses: int = 0
    heartbeats: int = 0
    #: NODE_STATUS's ALARM bit: the node's security alarm is active.
    alarm: bool = False
    last_seen: float | None = None
    published_at: float | None = None
    published_as: tuple[str, str | None, bool] | None = None

    def payload(self, now: float) -> dict[str, Any]:
        return {"node": self.name, "state": self.state, "failsafe_reason": self.reason,
                "tick": self.tick, "bus_errors": self.bus_errors, "e2e_errors": self.e2e_errors,
                "deadline_misses": self.deadline_misses, "heartbeats": self.heartbeats,
                "alarm": self.alarm,
                "last_seen_s": None if self.last_seen is None else max(0.0, now - self.last_seen),
                "last_seen_at_s": self.last_seen}


class TelemetryState:
    """The run as its frames tell it: per-tick records, running figures, node health.

    Pure: :meth:`on_frame` takes one received frame and returns what to publish; its only
    time is the frames' receive time stamps (bus time), so a recorded bus.log gives the
    same publications as the live bus.  The ticks are the replay's
    (:class:`~netsusp_nodes.watch.replay.Replay`: the loop's own stages, fed and released
    from the frames): the stamps, freshness and applied force the nodes used -- exactly
    in lockstep, the nearest the bus shows in realtime (docs/telemetry.md).  A tick is
    published when the replay completes it; at the plant's final NODE_STATUS (tick N)
    or :meth:`finish`, every tick the plant ran.

    Parameters
    ----------
    scenario : Scenario
    keys : str, optional
        The run's SecOC key file (CAN FD): verify MACs as the receivers do.
    passive : bool
        Compute the passive suspension on the run's road
        (:func:`netsusp_core.prediction.passive_prediction`) for ``passive_rms``.
    metrics_interval_s, status_interval_s : float
        Least bus time between two ``metrics`` / between two unchanged ``status``,
        ``faults`` messages [s].
    """

    def __init__(self, scenario: Scenario, *, keys: str | None = None, passive: bool = True,
                 metrics_interval_s: float = 0.1, status_interval_s: float = 1.0) -> None:
        check_quarter_car(scenario)
        self.scenario, self.n_ticks = scenario, scenario.n_ticks
        self.codec = run_codec(scenario, keys)
        self.replay = Replay(scenario, self.codec, lag=LIVE_LAG_TICKS)
        self.schedule = self.replay.schedule
        self.metrics_interval_s, self.status_interval_s = metrics_interval_s, status_interval_s
        self.realtime = scenario.mode is Mode.REALTIME
        self._passive = self._passive_sums(scenario) if passive else None
        self.ticks_total = 0  # ticks published
        self.frames = 0
        self.bus_time = 0.0  # newest receive time stamp [epoch s]
        self._sent: dict[str, set[int]] = {c: set() for c in CHANNELS}
        self._delivered: dict[str, set[int]] = {c: set() for c in CHANNELS}
        self._counts = {c: {"sent": 0, "delivered": 0} for c in CHANNELS}
        self.rejected: collections.Counter[str] = collections.Counter()
        #: Frames refused as forged or replayed, by reason, then by frame (ID, message).
        self.refused: collections.defaultdict[str, collections.Counter[str]] = (
            collections.defaultdict(collections.Counter))
        self.authenticated = 0
        self.rms = RunningRms("sma", "sd", "td", "u")
        self.latencies: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self.latency_max_ms = 0.0
        self._rate: collections.deque[tuple[float, int]] = collections.deque()
        self._metrics_at: float | None = None
        self.health = {n: _NodeHealth(n) for n in NODES}
        self.faults: dict[str, dict[str, int]] = {}
        self._faults_at: float | None = None
        self._faults_changed = False
        self._last_k = -1  # the newest tick published
        self.done = False  # the plant said it finished (NODE_STATUS tick N)
        self._finished = False

    @staticmethod
    def _passive_sums(scenario: Scenario) -> np.ndarray:
        """Cumulative sums of squares of the passive SMA, SD, TD: (N, 3)."""
        from netsusp_core.prediction import passive_prediction

        y = passive_prediction(scenario).y[0]  # (N, 3) [m/s^2, m, m]
        sums: np.ndarray = np.cumsum(np.square(y), axis=0)
        return sums

    # -- frames in -------------------------------------------------------------
    def on_frame(self, msg: can.Message) -> list[Publication]:
        """One received frame (in bus order); what it completes, to publish."""
        self.frames += 1
        at = float(msg.timestamp or self.bus_time)
        self.bus_time = max(self.bus_time, at)
        step = self.replay.feed(msg)
        out = [self._tick(r) for r in step.ticks]
        result, rec = step.result, step.result.record
        if rec is None:
            assert result.reason is not None
            self.rejected[result.reason.value] += 1
            if result.reason.value in EVENTS:  # the security section: by reason and frame
                frame = f"0x{msg.arbitration_id:03X} {result.message or '(not in the DBC)'}"
                self.refused[result.reason.value][frame] += 1
            return out
        self.authenticated += bool(result.authenticated)
        if step.packet is not None:
            self._on_packet(step.packet, at)
        if isinstance(rec, NodeStatus) and result.message == f"NODE_STATUS_{rec.node.name}":
            out += self._on_status(rec, at)
        elif isinstance(rec, FaultStats):
            self._on_faults(rec)
        if isinstance(rec, SyncRecord | NodeStatus):  # once a tick, and with the heartbeats
            out += self._periodic(at)
        return out

    def _on_packet(self, packet: Packet, at: float) -> None:
        """Count distinct packets sent and delivered; realtime, time PLANT_TRUTH(k) to
        the first ACTUATOR_CMD_RX(k)."""
        channel, stamp, rx = packet.channel, packet.stamp, packet.identity is Identity.RX
        seen = self._delivered[channel] if rx else self._sent[channel]
        if stamp in seen:
            return
        if rx and channel == CHANNELS[1] and self.realtime and (
                sent := self.replay.truth_at(stamp)) is not None:
            ms = (at - sent) * 1e3
            self.latencies.append(ms)
            self.latency_max_ms = max(self.latency_max_ms, ms)
        seen.add(stamp)
        self._counts[channel]["delivered" if rx else "sent"] += 1
        if len(seen) > 2 * STAMP_MEMORY:  # forget the oldest half
            for s in sorted(seen)[:STAMP_MEMORY]:
                seen.discard(s)

    def _on_status(self, rec: NodeStatus, at: float) -> list[Publication]:
        h = self.health[rec.node.name.lower()]
        h.tick = rec.tick  # unwrapped by the decoder against the newest SYNC
        h.bus_errors, h.e2e_errors = rec.bus_errors, rec.e2e_errors
        h.deadline_misses, h.heartbeats, h.last_seen = rec.deadline_misses, h.heartbeats + 1, at
        h.state = STATE_NAMES[rec.state]
        h.reason = None if rec.reason is FailSafeReason.NONE else rec.reason.name.lower()
        h.alarm = rec.alarm
        out: list[Publication] = []
        if rec.node is NodeId.PLANT and h.tick >= self.n_ticks and not self.done:
            out += [self._tick(r) for r in self.replay.finish()]  # the plant has finished
            self.done = True
            h.state = "done"
        elif self.done and rec.node is NodeId.PLANT:
            h.state = "done"
        return out + self._status(h, at)

    def _on_faults(self, rec: FaultStats) -> None:
        counters = {"dropped": rec.dropped, "delayed": rec.delayed, "corrupted": rec.corrupted,
                    "duplicated": rec.duplicated}
        name = CHANNELS[0] if rec.channel is FaultChannel.SENSOR_TO_CONTROLLER else CHANNELS[1]
        if self.faults.get(name) != counters:
            self.faults[name], self._faults_changed = counters, True

    # -- ticks -------------------------------------------------------------------
    def _tick(self, r: TickRecord) -> Publication:
        """``tick``: one of the replay's records."""
        sc, ca, truth = r.sensor_to_controller, r.controller_to_actuator, r.truth
        x = None if truth is None else dict(zip(
            ("susp_defl_m", "tyre_defl_m", "sprung_vel_m_s", "unsprung_vel_m_s"), truth.x,
            strict=True))
        y = None if r.y is None else dict(zip(("sma_m_s2", "sd_m", "td_m"), r.y, strict=True))
        if y is not None:
            self.rms.add(sma=y["sma_m_s2"], sd=y["sd_m"], td=y["td_m"], u=r.u_applied)
        self.ticks_total += 1
        self._last_k = r.k
        return Publication("tick", {
            "k": r.k, "t_s": self.schedule.plant_at(0.0, r.k), "sync_at_s": r.sync_at, "x": x,
            "force_N": r.force,
            "road_vel_m_s": None if truth is None else truth.road_velocity,
            "stamps": {CHANNELS[0]: sc.stamp, CHANNELS[1]: ca.stamp},
            "delivered": {CHANNELS[0]: sc.fresh, CHANNELS[1]: ca.fresh},
            "u_applied_N": r.u_applied, "actuator_mode": MODE_NAMES[r.mode], "y": y}, 0)

    # -- periodic and final --------------------------------------------------------
    def _periodic(self, now: float) -> list[Publication]:
        out: list[Publication] = []
        if self.ticks_total and (self._metrics_at is None
                                 or now - self._metrics_at >= self.metrics_interval_s):
            out.append(self.metrics(now))
        for h in self.health.values():
            if (h.last_seen is not None and h.state not in ("silent", "done")
                    and now - h.last_seen > SILENT_AFTER_S):
                h.state = "silent"
            out += self._status(h, now)
        if self._faults_changed and (self._faults_at is None
                                     or now - self._faults_at >= self.status_interval_s):
            out.append(self._faults_publication(now))
        return out

    def _status(self, h: _NodeHealth, now: float, *, force: bool = False) -> list[Publication]:
        """status/<node> on a change of state or reason; else at most once a second."""
        if h.last_seen is None and not force:
            return []
        changed = h.published_as != (h.state, h.reason, h.alarm)
        if not (force or changed or h.published_at is None
                or now - h.published_at >= self.status_interval_s):
            return []
        h.published_at, h.published_as = now, (h.state, h.reason, h.alarm)
        return [Publication(f"status/{h.name}", h.payload(now), 1)]

    def _faults_publication(self, now: float) -> Publication:
        self._faults_at, self._faults_changed = now, False
        return Publication("faults", {"channels": {c: dict(v) for c, v in self.faults.items()},
                                      "k": self._last_k}, 1)

    def metrics(self, now: float | None = None) -> Publication:
        """The running figures now (``metrics``)."""
        now = self.bus_time if now is None else now
        k = self._last_k
        self._metrics_at = now
        self._rate.append((now, self.ticks_total))
        while len(self._rate) > 2 and now - self._rate[0][0] > 1.0:
            self._rate.popleft()
        (t0, n0), (t1, n1) = self._rate[0], self._rate[-1]
        passive = None
        if self._passive is not None and 0 <= k < len(self._passive):
            p = np.sqrt(self._passive[k] / (k + 1))
            passive = {"sma_m_s2": float(p[0]), "sd_m": float(p[1]), "td_m": float(p[2])}
        latency = None
        if self.realtime and self.latencies:
            lat = np.asarray(self.latencies)
            latency = {"p50": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                       "max": self.latency_max_ms, "count": len(lat)}
        return Publication("metrics", {
            "k": k, "ticks_total": self.ticks_total, "n_ticks": self.n_ticks,
            "rate_hz": (n1 - n0) / (t1 - t0) if t1 > t0 else 0.0,
            "rms": {"sma_m_s2": self.rms["sma"], "sd_m": self.rms["sd"], "td_m": self.rms["td"],
                    "u_N": self.rms["u"]},
            "passive_rms": passive,
            "losses": {c: {**self._counts[c], "lost": max(0, self._counts[c]["sent"]
                                                          - self._counts[c]["delivered"])}
                       for c in CHANNELS},
            "holds": dict(self.replay.holds),
            "invalid_commands": self.replay.plant.not_valid,
            "rejected": dict(sorted(self.rejected.items())),
            "refused": {r: dict(sorted(c.items())) for r, c in sorted(self.refused.items())},
            "alarm": sorted(n for n, h in self.health.items() if h.alarm),
            "authenticated_frames": self.authenticated if self.codec.security else None,
            "latency_ms": latency, "frames": self.frames, "done": self.done}, 0)

    def finish(self) -> list[Publication]:
        """The end of the frames: the open tick, the last metrics, every node's status."""
        if self._finished:
            return []
        self._finished = True
        out = [self._tick(r) for r in self.replay.finish()]
        out.append(self.metrics())
        for h in self.health.values():
            if self.done and h.last_seen is not None:
                h.state = "done"
            out += self._status(h, self.bus_time, force=h.last_seen is not None)
        if self.faults:
            out.append(self._faults_publication(self.bus_time))
        return out


# -- MQTT ----------------------------------------------------------------------------
# -- the full car ([vehicle]) ------------------------------------------------------------
# The full car's run as its frames tell it, corner by corner: the telemetry's aggregator for a
# ``[vehicle]`` scenario (docs/vehicle.md s. 8).
#
# The quarter car's :class:`~netsusp_nodes.watch.telemetry.TelemetryState` replays the run
# through its stages; this one counts what the bus shows of each corner: its last
# PLANT_TRUTH (tick, suspension and tyre deflection x1, x2 [m]) and their running RMS, its
# samples sent (``SENSOR_SAMPLE_c_TX``) and delivered (``_RX``), its commands sent and delivered
# and the last delivered force [N]; and, as the quarter car's, each node's NODE_STATUS.  It
# publishes ``corners`` (QoS 0, at most every ``interval_s`` of bus time, and at the end) and
# ``status/<node>`` (QoS 1, on a change of state, else at most once a second).  Pure: frames
# in, publications out; no clock but the frames' time stamps.  Each frame is decoded with its
# corner's codec (:func:`~netsusp_nodes.base.scenario_codecs`, the run's keys: MACs checked).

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


class MqttPublisher:
    """Publish what it is offered to one broker, never holding up the offerer.

    :meth:`offer` (from any thread) puts a publication into a bounded queue, or counts it
    dropped when the queue is full.  :meth:`run` connects, publishes in order, and on any
    broker error counts the in-flight and queued publications dropped (stale for a live
    view), waits (``backoff_s``, doubling up to ``backoff_max_s``) and reconnects.  Every
    second it publishes its own counters on ``telemetry``.
    """

    def __init__(self, host: str, port: int, prefix: str, *, queue_size: int = 10000,
                 timeout_s: float = 2.0, backoff_s: float = 0.1,
                 backoff_max_s: float = 5.0) -> None:
        self.host, self.port, self.prefix = host, port, prefix.rstrip("/") + "/"
        self.timeout_s, self.backoff_s, self.backoff_max_s = timeout_s, backoff_s, backoff_max_s
        self.queue_size = queue_size
        self.counters: dict[str, Any] = {"published": 0, "dropped": 0, "reconnects": 0,
                                         "connected": False, "connects": 0,
                                         "queue_size": queue_size, "queue_high_water": 0}
        self._queue: asyncio.Queue[Publication] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing = self._last_try = False
        self._wake: asyncio.Event | None = None
        self._telemetry_at = 0.0

    def offer(self, pubs: Iterable[Publication]) -> None:
        """Queue ``pubs`` from any thread (dropped and counted when the queue is full)."""
        pubs = list(pubs)
        if pubs and self._loop is not None:
            self._loop.call_soon_threadsafe(self._put, pubs)

    def _put(self, pubs: list[Publication]) -> None:
        assert self._queue is not None
        for pub in pubs:
            try:
                self._queue.put_nowait(pub)
            except asyncio.QueueFull:
                self.counters["dropped"] += 1
        self.counters["queue_high_water"] = max(self.counters["queue_high_water"],
                                                self._queue.qsize())

    def snapshot(self) -> dict[str, Any]:
        return dict(self.counters)

    def _drop_queued(self) -> None:
        assert self._queue is not None
        while not self._queue.empty():
            self._queue.get_nowait()
            self.counters["dropped"] += 1

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Publish until :meth:`close` and the queue is empty (or cancelled)."""
        import aiomqtt

        self._loop, self._queue = asyncio.get_running_loop(), asyncio.Queue(self.queue_size)
        self._wake = asyncio.Event()
        if started is not None:
            started.set()
        delay, attempts = self.backoff_s, 0
        while True:
            if attempts:
                self.counters["reconnects"] += 1
            attempts += 1
            pending: Publication | None = None
            try:
                async with aiomqtt.Client(self.host, self.port, timeout=self.timeout_s) as client:
                    self.counters["connected"], self.counters["connects"] = True, (
                        self.counters["connects"] + 1)
                    delay = self.backoff_s
                    while True:
                        now = self._loop.time()
                        if now - self._telemetry_at >= 1.0:
                            self._telemetry_at = now
                            pending = Publication("telemetry", self.snapshot(), 1)
                            await self._publish(client, pending)
                        if self._queue.empty() and self._closing:
                            return
                        try:
                            pending = await asyncio.wait_for(self._queue.get(), 0.2)
                        except TimeoutError:
                            pending = None
                            continue
                        await self._publish(client, pending)
                        pending = None
            except (aiomqtt.MqttError, OSError) as exc:  # refused, reset, timed out
                log.warning("MQTT broker %s:%d: %s (reconnecting in %.1f s)", self.host,
                            self.port, exc, delay)
            self.counters["connected"] = False
            self.counters["dropped"] += pending is not None and pending.topic != "telemetry"
            self._drop_queued()
            if self._closing and self._last_try:
                return
            self._last_try = self._closing  # closing: one more try at once (the summary)
            if not self._closing:
                try:  # the backoff, cut short by close()
                    await asyncio.wait_for(self._wake.wait(), delay)
                except TimeoutError:
                    pass
            delay = min(2 * delay, self.backoff_max_s)

    async def _publish(self, client: Any, pub: Publication) -> None:
        await client.publish(self.prefix + pub.topic, json.dumps(pub.payload), qos=pub.qos,
                             retain=pub.retain, timeout=self.timeout_s)
        if pub.topic != "telemetry":
            self.counters["published"] += 1

    def close(self) -> None:
        """Finish: publish what is queued (while connected; if not, one more try to connect
        at once), then return from :meth:`run`.  Call it in :meth:`run`'s event loop."""
        self._closing = True
        if self._wake is not None:
            self._wake.set()


# -- the process ---------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from ..cli import add_node_arguments

    ap = OneLineParser(prog="netsusp-telemetry", description=__doc__.splitlines()[0])
    add_node_arguments(ap, run_dir=False)
    ap.add_argument("--follow", metavar="PATH", help="read a growing candump -L log (the "
                    "run's bus.log) instead of a bus")
    ap.add_argument("--once", action="store_true", help="with --follow: stop at the end of "
                    "the file (a finished run) instead of waiting for more")
    ap.add_argument("--mqtt", metavar="HOST[:PORT]", default="localhost:1883",
                    help="the MQTT broker (default localhost:1883)")
    ap.add_argument("--run-name", help="the <run> of the topics (default: the run folder's "
                    "name, else the scenario's)")
    ap.add_argument("--run-dir", help="the run folder: telemetry.json is written there, and "
                    "its metrics.json published as the summary at the end")
    ap.add_argument("--keys", metavar="FILE", help="the run's SecOC key file (CAN FD): verify "
                    "MACs as the receivers do; read when the first frame arrives")
    ap.add_argument("--queue-size", type=int, default=10000, help="publications held while "
                    "the broker is slow; beyond them they are dropped and counted")
    ap.add_argument("--no-passive", action="store_true", help="skip the passive suspension's "
                    "reference (its computation costs a run of the simulator)")
    return ap


def _summary(run_dir: Path | None, counters: dict[str, Any]) -> Publication:
    """``summary``: the run's metrics.json with the telemetry's counters, retained."""
    payload: dict[str, Any] = {}
    if run_dir is not None and (run_dir / "metrics.json").exists():
        try:
            payload = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            payload = {"error": f"metrics.json: {exc}"}
    else:
        payload = {"error": "no metrics.json (the run wrote no report)"}
    return Publication("summary", {**payload, "telemetry": counters}, 1, retain=True)


def _received(bus: can.BusABC, stop: threading.Event, *, follow: bool
              ) -> Iterator[can.Message]:
    """The frames of a bus: a followed log (:class:`~netsusp_nodes.watch.follow.FollowLogBus`,
    its ``done`` tied to ``stop``) to its end; a live bus until ``stop``."""
    while True:
        msg = bus.recv(0.1)
        if msg is None:
            if getattr(bus, "ended", False) or (stop.is_set() and not follow):
                return
            continue
        if stop.is_set() and not follow:
            return
        yield msg


def _read_frames(frames: Iterable[can.Message],
                 make_state: Callable[[], TelemetryState | CornerTelemetry],
                 offer: Callable[[Iterable[Publication]], None]
                 ) -> TelemetryState | CornerTelemetry | None:
    """The reader thread: frames -> aggregator -> the publisher's queue."""
    state: TelemetryState | CornerTelemetry | None = None
    for msg in frames:
        if state is None:
            state = make_state()  # after the first frame: the run's keys exist by then
        offer(state.on_frame(msg))
    if state is not None:
        offer(state.finish())
    return state


async def _serve(args: argparse.Namespace, scenario: Scenario, frames: Iterable[can.Message],
                 run_dir: Path | None, run_name: str, stop: threading.Event) -> int:
    host, port = parse_broker(args.mqtt)
    publisher = MqttPublisher(host, port, f"{TOPIC_ROOT}/{run_name}", queue_size=args.queue_size)
    started = asyncio.Event()
    task = asyncio.create_task(publisher.run(started))
    await started.wait()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)

    def make_state() -> TelemetryState | CornerTelemetry:
        if scenario.vehicle is not None:  # the full car: its four corners, frame by frame
            return CornerTelemetry(scenario, keys=args.keys)
        return TelemetryState(scenario, keys=args.keys, passive=not args.no_passive)

    state = await asyncio.to_thread(_read_frames, frames, make_state, publisher.offer)
    await asyncio.sleep(0)  # let the reader's last call_soon_threadsafe land
    publisher.offer([_summary(run_dir, publisher.snapshot())])
    await asyncio.sleep(0)
    publisher.close()
    try:
        await asyncio.wait_for(task, 10.0)  # a broker that is away costs at most this
    except TimeoutError:
        log.warning("MQTT broker %s:%d: gave up on what was still queued", host, port)
        publisher.counters["dropped"] += publisher._queue.qsize() if publisher._queue else 0
    counters = {**publisher.snapshot(), "broker": f"{host}:{port}",
                "topic_prefix": publisher.prefix,
                "frames": state.frames if state else 0, "ticks": state.ticks_total if state else 0}
    if run_dir is not None:
        write_json(run_dir / "telemetry.json", counters)
    log.info("telemetry: %s", counters)
    return 0


def _yield_to_the_nodes() -> None:
    """Run only when a CPU is otherwise idle (SCHED_IDLE; else nice 19): on a busy machine
    the telemetry falls behind -- it follows a file, so it catches up -- never the nodes."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            log.info("could not lower this process's priority")


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``netsusp-telemetry``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s telemetry  %(levelname)s %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)
    from ..cli import open_bus
    from ..host import die_with_parent
    from .follow import FollowLogBus

    try:
        parse_broker(args.mqtt)
        scenario = load_scenario(args.scenario)
    except NetsuspError as exc:
        print(f"netsusp-telemetry: error: {exc}", file=sys.stderr)
        return 2
    run_dir = Path(args.run_dir) if args.run_dir else None
    name = args.run_name or (run_dir.name if run_dir else None) or (
        Path(args.follow).resolve().parent.name if args.follow else scenario.name)
    die_with_parent()  # SIGTERM when the launcher dies, even by SIGKILL
    _yield_to_the_nodes()
    stop = threading.Event()  # SIGTERM/SIGINT: the run has ended (the launcher's stop)
    if args.follow and args.once:  # a finished log: the one reader of bus.log
        try:
            frames = buslog.read(args.follow)
        except (OSError, NetsuspError) as exc:
            print(f"netsusp-telemetry: error: --follow: {exc}", file=sys.stderr)
            return 2
        return asyncio.run(_serve(args, scenario, frames, run_dir, name, stop))
    try:
        bus = (FollowLogBus(args.follow, done=stop.is_set) if args.follow
               else open_bus(args, fd=scenario.frame_format is FrameFormat.FD))
    except BusError as exc:
        print(f"netsusp-telemetry: error: {exc}", file=sys.stderr)
        return 3
    try:
        return asyncio.run(_serve(args, scenario, _received(bus, stop, follow=bool(args.follow)),
                                  run_dir, name, stop))
    finally:
        bus.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
