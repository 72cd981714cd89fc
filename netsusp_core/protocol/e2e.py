"""AUTOSAR E2E Profile 11 (data-ID mode BOTH): CRC, alive counter, checker.

Layout (checked against the DBC when it is loaded): byte 0 is the CRC, the low
nibble of byte 1 is the alive counter 0..14. The 16-bit data ID is implicit
(not sent): the CRC runs over the data ID's low byte, its high byte, then every
payload byte except the CRC byte.

The CRC is CRC-8 SAE J1850 (polynomial 0x1D). The catalogue CRC-8/SAE-J1850
uses start value 0xFF and final XOR 0xFF (check value of ``b"123456789"`` is
0x4B); Profile 11 uses the same polynomial with the register starting at 0x00
and no final XOR, which reproduces the published vectors (8 zero bytes, data ID
0x123: counter 0 gives ``cc 00 ...``, counter 1 gives ``91 01 ...``; NIBBLE
mode gives ``2a 10 ...``).

Receiver status values follow AUTOSAR's ``E2E_PCheckStatusType``; Profile 11's
OKSOMELOST is reported as :attr:`E2EStatus.OK` and the frames lost are counted
in :attr:`E2ECounters.lost`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Literal

from netsusp_core.errors import ProtocolError

__all__ = [
    "CRC8_POLY",
    "CRC8_TABLE",
    "P11_COUNTER_MODULUS",
    "P11_MAX_COUNTER",
    "DEFAULT_MAX_DELTA_COUNTER",
    "crc8_sae_j1850",
    "p11_seed",
    "p11_crc",
    "p11_protect",
    "E2EStatus",
    "E2ECounters",
    "E2EProtector",
    "E2EChecker",
]

#: CRC-8 SAE J1850 generator polynomial (x^8 + x^4 + x^3 + x^2 + 1).
CRC8_POLY = 0x1D
#: Profile 11 counter counts 0..14 and wraps, so differences are modulo 15.
P11_COUNTER_MODULUS = 15
#: Largest valid Profile 11 counter value.
P11_MAX_COUNTER = 14
#: MaxDeltaCounter when neither the DBC nor the caller says otherwise.
DEFAULT_MAX_DELTA_COUNTER = 7


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: Byte-wise lookup table of the CRC-8 SAE J1850 polynomial.
CRC8_TABLE: tuple[int, ...] = _make_table()


def crc8_sae_j1850(data: Iterable[int], *, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """Return the CRC-8 SAE J1850 of ``data``.

    Parameters
    ----------
    data : iterable of int
        Bytes.
    init : int, optional
        Start value of the register (0xFF for the catalogue CRC, 0x00 in Profile 11).
    xor_out : int, optional
        Final XOR (0xFF for the catalogue CRC, 0x00 in Profile 11).

    Returns
    -------
    int
        The CRC, 0..255.

    Examples
    --------
    >>> hex(crc8_sae_j1850(b"123456789"))
    '0x4b'
    """
    crc = init & 0xFF
    table = CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ (xor_out & 0xFF)


def p11_seed(data_id: int, mode: Literal["BOTH", "NIBBLE"] = "BOTH") -> int:
    """Return the CRC register after the implicit data-ID bytes.

    Parameters
    ----------
    data_id : int
        16-bit data ID (12-bit in NIBBLE mode).
    mode : {"BOTH", "NIBBLE"}, optional
        Profile 11 data-ID mode.

    Returns
    -------
    int
        The register value to continue the CRC with over the payload.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ProtocolError(f"E2E: data ID 0x{data_id:x} outside 16 bits")
    high = (data_id >> 8) & 0xFF if mode == "BOTH" else 0x00
    table = CRC8_TABLE
    return table[table[data_id & 0xFF] ^ high]


