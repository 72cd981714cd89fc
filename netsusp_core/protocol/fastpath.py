"""Fast encode/decode of signal values, generated from the DBC at load time.

cantools spends tens of microseconds per frame in generic code. For every
message of the loaded DBC this module writes the source of one straight-line
``encode`` and one ``decode`` function (shifts, masks, the message's constants)
from the cantools signal definitions and compiles it. No layout is written by
hand: change the DBC and the generated code changes with it.

The generated functions reproduce cantools exactly (``Message.encode(...,
scaling=True, strict=True)`` and ``Message.decode(..., decode_choices=False)``):
the same rounding (Python's ``round``, half to even), the same range check with
cantools' tolerance of ``|scale| * 1e-6``, the same raw-to-physical arithmetic.
:func:`compile_message` checks this on a set of values per message before it
returns, and the test suite checks it on random values (hypothesis).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database.errors import EncodeError as CantoolsEncodeError

from netsusp_core.errors import EncodeError, ProtocolError

from .spec import MessageSpec, ProtocolSpec, SignalSpec

__all__ = ["SignalValues", "MessageCodec", "CantoolsMessageCodec", "FastMessageCodec",
           "compile_message", "compile_all", "sample_values"]

#: Physical signal values by signal name.
SignalValues = dict[str, int | float]


class MessageCodec:
    """Encode/decode of one message's signal values (no E2E, no records)."""

    name: str
    length: int

    def encode(self, values: Mapping[str, int | float]) -> bytes:
        """Return the payload for physical ``values`` (strict: EncodeError on a bad value)."""
        raise NotImplementedError

    def decode(self, data: bytes) -> SignalValues:
        """Return the physical values of a payload of exactly :attr:`length` bytes."""
        raise NotImplementedError

    def decode_function(self) -> Callable[[bytes], SignalValues]:
        """Return the cheapest callable equivalent to :meth:`decode`."""
        return self.decode


def _range_error(message: str, sig: SignalSpec, value: object) -> EncodeError:
    return EncodeError(
        f"message {message}: signal {sig.name} value {value!r} outside "
        f"[{sig.minimum}, {sig.maximum}] {sig.unit}".rstrip()
    )


class CantoolsMessageCodec(MessageCodec):
    """The reference path: cantools' own ``encode``/``decode``."""

    def __init__(self, spec: MessageSpec, db: Any) -> None:
        self.name = spec.name
        self.length = spec.length
        self._spec = spec
        self._msg = db.get_message_by_name(spec.name)

    def encode(self, values: Mapping[str, int | float]) -> bytes:
        for sig in self._spec.signals:
            value = values.get(sig.name)
            # cantools rounds before its range check: round(nan/inf) would escape as
            # ValueError/OverflowError without naming the signal.
            if isinstance(value, float) and not math.isfinite(value):
                raise _range_error(self.name, sig, value)
        try:
            return bytes(self._msg.encode(dict(values), scaling=True, strict=True))
        except (CantoolsEncodeError, ValueError, KeyError, TypeError, OverflowError) as exc:
            raise EncodeError(f"message {self.name}: {exc}") from exc

    def decode(self, data: bytes) -> SignalValues:
        out: SignalValues = self._msg.decode(
            data, decode_choices=False, scaling=True, allow_truncated=False, allow_excess=False
        )
        return out


@dataclass(frozen=True, slots=True)
class _Field:
    index: int
    sig: SignalSpec
    shift: int
    mask: int
    word: str  # "le" or "be"


