"""The nodes on one transport tier, every figure in the same environment and run.

Run where the tier's buses are (benchmarks/bench_nodes.py does: inside the qemu VM for
SocketCAN, inside a private network namespace for udp_multicast)::

    python benchmarks/tier_bench.py OUT.json socketcan|udp [--realtime-periods-ms 1,2,5]
                                    [--rt [PRIORITY]] [--rt-cpus LIST]

Figures: the raw python-can round-trip rate between two processes (ping-pong) and the
lockstep tick rate of the four nodes, with the hop bound between them (round trips/s x 2
/ hops per tick); frames per tick; CPU per node per tick; start-up; and realtime runs
over a list of periods (deadline misses, lateness, the sensor->actuator latency beyond
the scheduled offset on a probe with no injected delay); ``--rt`` runs those realtime
nodes under SCHED_FIFO (the launcher's ``--rt``, docs/nodes.md, *Realtime scheduling*)
and records the scheduling each node reported.
"""

from __future__ import annotations

import json
import math
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can

ROOT = Path(__file__).resolve().parent.parent
#: Hops of one lockstep tick, each a frame that ends a wait: PLANT_TRUTH (plant ->
#: sensor), the sample's last frame (sensor -> injector), FAULT_STATS (injector ->
#: controller), ACTUATOR_CMD_TX (controller -> injector), FAULT_STATS (injector -> plant).
HOPS_PER_TICK = 5
BUSES: dict[str, dict[str, Any]] = {"socketcan": {"interface": "socketcan", "channel": "vcan0"},
         "udp": {"interface": "netsusp_udp", "channel": "239.74.163.2", "port": 43113}}
ECHO = r"""
import can, json, sys
bus = can.Bus(**json.loads(sys.argv[1]))
print("ready", flush=True)
try:
    while True:
        m = bus.recv(5.0)
        if m is None or (m.arbitration_id == 0x5A0 and m.data[0] == 0xFF):
            break
        if m.arbitration_id == 0x5A0:
            bus.send(can.Message(arbitration_id=0x5A1, data=m.data, is_extended_id=False))
finally:
    bus.shutdown()
"""


def round_trips(config: dict[str, Any], n: int) -> float:
    """Raw python-can ping-pong between two processes: round trips per second.  Each side
    filters the one ID it reads, as the nodes do (in the kernel where the bus can)."""
    def reading(ident: int) -> dict[str, Any]:
        return {**config, "can_filters": [{"can_id": ident, "can_mask": 0x7FF,
                                           "extended": False}]}
    echo = subprocess.Popen([sys.executable, "-c", ECHO, json.dumps(reading(0x5A0))],
                            stdout=subprocess.PIPE, text=True)
    assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
    bus = can.Bus(**reading(0x5A1))
    try:
        msg = can.Message(arbitration_id=0x5A0, data=bytes(8), is_extended_id=False)

        def one() -> None:
            bus.send(msg)
            while True:  # an unfiltered udp bus hands the sender its own frame back: skip it
                got = bus.recv(2.0)
                if got is None:
                    raise RuntimeError("echo lost a frame")
                if got.arbitration_id == 0x5A1:
                    return

        for _ in range(50):
            one()
        t0 = time.perf_counter()
        for _ in range(n):
            one()
        rate = n / (time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=0x5A0, data=b"\xff" + bytes(7), is_extended_id=False))
    finally:
        bus.shutdown()
        echo.wait(10)
    return rate


def launch(scenario: Path, out: Path, run_id: str, tier: str,
           extra: tuple[str, ...] = ()) -> tuple[int, dict[str, Any]]:
    """The launcher on this tier (already inside it): exit status and metrics.json."""
    rc = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
                         str(scenario), "--results", str(out), "--run-id", run_id,
                         "--transport", tier, *extra], cwd=ROOT,
                        capture_output=True).returncode
    path = out / run_id / "metrics.json"
    metrics = json.loads(path.read_text()) if path.exists() else {}
    launch_info = out / run_id / "launch.json"
    if launch_info.exists():
        metrics["launch"] = json.loads(launch_info.read_text())
    return rc, metrics


def scenario_file(folder: Path, name: str, base: str, **replace: Any) -> Path:
    """A copy of ``scenarios/<base>.toml`` with top-level keys replaced or added."""
    lines = (ROOT / "scenarios" / f"{base}.toml").read_text().splitlines()
    out, done, in_table = [], set(), False
    for line in lines:
        key = line.split("=", 1)[0].strip()
        in_table = in_table or line.startswith("[")
        if key in replace and not in_table:
            out.append(f"{key} = {json.dumps(replace[key])}")
            done.add(key)
        else:
            out.append(line)
    top = [f"{k} = {json.dumps(v)}" for k, v in replace.items() if k not in done]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(top + out) + "\n")
    return path


