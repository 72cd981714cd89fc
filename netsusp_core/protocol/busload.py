"""Bus load of the message set, computed from the DBC.

Frame length in bits for a classic CAN frame with ``n`` data bytes and an
11-bit ID (Davis, Burns, Bril, Lukkien 2007), including the 3-bit interframe
space: without stuffing ``47 + 8 n``; worst-case stuffing adds
``floor((34 + 8 n - 1) / 4)`` bits. For n = 8 that is 111 and 135 bits.

Per tick every ``PER_TICK`` message of the DBC is sent once (SYNC,
PLANT_TRUTH_A/B/C, and both the TX and the RX identity of SENSOR_STATE_A/B,
ROAD and ACTUATOR_CMD, since on one bus the injector re-sends each of them);
``CYCLIC`` messages are sent ``NetsuspFramesPerCycle`` times every
``GenMsgCycleTime`` ms whatever the tick period.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from netsusp_core.errors import ParameterError

from .spec import load_spec

__all__ = ["frame_bits", "BusLoad", "bus_load"]


def frame_bits(data_bytes: int, *, worst_case_stuffing: bool = True) -> int:
    """Return the bits one standard-ID classic CAN data frame occupies on the bus.

    Parameters
    ----------
    data_bytes : int
        DLC, 0..8.
    worst_case_stuffing : bool, optional
        Include the worst-case number of stuff bits (default).

    Returns
    -------
    int
        Bits including the 3-bit interframe space (135 for 8 bytes, worst case).
    """
    if not 0 <= data_bytes <= 8:
        raise ParameterError(f"data_bytes must be in 0..8, got {data_bytes}")
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Bus load of the message set at one tick period.

    Attributes
    ----------
    period_s : float
        Tick period T.
    bitrate : int
        Bus bit rate (bit/s).
    frames_per_tick : int
        Frames sent every tick.
    per_tick_frames_per_s : float
        ``frames_per_tick / T``.
    cyclic_frames_per_s : float
        Frames of the fixed-period messages.
    bits_per_s : float
        Total bits per second.
    load : float
        ``bits_per_s / bitrate`` (1.0 = 100 %; above 1 the set does not fit).
    min_period_s : float
        Smallest T at which the load stays at or below 100 %.
    """

    period_s: float
    bitrate: int
    frames_per_tick: int
    per_tick_frames_per_s: float
    cyclic_frames_per_s: float
    bits_per_s: float
    load: float
    min_period_s: float


def bus_load(
    period_s: float,
    bitrate: int = 500_000,
    *,
    worst_case_stuffing: bool = True,
    dbc_path: str | os.PathLike[str] | None = None,
) -> BusLoad:
    """Compute the bus load the DBC's message set puts on one bus.

    Parameters
    ----------
    period_s : float
        Tick period T in seconds.
    bitrate : int, optional
        Bit rate; default 500 kbit/s.
    worst_case_stuffing : bool, optional
        Count worst-case stuff bits (135 bits per 8-byte frame).
    dbc_path : path-like, optional
        The DBC.

    Returns
    -------
    BusLoad
    """
    if not period_s > 0:
        raise ParameterError(f"period_s must be > 0, got {period_s}")
    if bitrate <= 0:
        raise ParameterError(f"bitrate must be > 0, got {bitrate}")
    spec = load_spec(dbc_path)
    tick_bits = 0
    tick_frames = 0
    cyclic_bits = 0.0
    cyclic_frames = 0.0
    for m in spec.messages.values():
        bits = frame_bits(m.length, worst_case_stuffing=worst_case_stuffing)
        if m.send_type == "PER_TICK":
            tick_frames += 1
            tick_bits += bits
        else:
            rate = m.frames_per_cycle / ((m.cycle_time_ms or 0) / 1000.0)
            cyclic_frames += rate
            cyclic_bits += rate * bits
    bits_per_s = tick_bits / period_s + cyclic_bits
    spare = bitrate - cyclic_bits
    return BusLoad(
        period_s=period_s,
        bitrate=bitrate,
        frames_per_tick=tick_frames,
        per_tick_frames_per_s=tick_frames / period_s,
        cyclic_frames_per_s=cyclic_frames,
        bits_per_s=bits_per_s,
        load=bits_per_s / bitrate,
        min_period_s=tick_bits / spare if spare > 0 else float("inf"),
    )
