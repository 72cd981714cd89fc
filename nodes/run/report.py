"""The report of a bus run: the nodes' own reports, set against the offline prediction.

The bus run's PDS is counted by the receiving nodes -- releases at which buffer 1
(controller) or buffer 2 (plant) found no fresh packet -- and the offline prediction's
by the simulator's buffers from the drawn fates: two independent counts that a lost,
misrouted or wrongly rejected frame would make differ.  A realtime run also gets its
timing histograms (``timing.json``, ``timing.png``) and a :class:`Verdict` against the
scenario's ``[realtime]`` limits.  Every run gets per-tick delivered/held/late flags per
channel in ``timeseries.csv`` (the replay of bus.log through the loop's stages:
:func:`~netsusp_nodes.watch.replay.replay_log`), ``run.png``
(the bus run, the offline prediction and the passive suspension, faults shaded) and
``report.html`` (:mod:`.report_html`), all from the run folder's files, so that
``netsusp report RUN_DIR`` makes them again.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from netsusp_core.errors import ParameterError
from netsusp_core.files import add_timeseries_columns, write_json
from netsusp_core.metrics import RunMetrics
from netsusp_core.plots import Shading, plot_histograms, plot_panels
from netsusp_core.prediction import offline_prediction, passive_prediction
from netsusp_core.scenario import FrameFormat, Mode, Scenario, load_scenario
from netsusp_core.simulator import BatchResult

from ..reports import ControllerReport, InjectorReport, NodeReport, PlantReport, SensorReport
from ..watch import buslog, replay
from . import report_html
from .result import SCHEMA_VERSION, SHADING, RunResult, comparison_lines, verdict

__all__ = ["collect", "write", "table", "SCENARIO_FILE", "save_scenario", "intervals",
           "REFERENCE_BITRATES", "regenerate"]

FIGURES = ("pds", "sma", "sd", "td", "u_rms", "j")
#: The scenario of the run, copied into its folder (``netsusp report`` reads it).
SCENARIO_FILE = "scenario.toml"
#: Bit rates [bit/s] for the bus-load figures when the run's bus has none of its own
#: (virtual, udp_multicast, vcan): docs/protocol.md's reference rates.
REFERENCE_BITRATES = {FrameFormat.CLASSIC: (500_000.0, None),
                      FrameFormat.FD: (500_000.0, 2_000_000.0)}


def save_scenario(run_dir: Path, source: Path) -> None:
    """Copy the run's scenario file into its folder (``SCENARIO_FILE``)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    text = source.read_text(encoding="utf-8")
    if (run_dir / SCENARIO_FILE).resolve() != source.resolve():
        (run_dir / SCENARIO_FILE).write_text(text, encoding="utf-8")


def _read(run_dir: Path, name: str, cls: Any, *, required: bool = True) -> Any:
    path = run_dir / f"{name}.json"
    if not required and not path.exists():
        return None  # a lost node: the run is reported without it
    return cls.from_json(json.loads(path.read_text(encoding="utf-8")))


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
    keys = launch.get("keys")  # a folder copied without its key file: E2E checks only
    codec = buslog.run_codec(scenario, keys if keys and Path(keys).exists() else None)
    replayed = replay.replay_log(frames, scenario, codec, done)  # flags, misses, latencies
    # the passive suspension over the ticks done only (its road depends on the seed alone)
    passive_run = passive_prediction(dataclasses.replace(
        scenario, duration_s=max(1, done) * scenario.sample_period_s))
    flags = replayed.flags
    channels = {}
    ca_fresh = _plant_column(run_dir, "ca_fresh", done)
    for key, f in flags.items():
        channels[key] = {"released": int(f.released.sum()), "delivered": int(f.delivered.sum()),
                         "held": int(f.held.sum()), "late": int(f.late.sum())}
    if ca_fresh is not None:  # the plant's own record of buffer 2, beside the bus's
        channels["controller_to_actuator"]["ticks_differing_from_plant_record"] = int(
            np.count_nonzero(ca_fresh != flags["controller_to_actuator"].delivered))
    bitrate, data_bitrate = launch.get("bitrate"), launch.get("data_bitrate")
    if bitrate is None:
        bitrate, data_bitrate = REFERENCE_BITRATES[scenario.frame_format]
    load = {bus: {"frames": b.frames, "span_s": b.span_s, "frames_per_tick": b.frames_per_tick,
                  "frames_per_s": b.frames_per_s, "bitrate": b.bitrate,
                  "data_bitrate": b.data_bitrate,
                  "percent_at_period": b.percent_at_period(scenario.sample_period_s),
                  "percent_as_run": b.percent_as_run,
                  "bitrate_is_reference": "bitrate" not in launch}
            for bus, b in buslog.bus_load(frames, done, bitrate, data_bitrate).items()}
    result = RunResult(
        scenario.name, scenario.mode, scenario.controller, scenario.road_information,
        scenario.seed, bus, offline, rel, plant, controller,
        _read(run_dir, "sensor", SensorReport, required=False),
        _read(run_dir, "injector", InjectorReport, required=False),
        buslog.frames_per_tick(frames, plant.ticks), replayed.message_latency_ms,
        verdict(scenario, plant, controller, rel["j"]) if realtime else None,
        interrupted, done, tuple(launch.get("restarts", ())),
        buslog.missing_frames(frames, codec),
        passive_run.metrics(scenario.weights)[0], channels, load,
        replayed.rejected_packet_ticks, flags=flags, passive_run=passive_run,
        deadline_missed=replayed.deadline_missed,
        recorder={"malformed": int(launch.get("recorder", {}).get("malformed", 0))})
    return result, prediction


