"""Codec: records <-> frames, identities, forwarding, bad input, stamps, assembly."""

from __future__ import annotations

import math

import can
import pytest

import netsusp_dbc
from netsusp_core.errors import EncodeError, ProtocolError
from netsusp_core.protocol import (
    RECORD_FIELDS,
    ActuatorCommand,
    Codec,
    DecodeResult,
    E2EStatus,
    FailSafeReason,
    FaultChannel,
    FaultStats,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    Rejection,
    SamplePart,
    SensorSample,
    SyncRecord,
    load_spec,
    sample_frames,
    unwrap_stamp,
)
from netsusp_core.protocol.e2e import p11_crc
from netsusp_nodes.assembly import SampleAssembler
from netsusp_nodes.receive import can_filters
from netsusp_nodes.tally import Tally

X = (0.01234, -0.00321, 0.5, -1.25)


@pytest.fixture
def codec() -> Codec:
    return Codec()


@pytest.mark.parametrize("frame_format", ["classic", "fd"])
def test_the_mapping_covers_every_payload_signal_of_the_dbc(frame_format: str) -> None:
    # The declarative tables are the only record <-> signal mapping; the DBC and they
    # agree signal for signal (Codec() checks it at load time too).
    spec = load_spec(netsusp_dbc.path(frame_format))
    mapped = {name: {"STAMP", *sigs} for kind in (SensorSample, PlantTruth)
              for name, sigs in sample_frames(spec, kind)}
    mapped |= {name: {sig for _, sig in pairs} for name, (_, pairs) in RECORD_FIELDS.items()}
    for m in spec.messages.values():
        assert {s.name for s in m.payload_signals} == mapped[m.logical], m.name


def _rx(codec: Codec, frames: tuple[can.Message, ...]) -> list[can.Message]:
    out = []
    for f in frames:
        fwd = codec.forward(f)
        assert fwd is not None
        out.append(fwd)
    return out


def test_frames_have_dbc_ids_and_identities(codec: Codec) -> None:
    frames = codec.encode(SensorSample(1, X, 0.2))
    assert [f.arbitration_id for f in frames] == [codec.frame_id("SENSOR_STATE_A_TX"),
                                                  codec.frame_id("SENSOR_STATE_B_TX"),
                                                  codec.frame_id("ROAD_TX")]
    assert all(f.dlc == 8 and not f.is_extended_id for f in frames)
    rx = codec.encode(SensorSample(1, X, 0.2), identity="rx")
    assert [f.arbitration_id for f in rx] == [codec.frame_id("SENSOR_STATE_A_RX"),
                                              codec.frame_id("SENSOR_STATE_B_RX"),
                                              codec.frame_id("ROAD_RX")]
    assert len(codec.encode(PlantTruth(1, X, 0.3))) == 3
    assert len(codec.encode(ActuatorCommand(1, 1.0))) == 1


@pytest.mark.parametrize(
    "record",
    [
        SyncRecord(123456, 10000),
        ActuatorCommand(42, -1234.56),
        SamplePart("ROAD", 42, (0.0731,)),
        NodeStatus(NodeId.CONTROLLER, NodeState.DEGRADED, 999, 3, 4, 5),
        FaultStats(FaultChannel.CONTROLLER_TO_ACTUATOR, dropped=10, delayed=2, corrupted=1,
                   duplicated=7),
        SamplePart("SENSOR_STATE_B", 5, (0.25, -0.125)),
        SamplePart("PLANT_TRUTH_C", 5, (1.5,)),
    ],
    ids=lambda r: type(r).__name__,
)
def test_round_trip_single_frame_records(codec: Codec, record: object) -> None:
    (frame,) = codec.encode(record)  # type: ignore[arg-type]
    rx = codec.forward(frame) or frame
    result = Codec().decode(rx)
    assert result.ok, result.detail
    assert result.record == record


