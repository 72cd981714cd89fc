"""Scenarios: one validated description of a run, from a TOML file or a dict.

A scenario fixes the plant reading, the road, the sample period, both channels, the
controller, the seed and the duration.  The keys are declared once,
in the schema dataclasses below (:class:`ScenarioFile` and its tables: type, default, limit,
doc; :mod:`netsusp_core.schema` checks a parsed file against them); the rules between keys
follow in :func:`scenario_from_dict`.  Validation happens before anything runs; every error
is one line that starts with the dotted key and gives the value and the limit
(:class:`ScenarioError`, a ValueError): ``sensor_to_controller.delay_bound_s: must be a whole
number of sample periods (T = 0.1 s), got 0.05 = 0.5 samples``.  Every key, its unit,
default and limit: docs/scenarios.md (checked against the schema by a test).
:func:`load_scenario` also computes the design once, so that a scenario whose design fails
is refused too, naming the key the failure traces to (:func:`check_design`).

Example (``scenarios/table2_a.toml``)::

    name = "table2_a"
    seed = 1
    duration_s = 20.0
    sample_period_s = 0.1
    controller = "paper"

    [road]
    gd0 = 64e-6          # or: class = "B"
    velocity = 20.0

    [sensor_to_controller]
    delay_bound_s = 0.2
    delivery_probability = 0.98

    [controller_to_actuator]
    delay_bound_s = 0.4
    delivery_probability = 0.95

    [failsafe]           # optional; these are the defaults (docs/nodes.md, *The `[failsafe]` table*)
    enabled = true       # false: no watchdog, buffer 2 holds for ever (the paper)
    watchdog_periods = 3
    ramp_periods = 5
    recovery_commands = 3
    sensor_hold_limit = 3
"""

from __future__ import annotations

import enum
import math
import re
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal, cast

import numpy as np

import netsusp_dbc
from netsusp_core.channels import (
    CHANNELS,
    BusSettings,
    ChannelModel,
    GilbertElliott,
    Outage,
    bus_model,
)
from netsusp_core.design import ControllerName, Design, design
from netsusp_core.errors import NetsuspError, ScenarioError, SolverError
from netsusp_core.failsafe import ActuatorRating, FailSafeLimits
from netsusp_core.loop import RoadInformation
from netsusp_core.plant import MassReading, QuarterCarParameters, discretise
from netsusp_core.road import ISO_8608_CLASSES, RoadParameters, exosystem, number_of_cosines
from netsusp_core.schema import (
    Items,
    Number,
    NumberOr,
    OneOf,
    Rule,
    Shown,
    Table,
    Whole,
    check_key,
    fmt,
    load,
    show,
)
from netsusp_core.simulator import LoopSpec
from netsusp_core.system import PAPER_WEIGHTS, CostWeights, NetworkedSystem, RoadCoupling

__all__ = ["Mode", "FrameFormat", "RealtimeLimits", "Scenario", "ChannelSpec", "ScenarioFile",
           "scenario_from_dict", "scenario_from_toml", "load_scenario", "check_design",
           "default_name", "MAX_TICKS", "MAX_PERIOD_S", "MIN_PERIOD_S", "MAX_DELAY_SAMPLES",
           "MAX_NAME_LENGTH", "MAX_SEED", "MAX_OUTAGES", "MAX_FILE_BYTES"]

#: Longest sample period [s]: SYNC's PERIOD_US signal (20 bit, us) carries up to 1.048575 s.
MAX_PERIOD_S = 1.048575
#: Shortest sample period [s]: PERIOD_US counts whole microseconds (T must be a whole number
#: of them; 1e-9 s would go out as 0 us).
MIN_PERIOD_S = 1e-6
#: Longest run a scenario may ask for [ticks]: 10^7 (2.8 h at T = 1 ms, 11.6 days at
#: T = 0.1 s).  What a run keeps per tick (measured, tracemalloc): the plant node 74 B of
#: arrays (x(k), v(k), y(k), u(k), fresh, actuator mode) + 16 B of timing (CPU per tick,
#: lateness) + 8 B of latency samples; the injector 28 B of drawn fates (67 B while it
#: draws them); controller and sensor only their 8-16 B of timing; the offline engine
#: (the launcher's prediction, ``netsusp simulate``) 102 B kept, ~140 B at its peak.  So
#: 10^7 ticks is about 1 GB in the plant node and 1.4 GB in the engine.
MAX_TICKS = 10_000_000
#: Largest buffer delay [samples]: :class:`~netsusp_core.system.NetworkedSystem`'s limit.
MAX_DELAY_SAMPLES = 200
#: Longest scenario name: the launcher's run folder ``<name>-YYYYmmdd-HHMMSS`` must fit in
#: its 100 characters.
MAX_NAME_LENGTH = 84
#: Largest seed: TOML's integers are 64-bit signed.
MAX_SEED = 2**63 - 1
#: Most outages per channel (each is a pass over the run's ticks when the fates are drawn).
MAX_OUTAGES = 100
#: Largest scenario file [bytes] (the shipped ones are < 1 kB; /dev/zero is refused).
MAX_FILE_BYTES = 1 << 20


