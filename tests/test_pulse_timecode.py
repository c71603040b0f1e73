"""SMPTE timecode as NatNet packs it, and the mocap frame index from (timecode, subframe).

Round trips run against the simulated Motive's own encoder (:func:`rig.sim.motive.smpte`
and the frames it stamps), and against NatNet's string form
(:func:`rig.natnet.frames.format_timecode`).
"""

from __future__ import annotations

import doctest
from fractions import Fraction

import numpy as np
import pytest

import rig.pulse.timecode as timecode_module
from rig.natnet.frames import format_timecode
from rig.pulse import (
    Timecode,
    TimecodeError,
    decode_timecode,
    encode_timecode,
    frames_per_day,
    frames_to_timecode,
    mocap_frame_index,
    subframes_per_frame,
    timecode_rate,
    timecode_to_frames,
    timecode_to_seconds,
    unwrap_counter,
    validate_timecode,
)
from rig.sim.motive import MotiveConfig, SimMotive, smpte
from rig.sim.timeline import HostClock, Timeline


def _pack(hh: int, mm: int, ss: int, ff: int) -> int:
    return (hh << 24) | (mm << 16) | (ss << 8) | ff


def test_docstrings_run():
    assert doctest.testmod(timecode_module, raise_on_error=False).failed == 0


def test_decode_and_pack():
    tc = decode_timecode(_pack(23, 59, 58, 29))
    assert tc == Timecode(23, 59, 58, 29) and tc.pack() == encode_timecode(tc) == _pack(23, 59, 58, 29)
    assert str(tc) == "23:59:58:29" and tc.format(drop_frame=True) == "23:59:58;29"
    assert format_timecode(tc.pack(), 2) == str(tc) + ".2"  # NatNet's own rendering agrees
    assert Timecode.parse("10:00:00;02") == Timecode(10, 0, 0, 2) == Timecode.parse(" 10:00:00:02 ")
    for bad in (-1, 2**32, 1.5, True, "x"):
        with pytest.raises(TimecodeError, match="packed"):
            decode_timecode(bad)
    with pytest.raises(TimecodeError, match="frames"):
        Timecode(0, 0, 0, 256).pack()
    with pytest.raises(TimecodeError, match="packed"):
        Timecode.parse("10:00:00")


@pytest.mark.parametrize(
    "tc, rate, df, field",
    [
        (Timecode(24, 0, 0, 0), 30, False, "hours"),
        (Timecode(0, 60, 0, 0), 30, False, "minutes"),
        (Timecode(0, 0, 60, 0), 30, False, "seconds"),
        (Timecode(0, 0, 0, 30), 30, False, "frames"),
        (Timecode(0, 0, 0, 25), 25, False, "frames"),
        (Timecode(0, 1, 0, 0), 30, True, "frames"),  # dropped label
        (Timecode(0, 1, 0, 1), 30, True, "frames"),
        (Timecode(1, 59, 0, 1), 30, True, "frames"),
        (Timecode(0, 1, 0, 3), 60, True, "frames"),  # 59.94 DF drops 0-3
        (Timecode(0, 0, 0, 0), 25, True, "rate"),  # no drop-frame at 25
        (Timecode(0, 0, 0, 0), 0, False, "rate"),
    ],
)
def test_invalid_labels_name_the_field(tc, rate, df, field):
    with pytest.raises(TimecodeError) as info:
        validate_timecode(tc, rate, df)
    assert info.value.field == field and str(info.value).startswith(field + ":")
    if rate:
        with pytest.raises(TimecodeError):
            timecode_to_frames(tc, rate, df)


def test_valid_drop_frame_labels():
    for tc in (Timecode(0, 0, 0, 0), Timecode(0, 1, 0, 2), Timecode(0, 10, 0, 0), Timecode(0, 10, 0, 1),
               Timecode(0, 1, 1, 0), Timecode(23, 59, 59, 29)):  # fmt: skip
        assert validate_timecode(tc, 30, True) == tc
    assert validate_timecode(Timecode(0, 1, 0, 4), 60, True)


