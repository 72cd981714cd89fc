"""`python -m benchmarks.bench_sweep`: netsusp sweep serially against a 2-worker LocalCluster.

Wall time of the same grid (Monte Carlo) run by :func:`run_serial` in this process and by
:func:`run_dask` on a fresh LocalCluster (2 single-threaded worker processes; its start
and close included, and a row without them), alternating, median of the repeats; the
tables are compared bit for bit every time.  BLAS is pinned to one thread before numpy
is imported, as in benchmarks/run.py (the workers pin themselves: dask's default).  The
design cache is cleared before every serial repeat (the workers start cold too).
Writes its section into BENCHMARKS.md between ``<!-- sweep -->`` markers (which
`make bench` keeps).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from netsusp_core.sweep import (  # noqa: E402
    SweepGrid,
    SweepSettings,
    clear_design_cache,
    rows_to_columns,
)
from netsusp_core.sweep_runner import run_dask, run_serial  # noqa: E402

GRID = SweepGrid(m_sc=(1, 2, 3), m_ca=(2, 4), delivery_sc=(0.6, 1.0),
                 controller=("paper", "exact"))
SETTINGS = SweepSettings(n_seeds=50, duration_s=20.0)


def _timed_dask(points: list[Any]) -> tuple[float, float, list[Any]]:
    """(total wall time, time from the first to the last result, rows)."""
    marks: list[float] = []
    t0 = time.perf_counter()
    rows = run_dask(points, SETTINGS, "montecarlo", n_workers=2,
                    progress=lambda done, total, label: marks.append(time.perf_counter()))
    total = time.perf_counter() - t0
    return total, marks[-1] - marks[0], rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    points = GRID.points()
    serial_t, dask_t, dask_run, equal = [], [], [], True
    load0 = os.getloadavg()
    for i in range(args.repeats):
        sys.stderr.write(f"bench_sweep: repeat {i + 1}/{args.repeats}\n")
        clear_design_cache()
        t0 = time.perf_counter()
        serial = run_serial(points, SETTINGS, "montecarlo")
        serial_t.append(time.perf_counter() - t0)
        total, running, rows = _timed_dask(points)
        dask_t.append(total)
        dask_run.append(running)
        equal &= rows_to_columns(rows) == rows_to_columns(serial)
    s, d = statistics.median(serial_t), statistics.median(dask_t)
    table = {
        "grid: points (m_sc x m_ca x delivery_sc x controller), seeds, ticks":
            f"{len(points)}, {SETTINGS.n_seeds}, {SETTINGS.n_ticks(0.1)}",
        "serial wall time [s] (median)": f"{s:.2f}",
        "2-worker LocalCluster wall time incl. start/close [s] (median)": f"{d:.2f}",
        "speed-up serial / LocalCluster": f"{s / d:.2f}",
        "LocalCluster, first to last result [s] (median)":
            f"{statistics.median(dask_run):.2f}",
        "tables equal bit for bit in every repeat": str(equal),
        "serial repeats [s]": ", ".join(f"{t:.2f}" for t in serial_t),
        "LocalCluster repeats [s]": ", ".join(f"{t:.2f}" for t in dask_t),
        "load average (1 min) at start / end": f"{load0[0]:.2f} / {os.getloadavg()[0]:.2f}",
    }
    lines = ["<!-- sweep -->", "## netsusp sweep: serial against a 2-worker LocalCluster", "",
             f"Run {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC by "
             f"`python -m benchmarks.bench_sweep` (not part of `make bench`; kept by it). "
             f"Monte Carlo, medians of {args.repeats} alternating repeats; both runners "
             "start with cold design caches.", "", "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in table.items()]
    lines.append("<!-- /sweep -->")
    block = "\n".join(lines)
    out = Path(args.out)
    old = out.read_text(encoding="utf-8") if out.exists() else ""
    if "<!-- sweep -->" in old:
        head, rest = old.split("<!-- sweep -->", 1)
        new = head + block + rest.split("<!-- /sweep -->", 1)[1]
    else:
        new = old.rstrip("\n") + "\n\n" + block + "\n"
    out.write_text(new, encoding="utf-8")
    sys.stdout.write(block + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
