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

from .mocap import MocapRecorder, MocapWriter, describe_write_error, finalize_motion

__all__ = ["MocapRecorder", "MocapWriter", "describe_write_error", "finalize_motion"]
