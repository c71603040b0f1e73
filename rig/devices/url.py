"""Device URLs, pyserial style: one string names a device and how to open it.

Like pyserial's ``serial_for_url('loop://')``, a device is named by a URL and the same
recorder code runs on a real device or a simulated one. One spec class per scheme parses and
validates its URL (``Spec.parse(url)``), and :func:`parse_device_url` dispatches on the scheme::

    >>> parse_device_url("natnet://10.0.0.5?command_port=1510&multicast=1&local=10.0.0.9")
    NatNetSpec(server='10.0.0.5', command_port=1510, data_port=None, multicast=True, local='10.0.0.9')
    >>> spec = parse_device_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&hostapi=JACK")
    >>> spec.device, spec.channels, spec.sync_channel, spec.sample_rate, spec.hostapi
    ('OctaMic', (1, 2, 3), 3, 48000, 'JACK')
    >>> parse_device_url("serial:///dev/ttyACM0?baudrate=9600")
    SerialSpec(path='/dev/ttyACM0', baudrate=9600)
    >>> parse_device_url("sim://")
    SimSpec()
    >>> parse_device_url("natnet://h?command_port=0")
    Traceback (most recent call last):
    ...
    rig.devices.url.DeviceURLError: command_port='0' in 'natnet://h?command_port=0' is not a UDP port (1 to 65535)

Schemes and their device kinds (:data:`SCHEME_KINDS`):

``natnet://HOST?command_port=N&data_port=N&multicast=0|1&local=IP`` (:class:`NatNetSpec`)
    Motive's NatNet server (mocap); ``iface=`` is a synonym of ``local=``, the address of this
    host's interface toward Motive. ``natnet://HOST:PORT`` gives the command port too.
``sounddevice://DEVICE?channels=...&sync=...&hostapi=...`` (:class:`AudioDeviceSpec`)
    A PortAudio input device (audio); the keys are below.
``serial:///dev/ttyACM0?baudrate=N`` (:class:`SerialSpec`)
    The serial pulse box (pulse); a bare device path or any of pyserial's own URLs
    (``loop://``, ``socket://host:port``, ``rfc2217://…``) names it too.
``sim://`` (:class:`SimSpec`)
    A simulated device: its kind comes from the device's role, its options from ``[sim]``.

Keys of a ``sounddevice://`` URL (all optional):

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

The device is the URL's host and path, percent-decoded (``%20`` for spaces); all-digit
device names are PortAudio device indices::

    >>> AudioDeviceSpec.parse("sounddevice://Fireface%20UFX?channels=3-4").channels
    (3, 4)
    >>> AudioDeviceSpec.parse("sounddevice://?channels=1,2").device is None    # the default input device
    True
    >>> spec = AudioDeviceSpec.parse("sounddevice://OctaMic?channels=1-4&sync=4&ltc=3&ltc_rate=29.97df")
    >>> spec.sync_column, spec.ltc_channel, spec.ltc_column, spec.ltc_rate
    (3, 3, 2, '29.97df')

``parse`` holds a URL to what the device needs to open; ``check`` (what the configuration
loader applies when ``rig.toml`` loads) holds it to the ranges a lab rig has too: ports,
interface addresses, host names, audio channels and block sizes, baud rates.
:func:`device_kind` is that check for one configured device, with its role and kind.

Every error is a :class:`DeviceURLError` (a :class:`ValueError`) that names the URL and the
field, and says what is wrong.
"""

from __future__ import annotations

import ipaddress
import re
import urllib.parse
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, parse_qsl, urlsplit

from rig.devices.limits import DEFAULT_SAMPLE_RATE, MAX_AUDIO_CHANNEL, MAX_SAMPLE_RATE, MIN_SAMPLE_RATE

from rig.devices.errors import DeviceError

