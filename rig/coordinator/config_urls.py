"""The device URLs of ``rig.toml``'s ``[devices]``: which kind each scheme is, and each URL checked when
the file loads (not when a device opens).

``natnet://`` is checked with :func:`rig.recorders.process.parse_natnet_url`, ``sounddevice://``
with :func:`rig.audio.url.parse_audio_url` (and the rates, channels, block size and latency held to
the loader's ranges), ``serial://`` must name a device path (``?baudrate=N`` is the one option),
``sim://`` takes no host or options. :class:`DeviceUrlChecks` is mixed into the configuration
loader (:class:`rig.coordinator.config_loader.ConfigLoader`), whose ``error`` names the file,
line and key.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from urllib.parse import parse_qsl, urlsplit

from rig.audio.url import AudioURLError, parse_audio_url
from rig.devices.limits import MAX_AUDIO_CHANNEL, MAX_SAMPLE_RATE, MIN_SAMPLE_RATE
from rig.pulse.serial_box import device_path
from rig.recorders.process import parse_natnet_url

from .config_model import KINDS, SCHEME_KINDS, ConfigError, Rates

__all__ = [
    "DeviceUrlChecks",
    "is_loopback_host",
    "MAX_AUDIO_BLOCKSIZE",
    "MAX_AUDIO_LATENCY_S",
    "MIN_BAUDRATE",
    "MAX_BAUDRATE",
]

_SCHEMES = (*SCHEME_KINDS, "sim")
_NATNET_KEYS = ("command_port", "data_port", "multicast", "local")
_SERIAL_KEYS = ("baudrate",)
#: PortAudio block sizes beyond this are minutes of latency at 8 kHz, not a setting anyone means.
MAX_AUDIO_BLOCKSIZE = 65_536
#: A suggested input latency of more than this many seconds is a typo (JACK's longest periods are ~0.2 s).
MAX_AUDIO_LATENCY_S = 10.0
#: Serial line rates: 50 baud (the lowest POSIX rate) to 4 Mbaud (the fastest USB-serial bridges).
MIN_BAUDRATE, MAX_BAUDRATE = 50, 4_000_000


class DeviceUrlChecks:
    """The URL checks of the configuration loader; ``error(key, message)`` is the loader's."""

    error: Callable[[str | None, str], ConfigError]

    def device_kind(self, key: str, role: str, url: str, kind: str | None, rates: Rates) -> str:
        try:
            parts = urlsplit(url)  # a bracket left open raises here
            if parts.scheme == "natnet":
                parts.port  # noqa: B018 - and a port out of range here (an audio device's "hw:1,0" is no port)
        except ValueError as exc:
            raise self.error(key, f"device URL {url!r}: {exc}") from None
        scheme = urlsplit(url).scheme if "://" in url else ""
        if scheme not in _SCHEMES:
            given = scheme + "://" if scheme else "missing"
            accepted = ", ".join(s + "://" for s in _SCHEMES)
            raise self.error(key, f"device URL {url!r}: scheme {given} is not one of {accepted}")
        if scheme == "sim":
            parts = urlsplit(url)
            if parts.netloc or parts.path or parts.query or parts.fragment:
                raise self.error(key, f"{url!r}: sim:// takes no host or options; set them in [sim]")
            implied = kind or (role if role in KINDS else None)
            if implied is None:
                table_form = '{ url = "sim://", kind = "..." }'
                raise self.error(key, f"a sim:// device takes its kind from its role ({', '.join(KINDS)}) or from the "
                                      f"table form {table_form}")
            return implied
        if scheme == "natnet":
            self.check_natnet(key, url)
        elif scheme == "sounddevice":
            self.check_audio(key, url, rates)
        else:
            self.check_serial(key, url)
        implied = SCHEME_KINDS[scheme]
        if kind is not None and kind != implied:
            raise self.error(f"{key}.kind", f"kind {kind!r} contradicts the URL: {scheme}:// is a {implied} device")
        return implied

    def check_natnet(self, key: str, url: str) -> None:
        try:
            opts = parse_natnet_url(url)
        except ValueError as exc:
            message = str(exc)
            if "accepted" not in message:
                message += f" (accepted keys: {', '.join(_NATNET_KEYS)})"
            raise self.error(key, f"bad NatNet URL: {message}") from None
        for port in ("command_port", "data_port"):
            if port in opts and not 1 <= opts[port] <= 65535:
                raise self.error(key, f"bad NatNet URL {url!r}: {port}={opts[port]} is not a port number 1-65535")
        local = opts.get("local")
        if local is not None:
            try:
                ipaddress.ip_address(local)
            except ValueError:
                what = "is not an IP address (the address of this host's interface toward Motive)"
                raise self.error(key, f"bad NatNet URL {url!r}: local={local!r} {what}") from None
        server = str(opts.get("server") or "")
        if len(server) > 253 or any(len(label) > 63 for label in server.split(".")) or "\0" in server:
            host = f"{server[:80]!r}{'...' if len(server) > 80 else ''}"
            what = "a host name (at most 253 characters, 63 a label) or an IP address"
            raise self.error(key, f"bad NatNet URL: host {host} is not {what}")

    def check_audio(self, key: str, url: str, rates: Rates) -> None:
        self.check_audio_channels(key, url)
        try:
            spec = parse_audio_url(url)
        except AudioURLError as exc:
            raise self.error(key, str(exc)) from None
        given_rate = any(k == "rate" for k, _ in parse_qsl(urlsplit(url).query))
        if given_rate and not MIN_SAMPLE_RATE <= spec.sample_rate <= MAX_SAMPLE_RATE:
            raise self.error(key, f"{url!r}: rate={spec.sample_rate} is not {MIN_SAMPLE_RATE} to {MAX_SAMPLE_RATE} Hz")
        if spec.blocksize > MAX_AUDIO_BLOCKSIZE:
            too_many = f"blocksize={spec.blocksize} is more than {MAX_AUDIO_BLOCKSIZE} frames"
            raise self.error(key, f"{url!r}: {too_many} (0 lets PortAudio choose)")
        if not isinstance(spec.latency, str) and not spec.latency <= MAX_AUDIO_LATENCY_S:
            too_long = f"latency={spec.latency!r} is more than {MAX_AUDIO_LATENCY_S:g} s"
            raise self.error(key, f"{url!r}: {too_long} (or not a number; 'high' and 'low' are PortAudio's defaults)")
        # The genlock ratio is built from rates.sample_rate: a device opened at another rate breaks it.
        if given_rate and rates.sample_rate is not None and spec.sample_rate != rates.sample_rate:
            opens = f"{url!r} opens the device at {spec.sample_rate} Hz"
            raise self.error(key, f"{opens} but rates.sample_rate is {rates.sample_rate}")

    def check_audio_channels(self, key: str, url: str) -> None:
        # Before parse_audio_url: it expands a range like channels=1-99999999999 into a list, one int per channel.
        try:
            query = parse_qsl(urlsplit(url).query, keep_blank_values=True)
        except ValueError:
            return  # parse_audio_url says what is wrong with the query
        for name, value in query:
            if name not in ("channels", "sync", "ltc"):
                continue
            for number in re.findall(r"\d+", value):
                if len(number) > 3 or not 1 <= int(number) <= MAX_AUDIO_CHANNEL:
                    inputs = f"device inputs are numbered from 1 to at most {MAX_AUDIO_CHANNEL}"
                    raise self.error(key, f"{url!r}: {name}: channel {number} is out of range: {inputs}")

    def check_serial(self, key: str, url: str) -> None:
        if "\0" in url:
            raise self.error(key, f"bad serial URL {url!r}: a NUL character (no device path takes it)")
        try:
            device_path(url)
        except ValueError as exc:
            raise self.error(key, f"bad serial URL: {exc}") from None
        try:
            opts = parse_qsl(urlsplit(url).query, keep_blank_values=True, strict_parsing=bool(urlsplit(url).query))
        except ValueError:
            raise self.error(key, f"bad serial URL {url!r}: cannot parse its query (accepted keys: baudrate)") from None
        for name, value in opts:
            if name not in _SERIAL_KEYS:
                accepted = ", ".join(_SERIAL_KEYS)
                raise self.error(key, f"bad serial URL {url!r}: unknown option {name!r} (accepted keys: {accepted})")
            if not value.isdigit() or int(value) <= 0:
                raise self.error(key, f"bad serial URL {url!r}: baudrate={value!r} is not a positive integer")
            if len(value) > 8 or not MIN_BAUDRATE <= int(value) <= MAX_BAUDRATE:
                baud = f"{MIN_BAUDRATE} to {MAX_BAUDRATE} baud"
                raise self.error(key, f"bad serial URL {url!r}: baudrate={value} is not {baud}")


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (a name or an IP address, IPv6 in brackets or not) is this host's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