def test_round_trip_sensor_sample_via_injector(codec: Codec) -> None:
    receiver = Codec()
    assembler = SampleAssembler(SensorSample)
    delivered = [assembler.add_result(receiver.decode(f))
                 for f in _rx(codec, codec.encode(SensorSample(7, X, -0.3)))]
    assert delivered[:2] == [None, None]
    assert delivered[2] == SensorSample(7, X, -0.3)


def test_plant_truth_assembles_from_three_parts(codec: Codec) -> None:
    receiver = Codec()
    assembler = SampleAssembler(PlantTruth)
    frames = list(codec.encode(PlantTruth(9, X, -0.4)))
    out = [assembler.add_result(receiver.decode(f)) for f in reversed(frames)]
    assert out[:2] == [None, None]
    assert out[2] == PlantTruth(9, X, -0.4)


def test_sample_delivered_only_when_all_parts_pass() -> None:
    sender, receiver, assembler = Codec(), Codec(), SampleAssembler(SensorSample)
    a, b, road = _rx(sender, sender.encode(SensorSample(3, X, 0.1)))
    broken = bytearray(b.data)
    broken[4] ^= 1
    b_bad = can.Message(arbitration_id=b.arbitration_id, is_extended_id=False, data=broken)
    assert assembler.add_result(receiver.decode(a)) is None
    result = receiver.decode(b_bad)
    assert result.reason is Rejection.E2E_ERROR and result.record is None
    assert assembler.add_result(result) is None
    assert assembler.add_result(receiver.decode(road)) is None  # B is missing: no sample
    assert assembler.pending == 1


def test_assembler_bounds_pending_and_keys_by_stamp() -> None:
    asm = SampleAssembler(SensorSample, max_pending=2)
    for k in range(5):
        assert asm.add(SamplePart("SENSOR_STATE_A", k, (0.0, 0.0))) is None
        assert asm.add(SamplePart("ROAD", k, (0.5,))) is None
    assert asm.pending == 2
    assert asm.add(SamplePart("SENSOR_STATE_B", 0, (1.0, 1.0))) is None  # 0 was evicted
    assert asm.add(SamplePart("SENSOR_STATE_B", 4, (1.0, 2.0))) == SensorSample(
        4, (0.0, 0.0, 1.0, 2.0), 0.5)
    assert asm.add(SamplePart("PLANT_TRUTH_A", 4, (1.0, 2.0))) is None  # not this kind
    with pytest.raises(ProtocolError):
        SampleAssembler(SensorSample, max_pending=0)


def test_quantisation_is_what_the_receiver_sees(codec: Codec) -> None:
    (frame,) = codec.encode(ActuatorCommand(1, 100.004999))
    record = Codec().decode(frame).record
    assert isinstance(record, ActuatorCommand)
    assert record.force == pytest.approx(100.0, abs=1e-12)


def test_forward_changes_only_the_id(codec: Codec) -> None:
    tx = codec.encode(SensorSample(5, X, 0.5))[2]
    rx = codec.forward(tx)
    assert rx is not None
    assert rx.arbitration_id == codec.frame_id("ROAD_RX")
    assert bytes(rx.data) == bytes(tx.data) and rx.dlc == tx.dlc
    assert codec.forward(rx) is None  # RX is not forwarded again
    assert codec.forward(codec.encode(SyncRecord(1))[0]) is None
    unknown = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
    assert codec.forward(unknown) is None


def test_counters_advance_per_message(codec: Codec) -> None:
    receiver = Codec()
    tally = Tally(receiver.spec)  # what a node counts of the results
    for k in range(20):
        for f in codec.encode(SensorSample(k, X, 0.0)):
            r = receiver.decode(f)
            tally.add(r)
            assert r.ok and r.status is E2EStatus.OK and r.counter == k % 15 and r.lost == 0
    assert tally.counters("SENSOR_STATE_A_TX").ok == 20


