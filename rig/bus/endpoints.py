"""Where the bus listens: endpoint URLs and the loopback-by-default rule.

The rig's three endpoints, loopback TCP by default (or ``ipc://`` paths)::

    >>> from rig.bus.endpoints import Endpoints, is_loopback
    >>> Endpoints().control
    'tcp://127.0.0.1:5700'
    >>> is_loopback("tcp://127.0.0.1:5700"), is_loopback("ipc:///tmp/rig/control")
    (True, True)
    >>> is_loopback("tcp://0.0.0.0:5700"), is_loopback("tcp://*:5700")
    (False, False)

Binding anything that is not loopback (``tcp://0.0.0.0``, ``tcp://*``, a LAN address,
an interface name) needs CURVE keys; :func:`check_bind` refuses it otherwise with
:class:`~rig.bus.errors.InsecureEndpointError`. Every server in :mod:`rig.bus` calls it.
"""

from __future__ import annotations

import ipaddress
import logging
from dataclasses import dataclass
from typing import Any

from .errors import InsecureEndpointError

__all__ = ["Endpoints", "is_loopback", "check_bind", "DEFAULT_CONTROL", "DEFAULT_STATUS", "DEFAULT_HANDOFF"]

log = logging.getLogger(__name__)

DEFAULT_CONTROL = "tcp://127.0.0.1:5700"
DEFAULT_STATUS = "tcp://127.0.0.1:5701"
DEFAULT_HANDOFF = "tcp://127.0.0.1:5702"

_TRANSPORTS = ("tcp", "ipc", "inproc")


def _split(url: str) -> tuple[str, str]:
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"endpoint {url!r} is not a URL like tcp://127.0.0.1:5700 or ipc:///path")
    if "\0" in url:
        raise ValueError(f"endpoint {url!r} has a NUL character: no socket address or path takes it")
    transport, _, address = url.partition("://")
    if transport not in _TRANSPORTS:
        raise ValueError(f"endpoint {url!r}: transport {transport!r} is not one of {', '.join(_TRANSPORTS)}")
    if not address:
        raise ValueError(f"endpoint {url!r} has no address")
    return transport, address


def _tcp_host(url: str, address: str) -> str:
    # ZMQ's connect syntax "src;dest" binds the source: the host that matters is the local one.
    address = address.split(";", 1)[0]
    if address.startswith("["):
        host, sep, rest = address[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise ValueError(f"endpoint {url!r}: malformed IPv6 address")
        return host
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port:
        raise ValueError(f"endpoint {url!r} needs host:port")
    return host


def is_loopback(url: str) -> bool:
    """Whether ``url`` can only be reached from this host.

    ``ipc://`` and ``inproc://`` are local by nature; ``tcp://`` is loopback when its host
    is ``localhost`` or an address in 127.0.0.0/8 or ``::1``. Wildcards (``*``, ``0.0.0.0``),
    other addresses and interface names are not. Raises :class:`ValueError` for a URL
    that is not an endpoint.
    """
    transport, address = _split(url)
    if transport != "tcp":
        return True
    host = _tcp_host(url, address)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # "*", an interface name ("eth0", "lo") or a DNS name: may be reachable from outside
        return False


def check_bind(url: str, curve: Any = None) -> None:
    """Refuse to bind ``url`` when it is not loopback and ``curve`` is ``None``.

    Raises :class:`~rig.bus.errors.InsecureEndpointError`; :class:`ValueError` for a
    malformed URL.
    """
    if is_loopback(url):
        return
    if curve is None:
        raise InsecureEndpointError(
            f"refusing to bind {url}: it is reachable from other hosts; pass CURVE server keys "
            "(rig.bus.curve.ServerCurve) to bind anything but loopback"
        )
    log.info("binding %s with CURVE authentication", url)


@dataclass(frozen=True)
class Endpoints:
    """The bus endpoints of one rig: control (REQ/REP), status (PUB) and hand-off (PUB).

    Each is validated as an endpoint URL; whether it may be bound is decided when a
    server binds it (see :func:`check_bind`).
    """

    control: str = DEFAULT_CONTROL
    status: str = DEFAULT_STATUS
    handoff: str = DEFAULT_HANDOFF

    def __post_init__(self) -> None:
        for name in ("control", "status", "handoff"):
            try:
                _split(getattr(self, name))
            except ValueError as exc:
                raise ValueError(f"{name}: {exc}") from None

    @classmethod
    def ipc(cls, directory: str) -> "Endpoints":
        """Endpoints as ``ipc://`` sockets in ``directory`` (``control``, ``status``, ``handoff``)."""
        directory = directory.rstrip("/")
        return cls(
            control=f"ipc://{directory}/control",
            status=f"ipc://{directory}/status",
            handoff=f"ipc://{directory}/handoff",
        )

    def is_loopback(self) -> bool:
        """Whether every endpoint is local to this host."""
        return all(is_loopback(url) for url in (self.control, self.status, self.handoff))
