"""Records <-> CAN frames through the DBC, with E2E Profile 11 protection.

:class:`Codec` is the one entry point the nodes use. It loads the DBC once
(cached, strict), maps typed records (:mod:`.records`) to DBC signals, encodes
them with either the generated fast path (default) or cantools itself, and
protects and checks the E2E header of every protected message. It never opens
a bus: frames are python-can :class:`can.Message` objects.

Decoding never raises on a bad frame: :meth:`Codec.decode` returns a
:class:`DecodeResult` whose :attr:`~DecodeResult.error` names what was wrong
(unknown ID, wrong DLC, CRC mismatch, counter jump, ...), the message and, where
one is to blame, the signal. A result that is not :attr:`~DecodeResult.ok`
carries no record, so it cannot be applied by mistake; receivers treat it as a
dropout. Encoding a value outside its signal's range raises
:class:`~netsusp_core.errors.EncodeError` naming message and signal.
"""

from __future__ import annotations

import functools
import operator
import os
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from enum import Enum, IntEnum
from typing import Any, Literal, NamedTuple, SupportsIndex

import can

from netsusp_core.errors import EncodeError, ProtocolError

from .e2e import P11_MAX_COUNTER, E2EChecker, E2ECounters, E2EProtector, E2EStatus, p11_crc
from .fastpath import CantoolsMessageCodec, MessageCodec, SignalValues, compile_message
from .records import (
    ActuatorCommand,
    EncodableRecord,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    PlantTruthPart,
    Record,
    RoadSample,
    SensorState,
    SensorStatePart,
    SyncRecord,
)
from .spec import MessageSpec, ProtocolSpec, load_spec
from .stamp import unwrap_stamp

__all__ = [
    "FrameError",
    "DecodeResult",
    "Codec",
    "SampleAssembler",
    "SENSOR_STATE_PARTS",
    "PLANT_TRUTH_PARTS",
]

#: Logical messages that carry a SensorState, in part order, with their state signals.
SENSOR_STATE_PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("SENSOR_STATE_A", ("X1_SUSP_DEFL", "X2_TYRE_DEFL")),
    ("SENSOR_STATE_B", ("X3_SPRUNG_VEL", "X4_UNSPRUNG_VEL")),
)
#: Logical messages that carry a PlantTruth, in part order, with their signals.
PLANT_TRUTH_PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("PLANT_TRUTH_A", ("X1_SUSP_DEFL", "X2_TYRE_DEFL")),
    ("PLANT_TRUTH_B", ("X3_SPRUNG_VEL", "X4_UNSPRUNG_VEL")),
    ("PLANT_TRUTH_C", ("ROAD_VEL",)),
)
_NODE_STATUS_SIGNALS = ("NODE", "STATE", "TICK", "E2E_ERRORS", "DEADLINE_MISSES", "BUS_ERRORS")
_FAULT_SIGNALS = ("CHANNEL", "DROPPED", "DELAYED", "CORRUPTED", "DUPLICATED")
#: Payload signals (E2E header excluded) each logical message must have.
_PAYLOAD: dict[str, tuple[str, ...]] = {
    "SYNC": ("TICK", "PERIOD_US"),
    "ACTUATOR_CMD": ("STAMP", "FORCE"),
    "ROAD": ("STAMP", "ROAD_VEL"),
    "FAULT_STATS": _FAULT_SIGNALS,
    **{name: ("STAMP", *sigs) for name, sigs in SENSOR_STATE_PARTS + PLANT_TRUTH_PARTS},
    **{f"NODE_STATUS_{n.name}": _NODE_STATUS_SIGNALS for n in NodeId},
}
_ENUMS: dict[str, type[IntEnum]] = {"NODE": NodeId, "STATE": NodeState, "CHANNEL": FaultChannel}


