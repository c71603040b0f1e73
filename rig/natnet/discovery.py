"""Find NatNet servers on the network: :func:`discover` (NAT_DISCOVERY, as Motive's SDK does)."""

from __future__ import annotations

import logging
import socket
import time

from .client import CLIENT_NAME, CLIENT_NATNET_VERSION, CLIENT_VERSION, COMMAND_PORT, MAX_DATAGRAM
from .decode import decode
from .encode import encode
from .errors import NatNetDecodeError
from .messages import ConnectForm, Discovery, ServerInfo

__all__ = ["discover"]

log = logging.getLogger("rig.natnet.client")  # discovery is the client's first step; one logger for both


def discover(
    timeout: float = 1.0,
    *,
    broadcast: str = "255.255.255.255",
    port: int = COMMAND_PORT,
    local: str = "",
) -> list[tuple[str, ServerInfo]]:
    """Find NatNet servers by a NAT_DISCOVERY broadcast: ``[(server address, server info)]``.

    On loopback use ``broadcast="127.255.255.255"``. Waits the whole
    ``timeout`` so that every server on the network can answer.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    sock.bind((local, 0))
    found: dict[str, ServerInfo] = {}
    try:
        sock.sendto(
            encode(Discovery(CLIENT_NAME, CLIENT_VERSION, CLIENT_NATNET_VERSION, ConnectForm.SENDER_OPTIONS)),
            (broadcast, port),
        )
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            try:
                data, (address, _port) = sock.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                break
            try:
                message = decode(data)
            except NatNetDecodeError as exc:
                log.warning("malformed discovery reply from %s: %s", address, exc)
                continue
            if isinstance(message, ServerInfo):
                found[address] = message
    finally:
        sock.close()
    return sorted(found.items())
