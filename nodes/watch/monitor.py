"""``netsusp monitor``: a live terminal dashboard of a run, from its MQTT telemetry or its bus.

The telemetry node publishes a run on ``netsusp/<run>/...`` (docs/monitor.md lists the
topics and payloads); this view subscribes to them with aiomqtt and redraws about four
times a second with :class:`rich.live.Live`: tick and rate, the running RMS of SMA, SD,
TD and u beside the passive suspension's, losses per channel, node states, rejected
frames by reason, latency (realtime runs), the injector's and the telemetry's counters,
and at the end the run's summary, which stays on screen.  It fits 80x24, needs no mouse
and works over SSH; ``q`` or Ctrl-C quits.

:class:`Dashboard` is the pure part (payloads in, a rich renderable out, the clock
handed in), so it is tested without a terminal or a broker.  Without a broker the same
dashboard can be fed from the bus itself (``--follow bus.log`` or python-can's bus
options): the frames then go through the telemetry node's own aggregator in this
process (``netsusp_nodes.watch.telemetry.TelemetryState``).

Exit status: 0 (``q``, or the summary with ``--exit-on-summary``/``--once``), 1 nothing
could be shown (``--once`` without a broker; the direct mode without its modules),
2 bad input (one line), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import os
import re
import signal
import sys
import termios
import tty
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.cli
from rich.console import Console, Group, RenderableType
from rich.table import Table
from rich.text import Text

from netsusp_core import __version__
from netsusp_core.errors import BusError, NetsuspError

from ..cli import OneLineParser
from .mqtt import TOPIC_ROOT, parse_broker, parse_topic

__all__ = ["TOPIC_ROOT", "Dashboard", "parse_broker", "parse_topic", "monitor_mqtt", "main"]

log = logging.getLogger("netsusp.monitor")

NODES = ("plant", "sensor", "controller", "injector")
#: Channel key in the payloads -> its label on screen.
CHANNELS = {"sensor_to_controller": "sens->ctrl", "controller_to_actuator": "ctrl->act"}
#: (label, key in ``rms``, key in ``passive_rms``, format)
FIGURES = (("SMA m/s2", "sma_m_s2", ".4f"), ("SD m", "sd_m", ".5f"), ("TD m", "td_m", ".5f"),
           ("u N", "u_N", ".2f"))
STATE_STYLE = {"running": "green", "failsafe": "bold red", "silent": "bold yellow",
               "done": "cyan", "starting": "yellow", "degraded": "yellow"}
#: A run folder name ends in the launcher's time stamp: <scenario>-YYYYmmdd-HHMMSS.
_RUN_STAMP = re.compile(r"(\d{8}-\d{6})$")
REFRESH_S = 0.25
#: The direct mode: no frame for this long ends a finished run's reading [s].
QUIET_S = 1.0
#: A live run quiet this long gives way to another live run [s].
STALE_S = 5.0
BACKOFF_FIRST_S, BACKOFF_MAX_S = 0.5, 8.0


def _get(d: Any, *keys: str) -> Any:
    """``d[k1][k2]...``, or None where a level is missing or not a dict."""
    for k in keys:
        if not isinstance(d, Mapping):
            return None
        d = d.get(k)
    return d


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _num(v: Any, fmt: str = "g", unit: str = "") -> str:
    """A number as ``fmt`` (and its unit), "-" for anything that is not one."""
    return f"{v:{fmt}}{unit}" if _is_number(v) else "-"


def _change(active: Any, passive: Any) -> str:
    """The active RMS against the passive one: (active / passive - 1) in percent."""
    if not (_is_number(active) and _is_number(passive)) or passive == 0:
        return "-"
    return f"{(active / passive - 1) * 100:+.1f} %"


def _run_order(run: str) -> str:
    """Sort key: the launcher's time stamp in the name, else the name itself."""
    m = _RUN_STAMP.search(run)
    return m.group(1) if m else ""


@dataclass
class RunView:
    """What one run has told so far: the newest payload of each topic."""

    tick: dict[str, Any] | None = None
    ticks_received: int = 0
    metrics: dict[str, Any] | None = None
    status: dict[str, dict[str, Any]] = field(default_factory=dict)
    faults: dict[str, Any] | None = None
    telemetry: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    #: The full car: its ``corners`` payload (netsusp_nodes.watch.telemetry.CornerTelemetry).
    corners: dict[str, Any] | None = None
    #: Clock reading of the newest message (None: none yet).
    last_message: float | None = None