class FrameError(Enum):
    """Why a received frame was not accepted."""

    #: The ID is not in the DBC (or is an extended ID).
    UNKNOWN_ID = "UNKNOWN_ID"
    #: Remote, error or CAN FD frame: netsusp uses classic data frames only.
    NOT_CLASSIC_DATA = "NOT_CLASSIC_DATA"
    #: DLC or data length differs from the DBC's message length.
    WRONG_DLC = "WRONG_DLC"
    #: E2E check ERROR: CRC mismatch or invalid counter.
    E2E_ERROR = "E2E_ERROR"
    #: E2E check REPEATED: same counter as the last accepted frame.
    REPEATED = "REPEATED"
    #: E2E check WRONG_SEQUENCE: counter jumped beyond MaxDeltaCounter.
    WRONG_SEQUENCE = "WRONG_SEQUENCE"
    #: A decoded signal is outside its DBC range / value table, or inconsistent.
    BAD_SIGNAL = "BAD_SIGNAL"
    #: Anything else that made the frame undecodable.
    MALFORMED = "MALFORMED"


class DecodeResult(NamedTuple):
    """Outcome of decoding one frame (an immutable named tuple, cheap to create).

    Attributes
    ----------
    frame_id : int or None
        The frame's arbitration ID.
    message : str or None
        DBC message name (None for an unknown ID).
    logical : str or None
        Logical message (``SENSOR_STATE_A`` for both ``_TX`` and ``_RX``).
    identity : Identity or None
        TX/RX identity of a forwarded message, else None.
    record : Record or None
        The decoded record; None whenever :attr:`ok` is False.
    status : E2EStatus or None
        E2E check status of a protected message; None for unprotected messages
        and frames rejected before the E2E check (unknown ID, not a data frame).
    error : FrameError or None
        None when the frame is accepted.
    detail : str
        Human-readable reason naming the message and signal.
    counter : int or None
        Received E2E alive counter.
    """

    frame_id: int | None
    message: str | None
    logical: str | None
    identity: Identity | None
    record: Record | None
    status: E2EStatus | None
    error: FrameError | None
    detail: str = ""
    counter: int | None = None

    @property
    def ok(self) -> bool:
        """True if the frame may be applied."""
        return self.error is None


Builder = Callable[[SignalValues], Record]


@dataclass(frozen=True, slots=True)
class _Plan:
    """Everything needed to encode/decode one message, prepared once."""

    spec: MessageSpec
    backend: MessageCodec
    decode: Callable[[bytes], SignalValues]
    wraps: tuple[tuple[str, int], ...]
    checks: tuple[tuple[str, float, float, frozenset[int]], ...]
    build: Builder


def _check_mapping(spec: ProtocolSpec) -> None:
    """Check that the record mapping and the DBC agree on every message and signal."""
    for logical in _PAYLOAD:
        if logical not in spec.logical_names():
            raise ProtocolError(f"DBC: the protocol needs a message {logical}")
    for m in spec.messages.values():
        wanted = _PAYLOAD.get(m.logical)
        if wanted is None:
            raise ProtocolError(f"DBC: message {m.name} is not mapped to any netsusp record")
        have = tuple(s.name for s in m.payload_signals)
        if set(have) != set(wanted):
            raise ProtocolError(
                f"DBC: message {m.name} has payload signals {sorted(have)}, the records need "
                f"{sorted(wanted)}"
            )
        for s in m.signals:
            enum = _ENUMS.get(s.name)
            if enum is not None and dict(s.choices) != {e.value: e.name for e in enum}:
                raise ProtocolError(
                    f"DBC: {m.name}.{s.name} value table {dict(s.choices)} differs from "
                    f"{enum.__name__}"
                )
    for m in spec.messages.values():
        stamp = [s for s in m.signals if s.name == "STAMP"]
        if stamp and stamp[0].wrap != "TICK":
            raise ProtocolError(f"DBC: {m.name}.STAMP must have NetsuspWrap TICK")


