"""One datagram as the client received it: :class:`Datagram`."""

from __future__ import annotations

from dataclasses import dataclass

from .decode import HEADER, decode, frame_number_of
from .version import Version

__all__ = ["Datagram"]


@dataclass(frozen=True, slots=True)
class Datagram:
    """One received datagram, verbatim, with when and where it arrived.

    ``recv_ns`` is the local monotonic clock (``time.perf_counter_ns``) when the
    client read it; ``wall_ns`` is UTC: the kernel's arrival time where the OS
    gives it (``SO_TIMESTAMPNS``), else the time it was read. ``version`` is the
    stream's NatNet version at that moment, so the datagram can be decoded
    later (:meth:`decode`).
    """

    data: bytes
    recv_ns: int
    wall_ns: int
    source: tuple[str, int]
    version: Version | None

    @property
    def message_id(self) -> int:
        return HEADER.unpack_from(self.data)[0] if len(self.data) >= 4 else -1

    @property
    def frame_number(self) -> int | None:
        return frame_number_of(self.data)

    def decode(self):
        """The message object (raises :class:`NatNetDecodeError`)."""
        return decode(self.data, self.version)
