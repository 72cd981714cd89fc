"""Scenarios: one validated description of a run, from a TOML file or a dict.

A scenario fixes the plant reading, the road, the sample period, both channels, the
controller, the seed and the duration.  Validation happens before anything runs;
every error names the key and the reason (:class:`ScenarioError`, a ValueError).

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
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

from netsusp_core.channels import ChannelModel, GilbertElliott, Outage, check_delay_bound
from netsusp_core.design import (
    DESIGNS,
    ControllerName,
    CostWeights,
    Design,
    NetworkedSystem,
    RoadCoupling,
    design,
)
from netsusp_core.errors import NetsuspError, ScenarioError
from netsusp_core.failsafe import FailSafeLimits
from netsusp_core.loop import RoadInformation
from netsusp_core.plant import MassReading, QuarterCarParameters, discretise
from netsusp_core.road import ISO_8608_CLASSES, RoadParameters, exosystem
from netsusp_core.simulator import LoopSpec

__all__ = ["Mode", "FrameFormat", "RealtimeLimits", "Scenario", "ChannelSpec", "scenario_from_dict", "scenario_from_toml",
           "load_scenario", "MAX_TICKS"]

#: Longest sample period [s]: SYNC's PERIOD_US signal (20 bit, us) carries up to 1.048575 s.
MAX_PERIOD_S = 1.048575
#: Longest run a scenario may ask for [ticks]: 10^7 (2.8 h at T = 1 ms, 11.6 days at
#: T = 0.1 s).  The plant node and the offline prediction keep ~80 bytes per tick.
MAX_TICKS = 10_000_000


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

    deadline_miss_fraction: float = 0.01
    lateness_p99_ms: float | None = None
    relative_deviation: float = 0.25


@dataclass(frozen=True)
class ChannelSpec:
    """A channel as the scenario gives it: the model plus realtime delay settings."""

    model: ChannelModel
    #: In realtime mode an on-time frame is held back ``tau * T`` plus up to this jitter.
    realtime_jitter_ms: float = 0.0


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
    frame_format: FrameFormat = FrameFormat.CLASSIC
    realtime: RealtimeLimits = RealtimeLimits()
    #: The actuator's watchdog and the controller's sensor-hold limit (the ``[failsafe]``
    #: table); None when ``enabled = false``: buffer 2 holds for ever (the paper).
    failsafe: FailSafeLimits | None = FailSafeLimits()

    @property
    def n_ticks(self) -> int:
        """K, the run length [samples]."""
        return max(1, round(self.duration_s / self.sample_period_s))

    @property
    def dbc_path(self) -> Path:
        """The DBC of the scenario's frame format (package data of ``netsusp_dbc``)."""
        from netsusp_core.protocol.spec import default_dbc_path

        return default_dbc_path(self.frame_format.value)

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
        T = self.sample_period_s
        return NetworkedSystem(
            plant=discretise(T, self.plant),
            exo=exosystem(T, self.road, self.plant),
            m_sc=self.m_sc,
            m_ca=self.m_ca,
            weights=self.weights,
            coupling=self.coupling,
        )

    def loop_spec(self, system: NetworkedSystem | None = None) -> LoopSpec:
        return LoopSpec(
            system=system or self.system(),
            sensor_to_controller=self.sensor_to_controller.model,
            controller_to_actuator=self.controller_to_actuator.model,
            n_ticks=self.n_ticks,
            failsafe=self.failsafe,
        )

    def design(self, system: NetworkedSystem | None = None) -> Design:
        return design(system or self.system(), self.controller)

    def with_controller(self, controller: str) -> Scenario:
        """The same scenario with another controller (ScenarioError if unknown)."""
        return replace(self, controller=_controller(controller))


def _controller(name: object) -> ControllerName:
    if name not in DESIGNS:
        raise ScenarioError(f"controller: must be one of {', '.join(DESIGNS)}, got {name!r}")
    return cast(ControllerName, name)


def _table(section: str, value: object) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{section}: must be a table, got {type(value).__name__} {value!r}")
    return value


