"""The protocol as read from ``dbc/netsusp.dbc``: loaded once, strict, validated.

:func:`load_spec` parses the DBC with cantools (``strict=True``), checks the
rules this project relies on (classic CAN, standard IDs, fixed-point signals
whose declared range fits their bit field, the E2E Profile 11 header layout,
identical TX/RX layouts and shared data IDs, unique data IDs) and returns a
:class:`ProtocolSpec` of plain, typed descriptions. The result is cached per
file, so every :class:`~netsusp_core.protocol.codec.Codec` of a process shares
one parsed database.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import cantools

from netsusp_core.errors import ProtocolError

from .e2e import DEFAULT_MAX_DELTA_COUNTER, P11_MAX_COUNTER, p11_seed
from .records import Identity

__all__ = [
    "CLASSIC_CAN_MAX_DLC",
    "E2ESpec",
    "SignalSpec",
    "MessageSpec",
    "ProtocolSpec",
    "default_dbc_path",
    "load_spec",
]

CLASSIC_CAN_MAX_DLC = 8
WrapKind = Literal["NONE", "TICK", "COUNT"]
SendType = Literal["PER_TICK", "CYCLIC"]


def default_dbc_path() -> Path:
    """Return the path of the project's DBC, ``<repo>/dbc/netsusp.dbc``."""
    return Path(__file__).resolve().parents[2] / "dbc" / "netsusp.dbc"


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One DBC signal, as the codec, fast path and quantisers need it."""

    name: str
    start: int
    length: int
    byte_order: str
    is_signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    choices: tuple[tuple[int, str], ...]
    wrap: WrapKind
    comment: str
    conversion: str

    @property
    def resolution(self) -> float:
        """Physical value of one raw step, ``|scale|``."""
        return abs(self.scale)

    @property
    def raw_min(self) -> int:
        """Smallest raw value the bit field holds."""
        return -(1 << (self.length - 1)) if self.is_signed else 0

    @property
    def raw_max(self) -> int:
        """Largest raw value the bit field holds."""
        return (1 << (self.length - 1)) - 1 if self.is_signed else (1 << self.length) - 1

    @property
    def is_integer(self) -> bool:
        """True for integer-valued signals (scale 1, offset 0): no quantisation."""
        return self.scale == 1 and self.offset == 0

    @property
    def modulus(self) -> int:
        """``2**length``: the modulus of a wrapping (TICK / COUNT) signal."""
        return 1 << self.length

    def layout_key(self) -> tuple[object, ...]:
        """Everything that defines the signal on the wire (not comments or receivers)."""
        return (
            self.name, self.start, self.length, self.byte_order, self.is_signed, self.scale,
            self.offset, self.minimum, self.maximum, self.unit, self.choices, self.wrap,
        )


@dataclass(frozen=True, slots=True)
class E2ESpec:
    """E2E Profile 11 configuration of one message."""

    data_id: int
    seed: int
    crc_signal: str
    counter_signal: str
    crc_byte: int
    max_delta_counter: int


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """One DBC message."""

    name: str
    frame_id: int
    length: int
    logical: str
    identity: Identity | None
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    signals: tuple[SignalSpec, ...]
    e2e: E2ESpec | None
    send_type: SendType
    cycle_time_ms: int | None
    frames_per_cycle: int
    comment: str

    def signal(self, name: str) -> SignalSpec:
        """Return the signal called ``name``.

        Raises
        ------
        ProtocolError
            If the message has no such signal.
        """
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise ProtocolError(f"message {self.name} has no signal {name!r}")

    @property
    def payload_signals(self) -> tuple[SignalSpec, ...]:
        """Signals other than the E2E header."""
        if self.e2e is None:
            return self.signals
        header = (self.e2e.crc_signal, self.e2e.counter_signal)
        return tuple(s for s in self.signals if s.name not in header)


class ProtocolSpec:
    """The validated protocol of one DBC file.

    Attributes
    ----------
    path : Path
        The DBC file.
    db : cantools.database.can.Database
        The cantools database (loaded once, strict).
    messages : dict of str to MessageSpec
        By message name, in DBC order.
    by_id : dict of int to MessageSpec
        By standard 11-bit frame ID.
    """

    def __init__(self, path: Path, db: Any, messages: dict[str, MessageSpec]) -> None:
        self.path = path
        self.db = db
        self.messages = messages
        self.by_id = {m.frame_id: m for m in messages.values()}
        self._by_logical: dict[tuple[str, Identity | None], MessageSpec] = {
            (m.logical, m.identity): m for m in messages.values()
        }

    def message(self, name: str) -> MessageSpec:
        """Return message ``name``.

        Raises
        ------
        ProtocolError
            If the DBC has no such message.
        """
        try:
            return self.messages[name]
        except KeyError:
            raise ProtocolError(f"the DBC has no message {name!r}") from None

    def resolve(self, logical: str, identity: Identity) -> MessageSpec:
        """Return the message for a logical message and identity.

        Messages that are not forwarded by the fault injector have a single
        identity and are returned for ``Identity.TX`` only.

        Raises
        ------
        ProtocolError
            If no such message exists.
        """
        spec = self._by_logical.get((logical, identity))
        if spec is not None:
            return spec
        spec = self._by_logical.get((logical, None))
        if spec is not None and identity is Identity.TX:
            return spec
        if spec is not None:
            raise ProtocolError(
                f"message {logical} is not forwarded by the fault injector: it has no "
                f"{identity.name} identity"
            )
        raise ProtocolError(f"the DBC has no message {logical!r}")

    def partner(self, spec: MessageSpec) -> MessageSpec | None:
        """Return the other identity of a forwarded message (TX <-> RX), else None."""
        if spec.identity is None:
            return None
        other = Identity.RX if spec.identity is Identity.TX else Identity.TX
        return self._by_logical.get((spec.logical, other))

    def logical_names(self) -> tuple[str, ...]:
        """Return every logical message name once, in DBC order."""
        seen: dict[str, None] = {}
        for m in self.messages.values():
            seen.setdefault(m.logical, None)
        return tuple(seen)


def _attribute(obj: Any, db: Any, name: str) -> Any:
    """Return a DBC attribute of ``obj`` (message or signal), or its declared default.

    ENUM attributes are returned as their label.
    """
    definitions = db.dbc.attribute_definitions if db.dbc is not None else {}
    definition = definitions.get(name)
    attrs = obj.dbc.attributes if obj.dbc is not None else {}
    if name in attrs:
        value = attrs[name].value
    elif definition is not None:
        value = definition.default_value
    else:
        return None
    if definition is not None and definition.type_name == "ENUM":
        choices = list(definition.choices or [])
        if isinstance(value, int) and 0 <= value < len(choices):
            return choices[value]
    return value


def _fail(message: str, what: str) -> ProtocolError:
    return ProtocolError(f"DBC: message {message}: {what}")


def _signal_spec(msg: Any, sig: Any, db: Any) -> SignalSpec:
    name = f"{msg.name}.{sig.name}"
    if sig.is_float:
        raise _fail(msg.name, f"signal {sig.name} is a float signal; netsusp uses fixed point")
    if sig.is_multiplexer or sig.multiplexer_ids:
        raise _fail(msg.name, f"signal {sig.name} is multiplexed; netsusp does not use muxing")
    if sig.minimum is None or sig.maximum is None:
        raise _fail(msg.name, f"signal {sig.name} has no [min|max] range")
    wrap = _attribute(sig, db, "NetsuspWrap") or "NONE"
    if wrap not in ("NONE", "TICK", "COUNT"):
        raise _fail(msg.name, f"signal {sig.name} has NetsuspWrap {wrap!r}")
    choices = tuple(sorted((int(k), str(v)) for k, v in (sig.choices or {}).items()))
    spec = SignalSpec(
        name=sig.name,
        start=int(sig.start),
        length=int(sig.length),
        byte_order=str(sig.byte_order),
        is_signed=bool(sig.is_signed),
        scale=sig.scale,
        offset=sig.offset,
        minimum=float(sig.minimum),
        maximum=float(sig.maximum),
        unit=sig.unit or "",
        choices=choices,
        wrap=cast(WrapKind, wrap),
        comment=sig.comment or "",
        conversion=type(sig.conversion).__name__,
    )
    # The declared range, widened by cantools' own tolerance, must round into
    # the bit field: then a strictly encoded value can never wrap silently.
    tol = abs(spec.scale) * 1e-6
    lo, hi = sorted(
        (
            round((spec.minimum - tol - spec.offset) / spec.scale),
            round((spec.maximum + tol - spec.offset) / spec.scale),
        )
    )
    if lo < spec.raw_min or hi > spec.raw_max:
        raise ProtocolError(
            f"DBC: signal {name} range [{spec.minimum}, {spec.maximum}] does not fit its "
            f"{'signed' if spec.is_signed else 'unsigned'} {spec.length}-bit field "
            f"(raw {lo}..{hi}, field {spec.raw_min}..{spec.raw_max})"
        )
    if not math.isfinite(spec.scale) or spec.scale == 0:
        raise ProtocolError(f"DBC: signal {name} has scale {spec.scale}")
    if wrap != "NONE" and (
        spec.is_signed or not spec.is_integer or spec.minimum != 0
        or spec.maximum != spec.raw_max
    ):
        raise ProtocolError(
            f"DBC: signal {name} wraps ({wrap}) so it must be unsigned, scale 1, offset 0, "
            f"range [0, {spec.raw_max}]"
        )
    return spec


def _e2e_spec(msg: Any, db: Any, signals: tuple[SignalSpec, ...]) -> E2ESpec | None:
    profile = _attribute(msg, db, "E2EProfile") or "NONE"
    if profile == "NONE":
        return None
    if profile != "P11_BOTH":
        raise _fail(msg.name, f"E2EProfile {profile!r} is not supported (use P11_BOTH)")
    data_id = _attribute(msg, db, "E2EDataId")
    if not isinstance(data_id, int) or not 0 <= data_id <= 0xFFFF:
        raise _fail(msg.name, f"E2EDataId {data_id!r} is not a 16-bit integer")
    max_delta = _attribute(msg, db, "E2EMaxDeltaCounter")
    if max_delta is None:
        max_delta = DEFAULT_MAX_DELTA_COUNTER
    by_name = {s.name: s for s in signals}
    crc = by_name.get("E2E_CRC")
    counter = by_name.get("E2E_COUNTER")
    if crc is None or counter is None:
        raise _fail(msg.name, "E2E-protected messages need signals E2E_CRC and E2E_COUNTER")
    if (
        crc.length != 8 or crc.is_signed or not crc.is_integer
        or crc.byte_order != "little_endian" or crc.start % 8 != 0
    ):
        raise _fail(msg.name, "E2E_CRC must be an unsigned, byte-aligned 8-bit Intel signal")
    if (
        counter.length != 4 or counter.is_signed or not counter.is_integer
        or counter.byte_order != "little_endian" or counter.start % 4 != 0
    ):
        raise _fail(msg.name, "E2E_COUNTER must be an unsigned, nibble-aligned 4-bit Intel signal")
    if counter.minimum != 0 or counter.maximum != P11_MAX_COUNTER:
        raise _fail(msg.name, f"E2E_COUNTER range must be [0|{P11_MAX_COUNTER}] (Profile 11)")
    return E2ESpec(
        data_id=data_id,
        seed=p11_seed(data_id),
        crc_signal=crc.name,
        counter_signal=counter.name,
        crc_byte=crc.start // 8,
        max_delta_counter=int(max_delta),
    )


def _build(path: Path) -> ProtocolSpec:
    db: Any
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except OSError as exc:
        raise ProtocolError(f"DBC: cannot read {path}: {exc}") from exc
    except Exception as exc:  # cantools raises several unrelated types on bad files
        raise ProtocolError(f"DBC: {path} is not a valid strict DBC: {exc}") from exc

    names = {m.name for m in db.messages}
    messages: dict[str, MessageSpec] = {}
    for msg in db.messages:
        if msg.is_extended_frame or msg.frame_id > 0x7FF:
            raise _fail(msg.name, "netsusp uses standard 11-bit IDs only")
        if msg.is_fd or msg.is_container or msg.length > CLASSIC_CAN_MAX_DLC:
            raise _fail(msg.name, "netsusp uses classic CAN frames of at most 8 bytes")
        signals = tuple(_signal_spec(msg, s, db) for s in msg.signals)
        identity: Identity | None = None
        logical = msg.name
        for suffix, ident, other in (("_TX", Identity.TX, "_RX"), ("_RX", Identity.RX, "_TX")):
            if msg.name.endswith(suffix) and msg.name[: -len(suffix)] + other in names:
                identity, logical = ident, msg.name[: -len(suffix)]
        send_type = _attribute(msg, db, "NetsuspSendType") or "PER_TICK"
        if send_type not in ("PER_TICK", "CYCLIC"):
            raise _fail(msg.name, f"NetsuspSendType {send_type!r}")
        cycle = msg.cycle_time
        if send_type == "CYCLIC" and not cycle:
            raise _fail(msg.name, "a CYCLIC message needs GenMsgCycleTime > 0")
        frames_per_cycle = _attribute(msg, db, "NetsuspFramesPerCycle") or 1
        receivers = sorted({r for s in msg.signals for r in s.receivers})
        messages[msg.name] = MessageSpec(
            name=msg.name,
            frame_id=int(msg.frame_id),
            length=int(msg.length),
            logical=logical,
            identity=identity,
            senders=tuple(msg.senders),
            receivers=tuple(receivers),
            signals=signals,
            e2e=_e2e_spec(msg, db, signals),
            send_type=cast(SendType, send_type),
            cycle_time_ms=int(cycle) if cycle else None,
            frames_per_cycle=int(frames_per_cycle),
            comment=msg.comment or "",
        )

    spec = ProtocolSpec(path, db, messages)
    data_ids: dict[int, str] = {}
    for m in messages.values():
        partner = spec.partner(m)
        if partner is not None:
            if [s.layout_key() for s in m.signals] != [s.layout_key() for s in partner.signals]:
                raise _fail(m.name, f"layout differs from its other identity {partner.name}")
            if m.length != partner.length or m.e2e != partner.e2e:
                raise _fail(m.name, f"length or E2E settings differ from {partner.name}")
        if m.e2e is not None:
            owner = data_ids.setdefault(m.e2e.data_id, m.logical)
            if owner != m.logical:
                raise _fail(
                    m.name, f"E2EDataId 0x{m.e2e.data_id:04x} is also used by {owner}"
                )
    return spec


@functools.lru_cache(maxsize=8)
def _cached(path: str) -> ProtocolSpec:
    return _build(Path(path))


def load_spec(path: str | os.PathLike[str] | None = None) -> ProtocolSpec:
    """Load, validate and cache the protocol definition.

    Parameters
    ----------
    path : path-like, optional
        DBC file; default :func:`default_dbc_path`.

    Returns
    -------
    ProtocolSpec
        Shared by every caller that names the same file.

    Raises
    ------
    ProtocolError
        If the file cannot be read, is not a strict DBC, or breaks a netsusp rule
        (the message names the message and signal).
    """
    resolved = Path(path) if path is not None else default_dbc_path()
    return _cached(str(resolved.resolve()))