def _builder(spec: MessageSpec) -> Builder:
    logical = spec.logical
    for parts, cls in ((SENSOR_STATE_PARTS, SensorStatePart), (PLANT_TRUTH_PARTS, PlantTruthPart)):
        for index, (name, sigs) in enumerate(parts):
            if name == logical:
                get = operator.itemgetter("STAMP", *sigs)

                def build_part(
                    v: SignalValues, _i: int = index,
                    _cls: type[SensorStatePart] | type[PlantTruthPart] = cls,
                    _get: Callable[[SignalValues], tuple[int | float, ...]] = get,
                ) -> Record:
                    stamp, *values = _get(v)
                    return _cls(int(stamp), _i, tuple(values))

                return build_part
    if logical == "SYNC":
        return lambda v: SyncRecord(int(v["TICK"]), int(v["PERIOD_US"]))
    if logical == "ACTUATOR_CMD":
        return lambda v: ActuatorCommand(int(v["STAMP"]), float(v["FORCE"]))
    if logical == "ROAD":
        return lambda v: RoadSample(int(v["STAMP"]), float(v["ROAD_VEL"]))
    if logical == "FAULT_STATS":
        return lambda v: FaultStats(
            FaultChannel(int(v["CHANNEL"])), int(v["DROPPED"]), int(v["DELAYED"]),
            int(v["CORRUPTED"]), int(v["DUPLICATED"]),
        )
    if logical.startswith("NODE_STATUS_"):
        expected = NodeId[logical.removeprefix("NODE_STATUS_")]

        def build_status(v: SignalValues) -> Record:
            node = NodeId(int(v["NODE"]))
            if node is not expected:
                raise ProtocolError(
                    f"message {spec.name}: signal NODE is {node.name}, expected {expected.name}"
                )
            return NodeStatus(
                node, NodeState(int(v["STATE"])), int(v["TICK"]), int(v["E2E_ERRORS"]),
                int(v["DEADLINE_MISSES"]), int(v["BUS_ERRORS"]),
            )

        return build_status
    raise ProtocolError(f"DBC: message {spec.name} is not mapped to any netsusp record")


@functools.lru_cache(maxsize=16)
def _plans(spec: ProtocolSpec, fast: bool) -> dict[str, _Plan]:
    _check_mapping(spec)
    plans = {}
    header = {"E2E_CRC", "E2E_COUNTER"}
    for name, m in spec.messages.items():
        backend: MessageCodec = (
            compile_message(m, spec.db) if fast else CantoolsMessageCodec(m, spec.db)
        )
        checks = []
        for s in m.signals:
            if s.name in header and m.e2e is not None:
                continue
            lo_raw = round((s.minimum - s.offset) / s.scale)
            hi_raw = round((s.maximum - s.offset) / s.scale)
            if min(lo_raw, hi_raw) > s.raw_min or max(lo_raw, hi_raw) < s.raw_max:
                tol = abs(s.scale) * 1e-6
                checks.append((
                    s.name, s.minimum - tol, s.maximum + tol,
                    frozenset(k for k, _ in s.choices),
                ))
        plans[name] = _Plan(
            spec=m,
            backend=backend,
            decode=backend.decode_function(),
            wraps=tuple((s.name, s.modulus) for s in m.signals if s.wrap != "NONE"),
            checks=tuple(checks),
            build=_builder(m),
        )
    return plans


