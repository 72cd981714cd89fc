"""``report.html``: one self-contained page per run (figures base64-embedded, inline CSS).

Made from the :class:`~netsusp_nodes.run.result.RunResult` that
:func:`netsusp_nodes.run.report.collect` read out of the run folder and the
figures :func:`netsusp_nodes.run.report.write` drew there (``run.png``, for realtime runs
``timing.png``), so the same folder gives the same page byte for byte.  Every number in a
table cell is also in its ``data-value`` attribute at full precision (``repr``), and the
shaded intervals are in a JSON block (``id="intervals"``), for tests and other tools.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.colors import to_hex

from netsusp_core.scenario import Mode, Scenario

from .result import SHADING, RunResult, reduction

__all__ = ["write_html", "METRIC_COLUMNS"]

#: (metrics.json key, heading, unit, format) of the metrics table.
METRIC_COLUMNS = (("pds", "PDS", "packets", "{:.0f}"), ("sma", "SMA", "m/s²", "{:.5g}"),
                  ("sd", "SD", "m", "{:.5g}"), ("td", "TD", "m", "{:.5g}"),
                  ("u_rms", "u", "N", "{:.5g}"), ("j", "J", "eq. (8)", "{:.6g}"))

CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.4em; margin-bottom: 0.2em; } h2 { font-size: 1.15em; margin-top: 1.6em;
border-bottom: 1px solid #ccc; } h3 { font-size: 0.95em; margin: 1em 0 0.2em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f0f0f0; }
.partial { background: #fdd; border: 2px solid #c00; padding: 0.6em; font-weight: bold; }
.meta { color: #555; font-size: 0.9em; }
.legend span { display: inline-block; width: 1.2em; height: 0.8em; margin: 0 0.3em 0 1em; }
img { max-width: 100%; border: 1px solid #ddd; }
.note { color: #555; font-size: 0.85em; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _cell(value: Any, fmt: str = "{:.6g}", key: str | None = None) -> str:
    """A number cell: formatted text, the full value in ``data-value``."""
    attrs = f' data-key="{_e(key)}"' if key else ""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f"<td{attrs} data-value=\"nan\">–</td>"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"<td{attrs}>{_e(value)}</td>"
    return f"<td{attrs} data-value=\"{value!r}\">{_e(fmt.format(value))}</td>"


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], table_id: str = "") -> str:
    """``rows`` are lists of ready ``<td>`` strings (first column text is escaped here)."""
    out = [f'<table{f" id={chr(34)}{table_id}{chr(34)}" if table_id else ""}><tr>'
           + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    out += ["<tr>" + "".join(r) + "</tr>" for r in rows]
    return "\n".join(out) + "</table>"


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{data}">'


def _metrics(result: RunResult) -> str:
    rows = []
    named = [("bus run", "bus", result.bus), ("offline prediction", "offline", result.offline)]
    if result.passive is not None:
        named.append(("passive suspension", "passive", result.passive))
    for label, key, m in named:
        rows.append([f"<td>{_e(label)}</td>", *(_cell(getattr(m, c), fmt, f"{key}.{c}")
                                                 for c, _, _, fmt in METRIC_COLUMNS)])
    if result.passive is not None:
        for label, key, m in named[:2]:
            rows.append([f"<td>{_e(label)}: reduction vs passive [%]</td>", *(
                "<td></td>" if c in ("pds", "u_rms")  # nothing to reduce: passive has none
                else _cell(reduction(getattr(m, c), getattr(result.passive, c)), "{:.1f}",
                           f"{key}.reduction.{c}") for c, _, _, _ in METRIC_COLUMNS)])
    rows.append(["<td>bus vs offline: relative difference</td>",
                 *(_cell(result.relative_difference.get(c), "{:.2e}", f"reldiff.{c}")
                   for c, _, _, _ in METRIC_COLUMNS)])
    head = ["", *(f"{h} [{u}]" for _, h, u, _ in METRIC_COLUMNS)]
    return _table(head, rows, "metrics")


def _counts(title: str, counts: Mapping[str, Any], key: str) -> str:
    if not counts:
        return ""
    head = ["", *counts[next(iter(counts))].keys()] if isinstance(
        next(iter(counts.values())), Mapping) else ["", "count"]
    rows = []
    for name, value in counts.items():
        if isinstance(value, Mapping):
            rows.append([f"<td>{_e(name)}</td>", *(_cell(value.get(h), "{:.0f}",
                                                         f"{key}.{name}.{h}") for h in head[1:])])
        else:
            rows.append([f"<td>{_e(name)}</td>", _cell(value, "{:.0f}", f"{key}.{name}")])
    return f"<h3>{_e(title)}</h3>" + _table(head, rows, key)


def _counters(result: RunResult) -> str:
    parts = []
    if result.injector is not None:
        parts.append(_counts("Fault injector (frames, per channel)", result.injector.channels,
                             "injector"))
    nodes = [("plant", result.plant), ("controller", result.controller_node),
             ("sensor", result.sensor), ("injector", result.injector)]
    rejected = {n: r.rejected for n, r in nodes if r is not None}
    reasons = sorted({k for v in rejected.values() for k in v})
    if reasons:
        parts.append(_counts("Frames rejected by the receivers (E2E, SecOC, ...)",
                             {n: {k: v.get(k, 0) for k in reasons} for n, v in rejected.items()},
                             "rejected"))
    else:
        parts.append("<h3>Frames rejected by the receivers</h3><p>none</p>")
    e2e: dict[str, dict[str, int]] = {}
    for n, r in nodes:
        if r is not None:
            for msg, counts in r.e2e.items():
                e2e[f"{n}: {msg}"] = counts
    parts.append(_counts("E2E counters per received message", e2e, "e2e"))
    buffers = {}
    if result.controller_node is not None:
        buffers["buffer 1 (controller, sensor_to_controller)"] = vars(
            result.controller_node.buffer1)
    buffers["buffer 2 (plant, controller_to_actuator)"] = vars(result.plant.buffer2)
    parts.append(_counts("Play-out buffers", buffers, "buffers"))
    parts.append(_counts("Per-tick flags from bus.log (timeseries.csv)", result.channels,
                         "channels"))
    p, c = result.plant, result.controller_node
    misc = {"fail-safe episodes": p.failsafe_episodes, "ticks not NORMAL": p.failsafe_ticks,
            "commands marked not valid (not used)": p.invalid_commands,
            "controller ticks with COMMAND_VALID 0": None if c is None else c.silent_ticks,
            "controller ticks skipped (no SYNC)": None if c is None else c.skipped_ticks,
            "node restarts": len(result.restarts),
            "frames missing from bus.log": sum(result.bus_log_missing.values()),
            "bus errors (all nodes)": sum(r.bus_errors for _, r in nodes if r is not None),
            **{f"corrupted frames rejected, {k}": len(v)
               for k, v in result.rejected_packet_ticks.items()}}
    parts.append(_counts("Fail-safe, restarts, recorder", misc, "misc"))
    for restart in result.restarts:
        parts.append(f"<p class=note>restarted {_e(restart.get('node'))} at plant tick "
                     f"{_e(restart.get('plant_tick'))}: {_e(restart.get('why'))}</p>")
    if result.bus_log_missing:
        parts.append(_counts("Frames missing from bus.log, per message", result.bus_log_missing,
                             "missing"))
    return "\n".join(parts)


def _bus_load(result: RunResult, scenario: Scenario) -> str:
    rows = []
    for bus, b in result.bus_load.items():
        rate = f"{(b['bitrate'] or 0) / 1e3:.0f} kbit/s" + (
            f" / {(b['data_bitrate'] or 0) / 1e6:.0f} Mbit/s" if b.get("data_bitrate") else "")
        rows.append([f"<td>{_e(bus)}</td>", _cell(b["frames"], "{:.0f}", f"load.{bus}.frames"),
                     _cell(b["frames_per_tick"], "{:.2f}", f"load.{bus}.frames_per_tick"),
                     _cell(b["frames_per_s"], "{:.0f}", f"load.{bus}.frames_per_s"),
                     f"<td>{_e(rate)}{' (reference)' if b.get('bitrate_is_reference') else ''}"
                     "</td>",
                     _cell(b["percent_as_run"], "{:.2f}", f"load.{bus}.percent_as_run"),
                     _cell(b["percent_at_period"], "{:.2f}", f"load.{bus}.percent_at_period")])
    T = scenario.sample_period_s
    return (_table(["bus", "frames", "frames/tick", "frames/s (as run)", "bit rate",
                    "bus time as run [%]", f"bus time at T = {T:g} s [%]"], rows, "busload")
            + "<p class=note>Worst-case frame times (stuffing included, each frame by its own "
            "length and CAN FD/BRS flags; docs/protocol.md, <i>Bus load</i>). A virtual, vcan or "
            "udp_multicast bus has no bit rate: the reference rates are assumed. Lockstep runs "
            "go as fast as they can, so the last column (one tick per T) is the load the same "
            "frames would put on the bus in real time.</p>")


def _timing(run_dir: Path, result: RunResult) -> str:
    if result.mode is not Mode.REALTIME:
        return ""
    parts = ["<h2>Timing (realtime)</h2>"]
    if result.verdict is not None:
        parts.append(f"<p><b>{_e(result.verdict.line())}</b></p>")
    if (run_dir / "timing.png").exists():
        parts.append(_image(run_dir / "timing.png", "latency and lateness histograms"))
    rows = [[f"<td>{_e(m)}</td>", *(_cell(s.get(k), "{:.3f}", f"latency.{m}.{k}")
                                    for k in ("median_ms", "p99_ms", "max_ms")),
             _cell(s.get("count"), "{:.0f}")] for m, s in result.message_latency_ms.items()]
    if rows:
        parts.append("<h3>Per message: release to bus [ms] (bus.log)</h3>" + _table(
            ["message", "median", "p99", "max", "frames"], rows, "latency"))
    return "\n".join(parts)


def _scheduling(result: RunResult) -> str:
    """Per node the scheduling it ran under, as its kernel said at the end (``--rt``)."""
    nodes = [r for r in (result.plant, result.sensor, result.controller_node, result.injector)
             if r is not None and r.scheduling]
    if not nodes:
        return ""
    rows = [[f"<td>{_e(r.node)}</td>", *(f"<td>{_e(r.scheduling.get(k))}</td>" for k in (
        "policy", "priority", "nice", "mlockall")),
        _cell(r.scheduling.get("locked_kib"), "{:.0f}", f"scheduling.{r.node}.locked_kib"),
        f"<td>{_e(','.join(map(str, r.scheduling.get('cpus', []))))}</td>",
        f"<td>{_e('; '.join(r.scheduling.get('refused', [])) or '–')}</td>"] for r in nodes]
    return ("<h2>Scheduling</h2><p class=note>What each node ran under, read from its kernel "
            "at the end of the run (<code>--rt</code>: SCHED_FIFO, mlockall, a CPU; "
            "docs/nodes.md, <i>Realtime scheduling</i>); refused: what --rt asked for and the "
            "kernel did not grant.</p>"
            + _table(["node", "policy", "priority", "nice", "mlockall", "locked [KiB]", "CPUs",
                      "refused"], rows, "scheduling"))


def _security(result: RunResult, scenario: Scenario) -> str:
    """The security section: the alarm per node, refused frames by reason and frame."""
    sec = result.security
    if sec["alarm"]:
        head = ("<p class=partial id=alarm>SECURITY ALARM raised by "
                + ", ".join(f"{_e(n)} at tick {k}" for n, k in sec["raised_by"].items())
                + ": the run saw an attack (exit 7).</p>")
    else:
        head = "<p id=alarm>No security alarm.</p>"
    auth = ("authenticated (SecOC, CAN FD)" if scenario.frame_format == "fd"
            else "E2E only, not authenticated (classic frames, --insecure)")
    rows = [[f"<td>{_e(reason)}</td>", f"<td>{_e(frame)}</td>",
             _cell(n, "{:.0f}", f"security.{reason}.{frame}")]
            for reason, frames in sec["events"].items() for frame, n in frames.items()]
    nodes = [[f"<td>{_e(r.node)}</td>", _cell(r.security.get("events"), "{:.0f}"),
              _cell(r.security.get("threshold"), "{:.0f}"),
              _cell(r.security.get("window_ticks"), "{:.0f}"),
              f"<td>{_e(r.security.get('raised_at_tick', '–'))}</td>"]
             for r in (result.plant, result.sensor, result.controller_node, result.injector)
             if r is not None and r.security]
    return (head + f"<p class=note>Frames: {_e(auth)}. A node raises its alarm when more "
            "frames than the threshold are refused as forged (BAD_MAC), replayed (REPLAYED, "
            "STALE) or beyond the actuator's rating (IMPLAUSIBLE) within the window: more than "
            "the network's own corrupted and duplicated frames explain (docs/security.md, "
            "<i>The alarm</i>). The frame is the one the ID claims: its DBC sender.</p>"
            + _table(["node", "events", "threshold", "window [ticks]", "raised at tick"],
                     nodes, "alarm")
            + (_table(["reason", "frame (ID, message)", "refused"], rows, "security")
               if rows else "<p>No frame refused as forged, replayed or implausible.</p>"))


def _intervals(spans: Mapping[str, list[tuple[float, float]]]) -> str:
    rows = []
    for kind, v in spans.items():
        shown = ", ".join(f"[{a:g}, {b:g})" for a, b in v[:12]) + (" …" if len(v) > 12 else "")
        colour = to_hex(SHADING.get(kind, ("white",))[0])  # matplotlib's names -> CSS
        rows.append([f'<td><span style="background:{colour};opacity:0.5">&nbsp;&nbsp;&nbsp;'
                     f"</span> {_e(kind)}</td>",
                     _cell(len(v), "{:.0f}"), _cell(sum(b - a for a, b in v), "{:.3g}"),
                     f"<td style='text-align:left'>{_e(shown or '–')}</td>"])
    data = json.dumps({k: [[a, b] for a, b in v] for k, v in spans.items()}, sort_keys=True)
    return (_table(["shaded in run.png", "intervals", "total [s]", "intervals [s]"], rows,
                   "shading")
            + f'<script type="application/json" id="intervals">{data}</script>')


def page(run_dir: Path, scenario: Scenario, result: RunResult,
         spans: Mapping[str, list[tuple[float, float]]]) -> str:
    """The report's HTML text."""
    partial = ""
    if result.interrupted:
        partial = (f'<p class="partial" id="partial">PARTIAL RUN: interrupted after '
                   f"{result.ticks_done} of {scenario.n_ticks} ticks. Every figure covers "
                   "those ticks only (metrics.json says \"interrupted\": true).</p>")
    meta = (f"{_e(scenario.description)}<br>mode {_e(result.mode)}, controller "
            f"{_e(result.controller)}, road information {_e(result.road_information)}, seed "
            f"{result.seed}, {result.ticks_done} ticks of {scenario.sample_period_s:g} s, "
            f"{_e(scenario.frame_format)} frames, m_sc = {scenario.m_sc}, m_ca = "
            f"{scenario.m_ca}")
    body = [
        f"<h1>netsusp run: {_e(result.scenario)}</h1>", partial,
        f'<p class="meta">{meta}</p>',
        "<h2>The run against the offline prediction and the passive suspension</h2>",
        "<p class=note>As the paper's Figures 3–6: sprung-mass acceleration, suspension and "
        "tyre deflection, actuator force over time. The bus run (solid blue), the offline "
        "prediction of the same scenario and seed (dashed orange: where the two are equal "
        "the dashes lie on the line) and the passive suspension (u = 0, grey) on the same "
        "road; the last panel is the bus run's difference from the prediction, relative to the "
        "signal's largest value (a lockstep run: the 9 digits of timeseries.csv). Shaded: "
        "scheduled outages (red), actuator fail-safe (purple) and recovery (light purple); "
        "bands at the top: ticks the sensor→controller (orange) and controller→actuator "
        "(green) buffers held, darker where the packet came late; at the bottom: ticks "
        "at which a corrupted frame was rejected and, in realtime runs, ticks whose plant "
        "(red) or controller (blue) gate the bus shows more than T/2 late.</p>",
        _image(run_dir / "run.png", "bus run, offline prediction, passive suspension"),
        _intervals(spans),
        "<h2>Metrics</h2>",
        "<p class=note>RMS values over the run; J of eq. (8); PDS: releases without a fresh "
        "packet, counted by the receiving nodes' buffers (bus run) and by the offline "
        "engine's buffers (prediction). Reduction: 100 (passive − x) / passive.</p>",
        _metrics(result),
        "<h2>Security</h2>", _security(result, scenario),
        "<h2>Counters</h2>", _counters(result),
        "<h2>Bus load</h2>", _bus_load(result, scenario),
        _timing(run_dir, result), _scheduling(result),
        "<p class=note>Made by <code>netsusp report</code> from the files of this run folder."
        "</p>",
    ]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>netsusp {_e(result.scenario)}</title><style>{CSS}</style></head><body>\n"
            + "\n".join(b for b in body if b) + "\n</body></html>\n")


def write_html(run_dir: Path, scenario: Scenario, result: RunResult,
               spans: Mapping[str, list[tuple[float, float]]]) -> Path:
    """Write ``run_dir / "report.html"`` (see :func:`page`)."""
    path = run_dir / "report.html"
    path.write_text(page(run_dir, scenario, result, spans), encoding="utf-8")
    return path
