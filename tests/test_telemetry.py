"""MQTT telemetry (nodes/watch/telemetry.py, docs/telemetry.md) against a real mosquitto.

The per-tick records are checked against bus.log decoded by cantools directly (not our
codec), with the buffers' rule re-derived here from docs/nodes.md: a packet stamped s is
used at tick s + m if it arrived by then, else the last one used is held; an ``*_RX``
frame is genuine when its bytes equal a frame of its ``*_TX`` twin (the injector forwards
unchanged, and corrupts by flipping a bit).  The applied force and the actuator's
freshness are checked against the plant's own timeseries.csv, the holds against the
receiving nodes' buffer counts in metrics.json.
"""

from __future__ import annotations

import asyncio
import csv
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiomqtt
import can
import cantools
import numpy as np
import pytest

from netsusp_core.errors import NetsuspError
from netsusp_core.protocol import ActuatorCommand, Codec, load_spec
from netsusp_core.scenario import Scenario, load_scenario
from netsusp_nodes.watch import buslog
from netsusp_nodes.watch.follow import FollowLogBus
from netsusp_nodes.watch.telemetry import MqttPublisher, Publication, TelemetryState, parse_broker

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "telemetry"
VALID = ROOT / "tests" / "data" / "scenarios_valid"
MOSQUITTO = Path("/usr/sbin/mosquitto")
RECORDED = {"classic": VALID / "virtual_faults.toml", "fd": VALID / "fd_faults.toml"}


