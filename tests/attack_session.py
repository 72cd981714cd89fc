"""The attacks of docs/security.md, each beside a run of the four nodes.

    python tests/attack_session.py OUT [--transport socketcan|vm|udp] [--only KIND ...]

Runs on real SocketCAN (vcan0: natively, or on the launcher's vm tier: the nodes and
the attackers inside the VM of scripts/vcan_vm.sh, as tests/conftest.py does) or on the
udp tier (the attacker and the launcher in one private network namespace).  The attacker
is on the bus before the run starts.  First a clean run of the attack scenario (CAN FD,
authenticated) with candump-format recording (the log the replay attack plays back; with
the same key file, its trip counter bumped), then one run per attack with
``tests/attacker.py`` (``--combined``: every lockstep attack beside one run), `make run`'s
scenario with every lockstep attack at once, and the classic ``--insecure`` runs (a clean
one, the 2000 N and 83,886 N commands, the stopped controller).  Writes OUT/summary.json:
per run the launcher's exit status, the frames the attacker sent, every node's rejections
by reason, the security alarm, the deviation from the offline prediction, the plant's
fail-safe figures and the largest force applied.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from netsusp_nodes import host  # noqa: E402
from netsusp_nodes.keyfile import new_key_file  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
from vm_server import VmServer  # noqa: E402

DATA = ROOT / "tests" / "data" / "scenarios_valid"
LOCKSTEP = DATA / "fd_faults.toml"  # CAN FD: room for the MAC (docs/security.md)
REALTIME = DATA / "fd_realtime_flood.toml"
DEFAULT = ROOT / "scenarios" / "table2_a.toml"  # what `make run` runs
CLASSIC = DATA / "virtual_faults.toml"  # fd_faults' classic twin: E2E only, --insecure
#: Attacks on an authenticated CAN FD run, one run each (udp) or at once (SocketCAN).
LOCKSTEP_ATTACKS = ("random", "no_key", "replay", "bitflip", "control", "as_rx")
FLOODS = ("flood0", "flood_rx")
ATTACKS = (*LOCKSTEP_ATTACKS, "heartbeat", *FLOODS, "big_force")
#: Attacks on a classic --insecure run (a legacy ECU's frames): run id -> attacker options.
CLASSIC_ATTACKS: dict[str, tuple[str, ...]] = {
    "big_force_2000": ("big_force", "--force", "2000"),
    "big_force_83886": ("big_force", "--force", "83886"),
    "heartbeat_classic": ("heartbeat",),
}
UDP = {"interface": "netsusp_udp", "channel": "239.74.163.2",  # the tier's own bus
       "bus_kwargs": json.dumps({"port": 43113})}


def _launch(prefix: list[str], out: Path, run_id: str, scenario: Path, transport: str,
            *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(scenario),
         "--results", str(out), "--run-id", run_id, "--transport", transport, *extra],
        cwd=ROOT, text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


@contextmanager
def _namespace() -> Iterator[list[str]]:
    """A private network namespace for one udp-tier run (:mod:`netsusp_nodes.run.netns`:
    loopback, the multicast route), held by a sleeping process: the attacker and then the
    launcher join it (``nsenter``; the launcher, already inside one, runs the nodes there)."""
    me = os.getpid()
    holder = subprocess.Popen([sys.executable, "-m", "netsusp_nodes.run.netns", "sleep",
                               "infinity"], cwd=ROOT,
                              preexec_fn=lambda: host.die_with_parent(parent=me))
    ns = Path(f"/proc/{holder.pid}/ns/net")
    try:
        guard = time.monotonic() + 120
        while (holder.poll() is None and time.monotonic() < guard
               and Path(f"/proc/{holder.pid}/comm").read_text().strip() != "sleep"):
            time.sleep(0.01)  # until netns has made the namespace and exec'd the holder
        assert holder.poll() is None and os.readlink(ns) != os.readlink("/proc/self/ns/net"), (
            "no private network namespace for the udp tier")
        yield ["nsenter", f"--net={ns}"]
    finally:
        holder.terminate()
        holder.wait(30)


def _attacker(out: Path, run_id: str, kinds: tuple[str, ...], prefix: list[str],
              bus: list[str], replay: Path | None, fd: bool,
              options: tuple[str, ...]) -> subprocess.Popen[bytes] | None:
    """Every attack of ``kinds`` in one process, a thread each (one Python start-up: in
    the VM each costs some 15 s), on the bus *before* the run starts: its ``--ready``
    file says its buses are open.  They wait for SYNCs (a flood starts 3 s after the
    first one), so every attacker sees the whole run."""
    if not kinds:
        return None
    floods = [k for k in kinds if k.startswith("flood")]
    assert not floods or len(floods) == len(kinds), "floods run beside floods only"
    ready = out / f"{run_id}.ready"
    cmd = [*prefix, sys.executable, str(ROOT / "tests" / "attacker.py"), *kinds, *bus,
           *(["--fd"] if fd else []), *options, "--out", str(out / f"{run_id}.sent.json"),
           "--ready", str(ready)]
    if "heartbeat" in kinds:  # (its default --seconds: the VM's nodes take minutes to start)
        cmd += ["--victim", run_id]
    if floods:
        cmd += ["--after", "3", "--seconds", "6"]
    if "replay" in kinds and replay is not None:
        cmd += ["--replay", str(replay)]
    if len(kinds) > 1 and {"random", "bitflip"} & set(kinds):
        cmd += ["--rate", "50"]  # together the attackers must not be a flood
    proc = subprocess.Popen(cmd, cwd=ROOT)
    guard = time.monotonic() + 600  # a hung start-up, not a claim about speed
    while not ready.exists():
        assert proc.poll() is None and time.monotonic() < guard, (
            f"the attacker did not get ready (status {proc.poll()})")
        time.sleep(0.05)
    return proc


def attacked_run(out: Path, kind: str | None, scenario: Path, transport: str,
                 *extra: str, replay: Path | None = None,
                 kinds: tuple[str, ...] = (), run_id: str | None = None,
                 options: tuple[str, ...] = ()) -> dict[str, object]:
    """One run with ``kind``'s attacker beside it (None: a clean run), or with every
    attack of ``kinds`` at once; ``options`` for the attacker (tests/attacker.py)."""
    run_id = run_id or kind or "clean"
    kinds = kinds or ((kind,) if kind else ())
    fd = "--insecure" not in extra  # the classic scenarios need --insecure
    t0 = time.monotonic()
    with _namespace() if transport == "udp" else nullcontext([]) as prefix:
        bus = ["--interface", "socketcan", "--channel", "vcan0"]
        if transport == "vm":  # where the nodes are: in the VM (the session's, or one booted)
            prefix = [str(ROOT / "scripts" / "vcan_vm.sh")]
        if transport == "udp":
            bus = ["--interface", UDP["interface"], "--channel", UDP["channel"],
                   "--bus-kwargs", UDP["bus_kwargs"]]
        attacker = _attacker(out, run_id, kinds, prefix, bus, replay, fd, options)
        # the launcher runs the nodes in the VM (vm), here (socketcan), or (udp) in the
        # private namespace it is started in (it makes none of its own then)
        proc = _launch(prefix if transport == "udp" else [], out, run_id, scenario,
                       transport, *extra)
        rest, _ = proc.communicate(timeout=900)
        if attacker is not None:
            attacker.terminate()
            try:
                attacker.wait(20)
            except subprocess.TimeoutExpired:
                attacker.kill()
                attacker.wait()
    result: dict[str, object] = {"rc": proc.returncode, "wall_s": time.monotonic() - t0,
                                 "stdout": rest[-3000:]}
    sent_file = out / f"{run_id}.sent.json"
    sent: dict[str, int] = json.loads(sent_file.read_text()) if sent_file.exists() else {}
    result["sent"] = sent
    metrics_path = out / run_id / "metrics.json"
    if metrics_path.exists():
        m = json.loads(metrics_path.read_text())
        result["rel_diff"] = m["relative_difference"]
        result["rejected"] = {n: (m[k] or {}).get("rejected") for n, k in (
            ("plant", "plant"), ("sensor", "sensor"), ("controller", "controller_node"),
            ("injector", "injector"))}
        result["failsafe_episodes"] = m["plant"]["failsafe_episodes"]
        result["failsafe_ticks"] = m["plant"]["failsafe_ticks"]
        result["ticks"] = m["plant"]["ticks"]
        result["interrupted"] = m["interrupted"]
        result["security"] = m.get("security")
        result["implausible"] = (m["plant"] or {}).get("implausible_commands")
    ts = out / run_id / "timeseries.csv"
    if ts.exists():  # the actuator's mode over the run's last 30 ticks (recovered?)
        rows = ts.read_text().splitlines()
        col = rows[0].split(",").index("actuator_mode")
        modes = [int(float(r.split(",")[col])) for r in rows[1:]]
        result["normal_at_end"] = all(v == 0 for v in modes[-30:])
        result["failsafe_at"] = [i for i, v in enumerate(modes) if v]
        u = rows[0].split(",").index("u_applied_n")  # the force applied [N]
        result["max_abs_u"] = max((abs(float(r.split(",")[u])) for r in rows[1:]
                                   if r.split(",")[u] not in ("", "nan")), default=0.0)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--transport", default="socketcan", choices=["socketcan", "vm", "udp"])
    ap.add_argument("--only", nargs="*", choices=ATTACKS, default=list(ATTACKS))
    ap.add_argument("--combined", action="store_true", help="two attacked runs instead of "
                    "one per attack: every lockstep attacker at once, then both floods (the "
                    "VM: each run costs a minute of start-up)")
    a = ap.parse_args(argv)
    if a.transport == "vm" and not a.out.resolve().is_relative_to(ROOT):
        ap.error(f"OUT {a.out}: on the vm tier it must be inside {ROOT} (the VM's share; "
                 "e.g. .cache/test-runs/attacks)")
    a.out.mkdir(parents=True, exist_ok=True)
    # the vm tier: the nodes and every attacker in one VM (the session's, or one for this)
    own_vm = a.transport == "vm" and not os.environ.get("NETSUSP_VM_SERVER")
    with VmServer() if own_vm else nullcontext():
        summary = session(a.out.resolve(), a.transport, a.only, a.combined)
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0


def session(out: Path, transport: str, only: list[str], combined: bool) -> dict[str, object]:
    keys = out / "hil.keys.json"  # one key file for every run, as on a HIL rig
    new_key_file(keys, secrets.token_bytes, force=True)  # as `netsusp keygen` does
    summary: dict[str, object] = {"transport": transport}
    summary["clean"] = attacked_run(out, None, LOCKSTEP, transport, "--keys", str(keys))
    replay = out / "clean" / "bus.log"
    lock = tuple(k for k in only if k in LOCKSTEP_ATTACKS)
    floods = tuple(k for k in only if k in FLOODS)
    # (A run beside others gets a copy of the key file: each launcher bumps the trip
    # counter of its file, which every node of its run then reads.)
    def copy(name: str) -> str:
        return str(shutil.copy(keys, out / f"{name}.keys.json"))

    runs: dict[str, tuple[tuple[object, ...], dict[str, object]]] = {}
    if combined:  # every lockstep attacker beside one run, both floods beside another
        runs["lockstep_all"] = ((None, LOCKSTEP, transport, "--keys", str(keys)),
                                {"kinds": lock, "replay": replay})
        runs["flood_all"] = ((None, REALTIME, transport, "--keys", copy("flood_all")),
                             {"kinds": floods})
    else:
        for kind in (*lock, *floods):
            runs[kind] = ((kind, REALTIME if kind in FLOODS else LOCKSTEP, transport,
                           "--keys", copy(kind)),
                          {"replay": replay if kind == "replay" else None})
    if "heartbeat" in only:  # the controller stopped: a run of its own
        runs["heartbeat"] = (("heartbeat", LOCKSTEP, transport, "--keys", copy("heartbeat")),
                             {})
    classic = dict(CLASSIC_ATTACKS)
    if combined:  # the VM: a minute of start-up per run; the udp tier has the others
        classic = {"big_force_2000": classic["big_force_2000"]}
    else:
        # `make run`'s scenario, every lockstep attacker at once (its replay: the clean
        # run's log of another scenario, same key file)
        runs["default_all"] = ((None, DEFAULT, transport, "--keys", copy("default_all")),
                               {"kinds": lock, "replay": replay})
        runs["classic_clean"] = ((None, CLASSIC, transport, "--insecure"), {})
    for run_id, (kind, *options) in classic.items():
        if kind in only:
            runs[run_id] = ((kind, CLASSIC, transport, "--insecure"),
                            {"run_id": run_id, "options": tuple(options)})
    # udp: every run in a network namespace of its own, two at a time (a lockstep run
    # equals its prediction whatever the load); SocketCAN: vcan0 is shared, one by one
    with ThreadPoolExecutor(max_workers=2 if transport == "udp" else 1) as pool:
        futures = {name: pool.submit(attacked_run, out, *args, **{"run_id": name, **kw})
                   for name, (args, kw) in runs.items()}
        summary.update({name: f.result() for name, f in futures.items()})
    return summary


if __name__ == "__main__":
    raise SystemExit(main())
