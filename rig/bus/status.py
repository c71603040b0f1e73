"""Status by PUB/SUB: recorders publish at 2–5 Hz, monitors subscribe by topic prefix.

Publish (each message gets ``t_wall_ns``, ``t_mono_ns`` and a per-topic ``seq``)::

    >>> from rig.bus.status import StatusPublisher, StatusSubscriber, RateLimiter
    >>> pub = StatusPublisher("tcp://127.0.0.1:5701")                       # doctest: +SKIP
    >>> limiter = RateLimiter(4.0)
    >>> if limiter.ready():                                                  # doctest: +SKIP
    ...     pub.publish("status.mocap", {"fps": 360.0, "dropped": 0})

Subscribe (all ``status.`` topics by default; malformed messages are logged and skipped)::

    >>> sub = StatusSubscriber("tcp://127.0.0.1:5701", topics=("status.mocap",))   # doctest: +SKIP
    >>> sub.receive(timeout=1.0)                                             # doctest: +SKIP
    ('status.mocap', {'fps': 360.0, 'dropped': 0, 't_wall_ns': ..., 't_mono_ns': ..., 'seq': 0})
    >>> sub.latest()["status.mocap"]["fps"]                                  # doctest: +SKIP
    360.0

PUB/SUB drops by design: a subscriber sees nothing sent before it connected (ZMQ's
"slow joiner"), and a gap in ``seq`` tells it that messages were lost.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import zmq

from .curve import ClientCurve, ServerCurve
from .errors import BusError, BusMessageError
from .messages import encode_topic_message, parse_topic_message, validate_topic
from .sockets import bind_server, connect_client

__all__ = ["TopicPublisher", "TopicSubscriber", "StatusPublisher", "StatusSubscriber", "RateLimiter", "STAMP_FIELDS"]

log = logging.getLogger(__name__)

#: Fields the publisher adds to every payload (a payload may not carry them itself).
STAMP_FIELDS = ("t_wall_ns", "t_mono_ns", "seq")


class TopicPublisher:
    """A PUB socket bound to ``endpoint`` publishing ``[topic, json]`` messages under ``prefix``.

    Thread-safe. Raises :class:`~rig.bus.errors.InsecureEndpointError` for a
    non-loopback endpoint without ``curve``.
    """

    prefix = ""

    def __init__(self, endpoint: str, *, curve: ServerCurve | None = None) -> None:
        self._bound = bind_server(zmq.PUB, endpoint, curve)
        self.endpoint = self._bound.endpoint
        self._lock = threading.Lock()
        self._seq: dict[str, int] = {}
        self._closed = False

    def _publish(self, topic: str, payload: Mapping[str, Any]) -> dict[str, Any]:
        validate_topic(topic, self.prefix or None)
        if not isinstance(payload, Mapping):
            raise BusMessageError("payload", f"must be a mapping, not {type(payload).__name__}")
        clash = [k for k in STAMP_FIELDS if k in payload]
        if clash:
            raise BusMessageError(clash[0], "is added by the publisher; a payload may not set it")
        with self._lock:
            if self._closed:
                raise BusError("the publisher is closed")
            seq = self._seq.get(topic, 0)
            message = {**payload, "t_wall_ns": time.time_ns(), "t_mono_ns": time.monotonic_ns(), "seq": seq}
            frames = encode_topic_message(topic, message)  # raises before seq advances
            self._seq[topic] = seq + 1
            try:
                self._bound.socket.send_multipart(frames, zmq.NOBLOCK)
            except zmq.Again:  # PUB drops at its high-water mark rather than block; say so
                log.warning("dropped %s seq %d: subscribers are not keeping up", topic, seq)
        return message

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._bound.close()

    def __enter__(self) -> "TopicPublisher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StatusPublisher(TopicPublisher):
    """Publishes recorder and coordinator status on ``status.*`` topics."""

    prefix = "status."

    def publish(self, topic: str, payload: Mapping[str, Any]) -> dict[str, Any]:
        """Publish ``payload`` on ``topic`` (``status.mocap``…); returns the message as sent.

        Raises :class:`~rig.bus.errors.BusMessageError` for a topic outside ``status.``,
        a payload that is not JSON (NaN included: send ``None``) or one that sets a
        field of :data:`STAMP_FIELDS`.
        """
        return self._publish(topic, payload)


class TopicSubscriber:
    """A SUB socket connected to ``endpoint``, subscribed to the topic prefixes ``topics``."""

    def __init__(
        self, endpoint: str, topics: Iterable[str] = ("status.",), *, curve: ClientCurve | None = None
    ) -> None:
        topics = (topics,) if isinstance(topics, str) else tuple(topics)
        if not topics:
            raise ValueError("subscribe to at least one topic prefix")
        for t in topics:
            if not isinstance(t, str) or not t or not t.isascii():
                raise ValueError(f"topic prefix {t!r} must be non-empty ASCII")
        self.endpoint = endpoint
        self.topics = topics
        self._context = zmq.Context()
        self._socket: zmq.Socket | None = connect_client(self._context, zmq.SUB, endpoint, curve)
        for t in topics:
            self._socket.setsockopt(zmq.SUBSCRIBE, t.encode("ascii"))
        self._latest: dict[str, dict[str, Any]] = {}
        self.malformed = 0

    def receive(self, timeout: float | None = None) -> tuple[str, dict[str, Any]] | None:
        """The next ``(topic, payload)``, or ``None`` when nothing arrives within ``timeout`` s (``None``: wait)."""
        if self._socket is None:
            raise BusError("the subscriber is closed")
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while True:
            wait_ms = -1 if deadline is None else max(0, int((deadline - time.monotonic()) * 1000))
            if not self._socket.poll(wait_ms, zmq.POLLIN):
                return None
            frames = self._socket.recv_multipart()
            try:
                topic, payload = parse_topic_message(frames)
            except BusMessageError as exc:
                # One bad publisher must not blind the monitor: skip, count, go on.
                self.malformed += 1
                log.warning("skipped a malformed message from %s: %s", self.endpoint, exc)
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            self._latest[topic] = payload
            return topic, payload

    def drain(self) -> int:
        """Receive everything queued now (updating :meth:`latest`); returns how many."""
        n = 0
        while self.receive(timeout=0) is not None:
            n += 1
        return n

    def latest(self) -> dict[str, dict[str, Any]]:
        """The last payload received per topic (a copy)."""
        return dict(self._latest)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close(linger=0)
            self._socket = None
            self._context.term()

    def __enter__(self) -> "TopicSubscriber":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StatusSubscriber(TopicSubscriber):
    """Receives ``status.*`` messages (all of them unless ``topics`` narrows the prefixes)."""


class RateLimiter:
    """Lets an action through at most ``rate_hz`` times a second (status is published at 2–5 Hz).

    ``ready()`` is true when the next slot is due; slots keep a steady period and a
    caller that fell behind gets one slot, not a burst.
    """

    def __init__(self, rate_hz: float = 4.0, *, clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, not {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self._clock = clock
        self._next: float | None = None

    def ready(self) -> bool:
        now = self._clock()
        if self._next is not None and now < self._next:
            return False
        if self._next is None or now - self._next >= self.period:
            self._next = now + self.period
        else:
            self._next += self.period
        return True