class Mode(enum.StrEnum):
    """How the nodes keep time (docs/nodes.md)."""

    #: Every tick waits for the frames of the previous stage: deterministic, equals
    #: the offline simulator.
    LOCKSTEP = "lockstep"
    #: The plant ticks every T seconds of wall clock; whatever has arrived is used.
    REALTIME = "realtime"


class FrameFormat(enum.StrEnum):
    """Which frames carry the loop (docs/protocol.md): the DBC the nodes load."""

    #: Classic CAN, 8-byte frames: a sample in three (``dbc/netsusp.dbc``).
    CLASSIC = "classic"
    #: CAN FD with bit-rate switch: a sample in one 16-byte frame (``dbc/netsusp_fd.dbc``).
    FD = "fd"


@dataclass(frozen=True)
class RealtimeLimits:
    """When a realtime run counts as having kept time (the launcher's verdict, exit 4).

    Attributes
    ----------
    deadline_miss_fraction : float
        Largest share of the plant's and the controller's ticks that may open more than
        T/2 late (default 0.01).
    lateness_p99_ms : float or None
        Largest p99 lateness of those gates [ms] (default None: T/2, the deadline).
    relative_deviation : float
        Largest relative difference of J (eq. (8)) from the offline prediction
        (default 0.25: timing may change which packets count as late; a run that kept
        time stays within it, one that fell behind does not -- docs/nodes.md).
    """

    deadline_miss_fraction: Annotated[float, _PROBABILITY, "largest share of the plant's and "
                                      "the controller's ticks that open more than T/2 late"] = 0.01
    lateness_p99_ms: Annotated[float | None, Number(0.0, low_open=True, unit="ms"),
                               Shown("T/2"), "largest p99 lateness of those ticks"] = None
    relative_deviation: Annotated[float, Number(0.0), "largest relative difference of J "
                                  "(eq. (8)) from the offline prediction"] = 0.25


@dataclass(frozen=True)
class ChannelSpec:
    """A channel as the scenario gives it: the model plus realtime delay settings."""

    model: ChannelModel
    #: In realtime mode an on-time frame is held back ``tau * T`` plus up to this jitter.
    realtime_jitter_ms: float = 0.0


#: The full car's controllers: four corner designs, or one central design (docs/vehicle.md).
VehicleController = Literal["corner", "central"]
#: The priority assignments of the car's frames (netsusp_core.canbus.vehicle_bus.ASSIGNMENTS;
#: spelled here too: the core's scenario does not import the bus layer).
PriorityAssignment = Literal["rate-monotonic", "corners first", "reversed"]


@dataclass(frozen=True)
class VehicleSettings:
    """The ``[vehicle]`` table: which controller runs and the frames' priority assignment."""

    controller: VehicleController = "corner"
    priority: PriorityAssignment = "rate-monotonic"


@dataclass(frozen=True)
class Scenario:
    """Everything one run needs; build the engine objects with :meth:`loop_spec`."""

    name: str
    seed: int
    duration_s: float
    sample_period_s: float
    controller: ControllerName
    mode: Mode
    road_information: RoadInformation
    plant: QuarterCarParameters
    road: RoadParameters
    coupling: RoadCoupling
    weights: CostWeights
    sensor_to_controller: ChannelSpec
    controller_to_actuator: ChannelSpec
    description: str = ""
    frame_format: FrameFormat = FrameFormat.FD
    realtime: RealtimeLimits = RealtimeLimits()
    #: The actuator's watchdog and the controller's sensor-hold limit (the ``[failsafe]``
    #: table); None when ``enabled = false``: buffer 2 holds for ever (the paper).
    failsafe: FailSafeLimits | None = FailSafeLimits()
    #: The actuator's rating (the ``[actuator]`` table); None when ``enabled = false``.
    actuator: ActuatorRating | None = ActuatorRating()
    #: ``[network] model = "can"``: the bus the packets cross; None: the random channels.
    network: BusSettings | None = None
    #: ``[vehicle]``: the full car's four corners on one bus (docs/vehicle.md s. 8); None:
    #: the quarter car.
    vehicle: VehicleSettings | None = None
    #: :meth:`system` and :meth:`design`, once computed (not copied by ``replace``).
    _cache: dict[str, object] = field(default_factory=dict, init=False, repr=False,
                                      compare=False)

    @property
    def n_ticks(self) -> int:
        """K, the run length [samples]."""
        return max(1, round(self.duration_s / self.sample_period_s))

    @property
    def dbc_path(self) -> Path:
        """The DBC of the scenario's frame format (package data of ``netsusp_dbc``)."""
        return Path(netsusp_dbc.path(self.frame_format.value))

    @property
    def lateness_limit_ms(self) -> float:
        """The realtime verdict's p99 lateness limit [ms] (T/2 unless the scenario says)."""
        limit = self.realtime.lateness_p99_ms
        return 500.0 * self.sample_period_s if limit is None else limit

    @property
    def m_sc(self) -> int:
        return self.sensor_to_controller.model.delay_bound_samples

    @property
    def m_ca(self) -> int:
        return self.controller_to_actuator.model.delay_bound_samples

    def system(self) -> NetworkedSystem:
        """The networked system of eq. (1) and (6)-(7) with the buffers' delays (built
        once per scenario object, then shared: it is read-only)."""
        cached = self._cache.get("system")
        if cached is None:
            T = self.sample_period_s
            cached = self._cache["system"] = NetworkedSystem(
                plant=discretise(T, self.plant),
                exo=exosystem(T, self.road, self.plant),
                m_sc=self.m_sc,
                m_ca=self.m_ca,
                weights=self.weights,
                coupling=self.coupling,
            )
        return cast(NetworkedSystem, cached)

    def loop_spec(self, system: NetworkedSystem | None = None) -> LoopSpec:
        return LoopSpec(
            system=system or self.system(),
            sensor_to_controller=self.sensor_to_controller.model,
            controller_to_actuator=self.controller_to_actuator.model,
            n_ticks=self.n_ticks,
            failsafe=self.failsafe,
            rating=self.actuator,
            bus=self.network,
        )

    def design(self, system: NetworkedSystem | None = None) -> Design:
        """The scenario's controller designed for ``system`` (default :meth:`system`).

        The design of the scenario's own system is computed once and kept: ``load_scenario``
        computes it to refuse a scenario whose design fails, the launcher and the
        controller node then reuse it.
        """
        if system is not None and system is not self._cache.get("system"):
            return design(system, self.controller)
        cached = self._cache.get("design")
        if cached is None:
            cached = self._cache["design"] = design(self.system(), self.controller)
        return cast(Design, cached)

    def with_controller(self, controller: str) -> Scenario:
        """The same scenario with another controller (ScenarioError if unknown)."""
        return replace(self, controller=check_key(ScenarioFile, "controller", controller))


