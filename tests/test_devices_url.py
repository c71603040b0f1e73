"""Device URLs (rig.devices.url): one spec class per scheme, one error class, one dispatcher.

The configuration loader's checks of device URLs and :func:`device_kind` must agree, rule for
rule and message for message (the loader can then hand its checks to this module): every URL
below is given to both and their verdicts compared.
"""

from __future__ import annotations

import doctest
import json

import pytest

import rig.devices.url as url_module
from rig.coordinator.config import ConfigError, parse_config
from rig.devices.url import (
    KINDS,
    SCHEME_KINDS,
    AudioDeviceSpec,
    DeviceKindError,
    DeviceURLError,
    NatNetSpec,
    SerialSpec,
    SimSpec,
    device_kind,
    device_path,
    implied_kind,
    is_loopback_host,
    parse_device_url,
)


def test_docstrings_run():
    assert doctest.testmod(url_module, raise_on_error=False).failed == 0


def test_dispatch_by_scheme():
    assert parse_device_url("natnet://10.0.0.5:1511?iface=10.0.0.9") == NatNetSpec("10.0.0.5", 1511, local="10.0.0.9")
    assert isinstance(parse_device_url("sounddevice://OctaMic?channels=1-3&sync=3"), AudioDeviceSpec)
    assert parse_device_url("serial:///dev/tty%20X?baudrate=9600") == SerialSpec("/dev/tty X", 9600)
    assert parse_device_url("sim://") == SimSpec()
    for bad, field in [("http://x", "scheme"), ("nothing", "scheme"), ("natnet:x", "scheme"), ("natnet://[::1", "url")]:
        with pytest.raises(DeviceURLError) as info:
            parse_device_url(bad)
        assert info.value.url == bad and info.value.field == field and isinstance(info.value, ValueError)
    assert set(SCHEME_KINDS.values()) == set(KINDS)


def test_natnet_spec():
    spec = NatNetSpec.parse("natnet://10.0.0.5?command_port=1510&multicast=0&local=10.0.0.9&data_port=1600")
    assert spec.client_options() == {"command_port": 1510, "data_port": 1600, "multicast": False, "local": "10.0.0.9"}
    assert NatNetSpec.parse("natnet://127.0.0.1").client_options() == {}
    assert NatNetSpec.parse("natnet://h:1600?command_port=1510").command_port == 1510  # the query wins
    assert NatNetSpec.parse("natnet://h?multicast=1&multicast=off").multicast is False  # the last value wins
    cases = [
        ("sounddevice://x", "scheme", "'sounddevice://x' is not a natnet:// URL"),
        ("natnet://", "host", "'natnet://' names no host: natnet://HOST (Motive's address, e.g. natnet://127.0.0.1)"),
        ("natnet://h?command_port=0", "command_port", "command_port='0' in 'natnet://h?command_port=0' is not a UDP"),
        ("natnet://h?multicast=Maybe", "multicast", "multicast='maybe' in 'natnet://h?multicast=Maybe' is not 0 or 1"),
        (
            "natnet://h?b=1&a=2",
            "a, b",
            "unknown option(s) a, b in 'natnet://h?b=1&a=2'; accepted: command_port, data_port, multicast, local",
        ),
    ]
    for url, field, message in cases:
        with pytest.raises(DeviceURLError) as info:
            NatNetSpec.parse(url)
        assert info.value.field == field and str(info.value).startswith(message)


def test_serial_spec():
    assert SerialSpec.parse("/dev/ttyACM0") == SerialSpec("/dev/ttyACM0")
    assert SerialSpec.parse("loop://") == SerialSpec("loop://")
    assert SerialSpec.parse("SERIAL:///dev/x?baudrate=9600").baudrate == 9600
    assert device_path("serial:///tmp/x%20y/ttyPULSE?baudrate=9600") == "/tmp/x y/ttyPULSE"
    for url, field, message in [
        ("", "path", "a pulse box is named by a device path or URL, got ''"),
        ("serial://", "path", "no device path in 'serial://' (expected serial:///dev/ttyACM0)"),
        ("serial:///dev/x?baudrate=fast", "baudrate", "baudrate in 'serial:///dev/x?baudrate=fast' is not an integer"),
        (
            "serial:///dev/x?parity=E",
            "parity",
            "unknown option(s) parity in 'serial:///dev/x?parity=E'; accepted: baudrate",
        ),
    ]:
        with pytest.raises(DeviceURLError) as info:
            SerialSpec.parse(url)
        assert info.value.field == field and str(info.value) == message


def test_sim_spec_and_kinds():
    with pytest.raises(DeviceURLError, match="takes no host or options"):
        SimSpec.parse("sim://x")
    assert implied_kind("mocap", "sim://") == "mocap" and implied_kind("left_mic", "sim://") is None
    assert implied_kind("x", "sounddevice://") == "audio" and implied_kind("x", "http://") is None
    assert device_kind("left_mic", "sim://", "audio") == "audio"
    with pytest.raises(DeviceKindError) as info:
        device_kind("x", "natnet://h", "audio")
    assert info.value.field == "kind" and isinstance(info.value, DeviceURLError)


