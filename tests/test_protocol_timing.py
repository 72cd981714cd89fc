"""Worst-case response times (Davis, Burns, Bril, Lukkien 2007), checked by hand.

Every expected number is iterated by hand in the comments (times in µs), never taken
from the code under test.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import netsusp_dbc
from netsusp_core.canbus import (
    MessageTiming,
    ResponseTime,
    release_triggers,
    response_times,
    topology_message_timings,
    topology_response_times,
)
from netsusp_core.errors import ParameterError
from netsusp_core.protocol import load_spec

US = 1e-6  # s
FD = netsusp_dbc.path("fd")
DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def by_name(results: tuple[ResponseTime, ...]) -> dict[str, ResponseTime]:
    return {r.name: r for r in results}


def test_three_messages_by_hand() -> None:
    # 1 Mbit/s: tau_bit = 1 us.  (ID, C, T) = M1 (1, 100, 250), M2 (2, 200, 1000),
    # M3 (3, 300, 2000) us; U = 0.4 + 0.2 + 0.15 = 0.75.
    #
    # M1: B = max(200, 300) = 300, no hp.
    #   busy t = 300 + ceil(t/250) 100: 100 -> 400 -> 500 -> 500;  Q = ceil(500/250) = 2
    #   q = 0: w = 300                  R(0) = 300 + 100 = 400
    #   q = 1: w = 300 + 100 = 400      R(1) = 400 - 250 + 100 = 250      R1 = 400 (q = 0)
    #   R1 > D = T = 250: the blocking alone makes the top priority miss.
    # M2: B = 300, hp = {M1}.
    #   busy t = 300 + ceil(t/250) 100 + ceil(t/1000) 200:
    #     200 -> 600 -> 800 -> 900 -> 900 (ceil(900/250) = 4);  Q = ceil(900/1000) = 1
    #   w = 300 + ceil((w + 1)/250) 100: 400 -> 500 (ceil(401/250) = 2) -> 600 (3) -> 600
    #   R2 = 600 + 200 = 800
    #   (timeline: M3 blocks until 300, M1 at 300-400, 400-500, and the one queued at 500
    #    wins arbitration over M2: 500-600, M2 600-800)
    # M3: B = 0, hp = {M1, M2}.
    #   busy t = ceil(t/250) 100 + ceil(t/1000) 200 + ceil(t/2000) 300:
    #     300 -> 700 -> 800 -> 900 -> 900;  Q = ceil(900/2000) = 1
    #   w = ceil((w + 1)/250) 100 + ceil((w + 1)/1000) 200: 300 -> 400 -> 400
    #   R3 = 400 + 300 = 700
    msgs = [MessageTiming("M3", 3, 300 * US, 2000 * US),  # order does not matter
            MessageTiming("M1", 1, 100 * US, 250 * US),
            MessageTiming("M2", 2, 200 * US, 1000 * US)]
    r = by_name(response_times(msgs, 1 * US))
    assert [x.name for x in response_times(msgs, 1 * US)] == ["M1", "M2", "M3"]
    assert r["M1"].response_time_s == pytest.approx(400 * US)
    assert (r["M1"].instances, r["M1"].worst_instance) == (2, 0)
    assert r["M1"].busy_period_s == pytest.approx(500 * US)
    assert r["M1"].blocking_s == pytest.approx(300 * US)
    assert r["M2"].response_time_s == pytest.approx(800 * US)
    assert r["M2"].busy_period_s == pytest.approx(900 * US)
    assert r["M3"].response_time_s == pytest.approx(700 * US)
    assert r["M3"].blocking_s == 0
    assert (r["M1"].schedulable, r["M1"].reason) == (False, "deadline")
    assert all(r[m].schedulable and r[m].reason == "" for m in ("M2", "M3"))
    assert r["M2"].deadline_s == pytest.approx(1000 * US)  # D defaults to T


def test_davis_et_al_2007_refutation_example() -> None:
    # The paper's example (section 3, reconstructed): 125 kbit/s, tau_bit = 8 us, every
    # frame C = 1 ms (125 bits); A: T = D = 2.5 ms; B, C: T = 3.5 ms, D = 3.25 ms.
    # The 1994 analysis (q = 0 only) gives R_C = 3 ms, schedulable.  Timeline from a
    # critical instant at 0: A 0-1, B 1-2, C(1) 2-3; A queued at 2.5 goes 3-4; B and C
    # queued at 3.5: B 4-5, A (queued at 5) 5-6, C(2) 6-7: R = 7 - 3.5 = 3.5 ms > 3.25.
    # Revised analysis for C (B = 0):
    #   busy t = ceil(t/2.5) + ceil(t/3.5) + ceil(t/3.5) [ms]: 1 -> 3 -> 4 -> 6 -> 7 -> 7
    #   Q = ceil(7/3.5) = 2
    #   q = 0: w = ceil((w+.008)/2.5) + ceil((w+.008)/3.5): 2 -> 2; R(0) = 2 + 1 = 3
    #   q = 1: w = 1 + ...: 3 -> 4 -> 5 -> 6 -> 6 (ceil(6.008/2.5) = 3, ceil(6.008/3.5) = 2)
    #          R(1) = 6 - 3.5 + 1 = 3.5                          R_C = 3.5 (q = 1)
    # B: B = 1; busy 5, Q = 2; q = 0: w = 1 + 1 = 2, R = 3; q = 1: w = 2 + 2 = 4,
    #   R = 4 - 3.5 + 1 = 1.5; R_B = 3.   A: B = 1, R_A = 1 + 1 = 2.
    ms = 1e-3
    msgs = [MessageTiming("A", 1, 1 * ms, 2.5 * ms),
            MessageTiming("B", 2, 1 * ms, 3.5 * ms, deadline_s=3.25 * ms),
            MessageTiming("C", 3, 1 * ms, 3.5 * ms, deadline_s=3.25 * ms)]
    r = by_name(response_times(msgs, 8 * US))
    assert r["A"].response_time_s == pytest.approx(2 * ms) and r["A"].schedulable
    assert r["B"].response_time_s == pytest.approx(3 * ms) and r["B"].schedulable
    assert r["B"].instances == 2
    c = r["C"]
    assert c.response_time_s == pytest.approx(3.5 * ms)
    assert (c.instances, c.worst_instance) == (2, 1)  # the second instance is the worst
    assert c.busy_period_s == pytest.approx(7 * ms)
    assert not c.schedulable and c.reason == "deadline"


def test_jitter_by_hand() -> None:
    # tau = 1 us.  H (1, C 100, T 1000, J 950), L (2, C 100, T 1000, J 0).
    # H: B = 100, w = 100, R_H = J + w + C = 950 + 100 + 100 = 1150 > D = 1000.
    # L: B = 0; busy t = ceil((t + 950)/1000) 100 + ceil(t/1000) 100: 100 -> 300 -> 300
    #   (two H: one queued late at 950 - 1000, the next on time);  Q = 1
    #   w = ceil((w + 950 + 1)/1000) 100: 100 -> 200 -> 200;   R_L = 200 + 100 = 300
    r = by_name(response_times([MessageTiming("H", 1, 100 * US, 1000 * US, 950 * US),
                                MessageTiming("L", 2, 100 * US, 1000 * US)], 1 * US))
    assert r["H"].response_time_s == pytest.approx(1150 * US)
    assert r["H"].reason == "deadline"
    assert r["L"].response_time_s == pytest.approx(300 * US) and r["L"].schedulable


def test_overload_is_reported_not_iterated() -> None:
    # U = 600/1000 + 500/1000 = 1.1 >= 1: the busy period of the lower message never ends.
    msgs = [MessageTiming("H", 1, 600 * US, 1000 * US), MessageTiming("L", 2, 500 * US,
                                                                      1000 * US)]
    start = time.perf_counter()
    r = by_name(response_times(msgs, 1 * US))
    assert time.perf_counter() - start < 1.0
    # H alone loads 60 %: B = 500, w = 500, R = 500 + 600 = 1100 > D = 1000 (finite)
    assert r["H"].response_time_s == pytest.approx(1100 * US) and r["H"].reason == "deadline"
    assert r["L"].response_time_s == math.inf and r["L"].reason == "overload"
    assert not r["L"].schedulable


def test_overload_exactly_100_percent() -> None:
    r = response_times([MessageTiming("H", 1, 500 * US, 1000 * US),
                        MessageTiming("L", 2, 500 * US, 1000 * US)], 1 * US)
    assert r[1].reason == "overload"


def test_limits_and_unbounded_jitter_are_reported() -> None:
    msgs = [MessageTiming("M1", 1, 100 * US, 250 * US), MessageTiming("M2", 2, 200 * US,
                                                                      1000 * US)]
    limited = response_times(msgs, 1 * US, max_iterations=1)
    assert all(x.reason == "iteration limit" and x.response_time_s == math.inf
               for x in limited)
    r = by_name(response_times([MessageTiming("H", 1, 1 * US, 1.0, math.inf),
                                MessageTiming("L", 2, 1 * US, 1.0)], 1 * US))
    assert r["H"].reason == r["L"].reason == "unbounded jitter"


def test_response_time_rejects_bad_input() -> None:
    ok = MessageTiming("A", 1, 100 * US, 1000 * US)
    for bad, text in (
        (MessageTiming("B", 2, 0.0, 1e-3), "transmission_time_s = 0.0"),
        (MessageTiming("B", 2, 1e-4, -1e-3), "period_s = -0.001"),
        (MessageTiming("B", 2, 1e-4, 1e-3, -1e-6), "jitter_s = -1e-06"),
        (MessageTiming("B", 2, 1e-4, 1e-3, deadline_s=0.0), "deadline_s = 0.0"),
        (MessageTiming("B", 1, 1e-4, 1e-3), "frame_id = 0x001"),
    ):
        with pytest.raises(ParameterError, match=text):
            response_times([ok, bad], 1 * US)
    with pytest.raises(ParameterError, match="bit_time_s = 0"):
        response_times([ok], 0)


messages_strategy = st.lists(
    st.tuples(st.integers(1, 50), st.integers(100, 5000), st.integers(0, 500)),
    min_size=1, max_size=6)


def make(specs: list[tuple[int, int, int]]) -> list[MessageTiming]:
    """(C, T, J) in us -> messages with IDs 1, 2, ... in order."""
    return [MessageTiming(f"M{i}", i + 1, c * US, t * US, j * US)
            for i, (c, t, j) in enumerate(specs)]


@settings(max_examples=60, deadline=None)
@given(messages_strategy, st.integers(1, 50), st.integers(100, 5000))
def test_properties(specs: list[tuple[int, int, int]], extra_c: int, extra_t: int) -> None:
    msgs = make(specs)
    base = response_times(msgs, 1 * US)
    utilisation = sum(c / t for c, t, _ in specs)
    for r, (c, _t, j) in zip(base, specs, strict=True):
        if math.isfinite(r.response_time_s):
            assert r.response_time_s >= (c + j) * US * (1 - 1e-12)  # R >= J + C
        if utilisation >= 1 and r is base[-1]:
            assert not r.schedulable
    # a new highest-priority message never shortens anyone's response time
    added = response_times([MessageTiming("X", 0, extra_c * US, extra_t * US), *msgs], 1 * US)
    for before, after in zip(base, added[1:], strict=True):
        assert after.response_time_s >= before.response_time_s * (1 - 1e-12)


# ---- the netsusp message set -------------------------------------------------------------

def test_release_triggers_gateway_fd() -> None:
    assert release_triggers(load_spec(FD), "gateway", node_events=False) == {
        ("SYNC", "B"): ("SYNC", "A"),
        ("ACTUATOR_CMD_RX", "A"): ("ACTUATOR_CMD_TX", "B"),
        ("SENSOR_SAMPLE_RX", "B"): ("SENSOR_SAMPLE_TX", "A"),
        ("NODE_STATUS_PLANT", "B"): ("NODE_STATUS_PLANT", "A"),
        ("NODE_STATUS_SENSOR", "B"): ("NODE_STATUS_SENSOR", "A"),
        ("NODE_STATUS_CONTROLLER", "A"): ("NODE_STATUS_CONTROLLER", "B"),
    }
    events = release_triggers(load_spec(FD), "gateway")
    assert events[("SENSOR_SAMPLE_TX", "A")] == ("PLANT_TRUTH", "A")
    assert events[("ACTUATOR_CMD_TX", "B")] == ("SYNC", "B")
    classic = release_triggers(load_spec(), "single")
    assert classic[("ROAD_RX", "CAN")] == ("ROAD_TX", "CAN")
    assert classic[("ROAD_TX", "CAN")] == ("PLANT_TRUTH_C", "CAN")  # the truth's last part


def test_message_timings_periods() -> None:
    sets = topology_message_timings(1e-3, 500_000, data_bitrate=2_000_000, dbc_path=FD)
    t = {m.name: m for m in sets["CAN"]}
    assert t["SYNC"].period_s == pytest.approx(1e-3)
    assert t["NODE_STATUS_PLANT"].period_s == pytest.approx(0.1)
    assert t["FAULT_STATS"].period_s == pytest.approx(0.5)  # 1000 ms / 2 frames per cycle
    assert t["PLANT_TRUTH"].transmission_time_s == pytest.approx(205.5 * US)  # 16 + 8 bytes
    with pytest.raises(ParameterError, match="'NOPE'"):
        topology_message_timings(1e-3, jitter_s={"NOPE": 1e-3})


def test_fd_gateway_1khz_by_hand() -> None:
    # 500 kbit/s / 2 Mbit/s: tau = 2 us; T = 1 ms; with the SecOC trailer C = 163 us
    # (8 + 8 bytes: SYNC), 185.5 us (10 + 2 padding + 8: NODE_STATUS, FAULT_STATS with the
    # E2E header CAN FD adds), 205.5 us (16 + 8: PLANT_TRUTH); the forwarded ones with the
    # hop MAC: 185.5 us (8 + 12: ACTUATOR_CMD), 245.5 us (16 + 4 padding + 12: SENSOR_SAMPLE).
    # Bus A: SYNC: no hp, B = 245.5 (SENSOR_SAMPLE_TX), w = 245.5, R = 245.5 + 163 = 408.5.
    # Bus B: SYNC bridged: J = 408.5 - 163 = 245.5; B = 245.5 (SENSOR_SAMPLE_RX);
    #   R = 245.5 + 245.5 + 163 = 654.
    # Bus B: ACTUATOR_CMD_TX (queued at its period start): B = 245.5, hp SYNC (J 245.5):
    #   w = 245.5 + ceil((w + 245.5 + 2)/1000) 163: 408.5 -> 408.5;  R = 408.5 + 185.5 = 594.
    # Bus A: ACTUATOR_CMD_RX: J = 594 - 185.5 = 408.5; B = 245.5; w = 245.5 + 163 = 408.5;
    #   R = 408.5 + 408.5 + 185.5 = 1002.5 > 1000 (it was 900 without the hop MAC).
    res = topology_response_times(1e-3, 500_000, data_bitrate=2_000_000, topology="gateway",
                                  node_events=False, dbc_path=FD)
    a, b = by_name(res["A"]), by_name(res["B"])
    assert a["SYNC"].response_time_s == pytest.approx(408.5 * US)
    assert b["SYNC"].jitter_s == pytest.approx(245.5 * US)
    assert b["SYNC"].response_time_s == pytest.approx(654 * US)
    assert b["ACTUATOR_CMD_TX"].response_time_s == pytest.approx(594 * US)
    assert a["ACTUATOR_CMD_RX"].jitter_s == pytest.approx(408.5 * US)
    assert a["ACTUATOR_CMD_RX"].response_time_s == pytest.approx(1002.5 * US)
    assert a["ACTUATOR_CMD_RX"].reason == "deadline"
    # SENSOR_SAMPLE_TX on A: B = 205.5 (PLANT_TRUTH), hp SYNC, CMD_RX (J 408.5):
    #   w = 205.5 + ceil((w+2)/1000) 163 + ceil((w+410.5)/1000) 185.5 = 554; R = 799.5.
    # SENSOR_SAMPLE_RX on B: J = 799.5 - 245.5 = 554, B = 185.5 (NODE_STATUS), hp SYNC
    #   (J 245.5), CMD_TX: w = 185.5 + 163 + 185.5 = 534; R = 554 + 534 + 245.5 = 1333.5.
    assert a["SENSOR_SAMPLE_TX"].response_time_s == pytest.approx(799.5 * US)
    assert b["SENSOR_SAMPLE_RX"].jitter_s == pytest.approx(554 * US)
    assert b["SENSOR_SAMPLE_RX"].response_time_s == pytest.approx(1333.5 * US)
    assert b["SENSOR_SAMPLE_RX"].reason == "deadline"
    # PLANT_TRUTH on A: B = 185.5 (NODE_STATUS), hp SYNC, CMD_RX (J 408.5), SAMPLE_TX:
    #   w = 185.5 + 163 + 185.5 + 245.5 = 779.5 -> CMD_RX twice (ceil(1190/1000) = 2): 965;
    #   R = 965 + 205.5 = 1170.5 > 1000.
    assert a["PLANT_TRUTH"].response_time_s == pytest.approx(1170.5 * US)
    late = {r.name for rs in res.values() for r in rs if not r.schedulable}
    assert late == {"ACTUATOR_CMD_RX", "SENSOR_SAMPLE_RX", "PLANT_TRUTH"}


def test_fd_single_bus_1khz_by_hand() -> None:
    # J = 0 everywhere.  SYNC: B = 245.5, R = 408.5.  ACTUATOR_CMD_RX: B = 245.5, hp SYNC:
    #   R = 245.5 + 163 + 185.5 = 594.  SENSOR_SAMPLE_RX (0x030): B = 245.5 (SAMPLE_TX), hp
    #   SYNC, CMD_RX, CMD_TX: w = 245.5 + 163 + 371 = 779.5, R = 779.5 + 245.5 = 1025 > 1000
    #   (q = 1 of its busy period: 1559 - 1000 + 245.5 = 804.5).  SENSOR_SAMPLE_TX: hep
    #   utilisation (163 + 2 x 185.5 + 2 x 245.5) / 1000 = 1.025 >= 1: overload, and every
    #   frame below it.
    plain = by_name(topology_response_times(1e-3, 500_000, data_bitrate=2_000_000,
                                            derive_jitter=False, dbc_path=FD)["CAN"])
    assert plain["SYNC"].response_time_s == pytest.approx(408.5 * US)
    assert plain["ACTUATOR_CMD_RX"].response_time_s == pytest.approx(594 * US)
    assert plain["SENSOR_SAMPLE_RX"].response_time_s == pytest.approx(1025 * US)
    assert plain["SENSOR_SAMPLE_TX"].reason == "overload"
    assert plain["PLANT_TRUTH"].reason == "overload"
    assert math.isinf(plain["PLANT_TRUTH"].response_time_s)
    assert all(plain[n].reason == "overload" for n in plain if n.startswith("NODE_STATUS"))
    start = time.perf_counter()
    chained = by_name(topology_response_times(1e-3, 500_000, data_bitrate=2_000_000,
                                              dbc_path=FD)["CAN"])
    assert time.perf_counter() - start < 10
    assert chained["SYNC"].response_time_s == pytest.approx(408.5 * US)  # above it: exact
    assert not chained["SENSOR_SAMPLE_TX"].schedulable


def test_classic_10ms_by_hand() -> None:
    # 500 kbit/s, C = 270 us.  SYNC: B = 270, R = 540.  CMD_TX: B = 270, hp SYNC, CMD_RX:
    #   w = 270 + 270 + 270 = 810, R = 1080; CMD_RX: J = 1080 - 270 = 810, hp SYNC:
    #   w = 270 + 270 = 540, R = 810 + 540 + 270 = 1620.
    res = by_name(topology_response_times(1e-2, 500_000, node_events=False)["CAN"])
    assert res["SYNC"].response_time_s == pytest.approx(540 * US)
    assert res["ACTUATOR_CMD_TX"].response_time_s == pytest.approx(1080 * US)
    assert res["ACTUATOR_CMD_RX"].response_time_s == pytest.approx(1620 * US)
    # FAULT_STATS, the lowest: B = 0, all 16 others once (T >= 10 ms >> the busy period):
    #   w = 16 x 270 = 4320, R = 4590.
    assert res["FAULT_STATS"].response_time_s == pytest.approx(4590 * US)
    assert all(r.schedulable for r in res.values())


def test_holistic_rounds_limit() -> None:
    res = topology_response_times(1e-2, 500_000, max_rounds=1)
    r = by_name(res["CAN"])
    assert r["ROAD_RX"].reason == "unbounded jitter"  # its jitter was still growing
    assert r["SYNC"].schedulable  # not triggered, above every triggered frame


def test_topology_response_times_rejects_bad_input() -> None:
    with pytest.raises(ParameterError, match="forwarding_jitter_s = -1"):
        topology_response_times(1e-2, forwarding_jitter_s=-1)
    with pytest.raises(ParameterError, match="max_rounds = 0"):
        topology_response_times(1e-2, max_rounds=0)
    with pytest.raises(ParameterError, match="bitrate = 0"):
        topology_response_times(1e-2, 0)
    with pytest.raises(ParameterError, match="period_s = 0"):
        topology_response_times(0)
    with pytest.raises(ParameterError, match="topology = 'ring'"):
        topology_response_times(1e-2, topology="ring")  # type: ignore[arg-type]


def _us(seconds: float) -> str:
    """As the doc's text writes a time: whole µs, thin-spaced thousands."""
    return f"{round(seconds / US):,} µs".replace(",", " ")


