"""The full car of a scenario's ``[vehicle]`` table, and its stages as the nodes run them.

:func:`vehicle_model` builds, once per scenario, what every process of the run needs: the
7-DOF car (:func:`~netsusp_core.vehicle.full_car`), the corners' systems and designs or the
central law (:mod:`~netsusp_core.vehicle_design`), and the road's phases, drawn from the
seed's ``road`` stream (so the plant and the controller regenerate the same road).

A node runs one realisation (S = 1) and handles the four corners' packets one by one:
:class:`NodePlant` and :class:`NodeController` put the corners on the batch axis of the
arrays the quarter car's nodes already handle (:class:`~netsusp_core.loop.PlantStep`,
:class:`~netsusp_core.loop.ControllerStep`, ``(n, C)`` with C = 4 corners where the quarter
car has C = S = 1), around :class:`~netsusp_core.vehicle_loop.VehiclePlantStage` and the
controllers of :mod:`netsusp_core.vehicle_loop`: the same stages the offline engine composes
(:func:`~netsusp_core.vehicle_loop.simulate_vehicle`).  docs/vehicle.md s. 8; docs/nodes.md,
*The full car*.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import numpy as np

from netsusp_core.channels import stream_rng
from netsusp_core.design import Design
from netsusp_core.errors import ParameterError
from netsusp_core.failsafe import ActuatorMode
from netsusp_core.loop import (
    Actuation,
    BufferCounts,
    BufferedStage,
    ControllerStage,
    ControllerStep,
    LoopRoad,
    PlantStage,
    PlantStep,
)
from netsusp_core.metrics import RunMetrics, run_metrics
from netsusp_core.road import draw_phases
from netsusp_core.scenario import Scenario
from netsusp_core.simulator import road_phases
from netsusp_core.system import CostWeights, NetworkedSystem
from netsusp_core.types import FloatArray
from netsusp_core.vehicle import CORNERS, FullCar, full_car
from netsusp_core.vehicle_design import (
    CentralLaw,
    central_design,
    corner_designs,
    corner_systems,
)
from netsusp_core.vehicle_loop import VehiclePlantStage, vehicle_controller

__all__ = ["VehicleModel", "vehicle_model", "NodePlant", "NodeController", "sum_counts",
           "car_metrics", "node_plant", "node_controller", "corner_figures"]


@dataclass(frozen=True)
class VehicleModel:
    """The scenario's car: ``systems`` each corner's quarter car, ``designs`` their laws
    (controller "corner") or ``central`` the full-model law ("central"), ``phases``
    (1, 2p) the road's [rad]."""

    car: FullCar
    controller: Literal["corner", "central"]
    systems: list[NetworkedSystem]
    designs: list[Design] | None
    central: CentralLaw | None
    phases: FloatArray
    m_sc: int
    m_ca: int


def vehicle_model(sc: Scenario) -> VehicleModel:
    """The car of ``sc`` (built once per scenario object; ParameterError without a
    ``[vehicle]`` table).  The corner designs are the scenario's ``controller``."""
    if sc.vehicle is None:
        raise ParameterError(f"scenario {sc.name}: no [vehicle] table (a quarter car)")
    cached = sc._cache.get("vehicle")
    if cached is None:
        car = full_car(sc.sample_period_s, sc.road)
        systems = corner_systems(car, sc.m_sc, sc.m_ca, sc.weights)
        central = (central_design(car, sc.m_sc, sc.m_ca, sc.weights)
                   if sc.vehicle.controller == "central" else None)
        designs = corner_designs(systems, sc.controller) if central is None else None
        phases = draw_phases(stream_rng(sc.seed, "road"), 2 * car.road.track.p)[None]
        cached = sc._cache["vehicle"] = VehicleModel(
            car, sc.vehicle.controller, systems, designs, central, phases, sc.m_sc, sc.m_ca)
    return cast(VehicleModel, cached)


def sum_counts(counts: list[BufferCounts]) -> BufferCounts:
    """The four corners' buffer counts added (a node's report: the run's holds)."""
    return BufferCounts(*(int(sum(getattr(c, f) for c in counts))
                          for f in BufferCounts.__dataclass_fields__))


def car_metrics(corners: list[RunMetrics]) -> RunMetrics:
    """The whole car's figures from its corners': J the sum (eq. (8) per corner), each RMS
    over the four corners' signals (the root of the mean of their mean squares); pds the
    sum."""
    def over(name: str) -> float:
        return float(np.sqrt(np.mean([getattr(m, name) ** 2 for m in corners])))

    return RunMetrics(pds=float(sum(m.pds for m in corners)), sma=over("sma"), sd=over("sd"),
                      td=over("td"), u_rms=over("u_rms"), j=float(sum(m.j for m in corners)))


