"""Benchmark: encode + protect and decode + check of one SENSOR_STATE sample.

One sample is two frames (SENSOR_STATE_A and _B). "cantools" uses cantools'
own ``Message.encode``/``decode`` behind the codec; "fast" uses the path
generated from the DBC at load time. Both produce identical frames. Figures are
medians over ``repeats`` runs of ``number`` samples, in microseconds per sample.

    .venv/bin/python -m benchmarks.bench_protocol
"""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable

import can

from netsusp_core.protocol import Codec, SampleAssembler, SensorState
from netsusp_core.protocol.fastpath import compile_message

__all__ = ["run"]

_X = (0.01234, -0.00321, 0.5, -1.25)


def _median_us(fn: Callable[[int], None], repeats: int, number: int) -> float:
    fn(min(number, 50))  # warm-up
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(number)
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(runs)


def _encoder(codec: Codec) -> Callable[[int], None]:
    def encode(n: int) -> None:
        enc = codec.encode
        for k in range(n):
            enc(SensorState(k, _X))

    return encode


def _decoder(codec: Codec, assemble: bool) -> Callable[[int], None]:
    # 15 consecutive samples: replaying them in a loop is an unbroken counter
    # sequence (0..14, 0..), so every check returns OK.
    sender = Codec(fast=True)
    samples: list[tuple[can.Message, ...]] = [sender.encode(SensorState(k, _X)) for k in range(15)]
    assembler = SampleAssembler()
    stream = itertools.cycle(samples)  # persists across calls: the sequence never breaks

    def decode(n: int) -> None:
        dec = codec.decode
        for _ in range(n):
            a, b = next(stream)
            ra, rb = dec(a), dec(b)
            if not (ra.ok and rb.ok):
                raise RuntimeError(f"benchmark frames rejected: {ra.detail} {rb.detail}")
            if assemble:
                assembler.add_result(ra)
                if assembler.add_result(rb) is None:
                    raise RuntimeError("benchmark sample not assembled")

    return decode


_VALUES = {"E2E_CRC": 0, "E2E_COUNTER": 0, "STAMP": 1, "X1_SUSP_DEFL": 0.01, "X2_TYRE_DEFL": -0.02}


def _raw(codec: Codec, what: str) -> Callable[[int], None]:
    """Bare signal-level encode or decode of one SENSOR_STATE_A frame (no E2E, no records)."""
    msg = codec.spec.db.get_message_by_name("SENSOR_STATE_A_TX")
    fast = compile_message(codec.spec.message("SENSOR_STATE_A_TX"), codec.spec.db)
    data = fast.encode(_VALUES)

    def cantools_encode(n: int) -> None:
        for _ in range(n):
            msg.encode(_VALUES, scaling=True, strict=True)

    def cantools_decode(n: int) -> None:
        for _ in range(n):
            msg.decode(data, decode_choices=False)

    def fast_encode(n: int) -> None:
        for _ in range(n):
            fast.encode(_VALUES)

    def fast_decode(n: int) -> None:
        for _ in range(n):
            fast.decode(data)

    funcs: dict[str, Callable[[int], None]] = {
        "cantools_encode": cantools_encode,
        "cantools_decode": cantools_decode,
        "fast_encode": fast_encode,
        "fast_decode": fast_decode,
    }
    return funcs[what]


def run(repeats: int = 7, number: int = 2000) -> dict[str, float]:
    """Return median times in microseconds per SENSOR_STATE sample (two frames).

    Parameters
    ----------
    repeats : int, optional
        Timing runs; the median is reported.
    number : int, optional
        Samples per run.

    Returns
    -------
    dict of str to float
        ``cantools_encode_protect_us``, ``cantools_decode_check_us``,
        ``fast_encode_protect_us``, ``fast_decode_check_us`` (the four figures
        for BENCHMARKS.md), plus ``fast_decode_check_assemble_us`` (with the
        sample assembled) and, for scale, the bare signal-level encode/decode of
        one frame without E2E or records (``*_one_frame_signals_us``).
    """
    slow, fast = Codec(fast=False), Codec(fast=True)
    return {
        "cantools_encode_protect_us": _median_us(_encoder(slow), repeats, number),
        "cantools_decode_check_us": _median_us(_decoder(slow, False), repeats, number),
        "fast_encode_protect_us": _median_us(_encoder(fast), repeats, number),
        "fast_decode_check_us": _median_us(_decoder(fast, False), repeats, number),
        "fast_decode_check_assemble_us": _median_us(_decoder(fast, True), repeats, number),
        **{
            f"{what}_one_frame_signals_us": _median_us(_raw(slow, what), repeats, number)
            for what in ("cantools_encode", "cantools_decode", "fast_encode", "fast_decode")
        },
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key:36s} {value:8.2f}")
