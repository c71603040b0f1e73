"""Headset audio calibration: levels, gain, bleed, and which input follows whom.

::

    from calibration.audio import audio_levels, bleed, check_channels, AudioCalibrationError

    x = read_audio(take, 0, total)                      # (n, channels) float, full scale ±1
    speech = {0: [(4.5, 11.8)]}                         # column -> where its own talker speaks (s)
    levels = audio_levels(x, 48_000, speaker_segments=speech, silence_segments={0: [(0.3, 3.7)]},
                          labels={0: "P01"})
    levels[0].noise_floor_dbfs, levels[0].speech_dbfs, levels[0].gain_db
    bleed(x, 48_000, {0: [(4.5, 11.8)], 1: [(14.0, 20.0)]}).db    # talker row -> mic column, dB
    check_channels(x, 48_000, expected={"P01": 0, "P02": 1}, speaking="P01",
                   segments=[(4.5, 11.8)]).swapped

Levels are dBFS with AES17's rms convention (a full-scale sine is 0 dBFS, so an rms ``r``
is ``20·log10(r·√2)``; :mod:`rig.sim.headsets` uses the same); peaks are ``20·log10|x|``.

What is measured, per input column (:class:`HeadsetLevels`):

``noise_floor_dbfs``
    the 10th percentile of the 50 ms rms levels over silence: the column's
    ``silence_segments`` if given, else everything outside every talker's
    ``speaker_segments``, else the whole signal (then the quiet tenth of it).
``speech_dbfs``
    the active speech level, ITU-T P.56-like: the rms over the 50 ms windows (within the
    column's own ``speaker_segments`` if given) whose level is at least
    ``max(A − 15.9 dB, floor + 15 dB)``, with ``A`` the result itself (a fixed point,
    found by iteration). The 15.9 dB margin is P.56's; it keeps the other talker's bleed
    (−26 dB at 5 %) and pauses out. P.56's envelope/hangover details are not reproduced:
    expect agreement with a P.56 meter within ~1 dB on running speech.
``peak_dbfs``, ``clipped_samples``, ``clipped_fraction``
    the largest ``|x|``; samples with ``|x| ≥ 0.999`` in runs of at least
    ``clip_run`` (2) consecutive samples — a converter at full scale flattens the wave,
    a single sample at 0.999 may be an honest peak.
``snr_db``
    speech minus floor.
``gain_db``
    the change of input gain that brings the speech to ``target_speech_dbfs`` (−20 dBFS)
    while keeping the peaks at or below ``peak_ceiling_dbfs`` (−3 dBFS):
    ``min(target − speech, ceiling − peak)``; with clipping the true peak is unknown, so at
    most −6 dB. Rounded to 0.5 dB (what an interface's gain knob resolves).

A dead microphone (floor at digital silence, below −90 dBFS, or speech not at least 10 dB
above the floor), a clipping input (more than ``max_clipped_fraction``) or a column without
any speech raise :class:`AudioCalibrationError`, whose ``what_to_redo`` tells the operator
what to do; ``check=False`` returns the levels with the problems listed instead (for live
monitoring). Columns not in ``speaker_segments`` (when it is given) are measured but never
raise: nothing says their talker spoke.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import CalibrationError

__all__ = [
    "AudioCalibrationError",
    "HeadsetLevels",
    "BleedMatrix",
    "ChannelCheck",
    "audio_levels",
    "bleed",
    "check_channels",
    "rms_dbfs",
    "WINDOW_S",
    "TARGET_SPEECH_DBFS",
    "PEAK_CEILING_DBFS",
]

WINDOW_S = 0.050  # short-term rms window
TARGET_SPEECH_DBFS = -20.0
PEAK_CEILING_DBFS = -3.0
DIGITAL_SILENCE_DBFS = -90.0
MIN_SNR_DB = 10.0  # speech must stand this far above the floor, or the mic is dead
CLIP_LEVEL = 0.999
P56_MARGIN_DB = 15.9
_FLOOR_MARGIN_DB = 15.0
_TINY = 1e-20

Segments = Sequence[tuple[float, float]]


class AudioCalibrationError(CalibrationError, ValueError):
    """The audio step gave no usable levels. ``what_to_redo`` is the instruction for the operator."""

    def __init__(self, message: str, what_to_redo: str = "redo the audio step") -> None:
        self.what_to_redo = what_to_redo
        super().__init__(message)


def rms_dbfs(rms) -> np.ndarray | float:
    """AES17 level of an rms value: a full-scale sine (rms 1/√2) is 0 dBFS."""
    return 20.0 * np.log10(np.maximum(np.asarray(rms, float), 1e-15) * np.sqrt(2.0))


def _power_db(power) -> np.ndarray:
    return 10.0 * np.log10(np.maximum(np.asarray(power, float), _TINY) * 2.0)


@dataclass
class HeadsetLevels:
    """One input's levels (see the module docstring for each number's definition)."""

    channel: int
    label: str
    noise_floor_dbfs: float
    speech_dbfs: float | None  # None: no window above the floor + 15 dB
    peak_dbfs: float
    clipped_samples: int
    clipped_fraction: float
    snr_db: float | None
    gain_db: float | None
    speech_fraction: float  # of the windows considered for speech, the share that was active
    problems: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class BleedMatrix:
    """``db[i, j]``: talker ``i``'s speech in mic ``j`` relative to mic ``i`` (dB; diagonal 0).

    Rows and columns follow ``channels`` (the input columns); a row is NaN when that talker
    has no segments (or never rose above the floor). ``np.asarray(matrix)`` gives ``db``.
    """

    channels: list[int]
    db: np.ndarray

    def __array__(self, dtype=None, copy=None):
        return self.db if dtype is None else self.db.astype(dtype)

    def __getitem__(self, index):
        return self.db[index]

    def to_json(self) -> dict:
        return {
            "channels": list(self.channels),
            "db": [[None if not np.isfinite(v) else round(float(v), 2) for v in row] for row in self.db],
        }


@dataclass
class ChannelCheck:
    """Which input follows ``speaking``'s speech (``found``), against the ``expected`` mapping.

    ``levels_db`` per input: its level during the segments minus its level outside them (how
    much it follows the speech); ``margin_db`` how far ``found`` leads the next input in
    speech level. ``suggested`` is the mapping with ``speaking`` moved to ``found`` (and
    whoever held ``found`` moved to the expected input): what to configure if the cables stay.
    """

    speaking: str
    expected: int
    found: int
    swapped: bool
    margin_db: float  # inf when no other input follows the speech
    levels_db: dict[int, float]
    suggested: dict[str, int]
    message: str

    def to_json(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------- helpers


def _as_2d(signal) -> np.ndarray:
    x = np.asarray(signal, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"signal must be (samples, channels), got shape {x.shape}")
    return x


def _window_power(x: np.ndarray, sample_rate: float, window_s: float = WINDOW_S) -> tuple[np.ndarray, int]:
    """Mean square per non-overlapping window, (windows, channels), and the window length."""
    w = max(1, int(round(window_s * sample_rate)))
    n = x.shape[0] // w
    if n == 0:
        raise AudioCalibrationError(
            f"the recording is {x.shape[0] / sample_rate:.3f} s long: too short to measure levels",
            "record the audio step again, for the whole prompt",
        )
    return np.mean(x[: n * w].reshape(n, w, -1) ** 2, axis=1), w


def _mask(segments: Segments | None, n_windows: int, w: int, sample_rate: float) -> np.ndarray:
    """Windows lying entirely inside one of ``segments`` (seconds)."""
    mask = np.zeros(n_windows, bool)
    for start, stop in segments or ():
        a = int(np.ceil(float(start) * sample_rate / w))
        b = int(np.floor(float(stop) * sample_rate / w))
        mask[max(a, 0) : max(min(b, n_windows), 0)] = True
    return mask


def _active_level(power: np.ndarray, floor_db: float) -> tuple[float | None, np.ndarray]:
    """P.56-like active level (dBFS) of window powers, and which windows were active."""
    level = _power_db(power)
    active = level >= floor_db + _FLOOR_MARGIN_DB
    if not active.any():
        return None, active
    a = float(_power_db(power[active].mean()))
    for _ in range(50):
        active = level >= max(a - P56_MARGIN_DB, floor_db + _FLOOR_MARGIN_DB)
        new = float(_power_db(power[active].mean()))
        if abs(new - a) < 1e-3:
            a = new
            break
        a = new
    return a, active


def _clip_runs(col: np.ndarray, level: float, min_run: int) -> tuple[int, int]:
    """(clipped samples, runs) of ``|x| >= level`` lasting ``min_run`` samples or more."""
    hot = np.abs(col) >= level
    if not hot.any():
        return 0, 0
    edges = np.diff(np.concatenate(([0], hot.view(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    lengths = stops - starts
    long = lengths >= min_run
    return int(lengths[long].sum()), int(long.sum())


def _name(channel: int, labels: Mapping[int, str] | None) -> str:
    who = (labels or {}).get(channel)
    return f"headset of {who} (input {channel + 1})" if who else f"input {channel + 1}"


# ---------------------------------------------------------------------------- levels


def audio_levels(
    signal: np.ndarray,
    sample_rate: float,
    *,
    speaker_segments: Mapping[int, Segments] | None = None,
    silence_segments: Mapping[int, Segments] | None = None,
    labels: Mapping[int, str] | None = None,
    channels: Sequence[int] | None = None,
    target_speech_dbfs: float = TARGET_SPEECH_DBFS,
    peak_ceiling_dbfs: float = PEAK_CEILING_DBFS,
    clip_level: float = CLIP_LEVEL,
    clip_run: int = 2,
    max_clipped_fraction: float = 1e-4,
    check: bool = True,
) -> list[HeadsetLevels]:
    """Per input column, its :class:`HeadsetLevels` (a list indexed by column).

    ``signal`` (samples, channels) float, full scale ±1. ``speaker_segments`` maps a column
    to the stretches (start_s, stop_s) where *its own* talker speaks; ``silence_segments``
    a column to stretches where nobody speaks (for its floor). ``labels`` names a column's
    participant for the messages ("headset of P01 (input 1)"). ``channels`` limits which
    columns are measured (the others get ``None`` in the list, e.g. the sync column).

    Raises :class:`AudioCalibrationError` (unless ``check=False``) naming every checked
    column with a problem and what to redo.
    """
    x = _as_2d(signal)
    power, w = _window_power(x, sample_rate)
    n_win = power.shape[0]
    wanted = list(range(x.shape[1])) if channels is None else [int(c) for c in channels]
    anyone = np.zeros(n_win, bool)
    for segs in (speaker_segments or {}).values():
        anyone |= _mask(segs, n_win, w, sample_rate)
    out: list[HeadsetLevels | None] = [None] * x.shape[1]
    problems: list[tuple[str, str]] = []
    for c in wanted:
        if not 0 <= c < x.shape[1]:
            raise ValueError(f"column {c} is not in a signal of {x.shape[1]} channels")
        name = _name(c, labels)
        p = power[:, c]
        if silence_segments and c in silence_segments:
            quiet = _mask(silence_segments[c], n_win, w, sample_rate)
        elif speaker_segments:
            quiet = ~anyone
        else:
            quiet = np.ones(n_win, bool)
        if not quiet.any():
            quiet = np.ones(n_win, bool)
        floor = float(_power_db(np.percentile(p[quiet], 10)))
        own = _mask(speaker_segments[c], n_win, w, sample_rate) if speaker_segments and c in speaker_segments else None
        considered = p[own] if own is not None and own.any() else p
        speech, active = _active_level(considered, floor)
        col = x[:, c]
        peak = float(20.0 * np.log10(max(float(np.max(np.abs(col))), 1e-15)))
        clipped, runs = _clip_runs(col, clip_level, clip_run)
        fraction = clipped / max(len(col), 1)
        snr = None if speech is None else speech - floor
        gain = None
        if speech is not None:
            gain = min(target_speech_dbfs - speech, peak_ceiling_dbfs - peak)
            if clipped:
                gain = min(gain, -6.0)
            gain = round(gain * 2.0) / 2.0 + 0.0
        mine: list[tuple[str, str]] = []  # (what is wrong, what to redo)
        redo = "then redo the audio step"
        if floor < DIGITAL_SILENCE_DBFS:
            mine.append(
                (
                    f"{name} carries no signal (floor {floor:.1f} dBFS, digital silence)",
                    f"check the {name} is plugged in and switched on, {redo}",
                )
            )
        elif speech is None or snr < MIN_SNR_DB:
            said = "no speech above the floor" if speech is None else f"speech only {snr:.1f} dB above the floor"
            mine.append(
                (
                    f"{name} carries no speech ({said}, floor {floor:.1f} dBFS)",
                    f"check the {name} is plugged in, switched on and worn close to the mouth, {redo}",
                )
            )
        if fraction > max_clipped_fraction:
            mine.append(
                (
                    f"{name} clips: {clipped} samples ({100 * fraction:.3f} %) at full scale in {runs} runs",
                    f"lower the input gain of the {name} by at least 6 dB, {redo}",
                )
            )
        levels = HeadsetLevels(
            channel=c,
            label=(labels or {}).get(c, ""),
            noise_floor_dbfs=round(floor, 2),
            speech_dbfs=None if speech is None else round(speech, 2),
            peak_dbfs=round(peak, 2),
            clipped_samples=clipped,
            clipped_fraction=fraction,
            snr_db=None if snr is None else round(snr, 2),
            gain_db=gain,
            speech_fraction=float(active.mean()) if len(active) else 0.0,
            problems=[f"{m}: {r}" for m, r in mine],
        )
        out[c] = levels
        checked = speaker_segments is None or c in speaker_segments
        if checked:
            problems += mine
    if check and problems:
        raise AudioCalibrationError("; ".join(f"{m}: {r}" for m, r in problems), "; ".join(r for _, r in problems))
    return out  # type: ignore[return-value]


# ---------------------------------------------------------------------------- bleed


def bleed(
    signal: np.ndarray,
    sample_rate: float,
    speaker_segments: Mapping[int, Segments],
    *,
    channels: Sequence[int] | None = None,
) -> BleedMatrix:
    """How much of each talker reaches the other headsets: :class:`BleedMatrix` (dB).

    For talker ``i`` (the column whose own talker speaks in ``speaker_segments[i]``): over
    the 50 ms windows where ``i`` speaks alone (no other talker's segment) and is active
    (P.56-like, as :func:`audio_levels`), the power in mic ``j`` minus ``j``'s own noise
    power (its median over windows where nobody speaks), relative to the same in mic ``i``.
    5 % bleed reads −26 dB. A bleed below the noise gives ``-inf``.
    ``channels`` (default: the columns of ``speaker_segments`` plus any others given) sets
    the rows and columns.
    """
    x = _as_2d(signal)
    power, w = _window_power(x, sample_rate)
    n_win = power.shape[0]
    chans = sorted(set(speaker_segments)) if channels is None else [int(c) for c in channels]
    masks = {c: _mask(segs, n_win, w, sample_rate) for c, segs in speaker_segments.items()}
    anyone = np.zeros(n_win, bool)
    for m in masks.values():
        anyone |= m
    quiet = ~anyone if (~anyone).any() else np.ones(n_win, bool)
    noise = {
        c: float(np.median(power[quiet, c])) if (~anyone).any() else float(np.percentile(power[:, c], 10))
        for c in chans
    }
    out = np.full((len(chans), len(chans)), np.nan)
    for r, i in enumerate(chans):
        if i not in masks:
            continue
        alone = masks[i].copy()
        for other, m in masks.items():
            if other != i:
                alone &= ~m
        if not alone.any():
            continue
        floor = float(_power_db(np.percentile(power[quiet, i], 10)))
        _, active = _active_level(power[alone, i], floor)
        if not active.any():
            continue
        rows = np.flatnonzero(alone)[active]
        ref = float(np.mean(power[rows, i])) - noise[i]
        for k, j in enumerate(chans):
            got = float(np.mean(power[rows, j])) - noise[j]
            out[r, k] = 0.0 if j == i else (10.0 * np.log10(got / ref) if got > 0 else -np.inf)
    return BleedMatrix(chans, out)


# ---------------------------------------------------------------------------- channel check


def check_channels(
    signal: np.ndarray,
    sample_rate: float,
    expected: Mapping[str, int],
    speaking: str,
    segments: Segments,
    *,
    min_margin_db: float = 6.0,
    min_follow_db: float = MIN_SNR_DB,
) -> ChannelCheck:
    """Which input follows ``speaking``'s speech during ``segments``; ``swapped`` if it is not ``expected[speaking]``.

    Every column of ``signal`` is a candidate (a loud column that does not follow the
    speech by ``min_follow_db``, like the sync pulse, is neither chosen nor a rival). The
    input that follows is the
    one with the highest speech power during the segments among those whose level there
    rises ``min_follow_db`` above their level outside; it must lead the next such input by
    ``min_margin_db`` (the own headset leads the bleed by ~26 dB). Otherwise
    :class:`AudioCalibrationError`: no input follows (a dead or unplugged headset), or two
    follow alike (both headsets near one mouth).
    """
    x = _as_2d(signal)
    if speaking not in expected:
        raise ValueError(f"{speaking!r} is not in the expected mapping {dict(expected)}")
    power, w = _window_power(x, sample_rate)
    inside = _mask(segments, power.shape[0], w, sample_rate)
    if not inside.any():
        raise ValueError(f"the segments {list(segments)} hold no whole {WINDOW_S * 1000:.0f} ms window of the signal")
    outside = ~inside if (~inside).any() else np.ones_like(inside)
    speech = {c: float(_power_db(np.mean(power[inside, c]))) for c in range(x.shape[1])}
    rest = {c: float(_power_db(np.percentile(power[outside, c], 50))) for c in range(x.shape[1])}
    follows = {c: speech[c] - rest[c] for c in range(x.shape[1])}
    want = int(expected[speaking])
    redo = f"check that {speaking} wears their own headset and it is switched on, then redo the audio step"
    candidates = sorted((c for c in follows if follows[c] >= min_follow_db), key=lambda c: speech[c], reverse=True)
    if not candidates:
        raise AudioCalibrationError(
            f"no input follows {speaking}'s speech (best {max(follows.values()):.1f} dB above its "
            f"level outside the speech): the headset is dead or unplugged",
            redo,
        )
    found = candidates[0]
    others = [speech[c] for c in candidates[1:]]  # a column that does not follow (the sync pulse) is no rival
    margin = speech[found] - max(others) if others else float("inf")
    if margin < min_margin_db:
        runner = candidates[1]
        raise AudioCalibrationError(
            f"inputs {found + 1} and {runner + 1} carry {speaking}'s speech at similar levels "
            f"({margin:.1f} dB apart): cannot tell which headset is theirs",
            redo,
        )
    swapped = found != want
    suggested = dict(expected)
    if swapped:
        holder = next((p for p, c in expected.items() if c == found and p != speaking), None)
        suggested[speaking] = found
        if holder is not None:
            suggested[holder] = want
        message = (
            f"{speaking}'s speech is on input {found + 1}, expected input {want + 1}: the headsets are swapped "
            f"(swap the cables or configure {suggested})"
        )
    else:
        message = f"{speaking}'s speech is on input {found + 1}, as expected ({margin:.1f} dB above the next input)"
    return ChannelCheck(
        speaking,
        want,
        found,
        swapped,
        round(margin, 2),
        {c: round(v, 2) for c, v in follows.items()},
        suggested,
        message,
    )
