"""The pane captures of docs/monitor.md: the monitor in tmux at 80x24, fed faults_demo.jsonl.

Run by hand: ``.venv/bin/python tests/data/monitor/capture_pane.py``; prints four captures
(``tmux capture-pane -p``): before the broker exists, at the first fail-safe status after
tick 130, at the end, and after Ctrl-C (with the exit status).  Needs tmux and mosquitto;
uses a tmux server and a broker of its own on a free loopback port.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import time
from pathlib import Path

import aiomqtt

ROOT = Path(__file__).resolve().parents[3]
RUN = "faults_demo-20261217-010000"


def main() -> None:
    msgs = [json.loads(line) for line in (Path(__file__).parent / "faults_demo.jsonl").open()]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sock = f"netsusp-monitor-capture-{os.getpid()}"

    def tmux(*args: str) -> str:
        return subprocess.run(["tmux", "-L", sock, *args], capture_output=True, text=True,
                              timeout=30).stdout

    subprocess.run(["tmux", "-L", sock, "-f", "/dev/null", "new-session", "-d", "-s", "m",
                    "-x", "80", "-y", "24", f"{ROOT}/.venv/bin/netsusp monitor --mqtt "
                    f"127.0.0.1:{port}; echo EXIT=$?; sleep 100"],
                   env={**os.environ, "LANG": "C.UTF-8"}, cwd=ROOT, check=True)
    broker = None
    try:
        time.sleep(8)
        print("=== broker down\n" + tmux("capture-pane", "-p", "-t", "m"))
        broker = subprocess.Popen(["/usr/sbin/mosquitto", "-p", str(port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        first = next(i for i, m in enumerate(msgs) if m["topic"] == "status/plant"
                     and m["payload"]["state"] == "failsafe" and m["payload"]["tick"] > 130)

        async def publish(part: list[dict[str, object]]) -> None:
            async with aiomqtt.Client("127.0.0.1", port) as c:
                for m in part:
                    await c.publish(f"netsusp/{RUN}/{m['topic']}", json.dumps(m["payload"]),
                                    qos=int(str(m["qos"])), retain=bool(m["retain"]))

        time.sleep(10)  # the monitor's backoff reaches the broker
        asyncio.run(publish(msgs[:first + 4]))  # the other nodes' statuses of that tick
        time.sleep(2)
        print("=== mid-run\n" + tmux("capture-pane", "-p", "-t", "m"))
        asyncio.run(publish(msgs[first + 4:]))
        time.sleep(2)
        print("=== end\n" + tmux("capture-pane", "-p", "-t", "m"))
        tmux("send-keys", "-t", "m", "C-c")
        time.sleep(2)
        print("=== after ctrl-c\n" + tmux("capture-pane", "-p", "-t", "m"))
    finally:
        tmux("kill-server")
        if broker is not None:
            broker.terminate()
            broker.wait(30)


if __name__ == "__main__":
    main()
