"""``make run``: the four nodes as separate processes on a CAN bus, one scenario.

Validates the scenario (and its design) before anything starts, picks the transport
tier (:mod:`netsusp_nodes.run.transport`: native SocketCAN, the qemu VM, or udp_multicast
in a private network namespace), records every frame to ``results/<run-id>/bus.log``
(candump -L format), shows progress with an ETA, stops every node cleanly at the end
or on Ctrl-C, and prints the run beside the offline prediction.  In the VM and the
namespace only the nodes run; the prediction, the plots and the verdict are computed
here, on the host.  Exit status: 0 done, 1 a node failed (exited with an error), 2 bad
input, 3 no usable bus, 4 a realtime run that did not keep time (the scenario's
``[realtime]`` limits), 5 a node was lost (died of a signal, or alive and silent for
:data:`~netsusp_nodes.base.HEARTBEAT_TIMEOUT_S`), 6 a lockstep run that differs from its
offline prediction beyond 1e-9 (relative), 130 interrupted (SIGINT or SIGTERM).  Whenever the plant got to write its report -- on every one of these but 2
and 3 -- the run's partial results are written too, ``metrics.json`` marked
``"interrupted": true`` with the ticks done.

    netsusp-run --scenario scenarios/table2_a.toml [--transport socketcan|vm|udp]
                [-i socketcan -c vcan0] [--gateway-channel vcan1] [--restart]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import can.cli

from netsusp_core.errors import BusError, NetsuspError
from netsusp_core.files import write_json
from netsusp_core.scenario import FrameFormat, Mode, Scenario, load_scenario
from netsusp_core.vehicle_stages import vehicle_model

from .. import host, realtime
from ..cli import (
    INSECURE,
    OneLineParser,
    add_node_arguments,
    bus_argv,
    bus_config,
    check_security,
    require_channel,
)
from ..keyfile import bump_trip, new_key_file
from ..watch.mqtt import parse_broker
from . import supervise
from .transport import Tier, choose, udp_buses, viewer_hint, wrapped_command

__all__ = ["build_parser", "main", "run", "EXIT_LATE", "EXIT_LOST", "EXIT_DIFFERS",
           "EXIT_ATTACK"]

log = logging.getLogger("netsusp.launch")
#: Exit status of a realtime run that did not keep time.
EXIT_LATE = 4
#: Exit status of a run that lost a node (died of a signal, or hung).
EXIT_LOST = 5
#: Exit status of a lockstep run whose bus result differs from its offline prediction
#: beyond :data:`LOCKSTEP_TOLERANCE` (a lost, misrouted or forged frame was applied).
EXIT_DIFFERS = 6
#: Exit status of a run in which a node raised the security alarm (more frames refused as
#: forged, replayed or implausible than the network's own faults explain; docs/security.md).
EXIT_ATTACK = 7
#: Largest relative difference a lockstep run may show against its offline prediction.
LOCKSTEP_TOLERANCE = 1e-9
#: A file the launcher inside the VM or namespace writes when it starts: before it, a stop
#: ends the VM at once (nothing runs in it yet to stop cleanly).
STARTED_FILE = "nodes.started"
#: Exit status by how the nodes' run ended.
EXIT_OF = {"done": 0, "failed": 1, "lost": EXIT_LOST, "interrupted": 130}
#: A file in the run folder that stops the run (the host's way into the VM).
STOP_FILE = "stop"
#: Restarts of one node a run allows (realtime, --restart).
MAX_RESTARTS = 3


def build_parser() -> argparse.ArgumentParser:
    """The launcher's options: the nodes' own (python-can's bus options) and the run's."""
    ap = OneLineParser(prog="netsusp-run", description=__doc__.splitlines()[0])
    add_node_arguments(ap, run_dir=False)
    can.cli.add_bus_arguments(ap, prefix="gateway", group_title="second bus (the injector "
                              "as gateway; e.g. --gateway-channel vcan1)")
    ap.add_argument("--transport", choices=[t.value for t in Tier],
                    help="socketcan (native), vm (qemu with real vcan) or udp (udp_multicast "
                    "in a private network namespace); default: the first that works here")
    ap.add_argument("--results", default="results", help="parent folder of the run folder")
    ap.add_argument("--run-id", help="name of the run folder (default <scenario>-<time>)")
    ap.add_argument("--keys", metavar="FILE", help="SecOC key file for a CAN FD scenario "
                    "(netsusp keygen; its trip counter is bumped each run); default: fresh "
                    "keys per run in the run folder (docs/security.md)")
    ap.add_argument("--restart", action="store_true", help="realtime: restart a sensor or "
                    "controller that dies or hangs (at most 3 times each); it rejoins while "
                    "the actuator is fail-safe")
    ap.add_argument("--mqtt", nargs="?", const="localhost:1883", metavar="HOST[:PORT]",
                    help="publish the run live to this MQTT broker (default localhost:1883): "
                    "a telemetry process on this host follows bus.log (docs/telemetry.md)")
    realtime.add_rt_arguments(ap, launcher=True)
    ap.add_argument("--nodes-only", action="store_true", help=argparse.SUPPRESS)
    return ap


def _run_dir(args: argparse.Namespace, scenario: Scenario) -> Path:
    """results/<run-id>: a folder name only, so that a run never writes elsewhere."""
    run_id = args.run_id or f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}", run_id) or ".." in run_id:
        raise NetsuspError(f"run name {run_id!r} (--run-id, else the scenario's name): use "
                           "letters, digits, '_', '.', '-' (a folder name inside --results)")
    return Path(args.results).resolve() / run_id


def _gateway(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "gateway_channel", None))


def _inside(tier: Tier | None) -> bool:
    """Already where the tier runs the nodes (inside the VM, inside the namespace)?"""
    if tier is Tier.VM:
        return bool(os.environ.get("NETSUSP_IN_VM"))
    if tier is Tier.UDP:  # private *and* the group routed (a --network none container is
        return host.is_private() and host.has_multicast_route()  # private, unrouted)
    return True


def _configs(args: argparse.Namespace, tier: Tier | None,
             scenario: Scenario) -> list[dict[str, Any]]:
    """The python-can configurations of the run's buses: main (and the gateway's)."""
    fd = scenario.frame_format is FrameFormat.FD
    if tier is Tier.UDP:  # -i udp_multicast: python-can's own, unfiltered
        asked = bus_config(args)["interface"]
        return udp_buses(_gateway(args), fd,
                         asked if asked in host.UDP_INTERFACES else "netsusp_udp")
    configs = [bus_config(args)] + ([bus_config(args, "gateway")] if _gateway(args) else [])
    if configs[0]["interface"] == "virtual":
        raise BusError("-i virtual links buses inside one process only, and the nodes are "
                       "separate processes (netsusp_nodes.run.network runs them in one)")
    if tier is Tier.SOCKETCAN:
        configs = [{**c, "interface": "socketcan"} for c in configs]
        state = supervise.prepare_socketcan([str(c["channel"]) for c in configs])
        if state != "ok":
            raise BusError({"no-socketcan": "this kernel has no SocketCAN (AF_CAN unsupported)",
                            "no-interface": "a CAN interface is missing (vcan: "
                            "scripts/setup_vcan.sh NAME; a real adapter: ip link set NAME up "
                            "type can bitrate ...)"}.get(state, state))
    return [{**c, "fd": True} if fd else c for c in configs]


def _keys(args: argparse.Namespace, scenario: Scenario, run_dir: Path) -> str | None:
    """The key file the nodes get (None: ``--insecure``, E2E only), said in one line.

    A run is authenticated (CAN FD frames): with fresh keys per run (written into the run
    folder, 0600) unless ``--keys FILE`` names the rig's own, whose trip counter is bumped
    so that no frame recorded in an earlier run authenticates in this one.  Classic frames
    have no room for a MAC: they need ``--insecure`` (:func:`check_security`).  The
    launcher inside the VM or the namespace takes the file as the host prepared it.
    """
    check_security(scenario, args.keys, args.insecure, keys_needed=args.nodes_only)
    if args.insecure:
        if not args.nodes_only:
            print(f"netsusp: {INSECURE}", flush=True)
        return None
    if args.nodes_only:
        return str(args.keys)
    if args.keys:
        trip = bump_trip(args.keys)
        print(f"netsusp: SecOC keys {args.keys}, trip {trip}", flush=True)
        return str(Path(args.keys).resolve())
    path = new_key_file(run_dir / "run.keys.json", secrets.token_bytes, force=True)
    print(f"netsusp: SecOC: fresh keys for this run ({path.name})", flush=True)
    return str(path)


def _node_commands(args: argparse.Namespace, configs: list[dict[str, Any]], scenario_path: Path,
                   run_dir: Path) -> dict[str, list[str]]:
    """Each node's command line; with a gateway the controller sits on the second bus."""
    main, gateway = configs[0], (configs[1] if len(configs) > 1 else None)
    commands = {}
    rt = args.rt  # None for a lockstep scenario (run() said so)
    cpus = realtime.spread_cpus(supervise.NODES, args.rt_cpus) if rt is not None else {}
    for name in supervise.NODES:
        bus = bus_argv(main)
        if gateway is not None and name == "controller":
            bus = bus_argv(gateway)
        elif gateway is not None and name == "injector":
            bus += bus_argv(gateway, "gateway")
        commands[name] = [sys.executable, "-m", f"netsusp_nodes.{name}", "--scenario",
                          str(scenario_path), "--run-dir", str(run_dir), "--log-level",
                          args.log_level, *bus,
                          *(["--keys", args.keys] if args.keys else ["--insecure"]),
                          *realtime.rt_argv(rt, cpus.get(name))]
    return commands


