"""SecOC-style authentication of the CAN FD frames: AES-CMAC/32 tags and freshness.

The trailer (SECOC_FRESHNESS, SECOC_MAC, on forwarded messages SECOC_HOP_MAC), what each
MAC covers and the freshness value ``trip | boot | counter`` are defined in
docs/security.md (its first table, *The hop MAC*, *Freshness and the anti-replay window*).
The keys come in from outside (:class:`Credentials`; key files and link-key derivation
are :mod:`netsusp_nodes.keyfile`'s); nothing here reads a clock or draws random numbers.
"""

from __future__ import annotations

import hmac
from typing import Literal, Protocol

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from netsusp_core.errors import EncodeError, ProtocolError, SecurityError

from .spec import MessageSpec, ProtocolSpec

__all__ = ["KEY_BYTES", "MAC_BYTES", "BOOT_BITS", "COUNTER_BITS", "MAX_BOOT",
           "MAX_COUNTER", "MAX_TRIP", "REPLAY_WINDOW", "FIRST_WINDOW", "Authenticator",
           "FreshnessWindow", "Credentials", "SecOCState"]

KEY_BYTES = 16  #: AES-128: 16 bytes (32 hex digits) per sender
MAC_BYTES = 4  #: the MAC on the wire: AES-CMAC truncated to its first 32 bits
BOOT_BITS, COUNTER_BITS, TRIP_BITS = 4, 28, 32
MAX_BOOT, MAX_COUNTER, MAX_TRIP = ((1 << bits) - 1 for bits in (BOOT_BITS, COUNTER_BITS, TRIP_BITS))
#: Anti-replay window: counters up to 63 below the highest accepted may still arrive once.
REPLAY_WINDOW = 64
#: The highest first counter of a (sender, SecOCDataId) a receiver that starts with the run
#: (boot 0) accepts: 400 s of start-up heartbeats at 100 ms (docs/security.md, *Freshness*).
FIRST_WINDOW = 4096


class Authenticator:
    """AES-CMAC/32 with one key, the CMAC state prepared once (a copy per frame)."""

    __slots__ = ("_base",)

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise SecurityError(f"SecOC: key of {len(key)} bytes, expected {KEY_BYTES}")
        self._base = cmac.CMAC(algorithms.AES(bytes(key)))

    def mac(self, data_id: int, pdu: bytes | bytearray, trip: int, freshness32: int) -> bytes:
        """The 4 MAC bytes of one frame: CMAC over data ID, PDU, full freshness value."""
        mac = self._base.copy()
        mac.update(data_id.to_bytes(2, "big") + bytes(pdu)
                   + (trip << 32 | freshness32).to_bytes(8, "big"))
        return mac.finalize()[:MAC_BYTES]


class FreshnessWindow:
    """What a receiver knows of one (sender, SecOCDataId): boot, highest counter, window;
    checked only after the MAC is good, by the rules of docs/security.md, *Freshness and
    the anti-replay window* (``first``: the highest first counter accepted, None: any).
    """

    __slots__ = ("boot", "first", "highest", "seen")

    def __init__(self, first: int | None = FIRST_WINDOW) -> None:
        self.boot: int | None = None
        self.first = first
        self.highest = 0
        self.seen = 0  # bit i: counter highest - i accepted

    def check(self, boot: int, counter: int) -> Literal["REPLAYED", "STALE"] | None:
        """None if the frame is fresh (the state records it), else why not."""
        if self.boot is None or boot > self.boot:
            if self.first is not None and counter > self.first:
                return "STALE"
            self.boot, self.highest, self.seen = boot, counter, 1
            return None
        if boot < self.boot:
            return "STALE"
        if counter > self.highest:
            self.seen = ((self.seen << (counter - self.highest)) | 1) & ((1 << REPLAY_WINDOW) - 1)
            self.highest = counter
            return None
        back = self.highest - counter
        if back >= REPLAY_WINDOW:
            return "STALE"
        if self.seen >> back & 1:
            return "REPLAYED"
        self.seen |= 1 << back
        return None


class Credentials(Protocol):
    """What a codec signs and verifies with (:class:`netsusp_nodes.keyfile.Security`): the
    node it is (key-file name, ``plant`` ...), trip and boot of its freshness values, and
    the 16-byte keys it holds (None: not held)."""

    @property
    def node_name(self) -> str: ...
    @property
    def trip(self) -> int | None: ...
    @property
    def boot(self) -> int: ...
    def key(self, node: str) -> bytes | None: ...
    def link_key(self, sender: str, forwarder: str) -> bytes | None: ...


class Unverified(Exception):
    """Internal: (reason, detail) of a frame :meth:`SecOCState.verify` refuses; the reason
    is a :class:`~netsusp_core.protocol.Rejection` value: BAD_MAC, REPLAYED or STALE."""


#: A tag a codec makes and checks: (signal, authenticator, byte offset, data ID, whose).
_Tag = tuple[str, "Authenticator", int, int, str]


