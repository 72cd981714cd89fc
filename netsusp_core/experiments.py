"""Tables 2-4 of the paper, recomputed: many seeds x 8 quadruples x 3 roads x controllers.

Pure computation: the CLI prints and writes what :func:`paper_tables` returns.
Progress is reported through an injected callback (no printing here).

Each row draws one realisation (road phases and both channels' packet fates) per
seed and runs every controller on it, so controllers are compared on identical
roads and identical drop sequences (paired comparison).  The run length defaults
to ``l / v0`` = 20 s (one pass over the 400 m road; the road's cosine sum repeats
with that period), i.e. 200 samples at T = 0.1 s.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from netsusp_core.channels import ChannelModel, check_delay_bound
from netsusp_core.design import (
    PAPER_WEIGHTS,
    CostWeights,
    NetworkedSystem,
    RoadCoupling,
    design,
)
from netsusp_core.errors import ParameterError, SolverError
from netsusp_core.metrics import RunMetrics, percentage_change, summarise
from netsusp_core.plant import PAPER_TABLE1, QuarterCarParameters, discretise
from netsusp_core.road import RoadParameters, exosystem
from netsusp_core.simulator import LoopSpec, draw_realisation, simulate
from netsusp_core.stability import stability_report

__all__ = [
    "PAPER_CONTROLLERS",
    "load_paper_tables",
    "ControllerRow",
    "paper_tables",
    "Progress",
]

#: Controllers run by default: the paper's law, its time-stamp variant, the exact
#: optimum and the delay-ignoring LQR.
PAPER_CONTROLLERS = ("paper", "paper_ts", "exact", "lqr")

#: progress(done, total, label)
Progress = Callable[[int, int, str], None]


def load_paper_tables() -> dict[str, Any]:
    """The paper's printed Tables 2-4 (netsusp_core/data/paper_tables.json)."""
    text = resources.files("netsusp_core").joinpath("data/paper_tables.json").read_text("utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


@dataclass(frozen=True)
class ControllerRow:
    """One controller in one scenario: mean figures over seeds plus stability."""

    mean: RunMetrics
    std: RunMetrics
    rho_nominal: float
    rho_ms: float
    diverged_seeds: int

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.mean.as_dict())
        d["std"] = self.std.as_dict()
        d["rho_nominal"] = self.rho_nominal
        d["rho_ms"] = self.rho_ms
        d["diverged_seeds"] = self.diverged_seeds
        return d


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def paper_tables(
    seeds: Sequence[int] = tuple(range(100)),
    controllers: Sequence[str] = PAPER_CONTROLLERS,
    *,
    duration_s: float | None = None,
    plant_parameters: QuarterCarParameters = PAPER_TABLE1,
    weights: CostWeights = PAPER_WEIGHTS,
    coupling: RoadCoupling = RoadCoupling.ZOH,
    tables: Sequence[int] = (2, 3, 4),
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Recompute Tables 2-4; returns the JSON-ready result (see docs/results.md)."""
    paper = load_paper_tables()
    T = float(paper["sample_period_s"])
    wanted = [t for t in paper["tables"] if t["table"] in tables]
    if not wanted:
        raise ParameterError(f"tables must name some of 2, 3, 4, got {list(tables)!r}")
    seeds = [int(s) for s in seeds]
    total = sum(1 + len(t["rows"]) for t in wanted)
    done = 0
    plant = discretise(T, plant_parameters)
    out_tables = []
    for tab in wanted:
        road = RoadParameters(gd0=float(tab["gd0"]))
        exo = exosystem(T, road, plant_parameters)
        duration = duration_s if duration_s is not None else road.length / road.velocity
        n_ticks = max(1, round(duration / T))
        # Open loop: the passive suspension, no network in the path.
        free = NetworkedSystem(plant, exo, 0, 0, weights, coupling)
        spec0 = LoopSpec(free, ChannelModel(0), ChannelModel(0), n_ticks)
        real0 = draw_realisation(spec0, seeds)
        passive = design(free, "passive").law
        res0 = simulate(spec0, passive, realisation=real0)
        ol_mean, ol_std = summarise(res0.metrics(weights))
        open_loop = {
            "ours": ol_mean.as_dict() | {"std": ol_std.as_dict()},
            "paper": tab["open_loop"] | {"j": tab["open_loop"]["j"] * tab["j_unit"]},
        }
        done += 1
        if progress:
            progress(done, total, f"Table {tab['table']} open loop")
        rows = []
        for prow in tab["rows"]:
            m_sc = check_delay_bound("m_sc", prow["m_sc_s"], T)
            m_ca = check_delay_bound("m_ca", prow["m_ca_s"], T)
            system = NetworkedSystem(plant, exo, m_sc, m_ca, weights, coupling)
            sc = ChannelModel(m_sc, float(prow["delta_sc"]))
            ca = ChannelModel(m_ca, float(prow["delta_ca"]))
            spec = LoopSpec(system, sc, ca, n_ticks)
            real = draw_realisation(spec, seeds)
            per_controller: dict[str, Any] = {}
            for name in controllers:
                try:
                    d = design(system, name)
                except SolverError as exc:
                    per_controller[name] = {"error": str(exc)}
                    continue
                res = simulate(spec, d.law, realisation=real)
                mean, std = summarise(res.metrics(weights))
                st = stability_report(system, d.law, sc.effective_delivery, ca.effective_delivery)
                per_controller[name] = ControllerRow(
                    mean=mean,
                    std=std,
                    rho_nominal=st.rho_nominal,
                    rho_ms=st.rho_mean_square,
                    diverged_seeds=int(res.diverged.sum()),
                ).as_dict()
            rows.append(
                {
                    "quadruple": {
                        "m_sc_s": prow["m_sc_s"],
                        "m_ca_s": prow["m_ca_s"],
                        "delta_sc": prow["delta_sc"],
                        "delta_ca": prow["delta_ca"],
                        "m_sc": m_sc,
                        "m_ca": m_ca,
                    },
                    "paper": {
                        "pds": prow["pds"],
                        "sma": prow["sma"],
                        "sd": prow["sd"],
                        "td": prow["td"],
                        "u_rms": prow["u"],
                        "j": prow["j"] * tab["j_unit"],
                    },
                    "controllers": per_controller,
                }
            )
            done += 1
            if progress:
                progress(done, total, f"Table {tab['table']} {prow['m_sc_s']}/{prow['m_ca_s']}")
        apr: dict[str, Any] = {}
        for name in controllers:
            ok = [r["controllers"][name] for r in rows if "error" not in r["controllers"][name]]
            if len(ok) != len(rows):
                apr[name] = None
                continue
            apr[name] = {
                key: _finite(
                    percentage_change(
                        float(np.mean([r[key] for r in ok])), float(open_loop["ours"][key])
                    )
                )
                for key in ("sma", "sd", "td", "j")
            }
        out_tables.append(
            {
                "table": tab["table"],
                "gd0": tab["gd0"],
                "n_ticks": n_ticks,
                "open_loop": open_loop,
                "rows": rows,
                "apr": {"ours": apr, "paper": tab["apr"]},
            }
        )
    return {
        "sample_period_s": T,
        "seeds": len(seeds),
        "first_seed": seeds[0] if seeds else None,
        "controllers": list(controllers),
        "mass_reading": plant_parameters.mass_reading.value,
        "coupling": coupling.value,
        "tables": out_tables,
    }
