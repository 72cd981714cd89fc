"""The report of a full-car run (``[vehicle]``): the four corners beside the offline prediction.

The plant reports each corner's figures (eq. (8), the RMS values) from its own trace; the
host recomputes the run offline (:func:`netsusp_core.prediction.vehicle_prediction`: the
same bus fates, road and rounding) and sets them side by side, corner by corner.  PDS is
counted by the receiving nodes' buffers (the controller's four buffers 1, the plant's four
buffers 2) and by the offline engine from the fates: two independent counts.  Written:
``metrics.json``, ``report.html`` (a table per corner) and the text table the launcher
prints.  A realtime run gets the quarter car's verdict (:func:`.result.verdict`: the
plant's and the controller's deadline misses and lateness, and the car's total J against the
offline prediction's).  The quarter car's replay of bus.log and its plots are
:mod:`.report`'s and are not made for the full car (docs/vehicle.md s. 8).
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from netsusp_core.files import write_json
from netsusp_core.metrics import RunMetrics
from netsusp_core.prediction import vehicle_prediction
from netsusp_core.scenario import Mode, Scenario
from netsusp_core.vehicle import CORNERS
from netsusp_core.vehicle_stages import car_metrics

from ..reports import ControllerReport, InjectorReport, NodeReport, PlantReport, SensorReport
from ..watch import buslog
from .result import Verdict, comparison_lines, verdict

__all__ = ["VehicleResult", "collect", "write", "table"]

#: The figures compared per corner (PDS is the whole car's: the buffers' holds).
FIGURES = ("sma", "sd", "td", "u_rms", "j")


@dataclass
class VehicleResult:
    """A full-car run: per corner the bus run's and the offline figures, their relative
    differences, the car's PDS both ways, the nodes' reports."""

    scenario: str
    controller: str
    priority: str
    bus: dict[str, dict[str, float]]
    offline: dict[str, dict[str, float]]
    relative_difference: dict[str, float]
    pds: dict[str, float]
    ticks_done: int
    interrupted: bool
    frames_per_tick: dict[str, float]
    nodes: dict[str, NodeReport | None] = field(default_factory=dict)
    #: A realtime run's: did it keep time (None in lockstep).
    verdict: Verdict | None = None

    @property
    def car(self) -> dict[str, dict[str, float]]:
        """The whole car's figures, bus run and offline (:func:`~netsusp_core.vehicle_stages.
        car_metrics`: J the corners' sum, each RMS over the four), PDS both ways."""
        def whole(fig: dict[str, dict[str, float]], pds: float) -> dict[str, float]:
            corners = [RunMetrics(pds=0.0, **fig[c]) for c in CORNERS]
            return {**car_metrics(corners).as_dict(), "pds": pds}

        return {"bus": whole(self.bus, self.pds["bus"]),
                "offline": whole(self.offline, self.pds["offline"])}

    @property
    def max_relative_difference(self) -> float:
        finite = [v for v in self.relative_difference.values() if not math.isnan(v)]
        return max(finite, default=math.nan)

    def to_json(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "vehicle": {"controller": self.controller,
                                                       "priority": self.priority},
                "bus": self.bus, "offline": self.offline,
                "relative_difference": self.relative_difference, "pds": self.pds,
                "car": self.car,
                "ticks_done": self.ticks_done, "interrupted": self.interrupted,
                "frames_per_tick": self.frames_per_tick,
                **({} if self.verdict is None else {"verdict": self.verdict.to_json()}),
                **{n: None if r is None else r.to_json() for n, r in self.nodes.items()}}


def _read(run_dir: Path, name: str, cls: Any) -> Any:
    path = run_dir / f"{name}.json"
    return cls.from_json(json.loads(path.read_text(encoding="utf-8"))) if path.exists() else None


def _number(value: object) -> float:
    """A figure as JSON holds it (null: NaN, a run without ticks)."""
    return float(value) if isinstance(value, int | float) else math.nan


def collect(scenario: Scenario, run_dir: Path) -> VehicleResult:
    """Read the nodes' reports and bus.log from ``run_dir``; the offline prediction beside."""
    assert scenario.vehicle is not None
    plant: PlantReport = _read(run_dir, "plant", PlantReport)
    if plant is None:
        raise OSError(f"{run_dir / 'plant.json'}: missing (the plant wrote no report)")
    controller: ControllerReport | None = _read(run_dir, "controller", ControllerReport)
    done = plant.ticks
    interrupted = done < scenario.n_ticks or controller is None or plant.interrupted
    predicted = vehicle_prediction(scenario)
    offline = {c: {"sma": float(predicted.sma[0, i]), "sd": float(predicted.sd[0, i]),
                   "td": float(predicted.td[0, i]), "u_rms": float(predicted.u_rms[0, i]),
                   "j": float(predicted.j[0, i])} for i, c in enumerate(CORNERS)}
    bus = {c: {k: _number(plant.corners.get(c, {}).get(k)) for k in FIGURES} for c in CORNERS}
    rel = {f"{c}_{k}": abs(bus[c][k] - offline[c][k]) / max(abs(offline[c][k]), 1e-300)
           for c in CORNERS for k in FIGURES}
    holds1 = math.nan if controller is None else controller.buffer1.holds
    pds = {"bus": float(holds1 + plant.buffer2.holds), "offline": float(predicted.pds[0])}
    rel["pds"] = abs(pds["bus"] - pds["offline"]) / max(pds["offline"], 1.0)
    if interrupted:  # the prediction is of the whole run: no comparison
        rel = dict.fromkeys(rel, math.nan)
    judged = None
    if scenario.mode is Mode.REALTIME and not interrupted:  # J of the car: the corners' sum
        j_bus, j_off = (sum(f[c]["j"] for c in CORNERS) for f in (bus, offline))
        judged = verdict(scenario, plant, controller, abs(j_bus - j_off) / max(abs(j_off), 1e-300))
    frames = buslog.read(run_dir / "bus.log")
    return VehicleResult(
        scenario.name, scenario.vehicle.controller, scenario.vehicle.priority, bus, offline,
        rel, pds, done, interrupted, buslog.frames_per_tick(frames, done),
        {"plant": plant, "controller_node": controller,
         "sensor": _read(run_dir, "sensor", SensorReport),
         "injector": _read(run_dir, "injector", InjectorReport)}, judged)


def write(run_dir: Path, result: VehicleResult) -> None:
    """metrics.json and report.html (the per-corner table)."""
    write_json(run_dir / "metrics.json", result.to_json())
    rows = "".join(
        f"<tr><td>{c}</td><td>{label}</td>" + "".join(f"<td>{fig[c][k]:.6g}</td>"
                                                     for k in FIGURES) + "</tr>"
        for c in CORNERS for label, fig in (("bus run", result.bus),
                                            ("offline", result.offline)))
    head = "".join(f"<th>{k}</th>" for k in ("corner", "", *FIGURES))
    (run_dir / "report.html").write_text(
        f"<!doctype html><meta charset='utf-8'><title>{html.escape(result.scenario)}</title>"
        f"<h1>{html.escape(result.scenario)}: the full car, {result.controller} controller, "
        f"priority {html.escape(result.priority)}</h1><table border=1><tr>{head}</tr>{rows}"
        f"</table><p>PDS: bus run {result.pds['bus']:.0f}, offline "
        f"{result.pds['offline']:.0f}; max relative difference "
        f"{result.max_relative_difference:.3g}; {result.ticks_done} ticks"
        f"{' (PARTIAL RUN)' if result.interrupted else ''}.</p>", encoding="utf-8")


def table(result: VehicleResult) -> str:
    """The four corners' rows beside the offline prediction, as the launcher prints them."""
    lines = [f"\n{'':6s} {'':8s} {'SMA':>10s} {'SD':>10s} {'TD':>10s} {'u':>9s} {'J':>12s}"]
    for c in CORNERS:
        for label, fig in (("bus run", result.bus), ("offline", result.offline)):
            m = fig[c]
            lines.append(f"{c:6s} {label:8s} {m['sma']:10.5f} {m['sd']:10.6f} {m['td']:10.6f} "
                         f"{m['u_rms']:9.3f} {m['j']:12.6g}")
    total = {k: sum(f[c]["j"] for c in CORNERS) for k, f in (("bus", result.bus),
                                                            ("offline", result.offline))}
    lines.append(f"J total: bus run {total['bus']:.6g}, offline {total['offline']:.6g}; PDS: "
                 f"bus run {result.pds['bus']:.0f}, offline {result.pds['offline']:.0f}")
    lines += comparison_lines(result.max_relative_difference, result.frames_per_tick)
    return "\n".join(lines) + "\n"