class SecOCState:
    """A codec's SecOC state: the tags it makes and checks per message, the next freshness
    counter per SecOCDataId, a :class:`FreshnessWindow` per (signer, SecOCDataId).

    Whose key makes which tag, and who checks which: docs/security.md, *The hop MAC*.  A
    codec checks every tag it holds the key of, MACs before freshness (a forged frame
    changes no state); the forwarder reads what it holds no key for unverified.
    ProtocolError for a classic DBC or an unauthenticated message, SecurityError for a
    receiver short of a key.
    """

    def __init__(self, spec: ProtocolSpec, security: Credentials) -> None:
        if not spec.is_fd:
            raise ProtocolError(
                f"Codec: {spec.path.name}: classic frames have no room for a MAC "
                "(ACTUATOR_CMD uses 53 of its 64 bits; a 32-bit MAC and a 32-bit freshness "
                'value need 64 more): authenticate CAN FD frames, frame_format = "fd" '
                "(docs/security.md)")
        plain = sorted(m.name for m in spec.messages.values() if m.secoc is None)
        if plain:
            raise ProtocolError(f"Codec: {spec.path.name}: security needs every message "
                                f"authenticated (SecOCProfile CMAC32); not: {', '.join(plain)}")
        node = security.node_name
        self.signer, self.trip = node.upper(), int(security.trip or 0)
        self._boot, self._forwarder = security.boot << COUNTER_BITS, node.upper() in spec.forwarders
        self._first = FIRST_WINDOW if security.boot == 0 else None  # restarted: joins late
        #: per message, the tags this codec makes and checks; none: it holds no key for it
        self._tags: dict[str, list[_Tag]] = {}
        for m in spec.messages.values():
            s, tags = m.secoc, self._tags.setdefault(m.name, [])
            assert s is not None
            signer, forwarder = s.signer.lower(), s.forwarder.lower()
            if (key := security.key(signer)) is not None:
                tags.append(("SECOC_MAC", Authenticator(key), s.mac_byte, s.end_to_end_id,
                             f"{signer}'s"))
            if s.has_hop_mac:
                hop = security.key(forwarder) if s.rx else security.link_key(signer, forwarder)
                if hop is not None:
                    tags.append(("SECOC_HOP_MAC", Authenticator(hop), s.hop_mac_byte, s.data_id,
                                 f"{forwarder}'s" if s.rx else
                                 f"{signer}'s for {forwarder} (link key)"))
                elif s.rx and tags and node.upper() in m.db.receivers:
                    raise SecurityError(f"Codec: node {node}: {m.name} is the {forwarder}'s "
                                        f"to forward: verifying it needs the {forwarder}'s key")
        self._next: dict[int, int] = {}  # the next freshness counter per SecOCDataId
        self._windows: dict[tuple[str, int], FreshnessWindow] = {}

    def freshness(self, m: MessageSpec) -> int:
        """SECOC_FRESHNESS of the next frame of ``m``, boot | counter (EncodeError if this
        codec may not sign it, or its counter is used up)."""
        s = m.secoc
        assert s is not None
        if s.signer != self.signer and not (s.rx and len(self._tags[m.name]) == 2):
            raise EncodeError(f"message {m.name}: signed by {s.signer.lower()}'s key; this "
                              f"codec is {self.signer.lower()}'s and cannot sign it")
        counter = self._next.get(s.end_to_end_id, 0)
        if counter > MAX_COUNTER:
            raise EncodeError(f"message {m.name}: SECOC_FRESHNESS counter used up "
                              f"({MAX_COUNTER + 1} frames): restart with boot + 1, or a new trip")
        return self._boot | counter

    def sign(self, m: MessageSpec, data: bytearray, freshness: int, *,
             only: str | None = None) -> None:
        """Write the tags (``only`` that one) of a frame whose PDU and freshness are final;
        the counter advances unless ``only``."""
        s = m.secoc
        assert s is not None
        pdu = data[:s.pdu_length]
        tags = [t for t in self._tags[m.name] if only in (None, t[0])]
        if only is not None and not tags:
            raise EncodeError(f"message {m.name}: this codec holds no key for its {only}")
        for _, auth, offset, data_id, _ in tags:
            data[offset:offset + MAC_BYTES] = auth.mac(data_id, pdu, self.trip, freshness)
        if only is None:
            self._next[s.end_to_end_id] = (freshness & MAX_COUNTER) + 1

    def verify(self, m: MessageSpec, data: bytes, check: bool) -> bool:
        """Check the tags, then (``check``) the freshness, of a frame of ``m``: True if
        verified, False if this codec is the forwarder and holds no key for it (it reads
        it unverified), else :class:`Unverified`."""
        s, tags = m.secoc, self._tags[m.name]
        assert s is not None
        if not tags or (self._forwarder and s.rx):
            if self._forwarder:
                return False
            raise Unverified("BAD_MAC", f"message {m.name}: no key of its signer "
                                        f"{s.signer.lower()} in this key ring")
        freshness = int.from_bytes(data[s.freshness_byte:s.mac_byte], "big")
        boot, counter = freshness >> COUNTER_BITS, freshness & MAX_COUNTER
        pdu = data[:s.pdu_length]
        for name, auth, offset, data_id, whose in tags:
            got = data[offset:offset + MAC_BYTES]
            if not hmac.compare_digest(auth.mac(data_id, pdu, self.trip, freshness), got):
                raise Unverified("BAD_MAC", f"message {m.name}: {name} 0x{got.hex()} does not "
                                 f"authenticate it as {whose} (trip {self.trip}, boot {boot}, "
                                 f"counter {counter})")
        if check:
            key = (s.signer, s.end_to_end_id)
            window = self._windows.get(key)
            if window is None:
                window = self._windows[key] = FreshnessWindow(self._first)
            known = (window.boot, window.highest)
            verdict = window.check(boot, counter)
            if verdict is not None:
                raise Unverified(verdict, f"message {m.name}: SECOC_FRESHNESS boot {boot} "
                                 f"counter {counter} ({verdict}: {s.signer.lower()} known at "
                                 f"boot {known[0]}, highest counter {known[1]})")
        return True
