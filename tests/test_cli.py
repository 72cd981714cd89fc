"""The netsusp CLI: design, simulate and tables write what they promise; bad input is one line."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from netsusp_core import __version__
from netsusp_nodes.commands import main

ROOT = Path(__file__).resolve().parents[1]


def test_design_prints_gains_and_radii(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--msc", "0.3", "--mca", "0.8", "--dsc", "0.4", "--dca", "0.4"]) == 0
    out = capsys.readouterr().out
    assert "Riccati residual" in out and "R_tilde" in out and "rho mean-square" in out


def test_simulate_writes_csv_and_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["simulate", "--road", "C", "--msc", "0.3", "--mca", "0.6", "--dsc", "0.87",
               "--dca", "0.90", "--seed", "2", "--duration", "5", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "timeseries.csv").open()))
    assert len(rows) == 50 and float(rows[-1]["t_s"]) == 4.9
    assert {r["sc_fresh"] for r in rows} <= {"0", "1"}
    for name in ("fig3_sma.png", "fig4_sd.png", "fig5_td.png", "fig6_u.png", "overview.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "open loop" in capsys.readouterr().out


def test_simulate_uses_the_scenarios_seed_and_names_the_folder_by_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--scenario", str(ROOT / "scenarios" / "faults_demo.toml")]) == 0
    out = capsys.readouterr().out
    (folder,) = (tmp_path / "results").iterdir()
    assert folder.name == "simulate-faults_demo-paper_ts-seed7"  # seed = 7 in the file
    assert "seed=7" in out and "GE(0.05,0.4)" in out  # the burst channel is named, not d=1


def test_simulate_folders_differ_by_road_and_delivery(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    # the folders' names, not the plots (test_simulate_writes_csv_and_plots draws them): five
    # PNGs per run were 15 of this test's 17 s
    monkeypatch.setattr("netsusp_core.plots.plot_comparison", lambda *args, **kwargs: [])
    runs = (["--road", "B"], ["--road", "C"], ["--dsc", "0.5"], ["--coupling", "continuous"],
            ["--mass-reading", "kilograms"], ["--duration", "2"], ["--road-information", "observer"])
    for extra in runs:
        duration = [] if "--duration" in extra else ["--duration", "1"]
        assert main(["simulate", *duration, *extra]) == 0
    assert len(list((tmp_path / "results").iterdir())) == len(runs)  # none overwritten


def test_tables_json_layout_and_schema(tmp_path: Path) -> None:
    rc = main(["tables", "--seeds", "2", "--table", "2", "--controller", "paper",
               "--controller", "exact", "--out", str(tmp_path)])
    assert rc == 0
    data = json.loads((tmp_path / "tables.json").read_text())
    assert data["schema"] == 2
    tab = data["tables"][0]
    assert tab["table"] == 2 and len(tab["rows"]) == 8
    for row in tab["rows"]:
        for c in ("paper", "exact"):
            cell = row["controllers"][c]
            assert set(cell["mean"]) == {"pds", "sma", "sd", "td", "u_rms", "j"}
            assert cell["diverged_seeds"] == 0 and cell["rho_ms"] < 1
        assert row["paper"]["sma"] > 0
    assert (tmp_path / "tables.md").read_text().startswith("# Tables 2-4")


def test_a_diverging_controller_is_reported_not_a_traceback(tmp_path: Path) -> None:
    # The naive LQR is not stable with the delays of Table 2: over 100 s it diverges.
    rc = main(["tables", "--seeds", "3", "--duration", "100", "--table", "2", "--controller",
               "lqr", "--out", str(tmp_path)])
    assert rc == 0
    data = json.loads((tmp_path / "tables.json").read_text())  # strict JSON: no Infinity
    cell = data["tables"][0]["rows"][0]["controllers"]["lqr"]
    assert cell["diverged_seeds"] == 3 and cell["mean"]["j"] is None
    assert data["tables"][0]["apr"]["lqr"]["j"] is None
    assert "3/3 seeds diverged" in (tmp_path / "tables.md").read_text()


@pytest.mark.parametrize("argv", [
    ["design", "--msc", "0.25"],
    ["design", "--road", "Z"],
    ["tables", "--seeds", "0"],
    ["tables", "--table", "5"],
    ["simulate", "--scenario", "tests/data/scenarios/bad_controller.toml"],
    ["simulate", "--scenario", "nope.toml"],
    ["frobnicate"],
    ["simulate", "--scenario", "scenarios/table2_a.toml", "--T", "0.05"],  # not ignored
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str]) -> None:
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.commands", *argv], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "error" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"netsusp {__version__}"
