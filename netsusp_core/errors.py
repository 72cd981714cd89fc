"""The one exception hierarchy of netsusp.

Every error raised on purpose by netsusp derives from :class:`NetsuspError` and
also from the builtin that matches its meaning, so callers may catch either
(``except ValueError`` keeps working for code that does not know netsusp).
Messages name the parameter, the offending value and the limit it broke.
"""

from __future__ import annotations

__all__ = [
    "NetsuspError",
    "ParameterError",
    "ScenarioError",
    "SolverError",
    "StabilityError",
    "ProtocolError",
    "EncodeError",
    "DecodeError",
    "BusError",
    "BusTimeoutError",
]


class NetsuspError(Exception):
    """Root of every error netsusp raises on purpose."""


class ParameterError(NetsuspError, ValueError):
    """A physical or numerical parameter is outside its valid domain."""


class ScenarioError(NetsuspError, ValueError):
    """A scenario file or scenario dictionary is invalid (names the key)."""


class SolverError(NetsuspError, ArithmeticError):
    """A Riccati, Stein or eigenvalue computation failed or missed its tolerance."""


class StabilityError(NetsuspError, ArithmeticError):
    """A design produced a loop that is not stable where stability is required."""


class ProtocolError(NetsuspError, ValueError):
    """A frame or record violates the wire protocol (names message and signal)."""


class EncodeError(ProtocolError):
    """A record cannot be encoded (e.g. a value outside its signal's range)."""


class DecodeError(ProtocolError):
    """A frame cannot be decoded (unknown ID, wrong DLC, bad layout)."""


class BusError(NetsuspError, OSError):
    """A CAN bus could not be opened or used."""


class BusTimeoutError(NetsuspError, TimeoutError):
    """A frame expected on the bus did not arrive in time."""
