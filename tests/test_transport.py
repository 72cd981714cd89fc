"""The transport tiers: which one the launcher picks, the private network namespace, and
the guard that keeps udp_multicast off the host's network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import pytest

from netsusp_core.errors import BusError
from netsusp_nodes import host
from netsusp_nodes.receive import Receiver
from netsusp_nodes.run import transport
from netsusp_nodes.run.transport import Tier, choose, wrapped_command

ROOT = Path(__file__).resolve().parent.parent
SOCKETCAN = {"interface": "socketcan", "channel": "vcan0"}


@pytest.fixture
def kernel(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """Set what this machine offers: SocketCAN state and whether qemu is installed."""
    def set_(state: str, vm: bool) -> None:
        monkeypatch.setattr(transport, "socketcan_state", lambda channel: state)
        monkeypatch.setattr(transport, "_vm_available", lambda: vm)
        monkeypatch.delenv("NETSUSP_IN_VM", raising=False)
    return set_


@pytest.mark.parametrize(("state", "vm", "tier"), [
    ("ok", True, Tier.SOCKETCAN),  # native first, even with qemu installed
    ("no-interface", False, Tier.SOCKETCAN),  # vcan0 is created (or named missing) later
    ("no-socketcan", True, Tier.VM),
    ("no-socketcan", False, Tier.UDP),
])
def test_the_first_tier_that_works_is_taken(kernel, state: str, vm: bool, tier: Tier) -> None:  # type: ignore[no-untyped-def]
    kernel(state, vm)
    chosen, why = choose(None, SOCKETCAN)
    assert chosen is tier
    if tier is Tier.UDP:  # one line that says it is not SocketCAN and how to get it
        assert "not SocketCAN" in why and "candump" in why and "qemu" in why


def test_a_requested_tier_that_cannot_work_is_an_error(kernel) -> None:  # type: ignore[no-untyped-def]
    kernel("no-socketcan", False)
    with pytest.raises(BusError, match="no SocketCAN"):
        choose("socketcan", SOCKETCAN)
    with pytest.raises(BusError, match="qemu-system-x86_64 not found"):
        choose("vm", SOCKETCAN)
    assert choose("udp", SOCKETCAN)[0] is Tier.UDP


def test_other_interfaces_are_used_as_given(kernel) -> None:  # type: ignore[no-untyped-def]
    kernel("no-socketcan", True)
    assert choose(None, {"interface": "pcan", "channel": "PCAN_USBBUS1"})[0] is None
    assert choose(None, {"interface": "udp_multicast", "channel": "239.74.163.2"})[0] is Tier.UDP


def test_the_vm_and_the_namespace_run_the_launcher_for_the_nodes_only() -> None:
    vm = wrapped_command(Tier.VM, ["--scenario", "s.toml"])
    assert vm[0].endswith("scripts/vcan_vm.sh") and vm[-3:] == ["--transport", "socketcan",
                                                                 "--nodes-only"]
    udp = wrapped_command(Tier.UDP, ["--scenario", "s.toml"])
    assert udp[1:3] == ["-m", "netsusp_nodes.run.netns"] and udp[-3:] == ["--transport", "udp",
                                                                       "--nodes-only"]


def test_the_namespace_has_loopback_only_and_carries_udp_multicast() -> None:
    probe = (
        "import can, socket\n"
        "print(socket.if_nameindex())\n"
        "a = can.Bus(interface='udp_multicast', channel='239.74.163.2', port=43113)\n"
        "b = can.Bus(interface='udp_multicast', channel='239.74.163.2', port=43113)\n"
        "a.send(can.Message(arbitration_id=0x123, data=b'netsusp', is_extended_id=False))\n"
        "m = b.recv(2.0)\n"
        "print(hex(m.arbitration_id), bytes(m.data))\n"
        "a.shutdown(); b.shutdown()\n")
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.netns", sys.executable, "-c", probe],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == ["[(1, 'lo')]", "0x123 b'netsusp'"]


def test_the_namespace_helper_is_one_thread_when_it_unshares() -> None:
    """An unprivileged user (the container's) needs unshare(CLONE_NEWUSER), which the
    kernel refuses to a multithreaded process: importing numpy (OpenBLAS starts its
    threads) on the way to ``python -m netsusp_nodes.run.netns`` broke the docker test
    (CI of cc3a872, "unshare: Operation not permitted")."""
    probe = ("import os, sys\n"
             "import netsusp_nodes.run.netns\n"
             "print(len(os.listdir('/proc/self/task')), 'numpy' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       check=True, timeout=60)
    assert p.stdout.split() == ["1", "False"], p.stdout


def test_netns_without_a_command_says_how_to_use_it() -> None:
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.netns"], capture_output=True,
                       text=True)
    assert p.returncode == 2 and "netns CMD" in p.stderr


@pytest.mark.skipif(host.is_private(), reason="this test runs in a private namespace")
def test_a_node_refuses_udp_multicast_on_the_host_network() -> None:
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.sensor", "--scenario",
                        str(ROOT / "scenarios" / "table2_a.toml"), "--insecure", "-i", "udp_multicast",
                        "-c", "239.74.163.2"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert p.returncode == 3
    assert "private network namespace" in p.stderr and "--transport udp" in p.stderr


class _Garbled(can.BusABC):
    """A bus whose first datagram python-can cannot unpack (as udp_multicast raises)."""

    def __init__(self, cause: Exception) -> None:
        super().__init__(channel="garbled")
        self.cause, self.calls = cause, 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.calls += 1
        if self.calls == 1:
            raise can.CanOperationError("could not unpack received message") from self.cause
        return can.Message(arbitration_id=0x10, data=bytes(8), is_extended_id=False), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError


def test_a_datagram_that_is_no_frame_is_counted_not_fatal() -> None:
    bus = _Garbled(ValueError("bad msgpack"))
    try:
        receiver = Receiver([bus], {0x10})
        got = receiver.wait(0.1)
        assert got is not None and got[1].arbitration_id == 0x10
        assert receiver.undecodable == 1
    finally:
        bus.shutdown()
    broken = _Garbled(OSError("socket closed"))  # a real failure still ends the node
    try:
        with pytest.raises(BusError, match="receiving on"):
            Receiver([broken], {0x10}).wait(0.1)
    finally:
        broken.shutdown()


def test_the_multicast_route_is_read_from_the_route_table(tmp_path) -> None:
    """/proc/net/route as a private namespace with the route shows it, and as a
    --network none container (loopback only, no route) and the host show it."""
    from netsusp_nodes.host import has_multicast_route

    header = "Iface\tDestination\tGateway \tFlags\tRefCnt\tUse\tMetric\tMask\t\tMTU\tWindow\tIRTT\n"
    routed = tmp_path / "routed"
    routed.write_text(header + "lo\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n")
    bare = tmp_path / "bare"
    bare.write_text(header)
    host = tmp_path / "host"
    host.write_text(header + "eth0\t00000000\t010200C0\t0003\t0\t0\t0\t00000000\t0\t0\t0\n")
    assert has_multicast_route(str(routed))
    assert not has_multicast_route(str(bare)) and not has_multicast_route(str(host))
    assert not has_multicast_route(str(tmp_path / "missing"))


def test_a_nodes_bus_gets_a_deep_receive_queue(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every bus a node opens (nodes/cli.py open_bus) asks for an 8 MiB receive queue: a
    node the machine holds up for a moment must not lose a lockstep frame to a full socket.
    Checked on a real UDP socket where udp_multicast keeps it (kernel doubles the figure;
    without root it is capped at net.core.rmem_max)."""
    import socket
    import types

    from netsusp_nodes import cli, host

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    default = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    fake = types.SimpleNamespace(_multicast=types.SimpleNamespace(_socket=sock))
    monkeypatch.setattr(cli.can, "Bus", lambda **config: fake)
    monkeypatch.setattr(host, "check_udp_allowed", lambda: None)
    args = cli.argparse.Namespace(interface="udp_multicast", channel="239.74.163.2",
                                  bus_kwargs={})
    try:
        assert cli.open_bus(args) is fake
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        cap = int(Path("/proc/sys/net/core/rmem_max").read_text()) * 2
        assert got > default and got >= min(2 * (8 << 20), cap), (default, got)
    finally:
        sock.close()


def test_start_up_waits_are_stretched_inside_the_vm_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NETSUSP_IN_VM", raising=False)
    assert host.start_up_factor() == 1.0
    monkeypatch.setenv("NETSUSP_IN_VM", "1")
    assert host.start_up_factor() == 5.0
