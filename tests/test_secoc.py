"""SecOC-style authentication of the CAN FD frames: AES-CMAC/32, freshness, keys.

Expected values are independent of the code under test: RFC 4493's published AES-CMAC
vectors, MACs recomputed here with ``cryptography`` from the layout docs/security.md
defines, and properties (every flipped bit rejected, every reordering within the window
accepted exactly once).
"""

from __future__ import annotations

import can
import pytest
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms
from hypothesis import given, settings
from hypothesis import strategies as st

from netsusp_core.errors import EncodeError, ProtocolError, SecurityError
from netsusp_core.protocol import (
    REPLAY_WINDOW,
    ActuatorCommand,
    Codec,
    FaultChannel,
    FaultStats,
    FreshnessWindow,
    Identity,
    KeyRing,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    Rejection,
    Security,
    SensorSample,
    SyncRecord,
    aes_cmac,
    authenticator,
    default_dbc_path,
    load_spec,
    verified_signers,
)
from netsusp_core.protocol.e2e import p11_crc
from netsusp_core.protocol.spec import FD_LENGTHS

FD = default_dbc_path("fd")
X = (0.01234, -0.00321, 0.5, -1.25)
#: One made-up 128-bit key per node (never a real one).
KEYS = {"plant": bytes(range(16)), "sensor": bytes(range(16, 32)),
        "controller": bytes(range(32, 48)), "injector": bytes(range(48, 64))}
TRIP = 7


def codec(node: str, *, boot: int = 0, trip: int = TRIP,
          keys: dict[str, bytes] | None = None) -> Codec:
    """``node``'s codec: the key ring KeyRing.load would give it, this trip and boot."""
    ring = KeyRing.for_node(trip, keys or KEYS, node)
    return Codec(FD, Security(ring, node, boot=boot))


def cmac32(key: bytes, message: bytes) -> bytes:
    mac = cmac.CMAC(algorithms.AES(key))
    mac.update(message)
    return mac.finalize()[:4]


def copy(frame: can.Message, data: bytes | bytearray) -> can.Message:
    return can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False,
                       dlc=len(data), data=bytes(data), is_fd=True, bitrate_switch=True)


# -- AES-CMAC: RFC 4493, section 4 (key 2b7e1516 28aed2a6 abf71588 09cf4f3c) ----------------

RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_M = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172a" "ae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52ef" "f69f2445df4f9b17ad2b417be66c3710")


@pytest.mark.parametrize(("length", "tag"), [
    (0, "bb1d6929e95937287fa37d129b756746"),  # Example 1: the empty message
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),  # Example 2
    (40, "dfa66747de9ae63030ca32611497c827"),  # Example 3
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),  # Example 4
])
def test_aes_cmac_rfc4493_vectors(length: int, tag: str) -> None:
    assert aes_cmac(RFC4493_KEY, RFC4493_M[:length]).hex() == tag


def test_aes_cmac_refuses_a_short_key() -> None:
    with pytest.raises(SecurityError, match="key of 15 bytes"):
        aes_cmac(bytes(15), b"")


# -- the trailer, written out --------------------------------------------------------------

def test_the_trailer_is_freshness_and_the_truncated_cmac_over_id_pdu_and_full_fv() -> None:
    sender = codec("controller", boot=3)
    frames = [sender.encode(ActuatorCommand(k, 12.5))[0] for k in range(3)]
    spec = load_spec(FD).message("ACTUATOR_CMD_TX")
    data_id = 0x021  # SecOCDataId: the CAN ID of the TX identity (docs/security.md)
    for counter, frame in enumerate(frames):
        assert frame.dlc == len(frame.data) == 16 and frame.is_fd
        pdu, fv32, mac = frame.data[:8], frame.data[8:12], frame.data[12:]
        assert fv32 == (3 << 28 | counter).to_bytes(4, "big")  # boot 3, counter 0, 1, 2
        full_fv = (TRIP << 32 | 3 << 28 | counter).to_bytes(8, "big")
        assert mac == cmac32(KEYS["controller"], data_id.to_bytes(2, "big") + pdu + full_fv)
        assert spec.e2e is not None  # the CRC covers the 8 PDU bytes only
        assert frame.data[0] == p11_crc(spec.e2e.seed, bytes(pdu), 0)
    assert authenticator(KEYS["controller"], data_id, bytes(frames[0].data[:8]), TRIP, 3,
                         0) == frames[0].data[12:]


