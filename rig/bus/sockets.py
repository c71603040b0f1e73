"""Socket plumbing shared by the bus servers and clients (one place for the security rule).

Servers bind through :func:`bind_server`, which refuses a non-loopback endpoint without
CURVE (:func:`~rig.bus.endpoints.check_bind`), applies the server keys and starts the ZAP
authenticator on the server's own context::

    >>> import zmq
    >>> from rig.bus.sockets import bind_server
    >>> bound = bind_server(zmq.PUB, "tcp://127.0.0.1:*")     # doctest: +SKIP
    >>> bound.endpoint                                         # doctest: +SKIP
    'tcp://127.0.0.1:41237'
    >>> bound.close()                                          # doctest: +SKIP

Every server and client owns its ZMQ context: a ZAP authenticator is per context, so
sharing one would let one server's allow-list answer for another's socket.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import zmq
from zmq.auth.thread import ThreadAuthenticator

from .curve import ClientCurve, ServerCurve, apply_client, apply_server, start_authenticator
from .endpoints import check_bind, is_loopback
from .messages import MAX_MESSAGE_BYTES

__all__ = ["BoundSocket", "bind_server", "connect_client"]

log = logging.getLogger(__name__)


@dataclass
class BoundSocket:
    """A bound server socket with its context, resolved endpoint and authenticator (if CURVE)."""

    context: zmq.Context
    socket: zmq.Socket
    endpoint: str
    authenticator: ThreadAuthenticator | None = None

    def close(self) -> None:
        self.socket.close(linger=0)
        if self.authenticator is not None:
            self.authenticator.stop()
        self.context.term()


def bind_server(socket_type: int, endpoint: str, curve: ServerCurve | None = None) -> BoundSocket:
    """A new socket of ``socket_type`` bound to ``endpoint`` (``tcp://127.0.0.1:*`` picks a free port).

    Raises :class:`~rig.bus.errors.InsecureEndpointError` for a non-loopback endpoint
    without ``curve``, :class:`zmq.ZMQError` when the bind fails (address in use…).
    """
    check_bind(endpoint, curve)
    if curve is not None and not isinstance(curve, ServerCurve):
        raise TypeError(f"a server needs rig.bus.curve.ServerCurve keys, not {type(curve).__name__}")
    context = zmq.Context()
    authenticator = None
    socket = context.socket(socket_type)
    try:
        socket.linger = 0
        socket.maxmsgsize = MAX_MESSAGE_BYTES
        if curve is not None:
            authenticator = start_authenticator(context, curve)
            apply_server(socket, curve)
        socket.bind(endpoint)
        bound = socket.getsockopt_string(zmq.LAST_ENDPOINT)
    except BaseException:
        socket.close(linger=0)
        if authenticator is not None:
            authenticator.stop()
        context.term()
        raise
    log.info(
        "bound %s %s%s",
        socket.type.name if hasattr(socket.type, "name") else socket_type,
        bound,
        " (CURVE)" if curve is not None else "",
    )
    return BoundSocket(context, socket, bound, authenticator)


def connect_client(
    context: zmq.Context, socket_type: int, endpoint: str, curve: ClientCurve | None = None
) -> zmq.Socket:
    """A new socket of ``socket_type`` on ``context`` connected to ``endpoint`` (CURVE client if ``curve``)."""
    if curve is not None and not isinstance(curve, ClientCurve):
        raise TypeError(f"a client needs rig.bus.curve.ClientCurve keys, not {type(curve).__name__}")
    if curve is None and not is_loopback(endpoint):
        log.warning("connecting to %s without CURVE: a remote rig server will refuse this client", endpoint)
    socket = context.socket(socket_type)
    try:
        socket.linger = 0
        if curve is not None:
            apply_client(socket, curve)
        socket.connect(endpoint)
    except BaseException:
        socket.close(linger=0)
        raise
    return socket
