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

Keys (all optional):

``channels``
    1-based device input channels to record, in file order: ``1,2,4`` or ranges ``1-3``.
    Default ``1``. The stream opens ``max(channels)`` inputs and keeps the listed ones.
``sync``
    1-based device channel carrying the genlock reference pulse; must be one of ``channels``.
``ltc``
    1-based device channel carrying SMPTE linear timecode (LTC) from the sync generator;
    must be one of ``channels`` and not the ``sync`` channel. Finalize decodes it
    (:mod:`rig.pulse.ltc`, libltc).
``ltc_rate``
    The LTC's frame rate: ``30``, ``25``, ``24`` or ``29.97df`` (drop-frame); only with
    ``ltc``. Without it the rate is detected from the decoded frames.
``rate``
    Sample rate in Hz (integer), default 48000.
``blocksize``
    Frames per callback; ``0`` (default) lets PortAudio choose ("most robust").
``hostapi``
    Host API name or a case-insensitive part of it (``JACK``, ``ALSA``, ``ASIO``, ``WASAPI``).
``latency``
    ``high`` (default), ``low`` or seconds (``0.1``).
``jack_server``
    The JACK server PortAudio's JACK host API connects to (``jackd -n NAME``); only with
    ``hostapi=JACK``. Without it, ``$JACK_DEFAULT_SERVER``, else the server named ``default``.
    PortAudio reads the name once, when it initialises, so the recorder sets it before that
    (:func:`use_jack_server`).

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