def test_loopback_hosts():
    assert all(map(is_loopback_host, ["localhost", "127.0.0.1", "127.5.0.1", "::1", "[::1]"]))
    assert not any(map(is_loopback_host, ["10.0.0.5", "0.0.0.0", "example.org", ""]))


def test_audio_spec_errors_name_url_and_field():
    with pytest.raises(DeviceURLError) as info:
        AudioDeviceSpec.parse("sounddevice://?channels=1,2&sync=3")
    e = info.value
    assert e.field == "sync" and e.url == "sounddevice://?channels=1,2&sync=3"
    assert str(e).startswith("bad audio device URL 'sounddevice://?channels=1,2&sync=3': sync: ")
    assert "(accepted keys: channels, sync, ltc, ltc_rate, rate, blocksize, hostapi, latency, jack_server)" in str(e)


# The loader and device_kind, verdict for verdict: (role, url, kind or None).
URLS = [
    ("mocap", "natnet://10.0.0.5?command_port=1510&multicast=1&local=10.0.0.9", None),
    ("mocap", "natnet://", None),
    ("mocap", "natnet://10.0.0.5?bogus=1", None),
    ("mocap", "natnet://h?command_port=0", None),
    ("mocap", "natnet://h?command_port=x", None),
    ("mocap", "natnet://h:0", None),
    ("mocap", "natnet://h:99999", None),
    ("mocap", "natnet://h:port", None),
    ("mocap", "natnet://h?multicast=2", None),
    ("mocap", "natnet://h?local=not-an-address", None),
    ("mocap", "natnet://h?iface=10.0.0.1", None),
    ("mocap", "natnet://" + "a" * 64 + ".example", None),
    ("mocap", "natnet://" + "a." * 130, None),
    ("mocap", "natnet://[::1", None),
    ("audio", "sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000", None),
    ("audio", "sounddevice://?channels=1-99999999999", None),
    ("audio", "sounddevice://?channels=0", None),
    ("audio", "sounddevice://?channels=1,2&sync=300", None),
    ("audio", "sounddevice://?rate=1000", None),
    ("audio", "sounddevice://?rate=44100", None),
    ("audio", "sounddevice://?rate=48000.5", None),
    ("audio", "sounddevice://?blocksize=100000", None),
    ("audio", "sounddevice://?latency=11", None),
    ("audio", "sounddevice://?latency=nan", None),
    ("audio", "sounddevice://?latency=0.1", None),
    ("audio", "sounddevice://?bogus=1", None),
    ("audio", "sounddevice://?channels=1&channels=2", None),
    ("audio", "sounddevice://#x", None),
    ("audio", "sounddevice://?a", None),
    ("audio", "sounddevice://?jack_server=x", None),
    ("audio", "sounddevice://system?hostapi=JACK&jack_server=bad name", None),
    ("audio", "sounddevice://?channels=1-4&ltc=4&ltc_rate=31", None),
    ("pulse", "serial:///dev/ttyACM0?baudrate=115200", None),
    ("pulse", "serial://", None),
    ("pulse", "serial:///dev/x\0y", None),
    ("pulse", "serial:///dev/x?baudrate=abc", None),
    ("pulse", "serial:///dev/x?baudrate=10", None),
    ("pulse", "serial:///dev/x?baudrate=123456789", None),
    ("pulse", "serial:///dev/x?parity=E", None),
    ("pulse", "serial:///dev/x?baudrate", None),
    ("pulse", "serial:///dev/x?baudrate=", None),
    ("mocap", "sim://", None),
    ("mocap", "sim://x", None),
    ("mocap", "sim://?seed=1", None),
    ("left_mic", "sim://", None),
    ("left_mic", "sim://", "audio"),
    ("x", "natnet://h", "audio"),
    ("x", "natnet://h?kind=audio", None),
    ("x", "sounddevice://?kind=audio", "audio"),
    ("x", "serial:///dev/x?kind=pulse", None),
    ("x", "serial:///dev/x", "pulse"),
    ("x", "http://x", None),
    ("x", "nothing", None),
    ("x", "natnet:h", None),
]


def _loader_verdict(role: str, url: str, kind: str | None) -> tuple[str, str]:
    entry = json.dumps(url) if kind is None else "{ url = %s, kind = %s }" % (json.dumps(url), json.dumps(kind))
    text = f"[devices]\n{role} = {entry}\n\n[rates]\nsample_rate = 48000\n"
    try:
        config = parse_config(text, source="rig.toml")
    except ConfigError as exc:
        return exc.key or "", exc.message
    return "ok", config.devices[role].kind


def _our_verdict(role: str, url: str, kind: str | None) -> tuple[str, str]:
    try:
        return "ok", device_kind(role, url, kind, sample_rate=48000)
    except DeviceURLError as exc:
        return (f"devices.{role}.kind" if isinstance(exc, DeviceKindError) else f"devices.{role}"), str(exc)


@pytest.mark.parametrize("role, url, kind", URLS)
def test_same_rules_and_messages_as_the_configuration_loader(role, url, kind):
    assert _our_verdict(role, url, kind) == _loader_verdict(role, url, kind)
