"""Recovering full sample indices from wrapped on-wire stamps."""

from __future__ import annotations

import operator

from netsusp_core.errors import ProtocolError

__all__ = ["STAMP_BITS", "wrap_stamp", "unwrap_stamp"]

#: Width of the STAMP signals in the DBC (checked when the DBC is loaded).
STAMP_BITS = 16


def wrap_stamp(tick: int, bits: int = STAMP_BITS) -> int:
    """Return the on-wire value of sample index ``tick`` (``tick mod 2**bits``).

    Parameters
    ----------
    tick : int
        Sample index, ``>= 0``.
    bits : int, optional
        Width of the stamp field.

    Returns
    -------
    int
        ``tick % 2**bits``.

    Raises
    ------
    ProtocolError
        If ``tick`` is negative.
    """
    tick = operator.index(tick)
    if tick < 0:
        raise ProtocolError(f"stamp: tick must be >= 0, got {tick}")
    return tick & ((1 << bits) - 1)


def unwrap_stamp(stamp: int, reference_tick: int, bits: int = STAMP_BITS) -> int:
    """Return the sample index k with ``k mod 2**bits == stamp`` nearest ``reference_tick``.

    The receiver knows the current tick approximately (from SYNC or its own
    count); the answer is exact while ``|k - reference_tick| < 2**(bits-1)``
    (32768 ticks for 16 bits: 32.8 s at T = 1 ms). Ties resolve to the earlier
    tick; a result that would be negative is moved up one period, since sample
    indices start at 0.

    Parameters
    ----------
    stamp : int
        Wrapped stamp, ``0 <= stamp < 2**bits``.
    reference_tick : int
        The receiver's notion of the current tick, ``>= 0``.
    bits : int, optional
        Width of the stamp field.

    Returns
    -------
    int
        The unwrapped sample index, ``>= 0``.

    Raises
    ------
    ProtocolError
        If ``stamp`` is outside ``[0, 2**bits)`` or ``reference_tick < 0``.

    Examples
    --------
    >>> unwrap_stamp(65535, 65537)
    65535
    >>> unwrap_stamp(1, 65535)
    65537
    """
    stamp = operator.index(stamp)
    reference_tick = operator.index(reference_tick)
    modulus = 1 << bits
    if not 0 <= stamp < modulus:
        raise ProtocolError(f"stamp: value {stamp} outside [0, {modulus - 1}]")
    if reference_tick < 0:
        raise ProtocolError(f"stamp: reference_tick must be >= 0, got {reference_tick}")
    half = modulus >> 1
    delta = (stamp - reference_tick + half) % modulus - half
    k = reference_tick + delta
    if k < 0:
        k += modulus
    return k
