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
BUSES = {"socketcan": {"interface": "socketcan", "channel": "vcan0"},
         "udp": {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43113}}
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
    """Raw python-can ping-pong between two processes: round trips per second."""
    echo = subprocess.Popen([sys.executable, "-c", ECHO, json.dumps(config)],
                            stdout=subprocess.PIPE, text=True)
    assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
    bus = can.Bus(**config)
    try:
        msg = can.Message(arbitration_id=0x5A0, data=bytes(8), is_extended_id=False)

        def one() -> None:
            bus.send(msg)
            while True:  # udp_multicast hands the sender its own frame back: skip it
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


def main(out_path: Path, tier: str, periods_ms: list[float], rt_duration_s: float,
         rt_options: tuple[str, ...] = ()) -> int:
    """``rt_options``: launcher options for the realtime runs (``--rt 50`` ...)."""
    config = BUSES[tier]
    result: dict[str, Any] = {"tier": tier, "realtime options": list(rt_options)}
    work = Path(tempfile.mkdtemp(dir=ROOT / "results" if (ROOT / "results").exists() else None))
    rates = [round_trips(config, 1000) for _ in range(3)]
    rt = statistics.median(rates)
    result["raw round trips/s"] = rt
    result["hop bound ticks/s"] = rt * 2 / HOPS_PER_TICK
    for fmt in ("classic", "fd"):
        path = scenario_file(work, f"lock_{fmt}", "table2_a", frame_format=fmt, duration_s=40.0)
        rc, m = launch(path, work, f"lockstep-{fmt}", tier,  # classic: E2E only
                       ("--insecure",) if fmt == "classic" else ())
        if rc != 0:
            result[f"lockstep {fmt}"] = f"failed ({rc})"
            continue
        ticks_s = m["plant"]["ticks"] / m["plant"]["tick_loop_s"]
        launch_info = m.get("launch", {})
        result[f"lockstep {fmt}"] = {
            "ticks/s": ticks_s, "ratio to hop bound": ticks_s / result["hop bound ticks/s"],
            "frames per tick": m["frames_per_tick"], "cpu per tick us": _cpu(m),
            "max relative difference": max(m["relative_difference"].values()),
            "first tick after start s": (launch_info.get("first_tick_at") or float("nan"))
            - launch_info.get("started_at", 0.0)}
    sweep = {}
    for period_ms in periods_ms:
        for probe in (False, True):
            name = f"rt-{period_ms:g}ms{'-probe' if probe else ''}"
            path = work / f"{name}.toml"
            path.write_text(realtime_text(period_ms / 1e3, rt_duration_s, "fd", probe))
            rc, m = launch(path, work, name, tier, rt_options)
            if not m:
                sweep[name] = f"failed ({rc})"
                continue
            plant, ctrl = m["plant"]["timing"], m["controller_node"]["timing"]
            events = plant["events"] + ctrl["events"]
            lat = {k: (math.nan if v is None else v)  # no command arrived: NaN
                   for k, v in m["plant"]["truth_to_command_ms"].items()}
            sweep[name] = {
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
    result["realtime"] = sweep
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
    a = ap.parse_args()
    rt = (("--rt", a.rt) if a.rt else ()) + (("--rt-cpus", a.rt_cpus) if a.rt_cpus else ())
    raise SystemExit(main(a.out, a.tier, [float(x) for x in a.realtime_periods_ms.split(",")],
                          a.realtime_duration_s, rt))
