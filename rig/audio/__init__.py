"""Floor-2 audio capture: device URLs, a sounddevice stream, RF64 + per-block timing log.

Use::

    from rig.audio import AudioCapture, parse_audio_url, read_block_log

    spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000")
    with AudioCapture(spec) as cap:          # streams (monitoring) from here on
        cap.start_recording(take_dir / "audio")
        ...
        cap.stop_recording()
    blocks = read_block_log(take_dir / "audio" / "blocks.rec")

Imports rig.store, numpy and sounddevice only (ARCHITECTURE floors; never rig.sim). The
stream half (:mod:`rig.audio.capture`, which imports sounddevice and so starts PortAudio) is
imported on first use of one of its names: a process that only reads takes (finalize, the
coordinator) never starts PortAudio.
"""

from rig.audio.blocklog import (
    BLOCK_DTYPE,
    BLOCK_LOG_KIND,
    BLOCK_STRUCT,
    INPUT_OVERFLOW,
    BlockLogError,
    read_block_log,
)
from rig.audio.url import ACCEPTED_KEYS, AudioDeviceSpec, AudioURLError, parse_audio_url, use_jack_server

__all__ = [
    "ACCEPTED_KEYS",
    "BLOCK_DTYPE",
    "BLOCK_LOG_KIND",
    "BLOCK_STRUCT",
    "INPUT_OVERFLOW",
    "AudioCapture",
    "AudioCaptureError",
    "AudioDeviceNotFoundError",
    "AudioDeviceSpec",
    "AudioStatus",
    "AudioURLError",
    "BlockLogError",
    "RecordingSummary",
    "parse_audio_url",
    "read_block_log",
    "resolve_device",
    "use_jack_server",
]


_CAPTURE = (
    "AudioCapture",
    "AudioCaptureError",
    "AudioDeviceNotFoundError",
    "AudioStatus",
    "RecordingSummary",
    "resolve_device",
)


def __getattr__(name: str):
    if name in _CAPTURE:
        from rig.audio import capture

        return getattr(capture, name)
    raise AttributeError(f"module 'rig.audio' has no attribute {name!r}")
