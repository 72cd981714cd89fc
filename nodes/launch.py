"""``make run``: the four nodes as separate processes on one SocketCAN bus.

Validates the scenario before anything starts, records every frame on the bus to
``results/<run-id>/bus.log`` (candump -L format), shows live progress, stops every
node cleanly at the end or on Ctrl-C, and prints the run's row beside the offline
prediction of netsusp_core (same scenario, same seed, the DBC's quantisation).

Where the kernel has no SocketCAN it re-runs itself inside the qemu VM of
``scripts/vcan_vm.sh`` and says so.

    python -m nodes.launch --scenario scenarios/table2_a.toml [--channel vcan0]
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from netsusp_core.errors import NetsuspError
from netsusp_core.metrics import summarise
from netsusp_core.protocol import (
    Codec,
    FaultStats,
    NodeId,
    NodeStatus,
    PlantTruthPart,
    force_quantiser,
    road_quantiser,
    state_quantiser,
)
from netsusp_core.scenario import Scenario, load_scenario
from netsusp_core.simulator import BatchResult, simulate

log = logging.getLogger("netsusp.launch")
ROOT = Path(__file__).resolve().parent.parent
NODES = ("sensor", "controller", "injector", "plant")  # the plant (time master) last


def socketcan_state(channel: str) -> str:
    """'ok', 'no-socketcan' (kernel without AF_CAN) or 'no-interface'."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)  # type: ignore[attr-defined]
    except (OSError, AttributeError) as exc:
        if isinstance(exc, AttributeError) or exc.errno in (
            errno.EAFNOSUPPORT,
            errno.EPROTONOSUPPORT,
        ):
            return "no-socketcan"
        raise
    try:
        s.bind((channel,))
    except OSError:
        return "no-interface"
    finally:
        s.close()
    return "ok"


class Progress(can.Listener):
    """Decodes what the nodes say on the bus: tick, drops, running RMS of SD and TD."""

    def __init__(self, n_ticks: int) -> None:
        self.codec = Codec()
        self.n = n_ticks
        self.tick = -1
        self.faults: dict[int, FaultStats] = {}
        self.sd2 = self.td2 = 0.0
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        res = self.codec.decode(msg, check=False, reference_tick=max(self.tick, 0))
        rec = res.record
        if isinstance(rec, NodeStatus) and rec.node is NodeId.PLANT:
            self.tick = max(self.tick, rec.tick)
        elif isinstance(rec, FaultStats):
            self.faults[int(rec.channel)] = rec
        elif isinstance(rec, PlantTruthPart) and rec.part == 0:
            self.sd2 += rec.values[0] ** 2
            self.td2 += rec.values[1] ** 2
            self.count += 1

    def line(self) -> str:
        drops = sum(f.dropped for f in self.faults.values())
        n = max(self.count, 1)
        return (
            f"tick {max(self.tick, 0):5d}/{self.n}  dropped frames {drops:5d}  "
            f"running RMS SD {math.sqrt(self.sd2 / n):.5f} m  TD {math.sqrt(self.td2 / n):.5f} m"
        )


def offline_prediction(
    scenario: Scenario, road_information: str | None = None
) -> tuple[dict[str, float], BatchResult]:
    """netsusp_core's run of the same scenario and seed, through the DBC's quantisation."""
    spec = scenario.loop_spec()
    law = scenario.design(spec.system).law
    res = simulate(
        spec,
        law,
        seeds=[scenario.seed],
        quantise_state=state_quantiser(),
        quantise_force=force_quantiser(),
        quantise_road=road_quantiser(),
        road_information=road_information or scenario.road_information,
    )
    m, _ = summarise(res.metrics(scenario.weights))
    return m.as_dict(), res


