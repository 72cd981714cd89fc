"""The CAN FD variant of the DBC: derived from the classic one, same values, one frame a sample."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import netsusp_dbc
from netsusp_core.prediction import dbc_wire
from netsusp_core.protocol import (
    ActuatorCommand,
    Codec,
    Identity,
    PlantTruth,
    Rejection,
    SensorSample,
    load_spec,
)
from netsusp_nodes.assembly import SampleAssembler

ROOT = Path(__file__).parent.parent
FD = netsusp_dbc.path("fd")
X1 = st.floats(-1.3, 1.3)
V = st.floats(-13.0, 13.0)


def test_the_fd_dbc_is_what_the_script_derives_from_the_classic_one() -> None:
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_fd_dbc.py"), "--check"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_every_value_signal_keeps_its_classic_layout_but_the_start_bit() -> None:
    classic, fd = load_spec(), load_spec(FD)
    assert fd.is_fd and not classic.is_fd
    for m in fd.messages.values():
        assert m.is_fd and m.bitrate_switch, m.name
        parts = {"SENSOR_SAMPLE": ("SENSOR_STATE_A", "SENSOR_STATE_B", "ROAD"),
                 "PLANT_TRUTH": ("PLANT_TRUTH_A", "PLANT_TRUTH_B", "PLANT_TRUTH_C")}
        suffix = m.name[len(m.logical):]
        # the SecOC trailer, its own layout: 12 bytes with the hop tag on the messages the
        # injector forwards (docs/security.md), else 8
        hop = m.identity is not None
        pdu = m.length - (12 if hop else 8)
        assert sorted((s.name, s.start, s.length, s.byte_order) for s in m.signals
                      if s.name.startswith("SECOC_")) == sorted([
            ("SECOC_FRESHNESS", 8 * pdu + 7, 32, "big_endian"),
            ("SECOC_MAC", 8 * (pdu + 4) + 7, 32, "big_endian"),
            *([("SECOC_HOP_MAC", 8 * (pdu + 8) + 7, 32, "big_endian")] if hop else [])]), m.name
        sources = [classic.message(p + suffix) for p in parts.get(m.logical, (m.logical,))]
        added_e2e = all(s.e2e is None for s in sources)  # NODE_STATUS, FAULT_STATS: in FD
        for key in m.layout():  # (name, start, length, ...)
            if key[0].startswith("SECOC_"):
                continue
            if added_e2e and key[0] in ("E2E_CRC", "E2E_COUNTER"):
                (twin,) = {k[2:] for k in classic.message("SYNC").layout()
                           if k[0] == key[0]}  # the header as the classic DBC has it
            else:
                (twin,) = {k[2:] for c in sources for k in c.layout()
                           if k[0] == key[0]} or {None}  # one layout but the start bit
            assert key[2:] == twin, (m.name, key[0])
        if added_e2e:  # moved 2 bytes on by the E2E header; 10 bytes + 8 -> CAN FD 20
            assert m.e2e is not None and m.e2e.max_delta_counter == 7
            assert m.length == 20 and m.secoc is not None and m.secoc.pdu_length == 12
        elif m.logical in parts:  # 16 bytes of sample (+ 4 of padding if forwarded), trailer
            assert m.length == (32 if hop else 24) and m.frame_id == classic.message(
                parts[m.logical][0] + suffix).frame_id
        else:  # ACTUATOR_CMD 8 + 12 = 20; the rest 8 + 8
            assert m.length == classic.message(m.name).length + (12 if hop else 8) == (
                20 if hop else 16)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.tuples(X1, X1, V, V), st.floats(-800.0, 800.0))
def test_a_sample_is_one_fd_frame_and_decodes_as_in_classic(stamp: int, x: tuple[float, ...],
                                                            v: float) -> None:
    sample = SensorSample(stamp, x, v)  # type: ignore[arg-type]
    fd_tx, fd_rx = Codec(FD), Codec(FD)
    (frame,) = fd_tx.encode(sample)
    assert frame.is_fd and frame.bitrate_switch and frame.dlc == 32  # 16 + 4 padding + 12
    fwd = fd_tx.forward(frame)
    assert fwd is not None and fwd.is_fd
    got = SampleAssembler(SensorSample, layout=fd_rx.sample_frames(SensorSample)).add_result(
        fd_rx.decode(fwd, reference_tick=stamp))
    classic_tx, classic_rx = Codec(), Codec()
    assembler = SampleAssembler(SensorSample, layout=classic_rx.sample_frames(SensorSample))
    for f in classic_tx.encode(sample):
        out = assembler.add_result(classic_rx.decode(classic_tx.forward(f), reference_tick=stamp))
    assert got == out  # the same rounding in both formats
    wire = np.array([[*x, v]])
    np.testing.assert_array_equal(dbc_wire(FD).carry_sample(wire.T), dbc_wire().carry_sample(wire.T))


def test_the_crc_covers_the_sixteen_pdu_bytes_and_not_the_trailer() -> None:
    codec = Codec(FD)
    (frame,) = codec.encode(PlantTruth(3, (0.01, 0.02, 0.3, 0.4), 1.0))
    assert frame.data[16:] == bytes(8)  # without security the trailer is sent as zeros

    def flipped(byte: int) -> can.Message:
        data = bytearray(frame.data)
        data[byte] ^= 0x01
        return can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, dlc=24,
                           data=data, is_fd=True, bitrate_switch=True)

    assert Codec(FD).decode(flipped(15)).reason is Rejection.E2E_ERROR  # a reserved PDU bit
    for byte in range(16, 24):  # the SecOC trailer: outside the CRC (SecOC checks it)
        assert Codec(FD).decode(flipped(byte)).ok, byte


def test_a_classic_frame_is_refused_by_the_fd_codec_and_the_other_way_round() -> None:
    classic = Codec().encode(ActuatorCommand(1, 5.0))[0]
    assert Codec(FD).decode(classic).reason is Rejection.FRAME_FORMAT
    fd = Codec(FD).encode(ActuatorCommand(1, 5.0))[0]
    assert Codec().decode(fd).reason is Rejection.FRAME_FORMAT
    assert Codec(FD).messages(SensorSample, Identity.RX) == ("SENSOR_SAMPLE_RX",)
