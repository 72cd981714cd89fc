"""Buffers 1 and 2 (eq. (17), (20)) on hand-written packet sequences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from netsusp_core.buffers import NO_STAMP, PlayoutBuffer, ReceiveStatus
from netsusp_core.errors import ParameterError

DATA = Path(__file__).parent / "data"

CASES = json.loads((DATA / "buffers" / "sequences.json").read_text())["cases"]


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_hand_written_sequences(case: dict) -> None:
    buf = PlayoutBuffer(case["m"], 1)
    for ev in case["events"]:
        if ev[0] == "recv":
            _, stamp, value, status = ev
            assert buf.receive(stamp, value) is ReceiveStatus(status), ev
        else:
            _, k, value, stamp = ev
            out, got_stamp = buf.release(k)
            assert out[0, 0] == value, ev
            assert got_stamp[0] == (NO_STAMP if stamp is None else stamp), ev


def test_broken_sequence_is_refused() -> None:
    data = json.loads((DATA / "buffers" / "broken_sequence.json").read_text())
    buf = PlayoutBuffer(data["m"], 1)
    buf.release(data["events"][0][1])
    with pytest.raises(ParameterError, match="increase"):
        buf.release(data["events"][1][1])


def test_batch_equals_independent_scalar_buffers() -> None:
    rng = np.random.default_rng(0)
    m, S, K = 3, 6, 60
    arrived = rng.random((K, S)) < 0.6
    values = rng.normal(size=(K, 4, S))
    batch = PlayoutBuffer(m, 4, S)
    singles = [PlayoutBuffer(m, 4, 1) for _ in range(S)]
    for k in range(K):
        batch.receive_many(k, values[k], arrived[k])
        out, stamp = batch.release(k)
        for s, b in enumerate(singles):
            if arrived[k, s]:
                b.receive(k, values[k, :, s])
            o, st = b.release(k)
            np.testing.assert_array_equal(o[:, 0], out[:, s])
            assert st[0] == stamp[s]
    assert batch.fresh_count.tolist() == [b.fresh_count[0] for b in singles]


def test_release_is_eq17_on_random_sequences() -> None:
    # out(k) = packet(k-m) if it arrived else out(k-1), written out directly.
    rng = np.random.default_rng(1)
    for m in (0, 1, 4):
        buf = PlayoutBuffer(m, 1)
        arrived = rng.random(80) < 0.5
        expected_prev = 0.0
        for k in range(80):
            if arrived[k]:
                assert buf.receive(k, float(k)) is ReceiveStatus.ACCEPTED
            out, _ = buf.release(k)
            j = k - m
            expected = float(j) if j >= 0 and arrived[j] else expected_prev
            assert out[0, 0] == expected
            expected_prev = expected


@pytest.mark.parametrize("m", [-1, 1.5, True])
def test_bad_delay_bound(m: object) -> None:
    with pytest.raises(ParameterError, match="delay_bound_samples"):
        PlayoutBuffer(m, 1)  # type: ignore[arg-type]
