"""Typed records: what the nodes exchange, independent of any frame layout.

Every record is a frozen dataclass. The mapping from records to DBC messages
and signals lives in :mod:`netsusp_core.protocol.codec`; bit positions,
scalings and ranges live only in ``dbc/netsusp.dbc``.

Stamps (``stamp`` fields) are sample indices k. On the wire they travel as
``k mod 65536`` (the DBC marks such signals ``NetsuspWrap = TICK``); a decoded
record carries the 16-bit value unless the decoder is given a reference tick,
see :func:`netsusp_core.protocol.stamp.unwrap_stamp`.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import SupportsIndex, TypeAlias

from netsusp_core.errors import ProtocolError

__all__ = [
    "NodeId",
    "NodeState",
    "FaultChannel",
    "SyncRecord",
    "SensorState",
    "SensorStatePart",
    "PlantTruth",
    "PlantTruthPart",
    "ActuatorCommand",
    "RoadSample",
    "NodeStatus",
    "FaultStats",
    "Record",
    "EncodableRecord",
    "Identity",
]


class Identity(StrEnum):
    """Which of a forwarded message's two CAN identities a frame uses.

    ``TX`` frames are sent by the producer and read only by the fault
    injector; ``RX`` frames are forwarded by the injector and read by the
    consumer.
    """

    TX = "tx"
    RX = "rx"


class NodeId(IntEnum):
    """Node identifiers (value of the ``NODE`` signal, as in the DBC VAL_ table)."""

    PLANT = 1
    SENSOR = 2
    CONTROLLER = 3
    INJECTOR = 4


class NodeState(IntEnum):
    """Node state reported in NODE_STATUS (as in the DBC VAL_ table)."""

    STARTING = 0
    RUNNING = 1
    DEGRADED = 2
    FAIL_SAFE = 3


class FaultChannel(IntEnum):
    """Network channel of a FAULT_STATS frame (as in the DBC VAL_ table)."""

    SENSOR_TO_CONTROLLER = 0
    CONTROLLER_TO_ACTUATOR = 1


def _index(value: object, what: str) -> int:
    """Return ``value`` as an int or raise :class:`ProtocolError`."""
    if type(value) is int:  # the common case, without a (slow) protocol check
        return value
    if isinstance(value, bool) or not isinstance(value, SupportsIndex):
        raise ProtocolError(f"{what} must be an integer, got {type(value).__name__} {value!r}")
    return operator.index(value)


def _floats(values: Sequence[float], n: int, what: str) -> tuple[float, ...]:
    """Return ``values`` as a tuple of ``n`` floats or raise :class:`ProtocolError`."""
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ProtocolError(f"{what} must be a sequence of {n} numbers, got {values!r}") from None
    if len(out) != n:
        raise ProtocolError(f"{what} must have {n} elements, got {len(out)}")
    return out


def _float_tuple(values: Sequence[float], what: str) -> tuple[float, ...]:
    """Return ``values`` as a tuple of floats (cheap when it already is one)."""
    if type(values) is tuple and all(type(v) is float for v in values):
        return values
    try:
        return tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ProtocolError(f"{what} must be a sequence of numbers, got {values!r}") from None


def _number(value: float, what: str) -> float:
    """Return ``value`` as a float or raise :class:`ProtocolError`."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ProtocolError(f"{what} must be a number, got {value!r}") from None
    if math.isnan(out):
        raise ProtocolError(f"{what} is NaN")
    return out


@dataclass(frozen=True, slots=True)
class SyncRecord:
    """SYNC: the time master's tick.

    Parameters
    ----------
    tick : int
        Tick counter k (0 .. 2**32 - 1, not wrapped).
    period_us : int, optional
        Sample period T in microseconds; 0 (default) means "not stated".
    """

    tick: int
    period_us: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "tick", _index(self.tick, "SyncRecord.tick"))
        object.__setattr__(self, "period_us", _index(self.period_us, "SyncRecord.period_us"))


@dataclass(frozen=True, slots=True)
class SensorState:
    """SENSOR_STATE: the measured state x(k) with its capsule time stamp.

    Parameters
    ----------
    stamp : int
        Sample index k.
    x : sequence of 4 float
        ``[x1 suspension deflection (m), x2 tyre deflection (m),
        x3 sprung-mass velocity (m/s), x4 unsprung-mass velocity (m/s)]``.
        Stored as a tuple of floats.
    """

    stamp: int
    x: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _index(self.stamp, "SensorState.stamp"))
        object.__setattr__(self, "x", _floats(self.x, 4, "SensorState.x"))


