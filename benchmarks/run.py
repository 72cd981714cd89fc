"""`make bench`: run every benchmark and write BENCHMARKS.md.

Figures are medians of repeats; comparisons are ratios measured in the same run on
the same machine (this machine is shared and noisy: absolute numbers move, ratios
less so).  BLAS is pinned to one thread *before* numpy is imported ("one core").
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.signal  # noqa: E402

from netsusp_core.channels import ChannelModel  # noqa: E402
from netsusp_core.design import design  # noqa: E402
from netsusp_core.plant import discretise  # noqa: E402
from netsusp_core.road import RoadParameters, exosystem, road_projection  # noqa: E402
from netsusp_core.simulator import LoopSpec, draw_realisation, simulate  # noqa: E402
from netsusp_core.system import NetworkedSystem  # noqa: E402

PROTOCOL_NOTE = (
    "Encode + E2E protect and decode + E2E check through cantools, per sample, per frame and "
    "for every frame of one lockstep tick, against the lockstep tick of the four nodes in "
    "one process (the plant's own first-to-last-tick time), measured in the same run. Until "
    "0.1 a second codec was generated from the DBC to save cantools' per-frame cost; "
    "measured on this machine before it was removed (2026-12-15, old tree, 7 repeats of "
    "2000): 9.4 / 8.9 us per two-frame SENSOR_STATE sample (encode / decode) against "
    "21.3 / 11.8 us through cantools, about 7.5 us per frame, some 130 us per lockstep tick "
    "of 17 frames: about 5 % of a tick of the four nodes in one process and 0.2 % of one on "
    "SocketCAN in the VM (64 ms, below). Not worth a second codec: removed. The CPU rows "
    "measure each node's own thread in the in-process lockstep run: the nodes' code with "
    "python-can's virtual bus, without a process boundary."
)


def median_time(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_design(repeats: int) -> dict[str, float]:
    plant, exo = discretise(0.1), exosystem(0.1, RoadParameters())
    out = {}
    for m_sc, m_ca in ((0, 0), (2, 4), (3, 8)):
        s = NetworkedSystem(plant, exo, m_sc, m_ca)
        design(s, "paper")  # warm caches
        out[f"design paper m_sc={m_sc} m_ca={m_ca} [ms]"] = 1e3 * median_time(
            lambda s=s: design(s, "paper"), repeats
        )
    s = NetworkedSystem(plant, exo, 3, 8)
    out["design exact (augmented) m_ca=8 [ms]"] = 1e3 * median_time(
        lambda: design(s, "exact"), repeats
    )
    return out


def bench_engine(repeats: int, n_seeds: int = 4096, n_ticks: int = 200) -> dict[str, float]:
    plant, exo = discretise(0.1), exosystem(0.1, RoadParameters())
    s = NetworkedSystem(plant, exo, 3, 8)
    spec = LoopSpec(s, ChannelModel(3, 0.6), ChannelModel(8, 0.95), n_ticks)
    law = design(s, "paper_ts").law
    seeds = range(n_seeds)
    real = draw_realisation(spec, seeds)
    steps = n_seeds * n_ticks
    t_loop = median_time(lambda: simulate(spec, law, realisation=real), repeats)
    by_batch = {}
    for batch in (1024, 2048):
        sub = draw_realisation(spec, range(batch))
        t = median_time(lambda sub=sub: simulate(spec, law, realisation=sub), repeats)
        by_batch[f"closed loop seed-steps/s at batch {batch} (pre-drawn)"] = batch * n_ticks / t
    t_draw = median_time(lambda: draw_realisation(spec, seeds), max(1, repeats // 2))
    # Open loop, the same work three ways: our engine, scipy.signal.dlsim seed by seed.
    free = NetworkedSystem(plant, exo, 0, 0)
    spec0 = LoopSpec(free, ChannelModel(0), ChannelModel(0), n_ticks)
    real0 = draw_realisation(spec0, seeds)
    passive = design(free, "passive").law
    t_open = median_time(lambda: simulate(spec0, passive, realisation=real0), repeats)
    n_peer = 256  # dlsim is slow: time a subset and scale per seed-step
    v = road_projection(exo, exo.F, real0.phases[:n_peer], n_ticks)[:, 0, :]  # (K, S)
    sysd = (plant.A, plant.D, plant.C, np.zeros((3, 1)), 0.1)

    def peer() -> None:
        for j in range(n_peer):
            scipy.signal.dlsim(sysd, v[:, j])

    t_peer = median_time(peer, max(1, repeats // 2))
    # Check the peer computes the same thing (open-loop outputs agree).
    _, y_peer, _ = scipy.signal.dlsim(sysd, v[:, 0])
    ours = simulate(spec0, passive, realisation=real0).y[0]
    agree = float(np.max(np.abs(y_peer - ours)) / np.max(np.abs(ours)))
    return {
        f"closed loop seed-steps/s at batch {n_seeds} (paper_ts, m=(3,8), drops; pre-drawn)": steps
        / t_loop,
        **by_batch,
        "closed loop seed-steps/s including drawing the realisation": steps / (t_loop + t_draw),
        "open loop seed-steps/s, netsusp engine": steps / t_open,
        "open loop seed-steps/s, scipy.signal.dlsim seed by seed": n_peer * n_ticks / t_peer,
        "ratio engine / dlsim (open loop, same run)": (steps / t_open)
        / (n_peer * n_ticks / t_peer),
        "open-loop max relative difference engine vs dlsim": agree,
        "batch": float(n_seeds),
        "ticks": float(n_ticks),
    }


def machine() -> dict[str, str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "date (UTC)": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M"),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "load average (1/5/15 min) at start": " / ".join(f"{x:.2f}" for x in load),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "BLAS threads": os.environ["OPENBLAS_NUM_THREADS"],
    }


def _table(rows: dict[str, float], fmt: Callable[[str, float], str]) -> list[str]:
    lines = ["| figure | value |", "|---|---|"]
    lines += [f"| {k} | {fmt(k, v)} |" for k, v in rows.items()]
    return lines


def _fmt(key: str, v: float | None) -> str:
    if v is None or (isinstance(v, float) and v != v):  # a node that never finished a tick
        return "n/a"
    if "seed-steps/s" in key:
        return f"{v / 1e6:.2f} M"
    if "ratio" in key:
        return f"{v:.3g}x"
    if "difference" in key:
        return f"{v:.1e}"
    if "[ms]" in key or "[us]" in key or "[%]" in key or "µs" in key or "/s" in key or "per" in key:
        return f"{v:.2f}"
    return f"{v:g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    info = machine()
    sections: list[tuple[str, dict[str, float], str]] = []
    sys.stderr.write("bench: gain design ...\n")
    sections.append(
        (
            "Gain design (netsusp_core.design, p = 96 cosines)",
            bench_design(args.repeats),
            "Target: m_ca = 8 under 50 ms.",
        )
    )
    sys.stderr.write("bench: engine ...\n")
    sections.append(
        (
            "Vectorised engine (netsusp_core.simulator)",
            bench_engine(args.repeats),
            "Target: >= 5,000,000 closed-loop seed-steps/s on one core (buffers and drops "
            "included). The peer is scipy.signal.dlsim run seed by seed on the open loop, "
            "the tool a user would reach for; both compute the same outputs (difference row).",
        )
    )
    try:
        from benchmarks import bench_protocol

        sys.stderr.write("bench: protocol ...\n")
        sections.append(
            (
                "Protocol codec (cantools + E2E) against the lockstep tick",
                bench_protocol.run(args.repeats),
                PROTOCOL_NOTE,
            )
        )
    except ImportError as exc:
        sys.stderr.write(f"bench: protocol benchmark unavailable ({exc})\n")
    try:
        from benchmarks import bench_nodes

        sys.stderr.write("bench: nodes on the udp tier and SocketCAN (may boot the VM) ...\n")
        sections += bench_nodes.run()
    except ImportError as exc:
        sys.stderr.write(f"bench: node benchmarks unavailable ({exc})\n")
    lines = [
        "# Benchmarks",
        "",
        "Written by `make bench` (benchmarks/run.py). Medians of "
        f"{args.repeats} repeats unless stated; ratios are measured in the same run.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v} |" for k, v in info.items()]
    for title, rows, note in sections:
        lines += ["", f"## {title}", "", note, ""] + _table(rows, _fmt)
    text = "\n".join(lines) + "\n"
    old = Path(args.out).read_text(encoding="utf-8") if Path(args.out).exists() else ""
    # sections of the long benchmarks run by hand (soak.py: 70 minutes; bench_sweep.py;
    # bench_analytic.py): kept
    for tag in ("soak", "sweep", "analytic"):
        if f"<!-- {tag} -->" in old:
            start, end = old.index(f"<!-- {tag} -->"), old.index(f"<!-- /{tag} -->")
            text += "\n" + old[start:end + len(f"<!-- /{tag} -->")] + "\n"
    Path(args.out).write_text(text, encoding="utf-8")
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
