"""What every node shares: bus options, opening the bus, the receive loop, sending, status.

A node is a thin adapter: frames in -> :class:`netsusp_core.protocol.Codec` ->
netsusp_core -> Codec -> frames out.  This module holds the plumbing so that each
node module reads as its decode -> core -> encode logic only.

Nodes take a ready-made :class:`can.BusABC`: tests hand them python-can's virtual bus,
production a socketcan (or any other python-can) bus.  Reception goes through
python-can's :class:`can.Notifier` into a :class:`can.BufferedReader`; the node's own
loop is single-threaded.
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from netsusp_core.errors import BusError, BusTimeoutError, NetsuspError
from netsusp_core.protocol import Codec, DecodeResult, NodeId, NodeState, NodeStatus
from netsusp_core.scenario import load_scenario

__all__ = [
    "add_common_arguments",
    "open_bus",
    "NodeIO",
    "TimingStats",
    "node_main",
    "STATUS_PERIOD_S",
    "BARRIER_TIMEOUT_S",
]

log = logging.getLogger("netsusp.nodes")

#: NODE_STATUS period in realtime mode (the DBC's GenMsgCycleTime); in lockstep every
#: node sends NODE_STATUS once per tick, and it doubles as the barrier.
STATUS_PERIOD_S = 0.1
#: How long a lockstep node waits for the frame that ends its barrier.
BARRIER_TIMEOUT_S = 30.0
#: Max E2E counter jump accepted: the injector drops and reorders frames by design
#: (buffer window), so every jump 1..14 is legitimate; duplicates stay REPEATED.
MAX_DELTA_COUNTER = 14


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's standard bus options plus the scenario and the run directory."""
    parser.add_argument("--scenario", required=True, help="scenario TOML file")
    parser.add_argument(
        "--interface",
        "-i",
        default=None,
        help="python-can interface (default: $CAN_INTERFACE or config file, else socketcan)",
    )
    parser.add_argument(
        "--channel",
        "-c",
        default=None,
        help="CAN channel (default: $CAN_CHANNEL or config file, else vcan0)",
    )
    parser.add_argument("--bitrate", "-b", type=int, default=None, help="bit rate [bit/s]")
    parser.add_argument(
        "--bus-config",
        default=None,
        help="python-can configuration file (as ~/.canrc; also $CAN_CONFIG)",
    )
    parser.add_argument("--bus-kwargs", default=None, help="extra bus arguments as a JSON object")
    parser.add_argument("--run-dir", default=None, help="directory for this node's outputs")
    parser.add_argument("--log-level", default=os.environ.get("NETSUSP_LOG_LEVEL", "INFO"))


def open_bus(args: argparse.Namespace, can_filters: list[dict[str, Any]] | None) -> can.BusABC:
    """Open the bus named by ``args`` (python-can config resolution); BusError if it fails."""
    kwargs: dict[str, Any] = {}
    if args.bus_kwargs:
        try:
            kwargs = dict(json.loads(args.bus_kwargs))
        except (ValueError, TypeError) as exc:
            raise BusError(f"--bus-kwargs must be a JSON object, got {args.bus_kwargs!r}") from exc
    if args.bitrate is not None:
        kwargs["bitrate"] = args.bitrate
    given = {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v}
    try:
        # Flags win over $CAN_INTERFACE / $CAN_CHANNEL / $CAN_CONFIG / ~/.canrc.
        config = can.util.load_config(path=args.bus_config, config=given)
    except can.CanInterfaceNotImplementedError:
        config = dict(given)  # nothing configured anywhere: the defaults below
    except (OSError, ValueError) as exc:
        raise BusError(f"cannot read the bus configuration: {exc}") from exc
    interface = config.get("interface") or "socketcan"
    channel = config.get("channel") or "vcan0"
    try:
        return can.Bus(
            interface=interface,
            channel=channel,
            can_filters=can_filters,
            receive_own_messages=False,
            **kwargs,
        )
    except (OSError, can.CanError, ValueError, ImportError) as exc:
        hint = ""
        if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            hint = " (this kernel has no SocketCAN: use scripts/vcan_vm.sh or `make run`)"
        elif isinstance(exc, OSError) and exc.errno in (errno.ENODEV, errno.ENXIO):
            hint = f" (no interface {channel}: run scripts/setup_vcan.sh {channel})"
        raise BusError(f"cannot open CAN bus {interface}:{channel}: {exc}{hint}") from exc


