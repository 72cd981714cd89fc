"""Supervision of a run: SocketCAN checks, the VM re-exec, the node processes, progress.

The launcher (:mod:`netsusp_nodes.run.launch`) calls these in order: :func:`socketcan_state` /
:func:`prepare_socketcan` (create vcan interfaces, or say that the kernel has none),
:func:`start_nodes`, :func:`watch` (progress lines until every node exits, one fails,
dies or falls silent, or the user interrupts) and :func:`terminate` (SIGTERM, then
SIGKILL after a grace).  Every process the launcher starts dies with it
(:func:`die_with_parent`, the kernel's parent-death signal), even when the launcher
is killed with SIGKILL.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TextIO

import can

from netsusp_core.errors import BusError
from netsusp_core.metrics import RunningRms
from netsusp_core.protocol import (
    FaultStats,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    SamplePart,
)
from netsusp_core.scenario import Scenario

from ..base import HEARTBEAT_TIMEOUT_S, scenario_codecs
from ..host import PARENT_ENV, socketcan_state, start_up_factor
from ..keyfile import KeyRing, Security, read_key_file
from ..receive import recv_frame

__all__ = ["ROOT", "NODES", "prepare_socketcan", "PhaseTimes", "Progress", "Recorder",
           "Outcome", "start_nodes", "watch", "terminate"]

#: The source tree (scripts/ lives here; absent in an installed wheel).
ROOT = Path(__file__).resolve().parents[2]
#: Start order: the plant, the time master, last.
NODES = ("sensor", "controller", "injector", "plant")
#: With no frame at all on the bus for this long, silences count in wall time [s].
QUIET_BUS_S = 5.0
#: A node not heard this long after the first node's heartbeat never started [s]
#: (the plant waits as long for its peers: netsusp_nodes.base.BARRIER_TIMEOUT_S); times
#: :func:`~netsusp_nodes.host.start_up_factor` inside the VM.
STARTUP_GRACE_S = 30.0
def prepare_socketcan(channels: Sequence[str]) -> str:
    """Create missing vcan interfaces (scripts/setup_vcan.sh); the resulting state.

    Only virtual ones (``vcan*``): a missing real adapter (``can0``) is reported, never
    replaced by a vcan of its name.
    """
    state = "ok"
    for channel in channels:
        state = socketcan_state(channel)
        setup = ROOT / "scripts" / "setup_vcan.sh"
        if state == "no-interface" and channel.startswith("vcan") and setup.exists():
            subprocess.run([str(ROOT / "scripts" / "setup_vcan.sh"), channel], check=False)
            state = socketcan_state(channel)
        if state != "ok":
            return state
    return state


class PhaseTimes:
    """How long each phase of a run took last time, per tier: the progress lines' ETAs.

    Kept in ``.cache/netsusp/phases.json`` of the source tree (else
    ``~/.cache/netsusp``); a missing or unreadable file just means no estimate.
    """

    def __init__(self, path: Path | None = None) -> None:
        if path is None:
            base = ROOT / ".cache" if (ROOT / ".git").exists() else Path.home() / ".cache"
            path = base / "netsusp" / "phases.json"
        self.path = path
        try:
            loaded = json.loads(path.read_text(encoding="utf-8"))
            self.times: dict[str, float] = {k: float(v) for k, v in loaded.items()}
        except (OSError, ValueError, AttributeError):
            self.times = {}

    def get(self, key: str) -> float | None:
        """Seconds the phase ``key`` (e.g. ``vm:first_tick_s``) took last time."""
        return self.times.get(key)

    def about(self, key: str) -> str:
        """``" (last time 12 s)"`` or ``""``."""
        last = self.get(key)
        return "" if last is None else f" (last time {last:.0f} s)"

    def save(self, **times: float | None) -> None:
        """Record these phases (keys with ``:`` written as ``__``) and write the file."""
        self.times.update({k.replace("__", ":"): round(v, 3) for k, v in times.items()
                           if v is not None and math.isfinite(v)})
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.times, indent=1, sort_keys=True),
                                 encoding="utf-8")
        except OSError:  # read-only (inside the VM): estimates are a convenience
            pass


class Progress(can.Listener):
    """What the nodes say on the bus: the plant's tick, drops, running RMS of SD and TD.

    It sees every frame (it runs beside the bus recorder): the few it reads are picked
    by ID before anything is decoded.  :meth:`line` adds the phase and an ETA: the
    start-up against ``start_estimate_s`` (last run's), the ticks from their rate.
    """

    def __init__(self, scenario: Scenario, start_estimate_s: float | None = None,
                 keys: str | None = None) -> None:
        # with the run's keys it verifies what it reads: a forged heartbeat hides nothing
        security = None
        if keys:
            trip, all_keys, _ = read_key_file(keys)
            security = Security(KeyRing(trip, all_keys), "plant")  # it sends nothing
        # the full car: corner FL's frames stand for the car's progress
        self.codec, self.n = scenario_codecs(scenario, security)[0], scenario.n_ticks
        self.tick = 0
        self.faults: dict[int, FaultStats] = {}
        self.rms = RunningRms("sd", "td")
        self.truth = self.codec.messages(PlantTruth)[0]  # the frame with x1 (SD), x2 (TD)
        self._truth_id = self.codec.frame_id(self.truth)
        self._status = {self.codec.frame_id(f"NODE_STATUS_{n.name}"): n for n in NodeId}
        self._ids = {self.codec.frame_id("FAULT_STATS"), self._truth_id, *self._status}
        #: Per node: (monotonic time [s], tick, state) of its last NODE_STATUS.
        self.heartbeat: dict[NodeId, tuple[float, int, NodeState]] = {}
        self.first_heartbeat: float | None = None  # bus time [epoch s]
        self.bus_time, self.bus_time_at = 0.0, time.monotonic()  # [epoch s], [monotonic s]
        self.started = time.monotonic()
        self.first_tick_at: float | None = None  # monotonic [s]
        self.first_tick_epoch: float | None = None  # time.time() [s]
        self.start_estimate_s = start_estimate_s

    def on_message_received(self, msg: can.Message) -> None:
        # bus time: the newest kernel time stamp seen [epoch s]; silences are measured on
        # it, so a recorder that falls behind (a loaded machine) makes no node look silent
        stamp = msg.timestamp or time.time()  # (frames made in this process carry none)
        if stamp > self.bus_time:
            self.bus_time, self.bus_time_at = stamp, time.monotonic()
        if msg.arbitration_id not in self._ids:
            return
        if self.first_tick_at is None and msg.arbitration_id == self._truth_id:  # tick 0
            self.first_tick_at, self.first_tick_epoch = time.monotonic(), time.time()
        # checked as a receiver checks (E2E; with the keys MAC and freshness): a forged or
        # replayed heartbeat neither hides a silent node nor says "finished"
        rec = self.codec.decode(msg, reference_tick=self.tick).record
        if isinstance(rec, NodeStatus) and self._status.get(msg.arbitration_id) is rec.node:
            self.heartbeat[rec.node] = (stamp, rec.tick, rec.state)
            if self.first_heartbeat is None:
                self.first_heartbeat = stamp
            if rec.node is NodeId.PLANT:
                self.tick = max(self.tick, rec.tick)
        elif isinstance(rec, FaultStats):
            self.faults[int(rec.channel)] = rec
        elif isinstance(rec, SamplePart):
            self.rms.add(sd=rec.values[0], td=rec.values[1])

    def last_tick(self, node: str) -> int | None:
        """The tick ``node`` (``"plant"`` ...) last said it was at, None if never heard."""
        beat = self.heartbeat.get(NodeId[node.upper()])
        return None if beat is None else beat[1]

    def silent_for(self, node: str, now: float | None = None) -> float:
        """Seconds since ``node``'s last heartbeat; before its first, the time since the
        first heartbeat of any node less :data:`STARTUP_GRACE_S` (peers start at their
        own pace: imports, the design), 0 while nobody has been heard."""
        now = time.monotonic() if now is None else now
        bus_now = self.bus_time
        if now - self.bus_time_at > QUIET_BUS_S:  # nothing at all on the bus: wall time
            bus_now += now - self.bus_time_at - QUIET_BUS_S
        beat = self.heartbeat.get(NodeId[node.upper()])
        if beat is not None:
            return bus_now - beat[0]
        if self.first_heartbeat is None:
            return 0.0
        return max(0.0, bus_now - self.first_heartbeat - STARTUP_GRACE_S * start_up_factor())

    def line(self) -> str:
        now = time.monotonic()
        if self.first_tick_at is None:
            last = ("" if self.start_estimate_s is None
                    else f" of about {self.start_estimate_s:.0f} s (last time)")
            return (f"starting the nodes: {now - self.started:.0f} s{last} (each imports "
                    "numpy, scipy and cantools, designs the loop)")
        drops = sum(f.dropped for f in self.faults.values())
        elapsed = now - self.first_tick_at
        rate = self.tick / elapsed if elapsed > 0 and self.tick else 0.0
        eta = f"ETA {(self.n - self.tick) / rate:.0f} s" if rate else "ETA -"
        return (f"tick {self.tick:5d}/{self.n} ({100 * self.tick / self.n:3.0f} %) "
                f"{rate:6.0f} ticks/s {eta}  dropped frames {drops:5d}  RMS SD "
                f"{self.rms['sd']:.5f} m  TD {self.rms['td']:.5f} m")


class Recorder:
    """Every frame of the run's buses into the listeners (the bus.log writer, the
    progress line), in time order, each named by its bus.

    A thread drains the buses every ``period_s`` instead of waking for each frame: on
    udp_multicast every process that waits on the group is woken by every datagram, and
    each such wake-up costs the sender's CPU (docs/nodes.md, *A lean tick*).  The frames
    keep their kernel receive time stamps, so the log's times are exact.
    """

    def __init__(self, buses: Sequence[tuple[can.BusABC, str]],
                 listeners: Sequence[can.Listener], period_s: float = 0.005) -> None:
        self.buses, self.listeners, self.period_s = list(buses), list(listeners), period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="netsusp-recorder", daemon=True)
        self.error: BaseException | None = None
        #: Datagrams that were no CAN frame (udp_multicast), skipped: not in bus.log.
        self.malformed = 0

    def start(self) -> None:
        self._thread.start()

    def _drain(self) -> None:
        batch = []
        for bus, label in self.buses:
            while True:
                msg, malformed = recv_frame(bus, 0.0)
                if malformed:
                    self.malformed += 1
                    continue
                if msg is None:
                    break
                # the bus it was recorded on, never the sender's word: a udp datagram's
                # channel is any string its sender chose (newlines would forge log lines)
                msg.channel = label
                batch.append(msg)
        batch.sort(key=lambda m: m.timestamp)
        for msg in batch:
            for listener in self.listeners:
                listener.on_message_received(msg)
        if batch:  # bus.log grows as the run goes: whole lines, even if we are killed
            for listener in self.listeners:
                file = getattr(listener, "file", None)
                if file is not None:
                    file.flush()

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.period_s):
                self._drain()
            self._drain()  # what came in last
        except BaseException as exc:  # reported by stop(), in the launcher's thread
            self.error = exc

    def stop(self) -> None:
        """Drain once more, end the thread; raise what it failed with."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10.0)
        if self.error is not None:
            raise BusError(f"recording the bus failed: {self.error}") from self.error


