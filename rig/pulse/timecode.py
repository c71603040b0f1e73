"""SMPTE timecode as NatNet carries it, and a monotonic mocap frame index from timecode + subframe.

With an LTC source on the eSync 2, Motive stamps every frame with the SMPTE timecode of
the reference (``HH:MM:SS:FF``) and a *subframe*, the index of the mocap frame within that
timecode frame (90 fps on 30 fps timecode: subframes 0, 1, 2). NatNet packs the timecode
as ``hh<<24 | mm<<16 | ss<<8 | ff`` in a ``uint32`` and sends the subframe next to it
(``../shared/reference/sync-and-recording.md`` §2.2)::

    >>> tc = decode_timecode(0x0A00_0102)                 # packed as NatNet sends it
    >>> tc, str(tc)
    (Timecode(hours=10, minutes=0, seconds=1, frames=2), '10:00:01:02')
    >>> timecode_to_frames(tc, 30, drop_frame=False)       # frames since 00:00:00:00
    1080032
    >>> timecode_to_seconds(tc, 30, drop_frame=False)
    36001.066666666666
    >>> mocap_frame_index(tc.pack(), 2, fps=90, tc_rate=30, drop_frame=False)   # 1080032 × 3 + 2
    3240098

Drop-frame (29.97 fps, ``;`` before the frames): the frame *numbers* 0 and 1 are skipped
at the start of every minute except every tenth, so that the label keeps up with the
wall clock (108 frames an hour); the frames themselves all exist. 59.94 DF skips 0–3::

    >>> frames_to_timecode(1800, 30, drop_frame=True).format(drop_frame=True)  # 00:00:59;29 + 1
    '00:01:00;02'
    >>> validate_timecode(Timecode(0, 1, 0, 0), 30, drop_frame=True)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    rig.pulse.timecode.TimecodeError: frames: 00:01:00;00 does not exist in drop-frame timecode (frames 0-1 ...)

``mocap_frame_index`` is ``frame_count(timecode) × subframes_per_frame + subframe``: a
counter of mocap frames, monotonic through a take (apart from the midnight wrap, which
:func:`unwrap_counter` removes), that differs from NatNet's frame number by a constant. It
resolves the integer ambiguities left by pulse edges (which frame a pulse belongs to)
without host clocks, and it survives a Motive restart that resets the frame number.

Why not the PyPI ``timecode`` package (1.5.1)? Its drop-frame labels are right, but it
accepts impossible timecodes silently (``00:01:00;00`` becomes ``00:00:59;29``, ``ff=35``
at 30 fps is taken as one second and five frames, ``25:00:00:00`` is accepted), counts
frames from 1, and its ``to_realtime()`` is one frame late (``00:00:00:00`` → 0.0333 s). The
arithmetic is a few lines; it is written here, with validation, for scalars and arrays.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.pulse.errors import PulseError

__all__ = [
    "Timecode",
    "TimecodeError",
    "decode_timecode",
    "encode_timecode",
    "validate_timecode",
    "timecode_to_frames",
    "frames_to_timecode",
    "timecode_to_seconds",
    "timecode_rate",
    "frames_per_day",
    "subframes_per_frame",
    "mocap_frame_index",
    "unwrap_counter",
]


class TimecodeError(PulseError, ValueError):
    """An invalid timecode or rate. ``field`` names what is wrong (``hours``, ``minutes``,
    ``seconds``, ``frames``, ``subframe``, ``rate``, ``packed``)."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


@dataclass(frozen=True, slots=True)
class Timecode:
    """An SMPTE timecode label ``hours:minutes:seconds:frames`` (not validated until asked)."""

    hours: int
    minutes: int
    seconds: int
    frames: int

    def pack(self) -> int:
        """The NatNet ``uint32``: ``hh<<24 | mm<<16 | ss<<8 | ff``."""
        for name in ("hours", "minutes", "seconds", "frames"):
            v = getattr(self, name)
            if not 0 <= v <= 255:
                raise TimecodeError(name, f"{v} does not fit the byte NatNet packs it in")
        return (self.hours << 24) | (self.minutes << 16) | (self.seconds << 8) | self.frames

    def format(self, drop_frame: bool = False) -> str:
        """``HH:MM:SS:FF`` (``HH:MM:SS;FF`` for drop-frame, the usual convention)."""
        sep = ";" if drop_frame else ":"
        return f"{self.hours:02d}:{self.minutes:02d}:{self.seconds:02d}{sep}{self.frames:02d}"

    def __str__(self) -> str:
        return self.format()

    @classmethod
    def parse(cls, text: str) -> Timecode:
        """From ``HH:MM:SS:FF`` or ``HH:MM:SS;FF`` (also ``.`` or ``,`` before the frames)."""
        m = re.fullmatch(r"\s*(\d{1,3}):(\d{1,3}):(\d{1,3})[:;.,](\d{1,3})\s*", text)
        if not m:
            raise TimecodeError("packed", f"{text!r} is not HH:MM:SS:FF")
        return cls(*(int(g) for g in m.groups()))


