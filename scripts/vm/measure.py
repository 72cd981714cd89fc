#!/usr/bin/env python3
"""Measure the VM harness (scripts/vcan_vm.sh): boot time, Python import time and
python-can round trips inside the VM.  Figures are medians of --repeats runs.

Host (default):  python3 scripts/vm/measure.py [--repeats 3] [--boots 3] [--json FILE]
    boots the VM --boots times with `true` (boot-to-command time, as timed by the
    harness with NETSUSP_VM_TIMING=1), then once more running this script with
    --guest under the project's venv python, and prints a summary.
Guest:           scripts/vcan_vm.sh .venv/bin/python scripts/vm/measure.py --guest
    prints one JSON object with the in-VM figures.

Only the standard library is imported at module level so the host side runs with
any python3; the guest side needs python-can (numpy/scipy/cantools are only timed).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HARNESS = ROOT / "scripts" / "vcan_vm.sh"
TIMING_RE = re.compile(
    r"boot-to-command ([\d.]+) s \(guest kernel uptime ([\d.]+) s\), "
    r"command ([\d.]+) s, total ([\d.]+) s"
)
IMPORT_SETS = {
    "python_startup": "pass",
    "import_can": "import can",
    "import_numpy_scipy_can_cantools": "import numpy, scipy, can, cantools",
}


def median(xs: list[float]) -> float:
    return round(statistics.median(xs), 3)


# --------------------------------------------------------------------- guest side
def time_imports(repeats: int) -> dict[str, dict[str, object]]:
    out: dict[str, dict[str, object]] = {}
    for name, code in IMPORT_SETS.items():
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True)
            runs.append(time.perf_counter() - t)
        out[name] = {"median_s": median(runs), "runs_s": [round(r, 3) for r in runs]}
    return out


def ping_pong_same_process(channel: str, n: int) -> float:
    """Round trips/s: bus A sends, bus B receives and answers, A receives."""
    import can

    with (
        can.Bus(interface="socketcan", channel=channel) as a,
        can.Bus(interface="socketcan", channel=channel) as b,
    ):
        req = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
        rsp = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
        t = time.perf_counter()
        for i in range(n):
            req.data[0] = i & 0xFF
            a.send(req)
            m = b.recv(timeout=2.0)
            if m is None or m.arbitration_id != 0x100:
                raise RuntimeError(f"B lost frame {i}")
            b.send(rsp)
            m = a.recv(timeout=2.0)
            if m is None or m.arbitration_id != 0x101:
                raise RuntimeError(f"A lost reply {i}")
        return n / (time.perf_counter() - t)


def echo_server(channel: str, n: int) -> None:
    import can

    with can.Bus(interface="socketcan", channel=channel) as b:
        print("ready", flush=True)
        rsp = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
        got = 0
        while got < n:
            m = b.recv(timeout=5.0)
            if m is None:
                raise SystemExit("echo server: timeout")
            if m.arbitration_id == 0x200:
                got += 1
                b.send(rsp)


def ping_pong_two_processes(channel: str, n: int) -> float:
    """Round trips/s between two processes (the nodes of the system are processes)."""
    import can

    srv = subprocess.Popen(
        [sys.executable, __file__, "--echo-server", channel, str(n)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert srv.stdout is not None
        if srv.stdout.readline().strip() != "ready":
            raise RuntimeError("echo server did not start")
        with can.Bus(interface="socketcan", channel=channel) as a:
            req = can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False)
            t = time.perf_counter()
            for i in range(n):
                a.send(req)
                while True:
                    m = a.recv(timeout=5.0)
                    if m is None:
                        raise RuntimeError(f"lost round trip {i}")
                    if m.arbitration_id == 0x201:
                        break
            rate = n / (time.perf_counter() - t)
        if srv.wait(timeout=30) != 0:
            raise RuntimeError("echo server failed")
        return rate
    finally:
        if srv.poll() is None:
            srv.kill()
            srv.wait()


def guest(repeats: int, n: int, channel: str) -> dict[str, object]:
    res: dict[str, object] = {"python": sys.executable, "repeats": repeats, "frames": n}
    res.update(time_imports(repeats))
    for name, fn in (
        ("round_trips_per_s_one_process", ping_pong_same_process),
        ("round_trips_per_s_two_processes", ping_pong_two_processes),
    ):
        runs = [fn(channel, n) for _ in range(repeats)]
        res[name] = {"median": round(statistics.median(runs), 1),
                     "runs": [round(r, 1) for r in runs]}
    return res


# ---------------------------------------------------------------------- host side
def venv_python() -> str:
    p = ROOT / ".venv" / "bin" / "python"
    return str(p) if p.exists() else sys.executable


def host(repeats: int, boots: int, frames: int) -> dict[str, object]:
    env = dict(os.environ, NETSUSP_VM_TIMING="1")
    b2c, uptime, total = [], [], []
    for _ in range(boots):
        p = subprocess.run([str(HARNESS), "true"], env=env, capture_output=True, text=True)
        m = TIMING_RE.search(p.stderr)
        if p.returncode != 0 or not m:
            raise SystemExit(f"boot run failed (rc {p.returncode}): {p.stderr.strip()}")
        b2c.append(float(m.group(1)))
        uptime.append(float(m.group(2)))
        total.append(float(m.group(4)))
    res: dict[str, object] = {
        "boot_to_command_s": {"median": median(b2c), "runs": b2c},
        "guest_kernel_uptime_at_command_s": {"median": median(uptime), "runs": uptime},
        "vm_true_total_s": {"median": median(total), "runs": total},
    }
    p = subprocess.run(
        [str(HARNESS), venv_python(), str(Path(__file__).resolve()), "--guest",
         "--repeats", str(repeats), "--frames", str(frames)],
        env=env, capture_output=True, text=True,
    )
    if p.returncode != 0:
        raise SystemExit(f"guest run failed (rc {p.returncode}):\n{p.stdout}\n{p.stderr}")
    res["guest"] = json.loads(p.stdout.strip().splitlines()[-1])
    m = TIMING_RE.search(p.stderr)
    if m:
        res["guest_run_total_s"] = float(m.group(4))
    return res


def summary(res: dict[str, object]) -> str:
    g = res["guest"]
    assert isinstance(g, dict)
    lines = [
        f"boot-to-command (median of {len(res['boot_to_command_s']['runs'])}): "  # type: ignore[index]
        f"{res['boot_to_command_s']['median']} s "  # type: ignore[index]
        f"(guest kernel uptime {res['guest_kernel_uptime_at_command_s']['median']} s; "  # type: ignore[index]
        f"`vcan_vm.sh true` total {res['vm_true_total_s']['median']} s)",  # type: ignore[index]
    ]
    for k in IMPORT_SETS:
        lines.append(f"{k}: {g[k]['median_s']} s  runs {g[k]['runs_s']}")
    for k in ("round_trips_per_s_one_process", "round_trips_per_s_two_processes"):
        lines.append(f"{k}: {g[k]['median']}  runs {g[k]['runs']}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--guest", action="store_true", help="run the in-VM measurements")
    ap.add_argument("--echo-server", nargs=2, metavar=("CHANNEL", "N"), help=argparse.SUPPRESS)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--boots", type=int, default=3)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--json", type=Path, help="also write the raw figures here")
    a = ap.parse_args()
    if a.echo_server:
        echo_server(a.echo_server[0], int(a.echo_server[1]))
        return 0
    if a.guest:
        print(json.dumps(guest(a.repeats, a.frames, a.channel)))
        return 0
    res = host(a.repeats, a.boots, a.frames)
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    print(summary(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