def test_repeated_and_counter_jump_are_rejected_and_counted(codec: Codec) -> None:
    receiver = Codec()  # ACTUATOR_CMD_TX: a direct link, MaxDeltaCounter 1 in the DBC
    tally = Tally(receiver.spec)

    def decode(frame: can.Message) -> DecodeResult:
        tally.add(result := receiver.decode(frame))
        return result

    f0 = codec.encode(ActuatorCommand(0, 1.0), counter=0)[0]
    assert decode(f0).ok
    again = decode(f0)
    assert (again.reason, again.status, again.record) == (Rejection.REPEATED,
                                                          E2EStatus.REPEATED, None)
    assert "ACTUATOR_CMD_TX" in again.detail and "E2E_COUNTER" in again.detail
    jump = decode(codec.encode(ActuatorCommand(2, 1.0), counter=2)[0])
    assert jump.reason is Rejection.WRONG_SEQUENCE and jump.record is None
    ok = decode(codec.encode(ActuatorCommand(3, 1.0), counter=3)[0])
    assert ok.ok  # resynchronised
    counts = tally.counters("ACTUATOR_CMD_TX")
    assert (counts.ok, counts.repeated, counts.wrong_sequence) == (2, 1, 1)
    tally.no_new_data("ACTUATOR_CMD_TX")
    assert tally.counters("ACTUATOR_CMD_TX").no_new_data == 1
    assert tally.rejected == {Rejection.REPEATED: 1, Rejection.WRONG_SEQUENCE: 1}


def test_e2e_sequence_rules_come_from_the_dbc_alone() -> None:
    # One truth: the DBC.  Direct links accept only the next counter.  Behind the fault
    # injector (the RX identities) frames are lost, duplicated and reordered by design:
    # the buffers order and de-duplicate them by STAMP, so any valid counter is accepted --
    # even the one of a frame after exactly 14 losses, which the counter alone would take
    # for a repeat.
    spec, checker = load_spec(), Codec().checker
    for m in spec.messages.values():
        if m.e2e is not None:
            assert checker.max_delta(m.name) == m.e2e.max_delta_counter == 1, m.name
            assert m.e2e.sequence == ("STAMP" if m.identity is Identity.RX else "COUNTER")
    receiver = Codec()
    tally = Tally(receiver.spec)
    frames = [Codec().encode(ActuatorCommand(k, 1.0), identity="rx", counter=c)[0]
              for k, c in ((0, 0), (15, 0), (2, 2), (1, 1))]  # 14 lost, then two late ones
    results = [receiver.decode(f) for f in frames]
    assert [r.status for r in results] == [E2EStatus.OK] * 4
    for r in results:
        tally.add(r)
    # Lost by the stamps: 0..15 sent, 0 15 2 1 arrived, so 3..14 never did.
    assert tally.counters("ACTUATOR_CMD_RX").lost == 12


def test_check_false_verifies_crc_but_keeps_no_state(codec: Codec) -> None:
    receiver = Codec()
    f = codec.encode(SyncRecord(5), counter=4)[0]
    for _ in range(3):
        r = receiver.decode(f, check=False)
        assert r.ok and r.status is E2EStatus.OK
    assert receiver.decode(f).ok  # the first checked frame: no sequence state was kept


# ------------------------------------------------------------------ bad input
def test_unknown_id() -> None:
    r = Codec().decode(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)))
    assert (r.reason, r.message, r.record, r.status) == (Rejection.UNKNOWN_ID, None, None, None)
    assert "0x123" in r.detail


def test_extended_id_with_known_number_is_unknown() -> None:
    sync = Codec().encode(SyncRecord(1))[0]
    ext = can.Message(arbitration_id=sync.arbitration_id, is_extended_id=True, data=sync.data)
    assert Codec().decode(ext).reason is Rejection.UNKNOWN_ID