def realtime_text(period_s: float, duration_s: float, frame_format: str, probe: bool) -> str:
    """A realtime scenario at ``period_s``: with delays (2 and 4 samples) and 0.2 T of
    jitter, or (``probe``) without injected delay, loss or jitter: the latency probe."""
    if probe:
        channels = ("[sensor_to_controller]\ndelay_bound_samples = 0\n"
                    "[controller_to_actuator]\ndelay_bound_samples = 1\n")
    else:
        jitter = round(0.2 * period_s * 1e3, 6)
        channels = (f"[sensor_to_controller]\ndelay_bound_samples = 2\ndelivery_probability = "
                    f"0.98\nrealtime_jitter_ms = {jitter}\n[controller_to_actuator]\n"
                    f"delay_bound_samples = 4\ndelivery_probability = 0.98\n"
                    f"realtime_jitter_ms = {jitter}\n")
    return (f'name = "rt"\nseed = 5\nduration_s = {duration_s}\nsample_period_s = {period_s}\n'
            f'controller = "paper_ts"\nmode = "realtime"\nframe_format = "{frame_format}"\n'
            f'[road]\nclass = "C"\ncoupling = "continuous"\n{channels}')


def _cpu(metrics: dict[str, Any]) -> dict[str, float]:
    return {n: metrics[key]["timing"]["cpu_per_tick_median_us"] for n, key in (
        ("plant", "plant"), ("sensor", "sensor"), ("controller", "controller_node"),
        ("injector", "injector"))}


#: Other ECUs' frames for the scaling rows: 8-byte frames no node reads, at a steady rate.
BACKGROUND = r"""
import can, json, sys, time
bus = can.Bus(**json.loads(sys.argv[1]))
rate, i = float(sys.argv[2]), 0
t0 = time.perf_counter()
try:
    while True:
        bus.send(can.Message(arbitration_id=0x300 + i % 16, data=bytes(8), is_extended_id=False))
        i += 1
        time.sleep(max(0.0, t0 + i / rate - time.perf_counter()))
finally:
    bus.shutdown()
"""


def lockstep(path: Path, work: Path, run_id: str, tier: str, extra: tuple[str, ...],
             hop_bound: float, background: tuple[dict[str, Any], float] | None = None
             ) -> dict[str, Any] | str:
    """One lockstep run: ticks/s, its ratio to the hop bound, frames and CPU per tick;
    ``background``: (bus, frames/s) of a sender of frames no node reads, meanwhile."""
    sender = None if background is None else subprocess.Popen(
        [sys.executable, "-c", BACKGROUND, json.dumps(background[0]), str(background[1])])
    try:
        rc, m = launch(path, work, run_id, tier, extra)
    finally:
        if sender is not None:
            sender.terminate()
            sender.wait(10)
    if not m or (rc != 0 and m.get("mode") != "realtime"):  # realtime: 4 = deadlines missed
        return f"failed ({rc})"
    ticks_s = m["plant"]["ticks"] / m["plant"]["tick_loop_s"]
    launch_info = m.get("launch", {})
    return {"ticks/s": ticks_s, "ratio to hop bound": ticks_s / hop_bound,
            "frames per tick": m["frames_per_tick"], "cpu per tick us": _cpu(m),
            "max relative difference": max(m["relative_difference"].values()),
            "first tick after start s": (launch_info.get("first_tick_at") or float("nan"))
            - launch_info.get("started_at", 0.0)}


def vehicle_realtime(work: Path, tier: str, period_ms: float = 10.0,
                     duration_s: float = 5.0) -> dict[str, Any] | str:
    """The full car (scenarios/full_vehicle.toml) in realtime at ``period_ms``: its verdict's
    figures and each node's CPU per tick."""
    path = scenario_file(work, "vehicle_rt", "full_vehicle", mode="realtime",
                         sample_period_s=period_ms / 1e3, duration_s=duration_s)
    rc, m = launch(path, work, f"vehicle-rt-{period_ms:g}ms", tier)
    if not m or "verdict" not in m:
        return f"failed ({rc})"
    plant, ctrl = m["plant"]["timing"], m["controller_node"]["timing"]
    checks = {c["name"]: c["value"] for c in m["verdict"]["checks"]}
    return {"exit": rc, "deadline miss fraction": checks["deadline misses"],
            "plant lateness p99 ms": plant["lateness_p99_ms"],
            "controller lateness p99 ms": ctrl["lateness_p99_ms"],
            "J relative deviation": checks["J deviation from the offline prediction"],
            "frames per tick": m["frames_per_tick"], "cpu per tick us": _cpu(m)}


