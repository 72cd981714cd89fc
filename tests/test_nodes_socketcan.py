"""End to end on real SocketCAN: four processes, lockstep and realtime, candump beside.

The runs: a lockstep run of e2e_lockstep.toml (faults of every kind, an outage) on two
buses with the injector as gateway and candump on vcan0; the attack session's clean run
(CAN FD) and its flood run (realtime).

Native vcan0 when this kernel has it; else the launcher's vm tier, the nodes inside the
session's qemu VM (fixtures ``socketcan_tier`` and ``vm`` of conftest.py; this project's
machines: the kernel is built without CAN).  In CI the test must run: a missing qemu is a
failure there, a skip elsewhere.  The runs are made once for the session, by
tests/socketcan_session.py (fixture ``socketcan_runs``); the CAN FD run is the attack
session's clean run (fd_faults.toml with the rig's key file).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import can
import numpy as np
import pytest

from netsusp_core.protocol import Codec
from netsusp_core.scenario import load_scenario

pytestmark = pytest.mark.vcan
ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "scenarios_valid"


@pytest.fixture(scope="module")
def session(socketcan_runs: Path) -> Path:
    return socketcan_runs


def _summary(out: Path) -> dict:
    return json.loads((out / "session.json").read_text())


def test_lockstep_run_equals_offline_and_exits_cleanly(session: Path) -> None:
    s = _summary(session)
    assert s["lockstep"]["rc"] == 0, s["lockstep"]["stderr"]
    m = json.loads((session / "lockstep" / "metrics.json").read_text())
    assert m["schema"] == 2 and m["plant"]["ticks"] == 300
    for key, rel in m["relative_difference"].items():
        assert rel < 1e-9, (key, rel)
    # PDS as the receiving nodes counted it (buffer holds), equal to the offline engine's.
    holds = m["controller_node"]["buffer1"]["holds"] + m["plant"]["buffer2"]["holds"]
    assert holds == m["bus"]["pds"] == m["offline"]["pds"] > 0
    assert not s["leftover_processes"], s["leftover_processes"]


def test_bus_log_frame_counts_agree_with_fault_stats(session: Path) -> None:
    codec = Codec()
    log = (session / "lockstep" / "bus.log").read_text().splitlines()
    ids = [int(ln.split()[2].split("#")[0], 16) for ln in log if ln.startswith("(")]
    inj = json.loads((session / "lockstep" / "metrics.json").read_text())["injector"]["channels"]
    for ch, names in (
        ("sensor_to_controller", ("SENSOR_STATE_A", "SENSOR_STATE_B", "ROAD")),
        ("controller_to_actuator", ("ACTUATOR_CMD",)),
    ):
        tx = sum(ids.count(codec.frame_id(f"{n}_TX")) for n in names)
        rx = sum(ids.count(codec.frame_id(f"{n}_RX")) for n in names)
        c = inj[ch]
        assert tx == c["seen"] == 300 * len(names)
        assert rx == tx - c["dropped"] + c["duplicated"]
    # The last FAULT_STATS frames on the bus carry the same totals.
    fault_id = codec.frame_id("FAULT_STATS")
    last = {}
    for msg in can.LogReader(str(session / "lockstep" / "bus.log")):
        if msg.arbitration_id == fault_id:
            rec = codec.decode(msg, check=False).record
            last[int(rec.channel)] = rec
    for i, ch in enumerate(("sensor_to_controller", "controller_to_actuator")):
        assert last[i].dropped == inj[ch]["dropped"]
        assert last[i].duplicated == inj[ch]["duplicated"]
        assert last[i].corrupted == inj[ch]["corrupted"]


def test_candump_sees_frames_and_cantools_decodes_them(session: Path) -> None:
    s = _summary(session)
    assert s["candump"], "candump (can-utils) missing in the SocketCAN environment"
    assert s["cantools_decode_rc"] == 0
    text = (session / "candump_decoded.txt").read_text()
    ticks = [int(t) for t in re.findall(r"SYNC\([^)]*?TICK: (\d+) tick", text)]
    assert ticks[:3] == [0, 1, 2] and max(ticks) == 299
    assert "SENSOR_STATE_A_TX(" in text and "ACTUATOR_CMD_RX(" in text


def test_realtime_smoke_run_reports_jitter_and_misses(session: Path) -> None:
    """The realtime run is the attack session's flood run (floods from 3 s to 9 s)."""
    run = json.loads((session / "attacks" / "summary.json").read_text())["flood_all"]
    m = json.loads((session / "attacks" / "flood_all" / "metrics.json").read_text())
    # Whether it kept time is the machine's business (tight under emulation); the exit
    # status must say what the verdict says.
    assert run["rc"] == (0 if m["verdict"]["kept_time"] else 4), run["stdout"]
    assert (session / "attacks" / "flood_all" / "timing.png").exists()
    t = m["plant"]["timing"]
    # one gate per tick: tests/data/scenarios_valid/fd_realtime_flood.toml's (16 s at 0.1 s)
    assert t["events"] == load_scenario(DATA / "fd_realtime_flood.toml").n_ticks
    assert np.isfinite(t["lateness_p99_ms"]) and "deadline_misses" in t
    assert "deadline_misses" in m["controller_node"]["timing"]
    assert np.isfinite(m["bus"]["j"])