__all__ = [
    "DeviceURLError",
    "DeviceKindError",
    "AUDIO_KEYS",
    "LTC_RATES",
    "JACK_SERVER_NAME",
    "MAX_AUDIO_BLOCKSIZE",
    "MAX_AUDIO_LATENCY_S",
    "KINDS",
    "SCHEME_KINDS",
    "SCHEMES",
    "NATNET_KEYS",
    "SERIAL_KEYS",
    "MIN_BAUDRATE",
    "MAX_BAUDRATE",
    "NatNetSpec",
    "AudioDeviceSpec",
    "SerialSpec",
    "SimSpec",
    "DeviceSpec",
    "parse_device_url",
    "device_kind",
    "implied_kind",
    "device_path",
    "is_loopback_host",
]

#: The device kinds, one recorder each.
KINDS = ("mocap", "audio", "pulse")
#: Device URL scheme -> device kind (``sim`` takes the kind from the role or an explicit kind).
SCHEME_KINDS = {"natnet": "mocap", "sounddevice": "audio", "serial": "pulse"}
SCHEMES = (*SCHEME_KINDS, "sim")
NATNET_KEYS = ("command_port", "data_port", "multicast", "local")
SERIAL_KEYS = ("baudrate",)
#: The baud rates a serial device may be opened at (the slowest UARTs to USB CDC's fastest).
MIN_BAUDRATE, MAX_BAUDRATE = 50, 4_000_000

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


class DeviceURLError(DeviceError, ValueError):
    """A device URL that cannot be used: ``url`` is the URL, ``field`` the part or key at fault.

    The message (``str()``) names the URL and says what is wrong, in words for the operator;
    ``problem`` is what is wrong with the field alone (the message, where no shorter form exists).
    """

    def __init__(self, url: str, field: str, message: str, problem: str | None = None) -> None:
        self.url = url
        self.field = field
        self.problem = message if problem is None else problem
        super().__init__(message)


class DeviceKindError(DeviceURLError):
    """A device kind, stated beside a URL, that the URL contradicts (``field`` is ``"kind"``)."""


# --------------------------------------------------------------------------- sounddevice://

#: The keys of a ``sounddevice://`` URL.
AUDIO_KEYS = ("channels", "sync", "ltc", "ltc_rate", "rate", "blocksize", "hostapi", "latency", "jack_server")
#: The LTC frame rates an audio channel may carry (``ltc_rate=``): 24, 25 and 30 fps, 29.97 drop-frame.
LTC_RATES = ("24", "25", "29.97df", "30")
#: What ``jackd -n NAME`` takes as a server name.
JACK_SERVER_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
#: The most frames per callback a configuration may ask for (0: PortAudio chooses).
MAX_AUDIO_BLOCKSIZE = 65_536
#: The longest stream latency a configuration may ask for, in seconds.
MAX_AUDIO_LATENCY_S = 10.0


