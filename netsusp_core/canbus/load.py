"""Bus load of the message set, from the DBC: buses of a topology, load per bus.

Each frame timed by :mod:`netsusp_core.canbus.frames` (worst-case stuffing).
A topology (:data:`BUS_SEGMENTS`) puts each message on the buses of the nodes that send or
receive it (:func:`message_buses`); :func:`topology_load` gives the load of every bus,
:func:`bus_load` the load of one bus that carries everything.

Per tick each ``PER_TICK`` message is sent once (the TX and RX identities both: the
injector re-sends each ``*_TX`` as ``*_RX``), ``CYCLIC`` ones ``NetsuspFramesPerCycle``
times per ``GenMsgCycleTime``.  Realtime operation only: in lockstep the nodes also send
barrier frames every tick (docs/nodes.md).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from netsusp_core.errors import ParameterError, ProtocolError
from netsusp_core.protocol.spec import MessageSpec, ProtocolSpec, load_spec

from .frames import check_bitrates, frame_time_s

__all__ = [
    "BUS_SEGMENTS", "GATEWAY_NODE", "BusLoad", "Topology", "bus_load", "message_buses",
    "message_frame_time_s", "message_nodes", "message_rate_per_s", "topology_load",
]

Topology = Literal["single", "gateway"]

#: The node that bridges the two buses of the gateway topology (and forwards *_TX as *_RX).
GATEWAY_NODE = "INJECTOR"
#: The nodes on each bus of a topology.  ``single``: all four on one bus ``CAN``;
#: ``gateway``: the fault injector between bus ``A`` (plant, sensor) and ``B`` (controller).
BUS_SEGMENTS: Mapping[str, Mapping[str, frozenset[str]]] = {
    "single": {"CAN": frozenset({"PLANT", "SENSOR", "CONTROLLER", "INJECTOR"})},
    "gateway": {"A": frozenset({"PLANT", "SENSOR", GATEWAY_NODE}),
                "B": frozenset({"CONTROLLER", GATEWAY_NODE})},
}

def message_frame_time_s(message: MessageSpec, bitrate: float,
                         data_bitrate: float | None = None, *,
                         worst_case_stuffing: bool = True) -> float:
    """:func:`frame_time_s` of one DBC message (its length, CAN FD and BRS flags) [s]."""
    return frame_time_s(message.length, bitrate, data_bitrate, fd=message.is_fd,
                        bitrate_switch=message.bitrate_switch,
                        worst_case_stuffing=worst_case_stuffing)


def message_rate_per_s(message: MessageSpec, period_s: float) -> float:
    """Frames per second of a message: 1/T for ``PER_TICK``, else frames per cycle / cycle."""
    if message.send_type == "PER_TICK":
        return 1.0 / period_s
    return message.frames_per_cycle / ((message.cycle_time_ms or 0) / 1000.0)


def message_nodes(spec: ProtocolSpec, name: str) -> tuple[frozenset[str], frozenset[str]]:
    """Senders and receivers of DBC message ``name`` (receivers: the union over its signals)."""
    message = spec.message(name)
    receivers = {node for sig in spec.db.get_message_by_name(name).signals
                 for node in sig.receivers}
    return frozenset(message.senders), frozenset(receivers)


def _segments(topology: str) -> Mapping[str, frozenset[str]]:
    if topology not in BUS_SEGMENTS:
        raise ParameterError(f"topology = {topology!r}: use one of {', '.join(BUS_SEGMENTS)}")
    return BUS_SEGMENTS[topology]


def message_buses(spec: ProtocolSpec, topology: Topology = "single") -> dict[str, tuple[str, ...]]:
    """The buses each DBC message occupies in ``topology`` (message name -> bus names).

    A frame is on the bus of every node that sends or receives it, the gateway (the
    injector, on both buses) not counting: SYNC (plant -> sensor, controller) is on A and
    bridged to B, SENSOR_*_TX (sensor -> injector) only on A, SENSOR_*_RX (injector ->
    controller) only on B.  ProtocolError for a message only the gateway sends and reads.
    """
    segments = _segments(topology)
    out: dict[str, tuple[str, ...]] = {}
    for name in spec.messages:
        senders, receivers = message_nodes(spec, name)
        nodes = (senders | receivers) - {GATEWAY_NODE}
        buses = tuple(bus for bus, members in segments.items() if nodes & members)
        if not buses:
            raise ProtocolError(f"DBC: message {name}: no node but the gateway {GATEWAY_NODE} "
                                f"sends or receives it, so it is on no bus of {topology!r}")
        out[name] = buses
    return out


@dataclass(frozen=True, slots=True)
class BusLoad:
    """The load of one bus at tick period T [s]; ``load`` 1.0 = 100 % busy.

    Busy times are worst-case frame times (:func:`frame_time_s`) at ``bitrate`` (nominal)
    and ``data_bitrate`` (CAN FD data phase; None for classic frames).
    ``min_period_s`` is the smallest T at which the bus still fits (load <= 1),
    ``min_period_design_s`` the smallest at ``design_limit``.
    """

    bus: str
    period_s: float
    bitrate: float
    data_bitrate: float | None
    #: DBC messages on this bus, by frame ID.
    messages: tuple[str, ...]
    frames_per_tick: int
    per_tick_frames_per_s: float
    cyclic_frames_per_s: float
    #: Bus time the per-tick frames take in one tick [s].
    busy_s_per_tick: float
    #: Bus time the cyclic frames take per second [s/s].
    cyclic_busy_s_per_s: float
    load: float
    min_period_s: float
    design_limit: float
    min_period_design_s: float

    @property
    def bits_per_s(self) -> float:
        """Load in nominal bit times per second [bit/s] (the bits per second if classic)."""
        return self.load * self.bitrate

    @property
    def fits(self) -> bool:
        """True if the load is at most ``design_limit``."""
        return self.load <= self.design_limit

    def min_period_at(self, limit: float) -> float:
        """The smallest T [s] at which the load is at most ``limit`` (inf if never)."""
        if not limit > 0:
            raise ParameterError(f"limit = {limit}: must be > 0")
        return _min_period(self.busy_s_per_tick, self.cyclic_busy_s_per_s, limit)


def _min_period(busy_s_per_tick: float, cyclic_busy_s_per_s: float, limit: float) -> float:
    """T_min [s] at which ``busy_s_per_tick / T + cyclic_busy_s_per_s = limit`` (inf: never)."""
    spare = limit - cyclic_busy_s_per_s
    return busy_s_per_tick / spare if spare > 0 else math.inf


def topology_load(
    period_s: float,
    bitrate: float = 500_000,
    *,
    data_bitrate: float | None = None,
    topology: Topology = "single",
    design_limit: float = 0.7,
    worst_case_stuffing: bool = True,
    dbc_path: str | os.PathLike[str] | None = None,
) -> dict[str, BusLoad]:
    """The load of every bus of ``topology`` at tick period ``period_s`` (bus name -> load).

    .. math:: U_b = \\frac{1}{T} \\sum_{m \\in \\mathrm{tick}(b)} C_m
              + \\sum_{m \\in \\mathrm{cyclic}(b)} \\frac{f_m}{T_{c,m}} C_m,
       \\qquad T_{\\min}(U^*) = \\frac{\\sum_{\\mathrm{tick}(b)} C_m}
              {U^* - \\sum_{\\mathrm{cyclic}(b)} f_m C_m / T_{c,m}}

    with :math:`C_m` from :func:`message_frame_time_s`, :math:`f_m` frames per cycle
    :math:`T_{c,m}`, and :math:`U^*` 1 or ``design_limit``.

    Parameters
    ----------
    period_s : float
        Tick period T [s], > 0.
    bitrate, data_bitrate : float
        Nominal and (CAN FD with BRS) data-phase bit rates [bit/s].
    topology : {"single", "gateway"}
        :data:`BUS_SEGMENTS`.
    design_limit : float
        The load a design allows (0 < limit <= 1), for ``fits`` and ``min_period_design_s``.
    worst_case_stuffing : bool
    dbc_path : path, optional
        The DBC (default ``dbc/netsusp.dbc``; ``netsusp_dbc.path("fd")`` for CAN FD).
    """
    if not (period_s > 0 and math.isfinite(period_s)):
        raise ParameterError(f"period_s = {period_s} s: must be finite and > 0")
    if not 0 < design_limit <= 1:
        raise ParameterError(f"design_limit = {design_limit}: must be in (0, 1]")
    check_bitrates(bitrate, data_bitrate)
    spec = load_spec(dbc_path)
    buses = message_buses(spec, topology)
    frame_time = {name: message_frame_time_s(m, bitrate, data_bitrate,
                                             worst_case_stuffing=worst_case_stuffing)
                  for name, m in spec.messages.items()}  # C_m [s]
    out: dict[str, BusLoad] = {}
    for bus in _segments(topology):
        on_bus = sorted((m for m in spec.messages.values() if bus in buses[m.name]),
                        key=lambda m: m.frame_id)
        tick = [m for m in on_bus if m.send_type == "PER_TICK"]
        cyclic = [m for m in on_bus if m.send_type == "CYCLIC"]
        busy_tick = sum(frame_time[m.name] for m in tick)  # [s per tick]
        cyclic_busy = sum(message_rate_per_s(m, period_s) * frame_time[m.name]
                          for m in cyclic)  # [s/s]
        load = busy_tick / period_s + cyclic_busy
        out[bus] = BusLoad(
            bus=bus, period_s=period_s, bitrate=bitrate,
            data_bitrate=data_bitrate if any(m.is_fd and m.bitrate_switch for m in on_bus)
            else None,
            messages=tuple(m.name for m in on_bus), frames_per_tick=len(tick),
            per_tick_frames_per_s=len(tick) / period_s,
            cyclic_frames_per_s=sum(message_rate_per_s(m, period_s) for m in cyclic),
            busy_s_per_tick=busy_tick, cyclic_busy_s_per_s=cyclic_busy, load=load,
            min_period_s=_min_period(busy_tick, cyclic_busy, 1.0), design_limit=design_limit,
            min_period_design_s=_min_period(busy_tick, cyclic_busy, design_limit),
        )
    return out


def bus_load(
    period_s: float,
    bitrate: float = 500_000,
    *,
    data_bitrate: float | None = None,
    design_limit: float = 0.7,
    worst_case_stuffing: bool = True,
    dbc_path: str | os.PathLike[str] | None = None,
) -> BusLoad:
    """The load the DBC's message set puts on one bus carrying every node (``single``).

    :func:`topology_load` with ``topology="single"``; see there.

    Examples
    --------
    >>> round(bus_load(0.01).load, 5)  # classic, 500 kbit/s: (12 x 135 / T + 42 x 135) / 500 k
    0.33534
    """
    return topology_load(period_s, bitrate, data_bitrate=data_bitrate, topology="single",
                         design_limit=design_limit, worst_case_stuffing=worst_case_stuffing,
                         dbc_path=dbc_path)["CAN"]