def test_the_dbc_declares_data_ids_signers_and_receivers() -> None:
    spec = load_spec(FD)
    assert spec.is_authenticated and spec.forwarders == {"INJECTOR"}
    for m in spec.messages.values():
        assert m.secoc is not None and m.secoc.pdu_length == m.length - 8
        partner = spec.partner(m)
        tx = partner if m.identity is Identity.RX and partner is not None else m
        assert m.secoc.data_id == tx.frame_id and m.secoc.signer == tx.senders[0]
    assert spec.message("ACTUATOR_CMD_RX").secoc.signer == "CONTROLLER"  # type: ignore[union-attr]
    assert spec.message("SENSOR_SAMPLE_RX").secoc.signer == "SENSOR"  # type: ignore[union-attr]
    assert verified_signers(spec, "injector") == frozenset()  # the network: no keys
    assert verified_signers(spec, "plant") == {"controller", "sensor", "injector"}


# -- round trips ------------------------------------------------------------------------------

def test_every_fd_message_round_trips_authenticated() -> None:
    plant, sensor, controller, injector = (codec(n) for n in ("plant", "sensor", "controller",
                                                              "injector"))
    cases: list[tuple[Codec, object, Codec, bool]] = [  # sender, record, receiver, forwarded
        (plant, SyncRecord(5, 1000), controller, False),
        (plant, PlantTruth(5, X, 0.3), sensor, False),
        (sensor, SensorSample(5, X, 0.3), controller, True),
        (controller, ActuatorCommand(5, -40.5), plant, True),
        (controller, ActuatorCommand(6, 0.0, valid=False), plant, True),
        (injector, FaultStats(FaultChannel.SENSOR_TO_CONTROLLER, 1, 2, 3, 4), plant, False),
        *((c, NodeStatus(NodeId[n.upper()], NodeState.RUNNING, 5, 1, 2, 3), r, False)
          for c, n, r in ((plant, "plant", sensor), (sensor, "sensor", plant),
                          (controller, "controller", plant), (injector, "injector", plant))),
    ]
    seen = set()
    for sender, record, receiver, forwarded in cases:
        (frame,) = sender.encode(record)  # type: ignore[arg-type]
        if forwarded:
            read = injector.decode(frame)  # the injector reads without verifying ...
            assert read.ok and read.authenticated is False
            frame = injector.forward(frame)  # ... and forwards the trailer unchanged
            assert frame is not None
        result = receiver.decode(frame, reference_tick=5)
        assert result.ok and result.authenticated is True, result.detail
        got = result.record
        if isinstance(record, SensorSample | PlantTruth):
            got = receiver.assembler(type(record)).add_result(result)
        assert got == record
        seen.add(result.logical)
    assert seen == {m.logical for m in load_spec(FD).messages.values()}


def test_without_security_the_trailer_is_zero_and_not_checked() -> None:
    plain = Codec(FD)
    (frame,) = plain.encode(ActuatorCommand(1, 2.0))
    assert frame.data[8:] == bytes(8)
    assert Codec(FD).decode(frame).ok  # today's behaviour: nothing checks the trailer
    result = codec("plant").decode(plain.forward(frame))  # type: ignore[arg-type]
    assert result.reason is Rejection.BAD_MAC
    signed = codec("controller").encode(ActuatorCommand(1, 2.0), identity="rx")[0]
    assert Codec(FD).decode(signed).ok  # a codec without security ignores the trailer


# -- forgery, tampering, wrong keys -------------------------------------------------------------

@pytest.mark.parametrize("name", ["SYNC", "ACTUATOR_CMD_RX", "SENSOR_SAMPLE_RX",
                                  "PLANT_TRUTH", "NODE_STATUS_SENSOR", "FAULT_STATS"])
