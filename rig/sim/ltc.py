"""SMPTE linear timecode (LTC) as audio samples, locked to the genlock timeline.

The sync generator of the rig sends LTC both to the eSync 2 (so Motive stamps every frame
with it) and to a spare input of the audio interface. :class:`LtcSignal` is that audio
input: a pure function of the sample index, like :class:`rig.sim.headsets.HeadsetSignal`,
so blocks can be rendered in any order and from anywhere::

    >>> from rig.sim.timeline import Timeline
    >>> ltc = LtcSignal(Timeline(fps=90, sample_rate=48_000), rate="30")
    >>> x = ltc.render(0, 4800)                        # three LTC frames, float32
    >>> x.shape, x.dtype.name, round(float(abs(x).max()), 3)      # peak -10 dBFS
    ((4800,), 'float32', 0.316)
    >>> ltc.label(ltc.frame_at(0.0)), ltc.label(ltc.frame_at(1.0))
    ('10:00:00:00', '10:00:01:00')
    >>> float(ltc.frame_start_sample(ltc.start_count + 1))        # 48 000 / 30
    1600.0
    >>> import numpy as np
    >>> bool(np.array_equal(ltc.render(100, 3000), np.concatenate([ltc.render(100, 1234), ltc.render(1334, 1766)])))
    True

The frame (SMPTE ST 12-1, "12M"; the bit layout as libltc's ``ltc.h`` ``struct LTCFrame``
has it, x42/libltc src/ltc.h, and ``../shared/reference/sync-and-recording.md`` §3.4):
80 bits sent least significant bit first (BCD digits too)::

    0-3   frame units             4-7   user bits 1
    8-9   frame tens              10    drop-frame flag (29.97 DF)
    11    colour-frame flag (0)   12-15 user bits 2
    16-19 seconds units           20-23 user bits 3
    24-26 seconds tens            27    polarity correction at 24 and 30 fps (BGF0 at 25)
    28-31 user bits 4             32-35 minutes units
    36-39 user bits 5             40-42 minutes tens
    43    BGF0 at 24/30 (BGF2 at 25)    44-47 user bits 6
    48-51 hours units             52-55 user bits 7
    56-57 hours tens              58    BGF1 (timecode is wall-clock; 0 here)
    59    BGF2 at 24/30 fps (the polarity correction at 25)
    60-63 user bits 8             64-79 sync word 0011 1111 1111 1101 (bit 64 first: 0x3FFD)

The binary group flags are 0 ("no user-bits format"). The polarity correction bit is set
so that every 80-bit frame holds an even number of ones (libltc's
``ltc_frame_set_parity``): with biphase mark (a transition at every bit boundary and a
second one mid-bit for a 1) a frame then has an even number of transitions, and every
frame begins with a transition in the same direction (here: rising, from −A to +A).

Timing. Frame ``n`` of the LTC (``n = 0`` is ``start``, default ``10:00:00:00``, the
simulated Motive's ``MotiveConfig.timecode_start``) begins at genlock time ``n / fps``
with fps the exact rate (24, 25, 30, or 30000/1001 for 29.97 drop-frame), so LTC frame
0 begins at genlock 0 like mocap frame 0. Bit boundaries follow at ``1 / (80 fps)``,
mid-bit transitions half a bit later. Every transition is placed at its *genlock* time
through :meth:`Timeline.sample_at <rig.sim.timeline.Timeline.sample_at>`, so under a
word-clock drift fault the LTC stays on the genlock (like the pulse train) and slides
against the audio samples. (SMPTE places the first transition of a 525/60 frame at line
5 of the video frame, ±1.5 lines; the sim puts it at the frame's start exactly.)

Shape. Each transition is a raised-cosine step centred on its true position, with
SMPTE 12M's rise time of 40 µs (10 %→90 %; libltc's encoder quotes "40 us +/- 10 us"),
which is a step 40 µs / 0.5903 = 68 µs (3.25 samples at 48 kHz) wide end to end. The
level is ±``level_dbfs`` (−10 dBFS peak by default, a line-level signal through an
interface's line input with some headroom). The half-amplitude (zero) crossing of a
transition is its true position, which :meth:`frame_start_sample` gives (ground truth).

Labels. Drop-frame (29.97 DF) skips the labels ``;00`` and ``;01`` at the start of every
minute except every tenth; the frames themselves all exist. The label arithmetic here
is the simulator's own (``rig.sim`` may not import ``rig.pulse``, ARCHITECTURE's floors);
the tests check it against :mod:`rig.pulse.timecode`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.devices.url import LTC_RATES  # the rates the simulator generates (and SimConfig.ltc accepts)

from .timeline import Timeline

__all__ = ["LtcRate", "LtcSignal", "smpte", "natnet_timecode", "default_rate"]

FRAME_BITS = 80
SYNC_WORD_BITS = (0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 1)  # bits 64..79 in the order sent
RISE_10_90 = 2.0 * math.asin(0.8) / math.pi  # 10-90 % time of a raised-cosine step, as a fraction of its width
_GRID = 64  # renders are computed on 64-sample tiles of the absolute sample index (as in rig.sim.headsets)


@dataclass(frozen=True)
class LtcRate:
    """One LTC rate: its name, the frames per second the labels count, drop-frame, the exact real rate."""

    name: str
    nominal: int
    drop_frame: bool
    fps: Fraction

    @classmethod
    def parse(cls, rate: LtcRate | str | int) -> LtcRate:
        """``"24"``, ``"25"``, ``"29.97df"`` or ``"30"`` (24, 25, 30 as integers too)."""
        if isinstance(rate, LtcRate):
            return rate
        if isinstance(rate, bool) or not isinstance(rate, str | int):
            raise ValueError(f"an LTC rate is one of {', '.join(LTC_RATES)}, got {rate!r}")
        name = str(rate).strip().lower()
        if name not in LTC_RATES:
            hint = " (29.97 fps LTC is simulated as drop-frame: '29.97df')" if name.startswith("29.97") else ""
            raise ValueError(f"LTC rate {rate!r} is not one of {', '.join(LTC_RATES)}{hint}")
        if name == "29.97df":
            return cls(name, 30, True, Fraction(30_000, 1001))
        return cls(name, int(name), False, Fraction(int(name)))

    @property
    def parity_bit(self) -> int:
        """The biphase-mark polarity correction bit: 59 at 25 fps, 27 at 24 and 30 (SMPTE 12M; libltc ltc.h)."""
        return 59 if self.nominal == 25 else 27

    @property
    def frames_per_day(self) -> int:
        return 86_400 * self.nominal - (144 * 9 * 2 if self.drop_frame else 0)

    def count_of(self, label: str) -> int:
        """Frames since 00:00:00:00 of ``HH:MM:SS:FF`` (``;`` or ``:`` before the frames), validated."""
        parts = label.replace(";", ":").replace(".", ":").split(":")
        try:
            hh, mm, ss, ff = (int(p) for p in parts)
        except ValueError:
            raise ValueError(f"timecode {label!r} is not HH:MM:SS:FF") from None
        if not (0 <= hh < 24 and 0 <= mm < 60 and 0 <= ss < 60 and 0 <= ff < self.nominal):
            raise ValueError(f"timecode {label!r} does not exist at {self.name} fps")
        if self.drop_frame and ss == 0 and mm % 10 and ff < 2:
            raise ValueError(
                f"timecode {label!r} does not exist in drop-frame timecode (;00 and ;01 are skipped at minute {mm})"
            )
        count = ((hh * 60 + mm) * 60 + ss) * self.nominal + ff
        if self.drop_frame:
            minutes = hh * 60 + mm
            count -= 2 * (minutes - minutes // 10)
        return count

    def labels(self, counts) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(hh, mm, ss, ff) int64 arrays of frame counts since 00:00:00:00 (wrapping at 24 h)."""
        count = np.asarray(counts, dtype=np.int64) % self.frames_per_day
        if self.drop_frame:  # add back the skipped labels: 18 per ten minutes, 2 per minute but the tenth
            tens, rest = np.divmod(count, 30 * 600 - 18)
            count = count + 18 * tens + np.where(rest >= 2, 2 * ((rest - 2) // (30 * 60 - 2)), 0)
        ff = count % self.nominal
        total_s = count // self.nominal
        return total_s // 3600, (total_s // 60) % 60, total_s % 60, ff


def smpte(frame_count: int, rate: int, drop_frame: bool) -> tuple[int, int, int, int]:
    """(hh, mm, ss, ff) of a timecode frame count; drop-frame skips ff 0–1 each minute but every tenth."""
    if drop_frame:
        per_10min = rate * 600 - 18
        per_min = rate * 60 - 2
        tens, rest = divmod(frame_count, per_10min)
        frame_count += 18 * tens + (2 * ((rest - 2) // per_min) if rest >= 2 else 0)
    ff = frame_count % rate
    total_s = frame_count // rate
    return (total_s // 3600) % 24, (total_s // 60) % 60, total_s % 60, ff


def default_rate(fps: float) -> str:
    """The timecode the simulated Motive uses when no LTC is configured.

    29.97 DF for NTSC mocap rates, else 30 (rates that are a multiple of 30) or 25.
    """
    ntsc = abs(fps - round(fps)) > 1e-6 and abs(fps * 1.001 - round(fps * 1.001)) < 1e-3
    return "29.97df" if ntsc else ("30" if round(fps) % 30 == 0 else "25")


def natnet_timecode(T: float, fps: float, rate: LtcRate, start_count: int) -> tuple[int, int]:
    """NatNet's (``Timecode``, ``TimecodeSubframe``) of the mocap frame exposed (mid-exposure) at genlock ``T``.

    The timecode is the LTC frame in progress at ``T``, packed ``hh<<24 | mm<<16 | ss<<8 |
    ff``; the subframe counts the exposures at ``fps`` before ``T`` within the same LTC frame
    (0, 1, 2 at 90 fps on 30 fps LTC; 0..3 at 90 fps on 25, whose frames hold 3.6 exposures).
    An exposure on an LTC frame boundary belongs to the frame it starts (``T`` is allowed a
    rounding error of 1e-6 LTC frames; the exposure count 1e-3 mocap frames, since Motive's
    89.91 fps is written rounded from 90000/1001).
    """
    n = math.floor(T * float(rate.fps) + 1e-6)
    t_n = n * rate.fps.denominator / rate.fps.numerator
    sub = max(0, math.floor((T - t_n) * fps + 1e-3))
    hh, mm, ss, ff = (int(v) for v in rate.labels(start_count + n))
    return (hh << 24) | (mm << 16) | (ss << 8) | ff, sub


class LtcSignal:
    """LTC audio on the genlock timeline: ``render(first_sample, frames)`` (see the module docstring).

    ``rate``: one of :data:`LTC_RATES`; ``start``: the label of the frame that begins at
    genlock 0; ``level_dbfs``: the peak level; ``rise_time_s``: the 10–90 % time of each
    transition; ``user_bits``: the 32 user bits (user group 1 in the lowest nibble).
    """

    def __init__(
        self,
        timeline: Timeline,
        rate: LtcRate | str | int = "30",
        start: str = "10:00:00:00",
        *,
        level_dbfs: float = -10.0,
        rise_time_s: float = 40e-6,
        user_bits: int = 0,
    ):
        self.timeline = timeline
        self.rate = LtcRate.parse(rate)
        self.start = start
        self.start_count = self.rate.count_of(start)
        if not level_dbfs <= 0.0:
            raise ValueError(f"level_dbfs must be <= 0 (full scale), got {level_dbfs!r}")
        self.level_dbfs = float(level_dbfs)
        self.amplitude = 10.0 ** (level_dbfs / 20.0)
        self.edge_samples = rise_time_s / RISE_10_90 * timeline.sample_rate
        half_bit = timeline.sample_rate / float(2 * FRAME_BITS * self.rate.fps)
        if not 0.5 <= self.edge_samples <= 0.8 * half_bit:
            raise ValueError(
                f"rise_time_s {rise_time_s!r} gives transitions {self.edge_samples:.2f} samples wide; "
                f"they must fit in half a bit ({half_bit:.2f} samples at {self.rate.name} fps)"
            )
        if not 0 <= int(user_bits) < 2**32:
            raise ValueError("user_bits is a 32-bit unsigned value")
        self.user_bits = int(user_bits)
        self._half_den = 2 * FRAME_BITS * self.rate.fps.numerator  # half-bit H is at genlock H·den / (160·num)
        self._bits_cache: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ frames and labels

    def frame_at(self, T) -> int | np.ndarray:
        """The count (frames since 00:00:00:00, unwrapped) of the LTC frame in progress at genlock ``T``."""
        # (a hair over the product: a time computed as a frame's start must land in that frame)
        n = np.floor(np.asarray(T, dtype=np.float64) * float(self.rate.fps) + 1e-9).astype(np.int64) + self.start_count
        return int(n) if np.ndim(n) == 0 else n

    def frame_time(self, count) -> float | np.ndarray:
        """Genlock time at which LTC frame ``count`` begins (its first transition)."""
        h = (np.asarray(count, dtype=np.int64) - self.start_count) * (2 * FRAME_BITS)
        return self._half_time(h) if np.ndim(h) else float(self._half_time(h))

    def frame_start_sample(self, count) -> float | np.ndarray:
        """The true fractional sample position of frame ``count``'s first transition (drift included)."""
        return self.timeline.sample_at(self.frame_time(count))

    def label(self, count: int) -> str:
        """``HH:MM:SS:FF`` of frame ``count`` (``HH:MM:SS;FF`` for drop-frame)."""
        hh, mm, ss, ff = (int(v) for v in self.rate.labels(count))
        return f"{hh:02d}:{mm:02d}:{ss:02d}{';' if self.rate.drop_frame else ':'}{ff:02d}"

    def frame_bits(self, count) -> np.ndarray:
        """The 80 bits of frame(s) ``count`` in the order sent: ``(80,)`` or ``(n, 80)`` uint8."""
        counts = np.atleast_1d(np.asarray(count, dtype=np.int64))
        hh, mm, ss, ff = self.rate.labels(counts)
        bits = np.zeros((len(counts), FRAME_BITS), np.uint8)

        def put(first: int, width: int, value) -> None:
            for i in range(width):
                bits[:, first + i] = (np.asarray(value) >> i) & 1

        put(0, 4, ff % 10)
        put(8, 2, ff // 10)
        bits[:, 10] = self.rate.drop_frame
        put(16, 4, ss % 10)
        put(24, 3, ss // 10)
        put(32, 4, mm % 10)
        put(40, 3, mm // 10)
        put(48, 4, hh % 10)
        put(56, 2, hh // 10)
        for group, first in enumerate((4, 12, 20, 28, 36, 44, 52, 60)):
            put(first, 4, (self.user_bits >> (4 * group)) & 0xF)
        bits[:, 64:] = SYNC_WORD_BITS
        bits[:, self.rate.parity_bit] = bits.sum(axis=1) & 1  # an even number of ones in every frame
        return bits[0] if np.ndim(count) == 0 else bits

    # ------------------------------------------------------------------ samples

    def render(self, first_sample: int, frames: int) -> np.ndarray:
        """Samples ``first_sample … first_sample + frames − 1`` as float32 (a pure function of the index)."""
        return self.render64(first_sample, frames).astype(np.float32)

    def render64(self, first_sample: int, frames: int) -> np.ndarray:
        """The same samples in float64 (before the interface's rounding), for mixing with other sources."""
        first_sample, frames = int(first_sample), int(frames)
        if frames < 0:
            raise ValueError("frames must be >= 0")
        if frames == 0:
            return np.zeros(0)
        a = (first_sample // _GRID) * _GRID
        b = -((-(first_sample + frames)) // _GRID) * _GRID
        return self._grid(a, b)[first_sample - a : first_sample - a + frames]

    def _half_time(self, h: np.ndarray) -> np.ndarray:
        """Genlock time of half-bit slot ``h`` (counted from the frame at genlock 0): exact integers, one division."""
        return (np.asarray(h, dtype=np.int64) * self.rate.fps.denominator).astype(np.float64) / float(self._half_den)

    def _bits(self, n: np.ndarray) -> np.ndarray:
        """Frame bits for frames ``n`` (counted from genlock 0), cached per frame: renders often revisit them.

        Renders come from several threads (the JACK callback, a helper): the rows are taken
        from the cache once, never looked up again after another thread may have cleared it.
        """
        rows = [self._bits_cache.get(v) for v in n.tolist()]
        missing = [i for i, row in enumerate(rows) if row is None]
        if missing:
            fresh = self.frame_bits(self.start_count + n[missing])
            if len(self._bits_cache) > 4096:
                self._bits_cache.clear()
            for i, row in zip(missing, fresh):
                rows[i] = self._bits_cache[int(n[i])] = row
        return np.stack(rows)

    def _grid(self, a: int, b: int) -> np.ndarray:
        """The signal on the grid-aligned range [a, b) (float64)."""
        tl = self.timeline
        W = self.edge_samples
        per_half = float(2 * FRAME_BITS * self.rate.fps)  # half-bit slots per genlock second
        t_lo = float(tl.time_at_sample(float(a) - W))
        t_hi = float(tl.time_at_sample(float(b) + W))
        h0 = 2 * (math.floor(t_lo * per_half) // 2) - 2  # an even slot (a bit boundary: always a transition) before a
        h1 = math.ceil(t_hi * per_half) + 2
        n = np.arange(h0 // (2 * FRAME_BITS), h1 // (2 * FRAME_BITS) + 1, dtype=np.int64)
        bits = self._bits(n)
        # Transitions per half-bit slot: every bit boundary, and mid-bit where the bit is 1.
        present = np.ones((len(n), 2 * FRAME_BITS), bool)
        present[:, 1::2] = bits.astype(bool)
        # The level after the j-th transition of a frame is +A for even j (a frame has an even count).
        level = np.where((np.cumsum(present, axis=1) - 1) % 2 == 0, 1.0, -1.0)
        slots = n[:, None] * (2 * FRAME_BITS) + np.arange(2 * FRAME_BITS)[None, :]
        keep = present & (slots >= h0) & (slots <= h1)
        h, s = slots[keep], level[keep]
        pos = np.asarray(tl.sample_at(self._half_time(h)), dtype=np.float64)
        x = np.arange(a, b, dtype=np.float64)
        k = np.searchsorted(pos, x + 0.5 * W, side="right") - 1  # the latest transition whose step has begun
        u = np.clip(x - pos[k], -0.5 * W, 0.5 * W)
        return self.amplitude * s[k] * np.sin(np.pi * u / W)
