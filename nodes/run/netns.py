"""A private network namespace for python-can's ``udp_multicast`` tier.

``udp_multicast`` carries CAN frames as UDP datagrams to a multicast group; on the
host's own network that traffic could leave the machine.  Inside a fresh network
namespace the only interface is a loopback of its own, so it cannot.  This module
makes one with nothing but the standard library (no ``ip``, no ``unshare`` binary):

1. ``unshare(CLONE_NEWNET)`` (root), else ``unshare(CLONE_NEWUSER | CLONE_NEWNET)``
   with the caller mapped to root inside (unprivileged user namespaces);
2. ``lo`` up with multicast on (``SIOCSIFFLAGS``);
3. a route 224.0.0.0/4 via ``lo`` (``SIOCADDRT``), so the group is reachable;
4. ``net.ipv4.igmp_max_memberships`` (per namespace) raised from 20 to 2048: a
   ``netsusp_udp`` bus joins one group per identifier it reads (:mod:`netsusp_nodes.udpbus`).

Then it ``exec``\\ s the command: every process it starts lives in the namespace.
The same as ``unshare --net sh -c 'ip link set lo up; ip link set lo multicast on;
ip route add 224.0.0.0/4 dev lo; exec CMD'``.

    python -m netsusp_nodes.run.netns CMD [ARG...]
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import fcntl
import os
import socket
import struct
import sys
from collections.abc import Sequence
from pathlib import Path

from ..host import NamespaceError, interfaces, is_private

__all__ = ["UDP_GROUPS", "enter", "main"]

#: (multicast group, UDP port) of each bus of the udp tier: main, gateway, I/O.  The
#: ports differ because Linux delivers a group's datagrams to every socket bound to
#: the port (IP_MULTICAST_ALL), whichever group that socket joined.
UDP_GROUPS = (("239.74.163.2", 43113), ("239.74.163.3", 43114), ("239.74.163.4", 43115))

#: Multicast groups one socket may join in the namespace (the kernel's default is 20).
MAX_MEMBERSHIPS = 2048

_CLONE_NEWNET = 0x40000000
_CLONE_NEWUSER = 0x10000000
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _SIOCADDRT = 0x8913, 0x8914, 0x890B
_IFF_UP, _IFF_MULTICAST, _RTF_UP = 0x1, 0x1000, 0x1


class _SockaddrIn(ctypes.Structure):
    _fields_ = [("family", ctypes.c_ushort), ("port", ctypes.c_ushort),
                ("addr", ctypes.c_uint8 * 4), ("zero", ctypes.c_uint8 * 8)]


class _RtEntry(ctypes.Structure):  # <net/route.h> struct rtentry
    _fields_ = [("pad1", ctypes.c_ulong), ("dst", _SockaddrIn), ("gateway", _SockaddrIn),
                ("genmask", _SockaddrIn), ("flags", ctypes.c_ushort), ("pad2", ctypes.c_short),
                ("pad3", ctypes.c_ulong), ("pad4", ctypes.c_void_p), ("metric", ctypes.c_short),
                ("dev", ctypes.c_char_p), ("mtu", ctypes.c_ulong), ("window", ctypes.c_ulong),
                ("irtt", ctypes.c_ushort)]


def _inet(address: str) -> _SockaddrIn:
    return _SockaddrIn(socket.AF_INET, 0, (ctypes.c_uint8 * 4)(*socket.inet_aton(address)))


def _unshare(libc: ctypes.CDLL) -> None:
    if libc.unshare(_CLONE_NEWNET) == 0:
        return
    first = ctypes.get_errno()
    uid, gid = os.getuid(), os.getgid()
    if first == errno.EPERM and libc.unshare(_CLONE_NEWUSER | _CLONE_NEWNET) == 0:
        Path("/proc/self/setgroups").write_text("deny")
        Path("/proc/self/uid_map").write_text(f"0 {uid} 1")
        Path("/proc/self/gid_map").write_text(f"0 {gid} 1")
        return
    raise NamespaceError(first, "cannot make a private network namespace "
                         f"(unshare: {os.strerror(first)}): run as root, or allow unprivileged "
                         "user namespaces (sysctl kernel.unprivileged_userns_clone=1)")


def enter() -> None:
    """Move this process into a new network namespace with loopback multicast (see above).

    Raises NamespaceError when the kernel refuses (no rights, no namespaces).
    """
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    _unshare(libc)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifreq = struct.pack("16sh22x", b"lo", 0)
        flags = struct.unpack("16sh22x", fcntl.ioctl(s, _SIOCGIFFLAGS, ifreq))[1]
        fcntl.ioctl(s, _SIOCSIFFLAGS, struct.pack("16sh22x", b"lo",
                                                  flags | _IFF_UP | _IFF_MULTICAST))
        route = _RtEntry(dst=_inet("224.0.0.0"), genmask=_inet("240.0.0.0"), flags=_RTF_UP,
                         dev=b"lo")
        if libc.ioctl(s.fileno(), _SIOCADDRT, ctypes.byref(route)) != 0:
            code = ctypes.get_errno()
            if code != errno.EEXIST:
                raise NamespaceError(code, f"route 224.0.0.0/4 dev lo: {os.strerror(code)}")
    if not is_private():  # never multicast on a network that leaves the machine
        raise NamespaceError(errno.EEXIST, f"the new namespace has interfaces {interfaces()}")
    try:  # best effort: without it a bus reading > 20 IDs hears everything (slower only)
        Path("/proc/sys/net/ipv4/igmp_max_memberships").write_text(str(MAX_MEMBERSHIPS))
    except OSError:
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m netsusp_nodes.run.netns CMD...``: run CMD in a private network namespace."""
    cmd = list(sys.argv[1:] if argv is None else argv)
    if not cmd or cmd[0] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 0 if cmd else 2
    try:
        enter()
    except NamespaceError as exc:
        print(f"netsusp-netns: error: {exc.strerror}", file=sys.stderr)
        return 3
    os.environ["NETSUSP_IN_NETNS"] = "1"
    try:
        os.execvp(cmd[0], cmd)
    except OSError as exc:
        print(f"netsusp-netns: error: {cmd[0]}: {exc.strerror}", file=sys.stderr)
        return 127


if __name__ == "__main__":
    raise SystemExit(main())
