"""Command line of the node processes, on python-can's own bus options.

Every node takes ``--scenario`` and python-can's ``-i/--interface``, ``-c/--channel``,
``-b/--bitrate``, ``--fd``, ``--data-bitrate``, ``--timing`` and ``--bus-kwargs``
(:func:`can.cli.add_bus_arguments`); what is not given comes from python-can's own
configuration ($CAN_INTERFACE, $CAN_CHANNEL, $CAN_BITRATE, ~/can.conf, or the file of
``--bus-config``), and when nothing is configured anywhere netsusp uses socketcan on
vcan0.  Exit status: 0 done, 1 runtime failure, 2 bad input (one line), 3 the bus
could not be opened (one line, saying why), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import logging
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import can
import can.cli
import numpy as np

from netsusp_core import __version__
from netsusp_core.errors import BusError, NetsuspError
from netsusp_core.files import write_json, write_timeseries
from netsusp_core.protocol import NodeId
from netsusp_core.scenario import FrameFormat, Mode, Scenario, load_scenario

from . import host, realtime
from .clocks import clock_for, tune_for_realtime
from .keyfile import Security, claim_trip, load_keyring

if TYPE_CHECKING:
    from .base import Node
    from .reports import NodeReport

__all__ = ["OneLineParser", "add_node_arguments", "require_channel", "bus_config", "open_bus", "bus_argv",
           "node_main"]

log = logging.getLogger("netsusp.nodes")

#: The nodes that need the scenario's design computed at start (the controller's gains, the
#: plant's model); the sensor and the injector do not, so they never load scipy (under qemu
#: its import alone takes ~10 s: docs/vm.md).
DESIGNING = frozenset({NodeId.PLANT, NodeId.CONTROLLER})


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


BUS_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs")


def add_node_arguments(parser: argparse.ArgumentParser, *, run_dir: bool = True) -> None:
    """--scenario, --log-level, --bus-config, --version, --insecure and python-can's bus
    options; with ``run_dir`` (a node) --run-dir, --profile, --keys, --boot, --rt, --rt-cpu."""
    parser.add_argument("--scenario", required=True, help="scenario TOML file (scenarios/)")
    if run_dir:
        parser.add_argument("--run-dir", help="write this node's report (and the plant's "
                            "timeseries.csv) into this folder")
    parser.add_argument("--log-level", default=os.environ.get("NETSUSP_LOG_LEVEL", "INFO"),
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"), type=str.upper,
                        help="logging level (default $NETSUSP_LOG_LEVEL or INFO)")
    parser.add_argument("--bus-config", metavar="FILE",
                        help="python-can configuration file, as ~/can.conf")
    parser.add_argument("--version", action="version", version=f"netsusp {__version__}")
    parser.add_argument("--insecure", action="store_true", help="E2E only, no SecOC: for "
                        "rehearsing against a legacy ECU (classic frames need it); anyone "
                        "on the bus can then command the actuator (docs/security.md)")
    if run_dir:
        parser.add_argument("--profile", metavar="FILE", help="write a cProfile of the node's "
                            "run loop to FILE (python -m pstats FILE)")
        parser.add_argument("--keys", metavar="FILE", default=os.environ.get("NETSUSP_KEYS"),
                            help="SecOC key file (netsusp keygen; CAN FD scenarios): sign "
                            "and verify frames (default $NETSUSP_KEYS)")
        parser.add_argument("--boot", type=int, default=0, help="SecOC boot counter within "
                            "the run's trip (0..15): a restarted node uses the next one")
        realtime.add_rt_arguments(parser, launcher=False)
    can.cli.add_bus_arguments(parser)


#: Said once by whatever runs a run with ``--insecure``.
INSECURE = ("--insecure: frames carry E2E only, not authenticated: any process on the bus can "
            "command the actuator (rehearsing against a legacy ECU; docs/security.md)")


def check_security(scenario: Scenario, keys: str | None, insecure: bool, *,
                   keys_needed: bool = True) -> None:
    """NetsuspError (one line) unless the options authenticate the run or ``--insecure``
    says it need not be: classic frames carry no MAC, so they need ``--insecure``; CAN FD
    needs ``--keys`` (``keys_needed``: a node; the launcher makes fresh ones) or
    ``--insecure``."""
    name, classic = scenario.name, scenario.frame_format is not FrameFormat.FD
    if insecure and keys:
        raise NetsuspError(f"--insecure and --keys {keys}: choose one")
    if classic and keys:
        raise NetsuspError(f"--keys {keys}: scenario {name} has classic frames, which have no "
                           'room for a MAC (frame_format = "fd"; docs/security.md)')
    if classic and not insecure:
        raise NetsuspError(f"scenario {name} has classic frames: E2E only, no room for a MAC; "
                           "run it with --insecure (rehearsing a legacy ECU) or set "
                           'frame_format = "fd" (docs/security.md)')
    if keys_needed and not classic and not keys and not insecure:
        raise NetsuspError(f"scenario {name} has CAN FD frames, which are authenticated: "
                           "--keys FILE (netsusp keygen) or --insecure (E2E only)")


def _given(args: argparse.Namespace, prefix: str | None) -> dict[str, Any]:
    ns = vars(args)
    return {k: ns[f"{prefix}_{k}" if prefix else k] for k in BUS_KEYS
            if (f"{prefix}_{k}" if prefix else k) in ns}


def require_channel(parser: argparse.ArgumentParser, args: argparse.Namespace,
                    prefix: str) -> None:
    """A ``--<prefix>-...`` bus option without ``--<prefix>-channel`` is a usage error."""
    given = _given(args, prefix)
    if given and "channel" not in given:
        flags = ", ".join(f"--{prefix}-{k.replace('_', '-')}" for k in given)
        parser.error(f"{flags} needs --{prefix}-channel (the second bus)")


def bus_config(args: argparse.Namespace, prefix: str | None = None) -> dict[str, Any]:
    """The bus the options describe: flags, then python-can's configuration, then vcan0.

    A ``prefix`` bus (``--gateway-channel`` ...) takes what it does not give from the
    main bus.  Raises BusError if ``--bus-config`` names no file.
    """
    path = getattr(args, "bus_config", None)
    if path and not Path(path).is_file():
        raise BusError(f"--bus-config {path}: no such file")
    config = _given(args, prefix)
    sources = [can.util.load_environment_config(), can.util.load_file_config(path)]
    if prefix:
        sources.insert(0, bus_config(args))
    for source in sources:
        for key, value in source.items():
            config.setdefault(key, value)
    config.setdefault("interface", "socketcan")
    if config["interface"] == "socketcan":
        config.setdefault("channel", "vcan0")
    kwargs = config.pop("bus_kwargs", {})
    return {**config, **kwargs}


def open_bus(args: argparse.Namespace, prefix: str | None = None, *,
             fd: bool = False, deep_queue: bool = True) -> can.BusABC:
    """Open the bus of :func:`bus_config` (``fd``: with CAN FD frames, as an FD scenario
    needs); BusError naming it and why if that fails.

    ``deep_queue``: an 8 MiB receive queue (:func:`~netsusp_nodes.host.deep_receive_queue`),
    for lockstep and for watching, where no frame may be lost; a realtime node keeps the
    kernel's default, which sheds a flood's backlog instead of working through stale frames
    after their deadlines."""
    config = bus_config(args, prefix) | ({"fd": True} if fd else {})
    where = f"{config['interface']}:{config.get('channel')}"
    if config["interface"] in host.UDP_INTERFACES:
        try:
            host.check_udp_allowed()
        except host.NamespaceError as exc:
            raise BusError(f"cannot open CAN bus {where}: {exc.strerror}") from None
    try:
        bus = can.Bus(**config)
    except Exception as exc:  # each python-can backend raises its own types
        hint = ""
        if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            hint = " (this kernel has no SocketCAN: make run uses a VM, docs/vm.md)"
        elif isinstance(exc, OSError) and exc.errno in (errno.ENODEV, errno.ENXIO):
            hint = f" (no interface {config.get('channel')}: scripts/setup_vcan.sh)"
        elif isinstance(exc, ImportError | NameError):  # e.g. kvaser without canlib
            hint = f" (python-can's {config['interface']} backend lacks its driver library)"
        raise BusError(f"cannot open CAN bus {where}: {exc}{hint}") from exc
    if deep_queue:
        host.deep_receive_queue(bus)
    return bus


def bus_argv(config: dict[str, Any], prefix: str | None = None) -> list[str]:
    """Command-line options that open the bus of a :func:`bus_config` result."""
    flag = "--" + (f"{prefix}-" if prefix else "")
    out: list[str] = []
    kwargs = {}
    for key, value in config.items():
        if key == "fd":
            out += [f"{flag}fd"] if value else []
        elif key == "timing":
            out += [f"{flag}timing", *(f"{k}={v}" for k, v in dict(value).items())]
        elif key in BUS_KEYS:
            out += [f"{flag}{key.replace('_', '-')}", str(value)]
        elif value is not None:
            kwargs[key] = value
    if kwargs:
        out += [f"{flag}bus-kwargs", *(f"{k}={v}" for k, v in kwargs.items())]
    return out


def _rt(args: argparse.Namespace, scenario: Scenario) -> list[str]:
    """``--rt``: SCHED_FIFO, mlockall, the CPU (:mod:`.realtime`); what was refused.  A
    lockstep run's gates open on frames, not times: there it is said once and not applied
    (a lockstep node never waits for time, and at SCHED_FIFO it would take the CPUs from
    the launcher)."""
    if args.rt is None:
        return []
    if scenario.mode is not Mode.REALTIME:
        log.info("--rt: scenario %s is lockstep: no effect (default scheduling)", scenario.name)
        return []
    refused = realtime.apply(args.rt, args.rt_cpu)
    log.info("--rt: running under %s", realtime.policy(refused))
    return refused


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _write_report(node: Node, run_dir: str | None, scenario_period_s: float,
                  refused: Sequence[str] = ()) -> None:
    """The node's report (and the plant's time series) into ``run_dir``, if given, with
    the scheduling the node ran under as the kernel says (``refused``: what --rt asked
    for and did not get)."""
    if not run_dir:
        return
    name = node.node_id.name.lower()
    report = dataclasses.replace(node.report(), scheduling=realtime.policy(refused))
    write_json(Path(run_dir) / f"{name}.json", report.to_json())
    if columns := node.outputs():
        t = next(iter(columns.values()))
        ticks = np.arange(len(t), dtype=np.float64)
        write_timeseries(Path(run_dir) / "timeseries.csv", scenario_period_s * ticks, columns)


def _run(node: Node, profile: str | None) -> NodeReport:
    if not profile:
        return node.run()
    import cProfile

    with cProfile.Profile(time.process_time) as prof:  # CPU, not waiting
        try:
            return node.run()
        finally:
            prof.dump_stats(profile)


def _partial(node: Node | None, run_dir: str | None, period_s: float, status: int,
             refused: Sequence[str] = ()) -> int:
    """Write what the node did so far, marked ``interrupted``; ``status`` to exit with."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut it short
    if node is not None:
        node.interrupted = True
        try:
            _write_report(node, run_dir, period_s, refused)
        except (OSError, NetsuspError, ValueError) as exc:
            log.error("could not write the partial report: %s", exc)
    return status


