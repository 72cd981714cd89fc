"""Where a node's tick goes: py-spy samples of the four node processes, by layer.

    python -m benchmarks.profile_tick SCENARIO [--transport udp|socketcan] [--rate 1000]

Runs the launcher (``--nodes-only``, on the given tier, which must already be where the
nodes run: inside the VM for socketcan, anywhere for udp) under ``py-spy record
--subprocesses`` and sorts every sample of each node by the innermost frame that names a
layer: python-can's transport, cantools, netsusp's codec, the stage (netsusp_core's loop,
buffers and road, numpy), the node framework, the rest.  Prints a markdown table of the
shares (what docs/nodes.md quotes) and the top self-time lines per node.  py-spy counts
samples only while a thread holds the GIL (``--gil``): the shares are of each
node's Python time; system calls that release the GIL (select, sleep, recvmsg, sendto)
are not in them (the CPU figures of the run reports include them).
"""

from __future__ import annotations

import argparse
import collections
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NODES = ("plant", "sensor", "controller", "injector")
#: (layer, pattern on a frame "function (file:line)"), innermost match wins.
LAYERS = (
    ("python-can receive", r"can/(interfaces/\w+/|bus\.py.*recv|message\.py)|msgpack|recvmsg|"
                           r"nodes/udpbus\.py"),
    ("python-can send", r"can/interfaces/\w+/.*send|packb"),
    ("cantools", r"cantools/"),
    ("netsusp codec (E2E, records)", r"netsusp_core/protocol/"),
    ("stage (loop, buffers, road, numpy)", r"netsusp_core/(loop|buffers|road|controller|plant|"
                                           r"observer)\.py|numpy/"),
    ("node framework", r"nodes/(base|receive|clocks|plant|sensor|controller|injector)\.py"),
)


def layer_of(stack: list[str]) -> str:
    for frame in reversed(stack):
        for name, pattern in LAYERS:
            if re.search(pattern, frame):
                if name == "python-can receive" and re.search(r"send|packb", frame):
                    return "python-can send"
                return name
    return "interpreter and other"


def node_of(stack: list[str]) -> str | None:
    """The node whose process took the sample (py-spy names the process chain first)."""
    for frame in stack:
        if not frame.startswith("process "):
            break
        for node in NODES:
            if f"-m netsusp_nodes.{node} " in frame:
                return node
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--transport", default="udp", choices=("udp", "socketcan"))
    ap.add_argument("--rate", type=int, default=1000, help="py-spy samples per second")
    ap.add_argument("--interface", choices=("netsusp_udp", "udp_multicast"),
                    help="udp tier: python-can's udp_multicast (no kernel filter) instead")
    args = ap.parse_args(argv)
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    work = Path(tempfile.mkdtemp())
    raw = work / "samples.txt"
    # the whole launcher (it makes the run's keys and enters the namespace or the VM)
    launcher = [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", args.scenario,
                "--transport", args.transport, "--results", str(work), "--run-id", "profiled",
                *(["--interface", args.interface] if args.interface else [])]
    subprocess.run([spy, "record", "--gil", "-r", str(args.rate), "-f", "raw", "-o", str(raw),
                    "--subprocesses", "--", *launcher], check=True, capture_output=True)
    shares: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    selfs: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for line in raw.read_text().splitlines():
        stack_text, count = line.rsplit(" ", 1)
        stack = stack_text.split(";")
        node = node_of(stack)
        if node is None or not any("nodes/base.py" in f and "run" in f for f in stack):
            continue  # the launcher, or a node's imports and set-up (not its ticks)
        shares[node][layer_of(stack)] += int(count)
        selfs[node][re.sub(r"^.*?(\S+ \()", r"\1", stack[-1])] += int(count)
    names = [name for name, _ in LAYERS] + ["interpreter and other"]
    print("| layer | " + " | ".join(NODES) + " |")
    print("|---|" + "---|" * len(NODES))
    for name in names:
        cells = []
        for node in NODES:
            total = sum(shares[node].values()) or 1
            cells.append(f"{100 * shares[node][name] / total:.0f} %")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("| samples (on CPU) | " + " | ".join(str(sum(shares[n].values())) for n in NODES) + " |")
    for node in NODES:
        total = sum(selfs[node].values()) or 1
        print(f"\n{node}: top self time")
        for frame, n in selfs[node].most_common(6):
            print(f"  {100 * n / total:4.1f} %  {frame}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
