"""The udp tier's bus: python-can's ``udp_multicast`` with the kernel filtering by identifier.

``udp_multicast`` sends every frame to one multicast group, so every process on the bus is
woken for every frame and unpacks it (msgpack, a ``can.Message``) before python-can's
software filter drops it: a third of a node's Python time (docs/nodes.md, *A lean tick*).
This bus (python-can interface ``netsusp_udp``) sends each frame twice:

1. to the bus's group on its port P, as ``udp_multicast`` does: the launcher's recorder, a
   watcher, ``can.viewer -i udp_multicast`` see every frame there, unchanged;
2. to the group of its identifier on the filter port P + :data:`FILTER_PORT_OFFSET`
   (:func:`id_group`).

A bus handed exact-ID filters (``set_filters``, as every node is) leaves the bus's group and
joins only the groups of the IDs it reads, on a socket bound to the filter port with
``IP_MULTICAST_ALL`` off: the kernel drops every other frame before any Python runs.
python-can's software filter still runs behind it, so hash-sharing IDs (29-bit ones fold
onto 2**23 groups) change no result.  Filters that are not exact (a mask), none, or a kernel
that refuses more memberships (``net.ipv4.igmp_max_memberships``, 20 by default; the udp
tier's namespace raises it to 2048) leave the bus on its group, receiving everything:
slower, never wrong.

Consequence: a node hears only what a ``netsusp_udp`` bus sends.  A plain ``udp_multicast``
sender reaches the recorder and the watchers, not the nodes: inject with ``-i netsusp_udp``.
"""

from __future__ import annotations

import functools
import ipaddress
import logging
import math
import socket
import struct
import time
from typing import Any

import can
import msgpack  # type: ignore[import-untyped]
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message
from can.typechecking import CanFilters

from .host import set_receive_queue

__all__ = ["FILTER_PORT_OFFSET", "FilteredUdpBus", "exact_ids", "frame_from_datagram",
           "id_group", "sane_frame"]

log = logging.getLogger(__name__)

#: The filter port is the bus's port plus this (the udp tier's buses use 43113-43115).
FILTER_PORT_OFFSET = 1000
#: Linux's IP_MULTICAST_ALL / IPV6_MULTICAST_ALL (not in Python's socket module): off, a
#: socket bound to a port gets only the groups it joined itself, not every group any socket
#: of the host joined on that port.
_IP_MULTICAST_ALL, _IPV6_MULTICAST_ALL = 49, 29
_STD, _EXT = (1 << 11) - 1, (1 << 29) - 1
_IPV4_BASE = int(ipaddress.IPv4Address("239.128.0.0"))  # 239.128.0.0/9, administrative scope
_IPV6_BASE = int(ipaddress.IPv6Address("ff15:6e73:7573:7000::"))  # site scope, "nsusp"


@functools.lru_cache(maxsize=4096)  # a sender looks it up per frame
def id_group(frame_id: int, extended: bool, ipv6: bool = False) -> str:
    """The multicast group of one identifier: 11-bit IDs one each, 29-bit ones folded
    onto the rest of 239.128.0.0/9 (IPv6: ff15:6e73:7573:7000::/64, one each)."""
    if ipv6:
        return str(ipaddress.IPv6Address(_IPV6_BASE + (int(extended) << 32) + frame_id))
    offset = frame_id if not extended else (_STD + 1) + frame_id % ((1 << 23) - _STD - 1)
    return str(ipaddress.IPv4Address(_IPV4_BASE + offset))


def exact_ids(filters: CanFilters | None) -> list[tuple[int, bool]] | None:
    """(ID, extended) of filters that each pass exactly one identifier, or None when any
    passes more (a mask, no ``extended``) or there are none: the bus must hear everything."""
    if not filters:
        return None
    out = []
    for f in filters:
        extended = f.get("extended")
        full = _EXT if extended else _STD
        if extended is None or f["can_mask"] & full != full:
            return None
        out.append((f["can_id"] & full, bool(extended)))
    return out


def _sane_fields(ident: object, extended: object, flags: tuple[object, ...], dlc: object,
                 length: int, fd: object) -> bool:
    """Whether a frame's fields have the types and ranges a CAN frame has: an int ID in
    range for its kind, bool flags, an int DLC (None: from the data) and at most 8 data
    bytes (64 in CAN FD)."""
    return (type(ident) is int and 0 <= ident < (1 << (29 if extended else 11))
            and all(type(f) is bool for f in flags) and (dlc is None or type(dlc) is int)
            and 0 <= length <= (64 if fd else 8))


