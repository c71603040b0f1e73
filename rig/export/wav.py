"""One participant's headset as a mono WAV that starts with BVH frame 0 and lasts as long as the BVH.

::

    from rig.export.wav import write_wav
    info = write_wav("P01.wav", take, "P01", first_row=0, frames=bvh.frames)                # 48 kHz, PCM_24
    info = write_wav("P01.wav", take, "P01", first_row=0, frames=bvh.frames, sample_rate=44100)
    info.frames == round(bvh.frames * 44100 / 90)                                          # 490 per frame

Timing (the convention of :meth:`rig.take.syncmap.SyncMap.audio_range`, which tiles the audio
by frames): BVH frame ``k`` owns the samples from half a frame before its mid-exposure to half
a frame after, so **WAV sample 0 is half a frame before frame 0's mid-exposure** (the sync
map's audio position of frame 0 minus half a frame, rounded up to a whole sample, as
``audio_range`` does), and frame ``k``'s mid-exposure is at WAV time ``(k + ½)/fps``: a consumer
that gives frame ``k`` the samples ``k·spf … (k+1)·spf`` (``spf`` = samples per frame) gets
the audio heard around that exposure. The length is ``round(frames · sample_rate / fps)``,
computed once with exact rationals (1600/3 samples per frame at 48 kHz and 90 fps: frame
boundaries are never rounded one by one, so nothing drifts), i.e. the BVH's duration to half
a sample.

Samples that were never recorded — before the recording started, after it stopped, in a gap
(an input overflow or a recorder restart, measured by the sync map) — are **exact zeros**, as
TWH's privacy masks are (GENEA's tools read runs of zeros as silence); :class:`WavInfo`
counts them. Gaps keep the timeline: the audio after a gap stays where it was heard.

``sample_rate``: the take's own rate by default (48 kHz), or another one by polyphase
resampling (:func:`scipy.signal.resample_poly`, e.g. 147/160 for 44.1 kHz, the TWH/GENEA rate:
490 samples per 90 fps frame). The resampler runs in blocks that overlap by 10 ms of input,
so block seams are invisible, and its output is cut so that sample 0 is the same instant.
``subtype`` is any libsndfile WAV subtype: ``PCM_24`` by default (the recording's own: the
features of the export are those of the raw audio), ``PCM_16`` (as GENEA's tools read),
``FLOAT``; float samples beyond ±1 are clipped by the PCM conversion. :mod:`rig.export`
then adds the Broadcast WAV chunks (:mod:`rig.export.bwf`).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from rig.timebase.counting import exact_rate

from .timeline import AudioTimeline

__all__ = ["WavInfo", "write_wav", "wav_length"]

log = logging.getLogger(__name__)

_BLOCK_S = 10  # seconds of output per block (bounds memory on long takes)


@dataclass
class WavInfo:
    path: Path
    participant: str
    channel: int  # 1-based input channel of the headset
    sample_rate: int
    frames: int  # samples written
    duration_s: float
    start_time: float  # genlock seconds of WAV sample 0 (half a frame before BVH frame 0's mid-exposure)
    start_position: int  # timeline position (at the take's rate) of WAV sample 0
    source_rate: int
    resampled: bool
    subtype: str
    zero_samples: int  # samples (at the output rate, approximately when resampled) that were never recorded


def wav_length(frames: int, fps: float, sample_rate: int) -> int:
    """``round(frames · sample_rate / fps)`` with exact rationals (half up)."""
    n = Fraction(int(frames)) * int(sample_rate) / exact_rate(fps)
    return int(math.floor(n + Fraction(1, 2)))


def write_wav(
    path: str | os.PathLike[str],
    take,
    who: str,
    *,
    first_row: int | None = None,
    frames: int,
    start_time: float | None = None,
    sample_rate: int | None = None,
    subtype: str = "PCM_24",
) -> WavInfo:
    """Write participant ``who``'s headset (mono) for ``frames`` BVH frames from the frame at sync-map row
    ``first_row``.

    ``start_time`` (genlock s of BVH frame 0) may be given instead of ``first_row`` (a frame
    the mocap dropped has no row). Raises :class:`FileNotFoundError` for a take without audio,
    :class:`KeyError` for someone not in the cast, :class:`ValueError` for bad arguments.
    """
    import soundfile as sf
    from scipy.signal import resample_poly

    path = Path(path)
    sync = take.sync
    column = take.channel(who)
    if not take.has_audio:
        raise FileNotFoundError(f"{take.path}: the take has no audio")
    timeline = AudioTimeline.of(take)
    src_rate = timeline.sample_rate
    out_rate = int(sample_rate or src_rate)
    if out_rate <= 0 or frames < 0:
        raise ValueError(f"sample_rate {sample_rate!r} / frames {frames!r}: must be positive / not negative")
    spf = Fraction(src_rate) / exact_rate(sync.fps)
    if first_row is not None:
        if not 0 <= first_row < len(sync.frame_number):
            raise ValueError(f"first_row {first_row} is outside the sync map (0..{len(sync.frame_number) - 1})")
        a = float(sync.audio_sample[first_row])
        if np.isfinite(a):
            pos0 = float(timeline.timeline_of(a))
        elif np.isfinite(sync.genlock_time[first_row]):
            pos0 = float(timeline.position_at(sync.genlock_time[first_row]))
        else:
            raise ValueError(f"sync-map row {first_row} has neither an audio position nor a genlock time")
    elif start_time is not None:
        pos0 = float(timeline.position_at(start_time))
    else:
        raise ValueError("give first_row (or start_time): where BVH frame 0 is")
    start = int(math.ceil(pos0 - float(spf) / 2))  # SyncMap.audio_range's rounding
    n_out = wav_length(frames, sync.fps, out_rate)

    ratio = Fraction(out_rate, src_rate)
    up, down = ratio.numerator, ratio.denominator
    zeros = 0
    with sf.SoundFile(str(path), "w", samplerate=out_rate, channels=1, subtype=subtype, format="WAV") as f:
        if up == down:
            step = _BLOCK_S * src_rate
            for a in range(0, n_out, step):
                b = min(n_out, a + step)
                block, z = timeline.read(take, column, start + a, start + b)
                zeros += z
                f.write(block)
        else:
            margin = down * max(1, math.ceil(0.01 * src_rate / down))  # >= 10 ms of input, a whole number of `down`
            step = up * max(1, (_BLOCK_S * out_rate) // up)  # output block: a whole number of `up`
            for a in range(0, n_out, step):
                b = min(n_out, a + step)
                i0 = start + (a // up) * down - margin
                i1 = start + math.ceil(b * down / up) + margin
                block, z = timeline.read(take, column, i0, i1)
                zeros += round(z * up / down)
                y = resample_poly(block.astype(np.float64), up, down)
                cut = margin * up // down
                f.write(y[cut : cut + (b - a)].astype(np.float32))
    info = WavInfo(
        path=path,
        participant=who,
        channel=column + 1,
        sample_rate=out_rate,
        frames=n_out,
        duration_s=n_out / out_rate,
        start_time=(start - timeline.offset) / src_rate,
        start_position=start,
        source_rate=src_rate,
        resampled=up != down,
        subtype=subtype,
        zero_samples=int(min(zeros, n_out)),
    )
    if info.zero_samples:
        log.info("%s: %d of %d samples were never recorded (zeros)", path, info.zero_samples, n_out)
    return info
