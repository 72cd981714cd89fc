"""The protocol benchmark runs and reports the four figures."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def test_bench_protocol_runs() -> None:
    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:
        sys.path.insert(0, root)
    bench = importlib.import_module("benchmarks.bench_protocol")
    figures = bench.run(repeats=1, number=20)
    for key in ("cantools_encode_protect_us", "cantools_decode_check_us",
                "fast_encode_protect_us", "fast_decode_check_us"):
        assert figures[key] > 0