def median_run(runs: list[dict[str, Any] | str]) -> dict[str, Any] | str:
    """The median over repeats of one lockstep configuration (ticks/s, each node's CPU per
    tick); any failed repeat fails the row.  The rest is the first repeat's."""
    ok = [r for r in runs if isinstance(r, dict)]
    if len(ok) < len(runs):
        return next(r for r in runs if isinstance(r, str))
    out = dict(ok[0], repeats=len(ok))
    out["ticks/s"] = statistics.median(r["ticks/s"] for r in ok)
    out["ratio to hop bound"] = statistics.median(r["ratio to hop bound"] for r in ok)
    out["cpu per tick us"] = {n: statistics.median(r["cpu per tick us"][n] for r in ok)
                              for n in ok[0]["cpu per tick us"]}
    out["max relative difference"] = max(r["max relative difference"] for r in ok)
    return out


def realtime(period_ms: float, duration_s: float, work: Path, name: str, tier: str,
             options: tuple[str, ...], probe: bool) -> dict[str, Any] | str:
    """One realtime run at ``period_ms``: deadline misses, lateness, latency, CPU."""
    path = work / f"{name}.toml"
    path.write_text(realtime_text(period_ms / 1e3, duration_s, "fd", probe))
    rc, m = launch(path, work, name, tier, options)
    if not m:
        return f"failed ({rc})"
    plant, ctrl = m["plant"]["timing"], m["controller_node"]["timing"]
    events = plant["events"] + ctrl["events"]
    lat = {k: (math.nan if v is None else v)  # no command arrived: NaN
           for k, v in m["plant"]["truth_to_command_ms"].items()}
    return {
        "exit": rc, "deadline miss fraction":
            (plant["deadline_misses"] + ctrl["deadline_misses"]) / max(1, events),
        "plant lateness p99 ms": plant["lateness_p99_ms"],
        "controller lateness p99 ms": ctrl["lateness_p99_ms"],
        "latency beyond T/2 median ms": lat["median"] - period_ms / 2,
        "latency beyond T/2 p99 ms": lat["p99"] - period_ms / 2,
        "frames per tick": m["frames_per_tick"], "cpu per tick us": _cpu(m),
        "J relative deviation": m["relative_difference"]["j"],
        "scheduling": {n: (m[key] or {}).get("scheduling") for n, key in (
            ("plant", "plant"), ("sensor", "sensor"), ("controller", "controller_node"),
            ("injector", "injector"))},
        "message latency ms": m.get("message_latency_ms", {})}


def scaling(work: Path, tier: str, hop_bound: float, interfaces: list[str],
            repeats: int = 3) -> list[dict[str, Any]]:
    """CPU per tick against the frames per tick, each case on each of ``interfaces``,
    medians of interleaved repeats.  Lockstep: one corner (table2_a, CAN FD), the full
    car's four corners, and the four corners with other ECUs' frames at 1000 frames/s.
    Realtime at T = 10 ms (one corner: the full car runs in lockstep only): other ECUs'
    frames at 0, 2000 and 5000 frames/s, 20 and 50 a tick, with the nodes' tick rate
    fixed, so what a frame no node reads costs a node shows apart from the sender's and
    the recorder's load."""
    one = scenario_file(work, "scale_one", "table2_a", frame_format="fd", duration_s=40.0)
    four = scenario_file(work, "scale_four", "full_vehicle", duration_s=2.0)
    rt10 = work / "scale_rt10.toml"
    rt10.write_text(realtime_text(0.01, 5.0, "fd", False))
    cases: list[tuple[str, Path, float]] = [
        ("lockstep, one corner", one, 0.0), ("lockstep, four corners", four, 0.0),
        ("lockstep, four corners + 1000 background frames/s", four, 1000.0),
        *((f"realtime 10 ms, one corner + {r:g} background frames/s", rt10, r)
          for r in (0.0, 2000.0, 5000.0))]
    runs: dict[tuple[str, str], list[dict[str, Any] | str]] = {}
    for rep in range(repeats):  # interleaved: a drift of the machine's load hits all alike
        for interface in interfaces:
            bus = {**BUSES[tier], "interface": interface}
            for case, path, rate in cases:
                run_id = re.sub(r"[^A-Za-z0-9_-]+", "_", f"scale-{interface}-{case}-{rep}")
                runs.setdefault((case, interface), []).append(lockstep(
                    path, work, run_id, tier, ("--interface", interface), hop_bound,
                    (bus, rate) if rate else None))
    return [{"case": case, "interface": interface, "run": median_run(r)}
            for (case, interface), r in runs.items()]


