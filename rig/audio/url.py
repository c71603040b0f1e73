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
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from urllib.parse import parse_qsl, unquote, urlsplit

from rig.pulse.ltc import LTC_RATES  # the rates ltc_rate accepts

log = logging.getLogger(__name__)

__all__ = ["ACCEPTED_KEYS", "SCHEME", "AudioDeviceSpec", "AudioURLError", "parse_audio_url", "use_jack_server"]

SCHEME = "sounddevice"
ACCEPTED_KEYS = ("channels", "sync", "ltc", "ltc_rate", "rate", "blocksize", "hostapi", "latency", "jack_server")
_JACK_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
DEFAULT_SAMPLE_RATE = 48_000


class AudioURLError(ValueError):
    """An audio device URL that cannot be used; ``url`` and ``field`` say what and where."""

    def __init__(self, url: str, field: str, problem: str) -> None:
        self.url = url
        self.field = field
        self.problem = problem
        super().__init__(f"bad audio device URL {url!r}: {field}: {problem} (accepted keys: {', '.join(ACCEPTED_KEYS)})")


@dataclass(frozen=True)
class AudioDeviceSpec:
    """What to open: device (name, index or ``None`` for the default), 1-based channels, and stream settings."""

    device: str | int | None
    channels: tuple[int, ...] = (1,)
    sync_channel: int | None = None
    ltc_channel: int | None = None
    ltc_rate: str | None = None
    sample_rate: int = DEFAULT_SAMPLE_RATE
    blocksize: int = 0
    hostapi: str | None = None
    latency: str | float = "high"
    jack_server: str | None = None
    url: str = ""

    def __post_init__(self) -> None:
        url = self.url or repr(self)
        if not self.channels:
            raise AudioURLError(url, "channels", "at least one channel is needed")
        if any(c < 1 for c in self.channels):
            raise AudioURLError(url, "channels", f"channels are 1-based, got {list(self.channels)}")
        if len(set(self.channels)) != len(self.channels):
            raise AudioURLError(url, "channels", f"a channel is listed twice: {list(self.channels)}")
        if self.sync_channel is not None and self.sync_channel not in self.channels:
            raise AudioURLError(url, "sync", f"sync channel {self.sync_channel} is not among channels {list(self.channels)}")
        if self.ltc_channel is not None and self.ltc_channel not in self.channels:
            raise AudioURLError(url, "ltc", f"LTC channel {self.ltc_channel} is not among channels {list(self.channels)}")
        if self.ltc_channel is not None and self.ltc_channel == self.sync_channel:
            raise AudioURLError(url, "ltc", f"channel {self.ltc_channel} is the sync channel already; LTC needs its own")
        if self.ltc_rate is not None and self.ltc_rate not in LTC_RATES:
            raise AudioURLError(url, "ltc_rate", f"must be one of {', '.join(LTC_RATES)}, got {self.ltc_rate!r}")
        if self.ltc_rate is not None and self.ltc_channel is None:
            raise AudioURLError(url, "ltc_rate", "given without ltc= (which channel carries the LTC?)")
        if self.sample_rate <= 0:
            raise AudioURLError(url, "rate", f"must be a positive integer, got {self.sample_rate}")
        if self.blocksize < 0:
            raise AudioURLError(url, "blocksize", f"must be >= 0, got {self.blocksize}")
        if isinstance(self.latency, str) and self.latency not in ("high", "low"):
            raise AudioURLError(url, "latency", f"must be 'high', 'low' or seconds, got {self.latency!r}")
        if not isinstance(self.latency, str) and not self.latency > 0:
            raise AudioURLError(url, "latency", f"seconds must be > 0, got {self.latency!r}")
        if self.jack_server is not None:
            if "jack" not in (self.hostapi or "").lower():
                raise AudioURLError(url, "jack_server", "given without hostapi=JACK (only PortAudio's JACK host API has servers)")
            if not _JACK_NAME.fullmatch(self.jack_server):
                raise AudioURLError(url, "jack_server", f"{self.jack_server!r} is not a JACK server name (letters, digits, _ . -)")

    @property
    def stream_channels(self) -> int:
        """How many inputs the stream opens: up to the highest requested channel."""
        return max(self.channels)

    @property
    def sync_column(self) -> int | None:
        """0-based column of the sync channel in the captured blocks and the file (or ``None``)."""
        return None if self.sync_channel is None else self.channels.index(self.sync_channel)

    @property
    def ltc_column(self) -> int | None:
        """0-based column of the LTC channel in the captured blocks and the file (or ``None``)."""
        return None if self.ltc_channel is None else self.channels.index(self.ltc_channel)