class Dashboard:
    """The monitor's state: payloads in (:meth:`apply`), a rich renderable out (:meth:`render`).

    Parameters
    ----------
    run : str, optional
        Show only this run; None: the newest run seen (a run that publishes live
        replaces an older one; retained summaries choose among finished runs by the time
        stamp in their names).
    source : str
        What feeds it, for the header (``mqtt 127.0.0.1:1883``, ``follow bus.log``).
    clock : callable, optional
        Monotonic seconds (the event loop's); None: message ages are not shown.
    """

    def __init__(self, run: str | None = None, *, source: str = "",
                 clock: Callable[[], float] | None = None) -> None:
        self.run, self.fixed_run = run, run is not None
        self.source, self.clock = source, clock
        self.view = RunView()
        self.connection, self.connected = "starting", False
        self.runs_seen: set[str] = set()
        self._live_run = False  # the shown run has published live (not only retained)

    # -- input -------------------------------------------------------------------------
    def set_connection(self, text: str, *, connected: bool) -> None:
        """The feed's state for the header (``connected``, ``broker unreachable (...)``)."""
        self.connection, self.connected = text, connected

    def apply_topic(self, topic: str, payload: Any, *, retained: bool = False) -> bool:
        """A message on a full topic: choose the run, then :meth:`apply`; False if ignored."""
        parsed = parse_topic(topic)
        if parsed is None:
            return False
        run, suffix = parsed
        self.runs_seen.add(run)
        if run != self.run:
            if not self._prefer(run, retained):
                return False
            self.run, self.view, self._live_run = run, RunView(), False
        self._live_run = self._live_run or not retained
        self.apply(suffix, payload)
        return True

    def _prefer(self, run: str, retained: bool) -> bool:
        """Should a message of ``run`` replace the shown run?  Live messages beat retained
        ones; a live run gives way to a newer live one (by the time stamp in the name), or
        to any live run once it has finished or been quiet for STALE_S."""
        if self.run is None:
            return True
        if self.fixed_run:
            return False
        newer = _run_order(run) > _run_order(self.run)
        if retained:
            return not self._live_run and newer
        if not self._live_run or newer or self.finished:
            return True
        last = self.view.last_message
        return self.clock is not None and last is not None and self.clock() - last > STALE_S

    def apply(self, topic_suffix: str, payload: Any) -> None:
        """One payload of the shown run, by topic suffix (``tick``, ``status/plant``, ...).
        Unknown topics and payloads that are not JSON objects are ignored."""
        if not isinstance(payload, dict):
            return
        v = self.view
        v.last_message = self.clock() if self.clock else None
        if topic_suffix == "tick":
            v.tick, v.ticks_received = payload, v.ticks_received + 1
        elif topic_suffix == "metrics":
            v.metrics = payload
        elif topic_suffix.startswith("status/"):
            name = topic_suffix.removeprefix("status/")
            v.status[str(payload.get("node") or name)] = payload
        elif topic_suffix == "faults":
            v.faults = payload
        elif topic_suffix == "corners":
            v.corners = payload
        elif topic_suffix == "telemetry":
            v.telemetry = payload
        elif topic_suffix == "summary":
            v.summary = payload
            if isinstance(payload.get("telemetry"), dict):
                v.telemetry = payload["telemetry"]

    @property
    def finished(self) -> bool:
        """The shown run's summary has arrived."""
        return self.view.summary is not None

    # -- output ------------------------------------------------------------------------
    def render(self) -> RenderableType:
        """The dashboard, at most 24 lines of at most 80 columns."""
        v = self.view
        if v.corners is not None:  # the full car: a row per corner instead of the ticks
            parts: list[RenderableType] = [self._header(), self._corner_table()]
        else:
            parts = [self._header(), self._tick_line(), Text("")]
            parts.append(_side_by_side(self._rms_table(), Group(
                self._loss_table(), Text(""), self._latency_line())))
        parts.append(Text(""))
        parts.append(_side_by_side(self._node_table(), self._rejected_table()))
        parts.append(self._faults())
        parts.append(self._final() if v.summary is not None else Text(
            "final result: - (waiting for the run's summary)", style="dim"))
        parts.append(self._footer())
        return Group(*parts)

    def _header(self) -> Text:
        t = Text("netsusp monitor", style="bold")
        t.append(f"  run {self.run or '- (waiting)'}", style="bold cyan")
        if len(self.runs_seen) > 1:
            t.append(f" ({len(self.runs_seen)} runs seen)")
        t.append(f"  {self.source} ")
        t.append(self.connection, style="green" if self.connected else "bold red")
        return t

    def _tick_line(self) -> Text:
        v, m, tick = self.view, self.view.metrics, self.view.tick
        k = _get(tick, "k") if tick is not None else _get(m, "k")
        t = Text(f"tick {_num(k, 'd')}  t {_num(_get(tick, 't_s'), '.2f', ' s')}  ")
        t.append(f"rate {_num(_get(m, 'rate_hz'), '.1f', ' Hz')}  ")
        total = _get(m, "n_ticks")
        t.append(f"ticks {_num(_get(m, 'ticks_total'), 'd')}"
                 + (f"/{total}  " if _is_number(total) else "  "))
        t.append(f"u {_num(_get(tick, 'force_N'), '.1f', ' N')}")
        delivered = _get(tick, "delivered")
        if isinstance(delivered, dict):  # this tick's packets: s>c ok, c>a lost
            for ch in CHANNELS:
                if ch in delivered:
                    ok = bool(delivered[ch])
                    t.append(f"  {_abbrev(ch)} ")
                    t.append("ok" if ok else "lost", style="green" if ok else "bold red")
        if v.ticks_received == 0 and m is None:
            t = Text("tick -  (no tick or metrics yet)", style="dim")
        return t

    def _corner_table(self) -> Table:
        """The full car: per corner its last tick, SD and TD (now, RMS so far), its samples
        and commands sent / delivered, the last force delivered."""
        c = self.view.corners or {}
        table = _table("corner", "tick", "SD m", "TD m", "RMS SD", "RMS TD", "smp s/d",
                       "cmd s/d", "u N")
        for name, k in (c.get("corners") or {}).items():
            table.add_row(str(name), _num(_get(k, "tick"), "d"), _num(_get(k, "sd_m"), ".5f"),
                          _num(_get(k, "td_m"), ".6f"), _num(_get(k, "rms", "sd_m"), ".5f"),
                          _num(_get(k, "rms", "td_m"), ".6f"),
                          f"{_num(_get(k, 'samples_sent'), 'd')}/"
                          f"{_num(_get(k, 'samples_delivered'), 'd')}",
                          f"{_num(_get(k, 'commands_sent'), 'd')}/"
                          f"{_num(_get(k, 'commands_delivered'), 'd')}",
                          _num(_get(k, "force_N"), ".1f"))
        return table

    def _rms_table(self) -> Table:
        m = self.view.metrics
        table = _table("RMS", "active", "passive", "vs pass.")
        for label, key, fmt in FIGURES:
            a, p = _get(m, "rms", key), _get(m, "passive_rms", key)
            change = _change(a, p)
            table.add_row(label, _num(a, fmt), _num(p, fmt),
                          Text(change, style="green" if change.startswith("-") and change != "-"
                               else ("red" if change.startswith("+") else "")))
        return table

    def _loss_table(self) -> Table:
        losses = _get(self.view.metrics, "losses")
        table = _table("channel", "sent", "dlvd", "lost", "loss")
        for ch, label in CHANNELS.items():
            c = _get(losses, ch)
            sent, lost = _get(c, "sent"), _get(c, "lost")
            share = _num(100 * lost / sent, ".1f", " %") if (
                _is_number(sent) and _is_number(lost) and sent > 0) else "-"
            table.add_row(label, _num(sent, "d"), _num(_get(c, "delivered"), "d"),
                          _num(lost, "d"), share)
        return table

    def _latency_line(self) -> Text:
        m = self.view.metrics
        lat = _get(m, "latency_ms")
        if isinstance(lat, dict):
            return Text("latency p50/p99/max " + "/".join(
                _num(lat.get(k), ".2f") for k in ("p50", "p99", "max")) + " ms")
        if m is not None and "latency_ms" in m and lat is None:
            return Text("latency - (not a realtime run)", style="dim")
        return Text("latency -", style="dim")

    def _node_table(self) -> Table:
        table = _table("node", "state", "reason", "tick", "bus err", "age s", "alarm")
        for node in [*NODES, *sorted(set(self.view.status) - set(NODES))]:
            s = self.view.status.get(node)
            state = _get(s, "state")
            state_text = str(state) if isinstance(state, str) else "-"
            reason = _get(s, "failsafe_reason")
            table.add_row(node, Text(state_text, style=STATE_STYLE.get(state_text, "")),
                          str(reason) if reason else "-", _num(_get(s, "tick"), "d"),
                          _num(_get(s, "bus_errors"), "d"), _num(_get(s, "last_seen_s"), ".1f"),
                          Text("ALARM", style="bold white on red") if _get(s, "alarm")
                          else Text("-", style="dim"))
        return table

    def _rejected_table(self) -> Table:
        rejected = _get(self.view.metrics, "rejected")
        table = _table("rejected", "frames")
        if not isinstance(rejected, dict):
            table.add_row("-", "-")
        elif not rejected:
            table.add_row("none", "0")
        else:
            rows = sorted(((str(k), c) for k, c in rejected.items()),
                          key=lambda kc: -kc[1] if _is_number(kc[1]) else 0)
            for reason, count in rows[:4]:
                table.add_row(reason, _num(count, "d"))
            if len(rows) > 4:
                rest = sum(c for _, c in rows[4:] if _is_number(c))
                table.add_row(f"{len(rows) - 4} more", _num(rest, "d"))
        return table

    def _faults(self) -> RenderableType:
        faults = self.view.faults
        if not faults:
            return Text("faults -" if faults is None else "faults none", style="dim")
        groups: dict[str, list[str]] = {}  # channel (s>c, c>a, "") -> "dropped:40", ...
        for key, count in _flatten(faults).items():
            if (_is_number(count) and count == 0) or key in ("k", "t_s"):
                continue  # what happened, not what could have; not when
            channel = next((ch for ch in CHANNELS if ch in key), "")
            name = key.replace(channel, "").replace("channels", "").strip("_") or "count"
            name = re.sub("__+", "_", name)
            value = _num(count, "d") if _is_number(count) else str(count)
            groups.setdefault(_abbrev(channel) if channel else "", []).append(f"{name}:{value}")
        t = Text("faults", style="bold")
        for label, items in groups.items():
            t.append(f"  {label} " if label else "  ", style="bold")
            t.append(" ".join(items))
        return t

    def _final(self) -> RenderableType:
        s = self.view.summary or {}
        m = self.view.metrics
        table = Table(box=None, padding=(0, 1), pad_edge=False, header_style="bold")
        for name in ("final result", "PDS", "SMA", "SD", "TD", "u", "J"):
            table.add_column(name, justify="left" if name == "final result" else "right")
        car = _get(s, "car")  # the full car: its whole-car figures (metrics.json "car")
        figures = car if isinstance(car, dict) else s
        rows: list[tuple[str, Any]] = [("bus run", _get(figures, "bus")),
                                       ("offline", _get(figures, "offline"))]
        if isinstance(_get(s, "passive"), dict):
            rows.append(("passive", s["passive"]))
        elif isinstance(_get(m, "passive_rms"), dict):  # the running figure at the end
            p = m["passive_rms"] if m else {}
            rows.append(("passive", {"sma": p.get("sma_m_s2"), "sd": p.get("sd_m"),
                                     "td": p.get("td_m")}))
        for label, fig in rows:
            table.add_row(label, _num(_get(fig, "pds"), ".0f"), _num(_get(fig, "sma"), ".4f"),
                          _num(_get(fig, "sd"), ".5f"), _num(_get(fig, "td"), ".5f"),
                          _num(_get(fig, "u_rms"), ".2f"), _num(_get(fig, "j"), ".4g"))
        verdict = _get(s, "verdict")
        kept = _get(verdict, "kept_time")
        line = Text(f"scenario {s.get('scenario', '-')}  ticks {_num(s.get('ticks_done'), 'd')}  ")
        interrupted = s.get("interrupted")
        line.append(f"interrupted {'yes' if interrupted else 'no' if interrupted is False else '-'}",
                    style="bold red" if interrupted else "")
        line.append("  realtime verdict: ")
        line.append("-" if not isinstance(kept, bool) else "kept time" if kept
                    else "did NOT keep time", style="" if kept is not False else "bold red")
        if s.get("error"):
            line.append(f"  ({s['error']})", style="red")
        return Group(table, line)

    def _footer(self) -> Text:
        tel = self.view.telemetry
        t = Text("telemetry " + "  ".join(f"{k} {_num(_get(tel, k), 'd')}"
                                          for k in ("published", "dropped", "reconnects")),
                 style="dim")
        last = self.view.last_message
        if self.clock is not None and last is not None:
            t.append(f"  last msg {self.clock() - last:.1f} s ago", style="dim")
        t.append("   q: quit", style="bold")
        return t


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested counters as one level: {"channels": {"a": {"x": 1}}} -> {"channels_a_x": 1}."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}_{k}" if prefix else str(k)
        out.update(_flatten(v, key) if isinstance(v, Mapping) else {key: v})
    return out


