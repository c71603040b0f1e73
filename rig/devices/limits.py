"""The ranges a rig's rates and audio inputs may take, wherever a rate or a channel is checked, and the default rate.

``rig.toml``'s loader (:mod:`rig.coordinator.config`) holds ``[rates]`` to these, the device URLs
(:mod:`rig.devices.url`) their rates and channels, and a take's manifest (:mod:`rig.take.manifest`)
is checked against the same ranges when it is read.
"""

from __future__ import annotations

__all__ = [
    "MAX_FPS",
    "MIN_SAMPLE_RATE",
    "MAX_SAMPLE_RATE",
    "DEFAULT_SAMPLE_RATE",
    "MAX_PULSE_DIVIDER",
    "MAX_AUDIO_CHANNEL",
]

#: Motive's cameras run up to 1,000 fps (Prime 13: 240, Slim 3U 120; the highest any OptiTrack
#: camera streams is near 1,000).
MAX_FPS = 1000.0
#: Audio interfaces run at 8 to 768 kHz.
MIN_SAMPLE_RATE, MAX_SAMPLE_RATE = 8_000, 768_000
#: The sample rate an audio device opens at, and a take's, when nothing names another.
DEFAULT_SAMPLE_RATE = 48_000
#: One genlock pulse per frame to one per thousand.
MAX_PULSE_DIVIDER = 1000
#: Audio interfaces have at most a few hundred inputs (MADI: 64 per link, Dante cards 256); channels are 1-based.
MAX_AUDIO_CHANNEL = 256
