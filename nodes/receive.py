"""Receiving for a node: frames from its buses, in the node's own thread.

No python-can Notifier: a receive thread woken by every frame (on udp_multicast by the
node's own frames too, looped back) fights the thread that sends for the GIL, and each
hop of the lockstep tick waits for it (docs/nodes.md, *A lean tick*).  Frames of IDs
the node does not read are dropped here; where the backend filters in the kernel
(SocketCAN) they never arrive.  This is bus plumbing: it reads the wall clock only to
bound a blocking wait, as python-can's own ``recv`` does; node logic never sees it.
"""

from __future__ import annotations

import select
import time
from collections.abc import Collection, Iterator, Sequence

import can
from can.typechecking import CanFilter

from netsusp_core.errors import BusError
from netsusp_core.protocol import ProtocolSpec

from .udpbus import sane_frame

__all__ = ["Receiver", "recv_frame", "can_filters"]


def can_filters(spec: ProtocolSpec, *messages: str) -> list[CanFilter]:
    """python-can receive filters passing exactly the named DBC messages."""
    return [{"can_id": spec.message(n).frame_id, "can_mask": 0x7FF, "extended": False}
            for n in messages]


def recv_frame(bus: can.BusABC, timeout: float) -> tuple[can.Message | None, bool]:
    """``bus.recv(timeout)``, and whether a datagram that is no CAN frame was skipped.

    udp_multicast hands python-can whatever arrives on the group; python-can raises
    CanOperationError("could not unpack received message") from whatever unpacking it
    failed with (msgpack's errors; AttributeError for a datagram that is not a map;
    TypeError, ValueError for a map that is no frame).  That is a bad frame, not a dead
    bus: (None, True).  An error from the socket itself (an OSError beneath) is the bus
    failing: BusError.  Every process that reads a udp bus receives through this.
    """
    try:
        msg = bus.recv(timeout)
    except can.CanOperationError as exc:
        if exc.__cause__ is None or isinstance(exc.__cause__, OSError):
            raise BusError(f"receiving on {bus.channel_info} failed: {exc}") from exc
        return None, True
    except can.CanError as exc:
        raise BusError(f"receiving on {bus.channel_info} failed: {exc}") from exc
    if msg is None or _checked(bus):
        return msg, False
    clean = sane_frame(msg)
    return clean, clean is None


_CHECKED: dict[type, bool] = {}


def _checked(bus: can.BusABC) -> bool:
    """Whether ``bus``'s frames need no second check: python-can builds SocketCAN's from the
    kernel's ``can_frame``; ``netsusp_udp`` checks its own (``validated_frames``).  Others
    (``udp_multicast``, the virtual bus) hand on whatever was sent."""
    kind = type(bus)
    known = _CHECKED.get(kind)
    if known is None:
        known = _CHECKED[kind] = bool(getattr(kind, "validated_frames", False)) or (
            kind.__module__.startswith("can.interfaces.socketcan."))
    return known


class Receiver:
    """Frames of the wanted IDs from one or more buses.

    Parameters
    ----------
    buses : sequence of can.BusABC
    wanted : collection of int
        Arbitration IDs the node reads.
    """

    def __init__(self, buses: Sequence[can.BusABC], wanted: Collection[int]) -> None:
        self.buses, self.wanted = tuple(buses), frozenset(wanted)
        try:  # one select() over several buses needs their descriptors
            fds: list[int] | None = [b.fileno() for b in self.buses]
        except NotImplementedError:  # python-can's virtual bus
            fds = None
        self.filenos = fds if fds is not None and all(fd >= 0 for fd in fds) else None
        #: Datagrams python-can could not turn into a frame (udp_multicast), skipped.
        self.undecodable = 0

    def _recv(self, bus: can.BusABC, timeout: float) -> can.Message | None:
        while True:
            msg, malformed = recv_frame(bus, timeout)
            if not malformed:
                return msg
            self.undecodable += 1  # counted as MALFORMED, and the node goes on

    def pending(self) -> Iterator[tuple[can.BusABC, can.Message]]:
        """Every frame received so far, bus by bus (unwanted ones included: the caller
        drops them by ID at no cost to python-can's filter semantics)."""
        for bus in self.buses:
            while (msg := self._recv(bus, 0.0)) is not None:
                yield bus, msg

    def wait(self, timeout: float) -> tuple[can.BusABC, can.Message] | None:
        """The next wanted frame from any bus, or None after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        while True:
            got = self._next(max(0.0, deadline - time.monotonic()))
            if got is None or got[1].arbitration_id in self.wanted:
                return got

    def _next(self, timeout: float) -> tuple[can.BusABC, can.Message] | None:
        if len(self.buses) == 1:
            msg = self._recv(self.buses[0], timeout)
            return None if msg is None else (self.buses[0], msg)
        if self.filenos is not None:
            ready, _, _ = select.select(self.filenos, [], [], timeout)
            for bus, fd in zip(self.buses, self.filenos, strict=True):
                if fd in ready and (msg := self._recv(bus, 0.0)) is not None:
                    return bus, msg
            return None
        deadline = time.monotonic() + timeout  # no descriptors: poll every 0.5 ms
        while True:
            for bus in self.buses:
                if (msg := self._recv(bus, 0.0)) is not None:
                    return bus, msg
            if time.monotonic() >= deadline:
                return None
            time.sleep(min(0.0005, timeout))
