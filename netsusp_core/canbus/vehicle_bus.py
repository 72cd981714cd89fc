"""The full car's four corners on one CAN bus: their packets' fates and response times.

Each corner c in FL, FR, RL, RR is the quarter car's loop (:mod:`~netsusp_core.canbus.
network`): PLANT_TRUTH_c at k T, SENSOR_SAMPLE_c_TX when it has arrived, the injector's
SENSOR_SAMPLE_c_RX, ACTUATOR_CMD_c_TX T/2 after SYNC arrived and its forward
ACTUATOR_CMD_c_RX; SYNC is sent once per tick for the whole car.  The frames' layouts are
dbc/netsusp_vehicle_fd.dbc's (scripts/make_vehicle_dbc.py, from the quarter car's FD DBC);
their identifiers come from a priority assignment (:data:`ASSIGNMENTS`):

* ``"rate-monotonic"``: every loop frame has the period T, so rate-monotonic order is a
  tie everywhere; ties are broken by the quarter car's ID order of the roles
  (:data:`CORNER_ROLES`: command RX, command TX, sample RX, sample TX, truth -- the
  chain's last hop first), then by corner FL, FR, RL, RR.  This is the DBC's own numbering;
* ``"corners first"``: corner-major: all of FL's five frames (in role order) outrank all
  of FR's, then RL's, then RR's;
* ``"reversed"``: the rate-monotonic order turned upside down (the plant's RR truth
  first, FL's command forward last).

SYNC keeps 0x010 in every assignment (the time base, not a corner's frame).  The corner
frames take the slots 0x021 + 4 r, r = 0..19 in priority order: odd IDs, so the other
ECUs' :data:`~netsusp_core.canbus.network.BACKGROUND_IDS` keep one place between them
(0x008, 0x018 above every loop frame, 0x028 .. 0x058 in between, 0x100 .. below).

:func:`vehicle_fates` runs ``n_ticks`` ticks through :class:`~netsusp_core.canbus.model.
CanBus` with :func:`~netsusp_core.canbus.network.run_loops` (the quarter car's code, four
loops) and returns per corner whether each packet is usable at its release k + m (the
convention of :mod:`~netsusp_core.canbus.network`), each message's observed worst response
and its Davis et al. (2007) bound (:func:`vehicle_response_times`).  Pure and
deterministic: the other ECUs' phases and any bit errors from the seed's named streams.
docs/vehicle.md, *The four corners on one bus*.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Literal, get_args

import numpy as np

import netsusp_dbc
from netsusp_core.channels import BusSettings, ChannelRealisation
from netsusp_core.errors import ParameterError
from netsusp_core.protocol.spec import ProtocolSpec, load_spec
from netsusp_core.types import BoolArray
from netsusp_core.vehicle import CORNERS

from .model import QueuePolicy
from .network import (
    LoopFrame,
    LoopFrames,
    background_streams,
    background_timings,
    loop_bounds,
    loop_fates,
    run_loops,
    scenario_bus,
    worst_bits,
)
from .timing import ResponseTime, release_triggers, topology_response_times

__all__ = ["Assignment", "ASSIGNMENTS", "CORNER_ROLES", "SYNC_NAME", "SYNC_ID",
           "corner_message", "priority_order", "priority_ids", "vehicle_spec", "corner_specs",
           "vehicle_loops", "vehicle_response_times", "VehicleBusFates", "vehicle_fates",
           "rta_samples"]

Assignment = Literal["rate-monotonic", "corners first", "reversed"]
#: The priority assignments, as the table names them.
ASSIGNMENTS: tuple[Assignment, ...] = get_args(Assignment)
#: A corner's five frames in the quarter car's ID order (netsusp_fd.dbc: 0x20 .. 0x50).
CORNER_ROLES = ("ACTUATOR_CMD_RX", "ACTUATOR_CMD_TX", "SENSOR_SAMPLE_RX", "SENSOR_SAMPLE_TX",
                "PLANT_TRUTH")
SYNC_NAME, SYNC_ID = "SYNC", 0x010
#: The corner frames' IDs by priority rank r: 0x021 + 4 r (odd: between the other ECUs').
_FIRST_SLOT, _SLOT_STEP = 0x021, 4


def corner_message(role: str, corner: str) -> str:
    """The vehicle DBC's name of a corner's frame: ``SENSOR_SAMPLE_FL_TX``, ``PLANT_TRUTH_RR``
    (the ``_TX``/``_RX`` suffix stays last: the protocol pairs twins by it)."""
    for suffix in ("_TX", "_RX"):
        if role.endswith(suffix):
            return f"{role[:-3]}_{corner}{suffix}"
    return f"{role}_{corner}"


def _check(assignment: str) -> Assignment:
    if assignment not in ASSIGNMENTS:
        raise ParameterError(f"priority assignment {assignment!r}: use one of "
                             f"{', '.join(ASSIGNMENTS)}")
    return assignment  # type: ignore[return-value]


def priority_order(assignment: Assignment) -> list[str]:
    """The 20 corner frames, highest priority first (module docstring)."""
    rm = [corner_message(r, c) for r in CORNER_ROLES for c in CORNERS]
    match _check(assignment):
        case "rate-monotonic":
            return rm
        case "corners first":
            return [corner_message(r, c) for c in CORNERS for r in CORNER_ROLES]
        case "reversed":
            return rm[::-1]


def priority_ids(assignment: Assignment) -> dict[str, int]:
    """Every vehicle frame's CAN ID under ``assignment``: SYNC 0x010, the corner frames the
    slots 0x021 + 4 r in :func:`priority_order`."""
    return {SYNC_NAME: SYNC_ID, **{name: _FIRST_SLOT + _SLOT_STEP * r
                                   for r, name in enumerate(priority_order(assignment))}}


@functools.lru_cache(maxsize=len(ASSIGNMENTS))
def vehicle_spec(assignment: Assignment) -> ProtocolSpec:
    """The vehicle DBC's loop frames (SYNC and the corners') with the IDs of ``assignment``
    (layouts unchanged); the nodes' cyclic frames are left out (the study's bus)."""
    spec = load_spec(netsusp_dbc.path("vehicle_fd"))
    ids = priority_ids(assignment)
    if not set(ids) <= set(spec.messages):
        raise ParameterError(f"dbc/netsusp_vehicle_fd.dbc: messages {sorted(spec.messages)} "
                             f"lack some of the assignment's {sorted(ids)}")
    return ProtocolSpec(spec.path, spec.db, {n: dataclasses.replace(spec.messages[n],
                                                                    frame_id=ids[n])
                                             for n in spec.messages if n in ids})


@functools.lru_cache(maxsize=len(ASSIGNMENTS))
def corner_specs(assignment: Assignment) -> tuple[ProtocolSpec, ...]:
    """Per corner FL, FR, RL, RR the protocol a node speaks for it: the corner's five
    frames (IDs of ``assignment``) under the quarter car's logical names (PLANT_TRUTH,
    SENSOR_SAMPLE_TX/_RX, ACTUATOR_CMD_TX/_RX: the codec's records), with SYNC and the
    nodes' cyclic frames (NODE_STATUS_*, FAULT_STATS) shared by all four.  The message
    names stay the vehicle DBC's (``SENSOR_SAMPLE_FL_TX``): one name, one frame."""
    spec = load_spec(netsusp_dbc.path("vehicle_fd"))
    ids = priority_ids(assignment)
    own = {corner_message(r, c): (c, r.removesuffix("_TX").removesuffix("_RX"))
           for r in CORNER_ROLES for c in CORNERS}
    shared = {n: dataclasses.replace(m, frame_id=ids.get(n, m.frame_id))
              for n, m in spec.messages.items() if n not in own}
    return tuple(ProtocolSpec(spec.path, spec.db, {**shared, **{
        n: dataclasses.replace(spec.messages[n], frame_id=ids[n], logical=logical)
        for n, (c, logical) in own.items() if c == corner}}) for corner in CORNERS)


