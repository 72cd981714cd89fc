"""What a node process needs of its host: dying with the launcher, whether the kernel
has SocketCAN, and whether udp_multicast traffic stays on this machine.

The framework's own plumbing (:mod:`netsusp_nodes.cli` opens buses with it); the run
tooling (:mod:`netsusp_nodes.run`) builds on it: the launcher's tiers, its private
network namespace (:mod:`netsusp_nodes.run.netns`), its supervision.
"""

from __future__ import annotations

import ctypes
import errno
import os
import signal
import socket
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # (the netns helper imports this module: no python-can at run time)
    import can

__all__ = ["PARENT_ENV", "die_with_parent", "socketcan_state", "NamespaceError", "interfaces",
           "is_private", "has_multicast_route", "check_udp_allowed", "deep_receive_queue",
           "set_receive_queue", "UDP_INTERFACES", "start_up_factor"]

#: The environment variable that gives a child process its parent's pid.
PARENT_ENV = "NETSUSP_PARENT_PID"
_PR_SET_PDEATHSIG = 1


#: python-can interfaces that are multicast UDP (a node opens them only in a private
#: network namespace): python-can's own, and the udp tier's filtered one (udpbus.py).
UDP_INTERFACES = ("udp_multicast", "netsusp_udp")


def die_with_parent(sig: int = signal.SIGTERM, parent: int | None = None) -> None:
    """Ask the kernel for ``sig`` when the parent process dies (Linux's
    ``PR_SET_PDEATHSIG``); signal ourselves at once if the parent (``parent``, else
    ``$NETSUSP_PARENT_PID``) is already gone.  A no-op without either (a node started by
    hand) or off Linux.  Also a ``preexec_fn`` (between fork and exec: one syscall)."""
    expected = parent if parent is not None else os.environ.get(PARENT_ENV)
    if not expected or not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the launcher's terminate() still works
        return
    if os.getppid() != int(expected):  # the parent died before prctl: the signal is lost
        os.kill(os.getpid(), sig)


def socketcan_state(channel: str) -> str:
    """'ok', 'no-socketcan' (the kernel has no AF_CAN) or 'no-interface'."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError) as exc:
        if isinstance(exc, AttributeError) or exc.errno in (errno.EAFNOSUPPORT,
                                                            errno.EPROTONOSUPPORT):
            return "no-socketcan"
        raise
    try:
        s.bind((channel,))
    except OSError:
        return "no-interface"
    finally:
        s.close()
    return "ok"


class NamespaceError(OSError):
    """The private network namespace could not be made (the message says why)."""


def interfaces() -> list[str]:
    """Names of the network interfaces this process sees."""
    return sorted(name for _, name in socket.if_nameindex())


def is_private() -> bool:
    """True when loopback is the only interface: no datagram can leave the machine."""
    return interfaces() == ["lo"]


def has_multicast_route(route_table: str = "/proc/net/route") -> bool:
    """True when 224.0.0.0/4 is routed via ``lo`` (what :func:`enter` adds).

    A namespace can be private without it -- a container on ``--network none`` has only
    ``lo`` and no route -- and then the udp tier's group is unreachable (ENETUNREACH).
    /proc/net/route holds addresses as little-endian hex: 224.0.0.0 is ``000000E0``,
    the /4 mask ``000000F0``.
    """
    try:
        rows = Path(route_table).read_text().splitlines()[1:]
    except OSError:
        return False
    return any(f[0] == "lo" and f[1] == "000000E0" and f[7] == "000000F0"
               for f in (row.split() for row in rows) if len(f) > 7)


def check_udp_allowed() -> None:
    """NamespaceError unless udp_multicast traffic stays on this machine (loopback only,
    or ``NETSUSP_UDP_ANY_NETWORK=1`` for a network that is yours to flood)."""
    if not is_private() and not os.environ.get("NETSUSP_UDP_ANY_NETWORK"):
        raise NamespaceError(errno.EPERM, (
            "udp_multicast outside a private network namespace would send the bus to the "
            f"network (interfaces {', '.join(interfaces())}): use make run's --transport udp, "
            "or python -m netsusp_nodes.run.netns CMD (NETSUSP_UDP_ANY_NETWORK=1 if you mean it)"))


def deep_receive_queue(bus: can.BusABC, size: int = 8 << 20) -> None:
    """Ask for an 8 MiB receive queue on ``bus``'s socket (SocketCAN, udp_multicast; the
    kernel caps it at net.core.rmem_max, 4 MiB here, unless we are root: SO_RCVBUFFORCE).

    A flood, or a node or recorder the machine's load holds up for a while, must not push
    the genuine frames out of it: in lockstep a frame lost by the transport stalls the run
    (seen on the udp tier with every attacker at once on a loaded machine: the sensor waited
    30 s for a PLANT_TRUTH its 208 KiB default queue had dropped).  What the recorder loses
    anyway shows in the report (:func:`netsusp_nodes.watch.buslog.missing_frames`)."""
    sock = getattr(bus, "socket", None)  # socketcan
    if sock is None:  # udp_multicast keeps its socket inside a helper object
        sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is not None:
        set_receive_queue(sock, size)


def set_receive_queue(sock: socket.socket, size: int) -> None:
    """``size`` bytes of receive queue on ``sock`` (SO_RCVBUFFORCE as root, else SO_RCVBUF,
    which the kernel caps at net.core.rmem_max); nothing if both are refused."""
    for option in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if option is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, size)
            return
        except OSError:
            continue


def start_up_factor() -> float:
    """How much longer nodes take to start here than natively: 5 inside the qemu VM
    (``NETSUSP_IN_VM``), else 1.

    Under TCG a Python process imports 20-40x slower (docs/vm.md): the plant and the
    controller, which import scipy and compute their designs, come up tens of seconds after
    the sensor and the injector (measured: > 35 s for the full car).  The waits that
    cover peers starting (a node's for its first stage, the launcher's grace before a
    node's first heartbeat) are stretched by this factor; the waits of a running loop are
    not.
    """
    return 5.0 if os.environ.get("NETSUSP_IN_VM") else 1.0
