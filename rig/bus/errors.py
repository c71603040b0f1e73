"""The exceptions of :mod:`rig.bus`.

Every error the bus raises is a :class:`BusError`, and also the built-in exception
its kind matches, so callers may catch either::

    >>> from rig.bus import BusTimeout, ControlClient
    >>> try:                                                     # doctest: +SKIP
    ...     ControlClient("tcp://127.0.0.1:5700", timeout=0.5).request("status")
    ... except BusTimeout:
    ...     ...   # the coordinator is down or busy
"""

from __future__ import annotations

__all__ = ["BusError", "BusMessageError", "BusTimeout", "InsecureEndpointError", "CurveKeyError"]


class BusError(Exception):
    """Base class of every error raised by :mod:`rig.bus`."""


class BusMessageError(BusError, ValueError):
    """A message on the bus is malformed; ``field`` names the offending part.

    ``field`` is ``"body"`` when the message as a whole is wrong (not UTF-8, not JSON,
    not an object, multipart where one frame was expected), ``"topic"`` for a bad topic,
    or the name of the key that is missing or has the wrong type (``"cmd"``, ``"ok"``…).
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.reason = message


class BusTimeout(BusError, TimeoutError):
    """No reply (or message) arrived within the timeout."""


class InsecureEndpointError(BusError, PermissionError):
    """Refused to bind a non-loopback endpoint without CURVE keys."""


class CurveKeyError(BusError, ValueError):
    """A CURVE key or key file is missing, malformed or readable by others."""