def _inner_argv(args: argparse.Namespace, tier: Tier, run_dir: Path) -> list[str]:
    """The launcher's options for the nodes-only run inside the VM or the namespace."""
    argv = ["--scenario", str(Path(args.scenario).resolve()), "--results", str(run_dir.parent),
            "--run-id", run_dir.name, "--log-level", args.log_level]
    if tier is Tier.VM:
        argv += bus_argv({**bus_config(args), "interface": "socketcan"})
        if _gateway(args):
            argv += bus_argv({**bus_config(args, "gateway"), "interface": "socketcan"},
                             "gateway")
    else:
        if bus_config(args)["interface"] == "udp_multicast":  # python-can's, unfiltered
            argv += ["--interface", "udp_multicast"]
        if _gateway(args):
            argv += ["--gateway-channel", "udp1"]  # the udp tier's second group
    if args.restart:
        argv.append("--restart")
    if args.rt is not None:  # the CPUs: the tier's own (the VM's), unless named
        argv += ["--rt", str(args.rt)]
        argv += ["--rt-cpus", ",".join(map(str, args.rt_cpus))] if args.rt_cpus else []
    argv += ["--keys", args.keys] if args.keys else ["--insecure"]  # as the host made them
    return argv


def _check_vm_results(run_dir: Path) -> None:
    """The VM writes to the host only inside the project (its read-write 9p share);
    elsewhere its /tmp, /run are its own tmpfs and the rest of / is read-only, so a run
    folder outside the project would vanish with the VM."""
    if not run_dir.is_relative_to(supervise.ROOT):
        raise NetsuspError(f"--results {run_dir.parent}: on the VM tier the run folder must "
                           f"be inside the project ({supervise.ROOT}), the only host folder the "
                           "VM writes to (docs/vm.md)")


