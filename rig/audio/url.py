"""Audio device URLs, pyserial style: ``sounddevice://DEVICE?key=value&...``.

One string names the input device and how to open it, so a recorder's configuration is a
URL (ARCHITECTURE principle 5)::

    >>> spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&hostapi=JACK")
    >>> spec.device, spec.channels, spec.sync_channel, spec.sample_rate, spec.hostapi
    ('OctaMic', (1, 2, 3), 3, 48000, 'JACK')
    >>> spec.sync_column                     # 0-based column of the sync channel in the recording
    2
    >>> parse_audio_url("sounddevice://Fireface%20UFX?channels=3-4").channels
    (3, 4)
    >>> parse_audio_url("sounddevice://?channels=1,2").device is None    # the default input device
    True
    >>> spec = parse_audio_url("sounddevice://OctaMic?channels=1-4&sync=4&ltc=3&ltc_rate=29.97df")
    >>> spec.ltc_channel, spec.ltc_column, spec.ltc_rate      # LTC from the sync generator on input 3
    (3, 2, '29.97df')

The keys, their defaults and rules are :class:`rig.devices.url.AudioDeviceSpec`'s (the one home of
device URLs); ``jack_server=`` names the JACK server, which PortAudio reads once when it
initialises, so the recorder sets it before that (:func:`use_jack_server`).

The device is the URL's host and path, percent-decoded (``%20`` for spaces); all-digit
device names are PortAudio device indices. Errors raise :class:`AudioURLError`, which names
the URL, the offending field and the accepted keys.

The URL itself is parsed and checked in :mod:`rig.devices.url` (:class:`AudioDeviceSpec`, the
one device-URL module); this module is its audio face, and sets up PortAudio for a URL
(:func:`use_jack_server`).
"""

from __future__ import annotations

import logging

from rig.devices.url import AUDIO_KEYS, AudioDeviceSpec, DeviceURLError

log = logging.getLogger(__name__)

__all__ = ["ACCEPTED_KEYS", "SCHEME", "AudioDeviceSpec", "AudioURLError", "parse_audio_url", "use_jack_server"]

SCHEME = "sounddevice"
ACCEPTED_KEYS = AUDIO_KEYS
#: An audio device URL that cannot be used (the one device-URL error class).
AudioURLError = DeviceURLError


def parse_audio_url(url: str) -> AudioDeviceSpec:
    """Parse ``sounddevice://DEVICE?channels=...&sync=...&rate=...&hostapi=...`` (every key: the module docstring).

    Raises :class:`AudioURLError` (a :class:`ValueError`) for another scheme, an unknown or
    repeated key, or a value that does not parse or fit (see the module docstring).
    """
    spec = AudioDeviceSpec.parse(url)
    log.debug("parsed %s -> %s", url, spec)
    return spec


def use_jack_server(name: str) -> None:
    """Make PortAudio's JACK host API connect to the JACK server ``name`` from now on.

    PortAudio reads ``JACK_DEFAULT_SERVER`` when it initialises (on ``import sounddevice``):
    this sets it, and re-initialises PortAudio if sounddevice is imported already.
    """
    import os
    import sys

    if os.environ.get("JACK_DEFAULT_SERVER") == name:
        return
    os.environ["JACK_DEFAULT_SERVER"] = name
    sd = sys.modules.get("sounddevice")
    if sd is not None:
        sd._terminate()
        sd._initialize()
    log.info("PortAudio's JACK host API connects to JACK server %r", name)
