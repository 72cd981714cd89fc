"""SecOC-style authentication of the CAN FD frames: AES-CMAC/32, freshness, keys.

Expected values are independent of the code under test: RFC 4493's published AES-CMAC
vectors, MACs recomputed here with ``cryptography`` from the layout docs/security.md
defines, and properties (every flipped bit rejected, every reordering within the window
accepted exactly once).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import pytest
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms
from hypothesis import given, settings
from hypothesis import strategies as st

import netsusp_dbc
from netsusp_core.errors import EncodeError, ProtocolError, SecurityError
from netsusp_core.protocol import (
    FIRST_WINDOW,
    REPLAY_WINDOW,
    ActuatorCommand,
    Codec,
    DecodeResult,
    FaultChannel,
    FaultStats,
    FreshnessWindow,
    Identity,
    NodeId,
    NodeState,
    NodeStatus,
    PlantTruth,
    Rejection,
    SensorSample,
    SyncRecord,
    load_spec,
)
from netsusp_core.protocol.e2e import p11_crc
from netsusp_core.protocol.spec import FD_LENGTHS
from netsusp_nodes.assembly import SampleAssembler
from netsusp_nodes.keyfile import (
    KeyRing,
    Security,
    aes_cmac,
    forwarded_signers,
    link_key,
    verified_signers,
)
from netsusp_nodes.tally import Tally

FD = netsusp_dbc.path("fd")
X = (0.01234, -0.00321, 0.5, -1.25)
#: One made-up 128-bit key per node (never a real one).
KEYS = {"plant": bytes(range(16)), "sensor": bytes(range(16, 32)),
        "controller": bytes(range(32, 48)), "injector": bytes(range(48, 64))}
TRIP = 7


def authenticator(key: bytes, data_id: int, pdu: bytes, trip: int, boot: int,
                  counter: int) -> bytes:
    """The 4-byte MAC SecOC sends, its definition written out (docs/security.md): the first
    32 bits of AES-CMAC over data ID (2 bytes) || PDU || trip | boot | counter (8 bytes)."""
    fv = trip << 32 | boot << 28 | counter
    return aes_cmac(key, data_id.to_bytes(2, "big") + pdu + fv.to_bytes(8, "big"))[:4]


class Counted(Codec):
    """A codec whose checking decodes are tallied, as a node's are (:class:`Tally`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.tally = Tally(self.spec)

    def decode(self, msg: can.Message, *, check: bool = True,
               reference_tick: int | None = None) -> DecodeResult:
        result = super().decode(msg, check=check, reference_tick=reference_tick)
        if check:
            self.tally.add(result)
        return result


def codec(node: str, *, boot: int = 0, trip: int = TRIP,
          keys: dict[str, bytes] | None = None) -> Counted:
    """``node``'s codec: the key ring KeyRing.load would give it, this trip and boot."""
    ring = KeyRing.for_node(trip, keys or KEYS, node)
    return Counted(FD, Security(ring, node, boot=boot))


def cmac32(key: bytes, message: bytes) -> bytes:
    mac = cmac.CMAC(algorithms.AES(key))
    mac.update(message)
    return mac.finalize()[:4]


def link(sender: str, forwarder: str = "injector") -> bytes:
    """The link key as docs/security.md defines it: AES-CMAC(K_sender, "netsusp-link:" ||
    forwarder), with ``cryptography`` here (not the code under test)."""
    mac = cmac.CMAC(algorithms.AES(KEYS[sender]))
    mac.update(b"netsusp-link:" + forwarder.encode())
    return mac.finalize()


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
    for counter, frame in enumerate(frames):  # 8 PDU + 12 trailer: 20, a CAN FD length
        assert frame.dlc == len(frame.data) == 20 and frame.is_fd
        pdu, fv32, mac, hop = (frame.data[:8], frame.data[8:12], frame.data[12:16],
                               frame.data[16:20])
        assert fv32 == (3 << 28 | counter).to_bytes(4, "big")  # boot 3, counter 0, 1, 2
        full_fv = (TRIP << 32 | 3 << 28 | counter).to_bytes(8, "big")
        message = data_id.to_bytes(2, "big") + pdu + full_fv
        assert mac == cmac32(KEYS["controller"], message)
        assert hop == cmac32(link("controller"), message)  # the same input, the link key
        assert spec.e2e is not None  # the CRC covers the 8 PDU bytes only
        assert frame.data[0] == p11_crc(spec.e2e.seed, bytes(pdu), 0)
    assert authenticator(KEYS["controller"], data_id, bytes(frames[0].data[:8]), TRIP, 3,
                         0) == frames[0].data[12:16]


