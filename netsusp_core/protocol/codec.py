"""Records <-> CAN frames through the DBC: cantools encodes and decodes (strict), the codec
adds stamp wrapping, the E2E header (:mod:`.e2e`), the SecOC trailer (:mod:`.secoc`), the
range check on receive and the injector's TX -> RX forward.  Which record field travels in
which signal: :data:`SAMPLE_LAYOUTS`, :data:`RECORD_FIELDS`; what is refused and how:
docs/protocol.md, *Bad input*.
"""

from __future__ import annotations

import math
import os
from enum import Enum
from typing import Any, Literal, NamedTuple

import can

from netsusp_core.errors import DecodeError, EncodeError, ProtocolError

from .e2e import P11_MAX_COUNTER, E2EChecker, E2EProtector, E2EStatus, p11_crc
from .records import (
    ActuatorCommand,
    EncodableRecord,
    FaultStats,
    Identity,
    NodeId,
    NodeStatus,
    PlantTruth,
    Record,
    SamplePart,
    SensorSample,
    SyncRecord,
    unwrap_stamp,
)
from .secoc import Credentials, SecOCState, Unverified
from .spec import SECOC_HOP_MAC, MessageSpec, ProtocolSpec, load_spec, raw_limits, raw_range

__all__ = ["SAMPLE_LAYOUTS", "sample_frames", "RECORD_FIELDS", "Rejection", "DecodeResult",
           "Codec", "Sample", "Layout"]

Sample = SensorSample | PlantTruth
Layout = tuple[tuple[str, tuple[str, ...]], ...]

_X = ("X1_SUSP_DEFL", "X2_TYRE_DEFL", "X3_SPRUNG_VEL", "X4_UNSPRUNG_VEL", "ROAD_VEL")
#: How a sample travels, per frame format: per frame (logical message, in part order)
#: the signals that carry the sample's values (x1, x2, x3, x4, v), besides its STAMP.
#: Classic CAN needs three 8-byte frames, CAN FD one 16-byte frame; a DBC holds one
#: layout per kind (:func:`sample_frames`).
SAMPLE_LAYOUTS: dict[type[Sample], tuple[Layout, ...]] = {
    SensorSample: (
        (("SENSOR_STATE_A", _X[:2]), ("SENSOR_STATE_B", _X[2:4]), ("ROAD", _X[4:])),
        (("SENSOR_SAMPLE", _X),),
    ),
    PlantTruth: (
        (("PLANT_TRUTH_A", _X[:2]), ("PLANT_TRUTH_B", _X[2:4]), ("PLANT_TRUTH_C", _X[4:])),
        (("PLANT_TRUTH", _X),),
    ),
}
_STATUS = (("node", "NODE"), ("state", "STATE"), ("tick", "TICK"),
           ("e2e_errors", "E2E_ERRORS"), ("deadline_misses", "DEADLINE_MISSES"),
           ("bus_errors", "BUS_ERRORS"), ("reason", "FAILSAFE_REASON"), ("alarm", "ALARM"))
#: One-frame records: logical message -> (record type, (field, signal) pairs).
RECORD_FIELDS: dict[str, tuple[type[Record], tuple[tuple[str, str], ...]]] = {
    "SYNC": (SyncRecord, (("tick", "TICK"), ("period_us", "PERIOD_US"))),
    "ACTUATOR_CMD": (ActuatorCommand, (("stamp", "STAMP"), ("force", "FORCE"),
                                       ("valid", "COMMAND_VALID"))),
    "FAULT_STATS": (FaultStats, (("channel", "CHANNEL"), ("dropped", "DROPPED"),
                                 ("delayed", "DELAYED"), ("corrupted", "CORRUPTED"),
                                 ("duplicated", "DUPLICATED"), ("tick", "TICK"))),
    **{f"NODE_STATUS_{n.name}": (NodeStatus, _STATUS) for n in NodeId},
}
_IDENTITY = {"tx": Identity.TX, "TX": Identity.TX, "rx": Identity.RX, "RX": Identity.RX}
#: sample frame (logical message) -> its value signals
_PART = {name: sigs for layouts in SAMPLE_LAYOUTS.values() for parts in layouts
         for name, sigs in parts}
