"""Exceptions of the NatNet codec and client."""

from __future__ import annotations


class NatNetError(Exception):
    """Base class of every NatNet error."""


class NatNetDecodeError(NatNetError, ValueError):
    """A datagram could not be decoded.

    ``message`` names the message type (``"frame"``, ``"model_definitions"`` …),
    ``field`` the field being read and ``offset`` its byte offset in the
    datagram (header included), so a bad packet can be found with a hex dump (one line)::

        NatNetDecodeError: frame: labeled_markers.count at byte 2917: 4000 items of at least 26 bytes
            do not fit in the 140 bytes left
    """

    def __init__(self, message: str, field: str, offset: int, reason: str):
        self.message = message
        self.field = field
        self.offset = offset
        self.reason = reason
        super().__init__(f"{message}: {field} at byte {offset}: {reason}")


class NatNetEncodeError(NatNetError, ValueError):
    """A message cannot be written in the requested NatNet version without losing data."""


class NatNetTimeout(NatNetError, TimeoutError):
    """The server did not answer in time."""