def test_a_sample_frame_is_32_bytes_its_padding_zero_and_in_the_authentic_pdu() -> None:
    (frame,) = codec("sensor").encode(SensorSample(4, X, 0.2))
    spec = load_spec(FD).message("SENSOR_SAMPLE_TX")
    assert frame.dlc == len(frame.data) == 32  # 16 + 12 = 28 is no CAN FD length: 32
    assert spec.secoc is not None and spec.secoc.pdu_length == 20
    assert frame.data[16:20] == bytes(4)  # the padding: zero
    pdu, fv = bytes(frame.data[:20]), (TRIP << 32).to_bytes(8, "big")  # boot 0, counter 0
    message = (0x032).to_bytes(2, "big") + pdu + fv
    assert frame.data[20:24] == bytes(4)
    assert frame.data[24:28] == cmac32(KEYS["sensor"], message)
    assert frame.data[28:32] == cmac32(link("sensor"), message)
    assert spec.e2e is not None and frame.data[0] == p11_crc(spec.e2e.seed, pdu, 0)


def _cmac_by_hand(key: bytes, message: bytes) -> bytes:
    """AES-CMAC written out from RFC 4493 section 2 (subkeys K1, K2, CBC over AES-ECB)."""
    from cryptography.hazmat.primitives.ciphers import Cipher, modes

    def aes(block: bytes) -> bytes:
        enc = Cipher(algorithms.AES(key), modes.ECB()).encryptor()
        return enc.update(block) + enc.finalize()

    def dbl(block: bytes) -> bytes:
        n = int.from_bytes(block, "big") << 1
        return ((n & (2**128 - 1)) ^ (0x87 if n >> 128 else 0)).to_bytes(16, "big")

    k1 = dbl(aes(bytes(16)))
    k2 = dbl(k1)
    blocks = [message[i:i + 16] for i in range(0, max(len(message), 1), 16)]
    last = blocks[-1]
    if len(last) == 16 and message:
        last = bytes(a ^ b for a, b in zip(last, k1, strict=True))
    else:
        padded = last + b"\x80" + bytes(15 - len(last))
        last = bytes(a ^ b for a, b in zip(padded, k2, strict=True))
    x = bytes(16)
    for block in [*blocks[:-1], last]:
        x = aes(bytes(a ^ b for a, b in zip(x, block, strict=True)))
    return x


def test_the_link_key_is_the_cmac_of_label_and_forwarder_under_the_senders_key() -> None:
    # the hand-written CMAC first reproduces RFC 4493's four examples ...
    for length, tag in ((0, "bb1d6929e95937287fa37d129b756746"),
                        (16, "070a16b46b4d4144f79bdd9dd04a287c"),
                        (40, "dfa66747de9ae63030ca32611497c827"),
                        (64, "51f0bebf7e3b9d92fc49741779363cfe")):
        assert _cmac_by_hand(RFC4493_KEY, RFC4493_M[:length]).hex() == tag
    # ... then gives the link key of the RFC key towards the injector: 21 bytes,
    # "netsusp-link:injector", two blocks, the second padded (K2)
    label = b"netsusp-link:injector"
    assert len(label) == 21
    expected = _cmac_by_hand(RFC4493_KEY, label)
    assert expected.hex() == "bb34e64cc3c822102ee19d7b767f2f7c"
    assert link_key(RFC4493_KEY, "injector") == expected
    assert link_key(RFC4493_KEY, NodeId.INJECTOR) == expected
    assert link_key(KEYS["sensor"], "injector") == link("sensor")
    assert link_key(KEYS["sensor"], "plant") != link("sensor")  # per forwarder
    with pytest.raises(SecurityError, match="node 'gateway' is not one of"):
        link_key(RFC4493_KEY, "gateway")


