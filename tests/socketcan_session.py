"""One session on real SocketCAN (native vcan0, or inside scripts/vcan_vm.sh).

Run by tests/test_nodes_socketcan.py as ``python tests/socketcan_session.py OUT``:
a lockstep run of a fault scenario with can-utils' candump recording beside it, the
candump log decoded by ``python -m cantools decode``, a realtime smoke run, and a check
for left-over node processes.  Everything lands in OUT (on the project's share) for
the test to assert on; booting the VM once for all of it keeps CI short.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, object] = {}
    candump = shutil.which("candump")
    dump = None
    if candump:
        dump_file = (out / "candump.log").open("wb")
        dump = subprocess.Popen([candump, "-L", "vcan0"], stdout=dump_file)
        time.sleep(0.5)
    t0 = time.monotonic()
    lock = subprocess.run(
        [
            sys.executable,
            "-m",
            "nodes.launch",
            "--scenario",
            str(out / "lockstep.toml"),
            "--results",
            str(out),
            "--run-id",
            "lockstep",
            "--no-vm",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    summary["lockstep"] = {
        "rc": lock.returncode,
        "stdout": lock.stdout[-4000:],
        "stderr": lock.stderr[-4000:],
        "wall_s": time.monotonic() - t0,
    }
    if dump is not None:
        time.sleep(0.3)
        dump.terminate()
        dump.wait(5)
        dump_file.close()
        dec = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "netsusp.dbc")],
            stdin=(out / "candump.log").open("rb"),
            capture_output=True,
        )
        (out / "candump_decoded.txt").write_bytes(dec.stdout)
        summary["cantools_decode_rc"] = dec.returncode
    summary["candump"] = bool(candump)
    t0 = time.monotonic()
    gw = subprocess.run(
        [sys.executable, "-m", "nodes.launch", "--scenario",
         str(ROOT / "scenarios" / "table2_d.toml"), "--gateway-channel", "vcan1",
         "--results", str(out), "--run-id", "gateway", "--no-vm"],
        cwd=ROOT, capture_output=True, text=True,
    )
    summary["gateway"] = {"rc": gw.returncode, "stdout": gw.stdout[-4000:],
                          "stderr": gw.stderr[-4000:], "wall_s": time.monotonic() - t0}
    t0 = time.monotonic()
    rt = subprocess.run(
        [
            sys.executable,
            "-m",
            "nodes.launch",
            "--scenario",
            str(ROOT / "scenarios" / "realtime_10ms.toml"),
            "--results",
            str(out),
            "--run-id",
            "realtime",
            "--no-vm",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    summary["realtime"] = {
        "rc": rt.returncode,
        "stdout": rt.stdout[-4000:],
        "stderr": rt.stderr[-4000:],
        "wall_s": time.monotonic() - t0,
    }
    left = subprocess.run(
        ["pgrep", "-f", "-a", "nodes\\.(plant|sensor|controller|injector)"],
        capture_output=True,
        text=True,
    )
    summary["leftover_processes"] = [ln for ln in left.stdout.splitlines() if "pgrep" not in ln]
    (out / "session.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
