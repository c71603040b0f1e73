"""The typed manifest: defaults in one place, load refuses what is not a take, save is atomic and checked."""

from __future__ import annotations

import json
import os

import pytest

from rig.devices.limits import DEFAULT_SAMPLE_RATE
from rig.store.layout import MANIFEST
from rig.take import Manifest, TakeError, create_take, read_manifest
from rig.take.manifest import Rates


def test_rates_have_their_defaults_in_one_place():
    assert Rates.of(None) == Rates(fps=None, sample_rate=None, pulse_divider=1)
    r = Rates.of({"fps": 90, "sample_rate": 48000, "pulse_divider": 4, "audio_delay_ms": 1.5})
    assert (r.fps, r.sample_rate, r.pulse_divider, r.audio_delay_ms, r.box_delay_ms) == (90.0, 48000, 4, 1.5, None)
    assert isinstance(r.fps, float) and isinstance(r.sample_rate, int)


def test_the_sample_rate_is_what_the_files_say_else_what_the_rig_was_set_to():
    assert Manifest({"rates": {"sample_rate": 44100}}).sample_rate == 44100
    assert Manifest({"rates": {"sample_rate": 44100}, "audio_summary": {"sample_rate": 48000}}).sample_rate == 48000
    assert Manifest({}).sample_rate is None and DEFAULT_SAMPLE_RATE == 48000


def test_columns_come_from_the_manifest_else_from_the_audio_url():
    m = Manifest({"devices": {"audio": "sounddevice://x?channels=1,2,3,4&sync=3&ltc=4"}, "audio": {}})
    assert (m.sync_column, m.ltc_column) == (2, 3)
    m = Manifest({"devices": {"audio": "sounddevice://x?channels=1,2,3&sync=3"}, "audio": {"sync_column": 0}})
    assert m.sync_column == 0 and m.ltc_column is None


def test_load_save_round_trip_and_it_is_a_dict(tmp_path):
    with create_take(tmp_path, "S01", "T001", participants=["P01"], rates={"fps": 90}) as take:
        pass
    m = Manifest.load(take.path)
    assert isinstance(m, dict) and m == read_manifest(take.path)
    assert (m.session, m.take, m.state, m.participants, m.rates.fps) == ("S01", "T001", "recording", ["P01"], 90.0)
    m["warnings"] = ["a note"]
    path = m.save(take.path)
    assert path == take.path / MANIFEST and json.loads(path.read_text())["warnings"] == ["a note"]
    assert not [p for p in os.listdir(take.path) if p.endswith(".tmp")]
    m["rates"] = {"fps": float("nan")}
    with pytest.raises(ValueError):
        m.save(take.path)  # NaN never reaches take.json, and the file on disk is the last good one
    assert read_manifest(take.path)["warnings"] == ["a note"]


def test_load_says_why_a_folder_is_not_a_take(tmp_path):
    with pytest.raises(TakeError, match="no take.json"):
        Manifest.load(tmp_path)
    (tmp_path / MANIFEST).write_text('{"format": 1, "state": "ready", "cast": {"P01": {"asset": "A", "channel": 999}}}')
    with pytest.raises(TakeError, match=r"take.json: cast: 'P01' is not one of the take's participants"):
        Manifest.load(tmp_path)