def _terminate(procs: dict[str, subprocess.Popen[bytes]], grace_s: float = 5.0) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)  # refused here, before any process starts
    scenario.design()  # a design that cannot be computed is refused here too
    state = socketcan_state(args.channel) if args.interface == "socketcan" else "ok"
    if state == "no-interface":
        subprocess.run([str(ROOT / "scripts" / "setup_vcan.sh"), args.channel], check=False)
        state = socketcan_state(args.channel)
    if state == "no-socketcan":
        if os.environ.get("NETSUSP_IN_VM") or args.no_vm:
            log.error("this kernel has no SocketCAN (AF_CAN unsupported)")
            return 3
        print(
            "netsusp: this kernel has no SocketCAN; running the nodes inside a qemu VM "
            "with real vcan (scripts/vcan_vm.sh, first boot builds the image)",
            flush=True,
        )
        cmd = [
            str(ROOT / "scripts" / "vcan_vm.sh"),
            sys.executable,
            "-m",
            "nodes.launch",
            *sys.argv[1:],
        ]
        return subprocess.call(cmd)
    if state != "ok":
        log.error(
            "CAN interface %s is not available (scripts/setup_vcan.sh %s)",
            args.channel,
            args.channel,
        )
        return 3
    run_id = args.run_id or f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.results) / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    gateway = args.gateway_channel
    if gateway and args.interface == "socketcan" and socketcan_state(gateway) != "ok":
        subprocess.run([str(ROOT / "scripts" / "setup_vcan.sh"), gateway], check=False)
    where = f"{args.interface}:{args.channel}"
    if gateway:
        where += f" + {gateway} (injector as gateway)"
    print(
        f"netsusp: scenario {scenario.name} ({scenario.mode}, {scenario.n_ticks} ticks of "
        f"{scenario.sample_period_s} s, controller {scenario.controller}) on "
        f"{where} -> {run_dir}",
        flush=True,
    )
    buses = [can.Bus(interface=args.interface, channel=c) for c in (args.channel, gateway) if c]
    progress = Progress(scenario.n_ticks)
    logger = can.Logger(str(run_dir / "bus.log"))
    notifier = can.Notifier(buses, [logger, progress])
    procs: dict[str, subprocess.Popen[bytes]] = {}
    interrupted = False

    def on_signal(signum: int, _frame: object) -> None:
        nonlocal interrupted
        interrupted = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for name in NODES:
            cmd = [
                sys.executable,
                "-m",
                f"nodes.{name}",
                "--scenario",
                str(args.scenario),
                "--interface",
                args.interface,
                "--channel",
                # Gateway layout: plant and sensor on --channel, the controller on the
                # second bus, the injector on both.
                gateway if (gateway and name == "controller") else args.channel,
                "--run-dir",
                str(run_dir),
                "--log-level",
                args.log_level,
            ]
            if gateway and name == "injector":
                cmd += ["--gateway-channel", gateway]
            err = (run_dir / f"{name}.log").open("wb")
            # Own session: a terminal Ctrl-C reaches the launcher, which stops the
            # nodes with SIGTERM in order and reaps them (no orphans).
            procs[name] = subprocess.Popen(
                cmd, cwd=ROOT, stdout=err, stderr=err, start_new_session=True
            )
        last, shown = 0.0, ""
        tty = sys.stdout.isatty()
        print("netsusp: nodes starting (each loads numpy/scipy/cantools first)", flush=True)
        while any(p.poll() is None for p in procs.values()):
            if interrupted:
                print("\nnetsusp: interrupted: stopping the nodes", flush=True)
                break
            failed = [n for n, p in procs.items() if p.poll() not in (None, 0)]
            if failed:
                break
            now = time.monotonic()
            line = progress.line()
            # a TTY gets a live line; a log gets a line when something moved (or every 60 s)
            if (tty and now - last > 0.5) or (
                not tty and (line != shown and now - last > 5.0 or now - last > 60.0)
            ):
                print(("\r" if tty else "") + line, end="" if tty else "\n", flush=True)
                last, shown = now, line
            time.sleep(0.05)
        if tty:
            print("\r" + progress.line(), flush=True)
    finally:
        _terminate(procs)
        notifier.stop()
        logger.stop()
        for b in buses:
            b.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    codes = {n: p.returncode for n, p in procs.items()}
    bad = {n: c for n, c in codes.items() if c != 0}
    for n, c in bad.items():
        tail = (run_dir / f"{n}.log").read_text(errors="replace").strip().splitlines()[-3:]
        print(f"netsusp: node {n} exited {c}: " + " | ".join(tail), file=sys.stderr)
    if bad or interrupted:
        return 130 if interrupted else 1
    return report(scenario, run_dir)