def node_main(cls: type[Node], doc: str | None, argv: list[str] | None = None) -> int:
    """Entry point of a node process: parse, validate, open the buses, run, shut down."""
    name = cls.node_id.name.lower()
    parser = OneLineParser(prog=f"netsusp-{name}", description=(doc or "").splitlines()[0])
    add_node_arguments(parser)
    for prefix in cls.extra_buses:
        can.cli.add_bus_arguments(parser, prefix=prefix)
    args = parser.parse_args(argv)
    for prefix in cls.extra_buses:
        require_channel(parser, args, prefix)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format=f"%(asctime)s {name:10s} %(levelname)s %(message)s")
    logging.getLogger("can").setLevel(logging.ERROR)  # backends warn at import time
    try:
        scenario = load_scenario(args.scenario, design=cls.node_id in DESIGNING)
        security = None
        check_security(scenario, args.keys, args.insecure)
        if not args.insecure:
            assert args.keys  # (check_security)
            ring = load_keyring(args.keys, cls.node_id, scenario.dbc_path)
            for warning in ring.warnings:
                log.warning("%s", warning)
            security = Security(ring, cls.node_id, boot=args.boot)
            claim_trip(args.keys, ring.trip, name, args.boot)  # freshness never repeats
    except NetsuspError as exc:
        log.error("%s", exc)
        return 2
    signal.signal(signal.SIGTERM, _interrupt)
    host.die_with_parent()  # SIGTERM when the launcher dies, even by SIGKILL
    buses: list[can.BusABC] = []
    node, refused = None, list[str]()
    try:
        try:
            fd = scenario.frame_format is FrameFormat.FD
            deep = scenario.mode is not Mode.REALTIME
            buses.append(open_bus(args, fd=fd, deep_queue=deep))
            buses += [open_bus(args, prefix, fd=fd, deep_queue=deep) for prefix in cls.extra_buses
                      if _given(args, prefix).get("channel")]
        except BusError as exc:
            log.error("%s", exc)
            return 3
        if args.insecure:  # said once the node runs (a bus error says only that)
            log.warning("%s", INSECURE)
        if scenario.mode is Mode.REALTIME:
            log.info("realtime: %s", ", ".join(tune_for_realtime()) or "default scheduling")
        node = cls(buses[0], scenario, clock_for(scenario), buses[1:], security)
        refused = _rt(args, scenario)  # after the set-up: the design is not run at FIFO
        _run(node, args.profile)
        _write_report(node, args.run_dir, scenario.sample_period_s, refused)
        return 0
    except KeyboardInterrupt:
        log.info("interrupted at tick %d: writing a partial report", node.tick if node else 0)
        return _partial(node, args.run_dir, scenario.sample_period_s, 130, refused)
    except NetsuspError as exc:
        log.error("%s", exc)
        return _partial(node, args.run_dir, scenario.sample_period_s, 1, refused)
    finally:
        if node is not None:
            node.close()
        for bus in buses:
            bus.shutdown()