def test_rta_figures_in_the_docs() -> None:
    """The figures the text quotes: hand-checked above, or copied from the tables (drift)."""
    text = DOC.read_text(encoding="utf-8")
    for figure in ("1 333.5 µs", "1 170.5 µs", "1 002.5 µs", "3.5 ms", "3.25 ms"):  # by hand
        assert figure in text, figure

    def run(period: float, bitrate: int, data: int | None, topology: str, node_events: bool,
            dbc: Path | None) -> dict[str, dict[str, ResponseTime]]:
        res = topology_response_times(period, bitrate, data_bitrate=data,
                                      topology=topology,  # type: ignore[arg-type]
                                      node_events=node_events, dbc_path=dbc)
        return {bus: by_name(rs) for bus, rs in res.items()}

    fwd = run(1e-3, 500_000, 2_000_000, "gateway", False, FD)
    chained = run(1e-3, 500_000, 2_000_000, "gateway", True, FD)
    single = run(1e-3, 500_000, 2_000_000, "single", False, FD)["CAN"]
    classic_fwd = run(1e-2, 500_000, None, "single", False, None)["CAN"]
    classic_chained = run(1e-2, 500_000, None, "single", True, None)["CAN"]
    tick = [r for r in classic_fwd.values() if r.period_s == 1e-2]
    figures = [
        fwd["A"]["NODE_STATUS_CONTROLLER"].response_time_s,
        chained["A"]["ACTUATOR_CMD_RX"].response_time_s,
        chained["A"]["SENSOR_SAMPLE_TX"].response_time_s,
        chained["B"]["SENSOR_SAMPLE_RX"].response_time_s,
        max(r.response_time_s for r in tick),  # 4 860
        max(r.response_time_s for r in classic_chained.values()),  # 8 100
        max(r.response_time_s for r in classic_fwd.values() if r.period_s > 1e-2),  # 4 590
    ]
    for seconds in figures:
        assert _us(seconds) in text, _us(seconds)
    # With the SecOC trailer 500 k / 2 M no longer carries 1 kHz: late in both models; with
    # the hop MAC the command to the plant too.
    assert not fwd["B"]["SENSOR_SAMPLE_RX"].schedulable
    assert not fwd["A"]["ACTUATOR_CMD_RX"].schedulable
    assert not any(r.schedulable for name, r in chained["A"].items()
                   if name in ("ACTUATOR_CMD_RX", "SENSOR_SAMPLE_TX"))
    assert not single["PLANT_TRUTH"].schedulable
    assert all(r.schedulable for r in classic_chained.values())
    # "At 1 / 4 Mbit/s every frame meets D = T" with the injector's jitter; chained all but
    # SENSOR_SAMPLE_RX on B (1 056 µs with the hop MAC)
    fast = run(1e-3, 1_000_000, 4_000_000, "gateway", False, FD)
    assert all(r.schedulable for bus in fast.values() for r in bus.values())
    assert _us(fast["B"]["SENSOR_SAMPLE_RX"].response_time_s) == "667 µs"
    assert "667 µs" in text
    fast = run(1e-3, 1_000_000, 4_000_000, "gateway", True, FD)
    late = {(b, n) for b, bus in fast.items() for n, r in bus.items() if not r.schedulable}
    assert late == {("B", "SENSOR_SAMPLE_RX")}
    assert _us(fast["B"]["SENSOR_SAMPLE_RX"].response_time_s) in text
