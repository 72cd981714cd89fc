"""The attacks of docs/security.md against a run, on real SocketCAN and on the udp tier.

A foreign process (tests/attacker.py, no key) sends, beside a lockstep run of an
authenticated CAN FD scenario with faults: (a) random frames, (b) commands and samples with
a valid E2E CRC and counter but no key, (c) a replay of a bus log recorded in an earlier
run with the same key file, (e) 1- and 2-bit flips of genuine frames, (f) forged SYNC
(ahead; the next tick with the next E2E counter), barrier and status frames, (g) every
genuine *_TX frame re-sent at once under its *_RX identifier, (h) the controller
SIGSTOPped and its heartbeat replayed and forged.  Each run must equal the offline
prediction (no forged or replayed frame applied), the receivers must have refused what was
sent, and the alarm (exit 7) must say so.  (d) floods, beside a realtime run: the run
completes and the actuator is back in NORMAL after the flood.  `make run`'s own scenario
takes every lockstep attack at once.  Classic frames with ``--insecure`` (E2E only): the
2000 N and 83,886 N commands of issue 17 are refused by the actuator's rating, and a
stopped controller is lost however its heartbeat is kept up.

SocketCAN: native vcan0 when this kernel has it, else the launcher's vm tier in the
session's qemu VM (conftest.py: CI must have qemu).  The udp tier runs the same session
natively in a private network namespace.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from attack_session import LOCKSTEP_ATTACKS, REALTIME  # noqa: E402

from netsusp_core.scenario import load_scenario  # noqa: E402

SECURITY = ("BAD_MAC", "REPLAYED", "STALE")
EXIT_ATTACK, EXIT_LOST, EXIT_DIFFERS = 7, 5, 6  # netsusp_nodes.run.launch
#: Attacks whose every frame fails a MAC or the freshness: the alarm must be raised.  (Not
#: bitflip: most flipped frames fail E2E, as the network's own corruption does, and the
#: rest stay within what the network's faults explain; random frames seldom hit an ID.)
ALARMED = ("no_key", "replay", "control", "as_rx")

#: the flood runs' length (tests/data/scenarios_valid/fd_realtime_flood.toml) [ticks]
FLOOD_TICKS = load_scenario(REALTIME).n_ticks


def _session(out: Path, transport: str) -> dict:
    cmd = [sys.executable, str(ROOT / "tests" / "attack_session.py"), str(out),
           "--transport", transport]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=2800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def summary(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One run per attack on the udp tier (native speed)."""
    return _session(tmp_path_factory.mktemp("attacks-udp"), "udp")


@pytest.fixture(scope="module")
def socketcan(socketcan_runs: Path) -> dict:
    """On real SocketCAN: every lockstep attacker beside one run, both floods beside one,
    the heartbeat and the 2000 N command beside one each (tests/socketcan_session.py runs
    the attack session --combined)."""
    return json.loads((socketcan_runs / "attacks" / "summary.json").read_text())


def _rejected(run: dict, reasons: tuple[str, ...] | None = SECURITY) -> int:
    """Frames the run's nodes refused for ``reasons`` (None: for any reason)."""
    return sum(n for node in run["rejected"].values() if node
               for r, n in node.items() if reasons is None or r in reasons)


def _equal_to_offline(run: dict, clean: dict) -> None:
    assert max(run["rel_diff"].values()) <= 1e-9, run["rel_diff"]  # the applied force too
    assert run["failsafe_episodes"] == clean["failsafe_episodes"]


def test_the_clean_runs_equal_the_offline_prediction_without_an_alarm(summary: dict) -> None:
    for name in ("clean", "classic_clean"):
        clean = summary[name]
        assert clean["rc"] == 0, clean["stdout"]  # not 7: the network's faults raise no alarm
        assert max(clean["rel_diff"].values()) <= 1e-9
        assert _rejected(clean, ("BAD_MAC", "STALE")) == 0  # nothing foreign on the bus
        assert clean["security"]["alarm"] is False, clean["security"]


@pytest.mark.parametrize("kind", LOCKSTEP_ATTACKS)
def test_no_forged_or_replayed_frame_is_applied(summary: dict, kind: str) -> None:
    run, clean = summary[kind], summary["clean"]
    # the attacker was on the bus during the run: the nodes refused more than the clean
    # run's (the same seed: the same injected faults).  Not a count of frames sent: the
    # rate-limited kinds send in proportion to the run's wall time (bitflip sent 152 on
    # one run, 46 on a loaded machine).  Random frames mostly carry IDs no node reads,
    # so nothing is refused: there, frames sent while the run went.
    sent = sum(run["sent"].values())
    if kind == "random":
        assert sent > 1000, run["sent"]  # 500/s for the run's seconds (4,555 on a loaded run)
    else:
        assert sent > 0, run["sent"]
        assert _rejected(run, None) > _rejected(clean, None), (run["rejected"],
                                                               clean["rejected"])
    _equal_to_offline(run, clean)
    assert run["rc"] == (EXIT_ATTACK if run["security"]["alarm"] else 0), run["stdout"]


@pytest.mark.parametrize("kind", ALARMED)
def test_frames_without_the_key_fail_the_mac_and_raise_the_alarm(summary: dict,
                                                                 kind: str) -> None:
    run = summary[kind]
    assert _rejected(run, ("BAD_MAC",)) > 0
    assert run["security"]["alarm"] is True and run["rc"] == EXIT_ATTACK, run["stdout"]
    assert "SECURITY ALARM" in run["stdout"]


