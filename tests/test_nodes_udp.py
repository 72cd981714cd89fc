"""The four node processes on the udp tier (python-can's udp_multicast in a private network
namespace), through the launcher as ``make run`` starts them.

Lockstep must equal the offline prediction on this tier too (classic and CAN FD frames,
one bus and two with the injector as gateway); a realtime run gets its timing files and
a verdict, and exits 4 when it did not keep time.  Timing figures are not asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VALID = ROOT / "tests" / "data" / "scenarios_valid"


def launch(tmp_path: Path, scenario: Path, *extra: str) -> tuple[subprocess.CompletedProcess[str],
                                                                  Path]:
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(scenario),
                        "--transport", "udp", "--results", str(tmp_path), "--run-id", "run",
                        *extra], capture_output=True, text=True, cwd=ROOT, timeout=300)
    return p, tmp_path / "run"


@pytest.mark.parametrize(("scenario", "extra", "buses"), [
    ("virtual_faults.toml", ("--insecure",), {"udp0"}),  # classic frames: E2E only
    ("fd_faults.toml", (), {"udp0"}),
    ("virtual_faults.toml", ("--insecure", "--gateway-channel", "udp1"), {"udp0", "udp1"}),
])
def test_lockstep_on_the_udp_tier_equals_the_offline_prediction(
        tmp_path: Path, scenario: str, extra: tuple[str, ...], buses: set[str]) -> None:
    p, run = launch(tmp_path, VALID / scenario, *extra)
    assert p.returncode == 0, p.stderr + p.stdout[-2000:]
    assert "udp_multicast in a private network namespace" not in p.stdout  # it was told
    metrics = json.loads((run / "metrics.json").read_text())
    assert max(metrics["relative_difference"].values()) <= 1e-9
    assert metrics["bus"]["pds"] == metrics["offline"]["pds"] > 0
    assert set(metrics["frames_per_tick"]) == buses
    for node in ("plant", "sensor", "controller", "injector"):  # CPU measured per node
        report = metrics[node if node != "controller" else "controller_node"]
        assert report["timing"]["cpu_per_tick_median_us"] > 0
        # no --rt, lockstep: the policy the kernel gave, recorded all the same
        assert report["scheduling"]["policy"] == "SCHED_OTHER"
        assert report["scheduling"]["refused"] == [] and report["scheduling"]["cpus"]
    assert (run / "bus.log").stat().st_size > 0 and (run / "run.png").exists()
    assert "max rel. diff" in p.stdout and "frames per tick" in p.stdout


def test_a_realtime_run_that_cannot_keep_time_exits_4_and_says_why(tmp_path: Path) -> None:
    p, run = launch(tmp_path, VALID / "realtime_strict.toml")
    assert p.returncode == 4, p.stderr + p.stdout[-2000:]
    (line,) = [ln for ln in p.stdout.splitlines() if ln.startswith("realtime verdict")]
    assert "did NOT keep time" in line and "lateness p99" in line
    timing = json.loads((run / "timing.json").read_text())
    assert len(timing["histograms"]) == 4 and (run / "timing.png").exists()
    plant = timing["histograms"]["plant tick lateness (after t0 + kT)"]
    assert sum(plant["counts"]) == timing["summaries"]["plant"]["events"] > 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["verdict"]["kept_time"] is False
    assert {c["name"] for c in metrics["verdict"]["checks"] if not c["ok"]} >= {"lateness p99"}
    assert "SYNC" in metrics["message_latency_ms"]  # per message, from bus.log
