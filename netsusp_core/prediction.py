"""The offline prediction of a bus run: the same scenario, seed and rounding, no bus.

A lockstep run of the four nodes must reproduce it (to 1e-9; in practice to the last
bits): the fault injector draws its packet fates from the same seeded streams
(:func:`netsusp_core.simulator.draw_realisation`) and the wire rounds as
:func:`dbc_wire` does.  Used by the launcher, the report and the tests.

The one module of netsusp_core's maths that reads the wire: it composes the loop with the
DBC's rounding (docs/nodes.md, *Layers*).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import cast

import numpy as np
from cantools.database.can import Signal

import netsusp_core.canbus  # noqa: F401  (registers the bus of [network] model = "can")
from netsusp_core.canbus.vehicle_bus import Assignment, VehicleBusFates, corner_specs, vehicle_fates
from netsusp_core.channels import CHANNELS, ChannelModel, ChannelRealisation
from netsusp_core.design import design
from netsusp_core.errors import EncodeError, ParameterError
from netsusp_core.loop import RoadInformation, Wire
from netsusp_core.protocol.codec import sample_frames
from netsusp_core.protocol.records import Identity, SensorSample
from netsusp_core.protocol.spec import MessageSpec, ProtocolSpec, load_spec
from netsusp_core.scenario import Scenario
from netsusp_core.simulator import BatchResult, LoopSpec, draw_fates, simulate
from netsusp_core.types import FloatArray
from netsusp_core.vehicle_loop import VehicleRun, simulate_vehicle
from netsusp_core.vehicle_stages import vehicle_model

__all__ = ["Quantiser", "signal_quantiser", "sample_quantiser", "force_quantiser", "dbc_wire",
           "offline_prediction", "passive_prediction", "vehicle_wire", "vehicle_bus_fates", "corner_fates",
           "vehicle_prediction"]


# -- what the wire does to physical values: cantools' rule, raw = round((value - offset) /
# scale) (half to even), then raw * scale + offset, with its strict range check (out of
# range or NaN is an EncodeError), vectorised over the offline engine's batches

#: A map from physical values to what a receiver decodes (same shape in and out).
Quantiser = Callable[[FloatArray], FloatArray]


def _quantiser(items: Sequence[tuple[MessageSpec, Signal]]) -> Quantiser:
    names = [f"message {m.name}: signal {s.name}" for m, s in items]
    limits = [f"[{float(s.minimum or 0)}, {float(s.maximum or 0)}] {s.unit or ''}"
              for _, s in items]
    scale = np.array([s.scale for _, s in items])
    offset = np.array([s.offset for _, s in items])
    lo = np.array([s.minimum for _, s in items]) - np.abs(scale) * 1e-6
    hi = np.array([s.maximum for _, s in items]) + np.abs(scale) * 1e-6
    n = len(items)

    def quantise(values: FloatArray) -> FloatArray:
        x = np.asarray(values, dtype=np.float64)
        if n > 1 and (x.ndim == 0 or x.shape[-1] != n):
            raise EncodeError(f"quantiser of {n} signals: last axis must have length {n}, "
                              f"got shape {x.shape}")
        bad = ~((x >= lo) & (x <= hi))  # NaN compares False: bad
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            col = index[-1] if n > 1 else 0
            raise EncodeError(f"{names[col]} value {float(x[index])!r} at index {index} outside"
                              f" {limits[col]}")
        out: FloatArray = np.rint((x - offset) / scale) * scale + offset
        return out if n > 1 else out.reshape(x.shape)

    return quantise


def signal_quantiser(
    message: str, signals: Sequence[str], dbc_path: str | os.PathLike[str] | None = None
) -> Quantiser:
    """A quantiser for signals of one DBC message (values along the last axis)."""
    m = load_spec(dbc_path).message(message)
    return _quantiser([(m, m.signal(s)) for s in signals])


def sample_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """What the controller decodes of a sensor packet: (..., 5) x1..x4, v -> same shape."""
    return _sample_quantiser(load_spec(dbc_path))


def _sample_quantiser(spec: ProtocolSpec) -> Quantiser:
    items = [(spec.resolve(logical, Identity.RX), name)
             for logical, sigs in sample_frames(spec, SensorSample) for name in sigs]
    return _quantiser([(m, m.signal(s)) for m, s in items])


def force_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """What the actuator decodes of a force [N] (any shape)."""
    return signal_quantiser(load_spec(dbc_path).resolve("ACTUATOR_CMD", Identity.RX).name,
                            ["FORCE"], dbc_path)


def dbc_wire(dbc_path: str | os.PathLike[str] | None = None) -> Wire:
    """The bus's rounding of samples and forces, read from the DBC (cantools' rule, the
    quantisers below), for :func:`netsusp_core.simulator.simulate`."""
    return _wire(load_spec(dbc_path))


def _wire(spec: ProtocolSpec) -> Wire:
    force = spec.resolve("ACTUATOR_CMD", Identity.RX)
    return Wire(sample=_sample_quantiser(spec),
                force=_quantiser([(force, force.signal("FORCE"))]))


def vehicle_wire(assignment: Assignment) -> Wire:
    """The full car's rounding: one corner's (every corner's frames have its layout)."""
    return _wire(corner_specs(assignment)[0])


def vehicle_bus_fates(scenario: Scenario) -> VehicleBusFates:
    """The car's bus run for the scenario's seed: every corner's packet fates, the frames'
    IDs of its priority assignment (:func:`~netsusp_core.canbus.vehicle_bus.vehicle_fates`,
    no response-time analysis); computed once per scenario object."""
    cached = scenario._cache.get("vehicle_fates")
    if cached is None:
        if scenario.vehicle is None or scenario.network is None:
            raise ParameterError(f"scenario {scenario.name}: the car's bus needs [vehicle] and "
                                 "[network] model = 'can'")
        cached = scenario._cache["vehicle_fates"] = vehicle_fates(
            scenario.network, scenario.sample_period_s, scenario.n_ticks, scenario.m_sc,
            scenario.m_ca, scenario.vehicle.priority, scenario.seed, analysis=False)
    return cast(VehicleBusFates, cached)


def corner_fates(scenario: Scenario) -> list[tuple[ChannelRealisation, ChannelRealisation]]:
    """Per corner its two channels' fates for the scenario's seed (sensor -> controller,
    controller -> actuator, each (1, K)): what the injector applies.  The quarter car: one
    corner, the offline engine's draw (:func:`~netsusp_core.simulator.draw_realisation`);
    the full car: its bus run (:func:`vehicle_bus_fates`)."""
    if scenario.vehicle is not None:
        return list(vehicle_bus_fates(scenario).realisations)
    # the offline engine's channel draws without the road: no plant model, so the injector
    # never loads scipy (docs/vm.md)
    sc = scenario
    fates = draw_fates({key: getattr(sc, key).model for key in CHANNELS}, sc.network,
                       sc.sample_period_s, sc.n_ticks, (sc.m_sc, sc.m_ca), [sc.seed])
    return [(fates[CHANNELS[0]], fates[CHANNELS[1]])]


def vehicle_prediction(scenario: Scenario) -> VehicleRun:
    """The offline prediction of a full-car run (``[vehicle]``): the bus's fates
    (:func:`vehicle_bus_fates`), the road of the seed (:func:`~netsusp_core.vehicle_stages.
    vehicle_model`), the DBC's rounding, composed by :class:`~netsusp_core.vehicle_loop.
    VehicleLoop` -- what a lockstep run of the nodes must reproduce (S = 1)."""
    model, fates = vehicle_model(scenario), vehicle_bus_fates(scenario)
    assert scenario.vehicle is not None
    return simulate_vehicle(model.car, model.controller, systems=model.systems,
                            designs=model.designs, central=model.central,
                            ticks=scenario.n_ticks, seeds=1, rng=None,
                            weights=scenario.weights, arrivals=(fates.sample, fates.command),
                            phases=model.phases, wire=vehicle_wire(scenario.vehicle.priority))


def offline_prediction(
    scenario: Scenario, road_information: RoadInformation | None = None
) -> BatchResult:
    """Simulate ``scenario`` for its own seed through the DBC's quantisation.

    Parameters
    ----------
    scenario : Scenario
    road_information : RoadInformation, optional
        Default: the scenario's.

    Returns
    -------
    BatchResult
        One seed (S = 1).
    """
    if scenario.vehicle is not None:
        raise ParameterError(f"scenario {scenario.name}: [vehicle]: the full car's prediction "
                             "is vehicle_prediction")
    spec = scenario.loop_spec()
    law = scenario.design(spec.system).law
    return simulate(spec, law, [scenario.seed], wire=dbc_wire(scenario.dbc_path),
                    road_information=road_information or scenario.road_information)


def passive_prediction(scenario: Scenario) -> BatchResult:
    """The passive suspension (u = 0) on the scenario's own road: what the bus run must beat.

    The road is the same realisation as the bus run's: its phases come from the seed's
    "road" stream alone (:func:`netsusp_core.simulator.road_phases`), independent of the
    channels.  No network is in the path (m_sc = m_ca = 0, nothing lost), no fail-safe
    and no wire rounding: the open-loop reference of the paper's Figures 3-6 and of the
    tables' "open loop" row.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    BatchResult
        One seed (S = 1), ``scenario.n_ticks`` ticks; ``u_applied`` is zero.
    """
    free = replace(scenario.system(), m_sc=0, m_ca=0)
    spec = LoopSpec(free, ChannelModel(0), ChannelModel(0), scenario.n_ticks)
    return simulate(spec, design(free, "passive").law, [scenario.seed])