@dataclass
class TimingStats:
    """Lateness of scheduled events [s]: jitter and deadline misses (reported, not asserted)."""

    deadline_s: float
    lateness: list[float] = field(default_factory=list)
    intervals: list[float] = field(default_factory=list)
    _last: float | None = None

    def mark(self, scheduled: float, actual: float) -> bool:
        """Record one event; True if it missed its deadline."""
        late = actual - scheduled
        self.lateness.append(late)
        if self._last is not None:
            self.intervals.append(actual - self._last)
        self._last = actual
        return late > self.deadline_s

    def interval(self, actual: float) -> None:
        """Record an arrival time only (inter-arrival jitter)."""
        if self._last is not None:
            self.intervals.append(actual - self._last)
        self._last = actual

    def summary(self) -> dict[str, float]:
        lat = np.array(self.lateness) if self.lateness else np.zeros(1)
        itv = np.array(self.intervals) if self.intervals else np.zeros(1)
        return {
            "events": float(len(self.lateness) or len(self.intervals)),
            "lateness_median_ms": float(np.median(lat) * 1e3),
            "lateness_p99_ms": float(np.percentile(lat, 99) * 1e3),
            "lateness_max_ms": float(lat.max() * 1e3),
            "deadline_misses": float(np.count_nonzero(lat > self.deadline_s)),
            "interval_mean_ms": float(itv.mean() * 1e3),
            "interval_std_ms": float(itv.std() * 1e3),
            "interval_max_ms": float(itv.max() * 1e3),
        }