def regenerate(run_dir: Path, scenario_path: Path | None = None) -> Path:
    """``netsusp report RUN_DIR``: collect and write again from the folder's files alone.

    The scenario is the copy the launcher left (:data:`SCENARIO_FILE`) unless given.
    Raises ParameterError (a NetsuspError and ValueError) naming what is missing.
    """
    path = scenario_path or run_dir / SCENARIO_FILE
    if not (run_dir / "plant.json").exists():
        raise ParameterError(f"run_dir {run_dir}: no plant.json (not a bus run's folder, or "
                             "the run failed before the plant reported)")
    if not path.exists():
        raise ParameterError(f"--scenario {path}: no such file (runs before report.html "
                             "existed have no scenario.toml: give the scenario file)")
    scenario = load_scenario(path)
    if scenario.vehicle is not None:  # the full car: its four corners' report
        from . import vehicle_report

        vehicle_report.write(run_dir, vehicle_report.collect(scenario, run_dir))
        return run_dir / "report.html"
    result, prediction = collect(scenario, run_dir)
    write(run_dir, result, prediction, scenario)
    return run_dir / "report.html"


def _plant_column(run_dir: Path, name: str, n: int) -> Any:
    """One column of the plant's timeseries.csv as bool (None if absent)."""
    try:
        data = np.atleast_1d(np.genfromtxt(run_dir / "timeseries.csv", delimiter=",",
                                           names=True))
    except (OSError, ValueError):
        return None
    if data.dtype.names is None or name not in data.dtype.names or len(data) < n:
        return None
    return data[name][:n] != 0


def _first_ticks(prediction: BatchResult, n: int) -> BatchResult:
    """The prediction over its first ``n`` ticks (a partial run's comparison)."""
    cut = {f.name: getattr(prediction, f.name)[:, :n]
           for f in dataclasses.fields(prediction)
           if f.name in ("x", "y", "u_command", "u_applied", "fresh_sc", "fresh_ca",
                         "command_valid", "actuator_mode")}
    return dataclasses.replace(prediction, **cut)