def test_every_single_bit_flip_is_rejected(name: str) -> None:
    senders = {"SYNC": "plant", "ACTUATOR_CMD_RX": "controller", "SENSOR_SAMPLE_RX": "sensor",
               "PLANT_TRUTH": "plant", "NODE_STATUS_SENSOR": "sensor", "FAULT_STATS": "injector"}
    receiver_of = {"PLANT_TRUTH": "sensor", "SENSOR_SAMPLE_RX": "controller"}
    record: object = {
        "SYNC": SyncRecord(9, 1000), "ACTUATOR_CMD_RX": ActuatorCommand(9, 3.5),
        "SENSOR_SAMPLE_RX": SensorSample(9, X, 0.1), "PLANT_TRUTH": PlantTruth(9, X, 0.1),
        "NODE_STATUS_SENSOR": NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 9),
        "FAULT_STATS": FaultStats(FaultChannel.CONTROLLER_TO_ACTUATOR, 1)}[name]
    identity = "rx" if name.endswith("_RX") else "tx"
    (frame,) = codec(senders[name]).encode(record, identity=identity)  # type: ignore[arg-type]
    receiver = codec(receiver_of.get(name, "plant" if senders[name] != "plant" else "controller"))
    pdu = len(frame.data) - 8
    for bit in range(8 * len(frame.data)):
        data = bytearray(frame.data)
        data[bit // 8] ^= 1 << (bit % 8)
        r = receiver.decode(copy(frame, data))
        assert not r.ok, bit
        protected = load_spec(FD).message(name).e2e is not None
        expected = Rejection.E2E_ERROR if protected and bit < 8 * pdu else Rejection.BAD_MAC
        assert r.reason is expected, (bit, r.detail)
    assert receiver.decode(frame).ok  # no rejected frame changed the freshness state
    assert receiver.rejected.get(Rejection.BAD_MAC, 0) + receiver.rejected.get(
        Rejection.E2E_ERROR, 0) == 8 * len(frame.data)


def test_a_wrong_key_or_another_trip_is_bad_mac_and_counts_no_e2e_error() -> None:
    other = dict(KEYS, controller=bytes(16))
    plant = codec("plant")
    for sender in (codec("controller", keys=other), codec("controller", trip=TRIP - 1)):
        frame = sender.encode(ActuatorCommand(1, 2.0), identity="rx")[0]
        r = plant.decode(frame)
        assert r.reason is Rejection.BAD_MAC and "SECOC_MAC" in r.detail, r.detail
        assert "ACTUATOR_CMD_RX" in r.detail and r.record is None
    assert plant.rejected == {Rejection.BAD_MAC: 2}
    assert plant.counters("ACTUATOR_CMD_RX").error == 0  # the CRC was good: not an E2E error
    good = codec("controller").encode(ActuatorCommand(1, 2.0), identity="rx")[0]
    assert plant.decode(good).ok


def test_a_forged_frame_never_moves_the_window() -> None:
    controller, plant = codec("controller"), codec("plant")
    frames = [controller.encode(ActuatorCommand(k, 1.0), identity="rx")[0] for k in range(3)]
    assert plant.decode(frames[0]).ok
    forged = bytearray(frames[1].data)
    forged[8:12] = (0 << 28 | 10_000).to_bytes(4, "big")  # a far-ahead counter, MAC unchanged
    assert plant.decode(copy(frames[1], forged)).reason is Rejection.BAD_MAC
    assert [plant.decode(f).ok for f in frames[1:]] == [True, True]  # not STALE


def test_the_injector_cannot_make_a_frame_the_plant_accepts_as_the_controllers() -> None:
    injector, plant = codec("injector"), codec("plant")
    assert set(KeyRing.for_node(TRIP, KEYS, "injector").keys) == {"injector"}
    with pytest.raises(EncodeError, match="ACTUATOR_CMD_RX: signed by controller's key"):
        injector.encode(ActuatorCommand(1, 5000.0), identity="rx")
    with pytest.raises(EncodeError, match="ACTUATOR_CMD_TX: signed by controller's key"):
        injector.encode(ActuatorCommand(1, 5000.0))
    # Its own key over a command it made (a valid E2E CRC, a fresh counter): BAD_MAC.
    plain = Codec(FD).encode(ActuatorCommand(1, 5000.0), identity="rx")[0]
    data = bytearray(plain.data)
    data[8:12] = (5).to_bytes(4, "big")
    data[12:] = authenticator(KEYS["injector"], 0x021, bytes(data[:8]), TRIP, 0, 5)
    assert plant.decode(copy(plain, data)).reason is Rejection.BAD_MAC
    # A genuine command altered in flight (force changed, CRC recomputed): BAD_MAC.
    genuine = codec("controller").encode(ActuatorCommand(2, 10.0))[0]
    forwarded = injector.forward(genuine)
    assert forwarded is not None
    forced = bytearray(forwarded.data)
    forced[5] ^= 0x40  # a FORCE bit
    spec = load_spec(FD).message("ACTUATOR_CMD_RX").e2e
    assert spec is not None
    forced[0] = p11_crc(spec.seed, bytes(forced[:8]), 0)
    assert plant.decode(copy(forwarded, forced)).reason is Rejection.BAD_MAC
    # What it may do: forward unchanged (accepted once), or send copies (REPLAYED).
    assert plant.decode(forwarded).ok
    assert plant.decode(injector.forward(genuine)).reason is Rejection.REPLAYED  # type: ignore[arg-type]
    # Its own frames verify.
    stats = injector.encode(FaultStats(FaultChannel.SENSOR_TO_CONTROLLER, 1))[0]
    assert plant.decode(stats).authenticated is True


def test_a_codec_refuses_a_key_ring_short_of_a_signers_key() -> None:
    ring = KeyRing(TRIP, {"plant": KEYS["plant"]})  # a ring made by hand, short of keys
    with pytest.raises(SecurityError, match="node plant.*no key for controller"):
        Codec(FD, Security(ring, "plant"))


# -- freshness: replay, reordering, the window, boots ------------------------------------------

def test_replay_of_an_accepted_frame_is_replayed() -> None:
    sensor, plant = codec("sensor"), codec("plant")
    frame = sensor.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 1))[0]
    assert plant.decode(frame).ok
    again = plant.decode(frame)
    assert again.reason is Rejection.REPLAYED and "SECOC_FRESHNESS" in again.detail
    assert plant.decode(frame, check=False).ok  # a log reader checks the MAC, keeps no state
    assert plant.rejected == {Rejection.REPLAYED: 1}


