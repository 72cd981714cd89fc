"""The closed loop offline: many seeds x one scenario in one vectorised numpy run.

:func:`simulate` runs the period of :class:`netsusp_core.loop.Loop` -- the same
stages each node runs with S = 1 -- for S seeds, with the packet fates of both
channels drawn beforehand (:func:`draw_realisation`): tick k offers the packets stamped
k where they are usable (they arrive before their release at k + m).

A packet's fate (usable or not at its release tick) is drawn per seed from named
random streams (:func:`netsusp_core.channels.stream_rng`), so a seed means the same
thing in a batch, alone, and on the bus (the fault injector draws the same fates).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from netsusp_core.channels import (
    CHANNELS,
    BusSettings,
    ChannelModel,
    ChannelRealisation,
    bus_model,
    sample_channels,
    stack_fates,
    stream_rng,
)
from netsusp_core.errors import ParameterError
from netsusp_core.failsafe import ActuatorRating, FailSafeLimits
from netsusp_core.loop import Loop, LoopRoad, RoadInformation, Wire
from netsusp_core.metrics import RunMetrics, run_metrics
from netsusp_core.road import Exosystem, draw_phases
from netsusp_core.system import ControlLaw, CostWeights, NetworkedSystem
from netsusp_core.types import BoolArray, FloatArray, IntArray

__all__ = [
    "DIVERGENCE_LIMIT",
    "LoopSpec",
    "Realisation",
    "BatchResult",
    "draw_realisation",
    "road_phases",
    "simulate",
]

#: A state beyond this magnitude counts as diverged (m or m/s; physical runs are < 10).
DIVERGENCE_LIMIT = 1e6


@dataclass(frozen=True)
class LoopSpec:
    """A scenario for the engine: the system, both channels and the run length.

    Parameters
    ----------
    system : NetworkedSystem
    sensor_to_controller, controller_to_actuator : ChannelModel
        Their delay bounds must equal ``system.m_sc`` and ``system.m_ca`` [samples].
    n_ticks : int
        K, the run length [samples], >= 1.
    failsafe : FailSafeLimits, optional
        The actuator's watchdog and the controller's sensor-hold limit
        (:mod:`netsusp_core.failsafe`); None: the paper's buffers, holding for ever.
    rating : ActuatorRating, optional
        The actuator's limits (a command beyond them is rejected and held over); None:
        any force, the paper's actuator.
    bus : BusSettings, optional
        ``[network] model = "can"``: the packets cross this bus (its delays and losses,
        :mod:`netsusp_core.canbus.network`), the channel models' draws on top; None: the
        channel models alone.
    """

    system: NetworkedSystem
    sensor_to_controller: ChannelModel
    controller_to_actuator: ChannelModel
    n_ticks: int
    failsafe: FailSafeLimits | None = None
    rating: ActuatorRating | None = None
    bus: BusSettings | None = None

    def __post_init__(self) -> None:
        for name, m in zip(CHANNELS, (self.system.m_sc, self.system.m_ca), strict=True):
            channel = getattr(self, name)
            if channel.delay_bound_samples != m:
                raise ParameterError(
                    f"{name}.delay_bound_samples={channel.delay_bound_samples} must equal the"
                    f" system's bound {m} samples"
                )
        if int(self.n_ticks) < 1:
            raise ParameterError(f"n_ticks must be >= 1, got {self.n_ticks!r}")


@dataclass(frozen=True)
class Realisation:
    """Everything random in a batch of runs: road phases and both channels' packet fates.

    Attributes
    ----------
    seeds : tuple of int
        The S scenario seeds.
    phases : (S, p) array
        Road phases theta_i of eq. (5) [rad].
    sensor_to_controller, controller_to_actuator : ChannelRealisation
        Packet fates, arrays (S, K).
    """

    seeds: tuple[int, ...]
    phases: FloatArray
    sensor_to_controller: ChannelRealisation
    controller_to_actuator: ChannelRealisation


def road_phases(exo: Exosystem, seeds: Sequence[int]) -> FloatArray:
    """The road phases theta_i of eq. (5) for scenario seeds, each from its "road" stream.

    Parameters
    ----------
    exo : Exosystem
        Gives p, the number of cosines.
    seeds : sequence of int
        S scenario seeds.

    Returns
    -------
    (S, p) array
        Phases [rad], uniform in [0, 2 pi).
    """
    return np.stack([draw_phases(stream_rng(int(s), "road"), exo.p) for s in seeds])


def draw_realisation(spec: LoopSpec, seeds: Sequence[int]) -> Realisation:
    """Draw road phases and packet fates, one independent stream per seed and use.

    Parameters
    ----------
    spec : LoopSpec
    seeds : sequence of int
        Scenario seeds (>= 0), S of them.

    Returns
    -------
    Realisation
    """
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ParameterError("seeds must not be empty")
    system = spec.system
    channels = {key: getattr(spec, key) for key in CHANNELS}
    fates = draw_fates(channels, spec.bus, system.plant.T, spec.n_ticks,
                       (system.m_sc, system.m_ca), seeds)
    return Realisation(seeds, road_phases(system.exo, seeds), **fates)


def draw_fates(channels: dict[str, ChannelModel], bus: BusSettings | None, T: float, K: int,
               m: tuple[int, int], seeds: Sequence[int]) -> dict[str, ChannelRealisation]:
    """Both channels' packet fates, as :func:`draw_realisation` draws them, without the
    road: what the injector node needs (no plant model, so no scipy: docs/vm.md).

    Parameters
    ----------
    channels : dict
        ``{"sensor_to_controller": model, "controller_to_actuator": model}``.
    bus : BusSettings or None
        The CAN bus the packets cross (its fates first, the channel draws on top).
    T : float
        Sample period [s].
    K : int
        Ticks.
    m : (m_sc, m_ca)
        The buffers' delays [samples].
    seeds : sequence of int
        S scenario seeds.

    Returns
    -------
    dict of ChannelRealisation
        Keyed as ``channels``, arrays (S, K).
    """
    seeds = tuple(int(s) for s in seeds)
    fates = [sample_channels(model, [stream_rng(s, name) for s in seeds], K, T)
             for name, model in channels.items()]
    if bus is not None:  # the bus decides delays and losses; the draws stack on top
        on_bus = bus_model().fates(bus, T, K, m[0], m[1], seeds)
        fates = [stack_fates(b, f) for b, f in zip(on_bus, fates, strict=True)]
    return dict(zip(channels, fates, strict=True))


@dataclass(frozen=True)
class BatchResult:
    """Trajectories of a batch: (S, K, ...) arrays, K = n_ticks.

    Attributes
    ----------
    x : (S, K, 4) plant state x(k) [m, m, m/s, m/s]
    y : (S, K, 3) y_c(k) = [SMA m/s^2, SD m, TD m]
    u_command : (S, K) u(k) the controller sent [N]
    u_applied : (S, K) u_bar(k) buffer 2 applied [N]
    fresh_sc, fresh_ca : (S, K) buffer 1 / buffer 2 released a fresh packet at tick k
    m_sc, m_ca : the buffers' delays [samples]
    diverged : (S,) the state left ``DIVERGENCE_LIMIT``
    command_valid : (S, K) the controller's command of tick k was one (the sensor-hold
        limit; all True without a fail-safe)
    actuator_mode : (S, K) the watchdog's :class:`~netsusp_core.failsafe.ActuatorMode`
    """

    seeds: tuple[int, ...]
    x: FloatArray
    y: FloatArray
    u_command: FloatArray
    u_applied: FloatArray
    fresh_sc: BoolArray
    fresh_ca: BoolArray
    m_sc: int
    m_ca: int
    diverged: BoolArray
    command_valid: BoolArray
    actuator_mode: IntArray

    @property
    def drops(self) -> IntArray:
        """PDS per seed: release ticks at which a buffer found no fresh packet.

        Buffer 1 releases from tick m_sc on, buffer 2 from m_ca on; the last m
        packets of a channel would be released after the run and are not counted
        (docs/derivation.md s. 4): this is what the receiving nodes can count too.
        """
        out: IntArray = np.count_nonzero(~self.fresh_sc[:, self.m_sc :], axis=1) + (
            np.count_nonzero(~self.fresh_ca[:, self.m_ca :], axis=1)
        )
        return out

    def metrics(self, weights: CostWeights) -> list[RunMetrics]:
        """Per-seed figures; a diverged seed's RMS and J are infinite, never NaN."""
        y = np.where(self.diverged[:, None, None], np.inf, self.y)
        u = np.where(self.diverged[:, None], np.inf, self.u_applied)
        return run_metrics(y, u, weights, self.drops)


