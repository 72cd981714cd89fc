"""The protocol as read from the DBC (package data, ``netsusp_dbc``): loaded once with
cantools (strict) and checked against netsusp's rules (docs/protocol.md, *Signals*,
*Authentication*, *End-to-end protection*; each failure names message and signal).

cantools' own objects carry the layout, scaling, ranges, value tables, comments, senders
and receivers (:attr:`MessageSpec.db`, :attr:`MessageSpec.signals`); what is netsusp's is
read from the DBC's attributes once: the wrap rules, E2E and SecOC settings, send type.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import cantools
from cantools.database.can import Message, Signal

import netsusp_dbc
from netsusp_core.errors import ProtocolError

from .e2e import P11_MAX_COUNTER, p11_seed
from .records import Identity

__all__ = ["FD_LENGTHS", "SECOC_TRAILER", "SECOC_HOP_MAC", "E2ESpec", "SecOCSpec",
           "MessageSpec", "ProtocolSpec", "load_spec", "raw_range", "raw_limits"]

#: NetsuspWrap: TICK and COUNT travel mod 2**bits (receivers unwrap or difference them);
#: SATURATE is a counter that sticks at its maximum on encode.
WrapKind = Literal["NONE", "TICK", "COUNT", "SATURATE"]
SendType = Literal["PER_TICK", "CYCLIC"]
#: Data lengths a CAN FD frame can have (DLC 0..15).
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: The SecOC trailer's signals, in frame order: 32 bits each, big-endian (as SecOC
#: serialises freshness value and authenticator), the frame's last 8 bytes.
SECOC_TRAILER = ("SECOC_FRESHNESS", "SECOC_MAC")
#: The hop authenticator after SECOC_MAC on the messages a node forwards
#: (``SecOCProfile`` CMAC32_HOP): the trailer is then the frame's last 12 bytes.
SECOC_HOP_MAC = "SECOC_HOP_MAC"
#: SecOCProfile -> the trailer's signals.
_PROFILES = {"CMAC32": SECOC_TRAILER, "CMAC32_HOP": (*SECOC_TRAILER, SECOC_HOP_MAC)}
_TWIN = {"_TX": (Identity.TX, "_RX"), "_RX": (Identity.RX, "_TX")}


def raw_range(sig: Signal) -> tuple[int, int]:
    """Smallest and largest raw value the bit field of ``sig`` holds."""
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def raw_limits(sig: Signal, tolerance: float = 0.0) -> tuple[int, int]:
    """The raw values of ``[minimum - tolerance, maximum + tolerance]``, ascending (the
    range is set: :func:`load_spec` refuses a signal without one)."""
    lo, hi = sorted(round((v - sig.offset) / sig.scale)
                    for v in (float(sig.minimum or 0) - tolerance,
                              float(sig.maximum or 0) + tolerance))
    return lo, hi


@dataclass(frozen=True, slots=True)
class E2ESpec:
    """E2E Profile 11 settings of one message (all from the DBC's attributes)."""

    data_id: int
    seed: int
    crc_byte: int
    max_delta_counter: int
    #: COUNTER: the counter's sequence is checked; STAMP: receivers order by STAMP instead.
    sequence: Literal["COUNTER", "STAMP"]
    #: Bytes the CRC covers from the start: the whole frame, or the authentic PDU (the
    #: bytes before a SecOC trailer).
    length: int


@dataclass(frozen=True, slots=True)
class SecOCSpec:
    """SecOC settings of one message (``SecOCProfile`` CMAC32 or CMAC32_HOP,
    ``SecOCDataId``) and where its trailer's fields lie."""

    #: This identity's own SecOCDataId (the CAN ID): SECOC_HOP_MAC covers it.
    data_id: int
    #: The DBC node whose key signs it: the sender, or for an RX identity its TX twin's
    #: sender (the injector only forwards).
    signer: str
    #: Bytes before the trailer: the authentic PDU the MACs cover.
    pdu_length: int
    #: CMAC32_HOP: the DBC node that forwards it (its RX identity's transmitter); "" for
    #: CMAC32 (no hop tag).  SECOC_HOP_MAC is, on a TX identity, the signer's tag with its
    #: link key for the forwarder; on an RX identity the forwarder's own.
    forwarder: str
    #: The SecOCDataId SECOC_MAC covers: the TX identity's, whichever identity this is
    #: (end to end).
    end_to_end_id: int
    #: An RX identity (forwarded): its hop tag is the forwarder's.
    rx: bool

    @property
    def has_hop_mac(self) -> bool:
        """True if the trailer ends in SECOC_HOP_MAC (12 bytes; 8 without)."""
        return bool(self.forwarder)

    @property
    def trailer_bytes(self) -> int:
        """SECOC_FRESHNESS + SECOC_MAC (+ SECOC_HOP_MAC): 8 or 12."""
        return 12 if self.forwarder else 8

    @property
    def freshness_byte(self) -> int:
        """Offset of SECOC_FRESHNESS (4 bytes, big-endian)."""
        return self.pdu_length

    @property
    def mac_byte(self) -> int:
        """Offset of SECOC_MAC (4 bytes: the CMAC's first four, in order)."""
        return self.pdu_length + 4

    @property
    def hop_mac_byte(self) -> int:
        """Offset of SECOC_HOP_MAC (4 bytes; meaningful only with :attr:`has_hop_mac`)."""
        return self.pdu_length + 8


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One DBC message; ``logical`` is the name without ``_TX``/``_RX``."""

    name: str
    frame_id: int
    length: int
    logical: str
    identity: Identity | None
    senders: tuple[str, ...]
    #: cantools' signals of the message: layout, scaling, range, unit, value table, comment.
    signals: tuple[Signal, ...]
    e2e: E2ESpec | None
    send_type: SendType
    cycle_time_ms: int | None
    frames_per_cycle: int
    #: A CAN FD frame (``VFrameFormat`` StandardCAN_FD), with bit-rate switch (``CANFD_BRS``).
    is_fd: bool
    bitrate_switch: bool
    #: SecOC authentication (the CAN FD DBC), else None.
    secoc: SecOCSpec | None
    #: The NetsuspWrap of each signal that wraps (the others: NONE).
    wraps: dict[str, WrapKind]
    #: cantools' message: it encodes and decodes; comment and receivers are its.
    db: Message

    def signal(self, name: str) -> Signal:
        """The signal called ``name`` (ProtocolError if there is none)."""
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise ProtocolError(f"message {self.name} has no signal {name!r}")

    @property
    def payload_signals(self) -> tuple[Signal, ...]:
        """Signals other than the E2E header and the SecOC trailer."""
        header = (("E2E_CRC", "E2E_COUNTER") if self.e2e else ()) + (
            _PROFILES["CMAC32_HOP"] if self.secoc else ())
        return tuple(s for s in self.signals if s.name not in header)

    def layout(self) -> list[tuple[object, ...]]:
        """Per signal, everything that defines it on the wire (not comments or receivers):
        name, start, length, byte order, signedness, scale, offset, minimum, maximum, unit,
        value table, wrap."""
        return [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset,
                 s.minimum, s.maximum, s.unit or "",
                 tuple(sorted((int(k), str(v)) for k, v in (s.choices or {}).items())),
                 self.wraps.get(s.name, "NONE")) for s in self.signals]


class ProtocolSpec:
    """The validated protocol of one DBC file: ``messages`` by name, ``by_id`` by frame ID."""

    def __init__(self, path: Path, db: Any, messages: dict[str, MessageSpec]) -> None:
        self.path, self.db, self.messages = path, db, messages
        self.by_id = {m.frame_id: m for m in messages.values()}
        self._by_logical = {(m.logical, m.identity): m for m in messages.values()}
        #: The nodes that send RX identities: they forward what others sent (the injector).
        self.forwarders = frozenset(s for m in messages.values() if m.identity is Identity.RX
                                    for s in m.senders)

    @property
    def is_authenticated(self) -> bool:
        """True if every message carries a SecOC trailer (the CAN FD DBC)."""
        return all(m.secoc is not None for m in self.messages.values())

    @property
    def is_fd(self) -> bool:
        """True if the DBC's frames are CAN FD (the bus must be opened with ``fd=True``)."""
        return any(m.is_fd for m in self.messages.values())

    def message(self, name: str) -> MessageSpec:
        """Message ``name`` (ProtocolError if the DBC has none)."""
        if name not in self.messages:
            raise ProtocolError(f"the DBC has no message {name!r}")
        return self.messages[name]

    def resolve(self, logical: str, identity: Identity = Identity.TX) -> MessageSpec:
        """The message of a logical name and identity; unforwarded ones have TX only."""
        spec, single = (self._by_logical.get((logical, i)) for i in (identity, None))
        if spec is None and identity is Identity.TX:
            spec = single
        if spec is None:
            raise ProtocolError(f"message {logical} is not forwarded: it has no RX identity"
                                if single else f"the DBC has no message {logical!r}")
        return spec

    def partner(self, spec: MessageSpec) -> MessageSpec | None:
        """The other identity of a forwarded message (TX <-> RX), else None."""
        if spec.identity is None:
            return None
        other = Identity.RX if spec.identity is Identity.TX else Identity.TX
        return self._by_logical.get((spec.logical, other))


def _attribute(obj: Any, db: Any, name: str) -> Any:
    """A DBC attribute of a message or signal, else its declared default (ENUMs as labels)."""
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    attrs = obj.dbc.attributes if obj.dbc is not None else {}
    value = attrs[name].value if name in attrs else getattr(definition, "default_value", None)
    if definition is not None and definition.type_name == "ENUM" and isinstance(value, int):
        value = list(definition.choices)[value]
    return value


def _need(ok: object, message: str) -> None:
    """ProtocolError(``message``) unless ``ok``: a DBC that breaks a netsusp rule."""
    if not ok:
        raise ProtocolError(message)


def _signal(msg: Message, sig: Signal, db: Any) -> WrapKind:
    """Check one signal against netsusp's rules; its NetsuspWrap."""
    where = f"DBC: message {msg.name}: signal {sig.name}"
    _need(not (sig.is_float or sig.is_multiplexer or sig.multiplexer_ids),
          f"{where} is float or multiplexed; netsusp uses plain fixed point")
    _need(sig.minimum is not None and sig.maximum is not None, f"{where} has no [min|max] range")
    _need(sig.byte_order == "little_endian" or sig.name in _PROFILES["CMAC32_HOP"],
          f"{where} is big-endian; netsusp signals are Intel (little-endian) but the SecOC trailer")
    wrap = _attribute(sig, db, "NetsuspWrap") or "NONE"
    _need(wrap in ("NONE", "TICK", "COUNT", "SATURATE"), f"{where} has NetsuspWrap {wrap!r}")
    _need(math.isfinite(sig.scale) and sig.scale != 0, f"{where} has scale {sig.scale}")
    # The declared range, widened by cantools' own tolerance (|scale| * 1e-6), must round
    # into the bit field: then a strictly encoded value can never wrap silently.
    lo, hi = raw_limits(sig, abs(sig.scale) * 1e-6)
    raw_lo, raw_hi = raw_range(sig)
    _need(raw_lo <= lo and hi <= raw_hi, f"{where} range [{float(sig.minimum or 0)}, "
          f"{float(sig.maximum or 0)}] does not fit its "
          f"{'signed' if sig.is_signed else 'unsigned'} {sig.length}-bit field "
          f"(raw {lo}..{hi}, field {raw_lo}..{raw_hi})")
    _need(wrap == "NONE" or (not sig.is_signed and (sig.scale, sig.offset) == (1, 0)
                             and sig.minimum == 0 and sig.maximum == raw_hi),
          f"{where} wraps ({wrap}): it must be unsigned, scale 1, offset 0, range [0, {raw_hi}]")
    return cast(WrapKind, wrap)


def _e2e(msg: Message, db: Any, by_name: dict[str, Signal], length: int) -> E2ESpec | None:
    profile = _attribute(msg, db, "E2EProfile") or "NONE"
    if profile == "NONE":
        return None
    where = f"DBC: message {msg.name}"
    _need(profile == "P11_BOTH",
          f"{where}: E2EProfile {profile!r} is not supported (use P11_BOTH)")
    data_id, max_delta = (_attribute(msg, db, a) for a in ("E2EDataId", "E2EMaxDeltaCounter"))
    _need(isinstance(data_id, int) and 0 <= data_id <= 0xFFFF,
          f"{where}: E2EDataId {data_id!r} is not a 16-bit integer")
    _need(isinstance(max_delta, int) and 1 <= max_delta <= P11_MAX_COUNTER,
          f"{where}: E2EMaxDeltaCounter {max_delta!r} outside 1..14")
    crc, counter = by_name.get("E2E_CRC"), by_name.get("E2E_COUNTER")
    if crc is None or counter is None:
        raise ProtocolError(f"{where}: E2E-protected messages need E2E_CRC and E2E_COUNTER")
    for sig, bits, align in ((crc, 8, 8), (counter, 4, 4)):
        _need((sig.length, sig.is_signed, sig.scale, sig.offset, sig.byte_order, sig.start
               % align) == (bits, False, 1, 0, "little_endian", 0),
              f"{where}: {sig.name} must be an unsigned, aligned {bits}-bit Intel signal")
    _need((counter.minimum, counter.maximum) == (0, P11_MAX_COUNTER),
          f"{where}: E2E_COUNTER range must be [0|{P11_MAX_COUNTER}]")
    sequence = _attribute(msg, db, "NetsuspE2ESequence") or "COUNTER"
    _need(sequence == "COUNTER" or (sequence == "STAMP" and "STAMP" in by_name),
          f"{where}: NetsuspE2ESequence {sequence!r} (STAMP needs a STAMP)")
    return E2ESpec(data_id, p11_seed(data_id), crc.start // 8, max_delta,
                   cast(Literal["COUNTER", "STAMP"], sequence), length)


def _secoc(msg: Message, db: Any, by_name: dict[str, Signal], tx: Message | None,
           rx: Message | None) -> SecOCSpec | None:
    """The SecOC trailer: SECOC_FRESHNESS, SECOC_MAC (and, CMAC32_HOP, SECOC_HOP_MAC), 32-bit
    unsigned big-endian, byte-aligned, the frame's last 8 (12) bytes.  ``tx``, ``rx``: the
    cantools messages of its forwarded pair (else None)."""
    profile = _attribute(msg, db, "SecOCProfile") or "NONE"
    where = f"DBC: message {msg.name}"
    if profile == "NONE":
        _need(not any(name in by_name for name in _PROFILES["CMAC32_HOP"]),
              f"{where}: SECOC_* signals without SecOCProfile CMAC32")
        return None
    _need(profile in _PROFILES, f"{where}: SecOCProfile {profile!r} is not supported (use "
          f"{' or '.join(_PROFILES)})")
    _need(msg.is_fd, f"{where}: SecOC needs CAN FD (a classic frame has no room)")
    data_id = _attribute(msg, db, "SecOCDataId")
    _need(not isinstance(data_id, bool) and isinstance(data_id, int) and 0 <= data_id <= 0xFFFF,
          f"{where}: SecOCDataId {data_id!r} is not a 16-bit integer")
    trailer = _PROFILES[profile]
    _need(profile != "CMAC32" or SECOC_HOP_MAC not in by_name,
          f"{where}: {SECOC_HOP_MAC} needs SecOCProfile CMAC32_HOP")
    pdu = int(msg.length) - 4 * len(trailer)
    _need(pdu >= 0, f"{where}: length {msg.length} has no room for the {4 * len(trailer)}-byte "
          "SecOC trailer")
    for i, name in enumerate(trailer):
        sig, first = by_name.get(name), pdu + 4 * i  # big-endian: the MSB is bit 7 of first
        _need(sig is not None and (sig.length, sig.is_signed, sig.scale, sig.offset,
                                   sig.byte_order, sig.start)
              == (32, False, 1, 0, "big_endian", 8 * first + 7),
              f"{where}: {name} must be an unsigned 32-bit big-endian signal in bytes "
              f"{first}..{first + 3} (the SecOC trailer, SecOCProfile {profile})")
    # The trailer's signals now fill its bytes: cantools (strict) refuses any other signal
    # that reaches into them, the E2E header too, so both lie in the authentic PDU.
    _need(profile != "CMAC32_HOP" or (rx is not None and rx.senders), f"{where}: SecOCProfile "
          "CMAC32_HOP needs a forwarded message (a TX/RX pair, the RX identity with a "
          "transmitter: the forwarder)")
    signer = tx.senders if tx is not None else msg.senders  # an RX identity: its TX twin's
    is_rx = rx is not None and msg is rx
    tx_id = _attribute(tx, db, "SecOCDataId") if is_rx else data_id
    return SecOCSpec(data_id, str(signer[0]) if signer else "", pdu,
                     str(rx.senders[0]) if rx is not None and profile == "CMAC32_HOP" else "",
                     int(tx_id) if isinstance(tx_id, int) else data_id, is_rx)


def _message(msg: Message, db: Any, messages: dict[str, Message]) -> MessageSpec:
    where = f"DBC: message {msg.name}"
    _need(not msg.is_extended_frame and msg.frame_id <= 0x7FF,
          f"{where}: netsusp uses standard 11-bit IDs only")
    _need(not msg.is_container and msg.length in (FD_LENGTHS if msg.is_fd else range(9)),
          f"{where}: length {msg.length} is not a {'CAN FD' if msg.is_fd else 'classic CAN'} "
          "frame length")
    wraps: dict[str, WrapKind] = {s.name: w for s in msg.signals
                                  if (w := _signal(msg, s, db)) != "NONE"}
    by_name = {s.name: s for s in msg.signals}
    identity, logical, pair = None, msg.name, {}
    for suffix, (ident, other) in _TWIN.items():
        if msg.name.endswith(suffix) and msg.name[: -len(suffix)] + other in messages:
            identity, logical = ident, msg.name[: -len(suffix)]
            pair = {ident: msg, _TWIN[other][0]: messages[logical + other]}
    secoc = _secoc(msg, db, by_name, pair.get(Identity.TX), pair.get(Identity.RX))
    send_type = _attribute(msg, db, "NetsuspSendType") or "PER_TICK"
    _need(send_type in ("PER_TICK", "CYCLIC"), f"{where}: NetsuspSendType {send_type!r}")
    _need(send_type != "CYCLIC" or msg.cycle_time,
          f"{where}: a CYCLIC message needs GenMsgCycleTime > 0")
    return MessageSpec(
        name=msg.name, frame_id=int(msg.frame_id), length=int(msg.length), logical=logical,
        identity=identity, senders=tuple(msg.senders), signals=tuple(msg.signals),
        e2e=_e2e(msg, db, by_name, secoc.pdu_length if secoc else int(msg.length)),
        send_type=cast(SendType, send_type),
        cycle_time_ms=int(msg.cycle_time) if msg.cycle_time else None,
        frames_per_cycle=int(_attribute(msg, db, "NetsuspFramesPerCycle") or 1),
        is_fd=bool(msg.is_fd),
        bitrate_switch=bool(msg.is_fd) and str(_attribute(msg, db, "CANFD_BRS")) == "1",
        secoc=secoc, wraps=wraps, db=msg,
    )


@functools.lru_cache(maxsize=8)
def _load(path: Path) -> ProtocolSpec:
    try:
        db: Any = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except OSError as exc:
        raise ProtocolError(f"DBC: cannot read {path}: {exc.strerror}") from exc
    except Exception as exc:  # cantools raises several unrelated types on bad files
        raise ProtocolError(f"DBC: {path} is not a valid strict DBC: {exc}") from exc
    by_name = {m.name: m for m in db.messages}
    spec = ProtocolSpec(path, db, {m.name: _message(m, db, by_name) for m in db.messages})
    data_ids: dict[int, str] = {}
    secoc_ids: dict[int, str] = {}
    for m in spec.messages.values():
        where, partner = f"DBC: message {m.name}", spec.partner(m)
        # MaxDeltaCounter may differ: the RX side sees the network's losses and order.
        _need(partner is None or (
            m.layout() == partner.layout() and m.length == partner.length
            and _secoc_kind(m.secoc) == _secoc_kind(partner.secoc)
            and (m.e2e and m.e2e.data_id) == (partner.e2e and partner.e2e.data_id)),
            f"{where}: layout, E2E data ID or SecOC profile differs from "
            f"{partner and partner.name}")
        if m.e2e is not None:
            _need(data_ids.setdefault(m.e2e.data_id, m.logical) == m.logical, f"{where}: "
                  f"E2EDataId 0x{m.e2e.data_id:04x} is also used by {data_ids[m.e2e.data_id]}")
        if m.secoc is not None:
            _need(m.secoc.signer, f"{where}: SecOC needs a transmitter (the signer)")
            _need(secoc_ids.setdefault(m.secoc.data_id, m.name) == m.name, f"{where}: "
                  f"SecOCDataId 0x{m.secoc.data_id:04x} is also used by "
                  f"{secoc_ids[m.secoc.data_id]} (each identity has its own: a MAC binds "
                  "the direction and the hop)")
    return spec


def _secoc_kind(s: SecOCSpec | None) -> tuple[object, ...] | None:
    """What TX and RX twins share of their SecOC: PDU, signer, forwarder (not data IDs)."""
    return None if s is None else (s.pdu_length, s.signer, s.forwarder)


def load_spec(path: str | os.PathLike[str] | None = None) -> ProtocolSpec:
    """Load, validate and cache the protocol (default: the classic DBC shipped with netsusp,
    ``netsusp_dbc.path()``).

    ProtocolError if the file cannot be read, is not a strict DBC or breaks a netsusp
    rule; the message names the message and signal.
    """
    return _load(Path(path if path is not None else netsusp_dbc.path()).resolve())