@pytest.mark.parametrize("kind", ["remote", "error", "fd"])
def test_frames_not_of_the_dbcs_format(kind: str) -> None:
    msg = can.Message(arbitration_id=0x010, is_extended_id=False, dlc=8,
                      is_remote_frame=kind == "remote", is_error_frame=kind == "error",
                      is_fd=kind == "fd", data=None if kind == "remote" else bytes(8))
    assert Codec().decode(msg).reason is Rejection.FRAME_FORMAT


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_dlc_names_message(length: int) -> None:
    good = Codec().encode(SensorSample(1, X, 0.1))[2]
    receiver = Codec()
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                        data=good.data[:length])
    r = receiver.decode(short)
    assert (r.reason, r.status, r.message) == (Rejection.WRONG_DLC, E2EStatus.ERROR, "ROAD_TX")
    assert f"DLC {length}" in r.detail
    tally = Tally(receiver.spec)
    tally.add(r)
    assert tally.counters("ROAD_TX").error == 1


def test_crc_mismatch_names_message_and_signal() -> None:
    good = Codec().encode(SensorSample(1, X, 0.1))[2]
    data = bytearray(good.data)
    data[6] ^= 0x80
    r = Codec().decode(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                                   data=data))
    assert (r.reason, r.status) == (Rejection.E2E_ERROR, E2EStatus.ERROR)
    assert "ROAD_TX" in r.detail and "E2E_CRC" in r.detail


def test_masquerade_under_another_id_is_rejected() -> None:
    # Same layout, different data ID: a ROAD payload under ACTUATOR_CMD's ID fails the CRC.
    codec = Codec()
    road = codec.encode(SensorSample(1, X, 0.1))[2]
    fake = can.Message(arbitration_id=codec.frame_id("ACTUATOR_CMD_TX"), is_extended_id=False,
                       data=road.data)
    assert codec.decode(fake).reason is Rejection.E2E_ERROR


def test_node_status_node_mismatch_is_bad_signal() -> None:
    codec = Codec()
    frame = codec.encode_signals("NODE_STATUS_SENSOR", {
        "NODE": 3, "STATE": 1, "TICK": 0, "E2E_ERRORS": 0, "DEADLINE_MISSES": 0,
        "BUS_ERRORS": 0, "FAILSAFE_REASON": 0, "ALARM": 0})
    r = codec.decode(frame)
    assert r.reason is Rejection.BAD_SIGNAL
    assert "NODE_STATUS_SENSOR" in r.detail and "NODE" in r.detail


@pytest.mark.parametrize(
    ("record", "message", "signal"),
    [
        (ActuatorCommand(1, 1e6), "ACTUATOR_CMD_TX", "FORCE"),
        (ActuatorCommand(1, -math.inf), "ACTUATOR_CMD_TX", "FORCE"),
        (SensorSample(1, (0.0, 0.0, 20.0, 0.0), 0.0), "SENSOR_STATE_B_TX", "X3_SPRUNG_VEL"),
        (SensorSample(1, (math.nan, 0.0, 0.0, 0.0), 0.0), "SENSOR_STATE_A_TX", "X1_SUSP_DEFL"),
        (SensorSample(1, X, 1e4), "ROAD_TX", "ROAD_VEL"),
        (SensorSample(-1, X, 0.0), "SENSOR_STATE_A_TX", "STAMP"),
        (SyncRecord(2**32), "SYNC", "TICK"),
        (SyncRecord(1, period_us=2_000_000), "SYNC", "PERIOD_US"),
        (NodeStatus(NodeId.PLANT, NodeState.RUNNING, 0, e2e_errors=-1), "NODE_STATUS_PLANT",
         "E2E_ERRORS"),
    ],
)
def test_out_of_range_encode_is_an_error_naming_message_and_signal(
    codec: Codec, record: object, message: str, signal: str
) -> None:
    with pytest.raises(EncodeError) as info:
        codec.encode(record)  # type: ignore[arg-type]
    assert message in str(info.value) and signal in str(info.value)


def test_counter_out_of_range_on_encode(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="E2E_COUNTER"):
        codec.encode(SyncRecord(1), counter=15)