def test_the_dbc_declares_data_ids_signers_and_receivers() -> None:
    spec = load_spec(FD)
    assert spec.is_authenticated and spec.forwarders == {"INJECTOR"}
    hop = {"ACTUATOR_CMD_TX", "ACTUATOR_CMD_RX", "SENSOR_SAMPLE_TX", "SENSOR_SAMPLE_RX"}
    for m in spec.messages.values():
        assert m.secoc is not None
        trailer = 12 if m.name in hop else 8
        assert m.secoc.pdu_length == m.length - trailer and m.secoc.trailer_bytes == trailer
        assert m.secoc.forwarder == ("INJECTOR" if m.name in hop else "")
        assert m.length in FD_LENGTHS
        partner = spec.partner(m)
        tx = partner if m.identity is Identity.RX and partner is not None else m
        # each identity its own data ID; SECOC_MAC covers the TX identity's, end to end
        assert m.secoc.data_id == m.frame_id and m.secoc.end_to_end_id == tx.frame_id
        assert m.secoc.signer == tx.senders[0] and m.secoc.rx == (m.identity is Identity.RX)
    assert {n: spec.message(n).length for n in sorted(hop)} == {
        "ACTUATOR_CMD_RX": 20, "ACTUATOR_CMD_TX": 20, "SENSOR_SAMPLE_RX": 32,
        "SENSOR_SAMPLE_TX": 32}
    assert spec.message("ACTUATOR_CMD_RX").secoc.signer == "CONTROLLER"  # type: ignore[union-attr]
    assert spec.message("SENSOR_SAMPLE_RX").secoc.signer == "SENSOR"  # type: ignore[union-attr]
    assert verified_signers(spec, "injector") == frozenset()  # the network: no keys
    assert forwarded_signers(spec, "injector") == {"sensor", "controller"}  # link keys
    assert forwarded_signers(spec, "plant") == frozenset()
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
            read = injector.decode(frame)  # the injector verifies the hop tag ...
            assert read.ok and read.authenticated is True, read.detail
            frame = injector.forward(frame)  # ... and forwards the trailer unchanged
            assert frame is not None
        elif sender is not injector:
            read = injector.decode(frame)  # a heartbeat, SYNC: read, not verified
            assert read.ok and read.authenticated is False
        result = receiver.decode(frame, reference_tick=5)
        assert result.ok and result.authenticated is True, result.detail
        got = result.record
        if isinstance(record, SensorSample | PlantTruth):
            got = SampleAssembler(type(record), layout=receiver.sample_frames(
                type(record))).add_result(result)
        assert got == record
        seen.add(result.logical)
    assert seen == {m.logical for m in load_spec(FD).messages.values()}


def test_without_security_the_trailer_is_zero_and_not_checked() -> None:
    plain = Codec(FD)
    (frame,) = plain.encode(ActuatorCommand(1, 2.0))
    assert frame.data[8:] == bytes(12)  # freshness, MAC, hop MAC
    assert plain.encode(SensorSample(1, X, 0.0))[0].data[16:] == bytes(16)  # + padding
    assert Codec(FD).decode(frame).ok  # today's behaviour: nothing checks the trailer
    result = codec("plant").decode(plain.forward(frame))  # type: ignore[arg-type]
    assert result.reason is Rejection.BAD_MAC
    signed = codec("controller").encode(ActuatorCommand(1, 2.0), identity="rx")[0]
    assert Codec(FD).decode(signed).ok  # a codec without security ignores the trailer


# -- forgery, tampering, wrong keys -------------------------------------------------------------

@pytest.mark.parametrize("name", ["SYNC", "ACTUATOR_CMD_RX", "SENSOR_SAMPLE_RX",
                                  "ACTUATOR_CMD_TX", "SENSOR_SAMPLE_TX", "PLANT_TRUTH",
                                  "NODE_STATUS_SENSOR", "FAULT_STATS"])