class FastMessageCodec(MessageCodec):
    """Generated straight-line encoder/decoder for one message.

    Attributes
    ----------
    source : str
        The generated Python source (for inspection).
    """

    def __init__(self, spec: MessageSpec) -> None:
        self.name = spec.name
        self.length = spec.length
        self._spec = spec
        self.source, namespace = _generate(spec)
        code = compile(self.source, f"<netsusp fastpath {spec.name}>", "exec")
        exec(code, namespace)
        self._encode: Callable[[Mapping[str, int | float]], bytes] = namespace["encode"]
        self._decode: Callable[[bytes], SignalValues] = namespace["decode"]

    def encode(self, values: Mapping[str, int | float]) -> bytes:
        try:
            return self._encode(values)
        except KeyError as exc:
            raise EncodeError(f"message {self.name}: signal {exc.args[0]} missing") from None
        except TypeError as exc:
            raise EncodeError(f"message {self.name}: {exc}") from None

    def decode(self, data: bytes) -> SignalValues:
        return self._decode(data)

    def decode_function(self) -> Callable[[bytes], SignalValues]:
        return self._decode


def _fields(spec: MessageSpec) -> list[_Field]:
    nbits = 8 * spec.length
    out = []
    for i, sig in enumerate(spec.signals):
        if sig.byte_order == "little_endian":
            shift, word = sig.start, "le"
        else:
            msb = 8 * (sig.start // 8) + (7 - sig.start % 8)  # network bit number of the MSB
            shift, word = nbits - (msb + sig.length), "be"
        if shift < 0 or shift + sig.length > nbits:
            raise ProtocolError(f"DBC: signal {spec.name}.{sig.name} does not fit the frame")
        out.append(_Field(i, sig, shift, (1 << sig.length) - 1, word))
    return out


def _generate(spec: MessageSpec) -> tuple[str, dict[str, Any]]:
    """Return the source of ``encode``/``decode`` for ``spec`` and its constants."""
    fields = _fields(spec)
    n = spec.length
    ns: dict[str, Any] = {"_range_error": _range_error, "_MSG": spec.name}
    enc = ["def encode(values):", "    le = 0", "    be = 0"]
    dec = ["def decode(data):"]
    if any(f.word == "le" for f in fields):
        dec.append("    le = int.from_bytes(data, 'little')")
    if any(f.word == "be" for f in fields):
        dec.append("    be = int.from_bytes(data, 'big')")
    items = []
    for f in fields:
        s, i = f.sig, f.index
        ns[f"SIG_{i}"] = s
        tol = abs(s.scale) * 1e-6
        # Exactly cantools' bounds: value < minimum - |scale|*1e-6 is an error, etc.
        ns[f"LO_{i}"] = s.minimum - tol
        ns[f"HI_{i}"] = s.maximum + tol
        ns[f"SC_{i}"] = s.scale
        ns[f"OF_{i}"] = s.offset
        enc.append(f"    v = values[{s.name!r}]")
        # Raw value, as cantools' conversion classes compute it.
        if s.conversion == "IdentityConversion" or (
            s.conversion == "NamedSignalConversion" and s.scale == 1 and s.offset == 0
        ):
            raw = "round(v)"
        elif s.conversion == "LinearIntegerConversion" or (
            s.conversion == "NamedSignalConversion"
            and float(s.scale).is_integer() and float(s.offset).is_integer()
        ):
            ns[f"SC_{i}"], ns[f"OF_{i}"] = int(s.scale), int(s.offset)
            enc.append(f"    q, rem = divmod(v - OF_{i}, SC_{i})")
            raw = f"round(q if rem == 0 else (v - OF_{i}) / SC_{i})"
        elif s.conversion in ("LinearConversion", "NamedSignalConversion"):
            raw = f"round((v - OF_{i}) / SC_{i})"
        else:  # pragma: no cover - spec.py rejects float signals
            raise ProtocolError(f"fast path: {spec.name}.{s.name} conversion {s.conversion}")
        if s.choices:
            ns[f"CH_{i}"] = frozenset(k for k, _ in s.choices)
            enc.append(f"    if not (LO_{i} <= v <= HI_{i}):")
            enc.append(f"        if v != v or round(v) not in CH_{i}:")
            enc.append(f"            raise _range_error(_MSG, SIG_{i}, v)")
        else:
            enc.append(f"    if not (LO_{i} <= v <= HI_{i}):")
            enc.append(f"        raise _range_error(_MSG, SIG_{i}, v)")
        enc.append(f"    {f.word} |= ({raw} & {f.mask:#x}) << {f.shift}")
        # Decode.
        dec.append(f"    r{i} = ({f.word} >> {f.shift}) & {f.mask:#x}")
        if s.is_signed:
            dec.append(f"    if r{i} & {1 << (s.length - 1):#x}:")
            dec.append(f"        r{i} -= {1 << s.length:#x}")
        if s.conversion == "IdentityConversion" or (
            s.conversion == "NamedSignalConversion" and s.scale == 1 and s.offset == 0
        ):
            items.append(f"{s.name!r}: r{i}")
        else:
            items.append(f"{s.name!r}: r{i} * SC_{i} + OF_{i}")
    if any(f.word == "be" for f in fields):
        enc.append(f"    le |= int.from_bytes(be.to_bytes({n}, 'big'), 'little')")
    enc.append(f"    return le.to_bytes({n}, 'little')")
    dec.append("    return {" + ", ".join(items) + "}")
    return "\n".join(enc + [""] + dec) + "\n", ns


def sample_values(spec: MessageSpec, rng: random.Random) -> SignalValues:
    """Return random in-range physical values for every signal of ``spec``.

    Values are raw grid points mapped to physical units, plus (for scaled
    signals) an offset within the rounding interval, so both the rounding and
    the range edges are exercised.
    """
    out: SignalValues = {}
    for s in spec.signals:
        lo = round((s.minimum - s.offset) / s.scale)
        hi = round((s.maximum - s.offset) / s.scale)
        lo, hi = min(lo, hi), max(lo, hi)
        if s.choices and rng.random() < 0.7:
            raw = rng.choice([k for k, _ in s.choices])
        else:
            raw = rng.choice((lo, hi, rng.randint(lo, hi), rng.randint(lo, hi)))
        if s.is_integer:
            out[s.name] = raw
        else:
            jitter = rng.uniform(-0.49, 0.49) if lo < raw < hi else 0.0
            out[s.name] = (raw + jitter) * s.scale + s.offset
    return out


def _verify(fast: FastMessageCodec, ref: CantoolsMessageCodec, spec: MessageSpec) -> None:
    rng = random.Random(spec.frame_id)
    for _ in range(8):
        values = sample_values(spec, rng)
        a, b = fast.encode(values), ref.encode(values)
        if a != b:
            raise ProtocolError(
                f"fast path differs from cantools encoding {spec.name} {values}: "
                f"{a.hex()} != {b.hex()}"
            )
        data = bytes(rng.getrandbits(8) for _ in range(spec.length))
        da, db = fast.decode(data), ref.decode(data)
        if da != db:
            raise ProtocolError(
                f"fast path differs from cantools decoding {spec.name} {data.hex()}: {da} != {db}"
            )


def compile_message(spec: MessageSpec, db: Any, *, verify: bool = True) -> FastMessageCodec:
    """Generate, compile and (by default) verify the fast codec of one message.

    Parameters
    ----------
    spec : MessageSpec
        The message.
    db : cantools Database
        For verification against cantools.
    verify : bool, optional
        Compare with cantools on 8 random value sets and payloads.

    Returns
    -------
    FastMessageCodec

    Raises
    ------
    ProtocolError
        If the generated code disagrees with cantools.
    """
    fast = FastMessageCodec(spec)
    if verify:
        _verify(fast, CantoolsMessageCodec(spec, db), spec)
    return fast


def compile_all(spec: ProtocolSpec, *, verify: bool = True) -> dict[str, FastMessageCodec]:
    """Return a verified :class:`FastMessageCodec` for every message of ``spec``."""
    return {name: compile_message(m, spec.db, verify=verify) for name, m in spec.messages.items()}
