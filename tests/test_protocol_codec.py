"""Codec: records <-> frames, identities, forwarding, bad input, stamps, assembly."""

from __future__ import annotations

import math

import can
import pytest

from netsusp_core.errors import EncodeError, ProtocolError
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    E2EStatus,
    FaultChannel,
    FaultStats,
    FrameError,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    PlantTruthPart,
    RoadSample,
    SampleAssembler,
    SensorState,
    SensorStatePart,
    SyncRecord,
    unwrap_stamp,
    wrap_stamp,
)

X = (0.01234, -0.00321, 0.5, -1.25)


@pytest.fixture(params=[True, False], ids=["fast", "cantools"])
def codec(request: pytest.FixtureRequest) -> Codec:
    return Codec(fast=request.param)


def _rx(codec: Codec, frames: tuple[can.Message, ...]) -> list[can.Message]:
    out = []
    for f in frames:
        fwd = codec.forward(f)
        assert fwd is not None
        out.append(fwd)
    return out


def test_frames_have_dbc_ids_and_identities(codec: Codec) -> None:
    frames = codec.encode(SensorState(1, X))
    assert [f.arbitration_id for f in frames] == [codec.frame_id("SENSOR_STATE_A_TX"),
                                                  codec.frame_id("SENSOR_STATE_B_TX")]
    assert all(f.dlc == 8 and not f.is_extended_id for f in frames)
    rx = codec.encode(SensorState(1, X), identity="rx")
    assert [f.arbitration_id for f in rx] == [codec.frame_id("SENSOR_STATE_A_RX"),
                                              codec.frame_id("SENSOR_STATE_B_RX")]
    assert codec.message_name("ROAD", "rx") == "ROAD_RX"
    assert len(codec.encode(PlantTruth(1, X, 0.3))) == 3
    assert len(codec.encode(ActuatorCommand(1, 1.0))) == 1


@pytest.mark.parametrize(
    "record",
    [
        SyncRecord(123456, 10000),
        ActuatorCommand(42, -1234.56),
        RoadSample(42, 0.0731),
        NodeStatus(NodeId.CONTROLLER, NodeState.DEGRADED, 999, 3, 4, 5),
        FaultStats(FaultChannel.CONTROLLER_TO_ACTUATOR, dropped=10, delayed=2, corrupted=1,
                   duplicated=7),
        SensorStatePart(5, 1, (0.25, -0.125)),
        PlantTruthPart(5, 2, (1.5,)),
    ],
    ids=lambda r: type(r).__name__,
)
def test_round_trip_single_frame_records(codec: Codec, record: object) -> None:
    (frame,) = codec.encode(record)  # type: ignore[arg-type]
    rx = codec.forward(frame) or frame
    result = Codec().decode(rx)
    assert result.ok, result.detail
    assert result.record == record


def test_round_trip_sensor_state_via_injector(codec: Codec) -> None:
    receiver = Codec()
    assembler = SampleAssembler()
    delivered = [assembler.add_result(receiver.decode(f))
                 for f in _rx(codec, codec.encode(SensorState(7, X)))]
    assert delivered[0] is None
    assert delivered[1] == SensorState(7, X)


def test_plant_truth_assembles_from_three_parts(codec: Codec) -> None:
    receiver = Codec()
    assembler = SampleAssembler()
    frames = list(codec.encode(PlantTruth(9, X, -0.4)))
    out = [assembler.add_result(receiver.decode(f)) for f in reversed(frames)]
    assert out[:2] == [None, None]
    assert out[2] == PlantTruth(9, X, -0.4)


def test_sample_delivered_only_when_all_parts_pass() -> None:
    sender, receiver, assembler = Codec(), Codec(), SampleAssembler()
    a, b = _rx(sender, sender.encode(SensorState(3, X)))
    broken = bytearray(b.data)
    broken[4] ^= 1
    b_bad = can.Message(arbitration_id=b.arbitration_id, is_extended_id=False, data=broken)
    assert assembler.add_result(receiver.decode(a)) is None
    result = receiver.decode(b_bad)
    assert result.error is FrameError.E2E_ERROR and result.record is None
    assert assembler.add_result(result) is None
    assert assembler.pending == 1


def test_assembler_bounds_pending_and_keys_by_stamp() -> None:
    asm = SampleAssembler(max_pending=2)
    for k in range(5):
        assert asm.add(SensorStatePart(k, 0, (0.0, 0.0))) is None
    assert asm.pending == 2
    assert asm.add(SensorStatePart(0, 1, (1.0, 1.0))) is None  # part A of 0 was evicted
    assert asm.add(SensorStatePart(4, 1, (1.0, 2.0))) == SensorState(4, (0.0, 0.0, 1.0, 2.0))
    asm.reset()
    assert asm.pending == 0
    with pytest.raises(ProtocolError):
        SampleAssembler(max_pending=0)