def _wrapped(tier: Tier, argv: list[str], phases: supervise.PhaseTimes,
             run_dir: Path) -> tuple[int, float]:
    """Run the nodes-only launcher inside the VM or the namespace: (status, start epoch).

    It runs in a session of its own, dies with this process, and is stopped cleanly on
    SIGINT/SIGTERM: a SIGTERM into the namespace, the stop file into the VM (a signal
    cannot cross into it), then SIGKILL if it has not ended after a grace.
    """
    started = time.time()
    if tier is Tier.VM:
        print(f"netsusp: booting the VM{phases.about('vm:boot_s')}", flush=True)
    me = os.getpid()
    env = {**os.environ, host.PARENT_ENV: str(me)}
    proc = subprocess.Popen(wrapped_command(tier, argv), start_new_session=True, env=env,
                            preexec_fn=lambda: host.die_with_parent(parent=me))
    asked: dict[str, float] = {}

    def stop(signum: int, _frame: object) -> None:
        asked.setdefault("at", time.monotonic())
        if tier is not Tier.VM:
            proc.send_signal(signal.SIGTERM)
        elif (run_dir / STARTED_FILE).exists():
            (run_dir / STOP_FILE).touch()  # the nodes run: they stop cleanly, reports written
        else:  # still booting: nothing inside to save, the VM ends now (SIGKILL in 3 s)
            asked["booting"] = 1.0
            _signal_group(proc, signal.SIGTERM)

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    grace_s = 60.0 if tier is Tier.VM else 10.0  # the VM's nodes write their reports slowly
    try:
        while (rc := proc.poll()) is None:
            if "at" in asked and time.monotonic() - asked["at"] > (
                    3.0 if "booting" in asked else grace_s):
                _signal_group(proc, signal.SIGKILL)
            time.sleep(0.05)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return (130 if asked and rc != 0 else rc), started