def test_every_single_bit_flip_is_rejected(name: str) -> None:
    logical = name.removesuffix("_RX").removesuffix("_TX")
    senders = {"SYNC": "plant", "ACTUATOR_CMD": "controller", "SENSOR_SAMPLE": "sensor",
               "PLANT_TRUTH": "plant", "NODE_STATUS_SENSOR": "sensor", "FAULT_STATS": "injector"}
    # the TX identities at the injector: it verifies their hop tags with the link keys
    receiver_of = {"PLANT_TRUTH": "sensor", "SENSOR_SAMPLE_RX": "controller",
                   "ACTUATOR_CMD_TX": "injector", "SENSOR_SAMPLE_TX": "injector"}
    record: object = {
        "SYNC": SyncRecord(9, 1000), "ACTUATOR_CMD": ActuatorCommand(9, 3.5),
        "SENSOR_SAMPLE": SensorSample(9, X, 0.1), "PLANT_TRUTH": PlantTruth(9, X, 0.1),
        "NODE_STATUS_SENSOR": NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 9),
        "FAULT_STATS": FaultStats(FaultChannel.CONTROLLER_TO_ACTUATOR, 1)}[logical]
    identity = "rx" if name.endswith("_RX") else "tx"
    sender = senders[logical]
    (frame,) = codec(sender).encode(record, identity=identity)  # type: ignore[arg-type]
    receiver = codec(receiver_of.get(name, "plant" if sender != "plant" else "controller"))
    secoc = load_spec(FD).message(name).secoc
    assert secoc is not None
    pdu = len(frame.data) - secoc.trailer_bytes  # padding included: the CRC covers it
    forwarder = receiver_of.get(name) == "injector"
    final = codec({"ACTUATOR_CMD": "plant", "SENSOR_SAMPLE": "controller"}.get(logical, "plant"))
    mac_bits = range(8 * secoc.mac_byte, 8 * secoc.mac_byte + 32)
    for bit in range(8 * len(frame.data)):
        data = bytearray(frame.data)
        data[bit // 8] ^= 1 << (bit % 8)
        if forwarder and bit in mac_bits:
            # SECOC_MAC is the one thing the injector cannot check (no sender's key): it
            # reads the frame as genuine, forwards it, and the final receiver rejects it.
            assert receiver.decode(copy(frame, data), check=False).ok, bit
            out = receiver.forward(copy(frame, data))
            assert out is not None
            r = final.decode(out)
            assert r.reason is Rejection.BAD_MAC and "SECOC_MAC" in r.detail, (bit, r.detail)
            continue
        r = receiver.decode(copy(frame, data))
        assert not r.ok, bit
        protected = load_spec(FD).message(name).e2e is not None
        expected = Rejection.E2E_ERROR if protected and bit < 8 * pdu else Rejection.BAD_MAC
        assert r.reason is expected, (bit, r.detail)
    result = receiver.decode(frame)  # no rejected frame changed the freshness state
    assert result.ok and result.authenticated is True
    checked = 8 * len(frame.data) - (len(mac_bits) if forwarder else 0)
    assert receiver.tally.rejected.get(Rejection.BAD_MAC, 0) + receiver.tally.rejected.get(
        Rejection.E2E_ERROR, 0) == checked


def test_a_wrong_key_or_another_trip_is_bad_mac_and_counts_no_e2e_error() -> None:
    other = dict(KEYS, controller=bytes(16))
    plant = codec("plant")
    for sender in (codec("controller", keys=other), codec("controller", trip=TRIP - 1)):
        frame = sender.encode(ActuatorCommand(1, 2.0), identity="rx")[0]
        r = plant.decode(frame)
        assert r.reason is Rejection.BAD_MAC and "SECOC_MAC" in r.detail, r.detail
        assert "ACTUATOR_CMD_RX" in r.detail and r.record is None
    assert plant.tally.rejected == {Rejection.BAD_MAC: 2}
    assert plant.tally.counters("ACTUATOR_CMD_RX").error == 0  # the CRC was good: not an E2E error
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
    data[12:16] = authenticator(KEYS["injector"], 0x021, bytes(data[:8]), TRIP, 0, 5)
    assert plant.decode(copy(plain, data)).reason is Rejection.BAD_MAC
    # It holds the controller's link key, so it can make a valid hop tag -- but not the
    # SECOC_MAC: whatever it puts there, the plant rejects it.
    ring = KeyRing.for_node(TRIP, KEYS, "injector")
    data[16:20] = authenticator(ring.link_key("controller", "injector"), 0x021,
                                bytes(data[:8]), TRIP, 0, 5)
    assert data[16:20] == cmac32(link("controller"), (0x021).to_bytes(2, "big") + data[:8]
                                 + (TRIP << 32 | 5).to_bytes(8, "big"))
    for guess in (bytes(data[16:20]), bytes(4), b"\xff" * 4):  # the hop tag as the MAC, ...
        data[12:16] = guess
        r = plant.decode(copy(plain, data))
        assert r.reason is Rejection.BAD_MAC and "SECOC_MAC" in r.detail, r.detail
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


def _forged(record: object, counter: int) -> can.Message:
    """What an attacker without keys sends: the TX frame with a valid E2E CRC and the
    expected E2E counter, a plausible freshness value, made-up tags."""
    (frame,) = Codec(FD).encode(record, counter=counter)  # type: ignore[arg-type]
    data = bytearray(frame.data)
    pdu = len(data) - 12
    data[pdu:pdu + 4] = (0).to_bytes(4, "big")
    data[pdu + 4:] = b"\x5a" * 8
    return copy(frame, data)


@pytest.mark.parametrize(("sender", "record"), [
    ("controller", ActuatorCommand(3, 250.0)), ("sensor", SensorSample(3, X, 0.2))])
def test_the_injector_verifies_the_tx_frames_it_forwards(sender: str, record: object) -> None:
    injector = codec("injector")
    (genuine,) = codec(sender).encode(record)  # type: ignore[arg-type]
    # The measured attack: a frame with the right stamp, E2E CRC and counter, sent before
    # the genuine one.  It used to end the injector's phase for that stamp and make the
    # genuine frame REPEATED at its E2E check; now it is BAD_MAC and changes no state.
    forged = _forged(record, counter=0)
    assert forged.data[:8] == genuine.data[:8] or isinstance(record, SensorSample)
    r = injector.decode(forged)
    assert r.reason is Rejection.BAD_MAC and "SECOC_HOP_MAC" in r.detail, r.detail
    assert r.record is None and r.logical is not None
    ok = injector.decode(genuine)
    assert ok.ok and ok.authenticated is True and ok.status is not None, ok.detail
    assert ok.status.value == "OK"  # not REPEATED: the forged frame never reached E2E
    # A copy of the genuine frame (a replay): REPLAYED, before the E2E check.
    again = injector.decode(genuine)
    assert again.reason is Rejection.REPLAYED and "SECOC_FRESHNESS" in again.detail
    assert injector.tally.rejected == {Rejection.BAD_MAC: 1, Rejection.REPLAYED: 1}
    name = ok.message
    assert name is not None and injector.tally.counters(name).error == 0


def test_a_hop_tag_under_any_other_key_is_bad_mac_at_the_injector() -> None:
    injector = codec("injector")
    (genuine,) = codec("controller").encode(ActuatorCommand(1, 1.0))
    message = ((0x021).to_bytes(2, "big") + bytes(genuine.data[:8])
               + (TRIP << 32).to_bytes(8, "big"))
    for key in (KEYS["controller"],  # the sender's own key (the SECOC_MAC copied)
                link("sensor"),  # the other sender's link key
                aes_cmac(KEYS["controller"], b"netsusp-link:plant"),  # another forwarder
                bytes(16)):
        data = bytearray(genuine.data)
        data[16:20] = cmac32(key, message)
        r = injector.decode(copy(genuine, data))
        assert r.reason is Rejection.BAD_MAC and "SECOC_HOP_MAC" in r.detail, r.detail
    assert injector.decode(genuine).ok  # the window was not moved by any of them


def test_the_final_receiver_checks_both_tags() -> None:
    # A genuine SECOC_MAC with a zero hop tag (made by someone who saw the frame before
    # it was forwarded? it was not: a hop tag altered after the injector): BAD_MAC.
    (frame,) = codec("controller").encode(ActuatorCommand(2, 3.0), identity="rx")
    data = bytearray(frame.data)
    data[16:20] = bytes(4)
    r = codec("plant").decode(copy(frame, data))
    assert r.reason is Rejection.BAD_MAC and "SECOC_HOP_MAC" in r.detail, r.detail


def test_without_the_senders_key_the_injector_cannot_sign_even_with_its_link_key() -> None:
    injector = codec("injector")
    for record in (ActuatorCommand(1, 1.0), SensorSample(1, X, 0.0)):
        for identity in ("tx", "rx"):
            with pytest.raises(EncodeError, match="cannot sign it"):
                injector.encode(record, identity=identity)  # type: ignore[arg-type]
    ring = KeyRing.for_node(TRIP, KEYS, "injector")
    assert set(ring.keys) == {"injector"}
    assert ring.link_keys == {("controller", "injector"): link("controller"),
                              ("sensor", "injector"): link("sensor")}
    assert not set(ring.link_keys.values()) & set(KEYS.values())


def test_the_injector_reads_its_own_rx_identities_without_verifying() -> None:
    # The RX identities are what it sends itself; it never reads them (its filters), and
    # if it did it would not touch the freshness state its TX check keeps.
    injector = codec("injector")
    (tx,) = codec("controller").encode(ActuatorCommand(5, 1.0))
    rx = injector.forward(tx)
    assert rx is not None
    r = injector.decode(rx)
    assert r.ok and r.authenticated is False
    assert injector.decode(tx).ok  # not REPLAYED


def test_a_ring_short_of_a_signers_key_verifies_nothing_of_that_signer() -> None:
    """A ring made by hand with the plant's key only: the controller's commands are BAD_MAC
    (no key to check them), never accepted unverified; a ring that holds the controller's
    key but not the injector's cannot be an end receiver of ACTUATOR_CMD_RX at all."""
    plant = Codec(FD, Security(KeyRing(TRIP, {"plant": KEYS["plant"]}), "plant"))
    controller, injector = codec("controller"), codec("injector")
    (frame,) = controller.encode(ActuatorCommand(3, 10.0))
    got = plant.decode(injector.forward(frame))  # type: ignore[arg-type]
    assert got.reason is Rejection.BAD_MAC and "no key of its signer controller" in got.detail
    short = KeyRing(TRIP, {k: KEYS[k] for k in ("plant", "controller", "sensor")})
    with pytest.raises(SecurityError, match="ACTUATOR_CMD_RX is the injector's to forward: "
                       "verifying it needs the injector's key"):
        Codec(FD, Security(short, "plant"))


# -- freshness: replay, reordering, the window, boots ------------------------------------------

def test_replay_of_an_accepted_frame_is_replayed() -> None:
    sensor, plant = codec("sensor"), codec("plant")
    frame = sensor.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 1))[0]
    assert plant.decode(frame).ok
    again = plant.decode(frame)
    assert again.reason is Rejection.REPLAYED and "SECOC_FRESHNESS" in again.detail
    assert plant.decode(frame, check=False).ok  # a log reader checks the MAC, keeps no state
    assert plant.tally.rejected == {Rejection.REPLAYED: 1}


