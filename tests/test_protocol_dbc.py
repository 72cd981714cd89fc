"""The DBC is complete, strict, classic CAN and documents every signal."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import cantools
import pytest

import netsusp_dbc
from netsusp_core.errors import ProtocolError
from netsusp_core.protocol import Identity, load_spec

DBC = Path(__file__).resolve().parents[1] / "dbc" / "netsusp.dbc"
PROTECTED = {"SYNC", "SENSOR_STATE_A", "SENSOR_STATE_B", "ACTUATOR_CMD", "ROAD",
             "PLANT_TRUTH_A", "PLANT_TRUTH_B", "PLANT_TRUTH_C"}
FORWARDED = {"SENSOR_STATE_A", "SENSOR_STATE_B", "ACTUATOR_CMD", "ROAD"}


def test_default_path_is_the_repo_dbc() -> None:
    assert netsusp_dbc.path() == DBC
    assert load_spec() is load_spec(DBC)  # parsed once, shared


def test_dbc_loads_with_cantools_strict() -> None:
    db: Any = cantools.database.load_file(str(DBC), strict=True)
    assert len(db.messages) == 17


def test_classic_can_8_bytes_standard_ids_unique() -> None:
    spec = load_spec()
    ids = [m.frame_id for m in spec.messages.values()]
    assert len(set(ids)) == len(ids)
    for m in spec.messages.values():
        assert m.length == 8 and m.frame_id <= 0x7FF
        assert sum(s.length for s in m.signals) <= 64


def test_priorities_follow_urgency() -> None:
    spec = load_spec()
    fid = {name: m.frame_id for name, m in spec.messages.items()}
    assert fid["SYNC"] == min(fid.values())  # like CANopen SYNC: highest priority
    chain = ["ACTUATOR_CMD_RX", "ACTUATOR_CMD_TX", "SENSOR_STATE_A_RX", "SENSOR_STATE_A_TX",
             "ROAD_RX", "ROAD_TX", "PLANT_TRUTH_A", "NODE_STATUS_PLANT", "FAULT_STATS"]
    assert [fid[n] for n in chain] == sorted(fid[n] for n in chain)
    tick = [m.frame_id for m in spec.messages.values() if m.send_type == "PER_TICK"]
    cyclic = [m.frame_id for m in spec.messages.values() if m.send_type == "CYCLIC"]
    assert max(tick) < min(cyclic)


def test_e2e_on_exactly_the_safety_relevant_messages() -> None:
    spec = load_spec()
    assert {m.logical for m in spec.messages.values() if m.e2e is not None} == PROTECTED
    data_ids: dict[str, int] = {}
    for m in spec.messages.values():
        if m.e2e is None:
            continue
        assert data_ids.setdefault(m.logical, m.e2e.data_id) == m.e2e.data_id  # TX == RX
        assert (m.e2e.crc_byte, m.signal("E2E_COUNTER").start) == (0, 8)
    assert len(set(data_ids.values())) == len(data_ids)


def test_forwarded_messages_have_identical_tx_rx_layouts() -> None:
    spec = load_spec()
    for logical in FORWARDED:
        tx = spec.resolve(logical, Identity.TX)
        rx = spec.resolve(logical, Identity.RX)
        assert tx.name == f"{logical}_TX" and rx.name == f"{logical}_RX"
        assert tx.layout() == rx.layout()
        assert tx.senders != rx.senders and rx.senders == ("INJECTOR",)
    with pytest.raises(ProtocolError, match="no RX identity"):
        spec.resolve("SYNC", Identity.RX)


def test_every_message_and_signal_is_commented_with_unit_range_resolution() -> None:
    spec = load_spec()
    for m in spec.messages.values():
        assert len(m.db.comment or "") > 40, m.name
        for s in m.signals:
            comment = s.comment or ""
            assert len(comment) > 30, (m.name, s.name)
            if (s.scale, s.offset) != (1, 0):  # not an integer carried exactly
                assert s.unit, (m.name, s.name)
                assert "resolution" in comment and "range" in comment, (m.name, s.name)
                assert "quantisation error" in comment, (m.name, s.name)
                stated = re.search(r"resolution ([0-9.eE+-]+) ", comment)
                assert stated and float(stated.group(1)) == abs(s.scale), (m.name, s.name)
                error = re.search(r"quantisation error ([0-9.eE+-]+) ", comment)
                assert error and float(error.group(1)) == abs(s.scale) / 2, (m.name, s.name)


def test_ranges_cover_class_e_peaks() -> None:
    # Class C at 20 m/s (brief): x1 ~0.05 m, x2 <= 0.05 m, velocities <= 0.5 m/s,
    # u <= 1000 N RMS; class E is 4x class C, peaks ~4x RMS.
    spec = load_spec()
    peak_e = {"X1_SUSP_DEFL": 0.05, "X2_TYRE_DEFL": 0.05, "X3_SPRUNG_VEL": 0.5,
              "X4_UNSPRUNG_VEL": 0.5, "FORCE": 1000.0}
    for m in spec.messages.values():
        for s in m.signals:
            if s.name in peak_e:
                need = peak_e[s.name] * 4 * 4
                assert s.maximum >= 1.5 * need and -s.minimum >= 1.5 * need, (m.name, s.name)


def test_stamps_wrap_and_are_16_bit() -> None:
    spec = load_spec()
    for m in spec.messages.values():
        for s in m.signals:
            if s.name == "STAMP":
                assert (s.length, m.wraps[s.name], s.start) == (16, "TICK", 12)


def test_cycle_times() -> None:
    spec = load_spec()
    for m in spec.messages.values():
        if m.name.startswith("NODE_STATUS_"):
            assert (m.send_type, m.cycle_time_ms) == ("CYCLIC", 100)
    assert spec.message("FAULT_STATS").frames_per_cycle == 2


def test_bad_dbc_is_rejected_with_message_and_signal(tmp_path: Path) -> None:
    text = DBC.read_text()
    # Widen X1's declared range beyond its 18-bit field.
    broken = text.replace("[-1.31072|1.31071]", "[-2|2]", 1)
    assert broken != text
    path = tmp_path / "broken.dbc"
    path.write_text(broken)
    with pytest.raises(ProtocolError, match=r"X1_SUSP_DEFL.*does not fit"):
        load_spec(path)
    with pytest.raises(ProtocolError, match="cannot read"):
        load_spec(tmp_path / "missing.dbc")
