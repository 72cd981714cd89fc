"""What a node counts of its codec's results: rejections by reason, E2E counters per message.

The codec decides (:class:`~netsusp_core.protocol.DecodeResult`: reason, E2E status, the
counter's gap); a :class:`Tally` fed every result of a checking decode counts them for the
node's heartbeat and report.  What ``lost`` and ``duplicated`` count, on a direct link and
behind the injector: docs/protocol.md, *End-to-end protection*.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, fields

from netsusp_core.errors import ProtocolError
from netsusp_core.protocol import DecodeResult, E2EStatus, ProtocolSpec, Rejection

__all__ = ["STAMP_WINDOW", "E2ECounters", "Tally"]

#: Stamps a stamp-ordered receiver remembers below the highest one received, to tell a
#: late frame (it takes its ``lost`` back) from a copy (``duplicated``).
STAMP_WINDOW = 1024


@dataclass(slots=True)
class E2ECounters:
    """E2E receive counters of one message."""

    ok: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    error: int = 0
    no_new_data: int = 0
    lost: int = 0
    duplicated: int = 0

    @property
    def rejected(self) -> int:
        """Frames that arrived but were not applied."""
        return self.repeated + self.wrong_sequence + self.error

    def snapshot(self) -> dict[str, int]:
        """The counts as a plain dict (for reports)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Stamps:
    """What a stamp-ordered receiver knows of one message's stamps (mod ``modulus``)."""

    __slots__ = ("highest", "seen", "span")

    def __init__(self, stamp: int) -> None:
        self.highest = stamp  # highest stamp received (modular: the newest)
        self.seen = 1  # bit i: stamp highest - i received, i < STAMP_WINDOW
        self.span = 1  # stamps from the lowest received to the highest, both included

    def add(self, stamp: int, modulus: int, c: E2ECounters) -> None:
        """Count ``stamp``'s arrival in ``c.lost`` and ``c.duplicated``."""
        ahead = (stamp - self.highest) % modulus
        if 0 < ahead < modulus // 2:  # newer: the stamps in between are missing (so far)
            c.lost += ahead - 1
            self.seen = ((self.seen << ahead) | 1) & ((1 << STAMP_WINDOW) - 1)
            self.highest, self.span = stamp, self.span + ahead
            return
        back = (modulus - ahead) % modulus  # 0: the highest again
        if back >= STAMP_WINDOW:
            return  # older than the window: cannot tell a copy from a late frame
        if self.seen >> back & 1:
            c.duplicated += 1
            return
        self.seen |= 1 << back
        if back < self.span:  # a late frame: it was counted lost
            c.lost -= 1
        else:  # below the lowest so far: the stamps in between are missing
            c.lost += back - self.span
            self.span = back + 1


class Tally:
    """A node's counts of the results of its codec's checking decodes (``check=True``).

    Parameters
    ----------
    spec : ProtocolSpec
        The codec's DBC: which messages are E2E protected, which stamp-ordered (their
        losses and copies counted by STAMP, mod the signal's ``2**bits``).
    """

    def __init__(self, spec: ProtocolSpec) -> None:
        e2e = {n: m for n, m in spec.messages.items() if m.e2e is not None}
        self._protected = frozenset(e2e)
        self._modulus = {n: 1 << m.signal("STAMP").length for n, m in e2e.items()
                         if m.e2e is not None and m.e2e.sequence == "STAMP"}
        self.rejected: Counter[Rejection] = Counter()
        self._counters: dict[str, E2ECounters] = {}
        self._stamps: dict[str, _Stamps] = {}

    def counters(self, message: str) -> E2ECounters:
        """The live E2E counters of DBC message ``message`` (created at zero)."""
        if message not in self._protected:
            raise ProtocolError(f"E2E: message {message!r} is not E2E protected")
        return self._counters.setdefault(message, E2ECounters())

    def all_counters(self) -> dict[str, E2ECounters]:
        """The counters of every message counted so far, by name."""
        return dict(sorted(self._counters.items()))

    def add(self, result: DecodeResult) -> None:
        """Count one result: its rejection, and its E2E status unless the frame was read
        unverified (a forwarder's, with no key for it: it moved no E2E state)."""
        if result.reason is not None:
            self.rejected[result.reason] += 1
        name, status = result.message, result.status
        if name is None or status is None or (result.ok and result.authenticated is False):
            return
        c = self.counters(name)
        if status is E2EStatus.OK:
            c.ok += 1
            c.lost += result.lost
            if (modulus := self._modulus.get(name)) is not None:
                stamp = getattr(result.record, "stamp", None)
                if isinstance(stamp, int):
                    stamp %= modulus
                    if (track := self._stamps.get(name)) is None:
                        self._stamps[name] = _Stamps(stamp)
                    else:
                        track.add(stamp, modulus, c)
        elif status is E2EStatus.REPEATED:
            c.repeated += 1
        elif status is E2EStatus.WRONG_SEQUENCE:
            c.wrong_sequence += 1
        else:
            c.error += 1

    def no_new_data(self, message: str) -> None:
        """Count that no frame of DBC message ``message`` arrived when one was due."""
        self.counters(message).no_new_data += 1