def test_identity_errors(codec: Codec) -> None:
    with pytest.raises(EncodeError, match="no RX identity"):
        codec.encode(SyncRecord(1), identity="rx")
    with pytest.raises(EncodeError, match="identity"):
        codec.encode(SyncRecord(1), identity="sideways")  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match="not a netsusp record"):
        codec.encode("hello")  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match="not a sample frame"):
        codec.encode(SamplePart("SYNC", 0, (0.0, 0.0)))
    with pytest.raises(EncodeError, match="2 values needed"):
        codec.encode(SamplePart("SENSOR_STATE_A", 0, (0.0,)))


def test_record_validation() -> None:
    with pytest.raises(ProtocolError, match="4 elements"):
        SensorSample(0, (1.0, 2.0), 0.0)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="int expected"):
        ActuatorCommand(1.5, 0.0)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="NaN"):
        ActuatorCommand(0, math.nan)
    with pytest.raises(ProtocolError, match="NodeStatus.node"):
        NodeStatus(9, NodeState.RUNNING, 0)  # type: ignore[arg-type]
    assert NodeStatus(1, 1, 0).node is NodeId.PLANT  # type: ignore[arg-type]


def test_counters_and_stamps_wrap_on_the_wire(codec: Codec) -> None:
    receiver = Codec()
    status = NodeStatus(NodeId.INJECTOR, NodeState.RUNNING, 70_000, e2e_errors=65_537,
                        bus_errors=257)
    decoded = receiver.decode(codec.encode(status)[0]).record
    # BUS_ERRORS is 3 bits and saturates: 257 transmit failures read 7 ("7 or more").
    assert decoded == NodeStatus(NodeId.INJECTOR, NodeState.RUNNING, 70_000 - 65_536, 1, 0, 7)
    stats = FaultStats(FaultChannel.SENSOR_TO_CONTROLLER, duplicated=4097, tick=5000)
    decoded_stats = receiver.decode(codec.encode(stats)[0]).record
    assert isinstance(decoded_stats, FaultStats) and decoded_stats.duplicated == 1
    assert decoded_stats.tick == 5000 - 4096  # 12 bits on the wire
    near = Codec().decode(codec.encode(stats)[0], reference_tick=4990).record
    assert isinstance(near, FaultStats) and near.tick == 5000  # unwrapped with its 12 bits
    frame = codec.encode(ActuatorCommand(200_000, 1.0))[0]
    assert receiver.decode(frame).record == ActuatorCommand(200_000 % 65_536, 1.0)
    unwrapped = Codec().decode(frame, reference_tick=200_010).record
    assert unwrapped == ActuatorCommand(200_000, 1.0)
    node = Codec().decode(codec.encode(status)[0], reference_tick=69_000).record
    assert isinstance(node, NodeStatus) and node.tick == 70_000