def p11_crc(seed: int, data: bytes | bytearray, crc_byte: int = 0) -> int:
    """Return the Profile 11 CRC of a payload.

    Parameters
    ----------
    seed : int
        :func:`p11_seed` of the message's data ID.
    data : bytes
        The whole payload (the CRC byte's content is ignored).
    crc_byte : int, optional
        Index of the CRC byte.

    Returns
    -------
    int
        The CRC, 0..255.
    """
    crc = seed
    table = CRC8_TABLE
    for i, byte in enumerate(data):
        if i != crc_byte:
            crc = table[crc ^ byte]
    return crc


def p11_protect(
    data: bytes | bytearray,
    data_id: int,
    counter: int,
    *,
    mode: Literal["BOTH", "NIBBLE"] = "BOTH",
) -> bytes:
    """Protect a payload with the default Profile 11 layout (reference helper).

    Writes the counter into the low nibble of byte 1 (and, in NIBBLE mode,
    bits 8..11 of the data ID into its high nibble), then the CRC into byte 0.
    The codec does the same through the DBC's E2E_CRC / E2E_COUNTER signals;
    this function exists to check the published test vectors.

    Parameters
    ----------
    data : bytes
        Payload of at least 2 bytes.
    data_id : int
        The data ID.
    counter : int
        Alive counter, 0..14.
    mode : {"BOTH", "NIBBLE"}, optional
        Data-ID mode.

    Returns
    -------
    bytes
        The protected payload.
    """
    if not 0 <= counter <= P11_MAX_COUNTER:
        raise ProtocolError(f"E2E: counter {counter} outside 0..{P11_MAX_COUNTER}")
    if len(data) < 2:
        raise ProtocolError("E2E: Profile 11 needs at least 2 payload bytes")
    out = bytearray(data)
    high = ((data_id >> 8) & 0x0F) << 4 if mode == "NIBBLE" else out[1] & 0xF0
    out[1] = high | counter
    out[0] = p11_crc(p11_seed(data_id, mode), out, 0)
    return bytes(out)


class E2EStatus(Enum):
    """Result of checking one reception (AUTOSAR ``E2E_PCheckStatusType``)."""

    #: CRC good, counter advanced by 1..MaxDeltaCounter (first frame after reset too).
    OK = "OK"
    #: CRC good, same counter as the last accepted frame: a duplicate.
    REPEATED = "REPEATED"
    #: CRC good, counter jumped by more than MaxDeltaCounter (or went backwards).
    WRONG_SEQUENCE = "WRONG_SEQUENCE"
    #: CRC mismatch, invalid counter (15), wrong length or undecodable content.
    ERROR = "ERROR"
    #: No frame arrived when one was due.
    NO_NEW_DATA = "NO_NEW_DATA"


@dataclass(frozen=True, slots=True)
class E2ECounters:
    """Per-message receive counters of an :class:`E2EChecker` (a snapshot)."""

    ok: int = 0
    repeated: int = 0
    wrong_sequence: int = 0
    error: int = 0
    no_new_data: int = 0
    #: Frames inferred lost from counter gaps of accepted frames.
    lost: int = 0

    @property
    def rejected(self) -> int:
        """Frames that arrived but were not applied."""
        return self.repeated + self.wrong_sequence + self.error


class E2EProtector:
    """Sender side: one alive counter per message, 0..14 then 0 again."""

    __slots__ = ("_next",)

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def next_counter(self, message: str) -> int:
        """Return the counter to send with ``message`` now, and advance it.

        Parameters
        ----------
        message : str
            Message name (each DBC message has its own sequence).

        Returns
        -------
        int
            0..14.
        """
        value = self._next.get(message, 0)
        self._next[message] = 0 if value >= P11_MAX_COUNTER else value + 1
        return value

    def peek(self, message: str) -> int:
        """Return the counter :meth:`next_counter` would return, without advancing."""
        return self._next.get(message, 0)

    def reset(self) -> None:
        """Restart every sequence at 0."""
        self._next.clear()


class _State:
    __slots__ = ("last", "ok", "repeated", "wrong_sequence", "error", "no_new_data", "lost")

    def __init__(self) -> None:
        self.last: int | None = None
        self.ok = 0
        self.repeated = 0
        self.wrong_sequence = 0
        self.error = 0
        self.no_new_data = 0
        self.lost = 0


