"""SMPTE linear timecode (LTC) on an audio channel, decoded by libltc through ctypes.

The sync generator's LTC goes to the eSync 2 (Motive stamps every frame with it) and to a
spare input of the audio interface; decoding that input places every timecode frame on
the audio sample axis (``../shared/reference/sync-and-recording.md`` §3.4). Streaming, in
the style of :class:`rig.pulse.edges.EdgeDetector`::

    >>> dec = LtcDecoder(48_000, fps="30")             # x: 3 s of a recorded LTC channel  # doctest: +SKIP
    >>> parts = [dec.feed(x[i:i + 48_000], i) for i in range(0, len(x), 48_000)]  # doctest: +SKIP
    >>> frames = LtcFrames.concatenate(parts + [dec.flush()])                      # doctest: +SKIP
    >>> frames.labels()[:2], frames.start[:2].round(3)                            # doctest: +SKIP
    (['10:00:00:00', '10:00:00:01'], array([   0., 1600.]))
    >>> int(frames.count[0]), frames.rate, frames.jumps   # count: frames since 00:00:00:00  # doctest: +SKIP
    (1080000, Fraction(30, 1), 0)
    >>> frames.index_at(2000.0)                           # the frame in progress there  # doctest: +SKIP
    1

The decoder. libltc (x42/libltc; Debian ``libltc11``, 1.3.2, LGPL-3) has no maintained
Python binding (PyPI has ``python-ltc`` 0.0.3 of 2017, a stub decoder, and ``ltc-reader``, a
pure-Python zero-crossing decoder for 48 kHz only: reference §3.4), so this module
declares the few functions it uses with ctypes, with
the struct layouts of its ``ltc.h`` (checked against the C compiler's ``sizeof`` and
``offsetof`` for 1.3.2: ``LTCFrame`` 12 bytes, ``LTCFrameExt`` 368 with ``off_start`` at
16 and ``volume`` at 360, ``SMPTETimecode`` 13): ``ltc_decoder_create(apv, queue)``,
``ltc_decoder_write_float`` (1.3.2 also takes uint8, double, s16 and u16; the float one
maps each sample to ``128 + x·127`` truncated to 8 bits, so input is clipped to ±1 first),
``ltc_decoder_read`` into ``LTCFrameExt``, ``ltc_frame_to_time`` into ``SMPTETimecode`` and
``ltc_decoder_free``. A missing library raises :class:`LtcLibraryError`, naming the
Debian package. Big-endian machines are refused (the bit-field layout differs there).

Positions. libltc's ``off_start`` is "the approximate sample in the stream corresponding to
the start of the LTC frame" (ltc.h): it points at the transition that begins bit 0, as the
first sample at which libltc's comparator saw it (the signal past *half its tracked peak*,
on libltc's 8-bit copy of the input), moved by libltc's running bit-period bookkeeping
(``biphase_decode2`` in decoder.c); ``off_end`` is the sample before the one at which it
saw the transition that ends bit 79, the end of the sync word. Both are integers.
Against the encoder of :mod:`rig.sim.ltc` (−10 dBFS, 40 µs rise) ``off_start`` lies
−1.8 to +3.2 samples from the true start at 48 kHz and 44.1 kHz, every rate; for the
first frame after a start it is a guess that depends on where the first write began.

This module therefore locates each frame from the samples themselves: every bit boundary
of the frame (a transition is always there) is found where the signal crosses the frame's
mid level (the root of the cubic through the four samples around the crossing: linear
interpolation is biased by up to 0.016 sample on a step this short), the boundaries are
numbered from ``off_end`` (the sync word's end is where libltc is sure), and a straight
line through the 80 of them gives ``start`` (boundary 0) and ``end`` (boundary 80, where
the next frame begins). Measured against the encoder's true frame starts over 10 s
(−70 dBFS noise; with a word-clock drift so that the starts fall on every sub-sample
phase): rms 0.0024 sample, max 0.004, at 24, 25, 29.97 DF and 30 fps, 48 and 44.1 kHz; the
first frame of a stream, whose leading samples may be missing, to ~0.012. Through
PortAudio, JACK and a PCM_24 file (``tests/test_ltc.py``) within 0.02. A converter's
band-limited edges will do somewhat worse, still a small fraction of a sample. Where the
fit is not possible (fewer than 40 boundaries found, a bit period 1 % off the rate, a
reversed frame) ``start``/``end`` are libltc's ``off_start``/``off_end + 1`` and
:attr:`LtcStats.unrefined` counts them. Positions do not depend on how the input was cut
into chunks (bit for bit).

Counts. ``count`` is frames since 00:00:00:00 of the frame's label at the rate
(drop-frame aware: 29.97 DF labels skip ``;00`` and ``;01`` at every minute but the
tenth), by :func:`rig.pulse.timecode.timecode_to_frames`. A frame whose label does not
exist at the rate (a corrupt frame that still ended in a sync word) is dropped and counted
(:attr:`LtcStats.invalid`). A frame whose count is not its predecessor's + 1 (a jump of
the generator, samples lost, a splice) is kept and counted (:attr:`LtcStats.jumps`,
:attr:`LtcFrames.jumps`); the midnight wrap is not a jump.

Rates: ``fps`` is one of :data:`LTC_RATES` (``"24"``, ``"25"``, ``"29.97df"``, ``"30"``), or
``None`` to detect it from the first frame: 29.97 drop-frame when its drop-frame flag (bit
10) is set, else the one of 24, 25, 30 whose frame length is nearest ``off_end − off_start
+ 1`` samples (the three are 4 % or more apart). 29.97 non-drop and 23.976 fps LTC are not
supported (they would be taken for 30 and 24).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import sys
import threading
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from rig.devices.url import LTC_RATES  # the rates this module decodes, and the URL key ltc_rate accepts
from rig.pulse.timecode import Timecode, TimecodeError, frames_per_day, timecode_to_frames

from rig.pulse.errors import PulseError

__all__ = [
    "LTC_RATES",
    "DEBIAN_PACKAGE",
    "LtcFrames",
    "LtcDecoder",
    "LtcStats",
    "LtcLibraryError",
    "ltc_rate",
    "decode_ltc",
    "load_libltc",
]

log = logging.getLogger(__name__)

#: The Debian package with the shared library.
DEBIAN_PACKAGE = "libltc11"
FRAME_BITS = 80
_LIBRARY_NAMES = ("libltc.so.11", "libltc.so")  # tried after ctypes.util.find_library("ltc")
_QUEUE = 32  # libltc's ring of decoded frames; fed at most _FEED_FRAMES frames' worth between reads
_FEED_FRAMES = 8


class LtcLibraryError(PulseError, OSError):
    """libltc could not be loaded (or is not usable on this machine)."""


def ltc_rate(rate: str | int | Fraction) -> tuple[int, bool, Fraction]:
    """``(nominal fps of the labels, drop_frame, real rate)`` of ``"24"``, ``"25"``, ``"29.97df"`` or ``"30"``.

    ``Fraction(30000, 1001)`` is 29.97 drop-frame; 24, 25, 30 as integers or Fractions too.
    """
    if isinstance(rate, Fraction):
        name = (
            "29.97df"
            if rate == Fraction(30_000, 1001)
            else (str(rate.numerator) if rate.denominator == 1 else str(rate))
        )
    elif isinstance(rate, bool) or not isinstance(rate, str | int):
        raise ValueError(f"an LTC rate is one of {', '.join(LTC_RATES)}, got {rate!r}")
    else:
        name = str(rate).strip().lower()
    if name not in LTC_RATES:
        raise ValueError(f"LTC rate {rate!r} is not one of {', '.join(LTC_RATES)}")
    if name == "29.97df":
        return 30, True, Fraction(30_000, 1001)
    return int(name), False, Fraction(int(name))


# ---------------------------------------------------------------------------- libltc through ctypes


class _LTCFrame(ctypes.Structure):
    """``struct LTCFrame`` of ltc.h (little-endian version): 80 bits in three 32-bit bit-field units."""

    _fields_ = [
        ("frame_units", ctypes.c_uint, 4),
        ("user1", ctypes.c_uint, 4),
        ("frame_tens", ctypes.c_uint, 2),
        ("dfbit", ctypes.c_uint, 1),
        ("col_frame", ctypes.c_uint, 1),
        ("user2", ctypes.c_uint, 4),
        ("secs_units", ctypes.c_uint, 4),
        ("user3", ctypes.c_uint, 4),
        ("secs_tens", ctypes.c_uint, 3),
        ("biphase_mark_phase_correction", ctypes.c_uint, 1),
        ("user4", ctypes.c_uint, 4),
        ("mins_units", ctypes.c_uint, 4),
        ("user5", ctypes.c_uint, 4),
        ("mins_tens", ctypes.c_uint, 3),
        ("binary_group_flag_bit0", ctypes.c_uint, 1),
        ("user6", ctypes.c_uint, 4),
        ("hours_units", ctypes.c_uint, 4),
        ("user7", ctypes.c_uint, 4),
        ("hours_tens", ctypes.c_uint, 2),
        ("binary_group_flag_bit1", ctypes.c_uint, 1),
        ("binary_group_flag_bit2", ctypes.c_uint, 1),
        ("user8", ctypes.c_uint, 4),
        ("sync_word", ctypes.c_uint, 16),
    ]


class _LTCFrameExt(ctypes.Structure):
    """``struct LTCFrameExt``: the frame, its sample offsets, direction, per-bit timing and level."""

    _fields_ = [
        ("ltc", _LTCFrame),
        ("off_start", ctypes.c_longlong),  # ltc_off_t
        ("off_end", ctypes.c_longlong),
        ("reverse", ctypes.c_int),
        ("biphase_tics", ctypes.c_float * FRAME_BITS),
        ("sample_min", ctypes.c_ubyte),
        ("sample_max", ctypes.c_ubyte),
        ("volume", ctypes.c_double),
    ]


class _SMPTETimecode(ctypes.Structure):
    """``struct SMPTETimecode``: the label in decimal, and the SMPTE 309M date (unused here)."""

    _fields_ = [
        ("timezone", ctypes.c_char * 6),
        ("years", ctypes.c_ubyte),
        ("months", ctypes.c_ubyte),
        ("days", ctypes.c_ubyte),
        ("hours", ctypes.c_ubyte),
        ("mins", ctypes.c_ubyte),
        ("secs", ctypes.c_ubyte),
        ("frame", ctypes.c_ubyte),
    ]


_SIZES = {_LTCFrame: 12, _LTCFrameExt: 368, _SMPTETimecode: 13}  # sizeof() in libltc 1.3.2 on x86-64/aarch64
_lib = None
_lib_lock = threading.Lock()


def load_libltc() -> ctypes.CDLL:
    """The loaded libltc with the signatures this module uses (once per process); :class:`LtcLibraryError` if not."""
    global _lib
    with _lib_lock:
        if _lib is not None:
            return _lib
        if sys.byteorder != "little":
            raise LtcLibraryError("libltc's LTCFrame bit fields are declared here for little-endian machines only")
        for struct, size in _SIZES.items():
            if ctypes.sizeof(struct) != size:
                raise LtcLibraryError(
                    f"ctypes lays out {struct.__name__[1:]} in {ctypes.sizeof(struct)} bytes, libltc in {size}"
                )
        names = [n for n in (ctypes.util.find_library("ltc"), *_LIBRARY_NAMES) if n]
        errors = []
        lib = None
        for name in names:
            try:
                lib = ctypes.CDLL(name)
                break
            except OSError as exc:
                errors.append(f"{name}: {exc}")
        if lib is None:
            raise LtcLibraryError(
                f"libltc (the LTC decoder) is not installed: install the Debian package {DEBIAN_PACKAGE} "
                f"(apt-get install {DEBIAN_PACKAGE}; ./setup.sh does it); tried {', '.join(names)}"
                + (f" ({'; '.join(errors)})" if errors else "")
            )
        try:
            lib.ltc_decoder_create.restype = ctypes.c_void_p
            lib.ltc_decoder_create.argtypes = [ctypes.c_int, ctypes.c_int]
            lib.ltc_decoder_free.restype = ctypes.c_int
            lib.ltc_decoder_free.argtypes = [ctypes.c_void_p]
            lib.ltc_decoder_write_float.restype = None
            lib.ltc_decoder_write_float.argtypes = [
                ctypes.c_void_p,
                ctypes.POINTER(ctypes.c_float),
                ctypes.c_size_t,
                ctypes.c_longlong,
            ]
            lib.ltc_decoder_read.restype = ctypes.c_int
            lib.ltc_decoder_read.argtypes = [ctypes.c_void_p, ctypes.POINTER(_LTCFrameExt)]
            lib.ltc_frame_to_time.restype = None
            lib.ltc_frame_to_time.argtypes = [ctypes.POINTER(_SMPTETimecode), ctypes.POINTER(_LTCFrame), ctypes.c_int]
        except AttributeError as exc:
            raise LtcLibraryError(f"{name} lacks a libltc function ({exc}); libltc >= 1.3 is needed") from None
        _lib = lib
        return lib


# ---------------------------------------------------------------------------- results


@dataclass(frozen=True)
class LtcFrames:
    """Decoded LTC frames, in the order they were found (see the module docstring for each field).

    ``start``/``end``: float64 sample positions (in the caller's count) of the frame's first
    transition and of the transition that ends it; ``count``: int64 frames since
    00:00:00:00 of its label; ``rate``: the real rate (``Fraction(30000, 1001)`` for 29.97 DF,
    ``None`` while undetected: then there are no frames); ``reverse``: bool, played backwards;
    ``off_start``: libltc's integer offset of the frame start, as it gave it (for the first
    frame after a start or a gap it is libltc's guess, which depends on where the first write began);
    ``volume_dbfs``: libltc's level estimate of the frame (from its 8-bit copy).
    """

    start: np.ndarray
    end: np.ndarray
    count: np.ndarray
    rate: Fraction | None
    drop_frame: bool
    reverse: np.ndarray
    off_start: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    volume_dbfs: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def empty(cls, rate: Fraction | None = None, drop_frame: bool = False) -> LtcFrames:
        return cls(
            np.zeros(0),
            np.zeros(0),
            np.zeros(0, np.int64),
            rate,
            drop_frame,
            np.zeros(0, bool),
            np.zeros(0, np.int64),
            np.zeros(0),
        )

    @classmethod
    def concatenate(cls, parts: list[LtcFrames]) -> LtcFrames:
        """One LtcFrames of several in order (e.g. the chunks of a stream, or the files of a take).

        Parts without frames are skipped; the others must agree on the rate and drop-frame.
        """
        full = [p for p in parts if len(p)]
        if not full:
            rated = [p for p in parts if p.rate is not None]
            return cls.empty(rated[0].rate if rated else None, rated[0].drop_frame if rated else False)
        rates = {(p.rate, p.drop_frame) for p in full}
        if len(rates) > 1:
            raise ValueError(f"cannot concatenate LTC decoded at different rates: {sorted(map(str, rates))}")
        joined = {
            name: np.concatenate([getattr(p, name) for p in full])
            for name in ("start", "end", "count", "reverse", "off_start", "volume_dbfs")
        }
        return cls(rate=full[0].rate, drop_frame=full[0].drop_frame, **joined)

    def __len__(self) -> int:
        return len(self.count)

    @property
    def nominal(self) -> int | None:
        """Frames per second the labels count (24, 25 or 30), or ``None`` while the rate is unknown."""
        return None if self.rate is None else math.ceil(self.rate)

    @property
    def jumps(self) -> int:
        """Frames whose count is not their predecessor's + 1 (the midnight wrap excepted; backwards ones: − 1)."""
        if len(self) < 2:
            return 0
        step = np.where(self.reverse[1:], -1, 1)
        return int(np.count_nonzero((np.diff(self.count) - step) % frames_per_day(self.nominal, self.drop_frame)))

    def timecodes(self) -> list[Timecode]:
        """The frames' labels as :class:`rig.pulse.timecode.Timecode`."""
        return [_label(int(c), self.nominal, self.drop_frame) for c in self.count]

    def labels(self) -> list[str]:
        """``HH:MM:SS:FF`` per frame (``HH:MM:SS;FF`` for drop-frame)."""
        return [t.format(self.drop_frame) for t in self.timecodes()]

    def index_at(self, position) -> np.ndarray | int:
        """The index of the decoded frame in progress at sample ``position`` (``start <= position < end``), or −1."""
        p = np.asarray(position, dtype=np.float64)
        if not len(self):
            out = np.full(np.shape(p), -1, np.int64)
        else:
            order = np.argsort(self.start, kind="stable")
            i = np.searchsorted(self.start[order], p, side="right") - 1
            idx = np.where(i >= 0, order[np.maximum(i, 0)], -1)
            out = np.where((idx >= 0) & (p < self.end[np.maximum(idx, 0)]), idx, -1)
        return int(out) if np.ndim(out) == 0 else out


def _label(count: int, nominal: int, drop_frame: bool) -> Timecode:
    from rig.pulse.timecode import frames_to_timecode

    return frames_to_timecode(count, nominal, drop_frame)


@dataclass(frozen=True)
class LtcStats:
    """What an :class:`LtcDecoder` has seen: ``frames`` kept, ``jumps`` (count ≠ predecessor + 1),
    ``invalid`` (labels that do not exist at the rate: dropped), ``reverse`` frames, ``unrefined``
    (positions left at libltc's integers), ``gaps`` (discontinuities in the fed positions: each
    restarts libltc), ``samples`` fed, and ``volume_dbfs`` (median of libltc's level estimates)."""

    frames: int = 0
    jumps: int = 0
    invalid: int = 0
    reverse: int = 0
    unrefined: int = 0
    gaps: int = 0
    samples: int = 0
    volume_dbfs: float = math.nan


# ---------------------------------------------------------------------------- the decoder


class LtcDecoder:
    """Streaming LTC decoder: ``feed(chunk, first_position) -> LtcFrames``, then ``flush()``.

    ``sample_rate`` in Hz; ``fps`` one of :data:`LTC_RATES` or ``None`` to detect it from the
    first frame. ``chunk`` is one channel (any float dtype, full scale ±1; it is clipped to
    ±1 for libltc); ``first_position`` the position of its first sample in the caller's
    count. A chunk that does not continue the previous one restarts libltc (a gap). Frames
    are reported as soon as their sync word has been fed, whatever the chunking: feeding a
    signal in any partition gives the same frames, bit for bit. Not thread-safe.
    """

    def __init__(self, sample_rate: int, fps: str | int | Fraction | None = None):
        self._lib = load_libltc()
        if not sample_rate > 0:
            raise ValueError(f"sample_rate must be positive, got {sample_rate!r}")
        self.sample_rate = int(sample_rate)
        self.nominal: int | None = None
        self.drop_frame = False
        self.rate: Fraction | None = None
        if fps is not None:
            self.nominal, self.drop_frame, self.rate = ltc_rate(fps)
        # libltc only seeds its bit-period tracking with this: in the ballpark is enough (ltc.h)
        self._apv = int(round(self.sample_rate / (float(self.rate) if self.rate else 25.0)))
        self._decoder = None
        self._new_decoder()
        self._frame = _LTCFrameExt()
        self._time = _SMPTETimecode()
        # The last few frames' samples, for the sub-sample positions (a frame is reported after its last bit).
        self._keep = int(3 * self.sample_rate / 24) + 64
        self._hist = np.zeros(0)
        self._hist_start = 0
        self._next: int | None = None
        self._last_count: int | None = None
        self._counts = dict(frames=0, jumps=0, invalid=0, reverse=0, unrefined=0, gaps=0, samples=0)
        self._volumes: list[float] = []

    def _new_decoder(self) -> None:
        if self._decoder:
            self._lib.ltc_decoder_free(self._decoder)
        self._decoder = self._lib.ltc_decoder_create(self._apv, _QUEUE)
        if not self._decoder:
            raise MemoryError("ltc_decoder_create failed")

    def close(self) -> None:
        """Free libltc's decoder (also done when the object goes)."""
        if getattr(self, "_decoder", None):
            self._lib.ltc_decoder_free(self._decoder)
            self._decoder = None

    def __del__(self) -> None:
        self.close()

    def __enter__(self) -> LtcDecoder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def stats(self) -> LtcStats:
        vol = float(np.median(self._volumes)) if self._volumes else math.nan
        return LtcStats(**self._counts, volume_dbfs=vol)

    def feed(self, chunk, first_position: int) -> LtcFrames:
        """Decode the next samples; returns the frames completed in them."""
        if self._decoder is None:
            raise ValueError("the decoder is closed")
        x = np.asarray(chunk, dtype=np.float64).reshape(-1)
        first_position = int(first_position)
        if not len(x):
            return LtcFrames.empty(self.rate, self.drop_frame)
        if self._next is not None and first_position != self._next:
            log.info("LTC input jumps from position %d to %d: the decoder restarts", self._next, first_position)
            self._counts["gaps"] += 1
            self._new_decoder()
            self._hist = np.zeros(0)
            self._last_count = None
        if not len(self._hist):
            self._hist_start = first_position
        self._next = first_position + len(x)
        self._counts["samples"] += len(x)
        self._hist = np.concatenate([self._hist, x])
        pcm = np.ascontiguousarray(np.clip(x, -1.0, 1.0), dtype=np.float32)
        found: list[tuple] = []
        step = _FEED_FRAMES * self._apv  # keep libltc's queue from overflowing between reads
        for a in range(0, len(pcm), step):
            piece = pcm[a : a + step]
            self._lib.ltc_decoder_write_float(
                self._decoder, piece.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), len(piece), first_position + a
            )
            while self._lib.ltc_decoder_read(self._decoder, ctypes.byref(self._frame)) == 1:
                found.append(self._take())
        out = self._frames(found)
        if len(self._hist) > self._keep:
            cut = len(self._hist) - self._keep
            self._hist = self._hist[cut:]
            self._hist_start += cut
        return out

    def flush(self) -> LtcFrames:
        """The end of the input: a frame is complete only with its sync word, so nothing is pending."""
        return LtcFrames.empty(self.rate, self.drop_frame)

    # ------------------------------------------------------------------ per frame

    def _take(self) -> tuple:
        """(off_start, off_end, reverse, volume, hh, mm, ss, ff, dfbit) of the frame just read."""
        f = self._frame
        self._lib.ltc_frame_to_time(ctypes.byref(self._time), ctypes.byref(f.ltc), 0)
        t = self._time
        return (
            int(f.off_start),
            int(f.off_end),
            bool(f.reverse),
            float(f.volume),
            int(t.hours),
            int(t.mins),
            int(t.secs),
            int(t.frame),
            bool(f.ltc.dfbit),
        )

    def _detect(self, off_start: int, off_end: int, dfbit: bool) -> None:
        if dfbit:
            self.nominal, self.drop_frame, self.rate = ltc_rate("29.97df")
        else:
            spf = max(off_end - off_start + 1, 1)
            nominal = min((24, 25, 30), key=lambda n: abs(self.sample_rate / n - spf))
            self.nominal, self.drop_frame, self.rate = ltc_rate(nominal)
        log.info(
            "LTC rate detected: %s (%d samples per frame, drop-frame bit %d)", self.rate, off_end - off_start + 1, dfbit
        )

    def _frames(self, found: list[tuple]) -> LtcFrames:
        starts, ends, counts, rev, offs, vols = [], [], [], [], [], []
        for off_start, off_end, reverse, volume, hh, mm, ss, ff, dfbit in found:
            if self.rate is None:
                self._detect(off_start, off_end, dfbit)
            try:
                count = timecode_to_frames(Timecode(hh, mm, ss, ff), self.nominal, self.drop_frame)
            except TimecodeError as exc:
                self._counts["invalid"] += 1
                log.debug("LTC frame at %d dropped: %s", off_start, exc)
                continue
            refined = None if reverse else self._refine(off_start, off_end)
            if refined is None:
                self._counts["unrefined"] += 1
                refined = (float(off_start), float(off_end + 1))
            if self._last_count is not None:
                want = (self._last_count + (-1 if reverse else 1)) % frames_per_day(self.nominal, self.drop_frame)
                if count != want:
                    self._counts["jumps"] += 1
            self._last_count = count
            self._counts["frames"] += 1
            self._counts["reverse"] += int(reverse)
            self._volumes.append(volume)
            starts.append(refined[0])
            ends.append(refined[1])
            counts.append(count)
            rev.append(reverse)
            offs.append(off_start)
            vols.append(volume)
        if not counts:
            return LtcFrames.empty(self.rate, self.drop_frame)
        return LtcFrames(
            np.array(starts, np.float64),
            np.array(ends, np.float64),
            np.array(counts, np.int64),
            self.rate,
            self.drop_frame,
            np.array(rev, bool),
            np.array(offs, np.int64),
            np.array(vols, np.float64),
        )

    def _refine(self, off_start: int, off_end: int) -> tuple[float, float] | None:
        """(start, end) from the interpolated mid-level crossings at the 80 bit boundaries, or None."""
        nominal_bit = bit = self.sample_rate / (FRAME_BITS * float(self.rate))
        if bit < 4.0:
            return None
        # Anchored on off_end: the end of the sync word is where libltc is sure (its off_start is
        # a guess for the first frame after a start, and depends on how the input was cut).
        anchor = off_end + 1 - FRAME_BITS * bit
        # Up to boundary 79 only: every sample there has been fed whatever the chunking (the frame
        # was reported once the transition after bit 79 was seen), so positions do not depend on it.
        lo = max(int(math.floor(anchor - 0.5 * bit)) - self._hist_start, 0)
        hi = off_end + 1 - int(math.ceil(0.25 * bit)) - self._hist_start
        if hi - lo < FRAME_BITS * bit / 2:
            return None
        x = self._hist[lo:hi]
        mid = 0.5 * (float(x.max()) + float(x.min()))
        y = x - mid
        neg = y < 0.0
        i = np.flatnonzero(neg[1:-2] != neg[2:-1]) + 1  # crossings with a sample either side for the cubic
        p = lo + self._hist_start + i + _crossing(y[i - 1], y[i], y[i + 1], y[i + 2])
        # Boundaries lie a whole number of bits from the start; mid-bit transitions (the ones) half a bit off.
        for _ in range(2):  # the second pass re-centres on the fitted start
            b = (p - anchor) / bit
            j = np.round(b)
            ok = (np.abs(b - j) < 0.25) & (j >= 0) & (j < FRAME_BITS)
            jj, pp = j[ok], p[ok]
            if len(jj) < FRAME_BITS // 2 or np.any(np.diff(jj) < 1):  # two crossings at one boundary: noise
                return None
            jm, pm = jj.mean(), pp.mean()
            slope = float(np.dot(jj - jm, pp - pm) / np.dot(jj - jm, jj - jm))  # least squares (no outliers left)
            start = pm - slope * jm
            anchor, bit = float(start), slope
        resid = pp - (start + slope * jj)
        if np.max(np.abs(resid)) > 0.1 * bit or abs(slope / nominal_bit - 1.0) > 0.01:
            return None  # not a clean frame at this rate (a speed change, a splice inside it)
        return float(start), float(start + FRAME_BITS * slope)