def test_quantisation_is_what_the_receiver_sees(codec: Codec) -> None:
    (frame,) = codec.encode(ActuatorCommand(1, 100.004999))
    record = Codec().decode(frame).record
    assert isinstance(record, ActuatorCommand)
    assert record.force == pytest.approx(100.0, abs=1e-12)


def test_forward_changes_only_the_id(codec: Codec) -> None:
    (tx,) = codec.encode(RoadSample(5, 0.5))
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
    for k in range(20):
        for f in codec.encode(SensorState(k, X)):
            r = receiver.decode(f)
            assert r.ok and r.status is E2EStatus.OK and r.counter == k % 15
    assert receiver.counters("SENSOR_STATE_A_TX").ok == 20


def test_repeated_and_counter_jump_are_rejected_and_counted(codec: Codec) -> None:
    receiver = Codec(max_delta_counter=2)
    f0 = codec.encode(ActuatorCommand(0, 1.0), counter=0)[0]
    assert receiver.decode(f0).ok
    again = receiver.decode(f0)
    assert (again.error, again.status, again.record) == (FrameError.REPEATED,
                                                         E2EStatus.REPEATED, None)
    assert "ACTUATOR_CMD_TX" in again.detail and "E2E_COUNTER" in again.detail
    jump = receiver.decode(codec.encode(ActuatorCommand(3, 1.0), counter=3)[0])
    assert jump.error is FrameError.WRONG_SEQUENCE and jump.record is None
    ok = receiver.decode(codec.encode(ActuatorCommand(4, 1.0), counter=4)[0])
    assert ok.ok  # resynchronised
    counts = receiver.counters("ACTUATOR_CMD_TX")
    assert (counts.ok, counts.repeated, counts.wrong_sequence) == (2, 1, 1)
    assert receiver.no_new_data("ACTUATOR_CMD_TX") is E2EStatus.NO_NEW_DATA
    assert receiver.counters("ACTUATOR_CMD_TX").no_new_data == 1
    assert receiver.rejected == {FrameError.REPEATED: 1, FrameError.WRONG_SEQUENCE: 1}


def test_max_delta_counter_from_dbc_and_overrides() -> None:
    assert Codec().checker.max_delta("SENSOR_STATE_A_RX") == 7
    assert Codec(max_delta_counter=3).checker.max_delta("SYNC") == 3
    c = Codec(max_delta_counter={"SYNC": 1})
    assert c.checker.max_delta("SYNC") == 1 and c.checker.max_delta("ROAD_RX") == 7
    with pytest.raises(ProtocolError, match="NOPE"):
        Codec(max_delta_counter={"NOPE": 1})


def test_check_false_verifies_crc_but_keeps_no_state(codec: Codec) -> None:
    receiver = Codec()
    f = codec.encode(SyncRecord(5), counter=4)[0]
    for _ in range(3):
        r = receiver.decode(f, check=False)
        assert r.ok and r.status is E2EStatus.OK
    assert receiver.counters("SYNC").ok == 0


# ------------------------------------------------------------------ bad input
def test_unknown_id() -> None:
    r = Codec().decode(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)))
    assert (r.error, r.message, r.record, r.status) == (FrameError.UNKNOWN_ID, None, None, None)
    assert "0x123" in r.detail


def test_extended_id_with_known_number_is_unknown() -> None:
    sync = Codec().encode(SyncRecord(1))[0]
    ext = can.Message(arbitration_id=sync.arbitration_id, is_extended_id=True, data=sync.data)
    assert Codec().decode(ext).error is FrameError.UNKNOWN_ID


@pytest.mark.parametrize("kind", ["remote", "error", "fd"])
def test_not_classic_data_frames(kind: str) -> None:
    msg = can.Message(arbitration_id=0x010, is_extended_id=False, dlc=8,
                      is_remote_frame=kind == "remote", is_error_frame=kind == "error",
                      is_fd=kind == "fd", data=None if kind == "remote" else bytes(8))
    assert Codec().decode(msg).error is FrameError.NOT_CLASSIC_DATA


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_dlc_names_message(length: int) -> None:
    good = Codec().encode(RoadSample(1, 0.1))[0]
    receiver = Codec()
    short = can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                        data=good.data[:length])
    r = receiver.decode(short)
    assert (r.error, r.status, r.message) == (FrameError.WRONG_DLC, E2EStatus.ERROR, "ROAD_TX")
    assert f"DLC {length}" in r.detail
    assert receiver.counters("ROAD_TX").error == 1


def test_crc_mismatch_names_message_and_signal() -> None:
    good = Codec().encode(RoadSample(1, 0.1))[0]
    data = bytearray(good.data)
    data[6] ^= 0x80
    r = Codec().decode(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                                   data=data))
    assert (r.error, r.status) == (FrameError.E2E_ERROR, E2EStatus.ERROR)
    assert "ROAD_TX" in r.detail and "E2E_CRC" in r.detail