@settings(max_examples=80, deadline=None)
@given(st.permutations(range(REPLAY_WINDOW)))
def test_reordering_within_the_window_is_accepted_exactly_once(order: list[int]) -> None:
    sensor, plant = codec("sensor"), codec("plant")
    frames = [sensor.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, k))[0]
              for k in range(REPLAY_WINDOW)]  # counters 0..63: all within the window of 63
    assert [plant.decode(frames[i]).ok for i in order] == [True] * REPLAY_WINDOW
    assert {plant.decode(frames[i]).reason for i in order} == {Rejection.REPLAYED}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 300), max_size=80))
def test_the_window_accepts_each_counter_once_and_nothing_below_it(seq: list[int]) -> None:
    # The rule of docs/security.md, written as sets: a counter is accepted if it was not
    # accepted before and is above (highest accepted so far - 64).
    window, accepted, highest = FreshnessWindow(), set(), -1
    for counter in seq:
        verdict = window.check(0, counter)
        if counter in accepted:
            expected = "REPLAYED" if counter > highest - REPLAY_WINDOW else "STALE"
        else:
            expected = None if counter > highest - REPLAY_WINDOW else "STALE"
        assert verdict == expected, (counter, highest)
        if verdict is None:
            accepted.add(counter)
            highest = max(highest, counter)