_LOGICAL = {rec: name for name, (rec, _) in RECORD_FIELDS.items()}


def sample_frames(spec: ProtocolSpec, kind: type[Sample]) -> Layout:
    """The layout of ``kind`` in ``spec``'s DBC: (logical message, value signals) per frame."""
    logical = {m.logical for m in spec.messages.values()}
    for layout in SAMPLE_LAYOUTS[kind]:
        if all(name in logical for name, _ in layout):
            return layout
    names = " or ".join("+".join(n for n, _ in lay) for lay in SAMPLE_LAYOUTS[kind])
    raise ProtocolError(f"DBC: a {kind.__name__} needs the messages {names}")


class Rejection(Enum):
    """Why a received frame was not accepted."""

    UNKNOWN_ID = "UNKNOWN_ID"  #: not in the DBC (or an extended ID)
    FRAME_FORMAT = "FRAME_FORMAT"  #: remote or error frame, or classic/FD unlike the DBC
    WRONG_DLC = "WRONG_DLC"  #: length differs from the DBC's
    E2E_ERROR = "E2E_ERROR"  #: CRC mismatch or invalid counter
    REPEATED = "REPEATED"  #: E2E: same counter as the last accepted frame
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  #: E2E: counter jumped beyond MaxDeltaCounter
    BAD_SIGNAL = "BAD_SIGNAL"  #: a value outside its DBC range or value table
    MALFORMED = "MALFORMED"  #: anything else that made the frame undecodable
    BAD_MAC = "BAD_MAC"  #: SecOC: a MAC does not authenticate it (forged, altered, key, trip)
    REPLAYED = "REPLAYED"  #: SecOC: its freshness value was accepted before (a copy)
    STALE = "STALE"  #: SecOC: an older boot, or a counter below the anti-replay window


class DecodeResult(NamedTuple):
    """Outcome of decoding one frame; ``record`` is None whenever ``reason`` is set."""

    frame_id: int | None
    message: str | None  # DBC message name (None for an unknown ID)
    logical: str | None  # SENSOR_STATE_A for both _TX and _RX
    identity: Identity | None
    record: Record | None
    status: E2EStatus | None  # None for unprotected messages and pre-E2E rejections
    reason: Rejection | None = None
    detail: str = ""
    counter: int | None = None
    #: SecOC: True if the MAC(s) and freshness were verified (the forwarder: the hop tag
    #: of a TX identity); False if read unverified (the forwarder, a frame it holds no key
    #: for); None without security.
    authenticated: bool | None = None
    #: E2E, an accepted frame: how many its counter says were lost just before it.
    lost: int = 0

    @property
    def ok(self) -> bool:
        """True if the frame may be applied."""
        return self.reason is None

    @property
    def error(self) -> DecodeError | None:
        """The rejection as an exception (not raised), or None."""
        return None if self.reason is None else DecodeError(self.reason, self.detail)

    def unwrap(self) -> Record:
        """The record, or raise :class:`DecodeError` naming the rejection."""
        if self.record is None:
            raise DecodeError(self.reason or Rejection.MALFORMED, self.detail)
        return self.record


class _Rejected(Exception):
    """Internal: (reason, detail) of a frame that is not accepted."""