def sane_frame(msg: can.Message) -> can.Message | None:
    """The frame with every field of the type and range a CAN frame has, rebuilt (the
    sender's ``channel`` dropped: any string on udp_multicast), or None.  python-can's
    ``check`` lets a datagram through with, e.g., a float identifier, which breaks the
    log writers (a recorder killed by "Unknown format code 'X' for float")."""
    try:
        ident, data, stamp = msg.arbitration_id, bytes(msg.data), msg.timestamp
        flags = (msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd,
                 msg.bitrate_switch, msg.error_state_indicator)
        if (not _sane_fields(ident, msg.is_extended_id, flags, msg.dlc, len(data), msg.is_fd)
                or not isinstance(stamp, int | float) or not math.isfinite(stamp)):
            return None
        return can.Message(timestamp=float(stamp), arbitration_id=ident, data=data,
                           dlc=msg.dlc, is_extended_id=msg.is_extended_id,
                           is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                           is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                           error_state_indicator=msg.error_state_indicator, check=True)
    except (TypeError, ValueError, AttributeError, OverflowError):
        return None


_FLAGS = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
          "error_state_indicator")
_DEFAULTS = {"arbitration_id": 0, "is_extended_id": True, "dlc": None, "data": None,
             **dict.fromkeys(_FLAGS[1:], False)}
_KEYS = frozenset((*_DEFAULTS, "timestamp", "channel", "is_rx"))  # can.Message's own


def frame_from_datagram(datagram: bytes, timestamp: float) -> can.Message | None:
    """The frame one udp_multicast datagram carries, checked as :func:`sane_frame` checks
    (the sender's ``timestamp`` and ``channel`` replaced: the arrival, none), built once;
    None for a map that is no sane frame.  Raises what msgpack or python-can raise for a
    datagram that is no frame at all (ValueError, TypeError, AttributeError...), as
    python-can's ``unpack_message`` does: the same datagrams are refused."""
    fields = msgpack.unpackb(datagram, raw=False)
    if not fields.keys() <= _KEYS:  # python-can: TypeError, an unexpected keyword
        raise TypeError(f"not a frame's fields: {sorted(fields.keys() - _KEYS)}")
    f = _DEFAULTS | fields
    ident, ext, dlc, data = f["arbitration_id"], f["is_extended_id"], f["dlc"], f["data"]
    data = b"" if data is None or f["is_remote_frame"] else bytes(data)  # as can.Message
    if not _sane_fields(ident, ext, tuple(f[k] for k in _FLAGS), dlc, len(data), f["is_fd"]):
        return None
    try:
        return can.Message(timestamp=timestamp, arbitration_id=ident, data=data,
                           dlc=dlc, is_extended_id=ext, is_remote_frame=f["is_remote_frame"],
                           is_error_frame=f["is_error_frame"], is_fd=f["is_fd"],
                           bitrate_switch=f["bitrate_switch"],
                           error_state_indicator=f["error_state_indicator"], check=True)
    except ValueError:  # python-can's check: a DLC that does not fit the data
        return None


