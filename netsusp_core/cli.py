"""``netsusp`` command line: tables, simulate, design, keygen, sweep.

With :mod:`netsusp_core.plots` and :mod:`netsusp_core.files` this is the I/O shell of
netsusp_core: it prints, writes files and shows progress; everything it computes
comes from the pure modules.  Bad input is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import math
import secrets
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn, TextIO

import numpy as np

from netsusp_core import __version__
from netsusp_core.channels import ChannelModel, check_delay_bound
from netsusp_core.design import (
    DESIGNS,
    ControlLaw,
    NetworkedSystem,
    RoadCoupling,
    design,
    paper_weights,
)
from netsusp_core.errors import NetsuspError
from netsusp_core.experiments import PAPER_CONTROLLERS, ControllerRow, TablesResult, paper_tables
from netsusp_core.files import write_json, write_timeseries
from netsusp_core.loop import RoadInformation
from netsusp_core.metrics import RunMetrics, summarise
from netsusp_core.plant import MassReading, QuarterCarParameters, discretise
from netsusp_core.road import ISO_8608_CLASSES, RoadParameters, exosystem
from netsusp_core.scenario import load_scenario
from netsusp_core.simulator import LoopSpec, simulate
from netsusp_core.stability import stability_report

__all__ = ["main", "OneLineParser", "ProgressBar", "tables_markdown", "analytic_markdown"]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class ProgressBar:
    """A one-line progress bar with ETA on stderr (a line per update when not a TTY)."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream, self.width = stream, width
        self.t0 = time.monotonic()
        self.tty = stream.isatty()

    def __call__(self, done: int, total: int, label: str) -> None:
        frac = done / total if total else 1.0
        elapsed = time.monotonic() - self.t0
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        filled = round(self.width * frac)
        line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}"
                f" {elapsed:5.1f}s eta {eta:5.1f}s  {label}")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120) + ("\n" if done == total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "diverged"


def _fmt_j(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else "diverged"


def _cells(m: RunMetrics, p: RunMetrics) -> str:
    return (f"{_fmt(m.sma)} ({p.sma}) | {_fmt(m.sd, 4)} ({p.sd}) | {_fmt(m.td, 4)} ({p.td})")


def _row(label: str, c: ControllerRow, p: RunMetrics, seeds: int) -> str:
    if c.error:
        return f"| {label} | design failed: {c.error} |||||||"
    mark = f" **{c.diverged_seeds}/{seeds} seeds diverged**" if c.diverged else ""
    m = c.mean
    return (f"| {label} | {_fmt(m.pds, 1)} ({p.pds:g}) | {_cells(m, p)} | {_fmt(m.u_rms, 1)}"
            f" ({p.u_rms:g}) | {_fmt_j(m.j)} ({_fmt_j(p.j)}){mark} | {c.rho_nominal:.4f} /"
            f" {c.rho_ms:.4f} |")


def tables_markdown(result: TablesResult) -> str:
    """The tables in the paper's layout, each cell "ours (paper)"."""
    lines = [
        "# Tables 2-4 recomputed", "",
        f"Seeds per scenario: {result.seeds}; T = {result.sample_period_s} s; mass reading: "
        f"{result.mass_reading}; road coupling: {result.coupling}. delta = probability a "
        "packet is delivered; PDS = dropouts the buffers saw, both channels. Each cell: ours "
        "(paper). rho = spectral radius, nominal / mean-square (second-moment operator). "
        "'diverged' = the state left 1e6 in some seed (counted beside J).", "",
    ]
    for tab in result.tables:
        lines += [f"## Table {tab.table}: G_d(Omega_0) = {tab.gd0 * 1e6:g}e-6 m^3", ""]
        for ctrl in result.controllers:
            lines += [f"### controller `{ctrl}`", "",
                      "| (m_sc, m_ca, d_sc, d_ca) | PDS | SMA [m/s^2] | SD [m] | TD [m] | u [N]"
                      " | J | rho nom / ms |", "|---|---|---|---|---|---|---|---|",
                      f"| open loop | - | {_cells(tab.open_loop, tab.open_loop_paper)} | - | "
                      f"{_fmt_j(tab.open_loop.j)} ({_fmt_j(tab.open_loop_paper.j)}) | - |"]
            for row in tab.rows:
                q = row.quadruple
                label = f"({q.m_sc_s}s, {q.m_ca_s}s, {q.delta_sc}, {q.delta_ca})"
                lines.append(_row(label, row.controllers[ctrl], row.paper, result.seeds))
            apr, pa = tab.apr.get(ctrl), tab.apr_paper
            if apr:
                pct = {k: f"{v:.1f}%" if math.isfinite(v) else "diverged" for k, v in apr.items()}
                lines.append(f"| APR | - | {pct['sma']} ({pa['sma']}%) | {pct['sd']} ({pa['sd']}%)"
                             f" | {pct['td']} ({pa['td']}%) | - | {pct['j']} ({pa['j']}%) | - |")
            lines.append("")
    return "\n".join(lines) + "\n"


def _t_quantile(seeds: int) -> float:
    """t_{0.975, S-1}: the two-sided 95 % Student quantile for S seeds."""
    import scipy.stats

    return float(scipy.stats.t.ppf(0.975, seeds - 1)) if seeds > 1 else math.inf


def _mc_interval(mean: float, std: float, seeds: int) -> tuple[float, float]:
    """95 % t-interval of the Monte-Carlo mean (``std`` is the population std over seeds)."""
    if not (math.isfinite(mean) and math.isfinite(std)):
        return (math.inf, math.inf)
    half = _t_quantile(seeds) * std / math.sqrt(max(seeds - 1, 1))
    return (mean - half, mean + half)


def analytic_markdown(result: TablesResult, params: QuarterCarParameters,
                      coupling: RoadCoupling) -> str:
    """``netsusp tables --analytic``: E[J], RMS and PDS of netsusp_core.analytic per row.

    Beside each: the Monte-Carlo mean and its 95 % t-interval over the seeds. "ok" when
    the analytic E[J] lies inside the interval or within 3 % of the mean; RMS is
    ``sqrt(E[mean square])`` (an upper bound on E[RMS], docs/derivation.md s. 13.6), so
    the Monte-Carlo column beside it is ``sqrt(mean of the squared RMS)``.
    """
    from netsusp_core.analytic import AnalyticResult, expected_costs
    from netsusp_core.experiments import load_paper_tables

    paper = load_paper_tables()
    T = result.sample_period_s
    plant = discretise(T, params)
    by_table = {t["table"]: t for t in paper["tables"]}
    laws: dict[tuple[int, int, str], ControlLaw] = {}  # the design does not use the amplitude
    cases: list[tuple[LoopSpec, ControlLaw]] = []
    where: list[tuple[int, int, str]] = []
    for tab in result.tables:
        exo = exosystem(T, RoadParameters(gd0=float(by_table[tab.table]["gd0"])), params)
        for i, row in enumerate(tab.rows):
            q = row.quadruple
            system = NetworkedSystem(plant, exo, q.m_sc, q.m_ca, coupling=coupling)
            spec = LoopSpec(system, ChannelModel(q.m_sc, q.delta_sc),
                            ChannelModel(q.m_ca, q.delta_ca), tab.n_ticks)
            for name in result.controllers:
                c = row.controllers[name]
                if c.error:
                    continue
                key = (q.m_sc, q.m_ca, name)
                if key not in laws:
                    laws[key] = design(system, name).law
                cases.append((spec, laws[key]))
                where.append((tab.table, i, name))
    t0 = time.perf_counter()
    results = expected_costs(cases)  # its own radii: stability_report's k = 1 ARPACK can miss
    elapsed = time.perf_counter() - t0
    found: dict[tuple[int, int, str], AnalyticResult] = {
        w: r for w, r in zip(where, results, strict=True)}
    S = result.seeds
    lines = ["", "# Analytic expected figures beside the Monte Carlo", "",
             f"netsusp_core.analytic (docs/derivation.md s. 13): E[J] exact for the {S}-seed "
             "runs' model (no wire rounding), RMS = sqrt(E[mean square]) (>= E[RMS], Jensen), "
             "E[PDS]. Monte Carlo: mean [95 % t-interval over seeds]. 'ok': E[J] inside the "
             "interval or within 3 %. 'unbounded': rho_ms >= 1, no finite expectation. "
             f"Analytic figures of {len(cases)} cases (radii included) in {elapsed:.3f} s.", ""]
    for tab in result.tables:
        lines += [f"## Table {tab.table}", ""]
        for name in result.controllers:
            lines += [f"### controller `{name}`", "",
                      "| (m_sc, m_ca, d_sc, d_ca) | E[J] analytic | J Monte Carlo [95 % CI] | "
                      "diff | | SMA an / MC | SD an / MC | TD an / MC | u an / MC | "
                      "PDS an / MC |", "|---|---|---|---|---|---|---|---|---|---|"]
            for i, row in enumerate(tab.rows):
                q, c = row.quadruple, row.controllers[name]
                label = f"({q.m_sc_s}s, {q.m_ca_s}s, {q.delta_sc}, {q.delta_ca})"
                a = found.get((tab.table, i, name))
                if a is None:
                    lines.append(f"| {label} | design failed | |||||||")
                    continue
                lo, hi = _mc_interval(c.mean.j, c.std.j, S)
                if not a.bounded:
                    mc = "diverged" if c.diverged else f"{c.mean.j:.4g}"
                    lines.append(f"| {label} | unbounded (rho_ms {a.rho_ms:.4f}) | {mc} | - | "
                                 f"{'ok' if c.diverged or not math.isfinite(c.mean.j) else 'finite run'}"
                                 f" | - | - | - | - | {a.pds:.1f} / {c.mean.pds:.1f} |")
                    continue
                diff = (a.j - c.mean.j) / c.mean.j if math.isfinite(c.mean.j) else math.inf
                ok = lo <= a.j <= hi or abs(diff) <= 0.03
                rms = [(getattr(a, f + "_rms"), math.hypot(getattr(c.mean, m), getattr(c.std, m)))
                       for f, m in (("sma", "sma"), ("sd", "sd"), ("td", "td"), ("u", "u_rms"))]
                cells = " | ".join(f"{x:.4g} / {y:.4g}" for x, y in rms)
                lines.append(f"| {label} | {a.j:.4g} | {c.mean.j:.4g} [{lo:.4g}, {hi:.4g}] | "
                             f"{100 * diff:+.1f} % | {'ok' if ok else '**DISAGREES**'} | {cells} |"
                             f" {a.pds:.1f} / {c.mean.pds:.1f} |")
            lines.append("")
    return "\n".join(lines) + "\n"


def _cmd_tables(args: argparse.Namespace) -> int:
    params = QuarterCarParameters(mass_reading=MassReading(args.mass_reading))
    t0 = time.monotonic()
    result = paper_tables(
        seeds=range(args.first_seed, args.first_seed + args.seeds),
        controllers=args.controller or list(PAPER_CONTROLLERS),
        duration_s=args.duration, plant_parameters=params,
        coupling=RoadCoupling(args.coupling), tables=args.table or (2, 3, 4),
        progress=ProgressBar(),
    )
    out = Path(args.out)
    md = tables_markdown(result)
    if args.analytic:
        md += analytic_markdown(result, params, RoadCoupling(args.coupling))
    out.mkdir(parents=True, exist_ok=True)
    (out / "tables.md").write_text(md, encoding="utf-8")
    write_json(out / "tables.json", result.to_json() | {"wall_time_s": time.monotonic() - t0})
    sys.stdout.write(md + f"\nwrote {out / 'tables.md'} and {out / 'tables.json'} in "
                     f"{time.monotonic() - t0:.1f} s\n")
    return 0


def _channel_label(name: str, model: ChannelModel) -> str:
    loss = (f"GE({model.burst.p_good_to_bad:g},{model.burst.p_bad_to_good:g})"
            if model.burst else f"{model.delivery_probability:g}")
    return f"{name}={loss}"


@dataclass(frozen=True)
class _Setup:
    """What simulate and design run: from --scenario or from the flags."""

    system: NetworkedSystem
    sc: ChannelModel
    ca: ChannelModel
    n_ticks: int
    controller: str
    seed: int
    name: str  # names the output folder
    road_information: RoadInformation = RoadInformation.PAPER


def _build(args: argparse.Namespace) -> _Setup:
    """The run the command line describes (--scenario, or the system flags)."""
    given = [f for f in SYSTEM_DEFAULTS if getattr(args, f) is not None]
    if args.scenario and given:
        flags = ", ".join("--" + f.replace("_", "-") for f in given)
        raise NetsuspError(f"--scenario sets the system: {flags} would be ignored; give one or "
                           "the other")
    if args.scenario:
        sc = load_scenario(args.scenario)
        if args.controller:
            sc = sc.with_controller(args.controller)
        seed = sc.seed if getattr(args, "seed", None) is None else args.seed
        return _Setup(sc.system(), sc.sensor_to_controller.model, sc.controller_to_actuator.model,
                      sc.n_ticks, sc.controller, seed, sc.name, sc.road_information)
    for flag, value in SYSTEM_DEFAULTS.items():
        if getattr(args, flag) is None:
            setattr(args, flag, value)
    T = args.T
    params = QuarterCarParameters(mass_reading=MassReading(args.mass_reading))
    road_class = args.road.upper()
    road = RoadParameters(gd0=ISO_8608_CLASSES[road_class] if road_class in ISO_8608_CLASSES
                          else _float("--road", args.road), velocity=args.velocity)
    m_sc, m_ca = check_delay_bound("--msc", args.msc, T), check_delay_bound("--mca", args.mca, T)
    system = NetworkedSystem(discretise(T, params), exosystem(T, road, params), m_sc, m_ca,
                             coupling=RoadCoupling(args.coupling))
    name = (f"road{args.road}-v{args.velocity:g}-T{T:g}-msc{args.msc:g}-mca{args.mca:g}"
            f"-dsc{args.dsc:g}-dca{args.dca:g}-{args.coupling}-{args.mass_reading}"
            f"-{args.duration:g}s")
    return _Setup(system, ChannelModel(m_sc, args.dsc), ChannelModel(m_ca, args.dca),
                  max(1, round(args.duration / T)), args.controller or "paper",
                  1 if getattr(args, "seed", None) is None else args.seed, name)


#: The system flags of simulate and design, with their defaults (None: not given).
SYSTEM_DEFAULTS: dict[str, object] = {
    "road": "B", "velocity": 20.0, "T": 0.1, "msc": 0.3, "mca": 0.6, "dsc": 0.87, "dca": 0.90,
    "duration": 20.0, "mass_reading": "weight", "coupling": "zoh",
}


def _float(flag: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise NetsuspError(f"{flag} must be an ISO 8608 class A..H or G_d in m^3, "
                           f"got {text!r}") from None


def _cmd_simulate(args: argparse.Namespace) -> int:
    setup = _build(args)
    system, sc, ca, n_ticks, controller, seed = (setup.system, setup.sc, setup.ca, setup.n_ticks,
                                                 setup.controller, setup.seed)
    spec = LoopSpec(system, sc, ca, n_ticks)
    info = RoadInformation(args.road_information or setup.road_information)
    res = simulate(spec, design(system, controller).law, [seed], road_information=info)
    free = NetworkedSystem(system.plant, system.exo, 0, 0, system.weights, system.coupling)
    res0 = simulate(LoopSpec(free, ChannelModel(0), ChannelModel(0), n_ticks),
                    design(free, "passive").law, [seed])
    T = system.plant.T
    t = np.arange(n_ticks) * T
    suffix = "" if info is RoadInformation.PAPER else f"-{info.value}"
    out = Path(args.out) if args.out else Path("results") / (
        f"simulate-{setup.name}-{controller}{suffix}-seed{seed}")
    csv_path = write_timeseries(out / "timeseries.csv", t, {
        "sma_m_s2": res.y[0, :, 0], "sd_m": res.y[0, :, 1], "td_m": res.y[0, :, 2],
        "u_command_n": res.u_command[0], "u_applied_n": res.u_applied[0],
        "sma_open_m_s2": res0.y[0, :, 0], "sd_open_m": res0.y[0, :, 1],
        "td_open_m": res0.y[0, :, 2], "sc_fresh": res.fresh_sc[0], "ca_fresh": res.fresh_ca[0],
    })
    from netsusp_core.plots import plot_comparison

    title = (f"{controller} ({info.value} road): m_sc={system.m_sc * T:g}s m_ca={system.m_ca * T:g}s "
             f"{_channel_label('d_sc', sc)} {_channel_label('d_ca', ca)} "
             f"G_d={system.exo.road.gd0:g} seed={seed}")
    closed = {"sma": res.y[0, :, 0], "sd": res.y[0, :, 1], "td": res.y[0, :, 2],
              "u": res.u_applied[0]}
    pngs = plot_comparison(out, t, closed, {k: res0.y[0, :, i] for i, k in
                                            enumerate(("sma", "sd", "td"))}, title)
    m, _ = summarise(res.metrics(system.weights))
    m0, _ = summarise(res0.metrics(system.weights))
    w = sys.stdout.write
    w(f"{title}\n{'':12s} {'PDS':>6s} {'SMA':>9s} {'SD':>9s} {'TD':>9s} {'u':>9s} {'J':>11s}\n")
    w(f"{'open loop':12s} {'-':>6s} {m0.sma:9.4f} {m0.sd:9.5f} {m0.td:9.5f} {'-':>9s}"
      f" {m0.j:11.4g}\n")
    w(f"{controller:12s} {m.pds:6.0f} {m.sma:9.4f} {m.sd:9.5f} {m.td:9.5f} {m.u_rms:9.2f}"
      f" {m.j:11.4g}{'  (diverged)' if res.diverged[0] else ''}\n")
    w(f"wrote {csv_path} and {', '.join(p.name for p in pngs)} in {out}\n")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    setup = _build(args)
    system, sc, ca, controller = setup.system, setup.sc, setup.ca, setup.controller
    t0 = time.perf_counter()
    d = design(system, controller)
    dt = time.perf_counter() - t0
    law = d.law
    np.set_printoptions(precision=6, suppress=False, linewidth=110)
    w = sys.stdout.write
    w(f"controller {controller}  m_sc={system.m_sc} m_ca={system.m_ca} samples  "
      f"T={system.plant.T} s  p={system.exo.p} cosines  design time {dt * 1e3:.1f} ms\n")
    w(f"Kx  [N per (m, m, m/s, m/s)] = {law.Kx}\n")
    w(f"Ku  (lags 1..{law.history_length}) = {law.Ku}\n")
    w(f"|Kw|_2 = {np.linalg.norm(law.Kw):.6g}  (exosystem feedforward, {law.Kw.size} entries)\n")
    if d.solution is not None:
        s = d.solution
        w(f"Riccati residual (rel) = {s.riccati_residual:.3e}   Stein residual (rel) = "
          f"{s.stein_residual:.3e}\nR + B'PB = {s.effective_r:.6g}   rho(A - B K) = "
          f"{s.closed_loop_radius:.6f}\n")
    if controller in ("paper", "paper_ts"):
        pw = paper_weights(system)
        sign = ("indefinite: allowed, R + B_bar P B_bar > 0 checked" if pw.R_tilde[0, 0] <= 0
                else "positive")
        w(f"R_tilde = R + R_tilde_1 = {pw.R_tilde[0, 0]:.6g}  (R_tilde_1 = {pw.R1[0, 0]:.6g};"
          f" {sign})\n")
    st = stability_report(system, law, sc.effective_delivery, ca.effective_delivery)
    w(f"rho nominal = {st.rho_nominal:.6f}   rho mean-square (d_sc'={st.usable_sc:g}, "
      f"d_ca'={st.usable_ca:g}) = {st.rho_mean_square:.6f}   -> "
      f"{'MS-stable' if st.mean_square_stable else 'NOT MS-stable'}\n")
    return 0


#: Where ``netsusp keygen`` writes when not told (``keys/`` is git-ignored).
DEFAULT_KEY_FILE = Path("keys") / "netsusp.keys.json"
#: Key material for ``keygen``: the operating system's CSPRNG (a test substitutes its own).
KEY_SOURCE: Callable[[int], bytes] = secrets.token_bytes


def _cmd_report(args: argparse.Namespace) -> int:
    report = importlib.import_module("netsusp_nodes.report")  # by name, lazily: matplotlib
    print(f"wrote {report.regenerate(Path(args.run_dir), args.scenario)}")
    return 0


def _cmd_keygen(args: argparse.Namespace) -> int:
    from netsusp_core.protocol.secoc import new_key_file  # cantools, cryptography: only here

    path = new_key_file(args.out, KEY_SOURCE, force=args.force)
    print(path)
    return 0


def _add_system_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", help="a scenario TOML file (instead of the flags below)")
    p.add_argument("--road", help="ISO 8608 class A..H or G_d(Omega_0) in m^3 (default B)")
    p.add_argument("--velocity", type=float, help="vehicle speed v0 [m/s] (default 20)")
    p.add_argument("--T", type=float, help="sample period [s] (default 0.1)")
    p.add_argument("--msc", type=float, help="sensor-to-controller delay bound [s] (0.3)")
    p.add_argument("--mca", type=float, help="controller-to-actuator delay bound [s] (0.6)")
    p.add_argument("--dsc", type=float, help="sensor-to-controller delivery probability (0.87)")
    p.add_argument("--dca", type=float, help="controller-to-actuator delivery prob. (0.90)")
    p.add_argument("--controller", choices=list(DESIGNS), default=None,
                   help="the design (default: the scenario's, else paper)")
    p.add_argument("--duration", type=float, help="run length [s] (default 20)")
    p.add_argument("--mass-reading", choices=[m.value for m in MassReading],
                   help="Table 1's masses: weights in N (default) or kilograms")
    p.add_argument("--coupling", choices=[c.value for c in RoadCoupling],
                   help="road between samples: held (zoh, eq. (1), default) or integrated")


def build_parser() -> argparse.ArgumentParser:
    """The ``netsusp`` argument parser."""
    parser = OneLineParser(prog="netsusp", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"netsusp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    t = sub.add_parser("tables", help="recompute the paper's Tables 2-4 beside its numbers")
    t.add_argument("--seeds", type=int, default=100, help="Monte-Carlo seeds per scenario")
    t.add_argument("--first-seed", type=int, default=0, help="first seed (default 0)")
    t.add_argument("--controller", action="append", choices=list(DESIGNS),
                   help=f"repeatable; default {' '.join(PAPER_CONTROLLERS)}")
    t.add_argument("--table", action="append", type=int, choices=(2, 3, 4),
                   help="repeatable; default all three")
    t.add_argument("--duration", type=float, default=None,
                   help="run length [s] (default l/v0 = 20 s)")
    t.add_argument("--mass-reading", choices=[m.value for m in MassReading], default="weight",
                   help="Table 1's masses: weights in N (default) or kilograms")
    t.add_argument("--coupling", choices=[c.value for c in RoadCoupling], default="zoh",
                   help="road between samples: held (zoh, the paper) or integrated")
    t.add_argument("--out", default="results", help="output folder (default results/)")
    t.add_argument("--analytic", action="store_true",
                   help="also print the analytic E[J], RMS and PDS (netsusp_core.analytic) "
                        "beside the Monte-Carlo mean and its 95 %% interval")
    t.set_defaults(func=_cmd_tables)
    s = sub.add_parser("simulate", help="one seed: time series CSV and plots (Figures 3-6)")
    _add_system_flags(s)
    s.add_argument("--seed", type=int, default=None, help="default: the scenario's, else 1")
    s.add_argument("--road-information", choices=[r.value for r in RoadInformation],
                   help="w(k) known (paper, default) or estimated by the road observer")
    s.add_argument("--out", default=None, help="output folder (default results/simulate-...)")
    s.set_defaults(func=_cmd_simulate)
    g = sub.add_parser("design", help="print gains, residuals, R_tilde and spectral radii")
    _add_system_flags(g)
    g.set_defaults(func=_cmd_design)
    k = sub.add_parser("keygen", help="a key file for authenticated CAN FD runs (docs/security.md)")
    k.add_argument("--out", type=Path, default=DEFAULT_KEY_FILE,
                   help=f"where to write it, mode 0600 (default {DEFAULT_KEY_FILE})")
    k.add_argument("--force", action="store_true",
                   help="replace an existing key file (every node then needs the new one)")
    k.set_defaults(func=_cmd_keygen)
    # Its options live with it (main hands them over unparsed): netsusp_nodes.monitor.
    sub.add_parser("monitor", help="live terminal dashboard of a run: MQTT telemetry or the "
                   "bus (docs/monitor.md; netsusp monitor --help)", add_help=False)
    from netsusp_core.sweep_runner import add_sweep_arguments, sweep_command

    w = sub.add_parser("sweep", help="E[J], rho_ms and RMS over a design grid; heatmaps "
                       "(docs/sweep.md)")
    add_sweep_arguments(w)
    w.set_defaults(func=lambda a: sweep_command(a, ProgressBar(), sys.stdout))
    r = sub.add_parser("report", help="make a run folder's report.html (and run.png) again")
    r.add_argument("run_dir", help="results/<run>/ of a bus run")
    r.add_argument("--scenario", type=Path, help="default: RUN_DIR/scenario.toml")
    r.set_defaults(func=_cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``netsusp``: 0 done, 2 bad input, 130 interrupted."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["monitor"]:  # rich, aiomqtt, python-can: imported only for it
        monitor = importlib.import_module("netsusp_nodes.monitor")  # by name: not core's
        status: int = monitor.main(argv[1:], prog="netsusp monitor")
        return status
    args = build_parser().parse_args(argv)
    if getattr(args, "seeds", 1) < 1:
        sys.stderr.write(f"netsusp: error: --seeds must be >= 1, got {args.seeds}\n")
        return 2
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