class _Message:
    """One DBC message prepared once: the receive range checks, the wrap rules, the
    trailer's MACs sent as zeros until signed, the record it carries."""

    __slots__ = ("spec", "checks", "wraps", "macs", "part", "fields")

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        # the signals whose DBC range is narrower than their raw field, with cantools'
        # tolerance (|scale| * 1e-6); E2E_COUNTER 15 is an E2E error, found before
        self.checks = [(s.name, float(s.minimum or 0) - abs(s.scale) * 1e-6,
                        float(s.maximum or 0) + abs(s.scale) * 1e-6, set(s.choices or ()))
                       for s in spec.signals if raw_limits(s) != raw_range(s)]
        self.wraps = tuple((name, wrap, 1 << spec.signal(name).length)
                           for name, wrap in spec.wraps.items())
        secoc = spec.secoc
        self.macs = {} if secoc is None else dict.fromkeys(
            ("SECOC_MAC", SECOC_HOP_MAC) if secoc.has_hop_mac else ("SECOC_MAC",), 0)
        self.part = _PART.get(spec.logical)
        self.fields = RECORD_FIELDS.get(spec.logical)

    def record(self, values: dict[str, Any]) -> Record:
        """The record one frame carries (ProtocolError if inconsistent)."""
        if self.part is not None:  # cantools' numbers, range-checked: no second validation
            return SamplePart.decoded(self.spec.logical, values["STAMP"],
                                      tuple(values[s] for s in self.part))
        assert self.fields is not None
        cls, pairs = self.fields
        record = cls(**{f: values[sig] for f, sig in pairs})
        logical = self.spec.logical
        if isinstance(record, NodeStatus) and logical != f"NODE_STATUS_{record.node.name}":
            raise ProtocolError(f"signal NODE is {record.node.name}, the message is {logical}")
        return record


