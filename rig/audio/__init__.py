"""Floor-2 audio capture: device URLs, a sounddevice stream, RF64 + per-block timing log.

Use::

    from rig.audio import AudioCapture, parse_audio_url, read_block_log

    spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000")
    with AudioCapture(spec) as cap:          # streams (monitoring) from here on
        cap.start_recording(take_dir / "audio")
        ...
        cap.stop_recording()
    blocks = read_block_log(take_dir / "audio" / "blocks.rec")

Imports rig.store, numpy and sounddevice only (ARCHITECTURE floors; never rig.sim).
"""

from rig.audio.capture import (
    AUDIO_FILE_NAME,
    BLOCK_DTYPE,
    BLOCK_LOG_KIND,
    BLOCK_LOG_NAME,
    BLOCK_STRUCT,
    INPUT_OVERFLOW,
    AudioCapture,
    AudioCaptureError,
    AudioDeviceNotFoundError,
    AudioStatus,
    BlockLogError,
    RecordingSummary,
    read_block_log,
    resolve_device,
)
from rig.audio.url import ACCEPTED_KEYS, AudioDeviceSpec, AudioURLError, parse_audio_url

__all__ = [
    "ACCEPTED_KEYS",
    "AUDIO_FILE_NAME",
    "BLOCK_DTYPE",
    "BLOCK_LOG_KIND",
    "BLOCK_LOG_NAME",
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
]