# -- the schema: every key of a scenario file, its type, default and limit (docs/scenarios.md) --
_PROBABILITY = Number(0.0, 1.0)
_PERIODS = Whole(1, MAX_TICKS, "periods")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_NAME_RULE = Rule(lambda s: bool(_NAME.fullmatch(s)) and ".." not in s
                  and len(s) <= MAX_NAME_LENGTH,
                  f"1..{MAX_NAME_LENGTH} of A-Z a-z 0-9 '_' '.' '-', starting with a letter or "
                  "digit, without '..' (the run's folder inside results/)")
_PLANT, _ROAD, _FAILSAFE = QuarterCarParameters(), RoadParameters(), FailSafeLimits()
_RATING = ActuatorRating()


class PlantTable(Table):
    """``[plant]``: how Table 1 is read (netsusp_core.plant)."""

    mass_reading: Annotated[MassReading, "Table 1's masses: weights in N (mass = weight / "
                            "g) or already kg"] = _PLANT.mass_reading
    gravity: Annotated[float, Number(0.0, low_open=True, unit="m/s^2"), "g of mass = "
                       "weight / g"] = _PLANT.gravity


class RoadTable(Table):
    """``[road]``: the road of eq. (4)-(5)."""

    class_: Annotated[str | None, OneOf(tuple(ISO_8608_CLASSES), lambda s: s.strip().upper()),
                      "ISO 8608 class: sets gd0 (not with gd0)"] = None
    gd0: Annotated[float | None, Number(0.0, low_open=True, unit="m^3"),
                   Shown("6.4e-05 (class B)"), "G_d(Omega_0), the roughness"] = None
    velocity: Annotated[float, Number(0.0, low_open=True, unit="m/s"),
                        "v0: with length, at most 4096 cosines (p of eq. (5))"] = _ROAD.velocity
    length: Annotated[float, Number(0.0, low_open=True, unit="m"), "l"] = _ROAD.length
    coupling: Annotated[RoadCoupling, "how the road enters the sampled plant (zoh: eq. (1))"
                        ] = RoadCoupling.ZOH


class WeightsTable(Table):
    """``[weights]``: cost (8)."""

    q1: Annotated[float, Number(0.0, unit="1/(m/s^2)^2"), "on the sprung-mass acceleration"
                  ] = PAPER_WEIGHTS.q1
    q2: Annotated[float, Number(0.0, unit="1/m^2"), "on the suspension deflection"
                  ] = PAPER_WEIGHTS.q2
    q3: Annotated[float, Number(0.0, unit="1/m^2"), "on the tyre deflection"] = PAPER_WEIGHTS.q3
    R: Annotated[float, Number(0.0, low_open=True, unit="1/N^2"), "on the force"
                 ] = PAPER_WEIGHTS.R


class GilbertElliottTable(Table):
    """``[<channel>.gilbert_elliott]``: the burst-loss chain (netsusp_core.channels)."""

    p_good_to_bad: Annotated[float, _PROBABILITY, "per sample; the two transitions sum > 0"]
    p_bad_to_good: Annotated[float, _PROBABILITY, "per sample"]
    loss_good: Annotated[float, _PROBABILITY, "loss probability in Good"] = 0.0
    loss_bad: Annotated[float, _PROBABILITY, "loss probability in Bad"] = 1.0


class OutageTable(Table):
    """One ``[[<channel>.outages]]``: the channel is down for ``[start_s, end_s)``."""

    start_s: Annotated[float, Number(0.0, unit="s"), "before the run ends"]
    end_s: Annotated[float, Number(0.0, unit="s"), "after start_s"]