class Codec:
    """Encode records to frames and decode frames to records, through the DBC.

    One instance per node: its E2E sender counters (:attr:`protector`) and receiver state
    (:attr:`checker`) and, with ``security``, its SecOC state (without, an FD frame's trailer
    is sent as zeros and not checked).  What a node counts of the results (rejections by
    reason, E2E counters) is :class:`netsusp_nodes.tally.Tally`'s.

    Parameters
    ----------
    dbc_path : path, optional
        The DBC (default: the classic one shipped with netsusp).
    security : Credentials, optional
        The node's keys (:class:`netsusp_nodes.keyfile.Security`): sign and verify (CAN FD
        only: ProtocolError with a classic DBC).
    spec : ProtocolSpec, optional
        A protocol made from a DBC (instead of ``dbc_path``): one corner of the full car
        (:func:`netsusp_core.canbus.vehicle_bus.corner_specs`).

    Examples
    --------
    >>> codec = Codec()
    >>> (frame,) = codec.encode(ActuatorCommand(stamp=7, force=120.5))
    >>> hex(frame.arbitration_id)
    '0x21'
    >>> Codec().decode(codec.forward(frame)).record
    ActuatorCommand(stamp=7, force=120.5, valid=True)
    """

    def __init__(self, dbc_path: str | os.PathLike[str] | None = None,
                 security: Credentials | None = None, *, spec: ProtocolSpec | None = None
                 ) -> None:
        self.spec: ProtocolSpec = load_spec(dbc_path) if spec is None else spec
        self._messages = {n: _Message(m) for n, m in self.spec.messages.items()}
        self._by_id = {m.spec.frame_id: m for m in self._messages.values()}
        self._layouts = {kind: sample_frames(self.spec, kind) for kind in SAMPLE_LAYOUTS}
        self._resolved: dict[tuple[str, Identity], str] = {}
        _check_mapping(self.spec, self._layouts)
        self.protector = E2EProtector()
        e2e = {n: m.e2e for n, m in self.spec.messages.items() if m.e2e}
        self.checker = E2EChecker({n: e.max_delta_counter for n, e in e2e.items()},
                                  {n for n, e in e2e.items() if e.sequence == "STAMP"})
        self.security = security
        self._secoc = None if security is None else SecOCState(self.spec, security)

    def frame_id(self, message: str) -> int:
        """The CAN ID of DBC message ``message``."""
        return self.spec.message(message).frame_id

    def sample_frames(self, kind: type[Sample]) -> Layout:
        """(logical message, value signals) per frame of a ``kind`` sample in this DBC."""
        return self._layouts[kind]

    def messages(self, kind: type[EncodableRecord],
                 identity: Identity = Identity.TX) -> tuple[str, ...]:
        """The DBC messages that carry one ``kind`` record as ``identity``, in the order
        sent (a sample's three frames, one in CAN FD; one frame for the others but
        NodeStatus, whose message depends on the node).

        >>> Codec().messages(SensorSample, Identity.RX)
        ('SENSOR_STATE_A_RX', 'SENSOR_STATE_B_RX', 'ROAD_RX')
        """
        if kind in self._layouts:
            names = [name for name, _ in self._layouts[kind]]  # type: ignore[index]
        elif kind in _LOGICAL and kind is not NodeStatus:
            names = [_LOGICAL[kind]]  # type: ignore[index]
        else:
            raise ProtocolError(f"{kind.__name__}: no single message carries it")
        return tuple(self.spec.resolve(name, identity).name for name in names)

    def encode(self, record: EncodableRecord, *, identity: Identity | Literal["tx", "rx"] =
               Identity.TX, counter: int | None = None) -> tuple[can.Message, ...]:
        """The frame(s) of ``record``, E2E-protected where the DBC says so.

        A :class:`SensorSample` or :class:`PlantTruth` gives three frames (one in CAN FD),
        every other record one.  ``identity`` picks TX or RX of forwarded messages;
        ``counter`` (0..14) overrides the E2E alive counter.  EncodeError on a value outside
        its signal's range (or not finite), a negative stamp, a bad counter or identity.
        """
        ident = _IDENTITY.get(identity) if isinstance(identity, str) else None
        if ident is None:
            raise EncodeError(f"identity must be 'tx' or 'rx', got {identity!r}")
        frames = []
        for logical, values in _signal_values(record, self._layouts):
            name = self._resolved.get((logical, ident))
            if name is None:  # resolved once per (message, identity)
                try:
                    name = self._resolved[logical, ident] = self.spec.resolve(logical, ident).name
                except ProtocolError as exc:
                    raise EncodeError(str(exc)) from None
            frames.append(self.encode_signals(name, values, counter=counter))
        return tuple(frames)

    def encode_signals(
        self, message: str, values: dict[str, Any], *, counter: int | None = None
    ) -> can.Message:
        """One frame of DBC message ``message`` from its payload signals (low level)."""
        m = self._messages.get(message)
        if m is None:
            raise EncodeError(f"the DBC has no message {message!r}")
        values = dict(values)
        for name, value in values.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise EncodeError(f"message {message}: signal {name} is {value}")
        for name, wrap, modulus in m.wraps:
            raw = values.get(name)
            if isinstance(raw, bool) or not isinstance(raw, int) or raw < 0:
                raise EncodeError(f"message {message}: signal {name} must be an integer >= 0,"
                                  f" got {raw!r}")
            values[name] = min(raw, modulus - 1) if wrap == "SATURATE" else raw % modulus
        e2e, secoc, freshness = m.spec.e2e, m.spec.secoc, 0
        if e2e is not None:
            if counter is None:
                counter = self.protector.next_counter(message)
            if isinstance(counter, bool) or not isinstance(counter, int) or not (
                    0 <= counter <= P11_MAX_COUNTER):
                raise EncodeError(f"message {message}: signal E2E_COUNTER must be an int in "
                                  f"0..{P11_MAX_COUNTER}, got {counter!r}")
            values |= {"E2E_CRC": 0, "E2E_COUNTER": counter}
        if secoc is not None:
            if self._secoc is not None:
                freshness = self._secoc.freshness(m.spec)
            values |= m.macs
            values["SECOC_FRESHNESS"] = freshness
        try:
            data = bytearray(m.spec.db.encode(values, scaling=True, padding=False, strict=True))
        except Exception as exc:  # cantools: EncodeError, KeyError, ValueError, OverflowError
            raise EncodeError(f"message {message}: {exc}") from None
        if e2e is not None:  # the CRC covers the authentic PDU, not the trailer
            data[e2e.crc_byte] = p11_crc(e2e.seed, data[:e2e.length], e2e.crc_byte)
        if secoc is not None and self._secoc is not None:
            self._secoc.sign(m.spec, data, freshness)
        return can.Message(arbitration_id=m.spec.frame_id, is_extended_id=False,
                           dlc=m.spec.length, data=data, is_fd=m.spec.is_fd,
                           bitrate_switch=m.spec.bitrate_switch)

    def forward(self, msg: can.Message) -> can.Message | None:
        """The RX copy of a TX frame (else None): the injector's.  Payload, freshness and
        SECOC_MAC unchanged (the sender's, end to end); with security the hop tag is the
        forwarder's own over the RX data ID (the TX frame's was checked by :meth:`decode`),
        without it the trailer goes as it came."""
        m = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        partner = self.spec.partner(m.spec) if m and m.spec.identity is Identity.TX else None
        if partner is None or msg.is_remote_frame or msg.is_error_frame:
            return None
        data = bytearray(msg.data)
        if self._secoc is not None and (s := partner.secoc) is not None and s.has_hop_mac:
            if len(data) != partner.length:
                return None
            freshness = int.from_bytes(data[s.freshness_byte:s.mac_byte], "big")
            self._secoc.sign(partner, data, freshness, only=SECOC_HOP_MAC)
        return can.Message(timestamp=msg.timestamp, arbitration_id=partner.frame_id,
                           is_extended_id=False, dlc=msg.dlc, data=bytes(data),
                           is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)

    def decode(
        self, msg: can.Message, *, check: bool = True, reference_tick: int | None = None
    ) -> DecodeResult:
        """Decode and check one received frame (the order: docs/protocol.md, *Bad input*);
        never raises on a bad frame.  ``check=False`` keeps no state (for logs): no
        E2E sequence or freshness check.  With ``reference_tick`` the 16-bit stamps and
        ticks are unwrapped to the full tick nearest it (:func:`unwrap_stamp`).
        """
        m, counter, status = None, None, None
        try:
            m = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
            if msg.is_error_frame or msg.is_remote_frame:
                raise _Rejected(Rejection.FRAME_FORMAT, f"frame 0x{msg.arbitration_id:x} is "
                                "not a data frame")
            if m is None:
                ext = " (extended)" if msg.is_extended_id else ""
                raise _Rejected(Rejection.UNKNOWN_ID, f"unknown ID 0x{msg.arbitration_id:03x}"
                                f"{ext}: not in the DBC")
            spec, data = m.spec, bytes(msg.data)
            if bool(msg.is_fd) != spec.is_fd:
                raise _Rejected(Rejection.FRAME_FORMAT, f"message {spec.name}: a "
                                f"{'CAN FD' if msg.is_fd else 'classic'} frame, the DBC has "
                                f"{'CAN FD' if spec.is_fd else 'classic'}")
            if len(data) != spec.length or msg.dlc != spec.length:
                raise _Rejected(Rejection.WRONG_DLC, f"message {spec.name}: DLC {msg.dlc} "
                                f"with {len(data)} data bytes, expected {spec.length}")
            values: dict[str, Any] = m.spec.db.decode(  # type: ignore[assignment]
                data, decode_choices=False, scaling=True)  # numbers, by signal name
            if (e2e := spec.e2e) is not None:
                counter = int(values["E2E_COUNTER"])
                crc = p11_crc(e2e.seed, data[:e2e.length], e2e.crc_byte)
                if crc != values["E2E_CRC"] or counter > P11_MAX_COUNTER:
                    raise _Rejected(Rejection.E2E_ERROR, f"message {spec.name}: E2E_CRC "
                                    f"0x{values['E2E_CRC']:02x} (computed 0x{crc:02x}), "
                                    f"E2E_COUNTER {counter}")
            authenticated = None
            if spec.secoc is not None and self._secoc is not None:
                authenticated = self._secoc.verify(spec, data, check)
            for name, lo, hi, choices in m.checks:
                if not lo <= values[name] <= hi and values[name] not in choices:
                    raise _Rejected(Rejection.BAD_SIGNAL, f"message {spec.name}: signal {name}"
                                    f" value {values[name]} outside its DBC range")
            for name, wrap, modulus in m.wraps if reference_tick is not None else ():
                if wrap == "TICK":
                    values[name] = unwrap_stamp(values[name], reference_tick or 0,
                                                modulus.bit_length() - 1)
            try:
                record = m.record(values)
            except ProtocolError as exc:
                raise _Rejected(Rejection.BAD_SIGNAL, f"message {spec.name}: {exc}") from None
            lost = 0
            if e2e is not None:  # a frame read unverified moves no E2E state either
                status, lost = (self.checker.check(spec.name, counter or 0)
                                if check and authenticated is not False else (E2EStatus.OK, 0))
                if status is not E2EStatus.OK:
                    raise _Rejected(Rejection[status.value], f"message {spec.name}: "
                                    f"E2E_COUNTER {counter}: E2E {status.value}")
            return DecodeResult(msg.arbitration_id, spec.name, spec.logical, spec.identity,
                                record, status, None, "", counter, authenticated, lost)
        except (_Rejected, Unverified) as rejected:
            reason, detail = Rejection(rejected.args[0]), rejected.args[1]
        except Exception as exc:  # trust boundary: a node never dies of a bad frame
            reason, detail = Rejection.MALFORMED, f"undecodable: {type(exc).__name__}: {exc}"
            counter = None
        if m is None:
            return DecodeResult(getattr(msg, "arbitration_id", None), None, None, None, None,
                                None, reason, detail, counter)
        s = m.spec
        if s.e2e is not None and status is None and reason not in _SECOC_REJECTIONS:
            status = E2EStatus.ERROR  # SecOC's rejections are not E2E errors
        return DecodeResult(msg.arbitration_id, s.name, s.logical, s.identity, None, status,
                            reason, detail, counter)


