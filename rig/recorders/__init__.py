"""The recorder processes (floor 3): mocap now; audio and pulse follow.

``rig.recorders.mocap``: :class:`MocapRecorder` (a thread over a NatNet client that streams
while idle and writes raw datagrams inside takes), :class:`MocapWriter` and
:func:`finalize_motion` (raw datagrams -> ``motion.npz``).
"""

from .mocap import MocapRecorder, MocapWriter, finalize_motion

__all__ = ["MocapRecorder", "MocapWriter", "finalize_motion"]
