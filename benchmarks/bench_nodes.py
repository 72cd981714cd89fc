"""Node benchmarks for BENCHMARKS.md: benchmarks/tier_bench.py on each tier, plus
``make run`` itself timed from here (the host), the way a user starts it.

* udp tier: inside a private network namespace (``python -m netsusp_nodes.run.netns``);
* SocketCAN: natively if this kernel has it, else inside the qemu VM (scripts/vcan_vm.sh).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from netsusp_nodes.run.supervise import socketcan_state

ROOT = Path(__file__).resolve().parent.parent
Section = tuple[str, dict[str, float], str]


def _tier(tier: str, wrapper: list[str], periods: str, duration_s: float,
          tmp: Path, *extra: str) -> dict[str, Any]:
    out = tmp / f"{tier}.json"
    cmd = [*wrapper, sys.executable, str(ROOT / "benchmarks" / "tier_bench.py"), str(out), tier,
           "--realtime-periods-ms", periods, "--realtime-duration-s", str(duration_s), *extra]
    subprocess.run(cmd, cwd=ROOT, check=True)
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def _make_run(transport: str, tmp: Path) -> dict[str, float]:
    """``netsusp-run --scenario scenarios/table2_a.toml --transport T`` from the host."""
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
                        str(ROOT / "scenarios" / "table2_a.toml"), "--transport", transport,
                        "--results", str(tmp), "--run-id", f"make-run-{transport}"],
                       cwd=ROOT, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if p.returncode != 0:
        raise RuntimeError(f"make run on {transport} failed: {p.stderr[-500:]}")
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("timing: "))
    first = float(re.search(r"first tick after ([0-9.]+) s", line).group(1))  # type: ignore[union-attr]
    return {"first tick after start [s]": first, "whole run [s]": wall}


def _rows(result: dict[str, Any], whole: dict[str, float]) -> dict[str, float]:
    rows: dict[str, float] = {
        "raw python-can round trips/s (ping-pong, 2 processes)": result["raw round trips/s"],
        "hop bound [ticks/s] (round trips/s x 2 / 5 hops per tick)": result["hop bound ticks/s"],
    }
    for key, lock in result.items():
        if not key.startswith("lockstep ") or not isinstance(lock, dict):
            continue
        fmt = key.removeprefix("lockstep ")  # "fd", "fd (udp_multicast)"
        rows[f"lockstep ticks/s, {fmt} frames (table2_a, 400 ticks)"] = lock["ticks/s"]
        rows[f"ratio lockstep / hop bound, {fmt}"] = lock["ratio to hop bound"]
        rows[f"frames per lockstep tick, {fmt}"] = sum(lock["frames per tick"].values())
        rows[f"lockstep = offline prediction, {fmt}: max relative difference"] = lock[
            "max relative difference"]
        for node, us in lock["cpu per tick us"].items():
            rows[f"CPU per tick, {node}, lockstep {fmt} (median) [us]"] = us
    for name, rt in result["realtime"].items():
        if not isinstance(rt, dict):
            continue
        m = re.fullmatch(r"rt-([\d.]+ms)(-probe)?(.*)", name)
        assert m is not None, name
        period = m.group(1) + m.group(3)  # "1ms", "1ms --rt", "1ms (udp_multicast)"
        if m.group(2):
            rows[f"realtime {period}, probe (no injected delay): latency beyond T/2, p99 [ms]"] = (
                rt["latency beyond T/2 p99 ms"])
            rows[f"realtime {period}, probe: latency beyond T/2, median [ms]"] = rt[
                "latency beyond T/2 median ms"]
        else:
            rows[f"realtime {period} (CAN FD, delays, jitter): deadline misses [%]"] = 100 * rt[
                "deadline miss fraction"]
            rows[f"realtime {period}: plant lateness p99 [ms]"] = rt["plant lateness p99 ms"]
            for node, us in rt["cpu per tick us"].items():
                rows[f"realtime {period}: CPU per tick, {node} (median) [us]"] = us
    car = result.get("vehicle realtime 10ms")
    if isinstance(car, dict):  # the full car (4 corners) in realtime at T = 10 ms
        rows["full car, realtime 10ms: deadline misses [%]"] = 100 * car["deadline miss fraction"]
        rows["full car, realtime 10ms: plant lateness p99 [ms]"] = car["plant lateness p99 ms"]
        rows["full car, realtime 10ms: J relative deviation from the prediction"] = car[
            "J relative deviation"]
        for node, us in car["cpu per tick us"].items():
            rows[f"full car, realtime 10ms: CPU per tick, {node} (median) [us]"] = us
    for key, value in whole.items():
        rows[f"make run table2_a: {key}"] = value
    return rows


def _scaling_section(rows: list[dict[str, Any]]) -> Section:
    """CPU per tick and ticks/s against the frames per tick, and what a frame costs."""
    out: dict[str, float] = {}
    fits: list[str] = []
    by_iface: dict[str, list[tuple[str, dict[str, Any]]]] = {}
    for row in rows:
        run = row["run"]
        if not isinstance(run, dict):
            continue
        by_iface.setdefault(row["interface"], []).append((row["case"], run))
        label = f"{row['case']}, {row['interface']}"
        out[f"{label}: frames per tick"] = sum(run["frames per tick"].values())
        if row["case"].startswith("lockstep"):
            out[f"{label}: ticks/s"] = run["ticks/s"]
        for node, us in run["cpu per tick us"].items():
            out[f"{label}: CPU per tick, {node} (median) [us]"] = us
    for iface, runs in by_iface.items():
        series = [(sum(r["frames per tick"].values()), r["cpu per tick us"]) for c, r in runs
                  if c.startswith("realtime 10 ms")]
        if len(series) >= 2:  # frames no node reads: what the transport costs each node
            xs = np.array([f for f, _ in series])
            slopes = {n: float(np.polyfit(xs, [c[n] for _, c in series], 1)[0])
                      for n in series[0][1]}
            fits.append(f"{iface}: each frame of other ECUs costs each node "
                        + ", ".join(f"{n} {v:.1f}" for n, v in slopes.items()) + " us")
            for n, v in slopes.items():
                out[f"{iface}: CPU per added background frame, {n} (fit) [us]"] = v
        one = next((r for c, r in runs if c == "lockstep, one corner"), None)
        base = next((r for c, r in runs if c == "lockstep, four corners"), None)
        if one is not None and base is not None:
            df = sum(base["frames per tick"].values()) - sum(one["frames per tick"].values())
            for n in one["cpu per tick us"]:
                out[f"{iface}: CPU per added corner frame, {n} [us]"] = (
                    base["cpu per tick us"][n] - one["cpu per tick us"][n]) / df
    note = ("The udp tier, each case on netsusp_udp and on python-can's udp_multicast, medians "
            "of interleaved repeats. Lockstep: one corner (table2_a, CAN FD), the full car's "
            "four corners (scenarios/full_vehicle.toml, 400 ticks), and the four corners with "
            "other ECUs' 8-byte frames, which no node reads, sent meanwhile at 1000 frames/s by "
            "a process of their own. Realtime at T = 10 ms (one corner: the full car runs in "
            "lockstep only), the other ECUs' frames at 0, 2000 and 5000 frames/s: the tick "
            "rate is fixed, so their count per tick is too. A corner's frames are read and "
            "written by the nodes (decode, E2E, SecOC, the stage's work grows with them); a "
            "frame of other ECUs costs a node only what the transport makes it pay, plus the "
            "kernel's loopback delivery to the recorder that the scheduler charges to "
            "whichever process runs. Fits (least squares over the realtime cases): "
            + ("; ".join(fits) if fits else "none") + ".")
    return ("Cost against frames per tick (udp tier)", out, note)


def _smallest_period(result: dict[str, Any]) -> str:
    ok = [float(n.split("-")[1][:-2]) for n, rt in result["realtime"].items()
          if isinstance(rt, dict) and re.fullmatch(r"rt-[\d.]+ms", n)
          and rt["deadline miss fraction"] <= 0.01]
    return f"{min(ok):g} ms" if ok else "none of those tried"


def run() -> list[Section]:
    tmp = Path(tempfile.mkdtemp(dir=ROOT / "results" if (ROOT / "results").exists() else None))
    sections: list[Section] = []
    udp = _tier("udp", [sys.executable, "-m", "netsusp_nodes.run.netns"], "1,2,5,10", 10.0, tmp,
                "--compare", "udp_multicast", "--rt-periods-ms", "1", "--scaling")
    sections.append(("Nodes on the udp tier (netsusp_udp in a private network namespace)",
                     _rows(udp, _make_run("udp", tmp)),
                     "Native speed, this machine: four node processes plus the launcher's "
                     "recorder, every figure in one run. Hops per tick: 5 (the frames that end "
                     "a wait: PLANT_TRUTH, the sample's last frame, FAULT_STATS, ACTUATOR_CMD_TX, "
                     "FAULT_STATS). Smallest realtime period with <= 1 % deadline misses: "
                     f"{_smallest_period(udp)}. Lockstep rows: medians of "
                     f"{udp['lockstep fd'].get('repeats', 1) if isinstance(udp['lockstep fd'], dict) else 1}"
                     " interleaved repeats. Realtime runs: 10 s each; the probe has no "
                     "injected delay, loss or jitter, so its scheduled offset is T/2. The bus is "
                     "netsusp_udp (the kernel filters by ID: docs/nodes.md, Transport tiers); "
                     "rows marked (udp_multicast) ran the same nodes on python-can's own "
                     "udp_multicast, where every process unpacks every frame: the before and "
                     "after of the filter, in the same run. Rows marked --rt ran every node "
                     "under SCHED_FIFO 50 with mlockall (docs/nodes.md, Realtime scheduling)."))
    if udp.get("scaling"):
        sections.append(_scaling_section(udp["scaling"]))
    if socketcan_state("vcan0") != "no-socketcan":
        wrapper, where = [], "native SocketCAN (vcan0)"
    elif shutil.which("qemu-system-x86_64"):
        wrapper = [str(ROOT / "scripts" / "vcan_vm.sh")]
        where = "SocketCAN in the qemu VM (TCG software emulation) of scripts/vcan_vm.sh"
    else:
        return sections
    vm = _tier("socketcan", wrapper, "10,20,50", 5.0, tmp)
    sections.append((f"Nodes on {where}", _rows(vm, _make_run("vm" if wrapper else "socketcan",
                                                                tmp)),
                     "Every figure in the same environment and run (kernel filters: a node "
                     "receives only its own frames). Realtime runs: 5 s each. Smallest realtime "
                     f"period with <= 1 % deadline misses: {_smallest_period(vm)}."))
    return sections