def start_nodes(commands: Mapping[str, list[str]], run_dir: Path) -> dict[str, subprocess.Popen[bytes]]:
    """Start each node process, its stdout and stderr in ``run_dir/<name>.log``.

    Each gets a session of its own: a terminal's Ctrl-C reaches the launcher only,
    which then stops the nodes in order (:func:`terminate`).
    """
    procs = {}
    env = {**os.environ, PARENT_ENV: str(os.getpid())}  # die_with_parent() in each node
    for name, cmd in commands.items():
        with (run_dir / f"{name}.log").open("ab") as log:
            procs[name] = subprocess.Popen(cmd, stdout=log, stderr=log, start_new_session=True,
                                           env=env)
    return procs


@dataclasses.dataclass(frozen=True)
class Outcome:
    """How the nodes' run ended: ``kind`` 'done', 'failed' (a node exited with an error),
    'lost' (a node died of a signal or fell silent), 'interrupted'; ``why`` one line."""

    kind: str
    why: str = ""
    node: str | None = None


class CpuWatch:
    """Whether a process is running: its state and CPU time from ``/proc/PID/stat``.

    A node that is silent *and* not running (stopped, or blocked without using CPU) is
    hung; one that is silent but busy is starved (a flood, an overloaded machine) and
    gets up to :data:`BUSY_SILENCE_S` before it counts as lost.
    """

    def __init__(self) -> None:
        self._cpu: dict[int, tuple[int, float]] = {}  # pid -> (CPU ticks, since when)
        self._stopped: dict[int, float] = {}  # pid -> since when it is stopped [monotonic s]

    def sample(self, pid: int, now: float) -> tuple[str, float, float]:
        """(state letter, seconds stopped, seconds idle) of ``pid``, from one read of its
        stat: stopped counts (SIGSTOP, a debugger: state T or t) from the first call that
        saw it so, 0 while it is not; idle is how long its CPU time (utime + stime) has
        not moved.  ('?', 0, 0) if unreadable."""
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            state, cpu = fields[0], int(fields[11]) + int(fields[12])
        except (OSError, IndexError, ValueError):
            self._stopped.pop(pid, None)
            return "?", 0.0, 0.0
        if state in ("T", "t"):
            stopped = now - self._stopped.setdefault(pid, now)
        else:
            self._stopped.pop(pid, None)
            stopped = 0.0
        last = self._cpu.get(pid)
        if last is None or last[0] != cpu:
            self._cpu[pid] = (cpu, now)
            return state, stopped, 0.0
        return state, stopped, now - last[1]


