"""Claps in a headset's audio: impulsive onsets, their pairing with the predicted arrivals, the offsets.

The audio side of the clap test (:mod:`calibration.latency`, whose docstring gives the method):
a causal high-pass and three tests that keep claps and reject speech (:func:`clap_onsets`), one
common lag that pairs onsets with the motion's predictions (:func:`match_onsets`), and per clap
``onset − (impact + distance / c)`` (:func:`clap_offsets`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.devices.acoustics import SPEED_OF_SOUND

__all__ = ["MicClaps", "Onsets", "clap_offsets", "clap_onsets", "match_onsets"]


def _highpass(x: np.ndarray, sample_rate: float, cutoff_hz: float) -> np.ndarray:
    from scipy.signal import butter, sosfilt

    sos = butter(4, cutoff_hz, btype="highpass", fs=sample_rate, output="sos")
    return sosfilt(sos, np.asarray(x, np.float64))


def _db(p):
    return 10.0 * np.log10(np.maximum(p, 1e-30))


@dataclass
class Onsets:
    """Impulsive onsets of one signal: fractional sample positions and peak levels (dBFS of the high-passed peak)."""

    samples: np.ndarray
    peak_db: np.ndarray


def clap_onsets(
    x: np.ndarray,
    sample_rate: float,
    *,
    highpass_hz: float = 1000.0,
    min_rise_db: float = 20.0,
    min_decay_db: float = 10.0,
    below_loudest_db: float = 25.0,
    above_floor_db: float = 30.0,
    min_separation_s: float = 0.2,
    rel_threshold: float = 0.1,
) -> Onsets:
    """Claps in one audio channel (see the module docstring): :class:`Onsets`, in time order.

    Positions are fractional sample indices of ``x`` (sample ``k`` is at ``k``).
    """
    y = _highpass(x, sample_rate, highpass_hz)
    e = y * y
    sr = float(sample_rate)
    short, before = max(1, int(round(1e-3 * sr))), max(1, int(round(20e-3 * sr)))
    head, tail_a, tail_b = int(round(10e-3 * sr)), int(round(20e-3 * sr)), int(round(60e-3 * sr))
    c = np.concatenate(([0.0], np.cumsum(e)))
    n = len(e)

    def mean(a, b):  # mean energy over [a, b) (arrays), clipped to the signal
        a, b = np.clip(a, 0, n), np.clip(b, 0, n)
        return (c[b] - c[a]) / np.maximum(b - a, 1)

    floor = float(np.percentile(mean(np.arange(0, n, short), np.arange(0, n, short) + short), 10)) + 1e-30
    hop = max(1, short // 2)
    idx = np.arange(before, n - short, hop)
    if not len(idx):
        return Onsets(np.zeros(0), np.zeros(0))
    now, past = mean(idx, idx + short), mean(idx - before, idx)
    rise = _db(now) - _db(past + floor)
    cand = idx[(rise >= min_rise_db) & (_db(now) >= _db(floor) + above_floor_db)]
    events: list[tuple[float, float]] = []
    min_sep = int(round(min_separation_s * sr))
    last = -min_sep
    for i in cand:
        if i - last < min_sep:
            continue
        seg_end = min(n, i + int(round(5e-3 * sr)))
        pk = i + int(np.argmax(np.abs(y[i:seg_end]))) if seg_end > i else i
        early = mean(np.array([pk - short]), np.array([pk - short + head]))[0]
        late = mean(np.array([pk + tail_a]), np.array([pk + tail_b]))[0]
        if _db(early) - _db(late + floor) < min_decay_db:
            continue
        amp = abs(y[pk])
        pre = np.sqrt(mean(np.array([i - before]), np.array([i - short]))[0])
        thr = max(rel_threshold * amp, 8.0 * pre)
        lo = max(1, pk - int(round(5e-3 * sr)))
        above = np.flatnonzero(np.abs(y[lo : pk + 1]) >= thr)
        k = lo + int(above[0])
        a0, a1 = abs(y[k - 1]), abs(y[k])
        frac = (thr - a0) / (a1 - a0) if a1 > a0 else 0.0
        events.append((k - 1 + float(np.clip(frac, 0.0, 1.0)), float(20 * np.log10(max(amp, 1e-15)))))
        last = i
    if not events:
        return Onsets(np.zeros(0), np.zeros(0))
    s, p = np.array(events).T
    keep = p >= p.max() - below_loudest_db
    return Onsets(s[keep], p[keep])


def match_onsets(onsets: np.ndarray, predicted: np.ndarray, *, tolerance: float, max_lag: float) -> np.ndarray:
    """For each predicted position the index of its onset (-1: none), after one common lag.

    The lag is the one (among onset − predicted differences within ``max_lag``) that pairs
    the most predictions within ``tolerance``; then each prediction takes the nearest onset
    within ``tolerance`` of prediction + lag, each onset used once. A sync map that is off
    by a lot (up to ``max_lag``) still pairs the claps right, so the offsets show it.
    """
    onsets, predicted = np.asarray(onsets, float), np.asarray(predicted, float)
    out = np.full(len(predicted), -1, np.int64)
    if not len(onsets) or not len(predicted):
        return out
    diff = onsets[None, :] - predicted[:, None]
    cands = diff[np.abs(diff) <= max_lag]
    if not len(cands):
        return out
    score = [(int(np.sum(np.any(np.abs(diff - lag) <= tolerance, axis=1))), -abs(lag), lag) for lag in cands]
    best = max(score)
    near = diff[np.abs(diff - best[2]) <= tolerance]
    lag = float(np.median(near))
    used: set[int] = set()
    for i in np.argsort(np.min(np.abs(diff - lag), axis=1)):
        j_order = np.argsort(np.abs(diff[i] - lag))
        for j in j_order:
            if abs(diff[i, j] - lag) > tolerance:
                break
            if int(j) not in used:
                out[i] = int(j)
                used.add(int(j))
                break
    return out


@dataclass
class MicClaps:
    """One microphone's view of the claps: per impact its onset (NaN: not found) and offset (s)."""

    onset_samples: np.ndarray
    offsets_s: np.ndarray
    travel_s: np.ndarray
    found: int
    detected: int  # impulsive onsets in the audio, matched or not


