"""Benchmark: the codec (cantools + E2E) per sample, per frame, and its share of a tick.

Figures are medians over ``repeats`` runs of ``number`` operations, in microseconds.
The tick figures set the codec against the work of a whole lockstep tick: the frames
one tick puts on the bus (each encoded by its sender and decoded by its receiver) and
the time of a tick of the four nodes in one process on python-can's virtual bus.
The SecOC rows time one CAN FD ACTUATOR_CMD encoded and decoded with and without
authentication (AES-CMAC/32 with ``cryptography``: the sender signs SECOC_MAC and
SECOC_HOP_MAC, the plant verifies both), the injector's check of one ACTUATOR_CMD_TX (the
hop MAC and the freshness), and the MAC alone.

    .venv/bin/python -m benchmarks.bench_protocol
"""

from __future__ import annotations

import dataclasses
import itertools
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import netsusp_dbc
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    FaultChannel,
    FaultStats,
    PlantTruth,
    SensorSample,
    SyncRecord,
)
from netsusp_core.protocol.secoc import Authenticator
from netsusp_core.scenario import load_scenario
from netsusp_nodes.assembly import SampleAssembler
from netsusp_nodes.keyfile import KeyRing, Security

__all__ = ["run"]

ROOT = Path(__file__).resolve().parent.parent
_X = (0.01234, -0.00321, 0.5, -1.25)


def _median_us(fn: Callable[[int], None], repeats: int, number: int) -> float:
    fn(min(number, 50))  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(number)
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(runs)


def _tick_records(k: int) -> list[object]:
    """What one lockstep tick sends (the forwarded sample and command counted again below;
    the 100 ms heartbeats not)."""
    return [SyncRecord(k, 100_000), PlantTruth(k, _X, 0.3), SensorSample(k, _X, 0.3),
            ActuatorCommand(k, 12.5), FaultStats(FaultChannel.SENSOR_TO_CONTROLLER),
            FaultStats(FaultChannel.CONTROLLER_TO_ACTUATOR)]