def main(out_path: Path, tier: str, periods_ms: list[float], rt_duration_s: float,
         rt_options: tuple[str, ...] = (), rt_periods_ms: tuple[float, ...] = (),
         compare: str | None = None, with_scaling: bool = False, repeats: int = 3) -> int:
    """``rt_options``: launcher options for the realtime runs (``--rt 50`` ...);
    ``rt_periods_ms``: periods run once more under ``--rt 50``; ``compare``: another
    python-can interface of the tier (udp: ``udp_multicast``, python-can's own, which
    filters nothing in the kernel) for the lockstep rows and the first period's realtime
    rows, in the same run; ``with_scaling``: the frames-per-tick rows (:func:`scaling`);
    ``repeats``: lockstep runs per row (medians)."""
    config = BUSES[tier]
    result: dict[str, Any] = {"tier": tier, "realtime options": list(rt_options),
                              "interface": config["interface"], "compared with": compare}
    work = Path(tempfile.mkdtemp(dir=ROOT / "results" if (ROOT / "results").exists() else None))
    rates = [round_trips(config, 1000) for _ in range(3)]
    rt = statistics.median(rates)
    result["raw round trips/s"] = rt
    result["hop bound ticks/s"] = hop = rt * 2 / HOPS_PER_TICK
    variants = [("", ())] + ([(f" ({compare})", ("--interface", compare))] if compare else [])
    locks: dict[str, list[dict[str, Any] | str]] = {}
    for rep in range(repeats):  # interleaved, medians of the repeats
        for suffix, iface in variants:
            for fmt in ("classic", "fd"):
                path = scenario_file(work, f"lock_{fmt}", "table2_a", frame_format=fmt,
                                     duration_s=40.0)
                secure = ("--insecure",) if fmt == "classic" else ()  # classic: E2E only
                locks.setdefault(f"lockstep {fmt}{suffix}", []).append(lockstep(
                    path, work, f"lockstep-{fmt}{suffix.strip(' ()')}-{rep}", tier,
                    (*secure, *iface), hop))
    result.update({k: median_run(v) for k, v in locks.items()})
    sweep: dict[str, Any] = {}
    runs = [(p, "", rt_options) for p in periods_ms]
    runs += [(p, " --rt", ("--rt", "50")) for p in rt_periods_ms]
    runs += [(periods_ms[0], f" ({compare})", (*rt_options, "--interface", compare))] if compare else []
    for period_ms, suffix, options in runs:
        for probe in (False, True):
            name = f"rt-{period_ms:g}ms{'-probe' if probe else ''}"
            sweep[name + suffix] = realtime(period_ms, rt_duration_s, work,
                                            name + suffix.strip(" ()-").replace(" ", ""),
                                            tier, options, probe)
    result["realtime"] = sweep
    if with_scaling:  # the full car's realtime row beside the scaling rows
        result["vehicle realtime 10ms"] = vehicle_realtime(work, tier)
        result["scaling"] = scaling(work, tier, hop,
                                    [config["interface"], *([compare] if compare else [])],
                                    repeats=repeats)
    out_path.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("tier", choices=sorted(BUSES))
    ap.add_argument("--realtime-periods-ms", default="1,2,5,10")
    ap.add_argument("--realtime-duration-s", type=float, default=10.0)
    ap.add_argument("--rt", nargs="?", const="50", metavar="PRIORITY",
                    help="realtime runs under SCHED_FIFO at PRIORITY (the launcher's --rt)")
    ap.add_argument("--rt-cpus", metavar="LIST", help="with --rt: the launcher's --rt-cpus")
    ap.add_argument("--rt-periods-ms", default="",
                    help="periods run once more under --rt 50 (SCHED_FIFO), e.g. 1")
    ap.add_argument("--compare", metavar="INTERFACE",
                    help="udp: udp_multicast, python-can's own (no kernel filter), same run")
    ap.add_argument("--scaling", action="store_true",
                    help="CPU per tick and ticks/s against frames per tick (1 and 4 corners)")
    ap.add_argument("--repeats", type=int, default=3, help="lockstep runs per row (medians)")
    a = ap.parse_args()
    rt = (("--rt", a.rt) if a.rt else ()) + (("--rt-cpus", a.rt_cpus) if a.rt_cpus else ())
    raise SystemExit(main(a.out, a.tier, [float(x) for x in a.realtime_periods_ms.split(",")],
                          a.realtime_duration_s, rt,
                          tuple(float(x) for x in a.rt_periods_ms.split(",") if x),
                          a.compare, a.scaling, a.repeats))
