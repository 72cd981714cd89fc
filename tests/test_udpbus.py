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

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import unpack_message
from hypothesis import given, settings
from hypothesis import strategies as st

from netsusp_nodes.udpbus import exact_ids, frame_from_datagram, id_group, sane_frame

needs_netns = pytest.mark.skipif(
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


@needs_netns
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


@needs_netns
def test_recv_0_drains_past_a_frame_of_a_shared_group() -> None:
    """A node drains its queue with recv(0): a frame of another ID in the same group (the
    kernel let it through) must not end the drain early, as BusABC.recv's would."""
    p = subprocess.run([sys.executable, "-m", "netsusp_nodes.run.netns", sys.executable, "-c",
                        DRAIN], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split(maxsplit=1) == ["True", "[7, 7]\n"]


def _python_can(datagram: bytes, timestamp: float) -> can.Message | None | str:
    """What python-can's udp_multicast plus the receivers' check make of a datagram:
    the frame, None (a map that is no sane frame), or "raises"."""
    try:
        msg = unpack_message(datagram, replace={"timestamp": timestamp}, check=True)
    except Exception:
        return "raises"
    return sane_frame(msg)


def _ours(datagram: bytes, timestamp: float) -> can.Message | None | str:
    try:
        return frame_from_datagram(datagram, timestamp)
    except Exception:
        return "raises"


_FIELDS = ["timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
           "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator",
           "check", "x"]
_VALUES = st.one_of(st.integers(-2, 2**30), st.sampled_from([0, 8, 12, 64, 0x7FF, 0x800]),
                    st.binary(max_size=70), st.text(max_size=5), st.booleans(), st.none(),
                    st.floats(allow_nan=True), st.lists(st.integers(0, 300), max_size=9))
_FRAMES = st.builds(
    lambda ident, ext, data, fd, dlc: msgpack.packb(
        {"arbitration_id": ident, "is_extended_id": ext, "data": data, "is_fd": fd,
         "dlc": dlc if dlc is not None else len(data), "channel": "x", "timestamp": 1.0,
         "is_remote_frame": False, "is_error_frame": False, "bitrate_switch": fd,
         "error_state_indicator": False}),
    st.integers(0, 2**29), st.booleans(), st.binary(max_size=64), st.booleans(),
    st.one_of(st.none(), st.integers(0, 70)))


@settings(max_examples=3000, deadline=None, derandomize=True, database=None)
@given(st.one_of(
    _FRAMES,  # frames as python-can packs them, good and bad
    st.dictionaries(st.sampled_from(_FIELDS), _VALUES, max_size=8).map(msgpack.packb),
    st.binary(max_size=40),  # no map at all
))
def test_a_datagram_becomes_the_frame_python_can_and_the_check_make_of_it(
        datagram: bytes) -> None:
    """netsusp_udp builds each frame once; python-can's unpack_message and the receivers'
    check (sane_frame) build it twice.  Both must accept, refuse and make the same."""
    theirs, ours = _python_can(datagram, 5.0), _ours(datagram, 5.0)
    if isinstance(theirs, can.Message):
        assert isinstance(ours, can.Message), (datagram, ours)
        assert ours.equals(theirs, timestamp_delta=0.0) and ours.channel is None
        assert type(ours.dlc) is int and bytes(ours.data) == bytes(theirs.data)
    else:  # refused by python-can or by the check: refused here (either way: MALFORMED)
        assert not isinstance(ours, can.Message), (datagram, theirs, ours)
