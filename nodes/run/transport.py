"""Which bus the launcher runs the nodes on: the three transport tiers.

=========  ================================================================  ==========
tier       what                                                              SocketCAN
=========  ================================================================  ==========
socketcan  the kernel's SocketCAN here: vcan0 (created if missing), a real   yes
           can0 for hardware in the loop
vm         the same inside a qemu VM whose kernel has it (scripts/vcan_vm.sh) yes
udp        python-can's ``udp_multicast`` inside a private network           no
           namespace (:mod:`netsusp_nodes.run.netns`), filtered by ID in the
           kernel (``netsusp_udp``, :mod:`netsusp_nodes.udpbus`): native speed, nothing
           leaves the machine; candump does not see it, python-can's
           ``can.viewer`` / ``can.logger`` inside the namespace do
=========  ================================================================  ==========

Not told (``--transport``), the launcher takes the first that works, in this order:
native SocketCAN, then the VM (the kernel has no CAN and qemu is installed), then udp.
A bus given with another python-can interface (``-i pcan ...``) is used as it is.  The
nodes are the same on every tier: only their python-can bus options differ.
"""

from __future__ import annotations

import enum
import os
import shutil
import sys
from collections.abc import Sequence
from typing import Any

from netsusp_core.errors import BusError

from ..host import UDP_INTERFACES, socketcan_state
from . import netns
from .supervise import ROOT

__all__ = ["Tier", "choose", "udp_buses", "viewer_hint", "wrapped_command"]


class Tier(enum.StrEnum):
    """The transport tiers, in the order the launcher tries them."""

    SOCKETCAN = "socketcan"
    VM = "vm"
    UDP = "udp"


def _vm_available() -> bool:
    return shutil.which("qemu-system-x86_64") is not None and (
        ROOT / "scripts" / "vcan_vm.sh").exists()


def choose(requested: str | None, config: dict[str, Any]) -> tuple[Tier | None, str]:
    """The tier to run on and one line saying why (None: the bus as configured).

    Raises BusError when the requested tier cannot work here.
    """
    interface, channel = config["interface"], str(config.get("channel"))
    if requested is None and interface not in ("socketcan", *UDP_INTERFACES):
        return None, f"the bus as given ({interface}:{channel})"
    if requested is None and interface in UDP_INTERFACES:
        requested = Tier.UDP
    in_vm = bool(os.environ.get("NETSUSP_IN_VM"))
    state = socketcan_state(channel if interface == "socketcan" else "vcan0")
    real = interface == "socketcan" and not channel.startswith("vcan")
    if real and state == "no-socketcan" and not in_vm and requested != Tier.UDP:
        # a real adapter cannot be in the VM (it has only virtual buses): say so before
        # anything boots
        raise BusError(f"-c {channel}: a real CAN adapter needs this kernel's SocketCAN, and "
                       "this kernel has none (AF_CAN unsupported); the VM and the udp tier "
                       "have only virtual buses: rehearse HIL on a machine with SocketCAN, or "
                       "leave -c out (vcan0 in the VM)")
    if requested is not None:
        tier = Tier(requested)
        if tier is Tier.SOCKETCAN and state == "no-socketcan":
            raise BusError("--transport socketcan: this kernel has no SocketCAN (AF_CAN "
                           "unsupported); --transport vm or udp run anyway")
        if tier is Tier.VM and not in_vm and not _vm_available():
            raise BusError("--transport vm: qemu-system-x86_64 not found (apt-get install "
                           "qemu-system-x86, or scripts/ci_install.sh as root)")
        return tier, f"--transport {tier}"
    if state != "no-socketcan":
        return Tier.SOCKETCAN, "this kernel has SocketCAN"
    if _vm_available():
        return Tier.VM, ("this kernel has no SocketCAN; running the nodes inside a qemu VM "
                         "with real vcan (scripts/vcan_vm.sh, docs/vm.md)")
    return Tier.UDP, ("this kernel has no SocketCAN and qemu is not installed: python-can's "
                      "udp_multicast in a private network namespace (not SocketCAN: candump "
                      "does not see it; for SocketCAN install qemu-system-x86, docs/vm.md)")


def udp_buses(gateway: bool, fd: bool, interface: str = "netsusp_udp") -> list[dict[str, Any]]:
    """python-can configurations of the udp tier's buses: main (and the gateway's).

    ``interface``: ``netsusp_udp`` (the kernel filters by ID, :mod:`netsusp_nodes.udpbus`),
    or python-can's own ``udp_multicast`` when asked for with ``-i`` (every process
    unpacks every frame: BENCHMARKS.md measures one against the other)."""
    groups = netns.UDP_GROUPS[: 2 if gateway else 1]
    return [{"interface": interface, "channel": group, "port": port, "fd": fd}
            for group, port in groups]


def viewer_hint(pid: int) -> str:
    """How to watch the udp tier's main bus from another terminal."""
    group, port = netns.UDP_GROUPS[0]
    return (f"watch it: nsenter --net=/proc/{pid}/ns/net {sys.executable} -m can.viewer "
            f"-i udp_multicast -c {group} --bus-kwargs port={port}")


def wrapped_command(tier: Tier, argv: Sequence[str]) -> list[str]:
    """The launcher's own command line, run inside the tier's environment (VM or
    namespace) for the nodes only; the caller finishes the run on the host."""
    inner = [sys.executable, "-m", "netsusp_nodes.run.launch", *argv,
             "--transport", "socketcan" if tier is Tier.VM else "udp", "--nodes-only"]
    if tier is Tier.VM:
        return [str(ROOT / "scripts" / "vcan_vm.sh"), *inner]
    return [sys.executable, "-m", "netsusp_nodes.run.netns", *inner]