def vehicle_loops(assignment: Assignment) -> list[LoopFrames]:
    """The four corners' loops (FL, FR, RL, RR), sharing SYNC, no cyclic frames."""
    spec = vehicle_spec(assignment)

    def frame(name: str) -> LoopFrame:
        m = spec.message(name)
        return LoopFrame(m.name, m.frame_id, m.senders[0], worst_bits(m))

    def role(r: str, c: str) -> LoopFrame:
        return frame(corner_message(r, c))

    return [LoopFrames(sync=frame(SYNC_NAME), truth=(role("PLANT_TRUTH", c),),
                       sample_tx=(role("SENSOR_SAMPLE_TX", c),),
                       sample_rx=(role("SENSOR_SAMPLE_RX", c),),
                       command_tx=role("ACTUATOR_CMD_TX", c),
                       command_rx=role("ACTUATOR_CMD_RX", c), cyclic=(), spec=spec)
            for c in CORNERS]


def _triggers(assignment: Assignment) -> dict[tuple[str, str], tuple[str, str]]:
    """Which frame queues which (bus ``CAN``): the injector's forwards (from the DBC), each
    corner's sample on its own truth, every command on SYNC (as :func:`run_loops`)."""
    out = release_triggers(vehicle_spec(assignment), "single", node_events=False)
    for c in CORNERS:
        out[(corner_message("SENSOR_SAMPLE_TX", c), "CAN")] = (
            corner_message("PLANT_TRUTH", c), "CAN")
        out[(corner_message("ACTUATOR_CMD_TX", c), "CAN")] = (SYNC_NAME, "CAN")
    return out