def report(scenario: Scenario, run_dir: Path) -> int:
    plant = json.loads((run_dir / "plant.json").read_text())
    inj = json.loads((run_dir / "injector.json").read_text())
    ours = dict(plant["metrics"])
    ours["pds"] = float(
        inj["sensor_to_controller"]["unusable_packets"]
        + inj["controller_to_actuator"]["unusable_packets"]
    )
    print("netsusp: run complete; computing the offline prediction (both road modes)", flush=True)
    pred, offline = offline_prediction(scenario)
    other = "observer" if scenario.road_information == "paper" else "paper"
    pred_other, _ = offline_prediction(scenario, other)
    rel = {
        k: abs(ours[k] - pred[k]) / max(abs(pred[k]), 1e-300)
        for k in ("sma", "sd", "td", "u_rms", "j")
    }
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "mode": scenario.mode,
        "controller": scenario.controller,
        "road_information": scenario.road_information,
        "seed": scenario.seed,
        "bus": ours,
        "offline": pred,
        f"offline_{other}_mode": pred_other,
        "relative_difference": rel,
        "plant": plant,
        "injector": inj,
    }
    for name in ("sensor", "controller"):
        p = run_dir / f"{name}.json"
        if p.exists():
            metrics[name] = json.loads(p.read_text())
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=1), encoding="utf-8")
    plot_run(run_dir, scenario, offline)
    w = sys.stdout.write
    w(f"\n{'':16s} {'PDS':>6s} {'SMA':>10s} {'SD':>10s} {'TD':>10s} {'u':>9s} {'J':>12s}\n")
    for label, m in (("bus run", ours), ("offline", pred)):
        w(
            f"{label:16s} {m['pds']:6.0f} {m['sma']:10.5f} {m['sd']:10.6f} {m['td']:10.6f} "
            f"{m['u_rms']:9.3f} {m['j']:12.6g}\n"
        )
    w(
        f"{'max rel. diff':16s} {max(rel.values()):.2e}"
        f"   (J in {other} mode, offline: {pred_other['j']:.6g})\n"
    )
    if scenario.mode == "realtime":
        t = plant["timing"]
        w(
            f"realtime: plant SYNC lateness median {t['lateness_median_ms']:.2f} ms, p99 "
            f"{t['lateness_p99_ms']:.2f} ms, max {t['lateness_max_ms']:.1f} ms; deadline misses "
            f"plant {plant['deadline_misses']}, controller "
            f"{metrics.get('controller', {}).get('deadline_misses', '?')}; truth->command latency "
            f"median {plant['truth_to_command_latency_ms']['median']:.2f} ms, p99 "
            f"{plant['truth_to_command_latency_ms']['p99']:.2f} ms\n"
        )
    w(f"wrote {run_dir}/: bus.log metrics.json timeseries.csv run.png and node logs\n")
    return 0


def plot_run(run_dir: Path, scenario: Scenario, offline: BatchResult) -> None:
    """run.png: the bus run's SMA, SD, TD and u with the offline prediction drawn over it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True)
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    predicted = (offline.y[0, :, 0], offline.y[0, :, 1], offline.y[0, :, 2], offline.u_applied[0])
    for ax, (key, label), pred in zip(
        axes,
        (
            ("sma_m_s2", "SMA [m/s$^2$]"),
            ("sd_m", "SD [m]"),
            ("td_m", "TD [m]"),
            ("u_applied_n", "u applied [N]"),
        ),
        predicted,
        strict=True,
    ):
        ax.plot(data["t_s"], data[key], lw=1.6, color="C0", label="bus run")
        ax.plot(data["t_s"], pred, lw=0.8, color="C1", ls="--", label="offline prediction")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(
        f"bus run {scenario.name}: {scenario.mode}, controller {scenario.controller}", fontsize=9
    )
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(run_dir / "run.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nodes.launch", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--interface", default="socketcan")
    ap.add_argument("--channel", default=os.environ.get("CAN_CHANNEL", "vcan0"))
    ap.add_argument(
        "--gateway-channel",
        default=None,
        help="second bus: the controller there, the injector as a gateway (e.g. vcan1)",
    )
    ap.add_argument("--results", default=str(ROOT / "results"))
    ap.add_argument("--run-id", default=None)
    ap.add_argument("--no-vm", action="store_true", help="never fall back to the VM")
    ap.add_argument("--log-level", default="INFO")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("can").setLevel(logging.WARNING)  # python-can's "Created a socket"
    try:
        return run(args)
    except NetsuspError as exc:
        print(f"netsusp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