def _crossing(ym1: np.ndarray, y0: np.ndarray, y1: np.ndarray, y2: np.ndarray) -> np.ndarray:
    """Where in [0, 1] the cubic through (−1, ym1), (0, y0), (1, y1), (2, y2) crosses zero (y0, y1 of opposite signs).

    Linear interpolation between y0 and y1 is biased on a transition only a few samples
    wide (up to 0.016 sample on the 40 µs raised-cosine step at 48 kHz); the cubic's root,
    found by Newton's method from the linear estimate, is within 0.003.
    """
    a1 = (-2.0 * ym1 - 3.0 * y0 + 6.0 * y1 - y2) / 6.0
    a2 = (ym1 - 2.0 * y0 + y1) / 2.0
    a3 = (-ym1 + 3.0 * y0 - 3.0 * y1 + y2) / 6.0
    linear = y0 / (y0 - y1)
    t = linear.copy()
    for _ in range(4):
        slope = a1 + t * (2.0 * a2 + 3.0 * a3 * t)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = t - (y0 + t * (a1 + t * (a2 + a3 * t))) / slope
    return np.where(np.isfinite(t) & (t >= 0.0) & (t <= 1.0), t, linear)


def decode_ltc(x, sample_rate: int, fps: str | int | Fraction | None = None, first_position: int = 0) -> LtcFrames:
    """The LTC frames of a whole recording (one channel) in one call."""
    with LtcDecoder(sample_rate, fps) as dec:
        return LtcFrames.concatenate([dec.feed(x, first_position), dec.flush()])
