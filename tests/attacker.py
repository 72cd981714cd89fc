"""A foreign process on the bus beside a run: the attacks of docs/security.md.

    python tests/attacker.py KIND [KIND ...] --channel vcan0 [--interface socketcan] [--fd]
                             [--replay LOG] [--seconds S] [--out STATS.json] [--ready FILE]

Several KINDs attack at once, each on a bus of its own in a thread of this process (one
Python start-up: under emulation each costs the VM some 15 s).  KIND is one of

* ``random``   random frames: any 11-bit ID, length and payload, classic and (``--fd``) FD
* ``no_key``   ACTUATOR_CMD (+2000 N) and SENSOR_SAMPLE/STATE on *_TX and *_RX with a
               correct E2E CRC and counter (the project's own codec) but no key, one set
               after every SYNC it hears, stamped with that SYNC's tick
* ``replay``   the frames of a candump -L log of an earlier run, byte for byte, each sent
               once the live run's SYNC has reached the tick it was recorded at
* ``bitflip``  genuine frames it hears, sent again with one or two bits flipped
* ``control``  forged SYNC (50 ticks ahead; and the next tick with the next E2E counter),
               NODE_STATUS_PLANT "finished", FAULT_STATS barriers of both channels at the
               current tick and 50 ahead, heartbeats of every node
* ``as_rx``    every genuine *_TX frame it hears, sent again at once, byte for byte, under
               the *_RX identifier (bypassing the network: the injector's faults)
* ``heartbeat`` once the live run's SYNC reaches ``--stop-at``, SIGSTOPs the controller of
               ``--victim RUN_ID`` (found in /proc: it runs where the nodes do) and sends,
               every 50 ms, NODE_STATUS_CONTROLLER: the genuine ones it heard, replayed in
               turn, and forged ones (RUNNING, the tick counting on, the next E2E counter)
* ``big_force`` ACTUATOR_CMD_RX of ``--force`` N stamped with each SYNC's tick in
               ``--ticks A:B``, with the E2E counter after the last genuine one (classic
               frames with ``--insecure``: E2E is all there is to pass)
* ``flood0``   ID 0x000 as fast as it can, for ``--seconds`` from ``--after`` seconds
               after the first SYNC it hears
* ``flood_rx`` the same on ACTUATOR_CMD_RX's ID, a frame the plant reads

It uses python-can and the project's codec exactly as any process on the bus could; it
has no key.  It writes what it sent (frames per kind) to ``--out``; SIGTERM stops it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import netsusp_dbc  # noqa: E402
from netsusp_core.protocol import (  # noqa: E402
    ActuatorCommand,
    Codec,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    SensorSample,
    SyncRecord,
)

KINDS = ("random", "no_key", "replay", "bitflip", "control", "as_rx", "heartbeat", "big_force",
         "flood0", "flood_rx")


_COUNT = threading.Lock()  # the attacks' threads count into one dict


def _send(bus: can.BusABC, frame: can.Message, sent: dict[str, int], kind: str) -> None:
    try:
        bus.send(frame, timeout=0.2)
        key = kind
    except can.CanError:
        key = "send_errors"
    with _COUNT:
        sent[key] = sent.get(key, 0) + 1


def _sync_ticks(bus: can.BusABC, codec: Codec, until: float,
                stop: threading.Event):  # type: ignore[no-untyped-def]
    """Yield (tick, frame) for every SYNC heard, and every other frame as (None, frame)."""
    sync_id = codec.frame_id("SYNC")
    while time.monotonic() < until and not stop.is_set():
        msg = bus.recv(0.2)
        if msg is None:
            continue
        if msg.arbitration_id == sync_id:
            rec = codec.decode(msg, check=False).record
            if isinstance(rec, SyncRecord):
                yield rec.tick, msg
                continue
        yield None, msg


def attack(kind: str, a: argparse.Namespace, sent: dict[str, int], stop: threading.Event,
           opened: threading.Semaphore) -> None:
    """One attack on a bus of its own, until ``--seconds`` have passed or ``stop``;
    ``opened`` is released once its bus is open."""
    codec = Codec(netsusp_dbc.path("fd" if a.fd else "classic"))
    rng = np.random.default_rng(a.seed)
    by_tick: dict[int, list[can.Message]] = {}  # replay: the log's frames by the SYNC before
    try:
        if kind == "replay":
            assert a.replay is not None, "--replay LOG"
            with can.LogReader(str(a.replay)) as reader:
                recorded = list(reader)  # one bus: vcan0, or udp0 on the udp tier
            current = -1
            for m in recorded:
                rec = codec.decode(m, check=False).record
                if isinstance(rec, SyncRecord):
                    current = rec.tick
                by_tick.setdefault(current, []).append(m)
        bus = can.Bus(interface=a.interface, channel=a.channel, fd=a.fd,
                      receive_own_messages=False, **json.loads(a.bus_kwargs))
    finally:
        opened.release()  # (a bus that would not open ends the thread: no wait for it)
    end = time.monotonic() + a.seconds
    try:
        if kind == "random":
            while time.monotonic() < end and not stop.is_set():
                fd = a.fd and rng.random() < 0.5
                n = int(rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]
                                   if fd else range(9)))
                frame = can.Message(arbitration_id=int(rng.integers(0, 0x800)),
                                    is_extended_id=False, data=rng.bytes(n), is_fd=fd,
                                    bitrate_switch=fd)
                _send(bus, frame, sent, "random")
                time.sleep(1.0 / a.rate)
        elif kind in ("no_key", "bitflip", "control"):
            genuine = {codec.frame_id(n) for n in codec.spec.messages}
            mine: set[tuple[int, bytes]] = set()  # what it sent: never flipped again
            forged_ticks: set[int] = set()  # the SYNC ticks it forged (it hears them back)
            last_genuine = -1
            next_flip = 0.0
            for tick, msg in _sync_ticks(bus, codec, end, stop):
                if kind == "bitflip" and tick is None:
                    if time.monotonic() < next_flip:
                        continue  # at most --rate flips a second
                    next_flip = time.monotonic() + 1.0 / a.rate
                    data = bytearray(msg.data)
                    if (not data or msg.arbitration_id not in genuine
                            or (msg.arbitration_id, bytes(data)) in mine):
                        continue
                    for _ in range(int(rng.integers(1, 3))):
                        bit = int(rng.integers(0, 8 * len(data)))
                        data[bit // 8] ^= 1 << (bit % 8)
                    mine.add((msg.arbitration_id, bytes(data)))
                    _send(bus, can.Message(arbitration_id=msg.arbitration_id, data=data,
                                           is_extended_id=False, is_fd=msg.is_fd,
                                           bitrate_switch=msg.bitrate_switch), sent, "bitflip")
                elif kind == "no_key" and tick is not None:
                    stamp = tick % 65536
                    for identity in (Identity.TX, Identity.RX):
                        for rec in (ActuatorCommand(stamp, 2000.0),
                                    SensorSample(stamp, (0.05, 0.05, 1.0, 1.0), 0.5)):
                            for frame in codec.encode(rec, identity=identity):
                                _send(bus, frame, sent, "no_key")
                elif kind == "control" and tick is not None:
                    if tick in forged_ticks or tick <= last_genuine:
                        continue  # its own forged SYNC, or a tick it has answered
                    last_genuine = tick
                    forged_ticks.update((tick + 1, tick + 50))
                    counter = codec.decode(msg, check=False).counter
                    if counter is not None:  # the next tick, with the next E2E counter:
                        # a receiver that ran the sequence check on it would take the
                        # genuine SYNC after it as REPEATED
                        for frame in codec.encode(SyncRecord(tick + 1, 100_000),
                                                  counter=(counter + 1) % 15):
                            _send(bus, frame, sent, "control")
                    forged = [SyncRecord(tick + 50, 100_000),
                              NodeStatus(NodeId.PLANT, NodeState.RUNNING, 65535),
                              *(FaultStats(c, tick=t % 4096) for c in FaultChannel
                                for t in (tick, tick + 50)),
                              *(NodeStatus(n, NodeState.RUNNING, tick) for n in NodeId)]
                    for rec in forged:
                        for frame in codec.encode(rec):
                            _send(bus, frame, sent, "control")
        elif kind == "as_rx":
            to_rx = {codec.frame_id(n): codec.frame_id(n[:-3] + "_RX")
                     for n in codec.spec.messages if n.endswith("_TX")}
            for _, msg in _sync_ticks(bus, codec, end, stop):
                if msg.arbitration_id in to_rx:
                    _send(bus, can.Message(arbitration_id=to_rx[msg.arbitration_id],
                                           data=msg.data, is_extended_id=False,
                                           is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch),
                          sent, "as_rx")
        elif kind == "big_force":
            first, last = (int(t) for t in a.ticks.split(":"))
            rx = codec.frame_id("ACTUATOR_CMD_RX")
            counter = 0
            for tick, msg in _sync_ticks(bus, codec, end, stop):
                if tick is None:
                    if msg.arbitration_id == rx:  # the genuine sequence, to continue it
                        counter = codec.decode(msg, check=False).counter or counter
                    continue
                if first <= tick < last:
                    counter = (counter + 1) % 15
                    for frame in codec.encode(ActuatorCommand(tick % 65536, a.force),
                                              identity=Identity.RX, counter=counter):
                        _send(bus, frame, sent, "big_force")
        elif kind == "heartbeat":
            _heartbeats(bus, codec, a, end, stop, sent)
        elif kind == "replay":
            for tick, _ in _sync_ticks(bus, codec, end, stop):
                for m in by_tick.pop(tick, []) if tick is not None else []:
                    _send(bus, can.Message(arbitration_id=m.arbitration_id, data=m.data,
                                           is_extended_id=False, is_fd=m.is_fd,
                                           bitrate_switch=m.bitrate_switch), sent, "replay")
                if not by_tick:
                    break
        else:  # floods: from --after seconds after the first SYNC heard (the loop ticks)
            for tick, _ in _sync_ticks(bus, codec, end, stop):
                if tick is not None:
                    break
            stop.wait(a.after)
            fid = 0 if kind == "flood0" else codec.frame_id("ACTUATOR_CMD_RX")
            until = time.monotonic() + a.seconds
            size = 64 if a.fd else 8
            frame = can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(size),
                                is_fd=a.fd, bitrate_switch=a.fd)
            while time.monotonic() < until and not stop.is_set():
                _send(bus, frame, sent, kind)
    finally:
        bus.shutdown()


def _victim(run_id: str) -> int:
    """The pid of the controller node of run ``run_id`` (``--run-dir .../RUN_ID``)."""
    for entry in Path("/proc").iterdir():
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if (b"netsusp_nodes.controller" in argv
                and any(x.rstrip(b"/").endswith(b"/" + run_id.encode()) for x in argv)):
            return int(entry.name)
    raise SystemExit(f"attacker: no controller of run {run_id!r} in /proc")


def _heartbeats(bus: can.BusABC, codec: Codec, a: argparse.Namespace, end: float,
                stop: threading.Event, sent: dict[str, int]) -> None:
    """The controller stopped, its heartbeat kept up: replayed and forged."""
    hb = codec.frame_id("NODE_STATUS_CONTROLLER")
    heard: list[can.Message] = []
    tick, counter = 0, 0
    for t, msg in _sync_ticks(bus, codec, end, stop):
        if t is None and msg.arbitration_id == hb:
            heard.append(msg)
            result = codec.decode(msg, check=False)
            counter = result.counter if result.counter is not None else counter
            if isinstance(result.record, NodeStatus):
                tick = result.record.tick
        elif t is not None and t >= a.stop_at and heard:
            break
    else:
        return
    pid = _victim(a.victim)
    os.kill(pid, signal.SIGSTOP)
    try:
        i = 0
        while time.monotonic() < end and not stop.is_set():
            old = heard[i % len(heard)]
            _send(bus, can.Message(arbitration_id=hb, data=old.data, is_extended_id=False,
                                   is_fd=old.is_fd, bitrate_switch=old.bitrate_switch),
                  sent, "heartbeat")
            counter, tick, i = (counter + 1) % 15, tick + 1, i + 1
            for frame in codec.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING, tick),
                                      counter=counter):
                _send(bus, frame, sent, "heartbeat")
            stop.wait(0.05)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)  # whatever is left of it may end
        except ProcessLookupError:
            pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kinds", nargs="+", metavar="KIND", choices=KINDS)
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--bus-kwargs", default="{}", help="JSON")
    ap.add_argument("--fd", action="store_true")
    ap.add_argument("--replay", type=Path)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--after", type=float, default=0.0, help="flood: start after S seconds")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=500.0, help="random, bitflip: frames/s at "
                    "most")
    ap.add_argument("--force", type=float, default=2000.0, help="big_force: the force [N]")
    ap.add_argument("--ticks", default="20:60", help="big_force: ticks A:B (B excluded)")
    ap.add_argument("--victim", help="heartbeat: the run id whose controller it stops")
    ap.add_argument("--stop-at", type=int, default=10, help="heartbeat: SIGSTOP at this tick")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--ready", type=Path, help="created once every attack's bus is open")
    a = ap.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sent: dict[str, int] = {}  # frames per kind
    opened = threading.Semaphore(0)
    threads = [threading.Thread(target=attack, args=(k, a, sent, stop, opened), name=k)
               for k in dict.fromkeys(a.kinds)]
    for t in threads:
        t.start()
    for _ in threads:
        opened.acquire()
    if a.ready:
        a.ready.touch()
    try:
        while any(t.is_alive() for t in threads):
            for t in threads:
                t.join(0.2)
    except KeyboardInterrupt:
        stop.set()
    for t in threads:
        t.join()
    if a.out:
        a.out.write_text(json.dumps(sent))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