@settings(max_examples=80, deadline=None)
@given(st.permutations(range(REPLAY_WINDOW)))
def test_reordering_within_the_window_is_accepted_exactly_once(order: list[int]) -> None:
    """The network reorders: commands 0..63 (counters all within the window of 63) as the
    injector forwards them, in any order (the RX identity is ordered by stamp, not by the
    E2E counter)."""
    controller, injector, plant = codec("controller"), codec("injector"), codec("plant")
    frames = [injector.forward(controller.encode(ActuatorCommand(k, 1.0))[0])
              for k in range(REPLAY_WINDOW)]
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
    controller, injector, plant = codec("controller"), codec("injector"), codec("plant")
    frames = [injector.forward(controller.encode(ActuatorCommand(k, 1.0))[0])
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
    assert new.data[12:16] == (1 << 28).to_bytes(4, "big")  # SECOC_FRESHNESS: boot 1
    assert plant.decode(new).ok
    assert plant.decode(old[45]).reason is Rejection.STALE  # the old boot: never again
    assert plant.decode(rebooted.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING,
                                                   1))[0]).ok


def test_a_first_counter_beyond_the_first_window_is_stale_unless_the_receiver_restarted(
) -> None:
    """Item 5 of issue 17: no receiver that starts with the run accepts an arbitrary first
    counter (a frame replayed from later in the trip would set its window)."""
    assert FreshnessWindow().check(0, FIRST_WINDOW + 1) == "STALE"
    assert FreshnessWindow().check(0, FIRST_WINDOW) is None
    assert FreshnessWindow(None).check(0, 2**20) is None  # a restarted receiver: any
    late = FreshnessWindow()
    assert late.check(0, 7) is None and late.check(2, FIRST_WINDOW + 1) == "STALE"
    controller = codec("controller")
    frames = [controller.encode(NodeStatus(NodeId.CONTROLLER, NodeState.RUNNING, k))[0]
              for k in range(FIRST_WINDOW + 2)]
    assert codec("plant").decode(frames[-1]).reason is Rejection.STALE
    assert codec("plant").decode(frames[-2]).ok  # counter FIRST_WINDOW: the last accepted
    assert codec("plant", boot=1).decode(frames[-1]).ok  # restarted: it joins late