_SECOC_REJECTIONS = frozenset({Rejection.BAD_MAC, Rejection.REPLAYED, Rejection.STALE})


def _signal_values(record: EncodableRecord, layouts: dict[type[Sample], Layout]
                   ) -> list[tuple[str, dict[str, Any]]]:
    """(logical message, payload signal values) for each frame of ``record``."""
    if isinstance(record, SensorSample | PlantTruth):
        values, out = list(record.values), []
        for logical, sigs in layouts[type(record)]:
            out.append((logical, {"STAMP": record.stamp} | dict(zip(sigs, values, strict=False))))
            del values[: len(sigs)]
        return out
    if isinstance(record, SamplePart):
        part = _PART.get(record.message)
        if part is None:
            raise EncodeError(f"SamplePart: {record.message!r} is not a sample frame")
        if len(record.values) != len(part):
            raise EncodeError(f"message {record.message}: {len(part)} values needed "
                              f"({', '.join(part)}), got {len(record.values)}")
        return [(record.message, {"STAMP": record.stamp} | dict(zip(part, record.values,
                                                                     strict=True)))]
    if isinstance(record, NodeStatus):
        logical = f"NODE_STATUS_{record.node.name}"
    elif type(record) in _LOGICAL:
        logical = _LOGICAL[type(record)]
    else:
        raise EncodeError(f"cannot encode {type(record).__name__}: not a netsusp record")
    signals = {sig: getattr(record, f) for f, sig in RECORD_FIELDS[logical][1]}
    return [(logical, {s: int(v) if isinstance(v, bool) else v for s, v in signals.items()})]


def _check_mapping(spec: ProtocolSpec, layouts: dict[type[Sample], Layout]) -> None:
    """The DBC's payload signals must be exactly what the two tables above map."""
    wanted = {name: {"STAMP", *sigs} for parts in layouts.values() for name, sigs in parts}
    wanted |= {name: {sig for _, sig in pairs} for name, (_, pairs) in RECORD_FIELDS.items()}
    logical = {m.logical for m in spec.messages.values()}
    for name in wanted.keys() - logical:
        raise ProtocolError(f"DBC: the protocol needs a message {name}")
    for m in spec.messages.values():
        have = {s.name for s in m.payload_signals}
        if have != wanted.get(m.logical):
            raise ProtocolError(f"DBC: message {m.name} has payload signals {sorted(have)}, "
                                f"the records need {sorted(wanted.get(m.logical, ()))}")
