"""The full car as a live run of the four node processes on the udp tier (python-can's
udp_multicast in a private network namespace), through the launcher as ``make run`` starts
it: its lockstep run equals the offline prediction (CAN bus model, 50 % background load,
SecOC with the run's fresh keys), and every corner's frames are on the bus under its own IDs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from netsusp_core.canbus.vehicle_bus import (
    CORNER_ROLES,
    corner_message,
    priority_ids,
    vehicle_spec,
)
from netsusp_core.errors import NetsuspError
from netsusp_core.scenario import load_scenario
from netsusp_core.vehicle import CORNERS
from netsusp_nodes.run import report
from netsusp_nodes.watch import buslog
from netsusp_nodes.watch.monitor import Dashboard, render_text
from netsusp_nodes.watch.telemetry import CornerTelemetry, TelemetryState

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "tests" / "data" / "scenarios_valid" / "full_vehicle_short.toml"


def test_the_full_car_lockstep_on_the_udp_tier_equals_its_offline_prediction(
        tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
                        str(SCENARIO), "--transport", "udp", "--results", str(tmp_path),
                        "--run-id", "run"], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)
    assert p.returncode == 0, p.stderr + p.stdout[-2000:]
    run = tmp_path / "run"
    metrics = json.loads((run / "metrics.json").read_text())
    diffs = metrics["relative_difference"]
    assert len(diffs) == 4 * 5 + 1 and max(diffs.values()) <= 1e-9  # every corner's figures
    # PDS counted by the eight receiving buffers = the bus model's: FL's two late commands
    assert metrics["pds"] == {"bus": 2.0, "offline": 2.0}
    assert metrics["injector"]["channels"]["controller_to_actuator"]["late"] == 2
    # each corner's own traffic, under the IDs of the scenario's priority assignment
    ids = priority_ids("reversed")
    counts = Counter(f.arbitration_id for f in buslog.read(run / "bus.log"))
    for corner in CORNERS:
        for role in CORNER_ROLES:
            assert counts[ids[corner_message(role, corner)]] == 300, (corner, role)
    assert counts[ids["SYNC"]] == 300
    # the telemetry's aggregator and the monitor: the four corners from bus.log alone; the
    # RMS of PLANT_TRUTH's x1 (the DBC's rounding of it) is the plant's SD (y_c's row x1) to
    # the rounding
    state = CornerTelemetry(load_scenario(SCENARIO), keys=str(run / "run.keys.json"))
    dash = Dashboard("run")
    for frame in buslog.read(run / "bus.log"):
        for pub in state.on_frame(frame):
            dash.apply(pub.topic, pub.payload)
    for pub in state.finish():
        dash.apply(pub.topic, pub.payload)
    assert dash.view.corners is not None
    resolution = vehicle_spec("reversed").message("PLANT_TRUTH_FL").signal("X1_SUSP_DEFL").scale
    shown = dash.view.corners["corners"]
    for corner in CORNERS:
        c = shown[corner]
        assert (c["tick"], c["samples_sent"], c["samples_delivered"], c["commands_sent"],
                c["commands_delivered"]) == (299, 300, 300, 300, 300)
        # |RMS(a) - RMS(b)| <= RMS(a - b) <= half the signal's resolution
        assert abs(c["rms"]["sd_m"] - metrics["bus"][corner]["sd"]) <= resolution / 2
    dash.apply("summary", metrics)  # the run's metrics.json: the whole car's figures
    car_j = sum(metrics["bus"][c]["j"] for c in CORNERS)
    assert metrics["car"]["bus"]["j"] == metrics["car"]["offline"]["j"] == car_j
    text = render_text(dash, width=100)
    assert all(f"{corner} " in text for corner in CORNERS) and "300/300" in text
    assert f"{car_j:.4g}" in text
    # netsusp report RUN_DIR makes the same report again from the folder's files alone
    (run / "metrics.json").unlink()
    assert report.regenerate(run) == run / "report.html"
    assert json.loads((run / "metrics.json").read_text())["bus"] == metrics["bus"]


def test_the_quarter_cars_telemetry_refuses_the_full_car_in_one_line() -> None:
    """Its replay is the quarter car's stages: a full-car run is refused, not shown wrong
    (the telemetry and the monitor take :class:`CornerTelemetry` for it)."""
    with pytest.raises(NetsuspError, match=r"^scenario full_vehicle_short: \[vehicle\]: the "
                       r"telemetry and the monitor know the quarter car's frames only"):
        TelemetryState(load_scenario(SCENARIO))


def test_the_full_car_in_realtime_gets_a_verdict_and_its_exit_status_follows_it(
        tmp_path: Path) -> None:
    """Realtime, the delays are the wall clock's: no equality with the prediction, the
    quarter car's verdict instead (its three checks, the car's J summed over the corners);
    exit 0 if it kept time, 4 if not (a loaded machine may miss), never 6 (differs)."""
    scenario = ROOT / "tests" / "data" / "scenarios_valid" / "full_vehicle_realtime_short.toml"
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario",
                        str(scenario), "--transport", "udp", "--results", str(tmp_path),
                        "--run-id", "run"], capture_output=True, text=True, cwd=ROOT,
                       timeout=300)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    verdict = metrics["verdict"]
    assert [c["name"] for c in verdict["checks"]] == [
        "deadline misses", "lateness p99", "J deviation from the offline prediction"]
    assert p.returncode == (0 if verdict["kept_time"] else 4), p.stderr + p.stdout[-2000:]
    assert "realtime verdict: " in p.stdout
    j_bus = sum(metrics["bus"][c]["j"] for c in CORNERS)
    j_off = sum(metrics["offline"][c]["j"] for c in CORNERS)
    assert verdict["checks"][2]["value"] == pytest.approx(abs(j_bus - j_off) / j_off)
    assert metrics["plant"]["timing"]["events"] >= 190  # the plant's gates: one a tick