def _audio_error(url: str, field: str, problem: str) -> DeviceURLError:
    message = f"bad audio device URL {url!r}: {field}: {problem} (accepted keys: {', '.join(AUDIO_KEYS)})"
    return DeviceURLError(url, field, message, problem)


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
        self._check_channels(url)
        if self.ltc_rate is not None and self.ltc_rate not in LTC_RATES:
            raise _audio_error(url, "ltc_rate", f"must be one of {', '.join(LTC_RATES)}, got {self.ltc_rate!r}")
        if self.ltc_rate is not None and self.ltc_channel is None:
            raise _audio_error(url, "ltc_rate", "given without ltc= (which channel carries the LTC?)")
        if self.sample_rate <= 0:
            raise _audio_error(url, "rate", f"must be a positive integer, got {self.sample_rate}")
        if self.blocksize < 0:
            raise _audio_error(url, "blocksize", f"must be >= 0, got {self.blocksize}")
        if isinstance(self.latency, str) and self.latency not in ("high", "low"):
            raise _audio_error(url, "latency", f"must be 'high', 'low' or seconds, got {self.latency!r}")
        if not isinstance(self.latency, str) and not self.latency > 0:
            raise _audio_error(url, "latency", f"seconds must be > 0, got {self.latency!r}")
        if self.jack_server is not None:
            if "jack" not in (self.hostapi or "").lower():
                raise _audio_error(
                    url, "jack_server", "given without hostapi=JACK (only PortAudio's JACK host API has servers)"
                )
            if not JACK_SERVER_NAME.fullmatch(self.jack_server):
                raise _audio_error(
                    url, "jack_server", f"{self.jack_server!r} is not a JACK server name (letters, digits, _ . -)"
                )

    def _check_channels(self, url: str) -> None:
        channels = list(self.channels)
        if not self.channels:
            raise _audio_error(url, "channels", "at least one channel is needed")
        if any(c < 1 for c in self.channels):
            raise _audio_error(url, "channels", f"channels are 1-based, got {channels}")
        if len(set(self.channels)) != len(self.channels):
            raise _audio_error(url, "channels", f"a channel is listed twice: {channels}")
        if self.sync_channel is not None and self.sync_channel not in self.channels:
            raise _audio_error(url, "sync", f"sync channel {self.sync_channel} is not among channels {channels}")
        if self.ltc_channel is not None and self.ltc_channel not in self.channels:
            raise _audio_error(url, "ltc", f"LTC channel {self.ltc_channel} is not among channels {channels}")
        if self.ltc_channel is not None and self.ltc_channel == self.sync_channel:
            raise _audio_error(url, "ltc", f"channel {self.ltc_channel} is the sync channel already; LTC needs its own")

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

    @classmethod
    def parse(cls, url: str) -> AudioDeviceSpec:
        """``sounddevice://DEVICE?channels=...&sync=...&ltc=...&ltc_rate=...&rate=...&blocksize=...&hostapi=...``.

        Raises :class:`DeviceURLError` for another scheme, an unknown or repeated key, or a
        value that does not parse or fit (see the module docstring).
        """
        if not isinstance(url, str):
            raise TypeError(f"an audio device URL is a str, got {type(url).__name__}")
        parts = urlsplit(url)
        if parts.scheme != "sounddevice":
            shown = parts.scheme + "://" if parts.scheme else "none"
            raise _audio_error(url, "scheme", f"expected 'sounddevice://', got {shown}")
        if parts.fragment:
            raise _audio_error(url, "fragment", f"'#{parts.fragment}' is not allowed")
        # netloc + path: device names may hold '/' or ':' (e.g. 'hw:1,0'), so keep both verbatim
        raw = urllib.parse.unquote(parts.netloc + parts.path).strip()
        device: str | int | None = None if raw == "" else (int(raw) if raw.isdigit() else raw)
        try:
            items = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
        except ValueError:
            raise _audio_error(url, "query", f"cannot parse {parts.query!r} as key=value pairs") from None
        fields: dict[str, object] = {}
        seen: set[str] = set()
        for key, value in items:
            if key not in AUDIO_KEYS:
                raise _audio_error(url, key, "unknown key")
            if key in seen:
                raise _audio_error(url, key, "given more than once")
            seen.add(key)
            if value == "":
                raise _audio_error(url, key, "empty value")
            name, parsed = _audio_field(url, key, value)
            fields[name] = parsed
        return cls(device=device, url=url, **fields)  # type: ignore[arg-type]

    @classmethod
    def check(cls, url: str, *, sample_rate: int | None = None) -> AudioDeviceSpec:
        """:meth:`parse`, with channels, rate, block size and latency in a lab's ranges.

        ``sample_rate``: the rig's; a URL that sets ``rate=`` must open the device at it.
        """
        _check_channel_numbers(url)
        spec = cls.parse(url)
        given_rate = any(k == "rate" for k, _ in parse_qsl(urlsplit(url).query))
        if given_rate and not MIN_SAMPLE_RATE <= spec.sample_rate <= MAX_SAMPLE_RATE:
            message = f"{url!r}: rate={spec.sample_rate} is not {MIN_SAMPLE_RATE} to {MAX_SAMPLE_RATE} Hz"
            raise DeviceURLError(url, "rate", message)
        if spec.blocksize > MAX_AUDIO_BLOCKSIZE:
            message = f"{url!r}: blocksize={spec.blocksize} is more than {MAX_AUDIO_BLOCKSIZE} frames"
            raise DeviceURLError(url, "blocksize", message + " (0 lets PortAudio choose)")
        if not isinstance(spec.latency, str) and not spec.latency <= MAX_AUDIO_LATENCY_S:
            message = f"{url!r}: latency={spec.latency!r} is more than {MAX_AUDIO_LATENCY_S:g} s"
            raise DeviceURLError(
                url, "latency", message + " (or not a number; 'high' and 'low' are PortAudio's defaults)"
            )
        # The genlock ratio is built from the rig's sample rate: a device opened at another rate breaks it.
        if given_rate and sample_rate is not None and spec.sample_rate != sample_rate:
            message = f"{url!r} opens the device at {spec.sample_rate} Hz but rates.sample_rate is {sample_rate}"
            raise DeviceURLError(url, "rate", message)
        return spec