def _abbrev(channel: str) -> str:
    """sensor_to_controller -> s>c (initials of its two ends)."""
    a, _, b = channel.partition("_to_")
    return f"{a[:1]}>{b[:1]}" if b else channel




def _table(*columns: str) -> Table:
    table = Table(box=None, padding=(0, 1), pad_edge=False, header_style="bold")
    for i, name in enumerate(columns):
        table.add_column(name, justify="left" if i == 0 else "right", no_wrap=True)
    return table


def _side_by_side(left: RenderableType, right: RenderableType) -> Table:
    grid = Table.grid(padding=(0, 4))
    grid.add_column()
    grid.add_column()
    grid.add_row(left, right)
    return grid


def render_text(dash: Dashboard, width: int = 80) -> str:
    """The dashboard as plain text ``width`` columns wide (``--once``, the tests)."""
    console = Console(width=width, record=True, file=open(os.devnull, "w"),  # noqa: SIM115
                      color_system=None, legacy_windows=False)
    try:
        console.print(dash.render())
        return console.export_text()
    finally:
        console.file.close()


# -- feeds ------------------------------------------------------------------------------
def _decode(payload: bytes | bytearray | Any) -> Any:
    try:
        return json.loads(payload)
    except (TypeError, ValueError):
        return None  # not JSON: ignored by the dashboard


