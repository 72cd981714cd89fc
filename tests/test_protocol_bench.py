"""The protocol benchmark runs and reports its figures (values are not asserted)."""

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
    secoc = {k: v for k, v in figures.items() if "SecOC" in k}
    assert len(figures) == 22 and all(v > 0 for k, v in figures.items() if k not in secoc)
    assert len(secoc) == 2  # differences: timing noise may make one negative at 20 repeats
    # SYNC + PLANT_TRUTH + the sample and the command twice (TX, RX) + 2 FAULT_STATS:
    # 1 + 3 + 2 x 3 + 2 x 1 + 2 in classic CAN, 1 + 1 + 2 x 1 + 2 x 1 + 2 in CAN FD
    assert figures["frames of one lockstep tick, classic (forwarded ones twice)"] == 14
    assert figures["frames of one lockstep tick, fd (forwarded ones twice)"] == 8