# -- the broker ------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Broker:
    """mosquitto on a loopback port; stop() kills it (SIGKILL: a broker that vanishes)."""

    def __init__(self, port: int, log: Path) -> None:
        self.port, self.log = port, log
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen([str(MOSQUITTO), "-p", str(self.port)], stdout=out,
                                         stderr=subprocess.STDOUT)
        for _ in range(200):  # until it accepts connections
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.1).close()
                return
            except OSError:
                time.sleep(0.02)
        raise RuntimeError(f"mosquitto did not listen on {self.port}: {self.log.read_text()}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    if not MOSQUITTO.exists():
        pytest.skip("no /usr/sbin/mosquitto (Debian's mosquitto package; "
                    "scripts/ci_install.sh installs it)")
    b = Broker(_free_port(), tmp_path / "mosquitto.log")
    b.start()
    try:
        yield b
    finally:
        b.kill()


class Subscriber:
    """An aiomqtt subscriber to netsusp/# in a thread of its own, collecting messages."""

    def __init__(self, port: int, until: str = "summary", timeout_s: float = 120.0) -> None:
        self.port, self.until, self.timeout_s = port, until, timeout_s
        self.messages: list[tuple[str, Any, bool]] = []
        self.ready = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.thread.start()
        assert self.ready.wait(20), "the subscriber did not connect"

    async def _main(self) -> None:
        async with aiomqtt.Client("127.0.0.1", self.port) as client:
            await client.subscribe("netsusp/#", qos=1)
            self.ready.set()
            try:
                async with asyncio.timeout(self.timeout_s):
                    async for m in client.messages:
                        assert isinstance(m.payload, bytes)
                        self.messages.append((str(m.topic), json.loads(m.payload), m.retain))
                        if str(m.topic).endswith("/" + self.until):
                            return
            except (TimeoutError, aiomqtt.MqttError):
                return

    def join(self) -> list[tuple[str, Any, bool]]:
        self.thread.join(self.timeout_s + 5)
        return self.messages

    def payloads(self, suffix: str) -> list[Any]:
        return [p for t, p, _ in self.messages if t.split("/", 2)[2] == suffix]


# -- what bus.log says, by cantools ----------------------------------------------------------
def _unhopped(scenario: Scenario, name: str, data: bytes) -> bytes:
    """The frame without its hop tag: the injector re-signs SECOC_HOP_MAC as its own when it
    forwards (docs/security.md), so an RX frame is its TX twin but for those 4 bytes."""
    spec = load_spec(scenario.dbc_path).messages.get(name)
    s = None if spec is None else spec.secoc
    if s is None or not s.has_hop_mac:
        return data
    return data[:s.hop_mac_byte] + bytes(4) + data[s.hop_mac_byte + 4:]


def expected_ticks(log: Path, scenario: Scenario) -> list[dict[str, Any]]:
    """Per tick k, from bus.log decoded by cantools: x and v of PLANT_TRUTH(k); the stamps
    buffers 1 and 2 used at k, whether they were fresh, and the force of that command."""
    db = cantools.database.load_file(str(scenario.dbc_path))
    name_of = {m.frame_id: m.name for m in db.messages}
    system = scenario.system()
    frames = _frames(log)
    tx = defaultdict(set)
    for f in frames:
        name = name_of.get(f.arbitration_id, "")
        if name.endswith("_TX"):
            tx[name].add(_unhopped(scenario, name, bytes(f.data)))
    sensor_rx = {n for n in name_of.values() if n.endswith("_RX") and "ACTUATOR" not in n}
    truth: dict[int, dict[str, float]] = defaultdict(dict)
    parts: dict[int, set[str]] = defaultdict(set)
    sample_at: dict[int, int] = {}  # stamp -> window its sample was complete in
    command_at: dict[int, tuple[int, float]] = {}  # stamp -> (window, force)
    window = -1
    for f in frames:
        name = name_of.get(f.arbitration_id)
        if name is None:
            continue
        genuine = not name.endswith("_RX") or _unhopped(scenario, name, bytes(f.data)) in tx[
            name[:-3] + "_TX"]
        if not genuine:
            continue
        sig = db.decode_message(f.arbitration_id, f.data, decode_choices=False)
        if name == "SYNC":
            window = int(sig["TICK"])
        elif name.startswith("PLANT_TRUTH"):
            truth[int(sig["STAMP"])].update(sig)
        elif name in sensor_rx:
            s = int(sig["STAMP"])
            parts[s].add(name)
            if parts[s] == sensor_rx:
                sample_at.setdefault(s, window)
        elif name == "ACTUATOR_CMD_RX" and sig["COMMAND_VALID"] == 1:
            command_at.setdefault(int(sig["STAMP"]), (window, float(sig["FORCE"])))
    out = []
    used: dict[str, int | None] = {"sc": None, "ca": None}
    for k in range(scenario.n_ticks):
        fresh = {}
        for ch, m, arrived in (("sc", system.m_sc, sample_at),
                               ("ca", system.m_ca, {s: w for s, (w, _) in command_at.items()})):
            fresh[ch] = k >= m and (k - m) in arrived and arrived[k - m] <= k
            if fresh[ch]:
                used[ch] = k - m
        t = truth[k]
        out.append({
            "k": k,
            "x": {"susp_defl_m": t["X1_SUSP_DEFL"], "tyre_defl_m": t["X2_TYRE_DEFL"],
                  "sprung_vel_m_s": t["X3_SPRUNG_VEL"], "unsprung_vel_m_s": t["X4_UNSPRUNG_VEL"]},
            "road_vel_m_s": t["ROAD_VEL"],
            "stamps": {"sensor_to_controller": used["sc"], "controller_to_actuator": used["ca"]},
            "delivered": {"sensor_to_controller": fresh["sc"],
                          "controller_to_actuator": fresh["ca"]},
            "force_N": None if used["ca"] is None else command_at[used["ca"]][1]})
    return out


def _altered_rx_frames(log: Path, scenario: Scenario) -> int:
    """RX frames whose bytes equal no frame of their TX twin."""
    db = cantools.database.load_file(str(scenario.dbc_path))
    name_of = {m.frame_id: m.name for m in db.messages}
    frames = [(n := name_of.get(f.arbitration_id, ""), _unhopped(scenario, n, bytes(f.data)))
              for f in _frames(log)]
    tx = {(n, d) for n, d in frames if n.endswith("_TX")}
    return sum(n.endswith("_RX") and (n[:-3] + "_TX", d) not in tx for n, d in frames)


def _said_states(log: Path, scenario: Scenario, node: str) -> list[tuple[str, str | None]]:
    """The (state, fail-safe reason) changes of NODE_STATUS_<node>, by the DBC's tables."""
    db = cantools.database.load_file(str(scenario.dbc_path))
    msg = db.get_message_by_name(f"NODE_STATUS_{node.upper()}")
    states = {0: "starting", 1: "running", 2: "degraded", 3: "failsafe"}
    reasons = {0: None, 1: "no_command", 2: "sensor_hold", 3: "recovering", 4: "peer_lost"}
    out: list[tuple[str, str | None]] = []
    for f in _frames(log):
        if f.arbitration_id == msg.frame_id:
            sig = msg.decode(f.data, decode_choices=False)
            now = (states[int(sig["STATE"])], reasons[int(sig["FAILSAFE_REASON"])])
            if not out or out[-1] != now:
                out.append(now)
    return out


def check_ticks(ticks: list[dict[str, Any]], log: Path, scenario: Scenario) -> None:
    """Every tick, once, in order, equal to bus.log as cantools reads it."""
    assert [t["k"] for t in ticks] == list(range(scenario.n_ticks))
    for got, want in zip(ticks, expected_ticks(log, scenario), strict=True):
        assert {k: got[k] for k in want} == want, got["k"]


def _timeseries(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _feed(scenario: Scenario, frames: list[can.Message], keys: Path | None = None
          ) -> list[Publication]:
    """The aggregator's publications for ``frames``, the end included."""
    state = TelemetryState(scenario, keys=str(keys) if keys else None)
    pubs: list[Publication] = []
    for msg in frames:
        pubs += state.on_frame(msg)
    return pubs + state.finish()


def _frames(log: Path) -> list[can.Message]:
    return buslog.read(log)


# -- the aggregator on recorded runs -------------------------------------------------------
@pytest.mark.parametrize("kind", ["classic", "fd"])
def test_the_aggregator_gives_every_tick_as_bus_log_and_the_plant_say(kind: str) -> None:
    scenario, folder = load_scenario(RECORDED[kind]), DATA / kind
    keys = folder / "run.keys.json" if kind == "fd" else None
    pubs = _feed(scenario, _frames(folder / "bus.log"), keys)
    ticks = [p.payload for p in pubs if p.topic == "tick"]
    check_ticks(ticks, folder / "bus.log", scenario)
    assert all(p.qos == 0 and not p.retain for p in pubs if p.topic in ("tick", "metrics"))
    assert all(p.qos == 1 for p in pubs if p.topic.startswith(("status/", "faults")))
    # the force the actuator applied (watchdog gain included) and its freshness: the
    # plant's own record of the run
    plant = _timeseries(folder / "timeseries.csv")
    np.testing.assert_allclose([t["u_applied_N"] for t in ticks], plant["u_applied_n"],
                               rtol=1e-8, atol=1e-9)
    assert [t["delivered"]["controller_to_actuator"] for t in ticks] == (
        plant["ca_fresh"].astype(bool).tolist())
    modes = {"normal": 0, "failsafe": 1, "recovering": 2}
    assert [modes[t["actuator_mode"]] for t in ticks] == plant["actuator_mode"].tolist()
    run = json.loads((folder / "metrics.json").read_text())
    final = [p.payload for p in pubs if p.topic == "metrics"][-1]
    assert final["ticks_total"] == scenario.n_ticks and final["done"]
    # holds: the receiving nodes' own counts (their share of the PDS)
    assert final["holds"] == {"sensor_to_controller": run["controller_node"]["buffer1"]["holds"],
                              "controller_to_actuator": run["plant"]["buffer2"]["holds"]}
    assert sum(final["holds"].values()) == run["bus"]["pds"]
    # RMS over the wire's values: u exactly, SD and TD within the DBC's half LSB, SMA
    # within what that half LSB makes of C x
    assert final["rms"]["u_N"] == pytest.approx(run["bus"]["u_rms"], rel=1e-9)
    half_lsb = np.array([0.5e-5, 0.5e-5, 0.5e-4, 0.5e-4])
    c = scenario.system().plant.C
    for key, name, row in (("sma_m_s2", "sma", 0), ("sd_m", "sd", 1), ("td_m", "td", 2)):
        assert abs(final["rms"][key] - run["bus"][name]) <= np.abs(c[row]) @ half_lsb
    assert final["passive_rms"]["sma_m_s2"] > 0 and final["latency_ms"] is None  # lockstep
    # what the injector says it did (its report), as its last FAULT_STATS frames said
    faults = [p.payload for p in pubs if p.topic == "faults"][-1]["channels"]
    for channel, counters in faults.items():
        reported = run["injector"]["channels"][channel]
        assert {k: reported[k] for k in counters} == counters
    # every frame the injector corrupted (an RX frame unlike any of its TX twin's) was
    # rejected, and no genuine one: a duplicate's second copy, in CAN FD, is REPLAYED
    rejected = final["rejected"]
    altered = _altered_rx_frames(folder / "bus.log", scenario)
    assert altered > 0
    assert rejected.get("E2E_ERROR", 0) + rejected.get("BAD_MAC", 0) == altered
    assert set(rejected) <= {"E2E_ERROR", "BAD_MAC", "REPLAYED"}
    statuses = {p.topic: p.payload for p in pubs if p.topic.startswith("status/")}
    assert set(statuses) == {f"status/{n}" for n in ("plant", "sensor", "controller", "injector")}
    assert all(s["state"] == "done" for s in statuses.values())
    # each node's states in the order its NODE_STATUS frames said them (cantools), then done
    for node in ("plant", "sensor", "controller", "injector"):
        said = [(s["state"], s["failsafe_reason"]) for s in (
            p.payload for p in pubs if p.topic == f"status/{node}")]
        changes = [c for i, c in enumerate(said) if i == 0 or said[i - 1] != c]
        assert changes == _said_states(folder / "bus.log", scenario, node) + [("done", None)]
    assert run["plant"]["failsafe_episodes"] > 0  # seen in the ticks' actuator_mode above


def test_a_realtime_run_replayed_at_the_nodes_gates() -> None:
    """Realtime: the replay's releases as the recorder stamped them (buffer 2 at SYNC(k),
    buffer 1 at the controller's ACTUATOR_CMD_TX(k); near-ties can fall either side):
    close to what the nodes did, not equal (tests/test_replay.py says how close)."""
    scenario, folder = load_scenario(ROOT / "scenarios" / "realtime_10ms.toml"), DATA / "realtime"
    pubs = _feed(scenario, _frames(folder / "bus.log"))
    ticks = [p.payload for p in pubs if p.topic == "tick"]
    assert [t["k"] for t in ticks] == list(range(scenario.n_ticks))
    plant = _timeseries(folder / "timeseries.csv")
    fresh = [t["delivered"]["controller_to_actuator"] for t in ticks]
    assert np.mean(np.array(fresh) == plant["ca_fresh"].astype(bool)) >= 0.95
    run = json.loads((folder / "metrics.json").read_text())
    final = [p.payload for p in pubs if p.topic == "metrics"][-1]
    assert final["rms"]["u_N"] == pytest.approx(run["bus"]["u_rms"], rel=0.02)
    # the holds, within a few near-ties of the nodes' (25 and 39 against 24 and 40;
    # released at the window's end instead, as in lockstep: 16 and 13)
    assert abs(final["holds"]["sensor_to_controller"] - run["controller_node"]["buffer1"][
        "holds"]) <= 5
    assert abs(final["holds"]["controller_to_actuator"] - run["plant"]["buffer2"]["holds"]) <= 5
    # PLANT_TRUTH(k) -> ACTUATOR_CMD_RX(k) from the recorder's stamps against the plant's
    # own measurement (its receive stamps): the same latency, two clocks' views of it
    latency, own = final["latency_ms"], run["plant"]["truth_to_command_ms"]
    assert latency["count"] >= 0.95 * own["count"]
    assert latency["p50"] == pytest.approx(own["median"], rel=0.2)


def test_a_frame_with_a_bad_mac_is_counted_and_never_shown() -> None:
    """A command with a correct E2E header but no valid MAC (encoded without the keys):
    with the run's keys it is BAD_MAC, the ticks are those of the genuine frames."""
    scenario, folder = load_scenario(RECORDED["fd"]), DATA / "fd"
    codec = Codec(scenario.dbc_path)  # no keys: the trailer is zeros
    forged = codec.encode(ActuatorCommand(60, 9999.0))[0]
    forged.arbitration_id = codec.frame_id("ACTUATOR_CMD_RX")
    log = folder / "bus.log"
    frames = _frames(log)
    sync60 = next(i for i, f in enumerate(frames) if f.arbitration_id == codec.frame_id("SYNC")
                  and getattr(codec.decode(f, check=False).record, "tick", None) == 60)
    forged.timestamp = frames[sync60].timestamp
    frames.insert(sync60 + 1, forged)
    pubs = _feed(scenario, frames, folder / "run.keys.json")
    check_ticks([p.payload for p in pubs if p.topic == "tick"], log, scenario)
    final = [p.payload for p in pubs if p.topic == "metrics"][-1]
    assert final["rejected"].get("BAD_MAC") == 1
    assert final["authenticated_frames"] > 0
    # without the keys nothing is verified: the forgery passes E2E unnoticed
    blind = [p.payload for p in _feed(scenario, frames) if p.topic == "metrics"][-1]
    assert blind["authenticated_frames"] is None and "BAD_MAC" not in blind["rejected"]


def test_parse_broker() -> None:
    assert parse_broker("localhost") == ("localhost", 1883)
    assert parse_broker("10.0.0.2:1884") == ("10.0.0.2", 1884)
    assert parse_broker("[::1]:1885") == ("::1", 1885)
    for bad in ("host:x", "host:0", "host:70000"):
        with pytest.raises(NetsuspError, match="port"):
            parse_broker(bad)


def test_a_bad_broker_option_is_refused_before_anything_starts() -> None:
    for tool, extra in (("netsusp_nodes.run.launch", []),
                        ("netsusp_nodes.watch.telemetry", ["--follow", "/dev/null"])):
        p = subprocess.run([sys.executable, "-m", tool, "--scenario", str(RECORDED["classic"]),
                            "--mqtt", "host:0", *extra],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.returncode == 2 and p.stdout == "", (tool, p.stdout, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1 and "--mqtt 'host:0'" in p.stderr


def test_once_publishes_a_finished_log_read_by_the_one_reader(broker: Broker,
                                                               tmp_path: Path) -> None:
    """``--follow LOG --once``: the whole log (buslog.read), every tick, then the summary;
    a log that is not there is bad input (exit 2, one line)."""
    sub = Subscriber(broker.port)
    folder = DATA / "classic"
    run_dir = tmp_path / "once"
    run_dir.mkdir()
    (run_dir / "metrics.json").write_bytes((folder / "metrics.json").read_bytes())
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.watch.telemetry", "--scenario",
                        str(RECORDED["classic"]), "--follow", str(folder / "bus.log"), "--once",
                        "--mqtt", f"127.0.0.1:{broker.port}", "--run-dir", str(run_dir),
                        "--no-passive"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    sub.join()
    check_ticks(sub.payloads("tick"), folder / "bus.log", load_scenario(RECORDED["classic"]))
    assert json.loads((run_dir / "telemetry.json").read_text())["frames"] == len(
        _frames(folder / "bus.log"))
    missing = subprocess.run([sys.executable, "-m", "netsusp_nodes.watch.telemetry",
                              "--scenario", str(RECORDED["classic"]), "--follow",
                              str(tmp_path / "none.log"), "--once"],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "none.log: no such bus log" in missing.stderr


def test_follow_log_bus_reads_a_growing_log_with_partial_lines(tmp_path: Path) -> None:
    src = (DATA / "classic" / "bus.log").read_text().splitlines(keepends=True)[:50]
    path = tmp_path / "bus.log"
    bus = FollowLogBus(path, poll_interval_s=0.001)
    try:
        assert bus.recv(0.01) is None  # no file yet
        text = "".join(src)
        cut = len("".join(src[:20])) + 7  # mid-line
        path.write_text(text[:cut])
        got = []
        while (m := bus.recv(0.01)) is not None:
            got.append(m)
        assert len(got) == 20  # the partial 21st line waits
        with open(path, "a") as f:
            f.write(text[cut:])
        while (m := bus.recv(0.01)) is not None:
            got.append(m)
        with can.LogReader(str(DATA / "classic" / "bus.log")) as reader:
            want = [m for _, m in zip(range(50), reader, strict=False)]
        assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == [
            (m.arbitration_id, bytes(m.data), m.timestamp) for m in want]
        with pytest.raises(can.CanOperationError):
            bus.send(want[0])
    finally:
        bus.shutdown()


# -- the publisher against mosquitto -----------------------------------------------------------
def test_the_publisher_drops_and_counts_while_the_broker_is_down_then_reconnects(
        tmp_path: Path) -> None:
    if not MOSQUITTO.exists():
        pytest.skip("no /usr/sbin/mosquitto (Debian's mosquitto package)")
    broker = Broker(_free_port(), tmp_path / "mosquitto.log")  # not started: down

    async def scenario() -> dict[str, Any]:
        pub = MqttPublisher("127.0.0.1", broker.port, "netsusp/t", backoff_s=0.05,
                            backoff_max_s=0.2, timeout_s=1.0, queue_size=8)
        task = asyncio.create_task(pub.run())
        await asyncio.sleep(0.3)
        pub.offer([Publication("tick", {"k": i}, 0) for i in range(20)])
        await asyncio.sleep(0.3)
        down = pub.snapshot()
        broker.start()
        for _ in range(100):
            if pub.snapshot()["connected"]:
                break
            await asyncio.sleep(0.05)
        up = pub.snapshot()
        sub = await asyncio.to_thread(Subscriber, broker.port, "tick", 20.0)
        pub.offer([Publication("tick", {"k": 99}, 0)])
        await asyncio.to_thread(sub.join)
        pub.close()
        await asyncio.wait_for(task, 10)
        return {"down": down, "up": up, "got": sub.payloads("tick"), "end": pub.snapshot()}

    try:
        r = asyncio.run(scenario())
    finally:
        broker.kill()
    assert r["down"]["dropped"] == 20 and r["down"]["published"] == 0
    assert r["down"]["reconnects"] >= 1 and not r["down"]["connected"]
    assert r["up"]["connected"] and r["got"] == [{"k": 99}]
    assert r["end"]["published"] == 1


def test_a_broker_that_never_answers_costs_drops_and_reconnects_only() -> None:
    """A listener that accepts and then says nothing (a hung broker): CONNECT times out,
    what is offered is dropped and counted, and the offerer is never held up."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(16)
        port = server.getsockname()[1]

        async def scenario() -> tuple[dict[str, Any], int]:
            pub = MqttPublisher("127.0.0.1", port, "netsusp/t", timeout_s=0.3, backoff_s=0.05,
                                backoff_max_s=0.1, queue_size=4)
            task = asyncio.create_task(pub.run())
            await asyncio.sleep(0.1)
            pub.offer([Publication("tick", {"k": i}, 0) for i in range(10)])
            queued = pub._queue.qsize() if pub._queue else -1  # offer() only schedules
            await asyncio.sleep(1.5)
            pub.close()
            await asyncio.wait_for(task, 10)
            return pub.snapshot(), queued

        counters, queued = asyncio.run(scenario())
    assert queued == 0  # nothing was put (or waited for) in the offerer's call
    assert counters["published"] == 0 and counters["dropped"] == 10
    assert counters["reconnects"] >= 1 and counters["connects"] == 0
    assert not counters["connected"] and counters["queue_high_water"] <= 4


# -- end to end: a real run with --mqtt ------------------------------------------------------
def _udp_tier_or_skip() -> None:
    p = subprocess.run([sys.executable, "-c", "from netsusp_nodes.run import netns; netns.enter()"],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"no private network namespace here for the udp tier: {p.stderr[-200:]}")


def _launch(results: Path, scenario: Path, run_id: str, *extra: str
            ) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(scenario),
         "--transport", "udp", "--results", str(results), "--run-id", run_id, *extra,
         *(["--insecure"] if load_scenario(scenario).frame_format == "classic" else [])],
        capture_output=True, text=True, cwd=ROOT, timeout=600)


def test_a_run_with_mqtt_publishes_every_tick_and_the_summary(broker: Broker,
                                                              tmp_path: Path) -> None:
    _udp_tier_or_skip()
    sub = Subscriber(broker.port)
    p = _launch(tmp_path, RECORDED["fd"], "live", "--mqtt", f"127.0.0.1:{broker.port}")
    assert p.returncode == 0, p.stderr + p.stdout[-2000:]
    sub.join()
    run = tmp_path / "live"
    scenario = load_scenario(RECORDED["fd"])
    assert {t.split("/")[1] for t, _, _ in sub.messages} == {"live"}
    check_ticks(sub.payloads("tick"), run / "bus.log", scenario)
    (summary,) = sub.payloads("summary")
    metrics = json.loads((run / "metrics.json").read_text())
    assert {k: summary[k] for k in metrics} == metrics
    telemetry = json.loads((run / "telemetry.json").read_text())
    assert telemetry["dropped"] == 0 and telemetry["ticks"] == scenario.n_ticks
    assert summary["telemetry"]["published"] > scenario.n_ticks
    assert sub.payloads("metrics")[-1]["authenticated_frames"] > 0
    # the summary is retained: a subscriber that comes later gets it
    late = Subscriber(broker.port, timeout_s=10.0)
    late.join()
    assert [r for t, _, r in late.messages if t.endswith("/summary")] == [True]


def _child(pid: int, needle: bytes) -> int | None:
    """A child process of ``pid`` whose command line contains ``needle`` (its id)."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            status = (proc / "status").read_text()
            cmdline = (proc / "cmdline").read_bytes()
        except OSError:  # gone meanwhile
            continue
        ppid = next(int(ln.split()[1]) for ln in status.splitlines() if ln.startswith("PPid:"))
        if ppid == pid and needle in cmdline:
            return int(proc.name)
    return None


def test_killing_the_broker_mid_run_leaves_the_results_identical(broker: Broker,
                                                                 tmp_path: Path) -> None:
    """The telemetry runs only on a CPU otherwise idle (SCHED_IDLE): on a busy machine it
    may connect and publish only once the nodes are done.  So that the kill lands while
    the nodes run whatever the load, the launcher is held (SIGSTOP) from the moment it has
    started the telemetry -- before it starts the nodes -- until the telemetry is
    connected (its first message reached the broker), and the broker is killed once the
    first SYNC is in bus.log: the nodes then have the rest of the 600 ticks to go."""
    _udp_tier_or_skip()
    scenario_path = DATA / "kill_lockstep.toml"
    n = load_scenario(scenario_path).n_ticks
    # returns at its first message; the guard is long: SCHED_IDLE waits for an idle CPU
    sub = Subscriber(broker.port, until="telemetry", timeout_s=600)
    proc = subprocess.Popen(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(scenario_path),
         "--transport", "udp", "--results", str(tmp_path), "--run-id", "killed", "--mqtt",
         f"127.0.0.1:{broker.port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, cwd=ROOT)
    try:
        while _child(proc.pid, b"netsusp_nodes.watch.telemetry") is None:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.002)
        proc.send_signal(signal.SIGSTOP)
        try:
            sub.join()
        finally:
            proc.send_signal(signal.SIGCONT)
        assert sub.messages, "the telemetry did not connect to the broker"
        stop = threading.Event()
        guard = threading.Timer(600, stop.set)  # a hung run ends the follower too
        guard.start()
        try:
            with FollowLogBus.for_run(tmp_path / "killed", poll_s=0.005, stop=stop) as bus:
                first_sync = next((m for m in bus if m.arbitration_id == 0x010), None)
        finally:
            guard.cancel()
        assert first_sync is not None, "no SYNC in bus.log"
        broker.kill()
        killed_at = time.time()
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    with_mqtt = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    without = _launch(tmp_path, scenario_path, "plain")
    assert with_mqtt.returncode == without.returncode == 0, with_mqtt.stderr + without.stderr
    a, b = tmp_path / "killed", tmp_path / "plain"
    # the broker died while the nodes ran: the last tick's SYNC is later on the bus
    frames = list(can.LogReader(str(a / "bus.log")))
    last_sync = max(f.timestamp for f in frames if f.arbitration_id == 0x010)
    assert last_sync > killed_at
    assert (a / "timeseries.csv").read_bytes() == (b / "timeseries.csv").read_bytes()
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    for key in ("bus", "offline", "relative_difference", "interrupted", "ticks_done"):
        assert ma[key] == mb[key], key
    # the buffers' releases and holds (what the run did); not their arrival counts: packets
    # that arrive after the last release are counted as accepted or late or not depending
    # on when the node stops, with or without a broker (seen in CI: accepted 1101 against
    # 1099, late 91 against 92, with equal releases and holds)
    for node, field in (("plant", "buffer2"), ("controller_node", "buffer1")):
        for count in ("fresh_releases", "holds"):
            assert ma[node][field][count] == mb[node][field][count], (node, count)
    assert ma["injector"]["channels"] == mb["injector"]["channels"]
    telemetry = json.loads((a / "telemetry.json").read_text())
    assert telemetry["ticks"] == n  # it read every tick; the broker lost them
    assert telemetry["dropped"] > 0 and telemetry["reconnects"] >= 1
    assert not telemetry["connected"]
    assert not (b / "telemetry.json").exists()