def test_masquerade_under_another_id_is_rejected() -> None:
    # Same layout, different data ID: a ROAD payload under ACTUATOR_CMD's ID fails the CRC.
    codec = Codec()
    road = codec.encode(RoadSample(1, 0.1))[0]
    fake = can.Message(arbitration_id=codec.frame_id("ACTUATOR_CMD_TX"), is_extended_id=False,
                       data=road.data)
    assert codec.decode(fake).error is FrameError.E2E_ERROR


def test_node_status_node_mismatch_is_bad_signal() -> None:
    codec = Codec()
    frame = codec.encode_signals("NODE_STATUS_SENSOR", {
        "NODE": 3, "STATE": 1, "TICK": 0, "E2E_ERRORS": 0, "DEADLINE_MISSES": 0,
        "BUS_ERRORS": 0})
    r = codec.decode(frame)
    assert r.error is FrameError.BAD_SIGNAL
    assert "NODE_STATUS_SENSOR" in r.detail and "NODE" in r.detail


@pytest.mark.parametrize(
    ("record", "message", "signal"),
    [
        (ActuatorCommand(1, 1e6), "ACTUATOR_CMD_TX", "FORCE"),
        (ActuatorCommand(1, -math.inf), "ACTUATOR_CMD_TX", "FORCE"),
        (SensorState(1, (0.0, 0.0, 20.0, 0.0)), "SENSOR_STATE_B_TX", "X3_SPRUNG_VEL"),
        (SensorState(1, (math.nan, 0.0, 0.0, 0.0)), "SENSOR_STATE_A_TX", "X1_SUSP_DEFL"),
        (RoadSample(-1, 0.0), "ROAD_TX", "STAMP"),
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
    with pytest.raises(EncodeError, match="part 5"):
        codec.encode(SensorStatePart(0, 5, (0.0, 0.0)))


def test_record_validation() -> None:
    with pytest.raises(ProtocolError, match="4 elements"):
        SensorState(0, (1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="integer"):
        ActuatorCommand(1.5, 0.0)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="NaN"):
        RoadSample(0, math.nan)
    with pytest.raises(ProtocolError):
        NodeStatus(9, NodeState.RUNNING, 0)  # type: ignore[arg-type]


def test_counters_and_stamps_wrap_on_the_wire(codec: Codec) -> None:
    receiver = Codec()
    status = NodeStatus(NodeId.INJECTOR, NodeState.RUNNING, 70_000, e2e_errors=65_537,
                        bus_errors=257)
    decoded = receiver.decode(codec.encode(status)[0]).record
    assert decoded == NodeStatus(NodeId.INJECTOR, NodeState.RUNNING, 70_000 - 65_536, 1, 0, 1)
    stats = FaultStats(FaultChannel.SENSOR_TO_CONTROLLER, duplicated=4097)
    decoded_stats = receiver.decode(codec.encode(stats)[0]).record
    assert isinstance(decoded_stats, FaultStats) and decoded_stats.duplicated == 1
    frame = codec.encode(ActuatorCommand(200_000, 1.0))[0]
    assert receiver.decode(frame).record == ActuatorCommand(200_000 % 65_536, 1.0)
    unwrapped = Codec().decode(frame, reference_tick=200_010).record
    assert unwrapped == ActuatorCommand(200_000, 1.0)
    node = Codec().decode(codec.encode(status)[0], reference_tick=69_000).record
    assert isinstance(node, NodeStatus) and node.tick == 70_000


def test_unwrap_stamp() -> None:
    assert unwrap_stamp(65535, 65537) == 65535
    assert unwrap_stamp(1, 65535) == 65537
    assert unwrap_stamp(65535, 0) == 65535  # never negative
    assert unwrap_stamp(5, 5) == 5
    assert unwrap_stamp(wrap_stamp(10**6), 10**6 + 32_767) == 10**6
    assert unwrap_stamp(wrap_stamp(10**6), 10**6 - 32_767) == 10**6
    assert unwrap_stamp(wrap_stamp(10**6), 10**6 - 32_768) == 10**6 - 65_536  # tie: earlier
    with pytest.raises(ProtocolError):
        unwrap_stamp(65536, 0)
    with pytest.raises(ProtocolError):
        unwrap_stamp(0, -1)
    with pytest.raises(ProtocolError):
        wrap_stamp(-1)


def test_can_filters() -> None:
    codec = Codec()
    filters = codec.can_filters("SENSOR_STATE_A_RX", "SENSOR_STATE_B_RX")
    assert filters == [
        {"can_id": codec.frame_id("SENSOR_STATE_A_RX"), "can_mask": 0x7FF, "extended": False},
        {"can_id": codec.frame_id("SENSOR_STATE_B_RX"), "can_mask": 0x7FF, "extended": False},
    ]
    with pytest.raises(ProtocolError):
        codec.can_filters("NOPE")


def test_decode_never_raises_on_garbage_objects() -> None:
    r = Codec().decode(object())  # type: ignore[arg-type]
    assert r.error is FrameError.MALFORMED and not r.ok


def test_identity_enum_values() -> None:
    assert Identity("tx") is Identity.TX and str(Identity.RX) == "rx"
