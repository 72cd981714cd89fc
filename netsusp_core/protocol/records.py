"""Typed records: what the nodes exchange, independent of any frame layout.

Every record is a frozen dataclass that validates its fields.  Which DBC message
and signal carries which field is declared once, in :mod:`.codec`; bit positions,
scalings and ranges live only in ``dbc/netsusp.dbc``.  Stamps are sample indices k;
on the wire they travel modulo 2**16 (see :func:`netsusp_core.protocol.unwrap_stamp`).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, fields
from enum import IntEnum, StrEnum
from typing import Any, TypeAlias

from netsusp_core.errors import ProtocolError

__all__ = ["Identity", "NodeId", "NodeState", "FailSafeReason", "FaultChannel", "SyncRecord", "ActuatorCommand",
           "SensorSample", "PlantTruth", "SamplePart", "NodeStatus", "FaultStats", "Record",
           "EncodableRecord"]


class Identity(StrEnum):
    """A forwarded message's identity: the producer sends TX, the injector forwards RX."""

    TX = "tx"
    RX = "rx"


class NodeId(IntEnum):
    """The ``NODE`` signal (the DBC's value table)."""

    PLANT = 1
    SENSOR = 2
    CONTROLLER = 3
    INJECTOR = 4


class NodeState(IntEnum):
    """The ``STATE`` signal of NODE_STATUS (the DBC's value table)."""

    STARTING = 0
    RUNNING = 1
    DEGRADED = 2
    FAIL_SAFE = 3


class FailSafeReason(IntEnum):
    """The ``FAILSAFE_REASON`` signal of NODE_STATUS (the DBC's value table): why a node is
    in :attr:`NodeState.FAIL_SAFE`, or leaving it."""

    NONE = 0
    #: The actuator's watchdog: no fresh valid command.
    NO_COMMAND = 1
    #: The controller: buffer 1 held a sample beyond its limit.
    SENSOR_HOLD = 2
    RECOVERING = 3
    PEER_LOST = 4


class FaultChannel(IntEnum):
    """The ``CHANNEL`` signal of FAULT_STATS (the DBC's value table)."""

    SENSOR_TO_CONTROLLER = 0
    CONTROLLER_TO_ACTUATOR = 1


def _check(record: object) -> None:
    """Coerce and validate every field by its annotation (int, float, enum, tuple)."""
    name = type(record).__name__
    kinds = _KINDS.get(type(record)) or _KINDS.setdefault(type(record), _field_kinds(record))
    for field, kind, n in kinds:
        value = getattr(record, field)
        try:
            if kind == "int":
                if type(value) is not int:  # bool, float, numpy integers ...
                    if isinstance(value, bool | float):
                        raise TypeError
                    value = operator.index(value)
            elif kind == "bool":
                if type(value) is not bool:  # 0 / 1 from the wire; not 2, 0.5 or "yes"
                    if isinstance(value, float) or operator.index(value) not in (0, 1):
                        raise TypeError
                    value = bool(value)
            elif kind == "float":
                if math.isnan(value := float(value)):
                    raise ProtocolError(f"{name}.{field} is NaN")
            elif kind == "tuple":
                value = tuple(map(float, value))
                if n is not None and len(value) != n:
                    raise ProtocolError(f"{name}.{field} must have {n} elements, got {len(value)}")
            elif kind in _ENUMS:
                value = _ENUMS[kind](value)
        except ProtocolError:
            raise
        except (TypeError, ValueError):
            raise ProtocolError(f"{name}.{field}: {kind} expected, got {value!r}") from None
        object.__setattr__(record, field, value)


#: Per record class, (field, kind, tuple length or None) of each field: read once, since
#: a record is made per frame and the per-instance check must not reflect.
_KINDS: dict[type, tuple[tuple[str, str, int | None], ...]] = {}


