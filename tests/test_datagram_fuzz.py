"""No datagram kills anything: raw UDP datagrams at every process of a udp-tier run.

python-can's udp_multicast hands every process on the group whatever arrives (netsusp_udp,
the tier's bus, every process on the groups of the IDs it reads): a 1-byte
datagram, msgpack that is not a map, maps that are no frame, frames whose ``channel`` holds a
newline.  A foreign process in the run's namespace sends such datagrams (hypothesis draws
most of them, derandomized: the same every run) while a lockstep run goes: the run must end
as if they had not been sent -- exit 0, equal to its offline prediction -- every node must
have counted what it could not unpack (MALFORMED), the recorder too, and bus.log must hold
only frames the recorder labelled itself (no line a sender wrote).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import cantools
import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from netsusp_nodes import host
from netsusp_nodes.udpbus import FILTER_PORT_OFFSET, id_group

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "tests" / "data" / "scenarios_valid" / "e2e_lockstep.toml"
GROUP, PORT = "239.74.163.2", 43113

#: The hand-picked ones: each killed a process once (issue 17) or must be harmless.
FIXED = [
    b"\x01",  # msgpack 1: not a map (python-can: AttributeError)
    b"\xc1",  # a byte msgpack never uses
    b"",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"arbitration_id": "x"}),
    msgpack.packb({"no_such_field": 1}),
    msgpack.packb({"arbitration_id": 0x10, "data": b"\x00" * 8, "dlc": 8,
                   "channel": "x\n(1.000000) udp0 123#CAFE R"}),
    msgpack.packb({"arbitration_id": 0x7FF, "data": b"\xff" * 64, "dlc": 70, "is_fd": True}),
    msgpack.packb({"arbitration_id": -1, "data": b""}),
    msgpack.packb({"arbitration_id": 0x21, "timestamp": "soon", "data": b"\x00" * 8}),
]

_drawn: list[bytes] = []


@settings(max_examples=300, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(
    st.binary(max_size=80),
    st.dictionaries(st.sampled_from(["arbitration_id", "data", "dlc", "channel", "is_fd",
                                     "timestamp", "is_extended_id", "bitrate_switch", "x"]),
                    st.one_of(st.integers(-2**40, 2**40), st.binary(max_size=70),
                              st.text(max_size=30), st.booleans(), st.none(),
                              st.floats(allow_nan=True)), max_size=6).map(msgpack.packb),
))
def _collect(datagram: bytes) -> None:
    _drawn.append(datagram)


def _datagrams() -> list[bytes]:
    if not _drawn:
        _collect()
    return FIXED + _drawn


SENDER = """
import json, socket, struct, sys, time
import msgpack
datagrams = [bytes.fromhex(h) for h in json.load(open(sys.argv[1]))]
group, port = sys.argv[2], int(sys.argv[3])
listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
listen.bind(("", port))
listen.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                  struct.pack("4sl", socket.inet_aton(group), socket.INADDR_ANY))
listen.settimeout(120)
while True:  # the plant's first SYNC: every node is up and the loop ticks
    try:
        if msgpack.unpackb(listen.recv(4096)).get("arbitration_id") == 0x10:
            break
    except (ValueError, AttributeError, msgpack.exceptions.ExtraData):
        pass
targets = [(g, int(sys.argv[5])) for g in json.loads(sys.argv[4])]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
for rounds in range(3):  # paced: a burst would overflow the sockets' queues (a flood, not
    for i, d in enumerate(datagrams):   # this test's subject), and lockstep waits for
        s.sendto(d, (group, port))      # every frame; the recorder hears the bus's group,
        s.sendto(d, targets[i % len(targets)])  # a node only the groups of its IDs
        time.sleep(0.0005)
print(3 * len(datagrams))
"""


@pytest.mark.skipif(not host.is_private() and subprocess.run(
    ["unshare", "--net", "true"], capture_output=True).returncode != 0,
    reason="needs a private network namespace (root or user namespaces)")
def test_no_datagram_kills_a_node_or_the_recorder(tmp_path: Path) -> None:
    datagrams = _datagrams()
    # netsusp_udp: a node hears only the groups of the IDs it reads (nodes/udpbus.py)
    groups = [id_group(m.frame_id, m.is_extended_frame)
              for m in cantools.database.load_file(ROOT / "dbc" / "netsusp.dbc").messages]
    (tmp_path / "datagrams.json").write_text(json.dumps([d.hex() for d in datagrams]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "netsusp_nodes.run.launch", "--scenario", str(SCENARIO),
         "--transport", "udp", "--results", str(tmp_path), "--run-id", "fuzzed", "--insecure"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    lines, sender = [], None
    for line in proc.stdout:
        lines.append(line)
        if sender is None and (m := re.search(r"--net=/proc/(\d+)/ns/net", line)):
            sender = subprocess.Popen(
                ["nsenter", f"--net=/proc/{m.group(1)}/ns/net", sys.executable, "-c", SENDER,
                 str(tmp_path / "datagrams.json"), GROUP, str(PORT), json.dumps(groups),
                 str(PORT + FILTER_PORT_OFFSET)],
                stdout=subprocess.PIPE, text=True)
    proc.wait(300)
    assert sender is not None, "".join(lines)
    sent = int(sender.communicate(timeout=60)[0])
    out = "".join(lines)
    assert proc.returncode == 0, out
    assert sent == 3 * len(datagrams) > 900
    run = tmp_path / "fuzzed"
    metrics = json.loads((run / "metrics.json").read_text())
    assert max(metrics["relative_difference"].values()) < 1e-9
    for node in ("plant", "sensor", "controller_node", "injector"):
        assert metrics[node]["rejected"].get("MALFORMED", 0) > 0, (node, metrics[node])
    assert metrics["recorder"]["malformed"] > 0
    # the figures of the closing note / docs/security.md (pytest -s shows them)
    print(json.dumps({"sent": sent, "rc": proc.returncode, "malformed": {
        node: metrics[node]["rejected"].get("MALFORMED", 0)
        for node in ("plant", "sensor", "controller_node", "injector")},
        "recorder": metrics["recorder"]["malformed"]}))
    for line in (run / "bus.log").read_text().splitlines():  # only the recorder's own lines
        assert re.fullmatch(r"\(\d+\.\d+\) udp0 [0-9A-F]{3,8}##?[0-9A-F]*( [RT])?", line), line