def _check_rate(rate: int, drop_frame: bool) -> int:
    if isinstance(rate, bool) or not isinstance(rate, int | np.integer) or not 1 <= rate <= 255:
        raise TimecodeError(
            "rate", f"the timecode rate is a whole number of frames per second (24, 25, 30, ...), got {rate!r}"
        )
    if drop_frame and rate % 30:
        raise TimecodeError("rate", f"drop-frame timecode exists at 30 (29.97) and 60 (59.94) only, not {rate}")
    return int(rate)


def _dropped(rate: int) -> int:
    return rate // 15  # frame numbers skipped per minute: 2 at 30, 4 at 60


def timecode_rate(rate: int, drop_frame: bool, ntsc: bool | None = None) -> Fraction:
    """The real frames per second of a timecode: ``rate`` × 1000/1001 for NTSC (drop-frame is NTSC)."""
    rate = _check_rate(rate, drop_frame)
    if ntsc is None:
        ntsc = drop_frame
    if drop_frame and not ntsc:
        raise TimecodeError("rate", "drop-frame timecode runs at an NTSC rate (ntsc=True)")
    return Fraction(rate * 1000, 1001) if ntsc else Fraction(rate)


def frames_per_day(rate: int, drop_frame: bool) -> int:
    """Timecode frames from 00:00:00:00 to 24:00:00:00 (2 589 408 at 29.97 DF, 2 592 000 at 30)."""
    rate = _check_rate(rate, drop_frame)
    n = 86_400 * rate
    return n - 144 * 9 * _dropped(rate) if drop_frame else n


def decode_timecode(packed: int) -> Timecode:
    """The label in NatNet's ``uint32`` (not validated; see :func:`validate_timecode`)."""
    if isinstance(packed, bool) or not isinstance(packed, int | np.integer) or not 0 <= packed <= 0xFFFFFFFF:
        raise TimecodeError("packed", f"a packed timecode is a uint32, got {packed!r}")
    p = int(packed)
    return Timecode((p >> 24) & 0xFF, (p >> 16) & 0xFF, (p >> 8) & 0xFF, p & 0xFF)


def encode_timecode(tc: Timecode) -> int:
    """NatNet's ``uint32`` for a label (:meth:`Timecode.pack`)."""
    return tc.pack()


def _as_timecode(tc: Timecode | int | str) -> Timecode:
    if isinstance(tc, Timecode):
        return tc
    if isinstance(tc, str):
        return Timecode.parse(tc)
    return decode_timecode(tc)


def validate_timecode(tc: Timecode | int | str, rate: int, drop_frame: bool) -> Timecode:
    """Check a label exists at this rate (hh < 24, mm < 60, ss < 60, ff < rate, DF skips); return it."""
    t = _as_timecode(tc)
    rate = _check_rate(rate, drop_frame)
    label = t.format(drop_frame)
    if not 0 <= t.hours < 24:
        raise TimecodeError("hours", f"{label}: hours must be 0-23")
    if not 0 <= t.minutes < 60:
        raise TimecodeError("minutes", f"{label}: minutes must be 0-59")
    if not 0 <= t.seconds < 60:
        raise TimecodeError("seconds", f"{label}: seconds must be 0-59")
    if not 0 <= t.frames < rate:
        raise TimecodeError("frames", f"{label}: frames must be 0-{rate - 1} at {rate} fps timecode")
    d = _dropped(rate)
    if drop_frame and t.seconds == 0 and t.minutes % 10 and t.frames < d:
        raise TimecodeError(
            "frames",
            f"{label} does not exist in drop-frame timecode (frames 0-{d - 1} are skipped at minute {t.minutes})",
        )
    return t