def test_make_runs_scenario_takes_every_attack_at_once(summary: dict) -> None:
    run = summary["default_all"]
    assert load_scenario(ROOT / "scenarios" / "table2_a.toml").frame_format == "fd"
    # every attacker sent (how many depends on how long the run lasts: bitflip, 50 frames/s,
    # sent 38 in a 2.2 s run; random, 418), none changed a figure, and the alarm went off
    for kind in LOCKSTEP_ATTACKS:
        assert run["sent"].get(kind, 0) > 0, (kind, run["sent"])
    assert max(run["rel_diff"].values()) <= 1e-9, run["rel_diff"]
    assert run["rc"] == EXIT_ATTACK and run["security"]["alarm"] is True, run["stdout"]


def test_a_stopped_controller_is_lost_whatever_its_heartbeat_says(summary: dict) -> None:
    for name in ("heartbeat", "heartbeat_classic"):
        run = summary[name]
        assert run["sent"].get("heartbeat", 0) > 10, (name, run["sent"])
        assert run["rc"] == EXIT_LOST, (name, run["stdout"])
        assert "node controller is" in run["stdout"], run["stdout"]
    # authenticated: the forged and replayed heartbeats are refused (the node falls silent);
    # classic (--insecure): they pass E2E, but a stopped process sends nothing
    refused = summary["heartbeat"]["security"]["events"]
    assert refused["BAD_MAC"]["0x703 NODE_STATUS_CONTROLLER"] > 0, refused
    assert refused["REPLAYED"]["0x703 NODE_STATUS_CONTROLLER"] > 0, refused
    assert "not its own" in summary["heartbeat_classic"]["stdout"]
    assert not summary["heartbeat_classic"]["security"]["events"]  # E2E only: none refused


@pytest.mark.parametrize("name", ["big_force_2000", "big_force_83886"])
def test_an_implausible_command_is_refused_and_the_actuator_recovers(summary: dict,
                                                                     name: str) -> None:
    run, clean = summary[name], summary["classic_clean"]
    rating = load_scenario(ROOT / "tests" / "data" / "scenarios_valid"
                           / "virtual_faults.toml").actuator.max_force_n
    # one forgery per SYNC it hears in its ticks (40): how many it hears depends on the load
    # (a full socket drops datagrams on the udp tier: 27 seen on a loaded machine); what it
    # sent must be refused, counted and raise the alarm, which the lines below check
    assert run["sent"].get("big_force", 0) > 0, run["sent"]
    assert run["implausible"] > 0 and run["max_abs_u"] <= rating, run
    assert run["security"]["events"].get("IMPLAUSIBLE"), run["security"]
    assert run["security"]["alarm"] is True and "plant" in run["security"]["raised_by"]
    assert run["interrupted"] is False and run["ticks"] == clean["ticks"]  # no abort
    assert run["failsafe_ticks"] > clean["failsafe_ticks"]  # the forgeries displace
    assert run["normal_at_end"], "the actuator is not back in NORMAL after the attack"
    # it displaced genuine commands, so the run differs from its prediction: exit 6 (which
    # comes before 7: the figures themselves are wrong) and says by how much
    assert run["rc"] == EXIT_DIFFERS, run["stdout"]


@pytest.mark.parametrize("kind", ["flood0", "flood_rx"])
def test_a_flood_leaves_a_run_that_completes_and_recovers(summary: dict, kind: str) -> None:
    run = summary[kind]
    assert run["rc"] in (0, 4, EXIT_ATTACK), run["stdout"]  # 4: did not keep time
    assert run["interrupted"] is False and run["ticks"] == FLOOD_TICKS
    assert run["normal_at_end"], "the actuator is not back in NORMAL after the flood"
    assert sum(run["sent"].values()) > 1000


@pytest.mark.vcan
def test_on_socketcan_every_attack_at_once_leaves_the_run_equal_to_offline(
        socketcan: dict) -> None:
    clean, run = socketcan["clean"], socketcan["lockstep_all"]
    assert clean["rc"] == 0 and max(clean["rel_diff"].values()) <= 1e-9, clean["stdout"]
    for kind in LOCKSTEP_ATTACKS:  # every attacker was on the bus
        assert run["sent"].get(kind, 0) > 20, (kind, run["sent"])
    _equal_to_offline(run, clean)
    assert _rejected(run, ("BAD_MAC",)) > 0
    assert run["rc"] == EXIT_ATTACK and run["security"]["alarm"] is True, run["stdout"]


@pytest.mark.vcan
def test_on_socketcan_a_stopped_controller_and_a_2000_n_command(socketcan: dict) -> None:
    beat, force = socketcan["heartbeat"], socketcan["big_force_2000"]
    assert beat["rc"] == EXIT_LOST and "node controller is" in beat["stdout"], beat["stdout"]
    refused = beat["security"]["events"]
    assert refused["BAD_MAC"]["0x703 NODE_STATUS_CONTROLLER"] > 0, refused
    assert force["implausible"] > 0 and force["security"]["alarm"] is True, force
    assert force["normal_at_end"] and force["rc"] == EXIT_DIFFERS, force["stdout"]


@pytest.mark.vcan
def test_on_socketcan_floods_leave_a_run_that_completes_and_recovers(socketcan: dict) -> None:
    run = socketcan["flood_all"]
    assert run["rc"] in (0, 4, EXIT_ATTACK), run["stdout"]
    assert run["interrupted"] is False and run["ticks"] == FLOOD_TICKS
    if run["rc"] != 4:  # 4: the VM did not keep time (said so); late commands at the end of
        # such a run are the emulation's, not the flood's (CI, 2026-12-18: 6,954 + 5,641
        # frames sent against 16,153 on a quieter machine)
        assert run["normal_at_end"], ("the actuator is not back in NORMAL after the floods",
                                      run["failsafe_at"][-40:], run["stdout"][-1500:])
    assert run["sent"].get("flood0", 0) > 1000 and run["sent"].get("flood_rx", 0) > 1000
