"""The udp tier's bus (nodes/udpbus.py): the kernel filters by ID, and nothing else changes.

What a ``netsusp_udp`` bus returns for given filters must be exactly what python-can's own
``udp_multicast`` returns for the same filters and frames: checked on hypothesis-drawn
frames and filters (11- and 29-bit IDs, masks, IDs that share a group) in a private network
namespace, where the traffic stays on this machine.  A plain ``udp_multicast`` listener on
the bus's group must see every frame once (no copy from the ID groups).
"""

from __future__ import annotations

import ipaddress
import json
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from netsusp_nodes.udpbus import exact_ids, id_group

pytestmark = pytest.mark.skipif(
    subprocess.run(["unshare", "--net", "true"], capture_output=True).returncode != 0,
    reason="needs a private network namespace (root or user namespaces)")


def test_each_11_bit_id_has_a_group_of_its_own_in_the_administrative_scope() -> None:
    groups = {id_group(i, False) for i in range(2048)}
    assert len(groups) == 2048
    net = ipaddress.IPv4Network("239.128.0.0/9")
    assert all(ipaddress.IPv4Address(g) in net for g in groups)
    # a 29-bit ID never takes an 11-bit one's group; IDs 2**23 - 2048 apart share one
    assert id_group(5, True) not in groups
    assert id_group(5, True) == id_group(5 + (1 << 23) - 2048, True)
    assert ipaddress.IPv6Address(id_group(0x1ABCDEF, True, ipv6=True)).is_multicast
    assert id_group(0x10, False, ipv6=True) != id_group(0x10, True, ipv6=True)


def test_only_filters_that_pass_one_id_each_are_exact() -> None:
    exact = [{"can_id": 0x10, "can_mask": 0x7FF, "extended": False},
             {"can_id": 0x1234567, "can_mask": 0x1FFFFFFF, "extended": True}]
    assert exact_ids(exact) == [(0x10, False), (0x1234567, True)]
    assert exact_ids(None) is None and exact_ids([]) is None
    assert exact_ids([{"can_id": 0x10, "can_mask": 0x7F0, "extended": False}]) is None
    assert exact_ids([{"can_id": 0x10, "can_mask": 0x7FF}]) is None  # 29-bit ones too
    assert exact_ids([*exact, {"can_id": 0, "can_mask": 0}]) is None


#: In the namespace: every frame sent once through a netsusp_udp sender; what python-can's
#: udp_multicast and netsusp_udp return with each filter set, and a plain listener's frames.
PROBE = r"""
import json, sys, time
import can
case = json.loads(sys.argv[1])
kw = dict(channel="239.74.163.2", port=43113)
plain = can.Bus(interface="udp_multicast", **kw)
pairs = []
for filters in case["filters"]:
    ours = can.Bus(interface="netsusp_udp", **kw)
    ours.set_filters(filters)  # as a node does, after opening
    pairs.append((can.Bus(interface="udp_multicast", can_filters=filters, **kw), ours))
tx = can.Bus(interface="netsusp_udp", **kw)
for ident, ext in case["frames"]:
    tx.send(can.Message(arbitration_id=ident, is_extended_id=ext, data=b"x"))
time.sleep(0.2)
def got(bus):  # not recv(0): python-can's returns None at the first frame its filters drop
    out = []
    while (m := bus.recv(0.05)) is not None:
        out.append([m.arbitration_id, m.is_extended_id])
    return out
print(json.dumps({"pairs": [[got(a), got(b), b.kernel_filtered] for a, b in pairs],
                  "plain": got(plain)}))
for b in (plain, tx, *[x for p in pairs for x in p]):
    b.shutdown()
"""

_std = st.tuples(st.integers(0, 0x7FF), st.just(False))
_ext = st.one_of(st.tuples(st.integers(0, (1 << 29) - 1), st.just(True)),
                 st.tuples(st.sampled_from([7, 7 + (1 << 23) - 2048]), st.just(True)))
_frame = st.one_of(_std, _ext)


def _filter(frame: tuple[int, bool]) -> dict[str, object]:
    return {"can_id": frame[0], "can_mask": 0x1FFFFFFF if frame[1] else 0x7FF,
            "extended": frame[1]}


@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(frames=st.lists(_frame, min_size=1, max_size=12),
       read=st.lists(_frame, min_size=1, max_size=4),
       mask=st.integers(0, 0x7FF))
def test_netsusp_udp_returns_what_udp_multicast_returns_for_the_same_filters(
        frames: list[tuple[int, bool]], read: list[tuple[int, bool]], mask: int) -> None:
    frames = frames + read[:1]  # at least one frame a filter passes
    filters = [[_filter(f) for f in read],  # exact: the kernel filters
               [{"can_id": frames[0][0], "can_mask": mask}],  # a mask: software only
               None]
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.netns", sys.executable, "-c",
                        PROBE, json.dumps({"frames": frames, "filters": filters})],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    sent = [list(f) for f in frames]
    assert out["plain"] == sent  # every frame once, in order: no copy from an ID group
    (theirs, ours, kernel), (theirs_m, ours_m, kernel_m), (theirs_n, ours_n, kernel_n) = out["pairs"]
    assert ours == theirs and kernel
    assert ours_m == theirs_m and not kernel_m
    assert ours_n == theirs_n == sent and not kernel_n
    wanted = {tuple(f) for f in read}
    assert theirs == [f for f in sent if tuple(f) in wanted]  # python-can's own meaning


DRAIN = r"""
import can, time
kw = dict(channel="239.74.163.2", port=43113)
rx = can.Bus(interface="netsusp_udp", **kw)
rx.set_filters([{"can_id": 7, "can_mask": 0x1FFFFFFF, "extended": True}])
tx = can.Bus(interface="netsusp_udp", **kw)
for ident in (7 + (1 << 23) - 2048, 7, 7 + (1 << 23) - 2048, 7):  # one group, two IDs
    tx.send(can.Message(arbitration_id=ident, is_extended_id=True, data=b""))
time.sleep(0.2)
got = []
while (m := rx.recv(0.0)) is not None:
    got.append(m.arbitration_id)
print(rx.kernel_filtered, got)
rx.shutdown(); tx.shutdown()
"""


def test_recv_0_drains_past_a_frame_of_a_shared_group() -> None:
    """A node drains its queue with recv(0): a frame of another ID in the same group (the
    kernel let it through) must not end the drain early, as BusABC.recv's would."""
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.netns", sys.executable, "-c",
                        DRAIN], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split(maxsplit=1) == ["True", "[7, 7]\n"]