class FilteredUdpBus(UdpMulticastBus):
    """``udp_multicast`` whose exact-ID filters the kernel applies (module docstring).

    Parameters are :class:`can.interfaces.udp_multicast.UdpMulticastBus`'s; the filter
    port is ``port + FILTER_PORT_OFFSET``.
    """

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv4,
                 port: int = 43113, hop_limit: int = 1, fd: bool = True,
                 **kwargs: Any) -> None:
        self._filter_rx: GeneralPurposeUdpMulticastBus | None = None
        self._joined_main = True
        super().__init__(channel, port, hop_limit, fd=fd, **kwargs)
        self._sender = self._multicast  # joined to the bus's group; sends both copies
        self.channel_info = f"netsusp_udp {channel} port {port}"
        self._ipv6 = self._sender.ip_version == 6
        self._filter_port = port + FILTER_PORT_OFFSET
        self._own_groups_only(self._sender._socket)  # else it hears every group on the port
        self._apply_filters(self._filters)  # BusABC set them before the socket existed

    def _apply_filters(self, filters: CanFilters | None) -> None:
        if not hasattr(self, "_sender"):
            return  # BusABC.__init__, before the socket: __init__ applies them again
        ids = exact_ids(filters)
        if ids is not None and self._listen(ids):
            self._main_group(join=False)
            self._multicast = self._filter_rx  # type: ignore[assignment]
        else:
            self._main_group(join=True)
            self._multicast = self._sender

    def _listen(self, ids: list[tuple[int, bool]]) -> bool:
        """Join exactly ``ids``' groups on the filter socket; False if the kernel refuses."""
        if self._filter_rx is not None:
            self._filter_rx.shutdown()
            self._filter_rx = None
        groups = sorted({id_group(i, ext, self._ipv6) for i, ext in ids})
        try:
            rx = GeneralPurposeUdpMulticastBus(groups[0], self._filter_port,
                                               self._sender.hop_limit)
        except can.CanInitializationError as exc:
            log.warning("no kernel filter on %s (%s): every frame is unpacked",
                        self.channel_info, exc)
            return False
        sock = rx._socket
        try:
            self._own_groups_only(sock)
            for group in groups[1:]:
                self._membership(sock, group, join=True)
            # the same receive queue as the main socket (host.deep_receive_queue ran on it)
            size = self._sender._socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            set_receive_queue(sock, size // 2)  # getsockopt reports the kernel's double
        except OSError as exc:  # ENOBUFS: more than igmp_max_memberships groups
            rx.shutdown()
            log.warning("no kernel filter for %d IDs on %s (%s): every frame is unpacked",
                        len(ids), self.channel_info, exc)
            return False
        self._filter_rx = rx
        return True

    def _own_groups_only(self, sock: socket.socket) -> None:
        if self._ipv6:
            sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
        else:
            sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)

    def _main_group(self, join: bool) -> None:
        """Join or leave the bus's group on the main socket (a no-op if already so); what
        it queued before leaving is dropped (frames from before the filters)."""
        if join == self._joined_main:
            return
        sock = self._sender._socket
        self._membership(sock, self._sender.group, join)
        self._joined_main = join
        if not join:
            sock.setblocking(False)
            try:
                while True:
                    sock.recv(65536)
            except OSError:  # BlockingIOError: empty
                pass
            finally:
                sock.settimeout(self._sender._last_send_timeout)

    def _membership(self, sock: socket.socket, group: str, join: bool) -> None:
        packed = socket.inet_pton(socket.AF_INET6 if self._ipv6 else socket.AF_INET, group)
        if self._ipv6:
            option = socket.IPV6_JOIN_GROUP if join else socket.IPV6_LEAVE_GROUP
            sock.setsockopt(socket.IPPROTO_IPV6, option, packed + struct.pack("@I", 0))
        else:
            option = socket.IP_ADD_MEMBERSHIP if join else socket.IP_DROP_MEMBERSHIP
            sock.setsockopt(socket.IPPROTO_IP, option,
                            packed + struct.pack("@I", socket.INADDR_ANY))

    #: What :meth:`recv` returns is checked (:func:`frame_from_datagram`): a receiver
    #: need not check it again (:func:`netsusp_nodes.receive.recv_frame`).
    validated_frames = True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame the filters pass (python-can's check behind the kernel's: IDs
        that share a group, a bus the kernel could not filter), within ``timeout`` [s].
        Unlike BusABC.recv's own loop, ``timeout=0`` reads on past a frame the filters drop,
        so a node's drain of what is queued stops only when the queue is empty.  A map
        that is no sane frame is skipped; a datagram that is no map raises
        CanOperationError from msgpack's or python-can's error, as udp_multicast does."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            got = self._multicast.recv(left)
            if got is None:
                return None, True
            try:
                msg = frame_from_datagram(got[0], got[2])
            except Exception as exc:  # what msgpack or python-can raise, as udp_multicast
                raise can.CanOperationError("could not unpack received message") from exc
            if msg is None:
                raise can.CanOperationError("could not unpack received message") from (
                    ValueError("not a sane CAN frame"))
            if self.protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
                continue
            if self._matches_filters(msg):
                return msg, True

    @property
    def kernel_filtered(self) -> bool:
        """Whether the kernel filters this bus's frames (exact-ID filters, groups joined)."""
        return self._multicast is not self._sender

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and self.protocol is not can.CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)  # once, for both copies
        self._sender.send(data, timeout)  # the bus's group: python-can's own send
        group = id_group(msg.arbitration_id, msg.is_extended_id, self._ipv6)
        try:
            self._sender._socket.sendto(data, (group, self._filter_port))
        except OSError as exc:
            raise can.CanOperationError(f"failed to send to {group}: {exc}") from exc

    def shutdown(self) -> None:
        if self._filter_rx is not None:
            self._filter_rx.shutdown()
        self._multicast = self._sender  # python-can closes the main socket
        super().shutdown()