class NodePlant:
    """The plant node's stage for the full car: the coupled body behind four buffers 2.

    ``buffers[c]`` takes corner c's commands; :meth:`sample` gives the corners' packets
    (5, 4); :meth:`step` a :class:`~netsusp_core.loop.PlantStep` whose arrays are (4,) (y:
    (3, 4)).  No watchdog or rating (the scenario refuses them with ``[vehicle]``).
    """

    watchdog = None
    plausibility = None

    def __init__(self, model: VehicleModel, ticks: int, weights: CostWeights) -> None:
        self.model, self.ticks, self.weights = model, ticks, weights
        self.stage = VehiclePlantStage(model.car, model.m_ca, model.phases, ticks)
        self.buffers: list[BufferedStage] = self.stage.buffers
        self._normal = np.full(4, ActuatorMode.NORMAL, dtype=np.int64)

    @property
    def not_valid(self) -> int:
        return sum(b.not_valid for b in self.buffers)

    def sample(self, k: int) -> FloatArray:
        """The four corners' PLANT_TRUTH(k): (5, 4), ``[x1..x4, v]`` per corner."""
        out: FloatArray = self.stage.sample(k)[:, :, 0].T
        return out

    def step(self, k: int) -> PlantStep:
        """Release the buffers 2, output y_c(k), move to x(k+1)."""
        u = self.stage.step(k)[:, 0]
        fresh = self.stage.fresh[k][:, 0] if k < self.ticks else np.zeros(4, dtype=bool)
        y = self.stage.y[k][:, 0].reshape(4, 3).T if k < self.ticks else np.zeros((3, 4))
        return PlantStep(Actuation(u, np.ones(4), u, fresh, self.stage.stamps[:, 0],
                                   self._normal.copy(), np.zeros(4, dtype=bool)), y)

    def corner_metrics(self, ticks: int) -> list[RunMetrics]:
        """Eq. (8) and the RMS figures of each corner over the first ``ticks`` ticks (PDS
        is the receivers' count, left at 0)."""
        y = self.stage.y[:ticks, :, 0].reshape(ticks, 4, 3).transpose(1, 0, 2)  # (4, N, 3)
        u = self.stage.u[:ticks, :, 0].T  # (4, N) [N]
        return run_metrics(y, u, self.weights)

    def metrics(self, ticks: int) -> RunMetrics:
        """The whole car's figures (:func:`car_metrics`)."""
        return car_metrics(self.corner_metrics(ticks))

    def counts(self, ticks: int) -> BufferCounts:
        return sum_counts([b.counts(ticks) for b in self.buffers])

    def timeseries(self, ticks: int) -> dict[str, FloatArray]:
        """Per corner (``FL_sma_m_s2`` ..): y_c [m/s^2, m, m], the applied force [N] and
        buffer 2's freshness, the first ``ticks`` ticks."""
        out: dict[str, FloatArray] = {}
        for c, name in enumerate(CORNERS):
            for i, col in enumerate(("sma_m_s2", "sd_m", "td_m")):
                out[f"{name}_{col}"] = self.stage.y[:ticks, 3 * c + i, 0]
            out[f"{name}_u_applied_n"] = self.stage.u[:ticks, c, 0]
            out[f"{name}_ca_fresh"] = self.stage.fresh[:ticks, c, 0]
        return out


class NodeController:
    """The controller node's stage for the full car: four buffers 1 (``buffers[c]``) and the
    corner laws or the central one; :meth:`step` a ControllerStep of (4,) arrays (every
    command valid: no sensor-hold limit with ``[vehicle]``)."""

    def __init__(self, model: VehicleModel, ticks: int) -> None:
        self.ctrl = vehicle_controller(model.car, model.controller, systems=model.systems,
                                       designs=model.designs, central=model.central,
                                       phases=model.phases, ticks=ticks)
        self.buffers: list[BufferedStage] = self.ctrl.buffers
        self.law_name = ("central" if model.designs is None
                         else f"corner {model.designs[0].law.name}")
        self._valid = np.ones(4, dtype=bool)

    def step(self, k: int) -> ControllerStep:
        u, fresh = self.ctrl.step(k)
        return ControllerStep(u=u[:, 0], fresh=fresh[:, 0], valid=self._valid)

    def counts(self, ticks: int) -> BufferCounts:
        return sum_counts([b.counts(ticks) for b in self.buffers])


def node_plant(sc: Scenario) -> PlantStage | NodePlant:
    """The plant node's stage: the quarter car's (its watchdog, rating and trace) or, with
    ``[vehicle]``, the full car's; its road from the seed's ``road`` stream."""
    if sc.vehicle is not None:
        return NodePlant(vehicle_model(sc), sc.n_ticks, sc.weights)
    system = sc.system()
    road = LoopRoad(system, road_phases(system.exo, [sc.seed]), ticks=sc.n_ticks)
    return PlantStage(system, road, failsafe=sc.failsafe, ticks=sc.n_ticks, rating=sc.actuator)


def node_controller(sc: Scenario) -> ControllerStage | NodeController:
    """The controller node's stage: the quarter car's buffer 1 and law (16) (its road
    information, its sensor-hold limit) or, with ``[vehicle]``, the full car's."""
    if sc.vehicle is not None:
        return NodeController(vehicle_model(sc), sc.n_ticks)
    system = sc.system()
    law = sc.design(system).law
    road = LoopRoad(system, road_phases(system.exo, [sc.seed]), 1, law, sc.n_ticks)
    return ControllerStage(system, law, road, sc.road_information, sc.failsafe)


def corner_figures(stage: PlantStage | NodePlant, ticks: int) -> dict[str, dict[str, float]]:
    """Per corner (FL ..) its figures (:meth:`NodePlant.corner_metrics`); none for the
    quarter car (its one corner's are the run's)."""
    if not isinstance(stage, NodePlant):
        return {}
    return {c: m.as_dict() for c, m in zip(CORNERS, stage.corner_metrics(ticks), strict=True)}