def test_drop_frame_arithmetic():
    # The skipped labels: 00:00:59;29 is frame 1799 and the next is 00:01:00;02.
    assert timecode_to_frames(Timecode(0, 0, 59, 29), 30, True) == 1799
    assert frames_to_timecode(1800, 30, True) == Timecode(0, 1, 0, 2)
    assert timecode_to_frames(Timecode(0, 10, 0, 0), 30, True) == 17982  # 10 min = 18000 - 18
    assert timecode_to_frames(Timecode(1, 0, 0, 0), 30, True) == 107892  # 1 h = 108000 - 108
    assert frames_per_day(30, True) == 2_589_408 and frames_per_day(30, False) == 2_592_000
    assert frames_per_day(60, True) == 2 * 2_589_408
    # Real time: DF keeps up with the clock to 3.6 ms an hour (10:00:00;00 ≈ 36000 s).
    assert timecode_to_seconds(Timecode(10, 0, 0, 0), 30, True) == pytest.approx(36000 - 0.036, abs=1e-9)
    assert timecode_to_seconds(Timecode(0, 0, 1, 0), 30, False) == 1.0
    assert timecode_to_seconds(Timecode(0, 0, 1, 0), 30, False, ntsc=True) == pytest.approx(1.001)
    assert timecode_to_seconds(Timecode(0, 0, 0, 0), 30, True) == 0.0  # not one frame late
    assert timecode_rate(30, True) == Fraction(30000, 1001) and timecode_rate(25, False) == 25
    with pytest.raises(TimecodeError, match="NTSC"):
        timecode_rate(30, True, ntsc=False)


@pytest.mark.parametrize("rate, df", [(30, True), (30, False), (25, False), (24, False)])
def test_round_trip_against_the_sims_encoder(rate, df):
    per_day = frames_per_day(rate, df)
    counts = np.unique(np.concatenate([
        np.arange(0, 40_000),  # the first minutes, every frame (every dropped label nearby)
        np.arange(0, per_day, 97),  # the whole day
        np.arange(per_day - 5000, per_day + 5000),  # through midnight
    ]))  # fmt: skip
    for n in counts.tolist():
        hh, mm, ss, ff = smpte(n, rate, df)
        packed = _pack(hh, mm, ss, ff)
        assert frames_to_timecode(n, rate, df) == Timecode(hh, mm, ss, ff)
        assert timecode_to_frames(packed, rate, df) == n % per_day
    # And vectorised, the same.
    packed = np.array([_pack(*smpte(n, rate, df)) for n in counts.tolist()], dtype=np.uint32)
    idx = mocap_frame_index(packed, np.zeros(len(packed), np.int64), fps=rate * (1000 / 1001 if df else 1),
                            tc_rate=rate, drop_frame=df)  # fmt: skip
    assert np.array_equal(idx, counts % per_day)


def test_drop_frame_labels_are_distinct_valid_and_ordered():
    seen = []
    for n in range(60 * 30 * 12):  # twelve minutes, every frame
        tc = frames_to_timecode(n, 30, True)
        validate_timecode(tc, 30, True)
        seen.append((tc.hours, tc.minutes, tc.seconds, tc.frames))
    assert len(set(seen)) == len(seen) and seen == sorted(seen)
    assert sum(1 for t in seen if t[2] == 0 and t[3] in (0, 1)) == 2 * 2  # kept only at minutes 0 and 10


