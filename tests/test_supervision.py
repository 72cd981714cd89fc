"""Supervision and signals: the launcher notices a dead or hung node, says which, and
ends cleanly; SIGINT, SIGTERM and SIGKILL lose nothing that was recorded.

The first tests drive :func:`netsusp_nodes.run.supervise.watch` with real child processes
and heartbeats fed by hand; the others run the four nodes on the udp tier and stop,
freeze or kill them mid-run, as an engineer would.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    NodeId,
    NodeState,
    NodeStatus,
    SamplePart,
)
from netsusp_core.scenario import load_scenario
from netsusp_nodes.run import supervise
from netsusp_nodes.watch import buslog

ROOT = Path(__file__).resolve().parent.parent
LONG = ROOT / "tests" / "data" / "scenarios_valid" / "long_faults.toml"
TABLE2_A = load_scenario(ROOT / "scenarios" / "table2_a.toml")  # the fixture's run


def _child(code: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", code])


class Beats:
    """Heartbeats of chosen nodes into a Progress, every 50 ms, from a thread."""

    def __init__(self, progress: supervise.Progress, nodes: set[NodeId]) -> None:
        # the run's frame format (table2_a: CAN FD, unauthenticated here: no keys given)
        self.progress, self.nodes, self.codec = progress, nodes, Codec(TABLE2_A.dbc_path)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        tick = 0
        while not self.stop.wait(0.05):
            tick += 1
            for node in list(self.nodes):
                (frame,) = self.codec.encode(NodeStatus(node, NodeState.RUNNING, tick, 0, 0, 0))
                self.progress.on_message_received(frame)

    def __enter__(self) -> Beats:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()


@pytest.fixture
def progress() -> supervise.Progress:
    return supervise.Progress(TABLE2_A)


@pytest.fixture
def procs() -> Iterator[dict[str, subprocess.Popen[bytes]]]:
    out: dict[str, subprocess.Popen[bytes]] = {}
    yield out
    for p in out.values():
        if p.poll() is None:
            p.kill()
            p.wait()


def test_a_node_that_exits_with_an_error_is_named_with_its_status(progress, procs) -> None:
    procs.update(sensor=_child("import time; time.sleep(30)"),
                 controller=_child("raise SystemExit(3)"))
    outcome = supervise.watch(procs, progress, lambda: False, io.StringIO())
    assert outcome.kind == "failed" and outcome.node == "controller"
    assert "exited with status 3" in outcome.why


def test_a_node_killed_by_a_signal_is_lost(progress, procs) -> None:
    procs.update(sensor=_child("import os, signal; os.kill(os.getpid(), signal.SIGKILL)"),
                 plant=_child("import time; time.sleep(30)"))
    outcome = supervise.watch(procs, progress, lambda: False, io.StringIO())
    assert outcome.kind == "lost" and "died of SIGKILL" in outcome.why


def test_a_silent_node_is_lost_within_the_heartbeat_timeout(progress, procs) -> None:
    for name in ("sensor", "controller"):
        procs[name] = _child("import time; time.sleep(30)")
    with Beats(progress, {NodeId.SENSOR, NodeId.CONTROLLER}) as beats:
        time.sleep(0.3)
        beats.nodes.discard(NodeId.CONTROLLER)  # as SIGSTOP does: alive, silent
        t0 = time.monotonic()
        outcome = supervise.watch(procs, progress, lambda: False, io.StringIO(),
                                  heartbeat_timeout_s=0.4)
        waited = time.monotonic() - t0
    assert outcome.kind == "lost" and outcome.node == "controller"
    assert "alive but silent" in outcome.why and "last tick" in outcome.why
    assert waited < 5.0  # noticed (0.4 s limit); generous for a busy machine


def test_a_stopped_node_heard_on_the_bus_is_lost_all_the_same(progress, procs) -> None:
    """The issue-17 attack: the controller SIGSTOPped, its heartbeats sent by another
    process (here: the test's thread, as a forger with E2E only would).  A stopped process
    sends nothing, so the launcher believes the process table, not the bus."""
    procs["controller"] = _child("import time; time.sleep(30)")
    with Beats(progress, {NodeId.CONTROLLER}):
        time.sleep(0.3)
        os.kill(procs["controller"].pid, signal.SIGSTOP)
        outcome = supervise.watch(procs, progress, lambda: False, io.StringIO(),
                                  heartbeat_timeout_s=0.4)
        silent = progress.silent_for("controller")
    assert outcome.kind == "lost" and outcome.node == "controller", outcome
    assert "is stopped" in outcome.why and "not its own" in outcome.why
    assert silent < 0.4  # it was heard all along: the bus alone would not have told


def test_a_restarted_node_is_watched_again(progress, procs) -> None:
    procs.update(sensor=_child("raise SystemExit(1)"), plant=_child("import time; time.sleep(1)"))
    replaced = []

    def restart(lost: supervise.Outcome) -> subprocess.Popen[bytes] | None:
        replaced.append(lost.node)
        return _child("pass") if len(replaced) == 1 else None

    outcome = supervise.watch(procs, progress, lambda: False, io.StringIO(), restart=restart)
    assert replaced == ["sensor"] and outcome.kind == "done"


def test_interrupted_is_reported_as_such(progress, procs) -> None:
    procs["sensor"] = _child("import time; time.sleep(30)")
    assert supervise.watch(procs, progress, lambda: True, io.StringIO()).kind == "interrupted"


# -- the four nodes on the udp tier ------------------------------------------------------

def _start(tmp_path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(LONG), "--transport",
         "udp", "--results", str(tmp_path), "--run-id", "run"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def _wait_for_ticks(run: Path, launcher: subprocess.Popen[str], frames: int = 2000) -> None:
    """Until the recorder has logged ``frames`` frames (the loop is ticking)."""
    log = run / "bus.log"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and launcher.poll() is None:
        if log.exists() and log.stat().st_size > frames * 45:  # ~45 bytes a line
            return
        time.sleep(0.1)
    raise AssertionError(f"the run did not start ticking: {launcher.poll()}")


def _node_pids(run: Path) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if b"netsusp_nodes." in cmd and str(run).encode() in cmd:
                out.append(int(entry.name))
    return out


def _whole_lines(path: Path) -> list[can.Message]:
    text = path.read_text()
    assert text.endswith("\n")  # the last line is whole
    with can.LogReader(str(path)) as reader:
        return list(reader)


def test_sigint_stops_every_node_and_writes_the_partial_run(tmp_path: Path) -> None:
    launcher, run = _start(tmp_path), tmp_path / "run"
    _wait_for_ticks(run, launcher)
    launcher.send_signal(signal.SIGINT)
    out, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 130, err
    assert "Traceback" not in out + err
    metrics = json.loads((run / "metrics.json").read_text())
    n = load_scenario(LONG).n_ticks
    assert metrics["interrupted"] is True and 0 < metrics["ticks_done"] < n
    assert metrics["plant"]["interrupted"] is True
    # the partial run still equals the offline prediction over the ticks it did; the PDS
    # within a tick or two (the controller and the plant stop at their own ticks)
    rel = metrics["relative_difference"]
    assert max(v for k, v in rel.items() if k != "pds") <= 1e-9, rel
    assert abs(metrics["bus"]["pds"] - metrics["offline"]["pds"]) <= 2
    frames = _whole_lines(run / "bus.log")
    assert len(frames) > 1000
    assert not _node_pids(run)
    assert f"partial run: {metrics['ticks_done']} of {n} ticks" in out


def test_a_frozen_controller_ends_the_run_with_exit_5(tmp_path: Path) -> None:
    launcher, run = _start(tmp_path), tmp_path / "run"
    _wait_for_ticks(run, launcher)
    (pid,) = [p for p in _node_pids(run)
              if b"netsusp_nodes.controller" in Path(f"/proc/{p}/cmdline").read_bytes()]
    os.kill(pid, signal.SIGSTOP)
    try:
        out, err = launcher.communicate(timeout=60)
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    assert launcher.returncode == 5, err + out[-2000:]
    assert "node controller is alive but silent" in out + err
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["controller_node"] is None
    assert not _node_pids(run)


def test_the_nodes_die_with_a_killed_launcher(tmp_path: Path) -> None:
    launcher, run = _start(tmp_path), tmp_path / "run"
    _wait_for_ticks(run, launcher)
    launcher.kill()  # SIGKILL: no handler runs; the parent-death signal does the rest
    launcher.communicate(timeout=30)
    deadline = time.monotonic() + 30
    while _node_pids(run) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _node_pids(run)
    assert len(_whole_lines(run / "bus.log")) > 1000  # flushed as it went


def test_a_killed_controller_is_restarted_and_rejoins_while_the_actuator_is_fail_safe(
        tmp_path: Path) -> None:
    scenario = ROOT / "tests" / "data" / "scenarios_valid" / "realtime_restart.toml"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(scenario),
         "--transport", "udp", "--results", str(tmp_path), "--run-id", "run", "--restart"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    run = tmp_path / "run"
    _wait_for_ticks(run, launcher, frames=50 * 15)  # ~50 ticks of 15 frames: 5 s in
    (pid,) = [p for p in _node_pids(run)
              if b"netsusp_nodes.controller" in Path(f"/proc/{p}/cmdline").read_bytes()]
    os.kill(pid, signal.SIGKILL)
    out, err = launcher.communicate(timeout=120)
    assert launcher.returncode in (0, 4), err + out[-2000:]  # 4: the restart cost time
    assert "restarting controller" in out and "restarted controller at plant tick" in out
    (restart,) = json.loads((run / "launch.json").read_text())["restarts"]
    assert restart["node"] == "controller" and "died of SIGKILL" in restart["why"]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["interrupted"] is False
    assert metrics["controller_node"]["joined_at_tick"] > 0  # it rejoined a running loop
    # no command before a sample: the restarted controller's first valid command, stamped
    # k, comes after the sample stamped k - m_sc reached it (the injector's RX frames in
    # bus.log).  Whether it had to send invalid ones first (silent_ticks > 0, which this test
    # asked until CI of f50f76b saw 0) depends on when the delayed samples come: sample
    # J - 2 may reach it after it opened its bus and before its first gate.
    sc = load_scenario(scenario, design=False)
    joined, m_sc = metrics["controller_node"]["joined_at_tick"], sc.m_sc
    codec = buslog.run_codec(sc, str(run / "run.keys.json"))  # the run's DBC and keys
    seen: set[int] = set()
    first_valid = None
    for frame in buslog.read(run / "bus.log"):
        r = codec.decode(frame, check=False)
        if isinstance(r.record, SamplePart) and r.message and r.message.endswith("_RX"):
            seen.add(r.record.stamp)
        elif (isinstance(r.record, ActuatorCommand) and r.message == "ACTUATOR_CMD_TX"
              and r.record.stamp >= joined and r.record.valid):
            first_valid = r.record.stamp
            break
    assert first_valid is not None and first_valid - m_sc in seen, (first_valid, joined)
    assert metrics["plant"]["failsafe_episodes"] >= 1  # the actuator went passive meanwhile