def test_the_injectors_duplicate_shows_as_replayed() -> None:
    controller, injector, plant = codec("controller"), codec("injector"), codec("plant")
    frame = injector.forward(controller.encode(ActuatorCommand(4, 1.0))[0])
    assert frame is not None
    assert plant.decode(frame).ok
    assert plant.decode(frame).reason is Rejection.REPLAYED  # the DUPLICATE fault
    assert plant.tally.counters("ACTUATOR_CMD_RX").duplicated == 0  # never reached the E2E check


# -- fuzz: random frames at every ID and length -----------------------------------------------

FD_IDS = sorted(m.frame_id for m in load_spec(FD).messages.values())


@settings(max_examples=1500, deadline=None)
@given(st.one_of(st.sampled_from(FD_IDS), st.integers(0, 0x7FF)), st.sampled_from(FD_LENGTHS),
       st.data(), st.booleans(), st.booleans())
def test_random_frames_never_pass_authentication(frame_id: int, length: int,
                                                 data: st.DataObject, fd: bool,
                                                 check: bool) -> None:
    payload = data.draw(st.binary(min_size=length, max_size=length))
    for name in ("plant", "controller", "injector"):
        receiver = codec(name)
        msg = can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=length,
                          data=payload, is_fd=fd, bitrate_switch=fd)
        result = receiver.decode(msg, check=check)
        if name == "injector" and result.ok:  # what it reads unverified: not forwarded
            spec = load_spec(FD).by_id[frame_id]
            assert result.authenticated is False and spec.identity is not Identity.TX
            continue
        assert not result.ok and result.record is None


