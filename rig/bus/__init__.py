"""The rig's message bus (ZMQ): control by request/reply, status by PUB, take hand-off.

Floor 2: imports only pyzmq, numpy, the standard library and floor-1 rooms. Every
endpoint binds to loopback by default; binding anything else needs CURVE keys
(:mod:`rig.bus.curve`) and is refused otherwise with :class:`InsecureEndpointError`::

    >>> from rig.bus import ControlServer, ControlClient, Endpoints
    >>> ep = Endpoints()                     # tcp://127.0.0.1:5700 / 5701 / 5702
    >>> with ControlServer(ep.control, {"status": lambda: {"state": "idle"}}):   # doctest: +SKIP
    ...     ControlClient(ep.control).request("status")
    {'ok': True, 'state': 'idle'}

Modules, by role: :mod:`~rig.bus.endpoints` (where), :mod:`~rig.bus.curve` (keys and
authentication), :mod:`~rig.bus.messages` (the schema), :mod:`~rig.bus.control`
(request/reply), :mod:`~rig.bus.status` (PUB/SUB status), :mod:`~rig.bus.handoff`
(``take.ready`` and the spool), :mod:`~rig.bus.errors`.
"""

from .control import ControlClient, ControlServer
from .curve import ClientCurve, KeyPair, ServerCurve, generate_keypair, load_keypair, load_public_key, save_keypair
from .endpoints import Endpoints, check_bind, is_loopback
from .errors import BusError, BusMessageError, BusTimeout, CurveKeyError, InsecureEndpointError
from .handoff import HandoffPublisher, HandoffSubscriber, Spool, SpoolError
from .messages import (
    CONTROL_COMMANDS,
    STATUS_AUDIO,
    STATUS_COORDINATOR,
    STATUS_MOCAP,
    STATUS_PULSE,
    STATUS_TOPICS,
    TAKE_READY,
)
from .status import RateLimiter, StatusPublisher, StatusSubscriber

__all__ = [
    "ControlClient",
    "ControlServer",
    "ClientCurve",
    "KeyPair",
    "ServerCurve",
    "generate_keypair",
    "load_keypair",
    "load_public_key",
    "save_keypair",
    "Endpoints",
    "check_bind",
    "is_loopback",
    "BusError",
    "BusMessageError",
    "BusTimeout",
    "CurveKeyError",
    "InsecureEndpointError",
    "HandoffPublisher",
    "HandoffSubscriber",
    "Spool",
    "SpoolError",
    "CONTROL_COMMANDS",
    "STATUS_AUDIO",
    "STATUS_COORDINATOR",
    "STATUS_MOCAP",
    "STATUS_PULSE",
    "STATUS_TOPICS",
    "TAKE_READY",
    "RateLimiter",
    "StatusPublisher",
    "StatusSubscriber",
]