#: A heartbeat this much later than the moment a node was first seen stopped was sent
#: after it stopped [s] (the watch loop looks every 50 ms; margin for the bus's time stamps).
HEARD_AFTER_STOP_S = 0.25

#: A node that is busy but sends no heartbeat for this long is lost too [s].
BUSY_SILENCE_S = 30.0


def _lost(name: str, proc: subprocess.Popen[bytes], progress: Progress,
          timeout_s: float, cpu: CpuWatch | None = None) -> Outcome | None:
    """Outcome for a node that exited badly or whose heartbeat stopped; None if fine."""
    rc, tick = proc.poll(), progress.last_tick(name)
    at = "before its first heartbeat" if tick is None else f"last tick {tick}"
    if rc is not None and rc < 0:
        return Outcome("lost", f"node {name} died of {signal.Signals(-rc).name} ({at})", name)
    if rc not in (None, 0):
        return Outcome("failed", f"node {name} exited with status {rc} ({at})", name)
    now = time.monotonic()
    silent = progress.silent_for(name, now)
    state, stopped, idle = (("?", 0.0, math.inf) if rc is not None or cpu is None
                            else cpu.sample(proc.pid, now))
    if stopped > timeout_s and silent < stopped - HEARD_AFTER_STOP_S:
        # heard after it stopped: a stopped process sends nothing, so those heartbeats are
        # not its own (forged or replayed; classic frames with --insecure carry no MAC)
        return Outcome("lost", f"node {name} is stopped (SIGSTOP?) for {stopped:.1f} s, "
                       f"yet heard {silent:.1f} s ago: its heartbeats are not its own "
                       f"({at})", name)
    if rc is not None or silent <= timeout_s or progress.tick >= progress.n:  # (exiting)
        return None
    if state in ("T", "t"):
        why = "stopped"
    elif idle > timeout_s:
        why = "hung: no CPU time either"
    elif silent > BUSY_SILENCE_S:
        why = "busy but not heard"
    else:
        return None  # starved, still working: a flood or an overloaded machine
    return Outcome("lost", f"node {name} is alive but silent: no heartbeat for "
                   f"{silent:.1f} s ({at}; {why})", name)