async def monitor_mqtt(dash: Dashboard, host: str, port: int, stop: asyncio.Event) -> None:
    """Subscribe to the telemetry and feed ``dash`` until ``stop``; a broker that is down
    or goes away is shown on screen and tried again with a doubling backoff (0.5 .. 8 s)."""
    import aiomqtt

    topic = f"{TOPIC_ROOT}/{dash.run}/#" if dash.fixed_run else f"{TOPIC_ROOT}/+/#"
    backoff, attempt = BACKOFF_FIRST_S, 0
    while not stop.is_set():
        attempt += 1
        try:
            async with aiomqtt.Client(host, port, timeout=5.0) as client:
                await client.subscribe(topic, qos=1)
                dash.set_connection("connected", connected=True)
                backoff, attempt = BACKOFF_FIRST_S, 0
                async for message in client.messages:
                    dash.apply_topic(str(message.topic), _decode(message.payload),
                                     retained=bool(message.retain))
        except aiomqtt.MqttError as exc:
            dash.set_connection(f"broker unreachable ({exc}); attempt {attempt}, next in "
                                f"{backoff:.1f} s", connected=False)
            log.debug("MQTT %s:%d: %s", host, port, exc)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), backoff)
        backoff = min(2 * backoff, BACKOFF_MAX_S)