class ChannelTable(Table):
    """``[sensor_to_controller]``, ``[controller_to_actuator]``: one channel's model."""

    delay_bound_s: Annotated[float | Literal["rta"] | None,
                             NumberOr(Number(0.0, unit="s"), ("rta",)), Shown("0"),
                             "m T: a whole number of periods, at most 200 samples, fewer than "
                             "the run's ticks (not with delay_bound_samples); 'rta': m = "
                             "ceil(R/T) from the bus's worst-case response time R (network.model "
                             "= 'can')"] = None
    delay_bound_samples: Annotated[int | None, Whole(0, MAX_DELAY_SAMPLES, "samples",
                                                     "the design's limit"),
                                   "m, fewer than the run's ticks"] = None
    loss_model: Annotated[Literal["bernoulli", "gilbert_elliott"], "gilbert_elliott needs the "
                          "gilbert_elliott table"] = "bernoulli"
    delivery_probability: Annotated[float | None, _PROBABILITY, Shown("1"),
                                    "delta (bernoulli only)"] = None
    gilbert_elliott: GilbertElliottTable | None = None
    late_probability: Annotated[float, _PROBABILITY, "a delivered frame arrives late"] = 0.0
    corruption_probability: Annotated[float, _PROBABILITY, "a frame is corrupted"] = 0.0
    duplicate_probability: Annotated[float, _PROBABILITY, "a frame is sent twice"] = 0.0
    outages: Annotated[tuple[OutageTable, ...], Items(MAX_OUTAGES), "scheduled down times"] = ()
    realtime_jitter_ms: Annotated[float, Number(0.0, unit="ms"), "realtime: an on-time frame "
                                  "is held back tau T plus up to this; at most the run's "
                                  "duration"] = 0.0


class FailsafeTable(Table):
    """``[failsafe]``: the actuator's watchdog and the sensor-hold limit (docs/nodes.md)."""

    enabled: Annotated[bool, "false: no watchdog, buffer 2 holds for ever (the paper)"] = True
    watchdog_periods: Annotated[int, _PERIODS, "N_w"] = _FAILSAFE.watchdog_periods
    ramp_periods: Annotated[int, _PERIODS, "N_r"] = _FAILSAFE.ramp_periods
    recovery_commands: Annotated[int, _PERIODS, "K"] = _FAILSAFE.recovery_commands
    sensor_hold_limit: Annotated[int, _PERIODS, "buffer 1's holds in a row"
                                 ] = _FAILSAFE.sensor_hold_limit


class ActuatorTable(Table):
    """``[actuator]``: the actuator's rating; a command beyond it is rejected and held over
    (netsusp_core.failsafe.Plausibility; docs/nodes.md, *Fail-safe*)."""

    enabled: Annotated[bool, "false: any force the DBC can carry (the paper's actuator)"
                       ] = True
    max_force_n: Annotated[float, Number(0.0, low_open=True, unit="N"),
                           "the largest force magnitude"] = _RATING.max_force_n
    max_rate_n_per_s: Annotated[float, Number(0.0, low_open=True, unit="N/s"),
                                "the largest change per second between applied commands"
                                ] = _RATING.max_rate_n_per_s


class NetworkTable(Table):
    """``[network]``: what carries the packets (docs/protocol.md, *The injector as the bus*)."""

    model: Annotated[Literal["random", "can"], "random: the channel tables' draws alone; can: "
                     "one CAN bus (the draws on top, if the tables ask for them)"] = "random"
    bitrate: Annotated[float, Number(1_000.0, 10_000_000.0, unit="bit/s"),
                       "nominal (arbitration) bit rate"] = 500_000.0
    data_bitrate: Annotated[float, Number(1_000.0, 20_000_000.0, unit="bit/s"),
                            "CAN FD data-phase bit rate, at least bitrate"] = 2_000_000.0
    queue: Annotated[Literal["priority", "fifo"], "every node's transmit queue"] = "priority"
    background_load: Annotated[float, Number(0.0, 0.9), "the other ECUs' share of the bus"
                               ] = 0.0
    bit_error_rate: Annotated[float, Number(0.0, 0.001), "per bit; a destroyed frame is sent "
                              "again, a node at TEC 256 goes bus-off"] = 0.0


class VehicleTable(Table):
    """``[vehicle]``: the full car, 7 DOF, its four corners on one bus (docs/vehicle.md)."""

    controller: Annotated[VehicleController, "corner: four quarter-car designs (the "
                          "scenario's controller); central: one design on the full model"
                          ] = "corner"
    priority: Annotated[PriorityAssignment, "the frames' CAN IDs (docs/vehicle.md s. 7)"
                        ] = "rate-monotonic"