def watch(procs: dict[str, subprocess.Popen[bytes]], progress: Progress,
          interrupted: Callable[[], bool], out: TextIO = sys.stdout, *,
          heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
          restart: Callable[[Outcome], subprocess.Popen[bytes] | None] | None = None,
          ) -> Outcome:
    """Print progress until every node exits, one fails, dies or falls silent
    (:class:`Outcome`), or ``interrupted()``.  ``restart(outcome)`` may replace a lost
    node (it returns the new process, or None to end the run).  A TTY gets a live
    line; a log a line when something moved (at most every 5 s), or each 60 s.
    """
    tty = out.isatty()
    last, shown, width = -math.inf, "", 0
    cpu = CpuWatch()
    while any(p.poll() is None for p in procs.values()):
        if interrupted():
            return Outcome("interrupted", "interrupted (SIGINT or SIGTERM)")
        for name, proc in list(procs.items()):
            if name == "plant" and proc.poll() == 0:
                continue  # the plant finishes first; the others follow it
            bad = _lost(name, proc, progress, heartbeat_timeout_s, cpu)
            if bad is None:
                continue
            out.write(("\n" if tty else "") + f"netsusp: {bad.why}\n")
            again = restart(bad) if restart is not None else None
            if again is None:
                return bad
            procs[name] = again
            progress.heartbeat.pop(NodeId[name.upper()], None)  # starting up again
            progress.first_heartbeat = progress.bus_time  # its start-up grace from now
        now, line = time.monotonic(), progress.line()
        if (tty and now - last > 0.5) or (not tty and ((line != shown and now - last > 5.0)
                                                       or now - last > 60.0)):
            width = max(width, len(line))
            out.write(("\r" + line.ljust(width)) if tty else line + "\n")
            out.flush()
            last, shown = now, line
        time.sleep(0.05)
    out.write(("\r" + progress.line().ljust(width)) if tty else progress.line())
    out.write("\n")
    for name, proc in procs.items():
        bad = _lost(name, proc, progress, math.inf)
        if bad is not None:
            return bad
    return Outcome("done")


def terminate(procs: Mapping[str, subprocess.Popen[bytes]], grace_s: float = 5.0) -> None:
    """SIGTERM to every node still running, SIGKILL to those alive after ``grace_s``."""
    for p in procs.values():
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