class NodeIO:
    """One node's bus plumbing: Notifier + BufferedReader in, E2E-protected frames out.

    Parameters
    ----------
    bus : can.BusABC
        Ready-made bus (virtual in tests, socketcan in production).
    node : NodeId
    codec : Codec
        The node's codec (its E2E sender counters and receiver state).
    stop : threading.Event
        Set by a signal handler or a test to end the node's loop cleanly.
    """

    def __init__(
        self,
        bus: can.BusABC,
        node: NodeId,
        codec: Codec,
        stop: threading.Event,
        other_buses: Sequence[can.BusABC] = (),
    ):
        self.bus = bus
        self.node = node
        self.codec = codec
        self.stop = stop
        self.reader = can.BufferedReader()
        # One Notifier over every bus the node listens to (the injector as a gateway).
        self.notifier = can.Notifier([bus, *other_buses], [self.reader], timeout=0.05)
        self.bus_errors = 0
        self.e2e_errors = 0
        self.deadline_misses = 0
        self.state = NodeState.STARTING
        self.tick = 0
        self._last_status = -1e9

    # -- receiving ---------------------------------------------------------
    def receive(self, timeout: float) -> tuple[can.Message, DecodeResult] | None:
        """Next frame decoded and checked (None on timeout); rejected frames are counted."""
        msg = self.reader.get_message(timeout=timeout)
        if msg is None:
            return None
        result = self.codec.decode(msg, reference_tick=self.tick)
        if not result.ok:
            if result.status is not None:
                self.e2e_errors += 1
            log.debug("%s: rejected frame: %s", self.node.name, result.detail)
        return msg, result

    def drain(self, handle: Callable[[can.Message, DecodeResult], None]) -> None:
        """Handle every frame already received (a late realtime tick must not skip them)."""
        while (got := self.receive(0.0)) is not None:
            handle(*got)

    def wait_for(
        self,
        done: Callable[[], bool],
        handle: Callable[[can.Message, DecodeResult], None],
        timeout: float,
        what: str,
    ) -> None:
        """Handle frames until ``done()``; BusTimeoutError naming ``what`` after ``timeout``."""
        deadline = time.monotonic() + timeout
        while not done():
            if self.stop.is_set():
                raise KeyboardInterrupt
            left = deadline - time.monotonic()
            if left <= 0:
                raise BusTimeoutError(
                    f"{self.node.name}: waited {timeout:.0f} s for {what} (tick {self.tick})"
                )
            got = self.receive(min(left, 0.1))
            if got is not None:
                handle(*got)

    # -- sending -----------------------------------------------------------
    def send(self, frames: Iterable[can.Message], bus: can.BusABC | None = None) -> None:
        """Send frames in order (on ``bus``, default the node's); retries SocketCAN ENOBUFS."""
        bus = bus or self.bus
        for f in frames:
            for attempt in range(200):
                try:
                    bus.send(f, timeout=0.5)
                    break
                except can.CanOperationError as exc:
                    if getattr(
                        exc, "error_code", None
                    ) == errno.ENOBUFS or "No buffer space" in str(exc):
                        time.sleep(0.0005 * (attempt + 1))
                        continue
                    self.bus_errors += 1
                    raise BusError(f"{self.node.name}: send failed: {exc}") from exc
            else:
                self.bus_errors += 1
                raise BusError(f"{self.node.name}: TX queue full for 10 s (ENOBUFS)")

    def status(
        self, state: NodeState | None = None, tick: int | None = None, *, force: bool = True
    ) -> None:
        """Publish NODE_STATUS (every call when ``force``, else at most every 100 ms)."""
        now = time.monotonic()
        if not force and now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        if state is not None:
            self.state = state
        if tick is not None:
            self.tick = tick
        self.send(
            self.codec.encode(
                NodeStatus(
                    self.node,
                    self.state,
                    self.tick,
                    e2e_errors=self.e2e_errors,
                    deadline_misses=self.deadline_misses,
                    bus_errors=self.bus_errors,
                )
            )
        )

    def close(self) -> None:
        """Stop the Notifier (before the caller shuts the bus down)."""
        self.notifier.stop()


def write_json(run_dir: Path | None, name: str, data: dict[str, Any]) -> None:
    if run_dir is None:
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / name).write_text(json.dumps(data, indent=1, default=float), encoding="utf-8")


NodeFactory = Callable[..., Any]


def node_main(
    name: str,
    description: str,
    factory: NodeFactory,
    filters: Callable[[Codec], list[dict[str, Any]]],
    argv: Sequence[str] | None = None,
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
) -> int:
    """Entry point of a node process: parse, validate, open the bus, run, shut down.

    Exit status: 0 done, 1 runtime failure (bus or barrier timeout), 2 bad scenario,
    3 bus could not be opened, 130 interrupted.
    """
    parser = argparse.ArgumentParser(prog=f"python -m nodes.{name}", description=description)
    add_common_arguments(parser)
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stderr,
        format=f"%(asctime)s {name:10s} %(levelname)s %(message)s",
    )
    try:
        scenario = load_scenario(args.scenario)
    except NetsuspError as exc:
        log.error("%s", exc)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        bus = open_bus(args, filters(Codec()))
    except BusError as exc:
        log.error("%s", exc)
        return 3
    node = None
    try:
        node = factory(bus, scenario, stop, Path(args.run_dir) if args.run_dir else None, args=args)
        node.run()
        return 0
    except KeyboardInterrupt:
        log.info("interrupted")
        return 130
    except NetsuspError as exc:
        log.error("%s", exc)
        return 1
    finally:
        if node is not None:
            node.io.close()
            for extra in getattr(node, "extra_buses", ()):
                extra.shutdown()
        bus.shutdown()
        logging.shutdown()
