"""The NatNet protocol of OptiTrack Motive: messages, codec and client.

Decode what Motive sends, encode what a (simulated) Motive sends, and talk to
a server over real sockets::

    >>> from rig.natnet import decode, encode, Version
    >>> info = decode(open("serverinfo.bin", "rb").read())        # doctest: +SKIP
    >>> frame = decode(datagram, version=info.natnet_version)     # doctest: +SKIP

    >>> from rig.natnet.client import NatNetClient                # doctest: +SKIP
    >>> with NatNetClient("127.0.0.1", multicast=False) as client:
    ...     for packet in client.datagrams():
    ...         ...

The message classes are in :mod:`rig.natnet.messages` (ids and flags, model
definitions, handshake and commands) and :mod:`rig.natnet.frames` (the frame of
data); all of them are importable from here. The layouts of every bitstream
version 2.5 … 4.2 (and later, read with the 4.2 layout) are in
:mod:`rig.natnet.layout`; the wire facts and their sources are in
``../shared/reference/natnet-protocol.md``.
"""

from . import frames, messages
from .decode import Message, decode, decode_header, frame_number_of, frame_params_of, frame_suffix_of
from .encode import encode
from .errors import NatNetDecodeError, NatNetEncodeError, NatNetError, NatNetTimeout
from .frames import *  # noqa: F401,F403  (the frame classes are the package's API)
from .messages import *  # noqa: F401,F403  (the message classes are the package's API)
from .version import LATEST, SUPPORTED, Version

__all__ = [
    "decode",
    "decode_header",
    "encode",
    "frame_number_of",
    "frame_params_of",
    "frame_suffix_of",
    "NatNetDecodeError",
    "NatNetEncodeError",
    "NatNetError",
    "NatNetTimeout",
    "Version",
    "LATEST",
    "SUPPORTED",
    "Message",
    *messages.__all__,
    *frames.__all__,
]
