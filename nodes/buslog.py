"""What the recorded bus says: frames per tick on each bus, and per message the time
from its release to its appearance on the bus (realtime runs).

Every time here is a receive time stamp of the launcher's recorder (the kernel's, on
SocketCAN and udp_multicast alike), so all of them are on one clock.  Release events:

=====================  ===============================================================
message                released at
=====================  ===============================================================
SYNC, PLANT_TRUTH*     the plant's tick k: ``t0 + k T``, t0 = min over k of ``t(SYNC(k)) - k T``
SENSOR_*_TX, ROAD_TX   the last PLANT_TRUTH frame of sample k on the bus
ACTUATOR_CMD_TX        ``t(SYNC(k)) + T/2``, the controller's gate
any *_RX               its *_TX twin: the network's hold, injected delay and jitter included
=====================  ===============================================================

The plant's schedule t0 is not on the bus; anchoring it at SYNC(0) would make every later
frame look early when SYNC(0) itself was late (a start-up stall).  The earliest SYNC
against the schedule is the tightest anchor no frame precedes: SYNC's minimum latency
is 0 by construction, so its figures are lower bounds by the best case (on these buses,
tens of microseconds).

These are the latencies docs/protocol.md sets against the worst-case response times of
the message set (:mod:`netsusp_core.protocol.timing`).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import can
import numpy as np

from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    Identity,
    PlantTruth,
    SamplePart,
    SyncRecord,
    unwrap_stamp,
)

__all__ = ["read", "frames_per_tick", "message_latencies", "missing_frames"]


def read(path: Path) -> list[can.Message]:
    """The frames of a candump -L log (python-can's reader), in order."""
    with can.LogReader(str(path)) as reader:
        return list(reader)


def frames_per_tick(frames: list[can.Message], ticks: int) -> dict[str, float]:
    """Frames per tick on each bus (by the channel the recorder wrote), all frames counted."""
    count: dict[str, int] = defaultdict(int)
    for f in frames:
        count[str(f.channel)] += 1
    return {channel: n / max(1, ticks) for channel, n in sorted(count.items())}


def _stats(samples_s: list[float]) -> dict[str, float]:
    ms = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "count": len(ms)}


def message_latencies(frames: list[can.Message], codec: Codec,
                      period_s: float) -> dict[str, dict[str, float]]:
    """Per DBC message: median, p99 and max [ms] of the time from its release (above)."""
    tick_of: dict[str, dict[int, float]] = defaultdict(dict)  # message -> stamp -> time
    order = []
    last_sync = 0
    truth_last = codec.messages(PlantTruth)[-1]
    for f in frames:
        result = codec.decode(f, check=False)  # stamps mod 2**16, SYNC's tick in full
        rec = result.record
        if rec is None or result.message is None:
            continue
        if isinstance(rec, SyncRecord):
            stamp, last_sync = rec.tick, rec.tick
        elif isinstance(rec, SamplePart | ActuatorCommand):
            stamp = unwrap_stamp(rec.stamp, last_sync)
        else:
            continue
        # first arrival of each (message, stamp): duplicates are the network's
        tick_of[result.message].setdefault(stamp, float(f.timestamp))
        order.append((result.message, stamp, float(f.timestamp), result.identity))
    sync = tick_of.get("SYNC", {})
    if 0 not in sync:
        return {}
    t0 = min(t - k * period_s for k, t in sync.items())  # see the module docstring
    out: dict[str, list[float]] = defaultdict(list)
    for name, stamp, t, identity in order:
        if tick_of[name].get(stamp) != t:
            continue  # a duplicate
        release: float | None
        twin = codec.spec.partner(codec.spec.message(name))
        if name == "SYNC" or name.startswith("PLANT_TRUTH"):
            release = t0 + stamp * period_s
        elif identity is Identity.RX and twin is not None:
            release = tick_of[twin.name].get(stamp)
        elif name.startswith("ACTUATOR_CMD"):
            release = sync[stamp] + period_s / 2 if stamp in sync else None
        else:  # the sensor's TX frames
            release = tick_of[truth_last].get(stamp)
        if release is not None:
            out[name].append(t - release)
    return {name: _stats(v) for name, v in sorted(out.items()) if v}


def missing_frames(frames: list[can.Message], codec: Codec) -> dict[str, int]:
    """Per DBC message sent by its originator once a tick (SYNC, PLANT_TRUTH*, every
    ``*_TX``): the ticks between its first and last frame in the log that have no frame.

    Those frames were on the bus (nothing between the sender and the recorder drops
    them: the fault injector acts on the ``*_RX`` copies only), so a gap is a frame the
    recorder lost -- its socket's receive queue overflowed under load.  A complete log
    gives an empty dict.
    """
    seen: dict[str, set[int]] = defaultdict(set)
    last_sync = 0
    for f in frames:
        result = codec.decode(f, check=False)
        rec, name = result.record, result.message
        if rec is None or name is None:
            continue
        if isinstance(rec, SyncRecord):
            last_sync = rec.tick
            seen[name].add(rec.tick)
        elif isinstance(rec, SamplePart | ActuatorCommand) and (
                result.identity is not Identity.RX):
            seen[name].add(unwrap_stamp(rec.stamp, last_sync))
    gaps = {n: max(s) - min(s) + 1 - len(s) for n, s in seen.items()}
    return {n: g for n, g in sorted(gaps.items()) if g > 0}
