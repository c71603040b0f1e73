"""Audio device URLs (rig.audio.url) and device resolution by name + host API."""

from __future__ import annotations

import pytest

from rig.audio import ACCEPTED_KEYS, AudioDeviceNotFoundError, AudioURLError, parse_audio_url, resolve_device


def test_full_url():
    spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&blocksize=0&hostapi=JACK")
    assert spec.device == "OctaMic"
    assert spec.channels == (1, 2, 3) and spec.sync_channel == 3 and spec.sync_column == 2
    assert spec.sample_rate == 48000 and spec.blocksize == 0 and spec.hostapi == "JACK" and spec.latency == "high"
    assert spec.stream_channels == 3


def test_defaults_ranges_index_and_escapes():
    spec = parse_audio_url("sounddevice://")
    assert spec.device is None and spec.channels == (1,) and spec.sync_channel is None and spec.sample_rate == 48000
    assert parse_audio_url("sounddevice://3?channels=2-4,7&latency=0.1").device == 3
    spec = parse_audio_url("sounddevice://Fireface%20UFX?channels=2-4,7&latency=0.1")
    assert spec.device == "Fireface UFX" and spec.channels == (2, 3, 4, 7) and spec.latency == 0.1
    assert spec.stream_channels == 7


def test_ltc_channel_column_and_rate():
    spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,4,3&sync=4&ltc=3&ltc_rate=29.97DF")
    assert spec.ltc_channel == 3 and spec.ltc_column == 3 and spec.sync_column == 2 and spec.ltc_rate == "29.97df"
    for rate in ("24", "25", "30"):
        assert parse_audio_url(f"sounddevice://?channels=1-4&ltc=4&ltc_rate={rate}").ltc_rate == rate
    spec = parse_audio_url("sounddevice://?channels=1-4&ltc=4")
    assert spec.ltc_rate is None and spec.sync_column is None and spec.ltc_column == 3  # the rate is detected
    assert parse_audio_url("sounddevice://?channels=1,2").ltc_column is None
    assert "ltc" in ACCEPTED_KEYS and "ltc_rate" in ACCEPTED_KEYS


@pytest.mark.parametrize(
    "url, field",
    [
        ("serial://OctaMic", "scheme"),
        ("OctaMic", "scheme"),
        ("sounddevice://OctaMic?chanels=1", "chanels"),
        ("sounddevice://OctaMic?channels=1,x", "channels"),
        ("sounddevice://OctaMic?channels=0,1", "channels"),
        ("sounddevice://OctaMic?channels=1,1", "channels"),
        ("sounddevice://OctaMic?channels=3-1", "channels"),
        ("sounddevice://OctaMic?channels=1,2&sync=4", "sync"),
        ("sounddevice://OctaMic?rate=48k", "rate"),
        ("sounddevice://OctaMic?rate=-48000", "rate"),
        ("sounddevice://OctaMic?blocksize=-1", "blocksize"),
        ("sounddevice://OctaMic?latency=medium", "latency"),
        ("sounddevice://OctaMic?rate=48000&rate=44100", "rate"),
        ("sounddevice://OctaMic?hostapi=", "hostapi"),
        ("sounddevice://OctaMic?channels=1-3&ltc=4", "ltc"),
        ("sounddevice://OctaMic?channels=1-4&sync=4&ltc=4", "ltc"),
        ("sounddevice://OctaMic?channels=1-4&ltc=x", "ltc"),
        ("sounddevice://OctaMic?channels=1-4&ltc=4&ltc_rate=29.97", "ltc_rate"),
        ("sounddevice://OctaMic?channels=1-4&ltc_rate=30", "ltc_rate"),
        ("sounddevice://OctaMic?channels=1-4&ltc=4&ltc_rate=", "ltc_rate"),
        ("sounddevice://system?channels=1-3&jack_server=lab", "jack_server"),  # not a JACK host API
        ("sounddevice://system?hostapi=JACK&jack_server=../lab", "jack_server"),
    ],
)
def test_bad_urls_name_the_url_the_field_and_the_keys(url, field):
    with pytest.raises(AudioURLError) as info:
        parse_audio_url(url)
    err = info.value
    assert err.url == url and err.field == field
    assert repr(url) in str(err) and field in str(err)
    assert all(k in str(err) for k in ACCEPTED_KEYS)
    assert isinstance(err, ValueError)


DEVICES = [
    {"index": 0, "name": "OctaMic XTC", "hostapi": 0, "max_input_channels": 8},
    {"index": 1, "name": "OctaMic XTC", "hostapi": 1, "max_input_channels": 8},
    {"index": 2, "name": "system", "hostapi": 1, "max_input_channels": 2},
    {"index": 3, "name": "Speakers", "hostapi": 0, "max_input_channels": 0},
]
APIS = [{"name": "ALSA", "default_input_device": 0}, {"name": "JACK Audio Connection Kit", "default_input_device": 2}]


def test_resolve_by_name_and_hostapi():
    r = lambda url: resolve_device(parse_audio_url(url), DEVICES, APIS)  # noqa: E731
    assert r("sounddevice://octamic?hostapi=jack") == 1
    assert r("sounddevice://OctaMic%20XTC?hostapi=ALSA&channels=1-8") == 0
    assert r("sounddevice://?hostapi=JACK") == 2
    assert r("sounddevice://2?channels=1,2") == 2
    assert r("sounddevice://") is None


@pytest.mark.parametrize(
    "url, match",
    [
        ("sounddevice://OctaMic", "2 input devices"),  # on two host APIs: ambiguous
        ("sounddevice://Nope?hostapi=ALSA", "no input device"),
        ("sounddevice://system?hostapi=JACK&channels=1-3", ">= 3 inputs"),
        ("sounddevice://OctaMic?hostapi=ASIO", "no host API"),
    ],
)
def test_resolve_errors_list_the_devices(url, match):
    with pytest.raises(AudioDeviceNotFoundError, match=match) as info:
        resolve_device(parse_audio_url(url), DEVICES, APIS)
    if "host API" not in match:
        assert "'system' (JACK Audio Connection Kit, 2 in)" in str(info.value)
        assert "Speakers" not in str(info.value)  # output-only devices are not listed


def test_the_jack_server_is_named_in_the_url_and_in_the_error_when_jack_is_not_there():
    spec = parse_audio_url("sounddevice://system?hostapi=JACK&channels=1-3&jack_server=rig-lab")
    assert spec.jack_server == "rig-lab" and spec.hostapi == "JACK"
    assert parse_audio_url("sounddevice://system?hostapi=JACK").jack_server is None
    with pytest.raises(AudioDeviceNotFoundError) as info:
        resolve_device(spec, devices=DEVICES[:1], hostapis=APIS[:1])
    text = str(info.value)
    assert "no host API matches 'JACK'; available: 'ALSA'" in text
    assert "is jackd running" in text and "'rig-lab'" in text and "jackd -n rig-lab" in text