class E2EChecker:
    """Receiver side: checks counters per message and keeps per-message counters.

    Profile 11 sequence rule, with ``delta = (received - last) mod 15``:
    ``delta == 0`` is REPEATED; ``1 <= delta <= MaxDeltaCounter`` is OK (frames
    lost ``delta - 1``); otherwise WRONG_SEQUENCE. After any CRC-valid frame the
    checker resynchronises to its counter (as AUTOSAR does), so one jump costs one
    rejected frame. The first valid frame after construction or :meth:`reset` is OK.

    Parameters
    ----------
    max_delta_counter : int, optional
        MaxDeltaCounter for messages not in ``per_message`` (1..14).
    per_message : mapping of str to int, optional
        MaxDeltaCounter per message name (the codec passes the DBC's
        ``E2EMaxDeltaCounter`` attributes here).
    """

    __slots__ = ("_default", "_per_message", "_states")

    def __init__(
        self,
        max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER,
        *,
        per_message: Mapping[str, int] | None = None,
    ) -> None:
        self._default = self._valid_delta(max_delta_counter, "max_delta_counter")
        self._per_message = {
            name: self._valid_delta(value, f"max_delta_counter[{name!r}]")
            for name, value in (per_message or {}).items()
        }
        self._states: dict[str, _State] = {}

    @staticmethod
    def _valid_delta(value: int, what: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 14:
            raise ProtocolError(f"E2E: {what} must be an int in 1..14, got {value!r}")
        return value

    def max_delta(self, message: str) -> int:
        """Return the MaxDeltaCounter used for ``message``."""
        return self._per_message.get(message, self._default)

    def _state(self, message: str) -> _State:
        state = self._states.get(message)
        if state is None:
            state = self._states[message] = _State()
        return state

    def check(self, message: str, counter: int) -> E2EStatus:
        """Check the counter of a frame whose CRC and layout are already good.

        Parameters
        ----------
        message : str
            Message name.
        counter : int
            Received alive counter.

        Returns
        -------
        E2EStatus
            OK, REPEATED, WRONG_SEQUENCE, or ERROR for a counter outside 0..14.
        """
        state = self._state(message)
        if not 0 <= counter <= P11_MAX_COUNTER:
            state.error += 1
            return E2EStatus.ERROR
        last = state.last
        state.last = counter
        if last is None:
            state.ok += 1
            return E2EStatus.OK
        delta = (counter - last) % P11_COUNTER_MODULUS
        if delta == 0:
            state.repeated += 1
            return E2EStatus.REPEATED
        if delta <= self._per_message.get(message, self._default):
            state.ok += 1
            state.lost += delta - 1
            return E2EStatus.OK
        state.wrong_sequence += 1
        return E2EStatus.WRONG_SEQUENCE

    def error(self, message: str) -> E2EStatus:
        """Count a frame of ``message`` rejected before the counter check (CRC, length)."""
        self._state(message).error += 1
        return E2EStatus.ERROR

    def no_new_data(self, message: str) -> E2EStatus:
        """Count that no frame of ``message`` arrived when one was due."""
        self._state(message).no_new_data += 1
        return E2EStatus.NO_NEW_DATA

    def counters(self, message: str) -> E2ECounters:
        """Return a snapshot of ``message``'s counters (all zero if never seen)."""
        state = self._states.get(message)
        if state is None:
            return E2ECounters()
        return E2ECounters(
            ok=state.ok,
            repeated=state.repeated,
            wrong_sequence=state.wrong_sequence,
            error=state.error,
            no_new_data=state.no_new_data,
            lost=state.lost,
        )

    def all_counters(self) -> dict[str, E2ECounters]:
        """Return snapshots for every message seen so far."""
        return {name: self.counters(name) for name in sorted(self._states)}

    def reset(self, message: str | None = None) -> None:
        """Forget the sequence state (and counters) of one message, or of all."""
        if message is None:
            self._states.clear()
        else:
            self._states.pop(message, None)
