"""The recorded bus as a log: its frames, how they decode, frames per tick and bus load,
and the frames the recorder lost.

Every time in a log is a receive time stamp of the launcher's recorder (the kernel's, on
SocketCAN and udp_multicast alike), so all of them are on one clock.  What the frames
say about the run -- the buffers' releases, deadline misses, per-message latencies --
is the replay's (:mod:`netsusp_nodes.watch.replay`).

:func:`read` is the one reader of a finished bus.log (the report, the telemetry's
``--once``, the tests); :class:`~netsusp_nodes.watch.follow.FollowLogBus` follows a
growing one with the same parser.  :class:`LogDecoder` is how every reader of a log
decodes a frame.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import can

from netsusp_core.canbus.frames import frame_time_s
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    DecodeResult,
    Identity,
    SamplePart,
    SyncRecord,
)
from netsusp_core.scenario import FrameFormat, Scenario

from ..keyfile import KeyRing, Security, read_key_file
from .follow import FollowLogBus

__all__ = ["read", "LogDecoder", "frames_per_tick", "missing_frames", "BusLoad", "bus_load",
           "run_codec", "run_security"]


def run_codec(scenario: Scenario, keys: str | None) -> Codec:
    """The codec a listener reads a run with (the report, the telemetry): with the run's
    key file it verifies every MAC as a receiver does, so that frames someone else sent
    (forged SYNCs ...) do not enter the figures.  No key file (None, "none") or classic
    frames: E2E checks only."""
    return Codec(scenario.dbc_path, run_security(scenario, keys))


def run_security(scenario: Scenario, keys: str | None) -> Security | None:
    """A listener's keys from the run's key file (:func:`run_codec`); None: E2E only."""
    if not keys or keys == "none" or scenario.frame_format is not FrameFormat.FD:
        return None
    trip, all_keys, _ = read_key_file(keys)
    return Security(KeyRing(trip, all_keys), "plant")


def read(path: str | Path) -> list[can.Message]:
    """The frames of a finished candump -L log, in order.

    The parser is :class:`~netsusp_nodes.watch.follow.FollowLogBus`'s (python-can's
    candump -L reader, one line at a time): a line it cannot parse raises
    :class:`~netsusp_nodes.watch.follow.FollowError` naming the file and line; a half
    line at the end (a writer killed mid-line) is dropped with a warning.  A missing file
    raises FileNotFoundError.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such bus log")
    with FollowLogBus(path, done=lambda: True) as bus:
        return list(bus)


class LogDecoder:
    """The codec as every reader of a log uses it: ``check=False`` (CRC, layout and, with
    keys, MACs; no sequence state, which belongs to each receiver) and the 16-bit stamps
    unwrapped against the newest SYNC's tick (:func:`~netsusp_core.protocol.unwrap_stamp`).
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        #: The newest SYNC's tick.
        self.reference = 0

    def __call__(self, msg: can.Message) -> tuple[DecodeResult, int | None]:
        """The frame's decoding and its record's stamp (SYNC: its tick; None for records
        without one, and for rejected frames)."""
        result = self.codec.decode(msg, check=False, reference_tick=self.reference)
        rec = result.record
        if isinstance(rec, SyncRecord):
            self.reference = rec.tick
            return result, rec.tick
        return result, rec.stamp if isinstance(rec, SamplePart | ActuatorCommand) else None


def frames_per_tick(frames: list[can.Message], ticks: int) -> dict[str, float]:
    """Frames per tick on each bus (by the channel the recorder wrote), all frames counted."""
    count: dict[str, int] = defaultdict(int)
    for f in frames:
        count[str(f.channel)] += 1
    return {channel: n / max(1, ticks) for channel, n in sorted(count.items())}


def missing_frames(frames: list[can.Message], codec: Codec) -> dict[str, int]:
    """Per DBC message sent by its originator once a tick (SYNC, PLANT_TRUTH*, every
    ``*_TX``): the ticks between its first and last frame in the log that have no frame.

    Those frames were on the bus (nothing between the sender and the recorder drops
    them: the fault injector acts on the ``*_RX`` copies only), so a gap is a frame the
    recorder lost -- its socket's receive queue overflowed under load.  A complete log
    gives an empty dict.
    """
    seen: dict[str, set[int]] = defaultdict(set)
    decode = LogDecoder(codec)
    for f in frames:
        result, stamp = decode(f)
        if stamp is not None and result.message is not None and (
                result.identity is not Identity.RX):
            seen[result.message].add(stamp)
    gaps = {n: max(s) - min(s) + 1 - len(s) for n, s in seen.items()}
    return {n: g for n, g in sorted(gaps.items()) if g > 0}


@dataclass(frozen=True)
class BusLoad:
    """One bus as recorded: frames, their worst-case transmission time at a bit rate."""

    frames: int
    #: First to last frame [s] (bus time, the recorder's stamps).
    span_s: float
    frames_per_tick: float
    #: Worst-case bus time of all the recorded frames [s] (``frame_time_s``).
    busy_s: float
    ticks: int
    bitrate: float
    data_bitrate: float | None

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.span_s if self.span_s > 0 else float("nan")

    def percent_at_period(self, period_s: float) -> float:
        """Bus time used at one tick per ``period_s`` [%] (the scenario's realtime rate)."""
        return 100.0 * self.busy_s / max(1, self.ticks) / period_s

    @property
    def percent_as_run(self) -> float:
        """Bus time used over the recorded span [%] (at the rate the run went)."""
        return 100.0 * self.busy_s / self.span_s if self.span_s > 0 else float("nan")


def bus_load(frames: list[can.Message], ticks: int, bitrate: float,
             data_bitrate: float | None) -> dict[str, BusLoad]:
    """Per recorded bus: frame count, span, frames per tick and worst-case bus time per
    tick at ``bitrate`` (CAN FD data phase at ``data_bitrate``), each frame by its own
    length and flags (:func:`netsusp_core.canbus.load.frame_time_s`)."""
    by_bus: dict[str, list[can.Message]] = defaultdict(list)
    for f in frames:
        by_bus[str(f.channel)].append(f)
    out = {}
    for bus, fs in sorted(by_bus.items()):
        busy = sum(frame_time_s(len(f.data), bitrate, data_bitrate if f.is_fd else None,
                                fd=bool(f.is_fd), bitrate_switch=bool(f.bitrate_switch))
                   for f in fs)
        span = float(fs[-1].timestamp - fs[0].timestamp)
        out[bus] = BusLoad(len(fs), span, len(fs) / max(1, ticks), busy, ticks, bitrate,
                           data_bitrate)
    return out