@pytest.mark.parametrize("fps, n_sub", [(90, 3), (120, 4), (89.91, 3), (100, 4), (360, 12), (59.94, 2)])
def test_mocap_frame_index_against_the_sims_frames(fps, n_sub):
    motive = SimMotive(MotiveConfig(fps=fps), scene=None, clock=HostClock(), timeline=Timeline(fps=fps))
    # Whatever timecode the sim chose for this rate (at NTSC rates it currently stamps 30 fps
    # non-drop labels running at 29.97: ntsc=True), the index must count its frames.
    tc_rate, df = motive._tc_rate, motive._tc_drop
    ntsc = abs(fps - round(fps)) > 1e-6
    assert subframes_per_frame(fps, tc_rate, df, ntsc=ntsc) == n_sub
    ks = np.concatenate([np.arange(0, 5000), np.arange(10**6, 10**6 + 5000)])
    stamps = [motive._timecode(int(k)) for k in ks]
    tcs = np.array([s[0] for s in stamps], dtype=np.uint32)
    subs = np.array([s[1] for s in stamps])
    idx = mocap_frame_index(tcs, subs, fps=fps, tc_rate=tc_rate, drop_frame=df, ntsc=ntsc)
    assert idx.dtype == np.int64
    assert np.all(idx - ks == idx[0] - ks[0]), "one mocap frame per step, a constant offset from the genlock index"
    k = 4321
    assert mocap_frame_index(int(tcs[k]), int(subs[k]), fps, tc_rate, df, ntsc=ntsc) == idx[k]  # scalar path agrees


def test_mocap_frame_index_on_drop_frame_timecode():
    # 89.91 fps on 29.97 DF timecode (what an NTSC house sync gives): 3 subframes, through a
    # dropped label (00:00:59;29.2 -> 00:01:00;02.0) and a kept one at minute 10.
    for start in (1799, 17981):
        labels = [frames_to_timecode(n, 30, True).pack() for n in range(start - 2, start + 3)]
        tcs = np.repeat(np.array(labels, dtype=np.uint32), 3)
        idx = mocap_frame_index(tcs, np.tile([0, 1, 2], 5), fps=89.91, tc_rate=30, drop_frame=True)
        assert np.all(np.diff(idx) == 1) and idx[0] == (start - 2) * 3


def test_mocap_frame_index_validation():
    with pytest.raises(TimecodeError, match="subframe"):
        mocap_frame_index(_pack(10, 0, 0, 0), 3, fps=90, tc_rate=30, drop_frame=False)
    with pytest.raises(TimecodeError, match="subframe"):
        mocap_frame_index(np.array([_pack(10, 0, 0, 0)] * 2), np.array([0, -1]), fps=90, tc_rate=30, drop_frame=False)
    with pytest.raises(TimecodeError, match="frames"):
        mocap_frame_index(np.array([_pack(10, 0, 0, 0), _pack(10, 0, 0, 31)]), 0, fps=90, tc_rate=30, drop_frame=False)
    with pytest.raises(TimecodeError, match="does not exist in drop-frame"):
        mocap_frame_index(np.array([_pack(10, 1, 0, 0)]), 0, fps=89.91, tc_rate=30, drop_frame=True)
    with pytest.raises(TimecodeError, match="whole multiple"):
        subframes_per_frame(100, 30, False)  # 3.33 mocap frames per timecode frame
    with pytest.raises(TimecodeError, match="whole multiple"):
        subframes_per_frame(90, 30, True)  # 90 fps is not locked to 29.97 timecode
    with pytest.raises(TimecodeError, match="uint32"):
        mocap_frame_index(np.array([-1]), 0, fps=90, tc_rate=30, drop_frame=False)
    with pytest.raises(TimecodeError, match="integers"):
        mocap_frame_index(np.array([1.5]), 0, fps=90, tc_rate=30, drop_frame=False)


def test_midnight_wrap_is_unwrapped():
    fps, rate = 90, 30
    modulus = frames_per_day(rate, False) * subframes_per_frame(fps, rate, False)
    counts = np.arange(frames_per_day(rate, False) - 10, frames_per_day(rate, False) + 10)
    packed = np.array([_pack(*smpte(int(n), rate, False)) for n in counts], dtype=np.uint32)
    idx = mocap_frame_index(np.repeat(packed, 3), np.tile([0, 1, 2], len(packed)), fps, rate, False)
    assert np.any(np.diff(idx) < 0)  # 23:59:59:29.2 -> 00:00:00:00.0
    u = unwrap_counter(idx, modulus)
    assert np.all(np.diff(u) == 1)
    assert np.array_equal(unwrap_counter(u[::-1], modulus), u[::-1])  # going back: nothing to undo
    with pytest.raises(ValueError):
        unwrap_counter(np.zeros((2, 2)), 10)
