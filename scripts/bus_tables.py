"""Print the bus-load and response-time tables of docs/protocol.md (markdown).

    python scripts/bus_tables.py [--check]
    python scripts/bus_tables.py --measured results/<run> LABEL T_S classic|fd

(a) frames per tick on each bus and the load of each bus for tick periods 1..100 ms,
classic CAN at 125 k .. 1 Mbit/s and CAN FD at 500 k / 2 M and 1 M / 4 Mbit/s, one bus
or the injector as a gateway (netsusp_core.canbus.load); (b) the worst-case
response times (Davis et al. 2007, netsusp_core.canbus.timing) of the 1 kHz CAN FD
configurations (every FD frame with its 8-byte SecOC trailer) and of classic CAN at
T = 10 ms on 500 kbit/s.  The doc quotes these
tables verbatim; ``--check`` exits 1 if docs/protocol.md lacks one of them
(tests/test_protocol_busload.py runs it).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

import netsusp_dbc
from netsusp_core.canbus import ResponseTime, Topology, topology_load, topology_response_times

Format = Literal["classic", "fd"]

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "protocol.md"
DESIGN_LIMIT = 0.7
PERIODS_MS = (1, 2, 5, 10, 20, 50, 100)
TOPOLOGIES: tuple[Topology, ...] = ("single", "gateway")
#: (frame format, nominal bit/s, data bit/s or None, label)
BITRATES: tuple[tuple[Format, int, int | None, str], ...] = (
    ("classic", 125_000, None, "125 kbit/s"),
    ("classic", 250_000, None, "250 kbit/s"),
    ("classic", 500_000, None, "500 kbit/s"),
    ("classic", 1_000_000, None, "1 Mbit/s"),
    ("fd", 500_000, 2_000_000, "500 k / 2 Mbit/s"),
    ("fd", 1_000_000, 4_000_000, "1 M / 4 Mbit/s"),
)
BUS_LABELS = {("single", "CAN"): "single bus", ("gateway", "A"): "gateway: A",
              ("gateway", "B"): "gateway: B"}
#: (title, frame format, T [s], nominal bit/s, data bit/s, topology) of the RTA tables.
RTA_CASES: tuple[tuple[str, Format, float, int, int | None, Topology], ...] = (
    ("CAN FD, 500 kbit/s / 2 Mbit/s, T = 1 ms, injector as gateway", "fd", 1e-3, 500_000,
     2_000_000, "gateway"),
    ("CAN FD, 500 kbit/s / 2 Mbit/s, T = 1 ms, one bus", "fd", 1e-3, 500_000, 2_000_000,
     "single"),
    ("CAN FD, 1 Mbit/s / 4 Mbit/s, T = 1 ms, injector as gateway", "fd", 1e-3, 1_000_000,
     4_000_000, "gateway"),
    ("Classic CAN, 500 kbit/s, T = 10 ms, one bus", "classic", 1e-2, 500_000, None, "single"),
)


def percent(load: float) -> str:
    """A load as the doc writes it: 3 significant digits, whole percent from 100 %."""
    value = load * 100
    text = f"{value:,.0f}".replace(",", " ") if value >= 100 else f"{value:.3g}"
    mark = " ✗✗" if load > 1 else " ✗" if load > DESIGN_LIMIT else ""
    return f"{text} %{mark}"


def milliseconds(seconds: float) -> str:
    """A period in ms, 3 significant digits."""
    return f"{seconds * 1e3:.3g} ms"


def microseconds(seconds: float) -> str:
    """A time in µs, to 0.1 µs, trailing zeros dropped; inf as ∞."""
    if seconds == float("inf"):
        return "∞"
    return f"{seconds * 1e6:.1f}".rstrip("0").rstrip(".")


def frames_table() -> str:
    """Frames per tick and cyclic frames per second on each bus."""
    rows = ["| Frame format | Bus | Frames per tick | Cyclic frames/s | Per-tick messages |",
            "|---|---|---|---|---|"]
    formats: tuple[tuple[Format, int | None], ...] = (("classic", None), ("fd", 2_000_000))
    for fmt, data in formats:
        for topology in TOPOLOGIES:
            loads = topology_load(0.01, 500_000, data_bitrate=data, topology=topology,
                                  dbc_path=netsusp_dbc.path(fmt))
            for bus, load in loads.items():
                tick = [name for name in load.messages if not name.startswith(
                    ("NODE_STATUS", "FAULT_STATS"))]
                rows.append(f"| {'CAN FD' if fmt == 'fd' else 'classic'} | "
                            f"{BUS_LABELS[(topology, bus)]} | {load.frames_per_tick} | "
                            f"{load.cyclic_frames_per_s:g} | {', '.join(tick)} |")
    return "\n".join(rows)


def load_table() -> str:
    """Load of each bus per T and bit rate, and the smallest T at 100 % and 70 %."""
    head = " | ".join(f"T = {t} ms" for t in PERIODS_MS)
    rows = [f"| Bit rate | Bus | {head} | T min (100 %) | T min (70 %) |",
            "|---|---|" + "---|" * (len(PERIODS_MS) + 2)]
    for fmt, nominal, data, label in BITRATES:
        for topology in TOPOLOGIES:
            per_t = [topology_load(t / 1000, nominal, data_bitrate=data, topology=topology,
                                   design_limit=DESIGN_LIMIT, dbc_path=netsusp_dbc.path(fmt))
                     for t in PERIODS_MS]
            for bus in per_t[0]:
                first = per_t[0][bus]
                cells = " | ".join(percent(loads[bus].load) for loads in per_t)
                rows.append(f"| {'CAN FD ' if fmt == 'fd' else ''}{label} | "
                            f"{BUS_LABELS[(topology, bus)]} | {cells} | "
                            f"{milliseconds(first.min_period_s)} | "
                            f"{milliseconds(first.min_period_design_s)} |")
    return "\n".join(rows)


def _r_cell(r: ResponseTime) -> str:
    """R in µs, marked ✗ when above D (the reason when there is no bound)."""
    if r.schedulable:
        return microseconds(r.response_time_s)
    if r.reason == "deadline":
        return f"{microseconds(r.response_time_s)} ✗"
    return f"∞ ({r.reason})"


def rta_table(title: str, fmt: Format, period_s: float, nominal: int, data: int | None,
              topology: Topology) -> str:
    """The response times of one configuration, one table per bus, for both jitter models:
    the injector's frames only, and with the nodes' release events (chained)."""
    injector, chained = (
        topology_response_times(period_s, nominal, data_bitrate=data, topology=topology,
                                node_events=node_events, dbc_path=netsusp_dbc.path(fmt))
        for node_events in (False, True))
    out = []
    for bus, rows in injector.items():
        name = BUS_LABELS[(topology, bus)]
        lines = [f"**{title}** ({name})", "",
                 "| ID | Message | C [µs] | T [ms] | D [ms] | B [µs] | J injector [µs] | "
                 "R injector [µs] | J chained [µs] | R chained [µs] |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for r, c in zip(rows, chained[bus], strict=True):
            lines.append(
                f"| 0x{r.frame_id:03X} | {r.name} | {microseconds(r.transmission_time_s)} | "
                f"{r.period_s * 1e3:g} | {r.deadline_s * 1e3:g} | "
                f"{microseconds(r.blocking_s)} | {microseconds(r.jitter_s)} | {_r_cell(r)} | "
                f"{microseconds(c.jitter_s)} | {_r_cell(c)} |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def measured_rows(run_dir: Path, label: str, period_s: float, fmt: Format) -> str:
    """Rows for the doc's "Measured on the bus" table: a realtime run's per-message
    latencies, computed from its bus.log (netsusp_nodes.watch.replay, the same function that
    writes ``message_latency_ms`` into metrics.json), beside R of the same message set
    analysed for a real bus (one bus, 500 kbit/s, 2 Mbit/s data in CAN FD, the injector
    model)."""
    from netsusp_core.protocol import Codec
    from netsusp_nodes.clocks import Schedule
    from netsusp_nodes.watch import buslog, replay

    latency = replay.message_latencies(buslog.read(run_dir / "bus.log"),
                                       Codec(netsusp_dbc.path(fmt)), Schedule(period_s))
    rta = topology_response_times(period_s, 500_000, data_bitrate=2_000_000 if fmt == "fd"
                                  else None, topology="single", node_events=False,
                                  dbc_path=netsusp_dbc.path(fmt))["CAN"]
    r_of = {r.name: r for r in rta}
    rows = []
    for name, lat in latency.items():
        r = r_of.get(name)
        rows.append(f"| {label} | {name} | {_r_cell(r) if r else '-'} | "
                    f"{lat['median_ms']:.3f} | {lat['p99_ms']:.3f} | {lat['max_ms']:.2f} |")
    return "\n".join(rows)


def tables() -> list[str]:
    """Every table the doc quotes, in the doc's order."""
    return [frames_table(), load_table(), *(rta_table(*case) for case in RTA_CASES)]


def main(argv: list[str]) -> int:
    if argv[:1] == ["--measured"]:  # --measured RUN_DIR LABEL PERIOD_S classic|fd
        fmt: Format = "fd" if argv[4] == "fd" else "classic"
        print(measured_rows(Path(argv[1]), argv[2], float(argv[3]), fmt))
        return 0
    blocks = tables()
    if "--check" in argv:
        text = DOC.read_text(encoding="utf-8")
        missing = [b.splitlines()[0] for b in blocks if b not in text]
        for first_line in missing:
            print(f"docs/protocol.md lacks the table starting {first_line!r}: "
                  "run python scripts/bus_tables.py and paste its output", file=sys.stderr)
        return 1 if missing else 0
    print("\n\n".join(blocks))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
