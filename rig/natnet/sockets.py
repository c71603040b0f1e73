"""The client's UDP sockets: receive buffers, kernel arrival times, joining the multicast group."""

from __future__ import annotations

import logging
import socket
import struct
import sys

from .errors import NatNetError

__all__ = ["RECEIVE_BUFFER", "tune_socket", "multicast_socket", "kernel_time_ns"]

log = logging.getLogger("rig.natnet.client")  # what the sockets need, the client reports

RECEIVE_BUFFER = 4 * 1024 * 1024  # several seconds of 360 fps two-performer frames
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@qq")


def tune_socket(sock: socket.socket) -> None:
    """A large receive buffer (bursts of frames) and kernel receive timestamps where the OS has them."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if got < RECEIVE_BUFFER:
        log.info("receive buffer is %d bytes (asked %d); raise net.core.rmem_max for bursts", got, RECEIVE_BUFFER)
    if _SO_TIMESTAMPNS is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            pass


def multicast_socket(group: str, port: int, interface: str) -> socket.socket:
    """A non-blocking socket bound to ``port`` that joined ``group`` on the local ``interface``."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if hasattr(socket, "SO_REUSEPORT"):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    tune_socket(sock)
    # On Linux binding to the group address filters out other groups on the same port.
    sock.bind((group if sys.platform.startswith("linux") else "", port))
    membership = socket.inet_aton(group) + socket.inet_aton(interface)
    try:
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
    except OSError as exc:
        sock.close()
        raise NatNetError(f"cannot join multicast group {group} on interface {interface}: {exc}") from exc
    sock.setblocking(False)
    return sock


def kernel_time_ns(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    """The kernel's arrival time (UTC ns) in a ``recvmsg`` result's ancillary data, else ``None``."""
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            seconds, nanoseconds = _TIMESPEC.unpack_from(payload)
            return seconds * 1_000_000_000 + nanoseconds
    return None