def timecode_to_frames(tc: Timecode | int | str, rate: int, drop_frame: bool) -> int:
    """Frames since 00:00:00:00 of a (validated) label: its frame count within the day."""
    t = validate_timecode(tc, rate, drop_frame)
    count = ((t.hours * 60 + t.minutes) * 60 + t.seconds) * rate + t.frames
    if drop_frame:
        minutes = t.hours * 60 + t.minutes
        count -= _dropped(rate) * (minutes - minutes // 10)
    return count


def frames_to_timecode(count: int, rate: int, drop_frame: bool) -> Timecode:
    """The label of frame ``count`` since 00:00:00:00 (wrapping at 24 h; negative counts wrap back)."""
    rate = _check_rate(rate, drop_frame)
    count = int(count) % frames_per_day(rate, drop_frame)
    if drop_frame:
        d = _dropped(rate)
        per_10min = rate * 600 - 9 * d
        per_min = rate * 60 - d
        tens, rest = divmod(count, per_10min)
        count += 9 * d * tens + (d * ((rest - d) // per_min) if rest >= d else 0)
    total_s, ff = divmod(count, rate)
    return Timecode(total_s // 3600, (total_s // 60) % 60, total_s % 60, ff)


def timecode_to_seconds(tc: Timecode | int | str, rate: int, drop_frame: bool, *, ntsc: bool | None = None) -> float:
    """Seconds since 00:00:00:00 at the real frame rate (drop-frame and ``ntsc`` labels: × 1001/1000)."""
    frames = timecode_to_frames(tc, rate, drop_frame)
    return float(Fraction(frames) / timecode_rate(rate, drop_frame, ntsc))


def subframes_per_frame(fps: float, tc_rate: int, drop_frame: bool, *, ntsc: bool | None = None) -> int:
    """Mocap frames per timecode frame (90 fps on 30 fps timecode: 3; 89.91 on 29.97 DF: 3).

    The mocap rate must be a whole multiple of the timecode's real rate (as eSync 2 makes it
    when it locks to the same reference); otherwise the subframe count varies from frame to
    frame and (timecode, subframe) is not a frame counter: :class:`TimecodeError`.
    """
    real = float(timecode_rate(tc_rate, drop_frame, ntsc))
    if not (fps > 0):
        raise TimecodeError("rate", f"fps must be positive, got {fps!r}")
    ratio = float(fps) / real
    n = round(ratio)
    # NTSC rates are written rounded (89.91 for 90000/1001): allow that, not more.
    if n < 1 or abs(ratio - n) > 1e-4 * n:
        raise TimecodeError(
            "rate",
            f"{fps} fps is not a whole multiple of the {real:.6g} fps timecode ({ratio:.6f} mocap frames per frame)",
        )
    return n


def mocap_frame_index(timecode, subframe, fps: float, tc_rate: int, drop_frame: bool, *, ntsc: bool | None = None):
    """A mocap frame counter from NatNet's (``Timecode``, ``TimecodeSubframe``): frames × subframes + subframe.

    ``timecode``: packed ``uint32`` values (a scalar, or an array for a whole take), a
    :class:`Timecode`, or a label string; ``subframe`` alike (scalar or array). Every label
    is validated (:class:`TimecodeError` names the first bad one) and every subframe must be
    below :func:`subframes_per_frame`. Returns an ``int`` for scalars, else an ``int64``
    array. Monotonic (+1 per mocap frame) except at midnight: see :func:`unwrap_counter`
    with modulus ``frames_per_day(tc_rate, drop_frame) × subframes_per_frame(...)``.
    """
    n_sub = subframes_per_frame(fps, tc_rate, drop_frame, ntsc=ntsc)
    rate = _check_rate(tc_rate, drop_frame)
    scalar = np.ndim(timecode) == 0 and np.ndim(subframe) == 0
    if scalar:
        frames = timecode_to_frames(
            _as_timecode(timecode if not isinstance(timecode, np.generic) else int(timecode)), rate, drop_frame
        )
        sub = int(subframe)
        if not 0 <= sub < n_sub:
            raise TimecodeError("subframe", f"subframe {sub} at {fps} fps on {rate} fps timecode must be 0-{n_sub - 1}")
        return frames * n_sub + sub
    packed = np.asarray(timecode)
    if packed.dtype.kind not in "iu":
        raise TimecodeError("packed", f"an array of packed timecodes must be integers, got dtype {packed.dtype}")
    p = packed.astype(np.int64)
    if np.any((p < 0) | (p > 0xFFFFFFFF)):
        bad = int(p[(p < 0) | (p > 0xFFFFFFFF)].flat[0])
        raise TimecodeError("packed", f"a packed timecode is a uint32, got {bad}")
    hh, mm, ss, ff = (p >> 24) & 0xFF, (p >> 16) & 0xFF, (p >> 8) & 0xFF, p & 0xFF
    d = _dropped(rate)
    bad = (hh >= 24) | (mm >= 60) | (ss >= 60) | (ff >= rate)
    if drop_frame:
        bad |= (ss == 0) & (mm % 10 != 0) & (ff < d)
    if np.any(bad):
        validate_timecode(int(p[bad].flat[0]), rate, drop_frame)  # raises, naming the field
    sub = np.asarray(subframe, dtype=np.int64)
    if np.any((sub < 0) | (sub >= n_sub)):
        s = int(sub[(sub < 0) | (sub >= n_sub)].flat[0])
        raise TimecodeError("subframe", f"subframe {s} at {fps} fps on {rate} fps timecode must be 0-{n_sub - 1}")
    count = ((hh * 60 + mm) * 60 + ss) * rate + ff
    if drop_frame:
        minutes = hh * 60 + mm
        count = count - d * (minutes - minutes // 10)
    return count * n_sub + sub


def unwrap_counter(values, modulus: int) -> np.ndarray:
    """Undo the wraps of a counter that restarts at ``modulus`` (timecode at midnight).

    A step down by more than half the modulus is taken as one wrap. Returns ``int64``.

    >>> unwrap_counter([7775998, 7775999, 0, 1], 7776000).tolist()
    [7775998, 7775999, 7776000, 7776001]
    """
    v = np.asarray(values, dtype=np.int64)
    if v.ndim != 1:
        raise ValueError(f"unwrap_counter takes a 1-D sequence, got shape {v.shape}")
    if modulus <= 0:
        raise ValueError(f"modulus must be positive, got {modulus!r}")
    if len(v) < 2:
        return v.copy()
    step = np.diff(v)
    wraps = np.concatenate([[0], np.cumsum((step < -modulus // 2).astype(np.int64) - (step > modulus // 2))])
    return v + wraps * np.int64(modulus)
