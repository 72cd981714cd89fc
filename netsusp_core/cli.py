"""``netsusp`` command line: tables, simulate, design.

This module and :mod:`netsusp_core.plots` are the I/O shell of netsusp_core: they
print, write files and show progress.  Everything they compute comes from the pure
modules.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from netsusp_core.channels import ChannelModel, check_delay_bound
from netsusp_core.design import DESIGNS, NetworkedSystem, RoadCoupling, design, paper_weights
from netsusp_core.errors import NetsuspError
from netsusp_core.experiments import PAPER_CONTROLLERS, paper_tables
from netsusp_core.metrics import summarise
from netsusp_core.plant import MassReading, QuarterCarParameters, discretise
from netsusp_core.road import ISO_8608_CLASSES, RoadParameters, exosystem
from netsusp_core.scenario import load_scenario
from netsusp_core.simulator import LoopSpec, draw_realisation, simulate
from netsusp_core.stability import stability_report

__all__ = ["main"]


class ProgressBar:
    """A one-line text progress bar on a stream (stderr); silent when not a TTY and CI."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self.t0 = time.monotonic()
        self.tty = stream.isatty()

    def __call__(self, done: int, total: int, label: str) -> None:
        frac = done / total if total else 1.0
        filled = int(round(self.width * frac))
        elapsed = time.monotonic() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        line = (
            f"[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}"
            f" {elapsed:5.1f}s eta {eta:5.1f}s  {label}"
        )
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
            if done == total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "unstable"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def _fmt_j(x: Any) -> str:
    if x is None:
        return "-"
    if not math.isfinite(float(x)):
        return "unstable"
    return f"{float(x):.4g}"


def tables_markdown(result: dict[str, Any]) -> str:
    """The tables in the paper's layout, ours beside the paper's."""
    lines = [
        "# Tables 2-4 recomputed",
        "",
        f"Seeds per scenario: {result['seeds']}; T = {result['sample_period_s']} s; "
        f"mass reading: {result['mass_reading']}; road coupling: {result['coupling']}. "
        "delta = probability a packet is delivered; PDS = packets lost, both channels. "
        "Each cell: ours (paper). rho = spectral radius, nominal / mean-square "
        "(second-moment operator).",
        "",
    ]
    for tab in result["tables"]:
        lines.append(f"## Table {tab['table']}: G_d(Omega_0) = {tab['gd0'] * 1e6:g}e-6 m^3")
        lines.append("")
        for ctrl in result["controllers"]:
            lines.append(f"### controller `{ctrl}`")
            lines.append("")
            lines.append(
                "| (m_sc, m_ca, d_sc, d_ca) | PDS | SMA [m/s^2] | SD [m] | TD [m] | u [N] | J | rho nom / ms |"
            )
            lines.append("|---|---|---|---|---|---|---|---|")
            ol, olp = tab["open_loop"]["ours"], tab["open_loop"]["paper"]
            lines.append(
                f"| open loop | - | {_fmt(ol['sma'])} ({olp['sma']}) | {_fmt(ol['sd'], 4)} ({olp['sd']})"
                f" | {_fmt(ol['td'], 4)} ({olp['td']}) | - | {_fmt_j(ol['j'])} ({_fmt_j(olp['j'])}) | - |"
            )
            for row in tab["rows"]:
                q, p = row["quadruple"], row["paper"]
                c = row["controllers"].get(ctrl, {})
                label = f"({q['m_sc_s']}s, {q['m_ca_s']}s, {q['delta_sc']}, {q['delta_ca']})"
                if "error" in c:
                    lines.append(f"| {label} | design failed: {c['error']} |||||||")
                    continue
                lines.append(
                    f"| {label} | {c['pds']:.1f} ({p['pds']}) | {_fmt(c['sma'])} ({p['sma']})"
                    f" | {_fmt(c['sd'], 4)} ({p['sd']}) | {_fmt(c['td'], 4)} ({p['td']})"
                    f" | {_fmt(c['u_rms'], 1)} ({p['u_rms']}) | {_fmt_j(c['j'])} ({_fmt_j(p['j'])})"
                    f" | {c['rho_nominal']:.4f} / {c['rho_ms']:.4f} |"
                )
            apr = tab["apr"]["ours"].get(ctrl)
            pa = tab["apr"]["paper"]
            if apr:
                lines.append(
                    f"| APR | - | {_fmt(apr['sma'], 1)}% ({pa['sma']}%) | {_fmt(apr['sd'], 1)}%"
                    f" ({pa['sd']}%) | {_fmt(apr['td'], 1)}% ({pa['td']}%) | - |"
                    f" {_fmt(apr['j'], 1)}% ({pa['j']}%) | - |"
                )
            lines.append("")
    return "\n".join(lines) + "\n"


