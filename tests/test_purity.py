"""netsusp_core stays pure: no wall clock, no printing, no bus outside the CLI shell.

The protocol package may import python-can for its frame type (``can.Message``) but
never opens a bus; randomness may be passed in (a seeded Generator or Random) but no
module-level random function is called.
"""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).parent.parent / "netsusp_core"
SHELL = {"cli.py", "plots.py", "files.py"}
FORBIDDEN_IMPORTS = {"time", "datetime", "socket", "threading", "asyncio", "subprocess"}
GLOBAL_RANDOM = {
    "random",
    "rand",
    "randn",
    "randint",
    "seed",
    "choice",
    "shuffle",
    "uniform",
    "normal",
}
FORBIDDEN_CAN = {"Bus", "interface", "Notifier", "BufferedReader", "ThreadSafeBus"}


def test_core_modules_are_pure() -> None:
    offenders = []
    for path in CORE.rglob("*.py"):
        if path.name in SHELL and path.parent == CORE:
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        where = f"{path.relative_to(CORE)}"
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module.split(".")[0]]
                if names[0] == "can":
                    names += [a.name for a in node.names if a.name in FORBIDDEN_CAN]
            offenders += [
                f"{where}:{node.lineno} import {n}"
                for n in names
                if n in FORBIDDEN_IMPORTS | FORBIDDEN_CAN
            ]
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "print":
                offenders.append(f"{where}:{node.lineno} print()")
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                if node.value.id == "can" and node.attr in FORBIDDEN_CAN:
                    offenders.append(f"{where}:{node.lineno} can.{node.attr}")
                if node.value.id == "random" and node.attr in GLOBAL_RANDOM:
                    offenders.append(
                        f"{where}:{node.lineno} random.{node.attr} (inject a generator)"
                    )
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Attribute)
                and node.value.attr == "random"
                and node.attr in GLOBAL_RANDOM
            ):
                offenders.append(
                    f"{where}:{node.lineno} np.random.{node.attr} (inject a generator)"
                )
    assert not offenders, offenders


NODES = Path(__file__).parent.parent / "nodes"
#: Where the nodes may read the wall clock: the clocks (as defaults), the launcher's shell,
#: the in-process harness's own thread supervision and the receive plumbing (a bound on
#: a blocking wait, as python-can's recv has: also FollowLogBus.recv and the udp tier's
#: FilteredUdpBus._recv_internal, bus backends).
CLOCK_READERS = {"clocks.py", "receive.py", "supervise.py", "launch.py", "network.py",
                 "follow.py", "udpbus.py"}


def test_node_logic_reads_time_only_through_its_clock() -> None:
    offenders = []
    for path in NODES.glob("*.py"):
        if path.name in CLOCK_READERS:
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id == "time" and node.attr in {"monotonic", "time",
                                                                  "perf_counter"}):
                offenders.append(f"{path.name}:{node.lineno} time.{node.attr}")
    assert not offenders, offenders