def _field_kinds(record: Any) -> tuple[tuple[str, str, int | None], ...]:
    out = []
    for f in fields(record):
        kind = f.type if isinstance(f.type, str) else f.type.__name__
        n = None
        if kind.startswith("tuple"):
            n = None if "..." in kind else kind.count("float")  # tuple[float, float, ...]
            kind = "tuple"
        out.append((f.name, kind, n))
    return tuple(out)


_ENUMS: dict[str, type[IntEnum]] = {e.__name__: e for e in (NodeId, NodeState, FailSafeReason,
                                                             FaultChannel)}


class _Record:
    """Base of the records: every field is checked and coerced when one is made."""

    __slots__ = ()

    def __post_init__(self) -> None:
        _check(self)


@dataclass(frozen=True, slots=True)
class SyncRecord(_Record):
    """SYNC: the time master's tick k (32 bit) and the sample period T [us] (0: not stated)."""

    tick: int
    period_us: int = 0


@dataclass(frozen=True, slots=True)
class ActuatorCommand(_Record):
    """ACTUATOR_CMD: the force u(k) [N], stamped with the k of the state it came from.

    ``valid`` False (COMMAND_VALID 0) means the controller is not commanding: the actuator
    must not use ``force`` (send 0).
    """

    stamp: int
    force: float
    valid: bool = True


@dataclass(frozen=True, slots=True)
class _Sample(_Record):
    """A sample k in three frames: ``x`` = [suspension deflection m, tyre deflection m,
    sprung-mass velocity m/s, unsprung-mass velocity m/s], ``road_velocity`` v(k) [m/s]."""

    stamp: int
    x: tuple[float, float, float, float]
    road_velocity: float

    @property
    def values(self) -> tuple[float, ...]:
        """(x1, x2, x3, x4, v): the sample in the order its frames carry it."""
        return (*self.x, self.road_velocity)


class SensorSample(_Sample):
    """The sensor's packet k: SENSOR_STATE_A (x1, x2), _B (x3, x4), ROAD (v): one fate, used
    only when all three frames arrived."""

    __slots__ = ()


class PlantTruth(_Sample):
    """PLANT_TRUTH_A/B/C: what a HIL rig hands the sensor for tick k; the same fields and
    scalings as :class:`SensorSample` (re-encoded without a second rounding)."""

    __slots__ = ()


@dataclass(frozen=True, slots=True)
class SamplePart(_Record):
    """One frame of a split sample, as decoded (``message`` is its logical DBC message)."""

    message: str
    stamp: int
    values: tuple[float, ...]

    @classmethod
    def decoded(cls, message: str, stamp: int, values: tuple[float, ...]) -> SamplePart:
        """A part from the codec's decoder, whose values cantools produced and the DBC's
        ranges checked: made without a second validation (one per frame received)."""
        part = object.__new__(cls)
        for name, value in (("message", message), ("stamp", stamp), ("values", values)):
            object.__setattr__(part, name, value)
        return part


@dataclass(frozen=True, slots=True)
class NodeStatus(_Record):
    """NODE_STATUS_<node>: heartbeat, state, tick, error counters, fail-safe reason.

    ``tick``, ``e2e_errors`` and ``deadline_misses`` travel mod 2**bits; ``bus_errors``
    saturates at 15 on the wire; ``reason`` says why the node is in FAIL_SAFE.
    """

    node: NodeId
    state: NodeState
    tick: int
    e2e_errors: int = 0
    deadline_misses: int = 0
    bus_errors: int = 0
    reason: FailSafeReason = FailSafeReason.NONE


@dataclass(frozen=True, slots=True)
class FaultStats(_Record):
    """FAULT_STATS: what the fault injector did on one channel, counts since start."""

    channel: FaultChannel
    dropped: int = 0
    delayed: int = 0
    corrupted: int = 0
    duplicated: int = 0


#: What :meth:`Codec.decode` returns (one frame's worth).
Record: TypeAlias = SyncRecord | ActuatorCommand | SamplePart | NodeStatus | FaultStats
#: What :meth:`Codec.encode` accepts.
EncodableRecord: TypeAlias = Record | SensorSample | PlantTruth
