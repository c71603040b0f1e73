"""The recorder processes (floor 3): mocap, audio and pulse, one process each.

``rig.recorders.mocap``: :class:`MocapRecorder` (a thread over a NatNet client that streams
while idle and writes raw datagrams inside takes), :class:`MocapWriter` and
:func:`finalize_motion` (raw datagrams -> ``motion.npz``).
``rig.recorders.audio``: :class:`~rig.recorders.audio.AudioRecorder` (takes and dBFS levels
over an :class:`rig.audio.AudioCapture`; imported from there, so that the other recorders
never load PortAudio).
``rig.recorders.pulse``: :class:`~rig.recorders.pulse.PulseRecorder` (the serial pulse box).
``rig.recorders.process``: ``python -m rig.recorders.process --kind mocap|audio|pulse ...``,
one recorder behind a ZMQ control server and a 4 Hz status publisher.

All three share one failure contract: a write error stops the take's writing (files closed,
readable up to the last complete record), never the streaming; ``status()["state"]`` is
``"failed"`` with ``error`` naming the file and errno, and ``stop_take()`` returns the summary
with that ``error``.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["MocapRecorder", "MocapWriter", "describe_write_error", "finalize_motion"]


def __getattr__(name: str) -> Any:
    # Loaded when first used, not with the package: ``python -m rig.recorders.process`` imports
    # this package first, and an audio or pulse recorder restarted after a crash should not
    # spend its first tenth of a second loading the NatNet decoder it never uses.
    if name in __all__:
        return getattr(importlib.import_module(".mocap", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