def _frames_of(record: EncodableRecord) -> list[tuple[str, dict[str, int | float]]]:
    """Return (logical message, payload signal values) for each frame of ``record``."""
    if isinstance(record, SensorState):
        return [
            (name, {"STAMP": record.stamp, sigs[0]: record.x[2 * i], sigs[1]: record.x[2 * i + 1]})
            for i, (name, sigs) in enumerate(SENSOR_STATE_PARTS)
        ]
    if isinstance(record, PlantTruth):
        (a, sa), (b, sb), (c, sc) = PLANT_TRUTH_PARTS
        x = record.x
        return [
            (a, {"STAMP": record.stamp, sa[0]: x[0], sa[1]: x[1]}),
            (b, {"STAMP": record.stamp, sb[0]: x[2], sb[1]: x[3]}),
            (c, {"STAMP": record.stamp, sc[0]: record.road_velocity}),
        ]
    if isinstance(record, SensorStatePart | PlantTruthPart):
        parts = SENSOR_STATE_PARTS if isinstance(record, SensorStatePart) else PLANT_TRUTH_PARTS
        if not 0 <= record.part < len(parts):
            raise EncodeError(f"{type(record).__name__}: part {record.part} does not exist")
        name, sigs = parts[record.part]
        if len(record.values) != len(sigs):
            raise EncodeError(
                f"message {name}: {len(sigs)} values needed ({', '.join(sigs)}), "
                f"got {len(record.values)}"
            )
        return [(name, {"STAMP": record.stamp, **dict(zip(sigs, record.values, strict=True))})]
    if isinstance(record, SyncRecord):
        return [("SYNC", {"TICK": record.tick, "PERIOD_US": record.period_us})]
    if isinstance(record, ActuatorCommand):
        return [("ACTUATOR_CMD", {"STAMP": record.stamp, "FORCE": record.force})]
    if isinstance(record, RoadSample):
        return [("ROAD", {"STAMP": record.stamp, "ROAD_VEL": record.velocity})]
    if isinstance(record, NodeStatus):
        return [(f"NODE_STATUS_{record.node.name}", {
            "NODE": int(record.node), "STATE": int(record.state), "TICK": record.tick,
            "E2E_ERRORS": record.e2e_errors, "DEADLINE_MISSES": record.deadline_misses,
            "BUS_ERRORS": record.bus_errors,
        })]
    if isinstance(record, FaultStats):
        return [("FAULT_STATS", {
            "CHANNEL": int(record.channel), "DROPPED": record.dropped, "DELAYED": record.delayed,
            "CORRUPTED": record.corrupted, "DUPLICATED": record.duplicated,
        })]
    raise EncodeError(f"cannot encode {type(record).__name__}: not a netsusp record")


def _identity(identity: Identity | str) -> Identity:
    if isinstance(identity, Identity):
        return identity
    try:
        return Identity(str(identity).lower())
    except ValueError:
        raise EncodeError(f"identity must be 'tx' or 'rx', got {identity!r}") from None