def _choice(key: str, value: object, enum_type: type[enum.Enum]) -> Any:
    try:
        if not isinstance(value, str):
            raise ValueError
        return enum_type(value)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in enum_type)
        raise ScenarioError(f"{key}: must be one of {allowed}, got {value!r}") from None


_TOP_KEYS = {
    "name",
    "description",
    "seed",
    "duration_s",
    "sample_period_s",
    "controller",
    "mode",
    "road_information",
    "road",
    "plant",
    "weights",
    "sensor_to_controller",
    "controller_to_actuator",
    "frame_format",
    "realtime",
    "failsafe",
}
_CHANNEL_KEYS = {
    "delay_bound_s",
    "delay_bound_samples",
    "delivery_probability",
    "loss_model",
    "gilbert_elliott",
    "late_probability",
    "corruption_probability",
    "duplicate_probability",
    "outages",
    "realtime_jitter_ms",
}


def _check_keys(section: str, d: Mapping[str, Any], allowed: set[str]) -> None:
    for key in d:
        if key not in allowed:
            where = f"{section}.{key}" if section else key
            raise ScenarioError(f"{where}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _number(section: str, d: Mapping[str, Any], key: str, default: float | None) -> float:
    where = f"{section}.{key}" if section else key
    if key not in d:
        if default is None:
            raise ScenarioError(f"{where}: required key is missing")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: must be a finite number, got {v!r}")
    return float(v)


def _channel(section: str, d: Any, T: float) -> ChannelSpec:
    if not isinstance(d, Mapping):
        raise ScenarioError(f"{section}: must be a table, got {type(d).__name__}")
    _check_keys(section, d, _CHANNEL_KEYS)
    try:
        if "delay_bound_samples" in d and "delay_bound_s" in d:
            raise ScenarioError(f"{section}: give delay_bound_s or delay_bound_samples, not both")
        if "delay_bound_samples" in d:
            m = check_delay_bound(f"{section}.delay_bound_samples", d["delay_bound_samples"])
        else:
            m = check_delay_bound(
                f"{section}.delay_bound_s", _number(section, d, "delay_bound_s", 0.0), T
            )
        loss_model = d.get("loss_model", "bernoulli")
        burst = None
        if loss_model == "gilbert_elliott":
            ge = d.get("gilbert_elliott")
            if not isinstance(ge, Mapping):
                raise ScenarioError(
                    f"{section}.gilbert_elliott: required table when loss_model = 'gilbert_elliott'"
                )
            _check_keys(
                f"{section}.gilbert_elliott",
                ge,
                {"p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"},
            )
            burst = GilbertElliott(
                p_good_to_bad=_number(f"{section}.gilbert_elliott", ge, "p_good_to_bad", None),
                p_bad_to_good=_number(f"{section}.gilbert_elliott", ge, "p_bad_to_good", None),
                loss_good=_number(f"{section}.gilbert_elliott", ge, "loss_good", 0.0),
                loss_bad=_number(f"{section}.gilbert_elliott", ge, "loss_bad", 1.0),
            )
        elif loss_model != "bernoulli":
            raise ScenarioError(
                f"{section}.loss_model: must be 'bernoulli' or 'gilbert_elliott', got {loss_model!r}"
            )
        outages = []
        raw_outages = d.get("outages", [])
        if not isinstance(raw_outages, list):
            raise ScenarioError(f"{section}.outages: must be a list of {{start_s, end_s}} tables")
        for i, o in enumerate(raw_outages):
            if not isinstance(o, Mapping):
                raise ScenarioError(f"{section}.outages[{i}]: must be a table {{start_s, end_s}}")
            _check_keys(f"{section}.outages[{i}]", o, {"start_s", "end_s"})
            try:
                outages.append(
                    Outage(
                        _number(f"{section}.outages[{i}]", o, "start_s", None),
                        _number(f"{section}.outages[{i}]", o, "end_s", None),
                    )
                )
            except ScenarioError:
                raise
            except NetsuspError as exc:
                raise ScenarioError(f"{section}.outages[{i}]: {exc}") from exc
        model = ChannelModel(
            delay_bound_samples=m,
            delivery_probability=_number(section, d, "delivery_probability", 1.0),
            burst=burst,
            late_probability=_number(section, d, "late_probability", 0.0),
            corruption_probability=_number(section, d, "corruption_probability", 0.0),
            duplicate_probability=_number(section, d, "duplicate_probability", 0.0),
            outages=tuple(outages),
        )
        jitter = _number(section, d, "realtime_jitter_ms", 0.0)
        if jitter < 0:
            raise ScenarioError(f"{section}.realtime_jitter_ms: must be >= 0, got {jitter}")
    except ScenarioError:
        raise
    except NetsuspError as exc:
        raise ScenarioError(f"{section}: {exc}") from exc
    return ChannelSpec(model=model, realtime_jitter_ms=jitter)


def scenario_from_dict(d: Mapping[str, Any], *, default_name: str = "scenario") -> Scenario:
    """Validate a scenario mapping (as parsed from TOML)."""
    if not isinstance(d, Mapping):
        raise ScenarioError(f"scenario: must be a table, got {type(d).__name__}")
    _check_keys("", d, _TOP_KEYS)
    T = _number("", d, "sample_period_s", 0.1)
    if not 0 < T <= MAX_PERIOD_S:
        raise ScenarioError(f"sample_period_s: must be in (0, {MAX_PERIOD_S}] s (SYNC's "
                            f"PERIOD_US), got {T}")
    duration = _number("", d, "duration_s", 20.0)
    if duration < T:
        raise ScenarioError(f"duration_s: must be >= sample_period_s={T}, got {duration}")
    if duration / T > MAX_TICKS:
        raise ScenarioError(
            f"duration_s: {duration} s at T = {T} s is {duration / T:.3g} ticks (limit {MAX_TICKS})"
        )
    seed = d.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed: must be a whole number >= 0, got {seed!r}")
    controller = _controller(d.get("controller", "paper"))
    mode: Mode = _choice("mode", d.get("mode", "lockstep"), Mode)
    info: RoadInformation = _choice(
        "road_information", d.get("road_information", "paper"), RoadInformation
    )
    try:
        plant_d = _table("plant", d.get("plant", {}))
        _check_keys("plant", plant_d, {"mass_reading", "gravity"})
        mass_reading = _choice("plant.mass_reading", plant_d.get("mass_reading", "weight"),
                               MassReading)
        plant = QuarterCarParameters(
            mass_reading=mass_reading, gravity=_number("plant", plant_d, "gravity", 9.8)
        )
        road_d = _table("road", d.get("road", {}))
        _check_keys("road", road_d, {"class", "gd0", "velocity", "length", "coupling"})
        if "class" in road_d and "gd0" in road_d:
            raise ScenarioError("road: give class or gd0, not both")
        if "class" in road_d:
            cls = str(road_d["class"]).upper()
            if cls not in ISO_8608_CLASSES:
                raise ScenarioError(
                    f"road.class: must be one of {', '.join(ISO_8608_CLASSES)}, got {road_d['class']!r}"
                )
            gd0 = ISO_8608_CLASSES[cls]
        else:
            gd0 = _number("road", road_d, "gd0", 64e-6)
        road = RoadParameters(
            gd0=gd0,
            velocity=_number("road", road_d, "velocity", 20.0),
            length=_number("road", road_d, "length", 400.0),
        )
        coupling = _choice("road.coupling", road_d.get("coupling", "zoh"), RoadCoupling)
        w_d = _table("weights", d.get("weights", {}))
        _check_keys("weights", w_d, {"q1", "q2", "q3", "R"})
        weights = CostWeights(
            q1=_number("weights", w_d, "q1", 8e7),
            q2=_number("weights", w_d, "q2", 1.5e7),
            q3=_number("weights", w_d, "q3", 2e7),
            R=_number("weights", w_d, "R", 212.05),
        )
    except ScenarioError:
        raise
    except NetsuspError as exc:
        raise ScenarioError(str(exc)) from exc
    frame_format: FrameFormat = _choice("frame_format", d.get("frame_format", "classic"),
                                        FrameFormat)
    limits = _limits(d.get("realtime", {}))
    failsafe = _failsafe(d.get("failsafe", {}))
    sc = _channel("sensor_to_controller", d.get("sensor_to_controller", {}), T)
    ca = _channel("controller_to_actuator", d.get("controller_to_actuator", {}), T)
    if mode is Mode.REALTIME and ca.model.delay_bound_samples < 1:
        raise ScenarioError(
            "controller_to_actuator.delay_bound_s: realtime mode needs at least one sample "
            f"(T = {T} s): a command computed after x(k) is sampled cannot act at tick k"
        )
    return Scenario(
        name=str(d.get("name", default_name)),
        description=str(d.get("description", "")),
        seed=seed,
        duration_s=duration,
        sample_period_s=T,
        controller=controller,
        mode=mode,
        road_information=info,
        plant=plant,
        road=road,
        coupling=coupling,
        weights=weights,
        sensor_to_controller=sc,
        controller_to_actuator=ca,
        frame_format=frame_format,
        realtime=limits,
        failsafe=failsafe,
    )


def _limits(value: object) -> RealtimeLimits:
    d = _table("realtime", value)
    _check_keys("realtime", d, {"deadline_miss_fraction", "lateness_p99_ms",
                                "relative_deviation"})
    default = RealtimeLimits()
    fraction = _number("realtime", d, "deadline_miss_fraction", default.deadline_miss_fraction)
    if not 0 <= fraction <= 1:
        raise ScenarioError(f"realtime.deadline_miss_fraction: must be in [0, 1], got {fraction}")
    lateness = None
    if "lateness_p99_ms" in d:
        lateness = _number("realtime", d, "lateness_p99_ms", None)
        if lateness <= 0:
            raise ScenarioError(f"realtime.lateness_p99_ms: must be > 0 ms, got {lateness}")
    deviation = _number("realtime", d, "relative_deviation", default.relative_deviation)
    if deviation < 0:
        raise ScenarioError(f"realtime.relative_deviation: must be >= 0, got {deviation}")
    return RealtimeLimits(fraction, lateness, deviation)


#: The ``[failsafe]`` table's limits, in sample periods (FailSafeLimits' fields).
_FAILSAFE_LIMITS = ("watchdog_periods", "ramp_periods", "recovery_commands", "sensor_hold_limit")


def _failsafe(value: object) -> FailSafeLimits | None:
    """The ``[failsafe]`` table: FailSafeLimits (defaults when absent), None if disabled.

    Parameters
    ----------
    value : object
        The table as parsed (``{}`` when the scenario has none).

    Returns
    -------
    FailSafeLimits or None
        None when ``enabled = false``; the limits are checked even then (a typo in a
        disabled table is still refused).

    Raises
    ------
    ScenarioError
        Not a table, an unknown key, ``enabled`` not a boolean, or a limit not a whole
        number in [1, MAX_TICKS] periods.
    """
    d = _table("failsafe", value)
    _check_keys("failsafe", d, {"enabled", *_FAILSAFE_LIMITS})
    enabled = d.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ScenarioError(f"failsafe.enabled: must be true or false, got {enabled!r}")
    default = FailSafeLimits()
    given: dict[str, int] = {}
    for key in _FAILSAFE_LIMITS:
        v = d.get(key, getattr(default, key))
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_TICKS:
            raise ScenarioError(f"failsafe.{key}: must be a whole number of periods in "
                                f"[1, {MAX_TICKS}], got {v!r}")
        given[key] = v
    return FailSafeLimits(**given) if enabled else None


def scenario_from_toml(text: str, *, default_name: str = "scenario") -> Scenario:
    """Parse and validate TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario is not valid TOML: {exc}") from exc
    return scenario_from_dict(data, default_name=default_name)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (errors name the file and the key)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario file ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {exc.start}): not a TOML file") from None
    try:
        return scenario_from_toml(text, default_name=p.stem)
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: {exc}") from exc