def clap_offsets(
    audio: np.ndarray,
    sample_rate: float,
    impacts_samples: np.ndarray,
    mic_distance_m: np.ndarray,
    *,
    speed_of_sound: float = SPEED_OF_SOUND,
    tolerance_s: float = 0.02,
    max_lag_s: float = 0.2,
    onsets: Onsets | None = None,
    **onset_options,
) -> MicClaps:
    """Offsets of the claps in one channel: ``onset − (impact + distance / c)`` in seconds.

    ``impacts_samples`` (k,) the motion impacts as fractional sample positions of ``audio``;
    ``mic_distance_m`` (k,) the distance from each contact point to this microphone.
    ``onsets`` (from :func:`clap_onsets`) saves detecting them again; other keywords go to it.
    """
    impacts = np.asarray(impacts_samples, float)
    travel = np.broadcast_to(np.asarray(mic_distance_m, float), impacts.shape) / float(speed_of_sound)
    if onsets is None:
        onsets = clap_onsets(audio, sample_rate, **onset_options)
    predicted = impacts + travel * sample_rate
    match = match_onsets(
        onsets.samples, predicted, tolerance=tolerance_s * sample_rate, max_lag=max_lag_s * sample_rate
    )
    onset = np.where(match >= 0, onsets.samples[np.maximum(match, 0)] if len(onsets.samples) else np.nan, np.nan)
    offsets = (onset - predicted) / float(sample_rate)
    return MicClaps(onset, offsets, np.array(travel, float), int(np.sum(match >= 0)), int(len(onsets.samples)))
