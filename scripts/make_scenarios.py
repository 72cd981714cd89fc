#!/usr/bin/env python3
"""Write scenarios/table{2,3,4}_{a..h}.toml from the paper's Tables 2-4 (run once; output committed)."""

from __future__ import annotations

from pathlib import Path

from netsusp_core.experiments import load_paper_tables

OUT = Path(__file__).resolve().parent.parent / "scenarios"


def main() -> None:
    paper = load_paper_tables()
    for tab in paper["tables"]:
        for letter, row in zip("abcdefgh", tab["rows"], strict=True):
            name = f"table{tab['table']}_{letter}"
            text = f'''# Table {tab["table"]} row {letter}: (m_sc, m_ca, delta_sc, delta_ca) =
#   ({row["m_sc_s"]} s, {row["m_ca_s"]} s, {row["delta_sc"]}, {row["delta_ca"]}), G_d(Omega_0) = {tab["gd0"]:g} m^3.
# delta is the probability that a packet is delivered (the paper's PDS counts drops).
# The paper reports PDS {row["pds"]}, SMA {row["sma"]}, SD {row["sd"]}, TD {row["td"]}, u {row["u"]}.
name = "{name}"
description = "Paper Table {tab["table"]}, row {letter}"
seed = 1
duration_s = 20.0          # one pass over the 400 m road at 20 m/s
sample_period_s = 0.1
controller = "paper"       # paper | paper_ts | exact | exact_z | lqr | passive
mode = "lockstep"          # lockstep | realtime
road_information = "paper" # paper (w regenerated from the road seed) | observer

[road]
gd0 = {tab["gd0"]:g}
velocity = 20.0
length = 400.0
# The plant node integrates the road between ticks; "zoh" holds v over a sample as the
# paper's eq. (1) does (what `netsusp tables` uses to compare with the paper).
coupling = "continuous"

[sensor_to_controller]
delay_bound_s = {row["m_sc_s"]}
delivery_probability = {row["delta_sc"]}

[controller_to_actuator]
delay_bound_s = {row["m_ca_s"]}
delivery_probability = {row["delta_ca"]}
'''
            (OUT / f"{name}.toml").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