def _codec_figures(repeats: int, number: int) -> dict[str, float]:
    sender = Codec()
    samples = [sender.encode(SensorSample(k, _X, 0.3)) for k in range(15)]
    stream = itertools.cycle(samples)  # an unbroken counter sequence: every check is OK
    receiver, assembler = Codec(), SampleAssembler(SensorSample)

    def encode(n: int) -> None:
        for k in range(n):
            sender.encode(SensorSample(k, _X, 0.3))

    def decode(n: int) -> None:
        for _ in range(n):
            for frame in next(stream):
                assembler.add_result(receiver.decode(frame))

    cmd = sender.encode(ActuatorCommand(1, 12.5))[0]

    def encode_cmd(n: int) -> None:
        for k in range(n):
            sender.encode(ActuatorCommand(k, 12.5))

    def decode_cmd(n: int) -> None:
        for _ in range(n):
            receiver.decode(cmd, check=False)

    out: dict[str, float] = {}
    for fmt in ("classic", "fd"):
        dbc = netsusp_dbc.path(fmt)
        tick_sender, tick_receiver = Codec(dbc), Codec(dbc)

        def tick(n: int, tx: Codec = tick_sender, rx: Codec = tick_receiver) -> None:
            for k in range(n):
                frames = [f for r in _tick_records(k) for f in tx.encode(r)]  # type: ignore[arg-type]
                frames += [f for f in map(tx.forward, frames) if f is not None]
                for f in frames:
                    rx.decode(f)

        count = [f for r in _tick_records(0) for f in tick_sender.encode(r)]  # type: ignore[arg-type]
        count += [f for f in map(tick_sender.forward, count) if f is not None]
        out[f"frames of one lockstep tick, {fmt} (forwarded ones twice)"] = float(len(count))
        out[f"codec work of one lockstep tick, {fmt}, every frame encoded and decoded once [us]"] = (
            _median_us(tick, repeats, max(1, number // 10)))
    return out | {
        "encode + protect, one SensorSample (3 frames) [us]": _median_us(encode, repeats, number),
        "decode + check + assemble, one SensorSample [us]": _median_us(decode, repeats, number),
        "encode + protect, one ACTUATOR_CMD [us]": _median_us(encode_cmd, repeats, number),
        "decode + check, one ACTUATOR_CMD [us]": _median_us(decode_cmd, repeats, number),
    }


def _secoc_figures(repeats: int, number: int) -> dict[str, float]:
    """One CAN FD ACTUATOR_CMD: encode (sign both tags) and decode (verify both, freshness
    checked) with and without authentication, the injector's decode of one ACTUATOR_CMD_TX
    (hop MAC and freshness), and the truncated AES-CMAC of one frame alone."""
    fd = netsusp_dbc.path("fd")
    keys = {n: bytes([i]) * 16 for i, n in enumerate(("plant", "sensor", "controller",
                                                       "injector"))}  # made up
    secure = {n: Security(KeyRing.for_node(1, keys, n), n) for n in ("plant", "controller",
                                                                   "injector")}
    out: dict[str, float] = {}
    for label, sec in (("unauthenticated", None), ("authenticated", secure)):
        sender = Codec(fd, sec["controller"] if sec else None)
        frames = [sender.encode(ActuatorCommand(k, 12.5), identity="rx")[0]
                  for k in range(repeats * number + min(number, 50))]
        stream = iter(frames)  # each frame once: fresh for the anti-replay window
        receiver = Codec(fd, sec["plant"] if sec else None)

        def encode(n: int, codec: Codec = sender) -> None:
            for k in range(n):
                codec.encode(ActuatorCommand(k, 12.5))

        def decode(n: int, codec: Codec = receiver, frames: object = stream) -> None:
            for _ in range(n):
                result = codec.decode(next(frames))  # type: ignore[call-overload]
                assert result.ok, result.detail

        out[f"encode, one CAN FD ACTUATOR_CMD, {label} [us]"] = _median_us(encode, repeats,
                                                                           number)
        out[f"decode + check, one CAN FD ACTUATOR_CMD, {label} [us]"] = _median_us(
            decode, repeats, number)
    signer = Codec(fd, secure["controller"])
    tx_frames = iter([signer.encode(ActuatorCommand(k, 12.5))[0]
                      for k in range(repeats * number + min(number, 50))])
    injector = Codec(fd, secure["injector"])

    def forward_check(n: int) -> None:
        for _ in range(n):
            result = injector.decode(next(tx_frames))
            assert result.ok and result.authenticated, result.detail

    out["decode + hop MAC check, one CAN FD ACTUATOR_CMD_TX at the injector [us]"] = (
        _median_us(forward_check, repeats, number))
    mac, pdu = Authenticator(keys["controller"]), bytes(8)

    def sign(n: int) -> None:
        for k in range(n):
            mac.mac(0x021, pdu, 1, k)

    out["AES-CMAC/32 of one 16-byte frame alone (cryptography) [us]"] = _median_us(
        sign, repeats, number)
    for what in ("encode", "decode + check"):
        out[f"SecOC cost per frame, {what} [us]"] = (
            out[f"{what}, one CAN FD ACTUATOR_CMD, authenticated [us]"]
            - out[f"{what}, one CAN FD ACTUATOR_CMD, unauthenticated [us]"])
    return out


def _tick_figures(repeats: int) -> dict[str, float]:
    from netsusp_nodes.clocks import LockstepClock, Schedule
    from netsusp_nodes.run.network import run_in_process

    scenario = load_scenario(ROOT / "scenarios" / "table2_a.toml")
    scenario = dataclasses.replace(scenario, duration_s=10.0)
    runs: list[float] = []
    cpu: dict[str, list[float]] = {}
    for _ in range(max(1, repeats // 2)):  # the plant's own measure: first to last tick
        run = run_in_process(scenario, clock=lambda sc: LockstepClock(Schedule.of(sc), cpu_fn=time.thread_time))
        runs.append(run.reports["plant"].tick_loop_s / scenario.n_ticks * 1e6)  # type: ignore[attr-defined]
        for name, report in run.reports.items():  # each node's own thread
            cpu.setdefault(name, []).append(report.timing.cpu_per_tick_median_us)
    out = {"lockstep tick, 4 nodes in one process on the virtual bus [us]":
           statistics.median(runs)}
    for name, values in cpu.items():
        out[f"CPU per tick, {name}'s thread, in one process (median) [us]"] = statistics.median(
            values)
    return out


def run(repeats: int = 7, number: int = 2000) -> dict[str, float]:
    """Codec figures and, in the same run, the lockstep tick they are part of."""
    out = _codec_figures(repeats, number)
    out |= _secoc_figures(repeats, number)
    out |= _tick_figures(repeats)
    codec = out["codec work of one lockstep tick, classic, every frame encoded and decoded once"
                " [us]"]
    tick = out["lockstep tick, 4 nodes in one process on the virtual bus [us]"]
    out["codec share of the in-process lockstep tick [%]"] = 100.0 * codec / tick
    return out


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key}: {value:.2f}")