async def monitor_bus(dash: Dashboard, bus: can.BusABC, make_state: Callable[[], Any],
                      stop: asyncio.Event, *, run_dir: Path | None = None,
                      until_quiet: bool = False) -> None:
    """Feed ``dash`` from frames: each goes through the telemetry node's aggregator
    (``make_state()``, a ``TelemetryState``: ``on_frame(msg)`` -> publications of
    (topic suffix, payload, qos, retain); ``finish()`` at the end), made when the first
    frame arrives.

    The end of a run is what the telemetry node takes it for: frames stop (QUIET_S) and
    the run folder ``run_dir`` has its metrics.json, which is then shown as the summary;
    ``until_quiet`` (``--once``): frames stop, whatever the folder holds, and this returns.
    """
    reader = can.AsyncBufferedReader()
    loop = asyncio.get_running_loop()
    notifier = can.Notifier(bus, [reader], timeout=0.1, loop=loop)
    state: Any = None
    quiet_s, finished = 0.0, False
    dash.set_connection("reading", connected=True)
    try:
        while not stop.is_set():
            try:
                msg = await asyncio.wait_for(reader.get_message(), 0.5)
            except TimeoutError:
                quiet_s += 0.5
                metrics = run_dir / "metrics.json" if run_dir is not None else None
                ended = until_quiet or (metrics is not None and metrics.exists())
                if state is not None and not finished and quiet_s >= QUIET_S and ended:
                    finished = True
                    _apply_all(dash, state.finish() if hasattr(state, "finish") else [])
                    if metrics is not None and metrics.exists():
                        dash.apply("summary", _decode(metrics.read_bytes()))
                    if until_quiet:
                        return
                continue
            quiet_s = 0.0
            if state is None:
                state = make_state()
            _apply_all(dash, state.on_frame(msg))
    finally:
        notifier.stop()