def _cmd_tables(args: argparse.Namespace) -> int:
    controllers = args.controller or list(PAPER_CONTROLLERS)
    for c in controllers:
        if c not in DESIGNS:
            raise NetsuspError(f"--controller must be one of {', '.join(DESIGNS)}, got {c!r}")
    params = QuarterCarParameters(mass_reading=MassReading(args.mass_reading))
    bar = ProgressBar()
    t0 = time.monotonic()
    result = paper_tables(
        seeds=range(args.first_seed, args.first_seed + args.seeds),
        controllers=controllers,
        duration_s=args.duration,
        plant_parameters=params,
        coupling=RoadCoupling(args.coupling),
        tables=args.table or (2, 3, 4),
        progress=bar,
    )
    result["wall_time_s"] = time.monotonic() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = tables_markdown(result)
    (out / "tables.md").write_text(md, encoding="utf-8")
    (out / "tables.json").write_text(
        json.dumps(result, indent=1, allow_nan=False, default=_json_default), encoding="utf-8"
    )
    sys.stdout.write(md)
    sys.stdout.write(
        f"\nwrote {out / 'tables.md'} and {out / 'tables.json'} in {result['wall_time_s']:.1f} s\n"
    )
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _build_from_flags(
    args: argparse.Namespace,
) -> tuple[NetworkedSystem, ChannelModel, ChannelModel, int, str]:
    if args.scenario:
        sc = load_scenario(args.scenario)
        if args.controller:
            sc = sc.with_controller(args.controller)
        system = sc.system()
        return (
            system,
            sc.sensor_to_controller.model,
            sc.controller_to_actuator.model,
            sc.n_ticks,
            sc.controller,
        )
    T = args.T
    params = QuarterCarParameters(mass_reading=MassReading(args.mass_reading))
    road = (
        RoadParameters.for_class(args.road)
        if args.road.upper() in ISO_8608_CLASSES
        else RoadParameters(gd0=float(args.road))
    )
    road = RoadParameters(gd0=road.gd0, velocity=args.velocity)
    m_sc = check_delay_bound("--msc", args.msc, T)
    m_ca = check_delay_bound("--mca", args.mca, T)
    system = NetworkedSystem(
        discretise(T, params),
        exosystem(T, road, params),
        m_sc,
        m_ca,
        coupling=RoadCoupling(args.coupling),
    )
    n_ticks = max(1, round(args.duration / T))
    return (
        system,
        ChannelModel(m_sc, args.dsc),
        ChannelModel(m_ca, args.dca),
        n_ticks,
        args.controller or "paper",
    )


def _cmd_simulate(args: argparse.Namespace) -> int:
    system, sc, ca, n_ticks, controller = _build_from_flags(args)
    spec = LoopSpec(system, sc, ca, n_ticks)
    real = draw_realisation(spec, [args.seed])
    d = design(system, controller)
    res = simulate(spec, d.law, realisation=real)
    free = NetworkedSystem(system.plant, system.exo, 0, 0, system.weights, system.coupling)
    spec0 = LoopSpec(free, ChannelModel(0), ChannelModel(0), n_ticks)
    res0 = simulate(
        spec0, design(free, "passive").law, realisation=draw_realisation(spec0, [args.seed])
    )
    T = system.plant.T
    t = np.arange(n_ticks, dtype=np.float64) * T
    out = (
        Path(args.out)
        if args.out
        else Path("results")
        / (f"simulate-{controller}-msc{system.m_sc}-mca{system.m_ca}-seed{args.seed}")
    )
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "timeseries.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "t_s",
                "sma_m_s2",
                "sd_m",
                "td_m",
                "u_command_n",
                "u_applied_n",
                "sma_open_m_s2",
                "sd_open_m",
                "td_open_m",
                "sc_usable",
                "ca_usable",
            ]
        )
        for k in range(n_ticks):
            w.writerow(
                [
                    f"{t[k]:.6f}",
                    *(f"{v:.9g}" for v in res.y[0, k]),
                    f"{res.u_command[0, k]:.9g}",
                    f"{res.u_applied[0, k]:.9g}",
                    *(f"{v:.9g}" for v in res0.y[0, k]),
                    int(res.usable_sc[0, k]),
                    int(res.usable_ca[0, k]),
                ]
            )
    from netsusp_core.plots import plot_comparison

    closed = {
        "sma": res.y[0, :, 0],
        "sd": res.y[0, :, 1],
        "td": res.y[0, :, 2],
        "u": res.u_applied[0],
    }
    openl = {"sma": res0.y[0, :, 0], "sd": res0.y[0, :, 1], "td": res0.y[0, :, 2]}
    title = (
        f"{controller}: m_sc={system.m_sc * T:g}s m_ca={system.m_ca * T:g}s "
        f"d_sc={sc.delivery_probability:g} d_ca={ca.delivery_probability:g} "
        f"G_d={system.exo.road.gd0:g} seed={args.seed}"
    )
    pngs = plot_comparison(out, t, closed, openl, title)
    m, _ = summarise(res.metrics(system.weights))
    m0, _ = summarise(res0.metrics(system.weights))
    sys.stdout.write(f"{title}\n")
    sys.stdout.write(
        f"{'':12s} {'PDS':>6s} {'SMA':>9s} {'SD':>9s} {'TD':>9s} {'u':>9s} {'J':>11s}\n"
    )
    sys.stdout.write(
        f"{'open loop':12s} {'-':>6s} {m0.sma:9.4f} {m0.sd:9.5f} {m0.td:9.5f} {'-':>9s} {m0.j:11.4g}\n"
    )
    sys.stdout.write(
        f"{controller:12s} {m.pds:6.0f} {m.sma:9.4f} {m.sd:9.5f} {m.td:9.5f} {m.u_rms:9.2f} {m.j:11.4g}\n"
    )
    sys.stdout.write(f"wrote {csv_path} and {', '.join(p.name for p in pngs)} in {out}\n")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    system, sc, ca, _, controller = _build_from_flags(args)
    t0 = time.perf_counter()
    d = design(system, controller)
    dt = time.perf_counter() - t0
    law = d.law
    np.set_printoptions(precision=6, suppress=False, linewidth=110)
    w = sys.stdout.write
    w(
        f"controller {controller}  m_sc={system.m_sc} m_ca={system.m_ca} samples  T={system.plant.T} s"
        f"  p={system.exo.p} cosines  design time {dt * 1e3:.1f} ms\n"
    )
    w(f"Kx  [N per (m, m, m/s, m/s)] = {law.Kx}\n")
    w(f"Ku  (lags 1..{law.history_length}) = {law.Ku}\n")
    w(f"|Kw|_2 = {np.linalg.norm(law.Kw):.6g}  (exosystem feedforward, {law.Kw.size} entries)\n")
    if d.solution is not None:
        s = d.solution
        w(
            f"Riccati residual (rel) = {s.riccati_residual:.3e}   Stein residual (rel) = {s.stein_residual:.3e}\n"
        )
        w(f"R + B'PB = {s.effective_r:.6g}   rho(A - B K) = {s.closed_loop_radius:.6f}\n")
    if controller in ("paper", "paper_ts"):
        pw = paper_weights(system)
        w(
            f"R_tilde = R + R_tilde_1 = {pw.R_tilde[0, 0]:.6g}  (R_tilde_1 = {pw.R1[0, 0]:.6g}; "
            f"{'indefinite: allowed, R + B_bar P B_bar > 0 checked' if pw.R_tilde[0, 0] <= 0 else 'positive'})\n"
        )
    st = stability_report(system, law, sc.effective_delivery, ca.effective_delivery)
    w(
        f"rho nominal = {st.rho_nominal:.6f}   rho mean-square (d_sc'={st.usable_sc:g}, d_ca'={st.usable_ca:g})"
        f" = {st.rho_mean_square:.6f}   -> {'MS-stable' if st.mean_square_stable else 'NOT MS-stable'}\n"
    )
    return 0


