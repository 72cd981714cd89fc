"""A node process refuses a bad scenario (2) and a bus it cannot open (3), saying why."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from nodes.launch import socketcan_state

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_bad_scenario_exits_2_naming_the_key() -> None:
    p = run("nodes.plant", "--scenario", "tests/data/scenarios/bad_controller.toml")
    assert p.returncode == 2 and "controller: must be one of" in p.stderr


def test_bad_bus_arguments_exit_3() -> None:
    p = run("nodes.controller", "--scenario", "scenarios/table2_a.toml", "--interface",
            "virtual", "--channel", "x", "--bus-kwargs", "{bad")
    assert p.returncode == 3 and "--bus-kwargs must be a JSON object" in p.stderr


@pytest.mark.skipif(socketcan_state("vcan0") != "no-socketcan", reason="this kernel has SocketCAN")
def test_no_socketcan_exits_3_and_points_to_the_vm() -> None:
    p = run("nodes.sensor", "--scenario", "scenarios/table2_a.toml", "--channel", "vcan0")
    assert p.returncode == 3
    assert "cannot open CAN bus socketcan:vcan0" in p.stderr and "vcan_vm.sh" in p.stderr


def test_launcher_refuses_a_bad_scenario_before_starting_anything(tmp_path: Path) -> None:
    p = run("nodes.launch", "--scenario", "tests/data/scenarios/delta_out_of_range.toml",
            "--results", str(tmp_path))
    assert p.returncode == 2 and "delivery_probability" in p.stderr
    assert not any(tmp_path.iterdir())  # no run directory, no process started