def _apply_all(dash: Dashboard, publications: Sequence[Sequence[Any]]) -> None:
    for pub in publications:  # (topic suffix, payload, qos, retain)
        dash.apply(pub[0], pub[1])


def _direct(args: argparse.Namespace) -> tuple[can.BusABC, Callable[[], Any], str]:
    """The bus (a followed bus.log or python-can's options) and the aggregator's factory."""
    from netsusp_core.scenario import FrameFormat, load_scenario

    from ..cli import open_bus
    from .follow import FollowLogBus
    from .telemetry import CornerTelemetry, TelemetryState

    if not args.scenario:
        raise NetsuspError("--follow and the bus options need --scenario (the run's scenario "
                           "TOML: the aggregator decodes with its DBC and replays its buffers)")
    scenario = load_scenario(args.scenario)
    keys = args.keys
    if args.follow:
        ended = Path(args.follow).parent / "launch.json"  # the launcher's last file
        bus: can.BusABC = FollowLogBus(args.follow, done=ended.exists)
        if keys is None and (Path(args.follow).parent / "run.keys.json").exists():
            keys = str(Path(args.follow).parent / "run.keys.json")
        name = Path(args.follow).resolve().parent.name
    else:
        bus = open_bus(args, fd=scenario.frame_format is FrameFormat.FD)
        name = f"{bus.channel_info}"

    def make_state() -> Any:
        if scenario.vehicle is not None:  # the full car: its four corners
            return CornerTelemetry(scenario, keys=keys)
        return TelemetryState(scenario, keys=keys)

    return bus, make_state, name


def _direct_mode(args: argparse.Namespace) -> bool:
    """No broker: --follow, or a bus named by python-can's options (they are absent from
    the namespace unless given)."""
    return bool(args.follow or getattr(args, "interface", None) or getattr(args, "channel", None))


class _Unavailable(RuntimeError):
    """A mode this installation lacks (exit 1)."""


# -- the terminal -----------------------------------------------------------------------
@contextlib.contextmanager
def _keys(loop: asyncio.AbstractEventLoop, on_quit: Callable[[], None]) -> Iterator[None]:
    """``q`` quits: stdin in cbreak mode (no echo, Ctrl-C still a signal) while running."""
    fd = sys.stdin.fileno() if sys.stdin is not None else -1
    if fd < 0 or not os.isatty(fd):
        yield
        return
    saved = termios.tcgetattr(fd)

    def on_key() -> None:
        try:
            data = os.read(fd, 64)
        except OSError:
            data = b""
        if not data or b"q" in data.lower():  # end of input too: nobody can press q then
            on_quit()

    try:
        tty.setcbreak(fd)
        loop.add_reader(fd, on_key)
        yield
    finally:
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