def _audio_int(url: str, key: str, value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise _audio_error(url, key, f"expected an integer, got {value!r}") from None


def _audio_channels(url: str, value: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in value.split(","):
        part = part.strip()
        if not part:
            raise _audio_error(url, "channels", f"empty entry in {value!r}")
        lo, sep, hi = part.partition("-")
        if sep:
            a, b = _audio_int(url, "channels", lo), _audio_int(url, "channels", hi)
            if b < a:
                raise _audio_error(url, "channels", f"range {part!r} runs backwards")
            out.extend(range(a, b + 1))
        else:
            out.append(_audio_int(url, "channels", part))
    return tuple(out)


_AUDIO_INT_FIELDS = {"sync": "sync_channel", "ltc": "ltc_channel", "blocksize": "blocksize"}


def _audio_field(url: str, key: str, value: str) -> tuple[str, object]:
    """(the :class:`AudioDeviceSpec` field, its value) for one ``key=value`` of a ``sounddevice://`` URL."""
    if key == "channels":
        return "channels", _audio_channels(url, value)
    if key in _AUDIO_INT_FIELDS:
        return _AUDIO_INT_FIELDS[key], _audio_int(url, key, value)
    if key == "ltc_rate":
        return "ltc_rate", value.strip().lower()
    if key == "rate":
        try:
            rate = float(value)
        except ValueError:
            raise _audio_error(url, key, f"expected an integer number of Hz, got {value!r}") from None
        if rate != int(rate):
            raise _audio_error(url, key, f"expected an integer number of Hz, got {value!r}")
        return "sample_rate", int(rate)
    if key == "latency":
        if value in ("high", "low"):
            return "latency", value
        try:
            return "latency", float(value)
        except ValueError:
            raise _audio_error(url, key, f"must be 'high', 'low' or seconds, got {value!r}") from None
    return key, value  # hostapi, jack_server: names, checked by the spec


def _check_channel_numbers(url: str) -> None:
    """Channel numbers within 1 to :data:`MAX_AUDIO_CHANNEL`, before parsing expands a range like 1-99999999999."""
    try:
        query = parse_qsl(urlsplit(url).query, keep_blank_values=True)
    except ValueError:
        return  # parse says what is wrong with the query
    for name, value in query:
        if name not in ("channels", "sync", "ltc"):
            continue
        for number in re.findall(r"\d+", value):
            if len(number) > 3 or not 1 <= int(number) <= MAX_AUDIO_CHANNEL:
                raise DeviceURLError(
                    url,
                    name,
                    f"{url!r}: {name}: channel {number} is out of range: "
                    f"device inputs are numbered from 1 to at most {MAX_AUDIO_CHANNEL}",
                )


# --------------------------------------------------------------------------- natnet://


def _split(url: str) -> urllib.parse.SplitResult:
    try:
        return urlsplit(url)
    except ValueError as exc:  # a bracket left open
        raise DeviceURLError(url, "url", str(exc)) from None


def _port(url: str, parts: urllib.parse.SplitResult) -> int | None:
    try:
        return parts.port
    except ValueError as exc:  # a port that is no number, or out of range
        raise DeviceURLError(url, "port", str(exc)) from None


@dataclass(frozen=True)
class NatNetSpec:
    """A NatNet server: its host, and the client's options (``None``: the client's default)."""

    server: str
    command_port: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    local: str | None = None

    @classmethod
    def parse(cls, url: str) -> NatNetSpec:
        """``natnet://HOST?command_port=N&multicast=0|1&local=IP&data_port=N`` (last value of a key wins)."""
        parts = _split(url)
        if parts.scheme != "natnet":
            raise DeviceURLError(url, "scheme", f"{url!r} is not a natnet:// URL")
        if not parts.hostname:
            raise DeviceURLError(
                url,
                "host",
                f"{url!r} names no host: natnet://HOST (Motive's address, e.g. natnet://127.0.0.1)",
            )
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        ports: dict[str, int] = {}
        for key in ("command_port", "data_port"):
            if key in query:
                value = query.pop(key)
                if not value.isdigit() or not 0 < int(value) < 65536:
                    raise DeviceURLError(url, key, f"{key}={value!r} in {url!r} is not a UDP port (1 to 65535)")
                ports[key] = int(value)
        netloc_port = _port(url, parts)
        if netloc_port is not None and "command_port" not in ports:
            ports["command_port"] = netloc_port
        multicast = None
        if "multicast" in query:
            value = query.pop("multicast").lower()
            if value not in _TRUE | _FALSE:
                raise DeviceURLError(url, "multicast", f"multicast={value!r} in {url!r} is not 0 or 1")
            multicast = value in _TRUE
        local = None
        for key in ("local", "iface"):
            if key in query:
                local = query.pop(key)
        if query:
            unknown = ", ".join(sorted(query))
            raise DeviceURLError(
                url,
                unknown,
                f"unknown option(s) {unknown} in {url!r}; accepted: {', '.join(NATNET_KEYS)}",
            )
        return cls(parts.hostname, ports.get("command_port"), ports.get("data_port"), multicast, local)

    @classmethod
    def check(cls, url: str) -> NatNetSpec:
        """:meth:`parse`, then ports, the interface address and the host name held to their ranges."""
        try:
            spec = cls.parse(url)
        except DeviceURLError as exc:
            message = str(exc)
            if "accepted" not in message:
                message += f" (accepted keys: {', '.join(NATNET_KEYS)})"
            raise DeviceURLError(url, exc.field, f"bad NatNet URL: {message}") from None
        for port in ("command_port", "data_port"):
            value = getattr(spec, port)
            if value is not None and not 1 <= value <= 65535:
                raise DeviceURLError(
                    url,
                    port,
                    f"bad NatNet URL {url!r}: {port}={value} is not a port number 1-65535",
                )
        if spec.local is not None:
            try:
                ipaddress.ip_address(spec.local)
            except ValueError:
                raise DeviceURLError(
                    url,
                    "local",
                    f"bad NatNet URL {url!r}: local={spec.local!r} is not an IP address "
                    "(the address of this host's interface toward Motive)",
                ) from None
        server = spec.server
        if len(server) > 253 or any(len(label) > 63 for label in server.split(".")) or "\0" in server:
            shown = f"{server[:80]!r}{'...' if len(server) > 80 else ''}"
            raise DeviceURLError(
                url,
                "host",
                f"bad NatNet URL: host {shown} is not a host name "
                "(at most 253 characters, 63 a label) or an IP address",
            )
        return spec

    def client_options(self) -> dict[str, Any]:
        """The :class:`rig.natnet.client.NatNetClient` keywords the URL gives (the others keep their defaults)."""
        given = {
            "command_port": self.command_port,
            "data_port": self.data_port,
            "multicast": self.multicast,
            "local": self.local,
        }
        return {key: value for key, value in given.items() if value is not None}


# --------------------------------------------------------------------------- serial://


def device_path(url: str) -> str:
    """What to hand to ``serial.serial_for_url``: a ``serial://`` URL loses its scheme (and query).

    >>> device_path("serial:///dev/pts/5"), device_path("/dev/ttyACM0"), device_path("loop://")
    ('/dev/pts/5', '/dev/ttyACM0', 'loop://')
    """
    if not isinstance(url, str) or not url:
        raise DeviceURLError(str(url), "path", f"a pulse box is named by a device path or URL, got {url!r}")
    if url.lower().startswith("serial://"):
        path = urlsplit(url).path
        if not path:
            raise DeviceURLError(url, "path", f"no device path in {url!r} (expected serial:///dev/ttyACM0)")
        return urllib.parse.unquote(path)
    return url


@dataclass(frozen=True)
class SerialSpec:
    """A serial device: the path (or pyserial URL) to open, and the baud rate a ``serial://`` URL sets."""

    path: str
    baudrate: int | None = None

    @classmethod
    def parse(cls, url: str) -> SerialSpec:
        """``serial:///dev/ttyACM0?baudrate=N``, a device path, or one of pyserial's own URLs (taken as is)."""
        path = device_path(url)
        opts = dict(parse_qsl(urlsplit(url).query)) if url.lower().startswith("serial://") else {}
        baudrate = None
        if "baudrate" in opts:
            try:
                baudrate = int(opts.pop("baudrate"))
            except ValueError:
                raise DeviceURLError(url, "baudrate", f"baudrate in {url!r} is not an integer") from None
        if opts:
            unknown = ", ".join(sorted(opts))
            raise DeviceURLError(
                url,
                unknown,
                f"unknown option(s) {unknown} in {url!r}; accepted: {', '.join(SERIAL_KEYS)}",
            )
        return cls(path, baudrate)

    @classmethod
    def check(cls, url: str) -> SerialSpec:
        """:meth:`parse`, refusing a NUL character, a query that does not parse, a baud rate out of range."""
        if "\0" in url:
            raise DeviceURLError(url, "path", f"bad serial URL {url!r}: a NUL character (no device path takes it)")
        try:
            device_path(url)
        except DeviceURLError as exc:
            raise DeviceURLError(url, exc.field, f"bad serial URL: {exc}") from None
        query = urlsplit(url).query
        try:
            opts = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
        except ValueError:
            raise DeviceURLError(
                url,
                "query",
                f"bad serial URL {url!r}: cannot parse its query (accepted keys: {', '.join(SERIAL_KEYS)})",
            ) from None
        for name, value in opts:
            if name not in SERIAL_KEYS:
                raise DeviceURLError(
                    url,
                    name,
                    f"bad serial URL {url!r}: unknown option {name!r} (accepted keys: {', '.join(SERIAL_KEYS)})",
                )
            if not value.isdigit() or int(value) <= 0:
                raise DeviceURLError(
                    url,
                    name,
                    f"bad serial URL {url!r}: baudrate={value!r} is not a positive integer",
                )
            if len(value) > 8 or not MIN_BAUDRATE <= int(value) <= MAX_BAUDRATE:
                raise DeviceURLError(
                    url,
                    name,
                    f"bad serial URL {url!r}: baudrate={value} is not {MIN_BAUDRATE} to {MAX_BAUDRATE} baud",
                )
        return cls.parse(url)


# --------------------------------------------------------------------------- sim://


@dataclass(frozen=True)
class SimSpec:
    """A simulated device (``sim://``): the simulator's options are not in the URL but in ``[sim]``."""

    @classmethod
    def parse(cls, url: str) -> SimSpec:
        """``sim://`` and nothing more."""
        parts = urlsplit(url)
        if parts.scheme != "sim":
            raise DeviceURLError(url, "scheme", f"{url!r} is not a sim:// URL")
        if parts.netloc or parts.path or parts.query or parts.fragment:
            raise DeviceURLError(url, "host", f"{url!r}: sim:// takes no host or options; set them in [sim]")
        return cls()

    check = parse


# --------------------------------------------------------------------------- dispatch

DeviceSpec = NatNetSpec | AudioDeviceSpec | SerialSpec | SimSpec
_SPECS: dict[str, Any] = {"natnet": NatNetSpec, "sounddevice": AudioDeviceSpec, "serial": SerialSpec, "sim": SimSpec}


def _scheme(url: str) -> str:
    """The URL's scheme, once the URL splits (a bracket left open, a NatNet port out of range do not)."""
    if not isinstance(url, str):
        raise TypeError(f"a device URL is a str, got {type(url).__name__}")
    try:
        parts = urlsplit(url)
        if parts.scheme == "natnet":
            parts.port  # noqa: B018 - a port out of range raises here (an audio device's "hw:1,0" is no port)
    except ValueError as exc:
        raise DeviceURLError(url, "url", f"device URL {url!r}: {exc}") from None
    scheme = parts.scheme if "://" in url else ""
    if scheme not in SCHEMES:
        shown = scheme + "://" if scheme else "missing"
        raise DeviceURLError(
            url,
            "scheme",
            f"device URL {url!r}: scheme {shown} is not one of {', '.join(s + '://' for s in SCHEMES)}",
        )
    return scheme


def parse_device_url(url: str) -> DeviceSpec:
    """The spec of a device URL, by its scheme (:data:`SCHEMES`); :class:`DeviceURLError` if it does not parse."""
    return _SPECS[_scheme(url)].parse(url)


def device_kind(role: str, url: str, kind: str | None = None, *, sample_rate: int | None = None) -> str:
    """The kind of the configured device ``role = url`` (``kind``: the one the configuration states, if any).

    The URL is held to its scheme's ``check``; an audio device that sets ``rate=`` must open at
    ``sample_rate`` (the rig's, when it has one). A ``sim://`` device takes its kind from ``kind``
    or from its role; another scheme implies its kind, which ``kind`` must not contradict
    (:class:`DeviceKindError`). Every other problem is a :class:`DeviceURLError` of the URL.
    """
    scheme = _scheme(url)
    if scheme == "sim":
        SimSpec.check(url)
        implied = kind or (role if role in KINDS else None)
        if implied is None:
            raise DeviceURLError(
                url,
                "role",
                f"a sim:// device takes its kind from its role "
                f'({", ".join(KINDS)}) or from the table form {{ url = "sim://", kind = "..." }}',
            )
        return implied
    if scheme == "sounddevice":
        AudioDeviceSpec.check(url, sample_rate=sample_rate)
    else:
        _SPECS[scheme].check(url)
    implied = SCHEME_KINDS[scheme]
    if kind is not None and kind != implied:
        raise DeviceKindError(url, "kind", f"kind {kind!r} contradicts the URL: {scheme}:// is a {implied} device")
    return implied


def implied_kind(role: str, url: str) -> str | None:
    """The kind a device's URL (or, for ``sim://``, its role) implies, without checking the URL; ``None``: none."""
    scheme = urlsplit(url).scheme
    if scheme == "sim":
        return role if role in KINDS else None
    return SCHEME_KINDS.get(scheme)


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (a name or an IP address, IPv6 in brackets or not) is this host's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