@dataclass(frozen=True, slots=True)
class SensorStatePart:
    """One frame's share of a :class:`SensorState` (what one frame decodes to).

    Parameters
    ----------
    stamp : int
        Sample index k (16-bit on the wire).
    part : int
        Part index: 0 for SENSOR_STATE_A (x1, x2), 1 for SENSOR_STATE_B (x3, x4).
    values : tuple of float
        The part's state values, in state order.
    """

    stamp: int
    part: int
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if type(self.stamp) is not int:
            object.__setattr__(self, "stamp", _index(self.stamp, "SensorStatePart.stamp"))
        if type(self.part) is not int:
            object.__setattr__(self, "part", _index(self.part, "SensorStatePart.part"))
        object.__setattr__(self, "values", _float_tuple(self.values, "SensorStatePart.values"))


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """PLANT_TRUTH: the plant's sensor signals for tick k.

    Parameters
    ----------
    stamp : int
        Tick k.
    x : sequence of 4 float
        True state, same order and units as :attr:`SensorState.x`.
    road_velocity : float
        Road velocity v(k) in m/s (the sensor republishes it as ROAD).
    """

    stamp: int
    x: tuple[float, float, float, float]
    road_velocity: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _index(self.stamp, "PlantTruth.stamp"))
        object.__setattr__(self, "x", _floats(self.x, 4, "PlantTruth.x"))
        object.__setattr__(
            self, "road_velocity", _number(self.road_velocity, "PlantTruth.road_velocity")
        )


@dataclass(frozen=True, slots=True)
class PlantTruthPart:
    """One frame's share of a :class:`PlantTruth`.

    Parameters
    ----------
    stamp : int
        Tick k (16-bit on the wire).
    part : int
        0 for PLANT_TRUTH_A (x1, x2), 1 for _B (x3, x4), 2 for _C (road velocity).
    values : tuple of float
        The part's values.
    """

    stamp: int
    part: int
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if type(self.stamp) is not int:
            object.__setattr__(self, "stamp", _index(self.stamp, "PlantTruthPart.stamp"))
        if type(self.part) is not int:
            object.__setattr__(self, "part", _index(self.part, "PlantTruthPart.part"))
        object.__setattr__(self, "values", _float_tuple(self.values, "PlantTruthPart.values"))


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """ACTUATOR_CMD: the force u(k) computed for sample k.

    Parameters
    ----------
    stamp : int
        Sample index k of the state the command was computed from.
    force : float
        Actuator force in N.
    """

    stamp: int
    force: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _index(self.stamp, "ActuatorCommand.stamp"))
        object.__setattr__(self, "force", _number(self.force, "ActuatorCommand.force"))


@dataclass(frozen=True, slots=True)
class RoadSample:
    """ROAD: what the controller may learn of the road at sample k.

    Parameters
    ----------
    stamp : int
        Sample index k.
    velocity : float
        Road (profile) velocity v(k) in m/s.
    """

    stamp: int
    velocity: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp", _index(self.stamp, "RoadSample.stamp"))
        object.__setattr__(self, "velocity", _number(self.velocity, "RoadSample.velocity"))


@dataclass(frozen=True, slots=True)
class NodeStatus:
    """NODE_STATUS: one node's heartbeat.

    Counters are free-running; on the wire they travel modulo 2**bits (see
    the DBC), so receivers should difference successive values.

    Parameters
    ----------
    node : NodeId
        The sending node (selects the NODE_STATUS_<node> message).
    state : NodeState
        The node's state.
    tick : int
        The node's current tick (16-bit on the wire).
    e2e_errors : int, optional
        Received frames rejected.
    deadline_misses : int, optional
        Ticks without new valid data in time, or own deadline misses.
    bus_errors : int, optional
        Transmit failures.
    """

    node: NodeId
    state: NodeState
    tick: int
    e2e_errors: int = 0
    deadline_misses: int = 0
    bus_errors: int = 0

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "node", NodeId(self.node))
            object.__setattr__(self, "state", NodeState(self.state))
        except ValueError as exc:
            raise ProtocolError(f"NodeStatus: {exc}") from None
        for name in ("tick", "e2e_errors", "deadline_misses", "bus_errors"):
            object.__setattr__(self, name, _index(getattr(self, name), f"NodeStatus.{name}"))


@dataclass(frozen=True, slots=True)
class FaultStats:
    """FAULT_STATS: what the fault injector did on one channel.

    Counters are free-running; on the wire they travel modulo 2**bits.

    Parameters
    ----------
    channel : FaultChannel
        Which network channel.
    dropped, delayed, corrupted, duplicated : int, optional
        Frame counts since the injector started.
    """

    channel: FaultChannel
    dropped: int = 0
    delayed: int = 0
    corrupted: int = 0
    duplicated: int = 0

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "channel", FaultChannel(self.channel))
        except ValueError as exc:
            raise ProtocolError(f"FaultStats: {exc}") from None
        for name in ("dropped", "delayed", "corrupted", "duplicated"):
            object.__setattr__(self, name, _index(getattr(self, name), f"FaultStats.{name}"))


#: What :meth:`Codec.decode` can return (one frame's worth).
Record: TypeAlias = (
    SyncRecord
    | SensorStatePart
    | PlantTruthPart
    | ActuatorCommand
    | RoadSample
    | NodeStatus
    | FaultStats
)

#: What :meth:`Codec.encode` accepts.
EncodableRecord: TypeAlias = Record | SensorState | PlantTruth