def _runs(mask: Any, period_s: float) -> list[tuple[float, float]]:
    """Maximal runs of True ticks as [k T, (j + 1) T) intervals [s]."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]])))
    return [(float(a * period_s), float(b * period_s)) for a, b in zip(edges[::2], edges[1::2],
                                                                      strict=True)]


def intervals(scenario: Scenario, result: RunResult, actuator_mode: Any
              ) -> dict[str, list[tuple[float, float]]]:
    """What run.png and report.html shade, per kind (keys of :data:`SHADING`) [s].

    ``outage``: the scenario's scheduled outages (packets sent inside are lost), cut to
    the ticks run; ``dropped``/``late`` per channel: ticks the bus shows buffer holds /
    late packets (:func:`~netsusp_nodes.watch.replay.replay_log`); ``fail-safe``/``recovering``: the
    plant's ``actuator_mode`` 1 / 2; ``corrupted frame rejected``: the ticks at which a
    forwarded frame failed the receiver's check; realtime only, ``deadline miss <node>``:
    the ticks whose gate the bus shows more than T/2 late
    (:func:`~netsusp_nodes.watch.replay.deadline_misses`).
    """
    T, end = scenario.sample_period_s, result.ticks_done * scenario.sample_period_s
    out: dict[str, list[tuple[float, float]]] = {k: [] for k in SHADING}
    for key in replay.CHANNELS:
        for o in getattr(scenario, key).model.outages:
            if o.start_s < end:
                out["outage"].append((o.start_s, min(o.end_s, end)))
        if key in result.flags:
            out[f"dropped {key}"] = _runs(result.flags[key].held, T)
            out[f"late {key}"] = _runs(result.flags[key].late, T)
    mode = np.asarray(actuator_mode)
    out["fail-safe"], out["recovering"] = _runs(mode == 1, T), _runs(mode == 2, T)
    ticks = sorted({k for v in result.rejected_packet_ticks.values() for k in v})
    out["corrupted frame rejected"] = [(k * T, (k + 1) * T) for k in ticks]
    out["outage"] = sorted(set(out["outage"]))
    for node in ("plant", "controller"):
        if result.mode is Mode.REALTIME:
            out[f"deadline miss {node}"] = _runs(result.deadline_missed.get(node, ()), T)
        else:  # lockstep has no deadlines
            del out[f"deadline miss {node}"]
    return out


def write(run_dir: Path, result: RunResult, prediction: BatchResult, scenario: Scenario) -> None:
    """metrics.json; the per-tick channel flags into timeseries.csv; run.png (the bus run,
    the offline prediction dashed over it, the passive suspension, the faults shaded, a
    residual panel); for a realtime run timing.json and timing.png (latency and lateness
    histograms); report.html with all of it."""
    write_json(run_dir / "metrics.json", result.to_json())
    ts = run_dir / "timeseries.csv"
    add_timeseries_columns(ts, {f"{key}_{what}": getattr(f, what)
                                for key, f in result.flags.items()
                                for what in ("delivered", "held", "late")})
    data = np.atleast_1d(np.genfromtxt(ts, delimiter=",", names=True))
    bus = {"sma": data["sma_m_s2"], "sd": data["sd_m"], "td": data["td_m"],
           "u": data["u_applied_n"]}
    y, n = prediction.y[0], len(data["t_s"])
    offline = {"sma": y[:n, 0], "sd": y[:n, 1], "td": y[:n, 2], "u": prediction.u_applied[0, :n]}
    passive_run = result.passive_run or passive_prediction(scenario)
    yp = passive_run.y[0]
    passive = {"sma": yp[:n, 0], "sd": yp[:n, 1], "td": yp[:n, 2], "u": np.zeros(n)}
    spans = intervals(scenario, result, data["actuator_mode"] if "actuator_mode" in (
        data.dtype.names or ()) else np.zeros(n))
    shading: list[Shading] = [(k, *SHADING[k][:1], v, SHADING[k][1]) for k, v in spans.items()
                              if v]
    residual = {f"{k.upper()}": (bus[k] - offline[k]) / max(float(np.abs(offline[k]).max()),
                                                           1e-300)
                for k in ("sma", "sd", "td", "u")}
    plot_panels(run_dir / "run.png", data["t_s"], [
        ("passive suspension", {"lw": 1.0, "color": "0.55"}, passive),
        ("bus run", {"lw": 1.8, "color": "C0"}, bus),
        ("offline prediction", {"lw": 0.9, "color": "C1", "ls": (0, (4, 3))}, offline),
    ], f"{result.scenario}: {result.mode}, controller {result.controller}"
       f"{' (PARTIAL RUN)' if result.interrupted else ''}", shading=shading,
        residual=("(bus - offline) / max|offline|", residual))
    if result.mode is Mode.REALTIME:
        _write_timing(run_dir, result)
    report_html.write_html(run_dir, scenario, result, spans)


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
    lines += comparison_lines(result.max_relative_difference, result.frames_per_tick)
    if result.bus_log_missing:
        lines.append(f"bus.log misses {sum(result.bus_log_missing.values())} frames that were on "
                     "the bus (the recorder fell behind): " + ", ".join(
                         f"{n} {c}" for n, c in result.bus_log_missing.items()))
    if (security := result.security)["events"]:
        lines.append(("SECURITY ALARM (" + ", ".join(security["raised_by"]) + "); "
                      if security["alarm"] else "no security alarm; ") + "refused: " + "; ".join(
            f"{reason} " + ", ".join(f"{n} {frame}" for frame, n in frames.items())
            for reason, frames in security["events"].items()))
    p = result.plant
    if p.failsafe_episodes or p.invalid_commands:
        lines.append(f"fail-safe: {p.failsafe_episodes} episode(s), {p.failsafe_ticks} ticks "
                     f"not NORMAL, {p.invalid_commands} commands marked not valid")
    for r in result.restarts:
        lines.append(f"restarted {r['node']} at plant tick {r['plant_tick']} ({r['why']}): "
                     "the offline prediction knows no restart")
    nodes: list[tuple[str, NodeReport | None]] = [
        ("plant", result.plant), ("sensor", result.sensor),
        ("controller", result.controller_node), ("injector", result.injector)]
    cpu = [(n, None if r is None else r.timing.cpu_per_tick_median_us) for n, r in nodes]
    sched = [(n, r.scheduling) for n, r in nodes if r is not None and r.scheduling]
    if sched:
        lines.append("scheduling: " + ", ".join(
            f"{n} {s['policy']}" + (f" {s['priority']}" if s.get("priority") else "")
            + (" mlockall" if s.get("mlockall") else "") + (
                f" (refused {'; '.join(s['refused'])})" if s.get("refused") else "")
            for n, s in sched))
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