def simulate(
    spec: LoopSpec,
    law: ControlLaw,
    seeds: Sequence[int] | None = None,
    *,
    realisation: Realisation | None = None,
    x0: FloatArray | None = None,
    road: bool = True,
    wire: Wire | None = None,
    road_information: RoadInformation = RoadInformation.PAPER,
) -> BatchResult:
    """Run the closed loop for every seed at once.

    Parameters
    ----------
    spec : LoopSpec
    law : ControlLaw
        From :func:`netsusp_core.design.design`.
    seeds : sequence of int
        Scenario seeds (ignored when ``realisation`` is given).
    realisation : Realisation, optional
        Pre-drawn randomness (e.g. shared by several controllers: paired comparison).
    x0 : (4,) array, optional
        Initial plant state [m, m, m/s, m/s] (default 0, as in the paper).
    road : bool
        False switches the road off (the homogeneous response, for stability checks).
    wire : Wire, optional
        What the bus does to the values (:func:`netsusp_core.prediction.dbc_wire`);
        default: nothing (exact values).
    road_information : RoadInformation
        PAPER: w(k) known (eq. (16) as the paper assumes); OBSERVER: estimated from
        the road velocities that arrive with the samples.

    Returns
    -------
    BatchResult
    """
    if realisation is None:
        if seeds is None:
            raise ParameterError("give seeds or a realisation")
        realisation = draw_realisation(spec, seeds)
    S, K = len(realisation.seeds), spec.n_ticks
    usable_sc = np.ascontiguousarray(realisation.sensor_to_controller.usable.T)  # (K, S)
    usable_ca = np.ascontiguousarray(realisation.controller_to_actuator.usable.T)
    if usable_sc.shape != (K, S):
        raise ParameterError(f"realisation has shape {usable_sc.T.shape}, spec needs {(S, K)}")
    system = spec.system
    loop_road = LoopRoad(system, realisation.phases if road else None, S, law, ticks=K)
    loop = Loop(system, law, loop_road, x0=x0, failsafe=spec.failsafe, rating=spec.rating,
                road_information=RoadInformation(road_information), wire=wire, ticks=K)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(K):
            loop.tick(k, usable_sc[k], usable_ca[k])
        plant = loop.plant.trace.columns  # type: ignore[union-attr]
        controller = loop.controller.trace.columns  # type: ignore[union-attr]
        xs = plant["truth"][:, :4]  # (K, 4, S)
        # NaN propagates through max and fails the comparison: counted as diverged.
        diverged = ~(np.abs(xs).max(axis=(0, 1)) <= DIVERGENCE_LIMIT)
    return BatchResult(
        seeds=realisation.seeds,
        x=xs.transpose(2, 0, 1),
        y=plant["y"].transpose(2, 0, 1),
        u_command=controller["u"].T,
        u_applied=plant["u_applied"].T,
        fresh_sc=controller["fresh"].T,
        fresh_ca=plant["fresh"].T,
        m_sc=system.m_sc,
        m_ca=system.m_ca,
        diverged=diverged,
        command_valid=controller["valid"].T,
        actuator_mode=plant["mode"].T,
    )