class Codec:
    """Encode records to frames and decode frames to records, through the DBC.

    One instance per node: it holds the node's E2E sender counters
    (:attr:`protector`) and receiver state and counters (:attr:`checker`).
    The DBC and the generated fast path are loaded once per process and shared.

    Parameters
    ----------
    dbc_path : path-like, optional
        The DBC; default ``dbc/netsusp.dbc`` of the repository.
    fast : bool, optional
        Use the generated fast path (default) instead of cantools' encode/decode.
        Both give identical frames and values.
    max_delta_counter : int or mapping of str to int, optional
        E2E MaxDeltaCounter: one value for every message, or per message name.
        Default: each message's ``E2EMaxDeltaCounter`` DBC attribute.

    Examples
    --------
    >>> codec = Codec()
    >>> frames = codec.encode(ActuatorCommand(stamp=7, force=120.5), identity="tx")
    >>> [hex(f.arbitration_id) for f in frames]
    ['0x21']
    >>> rx = codec.forward(frames[0])
    >>> Codec().decode(rx).record
    ActuatorCommand(stamp=7, force=120.5)
    """

    def __init__(
        self,
        dbc_path: str | os.PathLike[str] | None = None,
        *,
        fast: bool = True,
        max_delta_counter: int | Mapping[str, int] | None = None,
    ) -> None:
        self.spec: ProtocolSpec = load_spec(dbc_path)
        self.fast = fast
        self._plans = _plans(self.spec, fast)
        self._by_id = {p.spec.frame_id: p for p in self._plans.values()}
        self._by_logical: dict[tuple[str, Identity], _Plan] = {}
        for ident in Identity:
            for logical in self.spec.logical_names():
                try:
                    spec = self.spec.resolve(logical, ident)
                except ProtocolError:
                    continue
                self._by_logical[(logical, ident)] = self._plans[spec.name]
        per_message = {
            name: p.spec.e2e.max_delta_counter
            for name, p in self._plans.items()
            if p.spec.e2e is not None
        }
        if isinstance(max_delta_counter, int):
            per_message = dict.fromkeys(per_message, max_delta_counter)
        elif max_delta_counter is not None:
            for name in max_delta_counter:
                self.spec.message(name)
            per_message.update(max_delta_counter)
        #: Sender state: one alive counter per message.
        self.protector = E2EProtector()
        #: Receiver state: sequence check and counters per message.
        self.checker = E2EChecker(per_message=per_message)
        self._rejected: Counter[FrameError] = Counter()

    # ------------------------------------------------------------------ names
    def frame_id(self, message: str) -> int:
        """Return the CAN ID of DBC message ``message``."""
        return self.spec.message(message).frame_id

    def message_name(self, logical: str, identity: Identity | str = Identity.TX) -> str:
        """Return the DBC message name of a logical message and identity."""
        return self.spec.resolve(logical, _identity(identity)).name

    def can_filters(self, *messages: str) -> list[dict[str, int | bool]]:
        """Return python-can receive filters that pass exactly the named messages.

        Parameters
        ----------
        *messages : str
            DBC message names (e.g. ``"SENSOR_STATE_A_RX"``).

        Returns
        -------
        list of dict
            ``[{"can_id": ..., "can_mask": 0x7FF, "extended": False}, ...]`` for
            ``can.Bus(..., can_filters=...)``.
        """
        return [
            {"can_id": self.frame_id(name), "can_mask": 0x7FF, "extended": False}
            for name in messages
        ]

    # ----------------------------------------------------------------- encode
    def encode(
        self,
        record: EncodableRecord,
        *,
        identity: Identity | Literal["tx", "rx"] = Identity.TX,
        counter: int | None = None,
    ) -> tuple[can.Message, ...]:
        """Return the frame(s) of ``record``, E2E-protected where the DBC says so.

        :class:`SensorState` gives two frames (parts A and B), :class:`PlantTruth`
        three (A, B, C); every other record gives one.

        Parameters
        ----------
        record : record
            What to send.
        identity : {"tx", "rx"} or Identity, optional
            For messages forwarded by the fault injector: which identity to use
            (senders use TX; RX is produced by :meth:`forward`). Messages that
            are not forwarded accept only TX.
        counter : int, optional
            Alive counter to send (0..14) for every frame; default: the next
            value of each message's sequence in :attr:`protector`.

        Returns
        -------
        tuple of can.Message

        Raises
        ------
        EncodeError
            A value outside its signal's range (or NaN), a negative stamp or
            counter, a message without the requested identity. The message names
            the DBC message and signal.
        """
        ident = _identity(identity)
        frames = []
        for logical, values in _frames_of(record):
            plan = self._by_logical.get((logical, ident))
            if plan is None:
                try:
                    self.spec.resolve(logical, ident)
                except ProtocolError as exc:
                    raise EncodeError(str(exc)) from None
                raise EncodeError(f"no message for {logical} {ident.name}")  # pragma: no cover
            frames.append(self._encode_frame(plan, values, counter))
        return tuple(frames)

    def encode_signals(
        self, message: str, values: Mapping[str, int | float], *, counter: int | None = None
    ) -> can.Message:
        """Encode raw physical signal values of one DBC message (low level).

        The E2E header (E2E_CRC, E2E_COUNTER) is filled in; give only the
        payload signals.

        Raises
        ------
        EncodeError
            As :meth:`encode`.
        """
        try:
            plan = self._plans[self.spec.message(message).name]
        except ProtocolError as exc:
            raise EncodeError(str(exc)) from None
        return self._encode_frame(plan, dict(values), counter)

    def _encode_frame(
        self, plan: _Plan, values: dict[str, int | float], counter: int | None
    ) -> can.Message:
        spec = plan.spec
        for name, modulus in plan.wraps:
            raw = values.get(name)
            if type(raw) is int:
                value = raw
            elif isinstance(raw, bool) or not isinstance(raw, SupportsIndex):
                raise EncodeError(
                    f"message {spec.name}: signal {name} must be an integer, got {raw!r}"
                )
            else:
                value = operator.index(raw)
            if value < 0:
                raise EncodeError(f"message {spec.name}: signal {name} must be >= 0, got {value}")
            values[name] = value % modulus
        e2e = spec.e2e
        if e2e is None:
            data = plan.backend.encode(values)
        else:
            if counter is None:
                counter = self.protector.next_counter(spec.name)
            elif isinstance(counter, bool) or not isinstance(counter, int):
                raise EncodeError(f"message {spec.name}: signal E2E_COUNTER must be an int")
            values[e2e.crc_signal] = 0
            values[e2e.counter_signal] = counter
            payload = bytearray(plan.backend.encode(values))
            payload[e2e.crc_byte] = p11_crc(e2e.seed, payload, e2e.crc_byte)
            data = bytes(payload)
        return can.Message(
            arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length, data=data,
            is_rx=False,
        )

    # ---------------------------------------------------------------- forward
    def forward(self, msg: can.Message) -> can.Message | None:
        """Return the RX-identity copy of a TX-identity frame, payload unchanged.

        This is the fault injector's pass-through: the frame is not checked
        (the receiver checks it). Frames that are not a TX identity give None.

        Parameters
        ----------
        msg : can.Message
            A frame seen by the injector.

        Returns
        -------
        can.Message or None
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        plan = self._by_id.get(msg.arbitration_id)
        if plan is None or plan.spec.identity is not Identity.TX:
            return None
        partner = self.spec.partner(plan.spec)
        if partner is None:  # pragma: no cover - spec pairs every TX with an RX
            return None
        return can.Message(
            timestamp=msg.timestamp,
            arbitration_id=partner.frame_id,
            is_extended_id=False,
            dlc=msg.dlc,
            data=bytes(msg.data),
            is_fd=msg.is_fd,
            is_rx=False,
        )

    # ----------------------------------------------------------------- decode
    def decode(
        self, msg: can.Message, *, check: bool = True, reference_tick: int | None = None
    ) -> DecodeResult:
        """Decode and check one received frame; never raises on a bad frame.

        Order of checks: frame type, ID, DLC, E2E CRC and counter range, signal
        ranges and consistency, then (``check=True``) the E2E sequence check
        against the last accepted frame of the same message.

        Parameters
        ----------
        msg : can.Message
            The received frame.
        check : bool, optional
            Run the stateful E2E sequence check and update :attr:`checker`'s
            counters (default). ``False`` still verifies CRC and layout; use it
            to inspect logs.
        reference_tick : int, optional
            If given, 16-bit stamps (and NODE_STATUS ticks) are unwrapped to the
            full tick nearest this one (see :func:`unwrap_stamp`).

        Returns
        -------
        DecodeResult
        """
        try:
            return self._decode(msg, check, reference_tick)
        except Exception as exc:  # trust boundary: a node never dies of a bad frame
            self._rejected[FrameError.MALFORMED] += 1
            return DecodeResult(
                frame_id=getattr(msg, "arbitration_id", None), message=None, logical=None,
                identity=None, record=None, status=None, error=FrameError.MALFORMED,
                detail=f"undecodable frame: {type(exc).__name__}: {exc}",
            )

    def _reject(
        self, plan: _Plan | None, msg: Any, error: FrameError, detail: str, check: bool,
        counter: int | None = None, status: E2EStatus | None = None,
    ) -> DecodeResult:
        self._rejected[error] += 1
        if plan is not None and plan.spec.e2e is not None and status is None:
            status = self.checker.error(plan.spec.name) if check else E2EStatus.ERROR
        spec = plan.spec if plan is not None else None
        return DecodeResult(
            frame_id=msg.arbitration_id,
            message=spec.name if spec else None,
            logical=spec.logical if spec else None,
            identity=spec.identity if spec else None,
            record=None,
            status=status,
            error=error,
            detail=detail,
            counter=counter,
        )

    def _decode(self, msg: Any, check: bool, reference_tick: int | None) -> DecodeResult:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            kind = "error" if msg.is_error_frame else "remote" if msg.is_remote_frame else "CAN FD"
            return self._reject(
                None, msg, FrameError.NOT_CLASSIC_DATA,
                f"{kind} frame 0x{msg.arbitration_id:x}: netsusp uses classic data frames", check,
            )
        plan = None if msg.is_extended_id else self._by_id.get(msg.arbitration_id)
        if plan is None:
            width = 8 if msg.is_extended_id else 3
            return self._reject(
                None, msg, FrameError.UNKNOWN_ID,
                f"unknown ID 0x{msg.arbitration_id:0{width}x}"
                + (" (extended)" if msg.is_extended_id else "") + ": not in the DBC",
                check,
            )
        spec = plan.spec
        data = bytes(msg.data)
        if len(data) != spec.length or msg.dlc != spec.length:
            return self._reject(
                plan, msg, FrameError.WRONG_DLC,
                f"message {spec.name}: DLC {msg.dlc} with {len(data)} data bytes, "
                f"expected {spec.length}",
                check,
            )
        values = plan.decode(data)
        e2e = spec.e2e
        counter: int | None = None
        if e2e is not None:
            counter = int(values[e2e.counter_signal])
            crc = p11_crc(e2e.seed, data, e2e.crc_byte)
            if crc != values[e2e.crc_signal]:
                return self._reject(
                    plan, msg, FrameError.E2E_ERROR,
                    f"message {spec.name}: signal {e2e.crc_signal} is "
                    f"0x{int(values[e2e.crc_signal]):02x}, computed 0x{crc:02x} (CRC mismatch)",
                    check, counter,
                )
            if counter > P11_MAX_COUNTER:
                return self._reject(
                    plan, msg, FrameError.E2E_ERROR,
                    f"message {spec.name}: signal {e2e.counter_signal} is {counter}, "
                    f"Profile 11 counters are 0..{P11_MAX_COUNTER}",
                    check, counter,
                )
        for name, lo, hi, choices in plan.checks:
            value = values[name]
            if not lo <= value <= hi and value not in choices:
                return self._reject(
                    plan, msg, FrameError.BAD_SIGNAL,
                    f"message {spec.name}: signal {name} value {value} outside its DBC range",
                    check, counter,
                )
        try:
            record = plan.build(values)
        except (ProtocolError, ValueError, KeyError) as exc:
            return self._reject(
                plan, msg, FrameError.BAD_SIGNAL, f"message {spec.name}: {exc}", check, counter
            )
        status: E2EStatus | None = None
        if e2e is not None:
            received = int(values[e2e.counter_signal])
            status = self.checker.check(spec.name, received) if check else E2EStatus.OK
            if status is not E2EStatus.OK:
                error = (
                    FrameError.REPEATED if status is E2EStatus.REPEATED
                    else FrameError.WRONG_SEQUENCE if status is E2EStatus.WRONG_SEQUENCE
                    else FrameError.E2E_ERROR
                )
                self._rejected[error] += 1
                return DecodeResult(
                    frame_id=msg.arbitration_id, message=spec.name, logical=spec.logical,
                    identity=spec.identity, record=None, status=status, error=error,
                    detail=f"message {spec.name}: signal {e2e.counter_signal} is {counter}: "
                    f"E2E {status.value}",
                    counter=counter,
                )
        if reference_tick is not None:
            record = self._unwrap(record, reference_tick)
        return DecodeResult(
            frame_id=msg.arbitration_id, message=spec.name, logical=spec.logical,
            identity=spec.identity, record=record, status=status, error=None,
            counter=counter,
        )

    @staticmethod
    def _unwrap(record: Record, reference_tick: int) -> Record:
        if isinstance(record, NodeStatus):
            return replace(record, tick=unwrap_stamp(record.tick, reference_tick))
        if isinstance(record, SyncRecord | FaultStats):
            return record
        return replace(record, stamp=unwrap_stamp(record.stamp, reference_tick))

    # ------------------------------------------------------------ bookkeeping
    def no_new_data(self, message: str) -> E2EStatus:
        """Record that no frame of DBC message ``message`` arrived when due.

        Returns
        -------
        E2EStatus
            Always :attr:`E2EStatus.NO_NEW_DATA`.
        """
        return self.checker.no_new_data(self.spec.message(message).name)

    def counters(self, message: str) -> E2ECounters:
        """Return the E2E receive counters of DBC message ``message``."""
        return self.checker.counters(self.spec.message(message).name)

    @property
    def rejected(self) -> dict[FrameError, int]:
        """Frames rejected by :meth:`decode`, by reason (a snapshot)."""
        return dict(self._rejected)


class SampleAssembler:
    """Join the parts of split records into whole samples.

    A :class:`SensorState` is delivered only when parts A and B with the same
    stamp have both been accepted; a :class:`PlantTruth` when A, B and C have.
    Feed it only accepted parts (:meth:`add_result` ignores the others).
    Incomplete samples are kept for the ``max_pending`` most recent stamps and
    then dropped; a sample completed late is still returned, so the consumer
    (which knows the current tick) decides whether it is stale.

    Parameters
    ----------
    max_pending : int, optional
        How many incomplete samples to keep per kind.
    """

    def __init__(self, *, max_pending: int = 4) -> None:
        if max_pending < 1:
            raise ProtocolError(f"SampleAssembler: max_pending must be >= 1, got {max_pending}")
        self._max = max_pending
        self._pending: dict[tuple[str, int], dict[int, tuple[float, ...]]] = {}

    def add(self, part: SensorStatePart | PlantTruthPart) -> SensorState | PlantTruth | None:
        """Add an accepted part; return the whole sample if this completed it."""
        kind = "S" if isinstance(part, SensorStatePart) else "P"
        nparts = len(SENSOR_STATE_PARTS) if kind == "S" else len(PLANT_TRUTH_PARTS)
        if not 0 <= part.part < nparts:
            return None
        key = (kind, part.stamp)
        got = self._pending.pop(key, {})
        got[part.part] = part.values
        if len(got) < nparts:
            self._pending[key] = got
            same = [k for k in self._pending if k[0] == kind]
            for old in same[: max(0, len(same) - self._max)]:
                del self._pending[old]
            return None
        if kind == "S":
            x = got[0] + got[1]
            return SensorState(part.stamp, (x[0], x[1], x[2], x[3]))
        x = got[0] + got[1]
        return PlantTruth(part.stamp, (x[0], x[1], x[2], x[3]), got[2][0])

    def add_result(self, result: DecodeResult) -> SensorState | PlantTruth | None:
        """Add ``result.record`` if the frame was accepted and is a part."""
        record = result.record
        if result.ok and isinstance(record, SensorStatePart | PlantTruthPart):
            return self.add(record)
        return None

    @property
    def pending(self) -> int:
        """Number of incomplete samples held."""
        return len(self._pending)

    def reset(self) -> None:
        """Drop every incomplete sample."""
        self._pending.clear()
