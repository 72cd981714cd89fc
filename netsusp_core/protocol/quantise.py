"""What the wire does to physical values: vectorised quantisers and the resolution table.

The offline simulator uses these to apply exactly the rounding a receiver sees
(cantools' rule: ``raw = round((value - offset) / scale)``, half to even,
then ``raw * scale + offset``), with the same strict range check (an
out-of-range or NaN value raises :class:`~netsusp_core.errors.EncodeError`
naming message and signal). Everything is derived from the DBC's signal
definitions.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from netsusp_core.errors import EncodeError

from .codec import PLANT_TRUTH_PARTS, SENSOR_STATE_PARTS
from .records import Identity
from .spec import MessageSpec, ProtocolSpec, SignalSpec, load_spec

__all__ = [
    "Quantiser",
    "SignalQuantisation",
    "signal_quantiser",
    "state_quantiser",
    "force_quantiser",
    "road_quantiser",
    "plant_truth_quantiser",
    "quantisation_table",
]

FloatArray = npt.NDArray[np.float64]
#: Maps physical values to what a receiver decodes (same shape).
Quantiser = Callable[[npt.ArrayLike], FloatArray]


@dataclass(frozen=True, slots=True)
class SignalQuantisation:
    """Resolution and worst-case quantisation error of one signal.

    Attributes
    ----------
    message, signal, unit : str
        Where the signal lives and its unit.
    bits : int
        Field width.
    signed : bool
        Two's complement field.
    minimum, maximum : float
        Encodable range (strict).
    resolution : float
        One raw step, ``|scale|``.
    max_error : float
        Worst-case rounding error: ``resolution / 2`` for scaled signals, 0 for
        integer-valued ones (ticks, counters, enums), which are carried exactly.
    """

    message: str
    signal: str
    unit: str
    bits: int
    signed: bool
    minimum: float
    maximum: float
    resolution: float
    max_error: float


def _quantiser(items: Sequence[tuple[MessageSpec, SignalSpec]]) -> Quantiser:
    names = [f"{m.name}.{s.name}" for m, s in items]
    units = [s.unit for _, s in items]
    scale = np.array([s.scale for _, s in items], dtype=np.float64)
    offset = np.array([s.offset for _, s in items], dtype=np.float64)
    tol = np.abs(scale) * 1e-6
    minima = [s.minimum for _, s in items]
    maxima = [s.maximum for _, s in items]
    lo = np.array(minima, dtype=np.float64) - tol
    hi = np.array(maxima, dtype=np.float64) + tol
    n = len(items)

    def quantise(values: npt.ArrayLike) -> FloatArray:
        x = np.asarray(values, dtype=np.float64)
        if n > 1 and (x.ndim == 0 or x.shape[-1] != n):
            raise EncodeError(
                f"quantiser for {', '.join(names)}: last axis must have length {n}, "
                f"got shape {x.shape}"
            )
        bad = ~((x >= lo) & (x <= hi))  # NaN compares False: bad
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            column = index[-1] if n > 1 else 0
            raise EncodeError(
                f"message {names[column].replace('.', ': signal ', 1)} value "
                f"{float(x[index])!r} at index {index} outside "
                f"[{minima[column]}, {maxima[column]}] {units[column]}".rstrip()
            )
        raw = np.rint((x - offset) / scale)
        out: FloatArray = raw * scale + offset
        return out if n > 1 else out.reshape(x.shape)

    return quantise


def _items(
    spec: ProtocolSpec, parts: Sequence[tuple[str, tuple[str, ...]]]
) -> list[tuple[MessageSpec, SignalSpec]]:
    out: list[tuple[MessageSpec, SignalSpec]] = []
    for logical, signals in parts:
        m = spec.resolve(logical, Identity.TX)
        out.extend((m, m.signal(s)) for s in signals)
    return out


def signal_quantiser(
    message: str, signals: Sequence[str], dbc_path: str | os.PathLike[str] | None = None
) -> Quantiser:
    """Return a vectorised quantiser for signals of one DBC message.

    Parameters
    ----------
    message : str
        DBC message name.
    signals : sequence of str
        Signal names; the quantiser's input has these along its last axis (or,
        for a single signal, any shape).
    dbc_path : path-like, optional
        The DBC.

    Returns
    -------
    callable
        ``ndarray -> ndarray`` of the decoded values; raises EncodeError on a
        value outside its range or NaN.
    """
    spec = load_spec(dbc_path)
    m = spec.message(message)
    return _quantiser([(m, m.signal(s)) for s in signals])


def state_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """Return the quantiser of the state x as SENSOR_STATE carries it.

    Input: array of shape ``(..., 4)`` ordered x1..x4; output: same shape,
    the values the controller decodes.
    """
    return _quantiser(_items(load_spec(dbc_path), SENSOR_STATE_PARTS))


def plant_truth_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """Return the quantiser of PLANT_TRUTH: shape ``(..., 5)``, x1..x4 then road velocity."""
    return _quantiser(_items(load_spec(dbc_path), PLANT_TRUTH_PARTS))


def force_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """Return the quantiser of the force u as ACTUATOR_CMD carries it (any shape)."""
    return _quantiser(_items(load_spec(dbc_path), (("ACTUATOR_CMD", ("FORCE",)),)))


def road_quantiser(dbc_path: str | os.PathLike[str] | None = None) -> Quantiser:
    """Return the quantiser of the road velocity as ROAD carries it (any shape)."""
    return _quantiser(_items(load_spec(dbc_path), (("ROAD", ("ROAD_VEL",)),)))


def quantisation_table(
    dbc_path: str | os.PathLike[str] | None = None, *, include_rx: bool = False
) -> list[SignalQuantisation]:
    """List every signal's resolution and worst-case quantisation error.

    Parameters
    ----------
    dbc_path : path-like, optional
        The DBC.
    include_rx : bool, optional
        Also list the RX identities (identical to their TX twins).

    Returns
    -------
    list of SignalQuantisation
        In DBC order.
    """
    spec = load_spec(dbc_path)
    out: list[SignalQuantisation] = []
    for m in spec.messages.values():
        if m.identity is Identity.RX and not include_rx:
            continue
        for s in m.signals:
            out.append(
                SignalQuantisation(
                    message=m.name, signal=s.name, unit=s.unit, bits=s.length,
                    signed=s.is_signed, minimum=s.minimum,
                    maximum=s.maximum, resolution=s.resolution,
                    max_error=0.0 if s.is_integer else s.resolution / 2,
                )
            )
    return out