class ScenarioFile(Table):
    """A scenario file's keys as given (checked by :func:`netsusp_core.schema.load`)."""

    name: Annotated[str | None, _NAME_RULE, Shown("the file's name"), "the run's name"] = None
    description: Annotated[str, "free text"] = ""
    seed: Annotated[int, Whole(0, MAX_SEED), "the road's and the channels' draws"] = 1
    sample_period_s: Annotated[float, Number(MIN_PERIOD_S, MAX_PERIOD_S, unit="s",
                                             why="SYNC's PERIOD_US: whole microseconds, 20 bit"),
                               "T, a whole number of microseconds"] = 0.1
    duration_s: Annotated[float, Number(0.0, low_open=True, unit="s"), "at least one period, "
                          f"at most {MAX_TICKS} ticks"] = 20.0
    controller: Annotated[ControllerName, "the design (netsusp_core.design)"] = "paper"
    mode: Annotated[Mode, "how the nodes keep time"] = Mode.LOCKSTEP
    road_information: Annotated[RoadInformation, "w(k) known (paper) or estimated"
                                ] = RoadInformation.PAPER
    frame_format: Annotated[FrameFormat, "the DBC the nodes load: fd (authenticated) or "
                            "classic (E2E only: --insecure)"] = FrameFormat.FD
    plant: PlantTable = PlantTable()
    road: RoadTable = RoadTable()
    weights: WeightsTable = WeightsTable()
    realtime: RealtimeLimits = RealtimeLimits()
    failsafe: FailsafeTable = FailsafeTable()
    actuator: ActuatorTable = ActuatorTable()
    network: NetworkTable = NetworkTable()
    sensor_to_controller: ChannelTable = ChannelTable()
    controller_to_actuator: ChannelTable = ChannelTable()
    vehicle: Annotated[VehicleTable | None, "absent: the quarter car"] = None


def default_name(stem: str) -> str:
    """A valid scenario name from a file's stem (used when the file gives no ``name``)."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", stem).replace("..", "_")
    cleaned = re.sub(r"^[^A-Za-z0-9]+", "", cleaned)[:MAX_NAME_LENGTH]
    return cleaned or "scenario"


# -- the rules between keys ------------------------------------------------------------------
def _period(T: float) -> float:
    us = T * 1e6
    if abs(us - round(us)) > 1e-6 * us:
        raise ScenarioError(f"sample_period_s: must be a whole number of microseconds (SYNC's "
                            f"PERIOD_US), got {show(T)} = {us:.6g} us")
    return T


def _duration(duration: float, T: float) -> float:
    Number(T, unit="s", why=f"at least one sample period, sample_period_s = {T}").check(
        "duration_s", duration)
    ticks = duration / T
    if ticks > MAX_TICKS + 0.5:
        count = f"{round(ticks)}" if ticks < 1e15 else f"{ticks:.3g}"
        raise ScenarioError(
            f"duration_s: {fmt(duration)} s at T = {fmt(T)} s is {count} ticks (limit "
            f"{MAX_TICKS}; the plant node and the engine keep ~100 bytes a tick): at most "
            f"{fmt(MAX_TICKS * T)} s at this period")
    return duration


def _delay_bound(section: str, ch: ChannelTable, T: float, n_ticks: int,
                 bound: tuple[str, float] | None) -> int:
    """m of one channel [samples], from delay_bound_samples or delay_bound_s; ``bound``
    (``model = "can"`` with priority queues): the channel's slowest message and its R [s]."""
    if ch.delay_bound_samples is not None and ch.delay_bound_s is not None:
        raise ScenarioError(f"{section}.delay_bound_samples: give delay_bound_s or "
                            "delay_bound_samples, not both")
    if ch.delay_bound_s == "rta":
        key = f"{section}.delay_bound_s"
        if bound is None:
            raise ScenarioError(f"{key}: 'rta' needs network.model = 'can' with network.queue "
                                "= 'priority' (the bound is the bus's worst-case response time)")
        m = _rta_samples(key, bound, T)
    elif ch.delay_bound_samples is not None:
        key, m = f"{section}.delay_bound_samples", ch.delay_bound_samples
    else:
        key, seconds = f"{section}.delay_bound_s", float(ch.delay_bound_s or 0.0)
        samples = seconds / T
        m = round(samples)
        if abs(samples - m) > 1e-9 * max(1.0, samples):
            raise ScenarioError(f"{key}: must be a whole number of sample periods (T = {fmt(T)} "
                                f"s), got {show(seconds)} = {samples:.6g} samples")
        if m > MAX_DELAY_SAMPLES:
            raise ScenarioError(f"{key}: must be at most {MAX_DELAY_SAMPLES} samples (the "
                                f"design's limit; {fmt(MAX_DELAY_SAMPLES * T)} s at T = {fmt(T)} "
                                f"s), got {show(seconds)} = {m} samples")
    if m >= n_ticks:
        raise ScenarioError(f"{key}: {m} samples must be less than the run's {n_ticks} ticks "
                            "(duration_s): the buffer would never release a packet")
    if bound is not None and m < (need := _rta_samples(key, bound, T)):
        name, r = bound
        raise ScenarioError(f"{key}: {m} samples ({fmt(m * T * 1e3)} ms) is below the bus's "
                            f"worst-case response time of {name}, R = {fmt(r * 1e3)} ms, which "
                            f"needs m = ceil(R/T) = {need} (T = {fmt(T * 1e3)} ms)")
    return m