def _parse_int(url: str, key: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise AudioURLError(url, key, f"expected an integer, got {value!r}") from None


def _parse_channels(url: str, value: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in value.split(","):
        part = part.strip()
        if not part:
            raise AudioURLError(url, "channels", f"empty entry in {value!r}")
        lo, sep, hi = part.partition("-")
        if sep:
            a, b = _parse_int(url, "channels", lo), _parse_int(url, "channels", hi)
            if b < a:
                raise AudioURLError(url, "channels", f"range {part!r} runs backwards")
            out.extend(range(a, b + 1))
        else:
            out.append(_parse_int(url, "channels", part))
    return tuple(out)


def parse_audio_url(url: str) -> AudioDeviceSpec:
    """Parse ``sounddevice://DEVICE?channels=...&sync=...&ltc=...&ltc_rate=...&rate=...&blocksize=...&hostapi=...&latency=...``.

    Raises :class:`AudioURLError` (a :class:`ValueError`) for another scheme, an unknown or
    repeated key, or a value that does not parse or fit (see the module docstring).
    """
    if not isinstance(url, str):
        raise TypeError(f"an audio device URL is a str, got {type(url).__name__}")
    parts = urlsplit(url)
    if parts.scheme != SCHEME:
        raise AudioURLError(url, "scheme", f"expected '{SCHEME}://', got {parts.scheme + '://' if parts.scheme else 'none'}")
    if parts.fragment:
        raise AudioURLError(url, "fragment", f"'#{parts.fragment}' is not allowed")
    # netloc + path: device names may hold '/' or ':' (e.g. 'hw:1,0'), so keep both verbatim
    raw = unquote(parts.netloc + parts.path).strip()
    device: str | int | None = None if raw == "" else (int(raw) if raw.isdigit() else raw)
    try:
        items = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise AudioURLError(url, "query", f"cannot parse {parts.query!r} as key=value pairs") from None
    fields: dict[str, object] = {}
    seen: set[str] = set()
    for key, value in items:
        if key not in ACCEPTED_KEYS:
            raise AudioURLError(url, key, "unknown key")
        if key in seen:
            raise AudioURLError(url, key, "given more than once")
        seen.add(key)
        if value == "":
            raise AudioURLError(url, key, "empty value")
        if key == "channels":
            fields["channels"] = _parse_channels(url, value)
        elif key == "sync":
            fields["sync_channel"] = _parse_int(url, key, value)
        elif key == "ltc":
            fields["ltc_channel"] = _parse_int(url, key, value)
        elif key == "ltc_rate":
            fields["ltc_rate"] = value.strip().lower()
        elif key == "rate":
            try:
                rate = float(value)
            except ValueError:
                raise AudioURLError(url, key, f"expected an integer number of Hz, got {value!r}") from None
            if rate != int(rate):
                raise AudioURLError(url, key, f"expected an integer number of Hz, got {value!r}")
            fields["sample_rate"] = int(rate)
        elif key == "blocksize":
            fields["blocksize"] = _parse_int(url, key, value)
        elif key == "hostapi":
            fields["hostapi"] = value
        elif key == "jack_server":
            fields["jack_server"] = value
        elif key == "latency":
            if value in ("high", "low"):
                fields["latency"] = value
            else:
                try:
                    fields["latency"] = float(value)
                except ValueError:
                    raise AudioURLError(url, key, f"must be 'high', 'low' or seconds, got {value!r}") from None
    spec = AudioDeviceSpec(device=device, url=url, **fields)  # type: ignore[arg-type]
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
