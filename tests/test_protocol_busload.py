"""Frame times and bus load (docs/protocol.md, "Bus load", quotes these figures).

Every expected number is derived by hand in the comments (ISO 11898-1:2015 field
lengths), never taken from the code under test.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import netsusp_dbc
from netsusp_core.canbus import (
    BUS_SEGMENTS,
    FdFrameBits,
    bus_load,
    fd_frame_bits,
    frame_bits,
    frame_time_s,
    message_buses,
    message_frame_time_s,
    topology_load,
)
from netsusp_core.errors import ParameterError, ProtocolError
from netsusp_core.protocol import load_spec

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "protocol.md"
FD = netsusp_dbc.path("fd")
US = 1e-6  # s


def test_classic_frame_bits_by_hand() -> None:
    # 47 fixed bits + 8n data + floor((34 + 8n - 1)/4) stuff bits:
    # n = 8: 47 + 64 + floor(97/4) = 111 + 24 = 135; n = 0: 47 + floor(33/4) = 55.
    # The Linux kernel's can_frame_bits(false, false, true, true, n) stuffs
    # 19 + 8n + 16 bits (CRC delimiter too): 99 + floor(98/4) = 123, + 9 + 3 = 135 as well.
    assert frame_bits(8) == 135
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(0) == 55
    assert frame_bits(0, worst_case_stuffing=False) == 47
    for bad in (-1, 9):
        with pytest.raises(ParameterError, match=f"data_bytes = {bad}"):
            frame_bits(bad)


@pytest.mark.parametrize(
    ("n", "nominal", "data"),
    [
        # L = 17 + 5 + 8n bits are dynamically stuffed, S = floor((L - 1)/4), 4 of them in
        # the arbitration phase.  Nominal: 17 + 4 + 12 = 33 always.
        # n = 8:  L = 86,  S = 21; data 5 + 64 + 17 + 27 + 1 = 114   (total 147)
        (8, 33, 114),
        # n = 16: L = 150, S = 37; data 5 + 128 + 33 + 27 + 1 = 194  (total 227)
        (16, 33, 194),
        # n = 0:  L = 22,  S = 5;  data 5 + 0 + 1 + 27 + 1 = 34      (total 67)
        (0, 33, 34),
        # n = 20: CRC-21, L = 182, S = 45; data 5 + 160 + 41 + 32 + 1 = 239 (total 272)
        (20, 33, 239),
        # n = 24: CRC-21, L = 214, S = 53; data 5 + 192 + 49 + 32 + 1 = 279 (total 312)
        (24, 33, 279),
        # n = 32: CRC-21, L = 278, S = 69; data 5 + 256 + 65 + 32 + 1 = 359 (total 392)
        (32, 33, 359),
        # n = 64: L = 534, S = 133; data 5 + 512 + 129 + 32 + 1 = 679 (total 712)
        (64, 33, 679),
    ],
)
def test_fd_frame_bits_by_hand(n: int, nominal: int, data: int) -> None:
    bits = fd_frame_bits(n)
    assert bits == FdFrameBits(nominal, data)
    # Independent reference: Linux include/linux/can/length.h (v6.5+),
    # can_frame_bits(is_fd=true, is_eff=false, bitstuffing=true, intermission=true, n)
    # = (22 + 8n) + floor((22 + 8n - 1)/4) + (28 if n <= 16 else 33) + 9 + 3.
    kernel = (22 + 8 * n) + (22 + 8 * n - 1) // 4 + (28 if n <= 16 else 33) + 9 + 3
    assert bits.total == kernel


def test_fd_frame_bits_without_stuffing() -> None:
    # n = 8, no dynamic stuff bits: nominal 17 + 12 = 29, data 5 + 64 + 27 + 1 = 97
    # (the 6 fixed stuff bits of the CRC field stay).
    assert fd_frame_bits(8, worst_case_stuffing=False) == FdFrameBits(29, 97)
    for bad in (9, 13, 65, -1):
        with pytest.raises(ParameterError, match=f"data_bytes = {bad}"):
            fd_frame_bits(bad)


@pytest.mark.parametrize(
    ("n", "fd", "brs", "bitrate", "data_bitrate", "microseconds"),
    [
        (8, False, False, 500_000, None, 270.0),  # 135 bits x 2 us
        (8, False, False, 125_000, None, 1080.0),  # 135 x 8 us
        (8, False, False, 1_000_000, 4_000_000, 135.0),  # classic: the data rate is unused
        (8, True, True, 500_000, 2_000_000, 123.0),  # 33 x 2 us + 114 x 0.5 us = 66 + 57
        (16, True, True, 500_000, 2_000_000, 163.0),  # 66 + 194 x 0.5 = 66 + 97
        (8, True, True, 1_000_000, 4_000_000, 61.5),  # 33 x 1 + 114 x 0.25
        (16, True, True, 1_000_000, 4_000_000, 81.5),  # 33 + 194 x 0.25 = 33 + 48.5
        (24, True, True, 500_000, 2_000_000, 205.5),  # 66 + 279 x 0.5 = 66 + 139.5
        (24, True, True, 1_000_000, 4_000_000, 102.75),  # 33 + 279 x 0.25 = 33 + 69.75
        (20, True, True, 500_000, 2_000_000, 185.5),  # 66 + 239 x 0.5 = 66 + 119.5
        (20, True, True, 1_000_000, 4_000_000, 92.75),  # 33 + 239 x 0.25 = 33 + 59.75
        (32, True, True, 500_000, 2_000_000, 245.5),  # 66 + 359 x 0.5 = 66 + 179.5
        (32, True, True, 1_000_000, 4_000_000, 122.75),  # 33 + 359 x 0.25 = 33 + 89.75
        (8, True, False, 500_000, None, 294.0),  # FD without BRS: 147 bits x 2 us
    ],
)
def test_frame_time_by_hand(n: int, fd: bool, brs: bool, bitrate: int,
                            data_bitrate: int | None, microseconds: float) -> None:
    t = frame_time_s(n, bitrate, data_bitrate, fd=fd, bitrate_switch=brs)
    assert t == pytest.approx(microseconds * US, rel=1e-12)


def test_frame_time_rejects_bad_rates() -> None:
    with pytest.raises(ParameterError, match="data_bitrate = None"):
        frame_time_s(8, 500_000, fd=True, bitrate_switch=True)
    with pytest.raises(ParameterError, match="data_bitrate = 250000"):
        frame_time_s(8, 500_000, 250_000, fd=True)
    with pytest.raises(ParameterError, match="bitrate = 0"):
        frame_time_s(8, 0)
    with pytest.raises(ParameterError, match="bitrate = inf"):
        frame_time_s(8, float("inf"))


def test_message_frame_time_follows_the_dbc() -> None:
    classic, fd = load_spec(), load_spec(FD)
    assert message_frame_time_s(classic.message("SYNC"), 500_000) == pytest.approx(270 * US)
    # CAN FD: 8 + 8 bytes (the SecOC trailer) and 16 + 8; the forwarded messages with the
    # 12-byte trailer (the hop MAC): 8 + 12 = 20 and 16 + 4 padding + 12 = 32.
    assert message_frame_time_s(fd.message("SYNC"), 500_000, 2_000_000) == pytest.approx(
        163 * US)
    assert message_frame_time_s(fd.message("PLANT_TRUTH"), 500_000,
                                2_000_000) == pytest.approx(205.5 * US)
    for identity in ("TX", "RX"):
        assert message_frame_time_s(fd.message(f"ACTUATOR_CMD_{identity}"), 500_000,
                                    2_000_000) == pytest.approx(185.5 * US)
        assert message_frame_time_s(fd.message(f"SENSOR_SAMPLE_{identity}"), 500_000,
                                    2_000_000) == pytest.approx(245.5 * US)


# The lead's rule, written out per message: the segment of every node that sends or
# receives a frame, the injector (on both sides) not counting.
GATEWAY_BUSES_CLASSIC = {
    "SYNC": ("A", "B"), "PLANT_TRUTH_A": ("A",), "PLANT_TRUTH_B": ("A",),
    "PLANT_TRUTH_C": ("A",), "SENSOR_STATE_A_TX": ("A",), "SENSOR_STATE_B_TX": ("A",),
    "ROAD_TX": ("A",), "SENSOR_STATE_A_RX": ("B",), "SENSOR_STATE_B_RX": ("B",),
    "ROAD_RX": ("B",), "ACTUATOR_CMD_TX": ("B",), "ACTUATOR_CMD_RX": ("A",),
    "NODE_STATUS_PLANT": ("A", "B"), "NODE_STATUS_SENSOR": ("A", "B"),
    "NODE_STATUS_CONTROLLER": ("A", "B"), "NODE_STATUS_INJECTOR": ("A", "B"),
    "FAULT_STATS": ("A", "B"),
}
GATEWAY_BUSES_FD = {
    "SYNC": ("A", "B"), "PLANT_TRUTH": ("A",), "SENSOR_SAMPLE_TX": ("A",),
    "SENSOR_SAMPLE_RX": ("B",), "ACTUATOR_CMD_TX": ("B",), "ACTUATOR_CMD_RX": ("A",),
    "NODE_STATUS_PLANT": ("A", "B"), "NODE_STATUS_SENSOR": ("A", "B"),
    "NODE_STATUS_CONTROLLER": ("A", "B"), "NODE_STATUS_INJECTOR": ("A", "B"),
    "FAULT_STATS": ("A", "B"),
}


def test_message_buses_follow_the_dbc_receivers() -> None:
    assert message_buses(load_spec(), "gateway") == GATEWAY_BUSES_CLASSIC
    assert message_buses(load_spec(FD), "gateway") == GATEWAY_BUSES_FD
    assert set(message_buses(load_spec(), "single").values()) == {("CAN",)}
    assert set(BUS_SEGMENTS) == {"single", "gateway"}
    with pytest.raises(ParameterError, match="topology = 'ring'"):
        message_buses(load_spec(), "ring")  # type: ignore[arg-type]


def test_a_message_only_the_gateway_touches_is_on_no_bus(tmp_path: Path) -> None:
    dbc = (ROOT / "dbc" / "netsusp.dbc").read_text()
    # FAULT_STATS: INJECTOR -> PLANT, SENSOR, CONTROLLER; make it INJECTOR -> INJECTOR
    start = dbc.index("BO_ 1920 FAULT_STATS")
    end = dbc.index("\n\n", start)
    block = dbc[start:end].replace("PLANT,SENSOR,CONTROLLER", "INJECTOR")
    path = tmp_path / "lonely.dbc"
    path.write_text(dbc[:start] + block + dbc[end:])
    with pytest.raises(ProtocolError, match="FAULT_STATS"):
        message_buses(load_spec(path), "gateway")


@pytest.mark.parametrize(
    ("period", "bits_per_s", "load"),
    [(0.1, 21_870, 0.04374), (0.01, 167_670, 0.33534), (0.001, 1_625_670, 3.25134)],
)
def test_bus_load_classic_500k(period: float, bits_per_s: float, load: float) -> None:
    # 12 x 135 = 1620 bits per tick; 42 cyclic frames/s x 135 = 5 670 bit/s.
    result = bus_load(period)
    assert result.frames_per_tick == 12  # SYNC + 3 PLANT_TRUTH + 2x(2 SENSOR_STATE, ROAD, CMD)
    assert result.cyclic_frames_per_s == pytest.approx(42.0)  # 4 NODE_STATUS x 10/s + 2/s
    assert result.bits_per_s == pytest.approx(bits_per_s)
    assert result.load == pytest.approx(load)
    assert result.data_bitrate is None
    assert result.min_period_s == pytest.approx(1620 / (500_000 - 5_670))  # 3.277 ms
    assert result.min_period_design_s == pytest.approx(1620 / (0.7 * 500_000 - 5_670))
    assert result.min_period_at(0.5) == pytest.approx(1620 / (250_000 - 5_670))  # 6.63 ms
    assert result.fits is (load <= 0.7)


# Per-tick busy time [us] and load at T = 1 ms (cyclic: 42 frames/s x C):
# classic 500k, C = 270: single 12 x 270 = 3240 -> 324 % + 42 x 270e-6 = 1.134 % -> 325.134 %
#   gateway A 8 x 270 = 2160 -> 217.134 %, B 5 x 270 = 1350 -> 136.134 %
# FD 500k/2M, every frame with its SecOC trailer: C = 163 (SYNC: 16 bytes), 185.5
# (ACTUATOR_CMD: 20, with the hop MAC; NODE_STATUS, FAULT_STATS: 20, with the E2E header
# CAN FD adds), 205.5 (PLANT_TRUTH: 24), 245.5 (SENSOR_SAMPLE: 32, with the hop MAC and 4
# padding bytes); cyclic 42 x 185.5 us = 0.7791 %
#   single 163 + 205.5 + 2 x 185.5 + 2 x 245.5 = 1230.5 -> 123.05 % + 0.7791 % = 123.8291 %
#   gateway A SYNC, CMD_RX, SAMPLE_TX, TRUTH: 163 + 185.5 + 245.5 + 205.5 = 799.5 -> 80.7291 %
#   gateway B SYNC, CMD_TX, SAMPLE_RX: 163 + 185.5 + 245.5 = 594 -> 60.1791 %
# FD 1M/4M, C = 81.5 / 102.75 / 92.75 / 122.75: single 81.5 + 102.75 + 2 x 92.75
#   + 2 x 122.75 = 615.25 -> 61.525 % + 42 x 92.75 us = 0.38955 % -> 61.91455 %
@pytest.mark.parametrize(
    ("dbc", "bitrate", "data", "topology", "expected"),
    [
        (None, 500_000, None, "single", {"CAN": (12, 3240, 3.25134)}),
        (None, 500_000, None, "gateway", {"A": (8, 2160, 2.17134), "B": (5, 1350, 1.36134)}),
        (FD, 500_000, 2_000_000, "single", {"CAN": (6, 1230.5, 1.238291)}),
        (FD, 500_000, 2_000_000, "gateway", {"A": (4, 799.5, 0.807291),
                                              "B": (3, 594, 0.601791)}),
        (FD, 1_000_000, 4_000_000, "single", {"CAN": (6, 615.25, 0.6191455)}),
    ],
)
def test_topology_load_at_1khz_by_hand(dbc: Path | None, bitrate: int, data: int | None,
                                       topology: str,
                                       expected: dict[str, tuple[int, float, float]]) -> None:
    loads = topology_load(1e-3, bitrate, data_bitrate=data, topology=topology,  # type: ignore[arg-type]
                          dbc_path=dbc)
    assert set(loads) == set(expected)
    for bus, (frames, busy_us, load) in expected.items():
        assert loads[bus].frames_per_tick == frames
        assert loads[bus].busy_s_per_tick == pytest.approx(busy_us * US)
        assert loads[bus].load == pytest.approx(load, rel=1e-5)
        assert loads[bus].cyclic_frames_per_s == pytest.approx(42.0)


def test_fd_1khz_at_500k_2m_fits_70_percent_on_neither_topology() -> None:
    # One bus: 1230.5 us / (0.7 - 0.007791) = 1.7776 ms; at 100 %: / (1 - 0.007791) = 1.2402 ms
    load = topology_load(1e-3, 500_000, data_bitrate=2_000_000, dbc_path=FD)["CAN"]
    assert not load.fits
    assert load.min_period_design_s == pytest.approx(1230.5e-6 / (0.7 - 42 * 185.5e-6),
                                                     rel=1e-9)
    assert load.min_period_s == pytest.approx(1230.5e-6 / (1 - 42 * 185.5e-6), rel=1e-9)
    # Gateway: bus A 799.5 us a tick, 80.7 %: 70 % from 799.5 / (0.7 - 0.007791) = 1.1550 ms.
    gateway = topology_load(1e-3, 500_000, data_bitrate=2_000_000, topology="gateway",
                            dbc_path=FD)
    assert not gateway["A"].fits and gateway["B"].fits
    assert gateway["A"].min_period_design_s == pytest.approx(
        799.5e-6 / (0.7 - 42 * 185.5e-6), rel=1e-9)
    # 1 M / 4 Mbit/s: A 81.5 + 92.75 + 122.75 + 102.75 = 399.75 us + 42 x 92.75 us/s:
    # 40.36 %; B 81.5 + 92.75 + 122.75 = 297 us: 30.09 %.
    fast = topology_load(1e-3, 1_000_000, data_bitrate=4_000_000, topology="gateway",
                         dbc_path=FD)
    assert fast["A"].load == pytest.approx(0.39975 + 42 * 92.75e-6, rel=1e-9)
    assert fast["B"].load == pytest.approx(0.297 + 42 * 92.75e-6, rel=1e-9)
    assert all(b.fits for b in fast.values())


# Figures docs/protocol.md quotes in its text, each derived by hand above or here.
DOC_FIGURES = (
    "135 bits", "111 bits", "270 µs", "147 bits", "227 bits", "312 bits", "123 µs", "163 µs",
    "205.5 µs", "61.5 µs", "81.5 µs", "102.75 µs", "4.37 %", "33.5 %", "325 %", "3.28 ms",
    "4.7 ms", "21 870", "167 670", "1 625 670", "217 %", "136 %", "272 bits", "392 bits",
    "185.5 µs", "245.5 µs", "92.75 µs", "122.75 µs", "124 %", "80.7 %", "60.2 %", "61.9 %",
    "40.4 %", "30.1 %", "1.78 ms", "1.15 ms",
)


def test_bus_load_figures_are_in_the_docs() -> None:
    text = DOC.read_text(encoding="utf-8")
    for figure in DOC_FIGURES:
        assert figure in text, figure


def test_computed_figures_in_the_docs_match_the_code() -> None:
    """Figures the text copies from the tables (drift check against the code)."""
    text = DOC.read_text(encoding="utf-8")
    gateway_fd = topology_load(1e-3, 500_000, data_bitrate=2_000_000, topology="gateway",
                               dbc_path=FD)
    single_fd = topology_load(1e-3, 500_000, data_bitrate=2_000_000, dbc_path=FD)["CAN"]
    gateway_1m = topology_load(1e-3, 1_000_000, topology="gateway")
    for figure in (f"{gateway_fd['A'].min_period_design_s * 1e3:.3g} ms",  # 1.15 ms
                   f"{single_fd.min_period_s * 1e3:.3g} ms",  # 1.24 ms
                   f"{gateway_1m['A'].load * 100:.0f} %"):  # 109 %
        assert figure in text, figure


def test_doc_tables_are_the_scripts() -> None:
    """docs/protocol.md quotes scripts/bus_tables.py's tables verbatim (drift check)."""
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "bus_tables.py"), "--check"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr


def test_bus_load_rejects_bad_input() -> None:
    with pytest.raises(ParameterError, match="period_s = 0.0"):
        bus_load(0.0)
    with pytest.raises(ParameterError, match="bitrate = 0"):
        bus_load(0.01, bitrate=0)
    with pytest.raises(ParameterError, match="design_limit = 1.5"):
        bus_load(0.01, design_limit=1.5)
    with pytest.raises(ParameterError, match="data_bitrate = None"):
        bus_load(0.01, dbc_path=FD)  # CAN FD with BRS needs the data rate
    with pytest.raises(ParameterError, match="topology = 'ring'"):
        topology_load(0.01, topology="ring")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="limit = 0"):
        bus_load(0.01).min_period_at(0)
