"""A finalized take's take.json is held to the rules its values were made with, wherever it is read.

The hostile-input campaign (bench/hostile_campaign.py, class "takefiles") edited the values of a
real take's take.json (re-hashing nothing: take.json lists no checksum of itself) and found them
accepted by ``rig take verify`` and then used by ``rig export`` / ``rig features``. Each of its
inputs here: :func:`read_manifest` raises :class:`TakeError` naming take.json and the key path,
:func:`verify` reports the same problem, :func:`open_aligned` (the consumers' loader) refuses
the take with it. The take is synthesized offline (the recorders' own writers, no processes:
tests/test_take_segments.py) and finalized once for the module.
"""

from __future__ import annotations

import json
import shutil

import pytest
from test_take_segments import write_audio, write_mocap, write_pulses

from rig.sim.synthetic import SyntheticSpec, synthesize
from rig.take.aligned import TakeNotReadyError, open_aligned
from rig.take import TakeError, create_take, finalize, read_manifest, verify
from rig.store.layout import MANIFEST
from rig.natnet.version import Version

CAST = {"P01": {"asset": "Alice", "channel": 2}, "P02": {"asset": "Bob", "channel": 1}}


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A finalized 4 s take (mocap, a 2-channel audio file with the sync column, pulses) with a cast."""
    synth = synthesize(SyntheticSpec(duration_s=4, seed=3))
    root = tmp_path_factory.mktemp("root")
    t = create_take(root, "S01", "T001", participants=tuple(CAST), cast=CAST, protocol_step="free conversation",
                    devices={"mocap": "natnet://127.0.0.1", "audio": "sounddevice://OctaMic?channels=1,2&sync=1"},
                    rates={"fps": 90.0, "sample_rate": 48_000, "pulse_divider": 1})  # fmt: skip
    write_mocap(t.path, synth, [Version(4, 1)])
    write_audio(t.path, synth)
    write_pulses(t.path, synth)
    t.stop()
    t.close()
    manifest = finalize(t.path)
    assert manifest["state"] == "ready" and manifest["audio_summary"]["channels"] == 2, manifest["warnings"]
    return t.path


def copy_of(take, tmp_path):
    dst = tmp_path / "S01" / take.name
    shutil.copytree(take, dst)
    return dst


def nested(depth: int):
    value: list = []
    for _ in range(depth - 1):
        value = [value]
    return value


def _set(m: dict, **changes) -> dict:
    return m | changes


# name: (edit of the manifest (a dict, or the file's text), what the error says)
CRAFTED = {
    "100000 participants": (lambda m: _set(m, participants=[f"P{i}" for i in range(100_000)]), "participants: at most 16"),
    "cast asset ../../evil": (lambda m: _set(m, cast=CAST | {"P01": {"asset": "../../evil", "channel": 2}}),
                              "cast.P01.asset: '../../evil' is not a skeleton asset name"),
    "cast channel 99999999999": (lambda m: _set(m, cast=CAST | {"P01": {"asset": "Alice", "channel": 99999999999}}),
                                 "cast.P01.channel: 99999999999 is not an audio input (1 to 256)"),
    "cast channel -1": (lambda m: _set(m, cast=CAST | {"P01": {"asset": "Alice", "channel": -1}}),
                        "cast.P01.channel: -1 is not an audio input (1 to 256)"),
    "cast channel 1.5": (lambda m: _set(m, cast=CAST | {"P02": {"asset": "Bob", "channel": 1.5}}),
                         "cast.P02.channel: 1.5 is not an audio input (1 to 256)"),
    "cast role not an object": (lambda m: _set(m, cast={"P01": 3}), "cast.P01: a JSON int, not an object"),
    "protocol_step of 1 MB": (lambda m: _set(m, protocol_step="x" * (1 << 20)),
                              "protocol_step: text of at most 4000 characters, not 1048576 characters"),
    "pulse_divider 2**63": (lambda m: _set(m, rates=m["rates"] | {"pulse_divider": 2**63}),
                            "rates.pulse_divider: 9223372036854775808 is not frames per pulse (1 to 1000)"),
    "fps 0": (lambda m: _set(m, rates=m["rates"] | {"fps": 0}), "rates.fps: 0 is not frames per second (1 to 1000)"),
    "sample_rate 10**12": (lambda m: _set(m, rates=m["rates"] | {"sample_rate": 10**12}), "rates.sample_rate: 1000000000000 is not"),
    "unknown rate": (lambda m: _set(m, rates=m["rates"] | {"speed": 1}), "rates: unknown key 'speed'"),
    "sync_column 10**9": (lambda m: _set(m, audio=m["audio"] | {"sync_column": 10**9}),
                          "audio.sync_column: 1000000000 is not a 0-based audio column (0 to 255)"),
    "sync_column beyond the file": (lambda m: _set(m, audio=m["audio"] | {"sync_column": 5}),
                                    "audio.sync_column: 5 is not a column of the take's audio (0 to 1: 2 channels)"),
    "huge devices entry": (lambda m: _set(m, devices=m["devices"] | {"mocap": "natnet://" + "h" * (1 << 20)}),
                           "devices.mocap: 'natnet://hhh"),
    "device role a path": (lambda m: _set(m, devices={"../x": "sim://"}), "devices: invalid device role name '../x'"),
    "segments ../": (lambda m: _set(m, segments=m["segments"] | {"mocap": ["mocap", "../../elsewhere"]}),
                     "segments.mocap[1]: '../../elsewhere' is not a path inside the take"),
    "segments absolute": (lambda m: _set(m, segments=m["segments"] | {"audio": ["/etc"]}),
                          "segments.audio[0]: '/etc' is not a path inside the take"),
    "audio_summary.files ../": (lambda m: _set(m, audio_summary=m["audio_summary"] | {
                                    "files": [{"path": "../../x.rf64", "first_position": 0, "frames": 1}]}),
                                "audio_summary.files[0].path: '../../x.rf64' is not a path inside the take"),
    "file list key ../": (lambda m: _set(m, files=m["files"] | {"audio/../../x": {"size": 1, "sha256": "0" * 64}}),
                          "files['audio/../../x']: not a path inside the take"),
    "400-deep warnings": (lambda m: _set(m, warnings=nested(400)), "nests 401 levels deep (at most 32)"),
    "warnings not text": (lambda m: _set(m, warnings=[{"a": 1}]), "warnings: a list of texts"),
    "NaN": (lambda m: json.dumps(m | {"mocap": m["mocap"] | {"fps": float("nan")}}), "NaN is not a number a manifest holds"),
    "Infinity": (lambda m: json.dumps(m | {"rates": m["rates"] | {"audio_delay_ms": float("inf")}}),
                 "Infinity is not a number a manifest holds"),
    "50 MB with an unknown key": (lambda m: _set(m, padding="x" * (50 << 20)), "larger than 16777216 bytes"),
    "an unknown key": (lambda m: _set(m, padding=1), "unknown key 'padding' (not a key a take manifest has)"),
    "a huge integer": (lambda m: json.dumps(m)[:-1] + ', "started_utc_ns": ' + "9" * 5000 + "}", "unreadable manifest"),
}  # fmt: skip


@pytest.mark.parametrize("how", list(CRAFTED))
def test_a_crafted_value_is_refused_with_its_key_path(take, tmp_path, how):
    edit, says = CRAFTED[how]
    copy = copy_of(take, tmp_path)
    crafted = edit(json.loads((copy / MANIFEST).read_text()))
    (copy / MANIFEST).write_text(crafted if isinstance(crafted, str) else json.dumps(crafted))  # nothing re-hashed

    with pytest.raises(TakeError) as caught:
        read_manifest(copy)
    message = str(caught.value)
    assert f"{MANIFEST}: " in message and says in message, message
    assert len(message) < 1000, message[:2000]  # a value of megabytes is not quoted whole

    report = verify(copy)
    assert report.status == "failed" and not report.usable and report.problems == [message], report.problems

    for verify_files in (True, False):  # the consumers' loader: refused with the same reason, before anything is used
        with pytest.raises(TakeNotReadyError) as refused:
            open_aligned(copy, verify_files=verify_files)
        assert str(refused.value) == message


def test_the_real_take_verifies_and_opens(take):
    assert verify(take).ok, str(verify(take))
    m = read_manifest(take)
    assert m["cast"] == CAST and m["segments"]["audio"] == ["audio"]
    aligned = open_aligned(take)
    assert aligned.cast == CAST and aligned.channel("P01") == 1 and "Alice" in aligned.performers


def test_a_column_finalize_found_missing_stays_readable(take, tmp_path):
    """A sync column the audio file did not have is a take the rig makes (finalize warns, uses none): it stays readable."""
    copy = copy_of(take, tmp_path)
    m = json.loads((copy / MANIFEST).read_text())
    m["audio"]["sync_column"] = 5  # as the take was created (a URL's sync=6 on an interface giving 2 channels), before finalize
    m.update(state="stopped", audio_summary=None, warnings=None)
    (copy / MANIFEST).write_text(json.dumps(m))
    finalized = finalize(copy)
    assert "sync column 5 is not among the 2 channels of input.rf64" in finalized["warnings"], finalized["warnings"]
    assert read_manifest(copy)["audio"]["sync_column"] == 5 and finalize(copy)["state"] == "ready"  # and re-finalizes
    assert verify(copy).ok


@pytest.mark.parametrize(("kwargs", "says"), [
    ({"cast": {"P01": {"asset": "Alice", "channel": 99999999999}}}, "cast.P01.channel: 99999999999 is not an audio input (1 to 256)"),
    ({"cast": {"P01": {"asset": "../../evil", "channel": 1}}}, "cast.P01.asset"),
    ({"protocol_step": "x" * 4001}, "protocol_step: text of at most 4000 characters"),
    ({"rates": {"pulse_divider": 2**63}}, "rates.pulse_divider"),
    ({"audio": {"sync_column": 10**9}}, "audio.sync_column"),
    ({"devices": {"mocap": "x" * 10_000}}, "devices.mocap"),
    ({"participants": [f"P{i}" for i in range(17)], "cast": {}}, "participants: at most 16"),
])  # fmt: skip
def test_create_take_holds_its_arguments_to_the_same_rules(tmp_path, kwargs, says):
    kwargs = {"participants": ("P01",)} | kwargs
    with pytest.raises(ValueError, match=None) as caught:
        create_take(tmp_path, "S01", "T001", **kwargs)
    assert says in str(caught.value) and not (tmp_path / "S01" / "T001").exists()