def _signal_group(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Signal a process started in a session of its own, and everything it started."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def run(args: argparse.Namespace) -> int:
    """Validate, pick the transport, run the nodes (here or inside the tier), report."""
    started = time.time()
    # refused here, before any process starts; a design that cannot be computed too (inside
    # the tier the outer launcher has done that: no scipy there, docs/vm.md)
    scenario = load_scenario(args.scenario, design=not args.nodes_only)
    check_security(scenario, args.keys, args.insecure, keys_needed=args.nodes_only)
    if not args.nodes_only and scenario.vehicle is not None:
        vehicle_model(scenario)  # the car's designs that cannot be computed: refused here
    run_dir = _run_dir(args, scenario)
    tier, why = choose(args.transport, bus_config(args))
    phases = supervise.PhaseTimes()
    if args.restart and scenario.mode is not Mode.REALTIME:
        raise NetsuspError("--restart: only a realtime run can take a node back (lockstep "
                           "ends cleanly with partial results instead)")
    if args.rt is not None and scenario.mode is not Mode.REALTIME:
        if not args.nodes_only:
            print(f"netsusp: --rt: scenario {scenario.name} is lockstep (its gates open on "
                  "frames, not times): no effect, the nodes run under default scheduling",
                  flush=True)
        args.rt = None
    if not _inside(tier):
        assert tier is not None
        if tier is Tier.VM:
            _check_vm_results(run_dir)
        print(f"netsusp: {why}", flush=True)
        run_dir.mkdir(parents=True, exist_ok=True)
        args.keys = _keys(args, scenario, run_dir)
        for name in (STOP_FILE, STARTED_FILE, "launch.json"):  # launch.json: "it ended"
            (run_dir / name).unlink(missing_ok=True)
        rc, inner_started = _wrapped(tier, _inner_argv(args, tier, run_dir), phases, run_dir)
        if rc not in EXIT_OF.values():
            return rc
        if rc != 0 and not (run_dir / "plant.json").exists():
            return _failed(run_dir, rc)
        return _finish(scenario, run_dir, str(tier), started, phases, inner_started, rc,
                       source=Path(args.scenario))
    configs = _configs(args, tier, scenario)
    run_dir.mkdir(parents=True, exist_ok=True)
    if args.nodes_only:
        (run_dir / STARTED_FILE).touch()
    (run_dir / "launch.json").unlink(missing_ok=True)  # an earlier run's: not yet ended
    args.keys = _keys(args, scenario, run_dir)
    key = "vm" if os.environ.get("NETSUSP_IN_VM") else str(tier or "given")
    outcome = _run_nodes(args, scenario, run_dir, configs, key, phases)
    rc = EXIT_OF[outcome.kind]
    if outcome.kind == "interrupted":  # watch() has said what was lost or failed
        print(f"netsusp: {outcome.why}", file=sys.stderr, flush=True)
    if args.nodes_only:
        return rc
    if rc != 0 and not (run_dir / "plant.json").exists():
        return _failed(run_dir, rc)
    return _finish(scenario, run_dir, key, started, phases, status=rc,
                   source=Path(args.scenario))


def _run_nodes(args: argparse.Namespace, scenario: Scenario, run_dir: Path,
               configs: list[dict[str, Any]], key: str,
               phases: supervise.PhaseTimes) -> supervise.Outcome:
    """Start, record and watch the four nodes (restarting a lost one if asked)."""
    main = configs[0]
    print(f"netsusp: scenario {scenario.name} ({scenario.mode}, {scenario.n_ticks} ticks of "
          f"{scenario.sample_period_s} s, controller {scenario.controller}, "
          f"{scenario.frame_format} frames) on {main['interface']}:{main.get('channel')}"
          f"{' + ' + str(configs[1].get('channel')) if len(configs) > 1 else ''} -> {run_dir}",
          flush=True)
    if main["interface"] in host.UDP_INTERFACES:
        print(f"netsusp: {viewer_hint(os.getpid())}", flush=True)
    buses: list[can.BusABC] = []
    logger = can.Logger(str(run_dir / "bus.log"))
    progress = supervise.Progress(scenario, phases.get(f"{key}:first_tick_s"), args.keys)
    recorder: supervise.Recorder | None = None
    stop = {"flag": False}
    old = {s: signal.signal(s, lambda *_: stop.update(flag=True))
           for s in (signal.SIGINT, signal.SIGTERM)}
    stop_file = run_dir / STOP_FILE
    checked = [0.0]

    def interrupted() -> bool:  # a signal, or (inside the VM) the host's stop file
        if not stop["flag"] and time.monotonic() - checked[0] > 0.2:
            checked[0] = time.monotonic()
            stop["flag"] = stop_file.exists()
        return stop["flag"]

    procs: dict[str, subprocess.Popen[bytes]] = {}
    restarts: list[dict[str, Any]] = []
    started = time.time()
    try:
        for config in configs:
            try:
                buses.append(can.Bus(**config))
            except Exception as exc:  # each python-can backend raises its own types
                raise BusError(f"cannot open CAN bus {config['interface']}:"
                               f"{config.get('channel')}: {exc}") from exc
            host.deep_receive_queue(buses[-1])
        labels = [str(c.get("channel")) if c["interface"] == "socketcan" else f"udp{i}"
                  for i, c in enumerate(configs)]
        recorder = supervise.Recorder(list(zip(buses, labels, strict=True)), [logger, progress])
        recorder.start()
        commands = _node_commands(args, configs, Path(args.scenario).resolve(), run_dir)
        procs = supervise.start_nodes(commands, run_dir)

        def restart(lost: supervise.Outcome) -> subprocess.Popen[bytes] | None:
            name = lost.node
            if (not args.restart or name not in ("sensor", "controller")
                    or sum(r["node"] == name for r in restarts) >= MAX_RESTARTS):
                return None
            old_proc = procs[name]
            if old_proc.poll() is None:
                old_proc.kill()  # hung: it must not come back to life beside its successor
                old_proc.wait()
            boot = 1 + sum(r["node"] == name for r in restarts)  # SecOC: a new boot
            restarts.append({"node": name, "why": lost.why, "plant_tick": progress.tick,
                             "at": time.time(), "boot": boot})
            print(f"netsusp: restarting {name} (restart {len(restarts)})", flush=True)
            return supervise.start_nodes({name: [*commands[name], "--boot", str(boot)]},
                                         run_dir)[name]

        outcome = supervise.watch(procs, progress, interrupted, restart=restart)
    finally:
        supervise.terminate(procs)
        try:
            if recorder is not None:
                recorder.stop()
        finally:
            logger.stop()
            for bus in buses:
                bus.shutdown()
            for s, h in old.items():
                signal.signal(s, h)
    write_json(run_dir / "launch.json", {
        "tier": key, "started_at": started, "first_tick_at": progress.first_tick_epoch,
        "finished_at": time.time(), "outcome": outcome.kind, "why": outcome.why,
        "restarts": restarts, "keys": args.keys,
        "recorder": {"malformed": 0 if recorder is None else recorder.malformed}})
    if outcome.kind == "done" and progress.first_tick_at is not None:
        phases.save(**{f"{key}__first_tick_s": progress.first_tick_at - progress.started})
    return outcome


def _failed(run_dir: Path, status: int) -> int:
    for name in supervise.NODES:
        path = run_dir / f"{name}.log"
        tail = path.read_text(errors="replace").strip() if path.exists() else ""
        if tail and any(w in tail for w in ("ERROR", "Traceback")):
            print(f"netsusp: node {name}: " + " | ".join(tail.splitlines()[-3:]),
                  file=sys.stderr)
    print(f"netsusp: the run ended without the plant's report (exit {status}); what there "
          f"is: {run_dir}", file=sys.stderr)
    return status


def _finish(scenario: Scenario, run_dir: Path, key: str, started: float,
            phases: supervise.PhaseTimes, launched: float | None = None,
            status: int = 0, source: Path | None = None) -> int:
    """On the host: the offline prediction, the report, the plots, report.html, the
    verdict.  A run that ended early (``status`` != 0) is reported over the ticks it did,
    marked.  ``source``: the scenario file, copied into the run folder (``netsusp
    report`` reads it there)."""
    from . import report  # matplotlib and the simulator: only where the report is made

    if scenario.vehicle is not None:
        return _finish_vehicle(scenario, run_dir, started, launched, status, source)
    t0 = time.monotonic()
    print(f"netsusp: offline prediction and plots on the host"
          f"{phases.about('prediction_s')}", flush=True)
    try:
        if source is not None:
            report.save_scenario(run_dir, source)
        result, prediction = report.collect(scenario, run_dir)
        report.write(run_dir, result, prediction, scenario)
    except (OSError, NetsuspError, KeyError, ValueError) as exc:  # a node's report is bad
        print(f"netsusp-run: error: the run's reports in {run_dir}: {exc}", file=sys.stderr)
        return 1
    finish_s = time.monotonic() - t0
    sys.stdout.write(report.table(result))
    if result.interrupted:
        print(f"netsusp: partial run: {result.ticks_done} of {scenario.n_ticks} ticks "
              f"(metrics.json says \"interrupted\": true); exit {status or 1}; wrote "
              f"{run_dir / 'report.html'}")
        return status or 1
    timing = _timing(run_dir, started, finish_s, launched)
    if timing:
        print("timing: " + ", ".join(f"{k.replace('_', ' ')} {v:.1f} s" for k, v in
                                     timing.items()))
    phases.save(prediction_s=finish_s, **({"vm__boot_s": timing.get("into_the_vm")}
                                           if key == "vm" else {}))
    if result.verdict is not None:
        print(result.verdict.line())
    print(f"wrote {run_dir}/: report.html bus.log metrics.json timeseries.csv run.png"
          f"{' timing.json timing.png' if result.verdict else ''} and node logs")
    if result.mode is Mode.LOCKSTEP and result.max_relative_difference > LOCKSTEP_TOLERANCE:
        print(f"netsusp: the lockstep run differs from its offline prediction by "
              f"{result.max_relative_difference:.3g} (relative; at most "
              f"{LOCKSTEP_TOLERANCE:g} allowed): a frame that should not have been was applied"
              f" (exit {EXIT_DIFFERS})", file=sys.stderr)
        return EXIT_DIFFERS
    if (security := result.security)["alarm"]:
        events = "; ".join(f"{reason} " + ", ".join(f"{n} {frame}" for frame, n in frames.items())
                           for reason, frames in security["events"].items())
        print(f"netsusp: SECURITY ALARM raised by {', '.join(security['raised_by'])}: the run "
              f"saw an attack ({events}); exit {EXIT_ATTACK}", file=sys.stderr)
        return EXIT_ATTACK
    return EXIT_LATE if result.verdict is not None and not result.verdict.kept_time else 0


def _finish_vehicle(scenario: Scenario, run_dir: Path, started: float, launched: float | None,
                    status: int, source: Path | None) -> int:
    """:func:`_finish` for the full car: its four corners beside the offline prediction
    (:mod:`.vehicle_report`)."""
    from . import report, vehicle_report

    t0 = time.monotonic()
    print("netsusp: offline prediction of the full car on the host", flush=True)
    try:
        if source is not None:
            report.save_scenario(run_dir, source)
        result = vehicle_report.collect(scenario, run_dir)
        vehicle_report.write(run_dir, result)
    except (OSError, NetsuspError, KeyError, ValueError) as exc:  # a node's report is bad
        print(f"netsusp-run: error: the run's reports in {run_dir}: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write(vehicle_report.table(result))
    if result.interrupted:
        print(f"netsusp: partial run: {result.ticks_done} of {scenario.n_ticks} ticks; exit "
              f"{status or 1}")
        return status or 1
    timing = _timing(run_dir, started, time.monotonic() - t0, launched)
    if timing:
        print("timing: " + ", ".join(f"{k.replace('_', ' ')} {v:.1f} s" for k, v in
                                     timing.items()))
    print(f"wrote {run_dir}/: report.html bus.log metrics.json timeseries.csv and node logs")
    if result.verdict is not None:  # realtime: the wall clock's delays, not the prediction's
        print(result.verdict.line())
        return 0 if result.verdict.kept_time else EXIT_LATE
    if result.max_relative_difference > LOCKSTEP_TOLERANCE:
        print(f"netsusp: the lockstep run differs from its offline prediction by "
              f"{result.max_relative_difference:.3g} (relative; at most "
              f"{LOCKSTEP_TOLERANCE:g} allowed) (exit {EXIT_DIFFERS})", file=sys.stderr)
        return EXIT_DIFFERS
    return 0


def _timing(run_dir: Path, started: float, finish_s: float,
            launched: float | None) -> dict[str, float]:
    """Start-up and run times from the nodes' run (launch.json), for the last line [s]:
    epochs of this launcher and of the one inside the VM or namespace (one clock: the
    VM's is set from the host's at boot)."""
    try:
        inner = json.loads((run_dir / "launch.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    out: dict[str, float] = {}
    if inner.get("first_tick_at"):
        out["first_tick_after"] = inner["first_tick_at"] - started
        out["ticks"] = inner["finished_at"] - inner["first_tick_at"]
    if launched is not None:
        into = "into_the_vm" if inner.get("tier") == "vm" else "into_the_namespace"
        out[into] = inner["started_at"] - launched  # boot and the inner launcher's imports
    out["prediction_and_plots"] = finish_s
    out["total"] = time.time() - started
    return {k: v for k, v in out.items() if v >= 0}


@contextmanager
def _telemetry(args: argparse.Namespace) -> Iterator[None]:
    """``--mqtt``: the telemetry process, on this host, following the run's bus.log on any
    tier; stopped (SIGTERM: it reads the log to its end, publishes the summary) after the
    run's report is written.  Its own session: a Ctrl-C reaches it only through us."""
    if args.mqtt is None or args.nodes_only:  # --mqtt "" is the default broker
        yield
        return
    try:  # the folder's name only: run() computes (and checks) the design
        scenario = load_scenario(args.scenario, design=False)
        run_dir = _run_dir(args, scenario)
    except NetsuspError:  # run() says why
        yield
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "bus.log").unlink(missing_ok=True)  # an earlier run's, under the same name
    keys = None
    if scenario.frame_format is FrameFormat.FD and not args.insecure:
        keys = str(Path(args.keys).resolve()) if args.keys else str(run_dir / "run.keys.json")
    command = [sys.executable, "-m", "netsusp_nodes.watch.telemetry", "--scenario",
               str(Path(args.scenario).resolve()), "--follow", str(run_dir / "bus.log"),
               "--run-dir", str(run_dir), "--mqtt", args.mqtt, "--log-level", args.log_level,
               *(["--keys", keys] if keys else [])]
    with open(run_dir / "telemetry.log", "wb") as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True,
                                env={**os.environ, host.PARENT_ENV: str(os.getpid())})
    broker = "{}:{}".format(*parse_broker(args.mqtt))
    print(f"netsusp: MQTT telemetry to {broker}, topics netsusp/{run_dir.name}/# "
          "(docs/telemetry.md)", flush=True)
    try:
        yield
    finally:
        supervise.terminate({"telemetry": proc}, grace_s=20.0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``netsusp-run`` / ``make run``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    require_channel(parser, args, "gateway")
    if not args.run_id and not args.nodes_only:  # the run folder, named once for all
        try:
            args.run_id = _run_dir(args, load_scenario(args.scenario, design=False)).name
        except NetsuspError:
            pass  # run() says why
    if args.mqtt is not None:
        try:
            parse_broker(args.mqtt)
        except NetsuspError as exc:
            parser.error(str(exc))
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)  # backends warn at import time
    try:
        with _telemetry(args):
            return run(args)
    except BusError as exc:
        print(f"netsusp-run: error: {exc}", file=sys.stderr)
        return 3
    except NetsuspError as exc:
        print(f"netsusp-run: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