def test_two_buses_with_the_injector_as_gateway(session: Path) -> None:
    """The lockstep run: the controller on vcan1, the other nodes on vcan0."""
    s = _summary(session)
    assert s["lockstep"]["rc"] == 0, s["lockstep"]["stderr"]
    m = json.loads((session / "lockstep" / "metrics.json").read_text())
    for key, rel in m["relative_difference"].items():
        assert rel < 1e-9, (key, rel)
    codec = Codec()
    channels: dict[str, set[int]] = {}
    for msg in can.LogReader(str(session / "lockstep" / "bus.log")):
        channels.setdefault(msg.channel, set()).add(msg.arbitration_id)
    assert set(channels) == {"vcan0", "vcan1"}
    # The sensor's frames reach the controller's bus only through the injector.
    assert codec.frame_id("SENSOR_STATE_A_TX") in channels["vcan0"]
    assert codec.frame_id("SENSOR_STATE_A_RX") in channels["vcan1"]
    assert codec.frame_id("SENSOR_STATE_A_TX") not in channels["vcan1"]
    assert codec.frame_id("ACTUATOR_CMD_TX") in channels["vcan1"]
    assert codec.frame_id("ACTUATOR_CMD_RX") in channels["vcan0"]


def test_can_fd_frames_on_vcan_equal_the_offline_prediction(session: Path) -> None:
    clean = json.loads((session / "attacks" / "summary.json").read_text())["clean"]
    assert clean["rc"] == 0, clean["stdout"]
    m = json.loads((session / "attacks" / "clean" / "metrics.json").read_text())
    for key, rel in m["relative_difference"].items():
        assert rel < 1e-9, (key, rel)
    frames = list(can.LogReader(str(session / "attacks" / "clean" / "bus.log")))
    codec = Codec(ROOT / "dbc" / "netsusp_fd.dbc")
    sample = codec.frame_id("SENSOR_SAMPLE_TX")
    length = codec.spec.message("SENSOR_SAMPLE_TX").length  # the DBC's: PDU + SecOC trailer
    fd = [f for f in frames if f.arbitration_id == sample]
    assert length > 8 and fd and all(
        f.is_fd and f.bitrate_switch and f.dlc == length for f in fd)


def test_setup_vcan_tells_an_ordinary_user_to_use_sudo(session: Path) -> None:
    denied = _summary(session).get("setup_vcan_unprivileged")
    if denied is None:
        pytest.skip("setpriv is not installed in the SocketCAN environment")
    assert denied["rc"] == 1
    (line,) = denied["stderr"].strip().splitlines()
    assert "needs root" in line and "sudo" in line and "vcan7" in line
