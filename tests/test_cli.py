"""The netsusp CLI: design, simulate and tables write what they promise."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from netsusp_core.cli import main


def test_design_prints_gains_and_radii(capsys) -> None:
    assert main(["design", "--msc", "0.3", "--mca", "0.8", "--dsc", "0.4", "--dca", "0.4"]) == 0
    out = capsys.readouterr().out
    assert "Riccati residual" in out and "R_tilde" in out and "rho mean-square" in out


def test_simulate_writes_csv_and_plots(tmp_path: Path, capsys) -> None:
    rc = main(
        [
            "simulate",
            "--road",
            "C",
            "--msc",
            "0.3",
            "--mca",
            "0.6",
            "--dsc",
            "0.87",
            "--dca",
            "0.90",
            "--seed",
            "2",
            "--duration",
            "5",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "timeseries.csv").open()))
    assert len(rows) == 50 and float(rows[-1]["t_s"]) == 4.9
    for name in ("fig3_sma.png", "fig4_sd.png", "fig5_td.png", "fig6_u.png", "overview.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "open loop" in capsys.readouterr().out


def test_tables_json_layout(tmp_path: Path) -> None:
    rc = main(
        [
            "tables",
            "--seeds",
            "2",
            "--table",
            "2",
            "--controller",
            "paper",
            "--controller",
            "exact",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    data = json.loads((tmp_path / "tables.json").read_text())
    tab = data["tables"][0]
    assert tab["table"] == 2 and len(tab["rows"]) == 8
    for row in tab["rows"]:
        for c in ("paper", "exact"):
            assert set(row["controllers"][c]) >= {
                "pds",
                "sma",
                "sd",
                "td",
                "u_rms",
                "j",
                "rho_nominal",
                "rho_ms",
            }
        assert row["paper"]["sma"] > 0
    assert (tmp_path / "tables.md").read_text().startswith("# Tables 2-4")


def test_bad_input_exits_2(capsys) -> None:
    assert main(["design", "--msc", "0.25"]) == 2
    assert "--msc" in capsys.readouterr().err