def _rta_samples(key: str, bound: tuple[str, float], T: float) -> int:
    """m = ceil(R / T), at least 0 (R < 0: the packet is in before its own tick's stage)."""
    name, r = bound
    if not math.isfinite(r):
        raise ScenarioError(f"{key}: {name} has no worst-case response time on this bus at "
                            f"T = {fmt(T * 1e3)} ms (overloaded, or jitter without a bound)")
    m = max(0, math.ceil(r / T - 1e-9))  # 1e-9: R a whole number of periods stays m
    if m > MAX_DELAY_SAMPLES:
        raise ScenarioError(f"{key}: 'rta' gives {m} samples ({name}, R = {fmt(r * 1e3)} ms), "
                            f"more than the design's {MAX_DELAY_SAMPLES}")
    return m


def _network(f: ScenarioFile, T: float) -> tuple[BusSettings | None,
                                                  dict[str, tuple[str, float]]]:
    """The bus of ``model = "can"`` (None for the random model) and, with priority queues,
    each channel's slowest message and R [s] (:class:`~netsusp_core.channels.BusModel`)."""
    n = f.network
    if n.model == "random":
        return None, {}
    if n.data_bitrate < n.bitrate:
        raise ScenarioError(f"network.data_bitrate: must be at least network.bitrate = "
                            f"{fmt(n.bitrate)} bit/s, got {fmt(n.data_bitrate)}")
    bus = BusSettings(dbc=f.frame_format.value, bitrate=n.bitrate, data_bitrate=n.data_bitrate,
                      queue=n.queue, background_load=n.background_load,
                      bit_error_rate=n.bit_error_rate)
    if n.queue != "priority" or f.vehicle is not None:  # the car: its m given (_vehicle_rules)
        return bus, {}
    try:
        return bus, bus_model().bounds(bus, T)
    except NetsuspError as exc:
        raise ScenarioError(f"network.model: {exc}") from None


def _burst(section: str, ch: ChannelTable) -> GilbertElliott | None:
    where = f"{section}.gilbert_elliott"
    if ch.loss_model == "bernoulli":
        if ch.gilbert_elliott is not None:
            raise ScenarioError(f"{where}: only with loss_model = 'gilbert_elliott' (the loss "
                                "model is 'bernoulli')")
        return None
    ge = ch.gilbert_elliott
    if ge is None:
        raise ScenarioError(f"{where}: required table when loss_model = 'gilbert_elliott'")
    if ch.delivery_probability is not None:
        raise ScenarioError(f"{section}.delivery_probability: not with loss_model = "
                            "'gilbert_elliott' (the burst model draws the losses)")
    if ge.p_good_to_bad + ge.p_bad_to_good <= 0:
        raise ScenarioError(f"{where}.p_bad_to_good: p_good_to_bad + p_bad_to_good must be "
                            "> 0 (else the chain has no stationary state), got 0 and 0")
    return GilbertElliott(ge.p_good_to_bad, ge.p_bad_to_good, ge.loss_good, ge.loss_bad)


def _outages(section: str, ch: ChannelTable, duration: float) -> tuple[Outage, ...]:
    for i, o in enumerate(ch.outages):
        item = f"{section}.outages[{i}]"
        if o.end_s <= o.start_s:
            raise ScenarioError(f"{item}.end_s: must be > start_s = {fmt(o.start_s)} s, got "
                                f"{fmt(o.end_s)}")
        if o.start_s >= duration:
            raise ScenarioError(f"{item}.start_s: must be < duration_s = {fmt(duration)} s (an "
                                f"outage after the run ends does nothing), got {fmt(o.start_s)}")
    return tuple(Outage(o.start_s, o.end_s) for o in ch.outages)


def _channel(section: str, ch: ChannelTable, T: float, n_ticks: int,
             duration: float, bound: tuple[str, float] | None = None) -> ChannelSpec:
    model = ChannelModel(
        delay_bound_samples=_delay_bound(section, ch, T, n_ticks, bound),
        delivery_probability=(1.0 if ch.delivery_probability is None
                              else ch.delivery_probability),
        burst=_burst(section, ch),
        late_probability=ch.late_probability,
        corruption_probability=ch.corruption_probability,
        duplicate_probability=ch.duplicate_probability,
        outages=_outages(section, ch, duration),
    )
    Number(0.0, duration * 1e3, unit="ms", why="up to the run's duration_s").check(
        f"{section}.realtime_jitter_ms", ch.realtime_jitter_ms)
    return ChannelSpec(model=model, realtime_jitter_ms=ch.realtime_jitter_ms)


def _road(r: RoadTable, plant: QuarterCarParameters) -> RoadParameters:
    if r.class_ is not None and r.gd0 is not None:
        raise ScenarioError("road.gd0: give class or gd0, not both")
    gd0 = ISO_8608_CLASSES[r.class_] if r.class_ is not None else r.gd0 or _ROAD.gd0
    road = RoadParameters(gd0=gd0, velocity=r.velocity, length=r.length)
    try:
        number_of_cosines(road, plant)
    except NetsuspError:
        try:  # the plant's natural frequency sets p too: blame it if the road is fine
            number_of_cosines(road, QuarterCarParameters())
            key = "plant.gravity"
        except NetsuspError:
            key = ("road.velocity" if r.velocity != _ROAD.velocity and r.length == _ROAD.length
                   else "road.length")
        with np.errstate(all="ignore"):
            p = ((road.beta2 - road.beta1) * plant.body_natural_frequency * road.length
                 / (2.0 * np.pi * road.velocity) + 1.0)
        raise ScenarioError(f"{key}: the road of {fmt(road.length)} m at {fmt(road.velocity)}"
                            f" m/s (gravity {fmt(plant.gravity)} m/s^2) needs p = {p:.3g} "
                            "cosines, more than the exosystem's 4096") from None
    return road


