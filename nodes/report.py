"""The report of a bus run: the nodes' own reports, set against the offline prediction.

The bus run's PDS is counted by the receiving nodes -- releases at which buffer 1
(controller) or buffer 2 (plant) found no fresh packet -- and the offline prediction's
by the simulator's buffers from the drawn fates: two independent counts that a lost,
misrouted or wrongly rejected frame would make differ.  A realtime run also gets its
timing histograms (``timing.json``, ``timing.png``) and a :class:`Verdict` against the
scenario's ``[realtime]`` limits.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from netsusp_core.design import ControllerName
from netsusp_core.files import write_json
from netsusp_core.loop import RoadInformation
from netsusp_core.metrics import RunMetrics
from netsusp_core.plots import plot_histograms, plot_panels
from netsusp_core.prediction import offline_prediction
from netsusp_core.protocol import Codec, KeyRing, Security
from netsusp_core.protocol.secoc import read_key_file
from netsusp_core.scenario import Mode, Scenario
from netsusp_core.simulator import BatchResult

from . import buslog
from .base import NodeReport
from .controller import ControllerReport
from .injector import InjectorReport
from .plant import PlantReport
from .sensor import SensorReport

__all__ = ["SCHEMA_VERSION", "Check", "Verdict", "RunResult", "collect", "write", "table"]

#: Version of the ``metrics.json`` layout.
SCHEMA_VERSION = 2
FIGURES = ("pds", "sma", "sd", "td", "u_rms", "j")


@dataclass(frozen=True)
class Check:
    """One limit of the realtime verdict: the run's value against the scenario's."""

    name: str
    value: float
    limit: float
    unit: str

    @property
    def ok(self) -> bool:
        return bool(self.value <= self.limit)

    def text(self) -> str:
        return (f"{self.name} {self.value:.3g}{self.unit} "
                f"{'<=' if self.ok else '>'} {self.limit:.3g}{self.unit}")


@dataclass(frozen=True)
class Verdict:
    """Did a realtime run keep time (every :class:`Check` within its limit)?"""

    checks: list[Check]

    @property
    def kept_time(self) -> bool:
        return all(c.ok for c in self.checks)

    def line(self) -> str:
        """One line saying whether and why."""
        if self.kept_time:
            return "realtime verdict: kept time (" + "; ".join(c.text() for c in self.checks) + ")"
        return ("realtime verdict: did NOT keep time (exit 4): " + "; ".join(
            c.text() for c in self.checks if not c.ok) + " -- scenario [realtime] limits, "
            "docs/nodes.md")


@dataclass(frozen=True)
class RunResult:
    """One bus run: scenario, the bus figures, the offline prediction, the node reports."""

    scenario: str
    mode: Mode
    controller: ControllerName
    road_information: RoadInformation
    seed: int
    bus: RunMetrics
    offline: RunMetrics
    relative_difference: dict[str, float]
    plant: PlantReport
    #: None: the node was lost and wrote no report (the run is then partial).
    controller_node: ControllerReport | None
    sensor: SensorReport | None
    injector: InjectorReport | None
    #: Frames per tick on each bus, every frame counted (from bus.log).
    frames_per_tick: dict[str, float]
    #: Realtime: per message the time from its release to the bus [ms] (buslog).
    message_latency_ms: dict[str, dict[str, float]]
    verdict: Verdict | None
    #: The run ended early (a signal, a lost node): every figure covers ``ticks_done``.
    interrupted: bool = False
    ticks_done: int = 0
    #: Nodes the launcher restarted (realtime --restart): node, why, plant tick, epoch.
    restarts: tuple[dict[str, Any], ...] = ()
    #: Frames that were on the bus and are missing from bus.log (the recorder fell
    #: behind), per message (buslog.missing_frames); empty when the log is whole.
    bus_log_missing: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def max_relative_difference(self) -> float:
        finite = [v for v in self.relative_difference.values() if not math.isnan(v)]
        return max(finite, default=math.nan)  # a lost node: its figures are unknown

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for name in ("plant", "controller_node", "sensor", "injector"):
            node = getattr(self, name)
            out[name] = None if node is None else node.to_json()
        if self.verdict is not None:
            out["verdict"] = {"kept_time": self.verdict.kept_time,
                              "checks": [{**asdict(c), "ok": c.ok} for c in self.verdict.checks]}
        return {"schema": SCHEMA_VERSION, **out}


def _read(run_dir: Path, name: str, cls: Any, *, required: bool = True) -> Any:
    path = run_dir / f"{name}.json"
    if not required and not path.exists():
        return None  # a lost node: the run is reported without it
    return cls.from_json(json.loads(path.read_text(encoding="utf-8")))


def verdict(scenario: Scenario, plant: NodeReport, controller: NodeReport | None,
            deviation: float) -> Verdict:
    """The realtime verdict from the plant's and the controller's timing and J's deviation."""
    gates = [r.timing for r in (plant, controller) if r is not None]
    events = sum(t.events for t in gates)
    misses = sum(t.deadline_misses for t in gates)
    limits = scenario.realtime
    return Verdict([
        Check("deadline misses", misses / max(1, events), limits.deadline_miss_fraction, ""),
        Check("lateness p99", max(t.lateness_p99_ms for t in gates), scenario.lateness_limit_ms,
              " ms"),
        Check("J deviation from the offline prediction", deviation, limits.relative_deviation,
              ""),
    ])