async def _run(args: argparse.Namespace) -> int:
    from rich.live import Live

    loop = asyncio.get_running_loop()
    stop, interrupted = asyncio.Event(), asyncio.Event()

    def on_signal() -> None:
        interrupted.set()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    direct = _direct_mode(args)
    bus: can.BusABC | None = None
    if direct:
        bus, make_state, name = _direct(args)
        dash = Dashboard(name, source=f"follow {Path(args.follow).name}" if args.follow
                         else "bus",
                         clock=loop.time)
        run_dir = Path(args.follow).parent if args.follow else None
        feed = asyncio.create_task(monitor_bus(dash, bus, make_state, stop, run_dir=run_dir,
                                               until_quiet=args.once))
    else:
        host, port = parse_broker(args.mqtt)
        dash = Dashboard(args.run, source=f"mqtt {host}:{port}", clock=loop.time)
        dash.set_connection("connecting", connected=False)
        feed = asyncio.create_task(monitor_mqtt(dash, host, port, stop))
    try:
        if args.once:
            until = asyncio.create_task(_until(lambda: dash.finished, stop))
            await asyncio.wait([feed, until], timeout=args.window,
                               return_when=asyncio.FIRST_COMPLETED)
            until.cancel()
            sys.stdout.write(render_text(dash, args.width or 80))
            if not (dash.connected or dash.view.last_message is not None):
                sys.stderr.write(f"netsusp monitor: nothing received: {dash.connection}\n")
                return 1
            return 0
        console = Console()
        if not console.is_terminal:  # a pipe or a file: no screen to redraw, one frame at the end
            await _until(lambda: args.exit_on_summary and dash.finished, stop)
            sys.stdout.write(render_text(dash, args.width or 80))
            return 130 if interrupted.is_set() else 0
        with _keys(loop, stop.set), Live(dash.render(), console=console, screen=True,
                                          auto_refresh=False, redirect_stdout=False,
                                          redirect_stderr=False) as live:
            while not stop.is_set():
                live.update(dash.render(), refresh=True)
                if args.exit_on_summary and dash.finished:
                    break
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), REFRESH_S)
        if dash.finished:  # the final result stays in the terminal after the screen closes
            console.print(dash.render())
        return 130 if interrupted.is_set() else 0
    finally:
        stop.set()
        feed.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await feed
        if bus is not None:
            bus.shutdown()


async def _until(condition: Callable[[], bool], stop: asyncio.Event) -> None:
    while not condition() and not stop.is_set():
        await asyncio.sleep(0.05)


def build_parser(prog: str = "netsusp-monitor") -> argparse.ArgumentParser:
    """The options of ``netsusp monitor`` / ``netsusp-monitor``."""
    ap = OneLineParser(prog=prog, description="A live terminal dashboard of a netsusp run, from its MQTT telemetry (or its "
                        "bus); q or Ctrl-C quits (docs/monitor.md).")
    ap.add_argument("--mqtt", metavar="HOST[:PORT]", default="localhost:1883",
                    help="the MQTT broker the telemetry node publishes to (default "
                    "localhost:1883)")
    ap.add_argument("--run", help="the run to show (the <run> of netsusp/<run>/...: the run "
                    "folder's name); default: the newest run seen")
    ap.add_argument("--once", action="store_true", help="no live screen: gather for --window "
                    "seconds (or until the summary), print one frame as text and exit")
    ap.add_argument("--window", type=float, default=3.0, help="--once: how long to gather [s] "
                    "(default 3)")
    ap.add_argument("--width", type=int, default=None, help="--once, or output that is not a "
                    "terminal: columns (default 80)")
    ap.add_argument("--exit-on-summary", action="store_true", help="quit when the run's "
                    "summary has arrived (scripts); it is printed as the screen closes")
    ap.add_argument("--follow", metavar="PATH", help="no broker: follow a growing candump -L "
                    "log (the run's bus.log) through the telemetry node's aggregator")
    ap.add_argument("--scenario", help="with --follow or a bus: the run's scenario TOML")
    ap.add_argument("--keys", metavar="FILE", help="with --follow or a bus: the run's SecOC key "
                    "file (default: run.keys.json beside the followed log)")
    ap.add_argument("--log-level", default="WARNING", type=str.upper,
                    choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    ap.add_argument("--version", action="version", version=f"netsusp {__version__}")
    can.cli.add_bus_arguments(ap)  # no broker: read this bus (with --scenario)
    return ap


def main(argv: Sequence[str] | None = None, prog: str = "netsusp-monitor") -> int:
    """Entry point of ``netsusp monitor`` and ``netsusp-monitor``."""
    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s monitor  %(levelname)s %(message)s")
    if args.window <= 0 or (args.width is not None and args.width < 40):
        sys.stderr.write(f"{prog}: error: --window must be > 0 s and --width >= 40, got "
                         f"{args.window} and {args.width}\n")
        return 2
    try:
        if not _direct_mode(args):
            parse_broker(args.mqtt)
        return asyncio.run(_run(args))
    except BusError as exc:  # before NetsuspError: the nodes' exit status for a bus
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return 3
    except NetsuspError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return 2
    except _Unavailable as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