def test_older_than_the_window_is_stale() -> None:
    sensor, plant = codec("sensor"), codec("plant")
    frames = [sensor.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, k))[0]
              for k in range(101)]
    assert plant.decode(frames[100]).ok  # highest 100: the window holds 37..100
    assert plant.decode(frames[36]).reason is Rejection.STALE
    assert plant.decode(frames[37]).ok
    assert plant.decode(frames[37]).reason is Rejection.REPLAYED


def test_a_restarted_sender_with_boot_plus_one_is_accepted_and_resets() -> None:
    plant = codec("plant")
    first = codec("controller", boot=0)
    old = [first.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING, k))[0]
           for k in range(50)]
    assert all(plant.decode(f).ok for f in old[:40])
    rebooted = codec("controller", boot=1)  # its counters start at 0 again
    new = rebooted.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING, 0))[0]
    assert new.data[8:12] == (1 << 28).to_bytes(4, "big")
    assert plant.decode(new).ok
    assert plant.decode(old[45]).reason is Rejection.STALE  # the old boot: never again
    assert plant.decode(rebooted.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING,
                                                   1))[0]).ok


def test_the_injectors_duplicate_shows_as_replayed() -> None:
    controller, injector, plant = codec("controller"), codec("injector"), codec("plant")
    frame = injector.forward(controller.encode(ActuatorCommand(4, 1.0))[0])
    assert frame is not None
    assert plant.decode(frame).ok
    assert plant.decode(frame).reason is Rejection.REPLAYED  # the DUPLICATE fault
    assert plant.counters("ACTUATOR_CMD_RX").duplicated == 0  # never reached the E2E check


# -- fuzz: random frames at every ID and length -----------------------------------------------

FD_IDS = sorted(m.frame_id for m in load_spec(FD).messages.values())


@settings(max_examples=1500, deadline=None)
@given(st.one_of(st.sampled_from(FD_IDS), st.integers(0, 0x7FF)), st.sampled_from(FD_LENGTHS),
       st.data(), st.booleans(), st.booleans())
def test_random_frames_never_pass_authentication(frame_id: int, length: int,
                                                 data: st.DataObject, fd: bool,
                                                 check: bool) -> None:
    payload = data.draw(st.binary(min_size=length, max_size=length))
    for name in ("plant", "controller"):
        receiver = codec(name)
        msg = can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=length,
                          data=payload, is_fd=fd, bitrate_switch=fd)
        result = receiver.decode(msg, check=check)
        assert not result.ok and result.record is None


# -- setup errors ----------------------------------------------------------------------------

def test_classic_frames_with_security_are_refused() -> None:
    ring = KeyRing.for_node(TRIP, KEYS, "plant")
    with pytest.raises(ProtocolError, match=r"classic frames have no room for a MAC") as info:
        Codec(None, Security(ring, "plant"))
    assert 'frame_format = "fd"' in str(info.value) and "docs/security.md" in str(info.value)


def test_security_checks_its_arguments() -> None:
    ring = KeyRing.for_node(TRIP, KEYS, "plant")
    assert Security(ring, NodeId.PLANT).node == "plant" and Security(ring, "PLANT").trip == TRIP
    with pytest.raises(SecurityError, match="boot must be an int in 0..15, got 16"):
        Security(ring, "plant", boot=16)
    with pytest.raises(SecurityError, match="trip must be an int in 0..4294967295"):
        Security(ring, "plant", trip=2**32)
    with pytest.raises(SecurityError, match="node 'gateway' is not one of"):
        Security(ring, "gateway")
    with pytest.raises(SecurityError, match="no key for plant"):  # it could not sign
        Security(KeyRing.for_node(TRIP, KEYS, "injector"), "plant")
    assert "00010203" not in repr(ring)  # never print key material


def test_the_counter_runs_out_with_an_error() -> None:
    sender = codec("sensor")
    sender._tx_counter[0x702] = 2**28  # noqa: SLF001 - the 2**28th frame of a boot
    with pytest.raises(EncodeError, match="counter used up.*boot \\+ 1"):
        sender.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 0))