def collect(scenario: Scenario, run_dir: Path) -> tuple[RunResult, BatchResult]:
    """Read the nodes' reports and bus.log from ``run_dir``; compute the offline prediction."""
    plant: PlantReport = _read(run_dir, "plant", PlantReport)
    controller: ControllerReport | None = _read(run_dir, "controller", ControllerReport,
                                                required=False)
    holds1 = math.nan if controller is None else controller.buffer1.holds
    bus = RunMetrics(**{**asdict(plant.metrics), "pds": float(holds1 + plant.buffer2.holds)})
    prediction = offline_prediction(scenario)
    done = plant.ticks
    interrupted = done < scenario.n_ticks or controller is None or any(
        r.interrupted for r in (plant, controller) if r is not None)
    if interrupted:  # compare over the ticks the plant did
        prediction = _first_ticks(prediction, done)
    offline = prediction.metrics(scenario.weights)[0]
    rel = {k: abs(getattr(bus, k) - getattr(offline, k)) / max(abs(getattr(offline, k)), 1e-300)
           for k in FIGURES}
    frames = buslog.read(run_dir / "bus.log")
    realtime = scenario.mode is Mode.REALTIME
    try:
        launch = json.loads((run_dir / "launch.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        launch = {}
    codec = _reader(scenario, launch.get("keys"))
    latency = (buslog.message_latencies(frames, codec, scenario.sample_period_s)
               if realtime else {})
    result = RunResult(
        scenario.name, scenario.mode, scenario.controller, scenario.road_information,
        scenario.seed, bus, offline, rel, plant, controller,
        _read(run_dir, "sensor", SensorReport, required=False),
        _read(run_dir, "injector", InjectorReport, required=False),
        buslog.frames_per_tick(frames, plant.ticks), latency,
        verdict(scenario, plant, controller, rel["j"]) if realtime else None,
        interrupted, done, tuple(launch.get("restarts", ())),
        buslog.missing_frames(frames, codec))
    return result, prediction


def _reader(scenario: Scenario, keys: str | None) -> Codec:
    """The codec that reads bus.log: with the run's keys it verifies every MAC, so that
    frames someone else sent (forged SYNCs ...) do not enter the figures."""
    if not keys or not Path(keys).exists():
        return Codec(scenario.dbc_path)
    trip, all_keys, _ = read_key_file(keys)
    return Codec(scenario.dbc_path, Security(KeyRing(trip, all_keys), "plant"))


def _first_ticks(prediction: BatchResult, n: int) -> BatchResult:
    """The prediction over its first ``n`` ticks (a partial run's comparison)."""
    cut = {f.name: getattr(prediction, f.name)[:, :n]
           for f in dataclasses.fields(prediction)
           if f.name in ("x", "y", "u_command", "u_applied", "fresh_sc", "fresh_ca",
                         "command_valid", "actuator_mode")}
    return dataclasses.replace(prediction, **cut)


def write(run_dir: Path, result: RunResult, prediction: BatchResult) -> None:
    """metrics.json and run.png (the bus run with the offline prediction drawn over it);
    for a realtime run timing.json and timing.png (latency and lateness histograms)."""
    write_json(run_dir / "metrics.json", result.to_json())
    data = np.atleast_1d(np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True))
    bus = {"sma": data["sma_m_s2"], "sd": data["sd_m"], "td": data["td_m"],
           "u": data["u_applied_n"]}
    y, n = prediction.y[0], len(data["t_s"])
    offline = {"sma": y[:n, 0], "sd": y[:n, 1], "td": y[:n, 2], "u": prediction.u_applied[0, :n]}
    plot_panels(run_dir / "run.png", data["t_s"], [
        ("bus run", {"lw": 1.6, "color": "C0"}, bus),
        ("offline prediction", {"lw": 0.8, "color": "C1", "ls": "--"}, offline),
    ], f"bus run {result.scenario}: {result.mode}, controller {result.controller}")
    if result.mode is Mode.REALTIME:
        _write_timing(run_dir, result)


def _write_timing(run_dir: Path, result: RunResult) -> None:
    hists = {"plant tick lateness (after t0 + kT)": result.plant.timing.lateness_histogram}
    if result.controller_node is not None:
        hists["controller lateness (after SYNC(k) + T/2)"] = (
            result.controller_node.timing.lateness_histogram)
    if result.injector is not None:
        hists["injector release lateness (after its scheduled hold)"] = (
            result.injector.timing.lateness_histogram)
    hists["sensor->actuator latency (PLANT_TRUTH(k) sent -> ACTUATOR_CMD_RX(k) in)"] = (
        result.plant.truth_to_command_histogram)
    deadline = result.verdict.checks[1].limit if result.verdict else None
    write_json(run_dir / "timing.json", {
        "schema": SCHEMA_VERSION, "unit": "ms",
        "histograms": {k: asdict(h) for k, h in hists.items()},
        "summaries": {n: asdict(r.timing) | {"lateness_histogram": None} for n, r in (
            ("plant", result.plant), ("controller", result.controller_node),
            ("injector", result.injector), ("sensor", result.sensor)) if r is not None},
        "truth_to_command_ms": result.plant.truth_to_command_ms,
        "message_latency_ms": result.message_latency_ms})
    plot_histograms(run_dir / "timing.png",
                    {k: (h.edges_ms, h.counts) for k, h in hists.items()},
                    f"realtime run {result.scenario}: timing",
                    {k: deadline for k in list(hists)[:2]} if deadline else None)


def table(result: RunResult) -> str:
    """The run's row beside the offline prediction, as the launcher prints it."""
    lines = [f"\n{'':16s} {'PDS':>6s} {'SMA':>10s} {'SD':>10s} {'TD':>10s} {'u':>9s} {'J':>12s}"]
    for label, m in (("bus run", result.bus), ("offline", result.offline)):
        lines.append(f"{label:16s} {m.pds:6.0f} {m.sma:10.5f} {m.sd:10.6f} {m.td:10.6f} "
                     f"{m.u_rms:9.3f} {m.j:12.6g}")
    lines.append(f"{'max rel. diff':16s} {result.max_relative_difference:.2e}   (PDS counted by"
                 " the receiving nodes' buffers)")
    lines.append("frames per tick: " + ", ".join(f"{ch} {n:.2f}" for ch, n in
                                                 result.frames_per_tick.items()))
    if result.bus_log_missing:
        lines.append(f"bus.log misses {sum(result.bus_log_missing.values())} frames that were on "
                     "the bus (the recorder fell behind): " + ", ".join(
                         f"{n} {c}" for n, c in result.bus_log_missing.items()))
    p = result.plant
    if p.failsafe_episodes or p.invalid_commands:
        lines.append(f"fail-safe: {p.failsafe_episodes} episode(s), {p.failsafe_ticks} ticks "
                     f"not NORMAL, {p.invalid_commands} commands marked not valid")
    for r in result.restarts:
        lines.append(f"restarted {r['node']} at plant tick {r['plant_tick']} ({r['why']}): "
                     "the offline prediction knows no restart")
    cpu = [(n, None if r is None else r.timing.cpu_per_tick_median_us) for n, r in (
        ("plant", result.plant), ("sensor", result.sensor),
        ("controller", result.controller_node), ("injector", result.injector))]
    lines.append("CPU per tick (median): " + ", ".join(
        f"{n} {v:.0f} us" if v is not None and np.isfinite(v) else f"{n} -" for n, v in cpu))
    if result.mode is Mode.REALTIME:
        t, lat = result.plant.timing, result.plant.truth_to_command_ms
        c = result.controller_node
        ctrl = "-" if c is None else f"{c.timing.deadline_misses}/{c.timing.events}"
        if lat.get("count"):
            latency = f"median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms"
        else:
            latency = "none arrived"
        lines.append(
            f"realtime: plant tick lateness median {t.lateness_median_ms:.2f} ms, p99 "
            f"{t.lateness_p99_ms:.2f} ms, max {t.lateness_max_ms:.1f} ms; deadline misses plant "
            f"{t.deadline_misses}/{t.events}, controller {ctrl}; truth->command latency "
            f"{latency}")
    return "\n".join(lines) + "\n"
