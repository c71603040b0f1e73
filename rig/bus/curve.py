"""CURVE keys: generate, save and load key pairs; secure server and client sockets.

Across hosts (audio PC ≠ Motive PC) every bus socket runs with ZMQ CURVE: the server
has a key pair and a list of the client public keys it allows; a client has its own key
pair and the server's public key::

    >>> from rig.bus.curve import generate_keypair, save_keypair, load_keypair, ServerCurve, ClientCurve
    >>> server, client = generate_keypair(), generate_keypair()
    >>> save_keypair(server, "keys/coordinator")        # doctest: +SKIP
    >>> # keys/coordinator.key (public) and keys/coordinator.key_secret (mode 0600)
    >>> server_curve = ServerCurve(server, allowed_clients=[client.public])
    >>> client_curve = ClientCurve(client, server_public=server.public)

Pass ``curve=server_curve`` to a server (:class:`~rig.bus.control.ControlServer`,
:class:`~rig.bus.status.StatusPublisher`…) and ``curve=client_curve`` to a client. A
server with CURVE runs a ZAP authenticator (:func:`start_authenticator`) on its own
ZMQ context that accepts only the listed client keys; other clients get no reply.

Key files use the format of :func:`zmq.auth.create_certificates`, so
:func:`zmq.auth.load_certificate` reads them too. Secrets are never logged or shown in
a ``repr``, and a secret file readable by group or others is refused.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zmq
import zmq.auth
import zmq.utils.z85
from zmq.auth.thread import ThreadAuthenticator

from .errors import CurveKeyError

__all__ = [
    "KeyPair",
    "ServerCurve",
    "ClientCurve",
    "generate_keypair",
    "save_keypair",
    "load_keypair",
    "load_public_key",
    "apply_server",
    "apply_client",
    "start_authenticator",
]

log = logging.getLogger(__name__)

#: The ZAP domain of every rig CURVE server (the authenticator answers for this domain only).
ZAP_DOMAIN = "rig"


def _z85_key(key: bytes | str, what: str) -> bytes:
    if isinstance(key, str):
        key = key.encode("ascii", "replace")
    if not isinstance(key, bytes) or len(key) != 40:
        raise CurveKeyError(f"{what} must be a 40-character Z85 CURVE key")
    try:
        if len(zmq.utils.z85.decode(key)) != 32:
            raise ValueError
    except (ValueError, KeyError, TypeError, IndexError):
        raise CurveKeyError(f"{what} is not valid Z85") from None
    return key


@dataclass(frozen=True)
class KeyPair:
    """A CURVE key pair in Z85 (40 ASCII bytes each); ``secret`` is ``None`` for a public key only."""

    public: bytes
    secret: bytes | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "public", _z85_key(self.public, "public key"))
        if self.secret is not None:
            object.__setattr__(self, "secret", _z85_key(self.secret, "secret key"))

    def __repr__(self) -> str:
        return f"KeyPair(public={self.public.decode()!r}, secret={'<hidden>' if self.secret else None})"


def _require_secret(keypair: KeyPair, who: str) -> bytes:
    if keypair.secret is None:
        raise CurveKeyError(f"{who} needs a key pair with its secret key, not a public key only")
    return keypair.secret


@dataclass(frozen=True)
class ServerCurve:
    """What a CURVE server needs: its key pair and the client public keys it accepts."""

    keypair: KeyPair
    allowed_clients: frozenset[bytes] = frozenset()

    def __init__(self, keypair: KeyPair, allowed_clients: Iterable[bytes | str] = ()) -> None:
        _require_secret(keypair, "a CURVE server")
        object.__setattr__(self, "keypair", keypair)
        object.__setattr__(self, "allowed_clients", frozenset(_z85_key(k, "allowed client key") for k in allowed_clients))
        if not self.allowed_clients:
            log.warning("CURVE server %s allows no client keys: every client will be refused", keypair.public.decode())


@dataclass(frozen=True)
class ClientCurve:
    """What a CURVE client needs: its key pair and the server's public key."""

    keypair: KeyPair
    server_public: bytes

    def __post_init__(self) -> None:
        _require_secret(self.keypair, "a CURVE client")
        object.__setattr__(self, "server_public", _z85_key(self.server_public, "server public key"))


def generate_keypair() -> KeyPair:
    """A new random CURVE key pair."""
    public, secret = zmq.curve_keypair()
    return KeyPair(public, secret)


