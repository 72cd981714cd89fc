"""The generated fast path equals cantools on every message (hypothesis)."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from netsusp_core.errors import EncodeError
from netsusp_core.protocol import load_spec
from netsusp_core.protocol.fastpath import (
    CantoolsMessageCodec,
    FastMessageCodec,
    compile_all,
    sample_values,
)
from netsusp_core.protocol.spec import MessageSpec, SignalSpec

SPEC = load_spec()
FAST = compile_all(SPEC)
REF = {name: CantoolsMessageCodec(m, SPEC.db) for name, m in SPEC.messages.items()}
NAMES = sorted(SPEC.messages)


def _value(sig: SignalSpec) -> st.SearchStrategy[int | float]:
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    lo, hi = min(lo, hi), max(lo, hi)
    if sig.is_integer:
        return st.integers(lo, hi)
    # Any float in range, plus exact grid points and midpoints (ties round half to even).
    return st.one_of(
        st.floats(sig.minimum, sig.maximum, allow_nan=False),
        st.integers(lo, hi).map(lambda r: r * sig.scale + sig.offset),
        st.integers(lo, hi - 1).map(lambda r: (r + 0.5) * sig.scale + sig.offset),
    )


@st.composite
def message_values(draw: st.DrawFn) -> tuple[MessageSpec, dict[str, int | float]]:
    spec = SPEC.messages[draw(st.sampled_from(NAMES))]
    return spec, {s.name: draw(_value(s)) for s in spec.signals}


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message_values())
def test_encode_equals_cantools(case: tuple[MessageSpec, dict[str, int | float]]) -> None:
    spec, values = case
    assert FAST[spec.name].encode(values) == REF[spec.name].encode(values)


@settings(max_examples=1500, deadline=None)
@given(st.sampled_from(NAMES), st.binary(min_size=8, max_size=8))
def test_decode_equals_cantools(name: str, data: bytes) -> None:
    fast, ref = FAST[name].decode(data), REF[name].decode(data)
    assert fast == ref
    assert {k: type(v) for k, v in fast.items()} == {k: type(v) for k, v in ref.items()}


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_every_message(name: str) -> None:
    rng = random.Random(name)
    spec = SPEC.messages[name]
    for _ in range(50):
        values = sample_values(spec, rng)
        data = FAST[name].encode(values)
        assert FAST[name].decode(data) == REF[name].decode(data)


@settings(max_examples=300, deadline=None)
@given(message_values(), st.data())
def test_out_of_range_rejected_by_both(
    case: tuple[MessageSpec, dict[str, int | float]], data: st.DataObject
) -> None:
    spec, values = case
    sig = data.draw(st.sampled_from([s for s in spec.signals if not s.choices]))
    span = sig.maximum - sig.minimum
    values[sig.name] = data.draw(st.sampled_from([
        sig.maximum + max(span * 0.01, abs(sig.scale)),
        sig.minimum - max(span * 0.01, abs(sig.scale)),
        float("nan"), float("inf"),
    ]))
    for codec in (FAST[spec.name], REF[spec.name]):
        with pytest.raises(EncodeError) as info:
            codec.encode(values)
        assert spec.name in str(info.value) and sig.name in str(info.value)


def test_generated_source_is_inspectable() -> None:
    fast = FAST["SENSOR_STATE_A_TX"]
    assert isinstance(fast, FastMessageCodec)
    assert "def encode(values):" in fast.source and "def decode(data):" in fast.source
    assert "X1_SUSP_DEFL" in fast.source