def scenario_from_dict(d: Mapping[str, Any], *, default_name: str = "scenario") -> Scenario:
    """Validate a scenario mapping (as parsed from TOML).

    Parameters
    ----------
    d : mapping
        The scenario's keys and tables (:class:`ScenarioFile`; docs/scenarios.md).
    default_name : str
        The name when ``d`` gives none (checked like one).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        The first key that is missing, unknown, of the wrong type or out of range; the
        message starts with the dotted key (``sensor_to_controller.delay_bound_s: ...``)
        and gives the value and the limit.  The design is not computed here
        (:func:`load_scenario` does).
    """
    return _build(load(ScenarioFile, d), default_name)


def _build(f: ScenarioFile, default_name: str) -> Scenario:
    """The Scenario of a checked file: the rules between keys, then the engine's objects."""
    name = f.name if f.name is not None else check_key(ScenarioFile, "name", default_name)
    T = _period(f.sample_period_s)
    duration = _duration(f.duration_s, T)
    n_ticks = max(1, round(duration / T))
    plant = QuarterCarParameters(mass_reading=f.plant.mass_reading, gravity=f.plant.gravity)
    road = _road(f.road, plant)
    w = f.weights
    fs = f.failsafe
    _vehicle_rules(f)
    bus, bounds = _network(f, T)
    sc = _channel("sensor_to_controller", f.sensor_to_controller, T, n_ticks, duration,
                  bounds.get("sensor_to_controller"))
    ca = _channel("controller_to_actuator", f.controller_to_actuator, T, n_ticks, duration,
                  bounds.get("controller_to_actuator"))
    if f.mode is Mode.REALTIME and ca.model.delay_bound_samples < 1:
        raise ScenarioError(
            "controller_to_actuator.delay_bound_s: realtime mode needs at least one sample "
            f"(T = {T} s): a command computed after x(k) is sampled cannot act at tick k"
        )
    return Scenario(
        name=name,
        description=f.description,
        seed=f.seed,
        duration_s=duration,
        sample_period_s=T,
        controller=f.controller,
        mode=f.mode,
        road_information=f.road_information,
        plant=plant,
        road=road,
        coupling=f.road.coupling,
        weights=CostWeights(q1=w.q1, q2=w.q2, q3=w.q3, R=w.R),
        sensor_to_controller=sc,
        controller_to_actuator=ca,
        frame_format=f.frame_format,
        realtime=f.realtime,
        failsafe=(FailSafeLimits(fs.watchdog_periods, fs.ramp_periods, fs.recovery_commands,
                                 fs.sensor_hold_limit) if fs.enabled else None),
        actuator=(ActuatorRating(f.actuator.max_force_n, f.actuator.max_rate_n_per_s)
                  if f.actuator.enabled else None),
        network=bus,
        vehicle=None if f.vehicle is None else VehicleSettings(f.vehicle.controller,
                                                               f.vehicle.priority),
    )


def _toml(value: object) -> str:
    return str(value).lower() if isinstance(value, bool) else show(value)


def _vehicle_rules(f: ScenarioFile) -> None:
    """What the full car's run needs (``[vehicle]``): its frames are the vehicle DBC's
    (CAN FD) on one CAN bus; its stages have no watchdog, rating or road observer yet; its
    buffers' bounds are given (the car's holistic analysis takes up to a minute:
    docs/vehicle.md s. 7).  Lockstep and realtime alike."""
    if f.vehicle is None:
        return
    rules = [
        ("network.model", f.network.model, "can", "the four corners share one CAN bus"),
        ("frame_format", f.frame_format.value, "fd", "the vehicle DBC's frames are CAN FD"),

        ("road_information", f.road_information.value, "paper",
         "the full car's controllers know w(k)"),
        ("failsafe.enabled", f.failsafe.enabled, False,
         "the full car's stages have no watchdog yet"),
        ("actuator.enabled", f.actuator.enabled, False,
         "the full car's stages have no actuator rating yet"),
    ]
    for key, got, need, why in rules:
        if got != need:
            raise ScenarioError(f"{key}: must be {_toml(need)} with [vehicle] ({why}), got "
                                f"{_toml(got)}")
    for section in CHANNELS:
        if getattr(f, section).delay_bound_s == "rta":
            raise ScenarioError(f"{section}.delay_bound_s: 'rta' is not available with "
                                "[vehicle] (the car's analysis takes up to a minute: "
                                "scripts/vehicle_table.py --rta gives its m); give "
                                "delay_bound_samples")


def scenario_from_toml(text: str, *, default_name: str = "scenario") -> Scenario:
    """Parse and validate TOML text (a text without a single key is refused).

    Raises
    ------
    ScenarioError
        ``scenario: not valid TOML ...``, ``scenario: no keys ...`` or the first bad key.
    """
    return scenario_from_dict(_parse(text), default_name=default_name)