def _write_private(path: Path, text: str, mode: int) -> None:
    # Created with its final mode (never briefly world-readable) and swapped in atomically.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)  # the umask may have cleared bits; never widens beyond ``mode``
        with os.fdopen(fd, "w", encoding="ascii") as f:
            fd = -1
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise


def _zpl(public: bytes, secret: bytes | None) -> str:
    lines = ["#   ZeroMQ CURVE certificate (rig.bus)", "#   Generated by rig.bus.curve; keep the secret file private", "metadata", "curve",
             f'    public-key = "{public.decode()}"']
    if secret is not None:
        lines.append(f'    secret-key = "{secret.decode()}"')
    return "\n".join(lines) + "\n"


def save_keypair(keypair: KeyPair, base: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write ``<base>.key`` (public) and ``<base>.key_secret`` (public + secret), both mode 0600.

    Returns both paths. Existing files are replaced atomically.
    """
    secret = _require_secret(keypair, "save_keypair")
    base = Path(base)
    base.parent.mkdir(parents=True, exist_ok=True)
    public_path, secret_path = base.with_name(base.name + ".key"), base.with_name(base.name + ".key_secret")
    _write_private(public_path, _zpl(keypair.public, None), 0o600)
    _write_private(secret_path, _zpl(keypair.public, secret), 0o600)
    log.info("saved CURVE key pair %s to %s", keypair.public.decode(), secret_path)
    return public_path, secret_path


def _load(path: Path) -> tuple[bytes | None, bytes | None]:
    if not path.is_file():
        raise CurveKeyError(f"{path}: no such key file")
    try:
        return zmq.auth.load_certificate(path)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise CurveKeyError(f"{path}: not a CURVE key file ({exc})") from None


def load_keypair(path: str | os.PathLike[str]) -> KeyPair:
    """Read a key pair from a ``.key_secret`` file (as written by :func:`save_keypair`).

    Raises :class:`~rig.bus.errors.CurveKeyError` when the file is missing, malformed,
    holds no secret, or is readable by group or others.
    """
    path = Path(path)
    public, secret = _load(path)
    if secret is None:
        raise CurveKeyError(f"{path}: holds no secret key (is it the public .key file?)")
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise CurveKeyError(f"{path}: secret key file has mode {mode:04o}; chmod 600 it")
    if public is None:
        raise CurveKeyError(f"{path}: holds no public key")
    return KeyPair(public, secret)


def load_public_key(path: str | os.PathLike[str]) -> bytes:
    """The Z85 public key in a ``.key`` or ``.key_secret`` file."""
    path = Path(path)
    public, _ = _load(path)
    if public is None:
        raise CurveKeyError(f"{path}: holds no public key")
    return _z85_key(public, f"{path}: public key")


def apply_server(socket: zmq.Socket, curve: ServerCurve) -> None:
    """Make ``socket`` a CURVE server (before it binds). Clients are checked by the ZAP authenticator."""
    socket.curve_secretkey = curve.keypair.secret
    socket.curve_publickey = curve.keypair.public
    socket.curve_server = True
    # Without a ZAP handler libzmq would accept any client key: insist that one answers.
    socket.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
    socket.zap_domain = ZAP_DOMAIN.encode("ascii")


def apply_client(socket: zmq.Socket, curve: ClientCurve) -> None:
    """Make ``socket`` a CURVE client (before it connects)."""
    socket.curve_secretkey = curve.keypair.secret
    socket.curve_publickey = curve.keypair.public
    socket.curve_serverkey = curve.server_public


class _AllowList:
    """ZAP credentials provider: accept exactly the listed Z85 client keys."""

    def __init__(self, keys: frozenset[bytes]) -> None:
        self.keys = keys

    def callback(self, domain: str, key: bytes) -> bool:
        allowed = key in self.keys
        if not allowed:
            log.warning("CURVE client %s refused (domain %s): key not allowed", key.decode("ascii", "replace"), domain)
        return allowed


def start_authenticator(context: zmq.Context, curve: ServerCurve) -> ThreadAuthenticator:
    """Start a ZAP authenticator on ``context`` that allows only ``curve.allowed_clients``.

    One authenticator per context; stop it with ``.stop()`` before terminating the context.
    """
    auth = ThreadAuthenticator(context, log=logging.getLogger(__name__ + ".zap"))
    auth.start()
    auth.configure_curve_callback(ZAP_DOMAIN, credentials_provider=_AllowList(curve.allowed_clients))
    return auth