GENUINE = {
    "ACTUATOR_CMD_TX": ("controller", ActuatorCommand(8, -12.0), "injector"),
    "SENSOR_SAMPLE_TX": ("sensor", SensorSample(8, X, 0.4), "injector"),
    "ACTUATOR_CMD_RX": ("controller", ActuatorCommand(8, -12.0), "plant"),
    "SENSOR_SAMPLE_RX": ("sensor", SensorSample(8, X, 0.4), "controller"),
}


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(sorted(GENUINE)), st.data(), st.booleans())
def test_altered_forwarded_frames_never_raise_and_never_pass(name: str, data: st.DataObject,
                                                             check: bool) -> None:
    sender, record, node = GENUINE[name]
    (frame,) = codec(sender).encode(record, identity=name[-2:].lower())  # type: ignore[arg-type]
    spec = load_spec(FD).message(name)
    assert spec.secoc is not None
    original = bytes(frame.data)
    positions = data.draw(st.lists(st.integers(0, len(original) - 1), min_size=1, max_size=6,
                                   unique=True))
    altered = bytearray(original)
    for i in positions:
        altered[i] = data.draw(st.integers(0, 255).filter(lambda b, i=i: b != original[i]))
    receiver = codec(node)
    result = receiver.decode(copy(frame, altered), check=check)
    mac = set(range(spec.secoc.mac_byte, spec.secoc.mac_byte + 4))
    if node == "injector" and set(positions) <= mac:
        assert result.ok  # SECOC_MAC: the final receiver's to check (test above)
    else:
        assert not result.ok and result.record is None
        assert result.reason in (Rejection.E2E_ERROR, Rejection.BAD_MAC), result.detail
    # the genuine frame after it: accepted, unless the injector took the altered copy
    # (same freshness value) into its window
    assert receiver.decode(frame).ok is not (result.ok and check)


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
    with pytest.raises(SecurityError, match="holds no key of plant"):  # it could not sign
        Security(KeyRing.for_node(TRIP, KEYS, "injector"), "plant")
    assert "00010203" not in repr(ring)  # never print key material