@functools.lru_cache(maxsize=32)
def vehicle_response_times(bus: BusSettings, period_s: float,
                           assignment: Assignment) -> dict[str, ResponseTime]:
    """Davis's worst-case response time of every frame on the car's bus, the other ECUs'
    streams (:func:`~netsusp_core.canbus.network.background_timings`) included, queuing
    jitter derived along the trigger chains (holistic, as the quarter car's).  Cached: the
    holistic rounds take seconds to a minute where the jitters grow large (the
    rate-monotonic order, whose forwards outrank what triggers them); do not mutate."""
    results = topology_response_times(
        period_s, bus.bitrate, data_bitrate=bus.data_bitrate, topology="single",
        spec=vehicle_spec(assignment), triggers=_triggers(assignment),
        extra=background_timings(bus))
    return {r.name: r for r in results["CAN"]}


def rta_samples(bus: BusSettings, period_s: float, assignment: Assignment
                ) -> tuple[float, float]:
    """m_sc, m_ca = ceil(R / T) over the four corners (the buffers share one m), R from
    :func:`~netsusp_core.canbus.network.loop_bounds`; inf where the analysis has no bound
    (overload)."""
    if QueuePolicy(bus.queue) is not QueuePolicy.PRIORITY:
        raise ParameterError("network.queue = 'fifo': the response-time analysis (Davis et "
                             "al. 2007) assumes priority-ordered transmit queues")
    T = float(period_s)
    rt, triggers = vehicle_response_times(bus, T, assignment), _triggers(assignment)
    m = {"sensor_to_controller": 0.0, "controller_to_actuator": 0.0}
    for lf in vehicle_loops(assignment):
        for channel, (_, r) in loop_bounds(rt, triggers, lf, T, bus.bitrate).items():
            need = max(0, math.ceil(r / T - 1e-9)) if math.isfinite(r) else math.inf
            m[channel] = max(m[channel], need)
    return m["sensor_to_controller"], m["controller_to_actuator"]


@dataclasses.dataclass(frozen=True)
class VehicleBusFates:
    """One bus run of the car: per corner (columns FL, FR, RL, RR) whether the packet stamped
    k is usable at its release k + m, ``sample`` and ``command`` (K, 4) bool; per message
    its observed worst response (queued to end of frame) ``observed_s`` and its analysis
    ``bounds``; ``load`` the bus's busy fraction over the run; ``realisations`` per corner
    its two channels' fates (sensor -> controller, controller -> actuator), each (1, K):
    the delays the lockstep injector applies."""

    sample: BoolArray
    command: BoolArray
    observed_s: dict[str, float]
    bounds: dict[str, ResponseTime]
    load: float
    realisations: tuple[tuple[ChannelRealisation, ChannelRealisation], ...] = ()


def vehicle_fates(bus: BusSettings, period_s: float, n_ticks: int, m_sc: int, m_ca: int,
                  assignment: Assignment, seed: int = 0, *, analysis: bool = True
                  ) -> VehicleBusFates:
    """Run the car's frames and the other ECUs' through one bus for ``n_ticks`` ticks.

    Parameters
    ----------
    bus : BusSettings
        Bit rates, queues, ``background_load`` (0 .. 0.9), bit errors (``dbc`` unused:
        the frames are the vehicle DBC's).
    period_s : float
        T [s].
    n_ticks : int
    m_sc, m_ca : int
        The buffers' delay bounds [samples]: a packet counts if usable at k + m.
    assignment : {"rate-monotonic", "corners first", "reversed"}
    seed : int
        The other ECUs' phases (its ``bus_background`` stream), bit errors (``bus_errors``).
        Each ECU's stream has one mailbox (``run_loops(background_mailbox=True)``): on an
        overloaded bus its instances overrun instead of queuing without end.
    analysis : bool
        False: no response-time analysis (``bounds`` empty; it takes up to a minute for
        the rate-monotonic order at 50 % load).
    """
    T, loops = float(period_s), vehicle_loops(assignment)
    can_bus = scenario_bus(bus, seed)
    run = run_loops(can_bus, background_streams(bus, seed), T, n_ticks, loops,
                    background_mailbox=True)
    fates = tuple(loop_fates(run.sample_delivered[:, c], run.command_delivered[:, c],
                             run.controller_at, can_bus, lf.sync, T, m_sc, m_ca)
                  for c, lf in enumerate(loops))
    return VehicleBusFates(np.stack([sc.usable[0] for sc, _ in fates], axis=1),
                           np.stack([ca.usable[0] for _, ca in fates], axis=1),
                           dict(run.responses),
                           vehicle_response_times(bus, T, assignment) if analysis else {},
                           run.busy_s / run.horizon_s, fates)