def _add_system_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", help="a scenario TOML file (overrides the flags below)")
    p.add_argument(
        "--road", default="B", help="ISO 8608 class A..H or G_d(Omega_0) in m^3 (default B = 64e-6)"
    )
    p.add_argument("--velocity", type=float, default=20.0, help="vehicle speed v0 [m/s]")
    p.add_argument("--T", type=float, default=0.1, help="sample period [s]")
    p.add_argument("--msc", type=float, default=0.3, help="sensor-to-controller delay bound [s]")
    p.add_argument("--mca", type=float, default=0.6, help="controller-to-actuator delay bound [s]")
    p.add_argument(
        "--dsc", type=float, default=0.87, help="sensor-to-controller delivery probability"
    )
    p.add_argument(
        "--dca", type=float, default=0.90, help="controller-to-actuator delivery probability"
    )
    p.add_argument("--controller", choices=DESIGNS, default=None)
    p.add_argument("--duration", type=float, default=20.0, help="run length [s]")
    p.add_argument("--mass-reading", choices=[m.value for m in MassReading], default="weight")
    p.add_argument("--coupling", choices=[c.value for c in RoadCoupling], default="zoh")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="netsusp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("tables", help="recompute the paper's Tables 2-4 beside its numbers")
    t.add_argument("--seeds", type=int, default=100, help="Monte-Carlo seeds per scenario")
    t.add_argument("--first-seed", type=int, default=0)
    t.add_argument(
        "--controller",
        action="append",
        choices=DESIGNS,
        help=f"repeatable; default {' '.join(PAPER_CONTROLLERS)}",
    )
    t.add_argument("--table", action="append", type=int, choices=(2, 3, 4))
    t.add_argument(
        "--duration", type=float, default=None, help="run length [s] (default l/v0 = 20 s)"
    )
    t.add_argument("--mass-reading", choices=[m.value for m in MassReading], default="weight")
    t.add_argument("--coupling", choices=[c.value for c in RoadCoupling], default="zoh")
    t.add_argument("--out", default="results")
    t.set_defaults(func=_cmd_tables)
    s = sub.add_parser("simulate", help="one seed: time series CSV and plots (Figures 3-6)")
    _add_system_flags(s)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--out", default=None)
    s.set_defaults(func=_cmd_simulate)
    g = sub.add_parser("design", help="print gains, residuals, R_tilde and spectral radii")
    _add_system_flags(g)
    g.set_defaults(func=_cmd_design)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc: int = args.func(args)
        return rc
    except NetsuspError as exc:
        sys.stderr.write(f"netsusp: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("netsusp: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