def _parse(text: str) -> dict[str, Any]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario: not valid TOML: {exc}") from None
    if not data:
        raise ScenarioError("scenario: no keys (an empty file or only comments); give at "
                            "least its name")
    return data


# -- which key a failing design traces to ----------------------------------------------------
def _blame(sc: Scenario, given: Mapping[str, Any], inputs: tuple[str, ...]) -> tuple[str, str]:
    """The first scenario key that sets one of the design's failing ``inputs`` and differs
    from its default, with its value shown; ("", "") if none does.

    ``inputs`` name the :class:`NetworkedSystem`'s parts (``weights.q1``, ``plant``,
    ``m_ca``, ``m_sc``, ``T``: :class:`~netsusp_core.errors.SolverError`'s ``inputs``).
    """
    candidates: list[tuple[str, object, object]] = []
    for part in inputs:
        section, _, name = part.partition(".")
        if section == "weights":
            candidates.append((part, getattr(sc.weights, name), getattr(PAPER_WEIGHTS, name)))
        elif part == "plant":
            candidates += [("plant.gravity", sc.plant.gravity, _PLANT.gravity),
                           ("plant.mass_reading", sc.plant.mass_reading, _PLANT.mass_reading)]
        elif part in ("m_ca", "m_sc"):
            channel = "controller_to_actuator" if part == "m_ca" else "sensor_to_controller"
            table = given.get(channel)
            table = table if isinstance(table, Mapping) else {}
            key = "delay_bound_samples" if "delay_bound_samples" in table else "delay_bound_s"
            candidates.append((f"{channel}.{key}",
                               f"{getattr(sc, part)} samples", "0 samples"))
        elif part == "T":
            candidates.append(("sample_period_s", sc.sample_period_s,
                               ScenarioFile.sample_period_s))
    for key, value, at_default in candidates:
        if value != at_default:
            return key, value if isinstance(value, str) else show(value)
    return "", ""


def check_design(sc: Scenario, given: Mapping[str, Any] | None = None) -> Scenario:
    """Compute ``sc``'s design once (kept by ``sc``); ScenarioError if it fails.

    One design run decides: a :class:`~netsusp_core.errors.SolverError` says which of the
    design's inputs the failure traces to and how (:func:`netsusp_core.design.diagnose`:
    a cost term that overflows, an input lost to rounding, transformation (10) that
    needs more precision than a double has, a weight far from the paper's); the message
    names the first scenario key that sets such an input and is not at its default,
    else ``sample_period_s`` (docs/scenarios.md, *A design that fails*).

    Parameters
    ----------
    sc : Scenario
    given : mapping, optional
        The scenario's tables as parsed: the delay's key is named as written there
        (``delay_bound_samples`` or ``delay_bound_s``).

    Returns
    -------
    Scenario
        ``sc``, its design computed.

    Raises
    ------
    ScenarioError
        ``<key>: the <controller> design fails with <value> (<condition and limit>; <why>)``.
    """
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")  # scipy's LinAlgWarning, overflow: not on stderr
            sc.design()
        return sc
    except (NetsuspError, ArithmeticError, ValueError) as exc:  # LinAlgError is a ValueError
        why = f"{type(exc).__name__}: {exc}".splitlines()[0]
        inputs = exc.inputs if isinstance(exc, SolverError) else ()
        key, shown = _blame(sc, given or {}, inputs)
        if key:
            assert isinstance(exc, SolverError)
            raise ScenarioError(f"{key}: the {sc.controller} design fails with {shown} "
                                f"({exc.condition}; {why})") from None
        raise ScenarioError(f"sample_period_s: the {sc.controller} design cannot be computed "
                            f"for this scenario at T = {fmt(sc.sample_period_s)} s ({why})"
                            ) from None


def load_scenario(path: str | Path, *, design: bool = True) -> Scenario:
    """Read and validate a scenario file and compute its design (errors name the file
    and the key).

    Parameters
    ----------
    path : str or Path
        A TOML file of at most MAX_FILE_BYTES, UTF-8 (a byte-order mark is allowed).
    design : bool, default True
        False: every key checked but the design not computed (:meth:`Scenario.design`
        computes it when first asked): for a process that needs no design, such as the
        sensor and injector nodes, which then never load scipy (docs/vm.md, *Speed*).

    Returns
    -------
    Scenario
        Its design computed once (:meth:`Scenario.design` returns it).

    Raises
    ------
    ScenarioError
        ``<path>: <key>: ...``: the file cannot be read, is too large, not UTF-8, not
        TOML, has no keys, a key is bad (:func:`scenario_from_dict`), or the design fails
        (:func:`check_design`).
    """
    p = Path(path)
    try:
        data = _read(p)
        scenario = scenario_from_dict(data, default_name=default_name(p.stem))
        return check_design(scenario, data) if design else scenario
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: {exc}") from None


def _read(p: Path) -> dict[str, Any]:
    """The file's tables as parsed (ScenarioError ``scenario: ...`` without the path)."""
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"scenario: cannot read the file "
                            f"({exc.strerror or type(exc).__name__})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(f"scenario: larger than {MAX_FILE_BYTES} bytes: not a scenario file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenario: not UTF-8 text (byte {exc.start}): not a TOML "
                            "file") from None
    return _parse(text)