def test_the_counter_runs_out_with_an_error() -> None:
    sender = codec("sensor")
    sender._secoc._next[0x702] = 2**28  # type: ignore[union-attr]  # noqa: SLF001 - the 2**28th frame of a boot
    with pytest.raises(EncodeError, match="counter used up.*boot \\+ 1"):
        sender.encode(NodeStatus(NodeId.SENSOR, NodeState.RUNNING, 0))


@pytest.mark.parametrize(("old", "new", "message"), [
    # CMAC32_HOP on a message with no hop tag: the trailer does not match the profile
    ('BA_ "SecOCProfile" BO_ 80 1;', 'BA_ "SecOCProfile" BO_ 80 2;',
     r"PLANT_TRUTH: SECOC_FRESHNESS must be .* bytes 12\.\.15 .*SecOCProfile CMAC32_HOP"),
    # a hop tag under plain CMAC32
    ('BA_ "SecOCProfile" BO_ 32 2;', 'BA_ "SecOCProfile" BO_ 32 1;',
     r"ACTUATOR_CMD_RX: SECOC_HOP_MAC needs SecOCProfile CMAC32_HOP"),
])
def test_the_dbc_check_names_a_trailer_unlike_its_profile(tmp_path: Path, old: str, new: str,
                                                          message: str) -> None:
    text = FD.read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / "bad_fd.dbc"
    path.write_text(text.replace(old, new), encoding="utf-8")
    with pytest.raises(ProtocolError, match=message):
        load_spec(path)


def test_a_tx_frame_re_sent_as_rx_fails_and_so_does_the_reverse() -> None:
    """The MAC binds direction and hop: a keyless process that re-sends the controller's
    ACTUATOR_CMD_TX at once under the RX identifier (bypassing the network) fails the
    plant's check of the injector's hop tag; an RX frame re-sent as TX fails the
    injector's check of the sender's link-key tag.  The genuine path passes."""
    controller, injector, plant = codec("controller"), codec("injector"), codec("plant")
    (tx,) = controller.encode(ActuatorCommand(5, 42.0))
    rx_id = load_spec(FD).message("ACTUATOR_CMD_RX").frame_id

    def as_id(frame: can.Message, frame_id: int) -> can.Message:
        return can.Message(arbitration_id=frame_id, data=bytes(frame.data), dlc=frame.dlc,
                           is_fd=True, bitrate_switch=True, is_extended_id=False)

    bypass = plant.decode(as_id(tx, rx_id))
    assert bypass.reason is Rejection.BAD_MAC and "SECOC_HOP_MAC" in bypass.detail
    assert "injector's" in bypass.detail
    assert injector.decode(tx).authenticated is True
    rx = injector.forward(tx)
    assert rx is not None and plant.decode(rx).record == ActuatorCommand(5, 42.0)
    reverse = codec("injector").decode(as_id(rx, tx.arbitration_id))
    assert reverse.reason is Rejection.BAD_MAC and "link key" in reverse.detail