@pytest.mark.parametrize("frame_format", ["classic", "fd"])
def test_command_valid_is_bit_52_of_actuator_cmd(frame_format: str) -> None:
    codec = Codec(netsusp_dbc.path(frame_format))
    for valid in (True, False):
        frame = codec.encode(ActuatorCommand(7, 0.0, valid=valid))[0]
        # bit 52 = byte 6, bit 4 (Intel, counted from bit 0 of byte 0); FORCE 0, bits 53.. 0
        assert frame.data[6] == (0x10 if valid else 0x00)
        assert frame.data[7] == 0
        back = Codec(netsusp_dbc.path(frame_format)).decode(codec.forward(frame))
        assert back.record == ActuatorCommand(7, 0.0, valid=valid)
    assert ActuatorCommand(1, 2.0).valid is True  # the default: existing calls still command
    assert ActuatorCommand(1, 2.0, 0).valid is False  # type: ignore[arg-type]
    for bad in (2, 0.5, "yes"):
        with pytest.raises(ProtocolError, match="ActuatorCommand.valid"):
            ActuatorCommand(1, 2.0, bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("frame_format", ["classic", "fd"])
def test_failsafe_reason_is_the_high_nibble_of_byte_7(frame_format: str) -> None:
    codec = Codec(netsusp_dbc.path(frame_format))
    byte = 7 if frame_format == "classic" else 9  # CAN FD: after the 2-byte E2E header
    for reason, name in enumerate(("NONE", "NO_COMMAND", "SENSOR_HOLD", "RECOVERING",
                                   "PEER_LOST")):
        assert FailSafeReason[name] == reason
        status = NodeStatus(NodeId.PLANT, NodeState.FAIL_SAFE, 0, bus_errors=3,
                            reason=FailSafeReason(reason))
        frame = codec.encode(status)[0]
        # bits 60..63 reason, 59 the alarm, 56..58 bus errors
        assert frame.data[byte] == reason << 4 | 3
        assert codec.decode(frame).record == status
    assert NodeStatus(NodeId.PLANT, NodeState.RUNNING, 0).reason is FailSafeReason.NONE
    data = bytearray(codec.encode(NodeStatus(NodeId.PLANT, NodeState.RUNNING, 0))[0].data)
    data[byte] = 5 << 4  # not in the value table
    if frame_format == "fd":  # a valid CRC and counter, so the value table is what fails
        data[0] = p11_crc(codec.spec.message("NODE_STATUS_PLANT").e2e.seed,  # type: ignore[union-attr]
                          bytes(data[:12]), 0)
    r = codec.decode(can.Message(arbitration_id=codec.frame_id("NODE_STATUS_PLANT"),
                                 is_extended_id=False, data=data, is_fd=codec.spec.is_fd))
    assert r.reason is Rejection.BAD_SIGNAL and "FAILSAFE_REASON" in r.detail


def test_bus_errors_saturate_at_7_and_the_alarm_is_bit_59(codec: Codec) -> None:
    for sent, wire in ((0, 0), (6, 6), (7, 7), (8, 7), (10**6, 7)):
        frame = codec.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 0,
                                        bus_errors=sent))[0]
        assert frame.data[7] & 0x07 == wire and not frame.data[7] & 0x08
    alarm = codec.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 0, alarm=True))[0]
    assert alarm.data[7] & 0x0F == 0x08 and Codec().decode(alarm).record.alarm  # type: ignore[union-attr]


def test_unwrap_stamp() -> None:
    assert unwrap_stamp(65535, 65537) == 65535
    assert unwrap_stamp(1, 65535) == 65537
    assert unwrap_stamp(65535, 0) == 65535  # never negative
    assert unwrap_stamp(5, 5) == 5
    assert unwrap_stamp(10**6 % 65_536, 10**6 + 32_767) == 10**6
    assert unwrap_stamp(10**6 % 65_536, 10**6 - 32_767) == 10**6
    assert unwrap_stamp(10**6 % 65_536, 10**6 - 32_768) == 10**6 - 65_536  # tie: earlier
    with pytest.raises(ProtocolError):
        unwrap_stamp(65536, 0)
    with pytest.raises(ProtocolError):
        unwrap_stamp(0, -1)


def test_a_negative_stamp_is_refused_on_encode() -> None:
    with pytest.raises(EncodeError, match="signal STAMP must be an integer >= 0, got -1"):
        Codec().encode(ActuatorCommand(stamp=-1, force=0.0))


def test_can_filters() -> None:
    codec = Codec()
    filters = can_filters(codec.spec, "SENSOR_STATE_A_RX", "SENSOR_STATE_B_RX")
    assert filters == [
        {"can_id": codec.frame_id("SENSOR_STATE_A_RX"), "can_mask": 0x7FF, "extended": False},
        {"can_id": codec.frame_id("SENSOR_STATE_B_RX"), "can_mask": 0x7FF, "extended": False},
    ]
    with pytest.raises(ProtocolError):
        can_filters(codec.spec, "NOPE")


def test_decode_never_raises_on_garbage_objects() -> None:
    r = Codec().decode(object())  # type: ignore[arg-type]
    assert r.reason is Rejection.MALFORMED and not r.ok and r.error is not None


def test_identity_enum_values() -> None:
    assert Identity("tx") is Identity.TX and str(Identity.RX) == "rx"
